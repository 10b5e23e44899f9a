//! `skyclock correlate`: the time and frequency offset between two time-tag files of one clock
//! pair, with the correlation core's acquisition (`skyclock_correlate::acquire_pair`).

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde::Serialize;
use skyclock_correlate::{acquire_pair, AcquireParams, PairOutcome};
use skyclock_timetags::{Format, FORMAT_HELP};

use crate::common;
use crate::files::{self, channel_list, TagFile};

/// Flags of `skyclock correlate`.
#[derive(Debug, clap::Args)]
#[command(after_help = format!(
    "Examples:\n  skyclock correlate alice.a1 bob.a1\n  skyclock correlate ref.ptu target.ptu \
    --channels 0:1 \\\n      --offset-range-ms 10 --freq-range-ppm 5 --format json\n\n\
    dt and df are such that (TARGET - dt) / (1 + df) lines up with REF, with each file's times \
    in ps from its own tagger's time zero (fpfind's convention): dt is the target's reading at \
    the reference's time zero. The search runs over the target file's whole span. When no \
    peak is found the command exits non-zero with the reason (no_significant_peak, \
    ambiguous_peak, too_few_events, resolution_out_of_range), and the JSON numbers are null. \
    {FORMAT_HELP}"
))]
pub struct Args {
    /// The reference file: the clock the target is mapped onto (fpfind's low-count side).
    #[arg(value_name = "REF")]
    pub reference: PathBuf,
    /// The target file: its times map onto the reference as (TARGET - dt) / (1 + df).
    #[arg(value_name = "TARGET")]
    pub target: PathBuf,
    /// The format of both files: a1, a1-legacy, ptu, native or csv. Default: detected for
    /// each from its magic bytes, then its extension.
    #[arg(long, value_name = "FORMAT")]
    pub from: Option<Format>,
    #[command(flatten)]
    pub read: files::ReadFlags,
    /// The channels of each file to use, REF:TARGET, each side a comma-separated list or
    /// `all`; the channels of a side are merged. `0:1` is REF channel 0 against TARGET
    /// channel 1, `0,1:all` REF channels 0 and 1 against every TARGET channel.
    #[arg(long, value_name = "REF:TARGET", default_value = "all:all", value_parser = parse_selection)]
    pub channels: Selection,
    /// Offset search range, +- ms: the largest |TARGET - REF| time difference of a photon
    /// pair at the middle of the target file. Allowed (0, 1000].
    #[arg(long, default_value_t = 100.0, value_name = "MS")]
    pub offset_range_ms: f64,
    /// Frequency offset search range, +- ppm (parts per 10^6): the largest |df|. Allowed
    /// [0, 1000].
    #[arg(long, default_value_t = 30.0, value_name = "PPM")]
    pub freq_range_ppm: f64,
    /// Output: a readable report, or one JSON object.
    #[arg(long, value_enum, default_value_t = common::Format::Table)]
    pub format: common::Format,
}

/// `--channels`: the channels of each side, `None` for all.
#[derive(Debug, Clone)]
pub struct Selection {
    reference: Option<Vec<u8>>,
    target: Option<Vec<u8>>,
}

fn parse_selection(text: &str) -> Result<Selection, String> {
    let (reference, target) = text
        .split_once(':')
        .ok_or_else(|| format!("{text:?} is not REF:TARGET (e.g. 0:1, all:2, 0,1:all)"))?;
    let side = |s: &str| -> Result<Option<Vec<u8>>, String> {
        if s.trim() == "all" {
            return Ok(None);
        }
        let mut channels = s
            .split(',')
            .map(|c| {
                c.trim()
                    .parse::<u8>()
                    .map_err(|_| format!("{c:?} in {text:?} is not a channel number 0-255"))
            })
            .collect::<Result<Vec<u8>, String>>()?;
        channels.sort_unstable();
        channels.dedup();
        Ok(Some(channels))
    };
    Ok(Selection {
        reference: side(reference)?,
        target: side(target)?,
    })
}

/// One side's detections, merged from the selected channels.
struct Side {
    name: String,
    format: Format,
    channels: Vec<u8>,
    times_ps: Vec<u64>,
    /// What became of the file's flagged a1 events, if it has any.
    note: Option<String>,
}

fn load_side(
    file: TagFile,
    flags: files::ReadFlags,
    wanted: Option<&[u8]>,
    role: &str,
) -> Result<Side> {
    let name = file.path.display().to_string();
    let note = file.rollover_note(flags);
    let because = note.as_ref().map_or(String::new(), |n| format!("; {n}"));
    let mut tags = file.tags;
    let channels: Vec<u8> = match wanted {
        None => tags.channels.keys().copied().collect(),
        Some(list) => {
            let missing: Vec<u8> = list
                .iter()
                .copied()
                .filter(|c| !tags.channels.contains_key(c))
                .collect();
            if !missing.is_empty() {
                bail!(
                    "{role} {name} has no detections on channels {} (it has {}{because})",
                    channel_list(missing),
                    channel_list(tags.channels.keys().copied())
                );
            }
            list.to_vec()
        }
    };
    let runs = channels
        .iter()
        .filter_map(|c| tags.channels.remove(c))
        .collect();
    let times_ps = files::merge_sorted(runs);
    let Some(&last) = times_ps.last() else {
        bail!("{role} {name} holds no detections{because}");
    };
    if last > i64::MAX as u64 {
        bail!(
            "{role} {name} has a time of {last} ps, beyond the 2^63 - 1 ps (106 days) the \
             correlator handles"
        );
    }
    Ok(Side {
        name,
        format: file.format,
        channels,
        times_ps,
        note,
    })
}

/// What `--format json` prints.
#[derive(Debug, Serialize)]
struct Json {
    dt_ps: Option<f64>,
    df: Option<f64>,
    significance: Option<f64>,
    coincidences: Option<u64>,
    sigma_dt_ps: Option<f64>,
    sigma_df: Option<f64>,
    status: &'static str,
    reason: Option<&'static str>,
    /// The coarse FFT peak's significance (on failure, the best one seen).
    coarse_significance: f64,
    accidentals: Option<f64>,
    peak_rms_ps: Option<f64>,
    /// The peak `TARGET - REF` at `centre_ps`, the middle of the target span.
    offset_at_centre_ps: Option<f64>,
    centre_ps: Option<i64>,
    reference_events: usize,
    target_events: usize,
    span_start_ps: u64,
    span_end_ps: u64,
}

/// Runs `skyclock correlate`.
pub fn run(a: Args) -> Result<()> {
    if !(a.offset_range_ms.is_finite() && a.offset_range_ms > 0.0 && a.offset_range_ms <= 1000.0) {
        bail!(
            "--offset-range-ms {} must be in (0, 1000]",
            a.offset_range_ms
        );
    }
    if !(a.freq_range_ppm.is_finite() && (0.0..=1000.0).contains(&a.freq_range_ppm)) {
        bail!("--freq-range-ppm {} must be in [0, 1000]", a.freq_range_ppm);
    }
    let reference = load_side(
        files::read(&a.reference, a.from, a.read)?,
        a.read,
        a.channels.reference.as_deref(),
        "reference",
    )?;
    let target = load_side(
        files::read(&a.target, a.from, a.read)?,
        a.read,
        a.channels.target.as_deref(),
        "target",
    )?;
    let params = AcquireParams {
        offset_range_ps: a.offset_range_ms * 1e9,
        drift_range: a.freq_range_ppm * 1e-6,
        ..AcquireParams::default()
    };
    let t = &target.times_ps;
    // The span is half-open: one past the last target time.
    let (start_ps, end_ps) = (t[0], t[t.len() - 1] + 1);
    let outcome = acquire_pair(&reference.times_ps, t, start_ps, end_ps, &params)?;
    let mut j = Json {
        dt_ps: None,
        df: None,
        significance: None,
        coincidences: None,
        sigma_dt_ps: None,
        sigma_df: None,
        status: "locked",
        reason: None,
        coarse_significance: 0.0,
        accidentals: None,
        peak_rms_ps: None,
        offset_at_centre_ps: None,
        centre_ps: None,
        reference_events: reference.times_ps.len(),
        target_events: t.len(),
        span_start_ps: start_ps,
        span_end_ps: end_ps,
    };
    match outcome {
        PairOutcome::Locked(fit) => {
            let p = &fit.peak;
            j.dt_ps = Some(fit.dt_ps);
            j.df = Some(fit.df);
            j.significance = Some(p.significance);
            j.coincidences = Some(p.coincidences);
            j.sigma_dt_ps = Some(fit.sigma_dt_ps);
            j.sigma_df = Some(fit.sigma_df);
            j.coarse_significance = p.coarse_significance;
            j.accidentals = Some(p.accidentals);
            j.peak_rms_ps = Some(p.rms_ps);
            j.offset_at_centre_ps = Some(p.line.offset_ps);
            j.centre_ps = Some(p.line.ref_time_ps);
        }
        PairOutcome::Failed {
            reason,
            significance,
        } => {
            j.status = "failed";
            j.reason = Some(reason.code());
            j.coarse_significance = significance;
        }
    }
    match a.format {
        common::Format::Json => println!("{}", serde_json::to_string(&j)?),
        common::Format::Table => print_table(&j, &reference, &target),
    }
    if let Some(reason) = j.reason {
        bail!(
            "no lock between {} and {}: {reason} (best coarse significance {:.1})",
            reference.name,
            target.name,
            j.coarse_significance
        );
    }
    Ok(())
}

fn describe(side: &Side) -> String {
    let t = &side.times_ps;
    let s = |ps: u64| ps as f64 * 1e-12;
    format!(
        "{} ({}), channels {}: {}, {:.6} s to {:.6} s",
        side.name,
        side.format,
        channel_list(side.channels.iter().copied()),
        files::count(t.len(), "event"),
        s(t[0]),
        s(t[t.len() - 1])
    )
}

fn print_table(j: &Json, reference: &Side, target: &Side) {
    println!("{:<14} {}", "reference", describe(reference));
    println!("{:<14} {}", "target", describe(target));
    for note in [&reference.note, &target.note].into_iter().flatten() {
        println!("{:<14} {note}", "note");
    }
    println!(
        "{:<14} {}{}",
        "status",
        j.status,
        j.reason.map_or(String::new(), |r| format!(" ({r})"))
    );
    if let (Some(dt), Some(sdt), Some(df), Some(sdf)) = (j.dt_ps, j.sigma_dt_ps, j.df, j.sigma_df) {
        println!(
            "{:<14} {dt:.3} ps +- {sdt:.3} ps (the target's reading at reference time 0)",
            "dt"
        );
        println!("{:<14} {df:.9e} +- {sdf:.1e}", "df");
        println!(
            "{:<14} (TARGET - dt) / (1 + df) lines up with REF",
            "mapping"
        );
        if let (Some(off), Some(centre)) = (j.offset_at_centre_ps, j.centre_ps) {
            println!(
                "{:<14} TARGET - REF = {off:.3} ps at target time {:.6} s",
                "peak",
                centre as f64 * 1e-12
            );
        }
    }
    println!(
        "{:<14} {} (coarse FFT {:.1})",
        "significance",
        common::opt(j.significance, 1, "-"),
        j.coarse_significance
    );
    println!(
        "{:<14} {} (accidentals {})",
        "coincidences",
        j.coincidences.map_or("-".into(), |c| c.to_string()),
        common::opt(j.accidentals, 1, "-")
    );
    println!(
        "{:<14} {} ps",
        "peak rms",
        common::opt(j.peak_rms_ps, 1, "-")
    );
}
