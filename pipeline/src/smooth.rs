//! CCMA: curvature-corrected moving average (Steinecker & Wuensche, IEEE IV 2023), exactly as
//! the reference implementation (UniBwTAS/ccma) computes it.
//!
//! A moving average shrinks curves: a point on a circle of radius R comes out at radius
//! `r·R` with `r = K[centre] + 2·Σ_k K[centre+k]·cos(k·α)` (α the angle a sample step subtends).
//! CCMA measures the curvature of the averaged path, estimates that shrink ratio and pushes each
//! point back out along the binormal × tangent direction, averaged over a second kernel of
//! half-width `w_cc`. A sampled circle comes back exactly.
//!
//! CCMA works on sample index: it assumes samples evenly spaced along the path, so resample
//! first ([`crate::resample`]) and do not feed it a hovering drone. Unlike the reference we add
//! no 1e-9 noise to the points; collinear or repeated points are guarded instead.

use std::fmt;
use std::str::FromStr;

use crate::cancel::{Cancel, Cancelled};

/// Kernel families for the two averages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kernel {
    /// Equal weights.
    Uniform,
    /// Row 2k of Pascal's triangle, normalised (a binomial).
    Pascal,
    /// The Hann window without its zero end points, normalised (the reference's default).
    Hanning,
    /// A normal density cut to its central `rho` mass (the reference uses 0.95; ours 0.99).
    Normal {
        /// Mass of the normal density covered by the kernel, in (0, 1).
        rho: f64,
    },
}

impl FromStr for Kernel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "uniform" => Ok(Kernel::Uniform),
            "pascal" => Ok(Kernel::Pascal),
            "hanning" => Ok(Kernel::Hanning),
            "normal" => Ok(Kernel::Normal { rho: NORMAL_RHO }),
            other => Err(format!(
                "unknown kernel {other:?}: expected uniform, pascal, hanning or normal"
            )),
        }
    }
}

/// ρ of the normal kernel when none is given.
pub const NORMAL_RHO: f64 = 0.99;

/// What happens at the ends of the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Boundary {
    /// Only the points the full filter reaches: n − 2w of them.
    None,
    /// Repeat the first and last point w times (w_ma without the correction): n points.
    Padding,
    /// Treat the path as closed: n points.
    Wrapping,
    /// Keep the end points and filter the points near the ends with ever smaller widths: n points.
    FillBoundary,
}

impl FromStr for Boundary {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "none" => Ok(Boundary::None),
            "padding" => Ok(Boundary::Padding),
            "wrapping" => Ok(Boundary::Wrapping),
            "fill_boundary" => Ok(Boundary::FillBoundary),
            other => Err(format!(
                "unknown boundary mode {other:?}: expected none, padding, wrapping or fill_boundary"
            )),
        }
    }
}

impl fmt::Display for Boundary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Boundary::None => "none",
            Boundary::Padding => "padding",
            Boundary::Wrapping => "wrapping",
            Boundary::FillBoundary => "fill_boundary",
        })
    }
}

/// CCMA settings. Half-widths are in samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ccma {
    /// Half-width of the moving average, samples (≥ 1; the paper uses 30).
    pub w_ma: usize,
    /// Half-width of the curvature-correction average, samples (the paper uses 30).
    pub w_cc: usize,
    /// Kernel of the moving average.
    pub kernel_ma: Kernel,
    /// Kernel of the correction average.
    pub kernel_cc: Kernel,
    /// End handling.
    pub boundary: Boundary,
    /// Whether the curvature correction is applied (off: a plain moving average).
    pub correction: bool,
}

impl Default for Ccma {
    /// The paper's widths (w_ma = w_cc = 30) with the reference's hanning kernels and padding.
    fn default() -> Self {
        Ccma {
            w_ma: 30,
            w_cc: 30,
            kernel_ma: Kernel::Hanning,
            kernel_cc: Kernel::Hanning,
            boundary: Boundary::Padding,
            correction: true,
        }
    }
}

/// Why CCMA cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmoothError {
    /// Fewer points than the filter needs.
    #[error("CCMA needs at least {needed} points here, got {got}")]
    TooFewPoints {
        /// Points needed.
        needed: usize,
        /// Points given.
        got: usize,
    },
    /// A setting is out of range.
    #[error("CCMA setting {0}")]
    Invalid(String),
    /// The caller's [`Cancel`] was raised.
    #[error("cancelled")]
    Cancelled,
}

impl From<Cancelled> for SmoothError {
    fn from(_: Cancelled) -> Self {
        SmoothError::Cancelled
    }
}

/// Output points between two looks at the cancellation flag.
const CANCEL_EVERY: usize = 1024;

/// Guard for collinear or repeated points: |v1 × v2| below this fraction of |v1|·|v2| counts
/// as a straight line (zero curvature).
const COLLINEAR: f64 = 1e-12;
/// The reference's floor on the shrink ratio.
const MIN_RADIUS_RATIO: f64 = 0.35;

/// The kernel of `kind` with `size` = 2k+1 weights, summing to 1.
pub fn kernel(kind: Kernel, size: usize) -> Vec<f64> {
    let m = size.max(1);
    let raw: Vec<f64> = match kind {
        Kernel::Uniform => vec![1.0; m],
        Kernel::Pascal => {
            let mut row = vec![1.0f64];
            for _ in 1..m {
                let mut next = vec![1.0; row.len() + 1];
                for i in 1..row.len() {
                    next[i] = row[i - 1] + row[i];
                }
                row = next;
            }
            row
        }
        Kernel::Hanning => (1..=m)
            .map(|i| 0.5 * (1.0 - (std::f64::consts::TAU * i as f64 / (m + 1) as f64).cos()))
            .collect(),
        Kernel::Normal { rho } => {
            let a = inverse_normal_cdf((1.0 - rho) / 2.0);
            let edges: Vec<f64> = (0..=m)
                .map(|i| a + (-2.0 * a) * i as f64 / m as f64)
                .collect();
            return edges
                .windows(2)
                .map(|e| (normal_cdf(e[1]) - normal_cdf(e[0])) / rho)
                .collect();
        }
    };
    let sum: f64 = raw.iter().sum();
    raw.into_iter().map(|w| w / sum).collect()
}

/// Φ, the standard normal distribution function, by the everywhere-convergent series of erf
/// (accurate to about 1e-13 for |x| < 6, beyond which it is 0 or 1 to double precision).
fn normal_cdf(x: f64) -> f64 {
    if x < -8.0 {
        return 0.0;
    }
    if x > 8.0 {
        return 1.0;
    }
    let z = x / std::f64::consts::SQRT_2;
    // erf(z) = 2/√π · e^{-z²} · Σ 2^n z^{2n+1} / (1·3·…·(2n+1)), all terms positive.
    let mut term = z;
    let mut sum = z;
    let mut n = 0.0;
    while term.abs() > 1e-17 * sum.abs().max(1e-300) {
        n += 1.0;
        term *= 2.0 * z * z / (2.0 * n + 1.0);
        sum += term;
        if n > 500.0 {
            break;
        }
    }
    let erf = 2.0 / std::f64::consts::PI.sqrt() * (-z * z).exp() * sum;
    0.5 * (1.0 + erf)
}

/// Φ⁻¹ by bisection on [`normal_cdf`].
fn inverse_normal_cdf(p: f64) -> f64 {
    let (mut lo, mut hi) = (-8.0, 8.0);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if normal_cdf(mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The widths with which `fill_boundary` filters the points near the ends, from the full
/// `(w_ma, w_cc)` down to `(0, 0)`: the k-th entry has `w_ma + w_cc + 1 = w − k`.
pub fn descending_widths(w_ma: usize, w_cc: usize) -> Vec<(usize, usize)> {
    let (mut a, mut c) = (w_ma, w_cc);
    let mut out = Vec::new();
    while a > 0 || c > 0 {
        if c >= a {
            c -= 1;
        } else {
            a -= 1;
        }
        out.push((a, c));
    }
    out
}

type P3 = [f64; 3];

fn sub(a: P3, b: P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn norm(a: P3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The kernels of one pair of half-widths. Only the widths in use are built: `fill_boundary`
/// builds each smaller pair as it steps down, so memory stays linear in the width.
struct Kernels {
    ma: Vec<f64>,
    cc: Vec<f64>,
}

impl Kernels {
    fn new(p: &Ccma, w_ma: usize, w_cc: usize) -> Self {
        Kernels {
            ma: kernel(p.kernel_ma, 2 * w_ma + 1),
            cc: kernel(p.kernel_cc, 2 * w_cc + 1),
        }
    }
}

/// The moving average, "valid" part: `points.len() − 2·w_ma` points.
fn moving_average(points: &[P3], k: &[f64], cancel: Cancel<'_>) -> Result<Vec<P3>, Cancelled> {
    let m = k.len();
    if points.len() < m {
        return Ok(Vec::new());
    }
    let mut out = Vec::with_capacity(points.len() - m + 1);
    for i in 0..=points.len() - m {
        if i % CANCEL_EVERY == 0 {
            cancel.check()?;
        }
        let mut acc = [0.0; 3];
        for (w, p) in k.iter().zip(&points[i..i + m]) {
            acc[0] += w * p[0];
            acc[1] += w * p[1];
            acc[2] += w * p[2];
        }
        out.push(acc);
    }
    Ok(out)
}

/// How much the moving average with kernel `k_ma` (half-width `w_ma`) shrinks a circle whose
/// points are `2α` apart as seen from its centre: `k₀ + 2 Σ k_j cos(jα)`. The cosines come from
/// the Chebyshev recurrence cos(jα) = 2 cos α cos((j−1)α) − cos((j−2)α): one cosine a point
/// instead of `w_ma`, within a few ulps for kernels of this size.
fn radius_ratio(k_ma: &[f64], w_ma: usize, alpha: f64) -> f64 {
    let (c1, mut before, mut cos_j) = (alpha.cos(), 1.0, 1.0);
    let mut r = k_ma[w_ma];
    for j in 1..=w_ma {
        (before, cos_j) = (
            cos_j,
            if j == 1 {
                c1
            } else {
                2.0 * c1 * cos_j - before
            },
        );
        r += 2.0 * k_ma[w_ma + j] * cos_j;
    }
    r
}

/// The full filter with boundary mode `none`: `n − 2(w_ma + w_cc + 1)` points (or `n − 2·w_ma`
/// without the correction). `points` must be long enough.
fn filter_none(
    points: &[P3],
    w_ma: usize,
    w_cc: usize,
    correction: bool,
    kernels: &Kernels,
    cancel: Cancel<'_>,
) -> Result<Vec<P3>, Cancelled> {
    let k_ma = &kernels.ma;
    let ma = moving_average(points, k_ma, cancel)?;
    if !correction {
        return Ok(ma);
    }
    let w = w_ma + w_cc + 1;
    let n = points.len();
    if n < 2 * w + 1 {
        return Ok(Vec::new());
    }
    // Curvature, binormal and shrink ratio at every inner point of the average.
    let len = ma.len();
    let mut kappa = vec![0.0; len];
    let mut binormal = vec![[0.0; 3]; len];
    let mut ratio = vec![0.0; len];
    for i in 1..len - 1 {
        if i % CANCEL_EVERY == 0 {
            cancel.check()?;
        }
        let v1 = sub(ma[i], ma[i - 1]);
        let v2 = sub(ma[i + 1], ma[i]);
        let c = cross(v1, v2);
        let cn = norm(c);
        let (n1, n2) = (norm(v1), norm(v2));
        let chord = norm(sub(ma[i + 1], ma[i - 1]));
        if cn > COLLINEAR * n1 * n2 && chord > 0.0 {
            kappa[i] = 2.0 * cn / (n1 * n2 * chord);
            binormal[i] = [c[0] / cn, c[1] / cn, c[2] / cn];
            let alpha = (kappa[i] * chord / 2.0).min(1.0).asin();
            ratio[i] = radius_ratio(k_ma, w_ma, alpha).max(MIN_RADIUS_RATIO);
        }
    }
    let k_cc = &kernels.cc;
    let mut out = Vec::with_capacity(n - 2 * w);
    for j in 0..n - 2 * w {
        if j % CANCEL_EVERY == 0 {
            cancel.check()?;
        }
        out.push({
            let c = j + w_cc + 1;
            let tangent = sub(ma[c + 1], ma[c - 1]);
            let tn = norm(tangent);
            let mut shift = [0.0; 3];
            for (q, &weight) in k_cc.iter().enumerate() {
                let i = j + q + 1;
                if kappa[i] == 0.0 {
                    continue;
                }
                let s = weight * (1.0 / kappa[i]) * (1.0 / ratio[i] - 1.0);
                shift[0] += binormal[i][0] * s;
                shift[1] += binormal[i][1] * s;
                shift[2] += binormal[i][2] * s;
            }
            if tn == 0.0 {
                ma[c]
            } else {
                let t = [tangent[0] / tn, tangent[1] / tn, tangent[2] / tn];
                let d = cross(t, shift);
                [ma[c][0] + d[0], ma[c][1] + d[1], ma[c][2] + d[2]]
            }
        });
    }
    Ok(out)
}

/// Smooths a path with CCMA. 2D paths are given with z = 0.
///
/// # Errors
/// [`SmoothError::Invalid`] for `w_ma = 0` or a normal kernel's ρ outside (0, 1);
/// [`SmoothError::TooFewPoints`] below 3 points, or below `2w + 1` points for the modes `none`
/// and `fill_boundary`, or below `w` points for `wrapping`.
pub fn ccma(points: &[P3], p: &Ccma) -> Result<Vec<P3>, SmoothError> {
    ccma_until(points, p, Cancel::NEVER)
}

/// [`ccma`], stopping early when `cancel` is raised.
///
/// # Errors
/// As [`ccma`]; [`SmoothError::Cancelled`] once `cancel` is raised.
pub fn ccma_until(points: &[P3], p: &Ccma, cancel: Cancel<'_>) -> Result<Vec<P3>, SmoothError> {
    if p.w_ma == 0 {
        return Err(SmoothError::Invalid("w_ma must be at least 1".into()));
    }
    for k in [p.kernel_ma, p.kernel_cc] {
        if let Kernel::Normal { rho } = k
            && !(rho > 0.0 && rho < 1.0)
        {
            return Err(SmoothError::Invalid(format!(
                "rho = {rho} must be in (0, 1)"
            )));
        }
    }
    let n = points.len();
    if n < 3 {
        return Err(SmoothError::TooFewPoints { needed: 3, got: n });
    }
    let w = if p.correction {
        p.w_ma + p.w_cc + 1
    } else {
        p.w_ma
    };
    let kernels = Kernels::new(p, p.w_ma, p.w_cc);
    let run = |pts: &[P3]| filter_none(pts, p.w_ma, p.w_cc, p.correction, &kernels, cancel);
    match p.boundary {
        Boundary::None => {
            if n < 2 * w + 1 {
                return Err(SmoothError::TooFewPoints {
                    needed: 2 * w + 1,
                    got: n,
                });
            }
            Ok(run(points)?)
        }
        Boundary::Padding => {
            let mut padded = Vec::with_capacity(n + 2 * w);
            padded.extend(std::iter::repeat_n(points[0], w));
            padded.extend_from_slice(points);
            padded.extend(std::iter::repeat_n(points[n - 1], w));
            Ok(run(&padded)?)
        }
        Boundary::Wrapping => {
            if n < w {
                return Err(SmoothError::TooFewPoints { needed: w, got: n });
            }
            let mut padded = Vec::with_capacity(n + 2 * w);
            padded.extend_from_slice(&points[n - w..]);
            padded.extend_from_slice(points);
            padded.extend_from_slice(&points[..w]);
            Ok(run(&padded)?)
        }
        Boundary::FillBoundary => {
            if n < 2 * w + 1 {
                return Err(SmoothError::TooFewPoints {
                    needed: 2 * w + 1,
                    got: n,
                });
            }
            let mut out = vec![[0.0; 3]; n];
            out[0] = points[0];
            out[n - 1] = points[n - 1];
            out[w..n - w].copy_from_slice(&run(points)?);
            let widths: Vec<(usize, usize)> = if p.correction {
                descending_widths(p.w_ma, p.w_cc)
            } else {
                (0..p.w_ma).rev().map(|a| (a, 0)).collect()
            };
            // widths[k] reaches exactly the point at distance (w − 1 − k) from each end.
            for (k, &(a, c)) in widths.iter().enumerate() {
                let i = w - 1 - k;
                if i == 0 {
                    continue;
                }
                let (head, tail) = (&points[..2 * i + 1], &points[n - 2 * i - 1..]);
                // Width (0, c) is a plain 3-point moving average around the point.
                let small = Kernels::new(p, a.max(1), c);
                let one = |pts: &[P3]| -> Result<P3, Cancelled> {
                    Ok(if a == 0 {
                        let mid = pts.len() / 2;
                        moving_average(&pts[mid - 1..=mid + 1], &small.ma, cancel)?[0]
                    } else if p.correction {
                        filter_none(pts, a, c, true, &small, cancel)?[0]
                    } else {
                        moving_average(pts, &small.ma, cancel)?[0]
                    })
                };
                out[i] = one(head)?;
                out[n - 1 - i] = one(tail)?;
            }
            Ok(out)
        }
    }
}

/// The filter [`smooth_tracks`] runs on a segment of `n` points sampled every `dt_s`, for
/// half-widths in seconds: the widths rounded to samples and capped at the segment's length (a
/// window wider than the segment averages the whole segment either way, so the kernels stay as
/// small as the data); `fill_boundary` where the segment is long enough, else `padding`.
fn segment_filter(n: usize, dt_s: f64, ma_s: f64, cc_s: f64) -> Ccma {
    let w_ma = ((ma_s / dt_s).round().min(n as f64) as usize).max(1);
    let w_cc = (cc_s / dt_s).round().min(n as f64) as usize;
    let boundary = if n > 2 * (w_ma + w_cc + 1) {
        Boundary::FillBoundary
    } else {
        Boundary::Padding
    };
    Ccma {
        w_ma,
        w_cc,
        boundary,
        ..Ccma::default()
    }
}

/// Inner-loop steps of the corrected filter over `m` points with half-widths `a` and `c`: the
/// moving average's kernel taps, the shrink ratio's cosine terms and the correction's taps.
fn filter_steps(m: usize, a: usize, c: usize) -> f64 {
    let averaged = m.saturating_sub(2 * a) as f64;
    let out = m.saturating_sub(2 * (a + c + 1)) as f64;
    averaged * (2 * a + 1) as f64 + averaged * a as f64 + out * (2 * c + 1) as f64
}

/// Inner-loop steps [`smooth_tracks`] spends on a segment of `n` points sampled every `dt_s`
/// (see [`filter_steps`]), the `fill_boundary` step-down included: its last points are each
/// smoothed by a filter of their own, which makes the boundary cubic in the window.
pub fn segment_steps(n: usize, dt_s: f64, ma_s: f64, cc_s: f64) -> f64 {
    if n < 3 {
        return 0.0;
    }
    let p = segment_filter(n, dt_s, ma_s, cc_s);
    let w = p.w_ma + p.w_cc + 1;
    match p.boundary {
        Boundary::FillBoundary => {
            let edges: f64 = descending_widths(p.w_ma, p.w_cc)
                .iter()
                .enumerate()
                .filter(|&(k, _)| w - 1 - k > 0)
                .map(|(k, &(a, c))| {
                    if a == 0 {
                        3.0
                    } else {
                        filter_steps(2 * (w - 1 - k) + 1, a, c)
                    }
                })
                .sum();
            filter_steps(n, p.w_ma, p.w_cc) + 2.0 * edges
        }
        _ => filter_steps(n + 2 * w, p.w_ma, p.w_cc),
    }
}

/// Smooths every segment of every resampled track with CCMA, half-widths given in seconds and
/// rounded to samples of each segment's grid. Segments too short for the full filter are
/// smoothed with `padding`, which works on any length of 3 or more.
///
/// # Errors
/// [`Cancelled`] once `cancel` is raised.
pub fn smooth_tracks(
    tracks: &[crate::resample::Resampled],
    ma_s: f64,
    cc_s: f64,
    cancel: Cancel<'_>,
) -> Result<Vec<crate::resample::Resampled>, Cancelled> {
    crate::par::map(tracks, |tr| {
        let mut segments = Vec::with_capacity(tr.segments.len());
        for seg in &tr.segments {
            let p = segment_filter(seg.points.len(), seg.dt_s, ma_s, cc_s);
            let points = match ccma_until(&seg.points, &p, cancel) {
                Ok(points) => points,
                Err(SmoothError::Cancelled) => return Err(Cancelled),
                Err(_) => seg.points.clone(),
            };
            segments.push(crate::resample::Segment {
                points,
                ..seg.clone()
            });
        }
        Ok(crate::resample::Resampled {
            id: tr.id.clone(),
            segments,
        })
    })
    .into_iter()
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-6;

    fn close(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < TOL, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn kernels_match_the_reference_values() {
        close(&kernel(Kernel::Hanning, 3), &[0.25, 0.5, 0.25]);
        close(
            &kernel(Kernel::Hanning, 5),
            &[1.0 / 12.0, 0.25, 1.0 / 3.0, 0.25, 1.0 / 12.0],
        );
        close(
            &kernel(Kernel::Hanning, 7),
            &[
                0.0366116524,
                0.125,
                0.2133883476,
                0.25,
                0.2133883476,
                0.125,
                0.0366116524,
            ],
        );
        close(
            &kernel(Kernel::Pascal, 5),
            &[0.0625, 0.25, 0.375, 0.25, 0.0625],
        );
        close(
            &kernel(Kernel::Pascal, 7),
            &[
                0.015625, 0.09375, 0.234375, 0.3125, 0.234375, 0.09375, 0.015625,
            ],
        );
        close(&kernel(Kernel::Uniform, 4), &[0.25; 4]);
        let normal = kernel(Kernel::Normal { rho: 0.99 }, 5);
        assert!((normal.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(normal[2] > normal[1] && normal[1] > normal[0]);
        assert!((normal[0] - normal[4]).abs() < 1e-12);
        assert!((normal_cdf(1.959963984540054) - 0.975).abs() < 1e-12);
    }

    #[test]
    fn fill_boundary_steps_down_as_the_reference() {
        assert_eq!(
            descending_widths(5, 3),
            [
                (4, 3),
                (3, 3),
                (3, 2),
                (2, 2),
                (2, 1),
                (1, 1),
                (1, 0),
                (0, 0)
            ]
        );
    }

    fn circle() -> Vec<P3> {
        (0..12)
            .map(|i| {
                let a = (30.0 * i as f64).to_radians();
                [a.cos(), a.sin(), 0.0]
            })
            .collect()
    }

    fn helix() -> Vec<P3> {
        (0..12)
            .map(|i| {
                let a = 0.4 * i as f64;
                [2.0 * a.cos(), 2.0 * a.sin(), 0.3 * i as f64]
            })
            .collect()
    }

    fn params(w_ma: usize, w_cc: usize, boundary: Boundary, correction: bool) -> Ccma {
        Ccma {
            w_ma,
            w_cc,
            kernel_ma: Kernel::Hanning,
            kernel_cc: Kernel::Hanning,
            boundary,
            correction,
        }
    }

    fn close_points(a: &[P3], b: &[P3]) {
        assert_eq!(a.len(), b.len(), "{a:?}");
        for (p, q) in a.iter().zip(b) {
            close(p, q);
        }
    }

    #[test]
    fn the_radius_ratio_recurrence_matches_a_cosine_per_term() {
        for kind in [
            Kernel::Uniform,
            Kernel::Pascal,
            Kernel::Hanning,
            Kernel::Normal { rho: NORMAL_RHO },
        ] {
            for w in [1, 2, 5, 15, 40] {
                let k = kernel(kind, 2 * w + 1);
                for alpha in [0.0, 1e-6, 0.01, 0.3, 1.0, std::f64::consts::FRAC_PI_2] {
                    let direct = k[w]
                        + (1..=w)
                            .map(|j| 2.0 * k[w + j] * (j as f64 * alpha).cos())
                            .sum::<f64>();
                    let r = radius_ratio(&k, w, alpha);
                    assert!(
                        (r - direct).abs() < 1e-13,
                        "{kind:?} w {w} α {alpha}: {r} vs {direct}"
                    );
                }
            }
        }
    }

    #[test]
    fn v1_a_sampled_circle_comes_back_exactly() {
        let c = circle();
        let ma = ccma(&c, &params(1, 1, Boundary::None, false)).unwrap();
        assert_eq!(ma.len(), 10);
        for p in &ma {
            assert!((norm(*p) - 0.9330127019).abs() < TOL);
        }
        let out = ccma(&c, &params(1, 1, Boundary::None, true)).unwrap();
        close_points(&out, &c[3..9]);
        let out = ccma(&c, &params(1, 1, Boundary::Wrapping, true)).unwrap();
        close_points(&out, &c);
    }

    #[test]
    fn v2_a_helix() {
        let h = helix();
        let ma = ccma(&h, &params(2, 1, Boundary::None, false)).unwrap();
        assert_eq!(ma.len(), 8);
        for p in &ma {
            assert!((p[0].hypot(p[1]) - 1.819963).abs() < TOL);
        }
        close(&ma[0], &[1.267981, 1.305562, 0.600000]);
        let none = ccma(&h, &params(2, 1, Boundary::None, true)).unwrap();
        let expected_none = [
            [-0.058312, 1.996154, 1.200000],
            [-0.831048, 1.815872, 1.500000],
            [-1.472579, 1.348904, 1.800000],
            [-1.881623, 0.668973, 2.100000],
        ];
        close_points(&none, &expected_none);
        for p in &none {
            assert!((p[0].hypot(p[1]) - 1.997006).abs() < TOL);
        }
        let fill = ccma(&h, &params(2, 1, Boundary::FillBoundary, true)).unwrap();
        let expected_fill = [
            [2.000000, 0.000000, 0.000000],
            [1.769414, 0.748096, 0.300000],
            [1.393113, 1.434403, 0.600000],
            [0.724404, 1.863276, 0.900000],
            [-0.058312, 1.996154, 1.200000],
            [-0.831048, 1.815872, 1.500000],
            [-1.472579, 1.348904, 1.800000],
            [-1.881623, 0.668973, 2.100000],
            [-1.995730, -0.116698, 2.400000],
            [-1.793130, -0.884850, 2.700000],
            [-1.255689, -1.453864, 3.000000],
            [-0.614666, -1.903204, 3.300000],
        ];
        close_points(&fill, &expected_fill);
    }

    #[test]
    fn every_mode_returns_the_documented_length() {
        let h: Vec<P3> = (0..40)
            .map(|i| [i as f64, (i as f64 * 0.3).sin(), 0.0])
            .collect();
        for correction in [true, false] {
            let w = if correction { 6 } else { 3 };
            assert_eq!(
                ccma(&h, &params(3, 2, Boundary::None, correction))
                    .unwrap()
                    .len(),
                40 - 2 * w
            );
            for b in [
                Boundary::Padding,
                Boundary::Wrapping,
                Boundary::FillBoundary,
            ] {
                let out = ccma(&h, &params(3, 2, b, correction)).unwrap();
                assert_eq!(out.len(), 40, "{b} correction {correction}");
                assert!(out.iter().flatten().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn straight_and_repeated_points_pass_through() {
        let line: Vec<P3> = (0..20).map(|i| [i as f64 * 0.1, 2.0, 1.0]).collect();
        let out = ccma(&line, &params(2, 2, Boundary::None, true)).unwrap();
        close_points(&out, &line[5..15]);
        let still = vec![[1.0, 2.0, 3.0]; 20];
        let out = ccma(&still, &params(2, 2, Boundary::Padding, true)).unwrap();
        close_points(&out, &still);
    }

    #[test]
    fn bad_settings_and_short_paths_are_errors() {
        let h = helix();
        assert!(matches!(
            ccma(&h[..2], &params(1, 1, Boundary::Padding, true)),
            Err(SmoothError::TooFewPoints { needed: 3, got: 2 })
        ));
        assert!(matches!(
            ccma(&h, &params(5, 5, Boundary::None, true)),
            Err(SmoothError::TooFewPoints {
                needed: 23,
                got: 12
            })
        ));
        assert!(matches!(
            ccma(&h, &params(0, 1, Boundary::None, true)),
            Err(SmoothError::Invalid(_))
        ));
        let mut p = params(1, 1, Boundary::None, true);
        p.kernel_cc = Kernel::Normal { rho: 1.0 };
        assert!(matches!(ccma(&h, &p), Err(SmoothError::Invalid(_))));
        assert_eq!(
            ccma(&h, &params(2, 2, Boundary::Padding, true))
                .unwrap()
                .len(),
            12,
            "padding works on short paths"
        );
    }
}
