//! The last stage of an acquisition: the peaks of the span fitted at once, against their
//! accidentals, with the covariance of every fitted parameter (issue 16).
//!
//! Each direction's refinement ([`crate::acquire`]) leaves a peak curve, its RMS width and its
//! band. This stage collects each direction's pairs about its curve once more over the whole
//! span and fits
//!
//! `y_k(x) = a_k + b_k x (+ C x^2)`, `x = (s - centre) / half_span`,
//!
//! where `y_k` is the residual about direction k's straight line: one offset and one drift per
//! direction, and one curvature `C` for all of them. The curvature of a peak is the range
//! acceleration's `a / (2 c)` (model.md section 1: `T_AB = dt_AB + delta` and `T_BA = dt_BA -
//! delta` bend alike, up to the clocks' frequency drift and the non-reciprocity's curvature,
//! both far below 1e-15 /s here), so a common one is the model. It also makes the model the
//! same in both directions: fitted one by one, a curvature just below significance in the weak
//! direction and above it in the strong one left `-C <x^2>` of the parabola's mean in one
//! peak and not in the other, and so in delta.
//!
//! **Accidentals.** Inside the band `|r| <= h` (`h` = 4 peak widths) lie coincidences and
//! accidentals; the side bands `h < |r| <= H` (`H` = 12 widths) hold accidentals only, and
//! are counted on each side separately. They are not flat: with a non-paralysable dead time
//! `tau` on the local detector, a coincidence whose local photon was lost to dead time has,
//! instead, the detection that made the detector dead, at `e = +x` with `x` uniform on
//! `(0, tau)`; while a detected partner keeps every other local tag `tau` away. So the
//! accidentals have an excess density on the `e > 0` side only, a step at the peak (issue 16:
//! the "dead-time walk" of about +10 ps per peak on the default workload, `P(dead) / P(live)
//! h^2 / (2 tau) = 0.25 * (2 ns)^2 / 100 ns`). A flat-background centroid takes it in. Here the
//! side bands measure the densities `rho_lo`, `rho_hi` (per ps of residual) and the fit
//! subtracts their expected share: for a step smeared by the peak's own width `w` (the partner
//! and the dead-making tag are both jittered), the accidentals inside the band add
//! `(rho_hi - rho_lo) (h^2 - w^2) / 2` to the sum of residuals (`int_-h^h e Phi(e / w) de`, to
//! order `exp(-h^2 / 2 w^2)`), spread over the span like the coincidences.
//!
//! **Covariance.** The estimator solves `S(beta) = sum_in x r - sum_k corr_k m_k = 0` (`m_k`
//! the mean regressor of direction k's points). Its Jacobian is the normal matrix less the
//! accidentals' share, `J = sum_k w_k (n_s,k / n_k) X_k'X_k` (`n_s = n - n_acc`: the band edges
//! move with the fit and carry the accidentals' density across, so only the coincidences pull
//! it back), and the score's covariance is `A = sum_k w_k X_k'X_k` (weights `w_k = 1 / v_k`,
//! `v_k` the mean square residual in the band, accidentals included) plus the side bands'
//! counting noise in the correction, `N = sum_k w_k^2 ((h^2 - w^2) / 2)^2 (n_lo + n_hi) /
//! (H - h)^2 m_k m_k'`. The parameters' covariance is the sandwich `J^-1 (A + N) J^-1`
//! (Huber 1967; e.g. Boos and Stefanski, "Essential Statistical Inference", ch. 7). An
//! unweighted band fit whose scale is `rms^2 / n` misses the `(n / n_s)^2` and `N` factors, and
//! one-by-one fits miss the covariance of the peaks through the curvature.

use crate::acquire::{collect, LinkTags, PeakFit};
use crate::coinc::{Curve, Direction, PeakLine, CURVATURE_SIGNIFICANCE};

/// Band and side-band half-widths in peak widths (as in the refinement).
const BAND_WIDTHS: f64 = 4.0;
const SIDE_WIDTHS: f64 = 12.0;
/// Most passes of the fit (each recentres the bands on the last one).
const PASSES: usize = 12;
/// Extra collection beyond the side bands, in peak widths, for the fit to move in.
const GUARD_WIDTHS: f64 = 2.0;

/// One peak's points and bands.
struct Side {
    /// `(x, y)`: normalised time and residual about the direction's straight line, ps.
    points: Vec<(f64, f64)>,
    /// Band and side-band half-widths, ps.
    h: f64,
    big_h: f64,
    /// The peak's RMS width, ps.
    width: f64,
}

/// What the fit gives per peak, besides its [`PeakFit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct JointPeak {
    /// The refitted peak, referred to the span centre.
    pub fit: PeakFit,
    /// Covariance of its offset (ps) and drift at the centre, ps.
    pub offset_drift_cov_ps: f64,
}

/// The result of [`joint_fit`].
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct JointFit {
    /// The peaks, in the order given.
    pub peaks: Vec<JointPeak>,
    /// Covariance of the first two peaks' offsets at the centre, ps^2 (0 for one peak).
    pub offsets_cov_ps2: f64,
}

/// Accumulated sums of one pass.
struct Pass {
    j: Vec<Vec<f64>>,
    a: Vec<Vec<f64>>,
    noise: Vec<Vec<f64>>,
    score: Vec<f64>,
    counts: Vec<(usize, f64)>,
}

/// The fit's regressors of a point of peak `k` (of `peaks`), with or without the common
/// curvature.
fn regressors(k: usize, peaks: usize, x: f64, curved: bool, out: &mut [f64]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    out[2 * k] = 1.0;
    out[2 * k + 1] = x;
    if curved {
        out[2 * peaks] = x * x;
    }
}

/// Solves the symmetric positive-definite `m z = v` by Cholesky; `None` when not positive.
/// (Index loops, as the algorithm is written in Golub and Van Loan, Matrix Computations,
/// section 4.2.)
#[allow(clippy::needless_range_loop)]
fn solve(m: &[Vec<f64>], v: &[f64]) -> Option<Vec<f64>> {
    let n = v.len();
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = m[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut z = v.to_vec();
    for i in 0..n {
        for k in 0..i {
            z[i] -= l[i][k] * z[k];
        }
        z[i] /= l[i][i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            z[i] -= l[k][i] * z[k];
        }
        z[i] /= l[i][i];
    }
    Some(z)
}

/// The inverse of a symmetric positive-definite matrix.
fn inverse(m: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = m.len();
    let mut cols = Vec::with_capacity(n);
    for i in 0..n {
        let mut e = vec![0.0; n];
        e[i] = 1.0;
        cols.push(solve(m, &e)?);
    }
    // Column i of the inverse is cols[i]; it is symmetric.
    Some(
        (0..n)
            .map(|r| (0..n).map(|c| cols[c][r]).collect())
            .collect(),
    )
}

fn mat_mul(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = a.len();
    (0..n)
        .map(|i| {
            (0..n)
                .map(|j| (0..n).map(|k| a[i][k] * b[k][j]).sum())
                .collect()
        })
        .collect()
}

/// One pass at `beta`: the sums of the module documentation.
fn accumulate(sides: &[Side], beta: &[f64], curved: bool) -> Option<Pass> {
    let np = beta.len();
    let peaks = sides.len();
    let zero = || vec![vec![0.0; np]; np];
    let (mut j, mut a, mut noise) = (zero(), zero(), zero());
    let mut score = vec![0.0; np];
    let mut counts = Vec::with_capacity(peaks);
    let mut x = vec![0.0; np];
    for (k, side) in sides.iter().enumerate() {
        let mut xx = zero();
        let mut xr = vec![0.0; np];
        let (mut n_in, mut sum2, mut n_lo, mut n_hi) = (0usize, 0.0, 0usize, 0usize);
        for &(t, y) in &side.points {
            regressors(k, peaks, t, curved, &mut x);
            let model: f64 = x.iter().zip(beta).map(|(xi, bi)| xi * bi).sum();
            let r = y - model;
            if r.abs() <= side.h {
                n_in += 1;
                sum2 += r * r;
                for p in 0..np {
                    xr[p] += x[p] * r;
                    for q in 0..np {
                        xx[p][q] += x[p] * x[q];
                    }
                }
            } else if r.abs() <= side.big_h {
                if r < 0.0 {
                    n_lo += 1;
                } else {
                    n_hi += 1;
                }
            }
        }
        if n_in < 3 {
            return None;
        }
        let n = n_in as f64;
        let v = sum2 / n;
        let w = 1.0 / v.max(1e-6);
        let side_w = side.big_h - side.h;
        let (rho_lo, rho_hi) = (n_lo as f64 / side_w, n_hi as f64 / side_w);
        let n_acc = (rho_lo + rho_hi) * side.h;
        let n_s = (n - n_acc).max(0.25 * n);
        // The smeared step's share of the residual sum (module documentation).
        let lever = 0.5 * (side.h * side.h - side.width * side.width).max(0.0);
        let corr = (rho_hi - rho_lo) * lever;
        let var_corr = lever * lever * (n_lo + n_hi) as f64 / (side_w * side_w);
        let m: Vec<f64> = (0..np).map(|p| xx[2 * k][p] / n).collect();
        for p in 0..np {
            score[p] += w * (xr[p] - corr * m[p]);
            for q in 0..np {
                j[p][q] += w * (n_s / n) * xx[p][q];
                a[p][q] += w * xx[p][q];
                noise[p][q] += w * w * var_corr * m[p] * m[q];
            }
        }
        counts.push((n_in, n_acc));
    }
    Some(Pass {
        j,
        a,
        noise,
        score,
        counts,
    })
}

/// The converged fit: parameters, their covariance, and per-peak (coincidences, accidentals).
type Solved = (Vec<f64>, Vec<Vec<f64>>, Vec<(usize, f64)>);

fn fit(sides: &[Side], curved: bool, c0: f64) -> Option<Solved> {
    let np = 2 * sides.len() + usize::from(curved);
    let mut beta = vec![0.0; np];
    if curved {
        beta[np - 1] = c0;
    }
    for pass in 0..PASSES {
        let acc = accumulate(sides, &beta, curved)?;
        let step = solve(&acc.j, &acc.score)?;
        let small = step.iter().all(|d| d.abs() < 1e-3);
        if small || pass + 1 == PASSES {
            let jinv = inverse(&acc.j)?;
            let mut mid = acc.a;
            for (row, nrow) in mid.iter_mut().zip(&acc.noise) {
                for (v, nv) in row.iter_mut().zip(nrow) {
                    *v += nv;
                }
            }
            let cov = mat_mul(&mat_mul(&jinv, &mid), &jinv);
            beta.iter_mut().zip(&step).for_each(|(b, d)| *b += d);
            return Some((beta, cov, acc.counts));
        }
        beta.iter_mut().zip(&step).for_each(|(b, d)| *b += d);
    }
    None
}

/// Fits `peaks` (1 or 2 directions, each refined over `span`) at once (module documentation).
/// The common curvature is kept when it stands `CURVATURE_SIGNIFICANCE` standard errors from
/// zero or a peak's own refinement kept one; otherwise both are straight lines and the
/// rejected curvature bounds the drift rate. `None` when a band holds fewer than 3 points or
/// the normal matrix is singular; the refinement's peaks then stand.
pub(crate) fn joint_fit(
    tags: &LinkTags<'_>,
    span: (i64, i64),
    peaks: &[(Direction, PeakFit)],
    min_band_ps: f64,
) -> Option<JointFit> {
    let centre = span.0 + (span.1 - span.0) / 2;
    let half = ((span.1 - span.0) as f64 / 2.0).max(1.0);
    let mut sides = Vec::with_capacity(peaks.len());
    for (dir, fit) in peaks {
        let line = fit.line.rebased(centre);
        let curv = fit.drift_rate_per_s * 1e-12 / 2.0;
        let curve = Curve { line, curv };
        let width = fit.rms_ps;
        let h = (BAND_WIDTHS * width).max(min_band_ps);
        let big_h = (SIDE_WIDTHS * width).max(3.0 * min_band_ps);
        let collect_half = big_h + GUARD_WIDTHS * width;
        let points = collect(tags, *dir, &curve, collect_half, span)
            .into_iter()
            .map(|(s, e)| {
                let u = (s - centre) as f64;
                (u / half, e + curv * u * u)
            })
            .collect();
        sides.push(Side {
            points,
            h,
            big_h,
            width,
        });
    }
    // Start the curvature from the peak with the most coincidences that has one.
    let c0 = peaks
        .iter()
        .filter(|(_, f)| f.drift_rate_per_s != 0.0)
        .max_by_key(|(_, f)| f.coincidences)
        .map_or(0.0, |(_, f)| f.drift_rate_per_s * 1e-12 / 2.0 * half * half);
    let any_curved = peaks.iter().any(|(_, f)| f.drift_rate_per_s != 0.0);
    let (beta_c, cov_c, counts_c) = fit(&sides, true, c0)?;
    let nc = beta_c.len() - 1;
    let c_sigma = cov_c[nc][nc].max(0.0).sqrt();
    let keep = any_curved || beta_c[nc].abs() >= CURVATURE_SIGNIFICANCE * c_sigma;
    let (beta, cov, counts, curv_bound) = if keep {
        (beta_c, cov_c, counts_c, CURVATURE_SIGNIFICANCE * c_sigma)
    } else {
        let bound = beta_c[nc].abs() + CURVATURE_SIGNIFICANCE * c_sigma;
        let (b, c, n) = fit(&sides, false, 0.0)?;
        (b, c, n, bound)
    };
    let curv_scaled = if keep { beta[2 * peaks.len()] } else { 0.0 };
    // Back from x = u / half to ps of B time.
    let to_rate = |c: f64| 2.0 * c / (half * half) * 1e12;
    let out = peaks
        .iter()
        .enumerate()
        .map(|(k, (_, fit))| {
            let line = fit.line.rebased(centre);
            let (n_in, n_acc) = counts[k];
            let (ia, ib) = (2 * k, 2 * k + 1);
            JointPeak {
                fit: PeakFit {
                    line: PeakLine {
                        ref_time_ps: centre,
                        offset_ps: line.offset_ps + beta[ia],
                        drift: line.drift + beta[ib] / half,
                    },
                    drift_rate_per_s: to_rate(curv_scaled),
                    drift_rate_bound_per_s: to_rate(curv_bound),
                    sigma_ps: cov[ia][ia].max(0.0).sqrt(),
                    drift_sigma: cov[ib][ib].max(0.0).sqrt() / half,
                    coincidences: n_in as u64,
                    accidentals: n_acc,
                    band_ps: sides[k].h,
                    significance: (n_in as f64 - n_acc) / n_acc.max(1.0).sqrt(),
                    ..*fit
                },
                offset_drift_cov_ps: cov[ia][ib] / half,
            }
        })
        .collect();
    Some(JointFit {
        peaks: out,
        offsets_cov_ps2: if peaks.len() > 1 { cov[0][2] } else { 0.0 },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_and_inverts() {
        let m = vec![
            vec![4.0, 1.0, 0.5],
            vec![1.0, 3.0, 0.2],
            vec![0.5, 0.2, 2.0],
        ];
        let v = [1.0, 2.0, 3.0];
        let z = solve(&m, &v).unwrap();
        for i in 0..3 {
            let back: f64 = (0..3).map(|j| m[i][j] * z[j]).sum();
            assert!((back - v[i]).abs() < 1e-12);
        }
        let inv = inverse(&m).unwrap();
        let id = mat_mul(&m, &inv);
        for (i, row) in id.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                assert!((x - f64::from(u8::from(i == j))).abs() < 1e-12);
            }
        }
        assert!(solve(&[vec![1.0, 2.0], vec![2.0, 1.0]], &[1.0, 1.0]).is_none());
    }
}
