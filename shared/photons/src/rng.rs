//! Counter-based randomness: every random number is addressed by a key (link seed, stream,
//! time slot, ...), so that any process can regenerate any part of a run without state, and two
//! parties that never talk draw the same pair births.

/// The SplitMix64 finaliser (Steele, Lea, Flood 2014): a bijective 64-bit mixer.
#[inline]
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A key from a list of words, order-sensitive.
#[inline]
pub fn key(parts: &[u64]) -> u64 {
    parts.iter().fold(0x5EED_C10C_u64, |h, &p| mix(h ^ p))
}

/// The generator of one keyed stream: Xoshiro256++ (Blackman and Vigna, "Scrambled linear
/// pseudorandom number generators", ACM TOMS 47(4), 2021), whose output sequence is fixed by
/// its specification, so recordings stay reproducible across builds. Seeded from the key by
/// SplitMix64 as rand_xoshiro's `Xoshiro256PlusPlus::seed_from_u64` is, so the streams are
/// exactly that crate's (a test checks it). It is our own so that it inlines: the emulator's
/// loops keep its four words in registers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stream {
    s: [u64; 4],
}

impl Stream {
    /// The stream with key `k`: the state is SplitMix64's first four outputs from state `k`.
    #[inline]
    pub fn new(k: u64) -> Stream {
        const PHI: u64 = 0x9E37_79B9_7F4A_7C15;
        let word = |i: u64| mix(k.wrapping_add(i.wrapping_mul(PHI)));
        Stream {
            s: [word(0), word(1), word(2), word(3)],
        }
    }

    /// The next 64-bit output (the reference xoshiro256plusplus.c, `next`).
    #[inline(always)]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }
}

/// Output `n` of the SplitMix64 generator seeded with `k` (Steele, Lea, Flood 2014): a
/// counter-based word, so any one of them costs one mix.
#[inline(always)]
pub fn word_at(k: u64, n: u64) -> u64 {
    mix(k.wrapping_add(n.wrapping_mul(0x9E37_79B9_7F4A_7C15)))
}

/// A generator for one keyed stream.
#[inline]
pub fn stream(k: u64) -> Stream {
    Stream::new(k)
}

/// A uniform number in [0, 1) from a hash.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard normal number addressed by a key (Box-Muller on two hashed uniforms). Used where
/// single values are addressed individually (clock noise), not in the per-photon loops.
pub fn normal_at(k: u64) -> f64 {
    let u1 = unit(mix(k ^ 0x1)).max(f64::MIN_POSITIVE);
    let u2 = unit(mix(k ^ 0x2));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyed_normals_have_unit_variance() {
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for i in 0..n {
            let z = normal_at(key(&[7, i]));
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
    }

    /// Our Xoshiro256++ gives rand_xoshiro's streams word for word (and so the reference
    /// implementation's, which that crate tests against).
    #[test]
    fn streams_are_rand_xoshiros_xoshiro256plusplus() {
        use rand::{RngCore, SeedableRng};
        for i in 0..100 {
            let k = key(&[0x57, i]);
            let mut ours = stream(k);
            let mut theirs = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(k);
            for _ in 0..100 {
                assert_eq!(ours.next_u64(), theirs.next_u64());
            }
        }
    }

    /// `word_at(k, n)` is output n of SplitMix64 seeded with k (rand_xoshiro's, which follows
    /// the reference splitmix64.c).
    #[test]
    fn counter_words_are_splitmix64_outputs() {
        use rand::{RngCore, SeedableRng};
        for i in 0..10 {
            let k = key(&[0x5B, i]);
            let mut theirs = rand_xoshiro::SplitMix64::seed_from_u64(k);
            for n in 0..100 {
                assert_eq!(word_at(k, n), theirs.next_u64());
            }
        }
    }

    #[test]
    fn keys_depend_on_every_part_and_order() {
        assert_ne!(key(&[1, 2]), key(&[2, 1]));
        assert_ne!(key(&[1, 2]), key(&[1, 3]));
        assert_eq!(key(&[1, 2]), key(&[1, 2]));
    }
}
