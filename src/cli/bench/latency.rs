//! `selftrig bench latency`: the process graph's per-hop and end-to-end
//! latency next to a raw iceoryx2 ping-pong placed the same way, in one
//! invocation, per configuration (wait strategy x `/dev/cpu_dma_latency` hold).

use super::super::common::{apply_run_overrides, CliError, ScenarioArg};
use super::super::run::{rt_requests, RtArgs, WaitArg};
use clap::Args;
use hdrhistogram::Histogram;
use selftrig_runtime::ipc::{Clock, Role, WaitMode};
use selftrig_runtime::latency::Percentiles;
use selftrig_runtime::launch::{launch, new_run_id, LaunchSpec};
use selftrig_runtime::pingpong::{self, PingPongOutcome, PingPongSpec, Side};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::rt::RtRequest;
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

pub const LATENCY_ABOUT: &str = "\
Latency of the real process graph (plant, sampler, controller as three
processes over iceoryx2) next to a raw iceoryx2 ping-pong between two
processes, in the same invocation, for each configuration:

  --wait block  with and without the /dev/cpu_dma_latency hold
  --wait busy   with and without the hold, where the cores allow it
                (sampler and controller pinned to different CPUs)

A configuration that cannot run here (busy-poll on one CPU, no permission to
open /dev/cpu_dma_latency) is listed as skipped, with the reason.

graph  The periodic policy (every 2 ms tick) in wall clock for --samples
       samples, placed by `selftrig run`'s defaults (plant CPU 0 FIFO 60;
       block: sampler and controller CPU 1 FIFO 50; busy: sampler CPU 0,
       controller CPU 1, SCHED_OTHER; mlockall). From its summary.json:
       every hop (sampler_to_controller, controller_to_plant,
       controller_to_sampler) and e2e (sensor read to command arrival).
raw    Two processes, ping placed as the sampler and pong as the
       controller (same CPU, priority, mlockall and hold), plain iceoryx2 with
       nothing between receive and send, waiting exactly as the graph does
       (block: notify + Listener::timed_wait; busy: spin on receive). ping
       sends a Sample, pong answers with a Command (the graph's payloads).
         raw        back to back, 4 x --samples round trips;
         raw_paced  one exchange per 2 ms tick like the graph (--raw-period-us),
                    --samples round trips: the same message rate, idle gaps
                    and exposure to machine noise as the graph.
       Measured in the order raw, raw_paced, graph, raw_paced, raw (halves
       merged), so drift hits both sides alike.

One-way latency is the sender's CLOCK_MONOTONIC stamp just before send() to
the receiver's clock right after receive(), as in the graph; raw RTT/2 is
given for reference. graph_hop is sampler_to_controller: the hop whose
sender, receiver, placement and payload (Sample) are exactly ping -> pong's.
ratio_p50 / ratio_p99 = graph_hop / raw (targets: <= 1.3 and <= 1.5);
ratio_p50_paced / ratio_p99_paced the same against raw_paced. All three
hops' ratios are reported too (hop_ratios). With blocking waits a wake-up
after an idle gap is slower (cold caches, a halted vCPU), so raw_paced is
slower than raw at p50 and the fair figure for a periodic loop lies between
them. Percentiles from hdrhistogram (3 significant digits). Skipped and failed
configurations carry \"skipped\": true and a \"reason\" (or an \"error\") and no numbers.
The default run takes about 30 s.";

#[derive(Debug, Clone, Args)]
pub struct LatencyArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Samples per configuration: the graph runs this many 2 ms ticks, the
    /// paced raw ping-pong this many round trips, the back-to-back one 4x.
    #[arg(long, default_value_t = 1500, value_parser = clap::value_parser!(u64).range(20..=1_000_000))]
    pub samples: u64,
    /// Period of the paced raw ping-pong in us [default: the graph's tick, 2000].
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub raw_period_us: Option<u64>,
    /// Only this wait strategy [default: block and busy].
    #[arg(long, value_enum)]
    pub wait: Option<WaitArg>,
    /// Keep the graph run directories here [default: a temporary directory, removed].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print {"configurations": [{"wait", "dma_latency_hold", "graph_hop",
    /// "graph_e2e", "raw", "ratio_p50", "ratio_p99", ...}, ...]}.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
pub struct LatencyPeerArgs {
    /// ping or pong.
    pub side: String,
    /// The PingPongSpec as JSON.
    #[arg(long)]
    pub spec: String,
}

/// Arguments of `selftrig` that start a ping-pong peer.
const PEER_ARGS: [&str; 2] = ["bench", "latency-peer"];
/// The graph hop compared with the raw one-way latency.
const GRAPH_HOP: &str = "sampler_to_controller";
const HOPS: [&str; 3] = ["sampler_to_controller", "controller_to_plant", "controller_to_sampler"];
/// Raw round trips before recording (cold caches, first page touches).
const RAW_WARMUP: u64 = 20;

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

fn ratio(a: u64, b: u64) -> Value {
    if b == 0 {
        Value::Null
    } else {
        json!(a as f64 / b as f64)
    }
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

struct Raw {
    forward: Histogram<u64>,
    backward: Histogram<u64>,
    rtt: Histogram<u64>,
    lost: u64,
    rt: Option<(Value, Value)>,
}

impl Raw {
    fn new() -> Self {
        Self {
            forward: pingpong::new_histogram(),
            backward: pingpong::new_histogram(),
            rtt: pingpong::new_histogram(),
            lost: 0,
            rt: None,
        }
    }

    fn add(&mut self, o: &PingPongOutcome) {
        let _ = self.forward.add(&o.forward);
        let _ = self.backward.add(&o.backward);
        let _ = self.rtt.add(&o.rtt);
        self.lost += o.lost;
        if self.rt.is_none() {
            self.rt = Some((json!(o.ping_rt), json!(o.pong_rt)));
        }
    }
}

fn graph_pct(summary: &Value, key: &str) -> Percentiles {
    let l = &summary["latency_ns"][key];
    let u = |k: &str| l[k].as_u64().unwrap_or(0);
    Percentiles {
        count: u("count"),
        p50: u("p50"),
        p90: u("p90"),
        p99: u("p99"),
        p999: u("p999"),
        max: u("max"),
        mean: l["mean"].as_f64().unwrap_or(0.0),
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
    quiet: bool,
}

impl Bench<'_> {
    fn note(&self, msg: &str) {
        if !self.quiet {
            eprintln!("  {msg}");
        }
    }

    fn raw_part(
        &self,
        c: &Config,
        rt: &BTreeMap<String, RtRequest>,
        round_trips: u64,
        period_ns: u64,
    ) -> Result<PingPongOutcome, CliError> {
        let get = |r: Role| rt.get(r.name()).copied().unwrap_or_default();
        let spec = PingPongSpec {
            run_id: format!("pingpong-{}", new_run_id()),
            wait: c.wait,
            ping_rt: get(Role::Sampler),
            pong_rt: get(Role::Controller),
            round_trips,
            warmup: RAW_WARMUP,
            period_ns,
        };
        pingpong::run(&spec, &self.exe, &PEER_ARGS)
            .map_err(|e| CliError::Run(format!("raw ping-pong ({}): {e}", c.label())))
    }

    fn graph(&self, c: &Config, rt: &BTreeMap<String, RtRequest>) -> Result<Value, CliError> {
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
        };
        let out = launch(&spec, &mut |_| {}).map_err(|e| CliError::Run(format!("graph ({}): {e}", c.label())))?;
        Ok(out.summary)
    }

    fn measure(&self, c: &Config, rt: &BTreeMap<String, RtRequest>) -> Result<Value, CliError> {
        let started = Instant::now();
        let n = self.samples;
        let (b2b_half, paced_first) = (2 * n, n / 2);
        let mut raw = Raw::new();
        let mut paced = Raw::new();
        // b2b A, paced A, graph, paced B, b2b B: drift hits both sides alike.
        self.note(&format!(
            "{}: raw ping-pong, {b2b_half} back to back, {paced_first} paced",
            c.label()
        ));
        raw.add(&self.raw_part(c, rt, b2b_half, 0)?);
        paced.add(&self.raw_part(c, rt, paced_first, self.paced_ns)?);
        self.note(&format!("{}: graph, {n} samples", c.label()));
        let summary = self.graph(c, rt)?;
        self.note(&format!(
            "{}: raw ping-pong, {} paced, {b2b_half} back to back",
            c.label(),
            n - paced_first
        ));
        paced.add(&self.raw_part(c, rt, n - paced_first, self.paced_ns)?);
        raw.add(&self.raw_part(c, rt, b2b_half, 0)?);

        let raw_fwd = pingpong::percentiles(&raw.forward);
        let raw_rtt = pingpong::percentiles(&raw.rtt);
        let paced_fwd = pingpong::percentiles(&paced.forward);
        let hop = graph_pct(&summary, GRAPH_HOP);
        let e2e = graph_pct(&summary, "e2e");
        let mut hops = serde_json::Map::new();
        let mut hop_ratios = serde_json::Map::new();
        for h in HOPS {
            let p = graph_pct(&summary, h);
            hops.insert(h.into(), pct_json(&p));
            hop_ratios.insert(
                h.into(),
                json!({
                    "p50": ratio(p.p50, raw_fwd.p50),
                    "p99": ratio(p.p99, raw_fwd.p99),
                    "p50_paced": ratio(p.p50, paced_fwd.p50),
                    "p99_paced": ratio(p.p99, paced_fwd.p99),
                }),
            );
        }
        let (ping_rt, pong_rt) = raw.rt.clone().unwrap_or_default();
        Ok(json!({
            "wait": c.wait_name(),
            "dma_latency_hold": c.hold,
            "skipped": false,
            "graph_hop": pct_json(&hop),
            "graph_hop_name": GRAPH_HOP,
            "graph_e2e": pct_json(&e2e),
            "graph_hops": hops,
            "raw": pct_json(&raw_fwd),
            "raw_back": pct_json(&pingpong::percentiles(&raw.backward)),
            "raw_rtt": pct_json(&raw_rtt),
            "raw_half_rtt": pct_json(&half(&raw_rtt)),
            "raw_lost": raw.lost,
            "raw_paced": pct_json(&paced_fwd),
            "raw_paced_back": pct_json(&pingpong::percentiles(&paced.backward)),
            "raw_paced_rtt": pct_json(&pingpong::percentiles(&paced.rtt)),
            "raw_paced_lost": paced.lost,
            "ratio_p50": ratio(hop.p50, raw_fwd.p50),
            "ratio_p99": ratio(hop.p99, raw_fwd.p99),
            "ratio_p50_paced": ratio(hop.p50, paced_fwd.p50),
            "ratio_p99_paced": ratio(hop.p99, paced_fwd.p99),
            "hop_ratios": hop_ratios,
            "samples": n,
            "period_ns": self.period_ns,
            "raw_paced_period_ns": self.paced_ns,
            "graph": {
                "activations": summary["activations"],
                "deadline_misses": summary["deadline_misses"],
                "late_wakeups": summary["late_wakeups"],
                "rt": summary["rt"],
                "latency_ns": summary["latency_ns"],
            },
            "raw_rt": { "ping": ping_rt, "pong": pong_rt },
            "elapsed_s": started.elapsed().as_secs_f64(),
        }))
    }
}

pub fn run_latency(a: LatencyArgs) -> Result<ExitCode, CliError> {
    let started = Instant::now();
    let mut scenario = Scenario::load(&a.scenario.scenario)?;
    let dt_s = scenario.control.dt_s;
    apply_run_overrides(&mut scenario, None, Some(a.samples as f64 * dt_s))?;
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
    let bench = Bench {
        scenario,
        policy,
        exe,
        root: &root,
        samples: a.samples,
        period_ns: (dt_s * 1e9).round() as u64,
        paced_ns: a
            .raw_period_us
            .map(|us| us * 1000)
            .unwrap_or((dt_s * 1e9).round() as u64),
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
            let rt = match rt_requests(&rt_args, Clock::Wall, wait) {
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
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "configurations": configurations })).expect("json")
        );
    } else {
        print_table(
            &configurations,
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

fn print_table(configs: &[Value], samples: u64, period_ns: u64, elapsed_s: f64) {
    println!(
        "one-way latency, us; {samples} graph samples per configuration (periodic, every {:.0} ms); \
graph hop = {GRAPH_HOP}; raw = ping-pong Sample one-way, back to back; raw paced = the same, one exchange per tick",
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
    let f = |v: &Value| v.as_f64().map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into());
    let dma = |c: &Value| {
        if c["dma_latency_hold"].as_bool().unwrap_or(false) {
            "yes"
        } else {
            "no"
        }
    };
    let skipped = |c: &Value| c["skipped"].as_bool().unwrap_or(false);
    println!(
        "{:<5} {:>3} | {:>27} | {:>26} | {:>5} {:>7} | {:>17} | {:>11} | {:>17} | {:>9}",
        "wait",
        "dma",
        "graph hop p50/p99/p999/max",
        "raw p50/p99/p999/max",
        "r p50",
        "r p99",
        "raw paced p50/p99",
        "r paced",
        "graph e2e p50/p99",
        "RTT/2 p50"
    );
    for c in configs {
        let wait = c["wait"].as_str().unwrap_or("?");
        if skipped(c) {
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
            "{:<5} {:>3} | {:>27} | {:>26} | {:>5} {:>7} | {:>17} | {:>11} | {:>17} | {:>9}",
            wait,
            dma(c),
            quad(&c["graph_hop"]),
            quad(&c["raw"]),
            f(&c["ratio_p50"]),
            f(&c["ratio_p99"]),
            format!("{}/{}", us(&c["raw_paced"]["p50_ns"]), us(&c["raw_paced"]["p99_ns"])),
            format!("{}/{}", f(&c["ratio_p50_paced"]), f(&c["ratio_p99_paced"])),
            format!("{}/{}", us(&c["graph_e2e"]["p50_ns"]), us(&c["graph_e2e"]["p99_ns"])),
            us(&c["raw_half_rtt"]["p50_ns"]),
        );
    }
    println!();
    println!("every graph hop p50/p99 us (ratio to raw p50/p99); raw Command one-way (the reverse direction)");
    println!(
        "{:<5} {:>3} | {:>28} | {:>28} | {:>28} | {:>11}",
        "wait", "dma", HOPS[0], HOPS[1], HOPS[2], "raw Command"
    );
    for c in configs.iter().filter(|c| !skipped(c) && c["error"].is_null()) {
        let cell = |h: &str| {
            let p = &c["graph_hops"][h];
            let r = &c["hop_ratios"][h];
            format!(
                "{}/{} ({}/{})",
                us(&p["p50_ns"]),
                us(&p["p99_ns"]),
                f(&r["p50"]),
                f(&r["p99"])
            )
        };
        println!(
            "{:<5} {:>3} | {:>28} | {:>28} | {:>28} | {:>11}",
            c["wait"].as_str().unwrap_or("?"),
            dma(c),
            cell(HOPS[0]),
            cell(HOPS[1]),
            cell(HOPS[2]),
            format!("{}/{}", us(&c["raw_back"]["p50_ns"]), us(&c["raw_back"]["p99_ns"])),
        );
    }
    println!("targets: r p50 <= 1.3, r p99 <= 1.5 (graph hop over raw, same wait strategy); took {elapsed_s:.1} s");
}
