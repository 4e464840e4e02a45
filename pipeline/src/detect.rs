//! Detection of drones in the frames of a static camera: the classical detector behind the
//! [`Detector`] trait. A background model (per-pixel median of the first frames, then a slow
//! running average where nothing is detected), the absolute difference to it, a threshold,
//! connected components, and for each component of plausible size a sub-pixel centroid
//! weighted by the difference (saturating at twice the threshold, so that the ground behind a
//! drone does not pull its centroid), and its bounding box.
//!
//! Pixels: u right, v down, the centre of pixel (i, j) at (i, j).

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
}

/// Anything that finds drones in a frame of one camera.
pub trait Detector {
    /// The drones in `frame`, the next frame of the camera this detector watches.
    fn detect(&mut self, frame: &GrayImage) -> Vec<Detection>;
}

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
    background: Vec<f32>,
    /// Per pixel: 0 background, [`FOREGROUND`], or [`VISITED`] (kept between frames to spare
    /// the allocation).
    mask: Vec<u8>,
}

const FOREGROUND: u8 = 1;
const VISITED: u8 = 2;

/// The per-pixel median of frames of one camera: the background, when drones move across it.
/// `None` without frames or with frames of different sizes.
pub fn background_from_frames(frames: &[GrayImage]) -> Option<GrayImage> {
    let first = frames.first()?;
    let (w, h) = first.dimensions();
    if frames.iter().any(|f| f.dimensions() != (w, h)) {
        return None;
    }
    let mut out = GrayImage::new(w, h);
    let mut values = Vec::with_capacity(frames.len());
    for (i, p) in out.as_mut().iter_mut().enumerate() {
        values.clear();
        values.extend(frames.iter().map(|f| f.as_raw()[i]));
        let mid = values.len() / 2;
        *p = *values.select_nth_unstable(mid).1;
    }
    Some(out)
}

impl BackgroundDetector {
    /// A detector starting from `background`.
    pub fn new(background: &GrayImage, settings: BackgroundSettings) -> BackgroundDetector {
        BackgroundDetector {
            settings,
            width: background.width(),
            height: background.height(),
            background: background.as_raw().iter().map(|&p| f32::from(p)).collect(),
            mask: Vec::new(),
        }
    }
}

impl Detector for BackgroundDetector {
    fn detect(&mut self, frame: &GrayImage) -> Vec<Detection> {
        if frame.dimensions() != (self.width, self.height) {
            // A new size means a new scene: start over from this frame.
            *self = BackgroundDetector::new(frame, self.settings);
            return Vec::new();
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let pixels = frame.as_raw();
        let threshold = self.settings.threshold;
        let rate = self.settings.learning_rate;
        // One pass: foreground pixels are listed, the background follows the scene everywhere
        // else (never under what is detected).
        // The mask is all zeros between frames: only the foreground is reset at the end.
        if self.mask.len() != w * h {
            self.mask = vec![0; w * h];
        }
        let mut seeds: Vec<usize> = Vec::new();
        for (i, (&p, b)) in pixels.iter().zip(self.background.iter_mut()).enumerate() {
            let d = f32::from(p) - *b;
            if d.abs() >= threshold {
                self.mask[i] = FOREGROUND;
                seeds.push(i);
            } else {
                *b += rate * d;
            }
        }
        let mut found = Vec::new();
        let mut stack = Vec::new();
        let saturation = 2.0 * f64::from(threshold);
        for &start in &seeds {
            if self.mask[start] != FOREGROUND {
                continue;
            }
            self.mask[start] = VISITED;
            stack.push(start);
            let (mut area, mut sw, mut su, mut sv, mut sd) = (0u32, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
            let mut bbox = [u32::MAX, u32::MAX, 0, 0];
            while let Some(i) = stack.pop() {
                let (u, v) = (i % w, i / w);
                let d = f64::from((f32::from(pixels[i]) - self.background[i]).abs());
                // The weight saturates: inside the drone every pixel counts once whatever
                // the ground behind it, and edge pixels count by how much of them it covers.
                let wgt = (d / saturation).min(1.0);
                area += 1;
                sw += wgt;
                su += wgt * u as f64;
                sv += wgt * v as f64;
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
            found.push((area, su / sw, sv / sw, bbox, sd / f64::from(area)));
        }
        for &i in &seeds {
            self.mask[i] = 0;
        }
        found
            .into_iter()
            .filter(|(area, ..)| (self.settings.min_area..=self.settings.max_area).contains(area))
            .map(|(area, u, v, bbox, contrast)| Detection {
                u,
                v,
                area,
                bbox,
                contrast,
            })
            .collect()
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
        let mut found = det.detect(&frame);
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
        assert!(det.detect(&noisy(&bg, 99)).is_empty());
        // A drone in the next frame is found; small specks of noise are not.
        let mut next = noisy(&bg, 100);
        draw_disk(&mut next, 70.0, 20.0, 3.0, 15.0);
        next.put_pixel(5, 5, image::Luma([255]));
        let found = det.detect(&next);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!((found[0].u - 70.0).abs() < 0.3 && (found[0].v - 20.0).abs() < 0.3);
        assert_eq!(background_from_frames(&[]), None);
        assert_eq!(background_from_frames(&[bg.clone(), scene(10, 10)]), None);
    }

    #[test]
    fn a_drone_that_stays_is_still_seen_and_a_resized_stream_restarts() {
        let bg = scene(100, 80);
        let mut det = BackgroundDetector::new(&bg, BackgroundSettings::default());
        let mut frame = noisy(&bg, 1);
        draw_disk(&mut frame, 50.0, 40.0, 5.0, 10.0);
        for _ in 0..200 {
            // The background does not learn under a detection, so a hovering drone stays.
            assert_eq!(det.detect(&frame).len(), 1);
        }
        assert!(det.detect(&scene(50, 40)).is_empty());
        assert!(det.detect(&scene(50, 40)).is_empty());
    }
}
