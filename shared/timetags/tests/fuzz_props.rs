//! The stable fuzz harness (issue 5): proptest drives every entry point of
//! `skyclock_timetags::fuzz`, the same ones the cargo-fuzz targets in `fuzz/` call, with
//! - arbitrary bytes, bare or after a format's magic or a whole valid header;
//! - valid files from every writer (random tags, PTU record layouts and units, CSV spacing,
//!   native recordings with every chunk kind and empty chunks), then mutated: bit flips, byte
//!   changes, truncation, insertion, removal, duplicated ranges, and aligned 4- and 8-byte
//!   fields overwritten with extreme values;
//! - the malformed corpus in `tests/data/timetags/` and the fuzz seeds, mutated the same way.
//!
//! Reproducible: each entry point runs a fixed number of cases ([`CASES`]) from a fixed seed,
//! and failures are not persisted (`failure_persistence: None`). A failure prints the shrunk
//! input; pin it as a named regression test next to the reader it concerns.
//!
//! Each run also checks that the inputs reach the decoders: a share of them must be accepted,
//! and the strict native reader must reject many on a chunk CRC (that is, past its header).

mod common;

use std::num::NonZeroU32;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::{select, Index};
use proptest::strategy::{Union, ValueTree};
use proptest::test_runner::{Config, RngSeed, TestRunner};
use skyclock_timetags::{a1, compact, csv, fuzz, native, ptu, ReadError, TimeTags};

/// Cases per entry point: the six runs take a few seconds in the test profile.
const CASES: u32 = 20_000;

/// The writers whose files are mutated.
#[derive(Debug, Clone, Copy)]
enum Kind {
    A1,
    A1Legacy,
    Ptu,
    Csv,
    Native,
    NativeRecording,
    Compact,
}

const ALL_KINDS: [Kind; 7] = [
    Kind::A1,
    Kind::A1Legacy,
    Kind::Ptu,
    Kind::Csv,
    Kind::Native,
    Kind::NativeRecording,
    Kind::Compact,
];

/// One entry point, its reader's place in `common::read_with_every_reader`, and the writers
/// of its own format.
struct Entry {
    name: &'static str,
    check: fn(&[u8]),
    reader: usize,
    own: &'static [Kind],
    seed: u64,
}

fn run(entry: &Entry) -> Tally {
    let config = Config {
        cases: CASES,
        failure_persistence: None,
        rng_seed: RngSeed::Fixed(entry.seed),
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let tally = Tally::default();
    let result = runner.run(&input(entry.own), |data| {
        (entry.check)(&data);
        let results = common::read_with_every_reader(&data);
        tally.count(&results[entry.reader]);
        Ok(())
    });
    if let Err(e) = result {
        panic!("fuzz::{}: {e}", entry.name);
    }
    tally
}

#[derive(Default)]
struct Tally {
    accepted: AtomicUsize,
    bad_crc: AtomicUsize,
}

impl Tally {
    fn count(&self, result: &Result<TimeTags, ReadError>) {
        match result {
            Ok(_) => self.accepted.fetch_add(1, Ordering::Relaxed),
            Err(ReadError::BadCrc { .. }) => self.bad_crc.fetch_add(1, Ordering::Relaxed),
            Err(_) => 0,
        };
    }

    fn accepted(&self) -> usize {
        self.accepted.load(Ordering::Relaxed)
    }
}

/// At least 5 % of the cases must be accepted (12 % to 23 % are, with the seeds above), so
/// that the decoders behind the headers are reached.
fn assert_reaches_decoders(name: &str, tally: &Tally) {
    let accepted = tally.accepted();
    assert!(
        accepted >= CASES as usize / 20,
        "fuzz::{name}: only {accepted} of {CASES} inputs accepted"
    );
}

#[test]
fn a1_entry_point() {
    let tally = run(&Entry {
        name: "a1",
        check: fuzz::a1,
        reader: 0,
        own: &[Kind::A1],
        seed: 0x5EED_0A01,
    });
    assert_reaches_decoders("a1", &tally);
}

#[test]
fn a1_legacy_entry_point() {
    let tally = run(&Entry {
        name: "a1_legacy",
        check: fuzz::a1_legacy,
        reader: 1,
        own: &[Kind::A1Legacy],
        seed: 0x5EED_0A02,
    });
    assert_reaches_decoders("a1_legacy", &tally);
}

#[test]
fn csv_entry_point() {
    let tally = run(&Entry {
        name: "csv",
        check: fuzz::csv,
        reader: 2,
        own: &[Kind::Csv],
        seed: 0x5EED_0C5F,
    });
    assert_reaches_decoders("csv", &tally);
}

#[test]
fn compact_entry_point() {
    let tally = run(&Entry {
        name: "compact",
        check: fuzz::compact,
        reader: 6,
        own: &[Kind::Compact],
        seed: 0x5EED_0C0A,
    });
    assert_reaches_decoders("compact", &tally);
}

#[test]
fn ptu_entry_point() {
    let tally = run(&Entry {
        name: "ptu",
        check: fuzz::ptu,
        reader: 3,
        own: &[Kind::Ptu],
        seed: 0x5EED_0B70,
    });
    assert_reaches_decoders("ptu", &tally);
}

#[test]
fn native_entry_point() {
    let tally = run(&Entry {
        name: "native",
        check: fuzz::native,
        reader: 4,
        own: &[Kind::Native, Kind::NativeRecording],
        seed: 0x5EED_05C1,
    });
    // Strictly, only mutations that leave a whole file are accepted (no mutations, or a cut at
    // a chunk boundary); many CRC rejections show that the mutations get past the header.
    assert_reaches_decoders("native", &tally);
    let bad_crc = tally.bad_crc.load(Ordering::Relaxed);
    assert!(
        bad_crc >= CASES as usize / 20,
        "fuzz::native: only {bad_crc} CRC rejections"
    );
}

#[test]
fn native_recovering_entry_point() {
    let tally = run(&Entry {
        name: "native_recovering",
        check: fuzz::native_recovering,
        reader: 5,
        own: &[Kind::Native, Kind::NativeRecording],
        seed: 0x5EED_05C2,
    });
    assert_reaches_decoders("native_recovering", &tally);
}

/// The harness itself: the seeds and the writers' files, unmutated, pass every entry point,
/// and each is accepted by its own format's reader.
#[test]
fn unmutated_files_pass_every_entry_point() {
    let mut runner = TestRunner::new(Config {
        failure_persistence: None,
        rng_seed: RngSeed::Fixed(0x5EED_0000),
        ..Config::default()
    });
    // (file, the readers that must accept it), in `common::read_with_every_reader` order.
    let mut files: Vec<(Vec<u8>, &[usize])> = Vec::new();
    for (name, file) in fuzz::seeds() {
        let readers: &[usize] = match name.rsplit('.').next() {
            Some("a1") if name.starts_with("a1_legacy") => &[1],
            Some("a1") => &[0],
            Some("csv") => &[2],
            Some("ptu") => &[3],
            _ => &[4, 5],
        };
        files.push((file, readers));
    }
    for (kind, readers) in [
        (Kind::A1, &[0][..]),
        (Kind::A1Legacy, &[1]),
        (Kind::Csv, &[2]),
        (Kind::Native, &[4, 5]),
        (Kind::NativeRecording, &[4, 5]),
        (Kind::Compact, &[6]),
    ] {
        for _ in 0..50 {
            files.push((
                file(kind)
                    .new_tree(&mut runner)
                    .expect("no filters")
                    .current(),
                readers,
            ));
        }
    }
    for _ in 0..50 {
        let tree = ptu_file(false).new_tree(&mut runner).expect("no filters");
        files.push((tree.current(), &[3]));
    }
    for (data, readers) in &files {
        for check in [
            fuzz::a1,
            fuzz::a1_legacy,
            fuzz::csv,
            fuzz::ptu,
            fuzz::native,
            fuzz::native_recovering,
            fuzz::compact,
        ] {
            check(data);
        }
        let results = common::read_with_every_reader(data);
        for &r in *readers {
            assert!(results[r].is_ok(), "reader {r}: {:?}", results[r]);
        }
    }
}

// Inputs.

fn input(own: &'static [Kind]) -> impl Strategy<Value = Vec<u8>> {
    let own_files = Union::new(own.iter().map(|&k| file(k)));
    let any_files = Union::new(ALL_KINDS.iter().map(|&k| file(k)));
    prop_oneof![
        1 => arbitrary(),
        4 => mutated(own_files),
        2 => mutated(any_files),
        2 => mutated(corpus_file()),
    ]
}

/// Random bytes, bare or after a prefix that gets them past a format's magic or header.
fn arbitrary() -> impl Strategy<Value = Vec<u8>> {
    let prefixes = || -> Vec<Vec<u8>> {
        let mut native_header = Vec::new();
        native::encode_header(&native::Header::default(), &mut native_header)
            .expect("empty header");
        let mut native_magic = native::MAGIC.to_vec();
        native_magic.extend_from_slice(&native::VERSION.to_le_bytes());
        let mut ptu_magic = ptu::MAGIC.to_vec();
        ptu_magic.extend_from_slice(ptu::WRITER_VERSION);
        vec![
            Vec::new(),
            ptu_magic,
            ptu::write(&TimeTags::default(), NonZeroU32::MIN).expect("empty"),
            native_magic,
            native_header,
            format!("{}\n", csv::HEADER).into_bytes(),
            compact::MAGIC.to_vec(),
        ]
    };
    (select(prefixes()), vec(any::<u8>(), 0..300)).prop_map(|(mut prefix, rest)| {
        prefix.extend_from_slice(&rest);
        prefix
    })
}

/// The corpus files and the fuzz seeds, unchanged (they are mutated by [`mutated`]).
fn corpus_file() -> BoxedStrategy<Vec<u8>> {
    static FILES: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    let files = FILES.get_or_init(|| {
        let mut files: Vec<Vec<u8>> = std::fs::read_dir(common::corpus_dir())
            .expect("the corpus directory")
            .map(|e| std::fs::read(e.expect("a corpus entry").path()).expect("a corpus file"))
            .collect();
        files.extend(fuzz::seeds().into_iter().map(|(_, f)| f));
        files
    });
    select(files.as_slice()).boxed()
}

fn mutated(files: impl Strategy<Value = Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    (files, vec(mutation(), 0..4)).prop_map(|(mut data, mutations)| {
        for m in &mutations {
            m.apply(&mut data);
        }
        data
    })
}

/// A valid file from one writer.
fn file(kind: Kind) -> BoxedStrategy<Vec<u8>> {
    match kind {
        Kind::A1 | Kind::A1Legacy => {
            let variant = if matches!(kind, Kind::A1) {
                a1::Variant::Standard
            } else {
                a1::Variant::Legacy
            };
            tags(a1::CHANNEL_MAX, a1::t_to_ps(a1::T_MAX))
                .prop_map(move |t| a1::write(&t, variant).expect("a1 channels and times"))
                .boxed()
        }
        Kind::Csv => (tags(u8::MAX, u64::MAX), any::<[bool; 3]>())
            .prop_map(|(t, [crlf, blank, spaces])| {
                let mut text = String::from_utf8(csv::write(&t).expect("no syncs")).expect("text");
                if spaces {
                    // Not in the header line, which must be exact.
                    let body = text.split_off(csv::HEADER.len());
                    text.push_str(&body.replace(',', " , "));
                }
                if blank {
                    text = text.replacen('\n', "\n\n", 2);
                }
                if crlf {
                    text = text.replace('\n', "\r\n");
                }
                text.into_bytes()
            })
            .boxed(),
        Kind::Ptu => ptu_file(true).boxed(),
        Kind::Native => (tags(u8::MAX, u64::MAX - 1), vec((key(), text()), 0..4))
            .prop_map(|(mut t, entries)| {
                t.header = entries.into_iter().collect();
                native::write(&t).expect("native channels and times")
            })
            .boxed(),
        Kind::NativeRecording => native_recording().boxed(),
        Kind::Compact => tags(u8::MAX, u64::MAX)
            .prop_map(|t| compact::write(&t).expect("no syncs"))
            .boxed(),
    }
}

/// Times that are small and dense, 32-bit, anywhere, or at the top of the range.
fn time() -> impl Strategy<Value = u64> {
    prop_oneof![
        4 => 0..1_000_000u64,
        2 => any::<u32>().prop_map(u64::from),
        1 => any::<u64>(),
        1 => u64::MAX - 1_000_000..=u64::MAX,
    ]
}

fn tags(max_channel: u8, max_ps: u64) -> impl Strategy<Value = TimeTags> {
    vec((0..=max_channel, time()), 0..40).prop_map(move |events| {
        TimeTags::from_events(events.into_iter().map(|(c, t)| (c, t.min(max_ps))))
    })
}

/// PTU files from the writer at various units; with `relabel`, some are relabelled as another
/// record layout or given another resolution, so that every record decoder sees plausible
/// records.
fn ptu_file(relabel: bool) -> impl Strategy<Value = Vec<u8>> {
    let units = select(vec![1u32, 4, 5, 250, 1000, 65_536, u32::MAX]);
    let layouts = select(vec![
        None,
        Some(ptu::record_type::PICOHARP_T2),
        Some(ptu::record_type::HYDRAHARP_V1_T2),
        Some(ptu::record_type::HYDRAHARP_V2_T2),
        Some(ptu::record_type::TIMEHARP_260N_T2),
        Some(0x0001_0303),
    ]);
    let resolutions = select(vec![
        None,
        Some(4e-12f64),
        Some(2.5e-12),
        Some(1.0),
        Some(1e10),
    ]);
    (
        tags(63, u64::MAX),
        vec(time(), 0..6),
        units,
        layouts,
        resolutions,
    )
        .prop_map(move |(mut t, mut sync, unit, layout, resolution)| {
            let res = u64::from(unit);
            let max_ps = (u64::MAX / res - 1) * res;
            for times in t.channels.values_mut() {
                times.iter_mut().for_each(|x| *x = (*x).min(max_ps));
            }
            sync.sort_unstable();
            t.sync_ps = sync.into_iter().map(|x| x.min(max_ps)).collect();
            let mut out = ptu::write(&t, NonZeroU32::new(unit).expect("non-zero"))
                .expect("PTU channels and times");
            if let Some(rt) = layout.filter(|_| relabel) {
                set_tag_value(&mut out, "TTResultFormat_TTTRRecType", i64::from(rt));
            }
            if let Some(seconds) = resolution.filter(|_| relabel) {
                set_tag_value(
                    &mut out,
                    "MeasDesc_GlobalResolution",
                    seconds.to_bits() as i64,
                );
            }
            out
        })
}

/// Overwrites the value of the PTU header tag `ident`.
fn set_tag_value(file: &mut [u8], ident: &str, value: i64) {
    let mut name = ident.as_bytes().to_vec();
    name.push(0);
    let at = file
        .windows(name.len())
        .position(|w| w == name)
        .expect("the writer writes the tag");
    file[at + 40..at + 48].copy_from_slice(&value.to_le_bytes());
}

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        select(vec![
            "run",
            "link",
            "party",
            "resolution_ps",
            "clock",
            "channel.0",
            "channel.07",
            "channel.300",
        ])
        .prop_map(String::from),
        text(),
    ]
}

fn text() -> impl Strategy<Value = String> {
    vec(
        select(vec!['a', 'b', '.', '0', '7', '+', ' ', '=', 'é']),
        0..8,
    )
    .prop_map(|chars| chars.into_iter().collect())
}

/// A recording as the recorder writes it: a header, then timestamp chunks of a few channels
/// (some empty, equal times allowed across chunks), link-state chunks and gap chunks, in any
/// order.
fn native_recording() -> impl Strategy<Value = Vec<u8>> {
    #[derive(Debug, Clone)]
    enum Step {
        Timestamps {
            channel: u8,
            steps: Vec<u64>,
            end_extra: u64,
        },
        LinkStates(Vec<[u64; 11]>),
        Gap {
            channel: u8,
            first: u64,
            len: u64,
        },
    }
    let step = prop_oneof![
        6 => (0..3u8, vec(0..1_000u64, 0..6), prop_oneof![Just(0u64), 0..10_000u64])
            .prop_map(|(channel, steps, end_extra)| Step::Timestamps { channel, steps, end_extra }),
        1 => vec(any::<[u64; 11]>(), 0..3).prop_map(Step::LinkStates),
        1 => (0..3u8, any::<u64>(), 0..5u64).prop_map(|(channel, first, len)| Step::Gap {
            channel,
            first,
            len
        }),
    ];
    (
        vec((key(), text()), 0..3),
        vec(step, 0..12),
        0..u64::MAX / 2,
    )
        .prop_map(|(entries, steps, start_ps)| {
            let map = entries.into_iter().collect();
            let mut out = Vec::new();
            native::encode_header(&native::Header::from_entries(&map), &mut out)
                .expect("small header");
            let mut next_ps = [start_ps; 3];
            let mut seq = [0u64; 3];
            for step in steps {
                match step {
                    Step::Timestamps {
                        channel,
                        steps,
                        end_extra,
                    } => {
                        let c = usize::from(channel);
                        let times: Vec<u64> = steps
                            .iter()
                            .scan(next_ps[c], |t, s| {
                                *t += s;
                                Some(*t)
                            })
                            .collect();
                        let end_ps = times.last().map_or(next_ps[c], |&l| l + 1) + end_extra;
                        if let Some(&last) = times.last() {
                            next_ps[c] = last;
                        }
                        let chunk = native::TimestampChunk {
                            channel,
                            span: native::StreamSpan {
                                epoch: 1,
                                seq_first: seq[c],
                                seq_last: seq[c],
                            },
                            end_ps,
                            times_ps: &times,
                        };
                        seq[c] += 1;
                        native::encode_timestamps(&chunk, &mut out).expect("sorted times");
                    }
                    Step::LinkStates(records) => {
                        let records: Vec<native::LinkStateRecord> = records
                            .iter()
                            .map(|w| {
                                let f = |i: usize| f64::from_bits(w[i]);
                                native::LinkStateRecord {
                                    sim_time_ps: w[0],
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
                                    visible: w[0] % 2 == 0,
                                }
                            })
                            .collect();
                        native::encode_link_states(&records, &mut out).expect("small chunk");
                    }
                    Step::Gap {
                        channel,
                        first,
                        len,
                    } => {
                        let span = native::StreamSpan {
                            epoch: 1,
                            seq_first: first,
                            seq_last: first.wrapping_add(len),
                        };
                        native::encode_gap(channel, span, &mut out).expect("empty chunk");
                    }
                }
            }
            out
        })
}

/// Values that break length, counter and time arithmetic, as 32-bit fields: PTU records
/// (special overflow and sync records among them) and native lengths.
const EXTREME_U32: [u32; 16] = [
    0,
    1,
    7,
    8,
    48,
    72,
    96,
    0x7F,
    0xFF,
    0x7FFF_FFFF,
    0x8000_0000,
    0xF000_0000,
    0xFE00_0000,
    0xFE00_0001,
    0xFFFF_FFF8,
    0xFFFF_FFFF,
];

/// Values that break 64-bit fields: PTU tag values (lengths, counts, f64 resolutions), a1
/// events and native times and counts.
fn extreme_u64() -> impl Strategy<Value = u64> {
    let values = vec![
        0,
        1,
        72,
        u64::from(u32::MAX),
        1 << 32,
        1 << 53,
        i64::MAX as u64,
        1 << 63,
        0xFE00_0000_0000_0000,
        u64::MAX - 1,
        u64::MAX,
        1e-12f64.to_bits(),
        2.5e-12f64.to_bits(),
        1.0f64.to_bits(),
        1e10f64.to_bits(),
        1e-300f64.to_bits(),
        f64::NAN.to_bits(),
        f64::INFINITY.to_bits(),
    ];
    prop_oneof![3 => select(values), 1 => any::<u64>()]
}

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Truncate(Index),
    Insert(Index, Vec<u8>),
    Remove(Index, usize),
    /// Copies `len` bytes from the first index to the second (duplicated records and chunks).
    Duplicate(Index, usize, Index),
    Field4(Index, u32),
    Field8(Index, u64),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    // Bytes that mean something in text formats, or are plain random.
    let byte = prop_oneof![select(b"0123456789,+- \r\n\xff".to_vec()), any::<u8>()];
    prop_oneof![
        3 => (any::<Index>(), 0..8u8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::SetByte(i, b)),
        2 => any::<Index>().prop_map(Mutation::Truncate),
        1 => (any::<Index>(), vec(byte, 1..9)).prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => (any::<Index>(), 1..80usize).prop_map(|(i, n)| Mutation::Remove(i, n)),
        1 => (any::<Index>(), 1..200usize, any::<Index>())
            .prop_map(|(a, n, b)| Mutation::Duplicate(a, n, b)),
        2 => (any::<Index>(), prop_oneof![3 => select(EXTREME_U32.to_vec()), 1 => any::<u32>()])
            .prop_map(|(i, v)| Mutation::Field4(i, v)),
        2 => (any::<Index>(), extreme_u64()).prop_map(|(i, v)| Mutation::Field8(i, v)),
    ]
}

impl Mutation {
    fn apply(&self, data: &mut Vec<u8>) {
        let len = data.len();
        match self {
            Mutation::FlipBit(i, bit) if len > 0 => data[i.index(len)] ^= 1 << bit,
            Mutation::SetByte(i, b) if len > 0 => data[i.index(len)] = *b,
            Mutation::Truncate(i) => data.truncate(i.index(len + 1)),
            Mutation::Insert(i, bytes) => {
                let at = i.index(len + 1);
                data.splice(at..at, bytes.iter().copied());
            }
            Mutation::Remove(i, n) if len > 0 => {
                let at = i.index(len);
                data.drain(at..(at + n).min(len));
            }
            Mutation::Duplicate(from, n, to) if len > 0 => {
                let a = from.index(len);
                let piece = data[a..(a + n).min(len)].to_vec();
                let at = to.index(len + 1);
                data.splice(at..at, piece);
            }
            Mutation::Field4(i, v) if len >= 4 => {
                let at = i.index(len / 4) * 4;
                data[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            Mutation::Field8(i, v) if len >= 8 => {
                let at = i.index(len / 8) * 8;
                data[at..at + 8].copy_from_slice(&v.to_le_bytes());
            }
            _ => {}
        }
    }
}
