//! Correlation core bench: acquisition on issue 3's workload (12 s, target 5e5 /s with 1%
//! paired, reference 7e3 /s, 100 ps jitter).

use criterion::{criterion_group, criterion_main, Criterion};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use skyclock_correlate::{acquire, AcquireParams, LinkTags};

struct Streams([Vec<u64>; 4]);

fn gauss(rng: &mut StdRng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn poisson(rng: &mut StdRng, rate_hz: f64, lo: f64, hi: f64, out: &mut Vec<f64>) {
    let mut t = lo;
    loop {
        t -= 1e12 / rate_hz * rng.random::<f64>().max(1e-300).ln();
        if t >= hi {
            return;
        }
        out.push(t);
    }
}

/// A link with clock offset `delta_ps`, frequency offset `y`, light time `light_ps`.
#[allow(clippy::too_many_arguments)]
fn link(
    seed: u64,
    secs: f64,
    pairs_hz: f64,
    local_hz: f64,
    remote_hz: f64,
    jitter_ps: f64,
    delta_ps: f64,
    y: f64,
) -> Streams {
    let mut rng = StdRng::seed_from_u64(seed);
    let (lo, hi) = (1e12, 1e12 + secs * 1e12);
    let light = 3e9;
    let d = |t: f64| delta_ps + y * t;
    let mut ch: [Vec<f64>; 4] = Default::default();
    let mut births = Vec::new();
    poisson(&mut rng, pairs_hz, lo, hi, &mut births);
    for &t in &births {
        ch[0].push(t + jitter_ps * gauss(&mut rng));
        ch[3].push(t + light + d(t + light) + jitter_ps * gauss(&mut rng));
    }
    births.clear();
    poisson(&mut rng, pairs_hz, lo, hi, &mut births);
    for &t in &births {
        ch[2].push(t + d(t) + jitter_ps * gauss(&mut rng));
        ch[1].push(t + light + jitter_ps * gauss(&mut rng));
    }
    poisson(&mut rng, local_hz, lo, hi, &mut ch[0]);
    poisson(&mut rng, local_hz, lo, hi + 2e11, &mut ch[2]);
    poisson(&mut rng, remote_hz, lo, hi + 2e11, &mut ch[1]);
    poisson(&mut rng, remote_hz, lo, hi + 2e11, &mut ch[3]);
    Streams(ch.map(|v| {
        let mut v: Vec<u64> = v.into_iter().map(|t| t as u64).collect();
        v.sort_unstable();
        v
    }))
}

fn bench_acquisition(c: &mut Criterion) {
    let s = link(1, 12.0, 5e3, 5e5 - 5e3, 7e3 - 5e3, 100.0, 7.3e10, 2.1e-5);
    let tags = LinkTags {
        a_local_ps: &s.0[0],
        a_remote_ps: &s.0[1],
        b_local_ps: &s.0[2],
        b_remote_ps: &s.0[3],
    };
    let lo = s.0[2][0].max(s.0[3][0]);
    let hi = (*s.0[2].last().unwrap()).min(*s.0[3].last().unwrap());
    let mut g = c.benchmark_group("correlate");
    g.sample_size(10);
    g.bench_function("acquire_12s_workload", |b| {
        b.iter(|| acquire(&tags, lo, hi, None, &AcquireParams::default()).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_acquisition);
criterion_main!(benches);
