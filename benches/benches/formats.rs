//! File-format read throughput (issue 5), in events/s on one core:
//! - native, memory-mapped, warm: `Recording::open`, then for every timestamp chunk
//!   `Recording::timestamps` (which checks the chunk's CRC32, that its timestamps are sorted and
//!   that they match the chunk header) and the sum of every timestamp;
//! - native, memory-mapped, cold-ish: the same, after the file's pages were dropped from the
//!   page cache (`posix_fadvise(DONTNEED)`) and mapped afresh, so the reads go to the disk (of
//!   this VM; the host may still cache it);
//! - PTU T2 (generic records, 1 ps unit), memory-mapped, warm: `ptu::read`, which decodes every
//!   record into per-channel vectors, and the sum of every timestamp;
//! - the sum of an in-memory `Vec<u64>` of the same events: the memory-bandwidth ceiling.
//!
//! The files (4 channels of [`EVENTS_PER_CHANNEL`] tags, 512 MiB native in 65 536-tag chunks,
//! 257 MiB PTU) go to a temporary directory that is removed at the end. The page cache state is
//! measured with `mincore` before each kind of run and printed (`formats page cache: ...`).

use std::fs::File;
use std::num::NonZeroU32;
use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, SamplingMode, Throughput};
use memmap2::{Advice, Mmap, MmapOptions};
use skyclock_timetags::native::{self, ChunkKind, Recording, Recovery};
use skyclock_timetags::{ptu, TimeTags};

/// Tags per channel: 4 x 2^24 = 67 M events, 512 MiB of native timestamps.
const EVENTS_PER_CHANNEL: usize = 1 << 24;
/// Detector channels.
const CHANNELS: u8 = 4;
/// Mean gap between two tags of one channel, ps (0.5 us: 2 M tags/s per channel).
const MEAN_GAP_PS: u64 = 500_000;

/// A directory removed on drop, with the bench's files.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        if let Err(e) = std::fs::remove_dir_all(&self.0) {
            eprintln!("formats: could not remove {}: {e}", self.0.display());
        }
    }
}

/// Sorted per-channel times with exponential-like gaps from a xorshift generator.
fn workload() -> TimeTags {
    let mut state = 0x5EED_F0F0_1234_5678u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut tags = TimeTags::default();
    for channel in 0..CHANNELS {
        let mut t = 1_000_000u64 * u64::from(channel);
        let times = (0..EVENTS_PER_CHANNEL)
            .map(|_| {
                // Uniform in [0, 2 * mean): the mean rate without a logarithm per tag.
                t += next() % (2 * MEAN_GAP_PS);
                t
            })
            .collect();
        tags.channels.insert(channel, times);
    }
    tags
}

fn write_file(path: &Path, bytes: &[u8]) -> File {
    std::fs::write(path, bytes).expect("write the bench file");
    let file = File::open(path).expect("reopen the bench file");
    // Written back, so that DONTNEED can drop every page later.
    file.sync_all().expect("fsync the bench file");
    file
}

/// The fraction of the mapped file's pages in the page cache (`mincore`).
fn resident_fraction(map: &Mmap) -> f64 {
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) } as usize;
    let pages = map.len().div_ceil(page);
    let mut vec = vec![0u8; pages];
    // SAFETY: the mapping is page-aligned and `map.len()` bytes long; `vec` has one byte per
    // page of it.
    let rc = unsafe {
        libc::mincore(
            map.as_ptr() as *mut libc::c_void,
            map.len(),
            vec.as_mut_ptr(),
        )
    };
    assert_eq!(rc, 0, "mincore: {}", std::io::Error::last_os_error());
    vec.iter().filter(|&&v| v & 1 != 0).count() as f64 / pages as f64
}

/// Drops the file's clean pages from the page cache. Only pages no process maps are dropped.
fn drop_from_page_cache(file: &File) {
    use std::os::fd::AsRawFd;
    // SAFETY: a valid descriptor; the advice has no memory-safety effect.
    let rc = unsafe { libc::posix_fadvise(file.as_raw_fd(), 0, 0, libc::POSIX_FADV_DONTNEED) };
    assert_eq!(
        rc,
        0,
        "posix_fadvise: {}",
        std::io::Error::from_raw_os_error(rc)
    );
}

/// A read-only mapping of the whole file; `populate` pre-faults every page.
fn map(file: &File, populate: bool) -> Mmap {
    let mut options = MmapOptions::new();
    if populate {
        options.populate();
    }
    // SAFETY: the bench owns the file in its own temporary directory and never changes it
    // while mapped.
    unsafe { options.map(file) }.expect("mmap the bench file")
}

/// Native read: open, then every timestamp chunk checked (CRC, order, header) and summed.
fn read_native(data: &[u8]) -> (u64, usize) {
    let rec = Recording::open(data, Recovery::Strict).expect("a valid native file");
    let mut sum = 0u64;
    let mut events = 0;
    for (i, chunk) in rec.chunks.iter().enumerate() {
        if chunk.kind == ChunkKind::Timestamps {
            let times = rec.timestamps(i).expect("a valid chunk");
            events += times.len();
            sum = times.iter().fold(sum, |a, &t| a.wrapping_add(t));
        }
    }
    (sum, events)
}

/// PTU read: every record decoded, then every timestamp summed.
fn read_ptu(data: &[u8]) -> (u64, usize) {
    let tags = ptu::read(data).expect("a valid PTU file");
    let sum = tags
        .channels
        .values()
        .flatten()
        .fold(0u64, |a, &t| a.wrapping_add(t));
    (sum, tags.events())
}

fn sum_u64(v: &[u64]) -> u64 {
    v.iter().fold(0u64, |a, &t| a.wrapping_add(t))
}

fn bench_formats(c: &mut Criterion) {
    let dir = TempDir(
        std::env::temp_dir().join(format!("skyclock-bench-formats-{}", std::process::id())),
    );
    std::fs::create_dir_all(&dir.0).expect("create the bench directory");

    let tags = workload();
    let events = tags.events();
    let native_bytes = native::write(&tags).expect("native tags");
    let native_file = write_file(&dir.0.join("workload.skyc"), &native_bytes);
    drop(native_bytes);
    let ptu_bytes = ptu::write(&tags, NonZeroU32::MIN).expect("PTU tags");
    let ptu_file = write_file(&dir.0.join("workload.ptu"), &ptu_bytes);
    drop(ptu_bytes);
    // The ceiling's input: the same events, one flat vector.
    let flat: Vec<u64> = tags.channels.values().flatten().copied().collect();
    drop(tags);
    let expected = (sum_u64(&flat), events);

    let native_map = map(&native_file, true);
    let ptu_map = map(&ptu_file, true);
    assert_eq!(read_native(&native_map), expected, "native read");
    assert_eq!(read_ptu(&ptu_map), expected, "PTU read");
    let rec = Recording::open(&native_map, Recovery::Strict).expect("valid");
    let first = rec
        .chunks
        .iter()
        .position(|c| c.kind == ChunkKind::Timestamps)
        .expect("chunks");
    assert!(
        matches!(rec.timestamps(first), Ok(std::borrow::Cow::Borrowed(_))),
        "a mapped file's timestamps are borrowed, not copied"
    );
    let chunks = rec.chunks.len();
    drop(rec);
    eprintln!(
        "formats workload: {events} events on {CHANNELS} channels; native {} bytes in {chunks} \
         chunks, PTU {} bytes (generic T2, 1 ps unit); files in {}",
        native_map.len(),
        ptu_map.len(),
        dir.0.display()
    );
    eprintln!(
        "formats page cache: warm runs: native {:.1} % and PTU {:.1} % of pages resident \
         (mincore), mapped once with MAP_POPULATE",
        100.0 * resident_fraction(&native_map),
        100.0 * resident_fraction(&ptu_map)
    );

    let mut g = c.benchmark_group("formats");
    g.sample_size(10);
    g.sampling_mode(SamplingMode::Flat);
    g.measurement_time(Duration::from_secs(8));
    g.throughput(Throughput::Elements(events as u64));
    g.bench_function("memory_sum_u64", |b| {
        b.iter(|| sum_u64(std::hint::black_box(&flat)))
    });
    g.bench_function("native_mmap_warm", |b| {
        b.iter(|| read_native(std::hint::black_box(&native_map)))
    });
    g.bench_function("ptu_mmap_warm", |b| {
        b.iter(|| read_ptu(std::hint::black_box(&ptu_map)))
    });
    drop(flat);
    drop(ptu_map);

    // Cold-ish: unmapped, dropped from the page cache, mapped afresh and read sequentially.
    drop(native_map);
    drop_from_page_cache(&native_file);
    let probe = map(&native_file, false);
    eprintln!(
        "formats page cache: cold runs: native {:.1} % of pages resident after \
         posix_fadvise(DONTNEED) (mincore); the VM's host may still cache the file",
        100.0 * resident_fraction(&probe)
    );
    drop(probe);
    g.measurement_time(Duration::from_secs(15));
    g.bench_function("native_mmap_cold", |b| {
        b.iter_batched(
            || drop_from_page_cache(&native_file),
            |()| {
                let m = map(&native_file, false);
                m.advise(Advice::Sequential).expect("madvise");
                read_native(&m)
            },
            BatchSize::PerIteration,
        )
    });
    g.finish();
    drop(dir);
}

criterion_group!(benches, bench_formats);
criterion_main!(benches);
