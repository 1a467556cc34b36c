//! One look for every figure of the project (report, sweep, eval): the
//! palette, the font and its sizes, the legend.

use plotters::prelude::*;

/// The one font family.
pub const FONT: &str = "sans-serif";
/// Figure title, px.
pub const TITLE_SIZE: u32 = 24;
/// The line under the title, px.
pub const SUBTITLE_SIZE: u32 = 15;
/// Colour of the line under the title.
pub const SUBTITLE_COLOR: RGBColor = RGBColor(80, 80, 80);
/// A panel's caption, px.
pub const CAPTION_SIZE: u32 = 17;
/// Tick labels, legend entries and in-plot text, px.
pub const LABEL_SIZE: u32 = 13;
/// Axis descriptions where they are set apart from the tick labels, px.
pub const AXIS_DESC_SIZE: u32 = 16;
/// The light grid lines.
pub const GRID: RGBColor = RGBColor(235, 235, 235);

/// x (and the first of three channels).
pub const C_X: RGBColor = RGBColor(214, 39, 40);
/// y.
pub const C_Y: RGBColor = RGBColor(44, 160, 44);
/// z.
pub const C_Z: RGBColor = RGBColor(31, 119, 180);
/// A reference curve.
pub const C_REF: RGBColor = RGBColor(20, 20, 20);
/// Orange.
pub const C_ORANGE: RGBColor = RGBColor(255, 127, 14);
/// Purple (error norms).
pub const C_PURPLE: RGBColor = RGBColor(148, 103, 189);
/// Markers, guides and legend borders.
pub const C_GRAY: RGBColor = RGBColor(140, 140, 140);
/// Categorical colours, in order, for series with no colour of their own.
pub const PALETTE: [RGBColor; 8] = [
    C_Z,
    C_X,
    C_Y,
    C_ORANGE,
    C_PURPLE,
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// The legend every chart here uses, at `pos`.
pub fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
) -> Result<(), super::PlotError>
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
        .label_font((FONT, LABEL_SIZE))
        .draw()?;
    Ok(())
}
