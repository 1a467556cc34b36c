//! Raw iceoryx2 exchanges between processes placed as the graph's nodes: the
//! baseline each graph hop is measured against (`selftrig bench latency`).
//!
//! Three peer processes, all started by [`run`] from the `selftrig` binary:
//!
//! * **ping** (placed as the sampler) sends a [`Sample`] and waits for the
//!   answer, a [`Schedule`];
//! * **pong** (placed as the controller) waits for the Sample and answers at
//!   once, as the controller does: a [`Command`] to the plant peer, then the
//!   Schedule to ping;
//! * **plant** (placed as the plant) receives the Commands on a thread of
//!   its own, as the plant's command receiver does, and with
//!   [`Background::PlantTicker`] it also ticks as the plant does: every tick
//!   an absolute `clock_nanosleep`, then a [`Registers`] message published
//!   (and, blocking, notified) to ping, which, paced, waits for the registers
//!   of its tick before sending, as the sampler waits for its sensor.
//!   [`Background::TickerUnread`] ticks the same but ping does not read the
//!   registers (its own timer wakes it): the two tell the ticker's CPU
//!   activity from being woken by its notification.
//!
//! The launcher starts plant, pong, ping, waits until each is connected and
//! then sends `START` to ticker and ping at once, so that ticking and
//! exchanging begin together, as the graph's plant and sampler do at t0.
//!
//! The payloads and ports are the graph's own (`ipc::Outbox`/`Inbox`), so
//! every hop has its counterpart of the same type, placement and wait:
//! Sample ping -> pong (sampler_to_controller), Command pong -> plant
//! (controller_to_plant, always notified) and Schedule pong -> ping
//! (controller_to_sampler). Nothing runs between receive and send. With
//! `WaitMode::Block` a send is followed by `Notifier::notify` and a reader
//! that finds nothing sleeps in `ppoll` on the listener's socket (slices of at most
//! 50 ms); with `WaitMode::Busy` nothing is notified (but the Command) and
//! the reader spins on `receive()`.
//!
//! Timestamps are CLOCK_MONOTONIC and taken where the graph takes them: the
//! sender stamps `sent_ns` inside the fill of the loaned message, after
//! copying the payload in, right before `send()`; the receiver takes `now`
//! right after `receive()` returned the message. Recorded: `forward`
//! (Sample one-way, by pong), `back` (Schedule one-way, by ping), `command`
//! (Command one-way, by plant), `rtt` (ping's send stamp to the Schedule's
//! arrival), ping's wake-up lateness when paced, and the ticker's tick
//! overrun (its `plant_step_overrun`).
//!
//! With `period_ns > 0` ping sends on absolute multiples of the period (as
//! the sampler does in the graph's periodic policy; a wake-up a period or
//! more late skips the deadlines already past, as the sampler's does),
//! otherwise back to back.
//!
//! [`Sample`]: crate::messages::Sample
//! [`Schedule`]: crate::messages::Schedule
//! [`Command`]: crate::messages::Command
//! [`Registers`]: crate::messages::Registers

mod launcher;
mod peers;
mod report;

pub use launcher::run;
pub use peers::peer_main;
pub use report::{new_histogram, percentiles};

use crate::ipc::{IpcError, WaitMode};
use crate::rt::{RtApplied, RtRequest};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Which peer process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Sends a Sample-sized message and times the answer (the sampler's place).
    Ping,
    /// Answers each message with a Command-sized one (the controller's place).
    Pong,
    /// Receives the Commands; ticks like the plant unless the background is idle.
    Plant,
}

impl Side {
    /// The name on the command line of the peer process.
    pub fn name(self) -> &'static str {
        match self {
            Side::Ping => "ping",
            Side::Pong => "pong",
            Side::Plant => "plant",
        }
    }

    /// The side named `s`, if any.
    pub fn parse(s: &str) -> Option<Side> {
        [Side::Ping, Side::Pong, Side::Plant]
            .into_iter()
            .find(|x| x.name() == s)
    }
}

/// What runs beside the exchange.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Background {
    /// The plant peer only receives Commands.
    Idle,
    /// The plant peer also ticks as the plant does, but nobody reads its
    /// Registers: ping's own timer wakes it (the CPU activity alone).
    TickerUnread,
    /// The plant peer ticks as the plant does and ping, paced, waits for
    /// the Registers of its tick as the sampler does: the graph's background.
    PlantTicker,
}

impl Background {
    fn ticks(self) -> bool {
        self != Background::Idle
    }
}

/// One measurement.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PingPongSpec {
    /// Unique per measurement; services live under `selftrig/<run_id>/`.
    pub run_id: String,
    /// How ping and pong wait for a message.
    pub wait: WaitMode,
    /// Placement of ping (use the sampler's).
    pub ping_rt: RtRequest,
    /// Placement of pong (use the controller's).
    pub pong_rt: RtRequest,
    /// Placement of the plant peer (use the plant's).
    pub plant_rt: RtRequest,
    /// What the plant peer does beside the exchange.
    pub background: Background,
    /// The plant peer's tick, ns (the graph's `dt`).
    pub tick_ns: u64,
    /// Recorded round trips.
    pub round_trips: u64,
    /// Round trips before recording starts.
    pub warmup: u64,
    /// Send period; 0 sends back to back.
    pub period_ns: u64,
}

#[derive(Debug, thiserror::Error)]
/// A ping-pong measurement that could not be made.
pub enum PingPongError {
    #[error("{0}")]
    /// iceoryx2 refused a port, a send or a wait.
    Ipc(#[from] IpcError),
    #[error("ping-pong {side} process: {detail}")]
    /// A peer process failed.
    Peer {
        /// `ping`, `pong` or `plant`.
        side: &'static str,
        /// What went wrong.
        detail: String,
    },
    #[error("ping-pong spec: {0}")]
    /// The spec is out of range.
    Spec(String),
    #[error("{0}")]
    /// Spawning or talking to a peer process failed.
    Io(#[from] std::io::Error),
}

fn ipc_err(e: impl Into<IpcError>) -> PingPongError {
    PingPongError::Ipc(e.into())
}

/// Result of one measurement.
#[derive(Debug, Clone)]
pub struct PingPongOutcome {
    /// Sample one-way, ping -> pong (the counterpart of sampler -> controller).
    pub forward: Histogram<u64>,
    /// Schedule one-way, pong -> ping (controller -> sampler).
    pub back: Histogram<u64>,
    /// Command one-way, pong -> plant peer (controller -> plant).
    pub command: Histogram<u64>,
    /// Round trip as ping sees it.
    pub rtt: Histogram<u64>,
    /// Paced ping's wake-up lateness (its sampler_wakeup_lateness).
    pub ping_lateness: Histogram<u64>,
    /// The ticker's tick end past its deadline (its plant_step_overrun); empty when idle.
    pub tick_overrun: Histogram<u64>,
    /// What ping's placement got.
    pub ping_rt: RtApplied,
    /// What pong's placement got.
    pub pong_rt: RtApplied,
    /// What the plant peer's placement got.
    pub plant_rt: RtApplied,
    /// Round trips ping gave up waiting for.
    pub lost: u64,
    /// ping, pong, plant.
    pub pids: [u32; 3],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn side_names_parse() {
        for s in [Side::Ping, Side::Pong, Side::Plant] {
            assert_eq!(Side::parse(s.name()), Some(s));
        }
        assert_eq!(Side::parse("x"), None);
    }
}
