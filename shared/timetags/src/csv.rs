//! `channel,timestamp_ps` text lines.
//!
//! Each line holds a channel (0-255) and a time in ps (a u64), in decimal, separated by a comma;
//! spaces around a field are allowed, and so are `\r\n` line ends and blank lines. The first
//! line may be the header `channel,timestamp_ps`. Every line, the last included, ends with a
//! newline: a file without one is reported as truncated, since a cut inside a number would
//! otherwise read as a valid, smaller time. Times must not go backwards within a channel; lines
//! of different channels may interleave in any order.
//!
//! The writer emits the header line, then one line per detection in time order.

use crate::{Collector, ReadError, TimeTags, WriteError};

/// The header line the writer emits and the reader accepts as a first line.
pub const HEADER: &str = "channel,timestamp_ps";

/// Reads CSV text.
pub fn read(data: &[u8]) -> Result<TimeTags, ReadError> {
    let mut out = Collector::new();
    let mut offset = 0;
    let mut lines = Lines::default();
    while offset < data.len() {
        let rest = &data[offset..];
        let Some(len) = rest.iter().position(|&b| b == b'\n') else {
            return Err(ReadError::Truncated {
                offset,
                expected: "a newline at the end of the line",
            });
        };
        if let Some((channel, time_ps)) = lines.parse(&rest[..len], offset)? {
            out.detection(channel, time_ps, offset)?;
        }
        offset += len + 1;
    }
    Ok(out.finish())
}

/// The line parser that the file reader and the stream decoder ([`crate::stream`]) share: it
/// numbers the lines and accepts the header as the first line with content.
#[derive(Debug, Clone, Default)]
pub(crate) struct Lines {
    line: usize,
    seen_content: bool,
}

impl Lines {
    /// The number of the next line, from 1.
    pub(crate) fn next_line(&self) -> usize {
        self.line + 1
    }

    /// Parses one line without its `\n` (starting at byte `offset`): a detection, or `None`
    /// for a blank line or the header.
    pub(crate) fn parse(
        &mut self,
        raw: &[u8],
        offset: usize,
    ) -> Result<Option<(u8, u64)>, ReadError> {
        self.line += 1;
        let line = self.line;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let bad = |expected| ReadError::BadLine {
            offset,
            line,
            expected,
        };
        let text = std::str::from_utf8(raw)
            .map_err(|_| bad("UTF-8 text"))?
            .trim();
        let first_content = !self.seen_content;
        if !text.is_empty() {
            self.seen_content = true;
        }
        if text.is_empty() || (first_content && text == HEADER) {
            return Ok(None);
        }
        let (channel, time) = text
            .split_once(',')
            .ok_or(bad("two comma-separated fields, channel,timestamp_ps"))?;
        let channel: u8 = channel
            .trim()
            .parse()
            .map_err(|_| bad("a channel number 0-255"))?;
        let time_ps: u64 = time
            .trim()
            .parse()
            .map_err(|_| bad("a time in ps, an integer 0 to 2^64-1"))?;
        Ok(Some((channel, time_ps)))
    }
}

/// Writes the detections of `tags` as CSV, in time order. Fails on sync times, which CSV cannot
/// hold.
pub fn write(tags: &TimeTags) -> Result<Vec<u8>, WriteError> {
    if !tags.sync_ps.is_empty() {
        return Err(WriteError::SyncUnsupported {
            format: "CSV",
            count: tags.sync_ps.len(),
        });
    }
    let mut out = Vec::with_capacity(HEADER.len() + 1 + tags.events() * 16);
    out.extend_from_slice(HEADER.as_bytes());
    out.push(b'\n');
    for (channel, time_ps) in tags.merged() {
        out.extend_from_slice(format!("{channel},{time_ps}\n").as_bytes());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Stream;

    #[test]
    fn reads_header_blank_lines_crlf_and_spaces() {
        let text = b"channel,timestamp_ps\r\n0,100\n\n 3 , 18446744073709551615 \r\n0,100\n";
        let tags = read(text).unwrap();
        assert_eq!(tags.channels[&0], vec![100, 100]);
        assert_eq!(tags.channels[&3], vec![u64::MAX]);
    }

    #[test]
    fn round_trip() {
        let tags =
            TimeTags::from_events((0..500u64).map(|i| ((i * 7 % 256) as u8, i * i * 1_000_003)));
        let text = write(&tags).unwrap();
        assert!(text.starts_with(b"channel,timestamp_ps\n0,0\n"));
        assert_eq!(read(&text).unwrap().channels, tags.channels);
    }

    #[test]
    fn empty_input_is_empty() {
        assert_eq!(read(b"").unwrap(), TimeTags::default());
        assert_eq!(
            read(&write(&TimeTags::default()).unwrap()).unwrap(),
            TimeTags::default()
        );
    }

    #[test]
    fn missing_last_newline_is_truncation() {
        assert_eq!(
            read(b"0,1\n0,12"),
            Err(ReadError::Truncated {
                offset: 4,
                expected: "a newline at the end of the line"
            })
        );
    }

    #[test]
    fn bad_lines_name_line_and_offset() {
        let cases: [(&[u8], &str); 5] = [
            (
                b"0,1\n0;2\n",
                "two comma-separated fields, channel,timestamp_ps",
            ),
            (b"0,1\n256,2\n", "a channel number 0-255"),
            (b"0,1\n1,-2\n", "a time in ps, an integer 0 to 2^64-1"),
            (b"0,1\n1,2,3\n", "a time in ps, an integer 0 to 2^64-1"),
            (b"0,1\n\xff,2\n", "UTF-8 text"),
        ];
        for (text, expected) in cases {
            assert_eq!(
                read(text),
                Err(ReadError::BadLine {
                    offset: 4,
                    line: 2,
                    expected
                }),
                "{:?}",
                String::from_utf8_lossy(text)
            );
        }
    }

    #[test]
    fn header_only_allowed_first() {
        assert!(matches!(
            read(b"0,1\nchannel,timestamp_ps\n"),
            Err(ReadError::BadLine { line: 2, .. })
        ));
    }

    #[test]
    fn backwards_time_is_rejected() {
        assert_eq!(
            read(b"1,50\n0,10\n1,40\n"),
            Err(ReadError::TimeWentBackwards {
                offset: 10,
                stream: Stream::Channel(1),
                previous_ps: 50,
                time_ps: 40
            })
        );
    }

    #[test]
    fn writer_rejects_syncs() {
        let mut tags = TimeTags::default();
        tags.sync_ps.push(1);
        assert!(matches!(
            write(&tags),
            Err(WriteError::SyncUnsupported { .. })
        ));
    }
}
