//! Options shared by several subcommands, and the CLI's error type.

use clap::Args;
use selftrig_runtime::loops::LoopSpec;
// The enum-valued options (--policy, --reference, --rule, --actuation, --design) parse
// straight into the scenario's enums: they derive `clap::ValueEnum` under
// the runtime's `clap` feature, so there is no CLI copy of them.
use selftrig_runtime::policy::{PolicyError, PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{
    ActuationKind, DesignKind, LateCommands, PolicyKind, ReferenceKind, RuleKind, Scenario, ScenarioError,
    DEFAULT_SCENARIO, MAX_DURATION_S, MAX_RECORDED_TICKS,
};

/// Every failure the CLI reports: one line, and an exit code (2 for bad input).
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Run(String),
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Scenario(_) | CliError::Policy(_) | CliError::Usage(_) => 2,
            CliError::Run(_) | CliError::Io { .. } => 1,
        }
    }

    pub fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> CliError {
        let context = context.into();
        move |source| CliError::Io { context, source }
    }
}

/// `--scenario`: an embedded name or a TOML file.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArg {
    /// Embedded scenario name (paper-helix, paper-printed, gusty-hover, gusty-slow-helix) or a TOML file.
    #[arg(long, short = 's', default_value = DEFAULT_SCENARIO, value_name = "NAME|FILE")]
    pub scenario: String,
}

/// The trigger-design options.
#[derive(Debug, Clone, Default, Args)]
pub struct DesignOpts {
    /// Design reference V_b [default: the scenario's, cl].
    #[arg(long, value_enum)]
    pub reference: Option<ReferenceKind>,
    /// Decay rate of V for --reference exp, 1/s (lambda_o = 0.8826 for the paper's K).
    #[arg(long)]
    pub lambda: Option<f64>,
    /// Longest open-loop interval in ticks [default: the scenario's, 10].
    #[arg(long)]
    pub m_max: Option<usize>,
}

/// Policy selection on top of the design options.
#[derive(Debug, Clone, Default, Args)]
pub struct PolicyOpts {
    /// Trigger policy [default: the scenario's, self-triggered].
    #[arg(long, value_enum)]
    pub policy: Option<PolicyKind>,
    #[command(flatten)]
    pub design: DesignOpts,
    /// How m_k is read off the sigma sequence [default: first].
    #[arg(long, value_enum)]
    pub rule: Option<RuleKind>,
    /// Interval of --policy periodic, in ticks [default: 1, i.e. 2 ms].
    #[arg(long, value_name = "TICKS")]
    pub interval: Option<usize>,
    /// Position tolerance of --policy drift-rate, m [default: the scenario's, else 0.016].
    #[arg(long, value_name = "M")]
    pub tol_pos: Option<f64>,
    /// Attitude tolerance of --policy drift-rate, rad [default: the scenario's, else 0.012].
    #[arg(long, value_name = "RAD")]
    pub tol_att: Option<f64>,
    /// Decay time of the drift-rate peak estimate, s; 0 keeps no memory [default: 0].
    #[arg(long, value_name = "S")]
    pub drift_memory: Option<f64>,
    /// V below which --policy absolute-floor skips the paper's test [default: 5e-6].
    #[arg(long, value_name = "V")]
    pub v_floor: Option<f64>,
    /// Command forces for at least this many ticks, however soon the next
    /// sample is (0: the hold). A command delayed past its first tick by a
    /// network still has ticks to play [default: 0].
    #[arg(long, value_name = "TICKS")]
    pub horizon: Option<usize>,
    /// Share of a hold (0-0.5) a loop may give up so that its next read
    /// falls on the tick the fewest other loops of the graph read at: any
    /// shorter hold is as safe, and loops that share a computer stay out of
    /// phase. Costs at most that share more samples; matters with --loops
    /// [default: 0, the hold as the policy decides it].
    #[arg(long, value_name = "SHARE")]
    pub spread: Option<f64>,
    /// --policy adaptive's watchdog from the largest acceleration to expect
    /// unseen, m/s^2: quiet holds of sqrt(2 tol-pos / A), up to --m-max
    /// (0.8 is the eval families' largest gust) [default: the onset-jerk
    /// rule, at most 20 ms].
    #[arg(long, value_name = "A")]
    pub watch_accel: Option<f64>,
}

impl PolicyOpts {
    pub fn overrides(&self) -> PolicyOverrides {
        PolicyOverrides {
            kind: self.policy,
            reference: self.design.reference,
            lambda: self.design.lambda,
            m_max: self.design.m_max,
            rule: self.rule,
            interval_ticks: self.interval,
            tol_pos_m: self.tol_pos,
            tol_att_rad: self.tol_att,
            drift_memory_s: self.drift_memory,
            v_floor: self.v_floor,
            horizon_ticks: self.horizon,
            spread_share: self.spread,
            watch_accel_mps2: self.watch_accel,
        }
    }

    pub fn resolve(&self, scenario: &Scenario) -> Result<PolicySpec, CliError> {
        Ok(PolicySpec::resolve(scenario, &self.overrides())?)
    }
}

/// The closed loop that `sim` and `run` execute: the scenario, the trigger
/// policy, and the run's overrides of the scenario. (`soak` flattens
/// [`ScenarioArg`] and [`PolicyOpts`] alone: its `--duration` has its own
/// default and no recorded-ticks limit, and it has no `--actuation`.)
#[derive(Debug, Clone, Args)]
pub struct LoopOpts {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    #[command(flatten)]
    pub policy: PolicyOpts,
    #[command(flatten)]
    pub control: ControlArgs,
    /// Run length in seconds [default: the scenario's, 20].
    #[arg(long)]
    pub duration: Option<f64>,
    /// What the plant does with a command that arrives after its whole
    /// horizon: refuse it as stale, or take it within the failsafe grace as
    /// the hold [default: the scenario's `graph.late_commands`, refuse].
    #[arg(long, value_enum, value_name = "RULE")]
    pub late_commands: Option<LateCommands>,
    #[command(flatten)]
    pub latency: LatencyModelArg,
    #[command(flatten)]
    pub loops: LoopsArg,
}

/// `--actuation` and `--design`: the run's overrides of `[control]`.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct ControlArgs {
    /// Actuation mode [default: the scenario's, horizon].
    #[arg(long, value_enum)]
    pub actuation: Option<ActuationKind>,
    /// The instant of each tick the force is designed for: `paper` (the
    /// tick's start, the paper's zero-order hold) or `mid-tick` [default:
    /// the scenario's, mid-tick].
    #[arg(long, value_enum)]
    pub design: Option<DesignKind>,
}

/// `--loops N [--loops-seed S]`: several independent vehicles in one graph.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct LoopsArg {
    /// Independent control loops (vehicles) the graph hosts, 1 to 512: the
    /// plant process simulates all of them, the sampler serves all their
    /// sensor streams, the controller runs all their control laws; records
    /// per loop in DIR/loop<i>/ and one summary.json over all [default: 1].
    #[arg(long, value_name = "N")]
    pub loops: Option<u64>,
    /// Give loop i its own gusts: the scenario's, each moved by up to 0.5 s
    /// and scaled by 0.8-1.2, drawn from seed S+i (without it every loop
    /// flies the scenario as it is; a scenario without gusts is the same
    /// for every loop).
    #[arg(long, value_name = "S", requires = "loops")]
    pub loops_seed: Option<u64>,
}

impl LoopsArg {
    /// The loops, checked: one clear line naming the flag.
    pub fn spec(&self) -> Result<LoopSpec, CliError> {
        LoopSpec::new(self.loops.unwrap_or(1), self.loops_seed).map_err(|e| CliError::Usage(e.to_string()))
    }

    /// The loops of a run that records every tick of every loop: their rows
    /// together stay within what one recorded run may keep.
    pub fn recorded_spec(&self, scenario: &Scenario) -> Result<LoopSpec, CliError> {
        let spec = self.spec()?;
        let rows = scenario.ticks().saturating_mul(spec.count() as u64);
        if rows > MAX_RECORDED_TICKS {
            return Err(CliError::Usage(format!(
                "--loops {} x {} ticks = {rows} recorded rows, over the limit of {MAX_RECORDED_TICKS}; \
                 use fewer loops or a shorter --duration",
                spec.count(),
                scenario.ticks()
            )));
        }
        Ok(spec)
    }
}

impl LoopOpts {
    /// Load the scenario, apply `--actuation`, `--design`, `--duration` and
    /// `--command-latency-us` (`lockstep`: a sim-clock run, the only kind
    /// that models latency), resolve the policy, and warn when its design
    /// is degenerate.
    pub fn load(&self, lockstep: bool) -> Result<(Scenario, PolicySpec), CliError> {
        let mut scenario = Scenario::load(&self.scenario.scenario)?;
        apply_design(&mut scenario, self.control.design);
        apply_run_overrides(&mut scenario, self.control.actuation, self.duration)?;
        if let Some(rule) = self.late_commands {
            scenario.graph.late_commands = rule;
        }
        self.latency.apply(&mut scenario, lockstep)?;
        let policy = self.policy.resolve(&scenario)?;
        super::design::warn_if_degenerate(&scenario, &policy)?;
        Ok((scenario, policy))
    }
}

/// `--command-latency-us`: the modelled delay from a sample to its command
/// taking effect, for lockstep runs (`sim`, `run --clock sim`).
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct LatencyModelArg {
    /// Modelled delay from a sample to its command taking effect, us (sim
    /// clock only; wall clock has the real one) [default: the scenario's
    /// graph.command_latency_us, 0].
    #[arg(long, value_name = "US")]
    pub command_latency_us: Option<f64>,
}

impl LatencyModelArg {
    /// Set the scenario's modelled latency; refused in real time, where the
    /// latency is measured, not modelled.
    pub fn apply(&self, scenario: &mut Scenario, lockstep: bool) -> Result<(), CliError> {
        let Some(us) = self.command_latency_us else {
            return Ok(());
        };
        if !lockstep {
            return Err(CliError::Usage(
                "--command-latency-us models latency in sim clock; in wall clock the latency is real (use --clock sim)"
                    .into(),
            ));
        }
        scenario.graph.command_latency_us = us;
        scenario.validate()?;
        Ok(())
    }
}

/// `--duration` (or another option named `name`, in seconds): positive,
/// finite, at most `max`.
pub fn check_seconds(name: &str, v: f64, max: f64) -> Result<f64, CliError> {
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(v)
    } else {
        Err(CliError::Usage(format!(
            "invalid {name} {v}: must be a positive number of seconds, at most {max}"
        )))
    }
}

/// Apply `--design` to a loaded scenario (`sim`, `run`, `sweep`, `eval`).
pub fn apply_design(scenario: &mut Scenario, design: Option<DesignKind>) {
    if let Some(d) = design {
        scenario.control.design = d;
    }
}

/// Apply `--actuation` and `--duration` to a loaded scenario, re-validating,
/// for a command that records every tick (`sim`, `run`, `sweep`).
pub fn apply_run_overrides(
    scenario: &mut Scenario,
    actuation: Option<ActuationKind>,
    duration: Option<f64>,
) -> Result<(), CliError> {
    if let Some(a) = actuation {
        scenario.control.actuation = a;
    }
    if let Some(d) = duration {
        let d = check_seconds("--duration", d, MAX_DURATION_S)?;
        scenario.duration_s = d;
        // Keep the error windows inside a shortened run.
        scenario.settle_s = scenario.settle_s.min(0.5 * d);
        scenario.perturbation.onset_s = scenario.perturbation.onset_s.min(d);
    }
    scenario.validate()?;
    // The trajectory and sample logs are reserved up front, a row per tick.
    if scenario.ticks() > MAX_RECORDED_TICKS {
        return Err(CliError::Usage(format!(
            "invalid --duration / duration_s {} s: {} ticks, but a recorded run keeps a row per tick and is limited to \
             {MAX_RECORDED_TICKS} ticks ({} s at {} s per tick); use `selftrig soak` for longer runs",
            scenario.duration_s,
            scenario.ticks(),
            MAX_RECORDED_TICKS as f64 * scenario.control.dt_s,
            scenario.control.dt_s
        )));
    }
    Ok(())
}

/// `runs/<kind>-<unix time>`: where a command writes when `--out` is not given.
pub fn default_out_dir(kind: &str) -> std::path::PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    std::path::PathBuf::from("runs").join(format!("{kind}-{secs}"))
}
