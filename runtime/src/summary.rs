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
        let mut acc = TrackingAccumulator::new(scenario);
        for r in rows {
            acc.add(r.t, r.pos_err, r.att_err);
        }
        acc.finish()
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct WindowAcc {
    sum_pos_sq: f64,
    sum_att_sq: f64,
    max_pos: f64,
    max_att: f64,
    n: u64,
}

impl WindowAcc {
    fn add(&mut self, pos: f64, att: f64) {
        self.sum_pos_sq += pos * pos;
        self.sum_att_sq += att * att;
        self.max_pos = self.max_pos.max(pos);
        self.max_att = self.max_att.max(att);
        self.n += 1;
    }

    fn stats(&self) -> WindowStats {
        let rms = |s: f64| if self.n == 0 { 0.0 } else { (s / self.n as f64).sqrt() };
        WindowStats {
            pos_rms_m: rms(self.sum_pos_sq),
            pos_max_m: self.max_pos,
            att_rms_rad: rms(self.sum_att_sq),
            att_max_rad: self.max_att,
            ticks: self.n,
        }
    }
}

/// Tracking statistics built tick by tick, so a run that keeps no
/// trajectory rows (a long soak) still reports them. Allocation-free.
#[derive(Debug, Clone, Copy)]
pub struct TrackingAccumulator {
    settle: f64,
    onset: f64,
    all: WindowAcc,
    steady: WindowAcc,
    perturbed: WindowAcc,
    bounded: bool,
}

impl TrackingAccumulator {
    pub fn new(scenario: &Scenario) -> Self {
        // Window edges compare tick times with a half-tick margin so that
        // rounding of t never moves a tick across an edge.
        let eps = 0.5 * scenario.control.dt_s;
        Self {
            settle: scenario.settle_s - eps,
            onset: scenario.perturbation.onset_s - eps,
            all: WindowAcc::default(),
            steady: WindowAcc::default(),
            perturbed: WindowAcc::default(),
            bounded: true,
        }
    }

    pub fn add(&mut self, t: f64, pos_err: f64, att_err: f64) {
        self.bounded &= pos_err.is_finite() && att_err.is_finite() && pos_err < BOUND_POS_M && att_err < BOUND_ATT_RAD;
        self.all.add(pos_err, att_err);
        if t >= self.settle && t < self.onset {
            self.steady.add(pos_err, att_err);
        }
        if t >= self.onset {
            self.perturbed.add(pos_err, att_err);
        }
    }

    pub fn finish(&self) -> Tracking {
        Tracking {
            bounded: self.bounded && self.all.n > 0,
            all: self.all.stats(),
            steady: self.steady.stats(),
            perturbed: self.perturbed.stats(),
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
        let mut acc = SamplingAccumulator::default();
        for r in rows {
            acc.add(r.m);
        }
        acc.finish(scenario)
    }
}

/// Sampling statistics built activation by activation, so a run that keeps
/// no sample rows (a long soak) still reports them. Allocation-free.
#[derive(Debug, Clone, Copy, Default)]
pub struct SamplingAccumulator {
    samples: u64,
    min_m: Option<u32>,
    max_m: u32,
}

impl SamplingAccumulator {
    pub fn add(&mut self, m: u32) {
        self.samples += 1;
        self.min_m = Some(self.min_m.map_or(m, |x| x.min(m)));
        self.max_m = self.max_m.max(m);
    }

    pub fn finish(&self, scenario: &Scenario) -> Sampling {
        let n = self.samples;
        Sampling {
            samples: n,
            mean_interval_ms: if n == 0 {
                0.0
            } else {
                scenario.duration_s * 1e3 / n as f64
            },
            min_interval_ticks: self.min_m.unwrap_or(0),
            max_interval_ticks: self.max_m,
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
