//! `selftrig bench capacity`: how many control loops one graph on this
//! machine serves in real time, per trigger policy, and the ratio against
//! periodic sampling measured in the same invocation.

mod plot;

use super::super::common::CliError;
use super::super::common::PolicyOpts;
use super::super::run::{probe_machine, rt_requests_for, RtArgs};
use crate::cli::policy_choice::PolicyChoice;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use selftrig_runtime::ipc::{Clock, NodeReport, TickLoad, WaitMode};
use selftrig_runtime::launch::{launch, LaunchSpec};
use selftrig_runtime::loops::{LoopSpec, MAX_LOOPS};
use selftrig_runtime::policy::PolicySpec;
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

The whole ramp is run --ramps times (default 3), the policies interleaved
(ramp 1 of every policy, then ramp 2, ...): each ramp's capacity is
printed, the capacity is their median, and the ratio is of medians, with
each ramp's own ratio beside it.

Each step also records the watch probe's floor, sampler wake-up lateness,
CPU per process over the flight alone (each node reads its process's CPU
clock at START and at the end of its last tick: start-up and writing the
records are left out), per loop and per sample, and the samples answered
per tick (p50 / p99 / max over the flight's ticks: how bursty the load is).
Every loop flies its own variant of the scenario (--loops-seed, default 1:
its own phase of the gust schedule, gusts scaled, and its own first read),
so that loops do not all sample at the same ticks; all start on their
reference. Loops still drift into phase: a late wake-up serves every loop
due during it in one tick, and calm loops then hold M_max from that tick.
A policy with :spread=SHARE gives up at most that share of each hold to
read on the tick the fewest loops have booked (`selftrig run --spread`):
the default set measures the paper's trigger and adaptive with and
without it, and the table shows what it costs in samples per loop-second
and what it buys in samples per tick.
Whenever the paper's trigger is in the set, periodic sampling at its
equal rate joins it (unless --no-equal-rate): the median of its first
ramp's held steps' equal-rate intervals (each the main job's: whole
ticks per sample over the scored window). It samples
as often as the trigger does, so its CPU per sample is what sampling that
sparsely costs with no trigger to run.
From every step, a cost model is fitted per process (least squares):
CPU per tick = fixed + per loop-tick x N + per sample x samples per tick;
and per policy, fixed + per loop x N. The plant process
simulates every vehicle every tick whatever the policy (the physical world,
on its own CPU), so it bounds every policy's capacity alike; the report says
which condition broke each step. Writes capacity.json and capacity.{png,svg}
(p99 latency, CPU, CPU per loop vs N) into --out.";

/// The policies measured beside periodic 2 ms when none is named: the
/// paper's trigger and `adaptive`, each as it is and with a fifth of a
/// hold given up to keep the loops out of phase (`--spread`).
pub const DEFAULT_POLICIES: [&str; 4] = [
    "self-triggered",
    "self-triggered:spread=0.2",
    "adaptive",
    "adaptive:spread=0.2",
];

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
    /// Policies (repeatable), with parameters as `bench link --policies`
    /// takes them (`self-triggered:spread=0.2`, `adaptive:tol=0.5mm`,
    /// `periodic:4`); periodic sampling every tick is always measured
    /// first, as the baseline of the ratio [default: self-triggered,
    /// self-triggered:spread=0.2, adaptive, adaptive:spread=0.2].
    #[arg(long = "policy", value_name = "POLICY")]
    pub policies: Vec<PolicyChoice>,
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
    /// Ramps per policy, interleaved; the capacity is their median.
    #[arg(long, value_name = "R", default_value_t = 3)]
    pub ramps: u32,
    /// Leave out periodic at the paper's trigger's equal rate (the median
    /// of its first ramp's held steps' equal rates), which otherwise joins
    /// the set whenever `self-triggered` is in it.
    #[arg(long)]
    pub no_equal_rate: bool,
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
    /// Which ramp it belongs to, from 0.
    pub ramp: u32,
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
    /// CPU time over the flight per process, s.
    pub cpu_s: selftrig_runtime::summary::PerNode<f64>,
    /// Sampler + controller CPU over the flight per sample answered, us.
    pub control_us_per_sample: f64,
    /// Plant CPU over the flight per loop-tick (one vehicle, one tick), us.
    pub plant_us_per_loop_tick: f64,
    /// Samples the controller answered per tick, over the flight's ticks.
    pub samples_per_tick: TickLoad,
    /// The periodic interval, in whole ticks, that samples as often as this
    /// step's loops did over the scored window (the main job's equal rate;
    /// 0 for a run that failed).
    pub equal_rate_ticks: u64,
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

/// One policy's ramps.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyCapacity {
    pub policy: String,
    /// The median of the ramps' capacities (the lower middle one for an
    /// even count; 0: not even one loop).
    pub capacity: usize,
    /// Each ramp's capacity: the largest N that held in it.
    pub ramp_capacities: Vec<usize>,
    /// capacity / periodic's capacity, medians both (None when periodic held none).
    pub ratio_to_periodic: Option<f64>,
    /// Each ramp's capacity / periodic's in the same ramp.
    pub ramp_ratios: Vec<Option<f64>>,
    /// The cost model of each process fitted to this policy's steps alone:
    /// fixed us per tick + us per loop-tick x N (samples folded in).
    pub cost: Vec<LineFit>,
    /// Every ramp's steps, by ramp then loops.
    pub steps: Vec<Step>,
}

/// CPU us per tick = fixed + per_loop x N, for one process and policy.
#[derive(Debug, Clone, Serialize)]
pub struct LineFit {
    pub process: String,
    pub fixed_us_per_tick: f64,
    pub us_per_loop_tick: f64,
    /// Steps fitted.
    pub steps: usize,
}

/// CPU us per tick = fixed + per_loop_tick x N + per_sample x samples per
/// tick, for one process, fitted to every policy's steps together (the
/// policies' different samples per loop-tick separate the last two terms).
#[derive(Debug, Clone, Serialize)]
pub struct CostModel {
    pub process: String,
    pub fixed_us_per_tick: f64,
    pub us_per_loop_tick: f64,
    pub us_per_sample: f64,
    /// Root mean square residual, us per tick.
    pub rms_us_per_tick: f64,
    pub steps: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Capacity {
    /// The probe before the first step, alone.
    pub machine: MachineFloor,
    pub scenario: String,
    pub step_s: f64,
    pub criterion: String,
    /// Ramps per policy.
    pub ramps: u32,
    pub policies: Vec<PolicyCapacity>,
    /// Per process, over every policy's steps (None: too few steps to fit).
    pub cost_model: Vec<Option<CostModel>>,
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
    if !(1..=9).contains(&a.ramps) {
        return bad(format!("invalid --ramps {}: 1 to 9", a.ramps));
    }
    Ok(())
}

pub fn run_capacity(a: CapacityArgs) -> Result<ExitCode, CliError> {
    check(&a)?;
    let mut scenario = Scenario::load(&a.scenario)?;
    super::super::common::apply_run_overrides(&mut scenario, None, Some(a.step_s))?;
    let asked = if a.policies.is_empty() {
        DEFAULT_POLICIES
            .iter()
            .map(|p| p.parse().expect("the default policies parse"))
            .collect()
    } else {
        a.policies.clone()
    };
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
    let baseline = PolicyChoice {
        interval: Some(1),
        ..PolicyChoice::of(PolicyKind::Periodic)
    };
    let mut specs: Vec<PolicySpec> = Vec::new();
    for choice in std::iter::once(&baseline).chain(&asked) {
        let spec = choice.apply(&PolicyOpts::default()).resolve(&scenario)?;
        // (the baseline, or a policy named twice, is measured once)
        if !specs.iter().any(|s| s.label() == spec.label()) {
            specs.push(spec);
        }
    }
    // ramp_caps[policy][ramp], steps[policy]
    let mut ramp_caps = vec![Vec::new(); specs.len()];
    let mut all_steps: Vec<Vec<Step>> = vec![Vec::new(); specs.len()];
    // The paper's trigger, whose first ramp names the equal-rate interval.
    let trigger = specs.iter().position(|s| s.kind == PolicyKind::SelfTriggered);
    // Ramps interleaved: a slow spell of the machine lands on every policy alike.
    for ramp in 0..a.ramps {
        let mut pi = 0;
        while pi < specs.len() {
            let policy = specs[pi];
            let measure = |n: usize, steps: &mut Vec<Step>| -> Result<bool, CliError> {
                let mut attempts = 0;
                let step = loop {
                    attempts += 1;
                    bar.set_message(format!(
                        "ramp {}/{}: {}: {n} loops (attempt {attempts})",
                        ramp + 1,
                        a.ramps,
                        policy.label()
                    ));
                    // The machine's own behaviour during the step: a probe one
                    // priority level above the plant on the plant's CPU (a few
                    // us every tick), for the whole run.
                    let watches: Vec<_> = watch_specs(&rt, scenario.control.dt_s, a.step_s)
                        .into_iter()
                        .map(|w| std::thread::spawn(move || selftrig_runtime::probe::run(&w)))
                        .collect();
                    let out_dir = out
                        .join(policy.label())
                        .join(format!("ramp{ramp}"))
                        .join(format!("loops{n}"));
                    let spec = LaunchSpec {
                        scenario: scenario.clone(),
                        policy,
                        clock: Clock::Wall,
                        wait: WaitMode::Block,
                        rt: rt.clone(),
                        out_dir: out_dir.clone(),
                        exe: exe.clone(),
                        faults: Vec::new(),
                        record_trajectory: false,
                        record: false,
                        machine: None,
                        loops: LoopSpec::new(n as u64, Some(a.loops_seed))
                            .map_err(|e| CliError::Usage(e.to_string()))?,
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
                        Ok(o) => step_of(n, &o.summary, floor, &scenario, tick_load(&out_dir)),
                        // A graph that could not even finish did not hold.
                        Err(e) => failed_step(n, floor, e.to_string()),
                    };
                    step.attempts = attempts;
                    step.ramp = ramp;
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
            let mut steps = Vec::new();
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
            if ramp == 0 && Some(pi) == trigger && !a.no_equal_rate {
                // Periodic at the trigger's own mean rate joins the set (after
                // every asked policy, so the ramps stay interleaved): the
                // same samples per loop-second, with no trigger to run.
                if let Some(interval) = equal_rate_interval(&steps) {
                    let choice = PolicyChoice {
                        interval: Some(interval),
                        ..PolicyChoice::of(PolicyKind::Periodic)
                    };
                    let spec = choice.apply(&PolicyOpts::default()).resolve(&scenario)?;
                    if !specs.iter().any(|s| s.label() == spec.label()) {
                        specs.push(spec);
                        ramp_caps.push(Vec::new());
                        all_steps.push(Vec::new());
                    }
                }
            }
            ramp_caps[pi].push(good);
            all_steps[pi].extend(steps);
            pi += 1;
        }
    }
    bar.finish_and_clear();
    let mut policies: Vec<PolicyCapacity> = specs
        .iter()
        .zip(ramp_caps)
        .zip(all_steps)
        .map(|((policy, caps), steps)| PolicyCapacity {
            policy: policy.label(),
            capacity: median(&caps),
            cost: line_fits(&steps, &scenario),
            ramp_capacities: caps,
            ratio_to_periodic: None,
            ramp_ratios: Vec::new(),
            steps,
        })
        .collect();
    let periodic = policies[0].capacity;
    let periodic_ramps = policies[0].ramp_capacities.clone();
    for p in &mut policies {
        p.ratio_to_periodic = (periodic > 0).then(|| p.capacity as f64 / periodic as f64);
        p.ramp_ratios = p
            .ramp_capacities
            .iter()
            .zip(&periodic_ramps)
            .map(|(&c, &base)| (base > 0).then(|| c as f64 / base as f64))
            .collect();
    }
    let every_step: Vec<&Step> = policies.iter().flat_map(|p| &p.steps).collect();
    let cost_model = PROCESSES
        .iter()
        .map(|&(name, pick)| cost_model(name, pick, &every_step, &scenario))
        .collect();
    let result = Capacity {
        machine,
        scenario: scenario.name.clone(),
        step_s: a.step_s,
        criterion: criterion(scenario.control.dt_s),
        ramps: a.ramps,
        policies,
        cost_model,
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
        ramp: 0,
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
        control_us_per_sample: f64::NAN,
        plant_us_per_loop_tick: f64::NAN,
        samples_per_tick: TickLoad::default(),
        equal_rate_ticks: 0,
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

/// The samples answered per tick, from the controller process's report in
/// the step's directory (the summary does not carry it).
fn tick_load(dir: &std::path::Path) -> TickLoad {
    std::fs::read_to_string(dir.join("controller.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<NodeReport>(&t).ok())
        .and_then(|r| r.samples_per_tick)
        .unwrap_or_default()
}

/// Judge one step by the criterion.
pub fn step_of(n: usize, s: &GraphSummary, floor: MachineFloor, scenario: &Scenario, load: TickLoad) -> Step {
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
        ramp: 0,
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
        control_us_per_sample: control_cpu * 1e6 / s.core.samples.max(1) as f64,
        plant_us_per_loop_tick: f.cpu_s.plant * 1e6 / (n as f64 * ticks),
        samples_per_tick: load,
        equal_rate_ticks: s.core.equal_rate_ticks(),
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

/// The periodic interval, in whole ticks, that samples as often as `steps`
/// did: the median of the held steps' equal rates, if any held.
fn equal_rate_interval(steps: &[Step]) -> Option<usize> {
    let held: Vec<usize> = steps
        .iter()
        .filter(|s| s.held && s.equal_rate_ticks > 0)
        .map(|s| s.equal_rate_ticks as usize)
        .collect();
    (!held.is_empty()).then(|| median(&held))
}

/// The median of `xs` (the lower middle one for an even count; 0 for none).
fn median(xs: &[usize]) -> usize {
    let mut v = xs.to_vec();
    v.sort_unstable();
    v.get(v.len().saturating_sub(1) / 2).copied().unwrap_or(0)
}

type Pick = fn(&selftrig_runtime::summary::PerNode<f64>) -> f64;

/// The processes the cost model is fitted for, and their CPU in a step.
const PROCESSES: [(&str, Pick); 3] = [
    ("plant", |c| c.plant),
    ("sampler", |c| c.sampler),
    ("controller", |c| c.controller),
];

/// A step's (N, samples per tick, CPU us per tick of `pick`), if it ran.
fn point(s: &Step, pick: Pick, scenario: &Scenario) -> Option<(f64, f64, f64)> {
    let ticks = scenario.ticks() as f64;
    let cpu = pick(&s.cpu_s);
    (s.samples > 0 && cpu > 0.0).then(|| (s.loops as f64, s.samples as f64 / ticks, cpu * 1e6 / ticks))
}

/// Least squares of y = X b for up to 3 columns (normal equations, solved
/// by elimination); None when they do not determine b.
fn least_squares<const K: usize>(rows: &[([f64; K], f64)]) -> Option<[f64; K]> {
    if rows.len() < K + 1 {
        return None;
    }
    let mut m = [[0.0; K]; K];
    let mut v = [0.0; K];
    for (x, y) in rows {
        for i in 0..K {
            v[i] += x[i] * y;
            for j in 0..K {
                m[i][j] += x[i] * x[j];
            }
        }
    }
    for c in 0..K {
        let p = (c..K).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))?;
        if m[p][c].abs() < 1e-9 * m[c][c].abs().max(1.0) {
            return None;
        }
        m.swap(c, p);
        v.swap(c, p);
        for r in 0..K {
            if r != c {
                let f = m[r][c] / m[c][c];
                let pivot = m[c];
                for (x, p) in m[r].iter_mut().zip(pivot) {
                    *x -= f * p;
                }
                v[r] -= f * v[c];
            }
        }
    }
    Some(std::array::from_fn(|i| v[i] / m[i][i]))
}

/// Each process's fixed + per loop-tick fit over one policy's steps.
fn line_fits(steps: &[Step], scenario: &Scenario) -> Vec<LineFit> {
    PROCESSES
        .iter()
        .filter_map(|&(name, pick)| {
            let rows: Vec<([f64; 2], f64)> = steps
                .iter()
                .filter_map(|s| point(s, pick, scenario))
                .map(|(n, _, y)| ([1.0, n], y))
                .collect();
            least_squares(&rows).map(|[fixed, per_loop]| LineFit {
                process: name.into(),
                fixed_us_per_tick: fixed,
                us_per_loop_tick: per_loop,
                steps: rows.len(),
            })
        })
        .collect()
}

/// One process's fixed + per loop-tick + per sample fit over every step.
fn cost_model(name: &str, pick: Pick, steps: &[&Step], scenario: &Scenario) -> Option<CostModel> {
    let rows: Vec<([f64; 3], f64)> = steps
        .iter()
        .filter_map(|s| point(s, pick, scenario))
        .map(|(n, smp, y)| ([1.0, n, smp], y))
        .collect();
    let [fixed, per_loop, per_sample] = least_squares(&rows)?;
    let rms = (rows
        .iter()
        .map(|(x, y)| (y - fixed - per_loop * x[1] - per_sample * x[2]).powi(2))
        .sum::<f64>()
        / rows.len() as f64)
        .sqrt();
    Some(CostModel {
        process: name.into(),
        fixed_us_per_tick: fixed,
        us_per_loop_tick: per_loop,
        us_per_sample: per_sample,
        rms_us_per_tick: rms,
        steps: rows.len(),
    })
}

fn print_table(r: &Capacity) {
    println!("{}", r.machine.describe());
    println!(
        "scenario {} (loop i: its own gust phase and first read, seed S+i), steps of {:.0} s in real time, {} ramps \
         per policy, interleaved",
        r.scenario, r.step_s, r.ramps
    );
    println!("criterion: {}", r.criterion);
    println!();
    println!(
        "{:<24} {:>4} {:>5} {:>5} {:>4} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>10} {:>11} {:>8} {:>7} {:>7}  broke",
        "policy",
        "ramp",
        "loops",
        "held",
        "runs",
        "e2e p50",
        "e2e p99",
        "wake p99",
        "ctl core",
        "ctl ms/lp",
        "ctl us/smp",
        "plt us/lptk",
        "smp/tick",
        "smp/lp/s",
        "late %",
        "stall %",
    );
    for p in &r.policies {
        for s in &p.steps {
            let load = s.samples_per_tick;
            println!(
                "{:<24} {:>4} {:>5} {:>5} {:>4} {:>8.0} {:>8.0} {:>8.0} {:>7.0}% {:>9.2} {:>10.1} {:>11.2} {:>11} {:>8.1} \
                 {:>7.3} {:>7.3}  {}",
                p.policy,
                s.ramp + 1,
                s.loops,
                if s.held { "yes" } else { "no" },
                s.attempts,
                s.e2e_p50_us,
                s.e2e_p99_us,
                s.sampler_wakeup_p99_us,
                s.control_core_share * 100.0,
                s.control_ms_per_loop_s,
                s.control_us_per_sample,
                s.plant_us_per_loop_tick,
                format!("{}/{}/{}", load.p50, load.p99, load.max),
                s.samples as f64 / (s.loops as f64 * r.step_s),
                s.late_share * 100.0,
                s.floor_late_share * 100.0,
                s.broke.join("; ")
            );
        }
    }
    println!();
    println!(
        "(latencies in us; ctl = sampler + controller processes, plt = plant; CPU over the flight only; ms/lp = CPU \
         ms per loop per second; us/smp = CPU us per sample answered; us/lptk = CPU us per loop-tick; smp/lp/s = samples per loop-second; smp/tick = \
         samples answered in one tick, p50/p99/max over the flight's ticks; runs: a run the machine stalled in is \
         repeated; stall % = the watch probes' wake-ups more than half a tick late during the step)"
    );
    println!();
    println!("cost model, CPU us per tick = fixed + per loop-tick x N + per sample x samples per tick (least squares over every step of every policy):");
    println!(
        "  {:<11} {:>13} {:>13} {:>11} {:>13} {:>6}",
        "process", "fixed us/tick", "us/loop-tick", "us/sample", "rms us/tick", "steps"
    );
    for (m, (name, _)) in r.cost_model.iter().zip(PROCESSES) {
        match m {
            Some(m) => println!(
                "  {:<11} {:>13.1} {:>13.2} {:>11.2} {:>13.1} {:>6}",
                m.process, m.fixed_us_per_tick, m.us_per_loop_tick, m.us_per_sample, m.rms_us_per_tick, m.steps
            ),
            None => println!("  {name:<11} (too few steps to fit)"),
        }
    }
    println!(
        "  (fixed: N^0, the process's own tick; per loop-tick: grows as N; per sample: as N x samples per loop-tick)"
    );
    println!("per policy, CPU us per tick = fixed + per loop x N (samples folded in):");
    for p in &r.policies {
        let fits: Vec<String> = p
            .cost
            .iter()
            .map(|f| format!("{} {:.1} + {:.2} N", f.process, f.fixed_us_per_tick, f.us_per_loop_tick))
            .collect();
        println!("  {:<24} {}", p.policy, fits.join("   "));
    }
    println!();
    for p in &r.policies {
        let ramps: Vec<String> = p.ramp_capacities.iter().map(|c| c.to_string()).collect();
        let ratios: Vec<String> = p
            .ramp_ratios
            .iter()
            .map(|x| x.map_or("n/a".into(), |x| format!("{x:.2}x")))
            .collect();
        let (lo, hi) = (
            p.ramp_capacities.iter().min().copied().unwrap_or(0),
            p.ramp_capacities.iter().max().copied().unwrap_or(0),
        );
        println!(
            "capacity {:<24} {:>4} loops (median of ramps {}; spread {lo}-{hi})   ratio to periodic-1: {} (per ramp: {})",
            p.policy,
            p.capacity,
            ramps.join(", "),
            p.ratio_to_periodic.map_or("n/a".into(), |x| format!("{x:.2}x")),
            ratios.join(", ")
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A step whose loops sampled at the equal rate of `equal_rate_ticks`.
    fn step(equal_rate_ticks: u64, held: bool) -> Step {
        Step {
            equal_rate_ticks,
            held,
            ..failed_step(1, MachineFloor::default(), String::new())
        }
    }

    #[test]
    fn the_equal_rate_interval_counts_the_held_steps_alone() {
        let steps = [step(50, true), step(12, true), step(13, true), step(1, false)];
        assert_eq!(equal_rate_interval(&steps), Some(13), "the median of 50, 12, 13");
        assert_eq!(equal_rate_interval(&steps[3..]), None, "no step held");
        assert_eq!(equal_rate_interval(&[step(0, true)]), None, "a step without samples");
        assert_eq!(
            equal_rate_interval(&[step(selftrig_runtime::messages::MAX_HORIZON as u64, true)]),
            Some(selftrig_runtime::messages::MAX_HORIZON),
            "the longest horizon passes through"
        );
    }

    /// The default policies parse, resolve on the default scenario, and
    /// each has its own label (its directory and its row).
    #[test]
    fn the_default_policies_parse_and_resolve_each_to_its_own_label() {
        let scenario = Scenario::load("gusty-hover").unwrap();
        let labels: Vec<String> = DEFAULT_POLICIES
            .iter()
            .map(|p| {
                let choice: PolicyChoice = p.parse().unwrap();
                choice.apply(&PolicyOpts::default()).resolve(&scenario).unwrap().label()
            })
            .collect();
        assert_eq!(
            labels,
            [
                "self-triggered",
                "self-triggered-spread0.2",
                "adaptive",
                "adaptive-spread0.2"
            ]
        );
    }
}
