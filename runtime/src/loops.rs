//! Many control loops in one graph (`--loops N`): what each loop flies and
//! where its records go.
//!
//! Every loop is an independent vehicle with its own plant state, sampler
//! and controller state, but they share the three processes: the plant
//! process integrates all N vehicles on one tick grid, the sampler process
//! serves N sensor streams and the controller process runs N control laws,
//! each event-driven over all its inputs. So all loops share the scenario's
//! tick and duration; with a seed ([`LoopSpec::seed`]) each loop gets its own
//! gust schedule, drawn from the scenario's.
//!
//! ```
//! use selftrig_runtime::loops::LoopSpec;
//! use selftrig_runtime::scenario::Scenario;
//!
//! let base = Scenario::load("gusty-hover").unwrap();
//! let spec = LoopSpec::new(4, Some(7)).unwrap();
//! let a = spec.scenario_of(&base, 1);
//! let b = spec.scenario_of(&base, 2);
//! assert_ne!(a.gusts[0].start_s, b.gusts[0].start_s);
//! assert_eq!(spec.scenario_of(&base, 1).gusts[0].start_s, a.gusts[0].start_s);
//! assert_eq!(spec.dir(std::path::Path::new("runs/x"), 3), std::path::Path::new("runs/x/loop3"));
//! ```

use crate::family::SplitMix;
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The most loops one graph may host (the per-process event multiplexer and
/// the services' names are sized for it; capacity runs stop far below).
pub const MAX_LOOPS: u32 = 256;

/// How far a seeded loop's gust may move from the scenario's, s.
pub const GUST_SHIFT_S: f64 = 0.5;
/// A seeded loop's gust strength, as a factor of the scenario's: uniform in this range.
pub const GUST_SCALE: (f64, f64) = (0.8, 1.2);

/// How many loops a graph hosts and how their scenarios differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopSpec {
    count: u32,
    /// With a seed, loop i's gusts are the scenario's, each moved by up to
    /// [`GUST_SHIFT_S`] and scaled within [`GUST_SCALE`], drawn from seed
    /// `seed + i`; without one every loop flies the scenario as it is.
    pub seed: Option<u64>,
}

impl Default for LoopSpec {
    fn default() -> Self {
        Self { count: 1, seed: None }
    }
}

/// A loop count outside 1..=[`MAX_LOOPS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("--loops must be 1 to {MAX_LOOPS}, got {0}")]
pub struct LoopCountError(pub u64);

impl LoopSpec {
    /// `count` loops (1..=[`MAX_LOOPS`]), their gusts drawn from `seed`.
    pub fn new(count: u64, seed: Option<u64>) -> Result<Self, LoopCountError> {
        if (1..=u64::from(MAX_LOOPS)).contains(&count) {
            Ok(Self {
                count: count as u32,
                seed,
            })
        } else {
            Err(LoopCountError(count))
        }
    }

    /// How many loops.
    pub fn count(&self) -> usize {
        self.count as usize
    }

    /// One loop: the layout of every single-loop run (records in the run
    /// directory itself, services directly under the run prefix).
    pub fn is_single(&self) -> bool {
        self.count == 1
    }

    /// The scenario loop `i` flies.
    pub fn scenario_of(&self, base: &Scenario, i: usize) -> Scenario {
        let mut s = base.clone();
        let Some(seed) = self.seed else { return s };
        let mut rng = SplitMix(seed.wrapping_add(i as u64));
        for g in &mut s.gusts {
            let latest = (base.duration_s - g.duration_s).max(0.0);
            g.start_s = (g.start_s + rng.uniform(-GUST_SHIFT_S, GUST_SHIFT_S)).clamp(0.0, latest);
            let k = rng.uniform(GUST_SCALE.0, GUST_SCALE.1);
            g.angular = g.angular.map(|a| a * k);
            g.linear = g.linear.map(|a| a * k);
        }
        if self.count > 1 {
            s.description = format!(
                "{} (loop {i} of {}, seed {})",
                s.description,
                self.count,
                seed + i as u64
            );
        }
        s
    }

    /// Where loop `i` writes its records: the run directory for a single
    /// loop, `DIR/loop<i>/` for several.
    pub fn dir(&self, run_dir: &Path, i: usize) -> PathBuf {
        if self.is_single() {
            run_dir.to_path_buf()
        } else {
            run_dir.join(format!("loop{i}"))
        }
    }
}
