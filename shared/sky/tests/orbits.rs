//! Real orbits against values computed outside skyclock:
//! - SGP4 against Vallado et al. (2006)'s verification vectors (fixtures/sgp4_verification.toml);
//! - the passes of a satellite over two stations against Skyfield's (fixtures/passes_skyfield.json,
//!   written by fixtures/passes_skyfield.py with Skyfield 1.55 and the Python sgp4 2.27, an
//!   implementation independent of the Rust one).

use serde::Deserialize;
use skyclock_sky::orbit::{
    find_passes, parse_elements, parse_utc, Eop, GeodeticStation, PassSearch, Sgp4Mode, Sgp4Sat,
};

#[derive(Deserialize)]
#[serde(untagged)]
enum VerState {
    Ok {
        time: f64,
        position: [f64; 3],
        velocity: [f64; 3],
    },
    Err {
        time: f64,
        error: String,
    },
}

#[derive(Deserialize)]
struct VerCase {
    line1: String,
    line2: String,
    states: Vec<VerState>,
}

#[derive(Deserialize)]
struct VerCases {
    list: Vec<VerCase>,
}

/// Every verification state, AFSPC mode: positions within 1 mm, velocities within 1 um/s (the
/// vectors carry 1e-8 km and 1e-9 km/s), and the two decaying cases fail where Vallado's do.
#[test]
fn sgp4_reproduces_the_verification_vectors() {
    let cases: VerCases = toml::from_str(include_str!("fixtures/sgp4_verification.toml")).unwrap();
    let (mut ok, mut errors) = (0, 0);
    for case in &cases.list {
        let e = &parse_elements(&format!("{}\n{}", case.line1, case.line2)).unwrap()[0];
        let sat = Sgp4Sat::new(e, Sgp4Mode::Afspc).unwrap();
        for state in &case.states {
            match state {
                VerState::Ok {
                    time,
                    position,
                    velocity,
                } => {
                    let (r, v) = sat.teme_at_minutes(*time).unwrap();
                    for k in 0..3 {
                        assert!(
                            (r[k] - position[k]).abs() < 1e-6 && (v[k] - velocity[k]).abs() < 1e-9,
                            "{} at {time} min: {r:?} {v:?} against {position:?} {velocity:?}",
                            sat.name
                        );
                    }
                    ok += 1;
                }
                VerState::Err { time, error } => {
                    let e = sat.teme_at_minutes(*time).unwrap_err();
                    assert!(e.to_string().contains("SGP4 fails"), "{e} ({error})");
                    errors += 1;
                }
            }
        }
    }
    assert!(ok > 500 && errors >= 2, "{ok} states, {errors} errors");
}

#[derive(Deserialize)]
struct SkyfieldPass {
    aos_utc: String,
    culmination_utc: String,
    los_utc: String,
    max_elevation_deg: f64,
    min_range_m: f64,
    min_range_utc: String,
}

#[derive(Deserialize)]
struct SkyfieldStation {
    name: String,
    lat_deg: f64,
    lon_deg: f64,
    height_m: f64,
    passes: Vec<SkyfieldPass>,
}

#[derive(Deserialize)]
struct SkyfieldFixture {
    tle: Vec<String>,
    from_utc: String,
    hours: f64,
    min_elevation_deg: f64,
    stations: Vec<SkyfieldStation>,
}

/// The goal: event times within 1 s and ranges within 0.1 % of an independent
/// implementation (Skyfield, improved-mode SGP4, its own frames and time scales, UT1 from
/// its built-in IERS table; skyclock here without EOP, so UT1 = UTC: up to about 0.1 s).
#[test]
fn passes_match_skyfields() {
    let f: SkyfieldFixture =
        serde_json::from_str(include_str!("fixtures/passes_skyfield.json")).unwrap();
    let e = &parse_elements(&f.tle.join("\n")).unwrap()[0];
    let sat = Sgp4Sat::new(e, Sgp4Mode::Improved).unwrap();
    let search = PassSearch {
        from: parse_utc(&f.from_utc).unwrap(),
        duration_s: f.hours * 3600.0,
        min_elevation_deg: f.min_elevation_deg,
        step_s: 10.0,
    };
    let (mut compared, mut worst_s, mut worst_range, mut worst_el) = (0, 0f64, 0f64, 0f64);
    for st in &f.stations {
        let gs = GeodeticStation::new(&st.name, st.lat_deg, st.lon_deg, st.height_m).unwrap();
        let ours: Vec<_> = find_passes(&sat, &gs, &search, &Eop::zero())
            .unwrap()
            .into_iter()
            .filter(|p| !p.clipped)
            .collect();
        assert_eq!(ours.len(), st.passes.len(), "{}: pass count", st.name);
        for (p, q) in ours.iter().zip(&st.passes) {
            let mut dt = |a: skyclock_sky::orbit::Epoch, b: &str| {
                let d = (a - parse_utc(b).unwrap()).to_seconds().abs();
                worst_s = worst_s.max(d);
                d
            };
            assert!(
                dt(p.aos, &q.aos_utc) < 1.0,
                "{}: AOS {:?} vs {}",
                st.name,
                p.aos,
                q.aos_utc
            );
            assert!(
                dt(p.los, &q.los_utc) < 1.0,
                "{}: LOS {:?} vs {}",
                st.name,
                p.los,
                q.los_utc
            );
            assert!(
                dt(p.max_elevation_at, &q.culmination_utc) < 1.0,
                "{}: culmination",
                st.name
            );
            assert!(dt(p.tca, &q.min_range_utc) < 1.0, "{}: TCA", st.name);
            assert!(
                dt(p.zero_range_rate, &q.min_range_utc) < 1.0,
                "{}: zero range rate",
                st.name
            );
            worst_el = worst_el.max((p.max_elevation_deg - q.max_elevation_deg).abs());
            worst_range = worst_range.max((p.min_range_m / q.min_range_m - 1.0).abs());
            assert!(
                (p.max_elevation_deg - q.max_elevation_deg).abs() < 0.05,
                "{}: max elevation {} vs {}",
                st.name,
                p.max_elevation_deg,
                q.max_elevation_deg
            );
            assert!(
                (p.min_range_m / q.min_range_m - 1.0).abs() < 1e-3,
                "{}: min range {} vs {}",
                st.name,
                p.min_range_m,
                q.min_range_m
            );
            compared += 1;
        }
    }
    eprintln!(
        "{compared} passes: worst event time {worst_s:.3} s, range {:.4} %, max elevation {worst_el:.4} deg",
        worst_range * 100.0
    );
    assert!(compared >= 6, "{compared} passes compared");
}
