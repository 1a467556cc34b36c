//! The sampler's rules live in `SamplerNode`, so both drivers apply the same:
//! which registers serve a due read, how many ticks a late read skipped, and
//! when to read again after no command answered.

use selftrig_runtime::messages::{Command, Registers};
use selftrig_runtime::nodes::SamplerNode;

fn regs(tick: u64) -> Registers {
    Registers {
        tick,
        ..Registers::default()
    }
}

/// A sampler whose next read is due at `tick`.
fn due_at(tick: u64) -> SamplerNode {
    let mut s = SamplerNode::new();
    let _ = s.read(&regs(0), 0, 0);
    let answered = s.apply_command(&Command {
        seq: 1,
        sample_seq: 1,
        next_tick: tick,
        ..Command::default()
    });
    assert!(answered);
    s
}

#[test]
fn only_the_due_tick_or_a_later_one_serves_a_read() {
    let s = due_at(10);
    assert!(!s.is_ready(&regs(9)));
    assert!(s.is_ready(&regs(10)) && s.is_ready(&regs(13)));
    assert_eq!((s.ticks_missed(&regs(10)), s.ticks_missed(&regs(13))), (0, 3));
}

#[test]
fn a_missing_schedule_rereads_in_lockstep_and_moves_on_in_real_time() {
    let mut lockstep = due_at(10);
    lockstep.on_schedule_timeout(None);
    assert_eq!(lockstep.next_tick(), 10, "the plant waits on this tick: read it again");
    let mut wall = due_at(10);
    wall.on_schedule_timeout(Some(25));
    assert_eq!(wall.next_tick(), 25, "read at the current tick");
    let mut early = due_at(10);
    early.on_schedule_timeout(Some(10));
    assert_eq!(early.next_tick(), 11, "never the tick just read again");
}

/// A sample the controller refuses as stale is answered at once by a
/// command without forces: the sampler reads the next tick (no timeout to
/// wait out, so no failsafe from one late sample) and the plant keeps its
/// horizon, counting the answer neither stale nor invalid.
#[test]
fn a_refused_sample_is_answered_with_the_next_read_only() {
    use selftrig_runtime::nodes::{CommandRejection, ControllerNode, PlantNode, Rejection};
    use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
    use selftrig_runtime::scenario::Scenario;
    let sc = Scenario::load("gusty-hover").unwrap();
    let spec = PolicySpec::resolve(&sc, &PolicyOverrides::default()).unwrap();
    let mut plant = PlantNode::new(&sc, sc.ticks());
    let mut sampler = SamplerNode::new();
    let mut ctrl = ControllerNode::new(&sc, &spec, 16).unwrap();
    let mut cmd = Command::default();
    // A good first activation: its horizon is in effect.
    let first = sampler.read(&plant.registers(), 0, 0);
    let m = ctrl.on_sample(&first, 0, None, &mut cmd).unwrap().m;
    plant.receive_command_now(&cmd).outcome.unwrap();
    assert!(sampler.apply_command(&cmd));
    for _ in 0..m {
        plant.step();
    }
    // The next sample reaches the controller 1 s after its read: stale.
    let late = sampler.read(&plant.registers(), 1, 1);
    let r = ctrl.on_sample(&late, 1_000_000_001, None, &mut cmd);
    assert!(matches!(r, Err(Rejection::Stale { .. })), "{r:?}");
    assert!(cmd.is_read_only() && cmd.sample_seq == late.seq);
    assert!(sampler.apply_command(&cmd), "the answer is the sampler's");
    assert_eq!(sampler.next_tick(), late.tick + 1);
    let before = *plant.command_integrity();
    assert_eq!(plant.receive_command_now(&cmd).outcome, Err(CommandRejection::NoForces));
    let after = *plant.command_integrity();
    assert_eq!(
        (after.stale, after.non_finite, after.gaps),
        (before.stale, before.non_finite, before.gaps)
    );
    assert_eq!(
        after.read_only,
        before.read_only + 1,
        "counted as an answer without forces"
    );
    assert_eq!(plant.next_read(), late.tick + 1);
    assert_eq!(plant.horizon_end(), u64::from(m), "the horizon in effect is kept");
}
