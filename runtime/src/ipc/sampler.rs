//! The sampler process: reads the sensor registers at the scheduled tick.

use crate::clock::{now_ns, sleep_until};
use crate::control::{say, EventKind, FromNode, Heartbeat as HeartbeatLine};
use crate::latency::LatencyHist;
use crate::messages::{Registers, Sample, Schedule};
use crate::nodes::SamplerNode;
use crate::rt::RtApplied;
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::Duration;

use super::{
    await_readers, await_start, check_layout, percentiles, stopped, take_flag, totals, write_report, Clock, EventLog,
    Heartbeat, Inbox, IpcError, NodeConfig, NodeReport, Outbox, Role, ServiceNames, Svc, WaitError, EPOCH,
    NAN_NEXT_SAMPLE,
};

pub(super) fn run_sampler(
    cfg: &NodeConfig,
    scenario: &Scenario,
    names: &ServiceNames,
    node: &Node<Svc>,
    rt: RtApplied,
) -> Result<(), IpcError> {
    let mut registers = Inbox::<Registers>::open(node, names, "registers", cfg.wait)?;
    let mut schedules = Inbox::<Schedule>::open(node, names, "schedule", cfg.wait)?;
    let mut samples = Outbox::<Sample>::open(node, names, "sample", cfg.wait)?;
    await_readers(&["controller on sample"], || vec![samples.readers()])?;
    say(&FromNode::Ready);
    let t0 = await_start()?;
    let epoch = EPOCH.load(Ordering::Acquire);
    let dt_ns = (scenario.control.dt_s * 1e9).round() as u64;
    let end_tick = scenario.ticks();
    let mut sampler = SamplerNode::with_epoch(epoch as u32);
    let mut hop = LatencyHist::new("controller_to_sampler");
    let mut lateness = LatencyHist::new("sampler_wakeup_lateness");
    let (mut late_wakeups, mut deadline_misses, mut resyncs, mut missed_ticks) = (0u64, 0u64, 0u64, 0u64);
    let mut events = EventLog::new(t0);
    let mut heartbeat = Heartbeat::new();
    // How long to wait for the schedule answering a sample before reading
    // again: a dead or restarted controller is resynchronised by a fresh sample.
    let resync = match cfg.clock {
        Clock::Wall => {
            Duration::from_secs_f64((scenario.graph.failsafe_grace_s * 2.0).max(4.0 * scenario.control.dt_s))
        }
        Clock::Sim => Duration::from_secs(1),
    };
    let patience = Duration::from_secs(30);
    let mut last_regs: Option<Registers> = None;
    'run: while sampler.next_tick() < end_tick && !stopped() {
        if heartbeat.due() {
            say(&FromNode::Heartbeat(HeartbeatLine {
                progress: sampler.next_tick(),
                totals: totals([Some(&samples.traffic), None, None], 0),
                plant: None,
            }));
        }
        let due = sampler.next_tick();
        let scheduled_ns = if cfg.clock == Clock::Wall { t0 + due * dt_ns } else { 0 };
        if cfg.clock == Clock::Wall {
            sleep_until(scheduled_ns);
        }
        // The sensor's data-ready: the registers for the due tick (in sim
        // clock a resync re-reads the registers the plant is waiting on).
        let regs = loop {
            if let Some(r) = registers.latest()? {
                last_regs = Some(r);
            }
            match last_regs {
                Some(r) if sampler.is_ready(&r) => break r,
                _ => {}
            }
            match registers.next(patience)? {
                Some(r) => last_regs = Some(r),
                None if stopped() => break 'run,
                None => return Err(WaitError::NothingFor(patience, "sensor registers").into()),
            }
        };
        check_layout(regs.layout)?;
        let read_ns = if cfg.clock == Clock::Wall { now_ns() } else { 0 };
        if cfg.clock == Clock::Wall {
            lateness.record_between(scheduled_ns, read_ns);
            if read_ns - scheduled_ns > dt_ns / 2 {
                late_wakeups += 1;
            }
            let missed = sampler.ticks_missed(&regs);
            if missed > 0 {
                // Woke too late for the scheduled tick: the sample is of a later one.
                deadline_misses += 1;
                missed_ticks += missed;
            }
        }
        let mut s = sampler.read(&regs, scheduled_ns, read_ns);
        if take_flag(&NAN_NEXT_SAMPLE) {
            s.state[7] = f64::NAN;
            events.note(EventKind::InjectedNanSample);
        }
        samples.send(|m| {
            *m = s;
            m.sent_ns = now_ns();
        })?;
        let wait_until = now_ns() + resync.as_nanos() as u64;
        loop {
            let left = Duration::from_nanos(wait_until.saturating_sub(now_ns()));
            match schedules.next(left)? {
                Some(sc) => {
                    check_layout(sc.layout)?;
                    if sampler.apply_schedule(&sc) {
                        hop.record_between(sc.sent_ns, now_ns());
                        break;
                    }
                }
                None if stopped() => break 'run,
                None => {
                    // No answer: read again now (wall) or re-send this reading (sim).
                    resyncs += 1;
                    events.note(EventKind::ScheduleTimeout);
                    let current_tick = match cfg.clock {
                        Clock::Wall => Some(now_ns().saturating_sub(t0) / dt_ns),
                        Clock::Sim => None,
                    };
                    sampler.on_schedule_timeout(current_tick);
                    break;
                }
            }
        }
    }
    let integrity = BTreeMap::from([("schedule".to_string(), *sampler.schedule_integrity())]);
    let report = NodeReport {
        traffic: BTreeMap::from([
            ("registers".into(), registers.traffic),
            ("schedule".into(), schedules.traffic),
            ("sample".into(), samples.traffic),
        ]),
        latency_ns: percentiles(&[&hop, &lateness]),
        late_wakeups,
        deadline_misses,
        epoch,
        integrity,
        resyncs,
        missed_ticks,
        events: events.into_events(),
        ..NodeReport::new(Role::Sampler, rt)
    };
    write_report(&cfg.out_dir, &report, &[&hop, &lateness])?;
    say(&FromNode::Done);
    Ok(())
}
