//! `selftrig bench link`: each policy through the shaped two-site link at
//! each rate (`selftrig run --link RATE`, one wall-clock graph per cell):
//! tracking, end-to-end latency, queueing per direction, link use, drops,
//! stale messages and failsafe time, judged flies or fails against the same
//! policy on the unlimited link (`row.rs`); with `--min-rate`, the lowest
//! rate each policy flies on, bisected per seed (`min_rate.rs`), and its
//! ratio to the best periodic baseline at equal tracking error. Table, CSV,
//! JSON and a plot (`plot.rs`).

mod equal_error;
mod min_rate;
mod plot;
mod row;
mod vehicles;

use crate::cli::common::{CliError, LoopOpts};
use crate::cli::policy_choice::PolicyChoice;
use crate::cli::run::{run_one, GraphOptions, RtArgs};
use crate::report::plots::save;
use clap::Args;
use plot::LinkFigure;
use row::{csv_line, table, Flight, Row, Verdict, CSV_HEADER};
use selftrig_runtime::ipc::{Clock, WaitMode};
use selftrig_runtime::link::{LinkRate, LinkSpec};
use selftrig_runtime::loops::LoopSpec;
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_runtime::summary::GraphSummary;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub const LINK_ABOUT: &str = "\
Fly each policy through the shaped two-site link at each rate: the graph of
`selftrig run --link RATE` (vehicle and ground in two network namespaces, a
token bucket of one Ethernet frame and a 20 ms queue on each direction of
the veth, a Zenoh bridge per site), one wall-clock run per policy and rate,
the unlimited link first. Per run: samples, bytes on the wire each way (the
veth's counters: Zenoh, TCP/IP and Ethernet included) and the share of the
rate they used, packets the token bucket dropped and sequence gaps, stale
commands and samples, each direction's hop (bridge send to bridge receive:
queueing and transmit) p50/p99, end-to-end latency p99, perturbed-window
position RMS, failsafe time, and the verdict: a flight FLIES when its
failsafe ran under 0.1 s and its RMS is within 2x the same policy's on the
unlimited link; staying bounded is not flying.

Policies are specs with parameters: periodic:8 (every 8 ticks),
periodic:1:horizon=10 (every tick, each command carrying 10 ticks of
forces: a periodic controller built for a network), adaptive:tol=0.5mm,
self-triggered:m-max=20. Unless --no-equal-rate, periodic at the
self-triggered flight's equal rate (its mean interval on the unlimited link)
joins the set. With --vehicles and --min-rate, unless --no-equal-error,
periodic at each other policy's equal error joins it too: the longest
interval (up to 50 ticks, with the policy's horizon) whose in-process
flight, each command delayed by the policy's unlimited-link median
latency, tracks within that policy's unlimited-link RMS. Each policy's
ratio is to the best periodic of the set among those that track no worse
than it (the most vehicles, or the lowest median minimum rate).

--min-rate instead bisects, per policy and seed, the lowest rate the policy
flies on (--seeds gust draws of the scenario; paper-helix has no gusts, so
there its seeds are repeat flights), prints min and median per policy and
each policy's median as a ratio to that of the best periodic policy of the
set whose unlimited-link error is no worse than the policy's.

--vehicles [RATE] instead counts how many vehicles fly through one link of
RATE (default 1mbit), per policy: N vehicles (loops of one graph, each its
own gust draw and start offset from --loops-seed, default 1, so they are
not in phase) share one bridge per site; N doubles from 1, then is
bisected. N vehicles fly when every one of them flies against the same N on
the unlimited link. Printed beside it: the ratio to the best periodic
policy at equal error (as for --min-rate, the error of one vehicle on the
unlimited link).

Writes DIR/link-bench.{csv,json,png,svg} (and DIR/min-rate.json). Needs
root, iproute2 and a build with --features link. Takes (duration + ~3 s)
per flight.";

/// The default set: periodic 2 ms, the delay-tolerant periodic (10 ticks of
/// horizon cover the shaper's 20 ms queue), the paper's trigger, adaptive;
/// periodic at the self-triggered flight's equal rate joins it.
const DEFAULT_POLICIES: &str = "periodic:1,periodic:1:horizon=10,self-triggered,adaptive";

#[derive(Debug, Clone, Args)]
pub struct LinkBenchArgs {
    #[command(flatten)]
    pub closed_loop: LoopOpts,
    /// Link rates, comma-separated (the unlimited link always flies first:
    /// every verdict compares with it).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "250kbit,500kbit,1mbit,2mbit,5mbit,unlimited"
    )]
    pub rates: Vec<LinkRate>,
    /// Policy specs, comma-separated: `KIND[:TICKS][:KEY=VALUE]...`, keys
    /// interval, horizon, m-max, tol, spread (e.g. periodic:8,
    /// periodic:1:horizon=10, adaptive:tol=0.5mm,
    /// self-triggered:horizon=10:spread=0.2 with --vehicles).
    #[arg(long, value_delimiter = ',', default_value = DEFAULT_POLICIES)]
    pub policies: Vec<PolicyChoice>,
    /// Leave out periodic at the self-triggered flight's equal rate.
    #[arg(long)]
    pub no_equal_rate: bool,
    /// --vehicles, --min-rate: leave out periodic at each policy's equal error.
    #[arg(long)]
    pub no_equal_error: bool,
    /// Bisect each policy's lowest rate that flies instead of the table of --rates.
    #[arg(long)]
    pub min_rate: bool,
    /// How many vehicles fly through one link of this rate, per policy:
    /// ramp their number (each its own gust draw and start, from
    /// --loops-seed, default 1) until a flight fails [default rate: 1mbit].
    #[arg(long, value_name = "RATE", num_args = 0..=1, default_missing_value = "1mbit")]
    pub vehicles: Option<LinkRate>,
    /// --vehicles: the most vehicles tried.
    #[arg(long, default_value_t = 24, value_name = "N")]
    pub max_vehicles: usize,
    /// --min-rate: seeds per policy (gust draws 0..N of the scenario).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub seeds: u64,
    /// --min-rate: the range bisected, lowest and highest rate.
    #[arg(long, value_delimiter = ',', default_value = "32kbit,8mbit", value_name = "LO,HI")]
    pub rate_range: Vec<LinkRate>,
    /// --min-rate: bisection steps (each halves the range on a log scale).
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub bisect_steps: u32,
    /// Seconds of the machine probe before the first flight (its wake-up
    /// floor is printed first, beside every figure of the run).
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    pub probe_s: f64,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Output directory [default: runs/link-bench-<unix time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the rows as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Most seeds `--min-rate` takes: each costs a bisection per policy.
const MAX_SEEDS: u64 = 20;
/// Most bisection steps: 12 halvings of 32 kbit..8 Mbit on a log scale
/// already resolve 0.2 %.
const MAX_BISECT_STEPS: u32 = 12;

/// What every flight of one invocation shares.
struct Bench<'a> {
    a: &'a LinkBenchArgs,
    scenario: Scenario,
    root: PathBuf,
}

/// A flight's row and, when it ran, its summary.
struct Flown {
    row: Row,
    summary: Option<GraphSummary>,
}

impl Bench<'_> {
    /// The scenario of a seed: its gusts drawn like loop 0 of `--loops-seed S`.
    fn scenario_of(&self, seed: Option<u64>) -> Result<Scenario, CliError> {
        match seed {
            None => Ok(self.scenario.clone()),
            Some(s) => Ok(LoopSpec::new(1, Some(s))
                .map_err(|e| CliError::Usage(e.to_string()))?
                .scenario_of(&self.scenario, 0)),
        }
    }

    fn fly(&self, rate: LinkRate, choice: &PolicyChoice, seed: Option<u64>) -> Result<Flown, CliError> {
        self.fly_loops(rate, choice, seed, LoopSpec::default())
    }

    /// `loops` vehicles through one link (each flies its own draw of the
    /// scenario, [`LoopSpec::scenario_of`]); `seed` only for one loop.
    fn fly_loops(
        &self,
        rate: LinkRate,
        choice: &PolicyChoice,
        seed: Option<u64>,
        loops: LoopSpec,
    ) -> Result<Flown, CliError> {
        let scenario = self.scenario_of(seed)?;
        let policy = choice.apply(&self.a.closed_loop.policy).resolve(&scenario)?;
        let flight = Flight {
            rate,
            policy: policy.label(),
            seed: seed.or(loops.seed),
            vehicles: loops.count(),
            late_commands: scenario.graph.late_commands.name(),
        };
        let o = GraphOptions {
            clock: Clock::Wall,
            wait: WaitMode::Block,
            rt: &self.a.rt,
            faults: &[],
            quiet: self.a.json,
            machine: None,
            link: Some(LinkSpec::Shaped(rate)),
            loops,
            record: true,
            // Not recorded for replay: the recorder's CPU is not the link's.
            record_run: false,
        };
        let mut dir = self.root.clone();
        if let Some(s) = seed {
            dir.push(format!("seed{s}"));
        }
        if !loops.is_single() {
            dir.push(format!("vehicles{}", loops.count()));
        }
        let dir = dir.join(rate.to_string()).join(&flight.policy);
        // A policy that cannot fly a rate is a result, not the end of the bench.
        Ok(match run_one(&scenario, policy, &o, dir) {
            Ok(s) => Flown {
                row: Row::of(&flight, &s),
                summary: Some(s),
            },
            Err(e) => Flown {
                row: Row::failed(&flight, e.to_string()),
                summary: None,
            },
        })
    }

    /// Periodic at the self-triggered flight's equal rate, if it differs
    /// from every periodic of the set.
    fn equal_rate_choice(&self, choices: &[PolicyChoice], st: &GraphSummary) -> Option<PolicyChoice> {
        if self.a.no_equal_rate {
            return None;
        }
        let n = st.core.equal_rate_ticks() as usize;
        let c = PolicyChoice {
            interval: Some(n),
            ..PolicyChoice::of(PolicyKind::Periodic)
        };
        (!names_periodic(choices, n, None)).then_some(c)
    }

    /// Periodic at the equal error of `policy`, whose one vehicle flew
    /// `scenario` on the unlimited link as `one` ([`equal_error`]), if no
    /// periodic of the set samples that rarely with the same horizon.
    fn equal_error_choice(
        &self,
        choices: &[PolicyChoice],
        policy: &PolicyChoice,
        scenario: &Scenario,
        one: &Row,
    ) -> Result<Option<PolicyChoice>, CliError> {
        if self.a.no_equal_error || policy.kind == PolicyKind::Periodic || one.error.is_some() {
            return Ok(None);
        }
        let curve = equal_error::periodic_curve(scenario, &self.a.closed_loop.policy, policy.horizon, one.e2e_p50_us)?;
        let Some(k) = equal_error::longest_within(&curve, one.perturbed_pos_rms_mm * 1e-3) else {
            return Ok(None);
        };
        Ok((!names_periodic(choices, k, policy.horizon)).then(|| equal_error::periodic(k, policy.horizon)))
    }
}

/// Whether `choices` already hold periodic every `interval` ticks with `horizon`.
fn names_periodic(choices: &[PolicyChoice], interval: usize, horizon: Option<usize>) -> bool {
    choices
        .iter()
        .any(|c| c.kind == PolicyKind::Periodic && c.interval.unwrap_or(1) == interval && c.horizon == horizon)
}

/// The verdict of every row against its policy's unlimited flight of the same seed.
fn judge_all(rows: &mut [Row]) {
    let references: Vec<Row> = rows.iter().filter(|r| r.rate_bps.is_none()).cloned().collect();
    for r in rows.iter_mut() {
        let reference = references.iter().find(|u| u.policy == r.policy && u.seed == r.seed);
        r.verdict = Verdict::judge(r, reference);
    }
}

fn write_rows(root: &Path, rows: &[Row]) -> Result<(), CliError> {
    let csv: String = std::iter::once(CSV_HEADER.to_string())
        .chain(rows.iter().map(csv_line))
        .map(|l| l + "\n")
        .collect();
    std::fs::write(root.join("link-bench.csv"), csv).map_err(CliError::io("writing link-bench.csv"))?;
    selftrig_runtime::rundir::write_json(&root.join("link-bench.json"), &rows)
        .map_err(CliError::io("writing link-bench.json"))
}

fn check_args(a: &LinkBenchArgs) -> Result<(), CliError> {
    if a.closed_loop.policy.policy.is_some() {
        return Err(CliError::Usage(
            "bench link takes --policies (a list of specs, e.g. periodic:8,self-triggered), not --policy".into(),
        ));
    }
    if a.closed_loop.loops.loops.is_some_and(|n| n != 1) {
        return Err(CliError::Usage(
            "bench link flies one vehicle per flight; --vehicles ramps their number (drop --loops)".into(),
        ));
    }
    if a.min_rate && a.vehicles.is_some() {
        return Err(CliError::Usage(
            "--min-rate and --vehicles are two benches: give one".into(),
        ));
    }
    if let Some(rate) = a.vehicles {
        if rate.bps().is_none() {
            return Err(CliError::Usage(
                "--vehicles takes a finite rate (e.g. 1mbit): on an unlimited link only the CPU limits them".into(),
            ));
        }
        if !(1..=vehicles::MAX_VEHICLES).contains(&a.max_vehicles) {
            return Err(CliError::Usage(format!(
                "--max-vehicles {}: must lie in 1..={}",
                a.max_vehicles,
                vehicles::MAX_VEHICLES
            )));
        }
    }
    if !(a.probe_s.is_finite() && (0.1..=60.0).contains(&a.probe_s)) {
        return Err(CliError::Usage(format!(
            "invalid --probe-s {}: between 0.1 and 60 seconds",
            a.probe_s
        )));
    }
    if a.rates.is_empty() || a.policies.is_empty() {
        return Err(CliError::Usage(
            "bench link needs at least one rate and one policy".into(),
        ));
    }
    if a.min_rate {
        if !(1..=MAX_SEEDS).contains(&a.seeds) {
            return Err(CliError::Usage(format!(
                "--seeds {}: must lie in 1..={MAX_SEEDS}",
                a.seeds
            )));
        }
        if !(1..=MAX_BISECT_STEPS).contains(&a.bisect_steps) {
            return Err(CliError::Usage(format!(
                "--bisect-steps {}: must lie in 1..={MAX_BISECT_STEPS}",
                a.bisect_steps
            )));
        }
        match a.rate_range.as_slice() {
            [LinkRate::Bps(lo), LinkRate::Bps(hi)] if lo < hi => {}
            _ => {
                return Err(CliError::Usage(
                    "--rate-range takes two finite rates, lowest first (e.g. 32kbit,8mbit)".into(),
                ))
            }
        }
    }
    Ok(())
}

pub fn run_link_bench(a: LinkBenchArgs) -> Result<ExitCode, CliError> {
    // Bad input is bad input on any machine: checked before root is.
    check_args(&a)?;
    super::super::link::check(
        Some(&LinkSpec::Shaped(LinkRate::Unlimited)),
        Clock::Wall,
        WaitMode::Block,
        &[],
    )?;
    let (scenario, _) = a.closed_loop.load(false)?;
    // Every choice resolves before the first flight: a bad one is bad input.
    for c in &a.policies {
        c.apply(&a.closed_loop.policy).resolve(&scenario)?;
    }
    let root = a
        .out
        .clone()
        .unwrap_or_else(|| super::super::common::default_out_dir("link-bench"));
    std::fs::create_dir_all(&root).map_err(CliError::io("creating the output directory"))?;
    let rt = crate::cli::run::rt_requests_for(&a.rt, &scenario.graph, Clock::Wall, WaitMode::Block)?;
    let floor = crate::cli::run::probe_machine(
        &rt,
        scenario.control.dt_s,
        std::time::Duration::from_secs_f64(a.probe_s),
    )?;
    selftrig_runtime::rundir::write_json(&root.join("machine.json"), &floor)
        .map_err(CliError::io("writing machine.json"))?;
    if !a.json {
        println!("{}", floor.describe());
    }
    let bench = Bench { a: &a, scenario, root };
    if let Some(rate) = a.vehicles {
        let rows = vehicles::run(&bench, rate)?;
        write_rows(&bench.root, &rows)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&rows).expect("rows serialise"));
        } else {
            println!(
                "written: {}/{{link-bench.csv,link-bench.json,vehicles.json}}",
                bench.root.display()
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let (rows, min_rates) = if a.min_rate {
        let result = min_rate::run(&bench)?;
        let medians = result.medians();
        (result.rows, medians)
    } else {
        (rate_table(&bench)?, Vec::new())
    };
    write_rows(&bench.root, &rows)?;
    let fig = LinkFigure {
        rows: &rows,
        scenario: bench.scenario.name.clone(),
        duration_s: bench.scenario.duration_s,
        min_rates,
    };
    save(&fig, &bench.root).map_err(|e| CliError::Run(format!("plotting: {e}")))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows).expect("rows serialise"));
    } else {
        if !a.min_rate {
            print!("{}", table(&rows, bench.scenario.duration_s));
        }
        println!("written: {}/link-bench.{{csv,json,png,svg}}", bench.root.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Every policy at every rate, the unlimited link first.
fn rate_table(bench: &Bench) -> Result<Vec<Row>, CliError> {
    let mut rates: Vec<LinkRate> = bench.a.rates.iter().copied().filter(|r| r.bps().is_some()).collect();
    rates.dedup();
    if !bench.a.rates.contains(&LinkRate::Unlimited) && !bench.a.json {
        println!("unlimited added: every verdict compares a policy with its own flight on the unlimited link");
    }
    rates.insert(0, LinkRate::Unlimited);
    let mut choices = bench.a.policies.clone();
    let mut rows = Vec::new();
    for &rate in &rates {
        let mut i = 0;
        while i < choices.len() {
            let flown = bench.fly(rate, &choices[i], None)?;
            if let (None, PolicyKind::SelfTriggered, Some(s)) = (rate.bps(), choices[i].kind, &flown.summary) {
                if let Some(eq) = bench.equal_rate_choice(&choices, s) {
                    choices.insert(i + 1, eq);
                }
            }
            rows.push(flown.row);
            i += 1;
        }
    }
    judge_all(&mut rows);
    Ok(rows)
}
