//! Process-level fault tests of the pipeline (issue 4, integration tests 2 and 3): the real
//! binaries over iceoryx2, each run namespaced, watched and cleaned up (see `skyclock_tests`).
//!
//! The sources run at `--speed real`, so that a fault acts while they run, at a modest pair
//! rate and for a few seconds of sim time. The ground truth of loss is the sources' publish
//! logs: every batch a source published is a row (epoch, sequence, channel, discards).
//! No assertion is timed: every wait is on a condition, bounded by the run's watchdog, and
//! fails with a message when a process it needs has stopped.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use skyclock_tests::{read_csv, read_json, set_arg, LinkArgs, Run};
use skyclock_wire::ports::{create_node, message_subscriber, open_message_service, Ipc};
use skyclock_wire::qos::PubSubQos;
use skyclock_wire::{names, LinkId, RunId, SyncEstimateMsg, SyncStatus};

/// Bound on one run of a few seconds of sim time on a loaded 2-core machine.
const DEADLINE: Duration = Duration::from_secs(120);
/// Pairs/s of each party: enough to lock within an acquisition span, light on the CPU.
const RATE_HZ: &str = "2e6";
/// The batch streams of a link, as the report and the publish logs name them.
const STREAMS: [(&str, &str); 4] = [
    ("a", "local"),
    ("a", "remote"),
    ("b", "local"),
    ("b", "remote"),
];

/// The arguments of `party`'s source at real speed, logging to `log`, with a backpressure
/// deadline of `deadline_ms`.
fn source_args(run: &Run, l: &LinkArgs, party: &str, log: &Path, deadline_ms: u64) -> Vec<String> {
    let mut a = l.source(run, party);
    set_arg(&mut a, "--speed", "real");
    set_arg(&mut a, "--rate-hz", RATE_HZ);
    set_arg(
        &mut a,
        "--backpressure-deadline-ms",
        &deadline_ms.to_string(),
    );
    set_arg(&mut a, "--publish-log", &log.display().to_string());
    a
}

/// The geometry arguments at real speed: the states come `--lead-s` ahead of sim time, so a
/// correlator that starts late still gets the states of what it will correlate.
fn geometry_args(run: &Run, l: &LinkArgs) -> Vec<String> {
    let mut a = l.geometry(run);
    set_arg(&mut a, "--speed", "real");
    a
}

/// A live view of a link's estimates, from the test process: the correlator's estimate CSV is
/// buffered, its estimate service is not.
struct Estimates {
    _node: Node<Ipc>,
    subscriber: Subscriber<Ipc, SyncEstimateMsg, ()>,
    /// Locked estimates seen.
    locked: u64,
}

impl Estimates {
    fn new(run: &Run, link: &str) -> Estimates {
        let node = create_node(
            &format!("skyclock-test-estimates-{}", run.id),
            SignalHandlingMode::Disabled,
        )
        .unwrap();
        let name =
            names::estimates(&RunId::new(&run.id).unwrap(), &LinkId::new(link).unwrap()).unwrap();
        let svc =
            open_message_service::<SyncEstimateMsg>(&node, &name, &PubSubQos::ESTIMATE).unwrap();
        let subscriber = message_subscriber(&svc, &PubSubQos::ESTIMATE).unwrap();
        Estimates {
            _node: node,
            subscriber,
            locked: 0,
        }
    }

    /// Takes every estimate waiting; returns the locked ones seen so far.
    fn locked(&mut self) -> u64 {
        while let Some(m) = self.subscriber.receive().expect("receive an estimate") {
            self.locked += u64::from(m.payload().status() == Ok(SyncStatus::Locked));
        }
        self.locked
    }
}

/// One published batch, from a publish log.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Published {
    epoch: u64,
    sequence: u64,
    channel: String,
    discards: u64,
}

/// The rows of a publish log; an absent file is no rows yet. A partly written last line (the
/// source is running) is skipped.
fn published(path: &Path) -> Vec<Published> {
    if !path.exists() {
        return Vec::new();
    }
    read_csv(path)
        .iter()
        .filter_map(|r| {
            Some(Published {
                epoch: r.get("epoch")?.parse().ok()?,
                sequence: r.get("sequence")?.parse().ok()?,
                channel: r.get("channel")?.clone(),
                discards: r.get("discards")?.parse().ok()?,
            })
        })
        .collect()
}

/// The estimates of a CSV with status `locked`.
fn locked_rows(path: &Path) -> usize {
    if !path.exists() {
        return 0;
    }
    read_csv(path)
        .iter()
        .filter(|r| r.get("status").is_some_and(|s| s == "locked"))
        .count()
}

/// One stream's accounting in a correlator report.
#[derive(Debug)]
struct Reported {
    received: u64,
    lost: u64,
    epochs: u64,
    /// Every (epoch, sequence) of the reported gaps.
    missing: BTreeSet<(u64, u64)>,
}

fn reported(link: &serde_json::Value, party: &str, channel: &str) -> Reported {
    let s = link["streams"]
        .as_array()
        .expect("streams")
        .iter()
        .find(|s| s["party"] == party && s["channel"] == channel)
        .unwrap_or_else(|| panic!("no stream {party}/{channel} in {link}"));
    let gaps: Vec<_> = link["gaps"]
        .as_array()
        .expect("gaps")
        .iter()
        .filter(|g| g["party"] == party && g["channel"] == channel)
        .collect();
    assert!(
        gaps.len() < 1024,
        "more gaps than the report keeps ranges of"
    );
    let mut missing = BTreeSet::new();
    for g in gaps {
        let (e, first, last) = (
            g["epoch"].as_u64().unwrap(),
            g["first"].as_u64().unwrap(),
            g["last"].as_u64().unwrap(),
        );
        assert_eq!(g["count"].as_u64().unwrap(), last - first + 1, "{g}");
        missing.extend((first..=last).map(|q| (e, q)));
    }
    let r = Reported {
        received: s["received"].as_u64().unwrap(),
        lost: s["lost"].as_u64().unwrap(),
        epochs: s["epochs"].as_u64().unwrap(),
        missing,
    };
    assert_eq!(r.lost, r.missing.len() as u64, "{party}/{channel}: {link}");
    r
}

/// A channel's rows of publish logs, with every epoch's sequence numbers checked to run
/// 0, 1, 2, ... without a hole (the log is the ground truth only if it is complete).
fn channel_rows<'a>(logs: &'a [Vec<Published>], channel: &str) -> Vec<&'a Published> {
    let rows: Vec<&Published> = logs
        .iter()
        .flatten()
        .filter(|r| r.channel == channel)
        .collect();
    let mut next: BTreeMap<u64, u64> = BTreeMap::new();
    for r in &rows {
        let n = next.entry(r.epoch).or_insert(0);
        assert_eq!(r.sequence, *n, "publish log of {channel} skips: {r:?}");
        *n += 1;
    }
    rows
}

/// The correlator's estimates of a report's link after its last reset: the rows after the
/// last restart of the interval count (a new correlator numbers its intervals from 0).
fn locked_after_last_reset(csv: &Path) -> (usize, usize) {
    let rows = read_csv(csv);
    let mut start = 0;
    let mut prev: Option<u64> = None;
    for (i, r) in rows.iter().enumerate() {
        let k: u64 = r["interval"].parse().unwrap();
        if prev.is_some_and(|p| k <= p) {
            start = i;
        }
        prev = Some(k);
    }
    let after = &rows[start..];
    (
        after.iter().filter(|r| r["status"] == "locked").count(),
        after.len(),
    )
}

/// Paths of a run's outputs.
struct Paths {
    out: PathBuf,
    report: PathBuf,
    estimates: PathBuf,
}

fn paths(run: &Run, l: &LinkArgs, out: &str) -> Paths {
    let out = run.dir.join(out);
    std::fs::create_dir_all(&out).unwrap();
    Paths {
        report: out.join("report.json"),
        estimates: out.join(format!("estimates-{}.csv", l.link)),
        out,
    }
}

#[test]
fn kill_9_of_a_source_then_a_restart_recovers_and_every_lost_batch_is_counted() {
    let l = LinkArgs {
        link: "k9s".into(),
        duration_s: 6.0,
        seed: 21,
    };
    let mut run = Run::new("k9s", &["k9s"], DEADLINE);
    let p = paths(&run, &l, "out");
    let mut est = Estimates::new(&run, &l.link);
    let log_a1 = run.dir.join("published-a-1.csv");
    let log_a2 = run.dir.join("published-a-2.csv");
    let log_b = run.dir.join("published-b.csv");
    let c = run.spawn(
        "correlator",
        "skyclock-correlator",
        &l.correlator(&run, &p.out),
    );
    let g = run.spawn("geometry", "skyclock-geometry", &geometry_args(&run, &l));
    let a1 = run.spawn(
        "source-a-1",
        "skyclock-source",
        &source_args(&run, &l, "a", &log_a1, 20_000),
    );
    let b = run.spawn(
        "source-b",
        "skyclock-source",
        &source_args(&run, &l, "b", &log_b, 20_000),
    );
    let needed = [(c, "correlator"), (a1, "source a"), (b, "source b")];
    // Mid-run: once the link has locked.
    run.wait_until(&needed, "a first lock", || est.locked() >= 1);
    // Unread, the estimates would fill its buffer and hold up the correlator.
    drop(est);
    run.signal(a1, libc::SIGKILL);
    run.wait(a1);
    // The restart: a new process, so a new epoch, from the start of its plan.
    let a2 = run.spawn(
        "source-a-2",
        "skyclock-source",
        &source_args(&run, &l, "a", &log_a2, 20_000),
    );
    run.wait_ok(a2);
    run.wait_ok(b);
    run.wait_ok(c);
    run.wait_ok(g);

    let report = read_json(&p.report);
    let link = &report["links"][0];
    assert!(link["resets"].as_u64().unwrap() >= 1, "no reset: {link}");
    // Recovery: the correlator after the reset locks again, and its last estimate is locked.
    let (locked, after) = locked_after_last_reset(&p.estimates);
    assert!(
        locked >= 1,
        "no locked estimate after the reset ({after} estimates)"
    );
    assert_eq!(link["status"], "locked", "{link}");

    // The ground truth: what the publish logs say was published.
    let logs_a = [published(&log_a1), published(&log_a2)];
    let logs_b = [published(&log_b)];
    let epochs_a: BTreeSet<u64> = logs_a.iter().flatten().map(|r| r.epoch).collect();
    assert_eq!(epochs_a.len(), 2, "source a's two runs have two epochs");
    assert!(
        logs_a[0].len() < logs_a[1].len(),
        "the kill came after the killed source's last batch"
    );
    let mut total_lost = 0;
    for (party, channel) in STREAMS {
        let logs: &[Vec<Published>] = if party == "a" { &logs_a } else { &logs_b };
        let rows = channel_rows(logs, channel);
        let r = reported(link, party, channel);
        let expected_epochs = if party == "a" { 2 } else { 1 };
        assert_eq!(r.epochs, expected_epochs, "{party}/{channel}");
        let logged: BTreeSet<(u64, u64)> = rows.iter().map(|q| (q.epoch, q.sequence)).collect();
        // Every batch the correlator counts as lost was published (a killed source's
        // unpublished batches are no loss)...
        assert!(
            r.missing.is_subset(&logged),
            "{party}/{channel}: reported lost {:?} but never published",
            r.missing.difference(&logged).collect::<Vec<_>>()
        );
        // ... and every published batch was either received or counted lost. The one
        // exception a kill -9 allows: a batch sent just before the kill whose log line had
        // not been written yet (received, so no loss, but not in the log).
        let accounted = r.received + r.lost;
        let published = logged.len() as u64;
        let slack = u64::from(party == "a");
        assert!(
            accounted >= published && accounted <= published + slack,
            "{party}/{channel}: {} received + {} lost != {published} published \
             (the difference is uncounted loss)",
            r.received,
            r.lost
        );
        // With a generous deadline the sources discard nothing, so every loss is iceoryx2's
        // or the restart's, and counted above.
        assert!(rows.iter().all(|q| q.discards == 0), "{party}/{channel}");
        total_lost += r.lost;
    }
    assert_eq!(link["batches_lost"].as_u64().unwrap(), total_lost);
    run.cleanup();
    assert_eq!(run.leftovers(), Vec::<String>::new());
}

#[test]
fn sigstop_of_the_correlator_past_the_deadline_does_not_stall_the_sources_and_the_loss_is_exact() {
    let l = LinkArgs {
        link: "stp".into(),
        duration_s: 5.0,
        seed: 22,
    };
    let mut run = Run::new("stp", &["stp"], DEADLINE);
    let p = paths(&run, &l, "out");
    let mut est = Estimates::new(&run, &l.link);
    let logs = [
        run.dir.join("published-a.csv"),
        run.dir.join("published-b.csv"),
    ];
    let deadline_ms = 200;
    let c = run.spawn(
        "correlator",
        "skyclock-correlator",
        &l.correlator(&run, &p.out),
    );
    let g = run.spawn("geometry", "skyclock-geometry", &geometry_args(&run, &l));
    let a = run.spawn(
        "source-a",
        "skyclock-source",
        &source_args(&run, &l, "a", &logs[0], deadline_ms),
    );
    let b = run.spawn(
        "source-b",
        "skyclock-source",
        &source_args(&run, &l, "b", &logs[1], deadline_ms),
    );
    let needed = [(c, "correlator"), (a, "source a"), (b, "source b")];
    // Mid-run: once the link has locked.
    run.wait_until(&needed, "a first lock", || est.locked() >= 1);
    drop(est);
    run.signal(c, libc::SIGSTOP);
    let at_stop = logs.each_ref().map(|p| published(p).len());
    // Stopped past the deadline: both sources have discarded for the stopped correlator,
    // and still publish after that.
    let sources = [(a, "source a"), (b, "source b")];
    run.wait_until(&sources, "both sources to discard and go on", || {
        (0..2).all(|i| {
            let rows = published(&logs[i]);
            let first = rows.iter().position(|r| r.discards > 0);
            // Four more batches after the first discard: each one waited out the
            // deadline and went on.
            first.is_some_and(|f| rows.len() >= f + 4)
        })
    });
    for (i, log) in logs.iter().enumerate() {
        assert!(
            published(log).len() > at_stop[i],
            "{} did not grow during the stop",
            log.display()
        );
    }
    run.signal(c, libc::SIGCONT);
    run.wait_ok(a);
    run.wait_ok(b);
    run.wait_ok(c);
    run.wait_ok(g);

    let report = read_json(&p.report);
    let link = &report["links"][0];
    let logs = logs.each_ref().map(|p| vec![published(p)]);
    let mut total = 0;
    for (party, channel) in STREAMS {
        let rows = channel_rows(&logs[usize::from(party == "b")], channel);
        let r = reported(link, party, channel);
        assert_eq!(r.epochs, 1, "{party}/{channel}");
        assert!(
            rows.iter().all(|q| q.discards <= 1),
            "one subscriber: {party}/{channel}"
        );
        let discarded: BTreeSet<(u64, u64)> = rows
            .iter()
            .filter(|q| q.discards > 0)
            .map(|q| (q.epoch, q.sequence))
            .collect();
        // Exactly the batches the source discarded are reported lost, with their ranges...
        assert_eq!(
            r.missing, discarded,
            "{party}/{channel}: reported lost vs discarded in the publish log"
        );
        // ... and everything else was received.
        assert_eq!(
            r.received,
            (rows.len() - discarded.len()) as u64,
            "{party}/{channel}"
        );
        total += r.lost;
    }
    assert!(total > 0, "the stop past the deadline lost nothing");
    assert_eq!(link["batches_lost"].as_u64().unwrap(), total);
    run.cleanup();
    assert_eq!(run.leftovers(), Vec::<String>::new());
}

#[test]
fn kill_9_of_the_correlator_does_not_block_the_sources_and_a_new_one_resumes_the_estimates() {
    let l = LinkArgs {
        link: "k9c".into(),
        duration_s: 6.0,
        seed: 23,
    };
    let mut run = Run::new("k9c", &["k9c"], DEADLINE);
    let p1 = paths(&run, &l, "out-1");
    let p2 = paths(&run, &l, "out-2");
    let mut est = Estimates::new(&run, &l.link);
    let logs = [
        run.dir.join("published-a.csv"),
        run.dir.join("published-b.csv"),
    ];
    let c1 = run.spawn(
        "correlator-1",
        "skyclock-correlator",
        &l.correlator(&run, &p1.out),
    );
    let g = run.spawn("geometry", "skyclock-geometry", &geometry_args(&run, &l));
    let a = run.spawn(
        "source-a",
        "skyclock-source",
        &source_args(&run, &l, "a", &logs[0], 200),
    );
    let b = run.spawn(
        "source-b",
        "skyclock-source",
        &source_args(&run, &l, "b", &logs[1], 200),
    );
    let needed = [(c1, "correlator 1"), (a, "source a"), (b, "source b")];
    run.wait_until(&needed, "a first lock", || est.locked() >= 1);
    drop(est);
    run.signal(c1, libc::SIGKILL);
    run.wait(c1);
    // Not blocked: with no live subscriber, both sources keep publishing, well past what
    // the dead subscriber's buffer held (4 batches per stream).
    let at_kill = logs.each_ref().map(|p| published(p).len());
    let sources = [(a, "source a"), (b, "source b")];
    run.wait_until(&sources, "the sources to go on after the kill", || {
        (0..2).all(|i| published(&logs[i]).len() >= at_kill[i] + 20)
    });
    let c2 = run.spawn(
        "correlator-2",
        "skyclock-correlator",
        &l.correlator(&run, &p2.out),
    );
    run.wait_ok(a);
    run.wait_ok(b);
    run.wait_ok(c2);
    run.wait_ok(g);

    let report = read_json(&p2.report);
    let link = &report["links"][0];
    assert!(
        link["batches_received"].as_u64().unwrap() > 0,
        "the new correlator picked up no live stream: {link}"
    );
    assert!(
        locked_rows(&p2.estimates) >= 1,
        "the new correlator never locked: {link}"
    );
    assert_eq!(link["status"], "locked", "{link}");
    run.cleanup();
    assert_eq!(run.leftovers(), Vec::<String>::new());
}
