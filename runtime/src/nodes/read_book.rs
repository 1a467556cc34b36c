//! [`ReadBook`]: the reads every loop of one controller has booked, tick by
//! tick, so that a loop among many can put its next read where few others
//! are (`--spread`, beyond the paper).
//!
//! The trigger gives the longest hold that is safe; any shorter hold is
//! safe too (the paper's test holds for every step up to m, and a budget
//! met for m ticks is met for fewer). Loops that share a controller drift
//! into phase: a late wake-up serves every loop due during it in the same
//! tick, and calm loops then hold M_max from that same tick on, so the
//! worst tick serves most of them at once. With a spread share `s`, a hold
//! of m ticks may be shortened to any m' in `[m - floor(s m), m]`: the one
//! whose tick the fewest loops have booked, the longest on a tie. It costs
//! at most a share `s` more samples and spreads the loops' phases within a
//! few holds.
//!
//! ```
//! use selftrig_runtime::nodes::ReadBook;
//!
//! let mut book = ReadBook::new();
//! // Three loops already read at tick 150, none at 149 or before.
//! for _ in 0..3 {
//!     book.book(150);
//! }
//! // A loop sampled at tick 100 may hold 50 ticks, or 40 with a 20 % share:
//! assert_eq!(book.choose(100, 50, 0.2), 49); // the longest hold on a free tick
//! // A short hold is left as it is (a share of 2 ticks is no whole tick).
//! assert_eq!(book.choose(100, 2, 0.2), 2);
//! // Without a share nothing moves.
//! assert_eq!(book.choose(100, 50, 0.0), 50);
//! ```

use crate::messages::MAX_HORIZON;

/// Ticks the book covers: a power of two above the longest hold, so that a
/// booked read is still in the book when it is unbooked (a loop unbooks its
/// read when it samples, within a few ticks of it).
const RING: usize = (2 * MAX_HORIZON).next_power_of_two();

/// How many loops have booked a read at each of the next 128 ticks (`RING`).
/// Fixed size, allocation-free; pure (no clock: ticks are the loops' own).
#[derive(Debug, Clone)]
pub struct ReadBook {
    booked: [u32; RING],
}

impl Default for ReadBook {
    fn default() -> Self {
        Self::new()
    }
}

impl ReadBook {
    /// An empty book.
    pub fn new() -> Self {
        Self { booked: [0; RING] }
    }

    fn slot(tick: u64) -> usize {
        (tick % RING as u64) as usize
    }

    /// One more loop reads at `tick`.
    pub fn book(&mut self, tick: u64) {
        self.booked[Self::slot(tick)] += 1;
    }

    /// A loop that had booked `tick` reads elsewhere, or has read.
    pub fn unbook(&mut self, tick: u64) {
        let c = &mut self.booked[Self::slot(tick)];
        *c = c.saturating_sub(1);
    }

    /// Loops booked at `tick`.
    pub fn at(&self, tick: u64) -> u32 {
        self.booked[Self::slot(tick)]
    }

    /// The hold for a loop sampled at `tick` whose trigger allows `m` ticks,
    /// shortened by at most `share` of `m` (whole ticks, never below 1) to
    /// the tick with the fewest reads booked; the longest such hold on a tie.
    pub fn choose(&self, tick: u64, m: u32, share: f64) -> u32 {
        let cut = (f64::from(m) * share.clamp(0.0, 1.0)).floor() as u32;
        let shortest = m.saturating_sub(cut).max(1);
        let mut best = m;
        for h in (shortest..m).rev() {
            if self.at(tick + u64::from(h)) < self.at(tick + u64::from(best)) {
                best = h;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Loops that all start in phase and hold 50 ticks spread over the
    /// phases within a few holds, with a 20 % share: the worst tick
    /// serves a few of them instead of all.
    #[test]
    fn loops_in_phase_spread_out_within_a_few_holds() {
        const LOOPS: usize = 64;
        let mut book = ReadBook::new();
        let mut next = [0u64; LOOPS];
        for n in &next {
            book.book(*n);
        }
        let mut reads = 0u64;
        let mut worst_late = 0usize;
        for tick in 0..2_000u64 {
            let due: Vec<usize> = (0..LOOPS).filter(|&i| next[i] == tick).collect();
            if tick >= 1_000 {
                worst_late = worst_late.max(due.len());
            }
            for i in due {
                reads += 1;
                book.unbook(tick);
                let m = book.choose(tick, 50, 0.2);
                assert!((40..=50).contains(&m), "hold {m}");
                next[i] = tick + u64::from(m);
                book.book(next[i]);
            }
        }
        // All 64 read in one tick at first; perfectly spread over 40-50
        // phases, 2 would. The greedy choice, one loop at a time, gets
        // within a few of that.
        assert!(worst_late <= LOOPS / 16, "{worst_late} loops read in one tick");
        // The cost: holds a little shorter than 50 ticks on average.
        let mean_hold = (LOOPS as f64 * 2_000.0) / reads as f64;
        eprintln!("mean hold {mean_hold:.1} ticks, worst tick {worst_late} loops");
        assert!(mean_hold >= 45.0, "mean hold {mean_hold:.1} ticks");
    }

    /// Without spreading, loops in phase stay in phase (what the book fixes).
    #[test]
    fn without_a_share_loops_in_phase_stay_in_phase() {
        let mut book = ReadBook::new();
        for _ in 0..8 {
            book.book(0);
        }
        assert_eq!(book.choose(0, 50, 0.0), 50);
        assert_eq!(book.choose(0, 1, 0.5), 1);
    }

    /// A read far in the past no longer counts once unbooked; counts never
    /// go below zero.
    #[test]
    fn unbooking_frees_the_tick_and_never_underflows() {
        let mut book = ReadBook::new();
        book.book(7);
        assert_eq!(book.at(7), 1);
        book.unbook(7);
        book.unbook(7);
        assert_eq!(book.at(7), 0);
        assert_eq!(book.at(7 + RING as u64), 0);
    }
}
