//! Figures of merit of a station pair over a day (model.md section 5).

use serde::Serialize;

use crate::link::precision;
use crate::trace::EVENT_THRESHOLD_S;

/// Seconds with t_bin below this count towards the average precision of a pair that is visible
/// but has no sub-ns events (model.md section 5), s.
pub const FALLBACK_THRESHOLD_S: f64 = 1e-5;

/// The figures of merit of one pair trace (model.md section 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Figures {
    /// False for "invis": the pair's t_bin is infinite at every step.
    pub visible: bool,
    /// Mean of `-log10(t_bin / 1 s)` over events, or over steps below 10 us when there are no
    /// events; `None` when invisible or when not even that exists.
    pub avg_precision: Option<f64>,
    /// Longest spacing between consecutive events, minutes (the day's ends are not counted);
    /// `None` below two events, which have no spacing (the paper's "n/a" without events). A
    /// single event is not a continuous link, whose gap is one step.
    pub largest_gap_min: Option<f64>,
    /// Events as a share of the grid, %; `None` without events.
    pub connected_fraction_pct: Option<f64>,
    /// Number of events (steps with t_bin below 1 ns).
    pub events: usize,
}

/// Figures of merit of a pair t_bin trace (s) on a grid of `step_s` (model.md section 5).
///
/// - An event is a step with t_bin < 1 ns.
/// - Average precision: mean of `-log10(t_bin)` over events; steps with t_bin exactly 0 (a
///   perfect path, possible only without a floor) have infinite precision and are left out of
///   the mean but counted as events.
/// - Largest gap: the longest spacing `t_(i+1) - t_i` between consecutive events, in minutes, so
///   a continuous run reads one step (1/60 min on a 1 s grid); `None` with fewer than two
///   events, as there is no spacing to measure.
/// - Connected fraction: events / steps, in %.
pub fn figures_of_merit(trace_s: &[f32], step_s: f64) -> Figures {
    let visible = trace_s.iter().any(|v| v.is_finite());
    if !visible {
        return Figures {
            visible,
            avg_precision: None,
            largest_gap_min: None,
            connected_fraction_pct: None,
            events: 0,
        };
    }
    let mean_p = |thr: f64| {
        let (mut sum, mut n) = (0.0, 0usize);
        for &v in trace_s {
            if v < thr as f32 && v > 0.0 {
                sum += precision(v as f64);
                n += 1;
            }
        }
        (n > 0).then(|| sum / n as f64)
    };
    let mut events = 0usize;
    let mut last: Option<usize> = None;
    let mut gap = 0usize;
    for (i, &v) in trace_s.iter().enumerate() {
        // The same f32 comparison as the inter-orbit report, so both count the same events.
        if v < EVENT_THRESHOLD_S as f32 {
            events += 1;
            if let Some(l) = last {
                gap = gap.max(i - l);
            }
            last = Some(i);
        }
    }
    if events == 0 {
        return Figures {
            visible,
            avg_precision: mean_p(FALLBACK_THRESHOLD_S),
            largest_gap_min: None,
            connected_fraction_pct: None,
            events,
        };
    }
    Figures {
        visible,
        avg_precision: mean_p(EVENT_THRESHOLD_S),
        largest_gap_min: (events >= 2).then(|| gap as f64 * step_s / 60.0),
        connected_fraction_pct: Some(100.0 * events as f64 / trace_s.len() as f64),
        events,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invisible_trace_has_no_figures() {
        let f = figures_of_merit(&[f32::INFINITY; 10], 1.0);
        assert!(!f.visible && f.avg_precision.is_none());
    }

    #[test]
    fn figures_of_a_hand_made_trace() {
        // 120 steps: events (1e-10, P = 10) at 0..10 and at 70..80; 1e-6 elsewhere.
        let mut t = vec![1e-6f32; 120];
        for i in (0..10).chain(70..80) {
            t[i] = 1e-10;
        }
        let f = figures_of_merit(&t, 1.0);
        assert_eq!(f.events, 20);
        assert!((f.avg_precision.unwrap() - 10.0).abs() < 1e-5);
        assert!((f.largest_gap_min.unwrap() - 61.0 / 60.0).abs() < 1e-12);
        assert!((f.connected_fraction_pct.unwrap() - 100.0 * 20.0 / 120.0).abs() < 1e-12);
    }

    /// One sub-ns second in a day: an event, but no spacing between events, so no gap (a gap of
    /// 0 would read as a continuous link). Two events a minute apart have a gap of 1 min.
    #[test]
    fn a_single_event_has_no_gap() {
        let mut t = vec![1e-6f32; 86_400];
        t[5000] = 1e-10;
        let f = figures_of_merit(&t, 1.0);
        assert_eq!(f.events, 1);
        assert_eq!(f.largest_gap_min, None);
        assert!((f.connected_fraction_pct.unwrap() - 100.0 / 86_400.0).abs() < 1e-12);
        assert!((f.avg_precision.unwrap() - 10.0).abs() < 1e-5);
        t[5060] = 1e-10;
        assert_eq!(figures_of_merit(&t, 1.0).largest_gap_min, Some(1.0));
    }

    #[test]
    fn visible_without_events_falls_back_to_ten_microseconds() {
        let mut t = vec![f32::INFINITY; 10];
        t[3] = 1e-6;
        t[4] = 1e-4;
        let f = figures_of_merit(&t, 1.0);
        assert!(f.visible);
        assert!((f.avg_precision.unwrap() - 6.0).abs() < 1e-5);
        assert!(f.largest_gap_min.is_none() && f.connected_fraction_pct.is_none());
        let f = figures_of_merit(&[1e-3, f32::INFINITY], 1.0);
        assert!(f.visible && f.avg_precision.is_none());
    }
}
