//! What the CLI tests share: running the real `skyclock` binary under a watchdog.

use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Longest any one command may take before the test fails (not a speed assertion: a hang guard).
pub const WATCHDOG: Duration = Duration::from_secs(300);

/// Runs `skyclock ARGS`, draining its output as it runs; fails the test if it outlives the
/// watchdog.
pub fn skyclock(args: &[&str]) -> Output {
    use std::io::Read;
    let mut child = Command::new(env!("CARGO_BIN_EXE_skyclock"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn skyclock");
    // Drain both pipes while the child runs, so a large output can never block it.
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            v
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if start.elapsed() > WATCHDOG {
            let _ = child.kill();
            panic!("skyclock {args:?} did not finish within the watchdog");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    Output {
        status,
        stdout: out.join().expect("stdout reader"),
        stderr: err.join().expect("stderr reader"),
    }
}
