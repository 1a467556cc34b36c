//! The plant process: the physics thread (lockstep, or real time against
//! absolute deadlines) and its command receiver thread.

use crate::clock::{now_ns, sleep_until};
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, IntervalLatency, PlantHealth, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Command, Registers};
use crate::nodes::{ActuatorMode, CommandRejection, PlantNode, StepEvents};
use crate::replay::PlantRecord;
use crate::rt::RtApplied;
use crate::rundir;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use super::handoff::{Arrival, Handoff};
use super::news::{Heard, Look, News};
use super::{
    await_readers, await_start, check_layout, create_node, percentiles, stopped, write_loop_reports, Clock, Doorbell,
    EventLog, FlightCpu, HandshakeError, Heartbeat, IpcError, NodeConfig, NodeReport, Outbox, ReportError, Role,
    ServiceNames, Subscription, Svc, Traffic, WaitError, Wake, EPOCH, LATENCY_INTERVAL_NS, WAIT_SLICE,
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

/// In real time the plant's physics thread keeps its deadlines with
/// `clock_nanosleep` (iceoryx2's timed waits are only as fine as the kernel
/// tick), so a second thread blocks on the command event, timestamps each
/// arrival at once and hands the command over through a lock-free queue;
/// the physics thread applies it from that timestamp. The receiver runs one
/// SCHED_FIFO level above the physics thread: when the physics thread
/// catches up after the machine stalled, it must not starve the receiver
/// (the subscriber's buffer would overflow and commands would be lost), and
/// arrivals are stamped when they happen. One receiver serves every loop,
/// woken by the controller's `command.ready` doorbell (one ring for the
/// commands of one of its wake-ups): it then takes what every loop's
/// subscriber holds.
pub(super) struct CommandReceiver {
    handoff: std::sync::Arc<Handoff>,
    done: std::sync::Arc<AtomicBool>,
    /// The run's t0, ns, once started (0 before): from then on the receiver
    /// looks only at the loops whose next read has come (see `News`).
    t0: std::sync::Arc<AtomicU64>,
    handle: std::thread::JoinHandle<Result<Vec<ReceiverStats>, IpcError>>,
}

/// The command receiver thread, in error messages.
const RECEIVER: &str = "plant command receiver";

/// After the last tick, how long the command stream must be quiet before
/// the receiver stops (a late answer to the last samples still counts).
const END_DRAIN: Duration = Duration::from_millis(50);
/// The longest the receiver drains after the last tick: a congested link
/// can deliver its backlog for seconds (Zenoh's and TCP's send buffers);
/// what arrives later is the bridge's to count, not the plant's.
const END_DRAIN_MAX: Duration = Duration::from_secs(2);
/// How often the physics thread, waiting for the receiver to drain, says
/// it is alive (the supervisor's hang watchdog is `graph.hang_timeout_s`).
const ALIVE_EVERY: Duration = Duration::from_millis(250);

impl CommandReceiver {
    pub(super) fn spawn(cfg: &NodeConfig, physics_priority: Option<u8>, dt_ns: u64) -> Result<Self, IpcError> {
        let n = cfg.loops.count();
        let t0 = std::sync::Arc::new(AtomicU64::new(0));
        let started = t0.clone();
        let handoff = std::sync::Arc::new(Handoff::new(8 * n));
        let done = std::sync::Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (q, d, run_id, loops) = (handoff.clone(), done.clone(), cfg.run_id.clone(), cfg.loops);
        let handle = std::thread::Builder::new()
            .name("plant-commands".into())
            .spawn(move || -> Result<Vec<ReceiverStats>, IpcError> {
                if let Some(p) = physics_priority {
                    if let Err(e) = crate::rt::set_fifo(p.saturating_add(1).min(98)) {
                        eprintln!("warning: plant command receiver keeps its priority: {e}");
                    }
                }
                // iceoryx2 ipc ports cannot cross threads: this thread owns its own node.
                let opened = create_node(&format!("selftrig-plant-rx-{run_id}")).and_then(|node| {
                    let mut subs = Vec::with_capacity(n);
                    for i in 0..n {
                        let names = ServiceNames::of_loop(&run_id, &loops, i);
                        subs.push(Subscription::<Command>::open(&node, &names, "command")?);
                    }
                    let wake = Wake::of_stream(&node, &run_id, "command")?;
                    Ok((node, subs, wake))
                });
                let (_node, mut subs, mut wake) = match opened {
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
                let mut stats: Vec<ReceiverStats> = (0..n).map(|_| ReceiverStats::new()).collect();
                let mut news = News::new(n);
                // End-to-end latency of the last interval, for soak logs.
                let mut interval = LatencyHist::new("e2e_interval");
                let mut next_report = now_ns() + LATENCY_INTERVAL_NS;
                // Take the commands of the loops `heard` names (what the
                // doorbell's rolls said, drained with its notifications
                // before the look: a command published after the look rings
                // again): stamp each arrival and hand it to the physics
                // thread; how many came.
                // `full`: every loop, whatever its rolls (at the end).
                let mut take = |heard: Heard, stats: &mut [ReceiverStats], interval: &mut LatencyHist, full: bool| {
                    let t0 = started.load(Ordering::Acquire);
                    if t0 != 0 {
                        news.start(t0, dt_ns);
                    }
                    // The loops the controller's rings named (see `News`).
                    let look = if full { Look::All } else { news.look(Some(heard)) };
                    let mut got = 0;
                    for (i, sub) in subs.iter_mut().enumerate() {
                        if !news.includes(look, i) {
                            continue;
                        }
                        // Looked at in place: one copy, of the valid part.
                        while let Some(next_read) = sub.try_with(|c| {
                            let now = now_ns();
                            stats[i].record_arrival(c, now);
                            interval.record_between(c.sample_read_ns, now);
                            if q.push(c, i, now) {
                                stats[i].queue_overflows += 1;
                            }
                            c.next_tick
                        })? {
                            news.named(i, next_read);
                            got += 1;
                        }
                    }
                    Ok::<usize, IpcError>(got)
                };
                while !d.load(Ordering::Relaxed) && !stopped() {
                    let heard = wake.timed_wait(WAIT_SLICE)?;
                    take(heard, &mut stats, &mut interval, false)?;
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
                // streams have been quiet for END_DRAIN, so every published
                // command is accounted for (taken, stale or a gap), none
                // silently left in a buffer.
                take(wake.drain()?, &mut stats, &mut interval, true)?;
                let drain_until = now_ns() + END_DRAIN_MAX.as_nanos() as u64;
                while now_ns() < drain_until {
                    let heard = wake.timed_wait(END_DRAIN)?;
                    if take(heard, &mut stats, &mut interval, true)? == 0 {
                        break;
                    }
                }
                for (st, sub) in stats.iter_mut().zip(&subs) {
                    st.traffic = sub.traffic;
                }
                Ok(stats)
            })
            .map_err(|e| IpcError::Report(ReportError::Io(e)))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                handoff,
                done,
                t0,
                handle,
            }),
            Ok(Err(e)) => Err(e.into()),
            Err(_) => Err(WaitError::ThreadDied(RECEIVER).into()),
        }
    }

    /// Stop the thread once the streams are quiet; returns each loop's
    /// statistics and the commands that arrived after the physics thread's
    /// last tick.
    pub(super) fn finish(self) -> Result<(Vec<ReceiverStats>, Vec<Arrival>), IpcError> {
        self.done.store(true, Ordering::Relaxed);
        // Alive while the receiver drains (up to END_DRAIN_MAX).
        let mut said = std::time::Instant::now();
        while !self.handle.is_finished() {
            if said.elapsed() >= ALIVE_EVERY {
                say(&FromNode::Writing);
                said = std::time::Instant::now();
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let stats = self
            .handle
            .join()
            .map_err(|_| IpcError::from(WaitError::ThreadDied(RECEIVER)))??;
        Ok((stats, std::iter::from_fn(|| self.handoff.pop()).collect()))
    }
}

/// The event a refused command leaves in the plant's report.
pub(super) fn rejection_event(r: CommandRejection) -> Option<EventKind> {
    match r {
        CommandRejection::Duplicate => Some(EventKind::DuplicateCommand),
        CommandRejection::NonFinite => Some(EventKind::NonFiniteCommand),
        CommandRejection::Stale => Some(EventKind::StaleCommand),
        // The answer to a refused sample: the controller noted the refusal.
        CommandRejection::NoForces => None,
    }
}

/// Receive a command at `arrival_ns` of plant time, noting what the
/// integrity checks found (a gap shows as a jump in the gap counter).
pub(super) fn receive_and_note(
    plant: &mut PlantNode,
    c: &Command,
    arrival_ns: Option<u64>,
    events: &mut EventLog,
    record: &mut PlantRecord,
) {
    let receipt = match arrival_ns {
        Some(at) => plant.receive_command(c, at),
        None => plant.receive_command_now(c),
    };
    record.receipt(
        plant.tick(),
        c,
        arrival_ns.unwrap_or(crate::replay::plant_log::ARRIVAL_NOW),
        &receipt,
    );
    if receipt.missed_before > 0 {
        events.note(EventKind::CommandGap);
    }
    if let Some(e) = receipt.outcome.err().and_then(rejection_event) {
        events.note(e);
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

/// The plant's heartbeat: progress, totals, and the worst tracking over
/// every loop since the last one.
pub(super) fn plant_heartbeat(lanes: &mut [Lane]) {
    let mut health = PlantHealth::default();
    for l in lanes.iter_mut() {
        let (pos, att) = l.plant.take_interval_max();
        health.max_pos_err_m = health.max_pos_err_m.max(pos);
        health.max_att_err_rad = health.max_att_err_rad.max(att);
        health.failsafe |= l.plant.mode() == ActuatorMode::Failsafe;
        health.commands_lost_or_corrupt += l.plant.command_integrity().lost_or_corrupt();
        health.commands_late += l.plant.command_integrity().stale;
    }
    say(&FromNode::Heartbeat(HeartbeatLine {
        progress: lanes.first().map_or(0, |l| l.plant.tick()),
        // The plant publishes only registers: sensor hardware, not counted messaging.
        totals: Totals::default(),
        plant: Some(health),
    }));
}

/// One vehicle: its physics and actuators, its sensor registers (woken by
/// the process's one doorbell), its command stream (lockstep) and what
/// happened to it.
pub(super) struct Lane {
    plant: PlantNode,
    registers: Outbox<Registers>,
    /// Lockstep only: the commands, waited for directly (woken by the
    /// process's `command.ready` listener).
    commands: Option<Subscription<Command>>,
    stats: ReceiverStats,
    events: EventLog,
    record: PlantRecord,
}

impl Lane {
    /// Receive a command (see [`receive_and_note`]), noted in the record.
    fn receive(&mut self, c: &Command, arrival_ns: Option<u64>) {
        receive_and_note(&mut self.plant, c, arrival_ns, &mut self.events, &mut self.record);
    }

    /// Integrate the current tick, noting what the actuators did.
    fn step(&mut self) {
        let tick = self.plant.tick();
        let step = self.plant.step();
        self.record.step(tick, step);
        note_step(step, &mut self.events);
    }

    fn publish(&mut self) -> Result<(), IpcError> {
        let regs = self.plant.registers();
        self.registers.send(|r| {
            *r = regs;
            r.published_ns = now_ns();
        })?;
        Ok(())
    }

    /// Lockstep: wait up to `slice` for the command answering this loop's
    /// registers (which takes effect the scenario's modelled command
    /// latency later); whether it came. `wake` rings for any loop's
    /// commands: one that rang for another loop leaves this one's
    /// subscriber empty, and the caller asks again.
    fn poll_command(&mut self, wake: &mut Wake, slice: Duration) -> Result<bool, IpcError> {
        if self.commands.is_none() {
            return Ok(true);
        }
        if self.take_answer()? {
            return Ok(true);
        }
        wake.timed_wait(slice)?;
        self.take_answer()
    }

    /// Receive what the command subscriber holds; whether it held the
    /// answer to the current tick's registers.
    fn take_answer(&mut self) -> Result<bool, IpcError> {
        let Some(sub) = self.commands.as_mut() else {
            return Ok(true);
        };
        while let Some(c) = sub.try_next()? {
            check_layout(c.layout)?;
            self.stats.record_arrival(&c, now_ns());
            receive_and_note(&mut self.plant, &c, None, &mut self.events, &mut self.record);
            if c.first_tick == self.plant.tick() {
                return Ok(true);
            }
        }
        Ok(false)
    }
}

/// How long a lockstep plant waits for a command before the run fails.
const PATIENCE: Duration = Duration::from_secs(30);

pub(super) fn run_plant(cfg: &NodeConfig, node: &Node<Svc>, rt: RtApplied) -> Result<(), IpcError> {
    let base = cfg.scenario()?;
    let n = cfg.loops.count();
    let mut ports = Vec::with_capacity(n);
    for i in 0..n {
        let names = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i);
        let registers = Outbox::<Registers>::open_unnotified(node, &names, "registers")?;
        // The plant is the physical world: it never busy-polls.
        let commands = match cfg.clock {
            Clock::Sim => Some(Subscription::<Command>::open(node, &names, "command")?),
            Clock::Wall => None,
        };
        ports.push((registers, commands));
    }
    let (receiver, mut commands_in) = match cfg.clock {
        Clock::Sim => (None, Some(Wake::of_stream(node, &cfg.run_id, "command")?)),
        Clock::Wall => (
            Some(CommandReceiver::spawn(
                cfg,
                rt.fifo_priority,
                (base.control.dt_s * 1e9).round() as u64,
            )?),
            None,
        ),
    };
    let ticks = base.ticks();
    let dt_ns = (base.control.dt_s * 1e9).round() as u64;
    let log_rows = if cfg.record_trajectory { ticks as usize } else { 0 };
    // Every vehicle is built before READY (nothing but the flight after t0).
    let mut lanes: Vec<Lane> = ports
        .into_iter()
        .enumerate()
        .map(|(i, (registers, commands))| Lane {
            plant: PlantNode::with_log_capacity(&cfg.loops.scenario_of(&base, i), ticks, log_rows),
            registers,
            commands,
            stats: ReceiverStats::new(),
            events: EventLog::new(0),
            record: PlantRecord::new(ticks, base.control.dt_s, cfg.record),
        })
        .collect();
    // One notification a tick for every loop's registers.
    let mut doorbell = Doorbell::of_ticks(node, &cfg.run_id, "registers")?;
    await_readers(&["sampler on registers"], || {
        lanes
            .iter()
            .map(|l| l.registers.readers())
            .chain([doorbell.readers()])
            .collect()
    })?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    if let Some(r) = &receiver {
        r.t0.store(t0, Ordering::Release);
    }
    for l in lanes.iter_mut() {
        l.events.start(t0);
        // Every peer's ports exist now (all said READY): connect before t0.
        l.registers.connect()?;
        if let Some(c) = &l.commands {
            c.connect()?;
        }
    }
    let mut flight = FlightCpu::start();
    let mut heartbeat = Heartbeat::new();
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
    if let Some(commands_in) = &mut commands_in {
        // Lockstep: integrate every vehicle exactly to its next scheduled
        // sample, expose it, and wait for the command that answers it.
        let mut due = Vec::with_capacity(n);
        let mut outcome = Ok(());
        'sim: for tick in 0..ticks {
            due.clear();
            for (i, l) in lanes.iter_mut().enumerate() {
                if l.plant.next_read() == tick {
                    l.publish()?;
                    due.push(i);
                }
            }
            if !due.is_empty() {
                doorbell.ring()?;
            }
            for &i in &due {
                let since = now_ns();
                while !lanes[i].poll_command(commands_in, WAIT_SLICE)? {
                    if stopped() {
                        outcome = Err(HandshakeError::Stopped.into());
                        break 'sim;
                    }
                    if now_ns() - since > PATIENCE.as_nanos() as u64 {
                        return Err(WaitError::NothingFor(PATIENCE, "a command").into());
                    }
                    if heartbeat.due() {
                        plant_heartbeat(&mut lanes);
                    }
                }
            }
            if !due.is_empty() {
                report_progress(tick);
            }
            for l in lanes.iter_mut() {
                l.step();
            }
            if heartbeat.due() {
                plant_heartbeat(&mut lanes);
            }
        }
        flight.stop();
        keep_record_if_stopped(outcome, &lanes, cfg)?;
        for l in lanes.iter_mut() {
            if let Some(sub) = &l.commands {
                l.stats.traffic = sub.traffic;
            }
        }
    }
    if let Some(receiver) = receiver {
        // Real time: at each tick boundary integrate the tick that just ended,
        // each command taking effect from the instant it arrived, then expose
        // the new state of every vehicle.
        let mut outcome = Ok(());
        'ticks: for k in 0..=ticks {
            let deadline = t0 + k * dt_ns;
            sleep_until(deadline);
            if stopped() {
                outcome = Err(HandshakeError::Stopped.into());
                break;
            }
            while let Some((c, i, arrived)) = receiver.handoff.pop() {
                if let Err(e) = check_layout(c.layout) {
                    outcome = Err(e);
                    break 'ticks;
                }
                lanes[i].receive(&c, Some(arrived.saturating_sub(t0)));
                receiver.handoff.give_back(c);
            }
            // The registers of every vehicle whose read is due at k (as its
            // last command said) or overdue (no command since its read),
            // then one notification for all of them: one wake-up of the
            // sampler serves every loop due at k, and it reads them while
            // the plant integrates the others. A vehicle nobody reads at k
            // publishes nothing, as a sensor that is not polled: a
            // self-triggered loop costs the plant its physics alone between
            // its reads. A read off the schedule the plant knows (the
            // sampler resynchronising a loop after a lost answer) is
            // overdue, so it finds its registers at the next ring, one tick
            // late (counted as a missed tick): a second ring for it would
            // wake the sampler twice a tick.
            for due_first in [true, false] {
                for l in lanes.iter_mut() {
                    let due = l.plant.next_read() <= k;
                    if due != due_first {
                        continue;
                    }
                    if k > 0 {
                        l.step();
                    }
                    if due && k < ticks {
                        l.publish()?;
                    }
                }
                if due_first && k < ticks {
                    doorbell.ring()?;
                }
            }
            if heartbeat.due() {
                plant_heartbeat(&mut lanes);
            }
            report_progress(k);
            let late = now_ns().saturating_sub(deadline);
            overrun.record(late.max(1));
            if late > dt_ns {
                deadline_misses += 1;
            }
        }
        flight.stop();
        let (received, after_end) = receiver.finish()?;
        for (l, st) in lanes.iter_mut().zip(received) {
            l.stats = st;
        }
        keep_record_if_stopped(outcome, &lanes, cfg)?;
        // Too late to act on, but counted like any other (the plant refuses
        // or queues each by its horizon; none reaches the actuators).
        for (c, i, arrived) in after_end {
            check_layout(c.layout)?;
            lanes[i].receive(&c, Some(arrived.saturating_sub(t0)));
        }
    }
    let dir = &cfg.out_dir;
    let mut reports = Vec::with_capacity(n);
    // The physics thread's deadlines and overruns are the process's, not a
    // loop's: counted once, in loop 0 (so the process's merged report holds
    // them once).
    let no_overrun = LatencyHist::new("plant_step_overrun");
    write_plant_records(&lanes, cfg)?;
    for (i, l) in lanes.into_iter().enumerate() {
        say(&FromNode::Writing);
        let overrun = if i == 0 { &overrun } else { &no_overrun };
        rundir::write_trajectory(&cfg.loops.dir(dir, i), l.plant.log().rows())?;
        let report = NodeReport {
            traffic: BTreeMap::from([
                ("registers".into(), l.registers.traffic),
                ("command".into(), l.stats.traffic),
            ]),
            latency_ns: percentiles(&[&l.stats.e2e, &l.stats.hop, overrun, l.plant.apply_delay()]),
            // The physics thread's deadlines are the process's: counted once.
            deadline_misses: if i == 0 || cfg.loops.is_single() {
                deadline_misses
            } else {
                0
            },
            tracking: Some(l.plant.tracking()),
            epoch: EPOCH.load(Ordering::Acquire),
            integrity: BTreeMap::from([("command".to_string(), *l.plant.command_integrity())]),
            failsafe: l.plant.failsafe_spans().to_vec(),
            commands_applied_after_tick: l.plant.applied_after_tick(),
            command_queue_overflows: l.stats.queue_overflows,
            events: l.events.into_events(),
            ..NodeReport::new(Role::Plant, rt.clone())
        };
        let hists = vec![l.stats.e2e, l.stats.hop, overrun.clone(), l.plant.apply_delay().clone()];
        reports.push((report, hists));
    }
    write_loop_reports(cfg, reports, |r| r.flight_cpu_s = flight.seconds())?;
    say(&FromNode::Done);
    Ok(())
}

/// Each loop's plant log as its `record/plant.iox2`, ending where the plant stopped.
fn write_plant_records(lanes: &[Lane], cfg: &NodeConfig) -> Result<(), IpcError> {
    for (i, l) in lanes.iter().enumerate() {
        let service = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i).name("plant")?;
        l.record
            .write(&cfg.loops.dir(&cfg.out_dir, i), service.as_str(), l.plant.tick())?;
    }
    Ok(())
}

/// A run stopped before its end (a soak that failed a check) still writes
/// the plant's record up to where it stopped, so `selftrig replay` can fly
/// it; then the stop is reported as before.
fn keep_record_if_stopped(outcome: Result<(), IpcError>, lanes: &[Lane], cfg: &NodeConfig) -> Result<(), IpcError> {
    if let Err(e) = outcome {
        if matches!(e, IpcError::Handshake(HandshakeError::Stopped)) {
            write_plant_records(lanes, cfg)?;
        }
        return Err(e);
    }
    Ok(())
}
