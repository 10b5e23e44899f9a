//! SGP4 tabulated once and interpolated: a satellite's TEME states at nodes `step_s` apart,
//! and between them the cubic Hermite that matches position and velocity at both ends
//! (Burden and Faires, "Numerical Analysis", 9th ed., section 3.4). The error of a cubic
//! Hermite is `h^4 / 384 max|r''''|`; for a circular orbit `|r''''| = w^4 r`, so at 60 s in
//! LEO (w = 1.1e-3 rad/s, r = 6.9e6 m) about 0.3 m, far below any element set's error, at a
//! fraction of SGP4's cost per state (BENCHMARKS.md, "Real orbits").

use super::sgp4_sat::Sgp4Sat;
use super::tle::OrbitError;
use super::Epoch;

/// A satellite's TEME states at regular nodes, for fast states between them.
#[derive(Debug, Clone)]
pub struct TemeTable {
    /// The first node, UTC.
    pub start: Epoch,
    /// The node spacing, s.
    pub step_s: f64,
    /// Minutes from the element set's epoch to `start` (SGP4's time).
    start_minutes: f64,
    /// Position (m) and velocity (m/s) at each node, TEME.
    nodes: Vec<([f64; 3], [f64; 3])>,
}

impl TemeTable {
    /// Tabulates `sat` from `start` over `duration_s` (the last node at or past its end) at
    /// nodes `step_s` apart.
    pub fn new(
        sat: &Sgp4Sat,
        start: Epoch,
        duration_s: f64,
        step_s: f64,
    ) -> Result<Self, OrbitError> {
        if !(step_s > 0.0 && step_s <= 600.0) {
            return Err(OrbitError::OutOfRange {
                field: "table step (s)",
                value: step_s,
                allowed: "above 0, at most 600",
            });
        }
        if !(0.0..=366.0 * 86_400.0).contains(&duration_s) {
            return Err(OrbitError::OutOfRange {
                field: "table duration (s)",
                value: duration_s,
                allowed: "0 to a year",
            });
        }
        let start_minutes = (start - sat.epoch).to_seconds() / 60.0;
        let n = (duration_s / step_s).ceil() as usize + 1;
        let nodes = (0..n)
            .map(|k| {
                let (r, v) = sat.teme_at_minutes(start_minutes + k as f64 * step_s / 60.0)?;
                Ok((r.map(|x| x * 1e3), v.map(|x| x * 1e3)))
            })
            .collect::<Result<Vec<_>, OrbitError>>()?;
        Ok(TemeTable {
            start,
            step_s,
            start_minutes,
            nodes,
        })
    }

    /// Seconds the table covers after `start`.
    pub fn span_s(&self) -> f64 {
        (self.nodes.len() - 1) as f64 * self.step_s
    }

    /// SGP4's minutes since the element set's epoch at `t_s` after `start`.
    pub fn minutes_at(&self, t_s: f64) -> f64 {
        self.start_minutes + t_s / 60.0
    }

    /// The TEME position (m) and velocity (m/s) `t_s` after `start`, interpolated; `None`
    /// outside the table.
    pub fn state(&self, t_s: f64) -> Option<([f64; 3], [f64; 3])> {
        if !(0.0..=self.span_s()).contains(&t_s) {
            return None;
        }
        let x = t_s / self.step_s;
        let k = (x.floor() as usize).min(self.nodes.len() - 2);
        let s = x - k as f64;
        let h = self.step_s;
        let ((p0, v0), (p1, v1)) = (self.nodes[k], self.nodes[k + 1]);
        let (s2, s3) = (s * s, s * s * s);
        let (h00, h10, h01, h11) = (
            2.0 * s3 - 3.0 * s2 + 1.0,
            s3 - 2.0 * s2 + s,
            -2.0 * s3 + 3.0 * s2,
            s3 - s2,
        );
        let (d00, d10, d01, d11) = (
            6.0 * s2 - 6.0 * s,
            3.0 * s2 - 4.0 * s + 1.0,
            -6.0 * s2 + 6.0 * s,
            3.0 * s2 - 2.0 * s,
        );
        let mut r = [0.0; 3];
        let mut v = [0.0; 3];
        for i in 0..3 {
            r[i] = h00 * p0[i] + h10 * h * v0[i] + h01 * p1[i] + h11 * h * v1[i];
            v[i] = (d00 * p0[i] + d01 * p1[i]) / h + d10 * v0[i] + d11 * v1[i];
        }
        Some((r, v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::orbit::{parse_elements, Sgp4Mode};

    const ISS: &str = "1 25544U 98067A   14020.93268519  .00009878  00000-0  18200-3 0  5082
2 25544  51.6498 109.4756 0003572  55.9686 274.8005 15.49815350868473";

    /// The largest position (m) and velocity (m/s) errors over a day, between the nodes.
    fn worst(step_s: f64) -> (f64, f64) {
        let sat = Sgp4Sat::new(&parse_elements(ISS).unwrap()[0], Sgp4Mode::Afspc).unwrap();
        let t = TemeTable::new(&sat, sat.epoch, 86_400.0, step_s).unwrap();
        let (mut dr, mut dv) = (0f64, 0f64);
        let mut ts = 0.37;
        while ts < 86_400.0 {
            let (r, v) = t.state(ts).unwrap();
            let (rr, vv) = sat.teme_at_minutes(t.minutes_at(ts)).unwrap();
            for i in 0..3 {
                dr = dr.max((r[i] - rr[i] * 1e3).abs());
                dv = dv.max((v[i] - vv[i] * 1e3).abs());
            }
            ts += 7.3;
        }
        (dr, dv)
    }

    /// At 60 s the interpolation is within the Hermite bound (about 0.3 m) of SGP4 itself, at
    /// 600 s it is not (the bound there is about 3 km): the test can tell them apart.
    #[test]
    fn hermite_nodes_60_s_apart_follow_sgp4_within_the_bound() {
        let (dr, dv) = worst(60.0);
        eprintln!("60 s nodes: {dr:.3} m, {dv:.5} m/s");
        assert!(dr < 0.5 && dv < 0.05, "60 s: {dr} m, {dv} m/s");
        let (dr, _) = worst(600.0);
        assert!(dr > 100.0, "600 s: {dr} m");
        let sat = Sgp4Sat::new(&parse_elements(ISS).unwrap()[0], Sgp4Mode::Afspc).unwrap();
        let t = TemeTable::new(&sat, sat.epoch, 100.0, 60.0).unwrap();
        assert_eq!(t.span_s(), 120.0);
        assert!(t.state(-1.0).is_none() && t.state(121.0).is_none());
    }
}
