//! Process tests of how the recorder and the replay treat files on disk (issue 17): the
//! recorder never overwrites an earlier recording unless `--force`, creates its files before
//! it subscribes and reports a failure; the replay drops a1 events flagged as rollovers unless
//! `--keep-flagged-a1`, and waits for a stopped correlator at `--speed max`; `scripts/replay` takes `--backpressure-deadline-ms` and prints its help
//! alone. None of them needs a source: each is a few seconds at most.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use skyclock_tests::{read_json, Run};
use skyclock_timetags::native;

/// Bound on each run: the processes here start, do one thing and stop.
const DEADLINE: Duration = Duration::from_secs(120);

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

fn path_str(p: &Path) -> String {
    p.to_str().expect("UTF-8 test path").to_owned()
}

fn log(run: &Run, label: &str) -> String {
    std::fs::read_to_string(run.dir.join(format!("{label}.log"))).unwrap_or_default()
}

/// The recorder's arguments: `link` into `dir`, its report in the run's directory.
fn recorder_args(run: &Run, link: &str, dir: &Path, extra: &[&str]) -> Vec<String> {
    let report = path_str(&run.dir.join("recorder.json"));
    let mut a = strings(&[
        "--run-id",
        &run.id,
        "--links",
        link,
        "--out-dir",
        &path_str(dir),
        "--report",
        &report,
    ]);
    a.extend(strings(extra));
    a
}

#[test]
fn the_recorder_refuses_to_overwrite_an_earlier_recording_unless_forced() {
    let link = "ovw";
    let mut run = Run::new("ovw", &[link], DEADLINE);
    let dir = run.dir.join("rec");
    std::fs::create_dir_all(&dir).unwrap();
    // An earlier run's file of party a and a segment of party b, and files the recorder must
    // leave alone: another link's, and one whose name only looks like a segment.
    let earlier = [
        ("ovw.a.skyc", &b"earlier run, party a"[..]),
        ("ovw.b.3.skyc", b"earlier run, party b, segment 3"),
    ];
    let others = [
        ("ovwx.a.skyc", &b"another link"[..]),
        ("ovw.a.notes.skyc", b"not a segment"),
    ];
    for (name, bytes) in earlier.iter().chain(&others) {
        std::fs::write(dir.join(name), bytes).unwrap();
    }

    let refused = run.spawn(
        "refused",
        "skyclock-recorder",
        &recorder_args(&run, link, &dir, &[]),
    );
    let status = run.wait(refused);
    assert!(
        !status.success(),
        "the recorder overwrote an earlier recording"
    );
    let text = log(&run, "refused");
    let first = path_str(&dir.join("ovw.a.skyc"));
    assert!(
        text.contains("refusing to overwrite") && text.contains(&first) && text.contains("--force"),
        "{text}"
    );
    for (name, bytes) in earlier.iter().chain(&others) {
        assert_eq!(std::fs::read(dir.join(name)).unwrap(), *bytes, "{name}");
    }
    assert!(
        !dir.join("ovw.b.skyc").exists(),
        "a file created despite the refusal"
    );
    let report = read_json(&run.dir.join("recorder.json"));
    assert_eq!(report["status"], "failed", "{report}");
    assert_eq!(report["subscribed"], false, "{report}");
    assert!(
        report["error"].as_str().unwrap().contains(&first),
        "{report}"
    );

    // --force: the earlier files go, segments included, before the new ones are created.
    let forced = run.spawn(
        "forced",
        "skyclock-recorder",
        &recorder_args(&run, link, &dir, &["--force"]),
    );
    let needed = [(forced, "forced recorder")];
    let forced_log = run.dir.join("forced.log");
    run.wait_until(&needed, "the recorder to be ready", || {
        std::fs::read_to_string(&forced_log).is_ok_and(|t| t.contains("recorder ready"))
    });
    run.signal(forced, libc::SIGTERM);
    run.wait_ok(forced);
    assert!(
        !dir.join("ovw.b.3.skyc").exists(),
        "--force left the old segment"
    );
    for party in ["a", "b"] {
        let data = std::fs::read(dir.join(format!("ovw.{party}.skyc"))).unwrap();
        let rec = native::Recording::open(&data, native::Recovery::Strict).unwrap();
        assert_eq!(rec.header.run, run.id, "party {party}");
        assert_eq!(rec.header.party, party);
        assert!(rec.chunks.is_empty(), "party {party}: no source ran");
    }
    for (name, bytes) in &others {
        assert_eq!(std::fs::read(dir.join(name)).unwrap(), *bytes, "{name}");
    }
    let report = read_json(&run.dir.join("recorder.json"));
    assert_eq!(report["status"], "ok", "{report}");
    assert_eq!(report["stopped"], "signal", "{report}");
    assert_eq!(report["streams"].as_array().unwrap().len(), 4, "{report}");
    assert!(run.leftovers().is_empty());
}

/// A directory under `base` whose path is 4090 bytes long: it can be created, but no file in
/// it with a name of 6 bytes or more can (Linux's PATH_MAX is 4096 with the NUL). The tests
/// run as root on CI, where no permission bit stops a create.
fn dir_too_deep_for_files(base: &Path) -> PathBuf {
    const LEN: usize = 4090;
    let mut dir = base.to_path_buf();
    while path_str(&dir).len() < LEN {
        let room = LEN - path_str(&dir).len() - 1;
        dir.push("d".repeat(room.min(200)));
    }
    assert_eq!(path_str(&dir).len(), LEN);
    dir
}

#[test]
fn a_recorder_that_cannot_create_its_files_fails_before_it_subscribes() {
    let link = "fail";
    let mut run = Run::new("nocreate", &[link], DEADLINE);
    let dir = dir_too_deep_for_files(&run.dir);
    let r = run.spawn(
        "recorder",
        "skyclock-recorder",
        &recorder_args(&run, link, &dir, &[]),
    );
    let status = run.wait(r);
    assert!(!status.success());
    let text = log(&run, "recorder");
    assert!(
        text.contains("create ") && text.contains("/fail.a.skyc"),
        "the error names the file: {text}"
    );
    assert!(!text.contains("recorder ready"), "{text}");
    let report = read_json(&run.dir.join("recorder.json"));
    assert_eq!(report["status"], "failed", "{report}");
    assert!(
        report["error"].as_str().unwrap().contains("/fail.a.skyc"),
        "{report}"
    );
    // It never subscribed: no stream, no file, and nothing of the run left in iceoryx2.
    assert_eq!(report["subscribed"], false, "{report}");
    assert_eq!(report["streams"].as_array().unwrap().len(), 0, "{report}");
    assert_eq!(report["files"].as_array().unwrap().len(), 0, "{report}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    assert!(run.leftovers().is_empty());
}

#[test]
fn the_replay_drops_a1_events_flagged_as_rollovers_unless_kept() {
    let link = "flg";
    // 1000 events 1 us apart: even ones on channel 0 (local), odd ones on channel 1 (remote);
    // every fourth event flagged as a rollover (250 of them, on channel 0).
    let mut bytes = Vec::new();
    for k in 0..1000u64 {
        let t = (1_000_000 + k * 1_000_000) * 256 / 1000;
        let flag = if k % 4 == 0 { 0x10 } else { 0 };
        bytes.extend(((t << 10) | flag | (1 << (k % 2))).to_le_bytes());
    }
    for (keep, tags) in [(false, 750), (true, 1000)] {
        let mut run = Run::new("flg", &[link], DEADLINE);
        let file = run.dir.join("tags.a1");
        std::fs::write(&file, &bytes).unwrap();
        let report = run.dir.join("replay.json");
        let mut args = strings(&[
            "--run-id",
            &run.id,
            "--speed",
            "max",
            "--expect-subscribers",
            "0",
            "--report",
            &path_str(&report),
        ]);
        if keep {
            args.push("--keep-flagged-a1".into());
        }
        args.push(format!("{}={link}:a:0,1", path_str(&file)));
        let r = run.spawn("replay", "skyclock-replay", &args);
        run.wait_ok(r);
        let v = read_json(&report);
        assert_eq!(v["tags"], tags, "--keep-flagged-a1 {keep}: {v}");
        let text = log(&run, "replay");
        let said = if keep {
            "250 a1 events flagged as rollovers read as detections"
        } else {
            "250 a1 events flagged as rollovers dropped"
        };
        assert!(text.contains(said), "{text}");
        assert!(run.leftovers().is_empty());
    }
}

/// At `--speed max` the replay waits for a busy correlator instead of discarding (issue 14):
/// with the correlator stopped (SIGSTOP) for 1.5 s mid-replay, the default deadline loses no
/// batch, while the paced default of 200 ms, given explicitly, does.
#[test]
fn the_replay_at_max_speed_waits_for_a_stopped_correlator() {
    let link = "flow";
    // 100 s of tags on two channels per party, 2e3/s each: 40 000 batches of 10 ms in all,
    // which take the replay seconds even at --speed max.
    let mut files = Vec::new();
    let dir = std::env::temp_dir().join(format!("skyclock-flow-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for party in ["a", "b"] {
        let mut tags = skyclock_timetags::TimeTags::default();
        for ch in [0u8, 1] {
            let v: Vec<u64> = (0..200_000u64)
                .map(|k| 1_000_000_000 + k * 500_000_000 + u64::from(ch) * 7)
                .collect();
            tags.channels.insert(ch, v);
        }
        let path = dir.join(format!("{party}.ptu"));
        let one_ps = std::num::NonZeroU32::new(1).unwrap();
        std::fs::write(&path, skyclock_timetags::ptu::write(&tags, one_ps).unwrap()).unwrap();
        files.push(format!("{}={link}:{party}:0,1", path_str(&path)));
    }
    for (deadline, lossless) in [(None, true), (Some("200"), false)] {
        let mut run = Run::new("flow", &[link], DEADLINE);
        let out = run.dir.join("out");
        std::fs::create_dir_all(&out).unwrap();
        let corr = strings(&[
            "--run-id",
            &run.id,
            "--links",
            link,
            "--out-dir",
            &path_str(&out),
            "--exit-when-idle",
            "--no-aux",
        ]);
        let c = run.spawn("correlator", "skyclock-correlator", &corr);
        let report = run.dir.join("replay.json");
        let published = run.dir.join("published.csv");
        let mut args = strings(&[
            "--run-id",
            &run.id,
            "--speed",
            "max",
            "--report",
            &path_str(&report),
            "--publish-log",
            &path_str(&published),
        ]);
        if let Some(ms) = deadline {
            args.extend(strings(&["--backpressure-deadline-ms", ms]));
        }
        args.extend(files.iter().cloned());
        let r = run.spawn("replay", "skyclock-replay", &args);
        // Stop the correlator once the replay is publishing.
        run.wait_until(
            &[(r, "replay"), (c, "correlator")],
            "published batches",
            || std::fs::read_to_string(&published).is_ok_and(|t| t.lines().count() > 100),
        );
        run.signal(c, libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(1500));
        run.signal(c, libc::SIGCONT);
        run.wait_ok(r);
        run.wait_ok(c);
        let v = read_json(&report);
        let discards = v["batch_discards"].as_u64().unwrap();
        if lossless {
            assert_eq!(discards, 0, "flow control at --speed max: {v}");
        } else {
            assert!(
                discards > 0,
                "a 200 ms deadline past a 1.5 s stop discards: {v}"
            );
        }
        assert!(run.leftovers().is_empty());
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Runs `scripts/replay ARGS` under a watchdog.
fn scripts_replay(args: &[&str]) -> Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/replay");
    let mut child = Command::new("bash")
        .arg(script)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run scripts/replay");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > DEADLINE {
            let _ = child.kill();
            panic!("scripts/replay {args:?} hung");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

#[test]
fn scripts_replay_takes_the_backpressure_deadline_and_prints_only_its_help() {
    let help = scripts_replay(&["--help"]);
    assert!(help.status.success());
    let text = String::from_utf8(help.stdout).unwrap();
    assert!(text.starts_with("Hardware in the loop:"), "{text}");
    for flag in ["--backpressure-deadline-ms MS", "--keep-flagged-a1"] {
        assert!(text.contains(flag), "--help lacks {flag}: {text}");
    }
    // The comment block only: it ends with its last line, and no line of the script follows.
    assert!(
        text.trim_end()
            .ends_with("then `scripts/replay DIR/*.skyc`."),
        "{text}"
    );
    assert!(
        !text.contains("lib.sh") && !text.contains("speed=real"),
        "{text}"
    );
    // The flags are parsed (they take their value), so the error is the missing input, before
    // anything is built or started.
    for args in [
        &["--backpressure-deadline-ms", "5000"][..],
        &["--keep-flagged-a1"],
    ] {
        let out = scripts_replay(args);
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("no INPUT given"), "{args:?}: {err}");
    }
}
