//! The clock model a run's estimates support: a weighted least-squares straight line
//! `y = intercept + slope x` through points with standard errors, each weighted by `1 / sigma^2`
//! (W. H. Press et al., "Numerical Recipes", 3rd ed., section 15.2, eqs. 15.2.4 to 15.2.9).
//!
//! For clock offsets, x is a time on B's clock (s) and y the offset estimate (ps): the intercept
//! is the offset at x = 0 (ps) and the slope the drift (ps/s, so `slope * 1e-12` is the
//! dimensionless frequency offset).
//!
//! ```
//! use skyclock_pipeline::fit::weighted_line;
//!
//! // delta = 4.2 us + 300 ps/s x t, with 10 ps errors.
//! let pts: Vec<(f64, f64, f64)> = (0..5)
//!     .map(|i| (f64::from(i), 4.2e6 + 300.0 * f64::from(i), 10.0))
//!     .collect();
//! let fit = weighted_line(&pts).unwrap();
//! assert!((fit.intercept - 4.2e6).abs() < 1e-6 && (fit.slope - 300.0).abs() < 1e-9);
//! ```

/// Why a line could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FitError {
    /// A line needs at least two points.
    #[error("a line needs at least 2 points, got {got}")]
    TooFewPoints {
        /// How many points there were.
        got: usize,
    },
    /// A point's x or y is NaN or infinite.
    #[error("point {index}: x = {x}, y = {y} is not finite")]
    NonFinite {
        /// Index of the point.
        index: usize,
        /// Its x.
        x: f64,
        /// Its y.
        y: f64,
    },
    /// A point's standard error is not a finite positive number, so it has no weight.
    #[error("point {index}: sigma = {sigma} is not a finite positive number")]
    InvalidSigma {
        /// Index of the point.
        index: usize,
        /// Its sigma.
        sigma: f64,
    },
    /// Every point has the same x, so the slope is undetermined.
    #[error("all {points} points have the same x = {x}: the slope is undetermined")]
    SameX {
        /// How many points there were.
        points: usize,
        /// The common x.
        x: f64,
    },
}

/// A weighted straight-line fit `y = intercept + slope x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFit {
    /// y at x = 0, in y's unit.
    pub intercept: f64,
    /// dy/dx, in y's unit per x's unit.
    pub slope: f64,
    /// Standard error of `intercept` (from the sigmas, not rescaled by chi^2).
    pub intercept_sigma: f64,
    /// Standard error of `slope` (from the sigmas, not rescaled by chi^2).
    pub slope_sigma: f64,
    /// `sum ((y_i - intercept - slope x_i) / sigma_i)^2`.
    pub chi2: f64,
    /// Degrees of freedom: points minus 2.
    pub dof: usize,
}

impl LineFit {
    /// The fitted line at `x`.
    pub fn at(&self, x: f64) -> f64 {
        self.intercept + self.slope * x
    }

    /// `y` minus the fitted line at `x`.
    pub fn residual(&self, x: f64, y: f64) -> f64 {
        y - self.at(x)
    }

    /// chi^2 per degree of freedom (about 1 when the line and the sigmas describe the data);
    /// NaN with only two points.
    pub fn reduced_chi2(&self) -> f64 {
        if self.dof == 0 {
            f64::NAN
        } else {
            self.chi2 / self.dof as f64
        }
    }
}

/// Fits `y = intercept + slope x` to `(x, y, sigma)` points, weighting each by `1 / sigma^2`.
///
/// The sums are taken about the weighted mean of x and the first y, so that offsets of
/// millions of ps that drift by tens of ps keep their digits; the result is the same line as
/// eqs. 15.2.6 of Numerical Recipes.
pub fn weighted_line(points: &[(f64, f64, f64)]) -> Result<LineFit, FitError> {
    if points.len() < 2 {
        return Err(FitError::TooFewPoints { got: points.len() });
    }
    for (index, &(x, y, sigma)) in points.iter().enumerate() {
        if !(x.is_finite() && y.is_finite()) {
            return Err(FitError::NonFinite { index, x, y });
        }
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(FitError::InvalidSigma { index, sigma });
        }
    }
    let y_ref = points[0].1;
    let w = |sigma: f64| 1.0 / (sigma * sigma);
    let s: f64 = points.iter().map(|&(_, _, sg)| w(sg)).sum();
    let x_mean = points.iter().map(|&(x, _, sg)| w(sg) * x).sum::<f64>() / s;
    let y_mean = points
        .iter()
        .map(|&(_, y, sg)| w(sg) * (y - y_ref))
        .sum::<f64>()
        / s;
    let stt: f64 = points
        .iter()
        .map(|&(x, _, sg)| w(sg) * (x - x_mean).powi(2))
        .sum();
    if stt <= 0.0 {
        return Err(FitError::SameX {
            points: points.len(),
            x: points[0].0,
        });
    }
    let sty: f64 = points
        .iter()
        .map(|&(x, y, sg)| w(sg) * (x - x_mean) * (y - y_ref - y_mean))
        .sum();
    let slope = sty / stt;
    let intercept = y_ref + y_mean - slope * x_mean;
    let fit = LineFit {
        intercept,
        slope,
        // Var(a) = 1/S + xbar^2 Var(b), Var(b) = 1/Stt (eq. 15.2.9 in centred form).
        intercept_sigma: (1.0 / s + x_mean * x_mean / stt).sqrt(),
        slope_sigma: (1.0 / stt).sqrt(),
        chi2: 0.0,
        dof: points.len() - 2,
    };
    let chi2 = points
        .iter()
        .map(|&(x, y, sg)| {
            let r = (y - y_ref - y_mean - slope * (x - x_mean)) / sg;
            r * r
        })
        .sum();
    Ok(LineFit { chi2, ..fit })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    /// Points on a line, whatever their sigmas, give that line back with chi^2 = 0: here an
    /// injected 9.02 us offset and a 3e-10 frequency offset (300 ps/s) over 20 s.
    #[test]
    fn an_exact_line_is_recovered() {
        let pts: Vec<(f64, f64, f64)> = (0..200)
            .map(|i| {
                let t = 0.1 * f64::from(i);
                (t, 9.02e6 + 300.0 * t, 5.0 + f64::from(i % 7) * 3.0)
            })
            .collect();
        let fit = weighted_line(&pts).unwrap();
        assert!(close(fit.intercept, 9.02e6, 1e-6), "{fit:?}");
        assert!(close(fit.slope, 300.0, 1e-9), "{fit:?}");
        assert!(fit.chi2 < 1e-12, "{fit:?}");
        assert_eq!(fit.dof, 198);
        assert!(close(fit.residual(7.0, 9.02e6 + 2100.0 + 4.0), 4.0, 1e-6));
    }

    /// With only two distinct x the weighted line passes through the weighted mean of y at
    /// each x. At x = 0: y = 0 (weight 3) and y = 4 (weight 1), mean 1; at x = 1: y = 5. So the
    /// line is 1 + 4x; unweighted least squares would give slope 3.
    #[test]
    fn weights_are_respected() {
        let pts = [
            (0.0, 0.0, 1.0 / 3f64.sqrt()),
            (0.0, 4.0, 1.0),
            (1.0, 5.0, 1.0),
        ];
        let fit = weighted_line(&pts).unwrap();
        assert!(close(fit.intercept, 1.0, 1e-12), "{fit:?}");
        assert!(close(fit.slope, 4.0, 1e-12), "{fit:?}");
        // Residuals -1 (weight 3) and 3 (weight 1) at x = 0: chi^2 = 3 + 9.
        assert!(close(fit.chi2, 12.0, 1e-12), "{fit:?}");
    }

    /// Through two points the line is exact, the intercept's error is the first point's sigma
    /// (it sits at x = 0) and the slope's is the two sigmas in quadrature over the spacing.
    #[test]
    fn two_points_give_the_propagated_errors() {
        let fit = weighted_line(&[(0.0, 10.0, 3.0), (2.0, 14.0, 4.0)]).unwrap();
        assert!(close(fit.intercept, 10.0, 1e-12) && close(fit.slope, 2.0, 1e-12));
        assert!(close(fit.intercept_sigma, 3.0, 1e-12), "{fit:?}");
        assert!(close(fit.slope_sigma, 5.0 / 2.0, 1e-12), "{fit:?}");
        assert_eq!(fit.dof, 0);
        assert!(fit.reduced_chi2().is_nan());
    }

    /// y = 0, 1, 0 at x = -1, 0, 1 with unit sigmas: the line is y = 1/3, residuals -1/3, 2/3,
    /// -1/3, chi^2 = 2/3 on 1 degree of freedom.
    #[test]
    fn chi2_counts_the_normalised_residuals() {
        let fit = weighted_line(&[(-1.0, 0.0, 1.0), (0.0, 1.0, 1.0), (1.0, 0.0, 1.0)]).unwrap();
        assert!(close(fit.slope, 0.0, 1e-12) && close(fit.intercept, 1.0 / 3.0, 1e-12));
        assert!(close(fit.reduced_chi2(), 2.0 / 3.0, 1e-12), "{fit:?}");
    }

    #[test]
    fn unusable_points_are_reported_with_their_index() {
        assert_eq!(
            weighted_line(&[(0.0, 1.0, 1.0)]),
            Err(FitError::TooFewPoints { got: 1 })
        );
        assert_eq!(
            weighted_line(&[(1.0, 1.0, 1.0), (1.0, 2.0, 2.0)]),
            Err(FitError::SameX { points: 2, x: 1.0 })
        );
        assert_eq!(
            weighted_line(&[(0.0, 1.0, 1.0), (1.0, 2.0, 0.0)]),
            Err(FitError::InvalidSigma {
                index: 1,
                sigma: 0.0
            })
        );
        assert!(matches!(
            weighted_line(&[(0.0, f64::NAN, 1.0), (1.0, 2.0, 1.0)]),
            Err(FitError::NonFinite { index: 0, .. })
        ));
    }
}
