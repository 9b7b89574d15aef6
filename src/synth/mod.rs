//! Synthetic orchard RGB-D frames with ground truth, deterministic by seed.
//!
//! A frame holds citrus-like ellipsoids (orange, with peel texture, Lambertian shading and a highlight)
//! among planar leaves, some of which hang in front of fruit and hide part of them, over a far, textured
//! canopy. Colour and depth are rendered by ray casting at the camera's intrinsics (ZED 2 1080p by
//! default), so the depth is exact before degradation. The depth then loses what a stereo camera loses:
//! bands along depth discontinuities (occlusion edges), speckle holes everywhere, and more holes on each
//! fruit until a chosen share of its visible pixels is missing; the rest gets disparity noise
//! (`σ_Z = Z² σ_d / (f B)`, baseline 120 mm).
//!
//! Ground truth per fruit: the ellipsoid's centre and diameters (mm), the box of its full silhouette
//! (px), and the visible surface point on the ray through the box-centre pixel with its distance (what
//! Algorithm 1 calls Q0 and d). The true d_z of each fruit is the paper's regression of its d_x and d_y
//! plus a uniform spread (`dz_spread_mm`), as real fruit scatter around that fit.

use crate::camera::{CameraIntrinsics, ZED2_FHD};
use crate::error::{Error, Result};
use crate::locate::DzModel;
use crate::rect::PixelBox;
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Stereo baseline used for the disparity noise model, mm (ZED 2).
pub const BASELINE_MM: f64 = 120.0;

use crate::rng::{SplitMix64, mix64};

pub mod orchard;
pub mod sequence;

/// A standard normal draw (Box–Muller on `u` itself, clamped away from 0): the form the scenes were
/// generated with, kept so that every seed gives the same depth noise as before.
pub(crate) fn disparity_normal(rng: &mut SplitMix64) -> f64 {
    let u1 = rng.next_f64().max(1e-300);
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Hash of a lattice point to [0, 1).
pub(crate) fn hash2(x: i64, y: i64, seed: u64) -> f64 {
    let h = mix64(seed ^ mix64((x as u64).wrapping_mul(0x1F1F_1F1F) ^ (y as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Smooth value noise in [0, 1) with features of about `scale` pixels.
pub(crate) fn value_noise(u: f64, v: f64, scale: f64, seed: u64) -> f64 {
    let (x, y) = (u / scale, v / scale);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (x0 as i64, y0 as i64);
    let a = hash2(i, j, seed) + (hash2(i + 1, j, seed) - hash2(i, j, seed)) * sx;
    let b = hash2(i, j + 1, seed) + (hash2(i + 1, j + 1, seed) - hash2(i, j + 1, seed)) * sx;
    a + (b - a) * sy
}

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneConfig {
    /// Seed: the same seed and configuration give the same scene, bit for bit.
    pub seed: u64,
    /// Number of fruit.
    pub n_fruit: usize,
    /// Range of the fruit's horizontal diameter in the image, px.
    pub diameter_px: (f64, f64),
    /// Range of the fruit's horizontal diameter d_x, mm (the distance follows from it and the pixel size).
    pub diameter_mm: (f64, f64),
    /// d_y / d_x ranges over `1 ± aspect_spread`.
    pub aspect_spread: f64,
    /// The true d_z is the paper's regression of d_x, d_y plus a uniform value in `± dz_spread_mm`.
    pub dz_spread_mm: f64,
    /// Share of each fruit's visible pixels whose depth is missing (at least; 0..1).
    pub missing_fraction: f64,
    /// Share of the fruit with a leaf hanging in front of them (0..1).
    pub occluded_share: f64,
    /// Number of leaves behind the fruit and at their sides.
    pub n_leaves: usize,
    /// Disparity noise σ_d, px (0 = exact depth where valid).
    pub disparity_noise_px: f64,
    /// Largest angle between the optical axis and the ray to a fruit centre, horizontally and vertically,
    /// degrees (None = anywhere in the frame). The paper's d_x = X_C - X_A shrinks off axis
    /// ([`crate::locate::DiameterMode`]), so experiments on it may want fruit near the axis.
    pub max_off_axis_deg: Option<f64>,
    /// The camera; the frame has its size.
    pub camera: CameraIntrinsics,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            seed: 1,
            n_fruit: 8,
            diameter_px: (80.0, 160.0),
            diameter_mm: (55.0, 85.0),
            aspect_spread: 0.06,
            dz_spread_mm: 2.0,
            missing_fraction: 0.4,
            occluded_share: 0.5,
            n_leaves: 70,
            disparity_noise_px: 0.05,
            max_off_axis_deg: None,
            camera: ZED2_FHD,
        }
    }
}

/// The ground truth of one fruit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FruitTruth {
    /// Centre of the ellipsoid (X, Y, Z), mm, camera frame.
    pub centre_mm: [f64; 3],
    /// Diameters along X, Y, Z (d_x, d_y, d_z), mm.
    pub diameters_mm: [f64; 3],
    /// Bounding box of the fruit's whole silhouette (occluded parts included), pixel-edge coordinates.
    pub box_px: PixelBox,
    /// The fruit surface on the ray through the box-centre pixel (Algorithm 1's Q0), mm.
    pub surface_mm: [f64; 3],
    /// |surface_mm|, Algorithm 1's d, mm.
    pub distance_mm: f64,
    /// Share of the silhouette not hidden by leaves (0..1).
    pub visible_fraction: f64,
    /// Share of the visible pixels whose depth is missing (0..1).
    pub depth_missing_fraction: f64,
}

/// A synthetic RGB-D frame and its ground truth.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Colour image, camera size.
    pub rgb: RgbImage,
    /// Degraded depth, row-major, mm; NaN = missing.
    pub depth_mm: Vec<f32>,
    /// Exact depth before degradation, row-major, mm (every pixel valid).
    pub depth_true_mm: Vec<f32>,
    /// Object of each pixel: fruit index (0..n_fruit), -1 background, -2 leaf.
    pub label: Vec<i16>,
    /// The camera.
    pub camera: CameraIntrinsics,
    /// One entry per fruit, in the order of `label`.
    pub fruits: Vec<FruitTruth>,
}

#[derive(Debug, Clone)]
struct Fruit {
    c: [f64; 3],
    r: [f64; 3],
    colour: [f64; 3],
    tex_seed: u64,
}

impl Fruit {
    /// Depth Z (mm) where the ray through pixel (u, v) enters the ellipsoid, if it does.
    fn hit(&self, cam: &CameraIntrinsics, u: f64, v: f64) -> Option<f64> {
        let d = [(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, 1.0];
        let (mut a, mut b, mut c) = (0.0, 0.0, -1.0);
        for ((di, ci), ri) in d.iter().zip(&self.c).zip(&self.r) {
            let inv = 1.0 / (ri * ri);
            a += di * di * inv;
            b += -2.0 * di * ci * inv;
            c += ci * ci * inv;
        }
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / (2.0 * a);
        (t > 0.0).then_some(t)
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Leaf {
    pub(crate) uc: f64,
    pub(crate) vc: f64,
    pub(crate) half_len: f64,
    pub(crate) half_wid: f64,
    pub(crate) angle: f64,
    pub(crate) z0: f64,
    pub(crate) gu: f64,
    pub(crate) gv: f64,
    pub(crate) colour: [f64; 3],
    pub(crate) tex_seed: u64,
}

impl Leaf {
    /// `(Z mm, across-leaf coordinate in -1..1)` at pixel (u, v) if the leaf covers it.
    pub(crate) fn hit(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let (du, dv) = (u - self.uc, v - self.vc);
        let (s, c) = self.angle.sin_cos();
        let a = (du * c + dv * s) / self.half_len;
        let t = (-du * s + dv * c) / self.half_wid;
        if a.abs() > 1.0 {
            return None;
        }
        let w = 1.0 - a * a;
        (t.abs() <= w).then(|| (self.z0 + self.gu * du + self.gv * dv, t / w.max(1e-6)))
    }
    pub(crate) fn bbox(&self, w: u32, h: u32) -> (u32, u32, u32, u32) {
        let r = self.half_len.max(self.half_wid) + 1.0;
        clip_box(self.uc - r, self.vc - r, self.uc + r, self.vc + r, w, h)
    }
}

/// Draws leaf `l` through the z-buffer: its pixels get its depth, its shaded colour and label -2.
pub(crate) fn draw_leaf(l: &Leaf, zbuf: &mut [f64], rgb: &mut RgbImage, label: &mut [i16]) {
    let (w, h) = rgb.dimensions();
    let (x0, y0, x1, y1) = l.bbox(w, h);
    for y in y0..y1 {
        for x in x0..x1 {
            let Some((z, t)) = l.hit(x as f64, y as f64) else {
                continue;
            };
            let i = (y * w + x) as usize;
            if z <= 0.0 || z >= zbuf[i] {
                continue;
            }
            zbuf[i] = z;
            label[i] = -2;
            let tex = 0.9 + 0.2 * value_noise(x as f64, y as f64, 3.0, l.tex_seed);
            let k = (1.0 - 0.3 * t.abs()) * tex * if t.abs() < 0.05 { 1.25 } else { 1.0 };
            rgb.put_pixel(x, y, Rgb(l.colour.map(|c| (c * k).clamp(0.0, 255.0) as u8)));
        }
    }
}

/// The frame pixels (clipped [`clip_box`]) that can hold the image of a body within `radius_mm` of
/// `centre_mm`: the bounds of the eight projected corners of the cube around that ball, which hold its
/// image (perspective keeps convex hulls). A disc of f·r/Z around the projected centre does not: off the
/// axis the image stretches outwards, by 1/cos² of the angle (1.6 at 38°).
pub(crate) fn ball_box(cam: &CameraIntrinsics, centre_mm: [f64; 3], radius_mm: f64) -> (u32, u32, u32, u32) {
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for k in 0..8 {
        let s = |b: usize| if k >> b & 1 == 1 { radius_mm } else { -radius_mm };
        let c = centre_mm;
        let uv = cam.project([c[0] + s(0), c[1] + s(1), (c[2] + s(2)).max(1.0)]);
        for a in 0..2 {
            lo[a] = lo[a].min(uv[a]);
            hi[a] = hi[a].max(uv[a]);
        }
    }
    clip_box(lo[0] - 1.0, lo[1] - 1.0, hi[0] + 1.0, hi[1] + 1.0, cam.width, cam.height)
}

pub(crate) fn clip_box(x0: f64, y0: f64, x1: f64, y1: f64, w: u32, h: u32) -> (u32, u32, u32, u32) {
    let cl = |v: f64, m: u32| v.floor().clamp(0.0, m as f64) as u32;
    (cl(x0, w), cl(y0, h), cl(x1 + 1.0, w), cl(y1 + 1.0, h))
}

impl SceneConfig {
    fn check(&self) -> Result<()> {
        self.camera.validate()?;
        let bad = |m: String| Err(Error::invalid(format!("scene: {m}")));
        let ordered = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 > 0.0 && r.0 <= r.1;
        if !ordered(self.diameter_px) {
            return bad(format!("diameter_px {:?} is not a positive range", self.diameter_px));
        }
        if !ordered(self.diameter_mm) {
            return bad(format!("diameter_mm {:?} is not a positive range", self.diameter_mm));
        }
        if !(0.0..=1.0).contains(&self.missing_fraction) || !(0.0..=1.0).contains(&self.occluded_share) {
            return bad("missing_fraction and occluded_share must lie in 0..1".into());
        }
        if self.max_off_axis_deg.is_some_and(|d| !(d > 0.0 && d < 90.0)) {
            return bad(format!("max_off_axis_deg {:?} must lie in (0, 90)", self.max_off_axis_deg));
        }
        if !(0.0..0.5).contains(&self.aspect_spread)
            || self.dz_spread_mm.is_nan()
            || self.dz_spread_mm < 0.0
            || self.disparity_noise_px.is_nan()
            || self.disparity_noise_px < 0.0
        {
            return bad("aspect_spread must be in 0..0.5, dz_spread_mm and disparity_noise_px non-negative".into());
        }
        let side = self.diameter_px.1 + 40.0;
        if side > self.camera.width.min(self.camera.height) as f64 {
            return bad(format!(
                "fruit of {} px do not fit a {}x{} frame",
                self.diameter_px.1, self.camera.width, self.camera.height
            ));
        }
        Ok(())
    }
}

/// Generates a scene. Errors on an impossible configuration (e.g. more fruit than fit without overlap).
pub fn generate(cfg: &SceneConfig) -> Result<Scene> {
    cfg.check()?;
    let cam = cfg.camera;
    let (w, h) = (cam.width, cam.height);
    // One generator through every phase, in this order: a seed gives the same scene every time.
    let mut rng = SplitMix64::new(cfg.seed);
    let (fruits, discs) = place_fruits(cfg, &mut rng)?;
    let z_far = fruits.iter().map(|f| f.c[2] + f.r[2]).fold(600.0, f64::max);
    let leaves = place_leaves(cfg, &mut rng, &fruits, &discs, z_far);
    let n = (w * h) as usize;
    let Render { zbuf, rgb, label, silhouettes } = render(cfg, &mut rng, &fruits, &leaves, z_far);
    let mut truths = ground_truth(&cam, &fruits, &silhouettes, &label);
    let depth_true_mm: Vec<f32> = zbuf.iter().map(|&z| z as f32).collect();
    let missing = depth_holes(cfg, &mut rng, &zbuf, &label, &mut truths);
    let sigma_k = cfg.disparity_noise_px / (cam.fx_px * BASELINE_MM);
    let depth_mm = (0..n)
        .map(|i| {
            if missing[i] {
                f32::NAN
            } else {
                let z = zbuf[i];
                (z + disparity_normal(&mut rng) * z * z * sigma_k) as f32
            }
        })
        .collect();
    Ok(Scene { rgb, depth_mm, depth_true_mm, label, camera: cam, fruits: truths })
}

/// A fruit's disc in the image: centre (u, v) and radius, px.
type Disc = (f64, f64, f64);

/// Phase 1 of [`generate`]: fruit ellipsoids whose discs in the image do not overlap, so that each
/// has its own detector box; with their discs (u, v, radius px).
fn place_fruits(cfg: &SceneConfig, rng: &mut SplitMix64) -> Result<(Vec<Fruit>, Vec<Disc>)> {
    let cam = cfg.camera;
    let (w, h) = (cam.width, cam.height);
    let dz_model = DzModel::default();
    let mut fruits: Vec<Fruit> = Vec::new();
    let mut discs: Vec<(f64, f64, f64)> = Vec::new(); // (u, v, radius px)
    let mut tries = 0;
    while fruits.len() < cfg.n_fruit {
        tries += 1;
        if tries > 20_000 {
            return Err(Error::invalid(format!(
                "scene: cannot place {} fruit of {:?} px without overlap in {w}x{h}",
                cfg.n_fruit, cfg.diameter_px
            )));
        }
        let d_px = rng.range(cfg.diameter_px.0, cfg.diameter_px.1);
        let dx = rng.range(cfg.diameter_mm.0, cfg.diameter_mm.1);
        let dy = dx * rng.range(1.0 - cfg.aspect_spread, 1.0 + cfg.aspect_spread);
        let dz = dz_model.dz_mm(dx, dy) + rng.range(-cfg.dz_spread_mm, cfg.dz_spread_mm);
        let rad = 0.5 * d_px * dy.max(dx) / dx;
        let margin = rad + 12.0;
        let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (margin, w as f64 - margin, margin, h as f64 - margin);
        if let Some(deg) = cfg.max_off_axis_deg {
            let t = deg.to_radians().tan();
            (u_lo, u_hi) = (u_lo.max(cam.cx_px - t * cam.fx_px), u_hi.min(cam.cx_px + t * cam.fx_px));
            (v_lo, v_hi) = (v_lo.max(cam.cy_px - t * cam.fy_px), v_hi.min(cam.cy_px + t * cam.fy_px));
        }
        if u_lo > u_hi || v_lo > v_hi {
            continue;
        }
        let uc = rng.range(u_lo, u_hi);
        let vc = rng.range(v_lo, v_hi);
        if discs.iter().any(|&(u, v, r)| ((u - uc).powi(2) + (v - vc).powi(2)).sqrt() < r + rad + 16.0) {
            continue;
        }
        let z = cam.fx_px * dx / d_px;
        let c = [(uc - cam.cx_px) * z / cam.fx_px, (vc - cam.cy_px) * z / cam.fy_px, z];
        let colour = [rng.range(225.0, 250.0), rng.range(105.0, 150.0), rng.range(5.0, 35.0)];
        fruits.push(Fruit { c, r: [dx / 2.0, dy / 2.0, dz / 2.0], colour, tex_seed: rng.next_u64() });
        discs.push((uc, vc, rad));
    }
    Ok((fruits, discs))
}

/// Phase 2: far leaves behind every fruit, and leaves in front of some fruit, covering one side.
fn place_leaves(cfg: &SceneConfig, rng: &mut SplitMix64, fruits: &[Fruit], discs: &[Disc], z_far: f64) -> Vec<Leaf> {
    let cam = cfg.camera;
    let (w, h) = (cam.width, cam.height);
    let mut leaves: Vec<Leaf> = Vec::new();
    let leaf = |rng: &mut SplitMix64, uc: f64, vc: f64, z0: f64, angle: f64| {
        let len_mm = rng.range(70.0, 120.0);
        let half_len = 0.5 * cam.fx_px * len_mm / z0;
        let half_wid = half_len * rng.range(0.28, 0.42);
        let g = 0.15 * z0 / cam.fx_px; // gentle tilt: up to ~0.15 mm of depth per mm across
        let shade = rng.range(0.6, 1.1);
        let colour = [rng.range(35.0, 80.0) * shade, rng.range(100.0, 165.0) * shade, rng.range(25.0, 65.0) * shade];
        Leaf {
            uc,
            vc,
            half_len,
            half_wid,
            angle,
            z0,
            gu: rng.range(-g, g),
            gv: rng.range(-g, g),
            colour,
            tex_seed: rng.next_u64(),
        }
    };
    // Far leaves behind every fruit.
    for _ in 0..cfg.n_leaves {
        let (uc, vc) = (rng.range(0.0, w as f64), rng.range(0.0, h as f64));
        let z0 = rng.range(z_far + 150.0, z_far + 1400.0);
        let a = rng.range(0.0, std::f64::consts::PI);
        leaves.push(leaf(rng, uc, vc, z0, a));
    }
    // Leaves in front of some fruit, covering one side of each.
    for (i, f) in fruits.iter().enumerate() {
        if rng.next_f64() >= cfg.occluded_share {
            continue;
        }
        let (uc, vc, rad) = discs[i];
        let dir = rng.range(0.0, std::f64::consts::TAU);
        let z0 = f.c[2] - f.r[2] - rng.range(30.0, 150.0);
        let angle = dir + std::f64::consts::FRAC_PI_2 + rng.range(-0.5, 0.5);
        let mut l = leaf(rng, 0.0, 0.0, z0, angle);
        // The leaf's edge reaches 15..35% of the fruit's diameter into the disc.
        let reach = rad * (1.0 - rng.range(0.3, 0.7));
        let off = reach + l.half_wid;
        l.uc = uc + off * dir.cos();
        l.vc = vc + off * dir.sin();
        leaves.push(l);
    }

    leaves
}

/// What [`render`] draws: depth (z-buffer, mm), colour, the object of each pixel (fruit index, -1
/// background, -2 leaf) and each fruit's silhouette box and pixel count.
struct Render {
    zbuf: Vec<f64>,
    rgb: RgbImage,
    label: Vec<i16>,
    silhouettes: Vec<(u32, u32, u32, u32, usize)>,
}

/// Phase 3: the background canopy, then every leaf and fruit through a z-buffer.
fn render(cfg: &SceneConfig, rng: &mut SplitMix64, fruits: &[Fruit], leaves: &[Leaf], z_far: f64) -> Render {
    let cam = cfg.camera;
    let (w, h) = (cam.width, cam.height);
    let n = (w * h) as usize;
    let mut zbuf = vec![0f64; n];
    let mut rgb = RgbImage::new(w, h);
    let mut label = vec![-1i16; n];
    let bg_seed = rng.next_u64();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64, y as f64);
            let low = value_noise(u, v, 180.0, bg_seed);
            let fine = value_noise(u, v, 6.0, bg_seed ^ 1);
            zbuf[(y * w + x) as usize] = z_far + 1500.0 + 1500.0 * low;
            let k = 0.35 + 0.35 * low + 0.15 * fine;
            rgb.put_pixel(x, y, Rgb([(70.0 * k) as u8, (95.0 * k) as u8, (55.0 * k) as u8]));
        }
    }
    for l in leaves {
        draw_leaf(l, &mut zbuf, &mut rgb, &mut label);
    }
    let light = normalize([-0.35, -0.55, -0.75]);
    let mut silhouettes = vec![(u32::MAX, u32::MAX, 0u32, 0u32, 0usize); fruits.len()];
    for (fi, f) in fruits.iter().enumerate() {
        let (x0, y0, x1, y1) = ball_box(&cam, f.c, f.r.iter().fold(0.0, |a, &b| a.max(b)));
        for y in y0..y1 {
            for x in x0..x1 {
                let (u, v) = (x as f64, y as f64);
                let Some(z) = f.hit(&cam, u, v) else { continue };
                let s = &mut silhouettes[fi];
                *s = (s.0.min(x), s.1.min(y), s.2.max(x), s.3.max(y), s.4 + 1);
                let i = (y * w + x) as usize;
                if z >= zbuf[i] {
                    continue;
                }
                zbuf[i] = z;
                label[i] = fi as i16;
                let p = cam.back_project(u, v, z);
                let nrm = normalize([0, 1, 2].map(|k| (p[k] - f.c[k]) / (f.r[k] * f.r[k])));
                let view = normalize(p.map(|c| -c));
                let half = normalize([0, 1, 2].map(|k| light[k] + view[k]));
                let lam = dot(nrm, light).max(0.0);
                let spec = 0.22 * dot(nrm, half).max(0.0).powi(40);
                // Peel texture fixed to the surface: noise of the surface point, a few mm across.
                let tex = 0.93 + 0.14 * value_noise(p[0] - f.c[0] + 500.0, p[1] - f.c[1] + 500.0, 1.6, f.tex_seed);
                // Orchard light is mostly diffuse sky: a strong ambient term, a weaker sun.
                let k = (0.62 + 0.38 * lam) * tex;
                let px = f.colour.map(|c| (c * k + 255.0 * spec).clamp(0.0, 255.0) as u8);
                rgb.put_pixel(x, y, Rgb(px));
            }
        }
    }

    Render { zbuf, rgb, label, silhouettes }
}

/// Phase 4: each fruit's truth (box, diameters, surface point, distance, visible share).
fn ground_truth(
    cam: &CameraIntrinsics,
    fruits: &[Fruit],
    silhouettes: &[(u32, u32, u32, u32, usize)],
    label: &[i16],
) -> Vec<FruitTruth> {
    let cam = *cam;
    let mut truths = Vec::with_capacity(fruits.len());
    for (fi, f) in fruits.iter().enumerate() {
        let (sx0, sy0, sx1, sy1, count) = silhouettes[fi];
        let box_px = PixelBox::from_edges(sx0 as f32, sy0 as f32, sx1 as f32 + 1.0, sy1 as f32 + 1.0);
        let (cu, cv) = box_px.centre_pixel();
        let z = f.hit(&cam, cu as f64, cv as f64).unwrap_or(f.c[2] - f.r[2]);
        let surface = cam.back_project(cu as f64, cv as f64, z);
        let visible = label.iter().filter(|&&l| l == fi as i16).count();
        truths.push(FruitTruth {
            centre_mm: f.c,
            diameters_mm: f.r.map(|r| 2.0 * r),
            box_px,
            surface_mm: surface,
            distance_mm: dot(surface, surface).sqrt(),
            visible_fraction: visible as f64 / count.max(1) as f64,
            depth_missing_fraction: 0.0,
        });
    }

    truths
}

/// Phase 5: where the stereo camera loses depth: bands along occlusion edges, speckle, and more
/// holes on each fruit until its share of missing depth is reached (recorded in its truth).
fn depth_holes(
    cfg: &SceneConfig,
    rng: &mut SplitMix64,
    zbuf: &[f64],
    label: &[i16],
    truths: &mut [FruitTruth],
) -> Vec<bool> {
    let (w, h) = (cfg.camera.width, cfg.camera.height);
    let n = (w * h) as usize;
    let mut missing = vec![false; n];
    // Occlusion edges: a band of 2..6 px (per side of the edge, by the nearer object) where the depth jumps.
    let jump = |a: f64, b: f64| (a - b).abs() > 40.0;
    let mut edges = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            if (x + 1 < w && jump(zbuf[i], zbuf[i + 1])) || (y + 1 < h && jump(zbuf[i], zbuf[i + w as usize])) {
                edges.push((x, y));
            }
        }
    }
    let band_seed = rng.next_u64();
    for &(x, y) in &edges {
        let r = 2 + (hash2(x as i64 / 24, y as i64 / 24, band_seed) * 5.0) as i64;
        punch_disc(&mut missing, w, h, x as f64, y as f64, r as f64);
    }
    // Speckle everywhere: about 4% of the frame in small blobs.
    let blobs = (n as f64 * 0.04 / (std::f64::consts::PI * 9.0)) as usize;
    for _ in 0..blobs {
        let (u, v) = (rng.range(0.0, w as f64), rng.range(0.0, h as f64));
        let r = rng.range(1.0, 5.0);
        punch_disc(&mut missing, w, h, u, v, r);
    }
    // Per fruit: more blobs until the requested share of its visible pixels is missing.
    for (fi, t) in truths.iter_mut().enumerate() {
        let pix: Vec<usize> = (0..n).filter(|&i| label[i] == fi as i16).collect();
        if pix.is_empty() {
            continue;
        }
        let target = (cfg.missing_fraction * pix.len() as f64).ceil() as usize;
        let rmax = (t.box_px.w as f64 / 10.0).max(3.0);
        let mut lost = pix.iter().filter(|&&i| missing[i]).count();
        let mut guard = 0;
        while lost < target && guard < 100_000 {
            guard += 1;
            // A modulo draw, not `below`: the scenes of every seed stay as they were generated.
            let i = pix[(rng.next_u64() % pix.len() as u64) as usize];
            let r = rng.range(2.0, rmax);
            punch_disc(&mut missing, w, h, (i as u32 % w) as f64, (i as u32 / w) as f64, r);
            lost = pix.iter().filter(|&&i| missing[i]).count();
        }
        t.depth_missing_fraction = lost as f64 / pix.len() as f64;
    }
    missing
}

pub(crate) fn punch_disc(missing: &mut [bool], w: u32, h: u32, u: f64, v: f64, r: f64) {
    let (x0, y0, x1, y1) = clip_box(u - r, v - r, u + r, v + r, w, h);
    for y in y0..y1 {
        for x in x0..x1 {
            if (x as f64 - u).powi(2) + (y as f64 - v).powi(2) <= r * r {
                missing[(y * w + x) as usize] = true;
            }
        }
    }
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    a.map(|c| c / n)
}

/// Header of the truth CSV ([`Scene::truth_csv`]); `citrus-loc eval locate` reads these names.
pub const TRUTH_CSV_HEADER: &str = "frame,fruit,box_x0,box_y0,box_x1,box_y1,centre_x_mm,centre_y_mm,centre_z_mm,\
dx_mm,dy_mm,dz_mm,surface_x_mm,surface_y_mm,surface_z_mm,distance_mm,visible_fraction,depth_missing_fraction";

/// The paths [`Scene::write_to_dir`] wrote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScenePaths {
    /// RGB PNG.
    pub rgb: PathBuf,
    /// Depth PNG, u16 mm, 0 = missing.
    pub depth: PathBuf,
    /// Camera JSON.
    pub camera: PathBuf,
    /// Truth CSV.
    pub truth: PathBuf,
}

impl Scene {
    /// The depth as u16 millimetres (rounded; 0 = missing, values above 65534 mm clamp to 65534).
    pub fn depth_u16(&self) -> Vec<u16> {
        self.depth_mm
            .iter()
            .map(|&z| if z.is_finite() && z > 0.0 { z.round().clamp(1.0, 65534.0) as u16 } else { 0 })
            .collect()
    }

    /// The true boxes as detections (score 1, class 0): the chain fed as if by a perfect detector.
    pub fn truth_detections(&self) -> Vec<crate::detect::Detection> {
        self.fruits
            .iter()
            .map(|f| crate::detect::Detection { bbox: f.box_px, score: 1.0, class_id: 0, class_name: None })
            .collect()
    }

    /// The ground truth as CSV text ([`TRUTH_CSV_HEADER`] and one row per fruit), `frame` in its first column.
    pub fn truth_csv(&self, frame: &str) -> String {
        let mut s = String::from(TRUTH_CSV_HEADER);
        s.push('\n');
        for (i, f) in self.fruits.iter().enumerate() {
            let [x0, y0, x1, y1] = f.box_px.edges();
            let vals = [
                x0,
                y0,
                x1,
                y1,
                f.centre_mm[0],
                f.centre_mm[1],
                f.centre_mm[2],
                f.diameters_mm[0],
                f.diameters_mm[1],
                f.diameters_mm[2],
                f.surface_mm[0],
                f.surface_mm[1],
                f.surface_mm[2],
                f.distance_mm,
                f.visible_fraction,
                f.depth_missing_fraction,
            ];
            let cols: Vec<String> = vals.iter().map(|v| format!("{v:.4}")).collect();
            s.push_str(&format!("{frame},{i},{}\n", cols.join(",")));
        }
        s
    }

    /// Writes the scene as files: `dir/rgb/<stem>.png`, `dir/depth/<stem>.png` (u16 mm, 0 = missing),
    /// `dir/camera.json` and `dir/truth/<stem>.csv`.
    pub fn write_to_dir(&self, dir: &Path, stem: &str) -> Result<ScenePaths> {
        let paths = ScenePaths {
            rgb: dir.join("rgb").join(format!("{stem}.png")),
            depth: dir.join("depth").join(format!("{stem}.png")),
            camera: dir.join("camera.json"),
            truth: dir.join("truth").join(format!("{stem}.csv")),
        };
        self.write_files(&paths, stem)?;
        Ok(paths)
    }

    /// Writes the scene to the given paths (folders are created; every file atomically).
    pub fn write_files(&self, paths: &ScenePaths, frame: &str) -> Result<()> {
        crate::image_io::save_rgb_png(&paths.rgb, &self.rgb)?;
        crate::restore::depth_io::write_png_u16(&paths.depth, self.camera.width, self.camera.height, self.depth_u16())?;
        self.camera.save_json(&paths.camera)?;
        crate::files::write_atomic(&paths.truth, self.truth_csv(frame).as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SceneConfig {
        let camera =
            CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
        SceneConfig { n_fruit: 3, diameter_px: (60.0, 90.0), n_leaves: 10, camera, ..Default::default() }
    }

    #[test]
    fn the_render_box_holds_an_off_axis_ball() {
        let cam = ZED2_FHD;
        // 38° off the axis, near the left edge of the frame: the image stretches outwards by 1.6.
        let (c, r) = ([-880.0, -25.0, 1100.0], 41.0);
        let (x0, y0, x1, y1) = ball_box(&cam, c, r);
        let pu = cam.project(c)[0];
        let disc = cam.fx_px * r / (c[2] - r) + 2.0;
        let mut beyond_disc = 0;
        for i in 0..=48 {
            for j in 0..96 {
                let (th, ph) = (std::f64::consts::PI * i as f64 / 48.0, std::f64::consts::TAU * j as f64 / 96.0);
                let p = [c[0] + r * th.sin() * ph.cos(), c[1] + r * th.sin() * ph.sin(), c[2] + r * th.cos()];
                let [u, v] = cam.project(p);
                assert!(u >= x0 as f64 && u < x1 as f64 && v >= y0 as f64 && v < y1 as f64, "{u} {v}");
                beyond_disc += ((u - pu).abs() > disc) as usize;
            }
        }
        // The disc around the projected centre that the render box replaced cuts this image.
        assert!(beyond_disc > 0);
    }

    #[test]
    fn same_seed_same_scene_other_seed_other_scene() {
        let a = generate(&small()).unwrap();
        let b = generate(&small()).unwrap();
        assert_eq!(a.rgb, b.rgb);
        assert!(a.depth_mm.iter().zip(&b.depth_mm).all(|(x, y)| x.to_bits() == y.to_bits()));
        let c = generate(&SceneConfig { seed: 2, ..small() }).unwrap();
        assert_ne!(a.rgb, c.rgb);
    }

    #[test]
    fn truth_is_consistent_with_the_render() {
        let cfg = small();
        let s = generate(&cfg).unwrap();
        assert_eq!(s.fruits.len(), 3);
        for (i, f) in s.fruits.iter().enumerate() {
            let wpx = f.box_px.w as f64;
            assert!(wpx > 55.0 && wpx < 100.0, "fruit {i}: {wpx} px");
            // The projected width of the ellipsoid at its centre depth is about its pixel width.
            let expect = cfg.camera.fx_px * f.diameters_mm[0] / f.centre_mm[2];
            assert!((wpx - expect).abs() < 0.08 * expect + 2.0, "fruit {i}: {wpx} vs {expect}");
            // The surface point lies in front of the centre by at most the Z radius.
            let dz = f.centre_mm[2] - f.surface_mm[2];
            assert!(dz > 0.0 && dz <= f.diameters_mm[2] / 2.0 + 1e-6, "fruit {i}: {dz}");
            assert!(f.depth_missing_fraction >= cfg.missing_fraction - 1e-9, "{}", f.depth_missing_fraction);
            assert!(f.visible_fraction > 0.3 && f.visible_fraction <= 1.0);
            // The true depth at a visible fruit pixel is the ellipsoid's.
            let idx = s.label.iter().position(|&l| l == i as i16).unwrap();
            let z = s.depth_true_mm[idx] as f64;
            assert!((z - f.centre_mm[2]).abs() <= f.diameters_mm[2] / 2.0 + 1.0);
        }
        // Fruit pixels are orange: red well above blue.
        let idx = s.label.iter().position(|&l| l == 0).unwrap();
        let p = s.rgb.as_raw();
        assert!(p[3 * idx] as i32 - p[3 * idx + 2] as i32 > 60);
    }

    #[test]
    fn impossible_layout_is_an_error() {
        let cfg = SceneConfig { n_fruit: 200, ..small() };
        assert!(generate(&cfg).unwrap_err().to_string().contains("cannot place"));
        let cfg = SceneConfig { missing_fraction: 1.5, ..small() };
        assert!(generate(&cfg).is_err());
    }
}
