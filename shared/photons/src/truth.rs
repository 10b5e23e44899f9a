//! The emulator's truth (issue 3, "The truth"): what the correlator should find, computed from
//! the same clocks and trajectories, and never part of a batch. Only tests and reports read it.

use skyclock_sky::geometry;
use skyclock_sky::scenario::{LightTime, SPEED_OF_LIGHT_MPS};

use crate::clock::Clock;
use crate::config::LinkConfig;

/// The truth at one of B's tag times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// B's clock reading it refers to, ps.
    pub b_time_ps: u64,
    /// True time there, s after the epoch.
    pub true_time_s: f64,
    /// Clock offset delta = c_B - c_A at that true instant, ps (model.md section 1).
    pub delta_ps: f64,
    /// Where c_AB peaks for photons B receives at `b_time_ps`, ps (with instrument delays).
    pub t_ab_ps: f64,
    /// Where c_BA peaks for photons B emits at `b_time_ps`, ps (with instrument delays).
    pub t_ba_ps: f64,
    /// One-way light time A to B, received at B then, ps.
    pub light_time_ab_ps: f64,
    /// One-way light time B to A, emitted at B then, ps.
    pub light_time_ba_ps: f64,
    /// `(light_time_ab - light_time_ba) / 2`, ps: what the correction subtracts.
    pub nonreciprocity_ps: f64,
    /// Half the instrument-delay difference that biases an uncalibrated delta,
    /// `((d_B_remote - d_A_local) - (d_A_remote - d_B_local)) / 2`, ps.
    pub delay_bias_ps: f64,
    /// Rate of change of the distance, m/s.
    pub range_rate_mps: f64,
}

/// The truth of a link at B's tag time `b_time_ps` (model.md section 1):
/// `T_AB = c_B(t) + dt_AB - c_A(t - dt_AB) + d_B_remote - d_A_local` and
/// `T_BA = dt_BA + c_A(t + dt_BA) - c_B(t) + d_A_remote - d_B_local`, with t B's true instant and
/// the light times of the configured model, so that
/// `delta = (T_AB - T_BA)/2 - nonreciprocity - delay_bias` up to the clocks' drift over a light
/// time.
pub fn truth_at(cfg: &LinkConfig, b_time_ps: u64) -> Truth {
    let ca = Clock::new(cfg.a.clock, cfg.a.node_seed);
    let cb = Clock::new(cfg.b.clock, cfg.b.node_seed);
    let t_ps = cb.true_time_of(b_time_ps as f64);
    let t_s = t_ps * 1e-12;
    let a = |u: f64| cfg.a.motion.state(u);
    let b = |u: f64| cfg.b.motion.state(u);
    let (ab_s, ba_s) = match cfg.light_time {
        LightTime::Exact => (
            geometry::light_time_ab_s(a, b, t_s),
            geometry::light_time_ba_s(a, b, t_s),
        ),
        LightTime::Reciprocal => {
            let l = (b(t_s).pos_eci_m - a(t_s).pos_eci_m).norm() / SPEED_OF_LIGHT_MPS;
            (l, l)
        }
    };
    let (ab, ba) = (ab_s * 1e12, ba_s * 1e12);
    let c_b = cb.correction_ps(t_ps);
    let t_ab =
        c_b + ab - ca.correction_ps(t_ps - ab) + cfg.b.remote.delay_ps - cfg.a.local.delay_ps;
    let t_ba =
        ba + ca.correction_ps(t_ps + ba) - c_b + cfg.a.remote.delay_ps - cfg.b.local.delay_ps;
    Truth {
        b_time_ps,
        true_time_s: t_s,
        delta_ps: c_b - ca.correction_ps(t_ps),
        t_ab_ps: t_ab,
        t_ba_ps: t_ba,
        light_time_ab_ps: ab,
        light_time_ba_ps: ba,
        nonreciprocity_ps: 0.5 * (ab - ba),
        delay_bias_ps: 0.5
            * ((cfg.b.remote.delay_ps - cfg.a.local.delay_ps)
                - (cfg.a.remote.delay_ps - cfg.b.local.delay_ps)),
        range_rate_mps: geometry::range_rate_mps(&a(t_s), &b(t_s)),
    }
}
