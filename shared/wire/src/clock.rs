//! The host clock that [`BatchHeader::publish_time_ns`](crate::BatchHeader::publish_time_ns) is
//! stamped with: `CLOCK_MONOTONIC`, which every process of one host shares, so a subscriber can
//! subtract a publisher's stamp from its own reading.

/// Now on `CLOCK_MONOTONIC`, ns.
///
/// ```
/// let a = skyclock_wire::clock::monotonic_ns();
/// assert!(skyclock_wire::clock::monotonic_ns() >= a);
/// ```
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// Now on `CLOCK_REALTIME`, ns since the Unix epoch: what hosts share when their clocks are
/// disciplined (and what network namespaces of one machine share exactly), as
/// [`CompactBatchHeader::published_realtime_ns`](crate::CompactBatchHeader::published_realtime_ns) is.
pub fn realtime_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC and CLOCK_REALTIME exist on
    // every Linux and cannot fail with a valid pointer.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
