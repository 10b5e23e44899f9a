//! `skyclock inspect`, `convert` and `correlate` as a user runs them, on small files written
//! with the timetags writers into a temporary directory. The expected values are what was
//! written or injected, and the formats' documented arithmetic. Every run has a watchdog, so
//! that a hang fails the test instead of blocking CI.

mod common;

use common::skyclock;

use std::num::NonZeroU32;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use serde_json::Value;
use skyclock_timetags::{a1, csv, native, ptu, TimeTags};

/// Runs a command that must succeed and returns its stdout.
fn ok(args: &[&str]) -> String {
    let out = skyclock(args);
    assert!(
        out.status.success(),
        "skyclock {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("UTF-8 stdout")
}

/// Runs a command that must fail and returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = skyclock(args);
    assert!(!out.status.success(), "skyclock {args:?} succeeded");
    String::from_utf8(out.stderr).expect("UTF-8 stderr")
}

fn json(args: &[&str]) -> Value {
    serde_json::from_str(&ok(args)).expect("JSON on stdout")
}

/// A fresh directory under the system's temporary directory, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let d = std::env::temp_dir().join(format!(
            "skyclock-files-{name}-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("create temp dir");
        TempDir(d)
    }

    /// Writes `bytes` to `name` in the directory and returns the path as a string.
    fn file(&self, name: &str, bytes: &[u8]) -> String {
        let path = self.0.join(name);
        std::fs::write(&path, bytes).expect("write test file");
        path_str(&path)
    }

    fn path(&self, name: &str) -> String {
        path_str(&self.0.join(name))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn path_str(p: &Path) -> String {
    p.to_str().expect("UTF-8 temp path").to_string()
}

fn ps1() -> NonZeroU32 {
    NonZeroU32::MIN
}

/// Channel 0: 1000 detections 1 us apart from 5 us; channel 3: 250 detections 4 us apart from
/// 7 us. Multiples of 1000 ps, so a1 holds them exactly (1000 ps = 256 units).
fn known_tags() -> TimeTags {
    TimeTags::from_events(
        (0..1000u64)
            .map(|k| (0, 5_000_000 + k * 1_000_000))
            .chain((0..250u64).map(|k| (3, 7_000_000 + k * 4_000_000))),
    )
}

#[test]
fn inspect_json_reports_what_was_written() {
    let dir = TempDir::new("inspect");
    let tags = known_tags();
    let mut with_sync = tags.clone();
    with_sync.sync_ps = (0..100u64).map(|k| k * 10_000_000).collect();
    let files = [
        (
            "a1",
            dir.file("k.a1", &a1::write(&tags, a1::Variant::Standard).unwrap()),
        ),
        ("csv", dir.file("k.csv", &csv::write(&tags).unwrap())),
        (
            "ptu",
            dir.file("k.ptu", &ptu::write(&with_sync, ps1()).unwrap()),
        ),
        ("native", dir.file("k.skyc", &native::write(&tags).unwrap())),
    ];
    // first 5 us, last 5 us + 999 us = 1.004 ms on channel 0 (channel 3 ends at 1.003 ms).
    let (first_ps, last_ps) = (5_000_000u64, 1_004_000_000u64);
    let duration_s = 999e-6;
    for (format, path) in &files {
        let v = json(&["inspect", path, "--format", "json"]);
        assert_eq!(v["format"], *format);
        assert_eq!(v["events"], 1250);
        assert_eq!(v["first_ps"], first_ps);
        assert_eq!(v["last_ps"], last_ps);
        let d = v["duration_s"].as_f64().unwrap();
        assert!((d - duration_s).abs() < 1e-15, "{format}: {d}");
        let ch = &v["channels"];
        assert_eq!(ch.as_object().unwrap().len(), 2, "{format}: {ch}");
        assert_eq!(ch["0"]["events"], 1000);
        assert_eq!(ch["3"]["events"], 250);
        let rate0 = ch["0"]["rate_hz"].as_f64().unwrap();
        let rate3 = ch["3"]["rate_hz"].as_f64().unwrap();
        assert!((rate0 - 1000.0 / duration_s).abs() < 1e-6, "{rate0}");
        assert!((rate3 - 250.0 / duration_s).abs() < 1e-6, "{rate3}");
        assert_eq!(v["gaps"], 0);
        assert!(v["header"].is_object());
    }
    let v = json(&["inspect", &files[2].1, "--format", "json"]);
    assert_eq!(v["sync_events"], 100);
    // A generic T2 wrap is 2^25 units of 1 ps: the last record, at 1.004e9 ps, follows
    // floor(1.004e9 / 33 554 432) = 29 of them.
    assert_eq!(v["overflows"], 29);
    assert_eq!(v["header"]["CreatorSW_Name"], "skyclock");
    assert_eq!(v["header"]["Measurement_Mode"], "2");
    // A native recording that missed batches 1 to 3 of channel 0 (docs/native-format.md).
    let mut rec = Vec::new();
    native::encode_header(&native::Header::default(), &mut rec).unwrap();
    let span = |seq_first, seq_last| native::StreamSpan {
        epoch: 0,
        seq_first,
        seq_last,
    };
    let chunk = |seq, times_ps: &'static [u64]| native::TimestampChunk {
        channel: 0,
        span: span(seq, seq),
        end_ps: times_ps[times_ps.len() - 1] + 1,
        times_ps,
    };
    native::encode_timestamps(&chunk(0, &[1_000, 2_000]), &mut rec).unwrap();
    native::encode_gap(0, span(1, 3), &mut rec).unwrap();
    native::encode_timestamps(&chunk(4, &[9_000]), &mut rec).unwrap();
    let gappy = dir.file("gappy.skyc", &rec);
    let v = json(&["inspect", &gappy, "--format", "json"]);
    assert_eq!(v["format"], "native");
    assert_eq!(v["events"], 3);
    assert_eq!(v["gaps"], 1);
    assert_eq!(v["gap_batches"], 3);
    let text = ok(&["inspect", &files[0].1]);
    for needle in [
        "a1",
        "1250 detections on 2 channels",
        "0.000999 s",
        "overflows",
    ] {
        assert!(text.contains(needle), "{needle:?} not in\n{text}");
    }
}

#[test]
fn convert_round_trips_keep_every_event() {
    let dir = TempDir::new("convert");
    // Times in any ps, on four channels, and some that the a1 rounding is checked on by hand.
    let mut events: Vec<(u8, u64)> = (0..4000u64)
        .map(|k| ((k % 4) as u8, 10_000 + k * 123_457 + (k * k) % 1000))
        .collect();
    events.extend([(0, 1), (1, 2), (2, 62), (3, 1002)]);
    let tags = TimeTags::from_events(events);
    let src = dir.file("src.csv", &csv::write(&tags).unwrap());

    // Through PTU at 1 ps and back: every time kept exactly.
    let p = dir.path("x.ptu");
    let back = dir.path("back.csv");
    let said = ok(&["convert", &src, &p, "--to", "ptu"]);
    assert!(said.contains("4004 events on 4 channels"), "{said}");
    ok(&["convert", &p, &back, "--to", "csv"]);
    assert_eq!(
        std::fs::read(&back).unwrap(),
        std::fs::read(&src).unwrap(),
        "CSV -> PTU -> CSV"
    );

    // Through a1: every event kept, each time at the nearest 1/256 ns unit's nearest ps.
    let a = dir.path("x.a1");
    let said = ok(&["convert", &src, &a, "--to", "a1"]);
    assert!(said.contains("4004 events"), "{said}");
    assert!(said.contains("times rounded to a1 units"), "{said}");
    ok(&["convert", &a, &back, "--to", "csv"]);
    let read = csv::read(&std::fs::read(&back).unwrap()).unwrap();
    assert_eq!(read.events(), tags.events());
    for (channel, times) in &tags.channels {
        let got = &read.channels[channel];
        assert_eq!(got.len(), times.len(), "channel {channel}");
        for (g, t) in got.iter().zip(times) {
            assert!(
                g.abs_diff(*t) <= 2,
                "channel {channel}: {t} ps read back as {g} ps"
            );
        }
    }
    // By hand: 1 ps is 0.256 units -> 0 -> 0 ps; 2 ps is 0.512 -> 1 unit -> 3.906 -> 4 ps;
    // 62 ps is 15.87 -> 16 -> 62.5 -> 63 ps (halves up); 1002 ps is 256.5 -> 257 -> 1003.9 ->
    // 1004 ps.
    assert_eq!(read.channels[&0][0], 0);
    assert_eq!(read.channels[&1][0], 4);
    assert_eq!(read.channels[&2][0], 63);
    assert_eq!(read.channels[&3][0], 1004);

    // a1 -> PTU -> a1 is byte for byte: a1 times are whole ps after reading.
    let again = dir.path("again.a1");
    ok(&["convert", &a, &p, "--to", "ptu"]);
    ok(&["convert", &p, &again, "--to", "a1"]);
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&a).unwrap());

    // Through native: every time kept exactly, and the header with it.
    let n = dir.path("x.skyc");
    ok(&["convert", &src, &n, "--to", "native"]);
    ok(&["convert", &n, &back, "--to", "csv"]);
    assert_eq!(std::fs::read(&back).unwrap(), std::fs::read(&src).unwrap());
    ok(&["convert", &p, &n, "--to", "native"]);
    let v = json(&["inspect", &n, "--format", "json"]);
    assert_eq!(v["events"], 4004);
    assert_eq!(v["header"]["CreatorSW_Name"], "skyclock", "{}", v["header"]);

    // The legacy word order round trips too, given with --from (it has no magic).
    let legacy = dir.path("x.dat");
    ok(&["convert", &a, &legacy, "--to", "a1-legacy"]);
    ok(&[
        "convert",
        &legacy,
        &again,
        "--from",
        "a1-legacy",
        "--to",
        "a1",
    ]);
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&a).unwrap());
}

/// `bytes` (an a1 file, standard word order) with the rollover flag (bit 4) set on every event
/// whose pattern has a bit of `channels`; returns the new bytes and how many were flagged.
fn flag_a1_events(bytes: &[u8], channels: u64) -> (Vec<u8>, u64) {
    let mut flagged = 0;
    let out = bytes
        .chunks_exact(8)
        .flat_map(|raw| {
            let mut event = u64::from_le_bytes(raw.try_into().unwrap());
            if event & channels != 0 {
                event |= 0x10;
                flagged += 1;
            }
            event.to_le_bytes()
        })
        .collect();
    (out, flagged)
}

#[test]
fn a1_events_flagged_as_rollovers_are_dropped_unless_kept() {
    let dir = TempDir::new("flagged");
    let tags = known_tags();
    // Channel 3's times (7 us + 4k us) all fall on channel-0 times (5 us + j us), so the a1
    // file holds 1000 events, 250 of them with the bits of channels 0 and 3. Flag those 250.
    let plain = a1::write(&tags, a1::Variant::Standard).unwrap();
    assert_eq!(plain.len(), 8 * 1000);
    let (bytes, flagged) = flag_a1_events(&plain, 0b1000);
    assert_eq!(flagged, 250);
    let f = dir.file("flagged.a1", &bytes);

    let v = json(&["inspect", &f, "--format", "json"]);
    assert_eq!(v["rollovers"], 250);
    assert_eq!(v["empty_records"], 0);
    assert_eq!(v["events"], 750);
    assert_eq!(v["channels"]["0"]["events"], 750);
    assert!(v["channels"].get("3").is_none(), "{v}");
    let kept = json(&["inspect", &f, "--format", "json", "--keep-flagged-a1"]);
    assert_eq!(kept["rollovers"], 250);
    assert_eq!(kept["events"], 1250);
    assert_eq!(kept["channels"]["3"]["events"], 250);
    let table = ok(&["inspect", &f]);
    assert!(table.contains("rollovers      250"), "{table}");
    assert!(table.contains("dropped"), "{table}");

    // convert: dropped by default and said so; kept, the file converts to the unflagged one.
    let out = dir.path("out.a1");
    let said = ok(&["convert", &f, &out, "--to", "a1"]);
    assert!(
        said.contains("250 a1 events flagged as rollovers dropped"),
        "{said}"
    );
    let read = a1::read(&std::fs::read(&out).unwrap(), a1::Variant::Standard).unwrap();
    assert_eq!(read.events(), 750);
    assert!(!read.channels.contains_key(&3));
    let said = ok(&["convert", &f, &out, "--to", "a1", "--keep-flagged-a1"]);
    assert!(said.contains("read as detections"), "{said}");
    assert_eq!(std::fs::read(&out).unwrap(), plain);
}

#[test]
fn correlate_drops_flagged_a1_events_unless_kept() {
    let dir = TempDir::new("flagcorr");
    let (reference, target) = clock_pair(17, true);
    let plain = a1::write(&reference, a1::Variant::Standard).unwrap();
    let (flagged, n) = flag_a1_events(&plain, 0b0001);
    assert!(n > 0);
    let r_plain = dir.file("plain.a1", &plain);
    let r = dir.file("flagged.a1", &flagged);
    let t = dir.file("target.ptu", &ptu::write(&target, ps1()).unwrap());
    let err = fails(&["correlate", &r, &t, "--channels", "0:1"]);
    assert!(
        err.contains("no detections on channels 0") && err.contains("flagged as rollovers"),
        "{err}"
    );
    let args = |r: &str| -> Vec<String> {
        ["correlate", r, &t, "--channels", "0:1", "--format", "json"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let mut keep = args(&r);
    keep.push("--keep-flagged-a1".into());
    let keep: Vec<&str> = keep.iter().map(String::as_str).collect();
    let kept = json(&keep);
    let plain_args = args(&r_plain);
    let plain_args: Vec<&str> = plain_args.iter().map(String::as_str).collect();
    let want = json(&plain_args);
    assert_eq!(kept["status"], "locked", "{kept}");
    assert_eq!(kept["dt_ps"], want["dt_ps"]);
    assert_eq!(kept["df"], want["df"]);
}

#[test]
fn convert_to_a1_needs_channels_0_to_3() {
    let dir = TempDir::new("channels");
    let tags = TimeTags::from_events([(0, 1000), (5, 2000), (7, 3000), (7, 4000)]);
    let src = dir.file("hi.csv", &csv::write(&tags).unwrap());
    let out = dir.path("hi.a1");
    let err = fails(&["convert", &src, &out, "--to", "a1"]);
    assert!(err.contains("hi.csv"), "{err}");
    assert!(err.contains("channels 0-3"), "{err}");
    assert!(err.contains("--channels 0:0,5:1,7:2"), "{err}");
    assert!(!Path::new(&out).exists(), "no output on failure");

    // Renumbered, channel 0 dropped, 5 and 7 merged onto 1.
    let said = ok(&["convert", &src, &out, "--to", "a1", "--channels", "5:1,7:1"]);
    assert!(said.contains("dropped channels 0 (1 event)"), "{said}");
    let read = a1::read(&std::fs::read(&out).unwrap(), a1::Variant::Standard).unwrap();
    assert_eq!(read.channels.len(), 1);
    assert_eq!(read.channels[&1], vec![2000, 3000, 4000]);
    let err = fails(&["convert", &src, &out, "--to", "a1", "--channels", "4:1"]);
    assert!(
        err.contains("channels 4") && err.contains("0, 5, 7"),
        "{err}"
    );
}

#[test]
fn convert_sync_times_need_a_channel_outside_ptu() {
    let dir = TempDir::new("sync");
    let mut tags = known_tags();
    tags.sync_ps = (0..100u64).map(|k| k * 10_000_000).collect();
    let src = dir.file("sync.ptu", &ptu::write(&tags, ps1()).unwrap());
    let out = dir.path("sync.a1");
    let err = fails(&["convert", &src, &out, "--to", "a1"]);
    assert!(
        err.contains("100 sync times") && err.contains("--sync-channel"),
        "{err}"
    );
    let said = ok(&["convert", &src, &out, "--to", "a1", "--sync-channel", "2"]);
    assert!(
        said.contains("1350 events on 3 channels (0, 2, 3)"),
        "{said}"
    );
    let read = a1::read(&std::fs::read(&out).unwrap(), a1::Variant::Standard).unwrap();
    assert_eq!(read.channels[&2], tags.sync_ps);
    assert_eq!(read.channels[&0], tags.channels[&0]);
}

#[test]
fn errors_name_the_file_and_what_went_wrong() {
    let dir = TempDir::new("errors");
    let unknown = dir.file("run.dat", &[0; 16]);
    let err = fails(&["inspect", &unknown]);
    assert!(err.contains("run.dat") && err.contains("--from"), "{err}");
    // The same bytes read with --from: two empty a1 events.
    let v = json(&["inspect", &unknown, "--from", "a1", "--format", "json"]);
    assert_eq!(v["events"], 0);
    assert_eq!(v["empty_records"], 2);
    assert!(v["first_ps"].is_null() && v["channels"]["0"].is_null());

    let truncated = dir.file("cut.a1", &[0; 12]);
    let err = fails(&["inspect", &truncated]);
    assert!(
        err.contains("cut.a1") && err.contains("as a1") && err.contains("byte 8"),
        "{err}"
    );
    let missing = dir.path("none.ptu");
    let err = fails(&["inspect", &missing]);
    assert!(
        err.contains("cannot open") && err.contains("none.ptu"),
        "{err}"
    );
}

/// A small deterministic generator (splitmix64), so the test needs no RNG crate.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    fn gauss(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// Poisson arrival times at `rate_hz` over `[lo_ps, hi_ps)`.
    fn poisson(&mut self, rate_hz: f64, lo_ps: f64, hi_ps: f64) -> Vec<f64> {
        let mut out = Vec::new();
        let mut t = lo_ps;
        loop {
            t -= 1e12 / rate_hz * self.uniform().ln();
            if t >= hi_ps {
                return out;
            }
            out.push(t);
        }
    }
}

fn to_ps(times: Vec<f64>) -> Vec<u64> {
    times
        .into_iter()
        .map(|t| t.round().max(0.0) as u64)
        .collect()
}

/// The injected clock pair: the target reads `s = t (1 + df) + dt` at reference time `t`.
const DT_PS: f64 = 12_345_678.0;
const DF: f64 = 3.2e-6;

/// Two seconds of a clock pair from each tagger's time zero: 1e4 pairs/s seen by both with
/// 100 ps jitter on each side, 2e3/s singles on the reference and 4e4/s on the target. The
/// reference also has an unrelated channel 3 at 500/s.
fn clock_pair(seed: u64, paired: bool) -> (TimeTags, TimeTags) {
    let mut rng = Rng(seed);
    let (lo, hi) = (1e9, 2e12);
    let births = rng.poisson(1e4, lo, hi);
    let mut reference: Vec<f64> = births.iter().map(|b| b + 100.0 * rng.gauss()).collect();
    let mut target: Vec<f64> = if paired {
        births
            .iter()
            .map(|b| (b + 100.0 * rng.gauss()) * (1.0 + DF) + DT_PS)
            .collect()
    } else {
        rng.poisson(1e4, lo, hi)
    };
    reference.extend(rng.poisson(2e3, 0.0, hi));
    target.extend(rng.poisson(4e4, 0.0, hi * (1.0 + DF) + DT_PS));
    let noise = to_ps(rng.poisson(500.0, 0.0, hi));
    let reference = TimeTags::from_events(
        to_ps(reference)
            .into_iter()
            .map(|t| (0, t))
            .chain(noise.into_iter().map(|t| (3, t))),
    );
    let target = TimeTags::from_events(to_ps(target).into_iter().map(|t| (1, t)));
    (reference, target)
}

#[test]
fn correlate_recovers_injected_dt_and_df() {
    let dir = TempDir::new("correlate");
    let (reference, target) = clock_pair(17, true);
    // Two formats, detected from the extension (a1) and the magic (PTU).
    let r = dir.file(
        "ref.a1",
        &a1::write(&reference, a1::Variant::Standard).unwrap(),
    );
    let t = dir.file("target.bin", &ptu::write(&target, ps1()).unwrap());
    let v = json(&["correlate", &r, &t, "--channels", "0:1", "--format", "json"]);
    assert_eq!(v["status"], "locked", "{v}");
    assert!(v["reason"].is_null());
    let dt = v["dt_ps"].as_f64().unwrap();
    let sigma_dt = v["sigma_dt_ps"].as_f64().unwrap();
    let df = v["df"].as_f64().unwrap();
    let sigma_df = v["sigma_df"].as_f64().unwrap();
    assert!(
        (dt - DT_PS).abs() < 10.0 && (dt - DT_PS).abs() < 4.0 * sigma_dt,
        "dt {dt} ps +- {sigma_dt}, injected {DT_PS}"
    );
    assert!(
        (df - DF).abs() < 1e-10 && (df - DF).abs() < 4.0 * sigma_df,
        "df {df} +- {sigma_df}, injected {DF}"
    );
    // About 2e4 pairs, nearly all inside the fit band.
    let coincidences = v["coincidences"].as_u64().unwrap();
    assert!((18_000..=21_000).contains(&coincidences), "{coincidences}");
    assert!(v["significance"].as_f64().unwrap() > 100.0);

    // The same target times from a native file give the same answer to the last digit.
    let native_target = dir.file("target.skyc", &native::write(&target).unwrap());
    let v2 = json(&[
        "correlate",
        &r,
        &native_target,
        "--channels",
        "0:1",
        "--format",
        "json",
    ]);
    assert_eq!(v2["dt_ps"], v["dt_ps"]);
    assert_eq!(v2["df"], v["df"]);

    // Every channel merged (the default) still locks, to the same answer within the errors.
    let all = json(&["correlate", &r, &t, "--format", "json"]);
    assert_eq!(all["status"], "locked", "{all}");
    assert!((all["dt_ps"].as_f64().unwrap() - DT_PS).abs() < 4.0 * sigma_dt);
    let text = ok(&["correlate", &r, &t, "--channels", "0:1"]);
    assert!(text.contains("locked") && text.contains("dt"), "{text}");
}

#[test]
fn correlate_fails_with_a_reason_on_unrelated_streams() {
    let dir = TempDir::new("unrelated");
    let (reference, target) = clock_pair(5, false);
    let r = dir.file("ref.csv", &csv::write(&reference).unwrap());
    let t = dir.file("target.csv", &csv::write(&target).unwrap());
    let out = skyclock(&["correlate", &r, &t, "--format", "json"]);
    assert!(!out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(v["status"], "failed");
    let reason = v["reason"].as_str().unwrap();
    assert!(
        ["no_significant_peak", "ambiguous_peak"].contains(&reason),
        "{reason}"
    );
    for key in ["dt_ps", "df", "significance", "coincidences", "sigma_dt_ps"] {
        assert!(v[key].is_null(), "{key} = {}", v[key]);
    }
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(reason) && err.contains("ref.csv"), "{err}");

    let err = fails(&["correlate", &r, &t, "--channels", "2:1"]);
    assert!(
        err.contains("ref.csv") && err.contains("channels 2"),
        "{err}"
    );
}
