//! Link geometry: visibility, range, radial velocity and light times (model.md sections 1-2).

use nalgebra::Vector3;

use crate::constellation::State;
use crate::scenario::SPEED_OF_LIGHT_MPS;

/// Ground-to-satellite visibility (model.md section 2): the line of sight is within
/// `90 deg - min_elevation` of the station's zenith, `(r_sat - r_gs) . r_gs_hat >= L sin(el_min)`.
/// With `sin_min_elevation = 0` this is the paper's `(r_sat - r_gs) . r_gs >= 0`.
#[inline]
pub fn ground_visible(sat: &Vector3<f64>, gs: &Vector3<f64>, sin_min_elevation: f64) -> bool {
    let d = sat - gs;
    let up = d.dot(gs) / gs.norm();
    up >= 0.0 && up >= d.norm() * sin_min_elevation
}

/// Satellite-to-satellite visibility (model.md section 2): the segment between them stays
/// farther than `min_radius_m` (R_E + 10 km by default) from Earth's centre. For two satellites at
/// one altitude the closest point is the segment's midpoint, as model.md states; the general
/// closest point is used so that mixed altitudes work too.
#[inline]
pub fn sat_visible(a: &Vector3<f64>, b: &Vector3<f64>, min_radius_m: f64) -> bool {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 {
        (-a.dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * s).norm() > min_radius_m
}

/// Radial relative velocity, the rate of change of the distance, m/s (model.md section 2):
/// `v_rad = (v_A - v_B) . (r_A - r_B) / |r_A - r_B|`. Positive when the parties recede.
#[inline]
pub fn range_rate_mps(a: &State, b: &State) -> f64 {
    let d = a.pos_eci_m - b.pos_eci_m;
    (a.vel_eci_mps - b.vel_eci_mps).dot(&d) / d.norm()
}

/// Cosine of the zenith angle of a satellite seen from a ground station.
///
/// Model.md section 3 gives `cos(zenith) = h/L - (L^2 - h^2) / (2 R_E L)` for a station on the
/// sphere and a satellite at altitude h; this is the same quantity computed as
/// `(r_sat - r_gs) . r_gs_hat / L`, which holds for any satellite radius.
#[inline]
pub fn cos_zenith(sat: &Vector3<f64>, gs: &Vector3<f64>) -> f64 {
    let d = sat - gs;
    d.dot(gs) / (gs.norm() * d.norm())
}

/// Iterations of the light-time fixed point. Each gains a factor v/c ~ 3e-5, so 4 reach f64.
const LIGHT_TIME_ITERATIONS: usize = 4;

/// One-way light time A to B for a photon received by B at `s` (model.md section 1):
/// solves `c dt = |r_B(s) - r_A(s - dt)|` by fixed-point iteration. `a` and `b` return a
/// party's ECI state at a time, s.
pub fn light_time_ab_s(a: impl Fn(f64) -> State, b: impl Fn(f64) -> State, s: f64) -> f64 {
    let rb = b(s).pos_eci_m;
    let mut dt = (rb - a(s).pos_eci_m).norm() / SPEED_OF_LIGHT_MPS;
    for _ in 0..LIGHT_TIME_ITERATIONS {
        dt = (rb - a(s - dt).pos_eci_m).norm() / SPEED_OF_LIGHT_MPS;
    }
    dt
}

/// One-way light time B to A for a photon emitted by B at `s` (model.md section 1):
/// solves `c dt = |r_A(s + dt) - r_B(s)|`.
pub fn light_time_ba_s(a: impl Fn(f64) -> State, b: impl Fn(f64) -> State, s: f64) -> f64 {
    let rb = b(s).pos_eci_m;
    let mut dt = (a(s).pos_eci_m - rb).norm() / SPEED_OF_LIGHT_MPS;
    for _ in 0..LIGHT_TIME_ITERATIONS {
        dt = (a(s + dt).pos_eci_m - rb).norm() / SPEED_OF_LIGHT_MPS;
    }
    dt
}

/// The non-reciprocity `(dt_AB(s) - dt_BA(s)) / 2`, s, both light times referred to B's tag time
/// `s` (model.md section 1). The correlator subtracts it: `delta = (T_AB - T_BA)/2 - this`.
pub fn nonreciprocity_s(
    a: impl Fn(f64) -> State + Copy,
    b: impl Fn(f64) -> State + Copy,
    s: f64,
) -> f64 {
    0.5 * (light_time_ab_s(a, b, s) - light_time_ba_s(a, b, s))
}

/// First-order form of the non-reciprocity, `(r_B - r_A) . v_A / c^2`, s (model.md section 1).
pub fn nonreciprocity_first_order_s(a: &State, b: &State) -> f64 {
    (b.pos_eci_m - a.pos_eci_m).dot(&a.vel_eci_mps) / (SPEED_OF_LIGHT_MPS * SPEED_OF_LIGHT_MPS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::constellation::{Constellation, SatId, Station};
    use crate::scenario::Scenario;

    fn single() -> (Scenario, Constellation) {
        let s = Scenario::builtin("single-orbit").unwrap();
        let c = Constellation::new(&s);
        (s, c)
    }

    /// A station on the prime meridian of a non-rotating Earth lies under satellite 0:N's
    /// ground track; at culmination the range is the altitude and v_rad crosses zero.
    #[test]
    fn culmination_range_is_altitude_and_range_rate_crosses_zero() {
        let (mut s, _) = single();
        s.earth.rotation = crate::scenario::Rotation::None;
        let c = Constellation::new(&s);
        // Station at latitude 30 deg, longitude 0: in orbit 0's plane (th = 0).
        let st = Station::new("track", 30.0, 0.0, &s);
        let id = SatId {
            orbit: 0,
            index: 10,
        }; // phi0 = 2 pi
           // The satellite is overhead when its polar angle is 60 deg (colatitude of the station).
        let t_cul = (60f64.to_radians()) / c.rate_rad_per_s;
        let at = |t: f64| (c.state(id, t), st.state(t));
        let (sat, gs) = at(t_cul);
        let range = (sat.pos_eci_m - gs.pos_eci_m).norm();
        assert!((range - 500_000.0).abs() < 1e-3, "{range}");
        let v = |t: f64| {
            let (a, b) = at(t);
            range_rate_mps(&b, &a)
        };
        assert!(v(t_cul).abs() < 1e-6, "{}", v(t_cul));
        assert!(v(t_cul - 10.0) < 0.0 && v(t_cul + 10.0) > 0.0);
    }

    #[test]
    fn cos_zenith_matches_model_formula() {
        let (s, c) = single();
        let st = Station::parse("New York", &s).unwrap();
        let h = s.constellation.altitude_m;
        let re = s.earth.radius_m;
        for t in (0..6000).step_by(7) {
            let sat = c.state(SatId { orbit: 0, index: 4 }, t as f64).pos_eci_m;
            let gs = st.state(t as f64).pos_eci_m;
            if !ground_visible(&sat, &gs, 0.0) {
                continue;
            }
            let l = (sat - gs).norm();
            let formula = h / l - (l * l - h * h) / (2.0 * re * l);
            assert!((cos_zenith(&sat, &gs) - formula).abs() < 1e-9);
        }
    }

    /// The shadow angle: a satellite at 500 km is visible from the horizon up to the Earth-centre
    /// angle acos(R_E / (R_E + h)) = 21.99 deg, and not beyond.
    #[test]
    fn ground_visibility_ends_at_the_shadow_angle() {
        let re = 6_371_000.0;
        let r: f64 = re + 500_000.0;
        let limit = (re / r).acos();
        assert!((limit.to_degrees() - 21.993).abs() < 0.001);
        let gs = Vector3::new(re, 0.0, 0.0);
        let at = |ang: f64| Vector3::new(r * ang.cos(), 0.0, r * ang.sin());
        assert!(ground_visible(&at(limit - 1e-6), &gs, 0.0));
        assert!(!ground_visible(&at(limit + 1e-6), &gs, 0.0));
        // 30 deg minimum elevation shrinks the cap.
        assert!(!ground_visible(
            &at(limit - 1e-3),
            &gs,
            30f64.to_radians().sin()
        ));
    }

    /// model.md section 2: at 500 km, 9 equally spaced satellites per orbit keep every neighbour
    /// in view, and 8 do not.
    #[test]
    fn nine_satellites_per_orbit_keep_neighbours_in_view() {
        for (n, expected) in [(9usize, true), (8, false)] {
            let mut s = Scenario::default();
            s.constellation.sats_per_orbit = n;
            let c = Constellation::new(&s);
            let a = c.state(SatId { orbit: 0, index: 1 }, 0.0).pos_eci_m;
            let b = c.state(SatId { orbit: 0, index: 2 }, 0.0).pos_eci_m;
            let clearance = s.earth.radius_m + s.link.sat_link_clearance_m;
            assert_eq!(sat_visible(&a, &b, clearance), expected, "N = {n}");
        }
    }

    #[test]
    fn nonreciprocity_is_zero_at_zenith_on_the_ground_track() {
        // Rotating Earth; the station sits where the satellite's sub-point is at culmination:
        // r_B - r_A is then parallel to r_A, perpendicular to v_A = Omega z x r_A.
        let (s, c) = single();
        let id = SatId {
            orbit: 0,
            index: 10,
        };
        let t = 900.0;
        let sat = c.state(id, t).pos_eci_m;
        let omega = s.earth.rotation_rate_rad_per_s();
        let lat = (sat.z / sat.norm()).asin().to_degrees();
        let lon = (sat.y.atan2(sat.x) - omega * t).to_degrees();
        let st = Station::new("under", lat, lon, &s);
        let nr = nonreciprocity_s(|u| st.state(u), |u| c.state(id, u), t);
        assert!(nr.abs() < 1e-15, "{nr}");
    }

    #[test]
    fn nonreciprocity_matches_first_order_form() {
        let s = Scenario::builtin("master-clock").unwrap();
        let c = Constellation::new(&s);
        let st = Station::parse("New York", &s).unwrap();
        let mut checked = 0;
        for k in 1..=10 {
            let id = SatId { orbit: 2, index: k };
            for t in (0..86_400).step_by(97) {
                let t = t as f64;
                let (gs, sat) = (st.state(t), c.state(id, t));
                if !ground_visible(&sat.pos_eci_m, &gs.pos_eci_m, 0.0) {
                    continue;
                }
                let exact = nonreciprocity_s(|u| st.state(u), |u| c.state(id, u), t);
                let first = nonreciprocity_first_order_s(&gs, &sat);
                if first.abs() > 1e-11 {
                    assert!(((exact - first) / first).abs() < 0.01, "{exact} vs {first}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 50, "{checked}");
    }

    /// An independent light-time computation: bisection on the light-cone condition,
    /// for a satellite-to-satellite link where both parties move.
    #[test]
    fn light_times_match_bisection() {
        let s = Scenario::builtin("master-clock").unwrap();
        let c = Constellation::new(&s);
        let a = SatId { orbit: 0, index: 3 };
        let b = SatId { orbit: 1, index: 3 };
        let fa = |u: f64| c.state(a, u);
        let fb = |u: f64| c.state(b, u);
        let bisect = |f: &dyn Fn(f64) -> f64| {
            let (mut lo, mut hi) = (0.0, 0.1);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if f(mid) > 0.0 {
                    hi = mid
                } else {
                    lo = mid
                }
            }
            0.5 * (lo + hi)
        };
        for t in [100.0, 1234.5, 4000.0] {
            let rb = fb(t).pos_eci_m;
            let ab = bisect(&|dt| SPEED_OF_LIGHT_MPS * dt - (rb - fa(t - dt).pos_eci_m).norm());
            let ba = bisect(&|dt| SPEED_OF_LIGHT_MPS * dt - (fa(t + dt).pos_eci_m - rb).norm());
            assert!((light_time_ab_s(fa, fb, t) - ab).abs() < 1e-15);
            assert!((light_time_ba_s(fa, fb, t) - ba).abs() < 1e-15);
        }
    }
}
