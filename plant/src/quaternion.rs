//! Hamilton quaternions, scalar first, as plain 4-vectors so the hot path stays
//! allocation-free and exactly reproducible.

use nalgebra::{Matrix3, Vector3, Vector4};

/// Hamilton product `a (x) b`, both scalar-first.
pub fn mul(a: &Vector4<f64>, b: &Vector4<f64>) -> Vector4<f64> {
    let (a0, av) = (a[0], Vector3::new(a[1], a[2], a[3]));
    let (b0, bv) = (b[0], Vector3::new(b[1], b[2], b[3]));
    let s = a0 * b0 - av.dot(&bv);
    let v = bv * a0 + av * b0 + av.cross(&bv);
    Vector4::new(s, v[0], v[1], v[2])
}

/// Conjugate (the inverse of a unit quaternion).
pub fn conj(q: &Vector4<f64>) -> Vector4<f64> {
    Vector4::new(q[0], -q[1], -q[2], -q[3])
}

/// q_dot = 1/2 q (x) [0; omega] with omega in the body frame.
pub fn kinematics(q: &Vector4<f64>, omega: &Vector3<f64>) -> Vector4<f64> {
    mul(q, &Vector4::new(0.0, omega[0], omega[1], omega[2])) * 0.5
}

/// Body-to-world rotation matrix of a unit quaternion.
pub fn rotation(q: &Vector4<f64>) -> Matrix3<f64> {
    let (q0, q1, q2, q3) = (q[0], q[1], q[2], q[3]);
    Matrix3::new(
        1.0 - 2.0 * (q2 * q2 + q3 * q3),
        2.0 * (q1 * q2 - q0 * q3),
        2.0 * (q1 * q3 + q0 * q2),
        2.0 * (q1 * q2 + q0 * q3),
        1.0 - 2.0 * (q1 * q1 + q3 * q3),
        2.0 * (q2 * q3 - q0 * q1),
        2.0 * (q1 * q3 - q0 * q2),
        2.0 * (q2 * q3 + q0 * q1),
        1.0 - 2.0 * (q1 * q1 + q2 * q2),
    )
}

/// Skew-symmetric cross-product matrix: `skew(a) * b == a.cross(&b)`.
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a[2], a[1], a[2], 0.0, -a[0], -a[1], a[0], 0.0)
}

/// Rotation angle in [0, pi] between two unit quaternions (of `a^-1 (x) b`).
pub fn angle_between(a: &Vector4<f64>, b: &Vector4<f64>) -> f64 {
    let d = mul(&conj(a), b);
    let vec_norm = (d[1] * d[1] + d[2] * d[2] + d[3] * d[3]).sqrt();
    2.0 * vec_norm.atan2(d[0].abs())
}

/// Axis-angle to unit quaternion.
pub fn from_axis_angle(axis_unit: &Vector3<f64>, angle: f64) -> Vector4<f64> {
    let (s, c) = (0.5 * angle).sin_cos();
    Vector4::new(c, axis_unit[0] * s, axis_unit[1] * s, axis_unit[2] * s)
}
