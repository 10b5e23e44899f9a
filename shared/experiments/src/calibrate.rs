//! Calibration of the acquisition estimate against the truth (issue 16, `skyclock calibrate`).
//!
//! An acquisition ([`run_link`]: one span, no prior on the offset) reports delta with a
//! standard error `sigma`. This module scans it: over instants of whole passes (low
//! elevation, where the range rate is largest, and culmination, where it crosses zero), over
//! span lengths, and over many seeds per point, it collects `z = (delta_est - delta_true) /
//! sigma`. An honest estimate has `z` distributed as a unit normal: mean 0 (no bias), RMS 1
//! (the sigma is right), and 0.27 % of `|z|` beyond 3.
//!
//! The per-direction errors of the two peaks (`T_AB`, `T_BA` against the truth, each over its
//! own standard error) are kept too: a fault common to both peaks cancels in delta, a fault
//! of one does not, and telling them apart is what the scan is for.
//!
//! Sans-IO and deterministic: every trial's link seed derives from `base_seed`, the point's
//! index and the seed's index; trials run in parallel with rayon and are collected in order.

use rayon::prelude::*;
use skyclock_correlate::{AcquireParams, Reason};
use skyclock_photons::LinkConfig;
use skyclock_sky::geometry::cos_zenith;
use skyclock_sky::{link_state, Constellation, Link, Progress, Scenario};

use crate::link::{run_link, ExperimentError, LinkExperiment, LinkOutcome};

/// Fraction of a unit normal beyond 3 sigma, `erfc(3 / sqrt 2)`.
pub const GAUSS_BEYOND_3: f64 = 0.002_699_796;

/// Where in a pass a point sits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PassPhase {
    /// Elevation `el_deg` while the satellite rises (approaching: range rate < 0).
    Rising {
        /// Elevation, degrees.
        el_deg: f64,
    },
    /// Closest approach (range rate 0, highest elevation).
    Culmination,
    /// Elevation `el_deg` while the satellite sets (receding: range rate > 0).
    Setting {
        /// Elevation, degrees.
        el_deg: f64,
    },
    /// An instant given directly.
    At,
}

impl PassPhase {
    /// A short label: `rise 10`, `culm`, `set 10`, `at`.
    pub fn label(self) -> String {
        match self {
            PassPhase::Rising { el_deg } => format!("rise {el_deg}"),
            PassPhase::Culmination => "culm".into(),
            PassPhase::Setting { el_deg } => format!("set {el_deg}"),
            PassPhase::At => "at".into(),
        }
    }
}

/// One instant of the scan (every span is centred on it).
#[derive(Debug, Clone, PartialEq)]
pub struct Instant {
    /// Which pass (from 1), 0 for an instant given directly.
    pub pass: u32,
    /// Where in the pass.
    pub phase: PassPhase,
    /// True time, s after the scenario epoch.
    pub t_s: f64,
    /// Elevation of the satellite seen from the station, degrees (NaN for a link between
    /// satellites).
    pub elevation_deg: f64,
    /// Range rate, m/s (positive receding).
    pub range_rate_mps: f64,
}

/// The elevation of a ground link's satellite at `t_s`, degrees; NaN for a link between
/// satellites. `sin(el) = cos(zenith)` (model.md section 3).
pub fn elevation_deg(c: &Constellation, link: &Link, t_s: f64) -> f64 {
    match link {
        Link::Ground { station, sat } => {
            let gs = station.state(t_s).pos_eci_m;
            let sv = c.state(*sat, t_s).pos_eci_m;
            cos_zenith(&sv, &gs).clamp(-1.0, 1.0).asin().to_degrees()
        }
        Link::Sat { .. } => f64::NAN,
    }
}

/// Bisection of `f(t) = 0` between `lo` and `hi`, where `f` changes sign, to 1 ms.
fn bisect(mut lo: f64, mut hi: f64, f: impl Fn(f64) -> f64) -> f64 {
    let f_lo = f(lo);
    while hi - lo > 1e-3 {
        let mid = 0.5 * (lo + hi);
        if (f(mid) > 0.0) == (f_lo > 0.0) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The instants of the first `passes` whole passes of a ground link after `from_s`: for each
/// elevation of `elevations_deg` (reached in the pass) the rising and the setting instant,
/// and the culmination (range rate 0). Passes are found on a 1 s grid over at most two days;
/// a pass already in progress at `from_s` is skipped.
pub fn pass_instants(
    scenario: &Scenario,
    link: &Link,
    from_s: f64,
    passes: u32,
    elevations_deg: &[f64],
) -> Vec<Instant> {
    let c = Constellation::new(scenario);
    let visible = |t: f64| link_state(scenario, &c, link, t).visible;
    let el = |t: f64| elevation_deg(&c, link, t);
    let rr = |t: f64| link_state(scenario, &c, link, t).range_rate_mps;
    let mut out = Vec::new();
    let mut t = from_s;
    let end = from_s + 2.0 * 86_400.0;
    // Skip a pass in progress.
    while t < end && visible(t) {
        t += 1.0;
    }
    for pass in 1..=passes {
        while t < end && !visible(t) {
            t += 1.0;
        }
        let rise = t;
        while t < end && visible(t) {
            t += 1.0;
        }
        let set = t;
        if set >= end || set - rise < 2.0 {
            break;
        }
        let culm = {
            // The range rate goes from negative to positive once in a pass.
            let mut k = rise;
            while k + 1.0 < set && rr(k + 1.0) < 0.0 {
                k += 1.0;
            }
            bisect(k, (k + 1.0).min(set), rr)
        };
        let max_el = el(culm);
        let instant = |phase, t_s: f64| Instant {
            pass,
            phase,
            t_s,
            elevation_deg: el(t_s),
            range_rate_mps: rr(t_s),
        };
        let mut els: Vec<f64> = elevations_deg
            .iter()
            .copied()
            .filter(|&e| e < max_el)
            .collect();
        els.sort_by(f64::total_cmp);
        for &e in &els {
            out.push(instant(
                PassPhase::Rising { el_deg: e },
                bisect(rise, culm, |u| el(u) - e),
            ));
        }
        out.push(instant(PassPhase::Culmination, culm));
        for &e in els.iter().rev() {
            out.push(instant(
                PassPhase::Setting { el_deg: e },
                bisect(culm, set, |u| el(u) - e),
            ));
        }
    }
    out
}

/// An instant given directly, with its geometry.
pub fn instant_at(scenario: &Scenario, link: &Link, t_s: f64) -> Instant {
    let c = Constellation::new(scenario);
    Instant {
        pass: 0,
        phase: PassPhase::At,
        t_s,
        elevation_deg: elevation_deg(&c, link, t_s),
        range_rate_mps: link_state(scenario, &c, link, t_s).range_rate_mps,
    }
}

/// One point of the scan: a scenario, a link, an instant and a span.
#[derive(Debug, Clone)]
pub struct CalibrationPoint {
    /// The scenario (built-in profile or a file).
    pub scenario: Scenario,
    /// The link.
    pub link: Link,
    /// The instant the span is centred on.
    pub instant: Instant,
    /// Span length on B's clock, s.
    pub span_s: f64,
}

/// The parameters of a scan. Every field but `points` has a documented default.
#[derive(Debug, Clone)]
pub struct CalibrationParams {
    /// The points.
    pub points: Vec<CalibrationPoint>,
    /// Seeds (trials) per point. Default 30.
    pub seeds: u32,
    /// Seed from which every trial's link seed derives. Default 1.
    pub base_seed: u64,
    /// Injected clock offset of B, ps. Default 12 345 678.9 (as `skyclock link`).
    pub delta_ps: f64,
    /// Injected fractional frequency offset of B's clock. Default 0.
    pub freq_offset: f64,
    /// Whether the correlator gets the predicted range rate. Default true (as `skyclock
    /// link`).
    pub use_range_rate_prior: bool,
    /// Acquisition parameters. Default [`AcquireParams::default`].
    pub acquire: AcquireParams,
    /// A change to every trial's emulation after the default link workload is set up (e.g.
    /// other dead times or jitters), or `None`. Default `None`.
    pub configure: Option<fn(&mut LinkConfig)>,
}

impl CalibrationParams {
    /// The defaults around `points`.
    pub fn new(points: Vec<CalibrationPoint>) -> Self {
        CalibrationParams {
            points,
            seeds: 30,
            base_seed: 1,
            delta_ps: 12_345_678.9,
            freq_offset: 0.0,
            use_range_rate_prior: true,
            acquire: AcquireParams::default(),
            configure: None,
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), ExperimentError> {
        let bad = |field, value: f64, allowed| {
            Err(ExperimentError::OutOfRange {
                field,
                value,
                allowed,
            })
        };
        if !(1..=100_000).contains(&self.seeds) {
            return bad("seeds", self.seeds as f64, "1 to 100000");
        }
        for p in &self.points {
            if !(p.span_s.is_finite() && p.span_s > 0.0 && p.span_s <= 100.0) {
                return bad("span_s", p.span_s, "0 < span <= 100 s");
            }
            let start = p.instant.t_s - p.span_s / 2.0;
            if start * 1e12 <= self.acquire.offset_range_ps || !start.is_finite() {
                return bad(
                    "instant t_s",
                    p.instant.t_s,
                    "the span must start after the offset search range",
                );
            }
        }
        if self.freq_offset.is_nan() || self.freq_offset.abs() > 1e-4 {
            return bad("freq_offset", self.freq_offset, "|y| <= 1e-4");
        }
        if self.delta_ps.is_nan() || self.delta_ps.abs() > 0.5 * self.acquire.offset_range_ps {
            return bad(
                "delta_ps",
                self.delta_ps,
                "|delta| <= half the offset search range",
            );
        }
        Ok(())
    }
}

/// A locked trial against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockedTrial {
    /// Estimated minus true delta, ps.
    pub error_ps: f64,
    /// The reported standard error of delta, ps.
    pub sigma_ps: f64,
    /// Estimated minus true `T_AB`, ps.
    pub ab_error_ps: f64,
    /// The reported standard error of `T_AB`, ps.
    pub ab_sigma_ps: f64,
    /// Estimated minus true `T_BA`, ps.
    pub ba_error_ps: f64,
    /// The reported standard error of `T_BA`, ps.
    pub ba_sigma_ps: f64,
    /// Coincidences in the `c_AB` and `c_BA` fit bands.
    pub coincidences: [u64; 2],
    /// Accidentals estimated in them.
    pub accidentals: [f64; 2],
    /// Fitted peak RMS widths, ps.
    pub rms_ps: [f64; 2],
    /// Whether each direction fitted a curvature.
    pub curved: [bool; 2],
    /// Estimated range rate, m/s.
    pub range_rate_mps: f64,
}

impl LockedTrial {
    /// `error / sigma` of delta.
    pub fn z(&self) -> f64 {
        self.error_ps / self.sigma_ps
    }
}

/// One trial: its seed and what came of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// The link seed.
    pub seed: u64,
    /// The estimate against the truth, or why there was none.
    pub outcome: Result<LockedTrial, Reason>,
}

/// The distribution of some `z` values.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ZStats {
    /// How many.
    pub n: usize,
    /// Their mean (the bias, in sigmas).
    pub mean: f64,
    /// Their RMS (the scale of the sigma's error; 1 when honest).
    pub rms: f64,
    /// The fraction with `|z| > 3`.
    pub beyond_3: f64,
    /// The largest `|z|`.
    pub max_abs: f64,
}

impl ZStats {
    /// The statistics of `zs`.
    pub fn of(zs: impl Iterator<Item = f64>) -> ZStats {
        let (mut n, mut s, mut s2, mut out, mut max) = (0usize, 0.0, 0.0, 0usize, 0.0f64);
        for z in zs {
            n += 1;
            s += z;
            s2 += z * z;
            out += usize::from(z.abs() > 3.0);
            max = max.max(z.abs());
        }
        if n == 0 {
            return ZStats::default();
        }
        let nf = n as f64;
        ZStats {
            n,
            mean: s / nf,
            rms: (s2 / nf).sqrt(),
            beyond_3: out as f64 / nf,
            max_abs: max,
        }
    }
}

/// One point's trials and their statistics.
#[derive(Debug, Clone)]
pub struct PointResult {
    /// The point.
    pub point: CalibrationPoint,
    /// Every trial, in seed order.
    pub trials: Vec<Trial>,
    /// `z` of delta over the locked trials.
    pub z: ZStats,
    /// `z` of `T_AB` and of `T_BA`.
    pub z_peaks: [ZStats; 2],
    /// Mean reported sigma of delta, ps (NaN without a lock).
    pub mean_sigma_ps: f64,
    /// RMS error of delta, ps (NaN without a lock).
    pub rms_error_ps: f64,
    /// Trials that did not lock.
    pub failures: usize,
}

impl PointResult {
    fn of(point: CalibrationPoint, trials: Vec<Trial>) -> PointResult {
        let locked: Vec<LockedTrial> = trials.iter().filter_map(|t| t.outcome.ok()).collect();
        let n = locked.len() as f64;
        let mean = |f: &dyn Fn(&LockedTrial) -> f64| {
            if locked.is_empty() {
                f64::NAN
            } else {
                locked.iter().map(f).sum::<f64>() / n
            }
        };
        PointResult {
            z: ZStats::of(locked.iter().map(LockedTrial::z)),
            z_peaks: [
                ZStats::of(locked.iter().map(|l| l.ab_error_ps / l.ab_sigma_ps)),
                ZStats::of(locked.iter().map(|l| l.ba_error_ps / l.ba_sigma_ps)),
            ],
            mean_sigma_ps: mean(&|l| l.sigma_ps),
            rms_error_ps: mean(&|l| l.error_ps * l.error_ps).sqrt(),
            failures: trials.len() - locked.len(),
            point,
            trials,
        }
    }
}

/// The scan's result.
#[derive(Debug, Clone)]
pub struct CalibrationReport {
    /// Per point, in the order of the parameters.
    pub points: Vec<PointResult>,
    /// `z` of delta over every locked trial.
    pub overall: ZStats,
}

impl CalibrationReport {
    /// The largest `|mean z|` of the points with at least `min_n` locked trials.
    pub fn worst_bias(&self, min_n: usize) -> f64 {
        self.points
            .iter()
            .filter(|p| p.z.n >= min_n)
            .map(|p| p.z.mean.abs())
            .fold(0.0, f64::max)
    }
}

/// The link seed of trial `k` of point `i`: SplitMix64's finaliser (Steele, Lea, Flood 2014)
/// over the base seed and the indices.
pub fn trial_seed(base_seed: u64, point: usize, k: u32) -> u64 {
    let mut z = base_seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((point as u64) << 32 | k as u64);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One trial of point `p`.
pub fn run_trial(
    params: &CalibrationParams,
    p: &CalibrationPoint,
    seed: u64,
) -> Result<Trial, ExperimentError> {
    let at_s = p.instant.t_s - p.span_s / 2.0;
    let mut exp = LinkExperiment::new(&p.scenario, p.link.clone(), at_s, p.span_s, seed);
    exp.config.b.clock.offset_ps = params.delta_ps;
    exp.config.b.clock.freq_offset = params.freq_offset;
    exp.params = params.acquire.clone();
    exp.use_range_rate_prior = params.use_range_rate_prior;
    if let Some(f) = params.configure {
        f(&mut exp.config);
    }
    let r = run_link(&exp)?;
    let outcome = match (r.outcome, r.lock) {
        (LinkOutcome::Locked { solution, .. }, Some(lock)) => {
            let t = &r.truth;
            Ok(LockedTrial {
                error_ps: solution.delta_ps - t.delta_ps,
                sigma_ps: solution.sigma_ps,
                ab_error_ps: lock.ab.line.offset_ps - t.t_ab_ps,
                ab_sigma_ps: lock.ab.sigma_ps,
                ba_error_ps: lock.ba.line.offset_ps - t.t_ba_ps,
                ba_sigma_ps: lock.ba.sigma_ps,
                coincidences: [lock.ab.coincidences, lock.ba.coincidences],
                accidentals: [lock.ab.accidentals, lock.ba.accidentals],
                rms_ps: [lock.ab.rms_ps, lock.ba.rms_ps],
                curved: [
                    lock.ab.drift_rate_per_s != 0.0,
                    lock.ba.drift_rate_per_s != 0.0,
                ],
                range_rate_mps: solution.range_rate_mps,
            })
        }
        (LinkOutcome::Failed { reason, .. }, _) => Err(reason),
        (LinkOutcome::Locked { .. }, None) => unreachable!("run_link reports the lock"),
    };
    Ok(Trial { seed, outcome })
}

/// Runs the scan: every point, `seeds` trials each, in parallel; `progress` counts trials.
pub fn run_calibration(
    params: &CalibrationParams,
    progress: &dyn Progress,
) -> Result<CalibrationReport, ExperimentError> {
    params.validate()?;
    let jobs: Vec<(usize, u32)> = (0..params.points.len())
        .flat_map(|i| (0..params.seeds).map(move |k| (i, k)))
        .collect();
    let trials: Vec<Trial> = jobs
        .par_iter()
        .map(|&(i, k)| {
            let t = run_trial(
                params,
                &params.points[i],
                trial_seed(params.base_seed, i, k),
            );
            progress.add(1);
            t
        })
        .collect::<Result<_, _>>()?;
    let per = params.seeds as usize;
    let points: Vec<PointResult> = params
        .points
        .iter()
        .enumerate()
        .map(|(i, p)| PointResult::of(p.clone(), trials[i * per..(i + 1) * per].to_vec()))
        .collect();
    let overall = ZStats::of(
        points
            .iter()
            .flat_map(|p| p.trials.iter().filter_map(|t| t.outcome.ok()))
            .map(|l| l.z()),
    );
    Ok(CalibrationReport { points, overall })
}

#[cfg(test)]
mod tests {
    use super::*;
    use skyclock_sky::{SatId, Station};

    fn ny_03(s: &Scenario) -> Link {
        Link::Ground {
            station: Station::parse("New York", s).unwrap(),
            sat: SatId { orbit: 0, index: 3 },
        }
    }

    /// New York's first pass of 0:3 after 15 000 s culminates near 16 075 s (model.md
    /// section 11) with the range rate crossing zero there; the rising instants approach, the
    /// setting ones recede, at the asked elevations, symmetric about the culmination.
    #[test]
    fn pass_instants_find_the_pass_geometry() {
        let s = Scenario::builtin("single-orbit").unwrap();
        let link = ny_03(&s);
        let v = pass_instants(&s, &link, 15_000.0, 1, &[10.0, 30.0]);
        assert_eq!(v.len(), 5, "{v:?}");
        let culm = &v[2];
        assert_eq!(culm.phase, PassPhase::Culmination);
        assert!((culm.t_s - 16_075.0).abs() < 30.0, "{culm:?}");
        assert!(culm.range_rate_mps.abs() < 1.0, "{culm:?}");
        for (rise, set, el) in [(&v[0], &v[4], 10.0), (&v[1], &v[3], 30.0)] {
            assert!(rise.range_rate_mps < -1000.0 && set.range_rate_mps > 1000.0);
            assert!(
                (rise.elevation_deg - el).abs() < 0.01 && (set.elevation_deg - el).abs() < 0.01
            );
            // The pass is nearly symmetric (Earth's rotation makes it slightly not).
            let (a, b) = (culm.t_s - rise.t_s, set.t_s - culm.t_s);
            assert!((a - b).abs() < 0.05 * a, "{a} {b}");
        }
    }

    #[test]
    fn z_stats_of_known_values() {
        let z = ZStats::of([1.0, -1.0, 3.5, -0.5].into_iter());
        assert_eq!(z.n, 4);
        assert!((z.mean - 0.75).abs() < 1e-12);
        assert!((z.rms - (14.5f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((z.beyond_3 - 0.25).abs() < 1e-12);
        assert_eq!(z.max_abs, 3.5);
    }
}
