//! `skyclock trace`: the sync trace of a station pair (model.md section 4).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use skyclock_sky::link::precision;
use skyclock_sky::{figures_of_merit, Mode};

use crate::common::{self, Bar, ModeArg, WindowArg};
use crate::fom;
use crate::plot;

/// Flags of `skyclock trace`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  skyclock trace --scenario single-orbit --pair \"New York\" \
    --pair Montreal --holdover-min 10\n  skyclock trace --scenario master-clock --pair \"New York\" \
    --pair Madrid --mode master-clock --mode computed --out-dir out"
)]
pub struct Args {
    /// Built-in scenario (single-orbit, master-clock, realistic) or a TOML scenario file.
    #[arg(long, default_value = "single-orbit")]
    pub scenario: String,
    /// A station of the pair: catalogue name or LAT,LON in degrees (a leading minus is a
    /// coordinate, not a flag). Give it twice, for two different stations.
    #[arg(
        long = "pair",
        value_name = "STATION",
        required = true,
        num_args = 1,
        allow_hyphen_values = true
    )]
    pub pair: Vec<String>,
    /// Satellite clock holdover tau, minutes.
    #[arg(long, default_value_t = 10.0, value_name = "MIN")]
    pub holdover_min: f64,
    /// Modes to trace (repeat the flag); default: all four.
    #[arg(long, value_enum)]
    pub mode: Vec<ModeArg>,
    /// Holdover window: centered (the paper's) or causal (live).
    #[arg(long, value_enum, default_value_t = WindowArg::Centered)]
    pub window: WindowArg,
    /// Directory for trace-<a>-<b>.csv and .png.
    #[arg(long, default_value = "out", value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// Runs `skyclock trace`.
pub fn run(a: Args) -> Result<()> {
    let scenario = common::load_scenario(&a.scenario)?;
    let holdover = common::holdover(a.holdover_min, a.window)?;
    let modes: Vec<Mode> = if a.mode.is_empty() {
        Mode::ALL.to_vec()
    } else {
        a.mode.iter().map(|m| m.mode()).collect()
    };
    let stations = common::parse_pair(&a.pair, &scenario, "")?;
    let names = [stations[0].name.clone(), stations[1].name.clone()];
    let day = fom::analyse(&scenario, stations);
    let bar = Bar::new(modes.len() as u64, "pair traces");
    let traces: Vec<Vec<f32>> = modes
        .iter()
        .map(|&m| day.pair_traces(holdover, m, &[(0, 1)], &bar).remove(0))
        .collect();
    drop(bar);

    let stem = format!(
        "trace-{}-{}",
        common::slug(&names[0]),
        common::slug(&names[1])
    );
    let csv_path = common::out_path(&a.out_dir, &format!("{stem}.csv"))?;
    let mut csv = String::from("time_s");
    for m in &modes {
        write!(csv, ",precision_{}", m.name().replace('-', "_"))?;
    }
    csv.push('\n');
    for t in 0..day.steps {
        write!(csv, "{}", scenario.time.time_s(t))?;
        for tr in &traces {
            let v = tr[t] as f64;
            if v.is_finite() {
                write!(csv, ",{:.4}", precision(v))?;
            } else {
                csv.push(',');
            }
        }
        csv.push('\n');
    }
    std::fs::write(&csv_path, csv)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;

    let png_path = common::out_path(&a.out_dir, &format!("{stem}.png"))?;
    let time_h: Vec<f64> = (0..day.steps)
        .map(|t| scenario.time.time_s(t) / 3600.0)
        .collect();
    let series: Vec<plot::Series> = modes
        .iter()
        .zip(&traces)
        .map(|(m, tr)| plot::Series {
            label: m.name().to_string(),
            precision: tr.iter().map(|v| precision(*v as f64)).collect(),
        })
        .collect();
    let title = format!(
        "{} - {}, {}, tau = {} min ({} window)",
        names[0],
        names[1],
        scenario.name,
        a.holdover_min,
        holdover.kind.name()
    );
    plot::trace_png(&png_path, &title, &time_h, &series)?;

    println!("{title}");
    println!(
        "{:<14} {:>14} {:>16} {:>14}",
        "mode", "avg precision", "largest gap/min", "connected/%"
    );
    for (m, tr) in modes.iter().zip(&traces) {
        let f = figures_of_merit(tr, day.step_s);
        if !f.visible {
            println!("{:<14} {:>14}", m.name(), "invis");
            continue;
        }
        println!(
            "{:<14} {:>14} {:>16} {:>14}",
            m.name(),
            common::opt(f.avg_precision, 2, "n/a"),
            common::opt(f.largest_gap_min, 1, "n/a"),
            common::opt(f.connected_fraction_pct, 1, "n/a"),
        );
    }
    if modes.contains(&Mode::Computed) && !day.inter_orbit.is_empty() {
        let r = day.inter_orbit_report(holdover);
        println!(
            "computed mode: all orbits in sync {:.1} % of the time; per inter-orbit edge:",
            r.all_orbits_synced_pct
        );
        for e in &r.edges {
            println!(
                "  orbits {}-{}{}: {} sub-ns peaks, every {} min, raw sub-ns {:.1} %, in sync with holdover {:.1} %, busiest link {}",
                e.orbits.0,
                e.orbits.1,
                if e.seam { " (seam)" } else { "" },
                e.sub_ns_peaks,
                common::opt(e.mean_peak_spacing_min, 2, "n/a"),
                e.sub_ns_fraction_pct,
                e.synced_fraction_pct,
                e.busiest_link.map_or("none".to_string(), |(a, b)| format!("{a}~{b}")),
            );
        }
    }
    println!("wrote {} and {}", csv_path.display(), png_path.display());
    Ok(())
}
