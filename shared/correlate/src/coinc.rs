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

/// First index at or after `start` whose tag is `>= target`, by galloping then bisection.
///
/// Galloping keeps the cost per sparse tag logarithmic in the gap, so that the dense side of a
/// link (the local detector) is never walked tag by tag.
#[inline]
fn gallop(tags: &[u64], start: usize, target: i64) -> usize {
    let target = target.max(0) as u64;
    let mut lo = start;
    let mut hi = start;
    let mut step = 1;
    while hi < tags.len() && tags[hi] < target {
        lo = hi + 1;
        hi += step;
        step *= 2;
    }
    let hi = hi.min(tags.len());
    lo + tags[lo..hi].partition_point(|&t| t < target)
}

/// Splits a time in ps into an integer part and a fraction in [0, 1), so that long runs keep
/// sub-ps precision.
#[inline]
fn split(x: f64) -> (i64, f64) {
    let f = x.floor();
    (f as i64, x - f)
}

/// Calls `f(s_ps, e_ps)` for every tag pair of `dir` whose residual
/// `e = T - line.at(s)` satisfies `|e| <= half_ps`, where `s` is the pair's B tag time.
///
/// The loop always runs over the *remote* channel (sparse after channel loss) and gallops in
/// the local one:
/// - AB: `remote` = B remote (s = its tag), `local` = A local;
/// - BA: `remote` = A remote, `local` = B local (s = the local tag).
///
/// Pairs are visited in increasing order of the remote tag. Only remote tags in
/// `remote_range_ps` are used.
pub(crate) fn scan<F: FnMut(i64, f64)>(
    dir: Direction,
    (remote, local): (&[u64], &[u64]),
    line: &PeakLine,
    half_ps: f64,
    (remote_lo_ps, remote_hi_ps): (i64, i64),
    mut f: F,
) {
    let first = remote.partition_point(|&t| (t as i64) < remote_lo_ps);
    let mut lo = 0usize;
    let inv = 1.0 / (1.0 + line.drift);
    for &r in &remote[first..] {
        let r = r as i64;
        if r >= remote_hi_ps {
            break;
        }
        // The predicted local tag, as integer + fraction, and the half-width on the local axis.
        let (ci, frac, half_local, scale) = match dir {
            // a = s - T(s), s = r.
            Direction::AB => {
                let (ti, tf) = split(line.at(r));
                // centre = r - ti - tf = (r - ti - 1) + (1 - tf)
                if tf == 0.0 {
                    (r - ti, 0.0, half_ps, -1.0)
                } else {
                    (r - ti - 1, 1.0 - tf, half_ps, -1.0)
                }
            }
            // a = s + T(s) solved for s: s = ref + (a - ref - T_ref) / (1 + drift).
            Direction::BA => {
                let x = ((r - line.ref_time_ps) as f64 - line.offset_ps) * inv;
                let (xi, xf) = split(x);
                (
                    line.ref_time_ps + xi,
                    xf,
                    half_ps * inv.abs(),
                    -(1.0 + line.drift),
                )
            }
        };
        let lo_t = ci + (frac - half_local).ceil() as i64;
        let hi_t = ci + (frac + half_local).floor() as i64;
        lo = gallop(local, lo, lo_t);
        let mut k = lo;
        while k < local.len() && (local[k] as i64) <= hi_t {
            let l = local[k] as i64;
            let e = scale * ((l - ci) as f64 - frac);
            let s = match dir {
                Direction::AB => r,
                Direction::BA => l,
            };
            f(s, e);
            k += 1;
        }
    }
}

/// A weighted straight-line fit of residuals against B time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LineFit {
    /// Points used.
    pub n: usize,
    /// Mean B time of the points, in ps.
    pub mean_s_ps: f64,
    /// Fitted residual at `mean_s_ps`, in ps.
    pub intercept_ps: f64,
    /// Fitted slope of the residual.
    pub slope: f64,
    /// RMS of the points about the line, in ps.
    pub rms_ps: f64,
    /// Sum of squared B-time deviations, in ps^2.
    pub suu_ps2: f64,
}

/// Least-squares line through `(s, e)` points with `|e - line| <= band`, trimmed iteratively:
/// the band shrinks to `band_sigmas` times the RMS, but never below `min_band_ps`.
/// Returns `None` when fewer than 3 points remain.
pub(crate) fn trimmed_fit(
    points: &[(i64, f64)],
    start_band_ps: f64,
    band_sigmas: f64,
    min_band_ps: f64,
    iterations: usize,
) -> Option<LineFit> {
    let s0 = points.first()?.0;
    let mut c = 0.0;
    let mut d = 0.0;
    let mut mean_u = 0.0;
    let mut band = start_band_ps;
    let mut fit = None;
    for _ in 0..iterations {
        let (mut n, mut su, mut se) = (0usize, 0.0, 0.0);
        let keep = |u: f64, e: f64| (e - c - d * (u - mean_u)).abs() <= band;
        for &(s, e) in points {
            let u = (s - s0) as f64;
            if keep(u, e) {
                n += 1;
                su += u;
                se += e;
            }
        }
        if n < 3 {
            return fit;
        }
        let mu = su / n as f64;
        let me = se / n as f64;
        let (mut suu, mut sue) = (0.0, 0.0);
        for &(s, e) in points {
            let u = (s - s0) as f64;
            if keep(u, e) {
                suu += (u - mu) * (u - mu);
                sue += (u - mu) * (e - me);
            }
        }
        let slope = if suu > 0.0 { sue / suu } else { 0.0 };
        let mut sr2 = 0.0;
        for &(s, e) in points {
            let u = (s - s0) as f64;
            if keep(u, e) {
                let r = e - me - slope * (u - mu);
                sr2 += r * r;
            }
        }
        let rms = (sr2 / (n as f64 - 2.0).max(1.0)).sqrt();
        c = me;
        d = slope;
        mean_u = mu;
        band = (band_sigmas * rms).max(min_band_ps);
        fit = Some(LineFit {
            n,
            mean_s_ps: s0 as f64 + mu,
            intercept_ps: me,
            slope,
            rms_ps: rms,
            suu_ps2: suu,
        });
    }
    fit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gallop_finds_lower_bound() {
        let tags: Vec<u64> = (0..1000).map(|i| i * 10).collect();
        for target in [-5i64, 0, 1, 9, 10, 11, 555, 9990, 9991, 20000] {
            let want = tags.partition_point(|&t| (t as i64) < target);
            for start in [0usize, 3, want.min(999)] {
                if start <= want {
                    assert_eq!(gallop(&tags, start, target), want, "target {target}");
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
            &line,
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
            &line,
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
