//! The version-1 report: what `swarmtopo analyze --json` prints and the
//! server serves.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::classify::Verdict;
use crate::evaluate::{Evaluation, Findings, FoundSegment};
use crate::graph::{DelayEstimate, GraphEdge};
use crate::metrics::GraphMetrics;
use crate::topology::{Edge, Topology};
use crate::turns::TurnEvent;

/// The schema name of this version of the report.
pub const SCHEMA: &str = "swarmtopo.report/v1";

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Always [`SCHEMA`].
    pub schema: &'static str,
    /// What was analysed.
    pub input: InputSummary,
    /// Every major turn found.
    pub turns: Vec<TurnEvent>,
    /// The communication graph.
    pub graph: GraphReport,
    /// The topology verdict.
    pub verdict: Verdict,
    /// The paper's role pattern.
    pub pattern: Pattern,
    /// Each drone's role.
    pub roles: BTreeMap<String, String>,
    /// The topology over time.
    pub segments: Vec<SegmentReport>,
    /// The per-hop delay the inference estimated.
    pub delay: DelayEstimate,
    /// Caveats about what this flight can show (few manoeuvres, a single initiator, hidden turns).
    pub notes: Vec<String>,
    /// Scores against the truth, when one was given.
    pub evaluation: Option<Evaluation>,
}

/// What was analysed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InputSummary {
    /// `tracks` (or `stereo`).
    pub kind: &'static str,
    /// Number of drones.
    pub drones: usize,
    /// Time from the first to the last observation, seconds.
    pub duration_s: f64,
    /// Number of observations.
    pub points: usize,
}

/// The communication graph with its metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraphReport {
    /// Every drone.
    pub nodes: Vec<String>,
    /// Directed links, leader first.
    pub edges: Vec<GraphEdge>,
    /// Degree, density, clustering, centralities, critical drones.
    pub metrics: GraphMetrics,
}

/// The role pattern: drones per wave of an episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Pattern {
    /// The most common signature, e.g. `[1, 4, 4]`.
    pub signature: Vec<usize>,
    /// Share of episodes showing it (the paper's "percentage of pattern").
    pub share: f64,
    /// Episodes counted.
    pub episodes: usize,
}

/// One interval of constant topology.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentReport {
    /// Start, seconds.
    pub start_s: f64,
    /// End, seconds.
    pub end_s: f64,
    /// Its topology.
    pub topology: Topology,
    /// Its confidence.
    pub confidence: f64,
    /// Its links (undirected pairs, leader first where known).
    pub edges: Vec<Edge>,
}

impl Report {
    /// What the analysis found, in the terms [`crate::evaluate`] judges.
    pub fn findings(&self) -> Findings {
        Findings {
            turns: self.turns.iter().map(|t| (t.drone.clone(), t.t)).collect(),
            edges: self
                .graph
                .edges
                .iter()
                .map(|e| Edge::new(e.source.clone(), e.target.clone()))
                .collect(),
            topology: self.verdict.topology,
            segments: self
                .segments
                .iter()
                .map(|s| FoundSegment {
                    start_s: s.start_s,
                    end_s: s.end_s,
                    topology: s.topology,
                    edges: s.edges.clone(),
                })
                .collect(),
        }
    }

    /// The report as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}
