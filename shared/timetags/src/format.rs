//! The formats as one enum: the single place that detects a file's format and dispatches reads
//! and writes, for every tool that takes "a time-tag file" (the CLI, the replay service).
//!
//! Detection, in order: the magic bytes (`PQTTTR\0\0` for PTU, `SKYCLOCK` for native, a first
//! line `channel,timestamp_ps` for CSV); then the file name's extension (`.ptu`, `.skyc`,
//! `.a1`, `.csv`, any case). a1 files have no magic, and its two word orders cannot be told
//! apart from the bytes, so other extensions (`.dat`, `.bin`) are never guessed: the caller
//! names the format.

use std::fmt;
use std::num::NonZeroU32;
use std::str::FromStr;

use crate::{a1, compact, csv, native, ptu, ReadError, TimeTags, WriteError};

/// What a reader may drop, for [`Format::read_with`]. The default is each reader's default.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// The a1 reader's options (whether events flagged as rollovers are read).
    pub a1: a1::Options,
}

/// A time-tag file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// S-Fifteen / qcrypto a1: 8-byte little-endian events, times in 1/256 ns, channels 0-3.
    A1,
    /// a1 with the two 32-bit halves of every event swapped (the legacy word order).
    A1Legacy,
    /// PicoQuant unified TTTR (PTU) in T2 mode; written with generic T2 records.
    Ptu,
    /// skyclock's native recording format.
    Native,
    /// `channel,timestamp_ps` text lines.
    Csv,
    /// skyclock's compact batches (Elias-Fano, about 2.4 bytes per timestamp at 5e6/s).
    Compact,
}

/// What a user may name, and what the names mean, for `--help` texts.
pub const FORMAT_HELP: &str = "Formats: a1 (S-Fifteen/qcrypto, 8-byte events in 1/256 ns, \
    channels 0-3, extension .a1; events flagged as rollovers, bit 4, are dropped and counted \
    unless --keep-flagged-a1), a1-legacy (a1 with the 32-bit halves swapped; never detected), \
    ptu (PicoQuant T2, magic PQTTTR, extension .ptu), native (skyclock recordings, magic \
    SKYCLOCK, extension .skyc), csv (channel,timestamp_ps lines, extension .csv), compact \
    (skyclock's compact batches, about 2.4 bytes per timestamp at 5e6/s, magic SKYCOMP1, \
    extension .skyz). Without \
    a format named, a file's format is detected from its magic bytes, then its extension; .dat \
    and other extensions must be named.";

impl Format {
    /// Every format.
    pub const ALL: [Format; 6] = [
        Format::A1,
        Format::A1Legacy,
        Format::Ptu,
        Format::Native,
        Format::Csv,
        Format::Compact,
    ];

    /// The format's name (`a1`, `a1-legacy`, `ptu`, `native`, `csv`, `compact`).
    pub fn name(self) -> &'static str {
        match self {
            Format::A1 => "a1",
            Format::A1Legacy => "a1-legacy",
            Format::Ptu => "ptu",
            Format::Native => "native",
            Format::Csv => "csv",
            Format::Compact => "compact",
        }
    }

    /// The format whose magic bytes start `data`.
    pub fn from_magic(data: &[u8]) -> Option<Format> {
        if data.starts_with(ptu::MAGIC) {
            Some(Format::Ptu)
        } else if native::detect(data) {
            Some(Format::Native)
        } else if compact::detect(data) {
            Some(Format::Compact)
        } else if data.starts_with(csv::HEADER.as_bytes()) {
            Some(Format::Csv)
        } else {
            None
        }
    }

    /// The format a file-name extension (without the dot, any case) stands for.
    pub fn from_extension(ext: &str) -> Option<Format> {
        match ext.to_ascii_lowercase().as_str() {
            "ptu" => Some(Format::Ptu),
            "skyc" => Some(Format::Native),
            "a1" => Some(Format::A1),
            "csv" => Some(Format::Csv),
            "skyz" => Some(Format::Compact),
            _ => None,
        }
    }

    /// Detects the format of `data`, a file with extension `ext`: magic first, then extension.
    pub fn detect(data: &[u8], ext: Option<&str>) -> Option<Format> {
        Format::from_magic(data).or_else(|| ext.and_then(Format::from_extension))
    }

    /// Reads `data` in this format, with the default [`ReadOptions`].
    pub fn read(self, data: &[u8]) -> Result<TimeTags, ReadError> {
        self.read_with(data, ReadOptions::default())
    }

    /// Reads `data` in this format, with `options` (which only the a1 formats use).
    pub fn read_with(self, data: &[u8], options: ReadOptions) -> Result<TimeTags, ReadError> {
        match self {
            Format::A1 => a1::read_with(data, a1::Variant::Standard, options.a1),
            Format::A1Legacy => a1::read_with(data, a1::Variant::Legacy, options.a1),
            Format::Ptu => ptu::read(data),
            Format::Native => native::read(data),
            Format::Csv => csv::read(data),
            Format::Compact => compact::read(data),
        }
    }

    /// Writes `tags` in this format; PTU output uses time units of `ptu_resolution_ps`.
    pub fn write(
        self,
        tags: &TimeTags,
        ptu_resolution_ps: NonZeroU32,
    ) -> Result<Vec<u8>, WriteError> {
        match self {
            Format::A1 => a1::write(tags, a1::Variant::Standard),
            Format::A1Legacy => a1::write(tags, a1::Variant::Legacy),
            Format::Ptu => ptu::write(tags, ptu_resolution_ps),
            Format::Native => native::write(tags),
            Format::Csv => csv::write(tags),
            Format::Compact => compact::write(tags),
        }
    }

    /// The highest channel the format can hold.
    pub fn channel_max(self) -> u8 {
        match self {
            Format::A1 | Format::A1Legacy => a1::CHANNEL_MAX,
            Format::Ptu => 63,
            Format::Native | Format::Csv | Format::Compact => u8::MAX,
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a format.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown format {0:?}: expected a1, a1-legacy, ptu, native, csv or compact")]
pub struct UnknownFormat(pub String);

impl FromStr for Format {
    type Err = UnknownFormat;
    fn from_str(s: &str) -> Result<Format, UnknownFormat> {
        Format::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| UnknownFormat(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magic_wins_over_extension_and_a1_needs_its_extension() {
        assert_eq!(
            Format::detect(b"channel,timestamp_ps\n", Some("ptu")),
            Some(Format::Csv)
        );
        assert_eq!(
            Format::detect(b"PQTTTR\0\0rest", Some("a1")),
            Some(Format::Ptu)
        );
        assert_eq!(Format::detect(b"SKYCLOCK", None), Some(Format::Native));
        assert_eq!(Format::detect(&[0; 16], Some("skyc")), Some(Format::Native));
        assert_eq!(Format::detect(&[0; 16], Some("A1")), Some(Format::A1));
        assert_eq!(Format::detect(&[0; 16], Some("dat")), None);
    }

    #[test]
    fn read_with_passes_the_a1_options() {
        // One event at t = 256 (1000 ps) on channel 1, with the rollover flag.
        let flagged = ((256u64 << 10) | 0x10 | 0b0010).to_le_bytes();
        let keep = ReadOptions {
            a1: a1::Options { keep_flagged: true },
        };
        for f in [Format::A1, Format::A1Legacy] {
            let bytes = match f {
                Format::A1Legacy => [&flagged[4..], &flagged[..4]].concat(),
                _ => flagged.to_vec(),
            };
            let dropped = f.read(&bytes).unwrap();
            assert_eq!((dropped.events(), dropped.counts.rollovers), (0, 1), "{f}");
            let kept = f.read_with(&bytes, keep).unwrap();
            assert_eq!(kept.channels[&1], vec![1000], "{f}");
            assert_eq!(kept.counts.rollovers, 1, "{f}");
        }
    }

    #[test]
    fn names_round_trip() {
        for f in Format::ALL {
            assert_eq!(f.name().parse::<Format>(), Ok(f));
        }
        assert!("pqt".parse::<Format>().is_err());
    }

    #[test]
    fn every_format_round_trips_through_its_own_writer() {
        let tags = TimeTags::from_events([(0, 3_906), (1, 7_813), (3, 1_000_000)]);
        for f in Format::ALL {
            let bytes = f.write(&tags, NonZeroU32::MIN).unwrap();
            assert_eq!(f.read(&bytes).unwrap().channels, tags.channels, "{f}");
        }
    }
}
