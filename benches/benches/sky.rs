//! The sky model's full-day workload (issue 2): 50 satellites, 13 cities, 86 400 steps, then
//! figures of merit for 78 pairs in 4 modes at tau = 10 min. And the cost of real orbits
//! (issue 12): an hour of the master clock's 50 satellites at 1 s steps, circular (the
//! paper's `Constellation::state`) against SGP4 of element sets of the same orbits, in TEME
//! (direct, and tabulated at 60 s with Hermite interpolation between) and in ITRF (with the
//! frame rotation).

use criterion::{criterion_group, criterion_main, Criterion};
use skyclock_benches::{all_pairs, master_clock_full_day};
use skyclock_sky::orbit::{Eop, Epoch, Sgp4Mode, Sgp4Sat, TemeTable};
use skyclock_sky::{Constellation, DayAnalysis, Holdover, Mode, Scenario, Station, WindowKind};
use std::hint::black_box;

fn full_day(c: &mut Criterion) {
    let scenario = Scenario::builtin("master-clock").expect("built-in scenario");
    let tau = Holdover::new(600.0, WindowKind::Centered).expect("holdover");
    let mut g = c.benchmark_group("sky");
    g.sample_size(10);
    g.bench_function("master_clock_full_day", |b| {
        b.iter(|| black_box(master_clock_full_day(&scenario, tau)))
    });
    // The same workload on one core, in the same run, for the parallel speed-up.
    let one_core = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("one-thread pool");
    g.bench_function("master_clock_full_day_one_core", |b| {
        b.iter(|| one_core.install(|| black_box(master_clock_full_day(&scenario, tau))))
    });
    let stations = Station::from_scenario(&scenario);
    g.bench_function("links_13_stations_50_sats_86400_steps", |b| {
        b.iter(|| black_box(DayAnalysis::compute(&scenario, stations.clone(), &())))
    });
    let day = DayAnalysis::compute(&scenario, stations.clone(), &());
    let pairs = all_pairs(stations.len());
    for mode in Mode::ALL {
        g.bench_function(format!("pair_traces_78_{}", mode.name()), |b| {
            b.iter(|| black_box(day.pair_traces(tau, mode, &pairs, &())))
        });
    }
    g.finish();
}

/// Element sets of the master clock's 50 satellites: polar, circular, at the scenario's
/// altitude, its planes and phases (mean motion from Kepler's third law, no drag).
fn master_clock_elements(c: &Constellation) -> Vec<sgp4::Elements> {
    let rev_per_day = c.rate_rad_per_s * 86_400.0 / std::f64::consts::TAU;
    (0..c.len())
        .map(|k| {
            let id = c.id(k);
            let omm = serde_json::json!({
                "OBJECT_NAME": format!("MC {id}"), "OBJECT_ID": "2026-001A",
                "EPOCH": "2000-01-01T12:00:00.000000", "MEAN_MOTION": rev_per_day,
                "ECCENTRICITY": 1e-7, "INCLINATION": 90.0,
                "RA_OF_ASC_NODE": c.plane_rad[id.orbit].to_degrees(),
                "ARG_OF_PERICENTER": 0.0,
                "MEAN_ANOMALY": c.phase0_rad(id).to_degrees().rem_euclid(360.0),
                "EPHEMERIS_TYPE": 0, "CLASSIFICATION_TYPE": "U", "NORAD_CAT_ID": 90_000 + k,
                "ELEMENT_SET_NO": 999, "REV_AT_EPOCH": 0, "BSTAR": 0.0,
                "MEAN_MOTION_DOT": 0.0, "MEAN_MOTION_DDOT": 0.0
            });
            serde_json::from_value(omm).expect("an OMM")
        })
        .collect()
}

fn real_orbits(c: &mut Criterion) {
    let scenario = Scenario::builtin("master-clock").expect("built-in scenario");
    let cons = Constellation::new(&scenario);
    let sats: Vec<Sgp4Sat> = master_clock_elements(&cons)
        .iter()
        .map(|e| Sgp4Sat::new(e, Sgp4Mode::Afspc).expect("SGP4 starts"))
        .collect();
    let epoch = sats[0].epoch;
    let eop = Eop::zero();
    const STEPS: usize = 3600;
    let mut g = c.benchmark_group("orbit");
    g.sample_size(10);
    g.bench_function("circular_50_sats_3600_steps", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for k in 0..cons.len() {
                for i in 0..STEPS {
                    acc += cons.state(cons.id(k), i as f64).pos_eci_m.x;
                }
            }
            black_box(acc)
        })
    });
    g.bench_function("sgp4_teme_50_sats_3600_steps", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for s in &sats {
                for i in 0..STEPS {
                    acc += s.teme_at_minutes(i as f64 / 60.0).expect("propagates").0[0];
                }
            }
            black_box(acc)
        })
    });
    // SGP4 at nodes 60 s apart (building the tables is timed too), Hermite between them.
    g.bench_function("sgp4_table_60s_teme_50_sats_3600_steps", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for s in &sats {
                let t = TemeTable::new(s, epoch, STEPS as f64, 60.0).expect("tabulates");
                for i in 0..STEPS {
                    acc += t.state(i as f64).expect("in the table").0[0];
                }
            }
            black_box(acc)
        })
    });
    g.bench_function("sgp4_itrf_50_sats_3600_steps", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for s in &sats {
                for i in 0..STEPS {
                    let at: Epoch = epoch + hifitime::Duration::from_seconds(i as f64);
                    acc += s.itrf(at, &eop).expect("propagates").pos_m.x;
                }
            }
            black_box(acc)
        })
    });
    g.finish();
}

criterion_group!(benches, full_day, real_orbits);
criterion_main!(benches);
