//! Checks that the physics is right (issue 3): the emulator makes the photons, the correlator
//! sees only timestamps, and the emulator's truth judges the estimates from outside.

use skyclock_correlate::{CorrelatorParams, Status};
use skyclock_experiments::{
    run_link, run_track, Ephemeris, LinkExperiment, LinkOutcome, TrackExperiment, TrackPoint,
};
use skyclock_photons::{Channel, ClockModel, Detector, LinkConfig, Motion, Party};
use skyclock_sky::scenario::LightTime;
use skyclock_sky::{link_state, Constellation, Link, SatId, Scenario, Station};

fn detector(kappa: f64, jitter_ps: f64, noise_hz: f64) -> Detector {
    Detector {
        kappa,
        jitter_ps,
        dark_hz: noise_hz,
        background_hz: 0.0,
        dead_time_ps: 50_000.0,
        delay_ps: 0.0,
    }
}

/// A static lab link, 30 km, B's clock offset by `delta_ps` with frequency offset `y`.
fn lab(
    seed: u64,
    rate_hz: f64,
    transmission: f64,
    sigma_a: f64,
    sigma_b: f64,
    delta_ps: f64,
    y: f64,
) -> LinkConfig {
    let party = |x: f64, sigma: f64, clock: ClockModel, node: u64| Party {
        source_rate_hz: rate_hz,
        local: detector(0.5, sigma, 500.0),
        remote: detector(0.5, sigma, 2000.0),
        resolution_ps: 1,
        clock,
        node_seed: node,
        motion: Motion::Fixed {
            pos_eci_m: [x, 0.0, 0.0],
        },
    };
    LinkConfig {
        a: party(
            0.0,
            sigma_a,
            ClockModel {
                offset_ps: 1e9,
                ..ClockModel::default()
            },
            1,
        ),
        b: party(
            30_000.0,
            sigma_b,
            ClockModel {
                offset_ps: 1e9 + delta_ps,
                freq_offset: y,
                ..ClockModel::default()
            },
            2,
        ),
        channel: Channel::Constant {
            t_ab: transmission,
            t_ba: transmission,
        },
        light_time: LightTime::Exact,
        link_seed: seed,
        jitter_truncation_sigma: 5.0,
        slot_ps: 100_000_000,
        max_light_time_rate: 1e-4,
        dead_time_lookback: 64.0,
    }
}

fn locked(points: &[TrackPoint]) -> Vec<&TrackPoint> {
    points
        .iter()
        .filter(|p| p.estimate.status == Status::Locked)
        .collect()
}

/// Share of locked estimates within k sigma of the truth.
fn within(points: &[&TrackPoint], k: f64) -> f64 {
    let n = points
        .iter()
        .filter(|p| p.error_ps().unwrap().abs() <= k * p.estimate.solution.unwrap().sigma_ps)
        .count();
    n as f64 / points.len() as f64
}

/// Static link with per-detector jitter sigma_A, sigma_B and N coincidences per direction:
/// over many seeds, the RMS error of delta is within a factor 1.5 of
/// sqrt(sigma_A^2 + sigma_B^2) / sqrt(2 N) (model.md section 1, "Floor").
#[test]
fn static_link_error_follows_the_jitter_floor() {
    let (sigma_a, sigma_b) = (120.0, 200.0);
    let mut sq = 0.0;
    let mut n_sum = 0.0;
    let mut count = 0usize;
    for seed in 0..6 {
        let exp = TrackExperiment {
            config: lab(seed, 1e6, 0.02, sigma_a, sigma_b, 3.3e6, 0.0),
            start_s: 2.0,
            duration_s: 2.0,
            batch_s: 0.05,
            params: CorrelatorParams {
                interval_ps: 100_000_000_000,
                ..CorrelatorParams::default()
            },
            ephemeris: None,
        };
        for p in locked(&run_track(&exp).unwrap()) {
            let e = p.error_ps().unwrap();
            sq += e * e;
            n_sum += p.estimate.coincidences as f64;
            count += 1;
        }
    }
    assert!(count >= 60, "{count} locked estimates");
    let rms = (sq / count as f64).sqrt();
    // N per direction per interval: R kappa T kappa over 0.1 s = 1e6 * 0.25 * 0.02 * 0.1 = 500.
    let n = n_sum / count as f64;
    let floor = (sigma_a * sigma_a + sigma_b * sigma_b).sqrt() / (2.0 * n).sqrt();
    assert!(
        rms >= floor / 1.5 && rms <= floor * 1.5,
        "rms {rms} ps vs floor {floor} ps (N = {n})"
    );
}

/// Frequency offset 1e-8: delta is tracked over 10 s with at least 99% of the estimates within
/// 3 sigma, none beyond 5 sigma, and freq_offset within 1e-11.
#[test]
fn frequency_offset_is_tracked() {
    let y = 1e-8;
    let exp = TrackExperiment {
        config: lab(11, 1e6, 0.05, 100.0, 100.0, -7.7e7, y),
        start_s: 2.0,
        duration_s: 10.0,
        batch_s: 0.05,
        params: CorrelatorParams::default(),
        ephemeris: None,
    };
    let points = run_track(&exp).unwrap();
    let l = locked(&points);
    assert!(
        l.len() as f64 >= 0.8 * points.len() as f64,
        "{} of {} locked",
        l.len(),
        points.len()
    );
    assert!(within(&l, 3.0) >= 0.99, "{}", within(&l, 3.0));
    assert_eq!(within(&l, 5.0), 1.0);
    for p in &l {
        let f = p.estimate.solution.unwrap().freq_offset;
        assert!((f - y).abs() <= 1e-11, "freq_offset {f}");
    }
}

/// A pass: New York to satellite 0:3 around its closest approach, correlated with the
/// geometry's predicted range rate (and non-reciprocity in the realistic profile).
fn pass(
    profile: &str,
    correction: bool,
    seconds: f64,
) -> (Vec<TrackPoint>, Scenario, Link, LinkConfig) {
    let s = Scenario::builtin(profile).unwrap();
    let link = Link::Ground {
        station: Station::parse("New York", &s).unwrap(),
        sat: SatId { orbit: 0, index: 3 },
    };
    let c = Constellation::new(&s);
    // The second of closest approach of the day's first pass.
    let t = (0..86_400)
        .map(|t| (t as f64, link_state(&s, &c, &link, t as f64)))
        .filter(|(_, st)| st.visible)
        .take(900)
        .min_by(|x, y| x.1.range_m.total_cmp(&y.1.range_m))
        .map(|(t, _)| t)
        .unwrap();
    let mut cfg = LinkConfig::from_sky(&s, &link, 3);
    for p in [&mut cfg.a, &mut cfg.b] {
        p.source_rate_hz = 2e6;
    }
    cfg.b.clock.offset_ps = 4.2e6;
    cfg.b.clock.freq_offset = 3e-10;
    let exp = TrackExperiment {
        config: cfg.clone(),
        start_s: t - seconds / 2.0,
        duration_s: seconds,
        batch_s: 0.05,
        params: CorrelatorParams {
            use_aux: true,
            ..CorrelatorParams::default()
        },
        ephemeris: Some(Ephemeris {
            scenario: s.clone(),
            link: link.clone(),
            step_s: 0.05,
            nonreciprocity: correction,
        }),
    };
    (run_track(&exp).unwrap(), s, link, cfg)
}

/// Moving link, both profiles: at least 99% of the estimates within 3 sigma, none beyond 5;
/// and the error within max(t_bin, floor), with t_bin the sky model's prediction at that moment
/// and the floor from the emulator's actual jitter.
#[test]
fn moving_link_estimates_hold_in_both_profiles() {
    for profile in ["single-orbit", "realistic"] {
        // Each profile's own switch: off for the paper's reciprocal light times, on for exact.
        let correction = Scenario::builtin(profile)
            .unwrap()
            .link
            .nonreciprocity_correction;
        // 60 s (about 570 estimates): the 99 % bar then allows 5 beyond 3 sigma, where 1.5 are
        // expected for honest Gaussian errors; over 20 s (191 estimates, 1 allowed) the bar
        // failed for about a fifth of random seeds with correct sigmas.
        let (points, s, link, cfg) = pass(profile, correction, 60.0);
        let l = locked(&points);
        let z: Vec<f64> = l
            .iter()
            .map(|p| p.error_ps().unwrap() / p.estimate.solution.unwrap().sigma_ps)
            .collect();
        let z_rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
        // The reported sigma is honest: errors scatter as N(0, sigma).
        assert!(
            (0.7..1.3).contains(&z_rms),
            "{profile}: RMS of error/sigma {z_rms}"
        );
        assert!(
            l.len() as f64 >= 0.8 * points.len() as f64,
            "{profile}: {} of {} locked",
            l.len(),
            points.len()
        );
        assert!(
            within(&l, 3.0) >= 0.99,
            "{profile}: {} (z rms {z_rms})",
            within(&l, 3.0)
        );
        assert_eq!(within(&l, 5.0), 1.0, "{profile}");
        let c = Constellation::new(&s);
        // model.md section 1: the floor with N = N_min, from the emulator's actual jitter and
        // tagger resolution (a uniform quantisation error of res / sqrt(12) per tag).
        let q = |p: &Party, local: bool| {
            let d = if local { p.local } else { p.remote };
            d.jitter_ps.hypot(p.resolution_ps as f64 / 12f64.sqrt())
        };
        let sigma_a = q(&cfg.a, true).hypot(q(&cfg.a, false)) / 2f64.sqrt();
        let sigma_b = q(&cfg.b, true).hypot(q(&cfg.b, false)) / 2f64.sqrt();
        let floor = sigma_a.hypot(sigma_b) / (2.0 * s.link.n_min).sqrt();
        for p in &l {
            let st = link_state(&s, &c, &link, p.truth.true_time_s);
            let bound = (st.t_bin_s * 1e12).max(floor);
            let e = p.error_ps().unwrap().abs();
            assert!(
                e <= bound,
                "{profile}: error {e} ps > max(t_bin, floor) = {bound} ps"
            );
        }
    }
}

/// Realistic profile: without the non-reciprocity correction the estimates carry its bias
/// (about a nanosecond on this pass), which the correction removes.
#[test]
fn nonreciprocity_correction_removes_its_bias() {
    let (off, _, _, _) = pass("realistic", false, 2.0);
    let (on, _, _, _) = pass("realistic", true, 2.0);
    let mean = |p: &[TrackPoint]| {
        let l = locked(p);
        l.iter().map(|p| p.error_ps().unwrap()).sum::<f64>() / l.len() as f64
    };
    let bias = off.iter().map(|p| p.truth.nonreciprocity_ps).sum::<f64>() / off.len() as f64;
    let (m_off, m_on) = (mean(&off), mean(&on));
    assert!(
        bias.abs() > 100.0,
        "non-reciprocity on this pass: {bias} ps"
    );
    assert!(
        (m_off - bias).abs() < 0.2 * bias.abs(),
        "uncorrected error {m_off} vs bias {bias}"
    );
    assert!(m_on.abs() < 0.1 * bias.abs(), "corrected error {m_on}");
}

/// Where the model says sync is impossible, the correlator fails with a reason: a satellite
/// below the horizon, and a link whose eta is far too low.
#[test]
fn impossible_links_fail_with_a_reason() {
    let s = Scenario::builtin("single-orbit").unwrap();
    let link = Link::Ground {
        station: Station::parse("New York", &s).unwrap(),
        sat: SatId { orbit: 0, index: 3 },
    };
    let c = Constellation::new(&s);
    let hidden = (1..86_400)
        .map(|t| t as f64)
        .find(|&t| !link_state(&s, &c, &link, t).visible)
        .unwrap();
    let r = run_link(&LinkExperiment::new(
        &s,
        link.clone(),
        hidden.max(1.0),
        0.005,
        1,
    ))
    .unwrap();
    assert!(!r.predicted.visible);
    assert!(
        matches!(r.outcome, LinkOutcome::Failed { .. }),
        "{:?}",
        r.outcome
    );
    // Visible, but the uplink is crushed: eta 1e-6 of nominal.
    let visible = (1..86_400)
        .map(|t| t as f64)
        .find(|&t| link_state(&s, &c, &link, t).transmission_ab > 0.01)
        .unwrap();
    let mut exp = LinkExperiment::new(&s, link, visible, 0.005, 1);
    exp.config.a.remote.kappa = 1e-6;
    exp.config.b.remote.kappa = 1e-6;
    let r = run_link(&exp).unwrap();
    match r.outcome {
        LinkOutcome::Failed { reason, .. } => assert!(!reason.code().is_empty()),
        other => panic!("expected a failure, got {other:?}"),
    }
}
