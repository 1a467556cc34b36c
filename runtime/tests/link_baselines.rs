//! The two node rules a network-facing baseline needs: a controller that
//! commands a longer horizon than its hold (the delay-tolerant periodic),
//! and the plant's choice for a command that arrives after its horizon.

use selftrig_runtime::messages::Command;
use selftrig_runtime::nodes::{ActuatorMode, CommandRejection, ControllerNode, PlantNode, SamplerNode};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{LateCommands, PolicyKind, Scenario};

fn command(seq: u64, first_tick: u64, ticks: u32) -> Command {
    let mut c = Command {
        seq,
        first_tick,
        ticks,
        ..Command::default()
    };
    for (j, f) in c.forces.iter_mut().enumerate() {
        *f = [j as f64; 6];
    }
    c
}

fn plant_at_tick(late: LateCommands, tick: u64) -> PlantNode {
    let mut sc = Scenario::load("paper-helix").unwrap();
    sc.duration_s = 0.2;
    sc.graph.late_commands = late;
    let mut plant = PlantNode::new(&sc, sc.ticks());
    let _ = plant.receive_command_now(&command(1, 0, 10));
    for _ in 0..tick {
        plant.step();
    }
    plant
}

#[test]
fn a_late_command_is_refused_or_held_within_the_grace_as_configured() {
    // Grace 20 ms = 10 ticks. At tick 15 a command for ticks 2..12 has ended
    // 3 ticks ago: refused as stale by default, the hold under `hold`.
    let mut refuse = plant_at_tick(LateCommands::Refuse, 15);
    let r = refuse.receive_command_now(&command(2, 2, 10));
    assert_eq!(r.outcome, Err(CommandRejection::Stale));

    let mut hold = plant_at_tick(LateCommands::Hold, 15);
    let r = hold.receive_command_now(&command(2, 2, 10));
    assert!(r.outcome.is_ok(), "{r:?}");
    hold.step();
    assert_eq!(hold.mode(), ActuatorMode::Hold);
    // The freshest command's last force, not the older one's.
    assert_eq!(hold.current_force()[0], 9.0);

    // Past the grace it is stale under either rule: the failsafe has the vehicle.
    let mut late = plant_at_tick(LateCommands::Hold, 30);
    let r = late.receive_command_now(&command(2, 2, 10));
    assert_eq!(r.outcome, Err(CommandRejection::Stale));
}

fn activate(horizon: Option<usize>) -> Command {
    let sc = Scenario::load("paper-helix").unwrap();
    let spec = PolicySpec::resolve(
        &sc,
        &PolicyOverrides {
            kind: Some(PolicyKind::Periodic),
            interval_ticks: Some(1),
            horizon_ticks: horizon,
            ..Default::default()
        },
    )
    .unwrap();
    let mut controller = ControllerNode::new(&sc, &spec, 16).unwrap();
    let plant = PlantNode::new(&sc, sc.ticks());
    let sample = SamplerNode::new().read(&plant.registers(), 0, 0);
    let mut cmd = Command::default();
    controller.on_sample(&sample, 0, None, &mut cmd).unwrap();
    cmd
}

#[test]
fn a_delay_tolerant_periodic_commands_its_horizon_and_samples_every_tick() {
    let plain = activate(None);
    let long = activate(Some(10));
    assert_eq!((plain.ticks, long.ticks), (1, 10));
    // It still samples at its interval: the next read is one tick on.
    assert_eq!(plain.next_tick, long.next_tick);
    assert_eq!(long.next_tick, long.first_tick + 1);
    // Its first tick is the plain command's.
    assert_eq!(plain.forces[0], long.forces[0]);
    assert!(long.forces[..10].iter().flatten().all(|f| f.is_finite()));
}

#[test]
fn a_horizon_past_the_longest_command_is_refused_with_its_name() {
    let sc = Scenario::load("paper-helix").unwrap();
    let e = PolicySpec::resolve(
        &sc,
        &PolicyOverrides {
            horizon_ticks: Some(10_000),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("--horizon 10000"), "{e}");
}
