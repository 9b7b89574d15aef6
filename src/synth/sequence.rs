//! Drive-by sequences with ground-truth identities: a camera sliding along a row (along +X, no
//! rotation) past fruit fixed in the world, deterministic by seed.
//!
//! Fruit stand at depths in [`SequenceConfig::depth_mm`] and are placed so that their discs in the
//! image never overlap in any frame (parallax included). Leaves hang in the world too: far ones behind
//! the fruit, and near ones 30..150 mm in front of some fruit, which slide across them by parallax and
//! hide them for a few frames. Fruit enter and leave the frame. The far canopy is rendered as at
//! infinity (it does not move). Each frame is one [`Scene`], rendered as [`super::generate`] renders
//! (same shading, depth holes and disparity noise), with the truth of the fruit listed in that frame.

use super::{Disc, Fruit, Leaf, Render, Scene, SceneConfig, depth_holes, disparity_normal, ground_truth, render};
use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceConfig {
    /// Seed: the same seed and configuration give the same frames, bit for bit.
    pub seed: u64,
    /// Frames.
    pub frames: usize,
    /// Fruit in the world.
    pub n_fruit: usize,
    /// Camera travel between frames along X, mm.
    pub step_mm: f64,
    /// Range of the fruit's depth Z (at the camera's line), mm.
    pub depth_mm: (f64, f64),
    /// Range of the fruit's d_x, mm.
    pub diameter_mm: (f64, f64),
    /// Share of the fruit with leaves hanging in front of them (0..1).
    pub occluded_share: f64,
    /// Far leaves per frame width of the row.
    pub leaves_per_view: usize,
    /// Share of each fruit's visible pixels whose depth is missing (0..1).
    pub missing_fraction: f64,
    /// Disparity noise σ_d, px.
    pub disparity_noise_px: f64,
    /// A fruit is listed in a frame's truth when at least this share of its whole silhouette shows
    /// (inside the frame and not behind leaves), 0..1.
    pub min_visible: f64,
    /// The camera (default ZED 2 at 1280x720).
    pub camera: CameraIntrinsics,
}

/// ZED 2's left camera at 1280x720 (half of [`crate::camera::ZED2_FHD`]).
pub const ZED2_HD: CameraIntrinsics =
    CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 640.0, cy_px: 360.0, width: 1280, height: 720 };

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig {
            seed: 1,
            frames: 36,
            n_fruit: 16,
            step_mm: 28.0,
            depth_mm: (380.0, 650.0),
            diameter_mm: (55.0, 85.0),
            occluded_share: 0.5,
            leaves_per_view: 40,
            missing_fraction: 0.3,
            disparity_noise_px: 0.05,
            min_visible: 0.3,
            camera: ZED2_HD,
        }
    }
}

/// One frame of a sequence: the scene (its `fruits` are the listed fruit) and each listed fruit's
/// identity (1-based, as in the MOT truth).
#[derive(Debug, Clone)]
pub struct SequenceFrame {
    /// The frame; `label` holds the index into `fruits` of listed fruit, -3 for the pixels of a
    /// fruit not listed (too little of it shows).
    pub scene: Scene,
    /// Identity of each of `scene.fruits`, 1..=n_fruit.
    pub ids: Vec<u64>,
}

impl SequenceFrame {
    /// MOT truth lines of this frame (`frame,id,x,y,w,h,1,1,1` with `frame` 1-based).
    pub fn mot_lines(&self, frame: usize) -> String {
        let mut s = String::new();
        for (f, id) in self.scene.fruits.iter().zip(&self.ids) {
            let b = f.box_px;
            s.push_str(&format!("{frame},{id},{:.2},{:.2},{:.2},{:.2},1,1,1\n", b.x, b.y, b.w, b.h));
        }
        s
    }
}

/// A sequence's world: fruit and leaves in the camera frame of frame 0 (mm); frame k's camera
/// stands `k step_mm` along X.
#[derive(Debug)]
pub struct Sequence {
    cfg: SequenceConfig,
    fruits: Vec<Fruit>,
    /// Leaves as in frame 0: their centre in mm (X, Y at depth z0) and their shape in px.
    leaves: Vec<(Leaf, [f64; 2])>,
    z_far: f64,
}

impl SequenceConfig {
    fn check(&self) -> Result<()> {
        self.camera.validate()?;
        let bad = |m: String| Err(Error::invalid(format!("sequence: {m}")));
        let ordered = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 > 0.0 && r.0 <= r.1;
        if !ordered(self.depth_mm) || !ordered(self.diameter_mm) {
            return bad(format!(
                "depth_mm {:?} and diameter_mm {:?} must be positive ranges",
                self.depth_mm, self.diameter_mm
            ));
        }
        if self.depth_mm.0 < 200.0 + self.diameter_mm.1 {
            return bad(format!("depth_mm {:?} must start at least 200 mm beyond the largest fruit", self.depth_mm));
        }
        if self.frames == 0 || !(self.step_mm.is_finite() && self.step_mm >= 0.0) {
            return bad("frames must be >= 1 and step_mm a finite number >= 0".into());
        }
        for (name, v) in [
            ("occluded_share", self.occluded_share),
            ("missing_fraction", self.missing_fraction),
            ("min_visible", self.min_visible),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} {v} must lie in 0..1"));
            }
        }
        if !(self.disparity_noise_px.is_finite() && self.disparity_noise_px >= 0.0) {
            return bad("disparity_noise_px must be a finite number >= 0".into());
        }
        Ok(())
    }

    fn scene_config(&self) -> SceneConfig {
        SceneConfig {
            seed: self.seed,
            n_fruit: self.n_fruit,
            missing_fraction: self.missing_fraction,
            disparity_noise_px: self.disparity_noise_px,
            camera: self.camera,
            ..Default::default()
        }
    }
}

/// The fruit's disc in frame `k`: centre and radius, px (a bound of its silhouette).
fn disc(cam: &CameraIntrinsics, f: &Fruit, cam_x: f64) -> Disc {
    let c = [f.c[0] - cam_x, f.c[1], f.c[2]];
    let [u, v] = cam.project(c);
    let r = f.r.iter().fold(0.0f64, |a, &b| a.max(b));
    (u, v, cam.fx_px.max(cam.fy_px) * r / (c[2] - r) * 1.1)
}

impl Sequence {
    /// Places the world of `cfg`. Errors on an impossible configuration (fruit that cannot be kept
    /// apart in every frame).
    pub fn new(cfg: &SequenceConfig) -> Result<Self> {
        cfg.check()?;
        let mut rng = SplitMix64::new(cfg.seed ^ 0x5EC0_E5CE);
        let fruits = place_fruits(cfg, &mut rng)?;
        let z_far = fruits.iter().map(|f| f.c[2] + f.r[2]).fold(600.0, f64::max);
        let leaves = place_leaves(cfg, &mut rng, &fruits, z_far);
        Ok(Sequence { cfg: cfg.clone(), fruits, leaves, z_far })
    }

    /// The configuration.
    pub fn config(&self) -> &SequenceConfig {
        &self.cfg
    }

    /// The true diameters (d_x, d_y, d_z) of fruit `id` (1-based), mm.
    pub fn diameters_mm(&self, id: u64) -> Option<[f64; 3]> {
        let k = usize::try_from(id).ok()?.checked_sub(1)?;
        self.fruits.get(k).map(|f| f.r.map(|r| 2.0 * r))
    }

    /// Renders frame `k` (0-based).
    pub fn render(&self, k: usize) -> Result<SequenceFrame> {
        if k >= self.cfg.frames {
            return Err(Error::invalid(format!("sequence: frame {k} of a {}-frame sequence", self.cfg.frames)));
        }
        let cfg = self.cfg.scene_config();
        let cam = cfg.camera;
        let cam_x = k as f64 * self.cfg.step_mm;
        let fruits: Vec<Fruit> =
            self.fruits.iter().map(|f| Fruit { c: [f.c[0] - cam_x, f.c[1], f.c[2]], ..f.clone() }).collect();
        let leaves: Vec<Leaf> = self
            .leaves
            .iter()
            .map(|(l, p)| {
                let [uc, vc] = cam.project([p[0] - cam_x, p[1], l.z0]);
                Leaf { uc, vc, ..l.clone() }
            })
            .collect();
        // The same canopy in every frame (the seed of its noise comes first), other holes and noise.
        let mut rng = SplitMix64::new(self.cfg.seed);
        let Render { zbuf, rgb, label, silhouettes } = render(&cfg, &mut rng, &fruits, &leaves, self.z_far);
        let mut rng = SplitMix64::new(self.cfg.seed ^ crate::rng::mix64(k as u64 + 1));
        let mut truths = ground_truth(&cam, &fruits, &silhouettes, &label);
        let missing = depth_holes(&cfg, &mut rng, &zbuf, &label, &mut truths);
        let sigma_k = cfg.disparity_noise_px / (cam.fx_px * super::BASELINE_MM);
        let depth_true_mm: Vec<f32> = zbuf.iter().map(|&z| z as f32).collect();
        let depth_mm = zbuf
            .iter()
            .zip(&missing)
            .map(|(&z, &m)| if m { f32::NAN } else { (z + disparity_normal(&mut rng) * z * z * sigma_k) as f32 })
            .collect();
        // Listed: enough of the whole silhouette shows (its full area from the ellipse's projection).
        let mut remap = vec![-3i16; fruits.len()];
        let (mut listed, mut ids) = (Vec::new(), Vec::new());
        for (i, f) in fruits.iter().enumerate() {
            let area = std::f64::consts::PI * cam.fx_px * cam.fy_px * f.r[0] * f.r[1] / (f.c[2] * f.c[2]);
            let shown = label.iter().filter(|&&l| l == i as i16).count() as f64;
            if silhouettes[i].4 > 0 && shown >= self.cfg.min_visible * area {
                remap[i] = listed.len() as i16;
                listed.push(truths[i].clone());
                ids.push(i as u64 + 1);
            }
        }
        let label = label.into_iter().map(|l| if l >= 0 { remap[l as usize] } else { l }).collect();
        let scene = Scene { rgb, depth_mm, depth_true_mm, label, camera: cam, fruits: listed };
        Ok(SequenceFrame { scene, ids })
    }
}

/// Fruit in the world (frame 0's camera frame) whose discs never overlap in any frame.
fn place_fruits(cfg: &SequenceConfig, rng: &mut SplitMix64) -> Result<Vec<Fruit>> {
    let cam = cfg.camera;
    let travel = cfg.step_mm * (cfg.frames - 1) as f64;
    let dz_model = crate::locate::DzModel::default();
    let mut fruits: Vec<Fruit> = Vec::new();
    let mut tries = 0;
    while fruits.len() < cfg.n_fruit {
        tries += 1;
        if tries > 20_000 {
            return Err(Error::invalid(format!(
                "sequence: cannot keep {} fruit apart over {} frames of {} mm",
                cfg.n_fruit, cfg.frames, cfg.step_mm
            )));
        }
        let z = rng.range(cfg.depth_mm.0, cfg.depth_mm.1);
        let dx = rng.range(cfg.diameter_mm.0, cfg.diameter_mm.1);
        let dy = dx * rng.range(0.94, 1.06);
        let dz = dz_model.dz_mm(dx, dy) + rng.range(-2.0, 2.0);
        let r = [dx / 2.0, dy / 2.0, dz / 2.0];
        // In view for part of the drive: X over the row the camera sees, Y inside the frame.
        let half_w = z * cam.width as f64 / (2.0 * cam.fx_px);
        let x = rng.range(-half_w * 0.6, travel + half_w * 0.6);
        let margin_v = cam.fy_px * r[1] / z + 12.0;
        let v = rng.range(margin_v, cam.height as f64 - margin_v);
        let y = (v - cam.cy_px) * z / cam.fy_px;
        let colour = [rng.range(225.0, 250.0), rng.range(105.0, 150.0), rng.range(5.0, 35.0)];
        let f = Fruit { c: [x, y, z], r, colour, tex_seed: rng.next_u64() };
        let apart = (0..cfg.frames).all(|k| {
            let (u0, v0, r0) = disc(&cam, &f, k as f64 * cfg.step_mm);
            fruits.iter().all(|g| {
                let (u1, v1, r1) = disc(&cam, g, k as f64 * cfg.step_mm);
                ((u1 - u0).powi(2) + (v1 - v0).powi(2)).sqrt() >= r0 + r1 + 12.0
            })
        });
        if apart {
            fruits.push(f);
        }
    }
    Ok(fruits)
}

/// Far leaves along the whole row, and near leaves in front of some fruit (placed to cover it at a
/// random frame, from which parallax slides them across). Each with its centre in mm at frame 0.
fn place_leaves(cfg: &SequenceConfig, rng: &mut SplitMix64, fruits: &[Fruit], z_far: f64) -> Vec<(Leaf, [f64; 2])> {
    let cam = cfg.camera;
    let travel = cfg.step_mm * (cfg.frames - 1) as f64;
    let leaf = |rng: &mut SplitMix64, z0: f64, len_mm: f64| {
        let half_len = 0.5 * cam.fx_px * len_mm / z0;
        let g = 0.15 * z0 / cam.fx_px;
        let shade = rng.range(0.6, 1.1);
        let colour = [rng.range(35.0, 80.0) * shade, rng.range(100.0, 165.0) * shade, rng.range(25.0, 65.0) * shade];
        Leaf {
            uc: 0.0,
            vc: 0.0,
            half_len,
            half_wid: half_len * rng.range(0.3, 0.45),
            angle: rng.range(0.0, std::f64::consts::PI),
            z0,
            gu: rng.range(-g, g),
            gv: rng.range(-g, g),
            colour,
            tex_seed: rng.next_u64(),
        }
    };
    let mut out = Vec::new();
    let z_mid = z_far + 800.0;
    let half_w = z_mid * cam.width as f64 / (2.0 * cam.fx_px);
    let views = (travel + 2.0 * half_w) / (2.0 * half_w);
    for _ in 0..(cfg.leaves_per_view as f64 * views).ceil() as usize {
        let z0 = rng.range(z_far + 150.0, z_far + 1400.0);
        let len = rng.range(70.0, 120.0);
        let l = leaf(rng, z0, len);
        let hw = z0 * cam.width as f64 / (2.0 * cam.fx_px);
        let x = rng.range(-hw, travel + hw);
        let y = rng.range(-0.5, 0.5) * z0 * cam.height as f64 / cam.fy_px;
        out.push((l, [x, y]));
    }
    for f in fruits {
        if rng.next_f64() >= cfg.occluded_share {
            continue;
        }
        // A leaf 30..150 mm in front, over the fruit's line of sight at a random camera position.
        let z0 = f.c[2] - f.r[2] - rng.range(30.0, 150.0);
        let cam_x = rng.range(0.0, travel);
        let len = rng.range(90.0, 150.0);
        let l = leaf(rng, z0, len);
        let off = [rng.range(-0.5, 0.5) * f.r[0], rng.range(-0.5, 0.5) * f.r[1]];
        // The point of the leaf plane on the ray from (cam_x, 0, 0) through the fruit centre.
        let s = z0 / f.c[2];
        let x = cam_x + (f.c[0] - cam_x) * s + off[0] * s;
        let y = f.c[1] * s + off[1] * s;
        out.push((l, [x, y]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SequenceConfig {
        let camera =
            CameraIntrinsics { fx_px: 265.0, fy_px: 265.0, cx_px: 160.0, cy_px: 120.0, width: 320, height: 240 };
        SequenceConfig { frames: 8, n_fruit: 4, leaves_per_view: 6, camera, ..Default::default() }
    }

    #[test]
    fn fruit_move_with_the_camera_and_keep_their_ids() {
        let seq = Sequence::new(&small()).unwrap();
        let a = seq.render(0).unwrap();
        let b = seq.render(1).unwrap();
        let again = seq.render(1).unwrap();
        assert_eq!(b.scene.rgb, again.scene.rgb);
        // A fruit listed in both frames moved left by about f * step / Z px.
        let mut moved = 0;
        for (i, id) in a.ids.iter().enumerate() {
            let Some(j) = b.ids.iter().position(|x| x == id) else { continue };
            let (fa, fb) = (&a.scene.fruits[i], &b.scene.fruits[j]);
            let expect = 265.0 * 28.0 / fa.centre_mm[2];
            assert!((fa.centre_mm[0] - fb.centre_mm[0] - 28.0).abs() < 1e-9);
            let [ua, ..] = fa.box_px.edges();
            let [ub, ..] = fb.box_px.edges();
            if ua > 1.0 && ub > 1.0 {
                assert!((ua - ub - expect).abs() < 3.0, "id {id}: {ua} -> {ub}, expected {expect}");
                moved += 1;
            }
        }
        assert!(moved >= 1, "no fruit seen whole in both frames");
        assert!(seq.render(8).is_err());
        assert!(Sequence::new(&SequenceConfig { n_fruit: 500, ..small() }).is_err());
    }
}
