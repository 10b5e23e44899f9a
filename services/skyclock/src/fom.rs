//! `skyclock fom`: figures of merit of station pairs (model.md section 5).

use anyhow::{bail, Result};
use serde::Serialize;
use skyclock_sky::{figures_of_merit, DayAnalysis, Holdover, Mode, Progress};

use crate::common::{self, Bar, Format, ModeArg, WindowArg};

/// Flags of `skyclock fom`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  skyclock fom --scenario single-orbit --pair \"New York\" \
    --pair \"Puerto Montt\" --holdover-min 5 --mode intra-orbit --format json\n  \
    skyclock fom --scenario master-clock --all-pairs --mode computed"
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
        num_args = 1,
        allow_hyphen_values = true
    )]
    pub pair: Vec<String>,
    /// Every pair of the scenario's stations instead of --pair.
    #[arg(long, conflicts_with = "pair")]
    pub all_pairs: bool,
    /// Satellite clock holdover tau, minutes (the window of model.md section 4).
    #[arg(long, default_value_t = 10.0, value_name = "MIN")]
    pub holdover_min: f64,
    /// How satellites share clocks.
    #[arg(long, value_enum, default_value_t = ModeArg::IntraOrbit)]
    pub mode: ModeArg,
    /// Holdover window: centered (the paper's) or causal (live).
    #[arg(long, value_enum, default_value_t = WindowArg::Centered)]
    pub window: WindowArg,
    /// Output: a readable table, or JSON (one object; an array with --all-pairs).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// One pair's figures, as `--format json` prints them.
#[derive(Debug, Clone, Serialize)]
pub struct FomRow {
    /// The two stations, in the catalogue's spelling.
    pub pair: [String; 2],
    /// The mode's name.
    pub mode: &'static str,
    /// Holdover tau, minutes.
    pub holdover_min: f64,
    /// `centered` or `causal`.
    pub window: &'static str,
    /// False for "invis".
    pub visible: bool,
    /// Mean precision P over events (or over steps below 10 us without events).
    pub avg_precision: Option<f64>,
    /// Longest spacing between sub-ns events, minutes; null below two events (the table's n/a).
    pub largest_gap_min: Option<f64>,
    /// Share of the day with sub-ns sync, %.
    pub connected_fraction_pct: Option<f64>,
    /// Number of sub-ns steps.
    pub events: usize,
    /// The scenario's name.
    pub scenario: String,
}

/// Figures of merit of `pairs` (station indices of `day`) in one mode.
pub fn rows(
    day: &DayAnalysis,
    holdover: Holdover,
    mode: Mode,
    pairs: &[(usize, usize)],
    progress: &dyn Progress,
) -> Vec<FomRow> {
    let traces = day.pair_traces(holdover, mode, pairs, progress);
    pairs
        .iter()
        .zip(traces)
        .map(|(&(a, b), tr)| {
            let f = figures_of_merit(&tr, day.step_s);
            FomRow {
                pair: [day.stations[a].name.clone(), day.stations[b].name.clone()],
                mode: mode.name(),
                holdover_min: holdover.tau_s / 60.0,
                window: holdover.kind.name(),
                visible: f.visible,
                avg_precision: f.avg_precision,
                largest_gap_min: f.largest_gap_min,
                connected_fraction_pct: f.connected_fraction_pct,
                events: f.events,
                scenario: day.scenario.name.clone(),
            }
        })
        .collect()
}

/// Computes the day's link rows for `stations`, with a progress bar.
pub fn analyse(
    scenario: &skyclock_sky::Scenario,
    stations: Vec<skyclock_sky::Station>,
) -> DayAnalysis {
    let bar = Bar::new(
        DayAnalysis::work_units(scenario, stations.len()),
        "links over the day",
    );
    DayAnalysis::compute(scenario, stations, &bar)
}

/// Runs `skyclock fom`.
pub fn run(a: Args) -> Result<()> {
    let scenario = common::load_scenario(&a.scenario)?;
    let holdover = common::holdover(a.holdover_min, a.window)?;
    let (stations, pairs) = if a.all_pairs {
        let st = skyclock_sky::Station::from_scenario(&scenario);
        let n = st.len();
        let pairs: Vec<(usize, usize)> = (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect();
        (st, pairs)
    } else {
        let stations = common::parse_pair(&a.pair, &scenario, ", or use --all-pairs")?;
        (stations, vec![(0, 1)])
    };
    if pairs.is_empty() {
        bail!("the scenario has fewer than two stations, so it has no pairs");
    }
    let day = analyse(&scenario, stations);
    let bar = Bar::new(pairs.len() as u64, "pair traces");
    let rows = rows(&day, holdover, a.mode.mode(), &pairs, &bar);
    drop(bar);
    match a.format {
        Format::Json if a.all_pairs => println!("{}", serde_json::to_string(&rows)?),
        Format::Json => println!("{}", serde_json::to_string(&rows[0])?),
        Format::Table => print_table(&rows),
    }
    Ok(())
}

/// Prints figure rows as an aligned table.
pub fn print_table(rows: &[FomRow]) {
    if let Some(r) = rows.first() {
        println!(
            "scenario {}, mode {}, holdover {} min ({} window)",
            r.scenario, r.mode, r.holdover_min, r.window
        );
    }
    println!(
        "{:<36} {:>14} {:>16} {:>14} {:>8}",
        "pair", "avg precision", "largest gap/min", "connected/%", "events"
    );
    for r in rows {
        let pair = format!("{} - {}", r.pair[0], r.pair[1]);
        if !r.visible {
            println!("{pair:<36} {:>14}", "invis");
            continue;
        }
        println!(
            "{pair:<36} {:>14} {:>16} {:>14} {:>8}",
            common::opt(r.avg_precision, 2, "n/a"),
            common::opt(r.largest_gap_min, 1, "n/a"),
            common::opt(r.connected_fraction_pct, 1, "n/a"),
            r.events
        );
    }
}
