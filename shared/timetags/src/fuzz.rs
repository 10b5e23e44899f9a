//! Fuzzing entry points: one per reader, for cargo-fuzz targets (`fuzz/` at the workspace root)
//! and for the stable property harness (`tests/fuzz_props.rs`), so that both check the same
//! things.
//!
//! Each entry point runs its reader on arbitrary bytes and asserts what a caller relies on:
//! - `Ok`: every channel is non-empty and sorted, the syncs are sorted, [`TimeTags::events`]
//!   and [`TimeTags::merged`] agree with the channels, and the counts are bounded by the input
//!   size (no reader invents records). Then the tags are written with the format's own writer
//!   and read back: the channels (and PTU syncs) must come back unchanged wherever the format
//!   can hold them;
//! - `Err`: the error's text names a byte offset (`... at byte N ...`), and `N` lies within the
//!   input.
//!
//! An entry point returns normally on any input, accepted or rejected; it panics only when an
//! invariant fails, which is what a fuzzer reports. Nothing here is for production reads.
//!
//! ```
//! use skyclock_timetags::{csv, fuzz, TimeTags};
//!
//! let good = csv::write(&TimeTags::from_events([(0, 5), (1, 3)]))?;
//! fuzz::csv(&good);
//! fuzz::csv(b"0,5\n0,4\n"); // rejected (time goes backwards): returns normally
//! for (_, seed) in fuzz::seeds() {
//!     fuzz::native_recovering(&seed);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;
use std::num::NonZeroU32;

use crate::native::{self, Recording, Recovery};
use crate::stream::{StreamDecoder, StreamFormat};
use crate::{
    a1 as a1_format, compact as compact_format, csv as csv_format, ptu as ptu_format, ReadError,
    TimeTags,
};

/// The coarse PTU unit of the second round trip, ps: not a power of two, so that rounding to
/// the unit is exercised on every time.
const PTU_COARSE_PS: u32 = 250;

/// The a1 reader, standard word order.
pub fn a1(data: &[u8]) {
    // The result was checked; only the legacy entry point compares it further.
    let _ = check_a1(data, a1_format::Variant::Standard);
}

/// The a1 reader, legacy word order; also checks that it reads exactly what the standard
/// reader reads from the same bytes with every event's 32-bit halves swapped.
pub fn a1_legacy(data: &[u8]) {
    let legacy = check_a1(data, a1_format::Variant::Legacy);
    let mut swapped = data.to_vec();
    for event in swapped.chunks_exact_mut(8) {
        event.rotate_left(4);
    }
    assert_eq!(
        legacy,
        a1_format::read(&swapped, a1_format::Variant::Standard),
        "a1 legacy: differs from the standard reader on the half-swapped bytes"
    );
}

fn check_a1(data: &[u8], variant: a1_format::Variant) -> Result<TimeTags, ReadError> {
    let result = a1_format::read(data, variant);
    check_stream("a1", StreamFormat::A1(variant), data, result.as_ref().ok());
    let tags = match &result {
        Ok(tags) => tags,
        Err(e) => {
            check_error("a1", e, data);
            return result;
        }
    };
    check_tags("a1", tags, data);
    let records = data.len() / 8;
    let c = tags.counts;
    assert!(
        c.rollovers + c.empty_records <= records as u64,
        "a1: {c:?} counts an event twice ({records} records)"
    );
    let firing = records - c.empty_records as usize - c.rollovers as usize;
    assert!(
        (firing..=4 * firing).contains(&tags.events()),
        "a1: {} detections from {firing} unflagged events with detector bits",
        tags.events()
    );
    // Keeping the flagged events adds their detections and changes no count (or fails on a
    // time going backwards among them).
    let keep = a1_format::Options { keep_flagged: true };
    if let Ok(kept) = a1_format::read_with(data, variant, keep) {
        assert_eq!(
            kept.counts, c,
            "a1: keeping flagged events changes the counts"
        );
        assert!(
            (tags.events()..=tags.events() + 4 * c.rollovers as usize).contains(&kept.events()),
            "a1: {} detections kept against {} dropped with {} flagged events",
            kept.events(),
            tags.events(),
            c.rollovers
        );
    }
    assert!(
        tags.channels.keys().all(|&ch| ch <= a1_format::CHANNEL_MAX),
        "a1: channel above {}",
        a1_format::CHANNEL_MAX
    );
    assert!(
        tags.sync_ps.is_empty() && tags.header.is_empty(),
        "a1: syncs or header"
    );
    // Every time read is an a1 unit, so the round trip is exact.
    let bytes = a1_format::write(tags, variant)
        .unwrap_or_else(|e| panic!("a1: cannot write what was read: {e}"));
    let back = a1_format::read(&bytes, variant)
        .unwrap_or_else(|e| panic!("a1: cannot read what was written: {e}"));
    assert_eq!(back.channels, tags.channels, "a1: round trip");
    assert_eq!(
        back.counts,
        crate::Counts::default(),
        "a1: the writer sets no flags"
    );
    result
}

/// The PTU T2 reader. Round trips: with a 1 ps unit, which holds every u64 time, channels and
/// syncs come back exactly; with a coarse unit (250 ps) every time comes back rounded to the
/// nearest unit, halves up, or the writer refuses a time the unit cannot reach.
pub fn ptu(data: &[u8]) {
    let read = ptu_format::read(data);
    // The file reader stops at TTResult_NumberOfRecords, the stream at the end of the bytes:
    // they must agree where the records fill the input.
    let whole = read.as_ref().ok().filter(|_| {
        ptu_format::read_header(data, &mut BTreeMap::new()).is_ok_and(|h| {
            h.records_offset as u128 + 4 * u128::from(h.records) == data.len() as u128
        })
    });
    check_stream("ptu", StreamFormat::Ptu, data, whole);
    let tags = match read {
        Ok(tags) => tags,
        Err(e) => return check_error("ptu", &e, data),
    };
    check_tags("ptu", &tags, data);
    let records = tags.events() as u64 + tags.sync_ps.len() as u64 + tags.counts.markers;
    assert!(
        records <= data.len() as u64 / 4,
        "ptu: {records} records in {} bytes",
        data.len()
    );
    assert!(
        tags.channels.keys().all(|&ch| ch <= 63),
        "ptu: channel above 63"
    );

    let bytes = ptu_format::write(&tags, NonZeroU32::MIN)
        .unwrap_or_else(|e| panic!("ptu: cannot write what was read with a 1 ps unit: {e}"));
    let back = ptu_format::read(&bytes)
        .unwrap_or_else(|e| panic!("ptu: cannot read what was written: {e}"));
    assert_eq!(back.channels, tags.channels, "ptu: 1 ps round trip");
    assert_eq!(back.sync_ps, tags.sync_ps, "ptu: 1 ps round trip of syncs");
    assert_eq!(back.counts.markers, 0, "ptu: the writer writes no markers");

    let unit = u128::from(PTU_COARSE_PS);
    let max_units = u128::from(u64::MAX / u64::from(PTU_COARSE_PS));
    let round = |t: &u64| (u128::from(*t) + unit / 2) / unit;
    let all_times = || tags.channels.values().flatten().chain(&tags.sync_ps);
    let coarse = NonZeroU32::new(PTU_COARSE_PS).expect("non-zero");
    match ptu_format::write(&tags, coarse) {
        Ok(bytes) => {
            assert!(
                all_times().all(|t| round(t) <= max_units),
                "ptu: writer accepted times beyond what a {PTU_COARSE_PS} ps unit can reach"
            );
            let back = ptu_format::read(&bytes)
                .unwrap_or_else(|e| panic!("ptu: cannot read what was written: {e}"));
            // In range: every rounded time is at most max_units units, so it fits a u64.
            let rounded = |times: &Vec<u64>| -> Vec<u64> {
                times.iter().map(|t| (round(t) * unit) as u64).collect()
            };
            let expected: BTreeMap<u8, Vec<u64>> = tags
                .channels
                .iter()
                .map(|(&c, times)| (c, rounded(times)))
                .collect();
            assert_eq!(back.channels, expected, "ptu: coarse round trip");
            assert_eq!(
                back.sync_ps,
                rounded(&tags.sync_ps),
                "ptu: coarse round trip of syncs"
            );
        }
        Err(e) => assert!(
            all_times().any(|t| round(t) > max_units),
            "ptu: writer refused times it can hold with a {PTU_COARSE_PS} ps unit: {e}"
        ),
    }
}

/// The stream decoder ([`crate::stream`]) on the same bytes, cut into reads of a size the
/// input picks: it never panics, every error names an offset within the input, each channel
/// comes out in order, and where the file reader accepted the input (`file`) the stream gives
/// exactly its detections, without an error, and ends at a record boundary.
fn check_stream(name: &str, format: StreamFormat, data: &[u8], file: Option<&TimeTags>) {
    let cut = 1 + data.first().map_or(0, |&b| usize::from(b % 61));
    let mut d = StreamDecoder::new(format, crate::ReadOptions::default());
    let (mut out, mut errors) = (Vec::new(), Vec::new());
    let mut fatal = None;
    for chunk in data.chunks(cut) {
        if let Err(e) = d.push(chunk, &mut out, &mut errors) {
            fatal = Some(e);
            break;
        }
    }
    for e in errors.iter().chain(&fatal) {
        check_error(name, e, data);
    }
    let mut per: BTreeMap<u8, Vec<u64>> = BTreeMap::new();
    for &(c, t) in &out {
        per.entry(c).or_default().push(t);
    }
    assert!(
        per.values().all(|v| v.windows(2).all(|w| w[0] <= w[1])),
        "{name} stream: a channel out of order"
    );
    if let Some(tags) = file {
        assert!(
            fatal.is_none() && errors.is_empty(),
            "{name} stream: rejects what the file reader accepts: {fatal:?} {errors:?}"
        );
        assert_eq!(
            per, tags.channels,
            "{name} stream: differs from the file reader"
        );
        if let Err(e) = d.finish() {
            panic!("{name} stream: a complete input ends mid-record: {e}");
        }
    }
}

/// The compact reader ([`compact_format::read`]). The round trip is exact: the format holds
/// every channel and time; and what it accepts is what its writer writes for those tags (the
/// batches are canonical, cut at the writer's batch length).
pub fn compact(data: &[u8]) {
    let tags = match compact_format::read(data) {
        Ok(tags) => tags,
        Err(e) => return check_error("compact", &e, data),
    };
    check_tags("compact", &tags, data);
    assert!(tags.sync_ps.is_empty(), "compact: syncs");
    let bytes = compact_format::write(&tags)
        .unwrap_or_else(|e| panic!("compact: cannot write what was read: {e}"));
    let back = compact_format::read(&bytes)
        .unwrap_or_else(|e| panic!("compact: cannot read what was written: {e}"));
    assert_eq!(back, tags, "compact: round trip");
}

/// The CSV reader. The round trip is exact: CSV holds every channel and time.
pub fn csv(data: &[u8]) {
    check_stream(
        "csv",
        StreamFormat::Csv,
        data,
        csv_format::read(data).as_ref().ok(),
    );
    let tags = match csv_format::read(data) {
        Ok(tags) => tags,
        Err(e) => return check_error("csv", &e, data),
    };
    check_tags("csv", &tags, data);
    let lines = data.iter().filter(|&&b| b == b'\n').count();
    assert!(
        tags.events() <= lines,
        "csv: {} detections from {lines} lines",
        tags.events()
    );
    let bytes =
        csv_format::write(&tags).unwrap_or_else(|e| panic!("csv: cannot write what was read: {e}"));
    let back = csv_format::read(&bytes)
        .unwrap_or_else(|e| panic!("csv: cannot read what was written: {e}"));
    assert_eq!(back, tags, "csv: round trip");
}

/// The strict native reader ([`native::read`]). Also checks that a file the strict reader
/// accepts is read identically when recovering (nothing to drop), that
/// [`Recording::seek`] finds the chunk holding each chunk's first time, and that the native
/// writer's round trip keeps the channels and the header.
pub fn native(data: &[u8]) {
    let tags = match native::read(data) {
        Ok(tags) => tags,
        Err(e) => return check_error("native", &e, data),
    };
    check_native_tags("native", &tags, data);
    let recovering = Recording::open(data, Recovery::LastCompleteChunk)
        .unwrap_or_else(|e| panic!("native: strict read accepts, recovery rejects: {e}"));
    assert_eq!(
        recovering.tail, None,
        "native: recovery drops a tail of a file the strict reader accepts"
    );
    assert_eq!(
        recovering.to_time_tags().as_ref(),
        Ok(&tags),
        "native: recovery reads differently"
    );
    check_seek(&recovering);
}

/// The recovering native reader: [`Recovery::LastCompleteChunk`], then
/// [`Recording::to_time_tags`]. What it keeps must be exactly what the strict reader reads
/// from the bytes before the dropped tail.
pub fn native_recovering(data: &[u8]) {
    let rec = match Recording::open(data, Recovery::LastCompleteChunk) {
        Ok(rec) => rec,
        Err(e) => {
            check_error("native recovering", &e, data);
            assert!(
                native::read(data).is_err(),
                "native recovering: rejects what the strict reader accepts"
            );
            return;
        }
    };
    let kept = match &rec.tail {
        None => data.len(),
        Some(tail) => {
            assert_eq!(
                tail.offset + tail.bytes,
                data.len(),
                "native recovering: the tail is not the end of the file"
            );
            assert!(
                matches!(
                    tail.error,
                    ReadError::Truncated { .. }
                        | ReadError::LengthPastEnd { .. }
                        | ReadError::BadCrc { .. }
                        | ReadError::ZeroFilled { .. }
                ),
                "native recovering: dropped a tail for a defect a kill or a crash cannot leave: {}",
                tail.error
            );
            if let ReadError::ZeroFilled { offset, zeros_at } = tail.error {
                assert!(
                    offset == tail.offset
                        && (offset..offset + 72).contains(&zeros_at)
                        && data[zeros_at..].iter().all(|&b| b == 0),
                    "native recovering: {} does not hold",
                    tail.error
                );
            }
            check_error("native recovering tail", &tail.error, data);
            tail.offset
        }
    };
    let result = rec.to_time_tags();
    assert_eq!(
        result,
        native::read(&data[..kept]),
        "native recovering: differs from the strict reader on the kept bytes"
    );
    match result {
        Ok(tags) => check_native_tags("native recovering", &tags, data),
        Err(e) => check_error("native recovering", &e, data),
    }
}

fn check_native_tags(format: &str, tags: &TimeTags, data: &[u8]) {
    check_tags(format, tags, data);
    assert!(
        tags.events() <= data.len() / 8,
        "{format}: {} detections from {} bytes",
        tags.events(),
        data.len()
    );
    assert!(tags.sync_ps.is_empty(), "{format}: syncs");
    let bytes =
        native::write(tags).unwrap_or_else(|e| panic!("{format}: cannot write what was read: {e}"));
    let back = native::read(&bytes)
        .unwrap_or_else(|e| panic!("{format}: cannot read what was written: {e}"));
    assert_eq!(back.channels, tags.channels, "{format}: round trip");
    // The writer drops entries with empty values; everything else keeps its meaning.
    let meaningful = |h: &BTreeMap<String, String>| {
        let kept = h
            .iter()
            .filter(|(_, v)| !v.is_empty())
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        native::Header::from_entries(&kept)
    };
    assert_eq!(
        meaningful(&back.header),
        meaningful(&tags.header),
        "{format}: round trip of the header"
    );
}

/// For every non-empty timestamp chunk, `seek` to its first time must land on the first chunk
/// of the channel whose last time reaches it, as a linear scan finds it.
fn check_seek(rec: &Recording<'_>) {
    let channels: Vec<u8> = rec.channels().collect();
    for channel in channels {
        let list: Vec<usize> = rec
            .chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| c.kind == native::ChunkKind::Timestamps && c.channel == channel)
            .map(|(i, _)| i)
            .collect();
        let probes = list.iter().flat_map(|&i| {
            let c = &rec.chunks[i];
            [c.first_ps, c.last_ps, c.last_ps.saturating_add(1)]
        });
        for t in probes.chain([0, u64::MAX]) {
            let expected = list
                .iter()
                .copied()
                .find(|&i| rec.chunks[i].count > 0 && rec.chunks[i].last_ps >= t);
            assert_eq!(
                rec.seek(channel, t),
                expected,
                "native: seek({channel}, {t}) differs from a linear scan"
            );
        }
    }
}

/// What every successful read must satisfy.
fn check_tags(format: &str, tags: &TimeTags, data: &[u8]) {
    for (channel, times) in &tags.channels {
        assert!(!times.is_empty(), "{format}: channel {channel} is empty");
        assert!(
            times.is_sorted(),
            "{format}: channel {channel} is not sorted"
        );
    }
    assert!(tags.sync_ps.is_sorted(), "{format}: syncs are not sorted");
    let total: usize = tags.channels.values().map(Vec::len).sum();
    assert_eq!(tags.events(), total, "{format}: events()");
    let merged = tags.merged();
    assert_eq!(merged.len(), total, "{format}: merged() length");
    assert!(
        merged.is_sorted_by_key(|&(c, t)| (t, c)),
        "{format}: merged() is not in time order"
    );
    // A reader never allocates beyond the input: an upper bound on anything it returns.
    assert!(
        total + tags.sync_ps.len() <= data.len(),
        "{format}: {total} detections from {} bytes",
        data.len()
    );
}

/// What every rejection must satisfy: it names a byte offset within the input.
fn check_error(format: &str, e: &ReadError, data: &[u8]) {
    let text = e.to_string();
    let offset = text
        .find("byte ")
        .map(|at| &text[at + 5..])
        .and_then(|rest| {
            let digits = rest
                .find(|c: char| !c.is_ascii_digit())
                .unwrap_or(rest.len());
            rest[..digits].parse::<usize>().ok()
        })
        .unwrap_or_else(|| panic!("{format}: error names no byte offset: {text}"));
    assert!(
        offset <= data.len(),
        "{format}: error offset {offset} beyond the {}-byte input: {text}",
        data.len()
    );
}

/// Valid files from this crate's writers, one or more per format, named with the format's
/// extension: a fuzzer's seed corpus (see `fuzz/README.md`), next to the malformed files in
/// `tests/data/timetags/`.
pub fn seeds() -> Vec<(&'static str, Vec<u8>)> {
    let tags = TimeTags::from_events((0..40u64).map(|i| ((i % 4) as u8, i * 1_000_003 + i % 3)));
    let mut with_sync = tags.clone();
    with_sync.sync_ps = vec![0, 500_000, 40_000_000_000];
    let late = TimeTags::from_events([(0, 1 << 40), (5, 1 << 41), (63, u64::MAX / 3)]);
    let written = [
        (
            "a1.a1",
            a1_format::write(&tags, a1_format::Variant::Standard),
        ),
        (
            "a1_legacy.a1",
            a1_format::write(&tags, a1_format::Variant::Legacy),
        ),
        ("csv.csv", csv_format::write(&tags)),
        (
            "ptu_1ps.ptu",
            ptu_format::write(&with_sync, NonZeroU32::MIN),
        ),
        (
            "ptu_250ps.ptu",
            ptu_format::write(&with_sync, NonZeroU32::new(250).expect("non-zero")),
        ),
        (
            "ptu_overflows.ptu",
            ptu_format::write(&late, NonZeroU32::MIN),
        ),
        ("native.skyc", native::write(&tags)),
    ];
    let mut out: Vec<(&'static str, Vec<u8>)> = written
        .into_iter()
        .map(|(name, bytes)| (name, bytes.expect("the seed tags fit every format")))
        .collect();
    out.push(("native_recording.skyc", native_recording()));
    out
}

/// A native file with every chunk kind, an empty timestamp chunk among them, as the recorder
/// writes it.
fn native_recording() -> Vec<u8> {
    let header = native::Header {
        run: "seed".into(),
        party: "b".into(),
        channels: [(0, "local".into()), (1, "remote".into())].into(),
        resolution_ps: 1,
        ..native::Header::default()
    };
    let state = native::LinkStateRecord {
        sim_time_ps: 5,
        range_m: 1e6,
        range_rate_mps: 100.0,
        nonreciprocity_ps: 1.0,
        transmission_ab: 0.1,
        transmission_ba: 0.1,
        kappa_a_local: 0.5,
        kappa_a_remote: 0.5,
        kappa_b_local: 0.5,
        kappa_b_remote: 0.5,
        t_bin_ps: f64::INFINITY,
        visible: true,
    };
    let mut out = Vec::new();
    let span = |seq| native::StreamSpan {
        epoch: 3,
        seq_first: seq,
        seq_last: seq,
    };
    native::encode_header(&header, &mut out).expect("small header");
    native::encode_link_states(&[state; 2], &mut out).expect("small chunk");
    for seq in 0..6u64 {
        // Batch 2 of each channel is empty: a quiet batch still ends the stream at its edge.
        let times: Vec<u64> = if seq / 2 == 1 {
            Vec::new()
        } else {
            (0..4).map(|i| seq * 1000 + i * 100).collect()
        };
        let chunk = native::TimestampChunk {
            channel: (seq % 2) as u8,
            span: span(seq / 2),
            end_ps: seq * 1000 + 1000,
            times_ps: &times,
        };
        native::encode_timestamps(&chunk, &mut out).expect("sorted times");
    }
    let gap = native::StreamSpan {
        epoch: 3,
        seq_first: 3,
        seq_last: 4,
    };
    native::encode_gap(1, gap, &mut out).expect("empty chunk");
    out
}
