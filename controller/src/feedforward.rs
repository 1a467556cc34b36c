//! [`FeedforwardTable`]: the part of a horizon that no measurement changes,
//! the reference attitude, acceleration and nominal feedforward force
//! u_ff at each tick's design instant, computed once per tick for every
//! controller that flies the same trajectory with the same settings.
//!
//! A hold of m ticks needs u_ff at each of its m ticks: a reference
//! evaluation and a 6x6 solve apiece, most of an activation's work at long
//! holds. None of it depends on the sample, so many loops on one trajectory
//! (one graph's vehicles, which differ in their gusts, not their reference)
//! share one table: a tick's entry is filled by the first activation that
//! needs it and read by every later one. The entries are a pure function of
//! the tick, so a shared table and a private one give the same forces, bit
//! for bit.
//!
//! ```
//! use selftrig_controller::{FeedforwardTable, IndiConfig, IndiController, Trajectory};
//! use selftrig_plant::{Forces, Plant, PlantConfig, State};
//! use std::sync::Arc;
//!
//! let traj = Trajectory::paper_helix();
//! let cfg = IndiConfig::default();
//! // One table for two controllers of the same trajectory, 1000 ticks long.
//! let table = Arc::new(FeedforwardTable::new(cfg, traj, 1000));
//! let mut a = IndiController::new(cfg, traj).unwrap().with_feedforward(table.clone()).unwrap();
//! let mut b = IndiController::new(cfg, traj).unwrap().with_feedforward(table.clone()).unwrap();
//!
//! let plant = Plant::new(PlantConfig { initial: State::at_rest(traj.eval(0.0).state.p), ..Default::default() });
//! let reading = plant.sensor();
//! let xi = a.tracking_error(&reading);
//! let (mut fa, mut fb) = ([Forces::zeros(); 20], [Forces::zeros(); 20]);
//! a.activate(&reading, &xi, 20, &mut fa).unwrap(); // fills ticks 0..20
//! assert_eq!(table.filled(), 20);
//! b.activate(&reading, &xi, 20, &mut fb).unwrap(); // reads them
//! assert_eq!(table.filled(), 20);
//! assert_eq!(fa, fb);
//! ```

use crate::indi::{ControlError, IndiConfig};
use crate::reference::Trajectory;
use nalgebra::Vector4;
use selftrig_plant::{Forces, Output6};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;
use thiserror::Error;

/// What one tick of a horizon needs from the reference, at its design
/// instant: attitude, output acceleration, and u_ff (or why there is none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Planned {
    /// q_d.
    pub q: Vector4<f64>,
    /// y_d_ddot.
    pub y_ddot: Output6,
    /// u_ff, or the refusal of a reference near a half turn.
    pub u: Result<Forces, ControlError>,
}

/// u_ff and the reference at ticks `0..ticks` of one trajectory under one
/// set of [`IndiConfig`] settings, filled as activations need them; shared
/// (behind an `Arc`) by every controller with those settings.
///
/// Filling takes no lock once a tick is filled (a read is one atomic load)
/// and allocates nothing: the table's memory is taken at [`new`](Self::new).
#[derive(Debug)]
pub struct FeedforwardTable {
    cfg: IndiConfig,
    trajectory: Trajectory,
    points: Box<[OnceLock<Planned>]>,
    filled: AtomicUsize,
}

/// A table handed to a controller whose settings or trajectory it was not
/// built for: its entries would be another vehicle's feedforward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("the feedforward table was built for another trajectory or other controller settings")]
pub struct FeedforwardMismatch;

impl FeedforwardTable {
    /// An empty table for ticks `0..ticks` of `trajectory` under `cfg`
    /// (ticks beyond it are computed at each activation, as without one).
    pub fn new(cfg: IndiConfig, trajectory: Trajectory, ticks: usize) -> Self {
        Self {
            cfg,
            trajectory,
            points: (0..ticks).map(|_| OnceLock::new()).collect(),
            filled: AtomicUsize::new(0),
        }
    }

    /// Ticks it covers.
    pub fn ticks(&self) -> usize {
        self.points.len()
    }

    /// Ticks filled so far (each is computed once, whoever asks first).
    pub fn filled(&self) -> usize {
        self.filled.load(Ordering::Relaxed)
    }

    /// Whether it was built for `cfg` and `trajectory`.
    pub(crate) fn fits(&self, cfg: &IndiConfig, trajectory: &Trajectory) -> Result<(), FeedforwardMismatch> {
        if &self.cfg == cfg && &self.trajectory == trajectory {
            Ok(())
        } else {
            Err(FeedforwardMismatch)
        }
    }

    /// Tick `i`'s entry, computed by `plan` if nobody has yet; `None` past
    /// the table's end.
    pub(crate) fn get_or_plan(&self, i: u64, plan: impl FnOnce() -> Planned) -> Option<Planned> {
        let slot = self.points.get(usize::try_from(i).ok()?)?;
        Some(*slot.get_or_init(|| {
            self.filled.fetch_add(1, Ordering::Relaxed);
            plan()
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::IndiController;
    use selftrig_plant::{Plant, PlantConfig, State};
    use std::sync::Arc;

    fn closed_loop(ctrl: &mut IndiController, ticks_per_hold: usize, holds: usize) -> Vec<Forces> {
        let traj = *ctrl.trajectory();
        let dt = ctrl.config().dt;
        let mut plant = Plant::new(PlantConfig {
            initial: State::at_rest(traj.eval(0.0).state.p),
            ..Default::default()
        });
        let mut out = vec![Forces::zeros(); ticks_per_hold];
        let mut applied = Vec::new();
        for _ in 0..holds {
            let reading = plant.sensor();
            let xi = ctrl.tracking_error(&reading);
            ctrl.activate(&reading, &xi, ticks_per_hold, &mut out).unwrap();
            for f in &out {
                plant.advance(f, dt);
                applied.push(*f);
            }
        }
        applied
    }

    #[test]
    fn a_table_changes_no_force_and_solves_each_tick_once() {
        let traj = Trajectory::paper_helix();
        let cfg = IndiConfig::default();
        let solved = closed_loop(&mut IndiController::new(cfg, traj).unwrap(), 25, 8);
        let table = Arc::new(FeedforwardTable::new(cfg, traj, 1000));
        let with = |t: &Arc<FeedforwardTable>| IndiController::new(cfg, traj).unwrap().with_feedforward(t.clone());
        let first = closed_loop(&mut with(&table).unwrap(), 25, 8);
        assert_eq!(table.filled(), 200, "8 holds of 25 ticks: each tick once");
        // A second controller of the same trajectory reads what the first filled.
        let second = closed_loop(&mut with(&table).unwrap(), 25, 8);
        assert_eq!(table.filled(), 200);
        assert_eq!(first, solved, "the table is the solve's own result, bit for bit");
        assert_eq!(second, solved);
        // A table of another trajectory is refused.
        let other = Arc::new(FeedforwardTable::new(cfg, Trajectory::paper_printed(), 1000));
        assert_eq!(with(&other).err(), Some(FeedforwardMismatch));
    }

    #[test]
    fn an_entry_is_small_enough_for_a_table_of_minutes() {
        // (the runtime caps a table at 65,536 ticks, about 9 MB, on this size)
        let entry = std::mem::size_of::<OnceLock<Planned>>();
        assert!(entry <= 160, "{entry} B an entry");
    }

    #[test]
    fn ticks_past_the_table_and_readings_off_the_tick_grid_are_solved_directly() {
        let traj = Trajectory::paper_helix();
        let cfg = IndiConfig::default();
        let table = Arc::new(FeedforwardTable::new(cfg, traj, 10));
        let mut ctrl = IndiController::new(cfg, traj)
            .unwrap()
            .with_feedforward(table.clone())
            .unwrap();
        let mut plain = IndiController::new(cfg, traj).unwrap();
        let plant = Plant::new(PlantConfig {
            initial: State::at_rest(traj.eval(0.0).state.p),
            ..Default::default()
        });
        let (mut a, mut b) = ([Forces::zeros(); 30], [Forces::zeros(); 30]);
        let reading = plant.sensor();
        let xi = ctrl.tracking_error(&reading);
        ctrl.activate(&reading, &xi, 30, &mut a).unwrap();
        plain.activate(&reading, &xi, 30, &mut b).unwrap();
        assert_eq!(table.filled(), 10, "ticks 10..30 lie past the table");
        assert_eq!(a, b);
        // A reading between two ticks is not on the table's grid.
        let off = selftrig_plant::SensorReading {
            t: 0.3 * cfg.dt,
            ..reading
        };
        let xi = ctrl.tracking_error(&off);
        ctrl.activate(&off, &xi, 5, &mut a).unwrap();
        plain.activate(&off, &xi, 5, &mut b).unwrap();
        assert_eq!(table.filled(), 10);
        assert_eq!(a[..5], b[..5]);
    }
}
