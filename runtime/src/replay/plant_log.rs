//! What only the plant knows, kept in a preallocated log during the run and
//! written once at its end as one more iceoryx2 record file
//! (`record/plant.iox2`): when each command arrived, what the plant did with
//! it, and when the failsafe engaged and released.

use super::direct::MIN_BLOCK;
use super::files::{bytes_of, types_of, RecordWriter};
use super::{PlantEvent, RecordError, EVENT_END, EVENT_RECEIPT, EVENT_STEP, PLANT_FILE, RECORD_DIR};
use crate::messages::Command;
use crate::nodes::{CommandRejection, Receipt, StepEvents};
use crate::record::Log;
use std::path::Path;
use std::time::Duration;

/// An arrival stamped by the lockstep plant itself (the scenario's modelled
/// latency after the start of the current tick), not measured.
pub const ARRIVAL_NOW: u64 = u64::MAX;

/// The plant's log of receipts and failsafe changes (one call per event,
/// never allocates: full means counted as dropped).
pub struct PlantRecord {
    events: Log<PlantEvent>,
    dt_ns: u64,
    enabled: bool,
}

/// Outcome codes of [`PlantEvent::outcome`].
pub fn outcome_code(r: &Receipt) -> u32 {
    match r.outcome {
        Ok(_) => 0,
        Err(CommandRejection::Duplicate) => 1,
        Err(CommandRejection::NonFinite) => 2,
        Err(CommandRejection::Stale) => 3,
        Err(CommandRejection::NoForces) => 4,
    }
}

/// The name of an outcome code, for divergence reports.
pub fn outcome_name(code: u32) -> &'static str {
    match code {
        0 => "accepted",
        1 => "duplicate",
        2 => "non-finite",
        3 => "stale",
        4 => "no forces (a refused sample's answer)",
        _ => "?",
    }
}

impl PlantRecord {
    /// Room for `ticks` ticks' receipts (at most one command per sample,
    /// at most one sample per tick) and failsafe changes; `enabled` false
    /// keeps nothing.
    pub fn new(ticks: u64, dt_s: f64, enabled: bool) -> Self {
        let capacity = if enabled { ticks as usize + 4096 } else { 0 };
        Self {
            events: Log::with_capacity(capacity),
            dt_ns: (dt_s * 1e9).round() as u64,
            enabled,
        }
    }

    /// The plant, at `tick`, received `c` at `arrival_ns` of plant time
    /// ([`ARRIVAL_NOW`] in lockstep) and decided `r`.
    pub fn receipt(&mut self, tick: u64, c: &Command, arrival_ns: u64, r: &Receipt) {
        self.events.push(PlantEvent {
            kind: EVENT_RECEIPT,
            outcome: outcome_code(r),
            tick,
            arrival_ns,
            epoch: c.epoch,
            ticks: c.ticks,
            seq: c.seq,
            first_tick: c.first_tick,
            missed_before: r.missed_before,
            delay_ns: r.outcome.map_or(0, |a| a.delay_ns),
            failsafe: 0,
            _pad: 0,
        });
    }

    /// The plant integrated `tick`; only failsafe changes are kept.
    pub fn step(&mut self, tick: u64, e: StepEvents) {
        let failsafe = u32::from(e.failsafe_engaged) | (u32::from(e.failsafe_released) << 1);
        if failsafe != 0 {
            self.events.push(PlantEvent {
                kind: EVENT_STEP,
                tick,
                failsafe,
                ..PlantEvent::default()
            });
        }
    }

    /// Write `dir/record/plant.iox2` (after the run: off the hot path),
    /// ending with `end_tick`, the first tick the plant did not integrate
    /// (the run's last, or where a stopped run stopped).
    pub fn write(&self, dir: &Path, service: &str, end_tick: u64) -> Result<(), RecordError> {
        if !self.enabled {
            return Ok(());
        }
        if self.events.dropped() > 0 {
            return Err(RecordError::Truncated {
                what: "the plant's receipts",
                dropped: self.events.dropped(),
            });
        }
        let record = dir.join(RECORD_DIR);
        std::fs::create_dir_all(&record).map_err(|e| RecordError::Read {
            path: record.clone(),
            source: e,
        })?;
        let path = record.join(PLANT_FILE);
        let _ = std::fs::remove_file(&path);
        let mut w = RecordWriter::create(&path, service, &types_of::<PlantEvent>(), MIN_BLOCK)?;
        let header = [0u8; std::mem::size_of::<iceoryx2::service::header::publish_subscribe::Header>()];
        for e in self.events.rows() {
            // The timeline is plant time: the tick's start, ms.
            let at = Duration::from_nanos(e.tick.saturating_mul(self.dt_ns));
            w.write(at, &header, bytes_of(e))?;
        }
        let end = PlantEvent {
            kind: EVENT_END,
            tick: end_tick,
            ..PlantEvent::default()
        };
        w.write(
            Duration::from_nanos(end_tick.saturating_mul(self.dt_ns)),
            &header,
            bytes_of(&end),
        )?;
        w.finish()
    }
}
