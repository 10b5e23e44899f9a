//! Time-tag file formats, read from and written to byte slices.
//!
//! This crate's one job is to turn the bytes of a time-tagger file into detection times, and
//! back. It is sans-IO: readers take `&[u8]` (the services memory-map the files), writers return
//! a `Vec<u8>`, and nothing here opens a file or reads a clock. It must not depend on the wire
//! types, iceoryx2 or any file I/O.
//!
//! Formats:
//! - [`a1`]: the S-Fifteen / qcrypto "a1" binary format (and its legacy word order);
//! - [`ptu`]: PicoQuant unified TTTR files in T2 mode;
//! - [`csv`]: `channel,timestamp_ps` text lines;
//! - [`compact`]: skyclock's compact batches ([`skyclock_compact`]), about 2.4 bytes per
//!   timestamp where the others take 4 to 16;
//! - [`native`]: skyclock's own recording format, with CRC32 chunks, stream sequence ranges,
//!   gaps and the run's predicted link states;
//! - [`stream`]: the same formats (but native) decoded incrementally from a byte stream, as a
//!   time-tagger writes it to a pipe or a socket;
//! - [`fuzz`]: one entry point per reader that asserts its invariants, for fuzzers;
//! - [`delays`]: the channel-delay calibration file (TOML) that the sources inject and the
//!   correlator subtracts.
//!
//! Every reader returns a [`TimeTags`]: detection times in picoseconds, grouped per channel and
//! sorted, with the header metadata and the counts of non-detection records. Readers never
//! panic on bad input and never allocate from a length field without bounding it by the input
//! size; they fail with a [`ReadError`] that names the byte offset and what was expected there.
//! The caller adds the file name.
//!
//! ```
//! use skyclock_timetags::{a1, csv, TimeTags};
//!
//! let tags = TimeTags::from_events([(0, 1_000), (2, 1_000), (1, 500)]);
//! let bytes = a1::write(&tags, a1::Variant::Standard)?;
//! // Channels 0 and 2 fire at the same time: one 8-byte event with two pattern bits set.
//! assert_eq!(bytes.len(), 16);
//! let back = a1::read(&bytes, a1::Variant::Standard)?;
//! assert_eq!(back.channels, tags.channels);
//!
//! let text = csv::write(&back)?;
//! assert_eq!(csv::read(&text)?.channels, tags.channels);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

pub mod a1;
pub mod compact;
pub mod csv;
pub mod delays;
mod error;
mod format;
pub mod fuzz;
pub mod native;
pub mod ptu;
pub mod stream;

use std::collections::BTreeMap;

pub use error::{ReadError, Stream, WriteError};
pub use format::{Format, ReadOptions, UnknownFormat, FORMAT_HELP};

/// Detection times read from a file, grouped per channel.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TimeTags {
    /// Detection times in ps, per channel as numbered in the file, each sorted (non-decreasing).
    /// Channels without detections are absent.
    pub channels: BTreeMap<u8, Vec<u64>>,
    /// Times in ps of the sync input (PTU T2 only), sorted.
    pub sync_ps: Vec<u64>,
    /// The file's header metadata, as text.
    pub header: BTreeMap<String, String>,
    /// The records that were not detections.
    pub counts: Counts,
}

/// Counts of the records that carry no detection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct Counts {
    /// Overflow (time wrap) records; a PTU record that stands for `n` overflows counts `n`.
    pub overflows: u64,
    /// Marker records (PTU).
    pub markers: u64,
    /// a1 events with the rollover flag (bit 4) set. The a1 reader drops them unless
    /// [`a1::Options::keep_flagged`]; counted here either way, and never in `empty_records`.
    pub rollovers: u64,
    /// a1 events without the rollover flag and with no detector bit set.
    pub empty_records: u64,
    /// Stream gaps a native recording noted: runs of batches the recorder never received
    /// (each gap counts once, however many batches it spans).
    pub gaps: u64,
    /// Batches lost inside those gaps.
    pub gap_batches: u64,
}

impl TimeTags {
    /// Builds a set from `(channel, time_ps)` pairs in any order; each channel is sorted.
    pub fn from_events(events: impl IntoIterator<Item = (u8, u64)>) -> Self {
        let mut channels: BTreeMap<u8, Vec<u64>> = BTreeMap::new();
        for (channel, time_ps) in events {
            channels.entry(channel).or_default().push(time_ps);
        }
        for times in channels.values_mut() {
            times.sort_unstable();
        }
        Self {
            channels,
            ..Self::default()
        }
    }

    /// The number of detections over all channels (syncs excluded).
    pub fn events(&self) -> usize {
        self.channels.values().map(Vec::len).sum()
    }

    /// All detections as `(channel, time_ps)`, ordered by time, then channel.
    pub fn merged(&self) -> Vec<(u8, u64)> {
        let mut all: Vec<(u8, u64)> = self
            .channels
            .iter()
            .flat_map(|(&channel, times)| times.iter().map(move |&t| (channel, t)))
            .collect();
        // Stable, so equal times on one channel keep their order.
        all.sort_by_key(|&(channel, t)| (t, channel));
        all
    }
}

/// Collects detections while reading, and rejects a time earlier than the previous one on the
/// same stream.
struct Collector {
    per_channel: Vec<Vec<u64>>,
    sync_ps: Vec<u64>,
    header: BTreeMap<String, String>,
    counts: Counts,
}

impl Collector {
    fn new() -> Self {
        Self {
            per_channel: vec![Vec::new(); usize::from(u8::MAX) + 1],
            sync_ps: Vec::new(),
            header: BTreeMap::new(),
            counts: Counts::default(),
        }
    }

    fn detection(&mut self, channel: u8, time_ps: u64, offset: usize) -> Result<(), ReadError> {
        push_sorted(
            &mut self.per_channel[usize::from(channel)],
            time_ps,
            offset,
            Stream::Channel(channel),
        )
    }

    fn sync(&mut self, time_ps: u64, offset: usize) -> Result<(), ReadError> {
        push_sorted(&mut self.sync_ps, time_ps, offset, Stream::Sync)
    }

    fn finish(self) -> TimeTags {
        let channels = (0..=u8::MAX)
            .zip(self.per_channel)
            .filter(|(_, times)| !times.is_empty())
            .collect();
        TimeTags {
            channels,
            sync_ps: self.sync_ps,
            header: self.header,
            counts: self.counts,
        }
    }
}

fn push_sorted(
    times: &mut Vec<u64>,
    time_ps: u64,
    offset: usize,
    stream: Stream,
) -> Result<(), ReadError> {
    if let Some(&previous_ps) = times.last() {
        if time_ps < previous_ps {
            return Err(ReadError::TimeWentBackwards {
                offset,
                stream,
                previous_ps,
                time_ps,
            });
        }
    }
    times.push(time_ps);
    Ok(())
}

/// The `N` bytes at `offset`, if the input holds them.
fn bytes_at<const N: usize>(data: &[u8], offset: usize) -> Option<[u8; N]> {
    data.get(offset..offset.checked_add(N)?)?.try_into().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_events_sorts_each_channel() {
        let tags = TimeTags::from_events([(1, 30), (0, 20), (1, 10)]);
        assert_eq!(tags.channels[&1], vec![10, 30]);
        assert_eq!(tags.channels[&0], vec![20]);
        assert_eq!(tags.events(), 3);
        assert_eq!(tags.merged(), vec![(1, 10), (0, 20), (1, 30)]);
    }

    #[test]
    fn collector_rejects_backwards_time_on_one_channel_only() {
        let mut c = Collector::new();
        c.detection(0, 100, 0).unwrap();
        c.detection(1, 50, 8).unwrap();
        c.detection(0, 100, 16).unwrap();
        let err = c.detection(0, 99, 24).unwrap_err();
        assert_eq!(
            err,
            ReadError::TimeWentBackwards {
                offset: 24,
                stream: Stream::Channel(0),
                previous_ps: 100,
                time_ps: 99
            }
        );
    }

    #[test]
    fn bytes_at_is_bounded() {
        assert_eq!(bytes_at::<2>(&[1, 2, 3], 1), Some([2, 3]));
        assert_eq!(bytes_at::<2>(&[1, 2, 3], 2), None);
        assert_eq!(bytes_at::<2>(&[1, 2, 3], usize::MAX), None);
    }
}
