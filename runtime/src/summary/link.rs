//! summary.json `link`: what a two-site run (`selftrig run --link RATE`)
//! sent across its shaped link, from the kernel's veth and token-bucket
//! counters and from the two bridges' own reports.

use crate::integrity::StreamIntegrity;
use crate::latency::Percentiles;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One value per direction of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkDirections {
    /// Vehicle to ground (samples).
    pub to_ground: u64,
    /// Ground to vehicle (commands, schedules).
    pub to_vehicle: u64,
}

/// One forwarded stream, as one bridge saw it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BridgeStream {
    /// Frames put on the link (sending side) or taken off it (receiving side).
    pub frames: u64,
    /// Their bytes (frame header, payload, checksum; Zenoh's and TCP/IP's
    /// own overhead is in the link's `bytes`, not here).
    pub frame_bytes: u64,
    /// Received frames refused by the wire decoder (never published).
    pub decode_errors: u64,
    /// Received frames whose authentication tag did not verify: forged,
    /// tampered with, or of another pairing (never published).
    #[serde(default)]
    pub auth_failures: u64,
    /// Received frames with a valid tag that were not fresh: an
    /// `(epoch, sequence)` already seen (or below the replay window), or a
    /// timestamp out of bounds (never published).
    #[serde(default)]
    pub replays: u64,
    /// Sending side: puts Zenoh refused; receiving side: local publishes
    /// that failed.
    pub send_errors: u64,
    /// Receiving side: sequence checks of the frames that decoded (gaps are
    /// messages lost on the way, Zenoh's congestion drops included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub integrity: Option<StreamIntegrity>,
}

/// What one bridge process reports (`DIR/bridge-<site>.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BridgeReport {
    /// `vehicle` or `ground`.
    pub site: String,
    /// Per stream (`sample`, `command`), over every loop it carries.
    pub streams: BTreeMap<String, BridgeStream>,
    /// Bridge-to-bridge latency of each stream this bridge received, ns:
    /// the receiving bridge's CLOCK_MONOTONIC at receipt minus the sending
    /// bridge's at its put. In `--link` mode both bridges read one clock;
    /// across two machines the sender's stamp is moved into the receiver's
    /// clock by the estimated offset ([`BridgeReport::clock_offset`]), so
    /// the hop is exact up to half the probe's round trip.
    pub network_ns: BTreeMap<String, Percentiles>,
    /// User + system CPU time of the bridge process, s.
    pub cpu_s: f64,
    /// Two machines: the ground bridge's estimate of the clock offset
    /// (ground = vehicle + offset, within half its round trip), applied to
    /// every timestamp that crosses, so each site's latencies are in its
    /// own clock and the network hops are one-way estimates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_offset: Option<crate::link::remote::ClockOffset>,
    /// Two machines: what the end-of-run exchange could not do (files the
    /// ground could not send; a report the vehicle did not receive).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub peer_failures: Vec<String>,
    /// A vehicle: grounds that tried to join after it had paired, refused
    /// (their nonces).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub refused_grounds: Vec<String>,
    /// Control-plane messages (hello, control, offer, clock, files) whose
    /// tag did not verify, ignored.
    #[serde(default)]
    pub control_auth_failures: u64,
}

/// A bridge that failed during a run and was started again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BridgeRestart {
    /// Whose bridge.
    pub site: crate::link::Site,
    /// Run time of the failure, s.
    pub failed_at_s: f64,
    /// Its exit status and last log line.
    pub reason: String,
    /// When the new bridge had found the other site again, s.
    pub restarted_at_s: Option<f64>,
}

/// summary.json `link`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// The shaped rate of each direction, bit/s; `None` when unlimited.
    pub rate_bps: Option<u64>,
    /// The `--link` value.
    pub rate: String,
    /// Bytes on the wire per direction (Ethernet frames counted by the
    /// sending veth end: Zenoh, TCP/IP and Ethernet headers included).
    pub bytes: LinkDirections,
    /// Packets on the wire per direction.
    pub packets: LinkDirections,
    /// Packets dropped on the way, both directions (token bucket and veth).
    pub drops: u64,
    /// Times each direction's token bucket held a packet back (over the rate).
    pub overlimits: LinkDirections,
    /// What the counters span, in words.
    pub counted: String,
    /// The vehicle's and the ground's network namespace.
    pub netns: BTreeMap<String, String>,
    /// Each site's iceoryx2 service prefix (the sites share /dev/shm, so
    /// each has its own: the bridge is the only path between them).
    pub service_prefixes: BTreeMap<String, String>,
    /// Each bridge's report, by site; a bridge that wrote none is missing.
    pub bridges: BTreeMap<String, BridgeReport>,
    /// Process id of each bridge.
    pub bridge_pids: BTreeMap<String, u32>,
    /// Bridges that exited before they were asked to stop, with how.
    pub bridge_failures: Vec<String>,
    /// Bridges that failed during the run and were started again (a
    /// restarted bridge's report covers its last generation only).
    #[serde(default)]
    pub bridge_restarts: Vec<BridgeRestart>,
}

impl LinkSummary {
    /// Frames refused by either bridge's decoder.
    pub fn decode_errors(&self) -> u64 {
        self.bridges
            .values()
            .flat_map(|b| b.streams.values())
            .map(|s| s.decode_errors)
            .sum()
    }

    /// Frames and control messages either bridge refused for their tag.
    pub fn auth_failures(&self) -> u64 {
        self.bridges
            .values()
            .map(|b| b.control_auth_failures + b.streams.values().map(|s| s.auth_failures).sum::<u64>())
            .sum()
    }

    /// Authentic frames either bridge refused as not fresh.
    pub fn replays(&self) -> u64 {
        self.bridges
            .values()
            .flat_map(|b| b.streams.values())
            .map(|s| s.replays)
            .sum()
    }
}
