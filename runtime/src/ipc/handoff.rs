//! The plant's command hand-off between its receiver thread and its physics
//! thread: the receiver copies the valid part of each command once, from
//! shared memory into a slot of a fixed pool, and queues the slot (a
//! pointer) with its loop and arrival instant; the physics thread takes it,
//! applies it and gives the slot back. No allocation after start and no
//! 3 KB copies through the queue (a command with a 10-tick hold is 528 B
//! of valid data).

use crate::messages::Command;
use crossbeam_queue::ArrayQueue;

/// A queued command, the loop it is for and the wall time it arrived at,
/// ns (CLOCK_MONOTONIC).
pub(super) type Arrival = (Box<Command>, usize, u64);

pub(super) struct Handoff {
    free: ArrayQueue<Box<Command>>,
    queued: ArrayQueue<Arrival>,
}

impl Handoff {
    /// Room for `capacity` commands queued at once.
    pub(super) fn new(capacity: usize) -> Self {
        let free = ArrayQueue::new(capacity);
        for _ in 0..capacity {
            let _ = free.push(Box::<Command>::default());
        }
        Self {
            free,
            queued: ArrayQueue::new(capacity),
        }
    }

    /// Queue a copy of `c` (receiver thread). When every slot is queued the
    /// oldest queued command is dropped for it: returns whether one was
    /// (counted, never silent).
    pub(super) fn push(&self, c: &Command, lane: usize, arrived_ns: u64) -> bool {
        let (mut slot, dropped) = match self.free.pop() {
            Some(slot) => (slot, false),
            None => match self.queued.pop() {
                Some((slot, _, _)) => (slot, true),
                // Every slot is out with the physics thread: it holds one
                // at a time, so this needs a pool of one. Dropped, counted.
                None => return true,
            },
        };
        slot.copy_valid_from(c);
        // Cannot fail: a slot taken from the pool leaves room for it.
        let _ = self.queued.push((slot, lane, arrived_ns));
        dropped
    }

    /// The oldest queued command (physics thread).
    pub(super) fn pop(&self) -> Option<Arrival> {
        self.queued.pop()
    }

    /// Return a slot taken with [`Handoff::pop`] to the pool.
    pub(super) fn give_back(&self, slot: Box<Command>) {
        let _ = self.free.push(slot);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(seq: u64) -> Command {
        Command {
            seq,
            ticks: 2,
            ..Command::default()
        }
    }

    #[test]
    fn commands_come_out_in_order_and_slots_are_reused() {
        let h = Handoff::new(2);
        for round in 0..3 {
            assert!(!h.push(&command(2 * round), 0, 1));
            assert!(!h.push(&command(2 * round + 1), 1, 2));
            let (a, la, _) = h.pop().unwrap();
            let (b, lb, _) = h.pop().unwrap();
            assert_eq!((a.seq, la, b.seq, lb), (2 * round, 0, 2 * round + 1, 1));
            h.give_back(a);
            h.give_back(b);
            assert!(h.pop().is_none());
        }
    }

    #[test]
    fn a_full_hand_off_drops_the_oldest_and_says_so() {
        let h = Handoff::new(2);
        assert!(!h.push(&command(0), 0, 0));
        assert!(!h.push(&command(1), 0, 0));
        assert!(h.push(&command(2), 0, 0));
        assert_eq!(h.pop().unwrap().0.seq, 1);
        assert_eq!(h.pop().unwrap().0.seq, 2);
    }
}
