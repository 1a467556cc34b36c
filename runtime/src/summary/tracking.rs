//! Tracking-error and sampling statistics per window, accumulated tick by
//! tick (allocation-free) or computed from logged rows.

use crate::record::{SampleRow, TrajectoryRow};
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};

/// RMS and maximum of the position and attitude errors over one window.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WindowStats {
    /// Position error RMS, m.
    pub pos_rms_m: f64,
    /// Position error maximum, m.
    pub pos_max_m: f64,
    /// Attitude error RMS, rad.
    pub att_rms_rad: f64,
    /// Attitude error maximum, rad.
    pub att_max_rad: f64,
    /// Ticks in the window.
    pub ticks: u64,
    /// Controller activations whose sample time lies in this window: the
    /// count to set against this window's error (a sample taken before the
    /// window opens is not paid for by the error inside it).
    #[serde(default)]
    pub samples: u64,
}

impl WindowStats {
    /// One window over several loops flown together: RMS over every loop's
    /// ticks, the worst maximum, ticks and samples summed.
    pub fn of_loops<'a>(loops: impl IntoIterator<Item = &'a WindowStats>) -> WindowStats {
        let mut w = WindowStats::default();
        let (mut pos_sq, mut att_sq) = (0.0, 0.0);
        for l in loops {
            pos_sq += l.pos_rms_m * l.pos_rms_m * l.ticks as f64;
            att_sq += l.att_rms_rad * l.att_rms_rad * l.ticks as f64;
            w.pos_max_m = w.pos_max_m.max(l.pos_max_m);
            w.att_max_rad = w.att_max_rad.max(l.att_max_rad);
            w.ticks += l.ticks;
            w.samples += l.samples;
        }
        if w.ticks > 0 {
            w.pos_rms_m = (pos_sq / w.ticks as f64).sqrt();
            w.att_rms_rad = (att_sq / w.ticks as f64).sqrt();
        }
        w
    }
}

/// Position error beyond which a run counts as diverged, m.
pub const BOUND_POS_M: f64 = 2.0;
/// Attitude error beyond which a run counts as diverged, rad.
pub const BOUND_ATT_RAD: f64 = 1.5;

/// The tracking part of summary.json, computed by whoever holds the trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    /// Both errors stayed finite and within the bounds.
    pub bounded: bool,
    /// The whole run.
    pub all: WindowStats,
    /// `[settle_s, onset_s)`.
    pub steady: WindowStats,
    /// `[onset_s, end]`.
    pub perturbed: WindowStats,
}

impl Tracking {
    /// From logged trajectory rows.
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
            samples: 0,
        }
    }
}

/// The window edges of a scenario, shared by the error and the sample
/// counts so that both cover exactly the same instants.
#[derive(Debug, Clone, Copy)]
struct Windows {
    settle: f64,
    onset: f64,
}

impl Windows {
    fn new(scenario: &Scenario) -> Self {
        // Window edges compare tick times with a half-tick margin so that
        // rounding of t never moves a tick across an edge.
        let eps = 0.5 * scenario.control.dt_s;
        Self {
            settle: scenario.settle_s - eps,
            onset: scenario.perturbation.onset_s - eps,
        }
    }

    /// `[settle_s, onset_s)`.
    fn steady(&self, t: f64) -> bool {
        t >= self.settle && t < self.onset
    }

    /// `[onset_s, end]`.
    fn perturbed(&self, t: f64) -> bool {
        t >= self.onset
    }
}

/// Tracking statistics built tick by tick, so a run that keeps no
/// trajectory rows (a long soak) still reports them. Allocation-free.
#[derive(Debug, Clone, Copy)]
pub struct TrackingAccumulator {
    windows: Windows,
    all: WindowAcc,
    steady: WindowAcc,
    perturbed: WindowAcc,
    bounded: bool,
}

impl TrackingAccumulator {
    /// An empty accumulator for `scenario`'s windows.
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            windows: Windows::new(scenario),
            all: WindowAcc::default(),
            steady: WindowAcc::default(),
            perturbed: WindowAcc::default(),
            bounded: true,
        }
    }

    /// One tick's errors at time `t`.
    pub fn add(&mut self, t: f64, pos_err: f64, att_err: f64) {
        self.bounded &= pos_err.is_finite() && att_err.is_finite() && pos_err < BOUND_POS_M && att_err < BOUND_ATT_RAD;
        self.all.add(pos_err, att_err);
        if self.windows.steady(t) {
            self.steady.add(pos_err, att_err);
        }
        if self.windows.perturbed(t) {
            self.perturbed.add(pos_err, att_err);
        }
    }

    /// The statistics so far.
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
    /// Activations over the whole run.
    pub samples: u64,
    /// Samples in `[settle_s, onset_s)`, by sample time.
    #[serde(default)]
    pub steady_samples: u64,
    /// Samples in `[onset_s, end]`, by sample time.
    #[serde(default)]
    pub perturbed_samples: u64,
    /// Over the whole run (`duration_s / samples`); the window's own mean
    /// interval is `ticks / samples` of that window.
    pub mean_interval_ms: f64,
    /// Shortest hold chosen, ticks.
    pub min_interval_ticks: u32,
    /// Longest hold chosen, ticks.
    pub max_interval_ticks: u32,
}

impl Sampling {
    /// From logged sample rows.
    pub fn from_rows(rows: &[SampleRow], scenario: &Scenario) -> Self {
        let mut acc = SamplingAccumulator::new(scenario);
        for r in rows {
            acc.add(r.t, r.m);
        }
        acc.finish(scenario)
    }
}

/// Sampling statistics built activation by activation, so a run that keeps
/// no sample rows (a long soak) still reports them. Allocation-free.
#[derive(Debug, Clone, Copy)]
pub struct SamplingAccumulator {
    windows: Windows,
    samples: u64,
    steady: u64,
    perturbed: u64,
    min_m: Option<u32>,
    max_m: u32,
}

impl SamplingAccumulator {
    /// An empty accumulator for `scenario`'s windows.
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            windows: Windows::new(scenario),
            samples: 0,
            steady: 0,
            perturbed: 0,
            min_m: None,
            max_m: 0,
        }
    }

    /// One activation: its sample time `t` (s) and the hold it chose.
    pub fn add(&mut self, t: f64, m: u32) {
        self.samples += 1;
        self.steady += u64::from(self.windows.steady(t));
        self.perturbed += u64::from(self.windows.perturbed(t));
        self.min_m = Some(self.min_m.map_or(m, |x| x.min(m)));
        self.max_m = self.max_m.max(m);
    }

    /// The statistics so far.
    pub fn finish(&self, scenario: &Scenario) -> Sampling {
        let n = self.samples;
        Sampling {
            samples: n,
            steady_samples: self.steady,
            perturbed_samples: self.perturbed,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A sample at every tick counts exactly the ticks of each error window:
    /// samples and error cover the same instants, edges included.
    #[test]
    fn a_sample_every_tick_counts_the_window_ticks() {
        let s = Scenario::load("paper-helix").unwrap();
        let mut track = TrackingAccumulator::new(&s);
        let mut samp = SamplingAccumulator::new(&s);
        for k in 0..s.ticks() {
            let t = k as f64 * s.control.dt_s;
            track.add(t, 0.001, 0.001);
            samp.add(t, 1);
        }
        let (tr, sa) = (track.finish(), samp.finish(&s));
        assert_eq!(sa.samples, tr.all.ticks);
        assert_eq!(sa.steady_samples, tr.steady.ticks);
        assert_eq!(sa.perturbed_samples, tr.perturbed.ticks);
        // [3 s, 6 s) and [6 s, 20 s) at 2 ms.
        assert_eq!((tr.steady.ticks, tr.perturbed.ticks), (1500, 7000));
    }

    /// Samples are placed by their sample time, whatever hold they chose.
    #[test]
    fn samples_count_in_the_window_of_their_time() {
        let s = Scenario::load("paper-helix").unwrap();
        let mut a = SamplingAccumulator::new(&s);
        // Before the settle time, on both edges, and at the end.
        for (t, m) in [(0.0, 10), (2.998, 10), (3.0, 5), (5.998, 50), (6.0, 1), (19.998, 3)] {
            a.add(t, m);
        }
        let f = a.finish(&s);
        assert_eq!((f.samples, f.steady_samples, f.perturbed_samples), (6, 2, 2));
        assert_eq!((f.min_interval_ticks, f.max_interval_ticks), (1, 50));
        let sum = super::super::Summary::new(
            &s,
            &crate::policy::PolicySpec::resolve(&s, &Default::default()).unwrap(),
            super::super::RunClock::InProcess,
            &TrackingAccumulator::new(&s).finish(),
            &f,
        );
        assert_eq!((sum.all.samples, sum.steady.samples, sum.perturbed.samples), (6, 2, 2));
    }
}
