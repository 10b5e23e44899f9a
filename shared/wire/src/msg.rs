//! The message types of the pipeline, each `#[repr(C)]` + [`ZeroCopySend`] with a stable,
//! versioned `type_name`: both sides of a service must agree on it, or `open` fails with
//! `IncompatibleTypes`. Bump the `.vN` suffix whenever a layout changes.
//!
//! Padding is explicit (`reserved_*` fields, always zero), so that the layout is the same on
//! every target and no uninitialised byte crosses a process boundary. Enums travel as their
//! `u8` code; the typed accessors return an error for an unknown code.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::CodeError;
use crate::ids::{code_enum, Channel, LinkId, NodeName, Party, RunId};

/// The user header of a timestamp batch; the payload is a `[u64]` slice of `count` sorted
/// picosecond timestamps of one channel of one party, on that party's clock.
///
/// Loss accounting: within one `epoch`, `sequence` counts up by one per published batch from 0;
/// a jump is a gap of the batches in between. A producer that restarts picks a new epoch.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("skyclock.BatchHeader.v2")]
#[repr(C)]
pub struct BatchHeader {
    /// The run this batch belongs to.
    pub run_id: RunId,
    /// The link this batch belongs to.
    pub link_id: LinkId,
    /// The producer's stream epoch: a value that differs for every start of a producer
    /// (for example its start time in ns on `CLOCK_REALTIME`).
    pub epoch: u64,
    /// The batch's sequence number within its epoch, from 0.
    pub sequence: u64,
    /// The first (smallest) timestamp of the payload, ps; 0 when `count` is 0.
    pub first_ps: u64,
    /// The last (largest) timestamp of the payload, ps; 0 when `count` is 0.
    pub last_ps: u64,
    /// The batch's end edge, ps on the party's clock: once this batch is delivered, every
    /// timestamp of the channel before `end_ps` has been (a source cuts batches at fixed edges,
    /// so an empty batch still moves the stream on). Above `last_ps` when `count` > 0; 0 when
    /// the producer does not know it, and completeness then follows `last_ps + 1`.
    pub end_ps: u64,
    /// The number of timestamps in the payload (equal to the slice length).
    pub count: u64,
    /// When the batch was sent, ns on the host's `CLOCK_MONOTONIC` (comparable across
    /// processes of one host, not across hosts).
    pub publish_time_ns: u64,
    /// The party, as a [`Party`] code.
    pub party: u8,
    /// The channel, as a [`Channel`] code.
    pub channel: u8,
    /// Explicit padding; always zero.
    pub reserved_0: [u8; 6],
}

impl BatchHeader {
    /// The time up to which (exclusive) this batch completes its stream, ps: `end_ps` when
    /// declared, else `last_ps + 1` for a non-empty batch; `None` for an empty batch that
    /// declares nothing.
    pub fn complete_to_ps(&self) -> Option<u64> {
        match (self.end_ps, self.count) {
            (0, 0) => None,
            (0, _) => Some(self.last_ps.saturating_add(1)),
            (e, 0) => Some(e),
            (e, _) => Some(e.max(self.last_ps.saturating_add(1))),
        }
    }

    /// The party, or an error for an unknown code.
    pub fn party(&self) -> Result<Party, CodeError> {
        Party::from_code(self.party)
    }

    /// The channel, or an error for an unknown code.
    pub fn channel(&self) -> Result<Channel, CodeError> {
        Channel::from_code(self.channel)
    }
}

/// The encoding of an infinite predicted t_bin in [`LinkStateMsg::t_bin_ps`]: no finite
/// timing precision is reachable (for example the link is not visible, or carries no pairs).
pub const T_BIN_INFINITE_PS: f64 = f64::INFINITY;

/// A predicted link state from the geometry service, at one sim time.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("skyclock.LinkStateMsg.v1")]
#[repr(C)]
pub struct LinkStateMsg {
    /// The link.
    pub link_id: LinkId,
    /// The sim time the state holds at, ps since the scenario epoch (true time, not a node's
    /// clock). Subscribers pick and interpolate states by this time, never by arrival.
    pub sim_time_ps: u64,
    /// Range between the two nodes, m.
    pub range_m: f64,
    /// Range rate, m/s; positive when the nodes move apart.
    pub range_rate_mps: f64,
    /// Non-reciprocity of the link, `(T_AB - T_BA)/2` beyond the clock offset, ps.
    pub nonreciprocity_ps: f64,
    /// Channel transmission from A to B, in [0, 1].
    pub transmission_ab: f64,
    /// Channel transmission from B to A, in [0, 1].
    pub transmission_ba: f64,
    /// Detection efficiency of A's local detector, in [0, 1].
    pub kappa_a_local: f64,
    /// Detection efficiency of A's remote detector, in [0, 1].
    pub kappa_a_remote: f64,
    /// Detection efficiency of B's local detector, in [0, 1].
    pub kappa_b_local: f64,
    /// Detection efficiency of B's remote detector, in [0, 1].
    pub kappa_b_remote: f64,
    /// Predicted t_bin (the timing precision reachable in one bin), ps;
    /// [`T_BIN_INFINITE_PS`] (+infinity) when none is reachable. Never NaN.
    pub t_bin_ps: f64,
    /// 1 when the nodes see each other, 0 when not (a `u8`, since `bool` has invalid bit
    /// patterns that shared memory cannot rule out).
    pub visible: u8,
    /// Explicit padding; always zero.
    pub reserved_0: [u8; 7],
}

impl LinkStateMsg {
    /// Whether the nodes see each other (any non-zero `visible`).
    pub fn is_visible(&self) -> bool {
        self.visible != 0
    }

    /// The mean one-way light time `range / c`, ps (c = 299 792 458 m/s, exact by the SI
    /// definition of the metre): what the correlator centres its search on when told to
    /// (`skyclock-correlator --search-around-light-time`).
    pub fn light_time_ps(&self) -> f64 {
        self.range_m / 299_792_458.0 * 1e12
    }

    /// The predicted t_bin in ps, or `None` when it is infinite.
    pub fn t_bin(&self) -> Option<f64> {
        self.t_bin_ps.is_finite().then_some(self.t_bin_ps)
    }

    /// Encodes an optional t_bin (ps): `None` becomes [`T_BIN_INFINITE_PS`].
    pub fn encode_t_bin(t_bin_ps: Option<f64>) -> f64 {
        t_bin_ps.unwrap_or(T_BIN_INFINITE_PS)
    }
}

/// One sync session of a link, as the geometry service plans it: the link runs at photon
/// level over `[start_ps, end_ps)` of sim time. Published on `skyclock/<run>/sessions`
/// ([`crate::names::sessions`]) ahead of the session's first link state, so that a subscriber
/// knows every session before its estimates come. A run without a schedule is one session
/// per link over the whole run.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("skyclock.SessionMsg.v1")]
#[repr(C)]
pub struct SessionMsg {
    /// The link.
    pub link_id: LinkId,
    /// Start of the session, ps of sim time since the scenario epoch.
    pub start_ps: u64,
    /// End of the session, ps of sim time.
    pub end_ps: u64,
    /// The session's number among the link's planned sessions, from 0.
    pub index: u32,
    /// How many sessions the link has in the run (those in which it is visible).
    pub count: u32,
}

/// The user header of a compact batch, the form of a batch stream that `skyclock-bridge`
/// carries between hosts; the payload is a `[u8]` slice holding one `skyclock-compact` batch
/// (magic `SKZ1`) of `batch.count` timestamps, or nothing for an end-of-stream marker.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("skyclock.CompactBatchHeader.v1")]
#[repr(C)]
pub struct CompactBatchHeader {
    /// The raw batch's header, unchanged (its `publish_time_ns` is the source host's).
    pub batch: BatchHeader,
    /// When the source published the raw batch, ns on `CLOCK_REALTIME` of its host: the
    /// exporting bridge's realtime less the batch's age on the host's `CLOCK_MONOTONIC`. The
    /// far host's realtime minus this is the one-way latency from the source's publication,
    /// as good as the two hosts' clocks agree (exactly, for network namespaces of one machine).
    pub published_realtime_ns: u64,
    /// Batches of this stream the exporting bridge has sent so far in this epoch, this one
    /// included; an end-of-stream marker carries the stream's total.
    pub sent: u64,
    /// [`CompactKind`] code.
    pub kind: u8,
    /// Explicit padding; always zero.
    pub reserved_0: [u8; 7],
}

code_enum!(
    /// What a compact batch sample carries ([`CompactBatchHeader::kind`]).
    CompactKind, "compact batch kind" {
        /// `batch` (0): a batch, its timestamps compact-encoded in the payload.
        Batch = 0, "batch";
        /// `end` (1): the stream's producer has finished; empty payload.
        End = 1, "end";
    }
);

/// The beacon an importing `skyclock-bridge` publishes, every 100 ms, for each party whose
/// streams it imports: the exporting bridge on the party's host starts reading the party's
/// streams once one has crossed, so that no batch is sent before the far side listens.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("skyclock.BridgeBeaconMsg.v1")]
#[repr(C)]
pub struct BridgeBeaconMsg {
    /// The importing bridge's start time, ns on `CLOCK_REALTIME` (a new value per start).
    pub epoch: u64,
    /// The beacon's number within the epoch, from 0.
    pub sequence: u64,
}

code_enum!(
    /// The state of the correlator for one interval, as carried in
    /// [`SyncEstimateMsg::status`].
    SyncStatus, "sync status" {
        /// `searching` (0): collecting data for an acquisition; no estimate yet.
        Searching = 0, "searching";
        /// `locked` (1): tracking a lock; the numbers are valid.
        Locked = 1, "locked";
        /// `lost` (2): tracking, but the peak fell below the lock significance.
        Lost = 2, "lost";
        /// `failed` (3): an acquisition over the span ending with this interval failed.
        Failed = 3, "failed";
    }
);

code_enum!(
    /// Why an interval has the status it has, as carried in [`SyncEstimateMsg::reason`].
    SyncReason, "sync reason" {
        /// `none` (0): no reason; the interval is locked.
        None = 0, "none";
        /// `acquiring` (1): part of an acquisition span that is still collecting data.
        Acquiring = 1, "acquiring";
        /// `no_significant_peak` (2): no correlation peak reached the acquisition threshold.
        NoSignificantPeak = 2, "no_significant_peak";
        /// `ambiguous_peak` (3): a second, separate peak came too close to the best one.
        AmbiguousPeak = 3, "ambiguous_peak";
        /// `too_few_events` (4): a channel had too few tags, or the peak too few coincidences.
        TooFewEvents = 4, "too_few_events";
        /// `resolution_out_of_range` (5): the peak could not be refined to a width within the
        /// limit.
        ResolutionOutOfRange = 5, "resolution_out_of_range";
        /// `significance_dropped` (6): while tracking, the peak fell below the lock
        /// significance.
        SignificanceDropped = 6, "significance_dropped";
    }
);

/// One sync estimate of the correlator, on the fixed grid of B's clock.
///
/// The link quantities (`delta_ps` to `range_rate_mps`) are NaN unless `status` is
/// [`SyncStatus::Locked`].
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("skyclock.SyncEstimateMsg.v1")]
#[repr(C)]
pub struct SyncEstimateMsg {
    /// The link.
    pub link_id: LinkId,
    /// Index of the grid interval (0 starts at the grid origin).
    pub interval: u64,
    /// Reference time on B's clock: the interval's centre, ps.
    pub reference_time_ps: u64,
    /// Clock offset `delta = (T_AB - T_BA)/2 - nonreciprocity`, delays removed, ps.
    pub delta_ps: f64,
    /// Round trip `T_AB + T_BA`, delays removed, ps.
    pub round_trip_ps: f64,
    /// Standard error of `delta_ps`, ps.
    pub sigma_ps: f64,
    /// Fractional frequency offset of B's clock against A's (dimensionless).
    pub freq_offset: f64,
    /// Range rate from the peaks' drifts, m/s.
    pub range_rate_mps: f64,
    /// The weaker direction's peak significance (dimensionless; 0 when nothing was measured).
    pub significance: f64,
    /// Coincidences counted in the windows of both directions.
    pub coincidences: u64,
    /// Estimated accidental coincidences among them.
    pub accidentals: f64,
    /// The non-reciprocity that was subtracted from delta, ps.
    pub nonreciprocity_ps: f64,
    /// The delay correction that was subtracted from delta, ps.
    pub delay_correction_ps: f64,
    /// The delay correction that was subtracted from the round trip, ps.
    pub round_trip_delay_correction_ps: f64,
    /// The status, as a [`SyncStatus`] code.
    pub status: u8,
    /// The reason, as a [`SyncReason`] code ([`SyncReason::None`] when locked).
    pub reason: u8,
    /// Explicit padding; always zero.
    pub reserved_0: [u8; 6],
}

impl SyncEstimateMsg {
    /// The status, or an error for an unknown code.
    pub fn status(&self) -> Result<SyncStatus, CodeError> {
        SyncStatus::from_code(self.status)
    }

    /// The reason, or an error for an unknown code.
    pub fn reason(&self) -> Result<SyncReason, CodeError> {
        SyncReason::from_code(self.reason)
    }
}

/// One output of the time scale (`skyclock-timescale`) at one step of its grid: a node's offset
/// from the time scale (`node_b` empty), or the offset between two requested nodes.
/// Published on `skyclock/<run>/timescale` ([`crate::names::timescale`]).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("skyclock.TimescaleMsg.v1")]
#[repr(C)]
pub struct TimescaleMsg {
    /// The step's time, ps on the time scale (sim time to well within its sigmas).
    pub time_ps: u64,
    /// The node; for a pair, the first one (A).
    pub node_a: NodeName,
    /// For a pair, the second node (B); empty (all NUL) for a node's own offset.
    pub node_b: NodeName,
    /// A node: its clock minus the time scale; a pair: B's clock minus A's, `x_B - x_A`, ps.
    /// NaN while the node is not yet tied to the network.
    pub offset_ps: f64,
    /// Standard error of `offset_ps`, ps (from the filter's full covariance).
    pub sigma_ps: f64,
    /// The node's fractional frequency offset from the time scale, ps/s (pairs: B's minus
    /// A's).
    pub freq_ps_per_s: f64,
    /// 1 when `sigma_ps` is below 1 ns (the pair shares sub-nanosecond time), else 0.
    pub sub_ns: u8,
    /// 1 for a pair, 0 for a node.
    pub is_pair: u8,
    /// Explicit padding; always zero.
    pub reserved_0: [u8; 6],
}

/// The emulator's truth for one link at one time, published by B's source on its own service.
/// Only the reporting side subscribes to it; the correlator never opens it.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("skyclock.TruthMsg.v1")]
#[repr(C)]
pub struct TruthMsg {
    /// The link.
    pub link_id: LinkId,
    /// The time on B's clock the truth holds at, ps.
    pub b_time_ps: u64,
    /// The true clock offset delta, ps.
    pub delta_ps: f64,
    /// The true A to B time of flight plus clock offset, `T_AB`, ps.
    pub t_ab_ps: f64,
    /// The true B to A time of flight minus clock offset, `T_BA`, ps.
    pub t_ba_ps: f64,
    /// The true range rate, m/s.
    pub range_rate_mps: f64,
    /// The true non-reciprocity, ps.
    pub nonreciprocity_ps: f64,
}

/// Cuts one span of a channel, `times_ps` (sorted) ending at `end_ps`, into batches of at
/// most `max_len` timestamps, each with its end edge: a batch ends where the next one's first
/// timestamp begins, and the last one at `end_ps`. A cut never splits equal timestamps, so
/// every batch's end lies above its last timestamp (a run of more than `max_len` equal
/// timestamps, which no detector produces, is split anyway and then ends at its last + 1).
/// An empty span is one empty batch.
pub fn split_span(times_ps: &[u64], end_ps: u64, max_len: usize) -> Vec<(&[u64], u64)> {
    let max_len = max_len.max(1);
    let mut out = Vec::with_capacity(times_ps.len() / max_len + 1);
    let mut rest = times_ps;
    while rest.len() > max_len {
        let mut cut = max_len;
        // Back off to the start of the run of values equal to the first one left over.
        let first_next = rest[cut];
        while cut > 0 && rest[cut - 1] == first_next {
            cut -= 1;
        }
        if cut == 0 {
            cut = max_len;
        }
        let (head, tail) = rest.split_at(cut);
        let end = if tail[0] > head[head.len() - 1] {
            tail[0]
        } else {
            head[head.len() - 1] + 1
        };
        out.push((head, end));
        rest = tail;
    }
    out.push((rest, end_ps));
    out
}

/// A request to the geometry service: the predicted state of `link_id` at `sim_time_ps`.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("skyclock.LinkStateQuery.v1")]
#[repr(C)]
pub struct LinkStateQuery {
    /// The link.
    pub link_id: LinkId,
    /// The sim time, ps since the scenario epoch (true time).
    pub sim_time_ps: u64,
}

code_enum!(
    /// The outcome of a [`LinkStateQuery`], as carried in [`LinkStateReply::status`].
    QueryStatus, "query status" {
        /// `ok` (0): the state is in the reply.
        Ok = 0, "ok";
        /// `unknown_link` (1): the service does not serve that link.
        UnknownLink = 1, "unknown_link";
        /// `bad_time` (2): the time is outside what the scenario can evaluate.
        BadTime = 2, "bad_time";
    }
);

/// The geometry service's answer to a [`LinkStateQuery`]: the state, computed as the published
/// ones are (bit for bit the same at the same time), when `status` is ok.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("skyclock.LinkStateReply.v1")]
#[repr(C)]
pub struct LinkStateReply {
    /// The state; all zero unless `status` is ok.
    pub state: LinkStateMsg,
    /// A [`QueryStatus`] code.
    pub status: u8,
    /// Explicit padding; always zero.
    pub reserved_0: [u8; 7],
}

impl LinkStateReply {
    /// The status, or an error for an unknown code.
    pub fn status(&self) -> Result<QueryStatus, CodeError> {
        QueryStatus::from_code(self.status)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;

    #[test]
    fn status_and_reason_codes_and_names_round_trip() {
        for &s in SyncStatus::ALL {
            assert_eq!(SyncStatus::from_code(s.code()).unwrap(), s);
            assert_eq!(SyncStatus::from_name(s.name()).unwrap(), s);
        }
        for &r in SyncReason::ALL {
            assert_eq!(SyncReason::from_code(r.code()).unwrap(), r);
            assert_eq!(r.to_string().parse::<SyncReason>().unwrap(), r);
        }
        assert!(SyncStatus::from_code(4).is_err());
        assert!(SyncReason::from_code(7).is_err());
        assert!(SyncReason::from_name("Acquiring").is_err());
    }

    #[test]
    fn codes_are_the_documented_numbers() {
        let status: Vec<_> = SyncStatus::ALL
            .iter()
            .map(|s| (s.code(), s.name()))
            .collect();
        assert_eq!(
            status,
            [(0, "searching"), (1, "locked"), (2, "lost"), (3, "failed")]
        );
        let reason: Vec<_> = SyncReason::ALL
            .iter()
            .map(|r| (r.code(), r.name()))
            .collect();
        assert_eq!(
            reason,
            [
                (0, "none"),
                (1, "acquiring"),
                (2, "no_significant_peak"),
                (3, "ambiguous_peak"),
                (4, "too_few_events"),
                (5, "resolution_out_of_range"),
                (6, "significance_dropped"),
            ]
        );
    }

    #[test]
    fn layouts_have_no_implicit_padding() {
        // Sum of the field sizes equals the struct size: no hidden, uninitialised bytes.
        assert_eq!(core::mem::size_of::<BatchHeader>(), 32 + 32 + 7 * 8 + 8);
        assert_eq!(core::mem::size_of::<LinkStateMsg>(), 32 + 8 + 10 * 8 + 8);
        assert_eq!(
            core::mem::size_of::<SyncEstimateMsg>(),
            32 + 2 * 8 + 11 * 8 + 8
        );
        assert_eq!(core::mem::size_of::<TruthMsg>(), 32 + 6 * 8);
        assert_eq!(core::mem::size_of::<SessionMsg>(), 32 + 2 * 8 + 2 * 4);
        assert_eq!(
            core::mem::size_of::<CompactBatchHeader>(),
            core::mem::size_of::<BatchHeader>() + 2 * 8 + 8
        );
        assert_eq!(core::mem::size_of::<BridgeBeaconMsg>(), 16);
        assert_eq!(core::mem::size_of::<TimescaleMsg>(), 8 + 2 * 32 + 3 * 8 + 8);
    }

    #[test]
    fn spans_split_between_distinct_times_with_their_ends() {
        let t = [1u64, 2, 3, 3, 3, 4, 9];
        let cuts = split_span(&t, 10, 3);
        let lens: Vec<usize> = cuts.iter().map(|(c, _)| c.len()).collect();
        assert_eq!(lens, vec![2, 3, 2]);
        assert_eq!(cuts.iter().map(|c| c.1).collect::<Vec<_>>(), vec![3, 4, 10]);
        for (c, end) in &cuts {
            assert!(c.iter().all(|x| x < end));
        }
        assert_eq!(split_span(&[], 5, 3), vec![(&[][..], 5)]);
        assert_eq!(split_span(&t, 10, 100), vec![(&t[..], 10)]);
    }

    #[test]
    fn completeness_follows_the_end_edge_or_the_last_tag() {
        let h = |count, last_ps, end_ps| BatchHeader {
            count,
            last_ps,
            end_ps,
            ..BatchHeader::default()
        };
        assert_eq!(h(0, 0, 0).complete_to_ps(), None);
        assert_eq!(h(0, 0, 500).complete_to_ps(), Some(500));
        assert_eq!(h(3, 40, 0).complete_to_ps(), Some(41));
        assert_eq!(h(3, 40, 500).complete_to_ps(), Some(500));
    }

    #[test]
    fn type_names_are_stable() {
        // SAFETY: `type_name` is unsafe only because a wrong name breaks type checks between
        // processes; reading it is harmless.
        let names = unsafe {
            [
                BatchHeader::type_name(),
                LinkStateMsg::type_name(),
                SyncEstimateMsg::type_name(),
                TruthMsg::type_name(),
                TimescaleMsg::type_name(),
                LinkStateQuery::type_name(),
                LinkStateReply::type_name(),
            ]
        };
        assert_eq!(
            names,
            [
                "skyclock.BatchHeader.v2",
                "skyclock.LinkStateMsg.v1",
                "skyclock.SyncEstimateMsg.v1",
                "skyclock.TruthMsg.v1",
                "skyclock.TimescaleMsg.v1",
                "skyclock.LinkStateQuery.v1",
                "skyclock.LinkStateReply.v1",
            ]
        );
    }

    #[test]
    fn t_bin_infinity_is_encoded_explicitly() {
        let mut m = LinkStateMsg {
            t_bin_ps: LinkStateMsg::encode_t_bin(None),
            ..Default::default()
        };
        assert_eq!(m.t_bin(), None);
        assert_eq!(m.t_bin_ps, T_BIN_INFINITE_PS);
        m.t_bin_ps = LinkStateMsg::encode_t_bin(Some(250.0));
        assert_eq!(m.t_bin(), Some(250.0));
    }
}
