//! `skyclock link`: emulate one link at one moment, correlate, and print the truth next to the
//! estimate and the sky model's predicted t_bin.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skyclock_experiments::{run_link, LinkExperiment, LinkOutcome};
use skyclock_sky::{Link, SatId, Station};

use crate::common::{self, Format};

/// Flags of `skyclock link`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  skyclock link --scenario single-orbit --station \"New York\" \
    --sat 0:3 --at-s 16000 --acq-ms 5\n  skyclock link --scenario realistic --station \"New York\" \
    --sat 0:3 --at-s 15850 --acq-ms 20 --no-nonreciprocity-correction --format json\n\n\
    Defaults are the default link workload: R = 1e7 pairs/s per source, background 1e5/s and \
    500 dark counts/s per detector, 350 ps jitter, 1 ps tags, 50 ns dead time, the scenario's \
    geometry and light-time model."
)]
pub struct Args {
    /// Built-in scenario (single-orbit, master-clock, realistic) or a TOML scenario file.
    #[arg(long, default_value = "single-orbit")]
    pub scenario: String,
    /// Ground station (party A): catalogue name or LAT,LON in degrees (a leading minus is a
    /// coordinate, not a flag).
    #[arg(long, default_value = "New York", allow_hyphen_values = true)]
    pub station: String,
    /// Satellite (party B), M:K (orbit from 0, satellite from 1).
    #[arg(long, default_value = "0:3")]
    pub sat: String,
    /// Start of the acquisition, s after the scenario epoch (true time).
    #[arg(long, default_value_t = 16_000.0, value_name = "S")]
    pub at_s: f64,
    /// The same instant as UTC (2026-12-25T12:00:00Z, 2026-12-25 12:00:00), instead of
    /// --at-s: seconds after the scenario's `time.epoch_utc` (elapsed, leap seconds counted).
    #[arg(long, value_name = "UTC", conflicts_with = "at_s")]
    pub at: Option<String>,
    /// Acquisition length on B's clock, ms. Short windows on the weak uplink may not reach a
    /// significant peak; the status then says so.
    #[arg(long, default_value_t = 20.0, value_name = "MS")]
    pub acq_ms: f64,
    #[command(flatten)]
    pub inject: common::Injection,
    /// Do not subtract the predicted non-reciprocity (shows the bias it removes).
    #[arg(long)]
    pub no_nonreciprocity_correction: bool,
    /// Seed of the link's photon streams.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output: a readable table, or one JSON object.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// What `--format json` prints.
#[derive(Debug, Serialize)]
struct Json {
    link: String,
    at_s: f64,
    visible: bool,
    status: &'static str,
    reason: Option<&'static str>,
    delta_true_ps: f64,
    delta_est_ps: Option<f64>,
    error_ps: Option<f64>,
    sigma_ps: Option<f64>,
    significance: f64,
    coincidences: Option<u64>,
    accidentals: Option<f64>,
    freq_offset_true: f64,
    freq_offset_est: Option<f64>,
    range_rate_true_mps: f64,
    range_rate_est_mps: Option<f64>,
    nonreciprocity_true_ps: f64,
    nonreciprocity_applied_ps: f64,
    predicted_tbin_ps: Option<f64>,
    tags: [usize; 4],
}

/// Runs `skyclock link`.
pub fn run(a: Args) -> Result<()> {
    let scenario = common::load_scenario(&a.scenario)?;
    let a = Args {
        at_s: scenario
            .time
            .resolve_at_s(a.at_s, a.at.as_deref())
            .context("--at")?,
        ..a
    };
    let station = Station::parse(&a.station, &scenario)?;
    let c = skyclock_sky::Constellation::new(&scenario);
    let sat = c.check(SatId::parse(&a.sat)?)?;
    let range_ps = a.inject.offset_range_ps()?;
    if !(a.at_s.is_finite() && a.at_s * 1e12 > range_ps) {
        bail!(
            "--at-s {} must leave room for the offset search range before it ({} ms)",
            a.at_s,
            a.inject.offset_range_ms
        );
    }
    let link = Link::Ground { station, sat };
    let name = link.name();
    let mut exp = LinkExperiment::new(&scenario, link, a.at_s, a.acq_ms * 1e-3, a.seed);
    exp.config.b.clock.offset_ps = a.inject.delta_ps;
    exp.config.b.clock.freq_offset = a.inject.freq_offset;
    exp.params.offset_range_ps = range_ps;
    exp.use_range_rate_prior = !a.inject.no_prior;
    if a.no_nonreciprocity_correction {
        exp.nonreciprocity_correction = Some(false);
    }
    let r = run_link(&exp)?;
    let t = &r.truth;
    let predicted_tbin_ps = r
        .predicted
        .t_bin_s
        .is_finite()
        .then_some(r.predicted.t_bin_s * 1e12);
    let (status, reason, sol, sig, coinc, acc) = match r.outcome {
        LinkOutcome::Locked {
            solution,
            significance,
            coincidences,
            accidentals,
            ..
        } => (
            "locked",
            None,
            Some(solution),
            significance,
            Some(coincidences),
            Some(accidentals),
        ),
        LinkOutcome::Failed {
            reason,
            significance,
        } => (
            "failed",
            Some(reason.code()),
            None,
            significance,
            None,
            None,
        ),
    };
    let j = Json {
        link: name.clone(),
        at_s: a.at_s,
        visible: r.predicted.visible,
        status,
        reason,
        delta_true_ps: t.delta_ps,
        delta_est_ps: sol.map(|s| s.delta_ps),
        error_ps: sol.map(|s| s.delta_ps - t.delta_ps),
        sigma_ps: sol.map(|s| s.sigma_ps),
        significance: sig,
        coincidences: coinc,
        accidentals: acc,
        freq_offset_true: a.inject.freq_offset,
        freq_offset_est: sol.map(|s| s.freq_offset),
        range_rate_true_mps: t.range_rate_mps,
        range_rate_est_mps: sol.map(|s| s.range_rate_mps),
        nonreciprocity_true_ps: t.nonreciprocity_ps,
        nonreciprocity_applied_ps: r.nonreciprocity_applied_ps,
        predicted_tbin_ps,
        tags: r.tags,
    };
    match a.format {
        Format::Json => println!("{}", serde_json::to_string(&j)?),
        Format::Table => {
            println!(
                "link {name}, {} at t = {} s, {} ms acquisition ({} scenario)",
                if j.visible { "visible" } else { "not visible" },
                a.at_s,
                a.acq_ms,
                scenario.name
            );
            println!(
                "tags: A local {}, A remote {}, B local {}, B remote {}",
                r.tags[0], r.tags[1], r.tags[2], r.tags[3]
            );
            println!("{:<26} {:>18} {:>18}", "", "truth", "estimate");
            let o = |v: Option<f64>, d: usize| common::opt(v, d, "-");
            println!(
                "{:<26} {:>18.3} {:>18}",
                "delta / ps",
                t.delta_ps,
                o(j.delta_est_ps, 3)
            );
            println!("{:<26} {:>18} {:>18}", "error / ps", "", o(j.error_ps, 3));
            println!("{:<26} {:>18} {:>18}", "sigma / ps", "", o(j.sigma_ps, 3));
            println!(
                "{:<26} {:>18.3e} {:>18}",
                "freq offset",
                a.inject.freq_offset,
                j.freq_offset_est.map_or("-".into(), |v| format!("{v:.3e}"))
            );
            println!(
                "{:<26} {:>18.3} {:>18}",
                "range rate / (m/s)",
                t.range_rate_mps,
                o(j.range_rate_est_mps, 3)
            );
            println!(
                "{:<26} {:>18.3} {:>18.3}",
                "non-reciprocity / ps", t.nonreciprocity_ps, r.nonreciprocity_applied_ps
            );
            println!("{:<26} {:>18} {:>18.1}", "significance", "", sig);
            println!(
                "{:<26} {:>18} {:>18}",
                "coincidences",
                "",
                coinc.map_or("-".into(), |c| c.to_string())
            );
            println!(
                "{:<26} {:>18} {:>18}",
                "predicted t_bin / ps",
                o(predicted_tbin_ps, 1),
                ""
            );
            println!(
                "status: {status}{}",
                reason.map_or(String::new(), |r| format!(" ({r})"))
            );
        }
    }
    Ok(())
}
