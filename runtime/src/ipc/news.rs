//! Which loops' subscribers a woken node looks at. A doorbell rings once
//! for many loops (`ports::Doorbell`), so a woken reader does not know which
//! loops have a message; looking at all N costs N receives (a few hundred
//! ns each) on every wake-up. But a loop's next message cannot come before
//! the tick its last command named: the sampler reads no earlier than that
//! tick, and its sample and the command answering it come after the read.
//! So a wake-up looks only at the loops whose named tick has come, and at
//! every loop every [`FULL_LOOK_NS`], for what that rule does not see (a
//! restarted sampler reads at once; a loop's first message).

use crate::clock::now_ns;

/// How often a woken reader looks at every loop whatever their named ticks.
pub(super) const FULL_LOOK_NS: u64 = 10_000_000;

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

    /// What this wake-up looks at.
    pub(super) fn look(&mut self) -> Look {
        let Some((t0, dt)) = self.clock else {
            return Look::All;
        };
        let now = now_ns();
        if now >= self.next_full_ns {
            self.next_full_ns = now + FULL_LOOK_NS;
            return Look::All;
        }
        Look::DueBy(now.saturating_sub(t0) / dt + EARLY_TICKS)
    }

    /// Whether `look` includes loop `i`.
    pub(super) fn includes(&self, look: Look, i: usize) -> bool {
        match look {
            Look::All => true,
            Look::DueBy(tick) => self.named[i] <= tick,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loop_is_looked_at_once_its_named_tick_has_come() {
        let mut news = News::new(3);
        assert_eq!(news.look(), Look::All, "before the start: every loop");
        // Tick 5 started 1 ms ago (2 ms ticks).
        let t0 = now_ns() - 11_000_000;
        news.start(t0, 2_000_000);
        assert_eq!(news.look(), Look::All, "the first look after the start is a full one");
        news.named(0, 5);
        news.named(1, 6);
        news.named(2, 40);
        let look = news.look();
        let Look::DueBy(tick) = look else {
            panic!("a full look again within {FULL_LOOK_NS} ns: {look:?}")
        };
        assert!(tick >= 5, "tick {tick}");
        assert!(news.includes(look, 0));
        assert!(news.includes(look, 1), "tick 6 is {EARLY_TICKS} tick away at most");
        assert!(!news.includes(look, 2), "tick 40 has not come");
        assert!(news.includes(Look::All, 2));
    }
}
