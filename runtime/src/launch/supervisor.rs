//! The supervisor: the start handshake, the heartbeat watchdog, restarts
//! with backoff, fault injection and teardown of one graph run.

use super::{Fault, FaultKind, GraphStatus, InjectedFault, LaunchError, LaunchSpec, Observer};
use crate::clock::{now_ns, reaped_children_cpu_s};
use crate::control::{FromNode, ToNode, Totals};
use crate::ipc::{Clock, Role};
use crate::rundir;
use crate::scenario::RestartPolicy;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::time::Duration;

/// A node generation that ended before the run did (killed, crashed or
/// hung): what it had done, so the run's totals count every generation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EndedGeneration {
    /// The node.
    pub node: Role,
    /// Its generation (0 = first start).
    pub generation: u32,
    /// Its counts as of its last heartbeat (at most 250 ms old).
    pub totals: Totals,
    /// CPU time it used, from the kernel when it was reaped.
    pub cpu_s: f64,
}

/// A node that failed and what the supervisor did about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Restart {
    /// The node that failed.
    pub node: Role,
    /// Run time of the failure, s.
    pub failed_at_s: f64,
    /// Why: its exit status and last log line, or a missed heartbeat.
    pub reason: String,
    /// When its new generation was ready again, s.
    pub restarted_at_s: Option<f64>,
    /// The generation started to replace it.
    pub generation: u32,
}

#[derive(Debug, PartialEq, Eq)]
enum NodeState {
    Starting,
    Running,
    Done,
}

pub(super) struct NodeProc {
    pub(super) role: Role,
    generation: u32,
    pub(super) child: Child,
    stdin: Option<ChildStdin>,
    state: NodeState,
    last_heartbeat_ns: u64,
    /// Its CPU time (clock ticks) when its last line arrived: a silent node
    /// whose CPU time grows is spinning, one whose does not is waiting.
    cpu_at_beat: u64,
    /// It printed again after a silence past the hang timeout during which
    /// it spun (its CPU time grew by at least half the silence): it was
    /// hung, even if the watchdog could not run to see it then (see
    /// `take_line`). The silence, ns.
    spun_silent_ns: Option<u64>,
    /// Its stdout reached EOF: every line it printed (DONE included) has been read.
    output_closed: bool,
    /// Running totals from its last heartbeat.
    last_totals: Totals,
    /// Its exit status and CPU time, once reaped.
    reaped: Option<(std::process::ExitStatus, f64)>,
}

impl NodeProc {
    /// Whether it exited; reaps it the first time, reading the CPU time it
    /// used from the kernel (every child is reaped on this one thread, so the
    /// growth of the reaped children's usage is this child's).
    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        if self.reaped.is_none() {
            let before = reaped_children_cpu_s();
            if let Ok(Some(status)) = self.child.try_wait() {
                self.reaped = Some((status, (reaped_children_cpu_s() - before).max(0.0)));
            }
        }
        self.reaped.map(|(status, _)| status)
    }

    /// Kill and reap it (a hung node).
    fn kill(&mut self) {
        let _ = self.child.kill();
        let before = reaped_children_cpu_s();
        if let Ok(status) = self.child.wait() {
            self.reaped
                .get_or_insert((status, (reaped_children_cpu_s() - before).max(0.0)));
        }
    }
}

/// A node's line (`None`: its stdout closed), with the generation that
/// printed it and when it arrived (CLOCK_MONOTONIC, ns).
type Line = (Role, u32, Option<String>, u64);

/// SCHED_FIFO priority of the supervising thread and of the threads that
/// read the nodes' lines: above every node (their priorities are 1..=98),
/// because a watchdog below what it watches cannot see it hang: a node
/// spinning at SCHED_FIFO takes its CPU from every thread of lower
/// priority there (the launcher included, and a SCHED_OTHER one on any
/// loaded machine). These threads wake for a line (a few per second per
/// node) or every 20 ms, and do little each time, so the nodes lose
/// microseconds to them. Children started from them are reset to
/// SCHED_OTHER (`SCHED_RESET_ON_FORK`): a node sets its own priority.
/// Refused without the privilege; then they stay SCHED_OTHER.
const WATCHDOG_FIFO_PRIORITY: i32 = 99;

/// Put the calling thread at [`WATCHDOG_FIFO_PRIORITY`] (see there);
/// whether it was granted.
fn watchdog_priority() -> bool {
    let param = libc::sched_param {
        sched_priority: WATCHDOG_FIFO_PRIORITY,
    };
    // SAFETY: sched_setscheduler with pid 0 changes the calling thread's
    // policy only; `param` outlives the call.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param) == 0 }
}

/// While alive, the supervising thread runs at the watchdog's priority;
/// back to SCHED_OTHER when dropped (the run's end: merging and writing
/// the summary are no watchdog's work).
struct WatchdogPriority(bool);

impl WatchdogPriority {
    fn raise() -> Self {
        Self(watchdog_priority())
    }
}

impl Drop for WatchdogPriority {
    fn drop(&mut self) {
        if self.0 {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `watchdog_priority`.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
        }
    }
}

/// Nanoseconds per clock tick of `/proc/PID/stat` CPU times.
fn ns_per_tick() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    1_000_000_000 / u64::try_from(hz).ok().filter(|&h| h > 0).unwrap_or(100)
}

/// CPU time (user + system, clock ticks) process `pid` has used; 0 when
/// it cannot be read.
fn cpu_ticks(pid: u32) -> u64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0;
    };
    // Fields 14 and 15 (utime, stime), counted after the command name's `)`
    // (which may hold spaces): the 12th and 13th from there.
    let Some(rest) = stat.rfind(')').map(|i| &stat[i + 1..]) else {
        return 0;
    };
    let mut fields = rest.split_whitespace().skip(11);
    let mut next = || fields.next().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    next() + next()
}

/// The scheduler state of process `pid`'s main thread (`R` runnable, `S`
/// sleeping, `D` in the kernel, ...), if it can be read.
fn proc_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rfind(')')
        .and_then(|i| stat[i + 1..].split_whitespace().next()?.chars().next())
}

/// A silent node that is runnable but barely ran since its last line (a
/// tenth of its silence) is starved, not hung: another node spinning at its
/// priority on its CPU holds it off, and the spinner is the one to judge.
/// A hung node spins (its CPU time grows) or blocks (it is not runnable).
fn starved(pid: u32, cpu_at_beat: u64, silent_ns: u64) -> bool {
    let ran_ns = cpu_ticks(pid).saturating_sub(cpu_at_beat).saturating_mul(ns_per_tick());
    ran_ns < silent_ns / 10 && proc_state(pid) == Some('R')
}

/// How the supervisor names a node it killed for missing heartbeats.
const HUNG: &str = "hung";

/// How far ahead of START a local graph's t0 is set: time for every node to
/// see START and be waiting for t0.
const START_LEAD_NS: u64 = 20_000_000;

/// More lead per loop: every node connects each loop's ports after START
/// (iceoryx2 connects lazily; the peers' ports exist only then), which
/// costs the controller 60-100 us a loop on the development VM (11-18 ms
/// at 192 loops). Without it every loop of a 192-loop graph went to the
/// failsafe in its first 20 ms.
const START_LEAD_PER_LOOP_NS: u64 = 150_000;

/// Failures of one node further apart than this do not grow its restart backoff.
const BACKOFF_RESET_S: f64 = 10.0;

pub(super) struct Supervisor<'a> {
    spec: &'a LaunchSpec,
    cfg_path: PathBuf,
    run_id: String,
    tx: Sender<Line>,
    rx: Receiver<Line>,
    pub(super) procs: Vec<NodeProc>,
    t0: u64,
    pub(super) restarts: BTreeMap<&'static str, u32>,
    pub(super) restart_log: Vec<Restart>,
    pub(super) injected: Vec<InjectedFault>,
    pub(super) ended: Vec<EndedGeneration>,
    /// What removing dead nodes' resources could not do (summary.json `cleanup_failures`).
    pub(super) cleanup_failures: Vec<String>,
    /// The two-site link and its bridges, watched with the nodes (`--link`).
    pub(super) link: Option<crate::link::LinkRun>,
    /// What the recorder wrote and cost, once it has finished.
    pub(super) recording: Option<crate::replay::RecordingStats>,
    /// `graph.hang_timeout_s`, ns.
    hang_ns: u64,
}

impl<'a> Supervisor<'a> {
    pub(super) fn new(spec: &'a LaunchSpec, cfg_path: PathBuf, run_id: String) -> Self {
        let (tx, rx) = channel::<Line>();
        Self {
            spec,
            cfg_path,
            run_id,
            tx,
            rx,
            procs: Vec::new(),
            t0: 0,
            restarts: BTreeMap::new(),
            restart_log: Vec::new(),
            injected: Vec::new(),
            ended: Vec::new(),
            cleanup_failures: Vec::new(),
            link: None,
            recording: None,
            hang_ns: (spec.scenario.graph.hang_timeout_s * 1e9) as u64,
        }
    }

    /// Keep, and print, what a cleanup of dead nodes could not do.
    pub(super) fn note_cleanup(&mut self, outcome: Result<crate::ipc::Cleanup, crate::ipc::ResourceError>) {
        let failed = super::warn_cleanup(outcome);
        self.cleanup_failures.extend(failed);
    }

    fn elapsed_s(&self) -> f64 {
        if self.t0 == 0 {
            0.0
        } else {
            now_ns().saturating_sub(self.t0) as f64 * 1e-9
        }
    }

    pub(super) fn write_pids(&self) -> Result<(), LaunchError> {
        let pids: BTreeMap<&str, u32> = self.procs.iter().map(|p| (p.role.name(), p.child.id())).collect();
        let history: Vec<Value> = self
            .restart_log
            .iter()
            .map(|r| json!({ "node": r.node, "generation": r.generation }))
            .collect();
        rundir::write_json(
            &self.spec.out_dir.join("pids.json"),
            &json!({ "launcher": std::process::id(), "nodes": pids, "run_id": &self.run_id, "restarts": history, "all": self.all_pids() }),
        )?;
        Ok(())
    }

    /// Every node pid this launcher ever started (for leftover checks).
    fn all_pids(&self) -> Vec<u32> {
        let path = self.spec.out_dir.join("pids.json");
        let mut all: Vec<u32> = std::fs::read_to_string(path)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|v| {
                v["all"]
                    .as_array()
                    .map(|a| a.iter().filter_map(|p| p.as_u64().map(|p| p as u32)).collect())
            })
            .unwrap_or_default();
        for p in &self.procs {
            if !all.contains(&p.child.id()) {
                all.push(p.child.id());
            }
        }
        all
    }

    pub(super) fn spawn(&self, role: Role, generation: u32) -> Result<NodeProc, LaunchError> {
        let dir = &self.spec.out_dir;
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join(format!("{}.log", role.name())))?;
        let mut child = crate::link::node_command(
            self.spec.link.as_ref(),
            &self.spec.exe,
            &self.run_id,
            role,
            &self.cfg_path,
        )
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log))
        .spawn()
        .map_err(|source| LaunchError::Spawn {
            role: role.name(),
            exe: self.spec.exe.display().to_string(),
            source,
        })?;
        let stdout = child.stdout.take().expect("piped");
        let tx = self.tx.clone();
        std::thread::spawn(move || {
            watchdog_priority();
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send((role, generation, Some(line), now_ns())).is_err() {
                    return;
                }
            }
            let _ = tx.send((role, generation, None, now_ns()));
        });
        let stdin = child.stdin.take();
        Ok(NodeProc {
            role,
            generation,
            child,
            stdin,
            state: NodeState::Starting,
            last_heartbeat_ns: now_ns(),
            cpu_at_beat: 0,
            spun_silent_ns: None,
            output_closed: false,
            last_totals: Totals::default(),
            reaped: None,
        })
    }

    fn send_line(p: &mut NodeProc, line: ToNode) -> Result<(), LaunchError> {
        let Some(stdin) = p.stdin.as_mut() else { return Ok(()) };
        crate::control::write_line(stdin, &line).map_err(|e| LaunchError::NodeFailed {
            role: p.role.name(),
            detail: format!("cannot send `{line}`: {e}"),
        })
    }

    fn proc_mut(&mut self, role: Role) -> &mut NodeProc {
        self.procs
            .iter_mut()
            .find(|p| p.role == role)
            .expect("every role has a process")
    }

    pub(super) fn supervise(&mut self, observer: &mut dyn Observer) -> Result<(), LaunchError> {
        let _watchdog = WatchdogPriority::raise();
        let spec = self.spec;
        let dir = spec.out_dir.clone();
        // Handshake: every node connected before the first message.
        let ready_by = now_ns() + 60_000_000_000;
        while self.procs.iter().any(|p| p.state == NodeState::Starting) {
            if crate::ipc::stop_requested() {
                return Err(LaunchError::Interrupted(dir));
            }
            if now_ns() > ready_by {
                let missing: Vec<_> = self
                    .procs
                    .iter()
                    .filter(|p| p.state == NodeState::Starting)
                    .map(|p| p.role.name())
                    .collect();
                return Err(LaunchError::Timeout {
                    secs: 60,
                    what: format!("READY from {}", missing.join(", ")),
                });
            }
            for p in self.procs.iter_mut() {
                if let Some(status) = p.exited() {
                    return Err(LaunchError::NodeFailed {
                        role: p.role.name(),
                        detail: format!("exited ({status}) before it was ready{}", last_log_line(&dir, p.role)),
                    });
                }
            }
            match self.rx.recv_timeout(Duration::from_millis(50)) {
                Ok((role, gen, Some(line), _)) if FromNode::parse(&line) == Ok(FromNode::Ready) => {
                    let p = self.proc_mut(role);
                    if p.generation == gen {
                        p.state = NodeState::Running;
                    }
                }
                Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => unreachable!("the supervisor holds a sender"),
            }
        }
        // Real time starts a little ahead so every node is waiting when it
        // does, every loop's ports connected (about 60-100 us a loop for
        // the controller on the development VM); a two-machine ground
        // starts when its vehicle does.
        let lead = self.link.as_ref().map_or(START_LEAD_NS, |l| l.start_lead_ns())
            + spec.loops.count() as u64 * START_LEAD_PER_LOOP_NS;
        let peer_t0 = match self.link.as_mut() {
            Some(l) => l.peer_start()?,
            None => None,
        };
        self.t0 = peer_t0.unwrap_or_else(|| now_ns() + lead);
        let t0 = self.t0;
        for p in self.procs.iter_mut() {
            Self::send_line(p, ToNode::Start { t0_ns: t0, epoch: 0 })?;
            p.last_heartbeat_ns = t0;
        }
        if let Some(l) = self.link.as_mut() {
            l.started(t0)?;
        }
        let mut peer_ended = false;
        let budget_s = match spec.clock {
            Clock::Wall => spec.scenario.duration_s * 2.0 + 30.0,
            Clock::Sim => spec.scenario.duration_s * 5.0 + 60.0,
        };
        let hang_ns = self.hang_ns;
        let ticks = spec.scenario.ticks().max(1) as f64;
        let mut faults: Vec<Fault> = spec.faults.clone();
        faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let mut next_fault = 0;
        while self.procs.iter().any(|p| p.state != NodeState::Done) {
            if crate::ipc::stop_requested() {
                return Err(LaunchError::Interrupted(dir));
            }
            if self.elapsed_s() > budget_s {
                return Err(LaunchError::Timeout {
                    secs: budget_s as u64,
                    what: "the run to finish".into(),
                });
            }
            // Lines from the nodes, for up to 20 ms.
            let deadline = now_ns() + 20_000_000;
            while let Ok(line) = self
                .rx
                .recv_timeout(Duration::from_nanos(deadline.saturating_sub(now_ns())))
            {
                self.take_line(line, observer, ticks)?;
                if now_ns() >= deadline {
                    break;
                }
            }
            // The plant is the run: once it is done, so are the others (a
            // controller waiting for a sample that will never come stops now).
            // (A two-machine ground has no plant: its vehicle says when.)
            if peer_ended
                || self
                    .procs
                    .iter()
                    .any(|p| p.role == Role::Plant && p.state == NodeState::Done)
            {
                for p in self.procs.iter_mut().filter(|p| p.state != NodeState::Done) {
                    if p.stdin.is_some() {
                        let _ = Self::send_line(p, ToNode::Stop);
                        p.stdin.take();
                    }
                }
            }
            // Failures: exits without DONE, and hangs. A hang is judged on
            // every line that arrived before `now` (each stamped by its
            // reader on arrival): a launcher that a busy machine kept from
            // running reads the queued heartbeats first, and a node is hung
            // only if it really printed nothing for the timeout.
            let now = now_ns();
            while let Ok(line) = self.rx.try_recv() {
                self.take_line(line, observer, ticks)?;
            }
            let mut failed = Vec::new();
            let mut silent = Vec::new();
            for (i, p) in self.procs.iter_mut().enumerate() {
                if p.state == NodeState::Done {
                    continue;
                }
                match p.exited() {
                    // Judged only once all its output is read: a node prints
                    // DONE and exits, and that DONE may still be in the pipe.
                    Some(status) if p.output_closed => {
                        failed.push((p.role, format!("exited ({status}){}", last_log_line(&dir, p.role))))
                    }
                    Some(_) => {}
                    None if p.state == NodeState::Running
                        && now.saturating_sub(p.last_heartbeat_ns) > hang_ns
                        && !starved(p.child.id(), p.cpu_at_beat, now.saturating_sub(p.last_heartbeat_ns)) =>
                    {
                        silent.push(i)
                    }
                    None => {}
                }
            }
            // Of several silent nodes, one hung and starved the others: a
            // node spinning at SCHED_FIFO keeps every node of its priority
            // or below on its CPU from running (a stalled controller, the
            // sampler beside it). The hung one is the one whose CPU time
            // grew while it was silent, else the one silent longest. Only
            // it is killed; the others get a fresh timeout from now.
            // (One that spun through a silence it has since ended comes first.)
            let spun_through = (0..self.procs.len())
                .filter(|&i| self.procs[i].state == NodeState::Running)
                .max_by_key(|&i| self.procs[i].spun_silent_ns.unwrap_or(0))
                .filter(|&i| self.procs[i].spun_silent_ns.is_some());
            let culprit = spun_through.or_else(|| {
                silent.iter().copied().max_by_key(|&i| {
                    let p = &self.procs[i];
                    let spun = cpu_ticks(p.child.id()).saturating_sub(p.cpu_at_beat);
                    (spun, std::cmp::Reverse(p.last_heartbeat_ns))
                })
            });
            if let Some(c) = culprit {
                let silent_s = self.procs[c].spun_silent_ns.unwrap_or(hang_ns) as f64 * 1e-9;
                for p in self.procs.iter_mut() {
                    p.spun_silent_ns = None;
                }
                for &i in &silent {
                    self.procs[i].last_heartbeat_ns = now;
                }
                let p = &mut self.procs[c];
                p.kill();
                failed.push((p.role, format!("{HUNG}: no heartbeat for {silent_s:.1} s")));
            }
            for (role, reason) in failed {
                self.handle_failure(role, reason)?;
            }
            let at = self.elapsed_s();
            if let Some(link) = self.link.as_mut() {
                let poll = link.supervise(at, &spec.scenario.graph)?;
                if poll.restarted > 0 {
                    *self.restarts.entry("bridge").or_insert(0) += poll.restarted;
                }
                peer_ended |= poll.peer_ended;
            }
            // Faults due now.
            while next_fault < faults.len() && self.elapsed_s() >= faults[next_fault].at_s {
                self.inject(&faults[next_fault])?;
                next_fault += 1;
            }
            let status = GraphStatus {
                run_id: &self.run_id,
                elapsed_s: self.elapsed_s(),
                pids: self.procs.iter().map(|p| (p.role.name(), p.child.id())).collect(),
                restarts: &self.restarts,
                faults_injected: &self.injected,
            };
            observer.poll(&status).map_err(LaunchError::Aborted)?;
        }
        observer.progress(1.0);
        Ok(())
    }

    /// One line from a node: a sign of life, and what it says.
    fn take_line(
        &mut self,
        (role, gen, line, arrived_ns): Line,
        observer: &mut dyn Observer,
        ticks: f64,
    ) -> Result<(), LaunchError> {
        let (t0, hang_ns) = (self.t0, self.hang_ns);
        let p = self.proc_mut(role);
        if p.generation != gen {
            return Ok(());
        }
        let Some(line) = line else {
            p.output_closed = true;
            return Ok(());
        };
        // A FIFO node spinning on a CPU can keep even the watchdog from
        // running there until it stops (the kernel throttles all real-time
        // threads of a CPU together): the silence is then seen only when
        // its next line arrives, and it was a hang if the node spun through it.
        let cpu = cpu_ticks(p.child.id());
        let silent_ns = arrived_ns.saturating_sub(p.last_heartbeat_ns);
        let spun_ns = cpu.saturating_sub(p.cpu_at_beat).saturating_mul(ns_per_tick());
        if p.state == NodeState::Running && silent_ns > hang_ns && spun_ns >= silent_ns / 2 {
            p.spun_silent_ns = Some(silent_ns);
        }
        p.last_heartbeat_ns = p.last_heartbeat_ns.max(arrived_ns);
        p.cpu_at_beat = cpu;
        match FromNode::parse(&line) {
            Ok(FromNode::Done) => p.state = NodeState::Done,
            Ok(FromNode::Ready) if p.state == NodeState::Starting => {
                p.state = NodeState::Running;
                let epoch = p.generation;
                Self::send_line(p, ToNode::Start { t0_ns: t0, epoch })?;
                let at = self.elapsed_s();
                if let Some(r) = self.restart_log.iter_mut().rev().find(|r| r.node == role) {
                    r.restarted_at_s = Some(at);
                }
            }
            // Any line is a sign of life (counted above).
            // (PEER-* come from bridges, never from graph nodes.)
            Ok(FromNode::Ready | FromNode::Writing | FromNode::PeerStarted { .. } | FromNode::PeerEnded) => {}
            Ok(FromNode::Progress { tick }) => observer.progress((tick as f64 / ticks).min(1.0)),
            Ok(msg @ FromNode::Heartbeat(hb)) => {
                p.last_totals = hb.totals;
                observer.line(role, &msg);
            }
            Ok(msg @ FromNode::Latency(_)) => observer.line(role, &msg),
            // Not a control line (a stray print): the control plane ignores it.
            Err(_) => {}
        }
        Ok(())
    }

    fn handle_failure(&mut self, role: Role, reason: String) -> Result<(), LaunchError> {
        let graph = &self.spec.scenario.graph;
        let done = self.restarts.get(role.name()).copied().unwrap_or(0);
        let generation = self.proc_mut(role).generation + 1;
        let at = self.elapsed_s();
        self.restart_log.push(Restart {
            node: role,
            failed_at_s: at,
            reason: reason.clone(),
            restarted_at_s: None,
            generation,
        });
        if role == Role::Plant {
            return Err(LaunchError::NodeFailed {
                role: "plant",
                detail: format!("{reason}; the plant is the vehicle: the run ends"),
            });
        }
        if graph.restart == RestartPolicy::Never {
            return Err(LaunchError::NodeFailed {
                role: role.name(),
                detail: format!("{reason} (restart policy: never)"),
            });
        }
        if done >= graph.max_restarts {
            return Err(LaunchError::NodeFailed {
                role: role.name(),
                detail: format!("{reason}; gave up after {done} restarts (graph.max_restarts)"),
            });
        }
        // Backoff doubles with each failure of the same node in the last
        // BACKOFF_RESET_S: a node that keeps crashing waits longer, one that
        // ran well since starts over.
        let in_a_row = self
            .restart_log
            .iter()
            .rev()
            .filter(|r| r.node == role)
            .skip(1)
            .take_while(|r| at - r.failed_at_s < BACKOFF_RESET_S)
            .count() as u32;
        std::thread::sleep(Duration::from_secs_f64(
            graph.restart_backoff_s * f64::from(1u32 << in_a_row.min(10)),
        ));
        self.note_cleanup(crate::ipc::cleanup_dead_nodes());
        let fresh = self.spawn(role, generation)?;
        let old = self.proc_mut(role);
        old.kill();
        let ended = EndedGeneration {
            node: role,
            generation: old.generation,
            totals: old.last_totals,
            cpu_s: old.reaped.map(|(_, cpu)| cpu).unwrap_or(0.0),
        };
        *old = fresh;
        self.ended.push(ended);
        *self.restarts.entry(role.name()).or_insert(0) += 1;
        self.write_pids()?;
        Ok(())
    }

    fn inject(&mut self, f: &Fault) -> Result<(), LaunchError> {
        let at = self.elapsed_s();
        match f.kind {
            FaultKind::Kill { node } => {
                let p = self.proc_mut(node);
                // SAFETY: signalling a child we spawned and have not reaped.
                unsafe { libc::kill(p.child.id() as i32, libc::SIGKILL) };
            }
            FaultKind::StallController { ms } => {
                Self::send_line(self.proc_mut(Role::Controller), ToNode::Stall { ms })?
            }
            FaultKind::DropCommand => Self::send_line(self.proc_mut(Role::Controller), ToNode::DropCommand)?,
            FaultKind::NanSample => Self::send_line(self.proc_mut(Role::Sampler), ToNode::NanSample)?,
            FaultKind::LinkDown { ms } => crate::link::take_link_down(&self.run_id, ms),
            FaultKind::KillBridge { site } => {
                if let Some(link) = self.link.as_mut() {
                    link.kill_bridge(site);
                }
            }
        }
        self.injected.push(InjectedFault {
            kind: f.kind,
            fault: f.kind.label(),
            planned_at_s: f.at_s,
            injected_at_s: at,
            detected_at_s: None,
            detected_by: None,
        });
        Ok(())
    }
}

/// The node's last stderr line, to say why it died.
fn last_log_line(dir: &Path, role: Role) -> String {
    rundir::last_log_line(&dir.join(format!("{}.log", role.name())))
}

/// Stop every node: close stdin (a node stops when it does), then SIGTERM,
/// then SIGKILL for any that will not go.
pub(super) fn teardown(procs: &mut [NodeProc], ended_cleanly: bool) {
    for p in procs.iter_mut() {
        p.stdin.take();
    }
    let grace = if ended_cleanly {
        Duration::from_secs(5)
    } else {
        Duration::from_secs(2)
    };
    let start = std::time::Instant::now();
    let mut termed = false;
    loop {
        let alive: Vec<_> = procs
            .iter_mut()
            .filter_map(|p| matches!(p.child.try_wait(), Ok(None)).then_some(p))
            .collect();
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
