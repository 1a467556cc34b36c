//! Latency percentile curves of every histogram in the nodes' interval logs.

use super::panel::{fmt_num, y_range, Line};
use super::style::{draw_legend, CAPTION_SIZE, FONT, GRID, LABEL_SIZE, PALETTE};
use super::{Figure, Res, RunData, TaggedHist};
use plotters::coord::Shift;
use plotters::prelude::*;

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
            .caption(caption, (FONT, CAPTION_SIZE))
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
            .label_style((FONT, LABEL_SIZE))
            .light_line_style(GRID)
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
    fn stem(&self) -> String {
        "latency".into()
    }

    fn title(&self) -> String {
        "Latency percentiles per hop and per node (hdrhistogram interval logs)".into()
    }

    fn subtitle(&self) -> String {
        self.0.subtitle()
    }

    fn size(&self) -> (u32, u32) {
        (1600, 700)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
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
