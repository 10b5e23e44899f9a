//! The sky model of skyclock: constellations, ground stations, links, precision, sync traces,
//! figures of merit and precision shadows, as `docs/model.md` sections 2 to 5 specify.
//!
//! The crate is sans-IO and deterministic: time is always an argument, nothing reads a clock, a
//! file or the network. It must never depend on the photon emulation, the correlator or the wire
//! types.
//!
//! ```
//! use skyclock_sky::{DayAnalysis, Holdover, Mode, Scenario, Station, WindowKind, figures_of_merit};
//!
//! let mut scenario = Scenario::builtin("single-orbit").unwrap();
//! scenario.time.duration_s = 6.0 * 3600.0; // a quarter of a day, to keep the doctest quick
//! let stations = vec![
//!     Station::parse("New York", &scenario).unwrap(),
//!     Station::parse("Montreal", &scenario).unwrap(),
//! ];
//! let day = DayAnalysis::compute(&scenario, stations, &());
//! let tau = Holdover::new(600.0, WindowKind::Centered).unwrap();
//! let trace = &day.pair_traces(tau, Mode::IntraOrbit, &[(0, 1)], &())[0];
//! let fom = figures_of_merit(trace, scenario.time.step_s);
//! assert!(fom.visible);
//! ```
#![deny(missing_docs)]

mod bottleneck;
pub mod catalogue;
pub mod clocks;
pub mod constellation;
pub mod error;
pub mod fom;
pub mod geometry;
pub mod inter_orbit;
pub mod link;
pub mod network;
pub mod orbit;
pub mod scenario;
pub mod shadow;
pub mod trace;
mod union_find;
pub mod window;

pub use constellation::{Constellation, SatId, State, Station};
pub use error::{ScenarioError, SkyError};
pub use fom::{figures_of_merit, Figures};
pub use inter_orbit::InterOrbitReport;
pub use link::{link_state, Link, LinkState};
pub use scenario::{Scenario, SessionSchedule, REALISTIC_N_MIN};
pub use trace::{DayAnalysis, Mode, Progress};
pub use window::{Holdover, WindowKind};
