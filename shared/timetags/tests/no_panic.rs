//! A property-style test: random and mutated bytes fed to every reader must come back as `Ok`
//! or `Err`, never as a panic. Stable Rust, no fuzzing engine: a seeded generator, so a failure
//! reproduces.

mod common;

use std::num::NonZeroU32;

use skyclock_timetags::{a1, csv, native, ptu, ReadError, TimeTags};

/// SplitMix64: small, seeded, and good enough to pick mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Valid files of every format, to mutate.
fn seeds() -> Vec<Vec<u8>> {
    let tags = TimeTags::from_events((0..40u64).map(|i| ((i % 4) as u8, i * 1_000_003)));
    let mut with_sync = tags.clone();
    with_sync.sync_ps = vec![0, 500_000, 40_000_000_000];
    let mut seeds = vec![
        a1::write(&tags, a1::Variant::Standard).unwrap(),
        a1::write(&tags, a1::Variant::Legacy).unwrap(),
        csv::write(&tags).unwrap(),
        ptu::write(&with_sync, NonZeroU32::MIN).unwrap(),
        ptu::write(&with_sync, NonZeroU32::new(250).unwrap()).unwrap(),
        native::write(&tags).unwrap(),
        native_recording(),
    ];
    for entry in std::fs::read_dir(common::corpus_dir()).unwrap() {
        seeds.push(std::fs::read(entry.unwrap().path()).unwrap());
    }
    seeds
}

/// A native file with every chunk kind, as the recorder writes it.
fn native_recording() -> Vec<u8> {
    let header = native::Header {
        run: "seed".into(),
        party: "b".into(),
        ..native::Header::default()
    };
    let mut out = Vec::new();
    native::encode_header(&header, &mut out).unwrap();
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
        t_bin_ps: 30.0,
        visible: true,
    };
    native::encode_link_states(&[state; 3], &mut out).unwrap();
    for seq in 0..4u64 {
        let times: Vec<u64> = (0..8).map(|i| seq * 1000 + i * 100).collect();
        let span = native::StreamSpan {
            epoch: 3,
            seq_first: seq,
            seq_last: seq,
        };
        let chunk = native::TimestampChunk {
            channel: (seq % 2) as u8,
            span,
            end_ps: seq * 1000 + 1000,
            times_ps: &times,
        };
        native::encode_timestamps(&chunk, &mut out).unwrap();
    }
    native::encode_gap(
        1,
        native::StreamSpan {
            epoch: 3,
            seq_first: 4,
            seq_last: 5,
        },
        &mut out,
    )
    .unwrap();
    out
}

/// Values that tend to break length and counter arithmetic.
const EXTREMES: [u64; 8] = [
    0,
    1,
    0x7F,
    0xFFFF_FFFF,
    0x8000_0000_0000_0000,
    0x7FFF_FFFF_FFFF_FFFF,
    u64::MAX,
    0xFE00_0000_0000_0000,
];

fn mutate(rng: &mut Rng, data: &mut Vec<u8>) {
    for _ in 0..=rng.below(4) {
        match rng.below(6) {
            0 if !data.is_empty() => {
                let i = rng.below(data.len());
                data[i] ^= 1 << rng.below(8);
            }
            1 if !data.is_empty() => {
                let i = rng.below(data.len());
                data[i] = rng.next() as u8;
            }
            2 => data.truncate(rng.below(data.len() + 1)),
            3 => {
                let i = rng.below(data.len() + 1);
                data.insert(i, rng.next() as u8);
            }
            4 if data.len() >= 8 => {
                // Overwrite an aligned 8-byte field, e.g. a PTU tag value or an a1 event.
                let i = rng.below(data.len() / 8) * 8;
                let v = EXTREMES[rng.below(EXTREMES.len())];
                data[i..i + 8].copy_from_slice(&v.to_le_bytes());
            }
            _ if data.len() >= 4 => {
                let i = rng.below(data.len() - 3);
                data[i..i + 4].copy_from_slice(&(rng.next() as u32).to_le_bytes());
            }
            _ => data.push(rng.next() as u8),
        }
    }
}

#[test]
fn mutated_files_never_panic_any_reader() {
    let seeds = seeds();
    let mut rng = Rng(0x5EED_0005);
    let mut accepted = [0usize; 6];
    let mut native_crc_rejections = 0;
    for _ in 0..40_000 {
        let mut data = seeds[rng.below(seeds.len())].clone();
        mutate(&mut rng, &mut data);
        let results = common::read_with_every_reader(&data);
        native_crc_rejections += usize::from(matches!(results[4], Err(ReadError::BadCrc { .. })));
        for (n, result) in accepted.iter_mut().zip(results) {
            *n += usize::from(result.is_ok());
        }
    }
    // Mutations must reach past the magic and the header into the record decoders. The
    // strict native reader checks a CRC over every byte, so it accepts only mutations that
    // happen to leave a whole file (a cut at a chunk boundary); that its CRC checks reject
    // many shows the mutations got past its header. The recovering one also accepts every cut
    // after the header.
    assert!(
        accepted[..4].iter().all(|&n| n > 100) && accepted[5] > 100,
        "accepted per reader: {accepted:?}"
    );
    assert!(
        native_crc_rejections > 100,
        "native CRC rejections: {native_crc_rejections}"
    );
}

#[test]
fn random_bytes_never_panic_any_reader() {
    let mut rng = Rng(0x5EED_0006);
    for _ in 0..5_000 {
        let len = rng.below(400);
        let mut data: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        match rng.below(3) {
            // Past the magic, so that the PTU tag parser sees random tags.
            0 => drop(data.splice(0..0, ptu::MAGIC.iter().copied())),
            1 => drop(data.splice(0..0, native::MAGIC.iter().copied())),
            _ => {}
        }
        common::read_with_every_reader(&data);
    }
}
