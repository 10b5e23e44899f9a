//! `skyclock passes`: the passes of real satellites (TLE or OMM, SGP4) over a station on the
//! WGS84 ellipsoid, for planners.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skyclock_sky::orbit::{
    find_passes, format_utc, parse_elements, parse_utc, Elements, Eop, GeodeticStation, PassSearch,
    Sgp4Mode, Sgp4Sat,
};

use crate::common::Format;

/// Flags of `skyclock passes`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Examples:\n  \
    skyclock passes --tle iss.tle --station Madrid --from 2014-01-21T00:00:00Z --hours 24\n  \
    skyclock passes --tle active.json --satellite 25544 --station \"40.4168,-3.7038,667\" \
    --min-elevation-deg 20 --format json\n\n\
    Times are UTC. Elevations are geometric (no refraction). Without --eop, UT1 = UTC and \
    no polar motion: station positions are off by up to about 420 m, event times by up to \
    about 0.1 s.")]
pub struct Args {
    /// The element sets: TLEs (two lines, or three with a name line), or OMM (CCSDS 502.0)
    /// in JSON or XML (Celestrak's FORMAT=json or FORMAT=xml).
    #[arg(long, value_name = "FILE")]
    pub tle: PathBuf,
    /// Only these satellites: a name (as in the file, case ignored) or a NORAD number. Give
    /// it more than once for several; default: every element set in the file.
    #[arg(long, value_name = "NAME|NORAD")]
    pub satellite: Vec<String>,
    /// The station: a catalogue city (its height from the catalogue) or LAT,LON[,H] in
    /// geodetic degrees and metres above the WGS84 ellipsoid (a leading minus is a
    /// coordinate, not a flag).
    #[arg(long, value_name = "STATION", allow_hyphen_values = true)]
    pub station: String,
    /// The window's start, UTC (2026-12-25T12:00:00Z, 2026-12-25 12:00:00 or 2026-12-25).
    /// Default: the first element set's epoch.
    #[arg(long, value_name = "UTC")]
    pub from: Option<String>,
    /// The window's length, hours.
    #[arg(long, default_value_t = 24.0, value_name = "H")]
    pub hours: f64,
    /// The elevation a pass must exceed, degrees.
    #[arg(long, default_value_t = 10.0, value_name = "DEG")]
    pub min_elevation_deg: f64,
    /// The search's coarse step, s: a pass above the minimum elevation for less than this
    /// may be missed.
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub step_s: f64,
    /// SGP4: afspc (compatibility with the AFSPC's code, which fits the element sets) or
    /// improved (Vallado et al. 2006).
    #[arg(long, value_enum, default_value_t = ModeArg::Afspc)]
    pub mode: ModeArg,
    /// An IERS finals file (finals2000A.all or .daily) for polar motion and UT1 - UTC.
    #[arg(long, value_name = "FILE")]
    pub eop: Option<PathBuf>,
    /// Output: a table, or JSON with one object per pass on its own line.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// SGP4's mode, on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModeArg {
    /// AFSPC compatibility mode.
    Afspc,
    /// Vallado et al.'s improved mode.
    Improved,
}

/// One pass, as `--format json` prints it.
#[derive(Debug, Serialize)]
struct PassRow {
    satellite: String,
    norad_id: u64,
    station: String,
    aos_utc: String,
    tca_utc: String,
    los_utc: String,
    duration_s: f64,
    max_elevation_deg: f64,
    max_elevation_utc: String,
    min_range_m: f64,
    zero_range_rate_utc: String,
    /// The pass was under way at the window's start or still is at its end: AOS or LOS is
    /// the window's edge.
    clipped: bool,
    /// Days between the element set's epoch and the pass (SGP4's error grows with it).
    element_age_days: f64,
}

/// `x` to `digits` decimals (the JSON's precision: ms, mm, micro-degrees).
fn round(x: f64, digits: i32) -> f64 {
    let k = 10f64.powi(digits);
    (x * k).round() / k
}

/// Days from an element set's epoch beyond which the prediction is a rough one.
const STALE_DAYS: f64 = 14.0;

pub fn run(a: Args) -> Result<()> {
    let text = std::fs::read_to_string(&a.tle)
        .with_context(|| format!("read the element sets {}", a.tle.display()))?;
    let all = parse_elements(&text).with_context(|| a.tle.display().to_string())?;
    let wanted = |e: &Elements| {
        a.satellite.is_empty()
            || a.satellite.iter().any(|s| {
                s.trim().parse::<u64>().ok() == Some(e.norad_id)
                    || e.object_name
                        .as_deref()
                        .is_some_and(|n| n.trim().eq_ignore_ascii_case(s.trim()))
            })
    };
    let chosen: Vec<&Elements> = all.iter().filter(|e| wanted(e)).collect();
    if chosen.is_empty() {
        bail!(
            "no element set in {} is {:?} (it holds {} sets; give a name or a NORAD number)",
            a.tle.display(),
            a.satellite,
            all.len()
        );
    }
    let mode = match a.mode {
        ModeArg::Afspc => Sgp4Mode::Afspc,
        ModeArg::Improved => Sgp4Mode::Improved,
    };
    let sats = chosen
        .iter()
        .map(|e| Sgp4Sat::new(e, mode))
        .collect::<Result<Vec<_>, _>>()?;
    let station = GeodeticStation::parse(&a.station)?;
    let eop = match &a.eop {
        Some(p) => {
            let t = std::fs::read_to_string(p)
                .with_context(|| format!("read the EOP file {}", p.display()))?;
            Eop::parse_finals(&t).with_context(|| p.display().to_string())?
        }
        None => Eop::zero(),
    };
    let from = match &a.from {
        Some(t) => parse_utc(t).context("--from")?,
        None => sats[0].epoch,
    };
    let search = PassSearch {
        from,
        duration_s: a.hours * 3600.0,
        min_elevation_deg: a.min_elevation_deg,
        step_s: a.step_s,
    };
    let mut rows = Vec::new();
    for sat in &sats {
        let age = ((from - sat.epoch).to_seconds() / 86_400.0).abs();
        if age > STALE_DAYS {
            eprintln!(
                "skyclock passes: note: {}'s element set is {age:.0} days from the window; SGP4's \
                 error grows by about a kilometre a day, so these times are rough",
                sat.name
            );
        }
        for p in find_passes(sat, &station, &search, &eop)? {
            rows.push(PassRow {
                satellite: p.satellite.clone(),
                norad_id: sat.norad_id,
                station: station.name.clone(),
                aos_utc: format_utc(p.aos),
                tca_utc: format_utc(p.tca),
                los_utc: format_utc(p.los),
                duration_s: round((p.los - p.aos).to_seconds(), 3),
                max_elevation_deg: round(p.max_elevation_deg, 6),
                max_elevation_utc: format_utc(p.max_elevation_at),
                min_range_m: round(p.min_range_m, 3),
                zero_range_rate_utc: format_utc(p.zero_range_rate),
                clipped: p.clipped,
                element_age_days: round((p.tca - sat.epoch).to_seconds() / 86_400.0, 6),
            });
        }
    }
    rows.sort_by(|x, y| x.aos_utc.cmp(&y.aos_utc));
    match a.format {
        Format::Json => {
            for r in &rows {
                println!("{}", serde_json::to_string(r)?);
            }
        }
        Format::Table => {
            println!(
                "passes over {} ({:.4} deg, {:.4} deg, {:.0} m) from {} for {} h above {} deg: {}",
                station.name,
                station.lat_deg,
                station.lon_deg,
                station.height_m,
                format_utc(from),
                a.hours,
                a.min_elevation_deg,
                rows.len()
            );
            println!(
                "{:<24} {:<24} {:<24} {:<24} {:>7} {:>10} {:>13}",
                "satellite",
                "AOS (UTC)",
                "TCA (UTC)",
                "LOS (UTC)",
                "dur s",
                "max el deg",
                "min range km"
            );
            for r in &rows {
                println!(
                    "{:<24} {:<24} {:<24} {:<24} {:>7.0} {:>10.2} {:>13.1}{}",
                    r.satellite,
                    r.aos_utc,
                    r.tca_utc,
                    r.los_utc,
                    r.duration_s,
                    r.max_elevation_deg,
                    r.min_range_m / 1e3,
                    if r.clipped {
                        "  (clipped by the window)"
                    } else {
                        ""
                    }
                );
            }
        }
    }
    Ok(())
}
