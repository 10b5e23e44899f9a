//! Where the parties are: trajectories from the sky model, or fixed and linear geometry for lab
//! set-ups. ECI frame, m and m/s, times in s after the scenario epoch.

use nalgebra::Vector3;
use skyclock_sky::{Constellation, SatId, State, Station};

/// The trajectory of one party.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// A ground station on the rotating Earth.
    Station(Station),
    /// A satellite of a constellation.
    Satellite {
        /// The constellation.
        constellation: Constellation,
        /// Which satellite.
        id: SatId,
    },
    /// A party at rest, for lab links.
    Fixed {
        /// Position, m.
        pos_eci_m: [f64; 3],
    },
    /// A party in uniform motion, `r(t) = r0 + v t`.
    Linear {
        /// Position at t = 0, m.
        pos_eci_m: [f64; 3],
        /// Velocity, m/s.
        vel_eci_mps: [f64; 3],
    },
}

impl Motion {
    /// The party's state at `t_s`.
    pub fn state(&self, t_s: f64) -> State {
        match self {
            Motion::Station(s) => s.state(t_s),
            Motion::Satellite { constellation, id } => constellation.state(*id, t_s),
            Motion::Fixed { pos_eci_m } => State {
                pos_eci_m: Vector3::from(*pos_eci_m),
                vel_eci_mps: Vector3::zeros(),
            },
            Motion::Linear {
                pos_eci_m,
                vel_eci_mps,
            } => {
                let v = Vector3::from(*vel_eci_mps);
                State {
                    pos_eci_m: Vector3::from(*pos_eci_m) + v * t_s,
                    vel_eci_mps: v,
                }
            }
        }
    }
}
