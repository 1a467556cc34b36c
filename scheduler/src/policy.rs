//! The policy seam: anything that maps the sampled error to a hold length.
//!
//! Node code holds a `Box<dyn TriggerPolicy>`; new policies (e.g. a
//! drift-rate rule using `unmodelled_accel`) plug in here without touching
//! it. `decide` runs once per sample on the control path and must not
//! allocate.

use crate::design::LinearDesign;
use crate::reference::Rule;
use crate::table::{Decision, ErrorSums, TriggerTable};
use crate::MAX_HORIZON;
use thiserror::Error;

/// What a policy sees at a sample `t_k`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionInput {
    /// Sample time (s).
    pub t: f64,
    /// `[e1, e1_dot, ..., e6, e6_dot]`, `e = y - y_d`.
    pub xi: [f64; 12],
    /// `nu0` minus the acceleration the schedule commanded, per channel;
    /// for drift-rate policies.
    pub unmodelled_accel: [f64; 6],
}

/// A sampling policy: decides how many ticks to hold after each sample.
pub trait TriggerPolicy: Send {
    /// Short stable name for logs and CLIs.
    fn name(&self) -> &'static str;
    /// The hold after this sample. Must not allocate.
    fn decide(&mut self, input: &DecisionInput) -> Decision;
    /// Longest hold this policy can return, in ticks.
    fn m_max(&self) -> u32;
    /// Forgets internal state (start of a run).
    fn reset(&mut self) {}
}

/// The paper's self-triggered policy (the reduced eq. 27 test).
#[derive(Debug, Clone, PartialEq)]
pub struct SelfTriggered {
    /// Precomputed `Q_i`.
    pub table: TriggerTable,
    /// First or literal rule.
    pub rule: Rule,
}

impl SelfTriggered {
    /// Wraps a table and a rule.
    pub fn new(table: TriggerTable, rule: Rule) -> Self {
        Self { table, rule }
    }
}

impl TriggerPolicy for SelfTriggered {
    fn name(&self) -> &'static str {
        "self-triggered"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        self.table.decide(&input.xi, self.rule)
    }

    fn m_max(&self) -> u32 {
        self.table.m_max() as u32
    }
}

/// Errors from building a [`Periodic`] policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PeriodicError {
    /// Interval outside `1..=MAX_HORIZON`.
    #[error("periodic interval {interval_ticks} ticks must be in 1..={max}")]
    IntervalOutOfRange {
        /// The rejected interval.
        interval_ticks: u32,
        /// The cap (`MAX_HORIZON`).
        max: usize,
    },
}

/// Fixed-interval sampling, the fair baseline.
///
/// Reports `v = V(xi_k)` (so logs compare with the self-triggered policy)
/// and `margin = NaN`: no test is made, so there is no margin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Periodic {
    interval_ticks: u32,
    p2: [f64; 3],
}

impl Periodic {
    /// Samples every `interval_ticks` ticks (`1..=MAX_HORIZON`); `design`
    /// supplies `P2` for the reported `V`.
    pub fn new(design: &LinearDesign, interval_ticks: u32) -> Result<Self, PeriodicError> {
        if interval_ticks == 0 || interval_ticks as usize > MAX_HORIZON {
            return Err(PeriodicError::IntervalOutOfRange {
                interval_ticks,
                max: MAX_HORIZON,
            });
        }
        let p = design.p2();
        Ok(Self {
            interval_ticks,
            p2: [p[(0, 0)], p[(0, 1)] + p[(1, 0)], p[(1, 1)]],
        })
    }

    /// The fixed hold in ticks.
    pub fn interval_ticks(&self) -> u32 {
        self.interval_ticks
    }
}

impl TriggerPolicy for Periodic {
    fn name(&self) -> &'static str {
        "periodic"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        Decision {
            m: self.interval_ticks,
            v: ErrorSums::from_xi(&input.xi).quad(&self.p2),
            margin: f64::NAN,
        }
    }

    fn m_max(&self) -> u32 {
        self.interval_ticks
    }
}
