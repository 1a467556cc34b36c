//! `selftrig bench`: quick in-binary measurements of the hot paths, for a
//! machine at hand (the criterion benches in `benches/` are the careful ones).
//!
//! Both subcommands interleave and repeat their measurements and report
//! medians, so that a noisy machine moves the numbers less than one timing
//! would. Nothing here asserts a time: it only reports.

use super::common::{CliError, ScenarioArg};
use super::run::{probe_machine, rt_requests_for, ProbeArgs, RtArgs};
use clap::{Args, Subcommand};
use selftrig_runtime::inproc;
use selftrig_runtime::ipc::{Clock, WaitMode};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_scheduler::workload::error_vectors;
use selftrig_scheduler::{LinearDesign, LiteralKronecker, Reference, Rule, TriggerPolicy, TriggerTable};
use serde_json::json;
use std::hint::black_box;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time one trigger decision: the hot-path table vs the literal Kronecker form.
    #[command(long_about = SCHEDULER_ABOUT)]
    Scheduler(SchedulerArgs),
    /// Time a whole in-process closed-loop run and print its real-time factor.
    #[command(long_about = SIM_ABOUT)]
    Sim(SimBenchArgs),
    /// Per-hop and end-to-end latency of the process graph vs raw iceoryx2 ping-pong.
    #[command(long_about = latency::LATENCY_ABOUT)]
    Latency(latency::LatencyArgs),
    /// The machine's wake-up floor alone: the probe `run --clock wall` runs first.
    #[command(long_about = MACHINE_ABOUT)]
    Machine(MachineArgs),
    /// How many loops one graph serves in real time, per policy, and the ratio to periodic.
    #[command(long_about = capacity::CAPACITY_ABOUT)]
    Capacity(capacity::CapacityArgs),
    /// Each policy through the shaped two-site link at each rate (`--link`).
    #[command(long_about = link::LINK_ABOUT)]
    Link(Box<link::LinkBenchArgs>),
    /// One end of the raw ping-pong (started by `bench latency`).
    #[command(hide = true)]
    LatencyPeer(latency::LatencyPeerArgs),
}

const SCHEDULER_ABOUT: &str = "\
Time one self-trigger decision m_k = decide(xi_k) in two forms that compute
the same sigma_1..sigma_M_max:

  hot          TriggerTable::decide, the reduced test the controller runs
               (three channel sums, then three multiply-adds per horizon step)
  literal      LiteralKronecker::decide, eqs. (24)-(26) verbatim
               (576-dim Kronecker state, one 576x576 mat-vec per step),
               stopping at the first violation as the hot path does
  literal-all  LiteralKronecker::decide_all, the same without the early stop
               (every sigma up to M_max, then the rule)

for M_max 10 and 50, cl reference, default gains and 2 ms tick, on a fixed
pseudo-random set of 64 error vectors. Rounds rotate the three forms and
alternate the two horizons; each reported figure is the median over rounds
of the mean ns per decision within a round. ratio = literal_ns / hot_ns (the
fair one: same early stop), ratio_literal_all = literal_all_ns / hot_ns. The
literal forms take milliseconds per decision, so they run only a few
decisions per round. The run also checks that all forms pick the same m_k on
every vector (decisions_agree).
Takes about 5-15 s.";

const MACHINE_ABOUT: &str = "\
The probe `selftrig run --clock wall` and `bench latency` run before their
graphs, alone: a thread placed as the plant would be (the same --cpu-plant,
--fifo-priority + 10, mlockall and hold flags as `run`) sleeps with an
absolute clock_nanosleep to every tick boundary and records how late it woke,
like `cyclictest -m -p 60 -a 0 -t 1 -i 2000 -D S`. Prints the percentiles
(--json: the MachineFloor object summary.json carries as `machine`).";

const SIM_ABOUT: &str = "\
Time inproc::simulate (the three nodes in lockstep in one thread, sim clock)
on a scenario for the periodic baseline (every tick) and the self-triggered
policy, median of --runs runs after one warm-up. Writing output files is not
part of it (nothing is written). real-time factor = simulated seconds /
median wall seconds; the target is at least 1000. The same factor from the
thread's CPU time is shown too: on a loaded machine the wall figure also
counts time other processes took the core.";

#[derive(Debug, Clone, Args)]
pub struct SchedulerArgs {
    /// Number of interleaved rounds (each round times every form and horizon once).
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rounds: u32,
    /// Print {"results": [{"m_max", "hot_ns", "literal_ns", "literal_all_ns",
    /// "ratio", "ratio_literal_all", "decisions_agree", ...}, ...]}.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
pub struct MachineArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Seconds to probe.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub probe_s: f64,
    /// Print the MachineFloor as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
pub struct SimBenchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Timed runs per policy (after one warm-up run each); the median is reported.
    #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub runs: u32,
    /// Print {"results": [{"policy", "sim_s", "median_s", "min_s", "rtf", ...}, ...]}.
    #[arg(long)]
    pub json: bool,
}

pub fn run(c: BenchCommand) -> Result<ExitCode, CliError> {
    match c {
        BenchCommand::Scheduler(a) => run_scheduler(a),
        BenchCommand::Sim(a) => run_sim(a),
        BenchCommand::Latency(a) => latency::run_latency(a),
        BenchCommand::Machine(a) => run_machine(a),
        BenchCommand::Capacity(a) => capacity::run_capacity(a),
        BenchCommand::LatencyPeer(a) => latency::run_peer(a),
        BenchCommand::Link(a) => link::run_link_bench(*a),
    }
}

/// `bench latency`: the process graph against raw iceoryx2.
mod latency;

/// `bench capacity`: loops per graph, per policy.
mod capacity;
/// `bench link`: policies against link rates.
mod link;

/// The horizons the scheduler benchmark compares.
const M_MAX: [usize; 2] = [10, 50];
/// Size of the fixed error-vector set.
const XI_COUNT: usize = 64;
/// Wall time one hot-path batch should take (many decisions: timer noise is negligible).
const HOT_BATCH: Duration = Duration::from_millis(20);
/// Wall time one literal batch should take (a few decisions of ~1-20 ms each).
const LITERAL_BATCH: Duration = Duration::from_millis(60);

pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Mean ns per call of `f(i)` over `iters` calls, `i` cycling through `0..n`
/// (a compare and reset, not a division, so the loop adds about 1 ns).
fn time_per_call(iters: u64, n: usize, mut f: impl FnMut(usize) -> u32) -> f64 {
    let mut acc = 0u64;
    let mut i = 0usize;
    let start = Instant::now();
    for _ in 0..iters {
        acc = acc.wrapping_add(u64::from(f(black_box(i))));
        i += 1;
        if i == n {
            i = 0;
        }
    }
    let el = start.elapsed();
    black_box(acc);
    el.as_nanos() as f64 / iters as f64
}

/// Calls that fill `target` at `ns_per_call`, at least `min`.
fn iters_for(target: Duration, ns_per_call: f64, min: u64) -> u64 {
    ((target.as_nanos() as f64 / ns_per_call.max(0.1)) as u64).max(min)
}

/// The three timed forms of one decision.
#[derive(Debug, Clone, Copy)]
enum Form {
    /// `TriggerTable::decide`.
    Hot,
    /// `LiteralKronecker::decide`: stops at the first violation, as the hot path.
    Literal,
    /// `LiteralKronecker::decide_all`: the whole horizon, every time.
    LiteralAll,
}

const FORMS: [Form; 3] = [Form::Hot, Form::Literal, Form::LiteralAll];

struct Forms {
    m_max: usize,
    table: TriggerTable,
    literal: LiteralKronecker,
    /// Decisions per round, per [`Form`].
    iters: [u64; 3],
    /// Mean ns per decision, one per round, per [`Form`].
    ns: [Vec<f64>; 3],
    at_m_max: usize,
    mean_m: f64,
    agree: bool,
}

impl Forms {
    fn decide(&self, form: Form, xi: &[f64; 12], rule: Rule) -> u32 {
        match form {
            Form::Hot => self.table.decide(xi, rule).m,
            Form::Literal => self.literal.decide(xi, rule).m,
            Form::LiteralAll => self.literal.decide_all(xi, rule).m,
        }
    }

    fn time(&self, form: Form, iters: u64, xis: &[[f64; 12]], rule: Rule) -> f64 {
        time_per_call(iters, xis.len(), |i| self.decide(form, &xis[i], rule))
    }
}

fn run_scheduler(a: SchedulerArgs) -> Result<ExitCode, CliError> {
    let design = LinearDesign::default();
    let reference = Reference::ClosedLoop;
    let rule = Rule::First;
    let xis = error_vectors(XI_COUNT);
    let run_err = |e: selftrig_scheduler::DesignError| CliError::Run(e.to_string());

    let mut forms = Vec::new();
    for m_max in M_MAX {
        let mut f = Forms {
            m_max,
            table: TriggerTable::new(&design, reference, m_max).map_err(run_err)?,
            literal: LiteralKronecker::new(&design, reference, m_max).map_err(run_err)?,
            iters: [0; 3],
            ns: [Vec::new(), Vec::new(), Vec::new()],
            at_m_max: 0,
            mean_m: 0.0,
            agree: true,
        };
        // Same decisions on every vector in all three forms (and a warm-up).
        let mut sum_m = 0u64;
        for xi in &xis {
            let [hot, lit, all] = FORMS.map(|form| f.decide(form, xi, rule));
            f.agree &= hot == lit && hot == all;
            f.at_m_max += usize::from(hot as usize == m_max);
            sum_m += u64::from(hot);
        }
        f.mean_m = sum_m as f64 / xis.len() as f64;
        // Calibrate batch sizes from a short timing of each form.
        for (k, form) in FORMS.into_iter().enumerate() {
            f.iters[k] = match form {
                Form::Hot => iters_for(HOT_BATCH, f.time(form, 100_000, &xis, rule), 10_000),
                _ => iters_for(LITERAL_BATCH, f.time(form, 2, &xis, rule), 3),
            };
        }
        forms.push(f);
    }

    for round in 0..a.rounds as usize {
        // Rotate the order so no form always runs right after another.
        let horizons: Vec<usize> = if round % 2 == 1 {
            (0..forms.len()).rev().collect()
        } else {
            (0..forms.len()).collect()
        };
        for &idx in &horizons {
            let f = &mut forms[idx];
            for j in 0..FORMS.len() {
                let k = (j + round) % FORMS.len();
                let ns = f.time(FORMS[k], f.iters[k], &xis, rule);
                f.ns[k].push(ns);
            }
        }
    }

    let results: Vec<_> = forms
        .iter_mut()
        .map(|f| {
            let [hot_ns, literal_ns, literal_all_ns] = [0, 1, 2].map(|k| median(&mut f.ns[k]));
            // `median` sorted the rounds: the first is the fastest.
            let [hot_min, lit_min, all_min] = [0, 1, 2].map(|k| f.ns[k][0]);
            json!({
                "m_max": f.m_max,
                "hot_ns": hot_ns,
                "literal_ns": literal_ns,
                "literal_all_ns": literal_all_ns,
                "ratio": literal_ns / hot_ns,
                "ratio_literal_all": literal_all_ns / hot_ns,
                "hot_min_ns": hot_min,
                "literal_min_ns": lit_min,
                "literal_all_min_ns": all_min,
                "rounds": a.rounds,
                "hot_decisions_per_round": f.iters[0],
                "literal_decisions_per_round": f.iters[1],
                "literal_all_decisions_per_round": f.iters[2],
                "xi_vectors": xis.len(),
                "fraction_at_m_max": f.at_m_max as f64 / xis.len() as f64,
                "mean_m": f.mean_m,
                "decisions_agree": f.agree,
            })
        })
        .collect();

    let adaptive_ns = adaptive_decision_ns(&design, a.rounds);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "results": results, "adaptive_ns": adaptive_ns })).expect("json")
        );
    } else {
        println!(
            "trigger decision, cl reference, rule first, {} error vectors, median of {} rounds",
            xis.len(),
            a.rounds
        );
        println!(
            "{:>6} {:>10} {:>12} {:>10} {:>14} {:>10} {:>8} {:>9} {:>7}",
            "M_max", "hot ns", "literal ns", "ratio", "literal-all ns", "ratio all", "mean m", "m=M_max", "agree"
        );
        let num = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        for r in &results {
            println!(
                "{:>6} {:>10.2} {:>12.0} {:>10.0} {:>14.0} {:>10.0} {:>8.2} {:>8.0}% {:>7}",
                r["m_max"].as_u64().unwrap_or(0),
                num(r, "hot_ns"),
                num(r, "literal_ns"),
                num(r, "ratio"),
                num(r, "literal_all_ns"),
                num(r, "ratio_literal_all"),
                num(r, "mean_m"),
                100.0 * num(r, "fraction_at_m_max"),
                r["decisions_agree"].as_bool().unwrap_or(false),
            );
        }
        println!(
            "literal = eqs. (24)-(26) stopping at the first violation like the hot path (ratio = literal / hot); \
literal-all = the same form over the whole horizon (ratio all)"
        );
        println!("adaptive decision (1 mm / 1.5 mrad, M50): {adaptive_ns:.2} ns");
    }
    if forms.iter().any(|f| !f.agree) {
        eprintln!("warning: the hot and literal forms chose different m_k on some vectors");
    }
    Ok(ExitCode::SUCCESS)
}

fn run_machine(a: MachineArgs) -> Result<ExitCode, CliError> {
    let scenario = Scenario::load(&a.scenario.scenario)?;
    let probe = ProbeArgs {
        no_probe: false,
        probe_s: a.probe_s,
    }
    .duration()?;
    let rt = rt_requests_for(&a.rt, &scenario.graph, Clock::Wall, WaitMode::Block)?;
    let floor = probe_machine(&rt, scenario.control.dt_s, probe)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&floor).expect("json"));
    } else {
        println!("{}", floor.describe());
    }
    Ok(ExitCode::SUCCESS)
}

/// The adaptive policy's decision on the fixed workload, ns (median of rounds).
fn adaptive_decision_ns(design: &LinearDesign, rounds: u32) -> f64 {
    let inputs = selftrig_scheduler::workload::decision_inputs(XI_COUNT);
    let mut policy = selftrig_scheduler::Adaptive::new(design, 50, 0.001, 0.0015).expect("valid adaptive settings");
    let mut ns: Vec<f64> = (0..rounds.max(1))
        .map(|_| time_per_call(200_000, inputs.len(), |i| policy.decide(&inputs[i]).m))
        .collect();
    median(&mut ns)
}

fn run_sim(a: SimBenchArgs) -> Result<ExitCode, CliError> {
    let scenario = Scenario::load(&a.scenario.scenario)?;
    let policies = [
        PolicySpec::resolve(
            &scenario,
            &PolicyOverrides {
                kind: Some(PolicyKind::Periodic),
                interval_ticks: Some(1),
                ..Default::default()
            },
        )?,
        PolicySpec::resolve(
            &scenario,
            &PolicyOverrides {
                kind: Some(PolicyKind::SelfTriggered),
                ..Default::default()
            },
        )?,
    ];
    let sim_s = scenario.ticks() as f64 * scenario.control.dt_s;
    // Wall time, and this thread's CPU time (what a loaded machine steals
    // shows in the first only).
    let simulate = |p: &PolicySpec| -> Result<(f64, f64, usize), CliError> {
        let (start, cpu0) = (Instant::now(), thread_cpu_s());
        let out = inproc::simulate(&scenario, p).map_err(|e| CliError::Run(e.to_string()))?;
        let (el, cpu) = (start.elapsed().as_secs_f64(), thread_cpu_s() - cpu0);
        Ok((el, cpu, black_box(out).samples.len()))
    };
    let mut samples = [0usize; 2];
    for (i, p) in policies.iter().enumerate() {
        samples[i] = simulate(p)?.2; // warm-up
    }
    // Interleave the policies run by run.
    let mut times: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut cpu: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for _ in 0..a.runs {
        for (i, p) in policies.iter().enumerate() {
            let (wall, c, _) = simulate(p)?;
            times[i].push(wall);
            cpu[i].push(c);
        }
    }
    let results: Vec<_> = policies
        .iter()
        .zip(times.iter_mut().zip(cpu.iter_mut()))
        .zip(samples)
        .map(|((p, (t, c)), n)| {
            let med = median(t);
            let cpu_med = median(c);
            json!({
                "policy": p.label(),
                "scenario": scenario.name,
                "sim_s": sim_s,
                "ticks": scenario.ticks(),
                "samples": n,
                "runs": a.runs,
                "median_s": med,
                "min_s": t[0],
                "rtf": sim_s / med,
                "cpu_median_s": cpu_med,
                "cpu_rtf": sim_s / cpu_med,
                "us_per_tick": med * 1e6 / scenario.ticks() as f64,
            })
        })
        .collect();
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "results": results })).expect("json")
        );
    } else {
        println!(
            "inproc::simulate, scenario {}, {} s simulated, median of {} runs (no output written)",
            scenario.name, sim_s, a.runs
        );
        println!(
            "{:<16} {:>8} {:>11} {:>9} {:>9} {:>12} {:>9}",
            "policy", "samples", "median ms", "min ms", "us/tick", "real-time x", "(cpu) x"
        );
        for r in &results {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            println!(
                "{:<16} {:>8} {:>11.2} {:>9.2} {:>9.3} {:>12.0} {:>9.0}",
                r["policy"].as_str().unwrap_or("?"),
                r["samples"].as_u64().unwrap_or(0),
                f("median_s") * 1e3,
                f("min_s") * 1e3,
                f("us_per_tick"),
                f("rtf"),
                f("cpu_rtf"),
            );
        }
        println!("real-time x = simulated s / median wall s; (cpu) x uses this thread's CPU time instead");
    }
    Ok(ExitCode::SUCCESS)
}

/// CPU time consumed by the calling thread, s.
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_THREAD_CPUTIME_ID always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_vectors_are_fixed_and_mixed() {
        let a = error_vectors(XI_COUNT);
        assert_eq!(a, error_vectors(XI_COUNT));
        assert!(a.iter().flatten().all(|v| v.abs() <= 0.1));
        // The set exercises both short and long holds.
        let table = TriggerTable::new(&LinearDesign::default(), Reference::ClosedLoop, 10).unwrap();
        let ms: Vec<u32> = a.iter().map(|xi| table.decide(xi, Rule::First).m).collect();
        assert!(ms.contains(&1) && ms.contains(&10), "{ms:?}");
    }

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
