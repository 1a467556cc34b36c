//! The machine's own wake-up floor: what `cyclictest` measures, in process.
//!
//! A thread placed exactly as the plant (its CPU, SCHED_FIFO priority,
//! mlockall and `/dev/cpu_dma_latency` hold, applied by [`crate::rt::apply`])
//! sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to the next
//! period boundary, reads the clock at once and records how late it woke.
//! Like `cyclictest` (`-m -p PRIO -a CPU -t 1 -i PERIOD`), a wake-up later
//! than a whole period skips the boundaries it missed instead of firing
//! back to back. Nothing else runs in the loop, so the figures are what the
//! machine (kernel, hypervisor, other load) costs a periodic real-time
//! thread: the plant's tick overrun and the sampler's wake-up lateness
//! cannot be expected below them.
//!
//! Run it while no graph runs: it is meant to measure the machine, not the
//! graph (and at the plant's priority on the plant's CPU it would compete
//! with the plant).

use crate::clock::{now_ns, sleep_until};
use crate::latency::LatencyHist;
use crate::rt::{self, RtRequest};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Longest probe accepted (the histogram itself never grows; this bounds
/// the time a typo can cost).
pub const MAX_PROBE: Duration = Duration::from_secs(3600);

/// What to probe: the plant's placement and period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProbeSpec {
    /// The plant's RT request (CPU, SCHED_FIFO priority, mlockall, hold).
    pub rt: RtRequest,
    /// The plant's tick, ns.
    pub period_ns: u64,
    /// How long to probe.
    pub duration: Duration,
}

/// The wake-up lateness of a bare periodic thread, ns (`summary.json`
/// `machine`, `bench latency --json` `machine`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MachineFloor {
    /// Median wake-up lateness, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Worst, ns.
    pub max_ns: u64,
    /// Wake-ups recorded.
    pub count: u64,
    /// Wake-ups more than one period late (the plant would miss a deadline).
    pub late_periods: u64,
    /// Wake-ups more than half a period late: the machine stopped this
    /// thread long enough that a node busy for the rest of the tick (the
    /// plant integrating its vehicles) would miss its deadline.
    #[serde(default)]
    pub stalls: u64,
    /// The probe's period, ns (the plant's tick).
    pub period_ns: u64,
    /// CPU the probe ran on, if pinning was granted.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority granted, if any (None: SCHED_OTHER).
    pub fifo_priority: Option<u8>,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
/// A probe that could not run.
pub enum ProbeError {
    #[error("machine probe: period must be between 1 us and 1 s, got {0} ns")]
    /// The period is outside 1 us..=1 s.
    Period(u64),
    #[error("machine probe: duration must be between one period and {max:?}, got {got:?}", max = MAX_PROBE)]
    /// The duration is shorter than one period or longer than [`MAX_PROBE`].
    Duration {
        /// The duration asked for.
        got: Duration,
    },
    #[error("machine probe: thread failed: {0}")]
    /// The probe thread could not be started or placed.
    Thread(String),
}

impl ProbeSpec {
    /// Check the period and the duration; the message says which is wrong.
    pub fn validate(&self) -> Result<(), ProbeError> {
        if !(1_000..=1_000_000_000).contains(&self.period_ns) {
            return Err(ProbeError::Period(self.period_ns));
        }
        if self.duration.as_nanos() < u128::from(self.period_ns) || self.duration > MAX_PROBE {
            return Err(ProbeError::Duration { got: self.duration });
        }
        Ok(())
    }
}

/// Probe the machine on a thread of its own (the RT settings stay on that
/// thread; mlockall, process-wide, is undone afterwards if the probe set it).
/// Refused RT settings are warnings, as in the nodes.
pub fn run(spec: &ProbeSpec) -> Result<MachineFloor, ProbeError> {
    spec.validate()?;
    let spec = *spec;
    std::thread::Builder::new()
        .name("machine-probe".into())
        .spawn(move || measure(&spec))
        .map_err(|e| ProbeError::Thread(e.to_string()))?
        .join()
        .map_err(|_| ProbeError::Thread("panicked".into()))
}

fn measure(spec: &ProbeSpec) -> MachineFloor {
    let (applied, _dma_guard) = rt::apply(&spec.rt, "machine probe");
    let period = spec.period_ns;
    let mut hist = LatencyHist::new("machine_wakeup_latency");
    let mut late_periods = 0u64;
    let mut stalls = 0u64;
    let start = now_ns();
    let end = start + spec.duration.as_nanos() as u64;
    // First boundary one period out, as cyclictest starts.
    let mut next = start + period;
    while next <= end {
        sleep_until(next);
        let now = now_ns();
        let late = now.saturating_sub(next);
        hist.record(late.max(1));
        if late > period {
            late_periods += 1;
        }
        if late > period / 2 {
            stalls += 1;
        }
        next += period;
        // Skip the boundaries already past (cyclictest does the same).
        while next <= now {
            next += period;
        }
    }
    if applied.mlockall {
        // SAFETY: munlockall takes no arguments; it only unlocks this process's pages.
        unsafe { libc::munlockall() };
    }
    let p = hist.percentiles();
    MachineFloor {
        p50_ns: p.p50,
        p99_ns: p.p99,
        p999_ns: p.p999,
        max_ns: p.max,
        count: p.count,
        late_periods,
        stalls,
        period_ns: period,
        cpu: applied.cpu,
        fifo_priority: applied.fifo_priority,
    }
}

impl MachineFloor {
    /// One line for people: `machine floor (probe, CPU 0 FIFO 60, 2 ms): p50 .. us ...`.
    pub fn describe(&self) -> String {
        let place = match (self.cpu, self.fifo_priority) {
            (Some(c), Some(p)) => format!("CPU {c} FIFO {p}"),
            (Some(c), None) => format!("CPU {c} SCHED_OTHER"),
            (None, Some(p)) => format!("unpinned FIFO {p}"),
            (None, None) => "unpinned SCHED_OTHER".into(),
        };
        let us = |ns: u64| ns as f64 / 1e3;
        format!(
            "machine floor (clock_nanosleep every {:.1} ms, {place}, {} wake-ups): \
p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us, {} over one period late",
            self.period_ns as f64 / 1e6,
            self.count,
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.max_ns),
            self.late_periods
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(period_ns: u64, duration: Duration) -> ProbeSpec {
        ProbeSpec {
            rt: RtRequest::default(),
            period_ns,
            duration,
        }
    }

    #[test]
    fn probe_counts_wakeups_in_order() {
        let f = run(&spec(1_000_000, Duration::from_millis(200))).unwrap();
        // At most one wake-up per period; at least one (a late one skips periods).
        assert!(f.count >= 1 && f.count <= 200, "{f:?}");
        assert!(
            f.p50_ns <= f.p99_ns && f.p99_ns <= f.p999_ns && f.p999_ns <= f.max_ns,
            "{f:?}"
        );
        assert!(f.late_periods <= f.count);
        assert_eq!(f.period_ns, 1_000_000);
        assert_eq!((f.cpu, f.fifo_priority), (None, None), "nothing was requested");
    }

    #[test]
    fn bad_specs_are_refused() {
        assert_eq!(
            run(&spec(0, Duration::from_secs(1))).unwrap_err(),
            ProbeError::Period(0)
        );
        assert!(matches!(
            run(&spec(2_000_000, Duration::from_micros(10))),
            Err(ProbeError::Duration { .. })
        ));
        assert!(matches!(
            run(&spec(2_000_000, Duration::from_secs(1_000_000))),
            Err(ProbeError::Duration { .. })
        ));
    }
}
