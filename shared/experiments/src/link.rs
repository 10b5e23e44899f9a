//! One link at one moment: emulate an acquisition window, acquire with no prior on the offset,
//! and compare with the truth (issue 3, `skyclock link`).

use skyclock_correlate::{
    acquire, AcquireOutcome, AcquireParams, ChannelDelays, LinkSolution, LinkTags, Lock, Reason,
};
use skyclock_photons::{truth_at, Batch, Emulator, LinkConfig, PhotonError, Side, Truth};
use skyclock_sky::{link_state, Constellation, Link, LinkState, Scenario};
use thiserror::Error;

/// Picoseconds per second.
const PS_PER_S: f64 = 1e12;

/// What can stop an experiment before the correlator has its say.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ExperimentError {
    /// The emulator rejected its configuration or a batch.
    #[error("emulation: {0}")]
    Photons(#[from] PhotonError),
    /// The correlator rejected its input (a bug here, or absurd parameters).
    #[error("correlation: {0}")]
    Correlate(#[from] skyclock_correlate::CorrelateError),
    /// A parameter of the experiment is out of range.
    #[error("experiment parameter `{field}` = {value} is out of range ({allowed})")]
    OutOfRange {
        /// The parameter.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        allowed: &'static str,
    },
}

/// The parameters of one emulate-and-acquire experiment.
#[derive(Debug, Clone)]
pub struct LinkExperiment {
    /// The scenario (its light-time profile and non-reciprocity switch apply).
    pub scenario: Scenario,
    /// The link.
    pub link: Link,
    /// The photon emulation, normally `LinkConfig::from_sky` (the default link workload) with
    /// the injected clocks.
    pub config: LinkConfig,
    /// Start of the acquisition window, true time, s.
    pub at_s: f64,
    /// Length of the acquisition window on B's clock, s.
    pub acquisition_s: f64,
    /// Acquisition parameters (search ranges, thresholds).
    pub params: AcquireParams,
    /// Whether to give the correlator the predicted range rate (as the ground segment could).
    pub use_range_rate_prior: bool,
    /// Whether to subtract the predicted non-reciprocity; `None` follows the scenario.
    pub nonreciprocity_correction: Option<bool>,
}

impl LinkExperiment {
    /// The default link workload on a sky link, with B's clock offset by `delta_ps` and
    /// frequency offset `freq_offset`, acquiring for `acquisition_s` from `at_s`.
    pub fn new(scenario: &Scenario, link: Link, at_s: f64, acquisition_s: f64, seed: u64) -> Self {
        let config = LinkConfig::from_sky(scenario, &link, seed);
        LinkExperiment {
            scenario: scenario.clone(),
            link,
            config,
            at_s,
            acquisition_s,
            params: AcquireParams::default(),
            use_range_rate_prior: true,
            nonreciprocity_correction: None,
        }
    }
}

/// How the acquisition ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkOutcome {
    /// Both peaks found.
    Locked {
        /// The link solution (delta, round trip, sigma, drift).
        solution: LinkSolution,
        /// The weaker direction's significance.
        significance: f64,
        /// Coincidences in the weaker direction.
        coincidences: u64,
        /// Estimated accidental coincidences in that direction's peak window.
        accidentals: f64,
        /// The B time the solution refers to, ps.
        ref_time_ps: u64,
    },
    /// No lock, and why.
    Failed {
        /// The correlator's reason.
        reason: Reason,
        /// The best significance it saw.
        significance: f64,
    },
}

/// The result of [`run_link`]: prediction, truth and estimate side by side.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkReport {
    /// The sky model's link state at the start.
    pub predicted: LinkState,
    /// The truth at the estimate's reference time (or the window's middle without a lock).
    pub truth: Truth,
    /// The correlator's outcome.
    pub outcome: LinkOutcome,
    /// The non-reciprocity subtracted, ps (0 when the correction is off).
    pub nonreciprocity_applied_ps: f64,
    /// Tags per channel: A local, A remote, B local, B remote.
    pub tags: [usize; 4],
    /// Both refined peaks as the correlator fitted them (per-direction positions, drifts and
    /// standard errors), when locked.
    pub lock: Option<Lock>,
}

impl LinkReport {
    /// Estimated minus true delta, ps, when locked.
    pub fn delta_error_ps(&self) -> Option<f64> {
        match self.outcome {
            LinkOutcome::Locked { solution, .. } => Some(solution.delta_ps - self.truth.delta_ps),
            LinkOutcome::Failed { .. } => None,
        }
    }

    /// The floor of model.md section 1 for the emulator's actual jitters and this window's
    /// coincidences: `sqrt(sigma_A^2 + sigma_B^2) / sqrt(2 N)`, ps, with N the weaker
    /// direction's coincidences.
    pub fn jitter_floor_ps(&self, cfg: &LinkConfig) -> Option<f64> {
        match self.outcome {
            LinkOutcome::Locked { coincidences, .. } if coincidences > 0 => {
                let sa = cfg.a.local.jitter_ps.hypot(cfg.b.remote.jitter_ps);
                let sb = cfg.b.local.jitter_ps.hypot(cfg.a.remote.jitter_ps);
                // Each direction's pair jitter; the delta of two directions averages them.
                let pair = (0.5 * (sa * sa + sb * sb)).sqrt();
                Some(pair / (2.0 * coincidences as f64).sqrt())
            }
            _ => None,
        }
    }
}

/// Emulates both parties over the acquisition window and acquires (issue 3, `skyclock link`).
///
/// B's tags cover `[R_B(at), R_B(at) + acquisition)`; A's cover the same readings widened by the
/// offset search range, as the acquisition needs.
pub fn run_link(exp: &LinkExperiment) -> Result<LinkReport, ExperimentError> {
    if !(exp.acquisition_s.is_finite() && exp.acquisition_s > 0.0 && exp.acquisition_s <= 100.0) {
        return Err(ExperimentError::OutOfRange {
            field: "acquisition_s",
            value: exp.acquisition_s,
            allowed: "0 < acquisition <= 100 s",
        });
    }
    let c = Constellation::new(&exp.scenario);
    let predicted = link_state(&exp.scenario, &c, &exp.link, exp.at_s);
    let cfg = &exp.config;
    let mut ea = Emulator::new(cfg.clone(), Side::A)?;
    let mut eb = Emulator::new(cfg.clone(), Side::B)?;
    let range = exp.params.offset_range_ps;
    let t0 = exp.at_s * PS_PER_S;
    ea.check_start((t0 - range) / PS_PER_S)?;
    eb.check_start(exp.at_s)?;
    let b0 =
        (t0 + skyclock_photons::Clock::new(cfg.b.clock, cfg.b.node_seed).correction_ps(t0)) as u64;
    let b1 = b0 + (exp.acquisition_s * PS_PER_S) as u64;
    let a0 =
        (t0 + skyclock_photons::Clock::new(cfg.a.clock, cfg.a.node_seed).correction_ps(t0)) as u64;
    let a_lo = a0.saturating_sub(range as u64 + (b0.abs_diff(a0)));
    let a_hi = a0 + (b1 - b0) + range as u64 + b0.abs_diff(a0);
    let (mut a, mut b) = (Batch::default(), Batch::default());
    ea.batch_into(a_lo, a_hi, &mut a)?;
    eb.batch_into(b0, b1, &mut b)?;
    let tags = LinkTags {
        a_local_ps: &a.local_ps,
        a_remote_ps: &a.remote_ps,
        b_local_ps: &b.local_ps,
        b_remote_ps: &b.remote_ps,
    };
    let counts = [
        a.local_ps.len(),
        a.remote_ps.len(),
        b.local_ps.len(),
        b.remote_ps.len(),
    ];
    let correct = exp
        .nonreciprocity_correction
        .unwrap_or(exp.scenario.link.nonreciprocity_correction);
    let mid = b0 + (b1 - b0) / 2;
    if counts.contains(&0) {
        return Ok(LinkReport {
            predicted,
            truth: truth_at(cfg, mid),
            outcome: LinkOutcome::Failed {
                reason: Reason::TooFewEvents,
                significance: 0.0,
            },
            nonreciprocity_applied_ps: 0.0,
            tags: counts,
            lock: None,
        });
    }
    let prior = exp.use_range_rate_prior.then_some(predicted.range_rate_mps);
    let outcome = acquire(&tags, b0, b1, prior, &exp.params)?;
    Ok(match outcome {
        AcquireOutcome::Locked(lock) => {
            let reference = lock.ab.line.ref_time_ps.max(0) as u64;
            let truth = truth_at(cfg, reference);
            // The geometry's prediction, as the ground segment would pass it: from the
            // ephemeris, at the reference time read on B's clock (not the true time, which only
            // the truth knows; the difference, delta, moves the prediction by far below 1 fs).
            let nonrec = if correct {
                let at = reference as f64 / PS_PER_S;
                link_state(&exp.scenario, &c, &exp.link, at).nonreciprocity_s * PS_PER_S
            } else {
                0.0
            };
            let solution = lock.solution(nonrec, &ChannelDelays::default());
            let weaker = if lock.ab.significance <= lock.ba.significance {
                &lock.ab
            } else {
                &lock.ba
            };
            LinkReport {
                predicted,
                truth,
                outcome: LinkOutcome::Locked {
                    solution,
                    significance: weaker.significance,
                    coincidences: weaker.coincidences,
                    accidentals: weaker.accidentals,
                    ref_time_ps: reference,
                },
                lock: Some(lock),
                nonreciprocity_applied_ps: nonrec,
                tags: counts,
            }
        }
        AcquireOutcome::Failed {
            reason,
            significance,
            ..
        } => LinkReport {
            predicted,
            truth: truth_at(cfg, mid),
            outcome: LinkOutcome::Failed {
                reason,
                significance,
            },
            nonreciprocity_applied_ps: 0.0,
            tags: counts,
            lock: None,
        },
    })
}
