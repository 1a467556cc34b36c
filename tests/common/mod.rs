//! Helpers shared by the integration tests that launch the real graph.
//!
//! - Every child goes through [`child::Child`]: a time limit, both pipes
//!   read at once, its process group killed on drop (a failing test leaves
//!   no launcher, node or bridge behind). [`selftrig`] runs a command to
//!   the end; [`spawn_selftrig`] starts one to signal or watch.
//! - Waits are for a condition ([`wait_until`]), never a fixed sleep.
//! - A test the machine cannot run skips loudly ([`skip`]).
#![allow(dead_code)]

pub mod child;
pub mod skip;

#[allow(unused_imports)]
pub use child::{free_port, run_within, wait_until, Child, DEFAULT_LIMIT};
#[allow(unused_imports)]
pub use skip::{cannot_netns, no_test_is_skipped, skipped};

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

pub const EXE: &str = env!("CARGO_BIN_EXE_selftrig");

/// Real-time graphs of one test binary take turns: two graphs pinned to the
/// same CPUs at SCHED_FIFO would measure each other, not themselves.
pub fn wall_clock_turn() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TURN.lock().unwrap_or_else(|e| e.into_inner())
}

/// Run the binary with `args` to the end ([`DEFAULT_LIMIT`] at most),
/// capturing its output.
pub fn selftrig(args: &[&str]) -> Output {
    selftrig_within(args, DEFAULT_LIMIT)
}

/// [`selftrig`] with its own time limit.
pub fn selftrig_within(args: &[&str], limit: Duration) -> Output {
    let mut cmd = Command::new(EXE);
    cmd.args(args);
    run_within(cmd, &format!("selftrig {}", args.join(" ")), limit)
}

/// Start the binary with `args`; the handle kills its process group (the
/// launcher and everything it started) when it drops.
pub fn spawn_selftrig(args: &[&str]) -> Child {
    let mut cmd = Command::new(EXE);
    cmd.args(args);
    Child::spawn(cmd, &format!("selftrig {}", args.join(" ")))
}

/// [`spawn_selftrig`] for a command that builds a shaped link (`run --link`,
/// `bench link`): if the test fails while it runs, its process group is
/// killed and what that left (namespaces, veths) removed.
pub fn link_launcher(args: &[&str]) -> Child {
    spawn_selftrig(args).on_drop(|| {
        if let Ok(Some(line)) = selftrig_runtime::link::netns::remove_leftovers() {
            eprintln!("{line}");
        }
    })
}

/// The run's one-line error: stderr must hold exactly one line starting
/// `error` and it must contain `needle`.
pub fn assert_one_line_error(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(errors.len(), 1, "one error line expected: {err}");
    assert!(errors[0].contains(needle), "`{needle}` not in the error line: {err}");
}

/// Assert the command succeeded (showing both streams if not); its stdout.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "selftrig failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

pub fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .expect("valid json")
}

pub fn pid_alive(pid: u32) -> bool {
    // A reaped child has no /proc entry; a zombie would still be ours to reap.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat.split_whitespace().nth(2).is_none_or(|s| s != "Z"),
        Err(_) => false,
    }
}

/// No node process the launcher ever started (restarted ones included) is
/// alive, and no iceoryx2 service or node of the run remains.
pub fn assert_no_leftovers(dir: &Path) {
    let pids = read_json(&dir.join("pids.json"));
    let all: Vec<u64> = pids["all"]
        .as_array()
        .expect("all pids")
        .iter()
        .map(|p| p.as_u64().unwrap())
        .collect();
    assert!(all.len() >= 3, "{pids}");
    for pid in all {
        assert!(!pid_alive(pid as u32), "node process {pid} outlived the launcher");
    }
    let run_id = pids["run_id"].as_str().expect("run_id");
    let left = selftrig_runtime::ipc::run_resources(run_id).expect("listing the run's iceoryx2 resources");
    assert!(
        left.is_empty(),
        "iceoryx2 resources of run {run_id} left behind: {left:?}"
    );
}

/// No bridge process of a two-site run (any generation, as `DIR/link.json`
/// lists them in `all_bridge_pids`) is alive.
pub fn assert_bridges_gone(link: &Value) {
    for pid in link["all_bridge_pids"].as_array().expect("all_bridge_pids") {
        let pid = pid.as_u64().unwrap() as u32;
        assert!(!pid_alive(pid), "bridge {pid} outlived its launcher: {link}");
    }
}

/// `selftrig run --out DIR EXTRA...`, which must succeed and leave nothing behind.
pub fn run_graph(dir: &Path, extra: &[&str]) -> Value {
    let d = dir.to_str().unwrap();
    let mut args = vec!["run", "--out", d];
    args.extend_from_slice(extra);
    let out = selftrig(&args);
    ok(&out);
    assert_no_leftovers(dir);
    read_json(&dir.join("summary.json"))
}

/// A soak of 6 s into `dir` that fails its tracking check at the first look
/// (a 1 um position budget, checked every second), with `extra` options.
pub fn failing_soak(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "soak",
        "--duration",
        "6",
        "--check-every",
        "1",
        "--max-pos-err",
        "0.000001",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    selftrig(&args)
}

/// `selftrig replay dir`: its exit code, stdout and stderr.
pub fn replay(dir: &Path) -> (i32, String, String) {
    let out = selftrig(&["replay", dir.to_str().unwrap()]);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).trim().to_string(),
        String::from_utf8_lossy(&out.stderr).trim().to_string(),
    )
}

/// `selftrig replay dir` prints `identical`; its stderr (what was compared).
pub fn assert_identical(dir: &Path) -> String {
    let (code, stdout, stderr) = replay(dir);
    assert_eq!(
        (code, stdout.as_str()),
        (0, "identical"),
        "replay of {}: {stderr}",
        dir.display()
    );
    stderr
}
