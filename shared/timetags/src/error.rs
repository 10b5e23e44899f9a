//! The readers' and writers' errors.

use std::fmt;

/// The stream a timestamp belongs to, for [`ReadError::TimeWentBackwards`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// A detector channel, as numbered in the file.
    Channel(u8),
    /// The PTU sync input.
    Sync,
}

impl fmt::Display for Stream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Channel(c) => write!(f, "channel {c}"),
            Self::Sync => f.write_str("the sync channel"),
        }
    }
}

/// Why a reader rejected its input. Every variant names the byte offset in the input where the
/// problem was found; the caller adds the file name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ReadError {
    /// The input ends inside a structure.
    #[error("truncated at byte {offset}: expected {expected}")]
    Truncated {
        /// Where the incomplete structure starts.
        offset: usize,
        /// What should have been there.
        expected: &'static str,
    },
    /// The input does not start with the format's magic bytes.
    #[error("wrong magic at byte {offset}: expected {expected}")]
    BadMagic {
        /// Where the magic should be.
        offset: usize,
        /// The magic the format requires.
        expected: &'static str,
    },
    /// A length field points past the end of the input.
    #[error(
        "length at byte {offset} points past the end: {length} bytes announced, {available} left"
    )]
    LengthPastEnd {
        /// Where the length field is.
        offset: usize,
        /// The announced length.
        length: u64,
        /// The bytes left after the field's structure.
        available: usize,
    },
    /// A PTU tag whose type is not one of the documented tag types, so its size is unknown.
    #[error(
        "unknown PTU tag type {tag_type:#010x} at byte {offset}: expected a documented tag type"
    )]
    UnknownTagType {
        /// Where the type field is.
        offset: usize,
        /// The type found.
        tag_type: u32,
    },
    /// A PTU record type this crate does not read (T3 modes, unknown hardware).
    #[error(
        "unsupported PTU record type {record_type:#010x} at byte {offset}: expected a T2 record type"
    )]
    UnsupportedRecordType {
        /// Where the `TTResultFormat_TTTRRecType` value is.
        offset: usize,
        /// The record type found.
        record_type: u32,
    },
    /// A PTU header without a tag the reader needs.
    #[error("missing PTU header tag {tag} (the header ends at byte {offset})")]
    MissingTag {
        /// Where the header ends.
        offset: usize,
        /// The missing tag.
        tag: &'static str,
    },
    /// A PTU header tag with a value of the wrong type or out of range.
    #[error("bad value for PTU tag {tag} at byte {offset}: expected {expected}")]
    BadTagValue {
        /// Where the tag starts.
        offset: usize,
        /// The tag.
        tag: &'static str,
        /// What the value should be.
        expected: &'static str,
    },
    /// A timestamp earlier than the previous one of the same stream.
    #[error("timestamp goes backwards at byte {offset} on {stream}: {time_ps} ps after {previous_ps} ps, expected non-decreasing times")]
    TimeWentBackwards {
        /// Where the record is.
        offset: usize,
        /// The stream.
        stream: Stream,
        /// The stream's previous time.
        previous_ps: u64,
        /// The record's time.
        time_ps: u64,
    },
    /// The overflow counter, or a time built from it, no longer fits in a u64.
    #[error("overflow counter overflows at byte {offset}: expected times below 2^64 ps")]
    CounterOverflow {
        /// Where the record is.
        offset: usize,
    },
    /// A PTU special record on a channel that is neither sync, marker nor overflow.
    #[error("PTU special record on reserved channel {channel} at byte {offset}: expected 0 (sync), 1-15 (marker) or 63 (overflow)")]
    ReservedSpecial {
        /// Where the record is.
        offset: usize,
        /// The channel found.
        channel: u8,
    },
    /// A native file of a version this reader does not know.
    #[error("unsupported native format version {version} at byte {offset}: expected {expected}")]
    UnsupportedVersion {
        /// Where the version field is.
        offset: usize,
        /// The version found.
        version: u32,
        /// The versions this reader reads.
        expected: &'static str,
    },
    /// A stored CRC32 that does not match the bytes it protects.
    #[error("bad CRC32 at byte {offset}: stored {stored:#010x}, computed {computed:#010x} over the bytes it protects")]
    BadCrc {
        /// Where the CRC field is.
        offset: usize,
        /// The CRC in the file.
        stored: u32,
        /// The CRC of the data.
        computed: u32,
    },
    /// Nothing but zero bytes from where a native chunk should start, or from within its
    /// header, to the end of the input: the zero-filled tail a machine crash leaves. Only the
    /// recovering reader reports it, as the reason for a dropped tail.
    #[error("zero-filled tail at byte {offset}: expected a chunk, found only zero bytes from byte {zeros_at} to the end")]
    ZeroFilled {
        /// Where the chunk should start.
        offset: usize,
        /// Where the zero bytes start (within the chunk's 72-byte header).
        zeros_at: usize,
    },
    /// A native chunk kind this reader does not know.
    #[error("unknown native chunk kind {kind} at byte {offset}: expected 1 (timestamps), 2 (link states) or 3 (gap)")]
    UnknownChunkKind {
        /// Where the kind byte is.
        offset: usize,
        /// The kind found.
        kind: u8,
    },
    /// A native structure whose fields contradict each other or the format.
    #[error("bad native structure at byte {offset}: expected {expected}")]
    BadChunk {
        /// Where the offending field is.
        offset: usize,
        /// What the field should hold.
        expected: &'static str,
    },
    /// A CSV line that is not `channel,timestamp_ps`.
    #[error("bad CSV line {line} at byte {offset}: expected {expected}")]
    BadLine {
        /// Where the line starts.
        offset: usize,
        /// The line number, from 1.
        line: usize,
        /// What the line should hold.
        expected: &'static str,
    },
}

/// Why a writer cannot represent its input.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// A channel number the format cannot hold.
    #[error("channel {channel} cannot be written in {format}: expected a channel up to {max}")]
    ChannelOutOfRange {
        /// The format.
        format: &'static str,
        /// The channel.
        channel: u8,
        /// The format's highest channel.
        max: u8,
    },
    /// A time the format cannot hold.
    #[error("time {time_ps} ps on channel {channel} cannot be written in {format}: expected at most {max_ps} ps")]
    TimeOutOfRange {
        /// The format.
        format: &'static str,
        /// The channel.
        channel: u8,
        /// The time.
        time_ps: u64,
        /// The format's latest time.
        max_ps: u64,
    },
    /// Timestamps handed to a writer out of order.
    #[error("timestamps of channel {channel} are not sorted: index {index} is earlier than the one before")]
    Unsorted {
        /// The channel.
        channel: u8,
        /// The first out-of-order index.
        index: usize,
    },
    /// A header larger than the format allows.
    #[error("{format} header of {bytes} bytes is too large")]
    HeaderTooLarge {
        /// The format.
        format: &'static str,
        /// Its size.
        bytes: usize,
    },
    /// A native chunk whose payload does not fit its 32-bit length field.
    #[error("native chunk payload of {bytes} bytes exceeds the 4 GiB chunk limit")]
    ChunkTooLarge {
        /// The payload size.
        bytes: usize,
    },
    /// Sync times, which only PTU can hold.
    #[error("{format} has no sync channel, but the input holds {count} sync times")]
    SyncUnsupported {
        /// The format.
        format: &'static str,
        /// The number of sync times.
        count: usize,
    },
}
