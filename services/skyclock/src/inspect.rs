//! `skyclock inspect`: what a time-tag file holds, with units.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use skyclock_timetags::{Format, FORMAT_HELP};

use crate::common;
use crate::files;

/// Flags of `skyclock inspect`.
#[derive(Debug, clap::Args)]
#[command(after_help = format!(
    "Example:\n  skyclock inspect run.ptu\n  skyclock inspect alice.dat --from a1 --format json\n\n\
    The duration is last_ps - first_ps over all detections (syncs excluded), and every rate is \
    the events / duration (null when the duration is 0). {FORMAT_HELP}"
))]
pub struct Args {
    /// The time-tag file.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// The file's format: a1, a1-legacy, ptu, native or csv. Default: detected from its magic
    /// bytes, then its extension.
    #[arg(long, value_name = "FORMAT")]
    pub from: Option<Format>,
    #[command(flatten)]
    pub read: files::ReadFlags,
    /// Output: a readable report, or one JSON object.
    #[arg(long, value_enum, default_value_t = common::Format::Table)]
    pub format: common::Format,
}

/// One channel in `--format json`.
#[derive(Debug, Serialize)]
struct ChannelJson {
    events: usize,
    rate_hz: Option<f64>,
    first_ps: u64,
    last_ps: u64,
}

/// What `--format json` prints.
#[derive(Debug, Serialize)]
struct Json<'a> {
    format: &'static str,
    events: usize,
    first_ps: Option<u64>,
    last_ps: Option<u64>,
    duration_s: f64,
    channels: BTreeMap<String, ChannelJson>,
    gaps: u64,
    overflows: u64,
    header: &'a BTreeMap<String, String>,
    file: String,
    bytes: u64,
    rate_hz: Option<f64>,
    sync_events: usize,
    sync_rate_hz: Option<f64>,
    gap_batches: u64,
    markers: u64,
    rollovers: u64,
    empty_records: u64,
}

/// Runs `skyclock inspect`.
pub fn run(a: Args) -> Result<()> {
    let file = files::read(&a.file, a.from, a.read)?;
    let tags = &file.tags;
    let first_ps = tags
        .channels
        .values()
        .filter_map(|t| t.first())
        .min()
        .copied();
    let last_ps = tags
        .channels
        .values()
        .filter_map(|t| t.last())
        .max()
        .copied();
    let duration_ps = match (first_ps, last_ps) {
        (Some(first), Some(last)) => last - first,
        _ => 0,
    };
    let duration_s = duration_ps as f64 * 1e-12;
    let rate = |events: usize| (duration_ps > 0).then(|| events as f64 / duration_s);
    let channels: BTreeMap<String, ChannelJson> = tags
        .channels
        .iter()
        .map(|(&channel, times)| {
            (
                channel.to_string(),
                ChannelJson {
                    events: times.len(),
                    rate_hz: rate(times.len()),
                    // The readers leave out channels without detections.
                    first_ps: times.first().copied().unwrap_or(0),
                    last_ps: times.last().copied().unwrap_or(0),
                },
            )
        })
        .collect();
    let c = tags.counts;
    let j = Json {
        format: file.format.name(),
        events: tags.events(),
        first_ps,
        last_ps,
        duration_s,
        channels,
        gaps: c.gaps,
        overflows: c.overflows,
        header: &tags.header,
        file: file.path.display().to_string(),
        bytes: file.bytes,
        rate_hz: rate(tags.events()),
        sync_events: tags.sync_ps.len(),
        sync_rate_hz: rate(tags.sync_ps.len()),
        gap_batches: c.gap_batches,
        markers: c.markers,
        rollovers: c.rollovers,
        empty_records: c.empty_records,
    };
    match a.format {
        common::Format::Json => println!("{}", serde_json::to_string(&j)?),
        common::Format::Table => print_table(&j, a.read.keep_flagged_a1),
    }
    Ok(())
}

fn seconds(ps: u64) -> String {
    format!("{:.6} s", ps as f64 * 1e-12)
}

fn print_table(j: &Json<'_>, keep_flagged_a1: bool) {
    let rate = |r: Option<f64>| common::opt(r, 3, "-");
    println!("{:<14} {} ({} bytes)", "file", j.file, j.bytes);
    println!("{:<14} {}", "format", j.format);
    println!(
        "{:<14} {} on {}, {} /s",
        "events",
        files::count(j.events, "detection"),
        files::count(j.channels.len(), "channel"),
        rate(j.rate_hz)
    );
    match (j.first_ps, j.last_ps) {
        (Some(first), Some(last)) => {
            println!("{:<14} {first} ps ({})", "first", seconds(first));
            println!("{:<14} {last} ps ({})", "last", seconds(last));
        }
        _ => println!("{:<14} -", "first, last"),
    }
    println!("{:<14} {:.6} s", "duration", j.duration_s);
    if !j.channels.is_empty() {
        println!(
            "{:>8} {:>14} {:>16} {:>18} {:>18}",
            "channel", "events", "rate / (1/s)", "first / s", "last / s"
        );
        for (channel, c) in &j.channels {
            println!(
                "{:>8} {:>14} {:>16} {:>18.6} {:>18.6}",
                channel,
                c.events,
                rate(c.rate_hz),
                c.first_ps as f64 * 1e-12,
                c.last_ps as f64 * 1e-12
            );
        }
    }
    println!(
        "{:<14} {} events, {} /s (PTU sync input)",
        "sync",
        j.sync_events,
        rate(j.sync_rate_hz)
    );
    println!("{:<14} {} (PTU time wraps)", "overflows", j.overflows);
    println!("{:<14} {} (PTU marker records)", "markers", j.markers);
    println!(
        "{:<14} {} (a1 events with the rollover flag: {})",
        "rollovers",
        j.rollovers,
        if keep_flagged_a1 {
            "read as detections, --keep-flagged-a1"
        } else {
            "dropped; --keep-flagged-a1 reads them"
        }
    );
    println!(
        "{:<14} {} (a1 events with no detector bit)",
        "empty records", j.empty_records
    );
    println!(
        "{:<14} {} ({} batches lost; native recordings)",
        "gaps", j.gaps, j.gap_batches
    );
    println!("{:<14} {} entries", "header", j.header.len());
    for (key, value) in j.header {
        println!("  {key} = {value}");
    }
}
