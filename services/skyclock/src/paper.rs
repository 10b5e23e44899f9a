//! `skyclock paper`: the paper's tables next to skyclock's computed values.
//!
//! The reference column holds the values of docs/model.md section 6 (from
//! arXiv:2311.11155), and nothing else: every skyclock number is computed from the model.

use anyhow::Result;
use skyclock_sky::{Holdover, Mode, Scenario, Station, WindowKind};

use crate::common::{self, Bar};
use crate::fom::{self, FomRow};

/// Flags of `skyclock paper`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Holdover window: centered (the paper's) or causal.
    #[arg(long, value_enum, default_value_t = common::WindowArg::Centered)]
    pub window: common::WindowArg,
}

/// A cell of the paper's tables: `None` is "invis".
type Reference = Option<(Option<f64>, f64, f64)>;

/// Tolerances of model.md section 6.
const TOL_PRECISION: f64 = 0.1;
const TOL_GAP_MIN: f64 = 10.0;
const TOL_FRACTION_PCT: f64 = 2.0;

/// Whether a computed row agrees with a reference within the tolerances.
fn agrees(row: &FomRow, reference: &Reference) -> bool {
    match reference {
        None => !row.visible,
        Some((p, gap, frac)) => {
            let p_ok = match (p, row.avg_precision) {
                (Some(p), Some(q)) => (p - q).abs() <= TOL_PRECISION,
                (None, _) => true,
                _ => false,
            };
            let gap_ok = row
                .largest_gap_min
                .is_some_and(|g| (g - gap).abs() <= TOL_GAP_MIN);
            let frac_ok = row
                .connected_fraction_pct
                .is_some_and(|f| (f - frac).abs() <= TOL_FRACTION_PCT);
            row.visible && p_ok && gap_ok && frac_ok
        }
    }
}

fn cell(row: &FomRow, with_precision: bool) -> String {
    if !row.visible {
        return "invis".into();
    }
    let gap = common::opt(row.largest_gap_min, 0, "n/a");
    let frac = common::opt(row.connected_fraction_pct, 0, "n/a");
    if with_precision {
        format!(
            "{} / {gap} / {frac}",
            common::opt(row.avg_precision, 2, "n/a")
        )
    } else {
        format!("{gap} / {frac}")
    }
}

fn reference_cell(r: &Reference) -> String {
    match r {
        None => "invis".into(),
        Some((Some(p), g, f)) => format!("{p:.2} / {g:.0} / {f:.0}"),
        Some((None, g, f)) => format!("{g:.0} / {f:.0}"),
    }
}

fn verdict(row: &FomRow, r: &Reference) -> &'static str {
    if agrees(row, r) {
        "ok"
    } else {
        "DIFFERS"
    }
}

fn stations(s: &Scenario, names: &[&str]) -> Result<Vec<Station>> {
    names
        .iter()
        .map(|n| Station::parse(n, s).map_err(anyhow::Error::from))
        .collect()
}

/// Runs `skyclock paper`.
pub fn run(a: Args) -> Result<()> {
    let kind = a.window.kind();
    let mut differs = 0usize;

    // Table 1: one orbit of 10 satellites.
    let single = common::load_scenario("single-orbit")?;
    let day = fom::analyse(
        &single,
        stations(
            &single,
            &["New York", "Montreal", "Port-au-Prince", "Puerto Montt"],
        )?,
    );
    println!(
        "Single orbit of 10 satellites at 500 km, {} window",
        kind.name()
    );
    println!("cells: average precision / largest gap (min) / connected fraction (%)");
    println!(
        "{:<26} {:>5}  {:<22} {:<22} {:<22} {:<22}",
        "pair", "tau", "disconnected", "paper", "intra-orbit", "paper"
    );
    let montreal: [(f64, Reference, Reference); 4] = [
        (0.0, None, None),
        (
            2.0,
            Some((Some(9.99), 494.0, 8.0)),
            Some((Some(9.99), 494.0, 8.0)),
        ),
        (
            5.0,
            Some((Some(10.67), 491.0, 18.0)),
            Some((Some(10.67), 491.0, 18.0)),
        ),
        (
            10.0,
            Some((Some(11.07), 486.0, 33.0)),
            Some((Some(11.17), 486.0, 33.0)),
        ),
    ];
    let bar = Bar::new(24, "Table 1");
    for (pair, name) in [
        (1usize, "Montreal"),
        (2, "Port-au-Prince"),
        (3, "Puerto Montt"),
    ] {
        for (tau_min, ref_disc, ref_intra) in &montreal {
            let h = Holdover::new(tau_min * 60.0, kind)?;
            let d = &fom::rows(&day, h, Mode::Disconnected, &[(0, pair)], &bar)[0];
            let i = &fom::rows(&day, h, Mode::IntraOrbit, &[(0, pair)], &bar)[0];
            let label = format!("New York - {name}");
            if pair == 1 && kind == WindowKind::Centered {
                differs += usize::from(!agrees(d, ref_disc)) + usize::from(!agrees(i, ref_intra));
                println!(
                    "{label:<26} {tau_min:>5}  {:<22} {:<22} {:<22} {:<22}",
                    format!("{} {}", cell(d, true), verdict(d, ref_disc)),
                    reference_cell(ref_disc),
                    format!("{} {}", cell(i, true), verdict(i, ref_intra)),
                    reference_cell(ref_intra),
                );
            } else {
                println!(
                    "{label:<26} {tau_min:>5}  {:<22} {:<22} {:<22} {:<22}",
                    cell(d, true),
                    "",
                    cell(i, true),
                    ""
                );
            }
        }
    }
    drop(bar);

    // Table 2: five orbits of 10, tau = 10 min.
    let master = common::load_scenario("master-clock")?;
    let cities = [
        "New York",
        "Salt Lake City",
        "Madrid",
        "Beijing",
        "Seattle",
        "London",
        "Rio Grande",
        "New Delhi",
        "Cape Town",
        "Sydney",
    ];
    let day = fom::analyse(&master, stations(&master, &cities)?);
    let h = Holdover::new(600.0, kind)?;
    println!();
    println!(
        "Five orbits of 10 satellites, tau = 10 min, {} window",
        kind.name()
    );
    println!("cells: largest gap (min) / connected fraction (%)");
    println!(
        "{:<26} {:<14} {:<10} {:<14} {:<10} {:<14}",
        "pair", "intra-orbit", "paper", "master clock", "paper", "computed"
    );
    let table2: [(usize, &str, Reference, Reference); 3] = [
        (
            1,
            "Salt Lake City",
            Some((None, 65.0, 60.0)),
            Some((None, 0.0, 100.0)),
        ),
        (2, "Madrid", None, Some((None, 0.0, 100.0))),
        (
            3,
            "Beijing",
            Some((None, 0.0, 100.0)),
            Some((None, 0.0, 100.0)),
        ),
    ];
    let bar = Bar::new(9, "Table 2");
    for (pair, name, ref_intra, ref_master) in &table2 {
        let p = [(0usize, *pair)];
        let i = &fom::rows(&day, h, Mode::IntraOrbit, &p, &bar)[0];
        let m = &fom::rows(&day, h, Mode::MasterClock, &p, &bar)[0];
        let c = &fom::rows(&day, h, Mode::Computed, &p, &bar)[0];
        let check = kind == WindowKind::Centered;
        if check {
            differs += usize::from(!agrees(i, ref_intra)) + usize::from(!agrees(m, ref_master));
        }
        println!(
            "{:<26} {:<14} {:<10} {:<14} {:<10} {:<14}",
            format!("New York - {name}"),
            format!(
                "{} {}",
                cell(i, false),
                if check { verdict(i, ref_intra) } else { "" }
            ),
            reference_cell(ref_intra),
            format!(
                "{} {}",
                cell(m, false),
                if check { verdict(m, ref_master) } else { "" }
            ),
            reference_cell(ref_master),
            cell(c, false),
        );
    }
    drop(bar);

    // The six cities: every pair syncs below 1 ns all day in the master clock.
    let six: Vec<(usize, usize)> = (4..10)
        .flat_map(|i| (i + 1..10).map(move |j| (i, j)))
        .collect();
    let bar = Bar::new(2 * six.len() as u64, "six cities");
    let m = fom::rows(&day, h, Mode::MasterClock, &six, &bar);
    let c = fom::rows(&day, h, Mode::Computed, &six, &bar);
    drop(bar);
    let worst = |rows: &[FomRow]| {
        rows.iter()
            .min_by(|x, y| {
                x.connected_fraction_pct
                    .unwrap_or(0.0)
                    .total_cmp(&y.connected_fraction_pct.unwrap_or(0.0))
            })
            .cloned()
    };
    println!();
    println!(
        "Seattle, London, Rio Grande, New Delhi, Cape Town, Sydney: all 15 pairs, tau = 10 min"
    );
    for (label, rows) in [("master clock", &m), ("computed", &c)] {
        if let Some(w) = worst(rows) {
            let ok = w.connected_fraction_pct.unwrap_or(0.0) >= 100.0 - TOL_FRACTION_PCT;
            if label == "master clock" && kind == WindowKind::Centered {
                differs += usize::from(!ok);
            }
            println!(
                "  {label:<13} worst pair {} - {}: {} % connected, largest gap {} min (paper: 100 % for every pair{})",
                w.pair[0],
                w.pair[1],
                common::opt(w.connected_fraction_pct, 1, "n/a"),
                common::opt(w.largest_gap_min, 1, "n/a"),
                if label == "master clock" { if ok { ", ok" } else { ", DIFFERS" } } else { "" }
            );
        }
    }

    // The computed master clock: how the orbits sync with each other.
    println!();
    println!("Computed inter-orbit links (conjugate satellites of neighbouring orbits)");
    println!("paper: sub-ns peaks about every 4.5 min; continuous master clock for tau >= 5 min");
    for tau_min in [2.0, 5.0, 10.0] {
        let r = day.inter_orbit_report(Holdover::new(tau_min * 60.0, kind)?);
        let spacing: Vec<String> = r
            .edges
            .iter()
            .map(|e| common::opt(e.mean_peak_spacing_min, 2, "n/a"))
            .collect();
        println!(
            "  tau {tau_min:>4} min: all 5 orbits in sync {:5.1} % of the day; peak spacing per edge (min): {}",
            r.all_orbits_synced_pct,
            spacing.join(", ")
        );
    }
    println!();
    if kind == WindowKind::Centered {
        if differs == 0 {
            println!("Every reference value is reproduced within model.md's tolerances (precision +-0.1, gap +-10 min, fraction +-2 points).");
        } else {
            println!("{differs} reference cells differ beyond model.md's tolerances.");
            anyhow::bail!("{differs} reference cells differ from the paper");
        }
    }
    Ok(())
}
