//! `selftrig soak`: run the graph for a long time, optionally under random
//! faults, and check every few seconds that it stays healthy: tracking error
//! bounded, no message lost beyond injected faults, memory, file descriptors
//! and iceoryx2 resources flat. Exits non-zero naming the failed check.

use super::common::{CliError, LoopsArg, PolicyOpts, ScenarioArg};
use super::run::{probe_machine, rt_requests_for, ClockArg, ProbeArgs, RtArgs};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use selftrig_runtime::control::{FromNode, Heartbeat as HeartbeatLine};
use selftrig_runtime::ipc::{Clock, Role, WaitMode};
use selftrig_runtime::launch::{launch_observed, Fault, FaultKind, GraphStatus, LaunchSpec, Observer};
use selftrig_runtime::scenario::Scenario;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FaultsArg {
    /// No faults: every message must arrive.
    None,
    /// A random fault every 8-20 s (kill, stall, drop, NaN), from --seed.
    Random,
}

#[derive(Debug, Clone, Args)]
#[command(after_help = "\
Checks, every --check-every seconds (the first check sets the baselines):
  tracking   worst position error of the interval below --max-pos-err
  messages   no command lost, duplicated or corrupt unless a fault was injected
             in the interval (or the 2 s before); late (stale) commands are
             deadline misses, logged but not failed
  memory     each node's RSS within 8 MiB + 20 % of its baseline
  fds        each node's open file descriptors within 8 of its baseline
  iceoryx2   the run's services and nodes stay as many as at the start

Examples:
  selftrig soak --duration 60
  selftrig soak --duration 600 --faults random --seed 7")]
pub struct SoakArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    #[command(flatten)]
    pub policy: PolicyOpts,
    #[command(flatten)]
    pub loops: LoopsArg,
    /// How long to run, seconds.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    #[arg(long, value_enum, default_value = "wall")]
    pub clock: ClockArg,
    #[arg(long, value_enum, default_value = "none")]
    pub faults: FaultsArg,
    /// Seed of the random fault schedule.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seconds between health checks.
    #[arg(long, default_value_t = 5.0)]
    pub check_every: f64,
    /// Worst position error allowed in any interval, m.
    #[arg(long, default_value_t = 1.0)]
    pub max_pos_err: f64,
    #[command(flatten)]
    pub rt: RtArgs,
    #[command(flatten)]
    pub probe: ProbeArgs,
    /// Soak directory [default: runs/soak-<unix time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Do not record the soak (by default its messages and the plant's
    /// receipts go to DIR/record/, kept when the soak fails, for `selftrig
    /// replay DIR`; about 1.7 MB per loop and second).
    #[arg(long)]
    pub no_record: bool,
}

/// The random fault schedule: one fault every 8-20 s, none in the first and
/// last 3 s.
pub fn random_faults(duration_s: f64, seed: u64) -> Vec<Fault> {
    let mut rng = fastrand::Rng::with_seed(seed);
    let mut faults = Vec::new();
    let mut t = 3.0 + rng.f64() * 5.0;
    while t < duration_s - 3.0 {
        let kind = match rng.usize(0..5) {
            0 => FaultKind::Kill { node: Role::Controller },
            1 => FaultKind::Kill { node: Role::Sampler },
            2 => FaultKind::StallController { ms: 50 },
            3 => FaultKind::DropCommand,
            _ => FaultKind::NanSample,
        };
        faults.push(Fault { kind, at_s: t });
        t += 8.0 + rng.f64() * 12.0;
    }
    faults
}

#[derive(Debug, Default, Clone, Copy)]
struct ProcSample {
    rss_kib: u64,
    fds: u64,
}

fn proc_sample(pid: u32) -> Option<ProcSample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kib = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some(ProcSample { rss_kib, fds })
}

struct SoakMonitor {
    check_every: f64,
    max_pos_err: f64,
    next_check: f64,
    interval_pos: f64,
    interval_att: f64,
    integrity_faults: u64,
    late_commands: u64,
    faults_at_last_check: u64,
    latency: Option<(u64, u64, u64, u64)>,
    baselines: BTreeMap<(String, u32), ProcSample>,
    iox_baseline: Option<(usize, usize)>,
    csv: String,
    checks: u64,
    bar: ProgressBar,
    duration: f64,
}

impl SoakMonitor {
    fn check(&mut self, s: &GraphStatus) -> Result<(), String> {
        let t = s.elapsed_s;
        // tracking
        if self.interval_pos > self.max_pos_err {
            return Err(format!(
                "check `tracking` failed at {t:.1} s: position error {:.3} m > {} m",
                self.interval_pos, self.max_pos_err
            ));
        }
        // messages
        let recent_fault = s
            .faults_injected
            .iter()
            .any(|f| f.injected_at_s >= t - self.check_every - 2.0);
        if self.integrity_faults > self.faults_at_last_check && !recent_fault {
            return Err(format!(
                "check `messages` failed at {t:.1} s: {} commands lost or corrupt without an injected fault",
                self.integrity_faults - self.faults_at_last_check
            ));
        }
        // memory and fds, per live process (a restarted one gets a new baseline)
        let mut cells = Vec::new();
        for (role, pid) in &s.pids {
            let Some(now) = proc_sample(*pid) else { continue };
            let base = *self.baselines.entry((role.to_string(), *pid)).or_insert(now);
            if now.rss_kib > base.rss_kib + 8192 + base.rss_kib / 5 {
                return Err(format!(
                    "check `memory` failed at {t:.1} s: {role} RSS grew from {} to {} KiB",
                    base.rss_kib, now.rss_kib
                ));
            }
            if now.fds > base.fds + 8 {
                return Err(format!(
                    "check `fds` failed at {t:.1} s: {role} open fds grew from {} to {}",
                    base.fds, now.fds
                ));
            }
            cells.push(format!("{role}={}KiB/{}fds", now.rss_kib, now.fds));
        }
        // iceoryx2 resources of the run
        let res = selftrig_runtime::ipc::run_resources(s.run_id)
            .map_err(|e| format!("check `iceoryx2` failed at {t:.1} s: {e}"))?;
        let services = res.iter().filter(|r| r.starts_with("service")).count();
        let nodes = res.iter().filter(|r| r.contains("node")).count();
        let (bs, bn) = *self.iox_baseline.get_or_insert((services, nodes));
        if services > bs || nodes > bn + 1 {
            return Err(format!(
                "check `iceoryx2` failed at {t:.1} s: {services} services / {nodes} nodes, started with {bs} / {bn}"
            ));
        }
        let (lc, l50, l99, lmax) = self.latency.unwrap_or_default();
        let restarts: u32 = s.restarts.values().sum();
        let _ = writeln!(
            self.csv,
            "{t:.1},{:.6},{:.6},{},{},{},{},{},{lc},{l50},{l99},{lmax},{restarts},{}",
            self.interval_pos,
            self.interval_att,
            self.integrity_faults,
            self.late_commands,
            s.faults_injected.len(),
            services,
            nodes,
            cells.join(";"),
        );
        self.bar.set_message(format!(
            "pos max {:.1} mm, e2e p99 {:.0} us, restarts {restarts}",
            self.interval_pos * 1e3,
            l99 as f64 * 1e-3
        ));
        self.faults_at_last_check = self.integrity_faults;
        self.interval_pos = 0.0;
        self.interval_att = 0.0;
        self.checks += 1;
        Ok(())
    }
}

impl Observer for SoakMonitor {
    fn progress(&mut self, f: f64) {
        self.bar.set_position((f * self.duration) as u64);
    }

    fn line(&mut self, role: Role, msg: &FromNode) {
        match (role, msg) {
            (Role::Plant, FromNode::Heartbeat(HeartbeatLine { plant: Some(h), .. })) => {
                self.interval_pos = self.interval_pos.max(h.max_pos_err_m);
                self.interval_att = self.interval_att.max(h.max_att_err_rad);
                self.integrity_faults = h.commands_lost_or_corrupt;
                self.late_commands = h.commands_late;
            }
            (Role::Plant, FromNode::Latency(l)) => {
                self.latency = Some((l.count, l.p50_ns, l.p99_ns, l.max_ns));
            }
            _ => {}
        }
    }

    fn poll(&mut self, s: &GraphStatus) -> Result<(), String> {
        if s.elapsed_s >= self.next_check {
            self.next_check = s.elapsed_s + self.check_every;
            self.check(s)?;
        }
        Ok(())
    }
}

pub fn run(a: SoakArgs) -> Result<ExitCode, CliError> {
    if !(a.duration.is_finite() && a.duration > 0.0) {
        return Err(CliError::Usage(format!(
            "invalid --duration {}: must be a positive number of seconds",
            a.duration
        )));
    }
    if !(a.check_every.is_finite() && a.check_every >= 0.5) {
        return Err(CliError::Usage(format!(
            "invalid --check-every {}: at least 0.5 s",
            a.check_every
        )));
    }
    let mut scenario = Scenario::load(&a.scenario.scenario)?;
    scenario.duration_s = a.duration;
    scenario.perturbation.onset_s = scenario.perturbation.onset_s.min(a.duration);
    scenario.settle_s = scenario.settle_s.min(0.5 * a.duration);
    scenario.validate()?;
    let policy = a.policy.resolve(&scenario)?;
    let clock: Clock = a.clock.into();
    let faults = match a.faults {
        FaultsArg::None => Vec::new(),
        FaultsArg::Random => random_faults(a.duration, a.seed),
    };
    // Every injected kill is a restart the soak asks for: the cap is for
    // failures beyond those.
    let kills = faults
        .iter()
        .filter(|f| matches!(f.kind, FaultKind::Kill { .. }))
        .count() as u32;
    scenario.graph.max_restarts = scenario.graph.max_restarts.saturating_add(kills);
    let dir = a.out.clone().unwrap_or_else(|| super::common::default_out_dir("soak"));
    let rt = rt_requests_for(&a.rt, &scenario.graph, clock, WaitMode::Block)?;
    let probe_for = a.probe.duration()?;
    // The floor of the machine, measured before the graph starts.
    let machine = if clock == Clock::Wall && !a.probe.no_probe {
        Some(probe_machine(&rt, scenario.control.dt_s, probe_for)?)
    } else {
        None
    };
    let machine_line = machine.map(|m| m.describe());
    let spec = LaunchSpec {
        scenario: scenario.clone(),
        policy,
        clock,
        wait: WaitMode::Block,
        rt,
        out_dir: dir.clone(),
        exe: std::env::current_exe().map_err(CliError::io("locating the selftrig binary"))?,
        faults: faults.clone(),
        record_trajectory: false,
        record: !a.no_record,
        machine,
        loops: a.loops.spec()?,
        link: None,
    };
    let bar = ProgressBar::new(a.duration as u64);
    bar.set_style(
        ProgressStyle::with_template("soak [{bar:40}] {pos}/{len} s  {msg}")
            .expect("static template")
            .progress_chars("=> "),
    );
    let mut monitor = SoakMonitor {
        check_every: a.check_every,
        max_pos_err: a.max_pos_err,
        next_check: a.check_every,
        interval_pos: 0.0,
        interval_att: 0.0,
        integrity_faults: 0,
        late_commands: 0,
        faults_at_last_check: 0,
        latency: None,
        baselines: BTreeMap::new(),
        iox_baseline: None,
        csv: String::from("t_s,pos_max_m,att_max_rad,commands_lost,commands_late,faults_injected,iox_services,iox_nodes,lat_count,e2e_p50_ns,e2e_p99_ns,e2e_max_ns,restarts,processes\n"),
        checks: 0,
        bar: bar.clone(),
        duration: a.duration,
    };
    std::fs::create_dir_all(&dir).map_err(CliError::io(format!("creating {}", dir.display())))?;
    let result = launch_observed(&spec, &mut monitor);
    bar.finish_and_clear();
    let _ = std::fs::write(dir.join("soak.csv"), &monitor.csv);
    let mut report = String::new();
    let _ = writeln!(
        report,
        "soak: {} s, clock {}, policy {}, faults {:?} (seed {})",
        a.duration,
        clock.name(),
        policy.label(),
        a.faults,
        a.seed
    );
    let _ = writeln!(
        report,
        "health checks passed: {} (every {} s), log: {}",
        monitor.checks,
        a.check_every,
        dir.join("soak.csv").display()
    );
    // Every injected fault must have been noticed in time: a fault nobody
    // saw is a failed soak, whatever else went well.
    let result = result.map_err(|e| e.to_string()).and_then(|out| {
        let undetected: Vec<String> = out
            .summary
            .facts
            .faults
            .iter()
            .filter(|f| f.detected_at_s.is_none())
            .map(|f| format!("{} at {:.1} s", f.fault, f.injected_at_s))
            .collect();
        if undetected.is_empty() {
            Ok(out)
        } else {
            Err(format!(
                "check `fault detection` failed: {} of {} injected faults not detected within {} s: {}",
                undetected.len(),
                faults.len(),
                scenario.graph.fault_detect_within_s,
                undetected.join(", ")
            ))
        }
    });
    let status = match &result {
        Ok(out) => {
            let (s, g) = (&out.summary.core, &out.summary.facts);
            let _ = writeln!(report, "result: PASS");
            let _ = writeln!(
                report,
                "samples {}  bounded {}  pos max {:.1} mm  pos rms {:.2} mm",
                s.samples,
                s.bounded,
                s.all.pos_max_m * 1e3,
                s.all.pos_rms_m * 1e3
            );
            let _ = writeln!(
                report,
                "faults injected {}  restarts {}  failsafe engagements {} ({:.3} s in all)",
                faults.len(),
                serde_json::to_string(&g.restarts).unwrap_or_default(),
                g.failsafe.engagements,
                g.failsafe.total_s
            );
            let detected = g.faults.iter().filter(|f| f.detected_at_s.is_some()).count();
            let _ = writeln!(report, "faults detected {detected}/{}", faults.len());
            let _ = writeln!(
                report,
                "integrity {}",
                serde_json::to_string(&g.integrity).unwrap_or_default()
            );
            if let Some(e2e) = g.latency_ns.get("e2e") {
                let _ = writeln!(
                    report,
                    "e2e latency p50 {} ns  p99 {} ns  max {} ns",
                    e2e.p50, e2e.p99, e2e.max
                );
            }
            if let Some(m) = &machine_line {
                let _ = writeln!(report, "{m}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            let _ = writeln!(report, "result: FAIL: {e}");
            ExitCode::from(1)
        }
    };
    print!("{report}");
    let _ = std::fs::write(dir.join("soak-report.txt"), &report);
    Ok(status)
}
