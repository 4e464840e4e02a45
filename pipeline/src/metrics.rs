//! Graph metrics: degrees, density, clustering, betweenness, and the drones whose loss cuts
//! the graph. All on the undirected graph.

use std::collections::{BTreeMap, VecDeque};

use serde::Serialize;

use crate::topology::cmp_labels;

/// Metrics of one communication graph.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraphMetrics {
    /// Edge density ρ = 2|E| / (|V|(|V|−1)).
    pub density: f64,
    /// Average local clustering coefficient (0 for nodes of degree below 2).
    pub clustering: f64,
    /// Degree of every drone.
    pub degree: BTreeMap<String, usize>,
    /// Betweenness centrality of every drone, normalised to [0, 1].
    pub betweenness: BTreeMap<String, f64>,
    /// Articulation points: drones whose loss disconnects the graph, in label order.
    pub critical: Vec<String>,
    /// The drone whose loss cuts off the most others, and how many it cuts off (from the largest
    /// remaining part); `None` when no loss cuts anything.
    pub most_critical: Option<(String, usize)>,
}

/// An undirected graph over drone names (in label order) with its adjacency lists.
pub(crate) struct Undirected {
    names: Vec<String>,
    adj: Vec<Vec<usize>>,
}

impl Undirected {
    /// The graph over `nodes` and the drones `edges` name, each link once.
    pub(crate) fn new(nodes: &[String], edges: &[(String, String)]) -> Self {
        let mut names = nodes.to_vec();
        for (a, b) in edges {
            for x in [a, b] {
                if !names.contains(x) {
                    names.push(x.clone());
                }
            }
        }
        names.sort_by(|a, b| cmp_labels(a, b));
        let idx = |s: &str| names.iter().position(|n| n == s).unwrap_or(0);
        let mut adj = vec![Vec::new(); names.len()];
        for (a, b) in edges {
            let (i, j) = (idx(a), idx(b));
            if i != j && !adj[i].contains(&j) {
                adj[i].push(j);
                adj[j].push(i);
            }
        }
        Undirected { names, adj }
    }

    /// The index of a drone.
    pub(crate) fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Hops from `start` to every drone along the links, `None` for one it cannot reach.
    pub(crate) fn hops_from(&self, start: usize) -> Vec<Option<usize>> {
        let mut hops = vec![None; self.adj.len()];
        hops[start] = Some(0);
        let mut queue = VecDeque::from([start]);
        while let Some(u) = queue.pop_front() {
            let next = hops[u].map(|h| h + 1);
            for &v in &self.adj[u] {
                if hops[v].is_none() {
                    hops[v] = next;
                    queue.push_back(v);
                }
            }
        }
        hops
    }

    /// Size of the largest connected part when `removed` is taken out.
    fn largest_without(&self, removed: usize) -> usize {
        let n = self.adj.len();
        let mut seen = vec![false; n];
        let mut best = 0;
        for s in 0..n {
            if s == removed || seen[s] {
                continue;
            }
            seen[s] = true;
            let mut stack = vec![s];
            let mut size = 0;
            while let Some(u) = stack.pop() {
                size += 1;
                for &v in &self.adj[u] {
                    if v != removed && !seen[v] {
                        seen[v] = true;
                        stack.push(v);
                    }
                }
            }
            best = best.max(size);
        }
        best
    }
}

/// Computes the metrics of the graph over `nodes` with undirected `edges`.
pub fn metrics_from_graph(nodes: &[String], edges: &[(String, String)]) -> GraphMetrics {
    let g = Undirected::new(nodes, edges);
    let n = g.adj.len();
    let m: usize = g.adj.iter().map(Vec::len).sum::<usize>() / 2;
    let density = if n > 1 {
        2.0 * m as f64 / (n * (n - 1)) as f64
    } else {
        0.0
    };
    let clustering = if n == 0 {
        0.0
    } else {
        (0..n)
            .map(|v| {
                let nb = &g.adj[v];
                let k = nb.len();
                if k < 2 {
                    return 0.0;
                }
                let mut links = 0;
                for (x, &a) in nb.iter().enumerate() {
                    for &b in &nb[x + 1..] {
                        if g.adj[a].contains(&b) {
                            links += 1;
                        }
                    }
                }
                2.0 * links as f64 / (k * (k - 1)) as f64
            })
            .sum::<f64>()
            / n as f64
    };
    let degree = g
        .names
        .iter()
        .cloned()
        .zip(g.adj.iter().map(Vec::len))
        .collect();
    let betweenness = g.names.iter().cloned().zip(brandes(&g.adj)).collect();
    let whole = g.largest_without(usize::MAX);
    let mut critical = Vec::new();
    let mut most: Option<(String, usize)> = None;
    for v in 0..n {
        let cut = (whole - 1).saturating_sub(g.largest_without(v));
        if cut > 0 {
            critical.push(g.names[v].clone());
            if most.as_ref().is_none_or(|(_, c)| cut > *c) {
                most = Some((g.names[v].clone(), cut));
            }
        }
    }
    GraphMetrics {
        density,
        clustering,
        degree,
        betweenness,
        critical,
        most_critical: most,
    }
}

/// Brandes' betweenness for an unweighted undirected graph, normalised by (n−1)(n−2)/2.
fn brandes(adj: &[Vec<usize>]) -> Vec<f64> {
    let n = adj.len();
    let mut cb = vec![0.0; n];
    for s in 0..n {
        let mut stack = Vec::new();
        let mut preds: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut sigma = vec![0.0; n];
        let mut dist = vec![-1i64; n];
        sigma[s] = 1.0;
        dist[s] = 0;
        let mut q = VecDeque::from([s]);
        while let Some(v) = q.pop_front() {
            stack.push(v);
            for &w in &adj[v] {
                if dist[w] < 0 {
                    dist[w] = dist[v] + 1;
                    q.push_back(w);
                }
                if dist[w] == dist[v] + 1 {
                    sigma[w] += sigma[v];
                    preds[w].push(v);
                }
            }
        }
        let mut delta = vec![0.0; n];
        while let Some(w) = stack.pop() {
            for &v in &preds[w] {
                delta[v] += sigma[v] / sigma[w] * (1.0 + delta[w]);
            }
            if w != s {
                cb[w] += delta[w];
            }
        }
    }
    let norm = if n > 2 {
        ((n - 1) * (n - 2)) as f64
    } else {
        1.0
    };
    cb.into_iter().map(|c| c / norm).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (1..=n).map(|i| i.to_string()).collect()
    }

    fn e(pairs: &[(u32, u32)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect()
    }

    #[test]
    fn a_star() {
        let m = metrics_from_graph(&names(5), &e(&[(1, 2), (1, 3), (1, 4), (1, 5)]));
        assert!((m.density - 0.4).abs() < 1e-12);
        assert_eq!(m.clustering, 0.0);
        assert_eq!(m.degree["1"], 4);
        assert!((m.betweenness["1"] - 1.0).abs() < 1e-12);
        assert_eq!(m.betweenness["2"], 0.0);
        assert_eq!(m.critical, ["1"]);
        assert_eq!(m.most_critical, Some(("1".into(), 3)));
    }

    #[test]
    fn a_triangle_with_a_tail() {
        let m = metrics_from_graph(&names(4), &e(&[(1, 2), (2, 3), (3, 1), (3, 4)]));
        // Local clustering: 1 → 1, 2 → 1, 3 → 1/3, 4 → 0.
        assert!((m.clustering - (1.0 + 1.0 + 1.0 / 3.0) / 4.0).abs() < 1e-12);
        assert_eq!(m.critical, ["3"]);
        assert_eq!(m.most_critical, Some(("3".into(), 1)));
    }

    #[test]
    fn a_ring_has_no_critical_drone() {
        let m = metrics_from_graph(&names(5), &e(&[(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)]));
        assert!(m.critical.is_empty());
        assert_eq!(m.most_critical, None);
        assert!((m.density - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_line_has_its_middle_most_critical() {
        let m = metrics_from_graph(&names(5), &e(&[(1, 2), (2, 3), (3, 4), (4, 5)]));
        assert_eq!(m.critical, ["2", "3", "4"]);
        assert_eq!(m.most_critical, Some(("3".into(), 2)));
    }
}
