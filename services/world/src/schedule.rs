//! The link plan file of a master-clock run: which links run, with which seed, and when each of
//! their sync sessions starts (`skyclock-ctl link-plan` writes it from the sky model's schedule,
//! [`skyclock_sky::network::pair_schedule`]; `skyclock-source --plan` reads it).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use skyclock_sky::network::PairSchedule;
use skyclock_sky::{Link, Scenario};

use crate::LinkSpec;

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

    /// The grid steps (multiples of `step_s`) at which the geometry service publishes the
    /// plan's link states, each with the indices of the links it serves: every step that
    /// [`crate::state_steps`] gives a session of the link, and no others, so that a day of
    /// sessions costs the states of its sessions.
    pub fn state_steps(&self, lead_s: f64, step_s: f64) -> BTreeMap<i64, Vec<usize>> {
        let mut out: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
        for (i, l) in self.links.iter().enumerate() {
            for &t in &l.sessions_s {
                for k in crate::state_steps(t, self.session_s, lead_s, step_s) {
                    let v = out.entry(k).or_default();
                    if v.last() != Some(&i) {
                        v.push(i);
                    }
                }
            }
        }
        out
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
        let steps = back.state_steps(2.0, 1.0);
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
