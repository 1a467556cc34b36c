//! The three peer processes: ping (placed as the sampler), pong (as the
//! controller) and the plant peer with its command receiver thread and,
//! with a ticking background, its plant-like ticker.

use super::report::{new_histogram, record, Hist, PeerReport};
use super::{ipc_err, Background, PingPongError, PingPongSpec, Side};
use crate::clock::{now_ns, sleep_until};
use crate::control::{say, FromNode};
use crate::ipc::{
    self as graph, install_stop_handlers, stop_requested, Inbox, Outbox, ServiceNames, WaitError, WaitMode,
};
use crate::messages::{Command, Registers, Sample, Schedule, LAYOUT_VERSION};
use crate::rt::RtApplied;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use std::io::BufRead;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::channel;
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

/// How long ping waits for one answer before counting the round trip lost.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);
/// Consecutive lost round trips after which ping gives up (pong is gone).
const MAX_CONSECUTIVE_LOSSES: u64 = 5;

/// The plant-like ticker's command receiver thread, in error messages.
const RECEIVER: &str = "ping-pong command receiver";

// Ports are built exactly as the graph builds them (ipc/ports.rs), so the
// baseline differs from a graph hop only in what runs between messages.
fn create_node(name: &str) -> Result<Node<Svc>, PingPongError> {
    graph::create_node(name).map_err(ipc_err)
}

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
