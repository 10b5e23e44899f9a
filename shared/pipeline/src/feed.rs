//! One link's feed into the streaming correlator.
//!
//! The four streams arrive independently, each in its own order; the [`Correlator`] buffers
//! each channel and computes an interval only once every channel is complete past it, so the
//! interleaving of the streams never changes an estimate. What this module adds:
//!
//! - **Completeness from the headers.** A batch holds the tags of a fixed span of its party's
//!   clock and declares its end edge (`BatchHeader::end_ps`): once it has arrived, every tag of
//!   its channel before that edge has been delivered, so even an empty batch (a remote detector
//!   that sees nothing) moves the stream on, and an interval with no remote photons is still
//!   computed, and fails with its reason. A producer that declares no edge completes up to its
//!   last tag + 1 ps.
//! - **A grid that depends on the stream contents only.** Interval edges are multiples of the
//!   interval on B's clock: the grid origin is the first multiple at or after the first tag of
//!   B's local stream (always dense: the party's own photons) the feed sees, whichever stream
//!   happened to arrive first. A correlator that joins a live stream lands on the same grid as
//!   one that saw it from the start. Batches of the other streams that arrive before it wait in
//!   the feed.
//! - **Restarts.** A new epoch on any stream (its producer restarted) resets the link: a fresh
//!   correlator on a fresh grid that re-acquires. A batch that the correlator rejects (tags out
//!   of order, which a sane producer never sends) resets it too, and is reported.
//! - **Predicted states by time.** Link states are kept in time order, whenever they arrive,
//!   and handed to every correlator the link starts; the correlator interpolates them at each
//!   interval's time.

use std::collections::VecDeque;

use skyclock_correlate::{
    AuxSample, Backlog, CorrelateError, Correlator, CorrelatorParams, Estimate,
};
use skyclock_wire::{Channel, Party};

use crate::convert::{core_channel, stream_index};
use crate::sequence::{Arrival, StreamSeq};

/// Most A batches held while no B batch has fixed the grid; older ones are dropped (counted).
pub const MAX_PENDING_BATCHES: usize = 4096;
/// Most predicted states kept for a correlator the link starts later.
pub const MAX_KEPT_STATES: usize = 1 << 16;

/// Why a batch did not go into the correlator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FeedError {
    /// The correlator rejected the batch; the link was reset and re-acquires.
    #[error("the correlator rejected a batch of {party}/{channel}: {source}; link reset")]
    Rejected {
        /// The batch's party.
        party: Party,
        /// The batch's channel.
        channel: Channel,
        /// The correlator's error.
        source: CorrelateError,
    },
    /// The correlator's parameters are invalid.
    #[error("invalid correlator parameters: {0}")]
    Params(CorrelateError),
}

/// A batch waiting for the grid: party, channel, epoch, tags, and the time it completes its
/// stream to.
type Pending = (Party, Channel, u64, Vec<u64>, Option<u64>);

/// One link's streams, grid and correlator.
#[derive(Debug)]
pub struct LinkFeed {
    params: CorrelatorParams,
    corr: Option<Correlator>,
    streams: [StreamSeq; 4],
    /// Batches waiting for the grid: party, channel, epoch, tags, complete-to.
    pending: VecDeque<Pending>,
    /// The epoch of each stream whose data the current correlator holds.
    corr_epochs: [Option<u64>; 4],
    states: VecDeque<AuxSample>,
    resets: u64,
    rejected: u64,
    dropped_pending: u64,
    tags_in: u64,
}

impl LinkFeed {
    /// A feed whose correlators use `params` (its `grid_origin_ps` is replaced by the grid
    /// rule above).
    pub fn new(params: CorrelatorParams) -> Result<LinkFeed, FeedError> {
        params.validate().map_err(FeedError::Params)?;
        Ok(LinkFeed {
            params,
            corr: None,
            streams: Default::default(),
            pending: VecDeque::new(),
            corr_epochs: [None; 4],
            states: VecDeque::new(),
            resets: 0,
            rejected: 0,
            dropped_pending: 0,
            tags_in: 0,
        })
    }

    /// Accounts for and feeds one batch: `tags_ps` sorted, of `party`'s `channel`, with the
    /// header's `epoch` and `sequence`, completing its stream up to `complete_to_ps`
    /// (`BatchHeader::complete_to_ps`: the end edge, or the last tag + 1; `None` for an empty
    /// batch that declares nothing).
    pub fn push_batch(
        &mut self,
        party: Party,
        channel: Channel,
        epoch: u64,
        sequence: u64,
        tags_ps: &[u64],
        complete_to_ps: Option<u64>,
    ) -> Result<Arrival, FeedError> {
        let i = stream_index(party, channel);
        let arrival = self.streams[i].observe(epoch, sequence);
        if arrival == Arrival::Stale {
            return Ok(arrival);
        }
        if let Arrival::NewEpoch { previous, .. } = arrival {
            // Only a correlator holding the old epoch's data of this stream must go; the other
            // streams' data since a reset belong to their current epochs and are kept.
            if self.corr_epochs[i] == Some(previous) {
                self.reset();
            }
            self.pending.retain(|&(_, _, e, _, _)| e != previous);
        }
        self.tags_in += tags_ps.len() as u64;
        let complete_to_ps = match (complete_to_ps, tags_ps.last()) {
            (Some(c), _) => Some(c),
            (None, Some(&last)) => Some(last + 1),
            (None, None) => None,
        };
        if complete_to_ps.is_none() {
            return Ok(arrival);
        }
        if self.corr.is_none() {
            let fixes_grid = (party, channel) == (Party::B, Channel::Local) && !tags_ps.is_empty();
            if !fixes_grid {
                if self.pending.len() == MAX_PENDING_BATCHES {
                    self.pending.pop_front();
                    self.dropped_pending += 1;
                }
                self.pending
                    .push_back((party, channel, epoch, tags_ps.to_vec(), complete_to_ps));
                return Ok(arrival);
            }
            self.start(tags_ps[0])?;
        }
        self.push_into(party, channel, epoch, tags_ps, complete_to_ps)?;
        Ok(arrival)
    }

    /// Adds a predicted state at `time_ps` (B's clock; sim time is used, the clocks differ by
    /// far less than the states change over). States at or before the newest one kept are
    /// ignored (a restarted geometry service repeats some).
    pub fn push_state(&mut self, sample: AuxSample) {
        if self
            .states
            .back()
            .is_some_and(|l| sample.time_ps <= l.time_ps)
        {
            return;
        }
        if self.states.len() == MAX_KEPT_STATES {
            self.states.pop_front();
        }
        self.states.push_back(sample);
        if let Some(c) = &mut self.corr {
            // Ordered and finite by construction above; a non-finite one is refused and skipped.
            let _ = c.push_aux(sample);
        }
    }

    /// The correlator parameters of this feed (its grid origin is set per correlator).
    pub fn params(&self) -> &CorrelatorParams {
        &self.params
    }

    /// The next estimate, if its interval's data are complete.
    pub fn poll(&mut self) -> Option<Estimate> {
        self.corr.as_mut()?.poll()
    }

    /// The accounting of one stream.
    pub fn stream(&self, party: Party, channel: Channel) -> &StreamSeq {
        &self.streams[stream_index(party, channel)]
    }

    /// Batches received over the four streams.
    pub fn batches_received(&self) -> u64 {
        self.streams.iter().map(StreamSeq::received).sum()
    }

    /// Batches lost in gaps over the four streams.
    pub fn batches_lost(&self) -> u64 {
        self.streams.iter().map(StreamSeq::lost).sum()
    }

    /// Tags received over the four streams.
    pub fn tags_received(&self) -> u64 {
        self.tags_in
    }

    /// How often the link was reset (producer restarts and rejected batches).
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Batches the correlator rejected.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// A batches dropped while waiting for the first B batch.
    pub fn dropped_pending(&self) -> u64 {
        self.dropped_pending
    }

    /// The correlator's backlog ([`Correlator::backlog`]), once there is one.
    pub fn backlog(&self) -> Option<Backlog> {
        self.corr.as_ref().map(|c| c.backlog())
    }

    /// Tags held: (in the correlator's buffers and the batches waiting for the grid, the
    /// room allocated for them), in tags of 8 bytes.
    pub fn buffered_tags(&self) -> (usize, usize) {
        let pending: usize = self.pending.iter().map(|p| p.3.len()).sum();
        let pending_cap: usize = self.pending.iter().map(|p| p.3.capacity()).sum();
        self.corr.as_ref().map_or((pending, pending_cap), |c| {
            (
                c.buffered_tags() + pending,
                c.buffer_capacity_tags() + pending_cap,
            )
        })
    }

    /// The grid origin of the current correlator, ps on B's clock, once a B batch fixed it.
    pub fn grid_origin_ps(&self) -> Option<u64> {
        self.corr.as_ref().map(|c| c.params().grid_origin_ps)
    }

    fn reset(&mut self) {
        if self.corr.take().is_some() {
            self.resets += 1;
        }
        self.corr_epochs = [None; 4];
    }

    fn start(&mut self, first_b_ps: u64) -> Result<(), FeedError> {
        let i = self.params.interval_ps;
        let mut params = self.params.clone();
        params.grid_origin_ps = first_b_ps.div_ceil(i) * i;
        let mut corr = Correlator::new(params).map_err(FeedError::Params)?;
        for s in &self.states {
            let _ = corr.push_aux(*s);
        }
        self.corr = Some(corr);
        while let Some((p, c, e, tags, complete)) = self.pending.pop_front() {
            self.push_into(p, c, e, &tags, complete)?;
        }
        Ok(())
    }

    fn push_into(
        &mut self,
        party: Party,
        channel: Channel,
        epoch: u64,
        tags: &[u64],
        complete_to_ps: Option<u64>,
    ) -> Result<(), FeedError> {
        let Some(corr) = &mut self.corr else {
            return Ok(());
        };
        // B's tags before the grid origin belong to no interval.
        let from = if party == Party::B {
            tags.partition_point(|&t| t < corr.params().grid_origin_ps)
        } else {
            0
        };
        let Some(complete) = complete_to_ps else {
            return Ok(());
        };
        match corr.push(core_channel(party, channel), &tags[from..], complete) {
            Ok(()) => {
                self.corr_epochs[stream_index(party, channel)] = Some(epoch);
                Ok(())
            }
            Err(source) => {
                self.rejected += 1;
                self.reset();
                self.pending.clear();
                Err(FeedError::Rejected {
                    party,
                    channel,
                    source,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skyclock_correlate::{AcquireParams, Status};

    const T_AB: u64 = 7_000_000;
    const T_BA: u64 = 3_000_000;
    const SPAN: u64 = 3_000_000_000_000;
    const BATCH: u64 = 10_000_000_000;

    /// A static link: pair births at pseudo-random times (an LCG), 20 000/s, both directions;
    /// delta = (T_AB - T_BA) / 2 = 2 us. Returns the four channels' tags in stream order.
    fn link(offset_ps: u64) -> [Vec<u64>; 4] {
        let mut x = 1u64;
        let mut births: Vec<u64> = (0..60_000)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                offset_ps + (x >> 16) % SPAN
            })
            .collect();
        births.sort_unstable();
        let a_local = births.clone();
        let b_remote = births.iter().map(|t| t + T_AB).collect();
        let b_local = births.clone();
        let a_remote = births.iter().map(|t| t + T_BA).collect();
        [a_local, a_remote, b_local, b_remote]
    }

    fn params() -> CorrelatorParams {
        CorrelatorParams {
            interval_ps: 100_000_000_000,
            acquisition_intervals: 5,
            acquire: AcquireParams {
                offset_range_ps: 1e8,
                ..AcquireParams::default()
            },
            ..CorrelatorParams::default()
        }
    }

    /// Cuts a channel into batches at fixed multiples of `batch` ps (the empty spans left out:
    /// such a producer declares completeness by its last tag).
    fn cut(tags: &[u64], batch: u64) -> Vec<Vec<u64>> {
        let mut out: Vec<Vec<u64>> = Vec::new();
        let mut edge = None;
        for &t in tags {
            let e = t / batch;
            if edge != Some(e) {
                out.push(Vec::new());
                edge = Some(e);
            }
            out.last_mut().unwrap().push(t);
        }
        out
    }

    /// Cuts a channel into every batch `[k batch, (k + 1) batch)` from `from_ps` to `to_ps`,
    /// empty ones included, each with its end edge, as a source does.
    fn cut_with_ends(tags: &[u64], batch: u64, from_ps: u64, to_ps: u64) -> Vec<(Vec<u64>, u64)> {
        (from_ps / batch..to_ps.div_ceil(batch))
            .map(|k| {
                let (lo, hi) = (k * batch, (k + 1) * batch);
                let part = tags
                    .iter()
                    .copied()
                    .filter(|&t| lo <= t && t < hi)
                    .collect();
                (part, hi)
            })
            .collect()
    }

    fn feed_all(feed: &mut LinkFeed, p: Party, c: Channel, k: usize, b: &[u64]) {
        feed.push_batch(p, c, 1, k as u64, b, None).unwrap();
    }

    /// Feeds the link, stream by stream in the order `order` gives (round-robin over the
    /// streams it names), and returns the estimates.
    fn run(
        feed: &mut LinkFeed,
        chans: &[Vec<u64>; 4],
        batch: u64,
        order: &[usize],
    ) -> Vec<Estimate> {
        let cuts: Vec<Vec<Vec<u64>>> = chans.iter().map(|c| cut(c, batch)).collect();
        let mut next = [0usize; 4];
        let mut out = Vec::new();
        loop {
            let mut any = false;
            for &i in order {
                if let Some(b) = cuts[i].get(next[i]) {
                    let (p, c) = crate::convert::STREAMS[i];
                    feed_all(feed, p, c, next[i], b);
                    next[i] += 1;
                    any = true;
                    while let Some(e) = feed.poll() {
                        out.push(e);
                    }
                }
            }
            if !any {
                return out;
            }
        }
    }

    #[test]
    fn estimates_do_not_depend_on_batching_or_interleaving() {
        let chans = link(5_000_000_000_000);
        let mut f1 = LinkFeed::new(params()).unwrap();
        let e1 = run(&mut f1, &chans, BATCH, &[0, 1, 2, 3]);
        let mut f2 = LinkFeed::new(params()).unwrap();
        // B first, with A behind, in batches of another length.
        let e2 = run(&mut f2, &chans, 3 * BATCH + 7, &[3, 2, 2, 1, 0, 3]);
        assert!(!e1.is_empty());
        assert_eq!(e1, e2);
        let locked: Vec<_> = e1.iter().filter(|e| e.status == Status::Locked).collect();
        assert!(locked.len() >= 10, "{} locked", locked.len());
        for e in locked {
            let d = e.solution.unwrap().delta_ps;
            assert!((d - 2e6).abs() < 1.0, "delta {d}");
        }
        // The grid lies on multiples of the interval.
        assert_eq!(f1.grid_origin_ps().unwrap() % params().interval_ps, 0);
        assert_eq!((f1.batches_lost(), f1.resets()), (0, 0));
    }

    #[test]
    fn declared_end_edges_give_the_same_estimates_and_the_grid_follows_b_local() {
        let chans = link(5_000_000_000_000);
        let mut f1 = LinkFeed::new(params()).unwrap();
        let e1 = run(&mut f1, &chans, BATCH, &[0, 1, 2, 3]);
        // Every batch with its end edge, B's remote stream first: its first tag comes before
        // B's local one, but the grid is B local's.
        let (from, to) = (4_900_000_000_000, 8_200_000_000_000);
        let cuts: Vec<_> = chans
            .iter()
            .map(|c| cut_with_ends(c, BATCH, from, to))
            .collect();
        let mut f2 = LinkFeed::new(params()).unwrap();
        let mut e2 = Vec::new();
        let batches = cuts.iter().map(Vec::len).min().unwrap_or(0);
        for k in 0..batches {
            for i in [3usize, 1, 0, 2] {
                let (p, c) = crate::convert::STREAMS[i];
                let (b, end) = &cuts[i].get(k).expect("every stream has the same batches");
                f2.push_batch(p, c, 1, k as u64, b, Some(*end)).unwrap();
                while let Some(e) = f2.poll() {
                    e2.push(e);
                }
            }
        }
        assert_eq!(f1.grid_origin_ps(), f2.grid_origin_ps());
        assert_eq!(e1, e2[..e1.len()]);
    }

    #[test]
    fn a_silent_remote_detector_still_completes_intervals_that_fail_with_a_reason() {
        // Only the local detectors see photons; the remote ones are empty but declare their
        // ends, as a source on an invisible link does.
        let chans = link(5_000_000_000_000);
        let (from, to) = (4_900_000_000_000, 8_200_000_000_000);
        let mut feed = LinkFeed::new(params()).unwrap();
        let mut out = Vec::new();
        let locals = [0, 2].map(|i| cut_with_ends(&chans[i], BATCH, from, to));
        for k in 0..locals[0].len() {
            for (local, i) in locals.iter().zip([0usize, 2]) {
                let (p, c) = crate::convert::STREAMS[i];
                let (b, end) = &local[k];
                feed.push_batch(p, c, 1, k as u64, b, Some(*end)).unwrap();
                let (p, c) = crate::convert::STREAMS[i + 1];
                feed.push_batch(p, c, 1, k as u64, &[], Some(*end)).unwrap();
                while let Some(e) = feed.poll() {
                    out.push(e);
                }
            }
        }
        assert!(out.len() >= 25, "{} estimates", out.len());
        assert!(out.iter().all(|e| e.status != Status::Locked));
        assert!(out
            .iter()
            .any(|e| e.status == Status::Failed && e.reason.is_some()));
    }

    #[test]
    fn a_new_epoch_resets_the_link_and_it_reacquires() {
        let chans = link(5_000_000_000_000);
        let mut feed = LinkFeed::new(params()).unwrap();
        let first = run(&mut feed, &chans, BATCH, &[0, 1, 2, 3]);
        // All four producers restart later in time, under a new epoch.
        let later = link(9_000_000_000_000);
        let cuts: Vec<Vec<Vec<u64>>> = later.iter().map(|c| cut(c, BATCH)).collect();
        let mut out = Vec::new();
        for k in 0..cuts[0].len().max(cuts[2].len()) {
            for (i, cut) in cuts.iter().enumerate() {
                if let Some(b) = cut.get(k) {
                    let (p, c) = crate::convert::STREAMS[i];
                    feed.push_batch(p, c, 2, k as u64, b, None).unwrap();
                    while let Some(e) = feed.poll() {
                        out.push(e);
                    }
                }
            }
        }
        assert_eq!(feed.resets(), 1);
        assert_eq!(feed.batches_lost(), 0);
        assert!(first.iter().any(|e| e.status == Status::Locked));
        // The new correlator starts again at interval 0 of its own grid and locks again.
        assert_eq!(out[0].interval, 0);
        assert!(out[0].reference_time_ps > 9_000_000_000_000);
        assert!(out.iter().any(|e| e.status == Status::Locked));
    }

    #[test]
    fn lost_batches_are_counted_and_the_link_goes_on() {
        let chans = link(5_000_000_000_000);
        let mut feed = LinkFeed::new(params()).unwrap();
        let cuts: Vec<Vec<Vec<u64>>> = chans.iter().map(|c| cut(c, BATCH)).collect();
        let mut out = Vec::new();
        for k in 0..cuts[0].len() {
            for (i, cut) in cuts.iter().enumerate() {
                // B's remote stream loses batches 40 to 44.
                if i == 3 && (40..45).contains(&k) {
                    continue;
                }
                if let Some(b) = cut.get(k) {
                    let (p, c) = crate::convert::STREAMS[i];
                    feed_all(&mut feed, p, c, k, b);
                    while let Some(e) = feed.poll() {
                        out.push(e);
                    }
                }
            }
        }
        let s = feed.stream(Party::B, Channel::Remote);
        assert_eq!(s.lost(), 5);
        assert_eq!((s.gaps()[0].first, s.gaps()[0].last), (40, 44));
        assert_eq!(feed.batches_lost(), 5);
        assert!(out.len() >= 25);
    }

    #[test]
    fn unsorted_tags_are_rejected_and_reset_the_link() {
        let mut feed = LinkFeed::new(params()).unwrap();
        // On the grid: the origin is the first tag itself.
        let t = 200_000_000_000;
        feed.push_batch(Party::B, Channel::Local, 1, 0, &[t, t + 20], None)
            .unwrap();
        assert_eq!(feed.grid_origin_ps(), Some(t));
        let err = feed.push_batch(Party::B, Channel::Local, 1, 1, &[t + 30, t + 25], None);
        assert!(matches!(err, Err(FeedError::Rejected { .. })));
        assert_eq!((feed.rejected(), feed.resets()), (1, 1));
        assert_eq!(feed.grid_origin_ps(), None);
    }
}
