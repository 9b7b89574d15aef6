//! The image ellipse: a robust conic fit to the silhouette points (step 3 of the module).

use super::{MAX_AXIS_RATIO, median};
use crate::rng::SplitMix64;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// An ellipse in frame pixels (pixel centres at integers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EllipsePx {
    /// Centre (u, v), px.
    pub centre_px: [f64; 2],
    /// Semi-axes (along the angle, across it), px.
    pub semi_axes_px: [f64; 2],
    /// Angle of the first axis from the u axis, radians.
    pub angle_rad: f64,
}

impl EllipsePx {
    /// The point at parameter `phi` (radians) on the ellipse, px.
    pub fn point_at(&self, phi: f64) -> [f64; 2] {
        let (s, c) = self.angle_rad.sin_cos();
        let (x, y) = (self.semi_axes_px[0] * phi.cos(), self.semi_axes_px[1] * phi.sin());
        [self.centre_px[0] + c * x - s * y, self.centre_px[1] + s * x + c * y]
    }

    /// The conic `[A, B, C, D, E, F]` of `A u² + B u v + C v² + D u + E v + F = 0`, negative inside.
    pub fn conic(&self) -> [f64; 6] {
        let (s, c) = self.angle_rad.sin_cos();
        let (ia, ib) = (1.0 / self.semi_axes_px[0].powi(2), 1.0 / self.semi_axes_px[1].powi(2));
        let a = c * c * ia + s * s * ib;
        let b = 2.0 * c * s * (ia - ib);
        let cc = s * s * ia + c * c * ib;
        let [u0, v0] = self.centre_px;
        let d = -2.0 * a * u0 - b * v0;
        let e = -2.0 * cc * v0 - b * u0;
        let f = a * u0 * u0 + b * u0 * v0 + cc * v0 * v0 - 1.0;
        [a, b, cc, d, e, f]
    }

    pub(super) fn is_finite(&self) -> bool {
        self.centre_px.iter().chain(&self.semi_axes_px).all(|v| v.is_finite()) && self.angle_rad.is_finite()
    }
}

/// A robust ellipse fit to contour points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EllipseFit {
    /// The ellipse (in the points' coordinates).
    pub ellipse: EllipsePx,
    /// RMS Sampson distance of the points kept (weight > 0), px.
    pub rms_px: f64,
    /// Points kept.
    pub inliers: usize,
}

/// RANSAC iterations (fixed seed).
const RANSAC_ITERS: usize = 96;
/// Seed of the RANSAC generator.
const RANSAC_SEED: u64 = 0x05EE_DF17;

/// Direct least-squares ellipse fit (Fitzgibbon, Halír-Flusser form) to the points with weights `wt` (all
/// 1 when None), in coordinates normalized by `(m, s)`. Returns the conic in normalized coordinates.
fn direct_fit(pts: &[[f64; 2]], idx: &[usize], wt: Option<&[f64]>, m: [f64; 2], s: f64) -> Option<[f64; 6]> {
    // The 15 distinct moments of the scatter of [x², xy, y², x, y, 1].
    let mut mo = [0.0f64; 15];
    for &i in idx {
        let wi = wt.map_or(1.0, |w| w[i]);
        if wi <= 0.0 {
            continue;
        }
        let (x, y) = ((pts[i][0] - m[0]) / s, (pts[i][1] - m[1]) / s);
        let (xx, xy, yy) = (x * x, x * y, y * y);
        let v = [xx * xx, xx * xy, xx * yy, xy * yy, yy * yy, xx * x, xx * y, x * yy, yy * y, xx, xy, yy, x, y, 1.0];
        for (a, b) in mo.iter_mut().zip(v) {
            *a += wi * b;
        }
    }
    let [x4, x3y, x2y2, xy3, y4, x3, x2y, xy2, y3, x2, xy, y2, x1, y1, total] = mo;
    if total <= 0.0 {
        return None;
    }
    let s1 = Matrix3::new(x4, x3y, x2y2, x3y, x2y2, xy3, x2y2, xy3, y4);
    let s2 = Matrix3::new(x3, x2y, x2, x2y, xy2, xy, xy2, y3, y2);
    let s3 = Matrix3::new(x2, xy, x1, xy, y2, y1, x1, y1, total);
    let t = -s3.try_inverse()? * s2.transpose();
    let mm = s1 + s2 * t;
    // C1⁻¹ M with C1 = [[0, 0, 2], [0, -1, 0], [2, 0, 0]].
    let mp = Matrix3::from_rows(&[mm.row(2) * 0.5, -mm.row(1), mm.row(0) * 0.5]);
    if !mp.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for lam in eigenvalues3(&mp).into_iter().flatten() {
        let a = mp - Matrix3::identity() * lam;
        // Null vector: the largest cross product of two rows.
        let (r0, r1, r2) = (a.row(0).transpose(), a.row(1).transpose(), a.row(2).transpose());
        let v =
            [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)].into_iter().max_by(|p, q| p.norm().total_cmp(&q.norm()))?;
        let n = v.norm();
        if !(n > 0.0 && n.is_finite()) {
            continue;
        }
        let v = v / n;
        let cond = 4.0 * v[0] * v[2] - v[1] * v[1];
        if cond > 0.0 && best.is_none_or(|(c, _)| cond > c) {
            best = Some((cond, v));
        }
    }
    let (_, a1) = best?;
    let a2 = t * a1;
    let c = [a1[0], a1[1], a1[2], a2[0], a2[1], a2[2]];
    c.iter().all(|v| v.is_finite()).then_some(c)
}

/// The real eigenvalues of a 3x3 matrix: the roots of its characteristic cubic (closed form, no
/// iteration; complex pairs give None).
fn eigenvalues3(m: &Matrix3<f64>) -> [Option<f64>; 3] {
    let tr = m.trace();
    let minors = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)] + m[(0, 0)] * m[(2, 2)] - m[(0, 2)] * m[(2, 0)]
        + m[(1, 1)] * m[(2, 2)]
        - m[(1, 2)] * m[(2, 1)];
    let det = m.determinant();
    // λ³ - tr λ² + minors λ - det = 0; λ = μ + tr/3 gives μ³ + p μ + q = 0.
    let p = minors - tr * tr / 3.0;
    let q = -2.0 * tr.powi(3) / 27.0 + tr * minors / 3.0 - det;
    let shift = tr / 3.0;
    let disc = q * q / 4.0 + p.powi(3) / 27.0;
    if p.abs() < 1e-300 && q.abs() < 1e-300 {
        return [Some(shift), None, None];
    }
    if disc > 0.0 {
        let sq = disc.sqrt();
        return [Some((-q / 2.0 + sq).cbrt() + (-q / 2.0 - sq).cbrt() + shift), None, None];
    }
    // Three real roots (trigonometric form); p < 0 here.
    let r = (-p / 3.0).sqrt();
    let phi = (3.0 * q / (2.0 * p * r)).clamp(-1.0, 1.0).acos() / 3.0;
    std::array::from_fn(|k| Some(2.0 * r * (phi - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() + shift))
}

/// The ellipse of a conic `[a, b, c, d, e, f]`, None unless it is a real ellipse.
pub(super) fn conic_to_ellipse(k: [f64; 6]) -> Option<EllipsePx> {
    let [a, b, c, d, e, f] = k;
    let det = 4.0 * a * c - b * b;
    if det <= 0.0 || !det.is_finite() {
        return None;
    }
    let u0 = (b * e - 2.0 * c * d) / det;
    let v0 = (b * d - 2.0 * a * e) / det;
    let f0 = a * u0 * u0 + b * u0 * v0 + c * v0 * v0 + d * u0 + e * v0 + f;
    // Eigen of [[a, b/2], [b/2, c]].
    let (tr, diff) = (a + c, ((a - c).powi(2) + b * b).sqrt());
    let (l1, l2) = (0.5 * (tr + diff), 0.5 * (tr - diff));
    let (q1, q2) = (-f0 / l1, -f0 / l2);
    if !(q1 > 0.0 && q2 > 0.0) {
        return None;
    }
    // Eigenvector of l2 (the smaller eigenvalue: the major axis).
    let angle = if b.abs() < 1e-300 && (a - c).abs() < 1e-300 {
        0.0
    } else {
        0.5 * b.atan2(a - c) + std::f64::consts::FRAC_PI_2
    };
    let e = EllipsePx { centre_px: [u0, v0], semi_axes_px: [q2.sqrt(), q1.sqrt()], angle_rad: angle };
    e.is_finite().then_some(e)
}

/// Sampson distance (first-order geometric distance) of a point to a conic, px.
pub(super) fn sampson(k: &[f64; 6], p: [f64; 2]) -> f64 {
    let [a, b, c, d, e, f] = *k;
    let (x, y) = (p[0], p[1]);
    let v = a * x * x + b * x * y + c * y * y + d * x + e * y + f;
    let gx = 2.0 * a * x + b * y + d;
    let gy = b * x + 2.0 * c * y + e;
    let g = (gx * gx + gy * gy).sqrt();
    if g > 0.0 { v / g } else { f64::INFINITY }
}

/// Robust ellipse fit to points (px): RANSAC on 6-point samples with a fixed seed, then iteratively
/// reweighted direct least squares (Tukey). None for fewer than 6 points or points that determine no
/// ellipse (collinear, a line segment, a hyperbola).
pub fn fit_ellipse(pts: &[[f64; 2]]) -> Option<EllipseFit> {
    let n = pts.len();
    if n < 6 {
        return None;
    }
    let norm = Normalized::of(pts)?;
    let all: Vec<usize> = (0..n).collect();
    let e = ransac_seed(pts, &all, &norm)?;
    let (e, wt) = refine_irls(pts, &all, &norm, e);
    let k = e.conic();
    let (mut ss, mut kept) = (0.0, 0usize);
    for (p, wi) in pts.iter().zip(&wt) {
        if *wi > 0.0 {
            ss += sampson(&k, *p).powi(2);
            kept += 1;
        }
    }
    if kept < 6 {
        return None;
    }
    Some(EllipseFit { ellipse: e, rms_px: (ss / kept as f64).sqrt(), inliers: kept })
}

/// The points' normalization for the direct fit: centroid `m` and RMS distance `s` from it, px.
struct Normalized {
    m: [f64; 2],
    s: f64,
}

impl Normalized {
    /// None when the points coincide or are not finite.
    fn of(pts: &[[f64; 2]]) -> Option<Normalized> {
        let n = pts.len() as f64;
        let mut m = [0.0; 2];
        for p in pts {
            m[0] += p[0] / n;
            m[1] += p[1] / n;
        }
        let s = (pts.iter().map(|p| (p[0] - m[0]).powi(2) + (p[1] - m[1]).powi(2)).sum::<f64>() / n).sqrt();
        (s > 1e-9 && s.is_finite()).then_some(Normalized { m, s })
    }

    /// The direct fit to the points `idx` (weights `wt`), back in px, when it is a plausible ellipse.
    fn fit(&self, pts: &[[f64; 2]], idx: &[usize], wt: Option<&[f64]>) -> Option<EllipsePx> {
        let (m, s) = (self.m, self.s);
        let e = conic_to_ellipse(direct_fit(pts, idx, wt, m, s)?)?;
        let e = EllipsePx {
            centre_px: [m[0] + s * e.centre_px[0], m[1] + s * e.centre_px[1]],
            semi_axes_px: [s * e.semi_axes_px[0], s * e.semi_axes_px[1]],
            angle_rad: e.angle_rad,
        };
        let [a, b] = e.semi_axes_px;
        (a.max(b) <= MAX_AXIS_RATIO * a.min(b) && a.max(b) <= 10.0 * s).then_some(e)
    }
}

/// The plain direct fit, or where it leaves more than 5% of the points off it (occlusion labels missed)
/// the RANSAC sample whose ellipse has most points within 1 px.
fn ransac_seed(pts: &[[f64; 2]], all: &[usize], norm: &Normalized) -> Option<EllipsePx> {
    let n = pts.len();
    let mut ell = norm.fit(pts, all, None);
    let thr = 1.0f64.max(0.01 * norm.s);
    // Scored on at most 128 of the points, evenly spread.
    let every = n.div_ceil(128).max(1);
    let score = |e: &EllipsePx| {
        let k = e.conic();
        pts.iter().step_by(every).filter(|&&p| sampson(&k, p).abs() < thr).count()
    };
    let mut best = ell.map_or(0, |e| score(&e));
    let scored = n.div_ceil(every);
    if n >= 12 && (best as f64) < 0.95 * scored as f64 {
        let mut rng = SplitMix64::new(RANSAC_SEED ^ n as u64);
        let mut sample = [0usize; 6];
        for _ in 0..RANSAC_ITERS {
            for k in 0..6 {
                sample[k] = loop {
                    let i = (rng.next_u64() % n as u64) as usize;
                    if !sample[..k].contains(&i) {
                        break i;
                    }
                };
            }
            let Some(e) = norm.fit(pts, &sample, None) else {
                continue;
            };
            let c = score(&e);
            if c > best {
                best = c;
                ell = Some(e);
            }
        }
    }
    ell
}

/// Tukey's biweight of each residual of `r` (px) into `wt`, its scale 4.685 robust standard deviations
/// (from the MAD), at least 1.5 px.
pub(super) fn tukey_weights(r: &[f64], wt: &mut [f64]) {
    let mut a: Vec<f64> = r.iter().map(|v| v.abs()).collect();
    let c = (4.685 * 1.4826 * median(&mut a).unwrap_or(0.0)).max(1.5);
    for (wi, ri) in wt.iter_mut().zip(r) {
        let u = ri / c;
        *wi = if u.abs() < 1.0 { (1.0 - u * u).powi(2) } else { 0.0 };
    }
}

/// IRLS with Tukey's biweight ([`tukey_weights`]) on the Sampson distance: the refined ellipse and the
/// last weights.
fn refine_irls(pts: &[[f64; 2]], all: &[usize], norm: &Normalized, mut e: EllipsePx) -> (EllipsePx, Vec<f64>) {
    let n = pts.len();
    let mut wt = vec![0.0; n];
    let mut r = vec![0.0; n];
    for _ in 0..6 {
        let k = e.conic();
        for (ri, p) in r.iter_mut().zip(pts) {
            *ri = sampson(&k, *p);
        }
        tukey_weights(&r, &mut wt);
        let Some(next) = norm.fit(pts, all, Some(&wt)) else {
            break;
        };
        let moved = (next.centre_px[0] - e.centre_px[0]).abs()
            + (next.centre_px[1] - e.centre_px[1]).abs()
            + (next.semi_axes_px[0] - e.semi_axes_px[0]).abs()
            + (next.semi_axes_px[1] - e.semi_axes_px[1]).abs();
        e = next;
        if moved < 1e-6 * norm.s {
            break;
        }
    }
    (e, wt)
}
