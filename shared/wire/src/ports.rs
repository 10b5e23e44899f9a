//! Thin helpers that open or create skyclock's iceoryx2 pieces with the QoS of [`crate::qos`],
//! so that every service builds its ports the same way.
//!
//! The pattern of a stream: a publish-subscribe service plus an event service of the same
//! name. The publisher sends, then notifies; the subscriber attaches a listener of the event
//! service to a WaitSet, and on wake-up drains the listener and then the subscriber.

use core::fmt::Debug;
use core::time::Duration;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::error::PortError;
use crate::msg::{BatchHeader, CompactBatchHeader, LinkStateQuery, LinkStateReply};
use crate::names::service_name;
use crate::qos::{EventQos, PubSubQos, RequestResponseQos};

/// The service flavour of skyclock: inter-process, shared memory.
pub type Ipc = ipc::Service;
/// A timestamp batch service: a `[u64]` slice of ps timestamps with a [`BatchHeader`].
pub type BatchService = publish_subscribe::PortFactory<Ipc, [u64], BatchHeader>;
/// A publisher of timestamp batches.
pub type BatchPublisher = Publisher<Ipc, [u64], BatchHeader>;
/// A subscriber of timestamp batches.
pub type BatchSubscriber = Subscriber<Ipc, [u64], BatchHeader>;
/// A compact batch service: one `skyclock-compact` batch as a `[u8]` slice with a
/// [`CompactBatchHeader`] (what `skyclock-bridge` carries between hosts).
pub type CompactService = publish_subscribe::PortFactory<Ipc, [u8], CompactBatchHeader>;
/// A service of fixed-size messages (link states, estimates, truth).
pub type MessageService<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
/// The event service that accompanies a publish-subscribe service, for WaitSet wake-ups.
pub type WakeupService = event::PortFactory<Ipc>;

/// Creates a node named `name` (for example `skyclock-source-<run>-<link>-a`). With
/// [`SignalHandlingMode::HandleTerminationRequests`] (what services use) iceoryx2 catches
/// SIGINT/SIGTERM and its WaitSets return a termination request; with
/// [`SignalHandlingMode::Disabled`] the caller keeps its own handlers.
pub fn create_node(name: &str, signals: SignalHandlingMode) -> Result<Node<Ipc>, PortError> {
    let node_name =
        NodeName::new(name).map_err(|e| PortError::iceoryx("validate node name", name, e))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(signals)
        .create::<Ipc>()
        .map_err(|e| PortError::iceoryx("create node", name, e))
}

/// Opens, or creates, the batch service `name` with `qos`.
pub fn open_batch_service(
    node: &Node<Ipc>,
    name: &str,
    qos: &PubSubQos,
) -> Result<BatchService, PortError> {
    open_slice_service::<u64, BatchHeader>(node, &service_name(name)?, qos)
        .map_err(|e| PortError::iceoryx("open or create batch service", name, e))
}

/// Opens, or creates, the compact batch service `name` (what `skyclock-bridge` carries
/// between hosts) with `qos` (normally [`PubSubQos::COMPACT`]).
pub fn open_compact_service(
    node: &Node<Ipc>,
    name: &str,
    qos: &PubSubQos,
) -> Result<CompactService, PortError> {
    open_slice_service::<u8, CompactBatchHeader>(node, &service_name(name)?, qos)
        .map_err(|e| PortError::iceoryx("open or create compact batch service", name, e))
}

fn open_slice_service<T, H>(
    node: &Node<Ipc>,
    name: &ServiceName,
    qos: &PubSubQos,
) -> Result<
    publish_subscribe::PortFactory<Ipc, [T], H>,
    iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
>
where
    T: Debug + ZeroCopySend + 'static,
    H: Debug + ZeroCopySend + 'static,
{
    node.service_builder(name)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed)
        .history_size(qos.history)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .enable_safe_overflow(qos.safe_overflow)
        .open_or_create()
}

/// Opens, or creates, the service `name` of fixed-size messages `T` with `qos`.
pub fn open_message_service<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    name: &str,
    qos: &PubSubQos,
) -> Result<MessageService<T>, PortError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed)
        .history_size(qos.history)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .enable_safe_overflow(qos.safe_overflow)
        .open_or_create()
        .map_err(|e| PortError::iceoryx("open or create message service", name, e))
}

/// Opens, or creates, the wake-up event service of the same `name` as a publish-subscribe
/// service.
pub fn open_wakeup_service(
    node: &Node<Ipc>,
    name: &str,
    qos: &EventQos,
) -> Result<WakeupService, PortError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_listeners(qos.max_listeners)
        .max_notifiers(qos.max_notifiers)
        .max_nodes(qos.max_nodes)
        .open_or_create()
        .map_err(|e| PortError::iceoryx("open or create event service", name, e))
}

/// A batch stream's publishing side: its service, its publisher and the notifier of its
/// wake-up service of the same name, as every producer of batches (the sources, the replay,
/// the live ingest) opens them.
pub struct BatchStream {
    /// The batch service.
    pub service: BatchService,
    /// Its publisher (deadline backpressure, see [`batch_publisher`]).
    pub publisher: BatchPublisher,
    /// The notifier that wakes its subscribers.
    pub notifier: iceoryx2::port::notifier::Notifier<Ipc>,
}

/// Opens the batch stream `name` for publishing: [`open_batch_service`] with `qos`,
/// [`batch_publisher`] with `deadline` and `discards`, and a notifier of the wake-up service
/// `name` ([`EventQos::WAKEUP`]).
pub fn open_batch_stream(
    node: &Node<Ipc>,
    name: &str,
    qos: &PubSubQos,
    deadline: Duration,
    discards: &DiscardCounter,
) -> Result<BatchStream, PortError> {
    let service = open_batch_service(node, name, qos)?;
    let publisher = batch_publisher(&service, qos, deadline, discards)?;
    let notifier = open_wakeup_service(node, name, &EventQos::WAKEUP)?
        .notifier_builder()
        .create()
        .map_err(|e| PortError::iceoryx("create notifier", name, e))?;
    Ok(BatchStream {
        service,
        publisher,
        notifier,
    })
}

/// Counts the samples a publisher discarded for a subscriber whose buffer stayed full past the
/// backpressure deadline. Clones share the count.
#[derive(Clone, Debug, Default)]
pub struct DiscardCounter(Arc<AtomicU64>);

impl DiscardCounter {
    /// The number of discards so far (one per sample and subscriber).
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// The chosen backpressure policy: on a full subscriber buffer, retry (iceoryx2 waits
/// adaptively between retries) until `deadline` has passed, then discard the sample for that
/// subscriber only, and count it. The other subscribers still receive it.
fn deadline_handler(
    deadline: Duration,
    discards: &DiscardCounter,
) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send + 'static {
    let count = Arc::clone(&discards.0);
    move |info: &BackpressureInfo| {
        if info.elapsed_time >= deadline {
            count.fetch_add(1, Ordering::Relaxed);
            BackpressureAction::DiscardData
        } else {
            BackpressureAction::Retry
        }
    }
}

/// Creates a batch publisher that loans slices of up to `qos.max_slice_len` timestamps, with
/// the deadline backpressure policy (see [`crate::qos::BACKPRESSURE_DEADLINE`]); discards are
/// counted in `discards`. The caller should also call `node.try_cleanup_dead_nodes()` when
/// the count grows, so that a dead subscriber's slot is freed.
pub fn batch_publisher(
    service: &BatchService,
    qos: &PubSubQos,
    deadline: Duration,
    discards: &DiscardCounter,
) -> Result<BatchPublisher, PortError> {
    service
        .publisher_builder()
        .initial_max_slice_len(qos.max_slice_len)
        .max_loaned_samples(qos.publisher_max_loaned)
        .set_backpressure_handler(deadline_handler(deadline, discards))
        .create()
        .map_err(|e| PortError::iceoryx("create batch publisher", service.name().as_str(), e))
}

/// Creates a subscriber of a batch service with the buffer of `qos`.
pub fn batch_subscriber(
    service: &BatchService,
    qos: &PubSubQos,
) -> Result<BatchSubscriber, PortError> {
    service
        .subscriber_builder()
        .buffer_size(qos.subscriber_buffer)
        .create()
        .map_err(|e| PortError::iceoryx("create batch subscriber", service.name().as_str(), e))
}

/// Creates a publisher of fixed-size messages with the deadline backpressure policy.
pub fn message_publisher<T: Debug + ZeroCopySend>(
    service: &MessageService<T>,
    qos: &PubSubQos,
    deadline: Duration,
    discards: &DiscardCounter,
) -> Result<Publisher<Ipc, T, ()>, PortError> {
    service
        .publisher_builder()
        .max_loaned_samples(qos.publisher_max_loaned)
        .set_backpressure_handler(deadline_handler(deadline, discards))
        .create()
        .map_err(|e| PortError::iceoryx("create message publisher", service.name().as_str(), e))
}

/// Creates a subscriber of fixed-size messages with the buffer of `qos`.
pub fn message_subscriber<T: Debug + ZeroCopySend>(
    service: &MessageService<T>,
    qos: &PubSubQos,
) -> Result<Subscriber<Ipc, T, ()>, PortError> {
    service
        .subscriber_builder()
        .buffer_size(qos.subscriber_buffer)
        .create()
        .map_err(|e| PortError::iceoryx("create message subscriber", service.name().as_str(), e))
}

/// Loans a slice of `tags.len()` timestamps in shared memory, writes the tags into it (the one
/// copy, from the producer's buffer or a mapped file into the slot), stamps `header`'s
/// `publish_time_ns` on `CLOCK_MONOTONIC`, sends, and notifies the wake-up service. Returns the
/// header as sent. Used by every batch producer (sources, replay), so that they publish alike.
pub fn publish_batch(
    publisher: &BatchPublisher,
    notifier: &iceoryx2::port::notifier::Notifier<Ipc>,
    mut header: BatchHeader,
    tags: &[u64],
) -> Result<BatchHeader, PortError> {
    let name = "batch";
    let sample = publisher
        .loan_slice_uninit(tags.len())
        .map_err(|e| PortError::iceoryx("loan a batch slice", name, e))?;
    let mut sample = sample.write_from_fn(|i| tags[i]);
    header.publish_time_ns = crate::clock::monotonic_ns();
    *sample.user_header_mut() = header;
    sample
        .send()
        .map_err(|e| PortError::iceoryx("send a batch", name, e))?;
    notifier
        .notify()
        .map_err(|e| PortError::iceoryx("notify a batch", name, e))?;
    Ok(header)
}

/// Waits until each of `services` has at least `n` subscribers, polling every 10 ms. Returns
/// `false` when the node reports a termination request (SIGINT/SIGTERM) first. `on_wait` is
/// called once with the smallest count seen, if waiting is needed (for a log line).
pub fn wait_for_subscribers<'a>(
    node: &Node<Ipc>,
    services: impl Iterator<Item = &'a BatchService> + Clone,
    n: usize,
    mut on_wait: impl FnMut(usize),
) -> bool {
    let mut said = false;
    loop {
        let have = services
            .clone()
            .map(|s| s.dynamic_config().number_of_subscribers())
            .min()
            .unwrap_or(n);
        if have >= n {
            return true;
        }
        if !said {
            on_wait(have);
            said = true;
        }
        if node.wait(Duration::from_millis(10)).is_err() {
            return false;
        }
    }
}

/// The link-state query service: [`LinkStateQuery`] requests, [`LinkStateReply`] responses.
pub type QueryService = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    LinkStateQuery,
    (),
    LinkStateReply,
    (),
>;

/// Opens, or creates, the request-response service `name` with `qos`.
pub fn open_query_service(
    node: &Node<Ipc>,
    name: &str,
    qos: &RequestResponseQos,
) -> Result<QueryService, PortError> {
    node.service_builder(&service_name(name)?)
        .request_response::<LinkStateQuery, LinkStateReply>()
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .max_servers(qos.max_servers)
        .max_clients(qos.max_clients)
        .max_active_requests_per_client(qos.max_active_requests_per_client)
        .max_response_buffer_size(qos.max_response_buffer_size)
        .max_nodes(qos.max_nodes)
        .open_or_create()
        .map_err(|e| PortError::iceoryx("open or create request-response service", name, e))
}

/// The server of a query service: a full client queue discards the reply (the client times
/// out), so that no client can stall the server.
pub fn query_server(
    service: &QueryService,
) -> Result<iceoryx2::port::server::Server<Ipc, LinkStateQuery, (), LinkStateReply, ()>, PortError>
{
    service
        .server_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| PortError::iceoryx("create query server", service.name().as_str(), e))
}

/// A client of a query service; a full server queue discards the request (it times out).
pub fn query_client(
    service: &QueryService,
) -> Result<iceoryx2::port::client::Client<Ipc, LinkStateQuery, (), LinkStateReply, ()>, PortError>
{
    service
        .client_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| PortError::iceoryx("create query client", service.name().as_str(), e))
}

/// Lets iceoryx2 print only its errors (and worse) on stderr, unless `IOX2_LOG_LEVEL` says
/// otherwise (`fatal`, `error`, `warn`, `info`, `debug`, `trace`), so that a user reads
/// skyclock's own messages: iceoryx2 warns at `warn` on every process that no config file was
/// loaded, which skyclock never uses. Every skyclock process calls this first.
pub fn quiet_iceoryx2() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Removes the stale resources (in /dev/shm and the iceoryx2 root directory) of every dead
/// node of this user, for example after a `kill -9`. Returns how many dead nodes were cleaned.
pub fn remove_dead_nodes() -> Result<usize, PortError> {
    let mut cleaned = 0;
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| PortError::iceoryx("list nodes", "*", e))?;
    Ok(cleaned)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::{Channel, LinkId, Party, RunId};
    use crate::names;
    use iceoryx2::port::update_connections::UpdateConnections;
    use std::sync::atomic::{AtomicBool, AtomicUsize};

    /// Aborts the whole test process if a test is still running after `limit`: a hang in
    /// shared memory must fail loudly, not stall CI. This bounds a hang; it measures nothing.
    struct Watchdog(Arc<AtomicBool>);

    impl Watchdog {
        fn arm(what: &'static str, limit: Duration) -> Watchdog {
            let done = Arc::new(AtomicBool::new(false));
            let flag = Arc::clone(&done);
            std::thread::spawn(move || {
                let step = Duration::from_millis(50);
                let mut waited = Duration::ZERO;
                while waited < limit {
                    if flag.load(Ordering::Relaxed) {
                        return;
                    }
                    std::thread::sleep(step);
                    waited += step;
                }
                eprintln!("watchdog: {what} still running after {limit:?}; aborting");
                std::process::abort();
            });
            Watchdog(done)
        }
    }

    impl Drop for Watchdog {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
        }
    }

    const WATCHDOG_LIMIT: Duration = Duration::from_secs(30);
    /// Bounded polling: at most this many non-blocking receive attempts, 1 ms apart.
    const MAX_POLLS: usize = 5_000;

    /// A run id unique to this process and test, so parallel tests and runs never share a
    /// service.
    fn unique_run() -> RunId {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        RunId::new(&format!("wiretest-{}-{n}", std::process::id())).unwrap()
    }

    fn exists(name: &str, pattern: MessagingPattern) -> bool {
        Ipc::does_exist(
            &service_name(name).unwrap(),
            Config::global_config(),
            pattern,
        )
        .unwrap()
    }

    #[test]
    fn a_loaned_slice_written_in_place_arrives_with_its_header() {
        let _dog = Watchdog::arm("batch round trip", WATCHDOG_LIMIT);
        let run = unique_run();
        let link = LinkId::new("l0").unwrap();
        let name = names::batch(&run, &link, Party::B, Channel::Remote).unwrap();
        let qos = PubSubQos::BATCH.max_slice_len(4096).max_subscribers(1);
        const N: usize = 3000;
        {
            let node =
                create_node(&format!("wire-test-{run}"), SignalHandlingMode::Disabled).unwrap();
            let service = open_batch_service(&node, &name, &qos).unwrap();
            let wakeup = open_wakeup_service(&node, &name, &EventQos::WAKEUP).unwrap();
            let subscriber = batch_subscriber(&service, &qos).unwrap();
            let listener = wakeup.listener_builder().create().unwrap();
            let discards = DiscardCounter::default();
            let publisher =
                batch_publisher(&service, &qos, Duration::from_secs(1), &discards).unwrap();
            let notifier = wakeup.notifier_builder().create().unwrap();
            assert_eq!(service.dynamic_config().number_of_subscribers(), 1);

            let ts = |i: usize| 1_000_000 + 7 * i as u64;
            let mut sample = publisher.loan_slice_uninit(N).unwrap();
            for (i, slot) in sample.payload_mut().iter_mut().enumerate() {
                slot.write(ts(i));
            }
            // SAFETY: every element was written in the loop above.
            let mut sample = unsafe { sample.assume_init() };
            *sample.user_header_mut() = BatchHeader {
                run_id: run,
                link_id: link,
                epoch: 17,
                sequence: 5,
                first_ps: ts(0),
                last_ps: ts(N - 1),
                end_ps: ts(N - 1) + 1,
                count: N as u64,
                publish_time_ns: 123,
                party: Party::B.code(),
                channel: Channel::Remote.code(),
                reserved_0: [0; 6],
            };
            assert_eq!(sample.send().unwrap(), 1);
            assert!(notifier.notify().unwrap() >= 1);

            let mut woken = 0;
            let mut received = None;
            for _ in 0..MAX_POLLS {
                listener.try_wait(|_| woken += 1).unwrap();
                if let Some(s) = subscriber.receive().unwrap() {
                    received = Some(s);
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let received = received.expect("the batch arrives within the poll bound");
            let h = received.user_header();
            assert_eq!(h.run_id.as_str().unwrap(), run.as_str().unwrap());
            assert_eq!(h.link_id.as_str().unwrap(), "l0");
            assert_eq!((h.epoch, h.sequence, h.count), (17, 5, N as u64));
            assert_eq!((h.first_ps, h.last_ps), (ts(0), ts(N - 1)));
            assert_eq!(h.party().unwrap(), Party::B);
            assert_eq!(h.channel().unwrap(), Channel::Remote);
            assert_eq!(h.publish_time_ns, 123);
            let payload = received.payload();
            assert_eq!(payload.len(), N);
            assert!(payload.iter().enumerate().all(|(i, &v)| v == ts(i)));
            assert!(woken >= 1, "the notification reached the listener");
            assert_eq!(discards.get(), 0);
            assert!(subscriber.receive().unwrap().is_none());
            assert!(exists(&name, MessagingPattern::PublishSubscribe));
        }
        // Everything dropped: the last node removed the services, so no stale files remain.
        assert!(!exists(&name, MessagingPattern::PublishSubscribe));
        assert!(!exists(&name, MessagingPattern::Event));
    }

    #[test]
    fn a_query_reaches_the_server_and_its_reply_comes_back() {
        let _dog = Watchdog::arm("query round trip", WATCHDOG_LIMIT);
        let run = unique_run();
        let name = names::link_state_query(&run).unwrap();
        let qos = RequestResponseQos::LINK_STATE_QUERY;
        {
            let node =
                create_node(&format!("wire-test-{run}"), SignalHandlingMode::Disabled).unwrap();
            let service = open_query_service(&node, &name, &qos).unwrap();
            let server = query_server(&service).unwrap();
            let client = query_client(&service).unwrap();
            let link = LinkId::new("q1").unwrap();
            let pending = client
                .send_copy(LinkStateQuery {
                    link_id: link,
                    sim_time_ps: 77,
                })
                .unwrap();
            let mut served = false;
            for _ in 0..MAX_POLLS {
                if let Some(req) = server.receive().unwrap() {
                    assert_eq!(req.payload().sim_time_ps, 77);
                    let mut reply = LinkStateReply::default();
                    reply.state.link_id = req.payload().link_id;
                    reply.state.sim_time_ps = req.payload().sim_time_ps;
                    reply.state.range_m = 1234.5;
                    req.send_copy(reply).unwrap();
                    served = true;
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            assert!(served, "the request arrives within the poll bound");
            let mut answer = None;
            for _ in 0..MAX_POLLS {
                if let Some(r) = pending.receive().unwrap() {
                    answer = Some(*r.payload());
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let answer = answer.expect("the reply arrives within the poll bound");
            assert_eq!(answer.state.range_m, 1234.5);
            assert_eq!(answer.status().unwrap(), crate::QueryStatus::Ok);
        }
        assert!(!exists(&name, MessagingPattern::RequestResponse));
    }

    #[test]
    fn a_subscriber_that_never_reads_costs_counted_discards_not_a_hang() {
        let _dog = Watchdog::arm("deadline backpressure", WATCHDOG_LIMIT);
        let run = unique_run();
        let name = names::truth(&run, &LinkId::new("l1").unwrap()).unwrap();
        let qos = PubSubQos::TRUTH.subscriber_buffer(1).max_subscribers(1);
        {
            let node =
                create_node(&format!("wire-test-{run}"), SignalHandlingMode::Disabled).unwrap();
            let service = open_message_service::<crate::TruthMsg>(&node, &name, &qos).unwrap();
            let stalled = message_subscriber(&service, &qos).unwrap();
            let discards = DiscardCounter::default();
            let publisher =
                message_publisher(&service, &qos, Duration::from_millis(20), &discards).unwrap();
            // Connections are lazy on both sides: a subscriber that never looked for the
            // publisher is not connected, and iceoryx2 skips it without backpressure.
            publisher.update_connections().unwrap();
            assert!(stalled.receive().unwrap().is_none());
            for i in 0..3u64 {
                let msg = crate::TruthMsg {
                    b_time_ps: i,
                    ..Default::default()
                };
                publisher.send_copy(msg).unwrap();
            }
            // The first message fills the one-slot buffer; the next two wait out the deadline
            // and are discarded for that subscriber, each counted.
            assert_eq!(discards.get(), 2);
        }
        assert!(!exists(&name, MessagingPattern::PublishSubscribe));
    }

    #[test]
    fn opening_a_service_with_another_payload_type_fails() {
        let _dog = Watchdog::arm("incompatible types", WATCHDOG_LIMIT);
        let run = unique_run();
        let name = names::estimates(&run, &LinkId::new("l2").unwrap()).unwrap();
        let node = create_node(&format!("wire-test-{run}"), SignalHandlingMode::Disabled).unwrap();
        let _estimates =
            open_message_service::<crate::SyncEstimateMsg>(&node, &name, &PubSubQos::ESTIMATE)
                .unwrap();
        let wrong = open_message_service::<crate::TruthMsg>(&node, &name, &PubSubQos::ESTIMATE);
        assert!(matches!(wrong, Err(PortError::Iceoryx { .. })));
    }
}
