//! The correlator's figure of one link, made without the truth (`estimates-<link>.png`):
//!
//! - upper panel: each locked delta estimate's residual from the clock model the data support
//!   (offset + drift, a weighted line fitted by the caller), with its ±1 sigma error bar; the
//!   fitted offset and drift in the caption;
//! - lower panel: sigma over time, on a log axis when it spans more than a decade;
//! - both: the intervals that were searching, lost or failed, shaded.
//!
//! The time axis is B's clock, relative to the first estimate of the run (`origin_s`).

use std::path::Path;

use crate::timeseries::{
    merge_spans, message_png, write_png, Figure, Layer, Panel, Point, RGBColor, Shade, YScale,
};
use crate::PlotError;

/// Colour of the estimates' markers and error bars.
const ESTIMATE: RGBColor = RGBColor(31, 119, 180);
/// Colour of the sigma markers.
const SIGMA: RGBColor = RGBColor(214, 96, 16);
/// Colour of the fitted model's (zero-residual) line.
const MODEL: RGBColor = RGBColor(60, 60, 60);
/// The shading of each non-locked state: light, so that the grid shows through the gaps.
const SHADES: [(State, &str, RGBColor); 3] = [
    (State::Searching, "searching", RGBColor(222, 222, 222)),
    (State::Lost, "lock lost", RGBColor(255, 221, 160)),
    (State::Failed, "failed", RGBColor(255, 190, 190)),
];

/// The correlator's state in one interval (the wire's sync status, as plain data).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Tracking a lock; the numbers are valid.
    Locked,
    /// Collecting data for an acquisition.
    Searching,
    /// Tracking, but the peak fell below the lock significance.
    Lost,
    /// An acquisition failed.
    Failed,
}

/// One estimate as the figures need it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Reference time on B's clock, s.
    pub time_s: f64,
    /// The correlator's state in the interval.
    pub state: State,
    /// The delta estimate, ps (NaN unless locked).
    pub delta_ps: f64,
    /// Its standard error, ps (NaN unless locked).
    pub sigma_ps: f64,
}

/// The clock model fitted to the locked estimates: `delta(t) = offset_ps + drift * t`, t in s
/// since the figure's origin (the drift times 1e12 is in ps/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockModel {
    /// delta at the origin, ps.
    pub offset_ps: f64,
    /// Standard error of `offset_ps`, ps.
    pub offset_sigma_ps: f64,
    /// Frequency offset, dimensionless (ps per ps).
    pub drift: f64,
    /// Standard error of `drift`.
    pub drift_sigma: f64,
    /// chi^2 per degree of freedom of the fit; NaN if it has none.
    pub reduced_chi2: f64,
}

impl ClockModel {
    /// The model at `t_s` since the origin, ps.
    pub fn at_ps(&self, t_s: f64) -> f64 {
        self.offset_ps + self.drift * 1e12 * t_s
    }
}

/// A link's estimates over a run.
#[derive(Debug, Clone, Copy)]
pub struct Estimates<'a> {
    /// The link id, for the title.
    pub link: &'a str,
    /// Time of the first estimate on B's clock, s: the figure's t = 0.
    pub origin_s: f64,
    /// The grid interval, s: each estimate stands for the interval around its time.
    pub interval_s: f64,
    /// The estimates, in time order.
    pub estimates: &'a [Estimate],
}

impl Estimates<'_> {
    fn title(&self) -> String {
        format!(
            "{}: delta estimates, residual from the fitted clock model, and sigma",
            self.link
        )
    }
}

/// The time axis of every estimate figure: B's clock since `origin_s`.
pub fn time_axis(origin_s: f64) -> String {
    format!("time on B's clock since the first estimate [s]  (t0 = {origin_s:.3} s)")
}

/// Shades for the intervals in each non-locked state, one grid interval wide around each
/// estimate's time (relative to `origin_s`), consecutive intervals merged.
pub fn state_shades(estimates: &[Estimate], origin_s: f64, interval_s: f64) -> Vec<Shade> {
    SHADES
        .iter()
        .map(|&(state, label, color)| Shade {
            label: label.to_owned(),
            color,
            spans: merge_spans(
                estimates
                    .iter()
                    .filter(|e| e.state == state)
                    .map(|e| e.time_s - origin_s),
                interval_s / 2.0,
            ),
        })
        .collect()
}

/// Writes the figure of `est` with the residuals from `model` to `path` (PNG).
pub fn estimates_png(path: &Path, est: &Estimates, model: &ClockModel) -> Result<(), PlotError> {
    let locked: Vec<&Estimate> = est
        .estimates
        .iter()
        .filter(|e| e.state == State::Locked)
        .collect();
    let t = |e: &Estimate| e.time_s - est.origin_s;
    let residuals = locked
        .iter()
        .map(|e| Point {
            x: t(e),
            y: e.delta_ps - model.at_ps(t(e)),
            err: e.sigma_ps,
        })
        .collect();
    let sigmas = locked
        .iter()
        .map(|e| Point {
            x: t(e),
            y: e.sigma_ps,
            err: 0.0,
        })
        .collect();
    let chi2 = if model.reduced_chi2.is_finite() {
        format!(", chi²/dof = {:.2}", model.reduced_chi2)
    } else {
        String::new()
    };
    let fig = Figure {
        title: est.title(),
        x_desc: time_axis(est.origin_s),
        top: Panel {
            y_desc: "delta − fit [ps]".to_owned(),
            caption: Some(format!(
                "weighted fit over {} locked estimates: offset {:.1} ± {:.1} ps at t = 0, drift {:.2e} ± {:.1e}{chi2}",
                locked.len(),
                model.offset_ps,
                model.offset_sigma_ps,
                model.drift,
                model.drift_sigma
            )),
            y_scale: YScale::Linear,
            layers: vec![
                Layer::HLine {
                    label: Some("fitted clock model".to_owned()),
                    color: MODEL,
                    y: 0.0,
                    dashed: false,
                },
                Layer::Points {
                    label: "delta − fit, ±1σ".to_owned(),
                    color: ESTIMATE,
                    points: residuals,
                },
            ],
        },
        bottom: Panel {
            y_desc: "sigma of delta [ps]".to_owned(),
            caption: None,
            y_scale: YScale::LogIfWide,
            layers: vec![Layer::Points {
                label: "sigma of delta".to_owned(),
                color: SIGMA,
                points: sigmas,
            }],
        },
        shades: state_shades(est.estimates, est.origin_s, est.interval_s),
    };
    write_png(path, &fig)
}

/// Writes a figure for `est` that says `headline` ("no lock", say) and why (`why`, one line)
/// instead of the plot, with the count of estimates in each state: for a link where no clock
/// model could be fitted, such as one with fewer than two locked estimates.
pub fn no_fit_png(
    path: &Path,
    est: &Estimates,
    headline: &str,
    why: &str,
) -> Result<(), PlotError> {
    let count = |s: State| est.estimates.iter().filter(|e| e.state == s).count();
    let counts = format!(
        "{} estimates: {} locked, {} searching, {} with the lock lost, {} failed",
        est.estimates.len(),
        count(State::Locked),
        count(State::Searching),
        count(State::Lost),
        count(State::Failed)
    );
    message_png(path, &est.title(), &[headline, why, &counts])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(time_s: f64, state: State) -> Estimate {
        Estimate {
            time_s,
            state,
            delta_ps: f64::NAN,
            sigma_ps: f64::NAN,
        }
    }

    #[test]
    fn each_state_is_shaded_over_its_own_intervals() {
        let e = [
            est(100.05, State::Searching),
            est(100.15, State::Searching),
            est(100.25, State::Locked),
            est(100.35, State::Lost),
            est(100.45, State::Searching),
        ];
        let shades = state_shades(&e, 100.05, 0.1);
        let spans = |label: &str| {
            shades
                .iter()
                .find(|s| s.label == label)
                .unwrap()
                .spans
                .clone()
        };
        let searching = spans("searching");
        assert_eq!(searching.len(), 2);
        assert!((searching[0].0 + 0.05).abs() < 1e-9 && (searching[0].1 - 0.15).abs() < 1e-9);
        assert!((searching[1].0 - 0.35).abs() < 1e-9);
        assert_eq!(spans("lock lost").len(), 1);
        assert!(spans("failed").is_empty());
    }

    /// Fewer than two locked estimates: the file still says so.
    #[test]
    fn a_link_without_lock_gets_a_figure_that_says_so() {
        let e = [est(1.0, State::Searching), est(1.1, State::Failed)];
        let est = Estimates {
            link: "ny-0-3",
            origin_s: 1.0,
            interval_s: 0.1,
            estimates: &e,
        };
        let path = std::env::temp_dir().join("skyclock-plots-no-lock.png");
        no_fit_png(
            &path,
            &est,
            "no lock",
            "a line needs at least 2 points, got 0",
        )
        .unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }

    #[test]
    fn the_model_is_offset_plus_drift_times_time() {
        let m = ClockModel {
            offset_ps: 4.2e6,
            offset_sigma_ps: 1.0,
            drift: 3e-10,
            drift_sigma: 1e-12,
            reduced_chi2: 1.0,
        };
        assert!((m.at_ps(10.0) - (4.2e6 + 3000.0)).abs() < 1e-6);
    }
}
