//! The stereo front end's steps between decoding and tracking, frame by frame: which frames
//! make the background, the detector of each camera, and a frame's detections to world points.
//! The caller decodes the frames (in whatever order and on whatever threads it likes: the two
//! cameras are independent until matching) and feeds the points to
//! [`crate::track::tracks_from_detections`].

use image::GrayImage;

use crate::Params;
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
    /// Detections left out as merged images of several drones (both cameras).
    pub merged: usize,
}

/// A blob larger than this many times the median blob of its image is several drones whose
/// images touch: its centroid is no drone's position, so it is left out and their tracks coast
/// through the few frames until the images part (one drone's image varies far less in area
/// between drones at the swarm's depth).
pub const MERGED_AREA_RATIO: f64 = 1.6;

/// Fewest blobs in an image for its median to say what one drone looks like.
const MERGED_MIN_BLOBS: usize = 3;

/// The detections without merged blobs (see [`MERGED_AREA_RATIO`]), and how many were left out.
pub fn without_merged(detections: &[Detection]) -> (Vec<Detection>, usize) {
    if detections.len() < MERGED_MIN_BLOBS {
        return (detections.to_vec(), 0);
    }
    let mut areas: Vec<u32> = detections.iter().map(|d| d.area).collect();
    areas.sort_unstable();
    let limit = MERGED_AREA_RATIO * f64::from(areas[areas.len() / 2]);
    let kept: Vec<Detection> = detections
        .iter()
        .filter(|d| f64::from(d.area) <= limit)
        .cloned()
        .collect();
    let dropped = detections.len() - kept.len();
    (kept, dropped)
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

/// The world points of one stereo frame at time `t` (merged blobs left out), and adds its
/// counts to `stats`.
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
    let (left, merged_left) = without_merged(left);
    let (right, merged_right) = without_merged(right);
    stats.merged += merged_left + merged_right;
    let matches = match_stereo(rig, &left, &right, settings);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(area: u32) -> Detection {
        Detection {
            u: 0.0,
            v: 0.0,
            area,
            bbox: [0, 0, 0, 0],
            contrast: 60.0,
        }
    }

    #[test]
    fn merged_blobs_are_left_out() {
        let dets: Vec<Detection> = [40, 44, 38, 81, 42, 50].map(blob).to_vec();
        let (kept, dropped) = without_merged(&dets);
        assert_eq!(dropped, 1);
        assert!(kept.iter().all(|d| d.area != 81));
        // Too few blobs to tell what one drone looks like: all kept.
        assert_eq!(without_merged(&[blob(40), blob(90)]).1, 0);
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
