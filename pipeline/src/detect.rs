//! Detection of drones in the frames of a static camera: the classical detector behind the
//! [`Detector`] trait. A background model (per-pixel median of frames spread over the clip,
//! then a slow running average where nothing is detected, learnt every few frames), the
//! absolute difference to it, a threshold, connected components, and for each component of
//! plausible size a sub-pixel centroid weighted by the difference (saturating at twice the
//! threshold, so that the ground behind a drone does not pull its centroid), and its bounding
//! box.
//!
//! Pixels: u right, v down, the centre of pixel (i, j) at (i, j).

use std::borrow::Borrow;

use image::GrayImage;

/// A drone seen in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Centroid, pixels (difference-weighted, sub-pixel).
    pub u: f64,
    /// Centroid, pixels.
    pub v: f64,
    /// Pixels in the component.
    pub area: u32,
    /// Bounding box, inclusive pixel bounds: u from, v from, u to, v to.
    pub bbox: [u32; 4],
    /// Mean absolute difference to the background over the component, gray levels.
    pub contrast: f64,
    /// Spread of the component about its centroid (weighted as the centroid is): the
    /// covariance [uu, uv, vv] of its pixel positions, px². A drone seen from above is about
    /// as wide every way; two drones whose images touch are longer one way.
    pub spread: [f64; 3],
}

/// Anything that finds drones in a frame of one camera.
pub trait Detector {
    /// The drones in `frame`, the next frame of the camera this detector watches.
    ///
    /// # Errors
    /// A detector that cannot look at the frame (a model that fails to run); the classical
    /// detector never fails.
    fn detect(&mut self, frame: &GrayImage) -> Result<Vec<Detection>, DetectError>;
}

/// A detector that failed on a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the detector failed: {0}")]
pub struct DetectError(pub String);

/// Settings of [`BackgroundDetector`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundSettings {
    /// Smallest difference to the background that counts as foreground, gray levels.
    pub threshold: f32,
    /// Smallest component kept, pixels (smaller ones are noise).
    pub min_area: u32,
    /// Largest component kept, pixels (larger ones are lighting changes or the sky moving).
    pub max_area: u32,
    /// How fast the background follows the scene where nothing is detected, per frame.
    pub learning_rate: f32,
}

impl Default for BackgroundSettings {
    /// A threshold of 25 gray levels (about 8 σ of typical 8-bit sensor noise of 3 levels),
    /// components from 4 pixels (a drone a few pixels across at the far end of the range) to
    /// 20 000 (a drone close to an 800×800 camera), a background that adapts over ~100 frames.
    fn default() -> Self {
        BackgroundSettings {
            threshold: 25.0,
            min_area: 4,
            max_area: 20_000,
            learning_rate: 0.01,
        }
    }
}

/// The classical detector for a static camera.
#[derive(Debug, Clone)]
pub struct BackgroundDetector {
    settings: BackgroundSettings,
    width: u32,
    height: u32,
    /// The background in fixed point: gray levels times [`FRACTION`].
    background: Vec<u16>,
    /// The background rounded to gray levels, which the foreground test compares with.
    level: Vec<u8>,
    /// Frames seen, to learn every [`LEARN_EVERY`]th.
    seen: u64,
    /// Per pixel: 0 background, [`FOREGROUND`], or [`VISITED`] (rewritten every frame, kept
    /// between frames to spare the allocation).
    mask: Vec<u8>,
}

/// The background's fixed point: 8 bits of fraction, a 256th of a gray level. Learning at the
/// slowest rate a frame moves the background by at least this much wherever it differs from
/// the frame by a 20th of a level, and integer lanes keep every pass over the image in vector
/// instructions (rounding floats to bytes would not).
const FRACTION: u32 = 256;

/// The learning rate's fixed point: 15 bits, so that a difference of background and frame
/// (17 bits with sign) times a rate fits in an `i32`.
const RATE_ONE: i32 = 1 << 15;

const FOREGROUND: u8 = 1;
const VISITED: u8 = 2;

/// The background learns from every this many frames, at the rate that many frames at the
/// settings' rate would add up to. The background changes over a hundred frames, and a pass
/// over whole-image floats costs more than the foreground test in bytes.
const LEARN_EVERY: u64 = 8;

/// Pixels the median works on at a time: a block of every frame stays in cache.
const MEDIAN_BLOCK: usize = 4096;

/// The per-pixel median of frames of one camera: the background, when drones move across it.
/// With an even number of frames it is the upper of the two middle values. `None` without
/// frames or with frames of different sizes.
///
/// The median of each pixel is built bit by bit, from the highest: it is the largest value `m`
/// with at most `n / 2` frames darker than `m`. Eight counting passes over a block of pixels
/// are plain byte arithmetic, which the compiler turns into vector instructions.
pub fn background_from_frames<F: Borrow<GrayImage>>(frames: &[F]) -> Option<GrayImage> {
    let first = frames.first()?.borrow();
    let (w, h) = first.dimensions();
    if frames.iter().any(|f| f.borrow().dimensions() != (w, h)) {
        return None;
    }
    let raws: Vec<&[u8]> = frames
        .iter()
        .map(|f| f.borrow().as_raw().as_slice())
        .collect();
    let mut out = GrayImage::new(w, h);
    // Counters as narrow as the number of frames allows: sixteen lanes to a vector for up to
    // 255 frames.
    match raws.len() {
        ..=255 => median_into::<u8>(&raws, out.as_mut()),
        256..=65_535 => median_into::<u16>(&raws, out.as_mut()),
        _ => median_into::<u32>(&raws, out.as_mut()),
    }
    Some(out)
}

/// The per-pixel median of `raws` into `out`, bit by bit (see [`background_from_frames`]),
/// counting in `C`, which must hold the number of frames.
fn median_into<C>(raws: &[&[u8]], out: &mut [u8])
where
    C: Copy + Default + std::ops::AddAssign + From<bool> + Into<u64>,
{
    let mid = (raws.len() / 2) as u64;
    let mut darker = [C::default(); MEDIAN_BLOCK];
    for (b, block) in out.chunks_mut(MEDIAN_BLOCK).enumerate() {
        let start = b * MEDIAN_BLOCK;
        let darker = &mut darker[..block.len()];
        for bit in (0..8).rev() {
            let step = 1u8 << bit;
            darker.fill(C::default());
            for raw in raws {
                let values = &raw[start..start + block.len()];
                for ((c, &m), &v) in darker.iter_mut().zip(block.iter()).zip(values) {
                    *c += C::from(v < (m | step));
                }
            }
            for (m, &c) in block.iter_mut().zip(darker.iter()) {
                if c.into() <= mid {
                    *m |= step;
                }
            }
        }
    }
}

impl BackgroundDetector {
    /// A detector starting from `background`.
    pub fn new(background: &GrayImage, settings: BackgroundSettings) -> BackgroundDetector {
        BackgroundDetector {
            settings,
            width: background.width(),
            height: background.height(),
            background: background
                .as_raw()
                .iter()
                .map(|&p| u16::from(p) * FRACTION as u16)
                .collect(),
            level: background.as_raw().clone(),
            seen: 0,
            mask: Vec::new(),
        }
    }
}

/// Mask bytes the listing of the foreground skips at a time when they are all background.
const WORD: usize = 64;

/// Marks the foreground of a stretch of `pixels` against `level` in `mask`; whether any is.
/// Plain byte arithmetic with no branches, which the compiler turns into vector instructions.
#[inline(always)]
fn mark(mask: &mut [u8], pixels: &[u8], level: &[u8], threshold: u8) -> bool {
    let mut any = 0u8;
    for ((m, &p), &b) in mask.iter_mut().zip(pixels).zip(level) {
        *m = u8::from(p.abs_diff(b) >= threshold) * FOREGROUND;
        any |= *m;
    }
    any != 0
}

/// Adds the foreground of `mask`, which starts at pixel `start`, to `seeds`.
fn list(mask: &[u8], start: usize, seeds: &mut Vec<usize>) {
    let listed = mask.iter().enumerate().filter(|&(_, &m)| m == FOREGROUND);
    seeds.extend(listed.map(|(j, _)| start + j));
}

impl Detector for BackgroundDetector {
    fn detect(&mut self, frame: &GrayImage) -> Result<Vec<Detection>, DetectError> {
        if frame.dimensions() != (self.width, self.height) {
            // A new size means a new scene: start over from this frame.
            *self = BackgroundDetector::new(frame, self.settings);
            return Ok(Vec::new());
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let pixels = frame.as_raw();
        let threshold = self.settings.threshold;
        // Whole gray levels: |p − b| ≥ t for integers is |p − b| ≥ ⌈t⌉.
        let level_threshold = threshold.ceil().clamp(1.0, 255.0) as u8;
        // One pass a word at a time: the foreground is marked in bytes with no branches (which
        // the compiler vectorises), and a word with any is listed at once, while in cache.
        if self.mask.len() != w * h {
            self.mask = vec![0; w * h];
        }
        let mut seeds: Vec<usize> = Vec::new();
        let (mask_words, mask_rest) = self.mask.as_chunks_mut::<WORD>();
        let (pixel_words, pixel_rest) = pixels.as_chunks::<WORD>();
        let (level_words, level_rest) = self.level.as_chunks::<WORD>();
        for (c, ((m, p), b)) in mask_words
            .iter_mut()
            .zip(pixel_words)
            .zip(level_words)
            .enumerate()
        {
            if mark(m, p, b, level_threshold) {
                list(m, c * WORD, &mut seeds);
            }
        }
        let start = mask_words.len() * WORD;
        if mark(mask_rest, pixel_rest, level_rest, level_threshold) {
            list(mask_rest, start, &mut seeds);
        }
        if self.seen.is_multiple_of(LEARN_EVERY) {
            // The background follows the scene everywhere but under what is detected.
            let rate = 1.0 - (1.0 - self.settings.learning_rate).powi(LEARN_EVERY as i32);
            let rate = (f64::from(rate).clamp(0.0, 1.0) * f64::from(RATE_ONE)).round() as i32;
            for (((&p, b), &m), l) in pixels
                .iter()
                .zip(self.background.iter_mut())
                .zip(&self.mask)
                .zip(self.level.iter_mut())
            {
                let learn = i32::from(m == 0);
                let target = i32::from(p) * FRACTION as i32;
                let step = ((target - i32::from(*b)) * rate * learn + RATE_ONE / 2) >> 15;
                // Between the old value and the frame's, so within 0..=255 levels.
                *b = (i32::from(*b) + step) as u16;
                *l = ((u32::from(*b) + FRACTION / 2) / FRACTION) as u8;
            }
        }
        self.seen += 1;
        let mut found = Vec::new();
        let mut stack = Vec::new();
        let saturation = 2.0 * f64::from(threshold);
        for &start in &seeds {
            if self.mask[start] != FOREGROUND {
                continue;
            }
            self.mask[start] = VISITED;
            stack.push(start);
            let (mut area, mut sw, mut sd) = (0u32, 0.0f64, 0.0f64);
            // Weighted sums of u, v, u², uv, v².
            let mut sums = [0.0f64; 5];
            let mut bbox = [u32::MAX, u32::MAX, 0, 0];
            while let Some(i) = stack.pop() {
                let (u, v) = (i % w, i / w);
                let d = (f64::from(pixels[i])
                    - f64::from(self.background[i]) / f64::from(FRACTION))
                .abs();
                // The weight saturates: inside the drone every pixel counts once whatever
                // the ground behind it, and edge pixels count by how much of them it covers.
                let wgt = (d / saturation).min(1.0);
                area += 1;
                sw += wgt;
                let (uf, vf) = (u as f64, v as f64);
                for (s, x) in sums.iter_mut().zip([uf, vf, uf * uf, uf * vf, vf * vf]) {
                    *s += wgt * x;
                }
                sd += d;
                bbox = [
                    bbox[0].min(u as u32),
                    bbox[1].min(v as u32),
                    bbox[2].max(u as u32),
                    bbox[3].max(v as u32),
                ];
                // 8-connectivity: a thin diagonal rotor arm stays one drone.
                for dv in -1i64..=1 {
                    for du in -1i64..=1 {
                        let (nu, nv) = (u as i64 + du, v as i64 + dv);
                        if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                            continue;
                        }
                        let n = nv as usize * w + nu as usize;
                        if self.mask[n] == FOREGROUND {
                            self.mask[n] = VISITED;
                            stack.push(n);
                        }
                    }
                }
            }
            let [mu, mv, muu, muv, mvv] = sums.map(|x| x / sw);
            // Moments about the centroid; clamped, as rounding can leave a tiny negative.
            let spread = [
                (muu - mu * mu).max(0.0),
                muv - mu * mv,
                (mvv - mv * mv).max(0.0),
            ];
            if (self.settings.min_area..=self.settings.max_area).contains(&area) {
                found.push(Detection {
                    u: mu,
                    v: mv,
                    area,
                    bbox,
                    contrast: sd / f64::from(area),
                    spread,
                });
            }
        }
        Ok(found)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured static scene: smooth gradients and a fine checker, like ground seen from
    /// above.
    fn scene(w: u32, h: u32) -> GrayImage {
        GrayImage::from_fn(w, h, |u, v| {
            let g = 90.0 + 40.0 * ((u as f64) / 17.0).sin() + 30.0 * ((v as f64) / 23.0).cos();
            let checker = if (u / 4 + v / 4) % 2 == 0 { 6.0 } else { -6.0 };
            image::Luma([(g + checker) as u8])
        })
    }

    /// Draws a dark disk of radius `r` centred at sub-pixel (cu, cv), anti-aliased by 4×4
    /// supersampling.
    fn draw_disk(img: &mut GrayImage, cu: f64, cv: f64, r: f64, shade: f64) {
        let (w, h) = img.dimensions();
        for v in 0..h {
            for u in 0..w {
                let mut cover = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let x = u as f64 - 0.375 + 0.25 * sx as f64;
                        let y = v as f64 - 0.375 + 0.25 * sy as f64;
                        if (x - cu).powi(2) + (y - cv).powi(2) <= r * r {
                            cover += 1.0 / 16.0;
                        }
                    }
                }
                if cover > 0.0 {
                    let p = img.get_pixel_mut(u, v);
                    p.0[0] = ((1.0 - cover) * f64::from(p.0[0]) + cover * shade) as u8;
                }
            }
        }
    }

    /// Deterministic sensor noise of about ±3 gray levels.
    fn noisy(img: &GrayImage, seed: u32) -> GrayImage {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        GrayImage::from_fn(img.width(), img.height(), |u, v| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            let n = (s % 7) as i32 - 3;
            image::Luma([(i32::from(img.get_pixel(u, v).0[0]) + n).clamp(0, 255) as u8])
        })
    }

    #[test]
    fn every_drone_is_found_at_its_sub_pixel_centre() {
        let bg = scene(160, 120);
        let drones = [
            (20.3, 30.7, 3.0),
            (80.0, 60.5, 6.0),
            (140.8, 100.2, 2.2),
            (60.25, 15.5, 4.0),
        ];
        let mut frame = noisy(&bg, 7);
        // Light drones: the scene spans about 20 to 170 gray levels, so a dark drone over dark
        // ground would be (rightly) invisible to a difference detector.
        for &(u, v, r) in &drones {
            draw_disk(&mut frame, u, v, r, 240.0);
        }
        let mut det = BackgroundDetector::new(&bg, BackgroundSettings::default());
        let mut found = det.detect(&frame).unwrap();
        assert_eq!(found.len(), drones.len(), "{found:?}");
        found.sort_by(|a, b| a.u.total_cmp(&b.u));
        let mut want = drones.to_vec();
        want.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (d, (u, v, r)) in found.iter().zip(want) {
            assert!(
                (d.u - u).abs() < 0.25 && (d.v - v).abs() < 0.25,
                "{d:?} vs ({u}, {v})"
            );
            assert!(d.bbox[0] as f64 <= u && u <= d.bbox[2] as f64);
            let disk = std::f64::consts::PI * r * r;
            assert!((d.area as f64) < 2.0 * disk + 10.0, "{d:?}");
        }
    }

    #[test]
    fn noise_alone_gives_nothing_and_the_median_recovers_the_background() {
        let bg = scene(120, 90);
        // Drones moving across five frames: the median of the frames is the bare scene.
        let frames: Vec<GrayImage> = (0..5)
            .map(|k| {
                let mut f = noisy(&bg, k);
                draw_disk(&mut f, 10.0 + 20.0 * k as f64, 40.0, 4.0, 10.0);
                f
            })
            .collect();
        let median = background_from_frames(&frames).unwrap();
        let worst = median
            .as_raw()
            .iter()
            .zip(bg.as_raw())
            .map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs())
            .max()
            .unwrap();
        assert!(worst <= 3, "median off by {worst}");
        let mut det = BackgroundDetector::new(&median, BackgroundSettings::default());
        assert!(det.detect(&noisy(&bg, 99)).unwrap().is_empty());
        // A drone in the next frame is found; small specks of noise are not.
        let mut next = noisy(&bg, 100);
        draw_disk(&mut next, 70.0, 20.0, 3.0, 15.0);
        next.put_pixel(5, 5, image::Luma([255]));
        let found = det.detect(&next).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
        assert!((found[0].u - 70.0).abs() < 0.3 && (found[0].v - 20.0).abs() < 0.3);
        assert_eq!(background_from_frames::<GrayImage>(&[]), None);
        assert_eq!(background_from_frames(&[bg.clone(), scene(10, 10)]), None);
    }

    #[test]
    fn the_bitwise_median_is_the_sorted_middle_value() {
        // 70×70 pixels: more than one block, the last one partial.
        let mut s = 12345u32;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s
        };
        // 255 and 256 frames: the widest count of byte counters and the first of wider ones.
        for n in (1..=8).chain([255, 256]) {
            let frames: Vec<GrayImage> = (0..n)
                .map(|_| {
                    GrayImage::from_fn(70, 70, |_, _| {
                        // Extremes included: 0 and 255 test the first and last bit.
                        let v = next() % 260;
                        image::Luma([v.min(255) as u8])
                    })
                })
                .collect();
            let median = background_from_frames(&frames).unwrap();
            for i in 0..70 * 70 {
                let mut values: Vec<u8> = frames.iter().map(|f| f.as_raw()[i]).collect();
                values.sort_unstable();
                assert_eq!(median.as_raw()[i], values[n / 2], "pixel {i} of {n} frames");
            }
        }
    }

    #[test]
    fn two_drones_whose_images_touch_are_split_near_their_centres() {
        let bg = scene(200, 120);
        let mut frame = noisy(&bg, 3);
        let singles = [(20.0, 20.0), (60.3, 90.6), (170.0, 30.2), (120.0, 100.0)];
        for &(u, v) in &singles {
            draw_disk(&mut frame, u, v, 5.0, 240.0);
        }
        // Two drones overlapping, 7 px apart along a diagonal (radius 5: they overlap much).
        let pair = [(95.0, 40.0), (100.0, 45.0)];
        for &(u, v) in &pair {
            draw_disk(&mut frame, u, v, 5.0, 240.0);
        }
        let mut det = BackgroundDetector::new(&bg, BackgroundSettings::default());
        let found = det.detect(&frame).unwrap();
        assert_eq!(found.len(), singles.len() + 1, "{found:?}");
        // One drone is about as wide every way.
        for d in found.iter().filter(|d| d.u < 80.0 || d.u > 110.0) {
            let [uu, uv, vv] = d.spread;
            assert!(
                (uu - vv).abs() < 0.1 * (uu + vv) && uv.abs() < 0.1 * (uu + vv),
                "{d:?}"
            );
        }
        let out = crate::vision::separate_merged(&found);
        assert_eq!((out.split, out.left_out), (1, 0));
        assert_eq!(out.detections.len(), singles.len() + 2);
        for &(u, v) in singles.iter().chain(&pair) {
            let nearest = out
                .detections
                .iter()
                .map(|d| (d.u - u).hypot(d.v - v))
                .fold(f64::INFINITY, f64::min);
            // The pair's centres come out a little too far apart (the overlap counts once).
            assert!(
                nearest < 1.5,
                "({u}, {v}): nearest detection {nearest:.2} px away"
            );
        }
    }

    #[test]
    fn a_drone_that_stays_is_still_seen_and_a_resized_stream_restarts() {
        let bg = scene(100, 80);
        let mut det = BackgroundDetector::new(&bg, BackgroundSettings::default());
        let mut frame = noisy(&bg, 1);
        draw_disk(&mut frame, 50.0, 40.0, 5.0, 10.0);
        for _ in 0..200 {
            // The background does not learn under a detection, so a hovering drone stays.
            assert_eq!(det.detect(&frame).unwrap().len(), 1);
        }
        assert!(det.detect(&scene(50, 40)).unwrap().is_empty());
        assert!(det.detect(&scene(50, 40)).unwrap().is_empty());
    }
}
