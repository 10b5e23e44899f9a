//! Bottleneck (minimax) path search over the time-varying graph of clock groups
//! (model.md section 4: "a station pair syncs through the path whose worst edge is best").

use rayon::prelude::*;

use crate::union_find::UnionFind;

/// An edge between two clock groups, with its windowed t_bin row.
#[derive(Debug, Clone)]
pub(crate) struct GroupEdge {
    /// One group.
    pub(crate) a: usize,
    /// The other group.
    pub(crate) b: usize,
    /// Windowed t_bin of the edge at each step, s.
    pub(crate) t_bin_s: Vec<f32>,
}

/// Station-to-group weights per parallel work item of [`bottleneck_traces`] (steps times
/// groups): 2048 steps of the paper's five orbits, fewer steps for larger constellations.
const CHUNK_CELLS: usize = 1 << 14;

/// Bottleneck (minimax) path values between station pairs, per step (model.md section 4). The
/// graph is the constellation's: its nodes are the clock groups, which join each other through
/// `edges`; the two stations of a pair are the endpoints of a path and never relays, so a pair's
/// value does not depend on which other stations are in `rows`. Station `i` reaches group `g`
/// with weight `rows[i][g * n + t]`.
///
/// A pair's value at step t is `min over ga, gb of max(wA(ga), wB(gb), bottleneck(ga, gb))`,
/// where `bottleneck` is the minimax path between groups (0 for ga = gb). Per step, Kruskal's
/// algorithm runs once over the group edges. When its k-th merge joins two components at weight
/// `w_k`, every ga of one and gb of the other have bottleneck(ga, gb) = w_k (a minimum spanning
/// tree holds every minimax path), so the best path within the joined component costs
/// `max(w_k, mA_k, mB_k)`, where `mX_k` is station X's best weight to any group of it. The value
/// is the smallest of these and of `max(wA(g), wB(g))` over single groups. The `mX_k` are a
/// station's own, so they are found once per station and step, and a pair only combines them.
pub(crate) fn bottleneck_traces(
    n: usize,
    ngroups: usize,
    rows: &[Vec<f32>],
    edges: &[GroupEdge],
    pairs: &[(usize, usize)],
) -> Vec<Vec<f32>> {
    let g_n = ngroups.max(1);
    let chunk = (CHUNK_CELLS / g_n).clamp(16, 2048);
    let blocks: Vec<Vec<Vec<f32>>> = (0..n.div_ceil(chunk))
        .into_par_iter()
        .map(|ci| {
            let steps = ci * chunk..((ci + 1) * chunk).min(n);
            let len = steps.len();
            // The Kruskal merges (weight, root, absorbed root) of each step, padded to g_n - 1
            // per step with infinite weights (a merge that never helps).
            let k_n = g_n - 1;
            let mut merges: Vec<(f32, usize, usize)> = vec![(f32::INFINITY, 0, 0); len * k_n];
            let mut list: Vec<(f32, usize, usize)> = Vec::new();
            for (j, t) in steps.clone().enumerate() {
                list.clear();
                list.extend(
                    edges
                        .iter()
                        .map(|e| (e.t_bin_s[t], e.a, e.b))
                        .filter(|e| e.0.is_finite()),
                );
                list.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
                let mut uf = UnionFind::new(ngroups);
                let mut k = 0;
                for &(w, x, y) in &list {
                    if let Some((root, gone)) = uf.union(x, y) {
                        merges[j * k_n + k] = (w, root, gone);
                        k += 1;
                    }
                }
            }
            // Per station and step: its weights to each group, then mX_k after each merge.
            let mut group_w = vec![f32::INFINITY; rows.len() * len * g_n];
            let mut merge_w = vec![f32::INFINITY; rows.len() * len * k_n];
            let mut comp = vec![f32::INFINITY; g_n];
            for (s, r) in rows.iter().enumerate() {
                for (j, t) in steps.clone().enumerate() {
                    let gw = &mut group_w[(s * len + j) * g_n..][..g_n];
                    for (g, o) in gw.iter_mut().enumerate().take(ngroups) {
                        *o = r[g * n + t];
                    }
                    comp.copy_from_slice(gw);
                    let mw = &mut merge_w[(s * len + j) * k_n..][..k_n];
                    for (o, &(w, root, gone)) in mw.iter_mut().zip(&merges[j * k_n..][..k_n]) {
                        if w.is_finite() {
                            comp[root] = comp[root].min(comp[gone]);
                            *o = comp[root].max(w);
                        }
                    }
                }
            }
            pairs
                .iter()
                .map(|&(a, b)| {
                    (0..len)
                        .map(|j| {
                            let (ga, gb) = (
                                &group_w[(a * len + j) * g_n..][..g_n],
                                &group_w[(b * len + j) * g_n..][..g_n],
                            );
                            let (ma, mb) = (
                                &merge_w[(a * len + j) * k_n..][..k_n],
                                &merge_w[(b * len + j) * k_n..][..k_n],
                            );
                            let single = ga
                                .iter()
                                .zip(gb)
                                .fold(f32::INFINITY, |acc, (x, y)| acc.min(x.max(*y)));
                            ma.iter()
                                .zip(mb)
                                .fold(single, |acc, (x, y)| acc.min(x.max(*y)))
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    let mut out: Vec<Vec<f32>> = pairs.iter().map(|_| Vec::with_capacity(n)).collect();
    for block in blocks {
        for (o, part) in out.iter_mut().zip(block) {
            o.extend(part);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (SplitMix64), so the random graphs are the same each run.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }

        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }

        /// A weight from a small set (so that ties occur), or infinite (no link).
        fn weight(&mut self, p_missing_pct: u64) -> f32 {
            if self.below(100) < p_missing_pct {
                f32::INFINITY
            } else {
                (1 + self.below(12)) as f32 * 1e-10
            }
        }
    }

    /// The best path from station `a` to station `b` by enumerating every simple path
    /// a -> g1 -> ... -> gk -> b through the groups at step `t`: stations are endpoints only.
    fn brute_force(
        n: usize,
        t: usize,
        ngroups: usize,
        rows: &[Vec<f32>],
        edges: &[GroupEdge],
        (a, b): (usize, usize),
    ) -> f32 {
        let mut w = vec![f32::INFINITY; ngroups * ngroups];
        for e in edges {
            w[e.a * ngroups + e.b] = e.t_bin_s[t];
            w[e.b * ngroups + e.a] = e.t_bin_s[t];
        }
        // Depth-first over simple group paths from `g`, carrying the worst edge so far.
        fn walk(
            g: usize,
            worst: f32,
            seen: &mut Vec<bool>,
            w: &[f32],
            exit: &dyn Fn(usize) -> f32,
            best: &mut f32,
        ) {
            let ng = seen.len();
            *best = best.min(worst.max(exit(g)));
            for h in 0..ng {
                let e = w[g * ng + h];
                if !seen[h] && e.is_finite() {
                    seen[h] = true;
                    walk(h, worst.max(e), seen, w, exit, best);
                    seen[h] = false;
                }
            }
        }
        let exit = |g: usize| rows[b][g * n + t];
        let mut best = f32::INFINITY;
        for g in 0..ngroups {
            let enter = rows[a][g * n + t];
            if enter.is_finite() {
                let mut seen = vec![false; ngroups];
                seen[g] = true;
                walk(g, enter, &mut seen, &w, &exit, &mut best);
            }
        }
        best
    }

    /// Random graphs of 1 to 6 groups and 2 to 5 stations, one graph per step, against the
    /// enumeration of every path. A third station is never a relay: with one, many of these
    /// graphs would have a better path than the enumeration's.
    #[test]
    fn matches_path_enumeration_on_random_graphs() {
        let mut rng = Rng(17);
        let mut relay_would_help = 0;
        for _graph in 0..300 {
            let n = 40;
            let ngroups = 1 + rng.below(6) as usize;
            let nst = 2 + rng.below(4) as usize;
            let rows: Vec<Vec<f32>> = (0..nst)
                .map(|_| (0..ngroups * n).map(|_| rng.weight(40)).collect())
                .collect();
            let mut edges = Vec::new();
            for a in 0..ngroups {
                for b in a + 1..ngroups {
                    if rng.below(100) < 60 {
                        edges.push(GroupEdge {
                            a,
                            b,
                            t_bin_s: (0..n).map(|_| rng.weight(30)).collect(),
                        });
                    }
                }
            }
            let pairs: Vec<(usize, usize)> = (0..nst)
                .flat_map(|a| (a + 1..nst).map(move |b| (a, b)))
                .collect();
            let got = bottleneck_traces(n, ngroups, &rows, &edges, &pairs);
            for (trace, &pair) in got.iter().zip(&pairs) {
                for (t, &value) in trace.iter().enumerate() {
                    let want = brute_force(n, t, ngroups, &rows, &edges, pair);
                    assert_eq!(value, want, "pair {pair:?} step {t}: {rows:?} {edges:?}");
                    // Would a path through a third station c (a -> ... -> c -> ... -> b) beat it?
                    let via = (0..nst)
                        .filter(|&c| c != pair.0 && c != pair.1)
                        .map(|c| {
                            let x = brute_force(n, t, ngroups, &rows, &edges, (pair.0, c));
                            let y = brute_force(n, t, ngroups, &rows, &edges, (c, pair.1));
                            x.max(y)
                        })
                        .fold(f32::INFINITY, f32::min);
                    relay_would_help += usize::from(via < want);
                }
            }
        }
        // The test has teeth: relaying through a third station would often have been better.
        assert!(relay_would_help > 100, "{relay_would_help}");
    }

    /// A hand-made case: A and B see different groups with no group edge between them, but a
    /// third station C sees both. A and B have no path; C is not a relay.
    #[test]
    fn a_third_station_is_not_a_relay() {
        let inf = f32::INFINITY;
        // Two groups, one step. A sees group 0, B sees group 1, C sees both.
        let rows = vec![vec![1e-10, inf], vec![inf, 2e-10], vec![3e-10, 4e-10]];
        let edges = vec![GroupEdge {
            a: 0,
            b: 1,
            t_bin_s: vec![inf],
        }];
        let got = bottleneck_traces(1, 2, &rows, &edges, &[(0, 1), (0, 2), (1, 2)]);
        assert_eq!(got, vec![vec![inf], vec![3e-10], vec![4e-10]]);
        // With a group edge of 5e-10 the pair syncs through it, at its worst link.
        let edges = vec![GroupEdge {
            a: 0,
            b: 1,
            t_bin_s: vec![5e-10],
        }];
        let got = bottleneck_traces(1, 2, &rows, &edges, &[(0, 1)]);
        assert_eq!(got, vec![vec![5e-10]]);
    }
}
