//! The Kalman clock ensemble (docs/timescale.md).

use std::collections::{BTreeMap, HashMap};

use nalgebra::DMatrix;

use crate::closure::{cycle_basis, Edge};
use crate::consistency::{ConsistencyParams, Innovation, LinkRecord, ParallelVote, Verdict};
use crate::noise::{ClockPrior, ProcessNoise};
use crate::EnsembleError;

/// States per node: phase (ps), frequency (ps/s), drift (ps/s^2).
const STATES: usize = 3;

/// The covariance is projected onto its gauge again after this many predictions, to remove
/// rounding drift (the predictions and updates keep the gauge exactly in exact arithmetic).
const PROJECT_EVERY: u32 = 256;

/// The longest time over which the covariance's propagation is deferred, s.
pub const ANCHOR_MAX_S: f64 = 10.0;

/// Scalar downdates buffered before one sweep applies them all to the covariance.
pub const FLUSH_EVERY: usize = 16;

/// One sub-nanosecond: the threshold of [`PairOffset::sub_ns`], ps.
pub const SUB_NS_PS: f64 = 1000.0;

/// What the time scale is.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Gauge {
    /// The time scale is this node's clock: its phase, frequency and drift are zero by
    /// definition (steering to a named reference).
    Reference(String),
    /// The time scale is the weighted mean of the clocks (AT1-style): weights
    /// `w_i = (1 / sigma_i^2(tau)) / sum_j (1 / sigma_j^2(tau))` from each node's declared Allan
    /// variance at `tau_s`, with continuity (no step) when the membership changes.
    Ensemble {
        /// The averaging time at which the weights compare the clocks, s.
        tau_s: f64,
    },
}

impl Default for Gauge {
    /// The ensemble at 1000 s (docs/timescale.md argues for it).
    fn default() -> Self {
        Gauge::Ensemble { tau_s: 1000.0 }
    }
}

/// A node's offset from the time scale at one time.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct NodeOffset {
    /// The node.
    pub node: String,
    /// The time, s.
    pub t_s: f64,
    /// The node's clock minus the time scale, ps.
    pub offset_ps: f64,
    /// Its standard error, ps.
    pub sigma_ps: f64,
    /// The node's fractional frequency against the time scale, ps/s (1e-12).
    pub freq_ps_per_s: f64,
}

/// The offset between two nodes at one time.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PairOffset {
    /// Node A.
    pub node_a: String,
    /// Node B.
    pub node_b: String,
    /// The time, s.
    pub t_s: f64,
    /// B's clock minus A's (the sign of a link's delta with A and B so named), ps.
    pub offset_ps: f64,
    /// Its standard error from the full covariance, cross-covariance included, ps.
    pub sigma_ps: f64,
    /// `sigma_ps < 1000`.
    pub sub_ns: bool,
}

/// What became of one estimate.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Outcome {
    /// It joined two parts of the network that nothing else related; there is no redundancy,
    /// so it was applied untested.
    Bridged,
    /// Tested and applied.
    Applied,
    /// Tested, agreeing again: the link was re-admitted and the estimate applied.
    Readmitted,
    /// Beyond the gate; not applied.
    Rejected,
    /// Not applied; the link was flagged by this estimate, for this reason.
    Flagged(String),
    /// Not applied: the link is flagged.
    Excluded,
}

/// One estimate's result.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct UpdateReport {
    /// What was done.
    pub outcome: Outcome,
    /// The innovation `delta - (x_b - x_a)` before the update, ps (NaN when bridged).
    pub innovation_ps: f64,
    /// Its predicted standard deviation `sqrt(S)`, ps (NaN when bridged).
    pub innovation_sigma_ps: f64,
    /// Other links that this estimate's parallel links outvoted and that are flagged now:
    /// (link, reason). Empty but for the rare estimate that settles such a vote
    /// (docs/timescale.md, "Flagging").
    pub outvoted: Vec<(String, String)>,
}

/// A link's state for reports.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LinkStatus {
    /// The link.
    pub link: String,
    /// Its node A.
    pub node_a: String,
    /// Its node B.
    pub node_b: String,
    /// Why it is flagged, or `None` when it is admitted.
    pub flagged: Option<String>,
    /// The mean statistic `sum z / sqrt(len)` of its recent normalized innovations.
    pub mean_statistic: f64,
    /// The latest normalized innovation (NaN before the first tested estimate).
    pub last_z: f64,
    /// Estimates applied after a test.
    pub applied: u64,
    /// Estimates rejected by the gate or the mean test.
    pub rejected: u64,
    /// Estimates not applied because the link was flagged.
    pub excluded: u64,
    /// Estimates applied untested (bridging).
    pub bridged: u64,
}

/// The closure of one loop of the link graph.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LoopClosure {
    /// The loop's links in order, each with the sign its delta enters with (+1 from A to B).
    pub links: Vec<(String, i8)>,
    /// The common time the deltas were propagated to, s.
    pub t_s: f64,
    /// `sum(sign * delta)` around the loop: zero for consistent links, ps.
    pub residual_ps: f64,
    /// Its standard deviation, ps.
    pub sigma_ps: f64,
}

#[derive(Debug, Clone)]
struct Node {
    id: String,
    noise: ProcessNoise,
    prior: ClockPrior,
    /// The component's key (its smallest node index).
    comp: usize,
    /// The node's gauge weight in its component.
    weight: f64,
}

/// A set of nodes whose relative clocks the filter knows; cross-covariances with other
/// components are zero.
#[derive(Debug, Clone)]
struct Component {
    members: Vec<usize>,
    /// The gauge weights, aligned with `members`; they sum to 1.
    weights: Vec<f64>,
}

/// The network time scale: a Kalman filter over every node's phase, frequency and drift.
#[derive(Debug, Clone)]
pub struct Ensemble {
    gauge: Gauge,
    params: ConsistencyParams,
    nodes: Vec<Node>,
    node_index: HashMap<String, usize>,
    comps: BTreeMap<usize, Component>,
    /// The state, `3 * nodes` entries: phase ps, frequency ps/s, drift ps/s^2 per node.
    x: Vec<f64>,
    /// The covariance at `anchor_s`, in the gauge of each node's component. The covariance at
    /// the filter's time is `Phi(tau) P Phi(tau)^T + G(tau)`, `tau = t_s - anchor_s`, `G` the
    /// gauge's process noise; [`Ensemble::materialize`] makes it explicit.
    p: DMatrix<f64>,
    /// The filter's time (the state `x` is always propagated to it).
    t_s: Option<f64>,
    /// The time of `p`.
    anchor_s: f64,
    /// Downdates not yet applied to `p`: `v = u / sqrt(S)`, `p - v v^T` each.
    pending: Vec<Vec<f64>>,
    links: Vec<LinkRecord>,
    link_index: HashMap<String, usize>,
    predictions: u32,
}

impl Ensemble {
    /// An empty ensemble with this gauge and these consistency thresholds.
    pub fn new(gauge: Gauge, params: ConsistencyParams) -> Result<Ensemble, EnsembleError> {
        params.validate()?;
        if let Gauge::Ensemble { tau_s } = gauge {
            if !(tau_s.is_finite() && tau_s > 0.0) {
                return Err(EnsembleError::InvalidParams(format!(
                    "gauge tau_s = {tau_s}"
                )));
            }
        }
        Ok(Ensemble {
            gauge,
            params,
            nodes: Vec::new(),
            node_index: HashMap::new(),
            comps: BTreeMap::new(),
            x: Vec::new(),
            p: DMatrix::zeros(0, 0),
            t_s: None,
            anchor_s: 0.0,
            pending: Vec::new(),
            links: Vec::new(),
            link_index: HashMap::new(),
            predictions: 0,
        })
    }

    /// Registers a node with its declared clock. Its phase is unknown until a link relates it
    /// to the network.
    pub fn add_node(
        &mut self,
        id: &str,
        noise: ProcessNoise,
        prior: ClockPrior,
    ) -> Result<(), EnsembleError> {
        noise.validate()?;
        prior.validate()?;
        if self.node_index.contains_key(id) {
            return Err(EnsembleError::DuplicateNode(id.to_owned()));
        }
        self.flush();
        let i = self.nodes.len();
        self.nodes.push(Node {
            id: id.to_owned(),
            noise,
            prior,
            comp: i,
            weight: 1.0,
        });
        self.node_index.insert(id.to_owned(), i);
        self.comps.insert(
            i,
            Component {
                members: vec![i],
                weights: vec![1.0],
            },
        );
        self.x.extend([0.0; STATES]);
        let n = STATES * self.nodes.len();
        let p = std::mem::replace(&mut self.p, DMatrix::zeros(0, 0));
        self.p = p.resize(n, n, 0.0);
        Ok(())
    }

    /// The gauge.
    pub fn gauge(&self) -> &Gauge {
        &self.gauge
    }

    /// The filter's time, s (`None` before the first prediction or estimate).
    pub fn time_s(&self) -> Option<f64> {
        self.t_s
    }

    /// The registered nodes, in registration order.
    pub fn nodes(&self) -> impl Iterator<Item = &str> {
        self.nodes.iter().map(|n| n.id.as_str())
    }

    /// The covariance of the state at the filter's time (3 entries per node in registration
    /// order: phase ps, frequency ps/s, drift ps/s^2), in the gauge of each node's component.
    pub fn covariance(&self) -> DMatrix<f64> {
        let mut e = self.clone();
        e.materialize();
        e.p
    }

    /// Switches the gauge. Pair offsets do not change; offsets from the time scale do.
    pub fn set_gauge(&mut self, gauge: Gauge) -> Result<(), EnsembleError> {
        if let Gauge::Ensemble { tau_s } = gauge {
            if !(tau_s.is_finite() && tau_s > 0.0) {
                return Err(EnsembleError::InvalidParams(format!(
                    "gauge tau_s = {tau_s}"
                )));
            }
        }
        self.materialize();
        self.gauge = gauge;
        let keys: Vec<usize> = self.comps.keys().copied().collect();
        for k in keys {
            self.regauge(k);
        }
        Ok(())
    }

    fn index(&self, id: &str) -> Result<usize, EnsembleError> {
        self.node_index
            .get(id)
            .copied()
            .ok_or_else(|| EnsembleError::UnknownNode(id.to_owned()))
    }

    fn reference(&self) -> Option<usize> {
        match &self.gauge {
            Gauge::Reference(r) => self.node_index.get(r).copied(),
            Gauge::Ensemble { .. } => None,
        }
    }

    /// The gauge weights of a set of members.
    fn weights_for(&self, members: &[usize]) -> Vec<f64> {
        let mut w = vec![0.0; members.len()];
        match &self.gauge {
            Gauge::Reference(_) => {
                let pos = self
                    .reference()
                    .and_then(|r| members.iter().position(|&m| m == r))
                    .unwrap_or_else(|| {
                        // No reference here: the component's smallest node holds its gauge.
                        let min = members.iter().min().expect("a component has members");
                        members.iter().position(|m| m == min).expect("present")
                    });
                w[pos] = 1.0;
            }
            &Gauge::Ensemble { tau_s } => {
                let var: Vec<f64> = members
                    .iter()
                    .map(|&m| self.nodes[m].noise.avar_ps2_per_s2(tau_s))
                    .collect();
                let perfect = var.iter().filter(|&&v| v <= 0.0).count();
                if perfect > 0 {
                    for (wi, &v) in w.iter_mut().zip(&var) {
                        *wi = if v <= 0.0 { 1.0 / perfect as f64 } else { 0.0 };
                    }
                } else {
                    let total: f64 = var.iter().map(|v| 1.0 / v).sum();
                    for (wi, &v) in w.iter_mut().zip(&var) {
                        *wi = 1.0 / v / total;
                    }
                }
            }
        }
        w
    }

    /// Recomputes a component's weights and projects its covariance onto the gauge:
    /// `P <- T P T^T`, `T = I - 1 w^T` for each of phase, frequency and drift. The estimates keep
    /// their values (continuity), except that a reference node's state is made exactly zero.
    fn regauge(&mut self, key: usize) {
        self.materialize();
        let members = self.comps[&key].members.clone();
        let weights = self.weights_for(&members);
        for (&m, &w) in members.iter().zip(&weights) {
            self.nodes[m].weight = w;
        }
        let n = self.p.nrows();
        for s in 0..STATES {
            let idx: Vec<usize> = members.iter().map(|&m| STATES * m + s).collect();
            // v = P w_s, c = w^T P w.
            let mut v = vec![0.0; n];
            for (&j, &wj) in idx.iter().zip(&weights) {
                if wj != 0.0 {
                    let col = self.p.column(j);
                    for (vi, &pij) in v.iter_mut().zip(col.iter()) {
                        *vi += wj * pij;
                    }
                }
            }
            let c: f64 = idx.iter().zip(&weights).map(|(&j, &wj)| wj * v[j]).sum();
            let mut in_set = vec![false; n];
            for &j in &idx {
                in_set[j] = true;
            }
            let data = self.p.as_mut_slice();
            for j in 0..n {
                for i in 0..=j {
                    let (ii, ij) = (in_set[i], in_set[j]);
                    if !(ii || ij) {
                        continue;
                    }
                    let mut val = data[i + j * n];
                    if ij {
                        val -= v[i];
                    }
                    if ii {
                        val -= v[j];
                    }
                    if ii && ij {
                        val += c;
                    }
                    data[i + j * n] = val;
                    data[j + i * n] = val;
                }
            }
        }
        if let Some(r) = self.reference().filter(|r| members.contains(r)) {
            // The reference's rows are zero in exact arithmetic; make them so in floating point
            // (the projection leaves rounding there), so that its state stays exactly zero.
            for s in 0..STATES {
                self.p.row_mut(STATES * r + s).fill(0.0);
                self.p.column_mut(STATES * r + s).fill(0.0);
            }
            let anchor: Vec<f64> = self.x[STATES * r..STATES * r + STATES].to_vec();
            for &m in &members {
                for (xs, a) in self.x[STATES * m..STATES * m + STATES]
                    .iter_mut()
                    .zip(&anchor)
                {
                    *xs -= a;
                }
            }
        }
        self.comps
            .get_mut(&key)
            .expect("the component exists")
            .weights = weights;
    }

    /// Propagates every node to `t_s` (holdover): `x <- Phi x`, `P <- Phi P Phi^T + T Q T^T`.
    /// The covariance's propagation is deferred (estimates up to [`ANCHOR_MAX_S`] later are
    /// applied to the covariance of an earlier time, which is exact), so that estimates every
    /// 100 ms do not each pay for a full propagation.
    pub fn predict_to(&mut self, t_s: f64) -> Result<(), EnsembleError> {
        if !t_s.is_finite() {
            return Err(EnsembleError::InvalidTime(t_s));
        }
        let now = match self.t_s {
            None => {
                self.t_s = Some(t_s);
                self.anchor_s = t_s;
                return Ok(());
            }
            Some(now) => now,
        };
        if t_s < now {
            return Err(EnsembleError::OutOfOrder { t_s, now_s: now });
        }
        let tau = t_s - now;
        self.t_s = Some(t_s);
        if tau == 0.0 {
            return Ok(());
        }
        let (t1, t2) = (tau, tau * tau / 2.0);
        for node in self.x.chunks_exact_mut(STATES) {
            node[0] += t1 * node[1] + t2 * node[2];
            node[1] += t1 * node[2];
        }
        if t_s - self.anchor_s > ANCHOR_MAX_S {
            self.materialize();
        }
        Ok(())
    }

    /// Propagates the covariance to the filter's time.
    fn materialize(&mut self) {
        self.flush();
        let Some(now) = self.t_s else {
            return;
        };
        let tau = now - self.anchor_s;
        self.anchor_s = now;
        if tau == 0.0 {
            return;
        }
        let (t1, t2) = (tau, tau * tau / 2.0);
        let n = self.p.nrows();
        let nodes = n / STATES;
        let data = self.p.as_mut_slice();
        // P Phi^T: column operations, each column contiguous.
        for m in 0..nodes {
            let (cx, cy, cd) = (STATES * m * n, (STATES * m + 1) * n, (STATES * m + 2) * n);
            for i in 0..n {
                let (y, d) = (data[cy + i], data[cd + i]);
                data[cx + i] += t1 * y + t2 * d;
                data[cy + i] = y + t1 * d;
            }
        }
        // Phi (P Phi^T): row operations inside each column.
        for col in data.chunks_exact_mut(n) {
            for node in col.chunks_exact_mut(STATES) {
                node[0] += t1 * node[1] + t2 * node[2];
                node[1] += t1 * node[2];
            }
        }
        // Exact symmetry: the lower triangle from the upper one.
        for j in 0..n {
            for i in 0..j {
                data[j + i * n] = data[i + j * n];
            }
        }
        // + T Q T^T, block (a, b) = delta_ab Q_a - w_b Q_b - w_a Q_a + sum_l w_l^2 Q_l.
        for comp in self.comps.values() {
            let m = &comp.members;
            if m.len() == 1 {
                continue;
            }
            let w = &comp.weights;
            let qs: Vec<[[f64; 3]; 3]> = m
                .iter()
                .map(|&i| self.nodes[i].noise.q_matrix(tau))
                .collect();
            let mut qbar = [[0.0; 3]; 3];
            for (q, &wi) in qs.iter().zip(w) {
                for r in 0..3 {
                    for c in 0..3 {
                        qbar[r][c] += wi * wi * q[r][c];
                    }
                }
            }
            for a in 0..m.len() {
                for b in a..m.len() {
                    let (ra, cb) = (STATES * m[a], STATES * m[b]);
                    for r in 0..3 {
                        for c in 0..3 {
                            // A diagonal block: its upper triangle, mirrored.
                            if a == b && r > c {
                                continue;
                            }
                            let own = if a == b { qs[a][r][c] } else { 0.0 };
                            let add = own - w[b] * qs[b][r][c] - w[a] * qs[a][r][c] + qbar[r][c];
                            data[(ra + r) + (cb + c) * n] += add;
                            if a != b || r != c {
                                data[(cb + c) + (ra + r) * n] += add;
                            }
                        }
                    }
                }
            }
        }
        self.predictions += 1;
        if self.predictions.is_multiple_of(PROJECT_EVERY) {
            let keys: Vec<usize> = self.comps.keys().copied().collect();
            for k in keys {
                self.regauge(k);
            }
        }
    }

    /// Feeds one estimate of link `link_id` at `t_s` (the filter predicts to it first):
    /// `delta_ps = x_b - x_a` (B's clock minus A's, model.md section 1) with standard error
    /// `sigma_ps`. A link keeps the nodes of its first estimate.
    pub fn update(
        &mut self,
        link_id: &str,
        node_a: &str,
        node_b: &str,
        t_s: f64,
        delta_ps: f64,
        sigma_ps: f64,
    ) -> Result<UpdateReport, EnsembleError> {
        let a = self.index(node_a)?;
        let b = self.index(node_b)?;
        if a == b {
            return Err(EnsembleError::SameNode(node_a.to_owned()));
        }
        if !(delta_ps.is_finite() && sigma_ps.is_finite() && sigma_ps > 0.0) {
            return Err(EnsembleError::InvalidEstimate { delta_ps, sigma_ps });
        }
        let li = match self.link_index.get(link_id) {
            Some(&li) => {
                let l = &self.links[li];
                if (l.a, l.b) != (a, b) {
                    return Err(EnsembleError::LinkNodesChanged(link_id.to_owned()));
                }
                li
            }
            None => {
                self.links.push(LinkRecord::new(link_id, a, b));
                self.link_index
                    .insert(link_id.to_owned(), self.links.len() - 1);
                self.links.len() - 1
            }
        };
        self.predict_to(t_s)?;
        self.links[li].last = Some((t_s, delta_ps, sigma_ps));
        let r = sigma_ps * sigma_ps
            + self.nodes[a].noise.white_pm_ps.powi(2)
            + self.nodes[b].noise.white_pm_ps.powi(2);
        if self.nodes[a].comp != self.nodes[b].comp {
            self.bridge(a, b, delta_ps, r);
            self.links[li].bridged += 1;
            return Ok(UpdateReport {
                outcome: Outcome::Bridged,
                innovation_ps: f64::NAN,
                innovation_sigma_ps: f64::NAN,
                outvoted: Vec::new(),
            });
        }
        let (u, hph, nu) = self.innovation(a, b, delta_ps);
        let s = hph + r;
        let z = nu / s.sqrt();
        let others = self
            .links
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != li)
            .map(|(_, l)| l.stat.abs())
            .fold(0.0, f64::max);
        let innovation = Innovation {
            z,
            nu_ps: nu,
            hph_ps2: hph,
            r_ps2: r,
        };
        let (vote, agreeing) = self.parallel_vote(li, nu);
        let verdict = self.links[li].judge(&self.params, innovation, others, vote);
        let mut outvoted = Vec::new();
        let outcome = match verdict {
            Verdict::Apply => Outcome::Applied,
            Verdict::Readmit => Outcome::Readmitted,
            Verdict::Reject => Outcome::Rejected,
            Verdict::Flag(reason) => Outcome::Flagged(reason),
            Verdict::Excluded => Outcome::Excluded,
            Verdict::Outvoted => {
                let mean = self.links[li].run_mean_ps().unwrap_or(nu);
                for &k in &agreeing {
                    let reason = format!(
                        "outvoted: {} parallel links agree among themselves {:+.0} ps from the \
                         state that it agrees with",
                        vote.with_run + 1,
                        -mean * self.orientation(k, li)
                    );
                    self.links[k].flag_outvoted(reason.clone());
                    outvoted.push((self.links[k].id.clone(), reason));
                }
                // The state followed the outvoted links: free the pair's phase difference by
                // the disagreement (a covariance reset, as after a detected fault), so that the
                // estimate below moves it to where the majority is.
                self.inflate_phase_difference(a, b, mean * mean);
                Outcome::Applied
            }
        };
        let (u, s, nu) = if outvoted.is_empty() {
            (u, s, nu)
        } else {
            let (u, hph, nu) = self.innovation(a, b, delta_ps);
            (u, hph + r, nu)
        };
        if matches!(outcome, Outcome::Applied | Outcome::Readmitted) {
            self.apply(&u, s, nu);
        }
        Ok(UpdateReport {
            outcome,
            innovation_ps: nu,
            innovation_sigma_ps: s.sqrt(),
            outvoted,
        })
    }

    /// An estimate `delta_ps` of `x_b - x_a` against the state: `u = P h`, the state's share
    /// `h^T P h` of the innovation variance, and the innovation `nu`, ps.
    fn innovation(&self, a: usize, b: usize, delta_ps: f64) -> (Vec<f64>, f64, f64) {
        let (ia, ib) = (STATES * a, STATES * b);
        let u = self.p_times_phase_difference(a, b);
        let hph = u[ib] - u[ia];
        (u, hph, delta_ps - (self.x[ib] - self.x[ia]))
    }

    /// +1 when links `k` and `l` run between the same nodes in the same direction, -1 when
    /// reversed.
    fn orientation(&self, k: usize, l: usize) -> f64 {
        if self.links[k].a == self.links[l].a {
            1.0
        } else {
            -1.0
        }
    }

    /// The vote of link `li`'s parallel links (the other admitted links between its two nodes)
    /// on its run of rejections, `nu_ps` its latest innovation; and the parallel links that
    /// agree with the state.
    fn parallel_vote(&self, li: usize, nu_ps: f64) -> (ParallelVote, Vec<usize>) {
        let l = &self.links[li];
        let since = l
            .run_start_s()
            .or(l.last.map(|e| e.0))
            .unwrap_or(f64::NEG_INFINITY);
        let sign = l.run_mean_with(nu_ps).signum();
        let mut vote = ParallelVote::default();
        let mut agreeing = Vec::new();
        for (k, o) in self.links.iter().enumerate() {
            let parallel = (o.a, o.b) == (l.a, l.b) || (o.a, o.b) == (l.b, l.a);
            if k == li || !parallel || o.flagged.is_some() {
                continue;
            }
            if let Some(m) = o.run_mean_ps() {
                if (m * self.orientation(k, li)).signum() == sign {
                    vote.with_run += 1;
                }
            } else if o.agrees_since(since) {
                vote.with_state += 1;
                agreeing.push(k);
            }
        }
        (vote, agreeing)
    }

    /// Adds `var_ps2` to the variance of the phase difference of nodes `a` and `b` (to the
    /// phase of whichever is not the gauge's reference).
    fn inflate_phase_difference(&mut self, a: usize, b: usize, var_ps2: f64) {
        self.materialize();
        let node = if self.reference() == Some(b) { a } else { b };
        let i = STATES * node;
        self.p[(i, i)] += var_ps2;
        self.regauge(self.nodes[node].comp);
    }

    /// `u = P(t) h` for `h = e_b - e_a` on the phases, from the covariance at the anchor:
    /// `P(t) h = Phi P Phi^T h + G h`, where `Phi^T h` has six nonzero entries and `G h` is
    /// `Q_b e_x - Q_a e_x - 1 (w_b Q_b - w_a Q_a) e_x` over the component.
    fn p_times_phase_difference(&self, a: usize, b: usize) -> Vec<f64> {
        let n = self.p.nrows();
        let tau = self.t_s.expect("the filter has a time") - self.anchor_s;
        let ph = [1.0, tau, tau * tau / 2.0];
        let data = self.p.as_slice();
        let mut u = vec![0.0; n];
        for (s, &f) in ph.iter().enumerate() {
            if f == 0.0 {
                continue;
            }
            let (cb, ca) = ((STATES * b + s) * n, (STATES * a + s) * n);
            for (i, ui) in u.iter_mut().enumerate() {
                *ui += f * (data[cb + i] - data[ca + i]);
            }
        }
        for v in &self.pending {
            let dot: f64 = (0..STATES)
                .map(|s| ph[s] * (v[STATES * b + s] - v[STATES * a + s]))
                .sum();
            if dot != 0.0 {
                for (ui, &vi) in u.iter_mut().zip(v) {
                    *ui -= dot * vi;
                }
            }
        }
        if tau == 0.0 {
            return u;
        }
        for node in u.chunks_exact_mut(STATES) {
            node[0] += ph[1] * node[1] + ph[2] * node[2];
            node[1] += ph[1] * node[2];
        }
        let qa = self.nodes[a].noise.q_matrix(tau);
        let qb = self.nodes[b].noise.q_matrix(tau);
        let (wa, wb) = (self.nodes[a].weight, self.nodes[b].weight);
        let common: Vec<f64> = (0..STATES).map(|r| wb * qb[r][0] - wa * qa[r][0]).collect();
        for &m in &self.comps[&self.nodes[a].comp].members {
            for (ui, c) in u[STATES * m..STATES * m + STATES].iter_mut().zip(&common) {
                *ui -= c;
            }
        }
        for r in 0..STATES {
            u[STATES * b + r] += qb[r][0];
            u[STATES * a + r] -= qa[r][0];
        }
        u
    }

    /// The scalar update `x <- x + K nu`, `P <- P - u u^T / S` with `u = P h`, `K = u / S`,
    /// `S = h^T P h + R`. (The Joseph form `(I - K h^T) P (I - K h^T)^T + K R K^T` expands to
    /// exactly this for the optimal gain; see docs/timescale.md.) The covariance is held at the
    /// anchor, so the downdate is applied there with `u` carried back by `Phi(-tau)` (exact:
    /// `Phi` is invertible and the process noise in between does not depend on the estimate),
    /// and buffered as `v = u / sqrt(S)`: up to [`FLUSH_EVERY`] downdates are applied in one
    /// sweep over `P`.
    fn apply(&mut self, u_now: &[f64], s: f64, nu: f64) {
        for (xi, ui) in self.x.iter_mut().zip(u_now) {
            *xi += ui / s * nu;
        }
        let tau = self.t_s.expect("the filter has a time") - self.anchor_s;
        let mut u = u_now.to_vec();
        if tau != 0.0 {
            let t2 = tau * tau / 2.0;
            for node in u.chunks_exact_mut(STATES) {
                node[0] += -tau * node[1] + t2 * node[2];
                node[1] -= tau * node[2];
            }
        }
        let scale = 1.0 / s.sqrt();
        for ui in &mut u {
            *ui *= scale;
        }
        self.pending.push(u);
        if self.pending.len() >= FLUSH_EVERY {
            self.flush();
        }
    }

    /// Applies the buffered downdates `P_ij -= sum_m v_m,i v_m,j` on the upper triangle, each
    /// column swept while it sits in the cache, then mirrors it: `P` stays exactly symmetric.
    fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let n = self.p.nrows();
        let data = self.p.as_mut_slice();
        for (j, col) in data.chunks_exact_mut(n).enumerate() {
            let upper = &mut col[..=j];
            // Four downdates per sweep, in buffer order (each entry's result is the same as one
            // sweep per downdate), so the column is loaded and stored a quarter as often.
            let mut quads = self.pending.chunks_exact(4);
            for q in &mut quads {
                let (v0, v1, v2, v3) = (&q[0][..=j], &q[1][..=j], &q[2][..=j], &q[3][..=j]);
                let (a0, a1, a2, a3) = (v0[j], v1[j], v2[j], v3[j]);
                let vs = v0.iter().zip(v1).zip(v2).zip(v3);
                for (p, (((&x0, &x1), &x2), &x3)) in upper.iter_mut().zip(vs) {
                    *p = *p - x0 * a0 - x1 * a1 - x2 * a2 - x3 * a3;
                }
            }
            for v in quads.remainder() {
                let vj = v[j];
                for (p, &vi) in upper.iter_mut().zip(v) {
                    *p -= vi * vj;
                }
            }
        }
        for j in 0..n {
            for i in 0..j {
                data[j + i * n] = data[i + j * n];
            }
        }
        self.pending.clear();
    }

    /// Joins the components of `a` and `b` with `delta = x_b - x_a` of variance `r`. The phase
    /// offset between the two components is diffuse (unknown until now), so the estimate sets
    /// it exactly. Their frequency and drift offsets are unknown within the declared priors of
    /// the two endpoints: `y_q - y_p ~ N(0, v_p + v_q)`. Both are stated as differences, so the
    /// result does not depend on the gauge.
    fn bridge(&mut self, a: usize, b: usize, delta_ps: f64, r: f64) {
        self.materialize();
        let (ka, kb) = (self.nodes[a].comp, self.nodes[b].comp);
        let reference = self.reference();
        let holds_ref = |k: usize| reference.is_some_and(|r| self.comps[&k].members.contains(&r));
        let shift_b = if holds_ref(ka) {
            true
        } else if holds_ref(kb) {
            false
        } else {
            let (la, lb) = (self.comps[&ka].members.len(), self.comps[&kb].members.len());
            la > lb || (la == lb && ka < kb)
        };
        // Fixed endpoint p, shifted endpoint q: x_q - x_p = sign * delta.
        let (p_node, q_node, sign, kq) = if shift_b {
            (a, b, 1.0, kb)
        } else {
            (b, a, -1.0, ka)
        };
        let shifted: Vec<usize> = self.comps[&kq].members.clone();
        let (pp, pq) = (&self.nodes[p_node].prior, &self.nodes[q_node].prior);
        let vf = pp.freq_var_ps2_per_s2() + pq.freq_var_ps2_per_s2();
        let vd = pp.drift_var_ps2_per_s4() + pq.drift_var_ps2_per_s4();
        self.shift(&shifted, 2, p_node, q_node, 0.0, vd);
        self.shift(&shifted, 1, p_node, q_node, 0.0, vf);
        self.shift(&shifted, 0, p_node, q_node, sign * delta_ps, r);
        // Merge the components.
        let gone = self
            .comps
            .remove(&kq)
            .expect("the shifted component exists");
        let kfix = if kq == ka { kb } else { ka };
        let mut kept = self
            .comps
            .remove(&kfix)
            .expect("the fixed component exists");
        kept.members.extend(gone.members);
        let key = *kept.members.iter().min().expect("members");
        for &m in &kept.members {
            self.nodes[m].comp = key;
        }
        self.comps.insert(key, kept);
        self.regauge(key);
    }

    /// Moves state `s` of every node in `shifted` (q's component) by one common amount, so that
    /// afterwards `x_q - x_p = value + v` with `v ~ N(0, var)` independent of everything:
    /// `x_j <- x_j + (x_p - x_q) + value + v`, i.e. `P <- T P T^T + var e e^T` with
    /// `T = I + e (e_p - e_q)^T`, `e` the indicator of state `s` of the shifted nodes.
    fn shift(
        &mut self,
        shifted: &[usize],
        s: usize,
        p_node: usize,
        q_node: usize,
        value: f64,
        var: f64,
    ) {
        let n = self.p.nrows();
        let (ip, iq) = (STATES * p_node + s, STATES * q_node + s);
        let amount = self.x[ip] - self.x[iq] + value;
        for &j in shifted {
            self.x[STATES * j + s] += amount;
        }
        let g: Vec<f64> = {
            let data = self.p.as_slice();
            (0..n)
                .map(|i| data[i + ip * n] - data[i + iq * n])
                .collect()
        };
        let gamma = g[ip] - g[iq];
        let mut in_e = vec![false; n];
        for &j in shifted {
            in_e[STATES * j + s] = true;
        }
        let data = self.p.as_mut_slice();
        for j in 0..n {
            for i in 0..n {
                let mut add = 0.0;
                if in_e[i] {
                    add += g[j];
                }
                if in_e[j] {
                    add += g[i];
                }
                if in_e[i] && in_e[j] {
                    add += gamma + var;
                }
                data[i + j * n] += add;
            }
        }
    }

    /// Forgets a node's phase, frequency and drift relative to the network (after a clock jump
    /// or a repair): it becomes its own component again and rejoins with its next estimate. The
    /// flags and test records of its links are cleared too (they were judged against the old
    /// clock).
    pub fn reset_node(&mut self, id: &str) -> Result<(), EnsembleError> {
        let i = self.index(id)?;
        self.materialize();
        for l in self.links.iter_mut().filter(|l| l.a == i || l.b == i) {
            l.reset();
        }
        let key = self.nodes[i].comp;
        let mut comp = self.comps.remove(&key).expect("the component exists");
        if comp.members.len() == 1 {
            self.comps.insert(key, comp);
            return Ok(());
        }
        comp.members.retain(|&m| m != i);
        let n = self.p.nrows();
        for s in 0..STATES {
            self.p.row_mut(STATES * i + s).fill(0.0);
            self.p.column_mut(STATES * i + s).fill(0.0);
        }
        debug_assert_eq!(self.p.nrows(), n);
        let rest = *comp.members.iter().min().expect("members");
        for &m in &comp.members {
            self.nodes[m].comp = rest;
        }
        self.comps.insert(rest, comp);
        self.regauge(rest);
        self.nodes[i].comp = i;
        self.nodes[i].weight = 1.0;
        self.comps.insert(
            i,
            Component {
                members: vec![i],
                weights: vec![1.0],
            },
        );
        for s in 0..STATES {
            self.x[STATES * i + s] = 0.0;
        }
        Ok(())
    }

    /// The component that the time scale lives in: the reference's, or (ensemble gauge) the
    /// one with most nodes (the earliest on a tie).
    fn main_component(&self) -> Option<usize> {
        match self.reference() {
            Some(r) => Some(self.nodes[r].comp),
            None if matches!(self.gauge, Gauge::Reference(_)) => None,
            None => {
                let mut best: Option<(usize, usize)> = None;
                for (&k, c) in &self.comps {
                    if best.is_none_or(|(_, len)| c.members.len() > len) {
                        best = Some((k, c.members.len()));
                    }
                }
                best.map(|(k, _)| k)
            }
        }
    }

    /// The 3x3 covariance block of nodes `i` and `j` at `tau` after the anchor:
    /// `Phi B_ij Phi^T + G_ij`, `G_ij = delta_ij Q_i - w_j Q_j - w_i Q_i + sum_l w_l^2 Q_l` in
    /// one component (zero across components).
    fn block_at(&self, i: usize, j: usize, tau: f64) -> [[f64; 3]; 3] {
        let mut b = [[0.0; 3]; 3];
        for (r, row) in b.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                let (pi, pj) = (STATES * i + r, STATES * j + c);
                *v = self.p[(pi, pj)] - self.pending.iter().map(|v| v[pi] * v[pj]).sum::<f64>();
            }
        }
        if tau == 0.0 || self.nodes[i].comp != self.nodes[j].comp {
            return b;
        }
        let phi = [
            [1.0, tau, tau * tau / 2.0],
            [0.0, 1.0, tau],
            [0.0, 0.0, 1.0],
        ];
        let mut out = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                for k in 0..3 {
                    for l in 0..3 {
                        out[r][c] += phi[r][k] * b[k][l] * phi[c][l];
                    }
                }
            }
        }
        let comp = &self.comps[&self.nodes[i].comp];
        let (wi, wj) = (self.nodes[i].weight, self.nodes[j].weight);
        let (qi, qj) = (
            self.nodes[i].noise.q_matrix(tau),
            self.nodes[j].noise.q_matrix(tau),
        );
        for &m in &comp.members {
            let wm = self.nodes[m].weight;
            if wm != 0.0 {
                let qm = self.nodes[m].noise.q_matrix(tau);
                for r in 0..3 {
                    for c in 0..3 {
                        out[r][c] += wm * wm * qm[r][c];
                    }
                }
            }
        }
        for r in 0..3 {
            for c in 0..3 {
                let own = if i == j { qi[r][c] } else { 0.0 };
                out[r][c] += own - wj * qj[r][c] - wi * qi[r][c];
            }
        }
        out
    }

    fn tau_to(&self, t_s: f64) -> Result<f64, EnsembleError> {
        let now = self.t_s.ok_or(EnsembleError::NoTime)?;
        if !t_s.is_finite() {
            return Err(EnsembleError::InvalidTime(t_s));
        }
        if t_s < now {
            return Err(EnsembleError::OutOfOrder { t_s, now_s: now });
        }
        Ok(t_s - now)
    }

    fn phase_at(&self, i: usize, tau: f64) -> (f64, f64) {
        let x = &self.x[STATES * i..STATES * i + STATES];
        (
            x[0] + tau * x[1] + tau * tau / 2.0 * x[2],
            x[1] + tau * x[2],
        )
    }

    /// A node's offset from the time scale at the filter's time.
    pub fn offset(&self, node: &str) -> Result<NodeOffset, EnsembleError> {
        self.offset_at(node, self.t_s.ok_or(EnsembleError::NoTime)?)
    }

    /// A node's offset from the time scale at `t_s` (not before the filter's time), predicted
    /// without changing the filter.
    pub fn offset_at(&self, node: &str, t_s: f64) -> Result<NodeOffset, EnsembleError> {
        let i = self.index(node)?;
        let tau = self.tau_to(t_s)?;
        let key = self.nodes[i].comp;
        if Some(key) != self.main_component() {
            return Err(EnsembleError::NotConnected(node.to_owned()));
        }
        let var = self.block_at(i, i, t_s - self.anchor_s)[0][0];
        let (x, y) = self.phase_at(i, tau);
        Ok(NodeOffset {
            node: node.to_owned(),
            t_s,
            offset_ps: x,
            sigma_ps: var.max(0.0).sqrt(),
            freq_ps_per_s: y,
        })
    }

    /// Every connected node's offset from the time scale at `t_s`, in registration order
    /// (nodes not yet related to the time scale are left out).
    pub fn offsets_at(&self, t_s: f64) -> Result<Vec<NodeOffset>, EnsembleError> {
        let main = self.main_component();
        let mut out = Vec::new();
        for node in &self.nodes {
            if Some(node.comp) == main {
                out.push(self.offset_at(&node.id, t_s)?);
            }
        }
        Ok(out)
    }

    /// The offset `x_b - x_a` between two nodes at the filter's time.
    pub fn pair(&self, node_a: &str, node_b: &str) -> Result<PairOffset, EnsembleError> {
        self.pair_at(node_a, node_b, self.t_s.ok_or(EnsembleError::NoTime)?)
    }

    /// The offset `x_b - x_a` between two nodes at `t_s` (not before the filter's time),
    /// predicted without changing the filter. Gauge-invariant.
    pub fn pair_at(
        &self,
        node_a: &str,
        node_b: &str,
        t_s: f64,
    ) -> Result<PairOffset, EnsembleError> {
        let a = self.index(node_a)?;
        let b = self.index(node_b)?;
        let tau = self.tau_to(t_s)?;
        if self.nodes[a].comp != self.nodes[b].comp {
            return Err(EnsembleError::NotConnected(format!("{node_a} ~ {node_b}")));
        }
        let ta = t_s - self.anchor_s;
        let var = self.block_at(a, a, ta)[0][0] + self.block_at(b, b, ta)[0][0]
            - 2.0 * self.block_at(a, b, ta)[0][0];
        let sigma = var.max(0.0).sqrt();
        Ok(PairOffset {
            node_a: node_a.to_owned(),
            node_b: node_b.to_owned(),
            t_s,
            offset_ps: self.phase_at(b, tau).0 - self.phase_at(a, tau).0,
            sigma_ps: sigma,
            sub_ns: sigma < SUB_NS_PS,
        })
    }

    /// Every link's state, in the order the links were first seen.
    pub fn links(&self) -> Vec<LinkStatus> {
        self.links
            .iter()
            .map(|l| LinkStatus {
                link: l.id.clone(),
                node_a: self.nodes[l.a].id.clone(),
                node_b: self.nodes[l.b].id.clone(),
                flagged: l.flagged.clone(),
                mean_statistic: l.stat,
                last_z: l.last_z,
                applied: l.applied,
                rejected: l.rejected,
                excluded: l.excluded,
                bridged: l.bridged,
            })
            .collect()
    }

    /// One link's state.
    pub fn link(&self, link_id: &str) -> Result<LinkStatus, EnsembleError> {
        let li = *self
            .link_index
            .get(link_id)
            .ok_or_else(|| EnsembleError::UnknownLink(link_id.to_owned()))?;
        Ok(self.links().swap_remove(li))
    }

    /// The closure residual of every loop of a cycle basis of the link graph, from each link's
    /// latest estimate (flagged links included) no older than `max_age_s`, each propagated to
    /// the filter's time with the filter's frequency and drift estimates:
    /// `delta(t) = delta(t_l) + (y_b - y_a) tau + (d_b - d_a) tau^2 / 2`, its variance
    /// `sigma^2 + white PM + Q11_a(tau) + Q11_b(tau) + tau^2 var(y_b - y_a)`. The legs are
    /// taken as independent.
    pub fn closures(&self, max_age_s: f64) -> Result<Vec<LoopClosure>, EnsembleError> {
        let now = self.t_s.ok_or(EnsembleError::NoTime)?;
        let mut edges = Vec::new();
        let mut legs = Vec::new();
        for (li, l) in self.links.iter().enumerate() {
            let Some((t, delta, sigma)) = l.last else {
                continue;
            };
            let tau = now - t;
            if tau > max_age_s {
                continue;
            }
            let (xa, xb) = (
                &self.x[STATES * l.a..STATES * l.a + 3],
                &self.x[STATES * l.b..STATES * l.b + 3],
            );
            let dy = xb[1] - xa[1];
            let dd = xb[2] - xa[2];
            let value = delta + dy * tau + dd * tau * tau / 2.0;
            let (na, nb) = (&self.nodes[l.a].noise, &self.nodes[l.b].noise);
            let var_dy = if self.nodes[l.a].comp == self.nodes[l.b].comp {
                let ta = now - self.anchor_s;
                self.block_at(l.a, l.a, ta)[1][1] + self.block_at(l.b, l.b, ta)[1][1]
                    - 2.0 * self.block_at(l.a, l.b, ta)[1][1]
            } else {
                0.0
            };
            let var = sigma * sigma
                + na.white_pm_ps.powi(2)
                + nb.white_pm_ps.powi(2)
                + na.q_matrix(tau)[0][0]
                + nb.q_matrix(tau)[0][0]
                + tau * tau * var_dy.max(0.0);
            edges.push(Edge { a: l.a, b: l.b });
            legs.push((li, value, var));
        }
        let loops = cycle_basis(self.nodes.len(), &edges);
        Ok(loops
            .into_iter()
            .map(|lp| {
                let mut residual = 0.0;
                let mut var = 0.0;
                let mut links = Vec::new();
                for (e, sign) in lp {
                    let (li, value, v) = legs[e];
                    residual += f64::from(sign) * value;
                    var += v;
                    links.push((self.links[li].id.clone(), sign));
                }
                LoopClosure {
                    links,
                    t_s: now,
                    residual_ps: residual,
                    sigma_ps: var.sqrt(),
                }
            })
            .collect())
    }
}
