//! Acquisition on the default link workload (R = 1e7 pairs/s, 350 ps jitter, 50 ns dead time,
//! daytime background): local detectors at ~4-5e6 tags/s against remote ones at ~1-4e5 /s, so
//! that the accidentals within one sigma of the uplink's peak are about 1% of its
//! coincidences. Spans of 1 s, as the live correlator uses, must lock with and without the
//! predicted range rate, and land within a few sigma of the emulator's truth.
//!
//! Until the fits knew their accidentals, every span above ~50 ms failed here as
//! `resolution_out_of_range` (the band of 4 raw RMS ran away on the accidentals), and the
//! passes' faster ends (5 km/s and more, weaker uplink) failed as `no_significant_peak`.

use skyclock_correlate::{acquire, AcquireOutcome, AcquireParams, LinkTags, Lock};
use skyclock_photons::{truth_at, Batch, Clock, Emulator, LinkConfig, Side, Truth};
use skyclock_sky::{link_state, Constellation, Link, SatId, Scenario, Station};

/// One emulated acquisition span of the default workload, as `run_link` makes it: New York
/// to satellite 0:3 in the realistic profile, B's clock 12.3 us ahead.
struct Span {
    cfg: LinkConfig,
    a: Batch,
    b: Batch,
    b0: u64,
    b1: u64,
    range_rate_mps: f64,
}

fn emulate(at_s: f64, span_s: f64, seed: u64, dead_time: bool) -> Span {
    let s = Scenario::builtin("realistic").unwrap();
    let link = Link::Ground {
        station: Station::parse("New York", &s).unwrap(),
        sat: SatId { orbit: 0, index: 3 },
    };
    let c = Constellation::new(&s);
    let range_rate_mps = link_state(&s, &c, &link, at_s).range_rate_mps;
    let mut cfg = LinkConfig::from_sky(&s, &link, seed);
    cfg.b.clock.offset_ps = 12_345_678.9;
    if !dead_time {
        for d in [
            &mut cfg.a.local,
            &mut cfg.a.remote,
            &mut cfg.b.local,
            &mut cfg.b.remote,
        ] {
            d.dead_time_ps = 0.0;
        }
    }
    let range = AcquireParams::default().offset_range_ps;
    let t0 = at_s * 1e12;
    let b0 = (t0 + Clock::new(cfg.b.clock, cfg.b.node_seed).correction_ps(t0)) as u64;
    let b1 = b0 + (span_s * 1e12) as u64;
    let a0 = (t0 + Clock::new(cfg.a.clock, cfg.a.node_seed).correction_ps(t0)) as u64;
    let pad = range as u64 + b0.abs_diff(a0);
    let (mut a, mut b) = (Batch::default(), Batch::default());
    Emulator::new(cfg.clone(), Side::A)
        .unwrap()
        .batch_into(a0 - pad, a0 + (b1 - b0) + pad, &mut a)
        .unwrap();
    Emulator::new(cfg.clone(), Side::B)
        .unwrap()
        .batch_into(b0, b1, &mut b)
        .unwrap();
    Span {
        cfg,
        a,
        b,
        b0,
        b1,
        range_rate_mps,
    }
}

impl Span {
    /// Acquires over the whole span, with the predicted range rate or without; and the time
    /// it took, s.
    fn acquire(&self, prior: bool) -> (AcquireOutcome, f64) {
        let tags = LinkTags {
            a_local_ps: &self.a.local_ps,
            a_remote_ps: &self.a.remote_ps,
            b_local_ps: &self.b.local_ps,
            b_remote_ps: &self.b.remote_ps,
        };
        let t = std::time::Instant::now();
        let out = acquire(
            &tags,
            self.b0,
            self.b1,
            prior.then_some(self.range_rate_mps),
            &AcquireParams::default(),
        )
        .unwrap();
        (out, t.elapsed().as_secs_f64())
    }

    fn truth(&self, lock: &Lock) -> Truth {
        truth_at(&self.cfg, lock.ab.line.ref_time_ps as u64)
    }
}

/// Errors of T_AB, T_BA and delta against the truth, ps, and their reported sigmas.
fn errors(lock: &Lock, truth: &Truth) -> ([f64; 3], [f64; 3]) {
    let sol = lock.solution(truth.nonreciprocity_ps, &Default::default());
    (
        [
            lock.ab.line.offset_ps - truth.t_ab_ps,
            lock.ba.line.offset_ps - truth.t_ba_ps,
            sol.delta_ps - truth.delta_ps,
        ],
        [lock.ab.sigma_ps, lock.ba.sigma_ps, sol.sigma_ps],
    )
}

/// Locks `span_s` of the default workload at `at_s` and lands within 5 sigma of the truth in
/// delta and in each peak, with peaks of the detectors' ~500 ps pair jitter. With 50 ns dead
/// time on a 4-5e6 /s local detector the emulated peaks sit about +10 ps from `truth_at` in
/// both directions (`emulated_peaks_about_the_truth` measures it from the raw tags): the
/// accidentals' dead-time step, which the acquisition's joint fit subtracts (issue 16), so no
/// allowance is made for it here.
fn check_locks(at_s: f64, span_s: f64, seed: u64, prior: bool) {
    let span = emulate(at_s, span_s, seed, true);
    let (out, secs) = span.acquire(prior);
    let lock = match out {
        AcquireOutcome::Locked(lock) => lock,
        AcquireOutcome::Failed {
            reason,
            direction,
            significance,
        } => panic!(
            "t {at_s} s, {span_s} s, prior {prior}: no lock ({reason}, {direction:?}, \
             significance {significance:.1})"
        ),
    };
    let (err, sigma) = errors(&lock, &span.truth(&lock));
    eprintln!(
        "t {at_s} s, {span_s} s, seed {seed}, prior {prior}: {secs:.2} s; errors (T_AB, T_BA, \
         delta) {err:.1?} ps, sigmas {sigma:.1?} ps; rms {:.0}/{:.0} ps",
        lock.ab.rms_ps, lock.ba.rms_ps
    );
    let context = format!("t {at_s} s, prior {prior}: errors {err:?}, sigmas {sigma:?}");
    assert!(err[2].abs() < 5.0 * sigma[2], "delta: {context}");
    for k in 0..2 {
        assert!(err[k].abs() < 5.0 * sigma[k], "peak {k}: {context}");
    }
    for rms in [lock.ab.rms_ps, lock.ba.rms_ps] {
        assert!((420.0..600.0).contains(&rms), "rms {rms}: {context}");
    }
}

/// The case: New York to 0:3 at t = 16075 s (range rate -400 m/s), 1 s span.
#[test]
fn one_second_of_the_default_workload_locks() {
    for prior in [true, false] {
        check_locks(16075.0, 1.0, 1, prior);
    }
}

/// Range rates of 4 to 5.6 km/s, approaching and receding, 1 s spans. At 16200 s and 15950 s
/// the uplink is weak (~1e4 coincidences/s under ~1.2e5 remote tags/s), so the coarse window
/// must grow well past the full drift search's ~0.15 s: with the prediction by the narrow
/// search around it, without one by the search around the downlink's drift.
#[test]
fn one_second_locks_at_several_km_per_s() {
    for (at_s, prior) in [
        (16000.0, true),
        (16150.0, false),
        (16200.0, false),
        (15950.0, true),
    ] {
        check_locks(at_s, 1.0, 2, prior);
    }
}

/// Diagnostic sweep (`--ignored --nocapture`; SPANS, TIMES, SEEDS as comma lists or a count).
#[test]
#[ignore]
fn sweep() {
    let list = |name: &str, default: &[f64]| -> Vec<f64> {
        std::env::var(name)
            .map(|v| v.split(',').map(|x| x.parse().unwrap()).collect())
            .unwrap_or(default.to_vec())
    };
    let spans = list("SPANS", &[0.05, 0.1, 0.2, 0.4, 1.0]);
    let times = list("TIMES", &[16075.0]);
    let seeds = list("SEEDS", &[1.0])[0] as u64;
    for &at_s in &times {
        for &span_s in &spans {
            for seed in 1..=seeds {
                let span = emulate(at_s, span_s, seed, true);
                for prior in [true, false] {
                    let (out, secs) = span.acquire(prior);
                    match out {
                        AcquireOutcome::Locked(lock) => {
                            let (err, sigma) = errors(&lock, &span.truth(&lock));
                            eprintln!(
                                "t {at_s} span {span_s} seed {seed} prior {prior:5}: locked \
                                 {secs:.2} s, err {err:6.1?} sigma {sigma:5.1?}, rms {:.0}/{:.0}, \
                                 significance {:.0}/{:.0}, coarse {:.1}/{:.1}",
                                lock.ab.rms_ps,
                                lock.ba.rms_ps,
                                lock.ab.significance,
                                lock.ba.significance,
                                lock.ab.coarse_significance,
                                lock.ba.coarse_significance,
                            );
                        }
                        AcquireOutcome::Failed {
                            reason,
                            direction,
                            significance,
                        } => eprintln!(
                            "t {at_s} span {span_s} seed {seed} prior {prior:5}: FAILED \
                             {secs:.2} s {reason} {direction:?} {significance:.1}"
                        ),
                    }
                }
            }
        }
    }
}

/// Diagnostic (`--ignored --nocapture`; T, SEED): where the emulated peaks sit against
/// `truth_at`, from the raw tags alone (no correlator): the background-subtracted mean of
/// `(remote - local) - T_truth` within +-2 ns, with and without dead time.
#[test]
#[ignore]
fn emulated_peaks_about_the_truth() {
    let at_s: f64 = std::env::var("T").map_or(16075.0, |v| v.parse().unwrap());
    let seed: u64 = std::env::var("SEED").map_or(1, |v| v.parse().unwrap());
    for dead_time in [true, false] {
        let span = emulate(at_s, 1.0, seed, dead_time);
        // The truth on a 1 ms grid, interpolated linearly (the curvature leaves < 0.1 ps).
        let n = 1001u64;
        let grid: Vec<(f64, f64)> = (0..n)
            .map(|k| {
                let t = truth_at(&span.cfg, span.b0 + (span.b1 - span.b0) * k / (n - 1));
                (t.t_ab_ps, t.t_ba_ps)
            })
            .collect();
        let truth = |s: u64, ab: bool| {
            let x = (s - span.b0) as f64 / (span.b1 - span.b0) as f64 * (n - 1) as f64;
            let k = (x as usize).min(n as usize - 2);
            let f = x - k as f64;
            let (v0, v1) = if ab {
                (grid[k].0, grid[k + 1].0)
            } else {
                (grid[k].1, grid[k + 1].1)
            };
            v0 + f * (v1 - v0)
        };
        for ab in [true, false] {
            // B's tags, and for each the other side's within +-10 ns of the truth.
            let (bs, others) = if ab {
                (&span.b.remote_ps, &span.a.local_ps)
            } else {
                (&span.b.local_ps, &span.a.remote_ps)
            };
            let (mut core_n, mut core_sum, mut side_n) = (0.0, 0.0, 0.0);
            for &s in bs {
                let t = truth(s, ab);
                // AB: e = s - a - T; BA: e = a - s - T.
                let centre = if ab { s as f64 - t } else { s as f64 + t };
                let i0 = others.partition_point(|&x| (x as f64) < centre - 10_000.0);
                for &o in others[i0..]
                    .iter()
                    .take_while(|&&o| (o as f64) <= centre + 10_000.0)
                {
                    let e = if ab {
                        s as f64 - o as f64 - t
                    } else {
                        o as f64 - s as f64 - t
                    };
                    if e.abs() <= 2000.0 {
                        core_n += 1.0;
                        core_sum += e;
                    } else if e.abs() >= 5000.0 {
                        side_n += 1.0;
                    }
                }
            }
            // Side bands 5-10 ns each side: 10 ns of flat accidentals, 4 ns of them in the core.
            let acc = side_n * 4.0 / 10.0;
            let signal = core_n - acc;
            eprintln!(
                "t {at_s} seed {seed} dead time {dead_time:5} {}: peak at {:+.1} ps +- {:.1} \
                 from the truth ({signal:.0} coincidences over {acc:.0} accidentals)",
                if ab { "AB" } else { "BA" },
                core_sum / signal,
                500.0 / signal.sqrt()
            );
        }
    }
}
