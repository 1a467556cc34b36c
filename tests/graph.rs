//! The process graph with real processes and real iceoryx2 shared memory: no
//! mock transport. Each test launches `selftrig run` as a user would.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_selftrig");

fn tmpdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

fn selftrig(args: &[&str]) -> Output {
    Command::new(EXE).args(args).output().expect("run selftrig")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "selftrig failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .expect("valid json")
}

fn pid_alive(pid: u32) -> bool {
    // A reaped child has no /proc entry; a zombie would still be ours to reap.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat.split_whitespace().nth(2).is_some_and(|s| s == "Z"),
        Err(_) => false,
    }
}

fn assert_no_leftovers(dir: &Path) {
    let pids = read_json(&dir.join("pids.json"));
    for (role, pid) in pids["nodes"].as_object().expect("nodes") {
        let pid = pid.as_u64().expect("pid") as u32;
        assert!(!pid_alive(pid), "{role} process {pid} outlived the launcher");
    }
    let run_id = pids["run_id"].as_str().expect("run_id");
    let left = selftrig_runtime::ipc::run_resources(run_id);
    assert!(left.is_empty(), "iceoryx2 resources of run {run_id} left behind: {left:?}");
}

fn run_graph(dir: &Path, extra: &[&str]) -> Value {
    let d = dir.to_str().unwrap();
    let mut args = vec!["run", "--out", d];
    args.extend_from_slice(extra);
    let out = selftrig(&args);
    ok(&out);
    assert_no_leftovers(dir);
    read_json(&dir.join("summary.json"))
}

#[test]
fn sim_clock_graph_is_byte_identical_to_in_process_run() {
    for policy in ["periodic", "self-triggered"] {
        let tmp = tmpdir();
        let graph = tmp.path().join("graph");
        let inproc = tmp.path().join("inproc");
        let s = run_graph(&graph, &["--clock", "sim", "--policy", policy]);
        ok(&selftrig(&["sim", "--policy", policy, "--out", inproc.to_str().unwrap()]));
        for f in ["trajectory.csv", "samples.csv"] {
            let a = std::fs::read(graph.join(f)).unwrap();
            let b = std::fs::read(inproc.join(f)).unwrap();
            assert!(a == b, "{policy}: {f} differs between the process graph and the in-process run");
        }
        // Lockstep: one sync point per sample, and each sample is answered once.
        let samples = s["samples"].as_u64().unwrap();
        assert_eq!(s["messages"]["sample"].as_u64().unwrap(), samples);
        assert_eq!(s["messages"]["command"].as_u64().unwrap(), samples);
        assert_eq!(s["messages"]["schedule"].as_u64().unwrap(), samples);
        let lines = std::fs::read_to_string(graph.join("samples.csv")).unwrap().lines().count() as u64;
        assert_eq!(lines - 1, samples);
    }
}

#[test]
fn graph_is_three_processes() {
    let tmp = tmpdir();
    let s = run_graph(tmp.path(), &["--clock", "sim", "--policy", "periodic", "--duration", "1"]);
    let pids: Vec<u64> = ["plant", "sampler", "controller"].iter().map(|r| s["pids"][r].as_u64().unwrap()).collect();
    assert!(pids[0] != pids[1] && pids[1] != pids[2] && pids[0] != pids[2], "pids {pids:?}");
    assert!(pids.iter().all(|&p| p != std::process::id() as u64));
    for r in ["plant", "sampler", "controller"] {
        let report = read_json(&tmp.path().join(format!("{r}.json")));
        assert_eq!(report["pid"], s["pids"][r], "{r} wrote its report from its own process");
    }
}

#[test]
fn wall_clock_run_completes_and_tracks_like_sim() {
    let tmp = tmpdir();
    let wall = run_graph(&tmp.path().join("wall"), &["--clock", "wall", "--policy", "periodic", "--duration", "3"]);
    let sim = run_graph(&tmp.path().join("sim"), &["--clock", "sim", "--policy", "periodic", "--duration", "3"]);
    assert_eq!(wall["clock"], "wall");
    assert!(wall["bounded"].as_bool().unwrap());
    assert_eq!(wall["samples"].as_u64().unwrap(), 1500, "periodic 2 ms for 3 s");
    let (w, s) = (wall["all"]["pos_rms_m"].as_f64().unwrap(), sim["all"]["pos_rms_m"].as_f64().unwrap());
    assert!(w < 1.5 * s && w > s / 1.5, "wall pos rms {w} vs sim {s}");
    // Each node records the RT settings it was granted and its deadline misses.
    for r in ["plant", "sampler", "controller"] {
        assert!(wall["rt"][r]["requested"].is_object(), "rt of {r}");
        assert!(wall["deadline_misses"][r].is_u64(), "deadline misses of {r}");
    }
}

#[test]
fn sigterm_to_launcher_stops_graph_cleanly() {
    let tmp = tmpdir();
    let dir = tmp.path().to_path_buf();
    let mut launcher = Command::new(EXE)
        .args(["run", "--clock", "wall", "--policy", "periodic", "--duration", "20", "--out", dir.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the graph is up and running.
    let start = Instant::now();
    while !dir.join("pids.json").exists() || std::fs::read_to_string(dir.join("plant.log")).is_err() {
        assert!(start.elapsed() < Duration::from_secs(20), "graph never started");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    // The leftover check sees a live graph, so it can fail.
    let run_id = read_json(&dir.join("pids.json"))["run_id"].as_str().unwrap().to_string();
    let live = selftrig_runtime::ipc::run_resources(&run_id);
    assert!(live.iter().any(|r| r.contains("/command")), "live graph resources not visible: {live:?}");
    assert!(live.iter().filter(|r| r.contains("alive node")).count() >= 3, "{live:?}");
    // SAFETY: signalling the child we spawned.
    unsafe { libc::kill(launcher.id() as i32, libc::SIGTERM) };
    let status = wait_timeout(&mut launcher, Duration::from_secs(15));
    assert!(!status.success(), "an interrupted run must not exit 0");
    assert!(!dir.join("summary.json").exists(), "an interrupted run must not look complete");
    assert!(dir.join("INCOMPLETE.json").exists());
    assert_no_leftovers(&dir);
}

fn wait_timeout(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("process did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn two_runs_at_once_both_complete() {
    let tmp = tmpdir();
    let dirs: Vec<PathBuf> = (0..2).map(|i| tmp.path().join(format!("r{i}"))).collect();
    let handles: Vec<_> = dirs
        .iter()
        .map(|d| {
            let d = d.clone();
            std::thread::spawn(move || run_graph(&d, &["--clock", "sim", "--policy", "self-triggered", "--duration", "5"]))
        })
        .collect();
    let summaries: Vec<Value> = handles.into_iter().map(|h| h.join().expect("run thread")).collect();
    assert_ne!(summaries[0]["run_id"], summaries[1]["run_id"]);
    // Lockstep is deterministic: both runs computed the same loop.
    let a = std::fs::read(dirs[0].join("trajectory.csv")).unwrap();
    let b = std::fs::read(dirs[1].join("trajectory.csv")).unwrap();
    assert!(a == b, "concurrent runs interfered with each other");
}
