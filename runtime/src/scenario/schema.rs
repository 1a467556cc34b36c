//! The serde types of a scenario file, one per TOML section. Every struct
//! refuses unknown keys (`deny_unknown_fields`), so a typo is an error that
//! names the key, not a silently ignored line.
//!
//! Defaults: a section whose every key is optional (`[graph]`, its node
//! tables, a trajectory axis) takes `#[serde(default)]` as a whole, from its
//! `Default` impl. A section that mixes required and optional keys
//! (`[control]`, `[trigger]`) keeps its defaults per field: a container
//! default would make the required keys (`policy`, `m_max`, ...) optional,
//! and a flattened defaulted sub-struct does not work with
//! `deny_unknown_fields`.

use serde::{Deserialize, Serialize};

/// Which trigger policy drives the sampler. With the `clap` feature it is
/// also the CLI's `--policy` value (the `value(help)` texts name the flags
/// where the doc comments name the TOML keys).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// The paper's Lyapunov self-trigger.
    SelfTriggered,
    /// Sample every `periodic_interval_ticks`.
    #[cfg_attr(feature = "clap", value(help = "Sample every --interval ticks"))]
    Periodic,
    /// Hold as long as the drift of the unmodelled acceleration keeps the
    /// error within `tol_pos_m` / `tol_att_rad` (beyond the paper).
    #[cfg_attr(
        feature = "clap",
        value(
            help = "Hold while the unmodelled acceleration's drift keeps the error within --tol-pos / --tol-att (beyond the paper)"
        )
    )]
    DriftRate,
    /// The paper's test, skipped (hold `m_max`) while `V < v_floor`.
    #[cfg_attr(
        feature = "clap",
        value(help = "The paper's test, skipped (hold M_max) while V < --v-floor")
    )]
    AbsoluteFloor,
    /// Drift estimate with uncertainty and a budget-bounded watchdog, error
    /// budget `tol_pos_m` / `tol_att_rad`, hold capped by `m_max`; its other
    /// constants frozen on training seeds (`selftrig_scheduler::adaptive`).
    #[cfg_attr(
        feature = "clap",
        value(
            help = "Drift estimate with uncertainty: holds while the predicted error stays within the budget --tol-pos / --tol-att, at most --m-max (recommended)"
        )
    )]
    Adaptive,
}

impl PolicyKind {
    /// The name used in scenario files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::SelfTriggered => "self-triggered",
            PolicyKind::Periodic => "periodic",
            PolicyKind::DriftRate => "drift-rate",
            PolicyKind::AbsoluteFloor => "absolute-floor",
            PolicyKind::Adaptive => "adaptive",
        }
    }
}

/// The design reference V_b of the self-trigger, without its lambda (the
/// scheduler's `Reference` carries it; pure, no serde).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ReferenceKind {
    /// V_b(i) = V(xi_k) exp(-lambda i dT); needs `lambda`.
    #[cfg_attr(feature = "clap", value(help = "V_b(i) = V(xi_k) exp(-lambda i dT); needs --lambda"))]
    Exp,
    /// V_b along the continuous closed loop (eq. 25).
    Cl,
}

/// How m_k is read off the predicted sigma sequence. The scheduler's `Rule`
/// is the same choice; it stays a second type because the scheduler crate is
/// pure (no serde, no clap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum RuleKind {
    /// Largest i with sigma_j <= 0 for every j <= i.
    First,
    /// Eq. 27 as printed: max{i : sigma_i <= 0}.
    Literal,
}

/// How the force varies over the open-loop interval. The controller's
/// `Actuation` is the same choice; it stays a second type because the
/// controller crate is pure (no serde, no clap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ActuationKind {
    /// Hold one force for the whole open-loop interval (the paper).
    Hold,
    /// One force per tick, feedforward along the reference (default).
    Horizon,
}

/// Which instant of each tick the controller designs the tick's force for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum DesignKind {
    /// The paper's zero-order hold: the force is designed for the tick's
    /// start (the half-tick lag of a body-frame force held while the body
    /// turns stays as an error floor).
    Paper,
    /// Each tick's force is designed for the tick's middle (default; see
    /// the controller's `IndiConfig::mid_tick`).
    #[default]
    MidTick,
}

/// `[control]`: the INDI controller.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSection {
    /// Control tick dT, s.
    pub dt_s: f64,
    /// Per channel: nu = y_ddot_d + k\[0\] e + k\[1\] e_dot; both negative.
    pub gains: [f64; 2],
    /// Force over the open-loop interval.
    pub actuation: ActuationKind,
    /// The instant of each tick the force is designed for [default: mid-tick].
    #[serde(default)]
    pub design: DesignKind,
    /// Refuse to invert B(x) when |q0| is below this (det B is proportional to q0).
    #[serde(default = "default_min_abs_q0")]
    pub min_abs_q0: f64,
}

/// Default of `control.min_abs_q0`.
pub const DEFAULT_MIN_ABS_Q0: f64 = 0.05;

/// `[trigger]`: the trigger policy and its parameters.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TriggerSection {
    /// Which policy decides the holds.
    pub policy: PolicyKind,
    /// Design reference V_b of the self-trigger.
    pub reference: ReferenceKind,
    /// Decay rate of V for the `exp` reference, 1/s.
    #[serde(default)]
    pub lambda: Option<f64>,
    /// Longest open-loop interval, ticks.
    pub m_max: usize,
    /// How m_k is read off the sigma sequence.
    pub rule: RuleKind,
    /// Periodic policy: the interval, ticks.
    #[serde(default = "default_periodic_interval_ticks")]
    pub periodic_interval_ticks: usize,
    /// Drift-rate policy: position error tolerance, m.
    #[serde(default = "default_tol_pos_m")]
    pub tol_pos_m: f64,
    /// Drift-rate policy: attitude error tolerance, rad.
    #[serde(default = "default_tol_att_rad")]
    pub tol_att_rad: f64,
    /// Drift-rate policy: decay time of the held drift-rate peak, s (0: none).
    #[serde(default = "default_drift_memory_s")]
    pub drift_memory_s: f64,
    /// Absolute-floor policy: below this V the paper's test is skipped.
    #[serde(default = "default_v_floor")]
    pub v_floor: f64,
}

/// Default of `trigger.periodic_interval_ticks`: every tick.
pub const DEFAULT_PERIODIC_INTERVAL_TICKS: usize = 1;
/// Default drift-rate position tolerance, m: the best on `paper-helix` in
/// `selftrig sweep` (its intra-tick residual alone uses 3 mm of the budget,
/// see `selftrig_scheduler::drift`). The gust scenarios set their own.
pub const DEFAULT_TOL_POS_M: f64 = 0.016;
/// Default drift-rate attitude tolerance, rad (see [`DEFAULT_TOL_POS_M`]).
pub const DEFAULT_TOL_ATT_RAD: f64 = 0.012;
/// Default decay time of the drift-rate peak, s.
pub const DEFAULT_DRIFT_MEMORY_S: f64 = 0.0;
/// Default V floor of the absolute-floor policy (about a 2 mm error on one channel).
pub const DEFAULT_V_FLOOR: f64 = 5e-6;

// serde's per-field `default = "..."` takes a function path, not a constant:
// these name the constants above, which are the values. `PolicySpec` (the
// node config's copy of the trigger settings) uses them too.
fn default_min_abs_q0() -> f64 {
    DEFAULT_MIN_ABS_Q0
}
fn default_periodic_interval_ticks() -> usize {
    DEFAULT_PERIODIC_INTERVAL_TICKS
}
pub(crate) fn default_tol_pos_m() -> f64 {
    DEFAULT_TOL_POS_M
}
pub(crate) fn default_tol_att_rad() -> f64 {
    DEFAULT_TOL_ATT_RAD
}
pub(crate) fn default_drift_memory_s() -> f64 {
    DEFAULT_DRIFT_MEMORY_S
}
pub(crate) fn default_v_floor() -> f64 {
    DEFAULT_V_FLOOR
}

/// `[nominal]`: the vehicle the controller believes it flies.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalSection {
    /// Mass, kg.
    pub mass: f64,
    /// Diagonal of the inertia matrix, kg m^2.
    pub inertia_diag: [f64; 3],
    /// Rotor arm length, m.
    pub arm: f64,
}

/// `[plant]`: the vehicle actually flown, and its integration step.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// RK4 step, s; divides `control.dt_s` into whole steps.
    pub step_s: f64,
    /// Mass before the perturbation, kg.
    pub mass: f64,
    /// Diagonal of the inertia matrix before the perturbation, kg m^2.
    pub inertia_diag: [f64; 3],
    /// Rotor arm length, m.
    pub arm: f64,
    /// Linear drag, diagonal (docs/design.md, "Vehicle model"); 0 when absent.
    #[serde(default)]
    pub drag_force_diag: [f64; 3],
    /// Rotational drag, diagonal; 0 when absent.
    #[serde(default)]
    pub drag_torque_diag: [f64; 3],
    /// Constant body torque, N m; 0 when absent.
    #[serde(default)]
    pub offset_torque: [f64; 3],
    /// Start position; the reference's p_d(0) when absent.
    #[serde(default)]
    pub initial_position: Option<[f64; 3]>,
}

/// `perturbation.mass`: m(t) = offset + amplitude sin(frequency t) after the onset.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MassSection {
    /// Mean mass, kg.
    pub offset: f64,
    /// Amplitude of the mass oscillation, kg.
    pub amplitude: f64,
    /// Angular frequency, rad/s.
    pub frequency: f64,
}

/// `perturbation.disturbance`: a sinusoidal unmodelled acceleration.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SinusoidSection {
    /// Amplitude, m/s^2 on v_dot and rad/s^2 on Omega_dot.
    pub amplitude: f64,
    /// Angular frequency, rad/s.
    pub frequency: f64,
}

/// `[perturbation]`: what changes at the onset time.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerturbationSection {
    /// When the changes start, s.
    pub onset_s: f64,
    /// Time-varying mass after the onset; unchanged when absent.
    #[serde(default)]
    pub mass: Option<MassSection>,
    /// Inertia diagonal after the onset, kg m^2; unchanged when absent.
    #[serde(default)]
    pub inertia_diag: Option<[f64; 3]>,
    /// Disturbance after the onset; none when absent.
    #[serde(default)]
    pub disturbance: Option<SinusoidSection>,
}

/// One `[[gust]]`: a half-sine burst of unmodelled acceleration.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GustSection {
    /// Start time, s.
    pub start_s: f64,
    /// Length of the half sine, s.
    pub duration_s: f64,
    /// Peak angular acceleration added to Omega_dot, rad/s^2.
    #[serde(default)]
    pub angular: [f64; 3],
    /// Peak linear acceleration added to v_dot, m/s^2.
    #[serde(default)]
    pub linear: [f64; 3],
}

/// `trajectory.x|y|z`: offset + rate t + amplitude sin(frequency t + phase);
/// every key defaults to 0.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AxisSection {
    /// Constant part, m.
    pub offset: f64,
    /// Constant drift, m/s.
    pub rate: f64,
    /// Sinusoid amplitude, m.
    pub amplitude: f64,
    /// Sinusoid angular frequency, rad/s.
    pub frequency: f64,
    /// Sinusoid phase, rad.
    pub phase: f64,
}

/// `trajectory.attitude`: a rotation about one fixed axis by
/// offset + amplitude sin(frequency t + phase).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeSection {
    /// Rotation axis (normalised when used); nonzero.
    pub axis: [f64; 3],
    /// Constant angle, rad.
    #[serde(default)]
    pub offset: f64,
    /// Sinusoid amplitude, rad.
    #[serde(default)]
    pub amplitude: f64,
    /// Sinusoid angular frequency, rad/s.
    #[serde(default)]
    pub frequency: f64,
    /// Sinusoid phase, rad.
    #[serde(default)]
    pub phase: f64,
}

/// `[trajectory]`: the reference the vehicle follows.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectorySection {
    /// Position along x; 0 when absent.
    #[serde(default)]
    pub x: AxisSection,
    /// Position along y; 0 when absent.
    #[serde(default)]
    pub y: AxisSection,
    /// Position along z; 0 when absent.
    #[serde(default)]
    pub z: AxisSection,
    /// Attitude reference.
    pub attitude: AttitudeSection,
}

/// Shortest `graph.hang_timeout_s`: four heartbeat periods. Every node
/// prints a line at least every 250 ms while its loop turns
/// (`ipc::lifecycle::HEARTBEAT_NS`), and the launcher stamps each line on
/// arrival; a node is judged hung only after it missed three heartbeats in
/// a row and most of a fourth, so one heartbeat delayed by load is not a hang.
pub const MIN_HANG_TIMEOUT_S: f64 = 1.0;

/// What the supervisor does when a sampler or controller process fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// A failed node ends the run.
    Never,
    /// Restart the failed node, with backoff, at most `max_restarts` times.
    OnFailure,
}

/// What the plant does with a command that arrives after its whole horizon
/// (late: the link or the controller delayed it past its last tick).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum LateCommands {
    /// Refuse it as stale: its forces are all for ticks that have passed.
    #[default]
    Refuse,
    /// Take it while the plant would still hold (within the failsafe grace
    /// after its horizon): the freshest late command's last force is a
    /// better hold than an older command's.
    Hold,
}

impl LateCommands {
    /// The name used in scenario files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LateCommands::Refuse => "refuse",
            LateCommands::Hold => "hold",
        }
    }
}

/// Real-time requests for one node; absent fields take the CLI's defaults.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NodeRtSection {
    /// CPU to pin the node to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority, 1..=98.
    pub fifo_priority: Option<u8>,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// `[graph]`: how the process graph runs. Every key is optional; the
/// defaults are [`GraphSection::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphSection {
    /// What happens when a sampler or controller fails [default: on-failure].
    pub restart: RestartPolicy,
    /// Most restarts of one node in a run [default: 5].
    pub max_restarts: u32,
    /// Wait before the first restart; doubled for each further one [default: 0.01 s].
    pub restart_backoff_s: f64,
    /// How long past its horizon the plant holds the last force before the
    /// failsafe [default: 0.02 s].
    pub failsafe_grace_s: f64,
    /// Rate damping of the failsafe torque, 1/s [default: 4].
    pub failsafe_rate_damping: f64,
    /// A command that arrives after its whole horizon: refused, or taken
    /// within the grace as the hold [default: refuse].
    pub late_commands: LateCommands,
    /// Samples older than this when the controller sees them are refused
    /// (wall clock) [default: 0.01 s].
    pub max_sample_age_s: f64,
    /// The sampler's first read, s after the start, before the failsafe
    /// grace ends: until its first command the vehicle holds the force that
    /// hovers it at its initial state, as one already flying under its
    /// last hold would. The loops of one graph each get their own
    /// (`--loops-seed`), so that they do not all sample at the same ticks
    /// [default: 0].
    #[serde(skip_serializing_if = "is_zero")]
    pub first_read_s: f64,
    /// A node silent (no heartbeat) this long counts as hung and is killed [default: 2 s].
    pub hang_timeout_s: f64,
    /// Modelled delay from a sample to its command taking effect, us: sim
    /// clock and `selftrig sim` only (in real time the delay is the real one,
    /// measured). 0 = at once [default: 0].
    pub command_latency_us: f64,
    /// An injected fault counts as detected only by a sign of it within this
    /// long after its injection [default: 1 s].
    pub fault_detect_within_s: f64,
    /// `[graph.plant]`: the plant's CPU and priority.
    pub plant: NodeRtSection,
    /// `[graph.sampler]`: the sampler's CPU and priority.
    pub sampler: NodeRtSection,
    /// `[graph.controller]`: the controller's CPU and priority.
    pub controller: NodeRtSection,
}

impl Default for GraphSection {
    fn default() -> Self {
        Self {
            restart: RestartPolicy::OnFailure,
            max_restarts: 5,
            restart_backoff_s: 0.01,
            failsafe_grace_s: 0.02,
            failsafe_rate_damping: 4.0,
            late_commands: LateCommands::Refuse,
            max_sample_age_s: 0.01,
            first_read_s: 0.0,
            hang_timeout_s: 2.0,
            command_latency_us: 0.0,
            fault_detect_within_s: 1.0,
            plant: NodeRtSection::default(),
            sampler: NodeRtSection::default(),
            controller: NodeRtSection::default(),
        }
    }
}

/// A whole scenario, as written in TOML.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (an embedded scenario's is the one it is loaded by).
    pub name: String,
    /// One line on what the scenario is for.
    #[serde(default)]
    pub description: String,
    /// Length of the run, s.
    pub duration_s: f64,
    /// Start of the steady-state error window [settle_s, onset_s), s.
    pub settle_s: f64,
    /// `[control]`.
    pub control: ControlSection,
    /// `[trigger]`.
    pub trigger: TriggerSection,
    /// `[nominal]`.
    pub nominal: NominalSection,
    /// `[plant]`.
    pub plant: PlantSection,
    /// `[perturbation]`.
    pub perturbation: PerturbationSection,
    /// `[[gust]]` tables, in file order.
    #[serde(default, rename = "gust")]
    pub gusts: Vec<GustSection>,
    /// `[trajectory]`.
    pub trajectory: TrajectorySection,
    /// How the process graph runs: supervision, failsafe, real-time setup.
    #[serde(default)]
    pub graph: GraphSection,
    /// Where it came from, for error messages (a path or `<embedded NAME>`).
    #[serde(skip)]
    pub source_name: String,
    /// The TOML text it was parsed from (error lines are looked up in it).
    #[serde(skip)]
    pub(super) source_text: String,
}
