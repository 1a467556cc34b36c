//! Record and replay: every graph run can be flown again in process, bit
//! for bit.
//!
//! **Record** (during `selftrig run`, `soak`, `--loops`, `--link`): the launcher's
//! recorder thread ([`capture::MessageRecorder`]) subscribes to every loop's
//! `sample` and `command` services (a command carries the next read) and writes each message, as
//! it crossed shared memory, into `record/<service>.iox2` in iceoryx2's own
//! record format (`iceoryx2-userland-record-and-replay`, the files
//! `iox2 service record` writes and `iox2 service replay` reads). A
//! `--link` run records both sites' services (the ground's as
//! `record/ground-*.iox2`): the controller is replayed on what it received,
//! the plant on what its bridge delivered. A `--site` run, whose other half
//! is on another machine, is not recorded. What only
//! the plant knows (when each command arrived, what it did with it, when the
//! failsafe engaged and released) it keeps in a preallocated log
//! ([`plant_log::PlantRecord`]) and writes at its end as `record/plant.iox2`.
//! Sample ticks are in the samples themselves; injected faults are in
//! summary.json. Nothing is written or allocated inside a node's tick.
//!
//! **Replay** ([`rebuild::replay`], `selftrig replay DIR`): each controller
//! generation is rebuilt and fed the recorded samples; every command it
//! produces (forces and next read) is compared with the recorded one. The plant is
//! integrated with the recorded arrival instants, its decisions compared
//! with the recorded ones, and its trajectory with `trajectory.csv`, byte
//! for byte. The first difference is reported with its loop, tick and field.
//!
//! **What if** ([`delays`], `selftrig replay DIR --policy P`, `selftrig sim
//! --latency-from DIR`): the run's scenario flown in lockstep under another
//! policy, each command delayed by a draw from the delays the run measured.

pub mod capture;
pub mod delays;
pub mod direct;
pub mod files;
pub mod plant_log;
pub mod rebuild;

pub use capture::{MessageRecorder, RecordingStats, RECORDER_BUFFER};
pub use delays::{DelayDraws, RecordedDelays};
pub use plant_log::PlantRecord;
pub use rebuild::{load_config, replay, Divergence, ReplayError, ReplayReport};

use iceoryx2::prelude::ZeroCopySend;
use std::path::PathBuf;

/// The directory of a loop's record files, inside the loop's directory.
pub const RECORD_DIR: &str = "record";
/// The plant's own log, in [`RECORD_DIR`].
pub const PLANT_FILE: &str = "plant.iox2";
/// What the recorder wrote (records, bytes, its CPU), in the run's [`RECORD_DIR`].
pub const STATS_FILE: &str = "recording.json";

/// [`PlantEvent::kind`]: a command was received.
pub const EVENT_RECEIPT: u32 = 1;
/// [`PlantEvent::kind`]: the failsafe engaged or released during a tick.
pub const EVENT_STEP: u32 = 2;
/// [`PlantEvent::kind`]: the plant's last entry, `tick` the first tick it did
/// not integrate (the run's end, or where a stopped run stopped).
pub const EVENT_END: u32 = 3;

/// One entry of the plant's log (`record/plant.iox2`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("selftrig::PlantEvent")]
#[repr(C)]
pub struct PlantEvent {
    /// [`EVENT_RECEIPT`], [`EVENT_STEP`] or [`EVENT_END`].
    pub kind: u32,
    /// Receipt: 0 accepted, 1 duplicate, 2 non-finite, 3 stale.
    pub outcome: u32,
    /// Receipt: the plant's tick when it received the command; step: the
    /// tick integrated; end: the first tick not integrated.
    pub tick: u64,
    /// Receipt: arrival, ns of plant time ([`plant_log::ARRIVAL_NOW`]: lockstep).
    pub arrival_ns: u64,
    /// Receipt: the command's epoch.
    pub epoch: u32,
    /// Receipt: the command's horizon, ticks.
    pub ticks: u32,
    /// Receipt: the command's sequence number.
    pub seq: u64,
    /// Receipt: the command's first tick.
    pub first_tick: u64,
    /// Receipt: commands missing just before it.
    pub missed_before: u64,
    /// Receipt: its delay after the start of its sampled tick when accepted, ns.
    pub delay_ns: u64,
    /// Step: bit 0 failsafe engaged, bit 1 released.
    pub failsafe: u32,
    /// Keeps the size a multiple of 8; always 0.
    pub _pad: u32,
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A service or the recorder's node could not be opened.
    #[error("recorder: {0}")]
    Open(String),
    /// A record file could not be written.
    #[error("writing {}: {what}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        what: String,
    },
    /// A record file or directory could not be read or created.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not a record file of the expected type.
    #[error("{}: {what}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
    /// A preallocated log filled up: the record is incomplete.
    #[error("{what}: {dropped} entries did not fit the preallocated log")]
    Truncated {
        /// Which log.
        what: &'static str,
        /// How many were dropped.
        dropped: u64,
    },
}
