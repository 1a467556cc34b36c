//! Raw iceoryx2 ping-pong between two processes: the baseline one graph hop
//! is measured against (`selftrig bench latency`).
//!
//! Two peer processes, both started by [`run`] from the `selftrig` binary:
//!
//! * **ping** (placed like the sampler) sends a [`Sample`] and waits for the
//!   answer;
//! * **pong** (placed like the controller) waits for the Sample and answers
//!   at once with a [`Command`].
//!
//! The payloads are the graph's own message types, so the sizes are the
//! sampler -> controller -> plant hop sizes. The code is plain iceoryx2 with
//! nothing between receive and send, and it waits exactly as the graph's
//! inboxes do: with `WaitMode::Block` a send is followed by
//! `Notifier::notify` and a reader that finds nothing sleeps in
//! `Listener::timed_wait` (slices of at most 50 ms); with `WaitMode::Busy`
//! nothing is notified and the reader spins on `receive()`.
//!
//! Timestamps are CLOCK_MONOTONIC as in the graph: the sender stamps
//! `sent_ns` after the loan, just before `send()`; the receiver takes `now`
//! right after `receive()` returned the message. Recorded per round trip:
//! `forward` (Sample one-way, measured by pong), `backward` (Command one-way,
//! measured by ping) and `rtt` (ping's send stamp to the reply's arrival).
//!
//! With `period_ns > 0` ping sends on an absolute period (as the sampler
//! does in the graph's periodic policy), otherwise back to back.

use crate::clock::{now_ns, sleep_until};
use crate::ipc::{
    self as graph, install_stop_handlers, stop_requested, Inbox, IpcError, Outbox, ServiceNames, WaitMode,
};
use crate::latency::Percentiles;
use crate::messages::{Command, Sample, LAYOUT_VERSION};
use crate::rt::{RtApplied, RtRequest};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Debug;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command as Process, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

type Svc = ipc::Service;

/// Highest trackable value, as in `latency::LatencyHist`: 10 s.
const MAX_NS: u64 = 10_000_000_000;
/// How long ping waits for one answer before counting the round trip lost.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);
/// Consecutive lost round trips after which ping gives up (pong is gone).
const MAX_CONSECUTIVE_LOSSES: u64 = 5;

/// Which end of the ping-pong a peer process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Ping,
    Pong,
}

impl Side {
    pub fn name(self) -> &'static str {
        match self {
            Side::Ping => "ping",
            Side::Pong => "pong",
        }
    }

    pub fn parse(s: &str) -> Option<Side> {
        [Side::Ping, Side::Pong].into_iter().find(|x| x.name() == s)
    }
}

/// One ping-pong measurement.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PingPongSpec {
    /// Unique per measurement; services live under `selftrig/<run_id>/`.
    pub run_id: String,
    pub wait: WaitMode,
    /// Placement of ping (use the sampler's).
    pub ping_rt: RtRequest,
    /// Placement of pong (use the controller's).
    pub pong_rt: RtRequest,
    /// Recorded round trips.
    pub round_trips: u64,
    /// Round trips before recording starts.
    pub warmup: u64,
    /// Send period; 0 sends back to back.
    pub period_ns: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum PingPongError {
    #[error("iceoryx2: {0}")]
    Iceoryx(String),
    #[error("ping-pong {side} process: {detail}")]
    Peer { side: &'static str, detail: String },
    #[error("ping-pong spec: {0}")]
    Spec(String),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

fn ipc_err(e: IpcError) -> PingPongError {
    PingPongError::Iceoryx(e.to_string())
}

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

/// What one peer reports on its stdout when it is done.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PeerReport {
    side: Side,
    pid: u32,
    rt: RtApplied,
    /// V2-serialized histogram, hex: pong's forward or ping's backward one-way.
    hist: String,
    /// ping only: the round trips, same encoding.
    rtt: Option<String>,
    round_trips: u64,
    lost: u64,
    /// Messages that were not the awaited one (stale answers).
    stale: u64,
}

/// Result of one ping-pong measurement.
#[derive(Debug, Clone)]
pub struct PingPongOutcome {
    /// Sample one-way, ping -> pong (the counterpart of sampler -> controller).
    pub forward: Histogram<u64>,
    /// Command one-way, pong -> ping.
    pub backward: Histogram<u64>,
    /// Round trip as ping sees it.
    pub rtt: Histogram<u64>,
    pub ping_rt: RtApplied,
    pub pong_rt: RtApplied,
    /// Round trips ping gave up waiting for.
    pub lost: u64,
    pub pids: [u32; 2],
}

// ------------------------------------------------------------------ ports

// Ports are built exactly as the graph builds them (ipc.rs), so the
// baseline differs from a graph hop only in what runs between messages.
fn create_node(name: &str) -> Result<Node<Svc>, PingPongError> {
    graph::create_node(name).map_err(|e| PingPongError::Iceoryx(e.to_string()))
}

// ------------------------------------------------------------------ peers

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// Entry point of a peer process (`selftrig bench latency-peer <side> --spec JSON`).
pub fn peer_main(side: Side, spec_json: &str) -> Result<(), PingPongError> {
    install_stop_handlers();
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) };
    let spec: PingPongSpec = serde_json::from_str(spec_json).map_err(|e| PingPongError::Spec(e.to_string()))?;
    // A closed stdin (the launcher is done or gone) stops the peer.
    std::thread::spawn(|| {
        let mut sink = String::new();
        let stdin = std::io::stdin();
        while stdin.lock().read_line(&mut sink).map(|n| n > 0).unwrap_or(false) {
            sink.clear();
        }
        graph::request_stop();
    });
    let req = match side {
        Side::Ping => spec.ping_rt,
        Side::Pong => spec.pong_rt,
    };
    let (rt, _dma_guard) = crate::rt::apply(&req, side.name());
    let names = ServiceNames::new(&spec.run_id);
    let node = create_node(&format!("selftrig-{}-{}", side.name(), spec.run_id))?;
    let report = match side {
        Side::Ping => run_ping(&spec, &names, &node, rt)?,
        Side::Pong => run_pong(&spec, &names, &node, rt)?,
    };
    say(&format!(
        "RESULT {}",
        serde_json::to_string(&report).expect("report serializes")
    ));
    Ok(())
}

fn run_pong(
    spec: &PingPongSpec,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<PeerReport, PingPongError> {
    // The graph's own ports: the baseline runs the very send and wait code of a hop.
    let mut samples = Inbox::<Sample>::open(node, names, "sample", spec.wait).map_err(ipc_err)?;
    let mut commands = Outbox::<Command>::open(node, names, "command", spec.wait).map_err(ipc_err)?;
    say("READY");
    let mut forward = new_histogram();
    let mut answered = 0u64;
    let mut reply = Command::default();
    while !stop_requested() {
        let Some(s) = samples.next(Duration::from_millis(50)).map_err(ipc_err)? else {
            continue;
        };
        let t_in = now_ns();
        if s.seq >= spec.warmup {
            record(&mut forward, s.sent_ns, t_in);
        }
        reply.seq = s.seq;
        reply.sample_seq = s.seq;
        reply.first_tick = s.tick;
        reply.sample_read_ns = s.read_ns;
        commands
            .send(|m| {
                *m = reply;
                m.sent_ns = now_ns();
            })
            .map_err(ipc_err)?;
        answered += 1;
    }
    Ok(PeerReport {
        side: Side::Pong,
        pid: std::process::id(),
        rt,
        hist: encode(&forward),
        rtt: None,
        round_trips: answered,
        lost: 0,
        stale: 0,
    })
}

fn run_ping(
    spec: &PingPongSpec,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<PeerReport, PingPongError> {
    let mut samples = Outbox::<Sample>::open(node, names, "sample", spec.wait).map_err(ipc_err)?;
    let mut commands = Inbox::<Command>::open(node, names, "command", spec.wait).map_err(ipc_err)?;
    // pong's ports exist before ping starts (it printed READY); wait until
    // they are visible so the first Sample is not lost (history 0).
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
    let mut backward = new_histogram();
    let mut rtt = new_histogram();
    let (mut lost, mut stale, mut consecutive) = (0u64, 0u64, 0u64);
    let total = spec.warmup + spec.round_trips;
    let t0 = now_ns() + 1_000_000;
    let mut msg = Sample {
        layout: LAYOUT_VERSION,
        ..Sample::default()
    };
    for seq in 0..total {
        if stop_requested() {
            break;
        }
        if spec.period_ns > 0 {
            sleep_until(t0 + seq * spec.period_ns);
        }
        msg.seq = seq;
        msg.tick = seq;
        msg.read_ns = now_ns();
        let sent = now_ns();
        samples
            .send(|m| *m = Sample { sent_ns: sent, ..msg })
            .map_err(ipc_err)?;
        let reply = loop {
            match commands.next(REPLY_TIMEOUT).map_err(ipc_err)? {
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
                    record(&mut backward, c.sent_ns, t_back);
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
    Ok(PeerReport {
        side: Side::Ping,
        pid: std::process::id(),
        rt,
        hist: encode(&backward),
        rtt: Some(encode(&rtt)),
        round_trips: total,
        lost,
        stale,
    })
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
    let mut pong = Peer::spawn(exe, peer_args, Side::Pong, &json)?;
    let result = (|| {
        pong.expect("READY", Duration::from_secs(20))?;
        let mut ping = Peer::spawn(exe, peer_args, Side::Ping, &json)?;
        let run_s = (spec.warmup + spec.round_trips) as f64 * (spec.period_ns as f64 * 1e-9 + 2e-4);
        let ping_result = ping.expect("RESULT ", Duration::from_secs_f64(run_s + 30.0));
        ping.finish(Duration::from_secs(2));
        let ping_report: PeerReport =
            serde_json::from_str(&ping_result?).map_err(|e| PingPongError::Spec(format!("ping report: {e}")))?;
        pong.child.stdin.take();
        let pong_report: PeerReport = serde_json::from_str(&pong.expect("RESULT ", Duration::from_secs(5))?)
            .map_err(|e| PingPongError::Spec(format!("pong report: {e}")))?;
        Ok(PingPongOutcome {
            forward: decode(&pong_report.hist)?,
            backward: decode(&ping_report.hist)?,
            rtt: decode(ping_report.rtt.as_deref().unwrap_or_default())?,
            ping_rt: ping_report.rt,
            pong_rt: pong_report.rt,
            lost: ping_report.lost,
            pids: [ping_report.pid, pong_report.pid],
        })
    })();
    pong.finish(Duration::from_secs(2));
    if result.is_err() {
        crate::ipc::cleanup_dead_nodes();
    }
    result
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
        for s in [Side::Ping, Side::Pong] {
            assert_eq!(Side::parse(s.name()), Some(s));
        }
        assert_eq!(Side::parse("x"), None);
    }
}
