//! The vehicle model: actuator allocation, the state derivative, and the
//! input-affine output map y_ddot = A(x) + B(x) f used both by the plant (true
//! parameters) and by the controller (nominal parameters).

use crate::params::{ActiveParams, BodyParams};
use crate::quaternion::{kinematics, rotation, skew};
use crate::{Forces, Output6, State, GRAVITY};
use nalgebra::{Matrix3, Matrix3x6, Matrix6, SVector, Vector3};

/// Force and torque allocation W_F, W_tau (body frame) of the six signed forces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    pub force: Matrix3x6<f64>,
    pub torque: Matrix3x6<f64>,
}

/// The printed g(x): F_B = -[f2+f5, f1+f4, f3+f6], tau_B = l [f4-f1, f6-f3, f5-f2].
/// (Table I read literally gives a rank-4 map; DESIGN.md section 4.)
pub fn allocation(arm: f64) -> Allocation {
    #[rustfmt::skip]
    let force = Matrix3x6::new(
         0.0, -1.0,  0.0,  0.0, -1.0,  0.0,
        -1.0,  0.0,  0.0, -1.0,  0.0,  0.0,
         0.0,  0.0, -1.0,  0.0,  0.0, -1.0,
    );
    #[rustfmt::skip]
    let torque = Matrix3x6::new(
        -arm,  0.0,  0.0,  arm,  0.0,  0.0,
         0.0,  0.0, -arm,  0.0,  0.0,  arm,
         0.0, -arm,  0.0,  0.0,  arm,  0.0,
    );
    Allocation { force, torque }
}

/// Body wrench (F_B, tau_B) of the forces.
pub fn wrench(body: &BodyParams, f: &Forces) -> (Vector3<f64>, Vector3<f64>) {
    let a = allocation(body.arm);
    (a.force * f, a.torque * f)
}

/// The unforced angular acceleration terms: -Omega x I Omega - tau_g - C R^T v - D_r Omega.
fn torque_drift(body: &BodyParams, x: &State, r: &Matrix3<f64>) -> Vector3<f64> {
    -x.omega.cross(&(body.inertia * x.omega))
        - body.offset_torque
        - body.velocity_torque * (r.transpose() * x.v)
        - body.drag_torque * x.omega
}

/// x_dot under force `f` with the parameters in force.
pub fn derivative(x: &State, f: &Forces, p: &ActiveParams) -> State {
    let body = &p.body;
    let r = rotation(&x.q);
    let (force_b, torque_b) = wrench(body, f);
    let omega_dot = p.inertia_inv * (torque_b + torque_drift(body, x, &r))
        + Vector3::new(p.disturbance[0], p.disturbance[1], p.disturbance[2]);
    let v_dot = (r * force_b - r * body.drag_force * r.transpose() * x.v) / body.mass
        + Vector3::new(0.0, 0.0, GRAVITY)
        + Vector3::new(p.disturbance[3], p.disturbance[4], p.disturbance[5]);
    State {
        q: kinematics(&x.q, &x.omega),
        omega: omega_dot,
        p: x.v,
        v: v_dot,
    }
}

/// A(x) and B(x) of y_ddot = A(x) + B(x) f (no disturbance), with
/// B(x) = [ 1/2 (q0 I + [eps]x) I^-1 W_tau ; R(q) W_F / m ].
pub fn output_affine(x: &State, body: &BodyParams, inertia_inv: &Matrix3<f64>) -> (Output6, Matrix6<f64>) {
    let r = rotation(&x.q);
    let alloc = allocation(body.arm);
    let eps = Vector3::new(x.q[1], x.q[2], x.q[3]);
    let g = Matrix3::identity() * x.q[0] + skew(&eps);
    let qd = kinematics(&x.q, &x.omega);
    let eps_dot = Vector3::new(qd[1], qd[2], qd[3]);
    // eps_ddot = 1/2 (q0_dot Omega + eps_dot x Omega + G Omega_dot)
    let a_q = (x.omega * qd[0] + eps_dot.cross(&x.omega) + g * (inertia_inv * torque_drift(body, x, &r))) * 0.5;
    let a_p = Vector3::new(0.0, 0.0, GRAVITY) - r * body.drag_force * r.transpose() * x.v / body.mass;
    let b_q = g * inertia_inv * alloc.torque * 0.5;
    let b_p = r * alloc.force / body.mass;
    let mut a = Output6::zeros();
    a.fixed_rows_mut::<3>(0).copy_from(&a_q);
    a.fixed_rows_mut::<3>(3).copy_from(&a_p);
    let mut b = Matrix6::zeros();
    b.fixed_view_mut::<3, 6>(0, 0).copy_from(&b_q);
    b.fixed_view_mut::<3, 6>(3, 0).copy_from(&b_p);
    (a, b)
}

/// The measured output acceleration y_ddot under force `f`: what an IMU-based
/// INDI loop reads as nu0 (true parameters, disturbance included).
pub fn output_accel(x: &State, f: &Forces, p: &ActiveParams) -> Output6 {
    let (a, b) = output_affine(x, &p.body, &p.inertia_inv);
    let eps = Vector3::new(x.q[1], x.q[2], x.q[3]);
    let g = Matrix3::identity() * x.q[0] + skew(&eps);
    let d_ang = Vector3::new(p.disturbance[0], p.disturbance[1], p.disturbance[2]);
    let mut d = SVector::<f64, 6>::zeros();
    d.fixed_rows_mut::<3>(0).copy_from(&(g * d_ang * 0.5));
    for i in 0..3 {
        d[3 + i] = p.disturbance[3 + i];
    }
    a + b * f + d
}
