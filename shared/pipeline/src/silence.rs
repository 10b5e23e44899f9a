//! The silence watch: which of a consumer's streams have stopped delivering, and when they
//! came back.
//!
//! A stream that has delivered and then brings nothing for longer than the watch's window,
//! while the consumer still runs, has lost its producer or the path to it (a killed source, a
//! bridge between hosts that went down, a hung process). The correlator reports its link as
//! lost with that reason, and as recovered when batches come again. A stream whose last batch
//! declared a longer quiet (a session-end marker: an empty batch whose end edge jumps past the
//! gap between sessions) is not silent while it waits for the next session.
//!
//! Sans-IO: the caller passes the time of every arrival and of every check.

use std::time::{Duration, Instant};

use skyclock_wire::BatchHeader;

/// What changed for a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SilenceEvent {
    /// Stream `stream` has brought nothing for `silent_for` (at least the window).
    Lost {
        /// The stream's index.
        stream: usize,
        /// How long since its last batch.
        silent_for: Duration,
    },
    /// Stream `stream` delivers again, after `silent_for` without a batch.
    Back {
        /// The stream's index.
        stream: usize,
        /// How long it was silent.
        silent_for: Duration,
    },
}

#[derive(Debug, Clone, Default)]
struct StreamWatch {
    /// The last batch's arrival.
    last: Option<Instant>,
    /// The last batch's end edge, ps of the party's clock (0: none).
    last_end_ps: u64,
    /// The last batch declared a quiet longer than the window.
    quiet_declared: bool,
    /// The stream has been reported lost and has not come back.
    lost: bool,
}

/// Watches the streams of a consumer for silence longer than a window.
#[derive(Debug, Clone)]
pub struct SilenceWatch {
    window: Duration,
    streams: Vec<StreamWatch>,
}

impl SilenceWatch {
    /// A watch over `streams` streams that reports a stream lost after `window` without a
    /// batch.
    pub fn new(streams: usize, window: Duration) -> SilenceWatch {
        SilenceWatch {
            window,
            streams: vec![StreamWatch::default(); streams],
        }
    }

    /// The window.
    pub fn window(&self) -> Duration {
        self.window
    }

    /// A batch of stream `stream` arrived at `now`. Returns [`SilenceEvent::Back`] when the
    /// stream had been reported lost.
    pub fn arrival(
        &mut self,
        stream: usize,
        header: &BatchHeader,
        now: Instant,
    ) -> Option<SilenceEvent> {
        let window_ps = self.window.as_nanos().saturating_mul(1000);
        let s = &mut self.streams[stream];
        let event = match (s.lost, s.last) {
            (true, Some(last)) => Some(SilenceEvent::Back {
                stream,
                silent_for: now.saturating_duration_since(last),
            }),
            _ => None,
        };
        // An empty batch whose edge jumps further than the window: the producer declares the
        // gap until its next session.
        let declared_ps = header.end_ps.saturating_sub(s.last_end_ps);
        s.quiet_declared =
            header.count == 0 && s.last_end_ps > 0 && u128::from(declared_ps) > window_ps;
        s.last_end_ps = s.last_end_ps.max(header.end_ps);
        s.last = Some(now);
        s.lost = false;
        event
    }

    /// The streams that became silent by `now`, each reported once until it comes back. A
    /// stream for which `held` says true is one the consumer itself leaves waiting (a lead
    /// gate): its silence starts again from `now`.
    pub fn check(&mut self, now: Instant, held: impl Fn(usize) -> bool) -> Vec<SilenceEvent> {
        let mut out = Vec::new();
        for (i, s) in self.streams.iter_mut().enumerate() {
            if held(i) && s.last.is_some() && !s.lost {
                s.last = Some(now);
            }
            let Some(last) = s.last else { continue };
            let silent_for = now.saturating_duration_since(last);
            if !s.lost && !s.quiet_declared && silent_for >= self.window {
                s.lost = true;
                out.push(SilenceEvent::Lost {
                    stream: i,
                    silent_for,
                });
            }
        }
        out
    }

    /// Whether stream `stream` is reported lost now.
    pub fn is_lost(&self, stream: usize) -> bool {
        self.streams[stream].lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(end_ps: u64, count: u64) -> BatchHeader {
        BatchHeader {
            end_ps,
            count,
            ..BatchHeader::default()
        }
    }

    const MS_PS: u64 = 1_000_000_000;

    #[test]
    fn a_stream_that_stops_is_lost_once_after_the_window_and_back_with_the_gap() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut w = SilenceWatch::new(2, Duration::from_secs(2));
        // Never-started streams are not silent.
        assert!(w.check(at(10_000), |_| false).is_empty());
        for k in 0..10 {
            assert_eq!(
                w.arrival(0, &batch((k + 1) * 10 * MS_PS, 5), at(k * 10)),
                None
            );
            assert_eq!(
                w.arrival(1, &batch((k + 1) * 10 * MS_PS, 5), at(k * 10)),
                None
            );
        }
        // Stream 1 stops at 90 ms; stream 0 goes on.
        for k in 10..300 {
            w.arrival(0, &batch((k + 1) * 10 * MS_PS, 5), at(k * 10));
            let events = w.check(at(k * 10), |_| false);
            if k * 10 < 2090 {
                assert!(events.is_empty(), "at {} ms: {events:?}", k * 10);
            } else if k * 10 == 2090 {
                assert_eq!(
                    events,
                    vec![SilenceEvent::Lost {
                        stream: 1,
                        silent_for: Duration::from_millis(2000)
                    }]
                );
            } else {
                assert!(events.is_empty(), "reported twice at {} ms", k * 10);
            }
        }
        assert!(w.is_lost(1) && !w.is_lost(0));
        assert_eq!(
            w.arrival(1, &batch(3010 * MS_PS, 5), at(3000)),
            Some(SilenceEvent::Back {
                stream: 1,
                silent_for: Duration::from_millis(2910)
            })
        );
        assert!(!w.is_lost(1));
        assert!(w.check(at(3500), |_| false).is_empty());
    }

    #[test]
    fn a_declared_gap_between_sessions_is_not_silence() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut w = SilenceWatch::new(1, Duration::from_secs(2));
        w.arrival(0, &batch(10 * MS_PS, 5), at(0));
        // A session-end marker: empty, its edge 60 s on.
        w.arrival(0, &batch(60_010 * MS_PS, 0), at(10));
        assert!(w.check(at(59_000), |_| false).is_empty());
        // The next session's first batch, then silence: lost again.
        w.arrival(0, &batch(60_020 * MS_PS, 5), at(60_000));
        assert_eq!(w.check(at(62_000), |_| false).len(), 1);
        // An ordinary empty batch (a dark detector) declares nothing.
        let mut w = SilenceWatch::new(1, Duration::from_secs(2));
        w.arrival(0, &batch(10 * MS_PS, 5), at(0));
        w.arrival(0, &batch(20 * MS_PS, 0), at(10));
        assert_eq!(w.check(at(2010), |_| false).len(), 1);
        // A stream its consumer holds back is not silent.
        let mut w = SilenceWatch::new(1, Duration::from_secs(2));
        w.arrival(0, &batch(10 * MS_PS, 5), at(0));
        assert!(w.check(at(5000), |_| true).is_empty());
        assert_eq!(w.check(at(7000), |_| false).len(), 1);
    }
}
