//! What a graph run's summary.json adds to the core: messaging, CPU,
//! latency, integrity, real-time and supervision facts, merged from the
//! node reports by `launch::merge`.

use super::Summary;
use crate::control::EventKind;
use crate::integrity::StreamIntegrity;
use crate::ipc::{Role, WaitMode};
use crate::latency::Percentiles;
use crate::launch::{EndedGeneration, InjectedFault, Restart};
use crate::probe::MachineFloor;
use crate::rt::RtApplied;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// summary.json of a graph run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphSummary {
    /// What every driver reports.
    #[serde(flatten)]
    pub core: Summary,
    /// What only the process graph knows.
    #[serde(flatten)]
    pub facts: GraphFacts,
}

/// One value per node process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PerNode<T> {
    /// The plant process.
    pub plant: T,
    /// The sampler process.
    pub sampler: T,
    /// The controller process.
    pub controller: T,
}

impl<T> PerNode<T> {
    /// `f` of each node.
    pub fn from_fn(mut f: impl FnMut(Role) -> T) -> Self {
        Self {
            plant: f(Role::Plant),
            sampler: f(Role::Sampler),
            controller: f(Role::Controller),
        }
    }

    /// The value of `role`.
    pub fn get(&self, role: Role) -> &T {
        match role {
            Role::Plant => &self.plant,
            Role::Sampler => &self.sampler,
            Role::Controller => &self.controller,
        }
    }
}

/// Messages published on each counted stream, over every node generation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Messages {
    /// Sampler -> controller.
    pub sample: u64,
    /// Controller -> plant.
    pub command: u64,
    /// Controller -> sampler.
    pub schedule: u64,
    /// The three counted streams together.
    pub total: u64,
    /// Deliveries to subscribers (introspection readers included).
    pub deliveries: u64,
    /// The plant's register publications: the vehicle's sensor hardware, not
    /// messaging, so not in `total`.
    pub registers_uncounted: u64,
}

/// Payload bytes of each counted stream (messages times payload size).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Bytes {
    /// Sampler -> controller.
    pub sample: u64,
    /// Controller -> plant.
    pub command: u64,
    /// Controller -> sampler.
    pub schedule: u64,
    /// The three together.
    pub total: u64,
}

/// Context switches of one process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ContextSwitches {
    /// It blocked (waited for a message or a timer).
    pub voluntary: i64,
    /// It was preempted.
    pub involuntary: i64,
}

/// Wake-ups more than half a tick late.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LateWakeups {
    /// The sampler's, against its scheduled tick.
    pub sampler: u64,
}

/// Integrity of every received stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct IntegritySummary {
    /// As the controller received it.
    pub sample: Option<StreamIntegrity>,
    /// As the plant received it.
    pub command: Option<StreamIntegrity>,
    /// As the sampler received it.
    pub schedule: Option<StreamIntegrity>,
    /// Samples re-sent because no schedule answered in time.
    pub sampler_resyncs: u64,
    /// Samples the controller refused to act on (near-singular B(x) and the like).
    pub control_refusals: u64,
    /// Frames the link's bridges refused to decode (`--link` runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_decode_errors: Option<u64>,
    /// Frames and control messages the link's bridges refused for their
    /// authentication tag (forged, tampered, another pairing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_auth_failures: Option<u64>,
    /// Authentic frames the link's bridges refused as replays (seen
    /// before, or stamped out of bounds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_replays: Option<u64>,
    /// Grounds a vehicle refused because it had paired with another.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_refused_grounds: Option<u64>,
}

/// One stretch of failsafe forces.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FailsafeEngagement {
    /// Run time it began, s.
    pub start_s: f64,
    /// Run time it ended, s; `None` when it lasted to the end.
    pub end_s: Option<f64>,
    /// `end_s - start_s`.
    pub duration_s: Option<f64>,
}

/// The actuators' failsafe over the run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FailsafeSummary {
    /// How many times it engaged.
    pub engagements: usize,
    /// Total time under failsafe, s (an open stretch counts to the end).
    pub total_s: f64,
    /// Each engagement.
    pub spans: Vec<FailsafeEngagement>,
}

/// A node event, with the node that noticed it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ListedEvent {
    /// The node.
    pub node: Role,
    /// Wall time since the run's start, s.
    pub at_s: f64,
    /// What it noticed.
    pub kind: EventKind,
}

/// Everything a graph run's summary adds to the [`Summary`] core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphFacts {
    /// The run's id (its services live under `service_prefix`).
    pub run_id: String,
    /// `selftrig/<run-id>/`.
    pub service_prefix: String,
    /// How nodes waited for messages.
    pub wait: WaitMode,
    /// The last process id of each node.
    pub pids: BTreeMap<String, u32>,
    /// Messages on the counted streams.
    pub messages: Messages,
    /// Their payload bytes.
    pub bytes: Bytes,
    /// Controller activations over every generation.
    pub activations: u64,
    /// CPU time of each node over the flight (its process's clock read at
    /// START and at the end of the last tick: start-up and writing records
    /// left out), plus the whole life of earlier generations.
    pub cpu_s: PerNode<f64>,
    /// User + system CPU time of each node over its whole life, every generation.
    #[serde(default)]
    pub cpu_life_s: PerNode<f64>,
    /// What was summed over node generations, in words.
    pub generations_counted: String,
    /// Node generations that ended before the run did, with their counts.
    pub ended_generations: Vec<EndedGeneration>,
    /// Context switches of each node's last generation.
    pub context_switches: PerNode<ContextSwitches>,
    /// Peak resident set of each node, KiB.
    pub max_rss_kib: PerNode<i64>,
    /// Deadline misses of each node (plant: late ticks; sampler: woke after
    /// the scheduled tick; controller: command out after its tick ended).
    pub deadline_misses: PerNode<u64>,
    /// Wake-ups more than half a tick late.
    pub late_wakeups: LateWakeups,
    /// Scheduled ticks the sampler skipped because it woke after them.
    pub missed_sample_ticks: u64,
    /// Commands that took effect only after their sampled tick ended.
    pub commands_applied_after_tick: u64,
    /// Commands dropped because the plant's physics thread fell behind.
    pub command_queue_overflows: u64,
    /// The command latency the sim clock modelled, us (sim clock only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modelled_command_latency_us: Option<f64>,
    /// What the system granted each node (CPU, priority, memory lock).
    pub rt: PerNode<RtApplied>,
    /// Latency histograms by name (`e2e`, hops, compute, wake-ups), ns.
    pub latency_ns: BTreeMap<String, Percentiles>,
    /// The machine's wake-up floor probed before the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub machine: Option<MachineFloor>,
    /// Integrity of the received streams.
    pub integrity: IntegritySummary,
    /// The failsafe.
    pub failsafe: FailsafeSummary,
    /// Every node event, in time order.
    pub events: Vec<ListedEvent>,
    /// The generation of each node's last report.
    pub epochs: PerNode<u64>,
    /// Injected faults nothing noticed within `graph.fault_detect_within_s`.
    pub faults_undetected: usize,
    /// Restarts of each node.
    pub restarts: BTreeMap<String, u32>,
    /// Every failure and what the supervisor did.
    pub restart_log: Vec<Restart>,
    /// Every injected fault, and when and how it was detected.
    pub faults: Vec<InjectedFault>,
    /// Dead nodes' iceoryx2 resources the launcher could not remove (empty
    /// on a healthy machine).
    pub cleanup_failures: Vec<String>,
    /// Each loop's figures when the graph hosted several (`--loops`; then
    /// the core's samples and windows are over all loops, messages, bytes
    /// and CPU the processes' totals, and each loop's own summary.json is in
    /// `loop<i>/`). Empty for a single loop.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub loops: Vec<LoopFigures>,
    /// The link between the two sites (`--link` runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<super::LinkSummary>,
    /// What recording the run cost (recorded runs only; `--no-record` has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingSummary>,
}

/// The recorder's cost and completeness (`record/`, see `replay`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingSummary {
    /// CPU time of the launcher's recorder thread over the whole run, s.
    pub cpu_s: f64,
    /// `cpu_s` over the sampler's and controller's flight CPU (`cpu_s`),
    /// percent: the recording goal is at most 5.
    pub percent_of_sampler_controller: f64,
    /// Record bytes written (payloads), every file.
    pub bytes: u64,
    /// `bytes` per second of the recording.
    pub bytes_per_s: f64,
    /// Samples and commands recorded, every file (a `--link` run's ground
    /// files too).
    pub records: u64,
    /// Samples and commands counted as published but not in the record (a
    /// recorder that fell a whole buffer behind): 0, or the record cannot replay.
    pub unrecorded: u64,
}

/// One loop of a graph of several, as its own summary says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopFigures {
    /// Its index (`loop<i>/`).
    pub index: usize,
    /// Controller activations.
    pub samples: u64,
    /// Counted messages it sent (samples, commands, schedules).
    pub messages: u64,
    /// Position error RMS over `[onset, end]`, m.
    pub perturbed_pos_rms_m: f64,
    /// Worst position error of the run, m.
    pub pos_max_m: f64,
    /// Time its actuators ran the failsafe, s.
    pub failsafe_s: f64,
    /// Scheduled sample ticks its sampler woke too late for.
    pub missed_sample_ticks: u64,
    /// Commands of its loop that took effect after their sampled tick.
    pub commands_applied_after_tick: u64,
    /// Its end-to-end latency (sample read to command arrival), ns.
    pub e2e_ns: Option<Percentiles>,
    /// Its errors stayed within the divergence bounds.
    pub bounded: bool,
}

impl LoopFigures {
    /// Loop `index`'s figures from its summary.
    pub fn of(index: usize, s: &GraphSummary) -> Self {
        Self {
            index,
            samples: s.core.samples,
            messages: s.facts.messages.total,
            perturbed_pos_rms_m: s.core.perturbed.pos_rms_m,
            pos_max_m: s.core.all.pos_max_m,
            failsafe_s: s.facts.failsafe.total_s,
            missed_sample_ticks: s.facts.missed_sample_ticks,
            commands_applied_after_tick: s.facts.commands_applied_after_tick,
            e2e_ns: s.facts.latency_ns.get("e2e").copied(),
            bounded: s.core.bounded,
        }
    }
}
