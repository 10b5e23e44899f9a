//! PicoQuant unified TTTR (PTU) files in T2 mode.
//!
//! Layout, all little-endian:
//! - 8 bytes of magic, `PQTTTR\0\0`, then 8 bytes of version string;
//! - 48-byte tags `{char ident[32]; i32 idx; u32 type; i64 value}`. Strings, wide strings,
//!   float arrays and blobs are followed by `value` bytes of payload. The header ends with the
//!   tag `Header_End`;
//! - `TTResult_NumberOfRecords` u32 records, of the type `TTResultFormat_TTTRRecType`, with
//!   times in units of `MeasDesc_GlobalResolution` seconds (a Float8: the i64 holds the f64's
//!   bits). Bytes after the last record are ignored.
//!
//! Every tag lands in [`TimeTags::header`](crate::TimeTags) as text, under its ident, or
//! `ident(idx)` when `idx >= 0`; payloads that are not text are described by their size. The
//! version string is stored under [`VERSION_KEY`].
//!
//! Record types read (see [`record_type`]):
//! - PicoHarp T2: channel in bits 31-28, time in bits 27-0. Channel 15 is special: with the low
//!   nibble 0 it is an overflow of 210 698 240 units, otherwise a marker.
//! - HydraHarp v1 T2, and the "generic" layout of HydraHarp v2, TimeHarp 260 N/P and
//!   MultiHarp: bit 31 special, bits 30-25 channel, bits 24-0 time. Special channel 63 is an
//!   overflow: of 33 552 000 units for HydraHarp v1, and otherwise of 2^25 units times the time
//!   field (once if the field is 0). Special channel 0 is a sync, channels 1-15 markers.
//!
//! Channels are reported as stored, from 0 (the PicoQuant demos print HydraHarp channels from
//! 1). Sync times go to [`TimeTags::sync_ps`](crate::TimeTags); markers and overflows are
//! counted. Markers are coarse and may be out of order by design, so only detections and syncs
//! are checked for going backwards.
//!
//! Times convert to ps as `units * resolution`. When the resolution is a whole number of ps (all
//! current hardware) this is exact integer arithmetic; otherwise it is rounded from f64.

use std::collections::BTreeMap;
use std::num::NonZeroU32;

use crate::{bytes_at, Collector, ReadError, TimeTags, WriteError};

/// The magic bytes a PTU file starts with.
pub const MAGIC: &[u8; 8] = b"PQTTTR\0\0";
/// The header key that holds the file's 8-byte version string.
pub const VERSION_KEY: &str = "PQTTTR_Version";
/// The version string the writer emits.
pub const WRITER_VERSION: &[u8; 8] = b"1.0.00\0\0";

/// The T2 record types this crate reads, as stored in `TTResultFormat_TTTRRecType`.
pub mod record_type {
    /// PicoHarp 300, T2.
    pub const PICOHARP_T2: u32 = 0x0001_0203;
    /// HydraHarp 400 with format version 1, T2.
    pub const HYDRAHARP_V1_T2: u32 = 0x0001_0204;
    /// HydraHarp 400 with format version 2, T2.
    pub const HYDRAHARP_V2_T2: u32 = 0x0101_0204;
    /// TimeHarp 260 N, T2.
    pub const TIMEHARP_260N_T2: u32 = 0x0001_0205;
    /// TimeHarp 260 P, T2.
    pub const TIMEHARP_260P_T2: u32 = 0x0001_0206;
    /// MultiHarp and the generic T2 layout; the type the writer emits.
    pub const GENERIC_T2: u32 = 0x0001_0207;
}

const TAG_BYTES: usize = 48;
const IDENT_BYTES: usize = 32;
const RECORD_BYTES: usize = 4;

const TAG_REC_TYPE: &str = "TTResultFormat_TTTRRecType";
const TAG_NUM_RECORDS: &str = "TTResult_NumberOfRecords";
const TAG_GLOBAL_RES: &str = "MeasDesc_GlobalResolution";
const TAG_HEADER_END: &str = "Header_End";

// Tag types.
const TY_EMPTY8: u32 = 0xFFFF_0008;
const TY_BOOL8: u32 = 0x0000_0008;
const TY_INT8: u32 = 0x1000_0008;
const TY_BITSET64: u32 = 0x1100_0008;
const TY_COLOR8: u32 = 0x1200_0008;
const TY_FLOAT8: u32 = 0x2000_0008;
const TY_TDATETIME: u32 = 0x2100_0008;
const TY_FLOAT8_ARRAY: u32 = 0x2001_FFFF;
const TY_ANSI_STRING: u32 = 0x4001_FFFF;
const TY_WIDE_STRING: u32 = 0x4002_FFFF;
const TY_BINARY_BLOB: u32 = 0xFFFF_FFFF;

const PICOHARP_WRAP: u64 = 210_698_240;
const HYDRAHARP_V1_WRAP: u64 = 33_552_000;
const GENERIC_WRAP: u64 = 1 << 25;
const GENERIC_TIME_MASK: u32 = (1 << 25) - 1;
const GENERIC_CHANNEL_MAX: u8 = 63;
const SPECIAL_BIT: u32 = 1 << 31;
const OVERFLOW_CHANNEL: u8 = 63;
/// A resolution within this fraction of a whole number of ps is taken as that number.
const WHOLE_PS_TOLERANCE: f64 = 1e-6;
/// 2^64, exactly representable as f64; every f64 below it fits a u64.
const TWO_POW_64: f64 = 18_446_744_073_709_551_616.0;

#[derive(Debug, Clone, Copy)]
enum Layout {
    PicoHarp,
    HydraHarpV1,
    Generic,
}

impl Layout {
    fn of(record_type: u32) -> Option<Self> {
        match record_type {
            record_type::PICOHARP_T2 => Some(Self::PicoHarp),
            record_type::HYDRAHARP_V1_T2 => Some(Self::HydraHarpV1),
            record_type::HYDRAHARP_V2_T2
            | record_type::TIMEHARP_260N_T2
            | record_type::TIMEHARP_260P_T2
            | record_type::GENERIC_T2 => Some(Self::Generic),
            _ => None,
        }
    }
}

/// The length of one time unit.
#[derive(Debug, Clone, Copy)]
enum Resolution {
    WholePs(u64),
    Ps(f64),
}

impl Resolution {
    fn from_seconds(seconds: f64) -> Option<Self> {
        let ps = seconds * 1e12;
        if !ps.is_finite() || ps <= 0.0 {
            return None;
        }
        let whole = ps.round();
        // A unit of 2^64 ps or more would saturate the cast to u64; as f64 it reports the
        // overflow of every time but 0.
        if (1.0..TWO_POW_64).contains(&whole) && (ps - whole).abs() <= WHOLE_PS_TOLERANCE * whole {
            Some(Self::WholePs(whole as u64))
        } else {
            Some(Self::Ps(ps))
        }
    }

    fn to_ps(self, units: u64) -> Option<u64> {
        match self {
            Self::WholePs(res) => units.checked_mul(res),
            Self::Ps(res) => {
                let ps = (units as f64 * res).round();
                (ps < TWO_POW_64).then_some(ps as u64)
            }
        }
    }
}

/// The text of a NUL-terminated byte string.
fn c_string(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// The text of a NUL-terminated UTF-16LE string.
fn wide_string(bytes: &[u8]) -> String {
    let units = bytes
        .chunks_exact(2)
        .map(|p| u16::from_le_bytes([p[0], p[1]]))
        .take_while(|&u| u != 0);
    char::decode_utf16(units)
        .map(|c| c.unwrap_or(char::REPLACEMENT_CHARACTER))
        .collect()
}

/// The header fields the record decoder needs.
pub(crate) struct Header {
    layout: Layout,
    /// `TTResult_NumberOfRecords`.
    pub(crate) records: u64,
    resolution: Resolution,
    /// Where the records start.
    pub(crate) records_offset: usize,
}

/// Reads the header of `data`, its fields into `fields`. Shared with the stream decoder.
pub(crate) fn read_header(
    data: &[u8],
    fields: &mut BTreeMap<String, String>,
) -> Result<Header, ReadError> {
    let magic = bytes_at::<8>(data, 0).ok_or(ReadError::Truncated {
        offset: 0,
        expected: "the 8-byte magic PQTTTR\\0\\0",
    })?;
    if &magic != MAGIC {
        return Err(ReadError::BadMagic {
            offset: 0,
            expected: "PQTTTR\\0\\0",
        });
    }
    let version = bytes_at::<8>(data, 8).ok_or(ReadError::Truncated {
        offset: 8,
        expected: "an 8-byte version string",
    })?;
    fields.insert(VERSION_KEY.to_owned(), c_string(&version));

    let mut record_type = None;
    let mut records = None;
    let mut resolution = None;
    let mut offset = 16;
    loop {
        let tag = bytes_at::<TAG_BYTES>(data, offset).ok_or(ReadError::Truncated {
            offset,
            expected: "a 48-byte PTU tag (the header ends with Header_End)",
        })?;
        let ident = c_string(&tag[..IDENT_BYTES]);
        let idx = i32::from_le_bytes([tag[32], tag[33], tag[34], tag[35]]);
        let tag_type = u32::from_le_bytes([tag[36], tag[37], tag[38], tag[39]]);
        let value = i64::from_le_bytes([
            tag[40], tag[41], tag[42], tag[43], tag[44], tag[45], tag[46], tag[47],
        ]);
        let payload_start = offset + TAG_BYTES;
        let mut payload_len = 0;
        let text = match tag_type {
            TY_EMPTY8 => String::new(),
            TY_BOOL8 => (value != 0).to_string(),
            TY_INT8 => value.to_string(),
            TY_BITSET64 | TY_COLOR8 => format!("{:#018x}", value as u64),
            // TDateTime is days since 1899-12-30, kept as the number.
            TY_FLOAT8 | TY_TDATETIME => f64::from_bits(value as u64).to_string(),
            TY_FLOAT8_ARRAY | TY_ANSI_STRING | TY_WIDE_STRING | TY_BINARY_BLOB => {
                let available = data.len() - payload_start;
                let length = u64::try_from(value).map_err(|_| ReadError::BadTagValue {
                    offset,
                    tag: "payload length",
                    expected: "a non-negative length",
                })?;
                let len = usize::try_from(length)
                    .ok()
                    .filter(|&len| len <= available)
                    .ok_or(ReadError::LengthPastEnd {
                        offset: offset + 40,
                        length,
                        available,
                    })?;
                payload_len = len;
                let payload = &data[payload_start..payload_start + len];
                match tag_type {
                    TY_ANSI_STRING => c_string(payload),
                    TY_WIDE_STRING => wide_string(payload),
                    TY_FLOAT8_ARRAY => format!("<{} float8 values>", len / 8),
                    _ => format!("<{len} bytes of binary data>"),
                }
            }
            _ => {
                return Err(ReadError::UnknownTagType {
                    offset: offset + 36,
                    tag_type,
                })
            }
        };
        match ident.as_str() {
            TAG_REC_TYPE => {
                let rt = u32::try_from(value)
                    .ok()
                    .filter(|_| tag_type == TY_INT8)
                    .ok_or(ReadError::BadTagValue {
                        offset,
                        tag: TAG_REC_TYPE,
                        expected: "an Int8 record type that fits 32 bits",
                    })?;
                let layout = Layout::of(rt).ok_or(ReadError::UnsupportedRecordType {
                    offset: offset + 40,
                    record_type: rt,
                })?;
                record_type = Some(layout);
            }
            TAG_NUM_RECORDS => {
                records = Some(
                    u64::try_from(value)
                        .ok()
                        .filter(|_| tag_type == TY_INT8)
                        .ok_or(ReadError::BadTagValue {
                            offset,
                            tag: TAG_NUM_RECORDS,
                            expected: "a non-negative Int8",
                        })?,
                );
            }
            TAG_GLOBAL_RES => {
                resolution = Some(
                    Some(f64::from_bits(value as u64))
                        .filter(|_| tag_type == TY_FLOAT8)
                        .and_then(Resolution::from_seconds)
                        .ok_or(ReadError::BadTagValue {
                            offset,
                            tag: TAG_GLOBAL_RES,
                            expected: "a positive, finite Float8 in seconds",
                        })?,
                );
            }
            _ => {}
        }
        let key = if idx >= 0 {
            format!("{ident}({idx})")
        } else {
            ident.clone()
        };
        fields.insert(key, text);
        offset = payload_start + payload_len;
        if ident == TAG_HEADER_END {
            break;
        }
    }
    let missing = |tag| ReadError::MissingTag { offset, tag };
    Ok(Header {
        layout: record_type.ok_or(missing(TAG_REC_TYPE))?,
        records: records.ok_or(missing(TAG_NUM_RECORDS))?,
        resolution: resolution.ok_or(missing(TAG_GLOBAL_RES))?,
        records_offset: offset,
    })
}

/// Reads a PTU file in T2 mode.
pub fn read(data: &[u8]) -> Result<TimeTags, ReadError> {
    let mut out = Collector::new();
    let header = read_header(data, &mut out.header)?;
    let mut decoder = T2Decoder::new(&header);
    let mut offset = header.records_offset;
    // Bounded by the input: each pass consumes 4 bytes or fails.
    for _ in 0..header.records {
        let record = u32::from_le_bytes(bytes_at::<RECORD_BYTES>(data, offset).ok_or(
            ReadError::Truncated {
                offset,
                expected: "a 4-byte T2 record (TTResult_NumberOfRecords counts more)",
            },
        )?);
        match decoder.record(record, offset, &mut out.counts)? {
            T2Record::Detection { channel, time_ps } => out.detection(channel, time_ps, offset)?,
            T2Record::Sync { time_ps } => out.sync(time_ps, offset)?,
            T2Record::None => {}
        }
        offset += RECORD_BYTES;
    }
    Ok(out.finish())
}

/// What one T2 record carries, for the caller to collect.
pub(crate) enum T2Record {
    /// A detection.
    Detection {
        /// The channel.
        channel: u8,
        /// The time, ps.
        time_ps: u64,
    },
    /// A sync input time.
    Sync {
        /// The time, ps.
        time_ps: u64,
    },
    /// An overflow or a marker (counted), nothing to collect.
    None,
}

/// Decodes T2 records one at a time, carrying the overflow count between them: the file
/// reader's and the stream decoder's ([`crate::stream`]) one record loop.
#[derive(Debug)]
pub(crate) struct T2Decoder {
    layout: Layout,
    resolution: Resolution,
    overflow_units: u64,
}

/// The bytes of one T2 record.
pub(crate) const RECORD_LEN: usize = RECORD_BYTES;

impl T2Decoder {
    pub(crate) fn new(header: &Header) -> Self {
        T2Decoder {
            layout: header.layout,
            resolution: header.resolution,
            overflow_units: 0,
        }
    }

    /// Decodes the record at `offset`, counting overflows and markers in `counts`.
    pub(crate) fn record(
        &mut self,
        record: u32,
        offset: usize,
        counts: &mut crate::Counts,
    ) -> Result<T2Record, ReadError> {
        let overflow = ReadError::CounterOverflow { offset };
        let resolution = self.resolution;
        let time_ps = |overflow_units: u64, time: u32| {
            overflow_units
                .checked_add(u64::from(time))
                .and_then(|units| resolution.to_ps(units))
                .ok_or(overflow.clone())
        };
        match self.layout {
            Layout::PicoHarp => {
                let channel = (record >> 28) as u8;
                let time = record & 0x0FFF_FFFF;
                if channel != 0xF {
                    let time_ps = time_ps(self.overflow_units, time)?;
                    return Ok(T2Record::Detection { channel, time_ps });
                } else if record & 0xF == 0 {
                    self.overflow_units = self
                        .overflow_units
                        .checked_add(PICOHARP_WRAP)
                        .ok_or(overflow.clone())?;
                    counts.overflows += 1;
                } else {
                    counts.markers += 1;
                }
            }
            Layout::HydraHarpV1 | Layout::Generic => {
                let channel = ((record >> 25) & 0x3F) as u8;
                let time = record & GENERIC_TIME_MASK;
                if record & SPECIAL_BIT == 0 {
                    let time_ps = time_ps(self.overflow_units, time)?;
                    return Ok(T2Record::Detection { channel, time_ps });
                }
                match channel {
                    OVERFLOW_CHANNEL => {
                        let (wrap, count) = match self.layout {
                            Layout::HydraHarpV1 => (HYDRAHARP_V1_WRAP, 1),
                            _ => (GENERIC_WRAP, u64::from(time.max(1))),
                        };
                        self.overflow_units = self
                            .overflow_units
                            .checked_add(wrap * count)
                            .ok_or(overflow.clone())?;
                        counts.overflows += count;
                    }
                    0 => {
                        let time_ps = time_ps(self.overflow_units, time)?;
                        return Ok(T2Record::Sync { time_ps });
                    }
                    1..=15 => counts.markers += 1,
                    _ => return Err(ReadError::ReservedSpecial { offset, channel }),
                }
            }
        }
        Ok(T2Record::None)
    }
}

fn push_tag(out: &mut Vec<u8>, ident: &str, tag_type: u32, value: i64) {
    let mut name = [0u8; IDENT_BYTES];
    name[..ident.len()].copy_from_slice(ident.as_bytes());
    out.extend_from_slice(&name);
    out.extend_from_slice(&(-1i32).to_le_bytes());
    out.extend_from_slice(&tag_type.to_le_bytes());
    out.extend_from_slice(&value.to_le_bytes());
}

/// The name the writer puts in `CreatorSW_Name`.
const CREATOR: &str = "skyclock";

/// Writes `tags` (detections and syncs) as a PTU file with generic T2 records
/// ([`record_type::GENERIC_T2`]) and a time unit of `resolution_ps`.
///
/// Times are rounded to the nearest unit (halves up), so with a 1 ps unit every time is kept
/// exactly. The header holds the record type, the record count, the resolution, the
/// measurement mode (2, T2) and the creator name; markers are not written. Fails on a channel
/// above 63 or a time whose unit count, times the unit, exceeds 2^64 - 1 ps.
pub fn write(tags: &TimeTags, resolution_ps: NonZeroU32) -> Result<Vec<u8>, WriteError> {
    const FORMAT: &str = "PTU";
    let res = u64::from(resolution_ps.get());
    // (time_ps, record without time): syncs sort before detections at the same time.
    let mut events: Vec<(u64, u32)> = Vec::with_capacity(tags.events() + tags.sync_ps.len());
    events.extend(tags.sync_ps.iter().map(|&t| (t, SPECIAL_BIT)));
    for (&channel, times) in &tags.channels {
        if channel > GENERIC_CHANNEL_MAX {
            return Err(WriteError::ChannelOutOfRange {
                format: FORMAT,
                channel,
                max: GENERIC_CHANNEL_MAX,
            });
        }
        events.extend(times.iter().map(|&t| (t, u32::from(channel) << 25)));
    }
    events.sort_by_key(|&(t, record)| (t, record & !SPECIAL_BIT, record & SPECIAL_BIT == 0));

    let max_units = u64::MAX / res;
    let mut records: Vec<u32> = Vec::with_capacity(events.len());
    let mut wraps: u64 = 0;
    for (time_ps, record) in events {
        let units = u64::try_from((u128::from(time_ps) + u128::from(res / 2)) / u128::from(res))
            .ok()
            .filter(|&u| u <= max_units)
            .ok_or(WriteError::TimeOutOfRange {
                format: FORMAT,
                channel: ((record >> 25) & 0x3F) as u8,
                time_ps,
                max_ps: max_units * res,
            })?;
        let target = units / GENERIC_WRAP;
        while wraps < target {
            // A time field of 0 would mean one overflow; the largest field is 2^25 - 1.
            let n = (target - wraps).min(u64::from(GENERIC_TIME_MASK));
            records.push(SPECIAL_BIT | (u32::from(OVERFLOW_CHANNEL) << 25) | n as u32);
            wraps += n;
        }
        records.push(record | (units % GENERIC_WRAP) as u32);
    }

    let mut out = Vec::with_capacity(16 + 8 * TAG_BYTES + records.len() * RECORD_BYTES);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(WRITER_VERSION);
    let mut creator = CREATOR.as_bytes().to_vec();
    // NUL-terminated and padded to 8 bytes, as PicoQuant's software writes strings.
    creator.resize((creator.len() / 8 + 1) * 8, 0);
    push_tag(
        &mut out,
        "CreatorSW_Name",
        TY_ANSI_STRING,
        creator.len() as i64,
    );
    out.extend_from_slice(&creator);
    push_tag(&mut out, "Measurement_Mode", TY_INT8, 2);
    push_tag(
        &mut out,
        TAG_REC_TYPE,
        TY_INT8,
        i64::from(record_type::GENERIC_T2),
    );
    push_tag(&mut out, TAG_NUM_RECORDS, TY_INT8, records.len() as i64);
    let seconds = res as f64 * 1e-12;
    push_tag(
        &mut out,
        TAG_GLOBAL_RES,
        TY_FLOAT8,
        seconds.to_bits() as i64,
    );
    push_tag(
        &mut out,
        "MeasDesc_Resolution",
        TY_FLOAT8,
        seconds.to_bits() as i64,
    );
    push_tag(&mut out, TAG_HEADER_END, TY_EMPTY8, 0);
    for record in records {
        out.extend_from_slice(&record.to_le_bytes());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Stream;

    /// A PTU file with the three required tags (`extra` tags go first) and `records`.
    fn file(record_type: u32, resolution_s: f64, extra: &[u8], records: &[u32]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(b"1.0.00\0\0");
        out.extend_from_slice(extra);
        push_tag(&mut out, TAG_REC_TYPE, TY_INT8, i64::from(record_type));
        push_tag(&mut out, TAG_NUM_RECORDS, TY_INT8, records.len() as i64);
        push_tag(
            &mut out,
            TAG_GLOBAL_RES,
            TY_FLOAT8,
            resolution_s.to_bits() as i64,
        );
        push_tag(&mut out, TAG_HEADER_END, TY_EMPTY8, 0);
        for r in records {
            out.extend_from_slice(&r.to_le_bytes());
        }
        out
    }

    fn special(channel: u32, time: u32) -> u32 {
        SPECIAL_BIT | (channel << 25) | time
    }

    const HEADER_END: usize = 16 + 4 * TAG_BYTES;

    #[test]
    fn picoharp_t2_overflows_and_markers() {
        let records = [
            100,                      // channel 0, 100 units
            (1 << 28) | 7,            // channel 1
            (0xF << 28) | 0x123_4560, // overflow: low nibble 0
            (0xF << 28) | 0x3,        // marker
            (2 << 28) | 5,
        ];
        let tags = read(&file(record_type::PICOHARP_T2, 4e-12, &[], &records)).unwrap();
        assert_eq!(tags.channels[&0], vec![400]);
        assert_eq!(tags.channels[&1], vec![28]);
        assert_eq!(tags.channels[&2], vec![(PICOHARP_WRAP + 5) * 4]);
        assert_eq!(tags.counts.overflows, 1);
        assert_eq!(tags.counts.markers, 1);
        assert!(tags.sync_ps.is_empty());
    }

    #[test]
    fn hydraharp_v1_overflow_is_always_one_wrap() {
        let records = [special(63, 9), 3 << 25 | 2];
        let tags = read(&file(record_type::HYDRAHARP_V1_T2, 1e-12, &[], &records)).unwrap();
        assert_eq!(tags.channels[&3], vec![HYDRAHARP_V1_WRAP + 2]);
        assert_eq!(tags.counts.overflows, 1);
    }

    #[test]
    fn generic_overflow_sync_and_markers() {
        for rt in [
            record_type::HYDRAHARP_V2_T2,
            record_type::TIMEHARP_260N_T2,
            record_type::TIMEHARP_260P_T2,
            record_type::GENERIC_T2,
        ] {
            let records = [
                special(0, 10),  // sync
                special(63, 0),  // one overflow
                special(63, 3),  // three more
                special(5, 1),   // marker
                special(15, 2),  // marker
                (62 << 25) | 11, // channel 62
                special(0, 12),  // sync
            ];
            let tags = read(&file(rt, 5e-12, &[], &records)).unwrap();
            assert_eq!(tags.sync_ps, vec![50, (4 * GENERIC_WRAP + 12) * 5]);
            assert_eq!(tags.channels[&62], vec![(4 * GENERIC_WRAP + 11) * 5]);
            assert_eq!(tags.counts.overflows, 4);
            assert_eq!(tags.counts.markers, 2);
        }
    }

    #[test]
    fn header_tags_become_text() {
        let mut extra = Vec::new();
        push_tag(&mut extra, "Title", TY_ANSI_STRING, 8);
        extra.extend_from_slice(b"run 7\0\0\0");
        let wide: Vec<u8> = "Köln\0".encode_utf16().flat_map(u16::to_le_bytes).collect();
        push_tag(&mut extra, "Comment", TY_WIDE_STRING, wide.len() as i64);
        extra.extend_from_slice(&wide);
        let idx_at = extra.len();
        push_tag(&mut extra, "HW_Serial", TY_INT8, 1234);
        extra[idx_at + 32..idx_at + 36].copy_from_slice(&2i32.to_le_bytes());
        push_tag(&mut extra, "Blob", TY_BINARY_BLOB, 3);
        extra.extend_from_slice(&[1, 2, 3]);
        push_tag(&mut extra, "Flag", TY_BOOL8, 1);
        let tags = read(&file(record_type::GENERIC_T2, 1e-12, &extra, &[])).unwrap();
        let h = &tags.header;
        assert_eq!(h["Title"], "run 7");
        assert_eq!(h["Comment"], "Köln");
        assert_eq!(h["HW_Serial(2)"], "1234");
        assert_eq!(h["Blob"], "<3 bytes of binary data>");
        assert_eq!(h["Flag"], "true");
        assert_eq!(h[TAG_REC_TYPE], "66055"); // 0x00010207
        assert_eq!(h[TAG_GLOBAL_RES], "0.000000000001");
        assert_eq!(h[VERSION_KEY], "1.0.00");
    }

    #[test]
    fn non_whole_resolution_rounds_from_f64() {
        let tags = read(&file(record_type::GENERIC_T2, 2.5e-12, &[], &[3])).unwrap();
        assert_eq!(tags.channels[&0], vec![8]); // 7.5 rounds up
    }

    #[test]
    fn round_trip_generic_t2() {
        let mut tags = TimeTags::from_events(
            (0..2000u64).map(|i| ((i % 64) as u8, i * i * 7_919 * 5 + (i % 3) * 5)),
        );
        // Late enough for many overflow records, and a multiple of both units.
        tags.channels
            .get_mut(&1)
            .unwrap()
            .push(u64::MAX / 2 / 5 * 5);
        tags.sync_ps = (0..100).map(|i| i * 12_500).collect();
        for res in [1, 5] {
            let bytes = write(&tags, NonZeroU32::new(res).unwrap()).unwrap();
            let back = read(&bytes).unwrap();
            assert_eq!(back.channels, tags.channels, "resolution {res} ps");
            assert_eq!(back.sync_ps, tags.sync_ps);
            assert_eq!(back.header["CreatorSW_Name"], CREATOR);
            assert_eq!(back.header["Measurement_Mode"], "2");
            assert!(back.counts.overflows >= u64::MAX / 2 / u64::from(res) / GENERIC_WRAP);
        }
    }

    #[test]
    fn writer_rounds_to_the_unit_and_checks_range() {
        let tags = TimeTags::from_events([(0, 12), (0, 13)]);
        let back = read(&write(&tags, NonZeroU32::new(5).unwrap()).unwrap()).unwrap();
        assert_eq!(back.channels[&0], vec![10, 15]);
        assert!(matches!(
            write(&TimeTags::from_events([(64, 0)]), NonZeroU32::MIN),
            Err(WriteError::ChannelOutOfRange { channel: 64, .. })
        ));
        assert!(matches!(
            write(
                &TimeTags::from_events([(0, u64::MAX)]),
                NonZeroU32::new(10).unwrap()
            ),
            Err(WriteError::TimeOutOfRange { .. })
        ));
    }

    #[test]
    fn wrong_magic() {
        let mut data = file(record_type::GENERIC_T2, 1e-12, &[], &[]);
        data[0] = b'X';
        assert_eq!(
            read(&data),
            Err(ReadError::BadMagic {
                offset: 0,
                expected: "PQTTTR\\0\\0"
            })
        );
    }

    #[test]
    fn truncation_at_every_length_is_an_error_with_its_offset() {
        let data = file(record_type::GENERIC_T2, 1e-12, &[], &[1, 2, 3]);
        for len in 0..data.len() {
            match read(&data[..len]) {
                Err(ReadError::Truncated { offset, .. }) => assert!(offset <= len, "len {len}"),
                other => panic!("len {len}: {other:?}"),
            }
        }
        assert_eq!(
            read(&data[..data.len() - 1]),
            Err(ReadError::Truncated {
                offset: HEADER_END + 8,
                expected: "a 4-byte T2 record (TTResult_NumberOfRecords counts more)"
            })
        );
    }

    #[test]
    fn string_length_past_the_end() {
        let mut extra = Vec::new();
        push_tag(&mut extra, "Title", TY_ANSI_STRING, 1 << 40);
        let data = file(record_type::GENERIC_T2, 1e-12, &extra, &[]);
        assert_eq!(
            read(&data),
            Err(ReadError::LengthPastEnd {
                offset: 16 + 40,
                length: 1 << 40,
                available: data.len() - 16 - TAG_BYTES
            })
        );
        let mut extra = Vec::new();
        push_tag(&mut extra, "Title", TY_WIDE_STRING, -8);
        assert!(matches!(
            read(&file(record_type::GENERIC_T2, 1e-12, &extra, &[])),
            Err(ReadError::BadTagValue { offset: 16, .. })
        ));
    }

    #[test]
    fn unknown_tag_type() {
        let mut extra = Vec::new();
        push_tag(&mut extra, "Odd", 0x3000_0008, 0);
        assert_eq!(
            read(&file(record_type::GENERIC_T2, 1e-12, &extra, &[])),
            Err(ReadError::UnknownTagType {
                offset: 16 + 36,
                tag_type: 0x3000_0008
            })
        );
    }

    #[test]
    fn unknown_and_t3_record_types() {
        for rt in [0x0001_0303, 0x0001_0307, 0xDEAD_BEEF] {
            assert_eq!(
                read(&file(rt, 1e-12, &[], &[])),
                Err(ReadError::UnsupportedRecordType {
                    offset: 16 + 40,
                    record_type: rt
                })
            );
        }
    }

    #[test]
    fn missing_and_bad_tags() {
        let mut data = MAGIC.to_vec();
        data.extend_from_slice(b"1.0.00\0\0");
        push_tag(&mut data, TAG_HEADER_END, TY_EMPTY8, 0);
        assert_eq!(
            read(&data),
            Err(ReadError::MissingTag {
                offset: 16 + TAG_BYTES,
                tag: TAG_REC_TYPE
            })
        );
        for res in [0.0, -1e-12, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                read(&file(record_type::GENERIC_T2, res, &[], &[])),
                Err(ReadError::BadTagValue {
                    tag: TAG_GLOBAL_RES,
                    ..
                })
            ));
        }
    }

    #[test]
    fn backwards_time_and_reserved_special() {
        let data = file(record_type::GENERIC_T2, 1e-12, &[], &[100, 1 << 25, 99]);
        assert_eq!(
            read(&data),
            Err(ReadError::TimeWentBackwards {
                offset: HEADER_END + 8,
                stream: Stream::Channel(0),
                previous_ps: 100,
                time_ps: 99
            })
        );
        let data = file(
            record_type::GENERIC_T2,
            1e-12,
            &[],
            &[special(0, 9), special(0, 8)],
        );
        assert!(matches!(
            read(&data),
            Err(ReadError::TimeWentBackwards {
                stream: Stream::Sync,
                ..
            })
        ));
        let data = file(record_type::GENERIC_T2, 1e-12, &[], &[special(16, 0)]);
        assert_eq!(
            read(&data),
            Err(ReadError::ReservedSpecial {
                offset: HEADER_END,
                channel: 16
            })
        );
    }

    /// A unit of 2^64 ps or more (here 10^10 s) was cast to u64 as whole ps, which saturates:
    /// one unit then read as 2^64 - 1 ps instead of failing as a time beyond 2^64 ps.
    #[test]
    fn unit_beyond_2_pow_64_ps_overflows_instead_of_saturating() {
        let data = file(record_type::GENERIC_T2, 1e10, &[], &[0, 1]);
        assert_eq!(
            read(&data),
            Err(ReadError::CounterOverflow {
                offset: HEADER_END + 4
            })
        );
        // Just below 2^64 ps a unit is still whole and exact.
        let seconds = 1.8e7;
        let tags = read(&file(record_type::GENERIC_T2, seconds, &[], &[1])).unwrap();
        assert_eq!(tags.channels[&0], vec![18_000_000_000_000_000_000]);
    }

    #[test]
    fn overflow_counter_overflow() {
        // One second per unit: one wrap is 2^25 * 10^12 ps, past 2^64.
        let data = file(record_type::GENERIC_T2, 1.0, &[], &[special(63, 1), 0]);
        assert_eq!(
            read(&data),
            Err(ReadError::CounterOverflow {
                offset: HEADER_END + 4
            })
        );
        // The counter itself: 2^39 + 1 wraps of 2^25 units.
        let max = special(63, GENERIC_TIME_MASK);
        let wraps = (1u64 << 39) / u64::from(GENERIC_TIME_MASK) + 2;
        let records = vec![max; wraps as usize];
        let data = file(record_type::GENERIC_T2, 1e-12, &[], &records);
        assert!(matches!(
            read(&data),
            Err(ReadError::CounterOverflow { .. })
        ));
    }
}
