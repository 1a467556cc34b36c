//! Which loops' subscribers a woken node looks at. A doorbell rings once
//! for many loops (`ports::Doorbell`), and with each ring it publishes its
//! [`Roll`]: the loops whose messages the ring announces. A woken reader
//! looks at those loops alone, not at all N (a receive costs about a
//! microsecond; most loops have nothing on most wake-ups).
//!
//! Where no roll is heard (a reader that spins instead of waiting, `--wait
//! busy`), a loop's next message cannot come before the tick its last
//! command named: the sampler reads no earlier than that tick, and its
//! sample and the command answering it come after the read. So such a
//! look takes the loops whose named tick has come, and every loop is
//! looked at every [`FULL_LOOK_NS`], for what that rule cannot see (a
//! restarted sampler's read off its schedule). Rolls are numbered, so a
//! reader that hears them sees a lost one (a full buffer, a restarted
//! writer beginning again at 0) and looks at every loop at once; it looks
//! at every loop anyway each [`ROLLED_FULL_LOOK_NS`], for a message no
//! ring announced. (That look is an empty receive on every loop's
//! subscriber, memory not touched since the last one: several
//! microseconds a loop on the development VM.)

use crate::clock::now_ns;
use crate::loops::MAX_LOOPS;
use iceoryx2::prelude::ZeroCopySend;

/// Words of a [`Roll`]'s bit set: one bit per loop.
const ROLL_WORDS: usize = (MAX_LOOPS as usize).div_ceil(64);

/// The loops whose messages one ring of a doorbell announces, published
/// beside the ring (`<stream>.roll`), numbered so that a reader sees when
/// one was lost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub(crate) struct Roll {
    /// Rolls the doorbell published before this one.
    pub seq: u64,
    loops: [u64; ROLL_WORDS],
}

impl Roll {
    /// Loop `i` has a message (a loop past [`MAX_LOOPS`] cannot exist).
    pub(crate) fn insert(&mut self, i: usize) {
        if let Some(w) = self.loops.get_mut(i / 64) {
            *w |= 1 << (i % 64);
        }
    }

    pub(crate) fn contains(&self, i: usize) -> bool {
        self.loops.get(i / 64).is_some_and(|w| w & (1 << (i % 64)) != 0)
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.loops.iter().all(|&w| w == 0)
    }

    /// The loops of `self` or `other`.
    pub(crate) fn union(&mut self, other: &Roll) {
        for (a, b) in self.loops.iter_mut().zip(&other.loops) {
            *a |= b;
        }
    }

    /// No loop (the sequence number stays).
    pub(crate) fn clear(&mut self) {
        self.loops = [0; ROLL_WORDS];
    }
}

/// What the rolls a woken reader drained say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Heard {
    /// These loops have messages (and no others, as far as the rings go).
    Loops(Roll),
    /// A roll was lost (its number skipped): any loop may have a message.
    Lost,
}

/// How often a woken reader that hears no rolls looks at every loop
/// whatever their named ticks.
pub(super) const FULL_LOOK_NS: u64 = 10_000_000;

/// How often a woken reader that hears rolls looks at every loop whatever
/// they said (a lost roll makes the next look a full one at once).
pub(super) const ROLLED_FULL_LOOK_NS: u64 = 100_000_000;

/// A loop is looked at from this many ticks before its named tick: the
/// reader's clock may run behind the sampler's (a ground's estimate of a
/// vehicle's clock over a link is off by up to a fraction of the round
/// trip), and a loop skipped by mistake waits for the next full look.
pub(super) const EARLY_TICKS: u64 = 1;

/// The ticks each loop's last command named, and the clock that says which
/// have come.
pub(super) struct News {
    named: Vec<u64>,
    /// Start of tick 0 and the tick, ns; `None` before the start (and in
    /// lockstep, where every wake-up looks at every loop).
    clock: Option<(u64, u64)>,
    next_full_ns: u64,
}

/// What one wake-up looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Look {
    /// Every loop.
    All,
    /// The loops whose named tick is at most this one.
    DueBy(u64),
    /// The loops a roll named.
    Rolled(Roll),
}

impl News {
    /// `loops` loops, every one looked at until [`News::start`].
    pub(super) fn new(loops: usize) -> Self {
        Self {
            named: vec![0; loops],
            clock: None,
            next_full_ns: 0,
        }
    }

    /// Real time from `t0_ns`, ticks of `dt_ns`.
    pub(super) fn start(&mut self, t0_ns: u64, dt_ns: u64) {
        self.clock = Some((t0_ns, dt_ns.max(1)));
    }

    /// Loop `i`'s last command named tick `next_tick`.
    pub(super) fn named(&mut self, i: usize, next_tick: u64) {
        self.named[i] = next_tick;
    }

    /// What this wake-up looks at, given what its doorbell's rolls said
    /// (`None`: a reader that heard no rolls, spinning instead of waiting).
    pub(super) fn look(&mut self, heard: Option<Heard>) -> Look {
        let Some((t0, dt)) = self.clock else {
            return Look::All;
        };
        let now = now_ns();
        if now >= self.next_full_ns || heard == Some(Heard::Lost) {
            let period = match heard {
                Some(_) => ROLLED_FULL_LOOK_NS,
                None => FULL_LOOK_NS,
            };
            self.next_full_ns = now + period;
            return Look::All;
        }
        match heard {
            Some(Heard::Loops(roll)) => Look::Rolled(roll),
            _ => Look::DueBy(now.saturating_sub(t0) / dt + EARLY_TICKS),
        }
    }

    /// Whether `look` includes loop `i`.
    pub(super) fn includes(&self, look: Look, i: usize) -> bool {
        match look {
            Look::All => true,
            Look::DueBy(tick) => self.named[i] <= tick,
            Look::Rolled(roll) => roll.contains(i),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loop_is_looked_at_once_its_named_tick_has_come() {
        let mut news = News::new(3);
        assert_eq!(news.look(None), Look::All, "before the start: every loop");
        // Tick 5 started 1 ms ago (2 ms ticks).
        let t0 = now_ns() - 11_000_000;
        news.start(t0, 2_000_000);
        assert_eq!(
            news.look(None),
            Look::All,
            "the first look after the start is a full one"
        );
        news.named(0, 5);
        news.named(1, 6);
        news.named(2, 40);
        let look = news.look(None);
        let Look::DueBy(tick) = look else {
            panic!("a full look again within {FULL_LOOK_NS} ns: {look:?}")
        };
        assert!(tick >= 5, "tick {tick}");
        assert!(news.includes(look, 0));
        assert!(news.includes(look, 1), "tick 6 is {EARLY_TICKS} tick away at most");
        assert!(!news.includes(look, 2), "tick 40 has not come");
        assert!(news.includes(Look::All, 2));
    }

    #[test]
    fn a_heard_roll_names_the_loops_looked_at_and_a_lost_one_every_loop() {
        let mut news = News::new(200);
        news.start(now_ns(), 2_000_000);
        assert_eq!(news.look(None), Look::All, "the first look is a full one");
        let mut roll = Roll::default();
        assert!(roll.is_empty());
        for i in [0, 63, 64, 199] {
            roll.insert(i);
        }
        let look = news.look(Some(Heard::Loops(roll)));
        assert_eq!(look, Look::Rolled(roll));
        let looked: Vec<usize> = (0..200).filter(|&i| news.includes(look, i)).collect();
        assert_eq!(looked, [0, 63, 64, 199]);
        assert_eq!(news.look(Some(Heard::Lost)), Look::All);
        let mut other = Roll::default();
        other.insert(5);
        other.union(&roll);
        assert!(other.contains(5) && other.contains(199) && !other.contains(6));
        other.clear();
        assert!(other.is_empty());
    }

    #[test]
    fn a_reader_that_hears_rolls_looks_at_every_loop_less_often() {
        let mut news = News::new(4);
        let before = now_ns();
        news.start(before, 2_000_000);
        assert_eq!(news.look(Some(Heard::Lost)), Look::All);
        assert!(
            news.next_full_ns >= before + ROLLED_FULL_LOOK_NS,
            "a rolled reader's next full look is {ROLLED_FULL_LOOK_NS} ns away"
        );
        let mut spinning = News::new(4);
        spinning.start(before, 2_000_000);
        assert_eq!(spinning.look(None), Look::All);
        let after = now_ns();
        assert!(
            spinning.next_full_ns <= after + FULL_LOOK_NS,
            "a reader without rolls looks at every loop each {FULL_LOOK_NS} ns"
        );
    }
}
