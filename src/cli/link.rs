//! `--link`: the checks a two-site run needs before anything starts, and
//! the bridge node's entry point (`selftrig node bridge`).

use super::common::CliError;
use selftrig_runtime::ipc::{Clock, WaitMode};
use selftrig_runtime::launch::{Fault, FaultKind};
use selftrig_runtime::link::LinkRate;
use std::path::Path;
use std::process::ExitCode;

/// Refuse, in one line, a `--link` this invocation cannot run.
pub fn check(link: Option<LinkRate>, clock: Clock, wait: WaitMode, faults: &[Fault]) -> Result<(), CliError> {
    if link.is_none() {
        return match faults
            .iter()
            .find(|f| matches!(f.kind, FaultKind::LinkDown { .. } | FaultKind::KillBridge { .. }))
        {
            Some(f) => Err(CliError::Usage(format!(
                "--inject {}: there is no link to take down (and no bridge) without --link RATE",
                f.kind.label()
            ))),
            None => Ok(()),
        };
    }
    if clock == Clock::Sim {
        return Err(CliError::Usage(
            "--link runs in wall clock only: the bridges forward in real time (drop --clock sim)".into(),
        ));
    }
    if wait == WaitMode::Busy {
        // A bridge matches its site's wait mode: with busy sampler and
        // controller, three more threads would spin on a 2-core machine.
        return Err(CliError::Usage(
            "--link runs with --wait block only: the bridges would busy-poll too".into(),
        ));
    }
    if !cfg!(feature = "link") {
        return Err(CliError::Usage(
            "--link needs a build with the link feature: cargo build --release --features link".into(),
        ));
    }
    selftrig_runtime::link::netns::preflight().map_err(|e| CliError::Usage(e.to_string()))
}

/// `selftrig node bridge --config FILE`.
#[cfg(feature = "link")]
pub fn bridge_node(config: &Path) -> Result<ExitCode, CliError> {
    selftrig_runtime::link::bridge_main(config).map_err(|e| CliError::Run(format!("bridge node: {e}")))?;
    Ok(ExitCode::SUCCESS)
}

/// `selftrig node bridge` in a build without the link feature.
#[cfg(not(feature = "link"))]
pub fn bridge_node(_config: &Path) -> Result<ExitCode, CliError> {
    Err(CliError::Usage(
        "the bridge node needs a build with the link feature: cargo build --release --features link".into(),
    ))
}
