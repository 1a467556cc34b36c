//! Record and replay with real launched graphs in real time: every run is
//! recorded in iceoryx2's own record format and `selftrig replay` flies it
//! again in process, `identical` down to the trajectory's bytes, faults
//! included; a changed record is caught at the tick it changed.

mod common;

use common::*;
use std::path::Path;

/// A recorded wall-clock run of `extra` into a fresh directory.
fn recorded_run(extra: &[&str]) -> tempfile::TempDir {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let mut args = vec!["--clock", "wall", "--no-probe"];
    args.extend_from_slice(extra);
    run_graph(tmp.path(), &args);
    tmp
}

/// The record of a run with `fault` replays identical; its summary and
/// the replay's stderr.
fn assert_fault_replays(fault: &str, policy: &str) -> (serde_json::Value, String) {
    let tmp = recorded_run(&["--policy", policy, "--duration", "4", "--inject", fault]);
    let s = read_json(&tmp.path().join("summary.json"));
    assert!(
        !s["faults"].as_array().unwrap().is_empty(),
        "{fault} was injected: {}",
        s["faults"]
    );
    let stderr = assert_identical(tmp.path());
    (s, stderr)
}

#[test]
fn plain_wall_run_replays_identical_and_a_changed_record_diverges() {
    let tmp = recorded_run(&["--policy", "self-triggered", "--duration", "3"]);
    let dir = tmp.path();
    for f in ["sample.iox2", "command.iox2", "plant.iox2", "recording.json"] {
        assert!(dir.join("record").join(f).is_file(), "record/{f} written");
    }
    // Every published sample and command is in the record, and what it
    // cost is in the summary beside the nodes' own CPU.
    let s = read_json(&dir.join("summary.json"));
    let rec = &s["recording"];
    let published = s["messages"]["sample"].as_u64().unwrap() + s["messages"]["command"].as_u64().unwrap();
    assert_eq!(rec["records"].as_u64(), Some(published), "{rec}");
    assert_eq!(rec["unrecorded"].as_u64(), Some(0), "{rec}");
    assert!(rec["cpu_s"].as_f64().unwrap() > 0.0, "{rec}");
    assert!(rec["percent_of_sampler_controller"].as_f64().unwrap() > 0.0, "{rec}");
    assert_identical(dir);

    // One digit of one trajectory value changed: caught at its tick and column.
    let path = dir.join("trajectory.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut fields: Vec<String> = lines[701].split(',').map(str::to_string).collect();
    fields[10] = format!("{}", fields[10].parse::<f64>().unwrap() + 1e-9);
    lines[701] = fields.join(",");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let (code, stdout, _) = replay(dir);
    assert_eq!(code, 1, "{stdout}");
    assert!(
        stdout.starts_with("diverged: loop 0, tick 700, trajectory pz: recorded"),
        "{stdout}"
    );
}

#[test]
fn a_changed_force_in_the_command_record_is_the_first_divergence() {
    let tmp = recorded_run(&["--policy", "self-triggered", "--duration", "2"]);
    let path = tmp.path().join("record/command.iox2");
    let mut bytes = std::fs::read(&path).unwrap();
    // The last record's last 8 bytes are a force past its horizon (never
    // compared); flip a bit of its first force instead: the payload starts
    // 56 bytes (the header fields) into the Command, the Command is the last
    // size_of::<Command>() bytes of the file.
    let command_size = 56 + 64 * 48;
    let first_force = bytes.len() - command_size + 56;
    bytes[first_force] ^= 1;
    std::fs::write(&path, bytes).unwrap();
    let (code, stdout, _) = replay(tmp.path());
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("command forces[0][0]"), "{stdout}");
}

#[test]
fn controller_kill_replays_identical() {
    assert_fault_replays("kill:controller@1.5s", "self-triggered");
}

#[test]
fn sampler_kill_replays_identical() {
    assert_fault_replays("kill:sampler@1.5s", "self-triggered");
}

#[test]
fn controller_stall_replays_identical() {
    let (s, stderr) = assert_fault_replays("stall:controller:60ms@1.5s", "periodic");
    // The samples that waited out the stall were refused as too old, live
    // and again in the replay; none by the control law.
    let stale = s["integrity"]["sample"]["stale"].as_u64().unwrap();
    assert!(stale > 0, "the stall aged no sample: {}", s["integrity"]);
    assert!(
        stderr.contains(&format!(
            "refused again: 0 samples by the control law, {stale} as too old"
        )),
        "{stderr}"
    );
}

#[test]
fn nan_sample_replays_identical() {
    assert_fault_replays("nan:sample@1.5s", "self-triggered");
}

#[test]
fn dropped_command_replays_identical() {
    assert_fault_replays("drop:command@1.5s", "periodic");
}

#[test]
fn eight_loops_replay_identical() {
    let tmp = recorded_run(&[
        "--policy",
        "self-triggered",
        "--duration",
        "3",
        "--loops",
        "8",
        "--loops-seed",
        "1",
    ]);
    for i in 0..8 {
        assert!(tmp.path().join(format!("loop{i}/record/command.iox2")).is_file());
    }
    assert_identical(tmp.path());
}

#[test]
fn the_record_is_read_back_by_iceoryx2s_own_replayer() {
    use iceoryx2::prelude::*;
    use iceoryx2_userland_record_and_replay::prelude::*;
    let tmp = recorded_run(&["--policy", "self-triggered", "--duration", "2"]);
    let s = read_json(&tmp.path().join("summary.json"));
    let run_id = s["run_id"].as_str().expect("run id").to_string();
    let published = s["messages"]["sample"].as_u64().expect("samples published");
    let path = tmp.path().join("record/sample.iox2");
    let replayer = ReplayerOpener::new(&FilePath::new(path.to_str().unwrap().as_bytes()).unwrap())
        .data_representation(DataRepresentation::Iox2Dump)
        .open()
        .expect("iceoryx2's replayer opens the record");
    let header = replayer.header().clone();
    assert_eq!(header.service_name.as_str(), format!("selftrig/{run_id}/sample"));
    assert_eq!(header.details.messaging_pattern, MessagingPattern::PublishSubscribe);
    assert_eq!(header.details.types.payload.size(), 8 * 4 + 8 * 3 + 8 * (13 + 6 + 6));
    let records = replayer.read_into_buffer().expect("every record reads");
    assert_eq!(records.len() as u64, published, "one record per published sample");
    // Each payload is the Sample as it crossed shared memory: its sequence
    // number (bytes 8..16) counts from 1, its tick (16..24) never goes back.
    let field = |r: &Record, at: usize| u64::from_ne_bytes(r.payload[at..at + 8].try_into().unwrap());
    for (k, r) in records.iter().enumerate() {
        assert_eq!(field(r, 8), k as u64 + 1);
        if k > 0 {
            assert!(field(r, 16) > field(&records[k - 1], 16));
            assert!(r.timestamp >= records[k - 1].timestamp);
        }
    }
}

#[test]
fn a_control_law_refusal_replays_as_a_refusal() {
    // A half-turn guard just below 1 makes the INDI law refuse every sample
    // whose attitude strays a milliradian from the reference: refusals
    // (the policy asked, then the law refusing) among accepted samples.
    let tmp = tempfile::tempdir().unwrap();
    let scenario = tmp.path().join("touchy.toml");
    let text = ok(&selftrig(&["scenario", "show", "gusty-hover"]));
    assert!(text.contains("min_abs_q0 = 0.05"), "{text}");
    std::fs::write(&scenario, text.replace("min_abs_q0 = 0.05", "min_abs_q0 = 0.9999999")).unwrap();
    let run = recorded_run(&[
        "--scenario",
        scenario.to_str().unwrap(),
        "--policy",
        "self-triggered",
        "--duration",
        "3",
    ]);
    let s = read_json(&run.path().join("summary.json"));
    let refusals = s["integrity"]["control_refusals"].as_u64().unwrap();
    assert!(refusals > 0, "the law refused nothing: {}", s["integrity"]);
    assert!(
        s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0,
        "some samples are answered with forces too: {}",
        s["integrity"]
    );
    let stderr = assert_identical(run.path());
    // Each refused again by the law (its policy asked first), none as too old.
    assert!(
        stderr.contains(&format!(
            "refused again: {refusals} samples by the control law, 0 as too old"
        )),
        "{stderr}"
    );
}

#[test]
fn a_failed_soak_keeps_its_record_and_replays_identical() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let out = failing_soak(tmp.path(), &["--no-probe"]);
    assert!(!out.status.success());
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(report.contains("result: FAIL"), "{report}");
    for f in ["sample.iox2", "command.iox2", "plant.iox2"] {
        assert!(tmp.path().join("record").join(f).is_file(), "record/{f} kept");
    }
    assert_identical(tmp.path());
}

#[test]
fn what_if_flies_another_policy_with_the_recorded_delays() {
    let run = recorded_run(&["--policy", "self-triggered", "--duration", "2"]);
    let dir = run.path();
    let what_if = |out: &Path, seed: &str| {
        ok(&selftrig(&[
            "replay",
            dir.to_str().unwrap(),
            "--policy",
            "periodic:4",
            "--latency-seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]))
    };
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    let text = what_if(&a, "0");
    assert!(text.contains("what if: periodic-4 instead of self-triggered"), "{text}");
    assert!(
        text.contains("recorded") && text.contains("perturbed pos rms mm"),
        "{text}"
    );
    what_if(&b, "0");
    what_if(&c, "1");
    let traj = |d: &Path| std::fs::read_to_string(d.join("trajectory.csv")).unwrap();
    assert_eq!(traj(&a), traj(&b), "the same seed flies the same run");
    assert_ne!(traj(&a), traj(&c), "another seed draws other delays");
    let summary = read_json(&a.join("summary.json"));
    assert_eq!(summary["label"].as_str(), Some("periodic-4"));

    // `sim --latency-from` draws the same delays for the same scenario:
    // the same trajectory; without them (no latency) another one.
    let scenario = tmp.path().join("recorded.toml");
    std::fs::write(
        &scenario,
        read_json(&dir.join("node-config.json"))["scenario_toml"]
            .as_str()
            .unwrap(),
    )
    .unwrap();
    let sim = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "sim",
            "--scenario",
            scenario.to_str().unwrap(),
            "--policy",
            "periodic",
            "--interval",
            "4",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        ok(&selftrig(&args));
    };
    let (d, e) = (tmp.path().join("d"), tmp.path().join("e"));
    sim(&d, &["--latency-from", dir.to_str().unwrap()]);
    sim(&e, &[]);
    assert_eq!(
        traj(&a),
        traj(&d),
        "replay --policy and sim --latency-from fly the same"
    );
    assert_ne!(traj(&a), traj(&e), "the recorded delays change the flight");
}

#[test]
fn no_record_and_bad_directories_are_refused_in_one_line() {
    let tmp = recorded_run(&["--policy", "periodic", "--duration", "1", "--no-record"]);
    assert!(!tmp.path().join("record").exists());
    for dir in [tmp.path().to_path_buf(), tmp.path().join("nope")] {
        let (code, stdout, stderr) = replay(&dir);
        assert_eq!(code, 2, "{stdout} {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        let d = dir.to_str().unwrap();
        for args in [
            &["replay", d, "--policy", "periodic:4"][..],
            &["sim", "--latency-from", d, "--duration", "1"][..],
        ] {
            let out = selftrig(args);
            assert_eq!(out.status.code(), Some(2), "{args:?}");
            assert_one_line_error(&out, "");
        }
    }
}
