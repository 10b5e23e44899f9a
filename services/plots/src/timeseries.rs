//! A two-panel time-series figure: a title, then two stacked panels over the same time axis,
//! each with its own y axis (linear, or logarithmic when its values span more than a decade),
//! caption and legend, and spans of the time axis shaded in both panels (for example the
//! intervals in which a correlator was not locked).
//!
//! Each panel is drawn in a fixed order whatever the order of its [`Layer`]s: the grid, the
//! shaded spans, the bands, the reference lines, then the points, so that the data are never
//! hidden.

use std::path::Path;

use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

pub use plotters::style::RGBColor;

use crate::fonts::{bold, ensure_fonts, font};
use crate::ticks::{TickFormat, AXIS_LABELS};
use crate::PlotError;

/// Pixel size of a time-series figure.
pub const SIZE: (u32, u32) = (1400, 1000);
/// Height of the title strip, pixels.
const TITLE_H: u32 = 56;
/// Width of the legend column right of each panel, pixels.
const LEGEND_W: u32 = 330;
/// Share of the panels' height that goes to the upper panel.
const TOP_SHARE: f64 = 0.56;
/// Room above and below the data on a linear y axis, as a share of the data's span.
const Y_PAD: f64 = 0.06;
/// Room above and below the data on a logarithmic y axis, as a factor.
const LOG_PAD: f64 = 1.3;
/// A [`YScale::LogIfWide`] axis is logarithmic when its largest value exceeds its smallest by
/// more than this factor: a decade.
const LOG_SPAN: f64 = 10.0;
/// Radius of a point marker, pixels.
const MARKER_R: u32 = 3;
/// Width of an error bar's caps (and diameter of its marker), pixels.
const ERROR_CAP_PX: u32 = 8;
/// Dash and gap of a dashed reference line, pixels.
const DASH: (u32, u32) = (10, 6);
/// Colour of the grid lines (at the labelled ticks only: finer lines would stripe the shades).
const GRID: RGBColor = RGBColor(215, 215, 215);
/// Opacity of the shaded spans, which lie over the grid and under the data.
const SHADE_ALPHA: f64 = 0.75;

/// A figure of two stacked panels over one time axis.
#[derive(Debug, Clone)]
pub struct Figure {
    /// Title, across the top.
    pub title: String,
    /// Description of the time axis with its unit, under each panel.
    pub x_desc: String,
    /// The upper panel.
    pub top: Panel,
    /// The lower panel.
    pub bottom: Panel,
    /// Spans of the time axis shaded in both panels, each kind with its own legend entry
    /// (listed only when it has spans).
    pub shades: Vec<Shade>,
}

/// One panel: a y axis and what is drawn against it.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Description of the y axis with its unit.
    pub y_desc: String,
    /// A line of text above the panel (a fit's parameters, say); none if `None`.
    pub caption: Option<String>,
    /// The y axis's scale.
    pub y_scale: YScale,
    /// What is drawn.
    pub layers: Vec<Layer>,
}

/// How a panel's y axis is scaled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum YScale {
    /// Linear.
    Linear,
    /// Logarithmic if every value is positive and they span more than a decade, else linear.
    LogIfWide,
    /// Linear over the central 99 % of the values (and every reference line): a few extreme
    /// values (the wide band of a first holdover, say) run off the axis instead of flattening
    /// everything else.
    Central,
}

/// The share of a [`YScale::Central`] axis's values cut off at each end.
const CENTRAL_TAIL: f64 = 0.005;

/// A point with an optional symmetric error bar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Time, in the figure's x unit.
    pub x: f64,
    /// Value, in the panel's y unit.
    pub y: f64,
    /// Half-length of the error bar in y's unit; no bar if it is not a positive number.
    pub err: f64,
}

/// A band's extent at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandPoint {
    /// Time, in the figure's x unit.
    pub x: f64,
    /// Lower edge, in the panel's y unit.
    pub lo: f64,
    /// Upper edge, in the panel's y unit.
    pub hi: f64,
}

/// Something drawn in a panel.
#[derive(Debug, Clone)]
pub enum Layer {
    /// Markers, with error bars where they have one. Non-finite points are skipped.
    Points {
        /// Legend text.
        label: String,
        /// Marker colour.
        color: RGBColor,
        /// The points.
        points: Vec<Point>,
    },
    /// A filled band between `lo` and `hi`, joined linearly between consecutive points sorted
    /// by time; a non-finite point breaks it (so a gap in the data is a gap in the band).
    Band {
        /// Legend text.
        label: String,
        /// Fill colour (opaque; a later band is drawn over an earlier one).
        color: RGBColor,
        /// The band's extent over time.
        points: Vec<BandPoint>,
    },
    /// A horizontal reference line across the panel.
    HLine {
        /// Legend text; no legend entry if `None`.
        label: Option<String>,
        /// Line colour.
        color: RGBColor,
        /// Its y, in the panel's unit.
        y: f64,
        /// Dashed instead of solid.
        dashed: bool,
    },
}

/// Spans of the time axis shaded in both panels.
#[derive(Debug, Clone)]
pub struct Shade {
    /// Legend text.
    pub label: String,
    /// Fill colour (opaque, so choose a light one).
    pub color: RGBColor,
    /// `(start, end)` spans in the figure's x unit.
    pub spans: Vec<(f64, f64)>,
}

/// Writes `fig` to `path` as a PNG of [`SIZE`]. The parent directory must exist.
pub fn write_png(path: &Path, fig: &Figure) -> Result<(), PlotError> {
    ensure_fonts()?;
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    draw_figure(&root, fig).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

/// Writes a figure of [`SIZE`] that holds only `title` and, centred, the lines of `message`:
/// for a link with nothing to plot, so that the file still says why.
pub fn message_png(path: &Path, title: &str, message: &[&str]) -> Result<(), PlotError> {
    ensure_fonts()?;
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    draw_message(&root, title, message).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

/// The spans covered by samples at `centres`, each `half_width` either side, merged where
/// they touch or overlap; sorted, non-finite centres skipped. A run of consecutive grid
/// intervals becomes one span.
pub fn merge_spans(centres: impl IntoIterator<Item = f64>, half_width: f64) -> Vec<(f64, f64)> {
    let mut c: Vec<f64> = centres.into_iter().filter(|v| v.is_finite()).collect();
    c.sort_by(f64::total_cmp);
    // Grid times are sums of floats: "touching" allows for their rounding.
    let slack = half_width.abs() * 1e-6;
    let mut out: Vec<(f64, f64)> = Vec::new();
    for v in c {
        let (lo, hi) = (v - half_width, v + half_width);
        match out.last_mut() {
            Some(last) if lo <= last.1 + slack => last.1 = last.1.max(hi),
            _ => out.push((lo, hi)),
        }
    }
    out
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Text anchored at its centre.
const CENTRE: Pos = Pos {
    h_pos: HPos::Center,
    v_pos: VPos::Center,
};
/// Text anchored at its left end, centred vertically.
const LEFT_CENTRE: Pos = Pos {
    h_pos: HPos::Left,
    v_pos: VPos::Center,
};

fn draw_figure<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let (w, _) = root.dim_in_pixel();
    let (title, body) = root.split_vertically(TITLE_H);
    title.draw(&Text::new(
        fig.title.clone(),
        ((w / 2) as i32, (TITLE_H / 2) as i32),
        bold(24).pos(CENTRE),
    ))?;
    let (_, h) = body.dim_in_pixel();
    let (top, bottom) = body.split_vertically((f64::from(h) * TOP_SHARE) as u32);
    let x = x_range(fig);
    draw_panel(&top, &fig.top, &fig.shades, x, &fig.x_desc)?;
    draw_panel(&bottom, &fig.bottom, &fig.shades, x, &fig.x_desc)
}

fn draw_message<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    message: &[&str],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let (w, h) = root.dim_in_pixel();
    let cx = (w / 2) as i32;
    root.draw(&Text::new(
        title.to_owned(),
        (cx, (TITLE_H / 2) as i32),
        bold(24).pos(CENTRE),
    ))?;
    const LINE_H: i32 = 40;
    let first = (h / 2) as i32 - LINE_H * (message.len() as i32 - 1) / 2;
    for (i, line) in message.iter().enumerate() {
        let style = if i == 0 { bold(32) } else { font(22) };
        root.draw(&Text::new(
            (*line).to_owned(),
            (cx, first + LINE_H * i as i32),
            style.pos(CENTRE),
        ))?;
    }
    Ok(())
}

/// The y axis a panel gets.
#[derive(Debug, Clone, Copy, PartialEq)]
enum YAxis {
    Linear(f64, f64),
    Log(f64, f64),
}

/// Every y value a panel shows: points with their error bars, bands, reference lines.
fn y_values(panel: &Panel) -> Vec<f64> {
    let mut v = Vec::new();
    for layer in &panel.layers {
        match layer {
            Layer::Points { points, .. } => {
                for p in points.iter().filter(|p| p.x.is_finite()) {
                    if p.err > 0.0 && p.err.is_finite() {
                        v.extend([p.y - p.err, p.y + p.err]);
                    } else {
                        v.push(p.y);
                    }
                }
            }
            Layer::Band { points, .. } => {
                v.extend(points.iter().flat_map(|b| [b.lo, b.hi]));
            }
            Layer::HLine { y, .. } => v.push(*y),
        }
    }
    v.retain(|y| y.is_finite());
    v
}

/// Smallest and largest of `values`, or `None` if there are none.
fn extent(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values.into_iter().fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// The panel's y axis: its values padded, logarithmic if asked for and they span a decade.
fn y_axis(panel: &Panel) -> YAxis {
    let values = y_values(panel);
    let Some((lo, hi)) = extent(values.iter().copied()) else {
        return YAxis::Linear(-1.0, 1.0);
    };
    if panel.y_scale == YScale::LogIfWide && lo > 0.0 && hi / lo > LOG_SPAN {
        return YAxis::Log(lo / LOG_PAD, hi * LOG_PAD);
    }
    let (lo, hi) = if panel.y_scale == YScale::Central {
        let mut v = values.clone();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        let lines = panel.layers.iter().filter_map(|l| match l {
            Layer::HLine { y, .. } if y.is_finite() => Some(*y),
            _ => None,
        });
        extent(lines.chain([at(CENTRAL_TAIL), at(1.0 - CENTRAL_TAIL)])).unwrap_or((lo, hi))
    } else {
        (lo, hi)
    };
    let span = hi - lo;
    if span > 0.0 {
        YAxis::Linear(lo - Y_PAD * span, hi + Y_PAD * span)
    } else {
        // A single value: centre it with room of a tenth of itself, at least 1.
        let room = (0.1 * lo.abs()).max(1.0);
        YAxis::Linear(lo - room, hi + room)
    }
}

/// The time axis: every point, band and shade, or 0..1 if there are none.
fn x_range(fig: &Figure) -> (f64, f64) {
    let mut xs = Vec::new();
    for panel in [&fig.top, &fig.bottom] {
        for layer in &panel.layers {
            match layer {
                Layer::Points { points, .. } => xs.extend(points.iter().map(|p| p.x)),
                Layer::Band { points, .. } => xs.extend(points.iter().map(|b| b.x)),
                Layer::HLine { .. } => {}
            }
        }
    }
    xs.extend(
        fig.shades
            .iter()
            .flat_map(|s| s.spans.iter().flat_map(|&(a, b)| [a, b])),
    );
    match extent(xs.into_iter().filter(|x| x.is_finite())) {
        Some((lo, hi)) if hi > lo => (lo, hi),
        Some((lo, _)) => (lo - 0.5, lo + 0.5),
        None => (0.0, 1.0),
    }
}

/// How a legend entry is drawn.
enum Swatch {
    /// A marker, with an error bar through it if the points have them.
    Marker(RGBColor, bool),
    Fill(RGBColor),
    Shade(RGBColor),
    Line(RGBColor, bool),
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    shades: &[Shade],
    x: (f64, f64),
    x_desc: &str,
) -> DrawResult<DB> {
    let (w, _) = area.dim_in_pixel();
    let (plot, legend) = area.split_horizontally(w.saturating_sub(LEGEND_W));
    let mut builder = ChartBuilder::on(&plot);
    builder
        .margin_top(8)
        .margin_left(15)
        .margin_right(20)
        .margin_bottom(8)
        .x_label_area_size(50)
        .y_label_area_size(100);
    if let Some(c) = &panel.caption {
        builder.caption(c, font(18));
    }
    let top = match y_axis(panel) {
        YAxis::Linear(lo, hi) => {
            let mut chart = builder.build_cartesian_2d(x.0..x.1, lo..hi)?;
            let ticks = TickFormat::linear(lo, hi, AXIS_LABELS);
            draw_content(&mut chart, panel, shades, x_desc, (lo, hi), &|v| {
                ticks.label(*v)
            })?;
            chart.plotting_area().get_base_pixel().1
        }
        YAxis::Log(lo, hi) => {
            let mut chart = builder.build_cartesian_2d(x.0..x.1, (lo..hi).log_scale())?;
            let ticks = TickFormat::log(lo, hi, AXIS_LABELS);
            draw_content(&mut chart, panel, shades, x_desc, (lo, hi), &|v| {
                ticks.log_label(*v)
            })?;
            chart.plotting_area().get_base_pixel().1
        }
    };
    let mut entries: Vec<(String, Swatch)> = Vec::new();
    for layer in &panel.layers {
        match layer {
            Layer::Points {
                label,
                color,
                points,
            } => {
                let bars = points.iter().any(|p| p.err > 0.0 && p.err.is_finite());
                entries.push((label.clone(), Swatch::Marker(*color, bars)));
            }
            Layer::Band { label, color, .. } => entries.push((label.clone(), Swatch::Fill(*color))),
            Layer::HLine {
                label: Some(label),
                color,
                dashed,
                ..
            } => entries.push((label.clone(), Swatch::Line(*color, *dashed))),
            Layer::HLine { label: None, .. } => {}
        }
    }
    for s in shades.iter().filter(|s| !s.spans.is_empty()) {
        entries.push((s.label.clone(), Swatch::Shade(s.color)));
    }
    draw_legend(&legend, &entries, top - area.get_base_pixel().1)
}

fn draw_content<DB, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, Y>>,
    panel: &Panel,
    shades: &[Shade],
    x_desc: &str,
    (y_lo, y_hi): (f64, f64),
    y_fmt: &dyn Fn(&f64) -> String,
) -> DrawResult<DB>
where
    DB: DrawingBackend,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(&panel.y_desc)
        .y_label_formatter(y_fmt)
        .axis_desc_style(font(18))
        .label_style(font(15))
        .bold_line_style(GRID)
        .light_line_style(TRANSPARENT)
        .draw()?;
    for s in shades {
        let fill = s.color.mix(SHADE_ALPHA).filled();
        chart.draw_series(
            s.spans
                .iter()
                .map(|&(a, b)| Rectangle::new([(a, y_lo), (b, y_hi)], fill)),
        )?;
    }
    for layer in &panel.layers {
        if let Layer::Band { color, points, .. } = layer {
            for run in band_runs(points) {
                // A band beyond the axis (YScale::Central) is drawn to its edge.
                let c = |y: f64| y.clamp(y_lo, y_hi);
                if let [only] = run[..] {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(only.x, c(only.lo)), (only.x, c(only.hi))],
                        color.stroke_width(3),
                    )))?;
                } else {
                    let mut outline: Vec<(f64, f64)> = run.iter().map(|b| (b.x, c(b.hi))).collect();
                    outline.extend(run.iter().rev().map(|b| (b.x, c(b.lo))));
                    chart.draw_series(std::iter::once(Polygon::new(outline, color.filled())))?;
                }
            }
        }
    }
    let (x0, x1) = {
        let r = chart.x_range();
        (r.start, r.end)
    };
    for layer in &panel.layers {
        if let Layer::HLine {
            color, y, dashed, ..
        } = layer
        {
            if !(y_lo..=y_hi).contains(y) {
                continue;
            }
            let style = color.stroke_width(2);
            if *dashed {
                chart.draw_series(DashedLineSeries::new(
                    [(x0, *y), (x1, *y)],
                    DASH.0,
                    DASH.1,
                    style,
                ))?;
            } else {
                chart.draw_series(LineSeries::new([(x0, *y), (x1, *y)], style))?;
            }
        }
    }
    for layer in &panel.layers {
        if let Layer::Points { color, points, .. } = layer {
            // Points beyond the axis (YScale::Central) are left out.
            let shown = points
                .iter()
                .filter(|p| p.x.is_finite() && (y_lo..=y_hi).contains(&p.y));
            let (bars, plain): (Vec<&Point>, Vec<&Point>) =
                shown.partition(|p| p.err > 0.0 && p.err.is_finite());
            chart.draw_series(bars.iter().map(|p| {
                // A logarithmic axis has no room below zero: the bar stops at the axis.
                let lo = (p.y - p.err).max(y_lo);
                ErrorBar::new_vertical(
                    p.x,
                    lo,
                    p.y,
                    p.y + p.err,
                    color.filled().stroke_width(1),
                    ERROR_CAP_PX,
                )
            }))?;
            chart.draw_series(
                plain
                    .iter()
                    .map(|p| Circle::new((p.x, p.y), MARKER_R, color.filled())),
            )?;
        }
    }
    Ok(())
}

/// Runs of consecutive finite band points, sorted by time.
fn band_runs(points: &[BandPoint]) -> Vec<Vec<BandPoint>> {
    let mut sorted: Vec<BandPoint> = points.to_vec();
    sorted.sort_by(|a, b| a.x.total_cmp(&b.x));
    let mut runs = Vec::new();
    let mut run = Vec::new();
    for b in sorted {
        if b.x.is_finite() && b.lo.is_finite() && b.hi.is_finite() {
            run.push(b);
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}

/// Draws the legend entries as a framed box at the top of `area`, starting at height `top`.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Swatch)],
    top: i32,
) -> DrawResult<DB> {
    const ROW_H: i32 = 28;
    const PAD: i32 = 10;
    const SWATCH_W: i32 = 30;
    if entries.is_empty() {
        return Ok(());
    }
    let (w, _) = area.dim_in_pixel();
    let (left, right) = (5, w as i32 - 10);
    let bottom = top + 2 * PAD + ROW_H * entries.len() as i32;
    area.draw(&Rectangle::new(
        [(left, top), (right, bottom)],
        WHITE.filled(),
    ))?;
    area.draw(&Rectangle::new(
        [(left, top), (right, bottom)],
        RGBColor(190, 190, 190).stroke_width(1),
    ))?;
    let style = font(16);
    let text_x = left + PAD + SWATCH_W + 10;
    for (i, (label, swatch)) in entries.iter().enumerate() {
        let y = top + PAD + ROW_H * i as i32 + ROW_H / 2;
        let (sx0, sx1) = (left + PAD, left + PAD + SWATCH_W);
        match swatch {
            Swatch::Marker(c, bars) => {
                if *bars {
                    area.draw(&PathElement::new(
                        vec![((sx0 + sx1) / 2, y - 9), ((sx0 + sx1) / 2, y + 9)],
                        c.stroke_width(1),
                    ))?;
                }
                area.draw(&Circle::new(((sx0 + sx1) / 2, y), MARKER_R + 1, c.filled()))?;
            }
            Swatch::Fill(c) | Swatch::Shade(c) => {
                let fill = match swatch {
                    Swatch::Shade(_) => c.mix(SHADE_ALPHA).filled(),
                    _ => c.filled(),
                };
                area.draw(&Rectangle::new([(sx0, y - 9), (sx1, y + 9)], fill))?;
                area.draw(&Rectangle::new(
                    [(sx0, y - 9), (sx1, y + 9)],
                    RGBColor(150, 150, 150).stroke_width(1),
                ))?;
            }
            Swatch::Line(c, dashed) => {
                let style = c.stroke_width(2);
                if *dashed {
                    let mid = (sx0 + sx1) / 2;
                    area.draw(&PathElement::new(vec![(sx0, y), (mid - 3, y)], style))?;
                    area.draw(&PathElement::new(vec![(mid + 3, y), (sx1, y)], style))?;
                } else {
                    area.draw(&PathElement::new(vec![(sx0, y), (sx1, y)], style))?;
                }
            }
        }
        area.draw(&Text::new(
            label.clone(),
            (text_x, y),
            style.pos(LEFT_CENTRE),
        ))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    const SHADE: RGBColor = RGBColor(255, 200, 120);
    const MARKER: RGBColor = RGBColor(20, 90, 200);

    fn panel(y_scale: YScale, points: &[(f64, f64, f64)]) -> Panel {
        Panel {
            y_desc: "y [ps]".to_owned(),
            caption: None,
            y_scale,
            layers: vec![Layer::Points {
                label: "p".to_owned(),
                color: MARKER,
                points: points
                    .iter()
                    .map(|&(x, y, err)| Point { x, y, err })
                    .collect(),
            }],
        }
    }

    #[test]
    fn touching_intervals_merge_into_one_span() {
        let spans = merge_spans([5.0, 1.0, 0.0, f64::NAN, 2.0], 0.5);
        assert_eq!(spans, vec![(-0.5, 2.5), (4.5, 5.5)]);
        assert!(merge_spans([], 0.5).is_empty());
    }

    /// 999 values in 0..=9.98 and one of 1e6: a central axis spans the many (padded), a
    /// linear one the extreme.
    #[test]
    fn a_central_y_axis_leaves_the_extreme_values_off() {
        let mut pts: Vec<(f64, f64, f64)> = (0..999)
            .map(|i| (i as f64, i as f64 / 100.0, 0.0))
            .collect();
        pts.push((999.0, 1e6, 0.0));
        let YAxis::Linear(lo, hi) = y_axis(&panel(YScale::Central, &pts)) else {
            panic!("linear");
        };
        // The 0.5 % and 99.5 % quantiles: 0.05 and 9.94, padded by 6 % of their span.
        assert!((lo - (0.05 - 0.06 * 9.89)).abs() < 1e-9, "{lo}");
        assert!((hi - (9.94 + 0.06 * 9.89)).abs() < 1e-9, "{hi}");
        let YAxis::Linear(_, hi) = y_axis(&panel(YScale::Linear, &pts)) else {
            panic!("linear");
        };
        assert!(hi > 1e6);
    }

    #[test]
    fn a_y_axis_goes_logarithmic_only_past_a_decade_of_positive_values() {
        let wide = panel(YScale::LogIfWide, &[(0.0, 2.0, 0.0), (1.0, 300.0, 0.0)]);
        assert_eq!(y_axis(&wide), YAxis::Log(2.0 / LOG_PAD, 300.0 * LOG_PAD));
        let narrow = panel(YScale::LogIfWide, &[(0.0, 10.0, 0.0), (1.0, 20.0, 0.0)]);
        assert_eq!(y_axis(&narrow), YAxis::Linear(9.4, 20.6));
        let linear = panel(YScale::Linear, &[(0.0, 2.0, 0.0), (1.0, 300.0, 0.0)]);
        assert!(matches!(y_axis(&linear), YAxis::Linear(..)));
        // Error bars widen the axis: 0 +- 5 and 10 +- 5 span -5..15.
        let bars = panel(YScale::Linear, &[(0.0, 0.0, 5.0), (1.0, 10.0, 5.0)]);
        assert_eq!(y_axis(&bars), YAxis::Linear(-6.2, 16.2));
    }

    #[test]
    fn a_figure_draws_its_shades_and_points() {
        let fig = Figure {
            title: "test figure".to_owned(),
            x_desc: "time [s]".to_owned(),
            top: panel(
                YScale::Linear,
                &[(1.0, 0.0, 3.0), (2.0, 1.0, 2.0), (3.0, -1.0, 1.0)],
            ),
            bottom: panel(YScale::LogIfWide, &[(1.0, 1.0, 0.0), (3.0, 500.0, 0.0)]),
            shades: vec![Shade {
                label: "searching".to_owned(),
                color: SHADE,
                spans: merge_spans([-0.5, 0.5], 0.5),
            }],
        };
        let path = std::env::temp_dir().join("skyclock-plots-timeseries.png");
        write_png(&path, &fig).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes[..8], PNG_SIGNATURE);

        let (w, h) = SIZE;
        let mut buf = vec![0u8; (3 * w * h) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            ensure_fonts().unwrap();
            draw_figure(&root, &fig).unwrap();
            root.present().unwrap();
        }
        let count = |c: RGBColor| {
            let near = |a: u8, b: u8| (i32::from(a) - i32::from(b)).abs() <= 2;
            buf.chunks_exact(3)
                .filter(|p| near(p[0], c.0) && near(p[1], c.1) && near(p[2], c.2))
                .count()
        };
        // The shade over white, as it lies over the plot's background.
        let over_white = |c: u8| (255.0 - (255.0 - f64::from(c)) * SHADE_ALPHA).round() as u8;
        let shade = RGBColor(
            over_white(SHADE.0),
            over_white(SHADE.1),
            over_white(SHADE.2),
        );
        // The shade covers a quarter of each panel's time axis; the markers are a few dozen
        // pixels each.
        assert!(count(shade) > 50_000, "shade: {} px", count(shade));
        assert!(count(MARKER) > 100, "markers: {} px", count(MARKER));
    }
}
