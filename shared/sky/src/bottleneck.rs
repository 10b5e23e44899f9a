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

/// Bottleneck (minimax) path values between station pairs, per step, over a graph whose nodes
/// are the clock groups and the stations. Station `i` joins group `g` with weight
/// `rows[i][g][t]`; groups join each other through `edges`. Per step this is Kruskal's
/// algorithm: the weight at which two stations first fall into one component is the
/// bottleneck of the best path between them (a minimum spanning tree holds every minimax path).
pub(crate) fn bottleneck_traces(
    n: usize,
    ngroups: usize,
    rows: &[Vec<f32>],
    edges: &[GroupEdge],
    pairs: &[(usize, usize)],
) -> Vec<Vec<f32>> {
    let nst = rows.len();
    let chunk = 2048;
    let mut time_major = vec![f32::INFINITY; n * pairs.len()];
    time_major
        .par_chunks_mut(chunk * pairs.len().max(1))
        .enumerate()
        .for_each(|(ci, out)| {
            let mut list: Vec<(f32, usize, usize)> = Vec::new();
            let mut merged = vec![f32::INFINITY; nst * nst];
            let mut members: Vec<Vec<usize>> = Vec::new();
            for (j, out_t) in out.chunks_mut(pairs.len().max(1)).enumerate() {
                let t = ci * chunk + j;
                list.clear();
                for (s, r) in rows.iter().enumerate() {
                    for g in 0..ngroups {
                        let v = r[g * n + t];
                        if v.is_finite() {
                            list.push((v, ngroups + s, g));
                        }
                    }
                }
                for e in edges {
                    let v = e.t_bin_s[t];
                    if v.is_finite() {
                        list.push((v, e.a, e.b));
                    }
                }
                list.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
                let mut uf = UnionFind::new(ngroups + nst);
                members.clear();
                members.extend((0..ngroups + nst).map(|i| {
                    if i >= ngroups {
                        vec![i - ngroups]
                    } else {
                        Vec::new()
                    }
                }));
                merged.fill(f32::INFINITY);
                for &(w, x, y) in &list {
                    if let Some((root, gone)) = uf.union(x, y) {
                        let moved = std::mem::take(&mut members[gone]);
                        for &p in &moved {
                            for &q in &members[root] {
                                merged[p * nst + q] = w;
                                merged[q * nst + p] = w;
                            }
                        }
                        members[root].extend(moved);
                    }
                }
                for (o, &(a, b)) in out_t.iter_mut().zip(pairs) {
                    *o = merged[a * nst + b];
                }
            }
        });
    let mut out = vec![vec![0f32; n]; pairs.len()];
    for (t, row) in time_major.chunks(pairs.len().max(1)).enumerate() {
        for (p, v) in row.iter().enumerate() {
            out[p][t] = *v;
        }
    }
    out
}
