//! `skyclock-ctl`: what the launch script and the tests need beside the services.
//!
//! - `cleanup`: removes the stale iceoryx2 resources of dead nodes (after a `kill -9`), then
//!   lists what is left of a run.
//! - `check`: lists a run's services and nodes that still exist; exits 1 if any do.
//! - `summary`: joins the correlator's JSON report with the truth CSV that B's source wrote,
//!   prints the truth next to the estimate and the latency percentiles, and writes the joined
//!   JSON; with `--plot-dir`, also each link's estimate error against the truth over the run
//!   as `error-<link>.png`. It reads files only; it is the reporting side, which may know the
//!   truth.
//! - `link-plan`: the links a station pair needs and their sync sessions, from the sky model,
//!   as a plan file for `skyclock-source --plan` (module `link_plan`).
//! - `query`: asks a running geometry service for a link's predicted state at a sim time
//!   (request-response), and prints it with units, or as JSON.

mod link_plan;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde_json::{json, Value};
use skyclock_plots::estimates::{Estimate, State};
use skyclock_plots::truth_error::{error_png, Errors};
use skyclock_wire::names::{self, service_name};
use skyclock_wire::ports::{remove_dead_nodes, Ipc};
use skyclock_wire::{Channel, LinkId, Party, RunId, SyncStatus};

/// The launch script's helper: cleanup, leftover checks and the run summary.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Remove dead nodes' stale resources (this user's), then list what is left of the run.
    Cleanup(RunArgs),
    /// List the run's services and nodes that still exist; exit 1 if any do.
    Check(RunArgs),
    /// Join the correlator's report with the truth, print it, and write the joined JSON.
    Summary(SummaryArgs),
    /// Ask the run's geometry service for a link's predicted state at a sim time.
    Query(QueryArgs),
    /// Plan the links a station pair needs and their sync sessions, from the sky model; print
    /// each link's `ID=A~B` and write the plan file for `skyclock-source --plan`.
    LinkPlan(link_plan::LinkPlanArgs),
}

#[derive(Debug, clap::Args)]
struct QueryArgs {
    /// The run id of the geometry service.
    #[arg(long)]
    run_id: String,
    /// The link id (as the geometry service's --link ID=...).
    #[arg(long)]
    link: String,
    /// The sim time, s after the scenario epoch (true time, not a node's clock).
    #[arg(long, required_unless_present = "at", conflicts_with = "at")]
    at_s: Option<f64>,
    /// The same instant as UTC (2026-12-25T12:00:00Z), instead of --at-s: seconds after
    /// `time.epoch_utc` of --scenario (elapsed, leap seconds counted).
    #[arg(long, value_name = "UTC")]
    at: Option<String>,
    /// The scenario whose `time.epoch_utc` converts --at: the geometry service's (built-in
    /// name or TOML file). Only --at reads it.
    #[arg(long, default_value = "realistic")]
    scenario: String,
    /// How long to wait for the reply, ms.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    /// `text` (fields with units) or `json`.
    #[arg(long, default_value = "text")]
    format: String,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// The run id.
    #[arg(long)]
    run_id: String,
    /// The run's link ids, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "ny-0-3")]
    links: Vec<String>,
}

#[derive(Debug, clap::Args)]
struct SummaryArgs {
    /// The correlator's JSON report (its --report). Repeat it for several correlators, each
    /// serving some of the run's links: their links are joined into one list, and each one's
    /// latencies are printed (the joined JSON keeps the first's as `latency` and every one's
    /// under `correlators`).
    #[arg(long = "report", required = true)]
    reports: Vec<PathBuf>,
    /// A link's truth CSV written by its B source (--truth-csv), as `LINK=PATH`; repeat.
    #[arg(long = "truth")]
    truths: Vec<String>,
    /// Where to write the joined JSON (the report plus delta_true_ps per link). Default: none.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write `error-<link>.png` here for every link with a truth: each locked estimate's
    /// error against the truth (interpolated at its reference time) in ps, with its 1 and 3
    /// sigma bands, over the run. Default: no figures.
    #[arg(long)]
    plot_dir: Option<PathBuf>,
    /// Where the correlator's `estimates-<link>.csv` files are (its --out-dir), for
    /// --plot-dir. Default: the report's directory.
    #[arg(long)]
    estimates_dir: Option<PathBuf>,
    /// The time scale's JSON report (`skyclock-timescale --report`): its pair's offsets
    /// (`timescale-pair.csv` beside it) are judged against the truth, which the time scale
    /// never saw: the sum of the links' true deltas along a path between the two nodes (every
    /// link of the path needs its --truth).
    #[arg(long)]
    timescale_report: Option<PathBuf>,
    /// With --timescale-report: judge the pair against the nodes' true clocks, evaluated from
    /// this scenario's clock specs and the nodes' seeds as the emulator realizes them, instead
    /// of along a path of links (whose truths exist only in their sessions). Valid only when no
    /// clock offset was injected (`scripts/run --master-clock`). Also gives the sky model's
    /// master-clock connected fraction of the pair over --sky-at-s, --sky-duration-s.
    #[arg(long)]
    clock_truth_scenario: Option<String>,
    /// Start of the run, s of sim time, for the sky model's connected fraction.
    #[arg(long, default_value_t = 0.0)]
    sky_at_s: f64,
    /// Length of the run, s, for the sky model's connected fraction.
    #[arg(long, default_value_t = 86_400.0)]
    sky_duration_s: f64,
    /// The holdover of the sky model's connected fraction, min (centred window; the paper's
    /// setting is 10).
    #[arg(long, default_value_t = 10.0)]
    sky_holdover_min: f64,
    /// Where the sources' publish logs (`published-*.csv`) are: their counts give the run's
    /// `tags_emulated`.
    #[arg(long)]
    publish_logs_dir: Option<PathBuf>,
    /// The run's wall time so far, s, for the report's `wall_s`.
    #[arg(long)]
    wall_s: Option<f64>,
}

/// How many more times `cleanup` removes dead nodes while the run's resources are left.
const CLEANUP_RETRIES: usize = 10;
/// The pause between those attempts.
const CLEANUP_RETRY_PAUSE: std::time::Duration = std::time::Duration::from_millis(200);

fn main() -> Result<()> {
    skyclock_wire::ports::quiet_iceoryx2();
    match Args::parse().command {
        Command::Cleanup(a) => {
            // A dead node's resources cannot be removed while another process is removing
            // them too (the tests clean up in parallel): try again a few times while any of
            // the run's are left.
            let mut n = remove_dead_nodes()?;
            let mut left = leftovers(&a)?;
            for _ in 0..CLEANUP_RETRIES {
                if left.is_empty() {
                    break;
                }
                std::thread::sleep(CLEANUP_RETRY_PAUSE);
                n += remove_dead_nodes()?;
                left = leftovers(&a)?;
            }
            println!("removed the stale resources of {n} dead node(s)");
            report_leftovers(&left);
            Ok(())
        }
        Command::Check(a) => {
            let left = leftovers(&a)?;
            report_leftovers(&left);
            if !left.is_empty() {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Summary(a) => summary(&a),
        Command::Query(a) => query(&a),
        Command::LinkPlan(a) => link_plan::link_plan(&a),
    }
}

/// One request-response round trip to the geometry service.
fn query(a: &QueryArgs) -> Result<()> {
    use skyclock_wire::ports::{
        create_node, open_query_service, open_wakeup_service, query_client,
    };
    use skyclock_wire::qos::{EventQos, RequestResponseQos};
    use skyclock_wire::{LinkStateQuery, QueryStatus};
    let at_s = match (&a.at, a.at_s) {
        (Some(utc), _) => skyclock_world::load_scenario(&a.scenario)?
            .time
            .seconds_at_utc(utc)
            .context("--at")?,
        (None, Some(s)) => s,
        (None, None) => bail!("give --at-s or --at"),
    };
    let sim_time_ps = skyclock_wire::simtime::sim_time_ps(at_s).context("--at-s")?;
    if a.format != "text" && a.format != "json" {
        bail!("--format {:?}: expected text or json", a.format);
    }
    let run = RunId::new(&a.run_id).context("--run-id")?;
    let link = LinkId::new(&a.link).context("--link")?;
    let node = create_node(
        &names::node("skyclock-ctl-query", &run, &[])?,
        SignalHandlingMode::HandleTerminationRequests,
    )?;
    let name = names::link_state_query(&run)?;
    let service = open_query_service(&node, &name, &RequestResponseQos::LINK_STATE_QUERY)?;
    if service.dynamic_config().number_of_servers() == 0 {
        bail!("no geometry service answers queries in run {run} ({name} has no server)");
    }
    let client = query_client(&service)?;
    let notifier = open_wakeup_service(&node, &name, &EventQos::WAKEUP)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("create notifier: {e:?}"))?;
    let pending = client
        .send_copy(LinkStateQuery {
            link_id: link,
            sim_time_ps,
        })
        .map_err(|e| anyhow::anyhow!("send query: {e:?}"))?;
    notifier
        .notify()
        .map_err(|e| anyhow::anyhow!("notify: {e:?}"))?;
    let deadline = std::time::Instant::now() + std::time::Duration::from_millis(a.timeout_ms);
    let reply = loop {
        if let Some(r) = pending
            .receive()
            .map_err(|e| anyhow::anyhow!("receive reply: {e:?}"))?
        {
            break *r.payload();
        }
        if std::time::Instant::now() >= deadline {
            bail!(
                "no reply from the geometry service of run {run} within {} ms",
                a.timeout_ms
            );
        }
        if node.wait(std::time::Duration::from_millis(1)).is_err() {
            bail!("interrupted");
        }
    };
    let status = reply
        .status()
        .map_err(|e| anyhow::anyhow!("reply status: {e}"))?;
    if status != QueryStatus::Ok {
        bail!(
            "the geometry service of run {run} answered {status} for link {link} at {} s",
            at_s
        );
    }
    let m = reply.state;
    let t_bin = m.t_bin();
    if a.format == "json" {
        let v = json!({
            "link": link.to_string(),
            "sim_time_ps": m.sim_time_ps,
            "range_m": m.range_m,
            "range_rate_mps": m.range_rate_mps,
            "nonreciprocity_ps": m.nonreciprocity_ps,
            "transmission_ab": m.transmission_ab,
            "transmission_ba": m.transmission_ba,
            "kappa_a_local": m.kappa_a_local,
            "kappa_a_remote": m.kappa_a_remote,
            "kappa_b_local": m.kappa_b_local,
            "kappa_b_remote": m.kappa_b_remote,
            "t_bin_ps": t_bin,
            "visible": m.is_visible(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "link {link} at t = {} s (sim time)",
            m.sim_time_ps as f64 * 1e-12
        );
        println!("  visible            {}", m.is_visible());
        println!("  range              {:.3} m", m.range_m);
        println!("  range rate         {:.3} m/s", m.range_rate_mps);
        println!("  non-reciprocity    {:.3} ps", m.nonreciprocity_ps);
        println!("  transmission A->B  {:.4e}", m.transmission_ab);
        println!("  transmission B->A  {:.4e}", m.transmission_ba);
        println!(
            "  kappas             A local {}, A remote {}, B local {}, B remote {}",
            m.kappa_a_local, m.kappa_a_remote, m.kappa_b_local, m.kappa_b_remote
        );
        match t_bin {
            Some(t) => println!("  predicted t_bin    {t:.1} ps"),
            None => println!("  predicted t_bin    none (no precision reachable)"),
        }
    }
    Ok(())
}

fn report_leftovers(left: &[String]) {
    if left.is_empty() {
        println!("no iceoryx2 service or node of the run is left");
    } else {
        for l in left {
            println!("left: {l}");
        }
    }
}

/// The run's services (publish-subscribe and event) and nodes that exist.
fn leftovers(a: &RunArgs) -> Result<Vec<String>> {
    let run = RunId::new(&a.run_id).context("--run-id")?;
    let mut all = vec![
        names::link_state(&run)?,
        names::sessions(&run)?,
        names::link_state_query(&run)?,
        names::timescale(&run)?,
    ];
    for l in &a.links {
        let link = LinkId::new(l).context("--links")?;
        for &p in Party::ALL {
            for &c in Channel::ALL {
                all.push(names::batch(&run, &link, p, c)?);
            }
        }
        all.push(names::estimates(&run, &link)?);
        all.push(names::truth(&run, &link)?);
    }
    let mut left = Vec::new();
    for name in all {
        let sn = service_name(&name)?;
        for (pattern, what) in [
            (MessagingPattern::PublishSubscribe, "publish-subscribe"),
            (MessagingPattern::RequestResponse, "request-response"),
            (MessagingPattern::Event, "event"),
        ] {
            let exists = Ipc::does_exist(&sn, Config::global_config(), pattern)
                .map_err(|e| anyhow::anyhow!("does_exist {name}: {e:?}"))?;
            if exists {
                left.push(format!("{what} service {name}"));
            }
        }
    }
    // Node names are `<process>@<run>[/...]` (`names::node`), so the run they belong to reads
    // back without ambiguity.
    let run_str = run.as_str()?;
    Node::<Ipc>::list(Config::global_config(), |state| {
        let (kind, name) = match &state {
            NodeState::Alive(v) => ("alive", v.details().as_ref().map(|d| d.name().to_string())),
            NodeState::Dead(v) => ("dead", v.details().as_ref().map(|d| d.name().to_string())),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => ("unknown", None),
        };
        if let Some(n) = name {
            if names::node_run(&n) == Some(run_str) {
                left.push(format!("{kind} node {n}"));
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("list nodes: {e:?}"))?;
    Ok(left)
}

/// The truth CSV of one link: b_time_ps to delta_ps.
fn read_truth(path: &str) -> Result<BTreeMap<u64, f64>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("read {path}"))?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let mut f = line.split(',');
        let (Some(t), Some(d)) = (f.next(), f.next()) else {
            bail!("{path}:{}: expected b_time_ps,delta_ps,...", i + 1);
        };
        let t: u64 = t
            .parse()
            .with_context(|| format!("{path}:{}: b_time_ps", i + 1))?;
        let d: f64 = d
            .parse()
            .with_context(|| format!("{path}:{}: delta_ps", i + 1))?;
        out.insert(t, d);
    }
    Ok(out)
}

/// One row of a correlator's `estimates-<link>.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EstimateRow {
    interval: u64,
    reference_time_ps: u64,
    status: SyncStatus,
    delta_ps: f64,
    sigma_ps: f64,
}

/// The rows of an estimates CSV (`text`, read from `path`), by the header's column names.
fn parse_estimates(path: &Path, text: &str) -> Result<Vec<EstimateRow>> {
    let p = path.display();
    let mut lines = text.lines().enumerate();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("{p}: empty"))?
        .1
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{p}:1: no column {name}"))
    };
    let (ci, ct, cs, cd, cg) = (
        col("interval")?,
        col("reference_time_ps")?,
        col("status")?,
        col("delta_ps")?,
        col("sigma_ps")?,
    );
    let mut rows = Vec::new();
    for (i, line) in lines {
        let f: Vec<&str> = line.split(',').collect();
        let field = |c: usize, name: &str| {
            f.get(c)
                .copied()
                .with_context(|| format!("{p}:{}: no {name}", i + 1))
        };
        let num = |c: usize, name: &str| -> Result<f64> {
            field(c, name)?
                .parse()
                .with_context(|| format!("{p}:{}: {name}", i + 1))
        };
        let int = |c: usize, name: &str| -> Result<u64> {
            field(c, name)?
                .parse()
                .with_context(|| format!("{p}:{}: {name}", i + 1))
        };
        rows.push(EstimateRow {
            interval: int(ci, "interval")?,
            reference_time_ps: int(ct, "reference_time_ps")?,
            status: field(cs, "status")?
                .parse()
                .with_context(|| format!("{p}:{}: status", i + 1))?,
            delta_ps: num(cd, "delta_ps")?,
            sigma_ps: num(cg, "sigma_ps")?,
        });
    }
    Ok(rows)
}

/// The grid interval of `rows`, s: the smallest step of reference time per interval index
/// between consecutive rows; 0 with fewer than two rows on distinct intervals.
fn grid_interval_s(rows: &[EstimateRow]) -> f64 {
    rows.windows(2)
        .filter(|w| {
            w[1].interval > w[0].interval && w[1].reference_time_ps > w[0].reference_time_ps
        })
        .map(|w| {
            (w[1].reference_time_ps - w[0].reference_time_ps) as f64
                / (w[1].interval - w[0].interval) as f64
                / 1e12
        })
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.min(v))))
        .unwrap_or(0.0)
}

/// Writes `error-<link>.png` into `plot_dir` from the link's estimates CSV in `estimates_dir`
/// and its truth; returns the figure's path and how many locked estimates lie within 3 sigma
/// of the truth, of how many.
fn error_figure(
    link: &str,
    estimates_dir: &Path,
    plot_dir: &Path,
    truth: &BTreeMap<u64, f64>,
) -> Result<(PathBuf, (usize, usize))> {
    let csv = estimates_dir.join(format!("estimates-{link}.csv"));
    let text = std::fs::read_to_string(&csv).with_context(|| format!("read {}", csv.display()))?;
    let rows = parse_estimates(&csv, &text)?;
    let estimates: Vec<Estimate> = rows
        .iter()
        .map(|r| Estimate {
            time_s: r.reference_time_ps as f64 / 1e12,
            state: match r.status {
                SyncStatus::Locked => State::Locked,
                SyncStatus::Searching => State::Searching,
                SyncStatus::Lost => State::Lost,
                SyncStatus::Failed => State::Failed,
            },
            delta_ps: r.delta_ps,
            sigma_ps: r.sigma_ps,
        })
        .collect();
    let truth_ps: Vec<f64> = rows
        .iter()
        .map(|r| truth_at(truth, r.reference_time_ps).unwrap_or(f64::NAN))
        .collect();
    let errs = Errors {
        link,
        compared: "delta_est − delta_true",
        points: "locked estimates",
        origin_s: estimates.first().map_or(0.0, |e| e.time_s),
        interval_s: grid_interval_s(&rows),
        estimates: &estimates,
        truth_ps: &truth_ps,
        sessions_s: &[],
    };
    let png = plot_dir.join(format!("error-{link}.png"));
    error_png(&png, &errs)?;
    Ok((png, errs.within(3.0)))
}

/// The truth at `t`, interpolated linearly between the nearest samples (clamped at the ends).
fn truth_at(truth: &BTreeMap<u64, f64>, t: u64) -> Option<f64> {
    let lo = truth.range(..=t).next_back();
    let hi = truth.range(t..).next();
    match (lo, hi) {
        (Some((&t0, &d0)), Some((&t1, &d1))) if t1 > t0 => {
            Some(d0 + (d1 - d0) * (t - t0) as f64 / (t1 - t0) as f64)
        }
        (Some((_, &d)), _) | (None, Some((_, &d))) => Some(d),
        (None, None) => None,
    }
}

fn summary(a: &SummaryArgs) -> Result<()> {
    let mut parts = Vec::new();
    for path in &a.reports {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
        let v: Value =
            serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))?;
        parts.push((path, v));
    }
    let mut report = parts[0].1.clone();
    if parts.len() > 1 {
        let mut all = Vec::new();
        for (_, v) in &parts {
            all.extend(v["links"].as_array().cloned().unwrap_or_default());
        }
        report["links"] = Value::Array(all);
        report["correlators"] = parts
            .iter()
            .map(|(p, v)| json!({"report": p.display().to_string(), "latency": v["latency"]}))
            .collect();
    }
    let mut truths = BTreeMap::new();
    for t in &a.truths {
        let (link, path) = t
            .split_once('=')
            .with_context(|| format!("--truth {t:?}: expected LINK=PATH"))?;
        truths.insert(link.to_owned(), read_truth(path)?);
    }
    println!(
        "{:<12} {:>16} {:>16} {:>12} {:>10} {:>9} {:>10} {:>8} {:>6}",
        "link",
        "delta_true_ps",
        "delta_est_ps",
        "error_ps",
        "sigma_ps",
        "error/s",
        "status",
        "batches",
        "lost"
    );
    let links = report
        .get_mut("links")
        .and_then(Value::as_array_mut)
        .context("report has no links array")?;
    for l in links.iter_mut() {
        let name = l["link"].as_str().unwrap_or("?").to_owned();
        let t_ref = l["reference_time_ps"].as_u64();
        let truth = truths
            .get(&name)
            .and_then(|tr| t_ref.and_then(|t| truth_at(tr, t)));
        let est = l["delta_est_ps"].as_f64();
        let sigma = l["sigma_ps"].as_f64();
        let err = est.zip(truth).map(|(e, t)| e - t);
        let z = err.zip(sigma).map(|(e, s)| e / s);
        let obj = l.as_object_mut().context("link entry is not an object")?;
        obj.insert(
            "delta_true_ps".into(),
            truth.map_or(Value::Null, |v| json!(v)),
        );
        obj.insert("error_ps".into(), err.map_or(Value::Null, |v| json!(v)));
        obj.insert("error_sigmas".into(), z.map_or(Value::Null, |v| json!(v)));
        let f = |x: Option<f64>, p: usize| x.map_or("-".to_owned(), |v| format!("{v:.p$}"));
        println!(
            "{:<12} {:>16} {:>16} {:>12} {:>10} {:>9} {:>10} {:>8} {:>6}",
            name,
            f(truth, 1),
            f(est, 1),
            f(err, 1),
            f(sigma, 1),
            f(z, 2),
            obj["status"].as_str().unwrap_or("?"),
            obj["batches_received"],
            obj["batches_lost"]
        );
    }
    for l in links.iter() {
        if l["predictions"].as_str() == Some("none") {
            println!(
                "note: link {} ran without predicted link states: no range-rate prior and no \
                 non-reciprocity correction (replay foreign files with --scenario and --link to \
                 predict them)",
                l["link"].as_str().unwrap_or("?")
            );
        }
    }
    for (path, part) in &parts {
        if parts.len() > 1 {
            println!("correlator {}:", path.display());
        }
        println!("latency (us)      p50        p90        p99      p99.9        max      count");
        for key in ["ipc_ns", "processing_ns", "end_to_end_ns"] {
            let p = &part["latency"][key];
            let us = |k: &str| {
                p[k].as_f64()
                    .map_or("-".to_owned(), |v| format!("{:.1}", v / 1e3))
            };
            println!(
                "{:<14} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
                key.trim_end_matches("_ns"),
                us("p50_ns"),
                us("p90_ns"),
                us("p99_ns"),
                us("p999_ns"),
                us("max_ns"),
                p["count"]
            );
        }
    }
    if let Some(dir) = &a.plot_dir {
        plot_errors(a, dir, &report, &truths)?;
    }
    if let Some(path) = &a.timescale_report {
        let clock_truth = match &a.clock_truth_scenario {
            Some(name) => Some(skyclock_world::load_scenario(name)?),
            None => None,
        };
        let judged = judge_timescale(path, &truths, a.plot_dir.as_deref(), clock_truth.as_ref())?;
        let obj = report
            .as_object_mut()
            .context("the report is not an object")?;
        let mut pairs = judged["pairs"].clone();
        if let Some(scenario) = &clock_truth {
            for p in pairs.as_array_mut().into_iter().flatten() {
                let names: Vec<String> = p["pair"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect();
                let day = link_plan::pair_day(scenario, &names, a.sky_at_s, a.sky_duration_s)?;
                let sky = link_plan::sky_connected_fraction_pct(&day, a.sky_holdover_min * 60.0)?;
                println!(
                    "sky model, pair {} - {}: master-clock connected fraction {sky:.1} % at tau = {} min (live: {:.1} % sub-ns)",
                    names[0], names[1], a.sky_holdover_min, p["subns_fraction_pct"].as_f64().unwrap_or(f64::NAN)
                );
                p["sky_model_connected_fraction_pct"] = json!(sky);
            }
        }
        obj.insert("pairs".into(), pairs);
        obj.insert("nodes".into(), judged["nodes"].clone());
        obj.insert("timescale".into(), judged);
    }
    if let Some(dir) = &a.publish_logs_dir {
        let tags = count_published_tags(dir)?;
        report["tags_emulated"] = json!(tags);
        println!("tags emulated (the publish logs' counts): {tags}");
    }
    if let Some(w) = a.wall_s {
        report["wall_s"] = json!(w);
    }
    if let Some(out) = &a.out {
        std::fs::write(out, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("write {}", out.display()))?;
        println!("report: {}", out.display());
    }
    Ok(())
}

/// The truth of `x_B - x_A` between two nodes at B time `t_ps`, ps: the links' true deltas
/// (each `x_b - x_a` of its ends) summed along a path from `a` to `b` in the graph of `links`
/// `(id, node_a, node_b)`, found breadth first; `None` without a path whose every link has a
/// truth.
fn pair_truth_path(
    links: &[(String, String, String)],
    truths: &BTreeMap<String, BTreeMap<u64, f64>>,
    a: &str,
    b: &str,
) -> Option<Vec<(String, f64)>> {
    let mut came: BTreeMap<String, Option<(String, String, f64)>> = BTreeMap::new();
    came.insert(a.to_owned(), None);
    let mut queue = std::collections::VecDeque::from([a.to_owned()]);
    while let Some(n) = queue.pop_front() {
        if n == b {
            let mut path = Vec::new();
            let mut at = n;
            while let Some(Some((prev, link, sign))) = came.get(&at).cloned() {
                path.push((link, sign));
                at = prev;
            }
            return Some(path);
        }
        for (id, x, y) in links.iter().filter(|l| truths.contains_key(&l.0)) {
            let step = if *x == n {
                Some((y, 1.0))
            } else if *y == n {
                Some((x, -1.0))
            } else {
                None
            };
            if let Some((next, sign)) = step {
                if !came.contains_key(next) {
                    came.insert(next.clone(), Some((n.clone(), id.clone(), sign)));
                    queue.push_back(next.clone());
                }
            }
        }
    }
    None
}

/// Judges the time scale's pair against the truth (see `SummaryArgs::timescale_report`),
/// prints the figures and returns them as JSON: the share of the grid's steps that were
/// sub-nanosecond (1 sigma below 1 ns, the untied steps counting as not), the median sigma,
/// the RMS error, the shares within 3 and beyond 5 sigma, and the flagged links.
fn judge_timescale(
    path: &Path,
    truths: &BTreeMap<String, BTreeMap<u64, f64>>,
    plot_dir: Option<&Path>,
    clock_truth: Option<&skyclock_sky::Scenario>,
) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    let ts: Value =
        serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))?;
    let links: Vec<(String, String, String)> = ts["links"]
        .as_array()
        .context("the time scale's report has no links")?
        .iter()
        .map(|l| {
            (
                l["link"].as_str().unwrap_or("?").to_owned(),
                l["node_a"].as_str().unwrap_or("?").to_owned(),
                l["node_b"].as_str().unwrap_or("?").to_owned(),
            )
        })
        .collect();
    let flagged: Vec<Value> = ts["links"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|l| !l["flagged"].is_null())
        .map(|l| json!({"link": l["link"], "reason": l["flagged"]}))
        .collect();
    let Some(pair) = ts["pair"]["pair"].as_array() else {
        println!("time scale: no pair was requested (--pair A --pair B)");
        return Ok(json!({"pairs": [], "flagged_links": flagged, "nodes": ts["nodes"]}));
    };
    let (a, b) = (
        pair[0].as_str().unwrap_or("?").to_owned(),
        pair[1].as_str().unwrap_or("?").to_owned(),
    );
    let csv = path.with_file_name("timescale-pair.csv");
    let text = std::fs::read_to_string(&csv).with_context(|| format!("read {}", csv.display()))?;
    let path_links = pair_truth_path(&links, truths, &a, &b);
    let clocks = match clock_truth {
        Some(s) => Some(link_plan::pair_clock_truth(s, &a, &b)?),
        None => None,
    };
    let (mut steps, mut subns, mut sigmas, mut err2, mut within, mut beyond5, mut judged) =
        (0usize, 0usize, Vec::new(), 0.0, 0usize, 0usize, 0usize);
    // The figure's points: every step, tied (locked) or not, with its truth.
    let (mut points, mut point_truths) = (Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let [t_s, _, _, offset, sigma, sub] = f[..] else {
            bail!(
                "{}:{}: expected t_s,node_a,node_b,offset_ps,sigma_ps,sub_ns",
                csv.display(),
                i + 1
            );
        };
        let num = |x: &str, what: &str| -> Result<f64> {
            x.parse()
                .with_context(|| format!("{}:{}: {what}", csv.display(), i + 1))
        };
        let (t_s, offset, sigma) = (
            num(t_s, "t_s")?,
            num(offset, "offset_ps")?,
            num(sigma, "sigma_ps")?,
        );
        steps += 1;
        subns += usize::from(sub == "1");
        points.push(Estimate {
            time_s: t_s,
            state: if offset.is_finite() {
                State::Locked
            } else {
                State::Searching
            },
            delta_ps: offset,
            sigma_ps: sigma,
        });
        point_truths.push(f64::NAN);
        if !offset.is_finite() {
            continue;
        }
        sigmas.push(sigma);
        let t_ps = (t_s * 1e12).round() as u64;
        let truth = if let Some(f) = &clocks {
            Some(f(t_s))
        } else {
            path_links.as_ref().and_then(|p| {
                p.iter()
                    .map(|(l, sign)| {
                        truths
                            .get(l)
                            .and_then(|tr| truth_at(tr, t_ps))
                            .map(|d| sign * d)
                    })
                    .sum::<Option<f64>>()
            })
        };
        if let Some(truth) = truth {
            *point_truths.last_mut().expect("pushed above") = truth;
            let z = (offset - truth) / sigma;
            err2 += (offset - truth).powi(2);
            within += usize::from(z.abs() <= 3.0);
            beyond5 += usize::from(z.abs() > 5.0);
            judged += 1;
        }
    }
    sigmas.sort_by(f64::total_cmp);
    let pct = |n: usize, of: usize| {
        if of > 0 {
            100.0 * n as f64 / of as f64
        } else {
            f64::NAN
        }
    };
    let median = sigmas.get(sigmas.len() / 2).copied().unwrap_or(f64::NAN);
    let rms = if judged > 0 {
        (err2 / judged as f64).sqrt()
    } else {
        f64::NAN
    };
    println!(
        "time scale, pair {a} - {b}: {:.1} % of {steps} steps sub-ns, median sigma {median:.1} ps, RMS error {rms:.1} ps, {:.1} % within 3 sigma, {beyond5} beyond 5 sigma ({judged} steps judged{})",
        pct(subns, steps),
        pct(within, judged),
        match (&clocks, &path_links) {
            (Some(_), _) => " against the nodes' true clocks".to_string(),
            (None, Some(p)) => format!(
                " against the truth along {}",
                p.iter().map(|(l, _)| l.as_str()).collect::<Vec<_>>().join(", ")
            ),
            (None, None) => ": no path of links with a truth joins them".into(),
        }
    );
    for f in &flagged {
        println!("time scale flagged link {}: {}", f["link"], f["reason"]);
    }
    let plan = &ts["sessions"];
    if plan["planned"].as_u64().unwrap_or(0) > 0 {
        println!(
            "time scale against the geometry's plan: {} sync sessions planned, {} missed (no locked estimate), {} locked estimates outside every session, {} refused as predicted not visible",
            plan["planned"], plan["missed"], plan["unplanned_estimates"], plan["refused_not_visible"]
        );
    }
    if let Some(dir) = plot_dir.filter(|_| !points.is_empty()) {
        let label = format!("time scale, {a} - {b}");
        let sessions = plan_sessions(path);
        let interval_s = match &points[..] {
            [p, q, ..] => q.time_s - p.time_s,
            _ => 1.0,
        };
        let errs = Errors {
            link: &label,
            compared: "offset − truth (x_B − x_A)",
            points: "tied steps",
            origin_s: points[0].time_s,
            interval_s,
            estimates: &points,
            truth_ps: &point_truths,
            sessions_s: &sessions,
        };
        let png = dir.join("timescale-pair-error.png");
        match error_png(&png, &errs) {
            Ok(()) => println!("figure: {}", png.display()),
            Err(e) => eprintln!("no figure {}: {e}", png.display()),
        }
        carriers_figure(
            path,
            &ts,
            points[0].time_s,
            &format!("time scale, {a} - {b}"),
            dir,
        );
    }
    Ok(json!({
        "pairs": [{
            "pair": [a, b],
            "steps": steps,
            "subns_fraction_pct": pct(subns, steps),
            "median_sigma_ps": median,
            "rms_error_ps": rms,
            "within_3sigma_pct": pct(within, judged),
            "beyond_5sigma": beyond5,
            "judged_steps": judged,
        }],
        "flagged_links": flagged,
        "sessions": plan,
        "nodes": ts["nodes"],
    }))
}

/// Draws which links carried the time scale (`timescale-links.png` in `dir`) from the
/// `timescale-sessions.csv` beside its report: a row per link, ground links first (by station),
/// then those between satellites, each session green where it locked and red where it was
/// missed. Says why when it cannot.
fn carriers_figure(report: &Path, ts: &Value, origin_s: f64, title: &str, dir: &Path) {
    let csv = report.with_file_name("timescale-sessions.csv");
    let Ok(text) = std::fs::read_to_string(&csv) else {
        return;
    };
    let node_a = |link: &str| -> String {
        ts["links"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|l| l["link"] == link)
            .and_then(|l| l["node_a"].as_str())
            .unwrap_or("")
            .to_owned()
    };
    // (group, link) -> the link's sessions, (start, end, locked).
    type Sessions = Vec<(f64, f64, bool)>;
    let mut rows: BTreeMap<(String, String), Sessions> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let [link, _, start, end, _, locked] = f[..] else {
            continue;
        };
        let (Ok(start), Ok(end), Ok(locked)) = (
            start.parse::<f64>(),
            end.parse::<f64>(),
            locked.parse::<u64>(),
        ) else {
            continue;
        };
        let a = node_a(link);
        let group = if a.split_once(':').is_some_and(|(m, k)| {
            m.trim().parse::<u32>().is_ok() && k.trim().parse::<u32>().is_ok()
        }) {
            // `~` sorts after the ground groups; it is trimmed from the label.
            "~between satellites".to_owned()
        } else {
            format!("ground, {a}")
        };
        rows.entry((group, link.to_owned())).or_default().push((
            start - origin_s,
            end - origin_s,
            locked > 0,
        ));
    }
    let rows: Vec<skyclock_plots::carriers::LinkRow> = rows
        .into_iter()
        .map(
            |((group, link), sessions)| skyclock_plots::carriers::LinkRow {
                link,
                group: group.trim_start_matches('~').to_owned(),
                sessions,
            },
        )
        .collect();
    let png = dir.join("timescale-links.png");
    let x_desc = skyclock_plots::estimates::time_axis(origin_s);
    let c = skyclock_plots::carriers::Carriers {
        title,
        x_desc: &x_desc,
        rows: &rows,
    };
    match skyclock_plots::carriers::carriers_png(&png, &c) {
        Ok(()) => println!(
            "figure: {} (which links carried the time scale)",
            png.display()
        ),
        Err(e) => eprintln!("no figure {}: {e}", png.display()),
    }
}

/// The sync sessions of the link plan beside a time scale's report (`link-plan.toml`, as
/// `scripts/run --master-clock` writes it), `(start, end)` in s, each once; none without one.
fn plan_sessions(report: &Path) -> Vec<(f64, f64)> {
    let Ok(text) = std::fs::read_to_string(report.with_file_name("link-plan.toml")) else {
        return Vec::new();
    };
    let Ok(plan) = skyclock_world::schedule::PlanFile::parse(&text) else {
        return Vec::new();
    };
    let mut starts: Vec<f64> = plan
        .links
        .iter()
        .flat_map(|l| l.sessions_s.iter().copied())
        .collect();
    starts.sort_by(f64::total_cmp);
    starts.dedup();
    starts.iter().map(|&t| (t, t + plan.session_s)).collect()
}

/// The tags of every `published-*.csv` publish log in `dir`: the sum of their `count` column.
fn count_published_tags(dir: &Path) -> Result<u64> {
    let mut total = 0u64;
    for entry in std::fs::read_dir(dir).with_context(|| format!("read {}", dir.display()))? {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if !(name.starts_with("published-") && name.ends_with(".csv")) {
            continue;
        }
        let text = std::fs::read_to_string(&path)?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let col = header
            .iter()
            .position(|h| *h == "count")
            .with_context(|| format!("{}: no count column", path.display()))?;
        for (i, line) in lines.enumerate() {
            let n: u64 = line
                .split(',')
                .nth(col)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{}:{}: count", path.display(), i + 2))?;
            total += n;
        }
    }
    Ok(total)
}

/// Writes the error figure of every link of `report` that has a truth into `dir`, and prints
/// where each went with its share within 3 sigma. A link whose figure cannot be made is
/// reported on stderr and skipped: the summary above stands without it.
fn plot_errors(
    a: &SummaryArgs,
    dir: &Path,
    report: &Value,
    truths: &BTreeMap<String, BTreeMap<u64, f64>>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let estimates_dir = match &a.estimates_dir {
        Some(d) => d.clone(),
        None => a.reports[0]
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
    };
    let links = report["links"].as_array().map_or(&[][..], Vec::as_slice);
    for name in links.iter().filter_map(|l| l["link"].as_str()) {
        let Some(truth) = truths.get(name) else {
            eprintln!("{name}: no truth given, so no error figure");
            continue;
        };
        match error_figure(name, &estimates_dir, dir, truth) {
            Ok((png, (inside, n))) if n > 0 => println!(
                "figure: {} ({inside} of {n} locked estimates, {:.1} %, within 3 sigma)",
                png.display(),
                100.0 * inside as f64 / n as f64
            ),
            Ok((png, _)) => println!("figure: {} (no locked estimate)", png.display()),
            Err(e) => eprintln!("{name}: no error figure: {e:#}"),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_is_interpolated_between_samples_and_clamped_at_the_ends() {
        let t: BTreeMap<u64, f64> = [(100, 1.0), (200, 3.0)].into_iter().collect();
        assert_eq!(truth_at(&t, 150), Some(2.0));
        assert_eq!(truth_at(&t, 100), Some(1.0));
        assert_eq!(truth_at(&t, 50), Some(1.0));
        assert_eq!(truth_at(&t, 250), Some(3.0));
        assert_eq!(truth_at(&BTreeMap::new(), 1), None);
    }

    #[test]
    fn estimate_rows_are_read_by_column_name_and_give_the_grid_interval() {
        let text = "\
interval,reference_time_ps,status,reason,delta_ps,sigma_ps
3,16075450000000000,searching,acquiring,NaN,NaN
4,16075550000000000,locked,none,9022804.5,12.3
6,16075750000000000,lost,significance_dropped,NaN,NaN
";
        let rows = parse_estimates(Path::new("e.csv"), text).unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[1].status, SyncStatus::Locked);
        assert_eq!((rows[1].delta_ps, rows[1].sigma_ps), (9022804.5, 12.3));
        assert!(rows[0].delta_ps.is_nan());
        assert!((grid_interval_s(&rows) - 0.1).abs() < 1e-12);
        let bad = "interval,reference_time_ps,status,delta_ps,sigma_ps\n1,2,sleeping,0,1\n";
        let e = parse_estimates(Path::new("e.csv"), bad).unwrap_err();
        assert!(format!("{e:#}").contains("e.csv:2: status"), "{e:#}");
    }
}
