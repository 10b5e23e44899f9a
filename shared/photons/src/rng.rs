//! Counter-based randomness: every random number is addressed by a key (link seed, stream,
//! time slot, ...), so that any process can regenerate any part of a run without state, and two
//! parties that never talk draw the same pair births.

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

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

/// A generator for one keyed stream (Xoshiro256++, whose output sequence is fixed by its
/// specification, so recordings stay reproducible across builds).
#[inline]
pub fn stream(k: u64) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(k)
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

    #[test]
    fn keys_depend_on_every_part_and_order() {
        assert_ne!(key(&[1, 2]), key(&[2, 1]));
        assert_ne!(key(&[1, 2]), key(&[1, 3]));
        assert_eq!(key(&[1, 2]), key(&[1, 2]));
    }
}
