//! skyclock's compact timestamp encoding, version 1: one batch of sorted timestamps (ps) in
//! about `2 + log2(mean gap / 1 ps)` bits each, for links whose bytes must cross a network or
//! a satellite downlink. Sans-IO: it turns slices into bytes and back, nothing else.
//!
//! # The code
//!
//! A batch `x_0 <= x_1 <= ... <= x_{n-1}` is stored as its first value `base` and the
//! **Elias-Fano** code of the offsets `y_i = x_i - base` (Elias 1974; Fano 1971; as in Vigna,
//! "Quasi-succinct indices", WSDM 2013):
//!
//! - `L = floor(log2(span / n))` low bits of every `y_i`, packed one after the other
//!   (`n L` bits), where `span = y_{n-1} + 1`;
//! - the high parts `h_i = y_i >> L` in unary, as a bit vector with bit `h_i + i` set for every
//!   `i` (`h_{n-1} + n` bits, `n` of them set).
//!
//! That is at most `n (L + 2) + 1` bits however the values are distributed. For a Poisson
//! stream of rate `r` at 1 ps resolution the gaps are exponential, with entropy
//! `log2(e / (r 1 ps))` bits (the issue's anchor: 19.05 bits at 5e6/s); Elias-Fano costs
//! `L + 2` with `L ~ log2(1 / (r 1 ps))`, about 0.56 bits, 3 %, above it (the tests measure it).
//!
//! Decoding walks the set bits of the high vector (`trailing_zeros`, then clear the lowest
//! bit): the `i`-th set bit at position `p` gives `h_i = p - i`, and `x_i = base + (h_i << L |
//! low_i)`. No prefix sum, no branch per value but the loop's.
//!
//! # The layout (little-endian)
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `SKZ1` (the version is its last byte) |
//! | 1 | `L`, 0 to 63 |
//! | 3 | zero |
//! | 4 | `n`, the count |
//! | 4 | zero |
//! | 8 | `base`, the first value (0 when `n = 0`) |
//! | 8 | `h_max = y_{n-1} >> L`, the largest high part |
//! | 4 | CRC-32 (IEEE) of the batch's other 36 header bytes and its payload |
//! | 4 | zero |
//! | `8 ceil(n L / 64)` | the low bits, in u64 words, LSB first |
//! | `8 ceil((h_max + n) / 64)` | the high bit vector, in u64 words, LSB first |
//!
//! [`decode`] checks everything a malformed input could break before it trusts it: the
//! magic, `L`, that the lengths match `n` and `h_max` exactly, the CRC, that exactly `n` bits
//! are set in the high vector and the last one is at `h_max + n - 1`, that no value leaves the
//! u64 range, that the padding bits are zero, and that the batch is canonical (its first
//! value is the base, its `L` the encoder's choice). A batch that passes decodes to sorted
//! values whose encoding is exactly the input.
//!
//! ```
//! let tags = [1_000_u64, 1_200, 1_200, 5_000, 9_999_999];
//! let bytes = skyclock_compact::encode(&tags).unwrap();
//! let mut back = Vec::new();
//! skyclock_compact::decode(&bytes, &mut back).unwrap();
//! assert_eq!(back, tags);
//! assert!(skyclock_compact::decode(&bytes[..bytes.len() - 1], &mut back).is_err());
//! ```
#![deny(missing_docs)]

/// The magic and version of an encoded batch.
pub const MAGIC: [u8; 4] = *b"SKZ1";
/// Bytes of the header before the payload.
pub const HEADER_BYTES: usize = 40;

/// Why a batch cannot be encoded or decoded. Offsets are bytes from the batch's start.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CompactError {
    /// The values to encode are not sorted.
    #[error("value {index} ({value} ps) is below the one before it: a batch must be sorted")]
    Unsorted {
        /// The first value out of order.
        index: usize,
        /// Its value.
        value: u64,
    },
    /// More values than the format counts (2^32 - 1).
    #[error("{0} values: a batch holds at most 4 294 967 295")]
    TooMany(usize),
    /// The input is shorter than its header or its lengths say.
    #[error("truncated at byte {offset}: expected {expected}")]
    Truncated {
        /// Where the missing part starts.
        offset: usize,
        /// What should be there.
        expected: &'static str,
    },
    /// A header field or a length that contradicts the format.
    #[error("bad field at byte {offset}: expected {expected}")]
    Bad {
        /// Where the field is.
        offset: usize,
        /// What it should hold.
        expected: &'static str,
    },
    /// The CRC does not match the payload.
    #[error("bad CRC-32 at byte 32: stored {stored:#010x}, computed {computed:#010x}")]
    BadCrc {
        /// The CRC in the header.
        stored: u32,
        /// The CRC of the payload.
        computed: u32,
    },
}

/// The low-bit width for `n` values spanning `span` ps (`floor(log2(span / n))`).
fn low_width(span: u128, n: u64) -> u32 {
    let per = span / u128::from(n.max(1));
    if per == 0 {
        0
    } else {
        (127 - per.leading_zeros()).min(63)
    }
}

fn words(bits: u128) -> Option<usize> {
    usize::try_from(bits.div_ceil(64)).ok()
}

/// The encoded size of a batch of `n` values with low width `l` and largest high part
/// `h_max`, bytes.
fn encoded_bytes(n: u64, l: u32, h_max: u64) -> Option<usize> {
    let low = words(u128::from(n) * u128::from(l))?;
    let high = if n == 0 {
        0
    } else {
        words(u128::from(h_max) + u128::from(n))?
    };
    HEADER_BYTES.checked_add(low.checked_add(high)?.checked_mul(8)?)
}

/// Encodes a sorted batch of timestamps (duplicates allowed).
pub fn encode(values: &[u64]) -> Result<Vec<u8>, CompactError> {
    if let Some(i) = values.windows(2).position(|w| w[1] < w[0]) {
        return Err(CompactError::Unsorted {
            index: i + 1,
            value: values[i + 1],
        });
    }
    let n = u32::try_from(values.len()).map_err(|_| CompactError::TooMany(values.len()))?;
    let base = values.first().copied().unwrap_or(0);
    let span = values.last().map_or(0, |&x| u128::from(x - base) + 1);
    let l = low_width(span, u64::from(n));
    let h_max = values.last().map_or(0, |&x| (x - base) >> l);
    let total = encoded_bytes(u64::from(n), l, h_max).expect("a slice's batch fits memory");
    let low_words = (u64::from(n) * u64::from(l)).div_ceil(64) as usize;
    let mut payload = vec![0u64; (total - HEADER_BYTES) / 8];
    let (low, high) = payload.split_at_mut(low_words);
    let mask = if l == 0 { 0 } else { u64::MAX >> (64 - l) };
    for (i, &x) in values.iter().enumerate() {
        let y = x - base;
        if l > 0 {
            let bit = i as u64 * u64::from(l);
            let (w, s) = ((bit / 64) as usize, (bit % 64) as u32);
            let v = y & mask;
            low[w] |= v << s;
            if s + l > 64 {
                low[w + 1] |= v >> (64 - s);
            }
        }
        let p = (y >> l) + i as u64;
        high[(p / 64) as usize] |= 1 << (p % 64);
    }
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&MAGIC);
    out.push(l as u8);
    out.extend_from_slice(&[0; 3]);
    out.extend_from_slice(&n.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&base.to_le_bytes());
    out.extend_from_slice(&h_max.to_le_bytes());
    let body: Vec<u8> = payload.iter().flat_map(|w| w.to_le_bytes()).collect();
    out.extend_from_slice(&[0; 8]);
    out.extend_from_slice(&body);
    let crc = crc_of(&out);
    out[32..36].copy_from_slice(&crc.to_le_bytes());
    debug_assert_eq!(out.len(), total);
    Ok(out)
}

/// The length in bytes of the encoded batch at the start of `data` (from its header alone),
/// for readers of concatenated batches. Checks the header as [`decode`] does.
pub fn batch_len(data: &[u8]) -> Result<usize, CompactError> {
    header(data).map(|h| h.total)
}

struct Header {
    l: u32,
    n: u64,
    base: u64,
    h_max: u64,
    crc: u32,
    total: usize,
}

/// The CRC-32 of a batch: its bytes but the CRC field's (32 to 36).
fn crc_of(batch: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&batch[..32]);
    h.update(&batch[36..]);
    h.finalize()
}

fn u32_at(d: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(d[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(d: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(d[at..at + 8].try_into().expect("8 bytes"))
}

fn header(data: &[u8]) -> Result<Header, CompactError> {
    if data.len() < HEADER_BYTES {
        return Err(CompactError::Truncated {
            offset: 0,
            expected: "a 40-byte compact batch header",
        });
    }
    let bad = |offset, expected| Err(CompactError::Bad { offset, expected });
    if data[..4] != MAGIC {
        return bad(0, "the magic SKZ1 (compact batch, version 1)");
    }
    let l = u32::from(data[4]);
    if l > 63 {
        return bad(4, "a low-bit width of 0 to 63");
    }
    if data[5..8] != [0; 3] || data[12..16] != [0; 4] || data[36..40] != [0; 4] {
        return bad(5, "zero reserved bytes");
    }
    let n = u64::from(u32_at(data, 8));
    let base = u64_at(data, 16);
    let h_max = u64_at(data, 24);
    if n == 0 && (base != 0 || h_max != 0 || l != 0) {
        return bad(16, "an empty batch with base, h_max and L zero");
    }
    // The largest value must fit a u64 (its low bits are checked as it decodes).
    if n > 0 && u128::from(base) + (u128::from(h_max) << l) > u128::from(u64::MAX) {
        return bad(24, "a largest value within 2^64 - 1 ps");
    }
    let Some(total) = encoded_bytes(n, l, h_max) else {
        return bad(24, "lengths that fit in memory");
    };
    Ok(Header {
        l,
        n,
        base,
        h_max,
        crc: u32_at(data, 32),
        total,
    })
}

/// Decodes one batch (exactly `data`, no trailing bytes), appending its values to `out`.
/// Every malformed input is an error (see the module docs); `out` is then left as it was.
pub fn decode(data: &[u8], out: &mut Vec<u64>) -> Result<(), CompactError> {
    let h = header(data)?;
    if data.len() < h.total {
        return Err(CompactError::Truncated {
            offset: data.len(),
            expected: "the payload the header's n, L and h_max call for",
        });
    }
    if data.len() > h.total {
        return Err(CompactError::Bad {
            offset: h.total,
            expected: "the end of the batch (bytes after it)",
        });
    }
    let body = &data[HEADER_BYTES..];
    let computed = crc_of(data);
    if computed != h.crc {
        return Err(CompactError::BadCrc {
            stored: h.crc,
            computed,
        });
    }
    let n = h.n as usize;
    let l = h.l;
    let low_words = (h.n * u64::from(l)).div_ceil(64) as usize;
    let word = |i: usize| u64_at(body, 8 * i);
    let high_start = low_words;
    let high_words = body.len() / 8 - low_words;
    // Padding: the low bits past n L and the high bits past h_max + n are zero, and the high
    // vector holds exactly n set bits, the last at h_max + n - 1.
    let low_bits = h.n * u64::from(l);
    if low_bits % 64 != 0 && word(low_words - 1) >> (low_bits % 64) != 0 {
        return Err(CompactError::Bad {
            offset: HEADER_BYTES + 8 * (low_words - 1),
            expected: "zero padding after the low bits",
        });
    }
    if n == 0 {
        return Ok(());
    }
    let high_bits = h.h_max + h.n;
    let last = high_start + high_words - 1;
    if high_bits % 64 != 0 && word(last) >> (high_bits % 64) != 0 {
        return Err(CompactError::Bad {
            offset: HEADER_BYTES + 8 * last,
            expected: "zero padding after the high bits",
        });
    }
    let ones: u64 = (high_start..high_start + high_words)
        .map(|i| u64::from(word(i).count_ones()))
        .sum();
    let top_bit = (high_bits - 1) % 64;
    if ones != h.n || (word(last) >> top_bit) & 1 != 1 {
        return Err(CompactError::Bad {
            offset: HEADER_BYTES + 8 * high_start,
            expected: "a high bit vector with n set bits, the last at h_max + n - 1",
        });
    }
    // Checked: every value decodes. The order check (which also catches a value that wrapped
    // past 2^64: it lands below the one before it, or below the base) comes with the values.
    out.reserve(n);
    let start = out.len();
    out.resize(start + n, 0);
    let sorted = unpack(body, high_start, l, h.base, &mut out[start..]);
    if !sorted {
        out.truncate(start);
        return Err(CompactError::Bad {
            offset: HEADER_BYTES,
            expected: "low bits that keep the values sorted and within 2^64 - 1 ps",
        });
    }
    debug_assert_eq!(out.len() - start, n);
    // Canonical: the first value is the base, and L is the width the encoder picks for this
    // span, so that every accepted batch is exactly what `encode` writes for its values.
    let span = u128::from(out[out.len() - 1] - h.base) + 1;
    if out[start] != h.base || low_width(span, h.n) != l {
        out.truncate(start);
        return Err(CompactError::Bad {
            offset: 4,
            expected: "a first value equal to the base and L = floor(log2(span / n))",
        });
    }
    Ok(())
}

/// Writes the values of a checked batch into `dst` (its `n` slots): the low bits of every value
/// (plus the base), then the high parts from the set bits of the high vector (which starts at
/// word `high_start` of `body` and holds exactly `dst.len()` set bits), then the order check.
/// Returns whether the values came out sorted and at or above `base` (a value that wrapped
/// past 2^64 lands below the one before it, or below the base). Runs a build with BMI1, BMI2,
/// POPCNT and AVX2 where the CPU has them (one-uop `blsr`, `tzcnt`, `shrx`, `shlx`; a vector
/// order check), else the plain build of the same code.
fn unpack(body: &[u8], high_start: usize, l: u32, base: u64, dst: &mut [u64]) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("bmi1")
            && std::arch::is_x86_feature_detected!("bmi2")
            && std::arch::is_x86_feature_detected!("avx2")
        {
            // SAFETY: the CPU has BMI1, BMI2 and AVX2 (checked just above), the only
            // requirement of `unpack_fast`'s target features; it is otherwise the safe
            // `unpack_with`.
            return unsafe { unpack_fast(body, high_start, l, base, dst) };
        }
    }
    unpack_with(body, high_start, l, base, dst)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "bmi1,bmi2,avx2")]
unsafe fn unpack_fast(body: &[u8], high_start: usize, l: u32, base: u64, dst: &mut [u64]) -> bool {
    unpack_with(body, high_start, l, base, dst)
}

#[inline(always)]
fn unpack_with(body: &[u8], high_start: usize, l: u32, base: u64, dst: &mut [u64]) -> bool {
    let mask = if l == 0 { 0 } else { u64::MAX >> (64 - l) };
    let lu = l as usize;
    let word = |i: usize| u64::from_le_bytes(body[8 * i..8 * i + 8].try_into().expect("8 bytes"));
    if l == 0 {
        dst.fill(base);
    } else if l <= 56 {
        // Eight values span exactly L bytes, so within every group of eight the byte offsets
        // and shifts repeat: one unaligned 8-byte read per value holds its field (shift <= 7,
        // 7 + 56 <= 63). A read past the low words lands in the high vector, which is at least
        // 8 bytes long when n > 0.
        let shift: [u32; 8] = std::array::from_fn(|j| ((j * lu) & 7) as u32);
        let at: [usize; 8] = std::array::from_fn(|j| (j * lu) >> 3);
        let done = dst.len() / 8 * 8;
        let mut groups = dst.chunks_exact_mut(8);
        for (g, group) in groups.by_ref().enumerate() {
            let bytes = &body[g * lu..g * lu + lu + 8];
            for j in 0..8 {
                let w = u64::from_le_bytes(bytes[at[j]..at[j] + 8].try_into().expect("8 bytes"));
                group[j] = base.wrapping_add((w >> shift[j]) & mask);
            }
        }
        for (k, d) in groups.into_remainder().iter_mut().enumerate() {
            let bit = (done + k) * lu;
            let w = u64::from_le_bytes(body[bit >> 3..(bit >> 3) + 8].try_into().expect("8 bytes"));
            *d = base.wrapping_add((w >> (bit & 7)) & mask);
        }
    } else {
        for (i, d) in dst.iter_mut().enumerate() {
            let bit = i * lu;
            let (k, s) = (bit / 64, (bit % 64) as u32);
            let mut v = word(k) >> s;
            if s + l > 64 {
                v |= word(k + 1) << (64 - s);
            }
            *d = base.wrapping_add(v & mask);
        }
    }
    let mut i = 0usize;
    let highs = &body[8 * high_start..];
    for (wi, chunk) in highs.chunks_exact(8).enumerate() {
        let mut w = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
        let first = wi * 64;
        while w != 0 {
            let p = first + w.trailing_zeros() as usize;
            w &= w.wrapping_sub(1);
            // i < n: the high vector holds exactly n set bits (checked by the caller).
            dst[i] = dst[i].wrapping_add(((p - i) as u64) << l);
            i += 1;
        }
    }
    debug_assert_eq!(i, dst.len());
    // The order, without a branch per value, so that it vectorizes.
    let down = dst.windows(2).fold(false, |down, w| down | (w[1] < w[0]));
    !down && dst[0] >= base
}

/// The bits per timestamp of an exponential-gap (Poisson) stream of rate `rate_per_s` at
/// 1 ps resolution: `log2(e / (rate 1 ps))`, the entropy bound a lossless code of the gaps
/// cannot beat on average (the gaps' differential entropy, `log2(e mean)`, at 1 ps bins).
pub fn poisson_entropy_bits(rate_per_s: f64) -> f64 {
    (std::f64::consts::E / (rate_per_s * 1e-12)).log2()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Poisson stream of `n` timestamps at `rate` /s (SplitMix64 uniforms, inverse CDF).
    fn poisson(n: usize, rate: f64, seed: u64) -> Vec<u64> {
        let mut s = seed;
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

    #[test]
    fn batches_round_trip_at_every_shape() {
        let cases: Vec<Vec<u64>> = vec![
            vec![],
            vec![0],
            vec![u64::MAX],
            vec![5, 5, 5, 5],
            vec![0, u64::MAX],
            vec![1, 2, 3, 1_000_000_000_000],
            (0..1000).map(|k| k * 64).collect(),
            poisson(65_536, 5e6, 1),
        ];
        for v in cases {
            let bytes = encode(&v).unwrap();
            assert_eq!(batch_len(&bytes).unwrap(), bytes.len());
            let mut back = vec![7];
            decode(&bytes, &mut back).unwrap();
            assert_eq!(&back[1..], &v[..], "{} values", v.len());
        }
        assert!(matches!(
            encode(&[3, 2]),
            Err(CompactError::Unsorted { index: 1, value: 2 })
        ));
    }

    /// The issue's anchor: a 5e6/s Poisson stream costs within 10 % of log2(e / (r 1 ps)) =
    /// 19.05 bits; Elias-Fano's L + 2 bits is 19.6, 3 % above. At 1e5/s and 5e7/s too.
    #[test]
    fn a_poisson_stream_costs_within_a_few_percent_of_its_entropy() {
        for (rate, seed) in [(5e6, 2), (1e5, 3), (5e7, 4)] {
            let v = poisson(65_536, rate, seed);
            let bytes = encode(&v).unwrap();
            let bits = bytes.len() as f64 * 8.0 / v.len() as f64;
            let bound = poisson_entropy_bits(rate);
            assert!(
                bits > bound,
                "{rate}: {bits} bits beats the entropy {bound}"
            );
            assert!(
                bits < bound * 1.04,
                "{rate}: {bits:.2} bits per timestamp against the bound {bound:.2}"
            );
        }
        assert!((poisson_entropy_bits(5e6) - 19.05).abs() < 0.01);
    }

    /// Every single-bit flip and every truncation of a valid batch is an error, never a panic
    /// or wrong values.
    #[test]
    fn every_flipped_bit_and_every_cut_is_an_error() {
        let v = poisson(300, 5e6, 5);
        let bytes = encode(&v).unwrap();
        let mut out = Vec::new();
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(
                decode(&b, &mut out).is_err(),
                "bit {bit} flipped went unseen"
            );
            assert!(out.is_empty());
        }
        for cut in 0..bytes.len() {
            assert!(decode(&bytes[..cut], &mut out).is_err(), "cut at {cut}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(decode(&longer, &mut out).is_err());
    }
}
