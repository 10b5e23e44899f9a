//! Loop closure and link flagging: a bias injected into one link of a triangle.

mod common;

use common::{wfm_rwfm, Normal, TrueClock};
use skyclock_ensemble::{ClockPrior, ConsistencyParams, Ensemble, Gauge, Outcome};

const PRIOR: ClockPrior = ClockPrior {
    freq_sigma: 1e-10,
    drift_sigma_per_s: 0.0,
};

/// A, B, C; links ab (A to B), bc (B to C), ca (C to A), each estimated every second.
struct Triangle {
    clocks: Vec<TrueClock>,
    e: Ensemble,
    rng: Normal,
}

const NAMES: [&str; 3] = ["A", "B", "C"];
const LINKS: [(&str, usize, usize, f64); 3] =
    [("ab", 0, 1, 20.0), ("bc", 1, 2, 30.0), ("ca", 2, 0, 25.0)];

impl Triangle {
    fn new(seed: u64, gauge: Gauge) -> Triangle {
        let mut rng = Normal::new(seed);
        let noises = [
            wfm_rwfm(50.0, 1e-3),
            wfm_rwfm(80.0, 1e-3),
            wfm_rwfm(20.0, 1e-3),
        ];
        let clocks: Vec<TrueClock> = noises
            .iter()
            .map(|&n| TrueClock::draw(n, PRIOR, &mut rng))
            .collect();
        let mut e = Ensemble::new(gauge, ConsistencyParams::default()).unwrap();
        for (name, c) in NAMES.iter().zip(&clocks) {
            e.add_node(name, c.noise, PRIOR).unwrap();
        }
        Triangle { clocks, e, rng }
    }

    /// One second: the truth advances, every link is estimated, link `bc` with `bias_ps` added.
    fn step(&mut self, t: f64, bias_ps: f64) -> Vec<Outcome> {
        for c in &mut self.clocks {
            c.advance(1.0, &mut self.rng);
        }
        let mut out = Vec::new();
        for (id, a, b, sigma) in LINKS {
            let bias = if id == "bc" { bias_ps } else { 0.0 };
            let delta = self.clocks[b].s[0] - self.clocks[a].s[0] + bias + sigma * self.rng.draw();
            let r = self
                .e
                .update(id, NAMES[a], NAMES[b], t, delta, sigma)
                .unwrap();
            out.push(r.outcome);
        }
        out
    }

    fn pair_z(&self, a: usize, b: usize) -> f64 {
        let p = self.e.pair(NAMES[a], NAMES[b]).unwrap();
        (p.offset_ps - (self.clocks[b].s[0] - self.clocks[a].s[0])) / p.sigma_ps
    }
}

/// +500 ps on bc from 600 s to 1200 s: the loop's residual is +500 ps within its sigma, bc is
/// flagged within a few estimates and the others never; the pair offsets stay within their
/// sigmas; after the bias goes, bc is re-admitted.
#[test]
fn a_biased_link_is_flagged_left_out_and_readmitted() {
    for seed in 0..5 {
        let mut tri = Triangle::new(seed, Gauge::Reference("A".into()));
        let mut flagged_at = None;
        let mut readmitted_at = None;
        for k in 1..=2000 {
            let t = k as f64;
            let bias = if (600..1200).contains(&k) { 500.0 } else { 0.0 };
            let outcomes = tri.step(t, bias);
            if let Outcome::Flagged(reason) = &outcomes[1] {
                assert!(flagged_at.is_none(), "flagged once");
                assert!(reason.contains("sigma"), "{reason}");
                flagged_at = Some(k);
            }
            if outcomes[1] == Outcome::Readmitted {
                readmitted_at = Some(k);
            }
            for (i, o) in outcomes.iter().enumerate() {
                if i != 1 {
                    assert!(
                        !matches!(o, Outcome::Flagged(_) | Outcome::Excluded),
                        "seed {seed} t {t}: {o:?}"
                    );
                }
            }
            let closures = tri.e.closures(0.5).unwrap();
            if k > 10 {
                assert_eq!(closures.len(), 1);
                let c = &closures[0];
                assert_eq!(c.links.len(), 3);
                let sign_bc = c.links.iter().find(|l| l.0 == "bc").unwrap().1;
                let expect = f64::from(sign_bc) * bias;
                // sqrt(20^2 + 30^2 + 25^2) = 43.9 ps.
                assert!((c.sigma_ps - 43.87).abs() < 0.1, "{c:?}");
                assert!(
                    ((c.residual_ps - expect) / c.sigma_ps).abs() < 4.5,
                    "seed {seed} t {t}: {c:?}"
                );
            }
            if k > 100 {
                for (a, b) in [(0, 1), (1, 2), (0, 2)] {
                    let z = tri.pair_z(a, b);
                    assert!(z.abs() < 4.5, "seed {seed} t {t}: pair {a}-{b} z {z}");
                }
            }
            if (700..1200).contains(&k) {
                let bc = tri.e.link("bc").unwrap();
                assert!(bc.flagged.is_some(), "{bc:?}");
            }
        }
        let f = flagged_at.expect("bc flagged");
        assert!((600..=605).contains(&f), "seed {seed}: flagged at {f}");
        let r = readmitted_at.expect("bc re-admitted");
        assert!(
            (1200..=1215).contains(&r),
            "seed {seed}: re-admitted at {r}"
        );
        let links = tri.e.links();
        for l in &links {
            assert!(l.flagged.is_none(), "{l:?}");
        }
        println!("seed {seed}: flagged at {f}, re-admitted at {r}; {links:?}");
    }
}

/// A bias of 3 sigma (90 ps on a 30 ps link) mostly passes the gate; the window-mean test
/// finds it. Blame needs more than one loop: in a single loop every link's normalized residual
/// is the same (docs/timescale.md), so this runs on the complete graph of four nodes, where the
/// biased link's innovations are twice those of its neighbours.
#[test]
fn a_small_bias_is_found_by_the_mean_test() {
    let names = ["A", "B", "C", "D"];
    let links = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
    let sigma = 30.0;
    let mut found = 0;
    for seed in 10..20 {
        let mut rng = Normal::new(seed);
        let mut clocks: Vec<TrueClock> = (0..4)
            .map(|_| TrueClock::draw(wfm_rwfm(5.0, 1e-4), PRIOR, &mut rng))
            .collect();
        let mut e = Ensemble::new(
            Gauge::Ensemble { tau_s: 1000.0 },
            ConsistencyParams::default(),
        )
        .unwrap();
        for (name, c) in names.iter().zip(&clocks) {
            e.add_node(name, c.noise, PRIOR).unwrap();
        }
        let mut flagged_at = None;
        for k in 1..=1500 {
            for c in &mut clocks {
                c.advance(1.0, &mut rng);
            }
            for (l, &(a, b)) in links.iter().enumerate() {
                let bias = if l == 4 && k >= 600 { 90.0 } else { 0.0 };
                let delta = clocks[b].s[0] - clocks[a].s[0] + bias + sigma * rng.draw();
                let id = format!("{}{}", names[a], names[b]);
                let r = e
                    .update(&id, names[a], names[b], k as f64, delta, sigma)
                    .unwrap();
                if let Outcome::Flagged(reason) = r.outcome {
                    assert_eq!(l, 4, "seed {seed} at {k}: {id} flagged: {reason}");
                    flagged_at.get_or_insert((k, reason));
                }
            }
        }
        if let Some((k, reason)) = flagged_at {
            assert!(
                k >= 600,
                "seed {seed}: flagged before the bias, at {k}: {reason}"
            );
            println!("seed {seed}: flagged at {k}: {reason}");
            found += 1;
        }
    }
    assert!(found >= 9, "found {found} of 10");
}

/// Without redundancy a bias cannot be seen: a chain A - B - C absorbs it.
#[test]
fn a_bias_on_a_bridge_is_invisible() {
    let mut tri = Triangle::new(3, Gauge::Reference("A".into()));
    for k in 1..=600 {
        for c in &mut tri.clocks {
            c.advance(1.0, &mut tri.rng);
        }
        for (id, a, b, sigma) in &LINKS[..2] {
            let bias = if *id == "bc" { 500.0 } else { 0.0 };
            let delta = tri.clocks[*b].s[0] - tri.clocks[*a].s[0] + bias + sigma * tri.rng.draw();
            let r = tri
                .e
                .update(id, NAMES[*a], NAMES[*b], k as f64, delta, *sigma)
                .unwrap();
            assert!(
                matches!(r.outcome, Outcome::Applied | Outcome::Bridged),
                "{r:?}"
            );
        }
    }
    assert!(tri.e.closures(1.0).unwrap().is_empty());
    // The pair B-C carries the whole bias.
    let p = tri.e.pair("B", "C").unwrap();
    let err = p.offset_ps - (tri.clocks[2].s[0] - tri.clocks[1].s[0]);
    assert!((err - 500.0).abs() < 5.0 * p.sigma_ps, "{err} {p:?}");
}

/// A clock jump of +10 ns on C at 600 s: both of C's links are flagged (there is no node-level
/// diagnosis), ab never. After `reset_node("C")` the next estimate bridges C back in, the flags
/// are gone and the pairs are right again.
#[test]
fn a_clock_jump_flags_the_nodes_links_until_the_node_is_reset() {
    let mut tri = Triangle::new(21, Gauge::Ensemble { tau_s: 1000.0 });
    for k in 1..=700 {
        if k == 600 {
            tri.clocks[2].s[0] += 10_000.0;
        }
        let outcomes = tri.step(k as f64, 0.0);
        assert!(!matches!(
            outcomes[0],
            Outcome::Flagged(_) | Outcome::Excluded
        ));
    }
    let links = tri.e.links();
    assert!(links[0].flagged.is_none(), "{links:?}");
    assert!(
        links[1].flagged.is_some() && links[2].flagged.is_some(),
        "{links:?}"
    );
    tri.e.reset_node("C").unwrap();
    assert!(tri.e.pair("A", "C").is_err(), "C is on its own");
    assert!(tri.e.links().iter().all(|l| l.flagged.is_none()));
    let outcomes = tri.step(701.0, 0.0);
    assert_eq!(outcomes[1], Outcome::Bridged);
    assert_eq!(outcomes[2], Outcome::Applied);
    for k in 702..=800 {
        let outcomes = tri.step(k as f64, 0.0);
        assert!(
            outcomes
                .iter()
                .all(|o| *o == Outcome::Applied || *o == Outcome::Rejected),
            "{outcomes:?}"
        );
        for (a, b) in [(0, 1), (1, 2), (0, 2)] {
            let z = tri.pair_z(a, b);
            assert!(z.abs() < 4.5, "t {k}: pair {a}-{b} z {z}");
        }
    }
}

/// Switching the gauge mid-run changes no pair; in the reference gauge the reference reads 0
/// and every other offset is its pair with the reference.
#[test]
fn switching_the_gauge_keeps_the_pairs() {
    let mut fixed = Triangle::new(22, Gauge::Ensemble { tau_s: 1000.0 });
    let mut switched = Triangle::new(22, Gauge::Ensemble { tau_s: 1000.0 });
    for k in 1..=900 {
        if k == 300 {
            switched.e.set_gauge(Gauge::Reference("B".into())).unwrap();
        }
        if k == 600 {
            switched
                .e
                .set_gauge(Gauge::Ensemble { tau_s: 10.0 })
                .unwrap();
        }
        assert_eq!(fixed.step(k as f64, 0.0), switched.step(k as f64, 0.0));
        if k == 450 {
            let b = switched.e.offset("B").unwrap();
            assert_eq!((b.offset_ps, b.sigma_ps), (0.0, 0.0));
            for node in ["A", "C"] {
                let o = switched.e.offset(node).unwrap();
                let p = fixed.e.pair("B", node).unwrap();
                assert!((o.offset_ps - p.offset_ps).abs() < 1e-6, "{o:?} {p:?}");
                assert!((o.sigma_ps - p.sigma_ps).abs() < 1e-6, "{o:?} {p:?}");
            }
        }
        for (a, b) in [("A", "B"), ("B", "C"), ("A", "C")] {
            let (p, q) = (fixed.e.pair(a, b).unwrap(), switched.e.pair(a, b).unwrap());
            assert!((p.offset_ps - q.offset_ps).abs() < 1e-6, "{k}: {p:?} {q:?}");
            assert!((p.sigma_ps - q.sigma_ps).abs() < 1e-6, "{k}: {p:?} {q:?}");
        }
    }
}

/// Three parallel links between two nodes, one of them 500 ps off from its first estimate
/// (the asymmetric-delay attack): whichever order the links' estimates arrive in, the
/// attacked link is flagged within its first estimates and the honest ones never, and the
/// pair offset is the honest links' truth. When the attacked link's estimate comes first it
/// bridges the nodes and the state follows it; the honest links' runs then outvote it.
#[test]
fn the_majority_of_parallel_links_decides_whatever_the_order_of_arrival() {
    const SIGMA_PS: f64 = 30.0;
    for (seed, attacked) in (0..6).zip([0usize, 1, 2, 0, 1, 2]) {
        let mut rng = Normal::new(100 + seed);
        let noise = wfm_rwfm(50.0, 1e-3);
        let mut clocks: Vec<TrueClock> = (0..2)
            .map(|_| TrueClock::draw(noise, PRIOR, &mut rng))
            .collect();
        let mut e =
            Ensemble::new(Gauge::Reference("A".into()), ConsistencyParams::default()).unwrap();
        for name in ["A", "B"] {
            e.add_node(name, noise, PRIOR).unwrap();
        }
        let mut flagged = Vec::new();
        let mut applied_attacked = 0;
        for k in 1..=300 {
            let t = k as f64;
            for c in &mut clocks {
                c.advance(1.0, &mut rng);
            }
            // The attacked link first, then the others: at k = 1 it bridges the nodes.
            let order: Vec<usize> = std::iter::once(attacked)
                .chain((0..3).filter(|&i| i != attacked))
                .collect();
            for i in order {
                let id = ["p0", "p1", "p2"][i];
                let bias = if i == attacked { -500.0 } else { 0.0 };
                let delta = clocks[1].s[0] - clocks[0].s[0] + bias + SIGMA_PS * rng.draw();
                let rep = e.update(id, "A", "B", t, delta, SIGMA_PS).unwrap();
                if i == attacked && matches!(rep.outcome, Outcome::Applied | Outcome::Bridged) {
                    applied_attacked += 1;
                }
                if let Outcome::Flagged(_) = rep.outcome {
                    flagged.push(id.to_owned());
                }
                flagged.extend(rep.outvoted.iter().map(|(l, _)| l.clone()));
            }
            if k > 10 {
                let p = e.pair("A", "B").unwrap();
                let z = (p.offset_ps - (clocks[1].s[0] - clocks[0].s[0])) / p.sigma_ps;
                assert!(z.abs() < 4.5, "seed {seed} t {t}: pair z {z}, {p:?}");
            }
        }
        let id = ["p0", "p1", "p2"][attacked];
        assert_eq!(flagged, vec![id.to_owned()], "seed {seed}");
        assert!(applied_attacked <= 3, "seed {seed}: {applied_attacked}");
        for l in e.links() {
            assert_eq!(l.flagged.is_some(), l.link == id, "seed {seed}: {l:?}");
        }
    }
}
