//! The sampler process: reads each loop's sensor registers at the tick the
//! controller's last command names. One thread serves every loop, woken by
//! one `WaitSet`: the loops' command listeners and, in real time, a timerfd
//! armed at the earliest due read (a min-heap of due reads, one entry per
//! waiting loop). The plant rings one doorbell (`registers.ready`) when it
//! has published a tick's registers for every loop: in lockstep it is in
//! the WaitSet; in real time the sampler waits on it only when reads are due
//! whose registers are not out yet, once for all of them, never on one
//! loop's registers while others are due. Every wait is bounded by
//! [`WAIT_SLICE`], so the heartbeat keeps coming while the sampler waits.

use crate::clock::now_ns;
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Command, Registers, Sample};
use crate::nodes::SamplerNode;
use crate::rt::RtApplied;
use iceoryx2::prelude::*;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::sync::atomic::Ordering;
use std::time::Duration;

use super::multiplex::{attach_loops, waitset};
use super::timer::WakeTimer;
use super::{
    await_readers, await_start, check_layout, percentiles, stopped, take_flag, totals, write_loop_reports, Clock,
    EventLog, FlightCpu, Heartbeat, IpcError, NodeConfig, NodeReport, OpenError, Outbox, Role, ServiceNames,
    Subscription, Svc, WaitError, WaitMode, Wake, EPOCH, NAN_NEXT_SAMPLE, WAIT_SLICE,
};

/// What a loop waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Waiting {
    /// Its next read (due at `sampler.next_tick()`); in the due heap (real
    /// time) or the list of reads awaiting registers.
    Read,
    /// The command answering the sample it sent, until this instant (ns)
    /// after which it reads again (a dead or restarted controller is
    /// resynchronised by a fresh sample).
    Answer { until_ns: u64 },
}

/// How often lanes waiting for an answer are checked for a timeout at the
/// least; a scan is also due when the oldest unanswered sample times out.
const RESYNC_SCAN_NS: u64 = 10_000_000;

/// How long a due read waits for the plant's registers before the run fails.
const PATIENCE: Duration = Duration::from_secs(30);

/// One sensor stream: its ports, its sampler state and what it measured.
struct Lane {
    registers: Subscription<Registers>,
    commands: Subscription<Command>,
    samples: Outbox<Sample>,
    sampler: SamplerNode,
    end_tick: u64,
    waiting: Waiting,
    /// When its due read started waiting for registers (patience), ns.
    due_since_ns: u64,
    last_regs: Option<Registers>,
    hop: LatencyHist,
    lateness: LatencyHist,
    late_wakeups: u64,
    deadline_misses: u64,
    resyncs: u64,
    missed_ticks: u64,
    events: EventLog,
    /// Counted as finished (its next read is past the end).
    done: bool,
}

/// Timing shared by every lane (they fly one tick grid).
struct Timing {
    wall: bool,
    t0: u64,
    dt_ns: u64,
    resync_ns: u64,
}

impl Timing {
    fn due_ns(&self, tick: u64) -> u64 {
        self.t0 + tick * self.dt_ns
    }
}

impl Lane {
    fn finished(&self) -> bool {
        self.sampler.next_tick() >= self.end_tick
    }

    /// Take the newest registers; whether they serve the due read.
    fn registers_ready(&mut self) -> Result<Option<Registers>, IpcError> {
        if let Some(r) = self.registers.latest()? {
            self.last_regs = Some(r);
        }
        Ok(self.last_regs.filter(|r| self.sampler.is_ready(r)))
    }

    /// Read the registers for the due tick and send the sample, if the
    /// plant has published them (in real time both wake at the tick's
    /// boundary, and the plant may not be done yet); whether it read.
    fn try_read(&mut self, time: &Timing) -> Result<bool, IpcError> {
        let Some(regs) = self.registers_ready()? else {
            if now_ns().saturating_sub(self.due_since_ns) > PATIENCE.as_nanos() as u64 {
                return Err(WaitError::NothingFor(PATIENCE, "sensor registers").into());
            }
            return Ok(false);
        };
        check_layout(regs.layout)?;
        let due = self.sampler.next_tick();
        let scheduled_ns = if time.wall { time.due_ns(due) } else { 0 };
        let read_ns = if time.wall { now_ns() } else { 0 };
        if time.wall {
            self.lateness.record_between(scheduled_ns, read_ns);
            if read_ns.saturating_sub(scheduled_ns) > time.dt_ns / 2 {
                self.late_wakeups += 1;
            }
            let missed = self.sampler.ticks_missed(&regs);
            if missed > 0 {
                // Woke too late for the scheduled tick: the sample is of a later one.
                self.deadline_misses += 1;
                self.missed_ticks += missed;
            }
        }
        let mut s = self.sampler.read(&regs, scheduled_ns, read_ns);
        if take_flag(&NAN_NEXT_SAMPLE) {
            s.state[7] = f64::NAN;
            self.events.note(EventKind::InjectedNanSample);
        }
        self.samples.send(|m| {
            *m = s;
            m.sent_ns = now_ns();
        })?;
        self.waiting = Waiting::Answer {
            until_ns: now_ns() + time.resync_ns,
        };
        Ok(true)
    }

    /// Take the commands that arrived while waiting for an answer (their
    /// headers only, read in place); whether the answer came (then the loop
    /// waits for its next read). Commands that arrive while it waits to
    /// read stay queued until it has sent again, and are then counted as
    /// stale answers.
    fn take_commands(&mut self) -> Result<bool, IpcError> {
        if self.waiting == Waiting::Read {
            return Ok(false);
        }
        let Lane {
            commands, sampler, hop, ..
        } = self;
        while let Some(answered) = commands.try_with(|c| {
            check_layout(c.layout)?;
            let answered = sampler.apply_command(c);
            if answered {
                hop.record_between(c.sent_ns, now_ns());
            }
            Ok::<bool, IpcError>(answered)
        })? {
            if answered? {
                self.waiting = Waiting::Read;
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// No answer came in time: read again now (real time) or re-send this
    /// reading (lockstep).
    fn resync(&mut self, time: &Timing) {
        self.resyncs += 1;
        self.events.note(EventKind::ScheduleTimeout);
        let current_tick = time.wall.then(|| now_ns().saturating_sub(time.t0) / time.dt_ns);
        self.sampler.on_schedule_timeout(current_tick);
        self.waiting = Waiting::Read;
    }

    fn report(self, rt: &RtApplied, epoch: u64) -> (NodeReport, Vec<LatencyHist>) {
        let report = NodeReport {
            traffic: BTreeMap::from([
                ("registers".into(), self.registers.traffic),
                ("command".into(), self.commands.traffic),
                ("sample".into(), self.samples.traffic),
            ]),
            latency_ns: percentiles(&[&self.hop, &self.lateness]),
            late_wakeups: self.late_wakeups,
            deadline_misses: self.deadline_misses,
            epoch,
            integrity: BTreeMap::from([("schedule".to_string(), *self.sampler.schedule_integrity())]),
            resyncs: self.resyncs,
            missed_ticks: self.missed_ticks,
            events: self.events.into_events(),
            ..NodeReport::new(Role::Sampler, rt.clone())
        };
        (report, vec![self.hop, self.lateness])
    }
}

/// Reads due now whose registers may be out: each is tried once; those
/// still waiting stay in the list (no allocation: it keeps its capacity).
fn serve_due(lanes: &mut [Lane], awaiting: &mut Vec<usize>, time: &Timing) -> Result<bool, IpcError> {
    let mut read_any = false;
    let mut j = 0;
    while j < awaiting.len() {
        let lane = &mut lanes[awaiting[j]];
        if lane.done || lane.waiting != Waiting::Read || lane.try_read(time)? {
            read_any = true;
            awaiting.swap_remove(j);
        } else {
            j += 1;
        }
    }
    Ok(read_any)
}

pub(super) fn run_sampler(cfg: &NodeConfig, node: &Node<Svc>, rt: RtApplied) -> Result<(), IpcError> {
    let scenario = cfg.scenario()?;
    let n = cfg.loops.count();
    // Wakes: every loop's command listener (the controller's one message
    // per activation also names the next read).
    let mut wakes = Vec::with_capacity(n);
    let mut ports = Vec::with_capacity(n);
    for i in 0..n {
        let names = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i);
        let registers = Subscription::<Registers>::open(node, &names, "registers")?;
        let (commands, cw) = super::Inbox::<Command>::open(node, &names, "command", cfg.wait)?.split();
        let samples = Outbox::<Sample>::open(node, &names, "sample", cfg.wait)?;
        wakes.push(cw);
        ports.push((registers, commands, samples));
    }
    let doorbell = Wake::open(node, &ServiceNames::new(&cfg.run_id), "registers.ready")?;
    await_readers(&["controller on sample"], || {
        ports.iter().map(|p| p.2.readers()).collect()
    })?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let mut flight = FlightCpu::start();
    let epoch = EPOCH.load(Ordering::Acquire);
    let wall = cfg.clock == Clock::Wall;
    let time = Timing {
        wall,
        t0,
        dt_ns: (scenario.control.dt_s * 1e9).round() as u64,
        // Within the failsafe grace: a lost command (which also carried the
        // next read) is followed by a fresh sample, and its answer, before
        // the plant's hold runs out (the grace counts from the sampled
        // tick, where the previous horizon ended). Half the grace leaves
        // the other half for the answer.
        resync_ns: match cfg.clock {
            Clock::Wall => {
                Duration::from_secs_f64((scenario.graph.failsafe_grace_s * 0.5).max(2.0 * scenario.control.dt_s))
            }
            Clock::Sim => Duration::from_secs(1),
        }
        .as_nanos() as u64,
    };
    let mut lanes: Vec<Lane> = ports
        .into_iter()
        .map(|(registers, commands, samples)| Lane {
            registers,
            commands,
            samples,
            sampler: SamplerNode::with_epoch(epoch as u32),
            end_tick: scenario.ticks(),
            waiting: Waiting::Read,
            due_since_ns: now_ns(),
            last_regs: None,
            hop: LatencyHist::new("controller_to_sampler"),
            lateness: LatencyHist::new("sampler_wakeup_lateness"),
            late_wakeups: 0,
            deadline_misses: 0,
            resyncs: 0,
            missed_ticks: 0,
            events: EventLog::new(t0),
            done: false,
        })
        .collect();
    let ws = waitset()?;
    let (_guards, index) = attach_loops(&ws, &wakes, "a command listener")?;
    let timer = WakeTimer::new().map_err(OpenError::Timer)?;
    let timer_guard = ws.attach_notification(&timer).map_err(|source| OpenError::Attach {
        what: "the wake-up timer",
        source,
    })?;
    // Lockstep reads when the plant has published, so its doorbell wakes
    // the WaitSet; real time reads by the clock, and waits on the doorbell
    // only for due reads whose registers are not out yet.
    let doorbell_guard = if wall {
        None
    } else {
        Some(
            ws.attach_notification(doorbell.listener())
                .map_err(|source| OpenError::Attach {
                    what: "the registers doorbell",
                    source,
                })?,
        )
    };
    let others: [&_; 2] = [&timer_guard, doorbell_guard.as_ref().unwrap_or(&timer_guard)];
    // Due reads, earliest first: one entry per loop waiting to read.
    let mut due: BinaryHeap<Reverse<(u64, usize)>> = BinaryHeap::with_capacity(n);
    // Reads due now, waiting for their registers.
    let mut awaiting: Vec<usize> = Vec::with_capacity(n);
    if wall {
        for (i, lane) in lanes.iter().enumerate() {
            due.push(Reverse((time.due_ns(lane.sampler.next_tick()), i)));
        }
    } else {
        // Lockstep: the plant may have published tick 0 before the WaitSet
        // was attached; every loop's first read is due.
        awaiting.extend(0..n);
    }
    let mut armed = None;
    let mut heartbeat = Heartbeat::new();
    let mut ready: Vec<usize> = Vec::with_capacity(n);
    let mut next_scan = now_ns() + RESYNC_SCAN_NS;
    let mut unfinished = n;
    // A loop's read is scheduled: into the heap (real time) or due now (lockstep).
    let schedule = |i: usize,
                    lanes: &mut [Lane],
                    due: &mut BinaryHeap<Reverse<(u64, usize)>>,
                    awaiting: &mut Vec<usize>,
                    unfinished: &mut usize| {
        let lane = &mut lanes[i];
        if lane.finished() {
            lane.done = true;
            *unfinished -= 1;
        } else if wall {
            due.push(Reverse((time.due_ns(lane.sampler.next_tick()), i)));
        } else {
            lane.due_since_ns = now_ns();
            awaiting.push(i);
        }
    };
    while unfinished > 0 && !stopped() {
        if heartbeat.due() {
            let mut sum = Totals::default();
            let mut progress = u64::MAX;
            for l in &lanes {
                sum += totals([Some(&l.samples.traffic), None, None], 0);
                progress = progress.min(l.sampler.next_tick());
            }
            say(&FromNode::Heartbeat(HeartbeatLine {
                progress,
                totals: sum,
                plant: None,
            }));
        }
        // Loops whose answer never came read again (scanned every
        // RESYNC_SCAN_NS, not on every wake).
        let now = now_ns();
        if now >= next_scan {
            next_scan = now + RESYNC_SCAN_NS;
            for i in 0..n {
                let lane = &mut lanes[i];
                if let (Waiting::Answer { until_ns }, false) = (lane.waiting, lane.done) {
                    if lane.take_commands()? || now >= until_ns {
                        if lane.waiting != Waiting::Read {
                            lane.resync(&time);
                        }
                        schedule(i, &mut lanes, &mut due, &mut awaiting, &mut unfinished);
                    } else {
                        next_scan = next_scan.min(until_ns);
                    }
                }
            }
        }
        // Serve the loops whose command listener woke.
        for &i in &ready {
            let lane = &mut lanes[i];
            if !lane.done && lane.take_commands()? {
                schedule(i, &mut lanes, &mut due, &mut awaiting, &mut unfinished);
            }
        }
        // Real time: every read now due, earliest first.
        while let Some(&Reverse((at, i))) = due.peek() {
            if at > now_ns() {
                break;
            }
            due.pop();
            let lane = &mut lanes[i];
            if lane.waiting == Waiting::Read && !lane.done {
                lane.due_since_ns = now_ns();
                awaiting.push(i);
            }
        }
        if serve_due(&mut lanes, &mut awaiting, &time)? {
            // (a sample sent now times out resync_ns from now at the earliest)
            next_scan = next_scan.min(now_ns() + time.resync_ns);
        }
        if cfg.wait == WaitMode::Busy {
            // Spin while an answer or registers are awaited; with none
            // awaited, sleep to the next due read as the blocking sampler
            // does (a spinner at SCHED_OTHER would be descheduled at random).
            let next_due = due.peek().map(|r| r.0 .0);
            if awaiting.is_empty() && !lanes.iter().any(|l| matches!(l.waiting, Waiting::Answer { .. })) {
                let until = next_due.unwrap_or(next_scan).min(next_scan);
                crate::clock::sleep_until(until.min(now_ns() + WAIT_SLICE.as_nanos() as u64));
            }
            ready.clear();
            ready.extend(0..n);
            std::hint::spin_loop();
            continue;
        }
        if wall && !awaiting.is_empty() {
            // Reads are due whose registers are not out: wait once for the
            // plant's doorbell for all of them (drained first, then looked
            // again, so a ring between the two is not lost).
            doorbell.drain()?;
            if serve_due(&mut lanes, &mut awaiting, &time)? {
                next_scan = next_scan.min(now_ns() + time.resync_ns);
            } else if !awaiting.is_empty() {
                doorbell.timed_wait(WAIT_SLICE)?;
            }
            // Commands that came meanwhile keep their listeners signalled:
            // the next WaitSet wait returns at once.
            ready.clear();
            continue;
        }
        // Sleep until input, the next due read or the next resync scan.
        let next_due = due.peek().map(|r| r.0 .0);
        if next_due != armed {
            timer.arm_at(next_due).map_err(WaitError::Timer)?;
            armed = next_due;
        }
        let timeout = Duration::from_nanos(next_scan.saturating_sub(now_ns()).max(1)).min(WAIT_SLICE);
        let fired = index.wait(&ws, timeout, &others, &mut ready)?;
        if fired & 1 != 0 {
            timer.drain();
            armed = None;
        }
        if fired & 2 != 0 && doorbell_guard.is_some() {
            doorbell.drain()?;
        }
        for &k in &ready {
            wakes[k].drain()?;
        }
    }
    flight.stop();
    let reports = lanes.into_iter().map(|l| l.report(&rt, epoch)).collect();
    write_loop_reports(cfg, reports, |r| r.flight_cpu_s = flight.seconds())?;
    say(&FromNode::Done);
    Ok(())
}
