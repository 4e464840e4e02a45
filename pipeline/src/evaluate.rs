//! Scoring against the ground truth (README, "Scoring").
//!
//! - Turns: a detected turn is a true positive when a truth turn of the same drone lies within
//!   ±[`TURN_TOLERANCE_S`] (the paper's rule); each truth turn matches at most once, and the
//!   matching is maximal. Precision = TP/(TP+FP), recall = TP/(TP+FN), accuracy =
//!   (TP+TN)/(TP+TN+FP+FN) with TN counted over [`TN_BIN_S`] bins, per drone, that hold neither a
//!   detected nor a truth turn.
//! - Edges: precision, recall and F1 on undirected links; per segment when the truth has
//!   segments (each truth segment against the found segment that overlaps it most, summed).
//! - Verdict: whether the found topology equals the truth's, and, with segments, the fraction of
//!   the flight's time over which the found topology is the true one.
//!
//! A ratio whose denominator is zero is 1 when there was nothing to find and nothing was
//! found, else 0: an empty answer never scores as perfect against a non-empty truth.

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use crate::topology::{Edge, Topology};
use crate::truth::{Truth, TruthSegment};

/// The paper's matching window for turn events, seconds (either side).
pub const TURN_TOLERANCE_S: f64 = 2.0;
/// The width of the bins over which true negatives are counted, seconds.
pub const TN_BIN_S: f64 = 1.0;

/// Turn-event scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TurnScore {
    /// Detected turns matched to a truth turn.
    pub tp: usize,
    /// Detected turns with no truth turn.
    pub fp: usize,
    /// Truth turns with no detected turn.
    #[serde(rename = "fn")]
    pub fn_: usize,
    /// Per-drone time bins with neither.
    pub tn: usize,
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / (TP + FN).
    pub recall: f64,
    /// (TP + TN) / (TP + TN + FP + FN).
    pub accuracy: f64,
}

/// Link scores on undirected edges.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EdgeScore {
    /// Found links that are true.
    pub tp: usize,
    /// Found links that are not.
    pub fp: usize,
    /// True links not found.
    #[serde(rename = "fn")]
    pub fn_: usize,
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / (TP + FN).
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
}

/// A found interval of constant topology, as the analysis reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct FoundSegment {
    /// Start, seconds.
    pub start_s: f64,
    /// End, seconds.
    pub end_s: f64,
    /// The topology found.
    pub topology: Topology,
    /// The links found.
    pub edges: Vec<Edge>,
}

/// Scores over the truth's segments.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentScore {
    /// Links, summed over truth segments.
    pub edges: EdgeScore,
    /// Fraction of the truth segments' total time over which the found topology is the true one.
    pub agreement: f64,
}

/// What an analysis found, in the terms the truth can judge.
#[derive(Debug, Clone, PartialEq)]
pub struct Findings {
    /// Detected turns: drone label and time, seconds.
    pub turns: Vec<(String, f64)>,
    /// The communication links found.
    pub edges: Vec<Edge>,
    /// The verdict.
    pub topology: Topology,
    /// The topology over time.
    pub segments: Vec<FoundSegment>,
}

/// Every score of one analysis against its truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Turn events.
    pub turns: TurnScore,
    /// Links: per segment when the truth has segments, else against the truth's edges.
    pub edges: EdgeScore,
    /// The true topology (of the first segment when there are several).
    pub truth_topology: Topology,
    /// Whether the verdict equals it.
    pub verdict_correct: bool,
    /// Segment scores, when the truth has segments.
    pub segments: Option<SegmentScore>,
    /// Tracking against the true positions, for stereo clips that carry them.
    pub tracking: Option<TrackingScore>,
}

/// Scores an analysis against its truth over the flight `[start_s, end_s)`.
pub fn evaluate(found: &Findings, truth: &Truth, start_s: f64, end_s: f64) -> Evaluation {
    let drones = truth.drone_labels();
    let turns = score_turns(
        found.turns.iter().map(|(d, t)| (d.as_str(), *t)),
        truth.turns.iter().map(|t| (t.drone.as_str(), t.t)),
        &drones,
        start_s,
        end_s,
    );
    let segments =
        (!truth.segments.is_empty()).then(|| score_segments(&found.segments, &truth.segments));
    let edges = match &segments {
        Some(s) => s.edges,
        None => score_edges(&found.edges, &truth.edges),
    };
    Evaluation {
        turns,
        edges,
        truth_topology: truth.topology,
        verdict_correct: found.topology == truth.topology,
        segments,
        tracking: None,
    }
}

/// Matches detected turns to truth turns (same drone, within ±[`TURN_TOLERANCE_S`], each truth
/// turn once) and counts true negatives over the `drones`' 1 s bins in `[start_s, end_s)`.
pub fn score_turns<'a>(
    detected: impl IntoIterator<Item = (&'a str, f64)>,
    truth: impl IntoIterator<Item = (&'a str, f64)>,
    drones: &[String],
    start_s: f64,
    end_s: f64,
) -> TurnScore {
    let mut by_drone: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for d in drones {
        by_drone.entry(d.as_str()).or_default();
    }
    for (d, t) in detected {
        by_drone.entry(d).or_default().0.push(t);
    }
    for (d, t) in truth {
        by_drone.entry(d).or_default().1.push(t);
    }
    let bins = if end_s > start_s {
        ((end_s - start_s) / TN_BIN_S).ceil() as usize
    } else {
        0
    };
    let (mut tp, mut fp, mut fn_, mut tn) = (0, 0, 0, 0);
    for (det, tru) in by_drone.values_mut() {
        det.sort_by(f64::total_cmp);
        tru.sort_by(f64::total_cmp);
        let matched = match_sorted(det, tru, TURN_TOLERANCE_S);
        tp += matched;
        fp += det.len() - matched;
        fn_ += tru.len() - matched;
        let occupied: BTreeSet<usize> = det
            .iter()
            .chain(tru.iter())
            .filter(|&&t| t >= start_s && t < end_s)
            .map(|&t| ((t - start_s) / TN_BIN_S) as usize)
            .collect();
        tn += bins - occupied.len().min(bins);
    }
    TurnScore {
        tp,
        fp,
        fn_,
        tn,
        precision: ratio(tp, tp + fp, fn_ == 0),
        recall: ratio(tp, tp + fn_, fp == 0),
        accuracy: ratio(tp + tn, tp + tn + fp + fn_, true),
    }
}

/// The largest number of pairs (a, b), each used once, with |a − b| ≤ tol, for sorted inputs.
/// Greedy in time order is optimal for this interval structure.
fn match_sorted(a: &[f64], b: &[f64], tol: f64) -> usize {
    let (mut i, mut j, mut n) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        if (a[i] - b[j]).abs() <= tol {
            n += 1;
            i += 1;
            j += 1;
        } else if a[i] < b[j] {
            i += 1;
        } else {
            j += 1;
        }
    }
    n
}

/// Compares found links with true links, both undirected; repeated links count once.
pub fn score_edges(found: &[Edge], truth: &[Edge]) -> EdgeScore {
    let found: BTreeSet<(String, String)> = found.iter().map(Edge::undirected).collect();
    let truth: BTreeSet<(String, String)> = truth.iter().map(Edge::undirected).collect();
    edge_score(
        found.intersection(&truth).count(),
        found.difference(&truth).count(),
        truth.difference(&found).count(),
    )
}

fn edge_score(tp: usize, fp: usize, fn_: usize) -> EdgeScore {
    let precision = ratio(tp, tp + fp, fn_ == 0);
    let recall = ratio(tp, tp + fn_, fp == 0);
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    EdgeScore {
        tp,
        fp,
        fn_,
        precision,
        recall,
        f1,
    }
}

/// Scores each truth segment against the found segment that overlaps it most (links summed over
/// segments), and the fraction of time over which the found topology is the true one.
pub fn score_segments(found: &[FoundSegment], truth: &[TruthSegment]) -> SegmentScore {
    let overlap = |a0: f64, a1: f64, b0: f64, b1: f64| (a1.min(b1) - a0.max(b0)).max(0.0);
    let (mut tp, mut fp, mut fn_) = (0, 0, 0);
    let (mut agree, mut total) = (0.0, 0.0);
    for ts in truth {
        total += ts.end_s - ts.start_s;
        let best = found
            .iter()
            .map(|fs| (overlap(ts.start_s, ts.end_s, fs.start_s, fs.end_s), fs))
            .filter(|(o, _)| *o > 0.0)
            .max_by(|a, b| a.0.total_cmp(&b.0));
        let s = score_edges(best.map_or(&[][..], |(_, fs)| &fs.edges), &ts.edges);
        tp += s.tp;
        fp += s.fp;
        fn_ += s.fn_;
        agree += found
            .iter()
            .filter(|fs| fs.topology == ts.topology)
            .map(|fs| overlap(ts.start_s, ts.end_s, fs.start_s, fs.end_s))
            .sum::<f64>();
    }
    SegmentScore {
        edges: edge_score(tp, fp, fn_),
        agreement: if total > 0.0 { agree / total } else { 0.0 },
    }
}

/// Tracking against true tracks (identities may be named differently).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingScore {
    /// Root-mean-square distance of matched points, metres.
    pub rmse_m: f64,
    /// Times a true drone's matched track changed.
    pub id_switches: usize,
    /// 1 − (misses + false tracks + switches) / true points.
    pub mota: f64,
    /// Identity F1: 2·IDTP / (true points + tracked points), with each track given to one true
    /// drone for the whole flight (the assignment that maximises IDTP, the points within the
    /// distance of the drone they are given to).
    pub idf1: f64,
    /// Tracks per true drone: the distinct tracks matched to each true drone over the flight,
    /// averaged over the drones matched at all (1.0 when every drone kept one track).
    pub fragmentation: f64,
    /// Matched points.
    pub matched: usize,
    /// True points (every sample of every drone, hidden ones included).
    pub truth_points: usize,
    /// Tracked points.
    pub tracked_points: usize,
}

/// The points of each frame (keyed by microsecond): (track index, position).
type Frames = BTreeMap<i64, Vec<(usize, [f64; 3])>>;

fn frames(tracks: &crate::Tracks) -> Frames {
    let mut m: Frames = BTreeMap::new();
    for (i, tr) in tracks.tracks.iter().enumerate() {
        for p in &tr.points {
            m.entry((p.t * 1e6).round() as i64)
                .or_default()
                .push((i, [p.x, p.y, p.z]));
        }
    }
    m
}

/// Frames where true drone i and track j are within `max_dist_m`: `[i][j]`.
fn together(
    truth: &Frames,
    found: &Frames,
    n_truth: usize,
    n_found: usize,
    max_dist_m: f64,
) -> Vec<Vec<usize>> {
    let mut out = vec![vec![0usize; n_found]; n_truth];
    for (k, t_pts) in truth {
        let Some(f_pts) = found.get(k) else { continue };
        for (ti, a) in t_pts {
            for (fi, b) in f_pts {
                let d2 = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
                if d2 <= max_dist_m * max_dist_m {
                    out[*ti][*fi] += 1;
                }
            }
        }
    }
    out
}

/// Each true drone's track for the whole flight: the one-to-one assignment that maximises the
/// frames they spend together.
fn identity_assignment(together: &[Vec<usize>]) -> Vec<Option<usize>> {
    let most = together.iter().flatten().copied().max().unwrap_or(0);
    let cost: Vec<Vec<Option<f64>>> = together
        .iter()
        .map(|row| row.iter().map(|&c| Some((most - c) as f64)).collect())
        .collect();
    crate::track::assign(&cost)
        .into_iter()
        .enumerate()
        .map(|(ti, m)| m.filter(|&fi| together[ti][fi] > 0))
        .collect()
}

/// The true drone each track follows (track label → true label), by the identity assignment
/// of IDF1; a track that follows none is left out. Tracks from unlabeled input are named by
/// the tracker, so findings must be renamed by this before they are scored against a truth.
pub fn identity_map(
    found: &crate::Tracks,
    truth: &crate::Tracks,
    max_dist_m: f64,
) -> BTreeMap<String, String> {
    let together = together(
        &frames(truth),
        &frames(found),
        truth.tracks.len(),
        found.tracks.len(),
        max_dist_m,
    );
    identity_assignment(&together)
        .into_iter()
        .enumerate()
        .filter_map(|(ti, m)| {
            m.map(|fi| (found.tracks[fi].id.clone(), truth.tracks[ti].id.clone()))
        })
        .collect()
}

impl Findings {
    /// The findings with drones renamed by `map` (see [`identity_map`]); a drone the map does
    /// not name keeps its name, marked so that it cannot collide with a true label.
    pub fn renamed(&self, map: &BTreeMap<String, String>) -> Findings {
        let name = |d: &String| map.get(d).cloned().unwrap_or_else(|| format!("track {d}"));
        let edges = |es: &[Edge]| -> Vec<Edge> {
            es.iter().map(|e| Edge(name(&e.0), name(&e.1))).collect()
        };
        Findings {
            turns: self.turns.iter().map(|(d, t)| (name(d), *t)).collect(),
            edges: edges(&self.edges),
            topology: self.topology,
            segments: self
                .segments
                .iter()
                .map(|s| FoundSegment {
                    edges: edges(&s.edges),
                    ..s.clone()
                })
                .collect(),
        }
    }
}

/// Matches tracked points to true positions frame by frame and counts identity switches, as
/// the CLEAR MOT metrics do: a true drone keeps the track it was matched to in the last frame
/// while that track is still within `max_dist_m` of it; the others are matched by an optimal
/// assignment (pairs within `max_dist_m`). So two drones passing closer than the noise do not
/// count as switching tracks at every frame where the nearer one changes.
pub fn score_tracking(
    found: &crate::Tracks,
    truth: &crate::Tracks,
    max_dist_m: f64,
) -> TrackingScore {
    let (ff, tf) = (frames(found), frames(truth));
    let (mut matched, mut sq, mut switches) = (0usize, 0.0, 0usize);
    let mut last: BTreeMap<usize, usize> = BTreeMap::new();
    let mut followed: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
    let d2 = |a: &[f64; 3], b: &[f64; 3]| {
        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
    };
    for (k, t_pts) in &tf {
        let Some(f_pts) = ff.get(k) else { continue };
        // Matches kept from the last frame, then the optimal assignment of the rest.
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        let mut f_taken = vec![false; f_pts.len()];
        let mut t_free = Vec::new();
        for (ti, (truth_id, a)) in t_pts.iter().enumerate() {
            let kept = last.get(truth_id).and_then(|prev| {
                f_pts.iter().position(|(found_id, b)| {
                    found_id == prev && d2(a, b) <= max_dist_m * max_dist_m
                })
            });
            match kept.filter(|&fi| !f_taken[fi]) {
                Some(fi) => {
                    f_taken[fi] = true;
                    pairs.push((ti, fi));
                }
                None => t_free.push(ti),
            }
        }
        let f_free: Vec<usize> = (0..f_pts.len()).filter(|&fi| !f_taken[fi]).collect();
        let cost: Vec<Vec<Option<f64>>> = t_free
            .iter()
            .map(|&ti| {
                f_free
                    .iter()
                    .map(|&fi| {
                        let e = d2(&t_pts[ti].1, &f_pts[fi].1);
                        (e <= max_dist_m * max_dist_m).then_some(e)
                    })
                    .collect()
            })
            .collect();
        for (r, m) in crate::track::assign(&cost).into_iter().enumerate() {
            if let Some(c) = m {
                pairs.push((t_free[r], f_free[c]));
            }
        }
        for (ti, fi) in pairs {
            matched += 1;
            sq += d2(&t_pts[ti].1, &f_pts[fi].1);
            let (truth_id, found_id) = (t_pts[ti].0, f_pts[fi].0);
            followed.entry(truth_id).or_default().insert(found_id);
            if last
                .insert(truth_id, found_id)
                .is_some_and(|prev| prev != found_id)
            {
                switches += 1;
            }
        }
    }
    let truth_points = truth.point_count();
    let tracked_points = found.point_count();
    let together = together(&tf, &ff, truth.tracks.len(), found.tracks.len(), max_dist_m);
    let idtp: usize = identity_assignment(&together)
        .into_iter()
        .enumerate()
        .filter_map(|(ti, m)| m.map(|fi| together[ti][fi]))
        .sum();
    let misses = truth_points - matched.min(truth_points);
    let false_tracks = tracked_points - matched.min(tracked_points);
    TrackingScore {
        rmse_m: if matched > 0 {
            (sq / matched as f64).sqrt()
        } else {
            0.0
        },
        id_switches: switches,
        mota: if truth_points > 0 {
            1.0 - (misses + false_tracks + switches) as f64 / truth_points as f64
        } else {
            0.0
        },
        idf1: if truth_points + tracked_points > 0 {
            2.0 * idtp as f64 / (truth_points + tracked_points) as f64
        } else {
            0.0
        },
        fragmentation: if followed.is_empty() {
            0.0
        } else {
            followed.values().map(BTreeSet::len).sum::<usize>() as f64 / followed.len() as f64
        },
        matched,
        truth_points,
        tracked_points,
    }
}

/// `num / den`, or, when `den` is 0, 1 if `vacuous` (nothing to find, nothing wrongly found)
/// else 0.
fn ratio(num: usize, den: usize, vacuous: bool) -> f64 {
    if den == 0 {
        if vacuous { 1.0 } else { 0.0 }
    } else {
        num as f64 / den as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn turns(
        detected: &[(&'static str, f64)],
        truth: &[(&'static str, f64)],
        drones: &[&str],
        span: (f64, f64),
    ) -> TurnScore {
        let drones: Vec<String> = drones.iter().map(|s| s.to_string()).collect();
        score_turns(
            detected.iter().copied(),
            truth.iter().copied(),
            &drones,
            span.0,
            span.1,
        )
    }

    #[test]
    fn a_turn_1_9_s_off_matches_and_2_1_s_off_does_not() {
        let s = turns(&[("1", 11.9)], &[("1", 10.0)], &["1"], (0.0, 20.0));
        assert_eq!((s.tp, s.fp, s.fn_), (1, 0, 0));
        let s = turns(&[("1", 12.1)], &[("1", 10.0)], &["1"], (0.0, 20.0));
        assert_eq!((s.tp, s.fp, s.fn_), (0, 1, 1));
        let s = turns(&[("1", 7.9)], &[("1", 10.0)], &["1"], (0.0, 20.0));
        assert_eq!(
            (s.tp, s.fp, s.fn_),
            (0, 1, 1),
            "the window holds on both sides"
        );
        let s = turns(&[("1", 12.0)], &[("1", 10.0)], &["1"], (0.0, 20.0));
        assert_eq!(s.tp, 1, "exactly 2 s matches");
    }

    #[test]
    fn each_truth_turn_matches_once() {
        let s = turns(
            &[("1", 9.5), ("1", 10.5)],
            &[("1", 10.0)],
            &["1"],
            (0.0, 20.0),
        );
        assert_eq!((s.tp, s.fp, s.fn_), (1, 1, 0));
        assert_eq!(s.precision, 0.5);
        assert_eq!(s.recall, 1.0);
    }

    #[test]
    fn the_matching_is_maximal_not_nearest_first() {
        // Nearest-first would pair 11.0 with 10.5 and leave both others unmatched.
        let s = turns(
            &[("1", 9.0), ("1", 11.0)],
            &[("1", 10.5), ("1", 12.9)],
            &["1"],
            (0.0, 20.0),
        );
        assert_eq!(s.tp, 2);
    }

    #[test]
    fn turns_of_another_drone_do_not_match() {
        let s = turns(&[("2", 10.0)], &[("1", 10.0)], &["1", "2"], (0.0, 20.0));
        assert_eq!((s.tp, s.fp, s.fn_), (0, 1, 1));
    }

    #[test]
    fn true_negatives_are_empty_bins_per_drone() {
        // 2 drones × 10 bins; drone 1 has events in bins 2 and 3, drone 2 in bin 5.
        let s = turns(
            &[("1", 2.5), ("2", 5.2)],
            &[("1", 3.1), ("2", 5.7)],
            &["1", "2"],
            (0.0, 10.0),
        );
        assert_eq!((s.tp, s.fp, s.fn_), (2, 0, 0));
        assert_eq!(s.tn, 20 - 3);
        assert_eq!(s.accuracy, 1.0);
        let s = turns(&[("1", 8.5)], &[], &["1"], (0.0, 10.0));
        assert_eq!((s.fp, s.tn), (1, 9));
        assert!((s.accuracy - 0.9).abs() < 1e-12);
        assert_eq!(s.precision, 0.0);
        assert_eq!(s.recall, 0.0, "nothing to find but something wrongly found");
    }

    #[test]
    fn nothing_found_against_nothing_true_is_perfect_and_against_something_is_zero() {
        let s = turns(&[], &[], &["1"], (0.0, 5.0));
        assert_eq!((s.precision, s.recall, s.accuracy), (1.0, 1.0, 1.0));
        let s = turns(&[], &[("1", 2.0)], &["1"], (0.0, 5.0));
        assert_eq!((s.precision, s.recall), (0.0, 0.0));
    }

    fn e(pairs: &[(&str, &str)]) -> Vec<Edge> {
        pairs.iter().map(|(a, b)| Edge::new(*a, *b)).collect()
    }

    #[test]
    fn edges_are_compared_undirected() {
        let s = score_edges(
            &e(&[("2", "1"), ("1", "3"), ("3", "4")]),
            &e(&[("1", "2"), ("1", "3"), ("1", "4")]),
        );
        assert_eq!((s.tp, s.fp, s.fn_), (2, 1, 1));
        assert!((s.precision - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.f1 - 2.0 / 3.0).abs() < 1e-12);
        let s = score_edges(&e(&[("1", "2"), ("2", "1")]), &e(&[("1", "2")]));
        assert_eq!(
            (s.tp, s.fp, s.f1),
            (1, 0, 1.0),
            "a repeated link counts once"
        );
        let s = score_edges(&[], &e(&[("1", "2")]));
        assert_eq!(s.f1, 0.0);
    }

    #[test]
    fn segments_score_against_the_overlapping_found_segment() {
        let truth = vec![
            TruthSegment {
                start_s: 0.0,
                end_s: 100.0,
                topology: Topology::Ring,
                edges: e(&[("1", "2"), ("2", "3"), ("3", "1")]),
            },
            TruthSegment {
                start_s: 100.0,
                end_s: 200.0,
                topology: Topology::Line,
                edges: e(&[("1", "2"), ("2", "3")]),
            },
        ];
        let found = vec![
            FoundSegment {
                start_s: 0.0,
                end_s: 120.0,
                topology: Topology::Ring,
                edges: e(&[("1", "2"), ("2", "3"), ("3", "1")]),
            },
            FoundSegment {
                start_s: 120.0,
                end_s: 200.0,
                topology: Topology::Line,
                edges: e(&[("1", "2"), ("2", "3")]),
            },
        ];
        let s = score_segments(&found, &truth);
        assert_eq!((s.edges.tp, s.edges.fp, s.edges.fn_), (5, 0, 0));
        assert!((s.agreement - 0.9).abs() < 1e-12, "{}", s.agreement);
    }

    #[test]
    fn evaluate_combines_the_scores() {
        let truth = Truth::from_json(
            br#"{"topology":"star","edges":[["1","2"],["1","3"]],"turns":[{"drone":"1","t":5},{"drone":"2","t":6}],"drones":["1","2","3"]}"#,
        )
        .unwrap();
        let found = Findings {
            turns: vec![("1".into(), 5.2), ("2".into(), 6.1), ("3".into(), 6.3)],
            edges: e(&[("1", "2"), ("1", "3")]),
            topology: Topology::Star,
            segments: vec![],
        };
        let ev = evaluate(&found, &truth, 0.0, 10.0);
        assert!(ev.verdict_correct);
        assert_eq!(ev.edges.f1, 1.0);
        assert_eq!((ev.turns.tp, ev.turns.fp, ev.turns.fn_), (2, 1, 0));
        assert!(ev.segments.is_none());
        let json = serde_json::to_value(&ev).unwrap();
        assert_eq!(json["turns"]["fn"], 0);
        assert_eq!(json["truth_topology"], "star");
    }

    fn track(id: &str, pts: impl Iterator<Item = (f64, f64, f64)>) -> crate::Track {
        crate::Track {
            id: id.to_string(),
            points: pts
                .map(|(t, x, y)| crate::TrackPoint { t, x, y, z: 1.0 })
                .collect(),
        }
    }

    #[test]
    fn drones_passing_closer_than_the_noise_keep_their_tracks_and_a_split_is_fragmentation() {
        // Two true drones 2 cm apart for 10 frames; each track follows its own drone, every
        // other frame 1.5 cm off towards the other one: the nearest pairing flips at every
        // frame, but both tracks stay within the distance of their drones.
        let frames = || (0..10).map(|k| k as f64 * 0.1);
        let even = |t: f64| f64::from(u8::from((t * 10.0).round() as i64 % 2 == 0));
        let truth = crate::Tracks {
            tracks: vec![
                track("a", frames().map(|t| (t, 0.0, 0.0))),
                track("b", frames().map(|t| (t, 0.0, 0.02))),
            ],
        };
        let found = crate::Tracks {
            tracks: vec![
                track("1", frames().map(|t| (t, 0.0, 0.015 * even(t)))),
                track("2", frames().map(|t| (t, 0.0, 0.02 - 0.015 * even(t)))),
            ],
        };
        let s = score_tracking(&found, &truth, 0.5);
        assert_eq!(s.matched, 20);
        assert_eq!(s.id_switches, 0, "{s:?}");
        assert!((s.fragmentation - 1.0).abs() < 1e-12, "{s:?}");
        // Drone a's track ends halfway and another takes over: one switch, a in two tracks.
        let found = crate::Tracks {
            tracks: vec![
                track("1", frames().take(5).map(|t| (t, 0.0, 0.0))),
                track("3", frames().skip(5).map(|t| (t, 0.0, 0.0))),
                track("2", frames().map(|t| (t, 0.0, 0.02))),
            ],
        };
        let s = score_tracking(&found, &truth, 0.01);
        assert_eq!(s.id_switches, 1, "{s:?}");
        assert!((s.fragmentation - 1.5).abs() < 1e-12, "{s:?}");
    }
}
