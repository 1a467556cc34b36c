//! Fig. 5: the quaternion's vector part against the reference, and the
//! attitude error angle.

use super::panel::{decimate, line_panel, Line, MAX_PTS};
use super::style::{C_PURPLE, C_REF, C_X, C_Y, C_Z};
use super::{Figure, Res, RunData};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Fig. 5: attitude tracking.
pub struct Attitude<'a, 'b>(pub &'b RunData<'a>);

impl Figure for Attitude<'_, '_> {
    fn stem(&self) -> String {
        "attitude".into()
    }

    fn title(&self) -> String {
        "Attitude tracking: quaternion vector part vs reference, and error angle (cf. paper Fig. 5)".into()
    }

    fn subtitle(&self) -> String {
        self.0.subtitle()
    }

    fn size(&self) -> (u32, u32) {
        (1500, 900)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        let d = self.0;
        let tr = &d.traj;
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
