//! Gathering the node reports of a finished graph run into its typed
//! summary.json ([`GraphSummary`]).

use super::faults::attach_faults;
use super::supervisor::Supervisor;
use super::{LaunchError, LaunchSpec};
use crate::control::Totals;
use crate::ipc::{Clock, NodeReport, Role, ServiceNames};
use crate::messages::{Command, Sample, Schedule};
use crate::summary::{
    Bytes, ContextSwitches, FailsafeEngagement, FailsafeSummary, GraphFacts, GraphSummary, IntegritySummary,
    LateWakeups, ListedEvent, Messages, PerNode, RecordingSummary, Summary, Tracking,
};
use std::collections::BTreeMap;
use std::path::Path;

fn read_report(dir: &Path, role: Role) -> Result<NodeReport, LaunchError> {
    let path = dir.join(format!("{}.json", role.name()));
    let text = std::fs::read_to_string(&path).map_err(|e| LaunchError::Report(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| LaunchError::Report(format!("{}: {e}", path.display())))
}

/// What summary.json says was summed over node generations.
const GENERATIONS_COUNTED: &str = "all: earlier generations up to their last heartbeat (messages, bytes, activations) and their reaped CPU time; latency histograms and events of the last generation of each node; `samples`, the sampling statistics and the windows' sample counts of the controller's last generation only (a killed generation reports no per-window counts: after a controller restart `activations` > `samples`)";

/// summary.json of a graph run: the same core as an in-process run, plus
/// messaging, CPU, latency, integrity, real-time and supervision facts.
///
/// Messages, bytes, activations and CPU are summed over every generation of
/// each node: the last one's report plus each earlier one's last heartbeat
/// and reaped CPU time (`ended_generations`). Latency histograms and events
/// are those of the generations that wrote a report; the events, in time
/// order, also decide which injected faults were detected.
///
/// A graph of several loops gets one summary.json per loop in `loop<i>/`
/// (its own reports; messages and activations of the last generation only)
/// beside its scenario.toml, and the run's summary.json over all loops: the
/// core from the loops' ([`Summary::of_loops`]), the rest from the
/// processes' merged reports, each loop's figures in `loops`.
pub(super) fn merge_reports(
    spec: &LaunchSpec,
    pids: &BTreeMap<String, u32>,
    run_id: &str,
    sup: &mut Supervisor,
) -> Result<GraphSummary, LaunchError> {
    let whole = Merge {
        dir: &spec.out_dir,
        scenario: &spec.scenario,
        names: ServiceNames::new(run_id),
        core: None,
        ended: &sup.ended,
    };
    if spec.loops.is_single() {
        let mut injected = std::mem::take(&mut sup.injected);
        let s = merge_dir(spec, pids, run_id, sup, &whole, &mut injected);
        sup.injected = injected;
        return s;
    }
    let mut loops = Vec::with_capacity(spec.loops.count());
    let mut figures = Vec::with_capacity(spec.loops.count());
    for i in 0..spec.loops.count() {
        let dir = spec.loops.dir(&spec.out_dir, i);
        let scenario = spec.loops.scenario_of(&spec.scenario, i);
        crate::rundir::write_scenario(&dir, &scenario)?;
        let one = Merge {
            dir: &dir,
            scenario: &scenario,
            names: ServiceNames::of_loop(run_id, &spec.loops, i),
            core: None,
            ended: &[],
        };
        // A loop's own record of which fault it saw; the run's is below.
        let mut injected = sup.injected.clone();
        let s = merge_dir(spec, pids, run_id, sup, &one, &mut injected)?;
        crate::rundir::write_json(&dir.join(crate::rundir::SUMMARY_FILE), &s)?;
        figures.push(crate::summary::LoopFigures::of(i, &s));
        loops.push(s.core);
    }
    let core = Summary::of_loops(&loops);
    let ended = sup.ended.clone();
    let mut injected = std::mem::take(&mut sup.injected);
    let mut s = merge_dir(
        spec,
        pids,
        run_id,
        sup,
        &Merge {
            core,
            ended: &ended,
            ..whole
        },
        &mut injected,
    )?;
    sup.injected = injected;
    s.facts.loops = figures;
    Ok(s)
}

/// What one merge reads and how.
struct Merge<'a> {
    /// Where the node reports are.
    dir: &'a Path,
    /// What was flown there.
    scenario: &'a crate::scenario::Scenario,
    /// Its services.
    names: ServiceNames,
    /// The core, when the reports carry no tracking of their own (a graph's
    /// process reports merged over its loops).
    core: Option<Summary>,
    /// Earlier generations to count.
    ended: &'a [super::EndedGeneration],
}

fn merge_dir(
    spec: &LaunchSpec,
    pids: &BTreeMap<String, u32>,
    run_id: &str,
    sup: &Supervisor,
    m: &Merge,
    injected: &mut [crate::launch::InjectedFault],
) -> Result<GraphSummary, LaunchError> {
    let dir = m.dir;
    let reports = PerNode {
        plant: read_report(dir, Role::Plant)?,
        sampler: read_report(dir, Role::Sampler)?,
        controller: read_report(dir, Role::Controller)?,
    };
    let (plant, sampler, controller) = (&reports.plant, &reports.sampler, &reports.controller);
    let core = match &m.core {
        Some(c) => c.clone(),
        None => {
            let tracking: Tracking = plant
                .tracking
                .ok_or_else(|| LaunchError::Report("plant report lacks tracking".into()))?;
            let sampling = controller
                .sampling
                .ok_or_else(|| LaunchError::Report("controller report lacks sampling".into()))?;
            Summary::new(m.scenario, &spec.policy, spec.clock.into(), &tracking, &sampling)
        }
    };
    let mut earlier = PerNode::<Totals>::default();
    let mut earlier_cpu = PerNode::<f64>::default();
    for g in m.ended {
        let (t, c) = match g.node {
            Role::Plant => (&mut earlier.plant, &mut earlier_cpu.plant),
            Role::Sampler => (&mut earlier.sampler, &mut earlier_cpu.sampler),
            Role::Controller => (&mut earlier.controller, &mut earlier_cpu.controller),
        };
        *t += g.totals;
        *c += g.cpu_s;
    }
    let published =
        |r: &NodeReport, stream: &str, before: u64| r.traffic.get(stream).map(|t| t.published).unwrap_or(0) + before;
    let delivered = |r: &NodeReport, stream: &str| r.traffic.get(stream).map(|t| t.deliveries).unwrap_or(0);
    let messages = {
        let sample = published(sampler, "sample", earlier.sampler.sample);
        let command = published(controller, "command", earlier.controller.command);
        let schedule = published(controller, "schedule", earlier.controller.schedule);
        Messages {
            sample,
            command,
            schedule,
            total: sample + command + schedule,
            deliveries: delivered(sampler, "sample")
                + delivered(controller, "command")
                + delivered(controller, "schedule"),
            registers_uncounted: published(plant, "registers", 0),
        }
    };
    // Every message of a stream has its payload type's size.
    let size = |n: u64, bytes: usize| n * bytes as u64;
    let bytes = {
        let sample = size(messages.sample, std::mem::size_of::<Sample>());
        let command = size(messages.command, std::mem::size_of::<Command>());
        let schedule = size(messages.schedule, std::mem::size_of::<Schedule>());
        Bytes {
            sample,
            command,
            schedule,
            total: sample + command + schedule,
        }
    };
    let latency_ns = [plant, sampler, controller]
        .iter()
        .flat_map(|r| r.latency_ns.iter().map(|(k, p)| (k.clone(), *p)))
        .collect();
    let failsafe = FailsafeSummary {
        engagements: plant.failsafe.len(),
        total_s: plant
            .failsafe
            .iter()
            .map(|f| f.end_s.unwrap_or(m.scenario.duration_s) - f.start_s)
            // (an empty f64 sum is -0.0)
            .fold(0.0, |a, b| a + b),
        spans: plant
            .failsafe
            .iter()
            .map(|f| FailsafeEngagement {
                start_s: f.start_s,
                end_s: f.end_s,
                duration_s: f.end_s.map(|e| e - f.start_s),
            })
            .collect(),
    };
    let mut events: Vec<ListedEvent> = Role::ALL
        .iter()
        .flat_map(|&node| {
            reports.get(node).events.iter().map(move |e| ListedEvent {
                node,
                at_s: e.at_s,
                kind: e.kind,
            })
        })
        .collect();
    events.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let faults_undetected = attach_faults(
        m.scenario.graph.fault_detect_within_s,
        &events,
        &sup.restart_log,
        injected,
    );
    let facts = GraphFacts {
        run_id: run_id.to_string(),
        service_prefix: m.names.prefix().to_string(),
        wait: spec.wait,
        pids: pids.clone(),
        messages,
        bytes,
        activations: controller.activations + earlier.controller.activations,
        cpu_s: PerNode::from_fn(|n| reports.get(n).flight_cpu_s + earlier_cpu.get(n)),
        cpu_life_s: PerNode::from_fn(|n| reports.get(n).usage.cpu_s + earlier_cpu.get(n)),
        generations_counted: GENERATIONS_COUNTED.into(),
        ended_generations: sup.ended.clone(),
        context_switches: PerNode::from_fn(|n| ContextSwitches {
            voluntary: reports.get(n).usage.voluntary_ctx_switches,
            involuntary: reports.get(n).usage.involuntary_ctx_switches,
        }),
        max_rss_kib: PerNode::from_fn(|n| reports.get(n).usage.max_rss_kib),
        deadline_misses: PerNode::from_fn(|n| reports.get(n).deadline_misses),
        late_wakeups: LateWakeups {
            sampler: sampler.late_wakeups,
        },
        missed_sample_ticks: sampler.missed_ticks,
        commands_applied_after_tick: plant.commands_applied_after_tick,
        command_queue_overflows: plant.command_queue_overflows,
        modelled_command_latency_us: (spec.clock == Clock::Sim).then_some(spec.scenario.graph.command_latency_us),
        rt: PerNode::from_fn(|n| reports.get(n).rt.clone()),
        latency_ns,
        machine: spec.machine,
        integrity: IntegritySummary {
            sample: controller.integrity.get("sample").copied(),
            command: plant.integrity.get("command").copied(),
            schedule: sampler.integrity.get("schedule").copied(),
            sampler_resyncs: sampler.resyncs,
            control_refusals: controller.control_refusals,
            ..IntegritySummary::default()
        },
        failsafe,
        events,
        epochs: PerNode::from_fn(|n| reports.get(n).epoch),
        faults_undetected,
        restarts: sup.restarts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        restart_log: sup.restart_log.clone(),
        faults: injected.to_vec(),
        cleanup_failures: sup.cleanup_failures.clone(),
        loops: Vec::new(),
        link: None,
        recording: None,
    };
    Ok(GraphSummary { core, facts })
}

/// The recorder's cost against the nodes it records, and what it missed.
pub(super) fn recording_summary(stats: &crate::replay::RecordingStats, facts: &GraphFacts) -> RecordingSummary {
    let nodes_cpu = facts.cpu_s.sampler + facts.cpu_s.controller;
    let (samples, commands) = stats.as_published();
    RecordingSummary {
        cpu_s: stats.cpu_s,
        percent_of_sampler_controller: if nodes_cpu > 0.0 {
            100.0 * stats.cpu_s / nodes_cpu
        } else {
            0.0
        },
        bytes: stats.bytes,
        bytes_per_s: if stats.wall_s > 0.0 {
            stats.bytes as f64 / stats.wall_s
        } else {
            0.0
        },
        records: stats.records.values().sum(),
        unrecorded: facts.messages.sample.saturating_sub(samples) + facts.messages.command.saturating_sub(commands),
    }
}
