//! Benchmarks of skyclock's kernels (criterion, in `benches/benches/`), and the workloads they
//! share. Run them with `scripts/bench`, which records medians in JSON.

use skyclock_sky::{figures_of_merit, DayAnalysis, Figures, Holdover, Mode, Scenario, Station};

/// Every pair of `n` stations, `(i, j)` with `i < j`.
pub fn all_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .collect()
}

/// The full-day workload of issue 2: the `master-clock` scenario (50 satellites, 13 cities,
/// 86 400 steps of 1 s), then figures of merit for all 78 city pairs in all four modes at
/// `holdover`. Returns the figures so that nothing is optimised away.
pub fn master_clock_full_day(scenario: &Scenario, holdover: Holdover) -> Vec<Figures> {
    let stations = Station::from_scenario(scenario);
    let pairs = all_pairs(stations.len());
    let day = DayAnalysis::compute(scenario, stations, &());
    let mut out = Vec::with_capacity(pairs.len() * Mode::ALL.len());
    for mode in Mode::ALL {
        for trace in day.pair_traces(holdover, mode, &pairs, &()) {
            out.push(figures_of_merit(&trace, day.step_s));
        }
    }
    out
}
