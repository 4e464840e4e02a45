//! Communication-graph inference from episodes: who passed each manoeuvre to whom.
//!
//! The model (network inference from cascades, as in NetInf / NetRate): in an episode, every
//! turn but the first was caused by one earlier turn, its *parent*, one per-hop delay earlier.
//! The per-hop delay is not a constant of ours; it is learned from the data with an
//! expectation-maximisation loop:
//!
//! 1. Start from the lags of the initiator's own neighbours: the second turn of a cascade can
//!    only have been caused by the first (nobody else had turned yet), and the initiator's
//!    other neighbours follow within 1.5 times that gap, before any second hop can. Unlike the
//!    pairwise lags among a star's followers, small and plentiful, these are one-hop delays.
//! 2. For each later turn, weigh every earlier turner of the episode as its parent by
//!    `delay density(lag) × spatial prior × link prior`, against a "parent unseen" option with
//!    the density of a lag three spreads from the mean. The delay density is a normal law
//!    (mean μ, spread σ ≥ `min_delay_sd_s`); for a turn made while hidden, the density is
//!    averaged over the interval it must lie in, so an unseen turn still explains its
//!    followers instead of pushing them onto someone else. The spatial prior
//!    `1 / (1 + (d/L)²)`, with `d` the distance between the two drones when the parent turned
//!    and `L = spatial_scale ×` the median nearest-neighbour distance, favours near links
//!    without deciding alone. The link prior is the drone's own parent distribution from the
//!    previous round (how often each drone was its parent, Dirichlet-smoothed by
//!    `parent_smoothing`): a star's follower hears from the hub in every episode but from any
//!    one other follower only now and then, so the hub wins even where the lags alone are
//!    ambiguous.
//! 3. After two rounds, re-estimate μ and σ from the attributed lags (weighted median and
//!    MAD, robust to the lags of wrong candidates), and repeat `em_iterations` times.
//!
//! A link's *usage* is the support it gathered (the summed weights, both directions) divided by
//! the number of episodes in which both of its drones turned. A link is kept when its usage is
//! at least `edge_min_rate` and its support at least `edge_min_support`; it points from the
//! drone that more often turned first. With one initiator and no timing jitter a mesh only ever
//! shows one spanning tree: links that never carry a manoeuvre cannot be seen, and the report's
//! confidence says so.

use std::collections::HashMap;

use serde::Serialize;

use crate::episodes::Episode;
use crate::params::Params;
use crate::resample::Resampled;
use crate::topology::cmp_labels;

/// A directed communication link, leader first.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraphEdge {
    /// The drone that turns first.
    pub source: String,
    /// The drone that follows.
    pub target: String,
    /// Usage: the fraction of co-observed episodes in which the link carried the manoeuvre.
    pub weight: f64,
    /// Episodes' worth of support.
    pub support: usize,
    /// Mean lag between the two turns, seconds.
    pub lag_s: f64,
}

/// The per-hop delay as estimated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DelayEstimate {
    /// Mean, seconds.
    pub mean_s: f64,
    /// Spread (standard deviation), seconds.
    pub sd_s: f64,
}

/// Who caused one turn.
#[derive(Debug, Clone, PartialEq)]
pub struct Attribution {
    /// Index of the turn in its episode.
    pub child: usize,
    /// Index of its most likely parent in the episode, `None` when none is likely.
    pub parent: Option<usize>,
    /// Posterior weight of that parent.
    pub confidence: f64,
}

/// The inferred communication graph.
#[derive(Debug, Clone, PartialEq)]
pub struct CommGraph {
    /// Every drone, in label order.
    pub nodes: Vec<String>,
    /// The kept links.
    pub edges: Vec<GraphEdge>,
    /// The per-hop delay.
    pub delay: DelayEstimate,
    /// Per episode, per turn: its parent along the kept links.
    pub attributions: Vec<Vec<Attribution>>,
    /// Per unordered pair of node indices: summed support (both directions).
    pub pair_support: HashMap<(usize, usize), f64>,
    /// Per unordered pair: episodes in which both turned.
    pub pair_episodes: HashMap<(usize, usize), usize>,
}

/// Looks up where a drone was at a time.
pub struct Positions<'a> {
    tracks: HashMap<&'a str, &'a Resampled>,
}

impl<'a> Positions<'a> {
    /// An index over resampled tracks.
    pub fn new(tracks: &'a [Resampled]) -> Self {
        Positions {
            tracks: tracks.iter().map(|t| (t.id.as_str(), t)).collect(),
        }
    }

    /// The drone's position at `t` (nearest grid sample), or `None` when it was not seen then.
    pub fn at(&self, drone: &str, t: f64) -> Option<[f64; 3]> {
        let track = self.tracks.get(drone)?;
        let seg = track
            .segments
            .iter()
            .find(|s| s.start_s() - 1e-9 <= t && t <= s.end_s() + 1e-9)?;
        let i = ((t / seg.dt_s).round() as i64 - seg.start).clamp(0, seg.points.len() as i64 - 1);
        Some(seg.points[i as usize])
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn pdf(x: f64, mu: f64, sd: f64) -> f64 {
    let z = (x - mu) / sd;
    (-0.5 * z * z).exp() / (sd * (std::f64::consts::TAU).sqrt())
}

/// Φ by the Abramowitz–Stegun 7.1.26 erfc approximation (error below 1.5e-7): enough for
/// weighing interval-censored lags.
fn cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.3275911 * z);
    let poly = t
        * (0.254829592
            + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
    let erfc = poly * (-z * z).exp();
    if x >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

/// Density of a lag known only to lie in `[lo, hi]`, averaged over the interval.
fn interval_density(lo: f64, hi: f64, mu: f64, sd: f64) -> f64 {
    if hi - lo < 1e-6 {
        return pdf(0.5 * (lo + hi), mu, sd);
    }
    ((cdf((hi - mu) / sd) - cdf((lo - mu) / sd)) / (hi - lo)).max(0.0)
}

/// Infers the communication graph over `drones` from the episodes. `positions` gives where each
/// drone was, for the spatial prior.
pub fn graph_from_episodes(
    episodes: &[Episode],
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
) -> CommGraph {
    let mut nodes: Vec<String> = drones.to_vec();
    nodes.sort_by(|a, b| cmp_labels(a, b));
    let index: HashMap<&str, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    let key = |a: usize, b: usize| (a.min(b), a.max(b));

    // Episodes in which each pair turned together.
    let mut pair_episodes: HashMap<(usize, usize), usize> = HashMap::new();
    for ep in episodes {
        let ids: Vec<usize> = ep
            .turns
            .iter()
            .filter_map(|t| index.get(t.drone.as_str()).copied())
            .collect();
        for (x, &a) in ids.iter().enumerate() {
            for &b in &ids[x + 1..] {
                *pair_episodes.entry(key(a, b)).or_default() += 1;
            }
        }
    }

    // Spatial prior per (episode, child, candidate).
    let scale = spatial_length(episodes, &nodes, positions) * params.spatial_scale;
    let spatial: Vec<Vec<Vec<f64>>> = episodes
        .iter()
        .map(|ep| {
            (0..ep.turns.len())
                .map(|k| {
                    (0..k)
                        .map(|j| {
                            if scale <= 0.0 {
                                return 1.0;
                            }
                            let p = &ep.turns[j];
                            let c = &ep.turns[k];
                            let pp = positions.at(&p.drone, p.t).unwrap_or([p.x, p.y, p.z]);
                            let cp = positions.at(&c.drone, p.t).unwrap_or([c.x, c.y, c.z]);
                            1.0 / (1.0 + (dist(pp, cp) / scale).powi(2))
                        })
                        .collect()
                })
                .collect()
        })
        .collect();

    let fixed = params.delay_s > 0.0;
    let mut mu = if fixed {
        params.delay_s
    } else {
        first_hop_delay(episodes).unwrap_or(1.0)
    };
    let mut sd = (0.3 * mu).max(params.min_delay_sd_s);
    let mut support: HashMap<(usize, usize), f64> = HashMap::new(); // directed (parent, child)
    let mut posteriors: Vec<Vec<Vec<f64>>> = Vec::new();
    let m = nodes.len().max(1) as f64;
    for round in 0..params.em_iterations.max(1) {
        // Each drone's parent distribution from the previous round, Dirichlet-smoothed: a drone
        // that usually hears from the same neighbour is likely to hear from it again.
        let mut received: HashMap<usize, f64> = HashMap::new();
        for (&(_, c), &s) in &support {
            *received.entry(c).or_default() += s;
        }
        let alpha = params.parent_smoothing.max(1e-6);
        let prior = |p: usize, c: usize| -> f64 {
            let s = support.get(&(p, c)).copied().unwrap_or(0.0);
            let total = received.get(&c).copied().unwrap_or(0.0);
            (s + alpha) / (total + alpha * m) * m
        };
        let null = pdf(mu + 3.0 * sd, mu, sd);
        let mut next: HashMap<(usize, usize), f64> = HashMap::new();
        let mut lags: Vec<(f64, f64)> = Vec::new();
        posteriors = Vec::with_capacity(episodes.len());
        for (e, ep) in episodes.iter().enumerate() {
            let mut ep_post = Vec::with_capacity(ep.turns.len());
            for (k, child) in ep.turns.iter().enumerate() {
                let ci = index.get(child.drone.as_str()).copied();
                let mut w: Vec<f64> = (0..k)
                    .map(|j| {
                        let parent = &ep.turns[j];
                        let lo = child.t_min() - parent.t_max();
                        let hi = child.t_max() - parent.t_min();
                        if hi <= 0.0 {
                            return 0.0;
                        }
                        let density = interval_density(lo.max(0.0), hi, mu, sd);
                        let link = match (ci, index.get(parent.drone.as_str())) {
                            (Some(c), Some(&p)) => prior(p, c),
                            _ => 1.0,
                        };
                        density * spatial[e][k][j] * link
                    })
                    .collect();
                let mean_prior = if k > 0 {
                    spatial[e][k].iter().sum::<f64>() / k as f64
                } else {
                    1.0
                };
                let total: f64 = w.iter().sum::<f64>() + null * mean_prior;
                if total > 0.0 {
                    for x in &mut w {
                        *x /= total;
                    }
                }
                for (j, &p) in w.iter().enumerate() {
                    if p <= 1e-9 {
                        continue;
                    }
                    let parent = &ep.turns[j];
                    if let (Some(c), Some(&pi)) = (ci, index.get(parent.drone.as_str())) {
                        *next.entry((pi, c)).or_default() += p;
                    }
                    if parent.hidden_between.is_none() && child.hidden_between.is_none() {
                        lags.push((child.t - parent.t, p));
                    }
                }
                ep_post.push(w);
            }
            posteriors.push(ep_post);
        }
        support = next;
        // The first rounds let the parent distributions form around the initial delay; then the
        // delay follows the attributed lags (robustly: weighted median and MAD).
        if !fixed && round >= 2 {
            if let Some((med, mad)) = weighted_median_mad(&mut lags) {
                mu = med;
                sd = (1.4826 * mad).max(params.min_delay_sd_s);
            }
        }
    }

    // Links and their statistics.
    let mut pair_support: HashMap<(usize, usize), f64> = HashMap::new();
    for (&(p, c), &s) in &support {
        *pair_support.entry(key(p, c)).or_default() += s;
    }
    let mut lag_sum: HashMap<(usize, usize), (f64, f64)> = HashMap::new();
    for (ep, post) in episodes.iter().zip(&posteriors) {
        for (k, w) in post.iter().enumerate() {
            for (j, &p) in w.iter().enumerate() {
                if let (Some(&a), Some(&b)) = (
                    index.get(ep.turns[j].drone.as_str()),
                    index.get(ep.turns[k].drone.as_str()),
                ) {
                    let e = lag_sum.entry(key(a, b)).or_default();
                    e.0 += p * (ep.turns[k].t - ep.turns[j].t);
                    e.1 += p;
                }
            }
        }
    }
    let mut edges = Vec::new();
    let mut kept: HashMap<(usize, usize), ()> = HashMap::new();
    let mut pairs: Vec<(&(usize, usize), &f64)> = pair_support.iter().collect();
    pairs.sort_by(|a, b| a.0.cmp(b.0));
    for (&(a, b), &s) in pairs {
        let n = pair_episodes.get(&(a, b)).copied().unwrap_or(0) as f64;
        let rate = if n > 0.0 { s / n } else { 0.0 };
        if rate < params.edge_min_rate || s < params.edge_min_support {
            continue;
        }
        let ab = support.get(&(a, b)).copied().unwrap_or(0.0);
        let ba = support.get(&(b, a)).copied().unwrap_or(0.0);
        let (src, dst) = if ab >= ba { (a, b) } else { (b, a) };
        let (ls, lw) = lag_sum.get(&(a, b)).copied().unwrap_or((0.0, 0.0));
        edges.push(GraphEdge {
            source: nodes[src].clone(),
            target: nodes[dst].clone(),
            weight: rate.min(1.0),
            support: s.round() as usize,
            lag_s: if lw > 0.0 { ls / lw } else { 0.0 },
        });
        kept.insert((a, b), ());
    }

    // Each turn's parent along the kept links.
    let attributions = episodes
        .iter()
        .zip(&posteriors)
        .map(|(ep, post)| {
            post.iter()
                .enumerate()
                .map(|(k, w)| {
                    let ci = index.get(ep.turns[k].drone.as_str()).copied();
                    let best = w
                        .iter()
                        .enumerate()
                        .filter(
                            |(j, _)| match (ci, index.get(ep.turns[*j].drone.as_str())) {
                                (Some(c), Some(&p)) => kept.contains_key(&key(p, c)),
                                _ => false,
                            },
                        )
                        .max_by(|a, b| a.1.total_cmp(b.1));
                    Attribution {
                        child: k,
                        parent: best.map(|b| b.0),
                        confidence: best.map_or(0.0, |b| *b.1),
                    }
                })
                .collect()
        })
        .collect();

    CommGraph {
        nodes,
        edges,
        delay: DelayEstimate {
            mean_s: mu,
            sd_s: sd,
        },
        attributions,
        pair_support,
        pair_episodes,
    }
}

/// Median over turns of the distance from the turning drone to its nearest other drone.
fn spatial_length(episodes: &[Episode], nodes: &[String], positions: &Positions<'_>) -> f64 {
    let mut d: Vec<f64> = Vec::new();
    for turn in episodes.iter().flat_map(|e| &e.turns) {
        let Some(me) = positions.at(&turn.drone, turn.t) else {
            continue;
        };
        let nearest = nodes
            .iter()
            .filter(|n| **n != turn.drone)
            .filter_map(|n| positions.at(n, turn.t))
            .map(|p| dist(me, p))
            .fold(f64::INFINITY, f64::min);
        if nearest.is_finite() {
            d.push(nearest);
        }
    }
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(0.0)
}

/// The one-hop delay from the starts of cascades. In each episode that starts with a turn seen
/// as it happened, the gap g from the initiator to the next turn is one hop (nobody else had
/// turned yet), but the smallest of several hops; the initiator's other neighbours turn within
/// about 1.5 g of it, before any second-hop turn can. The median of those lags over all
/// episodes is the estimate.
fn first_hop_delay(episodes: &[Episode]) -> Option<f64> {
    let mut lags: Vec<f64> = Vec::new();
    for e in episodes
        .iter()
        .filter(|e| e.turns.len() >= 2 && e.turns[0].hidden_between.is_none())
    {
        // A hidden turn right after the initiator leaves the first hop unknown.
        if e.turns[1].hidden_between.is_some() {
            continue;
        }
        let t0 = e.turns[0].t;
        let g = e.turns[1].t - t0;
        if g <= 0.0 {
            continue;
        }
        lags.extend(
            e.turns[1..]
                .iter()
                .filter(|t| t.hidden_between.is_none())
                .map(|t| t.t - t0)
                .filter(|&l| l <= 1.5 * g),
        );
    }
    lags.sort_by(f64::total_cmp);
    lags.get(lags.len() / 2).copied()
}

/// Weighted median and weighted median absolute deviation of `(value, weight)` pairs.
fn weighted_median_mad(values: &mut [(f64, f64)]) -> Option<(f64, f64)> {
    fn median(v: &mut [(f64, f64)]) -> Option<f64> {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        let total: f64 = v.iter().map(|x| x.1).sum();
        if total <= 0.0 {
            return None;
        }
        let mut acc = 0.0;
        for &(x, w) in v.iter() {
            acc += w;
            if acc >= total / 2.0 {
                return Some(x);
            }
        }
        v.last().map(|x| x.0)
    }
    let med = median(values)?;
    let mut dev: Vec<(f64, f64)> = values.iter().map(|&(x, w)| ((x - med).abs(), w)).collect();
    Some((med, median(&mut dev)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::turns::TurnEvent;

    fn turn(drone: &str, t: f64) -> TurnEvent {
        TurnEvent {
            drone: drone.into(),
            t,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            angle_deg: 90.0,
            hidden_between: None,
        }
    }

    fn labels(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    fn undirected(g: &CommGraph) -> Vec<(String, String)> {
        let mut v: Vec<_> = g
            .edges
            .iter()
            .map(|e| crate::Edge::new(e.source.clone(), e.target.clone()).undirected())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_large_star_is_not_mistaken_for_chains_of_followers() {
        // Hub h, 12 followers turning 1 s ± 0.3 s after it: follower–follower lags are tiny
        // and plentiful.
        let followers: Vec<String> = (0..12).map(|i| format!("f{i}")).collect();
        let mut episodes = Vec::new();
        for e in 0..10 {
            let t0 = 20.0 * e as f64;
            let mut turns = vec![turn("h", t0)];
            for (i, f) in followers.iter().enumerate() {
                let jitter = (((e * 7 + i * 13) % 11) as f64 / 10.0 - 0.5) * 0.6;
                turns.push(turn(f, t0 + 1.0 + jitter));
            }
            turns.sort_by(|a, b| a.t.total_cmp(&b.t));
            episodes.push(Episode { turns });
        }
        let mut all = followers.clone();
        all.push("h".into());
        let tracks: Vec<Resampled> = vec![];
        let g = graph_from_episodes(
            &episodes,
            &all,
            &Positions::new(&tracks),
            &Params::default(),
        );
        assert!((g.delay.mean_s - 1.0).abs() < 0.15, "delay {:?}", g.delay);
        assert_eq!(g.edges.len(), 12, "{:?}", g.edges);
        assert!(g.edges.iter().all(|e| e.source == "h"), "{:?}", g.edges);
    }

    #[test]
    fn a_chain_with_a_fixed_delay_is_recovered_with_its_direction() {
        let mut episodes = Vec::new();
        for e in 0..6 {
            let t0 = 30.0 * e as f64;
            episodes.push(Episode {
                turns: ["a", "b", "c", "d"]
                    .iter()
                    .enumerate()
                    .map(|(i, d)| turn(d, t0 + 2.0 * i as f64))
                    .collect(),
            });
        }
        let tracks: Vec<Resampled> = vec![];
        let g = graph_from_episodes(
            &episodes,
            &labels(&["a", "b", "c", "d"]),
            &Positions::new(&tracks),
            &Params::default(),
        );
        assert_eq!(
            undirected(&g),
            [
                ("a".into(), "b".into()),
                ("b".into(), "c".into()),
                ("c".into(), "d".into())
            ]
        );
        assert!(
            g.edges
                .iter()
                .all(|e| e.source < e.target && (e.lag_s - 2.0).abs() < 0.05)
        );
        assert!((g.delay.mean_s - 2.0).abs() < 0.05);
        assert_eq!(g.attributions[0][2].parent, Some(1));
    }

    #[test]
    fn a_hidden_parent_still_explains_its_children() {
        // a → b → {c, d}; b is hidden as it turns in every other episode.
        let mut episodes = Vec::new();
        for e in 0..8 {
            let t0 = 30.0 * e as f64;
            let mut b = turn("b", t0 + 1.0);
            if e % 2 == 0 {
                b.hidden_between = Some([t0 + 0.2, t0 + 1.9]);
                b.t = t0 + 1.05;
            }
            episodes.push(Episode {
                turns: vec![turn("a", t0), b, turn("c", t0 + 2.0), turn("d", t0 + 2.1)],
            });
        }
        let tracks: Vec<Resampled> = vec![];
        let g = graph_from_episodes(
            &episodes,
            &labels(&["a", "b", "c", "d"]),
            &Positions::new(&tracks),
            &Params::default(),
        );
        assert_eq!(
            undirected(&g),
            [
                ("a".into(), "b".into()),
                ("b".into(), "c".into()),
                ("b".into(), "d".into())
            ],
            "{:?}",
            g.edges
        );
    }
}
