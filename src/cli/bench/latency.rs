//! `selftrig bench latency`: the process graph's per-hop and end-to-end
//! latency next to raw iceoryx2 exchanges placed the same way and beside the
//! same background, and the machine's own wake-up floor, in one invocation,
//! per configuration (wait strategy x `/dev/cpu_dma_latency` hold).

use super::super::common::{apply_run_overrides, CliError, ScenarioArg};
use super::super::run::{probe_machine, rt_requests_for, RtArgs, WaitArg};
use clap::Args;
use hdrhistogram::Histogram;
use selftrig_runtime::ipc::{Clock, Role, WaitMode};
use selftrig_runtime::latency::Percentiles;
use selftrig_runtime::launch::{launch, new_run_id, LaunchSpec};
use selftrig_runtime::pingpong::{self, Background, PingPongOutcome, PingPongSpec, Side};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::probe::MachineFloor;
use selftrig_runtime::rt::RtRequest;
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_runtime::summary::GraphSummary;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

pub const LATENCY_ABOUT: &str = "\
Latency of the real process graph (plant, sampler, controller as three
processes over iceoryx2) next to raw iceoryx2 exchanges between processes
placed the same way, in the same invocation, for each configuration:

  --wait block  with and without the /dev/cpu_dma_latency hold
  --wait busy   with and without the hold, where the cores allow it
                (sampler and controller pinned to different CPUs)

A configuration that cannot run here (busy-poll on one CPU, no permission to
open /dev/cpu_dma_latency) is listed as skipped, with the reason.

machine  Before the first configuration (and again for the hold), nothing
         else running: a cyclictest-like loop (absolute clock_nanosleep every
         tick) placed as the plant, for --probe-s seconds (default: as long
         as the graph runs). Its wake-up lateness is the floor the graph's
         sampler wake-up lateness and plant tick overrun are set against.
graph    The periodic policy (every 2 ms tick) in wall clock for --samples
         samples, placed by `selftrig run`'s defaults (plant CPU 0 FIFO 60;
         block: sampler and controller CPU 1 FIFO 50; busy: sampler CPU 0,
         controller CPU 1, SCHED_OTHER; mlockall). From its summary.json:
         every hop (sampler_to_controller, controller_to_plant,
         controller_to_sampler), e2e, sampler wake-up lateness, tick overrun.
raw      Three processes placed as the graph's: ping as the sampler, pong as
         the controller, a plant peer as the plant. ping sends a Sample; pong
         answers at once with a Command to the plant peer (received on a
         thread of its own, as the plant does) and a Schedule to ping, over
         the graph's own ports and waits (block: notify + timed_wait; busy:
         spin on receive; the Command is always notified). Each graph hop is
         compared with the raw hop of the same payload, sender and receiver:
         Sample ping->pong, Command pong->plant, Schedule pong->ping.
           raw paced   one exchange per 2 ms tick like the graph
                       (--raw-period-us), --samples round trips, beside a
                       plant-equivalent ticker: every tick the plant peer
                       wakes (absolute clock_nanosleep, the plant's CPU and
                       priority), publishes a Registers message and notifies
                       it, and ping waits for its tick's registers before it
                       sends, as the sampler does. The primary baseline.
           raw unread  the same beside the ticker, but ping does not read
                       the registers (its own timer wakes it) (breakdown).
           raw idle    the same without the ticker (the plant peer only
                       receives Commands): what the ticker's background costs
                       or saves, measured (breakdown).
           raw b2b     back to back beside the ticker, 4 x --samples round
                       trips (second column).
         Measured in the order b2b, paced, unread, idle, graph, idle,
         unread, paced, b2b (halves merged), so drift hits both sides alike. No round trip is
         dropped as warm-up on either side (the graph drops none).

One-way latency is the sender's CLOCK_MONOTONIC stamp inside the fill of the
loaned message, right before send(), to the receiver's clock right after
receive() returned it: the same instants on both sides. graph_hop is
sampler_to_controller. ratio_p50_paced / ratio_p99_paced = graph hop / raw
paced (targets: block p50 <= 1.3 and p99 <= 1.5; busy p50 <= 1.3);
ratio_p50 / ratio_p99 = graph hop / raw b2b. hop_ratios has every hop against
its own raw counterpart; breakdown has raw unread and idle against raw paced, and the
wake-up lateness and tick overrun of graph, raw and machine. A missed target
is printed with that breakdown. Percentiles from hdrhistogram (3 significant
digits). Skipped and failed configurations carry \"skipped\": true and a
\"reason\" (or an \"error\") and no numbers. The default run takes about 90 s.";

#[derive(Debug, Clone, Args)]
pub struct LatencyArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Samples per configuration: the graph runs this many 2 ms ticks, the
    /// paced raw exchanges this many round trips each, the back-to-back one 4x.
    #[arg(long, default_value_t = 1500, value_parser = clap::value_parser!(u64).range(20..=1_000_000))]
    pub samples: u64,
    /// Period of the paced raw exchanges in us [default: the graph's tick, 2000].
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub raw_period_us: Option<u64>,
    /// Seconds of the machine probe [default: as long as the graph runs, --samples ticks].
    #[arg(long, value_name = "S")]
    pub probe_s: Option<f64>,
    /// Only this wait strategy [default: block and busy].
    #[arg(long, value_enum)]
    pub wait: Option<WaitArg>,
    /// Keep the graph run directories here [default: a temporary directory, removed].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print {"machine": {...}, "configurations": [{"wait", "dma_latency_hold",
    /// "graph_hop", "raw_paced", "ratio_p50_paced", "ratio_p99_paced",
    /// "targets", "hop_ratios", "breakdown", ...}, ...]}.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
pub struct LatencyPeerArgs {
    /// ping, pong or plant.
    pub side: String,
    /// The PingPongSpec as JSON.
    #[arg(long)]
    pub spec: String,
}

/// Arguments of `selftrig` that start a ping-pong peer.
const PEER_ARGS: [&str; 2] = ["bench", "latency-peer"];
/// The graph hop of the primary figure.
const GRAPH_HOP: &str = "sampler_to_controller";
/// Every graph hop and the raw counterpart of the same payload and placement.
const HOPS: [(&str, RawHop); 3] = [
    ("sampler_to_controller", RawHop::Forward),
    ("controller_to_plant", RawHop::Command),
    ("controller_to_sampler", RawHop::Back),
];
/// Raw round trips dropped before recording: none, as the graph drops none.
const RAW_WARMUP: u64 = 0;
/// Targets on graph hop / raw paced (issue: like with like, same invocation).
const TARGET_P50: f64 = 1.3;
const TARGET_P99_BLOCK: f64 = 1.5;
/// Goal on the graph's wake-up figures over the machine floor.
const MACHINE_GOAL: f64 = 1.5;

#[derive(Debug, Clone, Copy)]
enum RawHop {
    /// Sample ping -> pong.
    Forward,
    /// Command pong -> plant peer.
    Command,
    /// Schedule pong -> ping.
    Back,
}

pub fn run_peer(a: LatencyPeerArgs) -> Result<ExitCode, CliError> {
    let side = Side::parse(&a.side).ok_or_else(|| CliError::Usage(format!("unknown peer side `{}`", a.side)))?;
    pingpong::peer_main(side, &a.spec).map_err(|e| CliError::Run(format!("{} peer: {e}", side.name())))?;
    Ok(ExitCode::SUCCESS)
}

/// The percentiles as the JSON output names them.
fn pct_json(p: &Percentiles) -> Value {
    json!({
        "count": p.count,
        "p50_ns": p.p50,
        "p90_ns": p.p90,
        "p99_ns": p.p99,
        "p999_ns": p.p999,
        "max_ns": p.max,
        "mean_ns": p.mean,
    })
}

/// RTT/2 percentiles (each percentile of the round trip, halved).
fn half(p: &Percentiles) -> Percentiles {
    Percentiles {
        count: p.count,
        p50: p.p50 / 2,
        p90: p.p90 / 2,
        p99: p.p99 / 2,
        p999: p.p999 / 2,
        max: p.max / 2,
        mean: p.mean / 2.0,
    }
}

fn ratio_f(a: u64, b: u64) -> Option<f64> {
    (b != 0).then(|| a as f64 / b as f64)
}

fn ratio(a: u64, b: u64) -> Value {
    json!(ratio_f(a, b))
}

/// p50 and p99 ratios of `a` over `b`.
fn ratios(a: &Percentiles, b: &Percentiles) -> Value {
    json!({ "p50": ratio(a.p50, b.p50), "p99": ratio(a.p99, b.p99) })
}

/// Whether this process may hold /dev/cpu_dma_latency (root only).
fn dma_hold_refusal() -> Option<String> {
    match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
        Ok(_) => None,
        Err(e) => Some(format!(
            "cannot open /dev/cpu_dma_latency for writing ({e}); holding it needs root"
        )),
    }
}

struct Config {
    wait: WaitMode,
    hold: bool,
}

impl Config {
    fn wait_name(&self) -> &'static str {
        match self.wait {
            WaitMode::Block => "block",
            WaitMode::Busy => "busy",
        }
    }

    fn label(&self) -> String {
        format!("{}{}", self.wait_name(), if self.hold { "-dma" } else { "" })
    }
}

/// Raw measurements of one kind, merged over its parts.
struct Raw {
    forward: Histogram<u64>,
    back: Histogram<u64>,
    command: Histogram<u64>,
    rtt: Histogram<u64>,
    ping_lateness: Histogram<u64>,
    tick_overrun: Histogram<u64>,
    lost: u64,
    rt: Option<Value>,
}

impl Raw {
    fn new() -> Self {
        Self {
            forward: pingpong::new_histogram(),
            back: pingpong::new_histogram(),
            command: pingpong::new_histogram(),
            rtt: pingpong::new_histogram(),
            ping_lateness: pingpong::new_histogram(),
            tick_overrun: pingpong::new_histogram(),
            lost: 0,
            rt: None,
        }
    }

    fn add(&mut self, o: &PingPongOutcome) {
        for (mine, theirs) in [
            (&mut self.forward, &o.forward),
            (&mut self.back, &o.back),
            (&mut self.command, &o.command),
            (&mut self.rtt, &o.rtt),
            (&mut self.ping_lateness, &o.ping_lateness),
            (&mut self.tick_overrun, &o.tick_overrun),
        ] {
            let _ = mine.add(theirs);
        }
        self.lost += o.lost;
        if self.rt.is_none() {
            self.rt = Some(json!({ "ping": o.ping_rt, "pong": o.pong_rt, "plant": o.plant_rt }));
        }
    }

    fn hop(&self, h: RawHop) -> Percentiles {
        pingpong::percentiles(match h {
            RawHop::Forward => &self.forward,
            RawHop::Command => &self.command,
            RawHop::Back => &self.back,
        })
    }

    /// Every histogram as JSON.
    fn json(&self) -> Value {
        let p = |h: &Histogram<u64>| pct_json(&pingpong::percentiles(h));
        let rtt = pingpong::percentiles(&self.rtt);
        json!({
            "sample": p(&self.forward),
            "command": p(&self.command),
            "schedule": p(&self.back),
            "rtt": pct_json(&rtt),
            "half_rtt": pct_json(&half(&rtt)),
            "ping_wakeup_lateness": p(&self.ping_lateness),
            "tick_overrun": p(&self.tick_overrun),
            "lost": self.lost,
            "rt": self.rt,
        })
    }
}

fn graph_pct(summary: &GraphSummary, key: &str) -> Percentiles {
    summary.facts.latency_ns.get(key).copied().unwrap_or_default()
}

/// A machine floor as percentiles (for the ratio helpers).
fn floor_pct(m: &MachineFloor) -> Percentiles {
    Percentiles {
        count: m.count,
        p50: m.p50_ns,
        p90: 0,
        p99: m.p99_ns,
        p999: m.p999_ns,
        max: m.max_ns,
        mean: 0.0,
    }
}

struct Bench<'a> {
    scenario: Scenario,
    policy: PolicySpec,
    exe: PathBuf,
    root: &'a Path,
    samples: u64,
    period_ns: u64,
    paced_ns: u64,
    probe: std::time::Duration,
    /// Machine floors probed so far, per plant placement.
    floors: Vec<(RtRequest, MachineFloor)>,
    quiet: bool,
}

impl Bench<'_> {
    fn note(&self, msg: &str) {
        if !self.quiet {
            eprintln!("  {msg}");
        }
    }

    /// The floor for this plant placement, probed once (nothing else runs then).
    fn floor(&mut self, rt: &BTreeMap<String, RtRequest>) -> Result<MachineFloor, CliError> {
        let plant = rt.get(Role::Plant.name()).copied().unwrap_or_default();
        if let Some((_, f)) = self.floors.iter().find(|(r, _)| *r == plant) {
            return Ok(*f);
        }
        let f = probe_machine(rt, self.period_ns as f64 * 1e-9, self.probe)?;
        self.floors.push((plant, f));
        Ok(f)
    }

    fn raw_part(
        &self,
        c: &Config,
        rt: &BTreeMap<String, RtRequest>,
        round_trips: u64,
        period_ns: u64,
        background: Background,
    ) -> Result<PingPongOutcome, CliError> {
        let get = |r: Role| rt.get(r.name()).copied().unwrap_or_default();
        let spec = PingPongSpec {
            run_id: format!("pingpong-{}", new_run_id()),
            wait: c.wait,
            ping_rt: get(Role::Sampler),
            pong_rt: get(Role::Controller),
            plant_rt: get(Role::Plant),
            background,
            tick_ns: self.period_ns,
            round_trips,
            warmup: RAW_WARMUP,
            period_ns,
        };
        pingpong::run(&spec, &self.exe, &PEER_ARGS)
            .map_err(|e| CliError::Run(format!("raw ping-pong ({}): {e}", c.label())))
    }

    fn graph(
        &self,
        c: &Config,
        rt: &BTreeMap<String, RtRequest>,
        machine: MachineFloor,
    ) -> Result<GraphSummary, CliError> {
        let spec = LaunchSpec {
            scenario: self.scenario.clone(),
            policy: self.policy,
            clock: Clock::Wall,
            wait: c.wait,
            rt: rt.clone(),
            out_dir: self.root.join(c.label()),
            exe: self.exe.clone(),
            faults: Vec::new(),
            record_trajectory: true,
            machine: Some(machine),
        };
        let out = launch(&spec, &mut |_| {}).map_err(|e| CliError::Run(format!("graph ({}): {e}", c.label())))?;
        Ok(out.summary)
    }

    fn measure(&mut self, c: &Config, rt: &BTreeMap<String, RtRequest>) -> Result<Value, CliError> {
        let machine = self.floor(rt)?;
        let started = Instant::now();
        let n = self.samples;
        let (b2b_half, paced_first) = (2 * n, n / 2);
        let (mut b2b, mut paced, mut unread, mut idle) = (Raw::new(), Raw::new(), Raw::new(), Raw::new());
        let (ticker, ticker_unread, alone) = (Background::PlantTicker, Background::TickerUnread, Background::Idle);
        // b2b A, paced A, unread A, idle A, graph, then B in reverse: drift hits both sides alike.
        self.note(&format!(
            "{}: raw, {b2b_half} back to back, {paced_first} each paced, paced unread, paced idle",
            c.label()
        ));
        b2b.add(&self.raw_part(c, rt, b2b_half, 0, ticker)?);
        paced.add(&self.raw_part(c, rt, paced_first, self.paced_ns, ticker)?);
        unread.add(&self.raw_part(c, rt, paced_first, self.paced_ns, ticker_unread)?);
        idle.add(&self.raw_part(c, rt, paced_first, self.paced_ns, alone)?);
        self.note(&format!("{}: graph, {n} samples", c.label()));
        let summary = self.graph(c, rt, machine)?;
        let rest = n - paced_first;
        self.note(&format!(
            "{}: raw, {rest} each paced idle, paced unread, paced, {b2b_half} back to back",
            c.label()
        ));
        idle.add(&self.raw_part(c, rt, rest, self.paced_ns, alone)?);
        unread.add(&self.raw_part(c, rt, rest, self.paced_ns, ticker_unread)?);
        paced.add(&self.raw_part(c, rt, rest, self.paced_ns, ticker)?);
        b2b.add(&self.raw_part(c, rt, b2b_half, 0, ticker)?);

        let hop = graph_pct(&summary, GRAPH_HOP);
        let raw_paced = paced.hop(RawHop::Forward);
        let raw_b2b = b2b.hop(RawHop::Forward);
        let mut hops = serde_json::Map::new();
        let mut hop_ratios = serde_json::Map::new();
        for (h, raw) in HOPS {
            let p = graph_pct(&summary, h);
            hops.insert(h.into(), pct_json(&p));
            let (rp, ri, rb) = (paced.hop(raw), idle.hop(raw), b2b.hop(raw));
            hop_ratios.insert(
                h.into(),
                json!({
                    "p50_paced": ratio(p.p50, rp.p50),
                    "p99_paced": ratio(p.p99, rp.p99),
                    "p50_idle": ratio(p.p50, ri.p50),
                    "p99_idle": ratio(p.p99, ri.p99),
                    "p50": ratio(p.p50, rb.p50),
                    "p99": ratio(p.p99, rb.p99),
                }),
            );
        }
        let targets = targets(c.wait, &hop, &raw_paced);
        let sampler_late = graph_pct(&summary, "sampler_wakeup_lateness");
        let plant_over = graph_pct(&summary, "plant_step_overrun");
        let ping_late = pingpong::percentiles(&paced.ping_lateness);
        let tick_over = pingpong::percentiles(&paced.tick_overrun);
        let floor = floor_pct(&machine);
        let raw_idle_fwd = idle.hop(RawHop::Forward);
        let raw_unread_fwd = unread.hop(RawHop::Forward);
        Ok(json!({
            "wait": c.wait_name(),
            "dma_latency_hold": c.hold,
            "skipped": false,
            "graph_hop": pct_json(&hop),
            "graph_hop_name": GRAPH_HOP,
            "graph_e2e": pct_json(&graph_pct(&summary, "e2e")),
            "graph_hops": hops,
            "raw_paced": pct_json(&raw_paced),
            "raw_paced_idle": pct_json(&raw_idle_fwd),
            "raw_paced_unread": pct_json(&raw_unread_fwd),
            "raw": pct_json(&raw_b2b),
            "raw_half_rtt": pct_json(&half(&pingpong::percentiles(&b2b.rtt))),
            "raw_lost": b2b.lost,
            "raw_paced_lost": paced.lost + unread.lost + idle.lost,
            "ratio_p50_paced": ratio(hop.p50, raw_paced.p50),
            "ratio_p99_paced": ratio(hop.p99, raw_paced.p99),
            "ratio_p50_unread": ratio(hop.p50, raw_unread_fwd.p50),
            "ratio_p99_unread": ratio(hop.p99, raw_unread_fwd.p99),
            "ratio_p50_idle": ratio(hop.p50, raw_idle_fwd.p50),
            "ratio_p99_idle": ratio(hop.p99, raw_idle_fwd.p99),
            "ratio_p50": ratio(hop.p50, raw_b2b.p50),
            "ratio_p99": ratio(hop.p99, raw_b2b.p99),
            "targets": targets,
            "hop_ratios": hop_ratios,
            "raw_detail": { "paced": paced.json(), "unread": unread.json(), "idle": idle.json(), "b2b": b2b.json() },
            "breakdown": {
                "raw_unread_over_paced": ratios(&raw_unread_fwd, &raw_paced),
                "raw_idle_over_paced": ratios(&raw_idle_fwd, &raw_paced),
                "sampler_wakeup_lateness": {
                    "graph": pct_json(&sampler_late),
                    "raw_ping": pct_json(&ping_late),
                    "graph_over_raw": ratios(&sampler_late, &ping_late),
                    "graph_over_machine": ratios(&sampler_late, &floor),
                },
                "plant_step_overrun": {
                    "graph": pct_json(&plant_over),
                    "raw_ticker": pct_json(&tick_over),
                    "graph_over_raw": ratios(&plant_over, &tick_over),
                    "graph_over_machine": ratios(&plant_over, &floor),
                },
            },
            "machine": machine,
            "machine_goal": machine_goal(&sampler_late, &plant_over, &floor),
            "samples": n,
            "period_ns": self.period_ns,
            "raw_paced_period_ns": self.paced_ns,
            "graph": {
                "activations": summary.facts.activations,
                "deadline_misses": summary.facts.deadline_misses,
                "late_wakeups": summary.facts.late_wakeups,
                "rt": summary.facts.rt,
                "latency_ns": summary.facts.latency_ns,
            },
            "elapsed_s": started.elapsed().as_secs_f64(),
        }))
    }
}

/// The targets on the primary figure: p50 <= 1.3 (both waits),
/// p99 <= 1.5 (block), graph hop over raw paced.
fn targets(wait: WaitMode, hop: &Percentiles, raw_paced: &Percentiles) -> Value {
    let mut checks = vec![("p50", ratio_f(hop.p50, raw_paced.p50), TARGET_P50)];
    if wait == WaitMode::Block {
        checks.push(("p99", ratio_f(hop.p99, raw_paced.p99), TARGET_P99_BLOCK));
    }
    let missed: Vec<Value> = checks
        .iter()
        .filter(|(_, r, max)| !r.is_some_and(|r| r <= *max))
        .map(|(k, r, max)| json!({ "percentile": k, "ratio": r, "max": max }))
        .collect();
    let limits: serde_json::Map<String, Value> = checks.iter().map(|(k, _, max)| (k.to_string(), json!(max))).collect();
    json!({ "max_ratio": limits, "met": missed.is_empty(), "missed": missed })
}

/// The goal: sampler wake-up lateness and plant tick overrun within
/// 1.5x of the machine floor at p50 and p99.
fn machine_goal(sampler: &Percentiles, plant: &Percentiles, floor: &Percentiles) -> Value {
    let checks = [
        ("sampler_wakeup_lateness p50", ratio_f(sampler.p50, floor.p50)),
        ("sampler_wakeup_lateness p99", ratio_f(sampler.p99, floor.p99)),
        ("plant_step_overrun p50", ratio_f(plant.p50, floor.p50)),
        ("plant_step_overrun p99", ratio_f(plant.p99, floor.p99)),
    ];
    let missed: Vec<Value> = checks
        .iter()
        .filter(|(_, r)| !r.is_some_and(|r| r <= MACHINE_GOAL))
        .map(|(k, r)| json!({ "what": k, "ratio": r }))
        .collect();
    json!({ "max_ratio": MACHINE_GOAL, "met": missed.is_empty(), "missed": missed })
}

pub fn run_latency(a: LatencyArgs) -> Result<ExitCode, CliError> {
    let started = Instant::now();
    let mut scenario = Scenario::load(&a.scenario.scenario)?;
    let dt_s = scenario.control.dt_s;
    apply_run_overrides(&mut scenario, None, Some(a.samples as f64 * dt_s))?;
    let probe_s = a.probe_s.unwrap_or(a.samples as f64 * dt_s);
    let probe = super::super::run::ProbeArgs {
        no_probe: false,
        probe_s,
    }
    .duration()?;
    let policy = PolicySpec::resolve(
        &scenario,
        &PolicyOverrides {
            kind: Some(PolicyKind::Periodic),
            interval_ticks: Some(1),
            ..Default::default()
        },
    )?;
    let exe = std::env::current_exe().map_err(CliError::io("locating the selftrig binary"))?;
    let (root, temp) = match &a.out {
        Some(d) => (d.clone(), false),
        None => (
            std::env::temp_dir().join(format!("selftrig-bench-latency-{}", std::process::id())),
            true,
        ),
    };
    std::fs::create_dir_all(&root).map_err(CliError::io(format!("creating {}", root.display())))?;
    let period_ns = (dt_s * 1e9).round() as u64;
    let mut bench = Bench {
        scenario,
        policy,
        exe,
        root: &root,
        samples: a.samples,
        period_ns,
        paced_ns: a.raw_period_us.map(|us| us * 1000).unwrap_or(period_ns),
        probe,
        floors: Vec::new(),
        quiet: a.json,
    };

    let waits: Vec<WaitMode> = match a.wait {
        Some(WaitArg::Block) => vec![WaitMode::Block],
        Some(WaitArg::Busy) => vec![WaitMode::Busy],
        None => vec![WaitMode::Block, WaitMode::Busy],
    };
    let dma_refusal = dma_hold_refusal();
    let mut configurations = Vec::new();
    let mut failures = Vec::new();
    for wait in waits {
        for hold in [false, true] {
            let c = Config { wait, hold };
            let entry = |skipped: bool, key: &str, msg: String| json!({ "wait": c.wait_name(), "dma_latency_hold": hold, "skipped": skipped, key: msg });
            if hold {
                if let Some(r) = &dma_refusal {
                    configurations.push(entry(true, "reason", r.clone()));
                    continue;
                }
            }
            let rt_args = RtArgs {
                dma_latency_hold: hold,
                ..RtArgs::default()
            };
            let rt = match rt_requests_for(&rt_args, &bench.scenario.graph, Clock::Wall, wait) {
                Ok(rt) => rt,
                Err(e) => {
                    configurations.push(entry(true, "reason", e.to_string()));
                    continue;
                }
            };
            // A failed configuration is reported and the others still run.
            match bench.measure(&c, &rt) {
                Ok(v) => configurations.push(v),
                Err(e) => {
                    eprintln!("error: {}: {e}", c.label());
                    configurations.push(entry(false, "error", e.to_string()));
                    failures.push(c.label());
                }
            }
            if selftrig_runtime::ipc::stop_requested() {
                break;
            }
        }
    }
    if temp {
        let _ = std::fs::remove_dir_all(&root);
    }
    // The floor of the default placement (no hold) heads the output.
    let machine = bench
        .floors
        .iter()
        .find(|(r, _)| !r.dma_latency_hold)
        .or(bench.floors.first())
        .map(|(_, f)| *f);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "machine": machine, "configurations": configurations }))
                .expect("json")
        );
    } else {
        print_table(
            &configurations,
            &bench.floors,
            a.samples,
            bench.period_ns,
            started.elapsed().as_secs_f64(),
        );
        if let Some(d) = &a.out {
            println!("graph run directories: {}", d.display());
        }
    }
    if failures.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        Err(CliError::Run(format!(
            "bench latency: configuration(s) failed: {}",
            failures.join(", ")
        )))
    }
}

fn us(v: &Value) -> String {
    v.as_u64()
        .map(|ns| format!("{:.1}", ns as f64 / 1e3))
        .unwrap_or_else(|| "-".into())
}

fn f2(v: &Value) -> String {
    v.as_f64().map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into())
}

/// `p50/p99` of a percentile object, us.
fn pair(p: &Value) -> String {
    format!("{}/{}", us(&p["p50_ns"]), us(&p["p99_ns"]))
}

/// `p50/p99` of a ratio object.
fn rpair(r: &Value, p50: &str, p99: &str) -> String {
    format!("{}/{}", f2(&r[p50]), f2(&r[p99]))
}

fn print_table(configs: &[Value], floors: &[(RtRequest, MachineFloor)], samples: u64, period_ns: u64, elapsed_s: f64) {
    for (r, f) in floors {
        let hold = if r.dma_latency_hold { ", dma hold" } else { "" };
        println!("{}{hold}", f.describe());
    }
    println!(
        "one-way latency, us; {samples} graph samples per configuration (periodic, every {:.0} ms); \
graph hop = {GRAPH_HOP}; raw paced = the same hop between processes placed alike, one exchange per tick, \
beside a plant-equivalent ticker; raw b2b = back to back",
        period_ns as f64 / 1e6
    );
    let quad = |p: &Value| {
        format!(
            "{}/{}/{}/{}",
            us(&p["p50_ns"]),
            us(&p["p99_ns"]),
            us(&p["p999_ns"]),
            us(&p["max_ns"])
        )
    };
    let dma = |c: &Value| {
        if c["dma_latency_hold"].as_bool().unwrap_or(false) {
            "yes"
        } else {
            "no"
        }
    };
    let measured = |c: &&Value| !c["skipped"].as_bool().unwrap_or(false) && c["error"].is_null();
    println!(
        "{:<5} {:>3} | {:>27} | {:>27} | {:>11} | {:>6} | {:>13} | {:>11} | {:>13}",
        "wait",
        "dma",
        "graph hop p50/p99/p999/max",
        "raw paced p50/p99/p999/max",
        "r paced",
        "target",
        "raw b2b",
        "r b2b",
        "graph e2e"
    );
    for c in configs {
        let wait = c["wait"].as_str().unwrap_or("?");
        if c["skipped"].as_bool().unwrap_or(false) {
            println!(
                "{wait:<5} {:>3} | skipped: {}",
                dma(c),
                c["reason"].as_str().unwrap_or("?")
            );
            continue;
        }
        if let Some(e) = c["error"].as_str() {
            println!("{wait:<5} {:>3} | failed: {e}", dma(c));
            continue;
        }
        println!(
            "{:<5} {:>3} | {:>27} | {:>27} | {:>11} | {:>6} | {:>13} | {:>11} | {:>13}",
            wait,
            dma(c),
            quad(&c["graph_hop"]),
            quad(&c["raw_paced"]),
            format!("{}/{}", f2(&c["ratio_p50_paced"]), f2(&c["ratio_p99_paced"])),
            if c["targets"]["met"].as_bool().unwrap_or(false) {
                "met"
            } else {
                "MISSED"
            },
            pair(&c["raw"]),
            format!("{}/{}", f2(&c["ratio_p50"]), f2(&c["ratio_p99"])),
            pair(&c["graph_e2e"]),
        );
    }
    println!();
    println!("every graph hop p50/p99 us against its raw counterpart (same payload, sender and receiver): raw paced (ratio), raw b2b (ratio)");
    println!(
        "{:<5} {:>3} | {:<22} | {:>13} | {:>26} | {:>26}",
        "wait", "dma", "hop", "graph", "raw paced (ratio)", "raw b2b (ratio)"
    );
    for c in configs.iter().filter(measured) {
        for (h, raw) in HOPS {
            let key = match raw {
                RawHop::Forward => "sample",
                RawHop::Command => "command",
                RawHop::Back => "schedule",
            };
            let r = &c["hop_ratios"][h];
            println!(
                "{:<5} {:>3} | {:<22} | {:>13} | {:>26} | {:>26}",
                c["wait"].as_str().unwrap_or("?"),
                dma(c),
                h,
                pair(&c["graph_hops"][h]),
                format!(
                    "{} ({})",
                    pair(&c["raw_detail"]["paced"][key]),
                    rpair(r, "p50_paced", "p99_paced")
                ),
                format!("{} ({})", pair(&c["raw_detail"]["b2b"][key]), rpair(r, "p50", "p99")),
            );
        }
    }
    println!();
    println!(
        "breakdown, p50/p99 us: the Sample hop raw beside the ticker but woken by its own timer (raw unread) and without the ticker (raw idle), \
graph hop over each; wake-up lateness (graph sampler, raw ping, machine) and tick overrun (graph plant, raw ticker), ratios to the machine floor"
    );
    println!(
        "{:<5} {:>3} | {:>13} | {:>11} | {:>13} | {:>11} | {:>13} | {:>13} | {:>13} | {:>11} | {:>13} | {:>13} | {:>11} | {:>13}",
        "wait",
        "dma",
        "raw unread",
        "r unread",
        "raw idle",
        "r idle",
        "machine",
        "smp late",
        "ping late",
        "smp/mach",
        "plant over",
        "ticker over",
        "plant/mach",
        "goal 1.5x"
    );
    for c in configs.iter().filter(measured) {
        let b = &c["breakdown"];
        let m = &c["machine"];
        println!(
            "{:<5} {:>3} | {:>13} | {:>11} | {:>13} | {:>11} | {:>13} | {:>13} | {:>13} | {:>11} | {:>13} | {:>13} | {:>11} | {:>13}",
            c["wait"].as_str().unwrap_or("?"),
            dma(c),
            pair(&c["raw_paced_unread"]),
            format!("{}/{}", f2(&c["ratio_p50_unread"]), f2(&c["ratio_p99_unread"])),
            pair(&c["raw_paced_idle"]),
            format!("{}/{}", f2(&c["ratio_p50_idle"]), f2(&c["ratio_p99_idle"])),
            format!("{}/{}", us(&m["p50_ns"]), us(&m["p99_ns"])),
            pair(&b["sampler_wakeup_lateness"]["graph"]),
            pair(&b["sampler_wakeup_lateness"]["raw_ping"]),
            rpair(&b["sampler_wakeup_lateness"]["graph_over_machine"], "p50", "p99"),
            pair(&b["plant_step_overrun"]["graph"]),
            pair(&b["plant_step_overrun"]["raw_ticker"]),
            rpair(&b["plant_step_overrun"]["graph_over_machine"], "p50", "p99"),
            if c["machine_goal"]["met"].as_bool().unwrap_or(false) {
                "holds"
            } else {
                "does not hold"
            },
        );
    }
    println!();
    println!(
        "targets: graph hop / raw paced p50 <= {TARGET_P50} (block and busy), p99 <= {TARGET_P99_BLOCK} (block); \
goal: sampler wake-up lateness and plant tick overrun <= {MACHINE_GOAL}x the machine floor at p50 and p99"
    );
    for c in configs.iter().filter(measured) {
        let label = format!(
            "{}{}",
            c["wait"].as_str().unwrap_or("?"),
            if dma(c) == "yes" { " dma" } else { "" }
        );
        for miss in c["targets"]["missed"].as_array().into_iter().flatten() {
            let p = miss["percentile"].as_str().unwrap_or("p50");
            println!(
                "  {label}: target MISSED at {p}: graph hop {} us / raw paced {} us = {} > {} \
(against raw unread {}, raw idle {}; see the breakdown)",
                us(&c["graph_hop"][format!("{p}_ns")]),
                us(&c["raw_paced"][format!("{p}_ns")]),
                f2(&miss["ratio"]),
                miss["max"],
                f2(&c[format!("ratio_{p}_unread")]),
                f2(&c[format!("ratio_{p}_idle")]),
            );
        }
        for miss in c["machine_goal"]["missed"].as_array().into_iter().flatten() {
            println!(
                "  {label}: machine goal not met: {} is {}x the floor",
                miss["what"].as_str().unwrap_or("?"),
                f2(&miss["ratio"]),
            );
        }
    }
    println!("took {elapsed_s:.1} s");
}
