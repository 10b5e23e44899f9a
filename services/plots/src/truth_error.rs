//! The run summary's figure of one link (`error-<link>.png`), made on the reporting side,
//! which may know the truth:
//!
//! - upper panel: each locked estimate's error against the truth, delta_est − delta_true, in ps,
//!   inside its ±1 sigma and ±3 sigma bands;
//! - lower panel: the error in sigmas, with the ±1 and ±3 lines;
//! - both: the intervals that were searching, lost or failed, shaded, and the sync sessions
//!   where given;
//! - title: the share of locked estimates within 3 sigma.

use std::path::Path;

use crate::estimates::{state_shades, time_axis, Estimate, State};
use crate::timeseries::{
    message_png, write_png, BandPoint, Figure, Layer, Panel, Point, RGBColor, Shade, YScale,
};
use crate::PlotError;

/// Colour of the error markers.
const ERROR: RGBColor = RGBColor(8, 69, 148);
/// Fill of the ±1 sigma band.
const BAND_1: RGBColor = RGBColor(158, 202, 225);
/// Fill of the ±3 sigma band.
const BAND_3: RGBColor = RGBColor(222, 235, 247);
/// Colour of the zero line (the truth).
const TRUTH: RGBColor = RGBColor(40, 40, 40);
/// Colour of the ±3 sigma lines in the lower panel.
const LIMIT_3: RGBColor = RGBColor(200, 30, 30);
/// Colour of the ±1 sigma lines in the lower panel.
const LIMIT_1: RGBColor = RGBColor(120, 120, 120);

/// A link's estimates over a run, with the truth at each estimate's reference time.
#[derive(Debug, Clone, Copy)]
pub struct Errors<'a> {
    /// The link id (or what else is judged), for the title.
    pub link: &'a str,
    /// What is compared, for the labels: `delta_est − delta_true` for a link's estimates.
    pub compared: &'a str,
    /// What a point is, for the title: `locked estimates` for a link's.
    pub points: &'a str,
    /// Time of the first estimate on B's clock, s: the figure's t = 0.
    pub origin_s: f64,
    /// The grid interval, s: each estimate stands for the interval around its time.
    pub interval_s: f64,
    /// The estimates, in time order.
    pub estimates: &'a [Estimate],
    /// delta_true at each estimate's time, ps (NaN where unknown), parallel to `estimates`.
    pub truth_ps: &'a [f64],
    /// Sync sessions to mark, `(start, end)` on the estimates' clock, s; shaded in both panels,
    /// each at least [`SESSION_MIN_WIDTH`] of the time axis wide so that a day's 2 s sessions
    /// show. Empty: none marked.
    pub sessions_s: &'a [(f64, f64)],
}

/// The narrowest a marked session is drawn, as a share of the time axis.
pub const SESSION_MIN_WIDTH: f64 = 0.002;
/// Fill of the marked sessions.
const SESSION: RGBColor = RGBColor(199, 233, 192);

impl Errors<'_> {
    /// Each locked estimate with a known truth: (time since the origin in s, error in ps,
    /// sigma in ps).
    pub fn errors(&self) -> Vec<(f64, f64, f64)> {
        self.estimates
            .iter()
            .zip(self.truth_ps)
            .filter(|(e, t)| e.state == State::Locked && t.is_finite())
            .map(|(e, t)| (e.time_s - self.origin_s, e.delta_ps - t, e.sigma_ps))
            .filter(|(_, err, s)| err.is_finite() && s.is_finite() && *s > 0.0)
            .collect()
    }

    /// How many of [`errors`](Self::errors) lie within `k` sigma of the truth, and how many
    /// there are.
    pub fn within(&self, k: f64) -> (usize, usize) {
        let e = self.errors();
        let n = e.iter().filter(|(_, err, s)| err.abs() <= k * s).count();
        (n, e.len())
    }
}

/// Writes the figure of `errs` to `path` (PNG); with no locked estimate to compare, a figure
/// that says so.
pub fn error_png(path: &Path, errs: &Errors) -> Result<(), PlotError> {
    let errors = errs.errors();
    let (inside, n) = errs.within(3.0);
    if n == 0 {
        return message_png(
            path,
            &format!("{}: error against the truth", errs.link),
            &[
                "no locked estimate to compare",
                &format!(
                    "{} estimates, none locked with a truth sample at its time",
                    errs.estimates.len()
                ),
            ],
        );
    }
    let band = |k: f64| {
        errors
            .iter()
            .map(|&(x, _, s)| BandPoint {
                x,
                lo: -k * s,
                hi: k * s,
            })
            .collect()
    };
    let points = |f: fn(f64, f64) -> f64| {
        errors
            .iter()
            .map(|&(x, err, s)| Point {
                x,
                y: f(err, s),
                err: 0.0,
            })
            .collect()
    };
    let limit = |y: f64, color, label: Option<&str>| Layer::HLine {
        label: label.map(str::to_owned),
        color,
        y,
        dashed: true,
    };
    let fig = Figure {
        title: format!(
            "{}: error against the truth; {inside} of {n} {} ({:.1} %) within 3σ",
            errs.link,
            errs.points,
            100.0 * inside as f64 / n as f64
        ),
        x_desc: time_axis(errs.origin_s),
        top: Panel {
            y_desc: format!("{} [ps]", errs.compared),
            caption: Some("y axis: the central 99 % of the values".to_owned()),
            y_scale: YScale::Central,
            layers: vec![
                Layer::Band {
                    label: "±3σ".to_owned(),
                    color: BAND_3,
                    points: band(3.0),
                },
                Layer::Band {
                    label: "±1σ".to_owned(),
                    color: BAND_1,
                    points: band(1.0),
                },
                Layer::HLine {
                    label: Some("truth".to_owned()),
                    color: TRUTH,
                    y: 0.0,
                    dashed: false,
                },
                Layer::Points {
                    label: errs.compared.to_owned(),
                    color: ERROR,
                    points: points(|err, _| err),
                },
            ],
        },
        bottom: Panel {
            y_desc: "error / sigma".to_owned(),
            caption: None,
            y_scale: YScale::Linear,
            layers: vec![
                limit(3.0, LIMIT_3, Some("±3σ")),
                limit(-3.0, LIMIT_3, None),
                limit(1.0, LIMIT_1, Some("±1σ")),
                limit(-1.0, LIMIT_1, None),
                Layer::Points {
                    label: format!("({}) / sigma", errs.compared),
                    color: ERROR,
                    points: points(|err, s| err / s),
                },
            ],
        },
        shades: {
            let mut shades = state_shades(errs.estimates, errs.origin_s, errs.interval_s);
            if !errs.sessions_s.is_empty() {
                let (lo, hi) = errors
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), e| {
                        (a.min(e.0), b.max(e.0))
                    });
                let min = SESSION_MIN_WIDTH * (hi - lo).max(0.0);
                shades.push(Shade {
                    label: "sync sessions".to_owned(),
                    color: SESSION,
                    spans: errs
                        .sessions_s
                        .iter()
                        .map(|&(a, b)| {
                            let (a, b) = (a - errs.origin_s, b - errs.origin_s);
                            let pad = ((min - (b - a)) / 2.0).max(0.0);
                            (a - pad, b + pad)
                        })
                        .collect(),
                });
            }
            shades
        },
    };
    write_png(path, &fig)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_locked_estimates_with_a_truth_count_within_k_sigma() {
        let e = |delta_ps, state| Estimate {
            time_s: 10.0,
            state,
            delta_ps,
            sigma_ps: 10.0,
        };
        let estimates = [
            e(f64::NAN, State::Searching),
            e(105.0, State::Locked), // 0.5 sigma
            e(125.0, State::Locked), // 2.5 sigma
            e(140.0, State::Locked), // 4 sigma
            e(100.0, State::Locked), // no truth
            e(f64::NAN, State::Lost),
        ];
        let truth = [100.0, 100.0, 100.0, 100.0, f64::NAN, 100.0];
        let errs = Errors {
            link: "l",
            compared: "delta_est − delta_true",
            points: "locked estimates",
            origin_s: 10.0,
            interval_s: 0.1,
            estimates: &estimates,
            truth_ps: &truth,
            sessions_s: &[],
        };
        assert_eq!(errs.errors().len(), 3);
        assert_eq!(errs.within(3.0), (2, 3));
        assert_eq!(errs.within(1.0), (1, 3));
    }
}
