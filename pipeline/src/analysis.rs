//! The whole analysis, from tracks to the report, stage by stage.
//!
//! [`analyze`] runs resampling, CCMA smoothing, turn detection, episodes, graph inference,
//! metrics, classification, the role pattern and segments, reporting each stage to a progress
//! callback and checking a cancellation flag between stages. Each stage is also a function of
//! its own module, callable alone.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::AtomicBool;

use crate::cancel::{Cancel, Cancelled};
use crate::cascade::{Cascades, adjacency, path_ends, ring_closure, sigmoid};
use crate::classify::{MESH_REDUNDANCY, Verdict, classify_expecting};
use crate::episodes::{Episode, episodes_from_turns};
use crate::graph::{
    CARRIED, CommGraph, GraphEdge, Positions, START_HI, graph_from_episodes, graph_with_start,
    narrowed_hidden,
};
use crate::metrics::{Undirected, metrics_from_graph};
use crate::params::Params;
use crate::report::{GraphReport, InputSummary, Pattern, Report, SCHEMA, SegmentReport};
use crate::resample::{Resampled, resample};
use crate::segments::change_points;
use crate::smooth::smooth_tracks;
use crate::spatial::{DistancePrior, distance_prior, pair_distances};
use crate::topology::{Edge, Topology};
use crate::tracks::Tracks;
use crate::turns::turns_from_tracks;

/// The stages, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Onto a uniform grid.
    Resample,
    /// CCMA.
    Smooth,
    /// Turn detection.
    Turns,
    /// Grouping into episodes.
    Episodes,
    /// Communication-graph inference.
    Graph,
    /// Metrics, classification and the role pattern.
    Classify,
    /// Topology over time.
    Segments,
}

impl Stage {
    /// Every stage, in order.
    pub const ALL: [Stage; 7] = [
        Stage::Resample,
        Stage::Smooth,
        Stage::Turns,
        Stage::Episodes,
        Stage::Graph,
        Stage::Classify,
        Stage::Segments,
    ];

    /// The stage's name.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Resample => "resample",
            Stage::Smooth => "smooth",
            Stage::Turns => "turns",
            Stage::Episodes => "episodes",
            Stage::Graph => "graph",
            Stage::Classify => "classify",
            Stage::Segments => "segments",
        }
    }
}

/// Why an analysis did not produce a report.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    /// The tracks hold no drone.
    #[error("the tracks hold no drone")]
    NoDrones,
    /// The cancellation flag was raised.
    #[error("cancelled before stage {0}")]
    Cancelled(&'static str),
    /// The analysis would need more memory or arithmetic than its budget allows; the message
    /// names the parameter that drives the cost and the limit.
    #[error("{0}")]
    OverBudget(String),
}

/// What an analysis of some tracks with some parameters will hold and do, estimated from the
/// tracks' extent before any stage runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cost {
    /// Samples on the resampling grid, all drones together.
    pub samples: f64,
    /// Bytes the stages hold at their peak.
    pub bytes: f64,
    /// Inner-loop steps of the smoothing ([`crate::smooth::segment_steps`]) and the turn
    /// detector, each track taken as one segment.
    pub operations: f64,
}

/// Bytes the stages hold per grid sample: the resampled and smoothed positions, the padded copy
/// and the moving average of CCMA, its curvature, binormal and ratio, and the turn detector's
/// headings (with room to spare).
const BYTES_PER_SAMPLE: f64 = 256.0;

/// Steps per grid sample outside the smoothing: resampling, the turn detector's headings.
const STEPS_PER_SAMPLE: f64 = 16.0;

/// Smoothing and per-sample steps over segments of these lengths on a grid of `dt_s`.
fn steps_over(lengths: impl Iterator<Item = usize>, dt_s: f64, params: &Params) -> f64 {
    lengths
        .map(|n| {
            let smoothing = if params.smooth {
                crate::smooth::segment_steps(n, dt_s, params.smooth_ma_s, params.smooth_cc_s)
            } else {
                0.0
            };
            smoothing + STEPS_PER_SAMPLE * n as f64
        })
        .sum()
}

/// Estimates the cost of [`analyze`] on `tracks` with `params`.
pub fn cost_of(tracks: &Tracks, params: &Params) -> Cost {
    let hz = params.resample_hz;
    let lengths: Vec<usize> = tracks
        .tracks
        .iter()
        .map(|t| match (t.points.first(), t.points.last()) {
            (Some(a), Some(b)) => ((b.t - a.t).max(0.0) * hz) as usize + 1,
            _ => 0,
        })
        .collect();
    let samples = lengths.iter().sum::<usize>() as f64;
    Cost {
        samples,
        bytes: samples * BYTES_PER_SAMPLE,
        operations: steps_over(lengths.into_iter(), 1.0 / hz, params),
    }
}

/// Refuses an analysis whose [`cost_of`] is over the budgets in `params`, naming what drives it.
///
/// # Errors
/// [`AnalysisError::OverBudget`] with a message that names the parameters and the limit.
pub fn check_budget(tracks: &Tracks, params: &Params) -> Result<Cost, AnalysisError> {
    let cost = cost_of(tracks, params);
    let gib = |b: f64| b / (1u64 << 30) as f64;
    if cost.bytes > params.memory_budget_bytes as f64 {
        return Err(AnalysisError::OverBudget(format!(
            "resample_hz = {} puts {:.3e} samples on the grid ({:.1} GiB), over the memory budget \
             of {:.1} GiB per analysis: lower resample_hz or raise the budget \
             (--analysis-memory-mib)",
            params.resample_hz,
            cost.samples,
            gib(cost.bytes),
            gib(params.memory_budget_bytes as f64)
        )));
    }
    check_work(cost.operations, cost.samples, params)?;
    Ok(cost)
}

/// Refuses `operations` steps over `samples` grid samples when they are over the compute budget.
fn check_work(operations: f64, samples: f64, params: &Params) -> Result<(), AnalysisError> {
    if operations > params.work_budget_ops as f64 {
        return Err(AnalysisError::OverBudget(format!(
            "smooth_ma_s = {}, smooth_cc_s = {} and turn_window_s = {} at resample_hz = {} cost \
             {:.2e} operations over {:.3e} samples, over the budget of {:.2e} per analysis: \
             lower them",
            params.smooth_ma_s,
            params.smooth_cc_s,
            params.turn_window_s,
            params.resample_hz,
            operations,
            samples,
            params.work_budget_ops as f64
        )));
    }
    Ok(())
}

/// The smoothing's cost over the segments resampling made: gaps split a track, and every
/// segment long enough for the full filter has two boundaries of its own to smooth.
fn check_segments(resampled: &[Resampled], params: &Params) -> Result<(), AnalysisError> {
    let segments = || resampled.iter().flat_map(|r| r.segments.iter());
    let samples = segments().map(|s| s.points.len()).sum::<usize>() as f64;
    let operations = steps_over(
        segments().map(|s| s.points.len()),
        1.0 / params.resample_hz,
        params,
    );
    check_work(operations, samples, params)
}

/// Analyses labeled tracks. `progress(stage, fraction)` is called as each stage starts, with
/// the fraction of the work done; `cancel` is checked between stages and inside the long loops
/// of smoothing and graph inference, so a raised flag stops the work within a fraction of a
/// second.
///
/// # Errors
/// [`AnalysisError::NoDrones`] for empty tracks; [`AnalysisError::Cancelled`] when `cancel`
/// was raised; [`AnalysisError::OverBudget`] when [`check_budget`] refuses the work.
pub fn analyze(
    tracks: &Tracks,
    params: &Params,
    progress: &mut dyn FnMut(Stage, f64),
    cancel: &AtomicBool,
) -> Result<Report, AnalysisError> {
    if tracks.tracks.is_empty() {
        return Err(AnalysisError::NoDrones);
    }
    check_budget(tracks, params)?;
    let flag = cancel;
    let cancel = Cancel::on(flag);
    let mut step = |stage: Stage| -> Result<(), AnalysisError> {
        if cancel.raised() {
            return Err(AnalysisError::Cancelled(stage.name()));
        }
        let k = Stage::ALL.iter().position(|s| *s == stage).unwrap_or(0);
        progress(stage, k as f64 / Stage::ALL.len() as f64);
        Ok(())
    };
    let (t0, t1) = tracks.time_span().unwrap_or((0.0, 0.0));
    let drones: Vec<String> = tracks.tracks.iter().map(|t| t.id.clone()).collect();

    step(Stage::Resample)?;
    let dt = 1.0 / params.resample_hz;
    let resampled: Vec<Resampled> =
        crate::par::map(&tracks.tracks, |t| resample(t, dt, params.max_gap_s));
    check_segments(&resampled, params)?;
    step(Stage::Smooth)?;
    let smoothed = if params.smooth {
        smooth_tracks(&resampled, params.smooth_ma_s, params.smooth_cc_s, cancel)
            .map_err(|_| AnalysisError::Cancelled(Stage::Smooth.name()))?
    } else {
        resampled
    };
    step(Stage::Turns)?;
    let turns = turns_from_tracks(&smoothed, params);
    step(Stage::Episodes)?;
    let episodes = episodes_from_turns(&turns);
    step(Stage::Graph)?;
    let positions = Positions::new(&smoothed);
    let stopped = |stage: Stage| move |_: Cancelled| AnalysisError::Cancelled(stage.name());
    let episodes = with_hidden_settled(episodes, &drones, &positions, params, cancel)
        .map_err(stopped(Stage::Graph))?;
    let (graph, verdict) =
        infer(&episodes, &drones, &positions, params, cancel).map_err(stopped(Stage::Graph))?;
    let (graph, verdict) =
        if useful_episodes(&episodes) < FEW_EPISODES && drones.len() <= CORRELATION_MAX_DRONES {
            let graph = with_correlation(graph, &smoothed);
            let verdict = verdict_of(&graph, &episodes, params);
            (graph, verdict)
        } else {
            (graph, verdict)
        };
    step(Stage::Classify)?;
    step(Stage::Segments)?;
    let segments = segments(
        &episodes, &graph, &verdict, &drones, &positions, params, t0, t1, cancel,
    )
    .map_err(stopped(Stage::Segments))?;
    // A flight without a change may be explained better from a wider first delay window.
    let (graph, verdict, segments) = match segments.as_slice() {
        [one] if useful_episodes(&episodes) >= FEW_EPISODES => {
            match with_wider_window(&episodes, &drones, &positions, params, cancel, &graph)
                .map_err(stopped(Stage::Segments))?
            {
                Some((g, v)) => {
                    let seg = SegmentReport {
                        topology: v.topology,
                        confidence: v.confidence,
                        edges: edges_of(&g),
                        ..one.clone()
                    };
                    (g, v, vec![seg])
                }
                None => (graph, verdict, segments),
            }
        }
        _ => (graph, verdict, segments),
    };
    let undirected: Vec<(String, String)> = graph
        .edges
        .iter()
        .map(|e| (e.source.clone(), e.target.clone()))
        .collect();
    let metrics = metrics_from_graph(&graph.nodes, &undirected);
    let (pattern, roles) = pattern_and_roles(&episodes, &graph);
    let mut notes = notes_on(&episodes, &turns, &graph, params);
    notes.extend(doubtful_note(&graph, &verdict, &episodes, params));
    if verdict.topology == Topology::Unknown {
        notes.push(why_unknown(&turns, &episodes, &graph, &verdict, params));
    }

    Ok(Report {
        schema: SCHEMA,
        input: InputSummary {
            kind: "tracks",
            drones: drones.len(),
            duration_s: t1 - t0,
            points: tracks.point_count(),
        },
        turns,
        graph: GraphReport {
            nodes: graph.nodes.clone(),
            edges: graph.edges.clone(),
            metrics,
        },
        verdict,
        pattern,
        roles,
        segments,
        delay: graph.delay,
        notes,
        evaluation: None,
    })
}

/// Below this many manoeuvres with several turns, lagged heading correlation adds evidence.
const FEW_EPISODES: usize = 3;
/// … for swarms up to this size (it costs a pass per pair of drones and lag).
const CORRELATION_MAX_DRONES: usize = 50;
/// Longest lag the correlation looks at, seconds.
const CORRELATION_MAX_LAG_S: f64 = 3.0;
/// Usage weight given to a link seen only in the heading correlation.
const CORRELATION_WEIGHT: f64 = 0.5;

fn useful_episodes(episodes: &[Episode]) -> usize {
    episodes.iter().filter(|e| e.is_cascade()).count()
}

/// Adds, for every drone, the link from its correlation leader: among the drones it follows by
/// a lag the per-hop delay allows, the one whose headings agree best. (A leader two hops up
/// correlates as well, at twice the lag; a drone turning at about the same time, at a lag too
/// short for one hop.)
fn with_correlation(mut graph: CommGraph, tracks: &[Resampled]) -> CommGraph {
    let leads = crate::correlation::leadership_from_tracks(tracks, CORRELATION_MAX_LAG_S);
    let step = crate::correlation::STEP_S;
    let (lo, hi) = (graph.delay.min_s - step, graph.delay.max_s + step);
    let mut followers: Vec<&str> = leads.iter().map(|l| l.follower.as_str()).collect();
    followers.sort_unstable();
    followers.dedup();
    let mut added = 0;
    for f in followers {
        let Some(l) = leads
            .iter()
            .filter(|l| l.follower == f && l.lag_s >= lo && l.lag_s <= hi)
            .max_by(|a, b| a.gain.total_cmp(&b.gain))
        else {
            continue;
        };
        let known = graph.edges.iter().any(|e| {
            (e.source == l.leader && e.target == l.follower)
                || (e.source == l.follower && e.target == l.leader)
        });
        if !known {
            added += 1;
            graph.edges.push(crate::graph::GraphEdge {
                source: l.leader.clone(),
                target: l.follower.clone(),
                weight: CORRELATION_WEIGHT,
                support: 0,
                lag_s: l.lag_s,
                basis: format!(
                    "inferred: {} follows {}'s heading {:.2} s later",
                    l.follower, l.leader, l.lag_s
                ),
            });
        }
    }
    if added > 0 {
        // The readings of the doubtful links were of the graph without these.
        graph.readings.clear();
        graph.notes.push(format!(
            "{added} links come from lagged heading correlation (a drone following another's heading a hop later), not from turns"
        ));
    }
    graph
}

/// Second parents are sought only where the shortest per-hop delay is this many turn-time
/// spreads from zero: the three spreads past which a lag is as unlikely as an unseen parent.
const SECOND_PARENT_SDS: f64 = 3.0;
/// Posterior odds a link between drones one hop apart from a single leader must reach where the
/// attribution gave it no share of the turns, so that only the likelihood proposes it
/// ([`weigh_links`]). An even chance let a ring's and a tree's uncles in; over the `experiments`
/// seeds 1–12, 101–112, 201–212 and 301–324, 3:1 still lost a tree and a ring to uncles, and
/// 27:1 a ring → mesh's second parents (the README has the figures).
const PROPOSED_LINK_ODDS: f64 = 9.0;
/// A per-hop delay below this many turn-time spreads (`min_delay_sd_s`) cannot be resolved.
const RESOLUTION_SDS: f64 = 1.5;
/// Share of episodes with one initiator above which the flight counts as single-initiator.
const SINGLE_INITIATOR_SHARE: f64 = 0.9;
/// Weight beyond a spanning tree that makes a mesh when every manoeuvre started at one drone
/// and drones at the same hop from it are not linked ([`leader_hiding_links`]), against
/// [`MESH_REDUNDANCY`] otherwise: a mesh's links between drones at the same hop never carry a
/// manoeuvre first and are unseen, so less of its redundancy shows, and one link beyond a tree
/// that is not a ring's closing link is then more likely a mesh's than a mistake. Above 1,
/// the weight of a ring's closing link alone. Only where every link is sure and the graph is
/// no chain that may close into a ring (see `verdict_over`). Of the values tried, 1 made every
/// ring read as well as a mesh; at 1.5 no verdict changed on seeds 1–12, 101–112, 201–212 and
/// 301–324, and such meshes, read at 0.55 and right 16 times in 17, read at 0.74 (the README
/// has the calibration tables).
const HIDDEN_MESH_REDUNDANCY: f64 = 1.5;
/// How much tree-like verdicts are trusted when every manoeuvre started at one drone and
/// drones at the same hop from it are not linked (a link between them would never carry a
/// manoeuvre first). It is a calibration, not a measurement of this flight: the share of such
/// verdicts that were right over `swarmtopo experiments` (89 % on two sets of seeds), so that
/// a confidence of 0.9 is right about nine times in ten on swarms of that mix.
const SINGLE_INITIATOR_DISCOUNT: f64 = 0.9;

/// The drone that started (nearly) every episode, when there is one and at least three episodes.
fn single_initiator(episodes: &[Episode]) -> Option<String> {
    let mut count: BTreeMap<&str, usize> = BTreeMap::new();
    let useful: Vec<&Episode> = episodes.iter().filter(|e| e.is_cascade()).collect();
    for e in &useful {
        if let Some(i) = e.initiator() {
            *count.entry(i).or_default() += 1;
        }
    }
    let (who, n) = count.into_iter().max_by_key(|(_, n)| *n)?;
    (useful.len() >= 3 && n as f64 >= SINGLE_INITIATOR_SHARE * useful.len() as f64)
        .then(|| who.to_string())
}

/// The drone that started every manoeuvre, when a mesh could pass for the graph found: when,
/// by hops from that drone along the links, some level holds two drones without a link between
/// them. Flooding from one drone, a link between two drones as many hops from it turns both at
/// about the same time and never carries a manoeuvre first, so it cannot be seen; a link
/// between levels one apart carries about half of them (it races the other parent), and one
/// across two levels or more would always be first. So where every level holds one drone (a
/// chain led from its end) no link can be hiding, and the verdict is not discounted.
/// Returns the drone and every drone's hops from it over the links (indices of `graph.nodes`).
fn leader_hiding_links(
    episodes: &[Episode],
    graph: &CommGraph,
) -> Option<(String, Vec<Option<usize>>)> {
    let (who, hops) = hops_from_leader(episodes, graph)?;
    let adj = adjacency(graph.nodes.len(), &node_links(graph));
    // A drone the links do not reach could be linked anywhere.
    let n = hops.len();
    let hiding = hops.contains(&None)
        || (0..n).any(|a| (a + 1..n).any(|b| hops[a] == hops[b] && !adj[a].contains(&b)));
    hiding.then_some((who, hops))
}

/// The drone that started (nearly) every manoeuvre, with every drone's hops from it over the
/// graph's links (indices of `graph.nodes`; `None` where the links do not reach).
fn hops_from_leader(
    episodes: &[Episode],
    graph: &CommGraph,
) -> Option<(String, Vec<Option<usize>>)> {
    let who = single_initiator(episodes)?;
    let links: Vec<(String, String)> = graph
        .edges
        .iter()
        .map(|e| (e.source.clone(), e.target.clone()))
        .collect();
    let g = Undirected::new(&graph.nodes, &links);
    let hops = g.hops_from(g.index_of(&who)?);
    Some((who, hops))
}

/// Where weighing the doubtful links both ways gave another verdict than the links as kept
/// do: which links, and what each reading says.
fn doubtful_note(
    graph: &CommGraph,
    verdict: &Verdict,
    episodes: &[Episode],
    params: &Params,
) -> Option<String> {
    if graph.readings.is_empty() {
        return None;
    }
    let as_kept = verdict_over(graph, &[], episodes, params);
    if as_kept.topology == verdict.topology {
        return None;
    }
    // The links some readings keep and others do not.
    let mut count: BTreeMap<(&str, &str), (usize, f64)> = BTreeMap::new();
    for r in &graph.readings {
        for e in r
            .edges
            .iter()
            .filter(|e| !e.basis.starts_with(CLOSURE_BASIS))
        {
            let k = if e.source <= e.target {
                (e.source.as_str(), e.target.as_str())
            } else {
                (e.target.as_str(), e.source.as_str())
            };
            let c = count.entry(k).or_insert((0, e.weight));
            c.0 += 1;
        }
    }
    let doubtful: Vec<String> = count
        .iter()
        .filter(|(_, c)| c.0 < graph.readings.len())
        .map(|((a, b), c)| format!("{a}–{b} ({:.2})", c.1))
        .collect();
    let (which, ways) = match doubtful.as_slice() {
        [one] => (format!("link {one} is"), "with and without it"),
        _ => (
            format!("links {} are", doubtful.join(", ")),
            "over every choice of them",
        ),
    };
    Some(format!(
        "the links as kept read as {} ({:.2}); {which} doubtful, and {ways}, each reading weighed by its probability, the flight reads as {} ({:.2})",
        as_kept.topology, as_kept.confidence, verdict.topology, verdict.confidence
    ))
}

/// Plain-language caveats about what this flight can and cannot show.
fn notes_on(
    episodes: &[Episode],
    turns: &[crate::turns::TurnEvent],
    graph: &CommGraph,
    params: &Params,
) -> Vec<String> {
    let mut notes = Vec::new();
    if graph.delay.mean_s < RESOLUTION_SDS * params.min_delay_sd_s && !episodes.is_empty() {
        notes.push(format!(
            "the per-hop delay ({:.3} s) is below what turn times resolve ({:.2} s): who turned first is noise, so every template is as likely as another",
            graph.delay.mean_s,
            RESOLUTION_SDS * params.min_delay_sd_s
        ));
    }
    let useful = useful_episodes(episodes);
    if useful < FEW_EPISODES {
        notes.push(format!(
            "only {useful} manoeuvres with more than one drone turning: too few to be sure of the graph"
        ));
    }
    if let Some((who, _)) = leader_hiding_links(episodes, graph) {
        notes.push(format!(
            "every manoeuvre started at drone {who}: links that never carried a manoeuvre first cannot be seen, so a mesh may look like a tree (confidence of star, tree and line lowered)"
        ));
    }
    notes.extend(graph.notes.iter().cloned());
    let hidden = turns.iter().filter(|t| t.hidden_between.is_some()).count();
    if hidden > 0 {
        notes.push(format!(
            "{hidden} of {} turns were made while the drone was hidden; their times are estimated",
            turns.len()
        ));
    }
    notes
}

/// Why the verdict is `unknown`, in words: always said, never left to guess.
fn why_unknown(
    turns: &[crate::turns::TurnEvent],
    episodes: &[Episode],
    graph: &CommGraph,
    verdict: &Verdict,
    params: &Params,
) -> String {
    let useful = useful_episodes(episodes);
    let best = Some(verdict.likeliest()).filter(|(t, _)| *t != Topology::Unknown);
    if turns.is_empty() {
        format!(
            "unknown: no drone made a major turn ({}°–{}° within {} s), so no manoeuvre shows who talks to whom (drones flying straight, hovering, or circling steadily)",
            params.turn_min_deg, params.turn_max_deg, params.turn_window_s
        )
    } else if useful == 0 {
        format!(
            "unknown: {} turns, but never two drones in one manoeuvre: the turns show no cascade",
            turns.len()
        )
    } else if graph.edges.is_empty() {
        format!(
            "unknown: {useful} manoeuvres, but no link carried them consistently: the turns show no cascade structure"
        )
    } else if useful < FEW_EPISODES {
        format!("unknown: only {useful} manoeuvres with more than one drone turning")
    } else {
        match best {
            Some((t, s)) => format!(
                "unknown: the likeliest topology, {t}, has confidence {s:.2}, below τ = {}",
                params.tau
            ),
            None => "unknown: no topology fits".to_string(),
        }
    }
}

/// The episodes with every hidden turn's interval narrowed to what its links allow, from a
/// first pass of the attribution ([`narrowed_hidden`]); unchanged when no turn was hidden.
fn with_hidden_settled(
    episodes: Vec<Episode>,
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
) -> Result<Vec<Episode>, Cancelled> {
    if !episodes
        .iter()
        .flat_map(|e| &e.turns)
        .any(|t| t.hidden_between.is_some())
    {
        return Ok(episodes);
    }
    let first = graph_from_episodes(&episodes, drones, positions, params, cancel)?;
    Ok(narrowed_hidden(&episodes, &first).unwrap_or(episodes))
}

/// The cascade's log-posterior of the graph inferred from `tracks` (over the links it weighed):
/// how well the best graph explains their turns. Two labelings of the same flight compare by
/// it, each with the graph and delay law it explains best.
fn cascade_score(tracks: &Tracks, params: &Params, cancel: Cancel<'_>) -> Result<f64, Cancelled> {
    let dt = 1.0 / params.resample_hz;
    let resampled: Vec<Resampled> =
        crate::par::map(&tracks.tracks, |t| resample(t, dt, params.max_gap_s));
    let smoothed = if params.smooth {
        smooth_tracks(&resampled, params.smooth_ma_s, params.smooth_cc_s, cancel)?
    } else {
        resampled
    };
    let turns = turns_from_tracks(&smoothed, params);
    let episodes = episodes_from_turns(&turns);
    let drones: Vec<String> = tracks.tracks.iter().map(|t| t.id.clone()).collect();
    let positions = Positions::new(&smoothed);
    let (graph, _) = infer(&episodes, &drones, &positions, params, cancel)?;
    let weighed = node_links_where(&graph, |e| !e.basis.starts_with(SILENT_BASIS));
    let mut cascades = Cascades::new(&episodes, &graph.nodes, graph.model);
    cascades.impute_missed(&weighed);
    Ok(cascades.log_posterior(&weighed))
}

/// Most encounters [`settle_encounters`] weighs in one flight (those the motion decided by the
/// least): each costs an inference of the whole flight.
pub const MAX_SETTLED: usize = 48;

/// Most points [`settle_encounters`] analyses in all, over its inferences and passes: a large
/// swarm weighs fewer encounters (about a few seconds of work on two cores).
pub const SETTLE_POINTS: usize = 20_000_000;

/// Most passes [`settle_encounters`] makes over the encounters: each pass after the first
/// weighs every decision again with the others as they now stand.
pub const SETTLE_PASSES: usize = 3;

/// Where the tracker's motion model could not tell which of two drones was which after a close
/// pass ([`crate::track::Encounter`]), the labeling the cascade explains better. A wrong
/// decision hands one drone's later turns to the other, and its manoeuvres then follow the
/// other's neighbours: the graph that explains them needs links the flight does not have, or
/// explains the lags worse. So each open encounter, in time order, is undone when the cascade's
/// log-posterior of the flight with the two futures exchanged exceeds that of the flight as
/// tracked by more than the log odds the motion gave against it: identities are chosen by the
/// joint evidence of motion and timing. A decision is weighed with every later one still as the
/// tracker made it, and a wrong later labeling can make the right one look worse; so the
/// encounters are weighed again, in up to [`SETTLE_PASSES`] passes, each against the others as
/// they then stand (an undone one is put back when the timing no longer outweighs the motion),
/// until a pass changes nothing: each step raises the joint log-odds of motion and timing.
/// Undoing an earlier pass of two tracks can gain where the tracker's mistake was at a later
/// pass of the same two (each drone then has its own turns after the later one, at the cost of
/// those between), and once it is undone, neither it nor the later one alone can be changed
/// for the better; so an undone encounter that cannot be put back alone is also weighed moved
/// to each other encounter of the same pair (put back, and that one undone, in one step).
/// Returns how many are undone in the end.
///
/// # Errors
/// [`Cancelled`] once `cancel` is raised.
pub fn settle_encounters(
    tracks: &mut Tracks,
    open: &[crate::track::Encounter],
    params: &Params,
    cancel: Cancel<'_>,
) -> Result<usize, Cancelled> {
    // A flight over the budget is refused by the analysis; it is not inferred here first.
    if open.is_empty() || tracks.tracks.len() < 3 || check_budget(tracks, params).is_err() {
        return Ok(0);
    }
    let mut list: Vec<crate::track::Encounter> = open.to_vec();
    let points: usize = tracks.tracks.iter().map(|t| t.points.len()).sum();
    // Inferences left, the flight as tracked first.
    let mut budget = (SETTLE_POINTS / points.max(1)).saturating_sub(1);
    let most = MAX_SETTLED.min(budget);
    if list.len() > most {
        list.sort_by(|x, y| x.against.total_cmp(&y.against));
        list.truncate(most);
    }
    if list.is_empty() {
        return Ok(0);
    }
    list.sort_by(|x, y| x.t.total_cmp(&y.t));
    let mut score = cascade_score(tracks, params, cancel)?;
    // Whether each encounter is now the other way from the tracker's choice.
    let mut undone = vec![false; list.len()];
    // Later encounters of either track belong to the other once the two exchange their futures
    // after encounter `e`.
    let rename_after = |list: &mut [crate::track::Encounter], e: usize, a: &str, b: &str| {
        let (a, b) = (a.to_string(), b.to_string());
        for later in &mut list[e + 1..] {
            for k in [&mut later.a, &mut later.b] {
                crate::link::exchanged(k, &a, &b);
            }
        }
    };
    'passes: for _ in 0..SETTLE_PASSES {
        let mut changed = false;
        for e in 0..list.len() {
            if budget == 0 {
                break 'passes;
            }
            budget -= 1;
            let crate::track::Encounter { a, b, t, against } = list[e].clone();
            let mut other = tracks.clone();
            crate::track::exchange_after(&mut other, &a, &b, t);
            let exchanged = cascade_score(&other, params, cancel)?;
            // The motion's log odds for the exchange: against undoing the tracker's choice,
            // for putting it back.
            let motion = if undone[e] { against } else { -against };
            if exchanged - score + motion > 0.0 {
                *tracks = other;
                score = exchanged;
                undone[e] = !undone[e];
                changed = true;
                rename_after(&mut list, e, &a, &b);
                continue;
            }
            if !undone[e] {
                continue;
            }
            // An undone encounter may be the wrong one of the pair's: the tracker's mistake was at
            // another encounter of the same two tracks, and undoing this one fixed what came
            // after that one at the cost of what lay between. Moving the exchange there is two
            // steps, each of which alone loses.
            let same_pair =
                |x: &crate::track::Encounter| (x.a == a && x.b == b) || (x.a == b && x.b == a);
            for g in 0..list.len() {
                if g == e || undone[g] || !same_pair(&list[g]) {
                    continue;
                }
                if budget == 0 {
                    break 'passes;
                }
                budget -= 1;
                let mut moved = tracks.clone();
                crate::track::exchange_after(&mut moved, &a, &b, t);
                crate::track::exchange_after(&mut moved, &a, &b, list[g].t);
                let exchanged = cascade_score(&moved, params, cancel)?;
                let gain = exchanged - score + against - list[g].against;
                if gain > 0.0 {
                    *tracks = moved;
                    score = exchanged;
                    undone[e] = false;
                    undone[g] = true;
                    changed = true;
                    rename_after(&mut list, e, &a, &b);
                    rename_after(&mut list, g, &a, &b);
                    break;
                }
            }
        }
        if !changed {
            break;
        }
    }
    Ok(undone.iter().filter(|&&u| u).count())
}

/// Tracks unlabeled detections ([`crate::track::track_with_open`]) and settles the encounters
/// the motion left open by the cascade ([`settle_encounters`]); the stats count those undone.
///
/// # Errors
/// [`AnalysisError::Cancelled`] once `cancel` is raised.
pub fn track_and_settle(
    detections: &crate::tracks::Detections,
    params: &Params,
    cancel: &AtomicBool,
) -> Result<(Tracks, crate::track::TrackerStats), AnalysisError> {
    let (mut tracks, mut stats, open) = crate::track::track_with_open(detections, params);
    stats.settled = settle_encounters(&mut tracks, &open, params, Cancel::on(cancel))
        .map_err(|_| AnalysisError::Cancelled("track"))?;
    Ok((tracks, stats))
}

/// Infers the graph of some episodes and classifies it over the drones that took part.
///
/// # Errors
/// [`Cancelled`] once `cancel` is raised.
pub fn infer(
    episodes: &[Episode],
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
) -> Result<(CommGraph, Verdict), Cancelled> {
    infer_from(episodes, drones, positions, params, cancel, START_HI)
}

/// [`infer`] with the first delay window reaching `start_hi` first-hop delays.
fn infer_from(
    episodes: &[Episode],
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
    start_hi: f64,
) -> Result<(CommGraph, Verdict), Cancelled> {
    let mut graph = graph_with_start(episodes, drones, positions, params, cancel, start_hi)?;
    let attributed = (graph.edges.clone(), graph.notes.clone(), graph.ring_closure);
    weigh_links(&mut graph, episodes, positions, params, cancel, false)?;
    let verdict = verdict_of(&graph, episodes, params);
    if verdict.topology == Topology::Mesh {
        // A mesh's second parents that the attribution starved: searched for again among the
        // pairs that explain some drone's turn better than its links do. The verdict stays
        // what the first search gave (more candidates let a tree's uncle in as well).
        let mut wider = graph.clone();
        (wider.edges, wider.notes, wider.ring_closure) = attributed;
        weigh_links(&mut wider, episodes, positions, params, cancel, true)?;
        if verdict_of(&wider, episodes, params).topology == Topology::Mesh {
            graph = wider;
        }
        add_silent_mesh_links(&mut graph, episodes, positions);
    }
    Ok((graph, verdict))
}

/// The long end of the wider first delay window tried on a flight without a change, in
/// first-hop delays.
const WIDE_START_HI: f64 = 2.0;
/// Share of the drones' lags from their likeliest parents past the learned window's end above
/// which the wider window is tried (`CommGraph::lags_past_window`). Under the law learned about
/// 8 % of a usual parent's lags lie past the fitted long end and few of those two blurs past it.
const LAGS_PAST_WINDOW: f64 = 0.05;

/// The flight inferred again from a wider first delay window, when that explains it better.
///
/// The window starts from the initiator's first hop, and the attribution only widens it with
/// lags it already gives to a drone's usual parent. Where hops vary widely (±60 %), the first
/// hop is short, the long hops go to siblings that turned a moment earlier, and the window
/// never grows to them: a star reads as a mesh. So the flight is inferred a second time from a
/// window twice the first hop long, and that graph is kept when its cascade log-posterior,
/// each under its own delay law, is higher and it needs no more links (a wider law that
/// explains the turns better with more links is fitting two hops as one). Only for a flight
/// without a change of topology: over a change, one graph explains both halves better with a
/// wide law, however wrong it is for each.
fn with_wider_window(
    episodes: &[Episode],
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
    graph: &CommGraph,
) -> Result<Option<(CommGraph, Verdict)>, Cancelled> {
    if params.delay_s > 0.0 || graph.lags_past_window < LAGS_PAST_WINDOW {
        return Ok(None);
    }
    let (other, verdict) = infer_from(episodes, drones, positions, params, cancel, WIDE_START_HI)?;
    if other.model == graph.model {
        return Ok(None);
    }
    // Over the links the cascade weighed: those inferred from distance afterwards are no part
    // of the likelihood.
    let score = |g: &CommGraph| {
        let weighed = node_links_where(g, |e| !e.basis.starts_with(SILENT_BASIS));
        let mut cascades = Cascades::new(episodes, &g.nodes, g.model);
        cascades.impute_missed(&weighed);
        (cascades.log_posterior(&weighed), weighed.len())
    };
    let ((narrow, narrow_links), (wide, wide_links)) = (score(graph), score(&other));
    Ok((wide > narrow && wide_links <= narrow_links).then_some((other, verdict)))
}

/// The `basis` prefix of a mesh's link between drones at the same hop from a fixed leader.
const SILENT_BASIS: &str = "inferred: same hop from the leader";

/// Where the verdict is a mesh and every manoeuvre started at one drone, the links between
/// drones at the same hop from it that no manoeuvre can show first (see [`crate::spatial`]):
/// each pair the timing leaves open (its link would not have delivered before either turned)
/// is weighed by how far the swarm's links follow distance, against the prior its own second
/// parents give such a link ([`same_hop_log_odds`]), and kept when it is likelier than not.
/// Only a mesh: in a tree or a ring laid out by formation, near drones at the same hop are
/// mostly not linked, and distance cannot tell those apart; a mesh's second parents have
/// already shown links beyond a tree. Where links do not follow distance, the distance weighs
/// little, though not nothing (a weak slope, with a dense mesh's prior, lets a near pair in now
/// and then). The verdict stays what the timing gave: these links follow from it.
fn add_silent_mesh_links(graph: &mut CommGraph, episodes: &[Episode], positions: &Positions<'_>) {
    let Some((who, hops)) = leader_hiding_links(episodes, graph) else {
        return;
    };
    let links = node_links(graph);
    let mut cascades = Cascades::new(episodes, &graph.nodes, graph.model);
    if cascades.len() == 0 {
        return;
    }
    cascades.impute_missed(&links);
    let distances = pair_distances(episodes, &graph.nodes, positions);
    let Some(prior) = distance_prior(&cascades, &links, &distances) else {
        return;
    };
    let n = graph.nodes.len();
    let adj = adjacency(n, &links);
    // The open pairs, each with its log likelihood ratio of a link from where it flies (and
    // what the timing says against one).
    let mut open = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let (Some(ha), Some(hb), Some(d)) = (hops[a], hops[b], distances[a][b]) else {
                continue;
            };
            if ha != hb || adj[a].contains(&b) || cascades.lead(a, b).together == 0 {
                continue;
            }
            // The timing may refute such a link (its messages would have arrived before one
            // of them turned), never show it: a gain is a jitter fitted, not a first arrival.
            let timing = cascades.toggle_gain(&adj, a, b).min(0.0);
            open.push((a, b, d, prior.log_ratio(d) + timing));
        }
    }
    let (base, linked, pairs) = same_hop_log_odds(&hops, &adj, cascades.link_log_odds());
    let added: Vec<(usize, usize, f64, f64)> = open
        .iter()
        .map(|&(a, b, d, lr)| (a, b, sigmoid(base + lr), d))
        .filter(|o| o.2 >= 0.5)
        .collect();
    if !added.is_empty() {
        graph.notes.push(format!(
            "{} between drones at the same hop from drone {who} {} inferred from where the \
             drones fly (links here follow distance) and from how often a drone has a second \
             parent ({linked} of {pairs} pairs one hop apart beyond a first parent are linked): \
             no manoeuvre started elsewhere, so such a link is never first",
            match added.len() {
                1 => "1 link".to_string(),
                k => format!("{k} links"),
            },
            if added.len() == 1 { "was" } else { "were" }
        ));
    }
    for (a, b, p, d) in added {
        let lead = cascades.lead(a, b);
        let (src, dst) = if lead.mean_s >= 0.0 { (a, b) } else { (b, a) };
        graph.edges.push(GraphEdge {
            source: graph.nodes[src].clone(),
            target: graph.nodes[dst].clone(),
            weight: p,
            support: 0,
            lag_s: lead.apart_s,
            basis: format!(
                "{SILENT_BASIS} {who} ({}), whose link no manoeuvre can show first: they fly \
                 {d:.1} m apart, near enough for a link, where links follow distance as they do \
                 here, to be likelier than not ({:.2})",
                match hops[a].unwrap_or(0) {
                    1 => "1 hop".to_string(),
                    h => format!("{h} hops"),
                },
                p
            ),
        });
    }
}

/// Pseudo-pairs of the cascade's prior in [`same_hop_log_odds`]: the prior counts as much as two
/// pairs seen, so a swarm with a handful of drones two hops out moves it a little and one with
/// dozens decides it (one or four pairs gave the same `experiments` figures on seeds 101–112).
const SAME_HOP_PRIOR_PAIRS: f64 = 2.0;

/// The prior log-odds of a link between two drones at the same hop from a fixed leader, learned
/// from this swarm's own links beyond a spanning tree: where the timing can show them.
///
/// A drone `h ≥ 2` hops out has, by the definition of a hop, a parent among the `n_{h−1}` drones
/// one hop nearer; which of the other `n_{h−1} − 1` are linked to it too is a mesh's second
/// parents, and those the timing shows (each carries the manoeuvres it delivers first). Where a
/// swarm's links do not depend on the hops the leader happens to set, the share of those pairs
/// that are linked is its link density, and the same density holds between drones at one hop,
/// whose links the timing never shows. So the share, with `base` (the cascade's prior) counted
/// as [`SAME_HOP_PRIOR_PAIRS`] pairs, is the prior for those links: a dense mesh lends its
/// same-hop pairs its density, a sparse one keeps them at the cascade's prior or below it.
/// Second parents the timing missed make the share smaller, uncles taken for second parents
/// larger; where links do not follow distance, a higher prior lets weak distance evidence pass
/// more often (the README's accuracy section has the figures).
///
/// Returns the log-odds with the pairs' count: linked, and in all.
fn same_hop_log_odds(
    hops: &[Option<usize>],
    adj: &[BTreeSet<usize>],
    base: f64,
) -> (f64, usize, usize) {
    let mut per_hop = vec![0usize; hops.iter().flatten().max().map_or(0, |&h| h + 1)];
    for &h in hops.iter().flatten() {
        per_hop[h] += 1;
    }
    let (mut linked, mut pairs) = (0usize, 0usize);
    for (v, hop) in hops.iter().enumerate() {
        let Some(h) = hop.filter(|&h| h >= 2) else {
            continue;
        };
        let nearer = adj[v].iter().filter(|&&u| hops[u] == Some(h - 1)).count();
        linked += nearer.saturating_sub(1);
        pairs += per_hop[h - 1].saturating_sub(1);
    }
    let share = (linked as f64 + sigmoid(base) * SAME_HOP_PRIOR_PAIRS)
        / (pairs as f64 + SAME_HOP_PRIOR_PAIRS);
    ((share / (1.0 - share)).ln(), linked, pairs)
}

/// The graph's links as topology edges, leader first.
fn edges_of(graph: &CommGraph) -> Vec<Edge> {
    graph
        .edges
        .iter()
        .map(|e| Edge::new(e.source.clone(), e.target.clone()))
        .collect()
}

/// Each node's index in the graph.
fn node_index(graph: &CommGraph) -> HashMap<&str, usize> {
    graph
        .nodes
        .iter()
        .enumerate()
        .map(|(i, d)| (d.as_str(), i))
        .collect()
}

/// The graph's links as pairs of indices into its nodes.
fn node_links(graph: &CommGraph) -> Vec<(usize, usize)> {
    node_links_where(graph, |_| true)
}

/// The graph's links that `keep` accepts, as pairs of indices into its nodes.
fn node_links_where(graph: &CommGraph, keep: impl Fn(&GraphEdge) -> bool) -> Vec<(usize, usize)> {
    let index = node_index(graph);
    graph
        .edges
        .iter()
        .filter(|e| keep(e))
        .filter_map(|e| {
            Some((
                *index.get(e.source.as_str())?,
                *index.get(e.target.as_str())?,
            ))
        })
        .collect()
}

/// The `basis` prefix of a ring's closing link inferred from a path's shape.
const CLOSURE_BASIS: &str = "inferred: ring closure";

/// Replaces the attributed links by the graph the cascade likelihood favours
/// ([`crate::cascade`]): each link weighed by its posterior probability, with the manoeuvres
/// it carried first as its support; then, where that graph is a path, decides the ring's
/// closing link.
fn weigh_links(
    graph: &mut CommGraph,
    episodes: &[Episode],
    positions: &Positions<'_>,
    params: &Params,
    cancel: Cancel<'_>,
    with_fixes: bool,
) -> Result<(), Cancelled> {
    let (min_rate, min_support) = (params.edge_min_rate, params.edge_min_support);
    let mut cascades = Cascades::new(episodes, &graph.nodes, graph.model);
    if cascades.len() == 0 {
        return Ok(());
    }
    let index = node_index(graph);
    let start = node_links(graph);
    cascades.impute_missed(&start);
    // Second parents: a drone that hears from two earlier turners loses the count of wins to the
    // one that is first more often, but the attribution still gives the other a share of its
    // turns. A pair whose summed attribution reaches the share and the count that keep a
    // carried link is put to the likelihood too.
    // Only where a hop is told from two drones turning at once (its shortest lag
    // [`SECOND_PARENT_SDS`] turn-time spreads from zero): otherwise a parent's sibling, an
    // uncle, fits as well as a second parent.
    let resolved = graph.model.lo >= SECOND_PARENT_SDS * graph.model.blur;
    let start_adj = adjacency(graph.nodes.len(), &start);
    let mut extra: BTreeSet<(usize, usize)> = graph
        .pair_support
        .iter()
        .filter(|_| resolved)
        .filter(|&(&(a, b), &mass)| {
            mass >= min_support && {
                let together = cascades.lead(a, b).together;
                together > 0 && mass >= min_rate * together as f64
            }
        })
        .map(|(&k, _)| k)
        .collect();
    // With `with_fixes`, also the pairs whose link would explain a drone's turn better than
    // its links do, in the share and the count of their manoeuvres together that keep a
    // carried link ([`Cascades::best_fixes`]).
    if with_fixes && resolved {
        for ((a, b), count) in cascades.best_fixes(&start_adj) {
            let (count, together) = (count as f64, cascades.lead(a, b).together as f64);
            if count >= min_support && count >= min_rate * together {
                extra.insert((a, b));
            }
        }
    }
    // With one leader, every pair of drones one hop apart from it: such a link races the
    // drone's other parent and is first now and then, so the timing can show it even where the
    // attribution handed every win to the other parent. The likelihood alone proposes these, on
    // fractions of a nat per manoeuvre that rest on the shape of the learned delay law (and a law
    // that fits the hops only roughly gives a tree's uncle as much), so such a link is kept only
    // at posterior odds of [`PROPOSED_LINK_ODDS`] or more, not merely likelier than not.
    let mut proposed: BTreeSet<(usize, usize)> = BTreeSet::new();
    if resolved && let Some((_, hops)) = hops_from_leader(episodes, graph) {
        for (a, ha) in hops.iter().enumerate() {
            for (b, hb) in hops.iter().enumerate().skip(a + 1) {
                let (Some(ha), Some(hb)) = (ha, hb) else {
                    continue;
                };
                if ha.abs_diff(*hb) == 1 && !start_adj[a].contains(&b) && !extra.contains(&(a, b)) {
                    proposed.insert((a, b));
                }
            }
        }
    }
    let mut extra: Vec<(usize, usize)> =
        extra.into_iter().chain(proposed.iter().copied()).collect();
    extra.sort_unstable();
    // Where the swarm's links follow distance, a pair's prior moves with how far apart its
    // drones fly ([`crate::spatial`], learned from the pairs the timing labels under the
    // carried links): a second parent flies near its drone, a tree's uncle, which the timing
    // may fit as well, mostly does not.
    let distances = std::cell::OnceCell::new();
    let distances = || distances.get_or_init(|| pair_distances(episodes, &graph.nodes, positions));
    let nearness = match extra.is_empty() {
        true => None,
        false => distance_prior(&cascades, &start, distances()),
    };
    let shift = |a: usize, b: usize| match &nearness {
        Some(prior) => distances()[a][b].map_or(0.0, |d| prior.log_ratio(d)),
        None => 0.0,
    };
    // Where a turn was hidden, the attribution weighed an interval, and a first pass that
    // placed it wrongly can hand its followers to a sibling for good: a drone's parent may
    // move to another drone the attribution gave a whole turn of it, where the two turned in
    // some manoeuvre with one of them hidden. Only the likelihood proposes such a move, so it
    // must reach the odds of a proposed link; it never adds a link.
    let movable: BTreeSet<(usize, usize)> = graph
        .pair_support
        .iter()
        .filter(|&(&(a, b), &mass)| {
            mass >= 1.0
                && !start_adj[a].contains(&b)
                && extra.binary_search(&(a, b)).is_err()
                && cascades.hidden_together(a, b)
        })
        .map(|(&k, _)| k)
        .collect();
    let margin = |a: usize, b: usize| {
        if proposed.contains(&(a, b)) || movable.contains(&(a, b)) {
            PROPOSED_LINK_ODDS.ln()
        } else {
            0.0
        }
    };
    let movable: Vec<(usize, usize)> = movable.iter().copied().collect();
    let found = cascades.search(&start, &extra, &movable, &shift, &margin, cancel)?;
    let links: Vec<(usize, usize)> = found.iter().map(|f| f.0).collect();
    let carried = cascades.carried(&links);
    // Every link the search ended with, likely or not: the graph keeps those likelier than not,
    // and its doubtful ones are weighed both ways for the verdict.
    let mut all_edges = Vec::new();
    for &((a, b), posterior) in &found {
        let c = carried.get(&(a, b)).copied().unwrap_or_default();
        let (first, lag) = if c.count > 0 {
            let a_led = 2 * c.led_by_first >= c.count;
            (a_led, c.lag_sum / c.count as f64)
        } else {
            let l = cascades.lead(a, b).mean_s;
            (l >= 0.0, l.abs())
        };
        let (src, dst) = if first { (a, b) } else { (b, a) };
        all_edges.push(GraphEdge {
            source: graph.nodes[src].clone(),
            target: graph.nodes[dst].clone(),
            weight: posterior,
            support: c.count,
            lag_s: lag.abs(),
            basis: if c.count > 0 {
                CARRIED.to_string()
            } else {
                let place = match (&nearness, distances()[a][b]) {
                    (Some(_), Some(d)) if shift(a, b).abs() >= 0.5 => format!(
                        ", and they fly {d:.1} m apart, {} for a linked pair here",
                        if shift(a, b) > 0.0 { "near" } else { "far" }
                    ),
                    _ => String::new(),
                };
                format!(
                    "inferred: the timing of every manoeuvre fits it better with it than \
                     without{place}"
                )
            },
        });
    }
    let mut edges: Vec<GraphEdge> = all_edges
        .iter()
        .filter(|e| e.weight >= 0.5)
        .cloned()
        .collect();
    // The distance prior of a closing link, learned over the pairs the search weighed, once
    // and only if some reading is a path to close (it weighs every pair).
    let closing_prior = std::cell::OnceCell::new();
    let learned = || {
        closing_prior
            .get_or_init(|| distance_prior(&cascades, &links, distances()))
            .as_ref()
    };
    let closure = |edges: &[GraphEdge]| {
        path_closure(
            edges, &index, graph, episodes, &cascades, &learned, &distances,
        )
    };
    let main = closure(&edges);
    let readings = readings(&all_edges, &closure);
    if let Some(c) = main {
        graph.notes.push(c.note);
        graph.ring_closure = Some(c.ring);
        edges.extend(c.edge);
    }
    graph.readings = readings;
    graph.edges = edges;
    Ok(())
}

/// Most of a graph's doubtful links weighed both ways for the verdict: `2^MAX_DOUBTFUL`
/// readings of the graph.
const MAX_DOUBTFUL: usize = 4;

/// A link is doubtful when its posterior is at least this far from 0 and from 1: a reading
/// without it (or with it) is at least this likely.
const DOUBT: f64 = 0.1;

/// The readings of a graph whose links `all` carry their posteriors as weights, over its
/// doubtful links (the [`MAX_DOUBTFUL`] nearest even odds, each [`DOUBT`] or more from
/// certain): every choice of those links, its probability (the links taken as independent),
/// its links with the others as the graph keeps them, and, where it is a path, its closing
/// link. None when no link is doubtful.
fn readings(
    all: &[GraphEdge],
    closure: &dyn Fn(&[GraphEdge]) -> Option<PathClosure>,
) -> Vec<crate::graph::Reading> {
    let mut doubtful: Vec<usize> = (0..all.len())
        .filter(|&i| all[i].weight.min(1.0 - all[i].weight) >= DOUBT)
        .collect();
    doubtful.sort_by(|&i, &j| {
        (all[i].weight - 0.5)
            .abs()
            .total_cmp(&(all[j].weight - 0.5).abs())
            .then(i.cmp(&j))
    });
    doubtful.truncate(MAX_DOUBTFUL);
    if doubtful.is_empty() {
        return Vec::new();
    }
    (0..1usize << doubtful.len())
        .map(|mask| {
            let on = |k: usize| mask >> k & 1 == 1;
            let share = doubtful
                .iter()
                .enumerate()
                .map(|(k, &i)| {
                    if on(k) {
                        all[i].weight
                    } else {
                        1.0 - all[i].weight
                    }
                })
                .product();
            let mut edges: Vec<GraphEdge> = all
                .iter()
                .enumerate()
                .filter(|(i, e)| match doubtful.iter().position(|d| d == i) {
                    Some(k) => on(k),
                    None => e.weight >= 0.5,
                })
                .map(|(_, e)| e.clone())
                .collect();
            let mut ring_closure = None;
            if let Some(c) = closure(&edges) {
                ring_closure = Some(c.ring);
                edges.extend(c.edge);
            }
            crate::graph::Reading {
                share,
                edges,
                ring_closure,
            }
        })
        .collect()
}

/// A path's closing link as [`path_closure`] decides it.
struct PathClosure {
    /// The ring's probability against the line.
    ring: f64,
    /// The closing link, where the ring is likelier than not.
    edge: Option<GraphEdge>,
    /// Why, in words.
    note: String,
}

/// Where `edges` form a path over the drones they touch, its closing link
/// ([`ring_closure`]), with `learned` the distance prior of a link ([`crate::spatial`]).
fn path_closure<'a>(
    edges: &[GraphEdge],
    index: &HashMap<&str, usize>,
    graph: &CommGraph,
    episodes: &[Episode],
    cascades: &Cascades,
    learned: &dyn Fn() -> Option<&'a DistancePrior>,
    distances: &dyn Fn() -> &'a Vec<Vec<Option<f64>>>,
) -> Option<PathClosure> {
    let kept: Vec<(usize, usize)> = edges
        .iter()
        .filter_map(|e| {
            Some((
                *index.get(e.source.as_str())?,
                *index.get(e.target.as_str())?,
            ))
        })
        .collect();
    // Over the drones that took part: a path over all of them may close into a ring.
    let mut active: Vec<usize> = kept.iter().flat_map(|&(a, b)| [a, b]).collect();
    active.sort_unstable();
    active.dedup();
    let local: HashMap<usize, usize> = active.iter().enumerate().map(|(i, &v)| (v, i)).collect();
    let local_links: Vec<(usize, usize)> = kept.iter().map(|(a, b)| (local[a], local[b])).collect();
    // Only a path has a closing link: nothing to build the drones' cascade for otherwise.
    path_ends(active.len(), &local_links)?;
    let mut sub = Cascades::new(
        episodes,
        &active
            .iter()
            .map(|&v| graph.nodes[v].clone())
            .collect::<Vec<_>>(),
        graph.model,
    )
    .missed_at_latest();
    // As in the search: a turn the detector missed explains its followers, so a closing link
    // is not credited with turns whose parent went unseen.
    sub.impute_missed(&local_links);
    // Whether the closing pair flies as near as linked pairs do, where links follow distance.
    let spatial = |a: usize, b: usize| match (learned(), distances()[active[a]][active[b]]) {
        (Some(p), Some(d)) => p.log_ratio(d),
        _ => 0.0,
    };
    let c = ring_closure(&sub, active.len(), &local_links, &spatial)?;
    let (a, b) = (active[c.ends.0], active[c.ends.1]);
    let (na, nb) = (graph.nodes[a].clone(), graph.nodes[b].clone());
    let lead = cascades.lead(a, b);
    let together = lead.together;
    let (src, dst) = if lead.mean_s >= 0.0 {
        (&na, &nb)
    } else {
        (&nb, &na)
    };
    let timing = if c.survival_ll > -1.0 {
        format!(
            "{na} and {nb}, the ends of the chain, turn together ({:.2} s apart on average over \
             {together} manoeuvres), as a ring's two farthest drones do from any leader and a \
             line's ends only from its middle drone",
            lead.apart_s
        )
    } else {
        format!(
            "{na} and {nb}, the ends of the chain, do not turn together: a link between them \
             would have arrived before they turned (log-likelihood {:.1})",
            c.survival_ll
        )
    };
    let place = match distances()[a][b] {
        Some(d) if c.spatial_ll.abs() >= 0.5 => format!(
            "; they fly {d:.1} m apart, {} for a linked pair here (the distance weighs {:.1}:1 {} the link)",
            if c.spatial_ll > 0.0 { "near" } else { "far" },
            c.spatial_ll.abs().exp(),
            if c.spatial_ll > 0.0 { "for" } else { "against" },
        ),
        _ => String::new(),
    };
    let why = format!("{timing}{place}");
    Some(PathClosure {
        ring: c.ring,
        edge: (c.ring >= 0.5).then(|| GraphEdge {
            source: src.clone(),
            target: dst.clone(),
            weight: c.ring,
            support: 0,
            lag_s: lead.apart_s,
            basis: format!("{CLOSURE_BASIS}: {why}"),
        }),
        note: format!(
            "ring {:.2}, line {:.2}: the closing link {na}–{nb} never carries a manoeuvre \
             first; {why}",
            c.ring,
            1.0 - c.ring
        ),
    })
}

/// Classifies a graph over the drones that took part in the episodes, with the caveats of
/// [`notes_on`] applied to the confidence. Where the graph has doubtful links, each template's
/// score is its expectation over the graph's readings ([`CommGraph::readings`]): a link at
/// posterior 0.6 is a link in six readings of ten, not a link for sure.
fn verdict_of(graph: &CommGraph, episodes: &[Episode], params: &Params) -> Verdict {
    verdict_over(graph, &graph.readings, episodes, params)
}

/// [`verdict_of`] over the given readings of the graph's doubtful links (none: the graph as
/// kept).
fn verdict_over(
    graph: &CommGraph,
    readings: &[crate::graph::Reading],
    episodes: &[Episode],
    params: &Params,
) -> Verdict {
    let mut active: Vec<&str> = episodes
        .iter()
        .filter(|e| e.is_cascade())
        .flat_map(|e| e.turns.iter().map(|t| t.drone.as_str()))
        .collect();
    active.sort_unstable();
    active.dedup();
    let index: HashMap<&str, usize> = active.iter().enumerate().map(|(i, d)| (*d, i)).collect();
    let useful = useful_episodes(episodes);
    let hiding = leader_hiding_links(episodes, graph).is_some();
    let classified = |edges: &[GraphEdge], ring_closure: Option<f64>| {
        let links: Vec<(usize, usize, f64)> = edges
            .iter()
            .filter_map(|e| {
                Some((
                    *index.get(e.source.as_str())?,
                    *index.get(e.target.as_str())?,
                    e.weight,
                ))
            })
            .collect();
        // Links that never carried a manoeuvre first are unseen, so a mesh shows less of its
        // redundancy, and a link the likelihood keeps for sure is then a mesh's more often than
        // a mistake; a doubtful link is as often a tree's uncle, and a path that may close into
        // a ring has one link beyond the tree that is the ring's: those keep the usual measure.
        let redundancy = if hiding && ring_closure.is_none() && readings.is_empty() {
            HIDDEN_MESH_REDUNDANCY
        } else {
            MESH_REDUNDANCY
        };
        let mut verdict = classify_expecting(active.len(), &links, useful, params.tau, redundancy);
        if let Some(p) = ring_closure {
            // A path that may close: the ring and the line share the one graph's score, in
            // the proportion the closing link's evidence gives.
            let both = [Topology::Ring, Topology::Line]
                .iter()
                .filter_map(|t| verdict.scores.get(t).copied())
                .fold(0.0, f64::max);
            verdict.scores.insert(Topology::Ring, both * p);
            verdict.scores.insert(Topology::Line, both * (1.0 - p));
        }
        verdict
    };
    let mut verdict = classified(&graph.edges, graph.ring_closure);
    if !readings.is_empty() {
        // Doubtful links: each template's score over the readings, weighed by how likely each
        // reading is.
        verdict.scores.values_mut().for_each(|s| *s = 0.0);
        for r in readings {
            let v = classified(&r.edges, r.ring_closure);
            for (t, s) in v.scores {
                *verdict.scores.entry(t).or_default() += r.share * s;
            }
        }
    }
    verdict.discount(&[], 1.0, params.tau);
    if graph.delay.mean_s < RESOLUTION_SDS * params.min_delay_sd_s {
        // Hops faster than turn times can be told apart: the order of turns is noise, and so is
        // any graph read from it (noise adds links, so it reads as a mesh). No template is
        // likelier than another.
        let prior = 1.0 / Topology::TEMPLATES.len() as f64;
        verdict.scores = Topology::TEMPLATES.iter().map(|&t| (t, prior)).collect();
        verdict.discount(&[], 1.0, params.tau);
        return verdict;
    }
    if hiding {
        // Every manoeuvre took the same paths: a link that was never first cannot be seen,
        // so a tree-like graph may be a mesh in disguise.
        verdict.discount(
            &[Topology::Star, Topology::Tree, Topology::Line],
            SINGLE_INITIATOR_DISCOUNT,
            params.tau,
        );
    }
    verdict
}

/// The waves of each episode (hops from the initiator along the attributed parents), the most
/// common signature and its share, and each drone's role by its most common wave: 0 central,
/// 1 frontline, beyond support.
fn pattern_and_roles(
    episodes: &[Episode],
    graph: &CommGraph,
) -> (Pattern, BTreeMap<String, String>) {
    let mut signatures: BTreeMap<Vec<usize>, usize> = BTreeMap::new();
    let mut waves_of: BTreeMap<String, BTreeMap<usize, usize>> = BTreeMap::new();
    let mut counted = 0;
    for (ep, attrs) in episodes.iter().zip(&graph.attributions) {
        if !ep.is_cascade() {
            continue;
        }
        counted += 1;
        let mut depth = vec![0usize; ep.turns.len()];
        for a in attrs.iter().skip(1) {
            // Parents come earlier in the episode, so their depth is known; a turn without a
            // likely parent counts as a first wave.
            depth[a.child] = a.parent.map_or(1, |p| depth[p] + 1);
        }
        let top = depth.iter().copied().max().unwrap_or(0);
        let mut sig = vec![0usize; top + 1];
        for (k, &d) in depth.iter().enumerate() {
            sig[d] += 1;
            *waves_of
                .entry(ep.turns[k].drone.clone())
                .or_default()
                .entry(d)
                .or_default() += 1;
        }
        sig.retain(|&c| c > 0);
        *signatures.entry(sig).or_default() += 1;
    }
    let (signature, count) = signatures
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then_with(|| b.0.cmp(&a.0)))
        .unwrap_or((Vec::new(), 0));
    let share = if counted > 0 {
        count as f64 / counted as f64
    } else {
        0.0
    };
    let roles = waves_of
        .into_iter()
        .map(|(d, waves)| {
            let wave = waves
                .into_iter()
                .max_by(|a, b| a.1.cmp(&b.1).then_with(|| b.0.cmp(&a.0)))
                .map_or(0, |w| w.0);
            let role = match wave {
                0 => "central",
                1 => "frontline",
                _ => "support",
            };
            (d, role.to_string())
        })
        .collect();
    (
        Pattern {
            signature,
            share,
            episodes: counted,
        },
        roles,
    )
}

#[allow(clippy::too_many_arguments)]
fn segments(
    episodes: &[Episode],
    graph: &CommGraph,
    verdict: &Verdict,
    drones: &[String],
    positions: &Positions<'_>,
    params: &Params,
    t0: f64,
    t1: f64,
    cancel: Cancel<'_>,
) -> Result<Vec<SegmentReport>, Cancelled> {
    // Every final segment was inferred as one side of a split during the search: keep them.
    // A cancelled split reads `unknown`; the search then ends at the next look at the flag.
    let mut inferred: HashMap<(usize, usize), (CommGraph, Verdict)> = HashMap::new();
    let mut classify_range = |r: std::ops::Range<usize>| -> Topology {
        match inferred.entry((r.start, r.end)) {
            std::collections::hash_map::Entry::Occupied(e) => e.get().1.topology,
            std::collections::hash_map::Entry::Vacant(e) => {
                match infer(&episodes[r], drones, positions, params, cancel) {
                    Ok(found) => e.insert(found).1.topology,
                    Err(Cancelled) => Topology::Unknown,
                }
            }
        }
    };
    let cuts = change_points(
        episodes,
        graph,
        params.segment_min_episodes,
        params.change_threshold,
        &mut classify_range,
    );
    cancel.check()?;
    if cuts.is_empty() {
        return Ok(vec![SegmentReport {
            start_s: t0,
            end_s: t1,
            topology: verdict.topology,
            confidence: verdict.confidence,
            edges: edges_of(graph),
        }]);
    }
    let mut bounds = vec![0];
    bounds.extend(&cuts);
    bounds.push(episodes.len());
    let mut out = Vec::new();
    for w in bounds.windows(2) {
        let (g, v) = match inferred.remove(&(w[0], w[1])) {
            Some(found) => found,
            None => infer(&episodes[w[0]..w[1]], drones, positions, params, cancel)?,
        };
        let start = if w[0] == 0 {
            t0
        } else {
            0.5 * (episodes[w[0] - 1].end_s() + episodes[w[0]].start_s())
        };
        let end = if w[1] == episodes.len() {
            t1
        } else {
            0.5 * (episodes[w[1] - 1].end_s() + episodes[w[1]].start_s())
        };
        out.push(SegmentReport {
            start_s: start,
            end_s: end,
            topology: v.topology,
            confidence: v.confidence,
            edges: edges_of(&g),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::turns::TurnEvent;

    fn edge(a: &str, b: &str, weight: f64) -> GraphEdge {
        GraphEdge {
            source: a.into(),
            target: b.into(),
            weight,
            support: 1,
            lag_s: 1.0,
            basis: CARRIED.into(),
        }
    }

    #[test]
    fn the_readings_choose_every_way_over_the_most_doubtful_links_and_sum_to_one() {
        // Certain, kept (0.97), and near certain absent (0.04) stay as they are; of the six
        // doubtful ones, the four nearest even odds are weighed both ways.
        let all = vec![
            edge("a", "b", 0.97),
            edge("a", "c", 0.04),
            edge("b", "c", 0.55),
            edge("b", "d", 0.35),
            edge("c", "d", 0.62),
            edge("c", "e", 0.45),
            edge("d", "e", 0.85),
            edge("d", "f", 0.12),
        ];
        let none = |_: &[GraphEdge]| None;
        let r = readings(&all, &none);
        assert_eq!(r.len(), 16);
        let total: f64 = r.iter().map(|x| x.share).sum();
        assert!((total - 1.0).abs() < 1e-9, "{total}");
        let has = |x: &crate::graph::Reading, a: &str, b: &str| {
            x.edges.iter().any(|e| e.source == a && e.target == b)
        };
        for x in &r {
            assert!(has(x, "a", "b") && !has(x, "a", "c"));
            // The two doubtful links furthest from even odds are taken as the graph keeps them.
            assert!(has(x, "d", "e") && !has(x, "d", "f"));
            assert!(x.ring_closure.is_none());
        }
        // The reading with all four doubtful links as the graph keeps them (the two likelier
        // than not in, the two less likely out) is the likeliest, at 0.55·0.65·0.62·0.55.
        let kept = r.iter().max_by(|x, y| x.share.total_cmp(&y.share)).unwrap();
        assert!(has(kept, "b", "c") && has(kept, "c", "d"));
        assert!(!has(kept, "b", "d") && !has(kept, "c", "e"));
        assert!(
            (kept.share - 0.55 * 0.65 * 0.62 * 0.55).abs() < 1e-9,
            "{}",
            kept.share
        );
        // Each doubtful link is in the readings with its own probability in all.
        let with = |a: &str, b: &str| {
            r.iter()
                .filter(|x| has(x, a, b))
                .map(|x| x.share)
                .sum::<f64>()
        };
        assert!((with("b", "d") - 0.35).abs() < 1e-9);
        assert!((with("c", "e") - 0.45).abs() < 1e-9);
        // No doubtful link: no readings, the graph as kept is the verdict's.
        assert!(readings(&all[..2], &none).is_empty());
    }

    /// Leader 0; drones 1, 2, 3 a hop out; 4, 5, 6 two hops out, each with a parent among the
    /// first three and, by `second`, links to others of them.
    fn same_hop_prior_of(second: &[(usize, usize)], base: f64) -> f64 {
        let mut links = vec![(0, 1), (0, 2), (0, 3), (1, 4), (2, 5), (3, 6)];
        links.extend_from_slice(second);
        let hops = [0, 1, 1, 1, 2, 2, 2].map(Some);
        same_hop_log_odds(&hops, &adjacency(7, &links), base).0
    }

    #[test]
    fn the_same_hop_prior_is_the_share_of_second_parents_among_the_pairs_one_hop_apart() {
        let base = (0.12f64 / 0.88).ln();
        let logit = |p: f64| (p / (1.0 - p)).ln();
        // Six pairs could be second parents (two for each drone two hops out).
        let expect =
            |k: f64| logit((k + 0.12 * SAME_HOP_PRIOR_PAIRS) / (6.0 + SAME_HOP_PRIOR_PAIRS));
        // None of them linked: below the cascade's prior.
        let none = same_hop_prior_of(&[], base);
        assert!((none - expect(0.0)).abs() < 1e-12, "{none}");
        assert!(none < base);
        // One linked in six: a sixth, above the prior's 0.12, still a link less likely than not.
        let one = same_hop_prior_of(&[(2, 4)], base);
        assert!((one - expect(1.0)).abs() < 1e-12, "{one}");
        assert!(base < one && one < 0.0);
        // Five of six: a dense mesh, whose same-hop pairs are likelier linked than not.
        let dense = same_hop_prior_of(&[(2, 4), (3, 4), (1, 5), (3, 5), (1, 6)], base);
        assert!((dense - expect(5.0)).abs() < 1e-12, "{dense}");
        assert!(dense > 0.0);
        // A leader and its first hop only: nothing learned, the cascade's prior stays.
        let hops = [0, 1, 1].map(Some);
        let (flat, linked, pairs) =
            same_hop_log_odds(&hops, &adjacency(3, &[(0, 1), (0, 2)]), base);
        assert_eq!((linked, pairs), (0, 0));
        assert!((flat - base).abs() < 1e-12, "{flat}");
    }

    /// A line of nine drones, 0–1–…–8, led from its middle drone 4, with per-hop delays
    /// uniform in [0.7, 1.3] s; drone `hidden`'s turn is left out of the episodes in `missed`.
    fn line_led_from_its_middle(hidden: usize, missed: &[usize]) -> (Vec<Episode>, Vec<String>) {
        let mut delay = crate::cascade::tests::delays(0x853c_49e6_748f_ea9b);
        let nodes: Vec<String> = (0..9).map(|i| i.to_string()).collect();
        let mut episodes = Vec::new();
        for e in 0..24 {
            let mut t = [20.0 * e as f64; 9];
            for k in (0..4).rev() {
                t[k] = t[k + 1] + delay();
            }
            for k in 5..9 {
                t[k] = t[k - 1] + delay();
            }
            let mut turns: Vec<TurnEvent> = (0..9)
                .filter(|&d| !(d == hidden && missed.contains(&e)))
                .map(|d| TurnEvent::seen(&nodes[d], t[d]))
                .collect();
            turns.sort_by(|a, b| a.t.total_cmp(&b.t));
            episodes.push(Episode { turns });
        }
        (episodes, nodes)
    }

    /// Drones hovering where `place` puts drone `k`, for 500 s.
    fn hovering(place: impl Fn(usize) -> [f64; 3]) -> Vec<Resampled> {
        (0..9)
            .map(|k| Resampled {
                id: k.to_string(),
                segments: vec![crate::resample::Segment {
                    start: 0,
                    dt_s: 1.0,
                    points: vec![place(k); 500],
                }],
            })
            .collect()
    }

    #[test]
    fn where_links_follow_distance_a_chain_whose_ends_meet_closes() {
        let (episodes, nodes) = line_led_from_its_middle(0, &[]);
        let closure = |tracks: &[Resampled]| {
            let (graph, _) = infer(
                &episodes,
                &nodes,
                &Positions::new(tracks),
                &Params::default(),
                Cancel::NEVER,
            )
            .unwrap();
            (
                graph.ring_closure.expect("the graph is a path"),
                graph.notes,
            )
        };
        let (unplaced, _) = closure(&[]);
        // The chain bent round a circle, its ends side by side.
        let circle = hovering(|k| {
            let a = std::f64::consts::TAU * k as f64 / 9.0;
            [3.0 * a.cos(), 3.0 * a.sin(), 1.0]
        });
        let (bent, notes) = closure(&circle);
        assert!(
            bent > unplaced + 0.02,
            "ring {bent:.3} bent, {unplaced:.3} unplaced"
        );
        assert!(
            notes.iter().any(|n| n.contains("near for a linked pair")),
            "{notes:?}"
        );
        // The chain along a row, its ends 8 m apart.
        let (straight, notes) = closure(&hovering(|k| [k as f64, 0.0, 1.0]));
        assert!(
            straight < unplaced - 0.02,
            "ring {straight:.3} in a row, {unplaced:.3} unplaced"
        );
        assert!(
            notes.iter().any(|n| n.contains("far for a linked pair")),
            "{notes:?}"
        );
    }

    #[test]
    fn a_missed_turn_is_no_evidence_for_a_closing_link() {
        let closure = |hidden: usize, missed: &[usize]| {
            let (episodes, nodes) = line_led_from_its_middle(hidden, missed);
            let (graph, _) = infer(
                &episodes,
                &nodes,
                &Positions::new(&[]),
                &Params::default(),
                Cancel::NEVER,
            )
            .unwrap();
            graph.ring_closure.expect("the graph is a path")
        };
        let seen = closure(0, &[]);
        let some = [1, 4, 7, 10, 13, 16, 19, 22];
        // With the end's parent missed, the end's turn is explained by the parent put in where
        // the flood says it must lie, not by the other end: the odds of the ring do not rise.
        let parent = closure(1, &some);
        assert!(
            parent <= seen + 0.05,
            "ring {parent:.3} with the parent missed, {seen:.3} seen"
        );
        // With the end itself missed, the time put in for it is no evidence against the link
        // either: the odds of the ring do not fall.
        let end = closure(0, &some);
        assert!(
            end >= seen - 0.05,
            "ring {end:.3} with the end missed, {seen:.3} seen"
        );
    }
}
