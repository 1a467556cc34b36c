//! The report's figures, drawn once for any plotters backend and saved as
//! PNG (bitmap backend) and SVG (SVG backend):
//!
//! - `tracking`: position and velocity against the reference, and their
//!   error norms (the paper's Fig. 3).
//! - `attitude`: q1..q3 against qd1..qd3, and the attitude error angle
//!   (Fig. 5).
//! - `triggers`: the trigger stamps with V_a and V_b (Fig. 6). V_a is
//!   `V = sum_c xi_c^T P2 xi_c` recomputed at every tick from trajectory.csv
//!   (its values at the samples are samples.csv's `V`). Two 0.3 s zooms, one
//!   before and one after the perturbation onset, draw along every hold the
//!   designed reference V_b the trigger compared against (cl: eq. 25,
//!   `xi_k^T e^(Acl^T s) P e^(Acl s) xi_k`; exp: `V_k exp(-lambda s)`) and
//!   the V the trigger predicted under the held input (`Phi_i xi_k`). The
//!   bottom panel is m_k at every sample and its 0.25 s moving mean.
//! - `intervals`: histogram of m_k in ticks.
//! - `latency`: percentile curves of every histogram in the nodes' interval
//!   logs (only when the run has them).
//!
//! Every figure of the project, these and the sweep's and eval's, is a
//! [`Figure`]: a title, a file stem and one drawing generic over the
//! plotters backend, written as PNG and SVG by [`save`] in the colours and
//! fonts of [`style`].

mod attitude;
mod intervals;
mod latency;
mod panel;
pub mod style;
mod tracking;
mod triggers;

pub use attitude::Attitude;
pub use intervals::Intervals;
pub use latency::Latency;
pub use tracking::Tracking;
pub use triggers::Triggers;

use super::data::{read_hlog, read_samples, read_trajectory, Lyapunov, Run, SampleRow, TaggedHist, Trajectory};
use super::ReportError;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};
use style::{FONT, SUBTITLE_COLOR, SUBTITLE_SIZE, TITLE_SIZE};

/// Whatever plotters or the file system refused.
pub type PlotError = Box<dyn std::error::Error>;
/// A polyline in data coordinates.
type Curve = Vec<(f64, f64)>;
type Res = Result<(), PlotError>;

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// The file name without extension: `<stem>.png` and `<stem>.svg`.
    fn stem(&self) -> String;
    /// The heading across the top.
    fn title(&self) -> String;
    /// A smaller line under the title (which run, which scenario); none when empty.
    fn subtitle(&self) -> String {
        String::new()
    }
    /// Size in pixels (the SVG's too).
    fn size(&self) -> (u32, u32);
    /// Draw the figure's body into `area`, the part below the title.
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static;
}

/// White background, title, subtitle, then the figure's body.
fn render<F: Figure, DB: DrawingBackend>(fig: &F, root: DrawingArea<DB, Shift>) -> Res
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let title = fig.title();
    let area = if title.is_empty() {
        root.clone()
    } else {
        root.titled(&title, (FONT, TITLE_SIZE))?
    };
    let sub = fig.subtitle();
    let area = if sub.is_empty() {
        area
    } else {
        area.titled(&sub, (FONT, SUBTITLE_SIZE).into_font().color(&SUBTITLE_COLOR))?
    };
    fig.draw(&area)?;
    root.present()?;
    Ok(())
}

/// Draw `fig` into `dir/<stem>.png` and `dir/<stem>.svg`: the one save path
/// of every figure.
pub fn save<F: Figure>(fig: &F, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let png = dir.join(format!("{}.png", fig.stem()));
    let svg = dir.join(format!("{}.svg", fig.stem()));
    render(fig, BitMapBackend::new(&png, fig.size()).into_drawing_area())?;
    render(fig, SVGBackend::new(&svg, fig.size()).into_drawing_area())?;
    Ok(vec![png, svg])
}

/// Everything the figures of one run need, read once.
pub struct RunData<'a> {
    /// The run's directory and summary.
    pub run: &'a Run,
    /// trajectory.csv.
    pub traj: Trajectory,
    /// samples.csv.
    pub samples: Vec<SampleRow>,
    /// V along the trajectory and what it needs.
    pub lyap: Lyapunov,
    /// Every histogram of the interval logs, with the node that wrote it.
    pub hists: Vec<(String, TaggedHist)>,
}

impl<'a> RunData<'a> {
    /// Read what the figures of `run` need.
    pub fn load(run: &'a Run) -> Result<Self, ReportError> {
        let traj = read_trajectory(&run.records_dir())?;
        let samples = read_samples(&run.records_dir())?;
        let lyap = Lyapunov::from_run(run, &traj);
        let mut hists = Vec::new();
        for path in run.hlogs() {
            let node = path
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default();
            for h in read_hlog(&path)? {
                hists.push((node.clone(), h));
            }
        }
        Ok(Self {
            run,
            traj,
            samples,
            lyap,
            hists,
        })
    }

    fn subtitle(&self) -> String {
        format!(
            "run {} ({}), scenario {}, {} clock, {} samples",
            self.run.label(),
            self.run.policy_text(),
            self.run.core().scenario,
            self.run.clock(),
            self.samples.len()
        )
    }

    fn x_range(&self) -> Range<f64> {
        let end = self.traj.t.last().copied().unwrap_or(1.0).max(1e-3);
        0.0..end
    }

    fn marks(&self) -> Vec<(f64, &'static str)> {
        match self.run.onset_s() {
            Some(o) if o < self.x_range().end => vec![(o, "perturbation onset")],
            _ => vec![],
        }
    }

    /// Draw every figure into `dir`; returns the files written.
    pub fn save_all(&self, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
        std::fs::create_dir_all(dir)?;
        let mut out = Vec::new();
        out.extend(save(&Tracking(self), dir)?);
        out.extend(save(&Attitude(self), dir)?);
        out.extend(save(&Triggers(self), dir)?);
        out.extend(save(&Intervals(self), dir)?);
        if self.hists.iter().any(|(_, h)| !h.hist.is_empty()) {
            out.extend(save(&Latency(self), dir)?);
        }
        Ok(out)
    }
}
