//! The parameter schedule seen through the plant: nominal before the onset;
//! after it m = 5 + 2 sin(9t/4), I = diag(2, 5, 7), d = 0.08 sin(10 t) on all six
//! acceleration channels; gusts are half-sines on [start, start + duration).

mod common;

use common::{active, diag_inertia, rk4_timed, Rng};
use nalgebra::{Matrix3, SVector, Vector3};
use selftrig_plant::params::{ActiveParams, Gust};
use selftrig_plant::quaternion::{kinematics, skew};
use selftrig_plant::{output_accel, BodyParams, Forces, Perturbation, Plant, PlantConfig, State, GRAVITY};
use std::f64::consts::PI;

const STEP: f64 = 0.0005;

fn hover(m: f64) -> Forces {
    Forces::from([0.0, 0.0, m * GRAVITY / 2.0, 0.0, 0.0, m * GRAVITY / 2.0])
}

/// The paper's section 6 parameters written out from the text.
fn expected_paper(t: f64) -> ActiveParams {
    let nominal = BodyParams::paper_nominal();
    if t < 6.0 {
        active(nominal, SVector::zeros())
    } else {
        let body = BodyParams {
            mass: 5.0 + 2.0 * (9.0 * t / 4.0).sin(),
            inertia: diag_inertia(2.0, 5.0, 7.0),
            ..nominal
        };
        active(body, SVector::repeat(0.08 * (10.0 * t).sin()))
    }
}

fn g_matrix(x: &State) -> Matrix3<f64> {
    Matrix3::identity() * x.q[0] + skew(&Vector3::new(x.q[1], x.q[2], x.q[3]))
}

/// Read off m, diag(I) and the disturbance from sensor readings alone
/// (no call into the model): y_ddot differences under force probes.
fn identify(plant: &mut Plant, base: &Forces) -> (f64, Vector3<f64>, SVector<f64, 6>) {
    let x = plant.sensor().state;
    let l = BodyParams::paper_nominal().arm;
    let delta = 1.0;
    plant.set_applied(base);
    let y0 = plant.sensor().y_ddot;
    let probe = |plant: &mut Plant, k: usize| {
        let mut f = *base;
        f[k] += delta;
        plant.set_applied(&f);
        plant.sensor().y_ddot - y0
    };
    // f3 adds -delta along body z: |delta v_dot| = delta / m.
    let dy3 = probe(plant, 2);
    let mass = delta / dy3.fixed_rows::<3>(3).norm();
    // f1, f3, f2 add -l delta about body x, y, z: the attitude part is
    // 1/2 G I^-1 (-l delta e_i), so 2 G^-1 dy_q = -l delta I^-1 e_i.
    let g_inv = g_matrix(&x).try_inverse().unwrap();
    let mut inertia = Vector3::zeros();
    for (axis, k) in [(0, 0), (1, 2), (2, 1)] {
        let dy = if k == 2 { dy3 } else { probe(plant, k) };
        let col = g_inv * dy.fixed_rows::<3>(0) * 2.0;
        inertia[axis] = -l * delta / col[axis];
        for j in 0..3 {
            if j != axis {
                assert!(col[j].abs() < 1e-9 * col[axis].abs(), "I^-1 not diagonal: {col:?}");
            }
        }
    }
    // Zero force: y_p = g e_z + d_lin (no drag), y_q = A_q + 1/2 G d_ang.
    plant.set_applied(&Forces::zeros());
    let y = plant.sensor().y_ddot;
    let i = diag_inertia(inertia[0], inertia[1], inertia[2]);
    let w = x.omega;
    let qd = kinematics(&x.q, &w);
    let eps_dot = Vector3::new(qd[1], qd[2], qd[3]);
    let a_q = (w * qd[0] + eps_dot.cross(&w) - g_matrix(&x) * (i.try_inverse().unwrap() * w.cross(&(i * w)))) * 0.5;
    let d_ang = g_inv * (y.fixed_rows::<3>(0) - a_q) * 2.0;
    let d_lin = y.fixed_rows::<3>(3) - Vector3::new(0.0, 0.0, GRAVITY);
    plant.set_applied(base);
    let d = SVector::<f64, 6>::from_iterator(d_ang.iter().chain(d_lin.iter()).copied());
    (mass, inertia, d)
}

#[test]
fn paper_schedule_before_and_after_onset() {
    let cfg = PlantConfig {
        perturbation: Perturbation::paper(),
        ..PlantConfig::default()
    };
    let mut plant = Plant::new(cfg);
    let mut rng = Rng::new(41);
    let f = hover(6.0);
    // (time to reach, expect the onset to have happened)
    let stops = [1.0, 5.9995, 6.0, 6.5, 7.25];
    let mut after_state_moved = false;
    for &stop in &stops {
        plant.advance(&f, stop - plant.time());
        let t = plant.time();
        assert!((t - stop).abs() < 1e-9);
        let exp = expected_paper(t);
        let x = plant.sensor().state;
        if t < 6.0 {
            // Hovering at the nominal mass with no disturbance: nothing moves.
            assert!(
                common::state_diff(&x, &State::at_rest(Vector3::zeros())) < 1e-12,
                "moved before onset at {t}"
            );
        } else if t > 6.0 {
            after_state_moved |= x.omega.norm() > 1e-6;
        }
        // Whole reading against the model with the expected parameters.
        for _ in 0..4 {
            let probe = f + rng.forces(-3.0, 3.0);
            plant.set_applied(&probe);
            let y = plant.sensor().y_ddot;
            let want = output_accel(&x, &probe, &exp);
            assert!((y - want).amax() < 1e-12, "t = {t}: y_ddot {y:?}, expected {want:?}");
        }
        // The same parameters identified from readings alone.
        let (m, i, d) = identify(&mut plant, &f);
        println!("t = {t}: m = {m:.12}, I = {:?}, d = {:?}", i.as_slice(), d.as_slice());
        assert!(
            (m - exp.body.mass).abs() < 1e-9,
            "t = {t}: mass {m}, expected {}",
            exp.body.mass
        );
        let i_exp = exp.body.inertia.diagonal();
        assert!((i - i_exp).amax() < 1e-9, "t = {t}: inertia {i:?}, expected {i_exp:?}");
        assert!(
            (d - exp.disturbance).amax() < 1e-9,
            "t = {t}: disturbance {d:?}, expected {:?}",
            exp.disturbance
        );
        plant.set_applied(&f);
    }
    assert!(
        after_state_moved,
        "the disturbance after the onset should move the vehicle"
    );
}

/// The integrator evaluates the schedule at the RK4 stage times, with the
/// regime of the side of the onset the step lies on.
#[test]
fn plant_steps_use_schedule_at_stage_times() {
    let cfg = PlantConfig {
        perturbation: Perturbation {
            onset_s: 0.05,
            ..Perturbation::paper()
        },
        initial: State {
            omega: Vector3::new(0.3, -0.2, 0.5),
            v: Vector3::new(0.1, 0.2, -0.3),
            ..State::at_rest(Vector3::zeros())
        },
        ..PlantConfig::default()
    };
    let onset = cfg.perturbation.onset_s;
    let expected = |t: f64, after: bool| {
        let nominal = BodyParams::paper_nominal();
        if !after {
            return active(nominal, SVector::zeros());
        }
        let body = BodyParams {
            mass: 5.0 + 2.0 * (2.25 * t).sin(),
            inertia: diag_inertia(2.0, 5.0, 7.0),
            ..nominal
        };
        active(body, SVector::repeat(0.08 * (10.0 * t).sin()))
    };
    let mut plant = Plant::new(cfg);
    let f = hover(6.0) + Forces::from([0.2, -0.1, 0.3, 0.1, -0.2, 0.05]);
    let mut checked_after = 0;
    for _ in 0..150 {
        let x = *plant.state();
        let t = plant.time();
        let after = t + 0.5 * STEP >= onset;
        checked_after += after as usize;
        let (p0, ph, p1) = (
            expected(t, after),
            expected(t + 0.5 * STEP, after),
            expected(t + STEP, after),
        );
        let mut want = rk4_timed(&x, &f, &p0, &ph, &p1, STEP);
        want.q /= want.q.norm();
        plant.advance(&f, STEP);
        let err = common::state_diff(plant.state(), &want);
        assert!(
            err < 1e-14,
            "step from t = {t}: plant differs from reference RK4 by {err:e}"
        );
    }
    assert!(checked_after > 40);
}

fn gust_value(g: &Gust, t: f64) -> f64 {
    if t >= g.start_s && t < g.start_s + g.duration_s {
        (PI * (t - g.start_s) / g.duration_s).sin()
    } else {
        0.0
    }
}

#[test]
fn gusts_are_half_sines_on_their_window() {
    // Given out of order, the third overlapping the second.
    let gusts = vec![
        Gust {
            start_s: 0.2,
            duration_s: 0.1,
            angular: Vector3::new(0.5, -0.3, 0.2),
            linear: Vector3::new(1.0, -2.0, 0.5),
        },
        Gust {
            start_s: 0.05,
            duration_s: 0.04,
            angular: Vector3::new(-0.4, 0.1, 0.3),
            linear: Vector3::new(-0.5, 0.7, 1.5),
        },
        Gust {
            start_s: 0.22,
            duration_s: 0.05,
            angular: Vector3::new(0.1, 0.2, -0.6),
            linear: Vector3::new(0.3, 0.3, -0.8),
        },
    ];
    let cfg = PlantConfig {
        perturbation: Perturbation::none(),
        gusts: gusts.clone(),
        ..PlantConfig::default()
    };
    let mut plant = Plant::new(cfg);
    let (mut peak_seen, mut zero_seen, mut overlap_seen, mut edges_seen) = (false, 0, false, 0);
    for _ in 0..700 {
        plant.advance(&Forces::zeros(), STEP);
        let t = plant.time();
        let mut d = SVector::<f64, 6>::zeros();
        for g in &gusts {
            let s = gust_value(g, t);
            for i in 0..3 {
                d[i] += g.angular[i] * s;
                d[3 + i] += g.linear[i] * s;
            }
        }
        let active_count = gusts.iter().filter(|g| gust_value(g, t) > 0.0).count();
        overlap_seen |= active_count > 1;
        if active_count == 0 {
            zero_seen += 1;
        }
        if (t - 0.07).abs() < 1e-9 {
            // Midpoint of the second gust: its full peak.
            assert!((d.fixed_rows::<3>(3) - gusts[1].linear).amax() < 1e-12);
            peak_seen = true;
        }
        let reading = plant.sensor();
        // Zero at the start instant and at the end of a window (no other gust
        // is active at these four instants).
        for edge in [0.05, 0.09, 0.2, 0.3] {
            if (t - edge).abs() < 1e-9 {
                let lin = reading.y_ddot.fixed_rows::<3>(3) - Vector3::new(0.0, 0.0, GRAVITY);
                assert!(lin.amax() < 1e-12, "t = {t}: gust not zero at a window edge: {lin:?}");
                edges_seen += 1;
            }
        }
        // Linear channel directly: with no force and no drag, v_dot = g e_z + d.
        let d_lin = reading.y_ddot.fixed_rows::<3>(3) - Vector3::new(0.0, 0.0, GRAVITY);
        assert!(
            (d_lin - d.fixed_rows::<3>(3)).amax() < 1e-12,
            "t = {t}: linear gust {d_lin:?}, expected {:?}",
            d.fixed_rows::<3>(3)
        );
        // Everything, angular included, against the model with the expected d.
        let want = output_accel(
            &reading.state,
            &Forces::zeros(),
            &active(BodyParams::paper_nominal(), d),
        );
        assert!((reading.y_ddot - want).amax() < 1e-12, "t = {t}");
    }
    assert!(peak_seen && overlap_seen && zero_seen > 100);
    assert_eq!(
        edges_seen, 4,
        "expected four gust-free window edges (0.05, 0.09, 0.2, 0.3)"
    );
}
