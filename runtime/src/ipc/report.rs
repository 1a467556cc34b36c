//! What each node writes at its end (`DIR/<role>.json` and `.hlog`), and
//! its allocation-free event log.

use crate::clock::{now_ns, ProcessUsage};
use crate::control::{EventKind, NodeEvent};
use crate::integrity::StreamIntegrity;
use crate::latency::{LatencyHist, Percentiles};
use crate::nodes::FailsafeSpan;
use crate::rt::RtApplied;
use crate::rundir;
use crate::summary::{Sampling, Tracking};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::Path;

use super::{ReportError, Role, Traffic};

/// What each node writes to `DIR/<role>.json` for the launcher to merge.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NodeReport {
    /// The node that wrote it.
    pub role: Role,
    /// Its process id.
    pub pid: u32,
    /// What the system granted it (CPU, priority, memory lock).
    pub rt: RtApplied,
    /// Its CPU time, context switches and peak memory.
    pub usage: ProcessUsage,
    /// Messages per stream it publishes or receives.
    pub traffic: BTreeMap<String, Traffic>,
    /// Its latency histograms, by name.
    pub latency_ns: BTreeMap<String, Percentiles>,
    /// Deadlines it missed (see `GraphFacts::deadline_misses`).
    pub deadline_misses: u64,
    /// Wake-ups more than half a tick late (sampler).
    pub late_wakeups: u64,
    /// Controller activations (controller).
    pub activations: u64,
    /// Tracking statistics (plant).
    pub tracking: Option<Tracking>,
    /// Sampling statistics (controller).
    pub sampling: Option<Sampling>,
    /// Generation of the process that wrote this report.
    pub epoch: u64,
    /// Integrity counters of each stream this node receives.
    pub integrity: BTreeMap<String, StreamIntegrity>,
    /// Failsafe stretches (plant).
    pub failsafe: Vec<FailsafeSpan>,
    /// Samples the INDI law refused (controller).
    pub control_refusals: u64,
    /// Samples re-sent because no schedule answered in time (sampler).
    pub resyncs: u64,
    /// Scheduled ticks skipped because the sampler woke after them (sampler).
    pub missed_ticks: u64,
    /// Commands that took effect only after their sampled tick ended (plant).
    #[serde(default)]
    pub commands_applied_after_tick: u64,
    /// Commands dropped because the physics thread fell behind (plant, wall clock).
    #[serde(default)]
    pub command_queue_overflows: u64,
    /// What it noticed on its fault paths.
    pub events: Vec<NodeEvent>,
    /// The process's CPU time over the flight alone, s: CLOCK_PROCESS_CPUTIME_ID
    /// (every thread) read at START and at the end of the last tick, so
    /// start-up (opening ~12 ports a loop) and writing the records are not
    /// in it. The process's figure once: 0 in a loop's own report.
    #[serde(default)]
    pub flight_cpu_s: f64,
    /// How many samples the controller answered in one tick, over every
    /// loop and every tick of the flight (controller, the process's report).
    #[serde(default)]
    pub samples_per_tick: Option<TickLoad>,
}

/// The distribution of a count per tick over the ticks of a flight.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TickLoad {
    /// Ticks counted.
    pub ticks: u64,
    /// Mean per tick.
    pub mean: f64,
    /// Median per tick.
    pub p50: u32,
    /// 99th percentile per tick.
    pub p99: u32,
    /// The most in one tick.
    pub max: u32,
}

impl TickLoad {
    /// The distribution of `counts` (one entry per tick).
    pub fn of(counts: &[u32]) -> Self {
        if counts.is_empty() {
            return Self::default();
        }
        let mut sorted = counts.to_vec();
        sorted.sort_unstable();
        let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
        Self {
            ticks: counts.len() as u64,
            mean: counts.iter().map(|&c| f64::from(c)).sum::<f64>() / counts.len() as f64,
            p50: at(0.5),
            p99: at(0.99),
            max: *sorted.last().expect("not empty"),
        }
    }
}

/// The CPU time of this process so far (every thread), ns.
pub(super) fn process_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime fills the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The process's CPU time over the flight: started at START, read at its end.
pub(super) struct FlightCpu {
    start_ns: u64,
    end_ns: Option<u64>,
}

impl FlightCpu {
    pub(super) fn start() -> Self {
        Self {
            start_ns: process_cpu_ns(),
            end_ns: None,
        }
    }

    /// The flight is over (the first call counts).
    pub(super) fn stop(&mut self) {
        self.end_ns.get_or_insert_with(process_cpu_ns);
    }

    pub(super) fn seconds(&self) -> f64 {
        self.end_ns.unwrap_or_else(process_cpu_ns).saturating_sub(self.start_ns) as f64 * 1e-9
    }
}

impl NodeReport {
    /// The report of `role` in this process, its resource usage read now;
    /// every count zero until the node fills it in.
    pub fn new(role: Role, rt: RtApplied) -> Self {
        Self {
            role,
            pid: std::process::id(),
            rt,
            usage: crate::clock::process_usage(),
            traffic: BTreeMap::new(),
            latency_ns: BTreeMap::new(),
            deadline_misses: 0,
            late_wakeups: 0,
            activations: 0,
            tracking: None,
            sampling: None,
            epoch: 0,
            integrity: BTreeMap::new(),
            failsafe: Vec::new(),
            control_refusals: 0,
            resyncs: 0,
            missed_ticks: 0,
            commands_applied_after_tick: 0,
            command_queue_overflows: 0,
            events: Vec::new(),
            flight_cpu_s: 0.0,
            samples_per_tick: None,
        }
    }
}

/// Fault-path events, kept allocation-free until the report is written.
pub(super) struct EventLog {
    t0: u64,
    events: crate::record::Log<(u64, EventKind)>,
}

impl EventLog {
    pub(super) fn new(t0: u64) -> Self {
        Self {
            t0,
            events: crate::record::Log::with_capacity(4096),
        }
    }

    /// The run started at `t0` (a log made before the start times its
    /// events from there).
    pub(super) fn start(&mut self, t0: u64) {
        self.t0 = t0;
    }

    pub(super) fn note(&mut self, kind: EventKind) {
        self.events.push((now_ns(), kind));
    }

    pub(super) fn into_events(self) -> Vec<NodeEvent> {
        let t0 = self.t0;
        self.events
            .rows()
            .iter()
            .map(|&(at, kind)| NodeEvent {
                at_s: at.saturating_sub(t0) as f64 * 1e-9,
                kind,
            })
            .collect()
    }
}

pub(super) fn write_report(dir: &Path, report: &NodeReport, hists: &[&LatencyHist]) -> Result<(), ReportError> {
    crate::histlog::write(&dir.join(format!("{}.hlog", report.role.name())), hists)?;
    rundir::write_json(&dir.join(format!("{}.json", report.role.name())), report)?;
    Ok(())
}

/// Write what a node measured: for a single loop its report in the run
/// directory as always; for several, each loop's report in `DIR/loop<i>/`
/// and the process's, merged over its loops, in `DIR` (traffic, counters and
/// integrity summed, histograms added, events of every loop in time order,
/// the process's CPU once). `process` fills in what only the process's
/// report holds (its flight CPU, the load per tick).
pub(super) fn write_loop_reports(
    cfg: &super::NodeConfig,
    loops: Vec<(NodeReport, Vec<LatencyHist>)>,
    process: impl Fn(&mut NodeReport),
) -> Result<(), ReportError> {
    let dir = &cfg.out_dir;
    if cfg.loops.is_single() {
        for (mut report, hists) in loops {
            process(&mut report);
            write_report(dir, &report, &hists.iter().collect::<Vec<_>>())?;
        }
        return Ok(());
    }
    let mut merged: Option<(NodeReport, Vec<LatencyHist>)> = None;
    for (i, (report, hists)) in loops.into_iter().enumerate() {
        crate::control::say(&crate::control::FromNode::Writing);
        let loop_dir = cfg.loops.dir(dir, i);
        write_report(&loop_dir, &report, &hists.iter().collect::<Vec<_>>())?;
        match merged.as_mut() {
            None => merged = Some((report, hists)),
            Some((m, mh)) => {
                merge_into(m, report);
                for (a, b) in mh.iter_mut().zip(&hists) {
                    a.add(b);
                }
            }
        }
    }
    if let Some((mut m, mh)) = merged {
        m.latency_ns = percentiles(&mh.iter().collect::<Vec<_>>());
        m.usage = crate::clock::process_usage();
        // Per-loop figures stay in the loop directories.
        m.tracking = None;
        m.sampling = None;
        m.events.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        m.failsafe.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        process(&mut m);
        write_report(dir, &m, &mh.iter().collect::<Vec<_>>())?;
    }
    Ok(())
}

/// Add one loop's report to the process's.
fn merge_into(m: &mut NodeReport, r: NodeReport) {
    for (k, t) in r.traffic {
        *m.traffic.entry(k).or_default() += t;
    }
    for (k, i) in r.integrity {
        *m.integrity.entry(k).or_default() += i;
    }
    m.deadline_misses += r.deadline_misses;
    m.late_wakeups += r.late_wakeups;
    m.activations += r.activations;
    m.control_refusals += r.control_refusals;
    m.resyncs += r.resyncs;
    m.missed_ticks += r.missed_ticks;
    m.commands_applied_after_tick += r.commands_applied_after_tick;
    m.command_queue_overflows += r.command_queue_overflows;
    m.failsafe.extend(r.failsafe);
    m.events.extend(r.events);
}

pub(super) fn percentiles(hists: &[&LatencyHist]) -> BTreeMap<String, Percentiles> {
    hists.iter().map(|h| (h.name.to_string(), h.percentiles())).collect()
}
