//! The master clock live (issue 10): `scripts/run --master-clock` for an hour of sim time. The
//! sky model plans the chain of links from New York to Madrid in every 10-minute slot (two
//! ground links and eight between satellites); both parties of every link are emulated from
//! photons with the scenario's true clocks; two correlators estimate every link and the time
//! scale ties the two cities. Judged by the truth, which only the reporting side reads: each
//! link's estimates against its B source's truth, the pair against the two cities' true clocks,
//! with the honesty goal (99 % of the steps within 3 sigma, none beyond 5).

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use skyclock_tests::{read_csv, read_json, truth_at};

/// Bound on the hour of sim time (about a minute on this 2-core machine; the build is done).
const DEADLINE: Duration = Duration::from_secs(900);

/// The sim time of the run, s: six slots of the default schedule.
const DURATION_S: &str = "3600";

/// Runs `scripts/run --master-clock` for [`DURATION_S`] into a fresh directory under a
/// watchdog that kills its whole process group; returns the directory.
fn run_master_clock(tag: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("skyclock-{tag}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out");
    let report = dir.join("report.json");
    let log = std::fs::File::create(dir.join("run.log")).unwrap();
    let mut child = Command::new("bash")
        .arg(root.join("scripts/run"))
        .args(["--master-clock", "--duration-s", DURATION_S, "--out-dir"])
        .arg(&out)
        .arg("--report")
        .arg(&report)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .process_group(0)
        .spawn()
        .expect("run scripts/run");
    let pgid = child.id() as i32;
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > DEADLINE {
            // SAFETY: killpg(2) on the process group of our own child, not yet reaped; the
            // script's trap then stops its services and removes the run's shared memory.
            unsafe { libc::killpg(pgid, libc::SIGTERM) };
            std::thread::sleep(Duration::from_secs(10));
            // SAFETY: as above.
            unsafe { libc::killpg(pgid, libc::SIGKILL) };
            let _ = child.wait();
            panic!(
                "watchdog: scripts/run --master-clock still going after {DEADLINE:?}; see {}",
                dir.display()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        status.success(),
        "scripts/run --master-clock failed; see {}/run.log",
        dir.display()
    );
    dir
}

/// Every locked estimate of every link of `out` as `error / sigma` against its B source's
/// truth (interpolated at the estimate's reference time).
fn link_z(out: &Path, links: &[String]) -> Vec<f64> {
    let mut zs = Vec::new();
    for id in links {
        let truth: Vec<(u64, f64)> = read_csv(&out.join(format!("truth-{id}.csv")))
            .iter()
            .map(|r| {
                (
                    r["b_time_ps"].parse().unwrap(),
                    r["delta_ps"].parse().unwrap(),
                )
            })
            .collect();
        for r in read_csv(&out.join(format!("estimates-{id}.csv"))) {
            if r["status"] != "locked" {
                continue;
            }
            let t: u64 = r["reference_time_ps"].parse().unwrap();
            let est: f64 = r["delta_ps"].parse().unwrap();
            let sigma: f64 = r["sigma_ps"].parse().unwrap();
            zs.push((est - truth_at(&truth, t)) / sigma);
        }
    }
    zs
}

#[test]
fn an_hour_of_the_master_clock_ties_new_york_and_madrid_through_the_constellation() {
    let dir = run_master_clock("mc");
    let out = dir.join("out");
    let report = read_json(&dir.join("report.json"));
    let links: Vec<String> = report["links"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["link"].as_str().unwrap().to_owned())
        .collect();
    // The plan's chains: each slot joins the two cities through ground and satellite links.
    assert!(links.len() >= 20, "{} links", links.len());
    assert!(links.iter().any(|l| l.starts_with("g-new-york-")));
    assert!(links.iter().any(|l| l.starts_with("g-madrid-")));
    // Nothing lost: flow control at --speed max, and every tag published reached a correlator.
    let received: u64 = report["links"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            assert_eq!(l["batches_lost"], 0, "{l}");
            assert!(
                l["locked"].as_u64().unwrap() >= 3,
                "a link never locked: {l}"
            );
            l["tags_received"].as_u64().unwrap()
        })
        .sum();
    assert_eq!(report["tags_emulated"].as_u64().unwrap(), received);
    // Every link's estimates are honest against the truth: a sigma off by sqrt(2) either way
    // moves the RMS of z to 0.71 or 1.41.
    let zs = link_z(&out, &links);
    assert!(zs.len() >= 400, "{} locked estimates", zs.len());
    let within = zs.iter().filter(|z| z.abs() <= 3.0).count() as f64 / zs.len() as f64;
    let rms = (zs.iter().map(|z| z * z).sum::<f64>() / zs.len() as f64).sqrt();
    let worst = zs.iter().fold(0f64, |m, z| m.max(z.abs()));
    assert!(within >= 0.985, "{:.2} % within 3 sigma", 100.0 * within);
    assert!((0.85..=1.2).contains(&rms), "RMS z {rms}");
    assert!(worst < 5.0, "an estimate {worst} sigma off");
    // The pair: tied from the first slot, sub-ns once the cities' frequencies are known (the
    // first slot's holdover carries the masers' unknown frequency), and next to the sky model.
    let pair = &report["pairs"][0];
    assert_eq!(pair["pair"], serde_json::json!(["New York", "Madrid"]));
    assert!(pair["judged_steps"].as_u64().unwrap() >= 2500, "{pair}");
    assert!(
        pair["subns_fraction_pct"].as_f64().unwrap() >= 70.0,
        "{pair}"
    );
    assert!(pair["median_sigma_ps"].as_f64().unwrap() < 300.0, "{pair}");
    let sky = pair["sky_model_connected_fraction_pct"].as_f64().unwrap();
    assert!((90.0..=100.0).contains(&sky), "{pair}");
    // The honesty goal for the pair: at least 99 % of the steps within 3 sigma of the
    // cities' true clocks, none beyond 5.
    assert!(
        pair["within_3sigma_pct"].as_f64().unwrap() >= 99.0,
        "{pair}"
    );
    assert_eq!(pair["beyond_5sigma"], 0, "{pair}");
    // The time scale knew the plan: every session of the plan file (read here on its own)
    // came from the geometry service, and every one of them locked.
    let text = std::fs::read_to_string(out.join("link-plan.toml")).unwrap();
    let plan = skyclock_world::schedule::PlanFile::parse(&text).unwrap();
    let sessions: usize = plan.links.iter().map(|l| l.sessions_s.len()).sum();
    let judged = &report["timescale"]["sessions"];
    assert_eq!(judged["planned"], sessions, "{judged}");
    assert_eq!(judged["missed"], 0, "{judged}");
    assert_eq!(judged["refused_not_visible"], 0, "{judged}");
    std::fs::remove_dir_all(&dir).ok();
}
