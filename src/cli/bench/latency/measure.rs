//! The measurement of one configuration: raw ping-pong parts and the graph
//! run interleaved A/B (b2b, paced, unread, idle, graph, then the same in
//! reverse), merged into one JSON object.

use super::json::{half, machine_goal, pct_json, ratio, ratios, targets};
use super::{RawHop, GRAPH_HOP, HOPS};
use crate::cli::common::CliError;
use crate::cli::run::probe_machine;
use hdrhistogram::Histogram;
use selftrig_runtime::ipc::{Clock, Role, WaitMode};
use selftrig_runtime::latency::Percentiles;
use selftrig_runtime::launch::{launch, new_run_id, LaunchSpec};
use selftrig_runtime::pingpong::{self, Background, PingPongOutcome, PingPongSpec};
use selftrig_runtime::policy::PolicySpec;
use selftrig_runtime::probe::MachineFloor;
use selftrig_runtime::rt::RtRequest;
use selftrig_runtime::scenario::Scenario;
use selftrig_runtime::summary::GraphSummary;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `selftrig` that start a ping-pong peer.
const PEER_ARGS: [&str; 2] = ["bench", "latency-peer"];
/// Raw round trips dropped before recording: none, as the graph drops none.
const RAW_WARMUP: u64 = 0;

pub(super) struct Config {
    pub(super) wait: WaitMode,
    pub(super) hold: bool,
}

impl Config {
    pub(super) fn wait_name(&self) -> &'static str {
        match self.wait {
            WaitMode::Block => "block",
            WaitMode::Busy => "busy",
        }
    }

    pub(super) fn label(&self) -> String {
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

pub(super) struct Bench<'a> {
    pub(super) scenario: Scenario,
    pub(super) policy: PolicySpec,
    pub(super) exe: PathBuf,
    pub(super) root: &'a Path,
    pub(super) samples: u64,
    pub(super) period_ns: u64,
    pub(super) paced_ns: u64,
    pub(super) probe: std::time::Duration,
    /// Machine floors probed so far, per plant placement.
    pub(super) floors: Vec<(RtRequest, MachineFloor)>,
    pub(super) quiet: bool,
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
            record: false,
            machine: Some(machine),
            loops: Default::default(),
            link: None,
        };
        let out = launch(&spec, &mut |_| {}).map_err(|e| CliError::Run(format!("graph ({}): {e}", c.label())))?;
        Ok(out.summary)
    }

    pub(super) fn measure(&mut self, c: &Config, rt: &BTreeMap<String, RtRequest>) -> Result<Value, CliError> {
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
