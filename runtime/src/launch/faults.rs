//! Fault injection: the `--inject` specs (`kill:controller@5s`, ...), what
//! each fault does, which signs show it was noticed, and the record of each
//! injected fault with its detection.

use super::Restart;
use crate::control::EventKind;
use crate::ipc::Role;
use crate::link::Site;
use crate::summary::ListedEvent;
use serde::{Deserialize, Serialize};
use std::str::FromStr;
use std::time::Duration;

/// A fault to inject: `kill:controller@5s`, `kill:sampler@T`,
/// `stall:controller:50ms@T`, `drop:command@T`, `nan:sample@T`, and with a
/// link `link-down:200ms@T`, `kill:bridge[:vehicle|:ground]@T`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    /// What to inject.
    pub kind: FaultKind,
    /// Wall time since the run's start, s.
    pub at_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
/// What a fault does.
pub enum FaultKind {
    /// SIGKILL a node process.
    Kill {
        /// The node.
        node: Role,
    },
    /// Make the controller's next activation hang for `ms`.
    StallController {
        /// How long, ms.
        ms: u64,
    },
    /// The controller computes its next command but does not send it.
    DropCommand,
    /// The sampler's next sample carries a NaN.
    NanSample,
    /// Take the two-site link down for `ms`, then up (`--link` runs only).
    LinkDown {
        /// How long, ms.
        ms: u64,
    },
    /// SIGKILL a site's bridge process (`--link` runs only); the launcher
    /// restarts it like a sampler.
    KillBridge {
        /// Whose bridge.
        site: Site,
    },
}

impl FaultKind {
    /// The `--inject` form without the time, e.g. `kill:controller`.
    pub fn label(&self) -> String {
        match self {
            FaultKind::Kill { node } => format!("kill:{}", node.name()),
            FaultKind::StallController { ms } => format!("stall:controller:{ms}ms"),
            FaultKind::DropCommand => "drop:command".into(),
            FaultKind::NanSample => "nan:sample".into(),
            FaultKind::LinkDown { ms } => format!("link-down:{ms}ms"),
            FaultKind::KillBridge { site } => format!("kill:bridge:{}", site.name()),
        }
    }

    /// Node events that show this fault was noticed (a kill, and a stall
    /// past `graph.hang_timeout_s`, are noticed by the supervisor instead).
    pub fn detected_by(&self) -> &'static [EventKind] {
        match self {
            FaultKind::Kill { .. } => &[],
            FaultKind::StallController { .. } => &[
                EventKind::StaleSample,
                EventKind::ControllerDeadlineMiss,
                EventKind::ScheduleTimeout,
                EventKind::FailsafeEngaged,
            ],
            FaultKind::DropCommand => &[EventKind::CommandGap, EventKind::FailsafeEngaged],
            FaultKind::NanSample => &[EventKind::NonFiniteSample],
            // The vehicle runs out of commands; the sampler of schedules.
            FaultKind::LinkDown { .. } | FaultKind::KillBridge { .. } => {
                &[EventKind::FailsafeEngaged, EventKind::ScheduleTimeout]
            }
        }
    }

    /// The node the supervisor may restart because of this fault.
    pub(super) fn restarts(&self) -> Option<Role> {
        match self {
            FaultKind::Kill { node } => Some(*node),
            FaultKind::StallController { .. } => Some(Role::Controller),
            // (a bridge is not a graph node: its restarts are the link's, in
            // summary.json `link.bridge_restarts`)
            FaultKind::DropCommand
            | FaultKind::NanSample
            | FaultKind::LinkDown { .. }
            | FaultKind::KillBridge { .. } => None,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("invalid fault `{spec}`: {why} (forms: kill:controller@5s, kill:sampler@5s, stall:controller:50ms@5s, drop:command@5s, nan:sample@5s, link-down:200ms@5s, kill:bridge@5s, kill:bridge:ground@5s)")]
/// An `--inject` spec that does not parse.
pub struct FaultParseError {
    spec: String,
    why: &'static str,
}

/// `5s`, `5`, `50ms` as a duration of at most a day (the longest run a
/// scenario may ask for); otherwise `bad` (not a finite non-negative time)
/// or `too_long`, which name the field.
fn parse_seconds(s: &str, bad: &'static str, too_long: &'static str) -> Result<Duration, &'static str> {
    let v: f64 = s
        .strip_suffix("ms")
        .map(|ms| ms.parse::<f64>().map(|x| x * 1e-3))
        .unwrap_or_else(|| s.trim_end_matches('s').parse())
        .map_err(|_| bad)?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(bad);
    }
    if v > crate::scenario::MAX_DURATION_S {
        return Err(too_long);
    }
    Duration::try_from_secs_f64(v).map_err(|_| bad)
}

impl FromStr for Fault {
    type Err = FaultParseError;
    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |why| FaultParseError {
            spec: spec.to_string(),
            why,
        };
        let (what, at) = spec.rsplit_once('@').ok_or_else(|| err("missing @TIME"))?;
        let at_s = parse_seconds(
            at,
            "bad time after @ (a finite number of seconds >= 0: 5s, 5, 500ms)",
            "time after @ beyond 86400 s (a day, the longest run)",
        )
        .map_err(err)?
        .as_secs_f64();
        let parts: Vec<&str> = what.split(':').collect();
        let kind = match parts.as_slice() {
            ["kill", "controller"] => FaultKind::Kill { node: Role::Controller },
            ["kill", "sampler"] => FaultKind::Kill { node: Role::Sampler },
            ["kill", "plant"] => FaultKind::Kill { node: Role::Plant },
            // The vehicle's bridge unless the ground's is named.
            ["kill", "bridge"] | ["kill", "bridge", "vehicle"] => FaultKind::KillBridge { site: Site::Vehicle },
            ["kill", "bridge", "ground"] => FaultKind::KillBridge { site: Site::Ground },
            ["stall", "controller", d] => {
                let stall = parse_seconds(
                    d,
                    "bad stall duration (a finite number >= 0: 50ms, 2s)",
                    "stall duration beyond 86400 s (a day, the longest run)",
                )
                .map_err(err)?;
                // At most a day (8.64e7 ms): the cast cannot saturate.
                let ms = (stall.as_secs_f64() * 1e3).round() as u64;
                FaultKind::StallController { ms }
            }
            ["drop", "command"] => FaultKind::DropCommand,
            ["nan", "sample"] => FaultKind::NanSample,
            ["link-down", d] => {
                let down = parse_seconds(
                    d,
                    "bad link-down duration (a finite number >= 0: 200ms, 1s)",
                    "link-down duration beyond 86400 s (a day, the longest run)",
                )
                .map_err(err)?;
                FaultKind::LinkDown {
                    ms: (down.as_secs_f64() * 1e3).round() as u64,
                }
            }
            _ => return Err(err("unknown fault")),
        };
        Ok(Fault { kind, at_s })
    }
}

/// A fault as it happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InjectedFault {
    /// What was injected.
    #[serde(rename = "what")]
    pub kind: FaultKind,
    /// Its label (`kill:controller`).
    pub fault: String,
    /// When it was asked for, s.
    pub planned_at_s: f64,
    /// When it was injected, s.
    pub injected_at_s: f64,
    /// When a sign of it was seen, s; `None`: undetected.
    pub detected_at_s: Option<f64>,
    /// The sign: an event kind, or `supervisor: <why>` for a restart.
    pub detected_by: Option<String>,
}

/// Mark each injected fault detected by the first unused matching sign
/// within `graph.fault_detect_within_s` of its injection: a node event of
/// the kinds it causes, or the supervisor's restart of the node it hits
/// (a kill's exit, a stall's hang). One sign detects one fault.
/// Returns how many were not detected.
pub(super) fn attach_faults(
    within: f64,
    events: &[ListedEvent],
    restart_log: &[Restart],
    faults: &mut [InjectedFault],
) -> usize {
    let mut event_used = vec![false; events.len()];
    let mut restart_used = vec![false; restart_log.len()];
    for f in faults.iter_mut() {
        let window = |at: f64| at >= f.injected_at_s && at <= f.injected_at_s + within;
        let by_restart = f.kind.restarts().and_then(|node| {
            restart_log
                .iter()
                .enumerate()
                .find(|(i, r)| !restart_used[*i] && r.node == node && window(r.failed_at_s))
                .map(|(i, r)| (i, r.failed_at_s, format!("supervisor: {}", r.reason)))
        });
        let by_event = events
            .iter()
            .enumerate()
            .find(|(i, e)| !event_used[*i] && window(e.at_s) && f.kind.detected_by().contains(&e.kind))
            .map(|(i, e)| (i, e.at_s, e.kind));
        // The earlier sign wins.
        match (by_restart, by_event) {
            (Some((i, at, by)), e) if e.is_none_or(|(_, eat, _)| at <= eat) => {
                restart_used[i] = true;
                f.detected_at_s = Some(at);
                f.detected_by = Some(by);
            }
            (_, Some((i, at, k))) => {
                event_used[i] = true;
                f.detected_at_s = Some(at);
                // The event kind as summary.json spells it.
                f.detected_by = serde_json::to_value(k)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string));
            }
            _ => {}
        }
    }
    faults.iter().filter(|f| f.detected_at_s.is_none()).count()
}
