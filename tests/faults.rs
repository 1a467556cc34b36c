//! Faults with real processes in real time: a killed node is restarted, the
//! actuator failsafe covers the gap, corrupt or late messages never reach the
//! actuators, and nothing is left behind.

mod common;

use common::*;
use serde_json::Value;

fn faulty_run(fault: &str, duration: &str) -> (tempfile::TempDir, Value) {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let s = run_graph(
        tmp.path(),
        &[
            "--clock",
            "wall",
            "--policy",
            "periodic",
            "--duration",
            duration,
            "--inject",
            fault,
        ],
    );
    (tmp, s)
}

fn injected_at(s: &Value) -> f64 {
    s["faults"][0]["injected_at_s"].as_f64().expect("fault recorded")
}

/// Failsafe spans that started after `t`.
fn failsafe_after(s: &Value, t: f64) -> Vec<(f64, Option<f64>)> {
    s["failsafe"]["spans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["start_s"].as_f64().unwrap(), f["end_s"].as_f64()))
        .filter(|(start, _)| *start >= t - 0.01)
        .collect()
}

fn assert_killed_node_recovers(node: &str) {
    let (_tmp, s) = faulty_run(&format!("kill:{node}@1.5s"), "4");
    assert_eq!(
        s["restarts"][node].as_u64(),
        Some(1),
        "{node} restarted once: {}",
        s["restart_log"]
    );
    let t = injected_at(&s);
    let detected = s["faults"][0]["detected_at_s"].as_f64().expect("kill detected");
    assert!(detected >= t);
    // The actuators went to the failsafe within the grace time of the last
    // horizon (plus one 2 ms tick), and came back to normal control.
    let spans = failsafe_after(&s, t);
    assert!(
        !spans.is_empty(),
        "failsafe never engaged after the kill: {}",
        s["failsafe"]
    );
    let grace = 0.02;
    let (start, end) = spans[0];
    assert!(
        start - t < grace + 0.03,
        "failsafe engaged {:.3} s after the kill",
        start - t
    );
    assert!(
        end.is_some(),
        "failsafe never released: the restarted {node} did not resume control"
    );
    assert!(
        s["bounded"].as_bool().unwrap(),
        "tracking error not bounded: {}",
        s["all"]
    );
    assert!(s["all"]["pos_max_m"].as_f64().unwrap() < 0.5);
    assert!(
        s["samples"].as_u64().unwrap() > 500,
        "control resumed after the restart"
    );
}

#[test]
fn controller_killed_mid_run_is_restarted_and_failsafe_covers_the_gap() {
    assert_killed_node_recovers("controller");
}

#[test]
fn sampler_killed_mid_run_is_restarted_and_failsafe_covers_the_gap() {
    assert_killed_node_recovers("sampler");
}

#[test]
fn nan_sample_is_caught_and_never_reaches_the_actuators() {
    let (tmp, s) = faulty_run("nan:sample@1s", "2");
    assert_eq!(
        s["integrity"]["sample"]["non_finite"].as_u64(),
        Some(1),
        "{}",
        s["integrity"]
    );
    assert_eq!(s["faults"][0]["detected_by"], "non_finite_sample");
    assert_eq!(s["integrity"]["command"]["non_finite"].as_u64(), Some(0));
    assert!(s["bounded"].as_bool().unwrap());
    let traj = std::fs::read_to_string(tmp.path().join("trajectory.csv")).unwrap();
    for line in traj.lines().skip(1) {
        let forces: Vec<f64> = line.split(',').skip(14).take(6).map(|v| v.parse().unwrap()).collect();
        assert!(forces.iter().all(|f| f.is_finite()), "non-finite force applied: {line}");
    }
}

#[test]
fn stalled_controller_is_caught_by_the_failsafe() {
    let (_tmp, s) = faulty_run("stall:controller:50ms@1s", "2.5");
    let t = injected_at(&s);
    assert!(
        s["faults"][0]["detected_at_s"].as_f64().is_some(),
        "stall not detected: {}",
        s["faults"]
    );
    let spans = failsafe_after(&s, t);
    assert!(
        !spans.is_empty(),
        "a 50 ms stall exceeds the 20 ms grace: failsafe expected"
    );
    assert!(
        spans[0].1.is_some(),
        "failsafe released once the controller answered again"
    );
    assert!(s["bounded"].as_bool().unwrap());
    assert_eq!(
        s["restarts"]["controller"].as_u64(),
        None,
        "a 50 ms stall is not a hang"
    );
}

#[test]
fn dropped_command_is_counted_as_a_gap() {
    let (_tmp, s) = faulty_run("drop:command@1s", "2");
    assert_eq!(
        s["integrity"]["command"]["gaps"].as_u64(),
        Some(1),
        "{}",
        s["integrity"]
    );
    assert!(s["faults"][0]["detected_by"].is_string(), "{}", s["faults"]);
    assert!(s["bounded"].as_bool().unwrap());
}

#[test]
fn plant_death_ends_the_run_and_keeps_it_incomplete() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().to_str().unwrap();
    let out = selftrig(&[
        "run",
        "--clock",
        "wall",
        "--policy",
        "periodic",
        "--duration",
        "3",
        "--inject",
        "kill:plant@1s",
        "--out",
        d,
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("plant"), "{err}");
    assert!(!tmp.path().join("summary.json").exists());
    assert!(tmp.path().join("INCOMPLETE.json").exists());
    assert_no_leftovers(tmp.path());
}
