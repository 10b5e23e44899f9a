//! Hardware in the loop (issue 5): a live run recorded by `skyclock-recorder`, then replayed
//! by `skyclock-replay` into fresh correlators, at the original pace and as fast as possible.
//! The correlator's estimates are a function of the stream contents alone, and the recording
//! holds the link states, so the replays must reproduce the live estimates bit for bit (every
//! field of the estimates CSV; latencies are not in it).
//!
//! Also: a recorder killed by SIGKILL leaves files that read up to their last complete chunk,
//! and those chunks are exactly the batches the sources' publish logs list. And the same photons
//! as PTU files, which carry no link states, replay to the live estimates with a geometry
//! service's predictions, and are flagged as unpredicted without.

use std::path::Path;
use std::time::Duration;

use skyclock_tests::{read_csv, read_json, set_arg, LinkArgs, Run};
use skyclock_timetags::native::{ChunkKind, Recording, Recovery};

/// Bound on a run of a few seconds of sim time on a loaded 2-core machine.
const DEADLINE: Duration = Duration::from_secs(240);

fn recorder_args(run: &Run, link: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "--run-id",
        &run.id,
        "--links",
        link,
        "--out-dir",
        &out.display().to_string(),
        "--report",
        &out.join("recorder.json").display().to_string(),
        "--exit-when-idle",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// The live run's sources: real pace, and waiting for both subscribers (correlator and
/// recorder) before the first batch.
fn live_source(run: &Run, l: &LinkArgs, party: &str, deadline_ms: &str) -> Vec<String> {
    let mut a = l.source(run, party);
    set_arg(&mut a, "--speed", "real");
    set_arg(&mut a, "--expect-subscribers", "2");
    set_arg(&mut a, "--backpressure-deadline-ms", deadline_ms);
    a
}

/// Starts a live run of `l` with a recorder into `rec_dir`: recorder, correlator (into `out`),
/// geometry and both sources, which wait for both subscribers and discard for a subscriber
/// after `deadline_ms`. Returns [recorder, correlator, geometry, source a, source b].
fn start_recorded(
    run: &mut Run,
    l: &LinkArgs,
    out: &Path,
    rec_dir: &Path,
    recorder_extra: &[&str],
    deadline_ms: &str,
) -> [usize; 5] {
    std::fs::create_dir_all(out).unwrap();
    let rec_args = recorder_args(run, &l.link, rec_dir, recorder_extra);
    let rec = run.spawn("recorder", "skyclock-recorder", &rec_args);
    let c = run.spawn("correlator", "skyclock-correlator", &l.correlator(run, out));
    let mut geo = l.geometry(run);
    set_arg(&mut geo, "--expect-subscribers", "2");
    let g = run.spawn("geometry", "skyclock-geometry", &geo);
    let a_args = live_source(run, l, "a", deadline_ms);
    let a = run.spawn("source-a", "skyclock-source", &a_args);
    let b_args = live_source(run, l, "b", deadline_ms);
    let b = run.spawn("source-b", "skyclock-source", &b_args);
    [rec, c, g, a, b]
}

/// Replays `files` into a fresh correlator of a fresh run; returns the estimates CSV text.
fn replay(tag: &str, link: &str, files: &[String], speed: &str) -> String {
    replay_with(tag, link, files, &["--speed", speed], &[], None).0
}

/// As [`replay`], with extra replay and correlator arguments, and with a geometry service
/// predicting the link states of `predict` (for inputs that carry none). Returns the estimates
/// CSV text and the correlator's report.
fn replay_with(
    tag: &str,
    link: &str,
    files: &[String],
    replay_args: &[&str],
    corr_args: &[&str],
    predict: Option<&LinkArgs>,
) -> (String, serde_json::Value) {
    let mut run = Run::new(tag, &[link], DEADLINE);
    let geometry = predict.map(|l| {
        let args = l.geometry(&run);
        run.spawn("geometry", "skyclock-geometry", &args)
    });
    let out = run.dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    // The same correlator arguments as live: it uses the replayed link states as it used the
    // live ones, and exits when the replay is done.
    let corr = LinkArgs {
        link: link.into(),
        duration_s: 0.0,
        seed: 0,
    }
    .correlator(&run, &out);
    let corr: Vec<String> = corr
        .into_iter()
        .chain(corr_args.iter().map(|s| s.to_string()))
        .collect();
    let c = run.spawn("correlator", "skyclock-correlator", &corr);
    let mut args: Vec<String> = vec!["--run-id".into(), run.id.clone()];
    args.extend(replay_args.iter().map(|s| s.to_string()));
    args.extend([
        "--backpressure-deadline-ms".into(),
        "20000".into(),
        "--report".into(),
        out.join("replay.json").display().to_string(),
        "--pacing-hgrm".into(),
        out.join("pacing.hgrm").display().to_string(),
    ]);
    args.extend(files.iter().cloned());
    let r = run.spawn("replay", "skyclock-replay", &args);
    run.wait_ok(r);
    run.wait_ok(c);
    if let Some(g) = geometry {
        run.wait_ok(g);
    }
    let report = read_json(&out.join("replay.json"));
    assert_eq!(report["batch_discards"], 0, "{report}");
    assert_eq!(report["state_discards"], 0, "{report}");
    let left = run.leftovers();
    assert!(left.is_empty(), "stale resources: {left:?}");
    (
        std::fs::read_to_string(out.join(format!("estimates-{link}.csv"))).unwrap(),
        read_json(&out.join("report.json")),
    )
}

/// Writes the photons of native recordings as PicoQuant PTU T2 files (1 ps unit: exact) in
/// `dir`; returns the replay inputs `FILE=LINK:PARTY:LOCAL,REMOTE`.
fn as_ptu(files: &[String], link: &str, dir: &Path) -> Vec<String> {
    ["a", "b"]
        .iter()
        .zip(files)
        .map(|(party, f)| {
            let tags = skyclock_timetags::native::read(&std::fs::read(f).unwrap()).unwrap();
            let path = dir.join(format!("{party}.ptu"));
            let one_ps = std::num::NonZeroU32::new(1).unwrap();
            std::fs::write(&path, skyclock_timetags::ptu::write(&tags, one_ps).unwrap()).unwrap();
            format!("{}={link}:{party}:0,1", path.display())
        })
        .collect()
}

#[test]
fn a_recorded_run_replays_to_the_same_estimates_bit_for_bit() {
    let link = "hil";
    let l = LinkArgs {
        link: link.into(),
        duration_s: 3.0,
        seed: 11,
    };
    let mut run = Run::new("hil", &[link], DEADLINE);
    let out = run.dir.join("live");
    let rec_dir = run.dir.join("rec");
    let [rec, c, g, a, b] =
        start_recorded(&mut run, &l, &out, &rec_dir, &["--fsync", "chunk"], "20000");
    for i in [a, b, c, rec, g] {
        run.wait_ok(i);
    }
    let live = std::fs::read_to_string(out.join(format!("estimates-{link}.csv"))).unwrap();
    let rows = read_csv(&out.join(format!("estimates-{link}.csv")));
    let locked = rows.iter().filter(|r| r["status"] == "locked").count();
    assert!(
        locked >= 10,
        "{locked} locked estimates live of {}",
        rows.len()
    );
    let report = read_json(&out.join("report.json"));
    assert_eq!(report["links"][0]["batches_lost"], 0, "{report}");

    // The recording: every published batch, and the fsync policy applied per chunk.
    let rec_report = read_json(&rec_dir.join("recorder.json"));
    for f in rec_report["files"].as_array().unwrap() {
        assert_eq!(
            f["fsyncs"].as_u64().unwrap(),
            f["chunks"].as_u64().unwrap() + 1,
            "--fsync chunk: one fdatasync per chunk and one at exit: {f}"
        );
    }
    let published = |party: &str| read_csv(&run.dir.join(format!("published-{party}.csv")));
    let files: Vec<String> = ["a", "b"]
        .iter()
        .map(|p| {
            rec_dir
                .join(format!("{link}.{p}.skyc"))
                .display()
                .to_string()
        })
        .collect();
    for (party, file) in ["a", "b"].iter().zip(&files) {
        let data = std::fs::read(file).unwrap();
        let rec = Recording::open(&data, Recovery::Strict).unwrap();
        assert_eq!(rec.header.party, *party);
        let chunks = rec
            .chunks
            .iter()
            .filter(|c| c.kind == ChunkKind::Timestamps)
            .count();
        assert_eq!(chunks, published(party).len(), "party {party}");
        assert!(!rec.link_states().unwrap().is_empty());
        assert_eq!(rec.gaps().count(), 0);
    }

    let paced = replay("hilr", link, &files, "real");
    assert_eq!(
        paced, live,
        "the replay at the original pace gives the live estimates"
    );
    let fast = replay("hilm", link, &files, "max");
    assert_eq!(
        fast, live,
        "the replay at --speed max gives the live estimates"
    );
    // Two passes: the second is a restarted producer (a new epoch), so the correlator resets,
    // re-acquires on the same grid, and gives the live estimates once more.
    let (twice, _) = replay_with(
        "hill",
        link,
        &files,
        &["--speed", "max", "--loops", "2"],
        &[],
        None,
    );
    let rows_live: Vec<&str> = live.lines().skip(1).collect();
    let rows_twice: Vec<&str> = twice.lines().skip(1).collect();
    assert_eq!(
        rows_twice.len(),
        2 * rows_live.len(),
        "two passes of estimates"
    );
    assert_eq!(rows_twice[..rows_live.len()], rows_live[..]);
    assert_eq!(rows_twice[rows_live.len()..], rows_live[..]);

    // Foreign files (issue 17): the same photons as PTU files, which carry no link states.
    // With the predictions of a geometry service for the same scenario and link, the replay
    // gives the live estimates; without, the estimates lack the non-reciprocity correction of
    // the realistic profile, and the report says the link ran without predictions.
    let ptus = as_ptu(&files, link, &run.dir);
    let (predicted, report) = replay_with("hilp", link, &ptus, &["--speed", "max"], &[], Some(&l));
    assert_eq!(
        report["links"][0]["predictions"], "range_rate_and_nonreciprocity",
        "{report}"
    );
    let rows_predicted: Vec<&str> = predicted.lines().skip(1).collect();
    // A PTU input ends at its last photon, a native one at the recorded end edge: the last
    // interval may be missing.
    assert!(
        rows_predicted.len() + 1 >= rows_live.len(),
        "{} of {} intervals",
        rows_predicted.len(),
        rows_live.len()
    );
    assert_eq!(
        rows_predicted[..],
        rows_live[..rows_predicted.len()],
        "PTU files with predicted states give the live estimates"
    );
    let (unpredicted, report) = replay_with(
        "hiln",
        link,
        &ptus,
        &["--speed", "max"],
        &["--no-aux"],
        None,
    );
    assert_eq!(report["links"][0]["predictions"], "none", "{report}");
    assert_eq!(report["links"][0]["predicted_states"], 0, "{report}");
    let delta = |text: &str| -> Vec<f64> {
        let path = run.dir.join("tmp-estimates.csv");
        std::fs::write(&path, text).unwrap();
        read_csv(&path)
            .iter()
            .filter(|r| r["status"] == "locked")
            .map(|r| r["delta_ps"].parse().unwrap())
            .collect()
    };
    let (with, without) = (delta(&predicted), delta(&unpredicted));
    assert!(!without.is_empty());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    // The pass carries more than 100 ps of non-reciprocity (the physics test pins it); its
    // absence moves every estimate.
    assert!(
        (mean(&with) - mean(&without)).abs() > 100.0,
        "with predictions {} ps, without {} ps",
        mean(&with),
        mean(&without)
    );
}

#[test]
fn a_recording_killed_mid_run_reads_up_to_its_last_complete_chunk() {
    let link = "kil";
    let l = LinkArgs {
        link: link.into(),
        duration_s: 6.0,
        seed: 12,
    };
    let mut run = Run::new("kil", &[link], DEADLINE);
    let out = run.dir.join("live");
    let rec_dir = run.dir.join("rec");
    // A short deadline: once the recorder is dead, the sources go on after discarding for it.
    let [rec, c, g, a, b] = start_recorded(&mut run, &l, &out, &rec_dir, &[], "500");
    let file_b = rec_dir.join(format!("{link}.b.skyc"));
    let needed = [(rec, "recorder"), (a, "source-a"), (b, "source-b")];
    run.wait_until(&needed, "a recording of 1 MB", || {
        std::fs::metadata(&file_b).is_ok_and(|m| m.len() > 1 << 20)
    });
    run.signal(rec, libc::SIGKILL);
    run.wait(rec);
    for i in [a, b, c, g] {
        run.wait_ok(i);
    }
    let published = read_csv(&run.dir.join("published-b.csv"));
    let data = std::fs::read(&file_b).unwrap();
    let recording = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
    let chunks: Vec<_> = recording
        .chunks
        .iter()
        .enumerate()
        .filter(|(_, c)| c.kind == ChunkKind::Timestamps)
        .collect();
    assert!(!chunks.is_empty());
    assert!(
        chunks.len() < published.len(),
        "killed mid-run: {} of {} batches",
        chunks.len(),
        published.len()
    );
    // The chunks read are the batches published, in order, each intact.
    let mut per_channel = std::collections::BTreeMap::<String, Vec<_>>::new();
    for row in &published {
        per_channel
            .entry(row["channel"].clone())
            .or_default()
            .push(row);
    }
    let mut seen = std::collections::BTreeMap::<u8, usize>::new();
    for (i, c) in chunks {
        let name = if c.channel == 0 { "local" } else { "remote" };
        let k = seen.entry(c.channel).or_default();
        let row = per_channel[name][*k];
        *k += 1;
        assert_eq!(c.span.seq_first.to_string(), row["sequence"]);
        assert_eq!(c.count.to_string(), row["count"]);
        let times = recording.timestamps(i).unwrap();
        if let (Some(f), Some(l)) = (times.first(), times.last()) {
            assert_eq!(f.to_string(), row["first_ps"]);
            assert_eq!(l.to_string(), row["last_ps"]);
        }
    }
    // Strictly, the file is either whole up to a chunk boundary or reported truncated.
    match &recording.tail {
        Some(t) => assert!(Recording::open(&data, Recovery::Strict).is_err(), "{t:?}"),
        None => assert!(Recording::open(&data, Recovery::Strict).is_ok()),
    }
}
