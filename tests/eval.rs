//! Scenario families and `selftrig eval`, CI-sized: every generated
//! scenario is valid and runs, the same seed gives the same file, and on a
//! few test seeds the adaptive policy needs fewer samples than any periodic
//! interval for the same error.

mod common;

use common::{ok, selftrig};
use selftrig_runtime::family::{generate, generate_toml, Family, RETIRED_SEEDS, TEST_SEEDS, TRAIN_SEEDS};
use selftrig_runtime::inproc;
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use std::collections::HashMap;

/// Every family's test seeds are disjoint from the training seeds and
/// from the retired ones (1000-1019, 2000-2019, 3000-3019, 4000-4019,
/// 5000-5019, 6000-6019: looked at in earlier rounds); since issue 24
/// made a lock in `adaptive` yield to a step, every family reports on the
/// new 7000-7019.
#[test]
fn seeds_split_into_training_and_test() {
    assert_eq!(TRAIN_SEEDS, 0..100);
    assert_eq!(TEST_SEEDS, 7000..7020);
    for f in Family::ALL {
        let test = f.test_seeds();
        assert_eq!(test, TEST_SEEDS, "{f}");
        for seed in test.clone() {
            assert!(!TRAIN_SEEDS.contains(&seed), "{f}: test seed {seed} is a training seed");
            for retired in RETIRED_SEEDS {
                assert!(!retired.contains(&seed), "{f}: test seed {seed} is retired");
            }
        }
    }
}

/// Through the CLI: the same bytes for the same seed, a file that passes
/// `check`, and it runs to the end bounded under the default policy.
#[test]
fn generate_writes_a_valid_scenario_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    for f in Family::ALL {
        let path = dir.path().join(format!("{f}.toml"));
        let p = path.to_str().unwrap();
        ok(&selftrig(&[
            "scenario",
            "generate",
            "--family",
            f.name(),
            "--seed",
            "2003",
            "--out",
            p,
        ]));
        let text = std::fs::read_to_string(&path).unwrap();
        let again = selftrig(&["scenario", "generate", "--family", f.name(), "--seed", "2003"]);
        ok(&again);
        assert_eq!(String::from_utf8_lossy(&again.stdout), text, "{f}");
        assert_eq!(text, generate_toml(f, 2003).unwrap());
        ok(&selftrig(&["scenario", "check", p]));
        let sim = selftrig(&["sim", "-s", p, "--duration", "6", "--json"]);
        ok(&sim);
        let sum: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
        assert_eq!(sum["bounded"], true, "{f}: {sum}");
    }
    let bad = selftrig(&["scenario", "generate", "--family", "windy", "--seed", "1"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("windy"));
}

/// Many seeds of every family, in process: each parses, validates, builds
/// every policy and runs a few seconds bounded.
#[test]
fn every_generated_scenario_runs_under_every_policy() {
    for f in Family::ALL {
        for seed in [0, 1, 57, 99, 2000, 2019] {
            let mut s: Scenario = generate(f, seed).unwrap();
            s.duration_s = 4.0;
            s.perturbation.onset_s = s.perturbation.onset_s.min(3.0);
            s.settle_s = s.settle_s.min(1.0);
            s.validate().unwrap();
            for kind in [
                PolicyKind::Adaptive,
                PolicyKind::DriftRate,
                PolicyKind::SelfTriggered,
                PolicyKind::Periodic,
            ] {
                let spec = PolicySpec::resolve(
                    &s,
                    &PolicyOverrides {
                        kind: Some(kind),
                        ..Default::default()
                    },
                )
                .unwrap();
                let out = inproc::simulate(&s, &spec).unwrap_or_else(|e| panic!("{f} {seed} {kind:?}: {e}"));
                assert!(out.summary.bounded, "{f} {seed} {kind:?}");
            }
        }
    }
}

/// A short `selftrig eval` of adaptive on the retired test seeds 2000 and 2001, 10 s
/// runs, one tolerance: the temporary output directory and eval.csv's rows,
/// each a map from column name to value.
fn short_eval(families: &[&str], tol_mm: &str) -> (tempfile::TempDir, Vec<HashMap<String, String>>) {
    short_eval_with(families, tol_mm, "2000..2002", "10", &[])
}

fn short_eval_with(
    families: &[&str],
    tol_mm: &str,
    seeds: &str,
    duration: &str,
    extra: &[&str],
) -> (tempfile::TempDir, Vec<HashMap<String, String>>) {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec!["eval"];
    args.extend(extra);
    for f in families {
        args.extend(["--family", f]);
    }
    let out = dir.path().to_str().unwrap().to_string();
    args.extend([
        "--seeds",
        seeds,
        "--policy",
        "adaptive",
        "--tol-grid",
        tol_mm,
        "--duration",
        duration,
        "--quiet",
        "--out",
        &out,
    ]);
    let run = selftrig(&args);
    ok(&run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("median rms"), "{stdout}");
    let csv = std::fs::read_to_string(dir.path().join("eval.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| header.iter().cloned().zip(l.split(',').map(String::from)).collect())
        .collect();
    (dir, rows)
}

/// A short held-out evaluation: two gust families, two test seeds, one
/// tolerance. Adaptive must need fewer samples than the cheapest periodic
/// interval that matches its position RMS (ratio > 1), and the CSV and
/// plots must be written.
#[test]
fn adaptive_beats_periodic_on_test_seeds_in_a_short_eval() {
    let (dir, rows) = short_eval(&["gusty-hover", "gusty-slow-helix"], "1");
    for f in ["eval.csv", "periodic.csv", "eval-ratios.png", "eval-ratios.svg"] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    assert_eq!(rows.len(), 4, "{rows:?}");
    for r in &rows {
        let ratio: f64 = r["ratio_rms"].parse().unwrap();
        assert_eq!(r["policy"], "adaptive");
        assert!(ratio > 1.0, "{r:?}: ratio {ratio} at equal position RMS");
    }
    let periodic = std::fs::read_to_string(dir.path().join("periodic.csv")).unwrap();
    assert_eq!(periodic.lines().count(), 1 + 4 * 50);
}

/// On the paper's helix, where the drift never stops, adaptive at a loose
/// budget must still not need more samples than periodic for its error
/// (the first version sampled 1-3 ticks in turn and lost the onset step:
/// ratio 0.5 on training seeds, 0.33 here).
#[test]
fn adaptive_is_not_beaten_by_periodic_on_the_paper_helix_at_a_loose_budget() {
    let (_dir, rows) = short_eval(&["gusty-paper-helix"], "4");
    assert_eq!(rows.len(), 2, "{rows:?}");
    for r in &rows {
        for c in ["ratio_rms", "ratio_all"] {
            let ratio: f64 = r[c].parse().unwrap();
            assert!(ratio >= 1.0, "{r:?}: {c} {ratio}");
        }
    }
}

/// `mismatch-helix` scores the payload's swing, not the start transient's
/// tail: over its window the periodic curve grows with the interval (when
/// the window was the transient's tail, periodic every 50 ticks had 1.1x the
/// error of every tick, and no policy could beat it), and adaptive needs no
/// more samples than periodic for its error. Where the drift rule does not
/// bind, adaptive holds its 10-tick watchdog and ties with periodic every 10
/// ticks at another phase, one sample more or fewer over the window: hence
/// 0.99, not 1.
#[test]
fn mismatch_helix_scores_the_payload_and_adaptive_is_not_beaten_there() {
    let (dir, rows) = short_eval(&["mismatch-helix"], "1");
    assert_eq!(rows.len(), 2, "{rows:?}");
    for r in &rows {
        let ratio: f64 = r["ratio_rms"].parse().unwrap();
        assert!(ratio >= 0.99, "{r:?}: ratio {ratio} at equal position RMS");
    }
    let periodic = std::fs::read_to_string(dir.path().join("periodic.csv")).unwrap();
    for seed in ["2000", "2001"] {
        let rms = |k: &str| -> f64 {
            periodic
                .lines()
                .map(|l| l.split(',').collect::<Vec<_>>())
                .find(|c| c[1] == seed && c[2] == k)
                .unwrap_or_else(|| panic!("seed {seed} interval {k}"))[4]
                .parse()
                .unwrap()
        };
        let (every, sparse) = (rms("1"), rms("50"));
        assert!(
            sparse > 5.0 * every,
            "seed {seed}: RMS {every} at 1 tick, {sparse} at 50"
        );
    }
}

/// On the dragged drifting helix at a loose budget the drift keeps
/// binding, and adaptive becomes periodic at a steady interval: on
/// training seeds 0 and 1 (not test seeds: this runs on every CI) at 8 mm
/// it measured 1.0000 on both (1400 samples, periodic 5's count: the
/// step's extra samples paid back); before the steady interval (issue 24)
/// its holds followed the drift's oscillation, 2-6 ticks, and measured
/// 0.81 and 0.92, and with the first lock's error servo 1.05.
#[test]
fn adaptive_becomes_periodic_on_the_dragged_helix_and_is_not_beaten() {
    let (_dir, rows) = short_eval_with(&["gusty-drag-helix"], "8", "0..2", "20", &[]);
    assert_eq!(rows.len(), 2, "{rows:?}");
    for r in &rows {
        let ratio: f64 = r["ratio_rms"].parse().unwrap();
        assert!(ratio >= 1.0, "{r:?}: ratio {ratio} at equal position RMS");
        assert_eq!(r["diverged"], "false");
    }
}

/// `--oracle`: every policy row gets the bound's figures. The bound
/// contains the periodic runs, so its ratio is at least 1, and the policy's
/// fraction of it is its own ratio over the bound's; the matched schedule
/// has `g_in <= g_out <= 10`, and the gust duty lies in (0, 1).
#[test]
fn the_oracle_bounds_periodic_and_reports_the_fraction() {
    let (_dir, rows) = short_eval_with(&["gusty-hover"], "1", "2000..2002", "10", &["--oracle"]);
    assert_eq!(rows.len(), 2, "{rows:?}");
    for r in &rows {
        let f = |c: &str| -> f64 { r[c].parse().unwrap_or_else(|_| panic!("{c}: {r:?}")) };
        let (ratio, frac, bound) = (f("ratio_rms"), f("oracle_fraction"), f("oracle_ratio"));
        assert!(bound >= 1.0, "{r:?}");
        assert!(frac > 0.0 && (frac * bound - ratio).abs() < 0.01 * ratio, "{r:?}");
        let (g_in, g_out) = (f("oracle_g_in"), f("oracle_g_out"));
        assert!(1.0 <= g_in && g_in <= g_out && g_out <= 10.0, "{r:?}");
        let d = f("gust_duty");
        assert!(d > 0.0 && d < 1.0, "{r:?}");
    }
}

#[test]
fn eval_refuses_bad_input() {
    for args in [
        &["eval", "--seeds", "9..3"][..],
        &["eval", "--tol-grid", "0"],
        &["eval", "--tol-grid", "1e99"],
        &["eval", "--max-interval", "0"],
        &["eval", "--policy", "periodic"],
        &["eval", "--family", "calm"],
    ] {
        let out = selftrig(args);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
