//! Errors of the photon emulation.

use thiserror::Error;

/// What can go wrong when configuring or running an emulated link.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum PhotonError {
    /// A parameter outside its allowed range.
    #[error("link parameter `{field}` = {value} is out of range (allowed: {allowed})")]
    OutOfRange {
        /// Dotted path of the parameter, e.g. `a.local.kappa`.
        field: String,
        /// The value given.
        value: f64,
        /// The allowed range.
        allowed: String,
    },
    /// A batch whose end is not after its start.
    #[error("batch [{start_ps}, {end_ps}) ps is empty or reversed")]
    EmptyBatch {
        /// Start, ps.
        start_ps: u64,
        /// End, ps.
        end_ps: u64,
    },
    /// A scenario that would make a tag negative (a clock reading before the run epoch).
    #[error(
        "party {side}: tags near true time {true_time_s} s would be negative (clock reading \
         {reading_ps} ps); start later or raise the clock offset"
    )]
    NegativeTag {
        /// `a` or `b`.
        side: &'static str,
        /// True time of the offending tags, s.
        true_time_s: f64,
        /// The clock reading there, ps.
        reading_ps: f64,
    },
}
