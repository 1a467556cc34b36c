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

/// After a one-off fault the vehicle tracks again: over the last 0.5 s of
/// the run its worst position error is at most a clean run's (the same
/// scenario and policy in sim clock, over the same window) plus what the
/// fault may still leave: one failsafe grace (20 ms) of flying off at the
/// reference's top speed on the paper helix (2.4 m/s), 48 mm, which the
/// closed loop (real part of its poles -2.5 1/s) has long been removing.
/// Where the machine stalled the plant or the loop (counted), the vehicle
/// was without control for longer than the fault and only boundedness holds.
fn assert_tracks_at_the_end(dir: &std::path::Path, s: &Value) {
    let end = s["duration_s"].as_f64().unwrap();
    let n = |v: &Value| v.as_u64().unwrap_or(0);
    let stalled = n(&s["deadline_misses"]["plant"]) > 0 || n(&s["integrity"]["command"]["stale"]) > 0;
    let got = pos_max_between(dir, end - 0.5, end);
    if stalled {
        eprintln!("the machine stalled the loop: {got} m at the end, only bounded");
        return;
    }
    let clean = tempfile::tempdir().unwrap();
    ok(&selftrig(&[
        "sim",
        "--policy",
        "periodic",
        "--duration",
        &end.to_string(),
        "--out",
        clean.path().to_str().unwrap(),
    ]));
    let want = pos_max_between(clean.path(), end - 0.5, end) + 0.02 * 2.4;
    assert!(
        got <= want,
        "worst position error {got} m in the last 0.5 s, bound {want} m"
    );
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
    // The actuators went to the failsafe once the last command's horizon
    // and the grace ran out, and came back to normal control. The last
    // command before the kill covers at most M_max ticks (periodic: 1) from
    // its tick, the plant holds it for the grace past that, and then engages
    // the failsafe at its next tick; plus a stated margin for a loaded
    // machine's scheduling of the plant (its own deadline misses are counted).
    let spans = failsafe_after(&s, t);
    assert!(
        !spans.is_empty(),
        "failsafe never engaged after the kill: {}",
        s["failsafe"]
    );
    let (tick, m_max, grace) = (0.002, 1.0, 0.02);
    const SCHEDULING_MARGIN_S: f64 = 0.02;
    let bound = m_max * tick + grace + tick + SCHEDULING_MARGIN_S;
    let (start, end) = spans[0];
    assert!(
        start - t < bound,
        "failsafe engaged {:.3} s after the kill (bound {bound:.3} s)",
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
    // Control resumed: the new generation's own messages, not the run's
    // total (the 1.5 s before the kill alone give ~750 samples). Periodic
    // 2 ms answers every tick from the release of the failsafe to the end;
    // at least every other one must have crossed (the rest leaves room for
    // a loaded machine's deadline misses, each counted in the summary).
    let ended = s["ended_generations"].as_array().unwrap();
    let stream = if node == "controller" { "command" } else { "sample" };
    let total = s["integrity"][stream]["accepted"].as_u64().unwrap();
    let old_gen = ended.first().map_or(0, |g| g["totals"][stream].as_u64().unwrap_or(0));
    let new_gen = total.saturating_sub(old_gen);
    let released = end.expect("failsafe released");
    let ticks_after = ((5.0 - released) / tick).max(0.0);
    assert!(
        new_gen as f64 >= 0.5 * ticks_after,
        "{node}'s new generation: {new_gen} {stream}s accepted over {ticks_after:.0} ticks after the release ({total} in all, {old_gen} before the kill)"
    );
    // Control really resumed: the error the gap caused decays again.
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
        // Bounds from the scenario: the failsafe holds attitude and the
        // weight, not position, so over a gap of g seconds the vehicle
        // keeps the velocity it had while the reference moves on; on the
        // paper helix (2.4 m/s at most) a gap of up to 0.2 s (kill,
        // detection, backoff, restart, handshake) leaves at most ~0.5 m.
        // After recovery the closed loop (poles at -2.5 1/s, docs/design.md)
        // removes the error as e^(-2.5 t): 2.5 s after the release at
        // most e^(-6) of it is left, far below 0.5x; 0.1 m in absolute
        // terms is 20x the steady error of a 2 ms loop.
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
    assert_eq!(ended.len(), 1, "{ended:?}");
    assert!(ended[0]["cpu_s"].as_f64().unwrap() > 0.0, "{ended:?}");
    let published = s["messages"][stream].as_u64().unwrap();
    let received = if node == "controller" {
        // Answers to refused samples carry no forces: taken, not applied.
        let c = &s["integrity"]["command"];
        c["accepted"].as_u64().unwrap() + c["read_only"].as_u64().unwrap()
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
    assert_tracks_at_the_end(tmp.path(), &s);
}

#[test]
fn stalled_controller_is_caught_by_the_failsafe() {
    let (tmp, s) = faulty_run("stall:controller:50ms@1s", "2.5");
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
    assert_tracks_at_the_end(tmp.path(), &s);
}

#[test]
fn dropped_command_is_counted_as_a_gap() {
    let (tmp, s) = faulty_run("drop:command@1s", "2");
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
    assert_tracks_at_the_end(tmp.path(), &s);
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
    assert_one_line_error(&out, "plant");
    assert!(!tmp.path().join("summary.json").exists());
    assert!(tmp.path().join("INCOMPLETE.json").exists());
    assert_no_leftovers(tmp.path());
}

/// The shortest hang timeout a scenario may set (four 250 ms heartbeats).
const QUICK_HANG_S: f64 = 1.0;

/// A hover with a short hang timeout, so that a hang is quick to test (the
/// failsafe holds attitude, not position: a hover stays near its point).
fn quick_hang_scenario(dir: &std::path::Path) -> std::path::PathBuf {
    let out = selftrig(&["scenario", "show", "gusty-hover"]);
    ok(&out);
    let mut toml = String::from_utf8(out.stdout).unwrap();
    toml.push_str(&format!("\n[graph]\nhang_timeout_s = {QUICK_HANG_S}\n"));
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
            "4",
            "--inject",
            "stall:controller:2500ms@1s",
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
    // Judged hung once no line arrived for the timeout: its last heartbeat
    // was at most one period (0.25 s) before the stall began, and the
    // supervisor looks every 20 ms; 0.25 s more is the stated margin.
    let within = QUICK_HANG_S + 0.25 + 0.02 + 0.25;
    assert!(
        d >= t && d <= t + within,
        "detected {:.3} s after the stall, bound {within} s: {f}",
        d - t
    );
    // Only the stalled controller was judged hung (not the sampler waiting
    // on it, nor the plant).
    assert_eq!(s["restart_log"].as_array().unwrap().len(), 1, "{}", s["restart_log"]);
    assert!(s["failsafe"]["engagements"].as_u64().unwrap() >= 1);
    assert!(s["bounded"].as_bool().unwrap());
}
