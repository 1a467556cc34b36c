//! Policies beyond the paper's trigger: the drift-rate rule and the paper's
//! test with an absolute floor.
//!
//! # Drift rate
//!
//! The INDI law is incremental: at every sample it adds to the applied force
//! what cancels the measured output acceleration `nu0` minus the commanded
//! `nu`, so whatever unmodelled acceleration (model error, disturbance) is
//! present *at the sample* is cancelled from then on. What the open-loop
//! schedule cannot cancel is how much that unmodelled acceleration *changes*
//! during the hold. [`DecisionInput::unmodelled_accel`] — `nu0` minus what the
//! previous schedule intended at its last tick — measures exactly this
//! change over the previous interval `tau_prev`: it is already a difference,
//! not a level. So its drift rate is
//! `J = |unmodelled_accel| / tau_prev` per channel group (position
//! `p = channels 3..6`, attitude `q = channels 0..3`, Euclidean norm), not the
//! change of the residual between samples (which would be ~0 under periodic
//! sampling whatever the drift).
//!
//! A residual ramping from 0 to `J tau` over a hold acts on the PD error loop
//! `e'' = k0 e + k1 e' + d` as a mean disturbance `J tau / 2`, whose static
//! error is `J tau / (2 K_p)` (`K_p = -k0`). Keeping it within `tol_pos` (m)
//! gives `tau <= 2 K_p tol_pos / J_p`. The attitude outputs are quaternion
//! vector parts, about half the angle, so an angle tolerance `tol_att` (rad)
//! gives `tau <= K_p tol_att / J_q`. The hold is the smaller of the two in whole
//! ticks, clamped to `1..=M_max`.
//!
//! The residual also carries a part `c` that does not scale with the hold:
//! the intent is the last tick's at its start, `nu0` is measured at its end,
//! so a body turning at `Omega` under thrust acceleration `a` shows about
//! `|Omega| |a| dT` whatever the hold (0.0375 m/s^2 on the paper's helix, a
//! quarter of that on the 4x slower helix, 0 in hover). The same intra-tick
//! drift is what leaves periodic 2 ms sampling with ~2 mm of error on the
//! helix; no sampling rate removes it. With `r = c + J tau`, the naive rate
//! `|r| / tau_prev` makes the hold iterate `tau' = B tau / (c + J tau)`
//! (`B = 2 K_p tol_pos`), whose fixed point `tau = (B - c) / J` is stable for
//! `c < B`: `c` just uses up part of the tolerance. A tolerance below
//! `c / (2 K_p)` (3 mm on the paper's helix) cannot be met and drives the hold
//! to one tick.
//!
//! `J` can be held as a decaying peak: `J_hat = max(J_new, J_hat exp(-tau_prev
//! / memory))`, so one quiet sample inside a gust (the residual crosses zero at
//! a half-sine's crest) does not open a long hold. The default `memory = 0`
//! uses the latest estimate alone: the residual is already the mean drift over
//! the last hold, and on the shipped scenarios (noise-free) a memory of
//! 0.01-0.1 s changed the error at equal rate by no more than a few percent,
//! mostly for the worse. The first sample has no estimate and gets one tick.
//!
//! ```
//! use selftrig_scheduler::{DecisionInput, DriftRate, LinearDesign, TriggerPolicy};
//!
//! let design = LinearDesign::default(); // K_p = 6.3, dT = 2 ms
//! let mut p = DriftRate::new(&design, 10, 0.002, 0.003, 0.0).unwrap();
//! let mut input = DecisionInput { t: 0.0, xi: [0.0; 12], unmodelled_accel: [0.0; 6] };
//! assert_eq!(p.decide(&input).m, 1); // no estimate yet
//! input.t = 0.02;
//! assert_eq!(p.decide(&input).m, 10); // no drift: the longest hold
//! // A gust's onset: 0.0628 m/s^2 more in 20 ms, J_p = 3.14 m/s^3.
//! input.t = 0.04;
//! input.unmodelled_accel[3] = 0.0628;
//! assert_eq!(p.decide(&input).m, 4); // 2 * 6.3 * 0.002 / 3.14 = 8 ms
//! ```

use crate::design::{DesignError, LinearDesign};
use crate::policy::{DecisionInput, TriggerPolicy};
use crate::reference::{Reference, Rule};
use crate::table::{Decision, ErrorSums, TriggerTable};
use crate::MAX_HORIZON;
use thiserror::Error;

/// Errors from building a [`DriftRate`] or [`AbsoluteFloor`] policy.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DriftRateError {
    /// `m_max` outside `1..=MAX_HORIZON`.
    #[error("m_max = {m_max} must be in 1..={max}")]
    HorizonOutOfRange {
        /// The rejected horizon.
        m_max: usize,
        /// The cap (`MAX_HORIZON`).
        max: usize,
    },
    /// A tolerance, memory or floor that is negative, zero or not finite.
    #[error("{name} = {value} must be {need}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// What it must be.
        need: &'static str,
    },
    /// The trigger table of [`AbsoluteFloor`] could not be built.
    #[error(transparent)]
    Design(#[from] DesignError),
}

fn positive(name: &'static str, value: f64) -> Result<f64, DriftRateError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(DriftRateError::InvalidParameter {
            name,
            value,
            need: "positive and finite",
        })
    }
}

fn non_negative(name: &'static str, value: f64) -> Result<f64, DriftRateError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(DriftRateError::InvalidParameter {
            name,
            value,
            need: ">= 0 and finite",
        })
    }
}

fn check_m_max(m_max: usize) -> Result<(), DriftRateError> {
    if (1..=MAX_HORIZON).contains(&m_max) {
        Ok(())
    } else {
        Err(DriftRateError::HorizonOutOfRange {
            m_max,
            max: MAX_HORIZON,
        })
    }
}

#[inline]
fn norm3(v: &[f64]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn p2_coeffs(design: &LinearDesign) -> [f64; 3] {
    let p = design.p2();
    [p[(0, 0)], p[(0, 1)] + p[(1, 0)], p[(1, 1)]]
}

/// The drift-rate rule (see the module doc): the hold that keeps the error
/// caused by the unmodelled acceleration's drift within a tolerance.
///
/// Reports `v = V(xi_k)` and `margin = 1 - (predicted error / tolerance)` of
/// the binding group over the chosen hold: `>= 0` unless even one tick
/// exceeds the tolerance, NaN at the first sample (no estimate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftRate {
    m_max: u32,
    dt: f64,
    /// `2 K_p tol_pos`: the allowed `J_p tau` (m/s^2).
    budget_pos: f64,
    /// `K_p tol_att`: the allowed `J_q tau`.
    budget_att: f64,
    memory_s: f64,
    p2: [f64; 3],
    last_t: f64,
    j_pos: f64,
    j_att: f64,
}

impl DriftRate {
    /// `tol_pos` in m, `tol_att` in rad, `memory_s` the decay time of the
    /// held drift-rate peak (0: no memory). `K_p = -k[0]` and `dT` come from
    /// `design`.
    pub fn new(
        design: &LinearDesign,
        m_max: usize,
        tol_pos: f64,
        tol_att: f64,
        memory_s: f64,
    ) -> Result<Self, DriftRateError> {
        check_m_max(m_max)?;
        let tol_pos = positive("tol_pos", tol_pos)?;
        let tol_att = positive("tol_att", tol_att)?;
        let memory_s = non_negative("memory_s", memory_s)?;
        let k_p = -design.k()[0];
        Ok(Self {
            m_max: m_max as u32,
            dt: design.dt(),
            budget_pos: 2.0 * k_p * tol_pos,
            budget_att: k_p * tol_att,
            memory_s,
            p2: p2_coeffs(design),
            last_t: f64::NAN,
            j_pos: 0.0,
            j_att: 0.0,
        })
    }

    /// The current drift-rate estimates `(J_p, J_q)`: m/s^3 and (quaternion
    /// vector part)/s^3.
    pub fn drift_rates(&self) -> (f64, f64) {
        (self.j_pos, self.j_att)
    }

    /// The hold in ticks for drift rates `j_pos`, `j_att`:
    /// `min(2 K_p tol_p / J_p, K_p tol_a / J_q)` in whole ticks, in `1..=M_max`.
    /// Zero drift gives `M_max`; a NaN or infinite rate gives 1.
    pub fn interval_for(&self, j_pos: f64, j_att: f64) -> u32 {
        if j_pos.is_nan() || j_att.is_nan() {
            return 1;
        }
        let tau = (self.budget_pos / j_pos).min(self.budget_att / j_att);
        let ticks = (tau / self.dt + 1e-9).floor();
        if ticks >= f64::from(self.m_max) {
            self.m_max
        } else if ticks >= 1.0 {
            ticks as u32
        } else {
            1
        }
    }
}

impl TriggerPolicy for DriftRate {
    fn name(&self) -> &'static str {
        "drift-rate"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        let v = ErrorSums::from_xi(&input.xi).quad(&self.p2);
        let elapsed = input.t - self.last_t;
        self.last_t = input.t;
        // Also catches the first sample (elapsed NaN).
        if elapsed.is_nan() || elapsed <= 0.0 {
            return Decision {
                m: 1,
                v,
                margin: f64::NAN,
            };
        }
        let r = &input.unmodelled_accel;
        let mut jp = norm3(&r[3..6]) / elapsed;
        let mut jq = norm3(&r[0..3]) / elapsed;
        // A NaN residual must not be forgotten by max(): treat it as unbounded.
        if jp.is_nan() {
            jp = f64::INFINITY;
        }
        if jq.is_nan() {
            jq = f64::INFINITY;
        }
        if self.memory_s > 0.0 {
            let keep = (-elapsed / self.memory_s).exp();
            jp = jp.max(self.j_pos * keep);
            jq = jq.max(self.j_att * keep);
        }
        self.j_pos = jp;
        self.j_att = jq;
        let m = self.interval_for(jp, jq);
        let tau = f64::from(m) * self.dt;
        let used = (jp * tau / self.budget_pos).max(jq * tau / self.budget_att);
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
    }
}

/// The paper's test with an absolute floor: while `V(xi_k) < v_floor` the
/// test is skipped and the hold is `M_max`; above it, the paper's reduced
/// test decides. Meant to stop the scale-invariant test from bursting at
/// 2 ms when the error is already negligible.
///
/// Reports the table's decision above the floor; below it `margin = NaN`
/// (no test made).
#[derive(Debug, Clone, PartialEq)]
pub struct AbsoluteFloor {
    table: TriggerTable,
    rule: Rule,
    v_floor: f64,
}

impl AbsoluteFloor {
    /// The paper's test for `reference`, `m_max` and `rule`, skipped below
    /// `v_floor` (units of `V = sum_c xi_c^T P2 xi_c`).
    pub fn new(
        design: &LinearDesign,
        reference: Reference,
        m_max: usize,
        rule: Rule,
        v_floor: f64,
    ) -> Result<Self, DriftRateError> {
        check_m_max(m_max)?;
        let v_floor = non_negative("v_floor", v_floor)?;
        Ok(Self {
            table: TriggerTable::new(design, reference, m_max)?,
            rule,
            v_floor,
        })
    }

    /// The floor on `V`.
    pub fn v_floor(&self) -> f64 {
        self.v_floor
    }
}

impl TriggerPolicy for AbsoluteFloor {
    fn name(&self) -> &'static str {
        "absolute-floor"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        let v = self.table.v(&ErrorSums::from_xi(&input.xi));
        if v < self.v_floor {
            return Decision {
                m: self.table.m_max() as u32,
                v,
                margin: f64::NAN,
            };
        }
        self.table.decide(&input.xi, self.rule)
    }

    fn m_max(&self) -> u32 {
        self.table.m_max() as u32
    }
}
