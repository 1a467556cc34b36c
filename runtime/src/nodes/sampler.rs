//! [`SamplerNode`]: the sensor driver.

use crate::integrity::{SeqVerdict, StreamIntegrity};
use crate::messages::{Command, Registers, Sample, LAYOUT_VERSION};

/// The sensor driver: reads the registers only at the tick it was told.
#[derive(Debug, Default)]
pub struct SamplerNode {
    next_tick: u64,
    epoch: u32,
    seq: u64,
    integrity: StreamIntegrity,
}

impl SamplerNode {
    /// A sampler due at tick 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// A sampler whose first read is due at `tick` (`graph.first_read_s`).
    pub fn first_due_at(tick: u64) -> Self {
        Self {
            next_tick: tick,
            ..Self::default()
        }
    }

    /// A sampler of generation `epoch` (bumped at each restart).
    pub fn in_epoch(self, epoch: u32) -> Self {
        Self { epoch, ..self }
    }

    /// The tick of the next scheduled read.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }

    /// Whether a read is due at `tick`.
    pub fn due(&self, tick: u64) -> bool {
        tick >= self.next_tick
    }

    /// Sequence number of the last sample read.
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Take the next read from a command if it answers the last sample
    /// (with forces or, for a refused sample, without); returns whether it did.
    pub fn apply_command(&mut self, c: &Command) -> bool {
        if self.integrity.check(c.epoch, c.seq) == SeqVerdict::Duplicate {
            return false;
        }
        let answers_last = c.sample_seq == self.seq;
        if !answers_last {
            self.integrity.stale += 1;
        }
        self.integrity.consume(c.epoch, c.seq, answers_last);
        if answers_last {
            self.next_tick = c.next_tick;
        }
        answers_last
    }

    /// Whether `regs` can serve the due read: they hold the due tick or a
    /// later one (a sensor never serves an older reading).
    pub fn is_ready(&self, regs: &Registers) -> bool {
        regs.tick >= self.next_tick
    }

    /// Scheduled ticks that `regs` skipped: the sampler woke after the due
    /// tick (a deadline miss when non-zero).
    pub fn ticks_missed(&self, regs: &Registers) -> u64 {
        regs.tick.saturating_sub(self.next_tick)
    }

    /// No command answered the last sample in time (a dead or restarted
    /// controller): decide when to read again, which resynchronises it. In
    /// lockstep (`current_tick` None) the plant waits on the same tick, so
    /// read it again; in real time read at the current tick, never again the
    /// tick just read.
    pub fn on_schedule_timeout(&mut self, current_tick: Option<u64>) {
        if let Some(now) = current_tick {
            self.next_tick = now.max(self.next_tick + 1);
        }
    }

    /// Counters of the schedule (the next reads the commands carry).
    pub fn schedule_integrity(&self) -> &StreamIntegrity {
        &self.integrity
    }

    /// Turn a register read into a Sample (timestamps in ns, 0 in sim clock).
    pub fn read(&mut self, regs: &Registers, scheduled_ns: u64, read_ns: u64) -> Sample {
        self.seq += 1;
        Sample {
            layout: LAYOUT_VERSION,
            epoch: self.epoch,
            seq: self.seq,
            tick: regs.tick,
            t: regs.t,
            scheduled_ns,
            read_ns,
            sent_ns: 0,
            state: regs.state,
            y_ddot: regs.y_ddot,
            applied: regs.applied,
        }
    }
}
