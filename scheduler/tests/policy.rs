//! The policy seam and the text forms of references and rules.

use selftrig_scheduler::{
    DecisionInput, LinearDesign, ParseReferenceError, Periodic, PeriodicError, Reference, ReferenceKind, Rule,
    SelfTriggered, TriggerPolicy, TriggerTable, MAX_HORIZON,
};

fn input(xi: [f64; 12]) -> DecisionInput {
    DecisionInput {
        t: 1.0,
        xi,
        unmodelled_accel: [0.0; 6],
    }
}

fn sample_xis() -> Vec<[f64; 12]> {
    (0..200)
        .map(|n| std::array::from_fn(|j| ((n * 12 + j) as f64 * 0.731).sin() * 10f64.powi((n % 4) as i32 - 2)))
        .collect()
}

#[test]
fn periodic_returns_its_interval() {
    let d = LinearDesign::default();
    let table = TriggerTable::new(&d, Reference::ClosedLoop, 10).unwrap();
    for interval in [1u32, 5, 10, MAX_HORIZON as u32] {
        let mut p = Periodic::new(&d, interval).unwrap();
        assert_eq!(p.interval_ticks(), interval);
        assert_eq!(p.m_max(), interval);
        assert_eq!(p.name(), "periodic");
        for xi in sample_xis() {
            let dec = p.decide(&input(xi));
            assert_eq!(dec.m, interval);
            // Same V as the self-triggered policy would log.
            let want = table.decide(&xi, Rule::First).v;
            assert!((dec.v - want).abs() <= 1e-15 * want.max(1.0));
            assert!(dec.margin.is_nan());
        }
    }
}

#[test]
fn periodic_rejects_bad_intervals() {
    let d = LinearDesign::default();
    for interval in [0u32, MAX_HORIZON as u32 + 1] {
        assert_eq!(
            Periodic::new(&d, interval).unwrap_err(),
            PeriodicError::IntervalOutOfRange {
                interval_ticks: interval,
                max: MAX_HORIZON
            }
        );
    }
}

#[test]
fn self_triggered_policy_is_the_table_behind_a_trait_object() {
    let d = LinearDesign::default();
    for rule in [Rule::First, Rule::Literal] {
        let table = TriggerTable::new(&d, Reference::Exp { lambda: 3.0 }, 12).unwrap();
        let mut policies: Vec<Box<dyn TriggerPolicy>> = vec![
            Box::new(SelfTriggered::new(table.clone(), rule)),
            Box::new(Periodic::new(&d, 4).unwrap()),
        ];
        assert_eq!(policies[0].m_max(), 12);
        assert_eq!(policies[0].name(), "self-triggered");
        for xi in sample_xis() {
            assert_eq!(policies[0].decide(&input(xi)), table.decide(&xi, rule));
            assert_eq!(policies[1].decide(&input(xi)).m, 4);
        }
        for p in &mut policies {
            p.reset();
        }
    }
}

#[test]
fn rule_text_round_trips() {
    assert_eq!(Rule::default(), Rule::First);
    for rule in [Rule::First, Rule::Literal] {
        assert_eq!(rule.to_string().parse::<Rule>().unwrap(), rule);
    }
    assert_eq!("first".parse::<Rule>().unwrap(), Rule::First);
    assert_eq!("literal".parse::<Rule>().unwrap(), Rule::Literal);
    assert!("eq27".parse::<Rule>().is_err());
}

#[test]
fn reference_text_round_trips() {
    for r in [
        Reference::ClosedLoop,
        Reference::Exp { lambda: 3.0 },
        Reference::Exp {
            lambda: 0.7060787842833787,
        },
    ] {
        assert_eq!(r.to_string().parse::<Reference>().unwrap(), r);
    }
    assert_eq!("cl".parse::<Reference>().unwrap(), Reference::ClosedLoop);
    assert_eq!("exp:2.5".parse::<Reference>().unwrap(), Reference::Exp { lambda: 2.5 });
    assert_eq!(
        "exp".parse::<Reference>().unwrap_err(),
        ParseReferenceError::MissingLambda
    );
    assert!(matches!(
        "exp:fast".parse::<Reference>(),
        Err(ParseReferenceError::BadLambda(_))
    ));
    assert!(matches!(
        "pid".parse::<Reference>(),
        Err(ParseReferenceError::Unknown(_))
    ));
    assert_eq!(Reference::Exp { lambda: 1.0 }.name(), "exp");
    assert_eq!(Reference::ClosedLoop.name(), "cl");
    assert_eq!(Reference::Exp { lambda: 1.0 }.lambda(), Some(1.0));
    assert_eq!(Reference::ClosedLoop.lambda(), None);

    let kind: ReferenceKind = "exp".parse().unwrap();
    assert_eq!(kind.to_string(), "exp");
    assert_eq!(kind.with_lambda(4.0), Reference::Exp { lambda: 4.0 });
    assert_eq!(
        "cl".parse::<ReferenceKind>().unwrap().with_lambda(4.0),
        Reference::ClosedLoop
    );
    assert_eq!(Reference::Exp { lambda: 4.0 }.kind(), ReferenceKind::Exp);
}
