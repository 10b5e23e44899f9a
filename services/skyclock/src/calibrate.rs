//! `skyclock calibrate`: the acquisition estimate against the truth over whole passes, spans
//! and seeds (issue 16). The scan lives in `skyclock_experiments::calibrate`; this command
//! parses the plan, shows progress and writes the tables and the figure.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use serde::Serialize;
use skyclock_experiments::calibrate::{
    instant_at, pass_instants, run_calibration, CalibrationParams, CalibrationPoint,
    CalibrationReport, PointResult, ZStats, GAUSS_BEYOND_3,
};
use skyclock_sky::{Link, SatId, Station};

use crate::common::{self, Bar, Format};
use crate::plot::{ensure_fonts, FONT};

/// Flags of `skyclock calibrate`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  skyclock calibrate --scenario single-orbit,realistic \
    --station \"New York\" --sat 0:3 --from-s 15000 --passes 1 --elevations-deg 10,30 \
    --spans-ms 10,30,100,300,1000 --seeds 30 --out-dir out/calibrate\n  \
    skyclock calibrate --passes 0 --at-s 16200 --spans-ms 100 --seeds 100\n\n\
    Each trial emulates the default link workload (R = 1e7 pairs/s per source, background \
    1e5/s and 500 dark counts/s per detector, 350 ps jitter, 50 ns dead time, 1 ps tags) over \
    a span centred on the instant, acquires with no prior on the offset (as `skyclock link`), \
    and compares delta with the emulator's truth: z = (estimate - truth) / sigma. An honest \
    estimate has mean z 0, RMS z 1 and 0.27 % of |z| beyond 3. Writes calibration_points.csv \
    (one row per point), calibration_trials.csv (one row per trial), calibration.json and \
    calibration.png to --out-dir."
)]
pub struct Args {
    /// Scenarios to scan (comma-separated): built-ins (single-orbit, master-clock, realistic)
    /// or TOML scenario files.
    #[arg(long, value_delimiter = ',', default_values_t = ["single-orbit".to_string(), "realistic".to_string()])]
    pub scenario: Vec<String>,
    /// Ground station (party A): catalogue name or LAT,LON in degrees.
    #[arg(long, default_value = "New York")]
    pub station: String,
    /// Satellite (party B), M:K (orbit from 0, satellite from 1).
    #[arg(long, default_value = "0:3")]
    pub sat: String,
    /// Passes are searched from this true time, s after the scenario epoch (a pass in
    /// progress then is skipped).
    #[arg(long, default_value_t = 15_000.0, value_name = "S")]
    pub from_s: f64,
    /// Whole passes to scan (0: only the --at-s instants).
    #[arg(long, default_value_t = 1)]
    pub passes: u32,
    /// Elevations, degrees (comma-separated): each gives a rising and a setting instant of
    /// every pass; the culmination (range rate 0) is always scanned. Low elevations are where
    /// the range rate is largest.
    #[arg(long, value_delimiter = ',', default_values_t = [10.0, 30.0], value_name = "DEG")]
    pub elevations_deg: Vec<f64>,
    /// Further instants to scan, true time in s (comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "S")]
    pub at_s: Vec<f64>,
    /// Further instants as UTC (comma-separated; 2026-12-25T12:00:00Z), converted through
    /// the scenario's `time.epoch_utc` (elapsed seconds, leap seconds counted).
    #[arg(long, value_delimiter = ',', value_name = "UTC")]
    pub at: Vec<String>,
    /// Span lengths on B's clock, ms (comma-separated), each centred on the instant.
    #[arg(long, value_delimiter = ',', default_values_t = [10.0, 30.0, 100.0, 300.0, 1000.0], value_name = "MS")]
    pub spans_ms: Vec<f64>,
    /// Trials (seeds) per point. The mean z of n trials has a standard error of 1/sqrt(n)
    /// (0.18 at 30), its RMS one of about 1/sqrt(2n).
    #[arg(long, default_value_t = 30)]
    pub seeds: u32,
    /// Seed from which every trial's link seed derives.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub inject: common::Injection,
    /// Directory for the CSV tables, the JSON and the PNG figure.
    #[arg(long, default_value = "out/calibrate", value_name = "DIR")]
    pub out_dir: PathBuf,
    /// Output on stdout: a readable table, or one JSON object.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// A z distribution, for JSON.
#[derive(Debug, Serialize)]
struct Z {
    n: usize,
    mean: f64,
    rms: f64,
    beyond_3: f64,
    max_abs: f64,
}

impl From<ZStats> for Z {
    fn from(z: ZStats) -> Z {
        Z {
            n: z.n,
            mean: z.mean,
            rms: z.rms,
            beyond_3: z.beyond_3,
            max_abs: z.max_abs,
        }
    }
}

/// One row of `calibration_points.csv` and of the JSON `points`.
#[derive(Debug, Serialize)]
struct Row {
    scenario: String,
    link: String,
    pass: u32,
    phase: String,
    t_s: f64,
    elevation_deg: f64,
    range_rate_mps: f64,
    span_ms: f64,
    trials: usize,
    failures: usize,
    z: Z,
    z_ab: Z,
    z_ba: Z,
    mean_sigma_ps: f64,
    rms_error_ps: f64,
}

#[derive(Debug, Serialize)]
struct Json {
    seeds: u32,
    use_range_rate_prior: bool,
    overall: Z,
    gauss_beyond_3: f64,
    worst_abs_mean_z: f64,
    points: Vec<Row>,
}

fn row(p: &PointResult) -> Row {
    let pt = &p.point;
    Row {
        scenario: pt.scenario.name.clone(),
        link: pt.link.name(),
        pass: pt.instant.pass,
        phase: pt.instant.phase.label(),
        t_s: pt.instant.t_s,
        elevation_deg: pt.instant.elevation_deg,
        range_rate_mps: pt.instant.range_rate_mps,
        span_ms: pt.span_s * 1e3,
        trials: p.trials.len(),
        failures: p.failures,
        z: p.z.into(),
        z_ab: p.z_peaks[0].into(),
        z_ba: p.z_peaks[1].into(),
        mean_sigma_ps: p.mean_sigma_ps,
        rms_error_ps: p.rms_error_ps,
    }
}

/// Runs `skyclock calibrate`.
pub fn run(a: Args) -> Result<()> {
    let range_ps = a.inject.offset_range_ps()?;
    if a.spans_ms.is_empty() {
        bail!("--spans-ms needs at least one span");
    }
    for &s in &a.spans_ms {
        if !(s.is_finite() && s > 0.0 && s <= 10_000.0) {
            bail!("--spans-ms {s} must be in (0, 10000]");
        }
    }
    let mut points = Vec::new();
    for name in &a.scenario {
        let scenario = common::load_scenario(name)?;
        let station = Station::parse(&a.station, &scenario)?;
        let c = skyclock_sky::Constellation::new(&scenario);
        let sat = c.check(SatId::parse(&a.sat)?)?;
        let link = Link::Ground { station, sat };
        let mut instants = pass_instants(&scenario, &link, a.from_s, a.passes, &a.elevations_deg);
        if instants.len() < (a.passes as usize) {
            bail!(
                "found fewer than {} passes of {} within two days after {} s",
                a.passes,
                link.name(),
                a.from_s
            );
        }
        instants.extend(a.at_s.iter().map(|&t| instant_at(&scenario, &link, t)));
        for utc in &a.at {
            let t = scenario.time.seconds_at_utc(utc).context("--at")?;
            instants.push(instant_at(&scenario, &link, t));
        }
        for inst in instants {
            for &span_ms in &a.spans_ms {
                points.push(CalibrationPoint {
                    scenario: scenario.clone(),
                    link: link.clone(),
                    instant: inst.clone(),
                    span_s: span_ms * 1e-3,
                });
            }
        }
    }
    if points.is_empty() {
        bail!("nothing to scan: give --passes >= 1 or --at-s");
    }
    let mut p = CalibrationParams::new(points);
    p.seeds = a.seeds;
    p.base_seed = a.seed;
    p.delta_ps = a.inject.delta_ps;
    p.freq_offset = a.inject.freq_offset;
    p.use_range_rate_prior = !a.inject.no_prior;
    p.acquire.offset_range_ps = range_ps;
    p.validate()?;
    let report = {
        let bar = Bar::new(
            (p.points.len() * p.seeds as usize) as u64,
            "calibration scan",
        );
        run_calibration(&p, &bar)?
    };
    let json = Json {
        seeds: a.seeds,
        use_range_rate_prior: !a.inject.no_prior,
        overall: report.overall.into(),
        gauss_beyond_3: GAUSS_BEYOND_3,
        worst_abs_mean_z: report.worst_bias(1),
        points: report.points.iter().map(row).collect(),
    };
    write_csv(&report, &json, &a.out_dir)?;
    write_png(&report, &common::out_path(&a.out_dir, "calibration.png")?)?;
    match a.format {
        Format::Json => println!("{}", serde_json::to_string(&json)?),
        Format::Table => print_table(&json, &a.out_dir),
    }
    Ok(())
}

fn write_csv(r: &CalibrationReport, j: &Json, dir: &Path) -> Result<()> {
    let create = |name: &str| -> Result<std::io::BufWriter<std::fs::File>> {
        let path = common::out_path(dir, name)?;
        Ok(std::io::BufWriter::new(
            std::fs::File::create(&path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        ))
    };
    let mut f = create("calibration_points.csv")?;
    writeln!(
        f,
        "scenario,link,pass,phase,t_s,elevation_deg,range_rate_mps,span_ms,trials,failures,\
         locked,mean_z,rms_z,beyond_3,max_abs_z,mean_z_ab,rms_z_ab,mean_z_ba,rms_z_ba,\
         mean_sigma_ps,rms_error_ps"
    )?;
    for p in &j.points {
        writeln!(
            f,
            "{},{},{},{},{:.3},{:.3},{:.3},{},{},{},{},{:.4},{:.4},{:.4},{:.3},{:.4},{:.4},{:.4},\
             {:.4},{:.4},{:.4}",
            p.scenario,
            p.link,
            p.pass,
            p.phase,
            p.t_s,
            p.elevation_deg,
            p.range_rate_mps,
            p.span_ms,
            p.trials,
            p.failures,
            p.z.n,
            p.z.mean,
            p.z.rms,
            p.z.beyond_3,
            p.z.max_abs,
            p.z_ab.mean,
            p.z_ab.rms,
            p.z_ba.mean,
            p.z_ba.rms,
            p.mean_sigma_ps,
            p.rms_error_ps
        )?;
    }
    f.flush()?;
    let mut f = create("calibration_trials.csv")?;
    writeln!(
        f,
        "scenario,phase,t_s,span_ms,seed,status,error_ps,sigma_ps,z,ab_error_ps,ab_sigma_ps,\
         ba_error_ps,ba_sigma_ps,coincidences_ab,coincidences_ba,accidentals_ab,accidentals_ba,\
         rms_ab_ps,rms_ba_ps,curved_ab,curved_ba,range_rate_est_mps"
    )?;
    for p in &r.points {
        let pt = &p.point;
        for t in &p.trials {
            let head = format!(
                "{},{},{:.3},{},{}",
                pt.scenario.name,
                pt.instant.phase.label(),
                pt.instant.t_s,
                pt.span_s * 1e3,
                t.seed
            );
            match t.outcome {
                Ok(l) => writeln!(
                    f,
                    "{head},locked,{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{:.2},{:.2},\
                     {:.2},{:.2},{},{},{:.4}",
                    l.error_ps,
                    l.sigma_ps,
                    l.z(),
                    l.ab_error_ps,
                    l.ab_sigma_ps,
                    l.ba_error_ps,
                    l.ba_sigma_ps,
                    l.coincidences[0],
                    l.coincidences[1],
                    l.accidentals[0],
                    l.accidentals[1],
                    l.rms_ps[0],
                    l.rms_ps[1],
                    l.curved[0],
                    l.curved[1],
                    l.range_rate_mps
                )?,
                Err(reason) => writeln!(f, "{head},{reason},,,,,,,,,,,,,,,,")?,
            }
        }
    }
    f.flush()?;
    let path = common::out_path(dir, "calibration.json")?;
    std::fs::write(&path, serde_json::to_string_pretty(j)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn print_table(j: &Json, dir: &Path) {
    println!(
        "{:<13} {:>8} {:>8} {:>6} {:>8} {:>7} {:>6} {:>7} {:>6} {:>6} {:>7} {:>7} {:>8}",
        "scenario",
        "point",
        "t s",
        "el",
        "v m/s",
        "span ms",
        "lock",
        "mean z",
        "rms z",
        ">3s",
        "z AB",
        "z BA",
        "sigma ps"
    );
    for p in &j.points {
        println!(
            "{:<13} {:>8} {:>8.1} {:>6.1} {:>8.0} {:>7} {:>6} {:>7.2} {:>6.2} {:>6} {:>7.2} {:>7.2} {:>8.2}",
            p.scenario,
            format!("{} {}", p.pass, p.phase),
            p.t_s,
            p.elevation_deg,
            p.range_rate_mps,
            p.span_ms,
            format!("{}/{}", p.z.n, p.trials),
            p.z.mean,
            p.z.rms,
            (p.z.beyond_3 * p.z.n as f64).round(),
            p.z_ab.mean,
            p.z_ba.mean,
            p.mean_sigma_ps
        );
    }
    let o = &j.overall;
    println!(
        "overall: {} estimates, mean z {:.3}, rms z {:.3}, {:.2} % beyond 3 sigma (Gaussian \
         {:.2} %), max |z| {:.1}; worst |mean z| of a point {:.2}",
        o.n,
        o.mean,
        o.rms,
        100.0 * o.beyond_3,
        100.0 * GAUSS_BEYOND_3,
        o.max_abs,
        j.worst_abs_mean_z
    );
    println!("wrote {}", dir.display());
}

/// Pixel size of the figure.
const SIZE: (u32, u32) = (1500, 700);

/// Two panels: per point, mean z (with its standard error) and RMS z against the goals; and
/// the histogram of every z against the unit normal.
fn write_png(r: &CalibrationReport, path: &Path) -> Result<()> {
    ensure_fonts()?;
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(950);
    let pts: Vec<&PointResult> = r.points.iter().filter(|p| p.z.n > 0).collect();
    let n = pts.len().max(1) as f64;
    let y_hi = pts
        .iter()
        .map(|p| p.z.rms.max(p.z.mean.abs()) + 0.3)
        .fold(1.5f64, f64::max)
        .min(10.0);
    let y_lo = pts
        .iter()
        .map(|p| p.z.mean - 1.0 / (p.z.n as f64).sqrt() - 0.2)
        .fold(-1.0f64, f64::min)
        .max(-10.0);
    let mut chart = ChartBuilder::on(&left)
        .caption(
            "Acquisition z = error / sigma per point (scenario, instant, span)",
            (FONT, 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..n - 0.5, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc("point (see calibration_points.csv, in order)")
        .y_desc("z")
        .label_style((FONT, 14))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.1}"))
        .draw()?;
    let band = |y0: f64, y1: f64, c: RGBColor| {
        Rectangle::new([(-0.5, y0), (n - 0.5, y1)], c.mix(0.15).filled())
    };
    chart.draw_series([
        band(-0.2, 0.2, RGBColor(44, 160, 44)),
        band(0.9, 1.15, RGBColor(31, 119, 180)),
    ])?;
    let blue = RGBColor(31, 119, 180);
    let red = RGBColor(214, 39, 40);
    chart
        .draw_series(pts.iter().enumerate().map(|(i, p)| {
            let e = 1.0 / (p.z.n as f64).sqrt();
            PathElement::new(
                vec![(i as f64, p.z.mean - e), (i as f64, p.z.mean + e)],
                red.stroke_width(2),
            )
        }))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(
            pts.iter()
                .enumerate()
                .map(|(i, p)| Circle::new((i as f64, p.z.mean), 5, red.filled())),
        )
        .map_err(|e| anyhow!("{e}"))?
        .label("mean z +- 1/sqrt(n) (goal |mean| < 0.2, green)")
        .legend(move |(x, y)| Circle::new((x + 10, y), 5, red.filled()));
    chart
        .draw_series(
            pts.iter()
                .enumerate()
                .map(|(i, p)| TriangleMarker::new((i as f64, p.z.rms), 7, blue.filled())),
        )
        .map_err(|e| anyhow!("{e}"))?
        .label("rms z (goal 0.9 to 1.15, blue)")
        .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 7, blue.filled()));
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    // The histogram of all z, bins of 0.25 over +-6 (beyond: the edge bins).
    let zs: Vec<f64> = r
        .points
        .iter()
        .flat_map(|p| p.trials.iter().filter_map(|t| t.outcome.ok()))
        .map(|l| l.z().clamp(-5.99, 5.99))
        .collect();
    let w = 0.25;
    let nb = (12.0 / w) as usize;
    let mut hist = vec![0usize; nb];
    for z in &zs {
        hist[(((z + 6.0) / w) as usize).min(nb - 1)] += 1;
    }
    let total = zs.len().max(1) as f64;
    let dens: Vec<f64> = hist.iter().map(|&h| h as f64 / (total * w)).collect();
    let top = dens.iter().copied().fold(0.45f64, f64::max) * 1.1;
    let o = r.overall;
    let mut chart = ChartBuilder::on(&right)
        .caption(
            format!(
                "All {}: mean {:.2}, rms {:.2}, {:.1} % beyond 3",
                o.n,
                o.mean,
                o.rms,
                100.0 * o.beyond_3
            ),
            (FONT, 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(-6.0..6.0, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("z")
        .y_desc("density")
        .label_style((FONT, 14))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.2}"))
        .draw()?;
    chart.draw_series(dens.iter().enumerate().map(|(i, &d)| {
        let x0 = -6.0 + i as f64 * w;
        Rectangle::new([(x0, 0.0), (x0 + w, d)], blue.mix(0.6).filled())
    }))?;
    chart
        .draw_series(LineSeries::new(
            (0..=240).map(|k| {
                let x = -6.0 + k as f64 * 0.05;
                (
                    x,
                    (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt(),
                )
            }),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| anyhow!("{e}"))?
        .label("unit normal")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The series legend of a panel.
fn legend<'a, DB>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    at: SeriesLabelPosition,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .position(at)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
