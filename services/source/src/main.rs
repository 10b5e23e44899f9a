//! `skyclock-source`: one party of a link. It emulates only its own two detectors (the sky
//! model, the photon emulator and both nodes' clocks, from the link's shared seed, so that the
//! two parties' pair births agree), and publishes each channel's batches over iceoryx2,
//! written in place in shared memory. B's source also publishes the truth on its own service.
//!
//! The plan (spans, lead, pacing, truth grid) is `skyclock_world::plan`; this binary wires it
//! to the emulator and the ports.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use skyclock_photons::{truth_at, Batch, Emulator, LinkConfig, Side};
use skyclock_service::{read_delays, sleep_until};
use skyclock_wire::ports::{
    create_node, message_publisher, open_batch_stream, open_message_service, publish_batch,
    wait_for_subscribers, BatchPublisher, BatchService, BatchStream, DiscardCounter, Ipc,
};
use skyclock_wire::qos::PubSubQos;
use skyclock_wire::{names, split_span, BatchHeader, Channel, LinkId, Party, RunId, TruthMsg};
use skyclock_world::plan::{Plan, PlanParams, Session};
use skyclock_world::schedule::{link_sessions, run_schedule, PlanFile, SessionSource};
use skyclock_world::{InjectedDelay, LinkSpec};
use tracing::{info, warn};

/// Pacing of the emulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Speed {
    /// Publish each batch when its span has passed in real time (A `lead` ahead of B).
    Real,
    /// As fast as the emulator and the subscribers' backpressure allow.
    Max,
}

/// Emulates one party of a link and publishes its timestamp batches over iceoryx2.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// Run id: the namespace of every service name (letters, digits, '-', '_'; up to 32).
    #[arg(long)]
    run_id: String,
    /// The link: `ID=A~B`, A a ground station (catalogue name or `LAT,LON` in degrees) or a
    /// satellite `M:K`, B a satellite `M:K` (orbit M from 0, satellite K from 1); for example
    /// `ny-0-3=New York~0:3` or `isl=0:3~0:4`. The id (letters, digits, '-', '_'; up to 32)
    /// names the link's services.
    #[arg(
        long,
        default_value = "ny-0-3=New York~0:3",
        allow_hyphen_values = true
    )]
    link: String,
    /// A link plan (`skyclock-ctl link-plan`) instead of --link: emulate this party of every
    /// link in it, each with the plan's seed and sync sessions (--seed, --session-s and
    /// --session-period-s are then the plan's), interleaved in sim time. --publish-log and
    /// --truth-csv then need `{link}` in their paths.
    #[arg(long, conflicts_with_all = ["link", "session_s"])]
    plan: Option<PathBuf>,
    /// Which party this process is: `a` (the ground station, or the satellite with the
    /// smaller `M:K`) or `b`.
    #[arg(long)]
    party: String,
    /// Built-in scenario name (single-orbit, master-clock, realistic) or TOML file.
    #[arg(long, default_value = "realistic")]
    scenario: String,
    /// Channel-delay file (TOML, `[links.<link id>]` with `a_local_ps`, `a_remote_ps`,
    /// `b_local_ps`, `b_remote_ps`): the fixed latency each detector channel adds to its tags,
    /// injected into the emulation as real instruments add it. Default: no delays.
    #[arg(long)]
    delays: Option<PathBuf>,
    /// A one-way delay injected into the photon path towards one party, `LINK:PARTY:PS`: the
    /// party's remote (receiving) channel of that link gains PS ps on every tag, as an attacker
    /// who delays the photons of one direction would make it (the asymmetric-delay attack on
    /// two-way time transfer: delta moves by PS/2, down for `a`, up for `b`). Flags naming
    /// other links are ignored, so that every source of a run can take the same list.
    /// Repeatable.
    #[arg(long = "inject-delay", allow_hyphen_values = true)]
    inject_delays: Vec<String>,
    /// Start of the emulation, s of true time after the scenario epoch (default: near the
    /// closest approach of New York's first pass of 0:3).
    #[arg(long, default_value_t = 16_075.0)]
    at_s: f64,
    /// The same start as UTC (2026-12-25T12:00:00Z), instead of --at-s: seconds after the
    /// scenario's `time.epoch_utc` (elapsed, leap seconds counted).
    #[arg(long, value_name = "UTC", conflicts_with = "at_s")]
    at: Option<String>,
    /// Duration on B's clock, s. A emulates its lead (see --offset-range-ms) more on each side.
    #[arg(long, default_value_t = 20.0)]
    duration_s: f64,
    /// Length of each sync session, s: the link runs at photon level only in sessions of this
    /// length, one every --session-period-s from --at-s, and only those in which the two
    /// parties see each other (at the session's start). The correlator skips the gaps and
    /// acquires each session afresh; between sessions the nodes' clocks run free (holdover).
    /// Default: the scenario's `[sessions]` schedule, or else one session over the whole run.
    #[arg(long)]
    session_s: Option<f64>,
    /// Period of the sync sessions, s (with --session-s). At --speed max sim time jumps over
    /// the gaps, so a day costs what its sessions cost; at --speed real the source sleeps
    /// through them. Default: the scenario's `[sessions]` period, or else 600 s.
    #[arg(long)]
    session_period_s: Option<f64>,
    /// Batch length on this party's clock, ms; batches are cut at multiples of it. A batch
    /// longer than the wire's largest slice (65 536 tags) is split into several.
    #[arg(long, default_value_t = 10.0)]
    batch_ms: f64,
    /// The link's shared seed: both parties must use the same one.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Clock offset injected on B's clock, ps (both parties must use the same value).
    #[arg(long, default_value_t = 4.2e6, allow_negative_numbers = true)]
    delta_ps: f64,
    /// Fractional frequency offset injected on B's clock (dimensionless; both parties must use
    /// the same value).
    #[arg(long, default_value_t = 3e-10, allow_negative_numbers = true)]
    freq_offset: f64,
    /// SPDC pair rate of each party's source, pairs/s (default: the scenario's, 1e7).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Pacing: `real` publishes each batch when its time has come; `max` as fast as possible.
    #[arg(long, value_enum, default_value_t = Speed::Real)]
    speed: Speed,
    /// Subscribers each of this party's batch services must have before the first batch.
    /// 0 starts at once; early batches may then be lost to iceoryx2's lazy connections.
    #[arg(long, default_value_t = 1)]
    expect_subscribers: usize,
    /// After the subscribers are there, wait this long before the first batch, ms: a
    /// subscriber connects to a new publisher only at its next receive, and iceoryx2 drops,
    /// uncounted, what a full buffer of a not-yet-connected subscriber cannot take.
    #[arg(long, default_value_t = 500)]
    connect_grace_ms: u64,
    /// The correlator's offset search half-range, ms; sets A's lead (must match the
    /// correlator's --offset-range-ms).
    #[arg(long, default_value_t = 100.0)]
    offset_range_ms: f64,
    /// The correlator's grid interval, ms; B publishes the truth at each interval's centre
    /// (must match the correlator's --interval-ms).
    #[arg(long, default_value_t = 100.0)]
    interval_ms: f64,
    /// How long a send retries on a subscriber's full buffer before it discards the batch for
    /// that subscriber (counted), ms.
    #[arg(long, default_value_t = 200)]
    backpressure_deadline_ms: u64,
    /// CSV of every batch published: epoch, sequence, channel, count, first_ps, last_ps,
    /// end_ps, publish_time_ns, discards (subscribers that did not get it). Default: none.
    #[arg(long)]
    publish_log: Option<PathBuf>,
    /// B only: CSV of the truth at each grid centre (b_time_ps, delta_ps, t_ab_ps, t_ba_ps,
    /// range_rate_mps, nonreciprocity_ps), for reports. Default: none.
    #[arg(long)]
    truth_csv: Option<PathBuf>,
}

/// One channel's ports and counters.
struct Stream {
    channel: Channel,
    service: BatchService,
    publisher: BatchPublisher,
    notifier: Notifier<Ipc>,
    sequence: u64,
    tags: u64,
}

fn main() {
    skyclock_service::main_with(|| run(Args::parse()));
}

/// One link this process emulates: its configuration, sessions, emulator, ports and files.
struct LinkRun {
    link_id: LinkId,
    link: skyclock_sky::Link,
    cfg: LinkConfig,
    schedule: Vec<Session>,
    plans: Vec<Plan>,
    emulator: Emulator,
    streams: Vec<Stream>,
    truth: Option<iceoryx2::port::publisher::Publisher<Ipc, TruthMsg, ()>>,
    truth_csv: Option<BufWriter<File>>,
    log: Option<BufWriter<File>>,
}

/// A link to emulate: its `ID=A~B`, its photon seed, and its session starts (from a plan), or
/// `None` for the command line's schedule.
struct LinkInput {
    spec: String,
    seed: u64,
    sessions_s: Option<Vec<f64>>,
    session_s: Option<f64>,
}

/// Creates the CSV file `path` and writes its header line.
fn csv_file(path: &std::path::Path, header: &str) -> Result<BufWriter<File>> {
    let mut w =
        BufWriter::new(File::create(path).with_context(|| format!("create {}", path.display()))?);
    writeln!(w, "{header}")?;
    Ok(w)
}

/// A per-link file path: `{link}` in it is replaced by the link id. With several links the
/// path must have it, or every link would write one file.
fn per_link_path(
    path: &std::path::Path,
    link_id: &LinkId,
    links: usize,
    flag: &str,
) -> Result<PathBuf> {
    let text = path.display().to_string();
    if text.contains("{link}") {
        Ok(PathBuf::from(text.replace("{link}", &link_id.to_string())))
    } else if links > 1 {
        anyhow::bail!("{flag} {text}: with several links (--plan) the path needs {{link}}, which each link's id replaces")
    } else {
        Ok(path.to_path_buf())
    }
}

fn run(args: Args) -> Result<()> {
    let party = Party::from_name(&args.party).context("--party")?;
    let side = match party {
        Party::A => Side::A,
        Party::B => Side::B,
    };
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    let scenario = skyclock_world::load_scenario(&args.scenario)?;
    let args = Args {
        at_s: scenario
            .time
            .resolve_at_s(args.at_s, args.at.as_deref())
            .context("--at")?,
        ..args
    };
    let (session_s, period_s) = run_schedule(&scenario, args.session_s, args.session_period_s);
    let inputs: Vec<LinkInput> = match &args.plan {
        Some(path) => {
            let plan = PlanFile::read(path, &scenario)?;
            plan.links
                .iter()
                .map(|l| LinkInput {
                    spec: l.spec.clone(),
                    seed: l.seed,
                    sessions_s: Some(l.sessions_s.clone()),
                    session_s: Some(plan.session_s),
                })
                .collect()
        }
        None => vec![LinkInput {
            spec: args.link.clone(),
            seed: args.seed,
            sessions_s: None,
            session_s,
        }],
    };
    let n_links = inputs.len();
    let node_detail = match &args.plan {
        Some(_) => "plan".to_string(),
        None => LinkSpec::parse(&args.link, &scenario)
            .context("--link")?
            .id
            .to_string(),
    };
    let node = create_node(
        &names::node("skyclock-source", &run_id, &[&node_detail, party.name()])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let discards = DiscardCounter::default();
    let truth_discards = DiscardCounter::default();
    let deadline = Duration::from_millis(args.backpressure_deadline_ms);
    let constellation = skyclock_sky::Constellation::new(&scenario);
    let mut runs = Vec::with_capacity(n_links);
    let mut scheduled = 0usize;
    for input in inputs {
        let LinkSpec { id: link_id, link } =
            LinkSpec::parse(&input.spec, &scenario).context("--link")?;
        let mut cfg = LinkConfig::from_sky(&scenario, &link, input.seed);
        configure(&args, &link_id, &mut cfg)?;
        let params = |start_s: f64, duration_s: f64| PlanParams {
            start_s,
            duration_s,
            batch_ps: (args.batch_ms * 1e9).round() as u64,
            offset_range_ps: args.offset_range_ms * 1e9,
            interval_ps: (args.interval_ms * 1e9).round() as u64,
        };
        // The sync sessions in which the link is visible: the schedule (the plan's, or the
        // command line's or the scenario's), then the sky model's visibility at each session's
        // start (both parties and the geometry service compute the same list).
        let source = match (&input.sessions_s, input.session_s) {
            (Some(starts), Some(len)) => SessionSource::Plan {
                starts_s: starts,
                session_s: len,
            },
            _ => SessionSource::Run {
                start_s: args.at_s,
                duration_s: args.duration_s,
                session_s: input.session_s,
                period_s,
            },
        };
        let (n, schedule) = link_sessions(&scenario, &constellation, &link, source)?;
        scheduled += n;
        let plans = schedule
            .iter()
            .map(|s| Plan::new(&cfg, side, &params(s.start_s, s.duration_s)))
            .collect::<Result<Vec<_>, _>>()?;
        let emulator = Emulator::new(cfg.clone(), side)?;
        for (s, plan) in schedule.iter().zip(&plans) {
            emulator.check_start(s.start_s - plan.lead_ps as f64 * 1e-12)?;
        }
        let qos = PubSubQos::BATCH;
        let mut streams = Vec::new();
        for channel in [Channel::Local, Channel::Remote] {
            let name = names::batch(&run_id, &link_id, party, channel)?;
            let BatchStream {
                service,
                publisher,
                notifier,
            } = open_batch_stream(&node, &name, &qos, deadline, &discards)?;
            streams.push(Stream {
                channel,
                service,
                publisher,
                notifier,
                sequence: 0,
                tags: 0,
            });
        }
        let truth = if party == Party::B {
            let name = names::truth(&run_id, &link_id)?;
            let svc = open_message_service::<TruthMsg>(&node, &name, &PubSubQos::TRUTH)?;
            Some(message_publisher(
                &svc,
                &PubSubQos::TRUTH,
                deadline,
                &truth_discards,
            )?)
        } else {
            None
        };
        let truth_csv = match &args.truth_csv {
            Some(p) if party == Party::B => Some(csv_file(
                &per_link_path(p, &link_id, n_links, "--truth-csv")?,
                "b_time_ps,delta_ps,t_ab_ps,t_ba_ps,range_rate_mps,nonreciprocity_ps",
            )?),
            _ => None,
        };
        let log = match &args.publish_log {
            Some(p) => Some(csv_file(
                &per_link_path(p, &link_id, n_links, "--publish-log")?,
                "epoch,sequence,channel,count,first_ps,last_ps,end_ps,publish_time_ns,discards",
            )?),
            None => None,
        };
        runs.push(LinkRun {
            link_id,
            link,
            cfg,
            schedule,
            plans,
            emulator,
            streams,
            truth,
            truth_csv,
            log,
        });
    }
    let sessions_run: usize = runs.iter().map(|r| r.plans.len()).sum();
    let sessions_on = session_s.is_some() || args.plan.is_some();
    if sessions_on {
        info!(
            "{sessions_run} of {scheduled} scheduled sync sessions over {n_links} link(s) have \
             their link in view"
        );
    }

    // A new epoch on every start: the wall clock in ns, mixed with the pid so that two
    // sources started in the same ns still differ.
    let base_epoch = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
        ^ (u64::from(std::process::id()) << 48);
    for r in &runs {
        if let Some(plan) = r.plans.first() {
            info!(
                run = %run_id, link = %r.link_id, party = %party, epoch = base_epoch,
                start_ps = plan.start_ps, end_ps = plan.end_ps, lead_ps = plan.lead_ps,
                sessions = r.plans.len(),
                "source ready: {}", r.link.name()
            );
        } else {
            warn!(link = %r.link_id, "the link is in view in none of its sessions: nothing to emulate");
        }
    }

    let n = args.expect_subscribers;
    let waiting = |have| info!("waiting for {n} subscriber(s) per channel (have {have})");
    let services = runs
        .iter()
        .flat_map(|r| r.streams.iter().map(|s| &s.service));
    if !wait_for_subscribers(&node, services, n, waiting) {
        info!("stopped before the first batch");
        return Ok(());
    }
    if args.expect_subscribers > 0
        && node
            .wait(Duration::from_millis(args.connect_grace_ms))
            .is_err()
    {
        info!("stopped before the first batch");
        return Ok(());
    }
    for s in runs.iter().flat_map(|r| &r.streams) {
        s.publisher
            .update_connections()
            .map_err(|e| anyhow::anyhow!("update connections: {e:?}"))?;
    }

    // Every batch of every session of every link, in the order of its release at real speed
    // (a session's offset from the run's start, then its plan's release of the batch's end):
    // so several links interleave in sim time, as their photons would arrive, also at max speed.
    // With sessions, each session ends with an empty batch per channel whose end edge declares
    // the channel complete up to the link's next session (or the run's end): the correlator
    // then knows the session is over and frees the link's buffers until it runs again (a
    // day's 170 links otherwise each hold their last session's tags).
    let run_end_ps = ((args.at_s + args.duration_s) * 1e12) as u64;
    let mut work: Vec<(Duration, usize, usize, u64, u64, Option<u64>)> = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        for (j, (session, plan)) in r.schedule.iter().zip(&r.plans).enumerate() {
            let session_offset = Duration::from_secs_f64((session.start_s - args.at_s).max(0.0));
            let mut last = None;
            for (start, end) in plan.batches() {
                let release = session_offset + Duration::from_nanos(plan.release_ps(end) / 1000);
                work.push((release, i, j, start, end, None));
                last = Some((release, end));
            }
            if let (Some((release, end)), true) = (last, sessions_on) {
                let next = r.plans.get(j + 1).map_or(run_end_ps, |p| p.start_ps);
                if next > end {
                    work.push((release, i, j, end, end, Some(next)));
                }
            }
        }
    }
    work.sort_by_key(|w| (w.0, w.1, w.3, w.5.is_some()));

    let started = Instant::now();
    let mut batch = Batch::default();
    let mut batches = 0u64;
    let mut stopped = false;
    // One epoch over every session: a session is not a restart. The correlator skips the gap
    // between sessions in the data and acquires the next one afresh.
    let epoch = base_epoch;
    let mut markers = 0u64;
    for &(release, i, j, start, end, declared) in &work {
        let r = &mut runs[i];
        let end = match declared {
            Some(next) => {
                batch.local_ps.clear();
                batch.remote_ps.clear();
                markers += 1;
                next
            }
            None => {
                r.emulator.batch_into(start, end, &mut batch)?;
                end
            }
        };
        let release = match args.speed {
            Speed::Real => release,
            Speed::Max => Duration::ZERO,
        };
        if !sleep_until(&node, started, release) {
            stopped = true;
            break;
        }
        for s in &mut r.streams {
            let tags = match s.channel {
                Channel::Local => &batch.local_ps,
                Channel::Remote => &batch.remote_ps,
            };
            // Batches longer than the wire's largest slice go as several, each with its end.
            for (chunk, chunk_end_ps) in split_span(tags, end, PubSubQos::BATCH.max_slice_len) {
                let before = discards.get();
                let header = BatchHeader {
                    run_id,
                    link_id: r.link_id,
                    epoch,
                    sequence: s.sequence,
                    first_ps: chunk.first().copied().unwrap_or(0),
                    last_ps: chunk.last().copied().unwrap_or(0),
                    end_ps: chunk_end_ps,
                    count: chunk.len() as u64,
                    publish_time_ns: 0,
                    party: party.code(),
                    channel: s.channel.code(),
                    reserved_0: [0; 6],
                };
                let publish_time_ns =
                    publish_batch(&s.publisher, &s.notifier, header, chunk)?.publish_time_ns;
                let lost = discards.get() - before;
                if lost > 0 {
                    warn!(
                        link = %r.link_id, channel = %s.channel, sequence = s.sequence, lost,
                        "a subscriber's buffer stayed full past the backpressure deadline; \
                         batch discarded for it"
                    );
                    node.try_cleanup_dead_nodes();
                }
                if let Some(w) = &mut r.log {
                    writeln!(
                        w,
                        "{epoch},{},{},{},{},{},{},{publish_time_ns},{lost}",
                        s.sequence,
                        s.channel,
                        header.count,
                        header.first_ps,
                        header.last_ps,
                        header.end_ps
                    )?;
                    // Flushed per batch: the log is the ground truth of loss, also after a
                    // `kill -9`.
                    w.flush()?;
                }
                s.sequence += 1;
                s.tags += chunk.len() as u64;
            }
        }
        if declared.is_some() {
            continue;
        }
        batches += 1;
        if let Some(p) = &r.truth {
            for t in r.plans[j].truth_times(start, end) {
                let tr = truth_at(&r.cfg, t);
                let msg = TruthMsg {
                    link_id: r.link_id,
                    b_time_ps: t,
                    delta_ps: tr.delta_ps,
                    t_ab_ps: tr.t_ab_ps,
                    t_ba_ps: tr.t_ba_ps,
                    range_rate_mps: tr.range_rate_mps,
                    nonreciprocity_ps: tr.nonreciprocity_ps,
                };
                p.send_copy(msg)
                    .map_err(|e| anyhow::anyhow!("send truth: {e:?}"))?;
                if let Some(w) = &mut r.truth_csv {
                    writeln!(
                        w,
                        "{t},{},{},{},{},{}",
                        tr.delta_ps,
                        tr.t_ab_ps,
                        tr.t_ba_ps,
                        tr.range_rate_mps,
                        tr.nonreciprocity_ps
                    )?;
                    w.flush()?;
                }
            }
        }
    }
    let streams = || runs.iter().flat_map(|r| &r.streams);
    let tags: u64 = streams().map(|s| s.tags).sum();
    let published: u64 = streams().map(|s| s.sequence).sum();
    info!(
        stopped_by_signal = stopped,
        links = n_links,
        session_end_markers = markers,
        emulated_batches = batches,
        published_batches = published,
        tags,
        discards = discards.get(),
        truth_discards = truth_discards.get(),
        elapsed_s = started.elapsed().as_secs_f64(),
        "summary: {batches} spans, {published} batches, {tags} tags published, {} discarded for slow or dead subscribers",
        discards.get()
    );
    Ok(())
}

/// The command line's changes to a link's configuration: channel delays from --delays, the
/// injected one-way delays naming this link, B's clock offset and frequency, the pair rate.
fn configure(args: &Args, link_id: &LinkId, cfg: &mut LinkConfig) -> Result<()> {
    if let Some(path) = &args.delays {
        // The instrument delays of this link's four channels, as real detectors add them
        // (docs/model.md section 8); every source of the link reads the same file.
        let d = read_delays(path)?
            .link(&link_id.to_string())
            .with_context(|| format!("--delays {}", path.display()))?;
        cfg.a.local.delay_ps = d.a_local_ps;
        cfg.a.remote.delay_ps = d.a_remote_ps;
        cfg.b.local.delay_ps = d.b_local_ps;
        cfg.b.remote.delay_ps = d.b_remote_ps;
        info!(
            "channel delays injected from {}: A local {} ps, A remote {} ps, B local {} ps, B remote {} ps (delta bias if uncalibrated {} ps)",
            path.display(), d.a_local_ps, d.a_remote_ps, d.b_local_ps, d.b_remote_ps, d.delta_bias_ps()
        );
    }
    for text in &args.inject_delays {
        let d = InjectedDelay::parse(text).context("--inject-delay")?;
        if d.link == *link_id {
            let channel = match d.party {
                Party::A => &mut cfg.a.remote,
                Party::B => &mut cfg.b.remote,
            };
            channel.delay_ps += d.delay_ps;
            warn!(
                "injected a one-way delay of {} ps into party {}'s remote channel of {link_id}: \
                 delta is biased by {} ps",
                d.delay_ps,
                d.party,
                d.delta_bias_ps()
            );
        }
    }
    cfg.b.clock.offset_ps = args.delta_ps;
    cfg.b.clock.freq_offset = args.freq_offset;
    if let Some(r) = args.rate_hz {
        cfg.a.source_rate_hz = r;
        cfg.b.source_rate_hz = r;
    }
    Ok(())
}
