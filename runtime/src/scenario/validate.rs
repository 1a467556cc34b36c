//! Range checks serde cannot express, with errors that name the key and its
//! line, and the limits they enforce.

use super::{ReferenceKind, Scenario, ScenarioError, MIN_HANG_TIMEOUT_S};
use crate::messages::MAX_HORIZON;
use nalgebra::Vector3;

/// Longest run a scenario may ask for, s (one day): the tick counter, the
/// soak's statistics and every duration derived from the run stay far from
/// overflow. A run that records every tick has its own, lower, limit.
pub const MAX_DURATION_S: f64 = 86_400.0;

/// Most control ticks in a run (a day at 2 ms, and some).
pub const MAX_TICKS: u64 = 50_000_000;

/// Most ticks of a run that keeps one trajectory row per tick in memory
/// (`sim`, `run`, `sweep`): an hour at 2 ms, about 0.5 GB of rows.
pub const MAX_RECORDED_TICKS: u64 = 1_800_000;

/// Most plant integration steps per control tick (each is one RK4 step).
pub const MAX_SUBSTEPS: f64 = 1000.0;

/// Longest supervision or failsafe time (`graph.*_s` except the backoff), s.
pub const MAX_GRAPH_TIME_S: f64 = 3600.0;

/// Longest first restart backoff, s; it doubles up to 2^10 times, so the
/// longest wait stays under a day.
pub const MAX_RESTART_BACKOFF_S: f64 = 60.0;

/// Most restarts of one node in a run.
pub const MAX_RESTARTS: u32 = 100_000;

/// Longest modelled command latency, us (the plant queues what is in flight).
pub const MAX_COMMAND_LATENCY_US: f64 = 100_000.0;

impl Scenario {
    fn invalid(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            source_name: self.source_name.clone(),
            line: find_key_line(&self.source_text, key),
            key: key.to_string(),
            message: message.into(),
        }
    }

    /// Range checks serde cannot express, then the controller and the
    /// scenario's trigger policy built as a run builds them: a scenario that
    /// passes is one that runs. Each error names the offending key.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let pos = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(self.invalid(key, format!("must be a positive finite number, got {v}")))
            }
        };
        let finite = |key: &str, vs: &[f64]| -> Result<(), ScenarioError> {
            match vs.iter().find(|v| !v.is_finite()) {
                None => Ok(()),
                Some(v) => Err(self.invalid(key, format!("must be finite, got {v}"))),
            }
        };
        let at_most = |key: &str, v: f64, max: f64, unit: &str| -> Result<(), ScenarioError> {
            if v <= max {
                Ok(())
            } else {
                Err(self.invalid(key, format!("must be at most {max} {unit}, got {v}")))
            }
        };
        pos("duration_s", self.duration_s)?;
        at_most("duration_s", self.duration_s, MAX_DURATION_S, "s")?;
        finite("settle_s", &[self.settle_s])?;
        if self.settle_s < 0.0 || self.settle_s >= self.duration_s {
            return Err(self.invalid(
                "settle_s",
                format!(
                    "must lie in [0, duration_s = {}), got {}",
                    self.duration_s, self.settle_s
                ),
            ));
        }
        let c = &self.control;
        pos("control.dt_s", c.dt_s)?;
        if self.ticks() == 0 {
            return Err(self.invalid(
                "control.dt_s",
                format!(
                    "must not exceed duration_s = {} (a run needs one tick), got {}",
                    self.duration_s, c.dt_s
                ),
            ));
        }
        if self.ticks() > MAX_TICKS {
            return Err(self.invalid(
                "control.dt_s",
                format!(
                    "duration_s / dt_s = {} ticks, more than {MAX_TICKS}: a longer tick or a shorter run",
                    self.ticks()
                ),
            ));
        }
        finite("control.gains", &c.gains)?;
        // Per channel s^2 - k1 s - k0: Hurwitz iff both coefficients are positive.
        if !(c.gains[0] < 0.0 && c.gains[1] < 0.0) {
            return Err(self.invalid(
                "control.gains",
                format!("K = {:?} is not Hurwitz: A + BK needs both gains negative", c.gains),
            ));
        }
        let t = &self.trigger;
        if t.m_max == 0 || t.m_max > MAX_HORIZON {
            return Err(self.invalid(
                "trigger.m_max",
                format!(
                    "must lie in 1..={MAX_HORIZON} (the Command message holds at most {MAX_HORIZON} ticks), got {}",
                    t.m_max
                ),
            ));
        }
        if t.periodic_interval_ticks == 0 || t.periodic_interval_ticks > MAX_HORIZON {
            return Err(self.invalid(
                "trigger.periodic_interval_ticks",
                format!("must lie in 1..={MAX_HORIZON}, got {}", t.periodic_interval_ticks),
            ));
        }
        pos("trigger.tol_pos_m", t.tol_pos_m)?;
        pos("trigger.tol_att_rad", t.tol_att_rad)?;
        finite("trigger.drift_memory_s", &[t.drift_memory_s])?;
        if t.drift_memory_s < 0.0 {
            return Err(self.invalid("trigger.drift_memory_s", "must not be negative"));
        }
        finite("trigger.v_floor", &[t.v_floor])?;
        if t.v_floor < 0.0 {
            return Err(self.invalid("trigger.v_floor", "must not be negative"));
        }
        if let Some(l) = t.lambda {
            pos("trigger.lambda", l)?;
        } else if t.reference == ReferenceKind::Exp {
            return Err(self.invalid(
                "trigger.lambda",
                "reference = \"exp\" needs lambda (a decay rate of V, 1/s)",
            ));
        }
        let n = &self.nominal;
        pos("nominal.mass", n.mass)?;
        pos("nominal.arm", n.arm)?;
        for (i, v) in n.inertia_diag.iter().enumerate() {
            pos(&format!("nominal.inertia_diag[{i}]"), *v)?;
        }
        let p = &self.plant;
        pos("plant.step_s", p.step_s)?;
        let substeps = c.dt_s / p.step_s;
        if (substeps - substeps.round()).abs() > 1e-9 || substeps.round() < 1.0 || substeps > MAX_SUBSTEPS {
            return Err(self.invalid(
                "plant.step_s",
                format!(
                    "must divide control.dt_s = {} into 1..={MAX_SUBSTEPS} whole steps, got {}",
                    c.dt_s, p.step_s
                ),
            ));
        }
        pos("plant.mass", p.mass)?;
        pos("plant.arm", p.arm)?;
        for (i, v) in p.inertia_diag.iter().enumerate() {
            pos(&format!("plant.inertia_diag[{i}]"), *v)?;
        }
        finite("plant.drag_force_diag", &p.drag_force_diag)?;
        finite("plant.drag_torque_diag", &p.drag_torque_diag)?;
        finite("plant.offset_torque", &p.offset_torque)?;
        if let Some(ip) = p.initial_position {
            finite("plant.initial_position", &ip)?;
        }
        let pe = &self.perturbation;
        finite("perturbation.onset_s", &[pe.onset_s])?;
        if pe.onset_s < 0.0 || pe.onset_s > self.duration_s {
            return Err(self.invalid(
                "perturbation.onset_s",
                format!(
                    "must lie inside the run [0, duration_s = {}], got {}",
                    self.duration_s, pe.onset_s
                ),
            ));
        }
        if let Some(m) = &pe.mass {
            finite("perturbation.mass", &[m.offset, m.amplitude, m.frequency])?;
            if m.offset - m.amplitude.abs() <= 0.0 {
                return Err(self.invalid(
                    "perturbation.mass",
                    format!(
                        "mass offset - |amplitude| = {} must stay positive",
                        m.offset - m.amplitude.abs()
                    ),
                ));
            }
        }
        if let Some(d) = pe.inertia_diag {
            for (i, v) in d.iter().enumerate() {
                pos(&format!("perturbation.inertia_diag[{i}]"), *v)?;
            }
        }
        if let Some(d) = &pe.disturbance {
            finite("perturbation.disturbance", &[d.amplitude, d.frequency])?;
        }
        for g in &self.gusts {
            finite("gust.start_s", &[g.start_s])?;
            if g.start_s.abs() > MAX_DURATION_S {
                return Err(self.invalid(
                    "gust.start_s",
                    format!("must lie within +-{MAX_DURATION_S} s, got {}", g.start_s),
                ));
            }
            pos("gust.duration_s", g.duration_s)?;
            at_most("gust.duration_s", g.duration_s, MAX_DURATION_S, "s")?;
            finite("gust.angular", &g.angular)?;
            finite("gust.linear", &g.linear)?;
        }
        let g = &self.graph;
        for (key, v) in [
            ("graph.failsafe_grace_s", g.failsafe_grace_s),
            ("graph.max_sample_age_s", g.max_sample_age_s),
            ("graph.hang_timeout_s", g.hang_timeout_s),
            ("graph.fault_detect_within_s", g.fault_detect_within_s),
        ] {
            pos(key, v)?;
            at_most(key, v, MAX_GRAPH_TIME_S, "s")?;
        }
        finite("graph.first_read_s", &[g.first_read_s])?;
        if g.first_read_s < 0.0 || g.first_read_s >= g.failsafe_grace_s {
            return Err(self.invalid(
                "graph.first_read_s",
                format!(
                    "must lie in [0, graph.failsafe_grace_s = {} s): the vehicle holds its hover force until then, got {:e} s",
                    g.failsafe_grace_s, g.first_read_s
                ),
            ));
        }
        if g.hang_timeout_s < MIN_HANG_TIMEOUT_S {
            return Err(self.invalid(
                "graph.hang_timeout_s",
                format!(
                    "must be at least {MIN_HANG_TIMEOUT_S} s (four of the nodes' 250 ms heartbeats), got {}",
                    g.hang_timeout_s
                ),
            ));
        }
        finite("graph.failsafe_rate_damping", &[g.failsafe_rate_damping])?;
        if !(0.0..=MAX_COMMAND_LATENCY_US).contains(&g.command_latency_us) {
            return Err(self.invalid(
                "graph.command_latency_us",
                format!(
                    "must be within 0..={MAX_COMMAND_LATENCY_US} us, got {}",
                    g.command_latency_us
                ),
            ));
        }
        finite("graph.restart_backoff_s", &[g.restart_backoff_s])?;
        if g.restart_backoff_s < 0.0 {
            return Err(self.invalid("graph.restart_backoff_s", "must not be negative"));
        }
        at_most(
            "graph.restart_backoff_s",
            g.restart_backoff_s,
            MAX_RESTART_BACKOFF_S,
            "s",
        )?;
        if g.max_restarts > MAX_RESTARTS {
            return Err(self.invalid(
                "graph.max_restarts",
                format!("must be at most {MAX_RESTARTS}, got {}", g.max_restarts),
            ));
        }
        for (name, n) in [
            ("plant", &g.plant),
            ("sampler", &g.sampler),
            ("controller", &g.controller),
        ] {
            if let Some(p) = n.fifo_priority {
                if !(1..=98).contains(&p) {
                    return Err(self.invalid(
                        &format!("graph.{name}.fifo_priority"),
                        format!("must lie in 1..=98, got {p}"),
                    ));
                }
            }
        }
        let tr = &self.trajectory;
        for (name, a) in [("x", &tr.x), ("y", &tr.y), ("z", &tr.z)] {
            finite(
                &format!("trajectory.{name}"),
                &[a.offset, a.rate, a.amplitude, a.frequency, a.phase],
            )?;
        }
        let at = &tr.attitude;
        finite(
            "trajectory.attitude",
            &[at.offset, at.amplitude, at.frequency, at.phase],
        )?;
        finite("trajectory.attitude.axis", &at.axis)?;
        if Vector3::from(at.axis).norm() < 1e-9 {
            return Err(self.invalid("trajectory.attitude.axis", "must be a nonzero vector"));
        }
        if at.offset.abs() + at.amplitude.abs() >= std::f64::consts::PI * (1.0 - c.min_abs_q0) {
            return Err(self.invalid(
                "trajectory.attitude",
                "the reference turns too close to a half turn (q0 = 0), where B(x) is singular",
            ));
        }
        self.check_builds()
    }

    /// Builds the controller and the scenario's own trigger policy exactly as
    /// a run does, so that their checks are the scenario's checks.
    fn check_builds(&self) -> Result<(), ScenarioError> {
        use selftrig_controller::{IndiConfigError, IndiController};
        IndiController::new(self.indi_config(), self.trajectory()).map_err(|e| {
            let key = match e {
                IndiConfigError::UnstableGains { .. } => "control.gains",
                IndiConfigError::InvalidTick { .. } => "control.dt_s",
                IndiConfigError::InvalidMinAbsQ0 { .. } => "control.min_abs_q0",
                IndiConfigError::InvalidNominal { .. } => "nominal",
                IndiConfigError::Trajectory(_) => "trajectory",
            };
            self.invalid(key, e.to_string())
        })?;
        let policy = crate::policy::PolicySpec::resolve(self, &Default::default())
            .and_then(|p| p.build(self))
            .map_err(|e| self.invalid("trigger", e.to_string()))?;
        drop(policy);
        Ok(())
    }
}

/// 1-based line where dotted `path` (e.g. `control.gains`, `trajectory.attitude.axis`)
/// is set; 0 when not written in the file (a default value).
fn find_key_line(text: &str, path: &str) -> usize {
    let path = path.split('[').next().unwrap_or(path);
    let mut table = String::new();
    let mut best = 0;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.starts_with('#') {
            continue;
        }
        if l.starts_with('[') {
            table = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            if table == path && best == 0 {
                best = i + 1;
            }
            continue;
        }
        if let Some((k, _)) = l.split_once('=') {
            let full = if table.is_empty() {
                k.trim().to_string()
            } else {
                format!("{table}.{}", k.trim())
            };
            if full == path {
                return i + 1;
            }
            if path.starts_with(&format!("{full}.")) {
                best = i + 1;
            }
        }
    }
    best
}
