//! The model detector: a YOLO-style ONNX model, run by tract (pure Rust, no native runtime),
//! behind the same [`Detector`] trait as the classical detector. Built with the cargo feature
//! `onnx`.
//!
//! The model takes one image `[1, 1 or 3, height, width]` of fixed size, values 0 to 1 (a gray
//! frame is repeated over three channels). A frame of another size is letterboxed into it
//! (scaled keeping its aspect, padded with gray 114, as YOLO models are trained). The output
//! is read as [`crate::yolo`] describes.

use std::borrow::Cow;
use std::path::Path;
use std::sync::Arc;

use image::GrayImage;
use tract_onnx::prelude::*;

use crate::detect::{DetectError, Detection, Detector};
use crate::yolo::{Layout, Letterbox, YoloSettings, detections, layout};

/// The padding gray of a letterboxed input.
const PAD_GRAY: u8 = 114;

/// A model ready to run, shared by the detectors of both cameras.
pub struct OnnxModel {
    plan: Arc<TypedRunnableModel>,
    channels: usize,
    width: u32,
    height: u32,
    layout: Layout,
    path: String,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel")
            .field("path", &self.path)
            .field("input", &(self.channels, self.height, self.width))
            .field("layout", &self.layout)
            .finish()
    }
}

/// A model file that cannot serve as a detector.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("detector model {path}: {detail}")]
pub struct OnnxError {
    /// The file named.
    pub path: String,
    /// What is wrong with it.
    pub detail: String,
}

impl OnnxModel {
    /// Loads and optimises the model in `path`, and runs it once on a blank image to check
    /// its output before any clip is read.
    ///
    /// # Errors
    /// A file that is not an ONNX model tract can run, an input that is not one fixed-size
    /// image, or an output in neither YOLO layout.
    pub fn load(path: &Path) -> Result<OnnxModel, OnnxError> {
        let fail = |detail: String| OnnxError {
            path: path.display().to_string(),
            detail,
        };
        let model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| fail(format!("not an ONNX model that can be run: {e}")))?;
        let fact = model
            .input_fact(0)
            .map_err(|e| fail(format!("no input: {e}")))?;
        let shape = fact.shape.as_concrete_finite().ok().flatten();
        let Some(&[1, channels, height, width]) = shape.as_deref() else {
            return Err(fail(format!(
                "its input must be one image of fixed size, [1, 1 or 3, height, width]; it is \
                 {fact:?}"
            )));
        };
        if !(channels == 1 || channels == 3) || height == 0 || width == 0 {
            return Err(fail(format!(
                "its input must have 1 or 3 channels and a size; it is [1, {channels}, \
                 {height}, {width}]"
            )));
        }
        let (Ok(h), Ok(w)) = (u32::try_from(height), u32::try_from(width)) else {
            return Err(fail(format!("its input of {height}×{width} is too large")));
        };
        let plan = model
            .with_input_fact(0, f32::fact([1, channels, height, width]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| fail(format!("cannot be prepared to run: {e}")))?;
        let blank = Tensor::from_shape(
            &[1, channels, height, width],
            &vec![0f32; channels * height * width],
        )
        .map_err(|e| fail(e.to_string()))?;
        let outputs = plan
            .run(tvec![blank.into()])
            .map_err(|e| fail(format!("fails to run: {e}")))?;
        let output = outputs
            .first()
            .ok_or_else(|| fail("it has no output".to_string()))?;
        let layout = layout(output.shape()).map_err(|e| fail(e.to_string()))?;
        Ok(OnnxModel {
            plan,
            channels,
            width: w,
            height: h,
            layout,
            path: path.display().to_string(),
        })
    }

    /// The file the model came from.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The model's input size: width, height.
    pub fn input_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The model's raw output on `frame`, and how `frame` was fitted into its input.
    fn infer(&self, frame: &GrayImage) -> Result<(Vec<f32>, Letterbox), DetectError> {
        let letterbox = Letterbox::fit(frame.dimensions(), (self.width, self.height));
        // A frame of the input's size goes in as it is; any other is scaled and padded.
        let input = if frame.dimensions() == (self.width, self.height) {
            Cow::Borrowed(frame)
        } else {
            let mut canvas =
                GrayImage::from_pixel(self.width, self.height, image::Luma([PAD_GRAY]));
            let scaled = image::imageops::resize(
                frame,
                letterbox.scaled.0,
                letterbox.scaled.1,
                image::imageops::FilterType::Triangle,
            );
            image::imageops::replace(
                &mut canvas,
                &scaled,
                i64::from(letterbox.pad_x as u32),
                i64::from(letterbox.pad_y as u32),
            );
            Cow::Owned(canvas)
        };
        let plane = input.as_raw().len();
        let mut data: Vec<f32> = Vec::with_capacity(plane * self.channels);
        data.extend(input.as_raw().iter().map(|&p| f32::from(p) / 255.0));
        for _ in 1..self.channels {
            data.extend_from_within(..plane);
        }
        let shape = (1, self.channels, self.height as usize, self.width as usize);
        let fail = |e: TractError| DetectError(format!("model {}: {e}", self.path));
        let tensor: Tensor = tract_ndarray::Array4::from_shape_vec(shape, data)
            .map_err(|e| fail(e.into()))?
            .into();
        let outputs = self.plan.run(tvec![tensor.into()]).map_err(fail)?;
        let output = outputs
            .first()
            .ok_or_else(|| DetectError(format!("model {}: no output", self.path)))?
            .cast_to::<f32>()
            .map_err(fail)?;
        let values = output
            .to_plain_array_view::<f32>()
            .map_err(fail)?
            .iter()
            .copied()
            .collect();
        Ok((values, letterbox))
    }
}

/// The model detector of one camera.
#[derive(Debug, Clone)]
pub struct OnnxDetector {
    model: Arc<OnnxModel>,
    settings: YoloSettings,
}

impl OnnxDetector {
    /// A detector running `model` with `settings`.
    pub fn new(model: Arc<OnnxModel>, settings: YoloSettings) -> OnnxDetector {
        OnnxDetector { model, settings }
    }
}

impl Detector for OnnxDetector {
    fn detect(&mut self, frame: &GrayImage) -> Result<Vec<Detection>, DetectError> {
        let (output, letterbox) = self.model.infer(frame)?;
        Ok(detections(
            &output,
            self.model.layout,
            &letterbox,
            &self.settings,
        ))
    }
}
