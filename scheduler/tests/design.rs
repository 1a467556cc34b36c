//! LinearDesign: Lyapunov matrix, decay rate, poles, held-input transition.

use nalgebra::{Matrix2, Matrix4};
use proptest::prelude::*;
use selftrig_scheduler::{DesignError, LinearDesign, DEFAULT_DT, DEFAULT_K};

fn lyapunov_residual(d: &LinearDesign) -> f64 {
    let a = d.acl();
    let p = d.p2();
    (a.transpose() * p + p * a + Matrix2::identity()).norm()
}

#[test]
fn lyapunov_residual_is_tiny_for_default_gain() {
    let d = LinearDesign::default();
    assert!(lyapunov_residual(&d) < 1e-12, "{}", lyapunov_residual(&d));
    let p = d.p2();
    assert_eq!(p[(0, 1)], p[(1, 0)], "P2 must be symmetric");
    assert!(p.symmetric_eigen().eigenvalues.min() > 0.0, "P2 must be PD");
}

#[test]
fn p2_lambda_o_and_poles_match_design_values() {
    let d = LinearDesign::new(DEFAULT_K, DEFAULT_DT).unwrap();
    let p = d.p2();
    let expected = [[1.1268254, 0.0793651], [0.0793651, 0.1158730]];
    for (i, row) in expected.iter().enumerate() {
        for (j, &e) in row.iter().enumerate() {
            assert!((p[(i, j)] - e).abs() < 5e-8, "P2[{i}{j}] = {}", p[(i, j)]);
        }
    }
    assert!((d.lambda_o() - 0.882598).abs() < 5e-7, "{}", d.lambda_o());
    // lambda_o is 1 / the largest eigenvalue, computed independently here.
    let top = d.p2().symmetric_eigen().eigenvalues.max();
    assert!((d.lambda_o() - 1.0 / top).abs() < 1e-14);
    let poles = d.poles();
    for (re, im) in poles {
        assert!((re + 2.5).abs() < 1e-12);
        assert!((im.abs() - 0.05f64.sqrt()).abs() < 1e-12);
    }
    assert!(poles[0].1 > 0.0 && poles[1].1 < 0.0);
    assert!((poles[0].1 - 0.224).abs() < 1e-3);
}

#[test]
fn accessors_round_trip() {
    // s^2 + 4 s + 3: real poles -1 and -3.
    let d = LinearDesign::new([-3.0, -4.0], 0.005).unwrap();
    assert_eq!(d.k(), [-3.0, -4.0]);
    assert_eq!(d.dt(), 0.005);
    assert_eq!(d.acl(), Matrix2::new(0.0, 1.0, -3.0, -4.0));
    let mut re = [d.poles()[0].0, d.poles()[1].0];
    re.sort_by(f64::total_cmp);
    assert!((re[0] + 3.0).abs() < 1e-12 && (re[1] + 1.0).abs() < 1e-12);
    assert_eq!(d.poles()[0].1, 0.0);
}

#[test]
fn held_input_transition_matches_exact_series() {
    let d = LinearDesign::default();
    let h = d.h_a();
    // H_a is nilpotent of index 3, so the exponential series terminates.
    assert!((h * h * h).norm() < 1e-12);
    let dt = d.dt();
    let series = Matrix4::identity() + h * dt + h * h * (0.5 * dt * dt);
    assert!((d.m_a() - series).norm() < 1e-14, "{}", (d.m_a() - series).norm());
    for i in [1u32, 2, 10, 64, 159] {
        let diff = (d.phi(i) - d.phi_at(i as f64 * dt)).norm();
        assert!(diff < 1e-12 * d.phi_at(i as f64 * dt).norm(), "i = {i}: {diff}");
    }
    assert_eq!(d.phi(0), Matrix2::identity());
    // The held input drives xi like the continuous loop to first order.
    let tau = 1e-6;
    let deriv = (d.phi_at(tau) - Matrix2::identity()) / tau;
    assert!((deriv - d.acl()).norm() < 1e-5);
}

#[test]
fn non_hurwitz_gains_are_rejected() {
    for k in [[6.3, -5.0], [-6.3, 0.0], [0.0, -5.0], [-6.3, 5.0], [1.0, 1.0]] {
        match LinearDesign::new(k, DEFAULT_DT) {
            Err(DesignError::NotHurwitz { poles }) => {
                assert!(poles.iter().any(|p| p.0 >= 0.0), "{k:?}: {poles:?}");
            }
            other => panic!("{k:?}: expected NotHurwitz, got {other:?}"),
        }
    }
    assert!(matches!(
        LinearDesign::new([f64::NAN, -5.0], DEFAULT_DT),
        Err(DesignError::NonFiniteGain { .. })
    ));
}

#[test]
fn bad_ticks_are_rejected() {
    for dt in [0.0, -0.002, f64::NAN, f64::INFINITY] {
        assert!(
            matches!(LinearDesign::new(DEFAULT_K, dt), Err(DesignError::InvalidDt { .. })),
            "dt = {dt}"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn lyapunov_residual_is_tiny_for_any_hurwitz_gain(k0 in -50.0f64..-0.1, k1 in -20.0f64..-0.1) {
        let d = LinearDesign::new([k0, k1], DEFAULT_DT).unwrap();
        let scale = d.p2().norm().max(1.0);
        prop_assert!(lyapunov_residual(&d) < 1e-12 * scale);
        prop_assert!(d.poles().iter().all(|p| p.0 < 0.0));
    }
}
