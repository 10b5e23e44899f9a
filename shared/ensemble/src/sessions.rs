//! What the time scale knows of the plan: each link's planned sync sessions and its predicted
//! visibility, from the geometry service, held against the estimates that arrive
//! (docs/timescale.md section 6).
//!
//! - An estimate of a link that the prediction says cannot see its other end (both predicted
//!   states around the estimate's time, each within [`SessionBook::max_state_gap_s`], say not
//!   visible) cannot carry that link's photons: the time scale refuses it, counted.
//! - An estimate outside every planned session of its link (beyond
//!   [`SessionBook::margin_s`]) is counted as unplanned; it is still applied.
//! - A planned session that ends without a locked estimate is **missed**: reported once, as
//!   soon as the time scale has passed its end, so that a link that failed to lock is never
//!   lost without a count. Every closed session is returned, so that a caller can say which
//!   links carried the time scale when.
//!
//! Times are sim time, s; an estimate's time is its reference time on B's clock, which the
//! margin allows to differ from sim time.

use std::collections::BTreeMap;

/// Default of [`SessionBook::margin_s`], s: a session's estimates lie within this of it (an
/// estimate's time is B's clock reading, which every preset keeps within microseconds of sim
/// time over a day; an interval's reference time is its centre).
pub const SESSION_MARGIN_S: f64 = 0.5;
/// Default of [`SessionBook::max_state_gap_s`], s: two predicted states judge the visibility
/// of the times between them only when each is this close to the estimate (the geometry
/// service steps by the scenario's time step, 1 s by default).
pub const MAX_STATE_GAP_S: f64 = 5.0;

/// The visibility the geometry service predicts for a link at an estimate's time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Predicted {
    /// The nodes see each other (at least one state around the time says so).
    Visible,
    /// Both states around the time say the nodes do not see each other.
    NotVisible,
    /// No predicted state close enough on both sides.
    Unknown,
}

/// Where an estimate falls in its link's plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Within a planned session (its index among the link's sessions).
    InSession(u32),
    /// The link has planned sessions, and this estimate lies outside all of them.
    Unplanned,
    /// No session of the link is known (no geometry service, or its plan has not come).
    NoPlan,
}

/// A planned session that has ended (missed when `locked` is 0).
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedSession {
    /// The link.
    pub link: String,
    /// The session's index among the link's sessions.
    pub index: u32,
    /// Start, s of sim time.
    pub start_s: f64,
    /// End, s of sim time.
    pub end_s: f64,
    /// Estimates of any status received in it.
    pub estimates: u64,
    /// Locked estimates in it (not refused).
    pub locked: u64,
}

impl ClosedSession {
    /// Whether the session ended without a locked estimate.
    pub fn missed(&self) -> bool {
        self.locked == 0
    }
}

/// One link's counts against its plan.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct LinkSessions {
    /// Sessions planned (the geometry service's session messages).
    pub planned: u64,
    /// Sessions with at least one locked estimate.
    pub locked: u64,
    /// Sessions that ended without a locked estimate.
    pub missed: u64,
    /// Locked estimates outside every planned session.
    pub unplanned: u64,
    /// Locked estimates refused because the prediction says the link was not visible.
    pub not_visible: u64,
}

#[derive(Debug, Clone)]
struct Planned {
    end_s: f64,
    index: u32,
    estimates: u64,
    locked: u64,
    closed: bool,
}

#[derive(Debug, Clone, Default)]
struct LinkBook {
    /// Planned sessions by start (the key is the start in ns, so that equal starts merge).
    sessions: BTreeMap<i64, Planned>,
    /// Predicted visibility by state time (ns).
    visible: BTreeMap<i64, bool>,
    counts: LinkSessions,
}

/// Each link's planned sessions and predicted visibility, and the estimates against them.
#[derive(Debug, Clone)]
pub struct SessionBook {
    /// How far outside its session an estimate may lie and still belong to it, s.
    pub margin_s: f64,
    /// How far from an estimate a predicted state may be and still judge its visibility, s.
    pub max_state_gap_s: f64,
    links: BTreeMap<String, LinkBook>,
}

impl Default for SessionBook {
    fn default() -> Self {
        SessionBook {
            margin_s: SESSION_MARGIN_S,
            max_state_gap_s: MAX_STATE_GAP_S,
            links: BTreeMap::new(),
        }
    }
}

fn ns(t_s: f64) -> i64 {
    (t_s * 1e9).round() as i64
}

impl SessionBook {
    /// An empty book with a session margin of `margin_s` (and the default state gap).
    pub fn with_margin(margin_s: f64) -> SessionBook {
        SessionBook {
            margin_s,
            ..SessionBook::default()
        }
    }

    /// A planned session of `link` over `[start_s, end_s)`; a session given twice counts once.
    pub fn plan(&mut self, link: &str, index: u32, start_s: f64, end_s: f64) {
        let book = self.links.entry(link.to_owned()).or_default();
        book.sessions.entry(ns(start_s)).or_insert_with(|| {
            book.counts.planned += 1;
            Planned {
                end_s,
                index,
                estimates: 0,
                locked: 0,
                closed: false,
            }
        });
    }

    /// A predicted state of `link` at `t_s`.
    pub fn predicted(&mut self, link: &str, t_s: f64, visible: bool) {
        self.links
            .entry(link.to_owned())
            .or_default()
            .visible
            .insert(ns(t_s), visible);
    }

    /// The predicted visibility of `link` at `t_s`.
    pub fn visibility(&self, link: &str, t_s: f64) -> Predicted {
        let Some(book) = self.links.get(link) else {
            return Predicted::Unknown;
        };
        let t = ns(t_s);
        let gap = ns(self.max_state_gap_s);
        let before = book.visible.range(..=t).next_back();
        let after = book.visible.range(t..).next();
        match (before, after) {
            (Some((&tb, &vb)), Some((&ta, &va))) if t - tb <= gap && ta - t <= gap => {
                if vb || va {
                    Predicted::Visible
                } else {
                    Predicted::NotVisible
                }
            }
            _ => Predicted::Unknown,
        }
    }

    /// Where an estimate of `link` at `t_s` falls, counted: `locked` says whether it is a
    /// locked estimate. A locked estimate predicted not visible is counted as refused (the
    /// caller leaves it out) and does not serve its session.
    pub fn estimate(&mut self, link: &str, t_s: f64, locked: bool) -> (Placement, Predicted) {
        let predicted = self.visibility(link, t_s);
        let margin = ns(self.margin_s);
        let t = ns(t_s);
        let book = self.links.entry(link.to_owned()).or_default();
        let refused = locked && predicted == Predicted::NotVisible;
        if refused {
            book.counts.not_visible += 1;
        }
        if book.sessions.is_empty() {
            return (Placement::NoPlan, predicted);
        }
        let hit = book
            .sessions
            .range_mut(..=t + margin)
            .next_back()
            .filter(|(_, s)| t <= ns(s.end_s) + margin);
        let placement = match hit {
            Some((_, s)) => {
                s.estimates += 1;
                if locked && !refused {
                    s.locked += 1;
                }
                Placement::InSession(s.index)
            }
            None => {
                if locked && !refused {
                    book.counts.unplanned += 1;
                }
                Placement::Unplanned
            }
        };
        (placement, predicted)
    }

    /// Closes every session (of `link`, or of every link with `None`) that ended, with the
    /// margin, before `t_s`, and returns them, each once, in order of their start; those
    /// without a locked estimate are [`ClosedSession::missed`]. `f64::INFINITY` closes them
    /// all (at the end of a run).
    pub fn close_before(&mut self, link: Option<&str>, t_s: f64) -> Vec<ClosedSession> {
        let mut closed = Vec::new();
        for (name, book) in &mut self.links {
            if link.is_some_and(|l| l != name) {
                continue;
            }
            for (&start, s) in &mut book.sessions {
                if s.closed || s.end_s + self.margin_s >= t_s {
                    continue;
                }
                s.closed = true;
                if s.locked > 0 {
                    book.counts.locked += 1;
                } else {
                    book.counts.missed += 1;
                }
                closed.push(ClosedSession {
                    link: name.clone(),
                    index: s.index,
                    start_s: start as f64 * 1e-9,
                    end_s: s.end_s,
                    estimates: s.estimates,
                    locked: s.locked,
                });
            }
        }
        closed.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        closed
    }

    /// Forgets predicted states more than [`SessionBook::max_state_gap_s`] before `t_s`: no
    /// estimate that old is judged any more.
    pub fn forget_states_before(&mut self, t_s: f64) {
        let keep = ns(t_s - self.max_state_gap_s);
        for book in self.links.values_mut() {
            book.visible = book.visible.split_off(&keep);
        }
    }

    /// `link`'s counts (all zero for a link never seen).
    pub fn counts(&self, link: &str) -> LinkSessions {
        self.links.get(link).map(|b| b.counts).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_serve_their_sessions_and_a_session_without_a_lock_is_missed_once() {
        let mut b = SessionBook::default();
        for k in 0..3u32 {
            b.plan(
                "l",
                k,
                100.0 + 10.0 * f64::from(k),
                102.0 + 10.0 * f64::from(k),
            );
        }
        b.plan("l", 0, 100.0, 102.0); // given again: counted once
        assert_eq!(b.estimate("l", 100.05, true).0, Placement::InSession(0));
        assert_eq!(b.estimate("l", 102.4, true).0, Placement::InSession(0)); // margin
        assert_eq!(b.estimate("l", 111.0, false).0, Placement::InSession(1)); // not locked
        assert_eq!(b.estimate("l", 105.0, true).0, Placement::Unplanned);
        assert_eq!(b.estimate("other", 1.0, true).0, Placement::NoPlan);
        // Session 1 has ended (with the margin) by 113 s; session 2 has not.
        assert!(b.close_before(Some("other"), 113.0).is_empty());
        let closed = b.close_before(Some("l"), 113.0);
        assert_eq!(closed.len(), 2);
        assert_eq!(
            (closed[0].index, closed[0].locked, closed[0].missed()),
            (0, 2, false)
        );
        assert_eq!(
            (closed[1].index, closed[1].estimates, closed[1].missed()),
            (1, 1, true)
        );
        assert!(b.close_before(None, 113.0).is_empty(), "reported once");
        let closed = b.close_before(None, f64::INFINITY);
        assert_eq!(closed.iter().map(|m| m.index).collect::<Vec<_>>(), [2]);
        assert!(closed[0].missed());
        assert_eq!(
            b.counts("l"),
            LinkSessions {
                planned: 3,
                locked: 1,
                missed: 2,
                unplanned: 1,
                not_visible: 0
            }
        );
    }

    #[test]
    fn an_estimate_is_refused_only_where_both_states_around_it_say_not_visible() {
        let mut b = SessionBook::default();
        for (t, v) in [(10.0, true), (11.0, false), (12.0, false), (30.0, false)] {
            b.predicted("l", t, v);
        }
        assert_eq!(b.visibility("l", 10.5), Predicted::Visible);
        assert_eq!(b.visibility("l", 11.5), Predicted::NotVisible);
        assert_eq!(b.visibility("l", 12.0), Predicted::NotVisible);
        assert_eq!(b.visibility("l", 20.0), Predicted::Unknown); // states 8 and 10 s away
        assert_eq!(b.visibility("l", 9.0), Predicted::Unknown); // none before
        assert_eq!(b.visibility("x", 11.5), Predicted::Unknown);
        b.plan("l", 0, 10.0, 13.0);
        assert_eq!(
            b.estimate("l", 11.5, true),
            (Placement::InSession(0), Predicted::NotVisible)
        );
        assert_eq!(b.counts("l").not_visible, 1);
        // The refused estimate did not serve the session.
        assert!(b.close_before(None, f64::INFINITY)[0].missed());
        b.forget_states_before(20.0);
        assert_eq!(b.visibility("l", 11.5), Predicted::Unknown);
    }
}
