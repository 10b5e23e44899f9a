//! PNG figures for the offline CLI: sync traces (precision against time) and precision-shadow
//! world maps, after the figures of arXiv:2311.11155.
//!
//! Plain data in, PNG file out: nothing here knows about the sky model. Text is set in DejaVu
//! Sans, registered by `skyclock_plots::fonts` (shared with the services' figures), because CI
//! machines have no system fonts.

use std::path::Path;

use anyhow::{ensure, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use skyclock_plots::fonts::{bold, font};
pub(crate) use skyclock_plots::fonts::{ensure_fonts, FONT};

/// One line of a sync trace.
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Precision P = -log10(t_bin / 1 s) at each time step; a non-finite value means "no sync"
    /// and leaves a gap in the line.
    pub precision: Vec<f64>,
}

/// A cell of a precision-shadow grid.
pub struct ShadowCell {
    /// Latitude of the cell centre, degrees.
    pub lat_deg: f64,
    /// Longitude of the cell centre, degrees in -180..180.
    pub lon_deg: f64,
    /// Index of the group (satellite, orbit or component) whose shadow holds the cell (where
    /// shadows overlap, the one that passes nearest); `None` if the cell cannot sync at the
    /// threshold.
    pub group: Option<usize>,
    /// Best precision P in this cell; non-finite if there is none.
    pub precision: f64,
}

/// A satellite's sub-satellite point at the map time.
pub struct SubPoint {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees in -180..180.
    pub lon_deg: f64,
    /// Text drawn next to the marker.
    pub label: String,
    /// Group whose colour fills the marker.
    pub group: usize,
}

/// Everything drawn on a precision-shadow map.
pub struct ShadowMap {
    /// Figure title.
    pub title: String,
    /// Cell size in degrees (both latitude and longitude).
    pub resolution_deg: f64,
    /// The grid cells.
    pub cells: Vec<ShadowCell>,
    /// Sub-satellite points at the map time.
    pub subpoints: Vec<SubPoint>,
    /// Ground stations as (name, latitude in degrees, longitude in degrees).
    pub stations: Vec<(String, f64, f64)>,
    /// Display name of each group, indexed by group; missing names show as "group N".
    pub group_names: Vec<String>,
}

/// Pixel size of a sync-trace figure.
const TRACE_SIZE: (u32, u32) = (1400, 600);
/// Width of the legend panel right of the trace plot, pixels.
const TRACE_LEGEND_W: u32 = 300;
/// Precision of 1 ns bins, P = -log10(1e-9 s / 1 s): the dashed reference line.
const P_1NS: f64 = 9.0;
/// The y axis starts at or below this precision, so traces above 1 ns keep some context.
const TRACE_Y_FLOOR: f64 = 8.0;
/// Room above the best finite precision on the y axis.
const TRACE_Y_HEADROOM: f64 = 0.5;
/// Y range when no series has a finite precision.
const TRACE_Y_EMPTY: (f64, f64) = (8.0, 10.0);
/// Height of the caption strip under the trace plot when it names coinciding series, pixels.
const TRACE_CAPTION_H: u32 = 34;
/// Colour of the 1 ns reference line and its label.
const REF_LINE: RGBColor = RGBColor(70, 70, 70);

/// Pixel size of a shadow map; with the layout constants below the plot area is 1260 x 630,
/// 3.5 px per degree on both axes, so the equirectangular map is not distorted.
const MAP_SIZE: (u32, u32) = (1600, 800);
/// Height of the title strip above the map, pixels.
const MAP_TITLE_H: u32 = 50;
/// Width of the map column (axis labels + plot area + margins); the legend panel gets the rest.
const MAP_COLUMN_W: u32 = 1350;
/// Graticule and tick spacing, degrees.
const GRATICULE_DEG: f64 = 30.0;
/// Fill of cells that cannot sync at the threshold.
const NO_SYNC_GREY: RGBColor = RGBColor(222, 222, 222);
/// Weight of the group colour (against white) in the cell with the worst precision on the map;
/// the best cell gets the full colour.
const SHADE_MIN: f64 = 0.3;
/// Height of the precision scale bar of a map, pixels, shared by its groups' strips.
const SCALE_BAR_H: i32 = 40;
/// Most groups listed in the map legend before "… and N more".
const MAP_LEGEND_MAX: usize = 12;
/// Station cross colour.
const STATION_RED: RGBColor = RGBColor(220, 0, 0);
/// Station name colour: a darker red that stays legible on light cells.
const STATION_NAME: RGBColor = RGBColor(150, 0, 0);

/// Hue step between palette colours past `PALETTE`, in turns: the golden ratio conjugate, so
/// that consecutive groups get well-separated hues.
const GOLDEN_HUE_STEP: f64 = 0.618_033_988_749_895;
/// Qualitative palette: Tableau 10 without its grey (which would read as "cannot sync"), plus
/// three dark tones. Groups past the end get generated hues (see `palette`).
const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(57, 59, 121),
    RGBColor(99, 121, 57),
    RGBColor(132, 60, 57),
];

pub(crate) use skyclock_plots::ticks::{TickFormat, AXIS_LABELS};

/// Writes a sync-trace plot like the figures of arXiv:2311.11155 to `path` (PNG, 1400 x 600).
///
/// x is the time in hours (`time_h`), y the precision P = -log10(t_bin / 1 s), with one coloured
/// line per series, a legend, and a dashed line at P = 9 labelled "1 ns". Non-finite precisions
/// (and times) leave gaps. The y axis runs from min(8, lowest finite P) to highest finite P + 0.5.
/// Lines are nested: the first series is the widest and each later one narrower, so that series
/// that coincide (as intra-orbit, master clock and computed do with one orbit) all stay visible,
/// as stripes of one line; a caption under the plot names the series that coincide at every
/// step. Every series must have one precision per time. The parent directory must exist.
pub fn trace_png(path: &Path, title: &str, time_h: &[f64], series: &[Series]) -> Result<()> {
    ensure_fonts()?;
    let root = BitMapBackend::new(path, TRACE_SIZE).into_drawing_area();
    draw_trace(&root, title, time_h, series)
        .with_context(|| format!("drawing sync trace {}", path.display()))?;
    root.present()
        .with_context(|| format!("writing sync trace {}", path.display()))?;
    Ok(())
}

/// Writes an equirectangular world map of a precision shadow to `path` (PNG, 1600 x 800).
///
/// Each cell with a group is filled with that group's colour, paler where the precision is worse
/// (scaled between the worst and best precision on the map); cells without a group are light
/// grey. A 30° graticule, sub-satellite points (group-coloured, black-outlined, labelled) and
/// stations (red crosses, named) orient the reader, as no coastline data is available offline.
/// A side panel lists the group colours (at most 12, then "…") and the precision scale. The
/// parent directory must exist.
pub fn shadow_png(path: &Path, map: &ShadowMap) -> Result<()> {
    ensure_fonts()?;
    let root = BitMapBackend::new(path, MAP_SIZE).into_drawing_area();
    draw_shadow(&root, map).with_context(|| format!("drawing shadow map {}", path.display()))?;
    root.present()
        .with_context(|| format!("writing shadow map {}", path.display()))?;
    Ok(())
}

/// Colour of group or series `i`: the fixed palette, then hues a golden angle apart at one
/// saturation and lightness, which never come out grey, black or white.
fn palette(i: usize) -> RGBColor {
    PALETTE.get(i).copied().unwrap_or_else(|| {
        let hue = (i as f64 * GOLDEN_HUE_STEP).fract();
        let (r, g, b) = HSLColor(hue, 0.7, 0.45).rgb();
        RGBColor(r, g, b)
    })
}

/// `base` blended with white: weight `SHADE_MIN` at `t = 0`, the full colour at `t = 1`.
fn shade(base: RGBColor, t: f64) -> RGBColor {
    let w = SHADE_MIN + (1.0 - SHADE_MIN) * t.clamp(0.0, 1.0);
    let blend = |c: u8| (255.0 - (255.0 - f64::from(c)) * w).round() as u8;
    RGBColor(blend(base.0), blend(base.1), blend(base.2))
}

/// Anchor for text that starts at its position and is centred on it vertically.
const LEFT_CENTRE: Pos = Pos {
    h_pos: HPos::Left,
    v_pos: VPos::Center,
};

/// Where a chart's data rectangle lies in the image: data and pixel coordinates of its
/// lower-left and upper-right corners. Everything drawn outside plotters' series (labels,
/// markers, the graticule) is placed through it, and the tests probe pixels with it.
#[derive(Clone, Copy, Debug)]
struct Frame {
    data_min: (f64, f64),
    data_max: (f64, f64),
    px_min: (i32, i32),
    px_max: (i32, i32),
}

impl Frame {
    fn of<DB: DrawingBackend>(
        chart: &ChartContext<DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    ) -> Self {
        let (x, y) = (chart.x_range(), chart.y_range());
        Self {
            data_min: (x.start, y.start),
            data_max: (x.end, y.end),
            px_min: chart.backend_coord(&(x.start, y.start)),
            px_max: chart.backend_coord(&(x.end, y.end)),
        }
    }

    /// Pixel of data point `(x, y)`, rounded as plotters' f64 axes round.
    fn px(&self, x: f64, y: f64) -> (i32, i32) {
        let axis = |v: f64, d0: f64, d1: f64, p0: i32, p1: i32| {
            let len = f64::from(p1 - p0);
            let at = len * (v - d0) / (d1 - d0);
            p0 + if len >= 0.0 {
                (at + 1e-3).floor()
            } else {
                (at - 1e-3).ceil()
            } as i32
        };
        (
            axis(
                x,
                self.data_min.0,
                self.data_max.0,
                self.px_min.0,
                self.px_max.0,
            ),
            axis(
                y,
                self.data_min.1,
                self.data_max.1,
                self.px_min.1,
                self.px_max.1,
            ),
        )
    }

    /// Left, top, right and bottom edge in pixels: the outermost pixels of the plot.
    fn edges(&self) -> (i32, i32, i32, i32) {
        (self.px_min.0, self.px_max.1, self.px_max.0, self.px_min.1)
    }
}

/// `text`, shortened with "…" until it is at most `max_w` pixels wide in `style`.
fn fit_text<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
    style: &TextStyle,
    max_w: u32,
) -> Result<String>
where
    DB::ErrorType: 'static,
{
    if area.estimate_text_size(text, style)?.0 <= max_w {
        return Ok(text.to_owned());
    }
    let mut chars: Vec<char> = text.chars().collect();
    while !chars.is_empty() {
        chars.pop();
        let candidate: String = chars.iter().chain(['…'].iter()).collect();
        if area.estimate_text_size(&candidate, style)?.0 <= max_w {
            return Ok(candidate);
        }
    }
    Ok("…".to_owned())
}

/// Splits a trace into runs of consecutive points with finite time and precision, so that
/// "no sync" leaves a gap instead of a line across it.
fn finite_runs(time_h: &[f64], precision: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut run = Vec::new();
    for (&t, &p) in time_h.iter().zip(precision) {
        if t.is_finite() && p.is_finite() {
            run.push((t, p));
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}

/// Smallest and largest finite value, or `None` if there is none.
fn finite_extent(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// The x range of a trace: the finite times, widened to one hour if they are a single instant.
fn trace_x_range(time_h: &[f64]) -> (f64, f64) {
    match finite_extent(time_h.iter().copied()) {
        Some((lo, hi)) if hi > lo => (lo, hi),
        Some((lo, _)) => (lo, lo + 1.0),
        None => (0.0, 1.0),
    }
}

/// The y range of a trace: min(8, lowest finite P) to highest finite P + 0.5.
fn trace_y_range(series: &[Series]) -> (f64, f64) {
    match finite_extent(series.iter().flat_map(|s| s.precision.iter().copied())) {
        Some((lo, hi)) => (lo.min(TRACE_Y_FLOOR), hi + TRACE_Y_HEADROOM),
        None => TRACE_Y_EMPTY,
    }
}

/// Draws a sync trace on `root`; returns where its (hours, P) rectangle landed.
fn draw_trace<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    time_h: &[f64],
    series: &[Series],
) -> Result<Frame>
where
    DB::ErrorType: 'static,
{
    for s in series {
        ensure!(
            s.precision.len() == time_h.len(),
            "series {:?} has {} precisions for {} times",
            s.label,
            s.precision.len(),
            time_h.len()
        );
    }
    root.fill(&WHITE)?;
    let (width, _) = root.dim_in_pixel();
    let (plot_area, legend_area) = root.split_horizontally(width.saturating_sub(TRACE_LEGEND_W));
    let (x0, x1) = trace_x_range(time_h);
    let (y0, y1) = trace_y_range(series);
    let (x_fmt, y_fmt) = (
        TickFormat::linear(x0, x1, AXIS_LABELS),
        TickFormat::linear(y0, y1, AXIS_LABELS),
    );
    let caption = coincidence_caption(series);

    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, bold(24))
        .margin_top(10)
        .margin_left(15)
        .margin_right(50)
        .margin_bottom(if caption.is_some() {
            TRACE_CAPTION_H
        } else {
            10
        })
        .x_label_area_size(55)
        .y_label_area_size(75)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("time [h]")
        .y_desc("precision P = -log10(t_bin / 1 s)")
        .axis_desc_style(font(19))
        .label_style(font(16))
        .x_labels(AXIS_LABELS)
        .y_labels(AXIS_LABELS)
        .x_label_formatter(&|v| x_fmt.label(*v))
        .y_label_formatter(&|v| y_fmt.label(*v))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(242, 242, 242))
        .draw()?;
    let frame = Frame::of(&chart);

    if (y0..=y1).contains(&P_1NS) {
        chart.draw_series(DashedLineSeries::new(
            [(x0, P_1NS), (x1, P_1NS)],
            12,
            8,
            REF_LINE.stroke_width(2),
        ))?;
        // Outside the plot, right of its end, so the label never hides data.
        let (px, py) = frame.px(x1, P_1NS);
        root.draw(&Text::new(
            "1 ns",
            (px + 6, py),
            font(16).color(&REF_LINE).pos(LEFT_CENTRE),
        ))?;
    }

    for (i, s) in series.iter().enumerate() {
        let width = trace_line_width(i, series.len());
        let style = palette(i).stroke_width(width);
        for run in finite_runs(time_h, &s.precision) {
            if let [only] = run[..] {
                // A lone synced step has no neighbour to join; show it as a dot.
                let dot = Circle::new(only, width / 2 + 1, palette(i).filled());
                chart.draw_series(std::iter::once(dot))?;
            } else {
                chart.draw_series(LineSeries::new(run, style))?;
            }
        }
    }

    if let Some(text) = caption {
        let (w, h) = plot_area.dim_in_pixel();
        plot_area.draw(&Text::new(
            text,
            (w as i32 / 2, h as i32 - TRACE_CAPTION_H as i32 / 2),
            font(15)
                .color(&RGBColor(90, 90, 90))
                .pos(Pos::new(HPos::Center, VPos::Center)),
        ))?;
    }
    draw_trace_legend(&legend_area, series, frame.edges().1)?;
    Ok(frame)
}

/// Stroke width of series `i` of `n`: 2 px for the last, 2 px more for each earlier one (at
/// most 12), so that coinciding lines show as nested stripes.
fn trace_line_width(i: usize, n: usize) -> u32 {
    (2 + 2 * n.saturating_sub(i + 1)).min(12) as u32
}

/// Whether two series have the same precision at every step (no sync counts as equal).
fn same_series(a: &Series, b: &Series) -> bool {
    a.precision
        .iter()
        .zip(&b.precision)
        .all(|(x, y)| x == y || !(x.is_finite() || y.is_finite()))
}

/// "a, b and c coincide at every step …" for each set of series with some sync that are equal
/// at every step, or `None` when no two coincide.
fn coincidence_caption(series: &[Series]) -> Option<String> {
    // Series without any sync are not drawn, so they do not hide each other.
    let mut taken: Vec<bool> = series
        .iter()
        .map(|s| !s.precision.iter().any(|p| p.is_finite()))
        .collect();
    let mut sets = Vec::new();
    for i in 0..series.len() {
        if taken[i] {
            continue;
        }
        let same: Vec<usize> = (i..series.len())
            .filter(|&j| !taken[j] && same_series(&series[i], &series[j]))
            .collect();
        if same.len() > 1 {
            for &j in &same {
                taken[j] = true;
            }
            let names: Vec<&str> = same.iter().map(|&j| series[j].label.as_str()).collect();
            let (last, rest) = names.split_last()?;
            sets.push(format!("{} and {last}", rest.join(", ")));
        }
    }
    (!sets.is_empty()).then(|| {
        format!(
            "{} coincide at every step: drawn as nested lines, widest first.",
            sets.join("; ")
        )
    })
}

/// Draws the series legend as a framed box at the top of `area`, starting at height `top`.
fn draw_trace_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    series: &[Series],
    top: i32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    const ROW_H: i32 = 26;
    const PAD: i32 = 10;
    const SWATCH_W: i32 = 30;
    if series.is_empty() {
        return Ok(());
    }
    let (w, h) = area.dim_in_pixel();
    let max_rows = ((h as i32 - top - 2 * PAD) / ROW_H).max(1) as usize;
    let rows = if series.len() > max_rows {
        max_rows - 1
    } else {
        series.len()
    };
    let shown_rows = rows + usize::from(rows < series.len());
    let style = font(16);
    let left = 5;
    let right = w as i32 - 10;
    let bottom = top + 2 * PAD + ROW_H * shown_rows as i32;
    area.draw(&Rectangle::new(
        [(left, top), (right, bottom)],
        WHITE.filled(),
    ))?;
    area.draw(&Rectangle::new(
        [(left, top), (right, bottom)],
        RGBColor(190, 190, 190).stroke_width(1),
    ))?;
    let text_x = left + PAD + SWATCH_W + 8;
    let text_w = (right - PAD - text_x).max(0) as u32;
    for (i, s) in series.iter().take(rows).enumerate() {
        let y = top + PAD + ROW_H * i as i32 + ROW_H / 2;
        area.draw(&PathElement::new(
            vec![(left + PAD, y), (left + PAD + SWATCH_W, y)],
            palette(i).stroke_width(trace_line_width(i, series.len()).max(3)),
        ))?;
        let label = fit_text(area, &s.label, &style, text_w)?;
        area.draw(&Text::new(label, (text_x, y), style.pos(LEFT_CENTRE)))?;
    }
    if rows < series.len() {
        let y = top + PAD + ROW_H * rows as i32 + ROW_H / 2;
        let more = format!("… and {} more", series.len() - rows);
        area.draw(&Text::new(more, (text_x, y), style.pos(LEFT_CENTRE)))?;
    }
    Ok(())
}

/// `lon` in degrees, moved into -180..180 (so 0..360 conventions also land on the map).
fn wrap_lon(lon: f64) -> f64 {
    if (-180.0..=180.0).contains(&lon) {
        lon
    } else {
        (lon + 180.0).rem_euclid(360.0) - 180.0
    }
}

/// "60°W", "0°", "120°E".
fn lon_label(lon: f64) -> String {
    let d = lon.round();
    match d {
        d if d < 0.0 => format!("{}°W", -d),
        d if d > 0.0 && d < 180.0 => format!("{d}°E"),
        d if d >= 180.0 => format!("{d}°"),
        _ => "0°".to_owned(),
    }
}

/// "30°S", "0°", "60°N".
fn lat_label(lat: f64) -> String {
    let d = lat.round();
    match d {
        d if d < 0.0 => format!("{}°S", -d),
        d if d > 0.0 => format!("{d}°N"),
        _ => "0°".to_owned(),
    }
}

/// Multiples of `step` from `-max` to `max`.
fn ticks(max: f64, step: f64) -> Vec<f64> {
    let n = (max / step).round() as i32;
    (-n..=n).map(|k| f64::from(k) * step).collect()
}

/// Groups to list in the legend, in index order (orbit 0, 1, 2, …): every group that fills a
/// cell or owns a sub-point, or, when there are more than `MAP_LEGEND_MAX`, the ones that fill
/// the most cells. The second value is how many were left out.
fn legend_groups(map: &ShadowMap) -> (Vec<usize>, usize) {
    let mut counts = std::collections::BTreeMap::<usize, usize>::new();
    for g in map.cells.iter().filter_map(|c| c.group) {
        *counts.entry(g).or_default() += 1;
    }
    for s in &map.subpoints {
        counts.entry(s.group).or_default();
    }
    let mut groups: Vec<(usize, usize)> = counts.into_iter().collect();
    groups.sort_by_key(|&(g, n)| (std::cmp::Reverse(n), g));
    let left_out = groups.len().saturating_sub(MAP_LEGEND_MAX);
    let mut shown: Vec<usize> = groups
        .into_iter()
        .take(MAP_LEGEND_MAX)
        .map(|(g, _)| g)
        .collect();
    shown.sort_unstable();
    (shown, left_out)
}

/// Display name of group `g`.
fn group_name(map: &ShadowMap, g: usize) -> String {
    map.group_names
        .get(g)
        .cloned()
        .unwrap_or_else(|| format!("group {g}"))
}

/// Draws `text` with a white halo so it reads on any cell colour.
fn halo_text<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
    (x, y): (i32, i32),
    style: &TextStyle,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let halo = style.color(&WHITE);
    for (dx, dy) in [
        (-1, -1),
        (-1, 1),
        (1, -1),
        (1, 1),
        (-2, 0),
        (2, 0),
        (0, -2),
        (0, 2),
    ] {
        area.draw(&Text::new(text, (x + dx, y + dy), halo.clone()))?;
    }
    area.draw(&Text::new(text, (x, y), style.clone()))?;
    Ok(())
}

/// Where a marker label sits relative to its marker. Satellites are labelled above and stations
/// below, so that a station under a satellite keeps both names readable.
#[derive(Clone, Copy)]
enum LabelSide {
    Above,
    Below,
}

/// Draws a label next to a marker at `(x, y)`: right of it, or left of it where it would leave
/// the plot `frame`.
fn marker_label<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    text: &str,
    (x, y): (i32, i32),
    side: LabelSide,
    frame: &Frame,
    style: &TextStyle,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    const GAP: i32 = 8;
    let (w, h) = root.estimate_text_size(text, style)?;
    let (w, h) = (w as i32, h as i32);
    let (_, top, right, bottom) = frame.edges();
    let tx = if x + GAP + w < right {
        x + GAP
    } else {
        x - GAP - w
    };
    let ty = match side {
        LabelSide::Above => y - h - 1,
        LabelSide::Below => y + 1,
    }
    .clamp(top, bottom - h);
    halo_text(
        root,
        text,
        (tx, ty),
        &style.pos(Pos::new(HPos::Left, VPos::Top)),
    )
}

/// Draws a shadow map on `root`; returns where its (longitude, latitude) rectangle landed.
fn draw_shadow<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, map: &ShadowMap) -> Result<Frame>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (title_area, body) = root.split_vertically(MAP_TITLE_H);
    let (map_column, panel) = body.split_horizontally(MAP_COLUMN_W);
    title_area.draw(&Text::new(
        map.title.as_str(),
        (MAP_COLUMN_W as i32 / 2, MAP_TITLE_H as i32 / 2 + 4),
        bold(24).pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;

    let mut chart = ChartBuilder::on(&map_column)
        .margin_top(10)
        .margin_left(10)
        .margin_right(10)
        .margin_bottom(65)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(-180.0..180.0, -90.0..90.0)?;

    let precision_extent = finite_extent(
        map.cells
            .iter()
            .filter(|c| c.group.is_some())
            .map(|c| c.precision),
    );
    let brightness = |p: f64| match precision_extent {
        Some((lo, hi)) if hi > lo && p.is_finite() => (p - lo) / (hi - lo),
        Some(_) if p.is_finite() => 1.0,
        _ => 0.0,
    };
    let half = map.resolution_deg.abs() / 2.0;
    chart.draw_series(map.cells.iter().map(|c| {
        let fill = match c.group {
            Some(g) => shade(palette(g), brightness(c.precision)),
            None => NO_SYNC_GREY,
        };
        let corner = |dlon: f64, dlat: f64| {
            (
                (wrap_lon(c.lon_deg) + dlon).clamp(-180.0, 180.0),
                (c.lat_deg + dlat).clamp(-90.0, 90.0),
            )
        };
        Rectangle::new([corner(-half, -half), corner(half, half)], fill.filled())
    }))?;

    let frame = Frame::of(&chart);
    draw_graticule(root, &frame)?;

    // Markers first, then all names, so that no marker hides a name.
    let station_px: Vec<(i32, i32)> = map
        .stations
        .iter()
        .map(|(_, lat, lon)| frame.px(wrap_lon(*lon), *lat))
        .collect();
    for &centre in &station_px {
        root.draw(&Cross::new(centre, 6, WHITE.stroke_width(5)))?;
        root.draw(&Cross::new(centre, 6, STATION_RED.stroke_width(2)))?;
    }
    for s in &map.subpoints {
        let centre = frame.px(wrap_lon(s.lon_deg), s.lat_deg);
        draw_subpoint_marker(root, centre, palette(s.group))?;
    }
    let station_style = font(14).color(&STATION_NAME);
    for ((name, _, _), &centre) in map.stations.iter().zip(&station_px) {
        marker_label(root, name, centre, LabelSide::Below, &frame, &station_style)?;
    }
    for s in &map.subpoints {
        let centre = frame.px(wrap_lon(s.lon_deg), s.lat_deg);
        marker_label(root, &s.label, centre, LabelSide::Above, &frame, &bold(14))?;
    }

    draw_shadow_caption(&map_column, map)?;
    let panel_top = frame.edges().1 - MAP_TITLE_H as i32;
    draw_shadow_legend(&panel, map, precision_extent, panel_top)?;
    Ok(frame)
}

/// Draws a sub-satellite point: a `fill` dot in a white ring with a black outline, so it stands
/// out on a cell of its own colour.
fn draw_subpoint_marker<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    centre: (i32, i32),
    fill: RGBColor,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    area.draw(&Circle::new(centre, 9, BLACK.filled()))?;
    area.draw(&Circle::new(centre, 7, WHITE.filled()))?;
    area.draw(&Circle::new(centre, 5, fill.filled()))?;
    Ok(())
}

/// Draws the graticule over the cells, the plot frame, and the tick labels and axis titles
/// around it.
///
/// Drawn by hand because plotters' mesh picks 1-2-5 steps, and maps read in 30° steps.
fn draw_graticule<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, frame: &Frame) -> Result<()>
where
    DB::ErrorType: 'static,
{
    const TICK: i32 = 5;
    let line = BLACK.mix(0.35).stroke_width(1);
    let tick = BLACK.stroke_width(1);
    let labels = font(15);
    let (left, top, right, bottom) = frame.edges();
    for lon in ticks(180.0, GRATICULE_DEG) {
        let (x, _) = frame.px(lon, 0.0);
        root.draw(&PathElement::new(vec![(x, top), (x, bottom)], line))?;
        root.draw(&PathElement::new(
            vec![(x, bottom), (x, bottom + TICK)],
            tick,
        ))?;
        root.draw(&Text::new(
            lon_label(lon),
            (x, bottom + TICK + 4),
            labels.pos(Pos::new(HPos::Center, VPos::Top)),
        ))?;
    }
    for lat in ticks(90.0, GRATICULE_DEG) {
        let (_, y) = frame.px(0.0, lat);
        root.draw(&PathElement::new(vec![(left, y), (right, y)], line))?;
        root.draw(&PathElement::new(vec![(left - TICK, y), (left, y)], tick))?;
        root.draw(&Text::new(
            lat_label(lat),
            (left - TICK - 5, y),
            labels.pos(Pos::new(HPos::Right, VPos::Center)),
        ))?;
    }
    root.draw(&Rectangle::new([(left, top), (right, bottom)], tick))?;
    let titles = font(17);
    root.draw(&Text::new(
        "longitude",
        ((left + right) / 2, bottom + TICK + 27),
        titles.pos(Pos::new(HPos::Center, VPos::Top)),
    ))?;
    root.draw(&Text::new(
        "latitude",
        (left - 62, (top + bottom) / 2),
        titles
            .transform(FontTransform::Rotate270)
            .pos(Pos::new(HPos::Center, VPos::Top)),
    ))?;
    Ok(())
}

/// Draws the projection note under the map.
fn draw_shadow_caption<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    map: &ShadowMap,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (w, h) = area.dim_in_pixel();
    let note = format!(
        "Equirectangular projection, {r}° × {r}° cells, graticule every {g}°. \
         No coastlines: stations and sub-satellite points orient the map.",
        r = map.resolution_deg,
        g = GRATICULE_DEG
    );
    area.draw(&Text::new(
        note,
        (w as i32 / 2, h as i32 - 22),
        font(15)
            .color(&RGBColor(90, 90, 90))
            .pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;
    Ok(())
}

/// Draws the side panel: group colours, the other symbols and the precision scale.
fn draw_shadow_legend<DB: DrawingBackend>(
    panel: &DrawingArea<DB, Shift>,
    map: &ShadowMap,
    precision_extent: Option<(f64, f64)>,
    top: i32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    const ROW_H: i32 = 25;
    const X: i32 = 12;
    const SWATCH: (i32, i32) = (26, 16);
    let (w, _) = panel.dim_in_pixel();
    let text_x = X + SWATCH.0 + 10;
    let text_w = (w as i32 - text_x - 10).max(0) as u32;
    let style = font(15);
    let mut y = top + 8;

    let heading = |y: i32, text: &str| -> Result<()> {
        panel.draw(&Text::new(text, (X, y), bold(16).pos(LEFT_CENTRE)))?;
        Ok(())
    };
    let swatch = |y: i32, colour: RGBColor| -> Result<()> {
        let r = [(X, y - SWATCH.1 / 2), (X + SWATCH.0, y + SWATCH.1 / 2)];
        panel.draw(&Rectangle::new(r, colour.filled()))?;
        panel.draw(&Rectangle::new(r, BLACK.mix(0.5).stroke_width(1)))?;
        Ok(())
    };
    let row_text = |y: i32, text: &str| -> Result<()> {
        let text = fit_text(panel, text, &style, text_w)?;
        panel.draw(&Text::new(text, (text_x, y), style.pos(LEFT_CENTRE)))?;
        Ok(())
    };

    heading(y, "Shadow of")?;
    y += ROW_H - 6;
    panel.draw(&Text::new(
        "(overlaps: the nearest pass)",
        (X, y),
        font(14).pos(LEFT_CENTRE),
    ))?;
    y += ROW_H;
    let (groups, left_out) = legend_groups(map);
    for &g in &groups {
        swatch(y, palette(g))?;
        row_text(y, &group_name(map, g))?;
        y += ROW_H;
    }
    if left_out > 0 {
        row_text(y, &format!("… and {left_out} more"))?;
        y += ROW_H;
    }
    swatch(y, NO_SYNC_GREY)?;
    row_text(y, "cannot sync at threshold")?;
    y += ROW_H + 14;

    let marker_x = X + SWATCH.0 / 2;
    draw_subpoint_marker(panel, (marker_x, y), RGBColor(128, 128, 128))?;
    row_text(y, "sub-satellite point")?;
    y += ROW_H;
    panel.draw(&Cross::new((marker_x, y), 6, STATION_RED.stroke_width(2)))?;
    row_text(y, "ground station")?;
    y += ROW_H + 18;

    heading(y, "Precision P")?;
    y += ROW_H - 4;
    panel.draw(&Text::new(
        "P = -log10(t_bin / 1 s)",
        (X, y),
        style.pos(LEFT_CENTRE),
    ))?;
    y += ROW_H + 2;
    let Some((lo, hi)) = precision_extent else {
        row_text(y, "no cell can sync")?;
        return Ok(());
    };
    // One strip per listed group, each its own colour from pale to full: the scale is the
    // same for every group, and no group's colour stands for all.
    let bar_w = w as i32 - 2 * X - 10;
    let strip_h = (SCALE_BAR_H / groups.len().max(1) as i32).max(2);
    let bar_top = y - 9;
    for (k, &g) in groups.iter().enumerate() {
        let top = bar_top + strip_h * k as i32;
        for i in 0..bar_w {
            let t = f64::from(i) / f64::from((bar_w - 1).max(1));
            panel.draw(&Rectangle::new(
                [(X + i, top), (X + i + 1, top + strip_h)],
                shade(palette(g), t).filled(),
            ))?;
        }
    }
    let bar_bottom = bar_top + strip_h * groups.len().max(1) as i32;
    panel.draw(&Rectangle::new(
        [(X, bar_top), (X + bar_w, bar_bottom)],
        BLACK.mix(0.5).stroke_width(1),
    ))?;
    y = bar_bottom + 4;
    let small = font(14);
    panel.draw(&Text::new(
        format!("{lo:.2}"),
        (X, y),
        small.pos(Pos::new(HPos::Left, VPos::Top)),
    ))?;
    panel.draw(&Text::new(
        format!("{hi:.2}"),
        (X + bar_w, y),
        small.pos(Pos::new(HPos::Right, VPos::Top)),
    ))?;
    y += 28;
    for line in [
        "The cell's best P through any group.",
        "Paler = worse precision,",
        "full colour = best on this map;",
        "one scale, a strip per group.",
    ] {
        panel.draw(&Text::new(line, (X, y), small.pos(LEFT_CENTRE)))?;
        y += 20;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];

    /// A fixed folder for this module's test output, so reruns overwrite instead of piling up.
    fn out_dir() -> PathBuf {
        let dir = std::env::temp_dir().join("skyclock-plot-tests");
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn assert_png(path: &Path) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(bytes[..8], PNG_SIGNATURE, "{} is not a PNG", path.display());
        assert!(
            bytes.len() > 10_000,
            "{} is only {} bytes",
            path.display(),
            bytes.len()
        );
    }

    /// RGB of the pixel at `(x, y)` in a buffer of width `w`.
    fn pixel(buf: &[u8], w: u32, (x, y): (i32, i32)) -> (u8, u8, u8) {
        let i = 3 * (y as usize * w as usize + x as usize);
        (buf[i], buf[i + 1], buf[i + 2])
    }

    fn near(a: (u8, u8, u8), b: RGBColor, tol: i32) -> bool {
        let d = |x: u8, y: u8| (i32::from(x) - i32::from(y)).abs();
        d(a.0, b.0) <= tol && d(a.1, b.1) <= tol && d(a.2, b.2) <= tol
    }

    /// A sync trace drawn in memory: its RGB pixels and where its plot landed.
    fn render_trace(time_h: &[f64], series: &[Series]) -> (Vec<u8>, Frame) {
        let (w, h) = TRACE_SIZE;
        let mut buf = vec![0u8; (3 * w * h) as usize];
        let frame = {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            ensure_fonts().unwrap();
            let frame = draw_trace(&root, "probe", time_h, series).unwrap();
            root.present().unwrap();
            frame
        };
        (buf, frame)
    }

    /// A day in 3-minute steps with two satellites that drop out, as in the paper's traces.
    fn sample_trace() -> (Vec<f64>, Vec<Series>) {
        let time_h: Vec<f64> = (0..=480).map(|i| f64::from(i) * 0.05).collect();
        let pass = |phase: f64, period_h: f64, peak: f64| -> Vec<f64> {
            time_h
                .iter()
                .map(|&t| {
                    let c = (std::f64::consts::TAU * (t - phase) / period_h).cos();
                    if c < -0.2 {
                        f64::NAN
                    } else {
                        peak - 1.2 * (1.0 - c) + 0.05 * (7.0 * t).sin()
                    }
                })
                .collect()
        };
        let series = vec![
            Series {
                label: "Vienna – Tokyo, sat 3".to_owned(),
                precision: pass(1.0, 7.5, 9.9),
            },
            Series {
                label: "Vienna – Boulder, sat 7".to_owned(),
                precision: pass(4.0, 5.0, 9.6),
            },
            Series {
                label: "master clock (best of 50 satellites)".to_owned(),
                precision: time_h.iter().map(|t| 9.7 + 0.2 * (0.8 * t).sin()).collect(),
            },
        ];
        (time_h, series)
    }

    #[test]
    fn y_range_spans_floor_to_best_plus_headroom() {
        let s = [Series {
            label: String::new(),
            precision: vec![8.5, f64::NAN, 9.7, f64::INFINITY],
        }];
        let (lo, hi) = trace_y_range(&s);
        assert_eq!(lo, 8.0);
        assert!((hi - 10.2).abs() < 1e-12);
        let low = [Series {
            label: String::new(),
            precision: vec![7.25, 9.0],
        }];
        assert_eq!(trace_y_range(&low).0, 7.25);
        let empty = [Series {
            label: String::new(),
            precision: vec![f64::NAN],
        }];
        assert_eq!(trace_y_range(&empty), TRACE_Y_EMPTY);
    }

    #[test]
    fn non_finite_precision_splits_the_line() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let p = [9.0, 9.1, f64::NAN, f64::NEG_INFINITY, 9.2, 9.3];
        let runs = finite_runs(&t, &p);
        assert_eq!(
            runs,
            vec![vec![(0.0, 9.0), (1.0, 9.1)], vec![(4.0, 9.2), (5.0, 9.3)]]
        );
    }

    #[test]
    fn longitudes_from_0_to_360_wrap_onto_the_map() {
        assert_eq!(wrap_lon(190.0), -170.0);
        assert_eq!(wrap_lon(360.0), 0.0);
        assert_eq!(wrap_lon(-180.0), -180.0);
        assert_eq!(wrap_lon(180.0), 180.0);
        assert_eq!(wrap_lon(-190.0), 170.0);
    }

    #[test]
    fn trace_png_draws_the_1ns_line_and_leaves_gaps() {
        let (time_h, series) = sample_trace();
        let path = out_dir().join("trace.png");
        trace_png(
            &path,
            "Sync trace: single orbit, 10 satellites",
            &time_h,
            &series,
        )
        .unwrap();
        assert_png(&path);

        // Probe a render in memory: one series at P = 9.5 with no sync from 10 h to 14 h.
        let (w, _) = TRACE_SIZE;
        let probe = [Series {
            label: "probe".to_owned(),
            precision: time_h
                .iter()
                .map(|&t| {
                    if (10.0..14.0).contains(&t) {
                        f64::NAN
                    } else {
                        9.5
                    }
                })
                .collect(),
        }];
        let (buf, frame) = render_trace(&time_h, &probe);
        let to_px = |x, y| frame.px(x, y);
        let (x_start, y_1ns) = to_px(1.0, P_1NS);
        let (x_end, _) = to_px(23.0, P_1NS);
        let on_line = (x_start..x_end)
            .filter(|&x| near(pixel(&buf, w, (x, y_1ns)), REF_LINE, 40))
            .count();
        let span = (x_end - x_start) as usize;
        // 12 px dashes with 8 px gaps cover 60 % of the line.
        assert!(
            on_line > span / 2,
            "only {on_line} of {span} px on the 1 ns line"
        );
        assert!(on_line < span * 9 / 10, "the 1 ns line is not dashed");

        let (_, y_trace) = to_px(5.0, 9.5);
        assert!(near(
            pixel(&buf, w, (to_px(5.0, 9.5).0, y_trace)),
            palette(0),
            60
        ));
        let (gap_start, _) = to_px(10.2, 9.5);
        let (gap_end, _) = to_px(13.8, 9.5);
        for x in gap_start..gap_end {
            for dy in -3..=3 {
                let c = pixel(&buf, w, (x, y_trace + dy));
                assert!(
                    !near(c, palette(0), 60),
                    "line drawn across the gap at x = {x}"
                );
            }
        }
    }

    /// Three equal series (as intra-orbit, master clock and computed are with one orbit): each
    /// colour shows on the line, as nested stripes, and the caption says they coincide.
    #[test]
    fn coinciding_series_all_stay_visible() {
        let (time_h, _) = sample_trace();
        let flat = |label: &str| Series {
            label: label.to_owned(),
            precision: time_h.iter().map(|_| 10.0).collect(),
        };
        let series = [flat("intra-orbit"), flat("master-clock"), flat("computed")];
        assert_eq!(
            coincidence_caption(&series).as_deref(),
            Some(
                "intra-orbit, master-clock and computed coincide at every step: drawn as \
                 nested lines, widest first."
            )
        );
        let mut other = flat("other");
        other.precision[7] = 9.0;
        assert_eq!(coincidence_caption(&[flat("a"), other]), None);
        let never = |label: &str| Series {
            label: label.to_owned(),
            precision: vec![f64::NAN; time_h.len()],
        };
        assert_eq!(coincidence_caption(&[never("a"), never("b")]), None);

        let (w, _) = TRACE_SIZE;
        let (buf, frame) = render_trace(&time_h, &series);
        let (x, y) = frame.px(12.0, 10.0);
        for i in 0..series.len() {
            let seen = (-8..=8).any(|dy| near(pixel(&buf, w, (x, y + dy)), palette(i), 30));
            assert!(seen, "series {i} is hidden");
        }
        let path = out_dir().join("trace-coinciding.png");
        trace_png(&path, "coinciding series", &time_h, &series).unwrap();
        assert_png(&path);
    }

    /// A 2° grid seen by six satellites on two orbits; P falls with angular distance from the
    /// sub-point and a cell syncs only within 45° of one.
    fn sample_map() -> ShadowMap {
        let sats: Vec<SubPoint> = [
            (52.0, 10.0),
            (-8.0, 2.0),
            (-66.0, -6.0),
            (40.0, -100.0),
            (-20.0, -108.0),
            (30.0, 140.0),
        ]
        .iter()
        .enumerate()
        .map(|(i, &(lat, lon))| SubPoint {
            lat_deg: lat,
            lon_deg: lon,
            label: format!("sat {}", i + 1),
            group: i,
        })
        .collect();
        let angle = |lat1: f64, lon1: f64, lat2: f64, lon2: f64| {
            let (p1, p2) = (lat1.to_radians(), lat2.to_radians());
            let dl = (lon1 - lon2).to_radians();
            (p1.sin() * p2.sin() + p1.cos() * p2.cos() * dl.cos())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        };
        let mut cells = Vec::new();
        for i in 0..90 {
            for j in 0..180 {
                let (lat, lon) = (-89.0 + 2.0 * f64::from(i), -179.0 + 2.0 * f64::from(j));
                let best = sats
                    .iter()
                    .map(|s| (s.group, 10.0 - 0.04 * angle(lat, lon, s.lat_deg, s.lon_deg)))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .filter(|&(_, p)| p >= 10.0 - 0.04 * 45.0);
                cells.push(ShadowCell {
                    lat_deg: lat,
                    lon_deg: lon,
                    group: best.map(|b| b.0),
                    precision: best.map_or(f64::NAN, |b| b.1),
                });
            }
        }
        ShadowMap {
            title: "Precision shadow at 06:00 UTC, master clock".to_owned(),
            resolution_deg: 2.0,
            cells,
            subpoints: sats,
            stations: vec![
                ("Vienna".to_owned(), 48.2, 16.4),
                ("Tokyo".to_owned(), 35.7, 139.7),
                ("Boulder".to_owned(), 40.0, -105.3),
                ("Santiago".to_owned(), -33.4, -70.7),
                ("Nairobi".to_owned(), -1.3, 36.8),
                ("Canberra".to_owned(), -35.3, 149.1),
            ],
            group_names: (1..=6)
                .map(|i| format!("satellite {i} (orbit {})", 1 + i / 4))
                .collect(),
        }
    }

    #[test]
    fn shadow_png_fills_cells_by_group() {
        let map = sample_map();
        let path = out_dir().join("shadow.png");
        shadow_png(&path, &map).unwrap();
        assert_png(&path);

        let (w, h) = MAP_SIZE;
        let mut buf = vec![0u8; (3 * w * h) as usize];
        let frame = {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            ensure_fonts().unwrap();
            let frame = draw_shadow(&root, &map).unwrap();
            root.present().unwrap();
            frame
        };
        // Edges are the first and last pixel rows and columns of the plot.
        let (left, top, right, bottom) = frame.edges();
        let plot_px = (right - left + 1, bottom - top + 1);
        assert_eq!(plot_px, (1260, 630), "map is not 3.5 px per degree");
        let to_px = |x, y| frame.px(x, y);
        // 5° south-west of satellite 1: its colour, not grey; mid-Pacific: no satellite in reach.
        let synced = pixel(&buf, w, to_px(5.0, 47.0));
        let is_shade_of_sat1 =
            (0..=100).any(|k| near(synced, shade(palette(0), f64::from(k) / 100.0), 3));
        assert!(
            is_shade_of_sat1,
            "{synced:?} is not a shade of {:?}",
            palette(0)
        );
        assert_eq!(pixel(&buf, w, to_px(-160.0, 5.0)), (222, 222, 222));

        // The legend lists the groups in index order, and the precision scale has a strip of
        // each group's colour: its pale end is in the panel for every group, not just one.
        assert_eq!(legend_groups(&map), ((0..6).collect::<Vec<_>>(), 0));
        for g in 0..6 {
            let pale = shade(palette(g), 0.0);
            let found = (0..h as i32).any(|y| {
                (MAP_COLUMN_W as i32..w as i32).any(|x| near(pixel(&buf, w, (x, y)), pale, 2))
            });
            assert!(found, "no strip of group {g} in the precision scale");
        }
    }
}
