//! The correlator side of skyclock's live pipeline, sans-IO: what `skyclock-correlator` does
//! between receiving a batch from shared memory and publishing an estimate, so that it can be
//! tested without processes.
//!
//! - [`sequence`]: per-stream loss accounting from the batch headers' epoch and sequence
//!   numbers (gaps with their ranges, restarts).
//! - [`feed`]: one link's [`LinkFeed`](feed::LinkFeed): the four channels' batches and the
//!   predicted link states go into a [`skyclock_correlate::Correlator`] on a grid that depends on
//!   the stream contents only; a producer restart resets the link, which then re-acquires.
//! - [`latency`]: the latency histograms, their percentile summaries and `.hgrm` text.
//! - [`lead`]: flow control between a link's two parties in their own time, so that the faster
//!   source waits instead of the correlator buffering its lead.
//! - [`convert`]: estimates to wire messages.
//! - [`stability`]: ADEV and TDEV of the estimates.
//! - [`fit`]: the weighted offset-and-drift line through the estimates.
//!
//! Like the correlation core, it must never depend on the sky model or the photon emulator:
//! the correlator knows only timestamps and predicted numbers.
//!
//! ```
//! use skyclock_pipeline::sequence::{Arrival, StreamSeq};
//!
//! let mut s = StreamSeq::default();
//! assert_eq!(s.observe(7, 0), Arrival::First);
//! assert_eq!(s.observe(7, 1), Arrival::InOrder);
//! // Batches 2 and 3 never arrived.
//! assert!(matches!(s.observe(7, 4), Arrival::Gap(g) if (g.first, g.last) == (2, 3)));
//! assert_eq!((s.received(), s.lost()), (3, 2));
//! ```
#![deny(missing_docs)]

pub mod convert;
pub mod feed;
pub mod fit;
pub mod latency;
pub mod lead;
pub mod sequence;
pub mod silence;
pub mod stability;
