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

/// `selftrig replay dir`: its exit code and stdout.
fn replay(dir: &Path) -> (i32, String, String) {
    let out = selftrig(&["replay", dir.to_str().unwrap()]);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).trim().to_string(),
        String::from_utf8_lossy(&out.stderr).trim().to_string(),
    )
}

fn assert_identical(dir: &Path) {
    let (code, stdout, stderr) = replay(dir);
    assert_eq!(
        (code, stdout.as_str()),
        (0, "identical"),
        "replay of {}: {stderr}",
        dir.display()
    );
}

/// The record of a run with `fault` replays identical.
fn assert_fault_replays(fault: &str, policy: &str) {
    let tmp = recorded_run(&["--policy", policy, "--duration", "4", "--inject", fault]);
    let s = read_json(&tmp.path().join("summary.json"));
    assert!(
        !s["faults"].as_array().unwrap().is_empty(),
        "{fault} was injected: {}",
        s["faults"]
    );
    assert_identical(tmp.path());
}

#[test]
fn plain_wall_run_replays_identical_and_a_changed_record_diverges() {
    let tmp = recorded_run(&["--policy", "self-triggered", "--duration", "3"]);
    let dir = tmp.path();
    for f in ["sample.iox2", "command.iox2", "plant.iox2", "recording.json"] {
        assert!(dir.join("record").join(f).is_file(), "record/{f} written");
    }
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
    assert_fault_replays("stall:controller:60ms@1.5s", "periodic");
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
fn no_record_and_bad_directories_are_refused_in_one_line() {
    let tmp = recorded_run(&["--policy", "periodic", "--duration", "1", "--no-record"]);
    assert!(!tmp.path().join("record").exists());
    for dir in [tmp.path().to_path_buf(), tmp.path().join("nope")] {
        let (code, stdout, stderr) = replay(&dir);
        assert_eq!(code, 2, "{stdout} {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
    }
}
