//! The S-Fifteen / qcrypto "a1" binary format.
//!
//! A file is a sequence of 8-byte events with no header. Each event is the little-endian u64
//! `event = (t << 10) | flags`:
//! - `t` (bits 63-10) is the time in units of 1/256 ns;
//! - bits 3-0 are the detector pattern: channel `i` fired when bit `i` is set. An event with
//!   several bits set is one detection per set bit, all at the same time;
//! - bit 4 flags a rollover event, which marks the tagger's internal time wrap and is not a
//!   detection. The reader drops flagged events, as S-Fifteen's own qcrypto tools (readevents,
//!   chopper) do, and counts them in [`Counts::rollovers`](crate::Counts). With
//!   [`Options::keep_flagged`] it reads their pattern bits like any other event's (still
//!   counting them); `t` is already the full 54-bit time either way, so no correction is
//!   applied;
//! - bits 9-5 carry nothing this crate uses; the reader ignores them and the writer writes 0.
//!
//! The [`Variant::Legacy`] files store the same u64 with its two 32-bit halves swapped: the high
//! half (a little-endian u32) first, then the low half.
//!
//! # Time conversion
//!
//! `t` converts to picoseconds as `t * 1000 / 256`, rounded to the nearest ps, halves up
//! ([`t_to_ps`]). The writer inverts it as `ps * 256 / 1000` rounded to the nearest unit
//! ([`ps_to_t`]). One unit is 3.906 25 ps, so every time read from an a1 file survives a write
//! and a read unchanged, while a time from another source moves to the nearest a1 unit.

use crate::{bytes_at, Collector, ReadError, TimeTags, WriteError};

/// The byte order of the two 32-bit halves of an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The u64 is little-endian: the low half first.
    Standard,
    /// The high half first, then the low half, each a little-endian u32.
    Legacy,
}

const EVENT_BYTES: usize = 8;
const TIME_SHIFT: u32 = 10;
const PATTERN_MASK: u64 = 0xF;
const ROLLOVER_FLAG: u64 = 0x10;
/// The largest `t` an event can hold (54 bits).
pub const T_MAX: u64 = u64::MAX >> TIME_SHIFT;
/// The highest channel: the pattern has four bits.
pub const CHANNEL_MAX: u8 = 3;

/// Converts a time in a1 units (1/256 ns) to ps: `t * 1000 / 256`, rounded to the nearest ps,
/// halves up. Exact for every `t` up to [`T_MAX`].
pub fn t_to_ps(t: u64) -> u64 {
    // 1000/256 = 125/32; in u128 so that no `t` can overflow.
    let ps = (u128::from(t) * 125 + 16) / 32;
    u64::try_from(ps).unwrap_or(u64::MAX)
}

/// Converts a time in ps to a1 units, `ps * 256 / 1000` rounded to the nearest unit, or `None`
/// when it exceeds [`T_MAX`].
pub fn ps_to_t(ps: u64) -> Option<u64> {
    // 256/1000 = 32/125; 125 is odd, so `ps * 32 / 125` is never exactly half-way.
    let t = (u128::from(ps) * 32 + 62) / 125;
    u64::try_from(t).ok().filter(|&t| t <= T_MAX)
}

fn decode(raw: [u8; EVENT_BYTES], variant: Variant) -> u64 {
    match variant {
        Variant::Standard => u64::from_le_bytes(raw),
        Variant::Legacy => {
            let first = u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]);
            let second = u32::from_le_bytes([raw[4], raw[5], raw[6], raw[7]]);
            (u64::from(first) << 32) | u64::from(second)
        }
    }
}

fn encode(event: u64, variant: Variant) -> [u8; EVENT_BYTES] {
    match variant {
        Variant::Standard => event.to_le_bytes(),
        Variant::Legacy => {
            let mut raw = [0; EVENT_BYTES];
            raw[..4].copy_from_slice(&((event >> 32) as u32).to_le_bytes());
            raw[4..].copy_from_slice(&(event as u32).to_le_bytes());
            raw
        }
    }
}

/// How [`read_with`] treats the events it may drop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Options {
    /// Read the pattern bits of events with the rollover flag (bit 4) as detections, instead of
    /// dropping those events (the default). They are counted in
    /// [`Counts::rollovers`](crate::Counts) either way.
    pub keep_flagged: bool,
}

/// Reads an a1 file with the default [`Options`]: events with the rollover flag are dropped
/// (and counted).
///
/// Fails if the length is not a multiple of 8 (a truncated last event) or if a channel's time
/// goes backwards.
pub fn read(data: &[u8], variant: Variant) -> Result<TimeTags, ReadError> {
    read_with(data, variant, Options::default())
}

/// Reads an a1 file. Every event is counted once: a flagged event in
/// [`Counts::rollovers`](crate::Counts) (dropped unless [`Options::keep_flagged`]), an
/// unflagged event without a detector bit in `empty_records`, any other event as one detection
/// per set pattern bit.
///
/// Fails if the length is not a multiple of 8 (a truncated last event) or if a channel's time
/// goes backwards (among the events read; a dropped event's time is not checked).
pub fn read_with(data: &[u8], variant: Variant, options: Options) -> Result<TimeTags, ReadError> {
    let mut out = Collector::new();
    for offset in (0..data.len()).step_by(EVENT_BYTES) {
        let raw = bytes_at::<EVENT_BYTES>(data, offset).ok_or(ReadError::Truncated {
            offset,
            expected: "an 8-byte a1 event",
        })?;
        let (pattern, time_ps) = decode_event(raw, variant, options, &mut out.counts);
        for channel in (0..=CHANNEL_MAX).filter(|c| pattern & (1 << c) != 0) {
            out.detection(channel, time_ps, offset)?;
        }
    }
    Ok(out.finish())
}

/// One event's detector pattern (0 when it carries no detection, or is dropped) and its time
/// in ps, counting it in `counts` as [`read_with`] documents. Shared with the stream decoder
/// ([`crate::stream`]).
pub(crate) fn decode_event(
    raw: [u8; EVENT_BYTES],
    variant: Variant,
    options: Options,
    counts: &mut crate::Counts,
) -> (u64, u64) {
    let event = decode(raw, variant);
    let pattern = event & PATTERN_MASK;
    if event & ROLLOVER_FLAG != 0 {
        counts.rollovers += 1;
        if !options.keep_flagged {
            return (0, 0);
        }
    } else if pattern == 0 {
        counts.empty_records += 1;
    }
    (pattern, t_to_ps(event >> TIME_SHIFT))
}

/// The bytes of one a1 event.
pub(crate) const EVENT_LEN: usize = EVENT_BYTES;

/// Writes the detections of `tags` as an a1 file, in time order.
///
/// Detections on different channels that fall on the same a1 unit share one event. Fails on a
/// channel above [`CHANNEL_MAX`], a time beyond [`T_MAX`] units, or any sync time.
pub fn write(tags: &TimeTags, variant: Variant) -> Result<Vec<u8>, WriteError> {
    const FORMAT: &str = "a1";
    if !tags.sync_ps.is_empty() {
        return Err(WriteError::SyncUnsupported {
            format: FORMAT,
            count: tags.sync_ps.len(),
        });
    }
    let mut out = Vec::with_capacity(tags.events() * EVENT_BYTES);
    // The event being built: its time and pattern.
    let mut pending: Option<(u64, u64)> = None;
    for (channel, time_ps) in tags.merged() {
        if channel > CHANNEL_MAX {
            return Err(WriteError::ChannelOutOfRange {
                format: FORMAT,
                channel,
                max: CHANNEL_MAX,
            });
        }
        let t = ps_to_t(time_ps).ok_or(WriteError::TimeOutOfRange {
            format: FORMAT,
            channel,
            time_ps,
            max_ps: t_to_ps(T_MAX),
        })?;
        let bit = 1 << channel;
        pending = match pending {
            Some((pt, pattern)) if pt == t && pattern & bit == 0 => Some((t, pattern | bit)),
            Some((pt, pattern)) => {
                out.extend_from_slice(&encode((pt << TIME_SHIFT) | pattern, variant));
                Some((t, bit))
            }
            None => Some((t, bit)),
        };
    }
    if let Some((t, pattern)) = pending {
        out.extend_from_slice(&encode((t << TIME_SHIFT) | pattern, variant));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Stream;

    fn event_bytes(t: u64, flags: u64, variant: Variant) -> [u8; 8] {
        encode((t << TIME_SHIFT) | flags, variant)
    }

    #[test]
    fn conversion_rounds_to_nearest_ps() {
        assert_eq!(t_to_ps(0), 0);
        assert_eq!(t_to_ps(1), 4); // 3.906 25
        assert_eq!(t_to_ps(2), 8); // 7.8125
        assert_eq!(t_to_ps(128), 500); // exact
        assert_eq!(t_to_ps(256), 1000);
        // t = 16 is 62.5 ps exactly: halves round up.
        assert_eq!(t_to_ps(16), 63);
        // (2^54 - 1) * 1000 / 256 = 70 368 744 177 663 996.09
        assert_eq!(t_to_ps(T_MAX), 70_368_744_177_663_996);
        assert_eq!(ps_to_t(1000), Some(256));
        assert_eq!(ps_to_t(4), Some(1));
        assert_eq!(ps_to_t(1), Some(0));
        assert_eq!(ps_to_t(2), Some(1));
        assert_eq!(ps_to_t(u64::MAX), None);
    }

    #[test]
    fn every_a1_time_survives_ps_and_back() {
        for t in (0..100_000).chain(T_MAX - 1000..=T_MAX) {
            assert_eq!(ps_to_t(t_to_ps(t)), Some(t), "t = {t}");
        }
    }

    #[test]
    fn legacy_swaps_the_halves() {
        let event = 0x0123_4567_89AB_CDEF;
        assert_eq!(
            encode(event, Variant::Legacy),
            [0x67, 0x45, 0x23, 0x01, 0xEF, 0xCD, 0xAB, 0x89]
        );
        assert_eq!(
            decode(encode(event, Variant::Legacy), Variant::Legacy),
            event
        );
        assert_eq!(
            decode(encode(event, Variant::Standard), Variant::Standard),
            event
        );
    }

    #[test]
    fn several_bits_are_several_detections_at_one_time() {
        let data = event_bytes(256, 0b1011, Variant::Standard);
        let tags = read(&data, Variant::Standard).unwrap();
        assert_eq!(tags.events(), 3);
        for c in [0, 1, 3] {
            assert_eq!(tags.channels[&c], vec![1000]);
        }
        assert!(!tags.channels.contains_key(&2));
    }

    /// Two flagged events (one with a detector bit), one empty event, one detection with the
    /// ignored bits 9-5 set.
    fn flagged_file() -> Vec<u8> {
        let mut data = Vec::new();
        data.extend(event_bytes(10, ROLLOVER_FLAG, Variant::Standard));
        data.extend(event_bytes(11, ROLLOVER_FLAG | 0b0100, Variant::Standard));
        data.extend(event_bytes(12, 0, Variant::Standard));
        data.extend(event_bytes(13, 0b11_1110_0001, Variant::Standard));
        data
    }

    #[test]
    fn flagged_events_are_dropped_and_counted() {
        let tags = read(&flagged_file(), Variant::Standard).unwrap();
        assert_eq!(tags.counts.rollovers, 2);
        assert_eq!(tags.counts.empty_records, 1);
        // The flagged event's channel-2 bit is not a detection.
        assert!(!tags.channels.contains_key(&2), "{:?}", tags.channels);
        assert_eq!(tags.channels[&0], vec![t_to_ps(13)]);
        assert_eq!(tags.events(), 1);
    }

    #[test]
    fn keep_flagged_reads_their_bits_and_still_counts_them() {
        let keep = Options { keep_flagged: true };
        let tags = read_with(&flagged_file(), Variant::Standard, keep).unwrap();
        assert_eq!(tags.counts.rollovers, 2);
        assert_eq!(tags.counts.empty_records, 1);
        assert_eq!(tags.channels[&2], vec![t_to_ps(11)]);
        assert_eq!(tags.channels[&0], vec![t_to_ps(13)]);
        assert_eq!(tags.events(), 2);
    }

    #[test]
    fn a_dropped_event_is_not_checked_for_order() {
        // The flagged event is earlier than the detection before it on channel 0: dropped, it
        // breaks nothing; kept, it is a time going backwards at its own offset.
        let mut data = Vec::new();
        data.extend(event_bytes(100, 0b0001, Variant::Standard));
        data.extend(event_bytes(50, ROLLOVER_FLAG | 0b0001, Variant::Standard));
        let tags = read(&data, Variant::Standard).unwrap();
        assert_eq!(tags.channels[&0], vec![t_to_ps(100)]);
        assert_eq!(
            read_with(&data, Variant::Standard, Options { keep_flagged: true }),
            Err(ReadError::TimeWentBackwards {
                offset: 8,
                stream: Stream::Channel(0),
                previous_ps: t_to_ps(100),
                time_ps: t_to_ps(50),
            })
        );
    }

    #[test]
    fn round_trip_both_variants() {
        let times: Vec<(u8, u64)> = (0..1000u64)
            .map(|i| ((i % 4) as u8, t_to_ps(i * 37 / 3 + (i % 7) * 1_000_000_000)))
            .collect();
        let tags = TimeTags::from_events(times);
        for variant in [Variant::Standard, Variant::Legacy] {
            let bytes = write(&tags, variant).unwrap();
            let back = read(&bytes, variant).unwrap();
            assert_eq!(back.channels, tags.channels);
            assert_eq!(back.counts, crate::Counts::default());
        }
    }

    #[test]
    fn round_trip_keeps_repeated_times_on_one_channel() {
        let tags = TimeTags::from_events([(1, 1000), (1, 1000), (2, 1000)]);
        let bytes = write(&tags, Variant::Standard).unwrap();
        assert_eq!(bytes.len(), 16);
        assert_eq!(
            read(&bytes, Variant::Standard).unwrap().channels,
            tags.channels
        );
    }

    #[test]
    fn the_variants_differ_on_disk() {
        let tags = TimeTags::from_events([(0, 1_000_000_000_000)]);
        let standard = write(&tags, Variant::Standard).unwrap();
        let legacy = write(&tags, Variant::Legacy).unwrap();
        assert_ne!(standard, legacy);
        assert_ne!(
            read(&legacy, Variant::Standard).unwrap().channels,
            tags.channels
        );
    }

    #[test]
    fn truncated_event_names_its_offset() {
        let mut data = event_bytes(1, 1, Variant::Standard).to_vec();
        data.extend([0; 5]);
        assert_eq!(
            read(&data, Variant::Standard),
            Err(ReadError::Truncated {
                offset: 8,
                expected: "an 8-byte a1 event"
            })
        );
    }

    #[test]
    fn backwards_time_is_rejected() {
        let mut data = Vec::new();
        data.extend(event_bytes(100, 0b0001, Variant::Standard));
        data.extend(event_bytes(50, 0b0010, Variant::Standard));
        data.extend(event_bytes(40, 0b0001, Variant::Standard));
        assert_eq!(
            read(&data, Variant::Standard),
            Err(ReadError::TimeWentBackwards {
                offset: 16,
                stream: Stream::Channel(0),
                previous_ps: t_to_ps(100),
                time_ps: t_to_ps(40),
            })
        );
    }

    #[test]
    fn writer_rejects_what_a1_cannot_hold() {
        let high_channel = TimeTags::from_events([(4, 0)]);
        assert!(matches!(
            write(&high_channel, Variant::Standard),
            Err(WriteError::ChannelOutOfRange { channel: 4, .. })
        ));
        let late = TimeTags::from_events([(0, u64::MAX)]);
        assert!(matches!(
            write(&late, Variant::Standard),
            Err(WriteError::TimeOutOfRange { .. })
        ));
        let mut sync = TimeTags::default();
        sync.sync_ps.push(5);
        assert!(matches!(
            write(&sync, Variant::Standard),
            Err(WriteError::SyncUnsupported { count: 1, .. })
        ));
    }
}
