//! Histogram of the inter-sample intervals m_k.

use super::panel::fmt_num;
use super::style::{CAPTION_SIZE, C_Z, FONT, LABEL_SIZE};
use super::{Figure, Res, RunData};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Histogram of the inter-sample intervals.
pub struct Intervals<'a, 'b>(pub &'b RunData<'a>);

impl Figure for Intervals<'_, '_> {
    fn stem(&self) -> String {
        "intervals".into()
    }

    fn title(&self) -> String {
        "Histogram of inter-sample intervals m_k".into()
    }

    fn subtitle(&self) -> String {
        self.0.subtitle()
    }

    fn size(&self) -> (u32, u32) {
        (1100, 650)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Res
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
        let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{} samples, mean interval {mean_ms:.2} ms; bar label: count (share of run time in holds of that length)", d.samples.len()),
                (FONT, CAPTION_SIZE),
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
            .label_style((FONT, LABEL_SIZE))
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
                        TextStyle::from((FONT, LABEL_SIZE).into_font()).pos(plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Bottom,
                        )),
                    )
                }),
        )?;
        Ok(())
    }
}
