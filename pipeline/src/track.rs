//! Tracking: unlabeled 3D detections to labeled tracks.
//!
//! One constant-velocity Kalman filter per drone (the axes are independent under an isotropic
//! white-acceleration model, so each is a 2-state filter); detections are assigned to tracks each
//! frame by an optimal assignment (Hungarian method) on the squared Mahalanobis distance, gated at
//! `track_gate` (χ² with 3 degrees of freedom; 11.34 is its 99 % point); a track seen in the last
//! frame that finds no detection in its gate gets a second pass, at twice the gate, over the
//! detections no track took, before those start new tracks. The assignment is solved per connected
//! part of the gating graph, so a large swarm costs many small problems, not one big one. A new
//! track is tentative until it has `track_confirm_hits` hits; a confirmed track coasts on its
//! prediction through misses (its gate widens with its uncertainty) and keeps its identity when the
//! drone reappears; it is dropped after `track_coast_s` without a hit; while it coasts it moves
//! with the mean velocity of the tracks still seen, since a drone flies with its swarm, and its
//! uncertainty grows more slowly. Only confirmed tracks are output, with the detections they were
//! given (not the predictions).

use crate::link::{
    LinkSettings, OpenEncounter, exchange_tails, link, new_drone_cost, repair_encounters,
    repair_gaps,
};
use crate::params::Params;
use crate::tracks::{Detections, Track, TrackPoint, Tracks};

/// Speed assumed for a new track's unknown velocity (standard deviation), m/s.
const NEW_TRACK_SPEED_SD: f64 = 2.0;
/// Process noise of a coasting track that follows the swarm, relative to a seen one.
const COASTING_NOISE_RATIO: f64 = 0.03;
/// Coasting tracks follow the swarm's mean velocity when at least this many tracks are seen.
const SWARM_MIN_TRACKS: usize = 3;
/// A tentative track missing this many frames in a row is dropped.
const TENTATIVE_MISSES: usize = 2;
/// The gate of the second pass, for confirmed tracks seen in the last frame that found no detection
/// in their own gate, relative to `track_gate`: 11.34 (99 %) becomes 22.7 (99.995 %, 3 degrees of
/// freedom).
const SECOND_GATE_RATIO: f64 = 2.0;

/// One axis of a constant-velocity filter: position, velocity and their covariance.
#[derive(Debug, Clone, Copy)]
struct Axis {
    p: f64,
    v: f64,
    /// Covariance [[pp, pv], [pv, vv]].
    pp: f64,
    pv: f64,
    vv: f64,
}

impl Axis {
    fn new(z: f64, r: f64) -> Self {
        Axis {
            p: z,
            v: 0.0,
            pp: r,
            pv: 0.0,
            vv: NEW_TRACK_SPEED_SD * NEW_TRACK_SPEED_SD,
        }
    }

    /// Predicts `dt` seconds ahead under white acceleration of spectral density `q`.
    fn predict(&mut self, dt: f64, q: f64) {
        self.p += self.v * dt;
        let (pp, pv, vv) = (self.pp, self.pv, self.vv);
        self.pp = pp + 2.0 * dt * pv + dt * dt * vv + q * dt.powi(3) / 3.0;
        self.pv = pv + dt * vv + q * dt * dt / 2.0;
        self.vv = vv + q * dt;
    }

    /// Innovation and its variance for a measurement `z` of noise variance `r`.
    fn innovation(&self, z: f64, r: f64) -> (f64, f64) {
        (z - self.p, self.pp + r)
    }

    fn update(&mut self, z: f64, r: f64) {
        let (y, s) = self.innovation(z, r);
        let (kp, kv) = (self.pp / s, self.pv / s);
        self.p += kp * y;
        self.v += kv * y;
        let (pp, pv, vv) = (self.pp, self.pv, self.vv);
        self.pp = (1.0 - kp) * pp;
        self.pv = (1.0 - kp) * pv;
        self.vv = vv - kv * pv;
    }
}

#[derive(Debug)]
struct Filter {
    axes: [Axis; 3],
    t: f64,
    hits: usize,
    misses: usize,
    last_hit: f64,
    confirmed: Option<usize>,
    points: Vec<TrackPoint>,
}

impl Filter {
    /// Squared Mahalanobis distance and the negative log-likelihood cost of a detection: the
    /// cost adds ln |S|, so a coasting track, whose wide uncertainty makes every detection
    /// look close, does not steal a detection a confident track explains.
    fn distance2_and_cost(&self, z: &TrackPoint, r: f64) -> (f64, f64) {
        [z.x, z.y, z.z]
            .iter()
            .zip(&self.axes)
            .fold((0.0, 0.0), |(d2, cost), (&c, a)| {
                let (y, s) = a.innovation(c, r);
                (d2 + y * y / s, cost + y * y / s + s.ln())
            })
    }
}

/// Assigns rows to columns minimising the total cost (Hungarian method, O(n³)); `None` costs
/// are forbidden. Returns, per row, its column.
pub fn assign(cost: &[Vec<Option<f64>>]) -> Vec<Option<usize>> {
    let rows = cost.len();
    let cols = cost.first().map_or(0, Vec::len);
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    let n = rows.max(cols);
    let finite_max = cost
        .iter()
        .flatten()
        .flatten()
        .fold(0.0f64, |m, &c| m.max(c));
    let forbidden = (finite_max + 1.0) * (n as f64 + 1.0);
    let c = |i: usize, j: usize| -> f64 {
        if i < rows && j < cols {
            cost[i][j].unwrap_or(forbidden)
        } else {
            forbidden
        }
    };
    // Potentials and matching, 1-based as in the classic formulation.
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; n + 1]);
    let mut p = vec![0usize; n + 1];
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=n {
                if used[j] {
                    continue;
                }
                let cur = c(i0 - 1, j - 1) - u[i0] - v[j];
                if cur < minv[j] {
                    minv[j] = cur;
                    way[j] = j0;
                }
                if minv[j] < delta {
                    delta = minv[j];
                    j1 = j;
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; rows];
    for j in 1..=n {
        let i = p[j];
        if i >= 1 && i <= rows && j <= cols && cost[i - 1][j - 1].is_some() {
            out[i - 1] = Some(j - 1);
        }
    }
    out
}

/// What the tracker did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TrackerStats {
    /// Tracklets of the online tracker (confirmed tracks, ended where their drone was lost).
    pub tracklets: usize,
    /// Tracklets joined to an earlier one across a gap.
    pub joins: usize,
    /// Encounters at which two tracks were swapped back.
    pub swaps: usize,
    /// Gaps two tracks were unseen through together whose joins were crossed (the motion
    /// finds the crossed joins likelier by 55 to 1 or more; [`crate::link::repair_gaps`]).
    pub crossed: usize,
    /// Encounters the motion decided by little that the cascade's timing undid
    /// ([`crate::analysis::settle_encounters`]; 0 when only tracked).
    pub settled: usize,
    /// The most detections in one frame, reached in at least 1 % of the frames: the number of
    /// drones in view.
    pub in_view: usize,
    /// Tracks output.
    pub tracks: usize,
}

/// Tracks unlabeled detections (sorted by time, as [`Detections`] guarantees) into labeled
/// tracks named "1", "2", … in the order they first appear; tracks spanning less than
/// `track_min_s` are dropped. See [`track_detections`] for what the tracker did.
pub fn tracks_from_detections(detections: &Detections, params: &Params) -> Tracks {
    track_detections(detections, params).0
}

/// The drones seen within this of the first detection were there from the start, seconds.
const FIRST_MOMENTS_S: f64 = 1.0;
/// Smallest side of the box a swarm fills, metres: a flat swarm still has some height.
const SWARM_MIN_SIDE_M: f64 = 1.0;

/// The mean volume of the box the detections of one frame fill, each side at least
/// [`SWARM_MIN_SIDE_M`], m³.
fn swarm_volume(points: &[TrackPoint]) -> f64 {
    let frames: Vec<f64> = points
        .chunk_by(|a, b| a.t == b.t)
        .map(|f| {
            let side = |c: fn(&TrackPoint) -> f64| {
                let (lo, hi) = f
                    .iter()
                    .map(c)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(v), hi.max(v))
                    });
                (hi - lo).max(SWARM_MIN_SIDE_M)
            };
            side(|p| p.x) * side(|p| p.y) * side(|p| p.z)
        })
        .collect();
    frames.iter().sum::<f64>() / frames.len().max(1) as f64
}

/// The number of detections in one frame reached in at least 1 % of the frames.
fn in_view(points: &[TrackPoint]) -> usize {
    let mut counts: Vec<usize> = points
        .chunk_by(|a, b| a.t == b.t)
        .map(<[TrackPoint]>::len)
        .collect();
    counts.sort_unstable_by(|a, b| b.cmp(a));
    counts.get(counts.len() / 100).copied().unwrap_or(0)
}

/// [`tracks_from_detections`], and what the tracker did: the online tracker (Kalman filters
/// and an optimal assignment per frame) forms tracklets, [`crate::link`] joins them across
/// gaps and decides again where two drones passed too close to tell apart.
pub fn track_detections(detections: &Detections, params: &Params) -> (Tracks, TrackerStats) {
    let (tracks, stats, _) = track_with_open(detections, params);
    (tracks, stats)
}

/// [`track_detections`], with the encounters the motion decided by little, in time order,
/// for the cascade to settle ([`crate::analysis::settle_encounters`]).
pub fn track_with_open(
    detections: &Detections,
    params: &Params,
) -> (Tracks, TrackerStats, Vec<Encounter>) {
    let r = params.track_noise_m.powi(2);
    let q = params.track_accel_mps2.powi(2);
    let mut filters: Vec<Filter> = Vec::new();
    let mut confirmed = 0usize;
    let mut finished: Vec<(usize, Vec<TrackPoint>)> = Vec::new();
    let pts = &detections.points;
    let mut start = 0;
    while start < pts.len() {
        let t = pts[start].t;
        let end = start + pts[start..].iter().take_while(|p| p.t == t).count();
        let frame = &pts[start..end];
        start = end;
        // A drone flies with its swarm: a track that is coasting follows the mean velocity of
        // the confirmed tracks seen in the last frame, not its own last estimate.
        let seen: Vec<&Filter> = filters
            .iter()
            .filter(|f| f.confirmed.is_some() && f.misses == 0)
            .collect();
        let swarm_velocity = (seen.len() >= SWARM_MIN_TRACKS).then(|| {
            let k = seen.len() as f64;
            [0, 1, 2].map(|i| seen.iter().map(|f| f.axes[i].v).sum::<f64>() / k)
        });
        for f in &mut filters {
            if let (Some(v), true) = (swarm_velocity, f.misses > 0 && f.confirmed.is_some()) {
                for (a, vi) in f.axes.iter_mut().zip(v) {
                    a.v = vi;
                }
            }
            let dt = t - f.t;
            if dt > 0.0 {
                // Following the swarm, a coasting track drifts less than its own filter would.
                let q = if f.misses > 0 && swarm_velocity.is_some() {
                    q * COASTING_NOISE_RATIO
                } else {
                    q
                };
                for a in &mut f.axes {
                    a.predict(dt, q);
                }
                f.t = t;
            }
        }
        // Gated costs, then the assignment per connected part of the gating graph.
        let gated = |gate: f64, rows: &[bool], cols: &[bool]| {
            let cost: Vec<Vec<Option<f64>>> = filters
                .iter()
                .zip(rows)
                .map(|(f, &row)| {
                    frame
                        .iter()
                        .zip(cols)
                        .map(|(z, &col)| {
                            // Pairs left out of this pass cost nothing to skip.
                            (row && col)
                                .then(|| f.distance2_and_cost(z, r))
                                .and_then(|(d2, cost)| (d2 <= gate).then_some(cost))
                        })
                        .collect()
                })
                .collect();
            assign_by_parts(&cost, frame.len())
        };
        let mut matched = gated(
            params.track_gate,
            &vec![true; filters.len()],
            &vec![true; frame.len()],
        );
        let mut taken = vec![false; frame.len()];
        for j in matched.iter().flatten() {
            taken[*j] = true;
        }
        // A confirmed drone's detection a little outside its gate is still its own likelier
        // than a new drone's: the confirmed tracks seen in the last frame that found nothing
        // get a second pass over the detections left over with a wider gate, before any of
        // those starts a track. (At 99 % a gate misses one detection in a hundred; a new track
        // started on it would compete with its own drone's track, the two taking turns at the
        // drone.) A track already coasting gets none: its drone is hidden, and a detection
        // outside its gate, which has widened, is more likely another drone coming back.
        let missed: Vec<bool> = matched
            .iter()
            .zip(&filters)
            .map(|(m, f)| m.is_none() && f.confirmed.is_some() && f.misses == 0)
            .collect();
        let free: Vec<bool> = taken.iter().map(|t| !t).collect();
        if missed.contains(&true) && free.contains(&true) {
            let second = gated(SECOND_GATE_RATIO * params.track_gate, &missed, &free);
            for (i, m) in second.into_iter().enumerate() {
                if let Some(j) = m {
                    matched[i] = Some(j);
                    taken[j] = true;
                }
            }
        }
        for (i, m) in matched.iter().enumerate() {
            let f = &mut filters[i];
            match m {
                Some(j) => {
                    let z = frame[*j];
                    for (a, c) in f.axes.iter_mut().zip([z.x, z.y, z.z]) {
                        a.update(c, r);
                    }
                    f.hits += 1;
                    f.misses = 0;
                    f.last_hit = t;
                    f.points.push(z);
                    if f.confirmed.is_none() && f.hits >= params.track_confirm_hits {
                        confirmed += 1;
                        f.confirmed = Some(confirmed);
                    }
                }
                None => f.misses += 1,
            }
        }
        let (keep, dropped): (Vec<Filter>, Vec<Filter>) =
            filters.into_iter().partition(|f| match f.confirmed {
                Some(_) => t - f.last_hit <= params.track_coast_s,
                None => f.misses < TENTATIVE_MISSES,
            });
        filters = keep;
        finished.extend(
            dropped
                .into_iter()
                .filter_map(|f| f.confirmed.map(|id| (id, f.points))),
        );
        for (j, z) in frame.iter().enumerate() {
            if !taken[j] {
                filters.push(Filter {
                    axes: [Axis::new(z.x, r), Axis::new(z.y, r), Axis::new(z.z, r)],
                    t,
                    hits: 1,
                    misses: 0,
                    last_hit: t,
                    confirmed: None,
                    points: vec![*z],
                });
                if params.track_confirm_hits <= 1 {
                    confirmed += 1;
                    if let Some(f) = filters.last_mut() {
                        f.confirmed = Some(confirmed);
                    }
                }
            }
        }
    }
    finished.extend(
        filters
            .into_iter()
            .filter_map(|f| f.confirmed.map(|id| (id, f.points))),
    );
    finished.sort_by_key(|(id, _)| *id);
    let tracklets: Vec<Vec<TrackPoint>> = finished.into_iter().map(|(_, p)| p).collect();
    let seen = in_view(pts);
    let settings = LinkSettings {
        max_gap_s: params.track_max_gap_s,
        gate: params.track_link_gate,
        drift_m: params.track_drift_m,
        noise_m: params.track_noise_m,
        new_cost: {
            // The drones in view in the first moments, and the tracklets that start later.
            let t0 = pts.first().map_or(0.0, |p| p.t);
            let early = &pts[..pts.partition_point(|p| p.t <= t0 + FIRST_MOMENTS_S)];
            let at_start = early
                .chunk_by(|a, b| a.t == b.t)
                .map(<[TrackPoint]>::len)
                .max()
                .unwrap_or(0);
            let later_starts = tracklets
                .iter()
                .filter(|t| t.first().is_some_and(|p| p.t > t0 + FIRST_MOMENTS_S))
                .count();
            new_drone_cost(
                swarm_volume(pts),
                seen.saturating_sub(at_start),
                later_starts,
            )
        },
    };
    let chains = link(&tracklets, &settings);
    let joins = tracklets.len() - chains.len();
    let mut identities: Vec<Vec<TrackPoint>> = chains
        .into_iter()
        .map(|chain| {
            chain
                .into_iter()
                .flat_map(|k| tracklets[k].iter().copied())
                .collect()
        })
        .collect();
    // Two detections closer than this can each fall within the other's gate.
    let ambiguous_m = params.track_noise_m * (2.0 * params.track_gate).sqrt();
    let (swaps, mut open) = repair_encounters(&mut identities, ambiguous_m, &settings);
    let (crossed, gaps_open) = repair_gaps(&mut identities, &settings);
    open.extend(gaps_open);
    let mut order: Vec<usize> = (0..identities.len()).collect();
    let first = |p: &[TrackPoint]| p.first().map_or(0.0, |f| f.t);
    order.sort_by(|&a, &b| first(&identities[a]).total_cmp(&first(&identities[b])));
    // A track shorter than the minimum is a ghost of blobs merging and splitting, not a drone.
    let span = |p: &[TrackPoint]| p.last().map_or(0.0, |l| l.t) - first(p);
    order.retain(|&k| span(&identities[k]) >= params.track_min_s);
    let mut name: Vec<Option<String>> = vec![None; identities.len()];
    for (rank, &k) in order.iter().enumerate() {
        name[k] = Some((rank + 1).to_string());
    }
    let open = open
        .into_iter()
        .filter_map(|e| {
            Some(Encounter {
                a: name[e.a].clone()?,
                b: name[e.b].clone()?,
                t: e.t,
                against: e.against,
            })
        })
        .collect();
    let tracks = Tracks {
        tracks: order
            .iter()
            .map(|&k| Track {
                id: name[k].clone().unwrap_or_default(),
                points: std::mem::take(&mut identities[k]),
            })
            .collect(),
    };
    let stats = TrackerStats {
        tracklets: tracklets.len(),
        joins,
        swaps,
        crossed,
        settled: 0,
        in_view: seen,
        tracks: tracks.tracks.len(),
    };
    (tracks, stats, open)
}

/// An encounter of two output tracks, by id, that the motion decided by little (see
/// [`OpenEncounter`]): tracks `a` and `b` after `t` may as well be exchanged.
pub type Encounter = OpenEncounter<String>;

/// Tracks `a` and `b` exchange their points after `t` (nothing, unless both are there).
pub fn exchange_after(tracks: &mut Tracks, a: &str, b: &str, t: f64) {
    let (Some(i), Some(j)) = (
        tracks.tracks.iter().position(|x| x.id == a),
        tracks.tracks.iter().position(|x| x.id == b),
    ) else {
        return;
    };
    if let Ok([x, y]) = tracks.tracks.get_disjoint_mut([i, j]) {
        exchange_tails(&mut x.points, &mut y.points, t);
    }
}

/// The assignment of [`assign`], solved separately on each connected part of the gating
/// graph (rows and columns linked by a finite cost).
fn assign_by_parts(cost: &[Vec<Option<f64>>], cols: usize) -> Vec<Option<usize>> {
    let edges: Vec<(usize, usize, f64)> = cost
        .iter()
        .enumerate()
        .flat_map(|(r, row)| {
            row.iter()
                .enumerate()
                .filter_map(move |(c, v)| v.map(|v| (r, c, v)))
        })
        .collect();
    assign_sparse(cost.len(), cols, &edges)
}

/// The assignment of [`assign`] for `rows` × `cols` with only the pairs of `edges` (row,
/// column, cost) allowed, solved on each connected part of those pairs on its own, so that a
/// large sparse problem costs many small dense ones. Returns, per row, its column.
pub fn assign_sparse(
    rows: usize,
    cols: usize,
    edges: &[(usize, usize, f64)],
) -> Vec<Option<usize>> {
    // Union-find over rows (0..rows) and columns (rows..rows + cols).
    let mut parent: Vec<usize> = (0..rows + cols).collect();
    fn root(parent: &mut [usize], mut k: usize) -> usize {
        while parent[k] != k {
            parent[k] = parent[parent[k]];
            k = parent[k];
        }
        k
    }
    for &(r, c, _) in edges {
        let (a, b) = (root(&mut parent, r), root(&mut parent, rows + c));
        if a != b {
            parent[a] = b;
        }
    }
    /// The rows, columns and edges (indices into `edges`) of one part.
    #[derive(Default)]
    struct Part(Vec<usize>, Vec<usize>, Vec<usize>);
    let mut parts: std::collections::BTreeMap<usize, Part> = std::collections::BTreeMap::new();
    for (k, &(r, _, _)) in edges.iter().enumerate() {
        let key = root(&mut parent, r);
        parts.entry(key).or_default().2.push(k);
    }
    for r in 0..rows {
        let key = root(&mut parent, r);
        if let Some(part) = parts.get_mut(&key) {
            part.0.push(r);
        }
    }
    for c in 0..cols {
        let key = root(&mut parent, rows + c);
        if let Some(part) = parts.get_mut(&key) {
            part.1.push(c);
        }
    }
    let mut out = vec![None; rows];
    for Part(part_rows, part_cols, part_edges) in parts.values() {
        let mut sub = vec![vec![None; part_cols.len()]; part_rows.len()];
        for &k in part_edges {
            let (r, c, v) = edges[k];
            let (Ok(i), Ok(j)) = (part_rows.binary_search(&r), part_cols.binary_search(&c)) else {
                continue;
            };
            sub[i][j] = Some(sub[i][j].map_or(v, |old: f64| old.min(v)));
        }
        for (i, m) in assign(&sub).into_iter().enumerate() {
            out[part_rows[i]] = m.map(|j| part_cols[j]);
        }
    }
    out
}

/// Labeled tracks from a track stream: as given when it carries ids, from the tracker when not.
pub fn tracks_from_input(input: crate::tracks::TrackInput, params: &Params) -> Tracks {
    match input {
        crate::tracks::TrackInput::Labeled(t) => t,
        crate::tracks::TrackInput::Unlabeled(d) => tracks_from_detections(&d, params),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_assignment_is_optimal_and_respects_forbidden_pairs() {
        let cost = vec![
            vec![Some(4.0), Some(1.0), Some(3.0)],
            vec![Some(2.0), Some(0.0), Some(5.0)],
            vec![Some(3.0), Some(2.0), Some(2.0)],
        ];
        assert_eq!(assign(&cost), [Some(1), Some(0), Some(2)]);
        let cost = vec![
            vec![Some(1.0), None],
            vec![None, None],
            vec![Some(0.5), Some(9.0)],
        ];
        let a = assign(&cost);
        assert_eq!(a[1], None);
        assert_eq!((a[0], a[2]), (Some(0), Some(1)));
        assert_eq!(assign(&[]), Vec::<Option<usize>>::new());
    }

    fn detections(
        tracks: &[(f64, f64)],
        frames: usize,
        hide: impl Fn(usize, usize) -> bool,
    ) -> Detections {
        // Drone k flies along x at speed vx from y = y0, sampled at 10 Hz.
        let mut points = Vec::new();
        for f in 0..frames {
            let t = f as f64 * 0.1;
            for (k, &(y0, vx)) in tracks.iter().enumerate() {
                if !hide(f, k) {
                    points.push(TrackPoint {
                        t,
                        x: vx * t,
                        y: y0,
                        z: 1.0,
                    });
                }
            }
        }
        Detections { points }
    }

    #[test]
    fn parallel_drones_keep_their_identities_through_a_gap() {
        // Three drones 0.7 m apart; the middle one is hidden for 2 s.
        let d = detections(&[(0.0, 0.5), (0.7, 0.5), (1.4, 0.5)], 100, |f, k| {
            k == 1 && (40..60).contains(&f)
        });
        let t = tracks_from_detections(&d, &Params::default());
        assert_eq!(
            t.tracks.len(),
            3,
            "{:?}",
            t.tracks.iter().map(|t| t.points.len()).collect::<Vec<_>>()
        );
        for tr in &t.tracks {
            let y = tr.points[0].y;
            assert!(
                tr.points.iter().all(|p| p.y == y),
                "track {} switched drones",
                tr.id
            );
        }
        let middle = t.tracks.iter().find(|t| t.points[0].y == 0.7).unwrap();
        assert_eq!(middle.points.len(), 80, "one track across the gap");
    }

    #[test]
    fn crossing_drones_are_told_apart_by_their_velocity() {
        // Two drones crossing at the origin at right angles.
        let mut points = Vec::new();
        for f in 0..60 {
            let t = f as f64 * 0.1;
            let s = t - 3.0;
            points.push(TrackPoint {
                t,
                x: s * 0.5,
                y: 0.0,
                z: 1.0,
            });
            points.push(TrackPoint {
                t,
                x: 0.0,
                y: s * 0.5,
                z: 1.0,
            });
        }
        let t = tracks_from_detections(&Detections { points }, &Params::default());
        assert_eq!(t.tracks.len(), 2);
        for tr in &t.tracks {
            let along_x = tr.points[0].y == 0.0;
            assert!(
                tr.points
                    .iter()
                    .all(|p| if along_x { p.y == 0.0 } else { p.x == 0.0 }),
                "track {} switched",
                tr.id
            );
        }
    }

    #[test]
    fn a_ghost_shorter_than_track_min_s_is_dropped_and_names_stay_dense() {
        // A drone seen for 10 s; a ghost 3 m away for 1 s (10 frames), confirmed first.
        let mut points = Vec::new();
        for f in 0..100 {
            let t = f as f64 * 0.1;
            if (0..10).contains(&f) {
                points.push(TrackPoint {
                    t,
                    x: 3.0,
                    y: 3.0,
                    z: 1.0,
                });
            }
            points.push(TrackPoint {
                t,
                x: 0.05 * t,
                y: 0.0,
                z: 1.0,
            });
        }
        let d = Detections { points };
        let t = tracks_from_detections(&d, &Params::default());
        assert_eq!(t.tracks.len(), 1);
        assert_eq!(t.tracks[0].id, "1");
        assert_eq!(t.tracks[0].points.len(), 100);
        let keep_all = Params {
            track_min_s: 0.0,
            ..Params::default()
        };
        assert_eq!(tracks_from_detections(&d, &keep_all).tracks.len(), 2);
    }

    #[test]
    fn a_single_stray_detection_makes_no_track() {
        let mut d = detections(&[(0.0, 0.5)], 30, |_, _| false);
        d.points.push(TrackPoint {
            t: 1.05,
            x: 9.0,
            y: 9.0,
            z: 9.0,
        });
        d.points.sort_by(|a, b| a.t.total_cmp(&b.t));
        assert_eq!(
            tracks_from_detections(&d, &Params::default()).tracks.len(),
            1
        );
    }

    /// Detections at 30 Hz for `secs` of drones flying `paths`, drone k unseen where
    /// `hidden(k, t)`; each with a little noise (1 cm) so that no two are ever equal.
    fn flight(
        paths: &[&dyn Fn(f64) -> [f64; 3]],
        secs: f64,
        hidden: &dyn Fn(usize, f64) -> bool,
    ) -> Detections {
        let mut points = Vec::new();
        let mut k = 0u64;
        let mut jitter = || {
            // A small deterministic sequence in [-0.01, 0.01].
            k = k
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((k >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
        };
        for f in 0..(secs * 30.0) as usize {
            let t = f as f64 / 30.0;
            for (d, path) in paths.iter().enumerate() {
                if !hidden(d, t) {
                    let p = path(t);
                    points.push(TrackPoint {
                        t,
                        x: p[0] + jitter(),
                        y: p[1] + jitter(),
                        z: p[2] + jitter(),
                    });
                }
            }
        }
        Detections { points }
    }

    /// For each track, the drones of `paths` its points were nearest to (one per track when
    /// no identity was switched).
    fn owners(tracks: &Tracks, paths: &[&dyn Fn(f64) -> [f64; 3]]) -> Vec<Vec<usize>> {
        tracks
            .tracks
            .iter()
            .map(|tr| {
                let mut own: Vec<usize> = tr
                    .points
                    .iter()
                    .map(|p| {
                        let d = |k: usize| {
                            let q = paths[k](p.t);
                            (q[0] - p.x).powi(2) + (q[1] - p.y).powi(2) + (q[2] - p.z).powi(2)
                        };
                        (0..paths.len())
                            .min_by(|&a, &b| d(a).total_cmp(&d(b)))
                            .unwrap_or(0)
                    })
                    .collect();
                own.dedup();
                own
            })
            .collect()
    }

    #[test]
    fn a_drone_hidden_for_6_s_while_two_others_cross_where_it_vanished_keeps_its_id() {
        // Drone 0 flies along x at 0.5 m/s and is hidden from 4 s to 10 s, vanishing at
        // (2, 0). Drones 1 and 2 fly across that point from either side at 5 s and 7 s.
        let hidden_one = |t: f64| [0.5 * t, 0.0, 1.0];
        let cross_a = |t: f64| [2.0 + 0.4 * (t - 5.0), -0.4 * (t - 5.0), 1.0];
        let cross_b = |t: f64| [2.0 - 0.3 * (t - 7.0), -0.3 * (t - 7.0), 1.0];
        let paths: [&dyn Fn(f64) -> [f64; 3]; 3] = [&hidden_one, &cross_a, &cross_b];
        let d = flight(&paths, 16.0, &|k, t| k == 0 && (4.0..10.0).contains(&t));
        let t = tracks_from_detections(&d, &Params::default());
        assert_eq!(owners(&t, &paths), [vec![0], vec![1], vec![2]]);
        assert!(
            t.tracks[0].points.iter().any(|p| p.t < 4.0)
                && t.tracks[0].points.iter().any(|p| p.t > 10.0),
            "one track across the gap"
        );
        // Without the join across gaps, the drone comes back as a new track.
        let no_joins = Params {
            track_max_gap_s: 0.0,
            ..Params::default()
        };
        assert_eq!(tracks_from_detections(&d, &no_joins).tracks.len(), 4);
    }

    #[test]
    fn two_drones_that_swap_places_while_hidden_are_told_apart_by_their_motion() {
        // Drones 0 and 1 fly along x 1 m apart; from 4 s to 8 s each moves across to the
        // other's line at 0.25 m/s, hidden from 5 s to 9 s. Where they reappear, drone 0 is
        // where drone 1 was: only their motion when they were lost tells them apart. A third
        // drone flies on, seen throughout.
        let lateral = |t: f64| 0.25 * (t.clamp(4.0, 8.0) - 4.0);
        let first = move |t: f64| [0.5 * t, lateral(t), 1.0];
        let second = move |t: f64| [0.5 * t, 1.0 - lateral(t), 1.0];
        let third = |t: f64| [0.5 * t, 3.0, 1.0];
        let paths: [&dyn Fn(f64) -> [f64; 3]; 3] = [&first, &second, &third];
        let d = flight(&paths, 14.0, &|k, t| k < 2 && (5.0..9.0).contains(&t));
        let t = tracks_from_detections(&d, &Params::default());
        let mut own = owners(&t, &paths);
        own.sort();
        assert_eq!(own, [vec![0], vec![1], vec![2]]);
    }

    #[test]
    fn a_drone_that_leaves_for_good_is_not_glued_to_another() {
        // Drone 0 is lost for good at 5 s; drone 1, 1 m beside it, is hidden from 5.5 s to
        // 8 s: its reappearance is its own, not the lost drone's. Drone 2 comes in at 9 s,
        // 1.1 m beside where the lost one would be: within the gate of a join, but a new
        // drone explains it better than a lost one that strayed that far.
        let leaves = |t: f64| [0.5 * t, 0.0, 1.0];
        let stays = |t: f64| [0.5 * t, 1.0, 1.0];
        let comes = |t: f64| [0.5 * t, -1.1, 1.0];
        let paths: [&dyn Fn(f64) -> [f64; 3]; 3] = [&leaves, &stays, &comes];
        let d = flight(&paths, 14.0, &|k, t| {
            (k == 0 && t >= 5.0) || (k == 1 && (5.5..8.0).contains(&t)) || (k == 2 && t < 9.0)
        });
        let t = tracks_from_detections(&d, &Params::default());
        assert_eq!(owners(&t, &paths), [vec![0], vec![1], vec![2]]);
        let end_of_lost = t.tracks[0].points.last().map_or(0.0, |p| p.t);
        assert!(end_of_lost < 5.0, "{end_of_lost}");
    }

    #[test]
    fn a_detection_just_outside_its_gate_is_its_drones_not_a_new_track() {
        // Two drones 1 m apart with 1 cm noise; every 2 s, for two frames, drone 0's
        // detection is off by 25 cm across its path: outside the 99 % gate of its track (about
        // 20 cm at the default noise of 5 cm), inside the wider one of the second pass (29 cm).
        let off = |t: f64| {
            let f = (t * 30.0).round() as usize;
            if f % 60 < 2 && f > 30 { 0.25 } else { 0.0 }
        };
        let first = move |t: f64| [0.5 * t, off(t), 1.0];
        let second = |t: f64| [0.5 * t, 1.0, 1.0];
        let paths: [&dyn Fn(f64) -> [f64; 3]; 2] = [&first, &second];
        let d = flight(&paths, 20.0, &|_, _| false);
        let t = tracks_from_detections(&d, &Params::default());
        assert_eq!(owners(&t, &paths), [vec![0], vec![1]]);
        assert_eq!(
            t.tracks[0].points.len(),
            600,
            "every detection on drone 0's track"
        );
    }
}
