//! capacity.{png,svg}: p99 end-to-end latency, control CPU and CPU per loop
//! against the number of loops, one line per policy.

use super::Capacity;
use crate::report::plots::style::{draw_legend, CAPTION_SIZE, C_GRAY, FONT, LABEL_SIZE, PALETTE};
use crate::report::plots::{self, Figure, PlotError};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

struct CapacityPlot<'a>(&'a Capacity);

/// Write the figure into `dir`; the files written.
pub fn save(r: &Capacity, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    plots::save(&CapacityPlot(r), dir)
}

/// One panel: `pick` of every step that ran, per policy, against log2 N.
struct Panel {
    title: &'static str,
    y_desc: &'static str,
    pick: fn(&super::Step) -> f64,
    /// A reference level (the one-tick latency budget), if any.
    level: Option<f64>,
}

impl Figure for CapacityPlot<'_> {
    fn stem(&self) -> String {
        "capacity".into()
    }

    fn title(&self) -> String {
        format!(
            "Loops per graph on this machine: {} scenario, {:.0} s real-time steps",
            self.0.scenario, self.0.step_s
        )
    }

    fn subtitle(&self) -> String {
        format!(
            "{}; hollow markers: the step broke the capacity criterion",
            self.0.machine.describe()
        )
    }

    fn size(&self) -> (u32, u32) {
        (1500, 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError>
    where
        DB::ErrorType: 'static,
    {
        let dt_us = self
            .0
            .policies
            .first()
            .and_then(|p| p.steps.first())
            .map_or(2000.0, |s| s.machine.period_ns as f64 * 1e-3);
        let panels = [
            Panel {
                title: "end-to-end latency p99 (us), over all loops",
                y_desc: "us",
                pick: |s| s.e2e_p99_us,
                level: Some(dt_us),
            },
            Panel {
                title: "sampler + controller CPU (% of one core)",
                y_desc: "% of a core",
                pick: |s| s.control_core_share * 100.0,
                level: Some(100.0),
            },
            Panel {
                title: "CPU per loop (ms per second of flight): solid control, dashed plant",
                y_desc: "ms / loop / s",
                pick: |s| s.control_ms_per_loop_s,
                level: None,
            },
        ];
        let areas = root.split_evenly((1, 3));
        let max_n = self
            .0
            .policies
            .iter()
            .flat_map(|p| p.steps.iter().map(|s| s.loops))
            .max()
            .unwrap_or(1)
            .max(2) as f64;
        for (area, panel) in areas.iter().zip(&panels) {
            let mut values: Vec<f64> = self
                .0
                .policies
                .iter()
                .flat_map(|p| p.steps.iter().map(panel.pick))
                .filter(|v| v.is_finite() && *v > 0.0)
                .collect();
            if panel.level.is_none() {
                values.extend(
                    self.0
                        .policies
                        .iter()
                        .flat_map(|p| p.steps.iter().map(|s| s.plant_ms_per_loop_s))
                        .filter(|v| v.is_finite() && *v > 0.0),
                );
            }
            values.extend(panel.level);
            let lo = values.iter().copied().fold(f64::INFINITY, f64::min).min(1.0) * 0.7;
            let hi = values.iter().copied().fold(1.0f64, f64::max) * 1.5;
            let mut chart = ChartBuilder::on(area)
                .caption(panel.title, (FONT, CAPTION_SIZE))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d((0.8..max_n * 1.25).log_scale(), (lo..hi).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("loops N")
                .y_desc(panel.y_desc)
                .label_style((FONT, LABEL_SIZE))
                .draw()?;
            if let Some(level) = panel.level {
                chart.draw_series(LineSeries::new(
                    [(0.8, level), (max_n * 1.25, level)],
                    C_GRAY.stroke_width(2),
                ))?;
            }
            for (pi, p) in self.0.policies.iter().enumerate() {
                let color = PALETTE[pi % PALETTE.len()];
                let pts: Vec<(f64, f64, bool)> = p
                    .steps
                    .iter()
                    .map(|s| (s.loops as f64, (panel.pick)(s), s.held))
                    .filter(|(_, v, _)| v.is_finite() && *v > 0.0)
                    .collect();
                chart
                    .draw_series(LineSeries::new(
                        pts.iter().map(|&(x, y, _)| (x, y)),
                        color.stroke_width(2),
                    ))?
                    .label(format!("{} (capacity {})", p.policy, p.capacity))
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2)));
                chart.draw_series(pts.iter().map(|&(x, y, held)| {
                    let style = if held { color.filled() } else { color.stroke_width(2) };
                    Circle::new((x, y), 4, style)
                }))?;
                if panel.level.is_none() {
                    let plant: Vec<(f64, f64)> = p
                        .steps
                        .iter()
                        .map(|s| (s.loops as f64, s.plant_ms_per_loop_s))
                        .filter(|(_, v)| v.is_finite() && *v > 0.0)
                        .collect();
                    chart.draw_series(DashedLineSeries::new(plant, 6, 4, color.stroke_width(1)))?;
                }
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    }
}
