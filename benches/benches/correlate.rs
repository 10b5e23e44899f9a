//! Correlation core benches: acquisition on issue 3's workload (12 s, target 5e5 /s with 1%
//! paired, reference 7e3 /s, 100 ps jitter) and tracking throughput in timestamps/s.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use skyclock_correlate::{acquire, AcquireParams, Channel, Correlator, CorrelatorParams, LinkTags};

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

fn bench_tracking(c: &mut Criterion) {
    // Default link workload rates: 5e6 /s detected locally plus 1e5 background, 5e4 /s remote.
    let s = link(2, 2.2, 5e4, 5.05e6, 1e3, 350.0, 1.2e6, 1e-9);
    let params = CorrelatorParams {
        grid_origin_ps: 1_000_000_000_000,
        ..CorrelatorParams::default()
    };
    let split = 1_000_000_000_000 + 1_000_000_000_000 + 300_000_000_000;
    let mut locked = Correlator::new(params).unwrap();
    let cut = |v: &Vec<u64>, lo: u64, hi: u64| {
        v[v.partition_point(|&t| t < lo)..v.partition_point(|&t| t < hi)].to_vec()
    };
    for (i, ch) in Channel::ALL.iter().enumerate() {
        locked.push(*ch, &cut(&s.0[i], 0, split), split).unwrap();
    }
    while locked.poll().is_some() {}
    let batches: Vec<[Vec<u64>; 4]> = (0..8)
        .map(|k| {
            let (lo, hi) = (
                split + k * 100_000_000_000,
                split + (k + 1) * 100_000_000_000,
            );
            std::array::from_fn(|i| cut(&s.0[i], lo, hi))
        })
        .collect();
    let n: usize = batches.iter().flatten().map(Vec::len).sum();
    let mut g = c.benchmark_group("correlate");
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("track_default_workload", |b| {
        b.iter_batched(
            || locked.clone(),
            |mut c| {
                for (k, batch) in batches.iter().enumerate() {
                    let end = split + (k as u64 + 1) * 100_000_000_000;
                    for (i, ch) in Channel::ALL.iter().enumerate() {
                        c.push(*ch, &batch[i], end).unwrap();
                    }
                    while let Some(e) = c.poll() {
                        assert_eq!(e.status, skyclock_correlate::Status::Locked, "{e:?}");
                    }
                }
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench_acquisition, bench_tracking);
criterion_main!(benches);
