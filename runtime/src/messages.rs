//! The payloads that cross process boundaries, as `#[repr(C)]` plain data so
//! iceoryx2 can hand them over in shared memory without a copy.
//!
//! Every message carries a sequence number and CLOCK_MONOTONIC timestamps
//! (ns) so each hop's latency can be measured by its receiver.

use iceoryx2::prelude::ZeroCopySend;
use selftrig_plant::{Forces, Output6, SensorReading, State};

/// Longest open-loop interval a Command can carry, in ticks. Scenario
/// validation refuses an M_max above it.
pub const MAX_HORIZON: usize = selftrig_scheduler::MAX_HORIZON;

/// Bumped whenever a payload layout changes; nodes refuse a peer with another.
pub const LAYOUT_VERSION: u32 = 3;

/// The sensor registers the plant exposes (the vehicle's own hardware: not
/// counted as messaging).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct Registers {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout: u32,
    /// Keeps the 8-byte fields aligned; always 0.
    pub _pad: u32,
    /// The tick the registers hold.
    pub tick: u64,
    /// Simulated time of the tick, s.
    pub t: f64,
    /// Wall time the plant published them, ns (0 in sim clock).
    pub published_ns: u64,
    /// State x: q0..q3, Omega, p, v (as `selftrig_plant::State::to_array`).
    pub state: [f64; 13],
    /// Measured output acceleration y_ddot (what INDI subtracts).
    pub y_ddot: [f64; 6],
    /// The force the actuators applied during the tick.
    pub applied: [f64; 6],
}

/// One sensor read, sent by the sampler to the controller.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct Sample {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout: u32,
    /// Generation of the publishing process: bumped when it is restarted, so
    /// a receiver can tell a restart (sequence starts over) from a duplicate.
    pub epoch: u32,
    /// Sequence number of this stream, from 0 in each epoch.
    pub seq: u64,
    /// The tick the reading belongs to.
    pub tick: u64,
    /// Simulated time of the reading, s.
    pub t: f64,
    /// Wall time the read was scheduled for (0 in sim clock).
    pub scheduled_ns: u64,
    /// Wall time of the sensor read.
    pub read_ns: u64,
    /// Wall time the sample was published, ns.
    pub sent_ns: u64,
    /// State x at the read (see [`Registers::state`]).
    pub state: [f64; 13],
    /// Measured output acceleration y_ddot at the read.
    pub y_ddot: [f64; 6],
    /// The force applied when the read was taken.
    pub applied: [f64; 6],
}

/// The controller's one message per activation, read by the plant (the
/// force schedule for the coming open-loop interval) and by the sampler
/// (when to read next): one publish and one notification wake both.
///
/// A sample the controller refuses (stale, non-finite, outside the control
/// law's domain) is answered too, by a command with `ticks == 0` that
/// carries only `next_tick`: the sampler reads again at once instead of
/// waiting out a timeout, and the plant ignores its forces and keeps its
/// current horizon.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Command {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout: u32,
    /// Number of valid entries in `forces`.
    pub ticks: u32,
    /// Generation of the publishing controller (see [`Sample::epoch`]).
    pub epoch: u32,
    /// Keeps the 8-byte fields aligned; always 0.
    pub _pad: u32,
    /// Sequence number of this stream, from 0 in each epoch.
    pub seq: u64,
    /// Sequence number of the Sample this answers.
    pub sample_seq: u64,
    /// Tick of `forces[0]` (the sampled tick).
    pub first_tick: u64,
    /// The tick of the next sensor read (`first_tick + ticks` for a command
    /// with forces; the next tick after a refused sample).
    pub next_tick: u64,
    /// Wall time of the sensor read this answers, ns (end-to-end latency start).
    pub sample_read_ns: u64,
    /// Wall time the command was published, ns.
    pub sent_ns: u64,
    /// One force per tick from `first_tick`; the first `ticks` are valid.
    pub forces: [[f64; 6]; MAX_HORIZON],
}

/// When the sampler reads next: the graph no longer sends it (the
/// [`Command`] carries `next_tick`); kept for the link's wire version 1 and
/// the raw ping-pong baseline, which still frame one.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Schedule {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout: u32,
    /// Generation of the publishing controller (see [`Sample::epoch`]).
    pub epoch: u32,
    /// Sequence number of this stream, from 0 in each epoch.
    pub seq: u64,
    /// Sequence number of the Sample this answers.
    pub sample_seq: u64,
    /// The tick of the next read.
    pub next_tick: u64,
    /// Wall time of the sensor read this answers, ns.
    pub sample_read_ns: u64,
    /// Wall time the schedule was published, ns.
    pub sent_ns: u64,
}

/// A payload for which every bit pattern is a valid value (`#[repr(C)]`,
/// only integers and floats): a loaned shared-memory chunk can be used as it
/// is, without initialising it first, and written only where it matters (a
/// one-tick command writes its header and 48 bytes of forces, not 3 KB).
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers, floats and arrays of them.
pub unsafe trait Plain: Copy + Default + 'static {}

// SAFETY: each is #[repr(C)] of u32/u64/f64 fields and arrays of them.
unsafe impl Plain for Registers {}
// SAFETY: as above.
unsafe impl Plain for Sample {}
// SAFETY: as above.
unsafe impl Plain for Command {}
// SAFETY: as above.
unsafe impl Plain for Schedule {}

impl Registers {
    /// The registers of `reading` at `tick`, with the current layout version.
    pub fn from_reading(tick: u64, r: &SensorReading) -> Self {
        Self {
            layout: LAYOUT_VERSION,
            _pad: 0,
            tick,
            t: r.t,
            published_ns: 0,
            state: r.state.to_array(),
            y_ddot: r.y_ddot.into(),
            applied: r.applied.into(),
        }
    }
}

impl Sample {
    /// The reading as the controller sees it.
    pub fn reading(&self) -> SensorReading {
        SensorReading {
            t: self.t,
            state: State::from_array(&self.state),
            y_ddot: Output6::from(self.y_ddot),
            applied: Forces::from(self.applied),
        }
    }

    /// No NaN or infinity anywhere in the physical payload.
    pub fn is_finite(&self) -> bool {
        self.t.is_finite()
            && self
                .state
                .iter()
                .chain(&self.y_ddot)
                .chain(&self.applied)
                .all(|v| v.is_finite())
    }
}

impl Default for Command {
    fn default() -> Self {
        Self {
            layout: LAYOUT_VERSION,
            ticks: 0,
            epoch: 0,
            _pad: 0,
            seq: 0,
            sample_seq: 0,
            first_tick: 0,
            next_tick: 0,
            sample_read_ns: 0,
            sent_ns: 0,
            forces: [[0.0; 6]; MAX_HORIZON],
        }
    }
}

impl Default for Schedule {
    fn default() -> Self {
        Self {
            layout: LAYOUT_VERSION,
            epoch: 0,
            seq: 0,
            sample_seq: 0,
            next_tick: 0,
            sample_read_ns: 0,
            sent_ns: 0,
        }
    }
}

impl Command {
    /// The force for absolute `tick`, holding the last one past the horizon;
    /// None before the first tick or for an empty command.
    pub fn force_at(&self, tick: u64) -> Option<Forces> {
        if self.ticks == 0 || tick < self.first_tick {
            return None;
        }
        let j = ((tick - self.first_tick) as usize).min(self.ticks as usize - 1);
        Some(Forces::from(self.forces[j]))
    }

    /// Copy `other`'s header and its valid forces only (a one-tick command
    /// moves 48 bytes of forces, not the whole 3 KB array). Entries past
    /// `ticks` keep stale values that nothing reads.
    pub fn copy_valid_from(&mut self, other: &Command) {
        let Command {
            layout,
            ticks,
            epoch,
            _pad,
            seq,
            sample_seq,
            first_tick,
            next_tick,
            sample_read_ns,
            sent_ns,
            forces,
        } = other;
        // Destructured so that a new field cannot be forgotten here.
        let n = (*ticks as usize).min(MAX_HORIZON);
        self.layout = *layout;
        self.ticks = *ticks;
        self.epoch = *epoch;
        self._pad = *_pad;
        self.seq = *seq;
        self.sample_seq = *sample_seq;
        self.first_tick = *first_tick;
        self.next_tick = *next_tick;
        self.sample_read_ns = *sample_read_ns;
        self.sent_ns = *sent_ns;
        self.forces[..n].copy_from_slice(&forces[..n]);
    }

    /// It answers a refused sample: no forces, only the next read.
    pub fn is_read_only(&self) -> bool {
        self.ticks == 0
    }

    /// Every force finite and the horizon within the message's capacity.
    pub fn is_valid(&self) -> bool {
        self.ticks >= 1
            && self.ticks as usize <= MAX_HORIZON
            && self.forces[..self.ticks as usize]
                .iter()
                .flatten()
                .all(|f| f.is_finite())
    }

    /// First tick past the horizon: the next scheduled sample in lockstep.
    pub fn end_tick(&self) -> u64 {
        self.first_tick + self.ticks as u64
    }
}
