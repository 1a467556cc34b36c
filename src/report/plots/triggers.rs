//! Fig. 6: the trigger stamps with V_a and V_b, two zooms along the holds,
//! and m_k.

use super::panel::{decimate, fmt_num, y_range, Line};
use super::style::{draw_legend, CAPTION_SIZE, C_GRAY, C_ORANGE, C_REF, C_X, C_Y, C_Z, FONT, GRID, LABEL_SIZE};
use super::{Curve, Figure, Res, RunData, SampleRow};
use crate::report::data::v_of;
use nalgebra::{Matrix2, Vector2};
use plotters::coord::Shift;
use plotters::prelude::*;
use selftrig_runtime::scenario::{PolicyKind, ReferenceKind};
use std::ops::Range;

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
                (FONT, CAPTION_SIZE),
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
            .label_style((FONT, LABEL_SIZE))
            .light_line_style(GRID)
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

impl Triggers<'_, '_> {
    /// The title names the reference V_b was designed against, or says there is none.
    fn title_text(&self) -> String {
        let d = self.0;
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
        format!("Trigger stamps, V_a and V_b (cf. paper Fig. 6); {what}")
    }
}

impl Figure for Triggers<'_, '_> {
    fn stem(&self) -> String {
        "triggers".into()
    }

    fn title(&self) -> String {
        self.title_text()
    }

    fn subtitle(&self) -> String {
        self.0.subtitle()
    }

    fn size(&self) -> (u32, u32) {
        (1500, 1200)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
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
                        (FONT, CAPTION_SIZE),
                    )
                    .margin(8)
                    .x_label_area_size(32)
                    .y_label_area_size(62)
                    .build_cartesian_2d(d.x_range(), yr.clone().log_scale())?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc("V")
                .label_style((FONT, LABEL_SIZE))
                .light_line_style(GRID)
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
                (FONT, CAPTION_SIZE),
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
            .label_style((FONT, LABEL_SIZE))
            .light_line_style(GRID)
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
