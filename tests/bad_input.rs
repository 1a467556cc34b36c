//! Bad input: every scenario error is one line naming file, line and key,
//! exits 2, and leaves no run directory that looks complete.

mod common;

use common::*;
use std::path::Path;

fn good_scenario() -> String {
    let out = selftrig(&["scenario", "show", "paper-helix"]);
    ok(&out);
    String::from_utf8(out.stdout).unwrap()
}

/// Write `text` with `from` replaced by `to`; return the 1-based line of `to`.
fn write_bad(dir: &Path, name: &str, from: &str, to: &str) -> (String, usize) {
    let good = good_scenario();
    assert!(
        good.contains(from),
        "fixture line `{from}` not in the embedded scenario"
    );
    let bad = good.replacen(from, to, 1);
    let path = dir.join(name);
    std::fs::write(&path, &bad).unwrap();
    let first = to.lines().last().unwrap();
    let line = bad.lines().position(|l| l == first).expect("replaced line") + 1;
    (path.to_str().unwrap().to_string(), line)
}

fn assert_rejected(cmd: &str, file: &str, line: usize, key: &str, words: &str, dir: &Path) {
    let out_dir = dir.join(format!("out-{cmd}-{line}"));
    let out = selftrig(&[cmd, "--scenario", file, "--out", out_dir.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{cmd} {file}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one line expected, got:\n{err}");
    let msg = lines[0];
    assert!(msg.starts_with(&format!("error: {file}:{line}: key `{key}`")), "{msg}");
    assert!(msg.contains(words), "`{words}` missing in: {msg}");
    assert!(!msg.contains("panicked"), "{msg}");
    assert!(
        !out_dir.join("summary.json").exists(),
        "a rejected run must not look complete"
    );
}

#[test]
fn each_bad_scenario_names_file_line_and_key() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let cases = [
        ("syntax.toml", "[control]", "[control", "control", "expected"),
        (
            "unknown.toml",
            "settle_s = 3.0",
            "settle_s = 3.0\nbogus_key = 1",
            "bogus_key",
            "unknown field",
        ),
        (
            "type.toml",
            "dt_s = 0.002",
            "dt_s = \"fast\"",
            "control.dt_s",
            "invalid type",
        ),
        (
            "range.toml",
            "step_s = 0.0005",
            "step_s = 0.0007",
            "plant.step_s",
            "whole steps",
        ),
        (
            "hurwitz.toml",
            "gains = [-6.3, -5.0]",
            "gains = [-6.3, 5.0]",
            "control.gains",
            "not Hurwitz",
        ),
        ("mmax.toml", "m_max = 10", "m_max = 65", "trigger.m_max", "at most 64"),
        (
            "duration.toml",
            "duration_s = 20.0",
            "duration_s = 0.0",
            "duration_s",
            "positive",
        ),
        (
            "onset.toml",
            "onset_s = 6.0",
            "onset_s = 25.0",
            "perturbation.onset_s",
            "inside the run",
        ),
    ];
    for (name, from, to, key, words) in cases {
        let (file, line) = write_bad(d, name, from, to);
        assert_rejected("sim", &file, line, key, words, d);
        assert_rejected("run", &file, line, key, words, d);
    }
}

#[test]
fn missing_scenario_is_one_line_exit_2() {
    let out = selftrig(&["sim", "--scenario", "no-such-scenario"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("no-such-scenario") && err.contains("paper-helix"), "{err}");
}

#[test]
fn cli_misuse_gets_clap_errors() {
    for args in [
        &["sim", "--bogus"][..],
        &["run", "--clock", "sundial"],
        &["sim", "--m-max", "ten"],
    ] {
        let out = selftrig(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.starts_with("error:") && err.contains("--help"), "{err}");
    }
    let out = selftrig(&["run", "--inject", "explode:plant@1s", "--duration", "1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid fault"));
    let out = selftrig(&["sim", "--reference", "exp", "--m-max", "0"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_node_from_a_different_build_gets_a_clear_error() {
    use iceoryx2::prelude::*;
    let tmp = tempfile::tempdir().unwrap();
    // A peer from "another build": the run's sample service exists with a
    // different payload type.
    let run_id = format!("layout-test-{}", std::process::id());
    let node = NodeBuilder::new()
        .config(&iceoryx2::config::Config::default())
        .create::<ipc::Service>()
        .unwrap();
    let name = ServiceName::new(&format!("selftrig/{run_id}/sample")).unwrap();
    let _foreign = node
        .service_builder(&name)
        .publish_subscribe::<[u64; 3]>()
        .open_or_create()
        .unwrap();
    let mut scenario = selftrig_runtime::scenario::Scenario::load("paper-helix").unwrap();
    scenario.duration_s = 1.0;
    scenario.perturbation.onset_s = 1.0;
    scenario.settle_s = 0.5;
    let policy = selftrig_runtime::policy::PolicySpec::resolve(&scenario, &Default::default()).unwrap();
    let cfg = selftrig_runtime::ipc::NodeConfig {
        run_id,
        out_dir: tmp.path().to_path_buf(),
        scenario_toml: toml::to_string(&scenario).unwrap(),
        policy,
        clock: selftrig_runtime::ipc::Clock::Sim,
        wait: selftrig_runtime::ipc::WaitMode::Block,
        rt: Default::default(),
        record_trajectory: true,
        record: false,
        loops: Default::default(),
    };
    let cfg_path = tmp.path().join("node-config.json");
    std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
    let start = std::time::Instant::now();
    let mut cmd = std::process::Command::new(EXE);
    cmd.args(["node", "controller", "--config", cfg_path.to_str().unwrap()]);
    let out = run_within(
        cmd,
        "a node against a foreign layout",
        std::time::Duration::from_secs(60),
    );
    assert!(
        start.elapsed() < std::time::Duration::from_secs(10),
        "a layout mismatch must not hang"
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("error: controller node") && err.contains("publish-subscribe service"),
        "{err}"
    );
}

/// `good` with `extra` appended; the 1-based line of its last line.
fn write_appended(dir: &Path, name: &str, extra: &str) -> (String, usize) {
    let text = format!("{}\n{extra}\n", good_scenario().trim_end());
    let path = dir.join(name);
    std::fs::write(&path, &text).unwrap();
    let last = extra.lines().last().unwrap();
    let line = text.lines().count() - text.lines().rev().position(|l| l == last).unwrap();
    (path.to_str().unwrap().to_string(), line)
}

#[test]
fn absurd_magnitudes_in_a_scenario_name_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let replaced = [
        (
            "long.toml",
            "duration_s = 20.0",
            "duration_s = 1e9",
            "duration_s",
            "at most 86400",
        ),
        ("tick.toml", "dt_s = 0.002", "dt_s = 100.0", "control.dt_s", "one tick"),
        (
            "ticks.toml",
            "dt_s = 0.002",
            "dt_s = 1e-7",
            "control.dt_s",
            "more than 50000000",
        ),
        (
            "substeps.toml",
            "step_s = 0.0005",
            "step_s = 1e-12",
            "plant.step_s",
            "whole steps",
        ),
        (
            "q0.toml",
            "min_abs_q0 = 0.05",
            "min_abs_q0 = 0.0",
            "control.min_abs_q0",
            "(0, 1)",
        ),
    ];
    for (name, from, to, key, words) in replaced {
        let (file, line) = write_bad(d, name, from, to);
        assert_rejected("sim", &file, line, key, words, d);
        assert_rejected("run", &file, line, key, words, d);
    }
    let appended = [
        (
            "backoff.toml",
            "[graph]\nrestart_backoff_s = 1e300",
            "graph.restart_backoff_s",
            "at most 60",
        ),
        (
            "grace.toml",
            "[graph]\nfailsafe_grace_s = 1e30",
            "graph.failsafe_grace_s",
            "at most 3600",
        ),
        (
            "hang.toml",
            "[graph]\nhang_timeout_s = inf",
            "graph.hang_timeout_s",
            "positive finite",
        ),
        (
            "age.toml",
            "[graph]\nmax_sample_age_s = 1e20",
            "graph.max_sample_age_s",
            "at most 3600",
        ),
        (
            "restarts.toml",
            "[graph]\nmax_restarts = 4000000000",
            "graph.max_restarts",
            "at most 100000",
        ),
    ];
    for (name, extra, key, words) in appended {
        let (file, line) = write_appended(d, name, extra);
        assert_rejected("sim", &file, line, key, words, d);
        assert_rejected("run", &file, line, key, words, d);
    }
}

/// Exit 2, nothing on stdout, no panic, and the first stderr line names `what`.
fn assert_usage_error(args: &[&str], what: &str) {
    let out = selftrig(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    let first = err.lines().next().unwrap_or("");
    assert!(
        first.starts_with("error:") && first.contains(what),
        "{args:?}: `{what}` not in {first}"
    );
}

#[test]
fn absurd_command_line_numbers_exit_2_naming_the_option() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let out = out.to_str().unwrap();
    for (args, what) in [
        (&["sim", "--duration", "1e9"][..], "--duration"),
        (&["sim", "--duration", "inf"], "--duration"),
        (&["sim", "--duration", "nan"], "--duration"),
        (
            &["run", "--clock", "sim", "--duration", "1e300", "--out", out],
            "--duration",
        ),
        // Within a day, but more rows than a recorded run may hold.
        (&["sim", "--duration", "7200"], "limited to 1800000 ticks"),
        (&["sweep", "--duration", "1e9", "--quiet", "--out", out], "--duration"),
        (
            &[
                "sweep",
                "-s",
                "gusty-hover",
                "--duration",
                "1",
                "--max-interval",
                "99999999999",
                "--quiet",
                "--out",
                out,
            ],
            "interval",
        ),
        (
            &[
                "sweep",
                "-s",
                "gusty-hover",
                "--duration",
                "1",
                "--lambda",
                "inf",
                "--quiet",
                "--out",
                out,
            ],
            "lambda",
        ),
        (&["sim", "--m-max", "18446744073709551615"], "M_max"),
        (&["sim", "--policy", "periodic", "--interval", "100000"], "interval"),
        (&["sim", "--policy", "drift-rate", "--tol-pos", "inf"], "--tol-pos"),
        (&["sim", "--policy", "drift-rate", "--tol-att", "nan"], "--tol-att"),
        (
            &["sim", "--policy", "adaptive", "--watch-accel", "inf"],
            "--watch-accel",
        ),
        (&["sim", "--policy", "adaptive", "--watch-accel=-1"], "--watch-accel"),
        (
            &["eval", "--seeds", "1", "--watch-accel", "0", "--quiet", "--out", out],
            "--watch-accel",
        ),
        (
            &["run", "--inject", "stall:controller:1e30ms@1s", "--duration", "1"],
            "stall duration beyond 86400 s",
        ),
        (
            &["run", "--inject", "kill:controller@1e300s", "--duration", "1"],
            "time after @ beyond 86400 s",
        ),
        (
            &["run", "--inject", "kill:controller@nan", "--duration", "1"],
            "bad time",
        ),
        (
            &["run", "--inject", "stall:controller:-5ms@1s", "--duration", "1"],
            "bad stall duration",
        ),
        (&["sim", "--loops", "0"], "--loops"),
        (&["run", "--loops", "100000", "--duration", "1"], "--loops"),
        (&["sim", "--loops", "18446744073709551615"], "--loops"),
        (&["sim", "--loops", "200", "--duration", "20"], "recorded rows"),
        (&["bench", "capacity", "--step-s", "0"], "--step-s"),
        (&["bench", "capacity", "--step-s", "nan"], "--step-s"),
        (&["bench", "capacity", "--max-loops", "0"], "--max-loops"),
        (&["bench", "capacity", "--max-loops", "1e9"], "max-loops"),
        (&["bench", "capacity", "--refine", "99"], "--refine"),
    ] {
        assert_usage_error(args, what);
    }
}

/// A name, line edits (from, to), and whether `scenario check` accepts it.
type EdgeCase = (&'static str, &'static [(&'static str, &'static str)], bool);

/// Edge scenarios, each a set of line edits of paper-helix shortened to 1 s.
/// Whatever `scenario check` accepts must also run; what it refuses, `sim`
/// refuses the same way (exit 2), before running anything.
#[test]
fn every_scenario_that_passes_check_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let short = [
        ("duration_s = 20.0", "duration_s = 1.0"),
        ("settle_s = 3.0", "settle_s = 0.3"),
        ("onset_s = 6.0", "onset_s = 0.6"),
    ];
    let cases: &[EdgeCase] = &[
        ("as-is", &[], true),
        // The gap this test closes: the controller refuses min_abs_q0 = 0.
        ("q0-zero", &[("min_abs_q0 = 0.05", "min_abs_q0 = 0.0")], false),
        ("q0-tiny", &[("min_abs_q0 = 0.05", "min_abs_q0 = 1e-9")], true),
        ("q0-one", &[("min_abs_q0 = 0.05", "min_abs_q0 = 1.0")], false),
        ("m-max-64", &[("m_max = 10", "m_max = 64")], true),
        (
            "one-tick",
            &[
                ("duration_s = 1.0", "duration_s = 0.002"),
                ("settle_s = 0.3", "settle_s = 0.0"),
                ("onset_s = 0.6", "onset_s = 0.0"),
            ],
            true,
        ),
        ("onset-at-end", &[("onset_s = 0.6", "onset_s = 1.0")], true),
        ("settle-zero", &[("settle_s = 0.3", "settle_s = 0.0")], true),
        ("one-substep", &[("step_s = 0.0005", "step_s = 0.002")], true),
        ("slow-tick", &[("dt_s = 0.002", "dt_s = 0.05")], true),
        (
            "stiff-gains",
            &[("gains = [-6.3, -5.0]", "gains = [-400.0, -40.0]")],
            true,
        ),
        ("weak-gains", &[("gains = [-6.3, -5.0]", "gains = [-1.0, -1.0]")], true),
        ("exp-reference", &[("reference = \"cl\"", "reference = \"exp\"")], true),
        (
            "drift-rate",
            &[("policy = \"self-triggered\"", "policy = \"drift-rate\"")],
            true,
        ),
        (
            "periodic-64",
            &[
                ("policy = \"self-triggered\"", "policy = \"periodic\""),
                ("periodic_interval_ticks = 1", "periodic_interval_ticks = 64"),
            ],
            true,
        ),
        (
            "no-attitude",
            &[("amplitude = 1.0, frequency = 3.0", "amplitude = 0.0, frequency = 3.0")],
            true,
        ),
        (
            "near-half-turn",
            &[("amplitude = 1.0, frequency = 3.0", "amplitude = 2.9, frequency = 3.0")],
            true,
        ),
    ];
    for (name, edits, expect_ok) in cases {
        let mut text = good_scenario();
        for (from, to) in short.iter().chain(edits.iter()) {
            assert!(text.contains(from), "{name}: `{from}` not in the scenario");
            text = text.replacen(from, to, 1);
        }
        let path = tmp.path().join(format!("{name}.toml"));
        std::fs::write(&path, &text).unwrap();
        let file = path.to_str().unwrap();
        let check = selftrig(&["scenario", "check", file]);
        let sim = selftrig(&["sim", "--scenario", file]);
        let (c, s) = (check.status.code(), sim.status.code());
        let why = format!(
            "{name}: check {c:?} {}; sim {s:?} {}",
            String::from_utf8_lossy(&check.stderr),
            String::from_utf8_lossy(&sim.stderr)
        );
        if c == Some(0) {
            assert_eq!(s, Some(0), "passed check but did not run: {why}");
        } else {
            assert_eq!((c, s), (Some(2), Some(2)), "{why}");
        }
        assert_eq!(c == Some(0), *expect_ok, "{why}");
    }
}

/// Random edits of a short paper-helix to edge values: every scenario
/// that validates builds its controller, plant and default policy and
/// runs in process. The run may still end early when the closed loop
/// diverges (a nominal mass 10x off, say: no validation can foresee
/// that), but only with a refused sample, never with a configuration error.
/// A case that does not validate asserts nothing, so a share of the cases
/// must validate for the property to have been tested at all.
#[test]
fn whatever_validates_runs() {
    use proptest::strategy::Strategy;
    use proptest::test_runner::{Config, FileFailurePersistence, RngAlgorithm, TestCaseError, TestRng, TestRunner};
    use selftrig_runtime::{inproc, policy::PolicySpec, scenario::Scenario};
    use std::sync::atomic::{AtomicU32, Ordering};
    const CASES: u32 = 64;
    let validated = AtomicU32::new(0);
    let edits = proptest::collection::vec((0usize..FIELDS.len(), 0usize..VALUES.len()), 1..4).boxed();
    // A fixed seed: the share of validating cases is then a property of
    // the edit tables, not of the draw. Earlier failures
    // (bad_input.proptest-regressions) are replayed first, as the macro does.
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: CASES,
            source_file: Some(file!()),
            failure_persistence: Some(Box::new(FileFailurePersistence::SourceParallel("proptest-regressions"))),
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    );
    let result = runner.run(&edits, |edits| {
        let mut text = SHORT_HELIX
            .replacen("duration_s = 20.0", "duration_s = 1.0", 1)
            .replacen("settle_s = 3.0", "settle_s = 0.3", 1)
            .replacen("onset_s = 6.0", "onset_s = 0.6", 1);
        for (f, v) in &edits {
            let (key, template) = FIELDS[*f];
            // "mass = 6.0" names the nominal and the true mass: a third edit
            // of it finds both already edited, and has nothing left to edit.
            let Some(line) = text.lines().find(|l| l.starts_with(key)).map(str::to_string) else {
                continue;
            };
            text = text.replacen(&line, &template.replace("{}", VALUES[*v]), 1);
        }
        if let Ok(s) = Scenario::parse(&text, "edge.toml") {
            validated.fetch_add(1, Ordering::Relaxed);
            let spec = PolicySpec::resolve(&s, &Default::default())
                .map_err(|e| TestCaseError::fail(format!("{text}\n{e:?}")))?;
            match inproc::simulate(&s, &spec) {
                Ok(_) | Err(selftrig_runtime::NodeError::Control { .. }) => {}
                Err(e) => {
                    return Err(TestCaseError::fail(format!(
                        "validated but refused to start:\n{text}\n{e}"
                    )))
                }
            }
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    // Of the 14 edge values about half are legal for most of the 14 keys,
    // and a case edits 1 to 3 keys: roughly a third of the cases validate
    // (measured: 24 of 64 at the fixed seed). A fifth is the floor below
    // which the property has not been exercised enough to mean anything.
    let n = validated.load(Ordering::Relaxed);
    eprintln!("{n} of {CASES} random scenarios validated");
    assert!(
        n * 5 >= CASES,
        "only {n} of {CASES} random scenarios validated: the property was hardly tested"
    );
}

/// paper-helix (shortened to 1 s above), each edited line starting with its key.
const SHORT_HELIX: &str = include_str!("../scenarios/paper-helix.toml");

/// (line prefix, replacement line with `{}` for the value).
const FIELDS: [(&str, &str); 14] = [
    ("duration_s", "duration_s = {}"),
    ("settle_s", "settle_s = {}"),
    ("dt_s", "dt_s = {}"),
    ("gains", "gains = [-6.3, -{}]"),
    ("min_abs_q0", "min_abs_q0 = {}"),
    ("lambda", "lambda = {}"),
    ("step_s", "step_s = {}"),
    ("mass = 6.0", "mass = {}"),
    ("arm", "arm = {}"),
    ("inertia_diag", "inertia_diag = [{}, 3.0, 3.1]"),
    ("onset_s", "onset_s = {}"),
    (
        "attitude",
        "attitude = { axis = [1.0, 3.0, -1.0], amplitude = {}, frequency = 3.0 }",
    ),
    ("disturbance", "disturbance = { amplitude = {}, frequency = 10.0 }"),
    ("offset_torque", "offset_torque = [{}, 0.0, 0.0]"),
];

/// Edge values. The longest run they allow is 64 s at 0.5 ms: short in process.
const VALUES: [&str; 14] = [
    "0.0", "-0.5", "1e-9", "0.0005", "0.002", "0.05", "0.3", "0.999", "1.0", "2.0", "64.0", "1e6", "1e300", "nan",
];
