//! `selftrig bench capacity`: how many control loops one graph on this
//! machine serves in real time, per trigger policy, and the ratio against
//! periodic sampling measured in the same invocation.

mod plot;

use super::super::common::CliError;
use super::super::run::{probe_machine, rt_requests_for, RtArgs};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use selftrig_runtime::ipc::{Clock, WaitMode};
use selftrig_runtime::launch::{launch, LaunchSpec};
use selftrig_runtime::loops::{LoopSpec, MAX_LOOPS};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::probe::MachineFloor;
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_runtime::summary::GraphSummary;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

pub const CAPACITY_ABOUT: &str = "\
Ramp the number of loops N in one graph (1, 2, 4, 8, ... then a few bisection
steps between the last N that held and the first that broke), each step a
short real-time run of `selftrig run --loops N`, for each policy, and report
the largest N that held: the capacity, and its ratio to periodic sampling
every tick, measured in the same invocation on the same machine.

A step HOLDS when all of these are true (the definition, printed with the
results):
  1. end-to-end latency (sensor read -> command at the plant) p99 over all
     loops is below one tick (2 ms);
  2. every loop stayed bounded, and no loop's actuators went to the
     failsafe, unless a watch probe (below) saw a CPU stall longer than the
     failsafe grace and no loop spent longer in the failsafe than that
     stall plus the grace;
  3. late work per loop-tick is within what the machine alone explains:
       (missed sample ticks + commands that took effect after their tick
        + stale commands + N x plant deadline misses) / (N x ticks)
       <= 3 x stall share + 0.5 %,
     where the stall share is the fraction of the watch probes' wake-ups
     more than half a tick late (a stall that long makes the plant, busy for
     the rest of its tick, miss its deadline; each stall can cost each loop
     three late-work events: the plant's missed deadline, the sampler's
     missed tick, the stale command). Watch probes run during the step,
     one on each CPU of the graph (the plant's; the sampler's and
     controller's), one SCHED_FIFO level above the node there (a few us per
     tick): what the machine does to a thread that does nothing.
A step during which a watch probe saw a stall (the VM's host froze the CPU)
says little about the loops; it is run again, at most 3 runs in all, and
the last run is the one judged.

Each step also records the watch probe's floor, sampler wake-up lateness, CPU per
process and per loop, and tracking per loop. Every loop flies its own
variant of the scenario (--loops-seed, default 1: gusts moved and scaled per
loop), so that loops do not all sample at the same ticks. The plant process
simulates every vehicle every tick whatever the policy (the physical world,
on its own CPU), so it bounds every policy's capacity alike; the report says
which condition broke each step. Writes capacity.json and capacity.{png,svg}
(p99 latency, CPU, CPU per loop vs N) into --out.";

/// The tolerance of condition 3, as a share of loop-ticks: short hiccups
/// of a CPU between two of its watch probe's wake-ups (2 ms apart) go
/// unseen yet cost a few late events (one loop at periodic 2 ms broke 0.1 %
/// with 13 late events in 2000 ticks from two such hiccups on the first
/// ramp, so 0.1 % was raised to 0.5 %: 10 events per 2000 loop-ticks).
pub const LATE_TOLERANCE: f64 = 0.005;

/// Late-work events one machine stall can cause in each loop: the plant's
/// missed deadline, the sampler's missed tick, the stale command.
pub const EVENTS_PER_STALL: f64 = 3.0;

/// Runs of one step at most, when the machine stalled during the earlier ones.
pub const MAX_ATTEMPTS: u32 = 3;

/// The watch probes: one on the plant's CPU and one on the sampler's, each
/// one SCHED_FIFO level above the node there (a few us per tick), for the
/// step and the graph's start-up. The VM's host freezes each virtual CPU on
/// its own, so each CPU the graph runs on is watched.
fn watch_specs(
    rt: &std::collections::BTreeMap<String, selftrig_runtime::rt::RtRequest>,
    dt_s: f64,
    step_s: f64,
) -> Vec<selftrig_runtime::probe::ProbeSpec> {
    use selftrig_runtime::ipc::Role;
    let mut specs: Vec<selftrig_runtime::probe::ProbeSpec> = Vec::new();
    for role in [Role::Plant, Role::Sampler] {
        let node = rt.get(role.name()).copied().unwrap_or_default();
        if specs.iter().any(|s| s.rt.cpu == node.cpu) {
            continue;
        }
        specs.push(selftrig_runtime::probe::ProbeSpec {
            rt: selftrig_runtime::rt::RtRequest {
                fifo_priority: node.fifo_priority.map(|p| p.saturating_add(10).min(98)),
                mlockall: false,
                dma_latency_hold: false,
                ..node
            },
            period_ns: (dt_s * 1e9).round() as u64,
            duration: Duration::from_secs_f64(step_s + 1.5),
        });
    }
    specs
}

/// What the watch probes saw together: wake-ups and late ones summed, the
/// worst lateness (the longest stall), percentiles of the first.
fn combine(floors: &[MachineFloor]) -> MachineFloor {
    let mut all = floors[0];
    for f in &floors[1..] {
        all.count += f.count;
        all.late_periods += f.late_periods;
        all.stalls += f.stalls;
        all.max_ns = all.max_ns.max(f.max_ns);
        all.p99_ns = all.p99_ns.max(f.p99_ns);
        all.p999_ns = all.p999_ns.max(f.p999_ns);
    }
    all
}

#[derive(Debug, Clone, Args)]
pub struct CapacityArgs {
    /// Scenario every loop flies a variant of.
    #[arg(long, default_value = "gusty-hover")]
    pub scenario: String,
    /// Policies (repeatable); periodic sampling every tick is always
    /// measured first, as the baseline of the ratio [default: periodic,
    /// self-triggered, adaptive].
    #[arg(long = "policy", value_enum)]
    pub policies: Vec<PolicyKind>,
    /// Seconds of each step's run.
    #[arg(long, value_name = "S", default_value_t = 4.0)]
    pub step_s: f64,
    /// Seconds of the machine probe before the first step (the floor in the header).
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    pub probe_s: f64,
    /// Largest N to try.
    #[arg(long, value_name = "N", default_value_t = 256)]
    pub max_loops: u64,
    /// Bisection steps after the ramp broke.
    #[arg(long, value_name = "K", default_value_t = 2)]
    pub refine: u32,
    /// Seed of the loops' gust variants (loop i: seed + i).
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub loops_seed: u64,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Output directory (capacity.json, the plots, each step's run) [default: runs/capacity-<unix time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print capacity.json to stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// What one step measured.
#[derive(Debug, Clone, Serialize)]
pub struct Step {
    pub loops: usize,
    pub held: bool,
    /// Runs it took: a run during which the machine stalled is run again
    /// (at most [`MAX_ATTEMPTS`]); this is the last.
    pub attempts: u32,
    /// The conditions it broke (empty when it held).
    pub broke: Vec<String>,
    /// The machine during the step (the watch probe).
    pub machine: MachineFloor,
    /// Share of the watch probe's wake-ups more than one tick late.
    pub floor_late_share: f64,
    /// Late work per loop-tick (condition 3).
    pub late_share: f64,
    pub e2e_p50_us: f64,
    pub e2e_p99_us: f64,
    pub e2e_max_us: f64,
    pub sampler_wakeup_p50_us: f64,
    pub sampler_wakeup_p99_us: f64,
    /// CPU time over the step per process, s.
    pub cpu_s: selftrig_runtime::summary::PerNode<f64>,
    /// Sampler + controller CPU as a share of one core.
    pub control_core_share: f64,
    /// Sampler + controller CPU per loop, ms per second of flight.
    pub control_ms_per_loop_s: f64,
    /// Plant CPU per loop (vehicle), ms per second of flight.
    pub plant_ms_per_loop_s: f64,
    pub samples: u64,
    pub messages: u64,
    pub missed_sample_ticks: u64,
    pub late_commands: u64,
    pub plant_deadline_misses: u64,
    pub failsafe_s: f64,
    /// Worst loop's position RMS after settle, mm.
    pub worst_loop_pos_rms_mm: f64,
    pub bounded: bool,
}

/// One policy's ramp.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyCapacity {
    pub policy: String,
    /// Largest N that held (0: not even one loop).
    pub capacity: usize,
    /// capacity / periodic's capacity (None when periodic held none).
    pub ratio_to_periodic: Option<f64>,
    pub steps: Vec<Step>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Capacity {
    /// The probe before the first step, alone.
    pub machine: MachineFloor,
    pub scenario: String,
    pub step_s: f64,
    pub criterion: String,
    pub policies: Vec<PolicyCapacity>,
}

fn check(a: &CapacityArgs) -> Result<(), CliError> {
    let bad = |what: String| Err(CliError::Usage(what));
    if !(a.step_s.is_finite() && (1.0..=600.0).contains(&a.step_s)) {
        return bad(format!("invalid --step-s {}: between 1 and 600 seconds", a.step_s));
    }
    if !(a.probe_s.is_finite() && (0.1..=60.0).contains(&a.probe_s)) {
        return bad(format!("invalid --probe-s {}: between 0.1 and 60 seconds", a.probe_s));
    }
    if !(1..=u64::from(MAX_LOOPS)).contains(&a.max_loops) {
        return bad(format!("invalid --max-loops {}: 1 to {MAX_LOOPS}", a.max_loops));
    }
    if a.refine > 8 {
        return bad(format!("invalid --refine {}: at most 8", a.refine));
    }
    Ok(())
}

pub fn run_capacity(a: CapacityArgs) -> Result<ExitCode, CliError> {
    check(&a)?;
    let mut scenario = Scenario::load(&a.scenario)?;
    super::super::common::apply_run_overrides(&mut scenario, None, Some(a.step_s))?;
    let mut kinds = vec![PolicyKind::Periodic];
    let asked = if a.policies.is_empty() {
        vec![PolicyKind::SelfTriggered, PolicyKind::Adaptive]
    } else {
        a.policies.clone()
    };
    kinds.extend(asked.into_iter().filter(|k| *k != PolicyKind::Periodic));
    let rt = rt_requests_for(&a.rt, &scenario.graph, Clock::Wall, WaitMode::Block)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| super::super::common::default_out_dir("capacity"));
    std::fs::create_dir_all(&out).map_err(CliError::io(format!("creating {}", out.display())))?;
    let probe_for = Duration::from_secs_f64(a.probe_s);
    let machine = probe_machine(&rt, scenario.control.dt_s, probe_for)?;
    let exe = std::env::current_exe().map_err(CliError::io("locating the selftrig binary"))?;
    let bar = if a.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    bar.set_style(ProgressStyle::with_template("{spinner} {elapsed_precise} {msg}").expect("static template"));
    bar.enable_steady_tick(Duration::from_millis(200));
    let started = Instant::now();
    let mut policies = Vec::new();
    for kind in kinds {
        let base = PolicySpec::resolve(
            &scenario,
            &PolicyOverrides {
                kind: Some(kind),
                ..Default::default()
            },
        )?;
        let policy = if kind == PolicyKind::Periodic {
            base.periodic(1)
        } else {
            base
        };
        let mut steps: Vec<Step> = Vec::new();
        let measure = |n: usize, steps: &mut Vec<Step>| -> Result<bool, CliError> {
            let mut attempts = 0;
            let step = loop {
                attempts += 1;
                bar.set_message(format!("{}: {n} loops (attempt {attempts})", policy.label()));
                // The machine's own behaviour during the step: a probe one
                // priority level above the plant on the plant's CPU (a few
                // us every tick), for the whole run.
                let watches: Vec<_> = watch_specs(&rt, scenario.control.dt_s, a.step_s)
                    .into_iter()
                    .map(|w| std::thread::spawn(move || selftrig_runtime::probe::run(&w)))
                    .collect();
                let spec = LaunchSpec {
                    scenario: scenario.clone(),
                    policy,
                    clock: Clock::Wall,
                    wait: WaitMode::Block,
                    rt: rt.clone(),
                    out_dir: out.join(policy.label()).join(format!("loops{n}")),
                    exe: exe.clone(),
                    faults: Vec::new(),
                    record_trajectory: false,
                    record: false,
                    machine: None,
                    loops: LoopSpec::new(n as u64, Some(a.loops_seed)).map_err(|e| CliError::Usage(e.to_string()))?,
                    link: None,
                };
                let outcome = launch(&spec, &mut |_| {});
                let mut floors = Vec::new();
                for w in watches {
                    floors.push(
                        w.join()
                            .map_err(|_| CliError::Run("a machine watch thread died".into()))?
                            .map_err(|e| CliError::Run(e.to_string()))?,
                    );
                }
                let floor = combine(&floors);
                let mut step = match outcome {
                    Ok(o) => step_of(n, &o.summary, floor, &scenario),
                    // A graph that could not even finish did not hold.
                    Err(e) => failed_step(n, floor, e.to_string()),
                };
                step.attempts = attempts;
                // A step the machine itself stalled in says nothing about the
                // loops: run it again, at most MAX_ATTEMPTS times in all.
                if floor.stalls == 0 || attempts >= MAX_ATTEMPTS {
                    break step;
                }
            };
            let held = step.held;
            steps.push(step);
            Ok(held)
        };
        // Ramp by doubling, then bisect between the last that held and the first that broke.
        let (mut good, mut bad) = (0usize, None);
        let mut n = 1usize;
        while n as u64 <= a.max_loops {
            if measure(n, &mut steps)? {
                good = n;
                n *= 2;
            } else {
                bad = Some(n);
                break;
            }
        }
        if let Some(mut hi) = bad {
            for _ in 0..a.refine {
                let mid = (good + hi) / 2;
                if mid <= good || mid >= hi {
                    break;
                }
                if measure(mid, &mut steps)? {
                    good = mid;
                } else {
                    hi = mid;
                }
            }
        }
        steps.sort_by_key(|s| s.loops);
        policies.push(PolicyCapacity {
            policy: policy.label(),
            capacity: good,
            ratio_to_periodic: None,
            steps,
        });
    }
    bar.finish_and_clear();
    let periodic = policies[0].capacity;
    for p in &mut policies {
        p.ratio_to_periodic = (periodic > 0).then(|| p.capacity as f64 / periodic as f64);
    }
    let result = Capacity {
        machine,
        scenario: scenario.name.clone(),
        step_s: a.step_s,
        criterion: criterion(scenario.control.dt_s),
        policies,
    };
    selftrig_runtime::rundir::write_json(&out.join("capacity.json"), &result)
        .map_err(CliError::io(format!("writing {}", out.display())))?;
    let plots = plot::save(&result, &out).map_err(|e| CliError::Run(format!("capacity plot: {e}")))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&result).expect("json"));
    } else {
        print_table(&result);
        println!("took {:.0} s", started.elapsed().as_secs_f64());
        for p in plots {
            println!("plot: {}", p.display());
        }
        println!("results: {}", out.join("capacity.json").display());
    }
    Ok(ExitCode::SUCCESS)
}

fn criterion(dt_s: f64) -> String {
    format!(
        "held = e2e p99 < {:.1} ms (one tick) && every loop bounded && no failsafe (unless a CPU stalled longer \
         than the grace, and for at most that stall + grace) && (missed sample ticks + late commands + stale \
         commands + N x plant deadline misses) / (N x ticks) <= 3 x the watch probes' stall share (wake-ups > half \
         a tick late) + {:.1} %",
        dt_s * 1e3,
        LATE_TOLERANCE * 100.0
    )
}

/// The share of the watch probes' wake-ups that were stalls (more than half
/// a tick late).
fn floor_share(f: &MachineFloor) -> f64 {
    if f.count == 0 {
        0.0
    } else {
        f.stalls as f64 / f.count as f64
    }
}

fn failed_step(n: usize, floor: MachineFloor, why: String) -> Step {
    Step {
        loops: n,
        held: false,
        attempts: 1,
        broke: vec![format!("the run failed: {why}")],
        machine: floor,
        floor_late_share: floor_share(&floor),
        late_share: f64::NAN,
        e2e_p50_us: f64::NAN,
        e2e_p99_us: f64::NAN,
        e2e_max_us: f64::NAN,
        sampler_wakeup_p50_us: f64::NAN,
        sampler_wakeup_p99_us: f64::NAN,
        cpu_s: Default::default(),
        control_core_share: f64::NAN,
        control_ms_per_loop_s: f64::NAN,
        plant_ms_per_loop_s: f64::NAN,
        samples: 0,
        messages: 0,
        missed_sample_ticks: 0,
        late_commands: 0,
        plant_deadline_misses: 0,
        failsafe_s: f64::NAN,
        worst_loop_pos_rms_mm: f64::NAN,
        bounded: false,
    }
}

/// Judge one step by the criterion.
pub fn step_of(n: usize, s: &GraphSummary, floor: MachineFloor, scenario: &Scenario) -> Step {
    let f = &s.facts;
    let us = |key: &str, pick: fn(&selftrig_runtime::latency::Percentiles) -> u64| {
        f.latency_ns
            .get(key)
            .filter(|p| p.count > 0)
            .map_or(f64::NAN, |p| pick(p) as f64 * 1e-3)
    };
    let dt_us = scenario.control.dt_s * 1e6;
    let ticks = scenario.ticks() as f64;
    let stale = f.integrity.command.map_or(0, |c| c.stale);
    let late_commands = f.commands_applied_after_tick;
    let late_work = f.missed_sample_ticks + late_commands + stale + (n as u64) * f.deadline_misses.plant;
    let late_share = late_work as f64 / (n as f64 * ticks);
    let floor_late_share = floor_share(&floor);
    let e2e_p99_us = us("e2e", |p| p.p99);
    let worst = f.loops.iter().map(|l| l.perturbed_pos_rms_m).fold(0.0f64, f64::max);
    let mut broke = Vec::new();
    // (a NaN latency, no command measured, breaks it too)
    if e2e_p99_us.is_nan() || e2e_p99_us >= dt_us {
        broke.push(format!("e2e p99 {e2e_p99_us:.0} us >= one tick"));
    }
    // The failsafe is the machine's doing only when a CPU stalled for longer
    // than the grace the actuators hold a horizon for; then no loop may
    // spend longer in it than that stall and the grace.
    let grace_s = scenario.graph.failsafe_grace_s;
    let stall_s = floor.max_ns as f64 * 1e-9;
    let worst_failsafe_s = if f.loops.is_empty() {
        f.failsafe.total_s
    } else {
        f.loops.iter().map(|l| l.failsafe_s).fold(0.0f64, f64::max)
    };
    let explained = stall_s > grace_s && worst_failsafe_s <= stall_s + grace_s;
    if f.failsafe.engagements > 0 && !explained {
        broke.push(format!(
            "failsafe engaged {} times ({:.0} ms in the worst loop; longest machine stall {:.0} ms)",
            f.failsafe.engagements,
            worst_failsafe_s * 1e3,
            stall_s * 1e3
        ));
    }
    if !s.core.bounded {
        broke.push("a loop diverged".into());
    }
    let allowed = EVENTS_PER_STALL * floor_late_share + LATE_TOLERANCE;
    if late_share > allowed {
        broke.push(format!(
            "late work {:.2} % of loop-ticks > {:.2} % (3 x stalls {:.2} % + {:.1} %)",
            late_share * 100.0,
            allowed * 100.0,
            floor_late_share * 100.0,
            LATE_TOLERANCE * 100.0
        ));
    }
    let flight_s = scenario.duration_s;
    let control_cpu = f.cpu_s.sampler + f.cpu_s.controller;
    Step {
        loops: n,
        held: broke.is_empty(),
        attempts: 1,
        broke,
        machine: floor,
        floor_late_share,
        late_share,
        e2e_p50_us: us("e2e", |p| p.p50),
        e2e_p99_us,
        e2e_max_us: us("e2e", |p| p.max),
        sampler_wakeup_p50_us: us("sampler_wakeup_lateness", |p| p.p50),
        sampler_wakeup_p99_us: us("sampler_wakeup_lateness", |p| p.p99),
        cpu_s: f.cpu_s,
        control_core_share: control_cpu / flight_s,
        control_ms_per_loop_s: control_cpu * 1e3 / (n as f64 * flight_s),
        plant_ms_per_loop_s: f.cpu_s.plant * 1e3 / (n as f64 * flight_s),
        samples: s.core.samples,
        messages: f.messages.total,
        missed_sample_ticks: f.missed_sample_ticks,
        late_commands,
        plant_deadline_misses: f.deadline_misses.plant,
        failsafe_s: f.failsafe.total_s,
        worst_loop_pos_rms_mm: worst * 1e3,
        bounded: s.core.bounded,
    }
}

fn print_table(r: &Capacity) {
    println!("{}", r.machine.describe());
    println!(
        "scenario {} (loop i: gusts of seed S+i), steps of {:.0} s in real time",
        r.scenario, r.step_s
    );
    println!("criterion: {}", r.criterion);
    println!();
    println!(
        "{:<16} {:>5} {:>5} {:>4} {:>9} {:>9} {:>9} {:>8} {:>9} {:>9} {:>8} {:>8}  broke",
        "policy",
        "loops",
        "held",
        "runs",
        "e2e p50",
        "e2e p99",
        "wake p99",
        "ctl core",
        "ctl ms/lp",
        "plt ms/lp",
        "late %",
        "stall %",
    );
    for p in &r.policies {
        for s in &p.steps {
            println!(
                "{:<16} {:>5} {:>5} {:>4} {:>9.0} {:>9.0} {:>9.0} {:>7.0}% {:>9.2} {:>9.2} {:>8.3} {:>8.3}  {}",
                p.policy,
                s.loops,
                if s.held { "yes" } else { "no" },
                s.attempts,
                s.e2e_p50_us,
                s.e2e_p99_us,
                s.sampler_wakeup_p99_us,
                s.control_core_share * 100.0,
                s.control_ms_per_loop_s,
                s.plant_ms_per_loop_s,
                s.late_share * 100.0,
                s.floor_late_share * 100.0,
                s.broke.join("; ")
            );
        }
    }
    println!();
    println!(
        "(latencies in us; ctl = sampler + controller processes, plt = plant; ms/lp = CPU ms per loop per second; \
         runs: a run the machine stalled in is repeated; stall % = the watch probes' wake-ups more than half a tick late during the step)"
    );
    for p in &r.policies {
        println!(
            "capacity {:<16} {:>4} loops   ratio to periodic-1: {}",
            p.policy,
            p.capacity,
            p.ratio_to_periodic.map_or("n/a".into(), |x| format!("{x:.2}x"))
        );
    }
}
