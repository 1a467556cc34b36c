//! The node logic, written once: what the plant, the sampler and the
//! controller do with each message. Drivers (in-process, iceoryx2) only move
//! messages and wait; they never duplicate a decision made here.
//!
//! Integrity rules live here too, so every driver enforces them: a message
//! that is a duplicate, stale, or carries NaN/inf is counted and dropped, and
//! never reaches the actuators.
//!
//! # Example
//!
//! The three nodes driven by hand in lockstep, as the in-process driver
//! (`inproc::simulate`) does: the sampler reads when it is due, the
//! controller answers the sample with one command (forces for the plant,
//! the next read for the sampler), and the plant steps one tick at a time.
//! In the process graph each `&cmd` / `&sample` below is a zero-copy
//! message instead; the calls are the same.
//!
//! ```
//! use selftrig_runtime::messages::Command;
//! use selftrig_runtime::nodes::{CommandRejection, ControllerNode, PlantNode, SamplerNode};
//! use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
//! use selftrig_runtime::scenario::Scenario;
//!
//! let scenario = Scenario::load("paper-helix").unwrap();
//! let policy = PolicySpec::resolve(&scenario, &PolicyOverrides::default()).unwrap();
//! let ticks = 250; // 0.5 s at 2 ms
//! let mut plant = PlantNode::new(&scenario, ticks);
//! let mut sampler = SamplerNode::new();
//! let mut controller = ControllerNode::new(&scenario, &policy, ticks as usize).unwrap();
//! let mut cmd = Command::default();
//!
//! while !plant.finished() {
//!     if sampler.due(plant.tick()) {
//!         let sample = sampler.read(&plant.registers(), 0, 0); // sim clock: no timestamps
//!         let out = controller.on_sample(&sample, 0, None, &mut cmd).unwrap();
//!         assert!((1..=scenario.trigger.m_max as u32).contains(&out.m));
//!         plant.receive_command_now(&cmd).outcome.unwrap(); // takes effect at once: no modelled latency
//!         let _ = sampler.apply_command(&cmd);
//!         assert_eq!(sampler.next_tick(), plant.tick() + u64::from(out.m));
//!     }
//!     plant.step();
//! }
//! let samples = controller.log().rows().len() as u64;
//! assert!(samples < ticks, "self-triggered: fewer samples than ticks ({samples})");
//! assert_eq!(plant.command_integrity().accepted, samples);
//!
//! // A command delivered twice is counted as a duplicate and not applied again.
//! assert_eq!(plant.receive_command_now(&cmd).outcome, Err(CommandRejection::Duplicate));
//! assert_eq!(plant.command_integrity().duplicates, 1);
//! assert_eq!(plant.command_integrity().accepted, samples);
//! ```

mod answer_timeout;
mod controller;
mod plant;
mod read_book;
mod sampler;

pub use answer_timeout::AnswerTimeout;
pub use controller::{ControllerNode, FEEDFORWARD_TABLE_TICKS};
pub use plant::PlantNode;
pub use read_book::ReadBook;
pub use sampler::SamplerNode;

use selftrig_controller::ControlError;
use serde::{Deserialize, Serialize};

/// One stretch during which the actuators ran the failsafe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FailsafeSpan {
    /// Simulated time it engaged, s.
    pub start_s: f64,
    /// None while still engaged at the end of the run.
    pub end_s: Option<f64>,
}

/// What the actuators are doing during a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActuatorMode {
    /// Playing the current command's horizon.
    Horizon,
    /// Past the horizon, within the grace time: holding the last force.
    Hold,
    /// No valid command for longer than the grace time.
    Failsafe,
}

/// Why the plant refused a command: it never reaches the actuators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandRejection {
    #[error("duplicate or out-of-order command")]
    /// Its sequence number is not newer than the last accepted one.
    Duplicate,
    #[error("command carries NaN or infinity, or an invalid horizon")]
    /// NaN or infinity in a force, or a horizon of 0 or more than [`MAX_HORIZON`](crate::messages::MAX_HORIZON) ticks.
    NonFinite,
    /// Its whole horizon had passed when it arrived: acting on it would
    /// replay old forces.
    #[error("command arrived after its whole horizon")]
    Stale,
    /// It answers a refused sample: no forces, only the sampler's next read.
    /// Neither stale nor invalid; the current horizon plays on.
    #[error("command carries no forces (it answers a refused sample)")]
    NoForces,
}

/// What the plant did with one received command: the gap before it (so a
/// driver never diffs counters to notice lost commands) and its fate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub struct Receipt {
    /// Commands missing in the sequence just before this one.
    pub missed_before: u64,
    /// Queued to take effect at its arrival, or why it was dropped.
    pub outcome: Result<Accepted, CommandRejection>,
}

/// A command the plant accepted, and when it takes effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Accepted {
    /// Arrival, ns after the start of the sampled tick (the command's delay).
    pub delay_ns: u64,
}

/// What happened to the actuators during one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepEvents {
    /// Commands that took effect during the tick.
    pub commands_applied: u32,
    /// The failsafe took over at the start of the tick.
    pub failsafe_engaged: bool,
    /// A valid command ended a failsafe span during the tick.
    pub failsafe_released: bool,
}

/// Why the controller did not answer a sample.
#[derive(Debug, thiserror::Error)]
pub enum Rejection {
    #[error("duplicate or out-of-order sample")]
    /// Its sequence number is not newer than the last accepted one.
    Duplicate,
    #[error("sample carries NaN or infinity")]
    /// NaN or infinity in the state or the measured acceleration.
    NonFinite,
    #[error("sample is {age_ms:.2} ms old")]
    /// Older than `graph.max_sample_age_s` when the controller saw it (wall clock).
    Stale {
        /// How old, ms.
        age_ms: f64,
    },
    #[error(transparent)]
    /// The controller refused to invert B(x) (or another INDI check).
    Control(#[from] ControlError),
}

impl Rejection {
    /// Whether the command written for the refused sample answers it (all
    /// but a duplicate, which the sampler is not waiting for): send it.
    pub fn answered(&self) -> bool {
        !matches!(self, Rejection::Duplicate)
    }
}

/// What one activation decided, for the node's own bookkeeping.
#[derive(Debug, Clone, Copy)]
pub struct ActivationOutcome {
    /// The hold m_k chosen, ticks.
    pub m: u32,
    /// Lyapunov value V(xi_k) at the sample.
    pub v: f64,
    /// Time spent in the trigger policy's decision, ns (0 when not timed).
    pub decision_ns: u64,
}
