//! Emulate-then-correlate experiments: the photon emulator makes both parties' timestamps, the
//! correlation core estimates the clock offset from them alone, and the emulator's truth judges
//! the estimate from outside.
//!
//! This crate is where the emulator and the correlator meet, so that neither has to know the
//! other: `skyclock-correlate` never sees the truth or the sky model. It is sans-IO; the
//! `skyclock link` and `skyclock nmin` commands are thin front ends over it.
#![deny(missing_docs)]

pub mod calibrate;
pub mod link;
pub mod nmin;
pub mod track;

pub use link::{run_link, ExperimentError, LinkExperiment, LinkOutcome, LinkReport};
pub use track::{run_track, Ephemeris, TrackExperiment, TrackPoint};
