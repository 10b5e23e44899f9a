//! Folded, binned FFT cross-correlation: the coarse stage of acquisition.

use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// A reusable FFT cross-correlator of `n` bins of `bin_ps` each (period `n * bin_ps`).
///
/// Its buffers live as long as it does: at the largest FFT a drift hypothesis costs two
/// transforms of a few MB each, and allocating (and faulting in) fresh ones every time would
/// cost about as much again.
pub(crate) struct Folder {
    n: usize,
    bin_ps: i64,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn ComplexToReal<f64>>,
    hist: Vec<f64>,
    out: Vec<f64>,
    /// The spectrum of the last [`Folder::flattened`] window.
    spec: Vec<Complex<f64>>,
    /// The cross-spectrum, the inverse transform's input (and scratch).
    prod: Vec<Complex<f64>>,
    scratch_fwd: Vec<Complex<f64>>,
    scratch_inv: Vec<Complex<f64>>,
}

/// Which side of a correlation the flattened window is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Order {
    /// `c[tau] = sum_n window[n] * other[n + tau]`.
    WindowFirst,
    /// `c[tau] = sum_n other[n] * window[n + tau]`.
    WindowSecond,
}

impl Folder {
    pub(crate) fn new(n: usize, bin_ps: i64) -> Folder {
        let mut planner = RealFftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let scratch_fwd = forward.make_scratch_vec();
        let scratch_inv = inverse.make_scratch_vec();
        let spec = forward.make_output_vec();
        let prod = forward.make_output_vec();
        Folder {
            n,
            bin_ps,
            forward,
            inverse,
            hist: vec![0.0; n],
            out: vec![0.0; n],
            spec,
            prod,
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
        let mut spec = self.forward.make_output_vec();
        // The planner's own lengths always match, so this cannot fail.
        let _ = self
            .forward
            .process_with_scratch(&mut self.hist, &mut spec, &mut self.scratch_fwd);
        spec
    }

    /// Like [`Folder::spectrum`], for times that fill the window `[0, window_ps)`, with the
    /// window's mean count per bin subtracted inside it; the spectrum stays inside, for
    /// [`Folder::correlate`].
    ///
    /// Without this, the correlation of a dense window with a dense other side carries that
    /// side's sliding-window count fluctuations (`mean / sqrt(count in window)`, slow in the
    /// lag), which on a 5e6 /s local detector are larger than the Poisson noise of the bins
    /// and halve the peak's significance. A zero-mean window correlates to zero with any
    /// constant rate, so only the bin-scale noise is left.
    pub(crate) fn flattened(&mut self, times: impl Iterator<Item = i64>, window_ps: i64) {
        let count = self.fill(times);
        let bins = ((window_ps / self.bin_ps).max(1) as usize).min(self.n);
        let mean = count as f64 / bins as f64;
        self.hist[..bins].iter_mut().for_each(|h| *h -= mean);
        let _ = self.forward.process_with_scratch(
            &mut self.hist,
            &mut self.spec,
            &mut self.scratch_fwd,
        );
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

    /// Circular cross-correlation of the last [`Folder::flattened`] window with the spectrum
    /// `other`, in the given order, times `n` (the inverse transform is not normalised: the
    /// significances of [`peak_stats`] do not depend on the scale).
    pub(crate) fn correlate(&mut self, other: &[Complex<f64>], order: Order) -> &[f64] {
        let pairs = self.prod.iter_mut().zip(self.spec.iter().zip(other));
        match order {
            Order::WindowFirst => pairs.for_each(|(p, (w, o))| *p = w.conj() * o),
            Order::WindowSecond => pairs.for_each(|(p, (w, o))| *p = o.conj() * w),
        }
        if let Some(p) = self.prod.first_mut() {
            p.im = 0.0;
        }
        if let Some(p) = self.prod.last_mut() {
            p.im = 0.0;
        }
        let _ =
            self.inverse
                .process_with_scratch(&mut self.prod, &mut self.out, &mut self.scratch_inv);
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

/// Calls `f(lag, c[lag] + c[lag + 1])` for every lag in `-m..m`, indices modulo `c.len()`
/// (`m < c.len()`), in order, without a division per lag.
#[inline]
fn for_each_two_bin(c: &[f64], m: usize, mut f: impl FnMut(i64, f64)) {
    let n = c.len();
    let left = &c[n - m..];
    for (i, w) in left.windows(2).enumerate() {
        f(i as i64 - m as i64, w[0] + w[1]);
    }
    if m > 0 {
        f(-1, left[m - 1] + c[0]);
    }
    for (i, w) in c[..=m].windows(2).enumerate() {
        f(i as i64, w[0] + w[1]);
    }
}

/// Finds the best two-bin sum among lags within `+-max_lag_bins` (the searched offset range),
/// with mean and std over those lags excluding `+-exclude_bins` around it. Two-bin sums keep a
/// peak whole when it straddles a bin edge.
pub(crate) fn peak_stats(c: &[f64], max_lag_bins: i64, exclude_bins: i64) -> Option<PeakStats> {
    let n = c.len() as i64;
    // The lags must not overlap modulo n.
    let m = max_lag_bins.clamp(0, (n - 1) / 2) as usize;
    let at = |lag: i64| {
        let i = lag.rem_euclid(n) as usize;
        let j = (lag + 1).rem_euclid(n) as usize;
        c[i] + c[j]
    };
    let (mut best, mut best_lag) = (f64::NEG_INFINITY, 0);
    let (mut sum, mut sum2, mut count) = (0.0, 0.0, 0.0);
    for_each_two_bin(c, m, |lag, v| {
        sum += v;
        sum2 += v * v;
        count += 1.0;
        if v > best {
            best = v;
            best_lag = lag;
        }
    });
    // Take the excluded zone out of the sums, and find the best outside it.
    let m = m as i64;
    for lag in (best_lag - exclude_bins).max(-m)..=(best_lag + exclude_bins).min(m - 1) {
        let v = at(lag);
        sum -= v;
        sum2 -= v * v;
        count -= 1.0;
    }
    let mut runner = f64::NEG_INFINITY;
    for_each_two_bin(c, m as usize, |lag, v| {
        if v > runner && (lag - best_lag).abs() > exclude_bins {
            runner = v;
        }
    });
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
        f.flattened(second.iter().copied(), 10240);
        let c = f.correlate(&a, Order::WindowSecond).to_vec();
        let p = peak_stats(&c, 500, 2).unwrap();
        assert!((32..=33).contains(&p.lag_bins), "lag {}", p.lag_bins);
        assert!(p.significance > 10.0);
    }

    /// The walk over the lags matches the plain definition, whatever the lag range (wrapping
    /// or not) and wherever the best lag sits, the edges included.
    #[test]
    fn peak_stats_matches_the_definition() {
        fn plain(c: &[f64], max_lag: i64, exclude: i64) -> Option<PeakStats> {
            let n = c.len() as i64;
            let at = |lag: i64| c[lag.rem_euclid(n) as usize] + c[(lag + 1).rem_euclid(n) as usize];
            let (mut best, mut best_lag) = (f64::NEG_INFINITY, 0);
            for lag in -max_lag..max_lag {
                if at(lag) > best {
                    best = at(lag);
                    best_lag = lag;
                }
            }
            let rest: Vec<f64> = (-max_lag..max_lag)
                .filter(|l| (l - best_lag).abs() > exclude)
                .map(at)
                .collect();
            let count = rest.len() as f64;
            let mean = rest.iter().sum::<f64>() / count;
            let std = (rest.iter().map(|v| v * v).sum::<f64>() / count - mean * mean).sqrt();
            let runner = rest.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            Some(PeakStats {
                lag_bins: best_lag,
                significance: (best - mean) / std,
                runner_up: (runner - mean) / std,
            })
        }
        let mut x = 99u64;
        let mut c: Vec<f64> = (0..256)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (x >> 40) as f64 / (1u64 << 24) as f64
            })
            .collect();
        for (peak, max_lag) in [
            (0usize, 100i64),
            (255, 100),
            (156, 100),
            (99, 100),
            (40, 127),
        ] {
            let mut c = c.clone();
            c[peak] += 10.0;
            let (a, b) = (peak_stats(&c, max_lag, 3), plain(&c, max_lag, 3));
            let (a, b) = (a.unwrap(), b.unwrap());
            assert_eq!(a.lag_bins, b.lag_bins, "peak {peak}");
            assert!((a.significance - b.significance).abs() < 1e-9);
            assert!((a.runner_up - b.runner_up).abs() < 1e-9);
        }
        c.iter_mut().for_each(|v| *v = 1.0);
        assert!(
            peak_stats(&c, 100, 3).is_none(),
            "a flat correlation has no std"
        );
    }
}
