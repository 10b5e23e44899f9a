//! `skyclock nmin`: the paper's N_min, measured on emulated photons (issue 3). The experiment
//! lives in `skyclock_experiments::nmin`; this command parses the sweep, shows progress and
//! writes the tables and figures.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use skyclock_experiments::nmin::{
    run_nmin, Compensation, NminParams, NminReport, PointResult, PAPER_N_MIN,
};

use crate::common::{self, Bar, Format};
use crate::plot::{ensure_fonts, TickFormat, AXIS_LABELS, FONT};

/// Flags of `skyclock nmin`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  skyclock nmin --eta 3e-3,1e-2,3e-2,1e-1 \
    --v-mps 0,500,1000,2000,4000,7000 --seeds 20 --out-dir out/nmin\n\n\
    The link: A fixed, B receding along the line of sight at v_rad; eta = kappa T kappa with \
    kappa = 0.5; R = 1e7 pairs/s; background 1e5/s on remote detectors, 500 dark counts/s, \
    50 ns dead time, 1 ps tags (the default link workload) and --jitter-ps. The correlator \
    searches a fixed offset range on a fixed coarse bin, once with motion compensation off \
    (no drift search, no range-rate prior) and once with the true range rate as prior.")]
pub struct Args {
    /// Link efficiencies eta to sweep (comma-separated), each in (0, 0.25].
    #[arg(long, value_delimiter = ',', default_values_t = [3e-3, 1e-2, 3e-2])]
    pub eta: Vec<f64>,
    /// Radial velocities to sweep, m/s (comma-separated), each in [0, 20000].
    #[arg(long = "v-mps", value_delimiter = ',', default_values_t = [0.0, 1000.0, 3000.0])]
    pub v_mps: Vec<f64>,
    /// Seeds per acquisition time; a time detects when >= --probability of them lock on the
    /// right peak.
    #[arg(long, default_value_t = 10)]
    pub seeds: u32,
    /// Required detection probability.
    #[arg(long, default_value_t = 0.9)]
    pub probability: f64,
    /// Detector jitter, ps, on every detector. Small by default (SNSPD-like) so that the smear,
    /// not the jitter, is the peak's resolution; 350 is the default link workload's SPAD.
    #[arg(long, default_value_t = 20.0, value_name = "PS")]
    pub jitter_ps: f64,
    /// Offset search range, +- ns. With --fft-log2 it fixes the coarse bin (the smallest power
    /// of two ps with 2^fft_log2 bins covering twice the range) and the longest span on it.
    #[arg(long, default_value_t = 300_000.0, value_name = "NS")]
    pub offset_range_ns: f64,
    /// log2 of the coarse FFT length (fixed: no growth, no window doublings).
    #[arg(long, default_value_t = 20)]
    pub fft_log2: u32,
    /// Significance a coarse peak must reach, sigma.
    #[arg(long, default_value_t = 5.0)]
    pub min_significance: f64,
    /// Fewest coincidences the refined peak must have (the correlator's default is 10).
    #[arg(long, default_value_t = 10)]
    pub min_coincidences: u64,
    /// Seed from which every trial's seed derives.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Directory for the CSV tables and PNG figures.
    #[arg(long, default_value = "out/nmin", value_name = "DIR")]
    pub out_dir: PathBuf,
    /// Output on stdout: a readable table, or one JSON object.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// One row of `nmin_points.csv` and of the JSON `points`.
#[derive(Debug, Serialize)]
struct Row {
    eta: f64,
    v_rad_mps: f64,
    compensation: &'static str,
    t_acq_s: Option<f64>,
    n_expected: Option<f64>,
    n_measured: Option<f64>,
    detect_fraction: Option<f64>,
    smear_ps: Option<f64>,
    rms_error_ps: Option<f64>,
    rms_centroid_error_ps: Option<f64>,
    precision_ps: Option<f64>,
    tbin_per_n_ps: f64,
}

impl Row {
    fn of(p: &PointResult) -> Row {
        Row {
            eta: p.eta,
            v_rad_mps: p.v_rad_mps,
            compensation: p.compensation.code(),
            t_acq_s: p.t_acq_s,
            n_expected: p.n_expected,
            n_measured: p.n_measured,
            detect_fraction: p.detect_fraction,
            smear_ps: p.smear_ps,
            rms_error_ps: p.rms_error_ps,
            rms_centroid_error_ps: p.rms_centroid_error_ps,
            precision_ps: p.precision_ps(),
            tbin_per_n_ps: p.tbin_per_n_ps,
        }
    }
}

/// A fitted value with its uncertainty, for JSON.
#[derive(Debug, Serialize)]
struct Fit {
    value: f64,
    sigma: f64,
    points: usize,
}

#[derive(Debug, Serialize)]
struct Ratio {
    eta: f64,
    v_rad_mps: f64,
    error_ps: f64,
    uncompensated_error_ps: Option<f64>,
    tbin_measured_ps: f64,
    tbin_paper_ps: f64,
    ratio_measured: f64,
    ratio_paper: f64,
}

#[derive(Debug, Serialize)]
struct Json {
    coarse_bin_ps: f64,
    max_span_s: f64,
    seeds: u32,
    probability: f64,
    jitter_ps: f64,
    offset_range_ns: f64,
    paper_n_min: f64,
    n_min_count: Option<Fit>,
    n_min_smear_fit: Option<Fit>,
    n_min_precision_fit: Option<Fit>,
    n_min_count_compensated: Option<Fit>,
    points: Vec<Row>,
    compensation: Vec<Ratio>,
}

/// Runs `skyclock nmin`.
pub fn run(a: Args) -> Result<()> {
    if !(a.offset_range_ns.is_finite() && a.offset_range_ns > 0.0) {
        bail!("--offset-range-ns {} must be positive", a.offset_range_ns);
    }
    let p = NminParams {
        etas: a.eta.clone(),
        v_rad_mps: a.v_mps.clone(),
        seeds: a.seeds,
        detect_probability: a.probability,
        jitter_ps: a.jitter_ps,
        offset_range_ps: a.offset_range_ns * 1e3,
        fft_log2: a.fft_log2,
        min_significance: a.min_significance,
        min_coincidences: a.min_coincidences,
        base_seed: a.seed,
        ..NminParams::default()
    };
    p.validate()?;
    let tasks = (p.etas.len() * p.v_rad_mps.len() * 2) as u64;
    let report = {
        let bar = Bar::new(tasks, "nmin sweep");
        run_nmin(&p, &bar)?
    };
    let json = to_json(&report, &a);
    write_csv(&report, &json, &a.out_dir)?;
    write_plots(&report, &a.out_dir)?;
    match a.format {
        Format::Json => println!("{}", serde_json::to_string(&json)?),
        Format::Table => print_table(&report, &json, &a.out_dir),
    }
    Ok(())
}

fn to_json(r: &NminReport, a: &Args) -> Json {
    let s = &r.summary;
    let mean = |m: Option<skyclock_experiments::nmin::MeanFit>| {
        m.map(|m| Fit {
            value: m.mean,
            sigma: m.sigma,
            points: m.points,
        })
    };
    let origin = |f: Option<skyclock_experiments::nmin::OriginFit>| {
        f.map(|f| Fit {
            value: f.slope,
            sigma: f.sigma,
            points: f.points,
        })
    };
    Json {
        coarse_bin_ps: r.coarse_bin_ps,
        max_span_s: r.max_span_s,
        seeds: a.seeds,
        probability: a.probability,
        jitter_ps: a.jitter_ps,
        offset_range_ns: a.offset_range_ns,
        paper_n_min: PAPER_N_MIN,
        n_min_count: mean(s.n_count),
        n_min_smear_fit: origin(s.n_smear_fit),
        n_min_precision_fit: origin(s.n_precision_fit),
        n_min_count_compensated: mean(s.n_count_compensated),
        points: r.points.iter().map(Row::of).collect(),
        compensation: s
            .ratios
            .iter()
            .map(|c| Ratio {
                eta: c.eta,
                v_rad_mps: c.v_rad_mps,
                error_ps: c.error_ps,
                uncompensated_error_ps: c.uncompensated_error_ps,
                tbin_measured_ps: c.tbin_measured_ps,
                tbin_paper_ps: c.tbin_paper_ps,
                ratio_measured: c.error_ps / c.tbin_measured_ps,
                ratio_paper: c.error_ps / c.tbin_paper_ps,
            })
            .collect(),
    }
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| format!("{x:.6e}"))
}

fn write_csv(r: &NminReport, j: &Json, dir: &Path) -> Result<()> {
    let path = common::out_path(dir, "nmin_points.csv")?;
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(
        f,
        "eta,v_rad_mps,compensation,t_acq_s,n_expected,n_measured,detect_fraction,smear_ps,\
         rms_error_ps,rms_centroid_error_ps,precision_ps,tbin_per_n_ps"
    )?;
    for p in &r.points {
        writeln!(
            f,
            "{},{},{},{},{},{},{},{},{},{},{},{:.6e}",
            p.eta,
            p.v_rad_mps,
            p.compensation.code(),
            cell(p.t_acq_s),
            cell(p.n_expected),
            cell(p.n_measured),
            cell(p.detect_fraction),
            cell(p.smear_ps),
            cell(p.rms_error_ps),
            cell(p.rms_centroid_error_ps),
            cell(p.precision_ps()),
            p.tbin_per_n_ps
        )?;
    }
    f.flush()?;
    let path = common::out_path(dir, "nmin_compensation.csv")?;
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(
        f,
        "eta,v_rad_mps,error_ps,uncompensated_error_ps,tbin_measured_ps,tbin_paper_ps,\
         ratio_measured,ratio_paper"
    )?;
    for c in &j.compensation {
        writeln!(
            f,
            "{},{},{:.6e},{},{:.6e},{:.6e},{:.6e},{:.6e}",
            c.eta,
            c.v_rad_mps,
            c.error_ps,
            cell(c.uncompensated_error_ps),
            c.tbin_measured_ps,
            c.tbin_paper_ps,
            c.ratio_measured,
            c.ratio_paper
        )?;
    }
    f.flush()?;
    let path = common::out_path(dir, "nmin_fit.json")?;
    std::fs::write(&path, serde_json::to_string_pretty(j)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn print_table(r: &NminReport, j: &Json, dir: &Path) {
    println!(
        "coarse bin {} ps, longest span {:.3} ms, {} seeds, detection >= {:.0}% at >= {} sigma, \
         jitter {} ps",
        r.coarse_bin_ps,
        r.max_span_s * 1e3,
        j.seeds,
        100.0 * j.probability,
        r.params.min_significance,
        j.jitter_ps
    );
    println!(
        "{:>8} {:>8} {:>6} {:>11} {:>8} {:>8} {:>6} {:>11} {:>11} {:>11}",
        "eta",
        "v m/s",
        "comp",
        "T_acq ms",
        "R eta T",
        "N peak",
        "det",
        "smear ps",
        "err ps",
        "centr ps"
    );
    let o = |v: Option<f64>, d: usize| common::opt(v, d, "-");
    for p in &r.points {
        println!(
            "{:>8.1e} {:>8.0} {:>6} {:>11} {:>8} {:>8} {:>6} {:>11} {:>11} {:>11}",
            p.eta,
            p.v_rad_mps,
            p.compensation.code(),
            o(p.t_acq_s.map(|t| t * 1e3), 4),
            o(p.n_expected, 1),
            o(p.n_measured, 1),
            o(p.detect_fraction, 2),
            o(p.smear_ps, 1),
            o(p.rms_error_ps, 2),
            o(p.rms_centroid_error_ps, 2)
        );
    }
    let show = |name: &str, f: &Option<Fit>| match f {
        Some(f) => println!(
            "{name:<48} {:>9.2} +- {:<7.2} ({} points)",
            f.value, f.sigma, f.points
        ),
        None => println!("{name:<48} {:>9}", "-"),
    };
    show("N_min = R eta T_acq, compensation off", &j.n_min_count);
    show(
        "N_min, fit of smear v T_acq / c = N v/(c R eta)",
        &j.n_min_smear_fit,
    );
    show(
        "N_eff, fit of centroid RMS error = N v/(c R eta)",
        &j.n_min_precision_fit,
    );
    show(
        "N = R eta T_acq, range-rate prior",
        &j.n_min_count_compensated,
    );
    println!("paper's N_min {PAPER_N_MIN}");
    if !j.compensation.is_empty() {
        println!(
            "{:>8} {:>8} {:>11} {:>11} {:>13} {:>13}",
            "eta", "v m/s", "comp err ps", "t_bin ps", "err/t_bin", "err/t_bin(10)"
        );
        for c in &j.compensation {
            println!(
                "{:>8.1e} {:>8.0} {:>11.2} {:>11.1} {:>13.2e} {:>13.2e}",
                c.eta, c.v_rad_mps, c.error_ps, c.tbin_measured_ps, c.ratio_measured, c.ratio_paper
            );
        }
    }
    println!("wrote {}", dir.display());
}

/// Pixel size of every figure.
const SIZE: (u32, u32) = (1100, 750);
/// Colours of successive series (Tableau 10).
const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];
/// Colour of reference lines.
const REF_GREY: RGBColor = RGBColor(90, 90, 90);

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// One series of a log-log figure.
struct Curve {
    label: String,
    colour: RGBColor,
    points: Vec<(f64, f64)>,
    /// Joined by a line (else markers only).
    line: bool,
    /// Filled markers (else hollow).
    filled: bool,
    /// The x values of the series' points that have no value (no lock): drawn as crosses
    /// along the top of the plot, so that they never vanish without a mark.
    no_lock_x: Vec<f64>,
}

/// Width of the legend panel beside each figure's plot, px: the legend never covers a point.
const LEGEND_W: u32 = 330;
/// Side of a "no lock" cross, px.
const CROSS_PX: i32 = 6;

/// The positive extent of some values, widened by a factor 1.5 either side.
fn log_extent(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo.is_finite() && hi > 0.0 {
        (lo / 1.5, hi * 1.5)
    } else {
        (1.0, 10.0)
    }
}

fn loglog_png(
    path: &Path,
    title: &str,
    labels: (&str, &str),
    curves: &[Curve],
    log_x: bool,
) -> Result<()> {
    ensure_fonts()?;
    let root = BitMapBackend::new(path, (SIZE.0 + LEGEND_W, SIZE.1)).into_drawing_area();
    root.fill(&WHITE)?;
    let (root, legend) = root.split_horizontally(SIZE.0);
    draw_legend(&legend, curves)?;
    let xs = log_extent(curves.iter().flat_map(|c| {
        c.points
            .iter()
            .map(|p| p.0)
            .chain(c.no_lock_x.iter().copied())
    }));
    let ys = log_extent(curves.iter().flat_map(|c| c.points.iter().map(|p| p.1)));
    // Room at the top for the no-lock row.
    let ys = (ys.0, ys.1 * 1.6);
    let y_fmt = TickFormat::log(ys.0, ys.1, AXIS_LABELS);
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, (FONT, 24))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(90);
    if log_x {
        let mut chart =
            builder.build_cartesian_2d((xs.0..xs.1).log_scale(), (ys.0..ys.1).log_scale())?;
        let x_fmt = TickFormat::log(xs.0, xs.1, AXIS_LABELS);
        chart
            .configure_mesh()
            .x_desc(labels.0)
            .y_desc(labels.1)
            .label_style((FONT, 16))
            .x_labels(AXIS_LABELS)
            .y_labels(AXIS_LABELS)
            .x_label_formatter(&|v| x_fmt.log_label(*v))
            .y_label_formatter(&|v| y_fmt.log_label(*v))
            .draw()?;
        draw_curves(&mut chart, curves, ys.1 / 1.25)?;
    } else {
        let x_hi = curves
            .iter()
            .flat_map(|c| {
                c.points
                    .iter()
                    .map(|p| p.0)
                    .chain(c.no_lock_x.iter().copied())
            })
            .fold(1.0f64, f64::max);
        let x_range = -0.05 * x_hi..1.05 * x_hi;
        let x_fmt = TickFormat::linear(x_range.start, x_range.end, AXIS_LABELS);
        let mut chart = builder.build_cartesian_2d(x_range, (ys.0..ys.1).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(labels.0)
            .y_desc(labels.1)
            .label_style((FONT, 16))
            .x_labels(AXIS_LABELS)
            .y_labels(AXIS_LABELS)
            .x_label_formatter(&|v| x_fmt.label(*v))
            .y_label_formatter(&|v| y_fmt.log_label(*v))
            .draw()?;
        draw_curves(&mut chart, curves, ys.1 / 1.25)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Draws the curves; each curve's no-lock points as crosses at `no_lock_y`.
fn draw_curves<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    curves: &[Curve],
    no_lock_y: f64,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    for c in curves {
        let colour = c.colour;
        let pts: Vec<(f64, f64)> = c
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite() && *y > 0.0)
            .collect();
        if c.line {
            chart
                .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                .map_err(|e| anyhow!("{e}"))?;
        }
        if !c.line || c.filled {
            let style = if c.filled {
                colour.filled()
            } else {
                colour.stroke_width(2)
            };
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 5, style)))
                .map_err(|e| anyhow!("{e}"))?;
        }
        chart
            .draw_series(
                c.no_lock_x
                    .iter()
                    .map(|&x| Cross::new((x, no_lock_y), CROSS_PX, colour.stroke_width(2))),
            )
            .map_err(|e| anyhow!("{e}"))?;
    }
    Ok(())
}

/// The legend, in its own panel beside the plot: a swatch and the label of each curve, then
/// the meaning of the crosses when a curve has any.
fn draw_legend<DB>(area: &DrawingArea<DB, plotters::coord::Shift>, curves: &[Curve]) -> Result<()>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
{
    let style = TextStyle::from((FONT, 14).into_font()).color(&BLACK);
    let (x0, mut y) = (10i32, 70i32);
    let row = 22i32;
    for c in curves {
        let colour = c.colour;
        if c.line {
            area.draw(&PathElement::new(
                vec![(x0, y), (x0 + 24, y)],
                colour.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?;
        }
        if !c.line || c.filled {
            let s = if c.filled {
                colour.filled()
            } else {
                colour.stroke_width(2)
            };
            area.draw(&Circle::new((x0 + 12, y), 5, s))
                .map_err(|e| anyhow!("{e}"))?;
        }
        area.draw(&Text::new(c.label.clone(), (x0 + 32, y - 8), style.clone()))
            .map_err(|e| anyhow!("{e}"))?;
        y += row;
    }
    if curves.iter().any(|c| !c.no_lock_x.is_empty()) {
        y += row / 2;
        area.draw(&Cross::new((x0 + 12, y), CROSS_PX, BLACK.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?;
        area.draw(&Text::new(
            "no lock at any T_acq tried (drawn at the top)",
            (x0 + 32, y - 8),
            style,
        ))
        .map_err(|e| anyhow!("{e}"))?;
    }
    Ok(())
}

fn write_plots(r: &NminReport, dir: &Path) -> Result<()> {
    let by = |mode: Compensation| {
        r.points
            .iter()
            .filter(move |p| p.compensation == mode)
            .collect::<Vec<_>>()
    };
    let (off, on) = (by(Compensation::Off), by(Compensation::RangeRatePrior));
    // 1. T_acq against eta, per velocity.
    let mut curves = Vec::new();
    for (i, &v) in r.params.v_rad_mps.iter().enumerate() {
        for (mode, set, line) in [("off", &off, true), ("prior", &on, false)] {
            curves.push(Curve {
                label: format!("v = {v:.0} m/s, compensation {mode}"),
                colour: colour(i),
                points: set
                    .iter()
                    .filter(|p| p.v_rad_mps == v)
                    .filter_map(|p| p.t_acq_s.map(|t| (p.eta, t * 1e3)))
                    .collect(),
                line,
                filled: line,
                no_lock_x: set
                    .iter()
                    .filter(|p| p.v_rad_mps == v && p.t_acq_s.is_none())
                    .map(|p| p.eta)
                    .collect(),
            });
        }
    }
    loglog_png(
        &common::out_path(dir, "nmin_tacq.png")?,
        &format!(
            "Acquisition time for a 5-sigma lock in {:.0}% of seeds (coarse bin {} ps)",
            100.0 * r.params.detect_probability,
            r.coarse_bin_ps
        ),
        ("link efficiency eta", "T_acq / ms"),
        &curves,
        true,
    )?;
    // 2. Reached precision against v / (c R eta), with N_min lines.
    let xs = |set: &[&PointResult], f: &dyn Fn(&PointResult) -> Option<f64>| {
        set.iter()
            .filter(|p| p.v_rad_mps > 0.0)
            .filter_map(|p| f(p).map(|y| (p.tbin_per_n_ps, y)))
            .collect::<Vec<_>>()
    };
    let no_lock = |set: &[&PointResult]| -> Vec<f64> {
        set.iter()
            .filter(|p| p.v_rad_mps > 0.0 && p.t_acq_s.is_none())
            .map(|p| p.tbin_per_n_ps)
            .collect()
    };
    let all_x: Vec<f64> = r
        .points
        .iter()
        .filter(|p| p.v_rad_mps > 0.0)
        .map(|p| p.tbin_per_n_ps)
        .collect();
    let (x_lo, x_hi) = log_extent(all_x.into_iter());
    let mut curves = vec![
        Curve {
            label: "smear v T_acq / c, compensation off".into(),
            colour: colour(0),
            points: xs(&off, &|p| p.smear_ps),
            line: false,
            filled: true,
            no_lock_x: no_lock(&off),
        },
        Curve {
            label: "RMS error, uncompensated centroid".into(),
            colour: colour(1),
            points: xs(&off, &|p| p.rms_centroid_error_ps),
            line: false,
            filled: true,
            no_lock_x: Vec::new(),
        },
        Curve {
            label: "RMS error, range-rate prior (fitted)".into(),
            colour: colour(2),
            points: xs(&on, &|p| p.rms_error_ps),
            line: false,
            filled: false,
            no_lock_x: no_lock(&on),
        },
        Curve {
            label: format!("paper: t_bin, N_min = {PAPER_N_MIN}"),
            colour: REF_GREY,
            points: vec![(x_lo, PAPER_N_MIN * x_lo), (x_hi, PAPER_N_MIN * x_hi)],
            line: true,
            filled: false,
            no_lock_x: Vec::new(),
        },
    ];
    curves.push(Curve {
        label: format!("coarse bin ({} ps)", r.coarse_bin_ps),
        colour: BLACK,
        points: vec![(x_lo, r.coarse_bin_ps), (x_hi, r.coarse_bin_ps)],
        line: true,
        filled: false,
        no_lock_x: Vec::new(),
    });
    if let Some(f) = r.summary.n_smear_fit {
        curves.push(Curve {
            label: format!("fit: t_bin, N_min = {:.1} +- {:.1}", f.slope, f.sigma),
            colour: colour(3),
            points: vec![(x_lo, f.slope * x_lo), (x_hi, f.slope * x_hi)],
            line: true,
            filled: false,
            no_lock_x: Vec::new(),
        });
    }
    if let Some(f) = r.summary.n_precision_fit {
        curves.push(Curve {
            label: format!("fit: centroid error = {:.2} v/(c R eta)", f.slope),
            colour: colour(1),
            points: vec![(x_lo, f.slope * x_lo), (x_hi, f.slope * x_hi)],
            line: true,
            filled: false,
            no_lock_x: Vec::new(),
        });
    }
    loglog_png(
        &common::out_path(dir, "nmin_precision.png")?,
        "Reached precision against t_bin per coincidence, v / (c R eta)",
        (
            "t_bin per coincidence, v / (c R eta) / ps",
            "smear, RMS delta error and t_bin / ps",
        ),
        &curves,
        true,
    )?;
    // 3. Compensated against uncompensated error, per eta, against velocity.
    let mut curves = Vec::new();
    for (i, &eta) in r.params.etas.iter().enumerate() {
        let pick = |set: &[&PointResult]| {
            set.iter()
                .filter(|p| p.eta == eta)
                .filter_map(|p| p.precision_ps().map(|e| (p.v_rad_mps, e)))
                .collect::<Vec<_>>()
        };
        let unlocked = |set: &[&PointResult]| {
            set.iter()
                .filter(|p| p.eta == eta && p.precision_ps().is_none())
                .map(|p| p.v_rad_mps)
                .collect::<Vec<_>>()
        };
        curves.push(Curve {
            label: format!("eta = {eta:.0e}, off (centroid)"),
            colour: colour(i),
            points: pick(&off),
            line: true,
            filled: true,
            no_lock_x: unlocked(&off),
        });
        curves.push(Curve {
            label: format!("eta = {eta:.0e}, range-rate prior"),
            colour: colour(i),
            points: pick(&on),
            line: false,
            filled: false,
            no_lock_x: unlocked(&on),
        });
    }
    loglog_png(
        &common::out_path(dir, "nmin_compensation.png")?,
        "RMS delta error at T_acq: compensation off against range-rate prior",
        ("radial velocity / (m/s)", "RMS delta error / ps"),
        &curves,
        false,
    )?;
    Ok(())
}
