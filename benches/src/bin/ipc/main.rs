//! IPC one-way batch latency: iceoryx2 zero-copy (WaitSet and busy-poll), a Unix domain
//! socket (blocking and busy-poll reads) and a crossbeam channel, for batches of u64
//! timestamps. Run it with `scripts/bench ipc --json PATH`; see `--help` for every knob.
//!
//! The two-process transports spawn this binary as the producer (hidden `peer`
//! subcommand); the peer dies with the bench, every wait has a deadline, and every run has
//! its own iceoryx2 namespace (`skyclock/ipc-<pid>-<k>/...`) and socket file, removed at the
//! end.

mod common;
mod peer;
mod report;
mod transports;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use skyclock_wire::RunId;

use crate::common::{install_stop_handler, Measured, Pacing};
use crate::report::{Cell, Report};

/// Batches above this size use `--large-samples` instead of `--samples`.
const LARGE_BATCH: usize = 65_536;

/// One-way publish-to-receive latency of timestamp batches over five transports.
#[derive(Parser)]
#[command(name = "skyclock-ipc-bench", args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    peer: Option<PeerCmd>,
    #[command(flatten)]
    bench: BenchArgs,
}

#[derive(Subcommand)]
enum PeerCmd {
    /// Internal: the producer side of one two-process run.
    #[command(hide = true)]
    Peer(PeerArgs),
    /// Remove the stale iceoryx2 resources of dead processes (after a `kill -9` of the bench)
    /// and exit.
    Cleanup,
}

/// A transport under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// iceoryx2 zero-copy; the publisher notifies an event, the subscriber sleeps in a WaitSet.
    #[value(name = "iceoryx2_waitset")]
    Iceoryx2Waitset,
    /// iceoryx2 zero-copy; the subscriber busy-polls `receive`.
    #[value(name = "iceoryx2_busy_poll")]
    Iceoryx2BusyPoll,
    /// Unix domain stream socket, blocking reads.
    #[value(name = "uds")]
    Uds,
    /// Unix domain stream socket, non-blocking reads in a busy poll.
    #[value(name = "uds_busy_poll")]
    UdsBusyPoll,
    /// crossbeam bounded channel between two threads of one process, blocking receive.
    #[value(name = "crossbeam")]
    Crossbeam,
}

impl Transport {
    /// Every transport, in report order.
    pub const ALL: [Transport; 5] = [
        Transport::Iceoryx2Waitset,
        Transport::Iceoryx2BusyPoll,
        Transport::Uds,
        Transport::UdsBusyPoll,
        Transport::Crossbeam,
    ];

    /// The key in the JSON report and the .hgrm file names.
    pub fn key(self) -> &'static str {
        match self {
            Transport::Iceoryx2Waitset => "iceoryx2_waitset",
            Transport::Iceoryx2BusyPoll => "iceoryx2_busy_poll",
            Transport::Uds => "uds",
            Transport::UdsBusyPoll => "uds_busy_poll",
            Transport::Crossbeam => "crossbeam",
        }
    }
}

#[derive(Args)]
struct BenchArgs {
    /// Batch sizes, in timestamps (u64) per batch, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1024,65536,1048576")]
    sizes: Vec<usize>,
    /// Transports to measure, comma-separated (default: all five).
    #[arg(long, value_enum, value_delimiter = ',')]
    transports: Vec<Transport>,
    /// Batches recorded per transport for sizes up to 65536 timestamps.
    #[arg(long, default_value_t = 10_000)]
    samples: u64,
    /// Batches recorded per transport for sizes above 65536 timestamps (each takes
    /// milliseconds).
    #[arg(long, default_value_t = 1_000)]
    large_samples: u64,
    /// Batches sent before the recorded ones, per run, not recorded (connections, page
    /// faults, caches).
    #[arg(long, default_value_t = 200)]
    warmup: u64,
    /// Pause of the producer after each acknowledged batch, in microseconds, so that a
    /// sleeping consumer is really asleep when the next batch arrives.
    #[arg(long, default_value_t = 200)]
    gap_us: u64,
    /// Limit of every single wait, in seconds; a hang beyond it fails the run and kills the
    /// peer.
    #[arg(long, default_value_t = 20.0)]
    timeout_s: f64,
    /// Where to write the JSON report.
    #[arg(long, default_value = "out/bench-ipc.json")]
    json: PathBuf,
    /// Directory for the .hgrm files and the PNG plot (default: `ipc` next to the JSON).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// The command line to record in the report (default: this process's arguments).
    #[arg(long)]
    command: Option<String>,
    /// Skip the PNG plot.
    #[arg(long)]
    no_plot: bool,
}

#[derive(Args)]
struct PeerArgs {
    #[arg(long, value_enum)]
    transport: Transport,
    #[arg(long)]
    size: usize,
    #[arg(long)]
    warmup: u64,
    #[arg(long)]
    samples: u64,
    #[arg(long)]
    gap_us: u64,
    #[arg(long)]
    timeout_s: f64,
    /// The run id (iceoryx2 namespace).
    #[arg(long)]
    run: String,
    /// The socket path (socket transports).
    #[arg(long)]
    socket: Option<PathBuf>,
}

fn pacing_args(t: Transport, p: &Pacing, run: &RunId, socket: &std::path::Path) -> Vec<String> {
    vec![
        "peer".into(),
        "--transport".into(),
        t.key().into(),
        "--size".into(),
        p.size.to_string(),
        "--warmup".into(),
        p.warmup.to_string(),
        "--samples".into(),
        p.samples.to_string(),
        "--gap-us".into(),
        p.gap.as_micros().to_string(),
        "--timeout-s".into(),
        p.timeout.as_secs_f64().to_string(),
        "--run".into(),
        run.to_string(),
        "--socket".into(),
        socket.display().to_string(),
    ]
}

/// One measured run of transport `t` at pacing `p`, with its own namespace `run`.
fn run_one(t: Transport, p: &Pacing, run: &RunId) -> Result<Measured> {
    let socket = std::env::temp_dir().join(format!("skyclock-{run}.sock"));
    let args = pacing_args(t, p, run, &socket);
    match t {
        Transport::Iceoryx2Waitset => transports::iox_consume(run, p, true, &args),
        Transport::Iceoryx2BusyPoll => transports::iox_consume(run, p, false, &args),
        Transport::Uds => transports::uds_consume(&socket, p, false, &args),
        Transport::UdsBusyPoll => transports::uds_consume(&socket, p, true, &args),
        Transport::Crossbeam => transports::crossbeam_run(p),
    }
}

fn peer_main(a: PeerArgs) -> Result<()> {
    common::die_with_parent();
    let p = Pacing {
        size: a.size,
        warmup: a.warmup,
        samples: a.samples,
        gap: Duration::from_micros(a.gap_us),
        timeout: Duration::from_secs_f64(a.timeout_s),
    };
    let run = RunId::new(&a.run)?;
    let socket = a.socket.unwrap_or_default();
    match a.transport {
        Transport::Iceoryx2Waitset => transports::iox_produce(&run, &p, true),
        Transport::Iceoryx2BusyPoll => transports::iox_produce(&run, &p, false),
        Transport::Uds | Transport::UdsBusyPoll => transports::uds_produce(&socket, &p),
        Transport::Crossbeam => bail!("crossbeam runs within one process"),
    }
}

fn bench_main(a: BenchArgs) -> Result<()> {
    if a.sizes.is_empty() || a.sizes.contains(&0) {
        bail!("--sizes must list positive batch sizes");
    }
    if a.samples == 0 || a.large_samples == 0 {
        bail!("--samples and --large-samples must be positive");
    }
    let transports = if a.transports.is_empty() {
        Transport::ALL.to_vec()
    } else {
        a.transports.clone()
    };
    let out_dir = a.out_dir.clone().unwrap_or_else(|| {
        a.json
            .parent()
            .map(|d| d.join("ipc"))
            .unwrap_or_else(|| PathBuf::from("ipc"))
    });
    let command = a
        .command
        .clone()
        .unwrap_or_else(|| std::env::args().collect::<Vec<_>>().join(" "));
    // Resources of earlier, killed runs (ours or anyone's dead nodes) go first.
    skyclock_wire::ports::remove_dead_nodes()?;

    let mut report = Report::new(command, &a.sizes, &transports);
    let mut k = 0;
    let result = (|| -> Result<()> {
        for &size in &a.sizes {
            let samples = if size > LARGE_BATCH {
                a.large_samples
            } else {
                a.samples
            };
            let p = Pacing {
                size,
                warmup: a.warmup,
                samples,
                gap: Duration::from_micros(a.gap_us),
                timeout: Duration::from_secs_f64(a.timeout_s),
            };
            for &t in &transports {
                let run = RunId::new(&format!("ipc-{}-{k}", std::process::id()))?;
                k += 1;
                eprintln!("==> {size} timestamps, {}: {samples} batches", t.key());
                let m = run_one(t, &p, &run)?;
                if m.bad_checksums > 0 {
                    bail!(
                        "{} of {size}: {} batches had a wrong checksum",
                        t.key(),
                        m.bad_checksums
                    );
                }
                let cell = Cell::from(&m);
                eprintln!(
                    "    p50 {:>10.2} us  p99 {:>10.2} us  p99.9 {:>10.2} us  (checksum p50 {:.2} us)",
                    cell.p50_ns as f64 / 1e3,
                    cell.p99_ns as f64 / 1e3,
                    cell.p999_ns as f64 / 1e3,
                    m.checksum.value_at_quantile(0.5) as f64 / 1e3
                );
                report.add(size, t, m);
            }
        }
        Ok(())
    })();
    // Whatever happened, no peer's iceoryx2 resources outlive the bench.
    skyclock_wire::ports::remove_dead_nodes()?;
    result?;
    report.write(&a.json, &out_dir, !a.no_plot)?;
    report.print_ratios();
    Ok(())
}

fn main() -> Result<()> {
    install_stop_handler();
    // Without a config file iceoryx2 warns once per process; the defaults are what we want.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    match cli.peer {
        Some(PeerCmd::Peer(a)) => peer_main(a),
        Some(PeerCmd::Cleanup) => {
            let n = skyclock_wire::ports::remove_dead_nodes()?;
            eprintln!("removed the resources of {n} dead iceoryx2 nodes");
            Ok(())
        }
        None => bench_main(cli.bench),
    }
}
