#![warn(missing_docs)]
//! The runtime: node logic, its drivers (in-process and, across processes,
//! iceoryx2), scenarios, run records and summaries. The only crate that knows
//! about transports, clocks and files; the math lives in `plant`,
//! `controller` and `scheduler`.
//!
//! ```
//! use selftrig_runtime::{inproc, policy::{PolicyOverrides, PolicySpec}, scenario::Scenario};
//!
//! let mut scenario = Scenario::load("paper-helix").unwrap();
//! scenario.duration_s = 0.1;
//! let policy = PolicySpec::resolve(&scenario, &PolicyOverrides::default()).unwrap();
//! let run = inproc::simulate(&scenario, &policy).unwrap();
//! assert_eq!(run.trajectory.len(), 50);
//! assert!(run.summary.bounded);
//! ```

pub mod clock;
pub mod control;
pub mod family;
pub mod histlog;
pub mod inproc;
pub mod integrity;
pub mod ipc;
pub mod latency;
pub mod launch;
pub mod link;
pub mod loops;
pub mod messages;
pub mod nodes;
pub mod pingpong;
pub mod policy;
pub mod probe;
pub mod record;
pub mod replay;
pub mod rt;
pub mod rundir;
pub mod scenario;
pub mod summary;

/// A node could not be built or could not go on.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The policy of the scenario and the overrides could not be built.
    #[error(transparent)]
    Policy(#[from] policy::PolicyError),
    /// The controller refused its configuration.
    #[error("controller configuration: {0}")]
    ControllerConfig(#[from] selftrig_controller::IndiConfigError),
    /// The controller refused a sample and the run cannot go on.
    #[error("controller refused the sample at t = {t:.3} s: {source}")]
    Control {
        /// Simulated time of the sample, s.
        t: f64,
        /// Why.
        source: nodes::Rejection,
    },
}
