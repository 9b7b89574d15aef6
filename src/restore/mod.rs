//! Depth restoration inside each fruit region: the stereo depth lost on the fruit is restored by local
//! ordinary kriging (`docs/architecture.md`, "Kriging"), or by one of the baselines.
//!
//! Per box: I_V = pixels of I_O (observed region) with valid depth within `outlier_mm` of the
//! region's median; I_in = pixels of I_C (region) that are not in I_V. Every pixel of I_in gets an
//! estimate from its k nearest pixels of I_V (coordinates in px, depth in mm); pixels of I_V keep
//! their depth; pixels outside I_C and I_V are `NaN`. [`restore_batch`] runs every box of a batch on
//! the backend chosen; on the GPU, all the systems of all boxes in one submission (a dispatch per
//! window of neighbour lists and variogram model).
//!
//! ```
//! use citrus_loc::restore::{BoxDepth, RestoreOptions, restore_batch};
//! // A 24x20 crop: a fruit surface 800 mm away, its middle band lost by the stereo camera.
//! let (w, h) = (24u32, 20u32);
//! let region = image::GrayImage::from_pixel(w, h, image::Luma([255])); // I_C
//! let observed = region.clone(); // I_O
//! let depth: Vec<f32> = (0..w * h)
//!     .map(|i| if (8..14).contains(&(i % w)) { f32::NAN } else { 800.0 + (i % w) as f32 * 0.5 })
//!     .collect();
//! let boxes = [BoxDepth { width: w, height: h, depth_mm: &depth, observed: &observed, region: &region }];
//! let (restored, backend) = restore_batch(&boxes, &RestoreOptions::default())?;
//! assert_eq!(restored[0].counts.restored_px, 6 * 20);
//! assert!(restored[0].depth_mm.iter().all(|d| (795.0..815.0).contains(d)));
//! println!("{} px restored on {backend}", restored[0].counts.restored_px);
//! # Ok::<(), citrus_loc::Error>(())
//! ```

pub mod baselines;
#[cfg(feature = "gpu")]
pub(crate) mod chain_gpu;
pub mod depth_io;
pub mod experiment;
pub(crate) mod knn;
#[cfg(feature = "gpu")]
pub(crate) mod knn_gpu;
pub mod kriging;
#[cfg(feature = "gpu")]
pub(crate) mod prep_gpu;
pub mod variogram;

use crate::backend::{Backend, BackendUsed};
use crate::error::{Error, Result};
use depth_io::ValidRange;
use image::GrayImage;
use knn::{Neighbours, PixelGrid, PointGrid};
use kriging::{ESTIMATED, LocalOptions, NO_NEIGHBOURS, OBSERVED, OUTLIER, REGULARISED};
use serde::{Deserialize, Serialize};
use variogram::{EmpiricalOptions, ModelKind, Variogram, VariogramFit};

pub use knn::MAX_K;

/// The restoration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Local ordinary kriging (the paper's method).
    #[default]
    Kriging,
    /// Inverse-distance weighting of the k nearest valid pixels.
    Idw,
    /// The nearest valid pixel.
    Nearest,
    /// RealSense hole filling, mode 0: the left neighbour's value, propagated along the row.
    FillFromLeft,
    /// RealSense hole filling, mode 1: the farthest of the upper, upper-left, left, lower-left and
    /// lower neighbours.
    FarestFromAround,
    /// RealSense hole filling, mode 2: the nearest of those neighbours (as librealsense, only when
    /// the upper neighbour is valid).
    NearestFromAround,
}

impl Method {
    /// Every method, kriging first.
    pub const ALL: [Method; 6] = [
        Method::Kriging,
        Method::Idw,
        Method::Nearest,
        Method::FillFromLeft,
        Method::FarestFromAround,
        Method::NearestFromAround,
    ];

    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Kriging => "kriging",
            Method::Idw => "idw",
            Method::Nearest => "nearest",
            Method::FillFromLeft => "fill_from_left",
            Method::FarestFromAround => "farest_from_around",
            Method::NearestFromAround => "nearest_from_around",
        }
    }
}

/// How the variogram of each box is obtained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VariogramChoice {
    /// Fit each of these families to the box's empirical semivariogram, keep the best R².
    Best(Vec<ModelKind>),
    /// Fit this family.
    Fit(ModelKind),
    /// Use this model for every box.
    Fixed(Variogram),
}

impl Default for VariogramChoice {
    /// Fit the spherical model (`docs/restoration.md`, *Variogram*, says why).
    fn default() -> Self {
        VariogramChoice::Fit(ModelKind::Spherical)
    }
}

/// Options of the restoration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RestoreOptions {
    /// The method (default kriging).
    pub method: Method,
    /// Neighbours per target for kriging and IDW (default 16, at most [`MAX_K`]).
    pub k: usize,
    /// Optional search radius (px): targets with no valid pixel that near stay missing.
    pub radius_px: Option<f64>,
    /// Valid depth farther than this from the median of the region's valid depth is a leaf, a branch
    /// or background and is treated as missing (mm; default 60; `None` = keep all).
    pub outlier_mm: Option<f32>,
    /// Depth outside this range is missing.
    pub valid_range: ValidRange,
    /// The variogram (default: fit spherical).
    pub variogram: VariogramChoice,
    /// Empirical-semivariogram options.
    pub empirical: EmpiricalOptions,
    /// Power of inverse-distance weighting (default 2).
    pub idw_power: f64,
    /// Backend of kriging (baselines run on the CPU).
    pub backend: Backend,
    /// CPU threads for kriging (0 = all cores, the default; 1 = single-threaded). The result does
    /// not depend on it.
    pub threads: usize,
}

impl Default for RestoreOptions {
    fn default() -> Self {
        RestoreOptions {
            method: Method::Kriging,
            k: 16,
            radius_px: None,
            outlier_mm: Some(60.0),
            valid_range: ValidRange::default(),
            variogram: VariogramChoice::default(),
            empirical: EmpiricalOptions::default(),
            idw_power: 2.0,
            backend: Backend::Auto,
            threads: 0,
        }
    }
}

impl RestoreOptions {
    /// Checks the options' domains.
    pub fn check(&self) -> Result<()> {
        if self.k == 0 || self.k > MAX_K {
            return Err(Error::invalid(format!("k must be in 1..={MAX_K}, got {}", self.k)));
        }
        if let Some(r) = self.radius_px
            && !(r.is_finite() && r > 0.0)
        {
            return Err(Error::invalid(format!("search radius must be > 0 px, got {r}")));
        }
        if let Some(o) = self.outlier_mm
            && !(o.is_finite() && o > 0.0)
        {
            return Err(Error::invalid(format!("outlier distance must be > 0 mm, got {o}")));
        }
        if !(self.idw_power.is_finite() && self.idw_power > 0.0) {
            return Err(Error::invalid(format!("IDW power must be > 0, got {}", self.idw_power)));
        }
        if let VariogramChoice::Fixed(v) = &self.variogram {
            Variogram::from_params(v.kind(), &v.params())?;
        }
        if let VariogramChoice::Best(k) = &self.variogram
            && k.is_empty()
        {
            return Err(Error::invalid("no variogram model to choose from"));
        }
        if self.empirical.n_lags < 3 {
            return Err(Error::invalid("at least 3 lag bins are needed to fit a variogram"));
        }
        self.valid_range.check()
    }
}

/// One box's input: its crop of the depth map and its masks, all `width x height`, row-major.
#[derive(Debug, Clone, Copy)]
pub struct BoxDepth<'a> {
    /// Crop width (px).
    pub width: u32,
    /// Crop height (px).
    pub height: u32,
    /// Depth in mm (`NaN`, 0, ±inf or outside the valid range = missing).
    pub depth_mm: &'a [f32],
    /// I_O: the fruit region whose depth may be used (non-zero = in).
    pub observed: &'a GrayImage,
    /// I_C: the region to fill, the convex hull of I_O (non-zero = in).
    pub region: &'a GrayImage,
}

impl<'a> BoxDepth<'a> {
    /// The box of a segmentation result: its crop `seg.crop`, I_O = `seg.region`, I_C =
    /// `seg.hull_mask`, and `depth_crop_mm`, the depth of that crop (see
    /// [`depth_io::DepthMap::crop_rect`]).
    pub fn from_segmentation(seg: &'a crate::segment::BoxSegmentation, depth_crop_mm: &'a [f32]) -> Self {
        BoxDepth {
            width: seg.crop.w,
            height: seg.crop.h,
            depth_mm: depth_crop_mm,
            observed: &seg.region,
            region: &seg.hull_mask,
        }
    }
}

/// Pixel counts of one box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RestoreCounts {
    /// Pixels of I_C.
    pub region_px: usize,
    /// Pixels of I_O.
    pub observed_px: usize,
    /// Pixels of I_V (data).
    pub valid_px: usize,
    /// Valid pixels of I_O rejected as outliers.
    pub outlier_px: usize,
    /// Pixels of I_in (targets).
    pub target_px: usize,
    /// Targets that got a value.
    pub restored_px: usize,
    /// Targets left missing (no neighbour).
    pub no_neighbour_px: usize,
    /// Targets whose system was regularised.
    pub regularised_px: usize,
    /// Targets that fell back to the neighbours' mean.
    pub fallback_px: usize,
}

/// One restored box.
#[derive(Debug, Clone, PartialEq)]
pub struct RestoredBox {
    /// Crop width (px).
    pub width: u32,
    /// Crop height (px).
    pub height: u32,
    /// Depth (mm): I_V as observed, I_in restored, `NaN` elsewhere and where no neighbour existed.
    pub depth_mm: Vec<f32>,
    /// Kriging variance (mm²): 0 on I_V, the variance on I_in, `NaN` elsewhere; `None` for baselines.
    pub variance_mm2: Option<Vec<f32>>,
    /// Per-pixel flags ([`kriging::OBSERVED`], `ESTIMATED`, `NO_NEIGHBOURS`, `REGULARISED`,
    /// `OUTLIER`, `FALLBACK_MEAN`).
    pub flags: Vec<u8>,
    /// The variogram (kriging only).
    pub variogram: Option<VariogramFit>,
    /// Median of the region's valid depth (mm), `NaN` when it has none.
    pub median_mm: f32,
    /// No valid depth in the region: nothing could be restored.
    pub no_depth: bool,
    /// Counts.
    pub counts: RestoreCounts,
    /// The method used.
    pub method: Method,
}

/// What [`Prepared::knn_target_after`] keeps of the previous query.
pub(crate) struct ScanHint {
    prev: u32,
    nearest_d2: f64,
}

impl Default for ScanHint {
    fn default() -> Self {
        ScanHint { prev: u32::MAX, nearest_d2: 0.0 }
    }
}

/// A box reduced to its data and targets (shared by the CPU and GPU paths and the baselines).
pub(crate) struct Prepared {
    pub width: u32,
    pub height: u32,
    /// Row-major pixel indices of I_V and their depth (mm).
    pub data_px: Vec<u32>,
    pub data_z: Vec<f64>,
    /// Row-major pixel indices of I_in.
    pub targets: Vec<u32>,
    pub flags: Vec<u8>,
    pub counts: RestoreCounts,
    pub median_mm: f32,
    pub grid: PointGrid,
    /// The pixel map for the offset scan, built on the first query.
    pixels: std::sync::OnceLock<PixelGrid>,
}

impl Prepared {
    /// The k nearest data points of the target pixel `t` (row-major index in the crop): the pixel
    /// scan when it is conclusive, else the bucket search (the same answer either way).
    #[inline]
    #[cfg(any(feature = "gpu", test))]
    pub fn knn_target(&self, t: u32, k: usize, radius_px: Option<f64>, nb: &mut Neighbours) {
        self.knn_target_after(t, k, radius_px, nb, &mut ScanHint::default())
    }

    /// [`Prepared::knn_target`] for targets in increasing order: when the previous query (in
    /// `hint`) was the pixel to the left, its nearest distance less 1 px bounds this one's (the
    /// triangle inequality), and the scan skips the disc known to be empty.
    #[inline]
    pub fn knn_target_after(&self, t: u32, k: usize, radius_px: Option<f64>, nb: &mut Neighbours, hint: &mut ScanHint) {
        let w = self.width as usize;
        let (x, y) = (t as usize % w, t as usize / w);
        let min_d2 = if x > 0 && hint.prev == t.wrapping_sub(1) && hint.nearest_d2 > 1.0 {
            let r = hint.nearest_d2.sqrt() - 1.0;
            // The smallest integer not below r² (1e-9 px² spare for the rounding of r).
            (r * r - 1e-9).ceil().max(0.0) as u32
        } else {
            0
        };
        if !self.pixels().knn_from(x, y, k, radius_px, min_d2, nb) {
            self.grid.knn(x as f64, y as f64, k, radius_px, nb);
        }
        (hint.prev, hint.nearest_d2) = if nb.len > 0 { (t, nb.d2[0]) } else { (u32::MAX, 0.0) };
    }

    pub(crate) fn pixels(&self) -> &PixelGrid {
        self.pixels.get_or_init(|| PixelGrid::new(self.width, self.height, &self.data_px))
    }

    pub fn centre(&self) -> f64 {
        if self.data_z.is_empty() { 0.0 } else { self.data_z.iter().sum::<f64>() / self.data_z.len() as f64 }
    }
}

fn check_box(b: &BoxDepth, i: usize) -> Result<()> {
    let n = b.width as usize * b.height as usize;
    if b.width == 0 || b.height == 0 {
        return Err(Error::BadBox { index: i, reason: format!("has an empty crop {}x{}", b.width, b.height) });
    }
    if b.depth_mm.len() != n {
        return Err(Error::size_mismatch(
            format!("box {i}: depth values of the {}x{} crop", b.width, b.height),
            n,
            b.depth_mm.len(),
        ));
    }
    for (name, m) in [("observed (I_O)", b.observed), ("region (I_C)", b.region)] {
        if m.dimensions() != (b.width, b.height) {
            return Err(Error::size_mismatch(
                format!("box {i}: {name} mask"),
                format!("{}x{} (the crop)", b.width, b.height),
                format!("{}x{}", m.width(), m.height()),
            ));
        }
    }
    Ok(())
}

pub(crate) fn prepare(b: &BoxDepth, opts: &RestoreOptions) -> Prepared {
    prepare_with_median(b, opts, None)
}

/// [`prepare`], given the median of the box's valid depth in I_O when it is known already (the
/// GPU chain's, which equals the CPU's bit for bit).
pub(crate) fn prepare_with_median(b: &BoxDepth, opts: &RestoreOptions, median_mm: Option<f32>) -> Prepared {
    let n = b.width as usize * b.height as usize;
    let w = b.width as usize;
    let obs = b.observed.as_raw();
    let reg = b.region.as_raw();
    let mut flags = vec![0u8; n];
    let mut counts = RestoreCounts::default();
    let mut valid: Vec<f32> = Vec::new();
    for i in 0..n {
        counts.region_px += (reg[i] != 0) as usize;
        if obs[i] != 0 {
            counts.observed_px += 1;
            if median_mm.is_none() && opts.valid_range.is_valid(b.depth_mm[i]) {
                valid.push(b.depth_mm[i]);
            }
        }
    }
    let median_mm = median_mm.unwrap_or_else(|| median(&mut valid));
    let mut data_px = Vec::new();
    let mut data_z = Vec::new();
    let mut targets = Vec::new();
    for i in 0..n {
        let d = b.depth_mm[i];
        let mut is_data = false;
        if obs[i] != 0 && opts.valid_range.is_valid(d) {
            if opts.outlier_mm.is_some_and(|o| (d - median_mm).abs() > o) {
                flags[i] |= OUTLIER;
                counts.outlier_px += 1;
            } else {
                is_data = true;
            }
        }
        if is_data {
            flags[i] |= OBSERVED;
            data_px.push(i as u32);
            data_z.push(d as f64);
        } else if reg[i] != 0 {
            targets.push(i as u32);
        }
    }
    counts.valid_px = data_px.len();
    counts.target_px = targets.len();
    let xs = data_px.iter().map(|&p| (p as usize % w) as f64).collect();
    let ys = data_px.iter().map(|&p| (p as usize / w) as f64).collect();
    Prepared {
        width: b.width,
        height: b.height,
        data_px,
        data_z,
        targets,
        flags,
        counts,
        median_mm,
        grid: PointGrid::new(xs, ys),
        pixels: std::sync::OnceLock::new(),
    }
}

/// Median of `v` (reordered), `NaN` when empty; the lower middle for even lengths averaged with the
/// upper one.
fn median(v: &mut [f32]) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    let m = v.len() / 2;
    let (_, hi, _) = v.select_nth_unstable_by(m, f32::total_cmp);
    let hi = *hi;
    if v.len() % 2 == 1 {
        return hi;
    }
    let lo = v[..m].iter().cloned().fold(f32::MIN, f32::max);
    0.5 * (lo + hi)
}

/// The variogram of a prepared box according to `choice`.
pub(crate) fn box_variogram(p: &Prepared, opts: &RestoreOptions) -> VariogramFit {
    if let VariogramChoice::Fixed(v) = &opts.variogram {
        return VariogramFit { variogram: *v, r2: None, fallback: None, empirical: Default::default() };
    }
    let xs: Vec<f64> = (0..p.grid.len() as u32).map(|i| p.grid.x(i)).collect();
    let ys: Vec<f64> = (0..p.grid.len() as u32).map(|i| p.grid.y(i)).collect();
    let e = variogram::empirical(&xs, &ys, &p.data_z, &opts.empirical);
    match &opts.variogram {
        VariogramChoice::Best(kinds) => variogram::fit_best(&e, kinds),
        VariogramChoice::Fit(k) => variogram::fit_best(&e, &[*k]),
        VariogramChoice::Fixed(_) => unreachable!("handled above"),
    }
}

/// The estimates `est` of `targets` (pixel indices, in the same order) into a box's flags, counts,
/// depth and variance: a target without neighbours (or a non-finite value) stays missing.
fn apply_estimates(
    targets: &[u32],
    est: &[(f64, f64, u8)],
    flags: &mut [u8],
    counts: &mut RestoreCounts,
    depth: &mut [f32],
    mut var: Option<&mut [f32]>,
) {
    for (&t, &(value, variance, f)) in targets.iter().zip(est) {
        let t = t as usize;
        flags[t] |= f;
        if f & NO_NEIGHBOURS != 0 || !value.is_finite() {
            flags[t] |= NO_NEIGHBOURS;
            flags[t] &= !ESTIMATED;
            counts.no_neighbour_px += 1;
            continue;
        }
        counts.restored_px += 1;
        counts.regularised_px += (f & REGULARISED != 0) as usize;
        counts.fallback_px += (f & kriging::FALLBACK_MEAN != 0) as usize;
        depth[t] = value as f32;
        if let Some(v) = var.as_deref_mut() {
            v[t] = if variance.is_finite() { variance as f32 } else { 0.0 };
        }
    }
}

/// Builds the output of a box from its estimates (value mm, variance mm², flags) per target.
pub(crate) fn finish(
    p: Prepared,
    b: &BoxDepth,
    method: Method,
    fit: Option<VariogramFit>,
    est: &[(f64, f64, u8)],
) -> RestoredBox {
    let n = p.width as usize * p.height as usize;
    let mut depth = vec![f32::NAN; n];
    let mut var = fit.as_ref().map(|_| vec![f32::NAN; n]);
    let mut flags = p.flags;
    let mut counts = p.counts;
    for &i in &p.data_px {
        depth[i as usize] = b.depth_mm[i as usize];
        if let Some(v) = var.as_mut() {
            v[i as usize] = 0.0;
        }
    }
    apply_estimates(&p.targets, est, &mut flags, &mut counts, &mut depth, var.as_deref_mut());
    RestoredBox {
        width: p.width,
        height: p.height,
        depth_mm: depth,
        variance_mm2: var,
        flags,
        variogram: fit,
        median_mm: p.median_mm,
        no_depth: p.data_px.is_empty(),
        counts,
        method,
    }
}

/// [`finish`] of a box restored by the device chain, without a [`Prepared`]: one pass over the
/// crop classifies each pixel as [`prepare_with_median`] does (the device's median) and takes the
/// estimates `est` of the targets in row-major order; the same flags, counts and values. Errors
/// when the data and targets counted here are not the device's `n_points` and `n_targets`.
#[cfg(feature = "gpu")]
pub(crate) fn finish_classified(
    b: &BoxDepth,
    opts: &RestoreOptions,
    median_mm: f32,
    fit: Option<VariogramFit>,
    (n_points, n_targets): (usize, usize),
    est: &[(f64, f64, u8)],
) -> Result<RestoredBox> {
    let n = b.width as usize * b.height as usize;
    let (obs, reg) = (b.observed.as_raw(), b.region.as_raw());
    let mut depth = vec![f32::NAN; n];
    let mut var = fit.as_ref().map(|_| vec![f32::NAN; n]);
    let mut flags = vec![0u8; n];
    let mut counts = RestoreCounts::default();
    // Pass 1 without branches on the pixels (their pattern is random: branches would mispredict):
    // the class of each pixel, the data copied, the targets listed in row-major order.
    let mut targets = vec![0u32; n_targets + 1];
    let (mut n_data, mut n_tgt) = (0usize, 0usize);
    let band = opts.outlier_mm.unwrap_or(f32::INFINITY);
    for i in 0..n {
        let d = b.depth_mm[i];
        let (o, r) = (obs[i] != 0, reg[i] != 0);
        let valid = o & opts.valid_range.is_valid(d);
        let outlier = valid & ((d - median_mm).abs() > band);
        let data = valid & !outlier;
        counts.region_px += r as usize;
        counts.observed_px += o as usize;
        counts.outlier_px += outlier as usize;
        flags[i] = (OUTLIER * outlier as u8) | (OBSERVED * data as u8);
        depth[i] = if data { d } else { f32::NAN };
        if let Some(v) = var.as_mut() {
            v[i] = if data { 0.0 } else { f32::NAN };
        }
        n_data += data as usize;
        targets[n_tgt.min(n_targets)] = i as u32;
        n_tgt += (!data & r) as usize;
    }
    if n_data != n_points || n_tgt != n_targets || est.len() != n_tgt {
        return Err(Error::Gpu(format!(
            "the device found {n_points} data and {n_targets} target pixels, the host {n_data} and {n_tgt}"
        )));
    }
    // Pass 2: the targets' estimates.
    apply_estimates(&targets[..n_tgt], est, &mut flags, &mut counts, &mut depth, var.as_deref_mut());
    counts.valid_px = n_data;
    counts.target_px = n_tgt;
    Ok(RestoredBox {
        width: b.width,
        height: b.height,
        depth_mm: depth,
        variance_mm2: var,
        flags,
        variogram: fit,
        median_mm,
        no_depth: n_data == 0,
        counts,
        method: Method::Kriging,
    })
}

/// Kriges the targets of a prepared box on the CPU (f64), centred values.
pub(crate) fn krige_prepared_cpu(
    p: &Prepared,
    v: &Variogram,
    local: &LocalOptions,
    threads: usize,
) -> Vec<(f64, f64, u8)> {
    let c = p.centre();
    let zc: Vec<f64> = p.data_z.iter().map(|z| z - c).collect();
    let (w2, h2) = (p.width as usize, p.height as usize);
    let g = kriging::GammaTable::new(v, (w2 * w2 + h2 * h2).min(4096));
    let run = |targets: &[u32], out: &mut [(f64, f64, u8)]| krige_targets(p, &zc, c, &g, local, targets, out);
    let mut out = vec![(0.0, 0.0, 0u8); p.targets.len()];
    let threads = resolve_threads(threads).min(p.targets.len() / 512).max(1);
    if threads == 1 {
        run(&p.targets, &mut out);
    } else {
        // Each target is independent: the result does not depend on the split.
        let chunk = p.targets.len().div_ceil(threads);
        std::thread::scope(|s| {
            for (tg, o) in p.targets.chunks(chunk).zip(out.chunks_mut(chunk)) {
                s.spawn(move || run(tg, o));
            }
        });
    }
    out
}

/// Kriges `targets` into `out` (value + centre mm, variance mm², flags), a block at a time: the
/// neighbours of a block, then its solves.
fn krige_targets(
    p: &Prepared,
    zc: &[f64],
    c: f64,
    g: &kriging::GammaTable,
    local: &LocalOptions,
    targets: &[u32],
    out: &mut [(f64, f64, u8)],
) {
    const BLOCK: usize = 64;
    let mut ws = kriging::BatchWorkspace::default();
    let mut nbs = vec![Neighbours::default(); BLOCK];
    let mut est = [kriging::Estimate { value: 0.0, variance: 0.0, neighbours: 0, flags: 0 }; BLOCK];
    let mut hint = ScanHint::default();
    for (ts, os) in targets.chunks(BLOCK).zip(out.chunks_mut(BLOCK)) {
        for (&t, nb) in ts.iter().zip(nbs.iter_mut()) {
            p.knn_target_after(t, local.k, local.radius_px, nb, &mut hint);
        }
        kriging::krige_many(&p.grid, zc, &nbs[..ts.len()], g, &mut ws, &mut est[..ts.len()]);
        for (o, e) in os.iter_mut().zip(&est) {
            *o = (e.value + c, e.variance, e.flags);
        }
    }
}

pub(crate) use crate::par::resolve_threads;

/// Restores one box on the CPU with `opts.method` (the reference path; `opts.backend` is ignored).
pub fn restore_box_cpu(b: &BoxDepth, opts: &RestoreOptions) -> Result<RestoredBox> {
    restore_box_cpu_as(b, 0, opts)
}

/// [`restore_box_cpu`] for box `i` of a batch (errors name it).
pub(crate) fn restore_box_cpu_as(b: &BoxDepth, i: usize, opts: &RestoreOptions) -> Result<RestoredBox> {
    opts.check()?;
    check_box(b, i)?;
    Ok(restore_checked_cpu(b, opts))
}

fn restore_checked_cpu(b: &BoxDepth, opts: &RestoreOptions) -> RestoredBox {
    let p = prepare(b, opts);
    let local = LocalOptions { k: opts.k, radius_px: opts.radius_px };
    match opts.method {
        Method::Kriging => {
            let fit = box_variogram(&p, opts);
            let est = krige_prepared_cpu(&p, &fit.variogram, &local, opts.threads);
            finish(p, b, Method::Kriging, Some(fit), &est)
        }
        m => {
            let est = baselines::run(&p, m, &local, opts.idw_power);
            finish(p, b, m, None, &est)
        }
    }
}

/// Restores checked boxes on the CPU. Several boxes run on the threads at once, one box per thread
/// (largest first); a single box splits its targets over the threads. Each box's result is the
/// same either way.
fn restore_boxes_cpu(boxes: &[BoxDepth], opts: &RestoreOptions) -> Vec<RestoredBox> {
    if boxes.len() <= 1 {
        return boxes.iter().map(|b| restore_checked_cpu(b, opts)).collect();
    }
    let inner = RestoreOptions { threads: 1, ..opts.clone() };
    crate::par::map_by_cost(
        boxes.len(),
        opts.threads,
        |i| boxes[i].width as usize * boxes[i].height as usize,
        |i| restore_checked_cpu(&boxes[i], &inner),
    )
}

/// Whether [`restore_batch`] kriges on the GPU with these options (`Auto`: a hardware adapter
/// exists and k is at most 32, the GPU kernel's limit); baselines always run on the CPU.
pub fn runs_on_gpu(opts: &RestoreOptions) -> bool {
    #[cfg(feature = "gpu")]
    return opts.method == Method::Kriging
        && match opts.backend {
            Backend::Cpu => false,
            Backend::Gpu => true,
            Backend::Auto => opts.k <= chain_gpu::GPU_MAX_K && crate::gpu::GpuContext::shared_hardware().is_some(),
        };
    #[cfg(not(feature = "gpu"))]
    {
        let _ = opts;
        false
    }
}

/// Restores every box of a batch. Kriging runs on `opts.backend` (`Auto`: the GPU when an adapter
/// exists, else the CPU); the GPU path solves every system of every box in one submission (a
/// dispatch per window of neighbour lists and variogram model). Baselines
/// run on the CPU. Returns the boxes in order and the backend that ran.
pub fn restore_batch(boxes: &[BoxDepth], opts: &RestoreOptions) -> Result<(Vec<RestoredBox>, BackendUsed)> {
    opts.check()?;
    for (i, b) in boxes.iter().enumerate() {
        check_box(b, i)?;
    }
    #[cfg(feature = "gpu")]
    if runs_on_gpu(opts) {
        let ctx = crate::gpu::GpuContext::shared()?;
        let out = chain_gpu::restore_batch_gpu(ctx, boxes, opts)?;
        return Ok((out, BackendUsed::gpu(ctx.adapter_name())));
    }
    #[cfg(not(feature = "gpu"))]
    if opts.method == Method::Kriging {
        crate::backend::check_available(opts.backend)?;
    }
    Ok((restore_boxes_cpu(boxes, opts), BackendUsed::cpu()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn full(w: u32, h: u32) -> GrayImage {
        GrayImage::from_pixel(w, h, image::Luma([255]))
    }

    #[test]
    fn scan_hints_change_no_neighbour() {
        // Speckle, a wide hole and a strip without depth: every target's neighbours are the same
        // with the left neighbour's hint as without it.
        let (w, h) = (120u32, 90u32);
        let mut rng = crate::rng::SplitMix64(21);
        let d: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let hole = (x - 70.0).hypot(y - 40.0) < 26.0 || (20.0..23.0).contains(&x) || rng.next_f64() < 0.4;
                if hole { f32::NAN } else { 700.0 + (x * 0.05).sin() as f32 * 9.0 }
            })
            .collect();
        let m = full(w, h);
        let p = prepare(
            &BoxDepth { width: w, height: h, depth_mm: &d, observed: &m, region: &m },
            &RestoreOptions::default(),
        );
        let (mut a, mut b, mut hint) = (Neighbours::default(), Neighbours::default(), ScanHint::default());
        let mut hinted = 0;
        for &t in &p.targets {
            let skip = hint.prev == t.wrapping_sub(1) && hint.nearest_d2 > 4.0;
            hinted += skip as usize;
            p.knn_target_after(t, 16, None, &mut a, &mut hint);
            p.knn_target(t, 16, None, &mut b);
            assert_eq!((&a.idx[..a.len], &a.d2[..a.len]), (&b.idx[..b.len], &b.d2[..b.len]), "target {t}");
        }
        assert!(hinted > 500, "only {hinted} targets used a hint");
    }

    #[test]
    fn median_rules() {
        assert!(median(&mut []).is_nan());
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn bad_sizes_are_errors() {
        let m = full(4, 4);
        let d = vec![500.0f32; 15];
        let b = BoxDepth { width: 4, height: 4, depth_mm: &d, observed: &m, region: &m };
        assert!(restore_box_cpu(&b, &RestoreOptions::default()).is_err());
        let d = vec![500.0f32; 16];
        let small = full(3, 4);
        let b = BoxDepth { width: 4, height: 4, depth_mm: &d, observed: &small, region: &m };
        assert!(restore_box_cpu(&b, &RestoreOptions::default()).is_err());
        let b = BoxDepth { width: 4, height: 4, depth_mm: &d, observed: &m, region: &m };
        assert!(restore_box_cpu(&b, &RestoreOptions { k: 0, ..Default::default() }).is_err());
        assert!(restore_box_cpu(&b, &RestoreOptions { k: 65, ..Default::default() }).is_err());
    }
}
