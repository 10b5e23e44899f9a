//! What skyclock's world-side services share: `skyclock-source` and `skyclock-geometry`
//! evaluate the world (the sky model, the photon emulator, the nodes' clocks); the correlator
//! never does, and must not depend on this crate.
//!
//! - [`load_scenario`] and [`LinkSpec`]: the scenario and the links, from the command line.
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

use std::path::Path;

use anyhow::{bail, Context, Result};
use skyclock_sky::scenario::BUILTIN_SCENARIOS;
use skyclock_sky::{Link, SatId, Scenario, Station};
use skyclock_wire::LinkId;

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

#[cfg(test)]
mod tests {
    use super::*;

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
