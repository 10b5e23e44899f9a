//! `skyclock-ctl link-plan`: the links a station pair needs from the constellation and their
//! sync sessions, from the sky model (`skyclock_sky::network`), written as a plan file for
//! `skyclock-source --plan`; and the sky model's connected fraction of the same pair, for the
//! summary's side-by-side judgement.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use skyclock_sky::network::{
    pair_schedule, PairSchedule, ScheduleParams, DEFAULT_MAX_CHAIN_T_BIN_S,
};
use skyclock_sky::SessionSchedule;
use skyclock_sky::{figures_of_merit, DayAnalysis, Holdover, Mode, Scenario, Station, WindowKind};
use skyclock_world::schedule::{run_schedule, PlanFile};

/// Arguments of `link-plan`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  skyclock-ctl link-plan --scenario master-clock --pair \"New York\" \
    --pair Madrid --duration-s 3600 --out plan.toml"
)]
pub struct LinkPlanArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "master-clock")]
    scenario: String,
    /// The two stations (catalogue names or `LAT,LON`), A then B.
    #[arg(
        long = "pair",
        num_args = 1,
        allow_hyphen_values = true,
        required = true
    )]
    pair: Vec<String>,
    /// Start of the plan, s of sim time.
    #[arg(long, default_value_t = 0.0)]
    at_s: f64,
    /// The same start as UTC (2026-12-25T12:00:00Z), instead of --at-s: seconds after the
    /// scenario's `time.epoch_utc` (elapsed, leap seconds counted).
    #[arg(long, value_name = "UTC", conflicts_with = "at_s")]
    at: Option<String>,
    /// Length of the plan, s.
    #[arg(long, default_value_t = 86_400.0)]
    duration_s: f64,
    /// Length of every sync session, s. Default: the scenario's `[sessions]`, or else 2 s.
    #[arg(long)]
    session_s: Option<f64>,
    /// The slot: every needed link runs one session per slot, s. Default: the scenario's
    /// `[sessions]` period, or else 600 s.
    #[arg(long)]
    session_period_s: Option<f64>,
    /// A slot is served only by a chain of links whose worst sky-model t_bin over the session
    /// is below this, ns (the sky model's sub-ns threshold is 1 ns, but the links of a chain
    /// seldom peak at once; the live pipeline measures what the chain achieves).
    #[arg(long, default_value_t = DEFAULT_MAX_CHAIN_T_BIN_S * 1e9)]
    max_t_bin_ns: f64,
    /// Where to write the plan file (TOML).
    #[arg(long)]
    out: PathBuf,
}

/// The day analysis of a pair over `[at_s, at_s + duration_s]` on the scenario's grid step.
pub fn pair_day(
    scenario: &Scenario,
    pair: &[String],
    at_s: f64,
    duration_s: f64,
) -> Result<DayAnalysis> {
    if pair.len() != 2 {
        bail!("give exactly two --pair stations (got {})", pair.len());
    }
    let mut s = scenario.clone();
    s.time.start_s = at_s;
    s.time.duration_s = duration_s;
    let stations = pair
        .iter()
        .map(|n| Station::parse(n, &s).with_context(|| format!("--pair {n:?}")))
        .collect::<Result<Vec<_>>>()?;
    Ok(DayAnalysis::compute(&s, stations, &()))
}

/// The sky model's master-clock connected fraction of the pair over the day analysed, with a
/// centred holdover window of `tau_s` (model.md section 5; the paper's setting is 10 min), %.
pub fn sky_connected_fraction_pct(day: &DayAnalysis, tau_s: f64) -> Result<f64> {
    let h = Holdover::new(tau_s, WindowKind::Centered)?;
    let trace = day
        .pair_traces(h, Mode::MasterClock, &[(0, 1)], &())
        .remove(0);
    Ok(figures_of_merit(&trace, day.step_s)
        .connected_fraction_pct
        .unwrap_or(0.0))
}

/// Runs `link-plan`: writes the plan file and prints each link's `--link` text on stdout, one
/// per line; the schedule's summary goes to stderr.
pub fn link_plan(a: &LinkPlanArgs) -> Result<()> {
    let scenario = skyclock_world::load_scenario(&a.scenario)?;
    let at_s = scenario
        .time
        .resolve_at_s(a.at_s, a.at.as_deref())
        .context("--at")?;
    let day = pair_day(&scenario, &a.pair, at_s, a.duration_s)?;
    let (session_s, period_s) = run_schedule(&scenario, a.session_s, a.session_period_s);
    let session_s = session_s.unwrap_or(SessionSchedule::default().session_s);
    let p = ScheduleParams {
        start_s: at_s,
        duration_s: a.duration_s,
        session_s,
        period_s,
        max_t_bin_s: a.max_t_bin_ns * 1e-9,
    };
    let sched = pair_schedule(&day, 0, 1, &p)?;
    let pair = [a.pair[0].clone(), a.pair[1].clone()];
    let plan = PlanFile::from_schedule(&a.scenario, pair, session_s, period_s, &sched);
    std::fs::write(&a.out, plan.to_toml())
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    print_summary(&sched, &p);
    for l in &plan.links {
        println!("{}", l.spec);
    }
    Ok(())
}

/// The schedule in a few lines on stderr: links, sessions, served slots and why others are not.
fn print_summary(sched: &PairSchedule, p: &ScheduleParams) {
    let ground = sched
        .links
        .iter()
        .filter(|l| matches!(l.link, skyclock_sky::Link::Ground { .. }))
        .count();
    eprintln!(
        "link plan: {} links ({ground} ground, {} between satellites), {} sessions of {} s \
         ({:.0} s of photons), {} of {} slots of {} s served",
        sched.links.len(),
        sched.links.len() - ground,
        sched.sessions(),
        p.session_s,
        sched.sessions() as f64 * p.session_s,
        sched.served_slots(),
        sched.slots.len(),
        p.period_s
    );
    let mut reasons: Vec<(String, usize)> = Vec::new();
    for s in &sched.slots {
        if let Some(why) = &s.unserved {
            match reasons.iter_mut().find(|(r, _)| r == why) {
                Some((_, n)) => *n += 1,
                None => reasons.push((why.clone(), 1)),
            }
        }
    }
    for (why, n) in reasons {
        eprintln!("  {n} slot(s) unserved: {why}");
    }
}

/// A node's true clock, as the emulator realizes it: the scenario's clock spec of the node and
/// the node's seed (a station by catalogue name or `LAT,LON`, a satellite by `M:K`).
fn node_clock(scenario: &Scenario, node: &str) -> Result<skyclock_photons::Clock> {
    let (spec, seed) = match skyclock_sky::SatId::parse(node) {
        Ok(id) => (
            scenario.clocks.satellite(id),
            skyclock_photons::config::sat_node_seed(id),
        ),
        Err(_) => {
            let st = Station::parse(node, scenario).with_context(|| format!("node {node:?}"))?;
            (
                scenario.clocks.station(&st.name),
                skyclock_photons::config::station_node_seed(&st),
            )
        }
    };
    Ok(skyclock_photons::Clock::new(
        skyclock_photons::ClockModel::from_spec(spec),
        seed,
    ))
}

/// The true offset `x_B - x_A` of two nodes' clocks at true time `t_s`, ps, from the clocks
/// themselves: the reporting side's truth of a pair, right between sessions too (no link's
/// truth exists there). Valid when no offset is injected on any clock (`--master-clock`).
pub fn pair_clock_truth(scenario: &Scenario, a: &str, b: &str) -> Result<impl Fn(f64) -> f64> {
    let (ca, cb) = (node_clock(scenario, a)?, node_clock(scenario, b)?);
    Ok(move |t_s: f64| cb.correction_ps(t_s * 1e12) - ca.correction_ps(t_s * 1e12))
}
