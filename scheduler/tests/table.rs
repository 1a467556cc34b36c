//! The reduced trigger test against the literal Kronecker form, and the
//! semantics of the two rules.

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use selftrig_scheduler::{
    DesignError, ErrorSums, LinearDesign, LiteralKronecker, Reference, Rule, TriggerTable, MAX_HORIZON,
};

/// 12 errors at a random scale, with a random subset of channels zeroed.
fn xi_strategy() -> impl Strategy<Value = [f64; 12]> {
    (
        prop::array::uniform12(-1.0f64..1.0),
        -3.0f64..2.0,
        prop::array::uniform6(any::<bool>()),
    )
        .prop_map(|(raw, exp10, keep)| {
            let s = 10f64.powf(exp10);
            let mut xi = [0.0; 12];
            for c in 0..6 {
                if keep[c] {
                    xi[2 * c] = raw[2 * c] * s;
                    xi[2 * c + 1] = raw[2 * c + 1] * s;
                }
            }
            xi
        })
}

/// Deterministic generator for searches (no rand dependency).
struct XorShift(u64);
impl XorShift {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
    fn xi(&mut self) -> [f64; 12] {
        std::array::from_fn(|_| self.uniform())
    }
}

fn check_reduced_against_literal(reference: Reference, m_max: usize, cases: u32) {
    let d = LinearDesign::default();
    let table = TriggerTable::new(&d, reference, m_max).unwrap();
    let lit = LiteralKronecker::new(&d, reference, m_max).unwrap();
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&xi_strategy(), |xi| {
            let sums = ErrorSums::from_xi(&xi);
            let v = table.v(&sums);
            prop_assert!((v - lit.v(&xi)).abs() <= 1e-13 * v.max(f64::MIN_POSITIVE));
            let s_lit = lit.sigmas(&xi);
            prop_assert_eq!(s_lit.len(), m_max);
            for (i, &sl) in s_lit.iter().enumerate() {
                let sr = table.sigma(&sums, i + 1);
                let scale = sl.abs().max(v);
                prop_assert!(
                    (sr - sl).abs() <= 1e-12 * scale,
                    "{reference} m_max {m_max} i {}: reduced {sr} literal {sl} V {v}",
                    i + 1
                );
            }
            for rule in [Rule::First, Rule::Literal] {
                let a = table.decide(&xi, rule);
                let b = lit.decide(&xi, rule);
                prop_assert_eq!(a.m, b.m, "{} {}", reference, rule);
                prop_assert!((a.v - b.v).abs() <= 1e-13 * a.v);
                prop_assert!((a.margin - b.margin).abs() <= 1e-11, "{:?} {:?}", a, b);
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn reduced_matches_literal_cl_m10() {
    check_reduced_against_literal(Reference::ClosedLoop, 10, 32);
}

#[test]
fn reduced_matches_literal_cl_m37() {
    check_reduced_against_literal(Reference::ClosedLoop, 37, 6);
}

#[test]
fn reduced_matches_literal_exp_m10() {
    let lo = LinearDesign::default().lambda_o();
    for lambda in [0.5, 0.8 * lo, lo, 3.0, 5.0] {
        check_reduced_against_literal(Reference::Exp { lambda }, 10, 16);
    }
}

#[test]
fn reduced_matches_literal_exp_m64() {
    check_reduced_against_literal(Reference::Exp { lambda: 3.0 }, MAX_HORIZON, 5);
}

/// `sigma_i` against an independent build: closed-form `Phi(i dT)`,
/// per-channel quadratic forms, `W` from a direct matrix exponential.
#[test]
fn sigma_matches_per_channel_quadratic_forms() {
    let d = LinearDesign::default();
    let p = d.p2();
    let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
    for reference in [Reference::ClosedLoop, Reference::Exp { lambda: 2.0 }] {
        let table = TriggerTable::new(&d, reference, 20).unwrap();
        for _ in 0..50 {
            let xi = rng.xi();
            let sums = ErrorSums::from_xi(&xi);
            for i in 1..=20 {
                let s = i as f64 * d.dt();
                let phi = d.phi_at(s);
                let e = (d.acl() * s).exp();
                let mut want = 0.0;
                let mut v = 0.0;
                for c in 0..6 {
                    let x = nalgebra::Vector2::new(xi[2 * c], xi[2 * c + 1]);
                    let va = (phi * x).dot(&(p * phi * x));
                    let vb = match reference {
                        Reference::Exp { lambda } => (-lambda * s).exp() * x.dot(&(p * x)),
                        Reference::ClosedLoop => (e * x).dot(&(p * e * x)),
                    };
                    want += va - vb;
                    v += x.dot(&(p * x));
                }
                let got = table.sigma(&sums, i);
                assert!((got - want).abs() <= 1e-12 * v, "{reference} i {i}: {got} vs {want}");
                assert!((table.v(&sums) - v).abs() <= 1e-13 * v);
            }
            assert_eq!(table.sigma(&sums, 0), 0.0);
        }
    }
}

/// Each rule's defining property on many random errors.
#[test]
fn rules_satisfy_their_definitions() {
    let d = LinearDesign::default();
    let mut rng = XorShift(42);
    for reference in [
        Reference::ClosedLoop,
        Reference::Exp { lambda: 1.0 },
        Reference::Exp { lambda: 3.0 },
    ] {
        let m_max = 25;
        let table = TriggerTable::new(&d, reference, m_max).unwrap();
        for _ in 0..2000 {
            let xi = rng.xi();
            let sums = ErrorSums::from_xi(&xi);
            let sig: Vec<f64> = (1..=m_max).map(|i| table.sigma(&sums, i)).collect();
            let v = table.v(&sums);

            let f = table.decide(&xi, Rule::First);
            let m = f.m as usize;
            assert!((1..=m_max).contains(&m));
            let prefix_ok = sig[..m].iter().all(|&s| s <= 0.0);
            if prefix_ok {
                assert!(m == m_max || sig[m] > 0.0, "first rule stopped early");
                assert!(f.margin >= 0.0);
            } else {
                assert_eq!(m, 1, "only the forced minimum may violate");
                assert!(f.margin < 0.0);
            }
            let worst = sig[..m].iter().copied().fold(f64::NEG_INFINITY, f64::max);
            assert!((f.margin + worst / v).abs() <= 1e-15 * f.margin.abs().max(1.0));

            let l = table.decide(&xi, Rule::Literal);
            let ml = l.m as usize;
            assert!(ml >= m, "literal never holds shorter than first");
            assert!(sig[ml..].iter().all(|&s| s > 0.0));
            assert!(sig[ml - 1] <= 0.0 || (ml == 1 && sig.iter().all(|&s| s > 0.0)));
            assert_eq!(f.v, l.v);
        }
    }
}

#[test]
fn rules_differ_where_sigma_goes_positive_then_negative() {
    let d = LinearDesign::default();
    let mut found = 0;
    for reference in [Reference::ClosedLoop, Reference::Exp { lambda: 3.0 }] {
        let table = TriggerTable::new(&d, reference, 10).unwrap();
        let mut rng = XorShift(7);
        let mut hit = None;
        for _ in 0..200_000 {
            // One channel makes the sign pattern of sigma easiest to hit.
            let mut xi = [0.0; 12];
            xi[0] = rng.uniform();
            xi[1] = rng.uniform();
            let (a, b) = (table.decide(&xi, Rule::First), table.decide(&xi, Rule::Literal));
            if a.m != b.m {
                hit = Some((xi, a, b));
                break;
            }
        }
        let (xi, a, b) = hit.unwrap_or_else(|| panic!("{reference}: no xi separates the rules"));
        let sums = ErrorSums::from_xi(&xi);
        let sig: Vec<f64> = (1..=10).map(|i| table.sigma(&sums, i)).collect();
        // First stops before a positive sigma, literal holds past it to a
        // later non-positive one.
        assert!(b.m > a.m);
        let first_bad = sig.iter().position(|&s| s > 0.0).unwrap();
        assert!(first_bad < b.m as usize - 1);
        assert!(sig[b.m as usize - 1] <= 0.0);
        assert!(b.margin < 0.0, "literal held through a violation: {b:?}");
        found += 1;
    }
    assert_eq!(found, 2);
}

#[test]
fn zero_error_holds_longest_with_zero_margin() {
    let d = LinearDesign::default();
    for reference in [Reference::ClosedLoop, Reference::Exp { lambda: 5.0 }] {
        let table = TriggerTable::new(&d, reference, 17).unwrap();
        for rule in [Rule::First, Rule::Literal] {
            let dec = table.decide(&[0.0; 12], rule);
            assert_eq!(dec.m, 17);
            assert_eq!(dec.v, 0.0);
            assert_eq!(dec.margin, 0.0);
        }
    }
}

#[test]
fn non_finite_error_triggers_immediately() {
    let table = TriggerTable::new(&LinearDesign::default(), Reference::ClosedLoop, 10).unwrap();
    let mut xi = [0.1; 12];
    xi[3] = f64::NAN;
    for rule in [Rule::First, Rule::Literal] {
        let dec = table.decide(&xi, rule);
        assert_eq!(dec.m, 1);
        assert!(dec.margin.is_nan());
    }
}

#[test]
fn degenerate_exp_always_holds_longest() {
    let d = LinearDesign::default();
    let lambda = 0.8 * d.lambda_o();
    let table = TriggerTable::new(&d, Reference::Exp { lambda }, 10).unwrap();
    let mut rng = XorShift(1);
    for n in 0..5000 {
        let mut xi = rng.xi();
        if n % 2 == 0 {
            // Single channel, any direction.
            xi[2..].fill(0.0);
        }
        for rule in [Rule::First, Rule::Literal] {
            let dec = table.decide(&xi, rule);
            assert_eq!(dec.m, 10, "{xi:?}");
            assert!(dec.margin > 0.0);
        }
    }
}

#[test]
fn non_degenerate_references_trigger_early_somewhere() {
    let d = LinearDesign::default();
    for reference in [Reference::ClosedLoop, Reference::Exp { lambda: 3.0 }] {
        let table = TriggerTable::new(&d, reference, 10).unwrap();
        let mut rng = XorShift(3);
        let early = (0..5000)
            .filter(|_| table.decide(&rng.xi(), Rule::First).m < 10)
            .count();
        assert!(early > 0, "{reference}: never triggered early");
    }
}

#[test]
fn horizon_out_of_range_is_rejected() {
    let d = LinearDesign::default();
    for m_max in [0, MAX_HORIZON + 1, 1000] {
        for reference in [Reference::ClosedLoop, Reference::Exp { lambda: 1.0 }] {
            let want = DesignError::HorizonOutOfRange {
                m_max,
                max: MAX_HORIZON,
            };
            assert_eq!(TriggerTable::new(&d, reference, m_max).unwrap_err(), want);
            assert_eq!(LiteralKronecker::new(&d, reference, m_max).unwrap_err(), want);
        }
    }
    assert!(TriggerTable::new(&d, Reference::ClosedLoop, 1).is_ok());
    assert!(TriggerTable::new(&d, Reference::ClosedLoop, MAX_HORIZON).is_ok());
}

#[test]
fn invalid_lambda_is_rejected() {
    let d = LinearDesign::default();
    for lambda in [-1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            TriggerTable::new(&d, Reference::Exp { lambda }, 10),
            Err(DesignError::InvalidLambda { .. })
        ));
    }
}

#[test]
#[should_panic(expected = "m_max")]
fn sigma_beyond_horizon_panics() {
    let table = TriggerTable::new(&LinearDesign::default(), Reference::ClosedLoop, 5).unwrap();
    let _ = table.sigma(&ErrorSums::default(), 6);
}

#[test]
fn q_matrices_are_symmetric_and_match_coefficients() {
    let table = TriggerTable::new(&LinearDesign::default(), Reference::ClosedLoop, 8).unwrap();
    let sums = ErrorSums {
        s_ee: 0.3,
        s_ed: -0.2,
        s_dd: 0.7,
    };
    for i in 1..=8 {
        let q = table.q(i);
        assert_eq!(q[(0, 1)], q[(1, 0)]);
        let want = q[(0, 0)] * sums.s_ee + 2.0 * q[(0, 1)] * sums.s_ed + q[(1, 1)] * sums.s_dd;
        assert!((table.sigma(&sums, i) - want).abs() < 1e-15);
    }
}
