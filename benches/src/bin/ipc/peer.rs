//! The peer process: the bench spawns its own binary as the producer of the two-process
//! transports, watches it with a deadline, and kills it if it hangs.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{bail, Context, Result};

use crate::common::{now_ns, Deadline};

/// A running peer; dropping it kills the process if it is still running.
pub struct Peer {
    child: Option<Child>,
    what: String,
}

impl Peer {
    /// Spawns this binary with `args` (the hidden `peer` subcommand).
    pub fn spawn(args: &[String]) -> Result<Peer> {
        let exe = std::env::current_exe().context("locating the bench binary")?;
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("spawning the peer {args:?}"))?;
        Ok(Peer {
            child: Some(child),
            what: args.join(" "),
        })
    }

    /// Waits up to `timeout` for the peer to exit successfully; kills it when it does not.
    pub fn finish(mut self, timeout: Duration) -> Result<()> {
        let Some(mut child) = self.child.take() else {
            return Ok(());
        };
        let deadline = Deadline::after(timeout);
        let start = now_ns();
        loop {
            if let Some(status) = child.try_wait()? {
                if !status.success() {
                    bail!("peer `{}` failed: {status}", self.what);
                }
                return Ok(());
            }
            if deadline.check("waiting for the peer to exit").is_err() {
                let _ = child.kill();
                let _ = child.wait();
                bail!(
                    "peer `{}` did not exit within {:.1} s; killed",
                    self.what,
                    (now_ns() - start) as f64 * 1e-9
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
