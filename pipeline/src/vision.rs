//! The stereo front end's steps between decoding and tracking, frame by frame: which frames
//! make the background, the detector of each camera, and a frame's detections to world points.
//! The caller decodes the frames (in whatever order and on whatever threads it likes: the two
//! cameras are independent until matching) and feeds the points to
//! [`crate::track::tracks_from_detections`].

use image::GrayImage;

use crate::Params;
use crate::analysis::AnalysisError;
use crate::detect::{BackgroundDetector, BackgroundSettings, Detection, Detector};
use crate::stereo::{MatchSettings, Rig, match_stereo};
use crate::tracks::{Detections, TrackPoint};

/// Counts of what the front end saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct FrontStats {
    /// Stereo pairs.
    pub frames: usize,
    /// Detections in the left images.
    pub left: usize,
    /// Detections in the right images.
    pub right: usize,
    /// Left–right pairs triangulated.
    pub matched: usize,
    /// Blobs split as two drones whose images touch (both cameras).
    pub split: usize,
    /// Blobs left out as merged images of three or more drones (both cameras).
    pub merged: usize,
    /// What the tracker did with the triangulated points.
    pub tracker: crate::track::TrackerStats,
}

/// A blob larger than this many times the median blob of its image is more than one drone:
/// drones at the swarm's depth look alike (their areas vary by about ±15 %), and the union of
/// two touching drones is up to twice one.
pub const MERGED_AREA_RATIO: f64 = 1.6;

/// A blob at least this many times the median area and long one way is two drones whose
/// images overlap. One drone seen from above rarely covers over 1.2 times the median, and its
/// spread differs between its long and short axes by under 20 % of the typical spread in
/// 800×800 images (under 40 % in 400×400, where a pixel counts more); two overlapping drones
/// cover more and differ by far more.
pub const PAIR_AREA_RATIO: f64 = 1.25;

/// The elongation (see [`PAIR_AREA_RATIO`]) from which a large blob is two drones: the
/// difference of the spread's two axes over the median blob's mean spread.
pub const PAIR_ELONGATION: f64 = 0.25;

/// A blob larger than this many times the median is three or more drones, whose centres its
/// shape does not tell: it is left out and their tracks coast until the images part.
pub const GROUP_AREA_RATIO: f64 = 2.4;

/// Fewest blobs in an image for its median to say what one drone looks like.
const MERGED_MIN_BLOBS: usize = 3;

/// The mean and the difference of the two axes of a blob's spread (its covariance's
/// eigenvalues), px², and the direction of the long axis.
fn axes(d: &Detection) -> (f64, f64, (f64, f64)) {
    let [uu, uv, vv] = d.spread;
    let mean = (uu + vv) / 2.0;
    let half = (((uu - vv) / 2.0).powi(2) + uv * uv).sqrt();
    let angle = 0.5 * (2.0 * uv).atan2(uu - vv);
    (mean, 2.0 * half, (angle.cos(), angle.sin()))
}

/// The share of `√(long − short)` that is the true half-separation of two equal drones whose
/// union is `ratio` times one: the overlap is counted once, which widens the union along its
/// axis. Fitted to two discs (exact at `ratio` 2, where they only touch; 0.70 at 1.3).
fn overlap_correction(ratio: f64) -> f64 {
    1.0 - 0.47 * (2.0 - ratio).clamp(0.0, 1.0).powf(1.3)
}

/// What [`separate_merged`] did to an image's blobs.
#[derive(Debug, Clone, PartialEq)]
pub struct Separated {
    /// The drones to match: single blobs as they are, pairs split in two (each half with half
    /// the area, the short axis's spread, and the pair's box and contrast).
    pub detections: Vec<Detection>,
    /// Blobs split into two drones.
    pub split: usize,
    /// Blobs left out as three or more drones.
    pub left_out: usize,
}

/// The drones in one image's blobs, telling apart blobs that are several drones whose images
/// touch (their centroid is no drone's position): by area against the image's median blob,
/// and by shape. A pair — a blob over [`MERGED_AREA_RATIO`] times the median area, or over
/// [`PAIR_AREA_RATIO`] and elongated past [`PAIR_ELONGATION`] — is split along its long axis:
/// two equal drones `h` either side of the centroid add `h²` to the spread along it, so the
/// two centres lie about `√(long − short)` from the centroid, less where they overlap much
/// (the overlap counts once: see [`overlap_correction`]). A blob over [`GROUP_AREA_RATIO`] is
/// left out.
pub fn separate_merged(detections: &[Detection]) -> Separated {
    if detections.len() < MERGED_MIN_BLOBS {
        return Separated {
            detections: detections.to_vec(),
            split: 0,
            left_out: 0,
        };
    }
    let median = |mut x: Vec<f64>| {
        x.sort_unstable_by(f64::total_cmp);
        x[x.len() / 2]
    };
    let shapes: Vec<(f64, f64, (f64, f64))> = detections.iter().map(axes).collect();
    let area = median(detections.iter().map(|d| f64::from(d.area)).collect());
    let spread = median(shapes.iter().map(|s| s.0).collect());
    let mut out = Separated {
        detections: Vec::with_capacity(detections.len() + 2),
        split: 0,
        left_out: 0,
    };
    for (d, &(mean, elongation, (cu, cv))) in detections.iter().zip(&shapes) {
        let ratio = f64::from(d.area) / area;
        let pair = ratio > MERGED_AREA_RATIO
            || (ratio > PAIR_AREA_RATIO && elongation > PAIR_ELONGATION * spread);
        if ratio > GROUP_AREA_RATIO {
            out.left_out += 1;
        } else if pair {
            out.split += 1;
            let h = elongation.sqrt() * overlap_correction(ratio);
            // Each drone keeps the short axis's spread, both ways.
            let short = mean - elongation / 2.0;
            for sign in [-1.0, 1.0] {
                out.detections.push(Detection {
                    u: d.u + sign * h * cu,
                    v: d.v + sign * h * cv,
                    area: d.area.div_ceil(2),
                    spread: [short, 0.0, short],
                    ..d.clone()
                });
            }
        } else {
            out.detections.push(d.clone());
        }
    }
    out
}

/// The indices of the frames (of `frames` in all) whose median is the background: up to
/// `wanted`, spread evenly over the clip, so that drones that move are in few of them.
pub fn background_indices(frames: usize, wanted: usize) -> Vec<usize> {
    let k = wanted.clamp(1, frames.max(1)).min(frames);
    (0..k).map(|i| (i * frames + frames / 2) / k).collect()
}

/// The detector settings of `params`.
pub fn detector_settings(params: &Params) -> BackgroundSettings {
    BackgroundSettings {
        threshold: params.detect_threshold as f32,
        min_area: u32::try_from(params.detect_min_area_px).unwrap_or(u32::MAX),
        ..BackgroundSettings::default()
    }
}

/// One camera's detector, from the frames that make its background.
pub fn side_detector<F: std::borrow::Borrow<GrayImage>>(
    background: &[F],
    params: &Params,
) -> Option<BackgroundDetector> {
    let bg = crate::detect::background_from_frames(background)?;
    Some(BackgroundDetector::new(&bg, detector_settings(params)))
}

/// The detector the front end runs on each camera.
#[derive(Debug, Clone, Default)]
pub enum DetectorKind {
    /// The classical detector, on a background from frames spread over the clip.
    #[default]
    Background,
    /// A YOLO-style ONNX model (cargo feature `onnx`).
    #[cfg(feature = "onnx")]
    Model(std::sync::Arc<crate::onnx::OnnxModel>),
}

impl DetectorKind {
    /// The frames (of `frames` in the clip) to hand to [`DetectorKind::detector`] first: the
    /// background's, for the classical detector; none for a model.
    pub fn background_indices(&self, frames: usize, params: &Params) -> Vec<usize> {
        match self {
            DetectorKind::Background => background_indices(frames, params.background_frames),
            #[cfg(feature = "onnx")]
            DetectorKind::Model(_) => Vec::new(),
        }
    }

    /// One camera's detector, from the frames [`DetectorKind::background_indices`] named.
    /// `None` when those frames differ in size.
    pub fn detector<F: std::borrow::Borrow<GrayImage>>(
        &self,
        background: &[F],
        params: &Params,
    ) -> Option<Box<dyn Detector + Send>> {
        match self {
            DetectorKind::Background => {
                side_detector(background, params).map(|d| Box::new(d) as Box<dyn Detector + Send>)
            }
            #[cfg(feature = "onnx")]
            DetectorKind::Model(model) => Some(Box::new(crate::onnx::OnnxDetector::new(
                model.clone(),
                crate::yolo::YoloSettings::default(),
            ))),
        }
    }

    /// The detector in words, for the report's notes.
    pub fn describe(&self) -> String {
        match self {
            DetectorKind::Background => "the classical detector".to_string(),
            #[cfg(feature = "onnx")]
            DetectorKind::Model(model) => format!("the model {}", model.path()),
        }
    }
}

/// The matching settings of `params`.
pub fn match_settings(params: &Params) -> MatchSettings {
    MatchSettings {
        row_tolerance_px: params.stereo_row_tol_px,
        ..MatchSettings::default()
    }
}

/// The world points of one stereo frame at time `t` (blobs of several drones split or left
/// out, see [`separate_merged`]), and adds its counts to `stats`.
pub fn frame_points(
    rig: &Rig,
    t: f64,
    left: &[Detection],
    right: &[Detection],
    settings: &MatchSettings,
    stats: &mut FrontStats,
) -> Vec<TrackPoint> {
    stats.frames += 1;
    stats.left += left.len();
    stats.right += right.len();
    let (left, right) = (separate_merged(left), separate_merged(right));
    stats.split += left.split + right.split;
    stats.merged += left.left_out + right.left_out;
    let matches = match_stereo(rig, &left.detections, &right.detections, settings);
    stats.matched += matches.len();
    matches
        .into_iter()
        .map(|m| TrackPoint {
            t,
            x: m.world.x,
            y: m.world.y,
            z: m.world.z,
        })
        .collect()
}

/// Points gathered frame by frame, as the tracker's input (sorted by time; frames that came
/// out of order are put in order).
pub fn detections(mut points: Vec<TrackPoint>) -> Detections {
    points.sort_by(|a, b| a.t.total_cmp(&b.t));
    Detections { points }
}

/// Bytes the front end holds per pixel of a frame: the background's sample frames of both
/// cameras, the decoded frames queued ahead of matching, and decoding's buffers.
const FRONT_BYTES_PER_PIXEL: f64 = 96.0;

/// Refuses a clip whose frames the front end could not hold within the memory budget.
///
/// # Errors
/// [`AnalysisError::OverBudget`] naming the frame size and the budget.
pub fn check_frame_budget(rig: &Rig, params: &Params) -> Result<(), AnalysisError> {
    let bytes = f64::from(rig.width) * f64::from(rig.height) * FRONT_BYTES_PER_PIXEL;
    if bytes > params.memory_budget_bytes as f64 {
        let gib = |b: f64| b / (1u64 << 30) as f64;
        return Err(AnalysisError::OverBudget(format!(
            "frames of {}×{} pixels need about {:.1} GiB in the front end, over the memory budget \
             of {:.1} GiB per analysis: use smaller frames or raise the budget \
             (--analysis-memory-mib)",
            rig.width,
            rig.height,
            gib(bytes),
            gib(params.memory_budget_bytes as f64)
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(area: u32, spread: [f64; 3]) -> Detection {
        Detection {
            u: 100.0,
            v: 50.0,
            area,
            bbox: [0, 0, 0, 0],
            contrast: 60.0,
            spread,
        }
    }

    #[test]
    fn pairs_are_split_along_their_long_axis_and_groups_left_out() {
        let round = [10.0, 0.0, 10.0];
        let mut dets: Vec<Detection> = [40, 44, 38, 42, 45].map(|a| blob(a, round)).to_vec();
        // A pair that only touches (twice the median area), lying along u, 3 px either side
        // of its centroid: the spread along u is one drone's 10 plus 3².
        dets.push(blob(90, [19.0, 0.0, 10.0]));
        // A smaller blob, elongated along the diagonal u = v: two drones overlapping much.
        dets.push(blob(60, [14.0, 4.0, 14.0]));
        // As large, but round: one drone seen larger (not split).
        dets.push(blob(60, [11.0, 0.0, 11.0]));
        // Three drones or more.
        dets.push(blob(130, [30.0, 0.0, 12.0]));
        let out = separate_merged(&dets);
        assert_eq!((out.split, out.left_out), (2, 1));
        assert_eq!(out.detections.len(), 5 + 2 * 2 + 1);
        let mut along_u: Vec<f64> = out
            .detections
            .iter()
            .filter(|d| d.area == 45 && d.v == 50.0 && d.u != 100.0)
            .map(|d| d.u)
            .collect();
        along_u.sort_by(f64::total_cmp);
        assert_eq!(along_u.len(), 2, "the 90 px pair in halves");
        assert!((along_u[0] - 97.0).abs() < 1e-9 && (along_u[1] - 103.0).abs() < 1e-9);
        // The diagonal pair: long axis 18, short 10, so √8 either side along (1, 1)/√2, less
        // for the overlap of a union 1.33 times one drone.
        let diagonal: Vec<&Detection> = out.detections.iter().filter(|d| d.area == 30).collect();
        assert_eq!(diagonal.len(), 2);
        let correction = overlap_correction(60.0 / 45.0);
        assert!((0.6..0.8).contains(&correction), "{correction}");
        let h = 8f64.sqrt() / 2f64.sqrt() * correction;
        for d in diagonal {
            assert!(
                ((d.u - 100.0).abs() - h).abs() < 1e-9 && (d.u - 100.0 - (d.v - 50.0)).abs() < 1e-9
            );
            assert_eq!(d.spread, [10.0, 0.0, 10.0]);
        }
        // The round blob as it was.
        assert_eq!(out.detections.iter().filter(|d| d.area == 60).count(), 1);
        // Too few blobs to tell what one drone looks like: all kept as they are.
        let few = [blob(40, round), blob(90, [30.0, 0.0, 10.0])];
        assert_eq!(separate_merged(&few).detections, few.to_vec());
    }

    #[test]
    fn background_frames_spread_over_the_clip() {
        assert_eq!(background_indices(100, 4), vec![12, 37, 62, 87]);
        assert_eq!(background_indices(3, 25), vec![0, 1, 2]);
        assert_eq!(background_indices(1, 25), vec![0]);
        assert!(background_indices(0, 25).is_empty());
        let idx = background_indices(4501, 25);
        assert_eq!(idx.len(), 25);
        assert!(idx.windows(2).all(|w| w[0] < w[1]) && *idx.last().unwrap() < 4501);
    }
}
