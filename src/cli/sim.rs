//! `selftrig sim`: the closed loop in one process, deterministic.

use super::common::{CliError, LoopOpts};
use clap::Args;
use selftrig_runtime::loops::LoopSpec;
use selftrig_runtime::policy::PolicySpec;
use selftrig_runtime::replay::{DelayDraws, RecordedDelays};
use selftrig_runtime::scenario::Scenario;
use selftrig_runtime::{inproc, rundir, summary::Summary};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub closed_loop: LoopOpts,
    /// Write trajectory.csv, samples.csv and summary.json into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub latency_from: LatencyFromArgs,
}

/// `--latency-from DIR`: a recorded run's command delays instead of a fixed modelled latency.
#[derive(Debug, Clone, Args)]
pub struct LatencyFromArgs {
    /// Delay each command by a draw (per sample) from the command delays a
    /// recorded run measured (its record/plant.iox2: `command_apply_delay`,
    /// from the start of the sampled tick to the arrival at the plant).
    #[arg(long, value_name = "DIR", conflicts_with = "command_latency_us")]
    pub latency_from: Option<PathBuf>,
    /// Seed of the draws (loop i draws from seed + i): the same seed flies the same run.
    #[arg(long, value_name = "S", default_value_t = 0, requires = "latency_from")]
    pub latency_seed: u64,
}

/// What a lockstep flight draws its command delays from, if not the scenario's fixed latency.
pub struct DrawnDelays<'a> {
    /// A recorded run's delays.
    pub delays: &'a RecordedDelays,
    /// Seed of loop 0's draws.
    pub seed: u64,
}

impl DrawnDelays<'_> {
    fn of_loop(&self, i: usize) -> DelayDraws {
        self.delays.draws(self.seed.wrapping_add(i as u64))
    }
}

/// The recorded delays of `--latency-from DIR`; a directory that is not a
/// recorded run is bad input.
pub fn load_delays(dir: &std::path::Path) -> Result<RecordedDelays, CliError> {
    if !dir.is_dir() {
        return Err(CliError::Usage(format!("{}: not a run directory", dir.display())));
    }
    RecordedDelays::load(dir).map_err(|e| CliError::Usage(e.to_string()))
}

/// One line on the delays drawn from.
pub fn describe_delays(dir: &std::path::Path, d: &RecordedDelays) -> String {
    format!(
        "command delays drawn per sample from {} ({} recorded: p50 {:.0} us, p99 {:.0} us, max {:.0} us)",
        dir.display(),
        d.len(),
        d.quantile_ns(0.5) as f64 * 1e-3,
        d.quantile_ns(0.99) as f64 * 1e-3,
        d.quantile_ns(1.0) as f64 * 1e-3
    )
}

pub fn run(a: SimArgs) -> Result<ExitCode, CliError> {
    let (scenario, policy) = a.closed_loop.load(true)?;
    let loops = a.closed_loop.loops.recorded_spec(&scenario)?;
    let recorded = a.latency_from.latency_from.as_deref().map(load_delays).transpose()?;
    if let (Some(dir), Some(d), false) = (&a.latency_from.latency_from, &recorded, a.json) {
        println!("{}", describe_delays(dir, d));
    }
    let delays = recorded.as_ref().map(|delays| DrawnDelays {
        delays,
        seed: a.latency_from.latency_seed,
    });
    let flight = Flight {
        delays: delays.as_ref(),
        out: a.out.as_deref(),
        json: a.json,
    };
    fly(&scenario, &policy, &loops, &flight)?;
    Ok(ExitCode::SUCCESS)
}

/// How a lockstep flight is flown and told.
pub struct Flight<'a> {
    /// Command delays drawn from a recorded run's; none: the scenario's fixed latency.
    pub delays: Option<&'a DrawnDelays<'a>>,
    /// Where its records go, if anywhere.
    pub out: Option<&'a std::path::Path>,
    /// Print the summary as JSON.
    pub json: bool,
}

/// Fly `scenario` under `policy` in lockstep, every loop of `loops`, as
/// `flight` says: write the records and print the summary. Returns the summary.
pub fn fly(scenario: &Scenario, policy: &PolicySpec, loops: &LoopSpec, flight: &Flight) -> Result<Summary, CliError> {
    let Flight { delays, out, json } = *flight;
    if !loops.is_single() {
        return fly_loops(scenario, policy, loops, flight);
    }
    let out_run = inproc::simulate_with(scenario, policy, delays.map(|d| d.of_loop(0)))
        .map_err(|e| CliError::Run(e.to_string()))?;
    if let Some(dir) = out {
        rundir::write_run(dir, &out_run.trajectory, &out_run.samples, &out_run.summary)
            .map_err(CliError::io(format!("writing {}", dir.display())))?;
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&out_run.summary).expect("summary serialises")
        );
    } else {
        print_summary(&out_run.summary);
        if let Some(dir) = out {
            println!("wrote {}/{{trajectory.csv,samples.csv,summary.json}}", dir.display());
        }
    }
    Ok(out_run.summary)
}

/// `--loops N`: each loop flown on its own, in order (the loops are
/// independent: a graph of N is byte-identical to these); records in
/// `DIR/loop<i>/` beside each loop's scenario.toml, the summary over all.
fn fly_loops(scenario: &Scenario, policy: &PolicySpec, loops: &LoopSpec, flight: &Flight) -> Result<Summary, CliError> {
    let Flight { delays, out, json } = *flight;
    let mut cores = Vec::with_capacity(loops.count());
    for i in 0..loops.count() {
        let s = loops.scenario_of(scenario, i);
        let run = inproc::simulate_with(&s, policy, delays.map(|d| d.of_loop(i)))
            .map_err(|e| CliError::Run(format!("loop {i}: {e}")))?;
        if let Some(dir) = out {
            let dir = loops.dir(dir, i);
            std::fs::create_dir_all(&dir)
                .and_then(|_| rundir::write_scenario(&dir, &s))
                .and_then(|_| rundir::write_run(&dir, &run.trajectory, &run.samples, &run.summary))
                .map_err(CliError::io(format!("writing {}", dir.display())))?;
        }
        if !json {
            println!(
                "loop {i:>3}: samples {:>6}  perturbed pos rms {:.3} mm  bounded {}",
                run.summary.samples,
                run.summary.perturbed.pos_rms_m * 1e3,
                run.summary.bounded
            );
        }
        cores.push(run.summary);
    }
    let all = Summary::of_loops(&cores).expect("at least one loop");
    if let Some(dir) = out {
        rundir::write_json(&dir.join(rundir::SUMMARY_FILE), &all)
            .map_err(CliError::io(format!("writing {}", dir.display())))?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&all).expect("summary serialises"));
    } else {
        println!("all {} loops:", loops.count());
        print_summary(&all);
    }
    Ok(all)
}

pub fn print_summary(s: &Summary) {
    println!(
        "scenario {}  policy {}  actuation {:?}  clock {}",
        s.scenario,
        s.label,
        s.actuation,
        s.clock.name()
    );
    println!(
        "samples {} in {:.1} s (mean interval {:.2} ms, m_k {}..{})  bounded: {}",
        s.samples, s.duration_s, s.mean_interval_ms, s.min_interval_ticks, s.max_interval_ticks, s.bounded
    );
    println!(
        "{:<10} {:>12} {:>12} {:>14} {:>14}",
        "window", "pos rms mm", "pos max mm", "att rms mrad", "att max mrad"
    );
    for (name, w) in [("all", &s.all), ("steady", &s.steady), ("perturbed", &s.perturbed)] {
        println!(
            "{:<10} {:>12.3} {:>12.3} {:>14.3} {:>14.3}",
            name,
            w.pos_rms_m * 1e3,
            w.pos_max_m * 1e3,
            w.att_rms_rad * 1e3,
            w.att_max_rad * 1e3
        );
    }
}
