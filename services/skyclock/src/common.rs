//! What the subcommands share: scenarios, stations, holdover flags, progress bars, output paths.

use std::path::{Path, PathBuf};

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

/// Parses station arguments (catalogue names or `LAT,LON`).
pub fn parse_stations(texts: &[String], s: &Scenario) -> Result<Vec<Station>> {
    texts
        .iter()
        .map(|t| Station::parse(t, s).map_err(anyhow::Error::from))
        .collect()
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

/// A progress bar on stderr; indicatif hides it when stderr is not a terminal.
pub struct Bar(pub ProgressBar);

impl Bar {
    /// A bar of `len` units with a message.
    pub fn new(len: u64, message: &str) -> Bar {
        let pb = ProgressBar::new(len);
        if let Ok(style) = ProgressStyle::with_template(
            "{msg:>24} [{bar:40}] {percent:>3}% {elapsed_precise} eta {eta}",
        ) {
            pb.set_style(style.progress_chars("=> "));
        }
        pb.set_message(message.to_string());
        Bar(pb)
    }
}

impl Progress for Bar {
    fn add(&self, units: u64) {
        self.0.inc(units);
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.0.finish_and_clear();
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
