//! Sim time on the wire: true time in whole ps since the scenario epoch, as `u64`
//! ([`LinkStateMsg::sim_time_ps`](crate::LinkStateMsg::sim_time_ps),
//! [`LinkStateQuery::sim_time_ps`](crate::LinkStateQuery::sim_time_ps)).
//!
//! One conversion, shared by every process that puts a time on the wire, so that no process
//! stamps a negative time as 0 (a saturating `as u64` cast would) and every process refuses the
//! same times.
//!
//! ```
//! use skyclock_wire::simtime::{sim_time_ps, MAX_SIM_TIME_S};
//! assert_eq!(sim_time_ps(16_075.5).unwrap(), 16_075_500_000_000_000);
//! assert!(sim_time_ps(-1.0).is_err());
//! assert!(sim_time_ps(MAX_SIM_TIME_S * 1.01).is_err());
//! ```

/// The latest sim time the wire carries, s (208 days). `u64` ps end at 1.84e7 s; this bound
/// stays below that with a margin, so that a time rounded to whole ps never wraps.
pub const MAX_SIM_TIME_S: f64 = 1.8e7;

/// A sim time that the wire cannot carry.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimTimeError {
    /// The time is before the scenario epoch.
    #[error("sim time {t_s} s is before the scenario epoch (0 s)")]
    BeforeEpoch {
        /// The time, s.
        t_s: f64,
    },
    /// The time is past [`MAX_SIM_TIME_S`], or not a number.
    #[error("sim time {t_s} s is outside 0 to {max_s} s", max_s = MAX_SIM_TIME_S)]
    OutOfRange {
        /// The time, s.
        t_s: f64,
    },
}

/// `t_s` (s since the epoch) as whole ps, rounded to the nearest.
pub fn sim_time_ps(t_s: f64) -> Result<u64, SimTimeError> {
    if t_s < 0.0 {
        return Err(SimTimeError::BeforeEpoch { t_s });
    }
    if t_s.is_nan() || t_s > MAX_SIM_TIME_S {
        return Err(SimTimeError::OutOfRange { t_s });
    }
    Ok((t_s * 1e12).round() as u64)
}

/// Whether a time read from the wire, ps, is one that [`sim_time_ps`] could have written.
pub fn sim_time_in_range(t_ps: u64) -> bool {
    t_ps as f64 * 1e-12 <= MAX_SIM_TIME_S
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_times_are_refused_not_stamped_zero() {
        assert_eq!(
            sim_time_ps(-0.5),
            Err(SimTimeError::BeforeEpoch { t_s: -0.5 })
        );
        assert_eq!(sim_time_ps(0.0), Ok(0));
        assert_eq!(sim_time_ps(1e-12), Ok(1));
    }

    #[test]
    fn the_range_ends_below_u64_picoseconds() {
        assert!(MAX_SIM_TIME_S * 1e12 < u64::MAX as f64);
        assert!(sim_time_ps(MAX_SIM_TIME_S).is_ok());
        assert!(sim_time_ps(f64::NAN).is_err());
        assert!(sim_time_ps(f64::INFINITY).is_err());
        assert!(sim_time_in_range(sim_time_ps(MAX_SIM_TIME_S).unwrap()));
        assert!(!sim_time_in_range(u64::MAX));
    }
}
