//! Run records kept in memory during a run (preallocated: nothing is written
//! or allocated on the hot path) and written as CSV afterwards.
//!
//! Floats are written with Rust's shortest round-trip formatting, so two runs
//! that compute the same bits write the same bytes.

use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;

/// One row per control tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrajectoryRow {
    /// Simulated time at the start of the tick, s.
    pub t: f64,
    /// State x: q0..q3, Omega, p, v.
    pub state: [f64; 13],
    /// The force applied during the tick.
    pub force: [f64; 6],
    /// Reference position p_d, m.
    pub ref_p: [f64; 3],
    /// Reference attitude q_d.
    pub ref_q: [f64; 4],
    /// Position error norm, m.
    pub pos_err: f64,
    /// Attitude error angle, rad.
    pub att_err: f64,
    /// A sample was taken at this tick.
    pub sampled: bool,
}

/// The header line of trajectory.csv, in [`TrajectoryRow`]'s order.
pub const TRAJECTORY_HEADER: &str = "t,q0,q1,q2,q3,wx,wy,wz,px,py,pz,vx,vy,vz,f1,f2,f3,f4,f5,f6,pd_x,pd_y,pd_z,qd0,qd1,qd2,qd3,pos_err_m,att_err_rad,sampled";

/// One row per controller activation.
#[derive(Debug, Clone, Copy, Default)]
pub struct SampleRow {
    /// Activation index, from 0.
    pub k: u64,
    /// The sampled tick.
    pub tick: u64,
    /// Simulated time of the sample, s.
    pub t: f64,
    /// The hold m_k chosen, ticks.
    pub m: u32,
    /// Lyapunov value V(xi_k) at the sample.
    pub v: f64,
    /// Predicted slack of V_a below V_b over the hold, as a fraction of V
    /// (`selftrig_scheduler::Decision::margin`); NaN when no test is made.
    pub margin: f64,
}

/// The header line of samples.csv, in [`SampleRow`]'s order.
pub const SAMPLES_HEADER: &str = "k,tick,t,m,V,margin";

/// A vector whose capacity is reserved up front; `push` past it is refused
/// rather than reallocating mid-run.
#[derive(Debug, Clone)]
pub struct Log<T> {
    rows: Vec<T>,
    dropped: u64,
}

impl<T> Log<T> {
    /// An empty log with room for `n` rows (the one allocation).
    pub fn with_capacity(n: usize) -> Self {
        Self {
            rows: Vec::with_capacity(n),
            dropped: 0,
        }
    }

    /// Append `row`, or count it as dropped when the log is full (never reallocates).
    pub fn push(&mut self, row: T) {
        if self.rows.len() < self.rows.capacity() {
            self.rows.push(row);
        } else {
            self.dropped += 1;
        }
    }

    /// The rows kept.
    pub fn rows(&self) -> &[T] {
        &self.rows
    }

    /// The rows kept, to fix up in place (e.g. after a restart).
    pub fn rows_mut(&mut self) -> &mut [T] {
        &mut self.rows
    }

    /// The rows, moved out without a copy.
    pub fn into_rows(self) -> Vec<T> {
        self.rows
    }

    /// Rows refused because the reserved capacity was exhausted.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

fn push_floats(line: &mut String, vals: &[f64]) {
    for v in vals {
        let _ = write!(line, ",{v}");
    }
}

/// Write `path` atomically: to a temporary sibling, then rename, so a crash
/// never leaves a half-written file that looks complete.
pub fn write_atomic(path: &Path, contents: &[u8]) -> io::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
    }
    std::fs::rename(tmp, path)
}

/// trajectory.csv as text: the header, then one line per row.
pub fn trajectory_csv(rows: &[TrajectoryRow]) -> String {
    let mut out = String::with_capacity(rows.len() * 400 + 256);
    out.push_str(TRAJECTORY_HEADER);
    out.push('\n');
    let mut line = String::with_capacity(512);
    for r in rows {
        line.clear();
        let _ = write!(line, "{}", r.t);
        push_floats(&mut line, &r.state);
        push_floats(&mut line, &r.force);
        push_floats(&mut line, &r.ref_p);
        push_floats(&mut line, &r.ref_q);
        push_floats(&mut line, &[r.pos_err, r.att_err]);
        let _ = writeln!(line, ",{}", u8::from(r.sampled));
        out.push_str(&line);
    }
    out
}

/// samples.csv as text: the header, then one line per row.
pub fn samples_csv(rows: &[SampleRow]) -> String {
    let mut out = String::with_capacity(rows.len() * 80 + 64);
    out.push_str(SAMPLES_HEADER);
    out.push('\n');
    for r in rows {
        let _ = writeln!(out, "{},{},{},{},{},{}", r.k, r.tick, r.t, r.m, r.v, r.margin);
    }
    out
}
