//! The controller process: answers each loop's samples with one command (the
//! hold's forces for the plant, the next read for the sampler), all loops
//! served by one thread woken by one `WaitSet`.

use crate::clock::now_ns;
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine, Totals};
use crate::latency::LatencyHist;
use crate::messages::{Command, Sample};
use crate::nodes::{ControllerNode, Rejection};
use crate::rt::RtApplied;
use crate::rundir;
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;

use super::multiplex::{attach_loops, waitset};
use super::{
    await_readers, await_start, check_layout, percentiles, serve_injected_stall, stopped, take_flag, totals,
    write_loop_reports, Clock, EventLog, FlightCpu, Heartbeat, IpcError, NodeConfig, NodeReport, Outbox, Role,
    ServiceNames, Subscription, Svc, TickLoad, WaitMode, DROP_NEXT_COMMAND, EPOCH, WAIT_SLICE,
};

/// One control loop: its ports, its control law and what it measured.
struct Lane {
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
}

impl Lane {
    /// Answer one sample with one command, written in place in shared
    /// memory; a refused sample (but a duplicate) with a command that
    /// carries only the next read.
    fn on_sample(&mut self, s: Sample, t0: u64, wall: bool, per_tick: &mut [u32]) -> Result<(), IpcError> {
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
            let o = controller.on_sample(&s, arrival, Some(now_ns), &mut scratch);
            next_tick = scratch.next_tick;
            o
        } else {
            // A duplicate is not answered (nothing waits for it): nothing sent.
            self.commands
                .try_send(|c| {
                    let o = controller.on_sample(&s, arrival, Some(now_ns), c);
                    if o.as_ref().is_err_and(|r| !r.answered()) {
                        return Err(o);
                    }
                    c.sent_ns = now_ns();
                    next_tick = c.next_tick;
                    Ok(o)
                })?
                .unwrap_or_else(|o| o)
        };
        // (a duplicate leaves next_tick 0: it answers nothing)
        if next_tick >= self.end_tick {
            self.finished = true;
        }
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
    let mut wakes = Vec::with_capacity(n);
    for i in 0..n {
        let names = ServiceNames::of_loop(&cfg.run_id, &cfg.loops, i);
        let (samples, wake) = super::Inbox::<Sample>::open(node, &names, "sample", cfg.wait)?.split();
        // The plant's command receiver always blocks on the event (it never
        // busy-polls), so commands are notified even with `--wait busy`.
        // (the sampler reads its next read off the same message)
        let commands = Outbox::<Command>::open(node, &names, "command", WaitMode::Block)?;
        wakes.push(wake);
        lanes.push((samples, commands, cfg.loops.scenario_of(&base, i)));
    }
    await_readers(&["plant and sampler on command"], || {
        lanes.iter().map(|(_, c, _)| c.readers()).collect()
    })?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let mut flight = FlightCpu::start();
    // Samples answered per tick, over every loop (the load's burstiness).
    let mut per_tick = vec![0u32; base.ticks() as usize];
    let epoch = EPOCH.load(Ordering::Acquire);
    let mut lanes = lanes
        .into_iter()
        .map(|(samples, commands, scenario)| {
            let log_rows = if cfg.record_trajectory {
                scenario.ticks() as usize
            } else {
                0
            };
            Ok(Lane {
                controller: ControllerNode::with_epoch(&scenario, &cfg.policy, log_rows, epoch as u32)?,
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
                events: EventLog::new(t0),
                finished: false,
            })
        })
        .collect::<Result<Vec<_>, IpcError>>()?;
    let ws = waitset()?;
    let (_guards, index) = attach_loops(&ws, &wakes, "a sample listener")?;
    let wall = cfg.clock == Clock::Wall;
    let mut heartbeat = Heartbeat::new();
    let mut ready = Vec::with_capacity(n);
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
        match cfg.wait {
            WaitMode::Block => {
                index.wait(&ws, WAIT_SLICE, &[], &mut ready)?;
                for &i in &ready {
                    wakes[i].drain()?;
                }
            }
            WaitMode::Busy => {
                ready.clear();
                ready.extend(0..n);
                std::hint::spin_loop();
            }
        }
        for &i in &ready {
            let lane = &mut lanes[i];
            while let Some(s) = lane.samples.try_next()? {
                let was_finished = lane.finished;
                lane.on_sample(s, t0, wall, &mut per_tick)?;
                if lane.finished && !was_finished {
                    unfinished -= 1;
                }
            }
        }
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
