//! `selftrig replay DIR`: rebuild a recorded run in process and compare it,
//! message by message and tick by tick, with what was recorded.
//!
//! The controller's inputs are the recorded samples, in the order they were
//! published. Which samples a controller generation answered is in the
//! recorded commands (their epoch and `sample_seq`); a finite sample it did
//! not answer either had its command computed and lost (a sequence number is
//! missing: the command was dropped). A finite sample answered without
//! forces was refused as too old (wall-clock age, the one input a
//! controller takes from the clock) or by the control law; the answer's
//! publish instant tells which. The plant's inputs
//! are the commands, each received at the plant tick and instant recorded in
//! `record/plant.iox2`.

use super::capture::GROUND_PREFIX;
use super::files::read_all;
use super::plant_log::{outcome_code, outcome_name, ARRIVAL_NOW};
use super::{PlantEvent, RecordError, EVENT_END, EVENT_RECEIPT, EVENT_STEP, PLANT_FILE, RECORD_DIR};
use crate::ipc::NodeConfig;
use crate::messages::{Command, Sample};
use crate::nodes::{ControllerNode, PlantNode, Rejection};
use crate::policy::PolicySpec;
use crate::record::{trajectory_csv, TRAJECTORY_HEADER};
use crate::rundir::TRAJECTORY_FILE;
use crate::scenario::Scenario;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Why a run directory cannot be replayed (bad input, not a divergence).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The directory or one of its files is missing or unreadable.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// node-config.json or the scenario in it is not valid.
    #[error("{}: {what}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// A record file is missing, truncated or of another type.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The run was not recorded.
    #[error("{}: no record (run with recording on, the default; not --no-record)", .0.display())]
    NotRecorded(PathBuf),
    /// The controller refused to rebuild (the recorded scenario is invalid).
    #[error("rebuilding the controller: {0}")]
    Node(String),
}

/// The first place the replay differs from the record.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// The loop.
    pub loop_index: usize,
    /// The plant tick (or the sampled tick of the message).
    pub tick: u64,
    /// What differs, e.g. `command forces[3][2]`, `trajectory px`.
    pub field: String,
    /// The recorded value.
    pub recorded: String,
    /// The replayed value.
    pub replayed: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "diverged: loop {}, tick {}, {}: recorded {} vs replayed {}",
            self.loop_index, self.tick, self.field, self.recorded, self.replayed
        )
    }
}

/// What a replay compared.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Loops replayed.
    pub loops: usize,
    /// Commands compared with the recorded ones.
    pub commands: u64,
    /// Plant receipts compared.
    pub receipts: u64,
    /// Trajectory rows compared (byte for byte).
    pub ticks: u64,
    /// Loops whose trajectory.csv was not kept (a soak keeps statistics
    /// only): there the plant's decisions and failsafe changes are compared,
    /// not the state.
    pub trajectory_not_kept: usize,
    /// Controller generations rebuilt.
    pub generations: u64,
    /// Samples the replayed control law refused (near-singular B(x)), as
    /// summary.json's `integrity.control_refusals` counted them live.
    pub control_refusals: u64,
    /// Samples the replayed controller refused as too old (a stall).
    pub stale_samples: u64,
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
}

fn read_text(path: &Path) -> Result<String, ReplayError> {
    std::fs::read_to_string(path).map_err(|source| ReplayError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The run's node-config.json and the scenario in it (before each loop's
/// own variation: [`crate::loops::LoopSpec::scenario_of`]).
pub fn load_config(dir: &Path) -> Result<(NodeConfig, Scenario), ReplayError> {
    let cfg_path = dir.join("node-config.json");
    let cfg: NodeConfig = serde_json::from_str(&read_text(&cfg_path)?).map_err(|e| ReplayError::Config {
        path: cfg_path.clone(),
        what: e.to_string(),
    })?;
    let base = Scenario::parse(&cfg.scenario_toml, "node-config.json").map_err(|e| ReplayError::Config {
        path: cfg_path.clone(),
        what: e.to_string(),
    })?;
    Ok((cfg, base))
}

/// The recorded run in `dir`, rebuilt and compared.
pub fn replay(dir: &Path) -> Result<ReplayReport, ReplayError> {
    let (cfg, base) = load_config(dir)?;
    let mut report = ReplayReport {
        loops: cfg.loops.count(),
        ..Default::default()
    };
    for i in 0..cfg.loops.count() {
        let scenario = cfg.loops.scenario_of(&base, i);
        let ldir = cfg.loops.dir(dir, i);
        let wall = cfg.clock == crate::ipc::Clock::Wall;
        if let Err(d) = replay_loop(
            &ldir,
            i,
            wall,
            &scenario,
            &cfg.policy,
            cfg.record_trajectory,
            &mut report,
        )? {
            report.divergence = Some(d);
            return Ok(report);
        }
    }
    Ok(report)
}

struct Recorded {
    /// The samples as the controller received them.
    samples: Vec<Sample>,
    /// The commands as the controller published them.
    commands: Vec<Command>,
    /// The commands as they reached the plant's side in a `--link` run,
    /// after the wire (forces quantized, stamps moved into the vehicle's
    /// clock); on one site they are `commands` themselves ([`Self::delivered`]).
    crossed_link: Option<Vec<Command>>,
    plant: Vec<PlantEvent>,
}

impl Recorded {
    /// The commands as they reached the plant's side.
    fn delivered(&self) -> &[Command] {
        self.crossed_link.as_deref().unwrap_or(&self.commands)
    }
}

/// The payloads of a record file, in order.
fn messages<T: super::files::Plain>(path: &Path) -> Result<Vec<T>, RecordError> {
    Ok(read_all::<T>(path)?.1.into_iter().map(|(_, m)| m).collect())
}

fn load(dir: &Path) -> Result<Recorded, ReplayError> {
    let rec = dir.join(RECORD_DIR);
    if !rec.is_dir() {
        return Err(ReplayError::NotRecorded(dir.to_path_buf()));
    }
    let commands_here = messages::<Command>(&rec.join("command.iox2"))?;
    // A `--link` run: the controller's side is the ground's record.
    let ground = |s: &str| rec.join(format!("{GROUND_PREFIX}{s}.iox2"));
    let (samples, commands, crossed_link) = if ground("sample").exists() {
        let commands = messages::<Command>(&ground("command"))?;
        (messages::<Sample>(&ground("sample"))?, commands, Some(commands_here))
    } else {
        (messages::<Sample>(&rec.join("sample.iox2"))?, commands_here, None)
    };
    let plant_path = rec.join(PLANT_FILE);
    let plant = if plant_path.exists() {
        messages::<PlantEvent>(&plant_path)?
    } else {
        Vec::new()
    };
    Ok(Recorded {
        samples,
        commands,
        crossed_link,
        plant,
    })
}

/// A comparison's outcome: bad input (Err), a divergence (Ok(Err)) or a
/// match (Ok(Ok)).
type Checked<T> = Result<Result<T, Divergence>, ReplayError>;

/// A divergence at `tick` of loop `i` in `field`.
fn diverge(i: usize, tick: u64, field: impl Into<String>, rec: impl ToString, rep: impl ToString) -> Divergence {
    Divergence {
        loop_index: i,
        tick,
        field: field.into(),
        recorded: rec.to_string(),
        replayed: rep.to_string(),
    }
}

/// The first field in which two commands differ (forces: the valid ones, bitwise).
fn command_diff(a: &Command, b: &Command) -> Option<(String, String, String)> {
    let scalar = [
        ("ticks", a.ticks as u64, b.ticks as u64),
        ("epoch", a.epoch as u64, b.epoch as u64),
        ("seq", a.seq, b.seq),
        ("sample_seq", a.sample_seq, b.sample_seq),
        ("first_tick", a.first_tick, b.first_tick),
        ("next_tick", a.next_tick, b.next_tick),
        ("sample_read_ns", a.sample_read_ns, b.sample_read_ns),
    ];
    for (name, x, y) in scalar {
        if x != y {
            return Some((format!("command {name}"), x.to_string(), y.to_string()));
        }
    }
    for j in 0..(a.ticks as usize).min(a.forces.len()) {
        for k in 0..6 {
            if a.forces[j][k].to_bits() != b.forces[j][k].to_bits() {
                return Some((
                    format!("command forces[{j}][{k}]"),
                    a.forces[j][k].to_string(),
                    b.forces[j][k].to_string(),
                ));
            }
        }
    }
    None
}

/// Rebuild every controller generation of one loop; the commands it
/// produced, by (epoch, seq).
fn replay_controllers(
    i: usize,
    wall: bool,
    scenario: &Scenario,
    policy: &PolicySpec,
    r: &Recorded,
    report: &mut ReplayReport,
) -> Checked<HashMap<(u32, u64), Command>> {
    let mut produced = HashMap::new();
    let mut epochs: Vec<u32> = r.commands.iter().map(|c| c.epoch).collect();
    epochs.dedup();
    for &g in &epochs {
        let cmds: Vec<&Command> = r.commands.iter().filter(|c| c.epoch == g).collect();
        let first = cmds[0];
        let Some(start) = r
            .samples
            .iter()
            .position(|s| s.seq == first.sample_seq && s.tick == first.first_tick)
        else {
            return Ok(Err(diverge(
                i,
                first.first_tick,
                format!(
                    "sample seq {} (answered by command {}/{})",
                    first.sample_seq, g, first.seq
                ),
                "answered",
                "not in the record",
            )));
        };
        report.generations += 1;
        let mut ctl =
            ControllerNode::with_epoch(scenario, policy, 0, g).map_err(|e| ReplayError::Node(e.to_string()))?;
        let mut cmd = Command::default();
        let mut next = 0usize;
        let mut seq = 0u64;
        for s in &r.samples[start..] {
            let Some(expected) = cmds.get(next) else { break };
            let answered = s.seq == expected.sample_seq && s.tick == expected.first_tick;
            if answered && expected.seq == seq + 1 {
                // Every sample the controller saw is answered: with forces,
                // or, refused, with the next read only. A finite sample
                // answered so was either too old when it arrived (a stall)
                // or refused by the control law (near-singular B(x)), whose
                // policy was asked first. Its arrival is not recorded; the
                // answer's publish instant, microseconds after it, is: fed
                // as the arrival, the controller decides again which of the
                // two it was (wrong only for a sample that aged past
                // `max_sample_age_s` in those microseconds). In sim clock
                // no sample is too old.
                let now = if wall && expected.is_read_only() && s.is_finite() {
                    expected.sent_ns
                } else {
                    0
                };
                match ctl.on_sample(s, now, None, &mut cmd) {
                    Err(Rejection::Control(_)) => report.control_refusals += 1,
                    Err(Rejection::Stale { .. }) => report.stale_samples += 1,
                    _ => {}
                }
                if let Some((field, a, b)) = command_diff(expected, &cmd) {
                    return Ok(Err(diverge(i, s.tick, field, a, b)));
                }
                report.commands += 1;
                produced.insert((g, cmd.seq), cmd);
                seq += 1;
                next += 1;
            } else if expected.seq > seq + 1 {
                // Computed, never published (`drop:command`): its sequence
                // number is missing from the record.
                if let Err(e) = ctl.on_sample(s, 0, None, &mut cmd) {
                    return Ok(Err(diverge(i, s.tick, "controller (dropped command)", "answered", e)));
                }
                seq += 1;
            }
            // Otherwise the controller never acted on it (a duplicate, or a
            // sample of a generation that died before it read it).
        }
        if let Some(c) = cmds.get(next) {
            return Ok(Err(diverge(
                i,
                c.first_tick,
                format!("command {}/{}", g, c.seq),
                "recorded",
                "not produced",
            )));
        }
    }
    Ok(Ok(produced))
}

fn replay_loop(
    dir: &Path,
    i: usize,
    wall: bool,
    scenario: &Scenario,
    policy: &PolicySpec,
    trajectory_kept: bool,
    report: &mut ReplayReport,
) -> Checked<()> {
    let r = load(dir)?;
    let produced = match replay_controllers(i, wall, scenario, policy, &r, report)? {
        Ok(p) => p,
        Err(d) => return Ok(Err(d)),
    };
    let delivered: HashMap<(u32, u64), &Command> = r.delivered().iter().map(|c| ((c.epoch, c.seq), c)).collect();
    // What crossed a link is what the controller sent, but for its
    // quantized forces and translated stamps.
    for c in r.delivered() {
        let Some(sent) = produced.get(&(c.epoch, c.seq)) else {
            return Ok(Err(diverge(
                i,
                c.first_tick,
                format!("command {}/{}", c.epoch, c.seq),
                "delivered to the plant",
                "never produced",
            )));
        };
        let fields = [
            ("ticks", c.ticks as u64, sent.ticks as u64),
            ("sample_seq", c.sample_seq, sent.sample_seq),
            ("first_tick", c.first_tick, sent.first_tick),
            ("next_tick", c.next_tick, sent.next_tick),
        ];
        if let Some((name, a, b)) = fields.into_iter().find(|(_, a, b)| a != b) {
            return Ok(Err(diverge(i, c.first_tick, format!("delivered command {name}"), a, b)));
        }
    }
    let ticks = scenario.ticks();
    // A stopped run (a failed soak) ends where its plant stopped.
    let end = r
        .plant
        .iter()
        .find(|e| e.kind == EVENT_END)
        .map_or(ticks, |e| e.tick.min(ticks));
    let mut plant = PlantNode::with_log_capacity(scenario, end, ticks as usize);
    let mut events = r.plant.iter().filter(|e| e.kind != EVENT_END).peekable();
    let receive = |plant: &mut PlantNode, e: &PlantEvent, report: &mut ReplayReport| {
        // The plant flew what it was delivered.
        let c = match delivered
            .get(&(e.epoch, e.seq))
            .copied()
            .or(produced.get(&(e.epoch, e.seq)))
        {
            Some(c) => c,
            None => {
                return Err(diverge(
                    i,
                    e.tick,
                    format!("command {}/{}", e.epoch, e.seq),
                    "received by the plant",
                    "neither recorded nor produced",
                ))
            }
        };
        let receipt = if e.arrival_ns == ARRIVAL_NOW {
            plant.receive_command_now(c)
        } else {
            plant.receive_command(c, e.arrival_ns)
        };
        report.receipts += 1;
        let code = outcome_code(&receipt);
        if code != e.outcome {
            return Err(diverge(
                i,
                e.tick,
                format!("plant outcome of command {}/{}", e.epoch, e.seq),
                outcome_name(e.outcome),
                outcome_name(code),
            ));
        }
        if receipt.missed_before != e.missed_before {
            return Err(diverge(
                i,
                e.tick,
                "plant gap before command",
                e.missed_before,
                receipt.missed_before,
            ));
        }
        Ok(())
    };
    while !plant.finished() {
        while let Some(e) = events.next_if(|e| e.kind == EVENT_RECEIPT && e.tick == plant.tick()) {
            if let Err(d) = receive(&mut plant, e, report) {
                return Ok(Err(d));
            }
        }
        let tick = plant.tick();
        let step = plant.step();
        let flags = u32::from(step.failsafe_engaged) | (u32::from(step.failsafe_released) << 1);
        let recorded_flags = events
            .next_if(|e| e.kind == EVENT_STEP && e.tick == tick)
            .map_or(0, |e| e.failsafe);
        if flags != recorded_flags {
            return Ok(Err(diverge(
                i,
                tick,
                "failsafe (bit 0 engaged, bit 1 released)",
                recorded_flags,
                flags,
            )));
        }
    }
    for e in events {
        if e.kind != EVENT_RECEIPT || e.tick < end {
            return Ok(Err(diverge(i, e.tick, "plant event", format!("{e:?}"), "not replayed")));
        }
        if let Err(d) = receive(&mut plant, e, report) {
            return Ok(Err(d));
        }
    }
    if !trajectory_kept {
        report.trajectory_not_kept += 1;
        return Ok(Ok(()));
    }
    // The trajectory, byte for byte.
    let path = dir.join(TRAJECTORY_FILE);
    let recorded_csv = read_text(&path)?;
    let replayed_csv = trajectory_csv(plant.log().rows());
    let columns: Vec<&str> = TRAJECTORY_HEADER.split(',').collect();
    let mut rec_lines = recorded_csv.lines();
    let mut rep_lines = replayed_csv.lines();
    let (_, _) = (rec_lines.next(), rep_lines.next());
    let mut tick = 0u64;
    loop {
        match (rec_lines.next(), rep_lines.next()) {
            (None, None) => break,
            (Some(a), Some(b)) if a == b => {}
            (Some(a), Some(b)) => {
                let (col, x, y) = a
                    .split(',')
                    .zip(b.split(','))
                    .enumerate()
                    .find(|(_, (x, y))| x != y)
                    .map(|(k, (x, y))| (columns.get(k).copied().unwrap_or("?"), x, y))
                    .unwrap_or(("row", a, b));
                return Ok(Err(diverge(i, tick, format!("trajectory {col}"), x, y)));
            }
            (a, b) => {
                return Ok(Err(diverge(
                    i,
                    tick,
                    "trajectory rows",
                    a.map_or("end", |_| "more"),
                    b.map_or("end", |_| "more"),
                )))
            }
        }
        tick += 1;
    }
    report.ticks += tick;
    Ok(Ok(()))
}
