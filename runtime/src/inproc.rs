//! The in-process driver: the three nodes called in lockstep in one thread.
//! It is the reference the multi-process sim clock must match bit for bit.

use crate::messages::Command;
use crate::nodes::{ControllerNode, PlantNode, SamplerNode, StepEvents};
use crate::policy::PolicySpec;
use crate::record::{SampleRow, TrajectoryRow};
use crate::replay::DelayDraws;
use crate::scenario::Scenario;
use crate::summary::Summary;
use crate::NodeError;

/// Everything a finished run produced.
pub struct RunOutput {
    /// One row per tick.
    pub trajectory: Vec<TrajectoryRow>,
    /// One row per controller activation.
    pub samples: Vec<SampleRow>,
    /// The run's summary (tracking windows, sampling, integrity).
    pub summary: Summary,
}

/// The three nodes called in lockstep: the one lockstep loop, used by
/// [`simulate`], the benchmarks and the allocation test.
pub struct Lockstep {
    plant: PlantNode,
    sampler: SamplerNode,
    controller: ControllerNode,
    cmd: Command,
    /// Every sample and command goes through the link's wire codec and
    /// back ([`Lockstep::through_the_wire`]).
    wire: bool,
    /// Each command's delay drawn from a recorded run's
    /// ([`Lockstep::with_recorded_delays`]); none: the scenario's modelled latency.
    delays: Option<DelayDraws>,
}

impl Lockstep {
    /// Send every sample and command through the link's compact codec
    /// (f32 states, fixed-point forces) and back, as a `--link` run would:
    /// the codec's effect on tracking, alone.
    pub fn through_the_wire(mut self) -> Self {
        self.wire = true;
        self
    }

    /// Delay each command by a draw from a recorded run's delays (after the
    /// start of its sampled tick) instead of the scenario's fixed
    /// `graph.command_latency_us`: the same machine's latencies, in lockstep.
    pub fn with_recorded_delays(mut self, draws: DelayDraws) -> Self {
        self.delays = Some(draws);
        self
    }

    /// The nodes of `scenario` under `policy`, keeping at most `log_rows`
    /// trajectory rows and activations (preallocated: stepping never allocates).
    pub fn new(scenario: &Scenario, policy: &PolicySpec, log_rows: usize) -> Result<Self, NodeError> {
        Ok(Self {
            plant: PlantNode::with_log_capacity(scenario, scenario.ticks(), log_rows),
            sampler: SamplerNode::first_due_at(scenario.first_read_tick()),
            controller: ControllerNode::new(scenario, policy, log_rows)?,
            cmd: Command::default(),
            wire: false,
            delays: None,
        })
    }

    /// Decide with `policy` instead of the one the spec builds.
    pub fn with_policy(mut self, policy: Box<dyn selftrig_scheduler::TriggerPolicy>) -> Self {
        self.controller = self.controller.with_policy(policy);
        self
    }

    /// The plant has integrated its last tick.
    pub fn finished(&self) -> bool {
        self.plant.finished()
    }

    /// One tick: sample and answer if a sample is due, then integrate the tick.
    pub fn tick(&mut self) -> Result<StepEvents, NodeError> {
        if self.sampler.due(self.plant.tick()) {
            let mut sample = self.sampler.read(&self.plant.registers(), 0, 0);
            if self.wire {
                sample = crate::link::wire::round_trip_sample(&sample);
            }
            // An offline run stops at a refused sample (near-singular B(x)):
            // the scenario is outside the controller's domain, and the run
            // says where. The graph instead skips it, as a flying vehicle
            // must (ipc/controller.rs), and the failsafe covers.
            self.controller
                .on_sample(&sample, 0, None, &mut self.cmd)
                .map_err(|e| NodeError::Control { t: sample.t, source: e })?;
            if self.wire {
                crate::link::wire::round_trip_command(&mut self.cmd);
            }
            // A fresh, valid command from our own controller: a rejection
            // here is counted under integrity like any other.
            let _ = match &mut self.delays {
                Some(d) => {
                    let at = self.plant.tick_start_ns() + d.next_ns();
                    self.plant.receive_command(&self.cmd, at)
                }
                None => self.plant.receive_command_now(&self.cmd),
            };
            self.sampler.apply_command(&self.cmd);
        }
        Ok(self.plant.step())
    }

    /// Run to the end of the scenario.
    pub fn run(&mut self) -> Result<(), NodeError> {
        while !self.finished() {
            self.tick()?;
        }
        Ok(())
    }

    /// The plant node (its log and counters).
    pub fn plant(&self) -> &PlantNode {
        &self.plant
    }

    /// The controller node (its log and counters).
    pub fn controller(&self) -> &ControllerNode {
        &self.controller
    }

    /// The nodes, to drive one by one (benchmarks).
    pub fn into_nodes(self) -> (PlantNode, SamplerNode, ControllerNode) {
        (self.plant, self.sampler, self.controller)
    }

    /// Everything the run produced.
    pub fn into_output(self, scenario: &Scenario, policy: &PolicySpec) -> RunOutput {
        let tracking = self.plant.tracking();
        let sampling = self.controller.sampling(scenario);
        RunOutput {
            summary: Summary::new(
                scenario,
                policy,
                crate::summary::RunClock::InProcess,
                &tracking,
                &sampling,
            ),
            trajectory: self.plant.into_log().into_rows(),
            samples: self.controller.into_log().into_rows(),
        }
    }
}

/// Run `scenario` to its end under `policy`, deterministically.
pub fn simulate(scenario: &Scenario, policy: &PolicySpec) -> Result<RunOutput, NodeError> {
    simulate_with(scenario, policy, None)
}

/// As [`simulate`], each command delayed by a draw from `delays` when given
/// (deterministic for a given seed of the draws).
pub fn simulate_with(
    scenario: &Scenario,
    policy: &PolicySpec,
    delays: Option<DelayDraws>,
) -> Result<RunOutput, NodeError> {
    let mut run = Lockstep::new(scenario, policy, scenario.ticks() as usize)?;
    if let Some(d) = delays {
        run = run.with_recorded_delays(d);
    }
    run.run()?;
    Ok(run.into_output(scenario, policy))
}

/// [`simulate`] with `policy` deciding in place of the one `spec` builds
/// (`spec` still sets the actuation horizon and labels the summary).
pub fn simulate_deciding_by(
    scenario: &Scenario,
    spec: &PolicySpec,
    policy: Box<dyn selftrig_scheduler::TriggerPolicy>,
) -> Result<RunOutput, NodeError> {
    let mut run = Lockstep::new(scenario, spec, scenario.ticks() as usize)?.with_policy(policy);
    run.run()?;
    Ok(run.into_output(scenario, spec))
}
