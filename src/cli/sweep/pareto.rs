//! The Pareto plot of a scenario: scored sample fraction against the scored
//! window's RMS errors, the periodic curve as a line.

use super::verdict::best_per_family;
use super::{family, Row};
use crate::report::plots::style::{AXIS_DESC_SIZE, C_ORANGE, C_PURPLE, C_REF, C_X, C_Y, C_Z, FONT, LABEL_SIZE};
use crate::report::plots::{Figure, PlotError};
use plotters::coord::Shift;
use plotters::prelude::*;
use selftrig_runtime::scenario::{PolicyKind, Scenario};

type PlotResult = Result<(), PlotError>;

/// `pareto-<scenario>.{png,svg}`: scored sample fraction against scored-window
/// RMS error (position left, attitude right), periodic curve as a line.
pub(super) struct Pareto<'a> {
    /// File stem, from the scenario's name.
    pub stem: String,
    /// The scenario the points belong to ...
    pub scenario: &'a Scenario,
    /// ... and its index in the rows.
    pub index: usize,
    /// Every row of the sweep; only the scenario's are drawn.
    pub rows: &'a [Row],
}

impl Figure for Pareto<'_> {
    fn stem(&self) -> String {
        self.stem.clone()
    }

    fn title(&self) -> String {
        format!(
            "{}: sample fraction vs RMS tracking error over [{:.1} s, end], same actuation",
            self.scenario.name, self.scenario.perturbation.onset_s
        )
    }

    fn size(&self) -> (u32, u32) {
        (1500, 800)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        draw_pareto(area, self.index, self.rows)
    }
}

/// Families in drawing order: the floored variant (often identical to the
/// paper's test) under the paper's test, drift-rate on top.
const FAMILY_COLORS: [(&str, RGBColor); 5] = [
    ("absolute-floor exp", C_PURPLE),
    ("absolute-floor cl", C_Z),
    ("self-triggered exp", C_X),
    ("self-triggered cl", C_ORANGE),
    ("drift-rate", C_Y),
];

/// One marker shape per family: triangles for the paper's test, crosses for
/// its floored variant, dots for drift-rate.
#[derive(Clone, Copy)]
enum Shape {
    Triangle,
    Cross,
    Dot,
}

fn shape(family: &str) -> Shape {
    if family.starts_with("self-triggered") {
        Shape::Triangle
    } else if family.starts_with("absolute-floor") {
        Shape::Cross
    } else {
        Shape::Dot
    }
}

/// Draws `points` with the family's marker on a drawing area in any
/// coordinate system (a chart's plotting area or the legend strip).
macro_rules! draw_markers {
    ($area:expr, $shape:expr, $color:expr, $points:expr) => {{
        let color: RGBColor = $color;
        let area = $area;
        for c in $points {
            match $shape {
                Shape::Triangle => area.draw(&TriangleMarker::new(c, 6, color.mix(0.8).filled()))?,
                Shape::Cross => area.draw(&Cross::new(c, 5, color.stroke_width(2)))?,
                Shape::Dot => area.draw(&Circle::new(c, 4, color.mix(0.8).filled()))?,
            }
        }
    }};
}

/// 1-2-5 key points spanning `lo..hi` (a finer 1-1.5-2-3-5-7 sequence when
/// the range is too narrow for three of them).
fn key_points(lo: f64, hi: f64) -> Vec<f64> {
    let within = |mantissas: &[f64]| {
        let mut out = Vec::new();
        let mut decade = 10f64.powf(lo.log10().floor());
        while decade <= hi {
            out.extend(mantissas.iter().map(|m| m * decade).filter(|v| *v >= lo && *v <= hi));
            decade *= 10.0;
        }
        out
    };
    let coarse = within(&[1.0, 2.0, 5.0]);
    if coarse.len() >= 3 {
        return coarse;
    }
    let fine = within(&[1.0, 1.5, 2.0, 3.0, 5.0, 7.0]);
    if fine.len() >= 3 {
        fine
    } else {
        (0..=4).map(|k| lo * (hi / lo).powf(k as f64 / 4.0)).collect()
    }
}

fn draw_pareto<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, si: usize, rows: &[Row]) -> PlotResult
where
    DB::ErrorType: 'static,
{
    let (h_w, h_h) = root.dim_in_pixel();
    let (charts, legend) = root.split_vertically(h_h - 130);
    let (left, right) = charts.split_horizontally(h_w / 2);
    struct Pt {
        x: f64,
        y: [f64; 2],
        family: String,
    }
    let mut pts: Vec<Pt> = Vec::new();
    let mut periodic: Vec<(f64, [f64; 2], usize)> = Vec::new();
    for r in rows.iter().filter(|r| r.scenario == si) {
        let Ok(o) = &r.result else { continue };
        if !o.bounded || o.samples_scored == 0 {
            continue;
        }
        let x = o.samples_scored as f64 / o.window_ticks as f64;
        let y = [o.perturbed.pos_rms_m * 1e3, o.perturbed.att_rms_rad * 1e3];
        if r.spec.kind == PolicyKind::Periodic {
            periodic.push((x, y, r.spec.interval_ticks));
        } else {
            pts.push(Pt {
                x,
                y,
                family: family(&r.spec),
            });
        }
    }
    periodic.sort_by(|a, b| a.0.total_cmp(&b.0));
    let best = best_per_family(si, rows);
    let best_of = |f: &str| -> Option<(String, f64, f64, [f64; 2])> {
        let (_, b) = best.iter().find(|(n, _)| n == f)?;
        let b = (*b)?;
        let o = b.result.as_ref().ok()?;
        let c = b.cmp?;
        Some((
            b.spec.setting(),
            c.pct[0],
            o.samples_scored as f64 / o.window_ticks as f64,
            [o.perturbed.pos_rms_m * 1e3, o.perturbed.att_rms_rad * 1e3],
        ))
    };
    let present: Vec<(&str, RGBColor)> = FAMILY_COLORS
        .iter()
        .copied()
        .filter(|(f, _)| pts.iter().any(|p| p.family == *f))
        .collect();
    for (panel, area, unit) in [(0usize, &left, "position RMS (mm)"), (1, &right, "attitude RMS (mrad)")] {
        let all_y: Vec<f64> = pts
            .iter()
            .map(|p| p.y[panel])
            .chain(periodic.iter().map(|p| p.1[panel]))
            .filter(|v| *v > 0.0 && v.is_finite())
            .collect();
        let all_x: Vec<f64> = pts.iter().map(|p| p.x).chain(periodic.iter().map(|p| p.0)).collect();
        if all_y.is_empty() || all_x.is_empty() {
            continue;
        }
        let (y0, y1) = bounds(&all_y);
        let (x0, x1) = bounds(&all_x);
        let (x0, x1) = (x0 / 1.15, (x1 * 1.15).min(1.2));
        let (y0, y1) = (y0 / 1.2, y1 * 1.2);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(
                (x0..x1).log_scale().with_key_points(key_points(x0, x1)),
                (y0..y1).log_scale().with_key_points(key_points(y0, y1)),
            )?;
        chart
            .configure_mesh()
            .x_label_formatter(&|v| short(*v))
            .y_label_formatter(&|v| short(*v))
            .x_desc("sample fraction over the same window (samples / ticks)")
            .y_desc(unit)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, AXIS_DESC_SIZE))
            .light_line_style(WHITE)
            .draw()?;
        chart.draw_series(LineSeries::new(
            periodic.iter().map(|p| (p.0, p.1[panel])),
            C_REF.stroke_width(2),
        ))?;
        chart.draw_series(
            periodic
                .iter()
                .map(|p| Circle::new((p.0, p.1[panel]), 2, C_REF.filled())),
        )?;
        for p in periodic.iter().filter(|p| matches!(p.2, 1 | 2 | 5 | 10 | 25 | 50)) {
            chart.draw_series(std::iter::once(
                EmptyElement::at((p.0, p.1[panel]))
                    + Text::new(
                        format!("{}", p.2),
                        (-4, 6),
                        (FONT, LABEL_SIZE).into_font().color(&C_REF),
                    ),
            ))?;
        }
        for (f, color) in &present {
            draw_markers!(
                chart.plotting_area(),
                shape(f),
                *color,
                pts.iter().filter(|p| p.family == *f).map(|p| (p.x, p.y[panel]))
            );
            if let Some((_, _, x, y)) = best_of(f) {
                chart.draw_series(std::iter::once(Circle::new((x, y[panel]), 10, color.stroke_width(2))))?;
            }
        }
    }
    // The shared legend under both panels.
    let font = (FONT, LABEL_SIZE).into_font();
    let mut y = 14;
    legend.draw(&PathElement::new([(40, y), (70, y)], C_REF.stroke_width(2)))?;
    legend.draw(&Text::new(
        "periodic, every whole-tick interval (labels: interval in ticks)",
        (80, y - 8),
        font.clone(),
    ))?;
    for (k, (f, color)) in present.iter().enumerate() {
        y = 14 + 20 * (k as i32 + 1);
        draw_markers!(&legend, shape(f), *color, std::iter::once((55, y)));
        let text = match best_of(f) {
            Some((setting, pct, ..)) => {
                format!("{f}; circled: its best, {setting}, {pct:+.1}% position RMS vs periodic at equal rate")
            }
            None => f.to_string(),
        };
        legend.draw(&Text::new(text, (80, y - 8), font.clone().color(color)))?;
    }
    Ok(())
}

/// A tick label without float noise: 0.05, 0.3, 12.
fn short(v: f64) -> String {
    let s = if v >= 10.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    };
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s.is_empty() || s == "0" {
        format!("{v:.1e}")
    } else {
        s
    }
}

fn bounds(v: &[f64]) -> (f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if hi > lo {
        (lo, hi)
    } else {
        (lo * 0.5, lo * 2.0 + 1e-12)
    }
}
