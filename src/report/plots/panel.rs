//! Drawing helpers the run figures share: a time-series panel of lines,
//! decimation, y ranges with room for the legend, tick labels.

use super::style::{draw_legend, CAPTION_SIZE, C_GRAY, FONT, GRID, LABEL_SIZE};
use super::Res;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;

/// Most points drawn per line (every figure stays light as SVG).
pub(super) const MAX_PTS: usize = 2500;

/// One line of a panel.
pub(super) struct Line {
    pub(super) name: String,
    pub(super) pts: Vec<(f64, f64)>,
    pub(super) color: RGBColor,
    pub(super) dashed: bool,
}

impl Line {
    pub(super) fn solid(name: impl Into<String>, pts: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            pts,
            color,
            dashed: false,
        }
    }

    pub(super) fn dashed(name: impl Into<String>, pts: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            pts,
            color,
            dashed: true,
        }
    }
}

/// Every `stride`-th point of `f(i)` (at most `max` points) against `t`.
pub(super) fn decimate(t: &[f64], max: usize, f: impl Fn(usize) -> f64) -> Vec<(f64, f64)> {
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
pub(super) fn y_range(lines: &[Line], log: bool, headroom: f64) -> Range<f64> {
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
pub(super) fn fmt_num(v: &f64) -> String {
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
pub(super) fn line_panel<DB: DrawingBackend>(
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
    b.caption(caption, (FONT, CAPTION_SIZE))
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
                .label_style((FONT, LABEL_SIZE))
                .light_line_style(GRID)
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
