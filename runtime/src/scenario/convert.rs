//! From the TOML sections to the configs the plant, the controller and the
//! trigger are built from.

use super::{ActuationKind, AxisSection, DesignKind, RuleKind, Scenario};
use nalgebra::{Matrix3, Vector3};
use selftrig_controller::{Actuation, AttitudeMotion, AxisMotion, IndiConfig, Trajectory};
use selftrig_plant::{
    params::{Gust, MassSchedule, Sinusoid},
    BodyParams, Perturbation, PlantConfig, State,
};
use selftrig_scheduler::Rule;

impl From<RuleKind> for Rule {
    fn from(r: RuleKind) -> Rule {
        match r {
            RuleKind::First => Rule::First,
            RuleKind::Literal => Rule::Literal,
        }
    }
}

impl From<ActuationKind> for Actuation {
    fn from(a: ActuationKind) -> Actuation {
        match a {
            ActuationKind::Hold => Actuation::Hold,
            ActuationKind::Horizon => Actuation::Horizon,
        }
    }
}

impl Scenario {
    /// Number of control ticks in the run (`duration_s / control.dt_s`, rounded).
    pub fn ticks(&self) -> u64 {
        (self.duration_s / self.control.dt_s).round() as u64
    }

    /// The tick of the sampler's first read (`graph.first_read_s`).
    pub fn first_read_tick(&self) -> u64 {
        (self.graph.first_read_s / self.control.dt_s).round() as u64
    }

    /// The reference trajectory of `[trajectory]`.
    pub fn trajectory(&self) -> Trajectory {
        let axis = |a: &AxisSection| AxisMotion {
            offset: a.offset,
            rate: a.rate,
            amplitude: a.amplitude,
            frequency: a.frequency,
            phase: a.phase,
        };
        let at = &self.trajectory.attitude;
        let attitude = AttitudeMotion::new(Vector3::from(at.axis), at.offset, at.amplitude, at.frequency, at.phase)
            .expect("validated: nonzero finite axis");
        Trajectory {
            position: [
                axis(&self.trajectory.x),
                axis(&self.trajectory.y),
                axis(&self.trajectory.z),
            ],
            attitude,
        }
    }

    /// The vehicle the controller believes in (`[nominal]`; the other body
    /// terms are the paper's).
    pub fn nominal_body(&self) -> BodyParams {
        let n = &self.nominal;
        BodyParams {
            mass: n.mass,
            inertia: Matrix3::from_diagonal(&Vector3::from(n.inertia_diag)),
            arm: n.arm,
            ..BodyParams::paper_nominal()
        }
    }

    /// The simulated vehicle: `[plant]`, `[perturbation]` and the gusts,
    /// starting at rest at `plant.initial_position` or the reference's p_d(0).
    pub fn plant_config(&self) -> PlantConfig {
        let p = &self.plant;
        let pe = &self.perturbation;
        let initial_p = match p.initial_position {
            Some(ip) => Vector3::from(ip),
            None => {
                let y = self.trajectory().eval(0.0).y;
                Vector3::new(y[3], y[4], y[5])
            }
        };
        PlantConfig {
            body: BodyParams {
                mass: p.mass,
                inertia: Matrix3::from_diagonal(&Vector3::from(p.inertia_diag)),
                arm: p.arm,
                drag_force: Matrix3::from_diagonal(&Vector3::from(p.drag_force_diag)),
                velocity_torque: Matrix3::zeros(),
                drag_torque: Matrix3::from_diagonal(&Vector3::from(p.drag_torque_diag)),
                offset_torque: Vector3::from(p.offset_torque),
            },
            perturbation: Perturbation {
                onset_s: pe.onset_s,
                mass: pe.mass.as_ref().map(|m| MassSchedule {
                    offset: m.offset,
                    amplitude: m.amplitude,
                    frequency: m.frequency,
                }),
                inertia_diag: pe.inertia_diag.map(Vector3::from),
                disturbance: pe.disturbance.as_ref().map(|d| Sinusoid {
                    amplitude: d.amplitude,
                    frequency: d.frequency,
                }),
            },
            gusts: self
                .gusts
                .iter()
                .map(|g| Gust {
                    start_s: g.start_s,
                    duration_s: g.duration_s,
                    angular: Vector3::from(g.angular),
                    linear: Vector3::from(g.linear),
                })
                .collect(),
            step_s: p.step_s,
            initial: State::at_rest(initial_p),
        }
    }

    /// The INDI controller's settings (`[control]` on the nominal body).
    pub fn indi_config(&self) -> IndiConfig {
        IndiConfig {
            gains: self.control.gains,
            dt: self.control.dt_s,
            nominal: self.nominal_body(),
            actuation: self.control.actuation.into(),
            min_abs_q0: self.control.min_abs_q0,
            mid_tick: self.control.design == DesignKind::MidTick,
        }
    }
}
