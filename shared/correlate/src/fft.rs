//! Folded, binned FFT cross-correlation: the coarse stage of acquisition.

use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// A reusable FFT cross-correlator of `n` bins of `bin_ps` each (period `n * bin_ps`).
pub(crate) struct Folder {
    n: usize,
    bin_ps: i64,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn ComplexToReal<f64>>,
    hist: Vec<f64>,
    out: Vec<f64>,
    scratch_fwd: Vec<Complex<f64>>,
    scratch_inv: Vec<Complex<f64>>,
}

impl Folder {
    pub(crate) fn new(n: usize, bin_ps: i64) -> Folder {
        let mut planner = RealFftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let scratch_fwd = forward.make_scratch_vec();
        let scratch_inv = inverse.make_scratch_vec();
        Folder {
            n,
            bin_ps,
            forward,
            inverse,
            hist: vec![0.0; n],
            out: vec![0.0; n],
            scratch_fwd,
            scratch_inv,
        }
    }

    /// The FFT length, in bins.
    pub(crate) fn len(&self) -> usize {
        self.n
    }

    /// Changes the bin width (the FFT length stays).
    pub(crate) fn set_bin_ps(&mut self, bin_ps: i64) {
        self.bin_ps = bin_ps;
    }

    pub(crate) fn period_ps(&self) -> i64 {
        self.n as i64 * self.bin_ps
    }

    /// Folds times `t` (ps, relative to the fold origin, any sign) modulo the period into bins
    /// and returns their spectrum.
    pub(crate) fn spectrum(&mut self, times: impl Iterator<Item = i64>) -> Vec<Complex<f64>> {
        self.fill(times);
        self.transform()
    }

    /// Like [`Folder::spectrum`], for times that fill the window `[0, window_ps)`, with the
    /// window's mean count per bin subtracted inside it.
    ///
    /// Without this, the correlation of a dense window with a dense other side carries that
    /// side's sliding-window count fluctuations (`mean / sqrt(count in window)`, slow in the
    /// lag), which on a 5e6 /s local detector are larger than the Poisson noise of the bins
    /// and halve the peak's significance. A zero-mean window correlates to zero with any
    /// constant rate, so only the bin-scale noise is left.
    pub(crate) fn spectrum_flattened(
        &mut self,
        times: impl Iterator<Item = i64>,
        window_ps: i64,
    ) -> Vec<Complex<f64>> {
        let count = self.fill(times);
        let bins = ((window_ps / self.bin_ps).max(1) as usize).min(self.n);
        let mean = count as f64 / bins as f64;
        self.hist[..bins].iter_mut().for_each(|h| *h -= mean);
        self.transform()
    }

    /// Folds `times` into the histogram; returns how many there were.
    fn fill(&mut self, times: impl Iterator<Item = i64>) -> usize {
        self.hist.iter_mut().for_each(|h| *h = 0.0);
        let period = self.period_ps();
        let mut count = 0;
        for t in times {
            let k = (t.rem_euclid(period) / self.bin_ps) as usize;
            self.hist[k] += 1.0;
            count += 1;
        }
        count
    }

    fn transform(&mut self) -> Vec<Complex<f64>> {
        let mut spec = self.forward.make_output_vec();
        // The planner's own lengths always match, so this cannot fail.
        let _ = self
            .forward
            .process_with_scratch(&mut self.hist, &mut spec, &mut self.scratch_fwd);
        spec
    }

    /// Circular cross-correlation `c[tau] = sum_n first[n] * second[n + tau]` from two spectra.
    pub(crate) fn correlate(&mut self, first: &[Complex<f64>], second: &[Complex<f64>]) -> &[f64] {
        let mut prod: Vec<Complex<f64>> = first
            .iter()
            .zip(second)
            .map(|(f, s)| f.conj() * s)
            .collect();
        if let Some(p) = prod.first_mut() {
            p.im = 0.0;
        }
        if let Some(p) = prod.last_mut() {
            p.im = 0.0;
        }
        let _ = self
            .inverse
            .process_with_scratch(&mut prod, &mut self.out, &mut self.scratch_inv);
        let norm = 1.0 / self.n as f64;
        self.out.iter_mut().for_each(|v| *v *= norm);
        &self.out
    }
}

/// The strongest peak of a correlation and the background statistics without it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PeakStats {
    /// Lag (in bins, signed) of the left bin of the best two-bin sum.
    pub lag_bins: i64,
    /// (peak - background mean) / background std of the two-bin sums.
    pub significance: f64,
    /// The same for the strongest two-bin sum outside the excluded zone.
    pub runner_up: f64,
}

/// Finds the best two-bin sum among lags within `+-max_lag_bins` (the searched offset range),
/// with mean and std over those lags excluding `+-exclude_bins` around it. Two-bin sums keep a
/// peak whole when it straddles a bin edge.
pub(crate) fn peak_stats(c: &[f64], max_lag_bins: i64, exclude_bins: i64) -> Option<PeakStats> {
    let n = c.len() as i64;
    let at = |lag: i64| {
        let i = lag.rem_euclid(n) as usize;
        let j = (lag + 1).rem_euclid(n) as usize;
        c[i] + c[j]
    };
    let lags = -max_lag_bins..max_lag_bins;
    let (mut best, mut best_lag) = (f64::NEG_INFINITY, 0);
    let (mut sum, mut sum2, mut count) = (0.0, 0.0, 0.0);
    for lag in lags.clone() {
        let v = at(lag);
        sum += v;
        sum2 += v * v;
        count += 1.0;
        if v > best {
            best = v;
            best_lag = lag;
        }
    }
    let mut runner = f64::NEG_INFINITY;
    for lag in lags {
        let v = at(lag);
        if (lag - best_lag).abs() <= exclude_bins {
            sum -= v;
            sum2 -= v * v;
            count -= 1.0;
        } else if v > runner {
            runner = v;
        }
    }
    if count < 16.0 {
        return None;
    }
    let mean = sum / count;
    let std = (sum2 / count - mean * mean).max(0.0).sqrt();
    if std <= 0.0 {
        return None;
    }
    Some(PeakStats {
        lag_bins: best_lag,
        significance: (best - mean) / std,
        runner_up: (runner - mean) / std,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correlation_peaks_at_the_injected_lag() {
        let mut f = Folder::new(1024, 10);
        // A fixed pseudo-random set of times (an LCG), so the background has no structure.
        let mut x = 12345u64;
        let first: Vec<i64> = (0..200)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((x >> 33) % 10240) as i64
            })
            .collect();
        let second: Vec<i64> = first.iter().map(|t| t + 330).collect();
        let a = f.spectrum(first.iter().copied());
        let b = f.spectrum(second.iter().copied());
        let c = f.correlate(&a, &b).to_vec();
        let p = peak_stats(&c, 500, 2).unwrap();
        assert!((32..=33).contains(&p.lag_bins), "lag {}", p.lag_bins);
        assert!(p.significance > 10.0);
    }
}
