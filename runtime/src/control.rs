//! The control plane between the launcher and its nodes (not the control
//! loop, which runs over iceoryx2): one line of text per message, launcher to
//! node on the node's stdin, node to launcher on its stdout. This module is
//! the only place that formats or parses those lines.
//!
//! ```
//! use selftrig_runtime::control::{FromNode, Heartbeat, PlantHealth, ToNode, Totals};
//!
//! let start = ToNode::Start { t0_ns: 123, epoch: 2 };
//! assert_eq!(ToNode::parse(&start.to_string()), Ok(start));
//!
//! let hb = FromNode::Heartbeat(Heartbeat {
//!     progress: 40,
//!     totals: Totals { sample: 0, command: 7, schedule: 7, bytes: 700, activations: 7 },
//!     plant: Some(PlantHealth { max_pos_err_m: 0.01, max_att_err_rad: 0.002, failsafe: false,
//!                               commands_lost_or_corrupt: 0, commands_late: 1 }),
//! });
//! assert_eq!(FromNode::parse(&hb.to_string()), Ok(hb));
//! assert!(FromNode::parse("HB nonsense").is_err());
//! ```

use serde::{Deserialize, Serialize};
use std::fmt;

/// Launcher to node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToNode {
    /// Real time starts at `t0_ns` (CLOCK_MONOTONIC); `epoch` is the node's
    /// generation (bumped at each restart).
    Start {
        /// CLOCK_MONOTONIC start of tick 0, ns.
        t0_ns: u64,
        /// The node's generation, stamped into every message it publishes.
        epoch: u32,
    },
    /// Fault injection: the controller's next activation hangs for `ms`.
    Stall {
        /// How long the activation hangs, ms.
        ms: u64,
    },
    /// Fault injection: the controller computes its next command but does not send it.
    DropCommand,
    /// Fault injection: the sampler's next sample carries a NaN.
    NanSample,
    /// Stop now (as a closed stdin does).
    Stop,
    /// To a two-machine ground bridge: the site's controller is ready, so
    /// ask the vehicle for samples now.
    GraphReady,
}

/// Node to launcher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FromNode {
    /// Every port connected: the node waits for `START`.
    Ready,
    /// Results written; the node exits.
    Done,
    /// Writing results, still alive (a node of many loops writes many
    /// files; the hang watchdog must not take that for a hang).
    Writing,
    /// The plant reached `tick` (drives progress bars).
    Progress {
        /// The plant's current tick.
        tick: u64,
    },
    /// The node's main loop is turning (every 250 ms).
    Heartbeat(Heartbeat),
    /// End-to-end latency of the last interval (plant's command receiver).
    Latency(IntervalLatency),
    /// From a two-machine ground bridge: the vehicle starts at `t0_ns`,
    /// already in this machine's clock.
    PeerStarted {
        /// CLOCK_MONOTONIC of this machine, ns.
        t0_ns: u64,
    },
    /// From a two-machine ground bridge: the vehicle's run is over.
    PeerEnded,
}

/// A node's periodic sign of life, with its running totals so that a
/// generation killed mid-run still counts in the run's figures.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Heartbeat {
    /// Plant: current tick; sampler: next scheduled tick; controller: activations.
    pub progress: u64,
    /// The generation's running totals since its start.
    pub totals: Totals,
    /// Present in the plant's heartbeats only.
    pub plant: Option<PlantHealth>,
}

/// Cumulative counts of one node generation, since its start: messages it
/// published on each counted stream, their bytes, and activations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Totals {
    /// Samples published.
    pub sample: u64,
    /// Commands published.
    pub command: u64,
    /// Schedules published.
    pub schedule: u64,
    /// Payload bytes of the three.
    pub bytes: u64,
    /// Controller activations (0 for other nodes).
    pub activations: u64,
}

impl std::ops::AddAssign for Totals {
    fn add_assign(&mut self, o: Self) {
        self.sample += o.sample;
        self.command += o.command;
        self.schedule += o.schedule;
        self.bytes += o.bytes;
        self.activations += o.activations;
    }
}

/// What the plant's heartbeat adds: the worst tracking since the last one and
/// the health of the command stream.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantHealth {
    /// Worst position error since the previous heartbeat, m.
    pub max_pos_err_m: f64,
    /// Worst attitude error since the previous heartbeat, rad.
    pub max_att_err_rad: f64,
    /// The actuators run the failsafe now.
    pub failsafe: bool,
    /// Commands lost or corrupt so far (gaps, duplicates, non-finite).
    pub commands_lost_or_corrupt: u64,
    /// Commands that arrived after their whole horizon so far.
    pub commands_late: u64,
}

/// `LAT`: count and percentiles (ns) of one interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IntervalLatency {
    /// Commands that arrived in the interval.
    pub count: u64,
    /// Median end-to-end latency, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// Maximum, ns.
    pub max_ns: u64,
}

/// A line that is not a control message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed control line `{line}`: {why}")]
pub struct ParseError {
    /// The line as received.
    pub line: String,
    /// What is wrong with it.
    pub why: &'static str,
}

impl fmt::Display for ToNode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ToNode::Start { t0_ns, epoch } => write!(f, "START {t0_ns} {epoch}"),
            ToNode::Stall { ms } => write!(f, "STALL {ms}"),
            ToNode::DropCommand => write!(f, "DROP command"),
            ToNode::NanSample => write!(f, "NAN sample"),
            ToNode::Stop => write!(f, "STOP"),
            ToNode::GraphReady => write!(f, "GRAPH-READY"),
        }
    }
}

impl fmt::Display for FromNode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FromNode::Ready => write!(f, "READY"),
            FromNode::Done => write!(f, "DONE"),
            FromNode::Writing => write!(f, "WRITING"),
            FromNode::Progress { tick } => write!(f, "PROGRESS {tick}"),
            FromNode::Heartbeat(h) => {
                let Totals {
                    sample,
                    command,
                    schedule,
                    bytes,
                    activations,
                } = h.totals;
                write!(
                    f,
                    "HB {} {sample} {command} {schedule} {bytes} {activations}",
                    h.progress
                )?;
                if let Some(p) = &h.plant {
                    // {:e} round-trips every f64 exactly.
                    write!(
                        f,
                        " {:e} {:e} {} {} {}",
                        p.max_pos_err_m,
                        p.max_att_err_rad,
                        u8::from(p.failsafe),
                        p.commands_lost_or_corrupt,
                        p.commands_late
                    )?;
                }
                Ok(())
            }
            FromNode::Latency(l) => write!(f, "LAT {} {} {} {}", l.count, l.p50_ns, l.p99_ns, l.max_ns),
            FromNode::PeerStarted { t0_ns } => write!(f, "PEER-START {t0_ns}"),
            FromNode::PeerEnded => write!(f, "PEER-END"),
        }
    }
}

/// The words of a line after its keyword, parsed one by one.
struct Words<'a> {
    line: &'a str,
    words: std::str::SplitWhitespace<'a>,
}

impl<'a> Words<'a> {
    fn new(line: &'a str) -> (Option<&'a str>, Self) {
        let mut words = line.split_whitespace();
        (words.next(), Self { line, words })
    }

    fn err(&self, why: &'static str) -> ParseError {
        ParseError {
            line: self.line.to_string(),
            why,
        }
    }

    fn next<T: std::str::FromStr>(&mut self, what: &'static str) -> Result<T, ParseError> {
        let w = self.words.next().ok_or_else(|| self.err(what))?;
        w.parse().map_err(|_| self.err(what))
    }

    fn has_more(&mut self) -> bool {
        self.words.clone().next().is_some()
    }

    fn end(mut self) -> Result<(), ParseError> {
        if self.words.next().is_some() {
            Err(self.err("trailing words"))
        } else {
            Ok(())
        }
    }
}

impl ToNode {
    /// Parse one line the node read from stdin.
    pub fn parse(line: &str) -> Result<Self, ParseError> {
        let (keyword, mut w) = Words::new(line);
        let msg = match keyword {
            Some("START") => ToNode::Start {
                t0_ns: w.next("START needs t0_ns")?,
                epoch: w.next("START needs an epoch")?,
            },
            Some("STALL") => ToNode::Stall {
                ms: w.next("STALL needs milliseconds")?,
            },
            Some("DROP") if w.next::<String>("DROP names a stream")? == "command" => ToNode::DropCommand,
            Some("NAN") if w.next::<String>("NAN names a stream")? == "sample" => ToNode::NanSample,
            Some("STOP") => ToNode::Stop,
            Some("GRAPH-READY") => ToNode::GraphReady,
            _ => return Err(w.err("unknown message")),
        };
        w.end()?;
        Ok(msg)
    }
}

impl FromNode {
    /// Parse one line the launcher read from a node's stdout.
    pub fn parse(line: &str) -> Result<Self, ParseError> {
        let (keyword, mut w) = Words::new(line);
        let msg = match keyword {
            Some("READY") => FromNode::Ready,
            Some("DONE") => FromNode::Done,
            Some("WRITING") => FromNode::Writing,
            Some("PROGRESS") => FromNode::Progress {
                tick: w.next("PROGRESS needs a tick")?,
            },
            Some("HB") => {
                let progress = w.next("HB needs progress")?;
                let totals = Totals {
                    sample: w.next("HB needs samples")?,
                    command: w.next("HB needs commands")?,
                    schedule: w.next("HB needs schedules")?,
                    bytes: w.next("HB needs bytes")?,
                    activations: w.next("HB needs activations")?,
                };
                let plant = if w.has_more() {
                    Some(PlantHealth {
                        max_pos_err_m: w.next("HB needs the position error")?,
                        max_att_err_rad: w.next("HB needs the attitude error")?,
                        failsafe: w.next::<u8>("HB needs the failsafe flag")? != 0,
                        commands_lost_or_corrupt: w.next("HB needs lost commands")?,
                        commands_late: w.next("HB needs late commands")?,
                    })
                } else {
                    None
                };
                FromNode::Heartbeat(Heartbeat {
                    progress,
                    totals,
                    plant,
                })
            }
            Some("LAT") => FromNode::Latency(IntervalLatency {
                count: w.next("LAT needs a count")?,
                p50_ns: w.next("LAT needs p50")?,
                p99_ns: w.next("LAT needs p99")?,
                max_ns: w.next("LAT needs max")?,
            }),
            Some("PEER-START") => FromNode::PeerStarted {
                t0_ns: w.next("PEER-START needs t0_ns")?,
            },
            Some("PEER-END") => FromNode::PeerEnded,
            _ => return Err(w.err("unknown message")),
        };
        w.end()?;
        Ok(msg)
    }
}

/// Write one control line to a child's stdin, flushed at once (the
/// launcher's side of [`say`]).
pub fn write_line(stdin: &mut impl std::io::Write, line: &impl fmt::Display) -> std::io::Result<()> {
    writeln!(stdin, "{line}")?;
    stdin.flush()
}

/// Print one control line to stdout, flushed at once (the launcher reads it
/// live). A closed stdout (launcher gone) is not an error here: the stop
/// flag ends the node.
pub fn say(msg: &impl fmt::Display) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{msg}");
    let _ = out.flush();
}

/// Something a node noticed on its fault paths, recorded in its report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// The plant's actuators switched to the failsafe.
    FailsafeEngaged,
    /// A valid command ended a failsafe span.
    FailsafeReleased,
    /// Commands missing in the sequence the plant received.
    CommandGap,
    /// A command carried NaN or infinity, or an invalid horizon.
    NonFiniteCommand,
    /// A command arrived after its whole horizon.
    StaleCommand,
    /// A command already seen (or older).
    DuplicateCommand,
    /// A sample already seen (or older).
    DuplicateSample,
    /// A sample carried NaN or infinity.
    NonFiniteSample,
    /// A sample too old when the controller saw it.
    StaleSample,
    /// The INDI law refused a sample (near-singular attitude).
    ControlRefused,
    /// The sampler got no schedule in time and read again.
    ScheduleTimeout,
    /// The command answering a sample was published after its tick ended.
    ControllerDeadlineMiss,
    /// Fault injection served: a NaN sample was sent.
    InjectedNanSample,
    /// Fault injection served: a command was computed but not sent.
    InjectedCommandDrop,
    /// Fault injection served: an activation hung.
    InjectedStall,
}

/// One event, with its wall time since the run's start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NodeEvent {
    /// Wall time since the run's start, s.
    pub at_s: f64,
    /// What was noticed.
    pub kind: EventKind,
}

/// A child's control lines as they arrive, read on a helper thread; `None`
/// once its stdout closed (every line it printed has been read).
pub(crate) fn line_channel(stdout: std::process::ChildStdout) -> std::sync::mpsc::Receiver<Option<String>> {
    use std::io::BufRead;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(Some(line)).is_err() {
                return;
            }
        }
        let _ = tx.send(None);
    });
    rx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_message_round_trips() {
        for m in [
            ToNode::Start { t0_ns: 1, epoch: 0 },
            ToNode::Start {
                t0_ns: u64::MAX,
                epoch: u32::MAX,
            },
            ToNode::Stall { ms: 50 },
            ToNode::DropCommand,
            ToNode::NanSample,
            ToNode::Stop,
            ToNode::GraphReady,
        ] {
            assert_eq!(ToNode::parse(&m.to_string()), Ok(m), "{m}");
        }
        let plant = PlantHealth {
            max_pos_err_m: 1.0 / 3.0,
            max_att_err_rad: 1e-300,
            failsafe: true,
            commands_lost_or_corrupt: 4,
            commands_late: 5,
        };
        for m in [
            FromNode::Ready,
            FromNode::Done,
            FromNode::Writing,
            FromNode::Progress { tick: 9 },
            FromNode::Heartbeat(Heartbeat::default()),
            FromNode::Heartbeat(Heartbeat {
                progress: 3,
                totals: Totals {
                    sample: 1,
                    command: 2,
                    schedule: 3,
                    bytes: 4,
                    activations: 5,
                },
                plant: Some(plant),
            }),
            FromNode::Latency(IntervalLatency {
                count: 1,
                p50_ns: 2,
                p99_ns: 3,
                max_ns: 4,
            }),
            FromNode::PeerStarted { t0_ns: 7 },
            FromNode::PeerEnded,
        ] {
            assert_eq!(FromNode::parse(&m.to_string()), Ok(m), "{m}");
        }
    }

    #[test]
    fn malformed_lines_are_refused() {
        for line in [
            "",
            "START",
            "START 1",
            "START x 1",
            "START 1 2 3",
            "STALL -1",
            "DROP sample",
            "NAN command",
            "HELLO",
        ] {
            assert!(ToNode::parse(line).is_err(), "`{line}` parsed");
        }
        for line in [
            "",
            "PROGRESS",
            "PROGRESS x",
            "HB",
            "HB 1 2 3",
            "HB 1 2 3 4 5 6 0.1",
            "HB 1 2 3 4 5 6 0.1 0.2 0 1 2 extra",
            "LAT 1 2 3",
            "READY now",
        ] {
            assert!(FromNode::parse(line).is_err(), "`{line}` parsed");
        }
        let e = FromNode::parse("LAT 1 2 x 4").unwrap_err();
        assert_eq!(e.why, "LAT needs p99");
    }
}
