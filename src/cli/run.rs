//! `selftrig run`: the process graph (plant, sampler, controller as three OS
//! processes over iceoryx2), in lockstep sim time or in real time.

use super::common::{CliError, LoopOpts};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use selftrig_runtime::ipc::{Clock, Role, WaitMode};
use selftrig_runtime::launch::{launch, Fault, LaunchSpec};
use selftrig_runtime::link::{LinkSpec, Site};
use selftrig_runtime::loops::LoopSpec;
use selftrig_runtime::policy::PolicySpec;
use selftrig_runtime::probe::{self, MachineFloor, ProbeSpec};
use selftrig_runtime::rt::{available_cpus, RtRequest};
use selftrig_runtime::scenario::{GraphSection, NodeRtSection, PolicyKind, Scenario, MAX_COMMAND_LATENCY_US};
use selftrig_runtime::summary::GraphSummary;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

// `ClockArg` and `WaitArg` are the CLI copies of `ipc::Clock` and
// `ipc::WaitMode`. Those two could take the scenario enums' treatment
// (`#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]`, help texts via
// `value(help)`) in runtime/src/ipc/mod.rs, which another change owns; until
// then the conversions below are the only places the copies meet.

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockArg {
    /// Lockstep virtual time: deterministic, faster than real time.
    Sim,
    /// Real time against absolute deadlines.
    Wall,
}

/// `--wait`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WaitArg {
    /// Sleep until an iceoryx2 event wakes the node (no CPU between samples).
    Block,
    /// Busy-poll in sampler and controller (lowest latency; needs a core each).
    Busy,
}

/// Real-time setup of the node processes.
#[derive(Debug, Clone, Default, Args)]
pub struct RtArgs {
    /// CPU for the plant process [default: 0 in wall clock].
    #[arg(long, value_name = "CPU")]
    pub cpu_plant: Option<usize>,
    /// CPU for the sampler process [default: 1 in wall clock].
    #[arg(long, value_name = "CPU")]
    pub cpu_sampler: Option<usize>,
    /// CPU for the controller process [default: 1 in wall clock].
    #[arg(long, value_name = "CPU")]
    pub cpu_controller: Option<usize>,
    /// SCHED_FIFO priority of sampler and controller (the plant gets +10);
    /// 0 keeps SCHED_OTHER [default: 50 in wall clock, 0 in sim].
    #[arg(long, value_name = "PRIO")]
    pub fifo_priority: Option<u8>,
    /// Do not mlockall the node processes.
    #[arg(long)]
    pub no_mlockall: bool,
    /// Hold /dev/cpu_dma_latency at 0 in every node (root; cuts wake-up latency).
    #[arg(long)]
    pub dma_latency_hold: bool,
    /// No pinning, no SCHED_FIFO, no mlockall.
    #[arg(long, conflicts_with_all = ["cpu_plant", "cpu_sampler", "cpu_controller", "fifo_priority"])]
    pub no_rt: bool,
}

/// The machine probe run before wall-clock graphs (see `runtime::probe`).
#[derive(Debug, Clone, Args)]
pub struct ProbeArgs {
    /// Do not measure the machine's wake-up floor before wall-clock runs
    /// (summary.json then has no `machine`).
    #[arg(long)]
    pub no_probe: bool,
    /// Seconds of the machine probe (a cyclictest-like loop placed as the
    /// plant), run once before the wall-clock graphs while none runs.
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    pub probe_s: f64,
}

impl ProbeArgs {
    /// The probe's duration, checked: one clear line naming the flag.
    pub fn duration(&self) -> Result<std::time::Duration, CliError> {
        let max = probe::MAX_PROBE.as_secs_f64();
        if !(self.probe_s.is_finite() && self.probe_s >= 0.01 && self.probe_s <= max) {
            return Err(CliError::Usage(format!(
                "invalid --probe-s {}: between 0.01 and {max} seconds",
                self.probe_s
            )));
        }
        Ok(std::time::Duration::from_secs_f64(self.probe_s))
    }
}

/// Measure the machine's floor placed as the plant of `rt` would be, at the
/// tick `dt_s`, for `duration`; prints the result to stderr.
pub fn probe_machine(
    rt: &BTreeMap<String, RtRequest>,
    dt_s: f64,
    duration: std::time::Duration,
) -> Result<MachineFloor, CliError> {
    let spec = ProbeSpec {
        rt: rt.get(Role::Plant.name()).copied().unwrap_or_default(),
        period_ns: (dt_s * 1e9).round() as u64,
        duration,
    };
    eprintln!(
        "probing the machine for {:.1} s (no graph runs meanwhile)",
        duration.as_secs_f64()
    );
    let floor = probe::run(&spec).map_err(|e| CliError::Run(e.to_string()))?;
    eprintln!("{}", floor.describe());
    Ok(floor)
}

#[derive(Debug, Clone, Args)]
#[command(after_help = "\
Without --policy, runs the self-triggered policy, the periodic 2 ms baseline and
periodic sampling at the self-triggered run's average rate, each in DIR/<label>/,
then prints a comparison.

Examples:
  selftrig run                                   the main job: real time, default scenario
  selftrig run --clock sim --policy periodic     lockstep, bit-identical to `selftrig sim`
  selftrig run --wait busy --dma-latency-hold    lowest latency (root)
  selftrig run --loops 8 --loops-seed 1 --scenario gusty-hover
                                                 eight vehicles in one graph, each its own gusts")]
pub struct RunArgs {
    #[command(flatten)]
    pub closed_loop: LoopOpts,
    /// Clock of the graph.
    #[arg(long, value_enum, default_value = "wall")]
    pub clock: ClockArg,
    /// How sampler and controller wait for messages.
    #[arg(long, value_enum, default_value = "block")]
    pub wait: WaitArg,
    /// Clock of the equal-average-rate periodic baseline (sim keeps the
    /// main job under a minute; its CPU and latency are then not compared).
    #[arg(long, value_enum, default_value = "sim")]
    pub equal_rate_clock: ClockArg,
    #[command(flatten)]
    pub rt: RtArgs,
    #[command(flatten)]
    pub probe: ProbeArgs,
    /// Inject a fault (repeatable): kill:controller@5s, kill:sampler@5s,
    /// stall:controller:50ms@5s, drop:command@5s, nan:sample@5s,
    /// with --link: link-down:200ms@5s, kill:bridge@5s (the vehicle's bridge;
    /// kill:bridge:ground@5s the ground's; restarted like a sampler) (times
    /// since start).
    #[arg(long, value_name = "FAULT@TIME")]
    pub inject: Vec<Fault>,
    /// Run directory [default: runs/run-<unix time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summaries as one JSON object keyed by label.
    #[arg(long)]
    pub json: bool,
    /// Do not record the run (by default every message and the plant's
    /// receipts go to DIR/record/ in iceoryx2's record format, for
    /// `selftrig replay DIR`).
    #[arg(long)]
    pub no_record: bool,
    /// Run vehicle (plant, sampler) and ground (controller) in two network
    /// namespaces joined by a veth shaped to RATE in each direction, a Zenoh
    /// bridge per site: 1mbit, 500kbit, unlimited (root, iproute2, wall clock,
    /// `--features link`).
    #[arg(long, value_name = "RATE", conflicts_with = "site")]
    pub link: Option<selftrig_runtime::link::LinkRate>,
    #[command(flatten)]
    pub site: super::link::SiteArgs,
}

impl RunArgs {
    pub fn main_job() -> Self {
        use clap::Parser;
        #[derive(Parser)]
        struct Wrapper {
            #[command(flatten)]
            args: RunArgs,
        }
        Wrapper::parse_from(["selftrig"]).args
    }
}

impl From<ClockArg> for Clock {
    fn from(c: ClockArg) -> Self {
        match c {
            ClockArg::Sim => Clock::Sim,
            ClockArg::Wall => Clock::Wall,
        }
    }
}

/// Per-node RT requests: a flag wins over the scenario's
/// `[graph.plant|sampler|controller]` `cpu` / `fifo_priority`, which win over
/// the defaults (plant CPU 0 at FIFO 60, sampler and controller CPU 1 at 50).
pub fn rt_requests_for(
    a: &RtArgs,
    graph: &GraphSection,
    clock: Clock,
    wait: WaitMode,
) -> Result<BTreeMap<String, RtRequest>, CliError> {
    let wall = clock == Clock::Wall && !a.no_rt;
    let cpus = available_cpus();
    let default_cpu = |want: usize| if wall { Some(want.min(cpus - 1)) } else { None };
    let fifo = |p: u8| {
        if p == 0 || a.no_rt || !wall {
            None
        } else {
            Some(p.min(98))
        }
    };
    let prio_of = |n: &NodeRtSection, default: u8, flag_offset: u8| {
        a.fifo_priority
            .map(|p| if p == 0 { 0 } else { p.saturating_add(flag_offset) })
            .or(n.fifo_priority)
            .unwrap_or(default)
    };
    let cpu_plant = a.cpu_plant.or(graph.plant.cpu).or(default_cpu(0));
    let mut cpu_sampler = a.cpu_sampler.or(graph.sampler.cpu).or(default_cpu(1));
    let cpu_controller = a.cpu_controller.or(graph.controller.cpu).or(default_cpu(1));
    if wait == WaitMode::Busy {
        // Busy pollers need a core each: never two on one core.
        if cpus < 2 {
            return Err(CliError::Usage(
                "--wait busy needs at least 2 CPUs: sampler and controller would busy-poll one core".into(),
            ));
        }
        if a.cpu_sampler.is_none() && graph.sampler.cpu.is_none() && cpu_sampler == cpu_controller {
            cpu_sampler = Some(0);
        }
        match (cpu_sampler, cpu_controller) {
            (Some(s), Some(c)) if s != c => {}
            (Some(s), Some(_)) => {
                return Err(CliError::Usage(format!(
                    "--wait busy: sampler and controller would both busy-poll CPU {s}; pin them apart (--cpu-sampler/--cpu-controller)"
                )))
            }
            _ => {
                return Err(CliError::Usage(
                    "--wait busy needs sampler and controller pinned to different CPUs (--cpu-sampler N --cpu-controller M)".into(),
                ))
            }
        }
    }
    // A busy poller under SCHED_FIFO would be throttled by the kernel's RT
    // limit (~50 ms stalls every second): pollers stay SCHED_OTHER.
    let poller = |n: &NodeRtSection| {
        if wait == WaitMode::Busy {
            None
        } else {
            fifo(prio_of(n, 50, 0))
        }
    };
    let req = |cpu, fifo_priority| RtRequest {
        cpu,
        fifo_priority,
        mlockall: !a.no_mlockall && !a.no_rt && wall,
        dma_latency_hold: a.dma_latency_hold,
    };
    Ok(BTreeMap::from([
        (
            Role::Plant.name().to_string(),
            req(cpu_plant, fifo(prio_of(&graph.plant, 60, 10))),
        ),
        (
            Role::Sampler.name().to_string(),
            req(cpu_sampler, poller(&graph.sampler)),
        ),
        (
            Role::Controller.name().to_string(),
            req(cpu_controller, poller(&graph.controller)),
        ),
    ]))
}

fn progress_bar(label: &str) -> ProgressBar {
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>24} [{bar:40}] {percent:>3}% {elapsed_precise}")
            .expect("static template")
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    bar
}

/// How a graph run is launched, beyond scenario and policy.
pub struct GraphOptions<'a> {
    pub clock: Clock,
    pub wait: WaitMode,
    pub rt: &'a RtArgs,
    pub faults: &'a [Fault],
    pub quiet: bool,
    /// The machine floor measured before this invocation's wall-clock runs.
    pub machine: Option<MachineFloor>,
    /// How many loops the graph hosts.
    pub loops: LoopSpec,
    /// Keep every tick and activation (false: statistics only).
    pub record: bool,
    /// Record the run for `selftrig replay` (DIR/record/).
    pub record_run: bool,
    /// The two-site link of wall-clock runs (`--link`, `--site`).
    pub link: Option<selftrig_runtime::link::LinkSpec>,
}

/// Run one policy through the graph, with a progress bar.
pub fn run_one(
    scenario: &Scenario,
    policy: PolicySpec,
    o: &GraphOptions,
    dir: PathBuf,
) -> Result<GraphSummary, CliError> {
    let (clock, wait, quiet) = (o.clock, o.wait, o.quiet);
    let exe = std::env::current_exe().map_err(CliError::io("locating the selftrig binary"))?;
    let spec = LaunchSpec {
        scenario: scenario.clone(),
        policy,
        clock,
        wait,
        rt: rt_requests_for(o.rt, &scenario.graph, clock, wait)?,
        out_dir: dir,
        exe,
        faults: o.faults.to_vec(),
        record_trajectory: o.record,
        record: o.record_run,
        machine: if clock == Clock::Wall { o.machine } else { None },
        loops: o.loops,
        link: if clock == Clock::Wall { o.link.clone() } else { None },
    };
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        progress_bar(&format!("{} ({})", policy.label(), clock.name()))
    };
    let out = launch(&spec, &mut |f| bar.set_position((f * 1000.0) as u64)).map_err(|e| {
        bar.abandon();
        super::link::launch_error(e)
    })?;
    bar.finish();
    Ok(out.summary)
}

pub fn run(a: RunArgs) -> Result<ExitCode, CliError> {
    let clock: Clock = a.clock.into();
    let wait = match a.wait {
        WaitArg::Block => WaitMode::Block,
        WaitArg::Busy => WaitMode::Busy,
    };
    let link = super::link::link_spec(a.link, &a.site)?;
    super::link::check(link.as_ref(), clock, wait, &a.inject)?;
    if let Some(remote) = link.as_ref().and_then(|l| match l {
        LinkSpec::Remote(r) if r.site == Site::Ground => Some(r),
        _ => None,
    }) {
        return super::link::run_ground(&a, remote.clone());
    }
    let (scenario, policy) = a.closed_loop.load(clock == Clock::Sim)?;
    let loops = a.closed_loop.loops.recorded_spec(&scenario)?;
    rt_requests_for(&a.rt, &scenario.graph, clock, wait)?;
    let probe_for = a.probe.duration()?;
    let root = a.out.clone().unwrap_or_else(default_run_dir);
    let any_wall =
        clock == Clock::Wall || (a.closed_loop.policy.policy.is_none() && a.equal_rate_clock == ClockArg::Wall);
    // Once per invocation, before any graph starts: the floor every wall run here is judged against.
    let machine = if any_wall && !a.probe.no_probe {
        let wall_rt = rt_requests_for(&a.rt, &scenario.graph, Clock::Wall, wait)?;
        Some(probe_machine(&wall_rt, scenario.control.dt_s, probe_for)?)
    } else {
        None
    };
    let opts = GraphOptions {
        clock,
        wait,
        rt: &a.rt,
        faults: &a.inject,
        quiet: a.json,
        machine,
        loops,
        record: true,
        record_run: !a.no_record,
        link: link.clone(),
    };
    let mut results: Vec<(String, GraphSummary)> = Vec::new();
    // Two machines run one policy: the ground follows one run.
    if a.closed_loop.policy.policy.is_some() || link.as_ref().is_some_and(|l| l.rate().is_none()) {
        let s = run_one(&scenario, policy, &opts, root.clone())?;
        results.push((policy.label(), s));
    } else {
        let st = PolicySpec {
            kind: PolicyKind::SelfTriggered,
            ..policy
        };
        let s = run_one(&scenario, st, &opts, root.join(st.label()))?;
        // Same rate over the window the report scores, computed where the
        // report computes it.
        let n = s.core.equal_rate_ticks() as usize;
        // The modelled latency counts from the start of the sampled tick, as
        // the plant's `command_apply_delay` does (e2e starts later, at the read).
        let st_delay_p50_us = s
            .facts
            .latency_ns
            .get("command_apply_delay")
            .filter(|p| p.count > 0)
            .map(|p| p.p50 as f64 * 1e-3);
        results.push((st.label(), s));
        let p1 = policy.periodic(1);
        let s = run_one(&scenario, p1, &opts, root.join(p1.label()))?;
        results.push((p1.label(), s));
        if n > 1 {
            let pn = policy.periodic(n);
            let eq = GraphOptions {
                clock: a.equal_rate_clock.into(),
                ..opts
            };
            // Like for like: a lockstep baseline of real-time runs gets the
            // command latency they measured (the self-triggered run's
            // command_apply_delay p50).
            let mut eq_scenario = scenario.clone();
            if let (Clock::Sim, Clock::Wall, Some(us)) = (eq.clock, clock, st_delay_p50_us) {
                eq_scenario.graph.command_latency_us = us.round().min(MAX_COMMAND_LATENCY_US);
            }
            let s = run_one(&eq_scenario, pn, &eq, root.join(pn.label()))?;
            results.push((pn.label(), s));
        }
    }
    // The report of these runs: table to stdout and root/report.txt, plots
    // into each run's plots/ directory.
    super::report::after_run(&root, a.json)?;
    if a.json {
        let by_label: std::collections::BTreeMap<String, GraphSummary> = results.into_iter().collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&by_label).expect("summaries serialise")
        );
    } else {
        println!("run directory: {}", root.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn default_run_dir() -> PathBuf {
    super::common::default_out_dir("run")
}
