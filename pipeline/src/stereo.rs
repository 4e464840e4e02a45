//! The stereo rig of a clip (README, "Input formats") and its geometry: projection of 3D points into
//! the rectified pair, and triangulation of a matched pair of image points back to the world.
//!
//! Frames: the left camera as in OpenCV (x right, y down, z along the optical axis), metres;
//! pixels (u right, v down); the world frame of `left_to_world` (p_world = R·p_cam + t).

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

/// How far a rotation may be from orthonormal (‖RᵀR − I‖ and |det R − 1|) and still be taken.
const ROTATION_TOLERANCE: f64 = 1e-6;

/// A rectified stereo pair with identical pinhole intrinsics.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Frames per second.
    pub fps: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Principal point, pixels.
    pub cx: f64,
    /// Principal point, pixels.
    pub cy: f64,
    /// Distance from the left to the right camera along the left camera's x axis, metres.
    pub baseline_m: f64,
    /// Left-camera coordinates to world coordinates.
    pub left_to_world: Pose,
}

/// A rigid transform p' = R·p + t.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Rotation, orthonormal with determinant +1.
    pub rotation: Matrix3<f64>,
    /// Translation, metres.
    pub translation: Vector3<f64>,
}

impl Pose {
    /// The identity.
    pub fn identity() -> Pose {
        Pose {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// `p` carried by the transform.
    pub fn apply(&self, p: Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// `p` carried back (the inverse transform).
    pub fn invert(&self, p: Vector3<f64>) -> Vector3<f64> {
        self.rotation.transpose() * (p - self.translation)
    }
}

/// Why a rig was refused, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    /// Not JSON of the rig's shape.
    #[error("rig.json: {0}")]
    Json(String),
    /// A field out of range.
    #[error("rig.json: {field}: {value} {rule}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What it must be.
        rule: &'static str,
    },
}

/// Why a pair of image points cannot be triangulated.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum StereoError {
    /// The right point is not left of the left point: the point would be behind the rig.
    #[error("disparity {disparity} px is not positive")]
    NonPositiveDisparity {
        /// u_left − u_right.
        disparity: f64,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigJson {
    fps: f64,
    width: u32,
    height: u32,
    focal_px: f64,
    cx: f64,
    cy: f64,
    baseline_m: f64,
    #[serde(default)]
    left_to_world: Option<PoseJson>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseJson {
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
}

fn positive(field: &'static str, v: f64) -> Result<f64, RigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(RigError::Invalid {
            field,
            value: v.to_string(),
            rule: "must be a positive number",
        })
    }
}

fn finite(field: &'static str, v: f64) -> Result<f64, RigError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(RigError::Invalid {
            field,
            value: v.to_string(),
            rule: "must be a finite number",
        })
    }
}

impl Rig {
    /// Parses and checks `rig.json`.
    ///
    /// # Errors
    /// Malformed JSON, an unknown or missing field, or a value out of range (named).
    pub fn from_json(bytes: &[u8]) -> Result<Rig, RigError> {
        let j: RigJson =
            serde_json::from_slice(bytes).map_err(|e| RigError::Json(e.to_string()))?;
        for (field, v) in [("width", j.width), ("height", j.height)] {
            if v == 0 {
                return Err(RigError::Invalid {
                    field,
                    value: "0".into(),
                    rule: "must be at least 1 pixel",
                });
            }
        }
        let left_to_world = match j.left_to_world {
            None => Pose::identity(),
            Some(p) => {
                let r = Matrix3::from_fn(|i, k| p.rotation[i][k]);
                if r.iter().any(|v| !v.is_finite()) {
                    return Err(RigError::Invalid {
                        field: "left_to_world.rotation",
                        value: format!("{:?}", p.rotation),
                        rule: "must hold finite numbers",
                    });
                }
                let off = (r.transpose() * r - Matrix3::identity()).norm();
                if off > ROTATION_TOLERANCE || (r.determinant() - 1.0).abs() > ROTATION_TOLERANCE {
                    return Err(RigError::Invalid {
                        field: "left_to_world.rotation",
                        value: format!("{:?}", p.rotation),
                        rule: "must be a rotation (orthonormal, determinant +1)",
                    });
                }
                let t = Vector3::new(
                    finite("left_to_world.translation", p.translation[0])?,
                    finite("left_to_world.translation", p.translation[1])?,
                    finite("left_to_world.translation", p.translation[2])?,
                );
                Pose {
                    rotation: r,
                    translation: t,
                }
            }
        };
        Ok(Rig {
            fps: positive("fps", j.fps)?,
            width: j.width,
            height: j.height,
            focal_px: positive("focal_px", j.focal_px)?,
            cx: finite("cx", j.cx)?,
            cy: finite("cy", j.cy)?,
            baseline_m: positive("baseline_m", j.baseline_m)?,
            left_to_world,
        })
    }

    /// Where a point in the left-camera frame lands in the left and right images, `(u_left,
    /// u_right, v)`; `None` for a point not in front of the cameras.
    pub fn project_camera(&self, p: Vector3<f64>) -> Option<(f64, f64, f64)> {
        if p.z.is_nan() || p.z <= 0.0 {
            return None;
        }
        let u = self.focal_px * p.x / p.z + self.cx;
        let v = self.focal_px * p.y / p.z + self.cy;
        let d = self.focal_px * self.baseline_m / p.z;
        Some((u, u - d, v))
    }

    /// Where a world point lands in the pair (see [`Rig::project_camera`]).
    pub fn project_world(&self, p: Vector3<f64>) -> Option<(f64, f64, f64)> {
        self.project_camera(self.left_to_world.invert(p))
    }

    /// The left-camera point seen at `(u_left, v_left)` and `(u_right, v_right)`. The rows of
    /// a rectified pair agree; where noise makes them differ, their mean is used.
    ///
    /// # Errors
    /// [`StereoError::NonPositiveDisparity`] when the right point is not left of the left one.
    pub fn triangulate_camera(
        &self,
        left: [f64; 2],
        right: [f64; 2],
    ) -> Result<Vector3<f64>, StereoError> {
        let disparity = left[0] - right[0];
        if disparity.is_nan() || disparity <= 0.0 {
            return Err(StereoError::NonPositiveDisparity { disparity });
        }
        let z = self.focal_px * self.baseline_m / disparity;
        let v = 0.5 * (left[1] + right[1]);
        Ok(Vector3::new(
            (left[0] - self.cx) * z / self.focal_px,
            (v - self.cy) * z / self.focal_px,
            z,
        ))
    }

    /// The world point seen at a matched pair of image points (see
    /// [`Rig::triangulate_camera`]).
    ///
    /// # Errors
    /// As [`Rig::triangulate_camera`].
    pub fn triangulate_world(
        &self,
        left: [f64; 2],
        right: [f64; 2],
    ) -> Result<Vector3<f64>, StereoError> {
        Ok(self
            .left_to_world
            .apply(self.triangulate_camera(left, right)?))
    }

    /// The disparities, pixels, of points between `near_m` and `far_m` from the rig (along the
    /// optical axis): the search range of stereo matching, smallest first.
    pub fn disparity_range(&self, near_m: f64, far_m: f64) -> (f64, f64) {
        let fb = self.focal_px * self.baseline_m;
        (fb / far_m.max(near_m), fb / near_m.min(far_m))
    }
}

/// How left and right detections may be paired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchSettings {
    /// Largest difference of rows, pixels (the pair is rectified: only noise separates them).
    pub row_tolerance_px: f64,
    /// Nearest and farthest distance along the optical axis a drone can be at, metres: they
    /// bound the disparity.
    pub near_m: f64,
    /// See `near_m`.
    pub far_m: f64,
    /// Largest ratio of the two areas (a drone looks the same size in both images).
    pub max_area_ratio: f64,
}

impl Default for MatchSettings {
    /// Rows within 2 px, drones from 0.5 to 50 m away, areas within a factor of 3.
    fn default() -> Self {
        MatchSettings {
            row_tolerance_px: 2.0,
            near_m: 0.5,
            far_m: 50.0,
            max_area_ratio: 3.0,
        }
    }
}

/// A left detection paired with a right one, and the world point they show.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoMatch {
    /// Index into the left detections.
    pub left: usize,
    /// Index into the right detections.
    pub right: usize,
    /// The point, world frame, metres.
    pub world: Vector3<f64>,
}

/// Pairs the detections of one stereo frame as an optimal assignment under the rectified
/// constraint (same row within the tolerance, disparity within the rig's range, similar size),
/// cost: the row difference in pixels plus the log of the area ratio; then triangulates each
/// pair. Detections without a partner are left out.
pub fn match_stereo(
    rig: &Rig,
    left: &[crate::detect::Detection],
    right: &[crate::detect::Detection],
    settings: &MatchSettings,
) -> Vec<StereoMatch> {
    let (d_min, d_max) = rig.disparity_range(settings.near_m, settings.far_m);
    let cost: Vec<Vec<Option<f64>>> = left
        .iter()
        .map(|l| {
            right
                .iter()
                .map(|r| {
                    let dv = (l.v - r.v).abs();
                    let d = l.u - r.u;
                    let ratio = f64::from(l.area.max(1)) / f64::from(r.area.max(1));
                    let ratio = ratio.max(1.0 / ratio);
                    (dv <= settings.row_tolerance_px
                        && (d_min..=d_max).contains(&d)
                        && ratio <= settings.max_area_ratio)
                        .then(|| dv + ratio.ln())
                })
                .collect()
        })
        .collect();
    crate::track::assign(&cost)
        .into_iter()
        .enumerate()
        .filter_map(|(i, j)| {
            let j = j?;
            let world = rig
                .triangulate_world([left[i].u, left[i].v], [right[j].u, right[j].v])
                .ok()?;
            Some(StereoMatch {
                left: i,
                right: j,
                world,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const EXAMPLE_RIG: &str = r#"{"fps": 30.0, "width": 800, "height": 800, "focal_px": 692.8,
        "cx": 399.5, "cy": 399.5, "baseline_m": 3.0,
        "left_to_world": {"rotation": [[1,0,0],[0,-1,0],[0,0,-1]], "translation": [0.0, 0.0, 3.0]}}"#;

    fn rig() -> Rig {
        Rig::from_json(EXAMPLE_RIG.as_bytes()).unwrap()
    }

    /// A rotation from three angles (radians), about z, then y, then x.
    fn rotation(a: f64, b: f64, c: f64) -> Matrix3<f64> {
        *nalgebra::Rotation3::from_euler_angles(c, b, a).matrix()
    }

    #[test]
    fn the_design_rig_parses_and_looks_down() {
        let r = rig();
        assert_eq!((r.width, r.height), (800, 800));
        // The camera 3 m up, looking down: a point on the ground below it is 3 m ahead.
        let below = r.left_to_world.invert(Vector3::new(0.0, 0.0, 0.0));
        assert!((below - Vector3::new(0.0, 0.0, 3.0)).norm() < 1e-12);
        let (ul, ur, v) = r.project_world(Vector3::new(0.0, 0.0, 0.0)).unwrap();
        assert!((ul - 399.5).abs() < 1e-9 && (v - 399.5).abs() < 1e-9);
        assert!((ul - ur - 692.8).abs() < 1e-9, "d = f·b/Z = 692.8·3/3");
    }

    #[test]
    fn bad_rigs_name_the_field() {
        let cases = [
            (
                EXAMPLE_RIG.replace("\"focal_px\": 692.8", "\"focal_px\": -1"),
                "focal_px",
            ),
            (
                EXAMPLE_RIG.replace("\"baseline_m\": 3.0", "\"baseline_m\": 0"),
                "baseline_m",
            ),
            (EXAMPLE_RIG.replace("\"fps\": 30.0", "\"fps\": 0"), "fps"),
            (
                EXAMPLE_RIG.replace("\"width\": 800", "\"width\": 0"),
                "width",
            ),
            (
                EXAMPLE_RIG.replace("[0,-1,0]", "[0,-2,0]"),
                "left_to_world.rotation",
            ),
            (
                EXAMPLE_RIG.replace("[0,0,-1]]", "[0,0,1]]"),
                "left_to_world.rotation",
            ),
            (EXAMPLE_RIG.replace("\"cx\": 399.5,", ""), "cx"),
            (EXAMPLE_RIG.replace("\"fps\"", "\"fsp\""), "fsp"),
            ("{".to_string(), "EOF"),
        ];
        for (json, needle) in cases {
            let e = Rig::from_json(json.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        }
        let no_pose = r#"{"fps": 30, "width": 8, "height": 8, "focal_px": 7, "cx": 4, "cy": 4, "baseline_m": 1}"#;
        assert_eq!(
            Rig::from_json(no_pose.as_bytes()).unwrap().left_to_world,
            Pose::identity()
        );
    }

    #[test]
    fn points_behind_or_without_disparity_are_refused() {
        let r = rig();
        assert_eq!(r.project_camera(Vector3::new(0.0, 0.0, -1.0)), None);
        assert_eq!(r.project_camera(Vector3::new(0.0, 0.0, 0.0)), None);
        assert!(matches!(
            r.triangulate_camera([400.0, 400.0], [401.0, 400.0]),
            Err(StereoError::NonPositiveDisparity { .. })
        ));
        let (d0, d1) = r.disparity_range(2.0, 6.0);
        assert!((d0 - 692.8 * 3.0 / 6.0).abs() < 1e-9 && (d1 - 692.8 * 3.0 / 2.0).abs() < 1e-9);
    }

    fn seen(u: f64, v: f64, area: u32) -> crate::detect::Detection {
        crate::detect::Detection {
            u,
            v,
            area,
            bbox: [0, 0, 0, 0],
            contrast: 50.0,
            spread: [4.0, 0.0, 4.0],
        }
    }

    #[test]
    fn stereo_matching_pairs_each_drone_with_itself() {
        let r = rig();
        // Five drones at different heights and places, seen from the rig 3 m up.
        let drones = [
            Vector3::new(0.0, 0.0, 0.5),
            Vector3::new(0.5, 0.5, 0.6),
            Vector3::new(-0.95, 0.95, 0.4),
            Vector3::new(0.95, -0.5, 1.0),
            Vector3::new(-0.5, -0.95, 0.5),
        ];
        let mut left = Vec::new();
        let mut right = Vec::new();
        for (k, p) in drones.iter().enumerate() {
            let (ul, ur, v) = r.project_world(*p).unwrap();
            left.push(seen(ul, v + 0.3, 40));
            // The right list in another order, with a little row noise.
            right.insert(0, seen(ur, v - 0.4, 44 + k as u32));
        }
        // A stray detection on the right only, and one that breaks the row rule.
        right.push(seen(10.0, 700.0, 40));
        left.push(seen(600.0, 50.0, 40));
        let matches = match_stereo(&r, &left, &right, &MatchSettings::default());
        assert_eq!(matches.len(), drones.len());
        for m in &matches {
            let truth = drones[m.left];
            assert_eq!(m.right, drones.len() - 1 - m.left, "paired with itself");
            // 0.35 px of row noise moves the point by millimetres at 3 m.
            assert!(
                (m.world - truth).norm() < 0.01,
                "{} m off",
                (m.world - truth).norm()
            );
        }
        let none = match_stereo(&r, &left, &[], &MatchSettings::default());
        assert!(none.is_empty());
    }

    proptest! {
        /// Known 3D points through any rig and back: rows align, disparity is positive, and
        /// triangulation recovers the point to well under a millimetre.
        #[test]
        fn projected_points_triangulate_back(
            x in -3.0f64..3.0, y in -3.0f64..3.0, z in 1.0f64..30.0,
            a in -3.1f64..3.1, b in -1.5f64..1.5, c in -3.1f64..3.1,
            tx in -10.0f64..10.0, ty in -10.0f64..10.0, tz in -10.0f64..10.0,
            focal in 200.0f64..2000.0, baseline in 0.05f64..5.0,
        ) {
            let r = Rig {
                fps: 30.0, width: 800, height: 800, focal_px: focal, cx: 399.5, cy: 399.5,
                baseline_m: baseline,
                left_to_world: Pose { rotation: rotation(a, b, c), translation: Vector3::new(tx, ty, tz) },
            };
            let cam = Vector3::new(x, y, z);
            let world = r.left_to_world.apply(cam);
            let (ul, ur, v) = r.project_world(world).unwrap();
            prop_assert!(ul > ur, "disparity is positive");
            let back = r.triangulate_world([ul, v], [ur, v]).unwrap();
            prop_assert!((back - world).norm() < 1e-3, "{} m off", (back - world).norm());
            // The right image is the left one moved along x: the same row for both.
            let right_cam = cam - Vector3::new(baseline, 0.0, 0.0);
            let v_right = focal * right_cam.y / right_cam.z + 399.5;
            let u_right = focal * right_cam.x / right_cam.z + 399.5;
            prop_assert!((v_right - v).abs() < 1e-9);
            prop_assert!((u_right - ur).abs() < 1e-9);
        }
    }
}
