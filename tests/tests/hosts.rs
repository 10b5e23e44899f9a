//! Across hosts: the default link with party A on a ground-station host, party B on a
//! satellite host and the correlator on a third, each host a network namespace with its own
//! mount namespace (its own /dev/shm and /tmp/iceoryx2, so its own iceoryx2 domain), built by
//! `scripts/hosts`, and `skyclock-bridge` carrying the batches between them over zenoh.
//!
//! The links between the hosts are TUN devices with `scripts/linkemu.py` between them, which
//! adds netem's delay, jitter and loss (the kernel here has no sch_netem).
//!
//! Needs root and iproute2 (`scripts/hosts check`). Where they are missing the tests say so and
//! pass without running, unless `SKYCLOCK_REQUIRE_HOSTS=1` (which `.ci/run` sets), where that is
//! a failure.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;
use skyclock_tests::{
    assert_locked_within_sigmas, bin_dir, read_csv, read_json, set_arg, truth, LinkArgs, Run,
};

/// Bound on one run (some 15 s of sim time at real speed, plus start-up) on a loaded machine.
const DEADLINE: Duration = Duration::from_secs(180);

/// One set-up at a time: the hosts' addresses are fixed.
static SERIAL: Mutex<()> = Mutex::new(());

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("scripts")
        .join(name)
}

/// The three hosts of one test; taken down on drop.
struct Hosts {
    name: String,
}

impl Hosts {
    /// Brings the hosts up, or `None` (with the reason printed) where this machine cannot.
    fn up(tag: &str) -> Option<Hosts> {
        let check = Command::new(script("hosts")).arg("check").output().unwrap();
        if !check.status.success() {
            let why = String::from_utf8_lossy(&check.stdout).trim().to_owned();
            if std::env::var("SKYCLOCK_REQUIRE_HOSTS").as_deref() == Ok("1") {
                panic!("this machine cannot build the test's hosts ({why}), and SKYCLOCK_REQUIRE_HOSTS=1");
            }
            eprintln!("skipped: this machine cannot build the test's hosts: {why}");
            return None;
        }
        let name = format!("{tag}{}", std::process::id() % 1000);
        // A set-up of a killed earlier run of the same name would refuse to come up.
        let _ = Command::new(script("hosts")).args(["down", &name]).output();
        let out = Command::new(script("hosts"))
            .args(["up", &name])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "scripts/hosts up {name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Some(Hosts { name })
    }

    fn pid(&self, host: &str) -> String {
        let out = Command::new(script("hosts"))
            .args(["pid", &self.name, host])
            .output()
            .unwrap();
        assert!(out.status.success(), "no host {host}");
        String::from_utf8_lossy(&out.stdout).trim().to_owned()
    }

    /// Spawns service `name` with `args` on `host`, in `run`.
    fn spawn(&self, run: &mut Run, host: &str, label: &str, name: &str, args: &[String]) -> usize {
        let mut a = vec![
            "-t".to_owned(),
            self.pid(host),
            "-n".into(),
            "-m".into(),
            "--".into(),
            bin_dir().join(name).display().to_string(),
        ];
        a.extend(args.iter().cloned());
        run.spawn_program(label, Path::new("nsenter"), &a)
    }

    fn netem(&self, args: &[&str]) {
        let out = Command::new(script("hosts"))
            .args(["netem", &self.name])
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "scripts/hosts netem: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let _ = Command::new(script("hosts"))
            .args(["down", &self.name])
            .output();
    }
}

/// The address of the correlator host on the link to `host`.
fn corr_address(host: &str) -> &'static str {
    match host {
        "ground" => "10.201.1.2",
        _ => "10.201.2.2",
    }
}

fn strings(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

/// The exporting bridge of `party` on `host`.
fn exporter(run: &Run, l: &LinkArgs, host: &str, party: &str, report: &Path) -> Vec<String> {
    let mut a = strings(&[
        "--run-id",
        &run.id,
        "--export",
        &format!("{}/{party}", l.link),
        "--connect",
        &format!("tcp/{}:7447", corr_address(host)),
        "--exit-when-idle",
        "--stats-every-s",
        "1",
    ]);
    a.extend(["--report".into(), report.display().to_string()]);
    a
}

/// The processes of one cross-host run.
struct Set {
    correlator: usize,
    geometry: usize,
    importer: usize,
    exporters: [usize; 2],
    sources: [usize; 2],
}

/// Starts the link of `l` across the hosts: the correlator, the geometry service and the
/// importing bridge on corr; source and exporting bridge of A on ground and of B on sat. The
/// sources run at real speed, with `deadline_ms` of backpressure.
fn start(run: &mut Run, hosts: &Hosts, l: &LinkArgs, out: &Path, deadline_ms: &str) -> Set {
    std::fs::create_dir_all(out).unwrap();
    let correlator = hosts.spawn(
        run,
        "corr",
        "correlator",
        "skyclock-correlator",
        &l.correlator(run, out),
    );
    let geometry = hosts.spawn(
        run,
        "corr",
        "geometry",
        "skyclock-geometry",
        &l.geometry(run),
    );
    let mut imp = strings(&[
        "--run-id",
        &run.id,
        "--import",
        &format!("{}/a", l.link),
        "--import",
        &format!("{}/b", l.link),
        "--listen",
        "tcp/10.201.1.2:7447",
        "--listen",
        "tcp/10.201.2.2:7447",
        "--exit-when-idle",
        "--stats-every-s",
        "1",
    ]);
    imp.extend([
        "--report".into(),
        run.dir.join("bridge-corr.json").display().to_string(),
    ]);
    let importer = hosts.spawn(run, "corr", "bridge-corr", "skyclock-bridge", &imp);
    let ea = exporter(run, l, "ground", "a", &run.dir.join("bridge-ground.json"));
    let eb = exporter(run, l, "sat", "b", &run.dir.join("bridge-sat.json"));
    let exporters = [
        hosts.spawn(run, "ground", "bridge-ground", "skyclock-bridge", &ea),
        hosts.spawn(run, "sat", "bridge-sat", "skyclock-bridge", &eb),
    ];
    let mut sources = [0; 2];
    for (k, (host, party)) in [("ground", "a"), ("sat", "b")].into_iter().enumerate() {
        let mut a = l.source(run, party);
        set_arg(&mut a, "--speed", "real");
        set_arg(&mut a, "--backpressure-deadline-ms", deadline_ms);
        sources[k] = hosts.spawn(run, host, &format!("source-{party}"), "skyclock-source", &a);
    }
    Set {
        correlator,
        geometry,
        importer,
        exporters,
        sources,
    }
}

fn finish(run: &mut Run, s: &Set) {
    for &i in &s.sources {
        run.wait_ok(i);
    }
    run.wait_ok(s.correlator);
    run.wait_ok(s.importer);
    for &i in &s.exporters {
        run.wait_ok(i);
    }
    run.wait_ok(s.geometry);
}

/// The same link on one host, at full speed: the reference estimates.
fn one_host(l: &LinkArgs) -> String {
    let mut run = Run::new("hone", &[&l.link], DEADLINE);
    let out = run.dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let c = run.spawn(
        "correlator",
        "skyclock-correlator",
        &l.correlator(&run, &out),
    );
    let g = run.spawn("geometry", "skyclock-geometry", &l.geometry(&run));
    let a = run.spawn("source-a", "skyclock-source", &l.source(&run, "a"));
    let b = run.spawn("source-b", "skyclock-source", &l.source(&run, "b"));
    for i in [a, b, c, g] {
        run.wait_ok(i);
    }
    std::fs::read_to_string(out.join(format!("estimates-{}.csv", l.link))).unwrap()
}

/// The batches each party's source published, per channel (its publish log).
fn published(run: &Run, party: &str) -> [u64; 2] {
    let mut n = [0; 2];
    for r in read_csv(&run.dir.join(format!("published-{party}.csv"))) {
        n[usize::from(r["channel"] != "local")] += 1;
    }
    n
}

/// Every batch a source published is either received by the correlator or counted lost, by
/// the correlator and by the importing bridge alike.
fn assert_losses_accounted(run: &Run, report: &Value, bridge: &Value) {
    let link = &report["links"][0];
    let streams = link["streams"].as_array().unwrap();
    let imported = bridge["imports"]["streams"].as_array().unwrap();
    for party in ["a", "b"] {
        let sent = published(run, party);
        for (k, channel) in ["local", "remote"].into_iter().enumerate() {
            let s = streams
                .iter()
                .find(|s| s["party"] == party && s["channel"] == channel)
                .unwrap();
            let received = s["received"].as_u64().unwrap();
            let lost = s["lost"].as_u64().unwrap();
            assert_eq!(
                received + lost,
                sent[k],
                "{party}/{channel}: {received} received + {lost} lost against {} published",
                sent[k]
            );
            let b = imported
                .iter()
                .find(|b| {
                    b["stream"] == format!("{}/{party}/{channel}", link["link"].as_str().unwrap())
                })
                .unwrap();
            assert_eq!(
                b["lost"].as_u64().unwrap(),
                lost,
                "{party}/{channel}: the bridge's count {b}"
            );
            assert_eq!(
                b["batches"].as_u64().unwrap(),
                received,
                "{party}/{channel}: {b}"
            );
        }
    }
}

/// The entropy of exponential gaps at `rate` per s and 1 ps resolution, bytes per timestamp
/// (issue 13's anchor: log2(e / (r * 1 ps)) bits).
fn entropy_bytes(rate_per_s: f64) -> f64 {
    (std::f64::consts::E / (rate_per_s * 1e-12)).log2() / 8.0
}

#[test]
fn the_default_link_across_three_hosts_gives_the_estimates_of_one_host() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(hosts) = Hosts::up("hid") else {
        return;
    };
    let l = LinkArgs {
        link: "hx".into(),
        duration_s: 6.0,
        seed: 11,
    };
    let reference = one_host(&l);
    let mut run = Run::new("hid", &[&l.link], DEADLINE);
    let out = run.dir.join("out");
    let set = start(&mut run, &hosts, &l, &out, "20000");
    finish(&mut run, &set);
    let across = std::fs::read_to_string(out.join("estimates-hx.csv")).unwrap();
    let locked = across.lines().filter(|r| r.contains(",locked,")).count();
    assert!(locked >= 30, "{locked} locked estimates");
    assert!(
        across == reference,
        "the estimates across hosts differ from those on one host (logs in {})",
        run.dir.display()
    );
    let report = read_json(&out.join("report.json"));
    let bridge = read_json(&run.dir.join("bridge-corr.json"));
    assert_losses_accounted(&run, &report, &bridge);
    assert_eq!(report["links"][0]["batches_lost"], 0);
    // Bytes per timestamp on the wire, against the entropy bound of each stream's own rate.
    for s in bridge["imports"]["streams"].as_array().unwrap() {
        let rate = s["timestamps"].as_f64().unwrap() / l.duration_s;
        let bytes = s["payload_bytes_per_timestamp"].as_f64().unwrap();
        let bound = entropy_bytes(rate);
        assert!(
            bytes >= 0.97 * bound && bytes <= 1.10 * bound,
            "{}: {bytes:.3} B/timestamp against the bound {bound:.3} at {rate:.3e}/s",
            s["stream"]
        );
    }
}

#[test]
fn an_impaired_network_delays_the_batches_but_loses_none_uncounted() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(hosts) = Hosts::up("hne") else {
        return;
    };
    hosts.netem(&["delay", "50ms", "5ms", "loss", "0.1%"]);
    let l = LinkArgs {
        link: "hn".into(),
        duration_s: 6.0,
        seed: 12,
    };
    let mut run = Run::new("hne", &[&l.link], DEADLINE);
    let out = run.dir.join("out");
    let set = start(&mut run, &hosts, &l, &out, "20000");
    finish(&mut run, &set);
    let report = read_json(&out.join("report.json"));
    let bridge = read_json(&run.dir.join("bridge-corr.json"));
    assert_losses_accounted(&run, &report, &bridge);
    // The emulated delay is in the one-way latency: at least 45 ms (50 - 5), every batch.
    let lat = &bridge["imports"]["one_way_latency_ns"];
    let min_p50 = 45e6;
    assert!(lat["p50"].as_f64().unwrap() >= min_p50, "{lat}");
    // The emulator did drop packets (TCP resent them).
    let stats = Command::new(script("hosts"))
        .args(["stats", &hosts.name])
        .output()
        .unwrap();
    let stats = String::from_utf8_lossy(&stats.stdout);
    assert!(stats.contains("\"loss\": 0.001"), "{stats}");
    // The estimates stay within their sigmas of the truth.
    let truth = truth(&run);
    assert_locked_within_sigmas(&out.join("estimates-hn.csv"), &truth, 30);
}

#[test]
fn a_killed_bridge_loses_the_link_with_a_reason_and_it_recovers_when_the_bridge_returns() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(hosts) = Hosts::up("hki") else {
        return;
    };
    let l = LinkArgs {
        link: "hk".into(),
        duration_s: 14.0,
        seed: 13,
    };
    let mut run = Run::new("hki", &[&l.link], DEADLINE);
    let out = run.dir.join("out");
    // A short backpressure deadline: the source meets its dead bridge's full buffer once.
    let set = start(&mut run, &hosts, &l, &out, "500");
    // Kill the satellite host's bridge once estimates are locked, for 3 s.
    let est_path = out.join("estimates-hk.csv");
    run.wait_until(
        &[(set.correlator, "correlator")],
        "a locked estimate",
        || std::fs::read_to_string(&est_path).is_ok_and(|s| s.contains(",locked,")),
    );
    let sat = set.exporters[1];
    run.signal(sat, libc::SIGKILL);
    assert!(!run.wait(sat).success());
    let killed = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    let eb = exporter(&run, &l, "sat", "b", &run.dir.join("bridge-sat-2.json"));
    let again = hosts.spawn(&mut run, "sat", "bridge-sat-2", "skyclock-bridge", &eb);
    let outage = killed.elapsed().as_secs_f64();
    for &i in &set.sources {
        run.wait_ok(i);
    }
    run.wait_ok(set.correlator);
    run.wait_ok(set.importer);
    run.wait_ok(set.exporters[0]);
    run.wait_ok(again);
    run.wait_ok(set.geometry);

    let report = read_json(&out.join("report.json"));
    let bridge = read_json(&run.dir.join("bridge-corr.json"));
    let link = &report["links"][0];
    // Lost with a reason: B's two streams, each once, recovered after about the outage.
    let silences = link["silences"].as_array().unwrap();
    assert_eq!(silences.len(), 2, "{link}");
    for s in silences {
        assert_eq!(s["party"], "b", "{s}");
        assert!(
            s["reason"].as_str().unwrap().starts_with("no batch on b/"),
            "{s}"
        );
        let back = s["recovered_after_s"].as_f64().unwrap();
        assert!(
            back >= 2.0 && back <= outage + 2.0,
            "recovered after {back} s of a {outage} s outage: {s}"
        );
    }
    // The batches of the outage are lost, counted alike by the correlator and the bridge.
    assert_losses_accounted(&run, &report, &bridge);
    assert!(link["batches_lost"].as_u64().unwrap() > 0, "{link}");
    // Locked again after it: estimates of the last 4 s are locked.
    let est = read_csv(&est_path);
    let last_t: u64 = est.last().unwrap()["reference_time_ps"].parse().unwrap();
    let late_locked = est
        .iter()
        .filter(|r| {
            r["status"] == "locked"
                && r["reference_time_ps"].parse::<u64>().unwrap() + 4_000_000_000_000 >= last_t
        })
        .count();
    assert!(
        late_locked >= 20,
        "{late_locked} locked estimates in the last 4 s"
    );
    assert_eq!(link["status"], "locked");
}
