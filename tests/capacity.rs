//! `selftrig bench capacity` on a CI-sized ramp: real graphs of 1 and 2
//! loops per policy, judged by the printed criterion; the JSON and the plot
//! say the same as the steps.

mod common;

use common::*;
use serde_json::Value;

#[test]
fn capacity_is_the_largest_ramp_step_that_held_and_its_ratio_is_to_periodic() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cap");
    let text = ok(&selftrig(&[
        "bench",
        "capacity",
        "--policy",
        "adaptive",
        "--max-loops",
        "2",
        "--step-s",
        "1",
        "--probe-s",
        "0.2",
        "--refine",
        "0",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]));
    let r: Value = serde_json::from_str(&text).expect("--json prints the result");
    assert_eq!(r, read_json(&out.join("capacity.json")));
    for f in ["capacity.png", "capacity.svg"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    assert!(r["criterion"].as_str().unwrap().contains("e2e p99"));
    let policies = r["policies"].as_array().unwrap();
    let names: Vec<&str> = policies.iter().map(|p| p["policy"].as_str().unwrap()).collect();
    assert_eq!(names, ["periodic-1", "adaptive"], "periodic first: the baseline");
    let periodic = policies[0]["capacity"].as_u64().unwrap();
    for p in policies {
        let steps = p["steps"].as_array().unwrap();
        assert!(!steps.is_empty());
        // The ramp doubles while steps hold and stops at the first that breaks.
        let mut expect = 1;
        let mut capacity = 0;
        for s in steps {
            assert_eq!(s["loops"].as_u64().unwrap(), expect, "{p}");
            let held = s["held"].as_bool().unwrap();
            let broke = s["broke"].as_array().unwrap();
            assert_eq!(
                held,
                broke.is_empty(),
                "a step holds exactly when it broke nothing: {s}"
            );
            assert!((1..=3).contains(&s["attempts"].as_u64().unwrap()));
            if !held {
                break;
            }
            assert!(s["samples"].as_u64().unwrap() > 0, "{s}");
            assert!(
                s["e2e_p99_us"].as_f64().unwrap() < 2000.0,
                "held with e2e p99 over a tick: {s}"
            );
            capacity = expect;
            expect *= 2;
        }
        assert_eq!(p["capacity"].as_u64().unwrap(), capacity, "{p}");
        match p["ratio_to_periodic"].as_f64() {
            Some(x) => assert!((x - capacity as f64 / periodic as f64).abs() < 1e-12),
            None => assert_eq!(periodic, 0),
        }
    }
}
