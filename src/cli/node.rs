//! `selftrig node <role>`: the entry point of one graph process, started by
//! `selftrig run` (hidden from --help).

use super::common::CliError;
use clap::Args;
use selftrig_runtime::ipc::{node_main, Role};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
pub struct NodeArgs {
    /// plant, sampler or controller.
    pub role: String,
    /// The node-config.json the launcher wrote.
    #[arg(long)]
    pub config: PathBuf,
}

pub fn run(a: NodeArgs) -> Result<ExitCode, CliError> {
    let role = Role::parse(&a.role)
        .ok_or_else(|| CliError::Usage(format!("unknown node role `{}` (plant, sampler, controller)", a.role)))?;
    node_main(role, &a.config).map_err(|e| CliError::Run(format!("{} node: {e}", role.name())))?;
    Ok(ExitCode::SUCCESS)
}
