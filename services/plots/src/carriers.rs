//! Which links carried a time scale: one row per link, grouped (ground links, then links
//! between satellites), and a mark for each of its sync sessions over time, green where the
//! session gave locked estimates and red where it was missed.

use std::path::Path;

use plotters::prelude::*;

use crate::fonts::{bold, ensure_fonts, font};
use crate::timeseries::SIZE;
use crate::PlotError;

/// A link's row.
#[derive(Debug, Clone)]
pub struct LinkRow {
    /// The link's id.
    pub link: String,
    /// Its group (shown at the group's first row), for example `ground` or `between satellites`.
    pub group: String,
    /// Its sessions: `(start, end, locked)`, in the figure's x unit.
    pub sessions: Vec<(f64, f64, bool)>,
}

/// What the figure shows.
#[derive(Debug, Clone)]
pub struct Carriers<'a> {
    /// Title, across the top.
    pub title: &'a str,
    /// Description of the time axis with its unit.
    pub x_desc: &'a str,
    /// The rows, top to bottom.
    pub rows: &'a [LinkRow],
}

/// Green of a session with locked estimates.
const SERVED: RGBColor = RGBColor(40, 150, 60);
/// Red of a missed session.
const MISSED: RGBColor = RGBColor(200, 30, 30);
/// Least width of a session's mark, as a share of the time axis (a 2 s session in a day would
/// be invisible).
const MIN_MARK: f64 = 0.002;

/// Writes the figure to `path` as a PNG of the time-series size.
pub fn carriers_png(path: &Path, c: &Carriers) -> Result<(), PlotError> {
    ensure_fonts()?;
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    draw(&root, c).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    c: &Carriers,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let (x0, x1) = c
        .rows
        .iter()
        .flat_map(|r| r.sessions.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(s.0), hi.max(s.1))
        });
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0, x1)
    } else {
        (0.0, 1.0)
    };
    let pad = (x1 - x0) * 0.01;
    let n = c.rows.len().max(1);
    let served: usize = c
        .rows
        .iter()
        .map(|r| r.sessions.iter().filter(|s| s.2).count())
        .sum();
    let all: usize = c.rows.iter().map(|r| r.sessions.len()).sum();
    let title = format!(
        "{}: {} links, {served} of {all} sessions locked (green), {} missed (red)",
        c.title,
        c.rows.len(),
        all - served
    );
    let mut chart = ChartBuilder::on(root)
        .caption(title, bold(26))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(220)
        .build_cartesian_2d((x0 - pad)..(x1 + pad), -0.5..(n as f64 - 0.5))?;
    // A label at each group's first row, and a tick per row.
    let firsts: Vec<(usize, String)> = c
        .rows
        .iter()
        .enumerate()
        .filter(|(i, r)| *i == 0 || c.rows[i - 1].group != r.group)
        .map(|(i, r)| (i, format!("{} ({})", r.group, group_len(c.rows, i))))
        .collect();
    let label = |y: &f64| {
        let i = n as f64 - 1.0 - y.round();
        firsts
            .iter()
            .find(|(k, _)| *k as f64 == i)
            .map(|(_, t)| t.clone())
            .unwrap_or_default()
    };
    chart
        .configure_mesh()
        .disable_y_mesh()
        .x_desc(c.x_desc)
        .y_desc("links, one row each")
        .y_labels(n.min(400))
        .y_label_formatter(&label)
        .label_style(font(16))
        .axis_desc_style(font(18))
        .draw()?;
    // Group separators.
    for &(i, _) in firsts.iter().skip(1) {
        let y = n as f64 - 1.0 - i as f64 + 0.5;
        chart.draw_series(LineSeries::new([(x0 - pad, y), (x1 + pad, y)], &BLACK))?;
    }
    let min_w = (x1 - x0) * MIN_MARK;
    for (i, r) in c.rows.iter().enumerate() {
        let y = n as f64 - 1.0 - i as f64;
        chart.draw_series(r.sessions.iter().map(|&(s, e, locked)| {
            let e = e.max(s + min_w);
            Rectangle::new(
                [(s, y - 0.4), (e, y + 0.4)],
                if locked { SERVED } else { MISSED }.filled(),
            )
        }))?;
    }
    Ok(())
}

/// The rows of the group that starts at row `i`.
fn group_len(rows: &[LinkRow], i: usize) -> usize {
    rows[i..]
        .iter()
        .take_while(|r| r.group == rows[i].group)
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_is_written_for_rows_and_for_none() {
        let rows = [
            LinkRow {
                link: "g-ny".into(),
                group: "ground".into(),
                sessions: vec![(0.0, 2.0, true), (600.0, 602.0, false)],
            },
            LinkRow {
                link: "s-0-1-0-2".into(),
                group: "between satellites".into(),
                sessions: vec![(0.0, 2.0, true)],
            },
        ];
        let dir = std::env::temp_dir();
        for (name, rows) in [("rows", &rows[..]), ("none", &[][..])] {
            let path = dir.join(format!(
                "skyclock-carriers-{name}-{}.png",
                std::process::id()
            ));
            let c = Carriers {
                title: "time scale, A - B",
                x_desc: "time [s]",
                rows,
            };
            carriers_png(&path, &c).unwrap();
            assert!(std::fs::metadata(&path).unwrap().len() > 1000);
            std::fs::remove_file(&path).ok();
        }
    }
}
