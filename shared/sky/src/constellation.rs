//! Satellites and ground stations in the Earth-centred inertial frame (model.md section 2).
//!
//! Frame: ECI, +z along Earth's rotation axis, +x through latitude 0, longitude 0 at t = 0.
//! Positions in m, velocities in m/s, times in s after the scenario epoch.

use std::fmt;

use nalgebra::Vector3;

use crate::catalogue;
use crate::error::SkyError;
use crate::scenario::{Pattern, Scenario, StationSpec};

/// A position and velocity in ECI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Position, ECI, m.
    pub pos_eci_m: Vector3<f64>,
    /// Velocity, ECI, m/s.
    pub vel_eci_mps: Vector3<f64>,
}

/// A satellite's name: orbit index m (from 0) and satellite index k (from 1), written `M:K`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SatId {
    /// Orbit index m, 0-based.
    pub orbit: usize,
    /// Satellite index k within its orbit, 1-based.
    pub index: usize,
}

impl SatId {
    /// Parses `M:K`, e.g. `0:3` for satellite 3 of the first orbit.
    pub fn parse(text: &str) -> Result<SatId, SkyError> {
        let bad = || SkyError::BadSatId {
            text: text.to_string(),
        };
        let (m, k) = text.trim().split_once(':').ok_or_else(bad)?;
        Ok(SatId {
            orbit: m.trim().parse().map_err(|_| bad())?,
            index: k.trim().parse().map_err(|_| bad())?,
        })
    }
}

impl fmt::Display for SatId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.orbit, self.index)
    }
}

/// The constellation of circular orbits: the paper's polar set or a Walker set (model.md
/// section 2).
#[derive(Debug, Clone, PartialEq)]
pub struct Constellation {
    /// Number of orbits N_orb.
    pub orbits: usize,
    /// Satellites per orbit N.
    pub sats_per_orbit: usize,
    /// Orbit radius R_E + h, m.
    pub radius_m: f64,
    /// Angular rate w_s = sqrt(GM / (R_E + h)^3), rad/s.
    pub rate_rad_per_s: f64,
    /// Plane angle th_m of each orbit, rad.
    pub plane_rad: Vec<f64>,
    /// (sin th_m, cos th_m) of each orbit, precomputed for the day loop.
    plane_sin_cos: Vec<(f64, f64)>,
    /// Polar-angle offset between neighbouring orbits, rad.
    pub offset_rad: f64,
    /// Polar angle added to every satellite at t = 0, rad.
    pub phase_rad: f64,
    /// Telescope radius of each satellite, m, indexed by [`Constellation::flat`].
    pub telescope_radius_m: Vec<f64>,
    /// For the Walker patterns, (sin i, cos i) of the planes' inclination: the phase angle is
    /// then the argument of latitude u and the plane angle the right ascension of the node.
    /// `None` for the paper's polar set, whose phase angle is the polar angle.
    pub inclined: Option<(f64, f64)>,
}

impl Constellation {
    /// Builds the constellation of a (validated) scenario.
    pub fn new(s: &Scenario) -> Constellation {
        let c = &s.constellation;
        let radius_m = s.earth.radius_m + c.altitude_m;
        let full = match c.pattern {
            Pattern::WalkerDelta => std::f64::consts::TAU,
            Pattern::Polar | Pattern::WalkerStar => std::f64::consts::PI,
        };
        let spacing = c
            .plane_spacing_deg
            .map(f64::to_radians)
            .unwrap_or(full / c.orbits as f64);
        let (offset_rad, inclined) = match c.pattern {
            Pattern::Polar => (c.polar_offset_deg.to_radians(), None),
            // Walker's phasing: each plane f 2 pi / t ahead of the one before.
            Pattern::WalkerDelta | Pattern::WalkerStar => (
                c.walker_phasing as f64 * std::f64::consts::TAU
                    / (c.orbits * c.sats_per_orbit) as f64,
                Some(c.inclination_deg.to_radians().sin_cos()),
            ),
        };
        let mut telescope_radius_m = vec![c.sat_telescope_radius_m; c.orbits * c.sats_per_orbit];
        for o in &c.telescope_overrides {
            if let Ok(id) = SatId::parse(&o.sat) {
                if id.orbit < c.orbits && (1..=c.sats_per_orbit).contains(&id.index) {
                    telescope_radius_m[id.orbit * c.sats_per_orbit + id.index - 1] = o.radius_m;
                }
            }
        }
        Constellation {
            orbits: c.orbits,
            sats_per_orbit: c.sats_per_orbit,
            radius_m,
            // Kepler's third law for a circular orbit.
            rate_rad_per_s: (s.earth.gm_m3_per_s2 / radius_m.powi(3)).sqrt(),
            plane_rad: (0..c.orbits).map(|m| m as f64 * spacing).collect(),
            plane_sin_cos: (0..c.orbits)
                .map(|m| (m as f64 * spacing).sin_cos())
                .collect(),
            offset_rad,
            phase_rad: c.initial_phase_deg.to_radians(),
            telescope_radius_m,
            inclined,
        }
    }

    /// Number of satellites.
    pub fn len(&self) -> usize {
        self.orbits * self.sats_per_orbit
    }

    /// Whether the constellation is empty (never, for a validated scenario).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Orbital period 2 pi / w_s, s.
    pub fn period_s(&self) -> f64 {
        2.0 * std::f64::consts::PI / self.rate_rad_per_s
    }

    /// Flat index (orbit-major) of a satellite.
    pub fn flat(&self, id: SatId) -> usize {
        id.orbit * self.sats_per_orbit + id.index - 1
    }

    /// The satellite at a flat index.
    pub fn id(&self, flat: usize) -> SatId {
        SatId {
            orbit: flat / self.sats_per_orbit,
            index: flat % self.sats_per_orbit + 1,
        }
    }

    /// Checks that a satellite exists.
    pub fn check(&self, id: SatId) -> Result<SatId, SkyError> {
        if id.orbit < self.orbits && (1..=self.sats_per_orbit).contains(&id.index) {
            Ok(id)
        } else {
            Err(SkyError::NoSuchSat {
                id: id.to_string(),
                max_orbit: self.orbits - 1,
                max_index: self.sats_per_orbit,
            })
        }
    }

    /// Polar angle at t = 0, `phi0 = 2 pi k / N + m * offset + phase`, rad.
    pub fn phase0_rad(&self, id: SatId) -> f64 {
        2.0 * std::f64::consts::PI * id.index as f64 / self.sats_per_orbit as f64
            + id.orbit as f64 * self.offset_rad
            + self.phase_rad
    }

    /// ECI state at time `t_s` (model.md section 2:
    /// `r = (R_E + h)(sin phi cos th_m, sin phi sin th_m, cos phi)`, `phi = phi0 + w_s t`; for
    /// the Walker patterns `phi` is the argument of latitude u and
    /// `r = (R_E + h)(cos th cos u - sin th cos i sin u, sin th cos u + cos th cos i sin u,
    /// sin i sin u)`, Vallado 2013 eq. 2-102 for a circular orbit).
    pub fn state(&self, id: SatId, t_s: f64) -> State {
        let phi = self.phase0_rad(id) + self.rate_rad_per_s * t_s;
        self.state_at_angle(id.orbit, phi.sin(), phi.cos())
    }

    /// ECI state for a phase angle given by its sine and cosine (the fast path of the day
    /// analysis, which rotates the angle incrementally): the polar angle of the paper's set,
    /// the argument of latitude of a Walker set.
    #[inline]
    pub fn state_at_angle(&self, orbit: usize, sin_phi: f64, cos_phi: f64) -> State {
        let (st, ct) = self.plane_sin_cos[orbit];
        let r = self.radius_m;
        let v = r * self.rate_rad_per_s;
        if let Some((si, ci)) = self.inclined {
            let (su, cu) = (sin_phi, cos_phi);
            return State {
                pos_eci_m: Vector3::new(
                    r * (ct * cu - st * ci * su),
                    r * (st * cu + ct * ci * su),
                    r * si * su,
                ),
                vel_eci_mps: Vector3::new(
                    v * (-ct * su - st * ci * cu),
                    v * (-st * su + ct * ci * cu),
                    v * si * cu,
                ),
            };
        }
        State {
            pos_eci_m: Vector3::new(r * sin_phi * ct, r * sin_phi * st, r * cos_phi),
            vel_eci_mps: Vector3::new(v * cos_phi * ct, v * cos_phi * st, -v * sin_phi),
        }
    }

    /// Telescope radius of a satellite, m.
    pub fn telescope_m(&self, id: SatId) -> f64 {
        self.telescope_radius_m[self.flat(id)]
    }
}

/// A ground station on the rotating sphere.
#[derive(Debug, Clone, PartialEq)]
pub struct Station {
    /// Display name (the catalogue's spelling for catalogue cities).
    pub name: String,
    /// Geocentric latitude, rad.
    pub lat_rad: f64,
    /// Longitude, rad east.
    pub lon_rad: f64,
    /// Earth radius, m.
    pub radius_m: f64,
    /// Earth rotation rate Omega, rad/s.
    pub omega_rad_per_s: f64,
    /// (sin lat, cos lat), precomputed for the day loop.
    lat_sin_cos: (f64, f64),
}

impl Station {
    /// A station at geocentric latitude and longitude (degrees) on the scenario's Earth.
    pub fn new(name: &str, lat_deg: f64, lon_deg: f64, s: &Scenario) -> Station {
        Station {
            name: name.to_string(),
            lat_rad: lat_deg.to_radians(),
            lon_rad: lon_deg.to_radians(),
            lat_sin_cos: lat_deg.to_radians().sin_cos(),
            radius_m: s.earth.radius_m,
            omega_rad_per_s: s.earth.rotation_rate_rad_per_s(),
        }
    }

    /// The station named by a catalogue name or by `LAT,LON` in degrees.
    pub fn parse(text: &str, s: &Scenario) -> Result<Station, SkyError> {
        if let Some(c) = catalogue::lookup(text) {
            return Ok(Station::new(c.name, c.lat_deg, c.lon_deg, s));
        }
        let bad = || SkyError::BadStation {
            text: text.to_string(),
        };
        let (a, b) = text.split_once(',').ok_or_else(bad)?;
        let lat: f64 = a.trim().parse().map_err(|_| bad())?;
        let lon: f64 = b.trim().parse().map_err(|_| bad())?;
        if !(-90.0..=90.0).contains(&lat) || !(-180.0..=360.0).contains(&lon) {
            return Err(bad());
        }
        Ok(Station::new(&format!("{lat},{lon}"), lat, lon, s))
    }

    /// The stations of a (validated) scenario.
    pub fn from_scenario(s: &Scenario) -> Vec<Station> {
        s.stations
            .iter()
            .filter_map(|spec| match spec {
                StationSpec::Named(n) => {
                    catalogue::lookup(n).map(|c| Station::new(c.name, c.lat_deg, c.lon_deg, s))
                }
                StationSpec::Custom {
                    name,
                    lat_deg,
                    lon_deg,
                } => Some(Station::new(name, *lat_deg, *lon_deg, s)),
            })
            .collect()
    }

    /// ECI state at time `t_s` (model.md section 2:
    /// `r = R_E (cos lat cos(lon + Omega t), cos lat sin(lon + Omega t), sin lat)`,
    /// `v = Omega z x r`).
    pub fn state(&self, t_s: f64) -> State {
        let a = self.lon_rad + self.omega_rad_per_s * t_s;
        self.state_at_angle(a.sin(), a.cos())
    }

    /// ECI state for a rotation angle `lon + Omega t` given by its sine and cosine.
    #[inline]
    pub fn state_at_angle(&self, sin_a: f64, cos_a: f64) -> State {
        let (sl, cl) = self.lat_sin_cos;
        let r = self.radius_m;
        let w = self.omega_rad_per_s;
        State {
            pos_eci_m: Vector3::new(r * cl * cos_a, r * cl * sin_a, r * sl),
            vel_eci_mps: Vector3::new(-w * r * cl * sin_a, w * r * cl * cos_a, 0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walker(pattern: Pattern, planes: usize, per_plane: usize, inc: f64, f: usize) -> Scenario {
        let mut s = Scenario::builtin("single-orbit").unwrap();
        s.constellation.pattern = pattern;
        s.constellation.orbits = planes;
        s.constellation.sats_per_orbit = per_plane;
        s.constellation.inclination_deg = inc;
        s.constellation.walker_phasing = f;
        s.validate().unwrap();
        s
    }

    /// Walker delta 53: 24/3/1 (Walker 1984): nodes 120 degrees apart; each plane's satellite
    /// k one f 360 / t = 15 degrees of argument of latitude ahead of the plane before's;
    /// circular (|r| = R, |v| = R w, r.v = 0); prograde (h_z = R^2 w cos i > 0); and no
    /// satellite above latitude 53 over an orbit, each reaching it.
    #[test]
    fn a_walker_delta_has_its_nodes_phases_and_inclination() {
        let s = walker(Pattern::WalkerDelta, 3, 8, 53.0, 1);
        let c = Constellation::new(&s);
        assert!((c.plane_rad[1] - 120f64.to_radians()).abs() < 1e-12);
        let r = c.radius_m;
        let w = c.rate_rad_per_s;
        for k in 0..c.len() {
            let id = c.id(k);
            let st = c.state(id, 1234.5);
            assert!((st.pos_eci_m.norm() - r).abs() < 1e-6);
            assert!((st.vel_eci_mps.norm() - r * w).abs() < 1e-9);
            assert!(st.pos_eci_m.dot(&st.vel_eci_mps).abs() < 1e-3);
            let h = st.pos_eci_m.cross(&st.vel_eci_mps);
            assert!((h.z - r * r * w * 53f64.to_radians().cos()).abs() < 1e-3 * r * r * w);
            let max_lat = (0..600)
                .map(|i| {
                    let p = c.state(id, i as f64 * c.period_s() / 600.0).pos_eci_m;
                    (p.z / p.norm()).asin().to_degrees()
                })
                .fold(f64::MIN, f64::max);
            assert!(max_lat <= 53.0 + 1e-9 && max_lat > 52.99, "{id}: {max_lat}");
        }
        // Satellite 1 of plane 1 is 15 degrees of u ahead of satellite 1 of plane 0.
        let du =
            c.phase0_rad(SatId { orbit: 1, index: 1 }) - c.phase0_rad(SatId { orbit: 0, index: 1 });
        assert!((du - 15f64.to_radians()).abs() < 1e-12);
        // At u = 0 a satellite is at its ascending node, on the equator at the node's right
        // ascension.
        let star = Constellation::new(&walker(Pattern::WalkerStar, 4, 6, 87.9, 0));
        assert!((star.plane_rad[1] - 45f64.to_radians()).abs() < 1e-12);
        let node = star.state_at_angle(1, 0.0, 1.0).pos_eci_m;
        assert!(node.z.abs() < 1e-6 && (node.y.atan2(node.x) - 45f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn walker_fields_are_checked() {
        let mut s = Scenario::builtin("single-orbit").unwrap();
        s.constellation.inclination_deg = 53.0;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("constellation.inclination_deg"), "{e}");
        s.constellation.pattern = Pattern::WalkerDelta;
        s.constellation.walker_phasing = 1;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("constellation.walker_phasing"), "{e}");
    }

    #[test]
    fn period_at_500_km_is_94_47_min() {
        let c = Constellation::new(&Scenario::builtin("single-orbit").unwrap());
        let period_min = c.period_s() / 60.0;
        // Kepler: 2 pi sqrt((6871 km)^3 / GM) with Khatri's GM = 3.9857e14 m^3/s^2.
        let expected = 2.0 * std::f64::consts::PI * (6_871_000f64.powi(3) / 3.98571e14).sqrt();
        assert!((c.period_s() - expected).abs() < 1.0, "{}", c.period_s());
        assert!((period_min - 94.47).abs() < 0.01, "{period_min}");
    }

    #[test]
    fn sat_ids_parse_and_print() {
        let id = SatId::parse("0:3").unwrap();
        assert_eq!(id, SatId { orbit: 0, index: 3 });
        assert_eq!(id.to_string(), "0:3");
        assert!(SatId::parse("3").is_err());
        assert!(SatId::parse("a:b").is_err());
    }

    #[test]
    fn velocity_is_derivative_of_position() {
        let s = Scenario::builtin("master-clock").unwrap();
        let c = Constellation::new(&s);
        let id = SatId { orbit: 3, index: 7 };
        let dt = 1e-3;
        let a = c.state(id, 100.0);
        let b = c.state(id, 100.0 + dt);
        let fd = (b.pos_eci_m - a.pos_eci_m) / dt;
        assert!(
            (fd - a.vel_eci_mps).norm() < 0.1,
            "{fd} vs {}",
            a.vel_eci_mps
        );
        let st = Station::parse("Sydney", &s).unwrap();
        let a = st.state(100.0);
        let b = st.state(100.0 + dt);
        let fd = (b.pos_eci_m - a.pos_eci_m) / dt;
        assert!((fd - a.vel_eci_mps).norm() < 1e-3);
    }

    #[test]
    fn station_parses_lat_lon() {
        let s = Scenario::default();
        let st = Station::parse("10.5, -20", &s).unwrap();
        assert!((st.lat_rad.to_degrees() - 10.5).abs() < 1e-12);
        assert!(Station::parse("100,0", &s).is_err());
        assert!(Station::parse("Atlantis", &s).is_err());
    }
}
