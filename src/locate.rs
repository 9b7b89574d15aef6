//! 3D localization of one fruit, Algorithm 1 of Hou et al. (2022) as `docs/architecture.md` specifies it.
//!
//! Input: the convex-hull mask I_C of a crop, the crop's rectangle in the frame, the restored depth of the
//! crop (mm, missing = NaN, 0 or negative), the detector's box and the camera. Output: the extreme pixels
//! A, B, C, D (leftmost, topmost, rightmost, bottom-most of I_C), the diameters d_x, d_y (from the
//! back-projected extremes) and d_z (from the regression [`DzModel`]), the box-centre point Q0 and its
//! distance d, the fruit centre, the eight corners P1..P8 of the 3D box and their projections p1..p8.
//!
//! Conventions: frame pixel (u, v) = (column, row); camera axes X right, Y down, Z forward, in mm;
//! back-projection `X = (u - u0) Z / fx`, `Y = (v - v0) Z / fy` with pixel centres at integer (u, v).
//!
//! Corner order (Y grows downwards, so `Yq + d_y/2` is the bottom edge):
//!
//! | corner | X | Y | Z | |
//! |---|---|---|---|---|
//! | P1 | Xq - d_x/2 | Yq + d_y/2 | Zq + d_z | back face, bottom left |
//! | P2 | Xq + d_x/2 | Yq + d_y/2 | Zq + d_z | back face, bottom right |
//! | P3 | Xq + d_x/2 | Yq - d_y/2 | Zq + d_z | back face, top right |
//! | P4 | Xq - d_x/2 | Yq - d_y/2 | Zq + d_z | back face, top left |
//! | P5..P8 | as P1..P4 | | Zq | front face (the visible surface) |
//!
//! Edges of the box: P1-P2-P3-P4-P1 (back), P5-P6-P7-P8-P5 (front), Pi-P(i+4) (connecting).
//!
//! Whatever needs a depth that is missing is reported as `None` with a [`LocateFlag`]: no value is ever
//! made up.

use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use crate::size_fit::{DzSource, EllipsePx, FitExtras, FitRefusal, quality};
use image::GrayImage;
use serde::{Deserialize, Serialize};

pub use crate::dz_model::{DZ_FIT_RANGE_MM, DzModel, PAPER_BETA, fit_dz};
pub use crate::rect::{CropRect, PixelBox};

/// How d_x and d_y are measured between the extreme pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum WidthMode {
    /// Between the outer edges of A and C (u ± 0.5) and of B and D (v ± 0.5): a region n pixels wide spans
    /// n pixels.
    #[default]
    OuterEdges,
    /// Between the centres of A and C (B and D), as the paper writes it: n pixels span n - 1.
    PixelCentres,
}

/// Which length of the back-projected extremes is a diameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum DiameterMode {
    /// The paper's `d_x = X_C - X_A`, `d_y = Y_D - Y_B`. Off the optical axis the limb of a round fruit
    /// faces the camera, not the Z axis, so this shrinks with the viewing angle θ (about
    /// `d (1 - cos θ)`: 3.5 mm for a 60 mm fruit at 20°, 13 mm for 70 mm at 36°).
    #[default]
    AxisDifference,
    /// An option beyond the paper: the 3D distance `|C - A|`, `|D - B|` between the same points, which
    /// does not shrink off axis but takes the depth difference of the extremes at face value.
    Chord,
}

/// How the size (d_x, d_y, d_z) is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum SizeMode {
    /// The paper's Algorithm 1: d_x, d_y between the extreme pixels of I_C, d_z from the regression.
    Algorithm1,
    /// A model of the whole fruit ([`crate::size_fit`]): an ellipse fitted to the silhouette (occluded
    /// contour left out, shaded limb recovered), an ellipsoid to the restored depth. Falls back to
    /// Algorithm 1, flagged [`LocateFlag::SizeFitRefused`], where the fit is refused.
    #[default]
    Fit,
}

/// Which method produced a fruit's d_x, d_y, d_z ([`Location::size_source`]): with [`SizeMode::Fit`], the
/// fit, or Algorithm 1 where the fit was refused (the reason in [`Location::fit_refused`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SizeSource {
    /// The shape fit ([`crate::size_fit`]).
    Fit,
    /// Algorithm 1's extremes and the d_z regression.
    Algorithm1,
}

/// Options of [`locate`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LocateOptions {
    /// How d_x and d_y are measured between the extreme pixels.
    pub width_mode: WidthMode,
    /// Which length of the back-projected extremes is d_x (d_y).
    pub diameter_mode: DiameterMode,
    /// The d_z regression.
    pub dz_model: DzModel,
    /// Algorithm 1's extremes, or the shape fit.
    #[serde(default)]
    pub size_mode: SizeMode,
    /// How Q0's depth (and so d and the centre) is read.
    #[serde(default)]
    pub q0_depth: Q0Depth,
}

/// How the depth of Q0, the visible surface point at the box centre, is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Q0Depth {
    /// A surface fitted to the fruit's depths within [`Q0_WINDOW_PX`] of Q0 and read at Q0: stereo
    /// noise of one pixel (σ growing as Z²) and a flying pixel or a leaf in front stop counting.
    #[default]
    Surface,
    /// The depth of Q0's pixel alone, as the paper.
    Pixel,
}

/// The inputs of [`locate`] for one fruit.
#[derive(Debug, Clone, Copy)]
pub struct LocateInput<'a> {
    /// I_C: the convex-hull mask of the crop (non-zero = in), `crop.w` x `crop.h`.
    pub hull: &'a GrayImage,
    /// Where the crop lies in the frame.
    pub crop: CropRect,
    /// The restored depth of the crop, row-major, `crop.w * crop.h` values in mm; NaN, ±inf, 0
    /// and negative values are missing.
    pub depth_mm: &'a [f32],
    /// The detector's box in the frame.
    pub box_px: PixelBox,
}

/// Why part of a [`Location`] is missing or deserves caution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocateFlag {
    /// I_C has no pixel: nothing can be located.
    EmptyHull,
    /// The depth at A is missing: no d_x.
    MissingDepthA,
    /// The depth at B is missing: no d_y.
    MissingDepthB,
    /// The depth at C is missing: no d_x.
    MissingDepthC,
    /// The depth at D is missing: no d_y.
    MissingDepthD,
    /// The box centre lies outside I_C; Q0 is the nearest pixel of I_C.
    Q0OutsideHull,
    /// The depth at Q0 is missing: no Q0, d, centre or 3D box.
    MissingDepthQ0,
    /// With the shape fit: Q0's depth lay well in front of the fitted fruit (something over the box
    /// centre); Q0 and d are the fitted ellipsoid's surface on Q0's ray.
    Q0OffFruit,
    /// [`SizeMode::Fit`] was asked for but the fit was refused (see `fit_refused`): Algorithm 1's values.
    SizeFitRefused,
    /// A value came out infinite or NaN (an extreme camera or depth); it is left out (`None`).
    NonFinite,
}

/// One extreme pixel of I_C and its 3D point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExtremePoint {
    /// Frame column, px.
    pub u_px: u32,
    /// Frame row, px.
    pub v_px: u32,
    /// Restored depth at the pixel, mm (None when missing).
    pub depth_mm: Option<f64>,
    /// Back-projection of the pixel centre, mm (None when the depth is missing).
    pub point_mm: Option<[f64; 3]>,
}

/// The result of Algorithm 1 for one fruit. Lengths in mm, pixel coordinates in frame pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Location {
    /// Leftmost pixel of I_C (None for an empty hull).
    pub a: Option<ExtremePoint>,
    /// Topmost pixel of I_C.
    pub b: Option<ExtremePoint>,
    /// Rightmost pixel of I_C.
    pub c: Option<ExtremePoint>,
    /// Bottom-most pixel of I_C.
    pub d: Option<ExtremePoint>,
    /// Horizontal diameter d_x = X_C - X_A, mm.
    pub dx_mm: Option<f64>,
    /// Vertical diameter d_y = Y_D - Y_B, mm.
    pub dy_mm: Option<f64>,
    /// Depth extent d_z from the regression, mm.
    pub dz_mm: Option<f64>,
    /// The pixel used for Q0: the box centre, or the nearest pixel of I_C (see the flags).
    pub q0_px: Option<[u32; 2]>,
    /// Q0 = (Xq, Yq, Zq), the visible surface point at the box centre, mm.
    pub q0_mm: Option<[f64; 3]>,
    /// d = |Q0|, the distance from the camera's optical centre, mm.
    pub distance_mm: Option<f64>,
    /// The fruit centre (Xq, Yq, Zq + d_z/2), mm.
    pub centre_mm: Option<[f64; 3]>,
    /// Beyond the paper: the centre d_z/2 behind Q0 along the viewing ray, `Q0 (1 + d_z / 2d)`, mm. Off
    /// the optical axis the paper's centre keeps Q0's X and Y, which lie on the ray, not above the centre.
    pub centre_on_ray_mm: Option<[f64; 3]>,
    /// P1..P8 (order in the module documentation), mm.
    pub corners_mm: Option<[[f64; 3]; 8]>,
    /// p1..p8, the projections (u, v) of P1..P8, frame px.
    pub corners_px: Option<[[f64; 2]; 8]>,
    /// What is missing or approximate, and why.
    pub flags: Vec<LocateFlag>,
    /// The mode asked for; the method that produced the sizes is `size_source` (a refused fit is also
    /// flagged [`LocateFlag::SizeFitRefused`]).
    #[serde(default = "paper_mode")]
    pub size_mode: SizeMode,
    /// Fit mode: RMS distance of the silhouette points to the fitted ellipse, px.
    #[serde(default)]
    pub fit_rms_px: Option<f64>,
    /// Fit mode: the same at the fruit's depth, mm.
    #[serde(default)]
    pub fit_rms_mm: Option<f64>,
    /// Fit mode: share of the contour judged occluded (a nearer object outside it, or the crop border), 0..1.
    #[serde(default)]
    pub occluded_share: Option<f64>,
    /// Fit mode: the fitted silhouette ellipse, frame px.
    #[serde(default)]
    pub ellipse_px: Option<EllipsePx>,
    /// Fit mode: why the fit was refused.
    #[serde(default)]
    pub fit_refused: Option<FitRefusal>,
    /// Fit mode: where d_z came from (the ellipsoid fitted to the depth, a sphere, or the regression).
    #[serde(default)]
    pub dz_source: Option<DzSource>,
    /// The method whose d_x, d_y, d_z these are (`size_mode` is the one asked for); None when no size was
    /// measured (an empty hull, or no depth at the extremes).
    #[serde(default)]
    pub size_source: Option<SizeSource>,
    /// An uncertainty figure of the sizes, mm: larger for the sizes more likely wrong, to rank them (see
    /// [`crate::size_fit::quality`]; a rough scale, not a calibrated standard deviation). None with no size.
    #[serde(default)]
    pub size_uncertainty_mm: Option<f64>,
}

fn paper_mode() -> SizeMode {
    SizeMode::Algorithm1
}

impl Location {
    /// True when every output is present.
    pub fn is_complete(&self) -> bool {
        self.corners_px.is_some() && self.distance_mm.is_some()
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn valid_depth(z: f32) -> Option<f64> {
    (z.is_finite() && z > 0.0).then_some(z as f64)
}

/// The middle of a sorted, non-empty list of coordinates: the middle pixel of the extreme run (for an
/// even count, the first of the two middle pixels).
fn middle(list: &[u32]) -> u32 {
    list[(list.len() - 1) / 2]
}

/// The extreme pixels (A, B, C, D) of a mask in crop coordinates, or None when it is empty.
pub fn extremes(hull: &GrayImage) -> Option<[(u32, u32); 4]> {
    let (w, h) = hull.dimensions();
    let raw = hull.as_raw();
    let inside = |x: u32, y: u32| raw[(y * w + x) as usize] != 0;
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (u32::MAX, 0, u32::MAX, 0);
    for y in 0..h {
        for x in 0..w {
            if inside(x, y) {
                xmin = xmin.min(x);
                xmax = xmax.max(x);
                ymin = ymin.min(y);
                ymax = ymax.max(y);
            }
        }
    }
    if xmin == u32::MAX {
        return None;
    }
    let col = |x: u32| (0..h).filter(|&y| inside(x, y)).collect::<Vec<_>>();
    let row = |y: u32| (0..w).filter(|&x| inside(x, y)).collect::<Vec<_>>();
    Some([
        (xmin, middle(&col(xmin))),
        (middle(&row(ymin)), ymin),
        (xmax, middle(&col(xmax))),
        (middle(&row(ymax)), ymax),
    ])
}

/// Algorithm 1 for one fruit, or the shape fit when `options.size_mode` is [`SizeMode::Fit`] (with I_C and
/// the restored depth only; [`locate_with`] gives it I_O, M, t and the raw depth too). Errors only on
/// inconsistent input (sizes that disagree, a crop outside the camera's image); missing depth gives a
/// [`Location`] with flags instead.
///
/// ```
/// use citrus_loc::camera::CameraIntrinsics;
/// use citrus_loc::locate::{CropRect, LocateInput, LocateOptions, PixelBox, SizeMode, locate};
///
/// let cam = CameraIntrinsics { fx_px: 1000.0, fy_px: 1000.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
/// // I_C: a 41 px wide disc in a 60x60 crop at (290, 210), its surface 1 m away.
/// let hull = image::GrayImage::from_fn(60, 60, |x, y| {
///     let (dx, dy) = (x as i32 - 30, y as i32 - 30);
///     image::Luma([if dx * dx + dy * dy <= 400 { 255 } else { 0 }])
/// });
/// let depth = vec![1000.0f32; 60 * 60];
/// let input = LocateInput {
///     hull: &hull,
///     crop: CropRect { x: 290, y: 210, w: 60, h: 60 },
///     depth_mm: &depth,
///     box_px: PixelBox { x: 299.0, y: 219.0, w: 42.0, h: 42.0 },
/// };
/// let paper = LocateOptions { size_mode: SizeMode::Algorithm1, ..Default::default() };
/// let loc = locate(&input, &cam, &paper)?;
/// // 41 px at 1000 mm with fx = 1000 px: d_x = 41 mm between the outer edges.
/// assert!((loc.dx_mm.unwrap() - 41.0).abs() < 1e-9);
/// assert!((loc.distance_mm.unwrap() - 1000.0).abs() < 1.0);
/// # Ok::<(), citrus_loc::Error>(())
/// ```
pub fn locate(input: &LocateInput<'_>, camera: &CameraIntrinsics, options: &LocateOptions) -> Result<Location> {
    locate_with(input, None, camera, options)
}

/// [`locate`] with the extra inputs of the shape fit ([`crate::size_fit::FitExtras`]). Their
/// `others` (pixels isolation gave to other fruit) leave I_C in either size mode, so that Q0 and its
/// depth stay on the box's own fruit; the rest is unused by [`SizeMode::Algorithm1`].
///
/// ```
/// use citrus_loc::camera::CameraIntrinsics;
/// use citrus_loc::locate::{PixelBox, CropRect, LocateInput, LocateOptions, SizeMode, locate_with};
/// use image::{GrayImage, Luma};
/// // A disc of radius 40 px at 600 mm, on the optical axis.
/// let cam = CameraIntrinsics { fx_px: 1000.0, fy_px: 1000.0, cx_px: 100.0, cy_px: 100.0, width: 200, height: 200 };
/// let crop = CropRect { x: 50, y: 50, w: 100, h: 100 };
/// let mut hull = GrayImage::new(100, 100);
/// for (x, y, p) in hull.enumerate_pixels_mut() {
///     if (x as f64 - 50.0).powi(2) + (y as f64 - 50.0).powi(2) <= 1600.0 {
///         *p = Luma([255]);
///     }
/// }
/// let depth = vec![600.0f32; 100 * 100];
/// let input = LocateInput { hull: &hull, crop, depth_mm: &depth, box_px: PixelBox::from_edges(60.0, 60.0, 141.0, 141.0) };
/// let loc = locate_with(&input, None, &cam, &LocateOptions { size_mode: SizeMode::Fit, ..Default::default() }).unwrap();
/// assert_eq!(loc.size_mode, SizeMode::Fit);
/// assert!(loc.ellipse_px.is_some() && loc.dx_mm.is_some());
/// ```
pub fn locate_with(
    input: &LocateInput<'_>,
    extras: Option<&FitExtras<'_>>,
    camera: &CameraIntrinsics,
    options: &LocateOptions,
) -> Result<Location> {
    // Pixels of other fruit inside I_C (`others`) are not this fruit's: Q0, its depth window and the
    // fit stay off them.
    let own_hull = extras.and_then(|e| e.others).map(|o| {
        let mut h = input.hull.clone();
        h.as_mut().iter_mut().zip(o.as_raw()).filter(|(_, o)| **o != 0).for_each(|(v, _)| *v = 0);
        h
    });
    let own = own_hull.as_ref().map(|hull| LocateInput { hull, ..*input });
    let input = own.as_ref().unwrap_or(input);
    let mut loc = algorithm1(input, camera, options)?;
    if loc.dx_mm.is_some() || loc.dy_mm.is_some() {
        loc.size_source = Some(SizeSource::Algorithm1);
        loc.size_uncertainty_mm = Some(quality::algorithm1_uncertainty_mm(None, &options.dz_model));
    }
    if options.size_mode == SizeMode::Fit {
        apply_fit(&mut loc, input, extras, camera, options);
    }
    drop_non_finite(&mut loc);
    Ok(loc)
}

/// Share of d_z by which Q0's depth must lie in front of the fitted ellipsoid for [`q0_on_fit`].
const Q0_OFF_SHARE: f64 = 0.15;
/// [`q0_on_fit`]'s least distance in front of the ellipsoid, mm.
const Q0_OFF_MIN_MM: f64 = 6.0;

/// Where Q0's depth lies well in front of the fitted fruit (by more than [`Q0_OFF_SHARE`] of d_z, at
/// least [`Q0_OFF_MIN_MM`]: a leaf or another fruit in front of the box centre; a touching neighbour's
/// surface near the contact is only a centimetre or so nearer), Q0 becomes the surface point of the
/// fitted ellipsoid (its extents about its centre) on Q0's ray, flagged [`LocateFlag::Q0OffFruit`]. A
/// ray that misses the ellipsoid keeps the measured Q0. The bound stays above the ellipsoid's misfit
/// to a lobed fruit's front (a few mm) and the noise of Q0's surface fit.
fn q0_on_fit(loc: &mut Location, f: &crate::size_fit::FruitFit) {
    let (Some(q0), Some(d)) = (loc.q0_mm, loc.distance_mm) else {
        return;
    };
    let ray = q0.map(|c| c / d);
    let half = [0.5 * f.dx_mm, 0.5 * f.dy_mm, 0.5 * f.dz_mm];
    // |t ray - c|² in the ellipsoid's scaled frame = 1: a t² - 2 b t + c0 = 0.
    let (mut a, mut b, mut c0) = (0.0, 0.0, -1.0);
    for i in 0..3 {
        let s = half[i] * half[i];
        (a, b, c0) = (a + ray[i] * ray[i] / s, b + ray[i] * f.centre_mm[i] / s, c0 + f.centre_mm[i].powi(2) / s);
    }
    let disc = b * b - a * c0;
    if !(disc >= 0.0 && a > 0.0) {
        return;
    }
    let t = (b - disc.sqrt()) / a;
    if t > 0.0 && t - d > (Q0_OFF_SHARE * f.dz_mm).max(Q0_OFF_MIN_MM) {
        loc.q0_mm = Some(ray.map(|v| v * t));
        loc.distance_mm = Some(t);
        loc.flags.push(LocateFlag::Q0OffFruit);
    }
}

/// Replaces Algorithm 1's sizes by the shape fit's, or flags the refusal.
fn apply_fit(
    loc: &mut Location,
    input: &LocateInput<'_>,
    extras: Option<&FitExtras<'_>>,
    camera: &CameraIntrinsics,
    options: &LocateOptions,
) {
    loc.size_mode = SizeMode::Fit;
    if loc.flags.contains(&LocateFlag::EmptyHull) {
        loc.fit_refused = Some(FitRefusal::TooFewSilhouettePoints);
        loc.flags.push(LocateFlag::SizeFitRefused);
        return;
    }
    match crate::size_fit::fit_fruit(input.hull, input.crop, input.depth_mm, extras, camera, &options.dz_model) {
        Ok(f) => {
            loc.dx_mm = Some(f.dx_mm);
            loc.dy_mm = Some(f.dy_mm);
            loc.dz_mm = Some(f.dz_mm);
            loc.fit_rms_px = Some(f.rms_px);
            loc.fit_rms_mm = Some(f.rms_mm);
            loc.occluded_share = Some(f.occluded_share);
            loc.ellipse_px = Some(f.ellipse_px);
            loc.dz_source = Some(f.dz_source);
            loc.size_source = Some(SizeSource::Fit);
            loc.size_uncertainty_mm = Some(quality::fit_uncertainty_mm(&f, &options.dz_model));
            loc.centre_mm = Some(f.centre_mm);
            q0_on_fit(loc, &f);
            loc.centre_on_ray_mm = None;
            loc.corners_mm = None;
            loc.corners_px = None;
            if let (Some(q0), Some(d)) = (loc.q0_mm, loc.distance_mm) {
                loc.centre_on_ray_mm = Some(q0.map(|c| c * (1.0 + 0.5 * f.dz_mm / d)));
                let corners = box_corners(q0, f.dx_mm, f.dy_mm, f.dz_mm);
                loc.corners_mm = Some(corners);
                loc.corners_px = Some(corners.map(|p| camera.project(p)));
            }
        }
        Err(r) => {
            loc.fit_refused = Some(r.reason);
            loc.occluded_share = r.occluded_share;
            loc.flags.push(LocateFlag::SizeFitRefused);
            if loc.size_source.is_some() {
                loc.size_uncertainty_mm = Some(quality::algorithm1_uncertainty_mm(r.occluded_share, &options.dz_model));
            }
        }
    }
}

/// Algorithm 1 proper (every [`SizeMode`] starts from it).
fn algorithm1(input: &LocateInput<'_>, camera: &CameraIntrinsics, options: &LocateOptions) -> Result<Location> {
    check_input(input, camera)?;
    let mut loc = Location {
        a: None,
        b: None,
        c: None,
        d: None,
        dx_mm: None,
        dy_mm: None,
        dz_mm: None,
        q0_px: None,
        q0_mm: None,
        distance_mm: None,
        centre_mm: None,
        centre_on_ray_mm: None,
        corners_mm: None,
        corners_px: None,
        flags: Vec::new(),
        size_mode: SizeMode::Algorithm1,
        fit_rms_px: None,
        fit_rms_mm: None,
        occluded_share: None,
        ellipse_px: None,
        fit_refused: None,
        dz_source: None,
        size_source: None,
        size_uncertainty_mm: None,
    };
    let Some(ext) = extremes(input.hull) else {
        loc.flags.push(LocateFlag::EmptyHull);
        return Ok(loc);
    };
    diameters(&mut loc, input, ext, camera, options);
    centre_and_box(&mut loc, input, ext, camera, options.q0_depth);
    Ok(loc)
}

/// The inputs of [`locate`] agree with each other and with the camera.
fn check_input(input: &LocateInput<'_>, camera: &CameraIntrinsics) -> Result<()> {
    let crop = input.crop;
    let (w, h) = input.hull.dimensions();
    if (w, h) != (crop.w, crop.h) {
        return Err(Error::invalid(format!("locate: hull mask is {w}x{h} but the crop is {}x{}", crop.w, crop.h)));
    }
    if input.depth_mm.len() != (w as usize) * (h as usize) {
        return Err(Error::invalid(format!(
            "locate: {} depth values for a {w}x{h} crop (expected {})",
            input.depth_mm.len(),
            w as u64 * h as u64
        )));
    }
    if crop.x as u64 + w as u64 > camera.width as u64 || crop.y as u64 + h as u64 > camera.height as u64 {
        return Err(Error::invalid(format!(
            "locate: crop {}x{} at ({}, {}) exceeds the camera image {}x{}",
            w, h, crop.x, crop.y, camera.width, camera.height
        )));
    }
    let b = input.box_px;
    if ![b.x, b.y, b.w, b.h].iter().all(|v| v.is_finite()) || b.w < 0.0 || b.h < 0.0 {
        return Err(Error::invalid(format!("locate: box {b:?} is not a finite, ordered rectangle")));
    }
    Ok(())
}

/// The depth of crop pixel (x, y), if valid.
fn depth_at(input: &LocateInput<'_>, x: u32, y: u32) -> Option<f64> {
    valid_depth(input.depth_mm[(y * input.crop.w + x) as usize])
}

/// Half-width of the window [`Q0Depth::Surface`] reads Q0's depth from, px (a 17 x 17 window).
pub const Q0_WINDOW_PX: u32 = 8;

/// Q0's depth as `mode` asks (None where Q0's pixel has none): its pixel's, or ([`Q0Depth::Surface`]) a surface
/// `z = a + b u + c v + e (u² + v²)` fitted by least squares to the valid depths of I_C's pixels
/// within [`Q0_WINDOW_PX`] of it, read at Q0 (`a`). Depths more than 2.5 median absolute deviations
/// from the window's median (a leaf in front, a flying pixel) are left out; with fewer than 12
/// depths, or a singular fit, the median is taken.
fn q0_depth(input: &LocateInput<'_>, x: u32, y: u32, mode: Q0Depth) -> Option<f64> {
    // A hole at Q0 stays a hole: the window smooths a depth, it does not invent one.
    let own = depth_at(input, x, y)?;
    if mode == Q0Depth::Pixel {
        return Some(own);
    }
    let (r, w, h) = (Q0_WINDOW_PX, input.crop.w, input.crop.h);
    let mut pts: Vec<(f64, f64, f64)> = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    for v in y.saturating_sub(r)..=(y + r).min(h - 1) {
        for u in x.saturating_sub(r)..=(x + r).min(w - 1) {
            if input.hull.get_pixel(u, v)[0] != 0
                && let Some(d) = depth_at(input, u, v)
            {
                pts.push((u as f64 - x as f64, v as f64 - y as f64, d));
            }
        }
    }
    let mut z: Vec<f64> = pts.iter().map(|p| p.2).collect();
    let med = crate::stats::median(&mut z)?;
    if pts.len() < 12 {
        return Some(med);
    }
    let mut dev: Vec<f64> = pts.iter().map(|p| (p.2 - med).abs()).collect();
    // At least 0.5 mm, so that a flat noiseless window keeps its pixels.
    let mad = crate::stats::median(&mut dev).unwrap_or(0.0).max(0.5);
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Vector4::<f64>::zeros();
    for &(u, v, d) in pts.iter().filter(|p| (p.2 - med).abs() <= 2.5 * mad) {
        let row = nalgebra::Vector4::new(1.0, u, v, u * u + v * v);
        ata += row * row.transpose();
        atb += row * d;
    }
    let a = ata.try_inverse().map(|inv| (inv * atb)[0]);
    Some(a.filter(|a| a.is_finite() && *a > 0.0).unwrap_or(med))
}

/// Steps 1–3 of Algorithm 1: the extreme points A, B, C, D with their depth, d_x, d_y and d_z.
fn diameters(
    loc: &mut Location,
    input: &LocateInput<'_>,
    ext: [(u32, u32); 4],
    camera: &CameraIntrinsics,
    options: &LocateOptions,
) {
    let crop = input.crop;
    let point = |(x, y): (u32, u32)| {
        let (u, v) = (crop.x + x, crop.y + y);
        let z = depth_at(input, x, y);
        ExtremePoint { u_px: u, v_px: v, depth_mm: z, point_mm: z.map(|z| camera.back_project(u as f64, v as f64, z)) }
    };
    let [pa, pb, pc, pd] = ext.map(point);
    let flags =
        [LocateFlag::MissingDepthA, LocateFlag::MissingDepthB, LocateFlag::MissingDepthC, LocateFlag::MissingDepthD];
    for (p, f) in [pa, pb, pc, pd].iter().zip(flags) {
        if p.depth_mm.is_none() {
            loc.flags.push(f);
        }
    }
    let half = match options.width_mode {
        WidthMode::OuterEdges => 0.5,
        WidthMode::PixelCentres => 0.0,
    };
    let chord = options.diameter_mode == DiameterMode::Chord;
    if let (Some(za), Some(zc)) = (pa.depth_mm, pc.depth_mm) {
        let a3 = camera.back_project(pa.u_px as f64 - half, pa.v_px as f64, za);
        let c3 = camera.back_project(pc.u_px as f64 + half, pc.v_px as f64, zc);
        loc.dx_mm = Some(if chord { dist(a3, c3) } else { c3[0] - a3[0] });
    }
    if let (Some(zb), Some(zd)) = (pb.depth_mm, pd.depth_mm) {
        let b3 = camera.back_project(pb.u_px as f64, pb.v_px as f64 - half, zb);
        let d3 = camera.back_project(pd.u_px as f64, pd.v_px as f64 + half, zd);
        loc.dy_mm = Some(if chord { dist(b3, d3) } else { d3[1] - b3[1] });
    }
    if let (Some(dx), Some(dy)) = (loc.dx_mm, loc.dy_mm) {
        loc.dz_mm = Some(options.dz_model.dz_mm(dx, dy));
    }
    (loc.a, loc.b, loc.c, loc.d) = (Some(pa), Some(pb), Some(pc), Some(pd));
}

/// Step 4: Q0 at the box centre (or the nearest pixel of I_C), its distance d, the centre and the
/// 3D box with its projection.
fn centre_and_box(
    loc: &mut Location,
    input: &LocateInput<'_>,
    ext: [(u32, u32); 4],
    camera: &CameraIntrinsics,
    mode: Q0Depth,
) {
    let (crop, b) = (input.crop, input.box_px);
    let (w, h) = (crop.w, crop.h);
    // Q0: the box-centre pixel if it is in I_C, else the nearest pixel of I_C (first in row order on ties).
    let (cu, cv) = b.centre_pixel();
    let (lx, ly) = (cu - crop.x as i64, cv - crop.y as i64);
    let in_crop = lx >= 0 && ly >= 0 && lx < w as i64 && ly < h as i64;
    let (qx, qy) = if in_crop && input.hull.get_pixel(lx as u32, ly as u32)[0] != 0 {
        (lx as u32, ly as u32)
    } else {
        loc.flags.push(LocateFlag::Q0OutsideHull);
        nearest_in_mask(input.hull, lx, ly).unwrap_or((ext[0].0, ext[0].1))
    };
    let (qu, qv) = (crop.x + qx, crop.y + qy);
    loc.q0_px = Some([qu, qv]);
    let Some(zq) = q0_depth(input, qx, qy, mode) else {
        loc.flags.push(LocateFlag::MissingDepthQ0);
        return;
    };
    let q0 = camera.back_project(qu as f64, qv as f64, zq);
    loc.q0_mm = Some(q0);
    loc.distance_mm = Some((q0[0] * q0[0] + q0[1] * q0[1] + q0[2] * q0[2]).sqrt());
    let (Some(dx), Some(dy), Some(dz)) = (loc.dx_mm, loc.dy_mm, loc.dz_mm) else {
        return;
    };
    loc.centre_mm = Some([q0[0], q0[1], q0[2] + dz * 0.5]);
    let d = loc.distance_mm.unwrap_or(q0[2]);
    loc.centre_on_ray_mm = Some(q0.map(|c| c * (1.0 + 0.5 * dz / d)));
    let corners = box_corners(q0, dx, dy, dz);
    loc.corners_mm = Some(corners);
    // Z > 0 for every corner: Zq > 0 is valid depth, and d_z only moves the back face away... unless the
    // regression gives a negative d_z, in which case the back face may reach Z <= 0 and cannot project.
    if corners.iter().all(|p| p[2] > 0.0) {
        loc.corners_px = Some(corners.map(|p| camera.project(p)));
    }
}

/// Leaves out every value that is not finite, with [`LocateFlag::NonFinite`]: the JSON (null) and
/// the CSV (an empty cell) then say the same, with the flag.
fn drop_non_finite(loc: &mut Location) {
    let mut bad = false;
    let mut keep = |v: &mut Option<f64>| {
        if v.is_some_and(|x| !x.is_finite()) {
            *v = None;
            bad = true;
        }
    };
    for v in [
        &mut loc.dx_mm,
        &mut loc.dy_mm,
        &mut loc.dz_mm,
        &mut loc.distance_mm,
        &mut loc.fit_rms_px,
        &mut loc.fit_rms_mm,
        &mut loc.size_uncertainty_mm,
    ] {
        keep(v);
    }
    fn all_finite<const N: usize>(p: &[f64; N]) -> bool {
        p.iter().all(|x| x.is_finite())
    }
    for p in [&mut loc.q0_mm, &mut loc.centre_mm, &mut loc.centre_on_ray_mm] {
        if p.is_some_and(|p| !all_finite(&p)) {
            *p = None;
            bad = true;
        }
    }
    if loc.corners_mm.is_some_and(|c| !c.iter().all(all_finite)) {
        loc.corners_mm = None;
        bad = true;
    }
    if loc.corners_px.is_some_and(|c| !c.iter().all(all_finite)) {
        loc.corners_px = None;
        bad = true;
    }
    if bad {
        loc.flags.push(LocateFlag::NonFinite);
    }
}

/// P1..P8 from Q0 = (Xq, Yq, Zq) and the three extents, all in mm (order in the module documentation).
pub fn box_corners(q0_mm: [f64; 3], dx_mm: f64, dy_mm: f64, dz_mm: f64) -> [[f64; 3]; 8] {
    let [xq, yq, zq] = q0_mm;
    let (hx, hy) = (dx_mm * 0.5, dy_mm * 0.5);
    let face = |z: f64| [[xq - hx, yq + hy, z], [xq + hx, yq + hy, z], [xq + hx, yq - hy, z], [xq - hx, yq - hy, z]];
    let (back, front) = (face(zq + dz_mm), face(zq));
    [back[0], back[1], back[2], back[3], front[0], front[1], front[2], front[3]]
}

/// The pixel of `mask` nearest (Euclidean) to crop coordinates `(x, y)`, first in row order on ties.
fn nearest_in_mask(mask: &GrayImage, x: i64, y: i64) -> Option<(u32, u32)> {
    let mut best: Option<(i64, (u32, u32))> = None;
    for (px, py, p) in mask.enumerate_pixels() {
        if p[0] == 0 {
            continue;
        }
        let d = (px as i64 - x).pow(2) + (py as i64 - y).pow(2);
        if best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, (px, py)));
        }
    }
    best.map(|(_, p)| p)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Algorithm 1's options: these tests check the paper's numbers.
    fn paper() -> LocateOptions {
        LocateOptions { size_mode: SizeMode::Algorithm1, q0_depth: Q0Depth::Pixel, ..Default::default() }
    }

    /// A 61 x 61 crop at (70, 20) whose I_C is a disc of radius 25 px about its centre (30, 30),
    /// with a bowl-shaped depth `470 + 0.02 ρ²` mm (ρ in px from the centre), plus `noise`
    /// (σ, mm) and a flying pixel 15 mm behind at the centre.
    fn bowl(noise: f64, flying: bool, seed: u64) -> (GrayImage, Vec<f32>) {
        let hull = GrayImage::from_fn(61, 61, |x, y| {
            let r2 = (x as f64 - 30.0).powi(2) + (y as f64 - 30.0).powi(2);
            image::Luma([if r2 <= 625.0 { 255 } else { 0 }])
        });
        let mut rng = crate::rng::SplitMix64::new(seed);
        let mut depth: Vec<f32> = (0..61 * 61)
            .map(|i| {
                let (u, v) = ((i % 61) as f64 - 30.0, (i / 61) as f64 - 30.0);
                (470.0 + 0.02 * (u * u + v * v) + noise * rng.normal()) as f32
            })
            .collect();
        if flying {
            depth[30 * 61 + 30] += 15.0;
        }
        (hull, depth)
    }

    fn q0_z(hull: &GrayImage, depth: &[f32], mode: Q0Depth) -> f64 {
        let crop = CropRect { x: 70, y: 20, w: 61, h: 61 };
        let input = LocateInput { hull, crop, depth_mm: depth, box_px: PixelBox::from_edges(75.0, 25.0, 126.0, 76.0) };
        let cam = CameraIntrinsics { fx_px: 700.0, fy_px: 700.0, cx_px: 100.0, cy_px: 50.0, width: 200, height: 120 };
        let loc = locate(&input, &cam, &LocateOptions { q0_depth: mode, ..paper() }).unwrap();
        assert_eq!(loc.q0_px, Some([100, 50]));
        loc.q0_mm.unwrap()[2]
    }

    #[test]
    fn q0_surface_depth_is_exact_on_a_bowl_and_ignores_a_flying_pixel() {
        // Exact but for the depths' f32 rounding; the window's median would read the bowl's
        // curvature (0.02 ρ² is 0.64 mm at 4 px from Q0, 2.6 mm in the window's corner).
        let (hull, depth) = bowl(0.0, false, 1);
        assert!((q0_z(&hull, &depth, Q0Depth::Surface) - 470.0).abs() < 1e-3);
        assert_eq!(q0_z(&hull, &depth, Q0Depth::Pixel), 470.0);
        let (hull, depth) = bowl(0.0, true, 1);
        assert!((q0_z(&hull, &depth, Q0Depth::Surface) - 470.0).abs() < 1e-3);
        assert_eq!(q0_z(&hull, &depth, Q0Depth::Pixel), 485.0);
    }

    #[test]
    fn q0_surface_depth_averages_stereo_noise() {
        // σ 2 mm per pixel: one pixel errs by 1.6 mm on average, the fit over the window by a
        // fraction of that.
        let (mut pixel, mut surface) = (0.0, 0.0);
        for seed in 0..40 {
            let (hull, depth) = bowl(2.0, false, seed);
            pixel += (q0_z(&hull, &depth, Q0Depth::Pixel) - 470.0).abs() / 40.0;
            surface += (q0_z(&hull, &depth, Q0Depth::Surface) - 470.0).abs() / 40.0;
        }
        assert!(pixel > 1.2 && surface < 0.4, "mean |error|: pixel {pixel} mm, surface {surface} mm");
    }

    fn cam() -> CameraIntrinsics {
        CameraIntrinsics { fx_px: 1000.0, fy_px: 800.0, cx_px: 100.0, cy_px: 50.0, width: 200, height: 120 }
    }

    #[test]
    fn non_finite_values_are_left_out_with_a_flag() {
        // An extreme but valid depth, then non-finite values put where an overflow would leave them.
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        let m = GrayImage::from_fn(20, 16, |x, y| {
            image::Luma([if (4..16).contains(&x) && (3..13).contains(&y) { 255 } else { 0 }])
        });
        let depth = vec![3.0e38f32; 20 * 16];
        let input =
            LocateInput { hull: &m, crop, depth_mm: &depth, box_px: PixelBox::from_edges(93.0, 42.0, 107.0, 54.0) };
        let mut loc = locate(&input, &cam(), &paper()).unwrap();
        loc.distance_mm = Some(f64::INFINITY);
        loc.centre_mm = Some([0.0, f64::NAN, 1.0]);
        drop_non_finite(&mut loc);
        assert_eq!((loc.distance_mm, loc.centre_mm), (None, None));
        assert!(loc.flags.contains(&LocateFlag::NonFinite));
        let finite = |v: Option<f64>| v.is_none_or(f64::is_finite);
        assert!(finite(loc.dx_mm) && finite(loc.dy_mm) && finite(loc.dz_mm));
    }

    #[test]
    fn a_q0_in_front_of_the_fitted_fruit_moves_onto_it() {
        // A sphere of 60 mm centred 530 mm down the optical axis: its surface there is at 500 mm.
        let fit = crate::size_fit::FruitFit {
            ellipse_px: EllipsePx { centre_px: [100.0, 50.0], semi_axes_px: [56.6, 45.3], angle_rad: 0.0 },
            dx_mm: 60.0,
            dy_mm: 60.0,
            dz_mm: 60.0,
            centre_mm: [0.0, 0.0, 530.0],
            rms_px: 0.5,
            rms_mm: 0.3,
            occluded_share: 0.4,
            silhouette_points: 100,
            recovered_px: 0,
            depth_rms_mm: 1.0,
            dz_source: DzSource::Ellipsoid,
            prior_shift_px: 0.0,
        };
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        let m = GrayImage::from_pixel(20, 16, image::Luma([255]));
        let depth = vec![500.0f32; 20 * 16];
        let input =
            LocateInput { hull: &m, crop, depth_mm: &depth, box_px: PixelBox::from_edges(91.0, 41.0, 109.0, 59.0) };
        let mut loc = locate(&input, &cam(), &paper()).unwrap();
        // A leaf 100 mm in front of the box centre: Q0 moves onto the sphere.
        (loc.q0_mm, loc.distance_mm) = (Some([0.0, 0.0, 400.0]), Some(400.0));
        q0_on_fit(&mut loc, &fit);
        assert!((loc.distance_mm.unwrap() - 500.0).abs() < 1e-9, "{:?}", loc.distance_mm);
        assert!(loc.flags.contains(&LocateFlag::Q0OffFruit));
        // A touching neighbour's surface 12 mm in front moves too (0.15 of d_z is 9 mm).
        let mut touching = locate(&input, &cam(), &paper()).unwrap();
        (touching.q0_mm, touching.distance_mm) = (Some([0.0, 0.0, 488.0]), Some(488.0));
        q0_on_fit(&mut touching, &fit);
        assert!((touching.distance_mm.unwrap() - 500.0).abs() < 1e-9, "{:?}", touching.distance_mm);
        // Within 0.15 of d_z of the surface it is the fruit's own depth: it stays.
        let mut near = locate(&input, &cam(), &paper()).unwrap();
        (near.q0_mm, near.distance_mm) = (Some([0.0, 0.0, 493.0]), Some(493.0));
        q0_on_fit(&mut near, &fit);
        assert_eq!(near.distance_mm, Some(493.0));
        assert!(!near.flags.contains(&LocateFlag::Q0OffFruit));
    }

    /// A crop with I_C = the axis-aligned rectangle [x0, x1] x [y0, y1] (inclusive) and constant depth.
    fn rect_input(x0: u32, x1: u32, y0: u32, y1: u32, z: f32) -> (GrayImage, Vec<f32>) {
        let (w, h) = (20, 16);
        let mut m = GrayImage::new(w, h);
        for y in y0..=y1 {
            for x in x0..=x1 {
                m.put_pixel(x, y, image::Luma([255]));
            }
        }
        (m, vec![z; (w * h) as usize])
    }

    #[test]
    fn rectangle_by_hand() {
        // Crop at (90, 40); I_C = columns 3..=12 (10 px), rows 2..=9 (8 px), Z = 500 mm everywhere.
        let (m, depth) = rect_input(3, 12, 2, 9, 500.0);
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        let box_px = PixelBox::from_edges(93.0, 42.0, 103.0, 50.0); // centre (98, 46) -> pixel (98, 46)
        let input = LocateInput { hull: &m, crop, depth_mm: &depth, box_px };
        let loc = locate(&input, &cam(), &paper()).unwrap();
        assert!(loc.flags.is_empty(), "{:?}", loc.flags);
        // A: column 93, rows 42..=49 (8 px) -> middle = 4th = row 45. B: row 42, columns 93..=102 -> 97.
        let (a, b, c, d) = (loc.a.unwrap(), loc.b.unwrap(), loc.c.unwrap(), loc.d.unwrap());
        assert_eq!((a.u_px, a.v_px), (93, 45));
        assert_eq!((b.u_px, b.v_px), (97, 42));
        assert_eq!((c.u_px, c.v_px), (102, 45));
        assert_eq!((d.u_px, d.v_px), (97, 49));
        // d_x = 10 px * 500 / 1000 = 5 mm; d_y = 8 px * 500 / 800 = 5 mm.
        let (dx, dy) = (loc.dx_mm.unwrap(), loc.dy_mm.unwrap());
        assert!((dx - 5.0).abs() < 1e-12 && (dy - 5.0).abs() < 1e-12, "{dx} {dy}");
        // d_z = 16.0728 + 0.0028*25 + 0.0018*25 + 0.0264*5 + 0.4133*5 = 18.3863.
        assert!((loc.dz_mm.unwrap() - 18.3863).abs() < 1e-9);
        // Q0 at pixel (98, 46): X = (98-100)*500/1000 = -1, Y = (46-50)*500/800 = -2.5, Z = 500.
        assert_eq!(loc.q0_px, Some([98, 46]));
        let q = loc.q0_mm.unwrap();
        assert!((q[0] + 1.0).abs() < 1e-12 && (q[1] + 2.5).abs() < 1e-12 && q[2] == 500.0);
        let dist = (1.0f64 + 6.25 + 250000.0).sqrt();
        assert!((loc.distance_mm.unwrap() - dist).abs() < 1e-9);
        assert!((loc.centre_mm.unwrap()[2] - (500.0 + 18.3863 / 2.0)).abs() < 1e-9);
        let k = 1.0 + 18.3863 / 2.0 / dist;
        let r = loc.centre_on_ray_mm.unwrap();
        assert!((r[0] + k).abs() < 1e-9 && (r[1] + 2.5 * k).abs() < 1e-9 && (r[2] - 500.0 * k).abs() < 1e-9);
        let p = loc.corners_mm.unwrap();
        // P1 = (Xq - dx/2, Yq + dy/2, Zq + dz); P7 = (Xq + dx/2, Yq - dy/2, Zq).
        assert!((p[0][0] + 3.5).abs() < 1e-12 && p[0][1] == 0.0 && (p[0][2] - 518.3863).abs() < 1e-9);
        assert!((p[6][0] - 1.5).abs() < 1e-12 && (p[6][1] + 5.0).abs() < 1e-12 && p[6][2] == 500.0);
        // p7 = (1000*1.5/500 + 100, 800*(-5)/500 + 50) = (103, 42): the front face is 10 px wide, centred
        // on Q0's pixel (98), not on the region's centre (97.5).
        let uv = loc.corners_px.unwrap();
        assert!((uv[6][0] - 103.0).abs() < 1e-9 && (uv[6][1] - 42.0).abs() < 1e-9);
        assert!(loc.is_complete());
    }

    #[test]
    fn centre_to_centre_width_is_one_pixel_less() {
        let (m, depth) = rect_input(3, 12, 2, 9, 500.0);
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        let input =
            LocateInput { hull: &m, crop, depth_mm: &depth, box_px: PixelBox::from_edges(93.0, 42.0, 103.0, 50.0) };
        let opt = LocateOptions { width_mode: WidthMode::PixelCentres, ..paper() };
        let loc = locate(&input, &cam(), &opt).unwrap();
        assert!((loc.dx_mm.unwrap() - 4.5).abs() < 1e-12); // 9 px * 0.5 mm
        assert!((loc.dy_mm.unwrap() - 4.375).abs() < 1e-12); // 7 px * 500/800
    }

    #[test]
    fn different_depths_at_the_extremes() {
        // A at Z = 400, C at Z = 600: X_A = (93 - 0.5 - 100) * 400 / 1000 = -3, X_C = (102.5 - 100) * 0.6 = 1.5.
        let (m, mut depth) = rect_input(3, 12, 2, 9, 500.0);
        depth[(5 * 20 + 3) as usize] = 400.0; // A = (3, 5) in the crop
        depth[(5 * 20 + 12) as usize] = 600.0; // C = (12, 5)
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        let input =
            LocateInput { hull: &m, crop, depth_mm: &depth, box_px: PixelBox::from_edges(93.0, 42.0, 103.0, 50.0) };
        let loc = locate(&input, &cam(), &paper()).unwrap();
        assert!((loc.dx_mm.unwrap() - 4.5).abs() < 1e-12, "{:?}", loc.dx_mm);
    }

    #[test]
    fn missing_depth_is_flagged_not_invented() {
        let (m, mut depth) = rect_input(3, 12, 2, 9, 500.0);
        depth[(5 * 20 + 3) as usize] = f32::NAN; // A
        depth[(6 * 20 + 8) as usize] = 0.0; // Q0 = box centre (98, 46) -> crop (8, 6)
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        let input =
            LocateInput { hull: &m, crop, depth_mm: &depth, box_px: PixelBox::from_edges(93.0, 42.0, 103.0, 50.0) };
        let loc = locate(&input, &cam(), &paper()).unwrap();
        assert_eq!(loc.flags, vec![LocateFlag::MissingDepthA, LocateFlag::MissingDepthQ0]);
        assert_eq!(loc.dx_mm, None);
        assert!(loc.dy_mm.is_some());
        assert_eq!(loc.dz_mm, None);
        assert_eq!(loc.distance_mm, None);
        assert_eq!(loc.corners_px, None);
        assert!(!loc.is_complete());
    }

    #[test]
    fn all_depth_missing_and_empty_hull() {
        let (m, _) = rect_input(3, 12, 2, 9, 500.0);
        let depth = vec![f32::NAN; 320];
        let crop = CropRect { x: 0, y: 0, w: 20, h: 16 };
        let bx = PixelBox::from_edges(3.0, 2.0, 13.0, 10.0);
        let loc = locate(&LocateInput { hull: &m, crop, depth_mm: &depth, box_px: bx }, &cam(), &paper()).unwrap();
        assert!(loc.flags.contains(&LocateFlag::MissingDepthQ0) && loc.flags.contains(&LocateFlag::MissingDepthD));
        assert_eq!((loc.dx_mm, loc.dy_mm, loc.distance_mm), (None, None, None));
        let empty = GrayImage::new(20, 16);
        let loc = locate(&LocateInput { hull: &empty, crop, depth_mm: &depth, box_px: bx }, &cam(), &paper()).unwrap();
        assert_eq!(loc.flags, vec![LocateFlag::EmptyHull]);
        assert_eq!(loc.a, None);
    }

    #[test]
    fn q0_outside_hull_takes_nearest_pixel() {
        let (m, depth) = rect_input(3, 12, 2, 9, 500.0);
        let crop = CropRect { x: 90, y: 40, w: 20, h: 16 };
        // Centre (107.5, 46.5) -> pixel (107, 46) -> crop (17, 6); nearest I_C pixel is (12, 6).
        let bx = PixelBox::from_edges(105.0, 42.0, 110.0, 51.0);
        let loc = locate(&LocateInput { hull: &m, crop, depth_mm: &depth, box_px: bx }, &cam(), &paper()).unwrap();
        assert_eq!(loc.flags, vec![LocateFlag::Q0OutsideHull]);
        assert_eq!(loc.q0_px, Some([102, 46]));
        assert!(loc.is_complete());
    }

    #[test]
    fn tie_rule_takes_the_middle_of_the_extreme_run() {
        // Leftmost column 1 has rows 3..=7 (odd run: row 5); rightmost column 6 has rows 2..=5 (even run:
        // the first of the two middle pixels, row 3); top row 1 has columns 2..=5 (column 3); bottom row 8
        // has columns 4..=4.
        let mut m = GrayImage::new(9, 11);
        let set = |m: &mut GrayImage, x: u32, y: u32| m.put_pixel(x, y, image::Luma([255]));
        for y in 3..=7 {
            set(&mut m, 1, y);
        }
        for y in 2..=5 {
            set(&mut m, 6, y);
        }
        for x in 2..=5 {
            set(&mut m, x, 1);
        }
        set(&mut m, 4, 8);
        set(&mut m, 3, 4);
        let e = extremes(&m).unwrap();
        assert_eq!(e, [(1, 5), (3, 1), (6, 3), (4, 8)]);
    }

    #[test]
    fn size_mismatch_is_an_error() {
        let (m, depth) = rect_input(3, 12, 2, 9, 500.0);
        let bx = PixelBox::from_edges(3.0, 2.0, 13.0, 10.0);
        let crop = CropRect { x: 0, y: 0, w: 21, h: 16 };
        assert!(locate(&LocateInput { hull: &m, crop, depth_mm: &depth, box_px: bx }, &cam(), &paper()).is_err());
        let crop = CropRect { x: 0, y: 0, w: 20, h: 16 };
        assert!(locate(&LocateInput { hull: &m, crop, depth_mm: &depth[1..], box_px: bx }, &cam(), &paper()).is_err());
        let crop = CropRect { x: 190, y: 0, w: 20, h: 16 };
        assert!(locate(&LocateInput { hull: &m, crop, depth_mm: &depth, box_px: bx }, &cam(), &paper()).is_err());
    }

    #[test]
    fn fit_dz_recovers_exact_coefficients() {
        let truth = [10.0, 0.003, 0.002, 0.05, 0.3];
        let m = DzModel { beta: truth, rmse_mm: None, r2: None, n: None };
        let mut s = Vec::new();
        for i in 0..7 {
            for j in 0..5 {
                let (dx, dy) = (40.0 + 9.0 * i as f64, 45.0 + 7.5 * j as f64 + (i % 3) as f64);
                s.push((dx, dy, m.dz_mm(dx, dy)));
            }
        }
        let fit = fit_dz(&s).unwrap();
        for (b, t) in fit.beta.iter().zip(truth) {
            assert!((b - t).abs() < 1e-8 * (1.0 + t.abs()), "{:?}", fit.beta);
        }
        assert!(fit.rmse_mm.unwrap() < 1e-9);
        assert!((fit.r2.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(fit.n, Some(35));
    }

    #[test]
    fn fit_dz_reports_rmse_and_r2_by_hand() {
        // With dz = c + e where e = ±1 alternating and designs rich enough that e is not fitted exactly, the
        // RMSE and R² must follow their definitions from the residuals of the returned coefficients.
        let mut s = Vec::new();
        for i in 0..12 {
            let dx = 50.0 + 5.0 * i as f64;
            let dy = 55.0 + 3.0 * ((i * 7) % 12) as f64;
            let e = if i % 2 == 0 { 1.0 } else { -1.0 };
            s.push((dx, dy, 0.5 * dx + 0.3 * dy + e));
        }
        let fit = fit_dz(&s).unwrap();
        let res: Vec<f64> = s.iter().map(|t| t.2 - fit.dz_mm(t.0, t.1)).collect();
        let rmse = (res.iter().map(|r| r * r).sum::<f64>() / 12.0).sqrt();
        assert!((fit.rmse_mm.unwrap() - rmse).abs() < 1e-12);
        assert!(rmse > 0.1 && rmse < 1.0, "{rmse}");
        let mean = s.iter().map(|t| t.2).sum::<f64>() / 12.0;
        let tot: f64 = s.iter().map(|t| (t.2 - mean).powi(2)).sum();
        assert!((fit.r2.unwrap() - (1.0 - rmse * rmse * 12.0 / tot)).abs() < 1e-12);
        // Least squares: residuals orthogonal to every column.
        for k in 0..5 {
            let dot: f64 = s.iter().zip(&res).map(|(t, r)| [1.0, t.0 * t.0, t.1 * t.1, t.0, t.1][k] * r).sum();
            assert!(dot.abs() < 1e-6 * (1.0 + s.iter().map(|t| t.0 * t.0).sum::<f64>()), "{k}: {dot}");
        }
    }

    #[test]
    fn fit_dz_refuses_absurd_diameters_at_once_naming_the_sample() {
        // Issue 10: one diameter of 1e200 made the SVD spin forever.
        let s = [(1e200, 70.0, 60.0), (71.0, 72.0, 61.0), (73.0, 70.0, 62.0), (75.0, 76.0, 65.0), (60.0, 61.0, 55.0)];
        let e = fit_dz(&s).unwrap_err().to_string();
        assert!(e.contains("sample 1") && e.contains("1..=1000"), "{e}");
        let s = [(0.5, 70.0, 60.0), (71.0, 72.0, 61.0), (73.0, 70.0, 62.0), (75.0, 76.0, 65.0), (60.0, 61.0, 55.0)];
        assert!(fit_dz(&s).is_err());
    }

    #[test]
    fn fit_dz_rejects_bad_data() {
        assert!(fit_dz(&[(1.0, 2.0, 3.0); 4]).is_err());
        assert!(fit_dz(&[(60.0, 60.0, 50.0); 10]).is_err()); // one size only: degenerate
        let mut s: Vec<_> = (0..10).map(|i| (50.0 + i as f64, 60.0 - i as f64 * 0.7, 40.0)).collect();
        s[3].2 = f64::NAN;
        assert!(fit_dz(&s).unwrap_err().to_string().contains("sample 4"));
    }
}
