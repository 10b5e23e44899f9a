//! The acquisition estimate is calibrated (issue 16): over a reduced scan of the default link
//! workload, delta's `z = (estimate - truth) / sigma` has mean 0 and RMS 1, and so do the two
//! peaks' own `z` against the emulator's truth.
//!
//! The bounds are set so that the test fails for a reported sigma off by a factor 2 (RMS z
//! 2 or 0.5) or a bias of one sigma (mean z 1): with 40 trials per point the mean of z has a
//! standard error of 0.16 and the RMS one of 0.11, so an honest estimator passes by about 3
//! standard errors, and each fault fails by as much.

use skyclock_experiments::calibrate::{
    instant_at, run_calibration, CalibrationParams, CalibrationPoint, CalibrationReport, ZStats,
};
use skyclock_photons::LinkConfig;
use skyclock_sky::{Link, Progress, SatId, Scenario, Station};

struct Quiet;
impl Progress for Quiet {
    fn add(&self, _: u64) {}
}

const SEEDS: u32 = 40;
/// |mean z| per point: 3.1 standard errors of an honest mean over 40 trials, and as far below
/// a one-sigma bias.
const MAX_ABS_MEAN_Z: f64 = 0.5;
/// RMS z over all trials of a scan: 2.7 and 3.2 standard errors of an honest RMS over 40
/// trials (0.11), and far from a sigma off by 2 (RMS 2 or 0.5).
const RMS_Z: (f64, f64) = (0.7, 1.35);

fn point(scenario: &str, t_s: f64, span_s: f64) -> CalibrationPoint {
    let s = Scenario::builtin(scenario).unwrap();
    let link = Link::Ground {
        station: Station::parse("New York", &s).unwrap(),
        sat: SatId { orbit: 0, index: 3 },
    };
    CalibrationPoint {
        instant: instant_at(&s, &link, t_s),
        scenario: s,
        link,
        span_s,
    }
}

fn scan(
    points: Vec<CalibrationPoint>,
    configure: Option<fn(&mut LinkConfig)>,
) -> CalibrationReport {
    let mut p = CalibrationParams::new(points);
    p.seeds = SEEDS;
    p.configure = configure;
    run_calibration(&p, &Quiet).unwrap()
}

fn check(report: &CalibrationReport) {
    let show = |z: &ZStats| {
        format!(
            "n {} mean {:.2} rms {:.2} max {:.1}",
            z.n, z.mean, z.rms, z.max_abs
        )
    };
    for p in &report.points {
        let what = format!(
            "{} t {:.0} s ({:.0} m/s), {} ms: delta {}; T_AB {}; T_BA {}",
            p.point.scenario.name,
            p.point.instant.t_s,
            p.point.instant.range_rate_mps,
            p.point.span_s * 1e3,
            show(&p.z),
            show(&p.z_peaks[0]),
            show(&p.z_peaks[1])
        );
        eprintln!("{what}");
        // The weakest links may miss a lock now and then; the z statistics need 36 trials.
        assert!(
            p.z.n >= 36,
            "{} of {} locked: {what}",
            p.z.n,
            p.trials.len()
        );
        for z in [&p.z, &p.z_peaks[0], &p.z_peaks[1]] {
            assert!(z.mean.abs() < MAX_ABS_MEAN_Z, "{what}");
        }
    }
    let all = &report.overall;
    assert!(
        (RMS_Z.0..RMS_Z.1).contains(&all.rms),
        "overall {}",
        show(all)
    );
    // A unit normal puts 0.27 % beyond 3: 0.3 of 120. A sigma off by 2 puts 13 % beyond 1.5.
    let beyond = (all.beyond_3 * all.n as f64).round();
    assert!(
        beyond <= 2.0,
        "overall {} with {beyond} beyond 3 sigma",
        show(all)
    );
}

/// The instant (New York to 0:3 at 16 200 s, +5.4 km/s, 100 ms spans, where every
/// estimate sat near +3 sigma: one direction fitted a curvature and the other did not) and
/// the rise at -6.4 km/s (10 degrees, the weakest links, 30 ms), in the paper profile.
#[test]
fn acquisition_z_is_unit_normal_across_a_pass() {
    check(&scan(
        vec![
            point("single-orbit", 16_200.0, 0.1),
            point("single-orbit", 15_875.4, 0.03),
        ],
        None,
    ));
}

/// Dead time on A's local detector only: its peak (`T_AB`) carries the accidentals' step of
/// the dead time and `T_BA` does not, so the walk no longer cancels in delta. The scan before
/// the fix measured the walk of `T_AB` at the culmination as +8.5 to +10 ps on the
/// flat-background fit (docs/calibration/before), which would put delta about +4.5 ps, 1.3
/// sigma (sigma 3.5 ps over 100 ms), off here, and `T_AB` 1.2 of its own sigma. With the side bands counted per side, delta and both peaks
/// stay unbiased.
#[test]
fn dead_time_on_one_side_leaves_delta_alone() {
    fn one_sided(c: &mut LinkConfig) {
        c.b.local.dead_time_ps = 0.0;
    }
    check(&scan(
        vec![point("single-orbit", 16_081.3, 0.1)],
        Some(one_sided),
    ));
}
