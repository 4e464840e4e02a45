//! Resampling: each drone's track onto a uniform time grid, split at long gaps.
//!
//! The grid is shared by all drones (sample k at `k · dt_s`), so that samples of different
//! drones line up. Positions between two observations are interpolated linearly; a gap longer
//! than `max_gap_s` between two observations splits the track into [`Segment`]s instead of being
//! bridged by a straight line (a drone hidden for seconds did not fly straight). A segment
//! with fewer than two grid samples is dropped.

use crate::tracks::Track;

/// A run of uniformly spaced samples of one drone.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Grid index of the first sample: its time is `start · dt_s`.
    pub start: i64,
    /// Sample spacing, seconds.
    pub dt_s: f64,
    /// Positions, metres, one per grid step.
    pub points: Vec<[f64; 3]>,
}

impl Segment {
    /// Time of sample `i`, seconds.
    pub fn time(&self, i: usize) -> f64 {
        (self.start + i as i64) as f64 * self.dt_s
    }

    /// Time of the first sample, seconds.
    pub fn start_s(&self) -> f64 {
        self.time(0)
    }

    /// Time of the last sample, seconds.
    pub fn end_s(&self) -> f64 {
        self.time(self.points.len().saturating_sub(1))
    }
}

/// The resampled track of one drone.
#[derive(Debug, Clone, PartialEq)]
pub struct Resampled {
    /// The drone's label.
    pub id: String,
    /// The segments, in time order, not overlapping.
    pub segments: Vec<Segment>,
}

/// Resamples `track` onto the grid `k · dt_s`, splitting at gaps longer than `max_gap_s`.
///
/// `dt_s` must be positive; the track's points must be in increasing time (as [`Track`]
/// guarantees).
pub fn resample(track: &Track, dt_s: f64, max_gap_s: f64) -> Resampled {
    let mut segments = Vec::new();
    let pts = &track.points;
    let mut run_start = 0;
    for i in 1..=pts.len() {
        let split = i == pts.len() || pts[i].t - pts[i - 1].t > max_gap_s;
        if !split {
            continue;
        }
        let run = &pts[run_start..i];
        run_start = i;
        if run.len() < 2 {
            continue;
        }
        let first = (run[0].t / dt_s).ceil() as i64;
        let last = (run[run.len() - 1].t / dt_s).floor() as i64;
        if last <= first {
            continue;
        }
        let mut points = Vec::with_capacity((last - first + 1) as usize);
        let mut j = 0;
        for k in first..=last {
            let t = k as f64 * dt_s;
            while j + 2 < run.len() && run[j + 1].t < t {
                j += 1;
            }
            let (a, b) = (run[j], run[j + 1]);
            let u = if b.t > a.t {
                ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            points.push([
                a.x + (b.x - a.x) * u,
                a.y + (b.y - a.y) * u,
                a.z + (b.z - a.z) * u,
            ]);
        }
        segments.push(Segment {
            start: first,
            dt_s,
            points,
        });
    }
    Resampled {
        id: track.id.clone(),
        segments,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracks::TrackPoint;

    fn track(points: &[(f64, f64)]) -> Track {
        Track {
            id: "a".into(),
            points: points
                .iter()
                .map(|&(t, x)| TrackPoint {
                    t,
                    x,
                    y: 2.0 * x,
                    z: 1.0,
                })
                .collect(),
        }
    }

    #[test]
    fn interpolates_onto_the_shared_grid() {
        let r = resample(&track(&[(0.05, 0.0), (0.35, 3.0), (0.45, 4.0)]), 0.1, 1.0);
        assert_eq!(r.segments.len(), 1);
        let s = &r.segments[0];
        assert_eq!(s.start, 1);
        assert_eq!(s.points.len(), 4, "samples at 0.1, 0.2, 0.3, 0.4");
        for (i, p) in s.points.iter().enumerate() {
            let t = s.time(i);
            let x = if t <= 0.35 {
                (t - 0.05) * 10.0
            } else {
                3.0 + (t - 0.35) * 10.0
            };
            assert!((p[0] - x).abs() < 1e-9, "x at {t}: {} vs {x}", p[0]);
            assert!((p[1] - 2.0 * x).abs() < 1e-9);
        }
    }

    #[test]
    fn long_gaps_split_instead_of_bridging() {
        let r = resample(
            &track(&[
                (0.0, 0.0),
                (0.5, 1.0),
                (1.0, 2.0),
                (5.0, 9.0),
                (5.5, 10.0),
                (6.0, 11.0),
            ]),
            0.25,
            1.0,
        );
        assert_eq!(r.segments.len(), 2);
        assert_eq!((r.segments[0].start_s(), r.segments[0].end_s()), (0.0, 1.0));
        assert_eq!((r.segments[1].start_s(), r.segments[1].end_s()), (5.0, 6.0));
        assert!((r.segments[1].points[0][0] - 9.0).abs() < 1e-12);
    }

    #[test]
    fn runs_too_short_for_two_samples_are_dropped() {
        let r = resample(&track(&[(0.0, 0.0), (5.0, 1.0), (5.01, 1.1)]), 0.1, 1.0);
        assert!(r.segments.is_empty(), "{r:?}");
    }
}
