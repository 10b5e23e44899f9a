//! The per-link consistency record: innovation gate, window-mean test, flagging and
//! re-admission (docs/timescale.md, "Flagging").

use std::collections::VecDeque;

use crate::EnsembleError;

/// The thresholds of the consistency tests.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ConsistencyParams {
    /// Innovation gate: an estimate whose normalized innovation `|nu| / sqrt(S)` exceeds this is
    /// rejected (not applied). Default 3.5 (two-sided false rejection 4.7e-4).
    pub gate_sigmas: f64,
    /// After this many rejections in a row, the run is judged by its mean (default 3): the link
    /// is flagged when `|mean nu| / sqrt(h^T P h + R / n)` exceeds `flag_sigmas`; otherwise the
    /// state is taken to be off (the estimates agree among themselves) and the estimate is
    /// applied.
    pub rejections_to_flag: usize,
    /// The threshold of that run test. Default 5.
    pub flag_sigmas: f64,
    /// The window of the mean test, in estimates. Default 16.
    pub window: usize,
    /// The mean test runs once the window holds at least this many estimates. Default 8.
    pub min_window: usize,
    /// The mean test: a link is flagged when `|sum z| / sqrt(len)` over its window exceeds
    /// this, and no other link's statistic is larger. Default 5.
    pub mean_sigmas: f64,
    /// A flagged link is re-admitted after this many estimates in a row within the gate,
    /// whose mean statistic is also below `readmit_sigmas`. Default 8.
    pub readmit_passes: usize,
    /// The re-admission threshold of `|mean nu| / sqrt(h^T P h + R / n)` over the last
    /// `readmit_passes` estimates: lower than `mean_sigmas`, so that a link biased near the threshold does not
    /// flap in and out. Default 2.
    pub readmit_sigmas: f64,
}

impl Default for ConsistencyParams {
    fn default() -> Self {
        ConsistencyParams {
            gate_sigmas: 3.5,
            rejections_to_flag: 3,
            flag_sigmas: 5.0,
            window: 16,
            min_window: 8,
            mean_sigmas: 5.0,
            readmit_passes: 8,
            readmit_sigmas: 2.0,
        }
    }
}

impl ConsistencyParams {
    /// Checks the thresholds.
    pub fn validate(&self) -> Result<(), EnsembleError> {
        let ok = self.gate_sigmas.is_finite()
            && self.gate_sigmas > 0.0
            && self.mean_sigmas.is_finite()
            && self.mean_sigmas > 0.0
            && self.flag_sigmas.is_finite()
            && self.flag_sigmas > 0.0
            && self.readmit_sigmas.is_finite()
            && self.readmit_sigmas > 0.0
            && self.rejections_to_flag >= 1
            && self.window >= 1
            && (1..=self.window).contains(&self.min_window)
            && (1..=self.window).contains(&self.readmit_passes);
        if ok {
            Ok(())
        } else {
            Err(EnsembleError::InvalidParams(format!("{self:?}")))
        }
    }
}

/// One tested estimate's innovation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Innovation {
    /// `nu / sqrt(S)`.
    pub z: f64,
    /// `nu = delta - (x_b - x_a)`, ps.
    pub nu_ps: f64,
    /// `h^T P h`, ps^2.
    pub hph_ps2: f64,
    /// The estimate's variance `R`, ps^2.
    pub r_ps2: f64,
}

/// What the record decided for one tested estimate.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Verdict {
    /// Apply it.
    Apply,
    /// Apply it: the link was flagged and agrees again.
    Readmit,
    /// Reject it (beyond the gate), the link stays admitted.
    Reject,
    /// Do not apply it; the link is flagged now, for this reason.
    Flag(String),
    /// Do not apply it; the link is (still) flagged.
    Excluded,
    /// Its run of rejections would flag it, but more parallel links (same two nodes) are in
    /// runs of the same sign than agree with the state: the state is what is off, and the
    /// parallel links that agree with it are the outliers. Apply it once the state is freed.
    Outvoted,
}

/// What the parallel links (the other admitted links between the same two nodes) say about
/// the state while a link's run of rejections is judged.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct ParallelVote {
    /// Parallel links in a run of rejections whose mean has the sign of this link's.
    pub with_run: usize,
    /// Parallel links whose estimates since this link's run began agreed with the state.
    pub with_state: usize,
}

/// A link's running record.
#[derive(Debug, Clone)]
pub(crate) struct LinkRecord {
    pub id: String,
    pub a: usize,
    pub b: usize,
    /// Recent tested estimates: (normalized innovation, innovation ps).
    window: VecDeque<(f64, f64)>,
    /// The innovations of the current run of estimates beyond the gate, ps.
    run: Vec<f64>,
    /// The time of the run's first estimate, s.
    run_start_s: Option<f64>,
    passes: usize,
    pub flagged: Option<String>,
    /// The mean statistic of the window after the latest tested estimate.
    pub stat: f64,
    /// The latest estimate: (t_s, delta_ps, sigma_ps).
    pub last: Option<(f64, f64, f64)>,
    pub applied: u64,
    pub rejected: u64,
    pub excluded: u64,
    pub bridged: u64,
    pub last_z: f64,
}

impl LinkRecord {
    pub fn new(id: &str, a: usize, b: usize) -> LinkRecord {
        LinkRecord {
            id: id.to_owned(),
            a,
            b,
            window: VecDeque::new(),
            run: Vec::new(),
            run_start_s: None,
            passes: 0,
            flagged: None,
            stat: 0.0,
            last: None,
            applied: 0,
            rejected: 0,
            excluded: 0,
            bridged: 0,
            last_z: f64::NAN,
        }
    }

    fn push(&mut self, p: &ConsistencyParams, z: f64, nu_ps: f64) {
        self.window.push_back((z, nu_ps));
        while self.window.len() > p.window {
            self.window.pop_front();
        }
        self.stat = Self::stat_of(self.window.iter().map(|w| w.0));
    }

    fn stat_of(zs: impl ExactSizeIterator<Item = f64>) -> f64 {
        let n = zs.len();
        if n == 0 {
            0.0
        } else {
            zs.sum::<f64>() / (n as f64).sqrt()
        }
    }

    /// Forgets the record's tests and flag (its counts stay).
    pub fn reset(&mut self) {
        self.flagged = None;
        self.clear();
    }

    fn clear(&mut self) {
        self.window.clear();
        self.stat = 0.0;
        self.end_run();
        self.passes = 0;
    }

    fn end_run(&mut self) {
        self.run.clear();
        self.run_start_s = None;
    }

    /// The start of the current run of rejections, s, or `None` outside one.
    pub fn run_start_s(&self) -> Option<f64> {
        self.run_start_s
    }

    /// The mean innovation of the current run with `nu_ps` appended, ps.
    pub fn run_mean_with(&self, nu_ps: f64) -> f64 {
        (self.run.iter().sum::<f64>() + nu_ps) / (self.run.len() + 1) as f64
    }

    /// The mean innovation of the current run, ps, or `None` outside one.
    pub fn run_mean_ps(&self) -> Option<f64> {
        (!self.run.is_empty()).then(|| self.run.iter().sum::<f64>() / self.run.len() as f64)
    }

    /// Admitted, and every estimate since `t_s` agreed with the state (the latest is not
    /// later than `t_s` only if there was none).
    pub fn agrees_since(&self, t_s: f64) -> bool {
        self.flagged.is_none() && self.run.is_empty() && self.last.is_some_and(|l| l.0 >= t_s)
    }

    /// Flags the link because its parallel links outvoted it (see [`Verdict::Outvoted`]).
    pub fn flag_outvoted(&mut self, reason: String) {
        self.flag(reason);
    }

    /// Judges one tested estimate with normalized innovation `z` and innovation `nu_ps`;
    /// `others_max_stat` is the largest `|stat|` of every other link.
    /// `hph_ps2` is the state's share `h^T P h` of the innovation variance and `r_ps2` the
    /// estimate's own. Estimates that are not applied are not independent (the state error
    /// they share is not corrected between them), so runs of them are judged by their mean,
    /// whose variance is `hph + r / n`, never by counting.
    pub fn judge(
        &mut self,
        p: &ConsistencyParams,
        innovation: Innovation,
        others_max_stat: f64,
        vote: ParallelVote,
    ) -> Verdict {
        let Innovation {
            z,
            nu_ps,
            hph_ps2,
            r_ps2,
        } = innovation;
        self.last_z = z;
        let within = z.abs() <= p.gate_sigmas;
        let run_z = |nus: &[f64]| -> f64 {
            let n = nus.len() as f64;
            nus.iter().sum::<f64>() / n / (hph_ps2 + r_ps2 / n).sqrt()
        };
        if self.flagged.is_some() {
            self.push(p, z, nu_ps);
            self.passes = if within { self.passes + 1 } else { 0 };
            let n = p.readmit_passes;
            if self.passes >= n {
                let recent: Vec<f64> = self.window.iter().rev().take(n).map(|w| w.1).collect();
                if run_z(&recent).abs() < p.readmit_sigmas {
                    self.flagged = None;
                    self.clear();
                    self.applied += 1;
                    return Verdict::Readmit;
                }
            }
            self.excluded += 1;
            return Verdict::Excluded;
        }
        if !within {
            if self.run.is_empty() {
                self.run_start_s = self.last.map(|l| l.0);
            }
            self.run.push(nu_ps);
            if self.run.len() >= p.rejections_to_flag {
                let zr = run_z(&self.run);
                let n = self.run.len();
                if zr.abs() > p.flag_sigmas
                    && vote.with_state >= 1
                    && vote.with_run + 1 > vote.with_state
                {
                    self.end_run();
                    self.applied += 1;
                    return Verdict::Outvoted;
                }
                if zr.abs() > p.flag_sigmas {
                    let mean = self.run.iter().sum::<f64>() / n as f64;
                    let reason = format!(
                        "{n} estimates in a row beyond {:.1} sigma of the network, their mean \
                         {mean:+.0} ps, {zr:+.1} sigma",
                        p.gate_sigmas
                    );
                    self.rejected += 1;
                    return self.flag(reason);
                }
                // The estimates agree among themselves and with the state within its own
                // uncertainty: the state is off, not the link. Apply.
                self.end_run();
                self.applied += 1;
                return Verdict::Apply;
            }
            self.rejected += 1;
            return Verdict::Reject;
        }
        self.end_run();
        self.push(p, z, nu_ps);
        if self.window.len() >= p.min_window
            && self.stat.abs() > p.mean_sigmas
            && self.stat.abs() >= others_max_stat
        {
            let n = self.window.len();
            let mean_nu = self.window.iter().map(|w| w.1).sum::<f64>() / n as f64;
            let reason = format!(
                "innovation mean {mean_nu:+.0} ps over {n} estimates, {:.1} sigma beyond the \
                 network",
                self.stat.abs()
            );
            self.rejected += 1;
            return self.flag(reason);
        }
        self.applied += 1;
        Verdict::Apply
    }

    /// Flags the link. The window keeps running, so that while the link stays biased its
    /// statistic stays the largest and the links that its bias disturbed are not blamed.
    fn flag(&mut self, reason: String) -> Verdict {
        self.end_run();
        self.passes = 0;
        self.flagged = Some(reason.clone());
        Verdict::Flag(reason)
    }
}
