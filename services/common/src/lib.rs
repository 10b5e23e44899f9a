//! What skyclock's services share, so that each `main.rs` stays thin and none repeats another:
//!
//! - [`main_with`]: logging to stderr with `tracing` (`RUST_LOG` overrides the level), then the
//!   service's `run`, whose error is logged and turned into exit status 1;
//! - [`iox`]: iceoryx2's errors (which are `Debug` only) as `anyhow` errors with context;
//! - [`RunSubscriptions`]: the subscribers of a run's four batch streams per link and of its
//!   link states, with a wake-up listener for each, as the correlator and the recorder open them;
//! - the one way to wait and notice a stop: [`wait_once`] (a WaitSet), [`sleep_until`] and
//!   [`sleep_until_with`] (pacing in slices), and [`linger`] (a publisher that stays for its
//!   subscribers, with dead ones cleaned up and a cap).

use std::fmt::Debug;
use std::time::{Duration, Instant};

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

/// Logs to stderr with `tracing`; `RUST_LOG` overrides the level (default `info`). iceoryx2's
/// own log shows errors only, unless `IOX2_LOG_LEVEL` says otherwise.
pub fn init_tracing() {
    skyclock_wire::ports::quiet_iceoryx2();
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

/// The link ids given on a command line (`--links`), each validated; an id given twice is
/// refused.
pub fn parse_link_ids(links: &[String]) -> Result<Vec<LinkId>> {
    let mut out: Vec<LinkId> = Vec::with_capacity(links.len());
    for l in links {
        let id = LinkId::new(l).with_context(|| format!("--links: {l:?}"))?;
        anyhow::ensure!(!out.contains(&id), "--links: {l:?} is given twice");
        out.push(id);
    }
    Ok(out)
}

/// The longest single sleep of a paced loop: a SIGINT or SIGTERM is noticed within one.
pub const SLEEP_SLICE: Duration = Duration::from_millis(100);

/// Sleeps in `waitset` until a wake-up or `timeout`. Returns false when the process should
/// stop: a SIGINT or SIGTERM. Any other interruption of the wait is no reason to stop: Linux
/// gives an epoll wait an EINTR when a stopped process is continued (SIGSTOP, then SIGCONT).
pub fn wait_once(node: &Node<Ipc>, waitset: &WaitSet<Ipc>, timeout: Duration) -> Result<bool> {
    let r = waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
        .map_err(iox("wait"))?;
    Ok(match r {
        WaitSetRunResult::TerminationRequest => false,
        WaitSetRunResult::Interrupt => node.wait(Duration::ZERO).is_ok(),
        _ => true,
    })
}

/// Waits until `due` after `started` by calling `wait` with slices of at most
/// [`SLEEP_SLICE`] (the last one possibly zero), so that a stop is noticed within one. `wait`
/// returns false on a stop request, and so does this.
pub fn sleep_until_with(
    started: Instant,
    due: Duration,
    mut wait: impl FnMut(Duration) -> Result<bool>,
) -> Result<bool> {
    loop {
        let left = due.saturating_sub(started.elapsed());
        if !wait(left.min(SLEEP_SLICE))? {
            return Ok(false);
        }
        if left <= SLEEP_SLICE {
            return Ok(true);
        }
    }
}

/// [`sleep_until_with`] on the node's own wait: false on a SIGINT or SIGTERM.
pub fn sleep_until(node: &Node<Ipc>, started: Instant, due: Duration) -> bool {
    sleep_until_with(started, due, |d| Ok(node.wait(d).is_ok())).unwrap_or(false)
}

/// How a [`linger`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LingerEnd {
    /// Every subscriber left.
    SubscribersLeft,
    /// A stop was requested.
    Stopped,
    /// Subscribers were still there after the cap.
    CapReached,
}

/// Stays while `subscribers()` is above 0, for at most `cap`, calling `wait` (which sleeps,
/// serves what the process serves, and returns false on a stop request) in slices of
/// [`SLEEP_SLICE`]. A publisher that left at once could take undelivered samples with it. Each
/// round removes dead nodes' stale resources first: a SIGKILLed subscriber stays counted until
/// then, and could otherwise hold this process forever.
pub fn linger(
    subscribers: impl Fn() -> usize,
    cap: Duration,
    mut wait: impl FnMut(Duration) -> Result<bool>,
) -> Result<LingerEnd> {
    let started = Instant::now();
    loop {
        if subscribers() == 0 {
            return Ok(LingerEnd::SubscribersLeft);
        }
        skyclock_wire::ports::remove_dead_nodes()?;
        if subscribers() == 0 {
            return Ok(LingerEnd::SubscribersLeft);
        }
        if started.elapsed() >= cap {
            return Ok(LingerEnd::CapReached);
        }
        if !wait(SLEEP_SLICE.min(cap.saturating_sub(started.elapsed())))? {
            return Ok(LingerEnd::Stopped);
        }
    }
}

/// Reads a channel-delay calibration file (`--delays FILE` of the sources and the correlator;
/// format in `skyclock_timetags::delays`).
pub fn read_delays(path: &std::path::Path) -> Result<skyclock_timetags::delays::DelaysFile> {
    let text = std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    skyclock_timetags::delays::DelaysFile::parse(&text)
        .with_context(|| format!("in {}", path.display()))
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
    /// The links, in the order the subscriptions were opened for.
    pub link_ids: Vec<LinkId>,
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
            link_ids: links.to_vec(),
        })
    }

    /// [`wait_once`] in `waitset` (which holds this set's listeners), then drains the
    /// listeners. Returns false when the process should stop.
    pub fn wait(
        &self,
        node: &Node<Ipc>,
        waitset: &WaitSet<Ipc>,
        timeout: Duration,
    ) -> Result<bool> {
        if !wait_once(node, waitset, timeout)? {
            return Ok(false);
        }
        self.drain_listeners()?;
        Ok(true)
    }

    /// Attaches every listener to `waitset`; the wake-ups last as long as the guards.
    pub fn attach<'w>(
        &'w self,
        waitset: &'w WaitSet<Ipc>,
    ) -> Result<Vec<iceoryx2::waitset::WaitSetGuard<'w, 'w, Ipc>>> {
        self.listeners
            .iter()
            .map(|l| waitset.attach_notification(l))
            .collect::<Result<Vec<_>, _>>()
            .map_err(iox("attach listener"))
    }

    /// Drains every listener (after a WaitSet wake-up).
    pub fn drain_listeners(&self) -> Result<()> {
        for l in &self.listeners {
            l.try_wait(|_| {}).map_err(iox("drain listener"))?;
        }
        Ok(())
    }

    /// Whether the producers are done at `now` ([`IdleWatch::done`]), with `received(i)`
    /// telling whether port `i` has had data; each stream given up without data is logged.
    pub fn producers_done(
        &self,
        watch: &mut IdleWatch,
        now: Instant,
        received: impl Fn(usize) -> bool,
    ) -> bool {
        let Some(silent) = watch.done(
            now,
            self.ports.iter().enumerate().map(|(i, p)| {
                (
                    received(i),
                    p.service.dynamic_config().number_of_publishers(),
                )
            }),
        ) else {
            return false;
        };
        for i in silent {
            let p = &self.ports[i];
            tracing::warn!(
                "stream {}/{} of link {} had no publisher and no data for the idle grace of {} s; given up",
                p.party.name(),
                p.channel.name(),
                self.link_ids[p.link],
                watch.grace.as_secs_f64()
            );
        }
        true
    }
}

/// Decides when a consumer that exits when idle (`--exit-when-idle`) may stop: once every
/// stream has had data and has no publisher left, or has had no publisher for a grace period
/// without ever having data (a producer that never appeared, or died before its first batch,
/// must not hold the consumer forever).
#[derive(Debug, Clone)]
pub struct IdleWatch {
    grace: Duration,
    /// When each stream last had a publisher (or the watch started).
    last_live: Vec<Instant>,
}

impl IdleWatch {
    /// A watch over `streams` streams, started at `now`.
    pub fn new(streams: usize, grace: Duration, now: Instant) -> IdleWatch {
        IdleWatch {
            grace,
            last_live: vec![now; streams],
        }
    }

    /// `streams` gives each stream's (has had data, publishers now). Returns `None` while
    /// some stream may still deliver, and otherwise the streams given up without any data
    /// (empty when every stream delivered).
    pub fn done(
        &mut self,
        now: Instant,
        streams: impl Iterator<Item = (bool, usize)>,
    ) -> Option<Vec<usize>> {
        let mut silent = Vec::new();
        let mut all_done = true;
        for (i, (had_data, publishers)) in streams.enumerate() {
            if publishers > 0 {
                self.last_live[i] = now;
                all_done = false;
            } else if !had_data {
                if now.duration_since(self.last_live[i]) >= self.grace {
                    silent.push(i);
                } else {
                    all_done = false;
                }
            }
        }
        all_done.then_some(silent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_id_given_twice_is_refused() {
        let ids = |v: &[&str]| parse_link_ids(&v.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(ids(&["a", "b"]).unwrap().len(), 2);
        assert!(ids(&["a", "b", "a"]).is_err());
        assert!(ids(&["a/b"]).is_err());
    }

    #[test]
    fn idle_waits_for_publishers_and_gives_up_on_silent_streams_after_the_grace() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut w = IdleWatch::new(2, 10 * s, t0);
        // Stream 0 delivers and goes; stream 1 never had a publisher.
        assert_eq!(w.done(t0 + s, [(true, 1), (false, 0)].into_iter()), None);
        assert_eq!(
            w.done(t0 + 2 * s, [(true, 0), (false, 0)].into_iter()),
            None
        );
        assert_eq!(
            w.done(t0 + 10 * s, [(true, 0), (false, 0)].into_iter()),
            Some(vec![1])
        );
        // A publisher that appears resets its stream's grace, and one with data is done at once.
        let mut w = IdleWatch::new(2, 10 * s, t0);
        assert_eq!(
            w.done(t0 + 9 * s, [(false, 1), (true, 0)].into_iter()),
            None
        );
        assert_eq!(
            w.done(t0 + 12 * s, [(false, 0), (true, 0)].into_iter()),
            None
        );
        assert_eq!(
            w.done(t0 + 19 * s, [(false, 0), (true, 0)].into_iter()),
            Some(vec![0])
        );
        assert_eq!(
            IdleWatch::new(1, 10 * s, t0).done(t0, [(true, 0)].into_iter()),
            Some(vec![])
        );
    }

    #[test]
    fn sleeping_in_slices_ends_at_the_due_time_and_on_a_stop() {
        let started = Instant::now();
        let mut slices = Vec::new();
        let due = Duration::from_millis(250);
        let done = sleep_until_with(started, due, |d| {
            slices.push(d);
            std::thread::sleep(d);
            Ok(true)
        })
        .unwrap();
        assert!(done && started.elapsed() >= due);
        assert!(slices.iter().all(|&d| d <= SLEEP_SLICE), "{slices:?}");
        let mut calls = 0;
        assert!(
            !sleep_until_with(Instant::now(), Duration::from_secs(60), |_| {
                calls += 1;
                Ok(calls < 3)
            })
            .unwrap()
        );
        assert_eq!(calls, 3);
    }
}
