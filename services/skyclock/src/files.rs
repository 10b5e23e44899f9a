//! Time-tag files on disk: mapping them into memory, reading and writing them through the
//! timetags crate's one format dispatch ([`Format`]), and adding the file name to the library's
//! errors (which name the byte offset).
//!
//! Detection, in order: `--from` when given; the magic bytes (`PQTTTR\0\0` for PTU, `SKYCLOCK`
//! for native, a first line `channel,timestamp_ps` for CSV); the extension (`.ptu`, `.skyc`,
//! `.a1`, `.csv`, any case). a1 files have no magic, and the two a1 word orders cannot be told
//! apart from the bytes, so `.dat`, `.bin` and other extensions are never guessed: give
//! `--from a1` or `--from a1-legacy`.

use std::fs::File;
use std::num::NonZeroU32;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use memmap2::Mmap;
use skyclock_timetags::{a1, Format, ReadOptions, TimeTags};

/// The reader options a command that reads time-tag files takes.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct ReadFlags {
    /// Read a1 events flagged as rollovers (bit 4) as detections. Default: they are dropped,
    /// as S-Fifteen's qcrypto tools drop them, and counted (inspect's `rollovers`).
    #[arg(long)]
    pub keep_flagged_a1: bool,
}

impl ReadFlags {
    /// The options of the timetags readers.
    pub fn options(self) -> ReadOptions {
        ReadOptions {
            a1: a1::Options {
                keep_flagged: self.keep_flagged_a1,
            },
        }
    }
}

/// A file read into time tags.
pub struct TagFile {
    /// The file's path as given.
    pub path: PathBuf,
    /// The format it was read as.
    pub format: Format,
    /// The file's size, in bytes.
    pub bytes: u64,
    /// What it holds.
    pub tags: TimeTags,
}

/// Maps `path` read-only.
fn map(path: &Path) -> Result<Mmap> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: the map is read-only and the readers bound every access by the slice's length.
    // What no reader can guard against is another process truncating or rewriting the file
    // while it is mapped (SIGBUS or changing bytes); these are tools for recordings at rest.
    unsafe { Mmap::map(&file) }.with_context(|| format!("cannot map {}", path.display()))
}

/// The format of the file at `path` whose bytes are `data`, detected (see the module header).
fn detect(path: &Path, data: &[u8]) -> Result<Format> {
    let ext = path.extension().and_then(|e| e.to_str());
    Format::detect(data, ext).with_context(|| {
        format!(
            "cannot tell the format of {}: it starts with no known magic bytes (PTU \
             PQTTTR\\0\\0, native SKYCLOCK, CSV channel,timestamp_ps) and its extension is not \
             .ptu, .skyc, .a1 or .csv; give it with --from a1|a1-legacy|ptu|native|csv",
            path.display()
        )
    })
}

/// Reads the time tags of `path`, as `from` or as detected, with the readers' `flags`.
pub fn read(path: &Path, from: Option<Format>, flags: ReadFlags) -> Result<TagFile> {
    let data = map(path)?;
    let format = match from {
        Some(format) => format,
        None => detect(path, &data)?,
    };
    let tags = format
        .read_with(&data, flags.options())
        .with_context(|| format!("cannot read {} as {format}", path.display()))?;
    Ok(TagFile {
        path: path.to_path_buf(),
        format,
        bytes: data.len() as u64,
        tags,
    })
}

impl TagFile {
    /// What became of the file's a1 events flagged as rollovers, when it has any.
    pub fn rollover_note(&self, flags: ReadFlags) -> Option<String> {
        let n = self.tags.counts.rollovers;
        (n > 0).then(|| {
            let what = if flags.keep_flagged_a1 {
                "read as detections (--keep-flagged-a1)"
            } else {
                "dropped (--keep-flagged-a1 reads them)"
            };
            format!(
                "{}: {} flagged as rollovers {what}",
                self.path.display(),
                count(n as usize, "a1 event")
            )
        })
    }
}

/// Writes `tags` to `path` in `format` (PTU in units of `ptu_resolution_ps`) and returns the
/// bytes written.
///
/// The bytes go to a temporary file beside `path` that is then renamed over it, so a failed
/// write never leaves a partial output, and converting a file onto itself reads the old
/// contents to the end.
pub fn write(
    path: &Path,
    format: Format,
    tags: &TimeTags,
    ptu_resolution_ps: NonZeroU32,
) -> Result<u64> {
    let bytes = format
        .write(tags, ptu_resolution_ps)
        .with_context(|| format!("cannot write {} as {format}", path.display()))?;
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file name", path.display()))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let written = std::fs::write(&tmp, &bytes)
        .with_context(|| format!("cannot write {}", tmp.display()))
        .and_then(|()| {
            std::fs::rename(&tmp, path)
                .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
        });
    if written.is_err() {
        // Best effort: the error that matters is the one returned.
        let _ = std::fs::remove_file(&tmp);
    }
    written.map(|()| bytes.len() as u64)
}

/// Merges sorted runs into one sorted run. One run is returned as it is, without a copy.
pub fn merge_sorted(mut runs: Vec<Vec<u64>>) -> Vec<u64> {
    runs.retain(|r| !r.is_empty());
    // Pairwise rounds: each round is one pass over the data, and there are log2(runs) rounds.
    while runs.len() > 1 {
        let mut next = Vec::with_capacity(runs.len().div_ceil(2));
        let mut it = runs.into_iter();
        while let Some(a) = it.next() {
            next.push(match it.next() {
                Some(b) => merge_two(&a, &b),
                None => a,
            });
        }
        runs = next;
    }
    runs.pop().unwrap_or_default()
}

fn merge_two(a: &[u64], b: &[u64]) -> Vec<u64> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if b[j] < a[i] {
            out.push(b[j]);
            j += 1;
        } else {
            out.push(a[i]);
            i += 1;
        }
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[j..]);
    out
}

/// `n` things, with the plural when it is not 1: `1 channel`, `2 channels`.
pub fn count(n: usize, thing: &str) -> String {
    if n == 1 {
        format!("1 {thing}")
    } else {
        format!("{n} {thing}s")
    }
}

/// A list of channels for messages: `0, 1, 3`.
pub fn channel_list(channels: impl IntoIterator<Item = u8>) -> String {
    let list: Vec<String> = channels.into_iter().map(|c| c.to_string()).collect();
    if list.is_empty() {
        "none".to_string()
    } else {
        list.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_keeps_every_time_in_order() {
        let runs = vec![vec![1, 5, 9], vec![], vec![2, 5, 10, 11], vec![0], vec![7]];
        assert_eq!(merge_sorted(runs), vec![0, 1, 2, 5, 5, 7, 9, 10, 11]);
        assert_eq!(merge_sorted(vec![vec![3, 4]]), vec![3, 4]);
        assert!(merge_sorted(Vec::new()).is_empty());
    }

    #[test]
    fn undetectable_format_names_the_file_and_the_flag() {
        assert_eq!(detect(Path::new("run.A1"), &[0; 16]).unwrap(), Format::A1);
        let err = detect(Path::new("run.dat"), &[0; 16]).unwrap_err();
        assert!(err.to_string().contains("run.dat"), "{err}");
        assert!(err.to_string().contains("--from"), "{err}");
    }
}
