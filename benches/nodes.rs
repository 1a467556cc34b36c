//! The per-tick and per-sample costs of the closed loop, and a whole 20 s
//! in-process run (`inproc::simulate`, nothing written to disk) with its
//! real-time factor.
//!
//! `cargo bench --bench nodes`. Every state comes from the embedded
//! paper-helix scenario run closed-loop to t = 7 s (past the 6 s onset, so the
//! time-varying mass and the disturbance are live).

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use selftrig_controller::{Actuation, FeedforwardTable, IndiController};
use selftrig_plant::{Forces, Plant, SensorReading};
use selftrig_runtime::inproc::{self, Lockstep};
use selftrig_runtime::messages::Command;
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_scheduler::{DecisionInput, LinearDesign, Reference, Rule, SelfTriggered, TriggerPolicy, TriggerTable};
use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

const WARM_TICKS: u64 = 3500; // 7 s at 2 ms

fn scenario() -> Scenario {
    Scenario::load("paper-helix").expect("embedded scenario")
}

fn policy(scenario: &Scenario, kind: PolicyKind) -> PolicySpec {
    let o = PolicyOverrides {
        kind: Some(kind),
        interval_ticks: Some(1),
        ..Default::default()
    };
    PolicySpec::resolve(scenario, &o).expect("policy")
}

/// Plant and controller after a 2 ms periodic closed loop to `WARM_TICKS`,
/// with the reading at that tick and the force the controller commanded.
fn warmed_up() -> (Plant, IndiController, SensorReading, Forces) {
    let sc = scenario();
    let mut cfg = sc.indi_config();
    cfg.actuation = Actuation::Horizon;
    let mut ctrl = IndiController::new(cfg, sc.trajectory()).unwrap();
    let mut plant = Plant::new(sc.plant_config());
    let mut out = [Forces::zeros(); 1];
    for _ in 0..WARM_TICKS {
        let r = plant.sensor();
        let xi = ctrl.tracking_error(&r);
        ctrl.activate(&r, &xi, 1, &mut out).unwrap();
        plant.advance(&out[0], sc.control.dt_s);
    }
    (plant.clone(), ctrl, plant.sensor(), out[0])
}

fn controller(c: &mut Criterion) {
    let (_, mut ctrl, reading, _) = warmed_up();
    let table = TriggerTable::new(&LinearDesign::default(), Reference::ClosedLoop, 10).unwrap();
    let mut policy = SelfTriggered::new(table, Rule::First);
    let mut horizon = [Forces::zeros(); 10];
    let mut g = c.benchmark_group("controller");
    g.measurement_time(Duration::from_secs(3));
    // One activation as the controller node does it: error, trigger
    // decision, INDI with the per-tick feedforward over a 10-tick horizon.
    g.bench_function("activation/horizon-10-ticks", |b| {
        b.iter(|| {
            let r = black_box(&reading);
            let xi = ctrl.tracking_error(r);
            let input = DecisionInput {
                t: r.t,
                xi,
                unmodelled_accel: ctrl.unmodelled_accel(r),
            };
            let d = policy.decide(&input);
            black_box(d);
            ctrl.activate(r, &xi, 10, &mut horizon).unwrap()
        })
    });
    // A 50-tick hold (M_max) solved tick by tick, against the same hold
    // read from a feedforward table another loop of the trajectory filled
    // (what each loop but the first pays in a graph of many).
    let mut long = [Forces::zeros(); 50];
    g.bench_function("activation/horizon-50-ticks/solved", |b| {
        b.iter(|| {
            let r = black_box(&reading);
            let xi = ctrl.tracking_error(r);
            ctrl.activate(r, &xi, 50, &mut long).unwrap()
        })
    });
    let ticks = (WARM_TICKS + 100) as usize;
    let table = Arc::new(FeedforwardTable::new(*ctrl.config(), *ctrl.trajectory(), ticks));
    let mut shared = ctrl.clone().with_feedforward(table).unwrap();
    g.bench_function("activation/horizon-50-ticks/shared-table", |b| {
        b.iter(|| {
            let r = black_box(&reading);
            let xi = shared.tracking_error(r);
            shared.activate(r, &xi, 50, &mut long).unwrap()
        })
    });
    g.finish();

    // The same through the runtime's ControllerNode (message in, messages out).
    let sc = scenario();
    let spec = policy_spec_st(&sc);
    let (pn, mut sn, mut cn) = lockstep_at(&sc, &spec, WARM_TICKS).into_nodes();
    let mut sample = sn.read(&pn.registers(), 0, 0);
    let mut cmd = Command::default();
    let mut g = c.benchmark_group("node");
    g.measurement_time(Duration::from_secs(3));
    g.bench_function("controller-on-sample/self-triggered-m10", |b| {
        b.iter(|| {
            // A fresh sequence number each time: the node refuses duplicates.
            sample.seq += 1;
            cn.on_sample(black_box(&sample), 0, None, &mut cmd).unwrap()
        })
    });
    g.bench_function("sampler-read", |b| b.iter(|| sn.read(black_box(&pn.registers()), 0, 0)));
    g.bench_function("plant-registers", |b| b.iter(|| black_box(&pn).registers()));
    g.finish();
}

fn policy_spec_st(sc: &Scenario) -> PolicySpec {
    policy(sc, PolicyKind::SelfTriggered)
}

/// The lockstep loop (`inproc::Lockstep`, as `inproc::simulate` runs it) to `tick`.
fn lockstep_at(sc: &Scenario, spec: &PolicySpec, tick: u64) -> Lockstep {
    let mut run = Lockstep::new(sc, spec, sc.ticks() as usize).unwrap();
    while run.plant().tick() < tick {
        run.tick().unwrap();
    }
    run
}

fn plant(c: &mut Criterion) {
    let (plant, _, _, f) = warmed_up();
    let mut g = c.benchmark_group("plant");
    g.measurement_time(Duration::from_secs(3));
    // A fresh clone per iteration (clone time excluded): the same physical
    // tick every time, so the state cannot drift over millions of iterations.
    g.bench_function("advance-2ms/4-rk4-steps", |b| {
        b.iter_batched_ref(
            || plant.clone(),
            |p| p.advance(black_box(&f), 0.002),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("advance-0.5ms/1-rk4-step", |b| {
        b.iter_batched_ref(
            || plant.clone(),
            |p| p.advance(black_box(&f), 0.0005),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("sensor", |b| b.iter(|| black_box(&plant).sensor()));
    g.finish();
}

fn simulation(c: &mut Criterion) {
    let sc = scenario();
    let specs = [
        ("periodic-1", policy(&sc, PolicyKind::Periodic)),
        ("self-triggered", policy(&sc, PolicyKind::SelfTriggered)),
    ];
    let sim_s = sc.ticks() as f64 * sc.control.dt_s;
    let mut g = c.benchmark_group("simulate-20s");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    // One "element" is one simulated second: criterion's elem/s is the
    // real-time factor.
    g.throughput(Throughput::Elements(sim_s.round() as u64));
    for (name, spec) in &specs {
        g.bench_function(*name, |b| b.iter(|| inproc::simulate(black_box(&sc), spec).unwrap()));
    }
    g.finish();
    // The same as a plain number: median of 7 runs.
    for (name, spec) in &specs {
        let mut t: Vec<f64> = (0..7)
            .map(|_| {
                let start = Instant::now();
                black_box(inproc::simulate(&sc, spec).unwrap());
                start.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(f64::total_cmp);
        let med = t[t.len() / 2];
        println!(
            "simulate-20s/{name}: median {:.2} ms for {sim_s} s simulated: real-time factor {:.0}x",
            med * 1e3,
            sim_s / med
        );
    }
}

/// The controller process of a graph of N loops does, per activation, what
/// one loop does (`ControllerNode::on_sample` on that loop's state) plus an
/// O(1) lookup of the loop that woke; here the node logic alone, one
/// activation per loop in turn, so that N = 64 loops' states (about 64 x 30 KB
/// of tables and logs) compete for the caches as they do in the process.
/// Reported per activation (Throughput = N): the same at N = 1 and N = 64 up
/// to cache effects. The plant's tick of N vehicles likewise, per vehicle.
fn loops(c: &mut Criterion) {
    let sc = scenario();
    let spec = policy_spec_st(&sc);
    let mut g = c.benchmark_group("loops");
    g.measurement_time(Duration::from_secs(3));
    for n in [1usize, 64] {
        let mut lanes: Vec<_> = (0..n)
            .map(|_| {
                let (pn, mut sn, cn) = lockstep_at(&sc, &spec, WARM_TICKS).into_nodes();
                let sample = sn.read(&pn.registers(), 0, 0);
                (cn, sample, pn)
            })
            .collect();
        let mut cmd = Command::default();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("controller-activation/n{n}"), |b| {
            b.iter(|| {
                for (cn, sample, _) in lanes.iter_mut() {
                    sample.seq += 1;
                    cn.on_sample(black_box(&*sample), 0, None, &mut cmd).unwrap();
                }
            })
        });
        let vehicles: Vec<Plant> = (0..n).map(|_| warmed_up().0).collect();
        g.bench_function(format!("plant-tick-per-vehicle/n{n}"), |b| {
            b.iter_batched_ref(
                || vehicles.clone(),
                |v| {
                    for p in v.iter_mut() {
                        p.advance(black_box(&Forces::zeros()), 0.002);
                    }
                },
                BatchSize::SmallInput,
            )
        });
        drop(lanes.drain(..));
    }
    g.finish();
}

criterion_group!(benches, controller, plant, simulation, loops);
criterion_main!(benches);
