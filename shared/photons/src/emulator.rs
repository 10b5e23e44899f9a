//! The emulator of one party's detectors (issue 3, "One party at a time").
//!
//! Each party's process runs an [`Emulator`] for its own side of a link. Pair births are drawn
//! from counter-based streams addressed by (link seed, emitting side, class, time slot), so the
//! two parties regenerate the same coincident pairs without talking to each other, and a batch
//! depends only on the seed, the parameters and its edges, never on how the run was cut or
//! restarted.
//!
//! Births are split by thinning (a Poisson process thinned independently is Poisson) into the
//! classes that matter: local photon detected and partner lost (`LocalOnly`, drawn by the
//! emitter alone), both detected (`Coincident`, drawn by both), and partner detected with the
//! local photon lost (`RemoteOnly`, drawn by the receiver alone). Neither party draws the
//! births that nobody detects, so the cost is per tag, not per pair.
//!
//! Per photon:
//! - time of flight at its own emission time, from exact light-time nodes at every slot edge
//!   (reciprocal `L/c` in the paper profile, the light-time equation in the realistic one),
//!   interpolated linearly inside the slot;
//! - detection with the channel's transmission times the detector's kappa;
//! - dead time on the true arrival times, then Gaussian jitter truncated at k sigma, the
//!   party's clock, the channel's fixed delay, and the tagger's resolution (floor).

use rand::Rng;
use rand_distr::{Exp1, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use skyclock_sky::geometry;
use skyclock_sky::scenario::{LightTime, SPEED_OF_LIGHT_MPS};

use crate::clock::Clock;
use crate::config::{Detector, LinkConfig, Side};
use crate::error::PhotonError;
use crate::rng;

/// Picoseconds per second.
const PS_PER_S: f64 = 1e12;

/// One batch of a party's tags: sorted u64 ps on its own clock, per channel.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Batch {
    /// First tag time the batch covers (inclusive), ps on the party's clock.
    pub start_ps: u64,
    /// End of the batch (exclusive), ps.
    pub end_ps: u64,
    /// Tags of the local detector (the party's own photons), sorted.
    pub local_ps: Vec<u64>,
    /// Tags of the remote detector (photons from the other party), sorted.
    pub remote_ps: Vec<u64>,
}

/// Counts of what the emulator generated for one batch, for reports and checks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BatchStats {
    /// Detections lost to dead time, local detector.
    pub dead_time_lost_local: u64,
    /// Detections lost to dead time, remote detector.
    pub dead_time_lost_remote: u64,
}

/// The classes of births and counts, each its own counter-based stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    LocalOnly,
    LocalOnlyTopUp,
    Coincident,
    RemoteOnly,
    LocalNoise,
    RemoteNoise,
}

impl Class {
    fn word(self) -> u64 {
        match self {
            Class::LocalOnly => 1,
            Class::Coincident => 2,
            Class::RemoteOnly => 3,
            Class::LocalNoise => 4,
            Class::RemoteNoise => 5,
            Class::LocalOnlyTopUp => 6,
        }
    }
}

/// A detection. Times are `base + offset`: the integer slot edge of its birth and an f64 offset
/// from it, so that a tag never depends on where a batch started (f64 arithmetic on the same
/// operands gives the same result in every batch).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ev {
    /// Birth slot edge, ps of true time.
    base: i64,
    /// True arrival time after `base`, ps (decides dead time).
    arrival: f64,
    /// Jittered arrival time after `base`, ps.
    jittered: f64,
}

impl Ev {
    /// Arrival time of `self` after `other`, ps, independent of the batch anchor.
    #[inline]
    fn since(&self, other: &Ev) -> f64 {
        (self.base - other.base) as f64 + (self.arrival - other.arrival)
    }
}

/// Exact light time and transmission of one direction at a slot edge.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Node {
    tau_ps: f64,
    transmission: f64,
}

/// Nodes of one direction at consecutive slot edges `first ..`.
#[derive(Debug, Clone, Default)]
struct Nodes {
    first: i64,
    nodes: Vec<Node>,
}

/// Emulates the detectors of one party of a link.
#[derive(Debug, Clone)]
pub struct Emulator {
    cfg: LinkConfig,
    side: Side,
    clock: Clock,
    /// Nodes of the direction other -> self (remote photons).
    inbound: Nodes,
    /// Nodes of the direction self -> other (local photons' partners, for the detection odds).
    outbound: Nodes,
    /// Scratch: per-class events.
    parts: [Vec<Ev>; 4],
    merged: Vec<Ev>,
    stats: BatchStats,
}

impl Emulator {
    /// The emulator of `side`'s detectors.
    pub fn new(cfg: LinkConfig, side: Side) -> Result<Emulator, PhotonError> {
        cfg.validate()?;
        let p = cfg.party(side);
        let clock = Clock::new(p.clock, p.node_seed);
        Ok(Emulator {
            cfg,
            side,
            clock,
            inbound: Nodes::default(),
            outbound: Nodes::default(),
            parts: Default::default(),
            merged: Vec::new(),
            stats: BatchStats::default(),
        })
    }

    /// The link's configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }

    /// Which side this emulator serves.
    pub fn side(&self) -> Side {
        self.side
    }

    /// Checks that a run starting at true time `start_s` gives no negative tag: the clock must
    /// read at least 0 there (tags count ps from the run epoch, true time 0).
    pub fn check_start(&self, start_s: f64) -> Result<(), PhotonError> {
        let t = start_s * PS_PER_S;
        let reading = t + self.clock.correction_ps(t);
        if reading < 0.0 {
            return Err(PhotonError::NegativeTag {
                side: self.side.name(),
                true_time_s: start_s,
                reading_ps: reading,
            });
        }
        Ok(())
    }

    /// Counts of the last batch.
    pub fn last_stats(&self) -> BatchStats {
        self.stats
    }

    /// Emulates every tag of this party with a reading in `[start_ps, end_ps)` into `out`.
    /// Batches must be cut at fixed edges of the party's clock for runs to be reproducible in
    /// pieces; any cut gives the same tags.
    pub fn batch_into(
        &mut self,
        start_ps: u64,
        end_ps: u64,
        out: &mut Batch,
    ) -> Result<(), PhotonError> {
        if end_ps <= start_ps {
            return Err(PhotonError::EmptyBatch { start_ps, end_ps });
        }
        out.start_ps = start_ps;
        out.end_ps = end_ps;
        out.local_ps.clear();
        out.remote_ps.clear();
        self.stats = BatchStats::default();
        let p = self.cfg.party(self.side).clone();
        // True times whose tags can land in the batch: jitter, delays and resolution widen it.
        let margin = self.cfg.jitter_truncation_sigma * p.local.jitter_ps.max(p.remote.jitter_ps)
            + p.local.delay_ps.abs().max(p.remote.delay_ps.abs())
            + p.resolution_ps as f64
            + 5.0 * p.clock.white_phase_rms_ps
            + 1000.0;
        let t0 = self.clock.true_time_of(start_ps as f64) - margin;
        let t1 = self.clock.true_time_of(end_ps as f64) + margin;
        let anchor = t0.floor() as i64;
        let (lo, hi) = (t0 - anchor as f64, t1 - anchor as f64);
        // Work through the batch in chunks of arrival time that fit in cache; the dead-time
        // state carries over from chunk to chunk.
        let chunk = CHUNK_SLOTS as f64 * self.cfg.slot_ps as f64;
        for local in [true, false] {
            let det = if local { p.local } else { p.remote };
            let mut sink = Sink::new(self.clock, &det, p.resolution_ps, start_ps, end_ps);
            let dest = if local {
                &mut out.local_ps
            } else {
                &mut out.remote_ps
            };
            let first_hi = (lo + chunk).min(hi);
            let mut lookback = self.cfg.dead_time_lookback * det.dead_time_ps + 1000.0;
            loop {
                self.detections(local, anchor, lo - lookback, first_hi, &det);
                if let Some(first) =
                    dead_time_start(&self.merged, anchor, lo - lookback, lo, det.dead_time_ps)
                {
                    sink.feed(&self.merged[first..], dest);
                    break;
                }
                lookback *= 2.0;
            }
            let mut c = first_hi;
            while c < hi {
                let c2 = (c + chunk).min(hi);
                self.detections(local, anchor, c, c2, &det);
                sink.feed(&self.merged, dest);
                c = c2;
            }
            if !dest.is_sorted() {
                // Jitter wider than the dead time can reorder neighbours.
                dest.sort_unstable();
            }
            if local {
                self.stats.dead_time_lost_local = sink.lost;
            } else {
                self.stats.dead_time_lost_remote = sink.lost;
            }
        }
        Ok(())
    }

    /// Collects the true detections of one detector with arrival in `[lo, hi)` (ps from
    /// `anchor`) into `self.merged`, sorted.
    fn detections(&mut self, local: bool, anchor: i64, lo: f64, hi: f64, det: &Detector) {
        let me = self.side;
        let other = me.other();
        let slot = self.cfg.slot_ps;
        let noise_hz = det.dark_hz + det.background_hz;
        for v in &mut self.parts {
            v.clear();
        }
        if local {
            // Own photons: emission is detection.
            let (s0, s1) = slot_range(anchor, lo, hi, slot);
            ensure_nodes(&mut self.outbound, &self.cfg, me, s0, s1 + 1);
            let p = self.cfg.party(me);
            let kappa_rx = self.cfg.party(other).remote.kappa;
            for k in s0..=s1 {
                let (n0, n1) = node_pair(&self.outbound, k);
                let sl = Slot::new(&self.cfg, k, anchor, (lo, hi), det.jitter_ps);
                let rate_local = p.source_rate_hz * p.local.kappa;
                let pr =
                    |f: f64| kappa_rx * (n0.transmission + (n1.transmission - n0.transmission) * f);
                let pr_max = kappa_rx * n0.transmission.max(n1.transmission);
                // Local photon detected, partner lost: rate R kappa (1 - pr(f)), drawn exactly
                // as a process at R kappa (1 - pr_max) that needs no thinning plus a sparse
                // top-up at R kappa (pr_max - pr_min) thinned to (pr_max - pr(f)).
                let pr_min = kappa_rx * n0.transmission.min(n1.transmission);
                sl.draw::<false>(
                    me,
                    Class::LocalOnly,
                    rate_local * (1.0 - pr_max),
                    |_| 1.0,
                    |_| 0.0,
                    0,
                    &mut self.parts[0],
                );
                if pr_max > pr_min {
                    sl.draw::<true>(
                        me,
                        Class::LocalOnlyTopUp,
                        rate_local * (pr_max - pr_min),
                        |f| (pr_max - pr(f)) / (pr_max - pr_min),
                        |_| 0.0,
                        0,
                        &mut self.parts[3],
                    );
                }
                if pr_max > 0.0 {
                    sl.draw::<true>(
                        me,
                        Class::Coincident,
                        rate_local * pr_max,
                        |f| pr(f) / pr_max,
                        |_| 0.0,
                        0,
                        &mut self.parts[1],
                    );
                }
                if noise_hz > 0.0 {
                    sl.draw::<false>(
                        me,
                        Class::LocalNoise,
                        noise_hz,
                        |_| 1.0,
                        |_| 0.0,
                        0,
                        &mut self.parts[2],
                    );
                }
            }
        } else {
            // The other party's photons: emitted a light time earlier.
            let span = hi - lo;
            let rate_bound = self.cfg.max_light_time_rate;
            let tau_at = |t: f64| node(&self.cfg, other, (anchor as f64 + t) as i64).tau_ps;
            let tau_lo = tau_at(lo);
            let tau_hi = tau_at(hi);
            let pad = rate_bound * (span + tau_lo.max(tau_hi)) + 1000.0;
            let (e_lo, e_hi) = (lo - tau_lo - pad, hi - tau_hi + pad);
            let (s0, s1) = slot_range(anchor, e_lo, e_hi, slot);
            ensure_nodes(&mut self.inbound, &self.cfg, other, s0, s1 + 1);
            let q = self.cfg.party(other);
            let kappa_rx = det.kappa;
            for k in s0..=s1 {
                let (n0, n1) = node_pair(&self.inbound, k);
                let sl = Slot::new(&self.cfg, k, anchor, (lo, hi), det.jitter_ps);
                let pr =
                    |f: f64| kappa_rx * (n0.transmission + (n1.transmission - n0.transmission) * f);
                let pr_max = kappa_rx * n0.transmission.max(n1.transmission);
                let tau = |f: f64| n0.tau_ps + (n1.tau_ps - n0.tau_ps) * f;
                if pr_max > 0.0 {
                    let coinc = q.source_rate_hz * q.local.kappa * pr_max;
                    sl.draw::<true>(
                        other,
                        Class::Coincident,
                        coinc,
                        |f| pr(f) / pr_max,
                        tau,
                        1,
                        &mut self.parts[1],
                    );
                    let only = q.source_rate_hz * (1.0 - q.local.kappa) * pr_max;
                    sl.draw::<true>(
                        other,
                        Class::RemoteOnly,
                        only,
                        |f| pr(f) / pr_max,
                        tau,
                        0,
                        &mut self.parts[0],
                    );
                }
            }
            let (s0, s1) = slot_range(anchor, lo, hi, slot);
            if noise_hz > 0.0 {
                for k in s0..=s1 {
                    let sl = Slot::new(&self.cfg, k, anchor, (lo, hi), det.jitter_ps);
                    sl.draw::<false>(
                        me,
                        Class::RemoteNoise,
                        noise_hz,
                        |_| 1.0,
                        |_| 0.0,
                        0,
                        &mut self.parts[2],
                    );
                }
            }
        }
        merge_all(&self.parts, &mut self.merged);
    }
}

/// Arrival-time chunks per pass, in slots: a chunk's events fit in the CPU cache.
const CHUNK_SLOTS: i64 = 16;

/// The last stage of a detector: dead time on the true arrival times, then the clock, the
/// channel delay and the tagger's resolution; keeps the tags inside the batch.
struct Sink {
    clock: Clock,
    det: Detector,
    res: i64,
    start: i64,
    end: i64,
    simple: bool,
    last: Option<Ev>,
    /// Detections inside the batch lost to dead time.
    lost: u64,
}

impl Sink {
    fn new(clock: Clock, det: &Detector, resolution_ps: u64, start_ps: u64, end_ps: u64) -> Self {
        Sink {
            clock,
            det: *det,
            res: resolution_ps as i64,
            start: start_ps as i64,
            end: end_ps as i64,
            simple: clock.model.white_phase_rms_ps == 0.0
                && clock.model.random_walk_ps_per_sqrt_s == 0.0,
            last: None,
            lost: 0,
        }
    }

    /// Feeds detections in arrival order.
    #[inline]
    fn feed(&mut self, events: &[Ev], dest: &mut Vec<u64>) {
        let (c0, y) = (self.clock.model.offset_ps, self.clock.model.freq_offset);
        let (dead, delay) = (self.det.dead_time_ps, self.det.delay_ps);
        for e in events {
            let abs = e.base as f64 + e.jittered;
            let corr = if self.simple {
                c0 + y * abs
            } else {
                self.clock.correction_ps(abs)
            };
            let tag = e.base + floor_i64(e.jittered + corr + delay);
            let tag = if self.res == 1 {
                tag
            } else {
                tag - tag.rem_euclid(self.res)
            };
            let in_batch = tag >= self.start && tag < self.end;
            if self.last.is_some_and(|l| e.since(&l) < dead) {
                self.lost += u64::from(in_batch);
                continue;
            }
            self.last = Some(*e);
            if in_batch {
                dest.push(tag as u64);
            }
        }
    }
}

/// `floor(x)` as an integer, without the libm call that `f64::floor` compiles to on baseline
/// x86-64 (it has no rounding instruction before SSE4.1).
#[inline]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

/// Slots whose births can fall in `[lo, hi]` (ps from `anchor`).
fn slot_range(anchor: i64, lo: f64, hi: f64, slot: i64) -> (i64, i64) {
    let a = ((anchor as f64 + lo) / slot as f64).floor() as i64;
    let b = ((anchor as f64 + hi) / slot as f64).floor() as i64;
    (a, b)
}

fn node_pair(n: &Nodes, k: i64) -> (Node, Node) {
    let i = (k - n.first) as usize;
    (n.nodes[i], n.nodes[i + 1])
}

/// Makes sure nodes at slot edges `s0 ..= s1` exist for the direction from `emitter`, keeping
/// the ones already computed when the ranges are close (consecutive batches), so that each node
/// is computed about once and memory stays O(batch).
fn ensure_nodes(n: &mut Nodes, cfg: &LinkConfig, emitter: Side, s0: i64, s1: i64) {
    let last = n.first + n.nodes.len() as i64 - 1;
    if !n.nodes.is_empty() && s0 >= n.first && s1 <= last {
        return;
    }
    let wanted = s1 - s0 + 1;
    let (lo, hi) = if !n.nodes.is_empty() && s0.min(n.first) + 4 * wanted + 128 > s1.max(last) {
        (s0.min(n.first).max(s0 - wanted - 64), s1.max(last))
    } else {
        (s0, s1)
    };
    let old_first = n.first;
    let old = std::mem::take(&mut n.nodes);
    n.first = lo;
    n.nodes = (lo..=hi)
        .map(|k| match usize::try_from(k - old_first) {
            Ok(i) if i < old.len() => old[i],
            _ => node(cfg, emitter, k * cfg.slot_ps),
        })
        .collect();
}

/// The exact light time and transmission for a photon emitted by `emitter` at true time
/// `t_ps` (model.md section 1).
fn node(cfg: &LinkConfig, emitter: Side, t_ps: i64) -> Node {
    let t_s = t_ps as f64 / PS_PER_S;
    let a = |u: f64| cfg.a.motion.state(u);
    let b = |u: f64| cfg.b.motion.state(u);
    let tau_s = match (cfg.light_time, emitter) {
        // Exact: c tau = |r_rx(t + tau) - r_tx(t)|.
        (LightTime::Exact, Side::A) => geometry::light_time_ba_s(b, a, t_s),
        (LightTime::Exact, Side::B) => geometry::light_time_ba_s(a, b, t_s),
        // Reciprocal: L / c at B's event, which is the reception for A -> B ...
        (LightTime::Reciprocal, Side::A) => {
            let mut tau = (b(t_s).pos_eci_m - a(t_s).pos_eci_m).norm() / SPEED_OF_LIGHT_MPS;
            for _ in 0..4 {
                let u = t_s + tau;
                tau = (b(u).pos_eci_m - a(u).pos_eci_m).norm() / SPEED_OF_LIGHT_MPS;
            }
            tau
        }
        // ... and the emission for B -> A.
        (LightTime::Reciprocal, Side::B) => {
            (b(t_s).pos_eci_m - a(t_s).pos_eci_m).norm() / SPEED_OF_LIGHT_MPS
        }
    };
    let (t_ab, t_ba) = cfg.transmissions(&a(t_s), &b(t_s));
    Node {
        tau_ps: tau_s * PS_PER_S,
        transmission: if emitter == Side::A { t_ab } else { t_ba },
    }
}

/// A standard normal truncated at `k` sigma (resampled beyond).
#[inline]
fn truncated_normal(r: &mut Xoshiro256PlusPlus, k: f64) -> f64 {
    loop {
        let z: f64 = r.sample(StandardNormal);
        if z.abs() <= k {
            return z;
        }
    }
}

/// One slot of one detector's window: its index, its edge from the batch anchor (`base`), the
/// arrival window `[lo, hi)` and the detector's jitter.
struct Slot<'a> {
    cfg: &'a LinkConfig,
    index: i64,
    base: f64,
    lo: f64,
    hi: f64,
    jitter_ps: f64,
}

impl<'a> Slot<'a> {
    /// Slot `index` of a detector whose batch is anchored at `anchor` ps, for arrivals in
    /// `window` (ps from the anchor).
    fn new(
        cfg: &'a LinkConfig,
        index: i64,
        anchor: i64,
        window: (f64, f64),
        jitter_ps: f64,
    ) -> Self {
        Slot {
            cfg,
            index,
            base: (index * cfg.slot_ps - anchor) as f64,
            lo: window.0,
            hi: window.1,
            jitter_ps,
        }
    }

    /// Draws one class of this slot: a Poisson process at `rate_max_hz` thinned by `accept(f)` (f is
    /// the position in the slot, 0 to 1), each kept event delayed by `delay(f)` ps and jittered.
    /// `THIN` is false for processes that keep every event (no acceptance draw).
    /// `z_index` picks which of the class's normals this party uses (the coincident class draws
    /// two, one per detector, so that both parties consume the stream alike).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn draw<const THIN: bool>(
        &self,
        emitter: Side,
        class: Class,
        rate_max_hz: f64,
        accept: impl Fn(f64) -> f64,
        delay: impl Fn(f64) -> f64,
        z_index: usize,
        out: &mut Vec<Ev>,
    ) {
        let (cfg, slot_index, base, lo, hi, jitter_ps) = (
            self.cfg,
            self.index,
            self.base,
            self.lo,
            self.hi,
            self.jitter_ps,
        );
        if rate_max_hz <= 0.0 {
            return;
        }
        let slot = cfg.slot_ps as f64;
        let slot_edge = slot_index * cfg.slot_ps;
        let mut r = rng::stream(rng::key(&[
            cfg.link_seed,
            emitter.key_word(),
            class.word(),
            slot_index as u64,
        ]));
        let mean_gap_ps = PS_PER_S / rate_max_hz;
        let k = cfg.jitter_truncation_sigma;
        let inv_slot = 1.0 / slot;
        let mut t = 0.0;
        loop {
            let gap: f64 = r.sample(Exp1);
            t += gap * mean_gap_ps;
            if t >= slot {
                break;
            }
            let f = t * inv_slot;
            if THIN {
                let u: f64 = r.random();
                if u >= accept(f) {
                    continue;
                }
            }
            let z0 = truncated_normal(&mut r, k);
            let z = if class == Class::Coincident {
                let z1 = truncated_normal(&mut r, k);
                if z_index == 0 {
                    z0
                } else {
                    z1
                }
            } else {
                z0
            };
            let arrival = t + delay(f);
            let from_anchor = base + arrival;
            if from_anchor >= lo && from_anchor < hi {
                out.push(Ev {
                    base: slot_edge,
                    arrival,
                    jittered: arrival + jitter_ps * z,
                });
            }
        }
    }
}

/// Merges sorted lists by arrival time, the shorter ones first so that the longest is copied
/// once.
fn merge_all(parts: &[Vec<Ev>; 4], out: &mut Vec<Ev>) {
    let mut idx = [0usize, 1, 2, 3];
    idx.sort_unstable_by_key(|&i| parts[i].len());
    let mut small: Vec<Ev> = Vec::new();
    let mut tmp = Vec::new();
    for &i in &idx[..3] {
        tmp.clear();
        merge2(&small, &parts[i], &mut tmp);
        std::mem::swap(&mut small, &mut tmp);
    }
    out.clear();
    out.reserve(small.len() + parts[idx[3]].len());
    merge2(&small, &parts[idx[3]], out);
}

fn merge2(a: &[Ev], b: &[Ev], out: &mut Vec<Ev>) {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if b[j].since(&a[i]) >= 0.0 {
            out.push(a[i]);
            i += 1;
        } else {
            out.push(b[j]);
            j += 1;
        }
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[j..]);
}

/// The index from which the dead-time chain is determined: the first detection preceded by a
/// gap of at least the dead time (measured from `gen_lo` for the first). Such a detection is
/// accepted whatever came before. `None` if the chain is still undetermined at `needed_from`.
fn dead_time_start(
    ev: &[Ev],
    anchor: i64,
    gen_lo: f64,
    needed_from: f64,
    dead_ps: f64,
) -> Option<usize> {
    if dead_ps <= 0.0 {
        return Some(0);
    }
    for (i, e) in ev.iter().enumerate() {
        let t = (e.base - anchor) as f64 + e.arrival;
        let gap = if i == 0 {
            t - gen_lo
        } else {
            e.since(&ev[i - 1])
        };
        if gap >= dead_ps {
            return Some(i);
        }
        if t >= needed_from {
            return None;
        }
    }
    // No detection at all past the look-back: nothing to decide.
    Some(ev.len())
}
