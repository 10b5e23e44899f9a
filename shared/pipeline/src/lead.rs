//! Flow control between the two parties of a link, in their own time: the receiver stops
//! taking the batches of a party that runs far ahead of the other, so that lossless
//! backpressure holds its source back instead of the correlator buffering the lead.
//!
//! At `--speed max` nothing paces the two sources against each other. Whichever emulates
//! faster runs ahead, by more and more: in a run of the master clock one source finished 12 s
//! of wall time before the other, about 1 000 s of sim time ahead, and the correlator held
//! that lead of tags, 2.2 GB at two hours of sim time (heaptrack: `Correlator::push`),
//! growing with the run until a day was killed for memory. A correlator can use a party's
//! tags only up to the other party's data (plus its offset range), so what lies further
//! ahead is only held. With this gate the lead is bounded by `max_lead_ps` per link, and
//! the faster source waits in its publisher's backpressure (which must then be lossless for
//! that long: its deadline well above the time the slower source takes to catch up).
//!
//! ```
//! use skyclock_pipeline::lead::LeadGate;
//! use skyclock_wire::{Channel, Party};
//!
//! let mut gate = LeadGate::new(1, 5_000_000_000_000);
//! gate.forwarded(0, Party::A, Channel::Local, 10_000_000_000_000);
//! // B has sent nothing yet: there is nothing to lead, A is not held.
//! assert!(!gate.holds(0, Party::A, Channel::Local));
//! gate.forwarded(0, Party::B, Channel::Local, 2_000_000_000_000);
//! gate.forwarded(0, Party::B, Channel::Remote, 6_000_000_000_000);
//! // A's local channel is 8 s ahead of B's slowest channel: held.
//! assert!(gate.holds(0, Party::A, Channel::Local));
//! gate.forwarded(0, Party::B, Channel::Local, 6_000_000_000_000);
//! assert!(!gate.holds(0, Party::A, Channel::Local));
//! ```

use skyclock_wire::{Channel, Party};

/// Each link's latest forwarded batch end per party and channel, and the largest lead.
#[derive(Debug, Clone)]
pub struct LeadGate {
    max_lead_ps: u64,
    /// `[link][party][channel]`: the end edge of the latest batch forwarded, in that party's
    /// clock, ps (`None` before its first).
    ends_ps: Vec<[[Option<u64>; 2]; 2]>,
}

impl LeadGate {
    /// A gate for `links` links that holds a channel whose forwarded data ends more than
    /// `max_lead_ps` after the other party's slowest channel.
    pub fn new(links: usize, max_lead_ps: u64) -> LeadGate {
        LeadGate {
            max_lead_ps,
            ends_ps: vec![[[None; 2]; 2]; links],
        }
    }

    /// Records that a batch of `link`'s `party` and `channel` ending at `end_ps` (the header's
    /// end edge) was forwarded.
    pub fn forwarded(&mut self, link: usize, party: Party, channel: Channel, end_ps: u64) {
        let e = &mut self.ends_ps[link][party.code() as usize][channel.code() as usize];
        *e = Some(e.map_or(end_ps, |x| x.max(end_ps)));
    }

    /// Forgets a party's ends (a restarted source: its new epoch starts wherever it starts).
    pub fn reset(&mut self, link: usize, party: Party) {
        self.ends_ps[link][party.code() as usize] = [None; 2];
    }

    /// Whether to leave this channel's batches waiting: its data ends more than the largest
    /// lead after the other party's slowest channel. Never before the other party has sent on
    /// both channels (a source that has not started is not waited for).
    pub fn holds(&self, link: usize, party: Party, channel: Channel) -> bool {
        let l = &self.ends_ps[link];
        let p = party.code() as usize;
        let Some(mine) = l[p][channel.code() as usize] else {
            return false;
        };
        match (l[1 - p][0], l[1 - p][1]) {
            (Some(x), Some(y)) => mine > x.min(y).saturating_add(self.max_lead_ps),
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000_000;

    /// Two sources that alternate who is ahead: whichever is more than the lead ahead is held,
    /// the other never, and at most one party of a link is ever held.
    #[test]
    fn only_the_party_ahead_is_held() {
        let mut g = LeadGate::new(2, 5 * S);
        for (a_s, b_s) in [(1, 1), (7, 1), (7, 3), (9, 20), (30, 24), (31, 25)] {
            for c in Channel::ALL {
                g.forwarded(1, Party::A, *c, a_s * S);
                g.forwarded(1, Party::B, *c, b_s * S);
            }
            let (ha, hb) = (
                g.holds(1, Party::A, Channel::Local),
                g.holds(1, Party::B, Channel::Remote),
            );
            assert_eq!(ha, a_s > b_s + 5, "{a_s} {b_s}");
            assert_eq!(hb, b_s > a_s + 5, "{a_s} {b_s}");
            assert!(!(ha && hb));
            // The other link has seen nothing.
            assert!(!g.holds(0, Party::A, Channel::Local));
        }
        // Exactly at the lead: not held.
        let mut g = LeadGate::new(1, 5 * S);
        for c in Channel::ALL {
            g.forwarded(0, Party::B, *c, 10 * S);
        }
        g.forwarded(0, Party::A, Channel::Remote, 15 * S);
        assert!(!g.holds(0, Party::A, Channel::Remote));
        g.forwarded(0, Party::A, Channel::Remote, 15 * S + 1);
        assert!(g.holds(0, Party::A, Channel::Remote));
        g.reset(0, Party::B);
        assert!(!g.holds(0, Party::A, Channel::Remote));
    }
}
