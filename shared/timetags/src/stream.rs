//! Incremental decoding of a time-tagger's byte stream, as it arrives: S-Fifteen's
//! `readevents` writing a1 events to a pipe, a PTU T2 stream (its header first, then records),
//! or `channel,timestamp_ps` lines.
//!
//! [`StreamDecoder::push`] takes the bytes of each read, however they are cut, and decodes every
//! complete record with the file readers' own record decoders (so a stream and a file of the
//! same bytes give the same detections). A partial record at the end of a read waits for the
//! rest; [`StreamDecoder::finish`] reports a stream that ended inside one, with its byte offset.
//!
//! A malformed record (a CSV line that is not `channel,timestamp_ps`, a PTU special record on
//! a reserved channel, a time earlier than its channel's previous one) is skipped and reported
//! with its byte offset in the stream, so that a caller can go on or stop; only a PTU header
//! that cannot be read stops the decoder. Offsets count from the stream's first byte.
//!
//! ```
//! use skyclock_timetags::stream::{StreamDecoder, StreamFormat};
//! use skyclock_timetags::{a1, ReadOptions, TimeTags};
//!
//! let tags = TimeTags::from_events([(0, 1_000), (1, 2_000), (0, 3_000)]);
//! let bytes = a1::write(&tags, a1::Variant::Standard)?;
//! let mut d = StreamDecoder::new(StreamFormat::A1(a1::Variant::Standard), ReadOptions::default());
//! let (mut out, mut errors) = (Vec::new(), Vec::new());
//! d.push(&bytes[..5], &mut out, &mut errors)?; // half an event: nothing yet
//! assert!(out.is_empty() && d.finish().is_err());
//! d.push(&bytes[5..], &mut out, &mut errors)?;
//! assert_eq!(out, vec![(0, 1_000), (1, 2_000), (0, 3_000)]);
//! assert!(errors.is_empty() && d.finish().is_ok());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;

use crate::csv::Lines;
use crate::ptu::{T2Decoder, T2Record};
use crate::{a1, bytes_at, ptu, Counts, Format, ReadError, ReadOptions, Stream};

/// A format that can be decoded as a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamFormat {
    /// a1 events, in either word order.
    A1(a1::Variant),
    /// PTU T2: the header, then 4-byte records.
    Ptu,
    /// `channel,timestamp_ps` lines.
    Csv,
}

impl StreamFormat {
    /// The stream form of a file format; `None` for the native and compact formats, whose
    /// chunks skyclock writes whole (replay them as files).
    pub fn of(format: Format) -> Option<StreamFormat> {
        match format {
            Format::A1 => Some(StreamFormat::A1(a1::Variant::Standard)),
            Format::A1Legacy => Some(StreamFormat::A1(a1::Variant::Legacy)),
            Format::Ptu => Some(StreamFormat::Ptu),
            Format::Csv => Some(StreamFormat::Csv),
            Format::Native | Format::Compact => None,
        }
    }
}

/// Decodes one stream incrementally. A restarted stream needs a new decoder.
#[derive(Debug)]
pub struct StreamDecoder {
    format: StreamFormat,
    options: ReadOptions,
    /// Bytes received and not yet decoded: a partial record (or the PTU header so far).
    pending: Vec<u8>,
    /// The stream offset of `pending[0]`.
    base: u64,
    /// The PTU record decoder, once the header is read.
    t2: Option<T2Decoder>,
    lines: Lines,
    /// Each channel's latest time, for the order check (index 256: the sync input).
    last_ps: Vec<Option<u64>>,
    /// The records that carry no detection, as the file readers count them.
    pub counts: Counts,
    /// The PTU header's fields, once read.
    pub header: BTreeMap<String, String>,
    /// Sync input times seen (PTU), not returned as detections.
    pub syncs: u64,
    /// Records skipped as malformed.
    pub malformed: u64,
}

/// Index of the sync input in [`StreamDecoder::last_ps`].
const SYNC_SLOT: usize = 256;
/// The longest PTU header the decoder waits for, bytes: a longer one (or a length field that
/// announces one) is refused instead of buffered without bound.
pub const MAX_HEADER_BYTES: usize = 16 << 20;
/// The longest CSV line, bytes: a stream that sends more without a newline is refused.
pub const MAX_LINE_BYTES: usize = 1 << 20;

impl StreamDecoder {
    /// A decoder at the start of a stream.
    pub fn new(format: StreamFormat, options: ReadOptions) -> StreamDecoder {
        StreamDecoder {
            format,
            options,
            pending: Vec::new(),
            base: 0,
            t2: None,
            lines: Lines::default(),
            last_ps: vec![None; SYNC_SLOT + 1],
            counts: Counts::default(),
            header: BTreeMap::new(),
            syncs: 0,
            malformed: 0,
        }
    }

    /// Bytes fed so far.
    pub fn offset(&self) -> u64 {
        self.base + self.pending.len() as u64
    }

    /// Whether the PTU header has been read (always true for the other formats).
    pub fn header_done(&self) -> bool {
        self.format != StreamFormat::Ptu || self.t2.is_some()
    }

    /// Feeds the next bytes of the stream. Every complete record is decoded: detections go to
    /// `out` as `(channel, time_ps)` in stream order, and each malformed record is skipped, its
    /// error (with its stream offset) pushed to `errors`. Fails only on a PTU header that
    /// cannot be read or is longer than [`MAX_HEADER_BYTES`], or a CSV line longer than
    /// [`MAX_LINE_BYTES`], after which the stream cannot be decoded.
    pub fn push(
        &mut self,
        bytes: &[u8],
        out: &mut Vec<(u8, u64)>,
        errors: &mut Vec<ReadError>,
    ) -> Result<(), ReadError> {
        self.pending.extend_from_slice(bytes);
        let used = match self.format {
            StreamFormat::A1(variant) => self.a1_records(variant, out, errors),
            StreamFormat::Ptu => self.ptu_records(out, errors)?,
            StreamFormat::Csv => self.csv_lines(out, errors),
        };
        self.pending.drain(..used);
        self.base += used as u64;
        // What still waits is one partial record; bounded, so that a stream that is not what
        // it claims cannot grow the buffer without limit.
        match self.format {
            StreamFormat::Ptu if self.t2.is_none() && self.pending.len() > MAX_HEADER_BYTES => {
                Err(ReadError::BadTagValue {
                    offset: self.base as usize,
                    tag: "Header_End",
                    expected: "the end of the header within 16 MiB",
                })
            }
            StreamFormat::Csv if self.pending.len() > MAX_LINE_BYTES => Err(ReadError::BadLine {
                offset: self.base as usize,
                line: self.lines.next_line(),
                expected: "a newline within 1 MiB",
            }),
            _ => Ok(()),
        }
    }

    /// The stream has ended: fine at a record boundary; otherwise the incomplete record (or
    /// PTU header), with the offset where it starts.
    pub fn finish(&self) -> Result<(), ReadError> {
        if self.pending.is_empty() && self.header_done() {
            return Ok(());
        }
        let expected = match self.format {
            StreamFormat::A1(_) => "an 8-byte a1 event",
            StreamFormat::Ptu if self.t2.is_none() => "the rest of the PTU header",
            StreamFormat::Ptu => "a 4-byte T2 record",
            StreamFormat::Csv => "a newline at the end of the line",
        };
        Err(ReadError::Truncated {
            offset: self.base as usize,
            expected,
        })
    }

    /// Checks a detection's (or, with `SYNC_SLOT`, a sync's) order on its channel.
    fn in_order(&mut self, slot: usize, time_ps: u64, offset: usize) -> Result<(), ReadError> {
        if let Some(previous_ps) = self.last_ps[slot].filter(|&p| time_ps < p) {
            return Err(ReadError::TimeWentBackwards {
                offset,
                stream: if slot == SYNC_SLOT {
                    Stream::Sync
                } else {
                    Stream::Channel(slot as u8)
                },
                previous_ps,
                time_ps,
            });
        }
        self.last_ps[slot] = Some(time_ps);
        Ok(())
    }

    /// One detection, order-checked; a backwards one is skipped and reported.
    fn detection(
        &mut self,
        channel: u8,
        time_ps: u64,
        offset: usize,
        out: &mut Vec<(u8, u64)>,
        errors: &mut Vec<ReadError>,
    ) {
        match self.in_order(usize::from(channel), time_ps, offset) {
            Ok(()) => out.push((channel, time_ps)),
            Err(e) => self.skip(e, errors),
        }
    }

    fn skip(&mut self, e: ReadError, errors: &mut Vec<ReadError>) {
        self.malformed += 1;
        errors.push(e);
    }

    /// Decodes the complete a1 events pending; returns the bytes used.
    fn a1_records(
        &mut self,
        variant: a1::Variant,
        out: &mut Vec<(u8, u64)>,
        errors: &mut Vec<ReadError>,
    ) -> usize {
        let n = self.pending.len() / a1::EVENT_LEN * a1::EVENT_LEN;
        for at in (0..n).step_by(a1::EVENT_LEN) {
            let raw = bytes_at::<{ a1::EVENT_LEN }>(&self.pending, at).expect("a whole event");
            let (pattern, time_ps) =
                a1::decode_event(raw, variant, self.options.a1, &mut self.counts);
            let offset = (self.base as usize) + at;
            for channel in (0..=a1::CHANNEL_MAX).filter(|c| pattern & (1 << c) != 0) {
                self.detection(channel, time_ps, offset, out, errors);
            }
        }
        n
    }

    /// Reads the PTU header once it is complete, then decodes the complete records pending;
    /// returns the bytes used.
    fn ptu_records(
        &mut self,
        out: &mut Vec<(u8, u64)>,
        errors: &mut Vec<ReadError>,
    ) -> Result<usize, ReadError> {
        let mut start = 0;
        if self.t2.is_none() {
            let mut fields = BTreeMap::new();
            match ptu::read_header(&self.pending, &mut fields) {
                Ok(h) => {
                    self.t2 = Some(T2Decoder::new(&h));
                    self.header = fields;
                    start = h.records_offset;
                }
                // Not all of it has come yet.
                Err(ReadError::Truncated { .. } | ReadError::LengthPastEnd { .. }) => return Ok(0),
                Err(e) => return Err(e),
            }
        }
        let records = (self.pending.len() - start) / ptu::RECORD_LEN;
        for k in 0..records {
            let at = start + k * ptu::RECORD_LEN;
            let raw = bytes_at::<{ ptu::RECORD_LEN }>(&self.pending, at).expect("a whole record");
            let offset = (self.base as usize) + at;
            let t2 = self.t2.as_mut().expect("the header is read");
            match t2.record(u32::from_le_bytes(raw), offset, &mut self.counts) {
                Ok(T2Record::Detection { channel, time_ps }) => {
                    self.detection(channel, time_ps, offset, out, errors)
                }
                Ok(T2Record::Sync { time_ps }) => match self.in_order(SYNC_SLOT, time_ps, offset) {
                    Ok(()) => self.syncs += 1,
                    Err(e) => self.skip(e, errors),
                },
                Ok(T2Record::None) => {}
                Err(e) => self.skip(e, errors),
            }
        }
        Ok(start + records * ptu::RECORD_LEN)
    }

    /// Decodes the complete lines pending; returns the bytes used.
    fn csv_lines(&mut self, out: &mut Vec<(u8, u64)>, errors: &mut Vec<ReadError>) -> usize {
        let mut at = 0;
        while let Some(len) = self.pending[at..].iter().position(|&b| b == b'\n') {
            let offset = (self.base as usize) + at;
            let parsed = self.lines.parse(&self.pending[at..at + len], offset);
            match parsed {
                Ok(Some((channel, time_ps))) => {
                    self.detection(channel, time_ps, offset, out, errors)
                }
                Ok(None) => {}
                Err(e) => self.skip(e, errors),
            }
            at += len + 1;
        }
        at
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{csv, Format, TimeTags};
    use std::num::NonZeroU32;

    fn tags() -> TimeTags {
        let mut events = Vec::new();
        for k in 0..500u64 {
            events.push(((k % 3) as u8, 1_000 + k * 7_813));
            if k % 5 == 0 {
                events.push((3, 1_000 + k * 7_813 + 2));
            }
        }
        TimeTags::from_events(events)
    }

    /// Every format decodes to the file reader's detections whatever the cuts of the reads:
    /// single bytes, a prime length, everything at once.
    #[test]
    fn a_stream_cut_anywhere_decodes_as_its_file() {
        let tags = tags();
        for format in [Format::A1, Format::A1Legacy, Format::Ptu, Format::Csv] {
            let bytes = format.write(&tags, NonZeroU32::new(1).unwrap()).unwrap();
            let file = format.read(&bytes).unwrap();
            for cut in [1, 7, 61, bytes.len()] {
                let mut d =
                    StreamDecoder::new(StreamFormat::of(format).unwrap(), ReadOptions::default());
                let (mut out, mut errors) = (Vec::new(), Vec::new());
                for chunk in bytes.chunks(cut) {
                    d.push(chunk, &mut out, &mut errors).unwrap();
                }
                assert!(errors.is_empty(), "{format:?} {cut}: {errors:?}");
                d.finish().unwrap();
                let mut per: BTreeMap<u8, Vec<u64>> = BTreeMap::new();
                for (c, t) in &out {
                    per.entry(*c).or_default().push(*t);
                }
                assert_eq!(per, file.channels, "{format:?} cut {cut}");
                assert_eq!(d.offset(), bytes.len() as u64);
            }
        }
    }

    /// A malformed line is skipped and reported at its byte offset; the stream goes on. A
    /// time that goes backwards on its channel is skipped the same way.
    #[test]
    fn malformed_records_are_skipped_with_their_offsets() {
        let text = b"channel,timestamp_ps\n0,100\n0,x\n1,50\n0,90\n0,200\n";
        let mut d = StreamDecoder::new(StreamFormat::Csv, ReadOptions::default());
        let (mut out, mut errors) = (Vec::new(), Vec::new());
        d.push(text, &mut out, &mut errors).unwrap();
        assert_eq!(out, vec![(0, 100), (1, 50), (0, 200)]);
        assert_eq!(d.malformed, 2);
        assert!(
            matches!(
                errors[0],
                ReadError::BadLine {
                    offset: 27,
                    line: 3,
                    ..
                }
            ),
            "{errors:?}"
        );
        assert!(
            matches!(
                errors[1],
                ReadError::TimeWentBackwards {
                    offset: 36,
                    previous_ps: 100,
                    time_ps: 90,
                    ..
                }
            ),
            "{errors:?}"
        );
        // The same text as a file is refused at the first bad line.
        assert!(csv::read(text).is_err());
    }

    /// A stream that ends inside a record, or inside the PTU header, says where.
    #[test]
    fn a_stream_that_ends_mid_record_says_where() {
        let tags = tags();
        let bytes = ptu::write(&tags, NonZeroU32::new(1).unwrap()).unwrap();
        let mut d = StreamDecoder::new(StreamFormat::Ptu, ReadOptions::default());
        let (mut out, mut errors) = (Vec::new(), Vec::new());
        d.push(&bytes[..40], &mut out, &mut errors).unwrap();
        assert!(!d.header_done());
        let e = d.finish().unwrap_err();
        assert!(matches!(e, ReadError::Truncated { offset: 0, .. }), "{e}");
        d.push(&bytes[40..bytes.len() - 2], &mut out, &mut errors)
            .unwrap();
        assert!(d.header_done());
        let e = d.finish().unwrap_err();
        assert_eq!(
            e,
            ReadError::Truncated {
                offset: bytes.len() - 4,
                expected: "a 4-byte T2 record"
            }
        );
        // A CSV stream without a newline, or a PTU header that never ends, is refused.
        let mut d = StreamDecoder::new(StreamFormat::Csv, ReadOptions::default());
        let long = vec![b'1'; MAX_LINE_BYTES + 1];
        let e = d.push(&long, &mut out, &mut errors).unwrap_err();
        assert!(
            matches!(
                e,
                ReadError::BadLine {
                    offset: 0,
                    line: 1,
                    ..
                }
            ),
            "{e}"
        );
        let mut d = StreamDecoder::new(StreamFormat::Ptu, ReadOptions::default());
        let mut header = bytes[..16].to_vec();
        let mut tag = [0u8; 48];
        tag[..3].copy_from_slice(b"Pad");
        tag[32..36].copy_from_slice(&(-1i32).to_le_bytes());
        tag[36..40].copy_from_slice(&0xFFFF_0008u32.to_le_bytes());
        while header.len() <= MAX_HEADER_BYTES {
            header.extend_from_slice(&tag);
        }
        let e = d.push(&header, &mut out, &mut errors).unwrap_err();
        assert!(
            matches!(
                e,
                ReadError::BadTagValue {
                    tag: "Header_End",
                    ..
                }
            ),
            "{e}"
        );
        // A header that is not PTU stops the decoder.
        let mut d = StreamDecoder::new(StreamFormat::Ptu, ReadOptions::default());
        let e = d
            .push(b"NOTPTU\0\0........", &mut out, &mut errors)
            .unwrap_err();
        assert!(matches!(e, ReadError::BadMagic { .. }), "{e}");
    }
}
