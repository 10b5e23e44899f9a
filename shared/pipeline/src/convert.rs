//! Conversions between the correlation core's types and the wire's.

use skyclock_correlate::{Channel as CoreChannel, Estimate, Reason, Status};
use skyclock_wire::{Channel, LinkId, Party, SyncEstimateMsg, SyncReason, SyncStatus};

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
