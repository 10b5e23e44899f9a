use skyclock_sky::*;
fn main() {
    let s = Scenario::builtin("single-orbit").unwrap();
    let names = ["New York", "Montreal", "Port-au-Prince", "Puerto Montt"];
    let st: Vec<Station> = names.iter().map(|n| Station::parse(n, &s).unwrap()).collect();
    let t0 = std::time::Instant::now();
    let d = DayAnalysis::compute(&s, st, &());
    eprintln!("compute {:?}", t0.elapsed());
    for tau in [0.0, 120.0, 300.0, 600.0] {
        for m in [Mode::Disconnected, Mode::IntraOrbit] {
            let h = Holdover::new(tau, WindowKind::Centered).unwrap();
            let tr = d.pair_traces(h, m, &[(0, 1), (0, 2), (0, 3)], &());
            for (i, t) in tr.iter().enumerate() {
                let f = figures_of_merit(t, 1.0);
                println!("tau {tau} {:?} NY-{} {:?}", m, names[i + 1], f);
            }
        }
    }
    let s = Scenario::builtin("master-clock").unwrap();
    let names = ["New York", "Salt Lake City", "Madrid", "Beijing"];
    let st: Vec<Station> = names.iter().map(|n| Station::parse(n, &s).unwrap()).collect();
    let d = DayAnalysis::compute(&s, st, &());
    let h = Holdover::new(600.0, WindowKind::Centered).unwrap();
    for m in Mode::ALL {
        let tr = d.pair_traces(h, m, &[(0, 1), (0, 2), (0, 3)], &());
        for (i, t) in tr.iter().enumerate() {
            let f = figures_of_merit(t, 1.0);
            println!("MC {:?} NY-{} {:?}", m, names[i + 1], f);
        }
    }
}
