//! The sky model's full-day workload (issue 2): 50 satellites, 13 cities, 86 400 steps, then
//! figures of merit for 78 pairs in 4 modes at tau = 10 min.

use criterion::{criterion_group, criterion_main, Criterion};
use skyclock_benches::{all_pairs, master_clock_full_day};
use skyclock_sky::{DayAnalysis, Holdover, Mode, Scenario, Station, WindowKind};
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

criterion_group!(benches, full_day);
criterion_main!(benches);
