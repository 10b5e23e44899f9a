//! `skyclock convert`: a time-tag file in another format.

use std::collections::BTreeMap;
use std::num::NonZeroU32;
use std::path::PathBuf;

use anyhow::{bail, Result};
use skyclock_timetags::{a1, Format, TimeTags, FORMAT_HELP};

use crate::files::{self, channel_list};

/// Flags of `skyclock convert`.
#[derive(Debug, clap::Args)]
#[command(after_help = format!(
    "Examples:\n  skyclock convert run.ptu run.a1 --to a1\n  skyclock convert alice.dat \
    alice.csv --from a1-legacy --to csv\n  skyclock convert hydra.ptu out.a1 --to a1 \
    --channels 1:0,2:1,3:2,4:3\n\n\
    Every detection is kept (unless --channels leaves its channel out; a1 events flagged as \
    rollovers are not detections unless --keep-flagged-a1). a1 stores times in \
    units of 1/256 ns (3.90625 ps): each time goes to the nearest unit and reads back as that \
    unit's nearest ps, so it moves by at most 2 ps, and times read from an a1 file are kept \
    exactly. PTU output rounds to \
    --ptu-resolution-ps (1 ps: exact). Only PTU keeps sync times, and only native keeps the \
    input's header (PTU output gets its own); markers, overflows and rollovers are file \
    structure and are not carried. {FORMAT_HELP}"
))]
pub struct Args {
    /// The input time-tag file.
    #[arg(value_name = "IN")]
    pub input: PathBuf,
    /// The output file. An existing file is replaced (written beside it first, then renamed).
    #[arg(value_name = "OUT")]
    pub output: PathBuf,
    /// The output format: native, a1, a1-legacy, ptu or csv.
    #[arg(long, value_name = "FORMAT")]
    pub to: Format,
    /// The input format: a1, a1-legacy, ptu, native or csv. Default: detected from its magic
    /// bytes, then its extension.
    #[arg(long, value_name = "FORMAT")]
    pub from: Option<Format>,
    #[command(flatten)]
    pub read: files::ReadFlags,
    /// Keep only these input channels, renumbered: IN:OUT pairs separated by commas, e.g.
    /// `4:0,5:1`. Several inputs may go to one output channel (merged in time order).
    /// Default: every channel, numbered as in the input (a1 holds channels 0-3 only).
    #[arg(long, value_name = "IN:OUT,...", value_parser = parse_channel_map)]
    pub channels: Option<ChannelMap>,
    /// Write the input's PTU sync times as detections on this output channel (only PTU has a
    /// sync input). Default: sync times are kept in PTU output and are an error otherwise.
    #[arg(long, value_name = "CHANNEL")]
    pub sync_channel: Option<u8>,
    /// The time unit of PTU output, in ps; times are rounded to the nearest unit.
    #[arg(long, default_value = "1", value_name = "PS")]
    pub ptu_resolution_ps: NonZeroU32,
}

/// `--channels`: input channel to output channel.
#[derive(Debug, Clone)]
pub struct ChannelMap(BTreeMap<u8, u8>);

fn parse_channel_map(text: &str) -> Result<ChannelMap, String> {
    let mut map = BTreeMap::new();
    for pair in text.split(',') {
        let (from, to) = pair
            .split_once(':')
            .ok_or_else(|| format!("{pair:?} is not IN:OUT (e.g. 4:0)"))?;
        let channel = |s: &str| {
            s.trim()
                .parse::<u8>()
                .map_err(|_| format!("{s:?} in {pair:?} is not a channel number 0-255"))
        };
        let (from, to) = (channel(from)?, channel(to)?);
        if map.insert(from, to).is_some() {
            return Err(format!("input channel {from} is mapped twice"));
        }
    }
    Ok(ChannelMap(map))
}

/// Runs `skyclock convert`.
pub fn run(a: Args) -> Result<()> {
    let input = files::read(&a.input, a.from, a.read)?;
    let in_name = input.path.display().to_string();
    let header_entries = input.tags.header.len();
    let mut notes: Vec<String> = input.rollover_note(a.read).into_iter().collect();
    let mut tags = input.tags;
    if let Some(map) = &a.channels {
        let (mapped, dropped) = remap(tags, map, &in_name)?;
        tags = mapped;
        if let Some(note) = dropped {
            notes.push(note);
        }
    }
    if let Some(channel) = a.sync_channel {
        let sync = std::mem::take(&mut tags.sync_ps);
        notes.push(format!(
            "{} sync times written as channel {channel}",
            sync.len()
        ));
        let existing = tags.channels.remove(&channel).unwrap_or_default();
        let merged = files::merge_sorted(vec![existing, sync]);
        if !merged.is_empty() {
            tags.channels.insert(channel, merged);
        }
    }
    let max = a.to.channel_max();
    let high: Vec<u8> = tags.channels.keys().copied().filter(|&c| c > max).collect();
    if !high.is_empty() {
        bail!(
            "{in_name} has detections on channels {}, but {} holds channels 0-{max} only: \
             renumber them with --channels IN:OUT,... (e.g. --channels {})",
            channel_list(tags.channels.keys().copied()),
            a.to,
            suggest_map(&tags, max)
        );
    }
    if !tags.sync_ps.is_empty() && a.to != Format::Ptu {
        bail!(
            "{in_name} holds {} sync times, which {} cannot store: write them as a detector \
             channel with --sync-channel CHANNEL",
            tags.sync_ps.len(),
            a.to
        );
    }
    if let Some(note) = rounding_note(&tags, a.to, a.ptu_resolution_ps) {
        notes.push(note);
    }
    if header_entries > 0 && a.to != Format::Native {
        notes.push("the input's header is not carried (only native keeps it)".to_string());
    }
    let bytes = files::write(&a.output, a.to, &tags, a.ptu_resolution_ps)?;
    println!(
        "wrote {} ({}): {} on {} ({}), {}, {bytes} bytes",
        a.output.display(),
        a.to,
        files::count(tags.events(), "event"),
        files::count(tags.channels.len(), "channel"),
        channel_list(tags.channels.keys().copied()),
        files::count(tags.sync_ps.len(), "sync time")
    );
    for note in notes {
        println!("  {note}");
    }
    Ok(())
}

/// Applies `--channels`: keeps the mapped channels, renumbered, and says what it dropped.
fn remap(tags: TimeTags, map: &ChannelMap, in_name: &str) -> Result<(TimeTags, Option<String>)> {
    let TimeTags {
        mut channels,
        sync_ps,
        header,
        counts,
    } = tags;
    let missing: Vec<u8> = map
        .0
        .keys()
        .copied()
        .filter(|c| !channels.contains_key(c))
        .collect();
    if !missing.is_empty() {
        bail!(
            "--channels maps channels {} that {in_name} does not have (it has {})",
            channel_list(missing),
            channel_list(channels.keys().copied())
        );
    }
    let mut runs: BTreeMap<u8, Vec<Vec<u64>>> = BTreeMap::new();
    for (&from, &to) in &map.0 {
        if let Some(times) = channels.remove(&from) {
            runs.entry(to).or_default().push(times);
        }
    }
    let dropped = (!channels.is_empty()).then(|| {
        format!(
            "dropped channels {} ({}): not in --channels",
            channel_list(channels.keys().copied()),
            files::count(channels.values().map(Vec::len).sum::<usize>(), "event")
        )
    });
    let channels = runs
        .into_iter()
        .map(|(to, runs)| (to, files::merge_sorted(runs)))
        .collect();
    Ok((
        TimeTags {
            channels,
            sync_ps,
            header,
            counts,
        },
        dropped,
    ))
}

/// A `--channels` value that puts the channels on `0..=max` in order, for the error message.
fn suggest_map(tags: &TimeTags, max: u8) -> String {
    tags.channels
        .keys()
        .zip(0..=max)
        .map(|(from, to)| format!("{from}:{to}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// How many times the output format moves, and by how much at most.
fn rounding_note(tags: &TimeTags, to: Format, ptu_resolution_ps: NonZeroU32) -> Option<String> {
    let all = || tags.channels.values().flatten().chain(&tags.sync_ps);
    let (moved, unit) = match to {
        Format::A1 | Format::A1Legacy => {
            let moved = all()
                .filter(|&&t| a1::ps_to_t(t).map(a1::t_to_ps) != Some(t))
                .count();
            (
                moved,
                "a1 units of 1/256 ns (3.90625 ps), by at most 2 ps".to_string(),
            )
        }
        Format::Ptu if ptu_resolution_ps.get() > 1 => {
            let res = u64::from(ptu_resolution_ps.get());
            let moved = all().filter(|&&t| t % res != 0).count();
            (
                moved,
                format!("the PTU unit of {res} ps, by at most {} ps", res / 2),
            )
        }
        _ => return None,
    };
    Some(format!(
        "{moved} of {} times rounded to {unit}",
        tags.events() + tags.sync_ps.len()
    ))
}
