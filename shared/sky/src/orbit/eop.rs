//! Earth-orientation parameters: polar motion and UT1 - UTC, from an IERS file, or zero.
//!
//! Without a file both are taken as zero. What that costs: UT1 - UTC stays within 0.9 s,
//! Earth's surface turns 465 m/s at the equator, so a station is misplaced by at most about
//! 420 m along its parallel (and a pass's times shift by at most about 0.1 s); polar motion
//! stays within about 0.5", about 15 m at the surface.

use super::tle::OrbitError;
use super::Epoch;

/// The Earth-orientation parameters at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EopSample {
    /// Polar motion x_p, rad.
    pub xp_rad: f64,
    /// Polar motion y_p, rad.
    pub yp_rad: f64,
    /// UT1 - UTC, s.
    pub ut1_minus_utc_s: f64,
}

/// A table of Earth-orientation parameters by day (empty: all zero).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Eop {
    /// (MJD of UTC, the parameters), sorted by MJD.
    days: Vec<(f64, EopSample)>,
}

const ARCSEC_RAD: f64 = std::f64::consts::PI / 180.0 / 3600.0;

impl Eop {
    /// No file: polar motion and UT1 - UTC zero (see the module docs for the cost).
    pub fn zero() -> Eop {
        Eop::default()
    }

    /// Reads IERS `finals2000A.all` (or `finals.all`, `finals2000A.daily`): fixed columns,
    /// the MJD in columns 8-15, x_p in 19-27 and y_p in 38-46 (arcsec), UT1 - UTC in 59-68
    /// (s), as the IERS Rapid Service's `readme.finals2000A` gives them. Lines without
    /// values (beyond the predictions) are skipped.
    pub fn parse_finals(text: &str) -> Result<Eop, OrbitError> {
        let mut days = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let field = |a: usize, b: usize| line.get(a - 1..b.min(line.len())).map(str::trim);
            let bad = |what: String| OrbitError::Eop { line: i + 1, what };
            let num = |a, b, name: &str| -> Result<Option<f64>, OrbitError> {
                match field(a, b) {
                    None | Some("") => Ok(None),
                    Some(t) => t.parse().map(Some).map_err(|_| {
                        bad(format!("{name} in columns {a}-{b} is {t:?}, not a number"))
                    }),
                }
            };
            let Some(mjd) = num(8, 15, "the MJD")? else {
                return Err(bad(
                    "no MJD in columns 8-15 (is this an IERS finals file?)".into()
                ));
            };
            let (Some(xp), Some(yp), Some(dut)) = (
                num(19, 27, "x_p")?,
                num(38, 46, "y_p")?,
                num(59, 68, "UT1 - UTC")?,
            ) else {
                continue;
            };
            if dut.abs() > 1.0 || xp.abs() > 2.0 || yp.abs() > 2.0 {
                return Err(bad(format!(
                    "x_p {xp}\", y_p {yp}\", UT1 - UTC {dut} s: beyond what the Earth does"
                )));
            }
            if days.last().is_some_and(|&(m, _)| m >= mjd) {
                return Err(bad(format!("MJD {mjd} does not follow the line before")));
            }
            days.push((
                mjd,
                EopSample {
                    xp_rad: xp * ARCSEC_RAD,
                    yp_rad: yp * ARCSEC_RAD,
                    ut1_minus_utc_s: dut,
                },
            ));
        }
        if days.is_empty() {
            return Err(OrbitError::Eop {
                line: 0,
                what: "no day with x_p, y_p and UT1 - UTC".into(),
            });
        }
        Ok(Eop { days })
    }

    /// The MJD range (UTC) the table covers, if it has any day.
    pub fn span_mjd(&self) -> Option<(f64, f64)> {
        Some((self.days.first()?.0, self.days.last()?.0))
    }

    /// The parameters at `epoch`: linear between the table's days, the first or last day's
    /// outside them, zero without a table. (A leap second inside the interval makes UT1 - UTC
    /// jump by 1 s; the interpolation keeps the day's value up to the jump.)
    pub fn at(&self, epoch: Epoch) -> EopSample {
        let Some(&(first, f)) = self.days.first() else {
            return EopSample::default();
        };
        let mjd = epoch.to_mjd_utc_days();
        if mjd <= first {
            return f;
        }
        let k = self.days.partition_point(|&(m, _)| m <= mjd);
        if k >= self.days.len() {
            return self.days[self.days.len() - 1].1;
        }
        let (m0, a) = self.days[k - 1];
        let (m1, b) = self.days[k];
        if (b.ut1_minus_utc_s - a.ut1_minus_utc_s).abs() > 0.5 {
            return a;
        }
        let w = (mjd - m0) / (m1 - m0);
        let lerp = |x: f64, y: f64| x + w * (y - x);
        EopSample {
            xp_rad: lerp(a.xp_rad, b.xp_rad),
            yp_rad: lerp(a.yp_rad, b.yp_rad),
            ut1_minus_utc_s: lerp(a.ut1_minus_utc_s, b.ut1_minus_utc_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two lines of IERS finals2000A.all (2004-04-06 and 07, Bulletin A values).
    const FINALS: &str = "\
040406 53101.00 I -0.140682 0.000086  0.333309 0.000080  I-0.4399619 0.0000087  1.2145 0.0051  I   -55.140    0.344    -6.670    0.163  -0.140680  0.333304 -0.4399470   -55.100    -7.100
040407 53102.00 I -0.138943 0.000087  0.334537 0.000080  I-0.4411624 0.0000087  1.1895 0.0051  I   -55.207    0.344    -6.719    0.163  -0.138950  0.334540 -0.4411580   -55.200    -7.100
";

    #[test]
    fn finals_columns_parse_and_interpolate() {
        let eop = Eop::parse_finals(FINALS).unwrap();
        assert_eq!(eop.span_mjd(), Some((53101.0, 53102.0)));
        let noon = hifitime::Epoch::from_gregorian_utc_hms(2004, 4, 6, 12, 0, 0);
        let s = eop.at(noon);
        assert!((s.ut1_minus_utc_s - (-0.4399619 - 0.4411624) / 2.0).abs() < 1e-9);
        assert!((s.xp_rad / ARCSEC_RAD - (-0.140682 - 0.138943) / 2.0).abs() < 1e-9);
        assert_eq!(Eop::zero().at(noon), EopSample::default());
        let bad = FINALS.replacen("-0.4399619", "-0.43x9619", 1);
        let e = Eop::parse_finals(&bad).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("EOP line 1: UT1 - UTC in columns 59-68"),
            "{e}"
        );
    }
}
