//! The plant process: the physics thread (lockstep, or real time against
//! absolute deadlines) and its command receiver thread.

use crate::clock::{now_ns, sleep_until};
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, IntervalLatency, PlantHealth, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Command, Registers};
use crate::nodes::{ActuatorMode, CommandRejection, PlantNode, StepEvents};
use crate::rt::RtApplied;
use crate::rundir;
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::{
    await_readers, await_start, check_layout, create_node, percentiles, stopped, write_report, Clock, EventLog,
    HandshakeError, Heartbeat, Inbox, IpcError, NodeConfig, NodeReport, Outbox, ReportError, Role, ServiceNames, Svc,
    Traffic, WaitError, WaitMode, EPOCH, LATENCY_INTERVAL_NS,
};

/// Latencies and counts the plant's command receiver measured.
pub(super) struct ReceiverStats {
    e2e: LatencyHist,
    hop: LatencyHist,
    traffic: Traffic,
    /// Commands the physics thread had not taken when the queue was full
    /// (the oldest is dropped: counted, never silent).
    queue_overflows: u64,
}

impl ReceiverStats {
    pub(super) fn new() -> Self {
        Self {
            e2e: LatencyHist::new("e2e"),
            hop: LatencyHist::new("controller_to_plant"),
            traffic: Traffic::default(),
            queue_overflows: 0,
        }
    }

    pub(super) fn record_arrival(&mut self, c: &Command, now: u64) {
        self.e2e.record_between(c.sample_read_ns, now);
        self.hop.record_between(c.sent_ns, now);
    }
}

/// A command and the wall time it arrived at, ns (CLOCK_MONOTONIC).
pub(super) type Arrival = (Command, u64);

/// In real time the plant's physics thread keeps its deadlines with
/// `clock_nanosleep` (iceoryx2's timed waits are only as fine as the kernel
/// tick), so a second thread blocks on the command event, timestamps each
/// arrival at once and hands the command over through a lock-free queue;
/// the physics thread applies it from that timestamp. The receiver runs one
/// SCHED_FIFO level above the physics thread: when the physics thread
/// catches up after the machine stalled, it must not starve the receiver
/// (the subscriber's buffer would overflow and commands would be lost), and
/// arrivals are stamped when they happen.
pub(super) struct CommandReceiver {
    queue: std::sync::Arc<crossbeam_queue::ArrayQueue<Arrival>>,
    done: std::sync::Arc<AtomicBool>,
    handle: std::thread::JoinHandle<Result<ReceiverStats, IpcError>>,
}

/// The command receiver thread, in error messages.
const RECEIVER: &str = "plant command receiver";

/// After the last tick, how long the command stream must be quiet before
/// the receiver stops (a late answer to the last samples still counts).
const END_DRAIN: Duration = Duration::from_millis(50);

impl CommandReceiver {
    pub(super) fn spawn(cfg: &NodeConfig, physics_priority: Option<u8>) -> Result<Self, IpcError> {
        let queue = std::sync::Arc::new(crossbeam_queue::ArrayQueue::new(8));
        let done = std::sync::Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (q, d, run_id) = (queue.clone(), done.clone(), cfg.run_id.clone());
        let handle = std::thread::Builder::new()
            .name("plant-commands".into())
            .spawn(move || -> Result<ReceiverStats, IpcError> {
                if let Some(p) = physics_priority {
                    if let Err(e) = crate::rt::set_fifo(p.saturating_add(1).min(98)) {
                        eprintln!("warning: plant command receiver keeps its priority: {e}");
                    }
                }
                // iceoryx2 ipc ports cannot cross threads: this thread owns its own node.
                let names = ServiceNames::new(&run_id);
                let opened = create_node(&format!("selftrig-plant-rx-{run_id}")).and_then(|node| {
                    Inbox::<Command>::open(&node, &names, "command", WaitMode::Block).map(|i| (node, i))
                });
                let (_node, mut inbox) = match opened {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        // The spawner reports the failure; this thread just ends.
                        let _ = ready_tx.send(Err(e));
                        return Err(WaitError::ThreadDied(RECEIVER).into());
                    }
                };
                let mut stats = ReceiverStats::new();
                // End-to-end latency of the last interval, for soak logs.
                let mut interval = LatencyHist::new("e2e_interval");
                let mut next_report = now_ns() + LATENCY_INTERVAL_NS;
                // Stamp an arrival and hand it to the physics thread; returns the stamp.
                let hand_over = |c: Command, stats: &mut ReceiverStats| {
                    let now = now_ns();
                    stats.record_arrival(&c, now);
                    if q.force_push((c, now)).is_some() {
                        stats.queue_overflows += 1;
                    }
                    now
                };
                while !d.load(Ordering::Relaxed) && !stopped() {
                    if let Some(c) = inbox.next(Duration::from_millis(50))? {
                        let now = hand_over(c, &mut stats);
                        interval.record_between(c.sample_read_ns, now);
                    }
                    if now_ns() >= next_report {
                        let p = interval.percentiles();
                        say(&FromNode::Latency(IntervalLatency {
                            count: p.count,
                            p50_ns: p.p50,
                            p99_ns: p.p99,
                            max_ns: p.max,
                        }));
                        interval.reset();
                        next_report += LATENCY_INTERVAL_NS;
                    }
                }
                // The run is over, but commands answering its last samples
                // may still be on their way: take what arrives until the
                // stream has been quiet for END_DRAIN, so every published
                // command is accounted for (taken, stale or a gap), none
                // silently left in the buffer.
                while let Some(c) = inbox.next(END_DRAIN)? {
                    hand_over(c, &mut stats);
                }
                stats.traffic = inbox.traffic;
                Ok(stats)
            })
            .map_err(|e| IpcError::Report(ReportError::Io(e)))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self { queue, done, handle }),
            Ok(Err(e)) => Err(e.into()),
            Err(_) => Err(WaitError::ThreadDied(RECEIVER).into()),
        }
    }

    /// Stop the thread once the stream is quiet; returns its statistics and
    /// the commands that arrived after the physics thread's last tick.
    pub(super) fn finish(self) -> Result<(ReceiverStats, Vec<Arrival>), IpcError> {
        self.done.store(true, Ordering::Relaxed);
        let stats = self
            .handle
            .join()
            .map_err(|_| IpcError::from(WaitError::ThreadDied(RECEIVER)))??;
        Ok((stats, std::iter::from_fn(|| self.queue.pop()).collect()))
    }
}

/// The event a refused command leaves in the plant's report.
pub(super) fn rejection_event(r: CommandRejection) -> EventKind {
    match r {
        CommandRejection::Duplicate => EventKind::DuplicateCommand,
        CommandRejection::NonFinite => EventKind::NonFiniteCommand,
        CommandRejection::Stale => EventKind::StaleCommand,
    }
}

/// Receive a command at `arrival_ns` of plant time, noting what the
/// integrity checks found (a gap shows as a jump in the gap counter).
pub(super) fn receive_and_note(plant: &mut PlantNode, c: &Command, arrival_ns: Option<u64>, events: &mut EventLog) {
    let receipt = match arrival_ns {
        Some(at) => plant.receive_command(c, at),
        None => plant.receive_command_now(c),
    };
    if receipt.missed_before > 0 {
        events.note(EventKind::CommandGap);
    }
    if let Err(r) = receipt.outcome {
        events.note(rejection_event(r));
    }
}

/// Note what the actuators did during a tick.
pub(super) fn note_step(step: StepEvents, events: &mut EventLog) {
    if step.failsafe_engaged {
        events.note(EventKind::FailsafeEngaged);
    }
    if step.failsafe_released {
        events.note(EventKind::FailsafeReleased);
    }
}

/// The plant's heartbeat: progress, totals, and the worst tracking since the last one.
pub(super) fn plant_heartbeat(plant: &mut PlantNode) {
    let (pos, att) = plant.take_interval_max();
    say(&FromNode::Heartbeat(HeartbeatLine {
        progress: plant.tick(),
        // The plant publishes only registers: sensor hardware, not counted messaging.
        totals: Totals::default(),
        plant: Some(PlantHealth {
            max_pos_err_m: pos,
            max_att_err_rad: att,
            failsafe: plant.mode() == ActuatorMode::Failsafe,
            commands_lost_or_corrupt: plant.command_integrity().lost_or_corrupt(),
            commands_late: plant.command_integrity().stale,
        }),
    }));
}

pub(super) fn run_plant(
    cfg: &NodeConfig,
    scenario: &Scenario,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<(), IpcError> {
    let mut registers = Outbox::<Registers>::open(node, names, "registers", cfg.wait)?;
    // The plant is the physical world: it never busy-polls.
    let (mut inbox, receiver) = match cfg.clock {
        Clock::Sim => (
            Some(Inbox::<Command>::open(node, names, "command", WaitMode::Block)?),
            None,
        ),
        Clock::Wall => (None, Some(CommandReceiver::spawn(cfg, rt.fifo_priority)?)),
    };
    await_readers(&["sampler on registers"], || vec![registers.readers()])?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let ticks = scenario.ticks();
    let dt_ns = (scenario.control.dt_s * 1e9).round() as u64;
    let log_rows = if cfg.record_trajectory { ticks as usize } else { 0 };
    let mut plant = PlantNode::with_log_capacity(scenario, ticks, log_rows);
    let mut events = EventLog::new(t0);
    let mut heartbeat = Heartbeat::new();
    let mut stats = ReceiverStats::new();
    let mut overrun = LatencyHist::new("plant_step_overrun");
    let mut deadline_misses = 0u64;
    let progress_every = (ticks / 50).max(1);
    let mut next_progress = progress_every;
    let mut report_progress = move |tick: u64| {
        if tick >= next_progress {
            say(&FromNode::Progress { tick });
            next_progress = tick + progress_every;
        }
    };
    let publish = |registers: &mut Outbox<Registers>, plant: &PlantNode| {
        let regs = plant.registers();
        registers.send(|r| {
            *r = regs;
            r.published_ns = now_ns();
        })
    };
    if let Some(inbox) = inbox.as_mut() {
        // Lockstep: integrate exactly to the next scheduled sample, expose
        // it, and wait for the command that answers it (which takes effect
        // the scenario's modelled command latency later).
        while !plant.finished() {
            if plant.tick() == plant.horizon_end() {
                publish(&mut registers, &plant)?;
                loop {
                    let c = match inbox.next(Duration::from_secs(30))? {
                        Some(c) => c,
                        None if stopped() => return Err(HandshakeError::Stopped.into()),
                        None => return Err(WaitError::NothingFor(Duration::from_secs(30), "a command").into()),
                    };
                    check_layout(c.layout)?;
                    stats.record_arrival(&c, now_ns());
                    receive_and_note(&mut plant, &c, None, &mut events);
                    if c.first_tick == plant.tick() {
                        break;
                    }
                }
                report_progress(plant.tick());
            }
            note_step(plant.step(), &mut events);
            if heartbeat.due() {
                plant_heartbeat(&mut plant);
            }
        }
        stats.traffic = inbox.traffic;
    }
    if let Some(receiver) = receiver {
        // Real time: at each tick boundary integrate the tick that just ended,
        // each command taking effect from the instant it arrived, then expose
        // the new state.
        let mut outcome = Ok(());
        for k in 0..=ticks {
            let deadline = t0 + k * dt_ns;
            sleep_until(deadline);
            if stopped() {
                outcome = Err(HandshakeError::Stopped.into());
                break;
            }
            while let Some((c, arrived)) = receiver.queue.pop() {
                if let Err(e) = check_layout(c.layout) {
                    outcome = Err(e);
                    break;
                }
                receive_and_note(&mut plant, &c, Some(arrived.saturating_sub(t0)), &mut events);
            }
            if outcome.is_err() {
                break;
            }
            if k > 0 {
                note_step(plant.step(), &mut events);
            }
            if heartbeat.due() {
                plant_heartbeat(&mut plant);
            }
            if k < ticks {
                publish(&mut registers, &plant)?;
            }
            report_progress(k);
            let late = now_ns().saturating_sub(deadline);
            overrun.record(late.max(1));
            if late > dt_ns {
                deadline_misses += 1;
            }
        }
        let (received, after_end) = receiver.finish()?;
        stats = received;
        outcome?;
        // Too late to act on, but counted like any other (the plant refuses
        // or queues each by its horizon; none reaches the actuators).
        for (c, arrived) in after_end {
            check_layout(c.layout)?;
            receive_and_note(&mut plant, &c, Some(arrived.saturating_sub(t0)), &mut events);
        }
    }
    let dir = &cfg.out_dir;
    rundir::write_trajectory(dir, plant.log().rows())?;
    let hists = [&stats.e2e, &stats.hop, &overrun, plant.apply_delay()];
    let report = NodeReport {
        traffic: BTreeMap::from([
            ("registers".into(), registers.traffic),
            ("command".into(), stats.traffic),
        ]),
        latency_ns: percentiles(&hists),
        deadline_misses,
        tracking: Some(plant.tracking()),
        epoch: EPOCH.load(Ordering::Acquire),
        integrity: BTreeMap::from([("command".to_string(), *plant.command_integrity())]),
        failsafe: plant.failsafe_spans().to_vec(),
        commands_applied_after_tick: plant.applied_after_tick(),
        command_queue_overflows: stats.queue_overflows,
        events: events.into_events(),
        ..NodeReport::new(Role::Plant, rt)
    };
    write_report(dir, &report, &hists)?;
    say(&FromNode::Done);
    Ok(())
}
