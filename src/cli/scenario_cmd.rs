//! `selftrig scenario`: list, show, check and generate scenarios.

use super::common::CliError;
use clap::Subcommand;
use selftrig_runtime::family::{self, Family};
use selftrig_runtime::scenario::{Scenario, EMBEDDED};
use std::path::PathBuf;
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
    /// Write a random scenario of a family, the same for the same seed (ranges:
    /// runtime/src/family.rs). Tune on seeds 0-99, report on 7000 and up (1000-1019, 2000-2019, 3000-3019, 4000-4019, 5000-5019 and 6000-6019 are retired).
    Generate {
        /// gusty-hover, gusty-slow-helix, gusty-paper-helix or mismatch-helix.
        #[arg(long, value_parser = parse_family)]
        family: Family,
        #[arg(long)]
        seed: u64,
        /// Write the TOML here instead of stdout.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
}

fn parse_family(s: &str) -> Result<Family, String> {
    s.parse().map_err(|e: family::UnknownFamily| e.to_string())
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
        ScenarioCommand::Generate { family, seed, out } => {
            let text = family::generate_toml(family, seed)?;
            // Parse what is written, so a file that leaves here passes `check`.
            Scenario::parse(&text, &format!("<{family} seed {seed}>"))?;
            match out {
                Some(path) => {
                    std::fs::write(&path, &text).map_err(CliError::io(format!("writing {}", path.display())))?
                }
                None => print!("{text}"),
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
