//! Every QoS setting of skyclock's services, in one place and sized on purpose.
//!
//! iceoryx2 preallocates, per publisher, the worst case of samples that can be in flight:
//!
//! ```text
//! samples = max_subscribers * (subscriber_buffer + subscriber_max_borrowed) + history + publisher_max_loaned
//! bytes  ~= samples * (max_slice_len * element size + header)
//! ```
//!
//! [`PubSubQos::samples_per_publisher`] and [`PubSubQos::publisher_payload_bytes`] compute this.
//! For the defaults below (u64 timestamps):
//!
//! | service | samples | max slice | per publisher |
//! |---|---|---|---|
//! | a batch stream ([`PubSubQos::BATCH`]) | 3 x (4 + 2) + 0 + 2 = 20 | 65 536 | 20 x 512 KiB = 10 MiB |
//! | one link (4 batch streams) | | | 40 MiB |
//! | link states ([`PubSubQos::LINK_STATE`], 128 B each) | 6 x (256 + 2) + 0 + 2 = 1 550 | | 194 KiB |
//! | sync sessions ([`PubSubQos::SESSION`], 56 B each) | 6 x (256 + 2) + 0 + 2 = 1 550 | | 85 KiB |
//! | estimates of a link ([`PubSubQos::ESTIMATE`], 144 B each) | 4 x (64 + 2) + 0 + 2 = 266 | | 37 KiB |
//! | truth of a link ([`PubSubQos::TRUTH`], 80 B each) | 2 x (64 + 2) + 0 + 2 = 134 | | 10 KiB |
//!
//! Checked on this machine: the IPC bench's publisher (1 subscriber, buffer 2: 6 slots of
//! 1 048 576 timestamps) has a data segment of 50 332 830 B in /dev/shm, 48 MiB plus 1 182 B of
//! headers; pages are touched only as slots are used.
//!
//! A batch of 1 048 576 timestamps (8 MiB) under the batch QoS would need 160 MiB per
//! publisher; size such streams down with [`PubSubQos::max_subscribers`] and
//! [`PubSubQos::subscriber_buffer`]. Containers often mount /dev/shm with 64 MiB.
//!
//! Every service here turns safe overflow **off**: iceoryx2 would otherwise silently replace
//! the oldest sample of a full subscriber buffer, a loss no one counts. Instead a full buffer
//! makes the publisher retry until [`BACKPRESSURE_DEADLINE`], then discard for that subscriber
//! with a count (see [`crate::ports::batch_publisher`]), so a dead or stopped subscriber
//! never stalls its publisher.

use core::time::Duration;

/// Subscriber buffer of a batch stream, in batches. With 65 536-timestamp batches at 10 M
/// timestamps/s per channel this is 26 ms of slack before backpressure begins.
pub const BATCH_SUBSCRIBER_BUFFER: usize = 4;
/// Batches a batch subscriber may hold at once (the correlator holds the one it processes and
/// the previous one).
pub const BATCH_SUBSCRIBER_MAX_BORROWED: usize = 2;
/// Batch subscribers per stream: the correlator, the recorder and one spare (tests, inspection).
pub const BATCH_MAX_SUBSCRIBERS: usize = 3;
/// Batch publishers per stream: the source, and its restarted successor while the dead one is
/// being cleaned up.
pub const BATCH_MAX_PUBLISHERS: usize = 2;
/// Batches a source may loan at once (one being written, one being sent).
pub const BATCH_PUBLISHER_MAX_LOANED: usize = 2;
/// The largest batch a source may loan, in timestamps (512 KiB). Larger loans fail with
/// `ExceedsMaxLoanSize` rather than growing the segment behind the footprint's back.
pub const BATCH_MAX_SLICE_LEN: usize = 65_536;

/// Subscriber buffer of a compact (bridged) batch stream, in batches: four of the iceoryx2
/// link's 64-frame receive inboxes.
pub const COMPACT_SUBSCRIBER_BUFFER: usize = 256;
/// The compact batch slice a bridge first loans, bytes; larger batches grow the segment in
/// powers of two (a default 10 ms batch of 50 000 timestamps takes about 120 KiB).
pub const COMPACT_INITIAL_SLICE_BYTES: usize = 1 << 18;

/// Subscriber buffer of the link-state service, in states: 64 links at a 1 s step with a 4 s
/// lead.
pub const LINK_STATE_SUBSCRIBER_BUFFER: usize = 256;
/// Subscriber buffer of an estimate or truth service, in messages.
pub const ESTIMATE_SUBSCRIBER_BUFFER: usize = 64;
/// Subscribers of the estimate services: correlator or reporter, recorder, launch script
/// summary, spare.
pub const SMALL_MAX_SUBSCRIBERS: usize = 4;
/// Subscribers of the link-state and session services: two correlators (one per core), the
/// time scale, the recorder, a test or `skyclock-ctl` client, spare.
pub const LINK_STATE_MAX_SUBSCRIBERS: usize = 6;
/// Subscribers of a truth service: the reporting side and a test. The correlator never opens
/// it.
pub const TRUTH_MAX_SUBSCRIBERS: usize = 2;
/// Messages a subscriber of a small-message service may hold at once.
pub const SMALL_SUBSCRIBER_MAX_BORROWED: usize = 2;
/// Publishers of a small-message service: the producer and its restarted successor.
pub const SMALL_MAX_PUBLISHERS: usize = 2;
/// Messages a small-message publisher may loan at once.
pub const SMALL_PUBLISHER_MAX_LOANED: usize = 2;

/// History kept for late subscribers: none. A restarted correlator picks up the live streams
/// and re-acquires; replaying old batches would only delay that.
pub const HISTORY: usize = 0;
/// Nodes (processes) that may open one service: the sources, geometry, correlator, recorder,
/// the launch script's reporter and tests, with room for restarts.
pub const MAX_NODES: usize = 16;
/// Listeners on the event service that accompanies a publish-subscribe service (one per
/// subscriber, plus spare).
pub const EVENT_MAX_LISTENERS: usize = 8;
/// Notifiers on the event service (one per publisher, plus spare).
pub const EVENT_MAX_NOTIFIERS: usize = 4;

/// How long a publisher retries on a full subscriber buffer before it discards that batch for
/// that subscriber (and counts it). Long enough to ride out a scheduling hiccup on a loaded
/// 2-core machine; short enough that a `SIGSTOP`ped subscriber costs a source less than a
/// second of stall per batch.
pub const BACKPRESSURE_DEADLINE: Duration = Duration::from_millis(200);

/// The QoS of one publish-subscribe service and of its publishers, built from the constants
/// above and adjusted with the `const` setters.
///
/// ```
/// use skyclock_wire::qos::PubSubQos;
/// // A 1M-timestamp stream for one subscriber only.
/// let qos = PubSubQos::BATCH.max_slice_len(1 << 20).max_subscribers(1).subscriber_buffer(2);
/// assert_eq!(qos.samples_per_publisher(), 1 * (2 + 2) + 0 + 2);
/// assert_eq!(qos.publisher_payload_bytes(8), 6 * (8 << 20));
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PubSubQos {
    /// Samples each subscriber can queue before the publisher meets backpressure.
    pub subscriber_buffer: usize,
    /// Samples each subscriber may hold (borrow) at once.
    pub subscriber_max_borrowed: usize,
    /// Publishers the service admits.
    pub max_publishers: usize,
    /// Subscribers the service admits.
    pub max_subscribers: usize,
    /// Nodes that may open the service.
    pub max_nodes: usize,
    /// Samples kept for late subscribers.
    pub history: usize,
    /// Whether a full subscriber buffer silently drops its oldest sample (iceoryx2's default),
    /// instead of backpressure.
    pub safe_overflow: bool,
    /// Samples a publisher may loan at once.
    pub publisher_max_loaned: usize,
    /// The longest slice a publisher may loan, in elements (1 for non-slice payloads).
    pub max_slice_len: usize,
}

impl PubSubQos {
    /// Timestamp batch streams.
    pub const BATCH: PubSubQos = PubSubQos {
        subscriber_buffer: BATCH_SUBSCRIBER_BUFFER,
        subscriber_max_borrowed: BATCH_SUBSCRIBER_MAX_BORROWED,
        max_publishers: BATCH_MAX_PUBLISHERS,
        max_subscribers: BATCH_MAX_SUBSCRIBERS,
        max_nodes: MAX_NODES,
        history: HISTORY,
        safe_overflow: false,
        publisher_max_loaned: BATCH_PUBLISHER_MAX_LOANED,
        max_slice_len: BATCH_MAX_SLICE_LEN,
    };

    /// The link-state service.
    pub const LINK_STATE: PubSubQos = PubSubQos {
        subscriber_buffer: LINK_STATE_SUBSCRIBER_BUFFER,
        subscriber_max_borrowed: SMALL_SUBSCRIBER_MAX_BORROWED,
        max_publishers: SMALL_MAX_PUBLISHERS,
        max_subscribers: LINK_STATE_MAX_SUBSCRIBERS,
        max_nodes: MAX_NODES,
        history: HISTORY,
        safe_overflow: false,
        publisher_max_loaned: SMALL_PUBLISHER_MAX_LOANED,
        max_slice_len: 1,
    };

    /// The sync-session service: the geometry service's session plan
    /// ([`crate::SessionMsg`]), sized as the link states it comes with.
    pub const SESSION: PubSubQos = PubSubQos::LINK_STATE;

    /// A sync-estimate service.
    pub const ESTIMATE: PubSubQos = PubSubQos {
        subscriber_buffer: ESTIMATE_SUBSCRIBER_BUFFER,
        max_subscribers: SMALL_MAX_SUBSCRIBERS,
        ..PubSubQos::LINK_STATE
    };

    /// The compact form of a batch stream, which `skyclock-bridge` hands to the iceoryx2 link
    /// on one host and takes from it on the other ([`crate::CompactBatchHeader`] over `[u8]`).
    ///
    /// The one service with **safe overflow on**, on purpose: the link's publisher runs in the
    /// bridge's single thread, so backpressure there would stall the thread that drains it.
    /// The buffer holds four of the link's 64-frame inboxes, the bridge drains it after every
    /// propagation, and a batch lost to overflow is still counted, by its sequence number.
    pub const COMPACT: PubSubQos = PubSubQos {
        subscriber_buffer: COMPACT_SUBSCRIBER_BUFFER,
        subscriber_max_borrowed: 2,
        max_publishers: 3,
        max_subscribers: 4,
        max_nodes: 6,
        history: HISTORY,
        safe_overflow: true,
        publisher_max_loaned: 2,
        max_slice_len: COMPACT_INITIAL_SLICE_BYTES,
    };

    /// The readiness beacon of an importing bridge ([`crate::BridgeBeaconMsg`]): a beacon
    /// superseded by the next one 100 ms later, so safe overflow on; losing one costs nothing.
    pub const BRIDGE_BEACON: PubSubQos = PubSubQos {
        subscriber_buffer: 4,
        max_subscribers: 4,
        safe_overflow: true,
        ..PubSubQos::ESTIMATE
    };

    /// A truth service.
    pub const TRUTH: PubSubQos = PubSubQos {
        max_subscribers: TRUTH_MAX_SUBSCRIBERS,
        ..PubSubQos::ESTIMATE
    };

    /// Sets [`PubSubQos::subscriber_buffer`].
    pub const fn subscriber_buffer(mut self, n: usize) -> Self {
        self.subscriber_buffer = n;
        self
    }

    /// Sets [`PubSubQos::max_subscribers`].
    pub const fn max_subscribers(mut self, n: usize) -> Self {
        self.max_subscribers = n;
        self
    }

    /// Sets [`PubSubQos::max_publishers`].
    pub const fn max_publishers(mut self, n: usize) -> Self {
        self.max_publishers = n;
        self
    }

    /// Sets [`PubSubQos::max_slice_len`].
    pub const fn max_slice_len(mut self, n: usize) -> Self {
        self.max_slice_len = n;
        self
    }

    /// Sets [`PubSubQos::safe_overflow`]; keep it off wherever loss must be counted.
    pub const fn safe_overflow(mut self, on: bool) -> Self {
        self.safe_overflow = on;
        self
    }

    /// The samples iceoryx2 preallocates per publisher: every subscriber's full buffer and
    /// borrowed samples, the history, and the publisher's own loans.
    pub const fn samples_per_publisher(&self) -> usize {
        self.max_subscribers * (self.subscriber_buffer + self.subscriber_max_borrowed)
            + self.history
            + self.publisher_max_loaned
    }

    /// The payload bytes preallocated per publisher in shared memory, for elements of
    /// `element_size` bytes (headers and bookkeeping add a little on top).
    pub const fn publisher_payload_bytes(&self, element_size: usize) -> usize {
        self.samples_per_publisher() * self.max_slice_len * element_size
    }
}

/// The QoS of the geometry service's request-response service ([`crate::LinkStateQuery`]).
///
/// Queries are rare (a correlator that starts late, an operator's `skyclock-ctl query`), so
/// the queues are short. Overflow is off both ways, and both ports discard on a full queue
/// instead of waiting: a dead or stalled client never holds up the geometry service, and a
/// client whose request is discarded sees no reply and reports a timeout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RequestResponseQos {
    /// Servers the service admits (the geometry service, and one restarted one).
    pub max_servers: usize,
    /// Clients the service admits.
    pub max_clients: usize,
    /// Requests one client may have in flight.
    pub max_active_requests_per_client: usize,
    /// Responses a client's pending request can queue.
    pub max_response_buffer_size: usize,
    /// Nodes that may open the service.
    pub max_nodes: usize,
}

impl RequestResponseQos {
    /// The link-state query service.
    pub const LINK_STATE_QUERY: RequestResponseQos = RequestResponseQos {
        max_servers: 2,
        max_clients: 8,
        max_active_requests_per_client: 4,
        max_response_buffer_size: 2,
        max_nodes: MAX_NODES,
    };
}

/// The QoS of an event service that accompanies a publish-subscribe service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EventQos {
    /// Listeners the service admits.
    pub max_listeners: usize,
    /// Notifiers the service admits.
    pub max_notifiers: usize,
    /// Nodes that may open the service.
    pub max_nodes: usize,
}

impl EventQos {
    /// The wake-up events of every skyclock publish-subscribe service.
    pub const WAKEUP: EventQos = EventQos {
        max_listeners: EVENT_MAX_LISTENERS,
        max_notifiers: EVENT_MAX_NOTIFIERS,
        max_nodes: MAX_NODES,
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprints_match_the_documented_table() {
        assert_eq!(PubSubQos::BATCH.samples_per_publisher(), 20);
        assert_eq!(PubSubQos::BATCH.publisher_payload_bytes(8), 10 << 20);
        assert_eq!(PubSubQos::LINK_STATE.samples_per_publisher(), 1550);
        assert_eq!(PubSubQos::ESTIMATE.samples_per_publisher(), 266);
        assert_eq!(PubSubQos::TRUTH.samples_per_publisher(), 134);
        assert_eq!(
            PubSubQos::BATCH
                .max_slice_len(1 << 20)
                .publisher_payload_bytes(8),
            160 << 20
        );
    }

    #[test]
    fn every_service_counts_its_losses() {
        for q in [
            PubSubQos::BATCH,
            PubSubQos::LINK_STATE,
            PubSubQos::ESTIMATE,
            PubSubQos::TRUTH,
        ] {
            assert!(!q.safe_overflow);
            assert_eq!(q.history, 0);
        }
    }
}
