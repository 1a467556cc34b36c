//! Fig. 3: position and velocity tracking, and their error norms.

use super::panel::{decimate, line_panel, Line, MAX_PTS};
use super::style::{C_PURPLE, C_REF, C_X, C_Y, C_Z};
use super::{Figure, Res, RunData};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Fig. 3: position and velocity tracking.
pub struct Tracking<'a, 'b>(pub &'b RunData<'a>);

impl Figure for Tracking<'_, '_> {
    fn stem(&self) -> String {
        "tracking".into()
    }

    fn title(&self) -> String {
        "Position and velocity tracking vs reference (cf. paper Fig. 3)".into()
    }

    fn subtitle(&self) -> String {
        self.0.subtitle()
    }

    fn size(&self) -> (u32, u32) {
        (1500, 1250)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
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
