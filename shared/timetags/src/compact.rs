//! skyclock's compact file: the detections of a time-tag file as compact batches
//! ([`skyclock_compact`], an Elias-Fano code at about 2 + log2(mean gap / 1 ps) bits per
//! timestamp, 2.4 bytes at 5e6/s instead of 8).
//!
//! Layout: the magic `SKYCOMP1` (8 bytes, the last one the version), then chunks, each a
//! channel byte, three zero bytes, the batch's length in bytes (u32, little-endian) and the
//! batch (at most 65 536 timestamps, CRC-checked on its own). A channel's chunks follow one
//! another in time order. Sync times and header metadata are not kept: the writer refuses sync
//! times, as CSV's does.

use crate::{Collector, ReadError, TimeTags, WriteError};
use skyclock_compact::CompactError;

/// The magic and version of a compact file.
pub const MAGIC: &[u8; 8] = b"SKYCOMP1";
/// Timestamps per batch the writer puts in one chunk.
pub const BATCH: usize = 65_536;
const CHUNK_HEADER: usize = 8;

/// Whether `data` starts like a compact file.
pub fn detect(data: &[u8]) -> bool {
    data.starts_with(MAGIC)
}

fn read_error(e: CompactError, at: usize) -> ReadError {
    match e {
        CompactError::Truncated { offset, expected } => ReadError::Truncated {
            offset: at + offset,
            expected,
        },
        CompactError::BadCrc { stored, computed } => ReadError::BadCrc {
            offset: at + 32,
            stored,
            computed,
        },
        CompactError::Bad { offset, expected } => ReadError::BadChunk {
            offset: at + offset,
            expected,
        },
        // Only the encoder reports these.
        _ => ReadError::BadChunk {
            offset: at,
            expected: "a compact batch",
        },
    }
}

/// Reads a compact file.
pub fn read(data: &[u8]) -> Result<TimeTags, ReadError> {
    if !detect(data) {
        return Err(if data.len() < MAGIC.len() && MAGIC.starts_with(data) {
            ReadError::Truncated {
                offset: 0,
                expected: "the 8-byte magic SKYCOMP1",
            }
        } else {
            ReadError::BadMagic {
                offset: 0,
                expected: "SKYCOMP1",
            }
        });
    }
    let mut out = Collector::new();
    let mut at = MAGIC.len();
    let mut values = Vec::new();
    while at < data.len() {
        let head = data
            .get(at..at + CHUNK_HEADER)
            .ok_or(ReadError::Truncated {
                offset: at,
                expected: "an 8-byte compact chunk header",
            })?;
        let channel = head[0];
        if head[1..4] != [0; 3] {
            return Err(ReadError::BadChunk {
                offset: at + 1,
                expected: "zero reserved bytes",
            });
        }
        let len = u32::from_le_bytes(head[4..8].try_into().expect("4 bytes")) as usize;
        let start = at + CHUNK_HEADER;
        let batch = data
            .get(start..start.saturating_add(len))
            .ok_or(ReadError::LengthPastEnd {
                offset: at + 4,
                length: len as u64,
                available: data.len() - start,
            })?;
        values.clear();
        skyclock_compact::decode(batch, &mut values).map_err(|e| read_error(e, start))?;
        for &t in &values {
            out.detection(channel, t, start)?;
        }
        at = start + len;
    }
    Ok(out.finish())
}

/// Writes the detections of `tags` as a compact file, channel by channel. Fails on sync times,
/// which the format does not hold.
pub fn write(tags: &TimeTags) -> Result<Vec<u8>, WriteError> {
    if !tags.sync_ps.is_empty() {
        return Err(WriteError::SyncUnsupported {
            format: "compact",
            count: tags.sync_ps.len(),
        });
    }
    let mut out = MAGIC.to_vec();
    for (&channel, times) in &tags.channels {
        for batch in times.chunks(BATCH) {
            let bytes = skyclock_compact::encode(batch).expect("a channel's times are sorted");
            out.push(channel);
            out.extend_from_slice(&[0; 3]);
            out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
            out.extend_from_slice(&bytes);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_round_trips_and_is_smaller_than_native() {
        let mut events = Vec::new();
        for k in 0..200_000u64 {
            events.push((
                (k % 3) as u8,
                1_000_000 + k * 200_000 + (k * 7919) % 100_000,
            ));
        }
        let tags = TimeTags::from_events(events);
        let bytes = write(&tags).unwrap();
        let back = read(&bytes).unwrap();
        assert_eq!(back.channels, tags.channels);
        // About 2 + log2(600 ns / 1 ps) = 21 bits per timestamp.
        assert!(bytes.len() < tags.events() * 3, "{} bytes", bytes.len());
    }

    #[test]
    fn a_damaged_file_names_the_byte() {
        let tags = TimeTags::from_events([(0, 10), (0, 20), (1, 15)]);
        let bytes = write(&tags).unwrap();
        let mut bad = bytes.clone();
        bad[20] ^= 1;
        let e = read(&bad).unwrap_err().to_string();
        assert!(e.contains("at byte"), "{e}");
        let e = read(&bytes[..bytes.len() - 3]).unwrap_err().to_string();
        assert!(e.contains("at byte"), "{e}");
        assert!(read(b"SKYCOMP").is_err() && read(b"NOTCOMPACT").is_err());
        assert!(write(&TimeTags {
            sync_ps: vec![1],
            ..TimeTags::default()
        })
        .is_err());
    }
}
