//! The controller of the self-triggered multirotor as a pure library: analytic
//! reference trajectories ([`reference`](mod@reference)) and the incremental nonlinear
//! dynamic inversion law with a per-tick force schedule ([`indi`]), whose
//! state-independent part many controllers may share ([`feedforward`]). No clocks,
//! no I/O, no threads, and no allocation in an activation: the caller owns the
//! output slice.
//!
//! The controller inverts only the *nominal* model
//! ([`BodyParams::paper_nominal`](selftrig_plant::BodyParams::paper_nominal));
//! the true plant may differ, and the incremental form tolerates that.
//!
//! A short closed loop, sampling every 2 ms tick:
//!
//! ```
//! use selftrig_controller::{Actuation, IndiConfig, IndiController, Trajectory};
//! use selftrig_plant::{Forces, Plant, PlantConfig, State};
//!
//! let traj = Trajectory::paper_helix();
//! let initial = State::at_rest(traj.eval(0.0).state.p);
//! let mut plant = Plant::new(PlantConfig { initial, ..Default::default() });
//! let cfg = IndiConfig { actuation: Actuation::Hold, ..Default::default() };
//! let mut ctrl = IndiController::new(cfg, traj).unwrap();
//!
//! let mut force = [Forces::zeros(); 1];
//! for _ in 0..500 {
//!     let reading = plant.sensor();
//!     let xi = ctrl.tracking_error(&reading);
//!     ctrl.activate(&reading, &xi, 1, &mut force).unwrap();
//!     plant.advance(&force[0], 0.002);
//! }
//! let reading = plant.sensor();
//! let p_err = (reading.state.p - ctrl.reference(reading.t).state.p).norm();
//! assert!(p_err < 0.5, "after 1 s the error is still decaying, but bounded: {p_err}");
//! ```

#![warn(missing_docs)]

pub mod feedforward;
pub mod indi;
pub mod reference;

pub use feedforward::{FeedforwardMismatch, FeedforwardTable};
pub use indi::{Activation, Actuation, ControlError, IndiConfig, IndiConfigError, IndiController};
pub use reference::{AttitudeMotion, AxisMotion, ReferencePoint, Trajectory};
