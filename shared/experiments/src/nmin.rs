//! The paper's N_min, measured (issue 3, "The paper's N_min, measured"; `skyclock nmin`).
//!
//! model.md section 1 gives the best precision of an uncompensated peak as
//! `t_bin = N_min |v_rad| / (c R eta)` (paper2): the acquisition must collect `N_min`
//! coincidences, `N_min / (R eta)` seconds, and over that time the path changes by
//! `v_rad N_min / (R eta)`. The paper does not state `N_min`; 10 reproduces its tables.
//!
//! This module measures it on emulated photons. A synthetic link has its efficiency and radial
//! velocity set directly:
//!
//! - A is fixed at the ECI origin; B moves along +x at `v_rad` from `initial_range_m` (so the
//!   light times are reciprocal and the non-reciprocity is 0);
//! - `Channel::Constant` with `T = eta / (kappa_local kappa_remote)` in both directions;
//! - the default link workload's detectors, with the jitter as a parameter.
//!
//! The correlator searches a fixed offset range on a fixed coarse bin (one FFT length, one
//! window over the whole span, no doublings), so that the detection threshold is the same
//! everywhere on the sweep. For each `(eta, v_rad)` the shortest acquisition time `T_acq` at
//! which the correlator locks on the right peak at >= `min_significance` with probability
//! >= `detect_probability` over `seeds` seeds is found by a geometric scan and a bisection.
//!
//! Two compensation modes are swept: [`Compensation::Off`] (no drift search, no range-rate
//! prior: the coarse peak smears with `v_rad T / c`, as in the formula) and
//! [`Compensation::RangeRatePrior`] (the predicted range rate is passed, so the coarse stage
//! removes the drift). In both modes the correlator's fine stage fits a line (offset and
//! drift) to the coincidence list, so its own delta estimate is always drift-compensated; the
//! uncompensated precision is therefore measured with a separate estimator,
//! [`uncompensated_delta_ps`]: the centroid of each peak accumulated without drift correction.
//!
//! Deterministic: every trial's seed derives from `base_seed`, the grid indices and the seed
//! index, and the same seeds serve both modes. Trials run in parallel with rayon.

use rayon::prelude::*;
use skyclock_correlate::{
    acquire, AcquireOutcome, AcquireParams, ChannelDelays, LinkTags, Lock, SPEED_OF_LIGHT_MPS,
};
use skyclock_photons::{
    truth_at, Batch, Channel, ClockModel, Detector, Emulator, LinkConfig, Motion, Party, Side,
};
use skyclock_sky::scenario::LightTime;
use skyclock_sky::Progress;

use crate::link::ExperimentError;

/// Picoseconds per second.
const PS_PER_S: f64 = 1e12;
/// How many times the correlator lets A's widened window wrap around the coarse period before
/// the bin grows (`WRAP_MAX` in `skyclock-correlate`'s acquisition); it bounds the span over
/// which the coarse bin stays fixed.
const CORRELATOR_WRAP_MAX: f64 = 2.0;
/// Half-width of the uncompensated centroid's band beyond half the smear, in pair jitters.
const CENTROID_BAND_SIGMAS: f64 = 4.0;
/// Iterations of the uncompensated centroid (each re-centres the band on the last centroid;
/// the accidentals' pull towards the band centre shrinks geometrically).
const CENTROID_ITERATIONS: usize = 8;

/// Whether the acquisition knows about the motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Compensation {
    /// No drift search and no range-rate prior: the coarse peak smears with the motion, as the
    /// formula assumes. Precision: the uncompensated centroid.
    Off,
    /// The true range rate is passed as the prior (as the ground segment's ephemeris would),
    /// so the coarse stage compensates B's tags. Precision: the correlator's fitted delta.
    RangeRatePrior,
}

impl Compensation {
    /// `off` or `prior`.
    pub fn code(self) -> &'static str {
        match self {
            Compensation::Off => "off",
            Compensation::RangeRatePrior => "prior",
        }
    }
}

/// The parameters of the N_min experiment. Every field has a documented default ([`Default`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NminParams {
    /// Link efficiencies eta (coincidence probability per pair) to sweep, each in (0, 0.25]
    /// (T = 4 eta must stay <= 1). Default 3e-3, 1e-2, 3e-2.
    pub etas: Vec<f64>,
    /// Radial velocities to sweep, m/s, each in [0, 20000]. Default 0, 2000, 7000.
    pub v_rad_mps: Vec<f64>,
    /// Seeds (trials) per acquisition time. Default 10.
    pub seeds: u32,
    /// Required detection probability. Default 0.9.
    pub detect_probability: f64,
    /// SPDC pair rate R of each source, pairs/s. Default 1e7 (the default link workload).
    pub source_rate_hz: f64,
    /// Detector efficiency kappa of every detector. Default 0.5.
    pub kappa: f64,
    /// RMS jitter of every detector, ps. Default 20 (SNSPD-like): far below the smear at the
    /// sweep's velocities, so that the smear is the peak's resolution and the comparison with
    /// the no-floor formula is clean. The default link workload's 350 ps is a flag away.
    pub jitter_ps: f64,
    /// Dark counts of every detector, 1/s. Default 500.
    pub dark_hz: f64,
    /// Background light on the remote detectors, 1/s. Default 1e5.
    pub background_hz: f64,
    /// Dead time of every detector, ps. Default 50 ns.
    pub dead_time_ps: f64,
    /// Time-tagger resolution, ps. Default 1.
    pub resolution_ps: u64,
    /// Distance A to B at the start of the acquisition, m. Default 3 km (10 us light time,
    /// inside the offset range).
    pub initial_range_m: f64,
    /// B's clock offset delta, ps. Default 2 us.
    pub delta_ps: f64,
    /// True time at which the acquisition starts, s. Must leave room for the offset range
    /// before it. Default 0.01 s.
    pub start_s: f64,
    /// Half-width of the searched offset range, ps. With `fft_log2` it fixes the coarse bin
    /// (the smallest power of two ps with `2^fft_log2` bins covering twice the range).
    /// Default 300 us: with 2^20 bins, a 1024 ps bin.
    pub offset_range_ps: f64,
    /// log2 of the coarse FFT length, used as both `fft_log2` and `max_fft_log2`.
    /// Default 20.
    pub fft_log2: u32,
    /// The coarse peak's significance threshold, sigma. Default 5.
    pub min_significance: f64,
    /// Fewest coincidences the correlator's refined peak must have. Default 10, the
    /// correlator's own default: with a 1 ns bin and these backgrounds this floor, not the
    /// significance, is what binds, so N_min measures the correlator as it is configured.
    pub min_coincidences: u64,
    /// A lock counts as a detection only if its delta error is within
    /// `max(v_rad T / c, tolerance_floor_ps)`. Default 1 ns.
    pub tolerance_floor_ps: f64,
    /// Shortest acquisition time the scan tries, as a fraction of the longest. Default 2^-10.
    pub scan_floor: f64,
    /// Bisection steps after the geometric scan (each halves the bracket in log time).
    /// Default 5 (2.2 % resolution on T_acq).
    pub bisection_steps: u32,
    /// Longest acquisition time tried, s; capped by the span over which the coarse bin stays
    /// fixed. Default 1 s.
    pub max_acquisition_s: f64,
    /// Seed from which every trial's link seed derives. Default 1.
    pub base_seed: u64,
}

impl Default for NminParams {
    fn default() -> Self {
        NminParams {
            etas: vec![3e-3, 1e-2, 3e-2],
            v_rad_mps: vec![0.0, 2000.0, 7000.0],
            seeds: 10,
            detect_probability: 0.9,
            source_rate_hz: 1e7,
            kappa: 0.5,
            jitter_ps: 20.0,
            dark_hz: 500.0,
            background_hz: 1e5,
            dead_time_ps: 50_000.0,
            resolution_ps: 1,
            initial_range_m: 3000.0,
            delta_ps: 2e6,
            start_s: 0.01,
            offset_range_ps: 3e8,
            fft_log2: 20,
            min_significance: 5.0,
            min_coincidences: 10,
            tolerance_floor_ps: 1000.0,
            scan_floor: 1.0 / 1024.0,
            bisection_steps: 5,
            max_acquisition_s: 1.0,
            base_seed: 1,
        }
    }
}

fn out_of_range(field: &'static str, value: f64, allowed: &'static str) -> ExperimentError {
    ExperimentError::OutOfRange {
        field,
        value,
        allowed,
    }
}

fn check(
    field: &'static str,
    v: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), ExperimentError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(field, v, allowed))
    }
}

impl NminParams {
    /// Checks the sweep's own fields (the emulator and the correlator check theirs).
    pub fn validate(&self) -> Result<(), ExperimentError> {
        if self.etas.is_empty() || self.v_rad_mps.is_empty() {
            return Err(out_of_range("etas / v_rad_mps", 0.0, "at least one value"));
        }
        for &e in &self.etas {
            check("etas", e, 1e-9, 0.25, "(0, 0.25]")?;
        }
        for &v in &self.v_rad_mps {
            check("v_rad_mps", v, 0.0, 2e4, "[0, 20000] m/s")?;
        }
        check("seeds", self.seeds as f64, 1.0, 1e5, "1..=100000")?;
        check(
            "detect_probability",
            self.detect_probability,
            1e-3,
            1.0,
            "(0, 1]",
        )?;
        check("kappa", self.kappa, 1e-3, 1.0, "(0, 1]")?;
        check(
            "initial_range_m",
            self.initial_range_m,
            1.0,
            1e7,
            "[1, 1e7] m",
        )?;
        check("scan_floor", self.scan_floor, 1e-6, 1.0, "[1e-6, 1]")?;
        check(
            "bisection_steps",
            self.bisection_steps as f64,
            0.0,
            30.0,
            "0..=30",
        )?;
        check(
            "max_acquisition_s",
            self.max_acquisition_s,
            1e-6,
            100.0,
            "(0, 100] s",
        )?;
        check(
            "tolerance_floor_ps",
            self.tolerance_floor_ps,
            0.0,
            1e9,
            "[0, 1e9] ps",
        )?;
        let lead_s = (2.0 * self.offset_range_ps + self.delta_ps.abs()) / PS_PER_S;
        check(
            "start_s",
            self.start_s,
            lead_s * (1.0 + 1e-9),
            1e5,
            "> 2 offset_range + |delta| (no negative tags)",
        )?;
        // Both peaks, at the end of the longest span and the fastest velocity, must stay in
        // the searched range.
        let v_max = self.v_rad_mps.iter().fold(0.0f64, |m, v| m.max(*v));
        let far = (self.initial_range_m + v_max * self.max_span_s()) / SPEED_OF_LIGHT_MPS
            * PS_PER_S
            + self.delta_ps.abs();
        if far >= 0.8 * self.offset_range_ps {
            return Err(out_of_range(
                "offset_range_ps",
                self.offset_range_ps,
                "> 1.25 x (light time at the longest span + |delta|)",
            ));
        }
        self.acquire_params().validate()?;
        Ok(())
    }

    /// The coarse bin the correlator uses, ps: the smallest power of two with `2^fft_log2`
    /// bins covering `2 offset_range` (as `skyclock-correlate` computes it).
    pub fn coarse_bin_ps(&self) -> f64 {
        let n = (1u64 << self.fft_log2) as f64;
        let need = (2.0 * self.offset_range_ps / n).ceil().max(1.0) as u64;
        need.next_power_of_two() as f64
    }

    /// The longest span over which the coarse bin stays fixed, s: the correlator's folded
    /// period `2^fft_log2 bin` must hold `(span + 2 range) / WRAP_MAX` (one bin of margin),
    /// capped by `max_acquisition_s`.
    pub fn max_span_s(&self) -> f64 {
        let bin = self.coarse_bin_ps();
        let period = (1u64 << self.fft_log2) as f64 * bin;
        let span = CORRELATOR_WRAP_MAX * period - 2.0 * self.offset_range_ps - 2.0 * bin;
        (span / PS_PER_S).min(self.max_acquisition_s)
    }

    /// The correlator's parameters: fixed offset range, one FFT length, one coarse window, no
    /// drift search, the sweep's significance threshold.
    pub fn acquire_params(&self) -> AcquireParams {
        AcquireParams {
            offset_range_ps: self.offset_range_ps,
            drift_range: 0.0,
            fft_log2: self.fft_log2,
            max_fft_log2: self.fft_log2,
            max_doublings: 0,
            min_significance: self.min_significance,
            min_coincidences: self.min_coincidences,
            resolution_ps: self.resolution_ps as f64,
            ..AcquireParams::default()
        }
    }

    /// The link's configuration at efficiency `eta`, radial velocity `v_rad_mps`, link seed
    /// `seed`.
    pub fn link_config(&self, eta: f64, v_rad_mps: f64, seed: u64) -> LinkConfig {
        let detector = |background_hz: f64| Detector {
            kappa: self.kappa,
            jitter_ps: self.jitter_ps,
            dark_hz: self.dark_hz,
            background_hz,
            dead_time_ps: self.dead_time_ps,
            delay_ps: 0.0,
        };
        let party = |motion: Motion, offset_ps: f64, node_seed: u64| Party {
            source_rate_hz: self.source_rate_hz,
            local: detector(0.0),
            remote: detector(self.background_hz),
            resolution_ps: self.resolution_ps,
            clock: ClockModel {
                offset_ps,
                ..ClockModel::default()
            },
            node_seed,
            motion,
        };
        // eta = kappa_local T kappa_remote (model.md section 3).
        let t = eta / (self.kappa * self.kappa);
        LinkConfig {
            a: party(
                Motion::Fixed {
                    pos_eci_m: [0.0; 3],
                },
                0.0,
                1,
            ),
            b: party(
                Motion::Linear {
                    pos_eci_m: [self.initial_range_m - v_rad_mps * self.start_s, 0.0, 0.0],
                    vel_eci_mps: [v_rad_mps, 0.0, 0.0],
                },
                self.delta_ps,
                2,
            ),
            channel: Channel::Constant { t_ab: t, t_ba: t },
            // A is at rest, so the exact light times are reciprocal: L/c is exact here.
            light_time: LightTime::Reciprocal,
            link_seed: seed,
            jitter_truncation_sigma: 5.0,
            slot_ps: 100_000_000,
            max_light_time_rate: 1e-4,
            dead_time_lookback: 64.0,
        }
    }
}

/// One emulate-and-acquire trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// Whether the correlator locked on the right peak (within the tolerance).
    pub detected: bool,
    /// The correlator's delta minus the truth, ps, when locked.
    pub error_ps: Option<f64>,
    /// The uncompensated centroid's delta minus the truth, ps, when locked.
    pub centroid_error_ps: Option<f64>,
    /// Coincidences in the weaker direction's fitted peak, when locked.
    pub coincidences: Option<u64>,
}

/// The link seed of trial `k` at grid point `(i, j)`: the same for both compensation modes.
fn trial_seed(base: u64, i: usize, j: usize, k: u32) -> u64 {
    let mut z = base
        ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ u64::from(k).wrapping_mul(0x1656_67B1_9E37_79F9);
    // splitmix64 finaliser.
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The centroid of the differences `remote - local - ...` of one direction within `+-half_ps`
/// of `centre_ps`, iterated from `centre_ps`; `None` with no pair in the band.
///
/// `pairs` yields, for a band, every pair's time difference on the peak's axis (`T_AB`:
/// B remote minus A local; `T_BA`: A remote minus B local), with no drift correction: this is
/// the peak "accumulated without motion compensation" of model.md section 1.
fn centroid(
    later: &[u64],
    earlier: &[u64],
    sign: f64,
    centre_ps: f64,
    half_ps: f64,
) -> Option<f64> {
    let mut c = centre_ps;
    for _ in 0..CENTROID_ITERATIONS {
        // Pairs (x in `later`, y in `earlier`) with sign * (x - y) within c +- half: for
        // `T_AB` x is B's remote tag and y A's local one (difference T); for `T_BA` the roles
        // are swapped and the sign flips, so that the walk is always over increasing x.
        let (mut sum, mut n) = (0.0, 0u64);
        let mut lo = 0usize;
        for &x in later {
            let x = x as f64;
            let (ylo, yhi) = if sign > 0.0 {
                (x - c - half_ps, x - c + half_ps)
            } else {
                (x + c - half_ps, x + c + half_ps)
            };
            while lo < earlier.len() && (earlier[lo] as f64) < ylo {
                lo += 1;
            }
            let mut k = lo;
            while k < earlier.len() && (earlier[k] as f64) <= yhi {
                sum += sign * (x - earlier[k] as f64);
                n += 1;
                k += 1;
            }
        }
        if n == 0 {
            return None;
        }
        c = sum / n as f64;
    }
    Some(c)
}

/// Delta from the two peaks accumulated without drift correction (model.md section 1,
/// `delta = (T_AB - T_BA) / 2` with no non-reciprocity): each peak's centroid in a band of
/// half the smear `smear_ps` plus `CENTROID_BAND_SIGMAS` pair jitters `pair_jitter_ps` around
/// the lock's peaks, iterated. Both peaks drift at `+v_rad / c`, so their smears cancel in
/// delta to first order; what remains is the smeared peaks' statistical error, which grows
/// with the smear.
pub fn uncompensated_delta_ps(
    tags: &LinkTags<'_>,
    lock: &Lock,
    smear_ps: f64,
    pair_jitter_ps: f64,
) -> Option<f64> {
    let half = 0.5 * smear_ps + CENTROID_BAND_SIGMAS * pair_jitter_ps;
    let t_ab = centroid(
        tags.b_remote_ps,
        tags.a_local_ps,
        1.0,
        lock.ab.line.offset_ps,
        half,
    )?;
    let t_ba = centroid(
        tags.b_local_ps,
        tags.a_remote_ps,
        -1.0,
        lock.ba.line.offset_ps,
        half,
    )?;
    Some(0.5 * (t_ab - t_ba))
}

/// Runs one trial: emulates `acquisition_s` of the link from `start_s` and acquires.
pub fn run_trial(
    p: &NminParams,
    eta: f64,
    v_rad_mps: f64,
    mode: Compensation,
    acquisition_s: f64,
    seed: u64,
) -> Result<Trial, ExperimentError> {
    let cfg = p.link_config(eta, v_rad_mps, seed);
    let mut ea = Emulator::new(cfg.clone(), Side::A)?;
    let mut eb = Emulator::new(cfg.clone(), Side::B)?;
    let range = p.offset_range_ps;
    let t0 = p.start_s * PS_PER_S;
    ea.check_start((t0 - 2.0 * range) / PS_PER_S)?;
    eb.check_start(p.start_s)?;
    // A's clock reads true time; B's reads it plus delta.
    let b0 = (t0 + p.delta_ps) as u64;
    let b1 = b0 + (acquisition_s * PS_PER_S) as u64;
    let a0 = t0 as u64;
    let margin = range as u64 + b0.abs_diff(a0);
    let (mut a, mut b) = (Batch::default(), Batch::default());
    ea.batch_into(a0.saturating_sub(margin), a0 + (b1 - b0) + margin, &mut a)?;
    eb.batch_into(b0, b1, &mut b)?;
    let tags = LinkTags {
        a_local_ps: &a.local_ps,
        a_remote_ps: &a.remote_ps,
        b_local_ps: &b.local_ps,
        b_remote_ps: &b.remote_ps,
    };
    let missed = Trial {
        detected: false,
        error_ps: None,
        centroid_error_ps: None,
        coincidences: None,
    };
    if [&a.local_ps, &a.remote_ps, &b.local_ps, &b.remote_ps]
        .iter()
        .any(|c| c.is_empty())
    {
        return Ok(missed);
    }
    let prior = match mode {
        Compensation::Off => None,
        Compensation::RangeRatePrior => Some(v_rad_mps),
    };
    let lock = match acquire(&tags, b0, b1, prior, &p.acquire_params())? {
        AcquireOutcome::Locked(lock) => lock,
        AcquireOutcome::Failed { .. } => return Ok(missed),
    };
    let reference = lock.ab.line.ref_time_ps.max(0) as u64;
    let truth = truth_at(&cfg, reference);
    let solution = lock.solution(0.0, &ChannelDelays::default());
    let error = solution.delta_ps - truth.delta_ps;
    let smear_ps = v_rad_mps * acquisition_s / SPEED_OF_LIGHT_MPS * PS_PER_S;
    let tolerance = smear_ps.max(p.tolerance_floor_ps);
    let pair_jitter = (2.0f64).sqrt() * p.jitter_ps.max(p.resolution_ps as f64);
    let centroid_error =
        uncompensated_delta_ps(&tags, &lock, smear_ps, pair_jitter).map(|d| d - truth.delta_ps);
    Ok(Trial {
        detected: error.abs() <= tolerance,
        error_ps: Some(error),
        centroid_error_ps: centroid_error,
        coincidences: Some(lock.ab.coincidences.min(lock.ba.coincidences)),
    })
}

/// The outcome of `seeds` trials at one acquisition time.
#[derive(Debug, Clone, PartialEq)]
struct Batchful {
    passed: bool,
    detected: u32,
    trials: Vec<Trial>,
}

/// Runs the seeds at one acquisition time, stopping as soon as the required probability is out
/// of reach.
fn try_time(
    p: &NminParams,
    grid: (usize, usize),
    mode: Compensation,
    acquisition_s: f64,
) -> Result<Batchful, ExperimentError> {
    let (eta, v) = (p.etas[grid.0], p.v_rad_mps[grid.1]);
    let allowed_misses = ((1.0 - p.detect_probability) * p.seeds as f64 + 1e-9).floor() as u32;
    let mut misses = 0;
    let mut trials = Vec::with_capacity(p.seeds as usize);
    for k in 0..p.seeds {
        let seed = trial_seed(p.base_seed, grid.0, grid.1, k);
        let t = run_trial(p, eta, v, mode, acquisition_s, seed)?;
        if !t.detected {
            misses += 1;
        }
        trials.push(t);
        if misses > allowed_misses {
            break;
        }
    }
    Ok(Batchful {
        passed: misses <= allowed_misses,
        detected: trials.iter().filter(|t| t.detected).count() as u32,
        trials,
    })
}

/// The result at one grid point and compensation mode.
#[derive(Debug, Clone, PartialEq)]
pub struct PointResult {
    /// Link efficiency eta.
    pub eta: f64,
    /// Radial velocity, m/s.
    pub v_rad_mps: f64,
    /// Compensation mode.
    pub compensation: Compensation,
    /// The shortest acquisition time that detects with the required probability, s; `None` if
    /// none up to the fixed-bin span does.
    pub t_acq_s: Option<f64>,
    /// `R eta T_acq`: the expected coincidences per direction at `T_acq`.
    pub n_expected: Option<f64>,
    /// Mean coincidences of the weaker direction's fitted peak over the detections.
    pub n_measured: Option<f64>,
    /// The smear `v_rad T_acq / c` of an uncompensated peak, ps: the paper's t_bin with
    /// `N_min = R eta T_acq`.
    pub smear_ps: Option<f64>,
    /// Detections / seeds at `T_acq`.
    pub detect_fraction: Option<f64>,
    /// RMS delta error of the correlator's (drift-fitted) estimate over the detections, ps.
    pub rms_error_ps: Option<f64>,
    /// RMS delta error of the uncompensated centroid over the detections, ps.
    pub rms_centroid_error_ps: Option<f64>,
    /// `v_rad / (c R eta)`, ps: t_bin per coincidence of (paper2).
    pub tbin_per_n_ps: f64,
}

impl PointResult {
    /// The precision reached in this mode: the uncompensated centroid's RMS error with
    /// compensation off, the correlator's with the prior.
    pub fn precision_ps(&self) -> Option<f64> {
        match self.compensation {
            Compensation::Off => self.rms_centroid_error_ps,
            Compensation::RangeRatePrior => self.rms_error_ps,
        }
    }
}

fn rms(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for v in values {
        s += v * v;
        n += 1;
    }
    (n > 0).then(|| (s / n as f64).sqrt())
}

/// Finds T_acq at one grid point: a geometric scan upward in factors of 2 from
/// `scan_floor * max_span` to the first time that passes (the detection probability need not
/// be monotonic in time without compensation: past `c bin / v_rad` the smear spreads the peak
/// over more bins), then a bisection in log time between that time and the one before.
pub fn find_point(
    p: &NminParams,
    grid: (usize, usize),
    mode: Compensation,
) -> Result<PointResult, ExperimentError> {
    let (eta, v) = (p.etas[grid.0], p.v_rad_mps[grid.1]);
    let r_eta = p.source_rate_hz * eta;
    let hi = p.max_span_s();
    let mut times = Vec::new();
    let mut t = hi;
    while t >= hi * p.scan_floor {
        times.push(t);
        t *= 0.5;
    }
    times.reverse();
    let mut found: Option<(f64, Batchful)> = None;
    let mut below = None;
    for &t in &times {
        let b = try_time(p, grid, mode, t)?;
        if b.passed {
            found = Some((t, b));
            break;
        }
        below = Some(t);
    }
    let tbin_per_n_ps = v / (SPEED_OF_LIGHT_MPS * r_eta) * PS_PER_S;
    let Some((mut t_hi, mut best)) = found else {
        return Ok(PointResult {
            eta,
            v_rad_mps: v,
            compensation: mode,
            t_acq_s: None,
            n_expected: None,
            n_measured: None,
            smear_ps: None,
            detect_fraction: None,
            rms_error_ps: None,
            rms_centroid_error_ps: None,
            tbin_per_n_ps,
        });
    };
    if let Some(mut t_lo) = below {
        for _ in 0..p.bisection_steps {
            let mid = (t_lo * t_hi).sqrt();
            let b = try_time(p, grid, mode, mid)?;
            if b.passed {
                t_hi = mid;
                best = b;
            } else {
                t_lo = mid;
            }
        }
    }
    let hits: Vec<&Trial> = best.trials.iter().filter(|t| t.detected).collect();
    let n_measured = (!hits.is_empty()).then(|| {
        hits.iter()
            .filter_map(|t| t.coincidences)
            .map(|c| c as f64)
            .sum::<f64>()
            / hits.len() as f64
    });
    Ok(PointResult {
        eta,
        v_rad_mps: v,
        compensation: mode,
        t_acq_s: Some(t_hi),
        n_expected: Some(r_eta * t_hi),
        n_measured,
        smear_ps: Some(v * t_hi / SPEED_OF_LIGHT_MPS * PS_PER_S),
        detect_fraction: Some(best.detected as f64 / best.trials.len() as f64),
        rms_error_ps: rms(hits.iter().filter_map(|t| t.error_ps)),
        rms_centroid_error_ps: rms(hits.iter().filter_map(|t| t.centroid_error_ps)),
        tbin_per_n_ps,
    })
}

/// A slope through the origin, `y = k x`, with its standard error, each point weighing the
/// same in relative terms.
///
/// The points' errors are relative (a smear or an RMS error scales with its own size), so the
/// weighted least-squares slope with weights `1 / (k x)^2` is the mean of `y / x`, and its
/// standard error is their standard deviation over `sqrt(n)`. An unweighted fit would let the
/// point of largest `x` decide the slope (issue 17: the fitted line of `nmin_precision.png`
/// went through the fastest point and missed the rest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OriginFit {
    /// The slope k.
    pub slope: f64,
    /// Its standard error, from the scatter of `y / x` (0 with a single point).
    pub sigma: f64,
    /// Points fitted.
    pub points: usize,
}

/// Fits `y = k x` with equal relative weights (see [`OriginFit`]); `None` without a point of
/// positive x.
pub fn fit_through_origin(points: &[(f64, f64)]) -> Option<OriginFit> {
    let ratios: Vec<f64> = points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite() && *x > 0.0)
        .map(|(x, y)| y / x)
        .collect();
    if ratios.is_empty() {
        return None;
    }
    let n = ratios.len() as f64;
    let slope = ratios.iter().sum::<f64>() / n;
    let sigma = if ratios.len() > 1 {
        let var = ratios.iter().map(|r| (r - slope).powi(2)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    } else {
        0.0
    };
    Some(OriginFit {
        slope,
        sigma,
        points: ratios.len(),
    })
}

/// A mean with its spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanFit {
    /// The mean.
    pub mean: f64,
    /// Standard deviation of the values.
    pub sd: f64,
    /// Standard error of the mean.
    pub sigma: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Values.
    pub points: usize,
}

fn mean_fit(values: &[f64]) -> Option<MeanFit> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let sd = if values.len() > 1 {
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    Some(MeanFit {
        mean,
        sd,
        sigma: sd / n.sqrt(),
        min: values.iter().copied().fold(f64::INFINITY, f64::min),
        max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        points: values.len(),
    })
}

/// How far below t_bin the compensated estimate goes, at one moving grid point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompensationRatio {
    /// Link efficiency eta.
    pub eta: f64,
    /// Radial velocity, m/s.
    pub v_rad_mps: f64,
    /// The compensated RMS delta error, ps.
    pub error_ps: f64,
    /// t_bin of (paper2) with the measured N_min (the smear fit), ps.
    pub tbin_measured_ps: f64,
    /// t_bin of (paper2) with the paper's N_min = 10, ps.
    pub tbin_paper_ps: f64,
    /// The uncompensated centroid's RMS error at the same point, ps, if it detected.
    pub uncompensated_error_ps: Option<f64>,
}

/// The fitted N_min and the compensation figures.
#[derive(Debug, Clone, PartialEq)]
pub struct NminSummary {
    /// `R eta T_acq` over every detected point without compensation.
    pub n_count: Option<MeanFit>,
    /// Least squares of the smear `v T_acq / c` against `v / (c R eta)` (moving points,
    /// compensation off): the N_min of (paper2) when the smear is the resolution.
    pub n_smear_fit: Option<OriginFit>,
    /// Least squares of the reached precision (uncompensated centroid's RMS error) against
    /// `v / (c R eta)` (moving points, compensation off).
    pub n_precision_fit: Option<OriginFit>,
    /// `R eta T_acq` over every detected point with the range-rate prior.
    pub n_count_compensated: Option<MeanFit>,
    /// Compensated error against t_bin, per moving point.
    pub ratios: Vec<CompensationRatio>,
}

/// The paper's N_min (model.md section 1).
pub const PAPER_N_MIN: f64 = 10.0;

/// Everything [`run_nmin`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct NminReport {
    /// The parameters.
    pub params: NminParams,
    /// The fixed coarse bin, ps.
    pub coarse_bin_ps: f64,
    /// The longest span tried (the fixed-bin span), s.
    pub max_span_s: f64,
    /// One result per (eta, v_rad, mode), eta-major, then v_rad, then mode (off, prior).
    pub points: Vec<PointResult>,
    /// The fits.
    pub summary: NminSummary,
}

/// Summarises the points (see [`NminSummary`]).
pub fn summarise(points: &[PointResult]) -> NminSummary {
    let off = |p: &&PointResult| p.compensation == Compensation::Off;
    let on = |p: &&PointResult| p.compensation == Compensation::RangeRatePrior;
    let counts: Vec<f64> = points
        .iter()
        .filter(off)
        .filter_map(|p| p.n_expected)
        .collect();
    let counts_on: Vec<f64> = points
        .iter()
        .filter(on)
        .filter_map(|p| p.n_expected)
        .collect();
    let moving_off: Vec<&PointResult> = points
        .iter()
        .filter(off)
        .filter(|p| p.v_rad_mps > 0.0)
        .collect();
    let smear: Vec<(f64, f64)> = moving_off
        .iter()
        .filter_map(|p| p.smear_ps.map(|s| (p.tbin_per_n_ps, s)))
        .collect();
    let precision: Vec<(f64, f64)> = moving_off
        .iter()
        .filter_map(|p| p.precision_ps().map(|s| (p.tbin_per_n_ps, s)))
        .collect();
    let n_smear_fit = fit_through_origin(&smear);
    let n_eff = n_smear_fit.map_or(PAPER_N_MIN, |f| f.slope);
    let ratios = points
        .iter()
        .filter(on)
        .filter(|p| p.v_rad_mps > 0.0)
        .filter_map(|p| {
            let error_ps = p.precision_ps()?;
            let uncompensated_error_ps = points
                .iter()
                .find(|q| {
                    q.compensation == Compensation::Off
                        && q.eta == p.eta
                        && q.v_rad_mps == p.v_rad_mps
                })
                .and_then(|q| q.precision_ps());
            Some(CompensationRatio {
                eta: p.eta,
                v_rad_mps: p.v_rad_mps,
                error_ps,
                tbin_measured_ps: n_eff * p.tbin_per_n_ps,
                tbin_paper_ps: PAPER_N_MIN * p.tbin_per_n_ps,
                uncompensated_error_ps,
            })
        })
        .collect();
    NminSummary {
        n_count: mean_fit(&counts),
        n_smear_fit,
        n_precision_fit: fit_through_origin(&precision),
        n_count_compensated: mean_fit(&counts_on),
        ratios,
    }
}

/// Sweeps the grid in both compensation modes (grid points in parallel) and fits N_min.
/// `progress` gets one unit per finished (eta, v_rad, mode).
pub fn run_nmin(p: &NminParams, progress: &dyn Progress) -> Result<NminReport, ExperimentError> {
    p.validate()?;
    let mut tasks = Vec::new();
    for i in 0..p.etas.len() {
        for j in 0..p.v_rad_mps.len() {
            for mode in [Compensation::Off, Compensation::RangeRatePrior] {
                tasks.push((i, j, mode));
            }
        }
    }
    let points = tasks
        .par_iter()
        .map(|&(i, j, mode)| {
            let r = find_point(p, (i, j), mode);
            progress.add(1);
            r
        })
        .collect::<Result<Vec<_>, _>>()?;
    let summary = summarise(&points);
    Ok(NminReport {
        params: p.clone(),
        coarse_bin_ps: p.coarse_bin_ps(),
        max_span_s: p.max_span_s(),
        points,
        summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cheap settings: a 2^16 FFT, a few seeds, one bisection step.
    fn cheap() -> NminParams {
        NminParams {
            seeds: 5,
            detect_probability: 0.8,
            fft_log2: 16,
            offset_range_ps: 3.2e8,
            bisection_steps: 2,
            scan_floor: 1.0 / 256.0,
            ..NminParams::default()
        }
    }

    #[test]
    fn coarse_bin_and_fixed_span_follow_the_correlator_rule() {
        let p = NminParams::default();
        // 2 x 300 us over 2^20 bins is 572 ps: the next power of two is 1024 ps.
        assert_eq!(p.coarse_bin_ps(), 1024.0);
        // 2 x 2^20 x 1024 ps - 600 us - 2 bins.
        let expect = (2.0 * 1048576.0 * 1024.0 - 6e8 - 2048.0) / 1e12;
        assert!((p.max_span_s() - expect).abs() < 1e-12);
    }

    #[test]
    fn channel_transmission_gives_the_requested_eta() {
        let p = NminParams::default();
        let cfg = p.link_config(1e-2, 0.0, 1);
        match cfg.channel {
            Channel::Constant { t_ab, t_ba } => {
                let eta = cfg.a.local.kappa * t_ab * cfg.b.remote.kappa;
                assert!((eta - 1e-2).abs() < 1e-15);
                assert_eq!(t_ab, t_ba);
            }
            Channel::Sky(_) => panic!("expected a constant channel"),
        }
    }

    #[test]
    fn origin_fit_recovers_a_known_slope() {
        let pts = [(1.0, 10.0), (2.0, 20.0), (4.0, 40.0)];
        let f = fit_through_origin(&pts).unwrap();
        assert!((f.slope - 10.0).abs() < 1e-12);
        assert!(f.sigma < 1e-12);
        assert!(fit_through_origin(&[(0.0, 1.0)]).is_none());
        // Equal relative weights: a point 100 times further out does not decide the slope.
        // Ratios 9, 11 and 13 give 11 +- 2/sqrt(3); the unweighted fit would give 13.0.
        let f = fit_through_origin(&[(1.0, 9.0), (1.0, 11.0), (100.0, 1300.0)]).unwrap();
        assert!((f.slope - 11.0).abs() < 1e-12, "{f:?}");
        assert!((f.sigma - 2.0 / 3f64.sqrt()).abs() < 1e-12, "{f:?}");
    }

    /// At fixed v = 0, the acquisition time falls with eta at least as fast as 1/eta (the
    /// coincidences needed do not grow with eta: background per bin is fixed, signal grows),
    /// and not faster than 1/eta^2 (the background-limited extreme), within a factor 1.5 for
    /// the scan's resolution and the seeds.
    #[test]
    fn t_acq_scales_between_inverse_eta_and_inverse_eta_squared() {
        let p = NminParams {
            etas: vec![1e-2, 1e-1],
            v_rad_mps: vec![0.0],
            ..cheap()
        };
        let lo = find_point(&p, (0, 0), Compensation::Off).unwrap();
        let hi = find_point(&p, (1, 0), Compensation::Off).unwrap();
        let ratio = lo.t_acq_s.unwrap() / hi.t_acq_s.unwrap();
        assert!(ratio > 10.0 / 1.5 && ratio < 100.0 * 1.5, "ratio {ratio}");
    }

    /// At 10 km/s and eta = 1e-2 the smear over the acquisition (about 9 ns) stays inside the
    /// cheap settings' 16 ns coarse bin, so both modes detect; the range-rate prior does not
    /// detect later, and its delta error (at the jitter floor) is far below the uncompensated
    /// centroid's, which carries the smear.
    #[test]
    fn compensation_beats_no_compensation_at_high_velocity() {
        let p = NminParams {
            etas: vec![1e-2],
            v_rad_mps: vec![1e4],
            ..cheap()
        };
        let off = find_point(&p, (0, 0), Compensation::Off).unwrap();
        let on = find_point(&p, (0, 0), Compensation::RangeRatePrior).unwrap();
        let (t_off, t_on) = (off.t_acq_s.unwrap(), on.t_acq_s.unwrap());
        assert!(t_on <= 1.1 * t_off, "{off:?} {on:?}");
        let (e_off, e_on) = (off.precision_ps().unwrap(), on.precision_ps().unwrap());
        assert!(
            5.0 * e_on < e_off,
            "compensated {e_on} ps, uncompensated {e_off} ps"
        );
    }

    #[test]
    fn out_of_range_eta_is_rejected_by_name() {
        let p = NminParams {
            etas: vec![0.5],
            ..NminParams::default()
        };
        let err = p.validate().unwrap_err().to_string();
        assert!(err.contains("etas"), "{err}");
    }
}
