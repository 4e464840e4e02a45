//! Turn detection: the moments a drone changes heading by a major angle.
//!
//! The paper takes the angle between two position vectors, which depends on where the origin
//! is; what it means is the change of heading. Here the heading before a sample is the direction
//! from the position `turn_window_s` earlier to it, the heading after is the direction from it
//! to the position `turn_window_s` later, and the turn angle is the angle between the two
//! (adjacent samples barely differ at high rates, so a window is needed). Where either side
//! moves slower than `hover_speed_mps` the drone hovers and has no heading. A turn is a run of
//! samples whose angle reaches `turn_min_deg`, kept when its peak does not exceed
//! `turn_max_deg`; its time is the centroid of the angle above half the peak (the hump the two
//! windows make around the turn), which noise moves far less than the highest sample: at 5 cm
//! of noise the spread of the time's error falls from about 0.10 s to 0.04 s. Next to a gap
//! the angles stop a window short of the edge, and a turn made within half a window of it, or
//! beyond it, shows only part of its hump, whose centroid lands near the edge. Such a turn is
//! timed by the corner that explains what is seen: flown at a steady speed, a corner of angle
//! `θ` at time `τ` gives the angle `φ(|t − τ| / turn_window_s; θ)` at `t` ([`corner_angle`]:
//! `θ` at the corner, `θ/2` half a window from it whatever `θ`, none a window away), and the
//! `(τ, θ)` of least squared error over the angles within a window of the peak is taken
//! ([`corner_fit`]). The far side of the hump, which the cut left whole, then places a corner
//! that lay beyond the first angle the segment has. At 5 cm of noise the root-mean-square
//! error of a sharp corner seen again near the edge falls from about 0.25 s to 0.024 s; in
//! simulated flights with 30 % of drones hidden at times, the spread of the error of turns
//! timed within 0.2 s of such an edge from 0.29 s to 0.13 s (0.06 s far from any edge). Two
//! turns of one drone within `refractory_s` are one (the sharper wins).
//!
//! A drone hidden for a while still turned if its heading after the gap differs from its
//! heading before it by a major angle: such a turn is reported with `hidden_between`, the
//! interval it must lie in, so that later stages treat it as an uncertain time rather than as
//! "did not turn". Where the headings cross at a clear angle, dead reckoning narrows the
//! interval: flying straight along the old heading and then along the new one, the drone
//! turned where the two lines meet.

use serde::Serialize;

use crate::params::Params;
use crate::resample::{Resampled, Segment};

/// One major turn of one drone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TurnEvent {
    /// The drone.
    pub drone: String,
    /// When, seconds (the middle of `hidden_between` for a turn made while hidden).
    pub t: f64,
    /// Where, metres.
    pub x: f64,
    /// Where, metres.
    pub y: f64,
    /// Where, metres.
    pub z: f64,
    /// Heading change, degrees.
    pub angle_deg: f64,
    /// For a turn made while the drone was hidden: the earliest and latest time it can have
    /// happened, seconds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hidden_between: Option<[f64; 2]>,
}

impl TurnEvent {
    /// A turn seen as it happened, at the origin: for tests of the later stages.
    #[cfg(test)]
    pub(crate) fn seen(drone: &str, t: f64) -> TurnEvent {
        TurnEvent {
            drone: drone.into(),
            t,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            angle_deg: 90.0,
            hidden_between: None,
        }
    }

    /// The earliest time the turn can have happened.
    pub fn t_min(&self) -> f64 {
        self.hidden_between.map_or(self.t, |w| w[0])
    }

    /// The latest time the turn can have happened.
    pub fn t_max(&self) -> f64 {
        self.hidden_between.map_or(self.t, |w| w[1])
    }
}

/// Least half-width of the interval a dead-reckoned hidden turn is placed in, seconds.
const DEAD_RECKONING_MIN_S: f64 = 0.4;
/// Half-width of that interval as a fraction of the hidden gap (speeds vary).
const DEAD_RECKONING_FRACTION: f64 = 0.12;

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Angle between two displacement vectors, degrees; `None` when either is shorter than `min`.
fn angle_between(a: [f64; 3], b: [f64; 3], min: f64) -> Option<f64> {
    let (na, nb) = (norm(a), norm(b));
    if na < min || nb < min || na == 0.0 || nb == 0.0 {
        return None;
    }
    let cos = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb);
    Some(cos.clamp(-1.0, 1.0).acos().to_degrees())
}

/// The turns of every drone, in time order.
pub fn turns_from_tracks(tracks: &[Resampled], params: &Params) -> Vec<TurnEvent> {
    let mut all: Vec<TurnEvent> = crate::par::map(tracks, |track| turns_of(track, params))
        .into_iter()
        .flatten()
        .collect();
    all.sort_by(|a, b| a.t.total_cmp(&b.t).then_with(|| a.drone.cmp(&b.drone)));
    all
}

/// One drone's turns, in time order.
fn turns_of(track: &Resampled, params: &Params) -> Vec<TurnEvent> {
    let mut mine = Vec::new();
    let last = track.segments.len().saturating_sub(1);
    for (i, seg) in track.segments.iter().enumerate() {
        turns_in_segment(&track.id, seg, (i > 0, i < last), params, &mut mine);
    }
    for pair in track.segments.windows(2) {
        if let Some(e) = hidden_turn(&track.id, &pair[0], &pair[1], params) {
            // A visible turn already explains the heading change.
            let near = |v: &TurnEvent| {
                v.t >= e.t_min() - params.turn_window_s && v.t <= e.t_max() + params.turn_window_s
            };
            if !mine.iter().any(near) {
                mine.push(e);
            }
        }
    }
    mine.sort_by(|a, b| a.t.total_cmp(&b.t));
    refractory(mine, params.refractory_s)
}

fn turns_in_segment(
    id: &str,
    seg: &Segment,
    (seg_starts_after_gap, seg_ends_before_gap): (bool, bool),
    params: &Params,
    out: &mut Vec<TurnEvent>,
) {
    let w = (params.turn_window_s / seg.dt_s).round().max(1.0) as usize;
    let p = &seg.points;
    if p.len() < 2 * w + 1 {
        return;
    }
    let min_disp = params.hover_speed_mps * params.turn_window_s;
    let angles: Vec<Option<f64>> = (0..p.len())
        .map(|i| {
            if i < w || i + w >= p.len() {
                None
            } else {
                angle_between(sub(p[i], p[i - w]), sub(p[i + w], p[i]), min_disp)
            }
        })
        .collect();
    let mut i = 0;
    while i < angles.len() {
        if angles[i].is_none_or(|a| a < params.turn_min_deg) {
            i += 1;
            continue;
        }
        let start = i;
        while i < angles.len() && angles[i].is_some_and(|a| a >= params.turn_min_deg) {
            i += 1;
        }
        let (k, peak) = (start..i)
            .map(|k| (k, angles[k].unwrap_or(0.0)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((start, 0.0));
        if peak > params.turn_max_deg {
            continue;
        }
        // A peak on the first or last sample with both windows inside the segment may lie
        // beyond it (the drone was hidden as it turned): that turn is left to the hidden-turn
        // detector, which sees across the gap.
        if (k == w && seg_starts_after_gap) || (k + w + 1 == p.len() && seg_ends_before_gap) {
            continue;
        }
        // The angles begin one window into the segment and end one window before its end. Next
        // to a gap, a hump still above half its peak where they begin (or end) was cut by the
        // edge, and its centroid pulled away from the turn: the corner that fits what is seen
        // times it.
        let (lo, hi) = hump(&angles, k, w, peak);
        let (first, last) = (w, p.len() - 1 - w);
        let t = if (lo == first && seg_starts_after_gap) || (hi == last && seg_ends_before_gap) {
            corner_fit(&angles, (first, k, last), w, peak, seg, params)
        } else {
            centroid(&angles, (lo, k, hi), peak, seg)
        };
        out.push(TurnEvent {
            drone: id.to_string(),
            t,
            x: p[k][0],
            y: p[k][1],
            z: p[k][2],
            angle_deg: peak,
            hidden_between: None,
        });
    }
}

/// The hump of the turn whose angle peaks at sample `k`: the first and last of the samples
/// around `k` where the angle stays above half its peak, at most `w` samples (one heading
/// window) either side. One turn's hump ends a window from it, so another turn close by cannot
/// pull the time further than that.
fn hump(angles: &[Option<f64>], k: usize, w: usize, peak: f64) -> (usize, usize) {
    let half = 0.5 * peak;
    let above = |j: usize| angles[j].is_some_and(|a| a > half);
    let mut lo = k;
    while lo > 0 && lo + w > k && above(lo - 1) {
        lo -= 1;
    }
    let mut hi = k;
    while hi + 1 < angles.len() && hi < k + w && above(hi + 1) {
        hi += 1;
    }
    (lo, hi)
}

/// The turn angle `s` windows from a corner of `theta` radians flown at a steady speed: the
/// heading before is the mean of `1 − s` of the old course and `s` of the new one, the heading
/// after is the new course (and the mirror image before the corner). Half the corner's angle at
/// half a window from it, whatever the angle; none a window or more away.
fn corner_angle(theta: f64, s: f64) -> f64 {
    if s >= 1.0 {
        return 0.0;
    }
    let (sin, cos) = theta.sin_cos();
    ((1.0 - s) * sin).atan2((1.0 - s) * cos + s)
}

/// The time of a turn whose hump a gap's edge cut: the corner (time and angle) whose angle
/// profile through the two heading windows best fits, in least squares, the angles seen
/// within a window of the peak. The hump's far side, which the cut left whole, places the
/// corner even where it lay beyond the first (or last) angle the segment has, where any
/// centroid of what is left lands at the edge.
fn corner_fit(
    angles: &[Option<f64>],
    (first, k, last): (usize, usize, usize),
    w: usize,
    peak: f64,
    seg: &Segment,
    params: &Params,
) -> f64 {
    let samples: Vec<(f64, f64)> = (k.saturating_sub(w).max(first)..=(k + w).min(last))
        .filter_map(|j| Some((j as f64, angles[j]?.to_radians())))
        .collect();
    let sse = |theta: f64, at: f64| -> f64 {
        samples
            .iter()
            .map(|&(j, a)| {
                let d = a - corner_angle(theta, (j - at).abs() / w as f64);
                d * d
            })
            .sum()
    };
    // The corner lies within a window of the peak (in samples); its angle is at least most of
    // the highest seen and at most the largest a turn may have.
    let (lo_theta, hi_theta) = (
        (0.8 * peak).max(params.turn_min_deg).to_radians(),
        params.turn_max_deg.max(peak).to_radians(),
    );
    let (lo_at, hi_at) = (k as f64 - w as f64, k as f64 + w as f64);
    // From the best so far, (squared error, corner's sample, corner's angle), the best over a
    // grid of both, each given as (from, to, step).
    type Grid = (f64, f64, f64);
    let scan = |mut best: (f64, f64, f64),
                (at_lo, at_hi, at_step): Grid,
                (th_lo, th_hi, th_step): Grid| {
        let mut at = at_lo.max(lo_at);
        while at <= at_hi.min(hi_at) {
            let mut theta = th_lo.max(lo_theta);
            while theta <= th_hi.min(hi_theta) + 1e-9 {
                let e = sse(theta, at);
                if e < best.0 {
                    best = (e, at, theta);
                }
                theta += th_step;
            }
            at += at_step;
        }
        best
    };
    // Coarse, then fine around the best.
    let (at_step, theta_step) = ((w / 20).max(2) as f64, 5f64.to_radians());
    let (_, at, theta) = scan(
        (f64::INFINITY, k as f64, peak.to_radians()),
        (lo_at, hi_at, at_step),
        (lo_theta, hi_theta, theta_step),
    );
    let (_, at, _) = scan(
        (f64::INFINITY, at, theta),
        (at - at_step, at + at_step, 0.25),
        (theta - theta_step, theta + theta_step, 0.5f64.to_radians()),
    );
    // Sample index to time, between samples.
    let base = at.floor().clamp(0.0, (angles.len() - 1) as f64) as usize;
    seg.time(base) + (at - base as f64) * seg.dt_s
}

/// The time of the turn whose angle peaks at sample `k`: the centroid of the angle above half
/// its peak over the samples `lo..=hi` of its hump. The highest sample alone moves with every
/// centimetre of noise (a turn's angle profile is a broad hump, as wide as the two heading
/// windows); the centroid weighs every sample of the hump.
fn centroid(
    angles: &[Option<f64>],
    (lo, k, hi): (usize, usize, usize),
    peak: f64,
    seg: &Segment,
) -> f64 {
    let half = 0.5 * peak;
    let (mut weight, mut moment) = (0.0, 0.0);
    for (j, a) in angles.iter().enumerate().take(hi + 1).skip(lo) {
        let above_half = a.map_or(0.0, |a| (a - half).max(0.0));
        weight += above_half;
        moment += above_half * seg.time(j);
    }
    if weight > 0.0 {
        moment / weight
    } else {
        seg.time(k)
    }
}

/// A turn made while the drone was hidden between two segments, if its heading differs across
/// the gap by a major angle.
fn hidden_turn(id: &str, before: &Segment, after: &Segment, params: &Params) -> Option<TurnEvent> {
    let gap = after.start_s() - before.end_s();
    if gap > params.censored_max_gap_s {
        return None;
    }
    let w = (params.turn_window_s / before.dt_s).round().max(1.0) as usize;
    let (b, a) = (&before.points, &after.points);
    if b.len() <= w || a.len() <= w {
        return None;
    }
    // The visible detector sees turns up to one window before the gap and from one window after
    // it; this one covers what lies between. Headings are taken a window away from the gap when
    // the segments are long enough, so that a turn just before (or after) the gap does not
    // blur them.
    let (ib, ia) = (
        b.len() - 1 - if b.len() > 2 * w { w } else { 0 },
        if a.len() > 2 * w { w } else { 0 },
    );
    let (pb, pa) = (b[ib], a[ia]);
    let h1 = sub(pb, b[ib - w]);
    let h2 = sub(a[ia + w], pa);
    let min_disp = params.hover_speed_mps * params.turn_window_s;
    let angle = angle_between(h1, h2, min_disp)?;
    if angle < params.turn_min_deg || angle > params.turn_max_deg {
        return None;
    }
    let (t_a, t_b) = (before.time(ib), after.time(ia));
    let mut lo = t_a;
    let mut hi = t_b;
    // Dead reckoning: flying straight along the old heading, then along the new one, the drone
    // turned where the two lines meet. Split the displacement across the gap into a part along
    // each heading; the time splits in the same ratio.
    let d = sub(pa, pb);
    let det = h1[0] * h2[1] - h1[1] * h2[0];
    let scale = (h1[0].hypot(h1[1])) * (h2[0].hypot(h2[1]));
    if scale > 0.0 && det.abs() > 0.3 * scale {
        let alpha = (d[0] * h2[1] - d[1] * h2[0]) / det;
        let beta = (h1[0] * d[1] - h1[1] * d[0]) / det;
        let (la, lb) = (alpha * h1[0].hypot(h1[1]), beta * h2[0].hypot(h2[1]));
        if alpha >= 0.0 && beta >= 0.0 && la + lb > 0.0 {
            let tau = t_a + (t_b - t_a) * la / (la + lb);
            let u = DEAD_RECKONING_MIN_S.max(DEAD_RECKONING_FRACTION * (t_b - t_a));
            lo = lo.max(tau - u);
            hi = hi.min(tau + u);
        }
    }
    Some(TurnEvent {
        drone: id.to_string(),
        t: 0.5 * (lo + hi),
        x: 0.5 * (pb[0] + pa[0]),
        y: 0.5 * (pb[1] + pa[1]),
        z: 0.5 * (pb[2] + pa[2]),
        angle_deg: angle,
        hidden_between: Some([lo, hi]),
    })
}

/// Keeps the sharpest of turns closer than `gap_s` (input in time order).
fn refractory(events: Vec<TurnEvent>, gap_s: f64) -> Vec<TurnEvent> {
    let mut out: Vec<TurnEvent> = Vec::with_capacity(events.len());
    for e in events {
        match out.last_mut() {
            Some(last) if e.t - last.t < gap_s => {
                let visible_wins = last.hidden_between.is_some() && e.hidden_between.is_none();
                if visible_wins
                    || (e.hidden_between.is_none() == last.hidden_between.is_none()
                        && e.angle_deg > last.angle_deg)
                {
                    *last = e;
                }
            }
            _ => out.push(e),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drone flying at 1 m/s along +x, turning by `angle_deg` at t = 10 s (sharp corner),
    /// sampled at 20 Hz for 20 s.
    fn corner(angle_deg: f64) -> Segment {
        let a = angle_deg.to_radians();
        let points = (0..400)
            .map(|k| {
                let t = k as f64 * 0.05;
                if t <= 10.0 {
                    [t, 0.0, 1.0]
                } else {
                    [10.0 + (t - 10.0) * a.cos(), (t - 10.0) * a.sin(), 1.0]
                }
            })
            .collect();
        Segment {
            start: 0,
            dt_s: 0.05,
            points,
        }
    }

    /// A piece of a 20 Hz track: `points`, the first at sample `start`.
    fn piece(points: &[[f64; 3]], start: i64) -> Segment {
        Segment {
            start,
            dt_s: 0.05,
            points: points.to_vec(),
        }
    }

    fn detect(segments: Vec<Segment>) -> Vec<TurnEvent> {
        turns_from_tracks(
            &[Resampled {
                id: "d".into(),
                segments,
            }],
            &Params::default(),
        )
    }

    #[test]
    fn a_corner_inside_the_band_is_one_turn_at_its_time() {
        for angle in [65.0, 90.0, 125.0] {
            let e = detect(vec![corner(angle)]);
            assert_eq!(e.len(), 1, "{angle}: {e:?}");
            assert!((e[0].t - 10.0).abs() < 0.06, "{angle}: t = {}", e[0].t);
            assert!(
                (e[0].angle_deg - angle).abs() < 1.0,
                "{angle}: {}",
                e[0].angle_deg
            );
            assert!((e[0].x - 10.0).abs() < 0.1);
        }
    }

    #[test]
    fn noise_moves_a_turns_time_little() {
        // Forty 90° corners at t = 10 s, each with its own 3 cm of position noise (uniform,
        // from a fixed generator): the time is taken from the whole peak of the turn angle,
        // not from its highest sample, which every centimetre of noise moves.
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut uniform = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut errors = Vec::new();
        for _ in 0..40 {
            let mut seg = corner(90.0);
            for p in &mut seg.points {
                // A uniform law on ±√3·σ has spread σ.
                p[0] += 2.0 * 3f64.sqrt() * 0.03 * uniform();
                p[1] += 2.0 * 3f64.sqrt() * 0.03 * uniform();
            }
            let e = detect(vec![seg]);
            assert_eq!(e.len(), 1, "{e:?}");
            errors.push(e[0].t - 10.0);
        }
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!(rms < 0.02, "rms {rms:.3} s: {errors:?}");
    }

    #[test]
    fn turns_outside_the_band_are_not_major() {
        assert!(detect(vec![corner(40.0)]).is_empty());
        assert!(detect(vec![corner(160.0)]).is_empty());
    }

    #[test]
    fn a_hovering_drone_has_no_turns() {
        // Jitter of 1 cm around a fixed point: headings are random, speed is nil.
        let points = (0..400)
            .map(|k| {
                let s = (k as f64 * 12.9898).sin() * 43758.5453;
                let j = (s - s.floor() - 0.5) * 0.02;
                [j, -j, 1.0]
            })
            .collect();
        assert!(
            detect(vec![Segment {
                start: 0,
                dt_s: 0.05,
                points
            }])
            .is_empty()
        );
    }

    #[test]
    fn a_turn_just_after_a_gap_keeps_its_time() {
        // Hidden from 5 s to 8.2 s, the drone turns at 10 s: its turn angle is known from
        // 9.7 s on (a window into the segment), so the first 0.45 s of the hump above half its
        // peak are cut off, which would pull a plain centroid 0.1 s late.
        let full = corner(90.0);
        let e = detect(vec![
            piece(&full.points[..100], 0),
            piece(&full.points[164..], 164),
        ]);
        assert_eq!(e.len(), 1, "{e:?}");
        assert!(e[0].hidden_between.is_none(), "{e:?}");
        assert!((e[0].t - 10.0).abs() < 0.03, "t = {}", e[0].t);
        // The same at the other edge: a turn just before the drone is hidden.
        let mut mirrored = corner(90.0);
        mirrored.points.reverse();
        let (early, late) = mirrored.points.split_at(236);
        let e = detect(vec![piece(early, 0), piece(&late[64..], 300)]);
        assert_eq!(e.len(), 1, "{e:?}");
        assert!((e[0].t - 9.95).abs() < 0.03, "t = {}", e[0].t);
    }

    /// Zero-mean noise of spread 1, the same for the same `seed`.
    fn noise(seed: u64) -> f64 {
        let mut x = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^= x >> 31;
        ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 12f64.sqrt()
    }

    #[test]
    fn a_turn_at_a_gaps_edge_is_timed_by_its_humps_far_side() {
        // Seen again from 0.2 s before to 0.3 s after the first time a turn angle exists (or,
        // the flight mirrored in time, lost from 0.3 s before to 0.2 s after the last), the
        // corner shows only the far side of its hump, or not much more. With 5 cm of noise the
        // peak of what is left lands a few samples into the segment, and any centroid around
        // it at the edge; the far side's fall places the corner.
        let jitter = |points: &[[f64; 3]], key: u64| -> Vec<[f64; 3]> {
            points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let seed = (key * 1000 + i as u64) * 4;
                    [
                        p[0] + 0.05 * noise(seed),
                        p[1] + 0.05 * noise(seed + 1),
                        p[2],
                    ]
                })
                .collect()
        };
        let full = corner(90.0);
        let mut mirrored = corner(90.0);
        mirrored.points.reverse();
        let mut errors = Vec::new();
        for (case, offset) in [-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2, 0.3]
            .into_iter()
            .enumerate()
        {
            for rep in 0..6u64 {
                let key = case as u64 * 16 + rep;
                // After a gap: the first angle at 10 s + offset.
                let start = ((10.0 + offset - 1.5) / 0.05f64).round() as usize;
                let e = detect(vec![
                    piece(&full.points[..100], 0),
                    piece(&jitter(&full.points[start..], key), start as i64),
                ]);
                if let Some(v) = e.iter().find(|e| e.hidden_between.is_none()) {
                    errors.push(v.t - 10.0);
                }
                // Before a gap: the corner at 9.95 s, the last angle at 9.95 s − offset.
                let end = ((9.95 - offset + 1.5) / 0.05f64).round() as usize;
                let e = detect(vec![
                    piece(&jitter(&mirrored.points[..=end], key + 500), 0),
                    piece(&mirrored.points[300..], 300),
                ]);
                if let Some(v) = e.iter().find(|e| e.hidden_between.is_none()) {
                    errors.push(v.t - 9.95);
                }
            }
        }
        // 97 of the 120 are seen (the rest have their peak on the edge, left to the hidden-turn
        // detector), within 0.024 s root mean square; timed by the centroid of the hump's part
        // about its peak, they were off by 0.25 s, up to 0.64 s.
        let n = errors.len() as f64;
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        assert!(n >= 60.0, "{errors:?}");
        assert!(rms < 0.08, "rms {rms:.3} s over {n}: {errors:?}");
    }

    #[test]
    fn a_turn_while_hidden_is_reported_with_its_bounds() {
        let full = corner(90.0);
        let before = piece(&full.points[..180], 0); // to 8.95 s
        let after = piece(&full.points[240..], 240); // from 12 s
        let e = detect(vec![before, after]);
        assert_eq!(e.len(), 1, "{e:?}");
        let [lo, hi] = e[0].hidden_between.expect("hidden");
        assert!(lo <= 10.0 && hi >= 10.0, "{lo}..{hi}");
        assert!((e[0].angle_deg - 90.0).abs() < 2.0);
    }

    #[test]
    fn two_close_detections_are_one_turn() {
        let mut e = vec![];
        for (t, a) in [(1.0, 70.0), (2.0, 90.0), (6.0, 80.0)] {
            e.push(TurnEvent {
                drone: "d".into(),
                t,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                angle_deg: a,
                hidden_between: None,
            });
        }
        let kept = refractory(e, 3.0);
        assert_eq!(kept.iter().map(|e| e.t).collect::<Vec<_>>(), [2.0, 6.0]);
    }
}
