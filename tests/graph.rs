//! The process graph with real processes and real iceoryx2 shared memory: no
//! mock transport. Each test launches `selftrig run` as a user would.

use serde_json::Value;
use std::path::PathBuf;
use std::time::Duration;

mod common;

use common::*;

fn tmpdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

#[test]
fn sim_clock_graph_is_byte_identical_to_in_process_run() {
    // Sim-clock graphs are processes too: beside a wall-clock graph of this
    // binary they would take CPU from the one being measured.
    let _turn = wall_clock_turn();
    for policy in ["periodic", "self-triggered"] {
        let tmp = tmpdir();
        let graph = tmp.path().join("graph");
        let inproc = tmp.path().join("inproc");
        let s = run_graph(&graph, &["--clock", "sim", "--policy", policy]);
        ok(&selftrig(&[
            "sim",
            "--policy",
            policy,
            "--out",
            inproc.to_str().unwrap(),
        ]));
        for f in ["trajectory.csv", "samples.csv"] {
            let a = std::fs::read(graph.join(f)).unwrap();
            let b = std::fs::read(inproc.join(f)).unwrap();
            assert!(
                a == b,
                "{policy}: {f} differs between the process graph and the in-process run"
            );
        }
        // Lockstep: one sync point per sample, and each sample is answered once.
        let samples = s["samples"].as_u64().unwrap();
        assert_eq!(s["messages"]["sample"].as_u64().unwrap(), samples);
        assert_eq!(s["messages"]["command"].as_u64().unwrap(), samples);
        // One message per activation: the command names the next read.
        assert_eq!(s["messages"]["schedule"].as_u64().unwrap(), 0);
        let lines = std::fs::read_to_string(graph.join("samples.csv"))
            .unwrap()
            .lines()
            .count() as u64;
        assert_eq!(lines - 1, samples);
    }
}

#[test]
fn graph_is_three_processes() {
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let s = run_graph(
        tmp.path(),
        &["--clock", "sim", "--policy", "periodic", "--duration", "1"],
    );
    let pids: Vec<u64> = ["plant", "sampler", "controller"]
        .iter()
        .map(|r| s["pids"][r].as_u64().unwrap())
        .collect();
    assert!(
        pids[0] != pids[1] && pids[1] != pids[2] && pids[0] != pids[2],
        "pids {pids:?}"
    );
    assert!(pids.iter().all(|&p| p != std::process::id() as u64));
    for r in ["plant", "sampler", "controller"] {
        let report = read_json(&tmp.path().join(format!("{r}.json")));
        assert_eq!(report["pid"], s["pids"][r], "{r} wrote its report from its own process");
    }
}

#[test]
fn wall_clock_run_completes_and_tracks_like_sim() {
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    // 8 s: the perturbed window [6 s, 8 s] is past the start-up transient.
    let wall = run_graph(
        &tmp.path().join("wall"),
        &["--clock", "wall", "--policy", "periodic", "--duration", "8"],
    );
    assert_eq!(wall["clock"], "wall");
    assert!(wall["bounded"].as_bool().unwrap());
    let n = |v: &Value| v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"));
    // Periodic 2 ms: one sample per tick, except ticks the sampler woke too
    // late for (a deadline miss, counted).
    assert_eq!(
        n(&wall["samples"]) + n(&wall["missed_sample_ticks"]),
        4000,
        "samples + missed ticks"
    );
    // Every command the controller published is accounted for at the plant:
    // taken, refused as stale (counted, never applied), lost (counted), or
    // an answer to a refused sample (its next read only).
    let c = &wall["integrity"]["command"];
    assert_eq!(
        n(&c["accepted"]) + n(&c["stale"]) + n(&c["gaps"]) + n(&c["read_only"]),
        n(&wall["messages"]["command"]),
        "{c}"
    );
    // Each accepted command took effect once (the last may still be in flight).
    let applied = n(&wall["latency_ns"]["command_apply_delay"]["count"]);
    assert!(
        applied <= n(&c["accepted"]) && applied + 1 >= n(&c["accepted"]),
        "{applied} applied, {c}"
    );
    let stalled = n(&wall["deadline_misses"]["plant"]) > 0;
    for stream in ["sample", "command", "schedule"] {
        let i = &wall["integrity"][stream];
        assert_eq!(n(&i["duplicates"]), 0, "{stream}: {i}");
        assert_eq!(n(&i["non_finite"]), 0, "{stream}: {i}");
        // Messages go missing only when the machine stalled the plant.
        assert!(
            n(&i["gaps"]) == 0 || stalled,
            "{stream} lost messages without a stall: {i}"
        );
    }
    // The same run in sim clock with the latency the wall run measured.
    // (From the sampled tick's start to the arrival: what the sim models.)
    let e2e_p50_us = wall["latency_ns"]["command_apply_delay"]["p50"].as_f64().unwrap() * 1e-3;
    let sim = run_graph(
        &tmp.path().join("sim"),
        &[
            "--clock",
            "sim",
            "--policy",
            "periodic",
            "--duration",
            "8",
            "--command-latency-us",
            &format!("{e2e_p50_us:.0}"),
        ],
    );
    let (w, s) = (
        wall["perturbed"]["pos_rms_m"].as_f64().unwrap(),
        sim["perturbed"]["pos_rms_m"].as_f64().unwrap(),
    );
    // Where the machine kept its deadlines the physics are the same; where it
    // did not (a noisy VM), tracking must still stay within a bound.
    // A VM that freezes for tens of ms leaves the vehicle without control
    // that long (hold, then failsafe), as a real frozen computer would.
    let punctual = !stalled
        && n(&wall["missed_sample_ticks"]) == 0
        && n(&wall["failsafe"]["engagements"]) == 0
        && n(&c["stale"]) == 0;
    if punctual {
        assert!(
            w < 1.5 * s && w > s / 1.5,
            "wall pos rms {w} vs sim {s} at {e2e_p50_us:.0} us"
        );
    } else {
        eprintln!(
            "the machine missed deadlines (plant {}, sampler ticks {}, failsafe {} s): tracking {w} m vs sim {s} m only bounded",
            wall["deadline_misses"]["plant"], wall["missed_sample_ticks"], wall["failsafe"]["total_s"]
        );
        assert!(w < 0.5, "wall pos rms {w} m vs sim {s} m");
    }
    // Each node records the RT settings it was granted and its deadline misses.
    for r in ["plant", "sampler", "controller"] {
        assert!(wall["rt"][r]["requested"].is_object(), "rt of {r}");
        assert!(wall["deadline_misses"][r].is_u64(), "deadline misses of {r}");
    }
}

#[test]
fn sigterm_to_launcher_stops_graph_cleanly() {
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let dir = tmp.path().to_path_buf();
    let mut launcher = spawn_selftrig(&[
        "run",
        "--clock",
        "wall",
        "--policy",
        "periodic",
        "--duration",
        "20",
        "--out",
        dir.to_str().unwrap(),
    ]);
    // Wait until the graph is up and the loop closed: commands flow and
    // every node is alive. The leftover check then sees a live graph, so
    // it can fail.
    let mut live = Vec::new();
    wait_until("the graph to run", Duration::from_secs(60), || {
        launcher.assert_running();
        let Ok(pids) = std::fs::read_to_string(dir.join("pids.json")) else {
            return false;
        };
        let Some(run_id) = serde_json::from_str::<Value>(&pids)
            .ok()
            .and_then(|p| p["run_id"].as_str().map(String::from))
        else {
            return false;
        };
        live = selftrig_runtime::ipc::run_resources(&run_id).unwrap_or_default();
        live.iter().any(|r| r.contains("/command")) && live.iter().filter(|r| r.contains("alive node")).count() >= 3
    });
    assert!(live.iter().any(|r| r.contains("/command")), "{live:?}");
    launcher.signal(libc::SIGTERM);
    let out = launcher.wait(Duration::from_secs(30));
    assert!(!out.status.success(), "an interrupted run must not exit 0");
    assert!(
        !dir.join("summary.json").exists(),
        "an interrupted run must not look complete"
    );
    assert!(dir.join("INCOMPLETE.json").exists());
    assert_no_leftovers(&dir);
}

#[test]
fn two_runs_at_once_both_complete() {
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let dirs: Vec<PathBuf> = (0..2).map(|i| tmp.path().join(format!("r{i}"))).collect();
    let handles: Vec<_> = dirs
        .iter()
        .map(|d| {
            let d = d.clone();
            std::thread::spawn(move || {
                run_graph(&d, &["--clock", "sim", "--policy", "self-triggered", "--duration", "5"])
            })
        })
        .collect();
    let summaries: Vec<Value> = handles.into_iter().map(|h| h.join().expect("run thread")).collect();
    assert_ne!(summaries[0]["run_id"], summaries[1]["run_id"]);
    // Lockstep is deterministic: both runs computed the same loop.
    let a = std::fs::read(dirs[0].join("trajectory.csv")).unwrap();
    let b = std::fs::read(dirs[1].join("trajectory.csv")).unwrap();
    assert!(a == b, "concurrent runs interfered with each other");
}

#[test]
fn scenario_rt_settings_apply_and_flags_override_them() {
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let out = selftrig(&["scenario", "show", "paper-helix"]);
    ok(&out);
    let mut toml = String::from_utf8(out.stdout).unwrap();
    toml.push_str("\n[graph.plant]\ncpu = 1\nfifo_priority = 70\n\n[graph.controller]\nfifo_priority = 55\n");
    let path = tmp.path().join("rt.toml");
    std::fs::write(&path, toml).unwrap();
    let sc = path.to_str().unwrap();
    let base = [
        "--scenario",
        sc,
        "--clock",
        "wall",
        "--policy",
        "periodic",
        "--duration",
        "0.5",
    ];
    let s = run_graph(&tmp.path().join("scenario"), &base);
    let req = |s: &Value, node: &str| s["rt"][node]["requested"].clone();
    assert_eq!(req(&s, "plant")["cpu"], 1, "{}", s["rt"]);
    assert_eq!(req(&s, "plant")["fifo_priority"], 70, "{}", s["rt"]);
    assert_eq!(req(&s, "controller")["fifo_priority"], 55, "{}", s["rt"]);
    assert_eq!(req(&s, "sampler")["fifo_priority"], 50, "default: {}", s["rt"]);
    let mut flags = base.to_vec();
    flags.extend_from_slice(&["--cpu-plant", "0", "--fifo-priority", "40"]);
    let s = run_graph(&tmp.path().join("flags"), &flags);
    assert_eq!(req(&s, "plant")["cpu"], 0, "{}", s["rt"]);
    assert_eq!(req(&s, "plant")["fifo_priority"], 50, "{}", s["rt"]);
    assert_eq!(req(&s, "controller")["fifo_priority"], 40, "{}", s["rt"]);
}
