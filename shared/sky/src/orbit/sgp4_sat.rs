//! One satellite propagated with SGP4 from its element set.

use super::eop::Eop;
use super::frames::{teme_to_itrf, EcefState};
use super::time::{from_naive, julian_years_ut1};
use super::tle::OrbitError;
use super::Epoch;

/// Which SGP4: the AFSPC compatibility mode reproduces the AFSPC's own code (and the
/// element sets, which the AFSPC fits with it); the improved mode fixes its known
/// deficiencies (Vallado et al. 2006, section "Improved mode").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Sgp4Mode {
    /// AFSPC compatibility (the default: TLEs are fitted with it).
    #[default]
    Afspc,
    /// Vallado et al.'s improved mode.
    Improved,
}

/// A satellite from its element set, ready to propagate.
pub struct Sgp4Sat {
    /// The element set's name, else its NORAD number.
    pub name: String,
    /// The NORAD catalogue number.
    pub norad_id: u64,
    /// The element set's epoch, UTC.
    pub epoch: Epoch,
    /// The mode.
    pub mode: Sgp4Mode,
    constants: sgp4::Constants,
}

impl std::fmt::Debug for Sgp4Sat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sgp4Sat")
            .field("name", &self.name)
            .field("norad_id", &self.norad_id)
            .field("epoch", &self.epoch)
            .field("mode", &self.mode)
            .finish()
    }
}

impl Sgp4Sat {
    /// Initializes SGP4 from an element set.
    pub fn new(elements: &sgp4::Elements, mode: Sgp4Mode) -> Result<Sgp4Sat, OrbitError> {
        let name = elements
            .object_name
            .clone()
            .unwrap_or_else(|| format!("NORAD {}", elements.norad_id));
        let constants = match mode {
            Sgp4Mode::Afspc => sgp4::Constants::from_elements_afspc_compatibility_mode(elements),
            Sgp4Mode::Improved => sgp4::Constants::from_elements(elements),
        }
        .map_err(|e| OrbitError::Elements {
            satellite: name.clone(),
            message: e.to_string(),
        })?;
        Ok(Sgp4Sat {
            epoch: from_naive(&elements.datetime),
            norad_id: elements.norad_id,
            name,
            mode,
            constants,
        })
    }

    /// The TEME state (km, km/s) `minutes` after the element set's epoch.
    pub fn teme_at_minutes(&self, minutes: f64) -> Result<([f64; 3], [f64; 3]), OrbitError> {
        let t = sgp4::MinutesSinceEpoch(minutes);
        let p = match self.mode {
            Sgp4Mode::Afspc => self.constants.propagate_afspc_compatibility_mode(t),
            Sgp4Mode::Improved => self.constants.propagate(t),
        }
        .map_err(|e| OrbitError::Propagation {
            satellite: self.name.clone(),
            minutes,
            message: e.to_string(),
        })?;
        Ok((p.position, p.velocity))
    }

    /// The ITRF state at a UTC epoch (SGP4 in TEME, then GMST of UT1 and polar motion from
    /// `eop`).
    pub fn itrf(&self, at: Epoch, eop: &Eop) -> Result<EcefState, OrbitError> {
        let minutes = (at - self.epoch).to_seconds() / 60.0;
        let (r, v) = self.teme_at_minutes(minutes)?;
        let e = eop.at(at);
        let gmst = sgp4::iau_epoch_to_sidereal_time(julian_years_ut1(at, e.ut1_minus_utc_s));
        Ok(teme_to_itrf(r, v, gmst, e))
    }
}
