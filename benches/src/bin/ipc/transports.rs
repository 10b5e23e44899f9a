//! The five transports, each as a consumer (which measures) and a producer (which paces).
//!
//! Every run is lockstep: the producer fills a batch, stamps the send time on
//! `CLOCK_MONOTONIC` just before the send call, sends, and waits for the consumer's
//! acknowledgement, then pauses for the gap. The consumer stamps the receive time as soon as
//! the receive call returns (for sockets: with the last byte read), then reads every
//! timestamp (checksum, timed separately), verifies it, and acknowledges. So a latency is
//! never inflated by queueing behind the previous batch.

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use skyclock_wire::ports::{
    batch_publisher, batch_subscriber, create_node, open_batch_service, open_wakeup_service,
    DiscardCounter, Ipc,
};
use skyclock_wire::qos::{EventQos, PubSubQos, BACKPRESSURE_DEADLINE};
use skyclock_wire::{names, BatchHeader, Channel, LinkId, Party, RunId};

use crate::common::{fill, now_ns, timestamp, Deadline, Measured, Pacing};
use crate::peer::Peer;

/// Spin iterations between two deadline checks in busy-poll loops.
const SPINS_PER_CHECK: u32 = 4096;
/// How long the producer waits for the first acknowledgement before it sends the first batch
/// again (the first batch can race the connection set-up).
const FIRST_ACK_RETRY: Duration = Duration::from_millis(200);
/// How often the producer sends the first batch before it gives up.
const FIRST_ACK_ATTEMPTS: u32 = 25;

/// The services of one iceoryx2 run: the batch stream (with its wake-up event of the same
/// name) and the acknowledgement event, under the run's namespace.
struct IoxNames {
    run: RunId,
    link: LinkId,
    batch: String,
    ack: String,
}

fn iox_names(run: &RunId) -> Result<IoxNames> {
    let link = LinkId::new("ipc-bench")?;
    let batch = names::batch(run, &link, Party::A, Channel::Local)?;
    let ack = format!("{batch}/ack");
    Ok(IoxNames {
        run: *run,
        link,
        batch,
        ack,
    })
}

/// The bench's QoS: the batch QoS with one subscriber and a buffer of 2 (lockstep needs 1),
/// sized to the batch: 1 x (2 + 2) + 0 + 2 = 6 slots, 48 MiB per publisher at 1 048 576.
pub fn bench_qos(size: usize) -> PubSubQos {
    PubSubQos::BATCH
        .max_slice_len(size)
        .max_subscribers(1)
        .max_publishers(1)
        .subscriber_buffer(2)
}

/// Consumer of the iceoryx2 transports: zero-copy receive, woken by a WaitSet (`waitset`) or
/// busy-polling.
pub fn iox_consume(
    run: &RunId,
    p: &Pacing,
    waitset: bool,
    peer_args: &[String],
) -> Result<Measured> {
    let n = iox_names(run)?;
    let qos = bench_qos(p.size);
    let node = create_node(
        &format!("ipc-bench-consumer-{run}"),
        SignalHandlingMode::Disabled,
    )?;
    let service = open_batch_service(&node, &n.batch, &qos)?;
    let wakeup = open_wakeup_service(&node, &n.batch, &EventQos::WAKEUP)?;
    let ack_service = open_wakeup_service(&node, &n.ack, &EventQos::WAKEUP)?;
    let subscriber = batch_subscriber(&service, &qos)?;
    let listener = wakeup
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("creating the listener: {e:?}"))?;
    let ack = ack_service
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("creating the ack notifier: {e:?}"))?;
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| anyhow!("creating the WaitSet: {e:?}"))?;
    let guard = ws
        .attach_notification(&listener)
        .map_err(|e| anyhow!("attaching the listener: {e:?}"))?;

    let peer = Peer::spawn(peer_args)?;
    let mut m = Measured::new()?;
    let mut next = 0;
    while next < p.total() {
        let deadline = Deadline::after(p.timeout);
        let mut handle = |sample: iceoryx2::sample::Sample<Ipc, [u64], BatchHeader>,
                          recv_ns: u64|
         -> Result<()> {
            let h = *sample.user_header();
            if h.sequence == next {
                m.record(p, h.sequence, h.publish_time_ns, recv_ns, sample.payload());
                next += 1;
            }
            drop(sample);
            ack.notify().map_err(|e| anyhow!("acknowledging: {e:?}"))?;
            Ok(())
        };
        if waitset {
            let mut failure = None;
            ws.wait_and_process_once_with_timeout(
                |id| {
                    if !id.has_event_from(&guard) {
                        return CallbackProgression::Continue;
                    }
                    let drained = listener.try_wait(|_| {});
                    if let Err(e) = drained {
                        failure = Some(anyhow!("draining the listener: {e:?}"));
                        return CallbackProgression::Stop;
                    }
                    loop {
                        match subscriber.receive() {
                            Ok(Some(sample)) => {
                                let recv_ns = now_ns();
                                if let Err(e) = handle(sample, recv_ns) {
                                    failure = Some(e);
                                    return CallbackProgression::Stop;
                                }
                            }
                            Ok(None) => break,
                            Err(e) => {
                                failure = Some(anyhow!("receiving: {e:?}"));
                                return CallbackProgression::Stop;
                            }
                        }
                    }
                    CallbackProgression::Continue
                },
                p.timeout,
            )
            .map_err(|e| anyhow!("waiting in the WaitSet: {e:?}"))?;
            if let Some(e) = failure {
                return Err(e);
            }
            deadline.check("waiting for an iceoryx2 batch (WaitSet)")?;
        } else {
            let mut spins = 0u32;
            loop {
                if let Some(sample) = subscriber
                    .receive()
                    .map_err(|e| anyhow!("receiving: {e:?}"))?
                {
                    let recv_ns = now_ns();
                    handle(sample, recv_ns)?;
                    break;
                }
                spins += 1;
                if spins == SPINS_PER_CHECK {
                    spins = 0;
                    deadline.check("busy-polling for an iceoryx2 batch")?;
                }
                std::hint::spin_loop();
            }
        }
    }
    peer.finish(p.timeout)?;
    Ok(m)
}

/// Waits, asleep, for the consumer's acknowledgement. The producer never spins, in either
/// mode: "busy-poll" is the receiving side's choice, and on a 2-core machine a second spinner
/// would take the core the consumer needs.
fn wait_ack(listener: &Listener<Ipc>, timeout: Duration) -> Result<bool> {
    let got = listener
        .timed_wait(|_| {}, timeout)
        .map_err(|e| anyhow!("waiting for the ack: {e:?}"))?;
    Ok(got > 0)
}

/// Producer of the iceoryx2 transports: loans each batch in shared memory, writes it in
/// place, stamps, sends, and (with `waitset`) notifies the wake-up event.
pub fn iox_produce(run: &RunId, p: &Pacing, waitset: bool) -> Result<()> {
    let n = iox_names(run)?;
    let qos = bench_qos(p.size);
    let node = create_node(
        &format!("ipc-bench-producer-{run}"),
        SignalHandlingMode::Disabled,
    )?;
    let service = open_batch_service(&node, &n.batch, &qos)?;
    let wakeup = open_wakeup_service(&node, &n.batch, &EventQos::WAKEUP)?;
    let ack_service = open_wakeup_service(&node, &n.ack, &EventQos::WAKEUP)?;
    let discards = DiscardCounter::default();
    let publisher = batch_publisher(&service, &qos, BACKPRESSURE_DEADLINE, &discards)?;
    let notifier = wakeup
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("creating the notifier: {e:?}"))?;
    let ack = ack_service
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("creating the ack listener: {e:?}"))?;
    let deadline = Deadline::after(p.timeout);
    while service.dynamic_config().number_of_subscribers() < 1 {
        deadline.check("waiting for the subscriber")?;
        std::thread::sleep(Duration::from_millis(1));
    }
    let epoch = now_ns();
    for seq in 0..p.total() {
        let mut attempts = 0;
        loop {
            let mut sample = publisher
                .loan_slice_uninit(p.size)
                .map_err(|e| anyhow!("loaning {} timestamps: {e:?}", p.size))?;
            for (i, slot) in sample.payload_mut().iter_mut().enumerate() {
                slot.write(timestamp(seq, i));
            }
            // SAFETY: the loop above wrote every element of the slice.
            let mut sample = unsafe { sample.assume_init() };
            *sample.user_header_mut() = BatchHeader {
                run_id: n.run,
                link_id: n.link,
                epoch,
                sequence: seq,
                first_ps: timestamp(seq, 0),
                last_ps: timestamp(seq, p.size - 1),
                end_ps: timestamp(seq, p.size - 1) + 1,
                count: p.size as u64,
                publish_time_ns: 0,
                party: Party::A.code(),
                channel: Channel::Local.code(),
                reserved_0: [0; 6],
            };
            sample.user_header_mut().publish_time_ns = now_ns();
            sample.send().map_err(|e| anyhow!("sending: {e:?}"))?;
            if waitset {
                notifier.notify().map_err(|e| anyhow!("notifying: {e:?}"))?;
            }
            let patience = if seq == 0 { FIRST_ACK_RETRY } else { p.timeout };
            if wait_ack(&ack, patience)? {
                break;
            }
            attempts += 1;
            if seq > 0 || attempts == FIRST_ACK_ATTEMPTS {
                bail!("no acknowledgement of batch {seq}");
            }
        }
        std::thread::sleep(p.gap);
    }
    if discards.get() > 0 {
        bail!("{} batches discarded under backpressure", discards.get());
    }
    Ok(())
}

/// Words of the socket framing before the payload: sequence, send time (ns), count.
const FRAME_WORDS: usize = 3;

fn as_bytes_mut(words: &mut [u64]) -> &mut [u8] {
    // SAFETY: u64 has no invalid bit patterns and a stricter alignment than u8; the byte view
    // covers exactly the same memory and borrows it mutably.
    unsafe { std::slice::from_raw_parts_mut(words.as_mut_ptr().cast::<u8>(), words.len() * 8) }
}

fn as_bytes(words: &[u64]) -> &[u8] {
    // SAFETY: as in `as_bytes_mut`, read-only.
    unsafe { std::slice::from_raw_parts(words.as_ptr().cast::<u8>(), words.len() * 8) }
}

/// Reads exactly `buf.len()` bytes from a non-blocking socket, spinning on `WouldBlock`.
fn read_exact_spin(stream: &mut UnixStream, mut buf: &mut [u8], deadline: &Deadline) -> Result<()> {
    let mut spins = 0u32;
    while !buf.is_empty() {
        match stream.read(buf) {
            Ok(0) => bail!("the peer closed the socket"),
            Ok(k) => buf = &mut buf[k..],
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                spins += 1;
                if spins == SPINS_PER_CHECK {
                    spins = 0;
                    deadline.check("busy-polling the socket")?;
                }
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => deadline.check("reading the socket")?,
            Err(e) => return Err(e).context("reading the socket"),
        }
    }
    Ok(())
}

/// Removes the socket file when the run ends, however it ends.
struct SocketFile(PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Consumer of the Unix-socket transports: blocking reads, or non-blocking reads with a busy
/// poll (`busy`), into one preallocated buffer.
pub fn uds_consume(path: &Path, p: &Pacing, busy: bool, peer_args: &[String]) -> Result<Measured> {
    let _ = std::fs::remove_file(path);
    let server = UnixListener::bind(path).with_context(|| format!("binding {}", path.display()))?;
    let _file = SocketFile(path.to_owned());
    server.set_nonblocking(true)?;
    let peer = Peer::spawn(peer_args)?;
    let deadline = Deadline::after(p.timeout);
    let mut stream = loop {
        match server.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                deadline.check("waiting for the peer to connect")?;
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(e).context("accepting the peer"),
        }
    };
    stream.set_nonblocking(busy)?;
    if !busy {
        stream.set_read_timeout(Some(p.timeout))?;
    }
    let mut buf = vec![0u64; FRAME_WORDS + p.size];
    let mut m = Measured::new()?;
    for _ in 0..p.total() {
        let deadline = Deadline::after(p.timeout);
        if busy {
            read_exact_spin(&mut stream, as_bytes_mut(&mut buf), &deadline)?;
        } else {
            stream
                .read_exact(as_bytes_mut(&mut buf))
                .context("reading a batch (blocking)")?;
        }
        let recv_ns = now_ns();
        let (seq, send_ns, count) = (buf[0], buf[1], buf[2] as usize);
        m.record(
            p,
            seq,
            send_ns,
            recv_ns,
            &buf[FRAME_WORDS..FRAME_WORDS + count.min(p.size)],
        );
        loop {
            match stream.write(&[1]) {
                Ok(1) => break,
                Ok(_) => bail!("the ack was not written"),
                Err(e)
                    if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted =>
                {
                    deadline.check("acknowledging")?;
                }
                Err(e) => return Err(e).context("acknowledging"),
            }
        }
    }
    peer.finish(p.timeout)?;
    Ok(m)
}

/// Producer of the Unix-socket transports: fills a local buffer, stamps, and writes the
/// frame with blocking writes (the kernel copies it); waits, asleep, for the one-byte ack
/// (see [`wait_ack`] for why the producer never spins).
pub fn uds_produce(path: &Path, p: &Pacing) -> Result<()> {
    let deadline = Deadline::after(p.timeout);
    let mut stream = loop {
        match UnixStream::connect(path) {
            Ok(s) => break s,
            Err(_) => {
                deadline.check("connecting to the consumer")?;
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    };
    stream.set_read_timeout(Some(p.timeout))?;
    let mut buf = vec![0u64; FRAME_WORDS + p.size];
    for seq in 0..p.total() {
        fill(seq, &mut buf[FRAME_WORDS..]);
        buf[0] = seq;
        buf[2] = p.size as u64;
        buf[1] = now_ns();
        stream
            .write_all(as_bytes(&buf))
            .context("writing a batch")?;
        let mut ack = [0u8; 1];
        stream.read_exact(&mut ack).context("reading the ack")?;
        std::thread::sleep(p.gap);
    }
    Ok(())
}

/// A batch moved through the crossbeam channel: ownership moves, the data is not copied.
struct Batch {
    seq: u64,
    send_ns: u64,
    data: Vec<u64>,
}

/// The crossbeam transport, producer and consumer as two threads of this process; blocking
/// receives. The consumer returns each buffer as the acknowledgement, so no batch allocates.
pub fn crossbeam_run(p: &Pacing) -> Result<Measured> {
    let (tx, rx) = crossbeam::channel::bounded::<Batch>(1);
    let (ack_tx, ack_rx) = crossbeam::channel::bounded::<Vec<u64>>(1);
    let pacing = *p;
    let producer = std::thread::spawn(move || -> Result<()> {
        let mut data = vec![0u64; pacing.size];
        for seq in 0..pacing.total() {
            fill(seq, &mut data);
            let send_ns = now_ns();
            tx.send(Batch { seq, send_ns, data })
                .map_err(|_| anyhow!("the consumer hung up"))?;
            data = ack_rx
                .recv_timeout(pacing.timeout)
                .context("waiting for the ack")?;
            std::thread::sleep(pacing.gap);
        }
        Ok(())
    });
    let mut m = Measured::new()?;
    for _ in 0..p.total() {
        let b = rx.recv_timeout(p.timeout).context("receiving a batch")?;
        let recv_ns = now_ns();
        m.record(p, b.seq, b.send_ns, recv_ns, &b.data);
        ack_tx
            .send(b.data)
            .map_err(|_| anyhow!("the producer hung up"))?;
    }
    producer
        .join()
        .map_err(|_| anyhow!("the producer thread panicked"))??;
    Ok(m)
}
