//! `selftrig report`: compare finished runs in one table and draw their plots.

use super::common::CliError;
use crate::report::{self, Options, ReportError};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
#[command(after_help = "\
Each DIR is a run directory (it holds summary.json) or a parent of run
directories, e.g. what `selftrig run` writes (DIR/self-triggered,
DIR/periodic-1, DIR/periodic-N). Every triggered run is compared with periodic
sampling every tick (2 ms) and with periodic sampling at its own average rate
(mean interval rounded to whole ticks), same scenario, actuation and duration;
the table says when a baseline dominates it (no more samples, smaller error).

Plots per run (PNG and SVG): tracking (Fig. 3), attitude (Fig. 5), triggers
(Fig. 6: trigger stamps, V_a, V_b), intervals (m_k histogram) and latency
(percentiles per hop from the .hlog interval logs, when present).

Examples:
  selftrig report runs/run-1712345678
  selftrig report runs/a/self-triggered runs/b/periodic-7 --out /tmp/plots
  selftrig report runs/a --json --no-plots")]
pub struct ReportArgs {
    /// Run directories, or parents of run directories.
    #[arg(value_name = "DIR", required = true)]
    pub dirs: Vec<PathBuf>,
    /// Write plots here (DIR/<run>/ with several runs) instead of <run dir>/plots/.
    #[arg(long, value_name = "PLOTDIR")]
    pub out: Option<PathBuf>,
    /// Print the comparison as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Only the table: draw no plots.
    #[arg(long)]
    pub no_plots: bool,
}

impl From<ReportError> for CliError {
    fn from(e: ReportError) -> Self {
        match e {
            ReportError::NoRuns(_) => CliError::Usage(e.to_string()),
            ReportError::Io { context, source } => CliError::Io { context, source },
            // A file the user pointed at that this build cannot read: bad input.
            ReportError::Parse { .. } => CliError::Usage(e.to_string()),
        }
    }
}

pub fn run(a: ReportArgs) -> Result<ExitCode, CliError> {
    let out = report::report(
        &a.dirs,
        &Options {
            plot_dir: a.out,
            plots: !a.no_plots,
        },
    )?;
    for w in &out.warnings {
        eprintln!("warning: {w}");
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out.json).expect("json"));
    } else {
        print!("{}", out.text);
    }
    Ok(ExitCode::SUCCESS)
}

/// The report `selftrig run` prints after its runs: the table to stdout (or
/// nothing with `json`), saved as `root/report.txt`, plots in each run dir.
pub fn after_run(root: &Path, quiet: bool) -> Result<report::Output, CliError> {
    let out = report::report(&[root.to_path_buf()], &Options::default())?;
    for w in &out.warnings {
        eprintln!("warning: {w}");
    }
    let path = root.join("report.txt");
    selftrig_runtime::record::write_atomic(&path, out.text.as_bytes())
        .map_err(CliError::io(format!("writing {}", path.display())))?;
    if !quiet {
        println!();
        print!("{}", out.text);
        println!("report: {}", path.display());
    }
    Ok(out)
}
