//! Holdover windows and the sliding minimum over them (model.md section 4).

use crate::error::SkyError;

/// Which seconds a holdover window covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowKind {
    /// `W(t) = { t - h, ..., t + h - 1 }`, `h = floor(tau / 2)`: the paper's window, which looks
    /// into the future (suits a day's analysis).
    Centered,
    /// `{ t - tau + 1, ..., t }`: what a live system can use.
    Causal,
}

impl WindowKind {
    /// The name used in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            WindowKind::Centered => "centered",
            WindowKind::Causal => "causal",
        }
    }
}

/// A satellite clock's holdover tau and the window it implies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Holdover {
    /// Holdover tau, s.
    pub tau_s: f64,
    /// Centered (the paper) or causal.
    pub kind: WindowKind,
}

impl Holdover {
    /// A holdover of `tau_s` seconds; an error if it is negative or not finite.
    pub fn new(tau_s: f64, kind: WindowKind) -> Result<Holdover, SkyError> {
        if tau_s.is_finite() && tau_s >= 0.0 {
            Ok(Holdover { tau_s, kind })
        } else {
            Err(SkyError::BadHoldover { tau_s })
        }
    }

    /// The window as (steps back, steps forward) around t on a grid of `step_s`, or `None`
    /// when it is empty (tau = 0, the paper's "invis" column).
    pub fn offsets(&self, step_s: f64) -> Option<(usize, usize)> {
        match self.kind {
            WindowKind::Centered => {
                // h = floor(tau / 2) in whole seconds, then in steps.
                let h = ((self.tau_s / 2.0).floor() / step_s + 1e-9).floor() as usize;
                (h > 0).then(|| (h, h - 1))
            }
            WindowKind::Causal => {
                let n = (self.tau_s / step_s + 1e-9).floor() as usize;
                (n > 0).then(|| (n - 1, 0))
            }
        }
    }
}

/// Reusable buffers for [`sliding_min`].
#[derive(Debug, Default)]
pub struct Scratch {
    padded: Vec<f32>,
    prefix: Vec<f32>,
    suffix: Vec<f32>,
}

/// `out[t] = min x[j]` over `j` in `[t - back, t + forward]`, with samples outside the grid
/// counting as infinite (no data). Van Herk / Gil-Werman: three comparisons per sample,
/// whatever the window length.
pub fn sliding_min(x: &[f32], back: usize, forward: usize, out: &mut [f32], s: &mut Scratch) {
    let n = x.len();
    assert_eq!(out.len(), n, "sliding_min: output length");
    let w = back + forward + 1;
    if w == 1 {
        out.copy_from_slice(x);
        return;
    }
    // Pad so that every window is exactly w long and lies inside the buffer.
    let len = n + back + forward;
    s.padded.clear();
    s.padded.resize(back, f32::INFINITY);
    s.padded.extend_from_slice(x);
    s.padded.resize(len, f32::INFINITY);
    s.prefix.resize(len, 0.0);
    s.suffix.resize(len, 0.0);
    let p = &s.padded;
    for (block, (pre, suf)) in p
        .chunks(w)
        .zip(s.prefix.chunks_mut(w).zip(s.suffix.chunks_mut(w)))
    {
        let mut m = f32::INFINITY;
        for (v, o) in block.iter().zip(pre.iter_mut()) {
            m = m.min(*v);
            *o = m;
        }
        let mut m = f32::INFINITY;
        for (v, o) in block.iter().zip(suf.iter_mut()).rev() {
            m = m.min(*v);
            *o = m;
        }
    }
    // Window of output t covers padded [t, t + w - 1].
    for (t, o) in out.iter_mut().enumerate() {
        *o = s.suffix[t].min(s.prefix[t + w - 1]);
    }
}

/// A stretch of a windowed row that may hold finite values: `values[k]` is the output at step
/// `start + k`; everywhere else the windowed row is infinite.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// First step.
    pub start: usize,
    /// Windowed values from `start` on.
    pub values: Vec<f32>,
}

impl Segment {
    /// One past the last step.
    pub fn end(&self) -> usize {
        self.start + self.values.len()
    }
}

/// [`sliding_min`] for rows that are infinite most of the time (a satellite is above a station's
/// horizon a few percent of the day): only the stretches near finite samples are computed.
/// Runs of finite samples closer than the window join one segment, so segments never overlap
/// and are returned in order.
pub fn sliding_min_segments(
    x: &[f32],
    back: usize,
    forward: usize,
    s: &mut Scratch,
) -> Vec<Segment> {
    let n = x.len();
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        // The next finite run, then every run that follows within the window's reach.
        let Some(first) = x[i..].iter().position(|v| v.is_finite()) else {
            break;
        };
        let seg_start = i + first;
        let mut seg_end = seg_start;
        let mut j = seg_start;
        while j < n {
            if x[j].is_finite() {
                seg_end = j + 1;
                j += 1;
            } else if j - seg_end > back + forward {
                break;
            } else {
                j += 1;
            }
        }
        let o_lo = seg_start.saturating_sub(forward);
        let o_hi = (seg_end + back).min(n);
        let i_lo = o_lo.saturating_sub(back);
        let i_hi = (o_hi + forward).min(n);
        let mut win = vec![0f32; i_hi - i_lo];
        sliding_min(&x[i_lo..i_hi], back, forward, &mut win, s);
        out.push(Segment {
            start: o_lo,
            values: win[o_lo - i_lo..o_hi - i_lo].to_vec(),
        });
        i = seg_end;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f32], back: usize, fwd: usize) -> Vec<f32> {
        (0..x.len())
            .map(|t| {
                let lo = t.saturating_sub(back);
                let hi = (t + fwd).min(x.len() - 1);
                x[lo..=hi].iter().copied().fold(f32::INFINITY, f32::min)
            })
            .collect()
    }

    #[test]
    fn matches_naive_minimum() {
        let x: Vec<f32> = (0..1000u32)
            .map(|i| ((i.wrapping_mul(2_654_435_761) >> 7) % 1000) as f32)
            .collect();
        let mut s = Scratch::default();
        for (b, f) in [
            (0, 0),
            (1, 0),
            (0, 3),
            (5, 4),
            (300, 299),
            (999, 0),
            (2000, 2000),
        ] {
            let mut out = vec![0.0; x.len()];
            sliding_min(&x, b, f, &mut out, &mut s);
            assert_eq!(out, naive(&x, b, f), "back {b} fwd {f}");
        }
    }

    #[test]
    fn segments_match_the_dense_sliding_minimum() {
        // Mostly infinite, with runs of finite samples at various spacings.
        let mut x = vec![f32::INFINITY; 2000];
        for (a, b) in [
            (0usize, 3usize),
            (10, 20),
            (400, 450),
            (470, 480),
            (1990, 2000),
        ] {
            for (k, v) in x[a..b].iter_mut().enumerate() {
                *v = ((k * 7919) % 13) as f32;
            }
        }
        let mut s = Scratch::default();
        for (b, f) in [(0, 0), (5, 4), (10, 9), (60, 59), (0, 30), (30, 0)] {
            let dense = naive(&x, b, f);
            let mut sparse = vec![f32::INFINITY; x.len()];
            let segs = sliding_min_segments(&x, b, f, &mut s);
            for w in segs.windows(2) {
                assert!(w[0].end() <= w[1].start, "segments overlap");
            }
            for seg in &segs {
                sparse[seg.start..seg.end()].copy_from_slice(&seg.values);
            }
            assert_eq!(sparse, dense, "back {b} fwd {f}");
        }
        assert!(sliding_min_segments(&[f32::INFINITY; 5], 2, 2, &mut s).is_empty());
    }

    #[test]
    fn window_offsets_follow_model_md() {
        let c = Holdover::new(600.0, WindowKind::Centered).unwrap();
        assert_eq!(c.offsets(1.0), Some((300, 299)));
        let c = Holdover::new(121.0, WindowKind::Centered).unwrap();
        assert_eq!(c.offsets(1.0), Some((60, 59)));
        assert_eq!(
            Holdover::new(0.0, WindowKind::Centered)
                .unwrap()
                .offsets(1.0),
            None
        );
        assert_eq!(
            Holdover::new(1.0, WindowKind::Centered)
                .unwrap()
                .offsets(1.0),
            None
        );
        let k = Holdover::new(600.0, WindowKind::Causal).unwrap();
        assert_eq!(k.offsets(1.0), Some((599, 0)));
        assert_eq!(
            Holdover::new(0.0, WindowKind::Causal).unwrap().offsets(1.0),
            None
        );
        assert!(Holdover::new(-1.0, WindowKind::Causal).is_err());
    }
}
