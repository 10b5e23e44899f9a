//! Correlation core benches (issue 3):
//! - tracking throughput on the default link workload, in timestamps/s on one core, counting
//!   every tag of all four channels pushed in, next to the machine's streaming read bandwidth
//!   measured in the same run;
//! - acquisition with no prior on the workload (12 s, target 5e5 /s with 1% paired,
//!   reference 7e3 /s, 100 ps jitter), for offsets and frequency offsets drawn from several
//!   seeds across the default search ranges; the worst seed is the figure.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use skyclock_correlate::{
    acquire, AcquireOutcome, AcquireParams, Channel, Correlator, CorrelatorParams, LinkTags, Status,
};

/// Channels in [`Channel::ALL`] order: A local, A remote, B local, B remote.
type Streams = [Vec<u64>; 4];

/// One pre-cut batch: each channel's `complete_to_ps` and its index range in [`Streams`].
type Batch = ([u64; 4], [(usize, usize); 4]);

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

/// A synthetic link: A's clock is true time, `t_B = t_A + delta_ps + y t_A`, light time
/// `light_ps + v/c (t - lo)` at emission. Rates are per channel: pairs per direction, then
/// singles on A local, A remote, B local, B remote.
struct Link {
    secs: f64,
    pairs_ab_hz: f64,
    pairs_ba_hz: f64,
    singles_hz: [f64; 4],
    jitter_ps: f64,
    dead_time_ps: f64,
    delta_ps: f64,
    y: f64,
    light_ps: f64,
    range_rate_mps: f64,
}

const START_PS: f64 = 1e12;

impl Link {
    fn generate(&self, seed: u64) -> Streams {
        let mut rng = StdRng::seed_from_u64(seed);
        let (lo, hi) = (START_PS, START_PS + self.secs * 1e12);
        let light = |t: f64| self.light_ps + self.range_rate_mps / 299_792_458.0 * (t - lo);
        let d = |t: f64| self.delta_ps + self.y * t;
        let mut ch: [Vec<f64>; 4] = Default::default();
        let mut births = Vec::new();
        poisson(&mut rng, self.pairs_ab_hz, lo, hi, &mut births);
        for &t in &births {
            ch[0].push(t + self.jitter_ps * gauss(&mut rng));
            let arrive = t + light(t);
            ch[3].push(arrive + d(arrive) + self.jitter_ps * gauss(&mut rng));
        }
        births.clear();
        poisson(&mut rng, self.pairs_ba_hz, lo, hi, &mut births);
        for &t in &births {
            ch[2].push(t + d(t) + self.jitter_ps * gauss(&mut rng));
            ch[1].push(t + light(t) + self.jitter_ps * gauss(&mut rng));
        }
        let pad = 2.0 * (self.light_ps.abs() + self.delta_ps.abs());
        for (c, &rate) in ch.iter_mut().zip(&self.singles_hz) {
            poisson(&mut rng, rate, lo, hi + pad, c);
        }
        let dead = self.dead_time_ps as u64;
        ch.map(|v| {
            let mut v: Vec<u64> = v.into_iter().map(|t| t.max(0.0) as u64).collect();
            v.sort_unstable();
            let mut last: Option<u64> = None;
            v.retain(|&t| {
                let live = last.is_none_or(|l| t >= l + dead);
                if live {
                    last = Some(t);
                }
                live
            });
            v
        })
    }
}

/// The default link workload (issue 3): R = 1e7 pairs/s per source, 1e5 /s background and
/// 500 /s dark counts per detector, 350 ps jitter, 1 ps tags, 50 ns dead time. Locals ~5e6 /s;
/// c_AB 1e5 /s with B remote 3e5 /s (uplink), c_BA 7.5e5 /s with A remote 1.6e6 /s
/// (downlink).
fn default_workload(secs: f64) -> Link {
    Link {
        secs,
        pairs_ab_hz: 1e5,
        pairs_ba_hz: 7.5e5,
        singles_hz: [5.3e6, 1.6e6 - 7.5e5, 4.6e6, 3e5 - 1e5],
        jitter_ps: 350.0,
        dead_time_ps: 50_000.0,
        delta_ps: 2.345e10,
        y: 3e-6,
        light_ps: 3e9,
        range_rate_mps: 5000.0,
    }
}

/// Tracking throughput: a correlator locked on the default workload is cloned outside the
/// timed loop; the loop pushes 10 ms batches of all four channels and polls, over 1 s of
/// tracked data.
fn bench_tracking(c: &mut Criterion) {
    let acq_s = 0.5;
    let track_s = 1.0;
    let link = default_workload(acq_s + track_s + 0.3);
    let s = link.generate(1);
    let params = CorrelatorParams {
        grid_origin_ps: START_PS as u64 + 150_000_000_000,
        acquisition_intervals: 5,
        ..CorrelatorParams::default()
    };
    let batch_ps = 10_000_000_000u64;
    let mut pos = [0usize; 4];
    // Each batch cuts every channel at its own end; A's channels run ahead of B's by the
    // offset range plus a guard, as a receiver's would.
    let lead = params.acquire.offset_range_ps as u64 + 10_000_000_000;
    let mut cut_batch = |t: u64| -> Batch {
        let cuts: [u64; 4] = std::array::from_fn(|i| if i < 2 { t + lead } else { t });
        let ranges = std::array::from_fn(|i| {
            let from = pos[i];
            pos[i] += s[i][from..].partition_point(|&x| x < cuts[i]);
            (from, pos[i])
        });
        (cuts, ranges)
    };
    let mut locked = Correlator::new(params.clone()).expect("default parameters are valid");
    let mut t = START_PS as u64;
    let acq_end = params.grid_origin_ps + 5 * params.interval_ps;
    while t < acq_end {
        t += batch_ps;
        let (cuts, ranges) = cut_batch(t);
        for (i, ch) in Channel::ALL.into_iter().enumerate() {
            let (a, b) = ranges[i];
            locked.push(ch, &s[i][a..b], cuts[i]).expect("sorted batch");
        }
        while let Some(e) = locked.poll() {
            assert!(e.status != Status::Failed, "acquisition failed: {e:?}");
        }
    }
    // The tracked batches, pre-cut.
    let mut batches: Vec<Batch> = Vec::new();
    let track_end = acq_end + (track_s * 1e12) as u64;
    while t < track_end {
        t += batch_ps;
        batches.push(cut_batch(t));
    }
    let tags: u64 = batches
        .iter()
        .flat_map(|(_, r)| r.iter().map(|(a, b)| (b - a) as u64))
        .sum();
    // Returns the correlator too, so that criterion drops it (unmaps its buffers) outside the
    // timed routine: tearing a correlator down is not tracking.
    let run = |mut c: Correlator| {
        let mut locked_n = 0usize;
        for (cuts, ranges) in &batches {
            for (i, ch) in Channel::ALL.into_iter().enumerate() {
                let (a, b) = ranges[i];
                c.push(ch, &s[i][a..b], cuts[i]).expect("sorted batch");
            }
            while let Some(e) = c.poll() {
                locked_n += usize::from(e.status == Status::Locked);
            }
        }
        (locked_n, c)
    };
    let (n_locked, _) = run(locked.clone());
    assert!(
        n_locked >= 9,
        "only {n_locked} locked intervals while tracking"
    );
    eprintln!(
        "tracking workload: {tags} tags over {track_s} s of B time ({:.3e} tags/s of data), \
         {n_locked} locked intervals",
        tags as f64 / track_s
    );
    let mut g = c.benchmark_group("correlate");
    g.sample_size(20);
    g.throughput(Throughput::Elements(tags));
    g.bench_function("tracking_default_workload", |b| {
        b.iter_batched(|| locked.clone(), run, BatchSize::LargeInput)
    });
    g.finish();
}

/// Streaming read bandwidth of one core: the sum of a 256 MiB u64 array.
fn bench_memory_bandwidth(c: &mut Criterion) {
    let v: Vec<u64> = (0..(1u64 << 25)).collect();
    let mut g = c.benchmark_group("correlate");
    g.sample_size(20);
    g.throughput(Throughput::Bytes((v.len() * 8) as u64));
    g.bench_function("memory_bandwidth_sum_u64", |b| {
        b.iter(|| {
            std::hint::black_box(&v)
                .iter()
                .fold(0u64, |a, &x| a.wrapping_add(x))
        })
    });
    g.finish();
}

/// The acquisition workload for one seed: offset and frequency offset drawn across
/// the default search ranges (kept inside them by a margin for the drift of the light time).
fn acquisition_link(seed: u64) -> Link {
    let mut rng = StdRng::seed_from_u64(seed);
    Link {
        secs: 12.0,
        pairs_ab_hz: 5e3,
        pairs_ba_hz: 5e3,
        singles_hz: [5e5 - 5e3, 7e3 - 5e3, 5e5 - 5e3, 7e3 - 5e3],
        jitter_ps: 100.0,
        dead_time_ps: 0.0,
        delta_ps: rng.random_range(-9.5e10..9.5e10),
        y: rng.random_range(-29e-6..29e-6),
        light_ps: 3e9,
        range_rate_mps: 0.0,
    }
}

fn bench_acquisition(c: &mut Criterion) {
    let mut g = c.benchmark_group("correlate");
    g.sample_size(10);
    for seed in 1..=5u64 {
        let link = acquisition_link(seed);
        let s = link.generate(seed);
        let tags = LinkTags {
            a_local_ps: &s[0],
            a_remote_ps: &s[1],
            b_local_ps: &s[2],
            b_remote_ps: &s[3],
        };
        let lo = s[2][0].max(s[3][0]);
        let hi = s[2][s[2].len() - 1].min(s[3][s[3].len() - 1]);
        let p = AcquireParams::default();
        match acquire(&tags, lo, hi, None, &p).expect("valid input") {
            AcquireOutcome::Locked(lock) => {
                let sol = lock.solution(0.0, &Default::default());
                let s_ref = lock.ab.line.ref_time_ps as f64;
                let t_a = (s_ref - link.delta_ps) / (1.0 + link.y);
                let truth = link.delta_ps + link.y * t_a;
                eprintln!(
                    "acquisition seed {seed}: delta error {:.2} ps, y error {:.2e} \
                     (delta {:.3e} ps, y {:.2e})",
                    sol.delta_ps - truth,
                    sol.freq_offset - link.y,
                    link.delta_ps,
                    link.y
                );
            }
            AcquireOutcome::Failed { reason, .. } => panic!("seed {seed}: no lock: {reason}"),
        }
        g.bench_function(format!("acquire_12s_workload_seed{seed}"), |b| {
            b.iter(|| acquire(&tags, lo, hi, None, &p).expect("valid input"))
        });
    }
    g.finish();
}

criterion_group!(
    benches,
    bench_memory_bandwidth,
    bench_tracking,
    bench_acquisition
);
criterion_main!(benches);
