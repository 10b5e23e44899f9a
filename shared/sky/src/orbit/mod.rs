//! Real orbits for mission planning: satellites from TLE or OMM propagated with SGP4, time in
//! UTC with leap seconds, stations on the WGS84 ellipsoid, the TEME to ITRF rotation, and the
//! passes of a satellite over a station (AOS, TCA, LOS, the highest elevation, the least
//! range, the instant of zero range rate).
//!
//! Sans-IO like the rest of the crate: every reader takes text, every function takes its
//! epoch. The paper's idealized sky (circular polar orbits, a spherical Earth, seconds from an
//! abstract epoch; [`crate::Constellation`]) is untouched and still reproduces the paper's
//! tables; this module is the real one beside it.
//!
//! Sources:
//! - SGP4: the `sgp4` crate, a port of Vallado, Crawford, Hujsak and Kelso, "Revisiting
//!   Spacetrack Report #3", AIAA 2006-6753 (AFSPC compatibility mode and the improved mode);
//! - TEME to ITRF: Vallado, "Fundamentals of Astrodynamics and Applications", 4th ed. (2013),
//!   section 3.7 (`teme2ecef`): GMST (IAU-82), then polar motion;
//! - WGS84: NIMA TR8350.2 (2000), the defining constants and the geodetic to ECEF equations;
//! - UTC, TAI and GPS time, leap seconds: the `hifitime` crate.

mod eop;
mod frames;
mod passes;
mod sgp4_sat;
mod table;
mod time;
mod tle;

pub use eop::{Eop, EopSample};
pub use frames::{
    geodetic_to_ecef_m, look_angles, teme_to_itrf, EcefState, GeodeticStation, LookAngles,
    EARTH_ROTATION_RAD_PER_S, WGS84_A_M, WGS84_F,
};
pub use passes::{find_passes, Pass, PassSearch};
/// An element set (TLE or OMM), as the `sgp4` crate parses it.
pub use sgp4::Elements;
pub use sgp4_sat::{Sgp4Mode, Sgp4Sat};
pub use table::TemeTable;
pub use time::{format_utc, parse_utc, Epoch};
pub use tle::{parse_elements, OrbitError};
