//! The correlation core of skyclock: turn two parties' photon timestamps into their clock
//! offset `delta`, the round trip, the drift and a significance (model.md sections 1 and 8).
//!
//! A receiver knows only its timestamps and, optionally, a predicted range rate, a predicted
//! non-reciprocity and per-channel delay calibrations, passed in as plain numbers. This crate
//! therefore never depends on the sky model or the photon emulator, does no I/O and never
//! reads a clock.
//!
//! - [`acquire`] finds both peaks with no prior: a folded FFT cross-correlation under a few
//!   drift hypotheses, then coincidence-list refinement down to the tagger's resolution.
//! - [`acquire_pair`] does the same for one direction: the time offset `dt` and frequency
//!   offset `df` of a target stream against a reference stream, such that
//!   `(target - dt) / (1 + df)` lines up with the reference.
//! - [`Correlator`] streams: it acquires, tracks by direct coincidence counting around the
//!   predicted peaks, notices loss of lock and re-acquires, and emits one [`Estimate`] per
//!   interval of a fixed grid on B's clock, deterministically.
//!
//! ```
//! use skyclock_correlate::{acquire, AcquireOutcome, AcquireParams, LinkTags};
//!
//! // A static link: T_AB = 7 us, T_BA = 3 us, so delta = 2 us and the round trip is 10 us.
//! // Pair births at pseudo-random times (an LCG), 4000 over one second.
//! let mut x = 1u64;
//! let mut births: Vec<u64> = (0..4000)
//!     .map(|_| {
//!         x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
//!         (x >> 24) % 999_000_000_000
//!     })
//!     .collect();
//! births.sort_unstable();
//! let a_local = births.clone();
//! let b_remote: Vec<u64> = births.iter().map(|t| t + 7_000_000).collect();
//! let b_local = births.clone();
//! let a_remote: Vec<u64> = births.iter().map(|t| t + 3_000_000).collect();
//! let tags = LinkTags {
//!     a_local_ps: &a_local,
//!     a_remote_ps: &a_remote,
//!     b_local_ps: &b_local,
//!     b_remote_ps: &b_remote,
//! };
//! let params = AcquireParams { offset_range_ps: 1e8, ..AcquireParams::default() };
//! let end = 1_000_000_000_000;
//! match acquire(&tags, 0, end, None, &params).unwrap() {
//!     AcquireOutcome::Locked(lock) => {
//!         let sol = lock.solution(0.0, &Default::default());
//!         assert!((sol.delta_ps - 2e6).abs() < 1.0);
//!         assert!((sol.round_trip_ps - 1e7).abs() < 1.0);
//!     }
//!     AcquireOutcome::Failed { reason, .. } => panic!("no lock: {reason}"),
//! }
//! ```
#![deny(missing_docs)]

mod acquire;
mod coinc;
mod error;
mod estimate;
mod fft;
mod joint;
mod track;

#[cfg(test)]
mod testgen;

pub use acquire::{
    acquire, acquire_pair, AcquireOutcome, AcquireParams, LinkTags, Lock, PairFit, PairOutcome,
    PeakFit,
};
pub use coinc::{Direction, PeakLine};
pub use error::{Channel, CorrelateError};
pub use estimate::{
    ChannelDelays, Estimate, LinkSolution, PeakMeasure, Reason, Status, SPEED_OF_LIGHT_MPS,
};
pub use track::{AuxSample, Backlog, ChannelBacklog, Correlator, CorrelatorParams};
