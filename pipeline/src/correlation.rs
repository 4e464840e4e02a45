//! Lagged velocity-direction correlation: who leads whom, from the whole flight rather than
//! from discrete turns (as in studies of pigeon flocks, Nagy et al. 2010).
//!
//! For drones i and j, `C_ij(τ) = ⟨v̂_i(t) · v̂_j(t + τ)⟩` over the times both are seen, with
//! `v̂` the horizontal direction of motion over a 1 s span. A peak at τ > 0 means j repeats i's
//! heading τ later: i leads. Flying in formation makes `C` high at every lag; the manoeuvres
//! (and any other heading change passed along) make the peak. This is weaker evidence than
//! attributed turns and costs a pass per pair and lag, so the analysis uses it only where turns
//! are too few for the cascade inference ([`crate::analysis`]).

use serde::Serialize;

use crate::resample::Resampled;

/// Grid step of the correlation, seconds.
pub const STEP_S: f64 = 0.2;
/// Span over which the direction of motion is taken, seconds.
const DIRECTION_SPAN_S: f64 = 1.0;
/// Below this speed the direction is undefined, metres per second.
const MIN_SPEED_MPS: f64 = 0.05;

/// One drone leading another.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Leadership {
    /// The drone that changes heading first.
    pub leader: String,
    /// The drone that repeats it.
    pub follower: String,
    /// The lag of the correlation peak, seconds (> 0).
    pub lag_s: f64,
    /// `C(lag) − C(0)`: how much better the lagged headings agree than the simultaneous ones.
    pub gain: f64,
}

/// Directions of motion of one drone on the grid `k · STEP_S`, `k` from `k0`.
fn directions(track: &Resampled, k0: i64, len: usize) -> Vec<Option<[f64; 2]>> {
    let mut out = vec![None; len];
    for seg in &track.segments {
        let half = ((DIRECTION_SPAN_S / 2.0) / seg.dt_s).round().max(1.0) as usize;
        for (k, slot) in out.iter_mut().enumerate() {
            let t = (k0 + k as i64) as f64 * STEP_S;
            if t < seg.start_s() || t > seg.end_s() {
                continue;
            }
            let i = ((t / seg.dt_s).round() as i64 - seg.start) as usize;
            if i < half || i + half >= seg.points.len() {
                continue;
            }
            let (a, b) = (seg.points[i - half], seg.points[i + half]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let norm = dx.hypot(dy);
            if norm >= MIN_SPEED_MPS * DIRECTION_SPAN_S {
                *slot = Some([dx / norm, dy / norm]);
            }
        }
    }
    out
}

/// The leader of every pair whose correlation peaks at a positive lag up to `max_lag_s`.
pub fn leadership_from_tracks(tracks: &[Resampled], max_lag_s: f64) -> Vec<Leadership> {
    let span = tracks
        .iter()
        .flat_map(|t| t.segments.iter().map(|s| (s.start_s(), s.end_s())))
        .fold(None, |acc: Option<(f64, f64)>, (a, b)| {
            Some(acc.map_or((a, b), |(x, y)| (x.min(a), y.max(b))))
        });
    let Some((t0, t1)) = span else {
        return Vec::new();
    };
    let k0 = (t0 / STEP_S).floor() as i64;
    let len = ((t1 - t0) / STEP_S).ceil() as usize + 1;
    let dirs: Vec<Vec<Option<[f64; 2]>>> = tracks.iter().map(|t| directions(t, k0, len)).collect();
    let lags = (max_lag_s / STEP_S).round() as i64;
    let mut out = Vec::new();
    for i in 0..tracks.len() {
        for j in i + 1..tracks.len() {
            let corr = |shift: i64| -> Option<f64> {
                let (mut sum, mut n) = (0.0, 0usize);
                for k in 0..len as i64 {
                    let m = k + shift;
                    if m < 0 || m >= len as i64 {
                        continue;
                    }
                    if let (Some(a), Some(b)) = (dirs[i][k as usize], dirs[j][m as usize]) {
                        sum += a[0] * b[0] + a[1] * b[1];
                        n += 1;
                    }
                }
                (n >= 10).then(|| sum / n as f64)
            };
            let Some(c0) = corr(0) else { continue };
            let best = (-lags..=lags)
                .filter(|&s| s != 0)
                .filter_map(|s| corr(s).map(|c| (s, c)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let Some((shift, c)) = best else { continue };
            if c <= c0 {
                continue;
            }
            let (leader, follower) = if shift > 0 { (i, j) } else { (j, i) };
            out.push(Leadership {
                leader: tracks[leader].id.clone(),
                follower: tracks[follower].id.clone(),
                lag_s: shift.unsigned_abs() as f64 * STEP_S,
                gain: c - c0,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::resample::Segment;

    /// A drone flying east that turns north at `turn_s`, sampled at 20 Hz.
    fn drone(id: &str, turn_s: f64, y0: f64) -> Resampled {
        let points = (0..800)
            .map(|k| {
                let t = k as f64 * 0.05;
                if t < turn_s {
                    [t, y0, 1.0]
                } else {
                    [turn_s, y0 + (t - turn_s), 1.0]
                }
            })
            .collect();
        Resampled {
            id: id.into(),
            segments: vec![Segment {
                start: 0,
                dt_s: 0.05,
                points,
            }],
        }
    }

    #[test]
    fn the_drone_that_turns_first_leads_by_the_lag() {
        let tracks = [
            drone("a", 10.0, 0.0),
            drone("b", 11.0, 1.0),
            drone("c", 12.0, 2.0),
        ];
        let l = leadership_from_tracks(&tracks, 3.0);
        let find = |a: &str, b: &str| {
            l.iter()
                .find(|x| x.leader == a && x.follower == b)
                .unwrap_or_else(|| panic!("{a}->{b} in {l:?}"))
        };
        assert!((find("a", "b").lag_s - 1.0).abs() < 0.21);
        assert!((find("b", "c").lag_s - 1.0).abs() < 0.21);
        assert!((find("a", "c").lag_s - 2.0).abs() < 0.21);
        assert!(l.iter().all(|x| x.gain > 0.0));
    }

    #[test]
    fn drones_turning_together_have_no_leader() {
        let tracks = [drone("a", 10.0, 0.0), drone("b", 10.0, 1.0)];
        assert!(leadership_from_tracks(&tracks, 3.0).is_empty());
    }
}
