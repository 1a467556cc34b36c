//! Physical parameters: the nominal body, the time-varying true parameters and
//! disturbances switched on at an onset time, and intermittent gusts.

use crate::model::Terms;
use crate::State;
use nalgebra::{Matrix3, Vector3};

/// Rigid-body and aerodynamic parameters (docs/design.md, "Vehicle model").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyParams {
    /// Mass, kg.
    pub mass: f64,
    /// Inertia tensor in the body frame, kg m^2.
    pub inertia: Matrix3<f64>,
    /// Arm length l of the torque pairs, m (the closed loop does not depend on it).
    pub arm: f64,
    /// Flapping drag D_f (body frame), N s/m.
    pub drag_force: Matrix3<f64>,
    /// Velocity-to-torque coupling C, N s.
    pub velocity_torque: Matrix3<f64>,
    /// Rotational drag D_r, N m s.
    pub drag_torque: Matrix3<f64>,
    /// Constant gravity/offset torque tau_g, N m.
    pub offset_torque: Vector3<f64>,
}

impl BodyParams {
    /// The paper's nominal vehicle: m = 6 kg, I = diag(3, 3, 3.1), no aerodynamics.
    pub fn paper_nominal() -> Self {
        Self {
            mass: 6.0,
            inertia: Matrix3::from_diagonal(&Vector3::new(3.0, 3.0, 3.1)),
            arm: 0.25,
            drag_force: Matrix3::zeros(),
            velocity_torque: Matrix3::zeros(),
            drag_torque: Matrix3::zeros(),
            offset_torque: Vector3::zeros(),
        }
    }
}

impl Default for BodyParams {
    fn default() -> Self {
        Self::paper_nominal()
    }
}

/// m(t) = offset + amplitude sin(frequency t).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassSchedule {
    /// Mean mass, kg.
    pub offset: f64,
    /// Amplitude of the mass oscillation, kg.
    pub amplitude: f64,
    /// Angular frequency, rad/s.
    pub frequency: f64,
}

/// amplitude sin(frequency t), added to each of the six acceleration channels
/// (Omega_dot and v_dot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sinusoid {
    /// Amplitude, m/s^2 on v_dot and rad/s^2 on Omega_dot.
    pub amplitude: f64,
    /// Angular frequency, rad/s.
    pub frequency: f64,
}

/// What changes at the onset time (the paper's section 6 from t = 6 s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perturbation {
    /// Time the changes take effect, s (infinite: never).
    pub onset_s: f64,
    /// Time-varying true mass from the onset (None: the body's mass stays).
    pub mass: Option<MassSchedule>,
    /// True principal inertia from the onset, kg m^2 (None: unchanged).
    pub inertia_diag: Option<Vector3<f64>>,
    /// Unmodelled acceleration on all six channels from the onset.
    pub disturbance: Option<Sinusoid>,
}

impl Perturbation {
    /// Nothing ever changes (onset at infinity).
    pub fn none() -> Self {
        Self {
            onset_s: f64::INFINITY,
            mass: None,
            inertia_diag: None,
            disturbance: None,
        }
    }

    /// The paper's: m = 5 + 2 sin(9t/4), I = diag(2, 5, 7), d = 0.08 sin(10 t) from 6 s.
    pub fn paper() -> Self {
        Self {
            onset_s: 6.0,
            mass: Some(MassSchedule {
                offset: 5.0,
                amplitude: 2.0,
                frequency: 2.25,
            }),
            inertia_diag: Some(Vector3::new(2.0, 5.0, 7.0)),
            disturbance: Some(Sinusoid {
                amplitude: 0.08,
                frequency: 10.0,
            }),
        }
    }
}

/// A half-sine burst of unmodelled acceleration: zero at both ends, peak in the middle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gust {
    /// Start time, s.
    pub start_s: f64,
    /// Length of the half sine, s.
    pub duration_s: f64,
    /// Peak angular acceleration added to Omega_dot, rad/s^2.
    pub angular: Vector3<f64>,
    /// Peak linear acceleration added to v_dot, m/s^2.
    pub linear: Vector3<f64>,
}

/// Everything the plant needs to run.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    /// The true body before the onset (the controller's nominal model may differ).
    pub body: BodyParams,
    /// What changes at the onset.
    pub perturbation: Perturbation,
    /// Intermittent gusts, sorted by start time.
    pub gusts: Vec<Gust>,
    /// RK4 step, s. Must divide the control tick.
    pub step_s: f64,
    /// State at t = 0.
    pub initial: State,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            body: BodyParams::paper_nominal(),
            perturbation: Perturbation::none(),
            gusts: Vec::new(),
            step_s: 0.0005,
            initial: State::at_rest(Vector3::zeros()),
        }
    }
}

/// True parameters in force at one instant.
#[derive(Debug, Clone, Copy)]
pub struct ActiveParams {
    /// The true body, with the mass at this instant.
    pub body: BodyParams,
    /// Inverse of `body.inertia`, precomputed.
    pub inertia_inv: Matrix3<f64>,
    /// [angular (3); linear (3)] unmodelled acceleration.
    pub disturbance: nalgebra::SVector<f64, 6>,
}

/// Precomputed inverses so that evaluating the parameters at a time allocates
/// and inverts nothing.
#[derive(Debug, Clone)]
pub(crate) struct ParamSchedule {
    before: BodyParams,
    before_inv: Matrix3<f64>,
    after: BodyParams,
    after_inv: Matrix3<f64>,
    perturbation: Perturbation,
    gusts: Vec<Gust>,
    /// The optional terms and inertia shape before and after the onset.
    terms: [Terms; 2],
}

impl ParamSchedule {
    pub(crate) fn new(cfg: &PlantConfig) -> Self {
        let before = cfg.body;
        let mut after = cfg.body;
        if let Some(d) = cfg.perturbation.inertia_diag {
            after.inertia = Matrix3::from_diagonal(&d);
        }
        let inv = |b: &BodyParams| b.inertia.try_inverse().unwrap_or_else(Matrix3::zeros);
        Self {
            before_inv: inv(&before),
            after_inv: inv(&after),
            before,
            after,
            perturbation: cfg.perturbation,
            terms: [Terms::of(&before, &inv(&before)), Terms::of(&after, &inv(&after))],
            gusts: {
                let mut g = cfg.gusts.clone();
                g.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
                g
            },
        }
    }

    /// The onset time of the perturbation (infinite when there is none).
    pub(crate) fn onset(&self) -> f64 {
        self.perturbation.onset_s
    }

    /// The parameters in force at `t`.
    pub(crate) fn at(&self, t: f64) -> ActiveParams {
        self.at_regime(t, t >= self.perturbation.onset_s)
    }

    /// The parameters at `t` on one side of the onset: `after_onset` picks the
    /// regime explicitly so that an integrator step lying entirely before the
    /// onset keeps the pre-onset parameters at its end point (the one-sided
    /// limit), instead of mixing regimes inside one RK4 step.
    pub(crate) fn at_regime(&self, t: f64, after_onset: bool) -> ActiveParams {
        self.with_varying(after_onset, &self.varying(t, after_onset))
    }

    /// The parameters of a regime with its time-varying part `v`.
    pub(crate) fn with_varying(&self, after_onset: bool, v: &Varying) -> ActiveParams {
        let (body, inertia_inv, _) = self.regime(after_onset);
        ActiveParams {
            body: BodyParams { mass: v.mass, ..*body },
            inertia_inv: *inertia_inv,
            disturbance: v.disturbance,
        }
    }

    /// The constant part of a regime: its body (whose `mass` the schedule
    /// may override, see [`varying`](Self::varying)), inverse inertia and
    /// which optional terms it has.
    pub(crate) fn regime(&self, after_onset: bool) -> (&BodyParams, &Matrix3<f64>, Terms) {
        if after_onset {
            (&self.after, &self.after_inv, self.terms[1])
        } else {
            (&self.before, &self.before_inv, self.terms[0])
        }
    }

    /// The time-varying part of [`at_regime`](Self::at_regime): mass and
    /// disturbance at `t`.
    pub(crate) fn varying(&self, t: f64, after_onset: bool) -> Varying {
        let p = &self.perturbation;
        let mut disturbance = nalgebra::SVector::<f64, 6>::zeros();
        let mut mass = if after_onset {
            if let Some(s) = p.disturbance {
                disturbance.fill(s.amplitude * (s.frequency * t).sin());
            }
            self.after.mass
        } else {
            self.before.mass
        };
        if after_onset {
            if let Some(m) = p.mass {
                mass = m.offset + m.amplitude * (m.frequency * t).sin();
            }
        }
        for g in &self.gusts {
            if t < g.start_s {
                break;
            }
            // A gust that has ended costs a comparison, not a division (this
            // runs at every model evaluation, 16 a tick); the same forces:
            // x >= d gives x / d >= 1, which the phase test refuses too.
            if t - g.start_s >= g.duration_s {
                continue;
            }
            let phase = (t - g.start_s) / g.duration_s;
            if phase < 1.0 {
                let s = (std::f64::consts::PI * phase).sin();
                for i in 0..3 {
                    disturbance[i] += g.angular[i] * s;
                    disturbance[3 + i] += g.linear[i] * s;
                }
            }
        }
        Varying { mass, disturbance }
    }
}

/// The parameters that change within a regime: mass and disturbance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Varying {
    pub(crate) mass: f64,
    /// [angular (3); linear (3)] unmodelled acceleration.
    pub(crate) disturbance: nalgebra::SVector<f64, 6>,
}
