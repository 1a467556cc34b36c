//! `selftrig sim`: the closed loop in one process, deterministic.

use super::common::{CliError, LoopOpts};
use clap::Args;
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
