//! `selftrig replay DIR`: fly a recorded run again in process and compare it
//! with its record (see `selftrig_runtime::replay`).

use super::common::CliError;
use super::policy_choice::PolicyChoice;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
#[command(after_help = "\
Prints `identical` when every command (forces and next read) and plant decision matches the
record and the trajectory equals trajectory.csv byte for byte; otherwise the
first divergence (loop, tick, field, recorded vs replayed) and exits 1.

With --policy P it asks what P would have done instead: the recorded scenario
(each loop's own) flown in lockstep under P, each command delayed by a draw
from the delays the run measured, beside what the recorded run did.

Example:
  selftrig run --policy self-triggered --inject kill:controller@3s --out runs/k
  selftrig replay runs/k
  selftrig replay runs/k --policy periodic:8")]
pub struct ReplayArgs {
    /// A run directory written by `selftrig run` (or soak, --loops) with its record/.
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// What if: fly the recorded scenario under this policy instead
    /// (`periodic:8`, `self-triggered`, `adaptive:tol=0.5mm`, ...).
    #[arg(long, value_name = "P")]
    pub policy: Option<PolicyChoice>,
    /// Where the what-if flight's trajectory.csv, samples.csv and
    /// summary.json go [default: DIR/what-if/P].
    #[arg(long, value_name = "OUT", requires = "policy")]
    pub out: Option<PathBuf>,
    /// Seed of the what-if's delay draws (loop i draws from seed + i).
    #[arg(long, value_name = "S", default_value_t = 0, requires = "policy")]
    pub latency_seed: u64,
}

pub fn run(a: ReplayArgs) -> Result<ExitCode, CliError> {
    if !a.dir.is_dir() {
        return Err(CliError::Usage(format!("{}: not a run directory", a.dir.display())));
    }
    if let Some(choice) = &a.policy {
        let out = a
            .out
            .clone()
            .unwrap_or_else(|| super::what_if::default_out(&a.dir, choice));
        return super::what_if::run(&a.dir, choice, &out, a.latency_seed);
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
            eprintln!(
                "refused again: {} samples by the control law, {} as too old",
                report.control_refusals, report.stale_samples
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
