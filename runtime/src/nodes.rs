//! The node logic, written once: what the plant, the sampler and the
//! controller do with each message. Drivers (in-process, iceoryx2) only move
//! messages and wait; they never duplicate a decision made here.
//!
//! Integrity rules live here too, so every driver enforces them: a message
//! that is a duplicate, stale, or carries NaN/inf is counted and dropped, and
//! never reaches the actuators.
//!
//! # Example
//!
//! The three nodes driven by hand in lockstep, as the in-process driver
//! (`inproc::simulate`) does: the sampler reads when it is due, the
//! controller answers the sample with a command (for the plant) and a
//! schedule (for the sampler), and the plant steps one tick at a time. In the
//! process graph each `&cmd` / `&sched` / `&sample` below is a zero-copy
//! message instead; the calls are the same.
//!
//! ```
//! use selftrig_runtime::messages::{Command, Schedule};
//! use selftrig_runtime::nodes::{CommandRejection, ControllerNode, PlantNode, SamplerNode};
//! use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
//! use selftrig_runtime::scenario::Scenario;
//!
//! let scenario = Scenario::load("paper-helix").unwrap();
//! let policy = PolicySpec::resolve(&scenario, &PolicyOverrides::default()).unwrap();
//! let ticks = 250; // 0.5 s at 2 ms
//! let mut plant = PlantNode::new(&scenario, ticks);
//! let mut sampler = SamplerNode::new();
//! let mut controller = ControllerNode::new(&scenario, &policy, ticks as usize).unwrap();
//! let (mut cmd, mut sched) = (Command::default(), Schedule::default());
//!
//! while !plant.finished() {
//!     if sampler.due(plant.tick()) {
//!         let sample = sampler.read(&plant.registers(), 0, 0); // sim clock: no timestamps
//!         let out = controller.on_sample(&sample, 0, None, &mut cmd, &mut sched).unwrap();
//!         assert!((1..=scenario.trigger.m_max as u32).contains(&out.m));
//!         plant.receive_command_now(&cmd).outcome.unwrap(); // takes effect at once: no modelled latency
//!         let _ = sampler.apply_schedule(&sched);
//!         assert_eq!(sampler.next_tick(), plant.tick() + u64::from(out.m));
//!     }
//!     plant.step();
//! }
//! let samples = controller.log().rows().len() as u64;
//! assert!(samples < ticks, "self-triggered: fewer samples than ticks ({samples})");
//! assert_eq!(plant.command_integrity().accepted, samples);
//!
//! // A command delivered twice is counted as a duplicate and not applied again.
//! assert_eq!(plant.receive_command_now(&cmd).outcome, Err(CommandRejection::Duplicate));
//! assert_eq!(plant.command_integrity().duplicates, 1);
//! assert_eq!(plant.command_integrity().accepted, samples);
//! ```

use crate::integrity::{SeqVerdict, StreamIntegrity};
use crate::latency::LatencyHist;
use crate::messages::{Command, Registers, Sample, Schedule, LAYOUT_VERSION, MAX_HORIZON};
use crate::policy::PolicySpec;
use crate::record::{Log, SampleRow, TrajectoryRow};
use crate::scenario::Scenario;
use crate::summary::{Sampling, SamplingAccumulator, Tracking, TrackingAccumulator};
use selftrig_controller::{ControlError, IndiController, Trajectory};
use selftrig_plant::{failsafe_forces, quaternion, BodyParams, Forces, Plant};
use selftrig_scheduler::{DecisionInput, TriggerPolicy};
use serde::{Deserialize, Serialize};

/// One stretch during which the actuators ran the failsafe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FailsafeSpan {
    /// Simulated time it engaged, s.
    pub start_s: f64,
    /// None while still engaged at the end of the run.
    pub end_s: Option<f64>,
}

/// What the actuators are doing during a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActuatorMode {
    /// Playing the current command's horizon.
    Horizon,
    /// Past the horizon, within the grace time: holding the last force.
    Hold,
    /// No valid command for longer than the grace time.
    Failsafe,
}

/// Why the plant refused a command: it never reaches the actuators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandRejection {
    #[error("duplicate or out-of-order command")]
    /// Its sequence number is not newer than the last accepted one.
    Duplicate,
    #[error("command carries NaN or infinity, or an invalid horizon")]
    /// NaN or infinity in a force, or a horizon of 0 or more than [`MAX_HORIZON`] ticks.
    NonFinite,
    /// Its whole horizon had passed when it arrived: acting on it would
    /// replay old forces.
    #[error("command arrived after its whole horizon")]
    Stale,
}

/// What the plant did with one received command: the gap before it (so a
/// driver never diffs counters to notice lost commands) and its fate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub struct Receipt {
    /// Commands missing in the sequence just before this one.
    pub missed_before: u64,
    /// Queued to take effect at its arrival, or why it was dropped.
    pub outcome: Result<Accepted, CommandRejection>,
}

/// A command the plant accepted, and when it takes effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Accepted {
    /// Arrival, ns after the start of the sampled tick (the command's delay).
    pub delay_ns: u64,
}

/// What happened to the actuators during one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepEvents {
    /// Commands that took effect during the tick.
    pub commands_applied: u32,
    /// The failsafe took over at the start of the tick.
    pub failsafe_engaged: bool,
    /// A valid command ended a failsafe span during the tick.
    pub failsafe_released: bool,
}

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
    command_latency_ns: u64,
    reference: Trajectory,
    nominal: BodyParams,
    grace_ticks: u64,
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
        Self {
            plant: Plant::new(scenario.plant_config()),
            dt,
            dt_ns: (dt * 1e9).round() as u64,
            tick: 0,
            end_tick,
            command: Command {
                ticks: 0,
                ..Command::default()
            },
            pending: PendingCommands::new(),
            latest_end: 0,
            command_latency_ns: (scenario.graph.command_latency_us * 1e3).round() as u64,
            reference: scenario.trajectory(),
            nominal: scenario.nominal_body(),
            grace_ticks: (scenario.graph.failsafe_grace_s / dt).ceil() as u64,
            rate_damping: scenario.graph.failsafe_rate_damping,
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
        let verdict = if !c.is_valid() {
            self.integrity.non_finite += 1;
            Err(CommandRejection::NonFinite)
        } else if c.end_tick() * self.dt_ns <= arrival_ns.max(self.tick_start_ns()) {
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

/// The sensor driver: reads the registers only at the tick it was told.
#[derive(Debug, Default)]
pub struct SamplerNode {
    next_tick: u64,
    epoch: u32,
    seq: u64,
    integrity: StreamIntegrity,
}

impl SamplerNode {
    /// A sampler due at tick 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// A sampler of generation `epoch` (bumped at each restart).
    pub fn with_epoch(epoch: u32) -> Self {
        Self {
            epoch,
            ..Self::default()
        }
    }

    /// The tick of the next scheduled read.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }

    /// Whether a read is due at `tick`.
    pub fn due(&self, tick: u64) -> bool {
        tick >= self.next_tick
    }

    /// Sequence number of the last sample read.
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Take a schedule if it answers the last sample; returns whether it did.
    pub fn apply_schedule(&mut self, s: &Schedule) -> bool {
        if self.integrity.check(s.epoch, s.seq) == SeqVerdict::Duplicate {
            return false;
        }
        let answers_last = s.sample_seq == self.seq;
        if !answers_last {
            self.integrity.stale += 1;
        }
        self.integrity.consume(s.epoch, s.seq, answers_last);
        if answers_last {
            self.next_tick = s.next_tick;
        }
        answers_last
    }

    /// No schedule came: read again at `tick` (resynchronises a restarted controller).
    pub fn reschedule(&mut self, tick: u64) {
        self.next_tick = tick;
    }

    /// Counters of the schedule stream.
    pub fn schedule_integrity(&self) -> &StreamIntegrity {
        &self.integrity
    }

    /// Turn a register read into a Sample (timestamps in ns, 0 in sim clock).
    pub fn read(&mut self, regs: &Registers, scheduled_ns: u64, read_ns: u64) -> Sample {
        self.seq += 1;
        Sample {
            layout: LAYOUT_VERSION,
            epoch: self.epoch,
            seq: self.seq,
            tick: regs.tick,
            t: regs.t,
            scheduled_ns,
            read_ns,
            sent_ns: 0,
            state: regs.state,
            y_ddot: regs.y_ddot,
            applied: regs.applied,
        }
    }
}

/// Why the controller did not answer a sample.
#[derive(Debug, thiserror::Error)]
pub enum Rejection {
    #[error("duplicate or out-of-order sample")]
    /// Its sequence number is not newer than the last accepted one.
    Duplicate,
    #[error("sample carries NaN or infinity")]
    /// NaN or infinity in the state or the measured acceleration.
    NonFinite,
    #[error("sample is {age_ms:.2} ms old")]
    /// Older than `graph.max_sample_age_s` when the controller saw it (wall clock).
    Stale {
        /// How old, ms.
        age_ms: f64,
    },
    #[error(transparent)]
    /// The controller refused to invert B(x) (or another INDI check).
    Control(#[from] ControlError),
}

/// The controller: INDI plus the self-trigger; wakes on a Sample, answers with
/// a Command and a Schedule.
pub struct ControllerNode {
    indi: IndiController,
    policy: Box<dyn TriggerPolicy>,
    horizon: [Forces; MAX_HORIZON],
    epoch: u32,
    seq: u64,
    max_age_ns: u64,
    integrity: StreamIntegrity,
    control_refusals: u64,
    sampling: SamplingAccumulator,
    log: Log<SampleRow>,
}

/// What one activation decided, for the node's own bookkeeping.
#[derive(Debug, Clone, Copy)]
pub struct ActivationOutcome {
    /// The hold m_k chosen, ticks.
    pub m: u32,
    /// Lyapunov value V(xi_k) at the sample.
    pub v: f64,
    /// Time spent in the trigger policy's decision, ns (0 when not timed).
    pub decision_ns: u64,
}

impl ControllerNode {
    /// The controller of `scenario` under `policy`, with room for `capacity` activation rows.
    pub fn new(scenario: &Scenario, policy: &PolicySpec, capacity: usize) -> Result<Self, crate::NodeError> {
        Self::with_epoch(scenario, policy, capacity, 0)
    }

    /// A controller of generation `epoch` (bumped at each restart).
    pub fn with_epoch(
        scenario: &Scenario,
        policy: &PolicySpec,
        capacity: usize,
        epoch: u32,
    ) -> Result<Self, crate::NodeError> {
        let indi = IndiController::new(scenario.indi_config(), scenario.trajectory())?;
        Ok(Self {
            indi,
            policy: policy.build(scenario)?,
            horizon: [Forces::zeros(); MAX_HORIZON],
            epoch,
            seq: 0,
            max_age_ns: (scenario.graph.max_sample_age_s * 1e9) as u64,
            integrity: StreamIntegrity::default(),
            control_refusals: 0,
            sampling: SamplingAccumulator::new(scenario),
            log: Log::with_capacity(capacity),
        })
    }

    /// Compute the command and schedule answering `s`, written in place
    /// (into loaned shared memory in the iceoryx2 driver). `now_ns` is the
    /// wall time of arrival, 0 in sim clock (no age check). `clock` times the
    /// policy's decision (pass `None` for none).
    pub fn on_sample(
        &mut self,
        s: &Sample,
        now_ns: u64,
        clock: Option<fn() -> u64>,
        cmd: &mut Command,
        sched: &mut Schedule,
    ) -> Result<ActivationOutcome, Rejection> {
        if self.integrity.check(s.epoch, s.seq) == SeqVerdict::Duplicate {
            return Err(Rejection::Duplicate);
        }
        let verdict = self.activate(s, now_ns, clock, cmd, sched);
        match &verdict {
            Err(Rejection::NonFinite) => self.integrity.non_finite += 1,
            Err(Rejection::Stale { .. }) => self.integrity.stale += 1,
            Err(Rejection::Control(_)) => self.control_refusals += 1,
            _ => {}
        }
        self.integrity.consume(s.epoch, s.seq, verdict.is_ok());
        verdict
    }

    fn activate(
        &mut self,
        s: &Sample,
        now_ns: u64,
        clock: Option<fn() -> u64>,
        cmd: &mut Command,
        sched: &mut Schedule,
    ) -> Result<ActivationOutcome, Rejection> {
        if !s.is_finite() {
            return Err(Rejection::NonFinite);
        }
        if now_ns != 0 && s.read_ns != 0 && now_ns.saturating_sub(s.read_ns) > self.max_age_ns {
            return Err(Rejection::Stale {
                age_ms: (now_ns - s.read_ns) as f64 * 1e-6,
            });
        }
        let reading = s.reading();
        let xi = self.indi.tracking_error(&reading);
        let input = DecisionInput {
            t: s.t,
            xi,
            unmodelled_accel: self.indi.unmodelled_accel(&reading),
        };
        let t_decide = clock.map(|c| c()).unwrap_or(0);
        let d = self.policy.decide(&input);
        let decision_ns = clock.map(|c| c().saturating_sub(t_decide)).unwrap_or(0);
        let m = d.m.clamp(1, MAX_HORIZON as u32);
        self.indi.activate(&reading, &xi, m as usize, &mut self.horizon)?;
        self.seq += 1;
        cmd.layout = LAYOUT_VERSION;
        cmd.epoch = self.epoch;
        cmd.seq = self.seq;
        cmd.sample_seq = s.seq;
        cmd.first_tick = s.tick;
        cmd.ticks = m;
        cmd.sample_read_ns = s.read_ns;
        for (dst, src) in cmd.forces.iter_mut().zip(&self.horizon[..m as usize]) {
            *dst = (*src).into();
        }
        *sched = Schedule {
            layout: LAYOUT_VERSION,
            epoch: self.epoch,
            seq: self.seq,
            sample_seq: s.seq,
            next_tick: s.tick + m as u64,
            sample_read_ns: s.read_ns,
            sent_ns: 0,
        };
        self.sampling.add(s.t, m);
        self.log.push(SampleRow {
            k: self.seq - 1,
            tick: s.tick,
            t: s.t,
            m,
            v: d.v,
            margin: d.margin,
        });
        Ok(ActivationOutcome { m, v: d.v, decision_ns })
    }

    /// The activation rows so far.
    pub fn log(&self) -> &Log<SampleRow> {
        &self.log
    }

    /// The activation rows, taken out at the end.
    pub fn into_log(self) -> Log<SampleRow> {
        self.log
    }

    /// Sampling statistics of every activation so far (also when the log keeps no rows).
    pub fn sampling(&self, scenario: &Scenario) -> Sampling {
        self.sampling.finish(scenario)
    }

    /// The trigger policy's name (`self-triggered`, `periodic`, ...).
    pub fn policy_name(&self) -> &'static str {
        self.policy.name()
    }

    /// Counters of the sample stream.
    pub fn sample_integrity(&self) -> &StreamIntegrity {
        &self.integrity
    }

    /// Samples the INDI law refused (near-singular attitude and the like).
    pub fn control_refusals(&self) -> u64 {
        self.control_refusals
    }
}
