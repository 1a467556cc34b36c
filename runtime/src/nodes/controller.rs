//! [`ControllerNode`]: INDI plus the self-trigger, answering each Sample.

use super::{ActivationOutcome, ReadBook, Rejection};
use crate::integrity::{SeqVerdict, StreamIntegrity};
use crate::messages::{Command, Sample, LAYOUT_VERSION, MAX_HORIZON};
use crate::policy::PolicySpec;
use crate::record::{Log, SampleRow};
use crate::scenario::Scenario;
use crate::summary::{Sampling, SamplingAccumulator};
use selftrig_controller::{FeedforwardMismatch, FeedforwardTable, IndiController};
use selftrig_plant::Forces;
use selftrig_scheduler::{DecisionInput, TriggerPolicy};
use std::sync::Arc;

/// The most ticks a [`ControllerNode::feedforward_table`] covers: 131 s of
/// 2 ms ticks, about 9 MB (an entry is about 150 B).
pub const FEEDFORWARD_TABLE_TICKS: usize = 65_536;

/// The controller: INDI plus the self-trigger; wakes on a Sample, answers with
/// one Command (the forces of the hold and the tick of the next read).
pub struct ControllerNode {
    indi: IndiController,
    policy: Box<dyn TriggerPolicy>,
    /// Shortest commanded horizon, ticks ([`PolicySpec::horizon_ticks`]).
    min_horizon: u32,
    /// Share of a hold it may give up to read where other loops do not
    /// ([`PolicySpec::spread_share`], [`ReadBook`]).
    spread: f64,
    /// The next read its last command booked in a shared [`ReadBook`].
    booked: Option<u64>,
    horizon: [Forces; MAX_HORIZON],
    epoch: u32,
    seq: u64,
    max_age_ns: u64,
    integrity: StreamIntegrity,
    control_refusals: u64,
    sampling: SamplingAccumulator,
    log: Log<SampleRow>,
}

impl ControllerNode {
    /// The controller of `scenario` under `policy`, with room for `capacity` activation rows.
    pub fn new(scenario: &Scenario, policy: &PolicySpec, capacity: usize) -> Result<Self, crate::NodeError> {
        Self::with_epoch(scenario, policy, capacity, 0)
    }

    /// A controller of generation `epoch` (bumped at each restart).
    pub fn with_epoch(
        scenario: &Scenario,
        policy: &PolicySpec,
        capacity: usize,
        epoch: u32,
    ) -> Result<Self, crate::NodeError> {
        Self::sharing(scenario, policy, capacity, epoch, &Self::feedforward_table(scenario))
    }

    /// An empty table of the horizon's state-independent part for every
    /// tick `scenario` commands, to share among the controllers of loops
    /// that fly its trajectory ([`sharing`](Self::sharing)).
    /// It covers at most [`FEEDFORWARD_TABLE_TICKS`]: a soak of hours would
    /// otherwise lock gigabytes; ticks past it are solved at each activation.
    pub fn feedforward_table(scenario: &Scenario) -> Arc<FeedforwardTable> {
        let ticks = (scenario.ticks() as usize + MAX_HORIZON).min(FEEDFORWARD_TABLE_TICKS);
        Arc::new(FeedforwardTable::new(
            scenario.indi_config(),
            scenario.trajectory(),
            ticks,
        ))
    }

    /// [`with_epoch`](Self::with_epoch), taking each tick's feedforward
    /// from `table`, which other loops' controllers share (each tick is
    /// solved once for all of them). A table of another trajectory or
    /// other settings is not used.
    pub fn sharing(
        scenario: &Scenario,
        policy: &PolicySpec,
        capacity: usize,
        epoch: u32,
        table: &Arc<FeedforwardTable>,
    ) -> Result<Self, crate::NodeError> {
        let indi = IndiController::new(scenario.indi_config(), scenario.trajectory())?;
        // (another trajectory's table: each activation solves its own
        // horizon, the same forces at the cost of a solve a tick)
        let indi = match indi.clone().with_feedforward(table.clone()) {
            Ok(shared) => shared,
            Err(FeedforwardMismatch) => indi,
        };
        Ok(Self {
            indi,
            policy: policy.build(scenario)?,
            min_horizon: policy.horizon_ticks as u32,
            spread: policy.spread_share,
            booked: None,
            horizon: [Forces::zeros(); MAX_HORIZON],
            epoch,
            seq: 0,
            max_age_ns: (scenario.graph.max_sample_age_s * 1e9) as u64,
            integrity: StreamIntegrity::default(),
            control_refusals: 0,
            sampling: SamplingAccumulator::new(scenario),
            log: Log::with_capacity(capacity),
        })
    }

    /// Commands from now on carry `epoch` (known at the start, after the
    /// controller was built: a restarted controller's generation).
    pub fn set_epoch(&mut self, epoch: u32) {
        self.epoch = epoch;
    }

    /// The same controller deciding with `policy` instead of the one its
    /// spec builds (the bound of `selftrig eval --oracle`).
    pub fn with_policy(mut self, policy: Box<dyn TriggerPolicy>) -> Self {
        self.policy = policy;
        self
    }

    /// Compute the command answering `s`, written in place (into loaned
    /// shared memory in the iceoryx2 driver). `now_ns` is the wall time of
    /// arrival, 0 in sim clock (no age check). `clock` times the policy's
    /// decision (pass `None` for none).
    ///
    /// A refused sample is answered too, unless it is a duplicate
    /// ([`Rejection::answered`]): `cmd` then carries no forces and only the
    /// next read, the tick after the sample's, so the sampler reads again
    /// at once.
    pub fn on_sample(
        &mut self,
        s: &Sample,
        now_ns: u64,
        clock: Option<fn() -> u64>,
        cmd: &mut Command,
    ) -> Result<ActivationOutcome, Rejection> {
        self.answer(s, now_ns, clock, cmd, None)
    }

    /// [`on_sample`](Self::on_sample) for one loop among those one
    /// controller serves: its next read is booked in `book`, which every
    /// loop shares, and with a spread share its hold is shortened (by at
    /// most that share) to the tick the fewest loops have booked.
    pub fn on_sample_sharing(
        &mut self,
        s: &Sample,
        now_ns: u64,
        clock: Option<fn() -> u64>,
        cmd: &mut Command,
        book: &mut ReadBook,
    ) -> Result<ActivationOutcome, Rejection> {
        self.answer(s, now_ns, clock, cmd, Some(book))
    }

    fn answer(
        &mut self,
        s: &Sample,
        now_ns: u64,
        clock: Option<fn() -> u64>,
        cmd: &mut Command,
        mut book: Option<&mut ReadBook>,
    ) -> Result<ActivationOutcome, Rejection> {
        if self.integrity.check(s.epoch, s.seq) == SeqVerdict::Duplicate {
            return Err(Rejection::Duplicate);
        }
        if let (Some(book), Some(tick)) = (book.as_deref_mut(), self.booked.take()) {
            book.unbook(tick);
        }
        let verdict = self.activate(s, now_ns, clock, cmd, book.as_deref());
        match &verdict {
            Err(Rejection::NonFinite) => self.integrity.non_finite += 1,
            Err(Rejection::Stale { .. }) => self.integrity.stale += 1,
            Err(Rejection::Control(_)) => self.control_refusals += 1,
            _ => {}
        }
        if verdict.is_err() {
            self.seq += 1;
            self.header(s, cmd);
            cmd.ticks = 0;
            cmd.next_tick = s.tick + 1;
        }
        self.integrity.consume(s.epoch, s.seq, verdict.is_ok());
        if let Some(book) = book {
            book.book(cmd.next_tick);
            self.booked = Some(cmd.next_tick);
        }
        verdict
    }

    /// `s` arriving at wall time `now_ns` (0: no age check, sim clock) is
    /// older than `graph.max_sample_age_s`: refused as stale.
    pub fn too_old(&self, s: &Sample, now_ns: u64) -> bool {
        now_ns != 0 && s.read_ns != 0 && now_ns.saturating_sub(s.read_ns) > self.max_age_ns
    }

    /// The header of the command answering `s` (its sequence number taken).
    fn header(&self, s: &Sample, cmd: &mut Command) {
        cmd.layout = LAYOUT_VERSION;
        cmd._pad = 0;
        cmd.epoch = self.epoch;
        cmd.seq = self.seq;
        cmd.sample_seq = s.seq;
        cmd.first_tick = s.tick;
        cmd.sample_read_ns = s.read_ns;
        cmd.sent_ns = 0;
    }

    fn activate(
        &mut self,
        s: &Sample,
        now_ns: u64,
        clock: Option<fn() -> u64>,
        cmd: &mut Command,
        book: Option<&ReadBook>,
    ) -> Result<ActivationOutcome, Rejection> {
        if !s.is_finite() {
            return Err(Rejection::NonFinite);
        }
        if self.too_old(s, now_ns) {
            return Err(Rejection::Stale {
                age_ms: (now_ns - s.read_ns) as f64 * 1e-6,
            });
        }
        let reading = s.reading();
        let xi = self.indi.tracking_error(&reading);
        let input = DecisionInput {
            t: s.t,
            xi,
            unmodelled_accel: self.indi.unmodelled_accel(&reading),
        };
        let t_decide = clock.map(|c| c()).unwrap_or(0);
        let d = self.policy.decide(&input);
        let decision_ns = clock.map(|c| c().saturating_sub(t_decide)).unwrap_or(0);
        let m = d.m.clamp(1, MAX_HORIZON as u32);
        // Any shorter hold is safe too: among loops that share this
        // controller, give up a little of it to read where few others do.
        let m = match book {
            Some(book) if self.spread > 0.0 => book.choose(s.tick, m, self.spread),
            _ => m,
        };
        // The hold decides the next sample; the command may reach further
        // (a delay-tolerant horizon), and its first m ticks are the same.
        let ticks = m.max(self.min_horizon);
        self.indi.activate(&reading, &xi, ticks as usize, &mut self.horizon)?;
        self.seq += 1;
        self.header(s, cmd);
        cmd.ticks = ticks;
        cmd.next_tick = s.tick + m as u64;
        // Only the ticks commanded: the rest of the 3 KB stays as it was.
        for (dst, src) in cmd.forces.iter_mut().zip(&self.horizon[..ticks as usize]) {
            *dst = (*src).into();
        }
        self.sampling.add(s.t, m);
        self.log.push(SampleRow {
            // (the accepted activations before this one)
            k: self.integrity.accepted,
            tick: s.tick,
            t: s.t,
            m,
            v: d.v,
            margin: d.margin,
        });
        Ok(ActivationOutcome { m, v: d.v, decision_ns })
    }

    /// The activation rows so far.
    pub fn log(&self) -> &Log<SampleRow> {
        &self.log
    }

    /// The activation rows, taken out at the end.
    pub fn into_log(self) -> Log<SampleRow> {
        self.log
    }

    /// Sampling statistics of every activation so far (also when the log keeps no rows).
    pub fn sampling(&self, scenario: &Scenario) -> Sampling {
        self.sampling.finish(scenario)
    }

    /// The trigger policy's name (`self-triggered`, `periodic`, ...).
    pub fn policy_name(&self) -> &'static str {
        self.policy.name()
    }

    /// Counters of the sample stream.
    pub fn sample_integrity(&self) -> &StreamIntegrity {
        &self.integrity
    }

    /// Samples the INDI law refused (near-singular attitude and the like).
    pub fn control_refusals(&self) -> u64 {
        self.control_refusals
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_feedforward_table_covers_the_run_up_to_its_cap() {
        let mut scenario = Scenario::load("paper-helix").unwrap();
        let short = ControllerNode::feedforward_table(&scenario);
        assert_eq!(short.ticks(), scenario.ticks() as usize + MAX_HORIZON);
        // A soak of hours: capped, not gigabytes.
        scenario.duration_s = 4.0 * 3600.0;
        assert_eq!(
            ControllerNode::feedforward_table(&scenario).ticks(),
            FEEDFORWARD_TABLE_TICKS
        );
    }
}
