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
//!    the density of a lag three blurs past the window's end. The delay density is a uniform
//!    law on a window `[lo, hi]` blurred by a normal law of spread `min_delay_sd_s` (the
//!    turn times' own uncertainty; at least 15 % of the delay in the first round, and 10 % of a
//!    given `delay_s`); for a turn made while hidden, the density is
//!    averaged over the interval it must lie in, so an unseen turn still explains its
//!    followers instead of pushing them onto someone else. The spatial prior
//!    `1 / (1 + (d/L)²)`, with `d` the distance between the two drones when the parent turned
//!    and `L = spatial_scale ×` the median nearest-neighbour distance, favours near links
//!    without deciding alone. The link prior is the drone's own parent distribution from the
//!    previous round (how often each drone was its parent, Dirichlet-smoothed by
//!    `parent_smoothing`): a star's follower hears from the hub in every episode but from any
//!    one other follower only now and then, so the hub wins even where the lags alone are
//!    ambiguous.
//! 3. After every round but the last, re-fit the window to the confidently attributed lags
//!    (posterior at least a half): for a uniform law the 8 % and 92 % quantiles sit 8 % of the
//!    width inside its ends (`WINDOW_QUANTILE`), which leaves out the few lags that are no hop
//!    at all. The lags of each drone from its usual parent, up to 1.5 times the window's end,
//!    may widen its long end, so that a window too narrow can grow even though its own
//!    attributions give the long hops to wrong parents. `em_iterations` rounds in all.
//!
//! The first window reaches 1.5 first hops ([`graph_from_episodes`]); `analysis` may infer a
//! flight again from one reaching 2 ([`graph_with_start`]) when the lags of the drones from
//! their likeliest parents reach past the learned window (`CommGraph::lags_past_window`).
//!
//! A link's *usage* is the number of episodes in which it was the most likely carrier of a
//! turn (either direction) divided by the number of episodes in which both of its drones
//! turned. A link is kept when its usage is
//! at least `edge_min_rate` and its support at least `edge_min_support`; it points from the
//! drone that more often turned first. With one initiator and no timing jitter a mesh only ever
//! shows one spanning tree: links that never carry a manoeuvre cannot be seen, and the report's
//! confidence says so.
//!
//! A turn made out of sight enters as the interval it must lie in, often several hops long.
//! Where there are such turns, the analysis runs the attribution twice: after the first pass,
//! [`narrowed_hidden`] narrows each hidden turn's interval to the time its followers and its
//! own parents agree on, and the second pass (whose result is kept) weighs its followers
//! against that. Without it, a hub hidden through its turn in many manoeuvres hands its
//! followers to a seen sibling that turned a moment before them, and the delay window, fitted
//! to those sibling lags, shrinks towards zero.

use std::collections::HashMap;

use serde::Serialize;

use crate::cancel::{Cancel, Cancelled};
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
    /// How sure the link is, in [0, 1]: its posterior probability under the cascade model
    /// (see [`crate::cascade`]), or, before that model has weighed it, its usage (the fraction of
    /// co-observed episodes in which it carried the manoeuvre).
    pub weight: f64,
    /// Manoeuvres the link carried first: episodes in which it was the likeliest way the
    /// follower heard of the manoeuvre (0 for a link that is known otherwise, see `basis`).
    pub support: usize,
    /// Mean lag between the two turns, seconds.
    pub lag_s: f64,
    /// How the link is known: `carried` (it carried `support` manoeuvres first), or
    /// `inferred: …` with the evidence in words.
    pub basis: String,
}

/// The `basis` of a link that carried manoeuvres first.
pub const CARRIED: &str = "carried";

/// The per-hop delay as estimated: uniform between `min_s` and `max_s`, blurred by the
/// uncertainty of turn times.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DelayEstimate {
    /// Mean, seconds.
    pub mean_s: f64,
    /// Spread (standard deviation), seconds.
    pub sd_s: f64,
    /// Shortest delay, seconds.
    pub min_s: f64,
    /// Longest delay, seconds.
    pub max_s: f64,
    /// Where the figures come from: `measured` (learned from the lags of attributed turns),
    /// `given` (the `delay_s` parameter), or `prior` (no lag to learn from: the starting value,
    /// not a measurement).
    pub source: &'static str,
}

/// The delay density: uniform on `[lo, hi]` convolved with a normal law of spread `blur`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DelayModel {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) blur: f64,
}

/// ∬ Φ: ((x² + 1)·Φ(x) + x·φ(x)) / 2, an antiderivative of [`cdf_integral`].
fn cdf_integral2(x: f64) -> f64 {
    0.5 * ((x * x + 1.0) * cdf(x) + x * (-0.5 * x * x).exp() / (std::f64::consts::TAU).sqrt())
}

/// ∫ Φ(x) dx = x·Φ(x) + φ(x).
fn cdf_integral(x: f64) -> f64 {
    x * cdf(x) + (-0.5 * x * x).exp() / (std::f64::consts::TAU).sqrt()
}

impl DelayModel {
    /// The probability that a delay exceeds `lag`: a message sent `lag` ago has not arrived.
    pub(crate) fn survival(&self, lag: f64) -> f64 {
        let s = self.blur;
        if lag < self.lo - 8.0 * s {
            return 1.0;
        }
        if lag > self.hi + 8.0 * s {
            return 0.0;
        }
        let w = self.hi - self.lo;
        let below = if w < 1e-6 {
            cdf((lag - 0.5 * (self.lo + self.hi)) / s)
        } else {
            s * (cdf_integral((lag - self.lo) / s) - cdf_integral((lag - self.hi) / s)) / w
        };
        (1.0 - below).clamp(0.0, 1.0)
    }

    /// The survival averaged over lags in `[a, b]`: the chance that a message has not arrived
    /// when the lag is only known to lie in that interval (a turn made out of sight).
    pub(crate) fn mean_survival(&self, a: f64, b: f64) -> f64 {
        if b - a < 1e-6 {
            return self.survival(0.5 * (a + b));
        }
        let big_f = |x| self.distribution_integral(x);
        (1.0 - (big_f(b) - big_f(a)) / (b - a)).clamp(0.0, 1.0)
    }

    /// An antiderivative of the delay's distribution function `F` (and so a second one of its
    /// density).
    fn distribution_integral(&self, x: f64) -> f64 {
        let s = self.blur;
        let w = self.hi - self.lo;
        if w < 1e-6 {
            s * cdf_integral((x - 0.5 * (self.lo + self.hi)) / s)
        } else {
            s * s * (cdf_integral2((x - self.lo) / s) - cdf_integral2((x - self.hi) / s)) / w
        }
    }

    /// The density of "the first message came from a drone whose turn was not seen": as
    /// unlikely as a lag three spreads past the window, and never below a thousandth of the
    /// density at the window's middle.
    pub(crate) fn unseen(&self) -> f64 {
        self.density(self.hi + 3.0 * self.blur)
            .max(1e-3 * self.density(0.5 * (self.lo + self.hi)))
    }

    pub(crate) fn density(&self, lag: f64) -> f64 {
        let w = self.hi - self.lo;
        if w < 1e-6 {
            return pdf(lag, 0.5 * (self.lo + self.hi), self.blur);
        }
        (cdf((lag - self.lo) / self.blur) - cdf((lag - self.hi) / self.blur)) / w
    }

    /// The density averaged over lags in `[a, b]`.
    fn mean_density(&self, a: f64, b: f64) -> f64 {
        if b - a < 1e-6 {
            return self.density(0.5 * (a + b));
        }
        let w = (self.hi - self.lo).max(1e-6);
        let s = self.blur;
        let part = |lo: f64| s * (cdf_integral((b - lo) / s) - cdf_integral((a - lo) / s));
        ((part(self.lo) - part(self.hi)) / (w * (b - a))).max(0.0)
    }

    /// The density of a child's turn given a parent's, averaged over the intervals each is known
    /// to lie in (`[c0, c1]` for the child, `[p0, p1]` for the parent; equal ends for a turn
    /// seen as it happened): `∬ f(t − s) dt ds / (|c|·|p|)`. Every candidate parent of one
    /// child is weighed on the same footing, whether seen or hidden.
    pub(crate) fn pair_density(&self, (c0, c1): (f64, f64), (p0, p1): (f64, f64)) -> f64 {
        const EPS: f64 = 1e-6;
        let (wc, wp) = (c1 - c0, p1 - p0);
        match (wc < EPS, wp < EPS) {
            (true, true) => self.density(c0 - p0),
            (true, false) => self.mean_density(c0 - p1, c0 - p0),
            (false, true) => self.mean_density(c0 - p0, c1 - p0),
            (false, false) => {
                let n = |x| self.distribution_integral(x);
                let double = (n(c1 - p0) - n(c1 - p1)) - (n(c0 - p0) - n(c0 - p1));
                (double / (wc * wp)).max(0.0)
            }
        }
    }

    fn estimate(&self) -> DelayEstimate {
        let w = self.hi - self.lo;
        DelayEstimate {
            mean_s: 0.5 * (self.lo + self.hi),
            sd_s: (w * w / 12.0 + self.blur * self.blur).sqrt(),
            min_s: self.lo,
            max_s: self.hi,
            source: "prior",
        }
    }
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
    /// The delay law behind [`CommGraph::delay`].
    pub(crate) model: DelayModel,
    /// What the inference concluded beyond the links that carried manoeuvres, in words.
    pub notes: Vec<String>,
    /// When the links form a path that may close into a ring: the ring's probability against
    /// the line.
    pub ring_closure: Option<f64>,
    /// Per episode, per turn: each candidate parent (index in the episode) and its posterior.
    pub(crate) posteriors: Vec<Vec<Vec<(usize, f64)>>>,
    /// Share of each drone's lags from its likeliest parent (up to 1.5 times the window's end)
    /// that lie more than two blurs past the window's end: near zero when the learned delay
    /// law holds, large when the window stopped short of the longest hops.
    pub(crate) lags_past_window: f64,
    /// The graph read both ways over its doubtful links (none when every link is near
    /// certain): the verdict weighs each reading by its probability.
    pub(crate) readings: Vec<Reading>,
}

/// One reading of a graph's doubtful links: which of them it keeps.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reading {
    /// Its probability.
    pub(crate) share: f64,
    /// Its links.
    pub(crate) edges: Vec<GraphEdge>,
    /// Where its links form a path that may close into a ring: the ring's probability.
    pub(crate) ring_closure: Option<f64>,
}

/// The delay window is fitted to this quantile of the attributed lags at each end: near the
/// extremes, because a window too narrow pushes the longest true hops onto wrong parents, but
/// past the few lags that are no hop at all (in a manoeuvre whose leader's turn was missed,
/// its followers' lags among themselves, a fraction of a hop, are attributed too).
const WINDOW_QUANTILE: f64 = 0.08;
/// Lags from a drone's usual parent count towards the delay window up to this multiple of the
/// window's current end (it may widen by half each round).
const USUAL_PARENT_REACH: f64 = 1.5;
/// A drone's usual parent is the one with at least this share of its parent distribution.
const USUAL_PARENT_SHARE: f64 = 0.6;
/// Rounds of the mixture-weight updates inside each round of the delay estimate.
const INNER_ITERATIONS: usize = 60;

/// Most (earlier turn, later turn) pairs, over all episodes, whose closeness is kept in a
/// table (8 bytes each) rather than looked up again in every round.
const CLOSENESS_TABLE_MAX: usize = 1 << 22;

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

pub(crate) fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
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

/// Infers the communication graph over `drones` from the episodes. `positions` gives where each
/// drone was, for the spatial prior.
///
/// # Errors
/// [`Cancelled`] once `cancel` is raised (looked at in every round of the EM).
pub fn graph_from_episodes(
    episodes: &[Episode],
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
) -> Result<CommGraph, Cancelled> {
    graph_with_start(episodes, drones, positions, params, cancel, START_HI)
}

/// The long end of the first delay window, in first-hop delays (its short end is half of one).
pub(crate) const START_HI: f64 = 1.5;

/// [`graph_from_episodes`] with the first delay window reaching `start_hi` first-hop delays.
pub(crate) fn graph_with_start(
    episodes: &[Episode],
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
    start_hi: f64,
) -> Result<CommGraph, Cancelled> {
    let mut nodes: Vec<String> = drones.to_vec();
    nodes.sort_by(|a, b| cmp_labels(a, b));
    let index: HashMap<&str, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    let n = nodes.len();
    let key = |a: usize, b: usize| (a.min(b), a.max(b));
    // Dense (parent, child) tables; parent `n` is "parent unseen".
    let cell = |p: usize, c: usize| p * n + c;
    let null_row = n;
    let ids: Vec<Vec<Option<usize>>> = episodes
        .iter()
        .map(|ep| {
            ep.turns
                .iter()
                .map(|t| index.get(t.drone.as_str()).copied())
                .collect()
        })
        .collect();

    // Episodes in which each pair turned together.
    let mut together = vec![0u32; n * n];
    for ep_ids in &ids {
        let present: Vec<usize> = ep_ids.iter().flatten().copied().collect();
        for (x, &a) in present.iter().enumerate() {
            for &b in &present[x + 1..] {
                together[cell(a.min(b), a.max(b))] += 1;
            }
        }
    }

    let scale = spatial_length(episodes, &nodes, positions) * params.spatial_scale;
    // How close the drone of turn k was to that of an earlier turn j when j turned.
    let closeness = |ep: &Episode, k: usize, j: usize| -> f64 {
        if scale <= 0.0 {
            return 1.0;
        }
        let (p, c) = (&ep.turns[j], &ep.turns[k]);
        let pp = positions.at(&p.drone, p.t).unwrap_or([p.x, p.y, p.z]);
        let cp = positions.at(&c.drone, p.t).unwrap_or([c.x, c.y, c.z]);
        1.0 / (1.0 + (dist(pp, cp) / scale).powi(2))
    };
    // Every round asks for the same pairs: where the table fits, they are looked up once.
    let pairs: usize = episodes.iter().map(|ep| ep.turns.len().pow(2)).sum();
    let threads = crate::par::cores_for(episodes.iter().map(|ep| ep.turns.len()).sum());
    let table: Option<Vec<Vec<f64>>> = (pairs <= CLOSENESS_TABLE_MAX).then(|| {
        crate::par::map_on(threads, episodes, |ep| {
            let m = ep.turns.len();
            let mut row = vec![0.0; m * m];
            for j in 0..m {
                for k in j + 1..m {
                    row[j * m + k] = closeness(ep, k, j);
                }
            }
            row
        })
    });
    let spatial = |e: usize, k: usize, j: usize| -> f64 {
        match &table {
            Some(t) => t[e][j * episodes[e].turns.len() + k],
            None => closeness(&episodes[e], k, j),
        }
    };
    // The widest uncertainty of a turn time in each episode bounds how far back to look.
    let spread: Vec<f64> = episodes
        .iter()
        .map(|ep| {
            ep.turns
                .iter()
                .map(|t| t.t_max() - t.t_min())
                .fold(0.0, f64::max)
        })
        .collect();

    let fixed = params.delay_s > 0.0;
    let mut measured = false;
    let mu0 = if fixed {
        params.delay_s
    } else {
        first_hop_delay(episodes).unwrap_or(1.0)
    };
    // Until the lags have been attributed, the delay is only roughly known: a wide window.
    let mut model = if fixed {
        DelayModel {
            lo: mu0,
            hi: mu0,
            blur: params.min_delay_sd_s.max(0.1 * mu0),
        }
    } else {
        DelayModel {
            lo: 0.5 * mu0,
            hi: start_hi * mu0,
            blur: params.min_delay_sd_s.max(0.15 * mu0),
        }
    };
    let alpha = params.parent_smoothing.max(1e-6);
    // Each drone's parent distribution: a weight per candidate parent, learned.
    let mut theta = vec![1.0f64; (n + 1) * n];
    let mut support = vec![0.0f64; (n + 1) * n];
    // Per episode, per turn: (candidate index in the episode, posterior).
    let mut posteriors: Vec<Vec<Vec<(usize, f64)>>> = Vec::new();
    let mut null_posterior: Vec<Vec<f64>> = Vec::new();
    let mut lags_past_window = 0.0;
    for round in 0..params.em_iterations.max(1) {
        cancel.check()?;
        let null = model.unseen();
        let candidates = candidates_under(&model, episodes, &spread, null);
        let prior = ParentPrior::new(&candidates, &ids, &spatial, n, alpha);
        learn_parent_weights(&mut theta, &candidates, &ids, &prior, null, n, cancel)?;
        // Posteriors with the learned weights; support and lags from them.
        support.iter_mut().for_each(|x| *x = 0.0);
        let mut lags: Vec<(f64, f64)> = Vec::new();
        posteriors = Vec::with_capacity(episodes.len());
        null_posterior = Vec::with_capacity(episodes.len());
        for (e, ep) in episodes.iter().enumerate() {
            let mut ep_post = Vec::with_capacity(ep.turns.len());
            let mut ep_null = Vec::with_capacity(ep.turns.len());
            for (k, child) in ep.turns.iter().enumerate() {
                let c = ids[e][k];
                let weight = |j: usize, d: f64| match (ids[e][j], c) {
                    (Some(p), Some(c)) => d * theta[cell(p, c)],
                    _ => d,
                };
                let nw = null * c.map_or(1.0, |c| theta[cell(null_row, c)]);
                let cs = &candidates[e][k];
                let z: f64 = nw + cs.iter().map(|&(j, d)| weight(j, d)).sum::<f64>();
                let post: Vec<(usize, f64)> =
                    cs.iter().map(|&(j, d)| (j, weight(j, d) / z)).collect();
                for &(j, p) in &post {
                    let parent = &ep.turns[j];
                    if let (Some(c), Some(pi)) = (c, ids[e][j]) {
                        support[cell(pi, c)] += p;
                    }
                    if parent.hidden_between.is_none() && child.hidden_between.is_none() {
                        lags.push((child.t - parent.t, p));
                    }
                }
                ep_null.push(if k == 0 { 1.0 } else { nw / z });
                ep_post.push(post);
            }
            posteriors.push(ep_post);
            null_posterior.push(ep_null);
        }
        // The first round lets the parent distributions form around the initial delay; then the
        // delay window follows the confidently attributed lags: for a uniform law the q and
        // 1 − q quantiles sit q of the width inside its ends.
        if !fixed && round + 1 < params.em_iterations.max(1) {
            lags.retain(|&(_, w)| w >= 0.5);
            let mut usual = usual_parent_lags(
                episodes,
                &ids,
                &theta,
                &prior,
                n,
                model.hi,
                USUAL_PARENT_SHARE,
            );
            if let Some(m) = fit_window(&mut lags, &mut usual, params.min_delay_sd_s) {
                model = m;
                measured = true;
            }
        }
        if round + 1 == params.em_iterations.max(1) {
            // Each drone's lags from its likeliest parent, whatever its share: under the law
            // learned, hardly any reach past the window's end.
            let from_top = usual_parent_lags(episodes, &ids, &theta, &prior, n, model.hi, 0.0);
            let past = from_top
                .iter()
                .filter(|l| l.0 > model.hi + 2.0 * model.blur)
                .count();
            lags_past_window = past as f64 / from_top.len().max(1) as f64;
        }
    }

    // Links and their statistics.
    let mut pair_support: HashMap<(usize, usize), f64> = HashMap::new();
    for p in 0..n {
        for c in 0..n {
            if support[cell(p, c)] > 0.0 {
                *pair_support.entry(key(p, c)).or_default() += support[cell(p, c)];
            }
        }
    }
    // Which link carried each turn: the most likely parent when it beats "parent unseen".
    // Counting these wins rather than summing weights lets the stronger explanation take the
    // ambiguous episodes, so a cousin that fits now and then gathers no support, while the
    // second parent of a ring or mesh drone, first in the episodes where the other one turned
    // late, still does.
    let mut wins: HashMap<(usize, usize), f64> = HashMap::new();
    let mut lag_sum: HashMap<(usize, usize), (f64, f64)> = HashMap::new();
    let mut directed = vec![0.0f64; n * n];
    for (e, ep_post) in posteriors.iter().enumerate() {
        for (k, post) in ep_post.iter().enumerate() {
            let Some(c) = ids[e][k] else { continue };
            for &(j, p) in post {
                if let Some(a) = ids[e][j] {
                    let x = lag_sum.entry(key(a, c)).or_default();
                    x.0 += p * (episodes[e].turns[k].t - episodes[e].turns[j].t);
                    x.1 += p;
                }
            }
            let Some(&(j, p)) = post.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else {
                continue;
            };
            if p <= null_posterior[e][k] {
                continue;
            }
            if let Some(a) = ids[e][j] {
                *wins.entry(key(a, c)).or_default() += 1.0;
                directed[cell(a, c)] += 1.0;
            }
        }
    }
    let mut edges = Vec::new();
    let mut kept = vec![false; n * n];
    let mut pairs: Vec<(&(usize, usize), &f64)> = wins.iter().collect();
    pairs.sort_by(|a, b| a.0.cmp(b.0));
    for (&(a, b), &s) in pairs {
        let count = f64::from(together[cell(a, b)]);
        let rate = if count > 0.0 { s / count } else { 0.0 };
        if rate < params.edge_min_rate || s < params.edge_min_support {
            continue;
        }
        let (src, dst) = if directed[cell(a, b)] >= directed[cell(b, a)] {
            (a, b)
        } else {
            (b, a)
        };
        let (ls, lw) = lag_sum.get(&(a, b)).copied().unwrap_or((0.0, 0.0));
        edges.push(GraphEdge {
            source: nodes[src].clone(),
            target: nodes[dst].clone(),
            weight: rate.min(1.0),
            support: s.round() as usize,
            lag_s: if lw > 0.0 { ls / lw } else { 0.0 },
            basis: CARRIED.to_string(),
        });
        kept[cell(a, b)] = true;
        kept[cell(b, a)] = true;
    }

    // Each turn's parent along the kept links.
    let attributions = posteriors
        .iter()
        .enumerate()
        .map(|(e, ep_post)| {
            ep_post
                .iter()
                .enumerate()
                .map(|(k, post)| {
                    let best = post
                        .iter()
                        .filter(|(j, _)| matches!((ids[e][*j], ids[e][k]), (Some(p), Some(c)) if kept[cell(p, c)]))
                        .max_by(|a, b| a.1.total_cmp(&b.1));
                    Attribution { child: k, parent: best.map(|b| b.0), confidence: best.map_or(0.0, |b| b.1) }
                })
                .collect()
        })
        .collect();

    Ok(CommGraph {
        nodes,
        edges,
        delay: DelayEstimate {
            source: if fixed {
                "given"
            } else if measured {
                "measured"
            } else {
                "prior"
            },
            ..model.estimate()
        },
        attributions,
        pair_support,
        model,
        notes: Vec::new(),
        ring_closure: None,
        readings: Vec::new(),
        posteriors,
        lags_past_window,
    })
}

/// Per episode, per turn: its candidate parents (index in the episode) with the delay density.
type Candidates = Vec<Vec<Vec<(usize, f64)>>>;

/// Candidate parents of every turn with their likelihood under the delay model: earlier
/// turners of the episode whose lag the model allows (looking back no further than the
/// window's end plus the episode's widest turn-time uncertainty).
fn candidates_under(
    model: &DelayModel,
    episodes: &[Episode],
    spread: &[f64],
    null: f64,
) -> Candidates {
    let reach = model.hi + 6.0 * model.blur;
    let spread: Vec<(&Episode, f64)> = episodes.iter().zip(spread.iter().copied()).collect();
    let threads = crate::par::cores_for(spread.iter().map(|(ep, _)| ep.turns.len()).sum());
    crate::par::map_on(threads, &spread, |&(ep, spread)| {
        (0..ep.turns.len())
            .map(|k| {
                let child = &ep.turns[k];
                let mut out = Vec::new();
                for j in (0..k).rev() {
                    let parent = &ep.turns[j];
                    if child.t - parent.t > reach + spread {
                        break;
                    }
                    if child.t_max() - parent.t_min() <= 0.0 {
                        continue;
                    }
                    let d = model.pair_density(
                        (child.t_min(), child.t_max()),
                        (parent.t_min(), parent.t_max()),
                    );
                    if d > 1e-9 * null {
                        out.push((j, d));
                    }
                }
                out
            })
            .collect()
    })
}

/// The prior of every drone's parent distribution. The spatial prior enters as pseudo-episodes
/// shared among a drone's candidate parents in proportion to their closeness: it decides where
/// the timing cannot, and fades as episodes that tell the candidates apart accumulate.
struct ParentPrior {
    /// Mean closeness per (parent, child) cell; the "unseen" row is 1.
    near: Vec<f64>,
    /// How often each (parent, child) pair was a candidate (0: never).
    near_count: Vec<f64>,
    /// Per child: number of candidate parents, "unseen" included.
    kinds: Vec<f64>,
    /// Per child: summed closeness of its candidates.
    near_total: Vec<f64>,
    /// Smoothing, pseudo-episodes per candidate.
    alpha: f64,
}

impl ParentPrior {
    fn new(
        candidates: &Candidates,
        ids: &[Vec<Option<usize>>],
        spatial: &dyn Fn(usize, usize, usize) -> f64,
        n: usize,
        alpha: f64,
    ) -> Self {
        let cell = |p: usize, c: usize| p * n + c;
        let mut near_sum = vec![0.0f64; (n + 1) * n];
        let mut near_count = vec![0.0f64; (n + 1) * n];
        for (e, ep_c) in candidates.iter().enumerate() {
            for (k, cs) in ep_c.iter().enumerate() {
                let Some(c) = ids[e][k] else { continue };
                for &(j, _) in cs {
                    if let Some(p) = ids[e][j] {
                        near_sum[cell(p, c)] += spatial(e, k, j);
                        near_count[cell(p, c)] += 1.0;
                    }
                }
                near_sum[cell(n, c)] = 1.0;
                near_count[cell(n, c)] = 1.0;
            }
        }
        let near: Vec<f64> = near_sum
            .iter()
            .zip(&near_count)
            .map(|(s, c)| if *c > 0.0 { s / c } else { 0.0 })
            .collect();
        let mut kinds = vec![0.0f64; n];
        let mut near_total = vec![0.0f64; n];
        for p in 0..=n {
            for c in 0..n {
                if near_count[cell(p, c)] > 0.0 {
                    kinds[c] += 1.0;
                    near_total[c] += near[cell(p, c)];
                }
            }
        }
        ParentPrior {
            near,
            near_count,
            kinds,
            near_total,
            alpha,
        }
    }
}

/// Mixture weights of every drone's parent distribution, by many cheap EM steps with the
/// likelihoods fixed: where several candidates fit a turn equally well, only the episodes that
/// tell them apart move the weights, so convergence is slow and needs the inner loop.
fn learn_parent_weights(
    theta: &mut [f64],
    candidates: &Candidates,
    ids: &[Vec<Option<usize>>],
    prior: &ParentPrior,
    null: f64,
    n: usize,
    cancel: Cancel<'_>,
) -> Result<(), Cancelled> {
    let cell = |p: usize, c: usize| p * n + c;
    // The turns as flat arrays, built once: per turn its "unseen" cell and the range of its
    // candidates; per candidate its (parent, child) cell and delay density. Each drone's turns
    // touch only the cells of its own parents, so the drones are learned apart.
    let mut turns: Vec<Vec<(usize, usize, usize)>> = vec![Vec::new(); n];
    let mut cells: Vec<usize> = Vec::new();
    let mut dens: Vec<f64> = Vec::new();
    let mut totals = vec![0.0f64; n];
    for (e, ep_c) in candidates.iter().enumerate() {
        for (k, cs) in ep_c.iter().enumerate().skip(1) {
            let Some(c) = ids[e][k] else { continue };
            let start = cells.len();
            for &(j, d) in cs {
                if let Some(p) = ids[e][j] {
                    cells.push(cell(p, c));
                    dens.push(d);
                }
            }
            turns[c].push((cell(n, c), start, cells.len()));
            totals[c] += 1.0;
        }
    }
    // Per drone, the cells the prior allows, with their pseudo-counts and normalisers.
    let active: Vec<Vec<(usize, f64, f64)>> = (0..n)
        .map(|c| {
            (0..=n)
                .filter_map(|p| {
                    let i = cell(p, c);
                    if prior.near_count[i] == 0.0 {
                        return None;
                    }
                    let (alpha, kinds) = (prior.alpha, prior.kinds[c]);
                    let pseudo = alpha * kinds * prior.near[i] / prior.near_total[c].max(1e-9);
                    Some((i, pseudo, kinds / (totals[c] + alpha * kinds)))
                })
                .collect()
        })
        .collect();
    // The drones in one block per core, of about equal work. Each block runs the same rounds on
    // its own cells; after each round the blocks compare their largest change, and all stop at
    // the first round in which no cell anywhere moved more than 1e-6, as one loop over every
    // drone would: the weights are the same, bit for bit, whatever the number of blocks.
    // A drone's work: its candidates and its "unseen" cells, over all its turns.
    let work: Vec<usize> = turns
        .iter()
        .map(|ts| ts.iter().map(|&(_, start, end)| end - start + 1).sum())
        .collect();
    let blocks = balanced_blocks(
        &work,
        crate::par::cores_for(turns.iter().map(Vec::len).sum()),
    );
    let rounds = RoundSync::new(blocks.len());
    let learn_block = |slot: usize, block: &std::ops::Range<usize>| {
        // A block that fails lets the others go instead of leaving them waiting for it.
        let _leave = rounds.leave_on_panic();
        let mut theta = theta.to_vec();
        let mut counts = vec![0.0f64; (n + 1) * n];
        for round in 0..INNER_ITERATIONS {
            let stopped = cancel.raised();
            let mut change = 0.0f64;
            for c in block.clone() {
                for &(i, _, _) in &active[c] {
                    counts[i] = 0.0;
                }
                for &(null_cell, start, end) in &turns[c] {
                    let nw = null * theta[null_cell];
                    let z: f64 = nw
                        + cells[start..end]
                            .iter()
                            .zip(&dens[start..end])
                            .map(|(&i, &d)| d * theta[i])
                            .sum::<f64>();
                    let scale = 1.0 / z;
                    for (&i, &d) in cells[start..end].iter().zip(&dens[start..end]) {
                        counts[i] += d * theta[i] * scale;
                    }
                    counts[null_cell] += nw * scale;
                }
                for &(i, pseudo, norm) in &active[c] {
                    let next = (counts[i] + pseudo) * norm;
                    change = change.max((next - theta[i]).abs());
                    theta[i] = next;
                }
            }
            match rounds.end(slot, round, change, stopped) {
                Round::Cancelled => return Err(Cancelled),
                Round::Converged => break,
                Round::Again => {}
            }
        }
        Ok(theta)
    };
    // One thread a block (each waits for the others at the end of a round).
    let learned: Vec<Result<Vec<f64>, Cancelled>> = std::thread::scope(|scope| {
        let learn_block = &learn_block;
        let others: Vec<_> = blocks
            .iter()
            .enumerate()
            .skip(1)
            .map(|(slot, block)| scope.spawn(move || learn_block(slot, block)))
            .collect();
        let mut all = vec![learn_block(0, &blocks[0])];
        for h in others {
            all.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        all
    });
    for (block, learned) in blocks.iter().zip(learned) {
        let learned = learned?;
        for c in block.clone() {
            for p in 0..=n {
                theta[cell(p, c)] = learned[cell(p, c)];
            }
        }
    }
    Ok(())
}

/// `0..work.len()` cut into at most `parts` contiguous ranges of about equal summed work.
fn balanced_blocks(work: &[usize], parts: usize) -> Vec<std::ops::Range<usize>> {
    let total: usize = work.iter().sum();
    let parts = parts.clamp(1, work.len().max(1));
    let mut blocks = Vec::with_capacity(parts);
    let (mut start, mut done) = (0, 0);
    for (i, w) in work.iter().enumerate() {
        done += w;
        if done * parts >= total * (blocks.len() + 1) && blocks.len() + 1 < parts {
            blocks.push(start..i + 1);
            start = i + 1;
        }
    }
    blocks.push(start..work.len());
    blocks
}

/// What the blocks of [`learn_parent_weights`] decide together at the end of a round.
enum Round {
    Again,
    Converged,
    Cancelled,
}

/// The end of a round for blocks run side by side: each posts its largest change and whether
/// it saw the cancellation, waits for the others, and all take the same decision. Two sets of
/// slots, by the round's parity, so a block that runs ahead never overwrites what a slower one
/// still has to read. A block that panics marks the rounds lost, and the others stop (as if
/// cancelled) rather than wait for it; its panic goes on in the caller.
struct RoundSync {
    blocks: usize,
    state: std::sync::Mutex<RoundState>,
    turn: std::sync::Condvar,
}

struct RoundState {
    arrived: usize,
    generation: usize,
    change: [Vec<f64>; 2],
    stopped: [Vec<bool>; 2],
    lost: bool,
}

impl RoundSync {
    fn new(blocks: usize) -> Self {
        RoundSync {
            blocks,
            state: std::sync::Mutex::new(RoundState {
                arrived: 0,
                generation: 0,
                change: [vec![0.0; blocks], vec![0.0; blocks]],
                stopped: [vec![false; blocks], vec![false; blocks]],
                lost: false,
            }),
            turn: std::sync::Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, RoundState> {
        // No code panics while holding the lock; a poisoned one still holds whole values.
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Block `slot` ends `round` with its largest `change`, having seen the cancellation or not.
    fn end(&self, slot: usize, round: usize, change: f64, stopped: bool) -> Round {
        let parity = round % 2;
        let mut state = self.lock();
        state.change[parity][slot] = change;
        state.stopped[parity][slot] = stopped;
        state.arrived += 1;
        if state.arrived == self.blocks {
            state.arrived = 0;
            state.generation += 1;
            self.turn.notify_all();
        } else {
            let generation = state.generation;
            while state.generation == generation && !state.lost {
                state = self
                    .turn
                    .wait(state)
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
            }
        }
        if state.lost || state.stopped[parity].iter().any(|&s| s) {
            return Round::Cancelled;
        }
        let most = state.change[parity].iter().copied().fold(0.0, f64::max);
        if most < 1e-6 {
            Round::Converged
        } else {
            Round::Again
        }
    }

    /// A guard that marks the rounds lost if its block unwinds.
    fn leave_on_panic(&self) -> LeaveOnPanic<'_> {
        LeaveOnPanic(self)
    }
}

/// See [`RoundSync::leave_on_panic`].
struct LeaveOnPanic<'a>(&'a RoundSync);

impl Drop for LeaveOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.lock().lost = true;
            self.0.turn.notify_all();
        }
    }
}

/// Lags from each drone's usual parent, in every episode where both turned in view, up to
/// [`USUAL_PARENT_REACH`] times the window's end. A window that is too narrow cannot widen from
/// its own attributions (the long hops it leaves out are given to wrong parents), so these count
/// too. Only drones that mostly hear from one parent have a usual parent: a mesh drone hears
/// from several, and the lag from any one of them may span other paths.
fn usual_parent_lags(
    episodes: &[Episode],
    ids: &[Vec<Option<usize>>],
    theta: &[f64],
    prior: &ParentPrior,
    n: usize,
    window_end: f64,
    share: f64,
) -> Vec<(f64, f64)> {
    let cell = |p: usize, c: usize| p * n + c;
    let usual: Vec<Option<usize>> = (0..n)
        .map(|c| {
            let total: f64 = (0..n)
                .filter(|&p| prior.near_count[cell(p, c)] > 0.0)
                .map(|p| theta[cell(p, c)])
                .sum();
            (0..n)
                .filter(|&p| p != c && prior.near_count[cell(p, c)] > 0.0)
                .max_by(|&a, &b| theta[cell(a, c)].total_cmp(&theta[cell(b, c)]))
                .filter(|&p| theta[cell(p, c)] >= share * total)
        })
        .collect();
    let mut lags = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        let at: HashMap<usize, &crate::turns::TurnEvent> = ids[e]
            .iter()
            .zip(&ep.turns)
            .filter_map(|(id, t)| id.map(|i| (i, t)))
            .collect();
        for (c, child) in &at {
            let Some(parent) = usual[*c].and_then(|p| at.get(&p)) else {
                continue;
            };
            if child.hidden_between.is_some() || parent.hidden_between.is_some() {
                continue;
            }
            let lag = child.t - parent.t;
            if lag > 0.0 && lag <= USUAL_PARENT_REACH * window_end {
                lags.push((lag, 1.0));
            }
        }
    }
    lags
}

/// The delay window from the confidently attributed lags: for a uniform law the q and 1 − q
/// quantiles sit q of the width inside its ends. The usual parents' lags only ever widen its
/// long end (a short lag from a usual parent can be a message that came another way). `None`
/// with fewer than three lags.
fn fit_window(lags: &mut [(f64, f64)], usual: &mut [(f64, f64)], blur: f64) -> Option<DelayModel> {
    if lags.len() < 3 {
        return None;
    }
    let q = WINDOW_QUANTILE;
    let low = weighted_quantile(lags, q);
    let mut high = weighted_quantile(lags, 1.0 - q);
    if usual.len() >= 3 {
        high = high.max(weighted_quantile(usual, 1.0 - q));
    }
    let width = ((high - low) / (1.0 - 2.0 * q)).max(0.0);
    Some(DelayModel {
        lo: (low - q * width).max(0.0),
        hi: high + q * width,
        blur,
    })
}

/// Grid points over a hidden turn's interval at which its time is weighed.
const HIDDEN_GRID: usize = 33;

/// The episodes with each hidden turn's interval narrowed to what its links allow.
///
/// A turn made out of sight is known only to lie in an interval, often several hops long, and
/// weighing every follower against that whole interval on its own lets the turn take a
/// different time for each follower: the interval's average density is low, and a seen sibling
/// that turned a moment earlier fits better. The turn took one time, and its followers and its
/// own parents say, together, when. Given a pass of the attribution (each turn's candidate
/// parents with their posteriors under the learned parent weights), the likelihood of the
/// hidden turn's time `t` is
///
/// ```text
/// Π_children (p_c · f(t_c − t) / f̄_c + 1 − p_c) · (Σ_parents p_q · f(t − t_q) / f̄_q + p_0)
/// ```
///
/// with `p_c` the posterior that child `c` heard from it, `f̄` the density that pass used (the
/// average over the interval) and `p_0` the posterior that its own parent went unseen: each
/// factor is one turn's likelihood as a function of `t`, its other candidates held as they
/// were, so a follower that probably heard from someone else hardly pulls. The time is weighed
/// on a grid over the interval, and the interval becomes the uniform one with the same mean and
/// spread, inside the old one. The turns are put in time order again. `None` when no interval
/// narrowed.
pub(crate) fn narrowed_hidden(episodes: &[Episode], graph: &CommGraph) -> Option<Vec<Episode>> {
    let model = &graph.model;
    let mut changed = false;
    let mut out = episodes.to_vec();
    for (e, ep) in episodes.iter().enumerate() {
        let Some(post) = graph.posteriors.get(e) else {
            continue;
        };
        // Per turn: the later turns that may have heard from it, with the posterior.
        let mut heard_by: Vec<Vec<(usize, f64)>> = vec![Vec::new(); ep.turns.len()];
        for (k, cs) in post.iter().enumerate() {
            for &(j, p) in cs {
                heard_by[j].push((k, p));
            }
        }
        let mut moved = false;
        for (j, turn) in ep.turns.iter().enumerate() {
            let Some([a, b]) = turn.hidden_between else {
                continue;
            };
            if b - a < 1e-6 {
                continue;
            }
            let own = (a, b);
            // Each follower that may have heard from it: (its interval, the posterior, the
            // density the attribution used).
            let children: Vec<((f64, f64), f64, f64)> = heard_by[j]
                .iter()
                .filter_map(|&(k, p)| {
                    let c = &ep.turns[k];
                    let span = (c.t_min(), c.t_max());
                    let d = model.pair_density(span, own);
                    (p > 1e-3 && d > 1e-12).then_some((span, p, d))
                })
                .collect();
            let parents: Vec<((f64, f64), f64, f64)> = post
                .get(j)
                .into_iter()
                .flatten()
                .filter_map(|&(i, p)| {
                    let q = &ep.turns[i];
                    let span = (q.t_min(), q.t_max());
                    let d = model.pair_density(own, span);
                    (d > 1e-12).then_some((span, p, d))
                })
                .collect();
            if children.is_empty() && parents.is_empty() {
                continue;
            }
            let unexplained = 1.0 - parents.iter().map(|x| x.1).sum::<f64>();
            let step = (b - a) / (HIDDEN_GRID - 1) as f64;
            let grid: Vec<(f64, f64)> = (0..HIDDEN_GRID)
                .map(|g| {
                    let t = a + step * g as f64;
                    let heard: f64 = children
                        .iter()
                        .map(|&(c, p, d)| {
                            (p * model.pair_density(c, (t, t)) / d + 1.0 - p)
                                .max(1e-300)
                                .ln()
                        })
                        .sum();
                    let from = parents
                        .iter()
                        .map(|&(q, p, d)| p * model.pair_density((t, t), q) / d)
                        .sum::<f64>()
                        + unexplained.max(0.0);
                    let fwd = if parents.is_empty() {
                        0.0
                    } else {
                        from.max(1e-300).ln()
                    };
                    (t, heard + fwd)
                })
                .collect();
            let top = grid.iter().map(|g| g.1).fold(f64::NEG_INFINITY, f64::max);
            if !top.is_finite() {
                continue;
            }
            let w: Vec<f64> = grid.iter().map(|g| (g.1 - top).exp()).collect();
            let total: f64 = w.iter().sum();
            let mean = grid.iter().zip(&w).map(|(g, w)| g.0 * w).sum::<f64>() / total;
            let var = grid
                .iter()
                .zip(&w)
                .map(|(g, w)| w * (g.0 - mean).powi(2))
                .sum::<f64>()
                / total;
            let half = (3.0 * var).sqrt().max(0.5 * step);
            let (lo, hi) = ((mean - half).max(a), (mean + half).min(b));
            if lo.is_finite() && hi.is_finite() && hi - lo < b - a - 1e-9 {
                let t = &mut out[e].turns[j];
                t.hidden_between = Some([lo, hi]);
                t.t = 0.5 * (lo + hi);
                moved = true;
            }
        }
        if moved {
            out[e].turns.sort_by(|x, y| x.t.total_cmp(&y.t));
            changed = true;
        }
    }
    changed.then_some(out)
}

/// Median over turns of the distance from the turning drone to its nearest other drone.
fn spatial_length(episodes: &[Episode], nodes: &[String], positions: &Positions<'_>) -> f64 {
    let nearest = |turn: &crate::turns::TurnEvent| -> Option<f64> {
        let me = positions.at(&turn.drone, turn.t)?;
        let nearest = nodes
            .iter()
            .filter(|n| **n != turn.drone)
            .filter_map(|n| positions.at(n, turn.t))
            .map(|p| dist(me, p))
            .fold(f64::INFINITY, f64::min);
        nearest.is_finite().then_some(nearest)
    };
    let threads = crate::par::cores_for(episodes.iter().map(|e| e.turns.len()).sum());
    let mut d: Vec<f64> = crate::par::map_on(threads, episodes, |e| {
        e.turns.iter().filter_map(nearest).collect::<Vec<f64>>()
    })
    .concat();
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

/// The weighted `q`-quantile of `(value, weight)` pairs (sorts them).
fn weighted_quantile(values: &mut [(f64, f64)], q: f64) -> f64 {
    values.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = values.iter().map(|x| x.1).sum();
    let mut acc = 0.0;
    for &(x, w) in values.iter() {
        acc += w;
        if acc >= q * total {
            return x;
        }
    }
    values.last().map_or(0.0, |x| x.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::turns::TurnEvent;

    fn turn(drone: &str, t: f64) -> TurnEvent {
        TurnEvent::seen(drone, t)
    }

    /// The graph of `episodes` over `drones`, without positions (no spatial prior).
    fn infer(episodes: &[Episode], drones: &[&str]) -> CommGraph {
        let tracks: Vec<Resampled> = vec![];
        graph_from_episodes(
            episodes,
            &labels(drones),
            &Positions::new(&tracks),
            &Params::default(),
            Cancel::NEVER,
        )
        .expect("never cancelled")
    }

    fn labels(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn drones_are_cut_into_blocks_of_about_equal_work() {
        assert_eq!(balanced_blocks(&[5, 5, 5, 5], 2), [0..2, 2..4]);
        assert_eq!(balanced_blocks(&[9, 1, 1, 1], 2), [0..1, 1..4]);
        assert_eq!(balanced_blocks(&[1, 1, 1], 8), [0..1, 1..2, 2..3]);
        assert_eq!(
            balanced_blocks(&[], 4),
            vec![std::ops::Range { start: 0, end: 0 }]
        );
        let blocks = balanced_blocks(&[3, 0, 7, 2, 2, 9, 1], 3);
        assert_eq!(blocks.first().unwrap().start, 0);
        assert_eq!(blocks.last().unwrap().end, 7);
        assert!(
            blocks.windows(2).all(|w| w[0].end == w[1].start),
            "{blocks:?}"
        );
    }

    #[test]
    fn a_block_that_fails_does_not_leave_the_others_waiting() {
        let rounds = RoundSync::new(2);
        let outcome = std::thread::scope(|scope| {
            let failing = scope.spawn(|| {
                let _leave = rounds.leave_on_panic();
                panic!("a block fails before the end of its round");
            });
            let waiting = scope.spawn(|| rounds.end(1, 0, 1.0, false));
            assert!(failing.join().is_err());
            waiting.join().unwrap()
        });
        assert!(matches!(outcome, Round::Cancelled));
        // Two blocks that both arrive go on together, then stop together.
        let rounds = RoundSync::new(2);
        let (a, b) = std::thread::scope(|scope| {
            let a = scope.spawn(|| [rounds.end(0, 0, 1.0, false), rounds.end(0, 1, 1e-9, false)]);
            let b = scope.spawn(|| [rounds.end(1, 0, 1e-9, false), rounds.end(1, 1, 1e-9, false)]);
            (a.join().unwrap(), b.join().unwrap())
        });
        for r in [a, b] {
            assert!(matches!(r, [Round::Again, Round::Converged]));
        }
    }

    #[test]
    fn the_graph_is_the_same_on_one_core_and_on_several() {
        // A 12-drone ring; each manoeuvre starts at another drone and runs both ways round,
        // with uneven hops.
        let n = 12;
        let names: Vec<String> = (1..=n).map(|i| format!("d{i}")).collect();
        let episodes: Vec<Episode> = (0..30)
            .map(|e| {
                let mut turns: Vec<TurnEvent> = (0..n)
                    .map(|k| {
                        let hops = k.min(n - k) as f64;
                        let jitter = 0.3 * ((e * n + k) as f64 * 1.7).sin();
                        turn(
                            &names[(e + k) % n],
                            100.0 * e as f64 + hops * (1.0 + jitter),
                        )
                    })
                    .collect();
                turns.sort_by(|a, b| a.t.total_cmp(&b.t));
                Episode { turns }
            })
            .collect();
        let drones: Vec<&str> = names.iter().map(String::as_str).collect();
        let one = crate::par::with_cores(1, || infer(&episodes, &drones));
        for cores in [2, 3, 5] {
            let several = crate::par::with_cores(cores, || infer(&episodes, &drones));
            assert_eq!(several, one, "{cores} cores");
        }
        assert!(one.edges.len() >= n - 1, "{:?}", one.edges);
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
    fn the_mean_survival_is_the_survival_averaged_over_the_interval() {
        for model in [
            DelayModel {
                lo: 0.7,
                hi: 1.3,
                blur: 0.08,
            },
            DelayModel {
                lo: 1.0,
                hi: 1.0,
                blur: 0.1,
            },
        ] {
            for (a, b) in [(-0.5, 0.4), (0.2, 1.1), (0.9, 2.5), (1.0, 1.0)] {
                let steps = 20_000;
                let h = (b - a) / f64::from(steps);
                let numeric = if h == 0.0 {
                    model.survival(a)
                } else {
                    (0..steps)
                        .map(|i| model.survival(a + (f64::from(i) + 0.5) * h))
                        .sum::<f64>()
                        / f64::from(steps)
                };
                let closed = model.mean_survival(a, b);
                assert!(
                    (closed - numeric).abs() < 1e-6,
                    "{model:?} over [{a}, {b}]: {closed} against {numeric}"
                );
            }
        }
        // Wholly before the shortest delay nothing can have arrived; wholly after the longest,
        // everything has.
        let m = DelayModel {
            lo: 0.7,
            hi: 1.3,
            blur: 0.05,
        };
        assert!((m.mean_survival(-1.0, 0.3) - 1.0).abs() < 1e-9);
        assert!(m.mean_survival(1.8, 3.0) < 1e-9);
    }

    #[test]
    fn two_hidden_turns_are_weighed_under_a_fixed_delay_too() {
        // The density of a child's turn in [c0, c1] given a parent's in [p0, p1] is the
        // density averaged over both intervals, also when the delay is given exactly.
        for model in [
            DelayModel {
                lo: 1.0,
                hi: 1.0,
                blur: 0.1,
            },
            DelayModel {
                lo: 0.7,
                hi: 1.3,
                blur: 0.08,
            },
        ] {
            let (child, parent) = ((10.6, 11.4), (9.5, 10.1));
            let steps = 400;
            let mut sum = 0.0;
            for i in 0..steps {
                for j in 0..steps {
                    let c = child.0 + (child.1 - child.0) * (f64::from(i) + 0.5) / f64::from(steps);
                    let p =
                        parent.0 + (parent.1 - parent.0) * (f64::from(j) + 0.5) / f64::from(steps);
                    sum += model.density(c - p);
                }
            }
            let numeric = sum / f64::from(steps * steps);
            let closed = model.pair_density(child, parent);
            assert!(
                numeric > 0.1 && (closed - numeric).abs() < 1e-4 * numeric.max(1.0),
                "{model:?}: {closed} against {numeric}"
            );
        }
    }

    #[test]
    fn hidden_and_seen_turns_are_weighed_alike() {
        let m = DelayModel {
            lo: 0.7,
            hi: 1.3,
            blur: 0.08,
        };
        // Numerical double average over a grid.
        let numeric = |(c0, c1): (f64, f64), (p0, p1): (f64, f64)| {
            let k = 400;
            let mut sum = 0.0;
            for i in 0..k {
                for j in 0..k {
                    let t = c0 + (c1 - c0) * (i as f64 + 0.5) / k as f64;
                    let s = p0 + (p1 - p0) * (j as f64 + 0.5) / k as f64;
                    sum += m.density(t - s);
                }
            }
            sum / (k * k) as f64
        };
        for (c, p) in [
            ((10.0, 11.2), (8.6, 9.8)),
            ((10.0, 10.5), (9.0, 10.4)),
            ((10.0, 12.0), (6.0, 7.0)),
        ] {
            let exact = m.pair_density(c, p);
            assert!(
                (exact - numeric(c, p)).abs() < 1e-3,
                "{c:?} {p:?}: {exact} vs {}",
                numeric(c, p)
            );
        }
        // Shrinking an interval to a point gives the seen-turn value.
        let seen = m.pair_density((10.0, 10.0), (9.0, 9.0));
        assert!((m.pair_density((10.0, 10.0 + 1e-4), (9.0, 9.0 + 1e-4)) - seen).abs() < 1e-3);
        assert!((seen - 1.0 / 0.6).abs() < 0.01);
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
        let mut all: Vec<&str> = followers.iter().map(String::as_str).collect();
        all.push("h");
        let g = infer(&episodes, &all);
        assert!((g.delay.mean_s - 1.0).abs() < 0.15, "delay {:?}", g.delay);
        assert!(
            g.delay.min_s > 0.5 && g.delay.max_s < 1.5,
            "delay {:?}",
            g.delay
        );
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
        let g = infer(&episodes, &["a", "b", "c", "d"]);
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
        let g = infer(&episodes, &["a", "b", "c", "d"]);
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

    #[test]
    fn a_cousin_that_turns_at_about_the_right_time_is_not_a_parent() {
        // r → a → x and r → b: x's lag from b wanders with two delays' jitter, from a with one.
        let mut episodes = Vec::new();
        for e in 0..25 {
            let t0 = 30.0 * e as f64;
            let j = |k: usize| (((e * 7 + k * 13) % 11) as f64 / 10.0 - 0.5) * 0.6;
            let ta = t0 + 1.0 + j(1);
            let tb = t0 + 1.0 + j(2);
            let tx = ta + 1.0 + j(3);
            let mut turns = vec![turn("r", t0), turn("a", ta), turn("b", tb), turn("x", tx)];
            turns.sort_by(|a, b| a.t.total_cmp(&b.t));
            episodes.push(Episode { turns });
        }
        let g = infer(&episodes, &["r", "a", "b", "x"]);
        assert_eq!(
            undirected(&g),
            [
                ("a".into(), "r".into()),
                ("a".into(), "x".into()),
                ("b".into(), "r".into())
            ],
            "{:?}",
            g.edges
        );
    }

    /// A star whose hub turned out of sight in every other manoeuvre, its turn known only to
    /// within ±0.8 s (more than a hop): `(episodes, the hub's true turn times)`.
    fn star_with_a_hidden_hub() -> (Vec<Episode>, Vec<f64>) {
        let leaves = ["a", "b", "c", "d", "e", "f"];
        let mut episodes = Vec::new();
        let mut truth = Vec::new();
        for m in 0..16 {
            let t0 = 20.0 * f64::from(m);
            let mut turns: Vec<TurnEvent> = leaves
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    // Delays spread over [0.7, 1.3] s, differently in each manoeuvre.
                    let u = ((m * 7 + i as u32 * 3) % 11) as f64 / 10.0;
                    turn(l, t0 + 0.7 + 0.6 * u)
                })
                .collect();
            let mut hub = turn("h", t0);
            if m % 2 == 1 {
                hub.hidden_between = Some([t0 - 0.8, t0 + 0.8]);
            }
            turns.push(hub);
            turns.sort_by(|x, y| x.t.total_cmp(&y.t));
            episodes.push(Episode { turns });
            truth.push(t0);
        }
        (episodes, truth)
    }

    #[test]
    fn a_hidden_turn_takes_the_time_its_followers_agree_on() {
        let (episodes, truth) = star_with_a_hidden_hub();
        let all = ["h", "a", "b", "c", "d", "e", "f"];
        let first = infer(&episodes, &all);
        let narrowed = narrowed_hidden(&episodes, &first).expect("the hidden turns narrow");
        for (ep, t0) in narrowed.iter().zip(&truth) {
            let hub = ep
                .turns
                .iter()
                .find(|t| t.drone == "h")
                .expect("the hub turned");
            let Some([lo, hi]) = hub.hidden_between else {
                assert_eq!(hub.t, *t0, "a seen turn keeps its time");
                continue;
            };
            // Its six followers, 0.7–1.3 s after it, put it within a few tenths of a second.
            assert!(
                hi - lo <= 0.6,
                "[{lo}, {hi}] is hardly narrower than ±0.8 s"
            );
            assert!(
                lo - 0.1 <= *t0 && *t0 <= hi + 0.1,
                "[{lo}, {hi}] misses {t0}"
            );
            assert!((hub.t - 0.5 * (lo + hi)).abs() < 1e-12);
            assert!(
                ep.turns.windows(2).all(|w| w[0].t <= w[1].t),
                "turns stay in time order"
            );
        }
        // With the hub's time settled, every follower hears from it and from nobody else.
        let g = infer(&narrowed, &all);
        let star: Vec<(String, String)> = all[1..]
            .iter()
            .map(|l| (l.to_string(), "h".to_string()))
            .collect();
        assert_eq!(undirected(&g), star, "{:?}", g.edges);
        // Nothing hidden, nothing to narrow.
        let seen: Vec<Episode> = episodes
            .iter()
            .map(|e| Episode {
                turns: e
                    .turns
                    .iter()
                    .filter(|t| t.hidden_between.is_none())
                    .cloned()
                    .collect(),
            })
            .collect();
        assert!(narrowed_hidden(&seen, &infer(&seen, &all)).is_none());
    }
}
