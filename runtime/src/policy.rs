//! Which trigger policy a run uses: the scenario's `[trigger]` section with
//! command-line overrides, turned into a `TriggerPolicy` and its linear design.
//!
//! # Example
//!
//! Resolve the paper scenario's policy with one override, as `selftrig run
//! --policy drift-rate --tol-pos 0.004` does, build it, and ask it for a hold:
//!
//! ```
//! use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
//! use selftrig_runtime::scenario::{PolicyKind, Scenario};
//! use selftrig_scheduler::DecisionInput;
//!
//! let scenario = Scenario::load("paper-helix").unwrap();
//! let overrides = PolicyOverrides {
//!     kind: Some(PolicyKind::DriftRate),
//!     tol_pos_m: Some(0.004),
//!     ..Default::default()
//! };
//! let spec = PolicySpec::resolve(&scenario, &overrides).unwrap();
//! assert_eq!(spec.label(), "drift-rate"); // the run's directory name
//! assert_eq!(spec.m_max, scenario.trigger.m_max); // not overridden: the scenario's
//!
//! let mut policy = spec.build(&scenario).unwrap();
//! let mut input = DecisionInput { t: 0.0, xi: [0.0; 12], unmodelled_accel: [0.0; 6] };
//! assert_eq!(policy.decide(&input).m, 1); // no drift estimate yet: one tick
//! input.t = 0.02;
//! assert_eq!(policy.decide(&input).m, policy.m_max()); // no drift: the longest hold
//!
//! // Bad values are refused with the option's name.
//! let bad = PolicyOverrides { m_max: Some(0), ..Default::default() };
//! let err = PolicySpec::resolve(&scenario, &bad).unwrap_err();
//! assert!(err.to_string().contains("M_max"));
//! ```

use crate::scenario::{PolicyKind, ReferenceKind, RuleKind, Scenario};
use selftrig_scheduler::adaptive::Watchdog;
use selftrig_scheduler::{
    AbsoluteFloor, Adaptive, DriftRate, LinearDesign, Periodic, Reference, SelfTriggered, TriggerPolicy, TriggerTable,
};
use serde::{Deserialize, Serialize};

/// The largest [`PolicySpec::spread_share`]: a hold shortened by more than
/// half would spread loops at the price of more samples than it saves.
pub const MAX_SPREAD_SHARE: f64 = 0.5;

/// A fully resolved policy choice. Every kind carries every parameter; each
/// kind reads only its own (`reference`, `lambda`, `rule` for the paper's
/// test; `tol_*` and `drift_memory_s` for drift-rate; `v_floor` for
/// absolute-floor; `interval_ticks` for periodic; `m_max` for all but periodic).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PolicySpec {
    /// Which policy.
    pub kind: PolicyKind,
    /// Design reference V_b of the paper's test.
    pub reference: ReferenceKind,
    /// Decay rate of V for the `exp` reference, 1/s.
    pub lambda: Option<f64>,
    /// Longest hold, ticks.
    pub m_max: usize,
    /// How m_k is read off the sigma sequence.
    pub rule: RuleKind,
    /// Interval of the periodic policy, ticks.
    pub interval_ticks: usize,
    /// Drift-rate position tolerance, m.
    #[serde(default = "crate::scenario::default_tol_pos_m")]
    pub tol_pos_m: f64,
    /// Drift-rate attitude tolerance, rad.
    #[serde(default = "crate::scenario::default_tol_att_rad")]
    pub tol_att_rad: f64,
    /// Decay time of the drift-rate peak estimate, s (0: no memory).
    #[serde(default = "crate::scenario::default_drift_memory_s")]
    pub drift_memory_s: f64,
    /// Absolute-floor policy: V below which the paper's test is skipped.
    #[serde(default = "crate::scenario::default_v_floor")]
    pub v_floor: f64,
    /// Shortest commanded horizon, ticks (0: the hold m_k). A controller that
    /// talks to its vehicle over a network sends forces for at least this many
    /// ticks, however soon it samples again, so a command delayed past its
    /// first tick still has ticks to play: the delay-tolerant periodic
    /// baseline (`periodic:1:horizon=5`). Any policy may use it.
    #[serde(default)]
    pub horizon_ticks: usize,
    /// Share of a hold a loop may give up so that its next read falls on a
    /// tick few other loops of the same controller read at (0: the hold as
    /// the policy decides it; beyond the paper, see
    /// [`ReadBook`](crate::nodes::ReadBook)). Any shorter hold is as safe;
    /// it costs at most this share more samples and keeps loops that share
    /// a computer out of phase.
    #[serde(default)]
    pub spread_share: f64,
    /// Adaptive's watchdog from the largest acceleration to expect unseen,
    /// m/s^2: quiet holds of `sqrt(2 tol_pos / a)`, up to M_max (`None`:
    /// the onset-jerk rule, at most 20 ms; see
    /// [`Watchdog`]).
    #[serde(default)]
    pub watch_accel_mps2: Option<f64>,
}

/// Optional overrides, as the CLI collects them.
#[derive(Debug, Clone, Copy, Default)]
pub struct PolicyOverrides {
    /// `--policy`.
    pub kind: Option<PolicyKind>,
    /// `--reference`.
    pub reference: Option<ReferenceKind>,
    /// `--lambda`.
    pub lambda: Option<f64>,
    /// `--m-max`.
    pub m_max: Option<usize>,
    /// `--rule`.
    pub rule: Option<RuleKind>,
    /// `--interval`.
    pub interval_ticks: Option<usize>,
    /// `--tol-pos`.
    pub tol_pos_m: Option<f64>,
    /// `--tol-att`.
    pub tol_att_rad: Option<f64>,
    /// `--drift-memory`.
    pub drift_memory_s: Option<f64>,
    /// `--v-floor`.
    pub v_floor: Option<f64>,
    /// `--horizon`.
    pub horizon_ticks: Option<usize>,
    /// `--spread`.
    pub spread_share: Option<f64>,
    /// `--watch-accel`.
    pub watch_accel_mps2: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
/// A policy that cannot be built from the scenario and the overrides.
pub enum PolicyError {
    #[error("--reference exp needs --lambda (the decay rate of V, 1/s)")]
    /// `reference = exp` without a lambda.
    MissingLambda,
    #[error("invalid --lambda {0}: must be positive and finite")]
    /// Lambda not positive and finite.
    BadLambda(f64),
    #[error("invalid M_max {0}: must lie in 1..={max}", max = crate::messages::MAX_HORIZON)]
    /// M_max outside 1..=[`MAX_HORIZON`](crate::messages::MAX_HORIZON).
    BadMMax(usize),
    #[error("invalid periodic interval {0} ticks: must lie in 1..={max}", max = crate::messages::MAX_HORIZON)]
    /// Periodic interval outside 1..=[`MAX_HORIZON`](crate::messages::MAX_HORIZON).
    BadInterval(usize),
    #[error("invalid --horizon {0} ticks: must lie in 0..={max} (0: the hold)", max = crate::messages::MAX_HORIZON)]
    /// Commanded horizon above [`MAX_HORIZON`](crate::messages::MAX_HORIZON).
    BadHorizon(usize),
    #[error("invalid {name} {value}: must be {need}")]
    /// A tolerance, memory or floor out of range.
    BadParameter {
        /// The option, e.g. `--tol-pos`.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must be.
        need: &'static str,
    },
    #[error("drift-rate policy: {0}")]
    /// The drift-rate policy refused its parameters.
    Drift(#[from] selftrig_scheduler::DriftRateError),
    #[error("trigger design: {0}")]
    /// The trigger design refused the gains, the tick or lambda.
    Design(#[from] selftrig_scheduler::DesignError),
    #[error("periodic policy: {0}")]
    /// The periodic policy refused its interval.
    Periodic(#[from] selftrig_scheduler::PeriodicError),
}

impl PolicySpec {
    /// The scenario's `[trigger]` with the overrides on top, checked.
    pub fn resolve(scenario: &Scenario, o: &PolicyOverrides) -> Result<Self, PolicyError> {
        let t = &scenario.trigger;
        let spec = PolicySpec {
            kind: o.kind.unwrap_or(t.policy),
            reference: o.reference.unwrap_or(t.reference),
            lambda: o.lambda.or(t.lambda),
            m_max: o.m_max.unwrap_or(t.m_max),
            rule: o.rule.unwrap_or(t.rule),
            interval_ticks: o.interval_ticks.unwrap_or(t.periodic_interval_ticks),
            tol_pos_m: o.tol_pos_m.unwrap_or(t.tol_pos_m),
            tol_att_rad: o.tol_att_rad.unwrap_or(t.tol_att_rad),
            drift_memory_s: o.drift_memory_s.unwrap_or(t.drift_memory_s),
            v_floor: o.v_floor.unwrap_or(t.v_floor),
            horizon_ticks: o.horizon_ticks.unwrap_or(0),
            spread_share: o.spread_share.unwrap_or(0.0),
            watch_accel_mps2: o.watch_accel_mps2,
        };
        let mut spec = spec;
        if spec.kind == PolicyKind::Adaptive && t.policy != PolicyKind::Adaptive {
            // The scenario's budget and M_max belong to another policy:
            // adaptive takes its own defaults (frozen on training seeds).
            spec.m_max = o.m_max.unwrap_or(selftrig_scheduler::adaptive::DEFAULT_M_MAX);
            spec.tol_pos_m = o.tol_pos_m.unwrap_or(selftrig_scheduler::adaptive::DEFAULT_TOL_POS_M);
            spec.tol_att_rad = o
                .tol_att_rad
                .unwrap_or(selftrig_scheduler::adaptive::DEFAULT_TOL_ATT_RAD);
        }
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
        if self.horizon_ticks > crate::messages::MAX_HORIZON {
            return Err(PolicyError::BadHorizon(self.horizon_ticks));
        }
        let positive = |name, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(PolicyError::BadParameter {
                    name,
                    value,
                    need: "positive and finite",
                })
            }
        };
        let non_negative = |name, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(PolicyError::BadParameter {
                    name,
                    value,
                    need: ">= 0 and finite",
                })
            }
        };
        positive("--tol-pos", self.tol_pos_m)?;
        positive("--tol-att", self.tol_att_rad)?;
        non_negative("--drift-memory", self.drift_memory_s)?;
        non_negative("--v-floor", self.v_floor)?;
        if let Some(a) = self.watch_accel_mps2 {
            positive("--watch-accel", a)?;
        }
        if !(0.0..=MAX_SPREAD_SHARE).contains(&self.spread_share) {
            return Err(PolicyError::BadParameter {
                name: "--spread",
                value: self.spread_share,
                need: "a share in 0..=0.5 of the hold",
            });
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

    /// The scheduler's reference, lambda folded in (NaN when missing, which the
    /// trigger design refuses).
    pub fn scheduler_reference(&self) -> Reference {
        match self.reference {
            ReferenceKind::Exp => Reference::Exp {
                lambda: self.lambda.unwrap_or(f64::NAN),
            },
            ReferenceKind::Cl => Reference::ClosedLoop,
        }
    }

    /// A short label: `self-triggered`, `drift-rate`, `absolute-floor` or
    /// `periodic-5`, with `-h<L>` for a commanded horizon of at least L
    /// ticks (`periodic-1-h5`; used as directory name).
    pub fn label(&self) -> String {
        let name = match self.kind {
            PolicyKind::Periodic => format!("periodic-{}", self.interval_ticks),
            k => k.name().to_string(),
        };
        let name = match self.horizon_ticks {
            0 => name,
            h => format!("{name}-h{h}"),
        };
        let name = match self.adaptive_watch_accel() {
            Some(a) => format!("{name}-watch{a}"),
            None => name,
        };
        if self.spread_share > 0.0 {
            format!("{name}-spread{}", self.spread_share)
        } else {
            name
        }
    }

    /// The watchdog acceleration, where it applies (adaptive alone reads it).
    fn adaptive_watch_accel(&self) -> Option<f64> {
        self.watch_accel_mps2.filter(|_| self.kind == PolicyKind::Adaptive)
    }

    /// The label with the parameters that matter for its kind, e.g.
    /// `self-triggered exp:3 M10`, `drift-rate 2mm/3mrad M10`,
    /// `absolute-floor cl V<5e-6 M10`, `periodic-5` (sweep tables).
    pub fn setting(&self) -> String {
        let reference = match self.reference {
            ReferenceKind::Cl => "cl".to_string(),
            ReferenceKind::Exp => format!("exp:{}", self.lambda.unwrap_or(f64::NAN)),
        };
        match self.kind {
            PolicyKind::Periodic => self.label(),
            _ if self.horizon_ticks > 0 => format!("{} h{}", self.label(), self.horizon_ticks),
            PolicyKind::SelfTriggered => format!("self-triggered {reference} M{}", self.m_max),
            PolicyKind::AbsoluteFloor => {
                format!("absolute-floor {reference} V<{:e} M{}", self.v_floor, self.m_max)
            }
            PolicyKind::DriftRate | PolicyKind::Adaptive => format!(
                "{} {}mm/{}mrad M{}{}",
                self.kind.name(),
                self.tol_pos_m * 1e3,
                self.tol_att_rad * 1e3,
                self.m_max,
                self.adaptive_watch_accel()
                    .map_or(String::new(), |a| format!(" W{a}m/s2"))
            ),
        }
    }

    /// The linear design (P2, lambda_o, M_a) of the scenario's gains and tick.
    pub fn design(&self, scenario: &Scenario) -> Result<LinearDesign, PolicyError> {
        Ok(LinearDesign::new(scenario.control.gains, scenario.control.dt_s)?)
    }

    /// The trigger policy itself, as every driver runs it.
    pub fn build(&self, scenario: &Scenario) -> Result<Box<dyn TriggerPolicy>, PolicyError> {
        let design = self.design(scenario)?;
        Ok(match self.kind {
            PolicyKind::SelfTriggered => {
                let table = TriggerTable::new(&design, self.scheduler_reference(), self.m_max)?;
                Box::new(SelfTriggered::new(table, self.rule.into()))
            }
            PolicyKind::Periodic => Box::new(Periodic::new(&design, self.interval_ticks as u32)?),
            PolicyKind::DriftRate => Box::new(DriftRate::new(
                &design,
                self.m_max,
                self.tol_pos_m,
                self.tol_att_rad,
                self.drift_memory_s,
            )?),
            PolicyKind::Adaptive => Box::new(Adaptive::with_watchdog(
                &design,
                self.m_max,
                self.tol_pos_m,
                self.tol_att_rad,
                self.watch_accel_mps2.map_or(Watchdog::Onset, Watchdog::Accel),
            )?),
            PolicyKind::AbsoluteFloor => Box::new(AbsoluteFloor::new(
                &design,
                self.scheduler_reference(),
                self.m_max,
                self.rule.into(),
                self.v_floor,
            )?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{DEFAULT_DRIFT_MEMORY_S, DEFAULT_TOL_POS_M, DEFAULT_V_FLOOR};

    fn helix() -> Scenario {
        Scenario::load("paper-helix").unwrap()
    }

    #[test]
    fn drift_rate_resolves_with_overrides_and_builds() {
        let s = helix();
        let o = PolicyOverrides {
            kind: Some(PolicyKind::DriftRate),
            tol_pos_m: Some(0.004),
            tol_att_rad: Some(0.006),
            m_max: Some(25),
            ..Default::default()
        };
        let spec = PolicySpec::resolve(&s, &o).unwrap();
        assert_eq!(spec.label(), "drift-rate");
        assert_eq!(spec.setting(), "drift-rate 4mm/6mrad M25");
        assert_eq!(spec.drift_memory_s, DEFAULT_DRIFT_MEMORY_S);
        let p = spec.build(&s).unwrap();
        assert_eq!(p.name(), "drift-rate");
        assert_eq!(p.m_max(), 25);
        let floor = PolicySpec {
            kind: PolicyKind::AbsoluteFloor,
            ..spec
        };
        assert_eq!(floor.build(&s).unwrap().name(), "absolute-floor");
        assert_eq!(floor.label(), "absolute-floor");
        // The existing names are unchanged.
        assert_eq!(spec.periodic(5).label(), "periodic-5");
        assert_eq!(
            PolicySpec {
                kind: PolicyKind::SelfTriggered,
                ..spec
            }
            .label(),
            "self-triggered"
        );
    }

    /// On a scenario whose `[trigger]` is another policy's, adaptive takes
    /// its own frozen defaults, and explicit overrides still win.
    #[test]
    fn adaptive_takes_its_defaults_unless_told() {
        use selftrig_scheduler::adaptive::{DEFAULT_M_MAX, DEFAULT_TOL_ATT_RAD, DEFAULT_TOL_POS_M};
        let s = helix();
        let mut o = PolicyOverrides {
            kind: Some(PolicyKind::Adaptive),
            ..Default::default()
        };
        let spec = PolicySpec::resolve(&s, &o).unwrap();
        assert_eq!(
            (spec.m_max, spec.tol_pos_m, spec.tol_att_rad),
            (DEFAULT_M_MAX, DEFAULT_TOL_POS_M, DEFAULT_TOL_ATT_RAD)
        );
        assert_eq!(spec.build(&s).unwrap().name(), "adaptive");
        assert_eq!(spec.setting(), "adaptive 0.5mm/0.75mrad M50");
        o.m_max = Some(12);
        o.tol_pos_m = Some(0.003);
        let spec = PolicySpec::resolve(&s, &o).unwrap();
        assert_eq!((spec.m_max, spec.tol_pos_m), (12, 0.003));
    }

    #[test]
    fn bad_tolerances_are_refused() {
        let s = helix();
        for (o, key) in [
            (
                PolicyOverrides {
                    tol_pos_m: Some(0.0),
                    ..Default::default()
                },
                "--tol-pos",
            ),
            (
                PolicyOverrides {
                    tol_att_rad: Some(f64::NAN),
                    ..Default::default()
                },
                "--tol-att",
            ),
            (
                PolicyOverrides {
                    drift_memory_s: Some(-1.0),
                    ..Default::default()
                },
                "--drift-memory",
            ),
            (
                PolicyOverrides {
                    v_floor: Some(-1.0),
                    ..Default::default()
                },
                "--v-floor",
            ),
        ] {
            let e = PolicySpec::resolve(&s, &o).unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
    }

    #[test]
    fn the_watchdog_acceleration_names_adaptive_alone() {
        let o = PolicyOverrides {
            kind: Some(PolicyKind::Adaptive),
            watch_accel_mps2: Some(0.8),
            ..Default::default()
        };
        let spec = PolicySpec::resolve(&helix(), &o).unwrap();
        assert_eq!(spec.label(), "adaptive-watch0.8");
        assert!(spec.setting().ends_with(" W0.8m/s2"), "{}", spec.setting());
        let drift = PolicySpec {
            kind: PolicyKind::DriftRate,
            ..spec
        };
        assert_eq!(drift.label(), "drift-rate");
        assert!(!drift.setting().contains('W'), "{}", drift.setting());
    }

    #[test]
    fn specs_written_before_the_new_fields_still_parse() {
        let old =
            r#"{"kind":"self-triggered","reference":"cl","lambda":null,"m_max":10,"rule":"first","interval_ticks":1}"#;
        let spec: PolicySpec = serde_json::from_str(old).unwrap();
        assert_eq!(spec.tol_pos_m, DEFAULT_TOL_POS_M);
        assert_eq!(spec.v_floor, DEFAULT_V_FLOOR);
        let json = serde_json::to_string(&PolicySpec {
            kind: PolicyKind::DriftRate,
            ..spec
        })
        .unwrap();
        assert!(json.contains(r#""kind":"drift-rate""#), "{json}");
        let back: PolicySpec = serde_json::from_str(&json).unwrap();
        assert_eq!(back.kind, PolicyKind::DriftRate);
    }

    #[test]
    fn scenario_trigger_section_takes_the_new_keys() {
        let text = crate::scenario::embedded_text("paper-helix").unwrap().replace(
            "policy = \"self-triggered\"",
            "policy = \"drift-rate\"\ntol_pos_m = 0.005",
        );
        let s = Scenario::parse(&text, "x.toml").unwrap();
        let spec = PolicySpec::resolve(&s, &PolicyOverrides::default()).unwrap();
        assert_eq!((spec.kind, spec.tol_pos_m), (PolicyKind::DriftRate, 0.005));
        let bad = text.replace("tol_pos_m = 0.005", "tol_pos_m = -0.005");
        let e = Scenario::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("trigger.tol_pos_m"), "{e}");
    }
}
