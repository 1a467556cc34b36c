//! Latency histograms (hdrhistogram, ns): fixed bounds chosen up front so that
//! recording never allocates on the hot path.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Highest trackable value: 10 s. Larger values saturate.
const MAX_NS: u64 = 10_000_000_000;

/// A named histogram of nanosecond latencies.
#[derive(Debug, Clone)]
pub struct LatencyHist {
    /// The tag it is logged under (e.g. `e2e`, `controller_compute`).
    pub name: &'static str,
    hist: Histogram<u64>,
}

/// The percentiles summary.json reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Values recorded.
    pub count: u64,
    /// Median, ns.
    pub p50: u64,
    /// 90th percentile, ns.
    pub p90: u64,
    /// 99th percentile, ns.
    pub p99: u64,
    /// 99.9th percentile, ns.
    pub p999: u64,
    /// Largest value, ns.
    pub max: u64,
    /// Mean, ns.
    pub mean: f64,
}

impl Percentiles {
    /// The summary of any nanosecond histogram.
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            p50: h.value_at_quantile(0.50),
            p90: h.value_at_quantile(0.90),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
            mean: h.mean(),
        }
    }
}

impl LatencyHist {
    /// An empty histogram, 1 ns to 10 s at 3 significant digits (allocated here, once).
    pub fn new(name: &'static str) -> Self {
        let hist = Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid");
        Self { name, hist }
    }

    /// Record one value (clamped into the trackable range).
    pub fn record(&mut self, ns: u64) {
        let _ = self.hist.record(ns.clamp(1, MAX_NS));
    }

    /// Record `later - earlier`, or nothing when a timestamp is missing.
    pub fn record_between(&mut self, earlier_ns: u64, later_ns: u64) {
        if earlier_ns != 0 && later_ns >= earlier_ns {
            self.record(later_ns - earlier_ns);
        }
    }

    /// Add every value of `other` (same bounds): a process-wide histogram
    /// merged from its loops' ones.
    pub fn add(&mut self, other: &LatencyHist) {
        let _ = self.hist.add(&other.hist);
    }

    /// Forget every value (for interval histograms).
    pub fn reset(&mut self) {
        self.hist.reset();
    }

    /// The underlying histogram (for interval logs).
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Its percentiles.
    pub fn percentiles(&self) -> Percentiles {
        Percentiles::of(&self.hist)
    }
}
