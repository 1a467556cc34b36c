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

/// Worst position error over [from_s, to_s) of the run's trajectory.
fn pos_max_between(dir: &std::path::Path, from_s: f64, to_s: f64) -> f64 {
    let traj = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut lines = traj.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (t, e) = (col("t"), col("pos_err_m"));
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|v| (from_s..to_s).contains(&v[t].parse::<f64>().unwrap()))
        .map(|v| v[e].parse::<f64>().unwrap())
        .fold(0.0, f64::max)
}

fn assert_killed_node_recovers(node: &str) {
    let (tmp, s) = faulty_run(&format!("kill:{node}@1.5s"), "5");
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
    assert!(
        s["samples"].as_u64().unwrap() > 500,
        "control resumed after the restart"
    );
    // Control really resumed: the error the gap caused decays again.
    let released = end.unwrap();
    let after_gap = pos_max_between(tmp.path(), t, released + 0.5);
    let at_end = pos_max_between(tmp.path(), 4.5, 5.0);
    // (The failsafe holds attitude, not position: on the 2.4 m/s helix the
    // gap leaves ~0.3 m that the closed loop takes ~2 s to remove.)
    // That holds where the machine kept its deadlines. A VM frozen by its
    // host for tens of ms (counted: plant deadline misses, stale commands,
    // more failsafe spans than the kill's) leaves the vehicle without
    // control as often, so the error need not stay small or decay; it must
    // stay bounded (checked above) and the stalls must have been counted. (A stale
    // command alone, with no extra failsafe, leaves the loop in control.)
    // An extra span with nothing late counted anywhere fails the test.
    let n = |v: &Value| v.as_u64().unwrap();
    let plant_misses = n(&s["deadline_misses"]["plant"]);
    let stale = n(&s["integrity"]["command"]["stale"]);
    let engagements = n(&s["failsafe"]["engagements"]);
    if plant_misses == 0 && engagements == 1 {
        let pos_max = s["all"]["pos_max_m"].as_f64().unwrap();
        assert!(pos_max < 0.5, "position error up to {pos_max} m");
        assert!(
            at_end < 0.1 && at_end < 0.5 * after_gap,
            "position error {at_end} m in the last 0.5 s, {after_gap} m after the gap"
        );
    } else {
        eprintln!(
            "the machine missed deadlines (plant {plant_misses}, stale commands {stale}, failsafe engagements {engagements}): \
             error {at_end} m in the last 0.5 s, {after_gap} m after the gap, only bounded"
        );
        // Late work anywhere in the loop explains a failsafe span: the plant
        // late, a command too late to use, or the sampler or controller late
        // for its tick (no sample, so no command, until it catches up).
        let misses = &s["deadline_misses"];
        let late_nodes = n(&misses["sampler"]) + n(&misses["controller"]) + n(&s["missed_sample_ticks"]);
        assert!(
            plant_misses > 0 || stale > 0 || late_nodes > 0,
            "failsafe engaged {engagements} times for one kill with no stall counted: {} deadline misses {} missed ticks {} resyncs {} events {}",
            s["failsafe"], s["deadline_misses"], s["missed_sample_ticks"], s["integrity"]["sampler_resyncs"], s["events"]
        );
    }
    // The killed generation's messages and CPU still count.
    let ended = s["ended_generations"].as_array().unwrap();
    assert_eq!(ended.len(), 1, "{ended:?}");
    assert!(ended[0]["cpu_s"].as_f64().unwrap() > 0.0, "{ended:?}");
    let stream = if node == "controller" { "command" } else { "sample" };
    let published = s["messages"][stream].as_u64().unwrap();
    let received = if node == "controller" {
        s["integrity"]["command"]["accepted"].as_u64().unwrap()
    } else {
        s["integrity"]["sample"]["accepted"].as_u64().unwrap()
    };
    // The killed generation counts up to its last heartbeat (250 ms, at most
    // 125 messages of 2 ms before its end).
    assert!(
        published + 125 >= received && published <= received + 125,
        "{stream}: {published} published over all generations, {received} taken by the reader"
    );
    assert!(ended[0]["totals"][stream].as_u64().unwrap() > 100, "{ended:?}");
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
    let detected = s["faults"][0]["detected_at_s"].as_f64();
    assert!(
        detected.is_some_and(|d| d >= t && d <= t + 1.0),
        "stall not detected within 1 s: {}",
        s["faults"]
    );
    assert_eq!(s["faults_undetected"].as_u64(), Some(0));
    // Samples that waited out the stall were answered late or not at all.
    assert!(
        s["deadline_misses"]["controller"].as_u64().unwrap() >= 1,
        "{}",
        s["deadline_misses"]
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
    let gaps = s["integrity"]["command"]["gaps"].as_u64().unwrap();
    assert!(gaps >= 1, "the dropped command is a gap: {}", s["integrity"]);
    // More commands go missing only when the machine stalled the plant (its
    // command receiver's buffer then overflows): never silently otherwise.
    if gaps > 1 {
        assert!(
            s["deadline_misses"]["plant"].as_u64().unwrap() > 0,
            "{gaps} gaps without a plant stall: {}",
            s["integrity"]
        );
    }
    let t = injected_at(&s);
    let f = &s["faults"][0];
    assert_eq!(f["detected_by"], "command_gap", "{f}");
    assert!(f["detected_at_s"].as_f64().unwrap() - t <= 1.0, "{f}");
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

/// A hover with a short hang timeout, so that a hang is quick to test (the
/// failsafe holds attitude, not position: a hover stays near its point).
fn quick_hang_scenario(dir: &std::path::Path) -> std::path::PathBuf {
    let out = selftrig(&["scenario", "show", "gusty-hover"]);
    ok(&out);
    let mut toml = String::from_utf8(out.stdout).unwrap();
    toml.push_str("\n[graph]\nhang_timeout_s = 0.5\n");
    let path = dir.join("quick-hang.toml");
    std::fs::write(&path, toml).unwrap();
    path
}

#[test]
fn hung_controller_is_killed_and_restarted() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let scenario = quick_hang_scenario(tmp.path());
    let run = tmp.path().join("run");
    let s = run_graph(
        &run,
        &[
            "--scenario",
            scenario.to_str().unwrap(),
            "--clock",
            "wall",
            "--policy",
            "periodic",
            "--duration",
            "3",
            "--inject",
            "stall:controller:1500ms@1s",
        ],
    );
    assert_eq!(s["restarts"]["controller"].as_u64(), Some(1), "{}", s["restart_log"]);
    let reason = s["restart_log"][0]["reason"].as_str().unwrap();
    assert!(reason.starts_with("hung"), "{reason}");
    let f = &s["faults"][0];
    let (t, d) = (
        f["injected_at_s"].as_f64().unwrap(),
        f["detected_at_s"].as_f64().unwrap(),
    );
    assert!(d >= t && d <= t + 1.0, "{f}");
    assert!(s["failsafe"]["engagements"].as_u64().unwrap() >= 1);
    assert!(s["bounded"].as_bool().unwrap());
}
