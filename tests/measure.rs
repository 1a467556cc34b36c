//! What a wall-clock graph run measures: summary.json carries latency
//! percentiles, message and byte counts, activations, CPU time and context
//! switches per process, filled from real measurements, and its counts agree
//! with samples.csv. No timing is asserted (the machine is noisy).

use serde_json::Value;
use std::path::Path;
use std::process::Command;

const EXE: &str = env!("CARGO_BIN_EXE_selftrig");

/// Every latency histogram of a wall-clock run, all meaningful there.
const LATENCIES: [&str; 7] = [
    "e2e",
    "controller_to_plant",
    "sampler_to_controller",
    "controller_to_sampler",
    "controller_compute",
    "sampler_wakeup_lateness",
    "plant_step_overrun",
];

fn wall_run(dir: &Path, policy: &str) -> Value {
    let out = Command::new(EXE)
        .args(["run", "--clock", "wall", "--policy", policy, "--duration", "3", "--out"])
        .arg(dir)
        .output()
        .expect("run selftrig");
    assert!(
        out.status.success(),
        "selftrig run --policy {policy} failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

fn u(s: &Value, path: &[&str]) -> u64 {
    let mut v = s;
    for k in path {
        v = &v[*k];
    }
    v.as_u64()
        .unwrap_or_else(|| panic!("summary.{} missing or not a count: {v}", path.join(".")))
}

fn f(s: &Value, path: &[&str]) -> f64 {
    let mut v = s;
    for k in path {
        v = &v[*k];
    }
    v.as_f64()
        .unwrap_or_else(|| panic!("summary.{} missing or not a number: {v}", path.join(".")))
}

fn check_percentiles(s: &Value, name: &str) {
    let p: Vec<u64> = ["p50", "p90", "p99", "p999", "max"]
        .iter()
        .map(|k| u(s, &["latency_ns", name, k]))
        .collect();
    assert!(p[0] > 0, "latency_ns.{name}.p50 is 0: {}", s["latency_ns"][name]);
    assert!(
        p.windows(2).all(|w| w[0] <= w[1]),
        "latency_ns.{name} percentiles not ordered: {p:?}"
    );
    assert!(
        u(s, &["latency_ns", name, "count"]) > 0,
        "latency_ns.{name} has no values"
    );
}

fn check_summary(dir: &Path, s: &Value, policy: &str) {
    for name in LATENCIES {
        check_percentiles(s, name);
    }
    // The scheduler's decision time joins the node reports later; when it
    // is there it must be as complete as the rest.
    if s["latency_ns"].get("scheduler_decision").is_some() {
        check_percentiles(s, "scheduler_decision");
    }
    let (sample, command, schedule) = (
        u(s, &["messages", "sample"]),
        u(s, &["messages", "command"]),
        u(s, &["messages", "schedule"]),
    );
    assert_eq!(
        u(s, &["messages", "total"]),
        sample + command + schedule,
        "{policy}: messages.total"
    );
    assert!(u(s, &["bytes", "total"]) > 0, "{policy}: no bytes counted");
    assert_eq!(
        u(s, &["bytes", "total"]),
        u(s, &["bytes", "sample"]) + u(s, &["bytes", "command"]) + u(s, &["bytes", "schedule"]),
        "{policy}: bytes.total"
    );
    for node in ["plant", "sampler", "controller"] {
        assert!(f(s, &["cpu_s", node]) > 0.0, "{policy}: cpu_s.{node} is 0");
        assert!(
            u(s, &["context_switches", node, "voluntary"]) > 0,
            "{policy}: {node} never slept"
        );
    }
    // The controller blocks for each sample (the sampler takes the next one
    // only after its schedule, at least a tick later): its switches grow with
    // the samples. Half of them leaves room for a sample already waiting
    // when a preempted controller comes back, and fails on counts that are
    // not per process, not per run, or not read at all.
    let samples = u(s, &["samples"]);
    let switches = u(s, &["context_switches", "controller", "voluntary"])
        + u(s, &["context_switches", "controller", "involuntary"]);
    assert!(
        2 * switches >= samples,
        "{policy}: controller made {switches} context switches for {samples} samples"
    );

    // Counts agree with the sample log: one row per controller activation.
    let csv = std::fs::read_to_string(dir.join("samples.csv")).expect("samples.csv");
    let rows = csv.lines().filter(|l| !l.trim().is_empty()).count() as u64 - 1;
    assert_eq!(rows, samples, "{policy}: samples.csv rows vs summary.samples");
    assert_eq!(sample, samples, "{policy}: messages.sample vs samples");
    assert_eq!(u(s, &["activations"]), samples, "{policy}: activations vs samples");
    assert_eq!(command, samples, "{policy}: one command per sample");
    assert_eq!(
        schedule, 0,
        "{policy}: one message per activation (the command names the next read)"
    );
    assert_eq!(
        u(s, &["latency_ns", "controller_compute", "count"]),
        samples,
        "{policy}: one compute time per activation"
    );
    assert_eq!(
        u(s, &["latency_ns", "sampler_to_controller", "count"]),
        samples,
        "{policy}: one hop per sample"
    );
    assert!(
        u(s, &["latency_ns", "e2e", "count"]) <= samples,
        "{policy}: more e2e values than samples"
    );
}

#[test]
fn wall_clock_runs_measure_everything_and_self_triggering_sends_less() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let st_dir = tmp.path().join("st");
    let pe_dir = tmp.path().join("periodic");
    // One after the other: two real-time graphs on two cores would measure
    // each other.
    let st = wall_run(&st_dir, "self-triggered");
    let pe = wall_run(&pe_dir, "periodic");
    assert_eq!(st["clock"], "wall");
    check_summary(&st_dir, &st, "self-triggered");
    check_summary(&pe_dir, &pe, "periodic");
    // Periodic 2 ms samples every tick, except ticks a late sampler wake-up
    // skipped (a real deadline miss, which the summary counts).
    assert_eq!(
        u(&pe, &["samples"]) + u(&pe, &["missed_sample_ticks"]),
        u(&pe, &["all", "ticks"]),
        "periodic: samples + missed ticks must cover every tick"
    );
    let (m_st, m_pe) = (u(&st, &["messages", "total"]), u(&pe, &["messages", "total"]));
    assert!(m_st < m_pe, "self-triggered sent {m_st} messages, periodic {m_pe}");
    // `selftrig run` wrote the report of the run it made.
    assert!(st_dir.join("report.txt").is_file());
    assert!(st_dir.join("plots/triggers.png").is_file());
}
