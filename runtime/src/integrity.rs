//! Message integrity: per-stream sequence checking (gaps, duplicates,
//! publisher restarts) and counts of rejected messages (stale, non-finite).
//! A rejected message never reaches the actuators.

use serde::{Deserialize, Serialize};

/// Counters of one received stream, as reported under `integrity` in summary.json.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamIntegrity {
    /// Messages that passed every check and were acted on.
    pub accepted: u64,
    /// Messages missing between two received ones (sequence jumps).
    pub gaps: u64,
    /// Messages with a sequence number already seen (or older).
    pub duplicates: u64,
    /// Messages too old to act on.
    pub stale: u64,
    /// Messages carrying NaN or infinity, or an invalid horizon.
    pub non_finite: u64,
    /// Times the publisher came back with a new generation.
    pub publisher_restarts: u64,
    /// Commands without forces, answering a refused sample (plant): taken
    /// for their next read only, neither applied nor an error.
    #[serde(default)]
    pub read_only: u64,
    #[serde(skip)]
    last: Option<(u32, u64)>,
}

impl std::ops::AddAssign for StreamIntegrity {
    /// Counters of several streams of one kind together (the loops of a graph).
    fn add_assign(&mut self, o: Self) {
        self.accepted += o.accepted;
        self.gaps += o.gaps;
        self.duplicates += o.duplicates;
        self.stale += o.stale;
        self.non_finite += o.non_finite;
        self.publisher_restarts += o.publisher_restarts;
        self.read_only += o.read_only;
    }
}

/// What to do with a received message, by its (epoch, seq).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    /// Newer than the last one; `missed` messages of the same publisher
    /// generation were skipped in between (a gap).
    Fresh {
        /// Sequence numbers skipped since the last message.
        missed: u64,
    },
    /// Seen before, or older.
    Duplicate,
}

impl StreamIntegrity {
    /// Check `(epoch, seq)` against the last accepted message; counts gaps.
    /// Call `accept` once the message passed every other check too.
    pub fn check(&mut self, epoch: u32, seq: u64) -> SeqVerdict {
        match self.last {
            Some((e, s)) if e == epoch && seq <= s => {
                self.duplicates += 1;
                SeqVerdict::Duplicate
            }
            Some((e, _)) if epoch < e => {
                self.duplicates += 1;
                SeqVerdict::Duplicate
            }
            Some((e, s)) => {
                let missed = if e == epoch {
                    seq - s - 1
                } else {
                    self.publisher_restarts += 1;
                    0
                };
                self.gaps += missed;
                SeqVerdict::Fresh { missed }
            }
            None => SeqVerdict::Fresh { missed: 0 },
        }
    }

    /// Record `(epoch, seq)` as accepted (or as consumed, even when rejected
    /// for its content, so it is not counted again as a gap).
    pub fn consume(&mut self, epoch: u32, seq: u64, accepted: bool) {
        self.last = Some((epoch, seq));
        if accepted {
            self.accepted += 1;
        }
    }

    /// Messages lost or corrupted on this stream (late ones are not lost:
    /// see `stale`).
    pub fn lost_or_corrupt(&self) -> u64 {
        self.gaps + self.duplicates + self.non_finite
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_gaps_duplicates_and_restarts() {
        let mut s = StreamIntegrity::default();
        for seq in [1, 2, 3] {
            assert_eq!(s.check(0, seq), SeqVerdict::Fresh { missed: 0 });
            s.consume(0, seq, true);
        }
        assert_eq!(s.check(0, 3), SeqVerdict::Duplicate);
        assert_eq!(s.check(0, 2), SeqVerdict::Duplicate);
        assert_eq!(s.check(0, 6), SeqVerdict::Fresh { missed: 2 });
        s.consume(0, 6, true);
        assert_eq!(s.gaps, 2);
        assert_eq!(
            s.check(1, 1),
            SeqVerdict::Fresh { missed: 0 },
            "a restarted publisher starts over"
        );
        s.consume(1, 1, true);
        assert_eq!(s.publisher_restarts, 1);
        assert_eq!(s.check(0, 7), SeqVerdict::Duplicate, "an older generation is stale");
        assert_eq!((s.accepted, s.duplicates, s.gaps), (5, 3, 2));
    }
}
