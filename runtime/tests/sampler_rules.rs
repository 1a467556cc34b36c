//! The sampler's rules live in `SamplerNode`, so both drivers apply the same:
//! which registers serve a due read, how many ticks a late read skipped, and
//! when to read again after a schedule never came.

use selftrig_runtime::messages::{Registers, Schedule};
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
    let answered = s.apply_schedule(&Schedule {
        seq: 1,
        sample_seq: 1,
        next_tick: tick,
        ..Schedule::default()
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
