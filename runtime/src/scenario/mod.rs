//! Scenarios: the TOML description of a run (vehicle, perturbation, trajectory,
//! control and trigger settings), the embedded scenarios, and validation whose
//! errors name the file, the line and the key.
//!
//! # Example
//!
//! Load an embedded scenario by name, or parse your own TOML text; every
//! error names the source, the line and the key:
//!
//! ```
//! use selftrig_runtime::scenario::{embedded_text, Scenario};
//!
//! let s = Scenario::load("paper-helix").unwrap();
//! assert_eq!(s.trigger.m_max, 10);
//! assert_eq!(s.ticks(), 10_000); // 20 s at 2 ms
//!
//! // Start from an embedded scenario's text, as `selftrig scenario show` prints it.
//! let text = embedded_text("paper-helix").unwrap().replace("m_max = 10", "m_max = 25");
//! let mine = Scenario::parse(&text, "mine.toml").unwrap();
//! assert_eq!(mine.trigger.m_max, 25);
//!
//! // Out of range: refused, and the message says where.
//! let bad = text.replace("m_max = 25", "m_max = 0");
//! let err = Scenario::parse(&bad, "mine.toml").unwrap_err().to_string();
//! assert!(err.starts_with("mine.toml:") && err.contains("trigger.m_max"), "{err}");
//!
//! // The plant, controller and trigger settings the nodes are built from.
//! assert_eq!(s.plant_config().step_s, 0.0005);
//! assert_eq!(s.indi_config().gains, [-6.3, -5.0]);
//! ```
//!
//! # Layout
//!
//! - `schema.rs`: the serde types, one per TOML section (`deny_unknown_fields`
//!   everywhere; a section whose keys are all optional defaults as a whole);
//! - `validate.rs`: the range checks serde cannot express, and the limits;
//! - `convert.rs`: the plant, controller and trajectory configs a run is built from;
//! - here: parsing, the embedded scenarios and the error type.
//!
//! Everything public is re-exported here, so callers write
//! `selftrig_runtime::scenario::Scenario`, whichever file a type lives in.

mod convert;
mod schema;
mod validate;

pub use schema::*;
pub(crate) use schema::{default_drift_memory_s, default_tol_att_rad, default_tol_pos_m, default_v_floor};
pub use validate::{
    MAX_COMMAND_LATENCY_US, MAX_DURATION_S, MAX_GRAPH_TIME_S, MAX_RECORDED_TICKS, MAX_RESTARTS, MAX_RESTART_BACKOFF_S,
    MAX_SUBSTEPS, MAX_TICKS,
};

use std::path::Path;

/// The scenarios shipped inside the binary: usable by name with no file on disk.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("paper-helix", include_str!("../../../scenarios/paper-helix.toml")),
    ("paper-printed", include_str!("../../../scenarios/paper-printed.toml")),
    ("gusty-hover", include_str!("../../../scenarios/gusty-hover.toml")),
    (
        "gusty-slow-helix",
        include_str!("../../../scenarios/gusty-slow-helix.toml"),
    ),
];

/// The default scenario.
pub const DEFAULT_SCENARIO: &str = "paper-helix";

/// A scenario that failed to load: where, and what is wrong, in one line.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file exists but cannot be read.
    #[error("{source_name}: cannot read: {reason}")]
    Unreadable {
        /// The path given.
        source_name: String,
        /// What the OS said.
        reason: String,
    },
    /// Neither a file nor an embedded scenario's name.
    #[error("unknown scenario `{0}`: not a file, and not one of the embedded scenarios ({embedded})", embedded = embedded_names())]
    Unknown(String),
    /// Not valid TOML, not the schema, or out of range.
    #[error("{source_name}:{line}: key `{key}`: {message}")]
    Invalid {
        /// A path or `<embedded NAME>`.
        source_name: String,
        /// 1-based line of the key; 0 when the key is not written (a default).
        line: usize,
        /// Dotted key, e.g. `trigger.m_max`.
        key: String,
        /// What is wrong with it.
        message: String,
    },
}

fn embedded_names() -> String {
    EMBEDDED.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
}

impl Scenario {
    /// `name_or_path`: an embedded scenario's name, or a TOML file.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        let path = Path::new(name_or_path);
        if path.exists() {
            let text = std::fs::read_to_string(path).map_err(|e| ScenarioError::Unreadable {
                source_name: name_or_path.to_string(),
                reason: e.to_string(),
            })?;
            return Self::parse(&text, name_or_path);
        }
        match embedded_text(name_or_path) {
            Some(text) => Self::parse(text, &format!("<embedded {name_or_path}>")),
            None => Err(ScenarioError::Unknown(name_or_path.to_string())),
        }
    }

    /// Parse and validate TOML text; `source_name` labels errors.
    pub fn parse(text: &str, source_name: &str) -> Result<Scenario, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| {
            let (line, key) = match e.span() {
                Some(span) => locate_span(text, span.start),
                None => (0, String::from("?")),
            };
            ScenarioError::Invalid {
                source_name: source_name.to_string(),
                line,
                key,
                message: e.message().trim().to_string(),
            }
        })?;
        s.source_name = source_name.to_string();
        s.source_text = text.to_string();
        s.validate()?;
        Ok(s)
    }

    /// The scenario as TOML (what `selftrig scenario show` prints for a file).
    pub fn source_text(&self) -> &str {
        &self.source_text
    }
}

/// The text of an embedded scenario.
pub fn embedded_text(name: &str) -> Option<&'static str> {
    EMBEDDED.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// 1-based line and the dotted key of the `key = value` line holding byte `offset`.
fn locate_span(text: &str, offset: usize) -> (usize, String) {
    let offset = offset.min(text.len());
    let line_no = text[..offset].matches('\n').count() + 1;
    let mut table = String::new();
    let mut key = String::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.starts_with('[') {
            table = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
        } else if let Some((k, _)) = l.split_once('=') {
            if !l.starts_with('#') {
                key = k.trim().to_string();
            }
        }
        if i + 1 == line_no {
            if l.starts_with('[') {
                return (line_no, table);
            }
            break;
        }
    }
    let full = match (table.is_empty(), key.is_empty()) {
        (true, _) => key,
        (false, true) => table,
        (false, false) => format!("{table}.{key}"),
    };
    (line_no, if full.is_empty() { "?".into() } else { full })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_scenarios_load() {
        for (name, _) in EMBEDDED {
            let s = Scenario::load(name).unwrap();
            assert_eq!(&s.name, name);
            assert_eq!(s.ticks(), 10_000);
        }
    }

    #[test]
    fn unknown_key_names_line_and_key() {
        let text = embedded_text("paper-helix")
            .unwrap()
            .replace("m_max = 10", "m_max = 10\nbogus = 1");
        let e = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(e.starts_with("x.toml:"), "{e}");
        assert!(e.contains("bogus"), "{e}");
        let line: usize = e.split(':').nth(1).unwrap().parse().unwrap();
        assert_eq!(text.lines().nth(line - 1).unwrap(), "bogus = 1");
    }

    #[test]
    fn wrong_type_names_key() {
        let text = embedded_text("paper-helix")
            .unwrap()
            .replace("dt_s = 0.002", "dt_s = \"fast\"");
        let e = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("control.dt_s"), "{e}");
    }

    #[test]
    fn out_of_range_names_key_and_line() {
        let text = embedded_text("paper-helix")
            .unwrap()
            .replace("m_max = 10", "m_max = 1000");
        let e = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("trigger.m_max"), "{e}");
        let line: usize = e.split(':').nth(1).unwrap().parse().unwrap();
        assert_eq!(text.lines().nth(line - 1).unwrap(), "m_max = 1000");
    }

    /// The defaults of optional keys, pinned to their values: moving them
    /// between serde attributes and `Default` impls must not change a run.
    #[test]
    fn defaults_of_optional_keys() {
        let text = embedded_text("paper-helix")
            .unwrap()
            .replace("min_abs_q0 = 0.05\n", "")
            .replace("periodic_interval_ticks = 1\n", "")
            .replace("z = { offset = -1.0, rate = 0.4 }", "z = {}");
        assert!(!text.contains("[graph"));
        let s = Scenario::parse(&text, "x.toml").unwrap();
        assert_eq!(s.control.min_abs_q0, 0.05);
        let t = &s.trigger;
        assert_eq!(
            (
                t.periodic_interval_ticks,
                t.tol_pos_m,
                t.tol_att_rad,
                t.drift_memory_s,
                t.v_floor
            ),
            (1, 0.016, 0.012, 0.0, 5e-6)
        );
        assert_eq!(
            (s.trajectory.z.offset, s.trajectory.z.rate, s.trajectory.z.amplitude),
            (0.0, 0.0, 0.0)
        );
        let g = &s.graph;
        assert_eq!(g.restart, RestartPolicy::OnFailure);
        assert_eq!(g.max_restarts, 5);
        assert_eq!(
            [
                g.restart_backoff_s,
                g.failsafe_grace_s,
                g.failsafe_rate_damping,
                g.max_sample_age_s,
                g.hang_timeout_s,
                g.command_latency_us,
                g.fault_detect_within_s
            ],
            [0.01, 0.02, 4.0, 0.01, 2.0, 0.0, 1.0]
        );
        assert_eq!(g.plant, NodeRtSection::default());
        assert_eq!((g.plant.cpu, g.plant.fifo_priority), (None, None));
        // A partial [graph] keeps the defaults of the keys it leaves out.
        let partial = format!("{text}\n[graph]\nmax_restarts = 7\n[graph.plant]\ncpu = 1\n");
        let p = Scenario::parse(&partial, "x.toml").unwrap().graph;
        assert_eq!(
            (p.max_restarts, p.hang_timeout_s, p.plant.cpu, p.plant.fifo_priority),
            (7, 2.0, Some(1), None)
        );
    }

    /// Required keys stay required beside defaulted ones.
    #[test]
    fn missing_required_key_is_named() {
        let text = embedded_text("paper-helix").unwrap().replace("m_max = 10\n", "");
        let e = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("m_max"), "{e}");
        let bad = format!("{}\n[graph]\nbogus_s = 1.0\n", embedded_text("paper-helix").unwrap());
        let e = Scenario::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("bogus_s"), "{e}");
    }

    #[test]
    fn non_hurwitz_gains_rejected() {
        let text = embedded_text("paper-helix")
            .unwrap()
            .replace("gains = [-6.3, -5.0]", "gains = [6.3, -5.0]");
        let e = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("control.gains") && e.contains("Hurwitz"), "{e}");
    }
}
