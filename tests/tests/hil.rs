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

/// SplitMix64: the generator's own random numbers (independent of the emulator's).
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// An independent two-way link as two a1 files' bytes (party a, party b; channel 0 local,
/// 1 remote), written as S-Fifteen's `readevents` streams them: static, light time `light_ps`,
/// B's clock `delta_ps` ahead of A's, `rate` pairs/s each way over `duration_s`, each photon
/// with a detector jitter uniform over +-`jitter_ps`, and uncorrelated counts on every channel.
fn two_way_a1(light_ps: u64, delta_ps: u64, rate: f64, duration_s: f64) -> [Vec<u8>; 2] {
    let mut rng = 0x5EED_0014u64;
    let uniform = |rng: &mut u64| (splitmix(rng) >> 11) as f64 / (1u64 << 53) as f64;
    let jitter_ps = 150.0;
    // Events per party: (time_ps on its clock, channel).
    let mut events: [Vec<(u64, u64)>; 2] = [Vec::new(), Vec::new()];
    let start_ps = 2_000_000_000_000u64;
    let end_ps = start_ps + (duration_s * 1e12) as u64;
    for from in 0..2 {
        let mut t = start_ps as f64;
        loop {
            t += -(1.0 - uniform(&mut rng)).ln() / rate * 1e12;
            if t >= end_ps as f64 {
                break;
            }
            let jit = |rng: &mut u64| ((uniform(rng) * 2.0 - 1.0) * jitter_ps) as i64;
            let emit = t as u64;
            let arrive = emit + light_ps;
            // A's clock is true time, B's is true time + delta.
            let (local, remote) = if from == 0 {
                (emit, arrive + delta_ps)
            } else {
                (emit + delta_ps, arrive)
            };
            events[from].push((local.saturating_add_signed(jit(&mut rng)), 0));
            events[1 - from].push((remote.saturating_add_signed(jit(&mut rng)), 1));
        }
        // Background counts, a fifth of the pair rate on each channel.
        for ch in 0..2 {
            let mut t = start_ps as f64;
            loop {
                t += -(1.0 - uniform(&mut rng)).ln() / (rate / 5.0) * 1e12;
                if t >= end_ps as f64 {
                    break;
                }
                events[from].push((t as u64, ch));
            }
        }
    }
    events.map(|mut ev| {
        ev.sort();
        let mut bytes = Vec::with_capacity(ev.len() * 8);
        for (t, ch) in ev {
            let units = skyclock_timetags::a1::ps_to_t(t).unwrap();
            bytes.extend(((units << 10) | (1 << ch)).to_le_bytes());
        }
        bytes
    })
}

/// Live ingest (issue 14): the same a1 bytes, once replayed as files and once written into
/// two named pipes by a generator process at a controlled pace (reads of 4 093 bytes, which cut
/// events in two, a millisecond apart), give the correlator the same estimates, field for
/// field; nothing is dropped or malformed, every byte arrives, and the arrival-to-publish
/// latency histogram is written. The estimates find the generator's delta.
#[test]
fn a_live_stream_through_a_named_pipe_gives_the_estimates_of_its_file() {
    let link = "live";
    let delta_ps = 3_000_000u64;
    let bytes = two_way_a1(1_500_000_000, delta_ps, 2e5, 3.0);
    let dir = std::env::temp_dir().join(format!("skyclock-live-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    let files: Vec<String> = ["a", "b"]
        .iter()
        .zip(&bytes)
        .map(|(party, b)| {
            let path = dir.join(format!("{party}.a1"));
            std::fs::write(&path, b).unwrap();
            format!("{}={link}:{party}:0,1", path.display())
        })
        .collect();
    // No link states come with a1 streams: the correlator runs without (--no-aux).
    let (from_files, _) = replay_with(
        "livef",
        link,
        &files,
        &["--speed", "max", "--from", "a1"],
        &["--no-aux"],
        None,
    );

    let mut run = Run::new("livep", &[link], DEADLINE);
    let (c, out) = spawn_correlator(&mut run, link, &["--no-aux"]);
    let mut inputs = Vec::new();
    let mut fifos = Vec::new();
    for party in ["a", "b"] {
        let fifo = run.dir.join(format!("{party}.pipe"));
        let c_path = std::ffi::CString::new(fifo.display().to_string()).unwrap();
        // SAFETY: mkfifo(3) on a NUL-terminated path in the run's own directory.
        assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
        inputs.push(format!("{}={link}:{party}:0,1", fifo.display()));
        fifos.push(fifo);
    }
    let report = out.join("ingest.json");
    let hgrm = out.join("ingest-latency.hgrm");
    let hgrm_path = hgrm.display().to_string();
    let ingest = spawn_ingest(
        &mut run,
        &report,
        &["--from", "a1", "--latency-hgrm", &hgrm_path],
        &inputs,
    );
    // The generator: a separate process writing each file into its pipe in reads of 4 093
    // bytes, one every millisecond (about 4 MB/s per party: the link's 2.4e5 tags/s need
    // 1.9 MB/s), both parties interleaved.
    let script = "import sys, time\n\
        data = [open(p, 'rb').read() for p in sys.argv[1:3]]\n\
        pipes = [open(p, 'wb', buffering=0) for p in sys.argv[3:5]]\n\
        n = 4093\n\
        for i in range(0, max(len(d) for d in data), n):\n\
        \x20   for d, p in zip(data, pipes):\n\
        \x20       if i < len(d):\n\
        \x20           p.write(d[i:i + n])\n\
        \x20   time.sleep(0.001)\n";
    let mut gen_args = vec!["-c".to_string(), script.to_string()];
    gen_args.extend(["a", "b"].map(|p| dir.join(format!("{p}.a1")).display().to_string()));
    gen_args.extend(fifos.iter().map(|f| f.display().to_string()));
    let g = run.spawn_program("generator", Path::new("python3"), &gen_args);
    run.wait_ok(g);
    run.wait_ok(ingest);
    run.wait_ok(c);
    let live = std::fs::read_to_string(out.join(format!("estimates-{link}.csv"))).unwrap();
    let v = read_json(&report);
    for (inp, b) in v["inputs"].as_array().unwrap().iter().zip(&bytes) {
        assert_eq!(inp["bytes"], b.len(), "{inp}");
        assert_eq!(inp["streams"], 1, "{inp}");
        for k in [
            "malformed",
            "unmapped",
            "dropped_buffer_full",
            "late",
            "truncated_streams",
        ] {
            assert_eq!(inp[k], 0, "{k}: {inp}");
        }
        assert_eq!(inp["tags_published"], b.len() / 8, "{inp}");
    }
    assert_eq!(v["discards"], 0, "{v}");
    let lat = &v["latency_arrival_to_publish_ns"];
    assert_eq!(lat["count"], (bytes[0].len() + bytes[1].len()) / 8, "{v}");
    assert!(std::fs::read_to_string(&hgrm)
        .unwrap()
        .contains("Percentile"));
    assert_eq!(live, from_files, "live ingest and file replay differ");
    // And the estimates are right: the locked ones find delta within their sigmas.
    let rows = read_csv(&out.join(format!("estimates-{link}.csv")));
    let locked: Vec<_> = rows.iter().filter(|r| r["status"] == "locked").collect();
    assert!(
        locked.len() >= 15,
        "{} locked of {}",
        locked.len(),
        rows.len()
    );
    for r in &locked {
        let est: f64 = r["delta_ps"].parse().unwrap();
        let sigma: f64 = r["sigma_ps"].parse().unwrap();
        assert!(
            (est - delta_ps as f64).abs() < 5.0 * sigma,
            "delta {est} +- {sigma} against {delta_ps}"
        );
    }
    assert!(run.leftovers().is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

/// Spawns a correlator of `link` into `<run>/out` with the live run's arguments and `extra`;
/// returns it and the directory.
fn spawn_correlator(run: &mut Run, link: &str, extra: &[&str]) -> (usize, std::path::PathBuf) {
    let out = run.dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let mut corr = LinkArgs {
        link: link.into(),
        duration_s: 0.0,
        seed: 0,
    }
    .correlator(run, &out);
    corr.extend(extra.iter().map(|s| s.to_string()));
    (run.spawn("correlator", "skyclock-correlator", &corr), out)
}

/// Spawns the live ingest (`skyclock-replay --live`) of `inputs` in `run` with `flags`,
/// writing its report to `report`.
fn spawn_ingest(run: &mut Run, report: &Path, flags: &[&str], inputs: &[String]) -> usize {
    let mut args: Vec<String> = vec!["--run-id".into(), run.id.clone(), "--live".into()];
    args.extend(flags.iter().map(|s| s.to_string()));
    args.extend(["--report".into(), report.display().to_string()]);
    args.extend(inputs.iter().cloned());
    run.spawn("ingest", "skyclock-replay", &args)
}

/// A free TCP port on the loopback: bound, read, and released for the ingest.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Connects to the ingest listening on `port`, retrying until it listens (the run's watchdog
/// bounds the wait).
fn connect(port: u16) -> std::net::TcpStream {
    loop {
        match std::net::TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => return s,
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// Live ingest of a stream that misbehaves (issue 14), over TCP with `--restart`: the first
/// connection sends a malformed line and ends inside a line, the second is a new stream. The
/// malformed line and the cut one are reported with their byte offsets and counted, the good
/// lines are all published, each connection is an epoch whose batches are numbered from 0,
/// and a SIGTERM publishes what is pending and writes the report.
#[test]
fn a_live_stream_that_breaks_and_restarts_is_counted_and_starts_a_new_epoch() {
    use std::io::Write as _;
    let link = "brk";
    let mut run = Run::new("livebrk", &[link], DEADLINE);
    let port = free_port();
    let report = run.dir.join("ingest.json");
    let log = run.dir.join("published.csv");
    let ingest = spawn_ingest(
        &mut run,
        &report,
        &[
            "--restart",
            "--from",
            "csv",
            "--expect-subscribers",
            "0",
            "--quiet-ms",
            "20",
            "--publish-log",
            &log.display().to_string(),
        ],
        &[format!("listen:127.0.0.1:{port}={link}:a:0,1")],
    );
    let connect = || connect(port);
    // Stream 1: 3 good lines, a malformed one (byte 35), one more good, then a line cut at
    // byte 46.
    let first = "channel,timestamp_ps\n0,1000\n1,2000\n0,x\n0,3000\n1,40";
    connect().write_all(first.as_bytes()).unwrap();
    // Stream 2: two lines.
    let rows = |path: &Path| read_csv(path).len();
    run.wait_until(&[(ingest, "ingest")], "the first stream's batches", || {
        log.exists() && rows(&log) >= 2
    });
    connect().write_all(b"0,500\n1,600\n").unwrap();
    run.wait_until(&[(ingest, "ingest")], "the second stream's batches", || {
        rows(&log) >= 4
    });
    run.signal(ingest, libc::SIGTERM);
    run.wait_ok(ingest);
    let v = read_json(&report);
    let inp = &v["inputs"][0];
    assert_eq!(inp["streams"], 2, "{inp}");
    assert_eq!(inp["malformed"], 1, "{inp}");
    assert_eq!(inp["truncated_streams"], 1, "{inp}");
    assert_eq!(inp["tags_published"], 5, "{inp}");
    assert_eq!(inp["bytes"], first.len() + 12, "{inp}");
    let text = std::fs::read_to_string(run.dir.join("ingest.log")).unwrap();
    assert!(text.contains("bad CSV line 4 at byte 35"), "{text}");
    assert!(text.contains("truncated at byte 46"), "{text}");
    // Two epochs, each numbered from 0 on both channels, with every good tag.
    let published = read_csv(&log);
    let epochs: std::collections::BTreeSet<&str> =
        published.iter().map(|r| r["epoch"].as_str()).collect();
    assert_eq!(epochs.len(), 2, "{published:?}");
    for e in &epochs {
        for ch in ["local", "remote"] {
            let first_seq = published
                .iter()
                .find(|r| r["epoch"] == *e && r["channel"] == ch)
                .map(|r| r["sequence"].clone());
            assert_eq!(first_seq.as_deref(), Some("0"), "{e} {ch}: {published:?}");
        }
    }
    let count: usize = published
        .iter()
        .map(|r| r["count"].parse::<usize>().unwrap())
        .sum();
    assert_eq!(count, 5);
    assert!(run.leftovers().is_empty());
}

/// Back-pressure of the live ingest (issue 14): with the correlator stopped (SIGSTOP), the
/// publisher waits, the reader goes on reading the tagger's stream into a buffer of
/// `--max-buffer-tags`, and drops, counted, what does not fit; every tag sent is either
/// published or counted as dropped, and none is discarded on the wire.
#[test]
fn a_live_ingest_behind_a_stopped_correlator_buffers_to_its_bound_and_counts_the_rest() {
    use std::io::Write as _;
    let link = "bp";
    let mut run = Run::new("livebp", &[link], DEADLINE);
    // Party b never comes: the correlator gives up on its streams soon.
    let (c, _) = spawn_correlator(&mut run, link, &["--idle-grace-s", "2"]);
    let port = free_port();
    let report = run.dir.join("ingest.json");
    let ingest = spawn_ingest(
        &mut run,
        &report,
        &["--from", "csv", "--max-buffer-tags", "20000"],
        &[format!("listen:127.0.0.1:{port}={link}:a:0,1")],
    );
    let mut stream = connect(port);
    run.signal(c, libc::SIGSTOP);
    // 200 000 tags 10 us apart on two channels: 2 s of the tagger's time, 200 batches.
    let lines = 200_000u64;
    let mut text = String::from("channel,timestamp_ps\n");
    for k in 0..lines {
        text.push_str(&format!(
            "{},{}\n",
            k % 2,
            1_000_000_000_000 + k * 10_000_000
        ));
    }
    stream.write_all(text.as_bytes()).unwrap();
    drop(stream);
    std::thread::sleep(Duration::from_millis(1500));
    run.signal(c, libc::SIGCONT);
    run.wait_ok(ingest);
    run.wait_ok(c);
    let v = read_json(&report);
    let inp = &v["inputs"][0];
    let published = inp["tags_published"].as_u64().unwrap();
    let dropped = inp["dropped_buffer_full"].as_u64().unwrap();
    assert!(dropped > 0 && published >= 20_000, "{inp}");
    assert_eq!(published + dropped, lines, "{inp}");
    assert_eq!(v["discards"], 0, "{v}");
    let log = std::fs::read_to_string(run.dir.join("ingest.log")).unwrap();
    assert!(log.contains("--max-buffer-tags 20000"), "{log}");
    assert!(run.leftovers().is_empty());
}

/// Live ingest of a file that is still growing (`--follow`, issue 14): lines appended in two
/// writes, the second finishing a line the first cut, are all published; a file cut shorter
/// starts a new stream (a new epoch); a SIGTERM ends the ingest with its report.
#[test]
fn a_growing_file_is_followed_and_a_truncated_one_is_a_new_stream() {
    use std::io::Write as _;
    let link = "fol";
    let mut run = Run::new("livefol", &[link], DEADLINE);
    let file = run.dir.join("tags.csv");
    std::fs::write(&file, "channel,timestamp_ps\n0,1000\n1,20").unwrap();
    let report = run.dir.join("ingest.json");
    let log = run.dir.join("published.csv");
    let ingest = spawn_ingest(
        &mut run,
        &report,
        &[
            "--follow",
            "--from",
            "csv",
            "--expect-subscribers",
            "0",
            "--quiet-ms",
            "20",
            "--publish-log",
            &log.display().to_string(),
        ],
        &[format!("{}={link}:a:0,1", file.display())],
    );
    let published = |log: &Path| -> usize {
        if !log.exists() {
            return 0;
        }
        read_csv(log)
            .iter()
            .map(|r| r["count"].parse::<usize>().unwrap())
            .sum()
    };
    run.wait_until(&[(ingest, "ingest")], "the first tag", || {
        published(&log) >= 1
    });
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&file)
        .unwrap();
    f.write_all(b"00\n0,3000\n").unwrap();
    drop(f);
    run.wait_until(&[(ingest, "ingest")], "the appended tags", || {
        published(&log) >= 3
    });
    // Cut shorter: a new stream from its first byte.
    std::fs::write(&file, "0,500\n").unwrap();
    run.wait_until(&[(ingest, "ingest")], "the new stream's tag", || {
        published(&log) >= 4
    });
    run.signal(ingest, libc::SIGTERM);
    run.wait_ok(ingest);
    let v = read_json(&report);
    let inp = &v["inputs"][0];
    assert_eq!(inp["streams"], 2, "{inp}");
    assert_eq!(inp["tags_published"], 4, "{inp}");
    assert_eq!(inp["malformed"], 0, "{inp}");
    assert_eq!(v["stopped_by_signal"], true, "{v}");
    let epochs: std::collections::BTreeSet<String> =
        read_csv(&log).iter().map(|r| r["epoch"].clone()).collect();
    assert_eq!(epochs.len(), 2);
    assert!(run.leftovers().is_empty());
}

/// `--on-malformed stop` (issue 14): the ingest publishes the good tags it read, stops at the
/// malformed record with its offset, writes its report and fails; a time within two batches of
/// 2^64 ps is malformed too (no batch edge could follow it).
#[test]
fn a_malformed_record_stops_the_ingest_when_asked_and_it_fails_with_a_report() {
    let link = "stp";
    let mut run = Run::new("livestp", &[link], DEADLINE);
    let file = run.dir.join("tags.csv");
    std::fs::write(&file, "0,100\n0,x\n0,200\n1,18446744073709551615\n").unwrap();
    let report = run.dir.join("ingest.json");
    let ingest = spawn_ingest(
        &mut run,
        &report,
        &[
            "--from",
            "csv",
            "--on-malformed",
            "stop",
            "--expect-subscribers",
            "0",
        ],
        &[format!("{}={link}:a:0,1", file.display())],
    );
    let status = run.wait(ingest);
    assert!(!status.success(), "the ingest must fail");
    let log = std::fs::read_to_string(run.dir.join("ingest.log")).unwrap();
    assert!(log.contains("bad CSV line 2 at byte 6"), "{log}");
    assert!(log.contains("within two batches of 2^64"), "{log}");
    let v = read_json(&report);
    let inp = &v["inputs"][0];
    assert_eq!(inp["malformed"], 2, "{inp}");
    assert_eq!(inp["tags_published"], 2, "{inp}");
    assert!(
        inp["error"]
            .as_str()
            .unwrap()
            .contains("--on-malformed stop"),
        "{inp}"
    );
    assert!(run.leftovers().is_empty());
}
