//! Classification: which template the inferred graph is closest to, with a confidence each.
//!
//! Each template is a structural class: a line is a chain, a star a tree with
//! one hub (hub-and-spoke, or a hub with arms), a tree a hierarchy with more than one branching
//! relay, a ring one cycle through every drone, a mesh a connected graph with redundant paths.
//! The score of a template is `exp(−cost)`, where the cost is an estimate of the edits that
//! turn the inferred graph into a member of the class, each edit weighed by the evidence it
//! overrides: removing a link costs its weight (a weak, doubtful link is cheap to drop), adding
//! or re-attaching one costs [`ADD_COST`]. So one missing or one extra weak link lowers the
//! confidence a little instead of flipping the verdict. The line, the star and the tree are
//! costed from a maximum spanning tree of the links, and from every tree one exchange away (a
//! link it left out put in, a link of the cycle that closes taken out; the
//! `MAX_EXCHANGES` strongest left-out links are tried), each template taking its cheapest:
//! which link of a cycle of equal weights a spanning tree leaves out is arbitrary, and a star
//! with one extra link between two of its arms is a star whichever way. A mesh needs at least
//! [`MESH_REDUNDANCY`] links' worth of weight beyond a spanning tree (the caller may expect less,
//! [`classify_expecting`], where some of a mesh's links cannot be seen). The scores are scaled by
//! the amount of evidence (`1 − exp(−episodes / 3)`): one manoeuvre is not enough to be sure of
//! anything. The best template wins when its score reaches τ; otherwise the verdict is
//! `unknown`.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::topology::Topology;

/// Cost of a link that the evidence does not show (adding one, or re-attaching a branch).
pub const ADD_COST: f64 = 0.6;
/// Weight beyond a spanning tree that makes a mesh.
pub const MESH_REDUNDANCY: f64 = 2.0;

/// The verdict and the score of every template.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// The best template, or `unknown` below τ.
    pub topology: Topology,
    /// The best template's score.
    pub confidence: f64,
    /// Every template's score, in [0, 1].
    pub scores: BTreeMap<Topology, f64>,
}

/// How much a link of usage `w` counts, as evidence for redundancy or as the cost of dropping
/// it: nothing at 0.15, rising linearly to full at 0.6. A link used in a fifth of its chances
/// (the weakest kept) is where wrong attributions end up; a true link of a mesh, used in half
/// of them or more, counts nearly in full.
fn evidence_of(w: f64) -> f64 {
    ((w - 0.15) / 0.45).clamp(0.03, 1.0)
}

/// A weighted undirected link between two node indices.
#[derive(Debug, Clone, Copy)]
struct Link {
    a: usize,
    b: usize,
    w: f64,
}

struct UnionFind(Vec<usize>);

impl UnionFind {
    fn find(&mut self, x: usize) -> usize {
        let mut r = x;
        while self.0[r] != r {
            r = self.0[r];
        }
        let mut y = x;
        while self.0[y] != r {
            let next = self.0[y];
            self.0[y] = r;
            y = next;
        }
        r
    }
    fn union(&mut self, a: usize, b: usize) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        self.0[ra] = rb;
        true
    }
}

/// Classifies the graph over `n` nodes with weighted links `(a, b, weight in (0, 1])`, from
/// `episodes` manoeuvres of evidence, with threshold `tau`.
pub fn classify(n: usize, links: &[(usize, usize, f64)], episodes: usize, tau: f64) -> Verdict {
    classify_expecting(n, links, episodes, tau, MESH_REDUNDANCY)
}

/// [`classify`] with a mesh expected to show `mesh_redundancy` links' worth of weight beyond a
/// spanning tree (where some of a mesh's links cannot be seen, less of it shows).
pub fn classify_expecting(
    n: usize,
    links: &[(usize, usize, f64)],
    episodes: usize,
    tau: f64,
    mesh_redundancy: f64,
) -> Verdict {
    let links: Vec<Link> = links
        .iter()
        .filter(|l| l.0 != l.1 && l.0 < n && l.1 < n)
        .map(|&(a, b, w)| Link {
            a,
            b,
            w: evidence_of(w),
        })
        .collect();
    let mut scores: BTreeMap<Topology, f64> =
        Topology::TEMPLATES.into_iter().map(|t| (t, 0.0)).collect();
    let evidence = 1.0 - (-(episodes as f64) / 3.0).exp();
    if n == 2 && !links.is_empty() {
        // Two drones and their link: a chain of two, whatever else it might grow into.
        let conf = evidence * links.iter().map(|l| l.w).fold(0.0, f64::max);
        scores.insert(Topology::Line, conf);
        return Verdict {
            topology: if conf >= tau {
                Topology::Line
            } else {
                Topology::Unknown
            },
            confidence: conf,
            scores,
        };
    }
    if n < 3 || links.is_empty() {
        return Verdict {
            topology: Topology::Unknown,
            confidence: 0.0,
            scores,
        };
    }

    // Maximum spanning forest; links left out are the redundancy.
    let mut sorted = links.clone();
    sorted.sort_by(|x, y| y.w.total_cmp(&x.w));
    let mut uf = UnionFind((0..n).collect());
    let mut tree: Vec<Link> = Vec::new();
    let mut redundancy = 0.0;
    let mut left_out: Vec<Link> = Vec::new();
    for l in &sorted {
        if uf.union(l.a, l.b) {
            tree.push(*l);
        } else {
            redundancy += l.w;
            left_out.push(*l);
        }
    }
    let components = n - tree.len();
    let joins = (components - 1) as f64 * ADD_COST;
    // The tree-like templates from the spanning tree kept, and from every tree one exchange
    // away (a left-out link in, a link of the cycle it closes out): with links of equal
    // weight, which link of a cycle the spanning tree leaves out is arbitrary, and a star with
    // one extra link between two arms is a star whichever way.
    let mut best = tree_like(n, &tree, redundancy + joins);
    let mut tree_adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for (i, l) in tree.iter().enumerate() {
        tree_adj[l.a].push((l.b, i));
        tree_adj[l.b].push((l.a, i));
    }
    for e in left_out.iter().take(MAX_EXCHANGES) {
        for (i, f) in cycle_of(&tree_adj, &tree, e) {
            let mut other = tree.clone();
            other[i] = *e;
            let costs = tree_like(n, &other, redundancy - e.w + f.w + joins);
            for (b, c) in best.iter_mut().zip(costs) {
                *b = b.min(c);
            }
        }
    }
    let [line, star, tree_cost] = best;
    let mesh = joins + (mesh_redundancy - redundancy).max(0.0) * ADD_COST;
    let ring = ring_cost(n, &links);

    for (t, cost) in [
        (Topology::Line, line),
        (Topology::Star, star),
        (Topology::Tree, tree_cost),
        (Topology::Mesh, mesh),
        (Topology::Ring, ring),
    ] {
        scores.insert(t, evidence * (-cost).exp());
    }
    let mut verdict = Verdict {
        topology: Topology::Unknown,
        confidence: 0.0,
        scores,
    };
    verdict.discount(&[], 1.0, tau);
    verdict
}

/// Left-out links tried in exchanges with the spanning tree, strongest first.
const MAX_EXCHANGES: usize = 16;

/// The links of `tree` (with their indices) on the path between the ends of `e`: the cycle `e`
/// closes. `adj` holds each node's (neighbour, link index) in `tree`. Empty where its ends are
/// not connected by the tree.
fn cycle_of(adj: &[Vec<(usize, usize)>], tree: &[Link], e: &Link) -> Vec<(usize, Link)> {
    let n = adj.len();
    // Breadth first from one end, remembering the link each node was reached by.
    let mut via: Vec<Option<usize>> = vec![None; n];
    let mut seen = vec![false; n];
    let mut queue = std::collections::VecDeque::from([e.a]);
    seen[e.a] = true;
    while let Some(v) = queue.pop_front() {
        for &(u, i) in &adj[v] {
            if !seen[u] {
                seen[u] = true;
                via[u] = Some(i);
                queue.push_back(u);
            }
        }
    }
    let mut out = Vec::new();
    let mut v = e.b;
    while let Some(i) = via[v] {
        out.push((i, tree[i]));
        v = if tree[i].a == v { tree[i].b } else { tree[i].a };
    }
    out
}

/// The costs of the line, the star and the tree from the spanning tree `tree`, `base` being
/// the cost of what lies outside it (links left out, components joined).
fn tree_like(n: usize, tree: &[Link], base: f64) -> [f64; 3] {
    let mut at: Vec<Vec<f64>> = vec![Vec::new(); n];
    for l in tree {
        at[l.a].push(l.w);
        at[l.b].push(l.w);
    }
    // Cost of bringing a node down to degree 2: drop its weakest extra links and re-attach them.
    let fix: Vec<f64> = at
        .iter_mut()
        .map(|ws| {
            ws.sort_by(f64::total_cmp);
            let extra = ws.len().saturating_sub(2);
            ws[..extra].iter().map(|w| w + ADD_COST).sum()
        })
        .collect();
    let branching = at.iter().filter(|ws| ws.len() >= 3).count();
    let weakest = tree.iter().map(|l| l.w).fold(1.0, f64::min);
    let rewire = ADD_COST + weakest;
    let fix_total: f64 = fix.iter().sum();
    let hub_fix = fix.iter().copied().fold(0.0, f64::max);
    let line = base + fix_total;
    let star = if branching >= 1 {
        base + fix_total - hub_fix
    } else {
        base + rewire
    };
    let tree_cost = match branching {
        0 => base + 2.0 * rewire,
        1 => base + rewire,
        _ => base,
    };
    [line, star, tree_cost]
}

impl Verdict {
    /// Scales the scores of `templates` by `factor` and picks the verdict again against `tau`.
    pub fn discount(&mut self, templates: &[Topology], factor: f64, tau: f64) {
        for t in templates {
            if let Some(s) = self.scores.get_mut(t) {
                *s *= factor;
            }
        }
        let (best, conf) = self.likeliest();
        self.topology = if conf >= tau { best } else { Topology::Unknown };
        self.confidence = conf;
    }

    /// The template with the highest score, and the score (`unknown`, 0 without scores): the
    /// verdict before τ is applied.
    pub fn likeliest(&self) -> (Topology, f64) {
        self.scores
            .iter()
            .map(|(t, s)| (*t, *s))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((Topology::Unknown, 0.0))
    }
}

/// Edits to one Hamiltonian cycle: drop the weakest links at nodes of degree above 2, then join
/// what is left (paths, cycles) into one cycle.
fn ring_cost(n: usize, links: &[Link]) -> f64 {
    let mut keep: Vec<Link> = links.to_vec();
    keep.sort_by(|x, y| x.w.total_cmp(&y.w));
    let mut cost = 0.0;
    loop {
        let mut deg = vec![0usize; n];
        for l in &keep {
            deg[l.a] += 1;
            deg[l.b] += 1;
        }
        // The weakest link touching an over-full node, preferring links whose both ends are over.
        let pick = keep
            .iter()
            .position(|l| deg[l.a] > 2 && deg[l.b] > 2)
            .or_else(|| keep.iter().position(|l| deg[l.a] > 2 || deg[l.b] > 2));
        match pick {
            Some(i) => cost += keep.remove(i).w,
            None => break,
        }
    }
    let mut uf = UnionFind((0..n).collect());
    let mut cycles: Vec<usize> = Vec::new();
    for l in &keep {
        if !uf.union(l.a, l.b) {
            cycles.push(uf.find(l.a));
        }
    }
    let mut roots: Vec<usize> = (0..n).map(|v| uf.find(v)).collect();
    roots.sort_unstable();
    roots.dedup();
    let parts = roots.len();
    if parts == 1 && cycles.len() == 1 {
        return cost;
    }
    // Break every cycle (at its weakest link, approximated by the weakest kept link) and join the
    // parts end to end, closing the ring.
    let weakest = keep.iter().map(|l| l.w).fold(1.0, f64::min);
    cost + cycles.len() as f64 * weakest + parts as f64 * ADD_COST
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(n: usize, links: &[(usize, usize)], expected: Topology) -> Verdict {
        let l: Vec<(usize, usize, f64)> = links.iter().map(|&(a, b)| (a, b, 0.9)).collect();
        let v = classify(n, &l, 20, 0.5);
        assert_eq!(v.topology, expected, "{links:?}: {:?}", v.scores);
        v
    }

    fn star(n: usize) -> Vec<(usize, usize)> {
        (1..n).map(|i| (0, i)).collect()
    }
    fn ring(n: usize) -> Vec<(usize, usize)> {
        (0..n).map(|i| (i, (i + 1) % n)).collect()
    }
    fn line(n: usize) -> Vec<(usize, usize)> {
        (0..n - 1).map(|i| (i, i + 1)).collect()
    }
    fn tree(n: usize) -> Vec<(usize, usize)> {
        (1..n).map(|i| ((i - 1) / 2, i)).collect()
    }
    fn mesh(n: usize) -> Vec<(usize, usize)> {
        let mut l = ring(n);
        l.extend((0..n).step_by(2).map(|i| (i, (i + n / 2) % n)));
        l
    }

    #[test]
    fn exact_templates_win() {
        for n in [6, 9, 15] {
            check(n, &star(n), Topology::Star);
            check(n, &ring(n), Topology::Ring);
            check(n, &line(n), Topology::Line);
            check(n, &mesh(n), Topology::Mesh);
        }
        check(
            9,
            &[
                (0, 1),
                (0, 2),
                (0, 3),
                (0, 4),
                (1, 5),
                (2, 6),
                (3, 7),
                (4, 8),
            ],
            Topology::Star,
        );
        check(7, &tree(7), Topology::Tree);
        check(15, &tree(15), Topology::Tree);
    }

    #[test]
    fn which_link_of_a_cycle_is_left_out_is_the_templates_choice_not_the_input_order() {
        // A star with four arms and one full-weight link between two arms' first drones: the
        // triangle hub–1–2 has equal weights, so the spanning tree may keep 1–2 and leave out
        // a hub link, which reads as two hubs (a tree). Dropping 1–2 instead gives the star.
        let arms: Vec<(usize, usize)> = (1..=4).flat_map(|a| [(0, a), (a, a + 4)]).collect();
        let scores = |extra_first: bool| {
            let mut l: Vec<(usize, usize, f64)> = arms.iter().map(|&(a, b)| (a, b, 0.9)).collect();
            if extra_first {
                l.insert(0, (1, 2, 0.9));
            } else {
                l.push((1, 2, 0.9));
            }
            classify(9, &l, 20, 0.5).scores
        };
        let (first, last) = (scores(true), scores(false));
        for t in [
            Topology::Star,
            Topology::Tree,
            Topology::Line,
            Topology::Mesh,
        ] {
            assert_eq!(first[&t], last[&t], "{t}: {first:?} {last:?}");
        }
        let evidence = 1.0 - (-20.0f64 / 3.0).exp();
        // One link dropped: the star's cost is that link's weight.
        assert!(
            (first[&Topology::Star] - evidence * (-1.0f64).exp()).abs() < 1e-9,
            "{first:?}"
        );
    }

    #[test]
    fn one_missing_or_one_weak_extra_link_does_not_flip_the_verdict() {
        let with = |base: Vec<(usize, usize)>, extra: Option<(usize, usize)>, drop: usize| {
            let mut l: Vec<(usize, usize, f64)> = base
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != drop)
                .map(|(_, &(a, b))| (a, b, 0.9))
                .collect();
            if let Some((a, b)) = extra {
                l.push((a, b, 0.3));
            }
            l
        };
        for (n, base, t) in [
            (9, star(9), Topology::Star),
            (9, ring(9), Topology::Ring),
            (9, line(9), Topology::Line),
            (15, tree(15), Topology::Tree),
        ] {
            let v = classify(
                n,
                &with(base.clone(), Some((n - 1, n - 3)), usize::MAX),
                20,
                0.5,
            );
            assert_eq!(v.topology, t, "extra link on {t}: {:?}", v.scores);
            // (A ring without one link is exactly a line: that one cannot be told.)
            if t == Topology::Star || t == Topology::Tree {
                let v = classify(n, &with(base, None, 3), 20, 0.5);
                assert_eq!(v.topology, t, "missing link on {t}: {:?}", v.scores);
            }
        }
        let mut m = mesh(12);
        m.remove(12);
        check(12, &m, Topology::Mesh);
    }

    #[test]
    fn no_graph_or_little_evidence_is_unknown() {
        assert_eq!(classify(9, &[], 20, 0.5).topology, Topology::Unknown);
        // Two drones and their link are a chain of two; without the link, nothing.
        assert_eq!(
            classify(2, &[(0, 1, 1.0)], 20, 0.5).topology,
            Topology::Line
        );
        assert_eq!(classify(2, &[], 20, 0.5).topology, Topology::Unknown);
        let l: Vec<(usize, usize, f64)> = star(9).into_iter().map(|(a, b)| (a, b, 1.0)).collect();
        assert_eq!(
            classify(9, &l, 1, 0.5).topology,
            Topology::Unknown,
            "one episode"
        );
        // Three separate pairs: far from every template.
        assert_eq!(
            classify(9, &[(0, 1, 1.0), (2, 3, 1.0), (4, 5, 1.0)], 20, 0.5).topology,
            Topology::Unknown
        );
    }
}
