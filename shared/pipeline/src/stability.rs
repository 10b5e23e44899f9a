//! Frequency and time stability of a series of clock-offset estimates: the overlapping Allan
//! deviation (ADEV) and the time deviation (TDEV), from phase (time-error) data on a regular
//! grid. Formulas: W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065
//! (2008): overlapping AVAR eq. (11), MVAR eq. (14), TDEV eq. (17).

/// One averaging time of a stability analysis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityPoint {
    /// Averaging factor m (tau = m tau0).
    pub m: usize,
    /// Averaging time tau, s.
    pub tau_s: f64,
    /// Overlapping Allan deviation sigma_y(tau), dimensionless.
    pub adev: f64,
    /// Time deviation sigma_x(tau), s.
    pub tdev_s: f64,
    /// Number of terms in the MVAR sum (the TDEV's degrees of freedom, roughly).
    pub terms: usize,
}

/// ADEV and TDEV of phase data `x_s` (s) sampled every `tau0_s`, at octave averaging factors
/// m = 1, 2, 4, ... while `N >= 3m + 1` (so that MVAR has at least one term).
///
/// - Overlapping AVAR: `sigma_y^2(tau) = sum_i (x_{i+2m} - 2 x_{i+m} + x_i)^2 / (2 tau^2 (N - 2m))`.
/// - MVAR: `mod sigma_y^2(tau) = sum_j (sum_{i=j}^{j+m-1} (x_{i+2m} - 2 x_{i+m} + x_i))^2 /
///   (2 m^2 tau^2 (N - 3m + 1))`.
/// - TDEV: `sigma_x(tau) = tau / sqrt(3) * mod sigma_y(tau)`.
pub fn stability(x_s: &[f64], tau0_s: f64) -> Vec<StabilityPoint> {
    let n = x_s.len();
    let mut out = Vec::new();
    if !(tau0_s > 0.0 && tau0_s.is_finite()) {
        return out;
    }
    let mut m = 1usize;
    while n > 3 * m {
        let tau = m as f64 * tau0_s;
        // Second differences at lag m, d_i for i in 0..N-2m.
        let d: Vec<f64> = (0..n - 2 * m)
            .map(|i| x_s[i + 2 * m] - 2.0 * x_s[i + m] + x_s[i])
            .collect();
        let avar = d.iter().map(|v| v * v).sum::<f64>() / (2.0 * tau * tau * d.len() as f64);
        // Moving sums of m consecutive second differences.
        let terms = n - 3 * m + 1;
        let mut window: f64 = d[..m].iter().sum();
        let mut acc = window * window;
        for j in 1..terms {
            window += d[j + m - 1] - d[j - 1];
            acc += window * window;
        }
        let mvar = acc / (2.0 * (m * m) as f64 * tau * tau * terms as f64);
        out.push(StabilityPoint {
            m,
            tau_s: tau,
            adev: avar.sqrt(),
            tdev_s: tau / 3f64.sqrt() * mvar.sqrt(),
            terms,
        });
        m *= 2;
    }
    out
}

/// The longest run of consecutive grid intervals in `(interval, value)` pairs sorted by
/// interval: stability needs equally spaced samples, so gaps (lost or unlocked intervals) cut
/// the series.
pub fn longest_run(samples: &[(u64, f64)]) -> &[(u64, f64)] {
    let (mut best, mut start) = ((0, 0), 0);
    for i in 1..=samples.len() {
        if i == samples.len() || samples[i].0 != samples[i - 1].0 + 1 {
            if i - start > best.1 - best.0 {
                best = (start, i);
            }
            start = i;
        }
    }
    &samples[best.0..best.1]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic standard normal sequence (an LCG and Box-Muller).
    fn normals(n: usize) -> Vec<f64> {
        let mut s = 0x2545F4914F6CDD1Du64;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| (-2.0 * u().ln()).sqrt() * (std::f64::consts::TAU * u()).cos())
            .collect()
    }

    /// A frequency offset is a straight phase ramp: its second differences vanish.
    #[test]
    fn a_pure_frequency_offset_has_zero_deviations() {
        let x: Vec<f64> = (0..100).map(|i| 1e-6 + 3e-9 * i as f64 * 0.1).collect();
        for p in stability(&x, 0.1) {
            assert!(p.adev < 1e-12 && p.tdev_s < 1e-18, "{p:?}");
        }
    }

    /// White phase noise of RMS sigma: ADEV = sqrt(3) sigma / tau and, for m >= 2 or so,
    /// TDEV = sigma / sqrt(m) (NIST SP 1065, table 3 and section 5.2.6).
    #[test]
    fn white_phase_noise_has_the_textbook_slopes() {
        let sigma = 10e-12;
        let x: Vec<f64> = normals(20_000).into_iter().map(|z| sigma * z).collect();
        let tau0 = 0.1;
        let pts = stability(&x, tau0);
        assert!(pts.len() >= 10);
        for p in &pts[..6] {
            let adev = 3f64.sqrt() * sigma / p.tau_s;
            assert!((p.adev / adev - 1.0).abs() < 0.05, "{p:?} vs {adev}");
            if p.m >= 4 {
                let tdev = sigma / (p.m as f64).sqrt();
                assert!((p.tdev_s / tdev - 1.0).abs() < 0.1, "{p:?} vs {tdev}");
            }
        }
    }

    #[test]
    fn the_longest_run_of_intervals_is_found() {
        let s = [(1, 0.0), (2, 0.0), (4, 0.0), (5, 0.0), (6, 0.0), (9, 0.0)];
        assert_eq!(longest_run(&s), &s[2..5]);
        assert!(longest_run(&[]).is_empty());
        assert!(stability(&[1.0, 2.0, 3.0], 1.0).is_empty());
    }
}
