//! The in-process driver: the three nodes called in lockstep in one thread.
//! It is the reference the multi-process sim clock must match bit for bit.

use crate::messages::{Command, Schedule};
use crate::nodes::{ControllerNode, PlantNode, SamplerNode};
use crate::policy::PolicySpec;
use crate::record::{SampleRow, TrajectoryRow};
use crate::scenario::Scenario;
use crate::summary::Summary;
use crate::NodeError;

/// Everything a finished run produced.
pub struct RunOutput {
    pub trajectory: Vec<TrajectoryRow>,
    pub samples: Vec<SampleRow>,
    pub summary: Summary,
}

/// Run `scenario` to its end under `policy`, deterministically.
pub fn simulate(scenario: &Scenario, policy: &PolicySpec) -> Result<RunOutput, NodeError> {
    let ticks = scenario.ticks();
    let mut plant = PlantNode::new(scenario, ticks);
    let mut sampler = SamplerNode::new();
    let mut controller = ControllerNode::new(scenario, policy, ticks as usize)?;
    let mut cmd = Command::default();
    let mut sched = Schedule::default();
    while !plant.finished() {
        if sampler.due(plant.tick()) {
            let sample = sampler.read(&plant.registers(), 0, 0);
            controller
                .on_sample(&sample, 0, None, &mut cmd, &mut sched)
                .map_err(|e| NodeError::Control { t: sample.t, source: e })?;
            plant.apply_command(&cmd);
            sampler.apply_schedule(&sched);
        }
        plant.step();
    }
    let tracking = plant.tracking();
    let sampling = controller.sampling(scenario);
    Ok(RunOutput {
        summary: Summary::new(scenario, policy, "inproc", &tracking, &sampling),
        trajectory: plant.into_log().into_rows(),
        samples: controller.into_log().into_rows(),
    })
}
