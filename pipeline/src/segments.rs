//! Segments: the topology over time, and when it changes.
//!
//! A change of communication graph shows as links that start or stop carrying manoeuvres. For
//! every split of the episodes into a before and an after (each side at least
//! `segment_min_episodes`), the per-episode usage of each candidate link (its attributed
//! weight, from the whole-flight inference) is compared on both sides with a Bernoulli
//! log-likelihood ratio; the best split must beat `change_threshold` per candidate link (the
//! ratio of one link with no change averages 0.5, so 1.0 is conservative), and the graphs
//! inferred on each side on their own must get different verdicts; else there is no change.
//! Each side is then searched again (at most three changes). The change time is halfway
//! between the last episode before and the first after.

use crate::episodes::Episode;
use crate::graph::CommGraph;

/// Indices where the episode list splits into segments (each an index of the first episode of
/// a new segment), found by binary segmentation. `verdict_of(range)` classifies a run of
/// episodes on its own and returns a label to compare.
pub fn change_points<L: PartialEq>(
    episodes: &[Episode],
    graph: &CommGraph,
    min_episodes: usize,
    threshold: f64,
    verdict_of: &mut dyn FnMut(std::ops::Range<usize>) -> L,
) -> Vec<usize> {
    let usage = episode_usage(episodes, graph);
    let mut cuts = Vec::new();
    let mut todo: Vec<std::ops::Range<usize>> = Vec::new();
    todo.push(0..episodes.len());
    while let Some(range) = todo.pop() {
        if cuts.len() >= 3 {
            break;
        }
        let Some(k) = best_split(&usage, range.clone(), min_episodes.max(1), threshold) else {
            continue;
        };
        if verdict_of(range.start..k) == verdict_of(k..range.end) {
            continue;
        }
        cuts.push(k);
        todo.push(range.start..k);
        todo.push(k..range.end);
    }
    cuts.sort_unstable();
    cuts
}

/// Per episode, per candidate pair: the weight attributed to that link in that episode, and
/// whether both drones turned (the link could have been used).
struct Usage {
    /// `used[e][p]`, `present[e][p]` for candidate pair p.
    used: Vec<Vec<f64>>,
    present: Vec<Vec<bool>>,
}

fn episode_usage(episodes: &[Episode], graph: &CommGraph) -> Usage {
    let index: std::collections::HashMap<&str, usize> = graph
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    // Candidate links: every pair that gathered at least one episode's worth of support.
    let mut pairs: Vec<(usize, usize)> = graph
        .pair_support
        .iter()
        .filter(|(_, s)| **s >= 1.0)
        .map(|(p, _)| *p)
        .collect();
    pairs.sort_unstable();
    let slot: std::collections::HashMap<(usize, usize), usize> =
        pairs.iter().enumerate().map(|(i, p)| (*p, i)).collect();
    let mut used = vec![vec![0.0; pairs.len()]; episodes.len()];
    let mut present = vec![vec![false; pairs.len()]; episodes.len()];
    for (e, ep) in episodes.iter().enumerate() {
        let ids: Vec<Option<usize>> = ep
            .turns
            .iter()
            .map(|t| index.get(t.drone.as_str()).copied())
            .collect();
        for (x, a) in ids.iter().enumerate() {
            for b in &ids[x + 1..] {
                if let (Some(a), Some(b)) = (a, b)
                    && let Some(&s) = slot.get(&((*a).min(*b), (*a).max(*b)))
                {
                    present[e][s] = true;
                }
            }
        }
        for attr in graph.attributions.get(e).into_iter().flatten() {
            let Some(p) = attr.parent else { continue };
            if let (Some(a), Some(b)) = (ids[p], ids[attr.child])
                && let Some(&s) = slot.get(&(a.min(b), a.max(b)))
            {
                used[e][s] += attr.confidence;
            }
        }
    }
    Usage { used, present }
}

fn bernoulli(u: f64, n: f64) -> f64 {
    if n <= 0.0 {
        return 0.0;
    }
    let p = (u / n).clamp(1e-3, 1.0 - 1e-3);
    u * p.ln() + (n - u) * (1.0 - p).ln()
}

/// The split index in `range` with the largest likelihood ratio, if it beats the threshold.
/// Prefix sums keep it linear in episodes × links.
fn best_split(
    usage: &Usage,
    range: std::ops::Range<usize>,
    min: usize,
    threshold: f64,
) -> Option<usize> {
    if range.len() < 2 * min {
        return None;
    }
    let pairs = usage.used.first().map_or(0, Vec::len);
    // prefix[e - start][p] = (used, present) summed over episodes start..e.
    let mut prefix: Vec<Vec<(f64, f64)>> = vec![vec![(0.0, 0.0); pairs]];
    for e in range.clone() {
        let last = prefix.last().cloned().unwrap_or_default();
        prefix.push(
            (0..pairs)
                .map(|p| {
                    let (u, n) = last[p];
                    if usage.present[e][p] {
                        (u + usage.used[e][p].min(1.0), n + 1.0)
                    } else {
                        (u, n)
                    }
                })
                .collect(),
        );
    }
    let total = &prefix[range.len()];
    let mut best: Option<(f64, usize)> = None;
    for k in range.start + min..=range.end - min {
        let left = &prefix[k - range.start];
        let llr: f64 = (0..pairs)
            .map(|p| {
                let (u1, n1) = left[p];
                let (u2, n2) = (total[p].0 - u1, total[p].1 - n1);
                bernoulli(u1, n1) + bernoulli(u2, n2) - bernoulli(u1 + u2, n1 + n2)
            })
            .sum();
        if best.is_none_or(|b| llr > b.0) {
            best = Some((llr, k));
        }
    }
    let (llr, k) = best?;
    (llr > threshold * pairs.max(1) as f64).then_some(k)
}
