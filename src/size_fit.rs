//! Fruit size from a model of the whole fruit ([`crate::locate::SizeMode::Fit`]), beyond Algorithm 1.
//!
//! Algorithm 1 reads d_x and d_y between the extreme pixels of I_C, so a leaf over part of the fruit, or a
//! shaded limb under the Otsu threshold, shrinks the size. Here instead:
//!
//! 1. **Recovery.** The main region I_O grows by hysteresis: pixels next to it whose Cr-Cb value is above
//!    a second, lower threshold (half way between Otsu's t and the mean of the background below t) join
//!    it, layer by layer, for at most a few pixels, and never across a depth discontinuity (a valid raw
//!    depth far from the fruit's).
//! 2. **Contour.** Every pixel edge between the grown region and the outside is a contour point (at the
//!    edge's midpoint). It is *occluded* when the first valid raw depth outwards is nearer than the fruit
//!    (a leaf or another fruit in front), or when the outside is the crop border; points within a few
//!    pixels of an occluded one are left out too, where morphology rounded the corners. The rest is the
//!    true silhouette.
//! 3. **Ellipse.** A conic is fitted to the silhouette points only: Fitzgibbon's direct least-squares
//!    ellipse fit (in Halír and Flusser's stable form), seeded by RANSAC with a fixed-seed generator and
//!    refined by iteratively reweighted least squares (Tukey weights on the Sampson distance).
//! 4. **Camera model.** The image of an ellipsoid with centre C and shape matrix D is the conic whose
//!    dual, in normalized camera coordinates, is `D - C Cᵀ` (up to scale). Given the centre's depth Cz
//!    and the depth half-extent r_z, this gives C_x, C_y and the X and Y half-extents exactly, anywhere in
//!    the field of view: no pixel length is divided by fx at the centre.
//! 5. **Depth.** (Cz, r_z) are fitted by Gauss-Newton to the restored depth of I_C (rays through the
//!    pixels against the ellipsoid the silhouette implies). A poor fit (or too few points: then only Cz is
//!    fitted, a sphere-like cap with r_z from the regression) falls back to the d_z regression of the
//!    fitted d_x, d_y.
//!
//! Anything the fit cannot do (a few pixels, collinear points, the whole contour occluded, no valid
//! depth, an implausible ellipse) is a [`FitRefusal`]; [`crate::locate`] then keeps Algorithm 1's values
//! and flags the fruit. No NaN ever leaves this module.

use crate::camera::CameraIntrinsics;
use crate::locate::{CropRect, DzModel};
use crate::rng::SplitMix64;
use image::GrayImage;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// What the fit needs beyond Algorithm 1's inputs, all of the crop (`crop.w` x `crop.h`, row-major).
#[derive(Debug, Clone, Copy)]
pub struct FitExtras<'a> {
    /// I_O, the main region (non-zero = in).
    pub region: &'a GrayImage,
    /// The Cr-Cb map M.
    pub crcb: &'a GrayImage,
    /// Otsu's threshold t on M (foreground `M > t`).
    pub otsu_t: u8,
    /// The depth before restoration, mm (NaN, ±inf, 0 and negatives are missing).
    pub raw_depth_mm: &'a [f32],
}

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

    fn is_finite(&self) -> bool {
        self.centre_px.iter().chain(&self.semi_axes_px).all(|v| v.is_finite()) && self.angle_rad.is_finite()
    }
}

/// Why the fit was refused (Algorithm 1's values are kept).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitRefusal {
    /// Fewer silhouette points than a robust fit needs (tiny region, or most of the contour occluded).
    TooFewSilhouettePoints,
    /// The silhouette points determine no ellipse (collinear, or the conic is not an ellipse).
    NoEllipse,
    /// The ellipse does not fit the region (too elongated, too large or small, centre far outside it).
    ImplausibleEllipse,
    /// The silhouette points lie far from the best ellipse (RMS over [`MAX_RMS_PX`]): an occluding edge
    /// no depth revealed, or no fruit-like outline.
    PoorFit,
    /// No valid depth in the region: no size in mm.
    NoDepth,
    /// The camera model gives no real ellipsoid for this silhouette and depth.
    Geometry,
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

/// The fitted size of one fruit. Lengths in mm, camera frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FruitFit {
    /// The fitted silhouette, frame px.
    pub ellipse_px: EllipsePx,
    /// X extent of the fitted ellipsoid, mm.
    pub dx_mm: f64,
    /// Y extent, mm.
    pub dy_mm: f64,
    /// Z extent, mm.
    pub dz_mm: f64,
    /// Centre of the ellipsoid, mm.
    pub centre_mm: [f64; 3],
    /// RMS distance of the silhouette points to the ellipse, px.
    pub rms_px: f64,
    /// The same at the fruit's depth, mm.
    pub rms_mm: f64,
    /// Share of the contour judged occluded (0..1).
    pub occluded_share: f64,
    /// Silhouette points the ellipse was fitted to.
    pub silhouette_points: usize,
    /// Pixels the hysteresis added to I_O.
    pub recovered_px: usize,
    /// RMS depth residual of the ellipsoid fit, mm.
    pub depth_rms_mm: f64,
    /// Where d_z came from.
    pub dz_source: DzSource,
}

/// Where the fit's d_z came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DzSource {
    /// The ellipsoid fitted to the depth (centre depth and Z half-extent both free).
    Ellipsoid,
    /// Too few depth points for the ellipsoid: a sphere-like fit, the Z half-extent tied to the mean of the
    /// X and Y half-extents, only the centre depth free.
    Sphere,
    /// The d_z regression of the fitted d_x, d_y (the depth fits were poor or disagreed with it), the
    /// centre depth fitted.
    Regression,
}

/// A refused fit: why, and the occluded share when the contour was labelled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refused {
    /// Why.
    pub reason: FitRefusal,
    /// Share of the contour judged occluded, when known.
    pub occluded_share: Option<f64>,
}

/// Least silhouette points for a fit.
pub const MIN_SILHOUETTE_POINTS: usize = 24;
/// A contour point is occluded when the outside depth is nearer than the fruit's median by this, mm.
pub const OCCLUSION_MARGIN_MM: f64 = 15.0;
/// Largest ratio of the fitted ellipse's axes: citrus is near round (d_y / d_x within about 0.8..1.25), and
/// off the axis its image stretches radially by at most 1/cos θ (1.24 at 36°). A longer ellipse is an
/// occluding edge taken for silhouette.
pub const MAX_AXIS_RATIO: f64 = 1.6;
/// Largest RMS distance of the silhouette points to the accepted ellipse, px.
pub const MAX_RMS_PX: f64 = 2.0;
/// RANSAC iterations (fixed seed).
const RANSAC_ITERS: usize = 96;
/// Seed of the RANSAC generator.
const RANSAC_SEED: u64 = 0x05EE_DF17;
/// Depth points used by the ellipsoid fit, at most.
const MAX_DEPTH_POINTS: usize = 200;

fn valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// Median of a slice (reordered), None when empty.
fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let k = v.len() / 2;
    v.select_nth_unstable_by(k, f64::total_cmp);
    Some(v[k])
}

/// Valid depths (mm) under the mask, thinned evenly to at most 2048 values.
fn sample_depth(mask: &[u8], depth: &[f32]) -> Vec<f64> {
    let n = mask.iter().filter(|&&m| m != 0).count();
    let stride = n.div_ceil(2048).max(1);
    let mut out = Vec::with_capacity(n.min(2048));
    let mut k = 0;
    for (&m, &z) in mask.iter().zip(depth) {
        if m != 0 {
            if k == 0 && valid(z) {
                out.push(z as f64);
            }
            k = if k + 1 == stride { 0 } else { k + 1 };
        }
    }
    out
}

/// Fits the size of one fruit. `hull` is I_C, `restored` the restored depth of the crop (mm); `extras`
/// (I_O, M, t and the raw depth) enable recovery and occlusion labelling, without them I_C and the restored
/// depth stand in.
pub fn fit_fruit(
    hull: &GrayImage,
    crop: CropRect,
    restored: &[f32],
    extras: Option<&FitExtras<'_>>,
    camera: &CameraIntrinsics,
    dz_model: &DzModel,
) -> std::result::Result<FruitFit, Refused> {
    let (w, h) = (crop.w as usize, crop.h as usize);
    let refuse = |reason, occ| Refused { reason, occluded_share: occ };
    let usable = |m: &GrayImage| m.dimensions() == (crop.w, crop.h);
    let extras = extras.filter(|e| usable(e.region) && usable(e.crcb) && e.raw_depth_mm.len() == w * h);
    let raw = extras.map_or(restored, |e| e.raw_depth_mm);
    let base = extras.map_or(hull, |e| e.region);
    let mut mask: Vec<u8> = base.as_raw().iter().map(|&v| (v != 0) as u8).collect();
    let mut zs = sample_depth(&mask, raw);
    if zs.is_empty() {
        // The raw depth may be all holes where the restored one is not.
        zs = sample_depth(&mask, restored);
    }
    let Some(z_ref) = median(&mut zs) else {
        return Err(refuse(FitRefusal::NoDepth, None));
    };
    let recovered_px = match extras {
        Some(e) => grow_hysteresis(&mut mask, w, h, e.crcb.as_raw(), e.otsu_t, raw, z_ref),
        None => 0,
    };
    let edge = boundary(&mask, w, h);
    let (mut pts, occ_share) = silhouette_points(&mask, &edge, w, h, raw, z_ref);
    let occ = Some(occ_share);
    if pts.len() < MIN_SILHOUETTE_POINTS {
        return Err(refuse(FitRefusal::TooFewSilhouettePoints, occ));
    }
    for p in &mut pts {
        p[0] += crop.x as f64;
        p[1] += crop.y as f64;
    }
    let fit = fit_ellipse(&pts).ok_or(refuse(FitRefusal::NoEllipse, occ))?;
    let e = fit.ellipse;
    if fit.rms_px > MAX_RMS_PX {
        return Err(refuse(FitRefusal::PoorFit, occ));
    }
    // Plausibility against the region: the silhouette of a fruit, not a sliver or a wild extrapolation.
    let (area, size) = (mask.iter().filter(|&&m| m != 0).count() as f64, w.max(h) as f64);
    let [sa, sb] = e.semi_axes_px;
    let ellipse_area = std::f64::consts::PI * sa * sb;
    let [cu, cv] = e.centre_px;
    let inside_crop =
        |c: f64, lo: u32, n: u32| c > lo as f64 - 0.25 * n as f64 && c < (lo + n) as f64 + 0.25 * n as f64;
    if sa.max(sb) > MAX_AXIS_RATIO * sa.min(sb)
        || sa.max(sb) > 1.5 * size
        || ellipse_area < 0.6 * area
        || ellipse_area > 4.0 * area.max(1.0)
        || !inside_crop(cu, crop.x, crop.w)
        || !inside_crop(cv, crop.y, crop.h)
    {
        return Err(refuse(FitRefusal::ImplausibleEllipse, occ));
    }
    let cstar = dual_conic_normalized(&e, camera).ok_or(refuse(FitRefusal::Geometry, occ))?;
    let depth = depth_points(hull, crop, restored, &e, camera);
    if depth.is_empty() {
        return Err(refuse(FitRefusal::NoDepth, occ));
    }
    let (cz, rz, depth_rms, dz_source) =
        fit_depth(&cstar, &depth, &e, camera, dz_model).ok_or(refuse(FitRefusal::Geometry, occ))?;
    let s = ellipsoid_from_silhouette(&cstar, cz, rz).ok_or(refuse(FitRefusal::Geometry, occ))?;
    let (dx, dy) = (2.0 * s.d11.sqrt(), 2.0 * s.d22.sqrt());
    let out = FruitFit {
        ellipse_px: e,
        dx_mm: dx,
        dy_mm: dy,
        dz_mm: 2.0 * rz,
        centre_mm: [s.cx, s.cy, cz],
        rms_px: fit.rms_px,
        rms_mm: fit.rms_px * cz / camera.fx_px.min(camera.fy_px),
        occluded_share: occ_share,
        silhouette_points: fit.inliers,
        recovered_px,
        depth_rms_mm: depth_rms,
        dz_source,
    };
    let finite = [out.dx_mm, out.dy_mm, out.dz_mm, out.rms_px, out.rms_mm, out.depth_rms_mm]
        .iter()
        .chain(&out.centre_mm)
        .all(|v| v.is_finite());
    if !finite || !e.is_finite() || out.dz_mm <= 0.0 {
        return Err(refuse(FitRefusal::Geometry, occ));
    }
    Ok(out)
}

/// Grows `mask` (0/1) by hysteresis on M: 8-neighbours of the region with `M > t_low` join it, layer by
/// layer, at most `max(2, min(w, h) / 12)` layers, and not where the raw depth is valid and more than
/// a fruit's size from `z_ref` (a depth discontinuity). Returns the pixels added.
fn grow_hysteresis(mask: &mut [u8], w: usize, h: usize, m: &[u8], t: u8, raw: &[f32], z_ref: f64) -> usize {
    // Background level: mean and 99th percentile of M at or below t on the crop's outer frame (2 px
    // wide: the box margin, background, where the shaded limb is not). The low threshold lies half way
    // between the mean and t, and above the background's upper tail: when t already sits at that tail
    // (a clean split), nothing is grown.
    let mut hist = [0u64; 256];
    for y in 0..h {
        let row = &m[y * w..(y + 1) * w];
        let mut add = |v: u8| {
            if v <= t {
                hist[v as usize] += 1;
            }
        };
        if y < 2 || y + 2 >= h {
            row.iter().for_each(|&v| add(v));
        } else {
            row.iter().take(2).chain(row.iter().skip(w.saturating_sub(2))).for_each(|&v| add(v));
        }
    }
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return 0;
    }
    let bg = hist.iter().enumerate().map(|(v, &c)| v as f64 * c as f64).sum::<f64>() / n as f64;
    let (mut acc, mut q99) = (0u64, 0usize);
    for (v, &c) in hist.iter().enumerate() {
        acc += c;
        if acc * 100 >= n * 99 {
            q99 = v;
            break;
        }
    }
    let t_low = (0.5 * (t as f64 + bg)).max(q99 as f64);
    if t_low >= t as f64 {
        return 0;
    }
    // A fruit is at most ~150 mm across: depth beyond that from the median is something else.
    let far = 150.0;
    let layers = (w.min(h) / 12).max(2);
    let mut frontier = boundary(mask, w, h);
    let mut added = 0;
    let mut next = Vec::new();
    for _ in 0..layers {
        next.clear();
        for &i in &frontier {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, -1), (-1, 1), (1, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if mask[j] != 0 || (m[j] as f64) <= t_low {
                    continue;
                }
                let z = raw[j];
                if valid(z) && (z as f64 - z_ref).abs() > far {
                    continue;
                }
                mask[j] = 1;
                next.push(j);
            }
        }
        if next.is_empty() {
            break;
        }
        added += next.len();
        std::mem::swap(&mut frontier, &mut next);
    }
    added
}

/// The pixels of `mask` (0/1) with a 4-neighbour outside it or on the crop border, in row order.
fn boundary(mask: &[u8], w: usize, h: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(4 * (w + h));
    for y in 0..h {
        let edge_row = y == 0 || y + 1 == h;
        for x in 0..w {
            let i = y * w + x;
            if mask[i] != 0
                && (edge_row || x == 0 || x + 1 == w || mask[i - 1] & mask[i + 1] & mask[i - w] & mask[i + w] == 0)
            {
                out.push(i);
            }
        }
    }
    out
}

/// Contour points of `mask` (0/1) in crop coordinates, the silhouette ones only, and the share of the
/// contour judged occluded.
fn silhouette_points(mask: &[u8], edge: &[usize], w: usize, h: usize, raw: &[f32], z_ref: f64) -> (Vec<[f64; 2]>, f64) {
    let inside =
        |x: i64, y: i64| x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && mask[y as usize * w + x as usize] != 0;
    let look = (w.min(h) / 8).clamp(6, 24) as i64;
    let mut pts = Vec::with_capacity(4 * (w + h));
    let mut occ_px = vec![0u8; w * h];
    let mut occ_rows = vec![false; h];
    let mut n_occ = 0usize;
    for &i in edge {
        {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if inside(nx, ny) {
                    continue;
                }
                let mut occluded = nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64;
                if !occluded {
                    for k in 1..=look {
                        let (qx, qy) = (x + k * dx, y + k * dy);
                        if qx < 0 || qy < 0 || qx >= w as i64 || qy >= h as i64 || inside(qx, qy) {
                            break;
                        }
                        let z = raw[qy as usize * w + qx as usize];
                        if valid(z) {
                            occluded = (z as f64) < z_ref - OCCLUSION_MARGIN_MM;
                            break;
                        }
                    }
                }
                if occluded {
                    n_occ += 1;
                    occ_px[i] = 1;
                    occ_rows[i / w] = true;
                } else {
                    pts.push([x as f64 + 0.5 * dx as f64, y as f64 + 0.5 * dy as f64]);
                }
            }
        }
    }
    let total = pts.len() + n_occ;
    let share = if total > 0 { n_occ as f64 / total as f64 } else { 0.0 };
    if n_occ > 0 {
        // Leave out silhouette points within r px (Chebyshev) of an occluded one: the occluded pixels
        // dilated along rows, then looked up along the column.
        let r = (w.min(h) / 20).max(2);
        let mut hd = vec![0u8; w * h];
        for y in 0..h {
            let row = &occ_px[y * w..(y + 1) * w];
            if !occ_rows[y] {
                continue;
            }
            let mut last: Option<usize> = None;
            // Forward: distance to the last occluded pixel on the left; backward: on the right.
            for x in 0..w {
                if row[x] != 0 {
                    last = Some(x);
                }
                if last.is_some_and(|l| x - l <= r) {
                    hd[y * w + x] = 1;
                }
            }
            last = None;
            for x in (0..w).rev() {
                if row[x] != 0 {
                    last = Some(x);
                }
                if last.is_some_and(|l| l - x <= r) {
                    hd[y * w + x] = 1;
                }
            }
        }
        pts.retain(|p| {
            let (x, y) =
                (p[0].round().clamp(0.0, (w - 1) as f64) as usize, p[1].round().clamp(0.0, (h - 1) as f64) as usize);
            (y.saturating_sub(r)..(y + r + 1).min(h)).all(|yy| hd[yy * w + x] == 0)
        });
    }
    (pts, share)
}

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
fn conic_to_ellipse(k: [f64; 6]) -> Option<EllipsePx> {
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
fn sampson(k: &[f64; 6], p: [f64; 2]) -> f64 {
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
    let mut m = [0.0; 2];
    for p in pts {
        m[0] += p[0] / n as f64;
        m[1] += p[1] / n as f64;
    }
    let s = (pts.iter().map(|p| (p[0] - m[0]).powi(2) + (p[1] - m[1]).powi(2)).sum::<f64>() / n as f64).sqrt();
    if !(s > 1e-9 && s.is_finite()) {
        return None;
    }
    let all: Vec<usize> = (0..n).collect();
    let to_px = |k: [f64; 6]| -> Option<EllipsePx> {
        let e = conic_to_ellipse(k)?;
        Some(EllipsePx {
            centre_px: [m[0] + s * e.centre_px[0], m[1] + s * e.centre_px[1]],
            semi_axes_px: [s * e.semi_axes_px[0], s * e.semi_axes_px[1]],
            angle_rad: e.angle_rad,
        })
    };
    let plausible = |e: &EllipsePx| {
        let [a, b] = e.semi_axes_px;
        a.max(b) <= MAX_AXIS_RATIO * a.min(b) && a.max(b) <= 10.0 * s
    };
    let first = direct_fit(pts, &all, None, m, s);
    let mut ell = first.and_then(to_px).filter(plausible);
    // RANSAC: keep the sample whose ellipse has most points within 1 px.
    let thr = 1.0f64.max(0.01 * s);
    // Scored on at most 128 of the points, evenly spread.
    let every = n.div_ceil(128).max(1);
    let score = |e: &EllipsePx| {
        let k = e.conic();
        pts.iter().step_by(every).filter(|&&p| sampson(&k, p).abs() < thr).count()
    };
    let mut best = ell.map_or(0, |e| score(&e));
    // RANSAC only when the plain fit leaves more than 5% of the points off it (occlusion labels missed).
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
            let Some(e) = direct_fit(pts, &sample, None, m, s).and_then(to_px).filter(plausible) else {
                continue;
            };
            let c = score(&e);
            if c > best {
                best = c;
                ell = Some(e);
            }
        }
    }
    let mut e = ell?;
    // IRLS with Tukey's biweight on the Sampson distance, scale from the MAD (at least 0.5 px).
    let mut wt = vec![0.0; n];
    let (mut r, mut a) = (vec![0.0; n], vec![0.0; n]);
    for _ in 0..6 {
        let k = e.conic();
        for ((ri, ai), p) in r.iter_mut().zip(a.iter_mut()).zip(pts) {
            *ri = sampson(&k, *p);
            *ai = ri.abs();
        }
        let mad = median(&mut a).unwrap_or(0.0);
        let c = (4.685 * 1.4826 * mad).max(1.5);
        for (wi, ri) in wt.iter_mut().zip(&r) {
            let u = ri / c;
            *wi = if u.abs() < 1.0 { (1.0 - u * u).powi(2) } else { 0.0 };
        }
        let Some(next) = direct_fit(pts, &all, Some(&wt), m, s).and_then(to_px).filter(plausible) else {
            break;
        };
        let moved = (next.centre_px[0] - e.centre_px[0]).abs()
            + (next.centre_px[1] - e.centre_px[1]).abs()
            + (next.semi_axes_px[0] - e.semi_axes_px[0]).abs()
            + (next.semi_axes_px[1] - e.semi_axes_px[1]).abs();
        e = next;
        if moved < 1e-6 * s {
            break;
        }
    }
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

/// The dual of the ellipse's conic in normalized camera coordinates `(x, y) = ((u - cx)/fx, (v - cy)/fy)`,
/// scaled to unit norm.
fn dual_conic_normalized(e: &EllipsePx, cam: &CameraIntrinsics) -> Option<Matrix3<f64>> {
    let [a, b, c, d, ee, f] = e.conic();
    let cp = Matrix3::new(a, b / 2.0, d / 2.0, b / 2.0, c, ee / 2.0, d / 2.0, ee / 2.0, f);
    let k = Matrix3::new(cam.fx_px, 0.0, cam.cx_px, 0.0, cam.fy_px, cam.cy_px, 0.0, 0.0, 1.0);
    let cn = k.transpose() * cp * k;
    let inv = cn.try_inverse()?;
    let n = inv.norm();
    (n > 0.0 && n.is_finite()).then(|| inv / n)
}

/// An ellipsoid whose axis along Z is one of its principal axes: centre and the X-Y block of its shape
/// matrix D (mm², `(X - C)ᵀ D⁻¹ (X - C) = 1`); `D33 = r_z²`.
#[derive(Debug, Clone, Copy)]
struct Silhouette {
    cx: f64,
    cy: f64,
    d11: f64,
    d22: f64,
    d12: f64,
}

/// The ellipsoid with centre depth `cz` and Z half-extent `rz` (mm) whose image is the conic with dual
/// `cstar`: `λ C* = D - C Cᵀ` solved for λ (from the Z-Z entry), C_x, C_y (X-Z, Y-Z) and D's X-Y block.
fn ellipsoid_from_silhouette(cstar: &Matrix3<f64>, cz: f64, rz: f64) -> Option<Silhouette> {
    if !(cz > rz && rz > 0.0) || cstar[(2, 2)].abs() < 1e-300 {
        return None;
    }
    let lam = (rz * rz - cz * cz) / cstar[(2, 2)];
    let cx = -lam * cstar[(0, 2)] / cz;
    let cy = -lam * cstar[(1, 2)] / cz;
    let d11 = lam * cstar[(0, 0)] + cx * cx;
    let d22 = lam * cstar[(1, 1)] + cy * cy;
    let d12 = lam * cstar[(0, 1)] + cx * cy;
    (d11 > 0.0 && d22 > 0.0 && d11 * d22 > d12 * d12 && [cx, cy, d11, d22, d12].iter().all(|v| v.is_finite()))
        .then_some(Silhouette { cx, cy, d11, d22, d12 })
}

/// Restored depth points of I_C well inside the ellipse (scaled by 0.85: the limb's depth is least
/// reliable), evenly thinned to at most [`MAX_DEPTH_POINTS`]: `(x, y, z)` with `(x, y)` normalized camera
/// coordinates and z in mm.
fn depth_points(
    hull: &GrayImage,
    crop: CropRect,
    depth: &[f32],
    e: &EllipsePx,
    cam: &CameraIntrinsics,
) -> Vec<[f64; 3]> {
    let inner = EllipsePx { semi_axes_px: e.semi_axes_px.map(|a| 0.85 * a), ..*e };
    let k = inner.conic();
    let w = crop.w as usize;
    let hm = hull.as_raw();
    let inside = |x: usize, y: usize| {
        let (u, v) = ((crop.x as usize + x) as f64, (crop.y as usize + y) as f64);
        hm[y * w + x] != 0
            && valid(depth[y * w + x])
            && k[0] * u * u + k[1] * u * v + k[2] * v * v + k[3] * u + k[4] * v + k[5] < 0.0
    };
    // A square grid over the inner ellipse's bounding box, its step chosen for about MAX_DEPTH_POINTS.
    let [a, b] = inner.semi_axes_px;
    let area = std::f64::consts::PI * a * b;
    let step = ((area / MAX_DEPTH_POINTS as f64).sqrt().floor() as usize).max(1);
    let r = a.max(b);
    let lo = |c: f64, o: u32| ((c - r).floor() - o as f64).max(0.0) as usize;
    let hi = |c: f64, o: u32, n: u32| (((c + r).ceil() - o as f64 + 1.0).max(0.0) as usize).min(n as usize);
    let [cu, cv] = inner.centre_px;
    let mut out = Vec::with_capacity(2 * MAX_DEPTH_POINTS);
    for y in (lo(cv, crop.y)..hi(cv, crop.y, crop.h)).step_by(step) {
        for x in (lo(cu, crop.x)..hi(cu, crop.x, crop.w)).step_by(step) {
            if inside(x, y) {
                let (u, v) = ((crop.x as usize + x) as f64, (crop.y as usize + y) as f64);
                out.push([(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, depth[y * w + x] as f64]);
            }
        }
    }
    out
}

/// Depth where the ray `(x, y, 1)` enters the ellipsoid (the tangent point's depth when it misses).
fn ray_depth(s: &Silhouette, cz: f64, rz: f64, x: f64, y: f64) -> f64 {
    // D⁻¹ of [[d11, d12, 0], [d12, d22, 0], [0, 0, rz²]].
    let det = s.d11 * s.d22 - s.d12 * s.d12;
    let (i11, i22, i12, i33) = (s.d22 / det, s.d11 / det, -s.d12 / det, 1.0 / (rz * rz));
    let q = |ax: f64, ay: f64, az: f64, bx: f64, by: f64, bz: f64| {
        ax * (i11 * bx + i12 * by) + ay * (i12 * bx + i22 * by) + az * i33 * bz
    };
    let a = q(x, y, 1.0, x, y, 1.0);
    let b = -2.0 * q(x, y, 1.0, s.cx, s.cy, cz);
    let c = q(s.cx, s.cy, cz, s.cx, s.cy, cz) - 1.0;
    let disc = (b * b - 4.0 * a * c).max(0.0);
    (-b - disc.sqrt()) / (2.0 * a)
}

/// Weighted residuals of the depth points against the ellipsoid (cz, rz): sum of w r² and count, or None
/// when the silhouette gives no ellipsoid.
fn depth_cost(cstar: &Matrix3<f64>, pts: &[[f64; 3]], wt: &[f64], cz: f64, rz: f64, res: &mut [f64]) -> Option<f64> {
    let s = ellipsoid_from_silhouette(cstar, cz, rz)?;
    let mut cost = 0.0;
    for ((p, r), w) in pts.iter().zip(res.iter_mut()).zip(wt) {
        *r = p[2] - ray_depth(&s, cz, rz, p[0], p[1]);
        cost += w * *r * *r;
    }
    cost.is_finite().then_some(cost)
}

/// Fits (Cz, r_z) to the depth points by Gauss-Newton (Huber weights after the first steps). With fewer
/// than 40 points r_z is tied to the silhouette's mean X-Y half-extent (a sphere) and only Cz is fitted;
/// where that is poor or implausible too, r_z comes from the d_z regression. Returns
/// `(Cz, r_z, RMS residual, source of r_z)`.
fn fit_depth(
    cstar: &Matrix3<f64>,
    pts: &[[f64; 3]],
    e: &EllipsePx,
    cam: &CameraIntrinsics,
    dz_model: &DzModel,
) -> Option<(f64, f64, f64, DzSource)> {
    let mut zs: Vec<f64> = pts.iter().map(|p| p[2]).collect();
    let z_front = {
        zs.sort_unstable_by(f64::total_cmp);
        zs[zs.len() / 10]
    };
    // Regression r_z for a given centre depth (a fixed point: d_x, d_y depend weakly on r_z).
    let reg_rz = |cz: f64| -> Option<f64> {
        let mut rz =
            0.5 * dz_model.dz_mm(2.0 * e.semi_axes_px[0] * cz / cam.fx_px, 2.0 * e.semi_axes_px[1] * cz / cam.fy_px);
        for _ in 0..3 {
            let s = ellipsoid_from_silhouette(cstar, cz, rz.clamp(1.0, 0.9 * cz))?;
            rz = 0.5 * dz_model.dz_mm(2.0 * s.d11.sqrt(), 2.0 * s.d22.sqrt());
        }
        (rz > 0.0 && rz < cz).then_some(rz)
    };
    // Sphere-like r_z: the mean of the X and Y half-extents the silhouette gives at this centre depth.
    let sphere_rz = |cz: f64| -> Option<f64> {
        let mut rz = reg_rz(cz)?;
        for _ in 0..4 {
            let s = ellipsoid_from_silhouette(cstar, cz, rz.clamp(1.0, 0.9 * cz))?;
            rz = 0.5 * (s.d11.sqrt() + s.d22.sqrt());
        }
        (rz > 0.0 && rz < cz).then_some(rz)
    };
    let mut rz = reg_rz(z_front + 35.0)?;
    let mut cz = z_front + rz;
    let n = pts.len();
    let mut wt = vec![1.0; n];
    let mut res = vec![0.0; n];
    let (mut r1, mut r2, mut abs) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let h = 0.05;
    // Gauss-Newton over (cz, rz) without `tie`, else over cz with rz = tie(cz).
    let mut solve = |tie: Option<&dyn Fn(f64) -> Option<f64>>, cz: &mut f64, rz: &mut f64| -> Option<f64> {
        let both = tie.is_none();
        wt.iter_mut().for_each(|w| *w = 1.0);
        for it in 0..10 {
            if let Some(t) = tie {
                *rz = t(*cz)?;
            }
            depth_cost(cstar, pts, &wt, *cz, *rz, &mut res)?;
            if it >= 2 {
                abs.iter_mut().zip(&res).for_each(|(a, r)| *a = r.abs());
                let sig = (1.4826 * median(&mut abs)?).max(0.3);
                for (w, r) in wt.iter_mut().zip(&res) {
                    let u = r.abs() / (2.0 * sig);
                    *w = if u <= 1.0 { 1.0 } else { 1.0 / u };
                }
            }
            depth_cost(cstar, pts, &wt, *cz + h, *rz, &mut r1)?;
            let step = if both {
                depth_cost(cstar, pts, &wt, *cz, *rz + h, &mut r2)?;
                let (mut jtj, mut jtr) = (Matrix2::<f64>::zeros(), Vector2::<f64>::zeros());
                for i in 0..n {
                    let j = Vector2::new((res[i] - r1[i]) / h, (res[i] - r2[i]) / h);
                    jtj += wt[i] * j * j.transpose();
                    jtr += wt[i] * j * res[i];
                }
                jtj.try_inverse()? * jtr
            } else {
                let (mut jj, mut jr) = (0.0, 0.0);
                for i in 0..n {
                    let j = (res[i] - r1[i]) / h;
                    jj += wt[i] * j * j;
                    jr += wt[i] * j * res[i];
                }
                Vector2::new(if jj > 0.0 { jr / jj } else { 0.0 }, 0.0)
            };
            // Depth-of-centre steps are capped: the cost is flat far from the surface.
            let st = step.map(|v| v.clamp(-20.0, 20.0));
            *cz += st[0];
            if both {
                *rz += st[1];
            }
            if !(*cz > *rz && *rz > 0.0) {
                return None;
            }
            if st[0].abs() + st[1].abs() < 1e-3 {
                break;
            }
        }
        if let Some(t) = tie {
            *rz = t(*cz)?;
        }
        depth_cost(cstar, pts, &wt, *cz, *rz, &mut res)?;
        let wsum: f64 = wt.iter().sum();
        let cost: f64 = res.iter().zip(&wt).map(|(r, w)| w * r * r).sum();
        Some((cost / wsum.max(1e-12)).sqrt())
    };
    // Checked against the silhouette (r_z within 0.5..1.5 of the mean X-Y radius) and the regression.
    let plausible = |cz: f64, rz: f64, rms: f64| -> bool {
        let Some(s) = ellipsoid_from_silhouette(cstar, cz, rz) else {
            return false;
        };
        let r_xy = 0.5 * (s.d11.sqrt() + s.d22.sqrt());
        let reg = reg_rz(cz).unwrap_or(rz);
        rms < 3.0 && rz > 0.5 * r_xy && rz < 1.5 * r_xy && (rz - reg).abs() < 5.0
    };
    let (mut cz2, mut rz2) = (cz, rz);
    if n >= 40 {
        if let Some(rms) = solve(None, &mut cz2, &mut rz2).filter(|&rms| plausible(cz2, rz2, rms)) {
            return Some((cz2, rz2, rms, DzSource::Ellipsoid));
        }
    } else if let Some(rms) = solve(Some(&sphere_rz), &mut cz2, &mut rz2).filter(|&rms| plausible(cz2, rz2, rms)) {
        return Some((cz2, rz2, rms, DzSource::Sphere));
    }
    let rms = solve(Some(&reg_rz), &mut cz, &mut rz)?;
    Some((cz, rz, rms, DzSource::Regression))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    fn cam() -> CameraIntrinsics {
        CameraIntrinsics { fx_px: 1060.0, fy_px: 1060.0, cx_px: 960.0, cy_px: 540.0, width: 1920, height: 1080 }
    }

    /// Depth where the ray through pixel (u, v) enters the ellipsoid (centre c, radii r), mm.
    fn hit(cam: &CameraIntrinsics, c: [f64; 3], r: [f64; 3], u: f64, v: f64) -> Option<f64> {
        let d = [(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, 1.0];
        let (mut a, mut b, mut cc) = (0.0, 0.0, -1.0);
        for k in 0..3 {
            let inv = 1.0 / (r[k] * r[k]);
            a += d[k] * d[k] * inv;
            b -= 2.0 * d[k] * c[k] * inv;
            cc += c[k] * c[k] * inv;
        }
        let disc = b * b - 4.0 * a * cc;
        (disc >= 0.0).then(|| (-b - disc.sqrt()) / (2.0 * a))
    }

    /// A crop around the ellipsoid's image: I_C (the rendered mask) and the exact depth (background far).
    fn render(cam: &CameraIntrinsics, c: [f64; 3], r: [f64; 3]) -> (CropRect, GrayImage, Vec<f32>) {
        let p = cam.project(c);
        let half = (1.6 * r[0].max(r[1]) * cam.fx_px / (c[2] - r[2])) as u32;
        let crop = CropRect { x: p[0] as u32 - half, y: p[1] as u32 - half, w: 2 * half, h: 2 * half };
        let mut m = GrayImage::new(crop.w, crop.h);
        let mut depth = vec![3000.0f32; (crop.w * crop.h) as usize];
        for y in 0..crop.h {
            for x in 0..crop.w {
                if let Some(z) = hit(cam, c, r, (crop.x + x) as f64, (crop.y + y) as f64) {
                    m.put_pixel(x, y, Luma([255]));
                    depth[(y * crop.w + x) as usize] = z as f32;
                }
            }
        }
        (crop, m, depth)
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn exact_ellipse_points_are_recovered() {
        let e = EllipsePx { centre_px: [812.3, 401.7], semi_axes_px: [71.0, 52.5], angle_rad: 0.6 };
        let pts: Vec<[f64; 2]> = (0..200).map(|i| e.point_at(i as f64 * 0.0314159)).collect();
        let f = fit_ellipse(&pts).unwrap();
        let g = f.ellipse;
        assert!(close(g.centre_px[0], 812.3, 1e-6) && close(g.centre_px[1], 401.7, 1e-6), "{g:?}");
        assert!(close(g.semi_axes_px[0], 71.0, 1e-6) && close(g.semi_axes_px[1], 52.5, 1e-6), "{g:?}");
        let da = (g.angle_rad - 0.6).rem_euclid(std::f64::consts::PI);
        assert!(!(1e-6..=std::f64::consts::PI - 1e-6).contains(&da), "{g:?}");
        assert!(f.rms_px < 1e-6 && f.inliers == 200);
        // Its conic vanishes on its points.
        let k = g.conic();
        assert!(pts.iter().all(|&p| sampson(&k, p).abs() < 1e-6));
    }

    #[test]
    fn outliers_do_not_move_the_robust_fit() {
        let e = EllipsePx { centre_px: [300.0, 200.0], semi_axes_px: [60.0, 50.0], angle_rad: -0.3 };
        let mut rng = SplitMix64::new(3);
        let mut pts: Vec<[f64; 2]> = (0..300).map(|i| e.point_at(i as f64 * 0.021)).collect();
        // A quarter of the points well inside (an occluding edge mistaken for silhouette).
        for _ in 0..100 {
            let p = e.point_at(rng.range(0.0, 1.5));
            pts.push([0.5 * (p[0] + 300.0) + rng.range(-2.0, 2.0), 0.5 * (p[1] + 200.0) + rng.range(-2.0, 2.0)]);
        }
        let g = fit_ellipse(&pts).unwrap().ellipse;
        assert!(close(g.centre_px[0], 300.0, 0.01) && close(g.centre_px[1], 200.0, 0.01), "{g:?}");
        assert!(close(g.semi_axes_px[0], 60.0, 0.01) && close(g.semi_axes_px[1], 50.0, 0.01), "{g:?}");
    }

    #[test]
    fn degenerate_points_give_no_ellipse() {
        assert!(fit_ellipse(&[[1.0, 2.0]; 5]).is_none());
        let line: Vec<[f64; 2]> = (0..50).map(|i| [i as f64, 2.0 * i as f64 + 1.0]).collect();
        assert!(fit_ellipse(&line).is_none());
        assert!(fit_ellipse(&[[3.0, 3.0]; 40]).is_none());
        let nan = vec![[f64::NAN, 1.0]; 40];
        assert!(fit_ellipse(&nan).is_none());
    }

    #[test]
    fn exact_silhouette_conic_gives_the_ellipsoid() {
        // The image conic of an ellipsoid off the axis, from its dual D - C Cᵀ; its points back to mm.
        let cam = cam();
        let (c, r) = ([-260.0, 140.0, 820.0], [36.0, 33.5, 31.0]);
        let dstar = Matrix3::from_diagonal(&Vector3::new(r[0] * r[0], r[1] * r[1], r[2] * r[2]))
            - Vector3::from(c) * Vector3::from(c).transpose();
        let cn = dstar.try_inverse().unwrap();
        let kinv =
            Matrix3::new(cam.fx_px, 0.0, cam.cx_px, 0.0, cam.fy_px, cam.cy_px, 0.0, 0.0, 1.0).try_inverse().unwrap();
        let cp = kinv.transpose() * cn * kinv;
        let k = [cp[(0, 0)], 2.0 * cp[(0, 1)], cp[(1, 1)], 2.0 * cp[(0, 2)], 2.0 * cp[(1, 2)], cp[(2, 2)]];
        let e = conic_to_ellipse(k).unwrap();
        let pts: Vec<[f64; 2]> = (0..180).map(|i| e.point_at(i as f64 * 0.0349)).collect();
        let fit = fit_ellipse(&pts).unwrap();
        let cstar = dual_conic_normalized(&fit.ellipse, &cam).unwrap();
        let s = ellipsoid_from_silhouette(&cstar, c[2], r[2]).unwrap();
        assert!(close(s.cx, c[0], 1e-4) && close(s.cy, c[1], 1e-4), "{s:?}");
        assert!(close(2.0 * s.d11.sqrt(), 2.0 * r[0], 1e-4) && close(2.0 * s.d22.sqrt(), 2.0 * r[1], 1e-4), "{s:?}");
        assert!(s.d12.abs() < 1e-3);
    }

    #[test]
    fn rendered_spheres_and_ellipsoids_are_recovered_to_a_tenth_of_a_millimetre() {
        let cam = cam();
        for (c, r) in [
            ([0.0, 0.0, 500.0], [35.0, 35.0, 35.0]),
            ([-180.0, 90.0, 620.0], [38.0, 36.0, 33.0]),
            ([210.0, -120.0, 700.0], [31.0, 33.0, 30.0]),
        ] {
            let (crop, m, depth) = render(&cam, c, r);
            let f = fit_fruit(&m, crop, &depth, None, &cam, &DzModel::default()).unwrap();
            let err = [f.dx_mm - 2.0 * r[0], f.dy_mm - 2.0 * r[1], f.dz_mm - 2.0 * r[2]];
            let ec = [f.centre_mm[0] - c[0], f.centre_mm[1] - c[1], f.centre_mm[2] - c[2]];
            println!("{c:?} {r:?}: size errors {err:?}, centre {ec:?} mm");
            // The rasterized outline itself is off by a few hundredths of a pixel (aliasing at the poles),
            // which the depth fit doubles in d_z.
            let ok = err[0].abs() < 0.1 && err[1].abs() < 0.1 && err[2].abs() < 0.2 && ec.iter().all(|e| e.abs() < 0.1);
            assert!(ok, "{c:?} {r:?}: size {err:?} centre {ec:?} {f:?}");
            assert!(f.dz_source == DzSource::Ellipsoid && f.occluded_share == 0.0 && f.rms_px < 0.5);
        }
    }

    #[test]
    fn few_depth_points_fit_a_sphere() {
        let cam = cam();
        let (c, r) = ([50.0, 40.0, 520.0], [34.0, 34.0, 34.0]);
        let (crop, m, mut depth) = render(&cam, c, r);
        // Depth only in a disc of 20 px around the centre: about 25 points on the sampling grid.
        let p = cam.project(c);
        for y in 0..crop.h {
            for x in 0..crop.w {
                let d = ((crop.x + x) as f64 - p[0]).hypot((crop.y + y) as f64 - p[1]);
                if d > 20.0 {
                    depth[(y * crop.w + x) as usize] = f32::NAN;
                }
            }
        }
        let f = fit_fruit(&m, crop, &depth, None, &cam, &DzModel::default()).unwrap();
        assert_eq!(f.dz_source, DzSource::Sphere, "{f:?}");
        assert!(close(f.dz_mm, 2.0 * r[2], 0.2) && close(f.centre_mm[2], c[2], 0.2), "{f:?}");
        // No depth near the fruit's centre at all: the fruit is refused rather than guessed.
        let none: Vec<f32> = depth.iter().map(|_| f32::NAN).collect();
        assert_eq!(
            fit_fruit(&m, crop, &none, None, &cam, &DzModel::default()).unwrap_err().reason,
            FitRefusal::NoDepth
        );
    }

    #[test]
    fn occluded_half_disc_is_recovered_from_its_silhouette_half() {
        let cam = cam();
        let (c, r) = ([40.0, -30.0, 600.0], [34.0, 34.0, 32.0]);
        let (crop, full, depth) = render(&cam, c, r);
        // A leaf 100 mm in front covers everything left of the centre column.
        let cu = (cam.project(c)[0] - crop.x as f64) as u32;
        let mut half = full.clone();
        let mut raw = depth.clone();
        for y in 0..crop.h {
            for x in 0..cu {
                half.put_pixel(x, y, Luma([0]));
                raw[(y * crop.w + x) as usize] = (c[2] - r[2] - 100.0) as f32;
            }
        }
        let m = GrayImage::from_fn(crop.w, crop.h, |x, y| Luma([if half.get_pixel(x, y)[0] != 0 { 200 } else { 0 }]));
        let extras = FitExtras { region: &half, crcb: &m, otsu_t: 100, raw_depth_mm: &raw };
        let f = fit_fruit(&half, crop, &depth, Some(&extras), &cam, &DzModel::default()).unwrap();
        assert!(f.occluded_share > 0.25 && f.occluded_share < 0.6, "{}", f.occluded_share);
        // Half an arc leaves the eccentricity less determined: within 0.8 mm (Algorithm 1 would give half).
        assert!(close(f.dx_mm, 2.0 * r[0], 0.8) && close(f.dy_mm, 2.0 * r[1], 0.8), "{f:?}");
        assert!(f.dz_source == DzSource::Ellipsoid && close(f.centre_mm[0], c[0], 0.5), "{f:?}");
    }

    #[test]
    fn shaded_limb_is_recovered_up_to_the_depth_discontinuity() {
        let cam = cam();
        let (c, r) = ([-60.0, 20.0, 480.0], [35.0, 35.0, 33.0]);
        let (crop, full, depth) = render(&cam, c, r);
        let [pu, pv] = cam.project(c);
        let rad = r[0] * cam.fx_px / c[2];
        // The limb right of 0.75 of the radius is shaded under Otsu's t (M 60 < t 100, lit 200,
        // background 5); a thin arc of orange-ish background (M 60) just outside it lies far behind.
        let (mut region, mut m) = (full.clone(), GrayImage::from_pixel(crop.w, crop.h, Luma([5])));
        let mut ring = 0;
        for y in 0..crop.h {
            for x in 0..crop.w {
                let (u, v) = ((crop.x + x) as f64, (crop.y + y) as f64);
                let d = ((u - pu).powi(2) + (v - pv).powi(2)).sqrt();
                let right = u > pu + 0.75 * rad;
                if full.get_pixel(x, y)[0] != 0 {
                    m.put_pixel(x, y, Luma([if right { 60 } else { 200 }]));
                    if right {
                        region.put_pixel(x, y, Luma([0]));
                    }
                } else if right && d < rad + 2.0 {
                    m.put_pixel(x, y, Luma([60]));
                    ring += 1;
                }
            }
        }
        assert!(ring > 20);
        let extras = FitExtras { region: &region, crcb: &m, otsu_t: 100, raw_depth_mm: &depth };
        let f = fit_fruit(&region, crop, &depth, Some(&extras), &cam, &DzModel::default()).unwrap();
        let lost = full.as_raw().iter().zip(region.as_raw()).filter(|&(&a, &b)| a != b).count();
        // Every shaded pixel back, none of the arc behind.
        assert_eq!(f.recovered_px, lost, "{f:?}");
        assert!(close(f.dx_mm, 2.0 * r[0], 0.15) && close(f.dy_mm, 2.0 * r[1], 0.15), "{f:?}");
        assert!(f.occluded_share == 0.0 && f.rms_px < 0.5);
    }

    #[test]
    fn degenerate_regions_are_refused() {
        let cam = cam();
        let crop = CropRect { x: 900, y: 500, w: 40, h: 40 };
        let depth = vec![600.0f32; 1600];
        let dz = DzModel::default();
        // A few pixels.
        let mut few = GrayImage::new(40, 40);
        for (x, y) in [(20, 20), (21, 20), (20, 21)] {
            few.put_pixel(x, y, Luma([255]));
        }
        assert_eq!(
            fit_fruit(&few, crop, &depth, None, &cam, &dz).unwrap_err().reason,
            FitRefusal::TooFewSilhouettePoints
        );
        // A line one pixel wide: collinear contour points.
        let line = GrayImage::from_fn(40, 40, |x, y| Luma([if y == 20 && (2..38).contains(&x) { 255 } else { 0 }]));
        let r = fit_fruit(&line, crop, &depth, None, &cam, &dz).unwrap_err().reason;
        assert!(matches!(r, FitRefusal::NoEllipse | FitRefusal::ImplausibleEllipse), "{r:?}");
        // A disc whose whole contour is occluded (a nearer surface all around).
        let disc = GrayImage::from_fn(40, 40, |x, y| {
            Luma([if (x as f64 - 20.0).powi(2) + (y as f64 - 20.0).powi(2) < 150.0 { 255 } else { 0 }])
        });
        let near: Vec<f32> = (0..1600).map(|i| if disc.as_raw()[i] != 0 { 600.0 } else { 400.0 }).collect();
        let ex = FitExtras { region: &disc, crcb: &disc, otsu_t: 128, raw_depth_mm: &near };
        let e = fit_fruit(&disc, crop, &near, Some(&ex), &cam, &dz).unwrap_err();
        assert_eq!(e.reason, FitRefusal::TooFewSilhouettePoints);
        assert_eq!(e.occluded_share, Some(1.0));
        // No valid depth.
        let none = vec![f32::NAN; 1600];
        assert_eq!(fit_fruit(&disc, crop, &none, None, &cam, &dz).unwrap_err().reason, FitRefusal::NoDepth);
    }
}
