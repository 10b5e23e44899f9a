//! `skyclock-geometry`: the ground segment's ephemeris service. For every served link it
//! publishes the predicted link state (range, range rate, non-reciprocity, transmissions,
//! kappas, visibility, predicted t_bin) at each step of sim time, `--lead-s` ahead of it, on the
//! run's link-state service, so that the correlator always has the states it needs.
//!
//! It also answers request-response queries for a served link's state at any sim time
//! (`skyclock/<run>/link-state-query`, [`LinkStateQuery`] -> [`LinkStateReply`]; `skyclock-ctl
//! query` is a client), computed as the published states are, so a query at a step's time
//! returns that step's state bit for bit. Request-response has no wake-up of its own: clients
//! notify the event service of the same name after sending, and this service waits for it in a
//! WaitSet while it paces.

use std::cell::Cell;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::server::Server;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use skyclock_service::{linger, sleep_until_with, wait_once, LingerEnd};
use skyclock_sky::{link_state, Constellation, LinkState, Scenario};
use skyclock_wire::ports::{
    create_node, message_publisher, open_message_service, open_query_service, open_wakeup_service,
    query_server, DiscardCounter, Ipc,
};
use skyclock_wire::qos::{EventQos, PubSubQos, RequestResponseQos};
use skyclock_wire::simtime::{sim_time_in_range, sim_time_ps, SimTimeError};
use skyclock_wire::{
    names, LinkId, LinkStateMsg, LinkStateQuery, LinkStateReply, QueryStatus, RunId, SessionMsg,
};
use skyclock_world::plan::Session;
use skyclock_world::schedule::{
    link_sessions, run_schedule, session_state_steps, PlanFile, SessionSource,
};
use skyclock_world::LinkSpec;
use tracing::{info, warn};

/// Pacing of the publication.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Speed {
    /// Each state `--lead-s` before its sim time comes, in real time.
    Real,
    /// Every state at once (for sources run with `--speed max`).
    Max,
}

/// Publishes predicted link states for the served links over iceoryx2.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// Run id: the namespace of every service name.
    #[arg(long)]
    run_id: String,
    /// Built-in scenario name (single-orbit, master-clock, realistic) or TOML file.
    #[arg(long, default_value = "realistic")]
    scenario: String,
    /// A served link, `ID=A~B` (A a station or `M:K`, B `M:K`); repeat for more links.
    #[arg(long = "link", default_value = "ny-0-3=New York~0:3")]
    links: Vec<String>,
    /// A link plan (`skyclock-ctl link-plan`): serve its links and their sync sessions
    /// instead of --link and --session-s.
    #[arg(long, conflicts_with_all = ["links", "session_s"])]
    plan: Option<std::path::PathBuf>,
    /// Length of each sync session, s, as the sources take it: each link's sessions are one
    /// every --session-period-s from --at-s, those in which the link is visible at their
    /// start. The session plan is published (`skyclock/<run>/sessions`) and states only
    /// around the sessions (each session plus the lead and a step on each side), so that a
    /// day of sessions costs only their states. Default: the scenario's `[sessions]`, or else
    /// one session over the whole run.
    #[arg(long)]
    session_s: Option<f64>,
    /// Period of the sync sessions, s. Default: the scenario's `[sessions]` period, or else
    /// 600 s.
    #[arg(long)]
    session_period_s: Option<f64>,
    /// Sim time the run starts at, s after the scenario epoch.
    #[arg(long, default_value_t = 16_075.0)]
    at_s: f64,
    /// The same start as UTC (2026-12-25T12:00:00Z), instead of --at-s: seconds after the
    /// scenario's `time.epoch_utc` (elapsed, leap seconds counted).
    #[arg(long, value_name = "UTC", conflicts_with = "at_s")]
    at: Option<String>,
    /// Duration of the run, s; states cover it plus the lead and a step on each side.
    #[arg(long, default_value_t = 20.0)]
    duration_s: f64,
    /// Step between states, s (default: the scenario's time step).
    #[arg(long)]
    step_s: Option<f64>,
    /// How far ahead of sim time each state is published, s.
    #[arg(long, default_value_t = 2.0)]
    lead_s: f64,
    /// Pacing: `real` or `max` (all states at once).
    #[arg(long, value_enum, default_value_t = Speed::Real)]
    speed: Speed,
    /// Subscribers the link-state service must have before the first state (and the first
    /// session: a subscriber of the session plan, such as the time scale, subscribes to it
    /// before it subscribes to the link states).
    #[arg(long, default_value_t = 1)]
    expect_subscribers: usize,
    /// How long a send retries on a subscriber's full buffer before it discards the state for
    /// that subscriber (counted), ms.
    #[arg(long, default_value_t = 1000)]
    backpressure_deadline_ms: u64,
    /// After the last state, how long to stay at most for the subscribers to leave (answering
    /// queries meanwhile), s. Dead subscribers are cleaned up as it waits.
    #[arg(long, default_value_t = 60.0)]
    linger_max_s: f64,
}

/// What answers queries: the world and the served links.
struct Ephemeris<'a> {
    scenario: &'a Scenario,
    constellation: &'a Constellation,
    links: &'a [LinkSpec],
    server: Server<Ipc, LinkStateQuery, (), LinkStateReply, ()>,
    listener: Listener<Ipc>,
    /// Queries answered (a Cell: the WaitSet holds the listener borrowed while this counts).
    answered: Cell<u64>,
}

impl Ephemeris<'_> {
    /// The reply to one query.
    fn reply(&self, q: &LinkStateQuery) -> LinkStateReply {
        let mut r = LinkStateReply::default();
        let Some(l) = self.links.iter().find(|l| l.id == q.link_id) else {
            r.status = QueryStatus::UnknownLink.code();
            return r;
        };
        // The wire's one time limit (which `skyclock-ctl query` checks too): a time no
        // publisher could have stamped is refused.
        if !sim_time_in_range(q.sim_time_ps) {
            r.status = QueryStatus::BadTime.code();
            return r;
        }
        let t = q.sim_time_ps as f64 * 1e-12;
        let st = link_state(self.scenario, self.constellation, &l.link, t);
        match state_msg(l.id, &st, self.scenario.link.nonreciprocity_correction) {
            Ok(m) => r.state = m,
            Err(_) => r.status = QueryStatus::BadTime.code(),
        }
        r
    }

    /// Answers every query waiting.
    fn serve(&self) -> Result<()> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| anyhow::anyhow!("drain query listener: {e:?}"))?;
        while let Some(req) = self
            .server
            .receive()
            .map_err(|e| anyhow::anyhow!("receive query: {e:?}"))?
        {
            let reply = self.reply(req.payload());
            if let Err(e) = req.send_copy(reply) {
                warn!("a query's reply could not be sent: {e:?}");
            }
            self.answered.set(self.answered.get() + 1);
        }
        Ok(())
    }

    /// Waits up to `timeout` while answering queries. Returns false on a termination request.
    fn wait(&self, node: &Node<Ipc>, waitset: &WaitSet<Ipc>, timeout: Duration) -> Result<bool> {
        let go_on = wait_once(node, waitset, timeout)?;
        self.serve()?;
        Ok(go_on)
    }
}

fn main() {
    skyclock_service::main_with(|| run(Args::parse()));
}

/// The wire message of a predicted state. The non-reciprocity is passed only when the
/// scenario's profile corrects it (model.md section 1): the paper profile's photons fly on
/// reciprocal light times, so subtracting the exact value there would bias delta by it.
fn state_msg(
    link_id: LinkId,
    st: &LinkState,
    nonreciprocity_correction: bool,
) -> Result<LinkStateMsg, SimTimeError> {
    Ok(LinkStateMsg {
        link_id,
        sim_time_ps: sim_time_ps(st.t_s)?,
        range_m: st.range_m,
        range_rate_mps: st.range_rate_mps,
        nonreciprocity_ps: if nonreciprocity_correction {
            st.nonreciprocity_s * 1e12
        } else {
            0.0
        },
        transmission_ab: st.transmission_ab,
        transmission_ba: st.transmission_ba,
        kappa_a_local: st.kappa_a_local,
        kappa_a_remote: st.kappa_a_remote,
        kappa_b_local: st.kappa_b_local,
        kappa_b_remote: st.kappa_b_remote,
        t_bin_ps: LinkStateMsg::encode_t_bin(
            (st.visible && st.t_bin_s.is_finite()).then_some(st.t_bin_s * 1e12),
        ),
        visible: u8::from(st.visible),
        reserved_0: [0; 7],
    })
}

/// The session plan's messages, in order of their start: `(start_s, message)`.
fn session_msgs(links: &[LinkSpec], sessions: &[Vec<Session>]) -> Result<Vec<(f64, SessionMsg)>> {
    let mut out = Vec::new();
    for (l, link_sessions) in links.iter().zip(sessions) {
        for (k, s) in link_sessions.iter().enumerate() {
            out.push((
                s.start_s,
                SessionMsg {
                    link_id: l.id,
                    start_ps: sim_time_ps(s.start_s)?,
                    end_ps: sim_time_ps(s.start_s + s.duration_s)?,
                    index: u32::try_from(k)?,
                    count: u32::try_from(link_sessions.len())?,
                },
            ));
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

fn run(args: Args) -> Result<()> {
    let run_id = RunId::new(&args.run_id).context("--run-id")?;
    let scenario = skyclock_world::load_scenario(&args.scenario)?;
    let args = Args {
        at_s: scenario
            .time
            .resolve_at_s(args.at_s, args.at.as_deref())
            .context("--at")?,
        ..args
    };
    let constellation = Constellation::new(&scenario);
    let plan = args
        .plan
        .as_deref()
        .map(|p| PlanFile::read(p, &scenario))
        .transpose()?;
    let links = match &plan {
        Some(p) => p.link_specs(&scenario)?,
        None => skyclock_world::parse_links(&args.links, &scenario)?,
    };
    let step = args.step_s.unwrap_or(scenario.time.step_s);
    anyhow::ensure!(step > 0.0 && step.is_finite(), "--step-s must be > 0");
    anyhow::ensure!(args.duration_s > 0.0, "--duration-s must be > 0");
    // Each link's sessions, as its sources compute them; the steps to publish, each with the
    // links it serves (every step of the run without a schedule).
    let (session_s, period_s) = run_schedule(&scenario, args.session_s, args.session_period_s);
    let mut sessions: Vec<Vec<Session>> = Vec::with_capacity(links.len());
    for (i, l) in links.iter().enumerate() {
        let source = match &plan {
            Some(p) => SessionSource::Plan {
                starts_s: &p.links[i].sessions_s,
                session_s: p.session_s,
            },
            None => SessionSource::Run {
                start_s: args.at_s,
                duration_s: args.duration_s,
                session_s,
                period_s,
            },
        };
        sessions.push(link_sessions(&scenario, &constellation, &l.link, source)?.1);
    }
    let steps = session_state_steps(&sessions, args.lead_s, step);
    let mut plan_msgs = session_msgs(&links, &sessions)?.into_iter().peekable();

    let node = create_node(
        &names::node("skyclock-geometry", &run_id, &[])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let name = names::link_state(&run_id)?;
    let qos = PubSubQos::LINK_STATE;
    let service = open_message_service::<LinkStateMsg>(&node, &name, &qos)?;
    let discards = DiscardCounter::default();
    let deadline = Duration::from_millis(args.backpressure_deadline_ms);
    let publisher = message_publisher(&service, &qos, deadline, &discards)?;
    let notifier = open_wakeup_service(&node, &name, &EventQos::WAKEUP)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("create notifier: {e:?}"))?;
    let s_name = names::sessions(&run_id)?;
    let s_service = open_message_service::<SessionMsg>(&node, &s_name, &PubSubQos::SESSION)?;
    let s_publisher = message_publisher(&s_service, &PubSubQos::SESSION, deadline, &discards)?;
    let q_name = names::link_state_query(&run_id)?;
    let q_service = open_query_service(&node, &q_name, &RequestResponseQos::LINK_STATE_QUERY)?;
    let eph = Ephemeris {
        scenario: &scenario,
        constellation: &constellation,
        links: &links,
        server: query_server(&q_service)?,
        listener: open_wakeup_service(&node, &q_name, &EventQos::WAKEUP)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("create query listener: {e:?}"))?,
        answered: Cell::new(0),
    };
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("create waitset: {e:?}"))?;
    let _guard = waitset
        .attach_notification(&eph.listener)
        .map_err(|e| anyhow::anyhow!("attach query listener: {e:?}"))?;
    info!(
        run = %run_id,
        links = ?links.iter().map(|l| format!("{}={}", l.id, l.link.name())).collect::<Vec<_>>(),
        step_s = step, lead_s = args.lead_s,
        sessions = sessions.iter().map(Vec::len).sum::<usize>(),
        "geometry ready (answering queries on {q_name})"
    );

    let mut said = false;
    while service.dynamic_config().number_of_subscribers() < args.expect_subscribers {
        if !said {
            info!("waiting for {} subscriber(s)", args.expect_subscribers);
            said = true;
        }
        if !eph.wait(&node, &waitset, Duration::from_millis(10))? {
            return Ok(());
        }
    }
    publisher
        .update_connections()
        .map_err(|e| anyhow::anyhow!("update connections: {e:?}"))?;
    s_publisher
        .update_connections()
        .map_err(|e| anyhow::anyhow!("update connections: {e:?}"))?;

    if args.at_s - args.lead_s - step < 0.0 {
        info!(
            "the run starts within the lead plus a step of the epoch: states begin at 0 s, the \
             earliest sim time the wire carries"
        );
    }
    let started = Instant::now();
    let mut sent = 0u64;
    let mut planned = 0u64;
    let mut stopped = false;
    for (k, served) in steps {
        let t = k as f64 * step;
        if args.speed == Speed::Real {
            let due = Duration::from_secs_f64((t - args.at_s - args.lead_s).max(0.0));
            if !sleep_until_with(started, due, |d| eph.wait(&node, &waitset, d))? {
                stopped = true;
                break;
            }
        } else {
            eph.serve()?;
            if node.wait(Duration::ZERO).is_err() {
                stopped = true;
                break;
            }
        }
        // Each session goes out with its first state (a step before its start less the lead).
        while let Some(m) = plan_msgs.next_if(|(start_s, _)| *start_s <= t + args.lead_s + step) {
            s_publisher
                .send_copy(m.1)
                .map_err(|e| anyhow::anyhow!("send session: {e:?}"))?;
            planned += 1;
        }
        for l in served.iter().map(|&i| &links[i]) {
            let st = link_state(&scenario, &constellation, &l.link, t);
            publisher
                .send_copy(state_msg(
                    l.id,
                    &st,
                    scenario.link.nonreciprocity_correction,
                )?)
                .map_err(|e| anyhow::anyhow!("send link state: {e:?}"))?;
            sent += 1;
        }
        notifier
            .notify()
            .map_err(|e| anyhow::anyhow!("notify: {e:?}"))?;
    }
    // Stay until stopped, or until the subscribers are gone (at most --linger-max-s): a
    // publisher that leaves at once could take undelivered states with it.
    if !stopped {
        info!(
            "all {sent} states published; answering queries until the subscribers leave (at most {} s) or a signal",
            args.linger_max_s
        );
        let end = linger(
            || service.dynamic_config().number_of_subscribers(),
            Duration::from_secs_f64(args.linger_max_s),
            |d| eph.wait(&node, &waitset, d),
        )?;
        if end == LingerEnd::CapReached {
            warn!(
                "subscribers still there after --linger-max-s {} s; leaving",
                args.linger_max_s
            );
        }
    }
    info!(
        states = sent,
        sessions = planned,
        discards = discards.get(),
        queries = eph.answered.get(),
        "summary: {sent} link states and {planned} sync sessions published, {} discarded for slow or dead subscribers; {} queries answered",
        discards.get(),
        eph.answered.get()
    );
    Ok(())
}
