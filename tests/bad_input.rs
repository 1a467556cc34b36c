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
    };
    let cfg_path = tmp.path().join("node-config.json");
    std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
    let start = std::time::Instant::now();
    let out = std::process::Command::new(EXE)
        .args(["node", "controller", "--config", cfg_path.to_str().unwrap()])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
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
