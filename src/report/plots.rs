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

use super::data::{read_hlog, read_samples, read_trajectory, v_of, Lyapunov, Run, SampleRow, TaggedHist, Trajectory};
use super::ReportError;
use nalgebra::{Matrix2, Vector2};
use plotters::coord::Shift;
use plotters::prelude::*;
use selftrig_runtime::scenario::{PolicyKind, ReferenceKind};
use std::ops::Range;
use std::path::{Path, PathBuf};

pub type PlotError = Box<dyn std::error::Error>;
/// A polyline in data coordinates.
type Curve = Vec<(f64, f64)>;
type Res = Result<(), PlotError>;

/// The legend every chart here uses, at `pos`.
pub(crate) fn draw_legend<'a, DB, CT>(chart: &mut ChartContext<'a, DB, CT>, pos: SeriesLabelPosition) -> Res
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.85))
        .border_style(C_GRAY)
        .label_font((FONT, 13))
        .draw()?;
    Ok(())
}

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    fn name(&self) -> &'static str;
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static;
}

/// Draw `fig` into `dir/<name>.png` and `dir/<name>.svg`.
pub fn save<F: Figure>(fig: &F, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let png = dir.join(format!("{}.png", fig.name()));
    let svg = dir.join(format!("{}.svg", fig.name()));
    {
        let root = BitMapBackend::new(&png, fig.size()).into_drawing_area();
        root.fill(&WHITE)?;
        fig.draw(&root)?;
        root.present()?;
    }
    {
        let root = SVGBackend::new(&svg, fig.size()).into_drawing_area();
        root.fill(&WHITE)?;
        fig.draw(&root)?;
        root.present()?;
    }
    Ok(vec![png, svg])
}

pub(crate) const FONT: &str = "sans-serif";
const C_X: RGBColor = RGBColor(214, 39, 40);
const C_Y: RGBColor = RGBColor(44, 160, 44);
const C_Z: RGBColor = RGBColor(31, 119, 180);
const C_REF: RGBColor = RGBColor(20, 20, 20);
const C_ORANGE: RGBColor = RGBColor(255, 127, 14);
const C_PURPLE: RGBColor = RGBColor(148, 103, 189);
pub(crate) const C_GRAY: RGBColor = RGBColor(140, 140, 140);
pub(crate) const PALETTE: [RGBColor; 8] = [
    C_Z,
    C_X,
    C_Y,
    C_ORANGE,
    C_PURPLE,
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// One line of a panel.
struct Line {
    name: String,
    pts: Vec<(f64, f64)>,
    color: RGBColor,
    dashed: bool,
}

impl Line {
    fn solid(name: impl Into<String>, pts: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            pts,
            color,
            dashed: false,
        }
    }

    fn dashed(name: impl Into<String>, pts: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            pts,
            color,
            dashed: true,
        }
    }
}

/// Every `stride`-th point of `f(i)` (at most `max` points) against `t`.
fn decimate(t: &[f64], max: usize, f: impl Fn(usize) -> f64) -> Vec<(f64, f64)> {
    let stride = t.len().div_ceil(max.max(1)).max(1);
    let mut v: Vec<(f64, f64)> = (0..t.len()).step_by(stride).map(|i| (t[i], f(i))).collect();
    if let Some(&last) = t.last() {
        if v.last().map(|p| p.0) != Some(last) {
            v.push((last, f(t.len() - 1)));
        }
    }
    v
}

/// The y range of `lines`, with `headroom` (a fraction of the data's span,
/// in decades on a log axis) left free at the top for the legend.
fn y_range(lines: &[Line], log: bool, headroom: f64) -> Range<f64> {
    let vals = lines
        .iter()
        .flat_map(|l| l.pts.iter().map(|p| p.1))
        .filter(|v| v.is_finite() && (!log || *v > 0.0));
    let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return if log { 1e-6..1.0 } else { -1.0..1.0 };
    }
    if log {
        let (mut l, mut h) = (lo.log10(), hi.log10());
        if h - l < 0.2 {
            let mid = 0.5 * (h + l);
            (l, h) = (mid - 0.1, mid + 0.1);
        }
        let span = h - l;
        10f64.powf(l - 0.04 * span)..10f64.powf(h + (0.04 + headroom) * span)
    } else {
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5 * lo.abs().max(1e-3), hi + 0.5 * hi.abs().max(1e-3))
        };
        let span = hi - lo;
        (lo - 0.05 * span)..(hi + (0.05 + headroom) * span)
    }
}

/// Tick labels without float noise: 0.0003, 1e-5, 2.5e6, -0.15.
fn fmt_num(v: &f64) -> String {
    let v = *v;
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    if (1e-3..1e5).contains(&a) {
        let decimals = (4 - a.log10().floor() as i32).clamp(0, 9) as usize;
        trim(format!("{v:.decimals$}"))
    } else {
        let e = a.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        format!("{}e{e}", trim(format!("{m:.2}")))
    }
}

/// A time-series panel: lines, optional vertical markers, legend.
#[allow(clippy::too_many_arguments)]
fn line_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    x: Range<f64>,
    lines: &[Line],
    log: bool,
    marks: &[(f64, &str)],
    legend: SeriesLabelPosition,
) -> Res
where
    DB::ErrorType: 'static,
{
    let yr = y_range(lines, log, if log { 0.35 } else { 0.3 });
    let mut b = ChartBuilder::on(area);
    b.caption(caption, (FONT, 17))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(62);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(y_desc)
                .x_label_formatter(&fmt_num)
                .y_label_formatter(&fmt_num)
                .label_style((FONT, 13))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()?;
            for l in lines {
                let style = ShapeStyle::from(&l.color).stroke_width(if l.dashed { 1 } else { 2 });
                let pts = l.pts.iter().copied().filter(|p| p.1.is_finite() && (!log || p.1 > 0.0));
                let color = l.color;
                if l.dashed {
                    chart.draw_series(DashedLineSeries::new(pts, 6, 4, style))?
                } else {
                    chart.draw_series(LineSeries::new(pts, style))?
                }
                .label(l.name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            }
            for (t, name) in marks {
                let (lo, hi) = (yr.start, yr.end);
                chart
                    .draw_series(DashedLineSeries::new(
                        [(*t, lo), (*t, hi)],
                        4,
                        4,
                        C_GRAY.stroke_width(1),
                    ))?
                    .label(*name)
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_GRAY.stroke_width(1)));
            }
            draw_legend(&mut chart, legend)?;
        }};
    }
    if log {
        body!(b.build_cartesian_2d(x, yr.clone().log_scale())?);
    } else {
        body!(b.build_cartesian_2d(x, yr.clone())?);
    }
    Ok(())
}

/// Everything the figures of one run need, read once.
pub struct RunData<'a> {
    pub run: &'a Run,
    pub traj: Trajectory,
    pub samples: Vec<SampleRow>,
    pub lyap: Lyapunov,
    pub hists: Vec<(String, TaggedHist)>,
}

impl<'a> RunData<'a> {
    pub fn load(run: &'a Run) -> Result<Self, ReportError> {
        let traj = read_trajectory(&run.dir)?;
        let samples = read_samples(&run.dir)?;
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

const MAX_PTS: usize = 2500;

fn title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    main: &str,
    sub: &str,
) -> Result<DrawingArea<DB, Shift>, PlotError>
where
    DB::ErrorType: 'static,
{
    let area = root.titled(main, (FONT, 24))?;
    Ok(area.titled(sub, (FONT, 15).into_font().color(&RGBColor(80, 80, 80)))?)
}

/// Fig. 3: position and velocity tracking.
pub struct Tracking<'a, 'b>(pub &'b RunData<'a>);

impl Figure for Tracking<'_, '_> {
    fn name(&self) -> &'static str {
        "tracking"
    }

    fn size(&self) -> (u32, u32) {
        (1500, 1250)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
        let area = title(
            root,
            "Position and velocity tracking vs reference (cf. paper Fig. 3)",
            &d.subtitle(),
        )?;
        let panels = area.split_evenly((4, 2));
        let vd = &d.lyap.vd;
        let axes = ["x", "y", "z"];
        let colors = [C_X, C_Y, C_Z];
        let marks = d.marks();
        for a in 0..3 {
            let pos = [
                Line::solid(
                    format!("p_{}", axes[a]),
                    decimate(&tr.t, MAX_PTS, |i| tr.p[i][a]),
                    colors[a],
                ),
                Line::dashed(
                    format!("reference p_{},d", axes[a]),
                    decimate(&tr.t, MAX_PTS, |i| tr.pd[i][a]),
                    C_REF,
                ),
            ];
            line_panel(
                &panels[2 * a],
                &format!("position {} (NED)", axes[a]),
                &format!("p_{} [m]", axes[a]),
                d.x_range(),
                &pos,
                false,
                &marks,
                SeriesLabelPosition::UpperRight,
            )?;
            let vel = [
                Line::solid(
                    format!("v_{}", axes[a]),
                    decimate(&tr.t, MAX_PTS, |i| tr.v[i][a]),
                    colors[a],
                ),
                Line::dashed(
                    format!("reference v_{},d", axes[a]),
                    decimate(&tr.t, MAX_PTS, |i| vd[i][a]),
                    C_REF,
                ),
            ];
            line_panel(
                &panels[2 * a + 1],
                &format!("velocity {} (NED)", axes[a]),
                &format!("v_{} [m/s]", axes[a]),
                d.x_range(),
                &vel,
                false,
                &marks,
                SeriesLabelPosition::UpperRight,
            )?;
        }
        let pe = [Line::solid(
            "|p - p_d|",
            decimate(&tr.t, MAX_PTS, |i| tr.pos_err[i] * 1e3),
            C_PURPLE,
        )];
        line_panel(
            &panels[6],
            "position error norm (log scale)",
            "[mm]",
            d.x_range(),
            &pe,
            true,
            &marks,
            SeriesLabelPosition::UpperRight,
        )?;
        let ve = [Line::solid(
            "|v - v_d|",
            decimate(&tr.t, MAX_PTS, |i| {
                let e: f64 = (0..3).map(|a| (tr.v[i][a] - vd[i][a]).powi(2)).sum();
                e.sqrt() * 1e3
            }),
            C_PURPLE,
        )];
        line_panel(
            &panels[7],
            "velocity error norm (log scale)",
            "[mm/s]",
            d.x_range(),
            &ve,
            true,
            &marks,
            SeriesLabelPosition::UpperRight,
        )?;
        Ok(())
    }
}

/// Fig. 5: attitude tracking.
pub struct Attitude<'a, 'b>(pub &'b RunData<'a>);

impl Figure for Attitude<'_, '_> {
    fn name(&self) -> &'static str {
        "attitude"
    }

    fn size(&self) -> (u32, u32) {
        (1500, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
        let area = title(
            root,
            "Attitude tracking: quaternion vector part vs reference, and error angle (cf. paper Fig. 5)",
            &d.subtitle(),
        )?;
        let panels = area.split_evenly((2, 2));
        let colors = [C_X, C_Y, C_Z];
        let marks = d.marks();
        for c in 0..3 {
            // Plot q in the hemisphere of q_d (q and -q are the same attitude).
            let sign = |i: usize| {
                let dot: f64 = (0..4).map(|j| tr.q[i][j] * tr.qd[i][j]).sum();
                if dot < 0.0 {
                    -1.0
                } else {
                    1.0
                }
            };
            let lines = [
                Line::solid(
                    format!("q{}", c + 1),
                    decimate(&tr.t, MAX_PTS, |i| sign(i) * tr.q[i][c + 1]),
                    colors[c],
                ),
                Line::dashed(
                    format!("reference qd{}", c + 1),
                    decimate(&tr.t, MAX_PTS, |i| tr.qd[i][c + 1]),
                    C_REF,
                ),
            ];
            line_panel(
                &panels[c],
                &format!("quaternion component q{}", c + 1),
                &format!("q{}", c + 1),
                d.x_range(),
                &lines,
                false,
                &marks,
                SeriesLabelPosition::UpperRight,
            )?;
        }
        let e = [Line::solid(
            "attitude error angle",
            decimate(&tr.t, MAX_PTS, |i| tr.att_err[i] * 1e3),
            C_PURPLE,
        )];
        line_panel(
            &panels[3],
            "attitude error angle (log scale)",
            "[mrad]",
            d.x_range(),
            &e,
            true,
            &marks,
            SeriesLabelPosition::UpperRight,
        )?;
        Ok(())
    }
}

/// Fig. 6: trigger stamps with V_a and V_b.
pub struct Triggers<'a, 'b>(pub &'b RunData<'a>);

impl Triggers<'_, '_> {
    /// The 0.3 s zoom windows: one before and one after the onset.
    fn windows(&self) -> Vec<(Range<f64>, &'static str)> {
        let d = self.0;
        let end = d.x_range().end;
        let w = 0.3f64.min(end);
        let settle = d.run.settle_s().unwrap_or(0.25 * end).min(end);
        let onset = d.run.onset_s().unwrap_or(0.75 * end).min(end);
        let a0 = (onset - 1.0).max(settle).min(end - w).max(0.0);
        let mut out = vec![(a0..a0 + w, "before the onset")];
        if onset < end - 1e-9 {
            // Where the hold length first drops after the onset (a burst of
            // short holds starts: the trigger's test fails there), else 1 s in.
            let m_max = d.samples.iter().map(|s| s.m).max().unwrap_or(1);
            let first_short = d
                .samples
                .windows(2)
                .find(|p| p[1].t > onset + 0.05 && p[1].m < m_max && p[0].m == m_max);
            let (b0, what) = match first_short {
                Some(p) if m_max > 1 => (p[1].t - 0.1, "after the onset, where holds shorten"),
                _ => (onset + 1.0, "after the onset"),
            };
            let b0 = b0.min(end - w).max(onset.min(end - w));
            out.push((b0..b0 + w, what));
        } else {
            let b0 = (end - w).max(0.0);
            out.push((b0..b0 + w, "end of run"));
        }
        out
    }

    /// V_b and the predicted V along the hold that starts at sample `s`.
    fn hold_curves(&self, s: &SampleRow) -> Option<(Curve, Curve)> {
        let d = self.0;
        let xi = d.lyap.xi.get(s.tick as usize)?;
        let design = &d.lyap.design;
        let dt = design.dt();
        let p2 = design.p2();
        let policy = &d.run.core().policy;
        let exp_lambda = (policy.reference == ReferenceKind::Exp)
            .then_some(policy.lambda)
            .flatten();
        let v0 = v_of(&p2, xi);
        let mut vb = Vec::with_capacity(s.m as usize + 1);
        let mut va = Vec::with_capacity(s.m as usize + 1);
        for i in 0..=s.m {
            let tau = i as f64 * dt;
            let t = s.t + tau;
            let b = match exp_lambda {
                Some(l) => v0 * (-l * tau).exp(),
                None => {
                    let e = (design.acl() * tau).exp();
                    v_of(&(e.transpose() * p2 * e), xi)
                }
            };
            vb.push((t, b));
            let phi: Matrix2<f64> = design.phi(i);
            let pred: f64 = (0..6)
                .map(|c| {
                    let x = phi * Vector2::new(xi[2 * c], xi[2 * c + 1]);
                    x.dot(&(p2 * x))
                })
                .sum();
            va.push((t, pred));
        }
        Some((vb, va))
    }

    fn zoom<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, win: Range<f64>, what: &str) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
        let triggered = d.run.core().policy.kind == PolicyKind::SelfTriggered;
        let idx: Vec<usize> = (0..tr.len())
            .filter(|&i| tr.t[i] >= win.start - 1e-9 && tr.t[i] <= win.end + 1e-9)
            .collect();
        let va: Vec<(f64, f64)> = idx.iter().map(|&i| (tr.t[i], d.lyap.v[i])).collect();
        let in_win: Vec<&SampleRow> = d
            .samples
            .iter()
            .filter(|s| s.t >= win.start - 1e-9 && s.t <= win.end + 1e-9)
            .collect();
        let mut all = vec![Line::solid("V_a: V(xi) at every tick", va, C_Z)];
        let mut holds = Vec::new();
        if triggered {
            let inside = |p: &(f64, f64)| p.0 <= win.end + 1e-9;
            for s in &in_win {
                if let Some((vb, vp)) = self.hold_curves(s) {
                    holds.push((
                        vb.into_iter().filter(inside).collect::<Vec<_>>(),
                        vp.into_iter().filter(inside).collect::<Vec<_>>(),
                    ));
                }
            }
            all.push(Line::solid(
                "V_b: designed reference along each hold",
                holds.iter().flat_map(|h| h.0.clone()).collect(),
                C_ORANGE,
            ));
            all.push(Line::solid(
                "V predicted under the held input",
                holds.iter().flat_map(|h| h.1.clone()).collect(),
                C_Y,
            ));
        }
        let stamps: Vec<(f64, f64)> = in_win.iter().map(|s| (s.t, s.v)).collect();
        all.push(Line::solid("V_k at the samples (trigger stamps)", stamps.clone(), C_X));
        // Linear: within 0.3 s V rarely spans a decade.
        let yr = y_range(&all, false, 0.9);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "zoom {:.2}-{:.2} s, {what}: V_a, V_b and trigger stamps",
                    win.start, win.end
                ),
                (FONT, 17),
            )
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(62)
            .build_cartesian_2d(win.clone(), yr.clone())?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc("V")
            .x_label_formatter(&fmt_num)
            .y_label_formatter(&fmt_num)
            .label_style((FONT, 13))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        let pos = |p: &(f64, f64)| p.1.is_finite();
        chart
            .draw_series(LineSeries::new(
                all[0].pts.iter().copied().filter(pos),
                C_Z.stroke_width(2),
            ))?
            .label(all[0].name.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_Z.stroke_width(2)));
        if triggered {
            for (k, (vb, vp)) in holds.iter().enumerate() {
                let a = chart.draw_series(LineSeries::new(
                    vb.iter().copied().filter(pos),
                    C_ORANGE.stroke_width(4),
                ))?;
                if k == 0 {
                    a.label("V_b: designed reference along each hold")
                        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_ORANGE.stroke_width(4)));
                }
                let b = chart.draw_series(DashedLineSeries::new(
                    vp.iter().copied().filter(pos),
                    3,
                    3,
                    C_Y.stroke_width(2),
                ))?;
                if k == 0 {
                    b.label("V predicted under the held input (Phi_i xi_k)")
                        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_Y.stroke_width(2)));
                }
            }
        }
        for s in &in_win {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(s.t, yr.start), (s.t, s.v.max(yr.start))],
                C_X.mix(0.35).stroke_width(1),
            )))?;
        }
        chart
            .draw_series(
                stamps
                    .iter()
                    .copied()
                    .filter(pos)
                    .map(|p| Circle::new(p, 4, C_X.filled())),
            )?
            .label("samples: V_k = V(xi_k) from samples.csv")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, C_X.filled()));
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}

impl Figure for Triggers<'_, '_> {
    fn name(&self) -> &'static str {
        "triggers"
    }

    fn size(&self) -> (u32, u32) {
        (1500, 1200)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
        let policy = &d.run.core().policy;
        let reference = match policy.reference {
            ReferenceKind::Exp => format!("exp, lambda {}", policy.lambda.unwrap_or(f64::NAN)),
            ReferenceKind::Cl => "cl (eq. 25)".into(),
        };
        let what = if policy.kind == PolicyKind::SelfTriggered {
            format!("V_b = the trigger's designed reference, {reference}")
        } else {
            format!("{} policy: no trigger test, V_b not drawn", policy.kind.name())
        };
        let area = title(
            root,
            &format!("Trigger stamps, V_a and V_b (cf. paper Fig. 6); {what}"),
            &d.subtitle(),
        )?;
        let (top, rest) = area.split_vertically(area.dim_in_pixel().1 * 36 / 100);
        let (mid, bottom) = rest.split_vertically(rest.dim_in_pixel().1 * 55 / 100);
        let marks = d.marks();
        let full = [
            Line::solid("V_a: V(xi) at every tick", decimate(&tr.t, 4000, |i| d.lyap.v[i]), C_Z),
            Line::solid(
                "V_k at the samples (samples.csv)",
                d.samples.iter().map(|s| (s.t, s.v)).collect(),
                C_X,
            ),
        ];
        // Draw the sample values as dots over the V_a line.
        let yr = y_range(&full, true, 0.3);
        {
            let mut chart =
                ChartBuilder::on(&top)
                    .caption(
                        format!(
                        "V = sum_c xi_c^T P2 xi_c over the whole run (log); xi from trajectory.csv, reference rate {}",
                        if d.lyap.analytic_reference { "analytic" } else { "finite-differenced" }
                    ),
                        (FONT, 17),
                    )
                    .margin(8)
                    .x_label_area_size(32)
                    .y_label_area_size(62)
                    .build_cartesian_2d(d.x_range(), yr.clone().log_scale())?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc("V")
                .label_style((FONT, 13))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()?;
            chart
                .draw_series(LineSeries::new(
                    full[0].pts.iter().copied().filter(|p| p.1 > 0.0),
                    C_Z.stroke_width(1),
                ))?
                .label(full[0].name.as_str())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_Z.stroke_width(2)));
            chart
                .draw_series(
                    full[1]
                        .pts
                        .iter()
                        .copied()
                        .filter(|p| p.1 > 0.0)
                        .map(|p| Circle::new(p, 2, C_X.filled())),
                )?
                .label(full[1].name.as_str())
                .legend(|(x, y)| Circle::new((x + 10, y), 3, C_X.filled()));
            for (t, name) in &marks {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(*t, yr.start), (*t, yr.end)],
                        4,
                        4,
                        C_GRAY.stroke_width(1),
                    ))?
                    .label(*name)
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_GRAY.stroke_width(1)));
            }
            chart
                .draw_series(
                    self.windows().into_iter().map(|(w, _)| {
                        Rectangle::new([(w.start, yr.start), (w.end, yr.end)], C_ORANGE.mix(0.2).filled())
                    }),
                )?
                .label("zoom windows (panels below)")
                .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], C_ORANGE.mix(0.4).filled()));
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        let zooms = mid.split_evenly((1, 2));
        for ((w, what), a) in self.windows().into_iter().zip(&zooms) {
            self.zoom(a, w, what)?;
        }
        // m_k at every sample, and its moving mean.
        let m_max = d
            .samples
            .iter()
            .map(|s| s.m)
            .max()
            .unwrap_or(1)
            .max(d.run.core().policy.m_max as u32);
        let mut chart = ChartBuilder::on(&bottom)
            .caption(
                "inter-sample interval m_k at each sample (trigger stamps) and its 0.25 s moving mean",
                (FONT, 17),
            )
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(62)
            .build_cartesian_2d(d.x_range(), -1f64..(m_max as f64 * 1.45 + 1.0))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc("m_k [ticks]")
            .y_label_formatter(&|v| if *v < -0.01 { String::new() } else { fmt_num(v) })
            .label_style((FONT, 13))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        // Rug of trigger stamps below the axis zero: dense = sampling often.
        chart
            .draw_series(
                d.samples
                    .iter()
                    .map(|s| PathElement::new(vec![(s.t, -0.9), (s.t, -0.1)], C_REF.mix(0.5).stroke_width(1))),
            )?
            .label("trigger stamps (one mark per sample)")
            .legend(|(x, y)| PathElement::new(vec![(x + 10, y - 5), (x + 10, y + 5)], C_REF.stroke_width(1)));
        chart
            .draw_series(
                d.samples
                    .iter()
                    .map(|s| Circle::new((s.t, s.m as f64), 2, C_Z.filled())),
            )?
            .label("m_k (ticks until the next sample)")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, C_Z.filled()));
        let mean = moving_mean(&d.samples, 0.25);
        chart
            .draw_series(LineSeries::new(mean, C_X.stroke_width(2)))?
            .label("moving mean of m_k over 0.25 s")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_X.stroke_width(2)));
        for (t, name) in &marks {
            chart
                .draw_series(DashedLineSeries::new(
                    [(*t, -1.0), (*t, m_max as f64 * 1.45 + 1.0)],
                    4,
                    4,
                    C_GRAY.stroke_width(1),
                ))?
                .label(*name)
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], C_GRAY.stroke_width(1)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}

/// Mean of m_k over the samples within `win` seconds before each sample.
fn moving_mean(samples: &[SampleRow], win: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(samples.len());
    let (mut lo, mut sum) = (0usize, 0.0);
    for (i, s) in samples.iter().enumerate() {
        sum += s.m as f64;
        while samples[lo].t < s.t - win {
            sum -= samples[lo].m as f64;
            lo += 1;
        }
        out.push((s.t, sum / (i + 1 - lo) as f64));
    }
    out
}

/// Histogram of the inter-sample intervals.
pub struct Intervals<'a, 'b>(pub &'b RunData<'a>);

impl Figure for Intervals<'_, '_> {
    fn name(&self) -> &'static str {
        "intervals"
    }

    fn size(&self) -> (u32, u32) {
        (1100, 650)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let dt_ms = d.run.dt_s() * 1e3;
        let m_max = d
            .samples
            .iter()
            .map(|s| s.m)
            .max()
            .unwrap_or(1)
            .max(d.run.core().policy.m_max as u32);
        let mut counts = vec![0u64; m_max as usize + 1];
        for s in &d.samples {
            counts[s.m as usize] += 1;
        }
        let n = d.samples.len().max(1) as f64;
        let ticks_total: f64 = d.samples.iter().map(|s| s.m as f64).sum::<f64>().max(1.0);
        let mean_ms = ticks_total / n * dt_ms;
        let area = title(root, "Histogram of inter-sample intervals m_k", &d.subtitle())?;
        let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(&area)
            .caption(
                format!("{} samples, mean interval {mean_ms:.2} ms; bar label: count (share of run time in holds of that length)", d.samples.len()),
                (FONT, 16),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d((1u32..m_max.max(2)).into_segmented(), 0f64..top * 1.15)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc(format!("m_k [ticks of {dt_ms:.0} ms]"))
            .y_desc("number of samples")
            .y_label_formatter(&fmt_num)
            .label_style((FONT, 14))
            .draw()?;
        chart.draw_series(
            Histogram::vertical(&chart)
                .style(C_Z.mix(0.8).filled())
                .margin(6)
                .data(d.samples.iter().map(|s| (s.m, 1.0))),
        )?;
        chart.draw_series(
            counts
                .iter()
                .enumerate()
                .skip(1)
                .filter(|(_, c)| **c > 0)
                .map(|(m, c)| {
                    let share = 100.0 * (*c as f64 * m as f64) / ticks_total;
                    Text::new(
                        format!("{c} ({share:.0}%)"),
                        (SegmentValue::CenterOf(m as u32), *c as f64 + top * 0.02),
                        TextStyle::from((FONT, 13).into_font()).pos(plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Bottom,
                        )),
                    )
                }),
        )?;
        Ok(())
    }
}

/// Latency percentile curves from the interval logs.
pub struct Latency<'a, 'b>(pub &'b RunData<'a>);

const HOPS: [&str; 4] = [
    "e2e",
    "sampler_to_controller",
    "controller_to_plant",
    "controller_to_sampler",
];

/// `x = -log10(1 - q)`: 50% -> 0.30, 90% -> 1, 99% -> 2, 99.9% -> 3.
fn pct_x(q: f64) -> f64 {
    -(1.0 - q).log10()
}

fn pct_label(x: &f64) -> String {
    let p = 100.0 * (1.0 - 10f64.powf(-x));
    let s = if p < 90.0 - 1e-9 {
        format!("{p:.0}")
    } else if p < 99.0 - 1e-9 {
        format!("{p:.1}")
    } else if p < 99.9 - 1e-9 {
        format!("{p:.2}")
    } else {
        format!("{p:.3}")
    };
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    format!("p{s}")
}

impl Latency<'_, '_> {
    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        caption: &str,
        hists: &[&(String, TaggedHist)],
    ) -> Res
    where
        DB::ErrorType: 'static,
    {
        let x_max = 4.0;
        let mut lines = Vec::new();
        for (k, (node, h)) in hists.iter().enumerate() {
            let hist = &h.hist;
            if hist.is_empty() {
                continue;
            }
            let top = pct_x(1.0 - 1.0 / hist.len() as f64).clamp(pct_x(0.5), x_max);
            let steps = 200;
            let mut pts: Vec<(f64, f64)> = (0..=steps)
                .map(|i| {
                    let x = pct_x(0.5) + (top - pct_x(0.5)) * i as f64 / steps as f64;
                    let q = 1.0 - 10f64.powf(-x);
                    (x, hist.value_at_quantile(q) as f64 / 1e3)
                })
                .collect();
            pts.push((top, hist.max() as f64 / 1e3));
            let name = format!(
                "{} [{node}] n={} p50 {:.1} p99 {:.1} max {:.1} us",
                h.tag,
                hist.len(),
                hist.value_at_quantile(0.5) as f64 / 1e3,
                hist.value_at_quantile(0.99) as f64 / 1e3,
                hist.max() as f64 / 1e3
            );
            lines.push(Line::solid(name, pts, PALETTE[k % PALETTE.len()]));
        }
        let yr = y_range(&lines, true, 0.45);
        let mut chart = ChartBuilder::on(area)
            .caption(caption, (FONT, 17))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(66)
            .build_cartesian_2d(pct_x(0.5)..x_max, yr.log_scale())?;
        chart
            .configure_mesh()
            .x_desc("percentile (axis: -log10(1 - q))")
            .y_desc("latency [us] (log)")
            .x_label_formatter(&pct_label)
            .y_label_formatter(&fmt_num)
            .x_labels(4)
            .label_style((FONT, 13))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for l in &lines {
            let c = l.color;
            chart
                .draw_series(LineSeries::new(
                    l.pts.iter().copied().filter(|p| p.1 > 0.0),
                    c.stroke_width(2),
                ))?
                .label(l.name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        Ok(())
    }
}

impl Figure for Latency<'_, '_> {
    fn name(&self) -> &'static str {
        "latency"
    }

    fn size(&self) -> (u32, u32) {
        (1600, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let area = title(
            root,
            "Latency percentiles per hop and per node (hdrhistogram interval logs)",
            &d.subtitle(),
        )?;
        let halves = area.split_evenly((1, 2));
        let mut hops: Vec<&(String, TaggedHist)> =
            d.hists.iter().filter(|(_, h)| HOPS.contains(&h.tag.as_str())).collect();
        hops.sort_by_key(|(_, h)| HOPS.iter().position(|x| *x == h.tag));
        let nodes: Vec<&(String, TaggedHist)> = d
            .hists
            .iter()
            .filter(|(_, h)| !HOPS.contains(&h.tag.as_str()))
            .collect();
        self.panel(
            &halves[0],
            "messages: end to end (sensor read -> command at plant) and each hop",
            &hops,
        )?;
        self.panel(
            &halves[1],
            "nodes: controller compute, sampler wake-up lateness, plant tick overrun",
            &nodes,
        )?;
        Ok(())
    }
}
