//! The link plan file of a master-clock run: which links run, with which seed, and when each of
//! their sync sessions starts (`skyclock-ctl link-plan` writes it from the sky model's schedule,
//! [`skyclock_sky::network::pair_schedule`]; `skyclock-source --plan` reads it).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use skyclock_sky::network::PairSchedule;
use skyclock_sky::{link_state, Constellation, Link, Scenario, SessionSchedule};

use crate::plan::{sessions, Session};
use crate::LinkSpec;

/// Where a link's sync sessions come from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SessionSource<'a> {
    /// A plan file's session starts (s of sim time), each `session_s` long.
    Plan {
        /// Session starts, s.
        starts_s: &'a [f64],
        /// Length of every session, s.
        session_s: f64,
    },
    /// A run from `start_s` for `duration_s` with the schedule of [`run_schedule`]: one
    /// session over the whole run without `session_s` (see [`crate::plan::sessions`]).
    Run {
        /// Start of the run, s of sim time.
        start_s: f64,
        /// Duration of the run, s.
        duration_s: f64,
        /// Length of every session, s; `None` for one continuous session.
        session_s: Option<f64>,
        /// The session period, s.
        period_s: f64,
    },
}

/// The schedule of a run: the command line's `--session-s` and `--session-period-s` where
/// given, else the scenario's `[sessions]`; `(session_s, period_s)`. Without either, no
/// session length (one continuous session) and the default period.
pub fn run_schedule(
    scenario: &Scenario,
    session_s: Option<f64>,
    period_s: Option<f64>,
) -> (Option<f64>, f64) {
    let declared = scenario.sessions;
    (
        session_s.or(declared.map(|d| d.session_s)),
        period_s
            .or(declared.map(|d| d.period_s))
            .unwrap_or(SessionSchedule::default().period_s),
    )
}

/// The grid steps (multiples of `step_s`) at which the geometry service publishes link
/// states, each with the indices of the links it serves (`sessions[i]` are link `i`'s): every
/// step that [`crate::state_steps`] gives a session of the link, and no others, so that a day
/// of sessions costs the states of its sessions.
pub fn session_state_steps(
    sessions: &[Vec<Session>],
    lead_s: f64,
    step_s: f64,
) -> BTreeMap<i64, Vec<usize>> {
    let mut out: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for (i, link) in sessions.iter().enumerate() {
        for s in link {
            for k in crate::state_steps(s.start_s, s.duration_s, lead_s, step_s) {
                let v = out.entry(k).or_default();
                if v.last() != Some(&i) {
                    v.push(i);
                }
            }
        }
    }
    out
}

/// A link's sync sessions, as every world-side process computes them (the two sources of a
/// link and the geometry service agree on them): the scheduled sessions, then only those in
/// which the sky model sees the link at the session's start. One continuous session (no
/// schedule) is kept whatever the visibility. Returns the count scheduled and the sessions.
pub fn link_sessions(
    scenario: &Scenario,
    constellation: &Constellation,
    link: &Link,
    source: SessionSource<'_>,
) -> Result<(usize, Vec<Session>)> {
    let (scheduled, continuous) = match source {
        SessionSource::Plan {
            starts_s,
            session_s,
        } => (
            starts_s
                .iter()
                .map(|&start_s| Session {
                    start_s,
                    duration_s: session_s,
                })
                .collect::<Vec<_>>(),
            false,
        ),
        SessionSource::Run {
            start_s,
            duration_s,
            session_s,
            period_s,
        } => (
            sessions(start_s, duration_s, session_s, period_s)?,
            session_s.is_none(),
        ),
    };
    let n = scheduled.len();
    let visible = scheduled
        .into_iter()
        .filter(|s| continuous || link_state(scenario, constellation, link, s.start_s).visible)
        .collect();
    Ok((n, visible))
}

/// One link of a plan file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanLink {
    /// The link, `ID=A~B` as `--link` takes it.
    pub spec: String,
    /// The link's shared photon seed (both parties use it).
    pub seed: u64,
    /// Start of each sync session, s of sim time, ascending.
    pub sessions_s: Vec<f64>,
}

/// A plan file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanFile {
    /// The scenario the plan was made for (built-in name or file).
    pub scenario: String,
    /// The station pair it serves.
    pub pair: [String; 2],
    /// Length of every session, s.
    pub session_s: f64,
    /// The slot (session period), s.
    pub period_s: f64,
    /// The links.
    pub links: Vec<PlanLink>,
}

/// A link id for service names from a link's ends: `g-new-york-0-3` for a ground link,
/// `s-0-3-1-3` between satellites (letters, digits and '-', at most 32 characters).
pub fn link_id(link: &Link) -> String {
    match link {
        Link::Ground { station, sat } => {
            let mut slug: String = station
                .name
                .to_lowercase()
                .chars()
                .map(|ch| if ch.is_ascii_alphanumeric() { ch } else { '-' })
                .collect();
            slug.truncate(20);
            format!(
                "g-{}-{}-{}",
                slug.trim_end_matches('-'),
                sat.orbit,
                sat.index
            )
        }
        Link::Sat { a, b } => format!("s-{}-{}-{}-{}", a.orbit, a.index, b.orbit, b.index),
    }
}

/// The `--link` text of a link: `ID=A~B`.
pub fn link_spec_text(link: &Link) -> String {
    format!("{}={}", link_id(link), link.name())
}

impl PlanFile {
    /// The plan of a schedule; link `i` draws its photons from seed `i + 1`.
    pub fn from_schedule(
        scenario: &str,
        pair: [String; 2],
        session_s: f64,
        period_s: f64,
        sched: &PairSchedule,
    ) -> PlanFile {
        PlanFile {
            scenario: scenario.to_string(),
            pair,
            session_s,
            period_s,
            links: sched
                .links
                .iter()
                .enumerate()
                .map(|(i, l)| PlanLink {
                    spec: link_spec_text(&l.link),
                    seed: i as u64 + 1,
                    sessions_s: l.sessions_s.clone(),
                })
                .collect(),
        }
    }

    /// Reads and checks a plan file: every link parses in `scenario`, ids are unique, and the
    /// sessions are ascending and do not overlap.
    pub fn read(path: &Path, scenario: &Scenario) -> Result<PlanFile> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read plan file {}", path.display()))?;
        let plan: PlanFile =
            toml::from_str(&text).with_context(|| format!("in plan file {}", path.display()))?;
        plan.check(scenario)
            .with_context(|| format!("in plan file {}", path.display()))
    }

    /// Parses a plan file's text, unchecked (see [`PlanFile::check`]).
    pub fn parse(text: &str) -> Result<PlanFile> {
        Ok(toml::from_str(text)?)
    }

    /// The checks of [`PlanFile::read`].
    pub fn check(self, scenario: &Scenario) -> Result<PlanFile> {
        if !(self.session_s > 0.0 && self.session_s <= self.period_s) {
            bail!(
                "session_s ({}) must be positive and at most period_s ({})",
                self.session_s,
                self.period_s
            );
        }
        let specs: Vec<String> = self.links.iter().map(|l| l.spec.clone()).collect();
        crate::parse_links(&specs, scenario).context("links")?;
        for l in &self.links {
            if l.sessions_s
                .windows(2)
                .any(|w| w[1].is_nan() || w[1] < w[0] + self.session_s)
            {
                bail!("link {}: sessions_s must ascend without overlap", l.spec);
            }
        }
        Ok(self)
    }

    /// The parsed links, in the file's order.
    pub fn link_specs(&self, scenario: &Scenario) -> Result<Vec<LinkSpec>> {
        let specs: Vec<String> = self.links.iter().map(|l| l.spec.clone()).collect();
        crate::parse_links(&specs, scenario)
    }

    /// The file's text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a plan file serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skyclock_sky::network::{pair_schedule, ScheduleParams};
    use skyclock_sky::{DayAnalysis, Station};

    #[test]
    fn a_schedule_round_trips_through_its_file() {
        let mut s = Scenario::builtin("master-clock").unwrap();
        s.time.duration_s = 3600.0;
        let st = vec![
            Station::parse("New York", &s).unwrap(),
            Station::parse("Madrid", &s).unwrap(),
        ];
        let day = DayAnalysis::compute(&s, st, &());
        let p = ScheduleParams {
            start_s: 0.0,
            duration_s: 3600.0,
            session_s: 2.0,
            period_s: 600.0,
            max_t_bin_s: skyclock_sky::network::DEFAULT_MAX_CHAIN_T_BIN_S,
        };
        let sched = pair_schedule(&day, 0, 1, &p).unwrap();
        let pair = ["New York".to_string(), "Madrid".to_string()];
        let plan = PlanFile::from_schedule("master-clock", pair, 2.0, 600.0, &sched);
        let back: PlanFile = toml::from_str(&plan.to_toml()).unwrap();
        let back = back.check(&s).unwrap();
        assert_eq!(back, plan);
        // The states cover each session and its lead, once per link and step.
        let sessions: Vec<Vec<Session>> = back
            .links
            .iter()
            .map(|l| {
                l.sessions_s
                    .iter()
                    .map(|&start_s| Session {
                        start_s,
                        duration_s: back.session_s,
                    })
                    .collect()
            })
            .collect();
        let steps = session_state_steps(&sessions, 2.0, 1.0);
        for (i, l) in back.links.iter().enumerate() {
            for &t in &l.sessions_s {
                for k in [(t as i64 - 3).max(0), t as i64 + 4] {
                    assert!(steps[&k].contains(&i), "link {i} step {k}");
                }
            }
        }
        assert!(steps.values().all(|v| v.windows(2).all(|w| w[0] < w[1])));
        let total: usize = steps.values().map(Vec::len).sum();
        assert!(total <= back.links.iter().map(|l| l.sessions_s.len()).sum::<usize>() * 10);
        let specs = back.link_specs(&s).unwrap();
        for (spec, l) in specs.iter().zip(&sched.links) {
            assert_eq!(spec.link, l.link);
        }
    }

    /// A ground link's sessions every 600 s over a day are kept only where the sky model sees
    /// the satellite at their start; a continuous run is kept whole; a plan's sessions are
    /// filtered the same way.
    #[test]
    fn a_links_sessions_are_those_in_which_it_is_visible() {
        let s = Scenario::builtin("master-clock").unwrap();
        let c = Constellation::new(&s);
        let spec = LinkSpec::parse("ny=New York~0:3", &s).unwrap();
        let run = |session_s| SessionSource::Run {
            start_s: 0.0,
            duration_s: 86_400.0,
            session_s,
            period_s: 600.0,
        };
        let (n, kept) = link_sessions(&s, &c, &spec.link, run(Some(2.0))).unwrap();
        assert_eq!(n, 144);
        assert!(!kept.is_empty() && kept.len() < 144, "{}", kept.len());
        for k in &kept {
            assert!(link_state(&s, &c, &spec.link, k.start_s).visible);
        }
        let (n, whole) = link_sessions(&s, &c, &spec.link, run(None)).unwrap();
        assert_eq!((n, whole.len(), whole[0].duration_s), (1, 1, 86_400.0));
        let starts: Vec<f64> = (0..144).map(|k| k as f64 * 600.0).collect();
        let plan = SessionSource::Plan {
            starts_s: &starts,
            session_s: 2.0,
        };
        assert_eq!(link_sessions(&s, &c, &spec.link, plan).unwrap().1, kept);
        // The schedule: flags first, then the scenario's, then none.
        assert_eq!(run_schedule(&s, None, None), (None, 600.0));
        assert_eq!(run_schedule(&s, Some(3.0), Some(9.0)), (Some(3.0), 9.0));
        let mut declared = s.clone();
        declared.sessions = Some(SessionSchedule {
            session_s: 4.0,
            period_s: 60.0,
        });
        assert_eq!(run_schedule(&declared, None, None), (Some(4.0), 60.0));
        assert_eq!(run_schedule(&declared, Some(1.0), None), (Some(1.0), 60.0));
    }

    #[test]
    fn overlapping_sessions_and_unknown_fields_are_refused() {
        let s = Scenario::builtin("master-clock").unwrap();
        let text = "scenario = \"master-clock\"\npair = [\"New York\", \"Madrid\"]\n\
                    session_s = 2.0\nperiod_s = 600.0\n[[links]]\nspec = \"x=0:1~0:2\"\n\
                    seed = 1\nsessions_s = [0.0, 1.0]\n";
        let plan: PlanFile = toml::from_str(text).unwrap();
        let err = plan.check(&s).unwrap_err();
        assert!(format!("{err:#}").contains("overlap"), "{err:#}");
        let err = toml::from_str::<PlanFile>(&text.replace("seed = 1", "seed = 1\ncolour = 2"))
            .unwrap_err();
        assert!(err.to_string().contains("colour"), "{err}");
    }
}
