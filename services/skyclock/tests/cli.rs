//! The `skyclock` binary as a user runs it: flags, JSON fields, files written, errors.
//! Every run has a watchdog, so that a hang fails the test instead of blocking CI.

mod common;

use common::skyclock;

use std::path::PathBuf;

/// Runs `skyclock ARGS` and asserts that it succeeds, showing its stderr if not.
fn ok(args: &[&str]) -> std::process::Output {
    let out = skyclock(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn json(args: &[&str]) -> serde_json::Value {
    serde_json::from_slice(&ok(args).stdout).expect("JSON on stdout")
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("skyclock-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn fom_json_reproduces_the_paper_and_spells_the_catalogue() {
    let v = json(&[
        "fom",
        "--scenario",
        "single-orbit",
        "--pair",
        "new-york",
        "--pair",
        "MONTREAL",
        "--holdover-min",
        "10",
        "--mode",
        "intra-orbit",
        "--format",
        "json",
    ]);
    assert_eq!(v["pair"], serde_json::json!(["New York", "Montreal"]));
    assert_eq!(v["mode"], "intra-orbit");
    assert_eq!(v["holdover_min"].as_f64(), Some(10.0));
    assert_eq!(v["visible"], true);
    // model.md section 6: 11.17 / 486 / 33.
    assert!(
        (v["avg_precision"].as_f64().unwrap() - 11.17).abs() <= 0.1,
        "{v}"
    );
    assert!(
        (v["largest_gap_min"].as_f64().unwrap() - 486.0).abs() <= 10.0,
        "{v}"
    );
    assert!(
        (v["connected_fraction_pct"].as_f64().unwrap() - 33.0).abs() <= 2.0,
        "{v}"
    );
}

#[test]
fn fom_json_nulls_for_invis_and_for_tau_zero() {
    let v = json(&[
        "fom",
        "--scenario",
        "master-clock",
        "--pair",
        "New York",
        "--pair",
        "Madrid",
        "--holdover-min",
        "10",
        "--mode",
        "intra-orbit",
        "--format",
        "json",
    ]);
    assert_eq!(v["visible"], false);
    assert!(v["avg_precision"].is_null() && v["largest_gap_min"].is_null());
    assert!(v["connected_fraction_pct"].is_null());
    let v = json(&[
        "fom",
        "--pair",
        "New York",
        "--pair",
        "Montreal",
        "--holdover-min",
        "0",
        "--mode",
        "disconnected",
        "--format",
        "json",
    ]);
    assert_eq!(v["visible"], false);
}

#[test]
fn fom_accepts_coordinates_and_lists_all_pairs() {
    let v = json(&[
        "fom",
        "--pair",
        "40.7128,-74.0060",
        "--pair",
        "Montreal",
        "--format",
        "json",
    ]);
    assert_eq!(v["visible"], true);
    let arr = json(&[
        "fom",
        "--scenario",
        "single-orbit",
        "--all-pairs",
        "--format",
        "json",
    ]);
    assert_eq!(arr.as_array().unwrap().len(), 78);
}

/// Computed mode searches the constellation's graph per pair, so a pair's figures are the same
/// asked alone and within --all-pairs (the other stations are never relays).
#[test]
fn computed_pair_alone_matches_its_all_pairs_row() {
    let base = [
        "fom",
        "--scenario",
        "master-clock",
        "--mode",
        "computed",
        "--format",
        "json",
    ];
    let alone = json(&[&base[..], &["--pair", "New York", "--pair", "Madrid"]].concat());
    let all = json(&[&base[..], &["--all-pairs"]].concat());
    let row = all
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["pair"] == serde_json::json!(["New York", "Madrid"]))
        .expect("a New York - Madrid row");
    assert_eq!(row, &alone);
    assert!(alone["events"].as_u64().unwrap() > 0, "{alone}");
}

/// Beijing - New Delhi with one satellite and tau = 30 s has a single sub-ns second in the day:
/// no spacing between events, so the gap is null in JSON and n/a in the table, not 0 (which
/// would read as a continuous link).
#[test]
fn fom_single_event_has_no_gap() {
    let args = [
        "fom",
        "--scenario",
        "single-orbit",
        "--pair",
        "Beijing",
        "--pair",
        "New Delhi",
        "--holdover-min",
        "0.5",
        "--mode",
        "disconnected",
    ];
    let v = json(&[&args[..], &["--format", "json"]].concat());
    assert_eq!(v["events"], 1, "{v}");
    assert!(v["largest_gap_min"].is_null(), "{v}");
    assert!(v["connected_fraction_pct"].as_f64().unwrap() > 0.0, "{v}");
    let out = skyclock(&args);
    assert!(out.status.success());
    let table = String::from_utf8_lossy(&out.stdout);
    let row = table
        .lines()
        .find(|l| l.starts_with("Beijing - New Delhi"))
        .expect("the pair's row");
    let cells: Vec<&str> = row["Beijing - New Delhi".len()..]
        .split_whitespace()
        .collect();
    assert_eq!(cells[1], "n/a", "{table}");
    assert_eq!(cells[3], "1", "{table}");
}

/// A station as LAT,LON with a negative latitude is a coordinate, not a flag, wherever the CLI
/// takes a station: Sydney as -33.8688,151.2093 gives the catalogue Sydney's figures.
#[test]
fn stations_take_negative_coordinates() {
    let fom = |b: &str| {
        json(&[
            "fom",
            "--scenario",
            "master-clock",
            "--pair",
            b,
            "--pair",
            "Cape Town",
            "--mode",
            "master-clock",
            "--format",
            "json",
        ])
    };
    let (by_coord, by_name) = (fom("-33.8688,151.2093"), fom("Sydney"));
    assert_eq!(by_coord["pair"][0], "-33.8688,151.2093");
    assert_eq!(by_coord["visible"], true);
    for k in [
        "avg_precision",
        "largest_gap_min",
        "connected_fraction_pct",
        "events",
    ] {
        assert_eq!(by_coord[k], by_name[k], "{k}: {by_coord} vs {by_name}");
    }
    let d = temp_dir("negative-trace");
    ok(&[
        "trace",
        "--pair",
        "-33.8688,151.2093",
        "--pair",
        "-41.4689,-72.9411",
        "--mode",
        "master-clock",
        "--out-dir",
        d.to_str().unwrap(),
    ]);
    assert!(d
        .join("trace-33-8688-151-2093-41-4689-72-9411.csv")
        .exists());
    let (by_coord, by_name) = (link_json("-33.8688,151.2093"), link_json("Sydney"));
    for k in ["visible", "status", "predicted_tbin_ps"] {
        assert_eq!(by_coord[k], by_name[k], "{k}: {by_coord} vs {by_name}");
    }
}

/// A pair of one station with itself (any spelling, or its coordinates) is refused.
#[test]
fn a_pair_of_one_station_is_refused() {
    for (a, b) in [
        ("New York", "NEW-YORK"),
        ("New York", "40.7128,-74.0060"),
        ("10,0", "10,360"),
    ] {
        let d = temp_dir("one-station");
        let trace_out = ["--out-dir", d.to_str().unwrap()];
        for (cmd, extra) in [("fom", &[][..]), ("trace", &trace_out[..])] {
            let out = skyclock(&[&[cmd, "--pair", a, "--pair", b][..], extra].concat());
            assert!(!out.status.success(), "{cmd} {a} {b}");
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("one station"), "{cmd} {a} {b}: {err}");
        }
    }
}

#[test]
fn bad_scenario_file_names_field_value_and_range() {
    let d = temp_dir("bad-scenario");
    let path = d.join("bad.toml");
    std::fs::write(&path, "[constellation]\nsats_per_orbit = 0\n").unwrap();
    let out = skyclock(&[
        "fom",
        "--scenario",
        path.to_str().unwrap(),
        "--pair",
        "New York",
        "--pair",
        "Montreal",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("constellation.sats_per_orbit") && err.contains("1 to 1000"),
        "{err}"
    );
    assert!(err.contains("bad.toml"), "{err}");
    let out = skyclock(&["fom", "--pair", "Atlantis", "--pair", "Montreal"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("Atlantis"));
    let out = skyclock(&[
        "fom",
        "--scenario",
        "no-such-scenario",
        "--pair",
        "A",
        "--pair",
        "B",
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("built-ins: single-orbit"));
}

#[test]
fn trace_writes_csv_and_png() {
    let d = temp_dir("trace");
    ok(&[
        "trace",
        "--pair",
        "New York",
        "--pair",
        "Montreal",
        "--holdover-min",
        "5",
        "--mode",
        "disconnected",
        "--mode",
        "intra-orbit",
        "--out-dir",
        d.to_str().unwrap(),
    ]);
    let csv = std::fs::read_to_string(d.join("trace-new-york-montreal.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("time_s,precision_disconnected,precision_intra_orbit")
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 86_400);
    // The share of rows with P > 9 is the connected fraction (model.md: 18 % at tau = 5 min).
    let sub_ns = rows
        .iter()
        .filter(|r| {
            r.split(',')
                .nth(2)
                .and_then(|p| p.parse::<f64>().ok())
                .is_some_and(|p| p > 9.0)
        })
        .count();
    let pct = 100.0 * sub_ns as f64 / 86_400.0;
    assert!((pct - 18.0).abs() <= 2.0, "{pct}");
    let png = std::fs::read(d.join("trace-new-york-montreal.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn shadow_writes_grid_and_map() {
    let d = temp_dir("shadow");
    ok(&[
        "shadow",
        "--scenario",
        "single-orbit",
        "--at-s",
        "0",
        "--holdover-min",
        "2",
        "--mode",
        "disconnected",
        "--resolution-deg",
        "5",
        "--out-dir",
        d.to_str().unwrap(),
    ]);
    let csv = std::fs::read_to_string(d.join("shadow-single-orbit-0s.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 36 * 72);
    // Some cells are in a satellite's shadow, most of the Earth is not (one orbit, 2 min).
    let covered = rows
        .iter()
        .filter(|r| !r.split(',').nth(4).unwrap().is_empty())
        .count();
    assert!(covered > 0 && covered < rows.len() / 2, "{covered}");
    let png = std::fs::read(d.join("shadow-single-orbit-0s.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn paper_reproduces_every_reference() {
    let out = skyclock(&["paper"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("Every reference value is reproduced"),
        "{text}"
    );
    assert!(!text.contains("DIFFERS"), "{text}");
}

/// `skyclock link` of satellite 0:3 (single orbit) and `station` at t = 1 s, as JSON.
fn link_json(station: &str) -> serde_json::Value {
    json(&[
        "link",
        "--scenario",
        "single-orbit",
        "--station",
        station,
        "--sat",
        "0:3",
        "--at-s",
        "1",
        "--acq-ms",
        "5",
        "--offset-range-ms",
        "10",
        "--format",
        "json",
    ])
}

#[test]
fn link_reports_failure_with_reason_and_nulls() {
    // At t = 1 s satellite 0:3 is below New York's horizon.
    let v = link_json("New York");
    assert_eq!(v["visible"], false);
    assert_eq!(v["status"], "failed");
    assert!(v["reason"].is_string(), "{v}");
    assert!(
        v["delta_est_ps"].is_null() && v["sigma_ps"].is_null(),
        "{v}"
    );
    assert!(v["predicted_tbin_ps"].is_null(), "{v}");
    assert!(
        (v["delta_true_ps"].as_f64().unwrap() - 12_345_678.9).abs() < 1e-3,
        "{v}"
    );
    let out = skyclock(&["link", "--sat", "7:1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not in the constellation"));
}

/// `skyclock calibrate` on one pass's culmination and a given instant, 2 seeds: every file is
/// written, the JSON counts what the CSV lists, and the culmination has range rate 0.
#[test]
fn calibrate_writes_tables_json_and_png() {
    let d = temp_dir("calibrate");
    let v = json(&[
        "calibrate",
        "--scenario",
        "single-orbit",
        "--elevations-deg",
        "80",
        "--at-s",
        "16200",
        "--spans-ms",
        "30",
        "--seeds",
        "2",
        "--format",
        "json",
        "--out-dir",
        d.to_str().unwrap(),
    ]);
    let points = v["points"].as_array().unwrap();
    // 80 deg is above this pass's 36.5 deg culmination: the culmination and 16200 s only.
    assert_eq!(points.len(), 2, "{v}");
    assert_eq!(points[0]["phase"], "culm");
    assert!(points[0]["range_rate_mps"].as_f64().unwrap().abs() < 1.0);
    assert_eq!(points[1]["phase"], "at");
    let locked: u64 = points.iter().map(|p| p["z"]["n"].as_u64().unwrap()).sum();
    assert_eq!(v["overall"]["n"].as_u64(), Some(locked));
    let csv = std::fs::read_to_string(d.join("calibration_points.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3);
    let trials = std::fs::read_to_string(d.join("calibration_trials.csv")).unwrap();
    assert_eq!(trials.lines().count(), 1 + 4);
    let png = std::fs::read(d.join("calibration.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

/// `skyclock passes --format json` prints one object per pass with the fields, and
/// its passes are Skyfield's (the library's fixture, shared/sky/tests/fixtures): times within
/// 1 s, ranges within 0.1 %.
#[test]
fn passes_print_one_json_object_per_pass_as_skyfield_finds_them() {
    let fixture: serde_json::Value = serde_json::from_str(include_str!(
        "../../../shared/sky/tests/fixtures/passes_skyfield.json"
    ))
    .unwrap();
    let dir = temp_dir("passes");
    let tle = dir.join("iss.tle");
    let lines: Vec<&str> = fixture["tle"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap())
        .collect();
    std::fs::write(&tle, lines.join("\n") + "\n").unwrap();
    let madrid = &fixture["stations"][1];
    assert_eq!(madrid["name"], "Madrid");
    let out = ok(&[
        "passes",
        "--tle",
        tle.to_str().unwrap(),
        "--station",
        "Madrid",
        "--from",
        fixture["from_utc"].as_str().unwrap(),
        "--hours",
        "24",
        "--min-elevation-deg",
        "10",
        "--mode",
        "improved",
        "--format",
        "json",
    ]);
    let rows: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let want = madrid["passes"].as_array().unwrap();
    assert_eq!(rows.len(), want.len());
    let utc = |v: &serde_json::Value| skyclock_sky::orbit::parse_utc(v.as_str().unwrap()).unwrap();
    for (r, w) in rows.iter().zip(want) {
        for key in [
            "satellite",
            "aos_utc",
            "tca_utc",
            "los_utc",
            "max_elevation_deg",
            "min_range_m",
            "zero_range_rate_utc",
        ] {
            assert!(r.get(key).is_some(), "no {key} in {r}");
        }
        assert_eq!(r["satellite"], "ISS (ZARYA)");
        for (ours, theirs) in [
            ("aos_utc", "aos_utc"),
            ("los_utc", "los_utc"),
            ("tca_utc", "min_range_utc"),
            ("zero_range_rate_utc", "min_range_utc"),
            ("max_elevation_utc", "culmination_utc"),
        ] {
            let dt = (utc(&r[ours]) - utc(&w[theirs])).to_seconds().abs();
            assert!(dt < 1.0, "{ours}: {} against {}", r[ours], w[theirs]);
        }
        let range = r["min_range_m"].as_f64().unwrap() / w["min_range_m"].as_f64().unwrap();
        assert!((range - 1.0).abs() < 1e-3, "{range}");
    }
    // A bad checksum names its line and column, and the sums.
    let bad = dir.join("bad.tle");
    std::fs::write(&bad, lines.join("\n").replace("0  5082", "0  5083")).unwrap();
    let out = skyclock(&[
        "passes",
        "--tle",
        bad.to_str().unwrap(),
        "--station",
        "Madrid",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains(
            "TLE line 2, column 69: bad checksum: the line says 3, its columns 1-68 sum to 2"
        ),
        "{err}"
    );
}

/// `--at UTC` is `--at-s` counted from the scenario's `time.epoch_utc` (J2000 by default:
/// 2000-01-01 12:00:00 UTC + 16 000 s = 16:26:40), with a leap second counted: the same
/// link, byte for byte; and the two flags together are refused.
#[test]
fn at_utc_is_at_s_after_the_scenario_epoch() {
    let by_s = ok(&[
        "link", "--at-s", "16000", "--acq-ms", "5", "--format", "json",
    ]);
    let by_utc = ok(&[
        "link",
        "--at",
        "2000-01-01T16:26:40Z",
        "--acq-ms",
        "5",
        "--format",
        "json",
    ]);
    assert_eq!(by_s.stdout, by_utc.stdout);
    let dir = temp_dir("epoch");
    let file = dir.join("leap.toml");
    // An epoch just before the leap second of 2016-12-31: 16 000 s later on the UTC clock is
    // 16 001 s of elapsed time.
    std::fs::write(&file, "[time]\nepoch_utc = \"2016-12-31T20:00:00Z\"\n").unwrap();
    let f = file.to_str().unwrap();
    let by_s = ok(&[
        "link",
        "--scenario",
        f,
        "--at-s",
        "16001",
        "--acq-ms",
        "5",
        "--format",
        "json",
    ]);
    let by_utc = ok(&[
        "link",
        "--scenario",
        f,
        "--at",
        "2017-01-01T00:26:40Z",
        "--acq-ms",
        "5",
        "--format",
        "json",
    ]);
    assert_eq!(by_s.stdout, by_utc.stdout);
    let both = skyclock(&["link", "--at-s", "1", "--at", "2000-01-01"]);
    assert!(!both.status.success());
}
