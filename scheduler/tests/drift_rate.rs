//! The drift-rate rule and the absolute-floor variant of the paper's test.

use selftrig_scheduler::{
    AbsoluteFloor, DecisionInput, DriftRate, DriftRateError, LinearDesign, Reference, Rule, TriggerPolicy,
    TriggerTable, MAX_HORIZON,
};

const DT: f64 = 0.002;

fn input(t: f64, r: [f64; 6]) -> DecisionInput {
    DecisionInput {
        t,
        xi: [1e-3; 12],
        unmodelled_accel: r,
    }
}

/// A policy after its first sample (which has no estimate) at t = 0.
fn primed(m_max: usize, tol_pos: f64, tol_att: f64, memory: f64) -> DriftRate {
    let mut p = DriftRate::new(&LinearDesign::default(), m_max, tol_pos, tol_att, memory).unwrap();
    assert_eq!(
        p.decide(&input(0.0, [0.0; 6])).m,
        1,
        "first sample: no estimate, one tick"
    );
    p
}

/// The hold after a residual `r` seen `elapsed` s after the priming sample.
fn hold(m_max: usize, r: [f64; 6], elapsed: f64) -> u32 {
    primed(m_max, 0.002, 0.003, 0.0).decide(&input(elapsed, r)).m
}

#[test]
fn zero_drift_holds_m_max() {
    for m_max in [1, 5, 10, 25, MAX_HORIZON] {
        let mut p = primed(m_max, 0.002, 0.003, 0.02);
        for k in 1..50 {
            let d = p.decide(&input(k as f64 * 0.01, [0.0; 6]));
            assert_eq!(d.m, m_max as u32);
            assert_eq!(d.margin, 1.0);
        }
        assert_eq!(p.m_max(), m_max as u32);
        assert_eq!(p.drift_rates(), (0.0, 0.0));
    }
}

#[test]
fn the_formula_in_whole_ticks() {
    // J_p = 0.0628 / 0.02 = 3.14 m/s^3: 2 * 6.3 * 0.002 / 3.14 = 8.03 ms = 4 ticks.
    assert_eq!(hold(50, [0.0, 0.0, 0.0, 0.0628, 0.0, 0.0], 0.02), 4);
    // Norm over the group: (0.03, 0.04, 0) has norm 0.05, J_p = 2.5: 10.08 ms = 5 ticks.
    assert_eq!(hold(50, [0.0, 0.0, 0.0, 0.03, 0.04, 0.0], 0.02), 5);
    // Attitude: J_q = 0.01 / 0.02 = 0.5: 6.3 * 0.003 / 0.5 = 37.8 ms = 18 ticks.
    assert_eq!(hold(50, [0.0, 0.01, 0.0, 0.0, 0.0, 0.0], 0.02), 18);
    // Both: the smaller hold wins.
    assert_eq!(hold(50, [0.0, 0.01, 0.0, 0.0628, 0.0, 0.0], 0.02), 4);
    // The rate is per elapsed time: the same residual over twice the time halves J.
    assert_eq!(hold(50, [0.0, 0.0, 0.0, 0.0628, 0.0, 0.0], 0.04), 8);
}

#[test]
fn larger_drift_shorter_hold() {
    let mut last = u32::MAX;
    let mut seen = std::collections::BTreeSet::new();
    for n in 0..200 {
        let r = 1e-4 * 1.05f64.powi(n);
        let m = hold(MAX_HORIZON, [0.0, 0.0, 0.0, r, -r, 0.5 * r], 0.01);
        assert!(m <= last, "drift {r}: hold {m} after {last}");
        last = m;
        seen.insert(m);
    }
    assert_eq!(last, 1, "a huge drift holds one tick");
    assert!(seen.len() > 20, "{seen:?}");
    // Tighter tolerance, shorter hold.
    let r = [0.0, 0.0, 0.0, 0.01, 0.0, 0.0];
    let loose = primed(64, 0.004, 0.003, 0.0).decide(&input(0.02, r)).m;
    let tight = primed(64, 0.001, 0.003, 0.0).decide(&input(0.02, r)).m;
    assert!(tight < loose, "{tight} vs {loose}");
}

#[test]
fn clamps_to_one_and_m_max() {
    for m_max in [1usize, 10, 64] {
        // Enormous drift: one tick, and a negative margin (even one tick exceeds).
        let mut p = primed(m_max, 0.002, 0.003, 0.0);
        let d = p.decide(&input(0.002, [1e3; 6]));
        assert_eq!(d.m, 1);
        assert!(d.margin < 0.0);
        // Tiny drift: M_max, never more.
        let mut p = primed(m_max, 0.002, 0.003, 0.0);
        let d = p.decide(&input(0.002, [1e-12; 6]));
        assert_eq!(d.m, m_max as u32);
        assert!(d.margin >= 0.0 && d.margin <= 1.0);
    }
    let p = DriftRate::new(&LinearDesign::default(), 10, 0.002, 0.003, 0.0).unwrap();
    assert_eq!(p.interval_for(0.0, 0.0), 10);
    assert_eq!(p.interval_for(f64::INFINITY, 0.0), 1);
    assert_eq!(p.interval_for(f64::NAN, 0.0), 1);
    assert_eq!(p.interval_for(0.0, f64::NAN), 1);
}

#[test]
fn non_finite_residual_and_time_are_safe() {
    let mut p = primed(10, 0.002, 0.003, 0.02);
    let d = p.decide(&input(0.02, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]));
    assert_eq!(d.m, 1);
    // The NaN is not forgotten by the peak memory at once.
    let d = p.decide(&input(0.022, [0.0; 6]));
    assert_eq!(d.m, 1);
    // Time that does not advance: no estimate, one tick.
    let d = p.decide(&input(0.022, [0.0; 6]));
    assert_eq!(d.m, 1);
    assert!(d.margin.is_nan());
}

#[test]
fn memory_holds_the_peak_then_forgets() {
    let gust = [0.0, 0.0, 0.0, 0.0628, 0.0, 0.0];
    let mut p = primed(10, 0.002, 0.003, 0.02);
    assert_eq!(p.decide(&input(0.02, gust)).m, 4);
    // A quiet sample 8 ms later: J decays by exp(-0.4) only, hold stays short.
    let d = p.decide(&input(0.028, [0.0; 6]));
    assert!(d.m <= 6, "{}", d.m);
    // Long quiet: back to M_max.
    let mut t = 0.028;
    let mut m = 0;
    for _ in 0..50 {
        t += f64::from(m.max(1)) * DT;
        m = p.decide(&input(t, [0.0; 6])).m;
    }
    assert_eq!(m, 10);
    // Without memory, one quiet sample opens the longest hold at once.
    let mut p = primed(10, 0.002, 0.003, 0.0);
    p.decide(&input(0.02, gust));
    assert_eq!(p.decide(&input(0.028, [0.0; 6])).m, 10);
    // reset forgets everything, including the last sample time.
    p.decide(&input(0.03, gust));
    p.reset();
    assert_eq!(p.drift_rates(), (0.0, 0.0));
    assert_eq!(p.decide(&input(0.04, [0.0; 6])).m, 1);
}

#[test]
fn reports_v_like_the_other_policies() {
    let d = LinearDesign::default();
    let table = TriggerTable::new(&d, Reference::ClosedLoop, 10).unwrap();
    let mut p = primed(10, 0.002, 0.003, 0.0);
    let xi: [f64; 12] = std::array::from_fn(|j| (j as f64 * 0.37).sin() * 1e-2);
    let got = p.decide(&DecisionInput {
        t: 0.02,
        xi,
        unmodelled_accel: [0.0; 6],
    });
    let want = table.decide(&xi, Rule::First).v;
    assert!((got.v - want).abs() <= 1e-15 * want.max(1.0));
    assert_eq!(p.name(), "drift-rate");
}

#[test]
fn rejects_bad_parameters() {
    let d = LinearDesign::default();
    assert!(matches!(
        DriftRate::new(&d, 0, 0.002, 0.003, 0.0),
        Err(DriftRateError::HorizonOutOfRange { m_max: 0, .. })
    ));
    assert!(DriftRate::new(&d, MAX_HORIZON + 1, 0.002, 0.003, 0.0).is_err());
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(DriftRate::new(&d, 10, bad, 0.003, 0.0).is_err(), "tol_pos {bad}");
        assert!(DriftRate::new(&d, 10, 0.002, bad, 0.0).is_err(), "tol_att {bad}");
    }
    assert!(DriftRate::new(&d, 10, 0.002, 0.003, -0.1).is_err());
    assert!(AbsoluteFloor::new(&d, Reference::ClosedLoop, 10, Rule::First, -1.0).is_err());
    assert!(AbsoluteFloor::new(&d, Reference::ClosedLoop, 0, Rule::First, 1.0).is_err());
}

#[test]
fn absolute_floor_skips_the_test_below_the_floor_only() {
    let d = LinearDesign::default();
    let table = TriggerTable::new(&d, Reference::ClosedLoop, 25).unwrap();
    let mut floor = AbsoluteFloor::new(&d, Reference::ClosedLoop, 25, Rule::First, 1e-4).unwrap();
    assert_eq!(floor.name(), "absolute-floor");
    assert_eq!(floor.m_max(), 25);
    let mut below = 0;
    let mut above = 0;
    for n in 0..400 {
        let scale = 10f64.powf(-4.0 + 3.0 * (n as f64 / 400.0));
        let xi: [f64; 12] = std::array::from_fn(|j| ((n * 12 + j) as f64 * 0.731).sin() * scale);
        let want = table.decide(&xi, Rule::First);
        let got = floor.decide(&input_xi(xi));
        if want.v < 1e-4 {
            below += 1;
            assert_eq!(got.m, 25);
            assert!(got.margin.is_nan());
        } else {
            above += 1;
            assert_eq!(got, want);
        }
    }
    assert!(below > 50 && above > 50, "{below} {above}");
    // A zero floor is the paper's policy exactly.
    let mut zero = AbsoluteFloor::new(&d, Reference::ClosedLoop, 25, Rule::First, 0.0).unwrap();
    let xi = [1e-9; 12];
    assert_eq!(zero.decide(&input_xi(xi)), table.decide(&xi, Rule::First));
}

fn input_xi(xi: [f64; 12]) -> DecisionInput {
    DecisionInput {
        t: 0.0,
        xi,
        unmodelled_accel: [0.0; 6],
    }
}
