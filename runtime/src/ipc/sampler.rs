//! The sampler process: reads each loop's sensor registers at the tick the
//! controller's last command names. One thread serves every loop. In real
//! time it keeps a min-heap of due reads (one entry per loop waiting to
//! read) and sleeps to the earliest with `clock_nanosleep`; the plant rings
//! one doorbell (`registers.ready`) once it has published a tick's
//! registers for every loop, and the sampler waits on it while reads are
//! due whose registers are not out, or while answers are awaited: one
//! wake-up a tick then takes every answer that came (each command names
//! its loop's next read, the next tick at the earliest) and serves every
//! read due, never one loop's registers while others are due. In lockstep
//! the doorbell alone wakes it (the plant publishes a loop's registers when
//! it reaches that loop's next read, which it knows from the same command).
//! Every wait is bounded by [`WAIT_SLICE`], so the heartbeat keeps coming
//! while the sampler waits. The samples of one pass over the due loops are
//! announced to the controller with one ring of `sample.ready`.

use crate::clock::now_ns;
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Command, Registers, Sample};
use crate::nodes::{AnswerTimeout, SamplerNode};
use crate::rt::RtApplied;
use iceoryx2::prelude::*;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::sync::atomic::Ordering;
use std::time::Duration;

use super::{
    await_readers, await_start, check_layout, percentiles, stopped, take_flag, totals, write_loop_reports, Clock,
    Doorbell, EventLog, FlightCpu, Heartbeat, IpcError, NodeConfig, NodeReport, Outbox, Role, ServiceNames,
    Subscription, Svc, WaitError, WaitMode, Wake, EPOCH, NAN_NEXT_SAMPLE, WAIT_SLICE,
};

/// What a loop waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Waiting {
    /// Its next read (due at `sampler.next_tick()`); in the due heap (real
    /// time) or the list of reads awaiting registers.
    Read,
    /// The command answering the sample it sent at `sent_ns`, until this
    /// instant (ns) after which it reads again (a dead or restarted
    /// controller is resynchronised by a fresh sample).
    Answer { sent_ns: u64, until_ns: u64 },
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
    /// How long its next answer may take ([`AnswerTimeout`]: the round
    /// trip it measured, backed off after each timeout).
    timeout: AnswerTimeout,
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
    /// The controller blocks on `sample.ready` (`--wait block`): ring it.
    notify: bool,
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
    /// Read this loop's registers if they are out, publish the sample and
    /// announce it on `bell` (rung after the pass, see [`serve_due`]).
    fn try_read(&mut self, lane: usize, time: &Timing, bell: &mut Doorbell) -> Result<bool, IpcError> {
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
        if time.notify {
            bell.published(lane)?;
        }
        let sent_ns = now_ns();
        self.waiting = Waiting::Answer {
            sent_ns,
            until_ns: sent_ns + self.timeout.timeout_ns(time.resync_ns),
        };
        Ok(true)
    }

    /// Take the commands that arrived while waiting for an answer (their
    /// headers only, read in place); whether the answer came (then the loop
    /// waits for its next read). Commands that arrive while it waits to
    /// read stay queued until it has sent again, and are then counted as
    /// stale answers.
    fn take_commands(&mut self) -> Result<bool, IpcError> {
        let Waiting::Answer { sent_ns, .. } = self.waiting else {
            return Ok(false);
        };
        let Lane {
            commands,
            sampler,
            hop,
            timeout,
            ..
        } = self;
        while let Some(answered) = commands.try_with(|c| {
            check_layout(c.layout)?;
            let answered = sampler.apply_command(c);
            if answered {
                let now = now_ns();
                hop.record_between(c.sent_ns, now);
                timeout.answered(now.saturating_sub(sent_ns));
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
        self.timeout.timed_out();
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
/// still waiting stay in `awaiting`, those read join `answering` (no
/// allocation: both keep their capacity); whether any read.
fn serve_due(
    lanes: &mut [Lane],
    awaiting: &mut Vec<usize>,
    answering: &mut Vec<usize>,
    time: &Timing,
    bell: &mut Doorbell,
) -> Result<bool, IpcError> {
    let mut read_any = false;
    let mut j = 0;
    while j < awaiting.len() {
        let i = awaiting[j];
        let lane = &mut lanes[i];
        if lane.done || lane.waiting != Waiting::Read {
            awaiting.swap_remove(j);
        } else if lane.try_read(i, time, bell)? {
            read_any = true;
            awaiting.swap_remove(j);
            answering.push(i);
        } else {
            j += 1;
        }
    }
    // One ring for the pass's samples.
    bell.flush()?;
    Ok(read_any)
}

pub(super) fn run_sampler(cfg: &NodeConfig, node: &Node<Svc>, rt: RtApplied) -> Result<(), IpcError> {
    let scenario = cfg.scenario()?;
    let n = cfg.loops.count();
    // Every loop's ports and its first read (its own, among many loops).
    let mut ports = Vec::with_capacity(n);
    let mut first_reads = Vec::with_capacity(n);
    for i in 0..n {
        first_reads.push(cfg.loops.scenario_of(&scenario, i).first_read_tick());
        let names = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i);
        let registers = Subscription::<Registers>::open(node, &names, "registers")?;
        let commands = Subscription::<Command>::open(node, &names, "command")?;
        let samples = Outbox::<Sample>::open_unnotified(node, &names, "sample")?;
        ports.push((registers, commands, samples));
    }
    let mut doorbell = Wake::of_ticks(node, &cfg.run_id, "registers")?;
    let mut samples_out = Doorbell::of_stream(node, &cfg.run_id, "sample")?;
    await_readers(&["controller on sample"], || {
        ports
            .iter()
            .map(|p| p.2.readers())
            .chain([samples_out.readers()])
            .collect()
    })?;
    // Every lane is built before READY: its histograms are large, and
    // under mlockall each page is faulted in as it is allocated; after
    // START that took tens of ms at 192 loops, with the controller, on the
    // same CPU at the same priority, waiting behind it past t0.
    let mut lanes: Vec<Lane> = ports
        .into_iter()
        .zip(first_reads)
        .map(|((registers, commands, samples), first_read)| Lane {
            registers,
            commands,
            samples,
            sampler: SamplerNode::first_due_at(first_read),
            timeout: AnswerTimeout::new(),
            end_tick: scenario.ticks(),
            waiting: Waiting::Read,
            due_since_ns: 0,
            last_regs: None,
            hop: LatencyHist::new("controller_to_sampler"),
            lateness: LatencyHist::new("sampler_wakeup_lateness"),
            late_wakeups: 0,
            deadline_misses: 0,
            resyncs: 0,
            missed_ticks: 0,
            events: EventLog::new(0),
            done: false,
        })
        .collect();
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let epoch = EPOCH.load(Ordering::Acquire);
    for lane in lanes.iter_mut() {
        // Every peer's ports exist now (all said READY): connect before t0
        // (iceoryx2 would on each port's first use, in the first ticks).
        lane.registers.connect()?;
        lane.commands.connect()?;
        lane.samples.connect()?;
        lane.sampler = std::mem::take(&mut lane.sampler).in_epoch(epoch as u32);
        lane.events.start(t0);
        lane.due_since_ns = now_ns();
    }
    doorbell.connect()?;
    samples_out.connect()?;
    let mut flight = FlightCpu::start();
    let wall = cfg.clock == Clock::Wall;
    let time = Timing {
        wall,
        notify: cfg.wait == WaitMode::Block,
        t0,
        dt_ns: (scenario.control.dt_s * 1e9).round() as u64,
        // The floor of each loop's answer timeout (`AnswerTimeout`, which
        // follows the round trips it measures and backs off after each
        // timeout). Within the failsafe grace: a lost command (which also
        // carried the next read) is followed by a fresh sample, and its
        // answer, before the plant's hold runs out (the grace counts from
        // the sampled tick, where the previous horizon ended). Half the
        // grace leaves the other half for the answer.
        resync_ns: match cfg.clock {
            Clock::Wall => {
                Duration::from_secs_f64((scenario.graph.failsafe_grace_s * 0.5).max(2.0 * scenario.control.dt_s))
            }
            Clock::Sim => Duration::from_secs(1),
        }
        .as_nanos() as u64,
    };
    // Due reads, earliest first: one entry per loop waiting to read.
    let mut due: BinaryHeap<Reverse<(u64, usize)>> = BinaryHeap::with_capacity(n);
    // Reads due now, waiting for their registers.
    let mut awaiting: Vec<usize> = Vec::with_capacity(n);
    // Loops whose sample awaits its answer: a wake-up looks at these
    // alone, not at every loop (a calm loop's lane stays untouched, and
    // out of the cache, between its reads).
    let mut answering: Vec<usize> = Vec::with_capacity(n);
    if wall {
        for (i, lane) in lanes.iter().enumerate() {
            due.push(Reverse((time.due_ns(lane.sampler.next_tick()), i)));
        }
    } else {
        // Lockstep: the plant may have published tick 0 already; every
        // loop's first read is due.
        awaiting.extend(0..n);
    }
    let mut heartbeat = Heartbeat::new();
    let mut next_scan = now_ns() + RESYNC_SCAN_NS;
    let mut unfinished = n;
    // The doorbell's rings are consumed (its wait just ended).
    let mut drained = false;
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
        // Rings from before this look are stale: consumed first, so that a
        // ring after the look wakes the wait below (the doorbell's own wait
        // consumed them already, if that is what just ended).
        if cfg.wait == WaitMode::Block && !drained {
            doorbell.drain()?;
        }
        drained = false;
        // The answers that came, each naming its loop's next read; on a
        // resync scan (every RESYNC_SCAN_NS, not on every wake), the loops
        // whose answer never came read again.
        let now = now_ns();
        let scan = now >= next_scan;
        if scan {
            next_scan = now + RESYNC_SCAN_NS;
        }
        let mut j = 0;
        while j < answering.len() {
            let i = answering[j];
            let lane = &mut lanes[i];
            let Waiting::Answer { until_ns, .. } = lane.waiting else {
                answering.swap_remove(j);
                continue;
            };
            if lane.done {
                answering.swap_remove(j);
            } else if lane.take_commands()? || (scan && now >= until_ns) {
                if lane.waiting != Waiting::Read {
                    lane.resync(&time);
                }
                answering.swap_remove(j);
                schedule(i, &mut lanes, &mut due, &mut awaiting, &mut unfinished);
            } else {
                if scan {
                    next_scan = next_scan.min(until_ns);
                }
                j += 1;
            }
        }
        let mut answers_awaited = !answering.is_empty();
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
        if serve_due(&mut lanes, &mut awaiting, &mut answering, &time, &mut samples_out)? {
            // (a sample sent now times out resync_ns from now at the earliest)
            next_scan = next_scan.min(now_ns() + time.resync_ns);
            answers_awaited = true;
        }
        if cfg.wait == WaitMode::Busy {
            // Spin while an answer or registers are awaited; with none
            // awaited, sleep to the next due read as the blocking sampler
            // does (a spinner at SCHED_OTHER would be descheduled at random).
            let next_due = due.peek().map(|r| r.0 .0);
            if awaiting.is_empty() && !answers_awaited {
                let until = next_due.unwrap_or(next_scan).min(next_scan);
                crate::clock::sleep_until(until.min(now_ns() + WAIT_SLICE.as_nanos() as u64));
            }
            std::hint::spin_loop();
            continue;
        }
        if !wall || !awaiting.is_empty() || answers_awaited {
            // Reads are due whose registers are not out, or an answer is
            // awaited (it may name the next tick): wait for the plant's
            // doorbell, rung once a tick for every loop (in lockstep, when
            // it has published a due loop's registers, which it does only
            // once it has that loop's command). One wake-up a tick serves
            // every loop's reads and takes every answer: answers are
            // taken at the next tick, which is the earliest they can name.
            doorbell.timed_wait(WAIT_SLICE)?;
            drained = true;
            continue;
        }
        // Nothing awaited: sleep to the next due read or resync scan
        // (clock_nanosleep, as precise as the plant's own deadlines).
        let next_due = due.peek().map_or(u64::MAX, |r| r.0 .0);
        let until = next_due.min(next_scan).min(now_ns() + WAIT_SLICE.as_nanos() as u64);
        crate::clock::sleep_until(until);
    }
    flight.stop();
    let reports = lanes.into_iter().map(|l| l.report(&rt, epoch)).collect();
    write_loop_reports(cfg, reports, |r| r.flight_cpu_s = flight.seconds())?;
    say(&FromNode::Done);
    Ok(())
}
