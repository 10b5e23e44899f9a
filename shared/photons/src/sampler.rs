//! The per-photon samplers: exponential gaps and truncated Gaussian jitter, by the ziggurat
//! method (Marsaglia and Tsang, "The Ziggurat Method for Generating Random Variables", J. Stat.
//! Softw. 5(8), 2000), with the layer index and the uniform taken from disjoint bits of one
//! 64-bit word (Doornik, "An Improved Ziggurat Method to Generate Normal Random Samples", 2005).
//!
//! Both samplers are exact: the fast path (99.6 % of normal and 99.4 % of exponential draws, with
//! 1024 layers) accepts a point that lies under
//! the density for certain, and the rest is decided by the density itself or by the exact tail
//! method, so the output has the analytic distribution to the precision of f64 arithmetic on a
//! 52-bit uniform. They are small and `#[inline]` so that the emulator's loops keep the
//! generator's state in registers.

use std::sync::LazyLock;

use crate::rng::{self, Stream};

/// Layers of each ziggurat (the index is the low 10 bits of a word, the uniform the top 52).
/// More layers than the usual 256 send fewer draws to the slow path (0.4 % instead of 1.5 % for
/// the normal, 0.6 % instead of 2.2 % for the exponential), whose density evaluations and
/// branch misses cost far more than the 16 kB tables.
const LAYERS: usize = 1024;

/// The layer index of a word.
#[inline(always)]
fn layer(w: u64) -> usize {
    (w as usize) & (LAYERS - 1)
}

/// Right edge of the normal ziggurat's base layer for 1024 layers: the r for which the
/// recursion of Marsaglia and Tsang (2000, eq. 2) closes the top layer, solved by bisection in
/// 50-digit arithmetic (it gives their 3.6541528853610088 for 256 layers).
const NORMAL_R: f64 = 4.038_849_846_109_504;

/// Area of each layer of the normal ziggurat under the unnormalised density `exp(-x^2/2)`:
/// `v = r f(r) + sqrt(pi/2) erfc(r / sqrt(2))`, in the same arithmetic.
const NORMAL_V: f64 = 0.001_226_324_646_353_088;

/// Right edge of the exponential ziggurat's base layer for 1024 layers, solved likewise (it
/// gives Marsaglia and Tsang's 7.6971174701310497 for 256 layers). The layer area is
/// `v = (r + 1) exp(-r)`.
const EXP_R: f64 = 9.256_164_544_265_543;

/// The layer edges `x` (decreasing, `x[LAYERS] = 0`) and the density at them, `f[i] = f(x[i])`.
/// Layer 0 is the base strip, `x[0] = v / f(r)` wide, with the tail beyond `x[1] = r`; layer
/// i >= 1 is the box `[0, x[i]] x [f(x[i]), f(x[i + 1])]`.
#[derive(Debug)]
pub struct Ziggurat {
    x: [f64; LAYERS + 1],
    f: [f64; LAYERS + 1],
}

impl Ziggurat {
    /// Builds the layers of a decreasing density `pdf` on [0, inf) with inverse `inv_pdf`, from
    /// the base edge `r` and the common area `v` (Marsaglia and Tsang 2000, eq. 2:
    /// `x[i + 1] = f^-1(v / x[i] + f(x[i]))`).
    fn build(r: f64, v: f64, pdf: impl Fn(f64) -> f64, inv_pdf: impl Fn(f64) -> f64) -> Self {
        let mut x = [0.0; LAYERS + 1];
        x[0] = v / pdf(r);
        x[1] = r;
        for i in 1..LAYERS - 1 {
            x[i + 1] = inv_pdf(v / x[i] + pdf(x[i]));
        }
        x[LAYERS] = 0.0;
        let mut f = [0.0; LAYERS + 1];
        for (fi, &xi) in f.iter_mut().zip(&x) {
            *fi = pdf(xi);
        }
        Ziggurat { x, f }
    }

    /// The normal ziggurat (density `exp(-x^2/2)`).
    pub fn normal() -> &'static Ziggurat {
        static T: LazyLock<Ziggurat> = LazyLock::new(|| {
            Ziggurat::build(NORMAL_R, NORMAL_V, normal_pdf, |y| (-2.0 * y.ln()).sqrt())
        });
        &T
    }

    /// The exponential ziggurat (density `exp(-x)`).
    pub fn exponential() -> &'static Ziggurat {
        static T: LazyLock<Ziggurat> = LazyLock::new(|| {
            Ziggurat::build(
                EXP_R,
                (EXP_R + 1.0) * (-EXP_R).exp(),
                |x| (-x).exp(),
                |y| -y.ln(),
            )
        });
        &T
    }
}

/// The unnormalised standard normal density.
#[inline]
fn normal_pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp()
}

/// Runs a rare, out-of-line step on a copy of the generator and takes the copy back, so that
/// the caller's generator never has its address taken and can live in registers in the loops.
#[inline(always)]
fn on_a_copy<T>(r: &mut Stream, f: impl FnOnce(&mut Stream) -> T) -> T {
    let mut c = r.clone();
    let out = f(&mut c);
    *r = c;
    out
}

/// A uniform in [1, 2) from the top 52 bits of `w` (the bits above the layer index).
#[inline]
fn one_to_two(w: u64) -> f64 {
    f64::from_bits((w >> 12) | 0x3FF0_0000_0000_0000)
}

/// A uniform in (0, 1), never 0 (for logarithms).
#[inline]
fn open01(w: u64) -> f64 {
    ((w >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

/// A uniform in [0, 1) with 53 bits.
#[inline]
pub fn unit(r: &mut Stream) -> f64 {
    (r.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard exponential number (mean 1), ziggurat method.
#[inline]
pub fn exponential(r: &mut Stream, z: &Ziggurat) -> f64 {
    loop {
        let w = r.next_u64();
        let i = layer(w);
        // Uniform in (0, 1]: 2^-52 steps, shifted by half a step so that it is never 0.
        let u = one_to_two(w) - (1.0 - f64::EPSILON / 2.0);
        let x = u * z.x[i];
        if x < z.x[i + 1] {
            return x;
        }
        if let Some(x) = on_a_copy(r, |c| exponential_slow(c, z, i, x)) {
            return x;
        }
    }
}

/// The exponential's rare cases: the tail beyond r (memoryless: r plus a fresh exponential,
/// by inversion) and the wedge test against the density. `None` rejects the point.
#[cold]
fn exponential_slow(r: &mut Stream, z: &Ziggurat, i: usize, x: f64) -> Option<f64> {
    if i == 0 {
        return Some(EXP_R - open01(r.next_u64()).ln());
    }
    let y = z.f[i + 1] + (z.f[i] - z.f[i + 1]) * unit(r);
    (y < (-x).exp()).then_some(x)
}

/// A standard normal number truncated to `[-k, k]`, ziggurat method. Truncation is by
/// rejection, so the result has exactly the conditional distribution.
#[inline]
pub fn truncated_normal(r: &mut Stream, z: &Ziggurat, k: f64) -> f64 {
    loop {
        let w = r.next_u64();
        let i = layer(w);
        // Uniform in [-1, 1): the sign is the top bit.
        let u = 2.0 * one_to_two(w) - 3.0;
        let x = u * z.x[i];
        let candidate = if x.abs() < z.x[i + 1] {
            Some(x)
        } else {
            on_a_copy(r, |c| normal_slow(c, z, i, u, x))
        };
        if let Some(x) = candidate {
            if x.abs() <= k {
                return x;
            }
        }
    }
}

/// The standard normal truncated to `[-k, k]` as a counter-based sequence: number `n` of
/// sequence `key` takes its first ziggurat attempt from SplitMix64 word `n` of `key`, and the
/// rare rest (0.4 % at k = 5) from a stream keyed by (key, n), so every number costs one
/// word, can be drawn alone, and depends on no other. The fast path's bounds are cut at k, so
/// that a number accepted there needs no truncation test. Truncation is by rejection, so the
/// result has exactly the conditional distribution.
#[derive(Debug, Clone)]
pub struct TruncatedNormal {
    /// The layer edges (a copy of the normal ziggurat's, next to `fast` in memory).
    x: [f64; LAYERS + 1],
    /// `min(x[i + 1], k)`: the fast path accepts `|x| < fast[i]` in layer i.
    fast: [f64; LAYERS],
    k: f64,
}

impl TruncatedNormal {
    /// Truncation at `k` sigma.
    pub fn new(k: f64) -> Self {
        let z = Ziggurat::normal();
        let mut fast = [0.0; LAYERS];
        for (i, f) in fast.iter_mut().enumerate() {
            *f = z.x[i + 1].min(k);
        }
        TruncatedNormal { x: z.x, fast, k }
    }

    /// Number `n` of sequence `key`.
    #[inline(always)]
    pub fn at(&self, key: u64, n: u64) -> f64 {
        let w = rng::word_at(key, n);
        let i = layer(w);
        // Uniform in [-1, 1): the sign is the top bit.
        let u = 2.0 * one_to_two(w) - 3.0;
        let x = u * self.x[i];
        if x.abs() < self.fast[i] {
            return x;
        }
        self.rest(key, n, i, u, x)
    }

    /// The rest of [`TruncatedNormal::at`] when its first attempt did not accept at once.
    #[cold]
    fn rest(&self, key: u64, n: u64, i: usize, u: f64, x: f64) -> f64 {
        let z = Ziggurat::normal();
        let mut r = Stream::new(rng::key(&[key, n]));
        let first = if x.abs() < z.x[i + 1] {
            Some(x)
        } else {
            normal_slow(&mut r, z, i, u, x)
        };
        match first {
            Some(x) if x.abs() <= self.k => x,
            _ => truncated_normal(&mut r, z, self.k),
        }
    }
}

/// The normal's rare cases: the tail beyond r by Marsaglia's method (1964: x = -ln(u1) / r,
/// y = -ln(u2), accepted when 2y > x^2, gives r + x), and the wedge test against the density.
/// `None` rejects the point.
#[cold]
fn normal_slow(r: &mut Stream, z: &Ziggurat, i: usize, u: f64, x: f64) -> Option<f64> {
    if i == 0 {
        loop {
            let tx = -open01(r.next_u64()).ln() / NORMAL_R;
            let ty = -open01(r.next_u64()).ln();
            if 2.0 * ty > tx * tx {
                let t = NORMAL_R + tx;
                return Some(if u < 0.0 { -t } else { t });
            }
        }
    }
    let y = z.f[i + 1] + (z.f[i] - z.f[i + 1]) * unit(r);
    (y < normal_pdf(x)).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pearson's chi-square of counts against expected counts.
    fn chi_square(counts: &[u64], expected: &[f64]) -> f64 {
        counts
            .iter()
            .zip(expected)
            .map(|(&c, &e)| (c as f64 - e).powi(2) / e)
            .sum()
    }

    /// A chi-square bound that a correct sampler exceeds with probability below 1e-6 (the
    /// Wilson-Hilferty approximation at z = 4.9), and that a sampler off by a fraction of a
    /// percent in any bin with thousands of expected counts cannot meet.
    fn chi_square_bound(dof: usize) -> f64 {
        let d = dof as f64;
        let a = 2.0 / (9.0 * d);
        d * (1.0 - a + 4.9 * a.sqrt()).powi(3)
    }

    /// The complementary error function, by the continued fraction of Lentz's method for
    /// x > 2 and the Taylor series of erf below (Abramowitz and Stegun 7.1.5, 7.1.14);
    /// relative error below 1e-13 for the arguments used here.
    fn erfc(x: f64) -> f64 {
        if x < 0.0 {
            return 2.0 - erfc(-x);
        }
        if x < 2.0 {
            // erf(x) = 2/sqrt(pi) sum (-1)^n x^(2n+1) / (n! (2n+1)).
            let (mut term, mut sum) = (x, x);
            for n in 1..80 {
                term *= -x * x / n as f64;
                sum += term / (2 * n + 1) as f64;
            }
            return 1.0 - 2.0 / std::f64::consts::PI.sqrt() * sum;
        }
        // erfc(x) = exp(-x^2)/sqrt(pi) * 1/(x + 1/2/(x + 1/(x + 3/2/(x + ...)))).
        let mut f = x;
        for n in (1..120).rev() {
            f = x + (n as f64 / 2.0) / f;
        }
        (-x * x).exp() / std::f64::consts::PI.sqrt() / f
    }

    fn normal_cdf(x: f64) -> f64 {
        0.5 * erfc(-x / std::f64::consts::SQRT_2)
    }

    #[test]
    fn erfc_matches_known_values() {
        // Abramowitz and Stegun table 7.1 and erfc(3) = 2.209049699858544e-5.
        assert!((erfc(0.5) - 0.479_500_122_186_953_5).abs() < 1e-14);
        assert!((erfc(1.0) - 0.157_299_207_050_285_13).abs() < 1e-14);
        assert!((erfc(3.0) / 2.209_049_699_858_544e-5 - 1.0).abs() < 1e-12);
    }

    /// The layers are the ziggurat's: the base strip and every box have the common area v,
    /// the top box closes at the density's peak, and the edges decrease. With 256 layers the
    /// construction gives the published tables (rand_distr's ziggurat_tables).
    #[test]
    fn ziggurat_layers_have_equal_areas() {
        let v_exp = (EXP_R + 1.0) * (-EXP_R).exp();
        for (z, r, v) in [
            (Ziggurat::normal(), NORMAL_R, NORMAL_V),
            (Ziggurat::exponential(), EXP_R, v_exp),
        ] {
            assert_eq!(z.x[1], r);
            assert!((z.x[0] * z.f[1] / v - 1.0).abs() < 1e-12);
            for i in 1..LAYERS {
                let area = z.x[i] * (z.f[i + 1] - z.f[i]);
                assert!((area / v - 1.0).abs() < 1e-9, "layer {i}: {area} vs {v}");
            }
            assert_eq!(z.f[LAYERS], 1.0);
            assert!(z.x.windows(2).all(|w| w[0] > w[1]));
        }
    }

    #[test]
    fn the_construction_gives_the_published_256_layer_tables() {
        // Marsaglia and Tsang's r and v for 256 layers; rand_distr's ZIG_NORM_X[2], [255] and
        // ZIG_EXP_X[0], [255].
        let (r, v): (f64, f64) = (3.654_152_885_361_009, 0.004_928_673_233_974_654_9);
        let mut x = vec![v / normal_pdf(r), r];
        for i in 1..255 {
            x.push((-2.0 * (v / x[i] + normal_pdf(x[i])).ln()).sqrt());
        }
        assert!((x[2] - 3.449_278_298_560_964_5).abs() < 1e-12, "{}", x[2]);
        assert!(
            (x[255] - 0.215_241_895_913_273_8).abs() < 1e-9,
            "{}",
            x[255]
        );
        let r: f64 = 7.697_117_470_131_05;
        let v = (r + 1.0) * (-r).exp();
        let mut x = vec![v / (-r).exp(), r];
        for i in 1..255 {
            x.push(-(v / x[i] + (-x[i]).exp()).ln());
        }
        assert!((x[0] - 8.697_117_470_131_053).abs() < 1e-12, "{}", x[0]);
        assert!(
            (x[255] - 0.063_852_163_815_001_57).abs() < 1e-9,
            "{}",
            x[255]
        );
    }

    /// Exponential samples against exp(-x): mean and variance 1, and a chi-square on bins of
    /// equal probability, finer in the tail (beyond r = 7.7, where the tail method takes over).
    #[test]
    fn exponential_has_the_exponential_distribution() {
        let z = Ziggurat::exponential();
        let mut r = rng::stream(rng::key(&[0xE4, 1]));
        let n = 4_000_000u64;
        // Edges at equal steps of the CDF (200 bins), then 10 more bins splitting the last.
        let bins = 200;
        let mut edges: Vec<f64> = (1..bins)
            .map(|j| -(1.0 - j as f64 / bins as f64).ln())
            .collect();
        let last = *edges.last().unwrap();
        edges.extend((1..10).map(|j| last + j as f64));
        let mut counts = vec![0u64; edges.len() + 1];
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = exponential(&mut r, z);
            s += x;
            s2 += x * x;
            counts[edges.partition_point(|&e| e <= x)] += 1;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard errors: 1/sqrt(n) for the mean, sqrt(8/n) for the variance.
        assert!((mean - 1.0).abs() < 5.0 / (n as f64).sqrt(), "{mean}");
        assert!((var - 1.0).abs() < 5.0 * (8.0 / n as f64).sqrt(), "{var}");
        let cdf = |x: f64| 1.0 - (-x).exp();
        let mut lo = 0.0;
        let expected: Vec<f64> = edges
            .iter()
            .chain(std::iter::once(&f64::INFINITY))
            .map(|&e| {
                let p = cdf(e) - cdf(lo);
                lo = e;
                p * n as f64
            })
            .collect();
        let chi2 = chi_square(&counts, &expected);
        let bound = chi_square_bound(counts.len() - 1);
        assert!(chi2 < bound, "chi2 {chi2} > {bound}");
        // The tail beyond the base layer's edge holds exp(-r) of the mass.
        let tail = counts[edges.partition_point(|&e| e <= EXP_R)..]
            .iter()
            .sum::<u64>();
        assert!(tail > 0);
    }

    /// Truncated normal samples against the analytic truncated distribution, for a truncation
    /// inside the base layer (k = 2.5, rejection on the fast path) and beyond it (k = 5 > r =
    /// 4.04, through the tail method): mean 0, variance `1 - 2 k phi(k) / (2 Phi(k) - 1)`, a
    /// chi-square on bins of equal probability (finer in the tails), and nothing beyond k.
    #[test]
    fn truncated_normal_has_the_truncated_normal_distribution() {
        let z = Ziggurat::normal();
        // Both samplers: the counter-based one of the emulator (its first attempt from word n,
        // its rest from a stream of its own) and the stream one of its rare rest.
        for (k, seed, counter_based) in [
            (2.5, 2u64, true),
            (5.0, 3, true),
            (2.5, 4, false),
            (5.0, 5, false),
        ] {
            let key = rng::key(&[0x4E, seed]);
            let mut r = rng::stream(key);
            let sampler = TruncatedNormal::new(k);
            let n = 4_000_000u64;
            let mass = 2.0 * normal_cdf(k) - 1.0;
            let cdf = |x: f64| (normal_cdf(x) - normal_cdf(-k)) / mass;
            // 200 bins of equal probability, by bisection on the CDF.
            let bins = 200;
            let quantile = |p: f64| {
                let (mut a, mut b) = (-k, k);
                for _ in 0..80 {
                    let m = 0.5 * (a + b);
                    if cdf(m) < p {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                0.5 * (a + b)
            };
            let mut edges: Vec<f64> = (1..bins)
                .map(|j| quantile(j as f64 / bins as f64))
                .collect();
            // Finer bins in both tails, including across r = 3.65 where the tail method starts.
            let (first, last) = (edges[0], *edges.last().unwrap());
            let steps = 8;
            let mut tails: Vec<f64> = (1..steps)
                .flat_map(|j| {
                    let d = (k - last) * j as f64 / steps as f64;
                    [first - d, last + d]
                })
                .collect();
            edges.append(&mut tails);
            edges.sort_by(f64::total_cmp);
            let mut counts = vec![0u64; edges.len() + 1];
            let (mut s, mut s2, mut beyond) = (0.0, 0.0, 0u64);
            for i in 0..n {
                let x = if counter_based {
                    sampler.at(key, i)
                } else {
                    truncated_normal(&mut r, z, k)
                };
                s += x;
                s2 += x * x;
                beyond += u64::from(x.abs() > k);
                counts[edges.partition_point(|&e| e <= x)] += 1;
            }
            assert_eq!(beyond, 0);
            let mean = s / n as f64;
            let var = s2 / n as f64 - mean * mean;
            let phi = (-0.5 * k * k).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let var_expected = 1.0 - 2.0 * k * phi / mass;
            assert!(
                (mean).abs() < 5.0 * (var_expected / n as f64).sqrt(),
                "{k}: {mean}"
            );
            // The variance of x^2 is at most 2 for a (truncated) unit normal.
            assert!(
                (var - var_expected).abs() < 5.0 * (2.0 / n as f64).sqrt(),
                "{k}: {var} vs {var_expected}"
            );
            let mut lo = -k;
            let expected: Vec<f64> = edges
                .iter()
                .chain(std::iter::once(&k))
                .map(|&e| {
                    let p = cdf(e) - cdf(lo);
                    lo = e;
                    p * n as f64
                })
                .collect();
            let chi2 = chi_square(&counts, &expected);
            let bound = chi_square_bound(counts.len() - 1);
            assert!(chi2 < bound, "{k}: chi2 {chi2} > {bound}");
        }
    }

    /// A sampler that is wrong by a little fails the same chi-square, so the check has the
    /// power to catch what it guards against: a normal with sigma 1 % too wide, and one whose
    /// tail beyond 3.5 sigma (4.7e-4 of the mass) went missing.
    #[test]
    fn the_chi_square_check_catches_a_slightly_wrong_normal() {
        let z = Ziggurat::normal();
        let k = 5.0;
        let n = 4_000_000u64;
        let bins = 200;
        let edges: Vec<f64> = (1..bins)
            .map(|j| -4.0 + 8.0 * j as f64 / bins as f64)
            .collect();
        let mass = 2.0 * normal_cdf(k) - 1.0;
        let cdf = |x: f64| (normal_cdf(x) - normal_cdf(-k)) / mass;
        let mut lo = -k;
        let expected: Vec<f64> = edges
            .iter()
            .chain(std::iter::once(&k))
            .map(|&e| {
                let p = cdf(e) - cdf(lo);
                lo = e;
                p * n as f64
            })
            .collect();
        let bound = chi_square_bound(bins - 1);
        for (scale, cut, right) in [(1.0, k, true), (1.01, k, false), (1.0, 3.5, false)] {
            let mut r = rng::stream(rng::key(&[0x4E, 9]));
            let mut counts = vec![0u64; bins];
            for _ in 0..n {
                let x = scale * truncated_normal(&mut r, z, cut);
                counts[edges.partition_point(|&e| e <= x)] += 1;
            }
            let chi2 = chi_square(&counts, &expected);
            assert_eq!(
                chi2 < bound,
                right,
                "scale {scale}, cut {cut}: chi2 {chi2} vs {bound}"
            );
        }
    }
}
