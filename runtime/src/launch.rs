//! The launcher: spawns the plant, sampler and controller processes, performs
//! the start handshake, relays progress, gathers each node's results into the
//! run directory and tears the graph down, leaving no process and no iceoryx2
//! resource of the run behind.

use crate::clock::now_ns;
use crate::ipc::{Clock, NodeConfig, NodeReport, Role, ServiceNames, WaitMode};
use crate::policy::PolicySpec;
use crate::rt::RtRequest;
use crate::rundir;
use crate::scenario::Scenario;
use crate::summary::{Summary, Tracking};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// One graph run.
#[derive(Debug, Clone)]
pub struct LaunchSpec {
    pub scenario: Scenario,
    pub policy: PolicySpec,
    pub clock: Clock,
    pub wait: WaitMode,
    pub rt: BTreeMap<String, RtRequest>,
    pub out_dir: PathBuf,
    /// The `selftrig` binary that runs `selftrig node <role>`.
    pub exe: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("cannot start the {role} process ({exe}): {source}")]
    Spawn { role: &'static str, exe: String, source: std::io::Error },
    #[error("{role} process failed: {detail}")]
    NodeFailed { role: &'static str, detail: String },
    #[error("timed out after {secs} s waiting for {what}")]
    Timeout { secs: u64, what: String },
    #[error("run interrupted; partial results kept in {0} (marked incomplete)")]
    Interrupted(PathBuf),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("reading node results: {0}")]
    Report(String),
}

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct LaunchOutcome {
    pub summary: Value,
    pub pids: BTreeMap<String, u32>,
    pub run_id: String,
}

struct NodeProc {
    role: Role,
    child: Child,
    stdin: Option<ChildStdin>,
}

/// A short id unique on this machine for the launcher's lifetime.
pub fn new_run_id() -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!("{}-{}-{}", std::process::id(), now_ns() % 1_000_000_000, COUNTER.fetch_add(1, Ordering::Relaxed))
}

/// Run the graph once. `progress(fraction)` is called as the plant advances.
pub fn launch(spec: &LaunchSpec, progress: &mut dyn FnMut(f64)) -> Result<LaunchOutcome, LaunchError> {
    crate::ipc::install_stop_handlers();
    std::fs::create_dir_all(&spec.out_dir)?;
    let dir = &spec.out_dir;
    // A directory without summary.json is not a complete run.
    let _ = std::fs::remove_file(dir.join(rundir::SUMMARY_FILE));
    let run_id = new_run_id();
    let cfg = NodeConfig {
        run_id: run_id.clone(),
        out_dir: dir.clone(),
        scenario_toml: toml::to_string(&spec.scenario).map_err(|e| LaunchError::Report(e.to_string()))?,
        policy: spec.policy,
        clock: spec.clock,
        wait: spec.wait,
        rt: spec.rt.clone(),
    };
    let cfg_path = dir.join("node-config.json");
    rundir::write_json(&cfg_path, &cfg)?;

    let (tx, rx) = channel::<(Role, Option<String>)>();
    let mut procs = Vec::new();
    for role in Role::ALL {
        let log = std::fs::File::create(dir.join(format!("{}.log", role.name())))?;
        let mut child = Command::new(&spec.exe)
            .args(["node", role.name(), "--config"])
            .arg(&cfg_path)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .spawn()
            .map_err(|source| LaunchError::Spawn { role: role.name(), exe: spec.exe.display().to_string(), source })?;
        let stdout = child.stdout.take().expect("piped");
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send((role, Some(line))).is_err() {
                    return;
                }
            }
            let _ = tx.send((role, None));
        });
        let stdin = child.stdin.take();
        procs.push(NodeProc { role, child, stdin });
    }
    drop(tx);
    let pids: BTreeMap<String, u32> = procs.iter().map(|p| (p.role.name().to_string(), p.child.id())).collect();
    rundir::write_json(&dir.join("pids.json"), &json!({ "launcher": std::process::id(), "nodes": &pids, "run_id": &run_id }))?;

    let result = drive(spec, &mut procs, &rx, progress);
    let ended_cleanly = result.is_ok();
    teardown(&mut procs, ended_cleanly);
    cleanup_dead_nodes();
    match result {
        Ok(()) => {
            let summary = merge_reports(spec, &pids, &run_id)?;
            rundir::write_json(&dir.join(rundir::SUMMARY_FILE), &summary)?;
            Ok(LaunchOutcome { summary, pids, run_id })
        }
        Err(e) => {
            let _ = rundir::write_json(&dir.join("INCOMPLETE.json"), &json!({ "error": e.to_string(), "run_id": run_id }));
            Err(e)
        }
    }
}

fn drive(
    spec: &LaunchSpec,
    procs: &mut [NodeProc],
    rx: &Receiver<(Role, Option<String>)>,
    progress: &mut dyn FnMut(f64),
) -> Result<(), LaunchError> {
    let mut ready = 0;
    await_lines(&spec.out_dir, procs, rx, "READY", Duration::from_secs(60), &mut |_, _| {}, &mut ready)?;
    // Real time starts a little ahead so every node is waiting when it does.
    let t0 = now_ns() + 20_000_000;
    for p in procs.iter_mut() {
        if let Some(stdin) = p.stdin.as_mut() {
            writeln!(stdin, "START {t0}").and_then(|_| stdin.flush()).map_err(|e| LaunchError::NodeFailed {
                role: p.role.name(),
                detail: format!("cannot send START: {e}"),
            })?;
        }
    }
    let budget = match spec.clock {
        Clock::Wall => Duration::from_secs_f64(spec.scenario.duration_s * 2.0 + 30.0),
        Clock::Sim => Duration::from_secs_f64(spec.scenario.duration_s * 5.0 + 60.0),
    };
    let mut done = 0;
    let ticks = spec.scenario.ticks().max(1) as f64;
    await_lines(
        &spec.out_dir,
        procs,
        rx,
        "DONE",
        budget,
        &mut |_, line| {
            if let Some(rest) = line.strip_prefix("PROGRESS ") {
                if let Ok(t) = rest.trim().parse::<f64>() {
                    progress((t / ticks).min(1.0));
                }
            }
        },
        &mut done,
    )?;
    progress(1.0);
    Ok(())
}

/// Wait until every node printed `want`, relaying other lines to `other`.
fn await_lines(
    dir: &Path,
    procs: &mut [NodeProc],
    rx: &Receiver<(Role, Option<String>)>,
    want: &str,
    budget: Duration,
    other: &mut dyn FnMut(Role, &str),
    count: &mut usize,
) -> Result<(), LaunchError> {
    let start = Instant::now();
    let mut seen = [false; 3];
    while *count < procs.len() {
        if crate::ipc::stop_requested() {
            return Err(LaunchError::Interrupted(dir.to_path_buf()));
        }
        if start.elapsed() > budget {
            let missing: Vec<_> = Role::ALL.iter().zip(seen).filter(|(_, s)| !s).map(|(r, _)| r.name()).collect();
            return Err(LaunchError::Timeout { secs: budget.as_secs(), what: format!("{want} from {}", missing.join(", ")) });
        }
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok((role, Some(line))) => {
                if line.trim() == want {
                    let i = role as usize;
                    if !seen[i] {
                        seen[i] = true;
                        *count += 1;
                    }
                } else {
                    other(role, &line);
                }
            }
            Ok((role, None)) => {
                if !seen[role as usize] {
                    let p = procs.iter_mut().find(|p| p.role == role).expect("known role");
                    let status = p.child.wait().map(|s| s.to_string()).unwrap_or_else(|e| e.to_string());
                    return Err(LaunchError::NodeFailed { role: role.name(), detail: format!("exited ({status}) before {want}{}", last_log_line(dir, role)) });
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                return Err(LaunchError::NodeFailed { role: "graph", detail: "all node outputs closed".into() })
            }
        }
    }
    Ok(())
}

/// The node's last stderr line, to say why it died.
fn last_log_line(dir: &Path, role: Role) -> String {
    std::fs::read_to_string(dir.join(format!("{}.log", role.name())))
        .ok()
        .and_then(|t| t.lines().rev().find(|l| !l.trim().is_empty()).map(|l| format!(": {}", l.trim())))
        .unwrap_or_default()
}

/// Stop every node: close stdin (a node stops when it does), then SIGTERM,
/// then SIGKILL for any that will not go.
fn teardown(procs: &mut [NodeProc], ended_cleanly: bool) {
    for p in procs.iter_mut() {
        p.stdin.take();
    }
    let grace = if ended_cleanly { Duration::from_secs(5) } else { Duration::from_secs(2) };
    let start = Instant::now();
    let mut termed = false;
    loop {
        let alive: Vec<_> = procs.iter_mut().filter_map(|p| matches!(p.child.try_wait(), Ok(None)).then_some(p)).collect();
        if alive.is_empty() {
            return;
        }
        if start.elapsed() > grace {
            for p in alive {
                let _ = p.child.kill();
                let _ = p.child.wait();
            }
            return;
        }
        if !termed && start.elapsed() > grace / 2 {
            for p in alive {
                // SAFETY: kill on a pid we spawned and have not reaped yet.
                unsafe { libc::kill(p.child.id() as i32, libc::SIGTERM) };
            }
            termed = true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Remove what dead nodes of any run left in shared memory.
pub fn cleanup_dead_nodes() {
    crate::ipc::cleanup_dead_nodes();
}

fn read_report(dir: &Path, role: Role) -> Result<NodeReport, LaunchError> {
    let path = dir.join(format!("{}.json", role.name()));
    let text = std::fs::read_to_string(&path).map_err(|e| LaunchError::Report(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| LaunchError::Report(format!("{}: {e}", path.display())))
}

/// summary.json of a graph run: the same core as an in-process run, plus
/// messaging, CPU, latency and real-time facts from each node.
fn merge_reports(spec: &LaunchSpec, pids: &BTreeMap<String, u32>, run_id: &str) -> Result<Value, LaunchError> {
    let dir = &spec.out_dir;
    let plant = read_report(dir, Role::Plant)?;
    let sampler = read_report(dir, Role::Sampler)?;
    let controller = read_report(dir, Role::Controller)?;
    let tracking: Tracking = plant.tracking.ok_or_else(|| LaunchError::Report("plant report lacks tracking".into()))?;
    let sampling = controller.sampling.ok_or_else(|| LaunchError::Report("controller report lacks sampling".into()))?;
    let core = Summary::new(&spec.scenario, &spec.policy, spec.clock.name(), &tracking, &sampling);
    let mut v = serde_json::to_value(core).map_err(|e| LaunchError::Report(e.to_string()))?;
    let published = |r: &NodeReport, s: &str| r.traffic.get(s).map(|t| t.published).unwrap_or(0);
    let bytes = |r: &NodeReport, s: &str| r.traffic.get(s).map(|t| t.bytes_published).unwrap_or(0);
    let delivered = |r: &NodeReport, s: &str| r.traffic.get(s).map(|t| t.deliveries).unwrap_or(0);
    let (n_sample, n_command, n_schedule) =
        (published(&sampler, "sample"), published(&controller, "command"), published(&controller, "schedule"));
    let mut latency = serde_json::Map::new();
    for r in [&plant, &sampler, &controller] {
        for (k, p) in &r.latency_ns {
            latency.insert(k.clone(), serde_json::to_value(p).expect("percentiles"));
        }
    }
    let obj = v.as_object_mut().expect("summary is an object");
    obj.insert("run_id".into(), json!(run_id));
    obj.insert("service_prefix".into(), json!(ServiceNames::new(run_id).prefix()));
    obj.insert("wait".into(), json!(spec.wait));
    obj.insert("pids".into(), json!(pids));
    obj.insert(
        "messages".into(),
        json!({
            "sample": n_sample,
            "command": n_command,
            "schedule": n_schedule,
            "total": n_sample + n_command + n_schedule,
            "deliveries": delivered(&sampler, "sample") + delivered(&controller, "command") + delivered(&controller, "schedule"),
            "registers_uncounted": published(&plant, "registers"),
        }),
    );
    obj.insert(
        "bytes".into(),
        json!({
            "sample": bytes(&sampler, "sample"),
            "command": bytes(&controller, "command"),
            "schedule": bytes(&controller, "schedule"),
            "total": bytes(&sampler, "sample") + bytes(&controller, "command") + bytes(&controller, "schedule"),
        }),
    );
    obj.insert("activations".into(), json!(controller.activations));
    let per_node = |f: &dyn Fn(&NodeReport) -> Value| json!({ "plant": f(&plant), "sampler": f(&sampler), "controller": f(&controller) });
    obj.insert("cpu_s".into(), per_node(&|r| json!(r.usage.cpu_s)));
    obj.insert(
        "context_switches".into(),
        per_node(&|r| json!({ "voluntary": r.usage.voluntary_ctx_switches, "involuntary": r.usage.involuntary_ctx_switches })),
    );
    obj.insert("max_rss_kib".into(), per_node(&|r| json!(r.usage.max_rss_kib)));
    obj.insert("deadline_misses".into(), per_node(&|r| json!(r.deadline_misses)));
    obj.insert("late_wakeups".into(), json!({ "sampler": sampler.late_wakeups }));
    obj.insert("rt".into(), per_node(&|r| serde_json::to_value(&r.rt).expect("rt")));
    obj.insert("latency_ns".into(), Value::Object(latency));
    Ok(v)
}
