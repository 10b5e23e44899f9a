//! Conversions between the correlation core's types, the file formats' and the wire's.

use skyclock_correlate::{Channel as CoreChannel, Estimate, Reason, Status};
use skyclock_timetags::native::LinkStateRecord;
use skyclock_wire::{
    Channel, LinkId, LinkStateMsg, Party, SyncEstimateMsg, SyncReason, SyncStatus,
};

/// A live link state as a native file's record (the recorder's direction). Every field is
/// kept bit for bit; the link id is the file's (its header names the link).
pub fn link_state_record(m: &LinkStateMsg) -> LinkStateRecord {
    LinkStateRecord {
        sim_time_ps: m.sim_time_ps,
        range_m: m.range_m,
        range_rate_mps: m.range_rate_mps,
        nonreciprocity_ps: m.nonreciprocity_ps,
        transmission_ab: m.transmission_ab,
        transmission_ba: m.transmission_ba,
        kappa_a_local: m.kappa_a_local,
        kappa_a_remote: m.kappa_a_remote,
        kappa_b_local: m.kappa_b_local,
        kappa_b_remote: m.kappa_b_remote,
        t_bin_ps: m.t_bin_ps,
        visible: m.is_visible(),
    }
}

/// A native file's link-state record as the live message of `link` (the replay's direction).
pub fn link_state_msg(link: LinkId, r: &LinkStateRecord) -> LinkStateMsg {
    LinkStateMsg {
        link_id: link,
        sim_time_ps: r.sim_time_ps,
        range_m: r.range_m,
        range_rate_mps: r.range_rate_mps,
        nonreciprocity_ps: r.nonreciprocity_ps,
        transmission_ab: r.transmission_ab,
        transmission_ba: r.transmission_ba,
        kappa_a_local: r.kappa_a_local,
        kappa_a_remote: r.kappa_a_remote,
        kappa_b_local: r.kappa_b_local,
        kappa_b_remote: r.kappa_b_remote,
        t_bin_ps: r.t_bin_ps,
        visible: u8::from(r.visible),
        reserved_0: [0; 7],
    }
}

/// The correlation core's channel of a party's channel.
pub fn core_channel(party: Party, channel: Channel) -> CoreChannel {
    match (party, channel) {
        (Party::A, Channel::Local) => CoreChannel::ALocal,
        (Party::A, Channel::Remote) => CoreChannel::ARemote,
        (Party::B, Channel::Local) => CoreChannel::BLocal,
        (Party::B, Channel::Remote) => CoreChannel::BRemote,
    }
}

/// The four streams of a link, in the correlation core's channel order.
pub const STREAMS: [(Party, Channel); 4] = [
    (Party::A, Channel::Local),
    (Party::A, Channel::Remote),
    (Party::B, Channel::Local),
    (Party::B, Channel::Remote),
];

/// The index of a stream in [`STREAMS`].
pub fn stream_index(party: Party, channel: Channel) -> usize {
    2 * party.code() as usize + channel.code() as usize
}

/// The wire status of an estimate.
pub fn status(s: Status) -> SyncStatus {
    match s {
        Status::Searching => SyncStatus::Searching,
        Status::Locked => SyncStatus::Locked,
        Status::Lost => SyncStatus::Lost,
        Status::Failed => SyncStatus::Failed,
    }
}

/// The wire reason of an estimate (`None` is [`SyncReason::None`]).
pub fn reason(r: Option<Reason>) -> SyncReason {
    match r {
        None => SyncReason::None,
        Some(Reason::Acquiring) => SyncReason::Acquiring,
        Some(Reason::NoSignificantPeak) => SyncReason::NoSignificantPeak,
        Some(Reason::AmbiguousPeak) => SyncReason::AmbiguousPeak,
        Some(Reason::TooFewEvents) => SyncReason::TooFewEvents,
        Some(Reason::ResolutionOutOfRange) => SyncReason::ResolutionOutOfRange,
        Some(Reason::SignificanceDropped) => SyncReason::SignificanceDropped,
        // A reason added to the core later travels as the nearest documented one.
        Some(_) => SyncReason::NoSignificantPeak,
    }
}

/// The wire message of an estimate; the link quantities are NaN without a solution.
pub fn estimate_msg(link: LinkId, e: &Estimate) -> SyncEstimateMsg {
    let nan = f64::NAN;
    let sol = e.solution.as_ref();
    SyncEstimateMsg {
        link_id: link,
        interval: e.interval,
        reference_time_ps: e.reference_time_ps,
        delta_ps: sol.map_or(nan, |s| s.delta_ps),
        round_trip_ps: sol.map_or(nan, |s| s.round_trip_ps),
        sigma_ps: sol.map_or(nan, |s| s.sigma_ps),
        freq_offset: sol.map_or(nan, |s| s.freq_offset),
        range_rate_mps: sol.map_or(nan, |s| s.range_rate_mps),
        significance: e.significance,
        coincidences: e.coincidences,
        accidentals: e.accidentals,
        nonreciprocity_ps: e.nonreciprocity_ps,
        delay_correction_ps: e.delay_correction_ps,
        round_trip_delay_correction_ps: e.round_trip_delay_correction_ps,
        status: status(e.status).code(),
        reason: reason(e.reason).code(),
        reserved_0: [0; 6],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_state_survives_a_native_record_bit_for_bit() {
        let link = LinkId::new("l7").unwrap();
        let m = LinkStateMsg {
            link_id: link,
            sim_time_ps: 16_075_000_000_000_000,
            range_m: 612_345.678_9,
            range_rate_mps: -1_234.567_890_123,
            nonreciprocity_ps: -3.25e-3,
            transmission_ab: 1.1e-4,
            transmission_ba: 1.3e-4,
            kappa_a_local: 0.61,
            kappa_a_remote: 0.52,
            kappa_b_local: 0.43,
            kappa_b_remote: 0.34,
            t_bin_ps: f64::INFINITY,
            visible: 1,
            reserved_0: [0; 7],
        };
        let back = link_state_msg(link, &link_state_record(&m));
        assert_eq!(format!("{back:?}"), format!("{m:?}"));
        assert_eq!(back.range_rate_mps.to_bits(), m.range_rate_mps.to_bits());
    }

    #[test]
    fn stream_indices_follow_the_core_channel_order() {
        for (i, &(p, c)) in STREAMS.iter().enumerate() {
            assert_eq!(stream_index(p, c), i);
            assert_eq!(core_channel(p, c), CoreChannel::ALL[i]);
        }
    }

    #[test]
    fn an_estimate_without_solution_has_nan_numbers() {
        let e = Estimate {
            interval: 3,
            reference_time_ps: 350,
            status: Status::Failed,
            reason: Some(Reason::TooFewEvents),
            solution: None,
            significance: 1.0,
            coincidences: 0,
            accidentals: 0.0,
            nonreciprocity_ps: 0.0,
            delay_correction_ps: 0.0,
            round_trip_delay_correction_ps: 0.0,
        };
        let m = estimate_msg(LinkId::new("l").unwrap(), &e);
        assert!(m.delta_ps.is_nan() && m.sigma_ps.is_nan());
        assert_eq!(m.status().unwrap(), SyncStatus::Failed);
        assert_eq!(m.reason().unwrap(), SyncReason::TooFewEvents);
    }
}
