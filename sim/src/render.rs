//! Stereo clips of a simulated flight: what a rectified camera pair looking down at the swarm
//! would record, written as a stereo clip archive.
//!
//! The scene: a textured static ground (value noise over three scales and a paving pattern,
//! a function of the world position, so both cameras see the same ground with the right
//! parallax), optional static occluders (opaque boards between the swarm and the camera), and
//! each drone drawn as a small quadrotor (body, two crossed arms, four rotor discs) lying in
//! the plane of its altitude, turned to its heading, with perspective size, anti-aliased by
//! 4×4 supersampling. Each frame gets Gaussian sensor noise.
//!
//! The rig hangs `camera_height_m` above the flight altitude, centred over the arena, looking
//! straight down; the right camera is the left one moved by the baseline along world x. Unless
//! a field of view is given, the focal length is the largest that keeps every drone of the
//! flight inside both images.

use std::io::{Seek, Write};

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swarmtopo_pipeline::Tracks;
use swarmtopo_pipeline::stereo::{Pose, Rig};
use swarmtopo_pipeline::tracks::tracks_to_csv;

use crate::SimRun;

/// Image encoding of the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    /// PNG (lossless, larger).
    Png,
    /// JPEG at this quality (1–100).
    Jpeg(u8),
}

impl FrameFormat {
    /// The file extension of a frame.
    pub fn extension(self) -> &'static str {
        match self {
            FrameFormat::Png => "png",
            FrameFormat::Jpeg(_) => "jpg",
        }
    }
}

/// How a clip is rendered. [`RenderConfig::default`] is the paper's 800×800 at 4 m.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// Height of the left camera above the flight altitude, metres (the camera distance).
    pub camera_height_m: f64,
    /// Distance between the two cameras, metres.
    pub baseline_m: f64,
    /// Width and height of each image, pixels.
    pub size_px: u32,
    /// Full horizontal field of view, degrees; `None` fits the flight.
    pub fov_deg: Option<f64>,
    /// Frame encoding.
    pub format: FrameFormat,
    /// Rotor tip to rotor tip, metres.
    pub drone_span_m: f64,
    /// Standard deviation of the per-pixel sensor noise, gray levels.
    pub noise_gray: f64,
    /// Number of static occluders (boards between the swarm and the camera).
    pub occluders: usize,
    /// Side of each occluder, metres.
    pub occluder_m: f64,
    /// Seed of the ground texture, occluder places and sensor noise.
    pub seed: u64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            camera_height_m: 4.0,
            baseline_m: 0.6,
            size_px: 800,
            fov_deg: None,
            format: FrameFormat::Jpeg(90),
            drone_span_m: 0.2,
            noise_gray: 2.0,
            occluders: 0,
            occluder_m: 1.0,
            seed: 1,
        }
    }
}

/// Why a clip could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A setting out of range.
    #[error("{field}: {detail}")]
    Setting {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// The flight has no samples.
    #[error("the flight has no samples to render")]
    Empty,
    /// Writing the archive failed.
    #[error("writing the clip: {0}")]
    Write(String),
}

/// What was rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSummary {
    /// The rig written to `rig.json`.
    pub rig: Rig,
    /// Stereo pairs.
    pub frames: usize,
    /// Drone images (over both cameras) hidden at least partly by an occluder.
    pub occluded: usize,
}

/// Gray levels of the scene.
const DRONE_BODY: f32 = 35.0;
const DRONE_ROTOR: f32 = 60.0;
const OCCLUDER: f32 = 235.0;
/// Drones and occluders must stay this far inside each image, pixels.
const MARGIN_PX: f64 = 6.0;

/// A static opaque board, horizontal, at height `z` (world), centred at (x, y).
#[derive(Debug, Clone, Copy)]
struct Occluder {
    x: f64,
    y: f64,
    z: f64,
    half: f64,
}

/// The rendered scene: the rig and what does not move.
struct Scene {
    rig: Rig,
    right_pose: Pose,
    occluders: Vec<Occluder>,
    /// Background (ground and occluders) of each camera, gray levels.
    background: [Vec<f32>; 2],
    /// Occluder mask of each camera.
    occluded: [Vec<bool>; 2],
    span: f64,
}

/// Renders the flight's true positions as a clip archive (zip) into `out`: `rig.json`,
/// `left/NNNNNN.ext`, `right/NNNNNN.ext`, `truth.json` and `truth_tracks.csv` (the true
/// positions at every frame). Frame k shows the flight's k-th sample, at t = k / fps, where
/// fps is the flight's sampling rate.
///
/// # Errors
/// A setting out of range, an empty flight, or a failed write.
pub fn render_clip<W: Write + Seek>(
    run: &SimRun,
    fps: f64,
    altitude_m: f64,
    cfg: &RenderConfig,
    out: W,
) -> Result<RenderSummary, RenderError> {
    check(cfg, fps)?;
    let truth = &run.truth_tracks;
    let frames = truth
        .tracks
        .iter()
        .map(|t| t.points.len())
        .max()
        .unwrap_or(0);
    if frames == 0 {
        return Err(RenderError::Empty);
    }
    let scene = Scene::new(truth, fps, altitude_m, cfg);
    let mut zip = zip::ZipWriter::new(out);
    let text = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let werr = |e: &dyn std::fmt::Display| RenderError::Write(e.to_string());
    for (name, body) in [
        ("rig.json", rig_json(&scene.rig)),
        ("truth.json", run.truth.to_json()),
        ("truth_tracks.csv", tracks_to_csv(truth)),
    ] {
        zip.start_file(name, text).map_err(|e| werr(&e))?;
        zip.write_all(body.as_bytes()).map_err(|e| werr(&e))?;
    }
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 8);
    let mut occluded = 0;
    let batch = 8 * threads;
    let mut k0 = 0;
    while k0 < frames {
        let k1 = (k0 + batch).min(frames);
        let per = (k1 - k0).div_ceil(threads);
        let rendered: Vec<(Vec<u8>, Vec<u8>, usize)> = std::thread::scope(|s| {
            let handles: Vec<_> = (k0..k1)
                .step_by(per)
                .map(|a| {
                    let scene = &scene;
                    s.spawn(move || {
                        (a..(a + per).min(k1))
                            .map(|k| scene.frame(truth, k, cfg))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_default())
                .collect()
        });
        for (k, (left, right, hidden)) in (k0..k1).zip(rendered) {
            occluded += hidden;
            for (side, bytes) in [("left", left), ("right", right)] {
                zip.start_file(format!("{side}/{k:06}.{}", cfg.format.extension()), stored)
                    .map_err(|e| werr(&e))?;
                zip.write_all(&bytes).map_err(|e| werr(&e))?;
            }
        }
        k0 = k1;
    }
    zip.finish().map_err(|e| werr(&e))?;
    Ok(RenderSummary {
        rig: scene.rig,
        frames,
        occluded,
    })
}

fn check(cfg: &RenderConfig, fps: f64) -> Result<(), RenderError> {
    let bad = |field, detail: &str| {
        Err(RenderError::Setting {
            field,
            detail: detail.to_string(),
        })
    };
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !positive(cfg.camera_height_m) {
        return bad("camera_height_m", "must be a positive number of metres");
    }
    if !positive(cfg.baseline_m) {
        return bad("baseline_m", "must be a positive number of metres");
    }
    if !(16..=8192).contains(&cfg.size_px) {
        return bad("size_px", "must be 16 to 8192 pixels");
    }
    if let Some(f) = cfg.fov_deg
        && !(f.is_finite() && f > 1.0 && f < 170.0)
    {
        return bad("fov_deg", "must be between 1 and 170 degrees");
    }
    if let FrameFormat::Jpeg(q) = cfg.format
        && !(1..=100).contains(&q)
    {
        return bad("format", "JPEG quality must be 1 to 100");
    }
    if !positive(cfg.drone_span_m) || cfg.drone_span_m >= cfg.camera_height_m {
        return bad(
            "drone_span_m",
            "must be positive and below the camera height",
        );
    }
    if !(cfg.noise_gray.is_finite() && cfg.noise_gray >= 0.0) {
        return bad("noise_gray", "must be zero or more");
    }
    if !positive(cfg.occluder_m) {
        return bad("occluder_m", "must be a positive number of metres");
    }
    if !positive(fps) {
        return bad("fps", "must be a positive frame rate");
    }
    Ok(())
}

fn rig_json(rig: &Rig) -> String {
    let r = rig.left_to_world.rotation;
    let t = rig.left_to_world.translation;
    serde_json::json!({
        "fps": rig.fps,
        "width": rig.width,
        "height": rig.height,
        "focal_px": rig.focal_px,
        "cx": rig.cx,
        "cy": rig.cy,
        "baseline_m": rig.baseline_m,
        "left_to_world": {
            "rotation": [[r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                         [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                         [r[(2, 0)], r[(2, 1)], r[(2, 2)]]],
            "translation": [t.x, t.y, t.z],
        },
    })
    .to_string()
}

/// Value noise: a smooth random field with features about one unit across.
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let hash = |i: i64, j: i64| -> f64 {
        let mut h = seed
            ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        h ^= h >> 33;
        h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
        h ^= h >> 33;
        (h >> 11) as f64 / (1u64 << 53) as f64
    };
    let (i, j) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = (x - x.floor(), y - y.floor());
    let s = |f: f64| f * f * (3.0 - 2.0 * f);
    let (sx, sy) = (s(fx), s(fy));
    let a = hash(i, j) + sx * (hash(i + 1, j) - hash(i, j));
    let b = hash(i, j + 1) + sx * (hash(i + 1, j + 1) - hash(i, j + 1));
    a + sy * (b - a)
}

/// The ground's gray level at world (x, y): grass-like noise over three scales and paving
/// joints every 1.2 m.
fn ground(seed: u64, x: f64, y: f64) -> f32 {
    let n = 0.5 * value_noise(seed, x / 2.0, y / 2.0)
        + 0.3 * value_noise(seed ^ 1, x / 0.5, y / 0.5)
        + 0.2 * value_noise(seed ^ 2, x / 0.12, y / 0.12);
    let joint = |c: f64| {
        let f = (c / 1.2).rem_euclid(1.0);
        f.min(1.0 - f) < 0.012
    };
    let g = 110.0 + 90.0 * n - if joint(x) || joint(y) { 25.0 } else { 0.0 };
    g as f32
}

impl Scene {
    fn new(truth: &Tracks, fps: f64, altitude_m: f64, cfg: &RenderConfig) -> Scene {
        let n = cfg.size_px;
        let centre = f64::from(n - 1) / 2.0;
        let cam_z = altitude_m + cfg.camera_height_m;
        let b = cfg.baseline_m;
        let rotation = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let left_to_world = Pose {
            rotation,
            translation: Vector3::new(-b / 2.0, 0.0, cam_z),
        };
        let right_pose = Pose {
            rotation,
            translation: Vector3::new(b / 2.0, 0.0, cam_z),
        };
        let half_span = cfg.drone_span_m / 2.0;
        let focal = match cfg.fov_deg {
            Some(fov) => centre / (fov.to_radians() / 2.0).tan(),
            None => {
                // The largest focal length that keeps every drone inside both images.
                let room = centre - MARGIN_PX;
                let mut f = f64::INFINITY;
                for p in truth.tracks.iter().flat_map(|t| &t.points) {
                    let depth = cam_z - p.z;
                    let reach = [p.x + b / 2.0, p.x - b / 2.0, p.y]
                        .iter()
                        .map(|c| c.abs())
                        .fold(0.0, f64::max)
                        + half_span;
                    if depth > 0.0 {
                        f = f.min(room * depth / reach);
                    }
                }
                // Never wider than 150 degrees.
                f.min(4.0 * centre)
                    .max(centre / (75.0f64.to_radians()).tan())
            }
        };
        let rig = Rig {
            fps,
            width: n,
            height: n,
            focal_px: focal,
            cx: centre,
            cy: centre,
            baseline_m: b,
            left_to_world,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x0CC1_0DE5);
        // Occluders: boards halfway between the swarm and the camera, over the flight.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in truth.tracks.iter().flat_map(|t| &t.points) {
            lo = [lo[0].min(p.x), lo[1].min(p.y)];
            hi = [hi[0].max(p.x), hi[1].max(p.y)];
        }
        let occluders = (0..cfg.occluders)
            .map(|_| Occluder {
                x: rng.random_range(lo[0]..=hi[0].max(lo[0] + 1e-9)),
                y: rng.random_range(lo[1]..=hi[1].max(lo[1] + 1e-9)),
                z: altitude_m + cfg.camera_height_m * 0.4,
                half: cfg.occluder_m / 2.0,
            })
            .collect();
        let mut scene = Scene {
            rig,
            right_pose,
            occluders,
            background: [Vec::new(), Vec::new()],
            occluded: [Vec::new(), Vec::new()],
            span: cfg.drone_span_m,
        };
        for side in 0..2 {
            let (bg, mask) = scene.static_image(side, cfg.seed);
            scene.background[side] = bg;
            scene.occluded[side] = mask;
        }
        scene
    }

    fn pose(&self, side: usize) -> &Pose {
        if side == 0 {
            &self.rig.left_to_world
        } else {
            &self.right_pose
        }
    }

    /// Where the ray through pixel (u, v) of camera `side` meets the horizontal plane at
    /// height `z`, world frame.
    fn on_plane(&self, side: usize, u: f64, v: f64, z: f64) -> Option<(f64, f64)> {
        let pose = self.pose(side);
        let dir = pose.rotation
            * Vector3::new(
                (u - self.rig.cx) / self.rig.focal_px,
                (v - self.rig.cy) / self.rig.focal_px,
                1.0,
            );
        let o = pose.translation;
        if dir.z.abs() < 1e-12 {
            return None;
        }
        let s = (z - o.z) / dir.z;
        (s > 0.0).then(|| (o.x + s * dir.x, o.y + s * dir.y))
    }

    /// Pixel of world point `p` in camera `side`.
    fn project(&self, side: usize, p: Vector3<f64>) -> Option<(f64, f64, f64)> {
        let c = self.pose(side).invert(p);
        (c.z > 0.0).then(|| {
            (
                self.rig.focal_px * c.x / c.z + self.rig.cx,
                self.rig.focal_px * c.y / c.z + self.rig.cy,
                c.z,
            )
        })
    }

    fn static_image(&self, side: usize, seed: u64) -> (Vec<f32>, Vec<bool>) {
        let n = self.rig.width as usize;
        let mut bg = vec![0.0f32; n * n];
        let mut mask = vec![false; n * n];
        for v in 0..n {
            for u in 0..n {
                let (uf, vf) = (u as f64, v as f64);
                let mut cover = 0.0f32;
                for o in &self.occluders {
                    // 2×2 supersampling of the board's edge.
                    let mut c = 0;
                    for (du, dv) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)] {
                        if let Some((x, y)) = self.on_plane(side, uf + du, vf + dv, o.z)
                            && (x - o.x).abs() <= o.half
                            && (y - o.y).abs() <= o.half
                        {
                            c += 1;
                        }
                    }
                    cover = cover.max(c as f32 / 4.0);
                }
                let g = self
                    .on_plane(side, uf, vf, 0.0)
                    .map_or(128.0, |(x, y)| ground(seed, x, y));
                bg[v * n + u] = g + cover * (OCCLUDER - g);
                mask[v * n + u] = cover > 0.0;
            }
        }
        (bg, mask)
    }

    /// Frame `k` of both cameras, encoded, and how many drone images an occluder covered.
    fn frame(&self, truth: &Tracks, k: usize, cfg: &RenderConfig) -> (Vec<u8>, Vec<u8>, usize) {
        let mut hidden = 0;
        let mut out: [Vec<u8>; 2] = [Vec::new(), Vec::new()];
        for (side, slot) in out.iter_mut().enumerate() {
            let mut img = self.background[side].clone();
            for track in &truth.tracks {
                let Some(p) = track.points.get(k) else {
                    continue;
                };
                let heading = heading_at(&track.points, k);
                if self.draw_drone(&mut img, side, p, heading) {
                    hidden += 1;
                }
            }
            let mut rng = ChaCha8Rng::seed_from_u64(
                cfg.seed
                    .wrapping_mul(0x9E37_79B9)
                    .wrapping_add(2 * k as u64 + side as u64),
            );
            let pixels: Vec<u8> = img
                .iter()
                .map(|&g| {
                    let noise = if cfg.noise_gray > 0.0 {
                        // Irwin–Hall: the sum of 4 uniforms (16 bits each of one draw),
                        // scaled to unit variance.
                        let r: u64 = rng.random();
                        let s: f32 = (0..4)
                            .map(|q| ((r >> (16 * q)) & 0xFFFF) as f32 / 65_536.0)
                            .sum::<f32>()
                            - 2.0;
                        s * 1.732_050_8 * cfg.noise_gray as f32
                    } else {
                        0.0
                    };
                    (g + noise).round().clamp(0.0, 255.0) as u8
                })
                .collect();
            *slot = encode(&pixels, self.rig.width, cfg.format);
        }
        let [left, right] = out;
        (left, right, hidden)
    }

    /// Draws one drone into camera `side`'s image behind the occluders; whether an occluder
    /// covered part of it.
    fn draw_drone(
        &self,
        img: &mut [f32],
        side: usize,
        p: &swarmtopo_pipeline::tracks::TrackPoint,
        heading: f64,
    ) -> bool {
        let n = self.rig.width as i64;
        let Some((cu, cv, depth)) = self.project(side, Vector3::new(p.x, p.y, p.z)) else {
            return false;
        };
        let r_px = self.rig.focal_px * self.span / 2.0 / depth + 2.0;
        let (u0, u1) = ((cu - r_px).floor() as i64, (cu + r_px).ceil() as i64);
        let (v0, v1) = ((cv - r_px).floor() as i64, (cv + r_px).ceil() as i64);
        let (cos, sin) = (heading.cos(), heading.sin());
        let mut covered = false;
        for v in v0.max(0)..=v1.min(n - 1) {
            for u in u0.max(0)..=u1.min(n - 1) {
                let i = (v * n + u) as usize;
                let mut body = 0u32;
                let mut rotor = 0u32;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let su = u as f64 + (f64::from(sx) - 1.5) / 4.0;
                        let sv = v as f64 + (f64::from(sy) - 1.5) / 4.0;
                        let Some((x, y)) = self.on_plane(side, su, sv, p.z) else {
                            continue;
                        };
                        // Into the drone's own frame: a forward, b left.
                        let (dx, dy) = (x - p.x, y - p.y);
                        let a = (dx * cos + dy * sin) / self.span;
                        let b = (-dx * sin + dy * cos) / self.span;
                        match quad_shape(a, b) {
                            Shade::Body => body += 1,
                            Shade::Rotor => rotor += 1,
                            Shade::None => {}
                        }
                    }
                }
                if body + rotor == 0 {
                    continue;
                }
                if self.occluded[side][i] {
                    covered = true;
                    continue;
                }
                let (fb, fr) = (body as f32 / 16.0, rotor as f32 / 16.0);
                let g = img[i];
                img[i] = g * (1.0 - fb - fr) + DRONE_BODY * fb + DRONE_ROTOR * fr;
            }
        }
        covered
    }
}

enum Shade {
    Body,
    Rotor,
    None,
}

/// A quadrotor of span 1 in its own frame (a forward, b left): a square body, two arms along
/// the diagonals, four rotor discs at the arm ends, touching the span's circle.
fn quad_shape(a: f64, b: f64) -> Shade {
    const ROTOR_R: f64 = 0.17;
    const ARM_HALF_WIDTH: f64 = 0.035;
    const BODY_HALF: f64 = 0.13;
    let hub = (0.5 - ROTOR_R) / std::f64::consts::SQRT_2;
    if a.abs() <= BODY_HALF && b.abs() <= BODY_HALF {
        return Shade::Body;
    }
    for (sa, sb) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        if (a - sa * hub).hypot(b - sb * hub) <= ROTOR_R {
            return Shade::Rotor;
        }
    }
    // Arms: distance to the diagonals a = b and a = −b, within the rotor hubs.
    let along = (a.abs() + b.abs()) / std::f64::consts::SQRT_2;
    let across = (a.abs() - b.abs()).abs() / std::f64::consts::SQRT_2;
    if across <= ARM_HALF_WIDTH && along <= hub * std::f64::consts::SQRT_2 {
        return Shade::Body;
    }
    Shade::None
}

/// Heading (radians) of a drone at sample `k`, from its neighbouring samples.
fn heading_at(points: &[swarmtopo_pipeline::tracks::TrackPoint], k: usize) -> f64 {
    let a = &points[k.saturating_sub(1)];
    let b = &points[(k + 1).min(points.len() - 1)];
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    if dx.hypot(dy) < 1e-9 {
        0.0
    } else {
        dy.atan2(dx)
    }
}

fn encode(pixels: &[u8], size: u32, format: FrameFormat) -> Vec<u8> {
    use image::ImageEncoder as _;
    let mut out = Vec::new();
    let result = match format {
        FrameFormat::Png => image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        )
        .write_image(pixels, size, size, image::ExtendedColorType::L8),
        FrameFormat::Jpeg(q) => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q)
            .write_image(pixels, size, size, image::ExtendedColorType::L8),
    };
    // Encoding a well-formed buffer into memory cannot fail.
    debug_assert!(result.is_ok(), "{result:?}");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quadrotor_is_symmetric_and_fits_its_span() {
        // Every part lies within the span's circle, and the shape is symmetric under a
        // quarter turn, so its centroid is its centre whatever the heading.
        let mut area = 0usize;
        let (mut sa, mut sb) = (0.0, 0.0);
        let steps = 200;
        for i in 0..steps {
            for j in 0..steps {
                let a = (i as f64 + 0.5) / steps as f64 - 0.5;
                let b = (j as f64 + 0.5) / steps as f64 - 0.5;
                let inside = !matches!(quad_shape(a, b), Shade::None);
                let turned = !matches!(quad_shape(-b, a), Shade::None);
                assert_eq!(inside, turned, "quarter-turn symmetry at {a},{b}");
                if inside {
                    assert!(a.hypot(b) <= 0.5 + 1e-9);
                    area += 1;
                    sa += a;
                    sb += b;
                }
            }
        }
        assert!(area > steps * steps / 6, "a drone is not a speck: {area}");
        assert!((sa / area as f64).abs() < 1e-9 && (sb / area as f64).abs() < 1e-9);
    }

    #[test]
    fn bad_settings_name_the_field() {
        let run = crate::simulate(&crate::SimConfig {
            duration_s: 2.0,
            rate_hz: 5.0,
            ..crate::SimConfig::default()
        })
        .unwrap();
        for (cfg, field) in [
            (
                RenderConfig {
                    camera_height_m: 0.0,
                    ..RenderConfig::default()
                },
                "camera_height_m",
            ),
            (
                RenderConfig {
                    size_px: 4,
                    ..RenderConfig::default()
                },
                "size_px",
            ),
            (
                RenderConfig {
                    fov_deg: Some(180.0),
                    ..RenderConfig::default()
                },
                "fov_deg",
            ),
            (
                RenderConfig {
                    format: FrameFormat::Jpeg(0),
                    ..RenderConfig::default()
                },
                "format",
            ),
        ] {
            let e = render_clip(&run, 5.0, 0.5, &cfg, std::io::Cursor::new(Vec::new()))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(field), "{field}: {e}");
        }
    }
}
