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
        for (b, f) in [(0, 0), (1, 0), (0, 3), (5, 4), (300, 299), (999, 0), (2000, 2000)] {
            let mut out = vec![0.0; x.len()];
            sliding_min(&x, b, f, &mut out, &mut s);
            assert_eq!(out, naive(&x, b, f), "back {b} fwd {f}");
        }
    }

    #[test]
    fn window_offsets_follow_model_md() {
        let c = Holdover::new(600.0, WindowKind::Centered).unwrap();
        assert_eq!(c.offsets(1.0), Some((300, 299)));
        let c = Holdover::new(121.0, WindowKind::Centered).unwrap();
        assert_eq!(c.offsets(1.0), Some((60, 59)));
        assert_eq!(Holdover::new(0.0, WindowKind::Centered).unwrap().offsets(1.0), None);
        assert_eq!(Holdover::new(1.0, WindowKind::Centered).unwrap().offsets(1.0), None);
        let k = Holdover::new(600.0, WindowKind::Causal).unwrap();
        assert_eq!(k.offsets(1.0), Some((599, 0)));
        assert_eq!(Holdover::new(0.0, WindowKind::Causal).unwrap().offsets(1.0), None);
        assert!(Holdover::new(-1.0, WindowKind::Causal).is_err());
    }
}
