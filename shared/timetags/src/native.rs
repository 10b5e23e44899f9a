//! The native skyclock recording format (`.skyc`): what `skyclock-recorder` writes.
//!
//! A file is a header, then a sequence of self-describing chunks, each protected by a CRC32.
//! The byte-by-byte layout is in `docs/native-format.md`; this module is its reference
//! implementation. In short (all integers little-endian, every structure 8-byte aligned):
//!
//! - **Header**: the magic `SKYCLOCK`, the format version, the header length and a CRC32 of the
//!   header, then key/value metadata (UTF-8). Reserved keys hold the run, link, party, channel
//!   names, the tag resolution and the clock description ([`Header`]); any other key is
//!   free-form.
//! - **Timestamp chunks**: one channel's sorted u64 ps timestamps, with the producer's stream
//!   epoch and the sequence range of the batches they came from, the first and last time, and
//!   the time up to which the stream is complete.
//! - **Link-state chunks**: the predicted link states the run saw ([`LinkStateRecord`]), so that
//!   a replay feeds the correlator exactly what it had live.
//! - **Gap chunks**: a run of batches the recorder never received, by sequence range.
//!
//! Chunks are appended one at a time and never rewritten, so a file cut anywhere (a recorder
//! killed mid-write) is readable up to its last complete chunk with [`Recovery::LastCompleteChunk`].
//! [`Recording::open`] reads only the chunk headers; a chunk's CRC and order are checked when
//! the chunk is accessed, and its timestamps are a slice of the input when the input is 8-byte
//! aligned (a memory map always is), else a copy. [`Recording::seek`] finds the first chunk of a
//! channel that reaches a time by binary search over the chunk headers.
//!
//! ```
//! use skyclock_timetags::{native, TimeTags};
//!
//! let mut tags = TimeTags::from_events([(0, 10), (1, 15), (0, 20)]);
//! tags.header.insert("link".into(), "new-york~0:3".into());
//! let bytes = native::write(&tags)?;
//! assert_eq!(&bytes[..8], &native::MAGIC);
//! let back = native::read(&bytes)?;
//! assert_eq!(back.channels, tags.channels);
//! assert_eq!(back.header["link"], "new-york~0:3");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::borrow::Cow;
use std::collections::BTreeMap;

use crate::{bytes_at, ReadError, Stream, TimeTags, WriteError};

/// The file's first 8 bytes.
pub const MAGIC: [u8; 8] = *b"SKYCLOCK";
/// The format version this module writes and reads.
pub const VERSION: u32 = 1;
/// A chunk's first 4 bytes.
pub const CHUNK_MAGIC: [u8; 4] = *b"SKCH";
/// The fixed part of the header: magic, version, header length, CRC, entry count.
pub const HEADER_FIXED_BYTES: usize = 24;
/// A chunk header's size.
pub const CHUNK_HEADER_BYTES: usize = 72;
/// One [`LinkStateRecord`]'s size on disk.
pub const LINK_STATE_BYTES: usize = 96;
/// The largest header this reader accepts (a bound on allocation from the length field).
pub const HEADER_MAX_BYTES: usize = 1 << 24;
/// Timestamps per chunk that [`write`] uses (the recorder writes one chunk per batch).
pub const WRITE_CHUNK_TAGS: usize = 1 << 16;

/// Reserved header keys.
pub mod keys {
    /// The run id.
    pub const RUN: &str = "run";
    /// The link, e.g. `new-york~0:3`.
    pub const LINK: &str = "link";
    /// The party, `a` or `b`.
    pub const PARTY: &str = "party";
    /// The tag resolution, ps (a decimal integer).
    pub const RESOLUTION_PS: &str = "resolution_ps";
    /// A description of the party's clock.
    pub const CLOCK: &str = "clock";
    /// Prefix of a channel's name: `channel.0 = local`.
    pub const CHANNEL_PREFIX: &str = "channel.";
}

/// The chunk kinds (the byte at chunk offset 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkKind {
    /// Sorted timestamps of one channel.
    Timestamps = 1,
    /// Predicted link states.
    LinkStates = 2,
    /// Batches the recorder never received.
    Gap = 3,
}

impl ChunkKind {
    fn from_code(code: u8) -> Option<ChunkKind> {
        match code {
            1 => Some(ChunkKind::Timestamps),
            2 => Some(ChunkKind::LinkStates),
            3 => Some(ChunkKind::Gap),
            _ => None,
        }
    }
}

/// A native file's metadata. [`Header::to_entries`] and [`Header::from_entries`] map it to the
/// key/value list stored in the file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    /// The run id (empty when unknown).
    pub run: String,
    /// The link (empty when unknown).
    pub link: String,
    /// The party, `a` or `b` (empty when unknown).
    pub party: String,
    /// Channel names by channel number, e.g. `0 -> local`, `1 -> remote`.
    pub channels: BTreeMap<u8, String>,
    /// The tag resolution, ps (0 when unknown).
    pub resolution_ps: u64,
    /// A description of the party's clock (free text).
    pub clock: String,
    /// Every other key/value.
    pub extra: BTreeMap<String, String>,
}

impl Header {
    /// The key/value list stored in the file (reserved keys first, empty values omitted).
    pub fn to_entries(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut put = |k: &str, v: &str| {
            if !v.is_empty() {
                out.push((k.to_owned(), v.to_owned()));
            }
        };
        put(keys::RUN, &self.run);
        put(keys::LINK, &self.link);
        put(keys::PARTY, &self.party);
        if self.resolution_ps != 0 {
            put(keys::RESOLUTION_PS, &self.resolution_ps.to_string());
        }
        put(keys::CLOCK, &self.clock);
        for (c, name) in &self.channels {
            put(&format!("{}{c}", keys::CHANNEL_PREFIX), name);
        }
        for (k, v) in &self.extra {
            put(k, v);
        }
        out
    }

    /// Reads the reserved keys out of a key/value map; anything unrecognised (including a
    /// reserved key with an unparsable value) stays in `extra`.
    pub fn from_entries(entries: &BTreeMap<String, String>) -> Header {
        let mut h = Header::default();
        for (k, v) in entries {
            match k.as_str() {
                keys::RUN => h.run = v.clone(),
                keys::LINK => h.link = v.clone(),
                keys::PARTY => h.party = v.clone(),
                keys::CLOCK => h.clock = v.clone(),
                keys::RESOLUTION_PS if v.parse::<u64>().is_ok() => {
                    h.resolution_ps = v.parse().unwrap_or(0)
                }
                _ => match k
                    .strip_prefix(keys::CHANNEL_PREFIX)
                    .and_then(|c| c.parse::<u8>().ok())
                {
                    Some(c) => {
                        h.channels.insert(c, v.clone());
                    }
                    None => {
                        h.extra.insert(k.clone(), v.clone());
                    }
                },
            }
        }
        h
    }
}

/// One predicted link state, as stored in a link-state chunk (96 bytes: eleven f64/u64 fields
/// and a flag). The fields mirror the live link-state message; a service converts between the
/// two, so that this crate stays free of the wire types.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkStateRecord {
    /// Sim time the state holds at, ps since the scenario epoch (true time).
    pub sim_time_ps: u64,
    /// Range between the two nodes, m.
    pub range_m: f64,
    /// Range rate, m/s; positive when the nodes move apart.
    pub range_rate_mps: f64,
    /// Non-reciprocity `(T_AB - T_BA)/2` beyond the clock offset, ps.
    pub nonreciprocity_ps: f64,
    /// Channel transmission A to B, in [0, 1].
    pub transmission_ab: f64,
    /// Channel transmission B to A, in [0, 1].
    pub transmission_ba: f64,
    /// Efficiency of A's local detector.
    pub kappa_a_local: f64,
    /// Efficiency of A's remote detector.
    pub kappa_a_remote: f64,
    /// Efficiency of B's local detector.
    pub kappa_b_local: f64,
    /// Efficiency of B's remote detector.
    pub kappa_b_remote: f64,
    /// Predicted t_bin, ps (+infinity when none is reachable).
    pub t_bin_ps: f64,
    /// Whether the nodes see each other.
    pub visible: bool,
}

impl LinkStateRecord {
    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.sim_time_ps.to_le_bytes());
        for v in [
            self.range_m,
            self.range_rate_mps,
            self.nonreciprocity_ps,
            self.transmission_ab,
            self.transmission_ba,
            self.kappa_a_local,
            self.kappa_a_remote,
            self.kappa_b_local,
            self.kappa_b_remote,
            self.t_bin_ps,
        ] {
            out.extend_from_slice(&v.to_bits().to_le_bytes());
        }
        out.extend_from_slice(&[u8::from(self.visible), 0, 0, 0, 0, 0, 0, 0]);
    }

    fn decode(raw: &[u8; LINK_STATE_BYTES]) -> LinkStateRecord {
        let word = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&raw[i * 8..i * 8 + 8]);
            u64::from_le_bytes(b)
        };
        let f = |i: usize| f64::from_bits(word(i));
        LinkStateRecord {
            sim_time_ps: word(0),
            range_m: f(1),
            range_rate_mps: f(2),
            nonreciprocity_ps: f(3),
            transmission_ab: f(4),
            transmission_ba: f(5),
            kappa_a_local: f(6),
            kappa_a_remote: f(7),
            kappa_b_local: f(8),
            kappa_b_remote: f(9),
            t_bin_ps: f(10),
            visible: raw[88] != 0,
        }
    }
}

/// The stream bookkeeping of a timestamp or gap chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamSpan {
    /// The producer's stream epoch.
    pub epoch: u64,
    /// First batch sequence number covered (timestamps) or missing (gap).
    pub seq_first: u64,
    /// Last batch sequence number covered or missing, inclusive.
    pub seq_last: u64,
}

/// A timestamp chunk to write.
#[derive(Debug, Clone, Copy)]
pub struct TimestampChunk<'a> {
    /// The channel.
    pub channel: u8,
    /// The batches the timestamps came from.
    pub span: StreamSpan,
    /// The time up to which (exclusive) the stream is complete once this chunk is read, ps;
    /// at least `last + 1` when the chunk holds timestamps. A source that cuts batches at fixed
    /// edges writes the batch's end edge.
    pub end_ps: u64,
    /// The timestamps, sorted.
    pub times_ps: &'a [u64],
}

/// Appends the file header to `out` (which should be empty: the header starts the file).
pub fn encode_header(header: &Header, out: &mut Vec<u8>) -> Result<(), WriteError> {
    let entries = header.to_entries();
    let start = out.len();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&[0; 4]); // header length, below
    out.extend_from_slice(&[0; 4]); // CRC, below
    out.extend_from_slice(&(entries.len() as u32).to_le_bytes());
    for (k, v) in &entries {
        for s in [k, v] {
            let len = u32::try_from(s.len()).map_err(|_| WriteError::HeaderTooLarge {
                format: "native",
                bytes: s.len(),
            })?;
            out.extend_from_slice(&len.to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
    }
    pad8(out);
    let len = out.len() - start;
    if len > HEADER_MAX_BYTES {
        return Err(WriteError::HeaderTooLarge {
            format: "native",
            bytes: len,
        });
    }
    out[start + 12..start + 16].copy_from_slice(&(len as u32).to_le_bytes());
    let crc = crc32fast::hash(&out[start..]);
    out[start + 16..start + 20].copy_from_slice(&crc.to_le_bytes());
    Ok(())
}

/// The 72-byte header of a timestamp chunk, CRC included, so that a writer can write it and
/// then the timestamps straight from where they lie (a shared-memory slot, as little-endian
/// bytes, see [`payload_bytes`]) without assembling the chunk first. The times must be sorted,
/// and `end_ps` beyond the last.
pub fn timestamp_chunk_header(
    chunk: &TimestampChunk<'_>,
) -> Result<[u8; CHUNK_HEADER_BYTES], WriteError> {
    if let Some(w) = chunk.times_ps.windows(2).position(|w| w[1] < w[0]) {
        return Err(WriteError::Unsorted {
            channel: chunk.channel,
            index: w + 1,
        });
    }
    let (first, last) = match (chunk.times_ps.first(), chunk.times_ps.last()) {
        (Some(&f), Some(&l)) => (f, l),
        _ => (0, 0),
    };
    if !chunk.times_ps.is_empty() && chunk.end_ps <= last {
        return Err(WriteError::TimeOutOfRange {
            format: "native (end_ps must exceed the chunk's last time)",
            channel: chunk.channel,
            time_ps: last,
            max_ps: chunk.end_ps.saturating_sub(1),
        });
    }
    let mut head = chunk_header(
        ChunkKind::Timestamps,
        chunk.channel,
        chunk.times_ps.len() * 8,
        chunk.span,
        [first, last, chunk.end_ps, chunk.times_ps.len() as u64],
    )?;
    let mut h = crc32fast::Hasher::new();
    h.update(&head);
    h.update(&payload_bytes(chunk.times_ps));
    let crc = h.finalize();
    head[12..16].copy_from_slice(&crc.to_le_bytes());
    Ok(head)
}

/// Timestamps as the little-endian bytes of a chunk payload: borrowed on a little-endian host.
pub fn payload_bytes(times_ps: &[u64]) -> Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        Cow::Borrowed(bytemuck::cast_slice(times_ps))
    } else {
        Cow::Owned(times_ps.iter().flat_map(|t| t.to_le_bytes()).collect())
    }
}

/// Appends a timestamp chunk to `out`. The times must be sorted, and `end_ps` beyond the last.
pub fn encode_timestamps(chunk: &TimestampChunk<'_>, out: &mut Vec<u8>) -> Result<(), WriteError> {
    let head = timestamp_chunk_header(chunk)?;
    out.reserve(CHUNK_HEADER_BYTES + chunk.times_ps.len() * 8);
    out.extend_from_slice(&head);
    out.extend_from_slice(&payload_bytes(chunk.times_ps));
    Ok(())
}

/// Appends a link-state chunk to `out`. Records should be in time order.
pub fn encode_link_states(
    records: &[LinkStateRecord],
    out: &mut Vec<u8>,
) -> Result<(), WriteError> {
    let (first, last) = match (records.first(), records.last()) {
        (Some(f), Some(l)) => (f.sim_time_ps, l.sim_time_ps),
        _ => (0, 0),
    };
    let head = chunk_header(
        ChunkKind::LinkStates,
        0,
        records.len() * LINK_STATE_BYTES,
        StreamSpan::default(),
        [first, last, 0, records.len() as u64],
    )?;
    let at = out.len();
    out.extend_from_slice(&head);
    for r in records {
        r.encode(out);
    }
    seal(out, at);
    Ok(())
}

/// Appends a gap chunk: on `channel`, the batches `span.seq_first..=span.seq_last` of epoch
/// `span.epoch` never arrived.
pub fn encode_gap(channel: u8, span: StreamSpan, out: &mut Vec<u8>) -> Result<(), WriteError> {
    let batches = span.seq_last.wrapping_sub(span.seq_first).wrapping_add(1);
    let head = chunk_header(ChunkKind::Gap, channel, 0, span, [0, 0, 0, batches])?;
    let at = out.len();
    out.extend_from_slice(&head);
    seal(out, at);
    Ok(())
}

fn chunk_header(
    kind: ChunkKind,
    channel: u8,
    payload_len: usize,
    span: StreamSpan,
    [first, last, end, count]: [u64; 4],
) -> Result<[u8; CHUNK_HEADER_BYTES], WriteError> {
    let payload =
        u32::try_from(payload_len).map_err(|_| WriteError::ChunkTooLarge { bytes: payload_len })?;
    let mut h = [0u8; CHUNK_HEADER_BYTES];
    h[0..4].copy_from_slice(&CHUNK_MAGIC);
    h[4] = kind as u8;
    h[5] = channel;
    h[8..12].copy_from_slice(&payload.to_le_bytes());
    for (i, v) in [
        span.epoch,
        span.seq_first,
        span.seq_last,
        first,
        last,
        end,
        count,
    ]
    .into_iter()
    .enumerate()
    {
        h[16 + 8 * i..24 + 8 * i].copy_from_slice(&v.to_le_bytes());
    }
    Ok(h)
}

/// Writes the CRC of the chunk that starts at `at` (header with a zero CRC field, then payload).
fn seal(out: &mut [u8], at: usize) {
    let crc = chunk_crc(&out[at..]);
    out[at + 12..at + 16].copy_from_slice(&crc.to_le_bytes());
}

/// CRC32 (IEEE) of a chunk's bytes, with its CRC field read as zero.
fn chunk_crc(chunk: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&chunk[..12]);
    h.update(&[0; 4]);
    h.update(&chunk[16..]);
    h.finalize()
}

fn pad8(out: &mut Vec<u8>) {
    while !out.len().is_multiple_of(8) {
        out.push(0);
    }
}

/// What [`Recording::open`] does with an incomplete or damaged last chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recovery {
    /// Any defect is an error.
    Strict,
    /// A file that ends inside a chunk (a recorder killed mid-write), or in zero bytes from
    /// where a chunk should start or from within its header (the zero-filled tail a machine
    /// crash leaves), is read up to its last complete chunk; so is a file whose last complete
    /// chunk fails its CRC (the chunk before a dropped tail counts as the last).
    /// [`Recording::tail`] says what was dropped. Defects before the last chunk are still
    /// errors: zeros followed by any non-zero byte are one.
    LastCompleteChunk,
}

/// The bytes [`Recovery::LastCompleteChunk`] dropped at the end of a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tail {
    /// Where the incomplete chunk starts.
    pub offset: usize,
    /// How many bytes were dropped.
    pub bytes: usize,
    /// Why they were dropped.
    pub error: ReadError,
}

/// One chunk's header, as located by [`Recording::open`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkInfo {
    /// Byte offset of the chunk in the file.
    pub offset: usize,
    /// Its kind.
    pub kind: ChunkKind,
    /// Its channel (timestamps and gaps; 0 otherwise).
    pub channel: u8,
    /// Its stream span (timestamps and gaps).
    pub span: StreamSpan,
    /// First time, ps (timestamps: first tag; link states: first sim time).
    pub first_ps: u64,
    /// Last time, ps.
    pub last_ps: u64,
    /// Timestamps: the stream is complete up to this time (exclusive), ps.
    pub end_ps: u64,
    /// Timestamps: tags; link states: records; gaps: batches lost.
    pub count: u64,
    payload_len: usize,
}

/// A chunk's checked contents.
#[derive(Debug, Clone, PartialEq)]
pub enum ChunkData<'a> {
    /// Timestamps, sorted; borrowed from the input when it is 8-byte aligned.
    Timestamps(Cow<'a, [u64]>),
    /// Link states.
    LinkStates(Vec<LinkStateRecord>),
    /// A gap (its span and count are in the [`ChunkInfo`]).
    Gap,
}

/// An opened native file: its header and the location of every chunk.
#[derive(Debug, Clone)]
pub struct Recording<'a> {
    data: &'a [u8],
    /// The metadata.
    pub header: Header,
    /// The raw key/value entries, in file order.
    pub entries: Vec<(String, String)>,
    /// Every complete chunk, in file order.
    pub chunks: Vec<ChunkInfo>,
    /// Per channel, the indices into `chunks` of its timestamp chunks, in file (and time) order.
    by_channel: BTreeMap<u8, Vec<usize>>,
    /// Per channel, the indices of its non-empty timestamp chunks, whose last times never
    /// decrease: what `seek` binary-searches. An empty chunk has no last time, so it cannot
    /// sit in that search.
    seekable: BTreeMap<u8, Vec<usize>>,
    /// What recovery dropped at the end, if anything.
    pub tail: Option<Tail>,
}

impl<'a> Recording<'a> {
    /// Reads the header and every chunk header. Checks the structure: magic, version, header
    /// CRC, lengths, chunk kinds, and that each channel's chunks follow one another in time.
    /// Chunk CRCs and timestamp order are checked by [`Recording::chunk`] (and, for the last
    /// chunk, here when recovering).
    pub fn open(data: &'a [u8], recovery: Recovery) -> Result<Recording<'a>, ReadError> {
        let (entries, header_len) = parse_header(data)?;
        let map: BTreeMap<String, String> = entries.iter().cloned().collect();
        let mut rec = Recording {
            data,
            header: Header::from_entries(&map),
            entries,
            chunks: Vec::new(),
            by_channel: BTreeMap::new(),
            seekable: BTreeMap::new(),
            tail: None,
        };
        let mut at = header_len;
        let mut last_end: BTreeMap<u8, (u64, usize)> = BTreeMap::new();
        let recovering = recovery == Recovery::LastCompleteChunk;
        // Where the input's trailing run of zero bytes starts (recovery only).
        let zeros_from = match recovery {
            Recovery::LastCompleteChunk => data.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1),
            Recovery::Strict => data.len(),
        };
        // Recovery: whether the chunk header at `at` fails to parse in a way that starts a tail.
        let starts_tail = |at: usize| {
            parse_chunk_header(data, at)
                .err()
                .is_some_and(|e| tail_error(e, at, zeros_from).is_ok())
        };
        while at < data.len() {
            let info = match parse_chunk_header(data, at) {
                Ok(info) => info,
                Err(e) if !recovering => return Err(e),
                Err(e) => {
                    rec.tail = Some(Tail {
                        offset: at,
                        bytes: data.len() - at,
                        error: tail_error(e, at, zeros_from)?,
                    });
                    break;
                }
            };
            let next = at + CHUNK_HEADER_BYTES + info.payload_len;
            if recovering && (next == data.len() || starts_tail(next)) {
                // The last chunk, before the end or before a dropped tail: a kill leaves it
                // complete, but a crash of the machine can leave it complete in length and not in
                // content (zeroed pages); check it here so that recovery drops it.
                if let Err(e) = check_crc(data, &info) {
                    rec.tail = Some(Tail {
                        offset: at,
                        bytes: data.len() - at,
                        error: e,
                    });
                    break;
                }
            }
            if info.kind == ChunkKind::Timestamps && info.count > 0 {
                if let Some(&(prev_last, _)) = last_end.get(&info.channel) {
                    if info.first_ps < prev_last {
                        return Err(ReadError::TimeWentBackwards {
                            offset: at + 40,
                            stream: Stream::Channel(info.channel),
                            previous_ps: prev_last,
                            time_ps: info.first_ps,
                        });
                    }
                }
                last_end.insert(info.channel, (info.last_ps, at));
            }
            if info.kind == ChunkKind::Timestamps {
                rec.by_channel
                    .entry(info.channel)
                    .or_default()
                    .push(rec.chunks.len());
                if info.count > 0 {
                    rec.seekable
                        .entry(info.channel)
                        .or_default()
                        .push(rec.chunks.len());
                }
            }
            rec.chunks.push(info);
            at = next;
        }
        Ok(rec)
    }

    /// The channels that have timestamp chunks.
    pub fn channels(&self) -> impl Iterator<Item = u8> + '_ {
        self.by_channel.keys().copied()
    }

    /// The timestamp chunks of `channel`, in time order.
    pub fn timestamp_chunks(&self, channel: u8) -> impl Iterator<Item = &ChunkInfo> + '_ {
        self.by_channel
            .get(&channel)
            .into_iter()
            .flatten()
            .map(|&i| &self.chunks[i])
    }

    /// The index into [`Recording::chunks`] of the first timestamp chunk of `channel` whose
    /// last time is at or after `time_ps` (the chunk that holds the first tag at or after it),
    /// or `None` when every tag of the channel is earlier.
    pub fn seek(&self, channel: u8, time_ps: u64) -> Option<usize> {
        let list = self.seekable.get(&channel)?;
        let k = list.partition_point(|&i| self.chunks[i].last_ps < time_ps);
        list.get(k).copied()
    }

    /// The checked contents of chunk `index` (of [`Recording::chunks`]): its CRC is verified,
    /// its timestamps checked to be sorted and to match the header's first, last and count.
    pub fn chunk(&self, index: usize) -> Result<ChunkData<'a>, ReadError> {
        let info = self.chunks.get(index).ok_or(ReadError::Truncated {
            offset: self.data.len(),
            expected: "a chunk index within the file",
        })?;
        check_crc(self.data, info)?;
        let payload_at = info.offset + CHUNK_HEADER_BYTES;
        let payload = &self.data[payload_at..payload_at + info.payload_len];
        match info.kind {
            ChunkKind::Gap => Ok(ChunkData::Gap),
            ChunkKind::LinkStates => Ok(ChunkData::LinkStates(
                payload
                    .chunks_exact(LINK_STATE_BYTES)
                    .map(|r| LinkStateRecord::decode(r.try_into().expect("exact chunk")))
                    .collect(),
            )),
            ChunkKind::Timestamps => {
                let times = u64_slice(payload);
                if let Some(w) = times.windows(2).position(|w| w[1] < w[0]) {
                    return Err(ReadError::TimeWentBackwards {
                        offset: payload_at + 8 * (w + 1),
                        stream: Stream::Channel(info.channel),
                        previous_ps: times[w],
                        time_ps: times[w + 1],
                    });
                }
                let (first, last) = (
                    times.first().copied().unwrap_or(0),
                    times.last().copied().unwrap_or(0),
                );
                if first != info.first_ps || last != info.last_ps {
                    return Err(ReadError::BadChunk {
                        offset: info.offset + 40,
                        expected: "first_ps and last_ps equal to the payload's first and last",
                    });
                }
                Ok(ChunkData::Timestamps(times))
            }
        }
    }

    /// The timestamps of chunk `index`, or an error if it is not a timestamp chunk.
    pub fn timestamps(&self, index: usize) -> Result<Cow<'a, [u64]>, ReadError> {
        match self.chunk(index)? {
            ChunkData::Timestamps(t) => Ok(t),
            _ => Err(ReadError::BadChunk {
                offset: self.chunks[index].offset + 4,
                expected: "a timestamp chunk",
            }),
        }
    }

    /// Every link state of the file, in file order.
    pub fn link_states(&self) -> Result<Vec<LinkStateRecord>, ReadError> {
        let mut out = Vec::new();
        for (i, c) in self.chunks.iter().enumerate() {
            if c.kind == ChunkKind::LinkStates {
                if let ChunkData::LinkStates(r) = self.chunk(i)? {
                    out.extend(r);
                }
            }
        }
        Ok(out)
    }

    /// The gap chunks: `(channel, span, batches lost)`.
    pub fn gaps(&self) -> impl Iterator<Item = (u8, StreamSpan, u64)> + '_ {
        self.chunks
            .iter()
            .filter(|c| c.kind == ChunkKind::Gap)
            .map(|c| (c.channel, c.span, c.count))
    }

    /// Everything as a [`TimeTags`]: every chunk checked (link states too, though a
    /// [`TimeTags`] does not hold them), timestamps per channel concatenated, the header's
    /// entries as text, and the gaps counted.
    pub fn to_time_tags(&self) -> Result<TimeTags, ReadError> {
        let mut tags = TimeTags {
            header: self.entries.iter().cloned().collect(),
            ..TimeTags::default()
        };
        for (&channel, list) in &self.by_channel {
            let total: u64 = list.iter().map(|&i| self.chunks[i].count).sum();
            // Bounded: the count was checked against the payload length at open.
            let mut all = Vec::with_capacity(total as usize);
            for &i in list {
                all.extend_from_slice(&self.timestamps(i)?);
            }
            if !all.is_empty() {
                tags.channels.insert(channel, all);
            }
        }
        for (i, c) in self.chunks.iter().enumerate() {
            match c.kind {
                ChunkKind::Timestamps => {}
                ChunkKind::LinkStates => {
                    self.chunk(i)?;
                }
                ChunkKind::Gap => {
                    self.chunk(i)?;
                    tags.counts.gaps += 1;
                    tags.counts.gap_batches += c.count;
                }
            }
        }
        Ok(tags)
    }
}

/// Reads a whole native file, strictly: any defect is an error.
pub fn read(data: &[u8]) -> Result<TimeTags, ReadError> {
    Recording::open(data, Recovery::Strict)?.to_time_tags()
}

/// Writes `tags` as a native file: the header from `tags.header` (reserved keys as
/// [`Header`] fields, the rest free-form), then each channel's timestamps in chunks of
/// [`WRITE_CHUNK_TAGS`], sequence numbers from 0 per channel, epoch 0, each chunk complete up
/// to its last time + 1 ps. Sync times cannot be written.
pub fn write(tags: &TimeTags) -> Result<Vec<u8>, WriteError> {
    if !tags.sync_ps.is_empty() {
        return Err(WriteError::SyncUnsupported {
            format: "native",
            count: tags.sync_ps.len(),
        });
    }
    let mut out = Vec::with_capacity(4096 + tags.events() * 8 + tags.events() / 1000);
    encode_header(&Header::from_entries(&tags.header), &mut out)?;
    // Interleave channels by time, so that a reader streaming the file sees them together.
    let mut cursors: Vec<(u8, &[u64], u64)> = tags
        .channels
        .iter()
        .map(|(&c, t)| (c, t.as_slice(), 0))
        .collect();
    while let Some(k) = (0..cursors.len())
        .filter(|&k| !cursors[k].1.is_empty())
        .min_by_key(|&k| cursors[k].1[0])
    {
        let (channel, rest, seq) = cursors[k];
        let n = rest.len().min(WRITE_CHUNK_TAGS);
        let (times, rest) = rest.split_at(n);
        let last = times[n - 1];
        encode_timestamps(
            &TimestampChunk {
                channel,
                span: StreamSpan {
                    epoch: 0,
                    seq_first: seq,
                    seq_last: seq,
                },
                end_ps: last.checked_add(1).ok_or(WriteError::TimeOutOfRange {
                    format: "native",
                    channel,
                    time_ps: last,
                    max_ps: u64::MAX - 1,
                })?,
                times_ps: times,
            },
            &mut out,
        )?;
        cursors[k] = (channel, rest, seq + 1);
    }
    Ok(out)
}

/// Whether `data` starts with the native magic.
pub fn detect(data: &[u8]) -> bool {
    data.starts_with(&MAGIC)
}

fn u32_at(data: &[u8], offset: usize, expected: &'static str) -> Result<u32, ReadError> {
    bytes_at::<4>(data, offset)
        .map(u32::from_le_bytes)
        .ok_or(ReadError::Truncated { offset, expected })
}

fn u64_at(data: &[u8], offset: usize) -> u64 {
    bytes_at::<8>(data, offset).map_or(0, u64::from_le_bytes)
}

fn parse_header(data: &[u8]) -> Result<(Vec<(String, String)>, usize), ReadError> {
    let magic = data.get(..8).ok_or(ReadError::Truncated {
        offset: 0,
        expected: "the 8-byte magic SKYCLOCK",
    })?;
    if magic != MAGIC {
        return Err(ReadError::BadMagic {
            offset: 0,
            expected: "SKYCLOCK",
        });
    }
    let version = u32_at(data, 8, "the format version (u32)")?;
    if version != VERSION {
        return Err(ReadError::UnsupportedVersion {
            offset: 8,
            version,
            expected: "version 1",
        });
    }
    let len = u32_at(data, 12, "the header length (u32)")? as usize;
    let crc = u32_at(data, 16, "the header CRC32 (u32)")?;
    let count = u32_at(data, 20, "the number of header entries (u32)")?;
    if len < HEADER_FIXED_BYTES || !len.is_multiple_of(8) || len > HEADER_MAX_BYTES {
        return Err(ReadError::BadChunk {
            offset: 12,
            expected: "a header length that is a multiple of 8, from 24 to 16 MiB",
        });
    }
    if len > data.len() {
        return Err(ReadError::LengthPastEnd {
            offset: 12,
            length: len as u64,
            available: data.len(),
        });
    }
    let mut h = crc32fast::Hasher::new();
    h.update(&data[..16]);
    h.update(&[0; 4]);
    h.update(&data[20..len]);
    let found = h.finalize();
    if found != crc {
        return Err(ReadError::BadCrc {
            offset: 16,
            stored: crc,
            computed: found,
        });
    }
    let header = &data[..len];
    let mut at = HEADER_FIXED_BYTES;
    // Each entry takes at least 8 bytes, which bounds the allocation by the header length.
    if count as usize > (len - HEADER_FIXED_BYTES) / 8 {
        return Err(ReadError::LengthPastEnd {
            offset: 20,
            length: u64::from(count) * 8,
            available: len - HEADER_FIXED_BYTES,
        });
    }
    let mut entries = Vec::with_capacity(count as usize);
    for _ in 0..count {
        let mut pair = [String::new(), String::new()];
        for s in &mut pair {
            let n = u32_at(header, at, "a header string length (u32)")? as usize;
            let body = at + 4;
            let text =
                header
                    .get(body..body.saturating_add(n))
                    .ok_or(ReadError::LengthPastEnd {
                        offset: at,
                        length: n as u64,
                        available: len.saturating_sub(body),
                    })?;
            *s = std::str::from_utf8(text)
                .map_err(|_| ReadError::BadChunk {
                    offset: body,
                    expected: "UTF-8 text in a header string",
                })?
                .to_owned();
            at = body + n;
        }
        let [k, v] = pair;
        entries.push((k, v));
    }
    Ok((entries, len))
}

fn parse_chunk_header(data: &[u8], at: usize) -> Result<ChunkInfo, ReadError> {
    let head = data
        .get(at..at + CHUNK_HEADER_BYTES)
        .ok_or(ReadError::Truncated {
            offset: at,
            expected: "a 72-byte chunk header",
        })?;
    if head[..4] != CHUNK_MAGIC {
        return Err(ReadError::BadMagic {
            offset: at,
            expected: "the chunk magic SKCH",
        });
    }
    let kind = ChunkKind::from_code(head[4]).ok_or(ReadError::UnknownChunkKind {
        offset: at + 4,
        kind: head[4],
    })?;
    let payload_len = u32_at(data, at + 8, "the payload length")? as usize;
    let word = |i: usize| u64_at(data, at + 16 + 8 * i);
    let info = ChunkInfo {
        offset: at,
        kind,
        channel: head[5],
        span: StreamSpan {
            epoch: word(0),
            seq_first: word(1),
            seq_last: word(2),
        },
        first_ps: word(3),
        last_ps: word(4),
        end_ps: word(5),
        count: word(6),
        payload_len,
    };
    let record_bytes = match kind {
        ChunkKind::Timestamps => 8,
        ChunkKind::LinkStates => LINK_STATE_BYTES as u64,
        ChunkKind::Gap => 0,
    };
    if info.count.checked_mul(record_bytes) != Some(payload_len as u64) && kind != ChunkKind::Gap
        || kind == ChunkKind::Gap && payload_len != 0
    {
        return Err(ReadError::BadChunk {
            offset: at + 8,
            expected: "a payload length equal to the record count times the record size",
        });
    }
    if kind == ChunkKind::Timestamps && info.count > 0 && info.last_ps < info.first_ps {
        return Err(ReadError::TimeWentBackwards {
            offset: at + 48,
            stream: Stream::Channel(info.channel),
            previous_ps: info.first_ps,
            time_ps: info.last_ps,
        });
    }
    if kind == ChunkKind::Timestamps && info.count > 0 && info.end_ps <= info.last_ps {
        return Err(ReadError::BadChunk {
            offset: at + 56,
            expected: "end_ps beyond the chunk's last time",
        });
    }
    let available = data.len() - at - CHUNK_HEADER_BYTES;
    if payload_len > available {
        return Err(ReadError::LengthPastEnd {
            offset: at + 8,
            length: payload_len as u64,
            available,
        });
    }
    Ok(info)
}

/// Defects a recorder killed mid-write can leave at the end of a file.
/// Recovery: whether a chunk header at `at` that fails to parse with `e` starts a tail that may
/// be dropped, and why (`Ok`), or is a defect (`Err(e)`). A tail is where the input ends inside
/// the chunk (a kill mid-write), or where only zero bytes follow from within the chunk's header
/// to the end (`zeros_from`, where the input's trailing zero run starts: a crash's zeroed pages).
fn tail_error(e: ReadError, at: usize, zeros_from: usize) -> Result<ReadError, ReadError> {
    if matches!(
        e,
        ReadError::Truncated { .. } | ReadError::LengthPastEnd { .. }
    ) {
        Ok(e)
    } else if zeros_from < at + CHUNK_HEADER_BYTES {
        Ok(ReadError::ZeroFilled {
            offset: at,
            zeros_at: zeros_from.max(at),
        })
    } else {
        Err(e)
    }
}

fn check_crc(data: &[u8], info: &ChunkInfo) -> Result<(), ReadError> {
    let bytes = &data[info.offset..info.offset + CHUNK_HEADER_BYTES + info.payload_len];
    let stored = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes"));
    let computed = chunk_crc(bytes);
    if stored != computed {
        return Err(ReadError::BadCrc {
            offset: info.offset + 12,
            stored,
            computed,
        });
    }
    Ok(())
}

/// The payload as u64s: borrowed when aligned on a little-endian host, else decoded.
fn u64_slice(payload: &[u8]) -> Cow<'_, [u64]> {
    if cfg!(target_endian = "little") {
        if let Ok(s) = bytemuck::try_cast_slice::<u8, u64>(payload) {
            return Cow::Borrowed(s);
        }
    }
    Cow::Owned(
        payload
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: u64) -> LinkStateRecord {
        LinkStateRecord {
            sim_time_ps: t,
            range_m: 1.2e6,
            range_rate_mps: -6543.21,
            nonreciprocity_ps: 12.5,
            transmission_ab: 1e-3,
            transmission_ba: 2e-3,
            kappa_a_local: 0.6,
            kappa_a_remote: 0.5,
            kappa_b_local: 0.4,
            kappa_b_remote: 0.3,
            t_bin_ps: f64::INFINITY,
            visible: true,
        }
    }

    /// A file as the recorder writes it: header, two channels' chunks, link states, a gap.
    pub(super) fn recording() -> Vec<u8> {
        let header = Header {
            run: "r1".into(),
            link: "new-york~0:3".into(),
            party: "b".into(),
            channels: [(0, "local".into()), (1, "remote".into())].into(),
            resolution_ps: 1,
            clock: "offset 1 us".into(),
            extra: [("note".into(), "x=1".into())].into(),
        };
        let mut out = Vec::new();
        encode_header(&header, &mut out).unwrap();
        encode_link_states(&[state(0), state(1_000_000_000_000)], &mut out).unwrap();
        let span = |s| StreamSpan {
            epoch: 7,
            seq_first: s,
            seq_last: s,
        };
        for (seq, times) in [[10u64, 20, 30], [40, 50, 60]].iter().enumerate() {
            let chunk = TimestampChunk {
                channel: 0,
                span: span(seq as u64),
                end_ps: 100 * (seq as u64 + 1),
                times_ps: times,
            };
            encode_timestamps(&chunk, &mut out).unwrap();
        }
        encode_gap(
            1,
            StreamSpan {
                epoch: 7,
                seq_first: 0,
                seq_last: 2,
            },
            &mut out,
        )
        .unwrap();
        let chunk = TimestampChunk {
            channel: 1,
            span: span(3),
            end_ps: 400,
            times_ps: &[333],
        };
        encode_timestamps(&chunk, &mut out).unwrap();
        out
    }

    #[test]
    fn header_round_trips() {
        let bytes = recording();
        let rec = Recording::open(&bytes, Recovery::Strict).unwrap();
        assert_eq!(rec.header.run, "r1");
        assert_eq!(rec.header.party, "b");
        assert_eq!(rec.header.channels[&1], "remote");
        assert_eq!(rec.header.resolution_ps, 1);
        assert_eq!(rec.header.extra["note"], "x=1");
        assert_eq!(rec.tail, None);
        assert_eq!(rec.chunks.len(), 5);
    }

    #[test]
    fn chunks_round_trip_with_spans_states_and_gaps() {
        let bytes = recording();
        let rec = Recording::open(&bytes, Recovery::Strict).unwrap();
        let states = rec.link_states().unwrap();
        assert_eq!(states, vec![state(0), state(1_000_000_000_000)]);
        let gaps: Vec<_> = rec.gaps().collect();
        assert_eq!(gaps.len(), 1);
        assert_eq!(gaps[0].0, 1);
        assert_eq!(gaps[0].2, 3);
        let ch0: Vec<_> = rec.timestamp_chunks(0).collect();
        assert_eq!(ch0.len(), 2);
        assert_eq!(ch0[1].span.seq_first, 1);
        assert_eq!(ch0[1].end_ps, 200);
        let tags = rec.to_time_tags().unwrap();
        assert_eq!(tags.channels[&0], vec![10, 20, 30, 40, 50, 60]);
        assert_eq!(tags.channels[&1], vec![333]);
        assert_eq!(tags.counts.gaps, 1);
        assert_eq!(tags.counts.gap_batches, 3);
        assert_eq!(tags.header["link"], "new-york~0:3");
    }

    #[test]
    fn aligned_input_is_borrowed() {
        let bytes = recording();
        // A Vec<u64> buffer is 8-byte aligned, like a memory map.
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
        let aligned = &bytemuck::cast_slice::<u64, u8>(&words)[..bytes.len()];
        let rec = Recording::open(aligned, Recovery::Strict).unwrap();
        let i = rec.seek(0, 0).unwrap();
        assert!(matches!(rec.timestamps(i).unwrap(), Cow::Borrowed(_)));
        // Misaligned by one byte: still read, as a copy.
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&bytes);
        let rec = Recording::open(&shifted[1..], Recovery::Strict).unwrap();
        let t = rec.timestamps(rec.seek(0, 0).unwrap()).unwrap();
        assert_eq!(&*t, &[10, 20, 30]);
    }

    #[test]
    fn seek_finds_the_chunk_holding_a_time() {
        let bytes = recording();
        let rec = Recording::open(&bytes, Recovery::Strict).unwrap();
        let first = |t| rec.seek(0, t).map(|i| rec.chunks[i].first_ps);
        assert_eq!(first(0), Some(10));
        assert_eq!(first(30), Some(10));
        assert_eq!(first(31), Some(40));
        assert_eq!(first(60), Some(40));
        assert_eq!(first(61), None);
        assert_eq!(rec.seek(9, 0), None);
    }

    /// `seek` binary-searched every timestamp chunk of the channel and took an empty one as
    /// "before the time": with an empty chunk between two full ones the predicate was not
    /// monotone, and the search could skip the chunk that holds the time (found by the fuzz
    /// harness).
    #[test]
    fn seek_is_not_misled_by_an_empty_chunk_between_full_ones() {
        let mut out = Vec::new();
        encode_header(&Header::default(), &mut out).unwrap();
        for (times, end_ps) in [(&[10u64, 20][..], 21), (&[], 25), (&[30, 40], 41)] {
            let chunk = TimestampChunk {
                channel: 0,
                span: StreamSpan::default(),
                end_ps,
                times_ps: times,
            };
            encode_timestamps(&chunk, &mut out).unwrap();
        }
        let rec = Recording::open(&out, Recovery::Strict).unwrap();
        assert_eq!(rec.seek(0, 5), Some(0));
        assert_eq!(rec.seek(0, 20), Some(0));
        assert_eq!(rec.seek(0, 21), Some(2));
        assert_eq!(rec.seek(0, 41), None);
        // The empty chunk is still one of the channel's chunks.
        assert_eq!(rec.timestamp_chunks(0).count(), 3);
    }

    #[test]
    fn every_cut_is_an_error_strictly_and_readable_when_recovering() {
        let bytes = recording();
        let full = Recording::open(&bytes, Recovery::Strict).unwrap();
        let ends: Vec<usize> = full
            .chunks
            .iter()
            .map(|c| c.offset + CHUNK_HEADER_BYTES + c.payload_len)
            .collect();
        let header_len = full.chunks[0].offset;
        for cut in header_len..bytes.len() {
            let part = &bytes[..cut];
            let complete = ends.iter().filter(|&&e| e <= cut).count();
            let at_boundary = cut == header_len || ends.contains(&cut);
            let strict = Recording::open(part, Recovery::Strict);
            assert_eq!(strict.is_ok(), at_boundary, "cut at {cut}");
            let rec = Recording::open(part, Recovery::LastCompleteChunk).unwrap();
            assert_eq!(rec.chunks.len(), complete, "cut at {cut}");
            assert_eq!(rec.tail.is_some(), !at_boundary);
            rec.to_time_tags().unwrap();
        }
        for cut in 0..header_len {
            assert!(Recording::open(&bytes[..cut], Recovery::LastCompleteChunk).is_err());
        }
    }

    /// The recording with `extra` bytes appended.
    fn with(mut bytes: Vec<u8>, extra: &[u8]) -> Vec<u8> {
        bytes.extend_from_slice(extra);
        bytes
    }

    #[test]
    fn a_zero_filled_tail_after_the_last_chunk_is_dropped_when_recovering() {
        let bytes = recording();
        let full = Recording::open(&bytes, Recovery::Strict).unwrap();
        // A crash that extended the file by zeroed blocks: 4096 zero bytes, or fewer than a
        // chunk header (4 and 8 bytes), or a chunk magic followed by zeros.
        for extra in [vec![0u8; 4096], vec![0; 4], vec![0; 8]] {
            let data = with(bytes.clone(), &extra);
            assert!(Recording::open(&data, Recovery::Strict).is_err());
            let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
            assert_eq!(rec.chunks, full.chunks, "{} zeros", extra.len());
            let tail = rec.tail.clone().unwrap();
            assert_eq!((tail.offset, tail.bytes), (bytes.len(), extra.len()));
            assert_eq!(rec.to_time_tags(), full.to_time_tags());
        }
        let data = with(bytes.clone(), &[0; 4096]);
        let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
        assert_eq!(
            rec.tail.unwrap().error,
            ReadError::ZeroFilled {
                offset: bytes.len(),
                zeros_at: bytes.len()
            }
        );
        // A bad magic with only zeros after it: the magic's first bytes reached the disk.
        let mut magic_only = vec![0u8; 512];
        magic_only[..2].copy_from_slice(b"SK");
        let data = with(bytes.clone(), &magic_only);
        let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
        assert_eq!(rec.chunks.len(), full.chunks.len());
        assert_eq!(rec.tail.unwrap().offset, bytes.len());
        // The whole magic, then zeros (a kind of 0).
        magic_only[..4].copy_from_slice(&CHUNK_MAGIC);
        let data = with(bytes.clone(), &magic_only);
        let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
        assert_eq!(rec.chunks.len(), full.chunks.len());
        assert_eq!(rec.tail.unwrap().bytes, 512);
    }

    #[test]
    fn a_partly_written_chunk_overwritten_by_zeros_is_dropped_when_recovering() {
        let bytes = recording();
        let full = Recording::open(&bytes, Recovery::Strict).unwrap();
        let last = *full.chunks.last().unwrap();
        // The last chunk's header made it, its payload did not; the file ends in zeros to a
        // 4 KiB block past it.
        let mut data = bytes.clone();
        data[last.offset + CHUNK_HEADER_BYTES..].fill(0);
        data.resize(bytes.len().next_multiple_of(4096) + 4096, 0);
        let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
        assert_eq!(rec.chunks, full.chunks[..full.chunks.len() - 1]);
        let tail = rec.tail.clone().unwrap();
        assert_eq!(
            (tail.offset, tail.bytes),
            (last.offset, data.len() - last.offset)
        );
        assert!(
            matches!(tail.error, ReadError::BadCrc { offset, .. } if offset == last.offset + 12)
        );
        rec.to_time_tags().unwrap();
        // Only the first 40 bytes of its header made it.
        let mut data = bytes.clone();
        data[last.offset + 40..].fill(0);
        data.extend_from_slice(&[0; 100]);
        let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
        assert_eq!(rec.chunks, full.chunks[..full.chunks.len() - 1]);
        let tail = rec.tail.unwrap();
        assert_eq!(tail.offset, last.offset);
        assert!(
            matches!(tail.error, ReadError::ZeroFilled { offset, zeros_at }
                if offset == last.offset && zeros_at <= last.offset + 40),
            "{}",
            tail.error
        );
        // The chunk overwritten from its first byte on.
        let mut data = bytes.clone();
        data[last.offset..].fill(0);
        let rec = Recording::open(&data, Recovery::LastCompleteChunk).unwrap();
        assert_eq!(rec.chunks, full.chunks[..full.chunks.len() - 1]);
        let tail = rec.tail.unwrap();
        assert_eq!(
            (tail.offset, tail.bytes),
            (last.offset, bytes.len() - last.offset)
        );
        assert_eq!(
            tail.error,
            ReadError::ZeroFilled {
                offset: last.offset,
                zeros_at: last.offset
            }
        );
    }

    #[test]
    fn zeros_followed_by_data_are_still_an_error_when_recovering() {
        let bytes = recording();
        let full = Recording::open(&bytes, Recovery::Strict).unwrap();
        let second = full.chunks[1];
        // A zeroed chunk in the middle of the file: recovery never skips data.
        let mut data = bytes.clone();
        data[second.offset..second.offset + CHUNK_HEADER_BYTES].fill(0);
        assert_eq!(
            Recording::open(&data, Recovery::LastCompleteChunk).unwrap_err(),
            ReadError::BadMagic {
                offset: second.offset,
                expected: "the chunk magic SKCH"
            }
        );
        // A zero tail with one stray byte at the very end is not a zero tail.
        let mut data = with(bytes.clone(), &[0; 4096]);
        *data.last_mut().unwrap() = 1;
        assert!(Recording::open(&data, Recovery::LastCompleteChunk).is_err());
    }

    #[test]
    fn a_flipped_bit_anywhere_is_caught() {
        let bytes = recording();
        for i in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[i] ^= 0x04;
            let result = Recording::open(&bad, Recovery::Strict).and_then(|r| r.to_time_tags());
            // Padding bytes of the header are covered by its CRC too, so every flip is caught.
            assert!(result.is_err(), "flip at byte {i} went unnoticed");
        }
    }

    #[test]
    fn bad_crc_names_the_chunk() {
        let mut bytes = recording();
        let rec = Recording::open(&bytes, Recovery::Strict).unwrap();
        let c = rec.chunks[1];
        drop(rec);
        bytes[c.offset + CHUNK_HEADER_BYTES] ^= 1;
        let err = read(&bytes).unwrap_err();
        assert!(
            matches!(err, ReadError::BadCrc { offset, .. } if offset == c.offset + 12),
            "{err}"
        );
    }

    #[test]
    fn overlapping_chunks_of_one_channel_are_rejected() {
        let mut out = Vec::new();
        encode_header(&Header::default(), &mut out).unwrap();
        for times in [[10u64, 50], [40, 60]] {
            let chunk = TimestampChunk {
                channel: 0,
                span: StreamSpan::default(),
                end_ps: times[1] + 1,
                times_ps: &times,
            };
            encode_timestamps(&chunk, &mut out).unwrap();
        }
        let err = Recording::open(&out, Recovery::Strict).unwrap_err();
        assert!(matches!(
            err,
            ReadError::TimeWentBackwards {
                time_ps: 40,
                previous_ps: 50,
                ..
            }
        ));
    }

    #[test]
    fn writer_refuses_unsorted_times_and_bad_end() {
        let mut out = Vec::new();
        let chunk = TimestampChunk {
            channel: 2,
            span: StreamSpan::default(),
            end_ps: 100,
            times_ps: &[5, 4],
        };
        assert_eq!(
            encode_timestamps(&chunk, &mut out),
            Err(WriteError::Unsorted {
                channel: 2,
                index: 1
            })
        );
        let chunk = TimestampChunk {
            end_ps: 5,
            times_ps: &[4, 5],
            ..chunk
        };
        assert!(encode_timestamps(&chunk, &mut out).is_err());
    }

    #[test]
    fn write_read_round_trips_many_chunks() {
        let times: Vec<u64> = (0..200_000u64).map(|i| i * 977 + (i % 7)).collect();
        let mut tags = TimeTags::default();
        tags.channels.insert(0, times.clone());
        tags.channels
            .insert(3, times.iter().map(|t| t + 5).collect());
        tags.header.insert("run".into(), "abc".into());
        let bytes = write(&tags).unwrap();
        let back = read(&bytes).unwrap();
        assert_eq!(back.channels, tags.channels);
        assert_eq!(back.header, tags.header);
        let rec = Recording::open(&bytes, Recovery::Strict).unwrap();
        assert_eq!(
            rec.timestamp_chunks(0).count(),
            200_000usize.div_ceil(WRITE_CHUNK_TAGS)
        );
    }

    #[test]
    fn absurd_length_fields_do_not_allocate() {
        let mut out = Vec::new();
        encode_header(&Header::default(), &mut out).unwrap();
        // Entry count of 2^32 - 1 with the CRC fixed up: rejected before any allocation.
        out[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
        let mut h = crc32fast::Hasher::new();
        h.update(&out[..16]);
        h.update(&[0; 4]);
        h.update(&out[20..]);
        let crc = h.finalize();
        out[16..20].copy_from_slice(&crc.to_le_bytes());
        assert!(matches!(
            read(&out),
            Err(ReadError::LengthPastEnd { offset: 20, .. })
        ));
    }
}
