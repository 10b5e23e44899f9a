//! The two sides of a bridge: [`Exports`] read a host's raw batch streams and hand their
//! compact form to the link; [`Imports`] take the compact form from the link and publish the
//! raw streams on this host.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde_json::{json, Value};
use skyclock_pipeline::latency::Latency;
use skyclock_pipeline::sequence::{Arrival, StreamSeq};
use skyclock_service::iox;
use skyclock_wire::clock::{monotonic_ns, realtime_ns};
use skyclock_wire::names::service_name;
use skyclock_wire::ports::{
    batch_subscriber, message_publisher, open_batch_service, open_batch_stream,
    open_compact_service, open_message_service, BatchService, BatchStream, BatchSubscriber,
    CompactService, DiscardCounter, Ipc, MessageService,
};
use skyclock_wire::qos::PubSubQos;
use skyclock_wire::{
    names, BatchHeader, BridgeBeaconMsg, Channel, CompactBatchHeader, CompactKind, LinkId, Party,
    RunId,
};
use tracing::{info, warn};

/// How often an importing bridge sends its beacon.
pub const BEACON_PERIOD: Duration = Duration::from_millis(100);

/// The name prefixes the link may carry: the bridge's own services of each exported and
/// imported party (`skyclock/<run>/bridge/<link>/<party>/`).
pub fn admitted_names(run: &RunId, exports: &Exports, imports: &Imports) -> Result<Vec<String>> {
    let mut out = Vec::new();
    for (link, party) in exports.parties().chain(imports.parties()) {
        let beacon = names::bridge_beacon(run, link, party)?;
        out.push(beacon.trim_end_matches("ready").to_owned());
    }
    out.sort();
    out.dedup();
    Ok(out)
}

type CompactPublisher = Publisher<Ipc, [u8], CompactBatchHeader>;
type CompactSubscriber = Subscriber<Ipc, [u8], CompactBatchHeader>;

/// The counts of one bridged stream.
#[derive(Debug, Default)]
struct Counts {
    batches: u64,
    tags: u64,
    /// Compact payload bytes.
    wire_bytes: u64,
}

impl Counts {
    fn add(&mut self, tags: u64, bytes: usize) {
        self.batches += 1;
        self.tags += tags;
        self.wire_bytes += bytes as u64;
    }

    fn json(&self) -> Value {
        let header = std::mem::size_of::<CompactBatchHeader>() as u64;
        let per_ts = |bytes: u64| {
            if self.tags == 0 {
                Value::Null
            } else {
                json!(bytes as f64 / self.tags as f64)
            }
        };
        json!({
            "batches": self.batches,
            "timestamps": self.tags,
            "payload_bytes": self.wire_bytes,
            "payload_bytes_per_timestamp": per_ts(self.wire_bytes),
            "bytes_per_timestamp_with_headers": per_ts(self.wire_bytes + self.batches * header),
        })
    }
}

/// `LINK/PARTY` of each party, comma-separated ("none" when there is none).
fn describe<'a>(parties: impl Iterator<Item = (&'a LinkId, Party)>) -> String {
    let list: Vec<String> = parties.map(|(l, p)| format!("{l}/{}", p.name())).collect();
    if list.is_empty() {
        "none".into()
    } else {
        list.join(", ")
    }
}

fn stream_label(link: &LinkId, party: Party, channel: Channel) -> String {
    format!("{link}/{}/{}", party.name(), channel.name())
}

/// One exported stream: the host's raw stream in, its compact form out.
struct ExportStream {
    channel: Channel,
    raw: BatchService,
    /// Subscribed once the far side's beacon has come.
    subscriber: Option<BatchSubscriber>,
    compact: (CompactService, CompactPublisher),
    seq: StreamSeq,
    counts: Counts,
    /// The stream's producer is gone and its end marker was sent.
    ended: bool,
    /// The stream had a publisher at some point.
    had_publisher: bool,
    last: Option<BatchHeader>,
    encode_errors: u64,
    /// Each batch's age when this bridge read it: from the source's publication to the read,
    /// on this host's monotonic clock, ns.
    read_age: Latency,
}

struct ExportParty {
    link: LinkId,
    party: Party,
    beacon_name: String,
    beacon: Option<(
        MessageService<BridgeBeaconMsg>,
        Subscriber<Ipc, BridgeBeaconMsg, ()>,
    )>,
    /// The epoch of the last beacon seen (the far bridge's start).
    beacon_epoch: Option<u64>,
    streams: Vec<ExportStream>,
}

/// The exported parties of a bridge.
pub struct Exports {
    parties: Vec<ExportParty>,
}

impl Exports {
    /// Opens the raw and compact services of every exported party (nothing is read before the
    /// far side's beacon).
    pub fn open(node: &Node<Ipc>, run: &RunId, parties: &[(LinkId, Party)]) -> Result<Exports> {
        let mut out = Vec::new();
        for (link, party) in parties {
            let mut streams = Vec::new();
            for &channel in Channel::ALL {
                let raw_name = names::batch(run, link, *party, channel)?;
                let raw = open_batch_service(node, &raw_name, &PubSubQos::BATCH)?;
                let name = names::compact_batch(run, link, *party, channel)?;
                let service = open_compact_service(node, &name, &PubSubQos::COMPACT)?;
                let publisher = service
                    .publisher_builder()
                    .initial_max_slice_len(PubSubQos::COMPACT.max_slice_len)
                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                    .max_loaned_samples(PubSubQos::COMPACT.publisher_max_loaned)
                    .create()
                    .map_err(iox("create the compact batch publisher"))?;
                let compact = (service, publisher);
                streams.push(ExportStream {
                    channel,
                    raw,
                    subscriber: None,
                    compact,
                    seq: StreamSeq::default(),
                    counts: Counts::default(),
                    ended: false,
                    had_publisher: false,
                    last: None,
                    encode_errors: 0,
                    read_age: Latency::default(),
                });
            }
            out.push(ExportParty {
                link: *link,
                party: *party,
                beacon_name: names::bridge_beacon(run, link, *party)?,
                beacon: None,
                beacon_epoch: None,
                streams,
            });
        }
        Ok(Exports { parties: out })
    }

    fn parties(&self) -> impl Iterator<Item = (&LinkId, Party)> {
        self.parties.iter().map(|p| (&p.link, p.party))
    }

    /// `LINK/PARTY` of every exported party.
    pub fn describe(&self) -> String {
        describe(self.parties())
    }

    /// Reads the beacons, and every batch of the parties whose far side listens, into the
    /// compact services; sends an end marker for each stream whose producer has gone.
    pub fn poll(&mut self, node: &Node<Ipc>) -> Result<()> {
        for p in &mut self.parties {
            for s in &mut p.streams {
                let publishers = s.raw.dynamic_config().number_of_publishers();
                if publishers > 0 {
                    s.had_publisher = true;
                    if s.ended {
                        info!(
                            "{}: a producer is back; the stream goes on",
                            stream_label(&p.link, p.party, s.channel)
                        );
                        s.ended = false;
                    }
                }
            }
            p.read_beacons(node)?;
            if p.beacon_epoch.is_none() {
                continue;
            }
            for s in &mut p.streams {
                s.forward(&p.link, p.party)?;
            }
        }
        Ok(())
    }

    /// Whether every exported stream has ended (its end marker was sent).
    pub fn done(&self) -> bool {
        self.parties
            .iter()
            .all(|p| p.streams.iter().all(|s| s.ended))
    }

    /// A progress line.
    pub fn progress(&self) -> String {
        if self.parties.is_empty() {
            return "no exports".into();
        }
        let (mut batches, mut tags, mut bytes) = (0, 0, 0);
        for s in self.parties.iter().flat_map(|p| &p.streams) {
            batches += s.counts.batches;
            tags += s.counts.tags;
            bytes += s.counts.wire_bytes;
        }
        let waiting = self
            .parties
            .iter()
            .filter(|p| p.beacon_epoch.is_none())
            .count();
        format!(
            "sent {batches} batches, {tags} timestamps, {:.2} B/timestamp{}",
            if tags == 0 {
                0.0
            } else {
                bytes as f64 / tags as f64
            },
            if waiting > 0 {
                format!(" ({waiting} part(ies) waiting for the far side's beacon)")
            } else {
                String::new()
            }
        )
    }

    /// The report of every exported stream.
    pub fn report(&self) -> Value {
        let mut out = Vec::new();
        for p in &self.parties {
            for s in &p.streams {
                let mut v = s.counts.json();
                v["stream"] = json!(stream_label(&p.link, p.party, s.channel));
                v["lost_before_the_bridge"] = json!(s.seq.lost());
                v["epochs"] = json!(s.seq.epochs());
                v["encode_errors"] = json!(s.encode_errors);
                v["ended"] = json!(s.ended);
                v["far_side_listened"] = json!(p.beacon_epoch.is_some());
                v["read_age_ns"] = percentiles_json(&s.read_age);
                out.push(v);
            }
        }
        Value::Array(out)
    }
}

impl ExportParty {
    /// Opens the beacon's mirror once the link has created it, and drains it.
    fn read_beacons(&mut self, node: &Node<Ipc>) -> Result<()> {
        if self.beacon.is_none() {
            // The link creates the mirror with iceoryx2's default settings: open it as it is.
            let Ok(service) = node
                .service_builder(&service_name(&self.beacon_name)?)
                .publish_subscribe::<BridgeBeaconMsg>()
                .open()
            else {
                return Ok(());
            };
            let subscriber = service
                .subscriber_builder()
                .create()
                .map_err(iox("create the beacon subscriber"))?;
            self.beacon = Some((service, subscriber));
        }
        let Some((_, subscriber)) = &self.beacon else {
            return Ok(());
        };
        while let Some(sample) = subscriber.receive().map_err(iox("receive a beacon"))? {
            let epoch = sample.payload().epoch;
            if self.beacon_epoch != Some(epoch) {
                info!(
                    "{}/{}: the importing bridge listens (its epoch {epoch}){}",
                    self.link,
                    self.party.name(),
                    if self.beacon_epoch.is_some() {
                        ", restarted"
                    } else {
                        "; reading the party's streams"
                    }
                );
                self.beacon_epoch = Some(epoch);
            }
        }
        Ok(())
    }
}

impl ExportStream {
    /// Encodes every pending raw batch into the compact service; an end marker when the
    /// producer has gone and everything was forwarded.
    fn forward(&mut self, link: &LinkId, party: Party) -> Result<()> {
        let (_, publisher) = &self.compact;
        if self.subscriber.is_none() {
            self.subscriber = Some(batch_subscriber(&self.raw, &PubSubQos::BATCH)?);
        }
        let subscriber = self.subscriber.as_ref().expect("just set");
        // Whether the producer is gone, read before the drain: every batch it published
        // before it went is then in the buffer and forwarded below, before the end marker.
        // (Read after the drain, a last batch published in between was neither forwarded nor
        // counted: the fresh-clone CI once saw 2 of 1 401 go that way.)
        let gone = self.had_publisher && self.raw.dynamic_config().number_of_publishers() == 0;
        while let Some(sample) = subscriber.receive().map_err(iox("receive a batch"))? {
            let header = *sample.user_header();
            // The source's publication on this host's realtime clock, from the batch's age.
            let age_ns = monotonic_ns().saturating_sub(header.publish_time_ns);
            self.read_age.record(age_ns);
            let published_realtime_ns = realtime_ns().saturating_sub(age_ns);
            if self.seq.observe(header.epoch, header.sequence) == Arrival::Stale {
                continue;
            }
            let bytes = match skyclock_compact::encode(sample.payload()) {
                Ok(b) => b,
                Err(e) => {
                    self.encode_errors += 1;
                    warn!(
                        "{}: batch {} not encodable ({e}); not sent",
                        stream_label(link, party, self.channel),
                        header.sequence
                    );
                    continue;
                }
            };
            drop(sample);
            self.counts.add(header.count, bytes.len());
            send_compact(
                publisher,
                header,
                &bytes,
                (self.counts.batches, published_realtime_ns),
                CompactKind::Batch,
            )?;
            self.last = Some(header);
        }
        if gone && !self.ended {
            if let Some(header) = self.last {
                send_compact(
                    publisher,
                    header,
                    &[],
                    (self.counts.batches, realtime_ns()),
                    CompactKind::End,
                )?;
                info!(
                    "{}: producer gone; end marker sent after {} batches",
                    stream_label(link, party, self.channel),
                    self.counts.batches
                );
            }
            self.ended = true;
        }
        Ok(())
    }
}

/// Sends one compact sample; `(sent, published_realtime_ns)` as in [`CompactBatchHeader`].
fn send_compact(
    publisher: &CompactPublisher,
    batch: BatchHeader,
    bytes: &[u8],
    (sent, published_realtime_ns): (u64, u64),
    kind: CompactKind,
) -> Result<()> {
    let sample = publisher
        .loan_slice_uninit(bytes.len())
        .map_err(iox("loan a compact batch slice"))?;
    let mut sample = sample.write_from_slice(bytes);
    *sample.user_header_mut() = CompactBatchHeader {
        batch,
        published_realtime_ns,
        sent,
        kind: kind.code(),
        reserved_0: [0; 7],
    };
    sample.send().map_err(iox("send a compact batch"))?;
    Ok(())
}

/// One imported stream: the compact form in, the host's raw stream out.
struct ImportStream {
    channel: Channel,
    raw_name: String,
    /// The raw stream's service (held open so that its subscribers can count).
    raw: BatchService,
    compact: (CompactService, CompactSubscriber),
    /// The raw stream's publishing side; closed at the end marker, reopened by a new epoch.
    out: Option<BatchStream>,
    seq: StreamSeq,
    /// The sequence number of the first batch this bridge received (a bridge that joins, or
    /// rejoins, late starts past 0; the consumers count that gap).
    first_sequence: Option<u64>,
    /// The epoch and sequence number of the last batch received.
    last: Option<(u64, u64)>,
    /// Batches lost after the last one received, by the end marker.
    lost_at_end: u64,
    counts: Counts,
    ended: bool,
    last_arrival: Option<Instant>,
    decode_errors: u64,
    buffer: Vec<u64>,
}

struct ImportParty {
    link: LinkId,
    party: Party,
    beacon: Publisher<Ipc, BridgeBeaconMsg, ()>,
    beacon_epoch: u64,
    beacons_sent: u64,
    last_beacon: Option<Instant>,
    streams: Vec<ImportStream>,
}

/// The imported parties of a bridge.
pub struct Imports {
    parties: Vec<ImportParty>,
    expect_subscribers: usize,
    deadline: Duration,
    discards: DiscardCounter,
    latency: Latency,
    /// The beacon services, held open.
    _beacon_services: Vec<MessageService<BridgeBeaconMsg>>,
}

impl Imports {
    /// Opens, before the link exists, every service an imported party needs on this host.
    pub fn open(
        node: &Node<Ipc>,
        run: &RunId,
        parties: &[(LinkId, Party)],
        expect_subscribers: usize,
        deadline: Duration,
    ) -> Result<Imports> {
        let discards = DiscardCounter::default();
        let mut out = Vec::new();
        let mut node_services = Vec::new();
        for (link, party) in parties {
            let mut streams = Vec::new();
            for &channel in Channel::ALL {
                let raw_name = names::batch(run, link, *party, channel)?;
                let raw = open_batch_service(node, &raw_name, &PubSubQos::BATCH)?;
                let name = names::compact_batch(run, link, *party, channel)?;
                let service = open_compact_service(node, &name, &PubSubQos::COMPACT)?;
                let subscriber = service
                    .subscriber_builder()
                    .buffer_size(PubSubQos::COMPACT.subscriber_buffer)
                    .create()
                    .map_err(iox("create the compact batch subscriber"))?;
                let compact_ports = (service, subscriber);
                let out = Some(open_batch_stream(
                    node,
                    &raw_name,
                    &PubSubQos::BATCH,
                    deadline,
                    &discards,
                )?);
                streams.push(ImportStream {
                    channel,
                    raw_name,
                    raw,
                    compact: compact_ports,
                    out,
                    seq: StreamSeq::default(),
                    first_sequence: None,
                    last: None,
                    lost_at_end: 0,
                    counts: Counts::default(),
                    ended: false,
                    last_arrival: None,
                    decode_errors: 0,
                    buffer: Vec::new(),
                });
            }
            let service = open_message_service::<BridgeBeaconMsg>(
                node,
                &names::bridge_beacon(run, link, *party)?,
                &PubSubQos::BRIDGE_BEACON,
            )?;
            let beacon =
                message_publisher(&service, &PubSubQos::BRIDGE_BEACON, deadline, &discards)?;
            node_services.push(service);
            out.push(ImportParty {
                link: *link,
                party: *party,
                beacon,
                beacon_epoch: realtime_ns(),
                beacons_sent: 0,
                last_beacon: None,
                streams,
            });
        }
        Ok(Imports {
            parties: out,
            expect_subscribers,
            deadline,
            discards,
            latency: Latency::default(),
            _beacon_services: node_services,
        })
    }

    fn parties(&self) -> impl Iterator<Item = (&LinkId, Party)> {
        self.parties.iter().map(|p| (&p.link, p.party))
    }

    /// `LINK/PARTY` of every imported party.
    pub fn describe(&self) -> String {
        describe(self.parties())
    }

    /// The one-way latency of every imported batch, ns.
    pub fn latency(&self) -> &Latency {
        &self.latency
    }

    /// Sends the beacons that are due, and publishes every compact batch the link delivered
    /// into its raw stream.
    pub fn poll(&mut self, node: &Node<Ipc>, now: Instant) -> Result<()> {
        for p in &mut self.parties {
            let beacon = &p.beacon;
            let listening = p
                .streams
                .iter()
                .all(|s| s.raw.dynamic_config().number_of_subscribers() >= self.expect_subscribers);
            if listening
                && p.last_beacon
                    .is_none_or(|t| now.duration_since(t) >= BEACON_PERIOD)
            {
                if p.beacons_sent == 0 {
                    info!(
                        "{}/{}: the consumers have subscribed; sending the beacon",
                        p.link,
                        p.party.name()
                    );
                }
                beacon
                    .send_copy(BridgeBeaconMsg {
                        epoch: p.beacon_epoch,
                        sequence: p.beacons_sent,
                    })
                    .map_err(iox("send a beacon"))?;
                p.beacons_sent += 1;
                p.last_beacon = Some(now);
            }
            for s in &mut p.streams {
                s.deliver(
                    node,
                    &p.link,
                    p.party,
                    now,
                    self.deadline,
                    &self.discards,
                    &mut self.latency,
                )?;
            }
        }
        Ok(())
    }

    /// Whether every imported stream has ended: its end marker came, or it had data and has
    /// been silent for `grace`.
    pub fn done(&self, now: Instant, grace: Duration) -> bool {
        self.parties.iter().all(|p| {
            p.streams.iter().all(|s| {
                s.ended
                    || s.last_arrival
                        .is_some_and(|t| now.duration_since(t) >= grace)
            })
        })
    }

    /// A progress line.
    pub fn progress(&self) -> String {
        if self.parties.is_empty() {
            return "no imports".into();
        }
        let (mut batches, mut tags, mut lost) = (0, 0, 0);
        for s in self.parties.iter().flat_map(|p| &p.streams) {
            batches += s.counts.batches;
            tags += s.counts.tags;
            lost += s.seq.lost() + s.lost_at_end;
        }
        let p = self.latency.percentiles();
        format!(
            "received {batches} batches, {tags} timestamps, {lost} lost; one-way p50 {:.3} ms, p99 {:.3} ms",
            p.p50_ns as f64 / 1e6,
            p.p99_ns as f64 / 1e6
        )
    }

    /// The report of every imported stream.
    pub fn report(&self) -> Value {
        let mut streams = Vec::new();
        for p in &self.parties {
            for s in &p.streams {
                let mut v = s.counts.json();
                v["stream"] = json!(stream_label(&p.link, p.party, s.channel));
                v["first_sequence"] = json!(s.first_sequence);
                v["lost"] = json!(s.seq.lost() + s.lost_at_end);
                v["lost_at_end"] = json!(s.lost_at_end);
                v["gaps"] = json!(s
                    .seq
                    .gaps()
                    .iter()
                    .map(|g| json!({"epoch": g.epoch, "first": g.first, "last": g.last}))
                    .collect::<Vec<_>>());
                v["epochs"] = json!(s.seq.epochs());
                v["decode_errors"] = json!(s.decode_errors);
                v["ended"] = json!(s.ended);
                streams.push(v);
            }
        }
        json!({
            "streams": streams,
            "discarded_for_slow_subscribers": self.discards.get(),
            "one_way_latency_ns": percentiles_json(&self.latency),
        })
    }
}

impl ImportStream {
    /// Decodes every compact batch the link delivered and publishes it on the raw stream.
    #[allow(clippy::too_many_arguments)]
    fn deliver(
        &mut self,
        node: &Node<Ipc>,
        link: &LinkId,
        party: Party,
        now: Instant,
        deadline: Duration,
        discards: &DiscardCounter,
        latency: &mut Latency,
    ) -> Result<()> {
        let label = || stream_label(link, party, self.channel);
        let (_, subscriber) = &self.compact;
        while let Some(sample) = subscriber
            .receive()
            .map_err(iox("receive a compact batch"))?
        {
            let h = *sample.user_header();
            self.last_arrival = Some(now);
            match CompactKind::from_code(h.kind) {
                Ok(CompactKind::End) => {
                    // The marker carries the header of the last batch sent: every batch after
                    // the last one received, up to it, was lost on the way.
                    self.lost_at_end = match self.last {
                        Some((epoch, seq)) if epoch == h.batch.epoch => {
                            h.batch.sequence.saturating_sub(seq)
                        }
                        _ => 0,
                    };
                    self.ended = true;
                    self.out = None;
                    info!(
                        "{}: end of stream; {} batches received, {} lost",
                        label(),
                        self.counts.batches,
                        self.seq.lost() + self.lost_at_end
                    );
                }
                Ok(CompactKind::Batch) => {
                    self.buffer.clear();
                    let decoded = skyclock_compact::decode(sample.payload(), &mut self.buffer);
                    if let Err(e) = decoded {
                        self.decode_errors += 1;
                        warn!(
                            "{}: batch {} undecodable ({e}); dropped",
                            label(),
                            h.batch.sequence
                        );
                        continue;
                    }
                    if self.buffer.len() as u64 != h.batch.count {
                        self.decode_errors += 1;
                        warn!(
                            "{}: batch {} decodes to {} timestamps, its header says {}; dropped",
                            label(),
                            h.batch.sequence,
                            self.buffer.len(),
                            h.batch.count
                        );
                        continue;
                    }
                    let wire_bytes = sample.payload().len();
                    drop(sample);
                    match self.seq.observe(h.batch.epoch, h.batch.sequence) {
                        Arrival::Stale => continue,
                        Arrival::Gap(g) => warn!(
                            "{}: batches {}..={} lost on the way ({})",
                            label(),
                            g.first,
                            g.last,
                            g.len()
                        ),
                        Arrival::NewEpoch { .. } => {
                            info!("{}: a new epoch ({})", label(), h.batch.epoch);
                        }
                        Arrival::First | Arrival::InOrder => {}
                    }
                    self.first_sequence.get_or_insert(h.batch.sequence);
                    self.last = Some((h.batch.epoch, h.batch.sequence));
                    if self.out.is_none() {
                        self.out = Some(open_batch_stream(
                            node,
                            &self.raw_name,
                            &PubSubQos::BATCH,
                            deadline,
                            discards,
                        )?);
                    }
                    self.ended = false;
                    let out = self.out.as_ref().expect("just opened");
                    skyclock_wire::ports::publish_batch(
                        &out.publisher,
                        &out.notifier,
                        h.batch,
                        &self.buffer,
                    )
                    .with_context(|| format!("publish {} on this host", label()))?;
                    self.counts.add(h.batch.count, wire_bytes);
                    latency.record(realtime_ns().saturating_sub(h.published_realtime_ns));
                }
                Err(_) => {
                    self.decode_errors += 1;
                    warn!("{}: a sample of unknown kind {}; dropped", label(), h.kind);
                }
            }
        }
        Ok(())
    }
}

/// A latency's percentiles as the reports give them, ns.
pub fn percentiles_json(latency: &Latency) -> Value {
    let l = latency.percentiles();
    json!({
        "p50": l.p50_ns, "p90": l.p90_ns, "p99": l.p99_ns, "p999": l.p999_ns,
        "max": l.max_ns, "count": l.count,
    })
}
