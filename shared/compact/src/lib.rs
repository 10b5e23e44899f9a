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
//! low_i)`. No prefix sum, no branch per value but the loop's. On a CPU with AVX-512 (VBMI2)
//! the decoder does the same eight values at a time, with no branch per value at all: a
//! `vpcompressb` per high word, a `vpermb` per eight low fields (see `avx512`); a test holds
//! it to the plain decoder's values at every width.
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
    decode_on(data, out, true)
}

/// [`decode`] without the AVX-512 kernel (the AVX2 or plain build only), for benchmarks that
/// show what a CPU without AVX-512 gets. Same checks, same values.
#[doc(hidden)]
pub fn decode_without_avx512(data: &[u8], out: &mut Vec<u64>) -> Result<(), CompactError> {
    decode_on(data, out, false)
}

fn decode_on(data: &[u8], out: &mut Vec<u64>, avx512: bool) -> Result<(), CompactError> {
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
    let sorted = unpack(body, high_start, l, h.base, &mut out[start..], avx512);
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
/// past 2^64 lands below the one before it, or below the base). Runs the AVX-512 decode for
/// `1 <= L <= 56` where the CPU has AVX-512 VBMI2 (unless `avx512` is false), else a build with BMI1, BMI2, POPCNT and
/// AVX2 where the CPU has them (one-uop `blsr`, `tzcnt`, `shrx`, `shlx`; a vector
/// order check), else the plain build of the same code.
fn unpack(
    body: &[u8],
    high_start: usize,
    l: u32,
    base: u64,
    dst: &mut [u64],
    avx512: bool,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if avx512 && (1..=56).contains(&l) && avx512::available() {
            // SAFETY: the CPU has every feature `avx512::unpack` enables (checked just above);
            // its other requirements are this function's (a checked batch).
            return unsafe { avx512::unpack(body, high_start, l, base, dst) };
        }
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

/// The decode on AVX-512 (F, BW, VBMI, VBMI2): 8 values per instruction, no branch per value.
///
/// - The high vector, one 64-bit word at a time: `vpcompressb` of the byte indices 0 to 63
///   under the word as a mask gives the positions of its set bits (Lemire et al., "Parsing
///   gigabytes of JSON per second", VLDB J. 2019, and its successors decode bitmaps this way);
///   widened to u64 lanes, plus the word's first bit and minus the values' indices, they are the
///   high parts `h_i = p_i - i`, stored with a lane mask (never past the `n` slots).
/// - The low bits, eight values (exactly `L` bytes) at a time: one 64-byte load, `vpermb` puts
///   each value's 8 bytes in its lane, `vpsrlvq` and a mask cut its field, and
///   `(h << L | low) + base` is the value.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Whether this CPU runs [`unpack`].
    pub(super) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vbmi")
            && std::arch::is_x86_feature_detected!("avx512vbmi2")
            && std::arch::is_x86_feature_detected!("popcnt")
    }

    /// [`super::unpack_with`] for `1 <= l <= 56`, same contract and result.
    ///
    /// # Safety
    ///
    /// The CPU has AVX-512 F, BW, VBMI and VBMI2 and POPCNT ([`available`]), and the batch is
    /// checked: `body` holds the low words then the high vector from word `high_start` on, with
    /// exactly `dst.len()` set bits, and `dst.len() > 0`.
    #[target_feature(enable = "avx512f,avx512bw,avx512vbmi,avx512vbmi2,popcnt")]
    pub(super) unsafe fn unpack(
        body: &[u8],
        high_start: usize,
        l: u32,
        base: u64,
        dst: &mut [u64],
    ) -> bool {
        debug_assert!((1..=56).contains(&l) && !dst.is_empty());
        let n = dst.len();
        let bytes: [u8; 64] = std::array::from_fn(|k| k as u8);
        // SAFETY (every load and store on a local array below): it is 64 bytes long.
        let byte_index = unsafe { _mm512_loadu_si512(bytes.as_ptr().cast()) };
        let lane = _mm512_set_epi64(7, 6, 5, 4, 3, 2, 1, 0);
        let mut positions = [0u8; 64];
        let mut i = 0usize;
        for (k, chunk) in body[8 * high_start..].chunks_exact(8).enumerate() {
            let w = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
            let c = w.count_ones() as usize;
            let packed = _mm512_maskz_compress_epi8(w, byte_index);
            // SAFETY: see above.
            unsafe { _mm512_storeu_si512(positions.as_mut_ptr().cast(), packed) };
            // h = 64 k + position - (i + m + lane) for the m-th set bit of the word.
            let mut first = _mm512_sub_epi64(_mm512_set1_epi64((64 * k - i) as i64), lane);
            let mut m = 0;
            while m < c {
                // SAFETY: m < c <= 64, and the 8 bytes read from m stay inside `positions`
                // when m <= 56, which holds as m is a multiple of 8 below 64.
                let eight = unsafe { _mm_loadl_epi64(positions.as_ptr().add(m).cast()) };
                let h = _mm512_add_epi64(_mm512_cvtepu8_epi64(eight), first);
                let keep = if c - m >= 8 {
                    0xFF
                } else {
                    (1u8 << (c - m)) - 1
                };
                // SAFETY: lane j is stored only when m + j < c, and i + c <= n: the high
                // vector holds n set bits.
                unsafe { _mm512_mask_storeu_epi64(dst.as_mut_ptr().add(i + m).cast(), keep, h) };
                first = _mm512_sub_epi64(first, _mm512_set1_epi64(8));
                m += 8;
            }
            i += c;
        }
        debug_assert_eq!(i, n);
        let lu = l as usize;
        let pick: [u8; 64] = std::array::from_fn(|k| ((k / 8 * lu) / 8 + k % 8) as u8);
        // SAFETY: see above (64 bytes).
        let pick = unsafe { _mm512_loadu_si512(pick.as_ptr().cast()) };
        let shift: [u64; 8] = std::array::from_fn(|j| ((j * lu) & 7) as u64);
        // SAFETY: see above (8 u64).
        let shift = unsafe { _mm512_loadu_si512(shift.as_ptr().cast()) };
        let mask = _mm512_set1_epi64((u64::MAX >> (64 - l)) as i64);
        let basev = _mm512_set1_epi64(base as i64);
        let count = _mm_cvtsi64_si128(i64::from(l));
        // A group's 64-byte load must stay inside `body`; the last groups go the scalar way.
        let vector_groups = (n / 8).min(body.len().saturating_sub(64) / lu + 1);
        let vector_groups = if body.len() < 64 { 0 } else { vector_groups };
        for g in 0..vector_groups {
            // SAFETY: g L + 64 <= body.len() (vector_groups above) and 8 g + 8 <= n.
            let raw = unsafe { _mm512_loadu_si512(body.as_ptr().add(g * lu).cast()) };
            let low = _mm512_and_si512(
                _mm512_srlv_epi64(_mm512_permutexvar_epi8(pick, raw), shift),
                mask,
            );
            let at = dst[8 * g..8 * g + 8].as_mut_ptr();
            // SAFETY: `at` starts 8 u64 of `dst`.
            let h = unsafe { _mm512_loadu_si512(at.cast()) };
            let x = _mm512_add_epi64(_mm512_or_si512(_mm512_sll_epi64(h, count), low), basev);
            // SAFETY: as the load.
            unsafe { _mm512_storeu_si512(at.cast(), x) };
        }
        let low_mask = u64::MAX >> (64 - l);
        for (k, d) in dst.iter_mut().enumerate().skip(8 * vector_groups) {
            let bit = k * lu;
            let w = u64::from_le_bytes(body[bit >> 3..(bit >> 3) + 8].try_into().expect("8 bytes"));
            *d = base.wrapping_add((*d << l) | ((w >> (bit & 7)) & low_mask));
        }
        let down = dst.windows(2).fold(false, |down, w| down | (w[1] < w[0]));
        !down && dst[0] >= base
    }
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

    /// The AVX-512 decode gives the plain one's values, bit for bit, at every low width it
    /// takes (1 to 56), at counts around its 8-lane groups, and on batches shorter than its
    /// 64-byte loads; and both reject the same unsorted low bits. Skipped (and says so) on a
    /// CPU without AVX-512 VBMI2.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx512_decode_equals_the_plain_one() {
        if !avx512::available() {
            eprintln!("skipped: this CPU has no AVX-512 VBMI2");
            return;
        }
        let (mut checked, mut unsorted) = (0, 0);
        for l_goal in 1..=56u32 {
            for n in [1usize, 2, 7, 8, 9, 15, 16, 17, 63, 64, 65, 127, 300, 1000] {
                // Gaps about 2^l_goal, so that L lands at or near l_goal.
                let mut s = u64::from(l_goal) * 7919 + n as u64;
                let mut t = 1u64 << 20;
                let v: Vec<u64> = (0..n)
                    .map(|_| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        t += (s >> 11) % (2u64 << l_goal);
                        t
                    })
                    .collect();
                let bytes = encode(&v).unwrap();
                let h = header(&bytes).unwrap();
                if !(1..=56).contains(&h.l) {
                    continue;
                }
                let body = &bytes[HEADER_BYTES..];
                let high_start = (h.n * u64::from(h.l)).div_ceil(64) as usize;
                let (mut plain, mut fast) = (vec![0; n], vec![0; n]);
                assert!(unpack_with(body, high_start, h.l, h.base, &mut plain));
                // SAFETY: the CPU has the features (checked above); the batch is `encode`'s.
                assert!(unsafe { avx512::unpack(body, high_start, h.l, h.base, &mut fast) });
                assert_eq!(plain, v, "plain, L {} n {n}", h.l);
                assert_eq!(fast, v, "AVX-512, L {} n {n}", h.l);
                // The first two values in one high bucket, the first's low bits all ones and
                // the second's zero: unsorted, and both say so.
                if n >= 2 && body[8 * high_start] & 0b11 == 0b11 {
                    let mut bad = body.to_vec();
                    for bit in 0..2 * h.l as usize {
                        let one = bit < h.l as usize;
                        bad[bit / 8] =
                            (bad[bit / 8] & !(1 << (bit % 8))) | (u8::from(one) << (bit % 8));
                    }
                    let a = unpack_with(&bad, high_start, h.l, h.base, &mut plain);
                    // SAFETY: as above; the high vector is unchanged.
                    let b = unsafe { avx512::unpack(&bad, high_start, h.l, h.base, &mut fast) };
                    assert_eq!((a, b), (false, false), "L {} n {n}", h.l);
                    unsorted += 1;
                }
                checked += 1;
            }
        }
        assert!(
            checked > 600 && unsorted > 100,
            "{checked} shapes, {unsorted} unsorted"
        );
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
