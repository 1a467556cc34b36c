//! [`AnswerTimeout`]: how long the sampler waits for the command answering
//! a sample before it reads again, from the round trips it measured (the
//! retransmission timer of RFC 6298, with its exponential backoff).
//!
//! A fixed timeout shorter than the round trip turns every answer stale: a
//! congested link (many vehicles through 1 Mbit/s, or a start-up burst of
//! long commands) delays answers past it, the sampler reads again, and
//! those extra samples congest the link further, until no loop gets an
//! answer in time and every vehicle stays on its failsafe. So the timeout
//! follows the measured round trip (smoothed, plus four deviations) and
//! doubles after each timeout, back to the round trip's own at the next
//! answer in time. It is never shorter than the caller's floor (half the
//! failsafe grace: a lost command on a healthy graph is still followed by
//! a fresh sample within the grace) and never longer than
//! [`AnswerTimeout::MAX_NS`].
//!
//! ```
//! use selftrig_runtime::nodes::AnswerTimeout;
//!
//! let floor = 10_000_000; // 10 ms
//! let mut t = AnswerTimeout::new();
//! assert_eq!(t.timeout_ns(floor), floor); // nothing measured yet
//! t.answered(200_000); // a 0.2 ms round trip: the floor binds
//! assert_eq!(t.timeout_ns(floor), floor);
//! t.timed_out();
//! t.timed_out();
//! assert_eq!(t.timeout_ns(floor), 4 * floor); // doubled twice
//! t.answered(200_000);
//! assert_eq!(t.timeout_ns(floor), floor); // an answer in time resets it
//! ```

/// Doublings after consecutive timeouts, at most (`AnswerTimeout::MAX_NS` caps it first
/// from a 10 ms floor).
const MAX_DOUBLINGS: u32 = 8;

/// Round-trip estimate and backoff of one loop's answers. Pure: times are
/// the caller's (ns); allocation-free.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AnswerTimeout {
    /// Smoothed round trip and its mean deviation, ns (`None`: no answer yet).
    estimate: Option<(f64, f64)>,
    /// Timeouts since the last answer in time.
    doublings: u32,
}

impl AnswerTimeout {
    /// The longest wait for an answer, ns: past it the sampler reads again
    /// whatever the link does (a vehicle on its failsafe still tries a few
    /// times a second).
    pub const MAX_NS: u64 = 500_000_000;

    /// Nothing measured, no backoff.
    pub fn new() -> Self {
        Self::default()
    }

    /// An answer came `rtt_ns` after its sample was sent (RFC 6298 2.2-2.3:
    /// gains 1/8 and 1/4); the backoff ends.
    pub fn answered(&mut self, rtt_ns: u64) {
        let r = rtt_ns as f64;
        self.estimate = Some(match self.estimate {
            None => (r, r / 2.0),
            Some((srtt, var)) => (0.875 * srtt + 0.125 * r, 0.75 * var + 0.25 * (srtt - r).abs()),
        });
        self.doublings = 0;
    }

    /// No answer came in time: the next wait is twice as long.
    pub fn timed_out(&mut self) {
        self.doublings = (self.doublings + 1).min(MAX_DOUBLINGS);
    }

    /// How long to wait for the next answer, ns: the round trip plus four
    /// deviations, at least `floor_ns`, doubled per timeout, at most
    /// [`Self::MAX_NS`] (or `floor_ns`, if that is longer).
    pub fn timeout_ns(&self, floor_ns: u64) -> u64 {
        let measured = self.estimate.map_or(0.0, |(srtt, var)| srtt + 4.0 * var);
        let base = measured.max(floor_ns as f64);
        let backed_off = base * f64::from(1u32 << self.doublings);
        backed_off.min(Self::MAX_NS.max(floor_ns) as f64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FLOOR: u64 = 10_000_000;

    #[test]
    fn a_round_trip_longer_than_the_floor_sets_the_timeout() {
        let mut t = AnswerTimeout::new();
        // A congested link: answers 50 ms after their samples, steadily.
        for _ in 0..50 {
            t.answered(50_000_000);
        }
        let timeout = t.timeout_ns(FLOOR);
        assert!(timeout > 50_000_000 && timeout < 60_000_000, "{timeout}");
        // Jitter widens it: four deviations above the mean.
        let mut j = AnswerTimeout::new();
        for k in 0..50 {
            j.answered(if k % 2 == 0 { 30_000_000 } else { 70_000_000 });
        }
        assert!(j.timeout_ns(FLOOR) > 100_000_000, "{}", j.timeout_ns(FLOOR));
    }

    #[test]
    fn timeouts_back_off_to_the_cap_and_an_answer_resets_them() {
        let mut t = AnswerTimeout::new();
        let mut last = t.timeout_ns(FLOOR);
        for _ in 0..20 {
            t.timed_out();
            let next = t.timeout_ns(FLOOR);
            assert!(next >= last && next <= AnswerTimeout::MAX_NS, "{last} -> {next}");
            last = next;
        }
        assert_eq!(last, AnswerTimeout::MAX_NS);
        t.answered(100_000);
        assert_eq!(t.timeout_ns(FLOOR), FLOOR);
    }

    #[test]
    fn a_floor_above_the_cap_still_binds() {
        // Sim clock waits a second for an answer.
        let t = AnswerTimeout::new();
        assert_eq!(t.timeout_ns(1_000_000_000), 1_000_000_000);
    }
}
