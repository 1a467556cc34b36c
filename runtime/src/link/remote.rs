//! The two-machine handshake's contract (`selftrig run --site`): the Zenoh
//! keys the two bridges meet on, the control messages they exchange, the
//! clock-offset estimate that keeps every crossing timestamp in the
//! receiving machine's clock, and the files the ground sends back.
//!
//! | step | who | key | what |
//! |---|---|---|---|
//! | 1 | ground asks with a 16 B challenge, vehicle answers | [`OFFER_KEY`] | the [`Offer`](super::Offer): run id, vehicle nonce, scenario, policy; sealed with the link key over the challenge |
//! | 2 | ground asks with a challenge, vehicle answers, [`CLOCK_PROBES`] times | `selftrig/<run>/clock` | the vehicle's CLOCK_MONOTONIC, sealed with the link key over the challenge |
//! | 3 | ground puts, until answered | `selftrig/<run>/hello` | [`Hello`]: the ground is ready (its controller and sample subscriber are), sealed with the link key |
//! | 4 | vehicle puts | `selftrig/<run>/control` | [`Control::Paired`] (session key) to the first ground, [`Control::Refused`] (link key) to any other; [`Control::Ask`] while it waits |
//! | 5 | both | `selftrig/<run>/{sample,command}` | the graph's streams, authenticated frames ([`super::wire`]) |
//! | 6 | vehicle puts | `selftrig/<run>/control` | [`Control::Start`] with the vehicle's t0, later [`Control::End`] (session key) |
//! | 7 | ground asks with a payload, vehicle stores and answers | `selftrig/<run>/file/<name>` | each of [`ground_files`] (every loop's, then [`GROUND_FILES`]), sealed with the session key |
//!
//! Both sites on one machine (`--link`) run steps 3 to 5 only. A sealed
//! message is `tag (8 B) ‖ body`, the tag HMAC-SHA-256 over `purpose ‖ 0x00
//! ‖ body` ([`super::auth::LinkKey::seal`]); bodies are JSON. Matching
//! status (that some subscriber exists) decides nothing: a passive
//! subscriber to `selftrig/**` changes nothing in a run.
//!
//! Pure: the Zenoh side is in the bridge.
//!
//! ```
//! use selftrig_runtime::link::remote::ClockOffset;
//!
//! // The ground asked at 1_000 and got the answer at 1_400 (its clock);
//! // the vehicle read 50_200 on its own clock in between.
//! let c = ClockOffset::estimate([(1_000, 50_200, 1_400)]).unwrap();
//! assert_eq!(c.offset_ns, 1_200 - 50_200);
//! assert_eq!(c.to_local(50_200), 1_200);
//! assert_eq!(c.to_remote(c.to_local(77_000)), 77_000);
//! ```

use serde::{Deserialize, Serialize};

/// Version of this handshake; a bridge refuses an offer of another.
pub const PROTOCOL: u32 = 2;

/// Where the vehicle's bridge offers its run (one vehicle per Zenoh network).
pub const OFFER_KEY: &str = "selftrig/offer";

/// Clock probes the ground's bridge takes; the one with the shortest round
/// trip gives the offset.
pub const CLOCK_PROBES: u32 = 32;

/// The files of the ground's run directory its bridge sends to the
/// vehicle's at the end (the controller's records and the ground bridge's
/// own report), the controller's report last: the vehicle's bridge waits
/// for it, then ends.
pub const GROUND_FILES: [&str; 5] = [
    "samples.csv",
    "controller.hlog",
    "controller.log",
    "bridge-ground.json",
    "controller.json",
];

/// What the controller writes in each loop's directory of a graph of
/// several loops, sent as `loop<i>-<file>` before [`GROUND_FILES`].
pub const GROUND_LOOP_FILES: [&str; 3] = ["samples.csv", "controller.hlog", "controller.json"];

/// The names the ground's files cross under, in sending order (each loop's
/// first, the controller's merged report last).
pub fn ground_files(loops: &crate::loops::LoopSpec) -> Vec<String> {
    let per_loop = (!loops.is_single())
        .then(|| (0..loops.count()).flat_map(|i| GROUND_LOOP_FILES.map(|f| format!("loop{i}-{f}"))))
        .into_iter()
        .flatten();
    per_loop.chain(GROUND_FILES.map(String::from)).collect()
}

/// Where a ground's file of name `name` lives in a run directory: one of
/// [`GROUND_FILES`] at its top, `loop<i>-<file>` in `loop<i>/` for a loop
/// the run has; `None` for any other name (never a path of the sender's
/// choosing).
pub fn ground_file_path(
    dir: &std::path::Path,
    loops: &crate::loops::LoopSpec,
    name: &str,
) -> Option<std::path::PathBuf> {
    if GROUND_FILES.contains(&name) {
        return Some(dir.join(name));
    }
    let (lane, file) = name.strip_prefix("loop")?.split_once('-')?;
    let i: usize = lane.parse().ok()?;
    let canonical = format!("loop{i}-{file}") == name;
    (canonical && !loops.is_single() && i < loops.count() && GROUND_LOOP_FILES.contains(&file))
        .then(|| loops.dir(dir, i).join(file))
}

/// The Zenoh key of one of a run's control-plane channels.
pub fn key(run_id: &str, what: &str) -> String {
    format!("{}/{run_id}/{what}", crate::ipc::SERVICE_ROOT)
}

/// What the vehicle's bridge tells the ground's during the run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Control {
    /// The vehicle waits for a ground: a ready ground says [`Hello`] again
    /// (a restarted vehicle bridge learns that its ground is there).
    /// Sealed with the link key.
    Ask,
    /// The vehicle paired with the ground of this nonce (hex). Sealed with
    /// the session key: proof that the vehicle holds the link key.
    Paired {
        /// The ground's nonce.
        ground: String,
    },
    /// The vehicle is paired with another ground and refused this one.
    /// Sealed with the link key.
    Refused {
        /// The refused ground's nonce.
        ground: String,
    },
    /// The vehicle's nodes start at `t0_ns` (the vehicle's clock).
    Start {
        /// CLOCK_MONOTONIC of the vehicle, ns.
        t0_ns: u64,
    },
    /// The vehicle's run is over: stop the controller and send its files.
    End,
}

impl Control {
    /// Whether it must be sealed with the session key (what only the
    /// paired vehicle may say); the others are sealed with the link key.
    pub fn needs_session(&self) -> bool {
        matches!(self, Control::Paired { .. } | Control::Start { .. } | Control::End)
    }
}

/// The ground's "ready": its controller and its sample subscriber are up.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    /// The run it joins.
    pub run_id: String,
    /// The ground's nonce (hex), fixed for the run.
    pub ground: String,
}

/// Seal purposes (domain separation: a message sealed for one purpose
/// never opens as another).
pub mod purpose {
    /// The offer, over the ground's challenge (`offer <hex challenge>`).
    pub const OFFER: &str = "offer";
    /// A clock answer, over the probe's challenge.
    pub const CLOCK: &str = "clock";
    /// The ground's hello.
    pub const HELLO: &str = "hello";
    /// A control message of the vehicle.
    pub const CONTROL: &str = "control";
    /// A file of the ground (`file <name>`).
    pub const FILE: &str = "file";
}

/// The offset between the two machines' CLOCK_MONOTONIC, from probes:
/// `local = remote + offset_ns`, within `rtt_ns / 2` (the probe's round
/// trip: the answer was read somewhere inside it). Clocks also drift apart
/// by their frequency error (a few ppm: tens of us over a minute).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClockOffset {
    /// local minus remote, ns.
    pub offset_ns: i64,
    /// Round trip of the probe it came from, ns (the error bound is half).
    pub rtt_ns: u64,
    /// Probes taken.
    pub probes: u32,
}

impl ClockOffset {
    /// Both ends read one clock (both sites on one machine).
    pub const SAME_CLOCK: ClockOffset = ClockOffset {
        offset_ns: 0,
        rtt_ns: 0,
        probes: 0,
    };

    /// From probes `(asked, remote_read, answered)`, local clock for the
    /// first and last: the shortest round trip wins (the least queueing,
    /// so the tightest bound). `None` without a valid probe.
    pub fn estimate(probes: impl IntoIterator<Item = (u64, u64, u64)>) -> Option<ClockOffset> {
        let mut best: Option<ClockOffset> = None;
        let mut n = 0;
        for (asked, remote, answered) in probes {
            n += 1;
            let Some(rtt) = answered.checked_sub(asked) else {
                continue;
            };
            let mid = i128::from(asked) + i128::from(rtt / 2);
            let Ok(offset_ns) = i64::try_from(mid - i128::from(remote)) else {
                continue;
            };
            if best.is_none_or(|b| rtt < b.rtt_ns) {
                best = Some(ClockOffset {
                    offset_ns,
                    rtt_ns: rtt,
                    probes: 0,
                });
            }
        }
        best.map(|b| ClockOffset { probes: n, ..b })
    }

    /// A remote timestamp in the local clock; 0 (not stamped) stays 0.
    pub fn to_local(&self, remote_ns: u64) -> u64 {
        shift(remote_ns, self.offset_ns)
    }

    /// A local timestamp in the remote clock; 0 stays 0.
    pub fn to_remote(&self, local_ns: u64) -> u64 {
        shift(local_ns, self.offset_ns.wrapping_neg())
    }
}

fn shift(t: u64, by: i64) -> u64 {
    if t == 0 {
        0
    } else {
        t.wrapping_add_signed(by)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loops::LoopSpec;
    use std::path::Path;

    #[test]
    fn a_ground_file_goes_only_where_the_run_keeps_it() {
        let (one, three) = (LoopSpec::default(), LoopSpec::new(3, None).unwrap());
        let d = Path::new("/run");
        assert_eq!(ground_files(&one), GROUND_FILES.map(String::from).to_vec());
        let names = ground_files(&three);
        assert_eq!(names.len(), 3 * GROUND_LOOP_FILES.len() + GROUND_FILES.len());
        assert_eq!(
            names.last().map(String::as_str),
            Some("controller.json"),
            "the report last"
        );
        for n in &names {
            assert!(ground_file_path(d, &three, n).is_some(), "{n}");
        }
        assert_eq!(
            ground_file_path(d, &three, "loop2-controller.json"),
            Some(d.join("loop2").join("controller.json"))
        );
        for bad in [
            "loop3-controller.json",
            "loop02-controller.json",
            "loop1-plant.json",
            "loop1-../../etc/passwd",
            "loop-controller.json",
            "../controller.json",
            "summary.json",
        ] {
            assert_eq!(ground_file_path(d, &three, bad), None, "{bad}");
        }
        assert_eq!(
            ground_file_path(d, &one, "loop0-controller.json"),
            None,
            "one loop has no loop dirs"
        );
    }

    #[test]
    fn the_shortest_round_trip_gives_the_offset() {
        // Remote clock = local - 5_000_000. Probe 1 queues 300 us on the
        // way out (its midpoint is off by 150 us); probe 2 is symmetric.
        let off = 5_000_000u64;
        let probes = [
            (10_000_000, 10_000_000 + 300_000 + 50_000 - off, 10_000_000 + 400_000),
            (20_000_000, 20_000_000 + 40_000 - off, 20_000_000 + 80_000),
        ];
        let c = ClockOffset::estimate(probes).unwrap();
        assert_eq!(c.rtt_ns, 80_000);
        assert_eq!(c.offset_ns, off as i64);
        assert_eq!(c.probes, 2);
        // The asymmetric probe alone is off by at most half its round trip.
        let c1 = ClockOffset::estimate([probes[0]]).unwrap();
        assert!((c1.offset_ns - off as i64).unsigned_abs() <= c1.rtt_ns / 2, "{c1:?}");
        assert_ne!(c1.offset_ns, off as i64);
    }

    #[test]
    fn translation_round_trips_and_keeps_unstamped_zero() {
        for offset_ns in [-7_000_000_123, 0, 42, 9_000_000_000_000] {
            let c = ClockOffset {
                offset_ns,
                rtt_ns: 1,
                probes: 1,
            };
            for t in [1u64, 123_456_789, u64::MAX / 2] {
                assert_eq!(c.to_remote(c.to_local(t)), t);
            }
            assert_eq!(c.to_local(0), 0);
            assert_eq!(c.to_remote(0), 0);
        }
    }

    #[test]
    fn no_valid_probe_no_estimate() {
        assert_eq!(ClockOffset::estimate([]), None);
        // An answer before the question (a clock that went back) is no probe.
        assert_eq!(ClockOffset::estimate([(10, 5, 9)]), None);
    }

    #[test]
    fn control_messages_round_trip() {
        for c in [
            Control::Start { t0_ns: 123 },
            Control::End,
            Control::Ask,
            Control::Paired { ground: "ab".into() },
        ] {
            let j = serde_json::to_string(&c).unwrap();
            assert_eq!(serde_json::from_str::<Control>(&j).unwrap(), c);
        }
    }
}
