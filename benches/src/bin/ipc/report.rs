//! The outputs: JSON report, HdrHistogram percentile-distribution (.hgrm) files, a PNG of the
//! distributions, and the ratios against the goals.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Context, Result};
use hdrhistogram::Histogram;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use serde_json::{json, Map, Value};

use crate::common::Measured;
use crate::Transport;

/// The percentiles of one transport and size.
pub struct Cell {
    /// Median, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
}

impl Cell {
    fn of(h: &Histogram<u64>) -> Cell {
        Cell {
            p50_ns: h.value_at_quantile(0.5),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
        }
    }

    fn json(&self) -> Value {
        json!({"p50_ns": self.p50_ns, "p99_ns": self.p99_ns, "p999_ns": self.p999_ns})
    }
}

impl From<&Measured> for Cell {
    fn from(m: &Measured) -> Cell {
        Cell::of(&m.latency)
    }
}

/// Goal of the issue: iceoryx2 busy-poll p50 at most this, ns.
const GOAL_BUSY_P50_NS: u64 = 1_000;
/// Goal of the issue: iceoryx2 busy-poll p99 at most this, ns.
const GOAL_BUSY_P99_NS: u64 = 10_000;
/// Goal of the issue: busy-poll p50 at least this many times lower than the busy-polling
/// socket's, at [`GOAL_RATIO_SIZE`].
const GOAL_RATIO: f64 = 10.0;
/// The batch size at which the ratio goal applies.
const GOAL_RATIO_SIZE: usize = 65_536;

/// Quantile ticks per half-distance of the .hgrm output (HdrHistogram's default is 5).
const HGRM_TICKS_PER_HALF_DISTANCE: u32 = 5;
/// .hgrm values are in microseconds: ns divided by this.
const HGRM_UNIT_NS: f64 = 1_000.0;

/// Every measurement of one bench run.
pub struct Report {
    command: String,
    sizes: Vec<usize>,
    transports: Vec<Transport>,
    results: BTreeMap<(usize, usize), Measured>,
    load_start: String,
}

fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_owned())
        .unwrap_or_else(|_| "unknown".into())
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn git(args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

/// The commit, with `+dirty` when tracked files differ from it (read-only git queries).
fn commit() -> String {
    match git(&["rev-parse", "--short", "HEAD"]) {
        Some(c) => match git(&["status", "--porcelain", "--untracked-files=no"]) {
            Some(s) if !s.is_empty() => format!("{c}+dirty"),
            _ => c,
        },
        None => "unknown".into(),
    }
}

/// The (percentile, value in us, total count) points of a .hgrm file.
fn distribution(h: &Histogram<u64>) -> Vec<(f64, f64, u64)> {
    let mut total = 0;
    h.iter_quantiles(HGRM_TICKS_PER_HALF_DISTANCE)
        .map(|v| {
            total += v.count_since_last_iteration();
            (
                v.quantile_iterated_to(),
                v.value_iterated_to() as f64 / HGRM_UNIT_NS,
                total,
            )
        })
        .collect()
}

/// HdrHistogram's percentile-distribution text, values in microseconds.
fn hgrm(h: &Histogram<u64>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    for (q, v, total) in distribution(h) {
        if q < 1.0 {
            let _ = writeln!(s, "{v:12.3} {q:2.12} {total:10} {:14.2}", 1.0 / (1.0 - q));
        } else {
            let _ = writeln!(s, "{v:12.3} {q:2.12} {total:10}");
        }
    }
    // Sub-buckets per bucket: the power of two above 2 x 10^sigfig (HdrHistogram's layout).
    let sub_buckets = (2 * 10u64.pow(u32::from(h.sigfig()))).next_power_of_two();
    let _ = writeln!(
        s,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]",
        h.mean() / HGRM_UNIT_NS,
        h.stdev() / HGRM_UNIT_NS
    );
    let _ = writeln!(
        s,
        "#[Max     = {:12.3}, Total count    = {:12}]",
        h.max() as f64 / HGRM_UNIT_NS,
        h.len()
    );
    let _ = writeln!(
        s,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        sub_buckets
    );
    s
}

impl Report {
    /// An empty report for `sizes` x `transports`.
    pub fn new(command: String, sizes: &[usize], transports: &[Transport]) -> Report {
        Report {
            command,
            sizes: sizes.to_vec(),
            transports: transports.to_vec(),
            results: BTreeMap::new(),
            load_start: read_trimmed("/proc/loadavg"),
        }
    }

    /// Adds the measurement of `t` at `size`.
    pub fn add(&mut self, size: usize, t: Transport, m: Measured) {
        self.results.insert((size, t as usize), m);
    }

    fn get(&self, size: usize, t: Transport) -> Option<&Measured> {
        self.results.get(&(size, t as usize))
    }

    fn ratio(&self, size: usize, slow: Transport, fast: Transport) -> Option<f64> {
        let s = self.get(size, slow)?.latency.value_at_quantile(0.5) as f64;
        let f = self.get(size, fast)?.latency.value_at_quantile(0.5) as f64;
        Some(s / f)
    }

    fn ratios(&self, size: usize) -> (Option<f64>, Option<f64>) {
        (
            self.ratio(size, Transport::Uds, Transport::Iceoryx2Waitset),
            self.ratio(size, Transport::UdsBusyPoll, Transport::Iceoryx2BusyPoll),
        )
    }

    /// Writes the JSON report to `json`, one .hgrm file per transport and size to `out_dir`
    /// (`latency-<size>-<transport>.hgrm`), and with `plot` the PNG `ipc-latency.png` there.
    pub fn write(&self, json: &Path, out_dir: &Path, plot: bool) -> Result<()> {
        std::fs::create_dir_all(out_dir)
            .with_context(|| format!("creating {}", out_dir.display()))?;
        if let Some(dir) = json.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let mut doc = Map::new();
        let mut ratios = Map::new();
        let mut checksums = Map::new();
        for &size in &self.sizes {
            let mut row = Map::new();
            let mut crow = Map::new();
            for &t in &self.transports {
                if let Some(m) = self.get(size, t) {
                    row.insert(t.key().into(), Cell::of(&m.latency).json());
                    crow.insert(t.key().into(), Cell::of(&m.checksum).json());
                    let path = out_dir.join(format!("latency-{size}-{}.hgrm", t.key()));
                    std::fs::write(&path, hgrm(&m.latency))
                        .with_context(|| format!("writing {}", path.display()))?;
                }
            }
            doc.insert(size.to_string(), Value::Object(row));
            checksums.insert(size.to_string(), Value::Object(crow));
            let (ws, busy) = self.ratios(size);
            ratios.insert(
                size.to_string(),
                json!({
                    "uds_p50_over_iceoryx2_waitset_p50": ws,
                    "uds_busy_poll_p50_over_iceoryx2_busy_poll_p50": busy,
                }),
            );
        }
        doc.insert(
            "machine".into(),
            json!({
                "cpu": cpu_model(),
                "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
                "kernel": read_trimmed("/proc/sys/kernel/osrelease"),
                "loadavg_start": self.load_start,
                "loadavg_end": read_trimmed("/proc/loadavg"),
            }),
        );
        doc.insert("commit".into(), Value::String(commit()));
        doc.insert("command".into(), Value::String(self.command.clone()));
        doc.insert("ratios".into(), Value::Object(ratios));
        doc.insert("checksum_ns".into(), Value::Object(checksums));
        doc.insert(
            "samples".into(),
            json!(self
                .results
                .iter()
                .map(|(&(size, t), m)| (
                    format!("{size}/{}", Transport::ALL[t].key()),
                    m.latency.len()
                ))
                .collect::<BTreeMap<_, _>>()),
        );
        let text = serde_json::to_string_pretty(&Value::Object(doc))?;
        std::fs::write(json, text + "\n").with_context(|| format!("writing {}", json.display()))?;
        eprintln!(
            "==> wrote {} and the .hgrm files in {}",
            json.display(),
            out_dir.display()
        );
        if plot {
            let png = out_dir.join("ipc-latency.png");
            self.plot(&png)?;
            eprintln!("==> wrote {}", png.display());
        }
        Ok(())
    }

    /// Prints the ratios and whether the goals are met.
    pub fn print_ratios(&self) {
        println!("ratios of p50 (how many times lower iceoryx2 is):");
        for &size in &self.sizes {
            let (ws, busy) = self.ratios(size);
            let f = |r: Option<f64>| r.map_or("n/a".into(), |r| format!("{r:.1}x"));
            println!(
                "  {size:>8}: WaitSet vs blocking socket {:>8}   busy-poll vs busy-polling socket {:>8}",
                f(ws),
                f(busy)
            );
        }
        println!("goals:");
        for &size in &self.sizes {
            if let Some(m) = self.get(size, Transport::Iceoryx2BusyPoll) {
                let c = Cell::of(&m.latency);
                println!(
                    "  {size:>8}: busy-poll p50 {:.2} us (<= 1 us: {}), p99 {:.2} us (<= 10 us: {})",
                    c.p50_ns as f64 / 1e3,
                    c.p50_ns <= GOAL_BUSY_P50_NS,
                    c.p99_ns as f64 / 1e3,
                    c.p99_ns <= GOAL_BUSY_P99_NS
                );
            }
        }
        if let (_, Some(r)) = self.ratios(GOAL_RATIO_SIZE) {
            println!(
                "  {GOAL_RATIO_SIZE:>8}: busy-poll {r:.1}x lower p50 than the busy-polling socket (>= {GOAL_RATIO}x: {})",
                r >= GOAL_RATIO
            );
        }
    }

    /// Latency by percentile, one panel per batch size, one line per transport (log-log).
    fn plot(&self, path: &Path) -> Result<()> {
        register_dejavu()?;
        let panels = self.sizes.len().max(1);
        let root = BitMapBackend::new(path, (560 * panels as u32, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((1, panels));
        let palette = [
            RGBColor(31, 119, 180),
            RGBColor(255, 127, 14),
            RGBColor(44, 160, 44),
            RGBColor(214, 39, 40),
            RGBColor(148, 103, 189),
        ];
        // x: log10(1 / (1 - percentile)), so 0 is p0, 1 is p90, 2 is p99, 3 is p99.9.
        let x_max = 4.0;
        for (area, &size) in areas.iter().zip(&self.sizes) {
            let series: Vec<(Transport, Vec<(f64, f64)>)> = self
                .transports
                .iter()
                .filter_map(|&t| {
                    let m = self.get(size, t)?;
                    let pts = distribution(&m.latency)
                        .into_iter()
                        .filter(|&(q, _, _)| q < 1.0)
                        .map(|(q, v, _)| ((1.0 / (1.0 - q)).log10().min(x_max), v.max(1e-3)))
                        .collect();
                    Some((t, pts))
                })
                .collect();
            let (lo, hi) = series
                .iter()
                .flat_map(|(_, p)| p.iter().map(|&(_, v)| v))
                .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
            if lo > hi {
                continue;
            }
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{size} timestamps per batch"), (FONT, 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                // Headroom above the data (a factor of Y_HEADROOM, log scale) for the legend.
                .build_cartesian_2d(0f64..x_max, (lo * 0.8..hi * Y_HEADROOM).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("percentile")
                .y_desc("one-way latency, us")
                .x_labels(x_max as usize + 1)
                .x_label_formatter(&|x| {
                    let p = 100.0 * (1.0 - 10f64.powf(-x));
                    format!("{p:.*}%", (x.round() as usize).saturating_sub(2))
                })
                .label_style((FONT, 13))
                .draw()?;
            for (t, pts) in series {
                let color = palette[t as usize % palette.len()];
                chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(2)))?
                    .label(t.key())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font((FONT, 13))
                .draw()?;
        }
        root.present()
            .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
        Ok(())
    }
}

/// How far above the highest latency a panel's y axis reaches (a factor), leaving room for
/// the legend.
const Y_HEADROOM: f64 = 20.0;

/// The font family the plot registers.
const FONT: &str = "sans-serif";

/// Registers DejaVu Sans (bundled by the `dejavu` crate) with plotters, since CI machines
/// have no system fonts.
fn register_dejavu() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok());
    ok.then_some(())
        .ok_or_else(|| anyhow!("the bundled DejaVu Sans font could not be parsed"))
}
