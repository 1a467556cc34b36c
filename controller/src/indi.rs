//! Incremental nonlinear dynamic inversion (docs/design.md, "INDI"; the paper's
//! eq. 16) with a per-tick force schedule for the open-loop interval.
//!
//! At a sample k the controller reads the state x_k, the measured output
//! acceleration nu0 and the force being applied, and writes
//! f_(k,0) = f_applied + B_n(x_k)^-1 (nu - nu0), nu = y_ddot_d(t_k) + K xi_k.
//! Only the *increment* goes through the nominal model, so whatever the
//! nominal model gets wrong in A(x) (and the disturbance) is already inside
//! nu0 and cancels.
//!
//! By default ([`IndiConfig::mid_tick`]) the force is designed for the
//! middle of its tick, where a body-frame force held over a turning tick has
//! its mean effect: B_n at the attitude x_k reaches at its measured rate
//! dT/2 later (x_m), nu = y_ddot_d(t_k + dT/2) + K xi_k, and
//! f_(k,0) = f_applied + B_n(x_m)^-1 (nu - nu0 - (B_n(x_m) - B_n(x_k)) f_applied).
//!
//! ```
//! use selftrig_controller::indi::{Actuation, IndiConfig, IndiController};
//! use selftrig_controller::reference::Trajectory;
//! use selftrig_plant::{Forces, Plant, PlantConfig, State};
//!
//! let traj = Trajectory::paper_helix();
//! let start = traj.eval(0.0).state.p;
//! let mut plant = Plant::new(PlantConfig { initial: State::at_rest(start), ..Default::default() });
//! let cfg = IndiConfig { actuation: Actuation::Horizon, ..Default::default() };
//! let mut ctrl = IndiController::new(cfg, traj).unwrap();
//!
//! let mut schedule = [Forces::zeros(); 10];
//! let reading = plant.sensor();
//! let xi = ctrl.tracking_error(&reading);
//! let act = ctrl.activate(&reading, &xi, 10, &mut schedule).unwrap();
//! assert_eq!(act.unmodelled_accel, [0.0; 6]); // first activation: no previous intent
//! for f in &schedule {
//!     plant.advance(f, 0.002);
//! }
//! ```

use crate::feedforward::{FeedforwardMismatch, FeedforwardTable, Planned};
use crate::reference::{ReferencePoint, Trajectory, TrajectoryError};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector4};
use selftrig_plant::quaternion::{self, rotation};
use selftrig_plant::{output_affine, output_gain, BodyParams, Forces, Output6, SensorReading, State};
use std::cell::Cell;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use thiserror::Error;

/// How the force varies over the open-loop interval after a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Actuation {
    /// f_(k,j) = f_(k,0): the paper's zero-order hold. It also holds the
    /// feedforward, which dominates the error of long holds.
    Hold,
    /// f_(k,j) = f_(k,0) + u_ff(t_k + j dT) - u_ff(t_k), with u_ff the
    /// nominal inverse along the reference state (docs/design.md, "Actuation
    /// over the open-loop interval": the better of the two feedforward
    /// variants compared there).
    #[default]
    Horizon,
}

impl Actuation {
    /// The name used by [`FromStr`] and [`fmt::Display`].
    pub const fn as_str(self) -> &'static str {
        match self {
            Actuation::Hold => "hold",
            Actuation::Horizon => "horizon",
        }
    }
}

impl fmt::Display for Actuation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why a string is not an [`Actuation`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ParseActuationError {
    /// Neither `hold` nor `horizon`.
    #[error("unknown actuation mode {input:?} (expected \"hold\" or \"horizon\")")]
    Unknown {
        /// The text as given.
        input: String,
    },
}

impl FromStr for Actuation {
    type Err = ParseActuationError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "hold" => Ok(Actuation::Hold),
            "horizon" => Ok(Actuation::Horizon),
            _ => Err(ParseActuationError::Unknown { input: s.to_owned() }),
        }
    }
}

/// Controller settings. `Default` is the paper's setup.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IndiConfig {
    /// [k0, k1]: nu_c = y_ddot_d,c + k0 e_c + k1 e_dot_c for every channel.
    /// Both must be negative (Hurwitz error dynamics s^2 - k1 s - k0).
    pub gains: [f64; 2],
    /// Control tick dT, s.
    pub dt: f64,
    /// The model the controller inverts (never the true plant parameters).
    pub nominal: BodyParams,
    /// How the force varies over the open-loop interval.
    pub actuation: Actuation,
    /// Refuse to invert B_n when |q0| is below this: det B = +- q0 n1 n2 n3 / m^3.
    pub min_abs_q0: f64,
    /// Design each tick's force for the middle of that tick instead of its
    /// start (default true). A body-frame force held over a tick while the
    /// body turns at Omega gives a world-frame acceleration that rotates with
    /// it, so the tick's mean acceleration is the one at mid-tick: designed
    /// for the start, every tick misses by dT/2 (Omega x F/m), a bias the
    /// INDI never sees because it measures at instants (0.72 mm of steady
    /// position error on the slow helix at any sampling rate). With this on,
    /// B_n is taken at the attitude predicted at mid-tick from the measured
    /// rate and the reference at t + dT/2 (and, over a horizon, at each
    /// tick's middle); `false` is the instantaneous law of the paper.
    pub mid_tick: bool,
}

impl Default for IndiConfig {
    fn default() -> Self {
        Self {
            gains: [-6.3, -5.0],
            dt: 0.002,
            nominal: BodyParams::paper_nominal(),
            actuation: Actuation::default(),
            min_abs_q0: 0.05,
            mid_tick: true,
        }
    }
}

/// Why [`IndiController::new`] refused a configuration.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum IndiConfigError {
    /// A gain is not finite or not negative.
    #[error("gains {gains:?} must be finite and negative (Hurwitz error dynamics)")]
    UnstableGains {
        /// The rejected gains.
        gains: [f64; 2],
    },
    /// The tick is zero, negative or not finite.
    #[error("tick dt = {dt} s must be finite and positive")]
    InvalidTick {
        /// The rejected tick, s.
        dt: f64,
    },
    /// The nominal body cannot be inverted.
    #[error("nominal model: {reason}")]
    InvalidNominal {
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The half-turn guard is outside (0, 1).
    #[error("min_abs_q0 = {value} must lie in (0, 1)")]
    InvalidMinAbsQ0 {
        /// The rejected value.
        value: f64,
    },
    /// The reference trajectory has a non-finite parameter.
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
}

/// Why an activation produced no command. On error `out` may be partly
/// written and must not be used; the controller's state is unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ControlError {
    /// The measured attitude is too close to a half turn for B_n to be inverted.
    #[error("measured attitude near singular: |q0| = {} below the limit", q0.abs())]
    NearSingular {
        /// The measured scalar part.
        q0: f64,
    },
    /// The reference state at `t` is too close to a half turn for u_ff.
    #[error("reference attitude near singular at t = {t}: |q0| = {}", q0.abs())]
    ReferenceNearSingular {
        /// Time of the reference point, s.
        t: f64,
        /// Its scalar part.
        q0: f64,
    },
    /// An input (or the computed force) is NaN or infinite.
    #[error("non-finite {what}")]
    NonFinite {
        /// Which input or result.
        what: &'static str,
    },
    /// `ticks` is zero or exceeds the output slice.
    #[error("horizon of {ticks} ticks does not fit an output of {capacity} (must be 1..=capacity)")]
    HorizonTooLong {
        /// The horizon asked for.
        ticks: usize,
        /// The length of the output slice.
        capacity: usize,
    },
}

/// What one activation saw and aimed for, in the aligned quaternion
/// hemisphere (see [`IndiController::tracking_error`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Activation {
    /// The commanded output acceleration y_ddot_d(t) + K xi_k, t the instant
    /// the first tick's force is designed for (t_k + dT/2 with `mid_tick`).
    pub nu: Output6,
    /// The measured output acceleration under the force being applied.
    pub nu0: Output6,
    /// nu0 minus what the previous activation's schedule intended at its
    /// last tick: y_ddot_d(t_last) + K xi_prev for Horizon, nu_prev for Hold
    /// (with `mid_tick`: at the middle of the last tick, plus the turn of its
    /// force, at the measured rate, from there to the end where nu0 is read).
    /// Zero on the first activation and after [`IndiController::reset`].
    /// It assumes the previous schedule was played to its end; what remains
    /// is model error, disturbance and the state's drift over the interval,
    /// the signal a drift-rate trigger estimates.
    pub unmodelled_accel: [f64; 6],
}

/// The INDI controller: a trajectory, a nominal model, and the intent of the
/// last command (for [`Activation::unmodelled_accel`]).
#[derive(Debug, Clone)]
pub struct IndiController {
    cfg: IndiConfig,
    trajectory: Trajectory,
    /// Inverted once here so that no activation inverts anything but B_n.
    inertia_inv: Matrix3<f64>,
    prev_intent: Option<Output6>,
    /// The last reference evaluated at a sample time, keyed by the time's
    /// bits: `tracking_error`, `unmodelled_accel` and `activate` of one
    /// reading share one evaluation.
    sample_ref: Cell<Option<(u64, ReferencePoint)>>,
    /// The horizon's state-independent part, per tick, shared with every
    /// controller of the same trajectory and settings (none: computed at
    /// each activation).
    feedforward: Option<Arc<FeedforwardTable>>,
}

impl IndiController {
    /// Checks `cfg` and `trajectory` and inverts the nominal inertia once.
    pub fn new(cfg: IndiConfig, trajectory: Trajectory) -> Result<Self, IndiConfigError> {
        let [k0, k1] = cfg.gains;
        if !(k0.is_finite() && k1.is_finite() && k0 < 0.0 && k1 < 0.0) {
            return Err(IndiConfigError::UnstableGains { gains: cfg.gains });
        }
        if !(cfg.dt.is_finite() && cfg.dt > 0.0) {
            return Err(IndiConfigError::InvalidTick { dt: cfg.dt });
        }
        if !(cfg.min_abs_q0 > 0.0 && cfg.min_abs_q0 < 1.0) {
            return Err(IndiConfigError::InvalidMinAbsQ0 { value: cfg.min_abs_q0 });
        }
        let n = &cfg.nominal;
        if !(n.mass.is_finite() && n.mass > 0.0) {
            return Err(IndiConfigError::InvalidNominal {
                reason: "mass must be finite and positive",
            });
        }
        if !(n.arm.is_finite() && n.arm > 0.0) {
            // arm = 0 removes every torque: B_n loses rank 3.
            return Err(IndiConfigError::InvalidNominal {
                reason: "arm must be finite and positive",
            });
        }
        let finite = |m: &Matrix3<f64>| m.iter().all(|v| v.is_finite());
        if !(finite(&n.inertia)
            && finite(&n.drag_force)
            && finite(&n.velocity_torque)
            && finite(&n.drag_torque)
            && n.offset_torque.iter().all(|v| v.is_finite()))
        {
            return Err(IndiConfigError::InvalidNominal {
                reason: "non-finite parameter",
            });
        }
        let inertia_inv = n
            .inertia
            .try_inverse()
            .filter(|m| finite(m))
            .ok_or(IndiConfigError::InvalidNominal {
                reason: "inertia is singular",
            })?;
        trajectory.validate()?;
        Ok(Self {
            cfg,
            trajectory,
            inertia_inv,
            prev_intent: None,
            sample_ref: Cell::new(None),
            feedforward: None,
        })
    }

    /// The same controller taking each tick's reference and u_ff from
    /// `table` (filling what it lacks), which other controllers of the same
    /// trajectory and settings may share: the forces are the same bit for
    /// bit, each tick's solve is done once for all of them.
    pub fn with_feedforward(mut self, table: Arc<FeedforwardTable>) -> Result<Self, FeedforwardMismatch> {
        table.fits(&self.cfg, &self.trajectory)?;
        self.feedforward = Some(table);
        Ok(self)
    }

    /// The settings it was built with.
    pub fn config(&self) -> &IndiConfig {
        &self.cfg
    }

    /// The reference it tracks.
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// The reference at `t`.
    pub fn reference(&self, t: f64) -> ReferencePoint {
        self.trajectory.eval(t)
    }

    /// xi = [e1, e1_dot, ..., e6, e6_dot] over channels q1, q2, q3, px, py, pz,
    /// e = y - y_d, e_dot = y_dot - y_d_dot at the reading's time.
    ///
    /// q and -q are the same attitude but give opposite vector parts, so the
    /// measured q is first moved to the hemisphere of q_d (q . q_d >= 0).
    /// For the paper's trajectories q0_d >= cos(1/2) > 0 and the plant
    /// starts at identity, so this is the same as choosing q0 >= 0 near the
    /// reference; aligning with q_d stays correct for references that pass
    /// q0_d < 0 (|theta| > pi).
    pub fn tracking_error(&self, reading: &SensorReading) -> [f64; 12] {
        let r = self.sample_reference(reading.t);
        let (x, _) = align(&reading.state, &r.q);
        error_of(&x, &r)
    }

    /// Computes the command for the `ticks` ticks starting at the sample
    /// time t_k = `reading.t` and writes it to `out[..ticks]`.
    ///
    /// `xi` is the tracking error of this reading (from
    /// [`tracking_error`](Self::tracking_error), typically also fed to the
    /// trigger policy that picked `ticks`). The base force is the actuator
    /// read-back `reading.applied`, never a remembered one, so a restarted
    /// controller is immediately consistent with the vehicle.
    pub fn activate(
        &mut self,
        reading: &SensorReading,
        xi: &[f64; 12],
        ticks: usize,
        out: &mut [Forces],
    ) -> Result<Activation, ControlError> {
        if ticks == 0 || ticks > out.len() {
            return Err(ControlError::HorizonTooLong {
                ticks,
                capacity: out.len(),
            });
        }
        if !reading.t.is_finite() {
            return Err(ControlError::NonFinite { what: "sample time" });
        }
        if !reading.state.is_finite() {
            return Err(ControlError::NonFinite { what: "state" });
        }
        if !reading.y_ddot.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite {
                what: "measured acceleration",
            });
        }
        if !reading.applied.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite { what: "applied force" });
        }
        if !xi.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite { what: "tracking error" });
        }

        let t_k = reading.t;
        let r_k = self.sample_reference(t_k);
        let (x, sign) = align(&reading.state, &r_k.q);
        // The state was checked finite above, so a plain comparison suffices.
        if x.q[0].abs() < self.cfg.min_abs_q0 {
            return Err(ControlError::NearSingular { q0: reading.state.q[0] });
        }
        // The plant measured eps_ddot for its own sign of q; in the aligned
        // hemisphere eps (and so eps_ddot) changes sign with q.
        let mut nu0 = reading.y_ddot;
        for i in 0..3 {
            nu0[i] *= sign;
        }
        let feedback = self.feedback(xi);
        let b = output_gain(&x, &self.cfg.nominal, &self.inertia_inv);
        let singular = ControlError::NearSingular { q0: reading.state.q[0] };
        let dt = self.cfg.dt;
        // The time within each tick the force is designed for (module docs of `mid_tick`).
        let lead = if self.cfg.mid_tick { 0.5 * dt } else { 0.0 };
        let (r_0, b_0, nu0_0) = if self.cfg.mid_tick {
            let r = self.trajectory.eval(t_k + lead);
            let q_mid = attitude_after(&x, lead);
            let b_mid = output_gain(&State { q: q_mid, ..x }, &self.cfg.nominal, &self.inertia_inv);
            // What the force being applied would read at mid-tick: nu0 plus
            // the turn of its body-frame force over the half tick, through
            // the nominal model. (Turning the measured specific force
            // instead, the true mass's, doubles the bias a mass mismatch
            // leaves in the incremental loop: each tick's nu0 already holds
            // half a tick of true turn, and the nominal increment then
            // cancels the nominal estimate of it.)
            (r, b_mid, nu0 + (b_mid - b) * reading.applied)
        } else {
            (r_k, b, nu0)
        };
        let nu = r_0.y_ddot + feedback;
        let delta = solve(&b_0, &(nu - nu0_0)).ok_or(singular)?;
        let f0 = reading.applied + delta;
        if !f0.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite { what: "computed force" });
        }

        // The output acceleration the last tick aims for, at the time `lead`
        // into it, and that tick's force.
        let (intended_ddot_d, f_last) = match self.cfg.actuation {
            Actuation::Hold => {
                out[..ticks].fill(f0);
                (r_0.y_ddot, f0)
            }
            Actuation::Horizon if ticks == 1 => {
                // A one-tick horizon is f0 alone: u_ff enters only as
                // differences to u_ff(t_k), so skip its solve and keep
                // only its refusal of a reference near a half turn.
                self.reference_guard(t_k + lead, &r_0)?;
                out[0] = f0;
                (r_0.y_ddot, f0)
            }
            Actuation::Horizon => {
                let grid = tick_of(t_k, dt);
                let u0 = self.planned(grid, 0, t_k, lead).u?;
                out[0] = f0;
                // The body-frame force f0 carries beyond the nominal
                // feedforward (what the INDI found for the true mass, drag,
                // disturbance, plus the feedback), seen in the world frame.
                let excess_w = rotation(&r_0.q) * body_force(&(f0 - u0));
                let mut last = r_0.y_ddot;
                for (j, slot) in out[..ticks].iter_mut().enumerate().skip(1) {
                    let r = self.planned(grid, j as u64, t_k, lead);
                    let u = r.u?;
                    *slot = if self.cfg.mid_tick {
                        // Keep that excess fixed in the world frame while the
                        // body turns with the reference: rotating only the
                        // nominal part (u_ff) would turn the excess with the
                        // body, an error growing with the hold (a mass
                        // mismatch times the turn of the whole thrust).
                        let excess_b = rotation(&r.q).transpose() * excess_w;
                        u + force_split(&(excess_b - body_force(&(f0 - u0)))) + (f0 - u0)
                    } else {
                        f0 + (u - u0)
                    };
                    last = r.y_ddot;
                }
                (last, out[ticks - 1])
            }
        };
        let mut intent = intended_ddot_d + feedback;
        if self.cfg.mid_tick {
            // The next sample reads nu0 at the end of the last tick, half a
            // tick after the instant its force was designed for: predict
            // the turn of that force in between, so that the drift signal
            // is the unmodelled part only.
            let design = match self.cfg.actuation {
                Actuation::Hold => lead,
                Actuation::Horizon => (ticks - 1) as f64 * dt + lead,
            };
            let (q_design, q_end) = (attitude_after(&x, design), attitude_after(&x, ticks as f64 * dt));
            let gain = |q| output_gain(&State { q, ..x }, &self.cfg.nominal, &self.inertia_inv);
            intent += (gain(q_end) - gain(q_design)) * f_last;
        }

        let unmodelled_accel = self.residual(&nu0);
        self.prev_intent = Some(intent);
        Ok(Activation {
            nu,
            nu0,
            unmodelled_accel,
        })
    }

    /// u_ff(t) = B_n(x_d(t))^-1 (y_ddot_d(t) - A_n(x_d(t))): the nominal force
    /// that would keep the reference state on the reference.
    pub fn feedforward(&self, t: f64) -> Result<Forces, ControlError> {
        if !t.is_finite() {
            return Err(ControlError::NonFinite { what: "time" });
        }
        self.feedforward_at(t, &self.trajectory.eval(t))
    }

    /// The drift signal of [`Activation::unmodelled_accel`] for `reading`,
    /// available before [`activate`](Self::activate) so a trigger policy can
    /// use it to pick the horizon that activation then fills.
    pub fn unmodelled_accel(&self, reading: &SensorReading) -> [f64; 6] {
        let r = self.sample_reference(reading.t);
        let (_, sign) = align(&reading.state, &r.q);
        let mut nu0 = reading.y_ddot;
        for i in 0..3 {
            nu0[i] *= sign;
        }
        self.residual(&nu0)
    }

    fn residual(&self, nu0: &Output6) -> [f64; 6] {
        match self.prev_intent {
            Some(intent) => (nu0 - intent).into(),
            None => [0.0; 6],
        }
    }

    /// Forgets the previous command's intent (after a restart or a gap in
    /// sampling the old intent says nothing about the current force).
    pub fn reset(&mut self) {
        self.prev_intent = None;
    }

    /// `trajectory.eval(t)`, remembered for the last `t` asked (the same
    /// value, bit for bit: the evaluation is a pure function of `t`).
    fn sample_reference(&self, t: f64) -> ReferencePoint {
        if let Some((bits, r)) = self.sample_ref.get() {
            if bits == t.to_bits() {
                return r;
            }
        }
        let r = self.trajectory.eval(t);
        self.sample_ref.set(Some((t.to_bits(), r)));
        r
    }

    /// The reference and u_ff `j` ticks after the sample at `t_k` (tick
    /// `grid` when it lies on the tick grid), `lead` into that tick: from
    /// the shared table when there is one, else computed.
    fn planned(&self, grid: Option<u64>, j: u64, t_k: f64, lead: f64) -> Planned {
        // Times are indexed, not accumulated, so that tick j lands exactly
        // where the plant is (whose clock is its tick times dt).
        let t = match grid {
            Some(k) => (k + j) as f64 * self.cfg.dt + lead,
            None => t_k + j as f64 * self.cfg.dt + lead,
        };
        let plan = || {
            let r = self.trajectory.eval(t);
            Planned {
                q: r.q,
                y_ddot: r.y_ddot,
                u: self.feedforward_at(t, &r),
            }
        };
        match (grid, &self.feedforward) {
            (Some(k), Some(table)) => table.get_or_plan(k + j, plan).unwrap_or_else(plan),
            _ => plan(),
        }
    }

    /// The reference attitude at `t` is far enough from a half turn for u_ff.
    fn reference_guard(&self, t: f64, r: &ReferencePoint) -> Result<(), ControlError> {
        let q0 = r.state.q[0];
        // A NaN passes here, but not unnoticed: the solve then yields NaN,
        // caught in `feedforward_at`.
        if q0.abs() < self.cfg.min_abs_q0 {
            return Err(ControlError::ReferenceNearSingular { t, q0 });
        }
        Ok(())
    }

    fn feedforward_at(&self, t: f64, r: &ReferencePoint) -> Result<Forces, ControlError> {
        self.reference_guard(t, r)?;
        let q0 = r.state.q[0];
        let (a, b) = output_affine(&r.state, &self.cfg.nominal, &self.inertia_inv);
        let u = solve(&b, &(r.y_ddot - a)).ok_or(ControlError::ReferenceNearSingular { t, q0 })?;
        if !u.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite {
                what: "feedforward force",
            });
        }
        Ok(u)
    }

    fn feedback(&self, xi: &[f64; 12]) -> Output6 {
        let [k0, k1] = self.cfg.gains;
        Output6::from_fn(|c, _| k0 * xi[2 * c] + k1 * xi[2 * c + 1])
    }
}

/// The tick whose start is `t`, when `t` is exactly a whole number of
/// ticks `dt` (the plant's clock: tick times dt); `None` off that grid.
fn tick_of(t: f64, dt: f64) -> Option<u64> {
    let k = (t / dt).round();
    // (below 2^53 every whole number is exact)
    ((0.0..9.0e15).contains(&k) && k * dt == t).then_some(k as u64)
}

/// The attitude `s` seconds after `x`, turning at its measured body rate:
/// q(s) = q (x) exp(Omega s / 2).
fn attitude_after(x: &State, s: f64) -> Vector4<f64> {
    let w = x.omega.norm();
    if w > 0.0 {
        let (sn, c) = (0.5 * w * s).sin_cos();
        let a = x.omega * (sn / w);
        quaternion::mul(&x.q, &Vector4::new(c, a[0], a[1], a[2]))
    } else {
        x.q
    }
}

/// The body-frame force F_B = W_F f of the printed allocation
/// (`selftrig_plant::allocation`): -[f2+f5, f1+f4, f3+f6].
fn body_force(f: &Forces) -> Vector3<f64> {
    Vector3::new(-(f[1] + f[4]), -(f[0] + f[3]), -(f[2] + f[5]))
}

/// The forces that add `df` to F_B and nothing to the torque: each pair
/// (f1, f4), (f2, f5), (f3, f6) moves together.
fn force_split(df: &Vector3<f64>) -> Forces {
    let (x, y, z) = (-0.5 * df[0], -0.5 * df[1], -0.5 * df[2]);
    Forces::from([y, x, z, y, x, z])
}

/// The state with q moved to the hemisphere of `q_ref`, and the sign used.
fn align(x: &State, q_ref: &Vector4<f64>) -> (State, f64) {
    if x.q.dot(q_ref) < 0.0 {
        // Omega, p, v do not depend on the sign of q.
        (State { q: -x.q, ..*x }, -1.0)
    } else {
        (*x, 1.0)
    }
}

fn error_of(x: &State, r: &ReferencePoint) -> [f64; 12] {
    let e = x.output() - r.y;
    let e_dot = x.output_rate() - r.y_dot;
    let mut xi = [0.0; 12];
    for c in 0..6 {
        xi[2 * c] = e[c];
        xi[2 * c + 1] = e_dot[c];
    }
    xi
}

/// LU with partial pivoting on the stack; `None` when a pivot is exactly zero.
/// Callers guard |q0| first, so this only catches what that guard cannot.
///
/// This is nalgebra's `b.lu().solve(rhs)` (0.35: `LU::new`, `gauss_step`,
/// `gauss_step_swap`, `solve_mut`) written out for a fixed 6x6 with the same
/// operations in the same order, so the result is the same bit for bit (the
/// test `solve_is_nalgebras_lu_bit_for_bit` holds it to that) at a fraction
/// of the cost of the generic views.
// Index loops on purpose: they mirror nalgebra's loops one for one, and the
// iterator forms (zip/skip over the shrinking ranges) compile to slower code.
#[allow(clippy::needless_range_loop)]
fn solve(b: &Matrix6<f64>, rhs: &Output6) -> Option<Output6> {
    const N: usize = 6;
    // Column-major, as nalgebra stores it: a[c][r].
    let mut a: [[f64; N]; N] = (*b).into();
    let mut swaps = [(0usize, 0usize); N];
    let mut n_swaps = 0;
    for i in 0..N {
        // icamax: the first largest |a| in column i from row i.
        let mut piv = i;
        let mut max = a[i][i].abs();
        for r in i + 1..N {
            let v = a[i][r].abs();
            if v > max {
                max = v;
                piv = r;
            }
        }
        let diag = a[i][piv];
        if diag == 0.0 {
            continue;
        }
        if piv != i {
            swaps[n_swaps] = (i, piv);
            n_swaps += 1;
            for col in a.iter_mut().take(i) {
                col.swap(i, piv);
            }
            a[i].swap(i, piv);
        }
        let inv_diag = 1.0 / diag;
        for r in i + 1..N {
            a[i][r] *= inv_diag;
        }
        let coeffs = a[i];
        for col in a.iter_mut().skip(i + 1) {
            if piv != i {
                col.swap(i, piv);
            }
            // nalgebra's axpy computes p * c + y; `y += p * c` is the same
            // sum (IEEE addition is commutative, bit for bit).
            let p = -col[i];
            for r in i + 1..N {
                col[r] += p * coeffs[r];
            }
        }
    }
    let mut x: [f64; N] = (*rhs).into();
    for &(i, j) in &swaps[..n_swaps] {
        x.swap(i, j);
    }
    // Unit lower triangle (nalgebra divides by the unit diagonal: exact).
    for i in 0..N - 1 {
        let coeff = -(x[i] / 1.0);
        for r in i + 1..N {
            x[r] += coeff * a[i][r];
        }
    }
    for i in (0..N).rev() {
        let d = a[i][i];
        if d == 0.0 {
            return None;
        }
        let coeff = x[i] / d;
        x[i] = coeff;
        for r in 0..i {
            x[r] += -coeff * a[i][r];
        }
    }
    Some(Output6::from(x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{SVector, Vector3};
    use proptest::prelude::*;
    use selftrig_plant::model::derivative;
    use selftrig_plant::params::ActiveParams;
    use selftrig_plant::{output_accel, quaternion};

    fn nominal_params() -> ActiveParams {
        let body = BodyParams::paper_nominal();
        ActiveParams {
            body,
            inertia_inv: body.inertia.try_inverse().unwrap(),
            disturbance: SVector::zeros(),
        }
    }

    fn reading(t: f64, state: State, applied: Forces, p: &ActiveParams) -> SensorReading {
        SensorReading {
            t,
            state,
            y_ddot: output_accel(&state, &applied, p),
            applied,
        }
    }

    /// The instantaneous law (designed for the start of each tick), whose
    /// algebra these tests check; `controller/tests/mid_tick.rs` holds the
    /// default mid-tick design to what it is for.
    fn controller(actuation: Actuation) -> IndiController {
        IndiController::new(
            IndiConfig {
                actuation,
                mid_tick: false,
                ..Default::default()
            },
            Trajectory::paper_helix(),
        )
        .unwrap()
    }

    /// A state off the reference in every component.
    fn sample_state() -> State {
        let n = Vector3::new(0.3, -0.5, 0.8).normalize();
        State {
            q: quaternion::from_axis_angle(&n, 0.9),
            omega: Vector3::new(0.4, -1.1, 0.7),
            p: Vector3::new(1.0, 0.2, -0.9),
            v: Vector3::new(0.3, 2.1, 0.5),
        }
    }

    fn arb_state() -> impl Strategy<Value = State> {
        let v3 = |r: f64| prop::array::uniform3(-r..r).prop_map(Vector3::from);
        (v3(1.0), -3.0..3.0f64, v3(3.0), v3(2.0), v3(2.0))
            .prop_filter("axis", |(a, ..)| a.norm() > 1e-3)
            .prop_map(|(axis, angle, omega, p, v)| State {
                q: quaternion::from_axis_angle(&axis.normalize(), angle),
                omega,
                p,
                v,
            })
    }

    fn arb_forces() -> impl Strategy<Value = Forces> {
        prop::array::uniform6(-60.0..60.0f64).prop_map(Forces::from)
    }

    proptest! {
        /// With the true B equal to the nominal one the increment cancels
        /// exactly, even when the true A (aerodynamics, offset torque,
        /// disturbance) differs from the nominal A: that mismatch is in nu0.
        #[test]
        fn one_activation_achieves_nu(
            x in arb_state(),
            applied in arb_forces(),
            t in 0.0..20.0f64,
            aero in any::<bool>(),
            d in prop::array::uniform6(-1.0..1.0f64),
        ) {
            let mut truth = nominal_params();
            if aero {
                truth.body.drag_force = Matrix3::from_diagonal(&Vector3::new(0.3, 0.2, 0.5));
                truth.body.velocity_torque = Matrix3::from_diagonal(&Vector3::new(0.05, 0.02, 0.01));
                truth.body.drag_torque = Matrix3::from_diagonal_element(0.1);
                truth.body.offset_torque = Vector3::new(0.2, -0.1, 0.05);
                truth.disturbance = SVector::from(d);
            }
            for actuation in [Actuation::Hold, Actuation::Horizon] {
                let mut ctrl = controller(actuation);
                let r = reading(t, x, applied, &truth);
                let xi = ctrl.tracking_error(&r);
                let mut out = [Forces::zeros(); 4];
                let act = ctrl.activate(&r, &xi, 4, &mut out).unwrap();
                // The controller works in the hemisphere of q_d, where eps and
                // eps_ddot have the sign of the aligned q; compare there.
                let sign = if x.q.dot(&ctrl.reference(t).q) < 0.0 { -1.0 } else { 1.0 };
                let mut achieved = output_accel(&x, &out[0], &truth);
                let mut measured = r.y_ddot;
                for i in 0..3 {
                    achieved[i] *= sign;
                    measured[i] *= sign;
                }
                prop_assert!((achieved - act.nu).amax() < 1e-9, "{} vs {}", achieved, act.nu);
                prop_assert_eq!(act.nu0, measured);
            }
        }

        /// q and -q are the same vehicle: same error, same forces.
        #[test]
        fn opposite_hemisphere_gives_same_command(x in arb_state(), applied in arb_forces(), t in 0.0..20.0f64) {
            let truth = nominal_params();
            let flipped = State { q: -x.q, ..x };
            let mut a = controller(Actuation::Horizon);
            let mut b = controller(Actuation::Horizon);
            let (ra, rb) = (reading(t, x, applied, &truth), reading(t, flipped, applied, &truth));
            let (xa, xb) = (a.tracking_error(&ra), b.tracking_error(&rb));
            for (ea, eb) in xa.iter().zip(&xb) {
                prop_assert!((ea - eb).abs() < 1e-12);
            }
            let (mut oa, mut ob) = ([Forces::zeros(); 3], [Forces::zeros(); 3]);
            a.activate(&ra, &xa, 3, &mut oa).unwrap();
            b.activate(&rb, &xb, 3, &mut ob).unwrap();
            for j in 0..3 {
                prop_assert!((oa[j] - ob[j]).amax() < 1e-8, "{} vs {}", oa[j], ob[j]);
            }
            prop_assert!((output_accel(&flipped, &ob[0], &truth).fixed_rows::<3>(3)
                - output_accel(&x, &oa[0], &truth).fixed_rows::<3>(3)).amax() < 1e-9);
        }
    }

    /// The written-out LU is nalgebra's, bit for bit: random matrices,
    /// matrices shaped like B(x), ties, exact zeros, singular and NaN input.
    #[test]
    fn solve_is_nalgebras_lu_bit_for_bit() {
        let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut u = move || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        };
        let body = BodyParams::paper_nominal();
        let inv = body.inertia.try_inverse().unwrap();
        let bits = |v: &Option<Output6>| v.map(|v| v.map(f64::to_bits));
        for case in 0..20_000 {
            let mut b = Matrix6::from_fn(|_, _| u());
            if case % 4 == 1 {
                let n = Vector3::new(u(), u(), u()).normalize();
                let x = State {
                    q: selftrig_plant::quaternion::from_axis_angle(&n, 3.0 * u()),
                    omega: Vector3::new(u(), u(), u()),
                    p: Vector3::zeros(),
                    v: Vector3::new(u(), u(), u()),
                };
                b = output_affine(&x, &body, &inv).1;
            } else if case % 4 == 2 {
                // Small integers: ties in the pivot search, exact zeros.
                b = Matrix6::from_fn(|_, _| (3.0 * u()).round());
            } else if case % 97 == 3 {
                b[(2, 4)] = f64::NAN;
            }
            let rhs = Output6::from_fn(|_, _| if case % 5 == 0 { (2.0 * u()).round() } else { u() });
            let want = b.lu().solve(&rhs);
            let got = solve(&b, &rhs);
            assert_eq!(bits(&got), bits(&want), "case {case}: {b} {rhs}");
        }
        assert!(solve(&Matrix6::zeros(), &Output6::repeat(1.0)).is_none());
    }

    /// A one-tick horizon skips the feedforward solve: the command is the
    /// hold's, and a reference near a half turn is still refused.
    #[test]
    fn one_tick_horizon_is_the_hold_and_keeps_the_reference_guard() {
        let r = reading(0.8, sample_state(), Forces::repeat(5.0), &nominal_params());
        let (mut hold, mut horizon) = (controller(Actuation::Hold), controller(Actuation::Horizon));
        let xi = hold.tracking_error(&r);
        let (mut oh, mut oz) = ([Forces::zeros(); 1], [Forces::zeros(); 1]);
        let ah = hold.activate(&r, &xi, 1, &mut oh).unwrap();
        let az = horizon.activate(&r, &xi, 1, &mut oz).unwrap();
        assert_eq!(oh[0].map(f64::to_bits), oz[0].map(f64::to_bits));
        assert_eq!(ah, az);
        let mut traj = Trajectory::hover(Vector3::zeros());
        traj.attitude =
            crate::reference::AttitudeMotion::new(Vector3::x(), std::f64::consts::PI, 0.0, 0.0, 0.0).unwrap();
        let cfg = IndiConfig {
            actuation: Actuation::Horizon,
            ..Default::default()
        };
        let mut ctrl = IndiController::new(cfg, traj).unwrap();
        let r0 = reading(
            0.0,
            State::at_rest(Vector3::zeros()),
            Forces::zeros(),
            &nominal_params(),
        );
        let xi = ctrl.tracking_error(&r0);
        let res = ctrl.activate(&r0, &xi, 1, &mut oz);
        assert!(
            matches!(res, Err(ControlError::ReferenceNearSingular { .. })),
            "{res:?}"
        );
    }

    #[test]
    fn tracking_error_layout_and_hemisphere() {
        let ctrl = controller(Actuation::Hold);
        let t = 1.3;
        let r = ctrl.reference(t);
        let on_ref = reading(t, r.state, Forces::zeros(), &nominal_params());
        assert!(ctrl.tracking_error(&on_ref).iter().all(|e| e.abs() < 1e-15));
        let mut x = r.state;
        x.p[1] += 0.1;
        x.v[2] -= 0.2;
        let xi = ctrl.tracking_error(&reading(t, x, Forces::zeros(), &nominal_params()));
        let mut expect = [0.0; 12];
        expect[8] = 0.1; // e5 (py)
        expect[11] = -0.2; // e6_dot (vz)
        for (a, b) in xi.iter().zip(&expect) {
            assert!((a - b).abs() < 1e-12, "{xi:?}");
        }
        // The reference attitude seen from the other hemisphere is no error.
        let flipped = State {
            q: -r.state.q,
            ..r.state
        };
        let xi = ctrl.tracking_error(&reading(t, flipped, Forces::zeros(), &nominal_params()));
        assert!(xi.iter().all(|e| e.abs() < 1e-15), "{xi:?}");
    }

    /// nu is the reference acceleration at the instant the force is
    /// designed for (mid-tick by default) plus the feedback.
    #[test]
    fn nu_is_feedforward_plus_feedback_per_channel() {
        for (mid_tick, t_design) in [(false, 1.1), (true, 1.101)] {
            let cfg = IndiConfig {
                gains: [-7.0, -2.0],
                mid_tick,
                ..Default::default()
            };
            let mut ctrl = IndiController::new(cfg, Trajectory::paper_helix()).unwrap();
            let r = reading(1.1, sample_state(), Forces::zeros(), &nominal_params());
            let xi: [f64; 12] = std::array::from_fn(|i| 0.1 * i as f64 - 0.4);
            let act = ctrl.activate(&r, &xi, 1, &mut [Forces::zeros(); 1]).unwrap();
            let ydd = ctrl.reference(t_design).y_ddot;
            for c in 0..6 {
                let expect = ydd[c] - 7.0 * xi[2 * c] - 2.0 * xi[2 * c + 1];
                assert!((act.nu[c] - expect).abs() < 1e-14, "mid_tick {mid_tick}, channel {c}");
            }
        }
    }

    /// With the mid-tick design the force achieves nu at the attitude the
    /// measured rate reaches half a tick later, and over a horizon the
    /// feedforward is taken at each tick's middle.
    #[test]
    fn mid_tick_design_achieves_nu_half_a_tick_ahead() {
        let truth = nominal_params();
        let x = sample_state();
        let applied = Forces::repeat(5.0);
        let mut ctrl = IndiController::new(IndiConfig::default(), Trajectory::paper_helix()).unwrap();
        let r = reading(0.8, x, applied, &truth);
        let xi = ctrl.tracking_error(&r);
        let mut out = [Forces::zeros(); 10];
        let act = ctrl.activate(&r, &xi, 10, &mut out).unwrap();
        // Turn the attitude by Omega dT/2 (constant body rate) and read the
        // nominal output acceleration there: A does not move in this test
        // (no aerodynamics), so compare only the force's part.
        let b = output_gain(&x, &truth.body, &truth.inertia_inv);
        let q_mid = attitude_after(&x, 0.001);
        let b_mid = output_gain(&State { q: q_mid, ..x }, &truth.body, &truth.inertia_inv);
        let at_mid = act.nu0 + (b_mid * out[0] - b * applied);
        assert!((at_mid - act.nu).amax() < 1e-9, "{at_mid} vs {}", act.nu);
        // Over the horizon: the nominal feedforward at each tick's middle,
        // plus the excess of f0 over it held fixed in the world frame (its
        // torque part fixed in the body).
        let u = |t: f64| ctrl.feedforward(t).unwrap();
        let alloc = selftrig_plant::allocation(truth.body.arm);
        let world = |j: usize| {
            let t = 0.801 + j as f64 * 0.002;
            let ex = out[j] - u(t);
            (
                selftrig_plant::quaternion::rotation(&ctrl.reference(t).q) * (alloc.force * ex),
                alloc.torque * ex,
            )
        };
        let (w0, tau0) = world(0);
        assert!(w0.norm() > 1.0, "a real excess to hold: {w0}");
        for j in 1..10 {
            let (w, tau) = world(j);
            assert!(
                (w - w0).amax() < 1e-9 && (tau - tau0).amax() < 1e-9,
                "tick {j}: {w} vs {w0}"
            );
        }
        // The turn really is there: designed for the start, the force differs.
        let mut start = controller(Actuation::Horizon);
        let mut out_start = [Forces::zeros(); 1];
        start.activate(&r, &xi, 1, &mut out_start).unwrap();
        assert!((out_start[0] - out[0]).amax() > 1e-3);
    }

    #[test]
    fn near_singular_attitude_is_refused() {
        let n = Vector3::new(1.0, 3.0, -1.0).normalize();
        for (q0, refused) in [(0.01, true), (-0.04, true), (0.049, true), (0.06, false), (-0.2, false)] {
            let angle = 2.0 * f64::acos(q0);
            let x = State {
                q: quaternion::from_axis_angle(&n, angle),
                ..sample_state()
            };
            let mut ctrl = controller(Actuation::Hold);
            let r = reading(0.5, x, Forces::zeros(), &nominal_params());
            let xi = ctrl.tracking_error(&r);
            let mut out = [Forces::zeros(); 2];
            let res = ctrl.activate(&r, &xi, 2, &mut out);
            if refused {
                assert!(
                    matches!(res, Err(ControlError::NearSingular { .. })),
                    "q0 {q0}: {res:?}"
                );
            } else {
                assert!(res.is_ok(), "q0 {q0}: {res:?}");
            }
        }
    }

    #[test]
    fn near_singular_reference_is_refused_by_horizon_only() {
        let mut traj = Trajectory::hover(Vector3::zeros());
        traj.attitude =
            crate::reference::AttitudeMotion::new(Vector3::x(), std::f64::consts::PI, 0.0, 0.0, 0.0).unwrap();
        let r = reading(
            0.0,
            State::at_rest(Vector3::zeros()),
            Forces::zeros(),
            &nominal_params(),
        );
        let mut out = [Forces::zeros(); 5];
        for (actuation, refused) in [(Actuation::Hold, false), (Actuation::Horizon, true)] {
            let mut ctrl = IndiController::new(
                IndiConfig {
                    actuation,
                    ..Default::default()
                },
                traj,
            )
            .unwrap();
            let xi = ctrl.tracking_error(&r);
            let res = ctrl.activate(&r, &xi, 5, &mut out);
            assert_eq!(
                matches!(res, Err(ControlError::ReferenceNearSingular { .. })),
                refused,
                "{res:?}"
            );
            assert!(matches!(
                ctrl.feedforward(0.0),
                Err(ControlError::ReferenceNearSingular { .. })
            ));
        }
    }

    #[test]
    fn non_finite_input_is_refused() {
        let good = reading(0.5, sample_state(), Forces::repeat(10.0), &nominal_params());
        let mut cases = vec![];
        let mut r = good;
        r.t = f64::NAN;
        cases.push((r, [0.0; 12]));
        let mut r = good;
        r.state.omega[1] = f64::NAN;
        cases.push((r, [0.0; 12]));
        let mut r = good;
        r.y_ddot[4] = f64::INFINITY;
        cases.push((r, [0.0; 12]));
        let mut r = good;
        r.applied[0] = f64::NAN;
        cases.push((r, [0.0; 12]));
        let mut xi = [0.0; 12];
        xi[7] = f64::NEG_INFINITY;
        cases.push((good, xi));
        for (r, xi) in cases {
            let mut ctrl = controller(Actuation::Horizon);
            let mut out = [Forces::zeros(); 2];
            let res = ctrl.activate(&r, &xi, 2, &mut out);
            assert!(matches!(res, Err(ControlError::NonFinite { .. })), "{res:?}");
        }
        let mut ctrl = controller(Actuation::Horizon);
        let mut out = [Forces::zeros(); 2];
        assert!(ctrl.activate(&good, &[0.0; 12], 2, &mut out).is_ok());
    }

    #[test]
    fn horizon_must_fit_the_output() {
        let r = reading(0.5, sample_state(), Forces::zeros(), &nominal_params());
        let mut ctrl = controller(Actuation::Hold);
        let mut out = [Forces::zeros(); 3];
        for ticks in [0, 4] {
            let res = ctrl.activate(&r, &[0.0; 12], ticks, &mut out);
            assert_eq!(res, Err(ControlError::HorizonTooLong { ticks, capacity: 3 }));
        }
        assert!(ctrl.activate(&r, &[0.0; 12], 3, &mut out).is_ok());
    }

    #[test]
    fn hold_is_constant_and_horizon_starts_there() {
        let r = reading(0.8, sample_state(), Forces::repeat(5.0), &nominal_params());
        let mut hold = controller(Actuation::Hold);
        let mut horizon = controller(Actuation::Horizon);
        let xi = hold.tracking_error(&r);
        let (mut oh, mut oz) = ([Forces::repeat(f64::NAN); 12], [Forces::repeat(f64::NAN); 12]);
        hold.activate(&r, &xi, 10, &mut oh).unwrap();
        horizon.activate(&r, &xi, 10, &mut oz).unwrap();
        assert!(oh[..10].iter().all(|f| *f == oh[0]));
        // Slots past the horizon are left alone.
        assert!(oh[10].iter().all(|v| v.is_nan()) && oz[11].iter().all(|v| v.is_nan()));
        assert_eq!(oz[0], oh[0]);
        let diff = (oz[9] - oh[9]).amax();
        assert!(
            diff > 0.1,
            "feedforward moves the force over 18 ms of the helix: {diff}"
        );
        // ... and by exactly the change of u_ff along the reference.
        let u = |t: f64| horizon.feedforward(t).unwrap();
        for (j, f) in oz.iter().take(10).enumerate() {
            let expect = oh[0] + u(0.8 + j as f64 * 0.002) - u(0.8);
            assert!((f - expect).amax() < 1e-12);
        }
    }

    #[test]
    fn feedforward_keeps_the_reference_state_on_the_reference() {
        let ctrl = controller(Actuation::Horizon);
        let p = nominal_params();
        for traj in [Trajectory::paper_helix(), Trajectory::paper_printed()] {
            let ctrl = IndiController::new(*ctrl.config(), traj).unwrap();
            for k in 0..40 {
                let t = 0.29 * k as f64;
                let r = ctrl.reference(t);
                let u = ctrl.feedforward(t).unwrap();
                let achieved = output_accel(&r.state, &u, &p);
                assert!((achieved - r.y_ddot).amax() < 1e-9, "t {t}: {achieved} vs {}", r.y_ddot);
                // Independent check through the full dynamics: the forces
                // produce the reference's own Omega_dot and v_dot.
                let xdot = derivative(&r.state, &u, &p);
                assert!((xdot.omega - r.omega_dot).amax() < 1e-9);
                assert!((xdot.v - r.y_ddot.fixed_rows::<3>(3)).amax() < 1e-9);
            }
        }
    }

    #[test]
    fn unmodelled_accel_is_the_missed_intent() {
        let mut truth = nominal_params();
        let x = sample_state();
        let mut ctrl = controller(Actuation::Hold);
        let r1 = reading(0.5, x, Forces::zeros(), &truth);
        let xi = ctrl.tracking_error(&r1);
        let mut out = [Forces::zeros(); 1];
        let a1 = ctrl.activate(&r1, &xi, 1, &mut out).unwrap();
        assert_eq!(a1.unmodelled_accel, [0.0; 6]);
        // Same state, the command applied, a disturbance switched on: the
        // drift signal is exactly the disturbance's output acceleration.
        truth.disturbance = SVector::from([0.0, 0.0, 0.0, 0.1, -0.2, 0.3]);
        let r2 = reading(0.5, x, out[0], &truth);
        let a2 = ctrl.activate(&r2, &xi, 1, &mut out).unwrap();
        let expect = [0.0, 0.0, 0.0, 0.1, -0.2, 0.3];
        for (a, b) in a2.unmodelled_accel.iter().zip(&expect) {
            assert!((a - b).abs() < 1e-9, "{:?}", a2.unmodelled_accel);
        }
        ctrl.reset();
        let a3 = ctrl.activate(&r2, &xi, 1, &mut out).unwrap();
        assert_eq!(a3.unmodelled_accel, [0.0; 6]);
    }

    #[test]
    fn horizon_intent_is_at_the_last_tick() {
        let truth = nominal_params();
        let x = sample_state();
        let mut ctrl = controller(Actuation::Horizon);
        let r1 = reading(0.5, x, Forces::zeros(), &truth);
        let xi = ctrl.tracking_error(&r1);
        let mut out = [Forces::zeros(); 10];
        let a1 = ctrl.activate(&r1, &xi, 10, &mut out).unwrap();
        let fb = a1.nu - ctrl.reference(0.5).y_ddot;
        let intent = ctrl.reference(0.5 + 9.0 * 0.002).y_ddot + fb;
        let r2 = SensorReading {
            t: 0.52,
            state: x,
            y_ddot: intent,
            applied: out[9],
        };
        let a2 = ctrl.activate(&r2, &xi, 1, &mut out).unwrap();
        assert!(
            a2.unmodelled_accel.iter().all(|v| v.abs() < 1e-12),
            "{:?}",
            a2.unmodelled_accel
        );
    }

    #[test]
    fn actuation_names_round_trip() {
        for a in [Actuation::Hold, Actuation::Horizon] {
            assert_eq!(a.to_string().parse::<Actuation>(), Ok(a));
        }
        assert_eq!(" Horizon ".parse::<Actuation>(), Ok(Actuation::Horizon));
        assert!("ff".parse::<Actuation>().is_err());
        assert_eq!(Actuation::default(), Actuation::Horizon);
    }

    #[test]
    fn bad_configs_are_refused() {
        let traj = Trajectory::paper_helix();
        let base = IndiConfig::default();
        let bad = [
            IndiConfig {
                gains: [6.3, -5.0],
                ..base
            },
            IndiConfig {
                gains: [-6.3, f64::NAN],
                ..base
            },
            IndiConfig { dt: 0.0, ..base },
            IndiConfig {
                dt: f64::INFINITY,
                ..base
            },
            IndiConfig {
                min_abs_q0: 0.0,
                ..base
            },
            IndiConfig {
                min_abs_q0: 1.0,
                ..base
            },
            IndiConfig {
                nominal: BodyParams {
                    mass: 0.0,
                    ..base.nominal
                },
                ..base
            },
            IndiConfig {
                nominal: BodyParams {
                    arm: 0.0,
                    ..base.nominal
                },
                ..base
            },
            IndiConfig {
                nominal: BodyParams {
                    inertia: Matrix3::zeros(),
                    ..base.nominal
                },
                ..base
            },
        ];
        for cfg in bad {
            assert!(IndiController::new(cfg, traj).is_err(), "{cfg:?}");
        }
        let mut t = traj;
        t.position[0].amplitude = f64::NAN;
        assert!(matches!(
            IndiController::new(base, t),
            Err(IndiConfigError::Trajectory(_))
        ));
        assert!(IndiController::new(base, traj).is_ok());
    }
}
