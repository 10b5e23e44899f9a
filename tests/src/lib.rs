//! The one helper module of skyclock's process-level tests: namespaced runs, a watchdog and
//! cleanup.
//!
//! - [`Run::new`] gives a run id unique to the test process and the test, and a scratch
//!   directory, so parallel tests and other runs on the host never share a service.
//! - Every process is spawned through [`Run::spawn`]; a watchdog thread `SIGKILL`s all of the
//!   run's processes once its deadline passes, and [`Run::wait`] then fails the test instead
//!   of hanging. Watchdogs bound hangs; they measure nothing.
//! - Dropping a [`Run`] kills what is still running, reaps it, and removes the run's iceoryx2
//!   resources (`skyclock-ctl cleanup`).
//!
//! The service binaries are found in the target directory these tests were built in
//! (`target/release`, else `target/debug`; `SKYCLOCK_BIN_DIR` overrides): `scripts/test`
//! builds them first.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The directory of the service binaries.
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("SKYCLOCK_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("the test executable's path");
    // target/<profile>/deps/<test>: the target directory is three levels up.
    let target = exe
        .ancestors()
        .nth(3)
        .expect("the test executable lies in target/<profile>/deps");
    for profile in ["release", "debug"] {
        let d = target.join(profile);
        if d.join("skyclock-correlator").exists() {
            return d;
        }
    }
    panic!(
        "no skyclock service binaries under {}: build them first (scripts/test does)",
        target.display()
    );
}

/// One namespaced run of the pipeline within a test.
pub struct Run {
    /// The run id of every service name.
    pub id: String,
    /// The run's scratch directory (logs, CSVs, reports).
    pub dir: PathBuf,
    /// The link ids, for cleanup.
    pub links: Vec<String>,
    bin: PathBuf,
    pids: Arc<Mutex<Vec<u32>>>,
    children: Vec<(String, Child)>,
    fired: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
}

impl Run {
    /// A run named after `tag`, with a watchdog that kills every process of the run after
    /// `deadline`.
    pub fn new(tag: &str, links: &[&str], deadline: Duration) -> Run {
        static N: AtomicUsize = AtomicUsize::new(0);
        let id = format!(
            "t{}-{}-{}",
            tag,
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        assert!(id.len() <= 32, "run id {id} too long");
        let dir = std::env::temp_dir().join("skyclock-tests").join(&id);
        std::fs::create_dir_all(&dir).expect("create the run directory");
        let pids = Arc::new(Mutex::new(Vec::<u32>::new()));
        let fired = Arc::new(AtomicBool::new(false));
        let done = Arc::new(AtomicBool::new(false));
        {
            let (pids, fired, done, id) = (pids.clone(), fired.clone(), done.clone(), id.clone());
            std::thread::spawn(move || {
                let step = Duration::from_millis(50);
                let mut waited = Duration::ZERO;
                while waited < deadline {
                    if done.load(Ordering::Relaxed) {
                        return;
                    }
                    std::thread::sleep(step);
                    waited += step;
                }
                fired.store(true, Ordering::Relaxed);
                eprintln!("watchdog: run {id} still going after {deadline:?}; killing it");
                for &p in pids.lock().unwrap_or_else(|e| e.into_inner()).iter() {
                    // SAFETY: kill(2) on a pid of a child not yet reaped (reaped ones are
                    // removed from the list under this lock first).
                    unsafe { libc::kill(p as i32, libc::SIGKILL) };
                }
            });
        }
        Run {
            id,
            dir,
            links: links.iter().map(|s| s.to_string()).collect(),
            bin: bin_dir(),
            pids,
            children: Vec::new(),
            fired,
            done,
        }
    }

    /// Spawns service `name` with `args`, its stderr and stdout in `<dir>/<label>.log`.
    /// Returns its index for [`Run::wait`], [`Run::signal`] and [`Run::pid`].
    pub fn spawn(&mut self, label: &str, name: &str, args: &[String]) -> usize {
        let program = self.bin.join(name);
        self.spawn_program(label, &program, args)
    }

    /// [`Run::spawn`] for any program (a path, or a name on `PATH`), under the same watchdog.
    pub fn spawn_program(
        &mut self,
        label: &str,
        program: &std::path::Path,
        args: &[String],
    ) -> usize {
        let name = program.display();
        let log = std::fs::File::create(self.dir.join(format!("{label}.log"))).expect("log file");
        let child = Command::new(program)
            .args(args)
            .stdout(log.try_clone().expect("log file"))
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        self.pids
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(child.id());
        self.children.push((label.to_owned(), child));
        self.children.len() - 1
    }

    /// The pid of process `i`.
    pub fn pid(&self, i: usize) -> u32 {
        self.children[i].1.id()
    }

    /// Sends `sig` to process `i` (if it has not been reaped).
    pub fn signal(&self, i: usize, sig: i32) {
        let pid = self.pid(i);
        if self
            .pids
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(&pid)
        {
            // SAFETY: kill(2) on our own child, not yet reaped.
            unsafe { libc::kill(pid as i32, sig) };
        }
    }

    /// Whether process `i` is still running (reaps it if it has ended).
    pub fn running(&mut self, i: usize) -> bool {
        let child = &mut self.children[i].1;
        let pid = child.id();
        let alive = matches!(child.try_wait(), Ok(None));
        if !alive {
            self.pids
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .retain(|&p| p != pid);
        }
        alive
    }

    /// Waits for process `i`; fails the test if the watchdog had to kill it.
    pub fn wait(&mut self, i: usize) -> ExitStatus {
        let (label, child) = &mut self.children[i];
        let status = child.wait().expect("wait for a child");
        let pid = child.id();
        self.pids
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .retain(|&p| p != pid);
        assert!(
            !self.fired.load(Ordering::Relaxed),
            "watchdog fired: {label} of run {} hung (logs in {})",
            self.id,
            self.dir.display()
        );
        status
    }

    /// Waits for process `i` and asserts that it succeeded.
    pub fn wait_ok(&mut self, i: usize) {
        let status = self.wait(i);
        let label = &self.children[i].0;
        assert!(
            status.success(),
            "{label} failed ({status}); see {}",
            self.dir.join(format!("{label}.log")).display()
        );
    }

    /// Runs `skyclock-ctl` with `args` to completion and returns its stdout and success.
    pub fn ctl(&self, args: &[&str]) -> (String, bool) {
        let out = Command::new(self.bin.join("skyclock-ctl"))
            .args(args)
            .output()
            .expect("run skyclock-ctl");
        (
            String::from_utf8_lossy(&out.stdout).into_owned(),
            out.status.success(),
        )
    }

    /// The run's services and nodes still present (`skyclock-ctl check`).
    pub fn leftovers(&self) -> Vec<String> {
        let links = self.links.join(",");
        let (out, ok) = self.ctl(&["check", "--run-id", &self.id, "--links", &links]);
        let left: Vec<String> = out
            .lines()
            .filter(|l| l.starts_with("left:"))
            .map(str::to_owned)
            .collect();
        // A check that failed without naming anything did not check: never read that as clean.
        assert!(ok || !left.is_empty(), "skyclock-ctl check failed: {out}");
        left
    }

    /// Polls `cond` every 50 ms until it holds. Fails if one of the processes in `needed` has
    /// stopped meanwhile (also when the watchdog killed it), so that the wait is bounded.
    pub fn wait_until(
        &mut self,
        needed: &[(usize, &str)],
        what: &str,
        mut cond: impl FnMut() -> bool,
    ) {
        loop {
            if cond() {
                return;
            }
            for &(i, label) in needed {
                assert!(
                    self.running(i),
                    "{label} stopped while waiting for {what} (run {}, logs in {})",
                    self.id,
                    self.dir.display()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Kills and reaps every process still running, then removes the run's iceoryx2
    /// resources.
    pub fn cleanup(&mut self) {
        for (_, c) in &mut self.children {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
        self.pids.lock().unwrap_or_else(|e| e.into_inner()).clear();
        let links = self.links.join(",");
        let _ = self.ctl(&["cleanup", "--run-id", &self.id, "--links", &links]);
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        self.cleanup();
        self.done.store(true, Ordering::Relaxed);
    }
}

/// The arguments of a standard link for tests: New York to 0:3 near closest approach of the
/// realistic profile, 2e6 pairs/s, as fast as possible, a generous backpressure deadline so
/// that a loaded machine loses nothing.
pub struct LinkArgs {
    /// Link id.
    pub link: String,
    /// Duration, s.
    pub duration_s: f64,
    /// Seed.
    pub seed: u64,
}

impl LinkArgs {
    /// The link's `ID=A~B`: New York to 0:3 under the id.
    pub fn spec(&self) -> String {
        format!("{}=New York~0:3", self.link)
    }

    /// The source arguments of `party` in `run`.
    pub fn source(&self, run: &Run, party: &str) -> Vec<String> {
        let mut a: Vec<String> = [
            "--run-id",
            &run.id,
            "--link",
            &self.spec(),
            "--party",
            party,
            "--duration-s",
            &self.duration_s.to_string(),
            "--seed",
            &self.seed.to_string(),
            "--rate-hz",
            "2e6",
            "--speed",
            "max",
            "--backpressure-deadline-ms",
            "20000",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let log = run.dir.join(format!("published-{party}.csv"));
        a.extend(["--publish-log".into(), log.display().to_string()]);
        if party == "b" {
            let t = run.dir.join("truth.csv");
            a.extend(["--truth-csv".into(), t.display().to_string()]);
        }
        a
    }

    /// The geometry arguments in `run`.
    pub fn geometry(&self, run: &Run) -> Vec<String> {
        vec![
            "--run-id".into(),
            run.id.clone(),
            "--link".into(),
            self.spec(),
            "--duration-s".into(),
            self.duration_s.to_string(),
            "--speed".into(),
            "max".into(),
        ]
    }

    /// The correlator arguments in `run`, writing into `out` (a directory).
    pub fn correlator(&self, run: &Run, out: &Path) -> Vec<String> {
        vec![
            "--run-id".into(),
            run.id.clone(),
            "--links".into(),
            self.link.clone(),
            "--out-dir".into(),
            out.display().to_string(),
            "--report".into(),
            out.join("report.json").display().to_string(),
            "--exit-when-idle".into(),
        ]
    }
}

/// Replaces the value of `flag` in `args`, or appends the pair.
pub fn set_arg(args: &mut Vec<String>, flag: &str, value: &str) {
    match args.iter().position(|a| a == flag) {
        Some(i) => args[i + 1] = value.to_owned(),
        None => args.extend([flag.to_owned(), value.to_owned()]),
    }
}

/// Reads a CSV with a header into rows of named fields.
pub fn read_csv(path: &Path) -> Vec<BTreeMap<String, String>> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

/// Reads a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}

/// The truth at `t` (ps of B's clock) from B's truth CSV rows `(b_time_ps, delta_ps)`,
/// interpolated linearly.
pub fn truth_at(truth: &[(u64, f64)], t: u64) -> f64 {
    let i = truth.partition_point(|&(x, _)| x < t);
    match (i.checked_sub(1).map(|j| truth[j]), truth.get(i)) {
        (Some((t0, d0)), Some(&(t1, d1))) if t1 > t0 => {
            d0 + (d1 - d0) * (t - t0) as f64 / (t1 - t0) as f64
        }
        (_, Some(&(_, d))) | (Some((_, d)), None) => d,
        (None, None) => panic!("empty truth"),
    }
}

/// B's truth CSV of `run` (written by [`LinkArgs::source`]) as `(b_time_ps, delta_ps)` rows.
pub fn truth(run: &Run) -> Vec<(u64, f64)> {
    read_csv(&run.dir.join("truth.csv"))
        .iter()
        .map(|r| {
            (
                r["b_time_ps"].parse().unwrap(),
                r["delta_ps"].parse().unwrap(),
            )
        })
        .collect()
}

/// Checks the locked estimates of the estimates CSV at `path` against the run's `truth`: at
/// least `min_locked` of them, none beyond 5 sigma, and at least 95 % within 3 sigma.
pub fn assert_locked_within_sigmas(path: &Path, truth: &[(u64, f64)], min_locked: usize) {
    let est = read_csv(path);
    let locked: Vec<_> = est.iter().filter(|r| r["status"] == "locked").collect();
    assert!(
        locked.len() >= min_locked,
        "{} locked of {}",
        locked.len(),
        est.len()
    );
    let mut within = 0;
    for r in &locked {
        let t: u64 = r["reference_time_ps"].parse().unwrap();
        let d: f64 = r["delta_ps"].parse().unwrap();
        let s: f64 = r["sigma_ps"].parse().unwrap();
        let tr = truth_at(truth, t);
        assert!(
            (d - tr).abs() <= 5.0 * s,
            "delta {d} vs truth {tr}, sigma {s}"
        );
        within += usize::from((d - tr).abs() <= 3.0 * s);
    }
    assert!(
        within as f64 >= 0.95 * locked.len() as f64,
        "{within} of {} within 3 sigma",
        locked.len()
    );
}
