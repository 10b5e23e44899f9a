//! The network time scale live (issue 10): two cities sync with one satellite, each link is
//! correlated, and `skyclock-timescale` gives the cities one time. Judged by the emulator's
//! truth, which the time scale never sees: the pair's offset `x_Montreal - x_NewYork` is the
//! difference of the two links' true deltas (each `x_sat - x_station`) at the same satellite
//! time.

use std::time::Duration;

use skyclock_tests::{read_csv, read_json, set_arg, truth_at, LinkArgs, Run};

/// Bound on one run of a few seconds of sim time on a loaded 2-core machine.
const DEADLINE: Duration = Duration::from_secs(300);

/// B's truth CSV of one link as `(b_time_ps, delta_ps)` rows.
fn truth_of(run: &Run, link: &str) -> Vec<(u64, f64)> {
    read_csv(&run.dir.join(format!("truth-{link}.csv")))
        .iter()
        .map(|r| {
            (
                r["b_time_ps"].parse().unwrap(),
                r["delta_ps"].parse().unwrap(),
            )
        })
        .collect()
}

/// One link of a test run: its id, its ends, its photons' seed, and one-way delays injected
/// into it (`--inject-delay`).
struct TestLink {
    id: &'static str,
    ends: &'static str,
    seed: u64,
    inject: &'static [&'static str],
}

/// Runs the correlator, the time scale (with `pair`), the geometry and both sources of every
/// link for 4 s of sim time, to the end; returns the run and its output directory.
fn run_timescale(tag: &str, links: &[TestLink], pair: [&str; 2]) -> (Run, std::path::PathBuf) {
    run_timescale_with(tag, links, pair, 4.0, &[], &[])
}

/// [`run_timescale`] for `duration_s`, with `source_args` (flag, value pairs) set on every
/// source and `geometry_args` on the geometry service.
fn run_timescale_with(
    tag: &str,
    links: &[TestLink],
    pair: [&str; 2],
    duration_s: f64,
    source_args: &[&str],
    geometry_args: &[&str],
) -> (Run, std::path::PathBuf) {
    let ids: Vec<&str> = links.iter().map(|l| l.id).collect();
    let mut run = Run::new(tag, &ids, DEADLINE);
    let out = run.dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let specs: Vec<String> = links
        .iter()
        .map(|l| format!("{}={}", l.id, l.ends))
        .collect();
    let base = LinkArgs {
        link: ids.join(","),
        duration_s,
        seed: 1,
    };
    let c = run.spawn(
        "correlator",
        "skyclock-correlator",
        &base.correlator(&run, &out),
    );
    let mut ts = vec![
        "--run-id".to_string(),
        run.id.clone(),
        "--pair".into(),
        pair[0].into(),
        "--pair".into(),
        pair[1].into(),
        "--step-s".into(),
        "0.1".into(),
        "--out-dir".into(),
        out.display().to_string(),
        "--report".into(),
        out.join("timescale.json").display().to_string(),
        "--exit-when-idle".into(),
    ];
    let mut geo = base.geometry(&run);
    geo.retain(|a| !a.contains('~') && a != "--link");
    for s in &specs {
        ts.extend(["--link".into(), s.clone()]);
        geo.extend(["--link".into(), s.clone()]);
    }
    // The correlator and the time scale.
    set_arg(&mut geo, "--expect-subscribers", "2");
    for pair in geometry_args.chunks(2) {
        set_arg(&mut geo, pair[0], pair[1]);
    }
    let t = run.spawn("timescale", "skyclock-timescale", &ts);
    let g = run.spawn("geometry", "skyclock-geometry", &geo);
    let mut sources = Vec::new();
    for (tl, spec) in links.iter().zip(&specs) {
        let l = LinkArgs {
            link: tl.id.to_string(),
            duration_s,
            seed: tl.seed,
        };
        for party in ["a", "b"] {
            let mut args = l.source(&run, party);
            set_arg(&mut args, "--link", spec);
            if party == "b" {
                let path = run.dir.join(format!("truth-{}.csv", tl.id));
                set_arg(&mut args, "--truth-csv", &path.display().to_string());
            }
            let log = run.dir.join(format!("published-{}-{party}.csv", tl.id));
            set_arg(&mut args, "--publish-log", &log.display().to_string());
            for d in tl.inject {
                args.extend(["--inject-delay".into(), d.to_string()]);
            }
            for pair in source_args.chunks(2) {
                set_arg(&mut args, pair[0], pair[1]);
            }
            let name = format!("source-{}-{party}", tl.id);
            sources.push(run.spawn(&name, "skyclock-source", &args));
        }
    }
    for p in sources {
        run.wait_ok(p);
    }
    run.wait_ok(c);
    run.wait_ok(t);
    run.wait_ok(g);
    (run, out)
}

/// Asserts a link's counts against the geometry service's plan in the time scale's report:
/// sessions planned, locked and missed, unplanned estimates and those refused as not visible.
fn assert_plan(link: &serde_json::Value, want: [u64; 5]) {
    let plan = &link["sessions"];
    let got = ["planned", "locked", "missed", "unplanned", "not_visible"]
        .map(|k| plan[k].as_u64().unwrap_or(u64::MAX));
    assert_eq!(got, want, "{link}");
}

/// Judges the pair's rows of `out` against `truth(t_ps)`: every tied step within 5 sigma,
/// 95 % within 3, sub-nanosecond, and, with `max_mean_z2`, mean z^2 below it (successive steps
/// share estimates, so z^2 is not independent step to step; in sessions a sigma too small by
/// sqrt(2) would still double it, but through a holdover every step of a gap carries the same
/// frequency error, one draw, and a mean over them says little). Returns the tied steps.
fn judge_pair(
    out: &std::path::Path,
    truth: impl Fn(u64) -> f64,
    max_mean_z2: Option<f64>,
) -> usize {
    let rows = read_csv(&out.join("timescale-pair.csv"));
    let (mut n, mut within, mut z2) = (0usize, 0usize, 0.0);
    for r in &rows {
        let offset: f64 = r["offset_ps"].parse().unwrap();
        if !offset.is_finite() {
            continue; // Before both nodes are tied, the pair has no offset.
        }
        let sigma: f64 = r["sigma_ps"].parse().unwrap();
        let t_ps = (r["t_s"].parse::<f64>().unwrap() * 1e12) as u64;
        let z = (offset - truth(t_ps)) / sigma;
        assert!(
            z.abs() <= 5.0,
            "t {t_ps}: offset {offset} truth {} sigma {sigma}",
            truth(t_ps)
        );
        assert!(sigma < 1000.0 && r["sub_ns"] == "1", "{r:?}");
        within += usize::from(z.abs() <= 3.0);
        z2 += z * z;
        n += 1;
    }
    assert!(n >= 15, "{n} tied steps of {}", rows.len());
    assert!(
        within as f64 >= 0.95 * n as f64,
        "{within} of {n} within 3 sigma"
    );
    if let Some(max) = max_mean_z2 {
        assert!(z2 / (n as f64) < max, "mean z^2 {}", z2 / n as f64);
    }
    n
}

#[test]
fn two_cities_share_one_time_through_a_satellite_within_honest_sigmas() {
    // New York and Montreal to the same satellite of the realistic profile, both in view near
    // 16 075 s.
    let links = [
        TestLink {
            id: "tsny",
            ends: "New York~0:3",
            seed: 31,
            inject: &[],
        },
        TestLink {
            id: "tsmo",
            ends: "Montreal~0:3",
            seed: 32,
            inject: &[],
        },
    ];
    let (run, out) = run_timescale("tsc", &links, ["New York", "Montreal"]);
    let report = read_json(&out.join("timescale.json"));
    for l in report["links"].as_array().unwrap() {
        assert!(l["locked"].as_u64().unwrap() >= 15, "{l}");
        assert_eq!(l["late_dropped"], 0, "{l}");
        assert!(l["flagged"].is_null(), "an honest link was flagged: {l}");
        // Without a schedule the geometry service plans one session over the run per link,
        // and predicts both links visible throughout.
        assert_plan(l, [1, 1, 0, 0, 0]);
    }
    assert!(
        report["sessions"]["predicted_states"].as_u64().unwrap() >= 2 * 4,
        "{report}"
    );
    let (ny, mo) = (truth_of(&run, "tsny"), truth_of(&run, "tsmo"));
    // x_Mo - x_NY = (x_sat - x_NY) - (x_sat - x_Mo): the two links' deltas.
    judge_pair(&out, |t| truth_at(&ny, t) - truth_at(&mo, t), Some(1.8));
}

/// The asymmetric-delay attack: three telescopes at New York sync with 0:3 over three links;
/// an attacker delays the photons towards New York on the third by 1 ns, which moves its delta
/// by -500 ps (40 of its sigmas). The time scale flags that link within a few of its
/// estimates, with a reason, never the honest two, and New York's offset from 0:3 stays within
/// its sigmas of the truth.
#[test]
fn a_link_under_the_asymmetric_delay_attack_is_flagged_and_the_time_stays_true() {
    let links = [
        TestLink {
            id: "tsa1",
            ends: "New York~0:3",
            seed: 41,
            inject: &[],
        },
        TestLink {
            id: "tsa2",
            ends: "New York~0:3",
            seed: 42,
            inject: &[],
        },
        TestLink {
            id: "tsa3",
            ends: "New York~0:3",
            seed: 43,
            inject: &["tsa3:a:1000"],
        },
    ];
    let (run, out) = run_timescale("tsa", &links, ["New York", "0:3"]);
    let report = read_json(&out.join("timescale.json"));
    let by_id = |id: &str| {
        report["links"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["link"] == id)
            .unwrap_or_else(|| panic!("{id} in {report}"))
            .clone()
    };
    for id in ["tsa1", "tsa2"] {
        assert!(
            by_id(id)["flagged"].is_null(),
            "an honest link was flagged: {}",
            by_id(id)
        );
    }
    let attacked = by_id("tsa3");
    assert!(
        attacked["flagged"].as_str().is_some_and(|r| !r.is_empty()),
        "the attacked link was not flagged: {attacked}"
    );
    // Flagged within a few estimates: what was applied of it before is at most a handful.
    let outcomes = &attacked["outcomes"];
    let applied =
        outcomes["applied"].as_u64().unwrap_or(0) + outcomes["bridged"].as_u64().unwrap_or(0);
    assert!(applied <= 3, "{attacked}");
    let events = read_csv(&out.join("timescale-links.csv"));
    assert!(
        events
            .iter()
            .any(|e| e["link"] == "tsa3" && e["event"] == "flagged"),
        "{events:?}"
    );
    // The pair is x_sat - x_NY: the honest links' truth.
    let truth = truth_of(&run, "tsa1");
    judge_pair(&out, |t| truth_at(&truth, t), Some(1.8));
}

/// Sync sessions and holdover: New York and Montreal sync with 0:3 in sessions of 3 s every
/// 6 s, each acquired afresh (one epoch: the correlator skips the gaps in the data). Between
/// sessions the time scale propagates: the pair's sigma grows as the clocks' declared noise and
/// the frequency's uncertainty dictate, and shrinks again at the next session, and the error
/// stays within it. The geometry service plans one session more than the sources run (its run
/// is 21 s, theirs 15 s): the time scale finds the three sessions served and the fourth
/// missed, on each link.
#[test]
fn between_sync_sessions_the_time_scale_holds_over_honestly() {
    let links = [
        TestLink {
            id: "tshn",
            ends: "New York~0:3",
            seed: 51,
            inject: &[],
        },
        TestLink {
            id: "tshm",
            ends: "Montreal~0:3",
            seed: 52,
            inject: &[],
        },
    ];
    let (run, out) = run_timescale_with(
        "tsh",
        &links,
        ["New York", "Montreal"],
        15.0,
        // The profile's pair rate: Montreal, low in the sky, needs it to lock early in every
        // session.
        &[
            "--session-s",
            "3",
            "--session-period-s",
            "6",
            "--rate-hz",
            "1e7",
        ],
        &[
            "--session-s",
            "3",
            "--session-period-s",
            "6",
            "--duration-s",
            "21",
        ],
    );
    let report = read_json(&out.join("timescale.json"));
    for l in report["links"].as_array().unwrap() {
        assert_plan(l, [4, 3, 1, 0, 0]);
    }
    let events = read_csv(&out.join("timescale-links.csv"));
    let missed: Vec<_> = events
        .iter()
        .filter(|e| e["event"] == "missed-session")
        .map(|e| (e["link"].clone(), e["t_s"].parse::<f64>().unwrap()))
        .collect();
    assert_eq!(missed.len(), 2, "{events:?}");
    // Which links carried the time scale: every planned session, with its locked estimates.
    let sessions = read_csv(&out.join("timescale-sessions.csv"));
    assert_eq!(sessions.len(), 8, "{sessions:?}");
    let unlocked = sessions.iter().filter(|r| r["locked"] == "0").count();
    assert_eq!(unlocked, 2, "{sessions:?}");
    for (_, t_s) in &missed {
        assert!(
            (t_s - 16096.0).abs() < 1e-6,
            "the fourth session ends at 16 096 s: {missed:?}"
        );
    }
    // Three sessions on every stream, with nothing published between them, and every link
    // acquired in each (the correlator's estimates skip the gaps).
    for id in ["tshn", "tshm"] {
        for party in ["a", "b"] {
            let rows = read_csv(&run.dir.join(format!("published-{id}-{party}.csv")));
            let ends: Vec<f64> = rows
                .iter()
                .map(|r| r["end_ps"].parse::<f64>().unwrap() * 1e-12)
                .collect();
            let gaps = ends.windows(2).filter(|w| w[1] - w[0] > 2.0).count();
            assert_eq!(gaps, 2, "{id} {party}: sessions are 3 s every 6 s");
        }
        let est = read_csv(&out.join(format!("estimates-{id}.csv")));
        let locked_in = |k: f64| {
            est.iter()
                .filter(|r| r["status"] == "locked")
                .filter(|r| {
                    let t = r["reference_time_ps"].parse::<f64>().unwrap() * 1e-12 - 16075.0;
                    t >= 6.0 * k && t < 6.0 * k + 3.0
                })
                .count()
        };
        for k in 0..3 {
            assert!(locked_in(k as f64) >= 10, "{id}: session {k}");
        }
        assert!(
            est.len() <= 95,
            "{id}: {} estimates, the gaps were not skipped",
            est.len()
        );
    }
    let (ny, mo) = (truth_of(&run, "tshn"), truth_of(&run, "tshm"));
    judge_pair(&out, |t| truth_at(&ny, t) - truth_at(&mo, t), None);
    // Holdover: the sigma at the end of the first gap (t = 16 080.9 s, just before the second
    // session's first estimate) is well above the sigma at the end of the first session, and
    // the second session brings it down again.
    let rows = read_csv(&out.join("timescale-pair.csv"));
    let sigma_at = |t: f64| {
        rows.iter()
            .find(|r| (r["t_s"].parse::<f64>().unwrap() - t).abs() < 0.05)
            .map(|r| r["sigma_ps"].parse::<f64>().unwrap())
            .unwrap_or_else(|| panic!("no step at {t}"))
    };
    let (in_session, in_gap, next_session) =
        (sigma_at(16077.9), sigma_at(16080.9), sigma_at(16083.9));
    assert!(
        in_gap > 2.0 * in_session,
        "gap {in_gap} vs session {in_session}"
    );
    assert!(
        next_session < in_gap / 2.0,
        "next session {next_session} vs gap {in_gap}"
    );
}
