//! What a peer reports when it is done: its histograms (V2-serialized,
//! hex, on one `RESULT` line) and counters, and the histogram helpers shared
//! with `selftrig bench latency`.

use super::{PingPongError, Side};
use crate::latency::Percentiles;
use crate::rt::RtApplied;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Highest trackable value, as in `latency::LatencyHist`: 10 s.
const MAX_NS: u64 = 10_000_000_000;

/// A latency histogram with the same bounds as the graph's.
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid")
}

pub(super) fn record(h: &mut Histogram<u64>, earlier: u64, later: u64) {
    if earlier != 0 && later >= earlier {
        let _ = h.record((later - earlier).clamp(1, MAX_NS));
    }
}

/// The graph's percentile summary of a histogram.
pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
    Percentiles::of(h)
}

fn encode(h: &Histogram<u64>) -> String {
    let mut buf = Vec::new();
    hdrhistogram::serialization::Serializer::serialize(
        &mut hdrhistogram::serialization::V2Serializer::new(),
        h,
        &mut buf,
    )
    .expect("serializing into memory");
    buf.iter().map(|b| format!("{b:02x}")).collect()
}

fn decode(hex: &str) -> Result<Histogram<u64>, PingPongError> {
    let bad = |e: String| PingPongError::Spec(format!("histogram from peer: {e}"));
    if hex.len() % 2 != 0 {
        return Err(bad("odd hex length".into()));
    }
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16))
        .collect::<Result<_, _>>()
        .map_err(|e| bad(e.to_string()))?;
    hdrhistogram::serialization::Deserializer::new()
        .deserialize(&mut &bytes[..])
        .map_err(|e| bad(format!("{e:?}")))
}

/// Histograms a peer reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum Hist {
    /// pong: Sample one-way.
    Forward,
    /// ping: Schedule one-way.
    Back,
    /// ping: send stamp to the Schedule's arrival.
    Rtt,
    /// ping, paced: wake-up to reading the registers, past the deadline.
    Lateness,
    /// plant: Command one-way.
    Command,
    /// plant, ticking: tick end past its deadline.
    TickOverrun,
}

/// What one peer reports on its stdout when it is done.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct PeerReport {
    side: Side,
    pub(super) pid: u32,
    pub(super) rt: RtApplied,
    /// V2-serialized histograms, hex.
    hists: BTreeMap<Hist, String>,
    pub(super) round_trips: u64,
    pub(super) lost: u64,
    /// Messages that were not the awaited one (stale answers).
    pub(super) stale: u64,
}

impl PeerReport {
    pub(super) fn new(side: Side, rt: RtApplied, hists: &[(Hist, &Histogram<u64>)]) -> Self {
        Self {
            side,
            pid: std::process::id(),
            rt,
            hists: hists.iter().map(|(k, h)| (*k, encode(h))).collect(),
            round_trips: 0,
            lost: 0,
            stale: 0,
        }
    }

    pub(super) fn hist(&self, k: Hist) -> Result<Histogram<u64>, PingPongError> {
        match self.hists.get(&k) {
            Some(hex) => decode(hex),
            None => Ok(new_histogram()),
        }
    }
}

pub(super) fn report_of(side: Side, json: &str) -> Result<PeerReport, PingPongError> {
    serde_json::from_str(json).map_err(|e| PingPongError::Spec(format!("{} report: {e}", side.name())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_round_trips_through_hex() {
        let mut h = new_histogram();
        for v in [1u64, 500, 20_000, 3_000_000] {
            h.record(v).unwrap();
        }
        let back = decode(&encode(&h)).unwrap();
        assert_eq!(back.len(), 4);
        assert_eq!(percentiles(&back), percentiles(&h));
    }
}
