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

pub(super) fn percentiles(hists: &[&LatencyHist]) -> BTreeMap<String, Percentiles> {
    hists.iter().map(|h| (h.name.to_string(), h.percentiles())).collect()
}
