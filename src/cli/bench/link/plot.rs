//! `link-bench.{png,svg}`: tracking and wire load against the link rate.

use super::row::Row;
use crate::report::plots::style::{draw_legend, AXIS_DESC_SIZE, CAPTION_SIZE, C_GRAY, FONT, LABEL_SIZE, PALETTE};
use crate::report::plots::{Figure, PlotError};
use plotters::coord::Shift;
use plotters::prelude::*;

/// A panel's caption, y axis and value of a row.
type Metric<'a> = (&'static str, &'static str, Box<dyn Fn(&Row) -> f64 + 'a>);

/// `link-bench.{png,svg}`: perturbed position RMS (left) and bytes on the
/// wire per second, both directions (right), against the link rate; one
/// line per policy; `unlimited` drawn at 3x the fastest finite rate.
pub struct LinkFigure<'a> {
    pub rows: &'a [Row],
    pub scenario: String,
    pub duration_s: f64,
    /// Each policy's lowest rate that flies (`--min-rate`), marked on the error panel.
    pub min_rates: Vec<(String, u64)>,
}

impl LinkFigure<'_> {
    fn x_of(&self, r: &Row) -> f64 {
        let fastest = self.rows.iter().filter_map(|r| r.rate_bps).max().unwrap_or(1_000_000);
        r.rate_bps.unwrap_or(fastest * 3) as f64 / 1e6
    }

    fn policies(&self) -> Vec<&str> {
        let mut p: Vec<&str> = Vec::new();
        for r in self.rows {
            if !p.contains(&r.policy.as_str()) {
                p.push(&r.policy);
            }
        }
        p
    }
}

impl Figure for LinkFigure<'_> {
    fn stem(&self) -> String {
        "link-bench".into()
    }

    fn title(&self) -> String {
        "Tracking and wire load against the link rate".into()
    }

    fn subtitle(&self) -> String {
        format!(
            "scenario {}, {} s per run, wall clock, vehicle and ground in two network namespaces; rightmost point: unlimited{}",
            self.scenario,
            self.duration_s,
            if self.min_rates.is_empty() { "" } else { "; dashed: each policy's lowest rate that flies (median over seeds)" }
        )
    }

    fn size(&self) -> (u32, u32) {
        (1400, 650)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<(), PlotError>
    where
        DB::ErrorType: 'static,
    {
        let ok: Vec<&Row> = self.rows.iter().filter(|r| r.error.is_none()).collect();
        let xs: Vec<f64> = ok.iter().map(|r| self.x_of(r)).collect();
        let (x0, x1) = (
            xs.iter().copied().fold(f64::INFINITY, f64::min).min(1.0) * 0.7,
            xs.iter().copied().fold(0.0, f64::max).max(1.0) * 1.4,
        );
        let kbs = |r: &Row| (r.bytes_to_ground + r.bytes_to_vehicle) as f64 / self.duration_s / 1e3;
        let panels = area.split_evenly((1, 2));
        let series: [Metric; 2] = [
            (
                "perturbed-window position RMS",
                "position RMS [mm]",
                Box::new(|r: &Row| r.perturbed_pos_rms_mm),
            ),
            (
                "bytes on the wire, both directions",
                "kB/s",
                Box::new(move |r: &Row| kbs(r)),
            ),
        ];
        for (k, (panel, (caption, y_desc, value))) in panels.iter().zip(series.iter()).enumerate() {
            let ys: Vec<f64> = ok.iter().map(|r| value(r)).filter(|v| *v > 0.0).collect();
            let (y0, y1) = (
                ys.iter().copied().fold(f64::INFINITY, f64::min).min(1.0) * 0.7,
                ys.iter().copied().fold(0.0, f64::max).max(1.0) * 1.5,
            );
            let mut chart = ChartBuilder::on(panel)
                .caption(*caption, (FONT, CAPTION_SIZE))
                .margin(14)
                .x_label_area_size(45)
                .y_label_area_size(65)
                .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("link rate [Mbit/s]")
                .y_desc(*y_desc)
                .label_style((FONT, LABEL_SIZE))
                .axis_desc_style((FONT, AXIS_DESC_SIZE))
                .draw()?;
            for (i, p) in self.policies().into_iter().enumerate() {
                let color = PALETTE[i % PALETTE.len()];
                let mut pts: Vec<(f64, f64)> = ok
                    .iter()
                    .filter(|r| r.policy == p)
                    .map(|r| (self.x_of(r), value(r)))
                    .filter(|(_, y)| *y > 0.0)
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                chart
                    .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
                    .label(p.to_string())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
                chart.draw_series(pts.into_iter().map(|pt| Circle::new(pt, 4, color.filled())))?;
            }
            if k == 1 {
                // What one direction of the link can carry.
                let mut cap: Vec<(f64, f64)> = ok
                    .iter()
                    .filter_map(|r| r.rate_bps.map(|b| (b as f64 / 1e6, b as f64 / 8.0 / 1e3)))
                    .collect();
                cap.sort_by(|a, b| a.0.total_cmp(&b.0));
                cap.dedup();
                chart
                    .draw_series(DashedLineSeries::new(cap, 6, 4, C_GRAY.stroke_width(2)))?
                    .label("link capacity, one direction")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], C_GRAY.stroke_width(2)));
            }
            if let Some(x) = ok.iter().find(|r| r.rate_bps.is_none()).map(|r| self.x_of(r)) {
                chart.draw_series(std::iter::once(Text::new(
                    "unlimited",
                    (x * 0.8, y0 * 1.15),
                    (FONT, LABEL_SIZE).into_font(),
                )))?;
            }
            if k == 0 {
                // Each policy's lowest rate that flies, in its colour.
                for (i, p) in self.policies().into_iter().enumerate() {
                    if let Some((_, bps)) = self.min_rates.iter().find(|(q, _)| q == p) {
                        let x = *bps as f64 / 1e6;
                        let color = PALETTE[i % PALETTE.len()];
                        chart.draw_series(DashedLineSeries::new(
                            vec![(x, y0), (x, y1)],
                            4,
                            4,
                            color.stroke_width(1),
                        ))?;
                    }
                }
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    }
}
