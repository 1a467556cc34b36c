//! The launcher: writes the node configuration, spawns the plant, sampler
//! and controller processes and hands them to the supervisor
//! (`supervisor.rs`), which performs the start handshake, watches them,
//! restarts a failed sampler or controller, injects [`Fault`]s and tears the
//! graph down (no process and no iceoryx2 resource of the run is left
//! behind); `merge.rs` then gathers each node's report into the run's typed
//! summary.json ([`GraphSummary`]). With a two-site link the supervisor
//! also watches the bridges ([`crate::link::LinkRun`]); a machine that is
//! one site of two spawns only its site's nodes, and the ground of such a
//! run enters through [`launch_ground`].
//!
//! ```no_run
//! use selftrig_runtime::ipc::{Clock, WaitMode};
//! use selftrig_runtime::launch::{launch, LaunchSpec};
//! use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
//! use selftrig_runtime::scenario::Scenario;
//!
//! let scenario = Scenario::load("paper-helix").unwrap();
//! let policy = PolicySpec::resolve(&scenario, &PolicyOverrides::default()).unwrap();
//! let spec = LaunchSpec {
//!     scenario,
//!     policy,
//!     clock: Clock::Sim,
//!     wait: WaitMode::Block,
//!     rt: Default::default(),
//!     out_dir: "runs/example".into(),
//!     exe: "target/release/selftrig".into(),
//!     faults: Vec::new(),
//!     record_trajectory: true,
//!     record: true,
//!     machine: None,
//!     loops: Default::default(),
//!     link: None,
//! };
//! let out = launch(&spec, &mut |_fraction| {}).unwrap();
//! println!("{} samples, {} messages", out.summary.core.samples, out.summary.facts.messages.total);
//! ```

mod faults;
mod merge;
mod supervisor;

pub use faults::{Fault, FaultKind, FaultParseError, InjectedFault};
pub use supervisor::{EndedGeneration, Restart};

use crate::clock::now_ns;
use crate::control::FromNode;
use crate::ipc::{Clock, NodeConfig, Role, WaitMode};
use crate::policy::PolicySpec;
use crate::rt::RtRequest;
use crate::rundir;
use crate::scenario::Scenario;
use crate::summary::GraphSummary;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use supervisor::{teardown, Supervisor};

/// One graph run.
#[derive(Debug, Clone)]
pub struct LaunchSpec {
    /// What to fly.
    pub scenario: Scenario,
    /// The trigger policy.
    pub policy: PolicySpec,
    /// Lockstep or real time.
    pub clock: Clock,
    /// How nodes wait for messages.
    pub wait: WaitMode,
    /// RT placement per node name.
    pub rt: BTreeMap<String, RtRequest>,
    /// The run directory.
    pub out_dir: PathBuf,
    /// The `selftrig` binary that runs `selftrig node <role>`.
    pub exe: PathBuf,
    /// Faults to inject, at wall times since the start.
    pub faults: Vec<Fault>,
    /// Keep every tick and activation in trajectory.csv and samples.csv (false
    /// for long soaks: statistics only, flat memory).
    pub record_trajectory: bool,
    /// Record the run for `selftrig replay` (`DIR/record/`, see
    /// [`crate::replay`]); `--no-record` turns it off.
    pub record: bool,
    /// The machine's wake-up floor, probed before the run (summary.json `machine`).
    pub machine: Option<crate::probe::MachineFloor>,
    /// How many loops the graph hosts (`--loops`) and what each flies.
    pub loops: crate::loops::LoopSpec,
    /// Split the graph across two sites with a bridge each: two network
    /// namespaces here joined by a shaped link (`--link`), or this machine
    /// as one site of two (`--site`); see [`crate::link`].
    pub link: Option<crate::link::LinkSpec>,
}

impl LaunchSpec {
    /// Whether this run is recorded: when asked, and every site is here (a
    /// `--site` run's other half, on another machine, is not).
    pub fn records(&self) -> bool {
        self.record && !matches!(self.link, Some(crate::link::LinkSpec::Remote(_)))
    }
}

#[derive(Debug, thiserror::Error)]
/// Why a graph run failed.
pub enum LaunchError {
    #[error("cannot start the {role} process ({exe}): {source}")]
    /// A node process could not be started.
    Spawn {
        /// The node.
        role: &'static str,
        /// The binary it ran.
        exe: String,
        /// Why the spawn failed.
        source: std::io::Error,
    },
    /// A node failed and could not (or may not) be restarted.
    #[error("{role} process failed: {detail}")]
    NodeFailed {
        /// The node.
        role: &'static str,
        /// What happened and what the supervisor did.
        detail: String,
    },
    /// The handshake or the run took too long.
    #[error("timed out after {secs} s waiting for {what}")]
    Timeout {
        /// How long it waited, s.
        secs: u64,
        /// What it waited for.
        what: String,
    },
    #[error("run interrupted; partial results kept in {0} (marked incomplete)")]
    /// SIGINT/SIGTERM reached the launcher.
    Interrupted(PathBuf),
    #[error("{0}")]
    /// An observer stopped the run (a soak check failed).
    Aborted(String),
    #[error("{0}")]
    /// A run-directory file could not be written.
    Io(#[from] std::io::Error),
    #[error("reading node results: {0}")]
    /// A node report was missing or unreadable.
    Report(String),
    #[error("link: {0}")]
    /// The two-site link could not be set up (see [`crate::link`]).
    Link(String),
    #[error("{0}")]
    /// The link key is missing, unusable or not the other site's (bad
    /// input: exit 2 at the CLI).
    LinkKey(String),
}

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct LaunchOutcome {
    /// What was written to summary.json.
    pub summary: GraphSummary,
    /// The last process id of each node.
    pub pids: BTreeMap<String, u32>,
    /// The run id.
    pub run_id: String,
}

/// What the supervisor knows about the live graph, for observers.
pub struct GraphStatus<'a> {
    /// The run id.
    pub run_id: &'a str,
    /// Wall time since the start, s.
    pub elapsed_s: f64,
    /// Live process id of each node.
    pub pids: BTreeMap<&'static str, u32>,
    /// Restarts per node so far.
    pub restarts: &'a BTreeMap<&'static str, u32>,
    /// Faults injected so far.
    pub faults_injected: &'a [InjectedFault],
}

/// Hooks into a running graph (progress bars, soak checks).
pub trait Observer {
    /// The plant advanced to `_fraction` of the run.
    fn progress(&mut self, _fraction: f64) {}
    /// A heartbeat or latency report a node printed.
    fn line(&mut self, _role: Role, _msg: &FromNode) {}
    /// Called about every 20 ms; an Err aborts the run with that message.
    fn poll(&mut self, _status: &GraphStatus) -> Result<(), String> {
        Ok(())
    }
}

struct ProgressOnly<'a>(&'a mut dyn FnMut(f64));

impl Observer for ProgressOnly<'_> {
    fn progress(&mut self, f: f64) {
        (self.0)(f)
    }
}

/// A short id unique on this machine for the launcher's lifetime.
pub fn new_run_id() -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!(
        "{}-{}-{}",
        std::process::id(),
        now_ns() % 1_000_000_000,
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// Print what a cleanup of dead nodes could not do, as warnings; returns it
/// as lines for the run's record.
pub fn warn_cleanup(outcome: Result<crate::ipc::Cleanup, crate::ipc::ResourceError>) -> Vec<String> {
    let failures = match outcome {
        Ok(c) => c.failed,
        Err(e) => vec![e.to_string()],
    };
    for f in &failures {
        eprintln!("warning: iceoryx2 cleanup: {f}");
    }
    failures
}

/// Run the graph once. `progress(fraction)` is called as the plant advances.
pub fn launch(spec: &LaunchSpec, progress: &mut dyn FnMut(f64)) -> Result<LaunchOutcome, LaunchError> {
    launch_observed(spec, &mut ProgressOnly(progress))
}

/// Spawn `roles`, supervise them to the end of the run, tear them down,
/// then stop the link; the supervisor keeps what happened.
fn supervised<'a>(
    spec: &'a LaunchSpec,
    cfg_path: PathBuf,
    run_id: &str,
    link: Option<crate::link::LinkRun>,
    roles: &[Role],
    observer: &mut dyn Observer,
) -> (
    Supervisor<'a>,
    Result<(), LaunchError>,
    Option<crate::summary::LinkSummary>,
) {
    let mut sup = Supervisor::new(spec, cfg_path, run_id.to_string());
    sup.link = link;
    let mut result = Ok(());
    // Subscribed before any node exists: the record misses no message. A
    // `--link` run's bridges exist already, but publish only what the
    // nodes send them.
    let recorder = if spec.records() {
        let tick = std::time::Duration::from_secs_f64(spec.scenario.control.dt_s);
        // Under SCHED_FIFO (just below them) only when every node is.
        let fifo = Role::ALL.iter().all(|r| {
            spec.rt
                .get(r.name())
                .and_then(|q| q.fifo_priority)
                .is_some_and(|p| p > 1)
        });
        // Both sites of a `--link` run are here: the vehicle's services
        // (what the sampler read, what the plant got) and the ground's
        // (what the controller got and sent) are both recorded.
        let (local, ground) = match &spec.link {
            Some(crate::link::LinkSpec::Shaped(_)) => (
                crate::link::Site::Vehicle.local_run_id(run_id),
                Some(crate::link::Site::Ground.local_run_id(run_id)),
            ),
            _ => (run_id.to_string(), None),
        };
        match crate::replay::MessageRecorder::start(&local, ground.as_deref(), &spec.loops, &spec.out_dir, tick, fifo) {
            Ok(r) => Some(r),
            Err(e) => {
                result = Err(LaunchError::Report(e.to_string()));
                None
            }
        }
    } else {
        None
    };
    for &role in roles {
        if result.is_err() {
            break;
        }
        match sup.spawn(role, 0) {
            Ok(p) => sup.procs.push(p),
            Err(e) => result = Err(e),
        }
    }
    if let (Ok(()), Err(e)) = (&result, sup.write_pids()) {
        result = Err(e);
    }
    if result.is_ok() {
        result = sup.supervise(observer);
    }
    teardown(&mut sup.procs, result.is_ok());
    if let Some(r) = recorder {
        match (r.finish(), &result) {
            (Ok(stats), _) => sup.recording = Some(stats),
            (Err(e), Ok(())) => result = Err(LaunchError::Report(format!("recording: {e}"))),
            (Err(_), Err(_)) => {}
        }
    }
    let link = sup.link.take().map(crate::link::LinkRun::finish);
    sup.note_cleanup(crate::ipc::cleanup_dead_nodes());
    (sup, result, link)
}

/// Run the graph once, reporting to `observer`.
pub fn launch_observed(spec: &LaunchSpec, observer: &mut dyn Observer) -> Result<LaunchOutcome, LaunchError> {
    crate::ipc::install_stop_handlers();
    std::fs::create_dir_all(&spec.out_dir)?;
    let dir = &spec.out_dir;
    // A directory without summary.json is not a complete run.
    for stale in [rundir::SUMMARY_FILE, "INCOMPLETE.json"] {
        let _ = std::fs::remove_file(dir.join(stale));
    }
    for i in 0..spec.loops.count() {
        std::fs::create_dir_all(spec.loops.dir(dir, i))?;
    }
    let run_id = new_run_id();
    let cfg = NodeConfig {
        run_id: run_id.clone(),
        out_dir: dir.clone(),
        scenario_toml: toml::to_string(&spec.scenario).map_err(|e| LaunchError::Report(e.to_string()))?,
        policy: spec.policy,
        clock: spec.clock,
        wait: spec.wait,
        rt: spec.rt.clone(),
        record_trajectory: spec.record_trajectory,
        record: spec.records(),
        loops: spec.loops,
    };
    let cfg_path = dir.join("node-config.json");
    rundir::write_json(&cfg_path, &cfg)?;
    let link = crate::link::LinkRun::start(spec, &cfg, &cfg_path, &run_id)?;
    let roles = spec.link.as_ref().map_or(&Role::ALL[..], |l| l.local_roles());
    let (mut sup, result, link) = supervised(spec, cfg_path, &run_id, link, roles, observer);
    let pids: BTreeMap<String, u32> = sup
        .procs
        .iter()
        .map(|p| (p.role.name().to_string(), p.child.id()))
        .collect();
    match result {
        Ok(()) => {
            let mut summary = merge::merge_reports(spec, &pids, &run_id, &mut sup)?;
            link.into_iter().for_each(|l| crate::link::attach(&mut summary, l));
            if let Some(stats) = sup.recording.take() {
                let r = merge::recording_summary(&stats, &summary.facts);
                if r.unrecorded > 0 {
                    eprintln!(
                        "warning: the record misses {} published messages (the recorder fell a buffer behind): it will not replay",
                        r.unrecorded
                    );
                }
                summary.facts.recording = Some(r);
            }
            rundir::write_json(&dir.join(rundir::SUMMARY_FILE), &summary)?;
            Ok(LaunchOutcome { summary, pids, run_id })
        }
        Err(e) => Err(incomplete(dir, &run_id, &sup, e)),
    }
}

/// Mark a failed run's directory incomplete (`INCOMPLETE.json`: the error
/// and what the supervisor did); returns the error.
fn incomplete(dir: &std::path::Path, run_id: &str, sup: &Supervisor, e: LaunchError) -> LaunchError {
    let extras = json!({
        "restarts": sup.restarts,
        "restart_log": sup.restart_log,
        "faults": sup.injected,
        "ended_generations": sup.ended,
    });
    let _ = rundir::write_json(
        &dir.join("INCOMPLETE.json"),
        &json!({ "error": e.to_string(), "run_id": run_id, "supervisor": extras }),
    );
    e
}

/// The ground of a two-machine run (`selftrig run --site ground`).
#[derive(Debug, Clone)]
pub struct GroundSpec {
    /// Where the vehicle is and how long to wait for it.
    pub remote: crate::link::RemoteSite,
    /// The run directory.
    pub out_dir: PathBuf,
    /// The `selftrig` binary.
    pub exe: PathBuf,
    /// Faults to inject here (the controller's, this site's bridge's).
    pub faults: Vec<Fault>,
}

/// Real-time placement of the nodes for a scenario and wait mode (the
/// ground learns both from the vehicle's offer), or why not.
pub type PlaceNodes<'a> = dyn Fn(&Scenario, WaitMode) -> Result<BTreeMap<String, RtRequest>, String> + 'a;

/// What the ground of a two-machine run did.
#[derive(Debug, Clone)]
pub struct GroundOutcome {
    /// The run it joined.
    pub run_id: String,
    /// What the vehicle asked for.
    pub scenario: Scenario,
    /// Its policy.
    pub policy: PolicySpec,
    /// The controller's report (also sent to the vehicle).
    pub controller: crate::ipc::NodeReport,
    /// Its bridge's view of the link.
    pub link: crate::summary::LinkSummary,
    /// Restarts of the controller and this site's bridge.
    pub restarts: BTreeMap<&'static str, u32>,
}

/// Join the run a vehicle offers and serve it as its ground: the bridge
/// finds the offer, the controller is configured from it, started when the
/// vehicle starts and stopped when it ends; its report goes back to the
/// vehicle, whose summary.json holds the merged run. This directory keeps
/// the ground's own records. `rt` places the controller on this machine,
/// for the scenario and wait mode the vehicle offers.
pub fn launch_ground(
    g: &GroundSpec,
    rt: &PlaceNodes<'_>,
    observer: &mut dyn Observer,
) -> Result<GroundOutcome, LaunchError> {
    crate::ipc::install_stop_handlers();
    std::fs::create_dir_all(&g.out_dir)?;
    let _ = std::fs::remove_file(g.out_dir.join("INCOMPLETE.json"));
    let (link, offer) = crate::link::LinkRun::join(&g.remote, &g.exe, &g.out_dir)?;
    let scenario = Scenario::parse(&offer.config.scenario_toml, "the vehicle's offer")
        .map_err(|e| LaunchError::Link(format!("the vehicle's scenario: {e}")))?;
    let wait = offer.config.wait;
    let rt = rt(&scenario, wait).map_err(LaunchError::Link)?;
    let spec = LaunchSpec {
        scenario: scenario.clone(),
        policy: offer.config.policy,
        clock: Clock::Wall,
        wait,
        rt: rt.clone(),
        out_dir: g.out_dir.clone(),
        exe: g.exe.clone(),
        faults: g.faults.clone(),
        record_trajectory: offer.config.record_trajectory,
        record: false,
        machine: None,
        loops: offer.config.loops,
        link: Some(crate::link::LinkSpec::Remote(g.remote.clone())),
    };
    for i in 0..spec.loops.count() {
        std::fs::create_dir_all(spec.loops.dir(&g.out_dir, i))?;
    }
    let run_id = offer.run_id.clone();
    let cfg = NodeConfig {
        run_id: crate::link::Site::Ground.local_run_id(&run_id),
        out_dir: g.out_dir.clone(),
        rt,
        ..offer.config
    };
    let cfg_path = g.out_dir.join("node-config.json");
    rundir::write_json(
        &crate::link::site_config_path(&cfg_path, crate::link::Site::Ground),
        &cfg,
    )?;
    let (sup, result, link) = supervised(
        &spec,
        cfg_path,
        &run_id,
        Some(link),
        crate::link::Site::Ground.roles(),
        observer,
    );
    if let Err(e) = result {
        return Err(incomplete(&g.out_dir, &run_id, &sup, e));
    }
    let path = g.out_dir.join("controller.json");
    let controller = std::fs::read_to_string(&path)
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
        .map_err(|e| LaunchError::Report(format!("{}: {e}", path.display())))?;
    Ok(GroundOutcome {
        run_id,
        scenario,
        policy: spec.policy,
        controller,
        link: link.expect("a ground run has a link"),
        restarts: sup.restarts.clone(),
    })
}
