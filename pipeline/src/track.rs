//! Tracking: unlabeled 3D detections to labeled tracks.
//!
//! One constant-velocity Kalman filter per drone (the axes are independent under an isotropic
//! white-acceleration model, so each is a 2-state filter); detections are assigned to tracks
//! each frame by an optimal assignment (Hungarian method) on the squared Mahalanobis distance,
//! gated at `track_gate` (χ² with 3 degrees of freedom; 11.34 is its 99 % point). The
//! assignment is solved per connected part of the gating graph, so a large swarm costs many
//! small problems, not one big one. A new track is tentative until it has `track_confirm_hits`
//! hits; a confirmed track coasts on its prediction through misses (its gate widens with its
//! uncertainty) and keeps its identity when the drone reappears; it is dropped after
//! `track_coast_s` without a hit; while it coasts it moves with the mean velocity of the tracks
//! still seen, since a drone flies with its swarm, and its uncertainty grows more slowly. Only confirmed tracks are output, with the detections they
//! were given (not the predictions).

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

/// Tracks unlabeled detections (sorted by time, as [`Detections`] guarantees) into labeled
/// tracks named "1", "2", … in the order they were confirmed; tracks spanning less than
/// `track_min_s` are dropped.
pub fn tracks_from_detections(detections: &Detections, params: &Params) -> Tracks {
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
        let cost: Vec<Vec<Option<f64>>> = filters
            .iter()
            .map(|f| {
                frame
                    .iter()
                    .map(|z| {
                        let (d2, cost) = f.distance2_and_cost(z, r);
                        (d2 <= params.track_gate).then_some(cost)
                    })
                    .collect()
            })
            .collect();
        let matched = assign_by_parts(&cost, frame.len());
        let mut taken = vec![false; frame.len()];
        for (i, m) in matched.iter().enumerate() {
            let f = &mut filters[i];
            match m {
                Some(j) => {
                    let z = frame[*j];
                    taken[*j] = true;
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
    // A track shorter than the minimum is a ghost of blobs merging and splitting, not a drone.
    let span = |p: &[TrackPoint]| p.last().map_or(0.0, |l| l.t) - p.first().map_or(0.0, |f| f.t);
    Tracks {
        tracks: finished
            .into_iter()
            .filter(|(_, points)| span(points) >= params.track_min_s)
            .enumerate()
            .map(|(k, (_, points))| Track {
                id: (k + 1).to_string(),
                points,
            })
            .collect(),
    }
}

/// The assignment of [`assign`], solved separately on each connected part of the gating
/// graph (rows and columns linked by a finite cost).
fn assign_by_parts(cost: &[Vec<Option<f64>>], cols: usize) -> Vec<Option<usize>> {
    let rows = cost.len();
    let mut out = vec![None; rows];
    let mut row_seen = vec![false; rows];
    let mut col_seen = vec![false; cols];
    for r0 in 0..rows {
        if row_seen[r0] {
            continue;
        }
        // Collect the part containing row r0.
        let (mut part_rows, mut part_cols) = (vec![r0], Vec::new());
        row_seen[r0] = true;
        let mut k = 0;
        while k < part_rows.len() {
            let r = part_rows[k];
            for c in 0..cols {
                if cost[r][c].is_some() && !col_seen[c] {
                    col_seen[c] = true;
                    part_cols.push(c);
                    for (r2, seen) in row_seen.iter_mut().enumerate() {
                        if !*seen && cost[r2][c].is_some() {
                            *seen = true;
                            part_rows.push(r2);
                        }
                    }
                }
            }
            k += 1;
        }
        if part_cols.is_empty() {
            continue;
        }
        let sub: Vec<Vec<Option<f64>>> = part_rows
            .iter()
            .map(|&r| part_cols.iter().map(|&c| cost[r][c]).collect())
            .collect();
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
}
