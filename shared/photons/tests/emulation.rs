//! The emulator checked from outside: batch-cut independence, detection statistics against the
//! model's eta, dead time, jitter, and per-photon light times against the independent truth.

use skyclock_photons::{
    truth_at, Batch, Channel, ClockModel, Detector, Emulator, LinkConfig, Motion, Party, Side,
};
use skyclock_sky::scenario::LightTime;
use skyclock_sky::{Link, SatId, Scenario, Station};

const S: u64 = 1_000_000_000_000;

fn quiet_detector(kappa: f64) -> Detector {
    Detector {
        kappa,
        jitter_ps: 0.0,
        dark_hz: 0.0,
        background_hz: 0.0,
        dead_time_ps: 0.0,
        delay_ps: 0.0,
    }
}

fn lab(rate_hz: f64, t_ab: f64, t_ba: f64, det: Detector) -> LinkConfig {
    let party = |x: f64, clock: ClockModel, seed: u64| Party {
        source_rate_hz: rate_hz,
        local: det,
        remote: det,
        resolution_ps: 1,
        clock,
        node_seed: seed,
        motion: Motion::Fixed {
            pos_eci_m: [x, 0.0, 0.0],
        },
    };
    LinkConfig {
        a: party(
            0.0,
            ClockModel {
                offset_ps: 2e9,
                ..ClockModel::default()
            },
            1,
        ),
        b: party(
            30_000.0,
            ClockModel {
                offset_ps: 2e9 + 123_456.0,
                ..ClockModel::default()
            },
            2,
        ),
        channel: Channel::Constant { t_ab, t_ba },
        light_time: LightTime::Exact,
        link_seed: 7,
        jitter_truncation_sigma: 5.0,
        slot_ps: 100_000_000,
        max_light_time_rate: 1e-4,
        dead_time_lookback: 64.0,
    }
}

fn run(cfg: &LinkConfig, side: Side, start: u64, end: u64, cuts: u64) -> Batch {
    let mut e = Emulator::new(cfg.clone(), side).unwrap();
    let mut all = Batch::default();
    let mut b = Batch::default();
    for i in 0..cuts {
        let (s, t) = (
            start + (end - start) * i / cuts,
            start + (end - start) * (i + 1) / cuts,
        );
        e.batch_into(s, t, &mut b).unwrap();
        all.local_ps.extend_from_slice(&b.local_ps);
        all.remote_ps.extend_from_slice(&b.remote_ps);
    }
    all
}

/// Pairs (i, j) of sorted `x` and `y` with `y[j] - x[i]` within `tol` of `offset`.
fn matches(x: &[u64], y: &[u64], offset: f64, tol: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut j0 = 0;
    for &a in x {
        let lo = a as f64 + offset - tol;
        while j0 < y.len() && (y[j0] as f64) < lo {
            j0 += 1;
        }
        let mut j = j0;
        while j < y.len() && (y[j] as f64) <= a as f64 + offset + tol {
            out.push(y[j] as f64 - a as f64);
            j += 1;
        }
    }
    out
}

/// Asserts equality of two batches' tags, naming the first difference.
#[track_caller]
fn same(x: &Batch, y: &Batch, what: &str) {
    for (name, a, b) in [
        ("local", &x.local_ps, &y.local_ps),
        ("remote", &x.remote_ps, &y.remote_ps),
    ] {
        if let Some(i) = (0..a.len().min(b.len())).find(|&i| a[i] != b[i]) {
            panic!("{what}: {name} tag {i} differs: {} vs {}", a[i], b[i]);
        }
        assert_eq!(a.len(), b.len(), "{what}: {name} counts");
    }
}

/// Issue 3: one second as 1 batch, as 1000 batches, and as two halves from separate
/// instances, bit for bit, with every noise source and a moving sky link on.
#[test]
fn output_does_not_depend_on_batch_cuts_or_restarts() {
    let s = Scenario::builtin("realistic").unwrap();
    let link = Link::Ground {
        station: Station::parse("New York", &s).unwrap(),
        sat: SatId { orbit: 0, index: 3 },
    };
    let mut cfg = LinkConfig::from_sky(&s, &link, 99);
    cfg.a.source_rate_hz = 2e6;
    cfg.b.source_rate_hz = 2e6;
    cfg.b.clock = ClockModel {
        offset_ps: 5e8,
        freq_offset: 1e-8,
        white_phase_rms_ps: 3.0,
        random_walk_ps_per_sqrt_s: 2.0,
        ..ClockModel::default()
    };
    // A moment when New York sees 0:3.
    let c = skyclock_sky::Constellation::new(&s);
    let t = (0..86_400)
        .map(|t| t as f64)
        .find(|&t| {
            let st = skyclock_sky::link_state(&s, &c, &link, t);
            st.visible && st.transmission_ab > 0.01
        })
        .unwrap();
    let start = (t * 1e12) as u64;
    for side in [Side::A, Side::B] {
        let one = run(&cfg, side, start, start + S, 1);
        let many = run(&cfg, side, start, start + S, 1000);
        let mut halves = run(&cfg, side, start, start + S / 2, 1);
        let second = run(&cfg, side, start + S / 2, start + S, 1);
        halves.local_ps.extend_from_slice(&second.local_ps);
        halves.remote_ps.extend_from_slice(&second.remote_ps);
        assert!(one.local_ps.len() > 100_000 && one.remote_ps.len() > 10_000);
        same(&one, &many, &format!("{side:?}: 1 vs 1000 batches"));
        same(&one, &halves, &format!("{side:?}: two halves"));
        assert!(one.local_ps.windows(2).all(|w| w[0] <= w[1]));
    }
}

/// A remote photon is detected with T x kappa_remote; a coincidence has probability
/// eta = kappa_local * T * kappa_remote, the sky model's eta (model.md section 3).
#[test]
fn coincidence_probability_is_eta() {
    let rate = 1e6;
    let cfg = lab(rate, 0.2, 0.05, quiet_detector(0.5));
    let a = run(&cfg, Side::A, 3 * S, 4 * S, 1);
    let b = run(&cfg, Side::B, 3 * S, 4 * S, 1);
    let truth = truth_at(&cfg, 3 * S + S / 2);
    let n = |x: f64| x; // counts over 1 s equal rates in 1/s
                        // Local rates: R kappa.
    let local = a.local_ps.len() as f64;
    assert!(
        (n(local) - rate * 0.5).abs() < 4.0 * (rate * 0.5f64).sqrt(),
        "{local}"
    );
    // Coincidences A -> B: R kappa T_AB kappa.
    let ab = matches(&a.local_ps, &b.remote_ps, truth.t_ab_ps, 0.6).len() as f64;
    let eta_ab = 0.5 * 0.2 * 0.5;
    assert!(
        (ab - rate * eta_ab).abs() < 4.0 * (rate * eta_ab).sqrt(),
        "{ab}"
    );
    let ba = matches(&b.local_ps, &a.remote_ps, truth.t_ba_ps, 0.6).len() as f64;
    let eta_ba = 0.5 * 0.05 * 0.5;
    assert!(
        (ba - rate * eta_ba).abs() < 4.0 * (rate * eta_ba).sqrt(),
        "{ba}"
    );
    // Remote singles: R T kappa in all (coincident and not).
    let remote = b.remote_ps.len() as f64;
    assert!(
        (remote - rate * 0.1).abs() < 4.0 * (rate * 0.1f64).sqrt(),
        "{remote}"
    );
}

/// The peak sits at the truth's T_AB and T_BA, and its width is the detectors' jitter in
/// quadrature.
#[test]
fn peaks_sit_at_the_truth_with_jitter_in_quadrature() {
    let mut cfg = lab(2e6, 0.2, 0.2, quiet_detector(0.5));
    cfg.a.local.jitter_ps = 30.0;
    cfg.b.remote.jitter_ps = 40.0;
    let a = run(&cfg, Side::A, 3 * S, 4 * S, 1);
    let b = run(&cfg, Side::B, 3 * S, 4 * S, 1);
    let truth = truth_at(&cfg, 3 * S + S / 2);
    let d = matches(&a.local_ps, &b.remote_ps, truth.t_ab_ps, 400.0);
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let rms = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
    assert!(
        (mean - truth.t_ab_ps).abs() < 1.0,
        "{mean} vs {}",
        truth.t_ab_ps
    );
    assert!((rms - 50.0).abs() < 1.5, "{rms}");
    // Static, reciprocal path: delta = (T_AB - T_BA) / 2 exactly.
    assert!(((truth.t_ab_ps - truth.t_ba_ps) / 2.0 - truth.delta_ps).abs() < 1e-3);
    assert!((truth.delta_ps - 123_456.0).abs() < 1e-6);
}

/// Non-paralysable dead time: no two tags closer than it, and the rate is lambda/(1+lambda tau).
#[test]
fn dead_time_thins_like_a_non_paralysable_detector() {
    let mut det = quiet_detector(1.0);
    det.dark_hz = 5e6;
    det.dead_time_ps = 100_000.0;
    let mut cfg = lab(1.0, 0.0, 0.0, det);
    cfg.a.source_rate_hz = 0.0;
    cfg.b.source_rate_hz = 0.0;
    let a = run(&cfg, Side::A, 3 * S, 4 * S, 7);
    let min_gap = a.local_ps.windows(2).map(|w| w[1] - w[0]).min().unwrap();
    assert!(min_gap >= 100_000, "{min_gap}");
    let expected = 5e6 / (1.0 + 5e6 * 1e-7);
    let got = a.local_ps.len() as f64;
    assert!(
        (got - expected).abs() < 5.0 * expected.sqrt(),
        "{got} vs {expected}"
    );
}

/// Per-photon light times on a moving link: for every tag of B's remote detector, the truth's
/// T_AB at that tag's own B time (computed independently from the trajectories and clocks) points
/// at A's local tag of the same pair, to the 1 ps tag resolution, in both light-time profiles.
/// The number of pairs found so is the model's coincidence rate R kappa T kappa.
#[test]
fn moving_link_coincidences_follow_the_light_time() {
    for profile in ["single-orbit", "realistic"] {
        let s = Scenario::builtin(profile).unwrap();
        let link = Link::Ground {
            station: Station::parse("New York", &s).unwrap(),
            sat: SatId { orbit: 0, index: 3 },
        };
        let mut cfg = LinkConfig::from_sky(&s, &link, 5);
        for p in [&mut cfg.a, &mut cfg.b] {
            p.local = quiet_detector(0.5);
            p.remote = quiet_detector(0.5);
            p.source_rate_hz = 1e7;
        }
        cfg.b.clock.offset_ps = 1e9;
        cfg.b.clock.freq_offset = 2e-9;
        let c = skyclock_sky::Constellation::new(&s);
        let (t, state) = (0..86_400)
            .map(|t| (t as f64, skyclock_sky::link_state(&s, &c, &link, t as f64)))
            .find(|(_, st)| {
                st.visible && st.transmission_ab > 0.005 && st.range_rate_mps.abs() > 3000.0
            })
            .unwrap();
        let start = (t * 1e12) as u64;
        let span = S / 50;
        let a = run(&cfg, Side::A, start - S / 100, start + span, 1);
        let b = run(&cfg, Side::B, start, start + span, 1);
        let mut found = 0usize;
        for &tb in &b.remote_ps {
            let expected_a = tb as f64 - truth_at(&cfg, tb).t_ab_ps;
            let i = a
                .local_ps
                .partition_point(|&x| (x as f64) < expected_a - 1.5);
            if a.local_ps
                .get(i)
                .is_some_and(|&x| (x as f64) <= expected_a + 1.5)
            {
                found += 1;
            }
        }
        let expected = 1e7 * 0.5 * state.transmission_ab * 0.5 * 0.02;
        assert!(
            (found as f64 - expected).abs() < 5.0 * expected.sqrt(),
            "{profile}: {found} pairs vs {expected}"
        );
        let mid = truth_at(&cfg, start);
        if profile == "realistic" {
            assert!(
                mid.nonreciprocity_ps.abs() > 1.0,
                "{}",
                mid.nonreciprocity_ps
            );
        } else {
            assert_eq!(mid.nonreciprocity_ps, 0.0);
        }
    }
}

#[test]
fn negative_tags_and_bad_parameters_are_rejected() {
    let mut cfg = lab(1e6, 0.1, 0.1, quiet_detector(0.5));
    cfg.a.clock.offset_ps = -5e12;
    let e = Emulator::new(cfg.clone(), Side::A).unwrap();
    let err = e.check_start(1.0).unwrap_err();
    assert!(err.to_string().contains("negative"), "{err}");
    assert!(e.check_start(6.0).is_ok());
    cfg.a.local.kappa = 1.5;
    let err = Emulator::new(cfg, Side::A).unwrap_err();
    assert!(err.to_string().contains("a.local.kappa"), "{err}");
    let cfg = lab(1e6, 0.1, 0.1, quiet_detector(0.5));
    let mut e = Emulator::new(cfg, Side::B).unwrap();
    assert!(e.batch_into(10, 10, &mut Batch::default()).is_err());
}
