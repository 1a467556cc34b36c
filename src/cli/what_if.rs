//! `selftrig replay DIR --policy P`: what another policy would have done on
//! the recorded run's machine. The run's scenario (each loop's own) is flown
//! in lockstep under P, every command delayed by a draw from the delays the
//! run measured; the report sets it beside what the recorded run did.

use super::common::{CliError, PolicyOpts};
use super::policy_choice::PolicyChoice;
use super::sim::{describe_delays, fly, load_delays, DrawnDelays, Flight};
use selftrig_runtime::replay::load_config;
use selftrig_runtime::summary::Summary;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Where a what-if flight of `choice` goes by default: beside the record, not over it.
pub fn default_out(dir: &Path, choice: &PolicyChoice) -> PathBuf {
    dir.join("what-if").join(choice.to_string().replace(':', "-"))
}

/// Fly the recorded run in `dir` again under `choice`, with its delays drawn from `seed`.
pub fn run(dir: &Path, choice: &PolicyChoice, out: &Path, seed: u64) -> Result<ExitCode, CliError> {
    let (cfg, scenario) = load_config(dir).map_err(|e| CliError::Usage(e.to_string()))?;
    let delays = load_delays(dir)?;
    let policy = choice.apply(&PolicyOpts::default()).resolve(&scenario)?;
    println!(
        "what if: {} instead of {}, on the scenario recorded in {}",
        policy.label(),
        cfg.policy.label(),
        dir.display()
    );
    println!("{}", describe_delays(dir, &delays));
    let drawn = DrawnDelays { delays: &delays, seed };
    let flight = Flight {
        delays: Some(&drawn),
        out: Some(out),
        json: false,
    };
    let what_if = fly(&scenario, &policy, &cfg.loops, &flight)?;
    if let Some(recorded) = recorded_summary(dir) {
        println!();
        compare(&recorded, &what_if);
    }
    Ok(ExitCode::SUCCESS)
}

/// The recorded run's summary, if it finished with one.
fn recorded_summary(dir: &Path) -> Option<Summary> {
    let text = std::fs::read_to_string(dir.join(selftrig_runtime::rundir::SUMMARY_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// Recorded against what-if, the figures a user compares.
fn compare(recorded: &Summary, what_if: &Summary) {
    println!("{:<28} {:>16} {:>16}", "", "recorded", "what if");
    println!("{:<28} {:>16} {:>16}", "policy", recorded.label, what_if.label);
    println!("{:<28} {:>16} {:>16}", "samples", recorded.samples, what_if.samples);
    let mm = |x: f64| format!("{:.3}", x * 1e3);
    for (name, r, w) in [
        (
            "perturbed pos rms mm",
            recorded.perturbed.pos_rms_m,
            what_if.perturbed.pos_rms_m,
        ),
        (
            "perturbed pos max mm",
            recorded.perturbed.pos_max_m,
            what_if.perturbed.pos_max_m,
        ),
        ("all pos rms mm", recorded.all.pos_rms_m, what_if.all.pos_rms_m),
    ] {
        println!("{name:<28} {:>16} {:>16}", mm(r), mm(w));
    }
    println!("{:<28} {:>16} {:>16}", "bounded", recorded.bounded, what_if.bounded);
}
