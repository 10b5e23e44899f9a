//! The one service-name scheme of skyclock. Every name starts with `skyclock/<run>/`, so two
//! runs on one host never share a service:
//!
//! | service | name | payload |
//! |---|---|---|
//! | timestamp batches | `skyclock/<run>/link/<link>/<party>/<channel>` | `[u64]` + [`BatchHeader`](crate::BatchHeader) |
//! | predicted link states, all links | `skyclock/<run>/link-state` | [`LinkStateMsg`](crate::LinkStateMsg) |
//! | link-state queries (request-response) | `skyclock/<run>/link-state-query` | [`LinkStateQuery`](crate::LinkStateQuery) -> [`LinkStateReply`](crate::LinkStateReply) |
//! | sync estimates of one link | `skyclock/<run>/estimates/<link>` | [`SyncEstimateMsg`](crate::SyncEstimateMsg) |
//! | emulator truth of one link | `skyclock/<run>/truth/<link>` | [`TruthMsg`](crate::TruthMsg) |
//!
//! `<party>` is `a` or `b` and `<channel>` is `local` or `remote` (their
//! [`name`](crate::Party::name)s). Run and link ids follow [`validate_id`](crate::validate_id).
//! Each publish-subscribe service has an event service of the same name, on which publishers
//! notify after sending so that subscribers can sleep in a WaitSet.

use iceoryx2::prelude::ServiceName;

use crate::error::NameError;
use crate::ids::{Channel, LinkId, Party, RunId};

/// The first component of every skyclock service name.
pub const PREFIX: &str = "skyclock";

fn id_str<'a>(what: &'static str, s: Result<&'a str, NameError>) -> Result<&'a str, NameError> {
    s.map_err(|e| match e {
        NameError::BadLength { len, max, .. } => NameError::BadLength { what, len, max },
        NameError::BadCharacter { at, found, .. } => NameError::BadCharacter { what, at, found },
        other => other,
    })
}

/// The name of the batch service of one party's channel on one link:
/// `skyclock/<run>/link/<link>/<party>/<channel>`.
pub fn batch(
    run: &RunId,
    link: &LinkId,
    party: Party,
    channel: Channel,
) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/link/{}/{}/{}",
        id_str("run id", run.as_str())?,
        id_str("link id", link.as_str())?,
        party.name(),
        channel.name()
    ))
}

/// The name of the compact (bridged) form of a batch stream, which `skyclock-bridge` carries
/// between hosts ([`crate::CompactBatchHeader`] over a `[u8]` slice):
/// `skyclock/<run>/bridge/<link>/<party>/<channel>`.
pub fn compact_batch(
    run: &RunId,
    link: &LinkId,
    party: Party,
    channel: Channel,
) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/bridge/{}/{}/{}",
        id_str("run id", run.as_str())?,
        id_str("link id", link.as_str())?,
        party.name(),
        channel.name()
    ))
}

/// The name of the readiness beacon of an importing bridge for one party of one link
/// ([`crate::BridgeBeaconMsg`]): `skyclock/<run>/bridge/<link>/<party>/ready`. The exporting
/// bridge starts reading the party's streams once a beacon has crossed.
pub fn bridge_beacon(run: &RunId, link: &LinkId, party: Party) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/bridge/{}/{}/ready",
        id_str("run id", run.as_str())?,
        id_str("link id", link.as_str())?,
        party.name(),
    ))
}

/// The prefix of every service a run's bridges carry between hosts: `skyclock/<run>/bridge/`.
pub fn bridge_prefix(run: &RunId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/bridge/",
        id_str("run id", run.as_str())?
    ))
}

/// The name of the link-state service of a run (all links on one service):
/// `skyclock/<run>/link-state`.
pub fn link_state(run: &RunId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/link-state",
        id_str("run id", run.as_str())?
    ))
}

/// The name of the sync-session service of a run ([`crate::SessionMsg`], all links on one
/// service): `skyclock/<run>/sessions`.
pub fn sessions(run: &RunId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/sessions",
        id_str("run id", run.as_str())?
    ))
}

/// The name of the geometry service's request-response service of a run, which answers
/// [`crate::LinkStateQuery`]s (its wake-up event service has the same name):
/// `skyclock/<run>/link-state-query`.
pub fn link_state_query(run: &RunId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/link-state-query",
        id_str("run id", run.as_str())?
    ))
}

/// The name of the sync-estimate service of one link: `skyclock/<run>/estimates/<link>`.
pub fn estimates(run: &RunId, link: &LinkId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/estimates/{}",
        id_str("run id", run.as_str())?,
        id_str("link id", link.as_str())?
    ))
}

/// The name of the time scale's output service ([`crate::TimescaleMsg`]):
/// `skyclock/<run>/timescale`.
pub fn timescale(run: &RunId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/timescale",
        id_str("run id", run.as_str())?
    ))
}

/// The name of the truth service of one link: `skyclock/<run>/truth/<link>`.
pub fn truth(run: &RunId, link: &LinkId) -> Result<String, NameError> {
    Ok(format!(
        "{PREFIX}/{}/truth/{}",
        id_str("run id", run.as_str())?,
        id_str("link id", link.as_str())?
    ))
}

/// The iceoryx2 node name of a skyclock process in a run: `<process>@<run>`, or
/// `<process>@<run>/<detail>/...` when one process kind runs several times in a run (a source
/// per link and party). Ids cannot hold `@` or `/`, so [`node_run`] reads the run back without
/// ambiguity: run `x` never claims the nodes of run `y-x` or `x-1`.
pub fn node(process: &str, run: &RunId, detail: &[&str]) -> Result<String, NameError> {
    let mut name = format!("{process}@{}", id_str("run id", run.as_str())?);
    for d in detail {
        name.push('/');
        name.push_str(d);
    }
    Ok(name)
}

/// The run id of a node name built by [`node`], or `None` for any other name.
pub fn node_run(node_name: &str) -> Option<&str> {
    let (_, rest) = node_name.split_once('@')?;
    let run = rest.split('/').next()?;
    crate::validate_id("run id", run).ok()?;
    Some(run)
}

/// Converts a built name into iceoryx2's [`ServiceName`].
pub fn service_name(name: &str) -> Result<ServiceName, NameError> {
    ServiceName::new(name).map_err(|e| NameError::Rejected {
        name: name.to_owned(),
        reason: format!("{e:?}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::LABEL_CAPACITY;

    fn run() -> RunId {
        RunId::new("r42").unwrap()
    }

    fn link() -> LinkId {
        LinkId::new("gs0-sat12").unwrap()
    }

    #[test]
    fn node_names_belong_to_exactly_one_run() {
        let x = RunId::new("x").unwrap();
        let y_x = RunId::new("y-x").unwrap();
        let x_1 = RunId::new("x-1").unwrap();
        let a = node("skyclock-source", &y_x, &["ny-0-3", "a"]).unwrap();
        assert_eq!(a, "skyclock-source@y-x/ny-0-3/a");
        assert_eq!(node_run(&a), Some("y-x"));
        let b = node("skyclock-geometry", &x_1, &[]).unwrap();
        assert_eq!(node_run(&b), Some("x-1"));
        let c = node("skyclock-geometry", &x, &[]).unwrap();
        assert_eq!(node_run(&c), Some(x.as_str().unwrap()));
        // The old scheme's names, and foreign ones, belong to no run.
        assert_eq!(node_run("skyclock-geometry-x"), None);
        assert_eq!(node_run("iox2-something"), None);
    }

    #[test]
    fn names_follow_the_documented_scheme() {
        assert_eq!(
            batch(&run(), &link(), Party::A, Channel::Local).unwrap(),
            "skyclock/r42/link/gs0-sat12/a/local"
        );
        assert_eq!(
            batch(&run(), &link(), Party::B, Channel::Remote).unwrap(),
            "skyclock/r42/link/gs0-sat12/b/remote"
        );
        assert_eq!(link_state(&run()).unwrap(), "skyclock/r42/link-state");
        assert_eq!(
            link_state_query(&run()).unwrap(),
            "skyclock/r42/link-state-query"
        );
        assert_eq!(
            estimates(&run(), &link()).unwrap(),
            "skyclock/r42/estimates/gs0-sat12"
        );
        assert_eq!(
            truth(&run(), &link()).unwrap(),
            "skyclock/r42/truth/gs0-sat12"
        );
    }

    #[test]
    fn the_four_streams_of_a_link_and_two_runs_never_share_a_name() {
        let mut names = Vec::new();
        for r in ["r1", "r2"] {
            let r = RunId::new(r).unwrap();
            for &p in Party::ALL {
                for &c in Channel::ALL {
                    names.push(batch(&r, &link(), p, c).unwrap());
                }
            }
            names.push(link_state(&r).unwrap());
            names.push(link_state_query(&r).unwrap());
            names.push(estimates(&r, &link()).unwrap());
            names.push(truth(&r, &link()).unwrap());
        }
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n);
    }

    #[test]
    fn the_longest_names_are_accepted_by_iceoryx2() {
        let r = RunId::new(&"r".repeat(LABEL_CAPACITY)).unwrap();
        let l = LinkId::new(&"l".repeat(LABEL_CAPACITY)).unwrap();
        let name = batch(&r, &l, Party::B, Channel::Remote).unwrap();
        assert_eq!(service_name(&name).unwrap().as_str(), name);
    }

    #[test]
    fn iceoryx2_reserved_prefix_is_rejected() {
        assert!(matches!(
            service_name("iox2://x"),
            Err(NameError::Rejected { .. })
        ));
    }
}
