//! `skyclock-replay --live`: ingests a time-tagger's byte stream as it arrives and publishes it
//! into the pipeline as a source would (hardware in the loop, live).
//!
//! - **Sources.** Each INPUT is `SOURCE=LINK:PARTY:LOCAL,REMOTE`: `-` (standard input),
//!   `tcp:HOST:PORT` (a client), `listen:ADDR:PORT` (a server, one connection at a time), or a
//!   path: a named pipe, or with `--follow` a file that is still growing (as `tail -f`). One
//!   reader thread per input decodes the bytes as they come ([`StreamDecoder`]: a1 in either
//!   word order, PTU T2, CSV).
//! - **Batches** are cut at multiples of `--batch-ms` on the tagger's own time, and one closes
//!   when the stream's time has passed its end edge (the stream is in time order across its
//!   channels); after `--quiet-ms` without a record, what is pending is published up to the
//!   latest time seen. A tag that arrives behind a published edge is dropped, counted.
//! - **Streams.** Every stream (a connection, an opening of the pipe) is an epoch: sequence
//!   numbers start at 0, and a correlator re-acquires. With `--restart` the ingest waits for the
//!   next stream after one ends. A stream that ends inside a record is reported with the byte
//!   offset; a malformed record is reported with its offset and skipped (or, with
//!   `--on-malformed stop`, ends the ingest).
//! - **Back-pressure.** The publisher waits for slow subscribers (flow control, the
//!   `--backpressure-deadline-ms`); meanwhile the readers go on reading the stream and buffer up
//!   to `--max-buffer-tags`, beyond which they drop, count and warn: the tagger's stream never
//!   blocks silently.
//! - **Latency** from a record's arrival (the read that brought it) to the publication of its
//!   batch is kept per tag, as an hdrhistogram (`--latency-hgrm`), and summarised at exit.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use crossbeam::channel::{unbounded, Receiver, RecvTimeoutError, Sender};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use serde_json::json;
use skyclock_pipeline::latency::Latency;
use skyclock_service::iox;
use skyclock_timetags::stream::{StreamDecoder, StreamFormat};
use skyclock_timetags::{a1, ReadOptions};
use skyclock_wire::ports::{
    create_node, open_batch_stream, publish_batch, wait_for_subscribers, BatchPublisher,
    BatchService, BatchStream, DiscardCounter, Ipc,
};
use skyclock_wire::qos::PubSubQos;
use skyclock_wire::{names, split_span, BatchHeader, Channel, LinkId, Party, RunId};
use tracing::{info, warn};

use crate::{
    epoch_for, parse_mapping, percentiles_json, publish_log, slot_channel, Args,
    FLOW_CONTROL_DEADLINE_MS,
};

/// The read size of a reader thread, bytes.
const READ_BYTES: usize = 1 << 16;
/// How often a blocked reader (follow mode, a TCP read) looks again, ms.
const POLL_MS: u64 = 20;
/// How long a stopping ingest still takes what its readers send, before it counts the rest as
/// dropped.
const STOP_DRAIN: Duration = Duration::from_millis(200);
/// At most this many malformed records of an input are logged one by one; the rest are
/// counted.
const LOGGED_ERRORS: u64 = 20;

/// Where an input's bytes come from.
#[derive(Debug, Clone, PartialEq)]
enum Source {
    Stdin,
    Connect(String),
    Listen(String),
    Path(PathBuf),
}

impl Source {
    fn parse(text: &str) -> Source {
        if text == "-" {
            Source::Stdin
        } else if let Some(a) = text.strip_prefix("tcp:") {
            Source::Connect(a.to_owned())
        } else if let Some(a) = text.strip_prefix("listen:") {
            Source::Listen(a.to_owned())
        } else {
            Source::Path(PathBuf::from(text))
        }
    }
}

/// What a reader thread tells the publisher.
enum Msg {
    /// A new stream began on the input (its number, from 1): a new epoch.
    Start { input: usize, stream: u64 },
    /// Detections, `(slot, time_ps)` with slot 0 local and 1 remote, in stream order, and
    /// when the read that brought them returned.
    Tags {
        input: usize,
        arrival: Instant,
        tags: Vec<(usize, u64)>,
    },
    /// The stream ended (its pending tags are published).
    End { input: usize },
    /// The input is done: no stream will follow.
    Done { input: usize, error: Option<String> },
}

/// An input's counters, shared between its reader and the publisher.
#[derive(Default)]
struct Counts {
    streams: AtomicU64,
    bytes: AtomicU64,
    detections: AtomicU64,
    malformed: AtomicU64,
    unmapped: AtomicU64,
    dropped_buffer_full: AtomicU64,
    truncated_streams: AtomicU64,
}

/// How a stream ended.
enum StreamEnd {
    /// Its end (EOF, a closed connection, a read error).
    Ended,
    /// A followed file was cut shorter: a new stream from its start.
    Truncated,
    /// The ingest stops (a termination request, or a malformed record with --on-malformed
    /// stop).
    Stop,
}

/// What a reader thread needs.
struct Reader {
    input: usize,
    spec: String,
    source: Source,
    format: StreamFormat,
    options: ReadOptions,
    channels: [u8; 2],
    follow: bool,
    restart: bool,
    stop_on_malformed: bool,
    max_buffer_tags: u64,
    /// The latest time a tag may have: two batches below 2^64 ps, so that its batch edges
    /// exist.
    max_time_ps: u64,
    in_flight: Arc<AtomicU64>,
    counts: Arc<Counts>,
    stop: Arc<AtomicBool>,
    tx: Sender<Msg>,
}

impl Reader {
    /// Runs the input's streams, one after another, and says when it is done.
    fn run(self) {
        let error = self.streams().err().map(|e| format!("{e:#}"));
        let _ = self.tx.send(Msg::Done {
            input: self.input,
            error,
        });
    }

    fn streams(&self) -> Result<()> {
        let listener = match &self.source {
            Source::Listen(addr) => Some(
                TcpListener::bind(addr)
                    .with_context(|| format!("input {:?}: cannot listen on {addr}", self.spec))?,
            ),
            _ => None,
        };
        loop {
            let stream: Box<dyn Read + Send> = match (&self.source, &listener) {
                (Source::Stdin, _) => Box::new(std::io::stdin()),
                (Source::Connect(addr), _) => Box::new(self.connect(addr)?),
                (Source::Listen(_), Some(l)) => {
                    let (s, peer) = l.accept().context("accept a connection")?;
                    info!(input = %self.spec, "stream from {peer}");
                    Box::new(s)
                }
                (Source::Path(p), _) => {
                    Box::new(File::open(p).with_context(|| format!("cannot open {}", p.display()))?)
                }
                (Source::Listen(_), None) => unreachable!("bound above"),
            };
            let stream_no = self.counts.streams.fetch_add(1, Ordering::Relaxed) + 1;
            self.tx
                .send(Msg::Start {
                    input: self.input,
                    stream: stream_no,
                })
                .context("the publisher is gone")?;
            let end = self.one_stream(stream)?;
            self.tx
                .send(Msg::End { input: self.input })
                .context("the publisher is gone")?;
            match end {
                StreamEnd::Stop => return Ok(()),
                // A followed file cut shorter: read it again from its start.
                StreamEnd::Truncated => continue,
                StreamEnd::Ended if !self.restart || self.source == Source::Stdin => return Ok(()),
                StreamEnd::Ended => {}
            }
            info!(input = %self.spec, "stream ended; waiting for the next one (--restart)");
        }
    }

    fn connect(&self, addr: &str) -> Result<TcpStream> {
        let mut wait = Duration::from_millis(50);
        loop {
            match TcpStream::connect(addr) {
                Ok(s) => return Ok(s),
                Err(e) if self.stop.load(Ordering::Relaxed) => {
                    bail!("input {:?}: cannot connect to {addr}: {e}", self.spec)
                }
                Err(e) => {
                    warn!(input = %self.spec, "cannot connect to {addr} ({e}); retrying in {wait:?}");
                    std::thread::sleep(wait);
                    wait = (wait * 2).min(Duration::from_secs(2));
                }
            }
        }
    }

    /// Reads one stream to its end, and says how it ended.
    fn one_stream(&self, mut stream: Box<dyn Read + Send>) -> Result<StreamEnd> {
        let mut decoder = StreamDecoder::new(self.format, self.options);
        let mut buf = vec![0u8; READ_BYTES];
        let (mut out, mut errors) = (Vec::new(), Vec::new());
        let mut logged = 0u64;
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return Ok(StreamEnd::Stop);
            }
            let n = match stream.read(&mut buf) {
                Ok(0) if self.follow => {
                    // A growing file: wait for more; a file cut shorter is a restarted one.
                    if let Source::Path(p) = &self.source {
                        let len = std::fs::metadata(p).map_or(u64::MAX, |m| m.len());
                        if len < decoder.offset() {
                            info!(input = %self.spec, "the file was truncated: a new stream");
                            return Ok(StreamEnd::Truncated);
                        }
                    }
                    std::thread::sleep(Duration::from_millis(POLL_MS));
                    continue;
                }
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    warn!(input = %self.spec, "read failed at byte {}: {e}; the stream ends", decoder.offset());
                    break;
                }
            };
            let arrival = Instant::now();
            self.counts.bytes.fetch_add(n as u64, Ordering::Relaxed);
            out.clear();
            errors.clear();
            if let Err(e) = decoder.push(&buf[..n], &mut out, &mut errors) {
                bail!("input {:?}: {e}; cannot decode this stream", self.spec);
            }
            let mut stop_here = None;
            for e in &errors {
                let k = self.counts.malformed.fetch_add(1, Ordering::Relaxed);
                if self.stop_on_malformed {
                    stop_here.get_or_insert_with(|| e.to_string());
                    continue;
                }
                if k < LOGGED_ERRORS {
                    warn!(input = %self.spec, "malformed record skipped: {e}");
                } else if k == LOGGED_ERRORS {
                    warn!(input = %self.spec, "more malformed records: counted, no longer logged");
                }
            }
            let mut tags = Vec::with_capacity(out.len());
            for &(channel, t) in &out {
                if t > self.max_time_ps {
                    // No batch edge can follow it within the u64 range.
                    let k = self.counts.malformed.fetch_add(1, Ordering::Relaxed);
                    if k < LOGGED_ERRORS {
                        warn!(input = %self.spec, "a time of {t} ps on channel {channel} lies within two batches of 2^64 ps: dropped as malformed");
                    }
                    continue;
                }
                match self.channels.iter().position(|&c| c == channel) {
                    Some(slot) => tags.push((slot, t)),
                    None => {
                        self.counts.unmapped.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            self.counts
                .detections
                .fetch_add(out.len() as u64, Ordering::Relaxed);
            if tags.is_empty() {
                continue;
            }
            let n = tags.len() as u64;
            let waiting = self.in_flight.load(Ordering::Relaxed);
            // A read larger than the bound still goes through when nothing waits.
            if waiting > 0 && waiting + n > self.max_buffer_tags {
                let before = self
                    .counts
                    .dropped_buffer_full
                    .fetch_add(n, Ordering::Relaxed);
                if logged == 0 || before / 1_000_000 != (before + n) / 1_000_000 {
                    warn!(
                        input = %self.spec,
                        "the pipeline is behind and the buffer holds --max-buffer-tags {}: {} tags dropped so far",
                        self.max_buffer_tags,
                        before + n
                    );
                    logged += 1;
                }
                continue;
            }
            self.in_flight.fetch_add(n, Ordering::Relaxed);
            self.tx
                .send(Msg::Tags {
                    input: self.input,
                    arrival,
                    tags,
                })
                .context("the publisher is gone")?;
            if let Some(e) = stop_here {
                // Every input stops; the ingest fails with the reason.
                self.stop.store(true, Ordering::Relaxed);
                bail!(
                    "input {:?}: malformed record, stopping (--on-malformed stop): {e}",
                    self.spec
                );
            }
        }
        if let Err(e) = decoder.finish() {
            self.counts
                .truncated_streams
                .fetch_add(1, Ordering::Relaxed);
            warn!(input = %self.spec, "the stream ended inside a record ({} bytes in all): {e}", decoder.offset());
        }
        Ok(StreamEnd::Ended)
    }
}

/// One channel of an input on the publishing side.
struct Out {
    channel: Channel,
    service: BatchService,
    publisher: BatchPublisher,
    notifier: Notifier<Ipc>,
    /// Tags waiting for their batch, sorted.
    pending: Vec<u64>,
    /// When the reads that brought the pending tags returned, with their counts, in order.
    arrivals: VecDeque<(Instant, usize)>,
    /// The end edge of the last batch published in this stream, ps.
    declared_ps: u64,
    sequence: u64,
    batches: u64,
    tags: u64,
}

/// An input on the publishing side.
struct LiveInput {
    spec: String,
    link: LinkId,
    party: Party,
    outs: [Out; 2],
    counts: Arc<Counts>,
    epoch: u64,
    /// The next fixed batch edge, ps (none before a stream's first tag).
    next_edge: Option<u64>,
    /// The latest time the stream has reached, ps.
    stream_ps: Option<u64>,
    last_msg: Instant,
    late: u64,
    done: bool,
    error: Option<String>,
}

/// The publishing side's shared state.
struct Publisher<'a> {
    run_id: RunId,
    batch_ps: u64,
    nonce: u64,
    discards: &'a DiscardCounter,
    latency: Latency,
    in_flight: Arc<AtomicU64>,
    log: Option<BufWriter<File>>,
    node: &'a Node<Ipc>,
}

impl Publisher<'_> {
    /// Publishes `inp`'s pending tags of slot `slot` below `end_ps` as one batch (or several,
    /// at the wire's largest slice) ending at `end_ps`.
    fn publish(&mut self, inp: &mut LiveInput, slot: usize, end_ps: u64) -> Result<()> {
        let o = &mut inp.outs[slot];
        let n = o.pending.partition_point(|&t| t < end_ps);
        let tags: Vec<u64> = o.pending.drain(..n).collect();
        for (piece, piece_end) in split_span(&tags, end_ps, PubSubQos::BATCH.max_slice_len) {
            let header = BatchHeader {
                run_id: self.run_id,
                link_id: inp.link,
                epoch: inp.epoch,
                sequence: o.sequence,
                first_ps: piece.first().copied().unwrap_or(0),
                last_ps: piece.last().copied().unwrap_or(0),
                end_ps: piece_end,
                count: piece.len() as u64,
                publish_time_ns: 0,
                party: inp.party.code(),
                channel: o.channel.code(),
                reserved_0: [0; 6],
            };
            let before = self.discards.get();
            let sent = publish_batch(&o.publisher, &o.notifier, header, piece)?;
            let now = Instant::now();
            // Each tag's latency: from the read that brought it to this publication.
            let mut left = piece.len();
            while left > 0 {
                let Some(front) = o.arrivals.front_mut() else {
                    break;
                };
                let k = left.min(front.1);
                self.latency
                    .record_n((now - front.0).as_nanos() as u64, k as u64);
                front.1 -= k;
                left -= k;
                if front.1 == 0 {
                    o.arrivals.pop_front();
                }
            }
            let lost = self.discards.get() - before;
            if lost > 0 {
                warn!(
                    link = %inp.link, party = %inp.party, channel = %o.channel, sequence = o.sequence,
                    "a subscriber's buffer stayed full past the backpressure deadline; batch discarded for it"
                );
                self.node.try_cleanup_dead_nodes();
            }
            if let Some(w) = &mut self.log {
                writeln!(
                    w,
                    "{},{},{},{},{},{},{},{},{},{},{lost}",
                    inp.link,
                    inp.party,
                    inp.epoch,
                    o.sequence,
                    o.channel,
                    piece.len(),
                    sent.first_ps,
                    sent.last_ps,
                    sent.end_ps,
                    sent.publish_time_ns
                )?;
            }
            o.sequence += 1;
            o.batches += 1;
            o.tags += piece.len() as u64;
        }
        o.declared_ps = end_ps;
        self.in_flight
            .fetch_sub(tags.len() as u64, Ordering::Relaxed);
        Ok(())
    }

    /// Closes every fixed batch of `inp` whose end edge the stream has passed; a span with no
    /// tag on either channel goes out as one empty batch per channel.
    fn close_passed(&mut self, inp: &mut LiveInput) -> Result<()> {
        let (Some(stream_ps), Some(mut edge)) = (inp.stream_ps, inp.next_edge) else {
            return Ok(());
        };
        let target = stream_ps / self.batch_ps * self.batch_ps;
        while edge <= target {
            let empty_to_target = inp
                .outs
                .iter()
                .all(|o| o.pending.first().is_none_or(|&t| t >= target));
            let end = if empty_to_target { target } else { edge };
            for slot in 0..2 {
                self.publish(inp, slot, end)?;
            }
            edge = end + self.batch_ps;
        }
        inp.next_edge = Some(edge);
        Ok(())
    }

    /// Publishes everything pending up to the latest time seen (a quiet stream, or its end).
    fn flush(&mut self, inp: &mut LiveInput) -> Result<()> {
        let Some(stream_ps) = inp.stream_ps else {
            return Ok(());
        };
        let end = stream_ps.saturating_add(1);
        if inp
            .outs
            .iter()
            .all(|o| o.pending.is_empty() && o.declared_ps >= end)
        {
            return Ok(());
        }
        for slot in 0..2 {
            self.publish(inp, slot, end)?;
        }
        Ok(())
    }

    fn handle(&mut self, inputs: &mut [LiveInput], msg: Msg) -> Result<()> {
        match msg {
            Msg::Start { input, stream } => {
                let inp = &mut inputs[input];
                inp.epoch = epoch_for(stream, self.nonce, input as u32);
                inp.next_edge = None;
                inp.stream_ps = None;
                for o in &mut inp.outs {
                    o.sequence = 0;
                    o.declared_ps = 0;
                }
                info!(input = %inp.spec, epoch = inp.epoch, "a new stream: a new epoch");
            }
            Msg::Tags {
                input,
                arrival,
                tags,
            } => {
                let inp = &mut inputs[input];
                inp.last_msg = Instant::now();
                let mut late = 0u64;
                let mut added = [0usize; 2];
                for (slot, t) in tags {
                    let o = &mut inp.outs[slot];
                    if t < o.declared_ps || o.pending.last().is_some_and(|&l| t < l) {
                        late += 1;
                        continue;
                    }
                    o.pending.push(t);
                    added[slot] += 1;
                    inp.stream_ps = Some(inp.stream_ps.map_or(t, |s| s.max(t)));
                    if inp.next_edge.is_none() {
                        inp.next_edge = Some((t / self.batch_ps + 1) * self.batch_ps);
                    }
                }
                for (o, n) in inp.outs.iter_mut().zip(added) {
                    if n > 0 {
                        o.arrivals.push_back((arrival, n));
                    }
                }
                if late > 0 {
                    inp.late += late;
                    self.in_flight.fetch_sub(late, Ordering::Relaxed);
                    warn!(input = %inp.spec, "{late} tags arrived behind a published batch edge (out of time order): dropped");
                }
                self.close_passed(inp)?;
            }
            Msg::End { input } => {
                let inp = &mut inputs[input];
                self.flush(inp)?;
            }
            Msg::Done { input, error } => {
                let inp = &mut inputs[input];
                self.flush(inp)?;
                inp.done = true;
                if let Some(e) = &error {
                    warn!(input = %inp.spec, "input failed: {e}");
                }
                inp.error = error;
            }
        }
        Ok(())
    }
}

/// Runs the live ingest (see the module docs).
pub fn run(args: Args) -> Result<()> {
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    let format = args.from.context(
        "--live needs --from (a1, a1-legacy, ptu or csv): a stream's format cannot be detected",
    )?;
    let format = StreamFormat::of(format).with_context(|| {
        format!("--from {format}: native recordings are replayed as files, not streams")
    })?;
    anyhow::ensure!(
        args.batch_ms > 0.0 && args.batch_ms.is_finite(),
        "--batch-ms must be > 0"
    );
    if !args.offset_ps.is_empty() || args.loops != 1 || args.print_links || args.speed != "real" {
        bail!(
            "--live takes a stream as it comes: --offset-ps, --loops, --speed and --print-links \
             are for files"
        );
    }
    anyhow::ensure!(args.max_buffer_tags > 0, "--max-buffer-tags must be > 0");
    let batch_ps = (args.batch_ms * 1e9).round() as u64;
    anyhow::ensure!(
        (1..=u64::MAX / 4).contains(&batch_ps),
        "--batch-ms {} ms is not a whole number of ps from 1 ps to 2^62 ps",
        args.batch_ms
    );
    let options = ReadOptions {
        a1: a1::Options {
            keep_flagged: args.keep_flagged_a1,
        },
    };
    let node = create_node(
        &names::node("skyclock-replay", &run_id, &["live"])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let deadline = Duration::from_millis(
        args.backpressure_deadline_ms
            .unwrap_or(FLOW_CONTROL_DEADLINE_MS),
    );
    let discards = DiscardCounter::default();
    let (tx, rx): (Sender<Msg>, Receiver<Msg>) = unbounded();
    let in_flight = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let mut inputs = Vec::new();
    let mut readers = Vec::new();
    for (k, spec) in args.inputs.iter().enumerate() {
        let (source, mapping) = spec
            .rsplit_once('=')
            .with_context(|| format!("input {spec:?}: expected SOURCE=LINK:PARTY:LOCAL,REMOTE"))?;
        let (link, party, channels) = parse_mapping(spec, mapping)?;
        let channels = channels.unwrap_or([Channel::Local.code(), Channel::Remote.code()]);
        if inputs
            .iter()
            .any(|i: &LiveInput| i.link == link && i.party == party)
        {
            bail!("input {spec:?}: link {link} party {party} is given twice");
        }
        let source = Source::parse(source);
        if args.follow && !matches!(source, Source::Path(_)) {
            bail!("input {spec:?}: --follow reads files; this source is not one");
        }
        if let Source::Path(p) = &source {
            if args.restart && !args.follow && std::fs::metadata(p).is_ok_and(|m| m.is_file()) {
                bail!(
                    "input {spec:?}: --restart on a regular file would read it again and again; \
                     --follow reads a file that grows"
                );
            }
        }
        let mut outs = Vec::new();
        for slot in 0..2 {
            let channel = slot_channel(slot);
            let name = names::batch(&run_id, &link, party, channel)?;
            let BatchStream {
                service,
                publisher,
                notifier,
            } = open_batch_stream(&node, &name, &PubSubQos::BATCH, deadline, &discards)?;
            outs.push(Out {
                channel,
                service,
                publisher,
                notifier,
                pending: Vec::new(),
                arrivals: VecDeque::new(),
                declared_ps: 0,
                sequence: 0,
                batches: 0,
                tags: 0,
            });
        }
        let counts = Arc::new(Counts::default());
        let [local, remote]: [Out; 2] = outs.try_into().map_err(|_| anyhow::anyhow!("two outs"))?;
        info!(
            "{spec}: link {link}, party {party}, channels local={} remote={}, {format:?}",
            channels[0], channels[1]
        );
        inputs.push(LiveInput {
            spec: spec.clone(),
            link,
            party,
            outs: [local, remote],
            counts: counts.clone(),
            epoch: 0,
            next_edge: None,
            stream_ps: None,
            last_msg: Instant::now(),
            late: 0,
            done: false,
            error: None,
        });
        readers.push(Reader {
            input: k,
            spec: spec.clone(),
            source,
            format,
            options,
            channels,
            follow: args.follow,
            restart: args.restart,
            stop_on_malformed: args.on_malformed == "stop",
            max_buffer_tags: args.max_buffer_tags,
            max_time_ps: u64::MAX - 2 * batch_ps,
            in_flight: in_flight.clone(),
            counts,
            stop: stop.clone(),
            tx: tx.clone(),
        });
    }
    drop(tx);
    anyhow::ensure!(
        matches!(args.on_malformed.as_str(), "skip" | "stop"),
        "--on-malformed {:?}: expected skip or stop",
        args.on_malformed
    );

    let n = args.expect_subscribers;
    let waiting = |have| info!("waiting for {n} subscriber(s) per batch service (have {have})");
    let services = inputs
        .iter()
        .flat_map(|i| i.outs.iter().map(|o| &o.service));
    if !wait_for_subscribers(&node, services, n, waiting)
        || (n > 0
            && node
                .wait(Duration::from_millis(args.connect_grace_ms))
                .is_err())
    {
        info!("stopped before the first batch");
        return Ok(());
    }
    for o in inputs.iter().flat_map(|i| i.outs.iter()) {
        o.publisher
            .update_connections()
            .map_err(iox("update connections"))?;
    }
    let log = publish_log(args.publish_log.as_deref())?;
    // The readers start once the subscribers are there: what a tagger sends before is not
    // read (a pipe's writer blocks; a socket's bytes wait in the kernel).
    for r in readers {
        std::thread::Builder::new()
            .name(format!("read-{}", r.input))
            .spawn(move || r.run())
            .context("start a reader thread")?;
    }
    let mut p = Publisher {
        run_id,
        batch_ps,
        nonce: SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
            ^ u64::from(std::process::id()),
        discards: &discards,
        latency: Latency::default(),
        in_flight: in_flight.clone(),
        log,
        node: &node,
    };
    let quiet = Duration::from_millis(args.quiet_ms);
    let tick = (quiet / 2).clamp(Duration::from_millis(1), Duration::from_millis(20));
    let started = Instant::now();
    let mut stopped = false;
    while !inputs.iter().all(|i| i.done) {
        match rx.recv_timeout(tick) {
            Ok(msg) => p.handle(&mut inputs, msg)?,
            // Idle: the publish log is brought up to date, for whoever follows it.
            Err(RecvTimeoutError::Timeout) => {
                if let Some(w) = &mut p.log {
                    w.flush()?;
                }
            }
            Err(RecvTimeoutError::Disconnected) => break,
        }
        // A quiet stream's pending tags go out up to its latest time.
        for inp in inputs.iter_mut().filter(|i| i.last_msg.elapsed() >= quiet) {
            p.flush(inp)?;
        }
        let signalled = node.wait(Duration::ZERO).is_err();
        if signalled || stop.load(Ordering::Relaxed) {
            if signalled {
                info!("termination requested: publishing what is pending, then stopping");
                stopped = true;
            }
            stop.store(true, Ordering::Relaxed);
            // What the readers still send in a moment is published too; a reader blocked in a
            // read is left behind, and what it holds is counted below.
            let until = Instant::now() + STOP_DRAIN;
            while let Ok(msg) = rx.recv_timeout(until.saturating_duration_since(Instant::now())) {
                p.handle(&mut inputs, msg)?;
                if inputs.iter().all(|i| i.done) {
                    break;
                }
            }
            for inp in &mut inputs {
                p.flush(inp)?;
            }
            break;
        }
    }
    let dropped_at_stop = in_flight.load(Ordering::Relaxed);
    if dropped_at_stop > 0 {
        warn!("{dropped_at_stop} tags read but not published when the ingest stopped (dropped, counted)");
    }
    if let Some(w) = &mut p.log {
        w.flush()?;
    }
    let lat = p.latency.percentiles();
    info!(
        "latency from a record's arrival to its batch's publication: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms over {} tags",
        lat.p50_ns as f64 * 1e-6,
        lat.p99_ns as f64 * 1e-6,
        lat.max_ns as f64 * 1e-6,
        lat.count
    );
    if let Some(path) = &args.latency_hgrm {
        std::fs::write(path, p.latency.hgrm())
            .with_context(|| format!("write {}", path.display()))?;
    }
    let mut per_input = Vec::new();
    let mut failed = false;
    for inp in &inputs {
        let c = &inp.counts;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let batches: u64 = inp.outs.iter().map(|o| o.batches).sum();
        let tags: u64 = inp.outs.iter().map(|o| o.tags).sum();
        info!(
            input = %inp.spec,
            "summary: {} stream(s), {} bytes, {} detections, {tags} tags published in {batches} batches; dropped: {} malformed records, {} on unmapped channels, {} with the buffer full, {} out of time order; {} stream(s) ended mid-record",
            get(&c.streams), get(&c.bytes), get(&c.detections), get(&c.malformed),
            get(&c.unmapped), get(&c.dropped_buffer_full), inp.late, get(&c.truncated_streams)
        );
        failed |= inp.error.is_some();
        per_input.push(json!({
            "input": inp.spec,
            "link": inp.link.to_string(),
            "party": inp.party.name(),
            "streams": get(&c.streams),
            "bytes": get(&c.bytes),
            "detections": get(&c.detections),
            "tags_published": tags,
            "batches": batches,
            "malformed": get(&c.malformed),
            "unmapped": get(&c.unmapped),
            "dropped_buffer_full": get(&c.dropped_buffer_full),
            "late": inp.late,
            "truncated_streams": get(&c.truncated_streams),
            "error": inp.error,
        }));
    }
    if let Some(path) = &args.report {
        let report = json!({
            "run_id": run_id.to_string(),
            "mode": "live",
            "batch_ms": args.batch_ms,
            "wall_s": started.elapsed().as_secs_f64(),
            "stopped_by_signal": stopped,
            "discards": discards.get(),
            "dropped_at_stop": dropped_at_stop,
            "inputs": per_input,
            "latency_arrival_to_publish_ns": percentiles_json(&lat),
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("write {}", path.display()))?;
    }
    if failed {
        bail!("an input failed (see above)");
    }
    Ok(())
}
