//! The output of a YOLO-style detection model, read as drones: the layout of its output
//! tensor, candidate boxes above a confidence, non-maximum suppression, and the way back from
//! the model's letterboxed input to the frame. Pure functions: the inference itself is in
//! `onnx` (cargo feature `onnx`).
//!
//! Two layouts are read, told apart by shape (a model proposes far more boxes than it has
//! attributes per box):
//! - rows, `[1, boxes, 5 + classes]`: centre x, centre y, width, height, objectness, class
//!   scores (YOLOv5, v6, v7); a box's score is objectness × its best class score;
//! - columns, `[1, 4 + classes, boxes]`: centre x, centre y, width, height, class scores
//!   (YOLOv8 and later); a box's score is its best class score.
//!
//! Coordinates are in the model's input pixels, continuous (pixel i spans [i, i + 1)).

use crate::detect::Detection;

/// Settings of the model detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YoloSettings {
    /// Smallest score a box needs to be a drone.
    pub confidence: f32,
    /// A box overlapping a better-scored one by more than this intersection over union is the
    /// same drone.
    pub iou: f32,
}

impl Default for YoloSettings {
    /// The thresholds YOLO models are usually run with.
    fn default() -> Self {
        YoloSettings {
            confidence: 0.25,
            iou: 0.45,
        }
    }
}

/// A box proposed by the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Centre, model pixels.
    pub cx: f32,
    /// Centre, model pixels.
    pub cy: f32,
    /// Width, model pixels.
    pub w: f32,
    /// Height, model pixels.
    pub h: f32,
    /// Confidence, 0 to 1.
    pub score: f32,
}

/// How the boxes lie in the output tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// One row of `attributes` per box, objectness at attribute 4.
    Rows {
        /// Boxes proposed.
        boxes: usize,
        /// Values per box: 4 for the box, objectness, class scores.
        attributes: usize,
    },
    /// One column per box, no objectness.
    Columns {
        /// Values per box: 4 for the box, class scores.
        attributes: usize,
        /// Boxes proposed.
        boxes: usize,
    },
}

/// An output this module cannot read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum YoloError {
    /// The output tensor's shape is neither layout.
    #[error(
        "the model's output has shape {shape:?}: expected [1, boxes, 5 + classes] \
         (YOLOv5–v7) or [1, 4 + classes, boxes] (YOLOv8)"
    )]
    Shape {
        /// The shape found.
        shape: Vec<usize>,
    },
}

/// The layout of an output of shape `shape` (`[1, a, b]` or `[a, b]`).
///
/// # Errors
/// Another rank, a batch other than 1, or too few attributes per box.
pub fn layout(shape: &[usize]) -> Result<Layout, YoloError> {
    let bad = || YoloError::Shape {
        shape: shape.to_vec(),
    };
    let (a, b) = match shape {
        [1, a, b] | [a, b] => (*a, *b),
        _ => return Err(bad()),
    };
    if a >= b {
        // Rows need the box, objectness and at least one class.
        (b >= 6).then_some(Layout::Rows {
            boxes: a,
            attributes: b,
        })
    } else {
        (a >= 5).then_some(Layout::Columns {
            attributes: a,
            boxes: b,
        })
    }
    .ok_or_else(bad)
}

/// The boxes of `output` (laid out as `layout` says) scoring at least `confidence`, with a
/// positive finite size. Values missing from a short `output` are read as nothing found.
pub fn candidates(output: &[f32], layout: Layout, confidence: f32) -> Vec<Candidate> {
    let (boxes, attributes) = match layout {
        Layout::Rows { boxes, attributes } | Layout::Columns { attributes, boxes } => {
            (boxes, attributes)
        }
    };
    let at = |i: usize, k: usize| {
        let index = match layout {
            Layout::Rows { .. } => i * attributes + k,
            Layout::Columns { .. } => k * boxes + i,
        };
        output.get(index).copied().unwrap_or(f32::NAN)
    };
    let first_class = match layout {
        Layout::Rows { .. } => 5,
        Layout::Columns { .. } => 4,
    };
    (0..boxes)
        .filter_map(|i| {
            let class = (first_class..attributes)
                .map(|k| at(i, k))
                .fold(f32::NEG_INFINITY, f32::max);
            let score = match layout {
                Layout::Rows { .. } => at(i, 4) * class,
                Layout::Columns { .. } => class,
            };
            let c = Candidate {
                cx: at(i, 0),
                cy: at(i, 1),
                w: at(i, 2),
                h: at(i, 3),
                score,
            };
            let sane = [c.cx, c.cy, c.w, c.h].iter().all(|v| v.is_finite());
            (sane && c.w > 0.0 && c.h > 0.0 && score >= confidence).then_some(c)
        })
        .collect()
}

/// Intersection over union of two boxes.
pub fn iou(a: &Candidate, b: &Candidate) -> f32 {
    let overlap = |ac: f32, aw: f32, bc: f32, bw: f32| {
        let lo = (ac - aw / 2.0).max(bc - bw / 2.0);
        let hi = (ac + aw / 2.0).min(bc + bw / 2.0);
        (hi - lo).max(0.0)
    };
    let inter = overlap(a.cx, a.w, b.cx, b.w) * overlap(a.cy, a.h, b.cy, b.h);
    let union = a.w * a.h + b.w * b.h - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Greedy non-maximum suppression: the best box is kept and every box overlapping it by more
/// than `threshold` is dropped, then the best of the rest, and so on. Best first.
pub fn nms(mut boxes: Vec<Candidate>, threshold: f32) -> Vec<Candidate> {
    boxes.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for c in boxes {
        if kept.iter().all(|k| iou(k, &c) <= threshold) {
            kept.push(c);
        }
    }
    kept
}

/// How a frame is fitted into a model's fixed input: scaled by one factor, keeping its aspect,
/// and centred with padding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Model pixels per frame pixel.
    pub scale: f32,
    /// Padding left of the frame, model pixels.
    pub pad_x: f32,
    /// Padding above the frame, model pixels.
    pub pad_y: f32,
    /// The frame's size scaled, model pixels (rounded).
    pub scaled: (u32, u32),
    /// The frame's size, pixels.
    pub frame: (u32, u32),
}

impl Letterbox {
    /// The fit of a `frame` (width, height) into a model `input` (width, height).
    pub fn fit(frame: (u32, u32), input: (u32, u32)) -> Letterbox {
        let (fw, fh) = (frame.0.max(1) as f32, frame.1.max(1) as f32);
        let (iw, ih) = (input.0 as f32, input.1 as f32);
        let scale = (iw / fw).min(ih / fh);
        let scaled = (
            ((fw * scale).round() as u32).clamp(1, input.0.max(1)),
            ((fh * scale).round() as u32).clamp(1, input.1.max(1)),
        );
        Letterbox {
            scale,
            pad_x: ((input.0 - scaled.0) / 2) as f32,
            pad_y: ((input.1 - scaled.1) / 2) as f32,
            scaled,
            frame: (frame.0.max(1), frame.1.max(1)),
        }
    }

    /// A model box in frame pixels.
    pub fn to_frame(&self, c: &Candidate) -> Candidate {
        // The scaled size is rounded: map by it, not by the nominal scale.
        let kx = self.frame.0 as f32 / self.scaled.0 as f32;
        let ky = self.frame.1 as f32 / self.scaled.1 as f32;
        Candidate {
            cx: (c.cx - self.pad_x) * kx,
            cy: (c.cy - self.pad_y) * ky,
            w: c.w * kx,
            h: c.h * ky,
            score: c.score,
        }
    }
}

/// A box in frame pixels as a detection in a frame of `size` (width, height): the centre in
/// the detector's convention (pixel centres at whole numbers), the box clipped to the frame,
/// the box's area as the area, the score as the contrast. `None` for a box outside the frame.
pub fn to_detection(c: &Candidate, size: (u32, u32)) -> Option<Detection> {
    let (w, h) = (size.0 as f32, size.1 as f32);
    let x0 = (c.cx - c.w / 2.0).max(0.0);
    let y0 = (c.cy - c.h / 2.0).max(0.0);
    let x1 = (c.cx + c.w / 2.0).min(w);
    let y1 = (c.cy + c.h / 2.0).min(h);
    let inside = (0.0..w).contains(&c.cx) && (0.0..h).contains(&c.cy);
    if !(inside && x1 > x0 && y1 > y0) {
        return None;
    }
    let last = |hi: f32, n: u32| ((hi.ceil() as u32).max(1) - 1).min(n.saturating_sub(1));
    Some(Detection {
        u: f64::from(c.cx) - 0.5,
        v: f64::from(c.cy) - 0.5,
        area: ((c.w * c.h).round() as u32).max(1),
        bbox: [x0 as u32, y0 as u32, last(x1, size.0), last(y1, size.1)],
        contrast: f64::from(c.score),
        // The spread of a uniform box.
        spread: [
            f64::from(c.w).powi(2) / 12.0,
            0.0,
            f64::from(c.h).powi(2) / 12.0,
        ],
    })
}

/// The drones in one model output: candidates, suppression, back to the letterboxed frame's
/// pixels.
pub fn detections(
    output: &[f32],
    layout: Layout,
    letterbox: &Letterbox,
    settings: &YoloSettings,
) -> Vec<Detection> {
    nms(
        candidates(output, layout, settings.confidence),
        settings.iou,
    )
    .iter()
    .filter_map(|c| to_detection(&letterbox.to_frame(c), letterbox.frame))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(cx: f32, cy: f32, w: f32, score: f32) -> Candidate {
        Candidate {
            cx,
            cy,
            w,
            h: w,
            score,
        }
    }

    #[test]
    fn both_layouts_are_told_apart_by_shape() {
        assert_eq!(
            layout(&[1, 8400, 85]),
            Ok(Layout::Rows {
                boxes: 8400,
                attributes: 85
            })
        );
        assert_eq!(
            layout(&[1, 5, 8400]),
            Ok(Layout::Columns {
                attributes: 5,
                boxes: 8400
            })
        );
        assert_eq!(
            layout(&[300, 6]),
            Ok(Layout::Rows {
                boxes: 300,
                attributes: 6
            })
        );
        for bad in [
            &[2, 100, 6][..],
            &[1, 100, 5],
            &[1, 4, 100],
            &[100],
            &[1, 1, 100, 6],
        ] {
            let err = layout(bad).unwrap_err();
            assert!(err.to_string().contains(&format!("{bad:?}")), "{err}");
        }
    }

    #[test]
    fn rows_score_objectness_times_class_and_columns_the_class() {
        // Two boxes as rows: cx, cy, w, h, objectness, class 0, class 1.
        let rows = [
            10.0, 20.0, 4.0, 4.0, 0.9, 0.2, 0.8, //
            50.0, 60.0, 4.0, 4.0, 0.3, 0.5, 0.5,
        ];
        let l = Layout::Rows {
            boxes: 2,
            attributes: 7,
        };
        let found = candidates(&rows, l, 0.25);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!((found[0].score - 0.72).abs() < 1e-6 && found[0].cx == 10.0);
        // The same two boxes as columns (no objectness): x, y, w, h, class.
        let columns = [
            10.0, 50.0, 20.0, 60.0, 4.0, 4.0, 4.0, 4.0, 0.8, 0.1, //
        ];
        let found = candidates(
            &columns,
            Layout::Columns {
                attributes: 5,
                boxes: 2,
            },
            0.25,
        );
        assert_eq!(found, vec![cand(10.0, 20.0, 4.0, 0.8)]);
        // Degenerate and short outputs find nothing rather than failing.
        let degenerate = [
            1.0,
            1.0,
            0.0,
            4.0,
            1.0,
            1.0,
            f32::NAN,
            1.0,
            4.0,
            4.0,
            1.0,
            1.0,
        ];
        let l = Layout::Rows {
            boxes: 2,
            attributes: 6,
        };
        assert!(candidates(&degenerate, l, 0.25).is_empty());
        assert!(candidates(&[1.0, 2.0], l, 0.25).is_empty());
    }

    #[test]
    fn suppression_keeps_the_best_of_each_drone() {
        let boxes = vec![
            cand(10.0, 10.0, 8.0, 0.6),
            cand(11.0, 10.0, 8.0, 0.9),
            cand(30.0, 10.0, 8.0, 0.5),
            cand(10.0, 12.0, 8.0, 0.7),
        ];
        let kept = nms(boxes, 0.45);
        assert_eq!(
            kept,
            vec![cand(11.0, 10.0, 8.0, 0.9), cand(30.0, 10.0, 8.0, 0.5)]
        );
        assert!(
            (iou(&cand(0.0, 0.0, 2.0, 1.0), &cand(1.0, 0.0, 2.0, 1.0)) - 1.0 / 3.0).abs() < 1e-6
        );
        assert_eq!(
            iou(&cand(0.0, 0.0, 2.0, 1.0), &cand(5.0, 0.0, 2.0, 1.0)),
            0.0
        );
    }

    #[test]
    fn the_letterbox_maps_model_boxes_back_to_the_frame() {
        // An 800×600 frame in a 640×640 input: scale 0.8, 80 px of padding above and below.
        let lb = Letterbox::fit((800, 600), (640, 640));
        assert_eq!(lb.scaled, (640, 480));
        assert_eq!((lb.pad_x, lb.pad_y), (0.0, 80.0));
        let back = lb.to_frame(&cand(320.0, 320.0, 16.0, 0.9));
        assert!((back.cx - 400.0).abs() < 1e-3 && (back.cy - 300.0).abs() < 1e-3);
        assert!((back.w - 20.0).abs() < 1e-3);
        let d = to_detection(&back, (800, 600)).unwrap();
        assert!((d.u - 399.5).abs() < 1e-3 && (d.v - 299.5).abs() < 1e-3);
        assert_eq!(d.bbox, [390, 290, 409, 309]);
        assert_eq!(d.area, 400);
        // A box in the padding is no drone; one across the edge is clipped.
        assert_eq!(
            to_detection(&lb.to_frame(&cand(320.0, 20.0, 8.0, 0.9)), (800, 600)),
            None
        );
        let edge = to_detection(&cand(2.0, 300.0, 10.0, 0.9), (800, 600)).unwrap();
        assert_eq!(edge.bbox[0], 0);
        // The whole path: output rows to detections.
        let rows = [
            320.0, 320.0, 16.0, 16.0, 0.9, 1.0, 322.0, 320.0, 16.0, 16.0, 0.8, 1.0,
        ];
        let l = Layout::Rows {
            boxes: 2,
            attributes: 6,
        };
        let found = detections(&rows, l, &lb, &YoloSettings::default());
        assert_eq!(found.len(), 1);
        assert!((found[0].u - 399.5).abs() < 1e-3);
    }
}
