//! What skyclock's world-side services share: `skyclock-source` and `skyclock-geometry`
//! evaluate the world (the sky model, the photon emulator, the nodes' clocks); the correlator
//! never does, and must not depend on this crate.
//!
//! - [`load_scenario`], [`LinkSpec`] and [`parse_links`]: the scenario and the links, from the
//!   command line; [`state_steps`]: the grid of the geometry service's states.
//! - [`plan`]: a source's batch edges, its lead and its pacing, and the truth grid.
//!
//! ```
//! use skyclock_world::LinkSpec;
//! let s = skyclock_sky::Scenario::builtin("realistic").unwrap();
//! let spec = LinkSpec::parse("ny-0-3=New York~0:3", &s).unwrap();
//! assert_eq!(spec.id.as_str().unwrap(), "ny-0-3");
//! assert_eq!(spec.link.name(), "New York~0:3");
//! ```
#![deny(missing_docs)]

pub mod plan;
pub mod schedule;

use std::path::Path;

use anyhow::{bail, Context, Result};
use skyclock_sky::scenario::BUILTIN_SCENARIOS;
use skyclock_sky::{Link, SatId, Scenario, Station};
use skyclock_wire::{LinkId, Party};

/// Loads a built-in scenario by name, or a TOML scenario file by path.
pub fn load_scenario(name_or_path: &str) -> Result<Scenario> {
    if let Some(s) = Scenario::builtin(name_or_path) {
        return Ok(s);
    }
    let path = Path::new(name_or_path);
    if !path.exists() {
        bail!(
            "no built-in scenario or file named {name_or_path:?} (built-ins: {})",
            BUILTIN_SCENARIOS.join(", ")
        );
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    Scenario::from_toml_str(&text).with_context(|| format!("in scenario file {}", path.display()))
}

/// A served link: its id on the wire and its two ends.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSpec {
    /// The link id of its service names.
    pub id: LinkId,
    /// The link.
    pub link: Link,
}

impl LinkSpec {
    /// Parses `ID=A~B`: A a station (catalogue name or `LAT,LON`) or a satellite `M:K`, B a
    /// satellite `M:K`; for example `ny-0-3=New York~0:3` or `isl=0:3~1:3`.
    pub fn parse(text: &str, s: &Scenario) -> Result<LinkSpec> {
        let (id, ends) = text
            .split_once('=')
            .with_context(|| format!("link {text:?}: expected ID=A~B, e.g. ny-0-3=New York~0:3"))?;
        let (a, b) = ends
            .split_once('~')
            .with_context(|| format!("link {text:?}: expected A~B after '='"))?;
        let id = LinkId::new(id.trim()).with_context(|| format!("link {text:?}"))?;
        let c = skyclock_sky::Constellation::new(s);
        let sat = |t: &str| -> Result<SatId> { Ok(c.check(SatId::parse(t)?)?) };
        let sat_b = sat(b).with_context(|| format!("link {text:?}: end B"))?;
        let link = match SatId::parse(a) {
            Ok(_) => Link::between_sats(
                sat(a).with_context(|| format!("link {text:?}: end A"))?,
                sat_b,
            ),
            Err(_) => Link::Ground {
                station: Station::parse(a.trim(), s)
                    .with_context(|| format!("link {text:?}: end A"))?,
                sat: sat_b,
            },
        };
        Ok(LinkSpec { id, link })
    }
}

/// Parses every `--link ID=A~B` of a command line ([`LinkSpec::parse`]); an id given twice is
/// refused, since every service name of a link holds its id.
pub fn parse_links(texts: &[String], s: &Scenario) -> Result<Vec<LinkSpec>> {
    let mut out: Vec<LinkSpec> = Vec::with_capacity(texts.len());
    for t in texts {
        let spec = LinkSpec::parse(t, s)?;
        if let Some(first) = out.iter().find(|l| l.id == spec.id) {
            bail!(
                "link {t:?}: id {} is already the id of link {}; every link needs its own id",
                spec.id,
                first.link.name()
            );
        }
        out.push(spec);
    }
    Ok(out)
}

/// A one-way delay injected into one party's receiving channel of one link,
/// `LINK:PARTY:PS` (`skyclock-source --inject-delay`): the asymmetric-delay attack on two-way
/// time transfer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectedDelay {
    /// The link.
    pub link: LinkId,
    /// The party whose remote (receiving) channel is delayed.
    pub party: Party,
    /// The delay, ps (negative advances the tags).
    pub delay_ps: f64,
}

impl InjectedDelay {
    /// Parses `LINK:PARTY:PS`, e.g. `isl-1:a:1000`.
    pub fn parse(text: &str) -> Result<InjectedDelay> {
        let mut parts = text.splitn(3, ':');
        let (Some(link), Some(party), Some(ps)) = (parts.next(), parts.next(), parts.next()) else {
            bail!("{text:?}: expected LINK:PARTY:PS, e.g. isl-1:a:1000");
        };
        let delay_ps: f64 = ps
            .trim()
            .parse()
            .with_context(|| format!("{text:?}: delay {ps:?} is not a number of ps"))?;
        if !delay_ps.is_finite() || delay_ps.abs() > 1e12 {
            bail!("{text:?}: delay {delay_ps} ps is beyond 1 s");
        }
        Ok(InjectedDelay {
            link: LinkId::new(link.trim()).with_context(|| format!("{text:?}: link id"))?,
            party: Party::from_name(party.trim()).with_context(|| format!("{text:?}: party"))?,
            delay_ps,
        })
    }

    /// How much the delay moves delta = (T_AB - T_BA) / 2, ps: a delay towards A lengthens
    /// T_BA (docs/model.md section 8, instrument delays), one towards B lengthens T_AB.
    pub fn delta_bias_ps(&self) -> f64 {
        match self.party {
            Party::A => -self.delay_ps / 2.0,
            Party::B => self.delay_ps / 2.0,
        }
    }
}

/// The indices `k` of the states a geometry service publishes at `k * step_s` for a run from
/// `at_s` for `duration_s`, s: from a step before the start less the lead (the time the
/// sources' A side emulates ahead) to a step past the end plus the lead, so that every time of
/// the run lies between two states. Indices before the epoch are left out: the wire carries no
/// sim time below 0 ([`skyclock_wire::simtime`]), and no photon of the run is tagged there.
pub fn state_steps(
    at_s: f64,
    duration_s: f64,
    lead_s: f64,
    step_s: f64,
) -> std::ops::RangeInclusive<i64> {
    let first = ((at_s - lead_s) / step_s).floor() as i64 - 1;
    let last = ((at_s + duration_s + lead_s) / step_s).ceil() as i64 + 1;
    first.max(0)..=last
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_id_given_twice_is_refused() {
        let s = Scenario::builtin("single-orbit").unwrap();
        let two = ["a=New York~0:3".to_owned(), "b=Montreal~0:3".to_owned()];
        assert_eq!(parse_links(&two, &s).unwrap().len(), 2);
        let dup = ["a=New York~0:3".to_owned(), "a=Montreal~0:4".to_owned()];
        let e = parse_links(&dup, &s).unwrap_err().to_string();
        assert!(e.contains("id a is already"), "{e}");
    }

    #[test]
    fn injected_delays_parse_and_bias_delta_by_half() {
        let d = InjectedDelay::parse("isl-1:a:1000").unwrap();
        assert_eq!(d.link.as_str().unwrap(), "isl-1");
        assert_eq!((d.party, d.delay_ps), (Party::A, 1000.0));
        assert_eq!(d.delta_bias_ps(), -500.0);
        assert_eq!(
            InjectedDelay::parse("l:b:-20").unwrap().delta_bias_ps(),
            -10.0
        );
        for bad in ["l:a", "l:c:5", "l:a:x", "l:a:1e13", "bad/id:a:5"] {
            assert!(InjectedDelay::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn states_cover_the_run_and_never_precede_the_epoch() {
        // 16 075 s for 20 s, lead 2 s, step 1 s: 16 072 (a step before 16 073) to 16 098.
        assert_eq!(state_steps(16_075.0, 20.0, 2.0, 1.0), 16_072..=16_098);
        // A start within the lead of the epoch: the first state is the epoch's, not k = -3.
        assert_eq!(state_steps(0.5, 1.0, 2.0, 1.0), 0..=5);
        assert_eq!(*state_steps(0.0, 1.0, 0.0, 1.0).start(), 0);
    }

    #[test]
    fn link_specs_parse_ground_and_sat_links() {
        let s = Scenario::builtin("single-orbit").unwrap();
        let g = LinkSpec::parse("l0=new york~0:3", &s).unwrap();
        assert!(matches!(
            g.link,
            Link::Ground {
                sat: SatId { orbit: 0, index: 3 },
                ..
            }
        ));
        let isl = LinkSpec::parse("isl=0:4~0:3", &s).unwrap();
        assert_eq!(isl.link.name(), "0:3~0:4");
        assert!(LinkSpec::parse("no-equals", &s).is_err());
        assert!(LinkSpec::parse("bad/id=New York~0:3", &s).is_err());
        assert!(LinkSpec::parse("l=New York~x", &s).is_err());
    }
}
