//! `selftrig eval`: held-out evaluation of trigger policies on generated
//! scenario families, by one metric, the equal-error sample ratio.
//!
//! Per family and seed, periodic sampling runs at every interval
//! 1..=`--max-interval` ticks, and each policy at each setting. For a policy
//! run, ratio = (fewest samples any periodic run needs to reach the policy's
//! error) / (the policy's samples), both counted over the perturbed window
//! [onset, end]. "Reach" is `<=` on position RMS (`ratio_rms`), and on
//! position RMS, position max and attitude RMS at once (`ratio_all`). No
//! interpolation: the periodic curve need not be monotone in the interval.
//! When no periodic run reaches the policy's error the ratio is a lower
//! bound (periodic every tick / policy samples), marked `censored`.
//!
//! A run that diverges (not bounded, or a non-finite error) never counts
//! silently: a diverged policy run has ratio 0 and `diverged` in eval.csv, a
//! diverged periodic run reaches no error, and the summary says how many of
//! each there were.

use super::bench::median;
use super::common::CliError;
use crate::report::plots::style::{draw_legend, CAPTION_SIZE, C_GRAY, FONT, LABEL_SIZE, PALETTE};
use crate::report::plots::{self, Figure, PlotError};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use plotters::coord::Shift;
use plotters::prelude::*;
use selftrig_runtime::family::{self, Family};
use selftrig_runtime::inproc;
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, Scenario};
use selftrig_scheduler::oracle::Scheduled;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Attitude tolerance per position tolerance of the grid, rad/m (the ratio
/// the shipped gust scenarios used: 1 mm / 1.5 mrad).
pub const ATT_PER_POS: f64 = 1.5;
/// M_max of the comparison policies (the paper's, and drift-rate's before
/// adaptive became the default).
pub const COMPARISON_M_MAX: usize = 10;

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// Families to evaluate (repeatable) [default: all five].
    #[arg(long = "family", value_parser = parse_family)]
    pub families: Vec<Family>,
    /// `test` (7000-7019 for every family; 1000-1019, 2000-2019, 3000-3019, 4000-4019, 5000-5019 and 6000-6019 are retired), `train` (0-99), a range `A..B` (B excluded) or `A..=B`, or a list `1,4,9`.
    #[arg(long, default_value = "test")]
    pub seeds: String,
    /// Policies to evaluate (repeatable) [default: adaptive, drift-rate, self-triggered].
    #[arg(long = "policy", value_enum)]
    pub policies: Vec<PolicyKind>,
    /// Position tolerances of the grid, mm, for adaptive and drift-rate (attitude: 1.5 mrad per mm).
    #[arg(long, value_delimiter = ',', default_value = "0.5,1,2,4", value_name = "MM,...")]
    pub tol_grid: Vec<f64>,
    /// M_max of every non-periodic policy [default: 50 for adaptive, 10 for the others].
    #[arg(long)]
    pub m_max: Option<usize>,
    /// Adaptive's watchdog from the largest acceleration to expect unseen,
    /// m/s^2: quiet holds of sqrt(2 tol / A), up to M_max (0.8 is the
    /// families' largest gust) [default: the onset-jerk rule, at most 20 ms].
    #[arg(long, value_name = "A")]
    pub watch_accel: Option<f64>,
    /// Longest periodic interval of the baseline curve, ticks.
    #[arg(long, default_value_t = 50)]
    pub max_interval: usize,
    /// Run length in seconds [default: the scenario's, 20].
    #[arg(long)]
    pub duration: Option<f64>,
    /// `--design paper|mid-tick` for every run [default: mid-tick].
    #[arg(long, value_enum)]
    pub design: Option<selftrig_runtime::scenario::DesignKind>,
    /// Output directory for eval.csv, periodic.csv and the plots [default: runs/eval-<unix time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Worker threads [default: all cores].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Also run the non-causal bound: a schedule that knows the gusts,
    /// every g_in ticks inside them and g_out between (1 <= g_in < g_out
    /// <= 10, searched), and report each policy's samples as a fraction of
    /// the bound's at equal position RMS.
    #[arg(long)]
    pub oracle: bool,
}

/// The longest hold of the oracle's schedules, ticks (the M_max of the
/// comparison policies and of the duty-cycle estimate).
pub const ORACLE_M_MAX: u32 = 10;

fn parse_family(s: &str) -> Result<Family, String> {
    s.parse().map_err(|e: family::UnknownFamily| e.to_string())
}

/// The seeds of `--seeds` for `family` (`test` is each family's own).
pub fn parse_seeds_for(s: &str, family: Family) -> Result<Vec<u64>, CliError> {
    if s.trim() == "test" {
        return Ok(family.test_seeds().collect());
    }
    parse_seeds(s)
}

/// The seeds of `--seeds` (`test`: [`family::TEST_SEEDS`]).
pub fn parse_seeds(s: &str) -> Result<Vec<u64>, CliError> {
    let bad = || {
        CliError::Usage(format!(
            "invalid --seeds {s:?}: expected test, train, A..B, A..=B or a list 1,2,3"
        ))
    };
    let num = |t: &str| t.trim().parse::<u64>().map_err(|_| bad());
    let seeds: Vec<u64> = match s.trim() {
        "test" => family::TEST_SEEDS.collect(),
        "train" => family::TRAIN_SEEDS.collect(),
        t if t.contains("..=") => {
            let (a, b) = t.split_once("..=").ok_or_else(bad)?;
            (num(a)?..=num(b)?).collect()
        }
        t if t.contains("..") => {
            let (a, b) = t.split_once("..").ok_or_else(bad)?;
            (num(a)?..num(b)?).collect()
        }
        t => t.split(',').map(num).collect::<Result<_, _>>()?,
    };
    if seeds.is_empty() || seeds.len() > 10_000 {
        return Err(CliError::Usage(format!(
            "invalid --seeds {s:?}: selects {} seeds (need 1..=10000)",
            seeds.len()
        )));
    }
    Ok(seeds)
}

/// The errors and samples of one run over the perturbed window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Bounded over the whole run, every error finite.
    pub bounded: bool,
    pub samples: u64,
    pub pos_rms: f64,
    pub pos_max: f64,
    pub att_rms: f64,
}

/// Which errors a periodic run must reach.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criterion {
    /// Position RMS.
    PosRms,
    /// Position RMS, position max and attitude RMS.
    All,
}

/// The equal-error sample ratio of `policy` against a periodic `curve`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ratio {
    /// 0 for a diverged policy run.
    pub value: f64,
    /// No periodic run reached the policy's error: `value` is a lower bound.
    pub censored: bool,
    /// Index into the curve of the periodic run used.
    pub matched: usize,
}

/// Fewest samples of a periodic run with every required error `<=` the
/// policy's, over the whole curve (not the first crossing: the curve need not
/// be monotone); when none reaches it, the run with the most samples gives a
/// lower bound.
pub fn ratio(curve: &[Point], policy: &Point, criterion: Criterion) -> Ratio {
    if !policy.bounded {
        return Ratio {
            value: 0.0,
            censored: false,
            matched: 0,
        };
    }
    let reaches = |p: &Point| {
        p.bounded
            && p.pos_rms <= policy.pos_rms
            && (criterion == Criterion::PosRms || (p.pos_max <= policy.pos_max && p.att_rms <= policy.att_rms))
    };
    let denom = policy.samples.max(1) as f64;
    let best = (0..curve.len())
        .filter(|&i| reaches(&curve[i]))
        .min_by_key(|&i| curve[i].samples);
    match best {
        Some(i) => Ratio {
            value: curve[i].samples as f64 / denom,
            censored: false,
            matched: i,
        },
        None => {
            let i = (0..curve.len())
                .filter(|&i| curve[i].bounded)
                .max_by_key(|&i| curve[i].samples)
                .unwrap_or(0);
            Ratio {
                value: curve.get(i).map_or(f64::NAN, |p| p.samples as f64) / denom,
                censored: true,
                matched: i,
            }
        }
    }
}

/// One run to make: scenario index, what it is, its spec.
struct Job {
    scenario: usize,
    /// `None` for the periodic curve and the oracle's schedules.
    setting: Option<Setting>,
    spec: PolicySpec,
    /// The oracle's `(g_in, g_out)`.
    oracle: Option<(u32, u32)>,
}

/// The gust windows of `s`, `(start, end)` s, sorted.
fn gust_windows(s: &Scenario) -> Vec<(f64, f64)> {
    let mut w: Vec<(f64, f64)> = s.gusts.iter().map(|g| (g.start_s, g.start_s + g.duration_s)).collect();
    w.sort_by(|a, b| a.0.total_cmp(&b.0));
    w
}

/// Fraction of the scored window [onset, end] inside gusts.
fn gust_duty(s: &Scenario) -> f64 {
    let (a, b) = (s.perturbation.onset_s, s.duration_s);
    let inside: f64 = gust_windows(s)
        .iter()
        .map(|&(x, y)| (y.min(b) - x.max(a)).max(0.0))
        .sum();
    inside / (b - a)
}

#[derive(Debug, Clone)]
struct Setting {
    policy: &'static str,
    label: String,
    tol_mm: Option<f64>,
}

/// One row of eval.csv.
#[derive(Debug, Clone)]
pub struct Row {
    pub family: Family,
    pub seed: u64,
    pub policy: &'static str,
    pub setting: String,
    pub tol_mm: Option<f64>,
    pub point: Point,
    pub rms: Ratio,
    pub all: Ratio,
    /// Intervals (ticks) of the matched periodic runs.
    pub rms_interval: usize,
    pub all_interval: usize,
    /// Against the oracle (`--oracle`).
    pub oracle: Option<OracleCmp>,
}

/// A policy run against the non-causal bound, at equal position RMS.
#[derive(Debug, Clone, Copy)]
pub struct OracleCmp {
    /// The bound's samples / the policy's: the policy's ratio as a fraction
    /// of the bound's (censored when no schedule reaches the policy's error).
    pub frac: Ratio,
    /// Periodic samples / the bound's samples, at the policy's error.
    pub bound_ratio: f64,
    /// The matched schedule's `(g_in, g_out)` (`g_in = g_out`: periodic).
    pub schedule: (u32, u32),
    /// Fraction of the window inside gusts.
    pub duty: f64,
}

pub fn run(a: EvalArgs) -> Result<ExitCode, CliError> {
    let families = if a.families.is_empty() {
        Family::ALL.to_vec()
    } else {
        a.families.clone()
    };
    parse_seeds(&a.seeds)?;
    let policies: Vec<PolicyKind> = if a.policies.is_empty() {
        vec![PolicyKind::Adaptive, PolicyKind::DriftRate, PolicyKind::SelfTriggered]
    } else {
        a.policies.clone()
    };
    if policies.contains(&PolicyKind::Periodic) {
        return Err(CliError::Usage(
            "--policy periodic: the periodic curve is always run (it is the baseline)".into(),
        ));
    }
    if a.tol_grid.is_empty() || a.tol_grid.iter().any(|t| !(t.is_finite() && *t > 0.0 && *t < 1e4)) {
        return Err(CliError::Usage(format!(
            "invalid --tol-grid {:?}: every tolerance must be a positive number of mm below 10 m",
            a.tol_grid
        )));
    }
    if !(1..=selftrig_runtime::messages::MAX_HORIZON).contains(&a.max_interval) {
        return Err(CliError::Usage(format!(
            "invalid --max-interval {}: must lie in 1..={}",
            a.max_interval,
            selftrig_runtime::messages::MAX_HORIZON
        )));
    }

    let mut scenarios = Vec::new();
    for &f in &families {
        for seed in parse_seeds_for(&a.seeds, f)? {
            let mut s = family::generate(f, seed)?;
            super::common::apply_design(&mut s, a.design);
            super::common::apply_run_overrides(&mut s, None, a.duration)?;
            scenarios.push((f, seed, s));
        }
    }
    let jobs = make_jobs(&scenarios, &policies, &a)?;
    let workers = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, 64);
    let points = execute(&scenarios, &jobs, workers, a.quiet)?;
    let rows = rows_of(&scenarios, &jobs, &points);

    let dir = a.out.clone().unwrap_or_else(|| super::common::default_out_dir("eval"));
    std::fs::create_dir_all(&dir).map_err(CliError::io(format!("creating {}", dir.display())))?;
    let csv = dir.join("eval.csv");
    std::fs::write(&csv, to_csv(&rows)).map_err(CliError::io(format!("writing {}", csv.display())))?;
    let curves = dir.join("periodic.csv");
    std::fs::write(&curves, periodic_csv(&scenarios, &jobs, &points))
        .map_err(CliError::io(format!("writing {}", curves.display())))?;
    print!("{}", summary_table(&rows, &families));
    let fig = RatioPlot { rows: &rows, families };
    let files = plots::save(&fig, &dir).map_err(|e| CliError::Run(format!("plotting: {e}")))?;
    println!(
        "{} runs ({} scenarios); wrote {} and {}",
        jobs.len(),
        scenarios.len(),
        csv.display(),
        files
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(ExitCode::SUCCESS)
}

fn make_jobs(
    scenarios: &[(Family, u64, Scenario)],
    policies: &[PolicyKind],
    a: &EvalArgs,
) -> Result<Vec<Job>, CliError> {
    let mut jobs = Vec::new();
    for (si, (_, _, s)) in scenarios.iter().enumerate() {
        let base = |kind, tol: Option<f64>| {
            // The generated scenarios carry adaptive's M_max; the others
            // keep the paper's.
            let own_m_max = if kind == PolicyKind::Adaptive {
                selftrig_scheduler::adaptive::DEFAULT_M_MAX
            } else {
                COMPARISON_M_MAX
            };
            PolicySpec::resolve(
                s,
                &PolicyOverrides {
                    kind: Some(kind),
                    m_max: Some(a.m_max.unwrap_or(own_m_max)),
                    tol_pos_m: tol.map(|t| t * 1e-3),
                    tol_att_rad: tol.map(|t| t * 1e-3 * ATT_PER_POS),
                    watch_accel_mps2: a.watch_accel.filter(|_| kind == PolicyKind::Adaptive),
                    ..Default::default()
                },
            )
        };
        let periodic = base(PolicyKind::Periodic, None)?;
        for k in 1..=a.max_interval {
            jobs.push(Job {
                scenario: si,
                setting: None,
                spec: periodic.periodic(k),
                oracle: None,
            });
        }
        if a.oracle {
            for g_in in 1..ORACLE_M_MAX {
                for g_out in g_in + 1..=ORACLE_M_MAX {
                    jobs.push(Job {
                        scenario: si,
                        setting: None,
                        spec: periodic.periodic(g_in as usize),
                        oracle: Some((g_in, g_out)),
                    });
                }
            }
        }
        for &kind in policies {
            let tols: Vec<Option<f64>> = match kind {
                PolicyKind::Adaptive | PolicyKind::DriftRate => a.tol_grid.iter().map(|&t| Some(t)).collect(),
                _ => vec![None],
            };
            for tol in tols {
                let spec = base(kind, tol)?;
                jobs.push(Job {
                    scenario: si,
                    setting: Some(Setting {
                        policy: kind.name(),
                        label: spec.setting(),
                        tol_mm: tol,
                    }),
                    spec,
                    oracle: None,
                });
            }
        }
    }
    Ok(jobs)
}

/// Runs the jobs on `workers` threads; results in job order.
fn execute(
    scenarios: &[(Family, u64, Scenario)],
    jobs: &[Job],
    workers: usize,
    quiet: bool,
) -> Result<Vec<Point>, CliError> {
    let bar = ProgressBar::with_draw_target(
        Some(jobs.len() as u64),
        if quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} runs  eta {eta}  {msg}")
            .expect("valid template"),
    );
    let cursor = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<Result<Point, String>>>> = Mutex::new(vec![None; jobs.len()]);
    std::thread::scope(|scope| {
        for _ in 0..workers.min(jobs.len().max(1)) {
            scope.spawn(|| loop {
                let i = cursor.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                let (_, _, s) = &scenarios[job.scenario];
                let r = point_of(s, &job.spec, job.oracle);
                out.lock().expect("eval results lock")[i] = Some(r);
                bar.inc(1);
                bar.set_message(s.name.clone());
            });
        }
    });
    bar.finish_and_clear();
    out.into_inner()
        .expect("eval results lock")
        .into_iter()
        .zip(jobs)
        .map(|(r, job)| {
            r.expect("every job ran").map_err(|e| {
                CliError::Run(format!(
                    "{} {}: {e}",
                    scenarios[job.scenario].2.name,
                    job.spec.setting()
                ))
            })
        })
        .collect()
}

/// One in-process run, reduced to the perturbed window.
fn point_of(s: &Scenario, spec: &PolicySpec, oracle: Option<(u32, u32)>) -> Result<Point, String> {
    let run = match oracle {
        None => inproc::simulate(s, spec),
        Some((g_in, g_out)) => {
            let p = Scheduled::new(s.control.dt_s, g_in, g_out, &gust_windows(s)).map_err(|e| e.to_string())?;
            inproc::simulate_deciding_by(s, spec, Box::new(p))
        }
    };
    let out = match run {
        Ok(out) => out,
        // The vehicle left the controller's domain (a refused sample): the
        // run stopped there, a divergence.
        Err(selftrig_runtime::NodeError::Control { .. }) => {
            return Ok(Point {
                bounded: false,
                samples: 0,
                pos_rms: f64::NAN,
                pos_max: f64::NAN,
                att_rms: f64::NAN,
            })
        }
        Err(e) => return Err(e.to_string()),
    };
    // The same half-tick margin as the summary's window edge.
    let onset = s.perturbation.onset_s - 0.5 * s.control.dt_s;
    let w = &out.summary.perturbed;
    let finite = [w.pos_rms_m, w.pos_max_m, w.att_rms_rad].iter().all(|x| x.is_finite());
    Ok(Point {
        bounded: out.summary.bounded && finite,
        samples: out.samples.iter().filter(|r| r.t >= onset).count() as u64,
        pos_rms: w.pos_rms_m,
        pos_max: w.pos_max_m,
        att_rms: w.att_rms_rad,
    })
}

fn rows_of(scenarios: &[(Family, u64, Scenario)], jobs: &[Job], points: &[Point]) -> Vec<Row> {
    let mut rows = Vec::new();
    for (si, (f, seed, scenario)) in scenarios.iter().enumerate() {
        let mine: Vec<usize> = (0..jobs.len()).filter(|&j| jobs[j].scenario == si).collect();
        let periodic: Vec<usize> = mine
            .iter()
            .copied()
            .filter(|&j| jobs[j].setting.is_none() && jobs[j].oracle.is_none())
            .collect();
        let curve: Vec<Point> = periodic.iter().map(|&j| points[j]).collect();
        // The bound: the periodic runs (g_in = g_out) and the oracle's schedules.
        let bound_jobs: Vec<usize> = mine.iter().copied().filter(|&j| jobs[j].setting.is_none()).collect();
        let bound: Vec<Point> = bound_jobs.iter().map(|&j| points[j]).collect();
        let has_oracle = bound_jobs.len() > periodic.len();
        for &j in mine.iter().filter(|&&j| jobs[j].setting.is_some()) {
            let set = jobs[j].setting.as_ref().expect("policy job");
            let p = points[j];
            let (rms, all) = (ratio(&curve, &p, Criterion::PosRms), ratio(&curve, &p, Criterion::All));
            let oracle = has_oracle.then(|| {
                let frac = ratio(&bound, &p, Criterion::PosRms);
                let job = &jobs[bound_jobs[frac.matched]];
                let k = job.spec.interval_ticks as u32;
                OracleCmp {
                    frac,
                    bound_ratio: if frac.value > 0.0 {
                        rms.value / frac.value
                    } else {
                        f64::NAN
                    },
                    schedule: job.oracle.unwrap_or((k, k)),
                    duty: gust_duty(scenario),
                }
            });
            rows.push(Row {
                family: *f,
                seed: *seed,
                policy: set.policy,
                setting: set.label.clone(),
                tol_mm: set.tol_mm,
                point: p,
                rms,
                all,
                rms_interval: periodic_interval(jobs, &periodic, rms.matched),
                all_interval: periodic_interval(jobs, &periodic, all.matched),
                oracle,
            });
        }
    }
    rows
}

fn periodic_interval(jobs: &[Job], periodic: &[usize], matched: usize) -> usize {
    periodic.get(matched).map_or(0, |&j| jobs[j].spec.interval_ticks)
}

/// The periodic curves the ratios were read from.
fn periodic_csv(scenarios: &[(Family, u64, Scenario)], jobs: &[Job], points: &[Point]) -> String {
    let mut s = String::from("family,seed,interval_ticks,samples,pos_rms_m,pos_max_m,att_rms_rad,diverged\n");
    for (job, p) in jobs
        .iter()
        .zip(points)
        .filter(|(j, _)| j.setting.is_none() && j.oracle.is_none())
    {
        let (f, seed, _) = &scenarios[job.scenario];
        let _ = writeln!(
            s,
            "{f},{seed},{},{},{:.6e},{:.6e},{:.6e},{}",
            job.spec.interval_ticks, p.samples, p.pos_rms, p.pos_max, p.att_rms, !p.bounded
        );
    }
    s
}

pub fn to_csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "family,seed,policy,setting,tol_pos_mm,samples,pos_rms_m,pos_max_m,att_rms_rad,\
         ratio_rms,rms_censored,rms_periodic_interval,ratio_all,all_censored,all_periodic_interval,diverged,\
         oracle_fraction,oracle_censored,oracle_ratio,oracle_g_in,oracle_g_out,gust_duty\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{:.6e},{:.6e},{:.6e},{:.4},{},{},{:.4},{},{},{},{}",
            r.family,
            r.seed,
            r.policy,
            r.setting,
            r.tol_mm.map_or(String::new(), |t| t.to_string()),
            r.point.samples,
            r.point.pos_rms,
            r.point.pos_max,
            r.point.att_rms,
            r.rms.value,
            r.rms.censored,
            r.rms_interval,
            r.all.value,
            r.all.censored,
            r.all_interval,
            !r.point.bounded,
            r.oracle.map_or(",,,,,".to_string(), |o| format!(
                "{:.4},{},{:.4},{},{},{:.4}",
                o.frac.value, o.frac.censored, o.bound_ratio, o.schedule.0, o.schedule.1, o.duty
            ))
        );
    }
    s
}

/// Per family, policy and tolerance (and over all tolerances): median and
/// minimum over seeds of both ratios.
pub fn summary_table(rows: &[Row], families: &[Family]) -> String {
    let mut s = String::new();
    let oracle = rows.iter().any(|r| r.oracle.is_some());
    let _ = write!(
        s,
        "{:<18} {:<15} {:>7} {:>6} {:>11} {:>9} {:>11} {:>9}",
        "family", "policy", "tol mm", "runs", "median rms", "min rms", "median all", "min all"
    );
    if oracle {
        let _ = write!(s, " {:>12} {:>11}", "median frac", "bound ratio");
    }
    s.push('\n');
    let mut policies: Vec<&'static str> = rows.iter().map(|r| r.policy).collect();
    policies.dedup();
    policies.sort_unstable();
    policies.dedup();
    for &f in families {
        for &p in &policies {
            let mut tols: Vec<Option<f64>> = rows
                .iter()
                .filter(|r| r.family == f && r.policy == p)
                .map(|r| r.tol_mm)
                .collect();
            tols.sort_by(|a, b| a.unwrap_or(0.0).total_cmp(&b.unwrap_or(0.0)));
            tols.dedup();
            let mut line = |label: String, sel: &dyn Fn(&Row) -> bool| {
                let pick: Vec<&Row> = rows
                    .iter()
                    .filter(|r| r.family == f && r.policy == p && sel(r))
                    .collect();
                if pick.is_empty() {
                    return;
                }
                let mut rms: Vec<f64> = pick.iter().map(|r| r.rms.value).collect();
                let mut all: Vec<f64> = pick.iter().map(|r| r.all.value).collect();
                let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
                let _ = write!(
                    s,
                    "{:<18} {:<15} {:>7} {:>6} {:>11.2} {:>9.2} {:>11.2} {:>9.2}",
                    f.name(),
                    p,
                    label,
                    pick.len(),
                    median(&mut rms),
                    min(&rms),
                    median(&mut all),
                    min(&all)
                );
                if oracle {
                    let mut frac: Vec<f64> = pick.iter().filter_map(|r| r.oracle.map(|o| o.frac.value)).collect();
                    let mut bound: Vec<f64> = pick.iter().filter_map(|r| r.oracle.map(|o| o.bound_ratio)).collect();
                    let _ = write!(s, " {:>12.2} {:>11.2}", median(&mut frac), median(&mut bound));
                }
                s.push('\n');
            };
            if tols.len() > 1 {
                for &t in &tols {
                    line(t.map_or("-".into(), |t| t.to_string()), &|r: &Row| r.tol_mm == t);
                }
            }
            line("all".into(), &|_| true);
        }
    }
    if oracle {
        s.push_str(&duty_cycle_check(rows, families));
    }
    let diverged = rows.iter().filter(|r| !r.point.bounded).count();
    if diverged > 0 {
        let _ = writeln!(
            s,
            "{diverged} of {} policy runs diverged: counted as ratio 0 (eval.csv: diverged)",
            rows.len()
        );
    }
    let censored = rows.iter().filter(|r| r.rms.censored || r.all.censored).count();
    if censored > 0 {
        let _ = writeln!(
            s,
            "{censored} of {} policy runs beat periodic every tick on some error: their ratio is a lower bound",
            rows.len()
        );
    }
    s
}

/// The duty-cycle estimate `1 / ((1 - d) g / 10 + d)` against the bound it
/// estimates: per family and tolerance, over adaptive's rows, the median
/// gust duty `d`, the median `g_in` of the bound's matched schedules, the
/// estimate at those, and the bound's median ratio at adaptive's error.
fn duty_cycle_check(rows: &[Row], families: &[Family]) -> String {
    let mut s = String::from(
        "duty-cycle check (adaptive's error): family, tol mm, d, bound's g_in / g_out, estimate 1/((1-d) g_in/10 + d), bound ratio\n",
    );
    for &f in families {
        let mut tols: Vec<f64> = rows
            .iter()
            .filter(|r| r.family == f && r.policy == "adaptive")
            .filter_map(|r| r.tol_mm)
            .collect();
        tols.sort_by(f64::total_cmp);
        tols.dedup();
        for t in tols {
            let pick: Vec<OracleCmp> = rows
                .iter()
                .filter(|r| r.family == f && r.policy == "adaptive" && r.tol_mm == Some(t))
                .filter_map(|r| r.oracle)
                .collect();
            if pick.is_empty() {
                continue;
            }
            let mut d: Vec<f64> = pick.iter().map(|o| o.duty).collect();
            let mut g_in: Vec<f64> = pick.iter().map(|o| f64::from(o.schedule.0)).collect();
            let mut g_out: Vec<f64> = pick.iter().map(|o| f64::from(o.schedule.1)).collect();
            let mut bound: Vec<f64> = pick.iter().map(|o| o.bound_ratio).collect();
            let (d, g) = (median(&mut d), median(&mut g_in));
            let estimate = 1.0 / ((1.0 - d) * g / f64::from(ORACLE_M_MAX) + d);
            let _ = writeln!(
                s,
                "  {:<18} {:>5} {:>5.2} {:>5.1} / {:<5.1} {:>9.2} {:>9.2}",
                f.name(),
                t,
                d,
                g,
                median(&mut g_out),
                estimate,
                median(&mut bound)
            );
        }
    }
    s
}

/// The ratio distribution per policy: one dot per family, seed and setting,
/// both criteria side by side, on a log axis with 1 (periodic's break-even)
/// and 3 marked.
struct RatioPlot<'a> {
    rows: &'a [Row],
    families: Vec<Family>,
}

impl Figure for RatioPlot<'_> {
    fn stem(&self) -> String {
        "eval-ratios".into()
    }

    fn title(&self) -> String {
        "Equal-error sample ratio per policy (periodic samples / policy samples): one dot per family, seed and setting"
            .into()
    }

    fn size(&self) -> (u32, u32) {
        (1200, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError>
    where
        DB::ErrorType: 'static,
    {
        let panels = root.split_evenly((1, 2));
        let mut policies: Vec<&'static str> = self.rows.iter().map(|r| r.policy).collect();
        policies.sort_unstable();
        policies.dedup();
        for (panel, (title, pick)) in panels.iter().zip([
            (
                "ratio at equal position RMS",
                (|r: &Row| r.rms.value) as fn(&Row) -> f64,
            ),
            ("ratio with pos max and att RMS also reached", |r: &Row| r.all.value),
        ]) {
            let vals: Vec<f64> = self
                .rows
                .iter()
                .map(pick)
                .filter(|v| v.is_finite() && *v > 0.0)
                .collect();
            let lo = vals.iter().copied().fold(1.0f64, f64::min) * 0.8;
            let hi = vals.iter().copied().fold(3.0f64, f64::max) * 1.25;
            let n = policies.len().max(1) as f64;
            let mut chart = ChartBuilder::on(panel)
                .caption(title, (FONT, CAPTION_SIZE))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(56)
                .build_cartesian_2d(-0.5..n - 0.5, (lo..hi).log_scale())?;
            let names = policies.clone();
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(policies.len().max(1))
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 1e-6 && i >= 0.0 {
                        names.get(i as usize).map_or(String::new(), |s| s.to_string())
                    } else {
                        String::new()
                    }
                })
                .y_desc("periodic samples / policy samples")
                .label_style((FONT, LABEL_SIZE))
                .draw()?;
            for level in [1.0, 3.0] {
                chart.draw_series(LineSeries::new(
                    [(-0.5, level), (n - 0.5, level)],
                    C_GRAY.stroke_width(if level == 1.0 { 2 } else { 1 }),
                ))?;
            }
            let nf = self.families.len().max(1) as f64;
            for (fi, f) in self.families.iter().enumerate() {
                let color = PALETTE[fi % PALETTE.len()];
                let pts: Vec<(f64, f64)> = self
                    .rows
                    .iter()
                    .filter(|r| r.family == *f)
                    .filter_map(|r| {
                        let pi = policies.iter().position(|p| *p == r.policy)? as f64;
                        // Families side by side within a policy's column,
                        // seeds spread a little inside each.
                        let jitter = ((r.seed % 7) as f64 - 3.0) * 0.012;
                        let x = pi + (fi as f64 + 0.5) / nf * 0.7 - 0.35 + jitter;
                        let y = pick(r);
                        (y.is_finite() && y > 0.0).then_some((x, y))
                    })
                    .collect();
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.mix(0.7).filled())))?
                    .label(f.name())
                    .legend(move |(x, y)| Circle::new((x + 8, y), 4, color.filled()));
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(samples: u64, pos_rms: f64, pos_max: f64, att_rms: f64) -> Point {
        Point {
            bounded: true,
            samples,
            pos_rms,
            pos_max,
            att_rms,
        }
    }

    /// A non-monotone periodic curve: the 4-tick run tracks better than
    /// the 2-tick one. The ratio takes the fewest samples among every run
    /// that reaches the error, not the first crossing, and never
    /// interpolates.
    #[test]
    fn ratio_on_a_hand_made_non_monotone_curve() {
        let curve = [
            p(1000, 1.0, 3.0, 1.0), // every tick
            p(500, 1.6, 3.5, 1.2),  // every 2
            p(250, 1.2, 5.0, 1.1),  // every 4: better RMS than every 2
            p(125, 3.0, 9.0, 2.0),  // every 8
        ];
        let policy = p(100, 1.3, 4.0, 1.15);
        let r = ratio(&curve, &policy, Criterion::PosRms);
        assert_eq!((r.value, r.censored, r.matched), (2.5, false, 2));
        // With the max also required, the 4-tick run (max 5.0) no longer
        // counts and neither does 2 (RMS 1.6): only every tick.
        let r = ratio(&curve, &policy, Criterion::All);
        assert_eq!((r.value, r.censored, r.matched), (10.0, false, 0));
        // Equal error counts as reached.
        let r = ratio(&curve, &p(250, 1.2, 5.0, 1.1), Criterion::All);
        assert_eq!((r.value, r.matched), (1.0, 2));
        // Better than every run: a lower bound against the densest run.
        let r = ratio(&curve, &p(400, 0.5, 1.0, 0.5), Criterion::PosRms);
        assert_eq!((r.value, r.censored, r.matched), (2.5, true, 0));
        // A policy worse than the sparsest run: ratio below 1.
        let r = ratio(&curve, &p(200, 4.0, 10.0, 3.0), Criterion::All);
        assert_eq!((r.value, r.censored, r.matched), (0.625, false, 3));
    }

    /// A diverged run never counts: a diverged policy run is ratio 0 (its
    /// NaN error would otherwise be "reached by nothing", a censored lower
    /// bound that looks like a win), and a diverged periodic run reaches
    /// no error, however small its recorded one.
    #[test]
    fn a_diverged_run_never_counts() {
        let mut curve = vec![p(1000, 1.0, 3.0, 1.0), p(500, 0.1, 0.1, 0.1)];
        curve[1].bounded = false;
        let mut nan = p(100, f64::NAN, f64::NAN, f64::NAN);
        nan.bounded = false;
        for c in [Criterion::PosRms, Criterion::All] {
            let r = ratio(&curve, &nan, c);
            assert_eq!((r.value, r.censored), (0.0, false));
            // The diverged 500-sample run would have matched at 5.0.
            let r = ratio(&curve, &p(100, 1.0, 3.0, 1.0), c);
            assert_eq!((r.value, r.censored, r.matched), (10.0, false, 0));
        }
    }

    #[test]
    fn seeds_parse() {
        assert_eq!(parse_seeds("test").unwrap().len(), 20);
        assert_eq!(parse_seeds("test").unwrap()[0], 7000);
        assert_eq!(parse_seeds("train").unwrap(), (0..100).collect::<Vec<_>>());
        assert_eq!(parse_seeds("3..6").unwrap(), vec![3, 4, 5]);
        assert_eq!(parse_seeds("3..=6").unwrap(), vec![3, 4, 5, 6]);
        assert_eq!(parse_seeds("1,9").unwrap(), vec![1, 9]);
        for bad in ["", "x", "5..2", "1..", "0..99999"] {
            assert!(parse_seeds(bad).is_err(), "{bad}");
        }
    }
}
