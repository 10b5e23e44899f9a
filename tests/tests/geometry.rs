//! The geometry service answers request-response queries (issue 4): a query at a published
//! step's time returns that step's state bit for bit, a query between steps returns the sky
//! model's state at that time, and an unknown link is refused with its status.

use std::time::Duration;

use iceoryx2::prelude::*;
use skyclock_tests::{LinkArgs, Run};
use skyclock_wire::ports::{
    create_node, message_subscriber, open_message_service, open_query_service, open_wakeup_service,
    query_client,
};
use skyclock_wire::qos::{EventQos, PubSubQos, RequestResponseQos};
use skyclock_wire::{names, LinkId, LinkStateMsg, LinkStateQuery, QueryStatus, RunId};

const DEADLINE: Duration = Duration::from_secs(120);
/// Polls of 1 ms for a message that is on its way.
const MAX_POLLS: usize = 20_000;

#[test]
fn the_geometry_service_answers_link_state_queries() {
    let link = "geo";
    let l = LinkArgs {
        link: link.into(),
        duration_s: 4.0,
        seed: 1,
    };
    let mut run = Run::new("geo", &[link], DEADLINE);
    let run_id = RunId::new(&run.id).unwrap();
    let node = create_node(
        &format!("skyclock-test-geo-{}", run.id),
        SignalHandlingMode::Disabled,
    )
    .unwrap();
    let ls = open_message_service::<LinkStateMsg>(
        &node,
        &names::link_state(&run_id).unwrap(),
        &PubSubQos::LINK_STATE,
    )
    .unwrap();
    let states_sub = message_subscriber(&ls, &PubSubQos::LINK_STATE).unwrap();
    let g = run.spawn("geometry", "skyclock-geometry", &l.geometry(&run));

    // Every published state (at speed max they all come at once, after our subscriber).
    let mut states = Vec::new();
    for _ in 0..MAX_POLLS {
        while let Some(s) = states_sub.receive().unwrap() {
            states.push(*s.payload());
        }
        if states.len() >= 8 {
            break;
        }
        assert!(run.running(g), "geometry stopped early");
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(states.len() >= 8, "{} states", states.len());

    let q_name = names::link_state_query(&run_id).unwrap();
    let q_service =
        open_query_service(&node, &q_name, &RequestResponseQos::LINK_STATE_QUERY).unwrap();
    let client = query_client(&q_service).unwrap();
    let notifier = open_wakeup_service(&node, &q_name, &EventQos::WAKEUP)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let ask = |link_id: LinkId, sim_time_ps: u64| {
        let pending = client
            .send_copy(LinkStateQuery {
                link_id,
                sim_time_ps,
            })
            .unwrap();
        notifier.notify().unwrap();
        for _ in 0..MAX_POLLS {
            if let Some(r) = pending.receive().unwrap() {
                return *r.payload();
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        panic!("no reply to a query within {MAX_POLLS} ms");
    };
    let id = LinkId::new(link).unwrap();
    for s in [
        &states[1],
        &states[states.len() / 2],
        &states[states.len() - 2],
    ] {
        let r = ask(id, s.sim_time_ps);
        assert_eq!(r.status().unwrap(), QueryStatus::Ok);
        assert_eq!(
            format!("{:?}", r.state),
            format!("{s:?}"),
            "a query at a step's time gives the published state"
        );
    }
    // Between two steps: the state moves on, between its neighbours (the range changes
    // monotonically over a second of a pass).
    let (s0, s1) = (&states[2], &states[3]);
    let mid = ask(id, (s0.sim_time_ps + s1.sim_time_ps) / 2);
    assert_eq!(mid.status().unwrap(), QueryStatus::Ok);
    assert_eq!(mid.state.sim_time_ps, (s0.sim_time_ps + s1.sim_time_ps) / 2);
    let (lo, hi) = (s0.range_m.min(s1.range_m), s0.range_m.max(s1.range_m));
    assert!(
        lo < mid.state.range_m && mid.state.range_m < hi,
        "{lo} < {} < {hi}",
        mid.state.range_m
    );
    let unknown = ask(LinkId::new("nope").unwrap(), s0.sim_time_ps);
    assert_eq!(unknown.status().unwrap(), QueryStatus::UnknownLink);

    // The operator's client, `skyclock-ctl query`, gets the same state.
    let at_s = (s1.sim_time_ps as f64 * 1e-12).to_string();
    let (out, ok) = run.ctl(&[
        "query", "--run-id", &run.id, "--link", link, "--at-s", &at_s, "--format", "json",
    ]);
    assert!(ok, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["sim_time_ps"], s1.sim_time_ps);
    assert_eq!(v["range_m"].as_f64().unwrap(), s1.range_m);
    assert_eq!(v["range_rate_mps"].as_f64().unwrap(), s1.range_rate_mps);
    let (out, ok) = run.ctl(&[
        "query", "--run-id", &run.id, "--link", "nope", "--at-s", &at_s,
    ]);
    assert!(!ok, "an unknown link is an error: {out}");
    // The same instant as UTC, through the scenario's epoch (J2000 by default), whole
    // milliseconds as the states' grid is.
    use skyclock_sky::orbit::{format_utc, parse_utc};
    let epoch = parse_utc(skyclock_sky::scenario::DEFAULT_EPOCH_UTC).unwrap();
    let utc = format_utc(epoch + hifitime::Duration::from_seconds(s1.sim_time_ps as f64 * 1e-12));
    let (by_utc, ok) = run.ctl(&[
        "query", "--run-id", &run.id, "--link", link, "--at", &utc, "--format", "json",
    ]);
    assert!(ok, "{by_utc}");
    let w: serde_json::Value = serde_json::from_str(&by_utc).unwrap();
    assert_eq!(w, v, "--at {utc} against --at-s {at_s}");

    // The subscriber leaves, and so does the service.
    drop(states_sub);
    run.wait_ok(g);
    let log = std::fs::read_to_string(run.dir.join("geometry.log")).unwrap();
    assert!(log.contains("8 queries answered"), "{log}");
}
