//! The stereo front end on a clip: each camera decoded and detected on a thread of its own
//! (the cameras are independent until matching), the two streams matched and triangulated
//! frame by frame on the calling thread, then tracked.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use image::GrayImage;
use swarmtopo_pipeline::analysis::AnalysisError;
use swarmtopo_pipeline::analysis::track_and_settle;
use swarmtopo_pipeline::clip::{Clip, ClipError};
use swarmtopo_pipeline::detect::Detection;
use swarmtopo_pipeline::vision::{
    DetectorKind, FrontStats, detections, frame_points, match_settings,
};
use swarmtopo_pipeline::{Params, Tracks};

use crate::analyze::InputError;

/// Frames each camera's thread may run ahead of the matching.
const AHEAD: usize = 16;

type SideResult = Result<Vec<Detection>, ClipError>;

/// The 3D tracks of a clip's drones found by `detector`, and what the front end saw.
/// `progress(fraction)` is called as frames are matched; `cancel` is checked at every frame.
///
/// # Errors
/// An image that does not decode or a detector that fails on it (naming the entry), or
/// cancellation.
pub fn tracks_from_clip(
    clip: &Clip,
    params: &Params,
    detector: &DetectorKind,
    progress: &mut dyn FnMut(f64),
    cancel: &AtomicBool,
) -> Result<(Tracks, FrontStats), InputError> {
    let settings = match_settings(params);
    let n = clip.frames.len();
    // A camera's thread ends when the matching stops listening (its receiver is dropped on
    // any early return), at cancellation, or at the clip's end.
    let (points, mut stats) = std::thread::scope(|s| {
        let mut sides: Vec<Receiver<SideResult>> = Vec::new();
        for right in [false, true] {
            let (tx, rx) = sync_channel(AHEAD);
            sides.push(rx);
            s.spawn(move || side(clip, right, params, detector, cancel, &tx));
        }
        let mut stats = FrontStats::default();
        let mut points = Vec::new();
        let step = (n / 100).max(1);
        for (k, frame) in clip.frames.iter().enumerate() {
            let (Ok(left), Ok(right)) = (sides[0].recv(), sides[1].recv()) else {
                // A camera's thread stopped without an answer: it saw the cancellation.
                return Err(AnalysisError::Cancelled("detect").into());
            };
            let (left, right) = (left?, right?);
            points.extend(frame_points(
                &clip.rig, frame.t, &left, &right, &settings, &mut stats,
            ));
            if k % step == 0 {
                progress(k as f64 / n as f64);
            }
        }
        Ok::<_, InputError>((points, stats))
    })?;
    if cancel.load(Ordering::Relaxed) {
        return Err(AnalysisError::Cancelled("track").into());
    }
    let (tracks, tracker) = track_and_settle(&detections(points), params, cancel)?;
    stats.tracker = tracker;
    Ok((tracks, stats))
}

/// One camera: the frames its detector starts from (the background's), then every frame
/// decoded and detected in order, sent to the matching.
fn side(
    clip: &Clip,
    right: bool,
    params: &Params,
    kind: &DetectorKind,
    cancel: &AtomicBool,
    tx: &SyncSender<SideResult>,
) {
    let stopped = || cancel.load(Ordering::Relaxed);
    let n = clip.frames.len();
    let mut images = clip.images();
    let mut kept: HashMap<usize, GrayImage> = HashMap::new();
    for k in kind.background_indices(n, params) {
        if stopped() {
            return;
        }
        match images.decode_gray(&clip.frames[k], right) {
            Ok(img) => {
                kept.insert(k, img);
            }
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        }
    }
    let frames: Vec<&GrayImage> = kept.values().collect();
    let Some(mut detector) = kind.detector(&frames, params) else {
        let entry = clip
            .frames
            .first()
            .map(|f| f.entry(right).to_string())
            .unwrap_or_default();
        let _ = tx.send(Err(ClipError::Image {
            entry,
            detail: "the frames of one camera differ in size".to_string(),
        }));
        return;
    };
    drop(frames);
    for (k, frame) in clip.frames.iter().enumerate() {
        if stopped() {
            return;
        }
        let img = match kept.remove(&k) {
            Some(img) => img,
            None => match images.decode_gray(frame, right) {
                Ok(img) => img,
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            },
        };
        let found = detector.detect(&img).map_err(|e| ClipError::Image {
            entry: frame.entry(right).to_string(),
            detail: e.to_string(),
        });
        if tx.send(found).is_err() {
            return;
        }
    }
}

/// Decodes every image of a clip on the same two threads, nothing else: the yardstick the
/// front end's speed is measured against. Returns the number of images.
///
/// # Errors
/// An image that does not decode.
pub fn decode_only(clip: &Clip) -> Result<usize, ClipError> {
    std::thread::scope(|s| {
        let handles: Vec<_> = [false, true]
            .into_iter()
            .map(|right| {
                s.spawn(move || -> Result<usize, ClipError> {
                    let mut images = clip.images();
                    for f in &clip.frames {
                        std::hint::black_box(images.decode_gray(f, right)?);
                    }
                    Ok(clip.frames.len())
                })
            })
            .collect();
        let mut total = 0;
        for h in handles {
            total += h.join().unwrap_or(Ok(0))?;
        }
        Ok(total)
    })
}
