//! The sampler process: reads each loop's sensor registers at the tick its
//! schedule names. One thread serves every loop, woken by one `WaitSet`: the
//! loops' schedule listeners and, in real time, a timerfd armed at the
//! earliest due read (a min-heap of due reads, one entry per waiting loop);
//! in lockstep the loops' register listeners instead (the plant publishes a
//! loop's registers when it reaches that loop's due tick).

use crate::clock::now_ns;
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Registers, Sample, Schedule};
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
    EventLog, Heartbeat, IpcError, NodeConfig, NodeReport, OpenError, Outbox, Role, ServiceNames, Subscription, Svc,
    WaitError, WaitMode, Wake, EPOCH, NAN_NEXT_SAMPLE,
};

/// What a loop waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Waiting {
    /// Its next read (due at `sampler.next_tick()`).
    Read,
    /// The schedule answering the sample it sent, until this instant (ns)
    /// after which it reads again (a dead or restarted controller is
    /// resynchronised by a fresh sample).
    Schedule { until_ns: u64 },
}

/// How often lanes waiting for a schedule are checked for a timeout.
const RESYNC_SCAN_NS: u64 = 10_000_000;

/// How long a due read waits for the plant's registers before the run fails.
const PATIENCE: Duration = Duration::from_secs(30);

/// One sensor stream: its ports, its sampler state and what it measured.
struct Lane {
    registers: Subscription<Registers>,
    schedules: Subscription<Schedule>,
    samples: Outbox<Sample>,
    sampler: SamplerNode,
    end_tick: u64,
    waiting: Waiting,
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
    wait: WaitMode,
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

    /// Read the registers for the due tick and send the sample. In real
    /// time the plant may not have published the due tick yet (both woke at
    /// its boundary): wait for this loop's registers alone, which the plant
    /// publishes for every loop in the same tick.
    fn read_and_send(&mut self, wake: &Wake, time: &Timing) -> Result<bool, IpcError> {
        let waited_since = now_ns();
        let regs = loop {
            if let Some(r) = self.registers_ready()? {
                break r;
            }
            if stopped() {
                return Ok(false);
            }
            if now_ns() - waited_since > PATIENCE.as_nanos() as u64 {
                return Err(WaitError::NothingFor(PATIENCE, "sensor registers").into());
            }
            match time.wait {
                WaitMode::Block => wake.timed_wait(Duration::from_millis(50))?,
                // Busy: nothing notifies, so poll.
                WaitMode::Busy => std::hint::spin_loop(),
            }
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
        self.waiting = Waiting::Schedule {
            until_ns: now_ns() + time.resync_ns,
        };
        Ok(true)
    }

    /// Take the schedules that arrived while waiting for one; whether the
    /// answer came (then the loop waits for its next read). Schedules that
    /// arrive while it waits to read stay queued until it has sent again,
    /// and are then counted as stale answers.
    fn take_schedules(&mut self) -> Result<bool, IpcError> {
        if self.waiting == Waiting::Read {
            return Ok(false);
        }
        while let Some(sc) = self.schedules.try_next()? {
            check_layout(sc.layout)?;
            if self.sampler.apply_schedule(&sc) {
                self.hop.record_between(sc.sent_ns, now_ns());
                self.waiting = Waiting::Read;
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// No schedule came in time: read again now (real time) or re-send this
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
                ("schedule".into(), self.schedules.traffic),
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

pub(super) fn run_sampler(cfg: &NodeConfig, node: &Node<Svc>, rt: RtApplied) -> Result<(), IpcError> {
    let scenario = cfg.scenario()?;
    let n = cfg.loops.count();
    // Wakes: every loop's schedule listener, then every loop's register listener.
    let mut schedule_wakes = Vec::with_capacity(n);
    let mut register_wakes = Vec::with_capacity(n);
    let mut ports = Vec::with_capacity(n);
    for i in 0..n {
        let names = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i);
        let (registers, rw) = super::Inbox::<Registers>::open(node, &names, "registers", cfg.wait)?.split();
        let (schedules, sw) = super::Inbox::<Schedule>::open(node, &names, "schedule", cfg.wait)?.split();
        let samples = Outbox::<Sample>::open(node, &names, "sample", cfg.wait)?;
        schedule_wakes.push(sw);
        register_wakes.push(rw);
        ports.push((registers, schedules, samples));
    }
    let mut wakes = schedule_wakes;
    wakes.append(&mut register_wakes);
    await_readers(&["controller on sample"], || {
        ports.iter().map(|p| p.2.readers()).collect()
    })?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let epoch = EPOCH.load(Ordering::Acquire);
    let wall = cfg.clock == Clock::Wall;
    let time = Timing {
        wall,
        wait: cfg.wait,
        t0,
        dt_ns: (scenario.control.dt_s * 1e9).round() as u64,
        resync_ns: match cfg.clock {
            Clock::Wall => {
                Duration::from_secs_f64((scenario.graph.failsafe_grace_s * 2.0).max(4.0 * scenario.control.dt_s))
            }
            Clock::Sim => Duration::from_secs(1),
        }
        .as_nanos() as u64,
    };
    let mut lanes: Vec<Lane> = ports
        .into_iter()
        .map(|(registers, schedules, samples)| Lane {
            registers,
            schedules,
            samples,
            sampler: SamplerNode::with_epoch(epoch as u32),
            end_tick: scenario.ticks(),
            waiting: Waiting::Read,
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
    // Real time reads by the clock, lockstep when the plant has published.
    let attached = if wall { &wakes[..n] } else { &wakes[..] };
    let (_guards, index) = attach_loops(&ws, attached, "a sampler listener")?;
    let timer = WakeTimer::new().map_err(OpenError::Timer)?;
    let timer_guard = ws.attach_notification(&timer).map_err(|source| OpenError::Attach {
        what: "the wake-up timer",
        source,
    })?;
    // Due reads, earliest first: one entry per loop waiting to read.
    let mut due: BinaryHeap<Reverse<(u64, usize)>> = BinaryHeap::with_capacity(n);
    for (i, lane) in lanes.iter().enumerate() {
        due.push(Reverse((time.due_ns(lane.sampler.next_tick()), i)));
    }
    let mut armed = None;
    let mut heartbeat = Heartbeat::new();
    let mut ready = Vec::with_capacity(2 * n);
    let mut next_scan = now_ns() + RESYNC_SCAN_NS;
    let mut unfinished = n;
    // Lockstep: the plant may have published tick 0 before the WaitSet was
    // attached; look at every loop's registers once.
    if !wall {
        ready.extend(n..2 * n);
    }
    'run: while unfinished > 0 && !stopped() {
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
        // Loops whose schedule never came read again (scanned every
        // RESYNC_SCAN_NS, not on every wake).
        let now = now_ns();
        if now >= next_scan {
            for (i, lane) in lanes.iter_mut().enumerate() {
                if let Waiting::Schedule { until_ns } = lane.waiting {
                    if now >= until_ns && !lane.take_schedules()? {
                        lane.resync(&time);
                    }
                    if lane.waiting == Waiting::Read {
                        ready.push(n + i);
                    }
                }
            }
            next_scan = now + RESYNC_SCAN_NS;
        }
        // Serve what woke: the schedule listener (index i) or, in lockstep,
        // the register listener (n + i) of loop i.
        for &woke in &ready {
            let i = woke % n;
            let lane = &mut lanes[i];
            if lane.done {
                continue;
            }
            let answered = lane.take_schedules()?;
            // (in real time only a resync puts a register index here)
            let was_reading = woke >= n && lane.waiting == Waiting::Read;
            if lane.finished() {
                lane.done = true;
                unfinished -= 1;
                continue;
            }
            if wall {
                if answered || was_reading {
                    due.push(Reverse((time.due_ns(lane.sampler.next_tick()), i)));
                }
            } else if (answered || was_reading)
                && lane.registers_ready()?.is_some()
                && !lane.read_and_send(&wakes[n + i], &time)?
            {
                break 'run;
            }
        }
        // Real time: every read now due, earliest first.
        if wall {
            while let Some(&Reverse((at, i))) = due.peek() {
                if at > now_ns() {
                    break;
                }
                due.pop();
                let lane = &mut lanes[i];
                if lane.waiting == Waiting::Read && !lane.done && !lane.read_and_send(&wakes[n + i], &time)? {
                    break 'run;
                }
            }
        }
        // Sleep until input, the next due read or the next resync scan.
        let next_due = if wall { due.peek().map(|r| r.0 .0) } else { None };
        if next_due != armed {
            timer.arm_at(next_due).map_err(WaitError::Timer)?;
            armed = next_due;
        }
        let timeout = Duration::from_nanos(next_scan.saturating_sub(now_ns()).max(1));
        match cfg.wait {
            WaitMode::Block => {
                if index.wait(&ws, timeout, Some(&timer_guard), &mut ready)? {
                    timer.drain();
                    armed = None;
                }
                for &k in &ready {
                    attached[k].drain()?;
                }
            }
            WaitMode::Busy => {
                // Spin while a schedule is awaited; with none awaited, sleep
                // to the next due read as the blocking sampler does (a
                // spinner at SCHED_OTHER would be descheduled at random).
                if !lanes.iter().any(|l| matches!(l.waiting, Waiting::Schedule { .. })) {
                    let until = next_due.unwrap_or(next_scan).min(next_scan);
                    crate::clock::sleep_until(until);
                }
                ready.clear();
                ready.extend(0..attached.len());
                std::hint::spin_loop();
            }
        }
    }
    let reports = lanes.into_iter().map(|l| l.report(&rt, epoch)).collect();
    write_loop_reports(cfg, reports)?;
    say(&FromNode::Done);
    Ok(())
}
