//! The hot path allocates nothing after construction (ARCHITECTURE.md, "Invariants"):
//! a controller activation, a trigger decision, a plant step, and the runtime
//! nodes' per-sample and per-tick work.
//!
//! A counting global allocator counts only allocations made on the current
//! thread while a measured section runs (a thread-local "armed" flag), so the
//! test harness's own threads and the construction code cannot add noise.
//! Every section runs once unmeasured first (warm-up), then measured.

use selftrig_controller::{Actuation, IndiController};
use selftrig_plant::{params::Gust, Forces, Plant, PlantConfig};
use selftrig_runtime::inproc::Lockstep;
use selftrig_runtime::messages::MAX_HORIZON;
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::replay::RecordedDelays;
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_scheduler::{
    DecisionInput, LinearDesign, Periodic, Reference, Rule, SelfTriggered, TriggerPolicy, TriggerTable,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Const-initialised: touching them never allocates.
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
    /// Size of the first allocation seen while armed (for the failure message).
    static FIRST_SIZE: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = COUNT.try_with(|c| {
                if c.get() == 0 {
                    let _ = FIRST_SIZE.try_with(|s| s.set(size));
                }
                c.set(c.get() + 1);
            });
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: ptr came from this allocator (i.e. System) with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: ptr came from System with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` with counting armed on this thread; returns its result and the
/// number of allocations (and the size of the first one) it made.
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64, usize) {
    COUNT.with(|c| c.set(0));
    FIRST_SIZE.with(|s| s.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, COUNT.with(Cell::get), FIRST_SIZE.with(Cell::get))
}

/// Runs `f` measured and fails, naming `what`, if it allocated.
fn assert_no_alloc<R>(what: &str, f: impl FnOnce() -> R) -> R {
    let (r, n, first) = counted(f);
    assert_eq!(n, 0, "{what} allocated {n} time(s), the first of {first} bytes");
    r
}

fn scenario() -> Scenario {
    Scenario::load("paper-helix").expect("embedded scenario")
}

fn policy(scenario: &Scenario, kind: PolicyKind, m_max: usize) -> PolicySpec {
    policy_with(scenario, kind, m_max, |_| {})
}

fn policy_with(scenario: &Scenario, kind: PolicyKind, m_max: usize, more: impl Fn(&mut PolicyOverrides)) -> PolicySpec {
    let mut o = PolicyOverrides {
        kind: Some(kind),
        m_max: Some(m_max),
        interval_ticks: Some(3),
        ..Default::default()
    };
    more(&mut o);
    PolicySpec::resolve(scenario, &o).expect("policy")
}

#[test]
fn the_counter_counts() {
    let (v, n, first) = counted(|| Vec::<u64>::with_capacity(7));
    assert_eq!((n, first), (1, 56));
    drop(v);
    let (_, n, _) = counted(|| {
        let mut v = Vec::<u8>::with_capacity(1);
        v.extend_from_slice(&[0; 100]); // grows: realloc
        v
    });
    assert_eq!(n, 2);
    // Not armed: not counted.
    let before = COUNT.with(Cell::get);
    drop(Vec::<u8>::with_capacity(3));
    assert_eq!(COUNT.with(Cell::get), before);
}

#[test]
fn controller_activation_allocates_nothing() {
    let sc = scenario();
    for actuation in [Actuation::Hold, Actuation::Horizon] {
        for ticks in [1usize, 10, MAX_HORIZON] {
            let mut cfg = sc.indi_config();
            cfg.actuation = actuation;
            let mut ctrl = IndiController::new(cfg, sc.trajectory()).unwrap();
            let mut plant = Plant::new(sc.plant_config());
            let mut out = [Forces::zeros(); MAX_HORIZON];
            // Warm-up activation, unmeasured.
            let r = plant.sensor();
            let xi = ctrl.tracking_error(&r);
            ctrl.activate(&r, &xi, ticks, &mut out).unwrap();
            // Sample every `ticks` ticks to 8 s (across the 6 s onset).
            let mut tick = 0;
            while tick < 4000 {
                for f in &out[..ticks] {
                    plant.advance(f, sc.control.dt_s);
                }
                tick += ticks;
                let r = plant.sensor();
                let label = format!("{actuation} activation, {ticks} ticks, t = {:.3}", r.t);
                assert_no_alloc(&label, || {
                    let xi = ctrl.tracking_error(&r);
                    let drift = ctrl.unmodelled_accel(&r);
                    let act = ctrl.activate(&r, &xi, ticks, &mut out).unwrap();
                    assert_eq!(act.unmodelled_accel, drift);
                });
            }
        }
    }
}

#[test]
fn trigger_decision_allocates_nothing() {
    let design = LinearDesign::default();
    let mut policies: Vec<Box<dyn TriggerPolicy>> = Vec::new();
    for m_max in [1, 10, 50, 64] {
        for reference in [Reference::ClosedLoop, Reference::Exp { lambda: 3.0 }] {
            for rule in [Rule::First, Rule::Literal] {
                let table = TriggerTable::new(&design, reference, m_max).unwrap();
                policies.push(Box::new(SelfTriggered::new(table, rule)));
            }
        }
    }
    for interval in [1, 5, 64] {
        policies.push(Box::new(Periodic::new(&design, interval).unwrap()));
    }
    for (m_max, tol) in [(50, 0.0005), (64, 0.004)] {
        policies.push(Box::new(
            selftrig_scheduler::Adaptive::new(&design, m_max, tol, 1.5 * tol).unwrap(),
        ));
    }
    let inputs: Vec<DecisionInput> = (0..500)
        .map(|n| DecisionInput {
            t: n as f64 * 0.002,
            xi: std::array::from_fn(|j| 0.05 * ((n * 12 + j) as f64 * 0.7).sin()),
            unmodelled_accel: std::array::from_fn(|j| 0.1 * ((n + j) as f64).cos()),
        })
        .collect();
    for p in &mut policies {
        p.decide(&inputs[0]); // warm-up
        let name = p.name();
        let m_max = p.m_max();
        let sum = assert_no_alloc(&format!("{name} decide (m_max {m_max})"), || {
            inputs.iter().map(|i| u64::from(p.decide(i).m)).sum::<u64>()
        });
        assert!(sum >= inputs.len() as u64);
    }
    // The zero and the non-finite error take the same allocation-free path.
    let table = TriggerTable::new(&design, Reference::ClosedLoop, 10).unwrap();
    assert_no_alloc("decide on edge inputs", || {
        table.decide(&[0.0; 12], Rule::First);
        table.decide(&[f64::NAN; 12], Rule::First);
    });
}

#[test]
fn plant_step_allocates_nothing() {
    let sc = scenario();
    let mut cfgs = vec![sc.plant_config()];
    // Gusts, and an onset strictly inside an RK4 step (the split-step path).
    let mut gusty: PlantConfig = sc.plant_config();
    gusty.perturbation.onset_s = 1.0003;
    gusty.gusts = (0..4)
        .map(|k| Gust {
            start_s: 0.2 + 0.5 * k as f64,
            duration_s: 0.3,
            angular: nalgebra::Vector3::new(0.5, -0.2, 0.1),
            linear: nalgebra::Vector3::new(0.0, 0.5, -0.3),
        })
        .collect();
    cfgs.push(gusty);
    for cfg in cfgs {
        let mut plant = Plant::new(cfg);
        let hover = Forces::from([0.0, 0.0, 29.43, 0.0, 0.0, 29.43]);
        plant.advance(&hover, 0.002); // warm-up
        plant.sensor();
        assert_no_alloc("Plant::advance / sensor / set_applied", || {
            for k in 0..1500 {
                plant.advance(&hover, 0.002);
                plant.advance(&hover, 0.0005);
                plant.set_applied(&hover);
                std::hint::black_box(plant.sensor());
                if k % 100 == 0 {
                    plant.advance(&hover, 0.01);
                }
            }
        });
        assert!(plant.time() > 3.0, "ran past the onset and the gusts");
        assert!(plant.state().is_finite());
    }
}

/// The lockstep loop itself (`inproc::Lockstep`, which `inproc::simulate`
/// runs), everything after the first tick measured: ControllerNode::on_sample,
/// PlantNode::receive_command and step (which log into preallocated Logs and
/// queue commands in a fixed ring), SamplerNode::read and the register read.
fn nodes_loop(sc: &Scenario, spec: &PolicySpec) {
    nodes_loop_of(sc, spec, Lockstep::new(sc, spec, sc.ticks() as usize).unwrap());
}

fn nodes_loop_of(sc: &Scenario, spec: &PolicySpec, mut run: Lockstep) {
    let ticks = sc.ticks();
    run.tick().unwrap(); // warm-up
    let label = format!(
        "node loop ({}, command latency {} us)",
        spec.label(),
        sc.graph.command_latency_us
    );
    assert_no_alloc(&label, || {
        while !run.finished() {
            run.tick().unwrap();
        }
    });
    let (plant, ctrl) = (run.plant(), run.controller());
    assert_eq!(plant.log().rows().len() as u64, ticks);
    assert_eq!(plant.log().dropped(), 0);
    assert_eq!(ctrl.log().dropped(), 0);
    // Every activation's command reached the plant: taken, or refused as
    // stale when the modelled latency outlasted its horizon.
    let i = plant.command_integrity();
    assert_eq!(i.accepted + i.stale, ctrl.log().rows().len() as u64, "{i:?}");
    assert_eq!(i.lost_or_corrupt(), 0);
    let applied = plant.apply_delay().percentiles().count;
    // Each accepted command took effect once, but those still in flight
    // when the run ended (at most 4.5 ms / 2 ms + 1 of them).
    assert!(
        applied <= i.accepted && i.accepted - applied <= 3,
        "{label}: {applied} applied of {} accepted",
        i.accepted
    );
}

#[test]
fn node_path_allocates_nothing() {
    let sc = scenario();
    let mut late = scenario();
    // Commands arrive mid-tick and pile up in flight: the switching and
    // queueing paths of the plant.
    late.graph.command_latency_us = 4500.0;
    for sc in [&sc, &late] {
        let tol = |o: &mut PolicyOverrides| {
            o.tol_pos_m = Some(0.002);
            o.tol_att_rad = Some(0.003);
            o.v_floor = Some(1e-5);
        };
        for spec in [
            policy(sc, PolicyKind::SelfTriggered, 10),
            policy(sc, PolicyKind::SelfTriggered, MAX_HORIZON),
            policy(sc, PolicyKind::Periodic, 1),
            policy_with(sc, PolicyKind::DriftRate, 25, tol),
            policy_with(sc, PolicyKind::AbsoluteFloor, 25, tol),
        ] {
            nodes_loop(sc, &spec);
        }
    }
}

/// The what-if flight (`replay --policy`, `sim --latency-from`): each
/// command delayed by a draw from recorded delays, up to 4.5 ms.
#[test]
fn recorded_delays_path_allocates_nothing() {
    let sc = scenario();
    let delays = RecordedDelays::from_ns(vec![90_000, 110_000, 1_800_000, 4_500_000]).unwrap();
    for spec in [
        policy(&sc, PolicyKind::SelfTriggered, 10),
        policy(&sc, PolicyKind::Periodic, 1),
    ] {
        let run = Lockstep::new(&sc, &spec, sc.ticks() as usize)
            .unwrap()
            .with_recorded_delays(delays.draws(7));
        nodes_loop_of(&sc, &spec, run);
    }
}
