//! The machine probe before wall-clock runs: summary.json `machine` has the
//! documented fields in a sane order, the report sets the graph's wake-up
//! figures against it, and `--no-probe` leaves it out. Never asserts a time.

mod common;

use common::{no_test_is_skipped, ok, run_graph, selftrig, skip::skip, wall_clock_turn};
use serde_json::Value;

/// Why the plant's placement cannot be compared here: SCHED_FIFO refused
/// (not root, no CAP_SYS_NICE or RLIMIT_RTPRIO), so plant and probe would
/// both be unplaced and the comparison would pass on `null == null`.
fn cannot_place() -> Option<String> {
    // The probe thread gets the plant's priority the same way: ask once.
    let rc = std::thread::spawn(|| {
        // SAFETY: sched_setscheduler on this (short-lived) thread only.
        let p = libc::sched_param { sched_priority: 1 };
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) }
    })
    .join()
    .unwrap();
    (rc != 0).then(|| format!("SCHED_FIFO refused ({})", std::io::Error::last_os_error()))
}

#[test]
fn no_probe_test_is_skipped() {
    let skipped: Vec<(&str, String)> = cannot_place()
        .map(|why| {
            vec![(
                "wall_run_carries_the_machine_floor_and_the_report_compares_with_it",
                why,
            )]
        })
        .unwrap_or_default();
    no_test_is_skipped(&skipped);
}

/// The report's ratio pair `A/B` on row `row`, as numbers (`-` is None).
fn ratios(report: &str, row: &str) -> [Option<f64>; 2] {
    let line = report
        .lines()
        .find(|l| l.contains(row))
        .unwrap_or_else(|| panic!("no `{row}`:\n{report}"));
    let cell = line.split_whitespace().last().unwrap();
    let mut it = cell.split('/').map(|v| v.parse::<f64>().ok());
    [it.next().flatten(), it.next().flatten()]
}

/// A 1 s periodic wall-clock run (taking its turn) and its report's text.
fn wall_run(dir: &std::path::Path, extra: &[&str]) -> (Value, String) {
    let mut args = vec!["--clock", "wall", "--policy", "periodic", "--duration", "1"];
    args.extend_from_slice(extra);
    let summary = {
        let _turn = wall_clock_turn();
        run_graph(dir, &args)
    };
    let out = selftrig(&["report", dir.to_str().unwrap()]);
    ok(&out);
    (summary, String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn wall_run_carries_the_machine_floor_and_the_report_compares_with_it() {
    if let Some(why) = cannot_place() {
        skip(
            "wall_run_carries_the_machine_floor_and_the_report_compares_with_it",
            &why,
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let (s, report) = wall_run(tmp.path(), &["--probe-s", "0.5"]);
    let m = &s["machine"];
    let u = |k: &str| m[k].as_u64().unwrap_or_else(|| panic!("machine.{k} missing: {m}"));
    // The probe ran: a 2 ms period over 0.5 s is 250 wake-ups; a loaded
    // machine misses some, but at least one is in every 0.1 s it ran.
    assert_eq!(u("period_ns"), 2_000_000, "{m}");
    assert!(u("count") >= 5 && u("count") <= 250, "{m}");
    assert!(u("p50_ns") > 0, "a wake-up is never on time to the nanosecond: {m}");
    // Placed as the plant: what the plant was granted, the probe was too
    // (SCHED_FIFO is granted here, so both are set: not `null == null`).
    assert!(s["rt"]["plant"]["fifo_priority"].is_u64(), "{}", s["rt"]["plant"]);
    assert_eq!(m["cpu"], s["rt"]["plant"]["cpu"], "{m} vs {}", s["rt"]["plant"]);
    assert_eq!(m["fifo_priority"], s["rt"]["plant"]["fifo_priority"]);
    for row in [
        "machine floor us p50/p99",
        "sampler wake-up lateness / floor",
        "plant tick overrun / floor",
        "within 1.5x of the floor",
    ] {
        assert!(report.contains(row), "report lacks `{row}`:\n{report}");
    }
    // The floor row is the summary's, in us.
    let floor = ratios(&report, "machine floor us p50/p99");
    for (got, key) in floor.iter().zip(["p50_ns", "p99_ns"]) {
        let want = u(key) as f64 / 1e3;
        assert!(
            got.is_some_and(|g| (g - want).abs() <= 0.051),
            "{key}: report {got:?} us, summary {want} us"
        );
    }
    // The verdict follows from the four ratios the report prints.
    let all: Vec<Option<f64>> = [
        ratios(&report, "sampler wake-up lateness / floor"),
        ratios(&report, "plant tick overrun / floor"),
    ]
    .concat();
    let holds = all.iter().all(|r| r.is_some_and(|r| r <= 1.5));
    let verdict_line = report.lines().find(|l| l.contains("within 1.5x of the floor")).unwrap();
    let want = if holds { "yes" } else { "NO" };
    assert!(
        verdict_line.trim_end().ends_with(want),
        "ratios {all:?} give `{want}`: {verdict_line}"
    );
}

#[test]
fn no_probe_leaves_the_machine_out() {
    let tmp = tempfile::tempdir().unwrap();
    let (s, report) = wall_run(tmp.path(), &["--no-probe"]);
    assert!(s.get("machine").is_none(), "{}", s["machine"]);
    assert!(!report.contains("machine floor"), "{report}");
}

#[test]
fn absurd_probe_durations_are_refused() {
    for bad in ["0", "-1", "1e30", "nan"] {
        let flag = format!("--probe-s={bad}");
        let out = selftrig(&["run", "--clock", "wall", &flag, "--duration", "1"]);
        assert_eq!(out.status.code(), Some(2), "--probe-s {bad}: {out:?}");
        common::assert_one_line_error(&out, "--probe-s");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}
