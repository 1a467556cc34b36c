//! The controller process: answers each loop's samples with one command (the
//! hold's forces for the plant, the next read for the sampler), all loops
//! served by one thread woken by the sampler's `sample.ready` doorbell.

use crate::clock::now_ns;
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Command, Sample};
use crate::nodes::{ControllerNode, ReadBook, Rejection};
use crate::rt::RtApplied;
use crate::rundir;
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;

use super::news::News;
use super::{
    await_readers, await_start, check_layout, percentiles, serve_injected_stall, stopped, take_flag, totals,
    write_loop_reports, Clock, Doorbell, EventLog, FlightCpu, Heartbeat, IpcError, NodeConfig, NodeReport, Outbox,
    Role, ServiceNames, Subscription, Svc, TickLoad, WaitMode, Wake, DROP_NEXT_COMMAND, EPOCH, WAIT_SLICE,
};

/// One control loop: its ports, its control law and what it measured.
struct Lane {
    /// Which loop of the graph (its bit on the doorbell's roll).
    index: usize,
    samples: Subscription<Sample>,
    commands: Outbox<Command>,
    controller: ControllerNode,
    scenario: Scenario,
    /// The tick, ns, and the run's last tick: fixed for the run.
    dt_ns: u64,
    end_tick: u64,
    hop: LatencyHist,
    compute: LatencyHist,
    decision: LatencyHist,
    activations: u64,
    deadline_misses: u64,
    events: EventLog,
    /// Its last schedule reached the end of the run.
    finished: bool,
    /// The tick of the next read its last command named.
    next_read: u64,
}

impl Lane {
    /// Answer sample `s` with one command, written in place in shared
    /// memory (a refused sample, but a duplicate, with a command that
    /// carries only the next read), announced on `bell` (rung once for the
    /// wake-up's commands, see [`Doorbell::published`]). Its next read is
    /// booked in `book`, which every loop of the process shares.
    fn on_sample(
        &mut self,
        s: Sample,
        t0: u64,
        wall: bool,
        per_tick: &mut [u32],
        bell: &mut Doorbell,
        book: &mut ReadBook,
    ) -> Result<(), IpcError> {
        if serve_injected_stall() {
            self.events.note(EventKind::InjectedStall);
        }
        let t_in = now_ns();
        check_layout(s.layout)?;
        self.hop.record_between(s.sent_ns, t_in);
        let arrival = if wall { t_in } else { 0 };
        let drop_command = take_flag(&DROP_NEXT_COMMAND);
        let controller = &mut self.controller;
        let mut next_tick = 0;
        let outcome = if drop_command {
            // Fault injection: compute as usual but do not publish the command.
            let mut scratch = Command::default();
            let o = controller.on_sample_sharing(&s, arrival, Some(now_ns), &mut scratch, book);
            next_tick = scratch.next_tick;
            o
        } else {
            // A duplicate is not answered (nothing waits for it): nothing sent.
            let sent = self.commands.try_send(|c| {
                let o = controller.on_sample_sharing(&s, arrival, Some(now_ns), c, book);
                if o.as_ref().is_err_and(|r| !r.answered()) {
                    return Err(o);
                }
                c.sent_ns = now_ns();
                next_tick = c.next_tick;
                Ok(o)
            })?;
            if sent.is_ok() {
                bell.published(self.index)?;
            }
            sent.unwrap_or_else(|o| o)
        };
        // (a duplicate leaves next_tick 0: it answers nothing)
        if next_tick >= self.end_tick {
            self.finished = true;
        }
        self.next_read = self.next_read.max(next_tick);
        match outcome {
            Ok(o) => {
                if let Some(c) = per_tick.get_mut(s.tick as usize) {
                    *c += 1;
                }
                if drop_command {
                    self.events.note(EventKind::InjectedCommandDrop);
                }
                self.decision.record(o.decision_ns.max(1));
            }
            Err(Rejection::Duplicate) => {
                self.events.note(EventKind::DuplicateSample);
                return Ok(());
            }
            Err(Rejection::NonFinite) => {
                self.events.note(EventKind::NonFiniteSample);
                return Ok(());
            }
            Err(Rejection::Stale { .. }) => {
                // Too old to act on: answered with the next read only, so
                // the sampler reads a fresh one at once.
                self.events.note(EventKind::StaleSample);
                if wall {
                    self.deadline_misses += 1;
                    self.events.note(EventKind::ControllerDeadlineMiss);
                }
                return Ok(());
            }
            Err(Rejection::Control(e)) => {
                // A running vehicle must not stop: skip the sample (a
                // command without forces; the plant holds, then the
                // failsafe), count it.
                // An in-process run aborts here instead (inproc.rs).
                self.events.note(EventKind::ControlRefused);
                eprintln!("warning: controller refused the sample at t = {:.3} s: {e}", s.t);
                return Ok(());
            }
        }
        let done = now_ns();
        self.compute.record_between(t_in, done);
        self.activations += 1;
        // The controller's deadline: the command must be out before the
        // tick of its sample ends (from then on the plant holds old forces).
        if wall && done > t0 + (s.tick + 1) * self.dt_ns {
            self.deadline_misses += 1;
            self.events.note(EventKind::ControllerDeadlineMiss);
        }
        Ok(())
    }

    fn report(self, rt: &RtApplied, epoch: u64) -> (NodeReport, Vec<LatencyHist>, Vec<crate::record::SampleRow>) {
        let report = NodeReport {
            traffic: BTreeMap::from([
                ("sample".into(), self.samples.traffic),
                ("command".into(), self.commands.traffic),
            ]),
            latency_ns: percentiles(&[&self.hop, &self.compute, &self.decision]),
            activations: self.activations,
            deadline_misses: self.deadline_misses,
            sampling: Some(self.controller.sampling(&self.scenario)),
            epoch,
            integrity: BTreeMap::from([("sample".to_string(), *self.controller.sample_integrity())]),
            control_refusals: self.controller.control_refusals(),
            events: self.events.into_events(),
            ..NodeReport::new(Role::Controller, rt.clone())
        };
        let rows = self.controller.into_log().into_rows();
        (report, vec![self.hop, self.compute, self.decision], rows)
    }
}

pub(super) fn run_controller(cfg: &NodeConfig, node: &Node<Svc>, rt: RtApplied) -> Result<(), IpcError> {
    let base = cfg.scenario()?;
    let n = cfg.loops.count();
    let mut lanes = Vec::with_capacity(n);
    for i in 0..n {
        let names = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i);
        let samples = Subscription::<Sample>::open(node, &names, "sample")?;
        // (the sampler reads its next read off the same message)
        let commands = Outbox::<Command>::open_unnotified(node, &names, "command")?;
        lanes.push((samples, commands, cfg.loops.scenario_of(&base, i)));
    }
    // Every loop's controller is built before READY (its trigger table
    // takes a fraction of a millisecond: 100 loops built after the start
    // would miss the first ticks). The loops fly one trajectory (they
    // differ in their gusts), so one feedforward table serves them all.
    let feedforward = ControllerNode::feedforward_table(&base);
    let mut lanes = lanes
        .into_iter()
        .enumerate()
        .map(|(index, (samples, commands, scenario))| {
            let log_rows = if cfg.record_trajectory {
                scenario.ticks() as usize
            } else {
                0
            };
            Ok(Lane {
                index,
                controller: ControllerNode::sharing(&scenario, &cfg.policy, log_rows, 0, &feedforward)?,
                samples,
                commands,
                dt_ns: (scenario.control.dt_s * 1e9).round() as u64,
                end_tick: scenario.ticks(),
                scenario,
                hop: LatencyHist::new("sampler_to_controller"),
                compute: LatencyHist::new("controller_compute"),
                decision: LatencyHist::new("scheduler_decision"),
                activations: 0,
                deadline_misses: 0,
                events: EventLog::new(0),
                finished: false,
                next_read: 0,
            })
        })
        .collect::<Result<Vec<_>, IpcError>>()?;
    // Samples answered per tick, over every loop (the load's burstiness).
    let mut per_tick = vec![0u32; base.ticks() as usize];
    // Every loop's next read, so that a loop may read where few others do
    // (`--spread`; without it the book only counts).
    let mut book = ReadBook::new();
    // One doorbell per stream for every loop: a wake-up serves the samples
    // of every loop, and its commands are announced with one ring (or one
    // per COALESCE_NS). The plant's command receiver always blocks on it
    // (it never busy-polls), so commands ring even with `--wait busy`.
    let mut samples_in = Wake::of_stream(node, &cfg.run_id, "sample")?;
    let mut commands_out = Doorbell::of_stream(node, &cfg.run_id, "command")?;
    await_readers(&["plant and sampler on command"], || {
        lanes
            .iter()
            .map(|l| l.commands.readers())
            .chain([commands_out.readers()])
            .collect()
    })?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let epoch = EPOCH.load(Ordering::Acquire);
    for lane in lanes.iter_mut() {
        lane.controller.set_epoch(epoch as u32);
        lane.events.start(t0);
        // Every peer's ports exist now (all said READY): connect before t0.
        lane.samples.connect()?;
        lane.commands.connect()?;
    }
    samples_in.connect()?;
    commands_out.connect()?;
    let mut flight = FlightCpu::start();
    let wall = cfg.clock == Clock::Wall;
    let mut news = News::new(n);
    if wall {
        news.start(t0, (base.control.dt_s * 1e9).round() as u64);
    }
    let mut heartbeat = Heartbeat::new();
    let mut unfinished = n;
    while unfinished > 0 && !stopped() {
        if heartbeat.due() {
            let mut sum = Totals::default();
            for l in &lanes {
                sum += totals([None, Some(&l.commands.traffic), None], l.activations);
            }
            say(&FromNode::Heartbeat(HeartbeatLine {
                progress: sum.activations,
                totals: sum,
                plant: None,
            }));
        }
        let heard = match cfg.wait {
            // Drained (by the wait) before the loops are looked at: a sample
            // published after the look rings again, and the next wait
            // returns at once.
            WaitMode::Block => Some(samples_in.timed_wait(WAIT_SLICE)?),
            WaitMode::Busy => {
                std::hint::spin_loop();
                None
            }
        };
        // The loops the sampler's rings named, or whose next read may have
        // come (see `News`).
        let look = news.look(heard);
        for (i, lane) in lanes.iter_mut().enumerate() {
            if !news.includes(look, i) {
                continue;
            }
            while let Some(s) = lane.samples.try_next()? {
                let was_finished = lane.finished;
                lane.on_sample(s, t0, wall, &mut per_tick, &mut commands_out, &mut book)?;
                if lane.finished && !was_finished {
                    unfinished -= 1;
                }
            }
            news.named(i, lane.next_read);
        }
        commands_out.flush()?;
    }
    flight.stop();
    let dir = &cfg.out_dir;
    let mut reports = Vec::with_capacity(n);
    for (i, lane) in lanes.into_iter().enumerate() {
        say(&FromNode::Writing);
        let (report, hists, rows) = lane.report(&rt, epoch);
        rundir::write_samples(&cfg.loops.dir(dir, i), &rows)?;
        reports.push((report, hists));
    }
    let load = TickLoad::of(&per_tick);
    write_loop_reports(cfg, reports, |r| {
        r.flight_cpu_s = flight.seconds();
        r.samples_per_tick = Some(load);
    })?;
    say(&FromNode::Done);
    Ok(())
}
