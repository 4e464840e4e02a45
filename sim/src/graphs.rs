//! Communication graphs over formation slots, and the user's edge-list format.
//!
//! Every builder works on drone indices (the formation slot of each drone) and returns links
//! leader first: from the hub or root outward for star, star-arms and tree, along the cycle for
//! a ring, along the chain for a line, and from the drone nearer (in hops) to the central slot
//! for a mesh.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use swarmtopo_pipeline::topology::{Edge, cmp_labels};

use crate::config::{SimError, TopologySpec};
use crate::formation::distance;

/// Links over drone indices, leader first.
pub type Links = Vec<(usize, usize)>;

/// Builds the graph `spec` over the drones at `slots` (slot 0 the central one).
///
/// `Edges` is not built here (its labels decide the drone order): see [`user_graph`].
///
/// # Errors
/// [`SimError::Topology`] when the graph cannot be made over this many drones.
pub fn build(
    spec: &TopologySpec,
    slots: &[[f64; 2]],
    mesh_range_m: Option<f64>,
    tree_branching: usize,
    arms: usize,
) -> Result<Links, SimError> {
    let n = slots.len();
    let fail = |reason: String| SimError::Topology {
        topology: spec.name(),
        drones: n,
        reason,
    };
    match spec {
        TopologySpec::Star => Ok((1..n).map(|i| (0, i)).collect()),
        TopologySpec::StarArms => Ok(star_arms(slots, arms)),
        TopologySpec::Ring => {
            let order = tour(slots);
            Ok((0..n).map(|k| (order[k], order[(k + 1) % n])).collect())
        }
        TopologySpec::Line => {
            let order = tour(slots);
            // Cut the cycle at its longest link.
            let cut = (0..n)
                .max_by(|&a, &b| {
                    let la = distance(slots[order[a]], slots[order[(a + 1) % n]]);
                    let lb = distance(slots[order[b]], slots[order[(b + 1) % n]]);
                    la.total_cmp(&lb)
                })
                .unwrap_or(0);
            let path: Vec<usize> = (1..=n).map(|k| order[(cut + k) % n]).collect();
            Ok(path.windows(2).map(|w| (w[0], w[1])).collect())
        }
        TopologySpec::Mesh => mesh(slots, mesh_range_m).map_err(fail),
        TopologySpec::Tree => {
            if n < 6 {
                return Err(fail(
                    "a tree with more than one branching relay needs at least 6 drones".into(),
                ));
            }
            Ok(tree(slots, tree_branching))
        }
        TopologySpec::Edges(_) => Err(fail("an edge list is placed by user_graph".into())),
    }
}

/// A hub at slot 0 and one chain per angular sector around it, each running outward.
fn star_arms(slots: &[[f64; 2]], arms: usize) -> Links {
    let hub = slots[0];
    let width = std::f64::consts::TAU / arms as f64;
    let mut sectors: Vec<Vec<usize>> = vec![Vec::new(); arms];
    for (i, p) in slots.iter().enumerate().skip(1) {
        let angle = (p[1] - hub[1])
            .atan2(p[0] - hub[0])
            .rem_euclid(std::f64::consts::TAU);
        let s = ((angle / width) as usize).min(arms - 1);
        sectors[s].push(i);
    }
    let mut links = Vec::new();
    for mut arm in sectors {
        arm.sort_by(|&a, &b| distance(slots[a], hub).total_cmp(&distance(slots[b], hub)));
        let mut prev = 0;
        for i in arm {
            links.push((prev, i));
            prev = i;
        }
    }
    links
}

/// A short closed tour through every slot: cheapest insertion, then 2-opt.
fn tour(slots: &[[f64; 2]]) -> Vec<usize> {
    let n = slots.len();
    let d = |a: usize, b: usize| distance(slots[a], slots[b]);
    let mut order = vec![0, 1, 2];
    let mut left: Vec<usize> = (3..n).collect();
    while !left.is_empty() {
        let mut best = (f64::INFINITY, 0, 0);
        for (li, &c) in left.iter().enumerate() {
            for k in 0..order.len() {
                let (a, b) = (order[k], order[(k + 1) % order.len()]);
                let cost = d(a, c) + d(c, b) - d(a, b);
                if cost < best.0 - 1e-12 {
                    best = (cost, li, k + 1);
                }
            }
        }
        let c = left.remove(best.1);
        order.insert(best.2, c);
    }
    for _ in 0..100 {
        let mut improved = false;
        for i in 0..n - 1 {
            for j in i + 2..n {
                let (a, b) = (order[i], order[i + 1]);
                let (c, e) = (order[j], order[(j + 1) % n]);
                if a == e {
                    continue;
                }
                if d(a, c) + d(b, e) < d(a, b) + d(c, e) - 1e-9 {
                    order[i + 1..=j].reverse();
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
    order
}

/// Every pair within range. Without a range: the smallest pairwise distance at which the graph
/// is 2-edge-connected and not a ring, plus 5 %.
fn mesh(slots: &[[f64; 2]], range_m: Option<f64>) -> Result<Links, String> {
    let n = slots.len();
    if n < 4 {
        return Err("a mesh needs at least 4 drones".into());
    }
    let within = |r: f64| -> Vec<(usize, usize)> {
        (0..n)
            .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
            .filter(|&(a, b)| distance(slots[a], slots[b]) <= r + 1e-9)
            .collect()
    };
    let range = match range_m {
        Some(r) => r,
        None => {
            let mut ds: Vec<f64> = (0..n)
                .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
                .map(|(a, b)| distance(slots[a], slots[b]))
                .collect();
            ds.sort_by(f64::total_cmp);
            ds.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
            let r = ds
                .iter()
                .copied()
                .find(|&r| {
                    let links = within(r);
                    two_edge_connected(n, &links) && !is_ring(n, &links)
                })
                .unwrap_or(f64::INFINITY);
            r * 1.05
        }
    };
    let links = within(range);
    if !connected(n, &links) {
        return Err(format!(
            "a range of {range:.3} m leaves some drones out of reach"
        ));
    }
    if links.len() < n || is_ring(n, &links) {
        return Err(format!(
            "a range of {range:.3} m gives no redundant paths (a tree or a ring, not a mesh)"
        ));
    }
    Ok(orient_from(0, n, &links))
}

/// Orients undirected links from the endpoint fewer hops from `root` (ties: lower index).
fn orient_from(root: usize, n: usize, links: &[(usize, usize)]) -> Links {
    let adj = adjacency(n, links);
    let mut depth = vec![usize::MAX; n];
    depth[root] = 0;
    let mut queue = VecDeque::from([root]);
    while let Some(u) = queue.pop_front() {
        for &v in &adj[u] {
            if depth[v] == usize::MAX {
                depth[v] = depth[u] + 1;
                queue.push_back(v);
            }
        }
    }
    links
        .iter()
        .map(|&(a, b)| {
            if (depth[b], b) < (depth[a], a) {
                (b, a)
            } else {
                (a, b)
            }
        })
        .collect()
}

/// A tree rooted at slot 0, filled level by level: the root takes `branching + 1` children, every
/// other relay `branching`, so that every relay has the same degree; each parent (nearest the
/// root first) takes the nearest drones of the next level.
fn tree(slots: &[[f64; 2]], branching: usize) -> Links {
    let n = slots.len();
    let root = slots[0];
    let mut rest: Vec<usize> = (1..n).collect();
    rest.sort_by(|&a, &b| distance(slots[a], root).total_cmp(&distance(slots[b], root)));
    let mut links = Vec::new();
    let mut parents = vec![0usize];
    let mut next = 0;
    while next < rest.len() {
        let capacity = |p: usize| if p == 0 { branching + 1 } else { branching };
        let size: usize = parents.iter().map(|&p| capacity(p)).sum();
        let mut level: Vec<usize> = rest[next..(next + size).min(rest.len())].to_vec();
        next += level.len();
        let mut children = Vec::new();
        for &p in &parents {
            for _ in 0..capacity(p) {
                let Some(k) = (0..level.len()).min_by(|&a, &b| {
                    distance(slots[level[a]], slots[p])
                        .total_cmp(&distance(slots[level[b]], slots[p]))
                }) else {
                    break;
                };
                let c = level.remove(k);
                links.push((p, c));
                children.push(c);
            }
        }
        parents = children;
    }
    links
}

fn adjacency(n: usize, links: &[(usize, usize)]) -> Vec<Vec<usize>> {
    let mut adj = vec![Vec::new(); n];
    for &(a, b) in links {
        adj[a].push(b);
        adj[b].push(a);
    }
    adj
}

/// Whether every drone can reach every other over `links`.
pub fn connected(n: usize, links: &[(usize, usize)]) -> bool {
    let adj = adjacency(n, links);
    let mut seen = vec![false; n];
    let mut stack = vec![0];
    seen[0] = true;
    let mut count = 1;
    while let Some(u) = stack.pop() {
        for &v in &adj[u] {
            if !seen[v] {
                seen[v] = true;
                count += 1;
                stack.push(v);
            }
        }
    }
    count == n
}

fn is_ring(n: usize, links: &[(usize, usize)]) -> bool {
    let adj = adjacency(n, links);
    links.len() == n && adj.iter().all(|a| a.len() == 2) && connected(n, links)
}

/// Connected and without a bridge (every drone keeps a route when any one link fails).
fn two_edge_connected(n: usize, links: &[(usize, usize)]) -> bool {
    if !connected(n, links) {
        return false;
    }
    // Tarjan's bridge test, iteratively: a tree edge (u, v) is a bridge iff low[v] > disc[u].
    let adj = adjacency(n, links);
    let mut disc = vec![usize::MAX; n];
    let mut low = vec![0; n];
    let mut time = 0;
    // (node, parent, next neighbour index)
    let mut stack = vec![(0usize, usize::MAX, 0usize)];
    disc[0] = 0;
    low[0] = 0;
    while let Some(top) = stack.last_mut() {
        let (u, parent) = (top.0, top.1);
        if top.2 < adj[u].len() {
            let v = adj[u][top.2];
            top.2 += 1;
            if disc[v] == usize::MAX {
                time += 1;
                disc[v] = time;
                low[v] = time;
                stack.push((v, u, 0));
            } else if v != parent {
                low[u] = low[u].min(disc[v]);
            }
        } else {
            stack.pop();
            if parent != usize::MAX {
                low[parent] = low[parent].min(low[u]);
                if low[u] > disc[parent] {
                    return false;
                }
            }
        }
    }
    true
}

/// Orders a user's labels onto slots: the best-connected drone in the central slot, then
/// breadth-first (neighbours in label order) outward, so that linked drones fly near each other.
/// Returns the labels in slot order and the links over those indices.
///
/// # Errors
/// [`SimError::Topology`] when the list names fewer than 3 or more than 100 drones, or leaves a
/// drone unreachable.
pub fn user_graph(edges: &[Edge]) -> Result<(Vec<String>, Links), SimError> {
    let mut neighbours: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for Edge(a, b) in edges {
        neighbours.entry(a).or_default().insert(b);
        neighbours.entry(b).or_default().insert(a);
    }
    let n = neighbours.len();
    let fail = |reason: String| SimError::Topology {
        topology: "edges",
        drones: n,
        reason,
    };
    if !(3..=200).contains(&n) {
        return Err(fail(
            "an edge list must name between 3 and 200 drones".into(),
        ));
    }
    let mut labels: Vec<&str> = neighbours.keys().copied().collect();
    labels.sort_by(|a, b| {
        neighbours[b]
            .len()
            .cmp(&neighbours[a].len())
            .then_with(|| cmp_labels(a, b))
    });
    let mut order = vec![labels[0]];
    let mut seen: BTreeSet<&str> = BTreeSet::from([labels[0]]);
    let mut k = 0;
    while k < order.len() {
        let mut next: Vec<&str> = neighbours[order[k]]
            .iter()
            .copied()
            .filter(|m| !seen.contains(m))
            .collect();
        next.sort_by(|a, b| cmp_labels(a, b));
        for m in next {
            seen.insert(m);
            order.push(m);
        }
        k += 1;
    }
    if order.len() < n {
        let missing: Vec<&str> = labels
            .iter()
            .copied()
            .filter(|l| !seen.contains(l))
            .collect();
        return Err(fail(format!(
            "drones {} cannot be reached from {}; the graph must be connected",
            missing.join(", "),
            labels[0]
        )));
    }
    let index: BTreeMap<&str, usize> = order.iter().enumerate().map(|(i, l)| (*l, i)).collect();
    let mut links: Links = Vec::new();
    let mut dedup = BTreeSet::new();
    for Edge(a, b) in edges {
        let (i, j) = (index[a.as_str()], index[b.as_str()]);
        if dedup.insert((i.min(j), i.max(j))) {
            links.push((i, j));
        }
    }
    Ok((order.into_iter().map(str::to_string).collect(), links))
}

/// Why an edge list was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("edge list line {line}: {message}")]
pub struct EdgeListError {
    /// 1-based line.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Parses a user's edge list: either JSON (an array of `[leader, follower]` pairs, or an object
/// with such an `edges` array, as in `truth.json`), or text with one link per line as
/// `leader,follower` or `leader follower`, `#` starting a comment, and an optional header line
/// `source,target`.
///
/// # Errors
/// [`EdgeListError`] naming the line: a line without exactly two labels, a link from a drone
/// to itself, malformed JSON, or no links at all.
pub fn parse_edge_list(text: &str) -> Result<Vec<Edge>, EdgeListError> {
    let trimmed = text.trim_start_matches('\u{feff}').trim_start();
    let edges = if trimmed.starts_with('[') || trimmed.starts_with('{') {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Doc {
            List(Vec<Edge>),
            Object { edges: Vec<Edge> },
        }
        let doc: Doc = serde_json::from_str(trimmed).map_err(|e| EdgeListError {
            line: e.line(),
            message: format!("expected a JSON array of [leader, follower] pairs ({e})"),
        })?;
        let edges = match doc {
            Doc::List(e) | Doc::Object { edges: e } => e,
        };
        if let Some(i) = edges.iter().position(|Edge(a, b)| a == b || a.is_empty()) {
            return Err(EdgeListError {
                line: 1,
                message: format!("link {i} joins a drone to itself or has an empty label"),
            });
        }
        edges
    } else {
        let mut edges = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let body = raw
                .split('#')
                .next()
                .unwrap_or("")
                .trim()
                .trim_start_matches('\u{feff}');
            if body.is_empty() {
                continue;
            }
            let fields: Vec<&str> = body
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|f| !f.is_empty())
                .collect();
            if fields.len() != 2 {
                return Err(EdgeListError {
                    line,
                    message: format!("expected two drone labels, found {}", fields.len()),
                });
            }
            if edges.is_empty()
                && fields[0].eq_ignore_ascii_case("source")
                && fields[1].eq_ignore_ascii_case("target")
            {
                continue;
            }
            if fields[0] == fields[1] {
                return Err(EdgeListError {
                    line,
                    message: format!("a link from drone {:?} to itself", fields[0]),
                });
            }
            edges.push(Edge::new(fields[0], fields[1]));
        }
        edges
    };
    if edges.is_empty() {
        return Err(EdgeListError {
            line: 1,
            message: "no links".into(),
        });
    }
    Ok(edges)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formation::slots;
    use swarmtopo_pipeline::topology::{Adjacency, Topology, classify_exact};

    fn class(links: &Links, n: usize) -> Topology {
        let edges: Vec<Edge> = links
            .iter()
            .map(|&(a, b)| Edge::new(a.to_string(), b.to_string()))
            .collect();
        let names: Vec<String> = (0..n).map(|i| i.to_string()).collect();
        classify_exact(&Adjacency::new(names.iter().map(String::as_str), &edges))
    }

    #[test]
    fn every_builder_makes_its_topology_at_every_size() {
        for n in [5, 6, 7, 9, 12, 20, 30, 50] {
            let s = slots(n, 0.5);
            for spec in TopologySpec::GENERATED {
                let expected = spec.label().unwrap();
                if spec == TopologySpec::Tree && n < 6 {
                    assert!(build(&spec, &s, None, 2, 4).is_err());
                    continue;
                }
                let links = build(&spec, &s, None, 2, 4).unwrap();
                assert_eq!(class(&links, n), expected, "{spec:?} over {n}");
            }
        }
    }

    #[test]
    fn the_papers_nine_make_its_formations() {
        let s = slots(9, 0.5);
        let arms = build(&TopologySpec::StarArms, &s, None, 2, 4).unwrap();
        // (1,4,4): the hub feeds the four inner drones, each inner drone one outer drone.
        assert_eq!(arms.iter().filter(|l| l.0 == 0).count(), 4);
        for &(a, b) in arms.iter().filter(|l| l.0 != 0) {
            assert!((1..=4).contains(&a) && (5..=8).contains(&b), "{a}->{b}");
        }
        let mesh = build(&TopologySpec::Mesh, &s, None, 2, 4).unwrap();
        assert!(mesh.len() > 9, "redundant links: {mesh:?}");
    }

    #[test]
    fn a_mesh_range_too_short_is_refused() {
        let s = slots(9, 0.5);
        let err = build(&TopologySpec::Mesh, &s, Some(0.2), 2, 4).unwrap_err();
        assert!(err.to_string().contains("out of reach"), "{err}");
        let err = build(&TopologySpec::Mesh, &s, Some(0.72), 2, 4).unwrap_err();
        assert!(err.to_string().contains("no redundant paths"), "{err}");
    }

    #[test]
    fn edge_lists_parse_as_text_or_json() {
        let text = "# a triangle\nsource,target\na,b\nb c\n\nc,a # closing\n";
        let e = parse_edge_list(text).unwrap();
        assert_eq!(
            e,
            vec![
                Edge::new("a", "b"),
                Edge::new("b", "c"),
                Edge::new("c", "a")
            ]
        );
        assert_eq!(parse_edge_list("[[1,2],[\"2\",\"3\"]]").unwrap().len(), 2);
        assert_eq!(parse_edge_list("{\"edges\":[[1,2]]}").unwrap().len(), 1);
        let err = parse_edge_list("a,b\nc\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "edge list line 2: expected two drone labels, found 1"
        );
        let err = parse_edge_list("a,b\nc,c\n").unwrap_err();
        assert_eq!(err.line, 2);
        assert!(parse_edge_list("# nothing\n").is_err());
        assert!(parse_edge_list("[[1,2],").is_err());
    }

    #[test]
    fn user_graphs_put_the_best_connected_drone_in_the_middle() {
        let e = parse_edge_list("h,a\nh,b\nh,c\na,d\n").unwrap();
        let (labels, links) = user_graph(&e).unwrap();
        assert_eq!(labels[0], "h");
        assert_eq!(labels.len(), 5);
        assert_eq!(links.len(), 4);
        let e = parse_edge_list("a,b\nb,c\nd,e\n").unwrap();
        let err = user_graph(&e).unwrap_err();
        assert!(err.to_string().contains("must be connected"), "{err}");
    }
}
