//! Torque-free asymmetric rigid body through the full plant: rotational kinetic
//! energy 1/2 w^T I w and world-frame angular momentum R I w are invariants.

mod common;

use common::diag_inertia;
use nalgebra::Vector3;
use selftrig_plant::quaternion::rotation;
use selftrig_plant::{BodyParams, Forces, Perturbation, Plant, PlantConfig, State};

fn run(omega0: Vector3<f64>) -> (f64, f64, f64) {
    let inertia = diag_inertia(2.0, 5.0, 7.0);
    let body = BodyParams {
        inertia,
        ..BodyParams::paper_nominal()
    };
    let q0 = selftrig_plant::quaternion::from_axis_angle(&Vector3::new(1.0, -2.0, 0.5).normalize(), 0.7);
    let cfg = PlantConfig {
        body,
        perturbation: Perturbation::none(),
        step_s: 0.0005,
        initial: State {
            q: q0,
            omega: omega0,
            ..State::at_rest(Vector3::zeros())
        },
        ..PlantConfig::default()
    };
    let mut plant = Plant::new(cfg);
    let energy = |x: &State| 0.5 * x.omega.dot(&(inertia * x.omega));
    let momentum = |x: &State| rotation(&x.q) * (inertia * x.omega);
    let (e0, l0) = (energy(plant.state()), momentum(plant.state()));
    let (mut de, mut dl) = (0.0f64, 0.0f64);
    let mut omega_change = 0.0f64;
    for _ in 0..100 {
        plant.advance(&Forces::zeros(), 0.1);
        let x = *plant.state();
        de = de.max((energy(&x) - e0).abs() / e0);
        dl = dl.max((momentum(&x) - l0).norm() / l0.norm());
        omega_change = omega_change.max((x.omega - omega0).amax());
        assert!(((x.q.norm()) - 1.0).abs() < 1e-14);
    }
    assert!((plant.time() - 10.0).abs() < 1e-12);
    (de, dl, omega_change)
}

#[test]
fn energy_and_world_momentum_conserved_torque_free() {
    // A generic spin, and one near the intermediate axis (the body flips: the
    // Dzhanibekov effect), where the integrator is stressed most.
    for omega0 in [Vector3::new(0.8, -0.6, 1.1), Vector3::new(0.02, 1.5, 0.05)] {
        let (de, dl, moved) = run(omega0);
        println!(
            "omega0 {:?}: rel energy drift {de:.3e}, rel |L| drift {dl:.3e}",
            omega0.as_slice()
        );
        // The body must actually tumble, or the test would be vacuous.
        assert!(moved > 0.1, "body rates hardly changed ({moved})");
        assert!(de < 1e-9, "energy drift {de:e}");
        assert!(dl < 1e-9, "angular momentum drift {dl:e}");
    }
}
