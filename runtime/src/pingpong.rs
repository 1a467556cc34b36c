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
//! that finds nothing sleeps in `Listener::timed_wait` (slices of at most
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

use crate::clock::{now_ns, sleep_until};
use crate::control::{say, FromNode};
use crate::ipc::{
    self as graph, install_stop_handlers, stop_requested, Inbox, IpcError, Outbox, ServiceNames, WaitError, WaitMode,
};
use crate::latency::Percentiles;
use crate::messages::{Command, Registers, Sample, Schedule, LAYOUT_VERSION};
use crate::rt::{RtApplied, RtRequest};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

type Svc = ipc::Service;

/// Set by a `START` line on stdin: the launcher's go, once every peer is connected.
static START: AtomicBool = AtomicBool::new(false);

/// Wait for the launcher's `START`; false when stopped first.
fn await_start() -> bool {
    while !START.load(Ordering::Acquire) {
        if stop_requested() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    true
}

/// Highest trackable value, as in `latency::LatencyHist`: 10 s.
const MAX_NS: u64 = 10_000_000_000;
/// How long ping waits for one answer before counting the round trip lost.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);
/// Consecutive lost round trips after which ping gives up (pong is gone).
const MAX_CONSECUTIVE_LOSSES: u64 = 5;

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
    /// iceoryx2 refused a port, a send or a wait.
    #[error("{0}")]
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

/// The plant-like ticker's command receiver thread, in error messages.
const RECEIVER: &str = "ping-pong command receiver";

/// A latency histogram with the same bounds as the graph's.
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid")
}

fn record(h: &mut Histogram<u64>, earlier: u64, later: u64) {
    if earlier != 0 && later >= earlier {
        let _ = h.record((later - earlier).clamp(1, MAX_NS));
    }
}

/// The graph's percentile summary of a histogram.
pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
    Percentiles::of(h)
}

fn encode(h: &Histogram<u64>) -> String {
    let mut buf = Vec::new();
    hdrhistogram::serialization::Serializer::serialize(
        &mut hdrhistogram::serialization::V2Serializer::new(),
        h,
        &mut buf,
    )
    .expect("serializing into memory");
    buf.iter().map(|b| format!("{b:02x}")).collect()
}

fn decode(hex: &str) -> Result<Histogram<u64>, PingPongError> {
    let bad = |e: String| PingPongError::Spec(format!("histogram from peer: {e}"));
    if hex.len() % 2 != 0 {
        return Err(bad("odd hex length".into()));
    }
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16))
        .collect::<Result<_, _>>()
        .map_err(|e| bad(e.to_string()))?;
    hdrhistogram::serialization::Deserializer::new()
        .deserialize(&mut &bytes[..])
        .map_err(|e| bad(format!("{e:?}")))
}

/// Histograms a peer reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Hist {
    /// pong: Sample one-way.
    Forward,
    /// ping: Schedule one-way.
    Back,
    /// ping: send stamp to the Schedule's arrival.
    Rtt,
    /// ping, paced: wake-up to reading the registers, past the deadline.
    Lateness,
    /// plant: Command one-way.
    Command,
    /// plant, ticking: tick end past its deadline.
    TickOverrun,
}

/// What one peer reports on its stdout when it is done.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PeerReport {
    side: Side,
    pid: u32,
    rt: RtApplied,
    /// V2-serialized histograms, hex.
    hists: BTreeMap<Hist, String>,
    round_trips: u64,
    lost: u64,
    /// Messages that were not the awaited one (stale answers).
    stale: u64,
}

impl PeerReport {
    fn new(side: Side, rt: RtApplied, hists: &[(Hist, &Histogram<u64>)]) -> Self {
        Self {
            side,
            pid: std::process::id(),
            rt,
            hists: hists.iter().map(|(k, h)| (*k, encode(h))).collect(),
            round_trips: 0,
            lost: 0,
            stale: 0,
        }
    }

    fn hist(&self, k: Hist) -> Result<Histogram<u64>, PingPongError> {
        match self.hists.get(&k) {
            Some(hex) => decode(hex),
            None => Ok(new_histogram()),
        }
    }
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

// ------------------------------------------------------------------ ports

// Ports are built exactly as the graph builds them (ipc.rs), so the
// baseline differs from a graph hop only in what runs between messages.
fn create_node(name: &str) -> Result<Node<Svc>, PingPongError> {
    graph::create_node(name).map_err(ipc_err)
}

// ------------------------------------------------------------------ peers

/// Entry point of a peer process (`selftrig bench latency-peer <side> --spec JSON`).
pub fn peer_main(side: Side, spec_json: &str) -> Result<(), PingPongError> {
    install_stop_handlers();
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) };
    let spec: PingPongSpec = serde_json::from_str(spec_json).map_err(|e| PingPongError::Spec(e.to_string()))?;
    if spec.tick_ns == 0 {
        return Err(PingPongError::Spec("tick_ns must be positive".into()));
    }
    // `START` starts the measurement; a closed stdin (the launcher is done
    // or gone) stops the peer.
    std::thread::spawn(|| {
        let mut line = String::new();
        let stdin = std::io::stdin();
        while stdin.lock().read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
            if line.trim() == "START" {
                START.store(true, Ordering::Release);
            }
            line.clear();
        }
        graph::request_stop();
    });
    let req = match side {
        Side::Ping => spec.ping_rt,
        Side::Pong => spec.pong_rt,
        Side::Plant => spec.plant_rt,
    };
    let (rt, _dma_guard) = crate::rt::apply(&req, side.name());
    let names = ServiceNames::new(&spec.run_id);
    let node = create_node(&format!("selftrig-{}-{}", side.name(), spec.run_id))?;
    let report = match side {
        Side::Ping => run_ping(&spec, &names, &node, rt)?,
        Side::Pong => run_pong(&spec, &names, &node, rt)?,
        Side::Plant => run_plant(&spec, &names, &node, rt)?,
    };
    say(&format!(
        "RESULT {}",
        serde_json::to_string(&report).expect("report serializes")
    ));
    Ok(())
}

fn run_plant(
    spec: &PingPongSpec,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<PeerReport, PingPongError> {
    // As the graph's plant in wall clock: a thread (inheriting CPU and
    // priority) blocks on the command event and stamps each arrival.
    let done = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = channel();
    let (d, run_id, warmup) = (done.clone(), spec.run_id.clone(), spec.warmup);
    let receiver = std::thread::Builder::new().name("plant-commands".into()).spawn(
        move || -> Result<Histogram<u64>, PingPongError> {
            // iceoryx2 ipc ports cannot cross threads: this thread owns its own node.
            let names = ServiceNames::new(&run_id);
            let opened = create_node(&format!("selftrig-plant-rx-{run_id}")).and_then(|n| {
                Ok((
                    Inbox::<Command>::open(&n, &names, "command", WaitMode::Block).map_err(ipc_err)?,
                    n,
                ))
            });
            let (mut inbox, _node) = match opened {
                Ok(v) => {
                    let _ = ready_tx.send(Ok(()));
                    v
                }
                Err(e) => {
                    // The spawner reports the failure; this thread just ends.
                    let _ = ready_tx.send(Err(e));
                    return Err(ipc_err(WaitError::ThreadDied(RECEIVER)));
                }
            };
            let mut command = new_histogram();
            while !d.load(Ordering::Relaxed) && !stop_requested() {
                if let Some(c) = inbox.next(Duration::from_millis(50)).map_err(ipc_err)? {
                    let now = now_ns();
                    if c.sample_seq >= warmup {
                        record(&mut command, c.sent_ns, now);
                    }
                }
            }
            Ok(command)
        },
    )?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(e),
        Err(_) => return Err(ipc_err(WaitError::ThreadDied(RECEIVER))),
    }
    let mut overrun = new_histogram();
    let mut ticks = 0u64;
    if spec.background.ticks() {
        let mut registers = Outbox::<Registers>::open(node, names, "registers", spec.wait).map_err(ipc_err)?;
        say(&FromNode::Ready);
        // Tick from when ping starts, as the plant ticks from the graph's start.
        await_start();
        let tick = spec.tick_ns;
        // Absolute multiples of the tick: ping, paced, uses the same grid.
        let mut deadline = (now_ns() / tick + 1) * tick;
        let regs = Registers {
            layout: LAYOUT_VERSION,
            ..Registers::default()
        };
        while !stop_requested() {
            sleep_until(deadline);
            registers
                .send(|r| {
                    *r = Registers {
                        tick: deadline / tick,
                        ..regs
                    };
                    r.published_ns = now_ns();
                })
                .map_err(ipc_err)?;
            record(&mut overrun, deadline, now_ns().max(deadline + 1));
            ticks += 1;
            deadline += tick;
        }
    } else {
        say(&FromNode::Ready);
        while !stop_requested() {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    done.store(true, Ordering::Relaxed);
    let command = receiver
        .join()
        .map_err(|_| ipc_err(WaitError::ThreadDied(RECEIVER)))??;
    let mut report = PeerReport::new(
        Side::Plant,
        rt,
        &[(Hist::Command, &command), (Hist::TickOverrun, &overrun)],
    );
    report.round_trips = ticks;
    Ok(report)
}

fn run_pong(
    spec: &PingPongSpec,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<PeerReport, PingPongError> {
    // The graph's own ports: the baseline runs the very send and wait code of a hop.
    let mut samples = Inbox::<Sample>::open(node, names, "sample", spec.wait).map_err(ipc_err)?;
    // As the controller: the plant's receiver always blocks, so Commands are always notified.
    let mut commands = Outbox::<Command>::open(node, names, "command", WaitMode::Block).map_err(ipc_err)?;
    let mut schedules = Outbox::<Schedule>::open(node, names, "schedule", spec.wait).map_err(ipc_err)?;
    say(&FromNode::Ready);
    let mut forward = new_histogram();
    let mut answered = 0u64;
    let mut command = Command::default();
    let mut schedule = Schedule::default();
    while !stop_requested() {
        let Some(s) = samples.next(Duration::from_millis(50)).map_err(ipc_err)? else {
            continue;
        };
        let t_in = now_ns();
        if s.seq >= spec.warmup {
            record(&mut forward, s.sent_ns, t_in);
        }
        command.seq = s.seq;
        command.sample_seq = s.seq;
        command.first_tick = s.tick;
        command.sample_read_ns = s.read_ns;
        commands
            .send(|m| {
                *m = command;
                m.sent_ns = now_ns();
            })
            .map_err(ipc_err)?;
        schedule.seq = s.seq;
        schedule.sample_seq = s.seq;
        schedule.next_tick = s.tick + 1;
        schedule.sample_read_ns = s.read_ns;
        schedules
            .send(|m| {
                *m = schedule;
                m.sent_ns = now_ns();
            })
            .map_err(ipc_err)?;
        answered += 1;
    }
    let mut report = PeerReport::new(Side::Pong, rt, &[(Hist::Forward, &forward)]);
    report.round_trips = answered;
    Ok(report)
}

/// The registers of the tick at or after `deadline`, waiting for them as the
/// sampler waits for its sensor (drain, then wait for the next).
fn await_registers(
    registers: &mut Inbox<Registers>,
    last: &mut Option<Registers>,
    due_tick: u64,
) -> Result<bool, PingPongError> {
    loop {
        if let Some(r) = registers.latest().map_err(ipc_err)? {
            *last = Some(r);
        }
        if matches!(last, Some(r) if r.tick >= due_tick) {
            return Ok(true);
        }
        match registers.next(REPLY_TIMEOUT).map_err(ipc_err)? {
            Some(r) => *last = Some(r),
            None if stop_requested() => return Ok(false),
            None => {
                return Err(PingPongError::Peer {
                    side: "plant",
                    detail: "no registers within 1 s".into(),
                })
            }
        }
    }
}

fn run_ping(
    spec: &PingPongSpec,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<PeerReport, PingPongError> {
    let paced = spec.period_ns > 0;
    // Paced beside the ticker, ping reads the registers of its tick first, as the sampler does.
    let mut registers = if paced && spec.background == Background::PlantTicker {
        Some(Inbox::<Registers>::open(node, names, "registers", spec.wait).map_err(ipc_err)?)
    } else {
        None
    };
    let mut samples = Outbox::<Sample>::open(node, names, "sample", spec.wait).map_err(ipc_err)?;
    let mut schedules = Inbox::<Schedule>::open(node, names, "schedule", spec.wait).map_err(ipc_err)?;
    // pong's ports exist before ping starts (it printed READY); wait until
    // they are visible so the first Sample is not lost (history 0), then
    // for the launcher's go (the ticker starts at the same moment).
    let start = Instant::now();
    while samples.readers().0 == 0 || samples.readers().1 == 0 {
        if stop_requested() || start.elapsed() > Duration::from_secs(20) {
            return Err(PingPongError::Peer {
                side: "pong",
                detail: "never connected".into(),
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    say(&FromNode::Ready);
    if !await_start() {
        return Err(PingPongError::Peer {
            side: "ping",
            detail: "stopped before the start".into(),
        });
    }
    let mut back = new_histogram();
    let mut rtt = new_histogram();
    let mut lateness = new_histogram();
    let (mut lost, mut stale, mut consecutive) = (0u64, 0u64, 0u64);
    let total = spec.warmup + spec.round_trips;
    let tick = spec.tick_ns;
    // Deadlines on the plant peer's grid (absolute multiples of the tick), a few ticks out.
    let t0 = (now_ns() / tick + 2) * tick;
    let mut last_regs = None;
    let mut msg = Sample {
        layout: LAYOUT_VERSION,
        ..Sample::default()
    };
    // Index of the next deadline: like the sampler, a ping that woke a
    // period or more late skips the deadlines already past rather than
    // catching up back to back.
    let mut k = 0u64;
    for seq in 0..total {
        if stop_requested() {
            break;
        }
        let scheduled = t0 + k * spec.period_ns;
        if paced {
            sleep_until(scheduled);
            if let Some(regs) = registers.as_mut() {
                if !await_registers(regs, &mut last_regs, scheduled.div_ceil(tick))? {
                    break;
                }
            }
        }
        msg.seq = seq;
        msg.tick = seq;
        msg.scheduled_ns = scheduled;
        msg.read_ns = now_ns();
        if paced {
            if seq >= spec.warmup {
                record(&mut lateness, scheduled, msg.read_ns.max(scheduled + 1));
            }
            k = k.max((msg.read_ns - t0) / spec.period_ns) + 1;
        }
        // Stamped as the sampler stamps: inside the fill, right before send().
        let mut sent = 0;
        samples
            .send(|m| {
                *m = msg;
                sent = now_ns();
                m.sent_ns = sent;
            })
            .map_err(ipc_err)?;
        let reply = loop {
            match schedules.next(REPLY_TIMEOUT).map_err(ipc_err)? {
                Some(c) if c.sample_seq == seq => break Some(c),
                Some(_) => stale += 1,
                None => break None,
            }
        };
        let t_back = now_ns();
        match reply {
            Some(c) => {
                consecutive = 0;
                if seq >= spec.warmup {
                    record(&mut back, c.sent_ns, t_back);
                    record(&mut rtt, sent, t_back);
                }
            }
            None => {
                lost += 1;
                consecutive += 1;
                if consecutive >= MAX_CONSECUTIVE_LOSSES {
                    return Err(PingPongError::Peer {
                        side: "pong",
                        detail: format!("{consecutive} round trips in a row unanswered"),
                    });
                }
            }
        }
    }
    let mut report = PeerReport::new(
        Side::Ping,
        rt,
        &[(Hist::Back, &back), (Hist::Rtt, &rtt), (Hist::Lateness, &lateness)],
    );
    report.round_trips = total;
    report.lost = lost;
    report.stale = stale;
    Ok(report)
}

// ------------------------------------------------------------------ launcher

struct Peer {
    side: Side,
    child: Child,
    lines: Receiver<Option<String>>,
}

impl Peer {
    fn spawn(exe: &Path, peer_args: &[&str], side: Side, spec_json: &str) -> Result<Self, PingPongError> {
        let mut child = Process::new(exe)
            .args(peer_args)
            .arg(side.name())
            .arg("--spec")
            .arg(spec_json)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| PingPongError::Peer {
                side: side.name(),
                detail: format!("cannot start {}: {e}", exe.display()),
            })?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(Some(line)).is_err() {
                    return;
                }
            }
            let _ = tx.send(None);
        });
        Ok(Self { side, child, lines: rx })
    }

    /// The rest of the first line starting with `prefix`.
    fn expect(&mut self, prefix: &str, budget: Duration) -> Result<String, PingPongError> {
        let start = Instant::now();
        loop {
            if stop_requested() {
                return Err(PingPongError::Peer {
                    side: self.side.name(),
                    detail: "interrupted".into(),
                });
            }
            let left = budget.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(PingPongError::Peer {
                    side: self.side.name(),
                    detail: format!("no {prefix} within {budget:?}"),
                });
            }
            match self.lines.recv_timeout(left.min(Duration::from_millis(100))) {
                Ok(Some(line)) => {
                    if let Some(rest) = line.strip_prefix(prefix) {
                        return Ok(rest.trim().to_string());
                    }
                }
                Ok(None) | Err(RecvTimeoutError::Disconnected) => {
                    let status = self
                        .child
                        .wait()
                        .map(|s| s.to_string())
                        .unwrap_or_else(|e| e.to_string());
                    return Err(PingPongError::Peer {
                        side: self.side.name(),
                        detail: format!("exited ({status}) before {prefix}"),
                    });
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
        }
    }

    fn send_line(&mut self, line: &str) -> Result<(), PingPongError> {
        let stdin = self.child.stdin.as_mut().expect("piped until finish");
        writeln!(stdin, "{line}")
            .and_then(|_| stdin.flush())
            .map_err(|e| PingPongError::Peer {
                side: self.side.name(),
                detail: format!("cannot write to its stdin: {e}"),
            })
    }

    /// Close stdin (the peer stops), wait a little, then kill.
    fn finish(&mut self, grace: Duration) {
        self.child.stdin.take();
        let start = Instant::now();
        while start.elapsed() < grace {
            if !matches!(self.child.try_wait(), Ok(None)) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Run one ping-pong: start pong, then ping, collect both reports, stop both.
/// `peer_args` are the arguments of `exe` before `<side> --spec JSON`.
pub fn run(spec: &PingPongSpec, exe: &Path, peer_args: &[&str]) -> Result<PingPongOutcome, PingPongError> {
    install_stop_handlers();
    let json = serde_json::to_string(spec).expect("spec serializes");
    // Readers first: the plant peer's command receiver, then pong, then ping.
    let mut plant = Peer::spawn(exe, peer_args, Side::Plant, &json)?;
    let mut pong: Option<Peer> = None;
    let result = (|| {
        plant.expect("READY", Duration::from_secs(20))?;
        let pong = pong.insert(Peer::spawn(exe, peer_args, Side::Pong, &json)?);
        pong.expect("READY", Duration::from_secs(20))?;
        let mut ping = Peer::spawn(exe, peer_args, Side::Ping, &json)?;
        ping.expect("READY", Duration::from_secs(20))?;
        for p in [&mut plant, &mut ping] {
            p.send_line("START")?;
        }
        let run_s = (spec.warmup + spec.round_trips) as f64 * (spec.period_ns as f64 * 1e-9 + 2e-4);
        let ping_result = ping.expect("RESULT ", Duration::from_secs_f64(run_s + 30.0));
        ping.finish(Duration::from_secs(2));
        let ping_report = ping_result.and_then(|r| report_of(Side::Ping, &r))?;
        let collect = |peer: &mut Peer| {
            peer.child.stdin.take();
            report_of(peer.side, &peer.expect("RESULT ", Duration::from_secs(5))?)
        };
        let pong_report = collect(pong)?;
        let plant_report = collect(&mut plant)?;
        Ok(PingPongOutcome {
            forward: pong_report.hist(Hist::Forward)?,
            back: ping_report.hist(Hist::Back)?,
            command: plant_report.hist(Hist::Command)?,
            rtt: ping_report.hist(Hist::Rtt)?,
            ping_lateness: ping_report.hist(Hist::Lateness)?,
            tick_overrun: plant_report.hist(Hist::TickOverrun)?,
            ping_rt: ping_report.rt,
            pong_rt: pong_report.rt,
            plant_rt: plant_report.rt,
            lost: ping_report.lost,
            pids: [ping_report.pid, pong_report.pid, plant_report.pid],
        })
    })();
    if let Some(p) = pong.as_mut() {
        p.finish(Duration::from_secs(2));
    }
    plant.finish(Duration::from_secs(2));
    if result.is_err() {
        // The run already failed; a cleanup failure is only worth a warning.
        crate::launch::warn_cleanup(crate::ipc::cleanup_dead_nodes());
    }
    result
}

fn report_of(side: Side, json: &str) -> Result<PeerReport, PingPongError> {
    serde_json::from_str(json).map_err(|e| PingPongError::Spec(format!("{} report: {e}", side.name())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_round_trips_through_hex() {
        let mut h = new_histogram();
        for v in [1u64, 500, 20_000, 3_000_000] {
            h.record(v).unwrap();
        }
        let back = decode(&encode(&h)).unwrap();
        assert_eq!(back.len(), 4);
        assert_eq!(percentiles(&back), percentiles(&h));
    }

    #[test]
    fn side_names_parse() {
        for s in [Side::Ping, Side::Pong, Side::Plant] {
            assert_eq!(Side::parse(s.name()), Some(s));
        }
        assert_eq!(Side::parse("x"), None);
    }
}
