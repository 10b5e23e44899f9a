//! Errors of the sky model.

use thiserror::Error;

/// A scenario that cannot be used, with the field that is wrong.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The TOML text does not parse, or has an unknown or mistyped field.
    #[error("scenario does not parse: {message}")]
    Parse {
        /// The parser's message, with line and column.
        message: String,
    },
    /// A number is outside its allowed range.
    #[error("scenario field `{field}` = {value} is out of range (allowed: {allowed})")]
    OutOfRange {
        /// Dotted path of the field, e.g. `constellation.altitude_m`.
        field: String,
        /// The value given.
        value: f64,
        /// The allowed range, in words.
        allowed: String,
    },
    /// A value that is not a number is not of the expected form.
    #[error("scenario field `{field}` = {value:?} is invalid (expected {expected})")]
    Invalid {
        /// Dotted path of the field.
        field: String,
        /// The value given.
        value: String,
        /// What was expected.
        expected: String,
    },
    /// A station name that is not in the catalogue.
    #[error(
        "scenario field `{field}`: no catalogue station {name:?} (known: {known}); \
         give coordinates as {{ name, lat_deg, lon_deg }} instead",
        known = crate::catalogue::names().join(", ")
    )]
    UnknownStation {
        /// Dotted path of the field.
        field: String,
        /// The name given.
        name: String,
    },
}

/// A request to the sky model that does not fit the scenario.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum SkyError {
    /// A satellite written other than `M:K`.
    #[error(
        "satellite {text:?} is not of the form M:K (orbit from 0, satellite from 1), e.g. 0:3"
    )]
    BadSatId {
        /// The text given.
        text: String,
    },
    /// A satellite that the constellation does not have.
    #[error("satellite {id} is not in the constellation (orbits 0 to {max_orbit}, satellites 1 to {max_index})")]
    NoSuchSat {
        /// The satellite asked for.
        id: String,
        /// Largest orbit index.
        max_orbit: usize,
        /// Largest satellite index.
        max_index: usize,
    },
    /// A station that is neither in the catalogue nor `LAT,LON`.
    #[error(
        "station {text:?} is neither a catalogue name ({known}) nor LAT,LON in degrees",
        known = crate::catalogue::names().join(", ")
    )]
    BadStation {
        /// The text given.
        text: String,
    },
    /// A holdover that is negative or not finite.
    #[error("holdover {tau_s} s is invalid: it must be a finite number of seconds >= 0")]
    BadHoldover {
        /// The holdover given, s.
        tau_s: f64,
    },
    /// A shadow grid resolution outside its range.
    #[error("shadow resolution {resolution_deg} deg is out of range (allowed 0.05 to 30)")]
    BadResolution {
        /// The resolution given, degrees.
        resolution_deg: f64,
    },
}
