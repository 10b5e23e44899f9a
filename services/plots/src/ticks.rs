//! Tick labels: one number format for every label of an axis, shared by every figure of
//! skyclock (the CLI's and the services'), so that no axis mixes `900000` with `1.0e6`.

use plotters::coord::combinators::{IntoLogRange, LogCoord};
use plotters::coord::types::RangedCoordf64;

/// Plain decimals are used on an axis whose every nonzero tick has a magnitude in
/// `PLAIN_MIN..PLAIN_MAX`; otherwise every label of the axis is scientific.
const PLAIN_MIN: f64 = 1e-2;
/// See [`PLAIN_MIN`].
const PLAIN_MAX: f64 = 1e5;
/// Labels per axis, plotters' default, which every figure of the CLI keeps.
pub const AXIS_LABELS: usize = 11;

/// The one number format of all the tick labels of an axis, shared by every figure of the CLI:
/// plain decimals, all with as many digits after the point as the finest tick needs (`0.0`,
/// `0.5`, `1.0`), or, on an axis that reaches 1e5 or below 1e-2, scientific notation for
/// every label (`9.0e5`, `1.0e6`), never a mix of the two.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TickFormat {
    /// Plain decimals with this many digits after the point.
    Fixed(usize),
    /// Scientific notation with this many mantissa digits after the point.
    Scientific(usize),
}

/// The fewest decimals (at most 9) that write `x` to within `tol`.
fn decimals_for(x: f64, tol: f64) -> usize {
    (0..9)
        .find(|&d| {
            format!("{x:.d$}")
                .parse::<f64>()
                .is_ok_and(|y| (y - x).abs() <= tol)
        })
        .unwrap_or(9)
}

impl TickFormat {
    /// The format of an axis whose labels stand at `ticks`.
    pub fn for_ticks(ticks: &[f64]) -> TickFormat {
        let finite = || ticks.iter().copied().filter(|v| v.is_finite());
        let plain = finite()
            .filter(|v| *v != 0.0)
            .all(|v| (PLAIN_MIN..PLAIN_MAX).contains(&v.abs()));
        if plain {
            let scale = finite().fold(0.0f64, |m, v| m.max(v.abs()));
            let tol = 1e-6 * scale.max(PLAIN_MIN);
            TickFormat::Fixed(finite().map(|v| decimals_for(v, tol)).max().unwrap_or(0))
        } else {
            let mantissa = |v: f64| {
                let e = v.abs().log10().floor();
                v / 10f64.powf(e)
            };
            let d = finite()
                .filter(|v| *v != 0.0)
                .map(|v| decimals_for(mantissa(v), 1e-6))
                .max()
                .unwrap_or(0);
            TickFormat::Scientific(d)
        }
    }

    /// The format of a linear axis `lo..hi` with `labels` labels, from the ticks plotters puts
    /// there.
    pub fn linear(lo: f64, hi: f64, labels: usize) -> TickFormat {
        use plotters::coord::ranged1d::Ranged;
        TickFormat::for_ticks(&RangedCoordf64::from(lo..hi).key_points(labels))
    }

    /// The format of a log axis `lo..hi` (both positive) with `labels` labels, from the ticks
    /// plotters puts there that [`TickFormat::log_label`] writes.
    pub fn log(lo: f64, hi: f64, labels: usize) -> TickFormat {
        use plotters::coord::ranged1d::Ranged;
        let coord: LogCoord<f64> = (lo..hi).log_scale().into();
        let written: Vec<f64> = coord
            .key_points(labels)
            .into_iter()
            .filter(|v| !TickFormat::Fixed(0).log_label(*v).is_empty())
            .collect();
        TickFormat::for_ticks(&written)
    }

    /// A tick label.
    pub fn label(self, v: f64) -> String {
        match self {
            TickFormat::Fixed(d) => format!("{v:.d$}"),
            TickFormat::Scientific(_) if v == 0.0 => "0".to_owned(),
            TickFormat::Scientific(d) => format!("{v:.d$e}"),
        }
    }

    /// A tick label of a log axis: only 1, 2 and 5 times a power of ten are written, so that the
    /// nine ticks of a decade do not run into each other; the others stay unlabelled ticks.
    pub fn log_label(self, v: f64) -> String {
        let m = v.abs() / 10f64.powf(v.abs().log10().floor());
        if [1.0, 2.0, 5.0, 10.0].iter().any(|k| (m - k).abs() < 1e-6) {
            self.label(v)
        } else {
            String::new()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_label_of_an_axis_has_one_format() {
        let labels =
            |f: TickFormat, v: &[f64]| -> Vec<String> { v.iter().map(|x| f.label(*x)).collect() };
        // The review's axis: 900000 next to 1.0e6. Now all scientific, one mantissa digit.
        let big = [8e5, 9e5, 1e6, 1.1e6];
        let f = TickFormat::for_ticks(&big);
        assert_eq!(f, TickFormat::Scientific(1));
        assert_eq!(labels(f, &big), ["8.0e5", "9.0e5", "1.0e6", "1.1e6"]);
        let from_zero = [0.0, 2e5, 4e5, 6e5];
        assert_eq!(
            labels(TickFormat::for_ticks(&from_zero), &from_zero),
            ["0", "2e5", "4e5", "6e5"]
        );
        // A precision axis: every label with the one decimal that 8.5 needs.
        let p = [8.0, 8.5, 9.0, 12.5];
        assert_eq!(
            labels(TickFormat::for_ticks(&p), &p),
            ["8.0", "8.5", "9.0", "12.5"]
        );
        let h = [0.0, 5.0, 10.0, 20.0];
        assert_eq!(
            labels(TickFormat::for_ticks(&h), &h),
            ["0", "5", "10", "20"]
        );
        let small = [1e-3, 1e-2, 1e-1];
        assert_eq!(
            labels(TickFormat::for_ticks(&small), &small),
            ["1e-3", "1e-2", "1e-1"]
        );
        // Log axes write 1, 2 and 5 of each decade.
        let f = TickFormat::Fixed(0);
        assert_eq!(f.log_label(20.0), "20");
        assert_eq!(f.log_label(30.0), "");
        assert_eq!(f.log_label(1000.0), "1000");
        // Whatever ticks plotters puts on a linear axis, they share one format.
        for (lo, hi) in [
            (0.0, 1.05e6),
            (-0.05e6, 1.2e6),
            (7.3, 12.9),
            (0.0, 24.0),
            (0.0, 3150.0),
        ] {
            use plotters::coord::ranged1d::Ranged;
            let ticks = RangedCoordf64::from(lo..hi).key_points(AXIS_LABELS);
            let texts = labels(TickFormat::linear(lo, hi, AXIS_LABELS), &ticks);
            let sci = texts.iter().filter(|t| t.contains('e')).count();
            assert!(
                sci == 0 || sci + usize::from(ticks.contains(&0.0)) == texts.len(),
                "{texts:?}"
            );
            let decimals = |t: &String| t.split_once('.').map_or(0, |(_, d)| d.len());
            if sci == 0 {
                assert!(
                    texts.iter().all(|t| decimals(t) == decimals(&texts[0])),
                    "{texts:?}"
                );
            }
            for (t, v) in texts.iter().zip(&ticks) {
                let back: f64 = t.parse().unwrap();
                assert!((back - v).abs() <= 1e-6 * (hi - lo), "{t} for {v}");
            }
        }
    }
}
