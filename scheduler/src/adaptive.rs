//! The `adaptive` policy: a drift estimate with an uncertainty, the hold
//! that keeps the predicted error inside the user's budget, a watchdog
//! bounded by the budget, and periodic fallback when the estimate cannot be
//! trusted.
//!
//! What grows the error during a hold (see [`crate::drift`] for the model):
//! the INDI increment cancels the unmodelled acceleration present at the
//! sample, so only its *change* `d(t) - d(t_k)` acts during the hold. It
//! does so in two ways:
//!
//! - a drift seen at the sample (`J = |unmodelled_accel| / tau_prev`) adds a
//!   mean `J tau / 2` per hold, a static error `J tau / (2 K_p)`: hold at most
//!   `tau_drift = 2 K_p tol / J_hat` (position; `K_p tol_att` for the
//!   quaternion vector part, half the angle);
//! - a change that *starts* during the hold (a gust's onset) goes unseen
//!   until the next sample and grows the error open-loop as `J_0 tau^3 / 6`,
//!   `J_0` the steepest onset to expect: the watchdog
//!   `tau_watch = (6 tol / J_0)^(1/3)`, at most [`MAX_WATCH_S`] (a step has
//!   no jerk limit) and `m_max`.
//!
//! `J_hat` is not the last estimate alone: `J_hat = J + TREND (J - J_prev)^+`
//! (a drift that is growing will be larger over the next hold: a gust's
//! rising edge) held as a peak that decays with [`MEMORY_S`], so a quiet
//! sample at a half-sine's crest does not open a long hold inside a gust.
//! A drift that has bound every hold for [`SUSTAIN_S`] is not a gust but
//! continuous (the paper helix's oscillating mass): its peak decays with
//! [`LONG_MEMORY_S`] instead, so the hold settles to the shortest the drift
//! recently needed, a steady interval, rather than alternating 1-3 ticks,
//! which tracks worse than periodic sampling at the same mean rate.
//!
//! # A drift that keeps binding: a steady interval (issue 24)
//!
//! On a continuously disturbed flight (the paper helix's oscillating mass,
//! rotor drag) the drift rule's holds follow the drift's oscillation, 2 to
//! 6 ticks at an 8 mm budget, and such a mix needs more samples than the
//! periodic interval that reaches the same error (equal-error ratio 0.66
//! to 0.97 at 8 and 16 mm on training seeds). And the rule undershoots the
//! budget: it flies at 1.6 mm with an 8 mm budget. So once the drift has
//! bound for [`SUSTAIN_S`] (binding: it allows less than [`BIND_WATCHDOGS`]
//! watchdog holds) and its hold is at least [`LOCK_MIN`] ticks, the policy
//! becomes periodic: it locks the hold to that interval, and servos it on
//! the error it reaches, the RMS over the budget of the error at the
//! samples (position and attitude, the larger, decaying over
//! [`ERROR_MEMORY_S`]): at most one tick every [`LOCK_DWELL_S`], longer
//! while under [`LENGTHEN_BELOW`], shorter while over 1, one tick shorter
//! at each sample beyond [`FALLBACK_AT`] budgets. The lock ends when the
//! drift stops binding. The gust families never lock (their drift stops
//! between gusts), so their figures are unchanged.
//!
//! Training seeds 0-15 of `gusty-paper-helix` and `gusty-drag-helix`
//! (`selftrig eval --family gusty-paper-helix --family gusty-drag-helix
//! --seeds 0..16 --policy adaptive --tol-grid 1,2,4,8,16`), median / minimum
//! ratio at equal position RMS, per budget 1 / 2 / 4 / 8 / 16 mm:
//!
//! | variant | gusty-paper-helix | gusty-drag-helix |
//! |---|---|---|
//! | before (no lock) | 1.00 1.00 1.26 0.97 0.95 / 1.00 1.00 1.22 0.75 0.90 | 1.00 1.00 1.25 0.91 0.94 / 1.00 1.00 0.61 0.66 0.85 |
//! | **lock, LOCK_MIN 3** | 1.00 1.00 1.01 1.05 1.00 / 1.00 0.50 0.75 0.94 0.92 | 1.02 1.03 0.96 1.05 1.00 / 1.00 1.03 0.76 0.95 0.92 |
//!
//! On seeds 0-3 (and 4-15 for the first), rejected: a servo that also
//! scales by the error (up to 2x per step, every 0.3 s, memory 0.5 s)
//! hunted between 2 and 5 ticks (minimum 0.37 at 8 mm); locking at any
//! hold (LOCK_MIN 1) lost the 4 mm medians (0.80); a lock that never moves
//! stayed at 0.90-0.98. The minimum 0.50 at 2 mm is two seeds (2, 7) where a lock
//! before the onset moves where the paper helix's step (at 6 s) falls
//! between two samples: the window's 1-tick sampling then flies at 1.02 mm,
//! just above periodic 2's 1.02 mm (a knife edge of the metric: half the
//! samples for 0.4 % more error). The lock trades the 4 mm figures (median
//! 1.26 to 1.01) for 8 and 16 mm (minimum 0.66-0.90 to 0.92-0.95).
//!
//! The estimate is unreliable when the residual is not finite or when the
//! error at the sample is already beyond the budget (a disturbance larger
//! than the model of a drift explains, or a restart): then the policy falls
//! back to periodic sampling every [`FALLBACK_TICKS`] until the error is back
//! inside the budget. The first sample, which has no estimate, is such a case.
//!
//! # How the constants were chosen
//!
//! Every constant below except the user's budget and `m_max` was chosen on
//! training seeds of the four scenario families (`docs/scenarios.md`) and
//! frozen. First round, seeds 0-4: ONSET_JERK 50, 200, 600 m/s^3, TREND 0
//! and 1, MEMORY_S 0.02 and 0.05 s; 600 / 1 / 0.05 had the best median
//! ratio on the gust families. Second round, seeds 0-19 (`selftrig eval
//! --seeds 0..20`), median / minimum of the ratio at equal position RMS:
//!
//! | variant | gusty-hover 0.5 mm | gusty-paper-helix 4 mm | mismatch-helix (then a calm window), all |
//! |---|---|---|---|
//! | first round (no cap, no long memory) | 4.09 / 2.17 | 0.52 / 0.50 | 0.42 / 0.22 |
//! | watchdog cap 20 ms | 4.09 / 2.17 | 0.78 / 0.76 | 0.33 / 0.22 |
//! | cap 12 ms | 3.63 / 3.12 | 0.78 / 0.76 | 0.21 / 0.17 |
//! | cap 20 ms, MEMORY_S 0.3 s always | 2.88 / 2.42 | 1.37 / 1.33 | 0.33 / 0.22 |
//! | cap 20 ms, long memory 0.3 s after 1 s | 4.09 / 2.17 | 1.42 / 0.73 | 0.33 / 0.22 |
//! | cap 20 ms, long memory 1 s after 1 s | 4.09 / 2.17 | 1.27 / 1.21 | 0.33 / 0.22 |
//! | the same, SUSTAIN_S 0.5 s | 4.08 / 2.17 | 1.42 / 0.73 | 0.33 / 0.22 |
//! | the same, cap 16 / 18 / 22 / 24 ms | 4.09 / 2.17 | 1.27 / 0.64 / 1.27 / 0.64 (medians) | 0.28 - 0.39 / 0.22 |
//! | the same, TREND 0 | 4.17 / 3.49 | 1.45 / 1.35 (but 0.50 at 1 mm) | 0.33 / 0.22 |
//! | **the same, ONSET_JERK 300 m/s^3** (20 ms watchdog from 0.5 mm up) | 4.33 / 2.25 | 1.27 / 1.21 | 0.33 / 0.26 |
//! | no cap and a 128 ms watchdog (m_max 64; seeds 0-4) | 0.11 / 0.09 | 0.11 / 0.09 | 1.28 / 1.28 |
//!
//! The bold row and "cap 20 ms, long memory 1 s after 1 s" (the same with
//! ONSET_JERK 600) were then checked on seeds 20-59 (`--seeds 20..60`):
//! median 4.22 and 4.22 on gusty-hover and gusty-slow-helix at 0.5 mm with
//! ONSET_JERK 300, 3.99 and 3.99 with 600 (minimum 2.17 and 1.58 against
//! 2.35 and 1.80); both at least 1.00 on gusty-paper-helix at every
//! tolerance, and both 0.99 on one gusty-slow-helix seed at 4 mm (also with
//! caps 16 and 18 ms). The constants are the bold row's. The paper-helix
//! figure at 4 mm depends on where its onset step (at 6 s in every seed)
//! falls between two watchdog samples, hence the jumps between neighbouring
//! caps. The default budget 0.5 mm / 0.75 mrad is the grid tolerance with
//! the best median ratio on the gust families. Results are reported on test
//! seeds only (2000 and up; 1000-1019, the test seeds of earlier
//! rounds, are retired).
//!
//! Third round (`mismatch-helix` now scores a swinging payload from a drawn
//! onset instead of the start transient's tail; training seeds 0-9,
//! `selftrig eval --seeds 0..10 --policy adaptive`, each variant one
//! build): median ratio at equal position RMS at 1 / 2 / 4 mm, and the
//! minimum over seeds and the grid. None was better than the frozen
//! constants on every goal, so they stay:
//!
//! | variant | gusty-hover | gusty-slow-helix | min hover / slow | min paper | min mismatch |
//! |---|---|---|---|---|---|
//! | **frozen constants** | 2.90 / 1.69 / 1.20 | 2.48 / 1.73 / 1.20 | 1.09 / 1.08 | 1.00 | 0.998 |
//! | long watchdog `(6 tol / 30)^(1/3)` after 0.5 s calm | 0.98 / 1.42 / 0.70 | 1.28 / 0.96 / 0.89 | 0.43 / 0.45 | 0.12 | 0.73 |
//! | the same after 2 s, drift below 1/4 of the budget | 1.41 / 0.90 / 0.86 | 1.77 / 1.15 / 0.92 | 0.35 / 0.38 | 1.00 | 1.00 |
//! | the same after 3 s | 2.22 / 1.64 / 1.20 | 2.10 / 1.48 / 1.09 | 0.88 / 0.35 | 1.00 | 0.999 |
//! | long watchdog after 4 s calm | 2.90 / 1.69 / 1.20 | 2.48 / 1.73 / 1.20 | 1.09 / 1.08 | 1.00 | 0.57 |
//! | MAX_WATCH_S 30 ms | 2.50 / 1.96 / 1.41 | 2.42 / 1.99 / 1.44 | 1.22 / 1.18 | 0.50 | 0.999 |
//! | MAX_WATCH_S 45 ms (the budget law uncapped on this grid) | 2.50 / 2.09 / 1.56 | 2.42 / 1.90 / 1.64 | 1.34 / 1.43 | 0.50 | 0.999 |
//! | MEMORY_S 0.03 s | 2.96 / 1.71 / 1.21 | 2.54 / 1.74 / 1.20 | 1.10 / 1.08 | 0.50 | 0.998 |
//! | MEMORY_S 0.08 s | 2.82 / 1.71 / 1.21 | 2.79 / 1.70 / 1.21 | 1.09 / 1.08 | 1.00 | 0.998 |
//! | TREND 0.5 | 2.21 / 1.71 / 1.21 | 2.50 / 1.73 / 1.21 | 1.09 / 1.09 | 1.00 | 0.998 |
//! | TREND 0.5, MEMORY_S 0.03 s | 2.74 / 1.68 / 1.20 | 2.33 / 1.65 / 1.21 | 1.09 / 1.09 | 1.00 | 0.998 |
//!
//! Why the gust families stay below 3 at loose budgets: a gust's onset is
//! seen only at the next sample, and its error while unseen grows as the
//! cube of the hold, so the quiet-time watchdog `W` cannot grow much
//! (every long-watchdog row). With `W` = 10 ticks, gusts a fraction
//! `d` ~ 0.2 of the time (mean length 0.575 s, mean gap 2.25 s) and holds
//! of `g` ticks in gusts, the ratio is about `1 / ((1 - d) g / W + d)`: 3.6,
//! 2.8, 1.7 and 1.2 for g = 1, 2, 5 and 8, the periodic intervals that
//! match adaptive at 0.5, 1, 2 and 4 mm (measured 4.3, 2.9, 1.7, 1.2).
//! Ratio 3 needs `g <= 1.7` ticks at `W` = 10, i.e. a budget of about
//! 0.8 mm or less; reaching it at 4 mm would mean ignoring the budget.
//! A longer cap helps at 2 and 4 mm but loses the paper helix's onset step
//! (at 6 s in every seed) for one more tick: 0.50 there.
//!
//! On `mismatch-helix` the payload's drift is smooth and never stops, so
//! periodic sampling is close to the best; where the drift rule does not
//! bind, adaptive holds its watchdog and is periodic every 10 ticks at
//! another phase: the minimum 0.998 is one sample more over the window
//! (696 against 695). A long watchdog there mixes long and short holds,
//! which costs more error than uniform holds at the same mean (4 s row).
//!
//! ```
//! use selftrig_scheduler::{Adaptive, DecisionInput, LinearDesign, TriggerPolicy};
//!
//! let design = LinearDesign::default(); // K_p = 6.3, dT = 2 ms
//! let mut p = Adaptive::new(&design, 50, 0.001, 0.0015).unwrap();
//! let mut input = DecisionInput { t: 0.0, xi: [0.0; 12], unmodelled_accel: [0.0; 6] };
//! assert_eq!(p.decide(&input).m, 1); // no estimate yet
//! input.t = 0.002;
//! let quiet = p.decide(&input).m; // no drift: the watchdog's hold
//! assert_eq!(quiet, 10); // (6 * 1 mm / 300 m/s^3)^(1/3) = 27 ms, capped at 20 ms
//! input.t += f64::from(quiet) * 0.002;
//! input.unmodelled_accel[3] = 0.05; // a gust's onset
//! assert!(p.decide(&input).m < quiet);
//! ```

use crate::design::LinearDesign;
use crate::drift::DriftRateError;
use crate::policy::{DecisionInput, TriggerPolicy};
use crate::table::{Decision, ErrorSums};
use crate::MAX_HORIZON;

/// Weight of the drift's growth over the last interval in the prediction
/// for the next one (frozen on training seeds).
pub const TREND: f64 = 1.0;
/// Decay time of the held drift peak, s (frozen on training seeds).
pub const MEMORY_S: f64 = 0.05;
/// The decay time once the drift has bound every hold for [`SUSTAIN_S`], s
/// (frozen on training seeds).
pub const LONG_MEMORY_S: f64 = 1.0;
/// How long the drift must bind every hold to count as continuous, s
/// (frozen on training seeds).
pub const SUSTAIN_S: f64 = 1.0;
/// The onset jerk the watchdog guards against, m/s^3 (position; the
/// attitude's, in quaternion vector part /s^3, is half): the watchdog is
/// `tau_w = (6 tol / ONSET_JERK)^(1/3)`. Far above any gust's own onset (a
/// half-sine's pi A / L is at most 10 m/s^3 in the families), because the
/// unseen growth must stay small against what the drift rule actually
/// leaves (about a tenth of the budget), not against the whole budget
/// (frozen on training seeds).
pub const ONSET_JERK: f64 = 300.0;
/// The longest watchdog hold, s, whatever the budget: a step (the paper
/// helix's mass and inertia change at its onset) has no jerk limit, and
/// every tick it goes unseen adds velocity error the loop then has to take
/// out (frozen on training seeds).
pub const MAX_WATCH_S: f64 = 0.02;
/// A drift counts as binding while the hold it allows is below this many
/// watchdog holds (issue 24, frozen on training seeds).
pub const BIND_WATCHDOGS: f64 = 2.0;
/// The shortest steady interval, ticks: a drift that binds at 1-2 ticks
/// is left to the drift rule, whose mix of 1 and 2 ticks beat periodic
/// sampling at 1-4 mm on training seeds (issue 24, frozen on training seeds).
pub const LOCK_MIN: u32 = 3;
/// The steady interval changes by one tick at most this often, s (issue
/// 24, frozen on training seeds).
pub const LOCK_DWELL_S: f64 = 2.0;
/// Decay time of the mean square error over the budget, s (issue 24,
/// frozen on training seeds): about the paper helix's mass oscillation
/// period (2.8 s); 0.5 and 1 s followed the oscillation and hunted.
pub const ERROR_MEMORY_S: f64 = 2.0;
/// The steady interval lengthens while the error's RMS over the budget is
/// below this, and shortens above 1 (issue 24, frozen on training seeds).
pub const LENGTHEN_BELOW: f64 = 0.5;
/// The hold while the estimate is unreliable, ticks (frozen on training seeds).
pub const FALLBACK_TICKS: u32 = 1;
/// An error at the sample beyond this many budgets marks the estimate
/// unreliable (frozen on training seeds).
pub const FALLBACK_AT: f64 = 4.0;
/// The default cap on the hold, ticks (`--m-max` overrides it).
pub const DEFAULT_M_MAX: usize = 50;
/// The default position budget, m: the grid tolerance with the best median
/// ratio over the training seeds of the gust families.
pub const DEFAULT_TOL_POS_M: f64 = 0.0005;
/// The default attitude budget, rad (chosen with `DEFAULT_TOL_POS_M`).
pub const DEFAULT_TOL_ATT_RAD: f64 = 0.00075;

/// See the module doc.
///
/// Reports `v = V(xi_k)` and `margin = 1 - (predicted error / budget)` of
/// the binding term over the chosen hold (NaN on fallback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptive {
    m_max: u32,
    dt: f64,
    tol_pos: f64,
    tol_att: f64,
    /// `2 K_p tol_pos` and `K_p tol_att`: the allowed `J tau`.
    budget_pos: f64,
    budget_att: f64,
    /// The watchdog hold, ticks (`<= m_max`).
    watch: u32,
    p2: [f64; 3],
    last_t: f64,
    j_pos: f64,
    j_att: f64,
    peak_pos: f64,
    peak_att: f64,
    /// Since when the drift has bound every hold (NaN: the last hold was the watchdog's).
    busy_since: f64,
    /// The steady interval of the budget servo, ticks (0: not locked).
    lock: u32,
    /// When `lock` last changed, s.
    lock_t: f64,
    /// Mean square of the error at the samples over the budget (time-weighted, decaying).
    err_ms: f64,
}

#[inline]
fn norm3(a: f64, b: f64, c: f64) -> f64 {
    (a * a + b * b + c * c).sqrt()
}

impl Adaptive {
    /// `tol_pos` (m) and `tol_att` (rad) are the error budget, `m_max` the
    /// cap on the hold; `K_p = -k[0]` and `dT` come from `design`.
    pub fn new(design: &LinearDesign, m_max: usize, tol_pos: f64, tol_att: f64) -> Result<Self, DriftRateError> {
        if !(1..=MAX_HORIZON).contains(&m_max) {
            return Err(DriftRateError::HorizonOutOfRange {
                m_max,
                max: MAX_HORIZON,
            });
        }
        for (name, value) in [("tol_pos", tol_pos), ("tol_att", tol_att)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(DriftRateError::InvalidParameter {
                    name,
                    value,
                    need: "positive and finite",
                });
            }
        }
        let k_p = -design.k()[0];
        let dt = design.dt();
        let watch_s = (6.0 * tol_pos / ONSET_JERK)
            .cbrt()
            .min((6.0 * tol_att / ONSET_JERK).cbrt())
            .min(MAX_WATCH_S);
        let watch = if watch_s / dt >= m_max as f64 {
            m_max as u32
        } else {
            ((watch_s / dt + 1e-9).floor() as u32).max(1)
        };
        let p = design.p2();
        Ok(Self {
            m_max: m_max as u32,
            dt,
            tol_pos,
            tol_att,
            budget_pos: 2.0 * k_p * tol_pos,
            budget_att: k_p * tol_att,
            watch,
            p2: [p[(0, 0)], p[(0, 1)] + p[(1, 0)], p[(1, 1)]],
            last_t: f64::NAN,
            j_pos: 0.0,
            j_att: 0.0,
            peak_pos: 0.0,
            peak_att: 0.0,
            busy_since: f64::NAN,
            lock: 0,
            lock_t: f64::NAN,
            err_ms: 0.0,
        })
    }

    /// The longest hold when nothing drifts, ticks.
    pub fn watchdog_ticks(&self) -> u32 {
        self.watch
    }

    fn fallback(&mut self, v: f64) -> Decision {
        Decision {
            m: FALLBACK_TICKS.min(self.m_max),
            v,
            margin: f64::NAN,
        }
    }
}

impl TriggerPolicy for Adaptive {
    fn name(&self) -> &'static str {
        "adaptive"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        let xi = &input.xi;
        let v = ErrorSums::from_xi(xi).quad(&self.p2);
        let elapsed = input.t - self.last_t;
        self.last_t = input.t;
        let r = &input.unmodelled_accel;
        // The first sample (elapsed NaN), a repeated time or a non-finite residual.
        if elapsed.is_nan() || elapsed <= 0.0 || !r.iter().all(|x| x.is_finite()) {
            self.j_pos = 0.0;
            self.j_att = 0.0;
            return self.fallback(v);
        }
        let e_pos = norm3(xi[6], xi[8], xi[10]);
        // Quaternion vector part: about half the angle.
        let e_att = 2.0 * norm3(xi[0], xi[2], xi[4]);
        let jp = norm3(r[3], r[4], r[5]) / elapsed;
        let jq = norm3(r[0], r[1], r[2]) / elapsed;
        // A drift that has bound every hold for SUSTAIN_S is continuous, not
        // a gust: hold its peak longer, so the hold settles to a steady
        // interval (periodic sampling is what such drift calls for).
        let memory = if input.t - self.busy_since > SUSTAIN_S {
            LONG_MEMORY_S
        } else {
            MEMORY_S
        };
        let keep = (-elapsed / memory).exp();
        let pred_p = jp + TREND * (jp - self.j_pos).max(0.0);
        let pred_q = jq + TREND * (jq - self.j_att).max(0.0);
        self.j_pos = jp;
        self.j_att = jq;
        self.peak_pos = pred_p.max(self.peak_pos * keep);
        self.peak_att = pred_q.max(self.peak_att * keep);
        let n2 = (e_pos / self.tol_pos).powi(2).max((e_att / self.tol_att).powi(2));
        let w = 1.0 - (-elapsed / ERROR_MEMORY_S).exp();
        self.err_ms += w * (n2 - self.err_ms);
        if e_pos > FALLBACK_AT * self.tol_pos || e_att > FALLBACK_AT * self.tol_att {
            if self.lock > 1 {
                // Locked and far beyond the budget: the steady interval is too long.
                self.lock -= 1;
                self.lock_t = input.t;
                return Decision {
                    m: self.lock,
                    v,
                    margin: f64::NAN,
                };
            }
            return self.fallback(v);
        }
        let tau = (self.budget_pos / self.peak_pos).min(self.budget_att / self.peak_att);
        let ticks = (tau / self.dt + 1e-9).floor();
        let m = if ticks >= f64::from(self.watch) {
            self.watch
        } else if ticks >= 1.0 {
            ticks as u32
        } else {
            1
        };
        // The drift binds while it would allow less than BIND_WATCHDOGS
        // watchdog holds (a budget loose enough to need longer holds than
        // the watchdog still sees a continuous drift as one).
        if ticks >= BIND_WATCHDOGS * f64::from(self.watch) {
            self.busy_since = f64::NAN;
        } else if self.busy_since.is_nan() {
            self.busy_since = input.t;
        }
        let sustained = input.t - self.busy_since > SUSTAIN_S;
        // A drift that keeps binding calls for periodic sampling: lock the
        // hold to a steady interval and servo it on the error reached.
        if self.lock != 0 && self.lock < LOCK_MIN {
            self.lock = 0;
        }
        let m = if sustained && (self.lock != 0 || m >= LOCK_MIN) {
            if self.lock == 0 {
                self.lock = m;
                self.lock_t = input.t;
            } else if input.t - self.lock_t >= LOCK_DWELL_S {
                let rms = self.err_ms.sqrt();
                if rms > 1.0 && self.lock > 1 {
                    self.lock -= 1;
                    self.lock_t = input.t;
                } else if rms < LENGTHEN_BELOW && self.lock < self.m_max {
                    self.lock += 1;
                    self.lock_t = input.t;
                }
            }
            self.lock
        } else {
            self.lock = 0;
            m
        };
        let hold = f64::from(m) * self.dt;
        let used = (self.peak_pos * hold / self.budget_pos).max(self.peak_att * hold / self.budget_att);
        Decision {
            m,
            v,
            margin: 1.0 - used,
        }
    }

    fn m_max(&self) -> u32 {
        self.m_max
    }

    fn reset(&mut self) {
        self.last_t = f64::NAN;
        self.j_pos = 0.0;
        self.j_att = 0.0;
        self.peak_pos = 0.0;
        self.peak_att = 0.0;
        self.busy_since = f64::NAN;
        self.lock = 0;
        self.lock_t = f64::NAN;
        self.err_ms = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(t: f64, r_pos: f64) -> DecisionInput {
        let mut u = [0.0; 6];
        u[3] = r_pos;
        DecisionInput {
            t,
            xi: [0.0; 12],
            unmodelled_accel: u,
        }
    }

    #[test]
    fn quiet_holds_the_watchdog_and_the_watchdog_follows_the_budget() {
        let d = LinearDesign::default();
        let tight = Adaptive::new(&d, 64, 0.0005, 0.00075).unwrap();
        let loose = Adaptive::new(&d, 64, 0.004, 0.006).unwrap();
        // (6 * 0.5 mm / 300)^(1/3) = 21.5 ms and 8x the budget 2x that,
        // both capped at MAX_WATCH_S = 20 ms; a budget 8x tighter halves it.
        assert_eq!(tight.watchdog_ticks(), 10);
        assert_eq!(loose.watchdog_ticks(), 10);
        assert_eq!(Adaptive::new(&d, 64, 0.0000625, 0.0001).unwrap().watchdog_ticks(), 5);
        assert_eq!(
            Adaptive::new(&d, 64, 1.0, 1.0).unwrap().watchdog_ticks(),
            10,
            "capped by MAX_WATCH_S"
        );
        let mut p = Adaptive::new(&d, 5, 0.0005, 0.00075).unwrap();
        assert_eq!(p.watchdog_ticks(), 5);
        assert_eq!(p.decide(&input(0.0, 0.0)).m, FALLBACK_TICKS, "no estimate yet");
        assert_eq!(p.decide(&input(0.002, 0.0)).m, 5);
    }

    #[test]
    fn a_growing_drift_shortens_the_hold_and_its_peak_decays() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        p.decide(&input(0.0, 0.0));
        assert_eq!(p.decide(&input(0.02, 0.0)).m, p.watchdog_ticks());
        // J = 0.02 / 0.02 = 1 m/s^3, growing from 0: predicted 2 m/s^3,
        // hold 2 * 6.3 * 0.001 / 2 = 6.3 ms = 3 ticks.
        assert_eq!(p.decide(&input(0.04, 0.02)).m, 3);
        // The same drift again: no growth, but the peak is held.
        let m2 = p.decide(&input(0.046, 0.006)).m;
        assert!(m2 <= 4, "{m2}");
        // Long quiet: the peak decays and the hold returns to the watchdog.
        let mut t = 0.046;
        let mut m = m2;
        for _ in 0..200 {
            t += f64::from(m) * 0.002;
            m = p.decide(&input(t, 0.0)).m;
        }
        assert_eq!(m, p.watchdog_ticks());
    }

    /// A drift that binds every hold for longer than SUSTAIN_S is held
    /// with the long memory: after one strong sample the hold stays short
    /// for about LONG_MEMORY_S instead of MEMORY_S. A gust-length burst
    /// keeps the short memory.
    #[test]
    fn a_sustained_drift_is_held_longer_than_a_burst() {
        let d = LinearDesign::default();
        // Steady drift J = 1 m/s^3 (hold 3 ticks at 1 mm) for `busy` s, then
        // one sample at J = 3, then quiet: ticks until the hold is back to
        // the watchdog.
        let recovery = |busy: f64| {
            let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
            p.decide(&input(0.0, 0.0));
            let mut t = 0.002;
            let mut m = p.decide(&input(t, 0.0)).m;
            while t < busy {
                t += f64::from(m) * 0.002;
                m = p.decide(&input(t, 1.0 * f64::from(m) * 0.002)).m;
                assert!(m < p.watchdog_ticks());
            }
            t += f64::from(m) * 0.002;
            m = p.decide(&input(t, 3.0 * f64::from(m) * 0.002)).m;
            let start = t;
            while m < p.watchdog_ticks() {
                t += f64::from(m) * 0.002;
                m = p.decide(&input(t, 0.0)).m;
            }
            t - start
        };
        let burst = recovery(0.5 * SUSTAIN_S);
        let sustained = recovery(2.0 * SUSTAIN_S);
        // The peak 3 (x2 with the trend) decays to the watchdog's 1.26 m/s^3:
        // about 1.6 memory times.
        assert!(burst < 3.0 * MEMORY_S, "{burst}");
        assert!(sustained > 0.5 * LONG_MEMORY_S, "{sustained}");
    }

    /// A steady drift that binds for longer than SUSTAIN_S locks the hold:
    /// the interval then lengthens a tick per LOCK_DWELL_S while the error
    /// is under half the budget (where the drift rule alone would stay at
    /// its 5 ticks), shortens while it is over, and the lock ends with the
    /// drift.
    #[test]
    fn a_drift_that_keeps_binding_locks_a_steady_interval_servoed_on_the_error() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        // J = 1.2 m/s^3 at a 1 mm budget: 2 * 6.3 * 0.001 / 1.2 = 10.5 ms, 5 ticks.
        let j = 1.2;
        let mut t = 0.0;
        let mut m = p.decide(&input(t, 0.0)).m;
        let mut run = |p: &mut Adaptive, until: f64, drift: f64, e_pos: f64, holds: &mut Vec<(f64, u32)>| {
            while t < until {
                t += f64::from(m) * 0.002;
                let mut i = input(t, drift * f64::from(m) * 0.002);
                i.xi[6] = e_pos;
                m = p.decide(&i).m;
                holds.push((t, m));
            }
        };
        let mut h = Vec::new();
        run(&mut p, 2.9, j, 0.0, &mut h);
        assert!(h.iter().filter(|&&(t, _)| t > 0.1).all(|&(_, m)| m == 5), "{h:?}");
        // Error 0 (under half the budget): one tick longer after the dwell.
        h.clear();
        run(&mut p, 5.5, j, 0.0, &mut h);
        assert!(h.iter().any(|&(_, m)| m == 6), "{h:?}");
        assert!(h.iter().all(|&(_, m)| (5..=7).contains(&m)), "{h:?}");
        let longest = h.last().unwrap().1;
        assert!(longest > 5);
        // Error at twice the budget (below the fallback's four): shorter.
        h.clear();
        run(&mut p, 10.0, j, 0.002, &mut h);
        assert!(h.last().unwrap().1 < longest, "{h:?}");
        // The drift stops: the lock ends, the watchdog's hold returns.
        h.clear();
        run(&mut p, 13.0, 0.0, 0.0, &mut h);
        assert_eq!(h.last().unwrap().1, p.watchdog_ticks(), "{h:?}");
    }

    #[test]
    fn unreliable_estimates_fall_back_to_periodic() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        p.decide(&input(0.0, 0.0));
        assert!(p.decide(&input(0.002, 0.0)).m > 1);
        assert_eq!(p.decide(&input(0.1, f64::NAN)).m, FALLBACK_TICKS);
        assert_eq!(p.decide(&input(0.1, 0.0)).m, FALLBACK_TICKS, "time did not advance");
        // An error beyond the budget: sample until it is back.
        let mut big = input(0.2, 0.0);
        big.xi[6] = 0.01;
        assert_eq!(p.decide(&big).m, FALLBACK_TICKS);
        assert!(p.decide(&input(0.3, 0.0)).m > 1);
    }

    #[test]
    fn bad_parameters_are_refused() {
        let d = LinearDesign::default();
        assert!(Adaptive::new(&d, 0, 0.001, 0.001).is_err());
        assert!(Adaptive::new(&d, MAX_HORIZON + 1, 0.001, 0.001).is_err());
        assert!(Adaptive::new(&d, 10, 0.0, 0.001).is_err());
        assert!(Adaptive::new(&d, 10, 0.001, f64::INFINITY).is_err());
        assert!(Adaptive::new(&d, 10, 0.001, 0.001).is_ok());
    }
}
