//! The passes of a satellite over a station.
//!
//! A pass is an interval in which the satellite stands above the minimum elevation. The
//! search steps the elevation at `step_s` and refines each crossing by bisection; within a
//! pass it finds the highest elevation (golden section), the least range (golden section)
//! and the zero of the range rate (bisection). For a station fixed on the Earth the least
//! range and the zero range rate are one instant, found two ways; it is the instant of best
//! precision in the paper's sense (model.md section 3: t_bin grows with |range rate|). A pass
//! that stays above the minimum for less than one step can be missed; the default step,
//! 10 s, misses only passes that peak within a few hundredths of a degree of the minimum.

use super::eop::Eop;
use super::frames::{look_angles, GeodeticStation, LookAngles};
use super::sgp4_sat::Sgp4Sat;
use super::tle::OrbitError;
use super::Epoch;
use hifitime::Duration;

/// One pass.
#[derive(Debug, Clone, PartialEq)]
pub struct Pass {
    /// The satellite's name.
    pub satellite: String,
    /// Acquisition of signal: the rise through the minimum elevation (or the window's start,
    /// if the pass was under way then: see `clipped`).
    pub aos: Epoch,
    /// Time of closest approach: the least range.
    pub tca: Epoch,
    /// Loss of signal: the set through the minimum elevation (or the window's end).
    pub los: Epoch,
    /// The highest elevation, degrees, and when.
    pub max_elevation_deg: f64,
    /// When the elevation is highest.
    pub max_elevation_at: Epoch,
    /// The least range, m.
    pub min_range_m: f64,
    /// When the range rate crosses zero.
    pub zero_range_rate: Epoch,
    /// The pass began before the window or ends after it.
    pub clipped: bool,
}

/// What to search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassSearch {
    /// The window's start, UTC.
    pub from: Epoch,
    /// Its length, s.
    pub duration_s: f64,
    /// The minimum elevation, degrees.
    pub min_elevation_deg: f64,
    /// The coarse step, s.
    pub step_s: f64,
}

/// Bisection and golden-section tolerance, s.
const TOLERANCE_S: f64 = 1e-3;

fn at(e: Epoch, s: f64) -> Epoch {
    e + Duration::from_seconds(s)
}

/// Every pass of `sat` over `station` in the window, in time order.
pub fn find_passes(
    sat: &Sgp4Sat,
    station: &GeodeticStation,
    search: &PassSearch,
    eop: &Eop,
) -> Result<Vec<Pass>, OrbitError> {
    let check = |field, value: f64, ok: bool, allowed| {
        if ok {
            Ok(())
        } else {
            Err(OrbitError::OutOfRange {
                field,
                value,
                allowed,
            })
        }
    };
    check(
        "window length (s)",
        search.duration_s,
        search.duration_s > 0.0 && search.duration_s <= 366.0 * 86_400.0,
        "above 0, at most a year",
    )?;
    check(
        "minimum elevation (deg)",
        search.min_elevation_deg,
        (-5.0..90.0).contains(&search.min_elevation_deg),
        "-5 to below 90",
    )?;
    check(
        "step (s)",
        search.step_s,
        search.step_s > 0.0 && search.step_s <= 600.0,
        "above 0, at most 600",
    )?;
    let look = |s: f64| -> Result<LookAngles, OrbitError> {
        Ok(look_angles(station, &sat.itrf(at(search.from, s), eop)?))
    };
    let above = |s: f64| -> Result<f64, OrbitError> {
        Ok(look(s)?.elevation_deg - search.min_elevation_deg)
    };
    // The root of `f` between a (f <= 0 side given by `rising`) and b.
    let bisect = |mut a: f64,
                  mut b: f64,
                  f: &dyn Fn(f64) -> Result<f64, OrbitError>|
     -> Result<f64, OrbitError> {
        let fa = f(a)?;
        while b - a > TOLERANCE_S {
            let m = 0.5 * (a + b);
            if (f(m)? > 0.0) == (fa > 0.0) {
                a = m;
            } else {
                b = m;
            }
        }
        Ok(0.5 * (a + b))
    };
    // The maximum of `f` on [a, b] (unimodal there).
    let golden_max = |mut a: f64,
                      mut b: f64,
                      f: &dyn Fn(f64) -> Result<f64, OrbitError>|
     -> Result<f64, OrbitError> {
        let g = (5f64.sqrt() - 1.0) / 2.0;
        let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
        let (mut fc, mut fd) = (f(c)?, f(d)?);
        while b - a > TOLERANCE_S {
            if fc > fd {
                b = d;
                d = c;
                fd = fc;
                c = b - g * (b - a);
                fc = f(c)?;
            } else {
                a = c;
                c = d;
                fc = fd;
                d = a + g * (b - a);
                fd = f(d)?;
            }
        }
        Ok(0.5 * (a + b))
    };
    let end = search.duration_s;
    let mut passes = Vec::new();
    let mut t = 0.0;
    let mut prev = above(0.0)?;
    let mut rise: Option<(f64, bool)> = (prev > 0.0).then_some((0.0, true));
    while t < end {
        let next_t = (t + search.step_s).min(end);
        let next = above(next_t)?;
        if prev <= 0.0 && next > 0.0 {
            rise = Some((bisect(t, next_t, &above)?, false));
        }
        let set = if prev > 0.0 && next <= 0.0 {
            Some((bisect(t, next_t, &above)?, false))
        } else if next_t >= end && next > 0.0 {
            Some((end, true))
        } else {
            None
        };
        if let (Some((aos, clipped_start)), Some((los, clipped_end))) = (rise, set) {
            let t_max = golden_max(aos, los, &|s| Ok(look(s)?.elevation_deg))?;
            let t_tca = golden_max(aos, los, &|s| Ok(-look(s)?.range_m))?;
            let rr = |s: f64| Ok(look(s)?.range_rate_mps);
            let t_zero = if rr(aos)? < 0.0 && rr(los)? > 0.0 {
                bisect(aos, los, &rr)?
            } else {
                t_tca
            };
            passes.push(Pass {
                satellite: sat.name.clone(),
                aos: at(search.from, aos),
                tca: at(search.from, t_tca),
                los: at(search.from, los),
                max_elevation_deg: look(t_max)?.elevation_deg,
                max_elevation_at: at(search.from, t_max),
                min_range_m: look(t_tca)?.range_m,
                zero_range_rate: at(search.from, t_zero),
                clipped: clipped_start || clipped_end,
            });
            rise = None;
        }
        prev = next;
        t = next_t;
    }
    Ok(passes)
}
