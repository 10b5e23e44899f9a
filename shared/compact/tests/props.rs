//! Property tests of the compact encoding: every sorted batch round-trips, and a decoder fed
//! arbitrary bytes, or valid batches mutated (with their CRC made right again, so that the
//! structural checks, not the CRC, must catch the damage), never panics and accepts only
//! canonical batches: whatever it accepts decodes to sorted values that encode back to exactly
//! the input. Reproducible: fixed seeds, no persisted failures.

use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn config(seed: u64) -> Config {
    Config {
        cases: 4_000,
        failure_persistence: None,
        rng_seed: RngSeed::Fixed(seed),
        ..Config::default()
    }
}

/// Sorted batches: gaps from tiny to huge, so every L from 0 to 63 occurs.
fn sorted() -> impl Strategy<Value = Vec<u64>> {
    (any::<u64>(), vec((0u32..64, any::<u64>()), 0..300)).prop_map(|(start, gaps)| {
        let mut t = start;
        let mut out = Vec::with_capacity(gaps.len());
        for (bits, g) in gaps {
            out.push(t);
            let gap = if bits == 0 { 0 } else { g >> (64 - bits) };
            t = t.saturating_add(gap);
        }
        out
    })
}

/// Rewrites a batch's CRC field to match its bytes.
fn fix_crc(b: &mut [u8]) {
    if b.len() < skyclock_compact::HEADER_BYTES {
        return;
    }
    let mut h = crc32fast::Hasher::new();
    h.update(&b[..32]);
    h.update(&b[36..]);
    let crc = h.finalize();
    b[32..36].copy_from_slice(&crc.to_le_bytes());
}

/// The decoder's contract on any input.
fn check(bytes: &[u8]) {
    let mut out = vec![42];
    match skyclock_compact::decode(bytes, &mut out) {
        Ok(()) => {
            let values = &out[1..];
            assert!(values.windows(2).all(|w| w[0] <= w[1]), "unsorted output");
            let again = skyclock_compact::encode(values).unwrap();
            assert_eq!(again, bytes, "an accepted batch is not canonical");
        }
        Err(e) => {
            assert_eq!(out, [42], "a rejected batch changed the output");
            assert!(e.to_string().contains("byte"), "{e}");
        }
    }
}

proptest! {
    #![proptest_config(config(0x5EED_C0DE))]
    #[test]
    fn every_sorted_batch_round_trips(v in sorted()) {
        let bytes = skyclock_compact::encode(&v).unwrap();
        prop_assert_eq!(skyclock_compact::batch_len(&bytes).unwrap(), bytes.len());
        let mut back = Vec::new();
        skyclock_compact::decode(&bytes, &mut back).unwrap();
        prop_assert_eq!(back, v);
    }
}

proptest! {
    #![proptest_config(config(0x5EED_0BAD))]
    #[test]
    fn arbitrary_bytes_are_rejected_or_canonical(mut b in vec(any::<u8>(), 0..200), magic in any::<bool>()) {
        if magic && b.len() >= 4 {
            b[..4].copy_from_slice(&skyclock_compact::MAGIC);
            fix_crc(&mut b);
        }
        check(&b);
    }

    #[test]
    fn mutated_batches_are_rejected_or_canonical(
        v in sorted(),
        edits in vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let mut b = skyclock_compact::encode(&v).unwrap();
        for (at, byte) in edits {
            let i = at.index(b.len());
            b[i] = byte;
        }
        if truncate {
            b.truncate(cut.index(b.len() + 1));
        }
        fix_crc(&mut b);
        check(&b);
    }
}
