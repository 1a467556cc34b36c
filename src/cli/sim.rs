//! `selftrig sim`: the closed loop in one process, deterministic.

use super::common::{CliError, LoopOpts};
use clap::Args;
use selftrig_runtime::loops::LoopSpec;
use selftrig_runtime::policy::PolicySpec;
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
}

pub fn run(a: SimArgs) -> Result<ExitCode, CliError> {
    let (scenario, policy) = a.closed_loop.load(true)?;
    let loops = a.closed_loop.loops.recorded_spec(&scenario)?;
    if !loops.is_single() {
        return run_loops(&a, &scenario, &policy, &loops);
    }
    let out = inproc::simulate(&scenario, &policy).map_err(|e| CliError::Run(e.to_string()))?;
    if let Some(dir) = &a.out {
        rundir::write_run(dir, &out.trajectory, &out.samples, &out.summary)
            .map_err(CliError::io(format!("writing {}", dir.display())))?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&out.summary).expect("summary serialises")
        );
    } else {
        print_summary(&out.summary);
        if let Some(dir) = &a.out {
            println!("wrote {}/{{trajectory.csv,samples.csv,summary.json}}", dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `--loops N`: each loop flown on its own, in order (the loops are
/// independent: a graph of N is byte-identical to these); records in
/// `DIR/loop<i>/` beside each loop's scenario.toml, the summary over all.
fn run_loops(a: &SimArgs, scenario: &Scenario, policy: &PolicySpec, loops: &LoopSpec) -> Result<ExitCode, CliError> {
    let mut cores = Vec::with_capacity(loops.count());
    for i in 0..loops.count() {
        let s = loops.scenario_of(scenario, i);
        let out = inproc::simulate(&s, policy).map_err(|e| CliError::Run(format!("loop {i}: {e}")))?;
        if let Some(dir) = &a.out {
            let dir = loops.dir(dir, i);
            std::fs::create_dir_all(&dir)
                .and_then(|_| rundir::write_scenario(&dir, &s))
                .and_then(|_| rundir::write_run(&dir, &out.trajectory, &out.samples, &out.summary))
                .map_err(CliError::io(format!("writing {}", dir.display())))?;
        }
        if !a.json {
            println!(
                "loop {i:>3}: samples {:>6}  perturbed pos rms {:.3} mm  bounded {}",
                out.summary.samples,
                out.summary.perturbed.pos_rms_m * 1e3,
                out.summary.bounded
            );
        }
        cores.push(out.summary);
    }
    let all = Summary::of_loops(&cores).expect("at least one loop");
    if let Some(dir) = &a.out {
        rundir::write_json(&dir.join(rundir::SUMMARY_FILE), &all)
            .map_err(CliError::io(format!("writing {}", dir.display())))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&all).expect("summary serialises"));
    } else {
        println!("all {} loops:", loops.count());
        print_summary(&all);
    }
    Ok(ExitCode::SUCCESS)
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
