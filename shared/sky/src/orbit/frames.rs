//! Frames: the WGS84 ellipsoid, a station's look angles, and TEME to ITRF.

use nalgebra::{Matrix3, Vector3};

use super::eop::EopSample;
use super::tle::OrbitError;

/// WGS84 semi-major axis, m (NIMA TR8350.2, table 3.1).
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS84 flattening (NIMA TR8350.2, table 3.1).
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// Earth's rotation rate for the TEME to ITRF velocity, rad/s (Vallado 2013, section 3.7,
/// the IAU-82 value with a nominal length of day).
pub const EARTH_ROTATION_RAD_PER_S: f64 = 7.292_115_146_706_979e-5;

/// A position and velocity in ITRF (Earth-fixed), m and m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EcefState {
    /// Position, ITRF, m.
    pub pos_m: Vector3<f64>,
    /// Velocity relative to the rotating Earth, ITRF, m/s.
    pub vel_mps: Vector3<f64>,
}

/// A ground station on the WGS84 ellipsoid.
#[derive(Debug, Clone, PartialEq)]
pub struct GeodeticStation {
    /// Display name.
    pub name: String,
    /// Geodetic latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Height above the ellipsoid, m.
    pub height_m: f64,
    /// Its ITRF position, m.
    pub pos_m: Vector3<f64>,
    /// Its local east, north and up unit vectors (rows).
    enu: Matrix3<f64>,
}

impl GeodeticStation {
    /// A catalogue city (case and punctuation ignored; its height from the catalogue) or
    /// `LAT,LON[,H]`: geodetic degrees and metres above the ellipsoid (0 when left out).
    pub fn parse(text: &str) -> Result<GeodeticStation, OrbitError> {
        if let Some(c) = crate::catalogue::lookup(text) {
            return GeodeticStation::new(c.name, c.lat_deg, c.lon_deg, c.height_m);
        }
        let bad = || OrbitError::BadStation {
            text: text.to_string(),
        };
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if !(2..=3).contains(&parts.len()) {
            return Err(bad());
        }
        let num = |t: &str| t.parse::<f64>().map_err(|_| bad());
        let (lat, lon) = (num(parts[0])?, num(parts[1])?);
        let h = parts.get(2).map_or(Ok(0.0), |t| num(t))?;
        GeodeticStation::new(text.trim(), lat, lon, h)
    }

    /// A station at geodetic latitude and longitude (degrees) and ellipsoidal height (m).
    pub fn new(name: &str, lat_deg: f64, lon_deg: f64, height_m: f64) -> Result<Self, OrbitError> {
        if !(-90.0..=90.0).contains(&lat_deg) {
            return Err(OrbitError::OutOfRange {
                field: "station latitude (deg)",
                value: lat_deg,
                allowed: "-90 to 90",
            });
        }
        if !(-180.0..=360.0).contains(&lon_deg) {
            return Err(OrbitError::OutOfRange {
                field: "station longitude (deg)",
                value: lon_deg,
                allowed: "-180 to 360",
            });
        }
        if !(-500.0..=10_000.0).contains(&height_m) {
            return Err(OrbitError::OutOfRange {
                field: "station height (m)",
                value: height_m,
                allowed: "-500 to 10 000 m above the ellipsoid",
            });
        }
        let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
        let (sp, cp) = lat.sin_cos();
        let (sl, cl) = lon.sin_cos();
        let enu = Matrix3::new(-sl, cl, 0.0, -sp * cl, -sp * sl, cp, cp * cl, cp * sl, sp);
        Ok(GeodeticStation {
            name: name.to_string(),
            lat_deg,
            lon_deg,
            height_m,
            pos_m: geodetic_to_ecef_m(lat, lon, height_m),
            enu,
        })
    }
}

/// ITRF position of a geodetic latitude and longitude (rad) and ellipsoidal height (m) on
/// WGS84 (NIMA TR8350.2, eq. 4-14): `N = a / sqrt(1 - e^2 sin^2 phi)`,
/// `x = (N + h) cos phi cos lambda`, `y = (N + h) cos phi sin lambda`,
/// `z = (N (1 - e^2) + h) sin phi`.
pub fn geodetic_to_ecef_m(lat_rad: f64, lon_rad: f64, height_m: f64) -> Vector3<f64> {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let (sp, cp) = lat_rad.sin_cos();
    let (sl, cl) = lon_rad.sin_cos();
    let n = WGS84_A_M / (1.0 - e2 * sp * sp).sqrt();
    Vector3::new(
        (n + height_m) * cp * cl,
        (n + height_m) * cp * sl,
        (n * (1.0 - e2) + height_m) * sp,
    )
}

/// Where a satellite is seen from a station.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LookAngles {
    /// Elevation above the local horizon (the ellipsoid's tangent plane), degrees.
    pub elevation_deg: f64,
    /// Azimuth from north through east, degrees, 0 to 360.
    pub azimuth_deg: f64,
    /// Range, m.
    pub range_m: f64,
    /// Range rate, m/s (positive receding).
    pub range_rate_mps: f64,
}

/// The look angles of a satellite's ITRF state from a station (geometric: no refraction).
pub fn look_angles(station: &GeodeticStation, sat: &EcefState) -> LookAngles {
    let rel = sat.pos_m - station.pos_m;
    let range_m = rel.norm();
    let enu = station.enu * rel;
    LookAngles {
        elevation_deg: enu.z.atan2(enu.x.hypot(enu.y)).to_degrees(),
        azimuth_deg: enu.x.atan2(enu.y).to_degrees().rem_euclid(360.0),
        range_m,
        range_rate_mps: rel.dot(&sat.vel_mps) / range_m,
    }
}

/// The frame rotation `R3(theta)` (Vallado 2013, eq. 3-15): a vector's components in a frame
/// turned by `theta` about z.
fn r3(theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
}

/// TEME (km, km/s, the SGP4 output) to ITRF (m, m/s) at Greenwich mean sidereal time
/// `gmst_rad` (IAU-82, of UT1), with polar motion from `eop` (Vallado 2013, section 3.7,
/// `teme2ecef`): `r_pef = R3(gmst) r_teme`, `v_pef = R3(gmst) v_teme - omega x r_pef`, then
/// `r_itrf = R1(-y_p) R2(-x_p) r_pef` to first order in the pole's small angles,
/// `x_itrf = x + x_p z`, `y_itrf = y - y_p z`, `z_itrf = z - x_p x + y_p y`.
pub fn teme_to_itrf(r_km: [f64; 3], v_kmps: [f64; 3], gmst_rad: f64, eop: EopSample) -> EcefState {
    let rot = r3(gmst_rad);
    let r_pef = rot * Vector3::from(r_km) * 1e3;
    let omega = Vector3::new(0.0, 0.0, EARTH_ROTATION_RAD_PER_S);
    let v_pef = rot * Vector3::from(v_kmps) * 1e3 - omega.cross(&r_pef);
    let (xp, yp) = (eop.xp_rad, eop.yp_rad);
    let pm =
        |p: Vector3<f64>| Vector3::new(p.x + xp * p.z, p.y - yp * p.z, p.z - xp * p.x + yp * p.y);
    EcefState {
        pos_m: pm(r_pef),
        vel_mps: pm(v_pef),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// NIMA TR8350.2's ellipsoid: the equator at the semi-major axis, the pole at the
    /// semi-minor axis b = a (1 - f) = 6 356 752.3142 m.
    #[test]
    fn the_ellipsoid_has_its_axes() {
        let eq = geodetic_to_ecef_m(0.0, 0.0, 0.0);
        assert!((eq.x - WGS84_A_M).abs() < 1e-6 && eq.y.abs() < 1e-6 && eq.z.abs() < 1e-6);
        let pole = geodetic_to_ecef_m(90f64.to_radians(), 0.0, 100.0);
        assert!(
            (pole.z - 6_356_752.314_2 - 100.0).abs() < 1e-3,
            "{}",
            pole.z
        );
        // Vallado 2013, example 3-3 (inverse problem's data): r = (6524.834, 6862.875, 6448.296) km
        // is at geodetic latitude 34.352496 deg, longitude 46.4464 deg, height 5085.22 km.
        let r = geodetic_to_ecef_m(
            34.352496f64.to_radians(),
            46.4464f64.to_radians(),
            5_085_220.0,
        );
        assert!(
            (r - Vector3::new(6_524_834.0, 6_862_875.0, 6_448_296.0)).norm() < 50.0,
            "{r}"
        );
    }

    #[test]
    fn look_angles_of_a_point_overhead_and_on_the_horizon() {
        let gs = GeodeticStation::new("x", 45.0, 10.0, 0.0).unwrap();
        let up = gs.pos_m + 500e3 * (gs.enu.row(2).transpose());
        let v = 7e3 * gs.enu.row(1).transpose();
        let l = look_angles(
            &gs,
            &EcefState {
                pos_m: up,
                vel_mps: v,
            },
        );
        assert!((l.elevation_deg - 90.0).abs() < 1e-9 && (l.range_m - 500e3).abs() < 1e-6);
        assert!(l.range_rate_mps.abs() < 1e-9);
        let east = gs.pos_m + 1e6 * gs.enu.row(0).transpose();
        let l = look_angles(
            &gs,
            &EcefState {
                pos_m: east,
                vel_mps: Vector3::zeros(),
            },
        );
        assert!(l.elevation_deg.abs() < 1e-9 && (l.azimuth_deg - 90.0).abs() < 1e-9);
        assert!(GeodeticStation::new("x", 91.0, 0.0, 0.0).is_err());
    }

    /// Vallado 2013, example 3-15 (`teme2ecef` of the 2004-04-06 07:51:28.386 UTC state, with
    /// x_p = -0.140682", y_p = 0.333309", UT1 - UTC = -0.4399619 s): TEME r = (5094.18016210,
    /// 6127.64465950, 6380.34453270) km gives ITRF r = (-1033.4793830, 7901.2952754,
    /// 6380.3565958) km. GMST here is the IAU-82 formula of UT1.
    #[test]
    fn teme_to_itrf_reproduces_vallados_example() {
        let utc = hifitime::Epoch::from_gregorian_utc(2004, 4, 6, 7, 51, 28, 386_009_000);
        let years = super::super::time::julian_years_ut1(utc, -0.4399619);
        let gmst = sgp4::iau_epoch_to_sidereal_time(years);
        let arcsec = std::f64::consts::PI / 180.0 / 3600.0;
        let eop = EopSample {
            xp_rad: -0.140682 * arcsec,
            yp_rad: 0.333309 * arcsec,
            ut1_minus_utc_s: -0.4399619,
        };
        let s = teme_to_itrf(
            [5094.18016210, 6127.64465950, 6380.34453270],
            [-4.746131487, 0.785818041, 5.531931288],
            gmst,
            eop,
        );
        let want = Vector3::new(-1033.4793830, 7901.2952754, 6380.3565958) * 1e3;
        assert!(
            (s.pos_m - want).norm() < 0.5,
            "{} m off",
            (s.pos_m - want).norm()
        );
        let want_v = Vector3::new(-3.225636520, -2.872451450, 5.531924446) * 1e3;
        assert!(
            (s.vel_mps - want_v).norm() < 1e-3,
            "{} m/s off",
            (s.vel_mps - want_v).norm()
        );
    }
}
