//! Many control loops in one graph (`--loops N`): what each loop flies and
//! where its records go.
//!
//! Every loop is an independent vehicle with its own plant state, sampler
//! and controller state, but they share the three processes: the plant
//! process integrates all N vehicles on one tick grid, the sampler process
//! serves N sensor streams and the controller process runs N control laws,
//! each event-driven over all its inputs. So all loops share the scenario's
//! tick and duration; with a seed ([`LoopSpec::seed`]) each loop gets its own
//! phase of the scenario's gust schedule and its own first read.
//!
//! ```
//! use selftrig_runtime::loops::LoopSpec;
//! use selftrig_runtime::scenario::Scenario;
//!
//! let base = Scenario::load("gusty-hover").unwrap();
//! let spec = LoopSpec::new(4, Some(7)).unwrap();
//! let a = spec.scenario_of(&base, 1);
//! let b = spec.scenario_of(&base, 2);
//! assert_ne!(a.gusts[0].start_s, b.gusts[0].start_s);
//! assert_eq!(spec.scenario_of(&base, 1).gusts[0].start_s, a.gusts[0].start_s);
//! assert_eq!(spec.dir(std::path::Path::new("runs/x"), 3), std::path::Path::new("runs/x/loop3"));
//! ```

use crate::family::SplitMix;
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The most loops one graph may host (the doorbells' rolls, a bit per
/// loop, are sized for it; self-triggered capacity runs on the 2-core VM
/// stop at 320-448).
pub const MAX_LOOPS: u32 = 512;

/// A seeded loop's gust strength, as a factor of the scenario's: uniform in this range.
pub const GUST_SCALE: (f64, f64) = (0.8, 1.2);

/// Ticks left between a loop's latest first read and the end of the
/// failsafe grace the vehicle holds its hover force for: time for the
/// first command to arrive. With the 20 ms grace and 2 ms ticks, first
/// reads fall on ticks 0-7, most of a 10-tick hold's phases.
pub const FIRST_READ_MARGIN_TICKS: u64 = 2;

/// How many loops a graph hosts and how their scenarios differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopSpec {
    count: u32,
    /// With a seed, loop i flies its own phase of the scenario's gust
    /// schedule and reads first at its own tick
    /// ([`LoopSpec::scenario_of`]), drawn from seed `seed + i`; without one
    /// every loop flies the scenario as it is.
    pub seed: Option<u64>,
}

impl Default for LoopSpec {
    fn default() -> Self {
        Self { count: 1, seed: None }
    }
}

/// A loop count outside 1..=[`MAX_LOOPS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("--loops must be 1 to {MAX_LOOPS}, got {0}")]
pub struct LoopCountError(pub u64);

impl LoopSpec {
    /// `count` loops (1..=[`MAX_LOOPS`]), their gusts drawn from `seed`.
    pub fn new(count: u64, seed: Option<u64>) -> Result<Self, LoopCountError> {
        if (1..=u64::from(MAX_LOOPS)).contains(&count) {
            Ok(Self {
                count: count as u32,
                seed,
            })
        } else {
            Err(LoopCountError(count))
        }
    }

    /// How many loops.
    pub fn count(&self) -> usize {
        self.count as usize
    }

    /// One loop: the layout of every single-loop run (records in the run
    /// directory itself, services directly under the run prefix).
    pub fn is_single(&self) -> bool {
        self.count == 1
    }

    /// The scenario loop `i` flies. With a seed (drawn from `seed + i`):
    /// - its own gust schedule: the scenario's gusts after the onset, read
    ///   as one cycle from the onset to the last gust's end (or the end of
    ///   the scenario's own duration) and shifted round it by a phase drawn
    ///   per loop; a gust that no longer fits before the end of this run is
    ///   left out, never moved, so none is stacked on another (a shortened
    ///   run keeps a different stretch of the schedule in each loop); each
    ///   gust scaled within [`GUST_SCALE`];
    /// - its own first read (`graph.first_read_s`, whole ticks up to
    ///   [`FIRST_READ_MARGIN_TICKS`] before the failsafe grace ends), so
    ///   loops do not sample in phase: vehicles that share a computer were
    ///   not all switched on in the same tick.
    ///
    /// Every loop starts on its reference, as the scenario says: a start
    /// off it would give every loop the same transient in the same first
    /// second (the paper's trigger samples every tick through it), the
    /// synchronised load the phases above are there to remove.
    pub fn scenario_of(&self, base: &Scenario, i: usize) -> Scenario {
        let mut s = base.clone();
        let Some(seed) = self.seed else { return s };
        let mut rng = SplitMix(seed.wrapping_add(i as u64));
        let from = base.perturbation.onset_s.clamp(0.0, base.duration_s);
        let cycle_end = base
            .gusts
            .iter()
            .map(|g| g.start_s + g.duration_s)
            .fold(base.duration_s, f64::max);
        let period = cycle_end - from;
        let phase = rng.uniform(0.0, period.max(0.0));
        s.gusts.clear();
        for g in &base.gusts {
            let k = rng.uniform(GUST_SCALE.0, GUST_SCALE.1);
            if period <= 0.0 {
                continue;
            }
            let at = round4(from + (g.start_s - from + phase).rem_euclid(period));
            if at + g.duration_s > base.duration_s {
                continue;
            }
            let mut moved = g.clone();
            moved.start_s = at;
            moved.angular = g.angular.map(|a| a * k);
            moved.linear = g.linear.map(|a| a * k);
            s.gusts.push(moved);
        }
        s.gusts.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        // Its own first read: a whole tick in [0, grace - FIRST_READ_MARGIN_TICKS].
        let dt = base.control.dt_s;
        let last = ((base.graph.failsafe_grace_s / dt).ceil() as u64).saturating_sub(FIRST_READ_MARGIN_TICKS + 1);
        let k = (rng.uniform(0.0, (last + 1) as f64) as u64).min(last);
        s.graph.first_read_s = round4(k as f64 * dt);
        if self.count > 1 {
            s.description = format!(
                "{} (loop {i} of {}, seed {})",
                s.description,
                self.count,
                seed + i as u64
            );
        }
        s
    }

    /// Where loop `i` writes its records: the run directory for a single
    /// loop, `DIR/loop<i>/` for several.
    pub fn dir(&self, run_dir: &Path, i: usize) -> PathBuf {
        if self.is_single() {
            run_dir.to_path_buf()
        } else {
            run_dir.join(format!("loop{i}"))
        }
    }
}

/// Round to 4 decimals, so a loop's scenario.toml stays readable.
fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each loop's gusts stay inside a shortened run, never overlap (none
    /// stacked on another, as clamping late gusts into the run once did),
    /// and the loops' schedules differ.
    #[test]
    fn every_loop_flies_its_own_unstacked_gusts_inside_the_run() {
        let mut base = Scenario::load("gusty-hover").unwrap();
        base.duration_s = 4.0;
        let spec = LoopSpec::new(32, Some(1)).unwrap();
        let mut firsts = Vec::new();
        let mut total = 0;
        for i in 0..32 {
            let s = spec.scenario_of(&base, i);
            for g in &s.gusts {
                assert!(
                    g.start_s >= base.perturbation.onset_s,
                    "loop {i}: gust before the onset"
                );
                assert!(g.start_s + g.duration_s <= s.duration_s, "loop {i}: gust past the end");
            }
            for w in s.gusts.windows(2) {
                assert!(
                    w[0].start_s + w[0].duration_s <= w[1].start_s,
                    "loop {i}: gusts stacked: {:?}",
                    s.gusts
                );
            }
            total += s.gusts.len();
            firsts.push(s.gusts.first().map(|g| (g.start_s * 1e3) as i64));
        }
        // Six gusts over an 18.5 s cycle, a 2 s window for a 0.5 s gust to
        // start in: about 0.65 gusts per loop on average (binomial, 32 loops).
        assert!((8..=40).contains(&total), "{total} gusts in 32 loops");
        let mut starts: Vec<i64> = firsts.into_iter().flatten().collect();
        let with_gusts = starts.len();
        assert!(with_gusts >= 8, "only {with_gusts} of 32 loops fly a gust");
        starts.sort();
        starts.dedup();
        assert_eq!(starts.len(), with_gusts, "two loops fly the same schedule: {starts:?}");
    }

    /// Seeded loops read first at their own ticks, spread over the ticks
    /// before the failsafe grace ends less the margin; each such loop's
    /// vehicle holds its hover force until then (it neither falls nor
    /// goes to the failsafe), and its sampler and plant agree on the tick.
    #[test]
    fn seeded_loops_read_first_at_their_own_ticks_hovering_until_then() {
        let base = Scenario::load("gusty-hover").unwrap();
        let spec = LoopSpec::new(64, Some(1)).unwrap();
        let grace_ticks = (base.graph.failsafe_grace_s / base.control.dt_s).ceil() as u64;
        let last = grace_ticks - FIRST_READ_MARGIN_TICKS - 1;
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..64 {
            let s = spec.scenario_of(&base, i);
            s.validate().unwrap();
            let k = s.first_read_tick();
            assert!(k <= last, "loop {i}: first read at tick {k}, past {last}");
            seen.insert(k);
            let sampler = crate::nodes::SamplerNode::first_due_at(k);
            let mut plant = crate::nodes::PlantNode::with_log_capacity(&s, s.ticks(), 0);
            assert_eq!(plant.next_read(), k, "loop {i}");
            let z0 = plant.registers().state[9];
            while !sampler.due(plant.tick()) {
                assert_ne!(plant.mode(), crate::nodes::ActuatorMode::Failsafe, "loop {i}");
                plant.step();
            }
            let fell = (plant.registers().state[9] - z0).abs();
            // Free fall for 14 ms would be 1 mm; the hover hold keeps it to a hair.
            assert!(fell < 1e-6, "loop {i}: moved {fell} m before its first read");
        }
        assert!(
            seen.len() >= (last as usize + 1) * 3 / 4,
            "first reads only on ticks {seen:?}"
        );
    }

    /// Without a seed every loop flies the scenario as it is.
    #[test]
    fn without_a_seed_every_loop_flies_the_scenario() {
        let base = Scenario::load("gusty-hover").unwrap();
        let spec = LoopSpec::new(4, None).unwrap();
        let s = spec.scenario_of(&base, 3);
        assert_eq!(s.gusts.len(), base.gusts.len());
        assert_eq!(s.plant.initial_position, base.plant.initial_position);
        assert_eq!(s.first_read_tick(), 0);
    }
}
