//! `selftrig sweep`: every policy setting and the periodic curve on each
//! scenario, in sim clock (the in-process driver, deterministic), on all
//! cores; writes `sweep.csv` and a Pareto plot per scenario and prints each
//! policy family's best setting against periodic sampling, at the same rate
//! and at the same error.
//!
//! The fair baseline (docs/design.md, "The fair baseline"): a self-triggered run is judged
//! against the periodic curve with the same actuation. Samples and error are
//! both counted over the scored window `[onset_s, end]` (the `perturbed`
//! window of summary.json): after the parameter change on the paper's
//! scenarios, and the gust period on the gust scenarios (their
//! `[perturbation]` has no effect; its `onset_s` only opens that window
//! after the start-up transient, which is the same for every policy).
//! Samples taken before the window opens are not counted, since the error
//! they buy is not scored.
//!
//! - At equal rate: at a run's scored mean interval (window ticks / samples
//!   in the window) the periodic error is interpolated linearly between the
//!   two neighbouring intervals of the curve, each placed at its own scored
//!   mean interval (`curve.rs`).
//! - At equal error: the fewest samples any periodic interval needs to reach
//!   the run's error (no interpolation: the curve is not monotone), divided
//!   by the run's samples; > 1 means the policy is cheaper.
//! - Dominated: some periodic interval needs no more samples and has no
//!   larger position RMS.
//!
//! Modules: `plan` (the settings), `execute` (runs on every core), `curve`
//! (the comparisons), `csv`, `verdict` (what is printed), `pareto` (plots).

mod csv;
mod curve;
mod execute;
mod pareto;
mod plan;
mod verdict;

use super::common::{apply_design, apply_run_overrides, CliError, ControlArgs};
use crate::report::plots::save;
use clap::Args;
use curve::Comparison;
use selftrig_runtime::policy::PolicySpec;
use selftrig_runtime::scenario::{PolicyKind, ReferenceKind, RuleKind, Scenario};
use selftrig_runtime::summary::WindowStats;
use std::path::PathBuf;
use std::process::ExitCode;

/// The scenarios swept when none is given.
pub const DEFAULT_SCENARIOS: &[&str] = &["paper-helix", "gusty-hover", "gusty-slow-helix"];

#[derive(Debug, Clone, Args)]
pub struct SweepArgs {
    /// Scenarios (repeat or comma-separate) [default: paper-helix, gusty-hover, gusty-slow-helix].
    #[arg(long = "scenario", short = 's', value_delimiter = ',', value_name = "NAME|FILE")]
    pub scenarios: Vec<String>,
    /// Policies to sweep besides the periodic curve, which is always run.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_values = ["self-triggered", "drift-rate", "absolute-floor"]
    )]
    pub policies: Vec<PolicyKind>,
    /// Longest holds (ticks) for every self-triggered policy.
    #[arg(long, value_delimiter = ',', default_values_t = [5usize, 10, 25, 50])]
    pub m_max: Vec<usize>,
    /// References of the paper's test (self-triggered, absolute-floor).
    #[arg(long, value_enum, value_delimiter = ',', default_values = ["exp", "cl"])]
    pub reference: Vec<ReferenceKind>,
    /// Decay rates of V for the exp reference, 1/s.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 2.0, 3.0, 5.0])]
    pub lambda: Vec<f64>,
    /// Position tolerances of drift-rate, m (crossed with --tol-att).
    #[arg(long, value_delimiter = ',', value_name = "M", default_values_t = [0.0005, 0.001, 0.002, 0.004, 0.008, 0.016])]
    pub tol_pos: Vec<f64>,
    /// Attitude tolerances of drift-rate, rad.
    #[arg(long, value_delimiter = ',', value_name = "RAD", default_values_t = [0.00075, 0.0015, 0.003, 0.006, 0.012, 0.024])]
    pub tol_att: Vec<f64>,
    /// Decay times of drift-rate's peak estimate, s.
    #[arg(long, value_delimiter = ',', value_name = "S", default_values_t = [0.0])]
    pub drift_memory: Vec<f64>,
    /// V floors of absolute-floor.
    #[arg(long, value_delimiter = ',', value_name = "V", default_values_t = [1e-6, 1e-5, 1e-4])]
    pub v_floor: Vec<f64>,
    /// How m_k is read off the sigma sequence [default: the scenario's, first].
    #[arg(long, value_enum)]
    pub rule: Option<RuleKind>,
    /// Longest interval of the periodic curve, ticks [default: the largest --m-max].
    #[arg(long, value_name = "TICKS")]
    pub max_interval: Option<usize>,
    /// `--actuation` and `--design` for every run [default: each scenario's].
    #[command(flatten)]
    pub control: ControlArgs,
    /// Run length in seconds [default: each scenario's, 20].
    #[arg(long)]
    pub duration: Option<f64>,
    /// Output directory for sweep.csv and pareto-<scenario>.{png,svg}.
    #[arg(long, value_name = "DIR", default_value = "runs/sweep")]
    pub out: PathBuf,
    /// Worker threads [default: the available parallelism].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// One run of the sweep.
pub(super) struct Job {
    scenario: usize,
    spec: PolicySpec,
}

/// What one run measured.
#[derive(Debug, Clone)]
pub(super) struct Outcome {
    /// Over the whole run.
    samples: u64,
    /// In the scored window `[onset_s, end]`, by sample time: the count set
    /// against that window's error.
    samples_scored: u64,
    /// Ticks of the scored window.
    window_ticks: u64,
    min_interval: u32,
    max_interval: u32,
    bounded: bool,
    all: WindowStats,
    steady: WindowStats,
    perturbed: WindowStats,
    rate_steady_hz: f64,
    rate_perturbed_hz: f64,
    rate_gusts_hz: f64,
    rate_calm_hz: f64,
}

/// A run and how it stands against the periodic curve.
pub(super) struct Row {
    scenario: usize,
    spec: PolicySpec,
    result: Result<Outcome, String>,
    cmp: Option<Comparison>,
}

pub(super) fn family(spec: &PolicySpec) -> String {
    match (spec.kind, spec.reference) {
        (PolicyKind::SelfTriggered, ReferenceKind::Exp) => "self-triggered exp".into(),
        (PolicyKind::SelfTriggered, ReferenceKind::Cl) => "self-triggered cl".into(),
        (PolicyKind::AbsoluteFloor, ReferenceKind::Exp) => "absolute-floor exp".into(),
        (PolicyKind::AbsoluteFloor, ReferenceKind::Cl) => "absolute-floor cl".into(),
        (k, _) => k.name().into(),
    }
}

pub fn run(a: SweepArgs) -> Result<ExitCode, CliError> {
    let names: Vec<String> = if a.scenarios.is_empty() {
        DEFAULT_SCENARIOS.iter().map(|s| s.to_string()).collect()
    } else {
        a.scenarios.clone()
    };
    let mut scenarios = Vec::new();
    for n in &names {
        let mut s = Scenario::load(n)?;
        apply_design(&mut s, a.control.design);
        apply_run_overrides(&mut s, a.control.actuation, a.duration)?;
        scenarios.push(s);
    }
    let jobs = plan::plan(&a, &scenarios)?;
    let workers = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, jobs.len().max(1));
    let started = std::time::Instant::now();
    let outcomes = execute::execute(&scenarios, &jobs, workers, a.quiet);
    let elapsed = started.elapsed().as_secs_f64();
    let mut rows: Vec<Row> = jobs
        .iter()
        .zip(outcomes)
        .map(|(j, result)| Row {
            scenario: j.scenario,
            spec: j.spec,
            result,
            cmp: None,
        })
        .collect();
    curve::compare(&mut rows, scenarios.len());

    std::fs::create_dir_all(&a.out).map_err(CliError::io(format!("creating {}", a.out.display())))?;
    let csv_path = a.out.join("sweep.csv");
    std::fs::write(&csv_path, csv::csv(&rows, &scenarios))
        .map_err(CliError::io(format!("writing {}", csv_path.display())))?;
    let mut plots = Vec::new();
    for (i, s) in scenarios.iter().enumerate() {
        let fig = pareto::Pareto {
            stem: format!("pareto-{}", file_stem(&s.name)),
            scenario: s,
            index: i,
            rows: &rows,
        };
        save(&fig, &a.out).map_err(|e| CliError::Run(format!("plotting {}: {e}", a.out.join(&fig.stem).display())))?;
        plots.push(a.out.join(&fig.stem));
    }
    println!(
        "{} runs ({} scenarios) in {:.1} s on {} threads",
        rows.len(),
        scenarios.len(),
        elapsed,
        workers
    );
    for (i, s) in scenarios.iter().enumerate() {
        verdict::print_verdict(i, s, &rows);
    }
    let failed = rows.iter().filter(|r| r.result.is_err()).count();
    if failed > 0 {
        println!("{failed} runs failed (see the error column of sweep.csv)");
    }
    println!("wrote {}", csv_path.display());
    for p in plots {
        println!("wrote {}.{{png,svg}}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
