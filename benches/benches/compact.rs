//! The compact timestamp encoding (issue 13) on one core: decode (with and without the AVX-512
//! kernel) and encode rates of a 65 536-timestamp batch of a Poisson stream at 5e6/s (one
//! channel of the default workload, 1e7 tags/s per party over two channels), in timestamps/s,
//! next to two references timed in the same run on the same values: the sum of the raw
//! `Vec<u64>` (the memory-read ceiling) and a copy of it (what a raw batch costs to move).
//! Prints the bytes per timestamp against the entropy bound `log2(e / (r 1 ps))`
//! (`compact size: ...`).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;

/// Timestamps per batch: the wire's largest slice.
const BATCH: usize = 65_536;
/// The stream's rate, /s.
const RATE_PER_S: f64 = 5e6;

/// A Poisson stream: exponential gaps from SplitMix64 uniforms.
fn poisson(n: usize, rate: f64) -> Vec<u64> {
    let mut s = 0x5EED_C0DEu64;
    let mut t = 1e12;
    (0..n)
        .map(|_| {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            let u = ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64;
            t += -(1.0 - u).ln() / rate * 1e12;
            t as u64
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let values = poisson(BATCH, RATE_PER_S);
    let bytes = skyclock_compact::encode(&values).unwrap();
    let bits = bytes.len() as f64 * 8.0 / BATCH as f64;
    let bound = skyclock_compact::poisson_entropy_bits(RATE_PER_S);
    println!(
        "compact size: {:.3} bytes ({bits:.2} bits) per timestamp at {RATE_PER_S:e}/s, bound {bound:.2} bits: {:+.1} %",
        bits / 8.0,
        100.0 * (bits / bound - 1.0)
    );
    let mut g = c.benchmark_group("compact");
    g.throughput(Throughput::Elements(BATCH as u64));
    let mut out = Vec::with_capacity(BATCH);
    g.bench_function("decode_65536_poisson_5e6", |b| {
        b.iter(|| {
            out.clear();
            skyclock_compact::decode(black_box(&bytes), &mut out).unwrap();
            black_box(out.len())
        })
    });
    g.bench_function("decode_without_avx512_65536_poisson_5e6", |b| {
        b.iter(|| {
            out.clear();
            skyclock_compact::decode_without_avx512(black_box(&bytes), &mut out).unwrap();
            black_box(out.len())
        })
    });
    g.bench_function("encode_65536_poisson_5e6", |b| {
        b.iter(|| black_box(skyclock_compact::encode(black_box(&values)).unwrap().len()))
    });
    g.bench_function("part_crc32_of_the_batch", |b| {
        b.iter(|| black_box(crc32fast::hash(black_box(&bytes))))
    });
    g.bench_function("reference_sum_raw_65536", |b| {
        b.iter(|| {
            black_box(
                black_box(&values)
                    .iter()
                    .fold(0u64, |a, &x| a.wrapping_add(x)),
            )
        })
    });
    let mut copy = vec![0u64; BATCH];
    g.bench_function("reference_copy_raw_65536", |b| {
        b.iter(|| {
            copy.copy_from_slice(black_box(&values));
            black_box(copy[BATCH - 1])
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
