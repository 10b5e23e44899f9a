//! `skyclock shadow`: precision shadows at one instant (model.md section 4).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use skyclock_sky::link::precision;
use skyclock_sky::shadow::{shadow, ShadowRequest};

use crate::common::{self, ModeArg, WindowArg};
use crate::plot;

/// Flags of `skyclock shadow`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  skyclock shadow --scenario master-clock --at-s 16000 \
    --holdover-min 10 --mode intra-orbit\n  skyclock shadow --scenario single-orbit --at-s 0 \
    --mode disconnected --threshold-ns 0.1 --resolution-deg 0.5"
)]
pub struct Args {
    /// Built-in scenario (single-orbit, master-clock, realistic) or a TOML scenario file.
    #[arg(long, default_value = "single-orbit")]
    pub scenario: String,
    /// The instant t, seconds after the scenario epoch.
    #[arg(long, default_value_t = 0.0, value_name = "S")]
    pub at_s: f64,
    /// The same instant as UTC (2026-12-25T12:00:00Z, 2026-12-25 12:00:00), instead of
    /// --at-s: seconds after the scenario's `time.epoch_utc` (elapsed, leap seconds counted).
    #[arg(long, value_name = "UTC", conflicts_with = "at_s")]
    pub at: Option<String>,
    /// Satellite clock holdover tau, minutes.
    #[arg(long, default_value_t = 10.0, value_name = "MIN")]
    pub holdover_min: f64,
    /// Holdover window: centered (the paper's) or causal (live).
    #[arg(long, value_enum, default_value_t = WindowArg::Centered)]
    pub window: WindowArg,
    /// Precision threshold, ns (1 is the paper's).
    #[arg(long, default_value_t = 1.0, value_name = "NS")]
    pub threshold_ns: f64,
    /// Shadows of single satellites (disconnected), orbits (intra-orbit), the constellation
    /// (master-clock), or of the orbits joined by computed inter-orbit links (computed).
    #[arg(long, value_enum, default_value_t = ModeArg::IntraOrbit)]
    pub mode: ModeArg,
    /// Grid cell size, degrees of latitude and longitude.
    #[arg(long, default_value_t = 1.0, value_name = "DEG")]
    pub resolution_deg: f64,
    /// Directory for shadow-<scenario>-<t>.csv and .png.
    #[arg(long, default_value = "out", value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// Runs `skyclock shadow`.
pub fn run(a: Args) -> Result<()> {
    let scenario = common::load_scenario(&a.scenario)?;
    let a = Args {
        at_s: scenario
            .time
            .resolve_at_s(a.at_s, a.at.as_deref())
            .context("--at")?,
        ..a
    };
    if !(a.threshold_ns.is_finite() && a.threshold_ns > 0.0) {
        anyhow::bail!(
            "--threshold-ns {} must be a positive number of ns",
            a.threshold_ns
        );
    }
    if !a.at_s.is_finite() {
        anyhow::bail!("--at-s {} must be a finite number of seconds", a.at_s);
    }
    let req = ShadowRequest {
        t_s: a.at_s,
        holdover: common::holdover(a.holdover_min, a.window)?,
        threshold_s: a.threshold_ns * 1e-9,
        mode: a.mode.mode(),
        resolution_deg: a.resolution_deg,
    };
    let spinner = common::Spinner::new("computing shadows");
    let grid = shadow(&scenario, req)?;
    spinner.finish();

    let stem = format!("shadow-{}-{}s", common::slug(&scenario.name), a.at_s);
    let csv_path = common::out_path(&a.out_dir, &format!("{stem}.csv"))?;
    let mut csv = String::from("lat_deg,lon_deg,best_t_bin_s,precision,group,covering\n");
    let nlon = grid.lon_deg.len();
    for (cell, v) in grid.best_t_bin_s.iter().enumerate() {
        let (lat, lon) = (grid.lat_deg[cell / nlon], grid.lon_deg[cell % nlon]);
        let group =
            grid.group[cell].map_or(String::new(), |g| grid.group_names[g as usize].clone());
        if v.is_finite() {
            writeln!(
                csv,
                "{lat},{lon},{v:e},{:.4},{group},{}",
                precision(*v as f64),
                grid.covering[cell]
            )?;
        } else {
            writeln!(csv, "{lat},{lon},,,{group},{}", grid.covering[cell])?;
        }
    }
    std::fs::write(&csv_path, csv)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;

    let stations: Vec<(String, f64, f64)> = skyclock_sky::Station::from_scenario(&scenario)
        .iter()
        .map(|s| {
            (
                s.name.clone(),
                s.lat_rad.to_degrees(),
                s.lon_rad.to_degrees(),
            )
        })
        .collect();
    let title = format!(
        "{} shadows below {} ns at t = {} s, {}, tau = {} min ({} window)",
        req.mode.name(),
        a.threshold_ns,
        a.at_s,
        scenario.name,
        a.holdover_min,
        req.holdover.kind.name()
    );
    let map = plot::ShadowMap {
        title: title.clone(),
        resolution_deg: grid.request.resolution_deg,
        cells: grid
            .best_t_bin_s
            .iter()
            .enumerate()
            .map(|(cell, v)| plot::ShadowCell {
                lat_deg: grid.lat_deg[cell / nlon],
                lon_deg: grid.lon_deg[cell % nlon],
                group: grid.group[cell].map(|g| g as usize),
                precision: precision(*v as f64),
            })
            .collect(),
        subpoints: grid
            .subpoints
            .iter()
            .zip(&grid.group_of_sat)
            .map(|((id, lat, lon), g)| plot::SubPoint {
                lat_deg: *lat,
                lon_deg: *lon,
                label: id.to_string(),
                group: *g as usize,
            })
            .collect(),
        stations,
        group_names: grid.group_names.clone(),
    };
    let png_path = common::out_path(&a.out_dir, &format!("{stem}.png"))?;
    plot::shadow_png(&png_path, &map)?;

    // Area on the sphere: cells weighted by cos(latitude).
    let weight = |cell: usize| grid.lat_deg[cell / nlon].to_radians().cos();
    let total: f64 = (0..grid.best_t_bin_s.len()).map(weight).sum();
    let covered: f64 = (0..grid.best_t_bin_s.len())
        .filter(|&c| grid.group[c].is_some())
        .map(weight)
        .sum();
    println!("{title}");
    println!(
        "{} of {} cells ({:.2} % of Earth's surface) can sync below {} ns; {} groups",
        grid.covered_cells(),
        grid.best_t_bin_s.len(),
        100.0 * covered / total,
        a.threshold_ns,
        grid.group_names.len()
    );
    println!("wrote {} and {}", csv_path.display(), png_path.display());
    Ok(())
}
