//! A small synthetic link for the unit tests: pairs with known offsets and drift, Gaussian
//! jitter per party, and uncorrelated singles. Not an emulator: just enough truth to test.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Parameters of the synthetic link. A's clock is true time; `t_B = t_A + delta(t)` with
/// `delta(t) = delta0 + y t`. Light time, taken at emission, is `light_ps + v/c u + a/(2c) u^2`
/// in both directions (`u` from `start_ps`).
#[derive(Clone, Debug)]
pub(crate) struct Link {
    pub duration_ps: u64,
    pub start_ps: u64,
    pub pair_rate_hz: f64,
    pub local_singles_hz: f64,
    pub remote_singles_hz: f64,
    pub jitter_a_ps: f64,
    pub jitter_b_ps: f64,
    pub delta0_ps: f64,
    pub freq_offset: f64,
    pub light_ps: f64,
    pub range_rate_mps: f64,
    /// Pairs born at B, per s; `None` means `pair_rate_hz` (which then counts A's births).
    pub pair_rate_ba_hz: Option<f64>,
    /// Singles on A's remote detector; `None` means `remote_singles_hz` (B's remote).
    pub a_remote_singles_hz: Option<f64>,
    /// Range acceleration: light time `light_ps + v/c u + a/(2c) u^2`, `u` from `start_ps`.
    pub range_accel_mps2: f64,
    /// Detector dead time, applied per channel after jitter, in ps (0: none).
    pub dead_time_ps: f64,
}

impl Default for Link {
    fn default() -> Self {
        Link {
            duration_ps: 1_000_000_000_000,
            start_ps: 1_000_000_000_000,
            pair_rate_hz: 2e4,
            local_singles_hz: 1e5,
            remote_singles_hz: 2e3,
            jitter_a_ps: 50.0,
            jitter_b_ps: 80.0,
            delta0_ps: 1_234_567.0,
            freq_offset: 0.0,
            light_ps: 5_000_000.0,
            range_rate_mps: 0.0,
            pair_rate_ba_hz: None,
            a_remote_singles_hz: None,
            range_accel_mps2: 0.0,
            dead_time_ps: 0.0,
        }
    }
}

pub(crate) struct Streams {
    pub a_local: Vec<u64>,
    pub a_remote: Vec<u64>,
    pub b_local: Vec<u64>,
    pub b_remote: Vec<u64>,
}

fn gauss(rng: &mut StdRng) -> f64 {
    // Box-Muller is plenty for tests.
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn poisson_times(rng: &mut StdRng, rate_hz: f64, lo_ps: f64, hi_ps: f64, out: &mut Vec<f64>) {
    let mean_gap = 1e12 / rate_hz;
    let mut t = lo_ps;
    loop {
        t += -mean_gap * rng.random::<f64>().max(1e-300).ln();
        if t >= hi_ps {
            break;
        }
        out.push(t);
    }
}

impl Link {
    pub fn delta_at_a(&self, t_a_ps: f64) -> f64 {
        self.delta0_ps + self.freq_offset * t_a_ps
    }

    /// Light time for a photon emitted at true time `t_ps`, in ps.
    pub fn light(&self, t_ps: f64) -> f64 {
        let u = t_ps - self.start_ps as f64;
        let c = crate::SPEED_OF_LIGHT_MPS;
        self.light_ps
            + self.range_rate_mps / c * u
            + self.range_accel_mps2 / (2.0 * c) * u * u * 1e-12
    }

    /// True delta at B time `s_ps`.
    pub fn delta_at_b(&self, s_ps: f64) -> f64 {
        let t = (s_ps - self.delta0_ps) / (1.0 + self.freq_offset);
        self.delta_at_a(t)
    }

    /// The true peak positions `(T_AB, T_BA)` at B tag time `s_ps` (model.md section 1),
    /// including this link's non-reciprocity (light time taken at emission).
    pub fn peaks_at_b(&self, s_ps: f64) -> (f64, f64) {
        // c_AB: B receives at s; A emitted (and tagged) at t with t + light(t) = arrive.
        let arrive = (s_ps - self.delta0_ps) / (1.0 + self.freq_offset);
        let mut t = arrive - self.light_ps;
        for _ in 0..4 {
            t = arrive - self.light(t);
        }
        // c_BA: B emits at s (true time e), A receives at e + light(e).
        let e = (s_ps - self.delta0_ps) / (1.0 + self.freq_offset);
        (s_ps - t, e + self.light(e) - s_ps)
    }

    pub fn generate(&self, seed: u64) -> Streams {
        let mut rng = StdRng::seed_from_u64(seed);
        let (lo, hi) = (
            self.start_ps as f64,
            (self.start_ps + self.duration_ps) as f64,
        );
        let mut births = Vec::new();
        let (mut al, mut ar, mut bl, mut br) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // Pairs born at A: local at t, remote at B at t + light, read on B's clock.
        poisson_times(&mut rng, self.pair_rate_hz, lo, hi, &mut births);
        for &t in &births {
            al.push(t + self.jitter_a_ps * gauss(&mut rng));
            let arrive = t + self.light(t);
            br.push(arrive + self.delta_at_a(arrive) + self.jitter_b_ps * gauss(&mut rng));
        }
        // Pairs born at B (true time t): local on B's clock, remote at A at t + light.
        births.clear();
        let ba_rate = self.pair_rate_ba_hz.unwrap_or(self.pair_rate_hz);
        poisson_times(&mut rng, ba_rate, lo, hi, &mut births);
        for &t in &births {
            bl.push(t + self.delta_at_a(t) + self.jitter_b_ps * gauss(&mut rng));
            ar.push(t + self.light(t) + self.jitter_a_ps * gauss(&mut rng));
        }
        let pad = 2.0 * self.light_ps.abs() + 2.0 * self.delta0_ps.abs();
        poisson_times(&mut rng, self.local_singles_hz, lo, hi, &mut al);
        poisson_times(&mut rng, self.local_singles_hz, lo, hi + pad, &mut bl);
        let ar_singles = self.a_remote_singles_hz.unwrap_or(self.remote_singles_hz);
        poisson_times(&mut rng, ar_singles, lo, hi + pad, &mut ar);
        poisson_times(&mut rng, self.remote_singles_hz, lo, hi + pad, &mut br);
        let fin = |v: Vec<f64>| {
            let mut v: Vec<u64> = v.into_iter().map(|t| t.round().max(0.0) as u64).collect();
            v.sort_unstable();
            if self.dead_time_ps > 0.0 {
                let dead = self.dead_time_ps as u64;
                let mut last: Option<u64> = None;
                v.retain(|&t| {
                    let live = last.is_none_or(|l| t >= l + dead);
                    if live {
                        last = Some(t);
                    }
                    live
                });
            }
            v
        };
        Streams {
            a_local: fin(al),
            a_remote: fin(ar),
            b_local: fin(bl),
            b_remote: fin(br),
        }
    }
}
