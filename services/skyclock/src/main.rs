//! `skyclock`: the offline command-line tool over skyclock's libraries.
//!
//! It computes figures of merit, sync traces and precision shadows from the sky model, and
//! prints the paper's tables next to skyclock's values. The work lives in `skyclock-sky`; this
//! binary parses flags, reads scenario files, shows progress and writes CSV, JSON and PNG.

mod calibrate;
mod clock;
mod common;
mod convert;
mod correlate;
mod files;
mod fom;
mod inspect;
mod link;
mod nmin;
mod paper;
mod passes;
mod plot;
mod shadow;
mod trace;

use clap::{Parser, Subcommand};

/// skyclock: quantum clock synchronization from satellites (arXiv:2311.11155), offline tools.
///
/// Scenarios: the built-ins `single-orbit` (1 polar orbit of 10 satellites at 500 km, the paper
/// profile), `master-clock` (5 orbits of 10) and `realistic` (the master clock with atmosphere,
/// a 350 ps jitter floor and exact light times), or a TOML file (see `skyclock scenario`).
/// Stations: a catalogue city (case and punctuation ignored) or `LAT,LON` in degrees.
#[derive(Debug, Parser)]
#[command(name = "skyclock", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Figures of merit of station pairs over the scenario's day (model.md section 5): average
    /// precision, largest gap between sub-ns events (min) and connected fraction (%).
    Fom(fom::Args),
    /// Sync trace of a station pair: precision P = -log10(t_bin / 1 s) per step and mode, as CSV
    /// and a PNG plot with the 1 ns line.
    Trace(trace::Args),
    /// Precision shadows at one instant: the ground cells that can sync below a threshold, as CSV
    /// and a PNG map with the satellites' sub-points.
    Shadow(shadow::Args),
    /// Emulate one ground-to-satellite link at one moment, correlate with no prior on the
    /// offset, and print the truth next to the estimate and the predicted t_bin.
    Link(link::Args),
    /// The paper's N_min measured on emulated photons: acquisition time and precision over an
    /// (eta, v_rad) sweep, with motion compensation off and on, as CSV, JSON and PNG.
    Nmin(nmin::Args),
    /// Calibrate the acquisition estimate against the emulator's truth over whole passes,
    /// span lengths and seeds: the distribution of z = error / sigma (mean, RMS, fraction
    /// beyond 3 sigma) per point and overall, as CSV, JSON and PNG.
    Calibrate(calibrate::Args),
    /// The paper's tables (arXiv:2311.11155 Tables 1 and 2) next to skyclock's computed values.
    Paper(paper::Args),
    /// What a time-tag file (a1, PTU, CSV, native) holds: format, header, channels, event
    /// counts, rates (1/s), duration (s), overflows, markers and gaps.
    Inspect(inspect::Args),
    /// Converts a time-tag file between the native, a1, PTU and CSV formats, keeping every
    /// detection (a1 rounds times to 1/256 ns).
    Convert(convert::Args),
    /// The time offset dt (ps) and frequency offset df between two time-tag files of one
    /// clock pair, such that (TARGET - dt) / (1 + df) lines up with REF.
    Correlate(correlate::Args),
    /// An emulated clock (a datasheet preset): its correction R(t) - t (ps) over true time
    /// (s), or its overlapping Allan deviation next to the preset's nominal curve.
    Clock(clock::Args),
    /// The passes of real satellites (TLE or OMM, SGP4) over a station on the WGS84
    /// ellipsoid: AOS, TCA, LOS, the highest elevation, the least range and the instant of
    /// zero range rate (the best precision), in UTC, as a table or JSON lines.
    Passes(passes::Args),
    /// Prints a scenario as TOML with every field and its value (a starting point for a file).
    Scenario(common::ScenarioArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fom(a) => fom::run(a),
        Command::Trace(a) => trace::run(a),
        Command::Shadow(a) => shadow::run(a),
        Command::Paper(a) => paper::run(a),
        Command::Link(a) => link::run(a),
        Command::Nmin(a) => nmin::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Convert(a) => convert::run(a),
        Command::Correlate(a) => correlate::run(a),
        Command::Clock(a) => clock::run(a),
        Command::Passes(a) => passes::run(a),
        Command::Scenario(a) => common::print_scenario(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyclock: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
