//! `selftrig scenario`: list, show and check scenarios.

use super::common::CliError;
use clap::Subcommand;
use selftrig_runtime::scenario::{Scenario, EMBEDDED};
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum ScenarioCommand {
    /// List the embedded scenarios.
    List,
    /// Print a scenario as TOML (a starting point for your own).
    Show {
        /// Embedded name or file.
        name: String,
    },
    /// Parse and validate a scenario file; exit 2 with the offending line if bad.
    Check {
        /// Embedded name or file.
        name: String,
    },
}

pub fn run(c: ScenarioCommand) -> Result<ExitCode, CliError> {
    match c {
        ScenarioCommand::List => {
            for (name, _) in EMBEDDED {
                let s = Scenario::load(name)?;
                println!("{name:<16} {}", s.description);
            }
        }
        ScenarioCommand::Show { name } => print!("{}", Scenario::load(&name)?.source_text()),
        ScenarioCommand::Check { name } => {
            let s = Scenario::load(&name)?;
            println!(
                "{}: ok ({} ticks of {} ms)",
                s.source_name,
                s.ticks(),
                s.control.dt_s * 1e3
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
