//! [`PlantNode`]: the physical world and the actuator driver, with the
//! fixed-capacity ring of commands received but not yet in effect.

use super::{Accepted, ActuatorMode, CommandRejection, FailsafeSpan, Receipt, StepEvents};
use crate::integrity::{SeqVerdict, StreamIntegrity};
use crate::latency::LatencyHist;
use crate::messages::{Command, Registers};
use crate::record::{Log, TrajectoryRow};
use crate::scenario::{LateCommands, Scenario};
use crate::summary::{Tracking, TrackingAccumulator};
use selftrig_controller::Trajectory;
use selftrig_plant::{failsafe_forces, quaternion, BodyParams, Forces, Plant};

/// Commands received but not yet in effect, in arrival order (fixed
/// capacity: receiving never allocates).
struct PendingCommands {
    slots: Box<[(Command, u64); PENDING_CAPACITY]>,
    head: usize,
    len: usize,
}

/// Room for every command in flight: a modelled latency of up to
/// `MAX_COMMAND_LATENCY_US` at one command per 2 ms tick.
const PENDING_CAPACITY: usize = 64;

impl PendingCommands {
    fn new() -> Self {
        let empty = Command {
            ticks: 0,
            ..Command::default()
        };
        Self {
            slots: Box::new([(empty, 0); PENDING_CAPACITY]),
            head: 0,
            len: 0,
        }
    }

    fn front_at(&self) -> Option<u64> {
        (self.len > 0).then(|| self.slots[self.head].1)
    }

    fn back_at(&self) -> Option<u64> {
        (self.len > 0).then(|| self.slots[(self.head + self.len - 1) % PENDING_CAPACITY].1)
    }

    fn is_full(&self) -> bool {
        self.len == PENDING_CAPACITY
    }

    fn push(&mut self, c: &Command, at_ns: u64) {
        debug_assert!(!self.is_full());
        let slot = &mut self.slots[(self.head + self.len) % PENDING_CAPACITY];
        slot.0.copy_valid_from(c);
        slot.1 = at_ns;
        self.len += 1;
    }

    /// The oldest pending command, removed.
    fn pop(&mut self) -> Option<&(Command, u64)> {
        if self.len == 0 {
            return None;
        }
        let i = self.head;
        self.head = (self.head + 1) % PENDING_CAPACITY;
        self.len -= 1;
        Some(&self.slots[i])
    }
}

/// The physical world and the actuator driver: integrates the dynamics and
/// plays out, tick by tick, the force schedule it last received.
///
/// A command takes effect at the instant it arrives
/// ([`PlantNode::receive_command`]): the tick it arrives in is integrated
/// with the old force up to that instant and the new one after it, so
/// command latency costs what it would cost a real vehicle. In lockstep the
/// arrival is the sampled tick plus the scenario's modelled
/// `graph.command_latency_us` (0: at once); in real time it is the measured
/// arrival.
///
/// Failsafe: when the horizon has run out and no new valid command arrived
/// within `graph.failsafe_grace_s`, the actuators switch to
/// [`failsafe_forces`] (nominal weight carried at the current attitude, body
/// rates damped) until the next valid command.
pub struct PlantNode {
    plant: Plant,
    dt: f64,
    dt_ns: u64,
    tick: u64,
    end_tick: u64,
    command: Command,
    pending: PendingCommands,
    /// End of the newest accepted command's horizon (pending or in effect).
    latest_end: u64,
    /// The sampler's next read, as the newest command said.
    next_read: u64,
    command_latency_ns: u64,
    reference: Trajectory,
    nominal: BodyParams,
    grace_ticks: u64,
    /// Ticks after its horizon a late command is still taken
    /// (`graph.late_commands`: 0 refuses it, the grace holds its last force).
    late_grace_ticks: u64,
    rate_damping: f64,
    failsafe: Log<FailsafeSpan>,
    integrity: StreamIntegrity,
    apply_delay: LatencyHist,
    applied_after_tick: u64,
    tracking: TrackingAccumulator,
    /// Worst errors since the last `take_interval_max` (for soak checks).
    interval_max: (f64, f64),
    log: Log<TrajectoryRow>,
}

impl PlantNode {
    /// The plant of `scenario`, running to `end_tick`, logging every tick.
    pub fn new(scenario: &Scenario, end_tick: u64) -> Self {
        Self::with_log_capacity(scenario, end_tick, end_tick as usize)
    }

    /// As `new`, keeping at most `log_rows` trajectory rows (a soak keeps none).
    pub fn with_log_capacity(scenario: &Scenario, end_tick: u64, log_rows: usize) -> Self {
        let dt = scenario.control.dt_s;
        let plant = Plant::new(scenario.plant_config());
        let nominal = scenario.nominal_body();
        let rate_damping = scenario.graph.failsafe_rate_damping;
        let first_read = scenario.first_read_tick();
        let mut command = Command {
            ticks: 0,
            ..Command::default()
        };
        if first_read > 0 {
            // Flying before its first read: the hold of the force that
            // hovers it where it starts (until the grace ends).
            command.ticks = 1;
            command.forces[0] = failsafe_forces(plant.state(), &nominal, rate_damping).into();
        }
        Self {
            plant,
            dt,
            dt_ns: (dt * 1e9).round() as u64,
            tick: 0,
            end_tick,
            command,
            pending: PendingCommands::new(),
            latest_end: 0,
            next_read: first_read,
            command_latency_ns: (scenario.graph.command_latency_us * 1e3).round() as u64,
            reference: scenario.trajectory(),
            nominal,
            grace_ticks: (scenario.graph.failsafe_grace_s / dt).ceil() as u64,
            late_grace_ticks: match scenario.graph.late_commands {
                LateCommands::Refuse => 0,
                LateCommands::Hold => (scenario.graph.failsafe_grace_s / dt).ceil() as u64,
            },
            rate_damping,
            failsafe: Log::with_capacity(4096),
            integrity: StreamIntegrity::default(),
            apply_delay: LatencyHist::new("command_apply_delay"),
            applied_after_tick: 0,
            tracking: TrackingAccumulator::new(scenario),
            interval_max: (0.0, 0.0),
            log: Log::with_capacity(log_rows),
        }
    }

    /// The tick it integrates next.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// It has integrated `end_tick` ticks.
    pub fn finished(&self) -> bool {
        self.tick >= self.end_tick
    }

    /// Start of the current tick, ns of plant time.
    pub fn tick_start_ns(&self) -> u64 {
        self.tick * self.dt_ns
    }

    /// The sensor registers at the current tick.
    pub fn registers(&self) -> Registers {
        Registers::from_reading(self.tick, &self.plant.sensor())
    }

    /// Receive a command in lockstep: it arrives the scenario's modelled
    /// command latency after the start of the current tick.
    pub fn receive_command_now(&mut self, c: &Command) -> Receipt {
        self.receive_command(c, self.tick_start_ns() + self.command_latency_ns)
    }

    /// Receive a command that arrived at `arrival_ns` of plant time (ns
    /// since the run's start). A valid, fresh command is queued and takes
    /// effect at its arrival instant during [`PlantNode::step`]; anything
    /// else is counted under integrity and dropped.
    pub fn receive_command(&mut self, c: &Command, arrival_ns: u64) -> Receipt {
        let missed_before = match self.integrity.check(c.epoch, c.seq) {
            SeqVerdict::Duplicate => {
                return Receipt {
                    missed_before: 0,
                    outcome: Err(CommandRejection::Duplicate),
                }
            }
            SeqVerdict::Fresh { missed } => missed,
        };
        self.next_read = c.next_tick;
        let verdict = if c.is_read_only() {
            self.integrity.read_only += 1;
            Err(CommandRejection::NoForces)
        } else if !c.is_valid() {
            self.integrity.non_finite += 1;
            Err(CommandRejection::NonFinite)
        } else if (c.end_tick() + self.late_grace_ticks) * self.dt_ns <= arrival_ns.max(self.tick_start_ns()) {
            self.integrity.stale += 1;
            Err(CommandRejection::Stale)
        } else {
            Ok(())
        };
        self.integrity.consume(c.epoch, c.seq, verdict.is_ok());
        if let Err(why) = verdict {
            return Receipt {
                missed_before,
                outcome: Err(why),
            };
        }
        // Arrivals are in order; one stamped earlier than the last queued
        // (clock granularity) takes effect with it.
        let at_ns = arrival_ns.max(self.pending.back_at().unwrap_or(0));
        if self.pending.is_full() {
            // Cannot happen within the validated latency bound; never block
            // or drop a valid command: the oldest takes effect now.
            self.install_next(&mut StepEvents::default());
        }
        self.pending.push(c, at_ns);
        self.latest_end = self.latest_end.max(c.end_tick());
        Receipt {
            missed_before,
            outcome: Ok(Accepted {
                delay_ns: at_ns.saturating_sub(c.first_tick * self.dt_ns),
            }),
        }
    }

    /// Put the oldest pending command in effect.
    fn install_next(&mut self, events: &mut StepEvents) {
        let was_failsafe = self.mode() == ActuatorMode::Failsafe;
        let Some((c, at_ns)) = self.pending.pop() else { return };
        let delay = at_ns.saturating_sub(c.first_tick * self.dt_ns);
        self.command.copy_valid_from(c);
        self.apply_delay.record(delay.max(1));
        if delay >= self.dt_ns {
            self.applied_after_tick += 1;
        }
        if let Some(row) = self.log.rows_mut().get_mut(self.command.first_tick as usize) {
            row.sampled = true;
        }
        events.commands_applied += 1;
        if was_failsafe {
            events.failsafe_released = true;
        }
        self.release_failsafe();
    }

    /// Close an open failsafe span: a valid command is back.
    fn release_failsafe(&mut self) {
        let t = self.time();
        if let Some(span) = self.failsafe.rows_mut().last_mut() {
            if span.end_s.is_none() {
                span.end_s = Some(t);
            }
        }
    }

    fn time(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    /// First tick the newest accepted command does not cover: in lockstep,
    /// the tick of the next scheduled sample.
    pub fn horizon_end(&self) -> u64 {
        self.latest_end
    }

    /// The tick the sampler reads next, as the newest command (with forces
    /// or without) said: in lockstep, when to expose the registers.
    pub fn next_read(&self) -> u64 {
        self.next_read
    }

    /// What the actuators do during the current tick.
    pub fn mode(&self) -> ActuatorMode {
        let end = self.command.end_tick();
        if self.command.ticks > 0 && self.tick < end {
            ActuatorMode::Horizon
        } else if self.tick < end + self.grace_ticks {
            ActuatorMode::Hold
        } else {
            ActuatorMode::Failsafe
        }
    }

    /// The force the actuators apply now, in the current tick.
    pub fn current_force(&self) -> Forces {
        match self.mode() {
            ActuatorMode::Horizon | ActuatorMode::Hold => {
                self.command.force_at(self.tick).unwrap_or_else(Forces::zeros)
            }
            ActuatorMode::Failsafe => failsafe_forces(self.plant.state(), &self.nominal, self.rate_damping),
        }
    }

    /// Log the current tick, then integrate it: commands that arrived by its
    /// start apply from the start, later ones from their arrival instants.
    pub fn step(&mut self) -> StepEvents {
        let mut events = StepEvents::default();
        let start_ns = self.tick_start_ns();
        let end_ns = start_ns + self.dt_ns;
        while self.pending.front_at().is_some_and(|at| at <= start_ns) {
            self.install_next(&mut events);
        }
        let mode = self.mode();
        if mode == ActuatorMode::Failsafe && self.failsafe.rows().last().is_none_or(|s| s.end_s.is_some()) {
            self.failsafe.push(FailsafeSpan {
                start_s: self.time(),
                end_s: None,
            });
            events.failsafe_engaged = true;
        }
        let f = self.current_force();
        let x = *self.plant.state();
        let t = self.time();
        let r = self.reference.eval(t);
        let ref_p = [r.y[3], r.y[4], r.y[5]];
        let dp = x.p - nalgebra::Vector3::from(ref_p);
        let (pos_err, att_err) = (dp.norm(), quaternion::angle_between(&r.q, &x.q));
        self.tracking.add(t, pos_err, att_err);
        self.interval_max = (self.interval_max.0.max(pos_err), self.interval_max.1.max(att_err));
        self.log.push(TrajectoryRow {
            t,
            state: x.to_array(),
            force: f.into(),
            ref_p,
            ref_q: r.q.into(),
            pos_err,
            att_err,
            sampled: self.command.ticks > 0 && self.command.first_tick == self.tick,
        });
        // Commands arriving within the tick switch the force at their instant.
        let mut segments = [(t, f); SEGMENTS_PER_TICK];
        let mut n = 1;
        while let Some(at_ns) = self.pending.front_at().filter(|&at| at < end_ns) {
            self.install_next(&mut events);
            let segment = (t + (at_ns - start_ns) as f64 * 1e-9, self.current_force());
            // More arrivals in one tick than segments: the later ones share the last.
            n = (n + 1).min(SEGMENTS_PER_TICK);
            segments[n - 1] = segment;
        }
        self.plant.advance_piecewise(&segments[..n], self.dt);
        self.tick += 1;
        events
    }

    /// The trajectory rows so far.
    pub fn log(&self) -> &Log<TrajectoryRow> {
        &self.log
    }

    /// The trajectory rows, taken out at the end.
    pub fn into_log(self) -> Log<TrajectoryRow> {
        self.log
    }

    /// Failsafe engagements so far.
    pub fn failsafe_spans(&self) -> &[FailsafeSpan] {
        self.failsafe.rows()
    }

    /// Counters of the command stream (rejections included).
    pub fn command_integrity(&self) -> &StreamIntegrity {
        &self.integrity
    }

    /// Delay of each applied command: its arrival after the start of its
    /// sampled tick (the model's in lockstep, the measured one in real time).
    pub fn apply_delay(&self) -> &LatencyHist {
        &self.apply_delay
    }

    /// Commands that took effect only after their sampled tick had ended.
    pub fn applied_after_tick(&self) -> u64 {
        self.applied_after_tick
    }

    /// Tracking statistics of every tick stepped so far.
    pub fn tracking(&self) -> Tracking {
        self.tracking.finish()
    }

    /// Worst position and attitude error since the previous call.
    pub fn take_interval_max(&mut self) -> (f64, f64) {
        std::mem::replace(&mut self.interval_max, (0.0, 0.0))
    }
}

/// Force switches one tick can hold (arrivals beyond it share the last).
const SEGMENTS_PER_TICK: usize = 8;
