//! `skyclock-tcp-reference`: the plain reference for the bridge's latency bench
//! (`scripts/bench bridge`): compact-encoded (or, with `--raw`, raw little-endian u64) Poisson
//! batches over one TCP socket, framed as `[u32 length, top bit set when raw][u64
//! CLOCK_REALTIME ns at the send][batch]`, decoded at the far end, with the one-way latency
//! (before the encoding to after the decoding) as an hdrhistogram.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use hdrhistogram::Histogram;
use rand::{Rng, SeedableRng};
use serde_json::json;
use skyclock_wire::clock::realtime_ns;

/// Compact batches over a plain TCP socket: the reference for the bridge's latency.
#[derive(Debug, Parser)]
#[command(name = "skyclock-tcp-reference", version)]
struct Args {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Debug, Subcommand)]
enum Mode {
    /// Sends compact-encoded Poisson batches.
    Send {
        /// Address to connect to, HOST:PORT (retried for 10 s).
        #[arg(long)]
        connect: String,
        /// Timestamps per batch.
        #[arg(long)]
        timestamps: usize,
        /// Rate of the Poisson stream, per s (sets the gaps, so the compact size).
        #[arg(long, default_value_t = 1e6)]
        rate_per_s: f64,
        /// Time between batches, ms.
        #[arg(long)]
        period_ms: f64,
        /// Batches to send.
        #[arg(long)]
        batches: u64,
        /// Send the raw timestamps (8 bytes each) instead of their compact encoding.
        #[arg(long)]
        raw: bool,
    },
    /// Receives, decodes and times them; prints a JSON summary at the end of the stream.
    Recv {
        /// Address to listen on, HOST:PORT.
        #[arg(long)]
        listen: String,
    },
}

fn main() -> Result<()> {
    match Args::parse().mode {
        Mode::Send {
            connect,
            timestamps,
            rate_per_s,
            period_ms,
            batches,
            raw,
        } => send(&connect, timestamps, rate_per_s, period_ms, batches, raw),
        Mode::Recv { listen } => recv(&listen),
    }
}

fn connect_retrying(addr: &str) -> Result<TcpStream> {
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        match TcpStream::connect(addr) {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() < until => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => return Err(e).with_context(|| format!("connect to {addr}")),
        }
    }
}

/// Top bit of a frame's length: the batch is raw.
const RAW_FLAG: u32 = 1 << 31;

fn send(addr: &str, n: usize, rate: f64, period_ms: f64, batches: u64, raw: bool) -> Result<()> {
    if n == 0 || !rate.is_finite() || rate <= 0.0 || !period_ms.is_finite() || period_ms <= 0.0 {
        bail!("--timestamps, --rate-per-s and --period-ms must be positive");
    }
    let mut stream = connect_retrying(addr)?;
    stream.set_nodelay(true)?;
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(1);
    let mean_gap_ps = 1e12 / rate;
    let mut t_ps = 0.0f64;
    let mut values = Vec::with_capacity(n);
    let start = Instant::now();
    for k in 0..batches {
        values.clear();
        for _ in 0..n {
            t_ps += -mean_gap_ps * (1.0 - rng.random::<f64>()).ln();
            values.push(t_ps as u64);
        }
        let due = start + Duration::from_secs_f64(k as f64 * period_ms / 1e3);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let stamp = realtime_ns();
        let (bytes, flag) = if raw {
            (
                values.iter().flat_map(|v| v.to_le_bytes()).collect(),
                RAW_FLAG,
            )
        } else {
            (skyclock_compact::encode(&values)?, 0)
        };
        let mut frame = Vec::with_capacity(12 + bytes.len());
        frame.extend_from_slice(&(bytes.len() as u32 | flag).to_le_bytes());
        frame.extend_from_slice(&stamp.to_le_bytes());
        frame.extend_from_slice(&bytes);
        stream.write_all(&frame)?;
    }
    Ok(())
}

fn recv(addr: &str) -> Result<()> {
    let listener = TcpListener::bind(addr).with_context(|| format!("listen on {addr}"))?;
    let (mut stream, _) = listener.accept()?;
    stream.set_nodelay(true)?;
    let mut hist = Histogram::<u64>::new_with_bounds(1, 1_000_000_000_000, 3)?;
    let (mut batches, mut timestamps, mut bytes_total) = (0u64, 0u64, 0u64);
    let mut head = [0u8; 12];
    let mut body = Vec::new();
    let mut out = Vec::new();
    loop {
        match stream.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(e.into()),
        }
        let word = u32::from_le_bytes(head[..4].try_into()?);
        let len = (word & !RAW_FLAG) as usize;
        let sent = u64::from_le_bytes(head[4..].try_into()?);
        body.resize(len, 0);
        stream.read_exact(&mut body)?;
        out.clear();
        if word & RAW_FLAG != 0 {
            out.extend(
                body.chunks_exact(8)
                    .map(|c| u64::from_le_bytes(c.try_into().unwrap())),
            );
        } else {
            skyclock_compact::decode(&body, &mut out)?;
        }
        hist.saturating_record(realtime_ns().saturating_sub(sent).max(1));
        batches += 1;
        timestamps += out.len() as u64;
        bytes_total += len as u64;
    }
    let q = |x: f64| hist.value_at_quantile(x);
    println!(
        "{}",
        json!({
            "batches": batches,
            "timestamps": timestamps,
            "bytes_per_timestamp": bytes_total as f64 / timestamps.max(1) as f64,
            "one_way_latency_ns": {"p50": q(0.5), "p99": q(0.99), "max": hist.max(), "count": hist.len()},
        })
    );
    Ok(())
}
