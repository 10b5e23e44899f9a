//! `skyclock-timescale`: the network time scale (issue 10; docs/timescale.md).
//!
//! It subscribes to every served link's sync estimates (`skyclock/<run>/estimates/<link>`),
//! feeds the locked ones, in time order, to one Kalman filter over every node
//! ([`skyclock_ensemble::Ensemble`]: phase, frequency and drift per node, the process noise
//! from each node's declared clock type), and at every step of its grid publishes each node's
//! offset from the time scale and the offset between two requested nodes
//! (`skyclock/<run>/timescale`, [`TimescaleMsg`]), and writes them as CSV. Links whose
//! estimates disagree with the rest of the network are flagged, with a reason, and left out
//! until they agree again.
//!
//! It also subscribes to the geometry service's predicted link states and session plan
//! (`skyclock/<run>/link-state`, `skyclock/<run>/sessions`; [`SessionBook`]): an estimate of a
//! link predicted not to see its other end is refused, and a planned session that ends
//! without a locked estimate is reported as missed, counted per link.
//!
//! It never opens the truth, nor depends on the emulator or the sky model: what it knows of a
//! node is its name and the type of its clock, as an operator knows them, and what it knows of
//! a link is what the ground segment predicts.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use skyclock_clocks::ClockSpec;
use skyclock_ensemble::sessions::{ClosedSession, Predicted, SessionBook, SESSION_MARGIN_S};
use skyclock_ensemble::{ClockPrior, ConsistencyParams, Ensemble, Gauge, Outcome, ProcessNoise};
use skyclock_service::{iox, IdleWatch};
use skyclock_wire::ports::{
    create_node, message_publisher, message_subscriber, open_message_service, DiscardCounter, Ipc,
    MessageService,
};
use skyclock_wire::qos::{PubSubQos, BACKPRESSURE_DEADLINE};
use skyclock_wire::{
    names, LinkId, LinkStateMsg, NodeName, RunId, SessionMsg, SyncEstimateMsg, SyncStatus,
    TimescaleMsg,
};
use tracing::{info, warn};

/// Picoseconds per second.
const PS_PER_S: f64 = 1e12;

/// The network time scale: a Kalman clock ensemble over every node of the served links.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None, after_help = "\
Example (the links of a run, the two cities whose common time is wanted):
  skyclock-timescale --run-id r1 --link ny=New York~0:3 --link mad=Madrid~0:3 \\
    --pair \"New York\" --pair Madrid --out-dir out/r1 --exit-when-idle")]
struct Args {
    /// Run id: the namespace of every service name.
    #[arg(long)]
    run_id: String,
    /// A served link, `ID=A~B` as the sources and the geometry service take it (A a station or
    /// a satellite `M:K`, B a satellite `M:K`); its estimates relate node B's clock to A's.
    /// Repeat for more links.
    #[arg(long = "link", required = true)]
    links: Vec<String>,
    /// Declared clock type of the ground stations (a `skyclock clock --list` preset): the
    /// filter's process noise, as an operator knows it from the datasheet.
    #[arg(long, default_value = "active-maser")]
    ground_clock: String,
    /// Declared clock type of the satellites.
    #[arg(long, default_value = "space-rubidium")]
    satellite_clock: String,
    /// A node's own clock type, `NODE=PRESET` (e.g. `0:3=csac`); repeatable.
    #[arg(long = "node-clock")]
    node_clocks: Vec<String>,
    /// What the time scale is: `ensemble` (the weighted mean of the clocks, AT1-style weights
    /// by each clock's declared stability at --ensemble-tau-s) or `reference:NODE` (that
    /// node's clock). Pair offsets do not depend on it.
    #[arg(long, default_value = "ensemble")]
    gauge: String,
    /// Averaging time at which the ensemble's weights compare the clocks, s.
    #[arg(long, default_value_t = 1000.0)]
    ensemble_tau_s: f64,
    /// A node of the pair whose common time is reported; give it twice (A, then B) for the
    /// offset `x_B - x_A`.
    #[arg(long = "pair")]
    pair: Vec<String>,
    /// Step of the output grid, s of sim time: every node's offset and the pair's, published
    /// and written at each multiple of it.
    #[arg(long, default_value_t = 1.0)]
    step_s: f64,
    /// How long an estimate waits, in sim time behind the newest one received, before it is
    /// applied, s: estimates of different links arrive out of order, and the filter takes them
    /// in time order. An estimate older than what the filter has applied is dropped, counted.
    #[arg(long, default_value_t = 2.0)]
    reorder_s: f64,
    /// How far outside its planned session an estimate may lie and still belong to it, s
    /// (estimates are stamped on B's clock, the plan in sim time).
    #[arg(long, default_value_t = SESSION_MARGIN_S)]
    session_margin_s: f64,
    /// Directory of `timescale-nodes.csv`, `timescale-pair.csv`, `timescale-links.csv` (flags
    /// and missed sessions) and `timescale-sessions.csv` (every planned session of every link:
    /// its estimates and locked estimates, which links carried the time scale when).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// JSON report written at exit (per link: estimates, outcomes, flags; the final offsets).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Exit once every estimate stream has had data and has no publisher left (the correlator
    /// is done) and everything received is applied.
    #[arg(long)]
    exit_when_idle: bool,
    /// With --exit-when-idle: how long a stream may go without any publisher, having had no
    /// data, before it is given up, s.
    #[arg(long, default_value_t = 30.0)]
    idle_grace_s: f64,
}

/// One served link: its id, its two nodes, its subscriber and its counts.
struct ServedLink {
    id: LinkId,
    id_text: String,
    node_a: String,
    node_b: String,
    service: MessageService<SyncEstimateMsg>,
    subscriber: Subscriber<Ipc, SyncEstimateMsg, ()>,
    received: u64,
    locked: u64,
    late: u64,
    newest_s: f64,
    outcomes: BTreeMap<&'static str, u64>,
    flagged: Option<String>,
}

/// Writes every closed session (`timescale-sessions.csv`: which links carried the time scale
/// when), and logs those that ended without a locked estimate as events.
fn report_missed(closed: Vec<ClosedSession>, out: &mut Outputs) -> Result<()> {
    for m in closed {
        out.session(&m)?;
        if !m.missed() {
            continue;
        }
        let reason = format!(
            "session {} ({:.3} to {:.3} s) ended without a locked estimate ({} estimates)",
            m.index, m.start_s, m.end_s, m.estimates
        );
        warn!(link = %m.link, "missed sync session: {reason}");
        out.link_event(m.end_s, &m.link, "missed-session", &reason)?;
    }
    Ok(())
}

/// A node name as the links give it: a satellite `M:K` is kept as written, a station's name
/// trimmed; nodes are matched case-insensitively.
fn node_key(name: &str) -> String {
    name.trim().to_lowercase()
}

/// Whether a link end names a satellite (`M:K`, two integers).
fn is_satellite(end: &str) -> bool {
    end.split_once(':')
        .is_some_and(|(m, k)| m.trim().parse::<u32>().is_ok() && k.trim().parse::<u32>().is_ok())
}

/// Parses `ID=A~B` into the id and the two node names.
fn parse_link(text: &str) -> Result<(LinkId, String, String)> {
    let (id, ends) = text
        .split_once('=')
        .with_context(|| format!("--link {text:?}: expected ID=A~B, e.g. ny=New York~0:3"))?;
    let (a, b) = ends
        .split_once('~')
        .with_context(|| format!("--link {text:?}: expected A~B after '='"))?;
    let (a, b) = (a.trim().to_owned(), b.trim().to_owned());
    if !is_satellite(&b) {
        bail!("--link {text:?}: end B must be a satellite M:K, got {b:?}");
    }
    if node_key(&a) == node_key(&b) {
        bail!("--link {text:?}: both ends are {a:?}");
    }
    NodeName::new(&a).with_context(|| format!("--link {text:?}: end A"))?;
    NodeName::new(&b).with_context(|| format!("--link {text:?}: end B"))?;
    Ok((
        LinkId::new(id.trim()).with_context(|| format!("--link {text:?}"))?,
        a,
        b,
    ))
}

/// The filter's process noise and prior of a declared clock (docs/timescale.md): the
/// power-law coefficients of its spec, its white phase noise as measurement noise, and its
/// frequency and drift as one-sigma priors.
fn declared(spec: &ClockSpec) -> Result<(ProcessNoise, ClockPrior)> {
    let noise = ProcessNoise::from_power_law(spec.h0_s, spec.hm1, spec.hm2_per_s, 0.0)?
        .with_white_pm_ps(
            (spec.h2_s3 * spec.pm_bandwidth_hz).sqrt() / (2.0 * std::f64::consts::PI) * PS_PER_S,
        );
    // The datasheet's frequency accuracy is not part of a preset: a free-running 1e-9 bounds
    // every atomic clock and crystal here; the filter learns the frequency at the first
    // sessions. The drift prior is three times the declared ageing (at least 1e-18 /s).
    let prior = ClockPrior {
        freq_sigma: 1e-9,
        drift_sigma_per_s: (3.0 * spec.drift_per_s.abs()).max(1e-18),
    };
    Ok((noise, prior))
}

fn main() {
    skyclock_service::main_with(|| run(Args::parse()));
}

fn run(args: Args) -> Result<()> {
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    if !(args.step_s.is_finite() && args.step_s > 0.0) {
        bail!(
            "--step-s {} must be a positive number of seconds",
            args.step_s
        );
    }
    if !(args.reorder_s.is_finite() && args.reorder_s >= 0.0) {
        bail!("--reorder-s {} must be >= 0 s", args.reorder_s);
    }
    let links = args
        .links
        .iter()
        .map(|t| parse_link(t))
        .collect::<Result<Vec<_>>>()?;
    // The nodes, in order of first appearance, by case-insensitive key.
    let mut nodes: Vec<(String, bool)> = Vec::new();
    for (_, a, b) in &links {
        for end in [a, b] {
            if !nodes.iter().any(|(n, _)| node_key(n) == node_key(end)) {
                nodes.push((end.clone(), is_satellite(end)));
            }
        }
    }
    let canonical = |name: &str, what: &str| -> Result<String> {
        nodes
            .iter()
            .find(|(n, _)| node_key(n) == node_key(name))
            .map(|(n, _)| n.clone())
            .with_context(|| {
                format!(
                    "{what} {name:?} is not a node of the served links (nodes: {})",
                    nodes
                        .iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })
    };
    let mut overrides: BTreeMap<String, ClockSpec> = BTreeMap::new();
    for text in &args.node_clocks {
        let (node, preset) = text
            .split_once('=')
            .with_context(|| format!("--node-clock {text:?}: expected NODE=PRESET"))?;
        let node = canonical(node, "--node-clock")?;
        let spec =
            ClockSpec::preset(preset.trim()).with_context(|| format!("--node-clock {text:?}"))?;
        overrides.insert(node, spec);
    }
    let ground = ClockSpec::preset(&args.ground_clock).context("--ground-clock")?;
    let satellite = ClockSpec::preset(&args.satellite_clock).context("--satellite-clock")?;
    let gauge = match args.gauge.split_once(':') {
        _ if args.gauge == "ensemble" => Gauge::Ensemble {
            tau_s: args.ensemble_tau_s,
        },
        Some(("reference", node)) => Gauge::Reference(canonical(node, "--gauge reference")?),
        _ => bail!(
            "--gauge {:?}: expected `ensemble` or `reference:NODE`",
            args.gauge
        ),
    };
    let pair = match args.pair.as_slice() {
        [] => None,
        [a, b] => Some((canonical(a, "--pair")?, canonical(b, "--pair")?)),
        other => bail!("--pair takes two nodes (A, then B), got {}", other.len()),
    };
    let mut ensemble = Ensemble::new(gauge.clone(), ConsistencyParams::default())?;
    for (name, sat) in &nodes {
        let spec = overrides
            .get(name)
            .copied()
            .unwrap_or(if *sat { satellite } else { ground });
        let (noise, prior) = declared(&spec)?;
        ensemble.add_node(name, noise, prior)?;
    }

    let node = create_node(
        &names::node("skyclock-timescale", &run_id, &[])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let mut served = Vec::new();
    for (id, a, b) in links {
        let name = names::estimates(&run_id, &id)?;
        let service = open_message_service::<SyncEstimateMsg>(&node, &name, &PubSubQos::ESTIMATE)?;
        let subscriber = message_subscriber(&service, &PubSubQos::ESTIMATE)?;
        served.push(ServedLink {
            id_text: id.to_string(),
            id,
            node_a: a,
            node_b: b,
            service,
            subscriber,
            received: 0,
            locked: 0,
            late: 0,
            newest_s: f64::NEG_INFINITY,
            outcomes: BTreeMap::new(),
            flagged: None,
        });
    }
    // The ground segment's predictions: the session plan, then the link states. In that order:
    // the geometry service starts publishing both once the link-state service has all its
    // subscribers, so the session subscriber must exist by then.
    let s_service =
        open_message_service::<SessionMsg>(&node, &names::sessions(&run_id)?, &PubSubQos::SESSION)?;
    let plan_sub = message_subscriber(&s_service, &PubSubQos::SESSION)?;
    let ls_service = open_message_service::<LinkStateMsg>(
        &node,
        &names::link_state(&run_id)?,
        &PubSubQos::LINK_STATE,
    )?;
    let states = message_subscriber(&ls_service, &PubSubQos::LINK_STATE)?;
    if !(args.session_margin_s.is_finite() && args.session_margin_s >= 0.0) {
        bail!(
            "--session-margin-s {} must be >= 0 s",
            args.session_margin_s
        );
    }
    let mut book = SessionBook::with_margin(args.session_margin_s);
    let (mut states_seen, mut sessions_seen) = (0u64, 0u64);
    let discards = DiscardCounter::default();
    let out_service = open_message_service::<TimescaleMsg>(
        &node,
        &names::timescale(&run_id)?,
        &PubSubQos::ESTIMATE,
    )?;
    let publisher = message_publisher(
        &out_service,
        &PubSubQos::ESTIMATE,
        BACKPRESSURE_DEADLINE,
        &discards,
    )?;
    let mut out = Outputs::create(args.out_dir.as_deref())?;
    info!(
        run = %run_id, nodes = nodes.len(), links = served.len(), gauge = ?gauge,
        "time scale ready: {}",
        nodes.iter().map(|(n, s)| format!("{n} ({})", if *s { &args.satellite_clock } else { &args.ground_clock })).collect::<Vec<_>>().join(", ")
    );

    // Estimates waiting to be applied, in time order: (t_s, link index, delta, sigma).
    let mut pending: Vec<(f64, usize, f64, f64)> = Vec::new();
    let mut next_step: Option<i64> = None;
    let mut steps = 0u64;
    let grace = Duration::from_secs_f64(args.idle_grace_s.max(0.0));
    let mut watch = IdleWatch::new(served.len(), grace, Instant::now());
    let mut stopped = false;
    loop {
        let mut got = false;
        // The predictions first: they come ahead of the estimates they judge.
        while let Some(sample) = plan_sub.receive().map_err(iox("receive session"))? {
            let m = *sample.payload();
            if let Some(l) = served.iter().find(|l| l.id == m.link_id) {
                sessions_seen += 1;
                book.plan(
                    &l.id_text,
                    m.index,
                    m.start_ps as f64 / PS_PER_S,
                    m.end_ps as f64 / PS_PER_S,
                );
            }
        }
        while let Some(sample) = states.receive().map_err(iox("receive link state"))? {
            let m = *sample.payload();
            if let Some(l) = served.iter().find(|l| l.id == m.link_id) {
                states_seen += 1;
                book.predicted(&l.id_text, m.sim_time_ps as f64 / PS_PER_S, m.is_visible());
            }
        }
        for (i, l) in served.iter_mut().enumerate() {
            while let Some(sample) = l.subscriber.receive().map_err(iox("receive estimate"))? {
                let m = *sample.payload();
                got = true;
                if m.link_id != l.id {
                    continue;
                }
                l.received += 1;
                let t_s = m.reference_time_ps as f64 / PS_PER_S;
                l.newest_s = l.newest_s.max(t_s);
                let locked = m.status().is_ok_and(|s| s == SyncStatus::Locked)
                    && m.delta_ps.is_finite()
                    && m.sigma_ps.is_finite()
                    && m.sigma_ps > 0.0;
                let (_, predicted) = book.estimate(&l.id_text, t_s, locked);
                if locked && predicted == Predicted::NotVisible {
                    *l.outcomes.entry("not_visible").or_default() += 1;
                    out.link_event(
                        t_s,
                        &l.id_text,
                        "refused",
                        "the geometry service predicts the link not visible",
                    )?;
                } else if locked {
                    l.locked += 1;
                    pending.push((t_s, i, m.delta_ps, m.sigma_ps));
                }
            }
            // A session is over once the link's own estimates have passed its end.
            report_missed(book.close_before(Some(&l.id_text), l.newest_s), &mut out)?;
        }
        let idle = args.exit_when_idle
            && !got
            && watch
                .done(
                    Instant::now(),
                    served.iter().map(|l| {
                        (
                            l.received > 0,
                            l.service.dynamic_config().number_of_publishers(),
                        )
                    }),
                )
                .is_some();
        let finishing = idle || stopped;
        // Apply what is old enough (everything when finishing), in time order.
        let newest = served
            .iter()
            .map(|l| l.newest_s)
            .fold(f64::NEG_INFINITY, f64::max);
        let due = if finishing {
            f64::INFINITY
        } else {
            newest - args.reorder_s
        };
        pending.sort_by(|x, y| x.0.total_cmp(&y.0));
        let ready = pending.partition_point(|e| e.0 <= due);
        for (t_s, i, delta_ps, sigma_ps) in pending.drain(..ready).collect::<Vec<_>>() {
            // The grid steps up to this estimate, with the filter as it stands (holdover);
            // the grid starts after the first estimate, when the filter has a time.
            let k = (t_s / args.step_s).floor() as i64;
            if let Some(first) = next_step {
                for step in first..=k {
                    emit(
                        &ensemble,
                        step as f64 * args.step_s,
                        &nodes,
                        &pair,
                        &publisher,
                        &mut out,
                    )?;
                    steps += 1;
                }
            }
            next_step = Some(next_step.map_or(k + 1, |s| s.max(k + 1)));
            let l = &mut served[i];
            if ensemble.time_s().is_some_and(|now| t_s < now) {
                l.late += 1;
                continue;
            }
            let rep = ensemble.update(&l.id_text, &l.node_a, &l.node_b, t_s, delta_ps, sigma_ps)?;
            let name = match &rep.outcome {
                Outcome::Bridged => "bridged",
                Outcome::Applied => "applied",
                Outcome::Readmitted => "readmitted",
                Outcome::Rejected => "rejected",
                Outcome::Flagged(_) => "flagged",
                Outcome::Excluded => "excluded",
            };
            *l.outcomes.entry(name).or_default() += 1;
            match &rep.outcome {
                Outcome::Flagged(reason) => {
                    warn!(link = %l.id_text, t_s, "link flagged and left out: {reason}");
                    l.flagged = Some(reason.clone());
                    out.link_event(t_s, &l.id_text, "flagged", reason)?;
                }
                Outcome::Readmitted => {
                    info!(link = %l.id_text, t_s, "link agrees again: re-admitted");
                    l.flagged = None;
                    out.link_event(t_s, &l.id_text, "readmitted", "")?;
                }
                _ => {}
            }
            for (id, reason) in &rep.outvoted {
                warn!(link = %id, t_s, "link flagged and left out: {reason}");
                if let Some(o) = served.iter_mut().find(|o| &o.id_text == id) {
                    o.flagged = Some(reason.clone());
                }
                out.link_event(t_s, id, "flagged", reason)?;
            }
        }
        if finishing && pending.is_empty() {
            report_missed(book.close_before(None, f64::INFINITY), &mut out)?;
            break;
        }
        if let Some(t) = ensemble.time_s() {
            book.forget_states_before(t.min(newest - args.reorder_s));
        }
        if node.wait(Duration::from_millis(2)).is_err() {
            stopped = true;
        }
    }
    out.flush()?;
    let late: u64 = served.iter().map(|l| l.late).sum();
    info!(
        steps,
        late_dropped = late,
        publish_discards = discards.get(),
        "summary: {steps} grid steps of {} s published; {late} estimates arrived after the filter had passed their time (dropped, counted)",
        args.step_s
    );
    let counts: Vec<_> = served.iter().map(|l| book.counts(&l.id_text)).collect();
    let total = |f: fn(&skyclock_ensemble::sessions::LinkSessions) -> u64| -> u64 {
        counts.iter().map(f).sum()
    };
    let (planned, missed) = (total(|c| c.planned), total(|c| c.missed));
    let (unplanned, not_visible) = (total(|c| c.unplanned), total(|c| c.not_visible));
    info!(
        states = states_seen,
        sessions = sessions_seen,
        missed,
        unplanned,
        not_visible,
        "plan: {planned} sync sessions planned ({states_seen} predicted states received), {missed} missed (no locked estimate); {unplanned} locked estimates outside every planned session; {not_visible} refused as predicted not visible"
    );
    if planned == 0 {
        info!(
            "no session plan came from a geometry service: estimates were not judged against one"
        );
    }
    if let Some(path) = &args.report {
        let t = ensemble.time_s().unwrap_or(0.0);
        let links_json: Vec<_> = served
            .iter()
            .map(|l| {
                serde_json::json!({
                    "link": l.id_text,
                    "node_a": l.node_a,
                    "node_b": l.node_b,
                    "estimates": l.received,
                    "locked": l.locked,
                    "late_dropped": l.late,
                    "outcomes": l.outcomes,
                    "flagged": l.flagged,
                    "sessions": book.counts(&l.id_text),
                })
            })
            .collect();
        let offsets: Vec<_> = ensemble
            .offsets_at(t)
            .unwrap_or_default()
            .into_iter()
            .map(|o| serde_json::json!({"node": o.node, "offset_ps": o.offset_ps, "sigma_ps": o.sigma_ps}))
            .collect();
        let pair_json = pair.as_ref().and_then(|(a, b)| ensemble.pair_at(a, b, t).ok()).map(|p| {
            serde_json::json!({"pair": [p.node_a, p.node_b], "offset_ps": p.offset_ps, "sigma_ps": p.sigma_ps, "sub_ns": p.sub_ns})
        });
        let closures: Vec<_> = ensemble
            .closures(f64::INFINITY)
            .unwrap_or_default()
            .into_iter()
            .map(|c| serde_json::json!({"links": c.links, "residual_ps": c.residual_ps, "sigma_ps": c.sigma_ps, "t_s": c.t_s}))
            .collect();
        let report = serde_json::json!({
            "run_id": run_id.to_string(),
            "gauge": format!("{gauge:?}"),
            "time_s": t,
            "steps": steps,
            "step_s": args.step_s,
            "late_dropped": late,
            "publish_discards": discards.get(),
            "sessions": {
                "planned": planned,
                "missed": missed,
                "unplanned_estimates": unplanned,
                "refused_not_visible": not_visible,
                "predicted_states": states_seen,
            },
            "links": links_json,
            "nodes": offsets,
            "pair": pair_json,
            "closures": closures,
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("write {}", path.display()))?;
        info!("report written to {}", path.display());
    }
    Ok(())
}

/// Publishes and writes one grid step: every node's offset from the time scale, and the pair's.
fn emit(
    ensemble: &Ensemble,
    t_s: f64,
    nodes: &[(String, bool)],
    pair: &Option<(String, String)>,
    publisher: &iceoryx2::port::publisher::Publisher<Ipc, TimescaleMsg, ()>,
    out: &mut Outputs,
) -> Result<()> {
    let time_ps = (t_s * PS_PER_S).max(0.0) as u64;
    // A node (or a pair) that no link has tied to the time scale yet has no offset: it is
    // left out of the step (the pair's row says NaN).
    for (name, _) in nodes {
        let Ok(o) = ensemble.offset_at(name, t_s) else {
            continue;
        };
        publisher
            .send_copy(TimescaleMsg {
                time_ps,
                node_a: NodeName::new(name)?,
                offset_ps: o.offset_ps,
                sigma_ps: o.sigma_ps,
                freq_ps_per_s: o.freq_ps_per_s,
                sub_ns: u8::from(o.sigma_ps < 1000.0),
                ..TimescaleMsg::default()
            })
            .map_err(iox("publish a node's offset"))?;
        out.node(t_s, name, o.offset_ps, o.sigma_ps)?;
    }
    if let Some((a, b)) = pair {
        let p = ensemble
            .pair_at(a, b, t_s)
            .unwrap_or(skyclock_ensemble::PairOffset {
                node_a: a.clone(),
                node_b: b.clone(),
                t_s,
                offset_ps: f64::NAN,
                sigma_ps: f64::NAN,
                sub_ns: false,
            });
        publisher
            .send_copy(TimescaleMsg {
                time_ps,
                node_a: NodeName::new(a)?,
                node_b: NodeName::new(b)?,
                offset_ps: p.offset_ps,
                sigma_ps: p.sigma_ps,
                sub_ns: u8::from(p.sub_ns),
                is_pair: 1,
                ..TimescaleMsg::default()
            })
            .map_err(iox("publish the pair's offset"))?;
        out.pair(t_s, a, b, p.offset_ps, p.sigma_ps, p.sub_ns)?;
    }
    Ok(())
}

/// The CSV outputs (none without --out-dir).
struct Outputs {
    nodes: Option<BufWriter<File>>,
    pair: Option<BufWriter<File>>,
    links: Option<BufWriter<File>>,
    sessions: Option<BufWriter<File>>,
}

impl Outputs {
    fn create(dir: Option<&std::path::Path>) -> Result<Outputs> {
        let Some(dir) = dir else {
            return Ok(Outputs {
                nodes: None,
                pair: None,
                links: None,
                sessions: None,
            });
        };
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
        let open = |name: &str, header: &str| -> Result<Option<BufWriter<File>>> {
            let path = dir.join(name);
            let mut w = BufWriter::new(
                File::create(&path).with_context(|| format!("create {}", path.display()))?,
            );
            writeln!(w, "{header}")?;
            Ok(Some(w))
        };
        Ok(Outputs {
            nodes: open("timescale-nodes.csv", "t_s,node,offset_ps,sigma_ps")?,
            pair: open(
                "timescale-pair.csv",
                "t_s,node_a,node_b,offset_ps,sigma_ps,sub_ns",
            )?,
            links: open("timescale-links.csv", "t_s,link,event,reason")?,
            sessions: open(
                "timescale-sessions.csv",
                "link,index,start_s,end_s,estimates,locked",
            )?,
        })
    }

    fn session(&mut self, s: &ClosedSession) -> Result<()> {
        if let Some(w) = &mut self.sessions {
            writeln!(
                w,
                "{},{},{},{},{},{}",
                s.link, s.index, s.start_s, s.end_s, s.estimates, s.locked
            )?;
        }
        Ok(())
    }

    fn node(&mut self, t_s: f64, node: &str, offset_ps: f64, sigma_ps: f64) -> Result<()> {
        if let Some(w) = &mut self.nodes {
            writeln!(w, "{t_s},{node},{offset_ps},{sigma_ps}")?;
        }
        Ok(())
    }

    fn pair(
        &mut self,
        t_s: f64,
        a: &str,
        b: &str,
        offset_ps: f64,
        sigma_ps: f64,
        sub_ns: bool,
    ) -> Result<()> {
        if let Some(w) = &mut self.pair {
            writeln!(
                w,
                "{t_s},{a},{b},{offset_ps},{sigma_ps},{}",
                u8::from(sub_ns)
            )?;
        }
        Ok(())
    }

    fn link_event(&mut self, t_s: f64, link: &str, event: &str, reason: &str) -> Result<()> {
        if let Some(w) = &mut self.links {
            // The reason is free text: quoted, with its quotes doubled (RFC 4180).
            writeln!(
                w,
                "{t_s},{link},{event},\"{}\"",
                reason.replace('"', "\"\"")
            )?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        for w in [
            &mut self.nodes,
            &mut self.pair,
            &mut self.links,
            &mut self.sessions,
        ]
        .into_iter()
        .flatten()
        {
            w.flush()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn links_name_their_nodes_and_satellites_are_m_k() {
        let (id, a, b) = parse_link("ny=New York~0:3").unwrap();
        assert_eq!(
            (id.as_str().unwrap(), a.as_str(), b.as_str()),
            ("ny", "New York", "0:3")
        );
        assert!(is_satellite("0:3") && is_satellite(" 2 : 10") && !is_satellite("New York"));
        assert!(!is_satellite("40.7,-74.0"));
        assert!(parse_link("isl=0:3~0:4").is_ok());
        assert!(parse_link("bad=0:3~New York").is_err());
        assert!(parse_link("same=0:3~0:3").is_err());
        assert!(parse_link("no-ends").is_err());
    }

    /// A declared clock with white FM only: q1 = h0 / 2, in ps^2/s (the filter's phase
    /// diffusion, docs/timescale.md), no frequency random walk; its drift prior is three times
    /// its ageing; white PM becomes the measurement's noise, sqrt(h2 f_h) / (2 pi).
    #[test]
    fn a_declared_clock_gives_the_filter_its_datasheet_noise() {
        let spec = ClockSpec {
            h0_s: 2e-24,
            h2_s3: 4e-28,
            pm_bandwidth_hz: 1e4,
            drift_per_s: 5e-18,
            ..ClockSpec::IDEAL
        };
        let (noise, prior) = declared(&spec).unwrap();
        assert!(
            (noise.q1_ps2_per_s - 1.0).abs() < 1e-12,
            "{}",
            noise.q1_ps2_per_s
        );
        assert_eq!(noise.q2_ps2_per_s3, 0.0);
        let pm_ps = (4e-28f64 * 1e4).sqrt() / (2.0 * std::f64::consts::PI) * 1e12;
        assert!((noise.white_pm_ps - pm_ps).abs() < 1e-9 * pm_ps);
        assert_eq!(prior.drift_sigma_per_s, 1.5e-17);
        for name in ["ideal", "active-maser", "space-rubidium", "csac"] {
            assert!(
                declared(&ClockSpec::preset(name).unwrap()).is_ok(),
                "{name}"
            );
        }
    }
}
