//! The run directory: trajectory.csv, samples.csv, summary.json, written
//! atomically; summary.json last, so its presence marks a complete run.

use crate::record::{samples_csv, trajectory_csv, write_atomic, SampleRow, TrajectoryRow};
use std::io;
use std::path::Path;

/// One row per tick ([`crate::record::TRAJECTORY_HEADER`]).
pub const TRAJECTORY_FILE: &str = "trajectory.csv";
/// One row per controller activation ([`crate::record::SAMPLES_HEADER`]).
pub const SAMPLES_FILE: &str = "samples.csv";
/// The scenario a loop of a multi-loop run flew, as TOML.
pub const SCENARIO_FILE: &str = "scenario.toml";
/// The run's summary; written last, so its presence marks a complete run.
pub const SUMMARY_FILE: &str = "summary.json";

/// Write `dir/trajectory.csv` atomically.
pub fn write_trajectory(dir: &Path, rows: &[TrajectoryRow]) -> io::Result<()> {
    write_atomic(&dir.join(TRAJECTORY_FILE), trajectory_csv(rows).as_bytes())
}

/// Write `dir/samples.csv` atomically.
pub fn write_samples(dir: &Path, rows: &[SampleRow]) -> io::Result<()> {
    write_atomic(&dir.join(SAMPLES_FILE), samples_csv(rows).as_bytes())
}

/// Write `dir/scenario.toml` atomically: what a loop flew, so that `selftrig
/// sim --scenario` can fly it again alone.
pub fn write_scenario(dir: &Path, scenario: &crate::scenario::Scenario) -> io::Result<()> {
    let text = toml::to_string(scenario).map_err(io::Error::other)?;
    write_atomic(&dir.join(SCENARIO_FILE), text.as_bytes())
}

/// Write `value` as pretty JSON (with a final newline) to `path`, atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> io::Result<()> {
    let mut text = serde_json::to_string_pretty(value).map_err(io::Error::other)?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Write a finished in-process run: CSVs first, summary.json last.
pub fn write_run(
    dir: &Path,
    trajectory: &[TrajectoryRow],
    samples: &[SampleRow],
    summary: &impl serde::Serialize,
) -> io::Result<()> {
    std::fs::create_dir_all(dir)?;
    write_trajectory(dir, trajectory)?;
    write_samples(dir, samples)?;
    write_json(&dir.join(SUMMARY_FILE), summary)
}

/// The last non-empty line of a node's log, as `: <line>` (empty when there
/// is none), to say why a process died.
pub fn last_log_line(path: &Path) -> String {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(|l| format!(": {}", l.trim()))
        })
        .unwrap_or_default()
}
