//! Which trigger policy a run uses: the scenario's `[trigger]` section with
//! command-line overrides, turned into a `TriggerPolicy` and its linear design.

use crate::scenario::{PolicyKind, ReferenceKind, RuleKind, Scenario};
use selftrig_scheduler::{LinearDesign, Periodic, Reference, SelfTriggered, TriggerPolicy, TriggerTable};
use serde::{Deserialize, Serialize};

/// A fully resolved policy choice.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PolicySpec {
    pub kind: PolicyKind,
    pub reference: ReferenceKind,
    pub lambda: Option<f64>,
    pub m_max: usize,
    pub rule: RuleKind,
    pub interval_ticks: usize,
}

/// Optional overrides, as the CLI collects them.
#[derive(Debug, Clone, Copy, Default)]
pub struct PolicyOverrides {
    pub kind: Option<PolicyKind>,
    pub reference: Option<ReferenceKind>,
    pub lambda: Option<f64>,
    pub m_max: Option<usize>,
    pub rule: Option<RuleKind>,
    pub interval_ticks: Option<usize>,
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("--reference exp needs --lambda (the decay rate of V, 1/s)")]
    MissingLambda,
    #[error("invalid --lambda {0}: must be positive and finite")]
    BadLambda(f64),
    #[error("invalid M_max {0}: must lie in 1..={max}", max = crate::messages::MAX_HORIZON)]
    BadMMax(usize),
    #[error("invalid periodic interval {0} ticks: must lie in 1..={max}", max = crate::messages::MAX_HORIZON)]
    BadInterval(usize),
    #[error("trigger design: {0}")]
    Design(#[from] selftrig_scheduler::DesignError),
    #[error("periodic policy: {0}")]
    Periodic(#[from] selftrig_scheduler::PeriodicError),
}

impl PolicySpec {
    pub fn resolve(scenario: &Scenario, o: &PolicyOverrides) -> Result<Self, PolicyError> {
        let t = &scenario.trigger;
        let spec = PolicySpec {
            kind: o.kind.unwrap_or(t.policy),
            reference: o.reference.unwrap_or(t.reference),
            lambda: o.lambda.or(t.lambda),
            m_max: o.m_max.unwrap_or(t.m_max),
            rule: o.rule.unwrap_or(t.rule),
            interval_ticks: o.interval_ticks.unwrap_or(t.periodic_interval_ticks),
        };
        spec.check()?;
        Ok(spec)
    }

    fn check(&self) -> Result<(), PolicyError> {
        if self.m_max == 0 || self.m_max > crate::messages::MAX_HORIZON {
            return Err(PolicyError::BadMMax(self.m_max));
        }
        if self.interval_ticks == 0 || self.interval_ticks > crate::messages::MAX_HORIZON {
            return Err(PolicyError::BadInterval(self.interval_ticks));
        }
        match (self.reference, self.lambda) {
            (ReferenceKind::Exp, None) => Err(PolicyError::MissingLambda),
            (_, Some(l)) if !(l.is_finite() && l > 0.0) => Err(PolicyError::BadLambda(l)),
            _ => Ok(()),
        }
    }

    /// The same spec as a periodic policy at `interval_ticks`.
    pub fn periodic(&self, interval_ticks: usize) -> Self {
        Self {
            kind: PolicyKind::Periodic,
            interval_ticks,
            ..*self
        }
    }

    pub fn scheduler_reference(&self) -> Reference {
        match self.reference {
            ReferenceKind::Exp => Reference::Exp {
                lambda: self.lambda.unwrap_or(f64::NAN),
            },
            ReferenceKind::Cl => Reference::ClosedLoop,
        }
    }

    /// A short label: `self-triggered` or `periodic-5` (used as directory name).
    pub fn label(&self) -> String {
        match self.kind {
            PolicyKind::SelfTriggered => "self-triggered".to_string(),
            PolicyKind::Periodic => format!("periodic-{}", self.interval_ticks),
        }
    }

    pub fn design(&self, scenario: &Scenario) -> Result<LinearDesign, PolicyError> {
        Ok(LinearDesign::new(scenario.control.gains, scenario.control.dt_s)?)
    }

    pub fn build(&self, scenario: &Scenario) -> Result<Box<dyn TriggerPolicy>, PolicyError> {
        let design = self.design(scenario)?;
        Ok(match self.kind {
            PolicyKind::SelfTriggered => {
                let table = TriggerTable::new(&design, self.scheduler_reference(), self.m_max)?;
                Box::new(SelfTriggered::new(table, self.rule.into()))
            }
            PolicyKind::Periodic => Box::new(Periodic::new(&design, self.interval_ticks as u32)?),
        })
    }
}
