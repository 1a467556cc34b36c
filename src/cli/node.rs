//! `selftrig node <role>`: the entry point of one graph process, started by
//! `selftrig run` (hidden from --help).

use super::common::CliError;
use clap::Args;
use selftrig_runtime::ipc::{node_main, Role};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
pub struct NodeArgs {
    /// plant, sampler, controller or bridge.
    pub role: String,
    /// The node-config.json the launcher wrote.
    #[arg(long)]
    pub config: PathBuf,
}

pub fn run(a: NodeArgs) -> Result<ExitCode, CliError> {
    if a.role == "bridge" {
        return super::link::bridge_node(&a.config);
    }
    let role = Role::parse(&a.role)
        .ok_or_else(|| CliError::Usage(format!("unknown node role `{}` (plant, sampler, controller)", a.role)))?;
    node_main(role, &a.config).map_err(|e| CliError::Run(format!("{} node: {e}", role.name())))?;
    Ok(ExitCode::SUCCESS)
}
