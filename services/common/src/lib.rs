//! What skyclock's services share, so that each `main.rs` stays thin and none repeats another:
//!
//! - [`main_with`]: logging to stderr with `tracing` (`RUST_LOG` overrides the level), then the
//!   service's `run`, whose error is logged and turned into exit status 1;
//! - [`iox`]: iceoryx2's errors (which are `Debug` only) as `anyhow` errors with context;
//! - [`RunSubscriptions`]: the subscribers of a run's four batch streams per link and of its
//!   link states, with a wake-up listener for each, as the correlator and the recorder open them.

use std::fmt::Debug;
use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use skyclock_pipeline::convert::STREAMS;
use skyclock_wire::ports::{
    batch_subscriber, message_subscriber, open_batch_service, open_message_service,
    open_wakeup_service, BatchService, BatchSubscriber, Ipc,
};
use skyclock_wire::qos::{EventQos, PubSubQos};
use skyclock_wire::{names, Channel, LinkId, LinkStateMsg, Party, RunId};

/// Logs to stderr with `tracing`; `RUST_LOG` overrides the level (default `info`).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

/// A service's `main`: logging, then `run`; an error is logged with its causes and the process
/// exits with status 1.
pub fn main_with(run: impl FnOnce() -> Result<()>) {
    init_tracing();
    if let Err(e) = run() {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

/// Converts an iceoryx2 error (only `Debug`) into an `anyhow` error saying what failed.
pub fn iox<E: Debug>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e:?}")
}

/// The link ids given on a command line (`--links`), each validated.
pub fn parse_link_ids(links: &[String]) -> Result<Vec<LinkId>> {
    links
        .iter()
        .map(|l| LinkId::new(l).with_context(|| format!("--links: {l:?}")))
        .collect()
}

/// One batch stream of a run: a link's party's channel, its service and a subscriber.
pub struct BatchPort {
    /// Index of the link in the list the subscriptions were opened for.
    pub link: usize,
    /// The party.
    pub party: Party,
    /// The channel.
    pub channel: Channel,
    /// The batch service (for its publisher count).
    pub service: BatchService,
    /// The subscriber.
    pub subscriber: BatchSubscriber,
}

/// The subscriptions of a consumer of a run: the four batch streams of each link (in
/// [`STREAMS`] order, link after link) and the run's link states, each with a listener of its
/// wake-up event service when asked for (a busy-polling consumer needs none).
pub struct RunSubscriptions {
    /// The batch streams.
    pub ports: Vec<BatchPort>,
    /// The link-state subscriber.
    pub link_states: Subscriber<Ipc, LinkStateMsg, ()>,
    /// One listener per service, for a WaitSet; empty without wake-ups.
    pub listeners: Vec<Listener<Ipc>>,
}

impl RunSubscriptions {
    /// Opens (or creates) every service and its subscriber for `links` of `run` on `node`.
    pub fn open(
        node: &Node<Ipc>,
        run: &RunId,
        links: &[LinkId],
        wakeups: bool,
    ) -> Result<RunSubscriptions> {
        let mut listeners = Vec::new();
        let mut listen = |name: &str| -> Result<()> {
            if wakeups {
                listeners.push(
                    open_wakeup_service(node, name, &EventQos::WAKEUP)?
                        .listener_builder()
                        .create()
                        .map_err(iox("create listener"))?,
                );
            }
            Ok(())
        };
        let mut ports = Vec::new();
        for (k, id) in links.iter().enumerate() {
            for &(party, channel) in &STREAMS {
                let name = names::batch(run, id, party, channel)?;
                let service = open_batch_service(node, &name, &PubSubQos::BATCH)?;
                let subscriber = batch_subscriber(&service, &PubSubQos::BATCH)?;
                listen(&name)?;
                ports.push(BatchPort {
                    link: k,
                    party,
                    channel,
                    service,
                    subscriber,
                });
            }
        }
        let ls_name = names::link_state(run)?;
        let ls_service =
            open_message_service::<LinkStateMsg>(node, &ls_name, &PubSubQos::LINK_STATE)?;
        let link_states = message_subscriber(&ls_service, &PubSubQos::LINK_STATE)?;
        listen(&ls_name)?;
        Ok(RunSubscriptions {
            ports,
            link_states,
            listeners,
        })
    }

    /// Sleeps in `waitset` (which holds this set's listeners) until a wake-up or `timeout`,
    /// then drains the listeners. Returns false when the process should stop: a SIGINT or
    /// SIGTERM. Any other interruption of the wait is no reason to stop: Linux gives an epoll
    /// wait an EINTR when a stopped process is continued (SIGSTOP, then SIGCONT).
    pub fn wait(
        &self,
        node: &Node<Ipc>,
        waitset: &WaitSet<Ipc>,
        timeout: Duration,
    ) -> Result<bool> {
        let r = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(iox("wait"))?;
        match r {
            WaitSetRunResult::TerminationRequest => return Ok(false),
            WaitSetRunResult::Interrupt if node.wait(Duration::ZERO).is_err() => return Ok(false),
            _ => {}
        }
        self.drain_listeners()?;
        Ok(true)
    }

    /// Drains every listener (after a WaitSet wake-up).
    pub fn drain_listeners(&self) -> Result<()> {
        for l in &self.listeners {
            l.try_wait(|_| {}).map_err(iox("drain listener"))?;
        }
        Ok(())
    }

    /// Whether every batch stream has had data (`received(i)` for port `i`) and has no
    /// publisher left: the producers are done.
    pub fn producers_done(&self, received: impl Fn(usize) -> bool) -> bool {
        self.ports
            .iter()
            .enumerate()
            .all(|(i, p)| received(i) && p.service.dynamic_config().number_of_publishers() == 0)
    }
}
