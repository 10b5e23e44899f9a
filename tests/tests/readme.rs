//! The README, tested (issue 17): every command example of README.md runs, in the README's
//! order, as a reader would run it from the repository's root, and its output is checked
//! against what the README says of it.
//!
//! How the README is read:
//! - A ```` ```sh ```` block holds commands, one a line (`\` continues a line, `#` starts a
//!   comment). A ```` ```text ```` block shows output: that of the last command of the sh
//!   block just above it. A ```` ```toml ```` block is a scenario file that the README tells the
//!   reader to save. Any other fence fails the test.
//! - Every command must have an entry in [`EXAMPLES`] (its exact text, and its check), and
//!   every entry's command must be in the README, verbatim: a new example without a check, or a
//!   check whose example was edited away, fails the test. So does a text or toml block that no
//!   check reads. No example is substituted: the README's examples are short enough to run as
//!   they stand.
//! - `scripts/test` is the one command that is not run: it runs this test, and would recurse.
//! - `export PATH=...` is what the harness does for every command: it puts the release
//!   binaries (the directory [`bin_dir`] finds, `target/release` by default) first on PATH.
//!
//! Where: a scratch directory stands for the reader's repository root. Files that examples
//! write (`out/...`) land there; `scripts/run` and `scripts/replay` are two-line wrappers that
//! exec the repository's scripts, so they build (a no-op after `scripts/test`'s build) and
//! write their run directories (`out/<run id>/`) where they would for a reader, in the
//! repository's `out/`; the test removes the ones it made once it passes. `out/` exists in the
//! scratch directory from the start, as it does for a reader after the quick start's
//! `scripts/run`.
//!
//! Each command runs under a watchdog in its own process group (SIGTERM, which the scripts
//! trap to stop their processes and clean up, then SIGKILL), and after each run of the
//! pipeline `skyclock-ctl check` confirms that no iceoryx2 service or node of the run is left.
//! The checks are what a reader could check: exact output where it is deterministic (figures
//! of merit, shadows, JSON keys against the README's field lists), and the README's claims
//! where it is not (the live estimates: within 3 sigma of the truth, the truth equal to the
//! README's arithmetic, replays identical to the live run).

use std::cell::Cell;
use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use skyclock_tests::{bin_dir, read_csv, read_json};

const README: &str = include_str!("../../README.md");

/// Speed of light, m/s.
const C_MPS: f64 = 299_792_458.0;

// ---------------------------------------------------------------------------------------------
// Reading the README.

/// A fenced block of the README.
struct Block {
    lang: String,
    text: String,
    /// 1-based line of the opening fence.
    line: usize,
}

fn blocks(readme: &str) -> Vec<Block> {
    let mut out = Vec::new();
    let mut open: Option<Block> = None;
    for (i, line) in readme.lines().enumerate() {
        if let Some(fence) = line.strip_prefix("```") {
            match open.take() {
                None => {
                    open = Some(Block {
                        lang: fence.trim().to_owned(),
                        text: String::new(),
                        line: i + 1,
                    })
                }
                Some(b) => {
                    assert!(
                        fence.trim().is_empty(),
                        "README line {}: a fence opens inside the block of line {}",
                        i + 1,
                        b.line
                    );
                    out.push(b);
                }
            }
        } else if let Some(b) = open.as_mut() {
            b.text.push_str(line);
            b.text.push('\n');
        }
    }
    assert!(open.is_none(), "README: a fenced block is never closed");
    out
}

/// `line` without its shell comment (`#` at the start or after a blank, outside quotes).
fn strip_comment(line: &str) -> &str {
    let (mut single, mut double, mut prev_blank) = (false, false, true);
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && prev_blank => return &line[..i],
            _ => {}
        }
        prev_blank = c.is_whitespace();
    }
    line
}

/// The commands of an sh block: continuation lines joined with one space, comments dropped.
fn commands(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    for line in text.lines() {
        let code = strip_comment(line).trim_end();
        let (code, more) = match code.strip_suffix('\\') {
            Some(c) => (c.trim(), true),
            None => (code.trim(), false),
        };
        if !code.is_empty() {
            if !cur.is_empty() {
                cur.push(' ');
            }
            cur.push_str(code);
        }
        if !more && !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    assert!(cur.is_empty(), "an sh block ends on a continuation: {text}");
    out
}

/// The names in backticks of the README's "JSON fields:" paragraph of the section whose
/// heading starts with `heading`.
fn json_fields(heading: &str) -> BTreeSet<String> {
    let start = README
        .find(&format!("\n{heading}"))
        .unwrap_or_else(|| panic!("README has no section {heading:?}"));
    let section = &README[start + 1..];
    let end = ["\n## ", "\n### "]
        .iter()
        .filter_map(|h| section.find(h))
        .min()
        .unwrap_or(section.len());
    let section = &section[..end];
    let at = section
        .find("JSON fields:")
        .unwrap_or_else(|| panic!("README section {heading:?} has no JSON fields paragraph"));
    let para = &section[at..];
    let para = &para[..para.find("\n\n").unwrap_or(para.len())];
    let mut names = BTreeSet::new();
    let mut rest = para;
    while let Some(a) = rest.find('`') {
        let b = rest[a + 1..].find('`').expect("unbalanced backtick") + a + 1;
        let name = &rest[a + 1..b];
        if !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
            && !name.chars().all(|c| c.is_ascii_digit())
        {
            names.insert(name.to_owned());
        }
        rest = &rest[b + 1..];
    }
    names
}

/// Every key name of `v` (objects at any depth, through arrays), except the all-digit keys of
/// maps by number and what lies inside the keys in `opaque` (maps of free names).
fn json_keys(v: &Value, opaque: &[&str], out: &mut BTreeSet<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                if !k.chars().all(|c| c.is_ascii_digit()) {
                    out.insert(k.clone());
                }
                if !opaque.contains(&k.as_str()) {
                    json_keys(x, opaque, out);
                }
            }
        }
        Value::Array(a) => a.iter().for_each(|x| json_keys(x, opaque, out)),
        _ => {}
    }
}

/// Asserts that the README's field list of `heading` names exactly the keys of `v`;
/// `maybe_absent` are listed names that this output may lack (e.g. gap fields without a gap).
fn assert_fields(heading: &str, v: &Value, opaque: &[&str], maybe_absent: &[&str]) {
    let listed = json_fields(heading);
    let mut got = BTreeSet::new();
    json_keys(v, opaque, &mut got);
    let missing: Vec<&String> = got.difference(&listed).collect();
    let extra: Vec<&String> = listed
        .difference(&got)
        .filter(|n| !maybe_absent.contains(&n.as_str()))
        .collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "README {heading:?}, JSON fields: the output has {missing:?} that the README does not \
         list, and the README lists {extra:?} that the output lacks"
    );
}

// ---------------------------------------------------------------------------------------------
// Running an example.

/// One command that ran.
struct Done {
    cmd: &'static str,
    stdout: String,
    stderr: String,
    /// The text block that shows this command's output, if any.
    sample: Option<String>,
    sample_read: Cell<bool>,
    /// The pipeline run of a `scripts/run` or `scripts/replay` command: its id and directory.
    run: Option<(String, PathBuf)>,
}

impl Done {
    /// The README's sample output of this command.
    fn sample(&self) -> &str {
        self.sample_read.set(true);
        self.sample
            .as_deref()
            .unwrap_or_else(|| panic!("no text block follows `{}`", self.cmd))
    }

    /// Asserts that stdout is the README's sample, line for line (trailing blanks aside).
    fn assert_sample_exact(&self) {
        let want: Vec<&str> = self.sample().lines().map(str::trim_end).collect();
        let got: Vec<&str> = self.stdout.lines().map(str::trim_end).collect();
        assert_eq!(
            got, want,
            "`{}`: the output is not the README's sample",
            self.cmd
        );
    }

    /// The run's directory (`out/<run id>/`).
    fn run_dir(&self) -> &Path {
        &self
            .run
            .as_ref()
            .unwrap_or_else(|| panic!("`{}` started no run", self.cmd))
            .1
    }
}

/// The test's state: where it runs, and what earlier examples left for later checks.
struct Ctx {
    repo: PathBuf,
    bin: PathBuf,
    scratch: PathBuf,
    n: usize,
    /// Run directories made in the repository's `out/`, removed when the test passes.
    run_dirs: Vec<PathBuf>,
    /// The recorded live run's estimates file.
    live_estimates: Option<PathBuf>,
    /// Events per channel of the recording's two files: `[a, b]`, each `[local, remote]`.
    recorded: Option<[[u64; 2]; 2]>,
    /// The first correlate example's peak, ps.
    peak_ps: Option<f64>,
}

impl Ctx {
    fn path(&self, rel: &str) -> PathBuf {
        self.scratch.join(rel)
    }

    /// Runs `cmd` with bash in the scratch directory, under a watchdog of `deadline`.
    fn sh(&mut self, cmd: &str, deadline: Duration) -> (bool, String, String) {
        self.n += 1;
        let logs = self.scratch.join(".logs");
        std::fs::create_dir_all(&logs).unwrap();
        let (o, e) = (
            logs.join(format!("{:02}.out", self.n)),
            logs.join(format!("{:02}.err", self.n)),
        );
        let path = format!(
            "{}:{}",
            self.bin.display(),
            std::env::var("PATH").unwrap_or_default()
        );
        let mut child = Command::new("bash")
            .arg("-c")
            .arg(cmd)
            .current_dir(&self.scratch)
            .env("PATH", path)
            .env("CARGO_TARGET_DIR", self.bin.parent().expect("target dir"))
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&o).unwrap())
            .stderr(std::fs::File::create(&e).unwrap())
            .process_group(0)
            .spawn()
            .unwrap_or_else(|err| panic!("spawn bash for `{cmd}`: {err}"));
        let pgid = child.id() as i32;
        let start = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().expect("wait") {
                break s;
            }
            if start.elapsed() > deadline {
                // SAFETY: killpg(2) on the process group of our own child, not yet reaped.
                unsafe { libc::killpg(pgid, libc::SIGTERM) };
                let grace = Instant::now();
                while child.try_wait().expect("wait").is_none()
                    && grace.elapsed() < Duration::from_secs(15)
                {
                    std::thread::sleep(Duration::from_millis(50));
                }
                // SAFETY: as above; the group's other processes may outlive bash.
                unsafe { libc::killpg(pgid, libc::SIGKILL) };
                let _ = child.wait();
                panic!(
                    "watchdog: `{cmd}` still going after {deadline:?}; killed (logs {} and {})",
                    o.display(),
                    e.display()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let read = |p: &Path| String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned();
        (status.success(), read(&o), read(&e))
    }

    /// Runs a README command that must succeed; finds the pipeline run it started and checks
    /// that the run left nothing in shared memory.
    fn run_example(&mut self, cmd: &'static str, deadline: Duration) -> Done {
        let (ok, stdout, stderr) = self.sh(cmd, deadline);
        assert!(
            ok,
            "`{cmd}` failed\n--- stdout\n{stdout}\n--- stderr\n{stderr}"
        );
        let mut run = None;
        for line in stderr.lines() {
            let rest = line
                .strip_prefix("==> run ")
                .or_else(|| line.strip_prefix("==> replay "));
            if let (Some(rest), Some(at)) = (rest, line.rfind("files in ")) {
                if let Some((id, _)) = rest.split_once(':') {
                    let dir = PathBuf::from(line[at + "files in ".len()..].trim());
                    run = Some((id.to_owned(), dir));
                }
            }
        }
        if let Some((id, dir)) = &run {
            self.run_dirs.push(dir.clone());
            let report = read_json(&dir.join("correlator.json"));
            let links: Vec<&str> = report["links"]
                .as_array()
                .expect("links")
                .iter()
                .map(|l| l["link"].as_str().expect("link id"))
                .collect();
            let out = Command::new(self.bin.join("skyclock-ctl"))
                .args(["check", "--run-id", id, "--links", &links.join(",")])
                .output()
                .expect("run skyclock-ctl check");
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success() && !text.contains("left:"),
                "`{cmd}`: run {id} left iceoryx2 resources behind: {text}"
            );
        } else {
            assert!(
                !cmd.starts_with("scripts/") || cmd == "scripts/run --paper",
                "`{cmd}`: no run id and directory in its log\n{stderr}"
            );
        }
        Done {
            cmd,
            stdout,
            stderr,
            sample: None,
            sample_read: Cell::new(false),
            run,
        }
    }

    /// Runs `skyclock ARGS` (a check's own look, not a README example) and returns stdout.
    fn skyclock(&mut self, args: &str) -> String {
        let (ok, out, err) = self.sh(&format!("skyclock {args}"), Duration::from_secs(120));
        assert!(ok, "skyclock {args} failed: {err}");
        out
    }

    fn skyclock_json(&mut self, args: &str) -> Value {
        let out = self.skyclock(args);
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("skyclock {args}: {e}: {out}"))
    }
}

// ---------------------------------------------------------------------------------------------
// Reading outputs.

/// One link row of the summary that `scripts/run` and `scripts/replay` print.
#[derive(Debug)]
struct Row {
    link: String,
    truth: Option<f64>,
    est: Option<f64>,
    err: Option<f64>,
    sigma: Option<f64>,
    z: Option<f64>,
    status: String,
    batches: u64,
    lost: u64,
}

/// The summary: link rows, latency rows (name, count) and figure lines.
struct Summary {
    header: String,
    rows: Vec<Row>,
    latency_header: String,
    latency: Vec<(String, u64)>,
    figures: Vec<String>,
}

fn num(s: &str) -> Option<f64> {
    s.parse().ok()
}

fn summary(text: &str) -> Summary {
    let mut lines = text.lines();
    let header = lines.next().expect("a summary header").to_owned();
    assert!(header.starts_with("link "), "not a summary: {text}");
    let (mut rows, mut latency, mut figures) = (Vec::new(), Vec::new(), Vec::new());
    let mut latency_header = String::new();
    let mut in_latency = false;
    for line in lines {
        let f: Vec<&str> = line.split_whitespace().collect();
        if line.starts_with("latency (us)") {
            latency_header = line.to_owned();
            in_latency = true;
        } else if line.starts_with("figure: ") {
            figures.push(line.to_owned());
        } else if line.starts_with("note: ") || line.starts_with("report: ") {
        } else if in_latency {
            assert_eq!(f.len(), 7, "a latency row: {line}");
            latency.push((f[0].to_owned(), f[6].parse().expect("count")));
        } else {
            assert_eq!(f.len(), 9, "a link row: {line}");
            rows.push(Row {
                link: f[0].to_owned(),
                truth: num(f[1]),
                est: num(f[2]),
                err: num(f[3]),
                sigma: num(f[4]),
                z: num(f[5]),
                status: f[6].to_owned(),
                batches: f[7].parse().expect("batches"),
                lost: f[8].parse().expect("lost"),
            });
        }
    }
    Summary {
        header,
        rows,
        latency_header,
        latency,
        figures,
    }
}

/// A locked row whose printed numbers agree with each other and whose error is within 3
/// sigma: error = estimate - truth, error/s = error / sigma (to the printed digits).
fn assert_row_within_3_sigma(cmd: &str, r: &Row) {
    assert_eq!(r.status, "locked", "`{cmd}`: {r:?}");
    let (t, e, err, s, z) = (
        r.truth.expect("a truth"),
        r.est.expect("an estimate"),
        r.err.expect("an error"),
        r.sigma.expect("a sigma"),
        r.z.expect("error/s"),
    );
    assert!(
        (e - t - err).abs() <= 0.15,
        "`{cmd}`: error != est - truth: {r:?}"
    );
    let z_tol = 0.006 + 0.05 / s + 0.05 * err.abs() / (s * s);
    assert!((err / s - z).abs() <= z_tol, "`{cmd}`: error/s: {r:?}");
    assert!(z.abs() <= 3.0, "`{cmd}`: error beyond 3 sigma: {r:?}");
}

/// The injected offset and frequency offset from the banner of `scripts/run`, and the banner.
fn banner(stderr: &str) -> (f64, f64, String) {
    let line = stderr
        .lines()
        .find(|l| l.starts_with("==> run "))
        .expect("scripts/run's banner");
    let after = |key: &str| -> String {
        let at = line.find(key).unwrap_or_else(|| panic!("{key} in {line}"));
        line[at + key.len()..]
            .split([' ', ','])
            .next()
            .unwrap()
            .to_owned()
    };
    (
        after(", delta ").parse().expect("delta"),
        after(", y ").parse().expect("y"),
        line.to_owned(),
    )
}

/// The links of a `scripts/run` banner (`links ID=A~B ID=A~B, t = ...`), in order: each spec
/// ends with its satellite `~M:K`, so the words are joined until one holds a `~`.
fn banner_links(line: &str) -> Vec<String> {
    let at = line.find(", links ").expect("links in the banner") + ", links ".len();
    let list = &line[at..at + line[at..].find(", t = ").expect(", t = in the banner")];
    let (mut out, mut cur) = (Vec::new(), String::new());
    for w in list.split(' ') {
        if !cur.is_empty() {
            cur.push(' ');
        }
        cur.push_str(w);
        if w.contains('~') {
            out.push(std::mem::take(&mut cur));
        }
    }
    out
}

/// The two clocks' noise on `link` (`ID=A~B`) of `scenario` (a built-in, or a file in the
/// scratch directory) at true time `t_ps`, ps: `c_B - c_A` without the injected offsets, each
/// node's clock evaluated on its own from the scenario (`realistic`: active masers on the
/// ground, space rubidium in orbit) and the node's seed.
fn clock_noise_ps(ctx: &Ctx, scenario: &str, link: &str, seed: u64, t_ps: f64) -> f64 {
    let scenario = match skyclock_sky::Scenario::builtin(scenario) {
        Some(s) => s,
        None => skyclock_world::load_scenario(&ctx.path(scenario).display().to_string()).unwrap(),
    };
    let spec = skyclock_world::LinkSpec::parse(link, &scenario).unwrap();
    let cfg = skyclock_photons::LinkConfig::from_sky(&scenario, &spec.link, seed);
    let clock = |p: &skyclock_photons::Party| skyclock_photons::Clock::new(p.clock, p.node_seed);
    clock(&cfg.b).correction_ps(t_ps) - clock(&cfg.a).correction_ps(t_ps)
}

/// [`clock_noise_ps`] on link `id` of a `scripts/run` banner at B's reading `b_time_ps`, with
/// the banner's injected `delta` and `y`. `scripts/run` gives its links the seeds 1, 2, ... in
/// order.
fn banner_noise_ps(ctx: &Ctx, line: &str, id: &str, b_time_ps: f64, delta: f64, y: f64) -> f64 {
    let at = line.find(": scenario ").expect("scenario in the banner") + ": scenario ".len();
    let scenario = &line[at..at + line[at..].find(", links ").expect(", links")];
    let links = banner_links(line);
    let i = links
        .iter()
        .position(|l| l.split('=').next() == Some(id))
        .unwrap_or_else(|| panic!("{id} in {line}"));
    // B's true instant, leaving out the noise (a few ns at most: too little to matter).
    let t = (b_time_ps - delta) / (1.0 + y);
    clock_noise_ps(ctx, scenario, &links[i], i as u64 + 1, t)
}

/// Checks every link row of a run of `scripts/run`: within 3 sigma, and the truth equal to the
/// injected offset plus the injected frequency offset times the seconds since the epoch at the
/// estimate's reference time (from the run's report), plus the two nodes' clock noise there.
/// Returns the summary.
fn assert_live_run(ctx: &Ctx, d: &Done) -> Summary {
    let s = summary(&d.stdout);
    assert!(!s.rows.is_empty(), "`{}`: no link rows", d.cmd);
    let (delta, y, line) = banner(&d.stderr);
    let report = read_json(&d.run_dir().join("correlator.json"));
    for r in &s.rows {
        assert_row_within_3_sigma(d.cmd, r);
        let l = report["links"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["link"] == r.link.as_str())
            .expect("the link in the report");
        let t_ref_ps = l["reference_time_ps"].as_f64().expect("reference time");
        let noise = banner_noise_ps(ctx, &line, &r.link, t_ref_ps, delta, y);
        let want = delta + y * t_ref_ps + noise;
        assert!(
            (r.truth.unwrap() - want).abs() <= 0.06,
            "`{}`: truth {} != {delta} + {y} x {t_ref_ps} + {noise} ps = {want}",
            d.cmd,
            r.truth.unwrap()
        );
    }
    for (name, _) in &s.latency {
        assert!(
            ["ipc", "processing", "end_to_end"].contains(&name.as_str()),
            "{name}"
        );
    }
    assert_eq!(
        s.figures.len(),
        s.rows.len(),
        "`{}`: one figure a link",
        d.cmd
    );
    s
}

/// Quadratic interpolation of column `col` of a truth CSV (rows every 0.1 s of B's clock) at
/// `t_ps`, and its slope per ps there.
fn truth_at(rows: &[BTreeMap<String, String>], col: &str, t_ps: f64) -> (f64, f64) {
    let t: Vec<f64> = rows
        .iter()
        .map(|r| r["b_time_ps"].parse().unwrap())
        .collect();
    let v: Vec<f64> = rows.iter().map(|r| r[col].parse().unwrap()).collect();
    let i = (0..t.len())
        .min_by(|&a, &b| (t[a] - t_ps).abs().total_cmp(&(t[b] - t_ps).abs()))
        .unwrap()
        .clamp(1, t.len() - 2);
    let x = [t[i - 1] - t_ps, t[i] - t_ps, t[i + 1] - t_ps];
    let y = [v[i - 1], v[i], v[i + 1]];
    let (mut val, mut slope) = (0.0, 0.0);
    for j in 0..3 {
        let (k, l) = ((j + 1) % 3, (j + 2) % 3);
        let den = (x[j] - x[k]) * (x[j] - x[l]);
        val += y[j] * (x[k] * x[l]) / den;
        slope += y[j] * (-(x[k] + x[l])) / den;
    }
    (val, slope)
}

/// Value of `key` in a `KEY   VALUE` line of a table (first word after the key).
fn field<'a>(text: &'a str, key: &str) -> &'a str {
    text.lines()
        .find_map(|l| l.strip_prefix(key).filter(|r| r.starts_with(' ')))
        .unwrap_or_else(|| panic!("no line {key:?} in\n{text}"))
        .split_whitespace()
        .next()
        .unwrap()
}

fn wrote_events(stdout: &str) -> u64 {
    let at = stdout.find("): ").expect("wrote ... (...): N events");
    stdout[at + 3..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn csv_rows(path: &Path) -> (String, usize) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = text.lines().next().unwrap_or("").to_owned();
    (header, text.lines().count() - 1)
}

fn assert_readme_says(text: &str) {
    let flat = README.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains(text), "the README no longer says {text:?}");
}

// ---------------------------------------------------------------------------------------------
// The examples and their checks, in the README's order.

type Check = fn(&mut Ctx, &Done);

struct Example {
    cmd: &'static str,
    /// Watchdog bound: generous, a hang's bound, not a timing.
    deadline_s: u64,
    /// None: not run (`scripts/test`, which runs this test).
    check: Option<Check>,
}

const EXAMPLES: &[Example] = &[
    Example {
        cmd: "scripts/run",
        deadline_s: 600,
        check: Some(quick_start),
    },
    Example {
        cmd: "scripts/test",
        deadline_s: 0,
        check: None,
    },
    Example {
        cmd: "scripts/run --paper",
        deadline_s: 300,
        check: Some(paper_run),
    },
    Example {
        cmd: r#"export PATH="$PWD/target/release:$PATH""#,
        deadline_s: 60,
        check: Some(path_export),
    },
    Example {
        cmd: r#"printf '%s\n' "ISS (ZARYA)" "1 25544U 98067A   14020.93268519  .00009878  00000-0  18200-3 0  5082" "2 25544  51.6498 109.4756 0003572  55.9686 274.8005 15.49815350868473" > out/iss.tle"#,
        deadline_s: 60,
        check: Some(iss_tle),
    },
    Example {
        cmd: "skyclock passes --tle out/iss.tle --station Madrid --from 2014-01-21 --hours 12",
        deadline_s: 60,
        check: Some(exact),
    },
    Example {
        cmd: "skyclock scenario --scenario out/two-orbits.toml",
        deadline_s: 60,
        check: Some(scenario_file),
    },
    Example {
        cmd: "skyclock scenario --scenario realistic > out/realistic.toml",
        deadline_s: 60,
        check: Some(scenario_builtin),
    },
    Example {
        cmd: r#"skyclock fom --scenario single-orbit --pair "New York" --pair Montreal --holdover-min 10 --mode intra-orbit"#,
        deadline_s: 120,
        check: Some(exact),
    },
    Example {
        cmd: r#"skyclock fom --scenario single-orbit --pair "New York" --pair "Puerto Montt" --holdover-min 5 --mode intra-orbit --format json"#,
        deadline_s: 120,
        check: Some(fom_json),
    },
    Example {
        cmd: "skyclock fom --scenario master-clock --all-pairs --mode computed --format json > out/pairs.json",
        deadline_s: 300,
        check: Some(fom_all_pairs),
    },
    Example {
        cmd: r#"skyclock fom --scenario realistic --pair Seattle --pair "-33.87,151.21" --window causal"#,
        deadline_s: 120,
        check: Some(fom_invisible),
    },
    Example {
        cmd: "skyclock fom --scenario out/two-orbits.toml --all-pairs --mode computed",
        deadline_s: 120,
        check: Some(exact),
    },
    Example {
        cmd: r#"skyclock trace --scenario single-orbit --pair "New York" --pair Montreal --holdover-min 10"#,
        deadline_s: 120,
        check: Some(trace_single),
    },
    Example {
        cmd: r#"skyclock trace --scenario master-clock --pair "New York" --pair Madrid --mode master-clock --mode computed"#,
        deadline_s: 120,
        check: Some(trace_computed),
    },
    Example {
        cmd: "skyclock shadow --scenario master-clock --at-s 16000 --holdover-min 10 --mode intra-orbit",
        deadline_s: 300,
        check: Some(shadow_master),
    },
    Example {
        cmd: "skyclock shadow --scenario single-orbit --at-s 0 --mode disconnected --threshold-ns 0.1 --resolution-deg 0.5",
        deadline_s: 300,
        check: Some(shadow_fine),
    },
    Example {
        cmd: "skyclock paper",
        deadline_s: 300,
        check: Some(paper),
    },
    Example {
        cmd: r#"skyclock link --scenario single-orbit --station "New York" --sat 0:3 --at-s 16000 --acq-ms 5"#,
        deadline_s: 120,
        check: Some(link_table),
    },
    Example {
        cmd: "skyclock link --scenario realistic --sat 0:3 --at-s 16075 --acq-ms 50 --no-nonreciprocity-correction --format json",
        deadline_s: 120,
        check: Some(link_realistic),
    },
    Example {
        cmd: "skyclock nmin --eta 1e-2,3e-2 --v-mps 0,3000 --seeds 5 --out-dir out/nmin-short",
        deadline_s: 400,
        check: Some(nmin_short),
    },
    Example {
        cmd: "scripts/run --duration-s 5 --record out/rec",
        deadline_s: 300,
        check: Some(record),
    },
    Example {
        cmd: "skyclock convert out/rec/ny-0-3.a.skyc out/a.ptu --to ptu",
        deadline_s: 120,
        check: Some(convert_a_ptu),
    },
    Example {
        cmd: "skyclock convert out/rec/ny-0-3.b.skyc out/b.ptu --to ptu --channels 0:1,1:0",
        deadline_s: 120,
        check: Some(convert_b_ptu),
    },
    Example {
        cmd: "skyclock convert out/rec/ny-0-3.a.skyc out/alice.a1 --to a1 --channels 0:0",
        deadline_s: 120,
        check: Some(convert_alice),
    },
    Example {
        cmd: "skyclock convert out/rec/ny-0-3.b.skyc out/bob.dat --to a1 --channels 1:0",
        deadline_s: 120,
        check: Some(convert_bob),
    },
    Example {
        cmd: "skyclock convert out/bob.dat out/bob.csv --from a1 --to csv",
        deadline_s: 120,
        check: Some(convert_bob_csv),
    },
    Example {
        cmd: "skyclock inspect out/rec/ny-0-3.a.skyc",
        deadline_s: 120,
        check: Some(inspect_native),
    },
    Example {
        cmd: "skyclock inspect out/bob.dat --from a1 --format json",
        deadline_s: 120,
        check: Some(inspect_bob),
    },
    Example {
        cmd: "skyclock correlate out/alice.a1 out/bob.dat --from a1",
        deadline_s: 120,
        check: Some(correlate_a1),
    },
    Example {
        cmd: "skyclock correlate out/a.ptu out/rec/ny-0-3.b.skyc --channels 0:1 --offset-range-ms 10 --format json",
        deadline_s: 120,
        check: Some(correlate_json),
    },
    Example {
        cmd: "scripts/run --duration-s 3 --report out/run.json",
        deadline_s: 300,
        check: Some(run_report),
    },
    Example {
        cmd: "scripts/run --speed max --duration-s 60 --backpressure-deadline-ms 20000",
        deadline_s: 400,
        check: Some(run_max),
    },
    Example {
        cmd: r#"scripts/run --scenario out/realistic.toml --duration-s 3 --links "ny-0-3=New York~0:3" "mad-2-3=Madrid~2:3""#,
        deadline_s: 300,
        check: Some(run_two_links),
    },
    Example {
        cmd: "scripts/run --duration-s 3 --busy-poll",
        deadline_s: 300,
        check: Some(run_busy),
    },
    Example {
        cmd: "scripts/run --hosts",
        deadline_s: 300,
        check: Some(run_hosts),
    },
    Example {
        cmd: "scripts/replay out/rec/*.skyc",
        deadline_s: 300,
        check: Some(replay_same),
    },
    Example {
        cmd: "scripts/replay --speed max --backpressure-deadline-ms 20000 out/rec/*.skyc",
        deadline_s: 300,
        check: Some(replay_same_lossless),
    },
    Example {
        cmd: "scripts/replay --offset-ps b=1000000 out/rec/*.skyc",
        deadline_s: 300,
        check: Some(replay_offset),
    },
    Example {
        cmd: r#"scripts/replay --link "ny-0-3=New York~0:3" --truth ny-0-3=out/rec/truth-ny-0-3.csv out/a.ptu=ny-0-3:a:0,1 out/b.ptu=ny-0-3:b:1,0"#,
        deadline_s: 300,
        check: Some(replay_ptu),
    },
];

/// The output is the README's sample, exactly.
fn exact(_: &mut Ctx, d: &Done) {
    d.assert_sample_exact();
}

/// The README's TLE: three lines, the same element set as the library's Skyfield fixture.
fn iss_tle(ctx: &mut Ctx, _: &Done) {
    let text = std::fs::read_to_string(ctx.path("out/iss.tle")).unwrap();
    let fixture: Value = serde_json::from_str(include_str!(
        "../../shared/sky/tests/fixtures/passes_skyfield.json"
    ))
    .unwrap();
    let want: Vec<&str> = fixture["tle"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap())
        .collect();
    assert_eq!(text.lines().collect::<Vec<_>>(), want);
}

fn quick_start(ctx: &mut Ctx, d: &Done) {
    let got = assert_live_run(ctx, d);
    let want = summary(d.sample());
    assert_eq!(got.header, want.header, "the summary's header");
    assert_eq!(got.latency_header, want.latency_header);
    let names = |s: &Summary| s.latency.iter().map(|l| l.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(&got), names(&want));
    assert_eq!(got.rows.len(), 1);
    assert_eq!(want.rows.len(), 1);
    let (g, w) = (&got.rows[0], &want.rows[0]);
    assert_eq!(g.link, w.link);
    // The batches are the pass's, 20 s of 4 streams: received plus lost, as in the sample.
    assert_eq!(
        g.batches + g.lost,
        w.batches + w.lost,
        "{g:?} against {w:?}"
    );
    // Every received batch is one IPC and one processing sample.
    for (name, count) in &got.latency[..2] {
        assert_eq!(*count, g.batches, "{name} count");
    }
    // The sample is consistent too, and its truth is the README's arithmetic.
    assert_row_within_3_sigma("the README's sample", w);
    // "so the true offset is A ps + Y x T s = R ps": the README's arithmetic holds, and the
    // sample's truth is R.
    let flat = README.split_whitespace().collect::<Vec<_>>().join(" ");
    let key = "so the true offset is ";
    let at = flat.find(key).expect("the README's arithmetic") + key.len();
    let sum = &flat[at..at + flat[at..].find(" ps.").expect("... ps.")];
    let n = |t: &str| -> f64 {
        t.replace(' ', "")
            .parse()
            .unwrap_or_else(|_| panic!("{t:?}"))
    };
    let (lhs, r) = sum.split_once(" = ").expect(sum);
    let (a, rest) = lhs.split_once(" ps + ").expect(sum);
    let (y, rest) = rest.split_once(" x ").expect(sum);
    // "... x T s + N ps" or "... x T s - N ps": the clocks' term, either sign.
    let (t, sign, noise) = match rest.split_once(" s + ") {
        Some((t, noise)) => (t, 1.0, noise),
        None => {
            let (t, noise) = rest.split_once(" s - ").expect(sum);
            (t, -1.0, noise)
        }
    };
    let noise = noise.strip_suffix(" ps").expect(sum);
    let (a, y, t, noise, r) = (n(a), n(y), n(t), sign * n(noise), n(r));
    assert!((a + y * t * 1e12 + noise - r).abs() < 0.1, "{sum}");
    // The clocks' term is the satellite's clock noise less New York's, evaluated on its own
    // (scripts/run's first link has seed 1), to the README's 0.1 ps.
    let clocks = clock_noise_ps(ctx, "realistic", "ny-0-3=New York~0:3", 1, t * 1e12);
    assert!(
        (noise - clocks).abs() <= 0.05,
        "{sum}: the clocks' noise is {clocks} ps"
    );
    assert_eq!(
        (a, y),
        (4.2e6, 3e-10),
        "the injected 4.2 us and 3e-10: {sum}"
    );
    assert_eq!(
        w.truth,
        Some(r),
        "the sample's truth is the README's arithmetic"
    );
    assert_readme_says("The run starts at 16 075 s");
    assert_readme_says("The photon sources run at 2e6 pairs/s per party");
    assert_readme_says("the scenario's R = 1e7 pairs/s");
    let (delta, y, line) = banner(&d.stderr);
    assert_eq!((delta, y), (4.2e6, 3e-10), "{line}");
    assert!(
        line.contains("scenario realistic, links ny-0-3=New York~0:3, t = 16075 s for 20 s")
            && line.contains(" 2e6 pairs/s"),
        "{line}"
    );
    // Without loss the last estimate is the last interval's, at 16 094.95 s, as the README says.
    if g.lost == 0 {
        assert_eq!(
            g.truth, w.truth,
            "the truth at the last interval, 16 094.95 s"
        );
    }
    for f in got.figures.iter().chain(&want.figures) {
        let tail = f.split("/error-ny-0-3.png (").nth(1).expect(f);
        assert!(tail.ends_with(" within 3 sigma)"), "{f}");
        let (n, rest) = tail.split_once(" of ").expect(f);
        let m = rest.split_whitespace().next().unwrap();
        assert!(
            n.parse::<u64>().unwrap() <= m.parse::<u64>().unwrap(),
            "{f}"
        );
    }
    // The source's own default rate is the scenario's 1e7/s.
    let help = Command::new(bin_dir().join("skyclock-source"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&help.stdout).contains("(default: the scenario's, 1e7)"));
}

fn paper_run(ctx: &mut Ctx, d: &Done) {
    assert!(d.stdout.contains("Every reference value is reproduced"));
    let out = ctx.repo.join("out");
    assert!(d
        .stderr
        .contains(&format!("figures are in {}", out.display())));
    for f in [
        "trace-new-york-montreal.png",
        "shadow-master-clock-16000s.png",
    ] {
        assert!(out.join(f).exists(), "scripts/run --paper wrote no out/{f}");
    }
}

fn path_export(ctx: &mut Ctx, _: &Done) {
    // The harness puts bin_dir() on PATH; from the repository's root the README's line finds
    // the same binaries when the target directory is the default one.
    let out = Command::new("bash")
        .arg("-c")
        .arg(r#"export PATH="$PWD/target/release:$PATH"; command -v skyclock"#)
        .current_dir(&ctx.repo)
        .output()
        .unwrap();
    let found = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    if ctx.bin == ctx.repo.join("target/release") {
        assert_eq!(PathBuf::from(&found), ctx.bin.join("skyclock"));
    }
    assert!(
        ctx.bin.join("skyclock").exists(),
        "no skyclock in {}",
        ctx.bin.display()
    );
}

/// Every value the README's TOML sets is the printed scenario's.
fn scenario_file(_: &mut Ctx, d: &Done) {
    let printed: toml::Table = d.stdout.parse().expect("the printed scenario is TOML");
    let blocks = blocks(README);
    let file = blocks.iter().find(|b| b.lang == "toml").unwrap();
    let set: toml::Table = file.text.parse().expect("the README's scenario is TOML");
    fn subset(path: &str, set: &toml::Table, printed: &toml::Table) {
        for (k, v) in set {
            let p = printed
                .get(k)
                .unwrap_or_else(|| panic!("{path}{k} is not in the printed scenario"));
            match (v, p) {
                (toml::Value::Table(a), toml::Value::Table(b)) => {
                    subset(&format!("{path}{k}."), a, b)
                }
                (toml::Value::Integer(a), toml::Value::Float(b)) => assert_eq!(*a as f64, *b),
                _ => assert_eq!(v, p, "{path}{k}"),
            }
        }
    }
    subset("", &set, &printed);
}

fn scenario_builtin(ctx: &mut Ctx, _: &Done) {
    let file = std::fs::read_to_string(ctx.path("out/realistic.toml")).unwrap();
    assert!(file.starts_with("name = \"realistic\"\n"), "{file}");
    // Read back, the file prints as itself.
    assert_eq!(ctx.skyclock("scenario --scenario out/realistic.toml"), file);
}

fn fom_json(_: &mut Ctx, d: &Done) {
    let v: Value = serde_json::from_str(&d.stdout).unwrap();
    assert_fields("### `skyclock fom`", &v, &[], &[]);
    assert_eq!(v["pair"], serde_json::json!(["New York", "Puerto Montt"]));
    assert_eq!(v["mode"], "intra-orbit");
    assert_eq!(v["holdover_min"], 5.0);
    assert_eq!(v["scenario"], "single-orbit");
}

fn fom_all_pairs(ctx: &mut Ctx, _: &Done) {
    let v = read_json(&ctx.path("out/pairs.json"));
    let pairs = v.as_array().expect("--all-pairs writes an array");
    assert_eq!(pairs.len(), 78, "13 stations make 78 pairs");
    assert_readme_says("The master clock's 13 stations make 78 pairs in `out/pairs.json`");
    let distinct: BTreeSet<String> = pairs.iter().map(|p| p["pair"].to_string()).collect();
    assert_eq!(distinct.len(), 78);
    assert_fields("### `skyclock fom`", &v, &[], &[]);
    // A pair's figures are the same alone and within --all-pairs.
    let alone = ctx.skyclock_json(
        r#"fom --scenario master-clock --pair "New York" --pair Madrid --mode computed --format json"#,
    );
    let within = pairs
        .iter()
        .find(|p| p["pair"] == serde_json::json!(["New York", "Madrid"]))
        .expect("New York - Madrid");
    assert_eq!(&alone, within);
}

fn fom_invisible(_: &mut Ctx, d: &Done) {
    let row = d.stdout.lines().nth(2).expect("a row");
    assert_eq!(
        row.split_whitespace().collect::<Vec<_>>(),
        ["Seattle", "-", "-33.87,151.21", "invis"]
    );
}

fn trace_single(ctx: &mut Ctx, d: &Done) {
    d.assert_sample_exact();
    let (header, rows) = csv_rows(&ctx.path("out/trace-new-york-montreal.csv"));
    assert_eq!(
        header,
        "time_s,precision_disconnected,precision_intra_orbit,precision_master_clock,precision_computed"
    );
    assert_eq!(rows, 86_400, "one day in 1 s steps");
    assert!(ctx.path("out/trace-new-york-montreal.png").exists());
}

fn trace_computed(ctx: &mut Ctx, d: &Done) {
    assert!(
        d.stdout.contains("computed mode: all orbits in sync"),
        "{}",
        d.stdout
    );
    assert!(d
        .stdout
        .contains("wrote out/trace-new-york-madrid.csv and out/trace-new-york-madrid.png"));
    let (header, _) = csv_rows(&ctx.path("out/trace-new-york-madrid.csv"));
    assert_eq!(header, "time_s,precision_master_clock,precision_computed");
}

fn shadow_header() -> String {
    let at = README
        .find("Writes a\nCSV (`")
        .expect("the shadow CSV's columns in the README");
    let cols = &README[at + "Writes a\nCSV (`".len()..];
    cols[..cols.find('`').unwrap()].replace(", ", ",")
}

fn shadow_master(ctx: &mut Ctx, d: &Done) {
    d.assert_sample_exact();
    let (header, rows) = csv_rows(&ctx.path("out/shadow-master-clock-16000s.csv"));
    assert_eq!(header, shadow_header());
    assert_eq!(rows, 64_800, "1 deg cells");
    assert!(ctx.path("out/shadow-master-clock-16000s.png").exists());
}

fn shadow_fine(ctx: &mut Ctx, d: &Done) {
    assert!(d.stdout.contains(" of 259200 cells "), "{}", d.stdout);
    assert_readme_says("At 0.5 deg the grid has 720 x 360 = 259 200 cells.");
    let (header, rows) = csv_rows(&ctx.path("out/shadow-single-orbit-0s.csv"));
    assert_eq!(header, shadow_header());
    assert_eq!(rows, 259_200);
    // Off a terminal the spinner is two plain lines.
    assert!(d.stderr.contains("computing shadows ...\n"), "{}", d.stderr);
    assert!(
        d.stderr.contains("computing shadows: done, "),
        "{}",
        d.stderr
    );
}

fn paper(_: &mut Ctx, d: &Done) {
    // It exits non-zero if any reference differs (run_example asserts success).
    assert!(d.stdout.contains("Every reference value is reproduced"));
}

fn link_table(_: &mut Ctx, d: &Done) {
    assert!(d.stdout.contains("status: locked"), "{}", d.stdout);
    let t = &d.stdout;
    let delta: Vec<&str> = t
        .lines()
        .find(|l| l.starts_with("delta / ps"))
        .unwrap()
        .split_whitespace()
        .collect();
    assert_eq!(delta[3], "12345678.900", "the default injected offset");
    let err: f64 = field(t, "error / ps").parse().unwrap();
    let sigma: f64 = field(t, "sigma / ps").parse().unwrap();
    assert!(err.abs() <= 3.0 * sigma, "{t}");
}

fn link_realistic(ctx: &mut Ctx, d: &Done) {
    let v: Value = serde_json::from_str(&d.stdout).unwrap();
    assert_fields("### `skyclock link`", &v, &[], &[]);
    assert_eq!(v["status"], "locked", "{v}");
    assert_eq!(v["nonreciprocity_applied_ps"], 0.0);
    let nr = v["nonreciprocity_true_ps"].as_f64().unwrap();
    let (err, sigma) = (
        v["error_ps"].as_f64().unwrap(),
        v["sigma_ps"].as_f64().unwrap(),
    );
    assert!(
        (err - nr).abs() <= 3.0 * sigma,
        "error {err} against non-reciprocity {nr}"
    );
    assert_eq!((nr / 10.0).round(), 248.0, "about 2.48 ns: {nr}");
    assert_readme_says("about 2.48 ns, within 3 sigma");
    // With the correction, the error is within 3 sigma of zero.
    let with = ctx.skyclock_json(
        "link --scenario realistic --sat 0:3 --at-s 16075 --acq-ms 50 --format json",
    );
    assert_eq!(with["status"], "locked");
    assert!(with["error_ps"].as_f64().unwrap().abs() <= 3.0 * with["sigma_ps"].as_f64().unwrap());
}

fn nmin_short(ctx: &mut Ctx, d: &Done) {
    assert!(
        d.stdout.contains("N_min = R eta T_acq, compensation off"),
        "{}",
        d.stdout
    );
    let dir = ctx.path("out/nmin-short");
    let files: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let named: BTreeSet<String> = [
        "nmin_points.csv",
        "nmin_compensation.csv",
        "nmin_fit.json",
        "nmin_tacq.png",
        "nmin_precision.png",
        "nmin_compensation.png",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    assert_eq!(files, named, "what nmin writes, as the README names it");
    for f in &named {
        assert_readme_says(&format!("`{f}`"));
    }
    // 2 etas x 2 velocities x compensation off and on.
    assert_eq!(csv_rows(&dir.join("nmin_points.csv")).1, 8);
    // Off a terminal, plain progress lines: 8 units, a line each, the last at 100 %.
    let progress: Vec<&str> = d
        .stderr
        .lines()
        .filter(|l| l.starts_with("nmin sweep: "))
        .collect();
    assert_eq!(progress.len(), 8, "{}", d.stderr);
    assert!(
        progress[7].starts_with("nmin sweep: 8/8 (100 %), "),
        "{progress:?}"
    );
}

fn record(ctx: &mut Ctx, d: &Done) {
    let s = assert_live_run(ctx, d);
    assert_eq!(s.rows.len(), 1);
    let rec = ctx.path("out/rec");
    for f in [
        "ny-0-3.a.skyc",
        "ny-0-3.b.skyc",
        "truth-ny-0-3.csv",
        "recorder.json",
    ] {
        assert!(rec.join(f).exists(), "no out/rec/{f}");
        assert_readme_says(&format!("`out/rec/{f}`"));
    }
    ctx.live_estimates = Some(d.run_dir().join("estimates-ny-0-3.csv"));
    let mut counts = [[0u64; 2]; 2];
    for (i, party) in ["a", "b"].iter().enumerate() {
        let v = ctx.skyclock_json(&format!(
            "inspect out/rec/ny-0-3.{party}.skyc --format json"
        ));
        for ch in 0..2 {
            counts[i][ch] = v["channels"][ch.to_string()]["events"].as_u64().unwrap();
        }
    }
    ctx.recorded = Some(counts);
}

fn recorded(ctx: &Ctx) -> [[u64; 2]; 2] {
    ctx.recorded.expect("the recording's counts")
}

fn convert_a_ptu(ctx: &mut Ctx, d: &Done) {
    let [a, _] = recorded(ctx);
    assert_eq!(wrote_events(&d.stdout), a[0] + a[1], "{}", d.stdout);
    assert!(d.stdout.contains("on 2 channels (0, 1)"));
}

fn convert_b_ptu(ctx: &mut Ctx, d: &Done) {
    let [_, b] = recorded(ctx);
    assert_eq!(wrote_events(&d.stdout), b[0] + b[1]);
    // The channels are swapped: 0 is B's remote detector now.
    let v = ctx.skyclock_json("inspect out/b.ptu --format json");
    assert_eq!(v["channels"]["0"]["events"].as_u64(), Some(b[1]));
    assert_eq!(v["channels"]["1"]["events"].as_u64(), Some(b[0]));
}

fn convert_alice(ctx: &mut Ctx, d: &Done) {
    let [a, _] = recorded(ctx);
    assert_eq!(wrote_events(&d.stdout), a[0]);
    assert!(d.stdout.contains("on 1 channel (0)"));
    assert!(d
        .stdout
        .contains(&format!("dropped channels 1 ({} events)", a[1])));
    assert!(d.stdout.contains("by at most 2 ps"));
}

fn convert_bob(ctx: &mut Ctx, d: &Done) {
    let [_, b] = recorded(ctx);
    assert_eq!(wrote_events(&d.stdout), b[1]);
    assert!(d.stdout.contains("on 1 channel (0)"));
}

fn convert_bob_csv(ctx: &mut Ctx, d: &Done) {
    let [_, b] = recorded(ctx);
    assert_eq!(wrote_events(&d.stdout), b[1]);
    let (header, rows) = csv_rows(&ctx.path("out/bob.csv"));
    assert_eq!(header, "channel,timestamp_ps");
    assert_eq!(rows as u64, b[1]);
}

fn inspect_native(_: &mut Ctx, d: &Done) {
    let t = &d.stdout;
    assert_eq!(field(t, "format"), "native");
    assert_eq!(field(t, "gaps"), "0");
    for h in [
        "channel.0 = local",
        "channel.1 = remote",
        "party = a",
        "link = ny-0-3",
    ] {
        assert!(t.contains(&format!("  {h}\n")), "no header {h:?}: {t}");
        assert_readme_says(&format!("`{h}`"));
    }
}

fn inspect_bob(ctx: &mut Ctx, d: &Done) {
    let v: Value = serde_json::from_str(&d.stdout).unwrap();
    assert_fields("### `skyclock inspect`", &v, &["header"], &[]);
    let [_, b] = recorded(ctx);
    assert_eq!(v["format"], "a1");
    assert_eq!(v["events"].as_u64(), Some(b[1]));
    let (first, last) = (
        v["first_ps"].as_f64().unwrap(),
        v["last_ps"].as_f64().unwrap(),
    );
    let dur = v["duration_s"].as_f64().unwrap();
    assert!(
        (dur - (last - first) / 1e12).abs() < 1e-9,
        "duration = last - first"
    );
    let rate = |events: &Value| events.as_f64().unwrap() / dur;
    assert!((v["rate_hz"].as_f64().unwrap() - rate(&v["events"])).abs() < 1e-6);
    let ch = v["channels"].as_object().unwrap();
    assert_eq!(ch.keys().collect::<Vec<_>>(), ["0"]);
    assert!((ch["0"]["rate_hz"].as_f64().unwrap() - rate(&ch["0"]["events"])).abs() < 1e-6);
}

/// The peak against the truth's one-way T_AB at `centre_ps` and its slope; returns the peak.
fn assert_peak_is_t_ab(ctx: &Ctx, peak_ps: f64, centre_ps: f64, df: f64, rms_ps: f64) {
    let truth = read_csv(&ctx.path("out/rec/truth-ny-0-3.csv"));
    let (t_ab, slope) = truth_at(&truth, "t_ab_ps", centre_ps);
    assert!(
        (peak_ps - t_ab).abs() <= 50.0,
        "peak {peak_ps} ps against the truth's T_AB {t_ab} ps"
    );
    assert!(
        (df - slope).abs() <= 1e-9,
        "df {df} against the slope {slope}"
    );
    let (rr, _) = truth_at(&truth, "range_rate_mps", centre_ps);
    assert!(
        (df - (rr / C_MPS + 3e-10)).abs() <= 1e-9,
        "df {df}: range rate {rr} m/s"
    );
    assert!(
        (2.6e9..2.7e9).contains(&peak_ps),
        "about 2.65 ms: {peak_ps}"
    );
    assert!((df + 8.6e-7).abs() < 0.05e-7, "about -8.6e-7: {df}");
    let jitter = 350.0 * 2f64.sqrt();
    assert!((rms_ps - jitter).abs() <= 25.0, "peak rms {rms_ps}");
    assert_readme_says("`peak` (`offset_at_centre_ps`) lies within 50 ps of the truth's `t_ab_ps`");
    assert_readme_says("and df within 1e-9 of the truth's slope there");
}

fn correlate_a1(ctx: &mut Ctx, d: &Done) {
    let t = &d.stdout;
    assert_eq!(field(t, "status"), "locked", "{t}");
    // peak           TARGET - REF = X ps at target time Y s
    let line = t.lines().find(|l| l.starts_with("peak ")).unwrap();
    let f: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(f[..5], ["peak", "TARGET", "-", "REF", "="], "{line}");
    let (peak, centre_s): (f64, f64) = (f[5].parse().unwrap(), f[10].parse().unwrap());
    let df: f64 = field(t, "df").parse().unwrap();
    let rms: f64 = field(t, "peak rms").parse().unwrap();
    assert_peak_is_t_ab(ctx, peak, centre_s * 1e12, df, rms);
    ctx.peak_ps = Some(peak);
}

fn correlate_json(ctx: &mut Ctx, d: &Done) {
    let v: Value = serde_json::from_str(&d.stdout).unwrap();
    assert_fields("### `skyclock correlate`", &v, &[], &[]);
    assert_eq!(v["status"], "locked");
    let peak = v["offset_at_centre_ps"].as_f64().unwrap();
    let centre = v["centre_ps"].as_f64().unwrap();
    assert_peak_is_t_ab(
        ctx,
        peak,
        centre,
        v["df"].as_f64().unwrap(),
        v["peak_rms_ps"].as_f64().unwrap(),
    );
    // The same photons as the a1 example's, within the a1 rounding.
    let a1 = ctx.peak_ps.expect("the a1 example's peak");
    assert!((peak - a1).abs() <= 2.0, "{peak} against {a1}");
}

fn run_report(ctx: &mut Ctx, d: &Done) {
    let s = assert_live_run(ctx, d);
    let v = read_json(&ctx.path("out/run.json"));
    // Fields of gaps and silences, which a clean run has none of.
    let absent = [
        "epoch",
        "first",
        "last",
        "count",
        "reason",
        "lost_at_s",
        "recovered_after_s",
    ];
    assert_fields("## The process set", &v, &[], &absent);
    let l = &v["links"][0];
    assert_eq!(l["status"], "locked");
    assert!(l["error_sigmas"].as_f64().unwrap().abs() <= 3.0);
    assert!((l["delta_true_ps"].as_f64().unwrap() - s.rows[0].truth.unwrap()).abs() <= 0.05);
    assert_eq!(v["mode"], "waitset");
}

fn run_max(ctx: &mut Ctx, d: &Done) {
    let s = assert_live_run(ctx, d);
    assert_eq!(s.rows[0].lost, 0, "lossless with a 20 s deadline");
}

fn run_two_links(ctx: &mut Ctx, d: &Done) {
    let s = assert_live_run(ctx, d);
    let links: Vec<&str> = s.rows.iter().map(|r| r.link.as_str()).collect();
    assert_eq!(links, ["ny-0-3", "mad-2-3"]);
    // Both links carry the same injected offsets but not the same clocks (New York's and
    // Madrid's masers, 0:3's and 2:3's rubidium): assert_live_run checked each truth against
    // the injected offset plus its own link's clock noise.
    let (_, _, line) = banner(&d.stderr);
    assert!(line.contains("scenario out/realistic.toml"), "{line}");
    let v = ctx.skyclock_json(
        "link --scenario realistic --station Madrid --sat 2:3 --at-s 16075 --acq-ms 1 --format json",
    );
    let tbin = v["predicted_tbin_ps"].as_f64().unwrap();
    assert!((400.0..600.0).contains(&tbin), "about 0.5 ns: {tbin}");
    assert_readme_says("Madrid sees satellite 2:3 near its closest approach");
}

fn run_busy(ctx: &mut Ctx, d: &Done) {
    assert_live_run(ctx, d);
    assert_eq!(
        read_json(&d.run_dir().join("correlator.json"))["mode"],
        "busy_poll"
    );
}

/// The per-host view of `scripts/run --hosts` (on stderr): the README's hosts and streams in its order,
/// each stream's batches and timestamps the same at both ends, none lost, compact bytes per
/// timestamp between 2.5 and 3.5; and the run within 3 sigma of the truth.
fn run_hosts(ctx: &mut Ctx, d: &Done) {
    assert_live_run(ctx, d);
    // host, stream, batches, timestamps, B/ts, lost
    let rows = |text: &str| -> Vec<(String, String, u64, u64, f64, u64)> {
        let mut host = String::new();
        let mut out = Vec::new();
        // The view: from its header to its latency line (on stderr, among the launcher's).
        let view = text
            .lines()
            .skip_while(|l| !l.starts_with("host    processes"))
            .take_while(|l| !l.starts_with("one-way latency"));
        for line in view {
            let f: Vec<&str> = line.split_whitespace().collect();
            let Some(k) = f.iter().position(|w| w.matches('/').count() == 2) else {
                continue;
            };
            if k > 0 && ["ground", "sat", "corr"].contains(&f[0]) {
                host = f[0].to_owned();
            }
            assert!(
                f.len() == k + 5,
                "`{}`: a row of the per-host view: {line}",
                d.cmd
            );
            out.push((
                host.clone(),
                f[k].to_owned(),
                f[k + 1].parse().unwrap(),
                f[k + 2].parse().unwrap(),
                f[k + 3].parse().unwrap(),
                f[k + 4].parse().unwrap(),
            ));
        }
        out
    };
    let got = rows(&d.stderr);
    let want = rows(d.sample());
    assert_eq!(want.len(), 8, "the README's per-host view");
    let names = |r: &[(String, String, u64, u64, f64, u64)]| -> Vec<(String, String)> {
        r.iter().map(|x| (x.0.clone(), x.1.clone())).collect()
    };
    assert_eq!(names(&got), names(&want), "`{}`: the per-host view", d.cmd);
    for r in &got {
        assert_eq!(r.5, 0, "`{}`: {} lost batches on {}", d.cmd, r.5, r.1);
        assert!(
            (2.5..=3.5).contains(&r.4),
            "`{}`: {} B/timestamp on {}",
            d.cmd,
            r.4,
            r.1
        );
        let far = got.iter().filter(|x| x.1 == r.1).collect::<Vec<_>>();
        assert_eq!(far.len(), 2, "`{}`: {} at both ends", d.cmd, r.1);
        assert!(
            far[0].2 == far[1].2 && far[0].3 == far[1].3,
            "`{}`: {} differs between its ends",
            d.cmd,
            r.1
        );
    }
    assert!(
        d.stderr.contains("one-way latency across the bridge"),
        "`{}`: no latency line",
        d.cmd
    );
    d.sample_read.set(true);
}

fn estimates(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The replay's estimates file is the live run's, byte for byte, and the printed truth and
/// estimate are within 3 sigma.
fn assert_replay_same(ctx: &Ctx, d: &Done) {
    let s = summary(&d.stdout);
    assert_eq!(s.rows.len(), 1);
    assert_row_within_3_sigma(d.cmd, &s.rows[0]);
    let live = ctx
        .live_estimates
        .as_ref()
        .expect("the live run's estimates");
    assert!(
        estimates(live) == estimates(&d.run_dir().join("estimates-ny-0-3.csv")),
        "`{}`: the estimates differ from the live run's ({})",
        d.cmd,
        live.display()
    );
}

fn replay_same(ctx: &mut Ctx, d: &Done) {
    assert_replay_same(ctx, d);
}

fn replay_same_lossless(ctx: &mut Ctx, d: &Done) {
    assert_eq!(summary(&d.stdout).rows[0].lost, 0);
    assert_replay_same(ctx, d);
}

fn replay_offset(ctx: &mut Ctx, d: &Done) {
    let live = read_csv(ctx.live_estimates.as_ref().unwrap());
    let moved = read_csv(&d.run_dir().join("estimates-ny-0-3.csv"));
    assert_eq!(live.len(), moved.len());
    let mut locked = 0;
    for (a, b) in live.iter().zip(&moved) {
        assert_eq!(a["status"], b["status"]);
        if a["status"] == "locked" {
            locked += 1;
            let shift =
                b["delta_ps"].parse::<f64>().unwrap() - a["delta_ps"].parse::<f64>().unwrap();
            let sigma: f64 = a["sigma_ps"].parse().unwrap();
            assert!(
                (shift - 1e6).abs() <= sigma,
                "moved by {shift} ps (sigma {sigma})"
            );
        }
    }
    assert!(locked > 0);
}

fn replay_ptu(ctx: &mut Ctx, d: &Done) {
    assert_replay_same(ctx, d);
    let log = std::fs::read_to_string(d.run_dir().join("correlator.json")).unwrap();
    assert!(log.contains("\"predictions\": \"range_rate_and_nonreciprocity\""));
}

// ---------------------------------------------------------------------------------------------

#[test]
fn every_command_example_of_the_readme_runs_and_says_what_the_readme_says() {
    let blocks = blocks(README);
    // The README's commands, in order, each with the text block that shows its output.
    let mut steps: Vec<(String, Option<String>, usize)> = Vec::new();
    let mut toml_files = Vec::new();
    for (i, b) in blocks.iter().enumerate() {
        match b.lang.as_str() {
            "sh" => {
                let cmds = commands(&b.text);
                assert!(
                    !cmds.is_empty(),
                    "README line {}: an empty sh block",
                    b.line
                );
                let sample = blocks
                    .get(i + 1)
                    .filter(|n| n.lang == "text")
                    .map(|n| n.text.clone());
                let last = cmds.len() - 1;
                for (k, c) in cmds.into_iter().enumerate() {
                    let s = if k == last { sample.clone() } else { None };
                    steps.push((c, s, b.line));
                }
            }
            "text" => {
                assert!(
                    i > 0 && blocks[i - 1].lang == "sh",
                    "README line {}: a text block that follows no sh block (what shows it?)",
                    b.line
                );
            }
            "toml" => toml_files.push(b),
            other => panic!(
                "README line {}: a ```{other} block: commands go in ```sh blocks, output in \
                 ```text, scenario files in ```toml",
                b.line
            ),
        }
        for line in b.text.lines() {
            if b.lang != "sh" {
                assert!(
                    !line.starts_with("$ ")
                        && !line.starts_with("skyclock ")
                        && !line.starts_with("scripts/"),
                    "README line {}: a command outside an sh block: {line}",
                    b.line
                );
            }
        }
    }
    // Every README command has an entry, and every entry is a README command.
    let readme_cmds: BTreeSet<&str> = steps.iter().map(|s| s.0.as_str()).collect();
    for s in &steps {
        assert!(
            EXAMPLES.iter().any(|e| e.cmd == s.0),
            "README line {}: `{}` has no check in tests/tests/readme.rs (EXAMPLES)",
            s.2,
            s.0
        );
    }
    for e in EXAMPLES {
        assert!(
            readme_cmds.contains(e.cmd),
            "EXAMPLES has `{}`, which the README no longer has",
            e.cmd
        );
    }
    assert_eq!(
        steps.len(),
        readme_cmds.len(),
        "a README command appears twice"
    );
    // The one scenario file: the README names where it is saved.
    assert_eq!(
        toml_files.len(),
        1,
        "one toml block, saved as out/two-orbits.toml"
    );
    assert_readme_says("This one, saved as `out/two-orbits.toml`, is used below:");

    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the repository")
        .to_path_buf();
    let bin = bin_dir();
    for b in ["skyclock", "skyclock-ctl", "skyclock-correlator"] {
        assert!(
            bin.join(b).exists(),
            "no {b} in {}: build with scripts/test (or `. scripts/lib.sh; build_services`)",
            bin.display()
        );
    }
    let scratch = std::env::temp_dir().join(format!("skyclock-readme-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(scratch.join("scripts")).unwrap();
    std::fs::create_dir_all(scratch.join("out")).unwrap();
    for s in ["run", "replay"] {
        let w = scratch.join("scripts").join(s);
        std::fs::write(
            &w,
            format!(
                "#!/usr/bin/env bash\nexec bash {:?} \"$@\"\n",
                repo.join("scripts").join(s)
            ),
        )
        .unwrap();
        Command::new("chmod").arg("+x").arg(&w).status().unwrap();
    }
    std::fs::write(scratch.join("out/two-orbits.toml"), &toml_files[0].text).unwrap();
    let mut ctx = Ctx {
        repo,
        bin,
        scratch,
        n: 0,
        run_dirs: Vec::new(),
        live_estimates: None,
        recorded: None,
        peak_ps: None,
    };
    let start = Instant::now();
    for (cmd, sample, line) in &steps {
        let e = EXAMPLES.iter().find(|e| e.cmd == cmd).unwrap();
        let Some(check) = e.check else {
            // scripts/test runs this test: running it here would recurse.
            assert_eq!(e.cmd, "scripts/test");
            continue;
        };
        let t0 = Instant::now();
        let mut done = ctx.run_example(e.cmd, Duration::from_secs(e.deadline_s));
        done.sample = sample.clone();
        check(&mut ctx, &done);
        assert!(
            done.sample.is_none() || done.sample_read.get(),
            "README line {line}: the text block after `{cmd}` is not checked"
        );
        eprintln!("readme: {:6.1} s  {cmd}", t0.elapsed().as_secs_f64());
    }
    eprintln!(
        "readme: {} examples in {:.0} s",
        steps.len(),
        start.elapsed().as_secs_f64()
    );
    for d in &ctx.run_dirs {
        let _ = std::fs::remove_dir_all(d);
    }
    let _ = std::fs::remove_dir_all(&ctx.scratch);
}

#[test]
fn sh_blocks_split_into_commands_as_bash_would() {
    let text = "a --x \"b # c\" # comment\n\nd \\\n    --e f   # g\n# only a comment\nh#i\n";
    assert_eq!(commands(text), ["a --x \"b # c\"", "d --e f", "h#i"]);
}

#[test]
fn the_readme_field_lists_are_read_from_their_sections() {
    let fom = json_fields("### `skyclock fom`");
    assert!(
        fom.contains("avg_precision") && fom.contains("scenario"),
        "{fom:?}"
    );
    assert!(
        !fom.contains("delta_true_ps"),
        "another section's field: {fom:?}"
    );
    let mut keys = BTreeSet::new();
    json_keys(
        &serde_json::json!({"a": 1, "channels": {"0": {"b": 2}}, "header": {"free": 3}}),
        &["header"],
        &mut keys,
    );
    assert_eq!(
        keys.into_iter().collect::<Vec<_>>(),
        ["a", "b", "channels", "header"]
    );
}
