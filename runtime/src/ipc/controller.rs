//! The controller process: answers each sample with a command and a schedule.

use crate::clock::now_ns;
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine};
use crate::latency::LatencyHist;
use crate::messages::{Command, Sample, Schedule};
use crate::nodes::{ControllerNode, Rejection};
use crate::rt::RtApplied;
use crate::rundir;
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::Duration;

use super::{
    await_readers, await_start, check_layout, percentiles, serve_injected_stall, stopped, take_flag, totals,
    write_report, Clock, EventLog, Heartbeat, Inbox, IpcError, NodeConfig, NodeReport, Outbox, Role, ServiceNames, Svc,
    WaitMode, DROP_NEXT_COMMAND, EPOCH,
};

pub(super) fn run_controller(
    cfg: &NodeConfig,
    scenario: &Scenario,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<(), IpcError> {
    let mut samples = Inbox::<Sample>::open(node, names, "sample", cfg.wait)?;
    // The plant's command receiver always blocks on the event (it never
    // busy-polls), so commands are notified even with `--wait busy`.
    let mut commands = Outbox::<Command>::open(node, names, "command", WaitMode::Block)?;
    let mut schedules = Outbox::<Schedule>::open(node, names, "schedule", cfg.wait)?;
    await_readers(&["plant on command", "sampler on schedule"], || {
        vec![commands.readers(), schedules.readers()]
    })?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let epoch = EPOCH.load(Ordering::Acquire);
    let log_rows = if cfg.record_trajectory {
        scenario.ticks() as usize
    } else {
        0
    };
    let mut controller = ControllerNode::with_epoch(scenario, &cfg.policy, log_rows, epoch as u32)?;
    let mut hop = LatencyHist::new("sampler_to_controller");
    let mut compute = LatencyHist::new("controller_compute");
    let mut decision = LatencyHist::new("scheduler_decision");
    let mut sched = Schedule::default();
    let mut activations = 0u64;
    let mut events = EventLog::new(t0);
    let mut heartbeat = Heartbeat::new();
    let end_tick = scenario.ticks();
    let wall = cfg.clock == Clock::Wall;
    let dt_ns = (scenario.control.dt_s * 1e9).round() as u64;
    let mut deadline_misses = 0u64;
    while !stopped() {
        if heartbeat.due() {
            say(&FromNode::Heartbeat(HeartbeatLine {
                progress: activations,
                totals: totals([None, Some(&commands.traffic), Some(&schedules.traffic)], activations),
                plant: None,
            }));
        }
        let Some(s) = samples.next(Duration::from_millis(100))? else {
            continue;
        };
        if serve_injected_stall() {
            events.note(EventKind::InjectedStall);
        }
        let t_in = now_ns();
        check_layout(s.layout)?;
        hop.record_between(s.sent_ns, t_in);
        let drop_command = take_flag(&DROP_NEXT_COMMAND);
        let outcome = if drop_command {
            // Fault injection: compute as usual but do not publish the command.
            let mut scratch = Command::default();
            controller.on_sample(&s, if wall { t_in } else { 0 }, Some(now_ns), &mut scratch, &mut sched)
        } else {
            commands.try_send(|c| {
                let o = controller.on_sample(&s, if wall { t_in } else { 0 }, Some(now_ns), c, &mut sched)?;
                c.sent_ns = now_ns();
                Ok::<_, Rejection>(o)
            })?
        };
        match outcome {
            Ok(o) => {
                if drop_command {
                    events.note(EventKind::InjectedCommandDrop);
                }
                decision.record(o.decision_ns.max(1));
            }
            Err(Rejection::Duplicate) => {
                events.note(EventKind::DuplicateSample);
                continue;
            }
            Err(Rejection::NonFinite) => {
                events.note(EventKind::NonFiniteSample);
                continue;
            }
            Err(Rejection::Stale { .. }) => {
                // Too old to act on: its answer will never be in time.
                events.note(EventKind::StaleSample);
                if wall {
                    deadline_misses += 1;
                    events.note(EventKind::ControllerDeadlineMiss);
                }
                continue;
            }
            Err(Rejection::Control(e)) => {
                // A running vehicle must not stop: skip the sample (no
                // command; the plant holds, then the failsafe), count it.
                // An in-process run aborts here instead (inproc.rs).
                events.note(EventKind::ControlRefused);
                eprintln!("warning: controller refused the sample at t = {:.3} s: {e}", s.t);
                continue;
            }
        }
        schedules.send(|m| {
            *m = sched;
            m.sent_ns = now_ns();
        })?;
        let done = now_ns();
        compute.record_between(t_in, done);
        activations += 1;
        // The controller's deadline: the command must be out before the
        // tick of its sample ends (from then on the plant holds old forces).
        if wall && done > t0 + (s.tick + 1) * dt_ns {
            deadline_misses += 1;
            events.note(EventKind::ControllerDeadlineMiss);
        }
        if sched.next_tick >= end_tick {
            break;
        }
    }
    let dir = &cfg.out_dir;
    rundir::write_samples(dir, controller.log().rows())?;
    let hists = [&hop, &compute, &decision];
    let report = NodeReport {
        traffic: BTreeMap::from([
            ("sample".into(), samples.traffic),
            ("command".into(), commands.traffic),
            ("schedule".into(), schedules.traffic),
        ]),
        latency_ns: percentiles(&hists),
        activations,
        deadline_misses,
        sampling: Some(controller.sampling(scenario)),
        epoch,
        integrity: BTreeMap::from([("sample".to_string(), *controller.sample_integrity())]),
        control_refusals: controller.control_refusals(),
        events: events.into_events(),
        ..NodeReport::new(Role::Controller, rt)
    };
    write_report(dir, &report, &hists)?;
    say(&FromNode::Done);
    Ok(())
}
