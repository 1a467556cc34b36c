//! The baselines a network engineer would build, and `bench link`'s
//! verdict: a periodic controller that commands a horizon longer than its
//! hold survives command delays that refuse every 1-tick command (in
//! process, with the modelled latency); `bench link` flies it through the
//! shaped namespaces and judges every flight flies or fails (root and
//! iproute2; skipped loudly otherwise).
#![cfg(feature = "link")]

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;

const NEEDS_NETNS: &[&str] = &[
    "bench_link_flies_a_delay_tolerant_periodic_and_judges_every_flight",
    "bench_link_vehicles_ramps_until_a_flight_fails_and_judges_each_vehicle",
];

#[test]
fn no_network_baseline_test_is_skipped() {
    let skipped: Vec<(&str, String)> = cannot_netns()
        .map(|why| NEEDS_NETNS.iter().map(|t| (*t, why.clone())).collect())
        .unwrap_or_default();
    no_test_is_skipped(&skipped);
}

fn sim(dir: &Path, extra: &[&str]) -> Value {
    let d = dir.to_str().unwrap();
    let mut args = vec!["sim", "--out", d, "--policy", "periodic", "--duration", "4"];
    args.extend_from_slice(extra);
    ok(&selftrig(&args));
    read_json(&dir.join("summary.json"))
}

#[test]
fn a_longer_horizon_survives_a_delay_that_refuses_every_one_tick_command() {
    let [a, b, c, d] = [(); 4].map(|_| tempfile::tempdir().unwrap());
    // Without delay the horizon past the hold is never played: the same flight, bit for bit.
    sim(a.path(), &[]);
    sim(b.path(), &["--horizon", "5"]);
    let traj = |p: &tempfile::TempDir| std::fs::read(p.path().join("trajectory.csv")).unwrap();
    assert_eq!(
        traj(&a),
        traj(&b),
        "a horizon beyond the next sample changed a delay-free flight"
    );
    // 2.5 ms of command delay: a 1-tick command has ended when it arrives
    // and is refused; a 5-tick one still has ticks to play.
    let one = sim(c.path(), &["--command-latency-us", "2500"]);
    let five = sim(d.path(), &["--command-latency-us", "2500", "--horizon", "5"]);
    // (sim is deterministic: these are properties of the two rules, not of a machine)
    let rms = |s: &Value| s["all"]["pos_rms_m"].as_f64().unwrap();
    assert_eq!(
        one["bounded"], false,
        "1-tick commands 2.5 ms late all fall to the failsafe: {}",
        one["all"]
    );
    assert_eq!(five["bounded"], true, "{}", five["all"]);
    assert!(rms(&five) * 5.0 < rms(&one), "{} vs {}", five["all"], one["all"]);
}

#[test]
fn bad_policy_specs_and_ranges_are_refused_in_one_line() {
    for (args, says) in [
        (&["--policies", "periodic:x"][..], "not a whole number"),
        (&["--policies", "adaptive:tol=3"], "give a unit"),
        (&["--policies", "often"], "unknown policy `often`"),
        (&["--policies", "self-triggered:interval=4"], "only periodic"),
        (&["--policies", "periodic:1:horizon=100000"], "--horizon 100000"),
        (&["--min-rate", "--rate-range", "8mbit,32kbit"], "lowest first"),
        (&["--min-rate", "--seeds", "0"], "--seeds 0"),
        (&["--min-rate", "--bisect-steps", "99"], "--bisect-steps 99"),
        (&["--vehicles", "--min-rate"], "two benches"),
        (&["--vehicles", "unlimited"], "finite rate"),
        (&["--vehicles", "--max-vehicles", "0"], "--max-vehicles 0"),
        (&["--vehicles", "--max-vehicles", "100000"], "--max-vehicles 100000"),
        (&["--loops", "3"], "--vehicles ramps"),
    ] {
        let mut all = vec!["bench", "link"];
        all.extend_from_slice(args);
        let out = selftrig(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        assert_one_line_error(&out, says);
    }
}

#[test]
fn bench_link_flies_a_delay_tolerant_periodic_and_judges_every_flight() {
    if skipped(NEEDS_NETNS[0], cannot_netns()) {
        return;
    }
    let _turn = wall_clock_turn();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let out = link_launcher(&[
        "bench",
        "link",
        "--out",
        d,
        "--rates",
        "1mbit",
        "--policies",
        "periodic:1:horizon=10",
        "--no-equal-rate",
        "--duration",
        "3",
    ])
    .wait(DEFAULT_LIMIT);
    let stdout = ok(&out);
    assert!(stdout.contains("unlimited added"), "{stdout}");
    let rows = read_json(&dir.path().join("link-bench.json"));
    let rows = rows.as_array().unwrap();
    // The unlimited link flies first: every verdict compares with it.
    let rates: Vec<&str> = rows.iter().map(|r| r["rate"].as_str().unwrap()).collect();
    assert_eq!(rates, ["unlimited", "1mbit"]);
    for r in rows {
        assert_eq!(r["policy"], "periodic-1-h10", "{r}");
        assert!(r["error"].is_null(), "{r}");
        assert!(r["samples"].as_u64().unwrap() > 0, "{r}");
    }
    assert!(rows[0]["util_to_ground"].is_null());
    for key in ["util_to_ground", "util_to_vehicle"] {
        let u = rows[1][key].as_f64().unwrap();
        // The veth counts what the bucket let through: at most the rate,
        // plus the one-frame bucket over a 3 s flight.
        assert!(u > 0.0 && u < 1.1, "{key} {u}");
    }
    // The verdict follows from its two criteria, against the unlimited flight.
    let (reference, row) = (&rows[0], &rows[1]);
    let flies = row["failsafe_s"].as_f64().unwrap() < 0.1
        && row["perturbed_pos_rms_mm"].as_f64().unwrap() <= 2.0 * reference["perturbed_pos_rms_mm"].as_f64().unwrap();
    let verdict = &row["verdict"];
    assert_eq!(verdict["verdict"] == "flies", flies, "{row}");
    if !flies {
        assert!(!verdict["why"].as_str().unwrap().is_empty(), "{row}");
    }
    let csv = std::fs::read_to_string(dir.path().join("link-bench.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(dir.path().join("link-bench.png").exists());
}

/// `--vehicles`: N vehicles share one link, N doubling; each N is flown on
/// the unlimited link too and judged vehicle by vehicle against it. At
/// 500 kbit/s (62.5 kB/s each way) periodic every tick cannot fly 4 (one
/// vehicle sends about 105 kB/s up), so the ramp must stop, and say why.
#[test]
fn bench_link_vehicles_ramps_until_a_flight_fails_and_judges_each_vehicle() {
    if skipped(NEEDS_NETNS[1], cannot_netns()) {
        return;
    }
    let _turn = wall_clock_turn();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let out = link_launcher(&[
        "bench",
        "link",
        "--out",
        d,
        "--vehicles",
        "500kbit",
        "--max-vehicles",
        "4",
        "--policies",
        "periodic:1",
        "--no-equal-rate",
        "--duration",
        "3",
    ])
    .wait(DEFAULT_LIMIT);
    let stdout = ok(&out);
    let counts = read_json(&dir.path().join("vehicles.json"));
    let c = &counts.as_array().unwrap()[0];
    assert_eq!(c["policy"], "periodic-1", "{c}");
    let tried = c["tried"].as_array().unwrap();
    let n = c["vehicles"].as_u64().unwrap();
    assert!(
        n < 4,
        "periodic every tick cannot put 4 vehicles through 500 kbit/s: {c}"
    );
    // The ramp went on while flights flew and stopped at one that failed.
    let last = tried.last().unwrap();
    assert_eq!(last[1]["verdict"], "fails", "{c}");
    assert!(last[1]["why"].as_str().unwrap().contains("vehicle "), "{c}");
    for t in tried {
        let flew = t[1]["verdict"] == "flies";
        assert_eq!(flew, t[0].as_u64().unwrap() <= n, "{c}");
    }
    // Each N flew twice, the unlimited link first, with N vehicles' traffic.
    let rows = read_json(&dir.path().join("link-bench.json"));
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2 * tried.len(), "{rows:?}");
    for pair in rows.chunks(2) {
        assert_eq!(pair[0]["rate"], "unlimited");
        assert_eq!(pair[1]["rate"], "500kbit");
        assert_eq!(pair[0]["vehicles"], pair[1]["vehicles"]);
    }
    let two = rows.iter().find(|r| r["vehicles"] == 2 && r["rate"] == "unlimited");
    let one = rows.iter().find(|r| r["vehicles"] == 1 && r["rate"] == "unlimited");
    if let (Some(two), Some(one)) = (two, one) {
        assert!(
            two["samples"].as_u64() > one["samples"].as_u64(),
            "two vehicles sample twice"
        );
    }
    assert!(stdout.contains("vehicles that fly at 500kbit"), "{stdout}");
}
