//! Loss accounting of one batch stream (one party's channel of one link).
//!
//! Within an epoch the producer numbers its batches 0, 1, 2, ...; a jump is a gap of the
//! batches in between, counted and kept with its range. A new epoch is a restarted producer:
//! its batches before the first one seen are counted as lost too (a restarted producer starts
//! at 0). The first epoch a subscriber sees may be joined mid-stream (a restarted consumer), so
//! the batches before its first are not counted: this subscriber never expected them.

/// A range of batches that never arrived: sequence numbers `first..=last` of `epoch`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gap {
    /// The producer's epoch.
    pub epoch: u64,
    /// The first missing sequence number.
    pub first: u64,
    /// The last missing sequence number.
    pub last: u64,
}

impl Gap {
    /// The number of missing batches.
    pub fn len(&self) -> u64 {
        self.last - self.first + 1
    }

    /// Always false: a gap holds at least one batch.
    pub fn is_empty(&self) -> bool {
        false
    }
}

/// What one arriving batch means for its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// The first batch this subscriber sees of the stream.
    First,
    /// The next batch, as expected.
    InOrder,
    /// The batch follows a gap.
    Gap(Gap),
    /// The producer restarted: a new epoch. `gap` holds the new epoch's batches before this
    /// one, if any were lost.
    NewEpoch {
        /// The previous epoch.
        previous: u64,
        /// Batches of the new epoch lost before this one.
        gap: Option<Gap>,
    },
    /// A sequence number at or below one already seen in this epoch; the batch is ignored.
    Stale,
}

/// Most gaps kept with their ranges; beyond it gaps are still counted.
pub const MAX_KEPT_GAPS: usize = 1024;

/// Most retired epochs remembered, so that a late batch of an old epoch is stale, not a
/// restart back to it.
pub const MAX_RETIRED_EPOCHS: usize = 16;

/// The accounting of one stream.
#[derive(Debug, Clone, Default)]
pub struct StreamSeq {
    epoch: Option<u64>,
    next: u64,
    received: u64,
    lost: u64,
    stale: u64,
    epochs: u64,
    gaps: Vec<Gap>,
    gaps_total: u64,
    retired: Vec<u64>,
}

impl StreamSeq {
    /// Accounts for a batch with `epoch` and `sequence`.
    pub fn observe(&mut self, epoch: u64, sequence: u64) -> Arrival {
        if self.retired.contains(&epoch) {
            // A batch of a producer that has since restarted, arriving late.
            self.stale += 1;
            return Arrival::Stale;
        }
        let arrival = match self.epoch {
            None => {
                self.epochs = 1;
                Arrival::First
            }
            Some(e) if e == epoch => {
                if sequence < self.next {
                    self.stale += 1;
                    return Arrival::Stale;
                }
                if sequence == self.next {
                    Arrival::InOrder
                } else {
                    Arrival::Gap(self.record(Gap {
                        epoch,
                        first: self.next,
                        last: sequence - 1,
                    }))
                }
            }
            Some(previous) => {
                self.epochs += 1;
                if self.retired.len() == MAX_RETIRED_EPOCHS {
                    self.retired.remove(0);
                }
                self.retired.push(previous);
                let gap = (sequence > 0).then(|| {
                    self.record(Gap {
                        epoch,
                        first: 0,
                        last: sequence - 1,
                    })
                });
                Arrival::NewEpoch { previous, gap }
            }
        };
        self.epoch = Some(epoch);
        // A corrupt header at u64::MAX must not overflow: saturate, the next batch is a gap.
        self.next = sequence.saturating_add(1);
        self.received += 1;
        arrival
    }

    fn record(&mut self, gap: Gap) -> Gap {
        self.lost += gap.len();
        self.gaps_total += 1;
        if self.gaps.len() < MAX_KEPT_GAPS {
            self.gaps.push(gap);
        }
        gap
    }

    /// Batches received (stale ones excluded).
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Batches lost in gaps.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Batches ignored as stale (out of order or duplicated).
    pub fn stale(&self) -> u64 {
        self.stale
    }

    /// Epochs seen (1 + restarts of the producer).
    pub fn epochs(&self) -> u64 {
        self.epochs
    }

    /// The current epoch, if any batch arrived.
    pub fn epoch(&self) -> Option<u64> {
        self.epoch
    }

    /// The first [`MAX_KEPT_GAPS`] gaps, in order.
    pub fn gaps(&self) -> &[Gap] {
        &self.gaps
    }

    /// Every gap counted, kept or not.
    pub fn gaps_total(&self) -> u64 {
        self.gaps_total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unbroken_stream_loses_nothing() {
        let mut s = StreamSeq::default();
        assert_eq!(s.observe(1, 0), Arrival::First);
        for q in 1..100 {
            assert_eq!(s.observe(1, q), Arrival::InOrder);
        }
        assert_eq!((s.received(), s.lost(), s.gaps_total()), (100, 0, 0));
    }

    #[test]
    fn every_gap_is_counted_with_its_range() {
        let mut s = StreamSeq::default();
        s.observe(5, 0);
        s.observe(5, 3);
        s.observe(5, 4);
        s.observe(5, 10);
        assert_eq!(s.lost(), 2 + 5);
        assert_eq!(
            s.gaps(),
            &[
                Gap {
                    epoch: 5,
                    first: 1,
                    last: 2
                },
                Gap {
                    epoch: 5,
                    first: 5,
                    last: 9
                }
            ]
        );
    }

    #[test]
    fn a_subscriber_joining_mid_stream_counts_no_loss_before_its_first_batch() {
        let mut s = StreamSeq::default();
        assert_eq!(s.observe(9, 500), Arrival::First);
        assert_eq!(s.observe(9, 501), Arrival::InOrder);
        assert_eq!(s.lost(), 0);
    }

    #[test]
    fn a_restarted_producer_is_a_new_epoch_and_its_missed_start_is_lost() {
        let mut s = StreamSeq::default();
        s.observe(1, 0);
        s.observe(1, 1);
        assert_eq!(
            s.observe(2, 0),
            Arrival::NewEpoch {
                previous: 1,
                gap: None
            }
        );
        let mut t = StreamSeq::default();
        t.observe(1, 0);
        assert!(matches!(
            t.observe(2, 3),
            Arrival::NewEpoch { previous: 1, gap: Some(g) } if g.len() == 3
        ));
        assert_eq!((t.lost(), t.epochs()), (3, 2));
    }

    #[test]
    fn duplicates_and_reordering_are_stale_not_loss() {
        let mut s = StreamSeq::default();
        s.observe(1, 0);
        s.observe(1, 1);
        assert_eq!(s.observe(1, 1), Arrival::Stale);
        assert_eq!(s.observe(1, 0), Arrival::Stale);
        assert_eq!((s.received(), s.lost(), s.stale()), (2, 0, 2));
    }

    #[test]
    fn a_late_batch_of_a_retired_epoch_is_stale_not_a_restart() {
        let mut s = StreamSeq::default();
        s.observe(1, 0);
        s.observe(1, 1);
        assert!(matches!(
            s.observe(2, 0),
            Arrival::NewEpoch { previous: 1, .. }
        ));
        // A batch of epoch 1 that was still in flight.
        assert_eq!(s.observe(1, 2), Arrival::Stale);
        assert_eq!(s.observe(2, 1), Arrival::InOrder);
        assert_eq!((s.received(), s.lost(), s.stale()), (4, 0, 1));
    }
}
