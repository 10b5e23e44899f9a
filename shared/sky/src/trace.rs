//! Sync traces: a day of link precision, windowed by holdover and combined per mode
//! (model.md section 4).
//!
//! [`DayAnalysis::compute`] evaluates t_bin for every station-to-satellite link and every
//! inter-orbit conjugate link at every step of the time grid, once. Traces for any holdover and
//! any mode are then derived from those rows by sliding minima and per-second graph searches
//! (the `bottleneck` module). The inter-orbit links and their report are in [`crate::inter_orbit`].
//! Rows are `f32` seconds: 7 significant digits are far more than a precision figure needs.

use rayon::prelude::*;

use crate::bottleneck::{bottleneck_traces, GroupEdge};
use crate::constellation::{Constellation, SatId, Station};
use crate::inter_orbit::{inter_orbit_links, orbit_is_one_clock, InterOrbitLink};
use crate::link::LinkModel;
use crate::scenario::Scenario;
use crate::window::{sliding_min, sliding_min_segments, Holdover, Scratch, Segment};

/// The threshold of an "event", s: a second with pair t_bin below 1 ns (model.md section 5).
pub const EVENT_THRESHOLD_S: f64 = 1e-9;

/// How satellites share clocks (model.md section 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Satellites do not sync with each other: both stations use the same satellite.
    Disconnected,
    /// The satellites of one orbit share one clock (same-orbit links are exact, v_rad = 0).
    IntraOrbit,
    /// All orbits share one clock (the paper's Table 2 "connected" column).
    MasterClock,
    /// The master clock as a time-varying graph of computed inter-orbit links.
    Computed,
}

impl Mode {
    /// Every mode, in the order reports list them.
    pub const ALL: [Mode; 4] = [
        Mode::Disconnected,
        Mode::IntraOrbit,
        Mode::MasterClock,
        Mode::Computed,
    ];

    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Disconnected => "disconnected",
            Mode::IntraOrbit => "intra-orbit",
            Mode::MasterClock => "master-clock",
            Mode::Computed => "computed",
        }
    }

    /// Parses a mode name.
    pub fn parse(text: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == text)
    }
}

/// Receives progress, in work units, from long computations. Implemented by `()` (no progress).
pub trait Progress: Sync {
    /// `units` more units are done.
    fn add(&self, units: u64);
}

impl Progress for () {
    fn add(&self, _units: u64) {}
}

/// One day (or the scenario's grid) of raw link precision.
#[derive(Debug, Clone)]
pub struct DayAnalysis {
    /// The scenario.
    pub scenario: Scenario,
    /// Its constellation.
    pub constellation: Constellation,
    /// The stations analysed, in the order their rows are stored.
    pub stations: Vec<Station>,
    /// Number of grid steps.
    pub steps: usize,
    /// Grid step, s.
    pub step_s: f64,
    /// Raw t_bin, s, `[station][satellite][step]`.
    ground: Vec<f32>,
    /// Inter-orbit conjugate links.
    pub inter_orbit: Vec<InterOrbitLink>,
    /// Raw t_bin of each inter-orbit link, `[link][step]`.
    isl: Vec<f32>,
    /// For each orbit, whether its neighbouring satellites see each other, making the orbit one
    /// clock. Circular orbits make this time-independent.
    pub orbit_connected: Vec<bool>,
}

impl DayAnalysis {
    /// Work units [`DayAnalysis::compute`] reports to its progress: one per link row.
    pub fn work_units(scenario: &Scenario, stations: usize) -> u64 {
        let c = &scenario.constellation;
        let isl_orbits = if c.seam_links && c.orbits > 2 {
            c.orbits
        } else {
            c.orbits.saturating_sub(1)
        };
        (stations * c.sats_per_orbit * c.orbits + isl_orbits * c.sats_per_orbit) as u64
    }

    /// Evaluates every link of `stations` and the inter-orbit links on the scenario's grid.
    pub fn compute(scenario: &Scenario, stations: Vec<Station>, progress: &dyn Progress) -> Self {
        let c = Constellation::new(scenario);
        let grid = &scenario.time;
        let steps = grid.steps();
        let nsat = c.len();
        // sin/cos of w_s t and of Omega t on the grid; per-satellite and per-station angles are
        // then added by the angle-sum identities, with no trigonometry in the inner loop.
        let omega = scenario.earth.rotation_rate_rad_per_s();
        let sat_rot: Vec<(f64, f64)> = (0..steps)
            .map(|i| (c.rate_rad_per_s * grid.time_s(i)).sin_cos())
            .collect();
        let earth_rot: Vec<(f64, f64)> = (0..steps)
            .map(|i| (omega * grid.time_s(i)).sin_cos())
            .collect();

        let mut ground = vec![0f32; stations.len() * nsat * steps];
        ground
            .par_chunks_mut(steps.max(1))
            .enumerate()
            .for_each(|(row, out)| {
                let (st, sat) = (&stations[row / nsat], c.id(row % nsat));
                let model = LinkModel::ground(scenario, c.telescope_m(sat));
                let (sp0, cp0) = c.phase0_rad(sat).sin_cos();
                let (sl0, cl0) = st.lon_rad.sin_cos();
                // A satellite is above a station's horizon only within the Earth-centre angle
                // acos(R_E / r_sat) of it, and that angle changes by at most (w_s + Omega) per
                // second; far from it, the steps that cannot be visible are skipped. The result
                // is identical to evaluating every step.
                let cos_cap = st.radius_m / c.radius_m;
                let cap_rad = cos_cap.acos();
                let rate_rad_per_step = (c.rate_rad_per_s + omega.abs()) * grid.step_s;
                let norm = st.radius_m * c.radius_m;
                let mut i = 0;
                while i < steps {
                    let (sw, cw) = sat_rot[i];
                    let (se, ce) = earth_rot[i];
                    let b = c.state_at_angle(sat.orbit, sp0 * cw + cp0 * sw, cp0 * cw - sp0 * sw);
                    let a = st.state_at_angle(sl0 * ce + cl0 * se, cl0 * ce - sl0 * se);
                    let cos_angle = a.pos_eci_m.dot(&b.pos_eci_m) / norm;
                    if cos_angle < cos_cap {
                        let excess = cos_angle.clamp(-1.0, 1.0).acos() - cap_rad;
                        let more = if rate_rad_per_step > 0.0 {
                            ((excess * (1.0 - 1e-9) / rate_rad_per_step).ceil() as usize)
                                .saturating_sub(1)
                        } else {
                            steps
                        };
                        let end = (i + 1 + more).min(steps);
                        out[i..end].fill(f32::INFINITY);
                        i = end;
                        continue;
                    }
                    out[i] = model.t_bin_s(&a, &b) as f32;
                    i += 1;
                }
                progress.add(1);
            });

        let inter_orbit = inter_orbit_links(scenario, &c);
        let mut isl = vec![0f32; inter_orbit.len() * steps];
        isl.par_chunks_mut(steps.max(1))
            .zip(inter_orbit.par_iter())
            .for_each(|(out, l)| {
                let model = LinkModel::sat(scenario, c.telescope_m(l.a), c.telescope_m(l.b));
                let (sa, ca) = c.phase0_rad(l.a).sin_cos();
                let (sb, cb) = c.phase0_rad(l.b).sin_cos();
                for (i, o) in out.iter_mut().enumerate() {
                    let (sw, cw) = sat_rot[i];
                    let a = c.state_at_angle(l.a.orbit, sa * cw + ca * sw, ca * cw - sa * sw);
                    let b = c.state_at_angle(l.b.orbit, sb * cw + cb * sw, cb * cw - sb * sw);
                    *o = model.t_bin_s(&a, &b) as f32;
                }
                progress.add(1);
            });

        let orbit_connected = (0..c.orbits)
            .map(|m| orbit_is_one_clock(scenario, &c, m))
            .collect();

        DayAnalysis {
            scenario: scenario.clone(),
            constellation: c,
            stations,
            steps,
            step_s: grid.step_s,
            ground,
            inter_orbit,
            isl,
            orbit_connected,
        }
    }

    /// The raw t_bin row of a station (by index) and a satellite, s.
    pub fn ground_row(&self, station: usize, sat: SatId) -> &[f32] {
        let row = station * self.constellation.len() + self.constellation.flat(sat);
        &self.ground[row * self.steps..(row + 1) * self.steps]
    }

    /// The raw t_bin row of inter-orbit link `i`, s.
    pub fn isl_row(&self, i: usize) -> &[f32] {
        &self.isl[i * self.steps..(i + 1) * self.steps]
    }

    /// Index of a station by name (exact catalogue spelling).
    pub fn station_index(&self, name: &str) -> Option<usize> {
        self.stations.iter().position(|s| s.name == name)
    }

    /// The clock groups of a mode: for each satellite, the index of the clock it shares.
    fn groups(&self, mode: Mode) -> (usize, Vec<usize>) {
        let c = &self.constellation;
        match mode {
            Mode::Disconnected => (c.len(), (0..c.len()).collect()),
            Mode::MasterClock => (1, vec![0; c.len()]),
            Mode::IntraOrbit | Mode::Computed => {
                let mut next = 0;
                let mut out = vec![0; c.len()];
                for m in 0..c.orbits {
                    for k in 1..=c.sats_per_orbit {
                        out[c.flat(SatId { orbit: m, index: k })] = next;
                        if !self.orbit_connected[m] {
                            next += 1;
                        }
                    }
                    if self.orbit_connected[m] {
                        next += 1;
                    }
                }
                (next, out)
            }
        }
    }

    /// Windowed best t_bin of a station over each clock group: `best_X(g, t)` of model.md
    /// section 4, `[group][step]`. The minimum over satellites commutes with the window minimum,
    /// so each group row is reduced first and windowed once.
    fn station_group_rows(
        &self,
        station: usize,
        ngroups: usize,
        group_of: &[usize],
        back: usize,
        fwd: usize,
    ) -> Vec<f32> {
        let n = self.steps;
        let mut raw = vec![f32::INFINITY; ngroups * n];
        for (flat, &g) in group_of.iter().enumerate() {
            let row = self.ground_row(station, self.constellation.id(flat));
            for (o, v) in raw[g * n..(g + 1) * n].iter_mut().zip(row) {
                *o = o.min(*v);
            }
        }
        let mut out = vec![0f32; ngroups * n];
        let mut scratch = Scratch::default();
        for g in 0..ngroups {
            sliding_min(
                &raw[g * n..(g + 1) * n],
                back,
                fwd,
                &mut out[g * n..(g + 1) * n],
                &mut scratch,
            );
        }
        out
    }

    /// Pair t_bin traces, s, one row of `steps` per requested station pair (indices into
    /// [`DayAnalysis::stations`]). Infinite where the pair has no usable path; all infinite
    /// when the window is empty.
    pub fn pair_traces(
        &self,
        holdover: Holdover,
        mode: Mode,
        pairs: &[(usize, usize)],
        progress: &dyn Progress,
    ) -> Vec<Vec<f32>> {
        let n = self.steps;
        let Some((back, fwd)) = holdover.offsets(self.step_s) else {
            progress.add(pairs.len() as u64);
            return vec![vec![f32::INFINITY; n]; pairs.len()];
        };
        let mut used: Vec<usize> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
        used.sort_unstable();
        used.dedup();
        let (ngroups, group_of) = self.groups(mode);
        let rows: Vec<Vec<f32>> = if mode == Mode::Disconnected {
            Vec::new()
        } else {
            used.par_iter()
                .map(|&s| self.station_group_rows(s, ngroups, &group_of, back, fwd))
                .collect()
        };
        let slot = |s: usize| used.binary_search(&s).unwrap_or(0);
        let out = match mode {
            Mode::Disconnected => self.disconnected(pairs, back, fwd),
            Mode::IntraOrbit | Mode::MasterClock => pairs
                .par_iter()
                .map(|&(a, b)| {
                    let (ra, rb) = (&rows[slot(a)], &rows[slot(b)]);
                    let mut acc = vec![f32::INFINITY; n];
                    for g in 0..ngroups {
                        let (x, y) = (&ra[g * n..(g + 1) * n], &rb[g * n..(g + 1) * n]);
                        for ((o, u), v) in acc.iter_mut().zip(x).zip(y) {
                            *o = o.min(u.max(*v));
                        }
                    }
                    acc
                })
                .collect(),
            Mode::Computed => {
                let edges = self.group_edges(&group_of, back, fwd);
                let pairs_slots: Vec<(usize, usize)> =
                    pairs.iter().map(|&(a, b)| (slot(a), slot(b))).collect();
                bottleneck_traces(n, ngroups, &rows, &edges, &pairs_slots)
            }
        };
        progress.add(pairs.len() as u64);
        out
    }

    /// Disconnected mode: `min over s of max(best_GS1({s}, t), best_GS2({s}, t))`, one
    /// satellite at a time so that only one satellite's windowed rows are held.
    fn disconnected(&self, pairs: &[(usize, usize)], back: usize, fwd: usize) -> Vec<Vec<f32>> {
        let n = self.steps;
        let c = &self.constellation;
        let mut used: Vec<usize> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
        used.sort_unstable();
        used.dedup();
        let slot = |s: usize| used.binary_search(&s).unwrap_or(0);
        let fresh = || vec![vec![f32::INFINITY; n]; pairs.len()];
        (0..c.len())
            .into_par_iter()
            .fold(
                || (fresh(), Scratch::default()),
                |(mut acc, mut scratch), flat| {
                    let sat = c.id(flat);
                    let segs: Vec<Vec<Segment>> = used
                        .iter()
                        .map(|&s| {
                            sliding_min_segments(self.ground_row(s, sat), back, fwd, &mut scratch)
                        })
                        .collect();
                    for (o, &(a, b)) in acc.iter_mut().zip(pairs) {
                        let (sa, sb) = (&segs[slot(a)], &segs[slot(b)]);
                        // Both stations must see this satellite: walk the overlaps.
                        let (mut i, mut j) = (0, 0);
                        while i < sa.len() && j < sb.len() {
                            let (x, y) = (&sa[i], &sb[j]);
                            let (lo, hi) = (x.start.max(y.start), x.end().min(y.end()));
                            if lo < hi {
                                let xs = &x.values[lo - x.start..hi - x.start];
                                let ys = &y.values[lo - y.start..hi - y.start];
                                for ((o, u), v) in o[lo..hi].iter_mut().zip(xs).zip(ys) {
                                    *o = o.min(u.max(*v));
                                }
                            }
                            if x.end() <= y.end() {
                                i += 1;
                            } else {
                                j += 1;
                            }
                        }
                    }
                    (acc, scratch)
                },
            )
            .map(|(acc, _)| acc)
            .reduce(fresh, |mut x, y| {
                for (a, b) in x.iter_mut().zip(y) {
                    for (u, v) in a.iter_mut().zip(b) {
                        *u = u.min(v);
                    }
                }
                x
            })
    }

    /// Windowed edges between clock groups from the inter-orbit links: for each pair of groups
    /// the minimum over the links joining them (holdover bridges each link's gaps).
    fn group_edges(&self, group_of: &[usize], back: usize, fwd: usize) -> Vec<GroupEdge> {
        let n = self.steps;
        let c = &self.constellation;
        let mut edges: Vec<GroupEdge> = Vec::new();
        for (i, l) in self.inter_orbit.iter().enumerate() {
            let (ga, gb) = (group_of[c.flat(l.a)], group_of[c.flat(l.b)]);
            let (ga, gb) = (ga.min(gb), ga.max(gb));
            if ga == gb {
                continue;
            }
            let e = match edges.iter_mut().position(|e| e.a == ga && e.b == gb) {
                Some(p) => &mut edges[p],
                None => {
                    edges.push(GroupEdge {
                        a: ga,
                        b: gb,
                        t_bin_s: vec![f32::INFINITY; n],
                    });
                    let last = edges.len() - 1;
                    &mut edges[last]
                }
            };
            for (o, v) in e.t_bin_s.iter_mut().zip(self.isl_row(i)) {
                *o = o.min(*v);
            }
        }
        edges.par_iter_mut().for_each(|e| {
            let raw = std::mem::take(&mut e.t_bin_s);
            e.t_bin_s = vec![0.0; n];
            sliding_min(&raw, back, fwd, &mut e.t_bin_s, &mut Scratch::default());
        });
        edges
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::window::WindowKind;

    /// A day analysis of `cities` over the first `duration_s` of a built-in scenario.
    pub(crate) fn short_day(name: &str, duration_s: f64, cities: &[&str]) -> DayAnalysis {
        let mut s = Scenario::builtin(name).unwrap();
        s.time.duration_s = duration_s;
        let stations = cities
            .iter()
            .map(|c| Station::parse(c, &s).unwrap())
            .collect();
        DayAnalysis::compute(&s, stations, &())
    }

    #[test]
    fn empty_window_is_invisible() {
        let d = short_day("single-orbit", 3600.0, &["New York", "Montreal"]);
        let h = Holdover::new(0.0, WindowKind::Centered).unwrap();
        for m in Mode::ALL {
            let tr = d.pair_traces(h, m, &[(0, 1)], &());
            assert!(tr[0].iter().all(|v| v.is_infinite()));
        }
    }

    /// A pair's trace is the constellation's (model.md section 4): the same whether it is asked
    /// for alone or with other stations in the request, which are never relays.
    #[test]
    fn a_pair_alone_and_among_others_has_one_trace() {
        let cities = [
            "New York",
            "Madrid",
            "London",
            "Seattle",
            "Beijing",
            "Sydney",
            "Cape Town",
        ];
        let many = short_day("master-clock", 6.0 * 3600.0, &cities);
        let alone = short_day("master-clock", 6.0 * 3600.0, &cities[..2]);
        let h = Holdover::new(600.0, WindowKind::Centered).unwrap();
        let pairs: Vec<(usize, usize)> = (0..cities.len())
            .flat_map(|a| (a + 1..cities.len()).map(move |b| (a, b)))
            .collect();
        for m in Mode::ALL {
            let all = many.pair_traces(h, m, &pairs, &());
            let one = alone.pair_traces(h, m, &[(0, 1)], &());
            assert_eq!(all[0], one[0], "{m:?}");
            // New York - Madrid shares no orbit's shadow (model.md section 6), but syncs through
            // the constellation.
            let synced = one[0].iter().any(|v| v.is_finite());
            assert_eq!(
                synced,
                matches!(m, Mode::MasterClock | Mode::Computed),
                "{m:?}"
            );
        }
    }

    /// With every orbit one clock and perfect inter-orbit links, computed mode must equal the
    /// master clock; with no inter-orbit links it must equal intra-orbit. Checked against the
    /// brute-force forms of model.md section 4.
    #[test]
    fn modes_match_their_definitions() {
        let d = short_day("master-clock", 7200.0, &["New York", "Madrid", "Beijing"]);
        let h = Holdover::new(600.0, WindowKind::Centered).unwrap();
        let (back, fwd) = h.offsets(1.0).unwrap();
        let n = d.steps;
        let c = &d.constellation;
        let win = |row: &[f32]| {
            let mut o = vec![0.0; n];
            sliding_min(row, back, fwd, &mut o, &mut Scratch::default());
            o
        };
        let best = |st: usize, sats: &[SatId]| {
            let mut acc = vec![f32::INFINITY; n];
            for s in sats {
                for (a, v) in acc.iter_mut().zip(win(d.ground_row(st, *s))) {
                    *a = a.min(v);
                }
            }
            acc
        };
        let all: Vec<SatId> = (0..c.len()).map(|f| c.id(f)).collect();
        for &(a, b) in &[(0usize, 1usize), (0, 2)] {
            let disc = d.pair_traces(h, Mode::Disconnected, &[(a, b)], &());
            let intra = d.pair_traces(h, Mode::IntraOrbit, &[(a, b)], &());
            let master = d.pair_traces(h, Mode::MasterClock, &[(a, b)], &());
            let computed = d.pair_traces(h, Mode::Computed, &[(a, b)], &());
            let mut e_disc = vec![f32::INFINITY; n];
            for s in &all {
                let (x, y) = (best(a, &[*s]), best(b, &[*s]));
                for t in 0..n {
                    e_disc[t] = e_disc[t].min(x[t].max(y[t]));
                }
            }
            let mut e_intra = vec![f32::INFINITY; n];
            for m in 0..c.orbits {
                let sats: Vec<SatId> = (1..=c.sats_per_orbit)
                    .map(|k| SatId { orbit: m, index: k })
                    .collect();
                let (x, y) = (best(a, &sats), best(b, &sats));
                for t in 0..n {
                    e_intra[t] = e_intra[t].min(x[t].max(y[t]));
                }
            }
            let (x, y) = (best(a, &all), best(b, &all));
            let e_master: Vec<f32> = (0..n).map(|t| x[t].max(y[t])).collect();
            assert_eq!(disc[0], e_disc);
            assert_eq!(intra[0], e_intra);
            assert_eq!(master[0], e_master);
            for t in 0..n {
                // The computed master clock is bounded by the assumed one and by intra-orbit.
                assert!(computed[0][t] >= master[0][t]);
                assert!(computed[0][t] <= intra[0][t]);
            }
        }
    }
}
