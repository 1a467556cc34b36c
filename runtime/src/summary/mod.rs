//! summary.json: one typed layout shared by every writer (the in-process
//! driver, the graph launcher) and every reader (the report, sweeps, tests).
//!
//! A run's summary is its [`Summary`] core (scenario, policy, samples and
//! tracking windows, the same for every driver); a graph run adds
//! [`GraphFacts`] (messaging, CPU, latency, integrity, real-time and
//! supervision facts from each node) in a [`GraphSummary`]. [`RunSummary`]
//! reads either back and refuses a file of another [`SUMMARY_SCHEMA`].
//!
//! ```
//! use selftrig_runtime::{inproc, policy::{PolicyOverrides, PolicySpec}, scenario::Scenario};
//! use selftrig_runtime::summary::RunSummary;
//!
//! let mut scenario = Scenario::load("paper-helix").unwrap();
//! scenario.duration_s = 0.1;
//! let policy = PolicySpec::resolve(&scenario, &PolicyOverrides::default()).unwrap();
//! let run = inproc::simulate(&scenario, &policy).unwrap();
//! let text = serde_json::to_string(&run.summary).unwrap();
//! let back = RunSummary::parse(&text).unwrap();
//! assert_eq!(back.core().samples, run.summary.samples);
//! assert!(back.graph().is_none());
//! ```

mod graph;
mod link;
mod tracking;

pub use graph::*;
pub use link::*;
pub use tracking::*;

use crate::policy::PolicySpec;
use crate::scenario::{ActuationKind, Scenario};
use serde::{Deserialize, Serialize};

/// Version of summary.json's layout. Bump it when a field changes meaning,
/// type or place, so a reader never misreads a file of another build.
pub const SUMMARY_SCHEMA: u32 = 2;

/// The names of the tracking windows, in display order: the whole run,
/// `[settle_s, onset_s)` and `[onset_s, end]`.
pub const WINDOWS: [&str; 3] = ["all", "steady", "perturbed"];

/// Which driver ran the loop, and on which clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RunClock {
    /// One thread, lockstep (`selftrig sim`, sweeps, evaluations).
    #[serde(rename = "inproc")]
    InProcess,
    /// The process graph in lockstep virtual time.
    #[serde(rename = "sim")]
    Sim,
    /// The process graph in real time.
    #[serde(rename = "wall")]
    Wall,
}

impl RunClock {
    /// The name summary.json and the report use.
    pub fn name(self) -> &'static str {
        match self {
            RunClock::InProcess => "inproc",
            RunClock::Sim => "sim",
            RunClock::Wall => "wall",
        }
    }
}

impl From<crate::ipc::Clock> for RunClock {
    fn from(c: crate::ipc::Clock) -> Self {
        match c {
            crate::ipc::Clock::Sim => RunClock::Sim,
            crate::ipc::Clock::Wall => RunClock::Wall,
        }
    }
}

/// summary.json's common core, the same for every driver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// [`SUMMARY_SCHEMA`] of the build that wrote it.
    pub schema: u32,
    /// Scenario name.
    pub scenario: String,
    /// The trigger policy, fully resolved.
    pub policy: PolicySpec,
    /// `policy.label()`, e.g. `self-triggered`, `periodic-8`.
    pub label: String,
    /// How the controller's forces were played between samples.
    pub actuation: ActuationKind,
    /// Driver and clock.
    pub clock: RunClock,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Controller activations over the whole run.
    pub samples: u64,
    /// `duration_s / samples`, ms.
    pub mean_interval_ms: f64,
    /// Shortest hold the policy chose, ticks.
    pub min_interval_ticks: u32,
    /// Longest hold the policy chose, ticks.
    pub max_interval_ticks: u32,
    /// Position and attitude errors stayed within the divergence bounds.
    pub bounded: bool,
    /// The whole run.
    pub all: WindowStats,
    /// `[settle_s, onset_s)`.
    pub steady: WindowStats,
    /// `[onset_s, end]`.
    pub perturbed: WindowStats,
}

impl Summary {
    /// The core of a finished run: its tracking and its sampling, each
    /// window with the samples counted inside it.
    pub fn new(
        scenario: &Scenario,
        policy: &PolicySpec,
        clock: RunClock,
        tracking: &Tracking,
        sampling: &Sampling,
    ) -> Self {
        Self {
            schema: SUMMARY_SCHEMA,
            scenario: scenario.name.clone(),
            policy: *policy,
            label: policy.label(),
            actuation: scenario.control.actuation,
            clock,
            duration_s: scenario.duration_s,
            samples: sampling.samples,
            mean_interval_ms: sampling.mean_interval_ms,
            min_interval_ticks: sampling.min_interval_ticks,
            max_interval_ticks: sampling.max_interval_ticks,
            bounded: tracking.bounded,
            all: WindowStats {
                samples: sampling.samples,
                ..tracking.all
            },
            steady: WindowStats {
                samples: sampling.steady_samples,
                ..tracking.steady
            },
            perturbed: WindowStats {
                samples: sampling.perturbed_samples,
                ..tracking.perturbed
            },
        }
    }

    /// The core of several loops flown together (`--loops`): samples summed,
    /// windows over every loop's ticks ([`WindowStats::of_loops`]), the mean
    /// interval per loop, bounded only if every loop was. `None` for none.
    pub fn of_loops(loops: &[Summary]) -> Option<Summary> {
        let first = loops.first()?;
        let samples: u64 = loops.iter().map(|l| l.samples).sum();
        Some(Summary {
            samples,
            mean_interval_ms: if samples > 0 {
                first.duration_s * 1e3 * loops.len() as f64 / samples as f64
            } else {
                0.0
            },
            min_interval_ticks: loops.iter().map(|l| l.min_interval_ticks).min().unwrap_or(0),
            max_interval_ticks: loops.iter().map(|l| l.max_interval_ticks).max().unwrap_or(0),
            bounded: loops.iter().all(|l| l.bounded),
            all: WindowStats::of_loops(loops.iter().map(|l| &l.all)),
            steady: WindowStats::of_loops(loops.iter().map(|l| &l.steady)),
            perturbed: WindowStats::of_loops(loops.iter().map(|l| &l.perturbed)),
            ..first.clone()
        })
    }

    /// The three tracking windows, in the order of [`WINDOWS`].
    pub fn windows(&self) -> [&WindowStats; 3] {
        [&self.all, &self.steady, &self.perturbed]
    }

    /// Samples and ticks over the window a verdict scores: after the settle
    /// time (steady and perturbed windows together), samples counted by
    /// their sample time.
    pub fn scored(&self) -> (u64, u64) {
        (
            self.steady.samples + self.perturbed.samples,
            self.steady.ticks + self.perturbed.ticks,
        )
    }

    /// The periodic interval, in whole ticks, with the same sample rate as
    /// this run over the scored window (window ticks / samples, rounded,
    /// within 1..=`MAX_HORIZON`). The one place this is computed: the main
    /// job picks its equal-rate baseline with it and the report looks for
    /// that baseline with it.
    pub fn equal_rate_ticks(&self) -> u64 {
        let (samples, ticks) = self.scored();
        let n = if samples > 0 {
            (ticks as f64 / samples as f64).round()
        } else {
            f64::INFINITY
        };
        n.clamp(1.0, crate::messages::MAX_HORIZON as f64) as u64
    }
}

/// A summary.json read back: an in-process run's core, or a graph run's.
#[derive(Debug, Clone, PartialEq)]
pub enum RunSummary {
    /// Written by the in-process driver (`clock` = `inproc`).
    InProcess(Box<Summary>),
    /// Written by the launcher of a process graph.
    Graph(Box<GraphSummary>),
}

/// Why a summary.json could not be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SummaryError {
    /// Not JSON, or not an object.
    #[error("not a JSON object: {0}")]
    NotJson(String),
    /// Written by a build with another layout.
    #[error("summary schema {found} (this build reads schema {SUMMARY_SCHEMA}): written by another selftrig version; rerun it with this build")]
    Schema {
        /// The file's `schema`, 0 when it has none (before versioning).
        found: u64,
    },
    /// The right schema, but a field is missing or of the wrong type.
    #[error("{0}")]
    Invalid(String),
}

impl RunSummary {
    /// Parse summary.json text, checking its schema first.
    pub fn parse(text: &str) -> Result<Self, SummaryError> {
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| SummaryError::NotJson(e.to_string()))?;
        let obj = v
            .as_object()
            .ok_or_else(|| SummaryError::NotJson("not an object".into()))?;
        let found = obj.get("schema").and_then(serde_json::Value::as_u64).unwrap_or(0);
        if found != u64::from(SUMMARY_SCHEMA) {
            return Err(SummaryError::Schema { found });
        }
        let invalid = |e: serde_json::Error| SummaryError::Invalid(e.to_string());
        // The clock says which layout the rest follows: read it, then parse once.
        let clock = obj.get("clock").cloned().unwrap_or_default();
        Ok(match serde_json::from_value(clock).map_err(invalid)? {
            RunClock::InProcess => RunSummary::InProcess(Box::new(serde_json::from_value(v).map_err(invalid)?)),
            RunClock::Sim | RunClock::Wall => RunSummary::Graph(Box::new(serde_json::from_value(v).map_err(invalid)?)),
        })
    }

    /// The core every run has.
    pub fn core(&self) -> &Summary {
        match self {
            RunSummary::InProcess(s) => s,
            RunSummary::Graph(g) => &g.core,
        }
    }

    /// The graph facts, for a graph run.
    pub fn graph(&self) -> Option<&GraphFacts> {
        match self {
            RunSummary::InProcess(_) => None,
            RunSummary::Graph(g) => Some(&g.facts),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core() -> Summary {
        let s = Scenario::load("paper-helix").unwrap();
        let p = PolicySpec::resolve(&s, &Default::default()).unwrap();
        let mut t = TrackingAccumulator::new(&s);
        t.add(0.0, 0.001, 0.001);
        let mut a = SamplingAccumulator::new(&s);
        a.add(0.0, 4);
        Summary::new(&s, &p, RunClock::InProcess, &t.finish(), &a.finish(&s))
    }

    #[test]
    fn an_in_process_summary_round_trips() {
        let c = core();
        let back = RunSummary::parse(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, RunSummary::InProcess(Box::new(c)));
    }

    #[test]
    fn another_schema_is_refused_by_number() {
        let mut v = serde_json::to_value(core()).unwrap();
        v["schema"] = 1.into();
        assert_eq!(
            RunSummary::parse(&v.to_string()),
            Err(SummaryError::Schema { found: 1 })
        );
        v.as_object_mut().unwrap().remove("schema");
        assert_eq!(
            RunSummary::parse(&v.to_string()),
            Err(SummaryError::Schema { found: 0 })
        );
        let msg = SummaryError::Schema { found: 1 }.to_string();
        assert!(
            msg.contains("schema 1") && msg.contains(&format!("schema {SUMMARY_SCHEMA}")),
            "{msg}"
        );
    }

    #[test]
    fn a_graph_clock_needs_the_graph_facts() {
        let mut v = serde_json::to_value(core()).unwrap();
        v["clock"] = "wall".into();
        assert!(matches!(
            RunSummary::parse(&v.to_string()),
            Err(SummaryError::Invalid(_))
        ));
        v["clock"] = "sundial".into();
        assert!(matches!(
            RunSummary::parse(&v.to_string()),
            Err(SummaryError::Invalid(_))
        ));
        assert!(matches!(RunSummary::parse("[1]"), Err(SummaryError::NotJson(_))));
    }

    #[test]
    fn equal_rate_is_window_ticks_over_window_samples() {
        let mut c = core();
        (c.steady.ticks, c.perturbed.ticks, c.steady.samples, c.perturbed.samples) = (1500, 7000, 100, 1000);
        assert_eq!(c.equal_rate_ticks(), 8); // 8500 / 1100 = 7.7
        (c.steady.samples, c.perturbed.samples) = (0, 0);
        assert_eq!(c.equal_rate_ticks(), crate::messages::MAX_HORIZON as u64);
        (c.steady.samples, c.perturbed.samples) = (8500, 8500);
        assert_eq!(c.equal_rate_ticks(), 1);
    }
}
