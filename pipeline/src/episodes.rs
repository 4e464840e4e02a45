//! Episodes: the turns of different drones that belong to one manoeuvre.
//!
//! A manoeuvre spreads through the swarm hop by hop, so its turns follow each other, and each
//! drone turns at most once in it. Turns are taken in time order; wherever a drone would turn a
//! second time, the episode is split at the longest gap between those two turns (the pause
//! between two manoeuvres). A pause long against the cascades themselves also splits, even
//! without a repeat (for example when few drones were seen in both manoeuvres): a gap longer
//! than [`PAUSE_FACTOR`] times the typical longest gap inside an episode. Thresholds are
//! learned from the data, not fixed in seconds: a star's followers turn within a fraction of a
//! second of each other while a long line takes seconds per hop. The first turn of an episode
//! is its initiator.

use std::collections::HashSet;

use crate::turns::TurnEvent;

/// The turns of one manoeuvre, in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The turns; each drone at most once.
    pub turns: Vec<TurnEvent>,
}

impl Episode {
    /// Whether more than one drone turned: only then does the episode say who passed the
    /// manoeuvre to whom.
    pub fn is_cascade(&self) -> bool {
        self.turns.len() >= 2
    }

    /// The initiator: the drone that turned first.
    pub fn initiator(&self) -> Option<&str> {
        self.turns.first().map(|t| t.drone.as_str())
    }

    /// Time of the first turn, seconds.
    pub fn start_s(&self) -> f64 {
        self.turns.first().map_or(0.0, |t| t.t)
    }

    /// Time of the last turn, seconds.
    pub fn end_s(&self) -> f64 {
        self.turns.last().map_or(0.0, |t| t.t)
    }
}

/// A gap longer than this many times the typical longest in-episode gap is a pause.
pub const PAUSE_FACTOR: f64 = 3.0;

/// Groups turns (any order) into episodes, in time order.
pub fn episodes_from_turns(turns: &[TurnEvent]) -> Vec<Episode> {
    let mut sorted: Vec<TurnEvent> = turns.to_vec();
    sorted.sort_by(|a, b| a.t.total_cmp(&b.t));
    if sorted.is_empty() {
        return Vec::new();
    }
    let groups = split_repeats(sorted);
    // The typical longest gap inside an episode: the lower median over episodes, so that a
    // minority of merged episodes does not raise it.
    let mut longest: Vec<f64> = groups
        .iter()
        .filter(|g| g.len() >= 2)
        .map(|g| g.windows(2).map(|w| w[1].t - w[0].t).fold(0.0, f64::max))
        .collect();
    longest.sort_by(f64::total_cmp);
    let pause = longest
        .get(longest.len().saturating_sub(1) / 2)
        .map_or(f64::INFINITY, |m| PAUSE_FACTOR * m.max(1e-3));
    let mut out = Vec::new();
    for group in groups {
        let mut current: Vec<TurnEvent> = Vec::new();
        for turn in group {
            if current.last().is_some_and(|last| turn.t - last.t > pause) {
                out.push(Episode {
                    turns: std::mem::take(&mut current),
                });
            }
            current.push(turn);
        }
        out.push(Episode { turns: current });
    }
    out
}

/// Where the run from `start` must be cut: after the longest gap between the first repeated
/// drone's two turns. `None` when no drone repeats.
fn first_cut(group: &[TurnEvent], start: usize) -> Option<usize> {
    let mut seen: HashSet<&str> = HashSet::new();
    let k = (start..group.len()).find(|&k| !seen.insert(group[k].drone.as_str()))?;
    let first = (start..k)
        .rev()
        .find(|&i| group[i].drone == group[k].drone)
        .unwrap_or(start);
    let s = (first..k)
        .max_by(|&a, &b| (group[a + 1].t - group[a].t).total_cmp(&(group[b + 1].t - group[b].t)))
        .unwrap_or(first);
    Some(s + 1)
}

/// Splits a run of turns wherever a drone repeats, at the longest gap between the two turns.
fn split_repeats(group: Vec<TurnEvent>) -> Vec<Vec<TurnEvent>> {
    // Cut points as indices first (each scan goes from the last cut to the first repeat),
    // then the groups, so the work stays linear in the turns.
    let mut cuts = Vec::new();
    let mut start = 0;
    while let Some(cut) = first_cut(&group, start) {
        cuts.push(cut);
        start = cut;
    }
    let mut out = Vec::with_capacity(cuts.len() + 1);
    let mut rest = group.into_iter();
    let mut at = 0;
    for cut in cuts {
        out.push(rest.by_ref().take(cut - at).collect());
        at = cut;
    }
    out.push(rest.collect());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn turn(drone: &str, t: f64) -> TurnEvent {
        TurnEvent::seen(drone, t)
    }

    fn shape(eps: &[Episode]) -> Vec<Vec<&str>> {
        eps.iter()
            .map(|e| e.turns.iter().map(|t| t.drone.as_str()).collect())
            .collect()
    }

    #[test]
    fn long_pauses_separate_manoeuvres() {
        let turns = [
            turn("a", 10.0),
            turn("b", 11.0),
            turn("c", 11.2),
            turn("a", 30.0),
            turn("c", 30.9),
            turn("b", 32.0),
        ];
        let eps = episodes_from_turns(&turns);
        assert_eq!(shape(&eps), [vec!["a", "b", "c"], vec!["a", "c", "b"]]);
        assert_eq!(eps[1].initiator(), Some("a"));
        assert_eq!((eps[0].start_s(), eps[0].end_s()), (10.0, 11.2));
    }

    #[test]
    fn a_drone_turning_twice_splits_even_without_a_clear_pause() {
        // Slow cascades: within-episode gaps of 2 s, between-episode gaps of 3 s.
        let turns = [
            turn("a", 0.0),
            turn("b", 2.0),
            turn("c", 4.0),
            turn("a", 7.0),
            turn("b", 9.0),
            turn("c", 11.0),
        ];
        let eps = episodes_from_turns(&turns);
        assert_eq!(shape(&eps), [vec!["a", "b", "c"], vec!["a", "b", "c"]]);
    }

    #[test]
    fn a_long_pause_splits_even_without_a_repeat() {
        let turns = [
            turn("a", 0.0),
            turn("b", 1.0),
            turn("c", 1.5),
            turn("a", 20.0),
            turn("c", 21.0),
            turn("b", 22.0),
            turn("d", 40.0),
            turn("e", 41.0),
        ];
        let eps = episodes_from_turns(&turns);
        assert_eq!(
            shape(&eps),
            [vec!["a", "b", "c"], vec!["a", "c", "b"], vec!["d", "e"]]
        );
    }

    #[test]
    fn one_manoeuvre_stays_whole() {
        let turns = [
            turn("a", 0.0),
            turn("b", 0.1),
            turn("c", 1.5),
            turn("d", 1.6),
        ];
        assert_eq!(episodes_from_turns(&turns).len(), 1);
        assert!(episodes_from_turns(&[]).is_empty());
    }
}
