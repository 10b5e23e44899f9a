//! `skyclock-correlator`: subscribes to both parties' four batch streams of each link and to
//! the predicted link states, feeds them to the streaming correlator (through
//! `skyclock_pipeline::feed`), publishes the sync estimates, writes them as CSV (and, at exit,
//! as a figure of their residuals from the fitted clock model), and keeps latency histograms.
//! It knows only timestamps and predicted numbers: it never opens a truth service, and does not
//! depend on the emulator or the sky model.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use serde_json::{json, Value};
use skyclock_correlate::{AcquireParams, AuxSample, ChannelDelays, CorrelatorParams};
use skyclock_pipeline::convert::{estimate_msg, STREAMS};
use skyclock_pipeline::feed::LinkFeed;
use skyclock_pipeline::fit::weighted_line;
use skyclock_pipeline::latency::{Latencies, Latency};
use skyclock_pipeline::lead::LeadGate;
use skyclock_pipeline::sequence::Arrival;
use skyclock_pipeline::silence::{SilenceEvent, SilenceWatch};
use skyclock_plots::estimates::{
    estimates_png, no_fit_png, ClockModel, Estimate, Estimates, State,
};
use skyclock_service::{iox, main_with, parse_link_ids, read_delays, IdleWatch, RunSubscriptions};
use skyclock_wire::clock::monotonic_ns;
use skyclock_wire::ports::{
    create_node, message_publisher, open_message_service, open_wakeup_service, DiscardCounter, Ipc,
};
use skyclock_wire::qos::{EventQos, PubSubQos, BACKPRESSURE_DEADLINE};
use skyclock_wire::{
    names, BatchHeader, Channel, LinkId, LinkStateMsg, Party, RunId, SyncEstimateMsg, SyncStatus,
};
use tracing::{info, warn};

/// Correlates the links of a run live, over iceoryx2.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// Run id: the namespace of every service name.
    #[arg(long)]
    run_id: String,
    /// Link ids to correlate, comma-separated or repeated.
    #[arg(long = "links", value_delimiter = ',', default_value = "ny-0-3")]
    links: Vec<String>,
    /// The grid interval on B's clock, ms: one estimate per interval (sources' --interval-ms).
    #[arg(long, default_value_t = 100.0)]
    interval_ms: f64,
    /// Intervals per acquisition span.
    #[arg(long, default_value_t = 10)]
    acquisition_intervals: u32,
    /// Half-width of the searched offset range for T_AB and T_BA, ms (sources'
    /// --offset-range-ms).
    #[arg(long, default_value_t = 100.0)]
    offset_range_ms: f64,
    /// Do not use the predicted link states (range rate, non-reciprocity); no geometry
    /// service is then needed.
    #[arg(long)]
    no_aux: bool,
    /// Channel-delay calibration file (TOML, `[links.<link id>]` with `a_local_ps`,
    /// `a_remote_ps`, `b_local_ps`, `b_remote_ps`, ps): the known delays, subtracted from
    /// every estimate. Every correlated link needs a table. Default: no delays known, and an
    /// unknown delay biases delta by half the difference it makes between the directions.
    #[arg(long)]
    delays: Option<PathBuf>,
    /// Search each peak within +-offset range of its predicted light time (from the geometry
    /// service's range and non-reciprocity) instead of around 0. The offset range then only
    /// has to cover the clock offset and the ephemeris error: `--offset-range-ms 1` finds the
    /// weak links between satellites (thousands of km, 1e-4 transmission) that a +-100 ms
    /// search cannot. Needs the predicted states (not with --no-aux). The coarse search then
    /// also histograms the candidate pairs directly when they number at most 3e8 per
    /// direction and span, instead of folding.
    #[arg(long)]
    search_around_light_time: bool,
    /// Half-width of the first drift search around the predicted range rate's `v/c`
    /// (dimensionless): what the clocks' frequency offsets and the ephemeris' range-rate
    /// error can add. The coarse search's window, and with it the weakest link it finds,
    /// grows as this shrinks (model.md section 10): links between satellites, with known
    /// ephemerides and atomic clocks, need about 1e-8.
    #[arg(long, default_value_t = 2e-6)]
    guided_drift_range: f64,
    /// Use the predicted range rate but not the predicted non-reciprocity (subtract 0).
    #[arg(long)]
    no_nonreciprocity_correction: bool,
    /// Leave a party's batches waiting in shared memory while its data runs more than this
    /// far ahead of the other party's, in their own clocks, s: its source then waits in its
    /// backpressure instead of this process buffering the lead (at `--speed max` the faster
    /// source runs ahead without limit: 2.2 GB at two hours of the master clock). The
    /// sources' `--backpressure-deadline-ms` must outlast the wait, or they discard (with a
    /// count). Must exceed party A's lead (0.21 s) and the offset range. Default: no limit.
    #[arg(long)]
    max_party_lead_s: Option<f64>,
    /// Spin on the subscribers instead of sleeping in a WaitSet: a core for lower latency.
    #[arg(long)]
    busy_poll: bool,
    /// Directory of the per-link estimate CSVs (`estimates-<link>.csv`) and the latency
    /// histograms (`latency-<name>.hgrm`, or `latency-<name>-<instance>.hgrm`).
    #[arg(long, default_value = ".")]
    out_dir: PathBuf,
    /// A name for this correlator when several share a run and an --out-dir (each serving
    /// its own links): its latency histograms carry it, so that none overwrites another's.
    /// Letters, digits, `-` and `_`.
    #[arg(long)]
    instance: Option<String>,
    /// JSON report written at exit (links, estimates, losses, latency percentiles).
    /// Default: none.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Seconds between percentile summaries on the log.
    #[arg(long, default_value_t = 5.0)]
    summary_every_s: f64,
    /// Exit once every batch stream has had data and has no publisher left (the sources are
    /// done) and everything received is processed.
    #[arg(long)]
    exit_when_idle: bool,
    /// With --exit-when-idle: how long a stream may go without any publisher, having had no
    /// data, before it is given up (a source that never started or died before its first
    /// batch), s.
    #[arg(long, default_value_t = 30.0)]
    idle_grace_s: f64,
    /// How long a stream that has delivered may bring nothing before its link is reported
    /// lost (its source, or the bridge that carries it from another host, is gone), s; the
    /// link is reported recovered when batches come again. A declared gap between sessions
    /// is not silence. 0 turns the watch off.
    #[arg(long, default_value_t = 2.0)]
    silence_s: f64,
}

/// The silence watch of the receiving thread, and what it saw.
struct Silences {
    watch: SilenceWatch,
    started: Instant,
    /// (stream index, lost at s since start, silent s when reported, back after s).
    records: Vec<(usize, f64, f64, Option<f64>)>,
}

impl Silences {
    fn arrival(&mut self, subs: &RunSubscriptions, i: usize, header: &BatchHeader, now: Instant) {
        if let Some(SilenceEvent::Back { silent_for, .. }) = self.watch.arrival(i, header, now) {
            let p = &subs.ports[i];
            info!(
                link = %subs.link_ids[p.link], party = p.party.name(), channel = p.channel.name(),
                "link {} recovered: {}/{} delivers again after {:.2} s without a batch",
                subs.link_ids[p.link], p.party.name(), p.channel.name(), silent_for.as_secs_f64()
            );
            if let Some(r) = self.records.iter_mut().rev().find(|r| r.0 == i) {
                r.3 = Some(silent_for.as_secs_f64());
            }
        }
    }

    fn check(&mut self, subs: &RunSubscriptions, now: Instant, held: impl Fn(usize) -> bool) {
        for e in self.watch.check(now, held) {
            let SilenceEvent::Lost { stream, silent_for } = e else {
                continue;
            };
            let p = &subs.ports[stream];
            warn!(
                link = %subs.link_ids[p.link], party = p.party.name(), channel = p.channel.name(),
                "link {} lost: no batch on {}/{} for {:.2} s (its source, or the bridge that \
                 carries it from another host, is gone)",
                subs.link_ids[p.link], p.party.name(), p.channel.name(), silent_for.as_secs_f64()
            );
            let at = now.saturating_duration_since(self.started).as_secs_f64();
            self.records
                .push((stream, at, silent_for.as_secs_f64(), None));
        }
    }
}

/// What the receiving thread hands to the correlating thread.
enum Msg {
    /// A batch, copied out of shared memory (the correlator buffers its spans anyway).
    Batch {
        link: usize,
        party: Party,
        channel: Channel,
        header: BatchHeader,
        tags: Vec<u64>,
        received_ns: u64,
    },
    /// A predicted link state.
    State(LinkStateMsg),
}

/// One link's ports and outputs, owned by the correlating thread.
struct LinkRun {
    r: LinkResult,
    publisher: Publisher<Ipc, SyncEstimateMsg, ()>,
    notifier: Notifier<Ipc>,
    csv: BufWriter<File>,
}

/// One link's feed and what it produced.
struct LinkResult {
    id: LinkId,
    feed: LinkFeed,
    last: Option<SyncEstimateMsg>,
    last_locked: Option<SyncEstimateMsg>,
    estimates: u64,
    locked: u64,
    /// (interval, delta ps) of every locked estimate, for the stability analysis at exit.
    locked_series: Vec<(u64, f64)>,
    /// Every estimate's time, status, delta and sigma, for the figure at exit.
    timeline: Vec<Estimate>,
    /// Predicted link states received for this link (0: no range-rate prior and no
    /// non-reciprocity correction was applied).
    states: u64,
}

/// Messages the receiving thread may queue for the correlating thread before it blocks.
const WORKER_QUEUE: usize = 1024;

/// The most candidate pairs per direction for which the coarse search histograms them directly
/// (`AcquireParams::direct_max_pairs`) with `--search-around-light-time`: a few tenths of a
/// second of one core.
const DIRECT_MAX_PAIRS: f64 = 3e8;

fn main() {
    main_with(|| run(Args::parse()));
}

fn run(args: Args) -> Result<()> {
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    if let Some(i) = &args.instance {
        skyclock_wire::validate_id("--instance", i)?;
    }
    let params = CorrelatorParams {
        interval_ps: (args.interval_ms * 1e9).round() as u64,
        acquisition_intervals: args.acquisition_intervals,
        acquire: AcquireParams {
            offset_range_ps: args.offset_range_ms * 1e9,
            guided_drift_range: args.guided_drift_range,
            direct_max_pairs: if args.search_around_light_time {
                DIRECT_MAX_PAIRS
            } else {
                0.0
            },
            ..AcquireParams::default()
        },
        use_aux: !args.no_aux,
        search_around_light_time: args.search_around_light_time,
        ..CorrelatorParams::default()
    };
    params.validate()?;
    let link_ids = parse_link_ids(&args.links)?;
    // Each link's parameters: the shared ones, with that link's calibrated channel delays.
    let link_params = match &args.delays {
        None => vec![params.clone(); link_ids.len()],
        Some(path) => {
            let file = read_delays(path)?;
            link_ids
                .iter()
                .map(|id| -> Result<CorrelatorParams> {
                    let d = file
                        .link(&id.to_string())
                        .with_context(|| format!("--delays {}", path.display()))?;
                    info!(
                        link = %id,
                        "channel delays subtracted: A local {} ps, A remote {} ps, B local {} ps, B remote {} ps (delta correction {} ps)",
                        d.a_local_ps, d.a_remote_ps, d.b_local_ps, d.b_remote_ps, d.delta_bias_ps()
                    );
                    let mut p = params.clone();
                    p.delays = ChannelDelays {
                        a_local_ps: d.a_local_ps,
                        a_remote_ps: d.a_remote_ps,
                        b_local_ps: d.b_local_ps,
                        b_remote_ps: d.b_remote_ps,
                    };
                    p.validate()?;
                    Ok(p)
                })
                .collect::<Result<_>>()?
        }
    };
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("create {}", args.out_dir.display()))?;
    let node = create_node(
        &names::node("skyclock-correlator", &run_id, &[])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let subs = RunSubscriptions::open(&node, &run_id, &link_ids, !args.busy_poll)?;
    // Batches received per port of `subs`.
    let mut received = vec![0u64; subs.ports.len()];
    let mut gate = match args.max_party_lead_s {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            anyhow::bail!("--max-party-lead-s {s}: must be a positive number of seconds")
        }
        Some(s) => Some(Gate::new(&subs, (s * 1e12).round() as u64)),
        None => None,
    };

    // The correlating thread: a single poll can take longer than the backpressure deadline
    // (an acquisition over its span), so receiving must not wait for it, or the sources would
    // discard batches meanwhile. The queue is bounded (`WORKER_QUEUE` messages, a few seconds of
    // a link's batches): if correlating falls behind for longer, receiving blocks, the
    // subscribers' buffers fill, and the sources' backpressure deadline discards with a count,
    // instead of this process growing without limit.
    let (tx, rx) = mpsc::sync_channel::<Msg>(WORKER_QUEUE);
    let worker = {
        let (run_id, link_ids) = (run_id, link_ids.clone());
        let out_dir = args.out_dir.clone();
        let nonreciprocity = !args.no_nonreciprocity_correction;
        let every = Duration::from_secs_f64(args.summary_every_s.max(0.1));
        std::thread::Builder::new()
            .name("correlate".into())
            .spawn(move || {
                correlate(
                    rx,
                    run_id,
                    &link_ids,
                    link_params,
                    &out_dir,
                    nonreciprocity,
                    every,
                )
            })
            .context("spawn the correlating thread")?
    };

    // A subscriber connects to the publishers there are at each receive, which this loop
    // calls at least every 100 ms (the WaitSet timeout); the sources wait longer than that
    // after seeing it (their --connect-grace-ms), so no early batch meets an unconnected,
    // full buffer, which iceoryx2 would skip uncounted.
    if !(args.silence_s.is_finite() && args.silence_s >= 0.0) {
        anyhow::bail!(
            "--silence-s {}: must be 0 (off) or a positive number of seconds",
            args.silence_s
        );
    }
    let mut silences = (args.silence_s > 0.0).then(|| Silences {
        watch: SilenceWatch::new(subs.ports.len(), Duration::from_secs_f64(args.silence_s)),
        started: Instant::now(),
        records: Vec::new(),
    });
    receive_all(&subs, &mut received, gate.as_mut(), silences.as_mut(), &tx)?;
    info!(
        run = %run_id, links = ?args.links, busy_poll = args.busy_poll, use_aux = params.use_aux,
        "correlator ready"
    );
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(iox("create waitset"))?;
    let _guards = subs.attach(&waitset)?;
    let mut last_check = Instant::now();
    let mut spins = 0u64;
    let mut stop_reason = "signal";
    let mut idle = IdleWatch::new(
        subs.ports.len(),
        Duration::from_secs_f64(args.idle_grace_s),
        Instant::now(),
    );
    loop {
        if args.busy_poll {
            spins += 1;
            if spins.is_multiple_of(4096) && node.wait(Duration::ZERO).is_err() {
                break;
            }
        } else if !subs.wait(&node, &waitset, Duration::from_millis(100))? {
            break;
        }
        let n = receive_all(&subs, &mut received, gate.as_mut(), silences.as_mut(), &tx)?;
        if let Some(w) = silences.as_mut() {
            w.check(&subs, Instant::now(), |i| {
                gate.as_ref().is_some_and(|g| g.held[i])
            });
        }
        if n == 0 && last_check.elapsed() >= Duration::from_millis(100) {
            last_check = Instant::now();
            // Frees the slots of dead sources (kill -9), so that their services can go.
            node.try_cleanup_dead_nodes();
            if args.exit_when_idle
                && subs.producers_done(&mut idle, Instant::now(), |i| received[i] > 0)
            {
                stop_reason = "sources done";
                break;
            }
        }
    }
    info!("stopping ({stop_reason}); finishing what was received");
    if let Some(g) = &gate {
        info!(
            holds = g.holds,
            max_party_lead_s = args.max_party_lead_s,
            "lead gate: {} times a party's batches were left waiting because it ran more than \
             {} s ahead of the other",
            g.holds,
            args.max_party_lead_s.unwrap_or(0.0)
        );
    }
    drop(tx);
    let (links, lat) = worker
        .join()
        .map_err(|_| anyhow::anyhow!("the correlating thread panicked"))??;
    print_summary(&links, &lat);
    for (name, l) in [
        ("ipc", &lat.ipc),
        ("processing", &lat.processing),
        ("end_to_end", &lat.end_to_end),
    ] {
        let file = match &args.instance {
            Some(i) => format!("latency-{name}-{i}.hgrm"),
            None => format!("latency-{name}.hgrm"),
        };
        let p = args.out_dir.join(file);
        std::fs::write(&p, l.hgrm()).with_context(|| format!("write {}", p.display()))?;
    }
    if let Some(p) = &args.report {
        write_report(p, &links, &lat, &args, &subs, silences.as_ref())?;
        info!("report written to {}", p.display());
    }
    Ok(())
}

/// The lead gate of `--max-party-lead-s` and the epoch each port saw last.
struct Gate {
    lead: LeadGate,
    epochs: Vec<Option<u64>>,
    /// Whether each port is held now.
    held: Vec<bool>,
    /// How many times a port's batches began to be left waiting.
    holds: u64,
}

impl Gate {
    fn new(subs: &RunSubscriptions, max_lead_ps: u64) -> Gate {
        Gate {
            lead: LeadGate::new(subs.link_ids.len(), max_lead_ps),
            epochs: vec![None; subs.ports.len()],
            held: vec![false; subs.ports.len()],
            holds: 0,
        }
    }
}

/// Takes every link state and batch waiting and hands them to the correlating thread,
/// leaving the batches of a party that runs ahead waiting when there is a `gate`.
/// Returns how many samples it took.
fn receive_all(
    subs: &RunSubscriptions,
    received: &mut [u64],
    mut gate: Option<&mut Gate>,
    mut silences: Option<&mut Silences>,
    tx: &mpsc::SyncSender<Msg>,
) -> Result<usize> {
    let mut n = 0;
    let send = |m: Msg| {
        tx.send(m)
            .map_err(|_| anyhow::anyhow!("the correlating thread stopped"))
    };
    while let Some(s) = subs
        .link_states
        .receive()
        .map_err(iox("receive link state"))?
    {
        n += 1;
        send(Msg::State(*s.payload()))?;
    }
    for (i, (s, count)) in subs.ports.iter().zip(received.iter_mut()).enumerate() {
        loop {
            if let Some(g) = gate.as_deref_mut() {
                let held = g.lead.holds(s.link, s.party, s.channel);
                g.holds += u64::from(held && !g.held[i]);
                g.held[i] = held;
                if held {
                    break;
                }
            }
            let Some(sample) = s.subscriber.receive().map_err(iox("receive batch"))? else {
                break;
            };
            let received_ns = monotonic_ns();
            n += 1;
            *count += 1;
            let header = *sample.user_header();
            if let Some(w) = silences.as_deref_mut() {
                w.arrival(subs, i, &header, Instant::now());
            }
            if let Some(g) = gate.as_deref_mut() {
                if g.epochs[i].is_some_and(|e| e != header.epoch) {
                    g.lead.reset(s.link, s.party);
                }
                g.epochs[i] = Some(header.epoch);
                g.lead.forwarded(s.link, s.party, s.channel, header.end_ps);
            }
            send(Msg::Batch {
                link: s.link,
                party: s.party,
                channel: s.channel,
                header,
                tags: sample.payload().to_vec(),
                received_ns,
            })?;
        }
    }
    Ok(n)
}

/// The correlating thread: feeds every link, publishes and writes the estimates, keeps the
/// latencies, until the receiving side hangs up.
fn correlate(
    rx: mpsc::Receiver<Msg>,
    run_id: RunId,
    link_ids: &[LinkId],
    link_params: Vec<CorrelatorParams>,
    out_dir: &Path,
    nonreciprocity: bool,
    every: Duration,
) -> Result<(Vec<LinkResult>, Latencies)> {
    // Its own node: iceoryx2 ports stay on the thread that made them.
    let node = create_node(
        &names::node("skyclock-correlator", &run_id, &["out"])?,
        SignalHandlingMode::Disabled,
    )?;
    let discards = DiscardCounter::default();
    let mut links = Vec::new();
    for (&id, params) in link_ids.iter().zip(link_params) {
        let name = names::estimates(&run_id, &id)?;
        let svc = open_message_service::<SyncEstimateMsg>(&node, &name, &PubSubQos::ESTIMATE)?;
        let publisher =
            message_publisher(&svc, &PubSubQos::ESTIMATE, BACKPRESSURE_DEADLINE, &discards)?;
        let notifier = open_wakeup_service(&node, &name, &EventQos::WAKEUP)?
            .notifier_builder()
            .create()
            .map_err(iox("create notifier"))?;
        let path = out_dir.join(format!("estimates-{id}.csv"));
        let mut csv = BufWriter::new(
            File::create(&path).with_context(|| format!("create {}", path.display()))?,
        );
        writeln!(
            csv,
            "interval,reference_time_ps,status,reason,delta_ps,sigma_ps,round_trip_ps,freq_offset,range_rate_mps,significance,coincidences,accidentals,nonreciprocity_ps"
        )?;
        links.push(LinkRun {
            r: LinkResult {
                id,
                feed: LinkFeed::new(params)?,
                last: None,
                last_locked: None,
                estimates: 0,
                locked: 0,
                locked_series: Vec::new(),
                states: 0,
                timeline: Vec::new(),
            },
            publisher,
            notifier,
            csv,
        });
    }
    let mut lat = Latencies::default();
    let mut last_summary = Instant::now();
    loop {
        let msg = match rx.recv_timeout(every) {
            Ok(m) => Some(m),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match msg {
            Some(Msg::State(m)) => {
                if let Some(l) = links.iter_mut().find(|l| l.r.id == m.link_id) {
                    let sample = AuxSample {
                        time_ps: m.sim_time_ps,
                        range_rate_mps: m.range_rate_mps,
                        nonreciprocity_ps: if nonreciprocity {
                            m.nonreciprocity_ps
                        } else {
                            0.0
                        },
                        light_time_ps: m.light_time_ps(),
                    };
                    if sample.range_rate_mps.is_finite() && sample.nonreciprocity_ps.is_finite() {
                        l.r.feed.push_state(sample);
                        l.r.states += 1;
                    }
                }
            }
            Some(Msg::Batch {
                link,
                party,
                channel,
                header: h,
                tags,
                received_ns,
            }) => {
                lat.ipc
                    .record(received_ns.saturating_sub(h.publish_time_ns));
                let start = monotonic_ns();
                feed_batch(&mut links[link], party, channel, &h, &tags, &mut lat)?;
                lat.processing.record(monotonic_ns().saturating_sub(start));
            }
            None => {}
        }
        if last_summary.elapsed() >= every {
            last_summary = Instant::now();
            print_summary(links.iter().map(|l| &l.r), &lat);
        }
    }
    let mut out = Vec::new();
    for mut l in links {
        if let Some(b) =
            l.r.feed
                .backlog()
                .filter(|b| b.channels.iter().any(|c| c.tags > 0))
        {
            warn!(
                link = %l.r.id, next_interval = b.next_interval, backlog = ?b.channels,
                "{} tags received were never correlated: the data ended before their interval was complete (channels A local, A remote, B local, B remote)",
                b.channels.iter().map(|c| c.tags).sum::<usize>()
            );
        }
        l.csv.flush()?;
        let interval_s = l.r.feed.params().interval_ps as f64 / 1e12;
        write_stability(out_dir, &l.r, interval_s)?;
        write_figure(out_dir, &l.r, interval_s);
        out.push(l.r);
    }
    Ok((out, lat))
}

/// Writes `stability-<link>.csv`: ADEV and TDEV of the delta estimates over the longest run of
/// consecutive locked intervals (the clock pair's instability plus the estimator's noise).
fn write_stability(out_dir: &Path, r: &LinkResult, tau0_s: f64) -> Result<()> {
    let run = skyclock_pipeline::stability::longest_run(&r.locked_series);
    let x: Vec<f64> = run.iter().map(|&(_, d)| d * 1e-12).collect();
    let path = out_dir.join(format!("stability-{}.csv", r.id));
    let mut f =
        BufWriter::new(File::create(&path).with_context(|| format!("create {}", path.display()))?);
    writeln!(f, "tau_s,adev,tdev_ps,terms,samples")?;
    for p in skyclock_pipeline::stability::stability(&x, tau0_s) {
        writeln!(
            f,
            "{},{:e},{},{},{}",
            p.tau_s,
            p.adev,
            p.tdev_s * 1e12,
            p.terms,
            x.len()
        )?;
    }
    f.flush()?;
    Ok(())
}

/// Writes `estimates-<link>.png`: the locked estimates' residuals from the weighted offset and
/// drift line through them (the clock model the data support), and sigma, over B's clock; a
/// figure that says "no lock" when fewer than two estimates locked. A figure that cannot be
/// written is logged, not fatal: the CSVs and the report matter more.
fn write_figure(out_dir: &Path, r: &LinkResult, interval_s: f64) {
    let path = out_dir.join(format!("estimates-{}.png", r.id));
    let link = r.id.to_string();
    let origin_s = r.timeline.first().map_or(0.0, |e| e.time_s);
    let est = Estimates {
        link: &link,
        origin_s,
        interval_s,
        estimates: &r.timeline,
    };
    let locked: Vec<(f64, f64, f64)> = r
        .timeline
        .iter()
        .filter(|e| e.state == State::Locked)
        .map(|e| (e.time_s - origin_s, e.delta_ps, e.sigma_ps))
        .collect();
    let written = match weighted_line(&locked) {
        Ok(fit) => estimates_png(
            &path,
            &est,
            &ClockModel {
                offset_ps: fit.intercept,
                offset_sigma_ps: fit.intercept_sigma,
                drift: fit.slope * 1e-12,
                drift_sigma: fit.slope_sigma * 1e-12,
                reduced_chi2: fit.reduced_chi2(),
            },
        ),
        Err(e) => {
            let headline = if locked.len() < 2 {
                "no lock"
            } else {
                "no clock model"
            };
            warn!(link = %r.id, "{headline} ({e}): {} says so", path.display());
            no_fit_png(&path, &est, headline, &e.to_string())
        }
    };
    match written {
        Ok(()) => info!(link = %r.id, "figure written to {}", path.display()),
        Err(e) => warn!(link = %r.id, "{e}"),
    }
}

/// Feeds one batch to its link and publishes the estimates it completes.
fn feed_batch(
    l: &mut LinkRun,
    party: Party,
    channel: Channel,
    h: &BatchHeader,
    tags: &[u64],
    lat: &mut Latencies,
) -> Result<()> {
    let id = l.r.id;
    if h.party != party.code() || h.channel != channel.code() || h.link_id != id {
        warn!(link = %id, "a batch with a foreign header on {party}/{channel}; ignored");
        return Ok(());
    }
    match l.r.feed.push_batch(
        party,
        channel,
        h.epoch,
        h.sequence,
        tags,
        h.complete_to_ps(),
    ) {
        Ok(Arrival::Gap(g)) => warn!(
            link = %id, party = %party, channel = %channel, epoch = g.epoch,
            "gap: batches {}..={} lost ({})", g.first, g.last, g.len()
        ),
        Ok(Arrival::NewEpoch { previous, gap }) => warn!(
            link = %id, party = %party, channel = %channel, previous, epoch = h.epoch,
            lost_at_start = gap.map_or(0, |g| g.len()),
            "producer restarted (new epoch): link reset, re-acquiring"
        ),
        Ok(Arrival::Stale) => warn!(
            link = %id, party = %party, channel = %channel, sequence = h.sequence,
            "stale batch ignored"
        ),
        Ok(_) => {}
        Err(e) => warn!(link = %id, "{e}"),
    }
    while let Some(e) = l.r.feed.poll() {
        let msg = estimate_msg(id, &e);
        l.publisher.send_copy(msg).map_err(iox("send estimate"))?;
        l.notifier.notify().map_err(iox("notify estimate"))?;
        lat.end_to_end
            .record(monotonic_ns().saturating_sub(h.publish_time_ns));
        write_estimate(&mut l.csv, &msg)?;
        if let Ok(status) = msg.status() {
            l.r.timeline.push(Estimate {
                time_s: msg.reference_time_ps as f64 / 1e12,
                state: match status {
                    SyncStatus::Locked => State::Locked,
                    SyncStatus::Searching => State::Searching,
                    SyncStatus::Lost => State::Lost,
                    SyncStatus::Failed => State::Failed,
                },
                delta_ps: msg.delta_ps,
                sigma_ps: msg.sigma_ps,
            });
        }
        l.r.estimates += 1;
        if e.solution.is_some() {
            l.r.locked += 1;
            l.r.last_locked = Some(msg);
            l.r.locked_series.push((msg.interval, msg.delta_ps));
        }
        l.r.last = Some(msg);
    }
    Ok(())
}

fn write_estimate(w: &mut impl Write, m: &SyncEstimateMsg) -> Result<()> {
    let status = m.status().map_or("?", |s| s.name());
    let reason = m.reason().map_or("?", |r| r.name());
    writeln!(
        w,
        "{},{},{status},{reason},{},{},{},{},{},{},{},{},{}",
        m.interval,
        m.reference_time_ps,
        m.delta_ps,
        m.sigma_ps,
        m.round_trip_ps,
        m.freq_offset,
        m.range_rate_mps,
        m.significance,
        m.coincidences,
        m.accidentals,
        m.nonreciprocity_ps
    )?;
    Ok(())
}

fn print_summary<'a>(links: impl IntoIterator<Item = &'a LinkResult>, lat: &Latencies) {
    for l in links {
        let f = &l.feed;
        let last = l
            .last_locked
            .map(|m| format!("delta {:.1} ps +- {:.1} ps", m.delta_ps, m.sigma_ps))
            .unwrap_or_else(|| "no lock yet".to_owned());
        let (held, room) = f.buffered_tags();
        info!(
            link = %l.id, buffered_tags = held, buffer_mb = room as f64 * 8e-6,
            "{} batches ({} tags), {} lost, {} resets; {} estimates, {} locked; {last}; {held} tags buffered ({:.1} MB allocated)",
            f.batches_received(),
            f.tags_received(),
            f.batches_lost(),
            f.resets(),
            l.estimates,
            l.locked,
            room as f64 * 8e-6
        );
        if l.states == 0 {
            warn!(
                link = %l.id,
                "no predicted link states: no range-rate prior, and no non-reciprocity correction"
            );
        }
    }
    for line in lat.summary().lines() {
        info!("{line}");
    }
}

fn percentiles_json(l: &Latency) -> Value {
    let p = l.percentiles();
    json!({
        "p50_ns": p.p50_ns,
        "p90_ns": p.p90_ns,
        "p99_ns": p.p99_ns,
        "p999_ns": p.p999_ns,
        "max_ns": p.max_ns,
        "count": p.count,
    })
}

/// A number, or null when it is not finite.
fn num(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

fn write_report(
    path: &Path,
    links: &[LinkResult],
    lat: &Latencies,
    args: &Args,
    subs: &RunSubscriptions,
    silences: Option<&Silences>,
) -> Result<()> {
    let links: Vec<Value> = links
        .iter()
        .enumerate()
        .map(|(k, l)| {
            let silent: Vec<Value> = silences
                .map(|w| {
                    w.records
                        .iter()
                        .filter(|r| subs.ports[r.0].link == k)
                        .map(|&(i, at, silent, back)| {
                            let p = &subs.ports[i];
                            json!({
                                "party": p.party.name(),
                                "channel": p.channel.name(),
                                "reason": format!(
                                    "no batch on {}/{} for {:.2} s",
                                    p.party.name(), p.channel.name(), silent
                                ),
                                "lost_at_s": at,
                                "recovered_after_s": back,
                            })
                        })
                        .collect()
                })
                .unwrap_or_default();
            let f = &l.feed;
            let mut gaps = Vec::new();
            for &(party, channel) in &STREAMS {
                for g in f.stream(party, channel).gaps() {
                    gaps.push(json!({
                        "party": party.name(),
                        "channel": channel.name(),
                        "epoch": g.epoch,
                        "first": g.first,
                        "last": g.last,
                        "count": g.len(),
                    }));
                }
            }
            let streams: Vec<Value> = STREAMS
                .iter()
                .map(|&(party, channel)| {
                    let q = f.stream(party, channel);
                    json!({
                        "party": party.name(),
                        "channel": channel.name(),
                        "received": q.received(),
                        "lost": q.lost(),
                        "stale": q.stale(),
                        "epochs": q.epochs(),
                    })
                })
                .collect();
            let status = l
                .last
                .and_then(|m| m.status().ok())
                .map_or("none", |s| s.name());
            let best = l.last_locked;
            json!({
                "link": l.id.to_string(),
                "delta_est_ps": best.map_or(Value::Null, |m| num(m.delta_ps)),
                "sigma_ps": best.map_or(Value::Null, |m| num(m.sigma_ps)),
                "reference_time_ps": best.map(|m| m.reference_time_ps),
                "freq_offset_est": best.map_or(Value::Null, |m| num(m.freq_offset)),
                "status": status,
                "estimates": l.estimates,
                "locked": l.locked,
                "batches_received": f.batches_received(),
                "batches_lost": f.batches_lost(),
                "tags_received": f.tags_received(),
                "resets": f.resets(),
                "rejected": f.rejected(),
                "gaps": gaps,
                "silences": silent,
                "streams": streams,
                "predicted_states": l.states,
                "predictions": if !args.no_aux && l.states > 0 {
                    if args.no_nonreciprocity_correction { "range_rate" } else { "range_rate_and_nonreciprocity" }
                } else {
                    "none"
                },
            })
        })
        .collect();
    let report = json!({
        "run_id": args.run_id,
        "mode": if args.busy_poll { "busy_poll" } else { "waitset" },
        "links": links,
        "latency": {
            "ipc_ns": percentiles_json(&lat.ipc),
            "processing_ns": percentiles_json(&lat.processing),
            "end_to_end_ns": percentiles_json(&lat.end_to_end),
        },
    });
    std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("write {}", path.display()))?;
    Ok(())
}
