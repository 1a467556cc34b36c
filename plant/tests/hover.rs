#[test]
fn failsafe_carries_the_weight_and_damps_rates() {
    use selftrig_plant::{failsafe_forces, model::wrench, quaternion, BodyParams, State};
    let body = BodyParams::paper_nominal();
    let mut x = State::at_rest(nalgebra::Vector3::zeros());
    x.q = quaternion::from_axis_angle(&nalgebra::Vector3::new(1.0, 2.0, -0.5).normalize(), 0.7);
    x.omega = nalgebra::Vector3::new(0.3, -0.2, 0.5);
    let f = failsafe_forces(&x, &body, 4.0);
    let (force_b, torque_b) = wrench(&body, &f);
    let world = quaternion::rotation(&x.q) * force_b;
    assert!(
        (world - nalgebra::Vector3::new(0.0, 0.0, -body.mass * selftrig_plant::GRAVITY)).norm() < 1e-9,
        "{world}"
    );
    let expected = -(body.inertia * x.omega) * 4.0;
    assert!((torque_b - expected).norm() < 1e-9, "{torque_b} vs {expected}");
}
