//! How far a link's existence follows distance, learned from the links the timing decides.
//!
//! Some links never carry a first arrival: with one leader, a ring's closing link and a mesh's
//! links between drones the leader reaches at the same hop. Their messages always arrive after
//! both drones turned, so the turn times say nothing of them, for or against. What can decide
//! them is where the drones fly, when the swarm's links follow distance (radios have a range; a
//! formation puts neighbours side by side), and only then.
//!
//! Whether they do is learned from the pairs the timing does decide: a link that carried
//! manoeuvres, and a pair whose link would have delivered before one of them turned (survival
//! evidence), are labelled by the turns, whatever their distance. Over those pairs, a logistic
//! regression of "linked" on the logarithm of the pair's distance (its mean over the
//! manoeuvres) says how much nearer linked pairs are: its slope has a Gaussian prior around
//! zero ([`SLOPE_PRIOR_SD`]), and the prediction is the posterior's (the Laplace approximation,
//! averaged with MacKay's probit rule), so that few or mixed labels give a flat answer.
//!
//! The result is a likelihood ratio, `logit P(link | d) − logit(share of links among the
//! labelled pairs)`: the share itself is not the swarm's, since links are labelled more often
//! than pairs without one (a link that carries is always seen; a missing link only when it
//! would have been first). Links that do not follow distance give a slope near zero and change
//! nothing.
//!
//! It weighs the closing link of a chain ([`crate::cascade::ring_closure`]), which the chain's
//! shape names; the second parents the attribution proposes, whose timing can be a few nats
//! either way (the link search's prior, `analysis::weigh_links`); and, once the timing has
//! called the graph a mesh led always from one drone, that mesh's pairs at the same hop from
//! the leader (`analysis::add_silent_mesh_links`). Weighing every pair the timing leaves open
//! by it before the verdict was measured and refused: in rings and trees laid out by
//! formation, the open pairs that fly near each other (two drones a hop from the leader, two
//! siblings) are mostly not linked, and the verdicts of fixed-leader rings and trees fell by
//! 8–33 points for 17 gained on fixed-leader meshes. Distance alone cannot tell a mesh's
//! silent links from a tree's near siblings; the mesh's second parents, which the timing does
//! show, can, and distance then tells a near second parent from an uncle on another branch.
//!
//! Labelling a pair weighs its timing over every manoeuvre. Every link is labelled, and up to
//! [`MAX_UNLINKED_WEIGHED`] of the other pairs, an even share of them beyond: dropping a fixed
//! share of the unlinked pairs moves the fitted log-odds and the labelled share alike, so the
//! ratio stays.

use crate::cascade::{Cascades, adjacency, sigmoid};
use crate::episodes::Episode;
use crate::graph::{Positions, dist};
use crate::par;

/// Prior standard deviation of the slope of the link log-odds per standard deviation of the
/// pairs' log-distance: a one-sd nearer pair is a priori anything from a third to three times
/// as likely to be linked, at one prior sd.
pub const SLOPE_PRIOR_SD: f64 = 1.0;
/// Prior standard deviation of the intercept: weak.
const INTERCEPT_PRIOR_SD: f64 = 5.0;
/// Fewest labelled pairs of each kind before distance is weighed at all.
pub const MIN_LABELLED: usize = 3;

/// Least timing evidence, in nats either way, that labels a pair: a link that would cost at
/// least this to remove (it carried manoeuvres), or a pair whose link would cost at least this
/// to add (its messages would have arrived before its drones turned).
pub const TIMING_EVIDENCE: f64 = 1.0;

/// Most pairs without a link whose timing is weighed for a label: plenty for two parameters,
/// and every pair of a swarm of up to 64 drones; beyond, an even share of them (a 200-drone
/// swarm has 19 900 pairs, each weighed over every manoeuvre).
pub const MAX_UNLINKED_WEIGHED: usize = 2048;

/// The distance prior learned from the pairs the timing labels under the graph `links`;
/// `None` when the labels are too few to learn from.
pub(crate) fn distance_prior(
    cascades: &Cascades,
    links: &[(usize, usize)],
    distances: &[Vec<Option<f64>>],
) -> Option<DistancePrior> {
    let n = distances.len();
    let adj = adjacency(n, links);
    // The pairs that turned together at least once, links first.
    let mut pairs: Vec<(usize, usize, f64, bool)> = Vec::new();
    for (a, row) in distances.iter().enumerate() {
        for (b, d) in row.iter().enumerate().skip(a + 1) {
            if let Some(d) = *d
                && cascades.lead(a, b).together > 0
            {
                pairs.push((a, b, d, adj[a].contains(&b)));
            }
        }
    }
    let unlinked = pairs.iter().filter(|p| !p.3).count();
    // Every link, and an even share of the other pairs (see the module doc).
    let stride = unlinked.div_ceil(MAX_UNLINKED_WEIGHED).max(1);
    let mut seen = 0usize;
    pairs.retain(|p| {
        seen += usize::from(!p.3);
        p.3 || (seen - 1).is_multiple_of(stride)
    });
    let work = pairs.len() * cascades.len();
    let labelled: Vec<(f64, bool)> =
        par::map_on(par::cores_for(work), &pairs, |&(a, b, d, linked)| {
            // Toggling a link loses what it gained: the evidence for one is `−gain`.
            let gain = cascades.toggle_gain(&adj, a, b);
            let evidence = if linked { -gain } else { gain };
            (evidence.abs() >= TIMING_EVIDENCE && linked == (evidence > 0.0)).then_some((d, linked))
        })
        .into_iter()
        .flatten()
        .collect();
    DistancePrior::fit(&labelled)
}

/// The mean distance between every two drones over the manoeuvres (at each one's first turn),
/// `None` where they were never seen at the same time.
pub fn pair_distances(
    episodes: &[Episode],
    nodes: &[String],
    positions: &Positions<'_>,
) -> Vec<Vec<Option<f64>>> {
    let n = nodes.len();
    let mut sum = vec![vec![0.0; n]; n];
    let mut count = vec![vec![0usize; n]; n];
    for ep in episodes.iter().filter(|e| e.is_cascade()) {
        let Some(t) = ep.turns.first().map(|t| t.t) else {
            continue;
        };
        let at: Vec<Option<[f64; 3]>> = nodes.iter().map(|d| positions.at(d, t)).collect();
        for a in 0..n {
            for b in a + 1..n {
                if let (Some(p), Some(q)) = (at[a], at[b]) {
                    sum[a][b] += dist(p, q);
                    count[a][b] += 1;
                }
            }
        }
    }
    let mut out = vec![vec![None; n]; n];
    for a in 0..n {
        for b in a + 1..n {
            if count[a][b] > 0 {
                let d = sum[a][b] / count[a][b] as f64;
                out[a][b] = Some(d);
                out[b][a] = Some(d);
            }
        }
    }
    out
}

/// The fitted dependence of links on distance.
#[derive(Debug, Clone, PartialEq)]
pub struct DistancePrior {
    /// Mean and standard deviation of the labelled pairs' log-distance.
    centre: f64,
    scale: f64,
    /// Posterior mean of (intercept, slope) and its covariance.
    mean: [f64; 2],
    cov: [[f64; 2]; 2],
    /// Log-odds of the share of links among the labelled pairs.
    base: f64,
}

impl DistancePrior {
    /// Fits the regression on `(distance, linked)` pairs. `None` with fewer than
    /// [`MIN_LABELLED`] of either kind, or distances that do not vary.
    pub fn fit(labelled: &[(f64, bool)]) -> Option<DistancePrior> {
        let xs: Vec<(f64, bool)> = labelled
            .iter()
            .filter(|(d, _)| d.is_finite() && *d > 0.0)
            .map(|&(d, y)| (d.ln(), y))
            .collect();
        let pos = xs.iter().filter(|x| x.1).count();
        let neg = xs.len() - pos;
        if pos < MIN_LABELLED || neg < MIN_LABELLED {
            return None;
        }
        let m = xs.len() as f64;
        let centre = xs.iter().map(|x| x.0).sum::<f64>() / m;
        let var = xs.iter().map(|x| (x.0 - centre).powi(2)).sum::<f64>() / m;
        if var.is_nan() || var <= 1e-12 {
            return None;
        }
        let scale = var.sqrt();
        let z: Vec<(f64, f64)> = xs
            .iter()
            .map(|&(x, y)| ((x - centre) / scale, if y { 1.0 } else { 0.0 }))
            .collect();
        // Newton's method on the penalised log-likelihood (concave: it converges).
        let prior = [
            1.0 / INTERCEPT_PRIOR_SD.powi(2),
            1.0 / SLOPE_PRIOR_SD.powi(2),
        ];
        let mut w = [0.0f64; 2];
        let mut h = [[0.0f64; 2]; 2];
        for _ in 0..50 {
            let mut g = [-prior[0] * w[0], -prior[1] * w[1]];
            h = [[prior[0], 0.0], [0.0, prior[1]]];
            for &(x, y) in &z {
                let p = sigmoid(w[0] + w[1] * x);
                g[0] += y - p;
                g[1] += (y - p) * x;
                let s = p * (1.0 - p);
                h[0][0] += s;
                h[0][1] += s * x;
                h[1][1] += s * x * x;
            }
            h[1][0] = h[0][1];
            let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
            if det.is_nan() || det <= 0.0 {
                return None;
            }
            let step = [
                (h[1][1] * g[0] - h[0][1] * g[1]) / det,
                (h[0][0] * g[1] - h[1][0] * g[0]) / det,
            ];
            w[0] += step[0];
            w[1] += step[1];
            if step[0].abs() + step[1].abs() < 1e-10 {
                break;
            }
        }
        let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
        let cov = [
            [h[1][1] / det, -h[0][1] / det],
            [-h[1][0] / det, h[0][0] / det],
        ];
        let share = pos as f64 / m;
        Some(DistancePrior {
            centre,
            scale,
            mean: w,
            cov,
            base: (share / (1.0 - share)).ln(),
        })
    }

    /// The slope's posterior mean: negative when linked pairs are nearer.
    pub fn slope(&self) -> f64 {
        self.mean[1]
    }

    /// The log likelihood ratio of a link between two drones `d` metres apart, against the
    /// labelled pairs' share.
    pub fn log_ratio(&self, d: f64) -> f64 {
        if !(d.is_finite() && d > 0.0) {
            return 0.0;
        }
        let x = (d.ln() - self.centre) / self.scale;
        let mu = self.mean[0] + self.mean[1] * x;
        let var = self.cov[0][0] + 2.0 * self.cov[0][1] * x + self.cov[1][1] * x * x;
        let logit = mu / (1.0 + std::f64::consts::PI * var.max(0.0) / 8.0).sqrt();
        logit - self.base
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn links_that_follow_distance_favour_near_pairs() {
        // Linked pairs 1–1.5 m apart, unlinked ones 2.5–4 m.
        let mut pairs: Vec<(f64, bool)> = (0..8).map(|i| (1.0 + 0.07 * i as f64, true)).collect();
        pairs.extend((0..12).map(|i| (2.5 + 0.12 * i as f64, false)));
        let prior = DistancePrior::fit(&pairs).unwrap();
        assert!(prior.slope() < -1.0, "{prior:?}");
        assert!(prior.log_ratio(1.2) > 1.0, "{}", prior.log_ratio(1.2));
        assert!(prior.log_ratio(3.5) < -1.0, "{}", prior.log_ratio(3.5));
    }

    #[test]
    fn links_that_do_not_follow_distance_change_little() {
        // Linked and unlinked pairs spread alike over 1–4 m.
        let pairs: Vec<(f64, bool)> = (0..24)
            .map(|i| (1.0 + 3.0 * ((i * 7) % 24) as f64 / 24.0, i % 3 == 0))
            .collect();
        let prior = DistancePrior::fit(&pairs).unwrap();
        for d in [1.0, 2.0, 4.0] {
            assert!(
                prior.log_ratio(d).abs() < 0.6,
                "{d}: {}",
                prior.log_ratio(d)
            );
        }
    }

    #[test]
    fn too_few_labels_of_a_kind_weigh_nothing() {
        let pairs = [
            (1.0, true),
            (1.1, true),
            (1.2, true),
            (3.0, false),
            (3.1, false),
        ];
        assert_eq!(DistancePrior::fit(&pairs), None);
        assert_eq!(DistancePrior::fit(&[]), None);
    }
}
