//! Helpers shared by the integration tests.

use std::path::PathBuf;

use skyclock_timetags::{a1, compact, csv, native, ptu, ReadError, TimeTags};

/// The workspace's malformed-file corpus.
pub fn corpus_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/timetags")
}

/// Runs every reader on `data`; a reader that succeeds must return sorted channels.
pub fn read_with_every_reader(data: &[u8]) -> Vec<Result<TimeTags, ReadError>> {
    let results = vec![
        a1::read(data, a1::Variant::Standard),
        a1::read(data, a1::Variant::Legacy),
        csv::read(data),
        ptu::read(data),
        native::read(data),
        native::Recording::open(data, native::Recovery::LastCompleteChunk)
            .and_then(|r| r.to_time_tags()),
        compact::read(data),
    ];
    for tags in results.iter().flatten() {
        for times in tags.channels.values() {
            assert!(times.is_sorted(), "a reader returned unsorted times");
        }
        assert!(tags.sync_ps.is_sorted());
    }
    results
}
