//! The paper's design stays reproducible: `--design paper` (scenario
//! `[control] design = "paper"`) designs each tick's force for the tick's
//! start, the paper's zero-order hold, and reproduces the figures this
//! project printed before the mid-tick design became the default (README
//! at commit 4cfbdb8^, "Tracking, in process", paper-helix, 20 s); the
//! default stays mid-tick.

mod common;

use common::*;
use serde_json::Value;

/// `selftrig sim ARGS --json`: its summary.
fn sim(args: &[&str]) -> Value {
    let mut all = vec!["sim", "--json"];
    all.extend_from_slice(args);
    serde_json::from_str(&ok(&selftrig(&all))).expect("sim --json")
}

/// A figure as the README printed it: `value` (in mm or mrad) rounded to
/// `digits` significant digits equals `printed`.
fn printed_as(value: f64, printed: f64, digits: i32) {
    let scale = 10f64.powi(digits - 1 - printed.abs().log10().floor() as i32);
    assert_eq!(
        (value * scale).round() / scale,
        printed,
        "{value} does not print as {printed}"
    );
}

/// What the design decides: samples and every window's errors.
fn outcome(s: &Value) -> Value {
    serde_json::json!([s["samples"], s["all"], s["steady"], s["perturbed"]])
}

/// (steady pos RMS mm, perturbed pos RMS mm, perturbed att RMS mrad).
fn figures(s: &Value) -> (f64, f64, f64) {
    let f = |w: &str, k: &str| s[w][k].as_f64().unwrap_or_else(|| panic!("{w}.{k}: {s}")) * 1e3;
    (
        f("steady", "pos_rms_m"),
        f("perturbed", "pos_rms_m"),
        f("perturbed", "att_rms_rad"),
    )
}

/// The table as printed then: (arguments after `sim --design paper`,
/// samples, steady pos RMS mm, perturbed pos RMS mm, perturbed att RMS mrad).
const PRINTED: [(&[&str], u64, f64, f64, f64); 5] = [
    // periodic 2 ms, hold
    (
        &["--policy", "periodic", "--actuation", "hold"],
        10_000,
        2.23,
        1.57,
        3.09,
    ),
    // self-triggered cl M10, horizon (default)
    (&[], 1535, 2.23, 4.60, 15.2),
    // self-triggered cl M10, hold
    (&["--actuation", "hold"], 2069, 18.7, 16.0, 29.7),
    // periodic 14 ms = same average rate
    (&["--policy", "periodic", "--interval", "7"], 1429, 2.23, 3.43, 11.2),
    // drift-rate 16 mm / 12 mrad M10
    (&["--policy", "drift-rate"], 1816, 2.25, 2.73, 7.23),
];

#[test]
fn design_paper_reproduces_the_figures_printed_before_mid_tick() {
    for (args, samples, steady, pos, att) in PRINTED {
        let mut all = vec!["--design", "paper"];
        all.extend_from_slice(args);
        let s = sim(&all);
        assert_eq!(s["samples"], samples, "{args:?}");
        let (st, p, a) = figures(&s);
        for (got, want) in [(st, steady), (p, pos), (a, att)] {
            printed_as(got, want, 3);
        }
    }
}

#[test]
fn mid_tick_is_the_default_and_differs_from_the_paper() {
    let args = ["--policy", "periodic", "--actuation", "hold"];
    let default = sim(&args);
    let mut mid = args.to_vec();
    mid.extend_from_slice(&["--design", "mid-tick"]);
    assert_eq!(outcome(&default), outcome(&sim(&mid)), "the default is not mid-tick");
    let mut paper = args.to_vec();
    paper.extend_from_slice(&["--design", "paper"]);
    let (_, mid_pos, _) = figures(&default);
    let (_, paper_pos, _) = figures(&sim(&paper));
    // The mid-tick design removes the half-tick lag: the error floor falls.
    assert!(mid_pos < paper_pos, "mid-tick {mid_pos} mm, paper {paper_pos} mm");
}

#[test]
fn the_scenario_key_is_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let out = selftrig(&["scenario", "show", "paper-helix"]);
    let toml = String::from_utf8(ok(&out).into_bytes()).unwrap();
    // `[control]`'s `actuation` line, with a design after it.
    let with = |design: &str| {
        let line = "actuation = \"horizon\"";
        assert!(toml.contains(line), "{toml}");
        toml.replacen(line, &format!("{line}\ndesign = \"{design}\""), 1)
    };
    let path = tmp.path().join("paper.toml");
    std::fs::write(&path, with("paper")).unwrap();
    let args = ["--policy", "periodic", "--duration", "2"];
    let mut by_key = vec!["--scenario", path.to_str().unwrap()];
    by_key.extend_from_slice(&args);
    let mut by_flag = vec!["--design", "paper"];
    by_flag.extend_from_slice(&args);
    assert_eq!(outcome(&sim(&by_key)), outcome(&sim(&by_flag)));
    // A design that does not exist: one line naming the key, exit 2.
    std::fs::write(&path, with("late")).unwrap();
    let out = selftrig(&["sim", "--scenario", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert_one_line_error(&out, "design");
    let out = selftrig(&["sim", "--design", "late"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
}
