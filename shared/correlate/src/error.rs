//! Errors of the correlation core: bad input, never a statistical failure (those are
//! [`crate::Reason`]s).

/// One of the four timestamp channels of a link (model.md section 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Channel {
    /// A's local detector: A's own photons, on A's clock.
    ALocal,
    /// A's remote detector: photons from B, on A's clock.
    ARemote,
    /// B's local detector: B's own photons, on B's clock.
    BLocal,
    /// B's remote detector: photons from A, on B's clock.
    BRemote,
}

impl Channel {
    /// All four channels, in index order.
    pub const ALL: [Channel; 4] = [
        Channel::ALocal,
        Channel::ARemote,
        Channel::BLocal,
        Channel::BRemote,
    ];

    pub(crate) fn index(self) -> usize {
        match self {
            Channel::ALocal => 0,
            Channel::ARemote => 1,
            Channel::BLocal => 2,
            Channel::BRemote => 3,
        }
    }
}

impl std::fmt::Display for Channel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = match self {
            Channel::ALocal => "a_local",
            Channel::ARemote => "a_remote",
            Channel::BLocal => "b_local",
            Channel::BRemote => "b_remote",
        };
        f.write_str(name)
    }
}

/// Why the correlation core rejected its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CorrelateError {
    /// A channel's timestamps are not sorted (non-decreasing).
    #[error("{channel}: timestamp {index} ({value_ps} ps) is earlier than the one before it")]
    Unsorted {
        /// The channel.
        channel: Channel,
        /// Index of the offending tag within the slice passed in.
        index: usize,
        /// The offending tag, in ps.
        value_ps: u64,
    },
    /// A batch reaches back before what the channel already declared complete.
    #[error(
        "{channel}: tag {value_ps} ps is before the channel's completed time {complete_ps} ps"
    )]
    BeforeCompleted {
        /// The channel.
        channel: Channel,
        /// The offending tag, in ps.
        value_ps: u64,
        /// The time up to which the channel was already complete, in ps.
        complete_ps: u64,
    },
    /// A batch holds a tag at or after the time it declares the channel complete to.
    #[error("{channel}: tag {value_ps} ps is not before the batch's end {end_ps} ps")]
    AfterBatchEnd {
        /// The channel.
        channel: Channel,
        /// The offending tag, in ps.
        value_ps: u64,
        /// The batch's declared end, in ps.
        end_ps: u64,
    },
    /// A tag does not fit the signed 63-bit range the arithmetic uses (about 106 days).
    #[error("{channel}: tag {value_ps} ps exceeds the supported range of 2^63 - 1 ps")]
    TagOutOfRange {
        /// The channel.
        channel: Channel,
        /// The offending tag, in ps.
        value_ps: u64,
    },
    /// A channel that the operation needs has no timestamps at all.
    #[error("{channel}: no timestamps")]
    EmptyStream {
        /// The channel.
        channel: Channel,
    },
    /// A parameter is outside its allowed range.
    #[error("parameter {name} = {value} is outside its allowed range {allowed}")]
    InvalidParameter {
        /// The parameter's field name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The allowed range, in words.
        allowed: &'static str,
    },
    /// An auxiliary sample is earlier than the one before it, or not finite.
    #[error("auxiliary sample at {time_ps} ps is out of order or not finite")]
    BadAuxSample {
        /// The sample's time on B's clock, in ps.
        time_ps: u64,
    },
}

/// Checks that `tags_ps` are sorted and fit in i64.
pub(crate) fn check_sorted(channel: Channel, tags_ps: &[u64]) -> Result<(), CorrelateError> {
    if let Some(i) = tags_ps.windows(2).position(|w| w[1] < w[0]) {
        return Err(CorrelateError::Unsorted {
            channel,
            index: i + 1,
            value_ps: tags_ps[i + 1],
        });
    }
    if let Some(&last) = tags_ps.last() {
        if last > i64::MAX as u64 {
            return Err(CorrelateError::TagOutOfRange {
                channel,
                value_ps: last,
            });
        }
    }
    Ok(())
}

/// Checks that `value` is finite and in `[lo, hi]`.
pub(crate) fn check_range(
    name: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), CorrelateError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(CorrelateError::InvalidParameter {
            name,
            value,
            allowed,
        })
    }
}
