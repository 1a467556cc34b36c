//! `selftrig replay DIR`: fly a recorded run again in process and compare it
//! with its record (see `selftrig_runtime::replay`).

use super::common::CliError;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
#[command(after_help = "\
Prints `identical` when every command (forces and next read) and plant decision matches the
record and the trajectory equals trajectory.csv byte for byte; otherwise the
first divergence (loop, tick, field, recorded vs replayed) and exits 1.

Example:
  selftrig run --policy self-triggered --inject kill:controller@3s --out runs/k
  selftrig replay runs/k")]
pub struct ReplayArgs {
    /// A run directory written by `selftrig run` (or soak, --loops) with its record/.
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
}

pub fn run(a: ReplayArgs) -> Result<ExitCode, CliError> {
    if !a.dir.is_dir() {
        return Err(CliError::Usage(format!("{}: not a run directory", a.dir.display())));
    }
    let started = std::time::Instant::now();
    let report = selftrig_runtime::replay::replay(&a.dir).map_err(|e| CliError::Usage(e.to_string()))?;
    let took = started.elapsed().as_secs_f64();
    match report.divergence {
        None => {
            println!("identical");
            eprintln!(
                "{} loop(s), {} generation(s): {} commands, {} receipts, {} trajectory rows compared in {took:.2} s",
                report.loops, report.generations, report.commands, report.receipts, report.ticks
            );
            if report.trajectory_not_kept > 0 {
                eprintln!(
                    "{} loop(s) kept no trajectory.csv (a soak keeps statistics only): their plant decisions and failsafe changes were compared, not the state",
                    report.trajectory_not_kept
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Some(d) => {
            println!("{d}");
            Ok(ExitCode::from(1))
        }
    }
}
