//! What the subcommands share: scenarios, stations, holdover flags, progress bars, output paths.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressStyle};
use skyclock_sky::scenario::BUILTIN_SCENARIOS;
use skyclock_sky::{Holdover, Mode, Progress, Scenario, Station, WindowKind};

/// Loads a built-in scenario by name, or a TOML scenario file by path.
pub fn load_scenario(name_or_path: &str) -> Result<Scenario> {
    if let Some(s) = Scenario::builtin(name_or_path) {
        return Ok(s);
    }
    let path = Path::new(name_or_path);
    if !path.exists() {
        bail!(
            "no built-in scenario or file named {name_or_path:?} (built-ins: {})",
            BUILTIN_SCENARIOS.join(", ")
        );
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    Scenario::from_toml_str(&text).with_context(|| format!("in scenario file {}", path.display()))
}

/// Parses the two `--pair` stations (catalogue names or `LAT,LON`), refusing anything but two
/// different places. `alternative` ends the count error (e.g. ", or use --all-pairs").
pub fn parse_pair(texts: &[String], s: &Scenario, alternative: &str) -> Result<Vec<Station>> {
    if texts.len() != 2 {
        bail!(
            "give exactly two stations with --pair A --pair B (got {}){alternative}",
            texts.len()
        );
    }
    let stations = texts
        .iter()
        .map(|t| Station::parse(t, s).map_err(anyhow::Error::from))
        .collect::<Result<Vec<Station>>>()?;
    let (a, b) = (&stations[0], &stations[1]);
    if same_place(a, b) {
        bail!(
            "--pair {:?} and --pair {:?} are one station ({} at {:.4}, {:.4} deg): a pair needs \
             two different stations",
            texts[0],
            texts[1],
            a.name,
            a.lat_rad.to_degrees(),
            a.lon_rad.to_degrees()
        );
    }
    Ok(stations)
}

/// Whether two stations stand at one place: their unit position vectors (model.md section 2)
/// agree to 1e-9 (6 mm on Earth), so that longitude 0 and 360, or any longitude at a pole, are
/// one place.
fn same_place(a: &Station, b: &Station) -> bool {
    let unit = |s: &Station| {
        let (sl, cl) = s.lat_rad.sin_cos();
        let (so, co) = s.lon_rad.sin_cos();
        [cl * co, cl * so, sl]
    };
    let (u, v) = (unit(a), unit(b));
    u.iter()
        .zip(&v)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
        < 1e-9
}

/// Flags `skyclock scenario` takes.
#[derive(Debug, clap::Args)]
pub struct ScenarioArgs {
    /// Built-in scenario name (single-orbit, master-clock, realistic) or TOML file.
    #[arg(long, default_value = "single-orbit")]
    pub scenario: String,
}

/// Prints a scenario as TOML.
pub fn print_scenario(a: ScenarioArgs) -> Result<()> {
    let s = load_scenario(&a.scenario)?;
    print!("{}", s.to_toml_string());
    Ok(())
}

/// Holdover window on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WindowArg {
    /// `{t - h, ..., t + h - 1}`, h = floor(tau / 2): the paper's, looks into the future.
    Centered,
    /// `{t - tau + 1, ..., t}`: what a live system can use.
    Causal,
}

impl WindowArg {
    /// The library's window kind.
    pub fn kind(self) -> WindowKind {
        match self {
            WindowArg::Centered => WindowKind::Centered,
            WindowArg::Causal => WindowKind::Causal,
        }
    }
}

/// A mode on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// Satellites do not sync with each other: both stations use one satellite.
    Disconnected,
    /// The satellites of one orbit share a clock.
    IntraOrbit,
    /// All orbits share one clock (assumed).
    MasterClock,
    /// The master clock through computed inter-orbit links with holdover.
    Computed,
}

impl ModeArg {
    /// The library's mode.
    pub fn mode(self) -> Mode {
        match self {
            ModeArg::Disconnected => Mode::Disconnected,
            ModeArg::IntraOrbit => Mode::IntraOrbit,
            ModeArg::MasterClock => Mode::MasterClock,
            ModeArg::Computed => Mode::Computed,
        }
    }
}

/// Builds a holdover from minutes.
pub fn holdover(minutes: f64, window: WindowArg) -> Result<Holdover> {
    Ok(Holdover::new(minutes * 60.0, window.kind())?)
}

/// What an emulated link injects on B's clock, and how the acquisition searches: the flags
/// that `skyclock link` and `skyclock calibrate` share.
#[derive(Debug, clap::Args)]
pub struct Injection {
    /// Injected clock offset of B against A (delta), ps.
    #[arg(long, default_value_t = 12_345_678.9, value_name = "PS")]
    pub delta_ps: f64,
    /// Injected fractional frequency offset of B's clock (dimensionless).
    #[arg(long, default_value_t = 0.0)]
    pub freq_offset: f64,
    /// Offset search range, +- ms.
    #[arg(long, default_value_t = 100.0, value_name = "MS")]
    pub offset_range_ms: f64,
    /// Do not give the correlator the predicted range rate (search the drift blind).
    #[arg(long)]
    pub no_prior: bool,
}

impl Injection {
    /// The offset search range, ps, checked to be in (0, 1000] ms.
    pub fn offset_range_ps(&self) -> Result<f64> {
        let ms = self.offset_range_ms;
        if !(ms.is_finite() && ms > 0.0 && ms <= 1000.0) {
            bail!("--offset-range-ms {ms} must be in (0, 1000]");
        }
        Ok(ms * 1e9)
    }
}

/// Output format of figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Aligned, human-readable columns.
    Table,
    /// One JSON object (or an array for several).
    Json,
}

/// Progress on stderr: an indicatif bar when stderr is a terminal, else plain lines
/// (`MESSAGE: DONE/LEN (PCT %), SECS s`), one at each tenth of the work done, so that a long
/// command run from a script or CI still says how far it has got.
pub struct Bar(Shown);

enum Shown {
    Terminal(ProgressBar),
    Plain {
        message: String,
        len: u64,
        done: AtomicU64,
        start: Instant,
    },
}

impl Bar {
    /// A bar of `len` units with a message.
    pub fn new(len: u64, message: &str) -> Bar {
        if !std::io::stderr().is_terminal() {
            return Bar(Shown::Plain {
                message: message.to_string(),
                len,
                done: AtomicU64::new(0),
                start: Instant::now(),
            });
        }
        let pb = ProgressBar::new(len);
        if let Ok(style) = ProgressStyle::with_template(
            "{msg:>24} [{bar:40}] {percent:>3}% {elapsed_precise} eta {eta}",
        ) {
            pb.set_style(style.progress_chars("=> "));
        }
        pb.set_message(message.to_string());
        Bar(Shown::Terminal(pb))
    }
}

/// Whether going from `before` to `after` done units of `len` crosses a tenth of the work (the
/// last unit always does): the plain lines' schedule, at most 10 lines a bar.
pub fn crosses_tenth(before: u64, after: u64, len: u64) -> bool {
    if len == 0 || after <= before {
        return false;
    }
    let tenth = |n: u64| (n.min(len) as u128 * 10 / len as u128) as u64;
    tenth(after) > tenth(before) || (after >= len && before < len)
}

impl Progress for Bar {
    fn add(&self, units: u64) {
        match &self.0 {
            Shown::Terminal(pb) => pb.inc(units),
            Shown::Plain {
                message,
                len,
                done,
                start,
            } => {
                let before = done.fetch_add(units, Ordering::Relaxed);
                let after = before + units;
                if crosses_tenth(before, after, *len) {
                    let shown = after.min(*len);
                    eprintln!(
                        "{message}: {shown}/{len} ({:.0} %), {:.1} s",
                        100.0 * shown as f64 / *len as f64,
                        start.elapsed().as_secs_f64()
                    );
                }
            }
        }
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        if let Shown::Terminal(pb) = &self.0 {
            pb.finish_and_clear();
        }
    }
}

/// A spinner on stderr for work of unknown length: on a terminal it spins, elsewhere it prints
/// one line when the work starts and one when [`Spinner::finish`] says it is done.
pub struct Spinner {
    bar: Option<ProgressBar>,
    message: String,
    start: Instant,
}

impl Spinner {
    /// Starts a spinner with a message.
    pub fn new(message: &str) -> Spinner {
        let bar = if std::io::stderr().is_terminal() {
            let pb = ProgressBar::new_spinner();
            pb.set_message(message.to_string());
            pb.enable_steady_tick(std::time::Duration::from_millis(200));
            Some(pb)
        } else {
            eprintln!("{message} ...");
            None
        };
        Spinner {
            bar,
            message: message.to_string(),
            start: Instant::now(),
        }
    }

    /// The work is done.
    pub fn finish(self) {
        if self.bar.is_none() {
            eprintln!(
                "{}: done, {:.1} s",
                self.message,
                self.start.elapsed().as_secs_f64()
            );
        }
    }
}

impl Drop for Spinner {
    fn drop(&mut self) {
        if let Some(pb) = &self.bar {
            pb.finish_and_clear();
        }
    }
}

/// A file-name-safe form of a name: `New York` -> `new-york`.
pub fn slug(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') {
            out.push('-');
        }
    }
    out.trim_matches('-').to_string()
}

/// Creates the output directory and returns a path inside it.
pub fn out_path(dir: &Path, name: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    Ok(dir.join(name))
}

/// Formats an optional number with `digits` decimals, or a placeholder.
pub fn opt(v: Option<f64>, digits: usize, none: &str) -> String {
    v.map_or_else(|| none.to_string(), |x| format!("{x:.digits$}"))
}

#[cfg(test)]
mod tests {
    use super::crosses_tenth;

    /// The plain progress lines of a bar of `len` units done one at a time.
    fn lines(len: u64) -> Vec<u64> {
        (1..=len)
            .filter(|&n| crosses_tenth(n - 1, n, len))
            .collect()
    }

    #[test]
    fn plain_progress_prints_each_tenth_once_and_always_the_end() {
        assert_eq!(lines(100), (1..=10).map(|k| 10 * k).collect::<Vec<_>>());
        assert_eq!(lines(3), vec![1, 2, 3]);
        assert_eq!(lines(1), vec![1]);
        assert_eq!(lines(25), vec![3, 5, 8, 10, 13, 15, 18, 20, 23, 25]);
        // Several units at once print one line; nothing is printed past the end or for no work.
        assert!(crosses_tenth(0, 100, 100));
        assert!(!crosses_tenth(100, 101, 100));
        assert!(!crosses_tenth(0, 0, 0));
        assert!(!crosses_tenth(4, 4, 10));
    }
}
