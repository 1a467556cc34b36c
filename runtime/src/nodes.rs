//! The node logic, written once: what the plant, the sampler and the
//! controller do with each message. Drivers (in-process, iceoryx2) only move
//! messages and wait; they never duplicate a decision made here.

use crate::messages::{Command, Registers, Sample, Schedule, LAYOUT_VERSION, MAX_HORIZON};
use crate::policy::PolicySpec;
use crate::record::{Log, SampleRow, TrajectoryRow};
use crate::scenario::Scenario;
use selftrig_controller::{ControlError, IndiController, Trajectory};
use selftrig_plant::{quaternion, Forces, Plant};
use selftrig_scheduler::{DecisionInput, TriggerPolicy};

/// The physical world and the actuator driver: integrates the dynamics and
/// plays out, tick by tick, the force schedule it last received.
pub struct PlantNode {
    plant: Plant,
    dt: f64,
    tick: u64,
    end_tick: u64,
    command: Command,
    reference: Trajectory,
    log: Log<TrajectoryRow>,
}

impl PlantNode {
    pub fn new(scenario: &Scenario, end_tick: u64) -> Self {
        Self {
            plant: Plant::new(scenario.plant_config()),
            dt: scenario.control.dt_s,
            tick: 0,
            end_tick,
            command: Command {
                ticks: 0,
                ..Command::default()
            },
            reference: scenario.trajectory(),
            log: Log::with_capacity(end_tick as usize),
        }
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn finished(&self) -> bool {
        self.tick >= self.end_tick
    }

    /// The sensor registers at the current tick.
    pub fn registers(&self) -> Registers {
        Registers::from_reading(self.tick, &self.plant.sensor())
    }

    /// Install a new force schedule. Rows already logged for its sampled tick
    /// are marked (in wall clock the command can arrive after that tick).
    pub fn apply_command(&mut self, c: &Command) {
        self.command = *c;
        if let Some(row) = self.log.rows_mut().get_mut(c.first_tick as usize) {
            row.sampled = true;
        }
    }

    /// First tick the current command does not cover: in lockstep, the tick
    /// of the next scheduled sample.
    pub fn horizon_end(&self) -> u64 {
        self.command.end_tick()
    }

    /// The force the actuators apply during the current tick.
    pub fn current_force(&self) -> Forces {
        self.command.force_at(self.tick).unwrap_or_else(Forces::zeros)
    }

    /// Log the current tick, then integrate it with its force.
    pub fn step(&mut self) {
        let f = self.current_force();
        let x = *self.plant.state();
        let t = self.tick as f64 * self.dt;
        let r = self.reference.eval(t);
        let ref_p = [r.y[3], r.y[4], r.y[5]];
        let dp = x.p - nalgebra::Vector3::from(ref_p);
        self.log.push(TrajectoryRow {
            t,
            state: x.to_array(),
            force: f.into(),
            ref_p,
            ref_q: r.q.into(),
            pos_err: dp.norm(),
            att_err: quaternion::angle_between(&r.q, &x.q),
            sampled: self.command.ticks > 0 && self.command.first_tick == self.tick,
        });
        self.plant.advance(&f, self.dt);
        self.tick += 1;
    }

    pub fn log(&self) -> &Log<TrajectoryRow> {
        &self.log
    }
}

/// The sensor driver: reads the registers only at the tick it was told.
#[derive(Debug, Default)]
pub struct SamplerNode {
    next_tick: u64,
    seq: u64,
}

impl SamplerNode {
    pub fn new() -> Self {
        Self::default()
    }

    /// The tick of the next scheduled read.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }

    pub fn due(&self, tick: u64) -> bool {
        tick >= self.next_tick
    }

    pub fn apply_schedule(&mut self, s: &Schedule) {
        self.next_tick = s.next_tick;
    }

    /// Turn a register read into a Sample (timestamps in ns, 0 in sim clock).
    pub fn read(&mut self, regs: &Registers, scheduled_ns: u64, read_ns: u64) -> Sample {
        self.seq += 1;
        Sample {
            layout: LAYOUT_VERSION,
            _pad: 0,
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

/// The controller: INDI plus the self-trigger; wakes on a Sample, answers with
/// a Command and a Schedule.
pub struct ControllerNode {
    indi: IndiController,
    policy: Box<dyn TriggerPolicy>,
    horizon: [Forces; MAX_HORIZON],
    seq: u64,
    log: Log<SampleRow>,
}

/// What one activation decided, for the node's own bookkeeping.
#[derive(Debug, Clone, Copy)]
pub struct ActivationOutcome {
    pub m: u32,
    pub v: f64,
}

impl ControllerNode {
    pub fn new(scenario: &Scenario, policy: &PolicySpec, capacity: usize) -> Result<Self, crate::NodeError> {
        let indi = IndiController::new(scenario.indi_config(), scenario.trajectory())?;
        Ok(Self {
            indi,
            policy: policy.build(scenario)?,
            horizon: [Forces::zeros(); MAX_HORIZON],
            seq: 0,
            log: Log::with_capacity(capacity),
        })
    }

    /// Compute the command and schedule answering `s`, written in place
    /// (into loaned shared memory in the iceoryx2 driver).
    pub fn on_sample(
        &mut self,
        s: &Sample,
        cmd: &mut Command,
        sched: &mut Schedule,
    ) -> Result<ActivationOutcome, ControlError> {
        let reading = s.reading();
        let xi = self.indi.tracking_error(&reading);
        let input = DecisionInput {
            t: s.t,
            xi,
            unmodelled_accel: self.indi.unmodelled_accel(&reading),
        };
        let d = self.policy.decide(&input);
        let m = d.m.clamp(1, MAX_HORIZON as u32);
        self.indi.activate(&reading, &xi, m as usize, &mut self.horizon)?;
        self.seq += 1;
        cmd.layout = LAYOUT_VERSION;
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
            _pad: 0,
            seq: self.seq,
            sample_seq: s.seq,
            next_tick: s.tick + m as u64,
            sample_read_ns: s.read_ns,
            sent_ns: 0,
        };
        self.log.push(SampleRow {
            k: self.seq - 1,
            tick: s.tick,
            t: s.t,
            m,
            v: d.v,
            margin: d.margin,
        });
        Ok(ActivationOutcome { m, v: d.v })
    }

    pub fn log(&self) -> &Log<SampleRow> {
        &self.log
    }

    pub fn policy_name(&self) -> &'static str {
        self.policy.name()
    }
}
