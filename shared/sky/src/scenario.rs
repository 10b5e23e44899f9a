//! Scenarios: every parameter of the sky model, named, documented, defaulted and range-checked.
//!
//! A scenario is a TOML document. Every field has a default (the paper profile of
//! `docs/model.md`), so an empty file is the paper's single-orbit set-up with the
//! 13 catalogue cities. Unknown fields are rejected, so that a typo never silently falls back to a
//! default, and every value is checked against its allowed range by [`Scenario::validate`].

use serde::{Deserialize, Serialize};

use crate::catalogue;
use crate::clocks::Clocks;
use crate::error::ScenarioError;

/// Speed of light in vacuum, m/s (exact, SI).
pub const SPEED_OF_LIGHT_MPS: f64 = 299_792_458.0;

/// A complete scenario: Earth, constellation, stations, link budget and time grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Short name, shown in reports.
    pub name: String,
    /// One-line description, shown in reports.
    pub description: String,
    /// The Earth model (model.md section 2).
    pub earth: Earth,
    /// The satellite constellation (model.md section 2).
    pub constellation: ConstellationParams,
    /// Ground stations: catalogue names or explicit coordinates. Default: all 13 catalogue cities.
    pub stations: Vec<StationSpec>,
    /// Link budget and precision parameters (model.md sections 1 and 3).
    pub link: LinkParams,
    /// The time grid of traces and figures of merit (model.md section 4).
    pub time: TimeGrid,
    /// Every node's clock (model.md section 8): `ground` and `satellite` defaults and per-node
    /// overrides. Default: ideal clocks.
    pub clocks: Clocks,
    /// The live pipeline's sync-session schedule (`[sessions]`): each link runs a session of
    /// `session_s` every `period_s` while it is visible. Default: none declared, so that a
    /// source runs one continuous session unless given `--session-s`, and `skyclock-ctl
    /// link-plan` uses [`SessionSchedule::default`]. Command-line flags override it.
    pub sessions: Option<SessionSchedule>,
}

/// A sync-session schedule (docs/model.md, "Sync sessions").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionSchedule {
    /// Length of every session, s. Default 2 (the master clock's plan, docs/timescale.md
    /// section 10). Allowed 0.01 to 86 400.
    pub session_s: f64,
    /// The slot: one session per link every `period_s`, s. Default 600 (the paper's holdover
    /// time tau = 10 min). Allowed session_s to 86 400.
    pub period_s: f64,
}

impl Default for SessionSchedule {
    fn default() -> Self {
        SessionSchedule {
            session_s: 2.0,
            period_s: 600.0,
        }
    }
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            name: "custom".into(),
            description: String::new(),
            earth: Earth::default(),
            constellation: ConstellationParams::default(),
            stations: catalogue::CITIES
                .iter()
                .map(|c| StationSpec::Named(c.name.to_string()))
                .collect(),
            link: LinkParams::default(),
            time: TimeGrid::default(),
            clocks: Clocks::default(),
            sessions: None,
        }
    }
}

/// Earth: a rotating sphere (model.md section 2, Khatri et al. 2021 values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Earth {
    /// Mean radius R_E, m. Default 6 371 000 m. Allowed 1e6 to 1e8.
    pub radius_m: f64,
    /// Gravitational parameter GM, m^3/s^2. Default 6.67408e-11 * 5.972e24. Allowed 1e10 to 1e18.
    pub gm_m3_per_s2: f64,
    /// Rotation about +z: `paper` (one turn per 86 400 s), `sidereal` (86 164.0905 s), or `none`.
    pub rotation: Rotation,
}

impl Default for Earth {
    fn default() -> Self {
        Earth {
            radius_m: 6_371_000.0,
            gm_m3_per_s2: 6.67408e-11 * 5.972e24,
            rotation: Rotation::Paper,
        }
    }
}

/// Earth's rotation rate choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rotation {
    /// One turn per solar day, 2 pi / 86 400 s, as the paper uses.
    Paper,
    /// One turn per sidereal day, 2 pi / 86 164.0905 s.
    Sidereal,
    /// A non-rotating Earth (for tests and lab geometry).
    None,
}

impl Earth {
    /// Rotation rate Omega about +z, rad/s (model.md section 2).
    pub fn rotation_rate_rad_per_s(&self) -> f64 {
        match self.rotation {
            Rotation::Paper => 2.0 * std::f64::consts::PI / 86_400.0,
            Rotation::Sidereal => 2.0 * std::f64::consts::PI / 86_164.090_5,
            Rotation::None => 0.0,
        }
    }
}

/// How the orbital planes are laid out (model.md section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Pattern {
    /// The paper's polar orbits: planes `pi / N_orb` apart, satellites placed by polar angle
    /// (with `polar_offset_deg` between neighbouring planes).
    #[default]
    Polar,
    /// Walker delta `i: t/p/f` (Walker 1984): `p = orbits` planes over 360 degrees of right
    /// ascension, `t = orbits * sats_per_orbit` satellites, each plane's satellites `f 360 / t`
    /// degrees of argument of latitude ahead of the plane before.
    WalkerDelta,
    /// Walker star: the same over 180 degrees of right ascension.
    WalkerStar,
}

/// The constellation of circular orbits: the paper's polar set, or a Walker delta or star
/// (model.md section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConstellationParams {
    /// The layout of the planes. Default `polar` (the paper's); `walker-delta` or
    /// `walker-star` with `inclination_deg` and `walker_phasing`.
    pub pattern: Pattern,
    /// Inclination of every plane, degrees, for the Walker patterns. Default 90. Allowed
    /// 0 to 180 (above 90: retrograde). The polar pattern is 90 by definition.
    pub inclination_deg: f64,
    /// Walker's phasing factor f, for the Walker patterns: 0 to `orbits - 1`. Default 0.
    pub walker_phasing: usize,
    /// Number of orbital planes N_orb. Default 1. Allowed 1 to 64.
    pub orbits: usize,
    /// Satellites per orbit N. Default 10. Allowed 1 to 1000.
    pub sats_per_orbit: usize,
    /// Altitude h above the sphere, m. Default 500 km. Allowed 100 km to 100 000 km.
    pub altitude_m: f64,
    /// Angle between neighbouring orbital planes, degrees. Default (absent): 180 / N_orb, so that
    /// th_m = m pi / N_orb (polar and walker-star), or 360 / N_orb (walker-delta). Allowed 0
    /// to 180.
    pub plane_spacing_deg: Option<f64>,
    /// Polar-angle offset between neighbouring orbits, degrees. Default 0.25. Allowed -180 to 180.
    pub polar_offset_deg: f64,
    /// Polar angle added to every satellite at t = 0, degrees. Default 0. Allowed -360 to 360.
    pub initial_phase_deg: f64,
    /// Telescope radius of every satellite, m (its beam waist w0 when it transmits). Default 0.10.
    /// Allowed 0.001 to 10.
    pub sat_telescope_radius_m: f64,
    /// Satellites whose telescope differs from `sat_telescope_radius_m`.
    pub telescope_overrides: Vec<TelescopeOverride>,
    /// Whether the counter-rotating seam pair of orbits (N_orb - 1, 0) has inter-orbit links in
    /// `computed` mode. Default false, as in the paper.
    pub seam_links: bool,
}

impl Default for ConstellationParams {
    fn default() -> Self {
        ConstellationParams {
            pattern: Pattern::Polar,
            inclination_deg: 90.0,
            walker_phasing: 0,
            orbits: 1,
            sats_per_orbit: 10,
            altitude_m: 500_000.0,
            plane_spacing_deg: None,
            polar_offset_deg: 0.25,
            initial_phase_deg: 0.0,
            sat_telescope_radius_m: 0.10,
            telescope_overrides: Vec::new(),
            seam_links: false,
        }
    }
}

/// A satellite with a telescope of its own size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelescopeOverride {
    /// The satellite, written `M:K` (orbit index m from 0, satellite index k from 1).
    pub sat: String,
    /// Its telescope radius, m. Allowed 0.001 to 10.
    pub radius_m: f64,
}

/// A ground station: a catalogue name, or explicit coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StationSpec {
    /// A catalogue city, matched case- and punctuation-insensitively.
    Named(String),
    /// Explicit geocentric coordinates.
    Custom {
        /// Display name.
        name: String,
        /// Geocentric latitude, degrees. Allowed -90 to 90.
        lat_deg: f64,
        /// Longitude, degrees east. Allowed -180 to 360.
        lon_deg: f64,
    },
}

/// The link budget and precision model (model.md sections 1 and 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkParams {
    /// Photon wavelength lambda, m. Default 810 nm. Allowed 100 nm to 20 um.
    pub wavelength_m: f64,
    /// Ground telescope radius, m (beam waist on the uplink, receiver on the downlink).
    /// Default 0.60. Allowed 0.001 to 10.
    pub ground_telescope_radius_m: f64,
    /// Detector efficiency kappa of satellite detectors. Default 0.5. Allowed (0, 1].
    pub kappa_sat: f64,
    /// Detector efficiency kappa of ground detectors. Default 0.5. Allowed (0, 1].
    pub kappa_ground: f64,
    /// SPDC pair rate R of every source, pairs/s. Default 1e7. Allowed 1 to 1e12.
    pub source_rate_hz: f64,
    /// Coincidences needed for a peak, N_min of (paper2). Default 10. Allowed 1 to 1e9.
    pub n_min: f64,
    /// The atmosphere on ground links. Default none (the paper profile).
    pub atmosphere: Atmosphere,
    /// Minimum elevation of a ground link, degrees. Default 0 (the paper). Allowed 0 to 89.
    pub min_elevation_deg: f64,
    /// Lowest altitude, m, that a satellite-to-satellite ray may pass at. Default 10 km.
    /// Allowed 0 to 1000 km.
    pub sat_link_clearance_m: f64,
    /// Optional precision floor from detector jitter (model.md section 1, "Floor").
    pub floor: Option<JitterFloor>,
    /// Light-time model that the photon emulator uses: `reciprocal` (L/c both ways, the paper)
    /// or `exact` (the light-time equation from the trajectories).
    pub light_time: LightTime,
    /// Whether the correlator subtracts the predicted non-reciprocity (model.md section 1).
    pub nonreciprocity_correction: bool,
}

impl Default for LinkParams {
    fn default() -> Self {
        LinkParams {
            wavelength_m: 810e-9,
            ground_telescope_radius_m: 0.60,
            kappa_sat: 0.5,
            kappa_ground: 0.5,
            source_rate_hz: 1e7,
            n_min: 10.0,
            atmosphere: Atmosphere::None,
            min_elevation_deg: 0.0,
            sat_link_clearance_m: 10_000.0,
            floor: None,
            light_time: LightTime::Reciprocal,
            nonreciprocity_correction: false,
        }
    }
}

/// Atmospheric transmission of ground links (model.md section 3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Atmosphere {
    /// No atmosphere (the paper profile).
    None,
    /// Khatri et al. 2021: `eta_atm = eta_zenith ^ sec(zenith)`.
    Khatri {
        /// Transmission at the zenith. Default 0.5 at 810 nm. Allowed (0, 1].
        eta_zenith: f64,
    },
    /// A transmission independent of elevation.
    Flat {
        /// The transmission. Allowed (0, 1].
        transmission: f64,
    },
}

/// Per-detector timing jitter that floors the precision (model.md section 1, "Floor").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JitterFloor {
    /// RMS jitter of a ground detector, ps. Allowed 0 to 1e6.
    pub jitter_ground_ps: f64,
    /// RMS jitter of a satellite detector, ps. Allowed 0 to 1e6.
    pub jitter_sat_ps: f64,
}

/// Light-time model of the photon emulation (model.md section 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LightTime {
    /// `L / c` in both directions (the paper profile).
    Reciprocal,
    /// The exact light-time equations, referred to B's tag times.
    Exact,
}

/// The time grid (model.md section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeGrid {
    /// First instant, s after the scenario epoch. Default 0. Allowed -1e9 to 1e9.
    pub start_s: f64,
    /// Step, s. Default 1. Allowed 0.001 to 3600.
    pub step_s: f64,
    /// Duration, s. Default 86 400 (one day). Allowed step_s to 3e7, at most 1e8 steps.
    pub duration_s: f64,
    /// The UTC instant of t = 0 s, as `2000-01-01T12:00:00Z` (default: J2000). Every
    /// `--at-s` of the tools counts from it, and every `--at UTC` is converted through it
    /// (in elapsed seconds, TAI, so a leap second counts). The idealized sky (model.md
    /// section 2) does not depend on it.
    pub epoch_utc: String,
}

/// The default scenario epoch: J2000, 2000-01-01 12:00:00 UTC.
pub const DEFAULT_EPOCH_UTC: &str = "2000-01-01T12:00:00Z";

impl Default for TimeGrid {
    fn default() -> Self {
        TimeGrid {
            start_s: 0.0,
            step_s: 1.0,
            duration_s: 86_400.0,
            epoch_utc: DEFAULT_EPOCH_UTC.to_string(),
        }
    }
}

impl TimeGrid {
    /// Number of grid points, `floor(duration / step)`.
    pub fn steps(&self) -> usize {
        (self.duration_s / self.step_s + 1e-9).floor() as usize
    }

    /// Time of grid point `i`, s.
    pub fn time_s(&self, i: usize) -> f64 {
        self.start_s + i as f64 * self.step_s
    }

    /// The scenario epoch (`epoch_utc`), parsed.
    pub fn epoch(&self) -> Result<crate::orbit::Epoch, crate::orbit::OrbitError> {
        crate::orbit::parse_utc(&self.epoch_utc)
    }

    /// Seconds after the scenario epoch of a UTC instant (elapsed seconds: TAI).
    pub fn seconds_at_utc(&self, utc: &str) -> Result<f64, crate::orbit::OrbitError> {
        use hifitime::TimeScale::TAI;
        let at = crate::orbit::parse_utc(utc)?;
        Ok((at.to_time_scale(TAI) - self.epoch()?.to_time_scale(TAI)).to_seconds())
    }

    /// A tool's instant: `--at UTC` when given (converted with [`TimeGrid::seconds_at_utc`]),
    /// else `--at-s`.
    pub fn resolve_at_s(
        &self,
        at_s: f64,
        at_utc: Option<&str>,
    ) -> Result<f64, crate::orbit::OrbitError> {
        match at_utc {
            Some(t) => self.seconds_at_utc(t),
            None => Ok(at_s),
        }
    }
}

/// The names of the built-in scenarios.
pub const BUILTIN_SCENARIOS: [&str; 3] = ["single-orbit", "master-clock", "realistic"];

/// The realistic profile's N_min: the slope of the uncompensated smear `v T_acq / c` against
/// `v / (c R eta)` in `skyclock nmin --jitter-ps 350 --eta 3e-3,1e-2,3e-2,1e-1 --v-mps
/// 0,300,1000 --seeds 20`, 28.3 +- 0.4 (7 moving points; the count `R eta T_acq` over all 11
/// detected points gives 25.7 +- 1.1). The paper's 10 assumes a jitter-free peak; with 350 ps
/// per detector a 5-sigma lock in 90 % of trials needs about 2.8 times as many pairs.
/// docs/nmin.md has the run.
pub const REALISTIC_N_MIN: f64 = 28.0;

impl Scenario {
    /// A built-in scenario by name (see [`BUILTIN_SCENARIOS`]).
    ///
    /// - `single-orbit`: 1 orbit of 10 satellites over the prime meridian, paper profile.
    /// - `master-clock`: 5 orbits of 10, polar offset 0.25 deg, paper profile.
    /// - `realistic`: the master clock with the Khatri atmosphere (eta_zenith 0.5), a 350 ps
    ///   (SPAD) jitter floor on every detector, exact light times, the non-reciprocity
    ///   correction on, and N_min = [`REALISTIC_N_MIN`], measured on emulated photons with
    ///   skyclock's correlator at that jitter (docs/nmin.md).
    ///
    /// `master-clock` and `realistic` give every station an active hydrogen maser and every
    /// satellite a space rubidium clock (`[clocks]`); `single-orbit` keeps ideal clocks.
    pub fn builtin(name: &str) -> Option<Scenario> {
        let mut s = Scenario::default();
        match name {
            "single-orbit" => {
                s.name = "single-orbit".into();
                s.description = "1 polar orbit of 10 satellites at 500 km, paper profile".into();
            }
            "master-clock" => {
                s.name = "master-clock".into();
                s.description =
                    "5 polar orbits of 10 satellites at 500 km, offset 0.25 deg, paper profile"
                        .into();
                s.constellation.orbits = 5;
                s.clocks = Clocks::realistic();
            }
            "realistic" => {
                s.name = "realistic".into();
                s.description = "master clock with Khatri atmosphere (eta_zen 0.5), 350 ps \
                                 jitter floor, exact light times, non-reciprocity corrected"
                    .into();
                s.constellation.orbits = 5;
                s.link.atmosphere = Atmosphere::Khatri { eta_zenith: 0.5 };
                s.link.floor = Some(JitterFloor {
                    jitter_ground_ps: 350.0,
                    jitter_sat_ps: 350.0,
                });
                s.link.light_time = LightTime::Exact;
                s.link.nonreciprocity_correction = true;
                s.link.n_min = REALISTIC_N_MIN;
                s.clocks = Clocks::realistic();
            }
            _ => return None,
        }
        Some(s)
    }

    /// Parses a scenario from TOML text and validates it.
    pub fn from_toml_str(text: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            message: e.to_string(),
        })?;
        s.validate()?;
        Ok(s)
    }

    /// The scenario as TOML text (every field, including defaults).
    pub fn to_toml_string(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let e = &self.earth;
        check("earth.radius_m", e.radius_m, 1e6, 1e8)?;
        check("earth.gm_m3_per_s2", e.gm_m3_per_s2, 1e10, 1e18)?;
        let c = &self.constellation;
        check("constellation.orbits", c.orbits as f64, 1.0, 64.0)?;
        check(
            "constellation.sats_per_orbit",
            c.sats_per_orbit as f64,
            1.0,
            1000.0,
        )?;
        check("constellation.altitude_m", c.altitude_m, 1e5, 1e8)?;
        check(
            "constellation.inclination_deg",
            c.inclination_deg,
            0.0,
            180.0,
        )?;
        if c.pattern == Pattern::Polar && c.inclination_deg != 90.0 {
            return Err(ScenarioError::Invalid {
                field: "constellation.inclination_deg".into(),
                value: c.inclination_deg.to_string(),
                expected:
                    "90 for the polar pattern (pattern = \"walker-delta\" or \"walker-star\" for \
                           other inclinations)"
                        .into(),
            });
        }
        if c.pattern != Pattern::Polar {
            check(
                "constellation.walker_phasing",
                c.walker_phasing as f64,
                0.0,
                (c.orbits - 1) as f64,
            )?;
        } else if c.walker_phasing != 0 {
            return Err(ScenarioError::Invalid {
                field: "constellation.walker_phasing".into(),
                value: c.walker_phasing.to_string(),
                expected: "0 for the polar pattern (its planes are phased by polar_offset_deg)"
                    .into(),
            });
        }
        if let Some(p) = c.plane_spacing_deg {
            check("constellation.plane_spacing_deg", p, 0.0, 180.0)?;
        }
        check(
            "constellation.polar_offset_deg",
            c.polar_offset_deg,
            -180.0,
            180.0,
        )?;
        check(
            "constellation.initial_phase_deg",
            c.initial_phase_deg,
            -360.0,
            360.0,
        )?;
        check(
            "constellation.sat_telescope_radius_m",
            c.sat_telescope_radius_m,
            1e-3,
            10.0,
        )?;
        for (i, o) in c.telescope_overrides.iter().enumerate() {
            let field = format!("constellation.telescope_overrides[{i}]");
            let id =
                crate::constellation::SatId::parse(&o.sat).map_err(|_| ScenarioError::Invalid {
                    field: format!("{field}.sat"),
                    value: o.sat.clone(),
                    expected: "a satellite written M:K".into(),
                })?;
            if id.orbit >= c.orbits || id.index < 1 || id.index > c.sats_per_orbit {
                return Err(ScenarioError::Invalid {
                    field: format!("{field}.sat"),
                    value: o.sat.clone(),
                    expected: format!(
                        "orbit 0 to {} and satellite 1 to {}",
                        c.orbits - 1,
                        c.sats_per_orbit
                    ),
                });
            }
            check_owned(format!("{field}.radius_m"), o.radius_m, 1e-3, 10.0)?;
        }
        if self.stations.is_empty() {
            return Err(ScenarioError::Invalid {
                field: "stations".into(),
                value: "[]".into(),
                expected: "at least one station".into(),
            });
        }
        for (i, st) in self.stations.iter().enumerate() {
            match st {
                StationSpec::Named(n) => {
                    if catalogue::lookup(n).is_none() {
                        return Err(ScenarioError::UnknownStation {
                            field: format!("stations[{i}]"),
                            name: n.clone(),
                        });
                    }
                }
                StationSpec::Custom {
                    lat_deg, lon_deg, ..
                } => {
                    check_owned(format!("stations[{i}].lat_deg"), *lat_deg, -90.0, 90.0)?;
                    check_owned(format!("stations[{i}].lon_deg"), *lon_deg, -180.0, 360.0)?;
                }
            }
        }
        let l = &self.link;
        check("link.wavelength_m", l.wavelength_m, 1e-7, 2e-5)?;
        check(
            "link.ground_telescope_radius_m",
            l.ground_telescope_radius_m,
            1e-3,
            10.0,
        )?;
        check_open_unit("link.kappa_sat", l.kappa_sat)?;
        check_open_unit("link.kappa_ground", l.kappa_ground)?;
        check("link.source_rate_hz", l.source_rate_hz, 1.0, 1e12)?;
        check("link.n_min", l.n_min, 1.0, 1e9)?;
        match l.atmosphere {
            Atmosphere::None => {}
            Atmosphere::Khatri { eta_zenith } => {
                check_open_unit("link.atmosphere.eta_zenith", eta_zenith)?
            }
            Atmosphere::Flat { transmission } => {
                check_open_unit("link.atmosphere.transmission", transmission)?
            }
        }
        check("link.min_elevation_deg", l.min_elevation_deg, 0.0, 89.0)?;
        check(
            "link.sat_link_clearance_m",
            l.sat_link_clearance_m,
            0.0,
            1e6,
        )?;
        if let Some(f) = l.floor {
            check("link.floor.jitter_ground_ps", f.jitter_ground_ps, 0.0, 1e6)?;
            check("link.floor.jitter_sat_ps", f.jitter_sat_ps, 0.0, 1e6)?;
        }
        let names: Vec<String> = crate::constellation::Station::from_scenario(self)
            .into_iter()
            .map(|s| s.name)
            .collect();
        self.clocks.validate(&names, c.orbits, c.sats_per_orbit)?;
        let t = &self.time;
        check("time.start_s", t.start_s, -1e9, 1e9)?;
        check("time.step_s", t.step_s, 1e-3, 3600.0)?;
        check("time.duration_s", t.duration_s, t.step_s, 3e7)?;
        if t.epoch().is_err() {
            return Err(ScenarioError::Invalid {
                field: "time.epoch_utc".into(),
                value: t.epoch_utc.clone(),
                expected: "a UTC instant as 2000-01-01T12:00:00Z".into(),
            });
        }
        if let Some(sched) = &self.sessions {
            check("sessions.session_s", sched.session_s, 0.01, 86_400.0)?;
            check(
                "sessions.period_s",
                sched.period_s,
                sched.session_s,
                86_400.0,
            )?;
        }
        if t.steps() > 100_000_000 {
            return Err(ScenarioError::OutOfRange {
                field: "time.duration_s".into(),
                value: t.duration_s,
                allowed: format!("at most 1e8 steps of {} s", t.step_s),
            });
        }
        Ok(())
    }
}

fn check(field: &str, value: f64, min: f64, max: f64) -> Result<(), ScenarioError> {
    check_owned(field.to_string(), value, min, max)
}

fn check_owned(field: String, value: f64, min: f64, max: f64) -> Result<(), ScenarioError> {
    if value.is_finite() && value >= min && value <= max {
        Ok(())
    } else {
        Err(ScenarioError::OutOfRange {
            field,
            value,
            allowed: format!("{min} to {max}"),
        })
    }
}

fn check_open_unit(field: &str, value: f64) -> Result<(), ScenarioError> {
    if value.is_finite() && value > 0.0 && value <= 1.0 {
        Ok(())
    } else {
        Err(ScenarioError::OutOfRange {
            field: field.to_string(),
            value,
            allowed: "greater than 0 and at most 1".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_validate() {
        for name in BUILTIN_SCENARIOS {
            let s = Scenario::builtin(name).unwrap();
            s.validate().unwrap();
            assert_eq!(s.stations.len(), 13);
        }
    }

    /// `--at UTC` counts elapsed seconds from `time.epoch_utc`: a day is 86 400 s, the day
    /// of the leap second at the end of 2016 86 401 s; a bad epoch names its field.
    #[test]
    fn utc_instants_convert_through_the_scenario_epoch() {
        let mut s = Scenario::default();
        assert_eq!(s.time.epoch_utc, DEFAULT_EPOCH_UTC);
        assert_eq!(
            s.time.seconds_at_utc("2000-01-02T12:00:00Z").unwrap(),
            86_400.0
        );
        assert_eq!(s.time.resolve_at_s(5.0, None).unwrap(), 5.0);
        s.time.epoch_utc = "2016-12-31T12:00:00Z".into();
        assert_eq!(
            s.time.seconds_at_utc("2017-01-01 12:00:00").unwrap(),
            86_401.0
        );
        s.time.epoch_utc = "noon".into();
        let e = s.validate().unwrap_err();
        assert!(e.to_string().contains("time.epoch_utc"), "{e}");
    }

    #[test]
    fn a_walker_delta_reads_from_toml() {
        let s = Scenario::from_toml_str(
            "[constellation]\npattern = \"walker-delta\"\norbits = 6\nsats_per_orbit = 11\n\
             inclination_deg = 53.0\nwalker_phasing = 2\naltitude_m = 550e3\n",
        )
        .unwrap();
        assert_eq!(s.constellation.pattern, Pattern::WalkerDelta);
        assert_eq!(s.constellation.walker_phasing, 2);
        let e = Scenario::from_toml_str("[constellation]\npattern = \"walker\"\n").unwrap_err();
        assert!(e.to_string().contains("walker-delta"), "{e}");
    }

    #[test]
    fn empty_file_is_the_paper_single_orbit() {
        let s = Scenario::from_toml_str("").unwrap();
        assert_eq!(s.constellation.orbits, 1);
        assert_eq!(s.constellation.sats_per_orbit, 10);
        assert_eq!(s.link.n_min, 10.0);
    }

    #[test]
    fn round_trips_through_toml() {
        let s = Scenario::builtin("realistic").unwrap();
        let back = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
        assert_eq!(s, back);
    }

    #[test]
    fn out_of_range_names_field_value_and_range() {
        let err = Scenario::from_toml_str("[constellation]\naltitude_m = -5.0\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("constellation.altitude_m"), "{msg}");
        assert!(msg.contains("-5"), "{msg}");
        assert!(msg.contains("100000 to 100000000"), "{msg}");
    }

    #[test]
    fn kappa_above_one_is_rejected() {
        let err = Scenario::from_toml_str("[link]\nkappa_sat = 1.5\n").unwrap_err();
        assert!(err.to_string().contains("link.kappa_sat"), "{err}");
    }

    #[test]
    fn unknown_field_is_rejected() {
        let err = Scenario::from_toml_str("[constellation]\naltitud_m = 5e5\n").unwrap_err();
        assert!(err.to_string().contains("altitud_m"), "{err}");
    }

    #[test]
    fn unknown_station_is_rejected() {
        let err = Scenario::from_toml_str("stations = [\"Atlantis\"]\n").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("stations[0]") && msg.contains("Atlantis"),
            "{msg}"
        );
    }

    #[test]
    fn custom_station_latitude_is_range_checked() {
        let text = "stations = [{ name = \"X\", lat_deg = 95.0, lon_deg = 0.0 }]\n";
        let err = Scenario::from_toml_str(text).unwrap_err();
        assert!(err.to_string().contains("stations[0].lat_deg"), "{err}");
    }

    #[test]
    fn atmosphere_models_parse() {
        let s =
            Scenario::from_toml_str("[link.atmosphere]\nmodel = \"khatri\"\neta_zenith = 0.7\n")
                .unwrap();
        assert_eq!(s.link.atmosphere, Atmosphere::Khatri { eta_zenith: 0.7 });
        let err =
            Scenario::from_toml_str("[link.atmosphere]\nmodel = \"flat\"\ntransmission = 0\n")
                .unwrap_err();
        assert!(
            err.to_string().contains("link.atmosphere.transmission"),
            "{err}"
        );
    }

    #[test]
    fn telescope_override_outside_constellation_is_rejected() {
        let text = "[[constellation.telescope_overrides]]\nsat = \"3:1\"\nradius_m = 0.2\n";
        let err = Scenario::from_toml_str(text).unwrap_err();
        assert!(
            err.to_string()
                .contains("constellation.telescope_overrides[0].sat"),
            "{err}"
        );
    }

    #[test]
    fn clocks_parse_with_presets_inline_specs_and_overrides() {
        let s = Scenario::from_toml_str(
            r#"
            [clocks]
            ground = "active-maser"
            satellite = "space-rubidium"
            [clocks.nodes]
            "new york" = "ocxo"
            "0:3" = { h0_s = 5e-23, drift_per_s = 1e-18 }
            "#,
        )
        .unwrap();
        let preset = |n| skyclock_clocks::ClockSpec::preset(n).unwrap();
        assert_eq!(s.clocks.station("New York"), preset("ocxo"));
        assert_eq!(s.clocks.station("Vienna"), preset("active-maser"));
        assert_eq!(
            s.clocks.satellite(crate::SatId { orbit: 0, index: 2 }),
            preset("space-rubidium")
        );
        let inline = s.clocks.satellite(crate::SatId { orbit: 0, index: 3 });
        assert_eq!(
            (inline.h0_s, inline.drift_per_s, inline.hm1),
            (5e-23, 1e-18, 0.0)
        );
        let back = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn bad_clocks_name_the_field() {
        let e = Scenario::from_toml_str("[clocks]\nground = \"rubidium\"")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("clocks.ground") && e.contains("active-maser"),
            "{e}"
        );
        let e = Scenario::from_toml_str("[clocks.nodes]\n\"Atlantis\" = \"csac\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("clocks.nodes") && e.contains("Atlantis"), "{e}");
        let e = Scenario::from_toml_str("[clocks.nodes]\n\"0:11\" = \"csac\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("satellite 1 to 10"), "{e}");
        let e = Scenario::from_toml_str("[clocks.nodes]\n\"0:1\" = { hm1 = -1.0 }")
            .unwrap_err()
            .to_string();
        assert!(e.contains("hm1"), "{e}");
        assert!(Scenario::from_toml_str("[clocks]\nsatelite = \"csac\"").is_err());
    }

    #[test]
    fn a_declared_session_schedule_is_read_and_checked() {
        assert_eq!(Scenario::builtin("master-clock").unwrap().sessions, None);
        let s = Scenario::from_toml_str("[sessions]\nsession_s = 3.0\n").unwrap();
        assert_eq!(
            s.sessions,
            Some(SessionSchedule {
                session_s: 3.0,
                period_s: 600.0
            })
        );
        let back = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
        assert_eq!(back.sessions, s.sessions);
        let e = Scenario::from_toml_str("[sessions]\nsession_s = 5.0\nperiod_s = 4.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sessions.period_s"), "{e}");
        assert!(Scenario::from_toml_str("[sessions]\nlength_s = 5.0\n").is_err());
    }

    #[test]
    fn builtin_clocks() {
        let ideal = skyclock_clocks::ClockSpec::IDEAL;
        let one = Scenario::builtin("single-orbit").unwrap();
        assert_eq!(one.clocks.station("New York"), ideal);
        for name in ["master-clock", "realistic"] {
            let s = Scenario::builtin(name).unwrap();
            assert_eq!(
                s.clocks.station("New York"),
                skyclock_clocks::ClockSpec::preset("active-maser").unwrap()
            );
            assert_eq!(
                s.clocks.satellite(crate::SatId {
                    orbit: 4,
                    index: 10
                }),
                skyclock_clocks::ClockSpec::preset("space-rubidium").unwrap()
            );
        }
    }
}
