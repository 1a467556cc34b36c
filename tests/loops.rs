//! Many loops in one graph (`--loops N`): the three processes serve N
//! independent vehicles; each loop is exactly what it would be alone, real
//! time completes with per-loop records, a killed controller takes all its
//! loops down and every one recovers, and nothing is left behind.

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;

fn n(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// A real-time graph run of `extra`, taking its turn.
fn wall_run(dir: &Path, extra: &[&str]) -> Value {
    let _turn = wall_clock_turn();
    let mut args = vec!["--clock", "wall", "--no-probe"];
    args.extend_from_slice(extra);
    run_graph(dir, &args)
}

/// Every loop's own summary, in order.
fn loop_summaries(dir: &Path, loops: usize) -> Vec<Value> {
    (0..loops)
        .map(|i| read_json(&dir.join(format!("loop{i}/summary.json"))))
        .collect()
}

#[test]
fn four_loops_in_sim_clock_are_byte_identical_to_four_single_loop_sims() {
    let tmp = tempfile::tempdir().unwrap();
    let graph = tmp.path().join("graph");
    let common = [
        "--clock",
        "sim",
        "--scenario",
        "gusty-hover",
        "--policy",
        "adaptive",
        "--duration",
        "3",
        "--loops",
        "4",
        "--loops-seed",
        "3",
    ];
    let s = run_graph(&graph, &common);
    let loops = loop_summaries(&graph, 4);
    let mut scenarios = Vec::new();
    for (i, one) in loops.iter().enumerate() {
        let dir = graph.join(format!("loop{i}"));
        let scenario = dir.join("scenario.toml");
        scenarios.push(std::fs::read_to_string(&scenario).unwrap());
        let alone = tmp.path().join(format!("alone{i}"));
        ok(&selftrig(&[
            "sim",
            "--scenario",
            scenario.to_str().unwrap(),
            "--policy",
            "adaptive",
            "--out",
            alone.to_str().unwrap(),
        ]));
        for f in ["trajectory.csv", "samples.csv"] {
            let a = std::fs::read(dir.join(f)).unwrap();
            let b = std::fs::read(alone.join(f)).unwrap();
            assert!(a == b, "loop {i}: {f} differs from the same scenario flown alone");
        }
        // Its own services, its own stream.
        assert!(
            one["service_prefix"].as_str().unwrap().ends_with(&format!("/loop{i}")),
            "{}",
            one["service_prefix"]
        );
        assert_eq!(n(&one["messages"]["sample"]), n(&one["samples"]));
    }
    // The seed gave each loop its own gusts.
    for (i, other) in scenarios.iter().enumerate().skip(1) {
        assert_ne!(&scenarios[0], other, "loop {i} flies loop 0's gusts");
    }
    // The run's summary is over all loops.
    let total: u64 = loops.iter().map(|l| n(&l["samples"])).sum();
    assert_eq!(n(&s["samples"]), total);
    assert_eq!(n(&s["messages"]["sample"]), total);
    assert_eq!(s["loops"].as_array().unwrap().len(), 4);
}

#[test]
fn eight_loops_in_wall_clock_complete_with_per_loop_summaries() {
    let tmp = tempfile::tempdir().unwrap();
    let s = wall_run(
        tmp.path(),
        &[
            "--policy",
            "adaptive",
            "--scenario",
            "gusty-hover",
            "--duration",
            "2",
            "--loops",
            "8",
        ],
    );
    let loops = loop_summaries(tmp.path(), 8);
    let figures = s["loops"].as_array().unwrap();
    assert_eq!(figures.len(), 8);
    let (mut total, mut refused) = (0, 0);
    for (i, l) in loops.iter().enumerate() {
        assert!(n(&l["samples"]) > 0, "loop {i} never sampled");
        assert!(l["bounded"].as_bool().unwrap(), "loop {i}: {}", l["all"]);
        // Every command of the loop is accounted for: taken, stale, a gap
        // or the answer to a refused sample.
        let c = &l["integrity"]["command"];
        assert_eq!(
            n(&c["accepted"]) + n(&c["stale"]) + n(&c["gaps"]) + n(&c["read_only"]),
            n(&l["messages"]["command"]),
            "loop {i}: {c}"
        );
        // Its ticks were each sampled or counted as missed.
        assert_eq!(n(&figures[i]["samples"]), n(&l["samples"]));
        total += n(&l["samples"]);
        // Samples the controller refused (too old on a loaded machine,
        // non-finite, outside the control law) or never got: published,
        // not acted on, each counted.
        let smp = &l["integrity"]["sample"];
        refused += n(&smp["stale"]) + n(&smp["non_finite"]) + n(&smp["gaps"]) + n(&l["integrity"]["control_refusals"]);
    }
    assert_eq!(n(&s["samples"]), total);
    assert_eq!(n(&s["messages"]["sample"]), total + refused);
    // One plant publishing a loop's registers only when its read is due
    // (or overdue): at least once a sample, never for every loop every
    // tick, since adaptive holds longer than a tick.
    let registers = n(&s["messages"]["registers_uncounted"]);
    assert!(registers >= total, "{registers} registers for {total} samples");
    assert!(registers < 8 * 1000, "{registers} registers: every loop every tick");
}

#[test]
fn killed_controller_with_four_loops_restarts_and_every_loop_recovers() {
    let tmp = tempfile::tempdir().unwrap();
    let s = wall_run(
        tmp.path(),
        &[
            "--policy",
            "periodic",
            "--duration",
            "4",
            "--loops",
            "4",
            "--inject",
            "kill:controller@1.5s",
        ],
    );
    assert_eq!(n(&s["restarts"]["controller"]), 1, "{}", s["restart_log"]);
    let t = s["faults"][0]["injected_at_s"].as_f64().unwrap();
    for (i, l) in loop_summaries(tmp.path(), 4).iter().enumerate() {
        // Each loop's failsafe covered its own gap and let go once the
        // restarted controller answered again.
        let spans: Vec<(f64, Option<f64>)> = l["failsafe"]["spans"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| (f["start_s"].as_f64().unwrap(), f["end_s"].as_f64()))
            .filter(|(start, _)| *start >= t - 0.01)
            .collect();
        assert!(
            !spans.is_empty(),
            "loop {i}: no failsafe after the kill: {}",
            l["failsafe"]
        );
        // A span that opened in the run's last 50 ms (more than the 20 ms
        // grace plus the 10 ms resync) may still be open when the plant's
        // last tick ends, however healthy the loop.
        let end_s = s["duration_s"].as_f64().unwrap();
        assert!(
            spans.iter().all(|s| s.1.is_some() || s.0 > end_s - 0.05),
            "loop {i}: failsafe never released: {spans:?}"
        );
        // (A failsafe span released after the kill is the restarted
        // controller's command reaching this loop's plant: control resumed.)
        assert!(l["bounded"].as_bool().unwrap(), "loop {i}: {}", l["all"]);
    }
}

/// `--spread`: among loops that share the controller, each gives up at most
/// that share of a hold to read on a tick few others read at. In sim clock
/// (deterministic) the 32 loops' first reads fall on 8 ticks, so calm loops
/// holding M_max read in 8 crowds; spread, the worst tick serves fewer of
/// them, for a bounded number of extra samples, and every loop still flies.
#[test]
fn spread_holds_read_on_fewer_loops_a_tick_for_a_bounded_cost_in_samples() {
    let tmp = tempfile::tempdir().unwrap();
    let flown = |name: &str, extra: &[&str]| {
        let dir = tmp.path().join(name);
        let mut args = vec![
            "--clock",
            "sim",
            "--scenario",
            "gusty-hover",
            "--policy",
            "self-triggered",
            "--duration",
            "3",
            "--loops",
            "32",
            "--loops-seed",
            "1",
            "--no-record",
        ];
        args.extend_from_slice(extra);
        let s = run_graph(&dir, &args);
        let load = read_json(&dir.join("controller.json"))["samples_per_tick"].clone();
        (s, load, dir)
    };
    let (alone, alone_load, _) = flown("as-decided", &[]);
    let (spread, spread_load, dir) = flown("spread", &["--spread", "0.2"]);
    assert_eq!(spread["label"], "self-triggered-spread0.2");
    let worst = |l: &Value| n(&l["max"]);
    assert!(
        worst(&spread_load) < worst(&alone_load),
        "spread: {spread_load}; as decided: {alone_load}"
    );
    // A hold shortened by at most a fifth: at most a quarter more samples
    // (the gusts' one-tick holds are never shortened).
    let (a, b) = (n(&alone["samples"]), n(&spread["samples"]));
    assert!(b * 4 <= a * 5, "{b} samples spread, {a} as decided");
    // The holds it gave: M_max or at most a fifth less, or short ones as decided.
    let m_max = 50;
    for (i, l) in loop_summaries(&dir, 32).iter().enumerate() {
        assert!(l["bounded"].as_bool().unwrap(), "loop {i}: {}", l["all"]);
        assert!(n(&l["max_interval_ticks"]) <= m_max, "loop {i}");
    }
}
