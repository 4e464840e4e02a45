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
//!
//! **Shared gaps.** Where two identities were unseen at once, their joins across the overlap
//! may be crossed: the online tracker, coasting a lost drone's track, takes a hidden
//! neighbour's return within its gate for it, a join this model would refuse but never saw.
//! [`repair_gaps`] weighs each such pair of joins as made against the crossed pair, crosses
//! those the motion decides the other way by [`OPEN_ENCOUNTER_LOG_ODDS`] or more, and leaves
//! open, like the encounters, those it decides by less.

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

/// Samples of one identity this far apart or more are a gap it was joined across, seconds: a
/// few samples missed, shorter than the online tracker coasts (`track_coast_s`).
const GAP_S: f64 = 0.2;

/// One identity's gap: its last sample before and its first after, by index (`None` before its
/// first sample or after its last).
#[derive(Debug, Clone, Copy)]
struct Gap {
    /// Index of the last sample before the gap.
    before: Option<usize>,
    /// Index of the first sample after it.
    after: Option<usize>,
    /// The gap's span, seconds (infinite on the open side).
    from: f64,
    to: f64,
}

/// The gaps of an identity (samples [`GAP_S`] or more apart), with the open spans before its
/// first sample and after its last when `open_ends`.
fn gaps(pts: &[TrackPoint], open_ends: bool) -> Vec<Gap> {
    let mut out = Vec::new();
    let (Some(first), Some(last)) = (pts.first(), pts.last()) else {
        return out;
    };
    if open_ends {
        out.push(Gap {
            before: None,
            after: Some(0),
            from: f64::NEG_INFINITY,
            to: first.t,
        });
    }
    for (k, w) in pts.windows(2).enumerate() {
        if w[1].t - w[0].t >= GAP_S {
            out.push(Gap {
                before: Some(k),
                after: Some(k + 1),
                from: w[0].t,
                to: w[1].t,
            });
        }
    }
    if open_ends {
        out.push(Gap {
            before: Some(pts.len() - 1),
            after: None,
            from: last.t,
            to: f64::INFINITY,
        });
    }
    out
}

/// Where two identities were both unseen at once, the other way of joining them across it is
/// an alternative the motion may decide by little: two neighbours hidden together through a
/// manoeuvre come back close, with similar velocities, and the joins could as well be crossed.
/// For each gap of one identity and each gap (or the time before its first or after its last
/// sample) of another that overlaps it, the joins as made are weighed against the crossed ones
/// (each end continued by the other's return; an end with no return is a drone that left, a
/// return with no end a new drone, each at [`LinkSettings::new_cost`]). A join as made is
/// weighed whatever its cost: the online tracker may have made it while coasting, where a
/// returning neighbour fell within its gate, and the gate of [`link`] never saw it. A crossing
/// is only considered where both crossed joins pass that gate.
///
/// The crossing the motion prefers by [`OPEN_ENCOUNTER_LOG_ODDS`] or more is made (the two
/// identities exchange their samples after the later of the two gaps' starts), the most
/// decided first, and the gaps weighed again, until none is; the crossings then within those
/// odds of the joins made are left open, with the time after which exchanging the two
/// identities' samples crosses them. Returns how many were crossed, and those left open.
pub fn repair_gaps(
    identities: &mut [Vec<TrackPoint>],
    settings: &LinkSettings,
) -> (usize, Vec<OpenEncounter>) {
    let mut crossed = 0;
    let mut all = crossings(identities, settings);
    // Each crossing raises the likelihood of the joins, so this ends; the bound is for safety.
    for _ in 0..MAX_CROSSINGS_PER_IDENTITY * identities.len() {
        let most = all
            .iter()
            .filter(|c| c.against <= -OPEN_ENCOUNTER_LOG_ODDS)
            .min_by(|x, y| x.against.total_cmp(&y.against));
        let Some(&OpenEncounter { a, b, t, .. }) = most else {
            break;
        };
        let Ok([x, y]) = identities.get_disjoint_mut([a, b]) else {
            break;
        };
        exchange_tails(x, y, t);
        crossed += 1;
        all = crossings(identities, settings);
    }
    all.retain(|c| c.against.abs() < OPEN_ENCOUNTER_LOG_ODDS);
    (crossed, all)
}

/// Crossings [`repair_gaps`] makes at most, per identity.
const MAX_CROSSINGS_PER_IDENTITY: usize = 20;

/// Every pair of overlapping gaps of two identities whose crossed joins both pass the gate, with
/// the log odds the motion gives against crossing them (negative where it prefers the crossing),
/// in time order.
fn crossings(identities: &[Vec<TrackPoint>], settings: &LinkSettings) -> Vec<OpenEncounter> {
    let noise_var = settings.noise_m * settings.noise_m;
    let end_at =
        |pts: &[TrackPoint], k: Option<usize>| k.and_then(|k| fit(&pts[..=k], true, noise_var));
    let start_at =
        |pts: &[TrackPoint], k: Option<usize>| k.and_then(|k| fit(&pts[k..], false, noise_var));
    // A join's cost against leaving its two sides apart; `None` when `gated` and the model
    // refuses it.
    let joined = |end: Option<EndState>, start: Option<EndState>, gated: bool| -> Option<f64> {
        match (end, start) {
            (Some(e), Some(s)) => {
                if gated && s.t - e.t > settings.max_gap_s {
                    return None;
                }
                let (d2, cost) = join(&e, &s, settings);
                (!gated || d2 <= settings.gate).then_some(cost - settings.new_cost)
            }
            _ => Some(0.0),
        }
    };
    let all: Vec<Vec<Gap>> = identities.iter().map(|p| gaps(p, true)).collect();
    let mut out = Vec::new();
    for (a, pa) in identities.iter().enumerate() {
        for ga in all[a]
            .iter()
            .filter(|g| g.before.is_some() && g.after.is_some())
        {
            let (ea, sa) = (end_at(pa, ga.before), start_at(pa, ga.after));
            let Some(keep_a) = joined(ea, sa, false) else {
                continue;
            };
            for (b, pb) in identities.iter().enumerate() {
                if b == a {
                    continue;
                }
                for gb in &all[b] {
                    let real = gb.before.is_some() && gb.after.is_some();
                    if (real && b < a) || gb.from >= ga.to || ga.from >= gb.to {
                        continue;
                    }
                    let (eb, sb) = (end_at(pb, gb.before), start_at(pb, gb.after));
                    let Some(keep_b) = joined(eb, sb, false) else {
                        continue;
                    };
                    let (Some(cross_a), Some(cross_b)) =
                        (joined(ea, sb, true), joined(eb, sa, true))
                    else {
                        continue;
                    };
                    // Costs are −2 ln of densities: the log odds of the crossed joins.
                    let against = ((cross_a + cross_b) - (keep_a + keep_b)) / 2.0;
                    if against < OPEN_ENCOUNTER_LOG_ODDS {
                        out.push(OpenEncounter {
                            a,
                            b,
                            t: ga.from.max(gb.from),
                            against,
                        });
                    }
                }
            }
        }
    }
    out.sort_by(|x, y| x.t.total_cmp(&y.t));
    out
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
/// may as well be the other way round. The identities are indices of those repaired here, or
/// names once they are tracks ([`crate::track::Encounter`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenEncounter<Id = usize> {
    /// One identity.
    pub a: Id,
    /// The other.
    pub b: Id,
    /// The end of the encounter: exchanging the two identities' samples after it undoes the
    /// decision.
    pub t: f64,
    /// The natural log of the odds the motion model (with the tracker's own choice as prior)
    /// gives against undoing the decision (below 0 where the motion alone would undo it, but
    /// the optimal assignment of all joins chose otherwise).
    pub against: f64,
}

/// Exchanges the samples of `x` and `y` after `t`: each continues along the other's path.
pub fn exchange_tails(x: &mut Vec<TrackPoint>, y: &mut Vec<TrackPoint>, t: f64) {
    let tail_x = x.split_off(x.partition_point(|p| p.t <= t));
    let tail_y = y.split_off(y.partition_point(|p| p.t <= t));
    x.extend(tail_y);
    y.extend(tail_x);
}

/// `k` renamed after `a` and `b` exchanged their futures: `a` is now `b`, and `b` is `a`.
pub fn exchanged<Id: PartialEq + Clone>(k: &mut Id, a: &Id, b: &Id) {
    if k == a {
        k.clone_from(b);
    } else if k == b {
        k.clone_from(a);
    }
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
            let Ok([x, y]) = identities.get_disjoint_mut([a, b]) else {
                continue;
            };
            exchange_tails(x, y, t_out);
            swapped += 1;
            // Later encounters of either identity now belong to the other.
            for later in list[e + 1..].iter_mut().filter(|l| l.t_in > t_out) {
                for k in [&mut later.a, &mut later.b] {
                    exchanged(k, &a, &b);
                }
            }
        }
    }
    (swapped, open)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> LinkSettings {
        LinkSettings {
            max_gap_s: 10.0,
            gate: 16.0,
            drift_m: 0.1,
            noise_m: 0.01,
            new_cost: 20.0,
        }
    }

    /// A drone flying from `(x, y)` at `(vx, vy)` m/s, seen at 10 Hz except between 10 and 13 s.
    fn flight(x: f64, y: f64, vx: f64, vy: f64) -> Vec<TrackPoint> {
        (0..200)
            .map(|k| f64::from(k) / 10.0)
            .filter(|t| !(10.0 < *t && *t < 13.0))
            .map(|t| TrackPoint {
                t,
                x: x + vx * t,
                y: y + vy * t,
                z: 0.5,
            })
            .collect()
    }

    #[test]
    fn neighbours_hidden_together_are_left_open_and_far_ones_are_not() {
        // Side by side, 10 cm apart, at the same velocity: the returns fit either way.
        let close = [flight(0.0, 0.0, 0.3, 0.0), flight(0.0, 0.1, 0.3, 0.0)];
        let mut close = close;
        let (crossed, open) = repair_gaps(&mut close, &settings());
        assert_eq!(crossed, 0);
        assert_eq!(open.len(), 1, "{open:?}");
        assert_eq!((open[0].a, open[0].b), (0, 1));
        assert!((open[0].t - 10.0).abs() < 1e-9, "{open:?}");
        assert!(open[0].against.abs() < 1.0, "{open:?}");
        // Two metres apart: crossing the joins would need a jump no motion explains.
        let mut far = [flight(0.0, 0.0, 0.3, 0.0), flight(0.0, 2.0, 0.3, 0.0)];
        assert_eq!(repair_gaps(&mut far, &settings()), (0, Vec::new()));
    }

    #[test]
    fn a_return_glued_to_a_neighbour_while_coasting_is_crossed_back_to_its_own_drone() {
        // Two drones 30 cm apart, flying side by side at 0.3 m/s; drone A is unseen between
        // 10 and 13 s, drone B between 12.5 and 12.9 s (`flight` leaves out 10–13 s: B's samples
        // are those of a flight without that gap). The online tracker, coasting B's track
        // through its short gap, took A's return at 13 s for B: one identity holds B's samples
        // to 12.5 s and A's from 13 s, the other A's to 10 s and then B's from 12.9 s. The
        // coasting join needs a 30 cm jump sideways that no motion explains (it is outside the
        // gate, where the tracker's own gate let it in), the crossed joins need none.
        let a = flight(0.0, 0.0, 0.3, 0.0);
        let b: Vec<TrackPoint> = (0..200)
            .map(|k| f64::from(k) / 10.0)
            .filter(|t| !(12.5 < *t && *t < 12.9))
            .map(|t| TrackPoint {
                t,
                x: 0.3 * t,
                y: 0.3,
                z: 0.5,
            })
            .collect();
        // One drone's samples to `t`, then the other's from its return.
        let glued = |before: &[TrackPoint], after: &[TrackPoint], t: f64| -> Vec<TrackPoint> {
            let mut v: Vec<TrackPoint> = before.iter().filter(|p| p.t <= t).copied().collect();
            v.extend(after.iter().filter(|p| p.t > 12.5));
            v
        };
        let mut ids = [glued(&b, &a, 12.5), glued(&a, &b, 10.0)];
        let (crossed, _) = repair_gaps(&mut ids, &settings());
        assert_eq!(crossed, 1);
        // Each identity is one drone again, whole.
        let of = |pts: &[TrackPoint], y: f64| pts.iter().all(|p| (p.y - y).abs() < 1e-9);
        assert!(of(&ids[0], 0.3), "identity 0 should be drone B throughout");
        assert!(of(&ids[1], 0.0), "identity 1 should be drone A throughout");
        assert_eq!(ids[0].len(), b.len());
        assert_eq!(ids[1].len(), a.len());
    }
}
