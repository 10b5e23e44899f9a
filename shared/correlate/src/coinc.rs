//! Direct coincidence counting around a predicted peak: the kernel that acquisition refines
//! with and that tracking runs on every interval.

/// One of the two cross-correlations of a link (model.md section 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Direction {
    /// `c_AB`: A local tag i, B remote tag j, `T = t_B(j) - t_A(i)`, peak at `T_AB`.
    AB,
    /// `c_BA`: B local tag i, A remote tag j, `T = t_A(j) - t_B(i)`, peak at `T_BA`.
    BA,
}

/// A peak's position as a straight line in B's tag time (model.md section 1: both peaks are
/// referred to B's tag times; to first order they move at `v_rad/c +- y`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakLine {
    /// The reference time on B's clock, in ps.
    pub ref_time_ps: i64,
    /// The peak position (`T_AB` or `T_BA`) at `ref_time_ps`, in ps.
    pub offset_ps: f64,
    /// The peak's drift `dT/ds` (dimensionless, ps per ps).
    pub drift: f64,
}

impl PeakLine {
    /// The peak position at B time `s_ps`, in ps.
    pub fn at(&self, s_ps: i64) -> f64 {
        self.offset_ps + self.drift * (s_ps - self.ref_time_ps) as f64
    }

    /// The same line, referred to another B time.
    pub fn rebased(&self, ref_time_ps: i64) -> PeakLine {
        PeakLine {
            ref_time_ps,
            offset_ps: self.at(ref_time_ps),
            drift: self.drift,
        }
    }
}

/// A peak's position as a parabola in B's tag time: a [`PeakLine`] plus a curvature, for
/// links whose range accelerates (a LEO pass reaches about 100 m/s^2, so the peaks bend by
/// `a u^2 / (2 c)`, 17 ns after 1 s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Curve {
    /// Offset and drift at `line.ref_time_ps`.
    pub line: PeakLine,
    /// Half the drift's rate of change, in 1/ps: `T(s) = offset + drift u + curv u^2`,
    /// `u = s - ref` in ps.
    pub curv: f64,
}

impl Curve {
    /// A straight line.
    pub fn straight(line: PeakLine) -> Curve {
        Curve { line, curv: 0.0 }
    }

    /// The peak position at B time `s_ps`, in ps.
    #[inline]
    pub fn at(&self, s_ps: i64) -> f64 {
        let u = (s_ps - self.line.ref_time_ps) as f64;
        self.line.offset_ps + u * (self.line.drift + self.curv * u)
    }

    /// The drift `dT/ds` at `s_ps`.
    pub fn drift_at(&self, s_ps: i64) -> f64 {
        self.line.drift + 2.0 * self.curv * (s_ps - self.line.ref_time_ps) as f64
    }

    /// The same curve, referred to another B time.
    pub fn rebased(&self, ref_time_ps: i64) -> Curve {
        Curve {
            line: PeakLine {
                ref_time_ps,
                offset_ps: self.at(ref_time_ps),
                drift: self.drift_at(ref_time_ps),
            },
            curv: self.curv,
        }
    }
}

/// `floor(x)` as an integer, without a libm call (baseline x86-64 has no rounding
/// instruction, and this runs twice per remote tag). `x` must be within the i64 range.
#[inline(always)]
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    i - i64::from(x < i as f64)
}

/// `ceil(x)` as an integer, like [`floor_i64`].
#[inline(always)]
fn ceil_i64(x: f64) -> i64 {
    let i = x as i64;
    i + i64::from(x > i as f64)
}

/// How far ahead [`advance`] skips in one step, and the size of its branch-free search.
const STRIDE: usize = 16;

/// First index at or after `start` whose tag is `>= target`.
///
/// The tracking hot loop calls this once per remote tag to move through the dense local
/// stream: strides of 16 while the whole stride is below the target (rare: the local side
/// has 3 to 20 tags per remote one), then a branch-free bisection of the last stride, so that
/// the data-dependent exit costs no mispredicted branch.
#[inline(always)]
pub(crate) fn advance(tags: &[u64], start: usize, target: u64) -> usize {
    let mut k = start;
    while k + STRIDE < tags.len() && tags[k + STRIDE] < target {
        k += STRIDE;
    }
    if k + STRIDE < tags.len() {
        // The answer is in [k, k + STRIDE]; every tag before `base` is below the target.
        let mut base = k;
        let mut step = STRIDE / 2;
        while step > 0 {
            base += step * usize::from(tags[base + step - 1] < target);
            step /= 2;
        }
        base + usize::from(tags[base] < target)
    } else {
        k + tags[k..].partition_point(|&t| t < target)
    }
}

/// Calls `f(s_ps, e_ps)` for every tag pair of `dir` whose residual
/// `e = T - curve.at(s)` satisfies `|e| <= half_ps`, where `T = t_remote - t_local` is the
/// pair's time difference and `s` its B tag time.
///
/// The loop always runs over the *remote* channel (sparse after channel loss) and moves
/// forward through the local one ([`advance`]):
/// - AB: `remote` = B remote (s = its tag), `local` = A local;
/// - BA: `remote` = A remote, `local` = B local (s = the local tag).
///
/// Pairs are visited in increasing order of the remote tag. Only remote tags in
/// `remote_range_ps` are used. All times stay integers until they are differences, so runs of
/// any length keep sub-ps precision.
pub(crate) fn scan<F: FnMut(i64, f64)>(
    dir: Direction,
    (remote, local): (&[u64], &[u64]),
    curve: &Curve,
    half_ps: f64,
    (remote_lo_ps, remote_hi_ps): (i64, i64),
    mut f: F,
) {
    let lo_r = remote_lo_ps.max(0) as u64;
    let hi_r = remote_hi_ps.max(0) as u64;
    let first = remote.partition_point(|&t| t < lo_r);
    let last = first + remote[first..].partition_point(|&t| t < hi_r);
    let remote = &remote[first..last];
    let ref_ps = curve.line.ref_time_ps;
    let (off, drift, curv) = (curve.line.offset_ps, curve.line.drift, curve.curv);
    let mut k = 0usize;
    match dir {
        Direction::AB => {
            for &r in remote {
                // The local partner of r sits at r - T(r); the window is [r - T - h, r - T + h].
                let u = (r as i64 - ref_ps) as f64;
                let t = off + u * (drift + curv * u);
                let lo_t = r as i64 - floor_i64(t + half_ps);
                let hi_t = r as i64 - ceil_i64(t - half_ps);
                k = advance(local, k, lo_t.max(0) as u64);
                let mut j = k;
                while j < local.len() && (local[j] as i64) <= hi_t {
                    f(r as i64, (r as i64 - local[j] as i64) as f64 - t);
                    j += 1;
                }
            }
        }
        Direction::BA => {
            let inv = 1.0 / (1.0 + drift);
            for &r in remote {
                // The local partner solves l + T(l) = r: linear in u = l - ref, then one
                // Newton step for the curvature.
                let v = (r as i64 - ref_ps) as f64 - off;
                let u0 = v * inv;
                let slope = 1.0 + drift + 2.0 * curv * u0;
                let u = u0 - curv * u0 * u0 / slope;
                let h = half_ps / slope.abs();
                let lo_t = ref_ps + ceil_i64(u - h);
                let hi_t = ref_ps + floor_i64(u + h);
                k = advance(local, k, lo_t.max(0) as u64);
                let mut j = k;
                while j < local.len() && (local[j] as i64) <= hi_t {
                    let l = local[j] as i64;
                    let ul = (l - ref_ps) as f64;
                    f(l, (r as i64 - l) as f64 - (off + ul * (drift + curv * ul)));
                    j += 1;
                }
            }
        }
    }
}

/// A least-squares polynomial (degree 1 or 2) of residuals against B time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LineFit {
    /// Points used.
    pub n: usize,
    /// Mean B time of the points, in ps.
    pub mean_s_ps: f64,
    /// Fitted residual at `mean_s_ps`, in ps.
    pub intercept_ps: f64,
    /// Fitted slope of the residual at `mean_s_ps`.
    pub slope: f64,
    /// Fitted curvature (`e = c0 + c1 u + curv u^2`, u from `mean_s_ps`), in 1/ps; 0 for a
    /// straight line.
    pub curv: f64,
    /// RMS of the points about the fit, in ps.
    pub rms_ps: f64,
    /// For a straight line, a bound on the curvature it left out (the rejected parabola's
    /// `|curv|` plus `CURVATURE_SIGNIFICANCE` standard errors), in 1/ps; else 0.
    pub curv_bound: f64,
    /// Covariance of `(c0, c1 * scale, curv * scale^2)`, scaled by `rms^2`.
    cov: [[f64; 3]; 3],
    /// Time scale of the normalised abscissa, in ps.
    scale_ps: f64,
}

impl LineFit {
    fn basis(&self, s_ps: f64) -> [f64; 3] {
        let x = (s_ps - self.mean_s_ps) / self.scale_ps;
        [1.0, x, x * x]
    }

    fn quad_form(&self, v: [f64; 3]) -> f64 {
        let mut q = 0.0;
        for (i, vi) in v.iter().enumerate() {
            for (j, vj) in v.iter().enumerate() {
                q += vi * self.cov[i][j] * vj;
            }
        }
        q.max(0.0)
    }

    /// Standard error of the fitted residual at B time `s_ps`, in ps.
    pub fn value_sigma(&self, s_ps: f64) -> f64 {
        self.quad_form(self.basis(s_ps)).sqrt()
    }

    /// Standard error of the fitted slope at B time `s_ps`.
    pub fn slope_sigma(&self, s_ps: f64) -> f64 {
        let [_, x, _] = self.basis(s_ps);
        (self.quad_form([0.0, 1.0, 2.0 * x])).sqrt() / self.scale_ps
    }

    /// The fit's residual at B time `s_ps`, in ps.
    pub fn value(&self, s_ps: f64) -> f64 {
        let u = s_ps - self.mean_s_ps;
        self.intercept_ps + u * (self.slope + self.curv * u)
    }
}

/// A curvature is kept only when it stands this many standard errors from zero; otherwise a
/// straight line is fitted, whose position error is smaller (by 1.5 at the centre of a
/// uniform span).
pub(crate) const CURVATURE_SIGNIFICANCE: f64 = 4.0;

/// Inverts a symmetric positive-definite matrix of size `d` (2 or 3) in the top-left of `m`.
fn invert(m: &[[f64; 3]; 3], d: usize) -> Option<[[f64; 3]; 3]> {
    let mut out = [[0.0; 3]; 3];
    if d == 2 {
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if det.abs() < 1e-300 || !det.is_finite() {
            return None;
        }
        out[0][0] = m[1][1] / det;
        out[1][1] = m[0][0] / det;
        out[0][1] = -m[0][1] / det;
        out[1][0] = out[0][1];
        return Some(out);
    }
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / det;
        }
    }
    Some(out)
}

/// Coefficients, unscaled covariance, weighted mean square residual and point count.
type LsqSolution = ([f64; 3], [[f64; 3]; 3], f64, usize);

/// Weighted least squares of `(s, e, w)` points on `[1, x, x^2][..d]`, `x = (s - mean)/scale`.
/// Returns the coefficients, the unscaled covariance, the weighted mean square residual and
/// the weight sum.
fn poly_lsq(
    points: impl Iterator<Item = (f64, f64, f64)> + Clone,
    mean: f64,
    scale: f64,
    d: usize,
) -> Option<LsqSolution> {
    let mut m = [[0.0; 3]; 3];
    let mut rhs = [0.0; 3];
    let mut n = 0usize;
    for (s, e, w) in points.clone() {
        let x = (s - mean) / scale;
        let v = [1.0, x, x * x];
        for i in 0..d {
            rhs[i] += w * v[i] * e;
            for j in 0..d {
                m[i][j] += w * v[i] * v[j];
            }
        }
        n += 1;
    }
    if n <= d {
        return None;
    }
    let inv = invert(&m, d)?;
    let mut b = [0.0; 3];
    for i in 0..d {
        for j in 0..d {
            b[i] += inv[i][j] * rhs[j];
        }
    }
    let mut sr2 = 0.0;
    for (s, e, w) in points {
        let x = (s - mean) / scale;
        let r = e - (b[0] + x * (b[1] + x * b[2]));
        sr2 += w * r * r;
    }
    Some((b, inv, sr2 / (n - d) as f64, n))
}

/// Least-squares line (or parabola, when `curvature` allows and it is significant) through
/// `(s, e)` points with `|e - fit| <= band`, trimmed iteratively: the band shrinks to
/// `band_sigmas` times the RMS, but never below `min_band_ps`. Returns `None` when fewer than
/// 3 points remain.
pub(crate) fn trimmed_fit(
    points: &[(i64, f64)],
    start_band_ps: f64,
    band_sigmas: f64,
    min_band_ps: f64,
    iterations: usize,
    curvature: bool,
) -> Option<LineFit> {
    let s0 = points.first()?.0;
    let mut band = start_band_ps;
    let mut fit: Option<LineFit> = None;
    for _ in 0..iterations {
        let keep = |&&(s, e): &&(i64, f64)| {
            let u = (s - s0) as f64;
            let centre = fit.map_or(0.0, |f| f.value(u));
            (e - centre).abs() <= band
        };
        let (mut n, mut su, mut smin, mut smax) = (0usize, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        for &(s, _) in points.iter().filter(keep) {
            let u = (s - s0) as f64;
            n += 1;
            su += u;
            smin = smin.min(u);
            smax = smax.max(u);
        }
        if n < 3 {
            return fit.map(|f| LineFit {
                mean_s_ps: f.mean_s_ps + s0 as f64,
                ..f
            });
        }
        let mean = su / n as f64;
        let scale = ((smax - smin) / 2.0).max(1.0);
        let kept = points
            .iter()
            .filter(keep)
            .map(|&(s, e)| ((s - s0) as f64, e, 1.0));
        let solve = |d: usize| poly_lsq(kept.clone(), mean, scale, d);
        let mut sol = if curvature { solve(3) } else { None };
        let mut curv_bound = 0.0;
        if let Some((b, inv, ms, _)) = sol {
            // Keep the curvature only when it is significant.
            let sigma = (inv[2][2] * ms).sqrt();
            if b[2].abs() < CURVATURE_SIGNIFICANCE * sigma {
                sol = None;
                curv_bound = (b[2].abs() + CURVATURE_SIGNIFICANCE * sigma) / (scale * scale);
            }
        }
        let Some((b, inv, ms, n)) = sol.or_else(|| solve(2)) else {
            return fit.map(|f| LineFit {
                mean_s_ps: f.mean_s_ps + s0 as f64,
                ..f
            });
        };
        let mut cov = inv;
        cov.iter_mut().flatten().for_each(|c| *c *= ms);
        let rms = ms.sqrt();
        fit = Some(LineFit {
            n,
            mean_s_ps: mean,
            intercept_ps: b[0],
            slope: b[1] / scale,
            curv: b[2] / (scale * scale),
            rms_ps: rms,
            curv_bound,
            cov,
            scale_ps: scale,
        });
        band = (band_sigmas * rms).max(min_band_ps);
    }
    fit.map(|f| LineFit {
        mean_s_ps: f.mean_s_ps + s0 as f64,
        ..f
    })
}

/// A weighted polynomial through `(s_ps, value, sigma)` points, degree 2 when `curvature`
/// allows and the curvature is significant, else 1. The tracking loop's predictor.
pub(crate) fn weighted_fit(points: &[(i64, f64, f64)], curvature: bool) -> Option<LineFit> {
    let s0 = points.first()?.0;
    let (mut sw, mut su, mut smin, mut smax) = (0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY);
    for &(s, _, sig) in points {
        let u = (s - s0) as f64;
        let w = 1.0 / (sig * sig).max(1e-12);
        sw += w;
        su += w * u;
        smin = smin.min(u);
        smax = smax.max(u);
    }
    let mean = su / sw;
    let scale = ((smax - smin) / 2.0).max(1.0);
    let pts = points.iter().map(|&(s, v, sig)| {
        let u = (s - s0) as f64;
        (u, v, 1.0 / (sig * sig).max(1e-12))
    });
    let mut sol = if curvature && points.len() >= 4 {
        poly_lsq(pts.clone(), mean, scale, 3)
    } else {
        None
    };
    let mut curv_bound = 0.0;
    if let Some((b, inv, _, _)) = sol {
        // Weights are inverse variances, so the covariance needs no residual scale.
        let sigma = inv[2][2].sqrt();
        if b[2].abs() < CURVATURE_SIGNIFICANCE * sigma {
            sol = None;
            curv_bound = (b[2].abs() + CURVATURE_SIGNIFICANCE * sigma) / (scale * scale);
        }
    }
    let (b, inv, _, n) = sol.or_else(|| poly_lsq(pts, mean, scale, 2))?;
    Some(LineFit {
        n,
        mean_s_ps: mean + s0 as f64,
        intercept_ps: b[0],
        slope: b[1] / scale,
        curv: b[2] / (scale * scale),
        rms_ps: 1.0,
        curv_bound,
        cov: inv,
        scale_ps: scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_floor_and_ceil_match_libm() {
        for x in [
            -2.5,
            -2.0,
            -1e-9,
            0.0,
            1e-9,
            0.5,
            1.0,
            7.999,
            1e15 + 0.5,
            -1e15 - 0.5,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(ceil_i64(x), x.ceil() as i64, "{x}");
        }
    }

    #[test]
    fn advance_finds_lower_bound() {
        // Repeated values and uneven gaps, so that every branch of the search is taken.
        let tags: Vec<u64> = (0..1000u64).map(|i| (i * 10 + i % 7) / 3).collect();
        let mut tags2 = tags.clone();
        tags2.extend([tags[999]; 40]);
        for tags in [&tags, &tags2] {
            for target in 0..tags[tags.len() - 1] + 20 {
                let want = tags.partition_point(|&t| t < target);
                for start in [
                    0usize,
                    want.saturating_sub(1),
                    want.saturating_sub(17),
                    want,
                ] {
                    assert_eq!(advance(tags, start, target), want, "target {target}");
                }
            }
        }
    }

    #[test]
    fn scan_recovers_exact_pairs_both_directions() {
        // Remote tags at s, locals offset by a drifting T (BA) or -T (AB).
        let line = PeakLine {
            ref_time_ps: 1_000_000,
            offset_ps: 5_000.25,
            drift: 1e-5,
        };
        let b: Vec<u64> = (0..100).map(|i| 1_000_000 + i * 100_000).collect();
        let a_for_ab: Vec<u64> = b
            .iter()
            .map(|&s| (s as f64 - line.at(s as i64)).round() as u64)
            .collect();
        let mut n = 0;
        scan(
            Direction::AB,
            (&b, &a_for_ab),
            &Curve::straight(line),
            1.0,
            (0, i64::MAX),
            |_, e| {
                assert!(e.abs() <= 0.5 + 1e-9);
                n += 1;
            },
        );
        assert_eq!(n, 100);
        let a_remote: Vec<u64> = b
            .iter()
            .map(|&s| (s as f64 + line.at(s as i64)).round() as u64)
            .collect();
        let mut seen = Vec::new();
        scan(
            Direction::BA,
            (&a_remote, &b),
            &Curve::straight(line),
            1.0,
            (0, i64::MAX),
            |s, e| {
                assert!(e.abs() <= 0.5 + 1e-6, "e = {e}");
                seen.push(s as u64);
            },
        );
        assert_eq!(seen, b);
    }
}
