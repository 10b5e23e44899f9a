//! The network time scale of skyclock, as a sans-IO library (issue 10; docs/timescale.md).
//!
//! Every node (a ground station or a satellite) has a clock with phase `x` (ps), frequency `y`
//! (ps/s, i.e. fractional frequency times 1e12) and drift `d` (ps/s^2) against the time scale.
//! [`Ensemble`] holds them all in one Kalman filter with a joint covariance:
//!
//! - **process noise** from each node's *declared* clock ([`ProcessNoise`], from power-law
//!   coefficients or Allan deviations; flicker FM approximated by white plus random-walk FM);
//! - **measurements**: each link estimate `delta = x_b - x_a` (B's clock minus A's, as
//!   docs/model.md section 1 defines it: `t_B = t_A + delta`) with its `sigma`;
//! - **holdover**: between sessions [`Ensemble::predict_to`] propagates, and a node's
//!   uncertainty grows by its `Q(tau)`;
//! - **the gauge** ([`Gauge`]): differences alone are observed, so the time scale is fixed by
//!   a convention: a named reference node, or the AT1-weighted mean of the clocks (default);
//! - **outputs**: [`Ensemble::offset_at`] (a node against the time scale),
//!   [`Ensemble::pair_at`] (any two nodes, gauge-invariant, with `sub_ns`);
//! - **consistency**: an innovation gate and a window-mean test per link flag a link that
//!   disagrees with the rest of the network and leave it out until it agrees again
//!   ([`ConsistencyParams`], [`Ensemble::links`]); [`Ensemble::closures`] gives every loop's
//!   closure residual.
//! - **the plan** ([`sessions::SessionBook`]): each link's planned sync sessions and its
//!   predicted visibility from the geometry service; estimates where the link cannot see its
//!   other end are refused, and sessions that end without a lock are counted as missed.
//!
//! The formulas, in short (units ps, ps/s, ps/s^2; docs/timescale.md has them all, with
//! sources):
//!
//! ```text
//! Phi(tau) = [[1, tau, tau^2/2], [0, 1, tau], [0, 0, 1]]
//! Q11 = q1 tau + q2 tau^3/3 + q3 tau^5/20, Q12 = q2 tau^2/2 + q3 tau^4/8, Q22 = q2 tau + q3 tau^3/3, ...
//! q1 = h0/2, q2 = 2 pi^2 h_-2 (times 1e24); flicker: dq1 = F tau0/2, dq2 = 3F/(2 tau0), F = 2 ln2 h_-1
//! gauge: T = I - 1 w^T, P <- T P T^T, G = T Q T^T; Reference: w = e_ref; Ensemble: w_i ~ 1/sigma_i^2(tau)
//! update: u = P h, S = h^T P h + R, x <- x + u nu / S, P <- P - u u^T / S   (h = e_xb - e_xa)
//! gate |nu|/sqrt(S) > 3.5; runs: |mean nu| / sqrt(h^T P h + R/n) > 5; window: |sum z|/sqrt(n) > 5
//! ```
//!
//! No I/O, no clocks: time is an argument (`t_s`, seconds), and the same calls give the same
//! numbers.

#![deny(missing_docs)]

mod closure;
mod consistency;
mod ensemble;
mod noise;
pub mod sessions;

pub use closure::{cycle_basis, Edge};
pub use consistency::ConsistencyParams;
pub use ensemble::{
    Ensemble, Gauge, LinkStatus, LoopClosure, NodeOffset, Outcome, PairOffset, UpdateReport,
    ANCHOR_MAX_S, FLUSH_EVERY, SUB_NS_PS,
};
pub use noise::{ClockPrior, ProcessNoise, FLICKER_TAU_MAX_S, FLICKER_TAU_MIN_S};

/// What can go wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnsembleError {
    /// A node id that was never registered.
    #[error("unknown node {0:?}")]
    UnknownNode(String),
    /// A node id registered twice.
    #[error("node {0:?} is already registered")]
    DuplicateNode(String),
    /// A link id never seen.
    #[error("unknown link {0:?}")]
    UnknownLink(String),
    /// A link whose estimate names other nodes than its first one.
    #[error("link {0:?} changed its nodes")]
    LinkNodesChanged(String),
    /// A link from a node to itself.
    #[error("link from node {0:?} to itself")]
    SameNode(String),
    /// A time before the filter's.
    #[error("time {t_s} s is before the filter's time {now_s} s")]
    OutOfOrder {
        /// The time asked for, s.
        t_s: f64,
        /// The filter's time, s.
        now_s: f64,
    },
    /// A time that is not finite.
    #[error("time {0} s is not finite")]
    InvalidTime(f64),
    /// An output asked for before the filter has a time.
    #[error("the filter has no time yet")]
    NoTime,
    /// A non-finite delta or a sigma that is not positive and finite.
    #[error("invalid estimate: delta {delta_ps} ps, sigma {sigma_ps} ps")]
    InvalidEstimate {
        /// The delta, ps.
        delta_ps: f64,
        /// The sigma, ps.
        sigma_ps: f64,
    },
    /// Nodes that no chain of estimates relates (to each other, or to the time scale).
    #[error("not connected: {0}")]
    NotConnected(String),
    /// Invalid noise coefficients or prior.
    #[error("invalid clock noise: {0}")]
    InvalidNoise(String),
    /// Invalid parameters.
    #[error("invalid parameters: {0}")]
    InvalidParams(String),
}
