//! UTC epochs (hifitime): parsing with clear errors, and one ISO 8601 form for output.

pub use hifitime::Epoch;

use super::tle::OrbitError;

/// Parses a UTC epoch: `2026-12-25T12:00:00Z`, `2026-12-25T12:00:00.250 UTC`,
/// `2026-12-25 12:00:00` (UTC assumed) or a date alone, `2026-12-25` (midnight UTC). Other
/// time scales that hifitime knows (`TAI`, `GPST`, `TT`) may be named after the time.
pub fn parse_utc(text: &str) -> Result<Epoch, OrbitError> {
    let t = text.trim();
    let bad = || OrbitError::BadEpoch {
        text: text.to_string(),
    };
    if t.is_empty() {
        return Err(bad());
    }
    let mut s = t.replace(' ', "T");
    // "2026-12-25TUTC" came from "2026-12-25 UTC"; a trailing "Z" is UTC.
    for (suffix, scale) in [
        ("TUTC", " UTC"),
        ("TTAI", " TAI"),
        ("TGPST", " GPST"),
        ("TTT", " TT"),
    ] {
        if let Some(stem) = s.strip_suffix(suffix) {
            s = format!("{stem}{scale}");
        }
    }
    if let Some(stem) = s.strip_suffix('Z') {
        s = format!("{stem} UTC");
    }
    if s.len() == 10 {
        s.push_str("T00:00:00 UTC");
    }
    if !s.ends_with(" UTC") && !s.ends_with(" TAI") && !s.ends_with(" GPST") && !s.ends_with(" TT")
    {
        s.push_str(" UTC");
    }
    s.parse::<Epoch>().map_err(|_| bad())
}

/// An epoch as ISO 8601 UTC with milliseconds, `2026-12-25T12:00:00.000Z`.
pub fn format_utc(epoch: Epoch) -> String {
    // Round to the millisecond first, so that 59.9996 s does not print as 59.999 or 60.000.
    let ms = (epoch.to_utc_seconds() * 1e3).round();
    let rounded = Epoch::from_utc_seconds(ms / 1e3);
    let (y, mo, d, h, mi, s, ns) = rounded.to_gregorian_utc();
    format!(
        "{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{:03}Z",
        (ns + 500_000) / 1_000_000 % 1000
    )
}

/// A chrono UTC date-time (the `sgp4` crate's TLE epoch) as an epoch.
pub(super) fn from_naive(dt: &sgp4::chrono::NaiveDateTime) -> Epoch {
    use sgp4::chrono::{Datelike, Timelike};
    Epoch::from_gregorian_utc(
        dt.year(),
        dt.month() as u8,
        dt.day() as u8,
        dt.hour() as u8,
        dt.minute() as u8,
        dt.second() as u8,
        dt.nanosecond(),
    )
}

/// Julian years of UT1 since J2000 (2000-01-01 12:00), for the sidereal time, from UTC and
/// UT1 - UTC in seconds.
pub(super) fn julian_years_ut1(epoch: Epoch, ut1_minus_utc_s: f64) -> f64 {
    (epoch.to_jde_utc_days() + ut1_minus_utc_s / 86_400.0 - 2_451_545.0) / 365.25
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_forms_a_user_types_parse_to_one_epoch() {
        let e = Epoch::from_gregorian_utc(2026, 12, 25, 12, 0, 0, 0);
        for t in [
            "2026-12-25T12:00:00Z",
            "2026-12-25T12:00:00 UTC",
            "2026-12-25 12:00:00",
            "2026-12-25T12:00:00",
        ] {
            assert_eq!(parse_utc(t).unwrap(), e, "{t}");
        }
        assert_eq!(
            parse_utc("2026-12-25").unwrap(),
            Epoch::from_gregorian_utc_at_midnight(2026, 12, 25)
        );
        assert!(parse_utc("yesterday").is_err());
        assert!(parse_utc("2026-13-01").is_err());
        assert_eq!(
            format_utc(parse_utc("2026-12-25T12:00:00.2496Z").unwrap()),
            "2026-12-25T12:00:00.250Z"
        );
    }

    /// Leap seconds: TAI - UTC is 37 s since 2017 (IERS Bulletin C), GPS - UTC 18 s, and the
    /// UTC day of 2016-12-31 lasted 86 401 s of TAI.
    #[test]
    fn leap_seconds_are_counted() {
        let e = parse_utc("2026-12-25T00:00:00Z").unwrap();
        assert_eq!(e.leap_seconds(true), Some(37.0));
        let gps = e.to_time_scale(hifitime::TimeScale::GPST);
        assert_eq!(gps.to_string(), "2026-12-25T00:00:18 GPST");
        let tai = |t| {
            parse_utc(t)
                .unwrap()
                .to_time_scale(hifitime::TimeScale::TAI)
        };
        let day = tai("2017-01-01T00:00:00Z") - tai("2016-12-31T00:00:00Z");
        assert_eq!(day.to_seconds(), 86_401.0);
    }
}
