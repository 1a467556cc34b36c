//! The command latencies a recorded run measured, drawn again, one per
//! sample, to fly "what if" in lockstep on the same machine
//! (`selftrig replay DIR --policy P`, `selftrig sim --latency-from DIR`).
//!
//! A delay is what the plant's `command_apply_delay` measures: from the start
//! of a command's sampled tick to its arrival at the plant. It is read from
//! every receipt in `record/plant.iox2` of every loop, accepted or stale (a
//! stale command is the tail of the same distribution, left out it would
//! flatter the machine); refused samples' answers, duplicates and non-finite
//! commands carry no forces to delay and are left out.

use super::files::read_all;
use super::plant_log::ARRIVAL_NOW;
use super::rebuild::{load_config, ReplayError};
use super::{PlantEvent, EVENT_RECEIPT, PLANT_FILE, RECORD_DIR};
use crate::family::SplitMix;
use std::path::Path;

/// Receipt outcomes whose command had forces to play (accepted, stale).
const DELAYED_OUTCOMES: [u32; 2] = [0, 3];

/// Every command delay of a recorded run, ns, sorted.
#[derive(Debug, Clone)]
pub struct RecordedDelays {
    sorted_ns: Vec<u64>,
}

impl RecordedDelays {
    /// The delays recorded in run directory `dir` (every loop).
    pub fn load(dir: &Path) -> Result<Self, ReplayError> {
        let (cfg, scenario) = load_config(dir)?;
        let dt_ns = (scenario.control.dt_s * 1e9).round() as u64;
        let mut sorted_ns = Vec::new();
        for i in 0..cfg.loops.count() {
            let record = cfg.loops.dir(dir, i).join(RECORD_DIR);
            if !record.is_dir() {
                return Err(ReplayError::NotRecorded(dir.to_path_buf()));
            }
            let (_, events) = read_all::<PlantEvent>(&record.join(PLANT_FILE))?;
            sorted_ns.extend(events.iter().filter_map(|(_, e)| delay_of(e, dt_ns)));
        }
        Self::from_ns(sorted_ns).ok_or_else(|| ReplayError::Config {
            path: dir.join(RECORD_DIR).join(PLANT_FILE),
            what: "no command with forces reached the plant: no delay to draw from".into(),
        })
    }

    /// These delays, ns (none: `None`).
    pub fn from_ns(mut delays_ns: Vec<u64>) -> Option<Self> {
        if delays_ns.is_empty() {
            return None;
        }
        delays_ns.sort_unstable();
        Some(Self { sorted_ns: delays_ns })
    }

    /// How many delays were recorded.
    pub fn len(&self) -> usize {
        self.sorted_ns.len()
    }

    /// Never: a run without delays is refused.
    pub fn is_empty(&self) -> bool {
        self.sorted_ns.is_empty()
    }

    /// The `q`-quantile (0..=1), ns.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        let last = self.sorted_ns.len() - 1;
        self.sorted_ns[((q.clamp(0.0, 1.0) * last as f64).round() as usize).min(last)]
    }

    /// A deterministic stream of draws from these delays, from `seed`.
    pub fn draws(&self, seed: u64) -> DelayDraws {
        DelayDraws {
            sorted_ns: self.sorted_ns.clone().into_boxed_slice(),
            rng: SplitMix(seed),
        }
    }
}

/// The delay of one receipt after the start of its sampled tick, ns.
fn delay_of(e: &PlantEvent, dt_ns: u64) -> Option<u64> {
    if e.kind != EVENT_RECEIPT || !DELAYED_OUTCOMES.contains(&e.outcome) {
        return None;
    }
    if e.arrival_ns == ARRIVAL_NOW {
        // A lockstep record: the modelled latency, as the plant applied it.
        return (e.outcome == 0).then_some(e.delay_ns);
    }
    Some(e.arrival_ns.saturating_sub(e.first_tick.saturating_mul(dt_ns)))
}

/// Delays drawn uniformly, with replacement, from a recorded run's: the
/// empirical distribution, one draw per command. Drawing allocates nothing.
pub struct DelayDraws {
    sorted_ns: Box<[u64]>,
    rng: SplitMix,
}

impl DelayDraws {
    /// The next delay, ns.
    pub fn next_ns(&mut self) -> u64 {
        // Multiply-shift: uniform in 0..len without a division's bias to speak of.
        let i = ((self.rng.next_u64() >> 32) * self.sorted_ns.len() as u64) >> 32;
        self.sorted_ns[i as usize]
    }
}
