//! Topology names, drone labels and the exact structural class of a known graph.

use std::cmp::Ordering;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize};

/// The logical communication topologies the analysis distinguishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Topology {
    /// A hub through which all traffic passes: hub-and-spoke, or a hub with arms (the paper's
    /// (1,4,4) formation).
    Star,
    /// One cycle through every drone.
    Ring,
    /// Redundant paths: a connected graph with cycles that is not a single ring.
    Mesh,
    /// A hierarchy with more than one relay that branches.
    Tree,
    /// A chain.
    Line,
    /// No known pattern (the paper's "No known pattern found").
    Unknown,
}

impl Topology {
    /// Every topology, `Unknown` last.
    pub const ALL: [Topology; 6] = [
        Topology::Star,
        Topology::Ring,
        Topology::Mesh,
        Topology::Tree,
        Topology::Line,
        Topology::Unknown,
    ];

    /// The five templates a verdict weighs (every topology but `Unknown`).
    pub const TEMPLATES: [Topology; 5] = [
        Topology::Star,
        Topology::Ring,
        Topology::Mesh,
        Topology::Tree,
        Topology::Line,
    ];

    /// The lowercase name used in files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Topology::Star => "star",
            Topology::Ring => "ring",
            Topology::Mesh => "mesh",
            Topology::Tree => "tree",
            Topology::Line => "line",
            Topology::Unknown => "unknown",
        }
    }
}

impl fmt::Display for Topology {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is not one of the topologies.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown topology {name:?}: expected one of star, ring, mesh, tree, line, unknown")]
pub struct UnknownTopology {
    /// The name that was given.
    pub name: String,
}

impl FromStr for Topology {
    type Err = UnknownTopology;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Topology::ALL
            .into_iter()
            .find(|t| t.as_str() == s)
            .ok_or_else(|| UnknownTopology {
                name: s.to_string(),
            })
    }
}

/// Orders drone labels the way people read them: labels that are both integers compare as
/// numbers ("2" before "10"), anything else as text, integers before text.
pub fn cmp_labels(a: &str, b: &str) -> Ordering {
    match (a.parse::<u64>(), b.parse::<u64>()) {
        (Ok(x), Ok(y)) => x.cmp(&y).then_with(|| a.cmp(b)),
        (Ok(_), Err(_)) => Ordering::Less,
        (Err(_), Ok(_)) => Ordering::Greater,
        (Err(_), Err(_)) => a.cmp(b),
    }
}

/// A communication link between two drones, by label. Where the link has a direction the
/// leader (the drone that passes the message on) comes first. Serialised as `["6", "1"]`;
/// integer labels are accepted on input and become strings.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Edge(
    #[serde(deserialize_with = "label")] pub String,
    #[serde(deserialize_with = "label")] pub String,
);

impl Edge {
    /// A link from `a` to `b`.
    pub fn new(a: impl Into<String>, b: impl Into<String>) -> Self {
        Edge(a.into(), b.into())
    }

    /// The same link without direction: the two labels in [`cmp_labels`] order.
    pub fn undirected(&self) -> (String, String) {
        if cmp_labels(&self.0, &self.1) == Ordering::Greater {
            (self.1.clone(), self.0.clone())
        } else {
            (self.0.clone(), self.1.clone())
        }
    }
}

/// Deserialises a drone label given as a JSON string or integer.
pub(crate) fn label<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Label {
        Text(String),
        Int(i64),
    }
    match Label::deserialize(d) {
        Ok(Label::Text(s)) => Ok(s),
        Ok(Label::Int(i)) => Ok(i.to_string()),
        Err(_) => Err(serde::de::Error::custom(
            "a drone label must be a string or an integer",
        )),
    }
}

/// An undirected simple graph over drone labels, for structural questions.
#[derive(Debug, Clone, Default)]
pub struct Adjacency {
    neighbours: BTreeMap<String, BTreeSet<String>>,
}

impl Adjacency {
    /// The graph with the given nodes and links; nodes named only by links are added, self-links
    /// and repeated links are dropped.
    pub fn new<'a>(nodes: impl IntoIterator<Item = &'a str>, edges: &[Edge]) -> Self {
        let mut neighbours: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for n in nodes {
            neighbours.entry(n.to_string()).or_default();
        }
        for Edge(a, b) in edges {
            neighbours.entry(a.clone()).or_default();
            neighbours.entry(b.clone()).or_default();
            if a != b {
                neighbours.get_mut(a).map(|s| s.insert(b.clone()));
                neighbours.get_mut(b).map(|s| s.insert(a.clone()));
            }
        }
        Adjacency { neighbours }
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.neighbours.len()
    }

    /// Number of distinct undirected links.
    pub fn edge_count(&self) -> usize {
        self.neighbours.values().map(BTreeSet::len).sum::<usize>() / 2
    }

    /// The degree of `node` (0 for a node not in the graph).
    pub fn degree(&self, node: &str) -> usize {
        self.neighbours.get(node).map_or(0, BTreeSet::len)
    }

    /// The neighbours of `node`.
    pub fn neighbours(&self, node: &str) -> impl Iterator<Item = &str> {
        self.neighbours
            .get(node)
            .into_iter()
            .flat_map(|s| s.iter().map(String::as_str))
    }

    /// The node labels, in label order of the map (text order).
    pub fn nodes(&self) -> impl Iterator<Item = &str> {
        self.neighbours.keys().map(String::as_str)
    }

    /// Whether every node can reach every other (true for the empty graph).
    pub fn is_connected(&self) -> bool {
        let Some(start) = self.neighbours.keys().next() else {
            return true;
        };
        let mut seen = BTreeSet::from([start.as_str()]);
        let mut stack = vec![start.as_str()];
        while let Some(n) = stack.pop() {
            for m in self.neighbours(n) {
                if seen.insert(m) {
                    stack.push(m);
                }
            }
        }
        seen.len() == self.neighbours.len()
    }
}

/// The exact structural class of a known graph, by the definitions of the templates:
/// - `line`: a connected tree with no node of degree above 2 (a chain);
/// - `star`: a connected tree with exactly one node of degree above 2 (hub-and-spoke, or a hub
///   with arms of any length);
/// - `tree`: any other connected tree (more than one node branches);
/// - `ring`: a connected graph in which every node has degree 2 (at least 3 nodes);
/// - `mesh`: any other connected graph with a cycle;
/// - `unknown`: a disconnected graph, or fewer than 3 nodes.
///
/// This is what the simulator writes as the truth label of a user's edge list; the analysis's
/// own classifier works from noisy evidence instead.
pub fn classify_exact(graph: &Adjacency) -> Topology {
    let n = graph.node_count();
    if n < 3 || !graph.is_connected() {
        return Topology::Unknown;
    }
    let e = graph.edge_count();
    let branching = graph.nodes().filter(|v| graph.degree(v) > 2).count();
    if e == n - 1 {
        match branching {
            0 => Topology::Line,
            1 => Topology::Star,
            _ => Topology::Tree,
        }
    } else if e == n && graph.nodes().all(|v| graph.degree(v) == 2) {
        Topology::Ring
    } else {
        Topology::Mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(edges: &[(&str, &str)]) -> Adjacency {
        let edges: Vec<Edge> = edges.iter().map(|(a, b)| Edge::new(*a, *b)).collect();
        Adjacency::new([], &edges)
    }

    fn check(edges: &[(&str, &str)], expected: Topology) {
        assert_eq!(classify_exact(&graph(edges)), expected, "{edges:?}");
    }

    #[test]
    fn classifies_the_templates() {
        check(
            &[("1", "2"), ("1", "3"), ("1", "4"), ("1", "5")],
            Topology::Star,
        );
        // The paper's (1,4,4): a hub with four arms of two.
        check(
            &[
                ("1", "2"),
                ("1", "3"),
                ("1", "4"),
                ("1", "5"),
                ("2", "6"),
                ("3", "7"),
                ("4", "8"),
                ("5", "9"),
            ],
            Topology::Star,
        );
        check(
            &[("1", "2"), ("2", "3"), ("3", "4"), ("4", "5")],
            Topology::Line,
        );
        check(
            &[("1", "2"), ("2", "3"), ("3", "4"), ("4", "1")],
            Topology::Ring,
        );
        check(
            &[
                ("1", "2"),
                ("1", "3"),
                ("2", "4"),
                ("2", "5"),
                ("3", "6"),
                ("3", "7"),
            ],
            Topology::Tree,
        );
        check(
            &[("1", "2"), ("2", "3"), ("3", "1"), ("3", "4"), ("4", "1")],
            Topology::Mesh,
        );
        check(&[("1", "2"), ("3", "4")], Topology::Unknown);
        check(&[("1", "2")], Topology::Unknown);
    }

    #[test]
    fn labels_sort_as_people_read_them() {
        let mut v = vec!["10", "b", "2", "a", "1"];
        v.sort_by(|a, b| cmp_labels(a, b));
        assert_eq!(v, ["1", "2", "10", "a", "b"]);
    }

    #[test]
    fn topology_names_round_trip() {
        for t in Topology::ALL {
            assert_eq!(t.as_str().parse::<Topology>(), Ok(t));
        }
        assert!("star-arms".parse::<Topology>().is_err());
    }

    #[test]
    fn integer_labels_become_strings() {
        let e: Edge = serde_json::from_str("[6, \"1\"]").unwrap();
        assert_eq!(e, Edge::new("6", "1"));
        assert!(serde_json::from_str::<Edge>("[6.5, 1]").is_err());
    }
}
