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
        "--ramps",
        "2",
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
    assert_eq!(r["ramps"].as_u64(), Some(2));
    let median = |caps: &[u64]| {
        let mut v = caps.to_vec();
        v.sort_unstable();
        v[(v.len() - 1) / 2]
    };
    let periodic = policies[0]["capacity"].as_u64().unwrap();
    let periodic_ramps: Vec<u64> = policies[0]["ramp_capacities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    // One periodic loop on a 2-core machine is far below any capacity: a
    // bench whose every step fails measures nothing, unless the machine
    // itself stalled through every attempt at one loop (its own wake-ups
    // more than half a tick late, counted by the watch probes), which the
    // step records and the bench reports as such.
    let machine_stalled_at_one = policies[0]["steps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|st| st["loops"] == 1)
        .all(|st| st["machine"]["stalls"].as_u64().unwrap() > 0);
    assert!(
        periodic >= 1 || machine_stalled_at_one,
        "periodic held no loop on a machine that did not stall: {}",
        policies[0]
    );
    for p in policies {
        let steps = p["steps"].as_array().unwrap();
        assert!(!steps.is_empty());
        let caps: Vec<u64> = p["ramp_capacities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_u64().unwrap())
            .collect();
        assert_eq!(caps.len(), 2, "{p}");
        for (ramp, &ramp_cap) in caps.iter().enumerate() {
            // The ramp doubles while steps hold and stops at the first that breaks.
            let mut expect = 1;
            let mut capacity = 0;
            for s in steps.iter().filter(|s| s["ramp"].as_u64() == Some(ramp as u64)) {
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
                let samples = s["samples"].as_u64().unwrap();
                assert!(samples > 0, "{s}");
                assert!(
                    s["e2e_p99_us"].as_f64().unwrap() < 2000.0,
                    "held with e2e p99 over a tick: {s}"
                );
                // CPU over the flight, per sample, and the per-tick load
                // agree with the sample count.
                let per_sample = s["control_us_per_sample"].as_f64().unwrap();
                assert!(per_sample.is_finite() && per_sample > 0.0, "{s}");
                let load = &s["samples_per_tick"];
                let ticks = load["ticks"].as_u64().unwrap();
                assert_eq!(ticks, 500, "1 s of 2 ms ticks: {s}");
                assert_eq!(
                    (load["mean"].as_f64().unwrap() * ticks as f64).round() as u64,
                    samples,
                    "{s}"
                );
                let (p50, p99, max) = (
                    load["p50"].as_u64().unwrap(),
                    load["p99"].as_u64().unwrap(),
                    load["max"].as_u64().unwrap(),
                );
                assert!(p50 <= p99 && p99 <= max && max >= 1, "{s}");
                capacity = expect;
                expect *= 2;
            }
            assert_eq!(ramp_cap, capacity, "ramp {ramp}: {p}");
        }
        assert_eq!(p["capacity"].as_u64().unwrap(), median(&caps), "{p}");
        match p["ratio_to_periodic"].as_f64() {
            Some(x) => assert!((x - median(&caps) as f64 / periodic as f64).abs() < 1e-12),
            None => assert_eq!(periodic, 0),
        }
        for (ratio, (&c, &base)) in p["ramp_ratios"]
            .as_array()
            .unwrap()
            .iter()
            .zip(caps.iter().zip(&periodic_ramps))
        {
            match ratio.as_f64() {
                Some(x) => assert!((x - c as f64 / base as f64).abs() < 1e-12, "{p}"),
                None => assert_eq!(base, 0),
            }
        }
    }
    assert_eq!(
        r["cost_model"].as_array().unwrap().len(),
        3,
        "plant, sampler, controller"
    );
}
