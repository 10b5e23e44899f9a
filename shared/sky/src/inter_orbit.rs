//! The inter-orbit conjugate links of the computed master clock (model.md section 4): which
//! satellites they join, whether an orbit is one clock, and how often the orbits are in sync.

use crate::constellation::{Constellation, SatId};
use crate::geometry;
use crate::scenario::Scenario;
use crate::trace::{DayAnalysis, EVENT_THRESHOLD_S};
use crate::union_find::UnionFind;
use crate::window::{sliding_min, Holdover, Scratch};

/// An inter-orbit conjugate link: satellites (m, k) and (m', k) of neighbouring orbits.
#[derive(Debug, Clone, PartialEq)]
pub struct InterOrbitLink {
    /// Party A (smaller orbit index).
    pub a: SatId,
    /// Party B.
    pub b: SatId,
    /// Whether this is the counter-rotating seam pair (N_orb - 1, 0).
    pub seam: bool,
}

impl DayAnalysis {
    /// How the orbits sync with each other in `computed` mode: per neighbouring-orbit edge, the
    /// raw sub-ns peaks of its conjugate links and their spacing, and with holdover, how often
    /// the edge and the whole constellation are in sync below [`EVENT_THRESHOLD_S`].
    pub fn inter_orbit_report(&self, holdover: Holdover) -> InterOrbitReport {
        let n = self.steps;
        let c = &self.constellation;
        let thr = EVENT_THRESHOLD_S as f32;
        let offsets = holdover.offsets(self.step_s);
        let mut edges = Vec::new();
        let mut orbit_edges: Vec<(usize, usize, Vec<f32>)> = Vec::new();
        let mut pairs: Vec<(usize, usize)> = self
            .inter_orbit
            .iter()
            .map(|l| (l.a.orbit, l.b.orbit))
            .collect();
        pairs.dedup();
        for (ma, mb) in pairs {
            let links: Vec<usize> = (0..self.inter_orbit.len())
                .filter(|&i| (self.inter_orbit[i].a.orbit, self.inter_orbit[i].b.orbit) == (ma, mb))
                .collect();
            let mut raw = vec![f32::INFINITY; n];
            let mut best_count = vec![0usize; c.sats_per_orbit];
            for (t, r) in raw.iter_mut().enumerate() {
                let mut best = (f32::INFINITY, None);
                for (j, &i) in links.iter().enumerate() {
                    let v = self.isl_row(i)[t];
                    if v < best.0 {
                        best = (v, Some(j));
                    }
                }
                *r = best.0;
                if let (true, Some(j)) = (best.0 < thr, best.1) {
                    best_count[j] += 1;
                }
            }
            let peaks = runs_below(&raw, thr);
            let spacing_min = if peaks.len() > 1 {
                Some(
                    (peaks[peaks.len() - 1].0 - peaks[0].0) as f64 * self.step_s
                        / 60.0
                        / (peaks.len() - 1) as f64,
                )
            } else {
                None
            };
            let sub_ns_steps = raw.iter().filter(|v| **v < thr).count();
            let windowed = match offsets {
                Some((b, f)) => {
                    let mut w = vec![0.0; n];
                    sliding_min(&raw, b, f, &mut w, &mut Scratch::default());
                    w
                }
                None => vec![f32::INFINITY; n],
            };
            let synced = windowed.iter().filter(|v| **v < thr).count();
            let busiest = best_count
                .iter()
                .enumerate()
                .max_by_key(|(_, n)| **n)
                .filter(|(_, n)| **n > 0)
                .map(|(j, _)| (self.inter_orbit[links[j]].a, self.inter_orbit[links[j]].b));
            edges.push(OrbitEdgeReport {
                orbits: (ma, mb),
                seam: self.inter_orbit[links[0]].seam,
                sub_ns_peaks: peaks.len(),
                mean_peak_spacing_min: spacing_min,
                sub_ns_fraction_pct: 100.0 * sub_ns_steps as f64 / n as f64,
                synced_fraction_pct: 100.0 * synced as f64 / n as f64,
                busiest_link: busiest,
            });
            orbit_edges.push((ma, mb, windowed));
        }
        // All orbits in sync: the orbit graph's sub-ns edges connect every orbit.
        let mut all = 0usize;
        for t in 0..n {
            let mut uf = UnionFind::new(c.orbits);
            for (a, b, w) in &orbit_edges {
                if w[t] < thr {
                    uf.union(*a, *b);
                }
            }
            if uf.components() == 1 {
                all += 1;
            }
        }
        InterOrbitReport {
            holdover_s: holdover.tau_s,
            edges,
            all_orbits_synced_pct: 100.0 * all as f64 / n as f64,
        }
    }
}

/// Maximal runs `(start, end_exclusive)` of samples below `thr`.
pub fn runs_below(x: &[f32], thr: f32) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, v) in x.iter().enumerate() {
        match (*v < thr, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, x.len()));
    }
    out
}

/// One neighbouring-orbit edge of the computed master clock.
#[derive(Debug, Clone, PartialEq)]
pub struct OrbitEdgeReport {
    /// The two orbits (m, m').
    pub orbits: (usize, usize),
    /// Whether this is the counter-rotating seam.
    pub seam: bool,
    /// Number of separate raw sub-ns peaks of the edge's best conjugate link.
    pub sub_ns_peaks: usize,
    /// Mean spacing between peak starts, minutes.
    pub mean_peak_spacing_min: Option<f64>,
    /// Share of the grid with a raw sub-ns link, %.
    pub sub_ns_fraction_pct: f64,
    /// Share of the grid where the edge is in sync with holdover, %.
    pub synced_fraction_pct: f64,
    /// The conjugate link that was the best sub-ns link most often.
    pub busiest_link: Option<(SatId, SatId)>,
}

/// How often the orbits are in sync, and through which links (computed mode).
#[derive(Debug, Clone, PartialEq)]
pub struct InterOrbitReport {
    /// The holdover, s.
    pub holdover_s: f64,
    /// One entry per neighbouring-orbit edge.
    pub edges: Vec<OrbitEdgeReport>,
    /// Share of the grid where every orbit is connected by in-sync edges, %.
    pub all_orbits_synced_pct: f64,
}

/// Whether the neighbouring satellites of orbit `m` see each other, which makes the orbit one
/// clock (same-orbit links are exact, v_rad = 0). Circular orbits make this time-independent.
pub(crate) fn orbit_is_one_clock(s: &Scenario, c: &Constellation, m: usize) -> bool {
    let n = c.sats_per_orbit;
    let clearance = s.earth.radius_m + s.link.sat_link_clearance_m;
    n == 1
        || (1..=n).all(|k| {
            let a = c.state(SatId { orbit: m, index: k }, 0.0).pos_eci_m;
            let b = c
                .state(
                    SatId {
                        orbit: m,
                        index: k % n + 1,
                    },
                    0.0,
                )
                .pos_eci_m;
            geometry::sat_visible(&a, &b, clearance)
        })
}

/// The conjugate links between neighbouring orbits m and m+1 (and the seam, if enabled).
pub(crate) fn inter_orbit_links(s: &Scenario, c: &Constellation) -> Vec<InterOrbitLink> {
    let mut out = Vec::new();
    let mut add = |ma: usize, mb: usize, seam: bool| {
        for k in 1..=c.sats_per_orbit {
            let (x, y) = (
                SatId {
                    orbit: ma,
                    index: k,
                },
                SatId {
                    orbit: mb,
                    index: k,
                },
            );
            let (a, b) = if x <= y { (x, y) } else { (y, x) };
            out.push(InterOrbitLink { a, b, seam });
        }
    };
    for m in 0..c.orbits.saturating_sub(1) {
        add(m, m + 1, false);
    }
    if s.constellation.seam_links && c.orbits > 2 {
        add(0, c.orbits - 1, true);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::tests::short_day;
    use crate::window::WindowKind;

    #[test]
    fn conjugate_links_peak_every_few_minutes() {
        let d = short_day("master-clock", 86_400.0, &["New York"]);
        let r = d.inter_orbit_report(Holdover::new(300.0, WindowKind::Centered).unwrap());
        assert_eq!(r.edges.len(), 4);
        for e in &r.edges {
            let spacing = e.mean_peak_spacing_min.unwrap();
            // The paper: sub-ns inter-orbit peaks about every 4.5 min.
            assert!((4.0..=5.0).contains(&spacing), "{:?}", e);
            assert!(e.synced_fraction_pct > 99.0, "{:?}", e);
        }
        assert!(
            r.all_orbits_synced_pct > 99.0,
            "{}",
            r.all_orbits_synced_pct
        );
    }
}
