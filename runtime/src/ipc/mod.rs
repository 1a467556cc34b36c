//! The iceoryx2 driver: each node as its own OS process, talking only through
//! zero-copy publish-subscribe services in shared memory, woken by iceoryx2
//! events (or busy-polling with `--wait busy`).
//!
//! Services, all under the run prefix `selftrig/<run-id>/` so runs never see
//! each other and `iox2 service list` shows one group per run:
//!
//! | service              | pattern | publisher  | subscribers        |
//! |----------------------|---------|------------|--------------------|
//! | `registers`          | pub-sub | plant      | sampler            |
//! | `sample`             | pub-sub | sampler    | controller         |
//! | `command`            | pub-sub | controller | plant, sampler     |
//! | `registers.ready`    | event   | plant      | sampler            |
//! | `sample.ready`       | event   | sampler    | controller         |
//! | `command.ready`      | event   | controller | plant, sampler     |
//!
//! One message per activation: the `command` carries the hold's forces for
//! the plant and the tick of the next read for the sampler
//! ([`Command::next_tick`](crate::messages::Command::next_tick)); one
//! publish reaches both.
//!
//! A graph of several loops (`--loops N`) has one set of the pub-sub
//! services per loop, under `selftrig/<run-id>/loop<i>/`, so `iox2` sees
//! every loop's streams. The three `.ready` events are doorbells, one per
//! stream and run (`ports::Doorbell`): a node publishes the messages of one
//! wake-up for all its loops and rings once (the plant once a tick, the
//! sampler once per pass over the due reads, the controller once per
//! wake-up, or every `COALESCE_NS` while it goes on answering), and the
//! woken node looks at the subscribers of the loops it waits on. A
//! notification is a `sendto` per listener and a wake-up of each: counted
//! per wake-up, not per loop, they no longer grow with the loops a wake-up
//! serves. Each node process serves all its loops from one thread
//! (`multiplex.rs`). A single-loop run's doorbells are its loop's own
//! `.ready` events, which a link bridge notifies and waits on.
//!
//! Every pub-sub service leaves room for two more subscribers (introspection
//! such as `iox2 service hz`, and the launcher's recorder, `crate::replay`,
//! whose subscriber buffers `RECORDER_BUFFER` messages; the nodes' own keep 4).
//! Registers are the vehicle's sensor hardware and are not counted as
//! messaging; Sample and Command are.
//!
//! Control plane (not the control loop): the launcher talks to each node over
//! its stdin/stdout: the node prints `READY` once all its ports are connected,
//! gets `START <t0_ns>`, prints `DONE` when its results are written. A closed
//! stdin stops the node, so no node outlives its launcher.

use crate::loops::LoopSpec;
use crate::policy::PolicySpec;
use crate::rt::RtRequest;
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};

mod controller;
mod errors;
mod handoff;
mod lifecycle;
mod news;
mod plant;
mod ports;
mod report;
mod resources;
mod sampler;

use controller::run_controller;
pub use errors::{HandshakeError, IpcError, OpenError, ReportError, SendError, WaitError};
pub(crate) use lifecycle::request_stop;
use lifecycle::*;
pub use lifecycle::{install_stop_handlers, stop_requested};
use plant::run_plant;
use ports::*;
pub(crate) use ports::{create_node, Doorbell, Inbox, Outbox, Subscription, Wake};
pub use ports::{pubsub, ServiceNames, Traffic};
use report::*;
pub use report::{NodeReport, TickLoad};
pub use resources::{cleanup_dead_nodes, run_resources, Cleanup, ResourceError};
use sampler::run_sampler;

type Svc = ipc::Service;

/// Top-level name under which every run's services live.
pub const SERVICE_ROOT: &str = "selftrig";

/// Which node a process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The vehicle: physics, actuators, sensor registers.
    Plant,
    /// Reads the registers when the schedule says.
    Sampler,
    /// INDI and the trigger policy.
    Controller,
}

impl Role {
    /// Every role, in start order.
    pub const ALL: [Role; 3] = [Role::Plant, Role::Sampler, Role::Controller];

    /// Its name in processes, files and services.
    pub fn name(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Sampler => "sampler",
            Role::Controller => "controller",
        }
    }

    /// The role named `s`.
    pub fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }
}

/// Lockstep virtual time or real time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Lockstep virtual time: exact and reproducible.
    Sim,
    /// Real time, CLOCK_MONOTONIC.
    Wall,
}

impl Clock {
    /// Its name on the command line and in summaries.
    pub fn name(self) -> &'static str {
        match self {
            Clock::Sim => "sim",
            Clock::Wall => "wall",
        }
    }
}

/// How a node waits for its next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaitMode {
    /// Sleep in the kernel until an iceoryx2 event wakes the node.
    Block,
    /// Spin on the subscriber (lowest latency, burns a core).
    Busy,
}

/// Everything a node process needs, written by the launcher as JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NodeConfig {
    /// The run id (services live under `selftrig/<run-id>/`).
    pub run_id: String,
    /// The run directory.
    pub out_dir: PathBuf,
    /// The scenario, as TOML.
    pub scenario_toml: String,
    /// The trigger policy, resolved.
    pub policy: PolicySpec,
    /// Lockstep or real time.
    pub clock: Clock,
    /// How nodes wait for messages.
    pub wait: WaitMode,
    /// RT placement per node name.
    pub rt: BTreeMap<String, RtRequest>,
    /// How many loops the graph hosts and what each flies (one, unless
    /// `--loops`).
    #[serde(default)]
    pub loops: LoopSpec,
    /// Keep every tick in trajectory.csv and every activation in samples.csv
    /// (a long soak keeps only statistics, so memory stays flat).
    #[serde(default = "yes")]
    pub record_trajectory: bool,
    /// Record the run for `selftrig replay` (the plant keeps its receipts;
    /// the launcher records the messages), see [`crate::replay`].
    #[serde(default)]
    pub record: bool,
}

fn yes() -> bool {
    true
}

impl NodeConfig {
    /// The scenario of the run.
    pub fn scenario(&self) -> Result<Scenario, IpcError> {
        Scenario::parse(&self.scenario_toml, "<run config>").map_err(|e| IpcError::Config(e.to_string()))
    }
}

/// Entry point of a node process: `selftrig node <role> --config FILE`.
pub fn node_main(role: Role, config_path: &Path) -> Result<(), IpcError> {
    install_stop_handlers();
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) };
    let text = std::fs::read_to_string(config_path)
        .map_err(|e| IpcError::Config(format!("{}: {e}", config_path.display())))?;
    let cfg: NodeConfig = serde_json::from_str(&text).map_err(|e| IpcError::Config(e.to_string()))?;
    spawn_control_reader();
    let rt_req = cfg.rt.get(role.name()).copied().unwrap_or_default();
    let (rt, _dma_guard) = crate::rt::apply(&rt_req, role.name());
    let node = create_node(&format!("selftrig-{}-{}", role.name(), cfg.run_id))?;
    match role {
        Role::Plant => run_plant(&cfg, &node, rt),
        Role::Sampler => run_sampler(&cfg, &node, rt),
        Role::Controller => run_controller(&cfg, &node, rt),
    }
}
