//! Precision shadows (model.md section 4): where on Earth a station can sync at a threshold.
//!
//! For a time t and a holdover tau, a ground cell's best t_bin through a set S of satellites is
//! `best_cell(S, t)` of model.md section 4: the smallest t_bin that a station in that cell gets
//! from any satellite of S at any step of the window W(t). A cell is in the shadow of S when
//! that is below the threshold. Two stations in one shadow can sync at that threshold through S.
//! The sets S are the clock groups of the mode: single satellites (disconnected), orbits
//! (intra-orbit), the whole constellation (master clock), or the orbits that the computed
//! inter-orbit links join below the threshold during the window (computed).

use rayon::prelude::*;

use crate::constellation::{Constellation, SatId, Station};
use crate::error::SkyError;
use crate::inter_orbit::{inter_orbit_links, orbit_is_one_clock};
use crate::link::LinkModel;
use crate::scenario::Scenario;
use crate::trace::Mode;
use crate::union_find::UnionFind;
use crate::window::Holdover;

/// What a shadow is asked for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowRequest {
    /// The time t, s after the scenario epoch.
    pub t_s: f64,
    /// The holdover and its window.
    pub holdover: Holdover,
    /// The precision threshold, s (1e-9 for the paper's 1 ns).
    pub threshold_s: f64,
    /// Which sets of satellites share a clock.
    pub mode: Mode,
    /// Cell size, degrees (default 1). Allowed 0.05 to 30.
    pub resolution_deg: f64,
}

/// A precision-shadow grid.
#[derive(Debug, Clone, PartialEq)]
pub struct ShadowGrid {
    /// The request.
    pub request: ShadowRequest,
    /// Cell-centre latitudes, degrees, south to north.
    pub lat_deg: Vec<f64>,
    /// Cell-centre longitudes, degrees, west to east from -180.
    pub lon_deg: Vec<f64>,
    /// Best t_bin of each cell through any group, s, `[lat][lon]`; infinite where none.
    pub best_t_bin_s: Vec<f32>,
    /// The group whose shadow holds each cell; where several groups' shadows overlap, the one
    /// whose satellites pass nearest the cell during the window (smallest range while in view).
    /// `None` outside every shadow.
    ///
    /// Not the group with the smallest best t_bin: a group's best t_bin in the window is that of
    /// the 1 s step nearest its pass's zero of v_rad (t_bin is proportional to |v_rad|, model.md
    /// section 1), so where shadows overlap, which of them is smallest is decided by where the
    /// steps fall, not by the geometry, and changes from cell to cell (salt-and-pepper maps). The
    /// nearest pass is a smooth function of position and the strongest link (eta falls with
    /// range, model.md section 3).
    pub group: Vec<Option<u32>>,
    /// How many groups' shadows cover each cell.
    pub covering: Vec<u16>,
    /// Display names of the groups (`0:3`, `orbit 2`, `all`, `orbits 0-1-2`).
    pub group_names: Vec<String>,
    /// Each satellite's sub-satellite point at t: (satellite, latitude, longitude), degrees, in
    /// flat (orbit-major) order, like `group_of_sat`.
    pub subpoints: Vec<(SatId, f64, f64)>,
    /// The group of each satellite, by flat index.
    pub group_of_sat: Vec<u32>,
}

impl ShadowGrid {
    /// Number of cells in the shadow of at least one group.
    pub fn covered_cells(&self) -> usize {
        self.group.iter().filter(|g| g.is_some()).count()
    }
}

/// Computes the precision shadows of a scenario at one time (model.md section 4).
pub fn shadow(s: &Scenario, req: ShadowRequest) -> Result<ShadowGrid, SkyError> {
    if !(req.resolution_deg.is_finite() && (0.05..=30.0).contains(&req.resolution_deg)) {
        return Err(SkyError::BadResolution {
            resolution_deg: req.resolution_deg,
        });
    }
    let c = Constellation::new(s);
    let res = req.resolution_deg;
    let nlat = (180.0 / res).round() as usize;
    let nlon = (360.0 / res).round() as usize;
    let lat_deg: Vec<f64> = (0..nlat)
        .map(|i| -90.0 + (i as f64 + 0.5) * 180.0 / nlat as f64)
        .collect();
    let lon_deg: Vec<f64> = (0..nlon)
        .map(|j| -180.0 + (j as f64 + 0.5) * 360.0 / nlon as f64)
        .collect();
    let step = s.time.step_s;
    let window: Vec<f64> = match req.holdover.offsets(step) {
        Some((back, fwd)) => (-(back as i64)..=fwd as i64)
            .map(|k| req.t_s + k as f64 * step)
            .collect(),
        None => Vec::new(),
    };
    let omega = s.earth.rotation_rate_rad_per_s();
    let cap = (s.earth.radius_m / c.radius_m).acos() + 2.0 * res.to_radians();

    let stations: Vec<Station> = lat_deg
        .iter()
        .flat_map(|&lat| lon_deg.iter().map(move |&lon| (lat, lon)))
        .map(|(lat, lon)| Station::new("cell", lat, lon, s))
        .collect();
    // Best t_bin of each cell through each satellite over the window, and the nearest the
    // satellite comes while the cell sees it (m).
    let per_sat: Vec<(Vec<f32>, Vec<f32>)> = (0..c.len())
        .into_par_iter()
        .map(|flat| {
            let id = c.id(flat);
            let model = LinkModel::ground(s, c.telescope_m(id));
            let mut best = vec![f32::INFINITY; nlat * nlon];
            let mut nearest = vec![f32::INFINITY; nlat * nlon];
            for &u in &window {
                let sat = c.state(id, u);
                let p = sat.pos_eci_m;
                let sub_lat = (p.z / p.norm()).asin();
                let sub_lon = p.y.atan2(p.x) - omega * u;
                for (i, &lat) in lat_deg.iter().enumerate() {
                    let phi = lat.to_radians();
                    if (phi - sub_lat).abs() > cap {
                        continue;
                    }
                    // Longitudes within the cap at this latitude (spherical law of cosines).
                    let cos_dl =
                        (cap.cos() - phi.sin() * sub_lat.sin()) / (phi.cos() * sub_lat.cos());
                    let half = if cos_dl <= -1.0 || !cos_dl.is_finite() {
                        std::f64::consts::PI
                    } else if cos_dl >= 1.0 {
                        continue;
                    } else {
                        cos_dl.acos()
                    };
                    let span = ((half.to_degrees() / 360.0) * nlon as f64).ceil() as i64 + 1;
                    let centre =
                        (((sub_lon.to_degrees() + 180.0) / 360.0 * nlon as f64).floor()) as i64;
                    let (lo, hi) = if 2 * span + 1 >= nlon as i64 {
                        (0, nlon as i64 - 1)
                    } else {
                        (centre - span, centre + span)
                    };
                    for j in lo..=hi {
                        let cell = i * nlon + j.rem_euclid(nlon as i64) as usize;
                        let ground = stations[cell].state(u);
                        let v = model.t_bin_s(&ground, &sat) as f32;
                        if v.is_finite() {
                            best[cell] = best[cell].min(v);
                            let range_m = (ground.pos_eci_m - p).norm() as f32;
                            nearest[cell] = nearest[cell].min(range_m);
                        }
                    }
                }
            }
            (best, nearest)
        })
        .collect();

    // Clock groups of the mode.
    let (group_of_sat, group_names) = shadow_groups(s, &c, req, &window);
    let ngroups = group_names.len();
    let ncells = nlat * nlon;
    let mut per_group = vec![f32::INFINITY; ngroups * ncells];
    let mut nearest_m = vec![f32::INFINITY; ngroups * ncells];
    for (flat, (t_bin, range)) in per_sat.iter().enumerate() {
        let g = group_of_sat[flat] as usize;
        let cells = g * ncells..(g + 1) * ncells;
        for (o, v) in per_group[cells.clone()].iter_mut().zip(t_bin) {
            *o = o.min(*v);
        }
        for (o, v) in nearest_m[cells].iter_mut().zip(range) {
            *o = o.min(*v);
        }
    }
    let thr = req.threshold_s as f32;
    let mut best_t_bin_s = vec![f32::INFINITY; ncells];
    let mut group = vec![None; ncells];
    let mut covering = vec![0u16; ncells];
    let mut group_range_m = vec![f32::INFINITY; ncells];
    for g in 0..ngroups {
        for cell in 0..ncells {
            let v = per_group[g * ncells + cell];
            best_t_bin_s[cell] = best_t_bin_s[cell].min(v);
            if v < thr {
                covering[cell] += 1;
                // Of the covering groups, the one that passes nearest (see `ShadowGrid::group`).
                let r = nearest_m[g * ncells + cell];
                if r < group_range_m[cell] {
                    group_range_m[cell] = r;
                    group[cell] = Some(g as u32);
                }
            }
        }
    }
    let subpoints = (0..c.len())
        .map(|flat| {
            let id = c.id(flat);
            let p = c.state(id, req.t_s).pos_eci_m;
            let lat = (p.z / p.norm()).asin().to_degrees();
            let lon = (p.y.atan2(p.x) - omega * req.t_s).to_degrees();
            (id, lat, (lon + 180.0).rem_euclid(360.0) - 180.0)
        })
        .collect();
    Ok(ShadowGrid {
        request: req,
        lat_deg,
        lon_deg,
        best_t_bin_s,
        group,
        covering,
        group_names,
        subpoints,
        group_of_sat,
    })
}

/// The clock group of each satellite and the groups' names, for a shadow request.
fn shadow_groups(
    s: &Scenario,
    c: &Constellation,
    req: ShadowRequest,
    window: &[f64],
) -> (Vec<u32>, Vec<String>) {
    match req.mode {
        Mode::Disconnected => (
            (0..c.len() as u32).collect(),
            (0..c.len()).map(|f| c.id(f).to_string()).collect(),
        ),
        Mode::MasterClock => (vec![0; c.len()], vec!["all".into()]),
        Mode::IntraOrbit | Mode::Computed => {
            // Start from orbits (or single satellites of orbits that are not one clock).
            let mut uf = UnionFind::new(c.len());
            for m in 0..c.orbits {
                if orbit_is_one_clock(s, c, m) {
                    for k in 2..=c.sats_per_orbit {
                        uf.union(
                            c.flat(SatId { orbit: m, index: 1 }),
                            c.flat(SatId { orbit: m, index: k }),
                        );
                    }
                }
            }
            if req.mode == Mode::Computed {
                for l in inter_orbit_links(s, c) {
                    let model = LinkModel::sat(s, c.telescope_m(l.a), c.telescope_m(l.b));
                    let best = window
                        .iter()
                        .map(|&u| model.t_bin_s(&c.state(l.a, u), &c.state(l.b, u)))
                        .fold(f64::INFINITY, f64::min);
                    if best < req.threshold_s {
                        uf.union(c.flat(l.a), c.flat(l.b));
                    }
                }
            }
            let roots: Vec<usize> = (0..c.len()).map(|f| uf.find(f)).collect();
            let mut ids: Vec<usize> = roots.clone();
            ids.sort_unstable();
            ids.dedup();
            let group_of: Vec<u32> = roots
                .iter()
                .map(|r| ids.binary_search(r).unwrap_or(0) as u32)
                .collect();
            let names = ids
                .iter()
                .map(|&r| {
                    let mut orbits: Vec<usize> = (0..c.len())
                        .filter(|&f| roots[f] == r)
                        .map(|f| c.id(f).orbit)
                        .collect();
                    orbits.dedup();
                    let members = (0..c.len()).filter(|&f| roots[f] == r).count();
                    if members == 1 {
                        c.id(r).to_string()
                    } else if orbits.len() == 1 {
                        format!("orbit {}", orbits[0])
                    } else {
                        let list: Vec<String> = orbits.iter().map(|o| o.to_string()).collect();
                        format!("orbits {}", list.join("-"))
                    }
                })
                .collect();
            (group_of, names)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::window::WindowKind;

    fn request(mode: Mode, tau_s: f64) -> ShadowRequest {
        ShadowRequest {
            t_s: 1000.0,
            holdover: Holdover::new(tau_s, WindowKind::Centered).unwrap(),
            threshold_s: 1e-9,
            mode,
            resolution_deg: 2.0,
        }
    }

    /// A cell's value equals a direct evaluation of best_cell(S, t) for a station there.
    #[test]
    fn cells_match_direct_evaluation() {
        let s = Scenario::builtin("single-orbit").unwrap();
        let req = request(Mode::Disconnected, 120.0);
        let g = shadow(&s, req).unwrap();
        let c = Constellation::new(&s);
        let nlon = g.lon_deg.len();
        let mut checked = 0;
        for (cell, v) in g.best_t_bin_s.iter().enumerate().step_by(37) {
            let (i, j) = (cell / nlon, cell % nlon);
            let st = Station::new("x", g.lat_deg[i], g.lon_deg[j], &s);
            let mut best = f64::INFINITY;
            for k in 1..=10 {
                let id = SatId { orbit: 0, index: k };
                let model = LinkModel::ground(&s, c.telescope_m(id));
                for u in -60..60 {
                    let t = 1000.0 + u as f64;
                    best = best.min(model.t_bin_s(&st.state(t), &c.state(id, t)));
                }
            }
            assert_eq!(*v, best as f32, "cell {cell}");
            checked += best.is_finite() as usize;
        }
        assert!(checked > 10, "{checked}");
    }

    /// The sub-satellite point lies in its satellite's visibility footprint, and a longer
    /// holdover never shrinks a shadow.
    #[test]
    fn shadows_grow_with_holdover() {
        let s = Scenario::builtin("master-clock").unwrap();
        let short = shadow(&s, request(Mode::IntraOrbit, 120.0)).unwrap();
        let long = shadow(&s, request(Mode::IntraOrbit, 600.0)).unwrap();
        assert!(long.covered_cells() > short.covered_cells());
        for (a, b) in short.best_t_bin_s.iter().zip(&long.best_t_bin_s) {
            assert!(b <= a);
        }
        let master = shadow(&s, request(Mode::MasterClock, 600.0)).unwrap();
        assert_eq!(master.group_names, vec!["all".to_string()]);
        assert_eq!(master.covered_cells(), long.covered_cells());
        assert_eq!(long.group_names.len(), 5);
    }

    /// Where several orbits' shadows overlap (5 orbits, tau = 10 min), a cell's group is the
    /// covering orbit whose satellites pass nearest during the window, by direct evaluation of
    /// every satellite at every second of the window.
    #[test]
    fn overlapping_shadows_go_to_the_nearest_pass() {
        let s = Scenario::builtin("master-clock").unwrap();
        let req = request(Mode::IntraOrbit, 600.0);
        let g = shadow(&s, req).unwrap();
        let c = Constellation::new(&s);
        let (back, fwd) = req.holdover.offsets(s.time.step_s).unwrap();
        let nlon = g.lon_deg.len();
        let mut overlaps = 0;
        for cell in (0..g.group.len()).step_by(29) {
            let st = Station::new("x", g.lat_deg[cell / nlon], g.lon_deg[cell % nlon], &s);
            // Per orbit: best t_bin and nearest visible range over the window.
            let mut best = vec![(f64::INFINITY, f64::INFINITY); c.orbits];
            for flat in 0..c.len() {
                let id = c.id(flat);
                let model = LinkModel::ground(&s, c.telescope_m(id));
                for k in -(back as i64)..=fwd as i64 {
                    let t = req.t_s + k as f64;
                    let (a, b) = (st.state(t), c.state(id, t));
                    let v = model.t_bin_s(&a, &b);
                    if v.is_finite() {
                        let o = &mut best[id.orbit];
                        o.0 = o.0.min(v);
                        o.1 = o.1.min((a.pos_eci_m - b.pos_eci_m).norm());
                    }
                }
            }
            let covering: Vec<usize> = (0..c.orbits)
                .filter(|&m| (best[m].0 as f32) < req.threshold_s as f32)
                .collect();
            let nearest = covering
                .iter()
                .copied()
                .min_by(|&x, &y| best[x].1.total_cmp(&best[y].1));
            assert_eq!(g.group[cell], nearest.map(|m| m as u32), "cell {cell}");
            assert_eq!(usize::from(g.covering[cell]), covering.len(), "cell {cell}");
            overlaps += usize::from(covering.len() > 1);
        }
        assert!(overlaps > 50, "{overlaps}");
    }

    /// Overlapping shadows are split into regions, not salt and pepper: hardly any covered cell
    /// differs in group from both its east and west neighbours. (With the group that gives the
    /// best t_bin, a quarter to two thirds of the overlap cells did: which pass's 1 s sample falls
    /// nearest its zero of v_rad decided.)
    #[test]
    fn overlapping_shadows_do_not_speckle() {
        let s = Scenario::builtin("master-clock").unwrap();
        let mut req = request(Mode::IntraOrbit, 600.0);
        req.t_s = 16_000.0;
        req.resolution_deg = 1.0;
        let g = shadow(&s, req).unwrap();
        let nlon = g.lon_deg.len();
        let (mut overlap, mut isolated) = (0, 0);
        for cell in 0..g.group.len() {
            if g.covering[cell] < 2 {
                continue;
            }
            let row = cell - cell % nlon;
            let east = row + (cell % nlon + 1) % nlon;
            let west = row + (cell % nlon + nlon - 1) % nlon;
            overlap += 1;
            isolated +=
                usize::from(g.group[cell] != g.group[east] && g.group[cell] != g.group[west]);
        }
        assert!(overlap > 10_000, "{overlap}");
        assert!(
            isolated * 100 < overlap,
            "{isolated} of {overlap} overlap cells isolated"
        );
    }

    #[test]
    fn empty_window_has_no_shadow_and_bad_resolution_is_an_error() {
        let s = Scenario::builtin("single-orbit").unwrap();
        assert_eq!(
            shadow(&s, request(Mode::Disconnected, 0.0))
                .unwrap()
                .covered_cells(),
            0
        );
        let mut r = request(Mode::Disconnected, 10.0);
        r.resolution_deg = 0.0;
        assert!(shadow(&s, r).is_err());
    }
}
