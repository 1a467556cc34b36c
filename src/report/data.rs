//! What a run directory holds, read back for the report: summary.json, the
//! two CSV logs, the node configuration (scenario) and the hdrhistogram
//! interval logs, plus the Lyapunov function `V` recomputed along the logged
//! trajectory.

use super::ReportError;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use nalgebra::{Matrix2, Vector2, Vector3, Vector4};
use selftrig_runtime::latency::Percentiles;
use selftrig_runtime::rundir::{SAMPLES_FILE, SUMMARY_FILE, TRAJECTORY_FILE};
use selftrig_runtime::scenario::Scenario;
use selftrig_runtime::scenario::{PolicyKind, ReferenceKind, RuleKind};
use selftrig_runtime::summary::{GraphFacts, RunSummary, Summary};
use selftrig_scheduler::LinearDesign;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The node processes whose `<node>.hlog` a graph run writes.
pub const NODES: [&str; 3] = ["plant", "sampler", "controller"];

/// One run directory and its summary.
#[derive(Debug, Clone)]
pub struct Run {
    pub dir: PathBuf,
    pub summary: RunSummary,
    /// The scenario the run used: from node-config.json (graph runs) or by
    /// the summary's scenario name (embedded scenarios); `None` otherwise.
    pub scenario: Option<Scenario>,
}

impl Run {
    pub fn load(dir: &Path) -> Result<Self, ReportError> {
        let path = dir.join(SUMMARY_FILE);
        let text = std::fs::read_to_string(&path).map_err(ReportError::io(format!("reading {}", path.display())))?;
        let summary = RunSummary::parse(&text).map_err(|e| ReportError::Parse {
            path: path.clone(),
            detail: e.to_string(),
        })?;
        let scenario = scenario_of(dir, summary.core());
        Ok(Self {
            dir: dir.to_path_buf(),
            summary,
            scenario,
        })
    }

    /// Where its trajectory.csv and samples.csv are: the run directory, or
    /// for a graph of several loops its first loop's (`loop0/`), which the
    /// figures show.
    pub fn records_dir(&self) -> PathBuf {
        match self.graph() {
            Some(g) if !g.loops.is_empty() => self.dir.join("loop0"),
            _ => self.dir.clone(),
        }
    }

    /// What every run reports.
    pub fn core(&self) -> &Summary {
        self.summary.core()
    }

    /// What a graph run adds; `None` for an in-process run.
    pub fn graph(&self) -> Option<&GraphFacts> {
        self.summary.graph()
    }

    pub fn label(&self) -> &str {
        &self.core().label
    }

    /// The driver and clock, as the table prints it.
    pub fn clock(&self) -> &'static str {
        self.core().clock.name()
    }

    /// The names of the run directory's parent and of the directory itself
    /// (empty where absent), to tell runs with the same label apart.
    pub fn dir_names(&self) -> (String, String) {
        let name_of = |p: Option<&std::path::Path>| {
            p.and_then(|p| p.file_name())
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default()
        };
        (name_of(self.dir.parent()), name_of(Some(&self.dir)))
    }

    pub fn is_periodic(&self) -> bool {
        self.core().policy.kind == PolicyKind::Periodic
    }

    pub fn interval_ticks(&self) -> Option<u64> {
        self.is_periodic().then_some(self.core().policy.interval_ticks as u64)
    }

    /// The control tick in seconds: the scenario's, else duration / ticks.
    pub fn dt_s(&self) -> f64 {
        if let Some(s) = &self.scenario {
            return s.control.dt_s;
        }
        let c = self.core();
        if c.all.ticks > 0 {
            c.duration_s / c.all.ticks as f64
        } else {
            0.002
        }
    }

    /// Start of the perturbed window (the scenario's onset), if known.
    pub fn onset_s(&self) -> Option<f64> {
        self.scenario.as_ref().map(|s| s.perturbation.onset_s)
    }

    pub fn settle_s(&self) -> Option<f64> {
        self.scenario.as_ref().map(|s| s.settle_s)
    }

    /// The node interval logs present in the run directory.
    pub fn hlogs(&self) -> Vec<PathBuf> {
        NODES
            .iter()
            .map(|n| self.dir.join(format!("{n}.hlog")))
            .filter(|p| p.is_file())
            .collect()
    }

    /// A one-line description of the policy, e.g. `cl M_max 10 first`.
    pub fn policy_text(&self) -> String {
        let p = &self.core().policy;
        match p.kind {
            PolicyKind::Periodic => format!("periodic {} tick", p.interval_ticks),
            PolicyKind::SelfTriggered => {
                let r = match p.reference {
                    ReferenceKind::Exp => format!("exp:{}", p.lambda.unwrap_or(f64::NAN)),
                    ReferenceKind::Cl => "cl".to_string(),
                };
                let rule = match p.rule {
                    RuleKind::First => "first",
                    RuleKind::Literal => "literal",
                };
                format!("{r} M{} {rule}", p.m_max)
            }
            other => format!("{} M{}", other.name(), p.m_max),
        }
    }

    /// A latency histogram of a graph run, if it recorded any values.
    pub fn latency(&self, key: &str) -> Option<&Percentiles> {
        self.graph()?.latency_ns.get(key).filter(|p| p.count > 0)
    }
}

/// Goal of the graph's wake-up figures over the machine floor (issue 9).
pub const MACHINE_GOAL: f64 = 1.5;

/// The machine floor probed before a wall-clock run (summary.json
/// `machine`), and the graph's own wake-up figures over it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorRatios {
    pub floor_p50_ns: f64,
    pub floor_p99_ns: f64,
    /// `sampler_wakeup_lateness` p50, p99 over the floor's.
    pub sampler: [Option<f64>; 2],
    /// `plant_step_overrun` p50, p99 over the floor's.
    pub plant: [Option<f64>; 2],
}

impl FloorRatios {
    /// Every ratio known and within [`MACHINE_GOAL`].
    pub fn holds(&self) -> bool {
        self.sampler
            .iter()
            .chain(&self.plant)
            .all(|r| r.is_some_and(|r| r <= MACHINE_GOAL))
    }
}

impl Run {
    /// `None` when the run has no `machine` (sim clock, `--no-probe`).
    pub fn floor_ratios(&self) -> Option<FloorRatios> {
        let machine = self.graph()?.machine?;
        let (floor_p50_ns, floor_p99_ns) = (machine.p50_ns as f64, machine.p99_ns as f64);
        let over = |v: u64, floor: f64| (floor > 0.0).then(|| v as f64 / floor);
        let both = |key: &str| match self.latency(key) {
            Some(p) => [over(p.p50, floor_p50_ns), over(p.p99, floor_p99_ns)],
            None => [None, None],
        };
        Some(FloorRatios {
            floor_p50_ns,
            floor_p99_ns,
            sampler: both("sampler_wakeup_lateness"),
            plant: both("plant_step_overrun"),
        })
    }
}

fn read_json(path: &Path) -> Result<Value, ReportError> {
    let text = std::fs::read_to_string(path).map_err(ReportError::io(format!("reading {}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

fn scenario_of(dir: &Path, summary: &Summary) -> Option<Scenario> {
    let cfg = dir.join("node-config.json");
    if let Ok(v) = read_json(&cfg) {
        if let Some(text) = v["scenario_toml"].as_str() {
            if let Ok(s) = Scenario::parse(text, &cfg.display().to_string()) {
                return Some(s);
            }
        }
    }
    // An in-process run (`selftrig sim --out`) only names its scenario; an
    // embedded one can be loaded back. Its duration then comes from the run.
    let mut s = Scenario::load(&summary.scenario).ok()?;
    let d = summary.duration_s;
    if (d - s.duration_s).abs() > 1e-9 {
        s.duration_s = d;
        s.settle_s = s.settle_s.min(0.5 * d);
        s.perturbation.onset_s = s.perturbation.onset_s.min(d);
    }
    Some(s)
}

/// trajectory.csv as columns.
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    pub t: Vec<f64>,
    pub q: Vec<[f64; 4]>,
    pub w: Vec<[f64; 3]>,
    pub p: Vec<[f64; 3]>,
    pub v: Vec<[f64; 3]>,
    pub pd: Vec<[f64; 3]>,
    pub qd: Vec<[f64; 4]>,
    pub pos_err: Vec<f64>,
    pub att_err: Vec<f64>,
    pub sampled: Vec<bool>,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Reference velocity: central differences of `pd` (one-sided at the ends).
    pub fn ref_velocity(&self) -> Vec<[f64; 3]> {
        finite_difference(&self.t, &self.pd)
    }
}

fn finite_difference<const N: usize>(t: &[f64], x: &[[f64; N]]) -> Vec<[f64; N]> {
    let n = t.len();
    (0..n)
        .map(|i| {
            if n < 2 {
                return [0.0; N];
            }
            if n >= 3 && (i == 0 || i == n - 1) {
                // Second-order one-sided difference at the ends.
                // h is negative at the far end, which flips the stencil.
                let (a, b, c) = if i == 0 { (0, 1, 2) } else { (n - 1, n - 2, n - 3) };
                let h = 0.5 * (t[c] - t[a]);
                return std::array::from_fn(|j| {
                    if h != 0.0 {
                        (-3.0 * x[a][j] + 4.0 * x[b][j] - x[c][j]) / (2.0 * h)
                    } else {
                        0.0
                    }
                });
            }
            let (a, b) = if i == 0 {
                (0, 1)
            } else if i == n - 1 {
                (n - 2, n - 1)
            } else {
                (i - 1, i + 1)
            };
            let dt = t[b] - t[a];
            std::array::from_fn(|c| if dt > 0.0 { (x[b][c] - x[a][c]) / dt } else { 0.0 })
        })
        .collect()
}

/// One row of samples.csv: the runtime's own row type, read back.
pub use selftrig_runtime::record::SampleRow;

/// Split a CSV file into its header's column index and its data rows.
fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>), ReportError> {
    let text = std::fs::read_to_string(path).map_err(ReportError::io(format!("reading {}", path.display())))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let row: Result<Vec<f64>, _> = line.split(',').map(|s| s.trim().parse::<f64>()).collect();
        let row = row.map_err(|e| ReportError::Parse {
            path: path.to_path_buf(),
            detail: format!("line {}: {e}", i + 2),
        })?;
        if row.len() != header.len() {
            return Err(ReportError::Parse {
                path: path.to_path_buf(),
                detail: format!("line {}: {} fields, header has {}", i + 2, row.len(), header.len()),
            });
        }
        rows.push(row);
    }
    Ok((header, rows))
}

fn column(path: &Path, header: &[String], name: &str) -> Result<usize, ReportError> {
    header.iter().position(|h| h == name).ok_or_else(|| ReportError::Parse {
        path: path.to_path_buf(),
        detail: format!("no column {name}"),
    })
}

pub fn read_trajectory(dir: &Path) -> Result<Trajectory, ReportError> {
    let path = dir.join(TRAJECTORY_FILE);
    let (h, rows) = read_csv(&path)?;
    let col = |n: &str| column(&path, &h, n);
    let cols = |names: &[&str]| names.iter().map(|n| col(n)).collect::<Result<Vec<_>, _>>();
    let (t, q, w, p, v) = (
        col("t")?,
        cols(&["q0", "q1", "q2", "q3"])?,
        cols(&["wx", "wy", "wz"])?,
        cols(&["px", "py", "pz"])?,
        cols(&["vx", "vy", "vz"])?,
    );
    let (pd, qd) = (cols(&["pd_x", "pd_y", "pd_z"])?, cols(&["qd0", "qd1", "qd2", "qd3"])?);
    let (pe, ae, s) = (col("pos_err_m")?, col("att_err_rad")?, col("sampled")?);
    let mut out = Trajectory::default();
    for r in &rows {
        out.t.push(r[t]);
        out.q.push(std::array::from_fn(|i| r[q[i]]));
        out.w.push(std::array::from_fn(|i| r[w[i]]));
        out.p.push(std::array::from_fn(|i| r[p[i]]));
        out.v.push(std::array::from_fn(|i| r[v[i]]));
        out.pd.push(std::array::from_fn(|i| r[pd[i]]));
        out.qd.push(std::array::from_fn(|i| r[qd[i]]));
        out.pos_err.push(r[pe]);
        out.att_err.push(r[ae]);
        out.sampled.push(r[s] != 0.0);
    }
    Ok(out)
}

pub fn read_samples(dir: &Path) -> Result<Vec<SampleRow>, ReportError> {
    let path = dir.join(SAMPLES_FILE);
    let (h, rows) = read_csv(&path)?;
    let (k, tick, t, m, v, margin) = (
        column(&path, &h, "k")?,
        column(&path, &h, "tick")?,
        column(&path, &h, "t")?,
        column(&path, &h, "m")?,
        column(&path, &h, "V")?,
        column(&path, &h, "margin")?,
    );
    Ok(rows
        .iter()
        .map(|r| SampleRow {
            k: r[k] as u64,
            tick: r[tick] as u64,
            t: r[t],
            m: r[m] as u32,
            v: r[v],
            margin: r[margin],
        })
        .collect())
}

/// One tagged histogram of an interval log.
#[derive(Debug, Clone)]
pub struct TaggedHist {
    pub tag: String,
    pub hist: Histogram<u64>,
}

/// Parse an HdrHistogram interval log (base64 of V2 / V2-deflate payloads).
pub fn read_hlog(path: &Path) -> Result<Vec<TaggedHist>, ReportError> {
    let bytes = std::fs::read(path).map_err(ReportError::io(format!("reading {}", path.display())))?;
    let bad = |detail: String| ReportError::Parse {
        path: path.to_path_buf(),
        detail,
    };
    let mut out = Vec::new();
    let mut de = Deserializer::new();
    for entry in IntervalLogIterator::new(&bytes) {
        match entry.map_err(|e| bad(format!("{e:?}")))? {
            LogEntry::Interval(h) => {
                let raw = base64_decode(h.encoded_histogram()).ok_or_else(|| bad("bad base64 payload".into()))?;
                let hist: Histogram<u64> = de.deserialize(&mut raw.as_slice()).map_err(|e| bad(format!("{e:?}")))?;
                let tag = h.tag().map(|t| t.as_str().to_string()).unwrap_or_default();
                out.push(TaggedHist { tag, hist });
            }
            LogEntry::StartTime(_) | LogEntry::BaseTime(_) => {}
        }
    }
    Ok(out)
}

/// Standard-alphabet base64 (with or without padding).
pub fn base64_decode(s: &str) -> Option<Vec<u8>> {
    fn val(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    }
    let s = s.trim().trim_end_matches('=').as_bytes();
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    for chunk in s.chunks(4) {
        let mut acc = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            acc |= val(c)? << (18 - 6 * i);
        }
        let n = match chunk.len() {
            4 => 3,
            3 => 2,
            2 => 1,
            _ => return None,
        };
        out.extend_from_slice(&acc.to_be_bytes()[1..1 + n]);
    }
    Some(out)
}

/// The self-trigger's view of a run, recomputed from the logged trajectory:
/// the tracking error `xi` and `V = sum_c xi_c^T P2 xi_c` at every tick.
#[derive(Debug, Clone)]
pub struct Lyapunov {
    pub design: LinearDesign,
    /// `xi` per tick, channel-major `[e1, e1_dot, ..., e6, e6_dot]`.
    pub xi: Vec<[f64; 12]>,
    pub v: Vec<f64>,
    /// Reference velocity per tick (analytic when the scenario is known).
    pub vd: Vec<[f64; 3]>,
    /// Whether the reference derivative is analytic (scenario known) or
    /// finite-differenced from the logged reference.
    pub analytic_reference: bool,
}

impl Lyapunov {
    pub fn from_run(run: &Run, traj: &Trajectory) -> Self {
        let (k, dt) = run
            .scenario
            .as_ref()
            .map(|s| (s.control.gains, s.control.dt_s))
            .unwrap_or((selftrig_scheduler::DEFAULT_K, run.dt_s()));
        let design = LinearDesign::new(k, dt).unwrap_or_default();
        let reference = run.scenario.as_ref().map(|s| s.trajectory());
        let fd_p = traj.ref_velocity();
        let fd_q = finite_difference(&traj.t, &traj.qd);
        let mut xi = Vec::with_capacity(traj.len());
        let mut v = Vec::with_capacity(traj.len());
        let mut vd = Vec::with_capacity(traj.len());
        for i in 0..traj.len() {
            let (yd, yd_dot): ([f64; 6], [f64; 6]) = match &reference {
                Some(r) => {
                    let pt = r.eval(traj.t[i]);
                    (std::array::from_fn(|c| pt.y[c]), std::array::from_fn(|c| pt.y_dot[c]))
                }
                None => {
                    let (qd, pd) = (traj.qd[i], traj.pd[i]);
                    let (dq, dp) = (fd_q[i], fd_p[i]);
                    (
                        [qd[1], qd[2], qd[3], pd[0], pd[1], pd[2]],
                        [dq[1], dq[2], dq[3], dp[0], dp[1], dp[2]],
                    )
                }
            };
            let mut q = Vector4::from(traj.q[i]);
            // q and -q are the same attitude: take the one nearer the reference.
            if q.dot(&Vector4::from(traj.qd[i])) < 0.0 {
                q = -q;
            }
            let qdot = selftrig_plant::quaternion::kinematics(&q, &Vector3::from(traj.w[i]));
            let y = [q[1], q[2], q[3], traj.p[i][0], traj.p[i][1], traj.p[i][2]];
            let vel = traj.v[i];
            let y_dot = [qdot[1], qdot[2], qdot[3], vel[0], vel[1], vel[2]];
            let x: [f64; 12] = std::array::from_fn(|j| {
                if j % 2 == 0 {
                    y[j / 2] - yd[j / 2]
                } else {
                    y_dot[j / 2] - yd_dot[j / 2]
                }
            });
            v.push(v_of(&design.p2(), &x));
            xi.push(x);
            vd.push([yd_dot[3], yd_dot[4], yd_dot[5]]);
        }
        Self {
            design,
            xi,
            v,
            vd,
            analytic_reference: reference.is_some(),
        }
    }
}

/// `sum_c xi_c^T M xi_c` over the six channels.
pub fn v_of(m: &Matrix2<f64>, xi: &[f64; 12]) -> f64 {
    (0..6)
        .map(|c| {
            let x = Vector2::new(xi[2 * c], xi[2 * c + 1]);
            x.dot(&(m * x))
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_round_trips_known_strings() {
        assert_eq!(base64_decode("TWFu").unwrap(), b"Man");
        assert_eq!(base64_decode("TWE=").unwrap(), b"Ma");
        assert_eq!(base64_decode("TQ==").unwrap(), b"M");
        assert_eq!(base64_decode("").unwrap(), b"");
        assert!(base64_decode("T").is_none());
        assert!(base64_decode("T!==").is_none());
    }
}
