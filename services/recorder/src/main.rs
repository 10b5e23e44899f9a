//! `skyclock-recorder`: subscribes to the timestamp batches of a run's links and to the
//! predicted link states, and writes them as native `.skyc` files (docs/native-format.md): one
//! file per party of each link, `<out-dir>/<link>.<party>.skyc`, channel 0 the local detector and
//! channel 1 the remote one, each batch one timestamp chunk with its epoch and sequence number,
//! every sequence gap a gap chunk, and every link state in both files of its link.
//!
//! It joins before the sources start: the sources wait for their subscribers
//! (`--expect-subscribers`), so nothing is lost to a late join.
//!
//! # Durability (the fsync policy)
//!
//! Each chunk is handed to the kernel as soon as its batch arrives (two `write` calls, never
//! buffered in this process), so a recorder killed by any signal, SIGKILL included, leaves a
//! file that reads up to its last complete chunk (`Recovery::LastCompleteChunk`; a chunk
//! half-written at the kill is dropped and reported). What `--fsync` decides is what survives a
//! crash of the machine itself:
//! - `chunk`: `fdatasync` after every chunk; nothing acknowledged is lost, at a cost per batch;
//! - `periodic` (the default): `fdatasync` every `--fsync-interval-ms` (1000) and at exit; a
//!   machine crash loses at most that much;
//! - `never`: only at exit.
//!
//! The JSON report counts the fsyncs per file, so that the policy can be checked.
//!
//! # Earlier recordings, and failures
//!
//! The files are created before anything subscribes, and never over an earlier recording: when
//! `<out-dir>` already holds `<link>.<party>.skyc` or one of its segment files, the recorder
//! refuses to start and names the file, unless `--force`, which removes those files first (so
//! that `*.skyc` never mixes two runs). The report (`--report`) is written on every exit, an
//! error exit too: `status` is `failed` and `error` says what failed.
//!
//! # Time going backwards
//!
//! A producer restarted under a new epoch may start again earlier in time. A native file's
//! channels only go forward, so the recorder then closes that party's file and continues in a
//! new segment, `<link>.<party>.<n>.skyc` (n from 1), and says so.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, ValueEnum};
use iceoryx2::prelude::*;
use serde_json::{json, Value};
use skyclock_pipeline::convert::link_state_record;
use skyclock_pipeline::sequence::{Arrival, Gap, StreamSeq};
use skyclock_service::{iox, main_with, parse_link_ids, IdleWatch, RunSubscriptions};
use skyclock_timetags::native::{self, StreamSpan, TimestampChunk};
use skyclock_wire::ports::{create_node, Ipc};
use skyclock_wire::{names, BatchHeader, Channel, LinkId, LinkStateMsg, Party, RunId};
use tracing::{info, warn};

/// When the recorder asks the kernel to put its files on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Fsync {
    /// After every chunk.
    Chunk,
    /// Every --fsync-interval-ms, and at exit.
    Periodic,
    /// Only at exit.
    Never,
}

impl Fsync {
    fn name(self) -> &'static str {
        match self {
            Fsync::Chunk => "chunk",
            Fsync::Periodic => "periodic",
            Fsync::Never => "never",
        }
    }
}

/// Records a run's timestamp batches and link states as native .skyc files.
///
/// One file per party of each link: `<out-dir>/<link>.<party>.skyc`. Every batch is written the
/// moment it arrives, so a recorder killed even by SIGKILL leaves files readable up to their
/// last complete chunk. Sequence gaps are written into the file as gap chunks, and counted.
#[derive(Debug, Parser)]
#[command(version, about, long_about)]
struct Args {
    /// Run id: the namespace of every service name.
    #[arg(long)]
    run_id: String,
    /// Link ids to record, comma-separated or repeated.
    #[arg(long = "links", value_delimiter = ',', default_value = "ny-0-3")]
    links: Vec<String>,
    /// Directory of the recordings (created if missing).
    #[arg(long, default_value = ".")]
    out_dir: PathBuf,
    /// When to fdatasync the files: after every chunk, periodically, or only at exit. A kill
    /// of the recorder loses nothing written either way; this is about a crash of the machine.
    #[arg(long, value_enum, default_value_t = Fsync::Periodic)]
    fsync: Fsync,
    /// The period of `--fsync periodic`, ms.
    #[arg(long, default_value_t = 1000)]
    fsync_interval_ms: u64,
    /// JSON report written at exit: files, chunks, bytes, fsyncs, per-stream batches, gaps.
    /// Default: none.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Exit once every batch stream has had data and has no publisher left (the sources are
    /// done) and everything received is written.
    #[arg(long)]
    exit_when_idle: bool,
    /// With --exit-when-idle: how long a stream may go without any publisher, having had no
    /// data, before it is given up (a source that never started or died before its first
    /// batch), s.
    #[arg(long, default_value_t = 30.0)]
    idle_grace_s: f64,
    /// Replace an earlier recording of these links in --out-dir: remove its files
    /// `<link>.<party>.skyc` and their segments `<link>.<party>.<n>.skyc` first. Without it, the
    /// recorder refuses to start when any of them exists.
    #[arg(long)]
    force: bool,
}

/// One party's open recording.
struct PartyFile {
    link: LinkId,
    party: Party,
    run: RunId,
    out_dir: PathBuf,
    path: PathBuf,
    file: File,
    segment: u32,
    /// The last timestamp written per channel (local, remote), for the segment rule.
    last_ps: [Option<u64>; 2],
    bytes: u64,
    chunks: u64,
    fsyncs: u64,
    /// Every segment written, with its bytes.
    segments: Vec<(PathBuf, u64)>,
}

impl PartyFile {
    fn create(
        run: RunId,
        link: LinkId,
        party: Party,
        out_dir: &Path,
        policy: Fsync,
    ) -> Result<Self> {
        let path = out_dir.join(format!("{link}.{party}.skyc"));
        let file = create_new(&path)?;
        let mut f = PartyFile {
            link,
            party,
            run,
            out_dir: out_dir.to_owned(),
            path,
            file,
            segment: 0,
            last_ps: [None; 2],
            bytes: 0,
            chunks: 0,
            fsyncs: 0,
            segments: Vec::new(),
        };
        if let Err(e) = f.write_header(policy) {
            // A file without its header is no recording: it goes (best effort).
            let _ = std::fs::remove_file(&f.path);
            return Err(e);
        }
        Ok(f)
    }

    /// Closes the current file and starts the next segment.
    fn next_segment(&mut self, policy: Fsync) -> Result<()> {
        self.sync()?;
        self.segment += 1;
        self.path = self.out_dir.join(format!(
            "{}.{}.{}.skyc",
            self.link, self.party, self.segment
        ));
        self.file = create_new(&self.path)?;
        self.write_header(policy)
    }

    fn write_header(&mut self, policy: Fsync) -> Result<()> {
        let header = native::Header {
            run: self.run.to_string(),
            link: self.link.to_string(),
            party: self.party.name().to_owned(),
            channels: [
                (Channel::Local.code(), Channel::Local.name().to_owned()),
                (Channel::Remote.code(), Channel::Remote.name().to_owned()),
            ]
            .into(),
            resolution_ps: 0,
            clock: String::new(),
            extra: [
                (
                    "recorder".to_owned(),
                    format!("skyclock-recorder {}", env!("CARGO_PKG_VERSION")),
                ),
                ("fsync".to_owned(), policy.name().to_owned()),
                ("segment".to_owned(), self.segment.to_string()),
                (
                    "note".to_owned(),
                    "one timestamp chunk per received batch, with its sequence number and its \
                     end edge (end_ps)"
                        .to_owned(),
                ),
            ]
            .into(),
        };
        let mut bytes = Vec::new();
        native::encode_header(&header, &mut bytes)?;
        self.file
            .write_all(&bytes)
            .with_context(|| format!("write {}", self.path.display()))?;
        self.bytes = bytes.len() as u64;
        self.last_ps = [None; 2];
        self.segments.push((self.path.clone(), self.bytes));
        Ok(())
    }

    fn write(&mut self, parts: &[&[u8]], policy: Fsync) -> Result<()> {
        for p in parts {
            self.file
                .write_all(p)
                .with_context(|| format!("write {}", self.path.display()))?;
            self.bytes += p.len() as u64;
        }
        self.chunks += 1;
        if let Some(s) = self.segments.last_mut() {
            s.1 = self.bytes;
        }
        if policy == Fsync::Chunk {
            self.sync()?;
        }
        Ok(())
    }

    fn sync(&mut self) -> Result<()> {
        self.file
            .sync_data()
            .with_context(|| format!("fdatasync {}", self.path.display()))?;
        self.fsyncs += 1;
        Ok(())
    }

    fn write_gap(&mut self, channel: Channel, g: &Gap, policy: Fsync) -> Result<()> {
        let span = StreamSpan {
            epoch: g.epoch,
            seq_first: g.first,
            seq_last: g.last,
        };
        let mut bytes = Vec::new();
        native::encode_gap(channel.code(), span, &mut bytes)?;
        self.write(&[&bytes], policy)
    }

    fn write_batch(&mut self, h: &BatchHeader, tags: &[u64], policy: Fsync) -> Result<()> {
        let ch = usize::from(h.channel);
        if let (Some(&first), Some(last)) = (tags.first(), self.last_ps[ch]) {
            if first < last {
                // A restarted producer went back in time: a new segment keeps each file forward.
                warn!(
                    link = %self.link, party = %self.party, epoch = h.epoch,
                    "timestamps went back from {last} ps to {first} ps (a restarted producer); \
                     continuing in segment {}", self.segment + 1
                );
                self.next_segment(policy)?;
            }
        }
        let chunk = TimestampChunk {
            channel: h.channel,
            span: StreamSpan {
                epoch: h.epoch,
                seq_first: h.sequence,
                seq_last: h.sequence,
            },
            // The batch's declared end edge; a producer that declares none completes its stream
            // to its last tag + 1 (empty: 0, declares nothing).
            end_ps: h.complete_to_ps().unwrap_or(0),
            times_ps: tags,
        };
        let head = native::timestamp_chunk_header(&chunk)
            .with_context(|| format!("batch {} of {}/{}", h.sequence, self.party, h.channel))?;
        self.write(&[&head, &native::payload_bytes(tags)], policy)?;
        if let Some(&l) = tags.last() {
            self.last_ps[ch] = Some(l);
        }
        Ok(())
    }

    fn write_state(&mut self, m: &LinkStateMsg, policy: Fsync) -> Result<()> {
        let mut bytes = Vec::new();
        native::encode_link_states(&[link_state_record(m)], &mut bytes)?;
        self.write(&[&bytes], policy)
    }
}

/// Creates `path`, which must not exist (an earlier recording is never overwritten).
fn create_new(path: &Path) -> Result<File> {
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .with_context(|| format!("create {}", path.display()))
}

/// The files of an earlier recording of `link`'s `party` in `dir`: `<link>.<party>.skyc` and
/// its segments `<link>.<party>.<n>.skyc`, sorted. (Link ids hold no `.`, so no other link's
/// files match.)
fn earlier_files(dir: &Path, link: LinkId, party: Party) -> Result<Vec<PathBuf>> {
    let prefix = format!("{link}.{party}.");
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("list {}", dir.display()))? {
        let entry = entry.with_context(|| format!("list {}", dir.display()))?;
        let name = entry.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(&prefix)) else {
            continue;
        };
        // "skyc" (the file) or "<n>.skyc" (a segment).
        let segment = rest
            .strip_suffix(".skyc")
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
        if rest == "skyc" || segment {
            found.push(entry.path());
        }
    }
    found.sort();
    Ok(found)
}

/// Refuses an earlier recording of `links` in `dir`, or with `force` removes its files.
fn clear_earlier(dir: &Path, links: &[LinkId], force: bool) -> Result<()> {
    for &link in links {
        for party in [Party::A, Party::B] {
            let old = earlier_files(dir, link, party)?;
            let Some(first) = old.first() else {
                continue;
            };
            if !force {
                let names: Vec<String> = old
                    .iter()
                    .filter_map(|f| f.file_name()?.to_str().map(str::to_owned))
                    .collect();
                bail!(
                    "refusing to overwrite {}: an earlier recording of link {link}, party \
                     {party}, is there ({}); record into another --out-dir, or pass --force to \
                     remove it",
                    first.display(),
                    names.join(", ")
                );
            }
            for f in &old {
                std::fs::remove_file(f)
                    .with_context(|| format!("--force: cannot remove {}", f.display()))?;
                info!("--force: removed {} (an earlier recording)", f.display());
            }
        }
    }
    Ok(())
}

/// What the recorder counts of one batch stream.
#[derive(Default)]
struct StreamCount {
    seq: StreamSeq,
    tags: u64,
}

/// Everything the recorder holds.
struct Recorder {
    policy: Fsync,
    /// Per port of the run's subscriptions: the stream (link index, party, channel) and its
    /// counts. Empty until the recorder has subscribed.
    counts: Vec<(usize, Party, Channel, StreamCount)>,
    /// Per link: the files of A and B.
    files: Vec<[PartyFile; 2]>,
    link_ids: Vec<LinkId>,
    subscribed: bool,
    stop_reason: Option<&'static str>,
    states: u64,
    foreign_states: u64,
    foreign_batches: u64,
}

fn main() {
    main_with(|| run(Args::parse()));
}

/// Records, then prints the summary and writes the report whatever happened: a failure's
/// report says what failed.
fn run(args: Args) -> Result<()> {
    let mut rec = Recorder {
        policy: args.fsync,
        counts: Vec::new(),
        files: Vec::new(),
        link_ids: Vec::new(),
        subscribed: false,
        stop_reason: None,
        states: 0,
        foreign_states: 0,
        foreign_batches: 0,
    };
    let result = rec.record(&args);
    if result.is_err() {
        // Best effort: what was written still reaches the disk.
        for f in rec.files.iter_mut().flatten() {
            if let Err(se) = f.sync() {
                warn!("{se:#}");
            }
        }
    }
    rec.print_summary();
    let report = match &args.report {
        Some(p) => {
            let report = rec.report(&args, result.as_ref().err());
            serde_json::to_string_pretty(&report)
                .map_err(anyhow::Error::from)
                .and_then(|text| {
                    std::fs::write(p, text + "\n").with_context(|| format!("write {}", p.display()))
                })
                .map(|()| info!("report written to {}", p.display()))
        }
        None => Ok(()),
    };
    match (result, report) {
        (Err(e), Err(re)) => {
            warn!("{re:#}");
            Err(e)
        }
        (result, report) => result.and(report),
    }
}

impl Recorder {
    /// Creates the files (before anything subscribes, so that nothing waits for a recorder
    /// that cannot record), subscribes, and records until a signal or, with
    /// `--exit-when-idle`, until the sources are done.
    fn record(&mut self, args: &Args) -> Result<()> {
        let run_id = RunId::new(&args.run_id).context("--run-id")?;
        self.link_ids = parse_link_ids(&args.links)?;
        std::fs::create_dir_all(&args.out_dir)
            .with_context(|| format!("create {}", args.out_dir.display()))?;
        clear_earlier(&args.out_dir, &self.link_ids, args.force)?;
        self.files = create_files(run_id, &self.link_ids, &args.out_dir, args.fsync)?;
        let node = create_node(
            &names::node("skyclock-recorder", &run_id, &[])?,
            SignalHandlingMode::HandleTerminationRequests,
        )?;
        let subs = RunSubscriptions::open(&node, &run_id, &self.link_ids, true)?;
        self.subscribed = true;
        self.counts = subs
            .ports
            .iter()
            .map(|p| (p.link, p.party, p.channel, StreamCount::default()))
            .collect();
        self.receive_all(&subs)?;
        info!(
            run = %run_id, links = ?args.links, out_dir = %args.out_dir.display(),
            fsync = args.fsync.name(), "recorder ready"
        );
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(iox("create waitset"))?;
        let _guards = subs.attach(&waitset)?;
        let mut last_check = Instant::now();
        let mut last_sync = Instant::now();
        let fsync_every = Duration::from_millis(args.fsync_interval_ms.max(1));
        let mut stop_reason = "signal";
        let mut idle = IdleWatch::new(
            subs.ports.len(),
            Duration::from_secs_f64(args.idle_grace_s),
            Instant::now(),
        );
        loop {
            if !subs.wait(&node, &waitset, Duration::from_millis(100))? {
                break;
            }
            let n = self.receive_all(&subs)?;
            if self.policy == Fsync::Periodic && last_sync.elapsed() >= fsync_every {
                last_sync = Instant::now();
                self.sync_all()?;
            }
            if n == 0 && last_check.elapsed() >= Duration::from_millis(100) {
                last_check = Instant::now();
                node.try_cleanup_dead_nodes();
                if args.exit_when_idle
                    && subs.producers_done(&mut idle, Instant::now(), |i| {
                        self.counts[i].3.seq.received() > 0
                    })
                {
                    stop_reason = "sources done";
                    break;
                }
            }
        }
        self.stop_reason = Some(stop_reason);
        // What is still queued for this subscriber is written before the files close.
        self.receive_all(&subs)?;
        self.sync_all()?;
        info!("stopped ({stop_reason})");
        Ok(())
    }
}

/// Creates the files of every link's parties, or none: on a failure the files created so far
/// (headers only) are removed again, so that a recorder that cannot start leaves no recording
/// that a next run would have to --force away.
fn create_files(
    run: RunId,
    links: &[LinkId],
    dir: &Path,
    policy: Fsync,
) -> Result<Vec<[PartyFile; 2]>> {
    let mut files: Vec<PartyFile> = Vec::new();
    let mut create_all = || -> Result<()> {
        for &link in links {
            for party in [Party::A, Party::B] {
                files.push(PartyFile::create(run, link, party, dir, policy)?);
            }
        }
        Ok(())
    };
    if let Err(e) = create_all() {
        for f in &files {
            if let Err(re) = std::fs::remove_file(&f.path) {
                warn!("cannot remove {}: {re}", f.path.display());
            }
        }
        return Err(e);
    }
    let mut it = files.into_iter();
    let mut pairs = Vec::new();
    while let (Some(a), Some(b)) = (it.next(), it.next()) {
        pairs.push([a, b]);
    }
    Ok(pairs)
}

impl Recorder {
    /// Writes every link state and batch waiting; returns how many it took.
    fn receive_all(&mut self, subs: &RunSubscriptions) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = subs
            .link_states
            .receive()
            .map_err(iox("receive link state"))?
        {
            n += 1;
            let m = *s.payload();
            match self.link_ids.iter().position(|&l| l == m.link_id) {
                Some(k) => {
                    self.states += 1;
                    for f in &mut self.files[k] {
                        f.write_state(&m, self.policy)?;
                    }
                }
                None => self.foreign_states += 1,
            }
        }
        for (s, (.., count)) in subs.ports.iter().zip(&mut self.counts) {
            while let Some(sample) = s.subscriber.receive().map_err(iox("receive batch"))? {
                n += 1;
                let h = *sample.user_header();
                let link = self.link_ids[s.link];
                if h.link_id != link || h.party != s.party.code() || h.channel != s.channel.code() {
                    self.foreign_batches += 1;
                    warn!(link = %link, "a batch with a foreign header on {}/{}; not recorded", s.party, s.channel);
                    continue;
                }
                let file = &mut self.files[s.link][usize::from(s.party.code())];
                match count.seq.observe(h.epoch, h.sequence) {
                    Arrival::Stale => {
                        warn!(link = %link, party = %s.party, channel = %s.channel, sequence = h.sequence,
                            "stale batch (a retired epoch's): not recorded, counted");
                        continue;
                    }
                    Arrival::Gap(g) | Arrival::NewEpoch { gap: Some(g), .. } => {
                        warn!(link = %link, party = %s.party, channel = %s.channel, epoch = g.epoch,
                            "gap: batches {}..={} lost ({}); recorded as a gap chunk", g.first, g.last, g.len());
                        file.write_gap(s.channel, &g, self.policy)?;
                    }
                    _ => {}
                }
                count.tags += sample.payload().len() as u64;
                file.write_batch(&h, sample.payload(), self.policy)?;
            }
        }
        Ok(n)
    }

    fn sync_all(&mut self) -> Result<()> {
        for f in self.files.iter_mut().flatten() {
            f.sync()?;
        }
        Ok(())
    }

    fn print_summary(&self) {
        for f in self.files.iter().flatten() {
            info!(
                "{}: {} chunks, {} bytes, {} fsyncs, {} segment(s)",
                f.path.display(),
                f.chunks,
                f.bytes,
                f.fsyncs,
                f.segments.len()
            );
        }
        for (link, party, channel, c) in &self.counts {
            info!(
                link = %self.link_ids[*link], party = %party, channel = %channel,
                "{} batches ({} tags) recorded, {} lost in {} gaps, {} stale",
                c.seq.received(), c.tags, c.seq.lost(), c.seq.gaps().len(), c.seq.stale()
            );
        }
        info!(
            "{} link states recorded, {} of other links ignored, {} foreign batches",
            self.states, self.foreign_states, self.foreign_batches
        );
    }

    /// The JSON report; `error` is what made the recorder fail, if it did.
    fn report(&self, args: &Args, error: Option<&anyhow::Error>) -> Value {
        let files: Vec<Value> = self
            .files
            .iter()
            .flatten()
            .map(|f| {
                json!({
                    "link": f.link.to_string(),
                    "party": f.party.name(),
                    "chunks": f.chunks,
                    "fsyncs": f.fsyncs,
                    "segments": f.segments.iter().map(|(p, b)| json!({
                        "path": p.display().to_string(),
                        "bytes": b,
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        let streams: Vec<Value> = self
            .counts
            .iter()
            .map(|(link, party, channel, c)| {
                json!({
                    "link": self.link_ids[*link].to_string(),
                    "party": party.name(),
                    "channel": channel.name(),
                    "received": c.seq.received(),
                    "tags": c.tags,
                    "lost": c.seq.lost(),
                    "stale": c.seq.stale(),
                    "gaps": c.seq.gaps().iter().map(|g| json!({
                        "epoch": g.epoch, "first": g.first, "last": g.last, "count": g.len(),
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        json!({
            "run_id": args.run_id,
            "status": if error.is_some() { "failed" } else { "ok" },
            "error": error.map(|e| format!("{e:#}")),
            "subscribed": self.subscribed,
            "stopped": self.stop_reason,
            "fsync": args.fsync.name(),
            "fsync_interval_ms": args.fsync_interval_ms,
            "files": files,
            "streams": streams,
            "link_states": self.states,
            "foreign_link_states": self.foreign_states,
            "foreign_batches": self.foreign_batches,
        })
    }
}
