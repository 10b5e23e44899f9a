//! The numbers of docs/model.md section 6 (arXiv:2311.11155 Tables 1 and 2),
//! reproduced from the model within model.md's tolerances: precision +-0.1, gap +-10 min,
//! fraction +-2 points.

use skyclock_sky::{
    figures_of_merit, DayAnalysis, Figures, Holdover, Mode, Scenario, Station, WindowKind,
};

fn day(scenario: &str, cities: &[&str]) -> DayAnalysis {
    let s = Scenario::builtin(scenario).unwrap();
    let st = cities
        .iter()
        .map(|c| Station::parse(c, &s).unwrap())
        .collect();
    DayAnalysis::compute(&s, st, &())
}

fn fom(d: &DayAnalysis, tau_min: f64, mode: Mode, pair: (usize, usize)) -> Figures {
    let h = Holdover::new(tau_min * 60.0, WindowKind::Centered).unwrap();
    figures_of_merit(&d.pair_traces(h, mode, &[pair], &())[0], d.step_s)
}

#[track_caller]
fn assert_cell(f: &Figures, precision: Option<f64>, gap_min: f64, fraction_pct: f64) {
    assert!(f.visible, "{f:?}");
    if let Some(p) = precision {
        let got = f.avg_precision.unwrap();
        assert!((got - p).abs() <= 0.1, "precision {got} vs {p}: {f:?}");
    }
    let gap = f.largest_gap_min.unwrap();
    assert!(
        (gap - gap_min).abs() <= 10.0,
        "gap {gap} vs {gap_min}: {f:?}"
    );
    let frac = f.connected_fraction_pct.unwrap();
    assert!(
        (frac - fraction_pct).abs() <= 2.0,
        "fraction {frac} vs {fraction_pct}: {f:?}"
    );
}

#[test]
fn table_1_single_orbit_new_york_montreal() {
    let d = day("single-orbit", &["New York", "Montreal"]);
    for mode in [Mode::Disconnected, Mode::IntraOrbit] {
        assert!(!fom(&d, 0.0, mode, (0, 1)).visible, "tau = 0 is invis");
    }
    let rows = [
        (2.0, (9.99, 494.0, 8.0), (9.99, 494.0, 8.0)),
        (5.0, (10.67, 491.0, 18.0), (10.67, 491.0, 18.0)),
        (10.0, (11.07, 486.0, 33.0), (11.17, 486.0, 33.0)),
    ];
    for (tau, disc, intra) in rows {
        assert_cell(
            &fom(&d, tau, Mode::Disconnected, (0, 1)),
            Some(disc.0),
            disc.1,
            disc.2,
        );
        assert_cell(
            &fom(&d, tau, Mode::IntraOrbit, (0, 1)),
            Some(intra.0),
            intra.1,
            intra.2,
        );
    }
}

#[test]
fn table_2_five_orbits() {
    let d = day(
        "master-clock",
        &["New York", "Salt Lake City", "Madrid", "Beijing"],
    );
    assert_cell(&fom(&d, 10.0, Mode::IntraOrbit, (0, 1)), None, 65.0, 60.0);
    assert!(
        !fom(&d, 10.0, Mode::IntraOrbit, (0, 2)).visible,
        "New York - Madrid is invis"
    );
    assert_cell(&fom(&d, 10.0, Mode::IntraOrbit, (0, 3)), None, 0.0, 100.0);
    for pair in [(0, 1), (0, 2), (0, 3)] {
        assert_cell(&fom(&d, 10.0, Mode::MasterClock, pair), None, 0.0, 100.0);
    }
}

#[test]
fn six_cities_sync_all_day_in_the_master_clock() {
    let cities = [
        "Seattle",
        "London",
        "Rio Grande",
        "New Delhi",
        "Cape Town",
        "Sydney",
    ];
    let d = day("master-clock", &cities);
    let pairs: Vec<(usize, usize)> = (0..6)
        .flat_map(|i| (i + 1..6).map(move |j| (i, j)))
        .collect();
    let h = Holdover::new(600.0, WindowKind::Centered).unwrap();
    for (pair, tr) in pairs
        .iter()
        .zip(d.pair_traces(h, Mode::MasterClock, &pairs, &()))
    {
        let f = figures_of_merit(&tr, 1.0);
        let frac = f.connected_fraction_pct.unwrap_or(0.0);
        assert!(
            frac >= 98.0,
            "{} - {}: {f:?}",
            cities[pair.0],
            cities[pair.1]
        );
    }
}

/// The paper's finding for the computed master clock: the inter-orbit links make the
/// constellation one clock for tau of about 5 min or more, so computed mode reaches the assumed
/// master clock's connectivity; at tau = 2 min it does not.
#[test]
fn computed_master_clock_is_continuous_from_five_minutes() {
    let d = day("master-clock", &["New York", "Madrid"]);
    for tau in [5.0, 10.0] {
        let computed = fom(&d, tau, Mode::Computed, (0, 1));
        let master = fom(&d, tau, Mode::MasterClock, (0, 1));
        let (c, m) = (
            computed.connected_fraction_pct.unwrap(),
            master.connected_fraction_pct.unwrap(),
        );
        assert!((c - m).abs() < 2.0, "tau {tau}: computed {c} vs master {m}");
        let h = Holdover::new(tau * 60.0, WindowKind::Centered).unwrap();
        assert!(d.inter_orbit_report(h).all_orbits_synced_pct > 99.0);
    }
    let h = Holdover::new(120.0, WindowKind::Centered).unwrap();
    assert!(d.inter_orbit_report(h).all_orbits_synced_pct < 90.0);
}

/// The causal window sees the same passes a little later: over a day, the same number of
/// sub-ns seconds to within the window's edge effects.
#[test]
fn causal_window_keeps_the_connected_fraction() {
    let d = day("single-orbit", &["New York", "Montreal"]);
    let centered = fom(&d, 10.0, Mode::IntraOrbit, (0, 1));
    let h = Holdover::new(600.0, WindowKind::Causal).unwrap();
    let causal = figures_of_merit(&d.pair_traces(h, Mode::IntraOrbit, &[(0, 1)], &())[0], 1.0);
    let (a, b) = (
        centered.connected_fraction_pct.unwrap(),
        causal.connected_fraction_pct.unwrap(),
    );
    assert!((a - b).abs() < 1.0, "{a} vs {b}");
}
