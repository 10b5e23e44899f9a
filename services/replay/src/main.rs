//! `skyclock-replay`: publishes recorded timestamps into a live pipeline exactly as the sources
//! and the geometry service would, so that a correlator cannot tell a recording from live
//! hardware (hardware in the loop).
//!
//! - **Inputs.** Any supported format (native, PTU, a1, CSV), memory-mapped. A native recording
//!   names its link and party in its header, and its channels are local (0) and remote (1); for
//!   other formats the mapping is given: `FILE=LINK:PARTY:LOCAL,REMOTE` (file channels).
//! - **Batches.** A native recording is replayed chunk by chunk: each recorded batch becomes one
//!   batch again, with its recorded sequence number (so recorded gaps stay gaps) and a fresh
//!   epoch per replay and loop. Other formats are cut at fixed edges of `--batch-ms` on the
//!   file's own time, numbered from 0.
//! - **Link states.** A native recording's link states are published on the run's link-state
//!   service, each `--state-lead-s` ahead of the batches, as the geometry service does.
//! - **Pacing.** `--speed real` publishes each batch when its end edge has passed in real time
//!   since the first; a number is a speed factor; `max` is as fast as the subscribers'
//!   backpressure allows. The delay between the scheduled and the actual publish time is kept
//!   as an hdrhistogram (`--pacing-hgrm`) and summarised at exit.
//! - **Looping** (`--loops`) replays the inputs again under a new epoch, which a correlator sees
//!   as restarted producers.
//! - **An injected offset** (`--offset-ps PARTY=PS`) moves every timestamp of one party, for
//!   tests.

mod live;

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use clap::Parser;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use memmap2::Mmap;
use serde_json::json;
use skyclock_pipeline::convert::link_state_msg;
use skyclock_pipeline::latency::Latency;
use skyclock_service::{iox, linger, sleep_until, LingerEnd};
use skyclock_timetags::native::{self, ChunkKind, LinkStateRecord, Recording, Recovery};
use skyclock_timetags::{a1, Format, ReadOptions, TimeTags, FORMAT_HELP};
use skyclock_wire::ports::{
    create_node, message_publisher, open_batch_stream, open_message_service, open_wakeup_service,
    publish_batch, wait_for_subscribers, BatchPublisher, BatchService, BatchStream, DiscardCounter,
    Ipc,
};
use skyclock_wire::qos::{EventQos, PubSubQos};
use skyclock_wire::{names, BatchHeader, Channel, LinkId, LinkStateMsg, Party, RunId};
use tracing::{info, warn};

/// Replays recorded timestamps into a live skyclock pipeline over iceoryx2.
///
/// Each INPUT is `FILE` (a native .skyc recording, which names its link and party) or
/// `FILE=LINK:PARTY:LOCAL,REMOTE`: the link id, the party (a or b), and which of the file's
/// channels is the party's local detector and which its remote one. A native file may be given
/// a mapping too, to override its header.
#[derive(Debug, Parser)]
#[command(version, about, long_about, after_help = FORMAT_HELP)]
struct Args {
    /// The recordings to replay, with their mappings (see above).
    #[arg(required = true, value_name = "INPUT")]
    inputs: Vec<String>,
    /// Run id: the namespace of every service name (the correlator's --run-id).
    #[arg(long)]
    run_id: String,
    /// The format of every non-native input (default: detected from magic bytes, then the
    /// extension).
    #[arg(long)]
    from: Option<Format>,
    /// Read a1 events flagged as rollovers (bit 4) as detections. Default: they are dropped,
    /// as S-Fifteen's qcrypto tools drop them, and counted in the log.
    #[arg(long)]
    keep_flagged_a1: bool,
    /// Pacing: `real` (the recording's own pace), a speed factor (e.g. `10` for ten times
    /// faster, `0.5` for half), or `max` (as fast as backpressure allows).
    #[arg(long, default_value = "real")]
    speed: String,
    /// How many times to replay the inputs; each pass publishes under a new epoch.
    #[arg(long, default_value_t = 1)]
    loops: u32,
    /// Batch length for non-native inputs, ms of the file's own time; batches are cut at
    /// multiples of it.
    #[arg(long, default_value_t = 10.0)]
    batch_ms: f64,
    /// Publish each recorded link state this long before the batches reach its time, s.
    #[arg(long, default_value_t = 5.0)]
    state_lead_s: f64,
    /// Add PS picoseconds to every timestamp of PARTY (`b=1000000`; negative allowed), for
    /// tests. Repeatable, one per party.
    #[arg(long, value_name = "PARTY=PS", allow_negative_numbers = true)]
    offset_ps: Vec<String>,
    /// Subscribers each batch service must have before the first batch (the correlator, a
    /// recorder, ...).
    #[arg(long, default_value_t = 1)]
    expect_subscribers: usize,
    /// After the subscribers are there, wait this long before the first batch, ms (a
    /// subscriber connects to a new publisher only at its next receive).
    #[arg(long, default_value_t = 500)]
    connect_grace_ms: u64,
    /// How long a send retries on a subscriber's full buffer before it discards the batch for
    /// that subscriber (counted), ms. Default: 200 at a recording's pace (`real` or a factor),
    /// where a late batch is worth less than the next; [`FLOW_CONTROL_DEADLINE_MS`] at `max`,
    /// which is flow control: the replay waits for a correlator that is busy (an acquisition
    /// takes seconds) instead of discarding, so a file replays without loss. A dead subscriber
    /// costs one deadline: it is cleaned up after the first discard.
    #[arg(long)]
    backpressure_deadline_ms: Option<u64>,
    /// After the last batch, how long the link-state publisher stays at most for its
    /// subscribers to leave, s. Dead subscribers are cleaned up as it waits.
    #[arg(long, default_value_t = 60.0)]
    linger_max_s: f64,
    /// CSV of every batch published: link, party, epoch, sequence, channel, count, first_ps,
    /// last_ps, end_ps, publish_time_ns, discards. Default: none.
    #[arg(long)]
    publish_log: Option<PathBuf>,
    /// The pacing delay (actual minus scheduled publish time) as an HdrHistogram
    /// percentile-distribution file, values in us. Default: none.
    #[arg(long)]
    pacing_hgrm: Option<PathBuf>,
    /// JSON report written at exit: batches, tags, link states, discards, pacing percentiles.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Ingest live byte streams instead of files: each INPUT is
    /// `SOURCE=LINK:PARTY:LOCAL,REMOTE`, SOURCE being `-` (standard input), `tcp:HOST:PORT`
    /// (connect), `listen:ADDR:PORT` (accept) or a path (a named pipe; with --follow a file
    /// that is still growing). Needs --from. Batches close on the tagger's time, or after
    /// --quiet-ms without records; every stream is an epoch.
    #[arg(long)]
    live: bool,
    /// With --live: read path inputs as growing files (as `tail -f`); a file cut shorter
    /// starts a new stream.
    #[arg(long, requires = "live")]
    follow: bool,
    /// With --live: when a stream ends, wait for the next one (reopen the pipe, accept the
    /// next connection, reconnect), each a new epoch. Default: the input ends with its stream.
    #[arg(long, requires = "live")]
    restart: bool,
    /// With --live: after this long without a record, publish what is pending up to the latest
    /// time seen, ms.
    #[arg(long, default_value_t = 50)]
    quiet_ms: u64,
    /// With --live: what a malformed record does, `skip` (report it with its byte offset and
    /// go on, counted) or `stop` (end the ingest).
    #[arg(long, default_value = "skip")]
    on_malformed: String,
    /// With --live: tags read but not yet published, at most; beyond it, while the pipeline is
    /// behind, the readers drop (counted, warned) rather than stall the tagger's stream.
    #[arg(long, default_value_t = 50_000_000)]
    max_buffer_tags: u64,
    /// With --live: the latency from each record's arrival to its batch's publication, as an
    /// HdrHistogram percentile-distribution file, values in us. Default: none.
    #[arg(long)]
    latency_hgrm: Option<PathBuf>,
    /// Print the inputs' links, comma-separated, whether every input carries link states
    /// (`states=yes|no`), and the time they cover (`span_s=START,DURATION`, s), then exit
    /// without publishing (for launch scripts).
    #[arg(long)]
    print_links: bool,
}

/// The default backpressure deadline at a recording's pace, ms.
const PACED_DEADLINE_MS: u64 = 200;
/// The default backpressure deadline at `--speed max`, ms: long enough for any acquisition.
const FLOW_CONTROL_DEADLINE_MS: u64 = 60_000;

/// How fast to publish.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pace {
    /// A factor on the recording's pace (1 = real time).
    Factor(f64),
    /// As fast as possible.
    Max,
}

fn parse_speed(s: &str) -> Result<Pace> {
    match s {
        "max" => Ok(Pace::Max),
        "real" => Ok(Pace::Factor(1.0)),
        x => match x.parse::<f64>() {
            Ok(f) if f > 0.0 && f.is_finite() => Ok(Pace::Factor(f)),
            _ => bail!("--speed {s:?}: expected real, max or a factor > 0"),
        },
    }
}

/// One input as given on the command line: the file, mapped, and its optional mapping.
struct InputFile {
    /// The INPUT argument as given.
    spec: String,
    path: PathBuf,
    /// `LINK:PARTY[:LOCAL,REMOTE]`, if given.
    mapping: Option<String>,
    map: Mmap,
}

/// One input, parsed once, and where its channels go.
struct Input<'a> {
    path: &'a Path,
    format: Format,
    link: LinkId,
    party: Party,
    /// File channel of the local and of the remote detector.
    channels: [u8; 2],
    /// Added to every timestamp, ps.
    offset_ps: i64,
    data: Parsed<'a>,
}

/// What an input's file holds.
enum Parsed<'a> {
    /// A native recording: its chunk headers, over the mapped bytes (boxed: it is the larger).
    Native(Box<Recording<'a>>),
    /// The decoded tags of any other format.
    Tags(TimeTags),
}

/// One batch to publish.
struct Event {
    /// The batch's end edge on its party's clock (before any offset), ps: the schedule key.
    end_ps: u64,
    /// The end edge the batch declares on the wire (before any offset; 0: none), ps.
    declared_end_ps: u64,
    input: usize,
    channel: Channel,
    what: Source,
}

/// Where an event's timestamps are.
enum Source {
    /// A native chunk, by index, with its recorded epoch and sequence number.
    Chunk {
        index: usize,
        epoch: u64,
        sequence: u64,
    },
    /// A range of a decoded channel, with its batch number.
    Range { lo: usize, hi: usize, sequence: u64 },
}

/// One output stream's ports and counters.
struct Port {
    link: LinkId,
    party: Party,
    channel: Channel,
    service: BatchService,
    publisher: BatchPublisher,
    notifier: Notifier<Ipc>,
    batches: u64,
    tags: u64,
}

fn main() {
    skyclock_service::main_with(|| {
        let args = Args::parse();
        if args.live {
            live::run(args)
        } else {
            run(args)
        }
    });
}

/// Maps `path` read-only.
fn map(path: &Path) -> Result<Mmap> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: read-only, and every reader bounds its accesses by the slice length. Another
    // process truncating the file while it is mapped would fault; recordings are at rest.
    unsafe { Mmap::map(&file) }.with_context(|| format!("cannot map {}", path.display()))
}

fn parse_offsets(specs: &[String]) -> Result<[i64; 2]> {
    let mut out = [0i64; 2];
    for s in specs {
        let (p, v) = s
            .split_once('=')
            .with_context(|| format!("--offset-ps {s:?}: expected PARTY=PS, e.g. b=1000000"))?;
        let party = Party::from_name(p).with_context(|| format!("--offset-ps {s:?}"))?;
        out[usize::from(party.code())] = v
            .parse()
            .with_context(|| format!("--offset-ps {s:?}: PS must be an integer number of ps"))?;
    }
    Ok(out)
}

/// Splits `FILE[=LINK:PARTY[:LOCAL,REMOTE]]` and maps the file.
fn map_input(spec: &str) -> Result<InputFile> {
    let (file, mapping) = match spec.rsplit_once('=') {
        Some((f, m)) if m.contains(':') => (f, Some(m.to_owned())),
        _ => (spec, None),
    };
    let path = PathBuf::from(file);
    let map = map(&path)?;
    Ok(InputFile {
        spec: spec.to_owned(),
        path,
        mapping,
        map,
    })
}

/// Parses an input's file, once, and resolves its link, party and channels (from the mapping,
/// else from a native recording's header).
fn open_input<'a>(
    file: &'a InputFile,
    from: Option<Format>,
    read: ReadOptions,
    offsets: &[i64; 2],
) -> Result<Input<'a>> {
    let (spec, path, data) = (&file.spec, file.path.as_path(), &file.map[..]);
    let ext = path.extension().and_then(|e| e.to_str());
    let format = match Format::detect(data, ext) {
        Some(Format::Native) => Format::Native,
        detected => from.or(detected).with_context(|| {
            format!(
                "cannot tell the format of {}; give it with --from ({FORMAT_HELP})",
                path.display()
            )
        })?,
    };
    let mut link = None;
    let mut party = None;
    let mut channels = [Channel::Local.code(), Channel::Remote.code()];
    let parsed = if format == Format::Native {
        let rec = Recording::open(data, Recovery::LastCompleteChunk)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if !rec.header.link.is_empty() {
            link = Some(LinkId::new(&rec.header.link).with_context(|| {
                format!(
                    "{}: the header's link {:?}",
                    path.display(),
                    rec.header.link
                )
            })?);
        }
        if !rec.header.party.is_empty() {
            party = Some(
                Party::from_name(&rec.header.party)
                    .with_context(|| format!("{}: the header's party", path.display()))?,
            );
        }
        Parsed::Native(Box::new(rec))
    } else {
        let tags = format
            .read_with(data, read)
            .with_context(|| format!("cannot read {} as {format}", path.display()))?;
        let n = tags.counts.rollovers;
        if n > 0 && read.a1.keep_flagged {
            info!(
                "{}: {n} a1 events flagged as rollovers read as detections (--keep-flagged-a1)",
                path.display()
            );
        } else if n > 0 {
            warn!(
                "{}: {n} a1 events flagged as rollovers dropped (--keep-flagged-a1 reads them)",
                path.display()
            );
        }
        Parsed::Tags(tags)
    };
    if let Some(m) = &file.mapping {
        let (l, p, c) = parse_mapping(spec, m)?;
        (link, party) = (Some(l), Some(p));
        if let Some(c) = c {
            channels = c;
        }
    }
    let (Some(link), Some(party)) = (link, party) else {
        bail!(
            "input {}: which link and party? Give FILE=LINK:PARTY:LOCAL,REMOTE (a native \
             recording names them in its header)",
            path.display()
        );
    };
    Ok(Input {
        path,
        format,
        link,
        party,
        channels,
        offset_ps: offsets[usize::from(party.code())],
        data: parsed,
    })
}

/// A latency's percentiles as the reports give them.
fn percentiles_json(p: &skyclock_pipeline::latency::Percentiles) -> serde_json::Value {
    json!({
        "p50_ns": p.p50_ns, "p90_ns": p.p90_ns, "p99_ns": p.p99_ns,
        "p999_ns": p.p999_ns, "max_ns": p.max_ns, "count": p.count,
    })
}

/// The publish log (`--publish-log`), its header written; none without a path.
fn publish_log(path: Option<&Path>) -> Result<Option<BufWriter<File>>> {
    let Some(p) = path else {
        return Ok(None);
    };
    let mut w = BufWriter::new(File::create(p).with_context(|| format!("create {}", p.display()))?);
    writeln!(
        w,
        "link,party,epoch,sequence,channel,count,first_ps,last_ps,end_ps,publish_time_ns,discards"
    )?;
    Ok(Some(w))
}

/// Parses an input's mapping `LINK:PARTY[:LOCAL,REMOTE]` (`spec` is the whole input, for
/// errors): the link, the party, and the file channels of the local and remote detectors.
fn parse_mapping(spec: &str, m: &str) -> Result<(LinkId, Party, Option<[u8; 2]>)> {
    let parts: Vec<&str> = m.split(':').collect();
    let bad = || format!("input {spec:?}: expected INPUT=LINK:PARTY[:LOCAL,REMOTE]");
    if parts.len() < 2 || parts.len() > 3 {
        bail!(bad());
    }
    let link = LinkId::new(parts[0]).with_context(bad)?;
    let party = Party::from_name(parts[1]).with_context(bad)?;
    let channels = match parts.get(2) {
        Some(c) => {
            let (l, r) = c.split_once(',').with_context(bad)?;
            let channels: [u8; 2] = [l.parse().with_context(bad)?, r.parse().with_context(bad)?];
            if channels[0] == channels[1] {
                bail!("input {spec:?}: the local and remote channels must differ");
            }
            Some(channels)
        }
        None => None,
    };
    Ok((link, party, channels))
}

/// The channel of a mapping slot: 0 is the local detector, 1 the remote one.
fn slot_channel(slot: usize) -> Channel {
    if slot == 0 {
        Channel::Local
    } else {
        Channel::Remote
    }
}

type States = Vec<(LinkId, Vec<LinkStateRecord>)>;

/// The batches of every input, in publishing order (by end edge, then input order), and the
/// link states of the native inputs per link, in time order.
fn schedule(inputs: &[Input<'_>], batch_ps: u64) -> Result<(Vec<Event>, States)> {
    let mut events = Vec::new();
    let mut states: States = Vec::new();
    for (k, inp) in inputs.iter().enumerate() {
        if let Parsed::Native(rec) = &inp.data {
            if let Some(t) = &rec.tail {
                warn!(
                    "{}: the last {} bytes (from byte {}) are dropped ({}); replaying up to \
                     the last complete chunk",
                    inp.path.display(),
                    t.bytes,
                    t.offset,
                    t.error
                );
            }
            let mut last_end = [0u64; 2];
            for (i, c) in rec.chunks.iter().enumerate() {
                if c.kind == ChunkKind::LinkStates {
                    let native::ChunkData::LinkStates(r) = rec
                        .chunk(i)
                        .with_context(|| format!("{}: chunk {i}", inp.path.display()))?
                    else {
                        continue;
                    };
                    match states.iter_mut().find(|(l, _)| *l == inp.link) {
                        Some((_, v)) => v.extend(r),
                        None => states.push((inp.link, r)),
                    }
                    continue;
                }
                if c.kind != ChunkKind::Timestamps {
                    continue;
                }
                let Some(slot) = inp.channels.iter().position(|&ch| ch == c.channel) else {
                    continue;
                };
                let end = if c.end_ps > 0 {
                    c.end_ps
                } else {
                    last_end[slot]
                };
                last_end[slot] = end;
                events.push(Event {
                    end_ps: end,
                    declared_end_ps: c.end_ps,
                    input: k,
                    channel: slot_channel(slot),
                    what: Source::Chunk {
                        index: i,
                        epoch: c.span.epoch,
                        sequence: c.span.seq_first,
                    },
                });
            }
        } else if let Parsed::Tags(tags) = &inp.data {
            let empty = Vec::new();
            let chans: Vec<&Vec<u64>> = inp
                .channels
                .iter()
                .map(|c| tags.channels.get(c).unwrap_or(&empty))
                .collect();
            let first = chans.iter().filter_map(|t| t.first()).min().copied();
            let last = chans.iter().filter_map(|t| t.last()).max().copied();
            let (Some(first), Some(last)) = (first, last) else {
                warn!(
                    "{}: no timestamps on channels {:?}",
                    inp.path.display(),
                    inp.channels
                );
                continue;
            };
            let k0 = first / batch_ps;
            let k1 = last / batch_ps;
            for (slot, times) in chans.iter().enumerate() {
                let mut lo = 0;
                for (seq, kb) in (k0..=k1).enumerate() {
                    let end = (kb + 1).saturating_mul(batch_ps);
                    let hi = lo + times[lo..].partition_point(|&t| t < end);
                    events.push(Event {
                        end_ps: end,
                        declared_end_ps: end,
                        input: k,
                        channel: slot_channel(slot),
                        what: Source::Range {
                            lo,
                            hi,
                            sequence: seq as u64,
                        },
                    });
                    lo = hi;
                }
            }
        }
    }
    events.sort_by_key(|e| e.end_ps);
    for (_, v) in &mut states {
        v.sort_by_key(|r| r.sim_time_ps);
        v.dedup_by_key(|r| r.sim_time_ps);
    }
    Ok((events, states))
}

/// A new epoch for each replay and pass that keeps recorded restarts distinct (SplitMix64 of
/// the recorded epoch, the replay's nonce and the pass).
fn epoch_for(recorded: u64, nonce: u64, pass: u32) -> u64 {
    let mut z = recorded ^ nonce.rotate_left(17) ^ (u64::from(pass) << 48);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn shifted(tags: &[u64], offset_ps: i64, path: &Path) -> Result<Vec<u64>> {
    tags.iter()
        .map(|&t| {
            t.checked_add_signed(offset_ps).with_context(|| {
                format!(
                    "{}: timestamp {t} ps moved by {offset_ps} ps leaves the u64 range",
                    path.display()
                )
            })
        })
        .collect()
}

fn run(args: Args) -> Result<()> {
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    let pace = parse_speed(&args.speed)?;
    anyhow::ensure!(
        args.batch_ms > 0.0 && args.batch_ms.is_finite(),
        "--batch-ms must be > 0"
    );
    anyhow::ensure!(args.state_lead_s >= 0.0, "--state-lead-s must be >= 0");
    let offsets = parse_offsets(&args.offset_ps)?;
    let read = ReadOptions {
        a1: a1::Options {
            keep_flagged: args.keep_flagged_a1,
        },
    };
    let files = args
        .inputs
        .iter()
        .map(|s| map_input(s))
        .collect::<Result<Vec<_>>>()?;
    let inputs = files
        .iter()
        .map(|f| open_input(f, args.from, read, &offsets))
        .collect::<Result<Vec<_>>>()?;
    let batch_ps = (args.batch_ms * 1e9).round() as u64;
    let (events, states) = schedule(&inputs, batch_ps)?;
    if args.print_links {
        let mut links: Vec<String> = Vec::new();
        for inp in &inputs {
            if !links.contains(&inp.link.to_string()) {
                links.push(inp.link.to_string());
            }
        }
        let all_states = inputs
            .iter()
            .all(|inp| states.iter().any(|(l, v)| *l == inp.link && !v.is_empty()));
        // The time the inputs cover, s on their clocks: what a geometry service must predict
        // for inputs without link states (scripts/replay --link).
        let first_ps = events
            .iter()
            .map(|e| e.end_ps)
            .min()
            .unwrap_or(0)
            .saturating_sub(batch_ps);
        let last_ps = events.iter().map(|e| e.end_ps).max().unwrap_or(0);
        println!(
            "{} states={} span_s={},{}",
            links.join(","),
            if all_states { "yes" } else { "no" },
            first_ps as f64 * 1e-12,
            (last_ps.saturating_sub(first_ps)) as f64 * 1e-12
        );
        return Ok(());
    }
    for inp in &inputs {
        info!(
            "{} ({}): link {}, party {}, channels local={} remote={}, offset {} ps",
            inp.path.display(),
            inp.format,
            inp.link,
            inp.party,
            inp.channels[0],
            inp.channels[1],
            inp.offset_ps
        );
    }
    info!(
        "{} batches and {} link states to replay per pass, {} pass(es), speed {}",
        events.len(),
        states.iter().map(|(_, v)| v.len()).sum::<usize>(),
        args.loops,
        args.speed
    );

    // Pacing sleeps end within the timer slack; Linux's default 50 us would dominate the
    // pacing delay.
    // SAFETY: prctl(PR_SET_TIMERSLACK) takes an integer argument and changes only this
    // thread's timer slack; a failure leaves the default, which is harmless.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    let node = create_node(
        &names::node("skyclock-replay", &run_id, &[])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let deadline = Duration::from_millis(args.backpressure_deadline_ms.unwrap_or(match pace {
        Pace::Max => FLOW_CONTROL_DEADLINE_MS,
        Pace::Factor(_) => PACED_DEADLINE_MS,
    }));
    let discards = DiscardCounter::default();
    let mut ports: Vec<Port> = Vec::new();
    for inp in &inputs {
        for channel in [Channel::Local, Channel::Remote] {
            if ports
                .iter()
                .any(|p| p.link == inp.link && p.party == inp.party && p.channel == channel)
            {
                continue;
            }
            let name = names::batch(&run_id, &inp.link, inp.party, channel)?;
            let BatchStream {
                service,
                publisher,
                notifier,
            } = open_batch_stream(&node, &name, &PubSubQos::BATCH, deadline, &discards)?;
            ports.push(Port {
                link: inp.link,
                party: inp.party,
                channel,
                service,
                publisher,
                notifier,
                batches: 0,
                tags: 0,
            });
        }
    }
    let port_of = |inp: &Input, channel: Channel| {
        ports
            .iter()
            .position(|p| p.link == inp.link && p.party == inp.party && p.channel == channel)
            .expect("a port per input channel")
    };
    let event_ports: Vec<usize> = events
        .iter()
        .map(|e| port_of(&inputs[e.input], e.channel))
        .collect();
    let ls_name = names::link_state(&run_id)?;
    let ls_service = open_message_service::<LinkStateMsg>(&node, &ls_name, &PubSubQos::LINK_STATE)?;
    let state_discards = DiscardCounter::default();
    let ls_pub = message_publisher(
        &ls_service,
        &PubSubQos::LINK_STATE,
        deadline,
        &state_discards,
    )?;
    let ls_notifier = open_wakeup_service(&node, &ls_name, &EventQos::WAKEUP)?
        .notifier_builder()
        .create()
        .map_err(iox("create notifier"))?;

    let n = args.expect_subscribers;
    let waiting = |have| info!("waiting for {n} subscriber(s) per batch service (have {have})");
    if !wait_for_subscribers(&node, ports.iter().map(|p| &p.service), n, waiting)
        || (args.expect_subscribers > 0
            && node
                .wait(Duration::from_millis(args.connect_grace_ms))
                .is_err())
    {
        info!("stopped before the first batch");
        return Ok(());
    }
    for p in &ports {
        p.publisher
            .update_connections()
            .map_err(iox("update connections"))?;
    }
    ls_pub
        .update_connections()
        .map_err(iox("update connections"))?;

    let mut log = publish_log(args.publish_log.as_deref())?;
    let nonce = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
        ^ u64::from(std::process::id());
    let lead_ps = (args.state_lead_s * 1e12) as u64;
    let mut pacing = Latency::default();
    let mut states_sent = 0u64;
    let mut stopped = false;
    let base_ps = events.first().map_or(0, |e| e.end_ps);
    'passes: for pass in 0..args.loops.max(1) {
        let started = Instant::now();
        let mut next_state = vec![0usize; states.len()];
        for (e, &pi) in events.iter().zip(&event_ports) {
            // The link states up to this batch's time plus the lead, first.
            for (si, (link, list)) in states.iter().enumerate() {
                let mut sent_any = false;
                while let Some(r) = list.get(next_state[si]) {
                    if r.sim_time_ps > e.end_ps.saturating_add(lead_ps) {
                        break;
                    }
                    ls_pub
                        .send_copy(link_state_msg(*link, r))
                        .map_err(iox("send link state"))?;
                    next_state[si] += 1;
                    states_sent += 1;
                    sent_any = true;
                }
                if sent_any {
                    ls_notifier.notify().map_err(iox("notify link state"))?;
                }
            }
            let scheduled = match pace {
                Pace::Max => Duration::ZERO,
                Pace::Factor(f) => {
                    Duration::from_secs_f64((e.end_ps.saturating_sub(base_ps)) as f64 * 1e-12 / f)
                }
            };
            // Sleep until the scheduled time; the process's timer slack is 1 ns (set at the
            // start), so a sleep overshoots by the wake-up latency only, not the default 50 us.
            if !sleep_until(&node, started, scheduled) {
                stopped = true;
                break 'passes;
            }
            let inp = &inputs[e.input];
            // A native chunk's timestamps are a slice of the mapping (checked: CRC and order).
            let (tags, epoch, sequence): (Cow<'_, [u64]>, u64, u64) = match (&e.what, &inp.data) {
                (
                    Source::Chunk {
                        index,
                        epoch,
                        sequence,
                    },
                    Parsed::Native(rec),
                ) => {
                    let t = rec
                        .timestamps(*index)
                        .with_context(|| format!("{}: chunk {index}", inp.path.display()))?;
                    (t, *epoch, *sequence)
                }
                (Source::Range { lo, hi, sequence }, Parsed::Tags(tags)) => {
                    let slot = usize::from(e.channel.code());
                    let times = tags
                        .channels
                        .get(&inp.channels[slot])
                        .map_or(&[][..], |v| &v[..]);
                    (Cow::Borrowed(&times[*lo..*hi]), 0, *sequence)
                }
                _ => unreachable!("schedule() cuts chunks of native inputs, ranges of the others"),
            };
            let tags = if inp.offset_ps != 0 {
                Cow::Owned(shifted(&tags, inp.offset_ps, inp.path)?)
            } else {
                tags
            };
            let end_ps = match e.declared_end_ps {
                0 => 0,
                end => shifted(&[end], inp.offset_ps, inp.path)?[0],
            };
            let p = &mut ports[pi];
            let header = BatchHeader {
                run_id,
                link_id: p.link,
                epoch: epoch_for(epoch, nonce, pass),
                sequence,
                first_ps: tags.first().copied().unwrap_or(0),
                last_ps: tags.last().copied().unwrap_or(0),
                end_ps,
                count: tags.len() as u64,
                publish_time_ns: 0,
                party: p.party.code(),
                channel: p.channel.code(),
                reserved_0: [0; 6],
            };
            let before = discards.get();
            let sent = publish_batch(&p.publisher, &p.notifier, header, &tags)?;
            if pace != Pace::Max {
                pacing.record(started.elapsed().saturating_sub(scheduled).as_nanos() as u64);
            }
            let lost = discards.get() - before;
            if lost > 0 {
                warn!(
                    link = %p.link, party = %p.party, channel = %p.channel, sequence, lost,
                    "a subscriber's buffer stayed full past the backpressure deadline; batch discarded for it"
                );
                node.try_cleanup_dead_nodes();
            }
            p.batches += 1;
            p.tags += tags.len() as u64;
            if let Some(w) = &mut log {
                writeln!(
                    w,
                    "{},{},{},{},{},{},{},{},{},{},{lost}",
                    p.link,
                    p.party,
                    sent.epoch,
                    sequence,
                    p.channel,
                    sent.count,
                    sent.first_ps,
                    sent.last_ps,
                    sent.end_ps,
                    sent.publish_time_ns
                )?;
                w.flush()?;
            }
        }
        // The states after the last batch.
        for (si, (link, list)) in states.iter().enumerate() {
            for r in &list[next_state[si]..] {
                ls_pub
                    .send_copy(link_state_msg(*link, r))
                    .map_err(iox("send link state"))?;
                states_sent += 1;
            }
        }
        ls_notifier.notify().map_err(iox("notify link state"))?;
        info!(
            pass,
            "pass done in {:.3} s",
            started.elapsed().as_secs_f64()
        );
    }
    let batches: u64 = ports.iter().map(|p| p.batches).sum();
    let tags: u64 = ports.iter().map(|p| p.tags).sum();
    let pct = pacing.percentiles();
    info!(
        stopped_by_signal = stopped,
        "summary: {batches} batches ({tags} tags) and {states_sent} link states published, \
         {} batch and {} state discards; pacing delay p50 {} ns, p99 {} ns, max {} ns ({} batches)",
        discards.get(),
        state_discards.get(),
        pct.p50_ns,
        pct.p99_ns,
        pct.max_ns,
        pct.count
    );
    if let Some(p) = &args.pacing_hgrm {
        std::fs::write(p, pacing.hgrm()).with_context(|| format!("write {}", p.display()))?;
    }
    if let Some(path) = &args.report {
        let streams: Vec<_> = ports
            .iter()
            .map(|p| {
                json!({
                    "link": p.link.to_string(), "party": p.party.name(),
                    "channel": p.channel.name(), "batches": p.batches, "tags": p.tags,
                })
            })
            .collect();
        let report = json!({
            "run_id": args.run_id,
            "speed": args.speed,
            "passes": args.loops,
            "batches": batches,
            "tags": tags,
            "link_states": states_sent,
            "batch_discards": discards.get(),
            "state_discards": state_discards.get(),
            "streams": streams,
            "pacing_delay_ns": percentiles_json(&pct),
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("write {}", path.display()))?;
    }
    // The batch publishers go now, so that an idle-exiting correlator sees the end; the state
    // publisher stays until its subscribers leave, as the geometry service does, so that no
    // undelivered state goes with it.
    drop(ports);
    if !stopped {
        let end = linger(
            || ls_service.dynamic_config().number_of_subscribers(),
            Duration::from_secs_f64(args.linger_max_s),
            |d| Ok(node.wait(d).is_ok()),
        )?;
        if end == LingerEnd::CapReached {
            warn!(
                "link-state subscribers still there after --linger-max-s {} s; leaving",
                args.linger_max_s
            );
        }
    }
    Ok(())
}
