//! The links a station pair needs from a constellation, and when each must run a sync session:
//! the schedule of the live master clock (`scripts/run --master-clock`, docs/timescale.md
//! section 10).
//!
//! The day is cut into slots of one session period. In each slot every link of one chain from
//! station A to station B runs one session, all at the same start, so that the chain ties the
//! two stations at one instant and no node's unknown frequency enters between its links. For
//! each candidate start in the slot (every grid step):
//! - each station takes the satellite with the smallest worst t_bin over the session (model.md
//!   sections 1 and 3);
//! - the two satellites are joined along the fewest orbits: across each neighbouring-orbit edge
//!   by the conjugate link with the smallest worst t_bin over the session (model.md section 4;
//!   they peak every few minutes), and within each orbit by the shorter way round its ring of
//!   neighbour links (same-orbit links have `v_rad = 0`: their t_bin is the floor).
//!
//! The chain's t_bin is the worst of its ground and conjugate links; the slot takes the start
//! with the smallest, and is served only if that is below [`ScheduleParams::max_t_bin_s`]
//! (3 ns by default: the sky model's sub-ns event threshold, 1 ns, model.md section 5, is
//! seldom met by every link of a chain at once; the live pipeline measures what it achieves). An orbit whose neighbours do not see each other leaves the pair unserved.
//!
//! The plan reads only the sky model's t_bin rows ([`DayAnalysis`]), so it is what the
//! ground segment of a real constellation could compute ahead from its predicted orbits.

use std::collections::VecDeque;

use crate::constellation::SatId;
use crate::link::Link;
use crate::trace::DayAnalysis;
#[cfg(doc)]
use crate::trace::EVENT_THRESHOLD_S;

/// The schedule's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduleParams {
    /// Start of the schedule, s of sim time (on the day analysis' grid).
    pub start_s: f64,
    /// Length of the schedule, s.
    pub duration_s: f64,
    /// Length of one sync session, s.
    pub session_s: f64,
    /// Length of a slot (one session of each needed link per slot), s.
    pub period_s: f64,
    /// A slot is served only by a chain whose worst t_bin over the session is below this, s.
    /// The sky model's sub-ns event threshold is 1 ns ([`EVENT_THRESHOLD_S`]), but a chain
    /// needs all its links at one instant, and the conjugate links' sub-ns peaks seldom
    /// coincide: on the master clock the best chain of a slot is at 1.4 to 2.2 ns. The live
    /// pipeline then measures what the chain achieves; [`DEFAULT_MAX_CHAIN_T_BIN_S`] is 3 ns.
    pub max_t_bin_s: f64,
}

/// The default of [`ScheduleParams::max_t_bin_s`], s.
pub const DEFAULT_MAX_CHAIN_T_BIN_S: f64 = 3e-9;

/// One link of the plan and the starts of its sessions.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedLink {
    /// The link's ends.
    pub link: Link,
    /// Start of each session, s of sim time, ascending; each lasts `session_s`.
    pub sessions_s: Vec<f64>,
}

/// One slot: whether the pair is served, and by which links.
#[derive(Debug, Clone, PartialEq)]
pub struct Slot {
    /// Start of the slot, s.
    pub start_s: f64,
    /// Indices into [`PairSchedule::links`] of the links that run in this slot (station A's
    /// ground link first, then the path, then station B's); empty when the slot is unserved.
    pub links: Vec<usize>,
    /// Why the slot is unserved, or `None`.
    pub unserved: Option<String>,
}

/// The schedule of a station pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairSchedule {
    /// Every link that runs at least one session, in order of first use.
    pub links: Vec<PlannedLink>,
    /// The slots, in time order.
    pub slots: Vec<Slot>,
}

impl PairSchedule {
    /// Number of sessions over all links.
    pub fn sessions(&self) -> usize {
        self.links.iter().map(|l| l.sessions_s.len()).sum()
    }

    /// Number of slots in which the pair is served.
    pub fn served_slots(&self) -> usize {
        self.slots.iter().filter(|s| s.unserved.is_none()).count()
    }
}

/// Errors of [`pair_schedule`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// A parameter is out of range.
    #[error("{0}")]
    Parameter(String),
}

/// The schedule of the pair of stations `a` and `b` (indices into [`DayAnalysis::stations`]).
pub fn pair_schedule(
    day: &DayAnalysis,
    a: usize,
    b: usize,
    p: &ScheduleParams,
) -> Result<PairSchedule, ScheduleError> {
    let grid = &day.scenario.time;
    let bad = |m: String| Err(ScheduleError::Parameter(m));
    if !(p.session_s > 0.0 && p.session_s <= p.period_s) {
        return bad(format!(
            "the session ({} s) must be positive and no longer than its period ({} s)",
            p.session_s, p.period_s
        ));
    }
    let (first, last) = (grid.start_s, grid.start_s + day.steps as f64 * grid.step_s);
    if p.start_s < first || p.start_s + p.duration_s > last + 1e-9 || p.duration_s <= 0.0 {
        return bad(format!(
            "the schedule [{}, {}] s must lie within the scenario's time grid [{first}, {last}] s",
            p.start_s,
            p.start_s + p.duration_s
        ));
    }
    let index = |t: f64| ((t - grid.start_s) / grid.step_s).round() as usize;
    let len = ((p.session_s / grid.step_s).ceil() as usize).max(1);
    let thr = p.max_t_bin_s as f32;
    let mut sched = PairSchedule {
        links: Vec::new(),
        slots: Vec::new(),
    };
    let mut slot_start = p.start_s;
    while slot_start + p.session_s <= p.start_s + p.duration_s + 1e-9 {
        let slot_end = (slot_start + p.period_s).min(p.start_s + p.duration_s);
        let (from, to) = (index(slot_start), index(slot_end - p.session_s));
        let to = to.min(day.steps.saturating_sub(len));
        let mut best: Option<(f32, usize, Vec<Link>)> = None;
        let mut why = String::from("the slot is shorter than a session");
        for start in from..=to {
            match chain_at(day, a, b, start, len) {
                Ok((worst, chain)) => {
                    if best.as_ref().is_none_or(|b| worst < b.0) {
                        best = Some((worst, start, chain));
                    }
                }
                Err(e) => why = e,
            }
        }
        let (unserved, sessions) = match best {
            Some((worst, start, chain)) if worst < thr => (None, (start, chain)),
            Some((worst, _, _)) => (
                Some(format!(
                    "the best chain's worst t_bin is {:.2} ns, above {:.2} ns",
                    worst as f64 * 1e9,
                    p.max_t_bin_s * 1e9
                )),
                (0, Vec::new()),
            ),
            None => (Some(why), (0, Vec::new())),
        };
        let mut used = Vec::new();
        let start_s = grid.time_s(sessions.0);
        for link in sessions.1 {
            let i = match sched.links.iter().position(|l| l.link == link) {
                Some(i) => i,
                None => {
                    sched.links.push(PlannedLink {
                        link,
                        sessions_s: Vec::new(),
                    });
                    sched.links.len() - 1
                }
            };
            // A link that serves twice in one chain (never on a shortest path) runs once.
            if !used.contains(&i) {
                sched.links[i].sessions_s.push(start_s);
                used.push(i);
            }
        }
        sched.slots.push(Slot {
            start_s: slot_start,
            links: used,
            unserved,
        });
        slot_start += p.period_s;
    }
    Ok(sched)
}

/// The worst t_bin over a session of `len` steps from grid step `start` of a row (NaN and
/// infinity count as worst).
fn worst_over(row: &[f32], start: usize, len: usize) -> f32 {
    row[start..start + len]
        .iter()
        .fold(0f32, |m, &v| if v > m || v.is_nan() { v } else { m })
}

/// The chain from station `a` to station `b` for a session of `len` steps from grid step
/// `start`, and its worst t_bin (the worst of its ground and conjugate links); or why there
/// is none. See the module documentation.
fn chain_at(
    day: &DayAnalysis,
    a: usize,
    b: usize,
    start: usize,
    len: usize,
) -> Result<(f32, Vec<Link>), String> {
    let c = &day.constellation;
    let mut ends = Vec::new();
    for st in [a, b] {
        let best = (0..c.len())
            .map(|f| (c.id(f), worst_over(day.ground_row(st, c.id(f)), start, len)))
            .filter(|(_, w)| w.is_finite())
            .min_by(|x, y| x.1.total_cmp(&y.1));
        match best {
            Some(e) => ends.push(e),
            None => {
                return Err(format!(
                    "{} sees no satellite for a whole session",
                    day.stations[st].name
                ))
            }
        }
    }
    let (path, path_worst) = sat_path(day, ends[0].0, ends[1].0, start, len)?;
    let mut chain = vec![Link::Ground {
        station: day.stations[a].clone(),
        sat: ends[0].0,
    }];
    chain.extend(path);
    chain.push(Link::Ground {
        station: day.stations[b].clone(),
        sat: ends[1].0,
    });
    Ok((ends[0].1.max(ends[1].1).max(path_worst), chain))
}

/// The links joining satellites `x` and `y` for a session of `len` steps from grid step
/// `start`, and the worst t_bin of their conjugate links; or why there are none. See the module
/// documentation.
fn sat_path(
    day: &DayAnalysis,
    x: SatId,
    y: SatId,
    start: usize,
    len: usize,
) -> Result<(Vec<Link>, f32), String> {
    let c = &day.constellation;
    // The orbits along the fewest edges (the seam is an edge where the scenario enables it).
    let mut prev = vec![usize::MAX; c.orbits];
    prev[x.orbit] = x.orbit;
    let mut queue = VecDeque::from([x.orbit]);
    while let Some(m) = queue.pop_front() {
        for l in &day.inter_orbit {
            for (u, v) in [(l.a.orbit, l.b.orbit), (l.b.orbit, l.a.orbit)] {
                if u == m && prev[v] == usize::MAX {
                    prev[v] = m;
                    queue.push_back(v);
                }
            }
        }
    }
    if prev[y.orbit] == usize::MAX {
        return Err(format!(
            "no inter-orbit edges join orbits {} and {}",
            x.orbit, y.orbit
        ));
    }
    let mut orbits = vec![y.orbit];
    while *orbits.last().unwrap() != x.orbit {
        orbits.push(prev[*orbits.last().unwrap()]);
    }
    orbits.reverse();
    let mut out = Vec::new();
    let mut worst = 0f32;
    let mut here = x;
    for w in orbits.windows(2) {
        let (m, n) = (w[0], w[1]);
        let best = day
            .inter_orbit
            .iter()
            .enumerate()
            .filter(|(_, l)| (l.a.orbit, l.b.orbit) == (m.min(n), m.max(n)))
            .map(|(i, l)| (l, worst_over(day.isl_row(i), start, len)))
            .filter(|(_, v)| v.is_finite())
            .min_by(|p, q| p.1.total_cmp(&q.1));
        let Some((l, v)) = best else {
            return Err(format!(
                "no conjugate link between orbits {m} and {n} is in view for a whole session"
            ));
        };
        worst = worst.max(v);
        let (enter, leave) = if l.a.orbit == m {
            (l.a, l.b)
        } else {
            (l.b, l.a)
        };
        out.extend(ring_path(day, here, enter)?);
        out.push(Link::between_sats(l.a, l.b));
        here = leave;
    }
    out.extend(ring_path(day, here, y)?);
    Ok((out, worst))
}

/// The neighbour links from `x` to `y` of one orbit, the shorter way round its ring.
fn ring_path(day: &DayAnalysis, x: SatId, y: SatId) -> Result<Vec<Link>, String> {
    debug_assert_eq!(x.orbit, y.orbit);
    if x == y {
        return Ok(Vec::new());
    }
    if !day.orbit_connected[x.orbit] {
        return Err(format!(
            "the neighbouring satellites of orbit {} do not see each other",
            x.orbit
        ));
    }
    let n = day.constellation.sats_per_orbit;
    let forward = (y.index + n - x.index) % n;
    let (steps, dir) = if forward <= n - forward {
        (forward, 1)
    } else {
        (n - forward, n - 1)
    };
    let mut out = Vec::new();
    let mut k = x.index;
    for _ in 0..steps {
        let next = (k - 1 + dir) % n + 1;
        let (u, v) = (
            SatId {
                orbit: x.orbit,
                index: k,
            },
            SatId {
                orbit: x.orbit,
                index: next,
            },
        );
        out.push(Link::between_sats(u, v));
        k = next;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::constellation::Station;
    use crate::scenario::Scenario;

    fn day(hours: f64) -> DayAnalysis {
        let mut s = Scenario::builtin("master-clock").unwrap();
        s.time.duration_s = hours * 3600.0;
        let st = ["New York", "Madrid"]
            .iter()
            .map(|n| Station::parse(n, &s).unwrap())
            .collect();
        DayAnalysis::compute(&s, st, &())
    }

    #[test]
    fn every_served_slot_is_a_chain_from_one_city_to_the_other() {
        let d = day(6.0);
        let p = ScheduleParams {
            start_s: 0.0,
            duration_s: 6.0 * 3600.0,
            session_s: 2.0,
            period_s: 600.0,
            max_t_bin_s: DEFAULT_MAX_CHAIN_T_BIN_S,
        };
        let s = pair_schedule(&d, 0, 1, &p).unwrap();
        assert_eq!(s.slots.len(), 36);
        assert!(s.served_slots() > 0);
        for slot in &s.slots {
            if slot.unserved.is_some() {
                assert!(slot.links.is_empty());
                continue;
            }
            // Walk the chain: New York, satellites, Madrid; each link joins the previous end.
            let links: Vec<&Link> = slot.links.iter().map(|&i| &s.links[i].link).collect();
            let Link::Ground { station, sat } = links[0] else {
                panic!("{links:?}")
            };
            assert_eq!(station.name, "New York");
            let mut end = *sat;
            for l in &links[1..links.len() - 1] {
                let Link::Sat { a, b } = l else {
                    panic!("{l:?}")
                };
                end = if *a == end {
                    *b
                } else {
                    assert_eq!(*b, end, "{links:?}");
                    *a
                };
            }
            let Link::Ground { station, sat } = links[links.len() - 1] else {
                panic!("{links:?}")
            };
            assert_eq!((station.name.as_str(), *sat), ("Madrid", end));
            // Every link of the slot runs one session, all at one start within the slot.
            let starts: Vec<f64> = slot
                .links
                .iter()
                .map(|&i| {
                    *s.links[i]
                        .sessions_s
                        .iter()
                        .find(|&&t| t >= slot.start_s && t < slot.start_s + p.period_s)
                        .unwrap()
                })
                .collect();
            assert!(starts.iter().all(|&t| t == starts[0]), "{starts:?}");
            assert!(starts[0] + p.session_s <= slot.start_s + p.period_s + 1e-9);
        }
    }

    #[test]
    fn the_worst_of_a_session_is_its_largest_t_bin() {
        let row = [5.0, 4.0, 1.0, 0.5, 0.7, 3.0, f32::INFINITY];
        assert_eq!(worst_over(&row, 2, 3), 1.0);
        assert_eq!(worst_over(&row, 4, 3), f32::INFINITY);
        assert!(worst_over(&[0.1, f32::NAN], 0, 2).is_nan());
    }
}
