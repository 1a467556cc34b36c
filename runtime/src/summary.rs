//! Tracking-error statistics per window and the run summary (summary.json).

use crate::record::{SampleRow, TrajectoryRow};
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};

/// RMS and maximum of the position and attitude errors over one window.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WindowStats {
    pub pos_rms_m: f64,
    pub pos_max_m: f64,
    pub att_rms_rad: f64,
    pub att_max_rad: f64,
    pub ticks: u64,
}

impl WindowStats {
    pub fn over<'a>(rows: impl Iterator<Item = &'a TrajectoryRow>) -> Self {
        let (mut sp, mut sa, mut mp, mut ma, mut n) = (0.0, 0.0, 0.0f64, 0.0f64, 0u64);
        for r in rows {
            sp += r.pos_err * r.pos_err;
            sa += r.att_err * r.att_err;
            mp = mp.max(r.pos_err);
            ma = ma.max(r.att_err);
            n += 1;
        }
        let rms = |s: f64| if n == 0 { 0.0 } else { (s / n as f64).sqrt() };
        Self {
            pos_rms_m: rms(sp),
            pos_max_m: mp,
            att_rms_rad: rms(sa),
            att_max_rad: ma,
            ticks: n,
        }
    }
}

/// Error bounds beyond which a run counts as diverged.
pub const BOUND_POS_M: f64 = 2.0;
pub const BOUND_ATT_RAD: f64 = 1.5;

/// The tracking part of summary.json, computed by whoever holds the trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    pub bounded: bool,
    pub all: WindowStats,
    pub steady: WindowStats,
    pub perturbed: WindowStats,
}

impl Tracking {
    pub fn from_rows(rows: &[TrajectoryRow], scenario: &Scenario) -> Self {
        let onset = scenario.perturbation.onset_s;
        let settle = scenario.settle_s;
        // Window edges compare tick times with a half-tick margin so that
        // rounding of t never moves a tick across an edge.
        let eps = 0.5 * scenario.control.dt_s;
        let bounded = !rows.is_empty()
            && rows.iter().all(|r| {
                r.pos_err.is_finite() && r.att_err.is_finite() && r.pos_err < BOUND_POS_M && r.att_err < BOUND_ATT_RAD
            });
        Self {
            bounded,
            all: WindowStats::over(rows.iter()),
            steady: WindowStats::over(rows.iter().filter(|r| r.t >= settle - eps && r.t < onset - eps)),
            perturbed: WindowStats::over(rows.iter().filter(|r| r.t >= onset - eps)),
        }
    }
}

/// Sampling statistics, computed by whoever holds the sample log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sampling {
    pub samples: u64,
    pub mean_interval_ms: f64,
    pub min_interval_ticks: u32,
    pub max_interval_ticks: u32,
}

impl Sampling {
    pub fn from_rows(rows: &[SampleRow], scenario: &Scenario) -> Self {
        let n = rows.len() as u64;
        Self {
            samples: n,
            mean_interval_ms: if n == 0 {
                0.0
            } else {
                scenario.duration_s * 1e3 / n as f64
            },
            min_interval_ticks: rows.iter().map(|r| r.m).min().unwrap_or(0),
            max_interval_ticks: rows.iter().map(|r| r.m).max().unwrap_or(0),
        }
    }
}

/// summary.json's common core, the same for every driver.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub policy: crate::policy::PolicySpec,
    pub label: String,
    pub actuation: crate::scenario::ActuationKind,
    pub clock: &'static str,
    pub duration_s: f64,
    pub samples: u64,
    pub mean_interval_ms: f64,
    pub min_interval_ticks: u32,
    pub max_interval_ticks: u32,
    pub bounded: bool,
    pub all: WindowStats,
    pub steady: WindowStats,
    pub perturbed: WindowStats,
}

impl Summary {
    pub fn new(
        scenario: &Scenario,
        policy: &crate::policy::PolicySpec,
        clock: &'static str,
        tracking: &Tracking,
        sampling: &Sampling,
    ) -> Self {
        Self {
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
            all: tracking.all,
            steady: tracking.steady,
            perturbed: tracking.perturbed,
        }
    }
}
