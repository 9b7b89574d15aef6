//! Fruit size from a model of the whole fruit ([`crate::locate::SizeMode::Fit`]), beyond Algorithm 1.
//!
//! Algorithm 1 reads d_x and d_y between the extreme pixels of I_C, so a leaf over part of the fruit, or a
//! shaded limb under the Otsu threshold, shrinks the size. Here instead:
//!
//! 1. **Recovery.** The main region I_O grows by hysteresis: pixels next to it whose Cr-Cb value lies
//!    between Otsu's t and a second, lower threshold (half way between t and the mean of the background
//!    below t) join it, layer by layer, for at most a few pixels, and never across a depth discontinuity
//!    (a valid raw depth far from the fruit's). A pixel above t outside I_O is not the shaded limb but
//!    something the segmentation left out: a neighbour that a blurred gap would join.
//! 2. **Contour.** Every pixel edge between the grown region and the outside is a contour point (at the
//!    edge's midpoint). It is *occluded* when the first valid raw depth outwards is nearer than the fruit
//!    (a leaf or another fruit in front), or when the outside is the crop border. Along another fruit cut
//!    from the region, the depths a few pixels either side decide: only a fruit well behind leaves the
//!    outline a silhouette (the one in front of a touching pair owns the line). Points within a few
//!    pixels of an occluded one are left out too, where morphology rounded the corners. The rest is the
//!    true silhouette. Each of its points then moves along the edge's normal, by at most 1.5 px, to
//!    where the Cr-Cb map without the shade normalisation (linear in the colour) crosses half way
//!    between the fruit's level and the background's: a camera's blur and chroma subsampling spread
//!    the edge over a few pixels, and the region's threshold lies off its middle.
//! 3. **Ellipse.** A conic is fitted to the silhouette points only: Fitzgibbon's direct least-squares
//!    ellipse fit (in Halír and Flusser's stable form), seeded by RANSAC with a fixed-seed generator and
//!    refined by iteratively reweighted least squares (Tukey weights on the Sampson distance).
//!    3b. **Shape prior.** An ellipse longer than a citrus (aspect over 1.1 once the off-axis stretch
//!    of a sphere's image is taken out) is refined by maximum a posteriori (`prior`): the points'
//!    geometric distances plus a Gaussian prior (σ 0.05) on the log aspect ratio. A whole outline
//!    outweighs the prior; a short arc is held near round instead of stretching to 1.3-1.6.
//! 4. **Camera model.** The image of an ellipsoid with centre C and shape matrix D is the conic whose
//!    dual, in normalized camera coordinates, is `D - C Cᵀ` (up to scale). Given the centre's depth Cz
//!    and the depth half-extent r_z, this gives C_x, C_y and the X and Y half-extents exactly, anywhere in
//!    the field of view: no pixel length is divided by fx at the centre.
//! 5. **Depth.** (Cz, r_z) are fitted by Gauss-Newton to the restored depth of I_C (rays through the
//!    pixels against the ellipsoid the silhouette implies), less the depths nearer than the fruit can be
//!    (in front of its front pole as the depth just inside its visible limb places it). A poor fit (or
//!    too few points: then only Cz is fitted, a sphere-like cap with r_z from the regression) falls back
//!    to the d_z regression of the fitted d_x, d_y. An accepted ellipsoid's r_z is combined with the
//!    regression's by inverse variance: the cap's curvature is all the depth shows of r_z, and a lobed
//!    fruit or correlated stereo noise moves it by about twice the depth residual; an exact ellipsoid
//!    with clean depth keeps its own.
//!
//! Anything the fit cannot do (a few pixels, collinear points, the whole contour occluded, no valid
//! depth, an implausible ellipse) is a [`FitRefusal`]; [`crate::locate`] then keeps Algorithm 1's values
//! and flags the fruit. No NaN ever leaves this module.

use crate::camera::CameraIntrinsics;
use crate::dz_model::DzModel;
use crate::rect::CropRect;
use image::GrayImage;
use serde::{Deserialize, Serialize};

mod contour;
mod depth;
mod ellipse;
mod ellipsoid;
mod prior;
pub mod quality;
#[cfg(test)]
mod tests;

use contour::{boundary, grow_hysteresis, refine_to_edges, silhouette_points};
use depth::{behind, depth_points, fit_depth, front_limit};
pub use ellipse::{EllipseFit, EllipsePx, fit_ellipse};
use ellipsoid::{dual_conic_normalized, ellipsoid_from_silhouette};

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
    /// Pixels of other fruit cut from I_O (non-zero; `BoxSegmentation::others`): the region does not
    /// grow into them, and its outline along them is occluded unless their raw depth lies well behind
    /// the region's there.
    pub others: Option<&'a GrayImage>,
    /// The Cr-Cb map without the shade normalisation (`crcb_pixel`), crop-sized: linear in the
    /// colour, so a blurred edge's middle is where it crosses half way, and the silhouette points
    /// move there. None: they stay on the region's pixel edges.
    pub raw_crcb: Option<&'a GrayImage>,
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
    /// The silhouette points lie far from the best ellipse (RMS over [`MAX_RMS_PX`], or [`MAX_RMS_SHARE`] of the mean semi-axis where larger): an occluding edge
    /// no depth revealed, or no fruit-like outline.
    PoorFit,
    /// No valid depth in the region: no size in mm.
    NoDepth,
    /// The camera model gives no real ellipsoid for this silhouette and depth.
    Geometry,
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
    /// How far the shape prior moved the outline from the unconstrained ellipse's, px (at most, around
    /// it; 0 where it did not run): the data and the prior disagree by that much.
    pub prior_shift_px: f64,
}

/// Where the fit's d_z came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DzSource {
    /// The ellipsoid fitted to the depth (centre depth and Z half-extent both free), its Z half-extent
    /// combined with the regression's by inverse variance (the fit's grows with its depth residual).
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
/// Where larger, the RMS limit is this share of the ellipse's mean semi-axis instead: a near fruit's lobes
/// (a real peel is not an ellipsoid) leave more pixels between outline and ellipse than a far one's.
pub const MAX_RMS_SHARE: f64 = 0.03;
/// Where the RMS is over the limit, the share of silhouette points within it that still accepts the fit.
pub const MIN_CLOSE_SHARE: f64 = 0.7;

pub(super) fn valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// Median of a slice (reordered), None when empty.
pub(super) fn median(v: &mut [f64]) -> Option<f64> {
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
/// depth stand in. Where I_O's outline fits no ellipse ([`FitRefusal::PoorFit`]: a shadow or a highlight
/// bit into it), the outline of I_C, which fills such bites, is tried instead.
pub fn fit_fruit(
    hull: &GrayImage,
    crop: CropRect,
    restored: &[f32],
    extras: Option<&FitExtras<'_>>,
    camera: &CameraIntrinsics,
    dz_model: &DzModel,
) -> std::result::Result<FruitFit, Refused> {
    match fit_outline(hull, crop, restored, extras, camera, dz_model, false) {
        Err(r) if r.reason == FitRefusal::PoorFit && extras.is_some() => {
            fit_outline(hull, crop, restored, extras, camera, dz_model, true).map_err(|_| r)
        }
        fit => fit,
    }
}

/// [`fit_fruit`] on the outline of I_O (with extras) or, with `on_hull`, of I_C.
fn fit_outline(
    hull: &GrayImage,
    crop: CropRect,
    restored: &[f32],
    extras: Option<&FitExtras<'_>>,
    camera: &CameraIntrinsics,
    dz_model: &DzModel,
    on_hull: bool,
) -> std::result::Result<FruitFit, Refused> {
    let refuse = |reason, occ| Refused { reason, occluded_share: occ };
    let region = recover_region(hull, crop, restored, extras, on_hull).ok_or(refuse(FitRefusal::NoDepth, None))?;
    let (pts, occ_share) = frame_silhouette(&region, crop);
    let occ = Some(occ_share);
    if pts.len() < MIN_SILHOUETTE_POINTS {
        return Err(refuse(FitRefusal::TooFewSilhouettePoints, occ));
    }
    let fit = fit_ellipse(&pts).ok_or(refuse(FitRefusal::NoEllipse, occ))?;
    if !close_enough(&fit, &pts) {
        return Err(refuse(FitRefusal::PoorFit, occ));
    }
    let (e, rms_px, prior_shift_px) = match prior::refine_with_prior(&pts, &fit.ellipse, camera) {
        Some((e, rms)) => (e, rms, prior::outline_shift_px(&fit.ellipse, &e)),
        None => (fit.ellipse, fit.rms_px, 0.0),
    };
    if !plausible_ellipse(&e, &region.mask, crop) {
        return Err(refuse(FitRefusal::ImplausibleEllipse, occ));
    }
    let cstar = dual_conic_normalized(&e, camera).ok_or(refuse(FitRefusal::Geometry, occ))?;
    let limit = front_limit(&pts, &e, crop, restored, camera);
    let depth = behind(depth_points(hull, region.others, crop, restored, &e, camera), limit);
    if depth.is_empty() {
        return Err(refuse(FitRefusal::NoDepth, occ));
    }
    let (cz, rz, depth_rms, dz_source) =
        fit_depth(&cstar, &depth, &e, camera, dz_model).ok_or(refuse(FitRefusal::Geometry, occ))?;
    let s = ellipsoid_from_silhouette(&cstar, cz, rz).ok_or(refuse(FitRefusal::Geometry, occ))?;
    let (rx, ry) = s.principal_half_extents();
    let out = FruitFit {
        ellipse_px: e,
        dx_mm: 2.0 * rx,
        dy_mm: 2.0 * ry,
        dz_mm: 2.0 * rz,
        centre_mm: [s.cx, s.cy, cz],
        rms_px,
        rms_mm: rms_px * cz / camera.fx_px.min(camera.fy_px),
        occluded_share: occ_share,
        silhouette_points: fit.inliers,
        recovered_px: region.recovered_px,
        depth_rms_mm: depth_rms,
        dz_source,
        prior_shift_px,
    };
    if !out.is_finite() {
        return Err(refuse(FitRefusal::Geometry, occ));
    }
    Ok(out)
}

impl FruitFit {
    /// Every number finite and d_z positive.
    fn is_finite(&self) -> bool {
        let v = [self.dx_mm, self.dy_mm, self.dz_mm, self.rms_px, self.rms_mm, self.depth_rms_mm];
        v.iter().chain(&self.centre_mm).all(|v| v.is_finite()) && self.ellipse_px.is_finite() && self.dz_mm > 0.0
    }
}

/// The region the silhouette is taken from (0/1, crop-sized), after recovery.
struct Region<'a> {
    mask: Vec<u8>,
    /// The depth that labels occlusion: the raw depth with extras, else the restored one, mm.
    raw: &'a [f32],
    /// The median of the region's depth, mm.
    z_ref: f64,
    /// Pixels the hysteresis added.
    recovered_px: usize,
    /// Pixels of other fruit (crop-sized, non-zero = another fruit's).
    others: Option<&'a [u8]>,
    /// The unnormalised Cr-Cb map ([`FitExtras::raw_crcb`]), where the silhouette points find their
    /// edges' middles.
    m: Option<&'a [u8]>,
}

/// Step 1: I_O (or I_C without extras) grown by hysteresis. None when the region has no valid depth.
fn recover_region<'a>(
    hull: &'a GrayImage,
    crop: CropRect,
    restored: &'a [f32],
    extras: Option<&FitExtras<'a>>,
    on_hull: bool,
) -> Option<Region<'a>> {
    let (w, h) = (crop.w as usize, crop.h as usize);
    let usable = |m: &GrayImage| m.dimensions() == (crop.w, crop.h);
    let extras = extras.filter(|e| usable(e.region) && usable(e.crcb) && e.raw_depth_mm.len() == w * h);
    let raw = extras.map_or(restored, |e| e.raw_depth_mm);
    let base = extras.filter(|_| !on_hull).map_or(hull, |e| e.region);
    let mut mask: Vec<u8> = base.as_raw().iter().map(|&v| (v != 0) as u8).collect();
    let mut zs = sample_depth(&mask, raw);
    if zs.is_empty() {
        // The raw depth may be all holes where the restored one is not.
        zs = sample_depth(&mask, restored);
    }
    let z_ref = median(&mut zs)?;
    let others = extras.and_then(|e| e.others).filter(|o| usable(o)).map(|o| o.as_raw().as_slice());
    let recovered_px = match extras {
        Some(e) => grow_hysteresis(&mut mask, (w, h), e.crcb.as_raw(), e.otsu_t, (raw, z_ref), others),
        None => 0,
    };
    let m = extras.and_then(|e| e.raw_crcb).filter(|m| usable(m)).map(|m| m.as_raw().as_slice());
    Some(Region { mask, raw, z_ref, recovered_px, others, m })
}

/// Step 2: the silhouette points in frame pixels and the occluded share of the contour.
fn frame_silhouette(region: &Region<'_>, crop: CropRect) -> (Vec<[f64; 2]>, f64) {
    let (w, h) = (crop.w as usize, crop.h as usize);
    let edge = boundary(&region.mask, w, h);
    let (mut pts, occ_share) =
        silhouette_points(&region.mask, &edge, (w, h), (region.raw, region.z_ref), region.others);
    if let Some(m) = region.m {
        refine_to_edges(&mut pts, &region.mask, m, (w, h));
    }
    for p in &mut pts {
        p[0] += crop.x as f64;
        p[1] += crop.y as f64;
    }
    (pts, occ_share)
}

/// The silhouette lies close to the ellipse: an RMS within the limit ([`MAX_RMS_PX`], or [`MAX_RMS_SHARE`]
/// of the mean semi-axis where larger), or else at least [`MIN_CLOSE_SHARE`] of the points within the
/// limit: a shadow's bite or a lobe moves part of the outline off the ellipse, the rest still holds it.
fn close_enough(fit: &EllipseFit, pts: &[[f64; 2]]) -> bool {
    let e = &fit.ellipse;
    let limit = MAX_RMS_PX.max(MAX_RMS_SHARE * 0.5 * (e.semi_axes_px[0] + e.semi_axes_px[1]));
    if fit.rms_px <= limit {
        return true;
    }
    let k = e.conic();
    let close = pts.iter().filter(|&&p| ellipse::sampson(&k, p).abs() <= limit).count();
    close as f64 >= MIN_CLOSE_SHARE * pts.len() as f64
}

/// Plausibility against the region: the silhouette of a fruit, not a sliver or a wild extrapolation.
fn plausible_ellipse(e: &EllipsePx, mask: &[u8], crop: CropRect) -> bool {
    let (area, size) = (mask.iter().filter(|&&m| m != 0).count() as f64, crop.w.max(crop.h) as f64);
    let [sa, sb] = e.semi_axes_px;
    let ellipse_area = std::f64::consts::PI * sa * sb;
    let [cu, cv] = e.centre_px;
    let inside_crop =
        |c: f64, lo: u32, n: u32| c > lo as f64 - 0.25 * n as f64 && c < (lo + n) as f64 + 0.25 * n as f64;
    !(sa.max(sb) > MAX_AXIS_RATIO * sa.min(sb)
        || sa.max(sb) > 1.5 * size
        || ellipse_area < 0.6 * area
        || ellipse_area > 4.0 * area.max(1.0)
        || !inside_crop(cu, crop.x, crop.w)
        || !inside_crop(cv, crop.y, crop.h))
}
