//! `selftrig`: launch the self-triggered control graph, simulate it, inspect
//! its design, and measure what self-triggering saves and costs.

mod cli;
mod report;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::dispatch(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
