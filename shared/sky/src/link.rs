//! Link efficiency and precision (model.md sections 1 and 3).

use crate::constellation::{Constellation, SatId, State, Station};
use crate::geometry;
use crate::scenario::{Atmosphere, LinkParams, Scenario, SPEED_OF_LIGHT_MPS};

/// Rayleigh range of a Gaussian beam, `L_R = pi w0^2 / lambda`, m (model.md section 3).
pub fn rayleigh_range_m(waist_m: f64, wavelength_m: f64) -> f64 {
    std::f64::consts::PI * waist_m * waist_m / wavelength_m
}

/// Free-space diffraction efficiency (model.md section 3): a Gaussian beam of waist `w0` received
/// by a telescope of radius `r_rx` at distance `L`,
/// `w(L) = w0 sqrt(1 + (L / L_R)^2)`, `eta_fs = 1 - exp(-2 r_rx^2 / w(L)^2)`.
pub fn free_space_efficiency(
    waist_m: f64,
    rx_radius_m: f64,
    wavelength_m: f64,
    range_m: f64,
) -> f64 {
    Beam::new(waist_m, rx_radius_m, wavelength_m).efficiency(range_m)
}

/// A beam from one telescope to another, with its constants precomputed for the day loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beam {
    /// `2 r_rx^2 / w0^2`.
    aperture_ratio: f64,
    /// `1 / L_R^2`, 1/m^2.
    inv_rayleigh2: f64,
}

impl Beam {
    /// The beam of a transmitter of waist `waist_m` into a receiver of radius `rx_radius_m`.
    pub fn new(waist_m: f64, rx_radius_m: f64, wavelength_m: f64) -> Beam {
        let lr = rayleigh_range_m(waist_m, wavelength_m);
        Beam {
            aperture_ratio: 2.0 * rx_radius_m * rx_radius_m / (waist_m * waist_m),
            inv_rayleigh2: 1.0 / (lr * lr),
        }
    }

    /// `eta_fs` at range `range_m` (model.md section 3). `-expm1` keeps precision at long range,
    /// where the efficiency falls as 1/L^2.
    #[inline]
    pub fn efficiency(&self, range_m: f64) -> f64 {
        -(-self.aperture_ratio / (1.0 + range_m * range_m * self.inv_rayleigh2)).exp_m1()
    }
}

/// Atmospheric transmission of a ground link at zenith angle `acos(cos_zenith)`
/// (model.md section 3, Khatri et al. 2021: `eta_atm = eta_zen ^ sec(zenith)`).
#[inline]
pub fn atmosphere_transmission(atm: &Atmosphere, cos_zenith: f64) -> f64 {
    match *atm {
        Atmosphere::None => 1.0,
        Atmosphere::Khatri { eta_zenith } => eta_zenith.powf(1.0 / cos_zenith.max(1e-9)),
        Atmosphere::Flat { transmission } => transmission,
    }
}

/// Smear width of an uncompensated peak (model.md section 1, the paper's (paper2), from Haldar,
/// Agullo, Troupe arXiv:2306.08146): `t_bin = N_min |v_rad| / (c R eta)`, s.
#[inline]
pub fn t_bin_s(n_min: f64, range_rate_mps: f64, source_rate_hz: f64, eta: f64) -> f64 {
    n_min * range_rate_mps.abs() / (SPEED_OF_LIGHT_MPS * source_rate_hz * eta)
}

/// Precision `P = -log10(t_bin / 1 s)` (model.md section 1): 9 is 1 ns, 12 is 1 ps.
#[inline]
pub fn precision(t_bin_s: f64) -> f64 {
    -t_bin_s.log10()
}

/// The jitter floor `sqrt(sigma_A^2 + sigma_B^2) / sqrt(2 N_min)`, s (model.md section 1).
pub fn jitter_floor_s(sigma_a_ps: f64, sigma_b_ps: f64, n_min: f64) -> f64 {
    (sigma_a_ps * sigma_a_ps + sigma_b_ps * sigma_b_ps).sqrt() / (2.0 * n_min).sqrt() * 1e-12
}

/// What model.md section 3 says a link's sky model outputs: per-direction channel
/// transmissions T (no detectors in them) and each detector's kappa, kept separate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkState {
    /// Time, s, on the scenario's (true) time axis; B's tag time for the light times.
    pub t_s: f64,
    /// Whether the parties see each other.
    pub visible: bool,
    /// Distance |r_A - r_B|, m.
    pub range_m: f64,
    /// Rate of change of the distance, m/s (positive receding).
    pub range_rate_mps: f64,
    /// Exact one-way light time A to B, received at B at `t_s`, s.
    pub light_time_ab_s: f64,
    /// Exact one-way light time B to A, emitted at B at `t_s`, s.
    pub light_time_ba_s: f64,
    /// `(light_time_ab - light_time_ba) / 2`, s (model.md section 1).
    pub nonreciprocity_s: f64,
    /// Channel transmission for photons from A to B (diffraction x atmosphere), no detectors.
    pub transmission_ab: f64,
    /// Channel transmission for photons from B to A.
    pub transmission_ba: f64,
    /// Efficiency of A's local detector (its own photons).
    pub kappa_a_local: f64,
    /// Efficiency of A's remote detector (photons from B).
    pub kappa_a_remote: f64,
    /// Efficiency of B's local detector.
    pub kappa_b_local: f64,
    /// Efficiency of B's remote detector.
    pub kappa_b_remote: f64,
    /// Predicted precision bound `max(t_bin)` with the scenario's floor, s; infinite when not
    /// visible.
    pub t_bin_s: f64,
}

impl LinkState {
    /// Coincidence efficiency of pairs born at A, `kappa_A_local * T_AB * kappa_B_remote`.
    pub fn eta_ab(&self) -> f64 {
        self.kappa_a_local * self.transmission_ab * self.kappa_b_remote
    }

    /// Coincidence efficiency of pairs born at B, `kappa_B_local * T_BA * kappa_A_remote`.
    pub fn eta_ba(&self) -> f64 {
        self.kappa_b_local * self.transmission_ba * self.kappa_a_remote
    }

    /// The weaker direction, which bounds a two-way protocol (model.md section 3).
    pub fn eta(&self) -> f64 {
        self.eta_ab().min(self.eta_ba())
    }
}

/// The two ends of a link, as model.md section 1 orders them.
#[derive(Debug, Clone, PartialEq)]
pub enum Link {
    /// A is the ground station, B the satellite.
    Ground {
        /// Party A.
        station: Station,
        /// Party B.
        sat: SatId,
    },
    /// A is the satellite with the smaller (m, k), compared orbit first; B the other.
    Sat {
        /// Party A.
        a: SatId,
        /// Party B.
        b: SatId,
    },
}

impl Link {
    /// A satellite-to-satellite link with its parties ordered as model.md section 1 says.
    pub fn between_sats(x: SatId, y: SatId) -> Link {
        let (a, b) = if x <= y { (x, y) } else { (y, x) };
        Link::Sat { a, b }
    }

    /// A name for reports: `New York~0:3`, `0:3~1:3`.
    pub fn name(&self) -> String {
        match self {
            Link::Ground { station, sat } => format!("{}~{}", station.name, sat),
            Link::Sat { a, b } => format!("{a}~{b}"),
        }
    }
}

/// Precomputed constants for evaluating link precision fast (the day analysis' inner loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkModel {
    /// Beam for A to B.
    beam_ab: Beam,
    /// Beam for B to A.
    beam_ba: Beam,
    /// kappa_A_local * kappa_B_remote.
    kappa_ab: f64,
    /// kappa_B_local * kappa_A_remote.
    kappa_ba: f64,
    /// Atmosphere (ground links only).
    atmosphere: Atmosphere,
    /// `N_min / (c R)`, s^2/m.
    tbin_scale: f64,
    /// Floor squared, s^2.
    floor2_s2: f64,
    /// sin(minimum elevation) (ground links).
    sin_min_elevation: f64,
    /// R_E + clearance, m (satellite links).
    clearance_radius_m: f64,
    /// Whether this is a ground link.
    ground: bool,
}

impl LinkModel {
    /// The model of a ground link from a station to a satellite with telescope `sat_radius_m`.
    pub fn ground(s: &Scenario, sat_radius_m: f64) -> LinkModel {
        let l = &s.link;
        let floor = l.floor.map_or(0.0, |f| {
            jitter_floor_s(f.jitter_ground_ps, f.jitter_sat_ps, l.n_min)
        });
        LinkModel {
            beam_ab: Beam::new(l.ground_telescope_radius_m, sat_radius_m, l.wavelength_m),
            beam_ba: Beam::new(sat_radius_m, l.ground_telescope_radius_m, l.wavelength_m),
            kappa_ab: l.kappa_ground * l.kappa_sat,
            kappa_ba: l.kappa_sat * l.kappa_ground,
            atmosphere: l.atmosphere,
            tbin_scale: l.n_min / (SPEED_OF_LIGHT_MPS * l.source_rate_hz),
            floor2_s2: floor * floor,
            sin_min_elevation: l.min_elevation_deg.to_radians().sin(),
            clearance_radius_m: 0.0,
            ground: true,
        }
    }

    /// The model of a link between satellites with telescopes `a_radius_m` and `b_radius_m`.
    pub fn sat(s: &Scenario, a_radius_m: f64, b_radius_m: f64) -> LinkModel {
        let l = &s.link;
        let floor = l.floor.map_or(0.0, |f| {
            jitter_floor_s(f.jitter_sat_ps, f.jitter_sat_ps, l.n_min)
        });
        LinkModel {
            beam_ab: Beam::new(a_radius_m, b_radius_m, l.wavelength_m),
            beam_ba: Beam::new(b_radius_m, a_radius_m, l.wavelength_m),
            kappa_ab: l.kappa_sat * l.kappa_sat,
            kappa_ba: l.kappa_sat * l.kappa_sat,
            atmosphere: Atmosphere::None,
            tbin_scale: l.n_min / (SPEED_OF_LIGHT_MPS * l.source_rate_hz),
            floor2_s2: floor * floor,
            sin_min_elevation: 0.0,
            clearance_radius_m: s.earth.radius_m + l.sat_link_clearance_m,
            ground: false,
        }
    }

    /// Whether B is visible from A.
    #[inline]
    pub fn visible(&self, a: &State, b: &State) -> bool {
        if self.ground {
            // Cheap rejection first: below the horizon (r_sat - r_gs) . r_gs < 0.
            (b.pos_eci_m - a.pos_eci_m).dot(&a.pos_eci_m) >= 0.0
                && (self.sin_min_elevation == 0.0
                    || geometry::ground_visible(&b.pos_eci_m, &a.pos_eci_m, self.sin_min_elevation))
        } else {
            geometry::sat_visible(&a.pos_eci_m, &b.pos_eci_m, self.clearance_radius_m)
        }
    }

    /// Channel transmissions (T_AB, T_BA) at the given geometry.
    #[inline]
    pub fn transmissions(&self, a: &State, b: &State, range_m: f64) -> (f64, f64) {
        let atm = if self.ground && self.atmosphere != Atmosphere::None {
            let cz = geometry::cos_zenith(&b.pos_eci_m, &a.pos_eci_m);
            atmosphere_transmission(&self.atmosphere, cz)
        } else {
            1.0
        };
        (
            self.beam_ab.efficiency(range_m) * atm,
            self.beam_ba.efficiency(range_m) * atm,
        )
    }

    /// The floored t_bin, s, of the link between A and B at one instant; infinite when not
    /// visible. `t_bin = N_min |v_rad| / (c R min(eta_AB, eta_BA))`, combined in quadrature with
    /// the floor (model.md sections 1 and 3). A t_bin of exactly 0 (no floor, v_rad = 0) is a
    /// perfect link.
    #[inline]
    pub fn t_bin_s(&self, a: &State, b: &State) -> f64 {
        if !self.visible(a, b) {
            return f64::INFINITY;
        }
        let d = a.pos_eci_m - b.pos_eci_m;
        let range = d.norm();
        let v_rad = (a.vel_eci_mps - b.vel_eci_mps).dot(&d) / range;
        let (t_ab, t_ba) = self.transmissions(a, b, range);
        let eta = (self.kappa_ab * t_ab).min(self.kappa_ba * t_ba);
        let t = self.tbin_scale * v_rad.abs() / eta;
        if self.floor2_s2 > 0.0 {
            (t * t + self.floor2_s2).sqrt()
        } else {
            t
        }
    }
}

/// The full state of a link at time `t_s` (B's tag time), with exact light times.
pub fn link_state(s: &Scenario, c: &Constellation, link: &Link, t_s: f64) -> LinkState {
    let l: &LinkParams = &s.link;
    match link {
        Link::Ground { station, sat } => {
            let model = LinkModel::ground(s, c.telescope_m(*sat));
            let fa = |u: f64| station.state(u);
            let fb = |u: f64| c.state(*sat, u);
            build_state(
                t_s,
                &model,
                fa,
                fb,
                [l.kappa_ground, l.kappa_ground, l.kappa_sat, l.kappa_sat],
            )
        }
        Link::Sat { a, b } => {
            let model = LinkModel::sat(s, c.telescope_m(*a), c.telescope_m(*b));
            let fa = |u: f64| c.state(*a, u);
            let fb = |u: f64| c.state(*b, u);
            build_state(t_s, &model, fa, fb, [l.kappa_sat; 4])
        }
    }
}

fn build_state(
    t_s: f64,
    model: &LinkModel,
    fa: impl Fn(f64) -> State + Copy,
    fb: impl Fn(f64) -> State + Copy,
    kappas: [f64; 4],
) -> LinkState {
    let (a, b) = (fa(t_s), fb(t_s));
    let range_m = (a.pos_eci_m - b.pos_eci_m).norm();
    let (transmission_ab, transmission_ba) = model.transmissions(&a, &b, range_m);
    let ab = geometry::light_time_ab_s(fa, fb, t_s);
    let ba = geometry::light_time_ba_s(fa, fb, t_s);
    LinkState {
        t_s,
        visible: model.visible(&a, &b),
        range_m,
        range_rate_mps: geometry::range_rate_mps(&a, &b),
        light_time_ab_s: ab,
        light_time_ba_s: ba,
        nonreciprocity_s: 0.5 * (ab - ba),
        transmission_ab,
        transmission_ba,
        kappa_a_local: kappas[0],
        kappa_a_remote: kappas[1],
        kappa_b_local: kappas[2],
        kappa_b_remote: kappas[3],
        t_bin_s: model.t_bin_s(&a, &b),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_range_limit_of_free_space_efficiency() {
        let lambda = 810e-9;
        // Downlink: 10 cm waist into a 60 cm receiver -> about 1.
        let down = free_space_efficiency(0.10, 0.60, lambda, 1.0);
        assert!((down - (1.0 - (-72.0f64).exp())).abs() < 1e-12 && down > 0.999_999);
        // Uplink: 60 cm waist into a 10 cm receiver -> 1 - exp(-2/36) = 0.054.
        let up = free_space_efficiency(0.60, 0.10, lambda, 1.0);
        let limit = 1.0 - (-2.0f64 * 0.01 / 0.36).exp();
        assert!((up - limit).abs() < 1e-9, "{up}");
        assert!((up - 0.054).abs() < 0.0005, "{up}");
    }

    #[test]
    fn free_space_efficiency_falls_as_inverse_square_at_long_range() {
        let lambda = 810e-9;
        let lr = rayleigh_range_m(0.10, lambda);
        let e1 = free_space_efficiency(0.10, 0.10, lambda, 100.0 * lr);
        let e2 = free_space_efficiency(0.10, 0.10, lambda, 200.0 * lr);
        assert!((e1 / e2 - 4.0).abs() < 1e-3, "{}", e1 / e2);
        // And equals its far-field form 2 r^2 L_R^2 / (w0^2 L^2).
        let far = 2.0 * 0.01 / 0.01 / 1e4;
        assert!((e1 / far - 1.0).abs() < 1e-3);
    }

    #[test]
    fn khatri_atmosphere_is_eta_zen_at_zenith_and_squared_at_60_deg() {
        let atm = Atmosphere::Khatri { eta_zenith: 0.5 };
        assert!((atmosphere_transmission(&atm, 1.0) - 0.5).abs() < 1e-12);
        assert!((atmosphere_transmission(&atm, 0.5) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn precision_of_a_nanosecond_is_nine() {
        assert!((precision(1e-9) - 9.0).abs() < 1e-12);
        assert!((precision(1e-12) - 12.0).abs() < 1e-12);
    }

    #[test]
    fn t_bin_is_the_paper_formula() {
        // 10 * 1000 m/s / (c * 1e7 * 0.01) = 0.33356 ns.
        let t = t_bin_s(10.0, -1000.0, 1e7, 0.01);
        assert!((t - 10.0 * 1000.0 / (SPEED_OF_LIGHT_MPS * 1e5)).abs() < 1e-20);
        assert!((t - 3.3356e-10).abs() < 1e-14);
    }

    #[test]
    fn floor_is_jitter_over_sqrt_two_n_min() {
        // sqrt(350^2 + 350^2) / sqrt(20) = 110.68 ps.
        let f = jitter_floor_s(350.0, 350.0, 10.0);
        assert!((f - 110.68e-12).abs() < 0.01e-12, "{f}");
    }

    #[test]
    fn link_state_keeps_transmission_and_kappas_apart() {
        let s = Scenario::builtin("realistic").unwrap();
        let c = Constellation::new(&s);
        let station = Station::parse("New York", &s).unwrap();
        let link = Link::Ground {
            station,
            sat: SatId { orbit: 0, index: 3 },
        };
        // The closest visible instant of the day.
        let st = (0..86_400)
            .map(|t| link_state(&s, &c, &link, t as f64))
            .filter(|st| st.visible)
            .min_by(|x, y| x.range_m.total_cmp(&y.range_m))
            .unwrap();
        assert!(st.transmission_ab > 0.0 && st.transmission_ab < 1.0);
        assert!((st.eta_ab() - 0.25 * st.transmission_ab).abs() < 1e-15);
        // The uplink (60 cm beam into 10 cm) is the weaker direction.
        assert!(st.transmission_ab < st.transmission_ba);
        assert_eq!(st.eta(), st.eta_ab());
        let formula = t_bin_s(s.link.n_min, st.range_rate_mps, 1e7, st.eta());
        let floor = jitter_floor_s(350.0, 350.0, s.link.n_min);
        assert!((st.t_bin_s - (formula.powi(2) + floor.powi(2)).sqrt()).abs() < 1e-18);
    }
}
