//! Identities across gaps: the tracker's tracklets joined offline into one track per drone.
//!
//! The online tracker (see [`crate::track`]) ends a track soon after its drone is lost; a drone
//! hidden for seconds comes back as a new tracklet. The whole recording is known before any
//! identity must be decided, so each tracklet's end is joined to the start of a later one by an
//! optimal assignment over the whole flight, not greedily at the moment the drone reappears.
//!
//! **The motion model of a join.** Between the moment a drone was lost and the moment a
//! tracklet starts, the drone flew on at the velocity it had when it was lost and, at some
//! moment of the gap, changed to the velocity the tracklet starts with (a manoeuvre, or none:
//! then the two are equal). Every turn time gives a position; they form a segment from "turned
//! at once" to "turned at the last moment". The variance around it adds the uncertainty of the
//! two fitted end points, that of the two fitted velocities carried over the gap, and a drift of
//! `track_drift_m` per √s for what the model leaves out (speed changes, the pull back to a place
//! in the formation). With the turn time uniform over the gap, the density of the tracklet's
//! start is that of the segment blurred by this variance: about `N₂(distance)/L` beside a
//! segment of length `L`, `N₃(distance)` when the velocity did not change; so a join that needs
//! a large change of velocity explains a start less than one that needs none. A join's cost is
//! −2 ln of that density.
//!
//! A drone's own motion decides better than its neighbours' here: measured on flights whose
//! drones were hidden for 3 s at a time, a rigid fit of the neighbours' motion (rotation and
//! translation) carrying the lost drone's place gave 0.89 identity F1 where its own motion
//! gives 0.91, and a comparison of the drones' mean places in the formation before and after an
//! encounter, 0.87 where leaving it out gives 0.97 (in a manoeuvre the drones leave their places).
//!
//! **The assignment.** A join is allowed when the gap is at most `track_max_gap_s` and the
//! start lies within the gate `track_link_gate` (χ², 3 degrees of freedom) of the model. Its
//! alternative is that the start is no lost drone's return but a drone new to the recording:
//! anywhere in the box the swarm fills, with the prior share of new drones among all starts
//! (the drones in view over the tracklets: each drone's first tracklet is new, every other one a
//! return). The joins are the set of least total cost over the whole recording, each end and
//! start free to stay apart (an optimal assignment with an "apart" slot for every end and every
//! start): a join is made only where it explains its start better than a new drone would, and a
//! chain of joins is never forced for the sake of joining more. A tracklet whose start no end
//! explains is a new drone, never glued to another.
//!
//! **Encounters.** Where two drones pass closer than the tracker can tell apart (both within
//! one gate of each other), it may have swapped them. Each such encounter is decided again by
//! the same motion model: the two paths before it are continued by the two after it the way
//! that the model finds likelier, kept or swapped. The tracker's own choice is kept unless the
//! swap is at least `e` times as likely (its Kalman filters saw the encounter frame by frame):
//! drones flying side by side leave both ways equally likely, and then nothing is changed
//! here. An encounter decided by odds under [`OPEN_ENCOUNTER_LOG_ODDS`] is left open
//! ([`OpenEncounter`]): the manoeuvres' timing settles it later
//! ([`crate::analysis::settle_encounters`]), since a drone's turns follow its own neighbours,
//! and the labeling whose turns the cascade explains better is likelier by that much.

use crate::tracks::TrackPoint;

/// Standard deviation of the velocity of a tracklet of one sample, m/s.
const NEW_SPEED_SD: f64 = 2.0;
/// The tracker's choice at an encounter is kept unless the other is at least `e` times as
/// likely: a difference of 2 in squared Mahalanobis distance.
const ENCOUNTER_PRIOR_D2: f64 = 2.0;
/// Span of samples an end's position and velocity are fitted over, seconds.
const FIT_S: f64 = 1.0;

/// The settings of the linker.
#[derive(Debug, Clone, Copy)]
pub struct LinkSettings {
    /// Longest gap a join may bridge, seconds.
    pub max_gap_s: f64,
    /// Gate on the squared Mahalanobis distance of a start from its prediction.
    pub gate: f64,
    /// Drift of a drone's place in its formation, metres per √s.
    pub drift_m: f64,
    /// Standard deviation of a detection, metres.
    pub noise_m: f64,
    /// −2 ln of the density of a start that is no lost drone's return: a drone new to the
    /// recording, anywhere in the swarm (see [`new_drone_cost`]). A join costs less than
    /// leaving its end and start apart only when it explains the start better.
    pub new_cost: f64,
}

/// The cost of a start that is no lost drone's return, as [`LinkSettings::new_cost`]: a new
/// drone, anywhere in the `volume_m3` the swarm fills, with the prior share of new drones
/// among the `later_starts` tracklets that start after the recording's first moments. The
/// drones in view then are not new later; the `later_drones` more that are in view at some
/// time came in once each: the share is `(later_drones + 1) / (later_starts + 2)`, the rule of
/// succession (so that no count makes it 0 or 1).
pub fn new_drone_cost(volume_m3: f64, later_drones: usize, later_starts: usize) -> f64 {
    let share = (later_drones as f64 + 1.0) / (later_starts as f64 + 2.0);
    2.0 * volume_m3.max(1e-3).ln() + 2.0 * ((1.0 - share) / share).ln()
}

/// A fitted state at one end of a tracklet.
#[derive(Debug, Clone, Copy)]
struct EndState {
    t: f64,
    p: [f64; 3],
    v: [f64; 3],
    /// Variance of each coordinate of `p`, m².
    var: f64,
    /// Variance of each coordinate of `v`, m²/s².
    v_var: f64,
}

/// The least-squares line through the samples of `pts` within [`FIT_S`] of the end `at_end`
/// (or the start), evaluated at that end.
fn fit(pts: &[TrackPoint], at_end: bool, noise_var: f64) -> Option<EndState> {
    let (first, last) = (pts.first()?, pts.last()?);
    let t0 = if at_end { last.t } else { first.t };
    let window: Vec<&TrackPoint> = if at_end {
        pts.iter().rev().take_while(|p| t0 - p.t <= FIT_S).collect()
    } else {
        pts.iter().take_while(|p| p.t - t0 <= FIT_S).collect()
    };
    let n = window.len() as f64;
    let mean_t = window.iter().map(|p| p.t - t0).sum::<f64>() / n;
    let stt: f64 = window.iter().map(|p| (p.t - t0 - mean_t).powi(2)).sum();
    let mut p = [0.0; 3];
    let mut v = [0.0; 3];
    for axis in 0..3 {
        let c = |q: &TrackPoint| [q.x, q.y, q.z][axis];
        let mean = window.iter().map(|q| c(q)).sum::<f64>() / n;
        let slope = if stt > 0.0 {
            window
                .iter()
                .map(|q| (q.t - t0 - mean_t) * (c(q) - mean))
                .sum::<f64>()
                / stt
        } else {
            0.0
        };
        v[axis] = slope;
        p[axis] = mean - slope * mean_t;
    }
    let (var, v_var) = if stt > 0.0 {
        (
            noise_var * (1.0 / n + mean_t * mean_t / stt),
            noise_var / stt,
        )
    } else {
        (noise_var, NEW_SPEED_SD * NEW_SPEED_SD)
    };
    Some(EndState {
        t: t0,
        p,
        v,
        var,
        v_var,
    })
}

/// A join of `end` to `start` under the motion model (see the module doc): the squared
/// Mahalanobis distance of `start` from the nearest point of the segment of positions a drone
/// would reach by turning, at some moment of the gap, from its velocity at `end` to the one
/// at `start`, and the join's cost, −2 ln of the density of `start` under the model.
fn join(end: &EndState, start: &EndState, settings: &LinkSettings) -> (f64, f64) {
    let g = start.t - end.t;
    // p(τ) = end.p + end.v·τ + start.v·(g − τ), τ ∈ [0, g]: the segment from a (τ = 0) to b.
    let a = [0, 1, 2].map(|i| end.p[i] + start.v[i] * g);
    let b = [0, 1, 2].map(|i| end.p[i] + end.v[i] * g);
    let ab = [0, 1, 2].map(|i| b[i] - a[i]);
    let ap = [0, 1, 2].map(|i| start.p[i] - a[i]);
    let len2: f64 = ab.iter().map(|x| x * x).sum();
    let u = if len2 > 0.0 {
        (ab.iter().zip(&ap).map(|(x, y)| x * y).sum::<f64>() / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let e2: f64 = (0..3).map(|i| (ap[i] - u * ab[i]).powi(2)).sum();
    let v_var = (1.0 - u) * start.v_var + u * end.v_var;
    let var = end.var + start.var + v_var * g * g + settings.drift_m * settings.drift_m * g;
    let d2 = e2 / var;
    // −2 ln of the density: a Gaussian blur of the segment, the turn time uniform over the gap,
    // is about (1/L)·N₂(perpendicular distance) along a segment of length L ≫ σ, and N₃ at a
    // point: so a join that needs a large change of velocity explains less than one that
    // needs none.
    let two_pi_var = 2.0 * std::f64::consts::PI * var;
    let cost = d2 + 2.0 * two_pi_var.ln() + 2.0 * (len2.sqrt() + two_pi_var.sqrt()).ln();
    (d2, cost)
}

/// Joins `tracklets` (each in time order) into identities: returns, for each identity, the
/// indices of its tracklets in time order. Every tracklet is in exactly one identity.
pub fn link(tracklets: &[Vec<TrackPoint>], settings: &LinkSettings) -> Vec<Vec<usize>> {
    let noise_var = settings.noise_m * settings.noise_m;
    let ends: Vec<Option<EndState>> = tracklets.iter().map(|t| fit(t, true, noise_var)).collect();
    let starts: Vec<Option<EndState>> =
        tracklets.iter().map(|t| fit(t, false, noise_var)).collect();
    // Tracklets by start time, to find the candidates of each end.
    let start_t = |j: usize| starts[j].map_or(f64::NEG_INFINITY, |s| s.t);
    let mut by_start: Vec<usize> = (0..tracklets.len())
        .filter(|&j| starts[j].is_some())
        .collect();
    by_start.sort_by(|&a, &b| start_t(a).total_cmp(&start_t(b)));
    let mut edges: Vec<(usize, usize, f64)> = Vec::new();
    for (i, end) in ends.iter().enumerate() {
        let Some(end) = end else { continue };
        let from = by_start.partition_point(|&j| start_t(j) <= end.t);
        for &j in &by_start[from..] {
            let Some(start) = starts[j] else { continue };
            if start.t - end.t > settings.max_gap_s {
                break;
            }
            let (d2, cost) = join(end, &start, settings);
            if d2 <= settings.gate && cost < settings.new_cost {
                edges.push((i, j, cost - settings.new_cost));
            }
        }
    }
    // The joins that cost least in all, each end and start free to stay apart: rows are the
    // ends and then a "joined" slot per start, columns the starts and then an "apart" slot per
    // end; an end apart and a start apart cost nothing, and each join i → j frees the slots
    // (start j's, end i's) to pair with each other.
    let n = tracklets.len();
    let mut all: Vec<(usize, usize, f64)> = Vec::with_capacity(2 * edges.len() + 2 * n);
    all.extend(edges.iter().copied());
    all.extend(edges.iter().map(|&(i, j, _)| (n + j, n + i, 0.0)));
    all.extend((0..n).map(|i| (i, n + i, 0.0)));
    all.extend((0..n).map(|j| (n + j, j, 0.0)));
    let mut next = crate::track::assign_sparse(2 * n, 2 * n, &all);
    next.truncate(n);
    for m in &mut next {
        *m = m.filter(|&j| j < n);
    }
    let mut has_prev = vec![false; tracklets.len()];
    for j in next.iter().flatten() {
        has_prev[*j] = true;
    }
    let mut out = Vec::new();
    for head in (0..tracklets.len()).filter(|&k| !has_prev[k]) {
        let mut chain = vec![head];
        let mut k = head;
        while let Some(j) = next[k] {
            chain.push(j);
            k = j;
        }
        out.push(chain);
    }
    out
}

/// A time two identities were closer than the ambiguity distance: the identities and the first
/// and last sample times within it.
#[derive(Debug, Clone, Copy)]
struct Encounter {
    a: usize,
    b: usize,
    t_in: f64,
    t_out: f64,
}

/// Samples this far apart in time belong to one encounter, seconds.
const ENCOUNTER_JOIN_S: f64 = 0.2;
/// Least samples on each side of an encounter to fit the motion there.
const ENCOUNTER_MIN_SAMPLES: usize = 5;

/// The encounters of `identities` (each in time order): maximal runs of samples at which two of
/// them were within `within_m`, in time order.
fn encounters(identities: &[Vec<TrackPoint>], within_m: f64) -> Vec<Encounter> {
    // Every sample, by time: (time, identity, position).
    let mut samples: Vec<(f64, usize, [f64; 3])> = identities
        .iter()
        .enumerate()
        .flat_map(|(k, pts)| pts.iter().map(move |p| (p.t, k, [p.x, p.y, p.z])))
        .collect();
    samples.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2[0].total_cmp(&b.2[0])));
    let mut open: std::collections::BTreeMap<(usize, usize), (f64, f64)> =
        std::collections::BTreeMap::new();
    let mut out = Vec::new();
    let mut start = 0;
    while start < samples.len() {
        let t = samples[start].0;
        let end = start + samples[start..].iter().take_while(|s| s.0 == t).count();
        // Sorted by x within the frame: only neighbours in x can be close.
        let frame = &samples[start..end];
        for (i, (_, a, p)) in frame.iter().enumerate() {
            for (_, b, q) in frame[i + 1..]
                .iter()
                .take_while(|s| s.2[0] - p[0] <= within_m)
            {
                let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                if d2 <= within_m * within_m {
                    let key = ((*a).min(*b), (*a).max(*b));
                    let span = open.entry(key).or_insert((t, t));
                    if t - span.1 > ENCOUNTER_JOIN_S {
                        out.push(Encounter {
                            a: key.0,
                            b: key.1,
                            t_in: span.0,
                            t_out: span.1,
                        });
                        *span = (t, t);
                    }
                    span.1 = t;
                }
            }
        }
        start = end;
    }
    out.extend(
        open.into_iter()
            .map(|((a, b), (t_in, t_out))| Encounter { a, b, t_in, t_out }),
    );
    out.sort_by(|x, y| x.t_in.total_cmp(&y.t_in));
    out
}

/// An encounter the motion model decided by little: the two identities' futures after `t`
/// may as well be the other way round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenEncounter {
    /// One identity (an index of the identities repaired).
    pub a: usize,
    /// The other.
    pub b: usize,
    /// The end of the encounter: exchanging the two identities' samples after it undoes the
    /// decision.
    pub t: f64,
    /// The natural log of the odds the motion model (with the tracker's own choice as prior)
    /// gives against undoing the decision, ≥ 0.
    pub against: f64,
}

/// Encounters whose decision the motion gives odds under this natural log against undoing are
/// left open ([`OpenEncounter`]): about 55 to 1.
pub const OPEN_ENCOUNTER_LOG_ODDS: f64 = 4.0;

/// Where two identities passed closer than the tracker can tell apart, the tracker may have
/// swapped them. Each such encounter is decided again, in time order, by the motion model of the
/// joins: the two identities' paths before the encounter are continued by the paths after it
/// that the model finds likelier, kept or swapped (a swap exchanges everything after the
/// encounter). Returns how many were swapped, and the encounters decided by odds under
/// [`OPEN_ENCOUNTER_LOG_ODDS`], in time order, for other evidence to settle.
pub fn repair_encounters(
    identities: &mut [Vec<TrackPoint>],
    within_m: f64,
    settings: &LinkSettings,
) -> (usize, Vec<OpenEncounter>) {
    let noise_var = settings.noise_m * settings.noise_m;
    let mut list = encounters(identities, within_m);
    let mut swapped = 0;
    let mut open = Vec::new();
    for e in 0..list.len() {
        let Encounter { a, b, t_in, t_out } = list[e];
        fn split(pts: &[TrackPoint], t_in: f64, t_out: f64) -> (&[TrackPoint], &[TrackPoint]) {
            let before = &pts[..pts.partition_point(|p| p.t < t_in)];
            let after = &pts[pts.partition_point(|p| p.t <= t_out)..];
            (before, after)
        }
        let (before_a, after_a) = split(&identities[a], t_in, t_out);
        let (before_b, after_b) = split(&identities[b], t_in, t_out);
        if [before_a, after_a, before_b, after_b]
            .iter()
            .any(|s| s.len() < ENCOUNTER_MIN_SAMPLES)
        {
            continue;
        }
        let (Some(ea), Some(eb), Some(sa), Some(sb)) = (
            fit(before_a, true, noise_var),
            fit(before_b, true, noise_var),
            fit(after_a, false, noise_var),
            fit(after_b, false, noise_var),
        ) else {
            continue;
        };
        let cost = |end: &EndState, start: &EndState| join(end, start, settings).1;
        let keep = cost(&ea, &sa) + cost(&eb, &sb);
        let swap = cost(&ea, &sb) + cost(&eb, &sa);
        // Costs are −2 ln of densities: the log odds of the swap, the tracker's choice first.
        let odds = (keep - swap - ENCOUNTER_PRIOR_D2) / 2.0;
        if odds.abs() < OPEN_ENCOUNTER_LOG_ODDS {
            open.push(OpenEncounter {
                a,
                b,
                t: t_out,
                against: odds.abs(),
            });
        }
        if swap < keep - ENCOUNTER_PRIOR_D2 {
            let (ka, kb) = (
                identities[a].partition_point(|p| p.t <= t_out),
                identities[b].partition_point(|p| p.t <= t_out),
            );
            let tail_a = identities[a].split_off(ka);
            let tail_b = identities[b].split_off(kb);
            identities[a].extend(tail_b);
            identities[b].extend(tail_a);
            swapped += 1;
            // Later encounters of either identity now belong to the other.
            for later in &mut list[e + 1..] {
                if later.t_in > t_out {
                    for k in [&mut later.a, &mut later.b] {
                        if *k == a {
                            *k = b;
                        } else if *k == b {
                            *k = a;
                        }
                    }
                }
            }
        }
    }
    (swapped, open)
}
