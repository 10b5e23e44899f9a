//! Process-level tests of the pipeline: the real binaries over iceoryx2, each run namespaced,
//! watched and cleaned up (see `skyclock_tests`).

use std::path::Path;
use std::time::Duration;

use iceoryx2::prelude::*;
use skyclock_photons::{Clock, ClockSpec, LinkConfig};
use skyclock_tests::{assert_locked_within_sigmas, read_json, truth, truth_at, LinkArgs, Run};
use skyclock_wire::ports::{create_node, message_publisher, open_message_service, DiscardCounter};
use skyclock_wire::qos::PubSubQos;
use skyclock_wire::{names, LinkId, RunId, TruthMsg};

/// Bound on one run of a few seconds of sim time on a loaded 2-core machine.
const DEADLINE: Duration = Duration::from_secs(240);

/// Starts correlator, geometry and both sources of `l` in `run`; returns their indices.
fn start(run: &mut Run, l: &LinkArgs, out: &Path) -> [usize; 4] {
    std::fs::create_dir_all(out).unwrap();
    let c = run.spawn("correlator", "skyclock-correlator", &l.correlator(run, out));
    let g = run.spawn("geometry", "skyclock-geometry", &l.geometry(run));
    let a = run.spawn("source-a", "skyclock-source", &l.source(run, "a"));
    let b = run.spawn("source-b", "skyclock-source", &l.source(run, "b"));
    [c, g, a, b]
}

/// Runs the link to the end and returns the correlator's output directory.
fn run_to_end(run: &mut Run, l: &LinkArgs, out: &Path) {
    let [c, g, a, b] = start(run, l, out);
    run.wait_ok(a);
    run.wait_ok(b);
    run.wait_ok(c);
    // The geometry service leaves once its subscriber is gone.
    run.wait_ok(g);
}

#[test]
fn an_end_to_end_run_recovers_the_injected_delta_within_three_sigma() {
    let l = LinkArgs {
        link: "e2e".into(),
        duration_s: 4.0,
        seed: 7,
    };
    let mut run = Run::new("e2e", &["e2e"], DEADLINE);
    let out = run.dir.join("out");
    run_to_end(&mut run, &l, &out);
    let report = read_json(&out.join("report.json"));
    let link = &report["links"][0];
    assert_eq!(link["link"], "e2e");
    assert_eq!(link["status"], "locked", "{link}");
    assert_eq!(link["batches_lost"], 0, "{link}");
    for key in ["ipc_ns", "processing_ns", "end_to_end_ns"] {
        assert!(
            report["latency"][key]["count"].as_u64().unwrap() > 0,
            "{key}"
        );
    }
    // The truth is the injected offset (4.2 us plus 3e-10 of drift since the epoch) plus the
    // two nodes' clock noise: the realistic scenario (the sources' default) gives New York an
    // active maser and 0:3 space rubidium, each node's noise keyed by its own seed. Each
    // clock is evaluated here on its own, from the scenario and the link's shared seed.
    let truth = truth(&run);
    let scenario = skyclock_world::load_scenario("realistic").unwrap();
    let spec = skyclock_world::LinkSpec::parse(&l.spec(), &scenario).unwrap();
    let cfg = LinkConfig::from_sky(&scenario, &spec.link, l.seed);
    assert_eq!(cfg.a.clock.spec, ClockSpec::preset("active-maser").unwrap());
    assert_eq!(
        cfg.b.clock.spec,
        ClockSpec::preset("space-rubidium").unwrap()
    );
    let (clock_a, clock_b) = (
        Clock::new(cfg.a.clock, cfg.a.node_seed),
        Clock::new(cfg.b.clock, cfg.b.node_seed),
    );
    let mut largest_noise = 0.0_f64;
    for &(b_time, tr) in &truth {
        // B's true instant: its reading less the injected offset and drift (leaving out the
        // noise, at most a few ns, moves the instant by too little to change either clock).
        let t = (b_time as f64 - 4.2e6) / (1.0 + 3e-10);
        let noise = clock_b.correction_ps(t) - clock_a.correction_ps(t);
        largest_noise = largest_noise.max(noise.abs());
        assert!(
            (tr - (4.2e6 + 3e-10 * t + noise)).abs() < 1.0,
            "the truth {tr} at {b_time} is the injected offset plus the clocks' noise {noise}"
        );
    }
    // The clocks' noise is really in the truth: at 16 075 s from the epoch it is far above
    // the 1 ps of the check.
    assert!(largest_noise > 10.0, "clock noise {largest_noise} ps");
    // Every locked estimate against the truth at its reference time, within 3 sigma.
    assert_locked_within_sigmas(&out.join("estimates-e2e.csv"), &truth, 20);
    let last = report["links"][0]["delta_est_ps"].as_f64().unwrap();
    let t_last = report["links"][0]["reference_time_ps"].as_u64().unwrap();
    let sigma = report["links"][0]["sigma_ps"].as_f64().unwrap();
    assert!((last - truth_at(&truth, t_last)).abs() <= 3.0 * sigma);
}

#[test]
fn the_correlators_estimates_do_not_change_when_the_truth_service_carries_garbage() {
    let l = LinkArgs {
        link: "tg".into(),
        duration_s: 3.0,
        seed: 11,
    };
    let mut clean = Run::new("tgc", &["tg"], DEADLINE);
    let out_clean = clean.dir.join("out");
    run_to_end(&mut clean, &l, &out_clean);

    let mut dirty = Run::new("tgd", &["tg"], DEADLINE);
    let out_dirty = dirty.dir.join("out");
    // A second truth publisher, in this process, with wrong values on the run's truth service.
    let node = create_node(
        &format!("skyclock-test-garbage-{}", dirty.id),
        SignalHandlingMode::Disabled,
    )
    .unwrap();
    let run_id = RunId::new(&dirty.id).unwrap();
    let link = LinkId::new("tg").unwrap();
    let svc = open_message_service::<TruthMsg>(
        &node,
        &names::truth(&run_id, &link).unwrap(),
        &PubSubQos::TRUTH,
    )
    .unwrap();
    let discards = DiscardCounter::default();
    let garbage =
        message_publisher(&svc, &PubSubQos::TRUTH, Duration::from_millis(1), &discards).unwrap();
    let [c, g, a, b] = start(&mut dirty, &l, &out_dirty);
    let mut sent = 0u64;
    while dirty.running(a) || dirty.running(b) {
        garbage
            .send_copy(TruthMsg {
                link_id: link,
                b_time_ps: sent * 1_000_000,
                delta_ps: -1e9 - sent as f64,
                t_ab_ps: f64::NAN,
                t_ba_ps: 1e12,
                range_rate_mps: 7e3,
                nonreciprocity_ps: -5e5,
            })
            .unwrap();
        sent += 1;
        // The correlator never subscribes to the truth.
        assert_eq!(svc.dynamic_config().number_of_subscribers(), 0);
        std::thread::sleep(Duration::from_millis(5));
    }
    dirty.wait_ok(a);
    dirty.wait_ok(b);
    dirty.wait_ok(c);
    dirty.wait_ok(g);
    assert!(sent > 0);
    let e_clean = std::fs::read_to_string(out_clean.join("estimates-tg.csv")).unwrap();
    let e_dirty = std::fs::read_to_string(out_dirty.join("estimates-tg.csv")).unwrap();
    assert!(e_clean.lines().count() > 10);
    assert!(e_clean.contains(",locked,"));
    assert_eq!(
        e_clean, e_dirty,
        "estimates differ with garbage on the truth service"
    );
    for r in [&out_clean, &out_dirty] {
        assert_eq!(
            read_json(&r.join("report.json"))["links"][0]["batches_lost"],
            0
        );
    }
}

#[test]
fn no_shared_memory_of_the_run_is_left_even_after_kill_9() {
    let l = LinkArgs {
        link: "shm".into(),
        duration_s: 30.0,
        seed: 3,
    };
    // A normal run, cleaned up: nothing left.
    {
        let mut run = Run::new("shm", &["shm"], DEADLINE);
        let short = LinkArgs {
            link: "shm".into(),
            duration_s: 1.5,
            seed: 3,
        };
        let out = run.dir.join("out");
        run_to_end(&mut run, &short, &out);
        run.cleanup();
        assert_eq!(run.leftovers(), Vec::<String>::new());
    }
    // Every process killed with SIGKILL mid-run: the cleanup still leaves nothing.
    let mut run = Run::new("shk", &["shm"], DEADLINE);
    let out = run.dir.join("out");
    let procs = start(&mut run, &l, &out);
    // Mid-run: once the correlator has written a few estimates.
    let csv = out.join("estimates-shm.csv");
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 5 {
        assert!(run.running(procs[0]), "the correlator stopped early");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        !run.leftovers().is_empty(),
        "the run's services exist while it runs"
    );
    for &p in &procs {
        run.signal(p, libc::SIGKILL);
    }
    for &p in &procs {
        run.wait(p);
    }
    run.cleanup();
    assert_eq!(run.leftovers(), Vec::<String>::new());
}
