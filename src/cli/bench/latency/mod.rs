//! `selftrig bench latency`: the process graph's per-hop and end-to-end
//! latency next to raw iceoryx2 exchanges placed the same way and beside the
//! same background, and the machine's own wake-up floor, in one invocation,
//! per configuration (wait strategy x `/dev/cpu_dma_latency` hold).

mod json;
mod measure;
mod table;

use super::super::common::{apply_run_overrides, CliError, ScenarioArg};
use super::super::run::{rt_requests_for, RtArgs, WaitArg};
use clap::Args;
use measure::{Bench, Config};
use selftrig_runtime::ipc::{Clock, WaitMode};
use selftrig_runtime::pingpong::{self, Side};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use table::print_table;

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

/// The graph hop of the primary figure.
const GRAPH_HOP: &str = "sampler_to_controller";
/// Every graph hop and the raw counterpart of the same payload and placement.
const HOPS: [(&str, RawHop); 3] = [
    ("sampler_to_controller", RawHop::Forward),
    ("controller_to_plant", RawHop::Command),
    ("controller_to_sampler", RawHop::Back),
];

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

/// Whether this process may hold /dev/cpu_dma_latency (root only).
fn dma_hold_refusal() -> Option<String> {
    match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
        Ok(_) => None,
        Err(e) => Some(format!(
            "cannot open /dev/cpu_dma_latency for writing ({e}); holding it needs root"
        )),
    }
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
