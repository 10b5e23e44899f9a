//! The malformed files in `tests/data/timetags/` are rejected with the expected error and byte
//! offset, and no reader panics on any of them.

mod common;

use skyclock_timetags::{a1, csv, native, ptu, ReadError, Stream};

fn load(name: &str) -> Vec<u8> {
    let path = common::corpus_dir().join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// PTU records start after the magic, the version and four 48-byte tags.
const RECORDS: usize = 16 + 4 * 48;

#[test]
fn ptu_corpus() {
    assert!(matches!(
        ptu::read(&load("ptu_wrong_magic.ptu")),
        Err(ReadError::BadMagic { offset: 0, .. })
    ));
    assert!(matches!(
        ptu::read(&load("ptu_truncated_tag.ptu")),
        Err(ReadError::Truncated { offset: 64, .. })
    ));
    assert_eq!(
        ptu::read(&load("ptu_string_past_end.ptu")),
        Err(ReadError::LengthPastEnd {
            offset: 56,
            length: 4096,
            available: 8
        })
    );
    assert_eq!(
        ptu::read(&load("ptu_unknown_record_type.ptu")),
        Err(ReadError::UnsupportedRecordType {
            offset: 56,
            record_type: 0x0001_0303
        })
    );
    assert!(matches!(
        ptu::read(&load("ptu_truncated_records.ptu")),
        Err(ReadError::Truncated { offset, .. }) if offset == RECORDS + 8
    ));
    assert_eq!(
        ptu::read(&load("ptu_time_backwards.ptu")),
        Err(ReadError::TimeWentBackwards {
            offset: RECORDS + 4,
            stream: Stream::Channel(0),
            previous_ps: 100,
            time_ps: 99
        })
    );
    assert_eq!(
        ptu::read(&load("ptu_counter_overflow.ptu")),
        Err(ReadError::CounterOverflow {
            offset: RECORDS + 4
        })
    );
}

#[test]
fn a1_corpus() {
    for variant in [a1::Variant::Standard, a1::Variant::Legacy] {
        assert!(matches!(
            a1::read(&load("a1_truncated.a1"), variant),
            Err(ReadError::Truncated { offset: 8, .. })
        ));
    }
    assert_eq!(
        a1::read(&load("a1_time_backwards.a1"), a1::Variant::Standard),
        Err(ReadError::TimeWentBackwards {
            offset: 8,
            stream: Stream::Channel(0),
            previous_ps: 1000,
            time_ps: 500
        })
    );
}

#[test]
fn csv_corpus() {
    assert!(matches!(
        csv::read(&load("csv_truncated.csv")),
        Err(ReadError::Truncated { offset: 27, .. })
    ));
    assert!(matches!(
        csv::read(&load("csv_bad_channel.csv")),
        Err(ReadError::BadLine {
            offset: 25,
            line: 3,
            ..
        })
    ));
    assert!(matches!(
        csv::read(&load("csv_time_backwards.csv")),
        Err(ReadError::TimeWentBackwards { offset: 31, .. })
    ));
}

/// The native files' header (3 entries) is 80 bytes; their first chunk starts there.
const NATIVE_CHUNKS: usize = 80;

#[test]
fn native_corpus() {
    let strict = |name| native::read(&load(name));
    assert_eq!(
        strict("native_wrong_magic.skyc"),
        Err(ReadError::BadMagic {
            offset: 0,
            expected: "SKYCLOCK"
        })
    );
    assert_eq!(
        strict("native_header_past_end.skyc"),
        Err(ReadError::LengthPastEnd {
            offset: 12,
            length: 4096,
            available: 80
        })
    );
    let second = NATIVE_CHUNKS + 72 + 24;
    assert!(matches!(
        strict("native_truncated_chunk.skyc"),
        Err(ReadError::Truncated { offset, .. }) if offset == second
    ));
    assert!(matches!(
        strict("native_bad_crc.skyc"),
        Err(ReadError::BadCrc { offset, .. }) if offset == NATIVE_CHUNKS + 12
    ));
    assert_eq!(
        strict("native_unknown_chunk.skyc"),
        Err(ReadError::UnknownChunkKind {
            offset: second + 4,
            kind: 9
        })
    );
    assert_eq!(
        strict("native_time_backwards.skyc"),
        Err(ReadError::TimeWentBackwards {
            offset: second + 40,
            stream: Stream::Channel(0),
            previous_ps: 300,
            time_ps: 250
        })
    );
    assert_eq!(
        strict("native_count_past_end.skyc"),
        Err(ReadError::LengthPastEnd {
            offset: NATIVE_CHUNKS + 8,
            length: 8 << 20,
            available: 8
        })
    );
    // A recorder killed mid-chunk: the recovering reader keeps the complete chunk.
    let data = load("native_truncated_chunk.skyc");
    let rec = native::Recording::open(&data, native::Recovery::LastCompleteChunk).unwrap();
    assert_eq!(
        rec.to_time_tags().unwrap().channels[&0],
        vec![100, 200, 300]
    );
    let tail = rec.tail.unwrap();
    assert_eq!((tail.offset, tail.bytes), (second, 30));
}

#[test]
fn every_reader_survives_every_corpus_file() {
    let mut files = 0;
    for entry in std::fs::read_dir(common::corpus_dir()).unwrap() {
        let data = std::fs::read(entry.unwrap().path()).unwrap();
        common::read_with_every_reader(&data);
        files += 1;
    }
    assert!(files >= 19, "corpus has {files} files");
}

#[test]
fn error_messages_name_offset_and_expectation() {
    let err = ptu::read(&load("ptu_truncated_records.ptu")).unwrap_err();
    assert_eq!(
        err.to_string(),
        "truncated at byte 216: expected a 4-byte T2 record (TTResult_NumberOfRecords counts more)"
    );
}
