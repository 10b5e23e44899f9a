//! `skyclock-bridge`: carries a run's timestamp batch streams from one host to another, over
//! iceoryx2's link architecture (`iceoryx2-link`, a prototype in 0.10) and its zenoh carrier.
//!
//! One bridge runs on each host. It **exports** the streams of the parties whose sources run
//! there (`--export LINK/PARTY`) and **imports** those that the host's correlator needs
//! (`--import LINK/PARTY`). Processes on one host keep the raw zero-copy batches; only the
//! bridge's own services cross, filtered to one run:
//!
//! ```text
//!  host of party A                                host of the correlator
//!  source --raw--> bridge: encode --compact--> link ~~zenoh/TCP~~> link --compact--> bridge:
//!                                                                    decode --raw--> correlator
//! ```
//!
//! - **Compact on the wire**: each batch is encoded with
//!   `skyclock-compact` (about 2.4 bytes per timestamp at the default rates, against 8 raw) on
//!   `skyclock/<run>/bridge/<link>/<party>/<channel>`, with the raw batch's header unchanged
//!   inside a [`CompactBatchHeader`]; the importing bridge decodes it into the host's raw
//!   stream `skyclock/<run>/link/<link>/<party>/<channel>`, same epoch, same sequence number,
//!   so the correlator there counts every batch lost on the way as it counts any other gap.
//!   The raw batch services themselves are not bridged: iceoryx2's link delivers into them
//!   with a blocking publisher against their 4-batch backpressured buffers before it forwards
//!   the wake-ups, which stalled the consumer and hung the bridge (docs/hosts.md).
//! - **Readiness.** The importing bridge publishes a beacon per imported party once the host's
//!   consumers have subscribed to the party's raw streams (`--expect-subscribers`); the
//!   exporting bridge starts reading the party's streams (and so lets its sources start) only
//!   once a beacon has crossed. Nothing is sent before the far side listens.
//! - **Ends.** When a source ends, its exporting bridge sends an end marker with the stream's
//!   batch count; the importing bridge then closes the raw stream, so that the correlator's
//!   `--exit-when-idle` sees the producer go as on one host.
//! - **Loss.** zenoh carries the frames reliably over TCP and blocks rather than drops on a
//!   full transmit queue, but the link's receive inbox on the far host holds 64 frames per
//!   stream and drops arrivals beyond that (with only a warning in iceoryx2's log): there is no
//!   backpressure from the far host's consumers. A stream paced at `--speed real` keeps up; one
//!   at `--speed max` may lose batches. Every loss is counted by sequence number, here and at
//!   the correlator.
//! - **Geometry.** Request-response does not cross the link in 0.10, so every host that needs
//!   predictions runs its own `skyclock-geometry` from the same scenario: it is deterministic,
//!   so every host predicts the same states, and no prediction waits for a round trip.
//!
//! The zenoh session is explicit: peer mode, multicast and gossip scouting off, TCP endpoints
//! given with `--listen` and `--connect` (or a whole configuration with `--zenoh-config`), and
//! congestion control `block` for the bridge's puts instead of zenoh's default `drop`, so that
//! a slow network backpressures the exporting bridge, and through it the source, instead of
//! dropping batches.

mod carry;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use serde_json::json;
use skyclock_pipeline::latency::Latency;
use skyclock_service::main_with;
use skyclock_wire::ports::{create_node, remove_dead_nodes};
use skyclock_wire::{names, LinkId, Party, RunId};
use tracing::{info, warn};

use crate::carry::{Exports, Imports};

/// Carries a run's timestamp batch streams between hosts over iceoryx2's link and zenoh.
///
/// Run one on each host. `--export LINK/PARTY` sends the streams of a party whose source runs
/// here; `--import LINK/PARTY` receives those that this host's correlator needs. The zenoh
/// session scouts nothing: give the endpoints (`--listen tcp/ADDR:PORT` on one side,
/// `--connect tcp/ADDR:PORT` on the other).
///
/// Example, party a on host 10.0.1.1 and the correlator on 10.0.1.2:
///
///   host 1: skyclock-bridge --run-id r --export l1/a --connect tcp/10.0.1.2:7447
///
///   host 2: skyclock-bridge --run-id r --import l1/a --listen tcp/10.0.1.2:7447
#[derive(Debug, Parser)]
#[command(name = "skyclock-bridge", version)]
struct Args {
    /// The run whose services are bridged (nothing of another run crosses).
    #[arg(long)]
    run_id: String,
    /// A party's streams to send to the other hosts, `LINK/PARTY` (party a or b); repeat.
    #[arg(long, value_name = "LINK/PARTY")]
    export: Vec<String>,
    /// A party's streams to receive from the other hosts, `LINK/PARTY`; repeat.
    #[arg(long, value_name = "LINK/PARTY")]
    import: Vec<String>,
    /// A zenoh endpoint to listen on, e.g. tcp/10.0.1.2:7447; repeat.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// A zenoh endpoint to connect to, e.g. tcp/10.0.1.2:7447 (retried until it answers);
    /// repeat.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// A zenoh configuration file (JSON5) to start from instead of the built-in one (peer
    /// mode, no scouting); --listen and --connect still apply on top.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Imports: consumers that must subscribe to each imported raw stream before its beacon
    /// starts (the correlator; 2 with a recorder).
    #[arg(long, default_value_t = 1)]
    expect_subscribers: usize,
    /// Imports: how long a stream's raw publisher retries a full subscriber before it
    /// discards the batch for that subscriber (counted), ms.
    #[arg(long, default_value_t = skyclock_wire::qos::BACKPRESSURE_DEADLINE.as_millis() as u64)]
    backpressure_deadline_ms: u64,
    /// Exit once every exported stream has ended (and its end marker has been sent) and every
    /// imported stream has ended (its end marker came, or it was silent for --idle-grace-s
    /// after data). Without it the bridge runs until SIGINT or SIGTERM.
    #[arg(long)]
    exit_when_idle: bool,
    /// With --exit-when-idle: how long an imported stream may be silent before it counts as
    /// ended without its end marker, s.
    #[arg(long, default_value_t = 10.0)]
    idle_grace_s: f64,
    /// After the last end marker, how long the bridge keeps its session so that zenoh sends
    /// what it holds, s.
    #[arg(long, default_value_t = 1.0)]
    linger_s: f64,
    /// How long one loop waits for the carrier before it polls the local streams again, us.
    /// The wait is the link listener's socket timeout, which Linux counts in jiffies: it
    /// lasts at least one (4 ms at CONFIG_HZ=250), whatever smaller value is given, and that
    /// is most of what an exported batch waits in shared memory (docs/hosts.md).
    #[arg(long, default_value_t = 200)]
    poll_us: u64,
    /// How often to run the link's discovery (local and remote services), ms.
    #[arg(long, default_value_t = 50)]
    discover_ms: u64,
    /// A JSON report at exit: per stream batches, timestamps and bytes sent or received,
    /// bytes per timestamp on the wire, batches lost, and the one-way latency.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// Imports: write the one-way latency (the source's publication on its host to this
    /// bridge's publication of the raw batch here, on CLOCK_REALTIME) as HdrHistogram text.
    #[arg(long, value_name = "FILE")]
    latency_hgrm: Option<PathBuf>,
    /// Seconds between progress lines (0: none).
    #[arg(long, default_value_t = 5.0)]
    stats_every_s: f64,
}

/// A `LINK/PARTY` argument.
fn parse_stream(flag: &str, s: &str) -> Result<(LinkId, Party)> {
    let Some((link, party)) = s.split_once('/') else {
        bail!("{flag} {s:?}: expected LINK/PARTY, e.g. l1/a");
    };
    let link = LinkId::new(link).with_context(|| format!("{flag} {s:?}: the link id"))?;
    let party = match party {
        "a" => Party::A,
        "b" => Party::B,
        other => bail!("{flag} {s:?}: party {other:?} is neither a nor b"),
    };
    Ok((link, party))
}

/// The zenoh configuration: the file's or the built-in (peer mode, multicast and gossip
/// scouting off), with the endpoints given.
fn zenoh_config(args: &Args) -> Result<zenoh::Config> {
    let mut config = match &args.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| anyhow::anyhow!("--zenoh-config {}: {e}", path.display()))?,
        None => {
            let mut c = zenoh::Config::default();
            for (key, value) in [
                ("mode", r#""peer""#),
                ("scouting/multicast/enabled", "false"),
                ("scouting/gossip/enabled", "false"),
                // The carrier's puts use zenoh's default congestion control, drop: a burst
                // beyond the transmit queue would be lost. Block instead, so that a slow network
                // holds the exporting bridge back and, through its full buffer, the source.
                (
                    "qos/publication",
                    r#"[{ key_exprs: ["**"], config: { congestion_control: "block" } }]"#,
                ),
            ] {
                c.insert_json5(key, value)
                    .map_err(|e| anyhow::anyhow!("zenoh configuration {key}: {e}"))?;
            }
            c
        }
    };
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    if !args.listen.is_empty() {
        config
            .insert_json5("listen/endpoints", &list(&args.listen))
            .map_err(|e| anyhow::anyhow!("--listen {:?}: {e}", args.listen))?;
    }
    if !args.connect.is_empty() {
        config
            .insert_json5("connect/endpoints", &list(&args.connect))
            .map_err(|e| anyhow::anyhow!("--connect {:?}: {e}", args.connect))?;
    }
    Ok(config)
}

fn main() {
    main_with(|| run(Args::parse()));
}

fn run(args: Args) -> Result<()> {
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    let exports = args
        .export
        .iter()
        .map(|s| parse_stream("--export", s))
        .collect::<Result<Vec<_>>>()?;
    let imports = args
        .import
        .iter()
        .map(|s| parse_stream("--import", s))
        .collect::<Result<Vec<_>>>()?;
    if exports.is_empty() && imports.is_empty() {
        bail!("nothing to bridge: give --export LINK/PARTY or --import LINK/PARTY");
    }
    if args.listen.is_empty() && args.connect.is_empty() && args.zenoh_config.is_none() {
        bail!("no zenoh endpoint: give --listen or --connect (scouting is off)");
    }
    if args.poll_us == 0 || args.discover_ms == 0 {
        bail!("--poll-us and --discover-ms must be at least 1");
    }
    let removed = remove_dead_nodes().context("remove the nodes of dead processes")?;
    if removed > 0 {
        info!("removed {removed} dead node(s) left by an earlier process");
    }

    // Two nodes: the link exports only the services that nodes other than its own hold, so
    // the bridge's own ports live on a node of their own.
    let tag = format!("{}", std::process::id());
    let ports_node = create_node(
        &names::node("bridge", &run_id, &[&tag])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let link_node = create_node(
        &names::node("bridge-link", &run_id, &[&tag])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;

    let deadline = Duration::from_millis(args.backpressure_deadline_ms);
    // Imports open their services before the link exists, so that the link finds them local
    // (with skyclock's QoS) instead of creating mirrors with iceoryx2's defaults.
    let mut imports = Imports::open(
        &ports_node,
        &run_id,
        &imports,
        args.expect_subscribers,
        deadline,
    )?;
    let mut exports = Exports::open(&ports_node, &run_id, &exports)?;

    let admitted = carry::admitted_names(&run_id, &exports, &imports)?;
    let filter_names = admitted.clone();
    let carrier = ZenohCarrier::create(zenoh_config(&args)?)
        .map_err(|e| anyhow::anyhow!("open the zenoh session: {e}"))?;
    let tunnel = Tunnel::new(carrier, link_node.config());
    let mut link = Link::new(link_node, tunnel)
        .with_filter(move |name| filter_names.iter().any(|p| name.as_str().starts_with(p)));
    let listener = link
        .listener()
        .map_err(|e| anyhow::anyhow!("create the link's wake listener: {e:?}"))?;
    info!(
        run = %run_id, listen = ?args.listen, connect = ?args.connect,
        "bridge up: exporting {}, importing {}; carrying {:?}",
        exports.describe(), imports.describe(), admitted
    );

    let poll = Duration::from_micros(args.poll_us);
    let discover_every = Duration::from_millis(args.discover_ms);
    let stats_every =
        (args.stats_every_s > 0.0).then(|| Duration::from_secs_f64(args.stats_every_s));
    let idle_grace = Duration::from_secs_f64(args.idle_grace_s.max(0.0));
    let started = Instant::now();
    let mut last_discover: Option<Instant> = None;
    let mut last_stats = started;
    let mut discover_errors = 0u64;
    let mut propagate_errors = 0u64;
    // Where a loop's time goes (the wait for the carrier excluded): the link's propagation,
    // and the whole loop body, ns.
    let (mut propagate_time, mut loop_time) = (Latency::default(), Latency::default());
    let nanos = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
    let mut stop_reason = "signal";
    loop {
        if ports_node.wait(Duration::ZERO).is_err() {
            break;
        }
        // A signal interrupts the wait: the node's termination request then ends the loop.
        if let Err(e) = listener.timed_wait(|_| {}, poll) {
            if ports_node.wait(Duration::ZERO).is_err() {
                break;
            }
            anyhow::bail!("wait on the link: {e:?}");
        }
        let now = Instant::now();
        if last_discover.is_none_or(|t| now.duration_since(t) >= discover_every) {
            if let Err(e) = link.discover() {
                discover_errors += 1;
                warn!("link discovery failed ({e}); retrying");
            }
            last_discover = Some(now);
        }
        exports.poll(&ports_node)?;
        let propagating = Instant::now();
        if let Err(e) = link.propagate() {
            propagate_errors += 1;
            warn!("link propagation failed ({e}); retrying");
        }
        let imports_polled = Instant::now();
        propagate_time.record(nanos(imports_polled - propagating));
        imports.poll(&ports_node, now)?;
        loop_time.record(nanos(imports_polled.elapsed() + (imports_polled - now)));
        if let Some(every) = stats_every {
            if now.duration_since(last_stats) >= every {
                info!(
                    t_s = format!("{:.1}", now.duration_since(started).as_secs_f64()),
                    "{} | {}",
                    exports.progress(),
                    imports.progress()
                );
                last_stats = now;
            }
        }
        if args.exit_when_idle && exports.done() && imports.done(now, idle_grace) {
            stop_reason = "every stream ended";
            break;
        }
    }
    // Let zenoh send what the link handed it (the end markers among it).
    let linger_until = Instant::now() + Duration::from_secs_f64(args.linger_s.max(0.0));
    while Instant::now() < linger_until {
        let _ = link.propagate();
        std::thread::sleep(Duration::from_millis(10));
    }
    info!(
        "stopping ({stop_reason}) after {:.1} s: {} | {}",
        started.elapsed().as_secs_f64(),
        exports.progress(),
        imports.progress()
    );
    if let Some(path) = &args.latency_hgrm {
        std::fs::write(path, imports.latency().hgrm())
            .with_context(|| format!("write {}", path.display()))?;
    }
    if let Some(path) = &args.report {
        let report = json!({
            "run_id": args.run_id,
            "stop_reason": stop_reason,
            "wall_s": started.elapsed().as_secs_f64(),
            "discover_errors": discover_errors,
            "propagate_errors": propagate_errors,
            "propagate_ns": carry::percentiles_json(&propagate_time),
            "loop_body_ns": carry::percentiles_json(&loop_time),
            "exports": exports.report(),
            "imports": imports.report(),
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("write {}", path.display()))?;
    }
    Ok(())
}
