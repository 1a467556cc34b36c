//! The plant's receipt for each command says how many commands were missing
//! before it and what became of it, so drivers never diff counters.

use selftrig_runtime::messages::Command;
use selftrig_runtime::nodes::{CommandRejection, PlantNode};
use selftrig_runtime::scenario::Scenario;

fn command(seq: u64, first_tick: u64, ticks: u32) -> Command {
    let mut c = Command {
        epoch: 0,
        seq,
        first_tick,
        ticks,
        ..Command::default()
    };
    for f in c.forces.iter_mut() {
        *f = [1.0; 6];
    }
    c
}

#[test]
fn a_receipt_names_the_gap_before_each_command_and_its_fate() {
    let mut sc = Scenario::load("paper-helix").unwrap();
    sc.duration_s = 0.2;
    let mut plant = PlantNode::new(&sc, sc.ticks());
    let first = plant.receive_command_now(&command(1, 0, 10));
    assert_eq!((first.missed_before, first.outcome.is_ok()), (0, true));
    // Commands 2 and 3 never arrive.
    let after_gap = plant.receive_command_now(&command(4, 0, 10));
    assert_eq!((after_gap.missed_before, after_gap.outcome.is_ok()), (2, true));
    let again = plant.receive_command_now(&command(4, 0, 10));
    assert_eq!(
        (again.missed_before, again.outcome),
        (0, Err(CommandRejection::Duplicate))
    );
    // A gap before a rejected command is still reported.
    for _ in 0..20 {
        plant.step();
    }
    let stale = plant.receive_command_now(&command(7, 0, 5));
    assert_eq!((stale.missed_before, stale.outcome), (2, Err(CommandRejection::Stale)));
    let integrity = plant.command_integrity();
    assert_eq!(
        (
            integrity.gaps,
            integrity.duplicates,
            integrity.stale,
            integrity.accepted
        ),
        (4, 1, 1, 2)
    );
}
