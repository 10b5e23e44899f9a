//! What every transport shares: the cross-process clock, the batch contents and their
//! checksum, the stop flag, deadlines and the per-run results.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{bail, Result};
use hdrhistogram::Histogram;

/// Nanoseconds on `CLOCK_MONOTONIC`: one clock for every process of the host, so a send time
/// stamped in one process can be subtracted from a receive time in another. (`Instant` is
/// opaque and cannot cross processes.)
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Spacing of consecutive timestamps in a batch, ps (an odd number, so sums exercise every
/// bit).
const STEP_PS: u64 = 997;
/// Spacing of consecutive batches' first timestamps, ps.
const BATCH_SPACING_PS: u64 = 1_000_000_007;

/// The `i`-th timestamp of batch `seq`: sorted, distinct, and known to the consumer.
#[inline]
pub fn timestamp(seq: u64, i: usize) -> u64 {
    seq.wrapping_mul(BATCH_SPACING_PS)
        .wrapping_add((i as u64).wrapping_mul(STEP_PS))
}

/// Writes batch `seq` into `out`, element by element (in place, for shared memory).
#[inline]
pub fn fill(seq: u64, out: &mut [u64]) {
    for (i, v) in out.iter_mut().enumerate() {
        *v = timestamp(seq, i);
    }
}

/// The consumer's work: reads every timestamp of the batch (a wrapping sum).
#[inline]
pub fn checksum(batch: &[u64]) -> u64 {
    batch.iter().fold(0u64, |a, &v| a.wrapping_add(v))
}

/// The checksum batch `seq` of `n` timestamps must have, in closed form.
pub fn expected_checksum(seq: u64, n: usize) -> u64 {
    let n = n as u64;
    let pairs = if n.is_multiple_of(2) {
        (n / 2).wrapping_mul(n.wrapping_sub(1))
    } else {
        n.wrapping_mul(n.wrapping_sub(1) / 2)
    };
    n.wrapping_mul(seq.wrapping_mul(BATCH_SPACING_PS))
        .wrapping_add(STEP_PS.wrapping_mul(pairs))
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Installs SIGINT/SIGTERM handlers that raise the stop flag, so that every wait loop ends,
/// the peers are reaped and the iceoryx2 resources removed.
pub fn install_stop_handler() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// Whether a stop was requested.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Makes the calling (peer) process die with its parent, so no peer outlives the bench.
pub fn die_with_parent() {
    // SAFETY: plain prctl call with integer arguments.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
}

/// A deadline on `CLOCK_MONOTONIC`, checked by every wait loop.
#[derive(Clone, Copy, Debug)]
pub struct Deadline(u64);

impl Deadline {
    /// `d` from now.
    pub fn after(d: Duration) -> Deadline {
        Deadline(now_ns() + d.as_nanos() as u64)
    }

    /// Fails if the deadline has passed or a stop was requested; `what` names the wait.
    pub fn check(&self, what: &str) -> Result<()> {
        if stop_requested() {
            bail!("stopped by a signal while {what}");
        }
        if now_ns() > self.0 {
            bail!("timed out while {what}");
        }
        Ok(())
    }
}

/// How a measured run is paced, shared by the consumer and the producer.
#[derive(Clone, Copy, Debug)]
pub struct Pacing {
    /// Timestamps per batch.
    pub size: usize,
    /// Batches before the measured ones, not recorded.
    pub warmup: u64,
    /// Batches recorded.
    pub samples: u64,
    /// Pause of the producer after each acknowledged batch.
    pub gap: Duration,
    /// Limit of every single wait, and so of a hang.
    pub timeout: Duration,
}

impl Pacing {
    /// All batches sent, warm-up included.
    pub fn total(&self) -> u64 {
        self.warmup + self.samples
    }
}

/// What a consumer measured: one-way latency, checksum time, and checksum failures.
pub struct Measured {
    /// Publish (just before the send call) to receive (the receive call returned), ns.
    pub latency: Histogram<u64>,
    /// Time to read every timestamp of the batch after it was received, ns.
    pub checksum: Histogram<u64>,
    /// Batches whose checksum differed from the expected one.
    pub bad_checksums: u64,
}

/// Highest latency the histograms track, ns (60 s; anything above is clamped).
const HIST_MAX_NS: u64 = 60_000_000_000;

impl Measured {
    /// Empty histograms, 3 significant digits.
    pub fn new() -> Result<Measured> {
        Ok(Measured {
            latency: Histogram::new_with_bounds(1, HIST_MAX_NS, 3)?,
            checksum: Histogram::new_with_bounds(1, HIST_MAX_NS, 3)?,
            bad_checksums: 0,
        })
    }

    /// Records batch `seq` (skipped during warm-up): received at `recv_ns`, published at
    /// `send_ns`; then reads every timestamp, times that separately, and verifies the sum.
    pub fn record(&mut self, p: &Pacing, seq: u64, send_ns: u64, recv_ns: u64, batch: &[u64]) {
        let t0 = now_ns();
        let sum = checksum(batch);
        let t1 = now_ns();
        if seq < p.warmup {
            return;
        }
        self.latency
            .saturating_record(recv_ns.saturating_sub(send_ns).max(1));
        self.checksum.saturating_record((t1 - t0).max(1));
        if batch.len() != p.size || sum != expected_checksum(seq, p.size) {
            self.bad_checksums += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_checksum_matches_the_sum() {
        for (seq, n) in [
            (0, 0),
            (0, 1),
            (3, 1024),
            (77, 1001),
            (u64::MAX / 3, 65_536),
        ] {
            let mut v = vec![0; n];
            fill(seq, &mut v);
            assert_eq!(checksum(&v), expected_checksum(seq, n));
        }
    }
}
