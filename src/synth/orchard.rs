//! Hard orchard scenes: what the easy generator ([`super::generate`]) leaves out, each behind a switch
//! of its own ([`Conditions`]) so that results can be reported per condition.
//!
//! - `clusters`: fruit hang in clusters of 2 to 5 that touch in 3D and overlap in the image (a member
//!   may sit up to 50° behind or before its neighbour, so that one hides part of the other).
//! - `tilt`: each fruit is turned about a random axis by up to 25°, so its axes are not the camera's.
//! - `shape`: the surface is not an ellipsoid: lobes of ±4% of the radius and a flattened stem and
//!   blossom end (up to 8%).
//! - `shadows`: leaf shadows (soft-edged, 35 to 55% darker) over fruit and foliage.
//! - `highlights`: glossy peel with a saturated specular spot.
//! - `zed_depth`: ZED-like depth: disparity noise growing as Z² (per pixel and correlated over ~12 px),
//!   flying pixels along depth edges (a depth between the near and the far side), holes on the smooth
//!   peel and on the highlight. Without it, the easy generator's depth (Z² noise at σ_d = 0.05 px and
//!   speckle holes).
//! - `distractors`: yellow-green leaves, branches and bright sky, which a colour detector must reject.
//! - `camera`: what a real camera does to the picture: optical blur (Gaussian, σ = 0.8 px) and JPEG
//!   compression at quality 85 with 4:2:0 chroma. Off in [`Conditions::all`], which holds the seven above.
//!
//! The truth of each fruit is a [`FruitTruth`] as the easy generator gives (centre, the diameters along
//! the fruit's own axes, the full silhouette's box, Algorithm 1's surface point and distance), and an
//! [`OrchardTruth`] with what only these scenes have (the visible box, cluster, tilt, axes).
//! The diameters are caliper widths along the fruit's axes (the largest extent of the surface, bumps
//! included); d_x is the axis that is horizontal before the tilt, d_y the vertical (stem) axis.

use super::{
    BASELINE_MM, FruitTruth, Leaf, Scene, ball_box, disparity_normal, dot, draw_leaf, hash2, normalize, punch_disc,
    value_noise,
};
use crate::camera::{CameraIntrinsics, ZED2_FHD};
use crate::detect::Detection;
use crate::error::{Error, Result};
use crate::locate::DzModel;
use crate::rect::PixelBox;
use crate::rng::SplitMix64;
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

/// Which hard conditions a scene has; each is independent of the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Conditions {
    /// Clusters of 2 to 5 touching, overlapping fruit (else single fruit apart).
    pub clusters: bool,
    /// Fruit turned by up to 25° (else axis-aligned).
    pub tilt: bool,
    /// ±4% lobes and flattened ends (else exact ellipsoids).
    pub shape: bool,
    /// Leaf shadows.
    pub shadows: bool,
    /// Saturated specular highlights (else the easy generator's faint one).
    pub highlights: bool,
    /// ZED-like depth (else the easy generator's).
    pub zed_depth: bool,
    /// Yellow-green leaves, branches and sky.
    pub distractors: bool,
    /// Optical blur and JPEG compression (off in [`Conditions::all`]).
    pub camera: bool,
}

impl Conditions {
    /// The names [`Conditions::parse`] takes, in the order of the fields.
    pub const NAMES: [&'static str; 8] =
        ["clusters", "tilt", "shape", "shadows", "highlights", "zed_depth", "distractors", "camera"];

    /// The seven conditions of the hard scene on; `camera` (blur and compression) off, so that the
    /// figures of the scene stay those of a lossless frame (`all,camera` adds it).
    pub const fn all() -> Self {
        Conditions {
            clusters: true,
            tilt: true,
            shape: true,
            shadows: true,
            highlights: true,
            zed_depth: true,
            distractors: true,
            camera: false,
        }
    }

    /// Every condition off: separate, axis-aligned ellipsoids with the easy depth.
    pub const fn none() -> Self {
        Conditions {
            clusters: false,
            tilt: false,
            shape: false,
            shadows: false,
            highlights: false,
            zed_depth: false,
            distractors: false,
            camera: false,
        }
    }

    fn flags_mut(&mut self) -> [&mut bool; 8] {
        [
            &mut self.clusters,
            &mut self.tilt,
            &mut self.shape,
            &mut self.shadows,
            &mut self.highlights,
            &mut self.zed_depth,
            &mut self.distractors,
            &mut self.camera,
        ]
    }

    /// `all`, `none`, or a comma-separated list of [`Conditions::NAMES`] and `all` (`zed-depth` also
    /// reads as `zed_depth`); an unknown name is an error that lists the known ones.
    ///
    /// ```
    /// use citrus_loc::synth::orchard::Conditions;
    /// let c = Conditions::parse("clusters,tilt").unwrap();
    /// assert!(c.clusters && c.tilt && !c.shadows);
    /// assert_eq!(Conditions::parse("all").unwrap(), Conditions::all());
    /// let c = Conditions::parse("all,camera").unwrap();
    /// assert!(c.camera && c.clusters && !Conditions::all().camera);
    /// assert!(Conditions::parse("fog").is_err());
    /// ```
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim() {
            "all" => return Ok(Self::all()),
            "none" | "" => return Ok(Self::none()),
            _ => {}
        }
        let mut c = Self::none();
        for name in s.split(',').map(|n| n.trim().replace('-', "_")) {
            if name == "all" {
                for (f, a) in c.flags_mut().into_iter().zip(Self::all().flags_mut()) {
                    *f |= *a;
                }
                continue;
            }
            let Some(i) = Self::NAMES.iter().position(|&k| k == name) else {
                return Err(Error::invalid(format!(
                    "--conditions: unknown condition {name:?}; expected all, none or a list of {}",
                    Self::NAMES.join(", ")
                )));
            };
            *c.flags_mut()[i] = true;
        }
        Ok(c)
    }

    /// Only condition `name` on (one of [`Conditions::NAMES`]).
    pub fn only(name: &str) -> Result<Self> {
        Self::parse(name)
    }

    /// The names of the conditions that are on, comma-separated (`none` if none is).
    pub fn names(&self) -> String {
        let mut c = *self;
        let on: Vec<&str> = Self::NAMES.iter().zip(c.flags_mut()).filter(|(_, f)| **f).map(|(n, _)| *n).collect();
        if on.is_empty() { "none".into() } else { on.join(",") }
    }
}

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OrchardConfig {
    /// Seed: the same seed and configuration give the same scene, bit for bit.
    pub seed: u64,
    /// Number of fruit.
    pub n_fruit: usize,
    /// Fruit per cluster, inclusive range (with `clusters`).
    pub cluster_size: (usize, usize),
    /// Range of d_x, mm.
    pub diameter_mm: (f64, f64),
    /// Range of the distance of a cluster's first fruit, Z, mm.
    pub distance_mm: (f64, f64),
    /// Largest tilt, degrees (with `tilt`).
    pub max_tilt_deg: f64,
    /// Amplitude of the lobes, share of the radius (with `shape`).
    pub bump: f64,
    /// Leaves behind the fruit.
    pub n_leaves: usize,
    /// Share of the clusters with a leaf hanging in front of a member.
    pub occluded_share: f64,
    /// The hard conditions.
    pub conditions: Conditions,
    /// The camera; the frame has its size.
    pub camera: CameraIntrinsics,
}

impl Default for OrchardConfig {
    fn default() -> Self {
        OrchardConfig {
            seed: 1,
            n_fruit: 10,
            cluster_size: (2, 5),
            diameter_mm: (55.0, 90.0),
            distance_mm: (500.0, 1500.0),
            max_tilt_deg: 25.0,
            bump: 0.04,
            n_leaves: 60,
            occluded_share: 0.4,
            conditions: Conditions::all(),
            camera: ZED2_FHD,
        }
    }
}

/// What only the hard scenes know about a fruit.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct OrchardTruth {
    /// Box of the pixels where this fruit is the nearest object (None if it is hidden), px.
    pub visible_box_px: Option<PixelBox>,
    /// Its visible pixels.
    pub visible_px: usize,
    /// Index of its cluster (a single fruit is a cluster of one).
    pub cluster: usize,
    /// Angle between the fruit's axes and the camera's, degrees.
    pub tilt_deg: f64,
    /// The fruit's axes (x, y, z) as unit vectors in the camera frame.
    pub axes: [[f64; 3]; 3],
}

/// A hard scene: the frame and the truth as the easy generator gives it, plus [`OrchardTruth`].
#[derive(Debug, Clone)]
pub struct OrchardScene {
    /// Frame, depth, labels and [`FruitTruth`] per fruit (`box_px` is the full silhouette's box).
    pub scene: Scene,
    /// One entry per fruit, in the order of `scene.fruits`.
    pub extra: Vec<OrchardTruth>,
    /// The conditions it was made with.
    pub conditions: Conditions,
}

/// A hard 1080p scene (ZED 2) of 10 fruit with `conditions`: what `demo --scene hard` and the benchmarks use.
///
/// ```
/// use citrus_loc::synth::orchard::{Conditions, hard_scene};
/// let s = hard_scene(3, Conditions::all()).unwrap();
/// assert_eq!(s.scene.fruits.len(), 10);
/// ```
pub fn hard_scene(seed: u64, conditions: Conditions) -> Result<OrchardScene> {
    generate_orchard(&OrchardConfig { seed, conditions, ..Default::default() })
}

/// The lobes and flattening of a fruit, in its unit-sphere coordinates.
#[derive(Debug, Clone, Copy)]
struct Shape {
    amp: f64,
    m1: f64,
    p1: f64,
    m2: f64,
    s2: f64,
    flat: f64,
}

impl Shape {
    const SPHERE: Shape = Shape { amp: 0.0, m1: 0.0, p1: 0.0, m2: 0.0, s2: 0.0, flat: 0.0 };

    /// Radius of the surface along unit direction `q` (1 for the ellipsoid); smooth everywhere (the
    /// azimuthal lobes vanish at the poles of local z, the polar ones are even there).
    fn radius(&self, q: [f64; 3]) -> f64 {
        if self.amp == 0.0 && self.flat == 0.0 {
            return 1.0;
        }
        let az = q[1].atan2(q[0]);
        let polar = q[2].clamp(-1.0, 1.0).acos();
        let lobes =
            0.6 * (1.0 - q[2] * q[2]) * (self.m1 * az + self.p1).sin() + 0.4 * self.s2 * (self.m2 * polar).cos();
        1.0 + self.amp * lobes - self.flat * q[1].powi(4)
    }

    /// The implicit function |q| - radius(q / |q|): negative inside.
    fn f(&self, q: [f64; 3]) -> f64 {
        let n = dot(q, q).sqrt().max(1e-12);
        n - self.radius(q.map(|c| c / n))
    }

    fn max_radius(&self) -> f64 {
        1.0 + self.amp + 1e-3
    }
}

/// A fruit body: centre, semi-axes, rotation (columns = its axes in the camera frame), shape.
struct Body {
    c: [f64; 3],
    r: [f64; 3],
    rot: [[f64; 3]; 3],
    shape: Shape,
    colour: [f64; 3],
    tex_seed: u64,
    cluster: usize,
    tilt_deg: f64,
}

fn mat_t_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    // m's columns are m[0], m[1], m[2]: (m^T v)_k = m[k] . v
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|k| m[0][k] * v[0] + m[1][k] * v[1] + m[2][k] * v[2])
}

/// The rotation by `angle` (rad) about unit `axis` (Rodrigues), as its three columns.
fn rotation(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y + s * z, t * x * z - s * y],
        [t * x * y - s * z, t * y * y + c, t * y * z + s * x],
        [t * x * z + s * y, t * y * z - s * x, t * z * z + c],
    ]
}

impl Body {
    /// Camera point to the fruit's unit-sphere coordinates.
    fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        let l = mat_t_vec(&self.rot, [p[0] - self.c[0], p[1] - self.c[1], p[2] - self.c[2]]);
        [l[0] / self.r[0], l[1] / self.r[1], l[2] / self.r[2]]
    }

    /// Depth Z (mm) where the ray through pixel (u, v) first meets the surface.
    fn hit(&self, cam: &CameraIntrinsics, u: f64, v: f64) -> Option<f64> {
        let d = [(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, 1.0];
        // q(t) = t a - b: linear in t (t = Z because d_z = 1).
        let a = mat_t_vec(&self.rot, d);
        let a = [a[0] / self.r[0], a[1] / self.r[1], a[2] / self.r[2]];
        let b = self.to_local([0.0; 3]).map(|x| -x);
        let rho = self.shape.max_radius();
        let (qa, qb, qc) = (dot(a, a), -2.0 * dot(a, b), dot(b, b) - rho * rho);
        let disc = qb * qb - 4.0 * qa * qc;
        if disc < 0.0 {
            return None;
        }
        let (t0, t1) = ((-qb - disc.sqrt()) / (2.0 * qa), (-qb + disc.sqrt()) / (2.0 * qa));
        if t0 <= 0.0 {
            return None;
        }
        if self.shape.amp == 0.0 && self.shape.flat == 0.0 {
            return Some(t0);
        }
        let q = |t: f64| [t * a[0] - b[0], t * a[1] - b[1], t * a[2] - b[2]];
        let steps = 40;
        let dt = (t1 - t0) / steps as f64;
        let mut lo = t0;
        for k in 1..=steps {
            let t = t0 + dt * k as f64;
            if self.shape.f(q(t)) < 0.0 {
                let mut hi = t;
                for _ in 0..30 {
                    let mid = 0.5 * (lo + hi);
                    if self.shape.f(q(mid)) < 0.0 { hi = mid } else { lo = mid }
                }
                return Some(0.5 * (lo + hi));
            }
            lo = t;
        }
        None
    }

    /// Outward unit normal at camera point `p` on the surface.
    fn normal(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.to_local(p);
        let e = 1e-4;
        let g = [0, 1, 2].map(|k| {
            let (mut a, mut b) = (q, q);
            a[k] += e;
            b[k] -= e;
            (self.shape.f(a) - self.shape.f(b)) / (2.0 * e)
        });
        normalize(mat_vec(&self.rot, [g[0] / self.r[0], g[1] / self.r[1], g[2] / self.r[2]]))
    }

    /// Caliper widths along the fruit's own axes, mm (largest extent of the surface, by sampling).
    fn diameters(&self) -> [f64; 3] {
        let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
        let (na, np) = (96, 48);
        for i in 0..=np {
            let th = std::f64::consts::PI * i as f64 / np as f64;
            for j in 0..na {
                let ph = std::f64::consts::TAU * j as f64 / na as f64;
                let q = [th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()];
                let rho = self.shape.radius(q);
                for k in 0..3 {
                    let x = rho * q[k] * self.r[k];
                    lo[k] = lo[k].min(x);
                    hi[k] = hi[k].max(x);
                }
            }
        }
        [0, 1, 2].map(|k| hi[k] - lo[k])
    }

    /// Radius of a disc in the image that holds the silhouette, px.
    fn disc_px(&self, cam: &CameraIntrinsics) -> f64 {
        let rmax = self.r.iter().fold(0.0f64, |a, &b| a.max(b)) * self.shape.max_radius();
        cam.fx_px.max(cam.fy_px) * rmax / (self.c[2] - rmax).max(1.0) + 2.0
    }
}

impl OrchardConfig {
    fn check(&self) -> Result<()> {
        self.camera.validate()?;
        let bad = |m: String| Err(Error::invalid(format!("orchard scene: {m}")));
        let ordered = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 > 0.0 && r.0 <= r.1;
        if !ordered(self.diameter_mm) || !ordered(self.distance_mm) {
            return bad(format!(
                "diameter_mm {:?} and distance_mm {:?} must be positive ranges",
                self.diameter_mm, self.distance_mm
            ));
        }
        if self.distance_mm.0 < 2.0 * self.diameter_mm.1 {
            return bad(format!("distance_mm {:?} puts fruit against the lens", self.distance_mm));
        }
        if self.cluster_size.0 == 0 || self.cluster_size.0 > self.cluster_size.1 || self.cluster_size.1 > 12 {
            return bad(format!("cluster_size {:?} must be a range within 1..=12", self.cluster_size));
        }
        if !(0.0..=45.0).contains(&self.max_tilt_deg) || !(0.0..=0.15).contains(&self.bump) {
            return bad("max_tilt_deg must lie in 0..45 and bump in 0..0.15".into());
        }
        if !(0.0..=1.0).contains(&self.occluded_share) {
            return bad("occluded_share must lie in 0..1".into());
        }
        Ok(())
    }
}

/// Generates a hard scene. Errors on an impossible configuration (more fruit than fit).
pub fn generate_orchard(cfg: &OrchardConfig) -> Result<OrchardScene> {
    cfg.check()?;
    let cam = cfg.camera;
    let cond = cfg.conditions;
    let mut rng = SplitMix64::new(cfg.seed ^ 0x0AC4_A2D0_5CE7_E000);
    let bodies = place_bodies(cfg, &mut rng)?;
    let z_far = bodies.iter().map(|b| b.c[2] + b.r[2]).fold(600.0, f64::max);
    let leaves = orchard_leaves(cfg, &mut rng, &bodies, z_far);
    let mut r = render_orchard(cfg, &mut rng, &bodies, &leaves, z_far);
    if cond.shadows {
        cast_shadows(&cam, &mut rng, &bodies, &mut r.rgb);
    }
    if cond.camera {
        r.rgb = camera_image(&r.rgb)?;
    }
    let depth_mm = if cond.zed_depth {
        zed_depth(&cam, &mut rng, &r.zbuf, &r.label, &r.glare)
    } else {
        easy_depth(&cam, &mut rng, &r.zbuf)
    };
    let depth_true_mm = r.zbuf.iter().map(|&z| z as f32).collect();
    let (fruits, extra) = orchard_truth(&cam, &bodies, &r, &depth_mm);
    let scene = Scene { rgb: r.rgb, depth_mm, depth_true_mm, label: r.label, camera: cam, fruits };
    Ok(OrchardScene { scene, extra, conditions: cond })
}

/// Semi-axes, shape, colour and tilt of a new fruit (centre set by the caller).
fn new_body(cfg: &OrchardConfig, rng: &mut SplitMix64, cluster: usize) -> Body {
    let cond = cfg.conditions;
    let dx = rng.range(cfg.diameter_mm.0, cfg.diameter_mm.1);
    let dy = dx * rng.range(0.9, 1.04);
    let dz = DzModel::default().dz_mm(dx, dy) + rng.range(-2.0, 2.0);
    let (rot, tilt_deg) = if cond.tilt {
        let axis = normalize([rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)]);
        let deg = rng.range(0.0, cfg.max_tilt_deg);
        (rotation(axis, deg.to_radians()), deg)
    } else {
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], 0.0)
    };
    let shape = if cond.shape {
        Shape {
            amp: cfg.bump,
            m1: [2.0, 3.0, 4.0][rng.below(3)],
            p1: rng.range(0.0, std::f64::consts::TAU),
            m2: [2.0, 3.0][rng.below(2)],
            s2: if rng.next_f64() < 0.5 { -1.0 } else { 1.0 },
            flat: rng.range(0.03, 0.08),
        }
    } else {
        Shape::SPHERE
    };
    // From deep orange to yellow-orange, as ripe citrus are.
    let colour = [rng.range(215.0, 250.0), rng.range(100.0, 165.0), rng.range(5.0, 40.0)];
    Body {
        c: [0.0; 3],
        r: [dx / 2.0, dy / 2.0, dz / 2.0],
        rot,
        shape,
        colour,
        tex_seed: rng.next_u64(),
        cluster,
        tilt_deg,
    }
}

/// Places one cluster of `k` fruit around the image point (u, v) at depth z; None if a member could
/// not be placed touching the others without cutting into them.
fn place_cluster(
    cfg: &OrchardConfig,
    rng: &mut SplitMix64,
    (u, v, z): (f64, f64, f64),
    k: usize,
    cluster: usize,
) -> Option<Vec<Body>> {
    let cam = cfg.camera;
    let mut first = new_body(cfg, rng, cluster);
    first.c = cam.back_project(u, v, z);
    let mut members = vec![first];
    while members.len() < k {
        let mut b = new_body(cfg, rng, cluster);
        let rb = (b.r[0] + b.r[1]) / 2.0;
        let placed = (0..40).any(|_| {
            let m = &members[rng.below(members.len())];
            let rm = (m.r[0] + m.r[1]) / 2.0;
            let th = rng.range(0.0, std::f64::consts::TAU);
            let ph = rng.range(-50f64, 50.0).to_radians();
            let dist = (rm + rb) * rng.range(0.9, 1.0);
            let c =
                [m.c[0] + dist * ph.cos() * th.cos(), m.c[1] + dist * ph.cos() * th.sin(), m.c[2] + dist * ph.sin()];
            let clear = members.iter().all(|o| {
                let d = ((o.c[0] - c[0]).powi(2) + (o.c[1] - c[1]).powi(2) + (o.c[2] - c[2]).powi(2)).sqrt();
                d >= 0.88 * ((o.r[0] + o.r[1]) / 2.0 + rb)
            });
            if clear {
                b.c = c;
            }
            clear
        });
        if !placed {
            return None;
        }
        members.push(b);
    }
    Some(members)
}

/// Phase 1: clusters (or single fruit) whose image discs stay apart from other clusters' and in the frame.
fn place_bodies(cfg: &OrchardConfig, rng: &mut SplitMix64) -> Result<Vec<Body>> {
    let cam = cfg.camera;
    let (w, h) = (cam.width as f64, cam.height as f64);
    let mut bodies: Vec<Body> = Vec::new();
    let mut discs: Vec<(f64, f64, f64)> = Vec::new();
    let (mut tries, mut cluster) = (0, 0);
    while bodies.len() < cfg.n_fruit {
        tries += 1;
        if tries > 20_000 {
            return Err(Error::invalid(format!(
                "orchard scene: cannot place {} fruit at {:?} mm in {w}x{h}",
                cfg.n_fruit, cfg.distance_mm
            )));
        }
        let left = cfg.n_fruit - bodies.len();
        let k = if cfg.conditions.clusters {
            (cfg.cluster_size.0 + rng.below(cfg.cluster_size.1 - cfg.cluster_size.0 + 1)).min(left)
        } else {
            1
        };
        let (u, v, z) = (rng.range(0.0, w), rng.range(0.0, h), rng.range(cfg.distance_mm.0, cfg.distance_mm.1));
        let Some(members) = place_cluster(cfg, rng, (u, v, z), k, cluster) else { continue };
        // Each member's disc must lie in the frame (8 px margin) and clear of other clusters' (16 px).
        let ds: Vec<(f64, f64, f64)> = members
            .iter()
            .map(|b| {
                let [pu, pv] = cam.project(b.c);
                (pu, pv, b.disc_px(&cam))
            })
            .collect();
        let inside = ds.iter().all(|&(u, v, r)| u - r >= 8.0 && v - r >= 8.0 && u + r <= w - 8.0 && v + r <= h - 8.0);
        let apart = ds.iter().all(|&(u, v, r)| {
            discs.iter().all(|&(u2, v2, r2)| ((u - u2).powi(2) + (v - v2).powi(2)).sqrt() >= r + r2 + 16.0)
        });
        if members.iter().any(|b| b.c[2] < cfg.distance_mm.0 * 0.8) || !inside || !apart {
            continue;
        }
        discs.extend(ds);
        bodies.extend(members);
        cluster += 1;
    }
    Ok(bodies)
}

/// A leaf at image point (uc, vc), depth z0, with `colour`.
fn make_leaf(cam: &CameraIntrinsics, rng: &mut SplitMix64, (uc, vc, z0): (f64, f64, f64), colour: [f64; 3]) -> Leaf {
    let len_mm = rng.range(70.0, 120.0);
    let half_len = 0.5 * cam.fx_px * len_mm / z0;
    let g = 0.15 * z0 / cam.fx_px;
    Leaf {
        uc,
        vc,
        half_len,
        half_wid: half_len * rng.range(0.28, 0.42),
        angle: rng.range(0.0, std::f64::consts::PI),
        z0,
        gu: rng.range(-g, g),
        gv: rng.range(-g, g),
        colour,
        tex_seed: rng.next_u64(),
    }
}

fn leaf_green(rng: &mut SplitMix64) -> [f64; 3] {
    let shade = rng.range(0.6, 1.1);
    [rng.range(35.0, 80.0) * shade, rng.range(100.0, 165.0) * shade, rng.range(25.0, 65.0) * shade]
}

/// Phase 2: far leaves, leaves in front of some cluster's fruit and, with `distractors`, yellow-green
/// leaves at fruit depth and brown branches.
fn orchard_leaves(cfg: &OrchardConfig, rng: &mut SplitMix64, bodies: &[Body], z_far: f64) -> Vec<Leaf> {
    let cam = cfg.camera;
    let (w, h) = (cam.width as f64, cam.height as f64);
    let mut leaves = Vec::new();
    for _ in 0..cfg.n_leaves {
        let p = (rng.range(0.0, w), rng.range(0.0, h), rng.range(z_far + 150.0, z_far + 1400.0));
        let c = leaf_green(rng);
        leaves.push(make_leaf(&cam, rng, p, c));
    }
    let n_clusters = bodies.iter().map(|b| b.cluster + 1).max().unwrap_or(0);
    for k in 0..n_clusters {
        if rng.next_f64() >= cfg.occluded_share {
            continue;
        }
        let members: Vec<&Body> = bodies.iter().filter(|b| b.cluster == k).collect();
        let b = members[rng.below(members.len())];
        let [u, v] = cam.project(b.c);
        let rad = b.disc_px(&cam);
        let dir = rng.range(0.0, std::f64::consts::TAU);
        let z0 = b.c[2] - b.r[2] * 1.3 - rng.range(30.0, 150.0);
        let c = leaf_green(rng);
        let mut l = make_leaf(&cam, rng, (0.0, 0.0, z0), c);
        l.angle = dir + std::f64::consts::FRAC_PI_2 + rng.range(-0.5, 0.5);
        let reach = rad * (1.0 - rng.range(0.3, 0.7));
        l.uc = u + (reach + l.half_wid) * dir.cos();
        l.vc = v + (reach + l.half_wid) * dir.sin();
        leaves.push(l);
    }
    if cfg.conditions.distractors {
        for i in 0..14 {
            let p = (rng.range(0.0, w), rng.range(0.0, h), rng.range(cfg.distance_mm.0, z_far + 600.0));
            let colour = if i % 3 == 2 {
                // A branch: brown, long and thin.
                [rng.range(90.0, 135.0), rng.range(65.0, 95.0), rng.range(40.0, 65.0)]
            } else {
                // Yellow-green to yellow: sunlit, ageing or chlorotic leaves.
                [rng.range(140.0, 205.0), rng.range(160.0, 205.0), rng.range(25.0, 75.0)]
            };
            let mut l = make_leaf(&cam, rng, p, colour);
            if i % 3 == 2 {
                l.half_len *= 3.0;
                l.half_wid = l.half_len * 0.05;
            }
            leaves.push(l);
        }
    }
    leaves
}

/// What [`render_orchard`] draws: z-buffer (mm), colour, labels (fruit index, -1 background, -2
/// leaf), each fruit's full-silhouette box and pixel count, and where the peel is saturated by glare.
struct OrchardRender {
    zbuf: Vec<f64>,
    rgb: RgbImage,
    label: Vec<i16>,
    silhouettes: Vec<(u32, u32, u32, u32, usize)>,
    glare: Vec<bool>,
}

/// The far canopy, with bright sky through gaps where `sky` is on.
fn background(cam: &CameraIntrinsics, bg_seed: u64, z_far: f64, sky: bool) -> (Vec<f64>, RgbImage) {
    let (w, h) = (cam.width, cam.height);
    let mut zbuf = vec![0f64; (w * h) as usize];
    let mut rgb = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64, y as f64);
            let low = value_noise(u, v, 180.0, bg_seed);
            let fine = value_noise(u, v, 6.0, bg_seed ^ 1);
            let i = (y * w + x) as usize;
            // Sky shows through the top third where the canopy is thin.
            if sky && v < h as f64 / 3.0 && value_noise(u, v, 90.0, bg_seed ^ 2) > 0.72 {
                zbuf[i] = 30_000.0;
                let k = 0.9 + 0.1 * fine;
                rgb.put_pixel(x, y, Rgb([(205.0 * k) as u8, (222.0 * k) as u8, (245.0 * k).min(255.0) as u8]));
                continue;
            }
            zbuf[i] = z_far + 1500.0 + 1500.0 * low;
            let k = 0.35 + 0.35 * low + 0.15 * fine;
            rgb.put_pixel(x, y, Rgb([(70.0 * k) as u8, (95.0 * k) as u8, (55.0 * k) as u8]));
        }
    }
    (zbuf, rgb)
}

/// Phase 3: background, leaves, then every fruit through the z-buffer.
fn render_orchard(
    cfg: &OrchardConfig,
    rng: &mut SplitMix64,
    bodies: &[Body],
    leaves: &[Leaf],
    z_far: f64,
) -> OrchardRender {
    let cam = cfg.camera;
    let (zbuf, rgb) = background(&cam, rng.next_u64(), z_far, cfg.conditions.distractors);
    let n = zbuf.len();
    let mut r = OrchardRender {
        zbuf,
        rgb,
        label: vec![-1i16; n],
        silhouettes: vec![(u32::MAX, u32::MAX, 0, 0, 0); bodies.len()],
        glare: vec![false; n],
    };
    for l in leaves {
        draw_leaf(l, &mut r.zbuf, &mut r.rgb, &mut r.label);
    }
    for (fi, b) in bodies.iter().enumerate() {
        draw_body(&cam, cfg.conditions.highlights, fi, b, &mut r);
    }
    r
}

fn draw_body(cam: &CameraIntrinsics, glossy: bool, fi: usize, b: &Body, r: &mut OrchardRender) {
    let w = cam.width;
    let light = normalize([-0.35, -0.55, -0.75]);
    let rmax = b.r.iter().fold(0.0f64, |a, &c| a.max(c)) * b.shape.max_radius();
    let (x0, y0, x1, y1) = ball_box(cam, b.c, rmax);
    for y in y0..y1 {
        for x in x0..x1 {
            let (u, v) = (x as f64, y as f64);
            let Some(z) = b.hit(cam, u, v) else { continue };
            let s = &mut r.silhouettes[fi];
            *s = (s.0.min(x), s.1.min(y), s.2.max(x), s.3.max(y), s.4 + 1);
            let i = (y * w + x) as usize;
            if z >= r.zbuf[i] {
                continue;
            }
            r.zbuf[i] = z;
            r.label[i] = fi as i16;
            let p = cam.back_project(u, v, z);
            let nrm = b.normal(p);
            let view = normalize(p.map(|c| -c));
            let half = normalize([0, 1, 2].map(|k| light[k] + view[k]));
            let lam = dot(nrm, light).max(0.0);
            let nh = dot(nrm, half).max(0.0);
            let spec = if glossy { 0.95 * nh.powi(22) } else { 0.22 * nh.powi(40) };
            r.glare[i] = spec > 0.45;
            let q = b.to_local(p);
            let tex = 0.93 + 0.14 * value_noise(q[0] * b.r[0] + 500.0, q[1] * b.r[1] + 500.0, 1.6, b.tex_seed);
            let k = (0.62 + 0.38 * lam) * tex;
            let px = b.colour.map(|c| (c * k + 255.0 * spec).clamp(0.0, 255.0) as u8);
            r.rgb.put_pixel(x, y, Rgb(px));
        }
    }
}

/// Leaf shadows: leaf-shaped, soft-edged patches 35 to 55% darker, one or two over each fruit and a
/// score over the rest of the frame.
fn cast_shadows(cam: &CameraIntrinsics, rng: &mut SplitMix64, bodies: &[Body], rgb: &mut RgbImage) {
    let (w, h) = (cam.width, cam.height);
    let mut shadows = Vec::new();
    for b in bodies {
        let [u, v] = cam.project(b.c);
        let rad = b.disc_px(cam);
        for _ in 0..1 + rng.below(2) {
            let p = (u + rng.range(-rad, rad), v + rng.range(-rad, rad), b.c[2] * rng.range(0.5, 0.9));
            shadows.push(make_leaf(cam, rng, p, [0.0; 3]));
        }
    }
    for _ in 0..20 {
        let p = (rng.range(0.0, w as f64), rng.range(0.0, h as f64), rng.range(400.0, 1500.0));
        shadows.push(make_leaf(cam, rng, p, [0.0; 3]));
    }
    for l in &shadows {
        let dark = rng.range(0.35, 0.55);
        let (x0, y0, x1, y1) = l.bbox(w, h);
        for y in y0..y1 {
            for x in x0..x1 {
                let Some((_, t)) = l.hit(x as f64, y as f64) else { continue };
                // Penumbra: full shadow inside, fading over the outer 40% across the leaf.
                let soft = ((1.0 - t.abs()) / 0.4).clamp(0.0, 1.0);
                let k = 1.0 - dark * soft;
                let p = rgb.get_pixel_mut(x, y);
                p.0 = p.0.map(|c| (c as f64 * k) as u8);
            }
        }
    }
}

/// The easy generator's depth: Z² disparity noise at σ_d = 0.05 px and 4% speckle holes.
fn easy_depth(cam: &CameraIntrinsics, rng: &mut SplitMix64, zbuf: &[f64]) -> Vec<f32> {
    let (w, h) = (cam.width, cam.height);
    let mut missing = vec![false; zbuf.len()];
    speckle(&mut missing, w, h, rng, 0.04);
    let k = 0.05 / (cam.fx_px * BASELINE_MM);
    zbuf.iter()
        .zip(&missing)
        .map(|(&z, &m)| if m { f32::NAN } else { (z + disparity_normal(rng) * z * z * k) as f32 })
        .collect()
}

fn speckle(missing: &mut [bool], w: u32, h: u32, rng: &mut SplitMix64, share: f64) {
    let blobs = (missing.len() as f64 * share / (std::f64::consts::PI * 9.0)) as usize;
    for _ in 0..blobs {
        let (u, v) = (rng.range(0.0, w as f64), rng.range(0.0, h as f64));
        let r = rng.range(1.0, 5.0);
        punch_disc(missing, w, h, u, v, r);
    }
}

/// ZED-like depth: Z² noise (σ_d = 0.2 px per pixel plus 0.15 px correlated over ~12 px), flying
/// pixels along depth edges, holes on smooth peel (low-frequency blobs) and glare, 2% speckle.
fn zed_depth(cam: &CameraIntrinsics, rng: &mut SplitMix64, zbuf: &[f64], label: &[i16], glare: &[bool]) -> Vec<f32> {
    let (w, h) = (cam.width, cam.height);
    let wu = w as usize;
    let mut z: Vec<f64> = zbuf.to_vec();
    let seed = rng.next_u64();
    // Flying pixels: within 1..4 px of an edge, the depth is a mix of the near and the far side.
    let jump = |a: f64, b: f64| (a - b).abs() > 40.0;
    for y in 0..h as usize {
        for x in 0..wu {
            let i = y * wu + x;
            for j in [(x + 1 < wu).then_some(i + 1), (y + 1 < h as usize).then_some(i + wu)].into_iter().flatten() {
                if !jump(zbuf[i], zbuf[j]) {
                    continue;
                }
                let (near, far) = (zbuf[i].min(zbuf[j]), zbuf[i].max(zbuf[j]));
                let r = 1 + (hash2(x as i64 / 8, y as i64 / 8, seed) * 3.99) as i64;
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (px, py) = (x as i64 + dx, y as i64 + dy);
                        if px < 0 || py < 0 || px >= w as i64 || py >= h as i64 || dx * dx + dy * dy > r * r {
                            continue;
                        }
                        let t = hash2(px, py, seed ^ 7);
                        z[py as usize * wu + px as usize] = near + t * (far - near);
                    }
                }
            }
        }
    }
    let mut missing = vec![false; z.len()];
    speckle(&mut missing, w, h, rng, 0.02);
    let k = 1.0 / (cam.fx_px * BASELINE_MM);
    (0..z.len())
        .map(|i| {
            let (u, v) = ((i % wu) as f64, (i / wu) as f64);
            // Smooth peel: stereo matching fails in blobs of a few tens of px.
            let smooth = label[i] >= 0 && value_noise(u, v, 22.0, seed ^ 3) > 0.68;
            if missing[i] || glare[i] || smooth {
                return f32::NAN;
            }
            let d = 0.2 * disparity_normal(rng) + 0.3 * (value_noise(u, v, 12.0, seed ^ 5) - 0.5);
            (z[i] + d * z[i] * z[i] * k) as f32
        })
        .collect()
}

/// The frame as a camera gives it: blurred by its optics (Gaussian, σ = 0.8 px), its chroma halved in
/// both directions (4:2:0, as most cameras and drivers store it: each 2x2 block keeps its pixels' luma
/// and their mean Cb, Cr) and stored as a JPEG of quality 85.
fn camera_image(rgb: &RgbImage) -> Result<RgbImage> {
    let mut blurred = image::imageops::blur(rgb, 0.8);
    let (w, h) = blurred.dimensions();
    let ycc = |p: [u8; 3]| {
        let [r, g, b] = p.map(f32::from);
        let y = 0.299 * r + 0.587 * g + 0.114 * b;
        (y, 0.564 * (b - y), 0.713 * (r - y))
    };
    for by in (0..h).step_by(2) {
        for bx in (0..w).step_by(2) {
            let block: Vec<(u32, u32, (f32, f32, f32))> = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .iter()
                .map(|&(dx, dy)| (bx + dx, by + dy))
                .filter(|&(x, y)| x < w && y < h)
                .map(|(x, y)| (x, y, ycc(blurred.get_pixel(x, y).0)))
                .collect();
            let n = block.len() as f32;
            let (cb, cr) = block.iter().fold((0.0, 0.0), |a, &(_, _, (_, cb, cr))| (a.0 + cb / n, a.1 + cr / n));
            for &(x, y, (yy, _, _)) in &block {
                let (r, b) = (yy + cr / 0.713, yy + cb / 0.564);
                let g = (yy - 0.299 * r - 0.114 * b) / 0.587;
                blurred.put_pixel(x, y, Rgb([r, g, b].map(|v| v.round().clamp(0.0, 255.0) as u8)));
            }
        }
    }
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 85)
        .encode_image(&blurred)
        .map_err(|e| Error::invalid(format!("camera condition: JPEG encoding failed: {e}")))?;
    Ok(image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg)
        .map_err(|e| Error::invalid(format!("camera condition: JPEG decoding failed: {e}")))?
        .to_rgb8())
}

/// Phase 4: the truth of each fruit.
fn orchard_truth(
    cam: &CameraIntrinsics,
    bodies: &[Body],
    r: &OrchardRender,
    depth_mm: &[f32],
) -> (Vec<FruitTruth>, Vec<OrchardTruth>) {
    let w = cam.width as usize;
    let mut vis = vec![(u32::MAX, u32::MAX, 0u32, 0u32, 0usize, 0usize); bodies.len()];
    for (i, &l) in r.label.iter().enumerate() {
        if l >= 0 {
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            let s = &mut vis[l as usize];
            *s = (s.0.min(x), s.1.min(y), s.2.max(x), s.3.max(y), s.4 + 1, s.5 + depth_mm[i].is_nan() as usize);
        }
    }
    let mut truths = Vec::with_capacity(bodies.len());
    let mut extra = Vec::with_capacity(bodies.len());
    for (fi, b) in bodies.iter().enumerate() {
        let (sx0, sy0, sx1, sy1, count) = r.silhouettes[fi];
        let box_px = PixelBox::from_edges(sx0 as f32, sy0 as f32, sx1 as f32 + 1.0, sy1 as f32 + 1.0);
        let (cu, cv) = box_px.centre_pixel();
        let z = b.hit(cam, cu as f64, cv as f64).unwrap_or(b.c[2] - b.r[2]);
        let surface = cam.back_project(cu as f64, cv as f64, z);
        let (vx0, vy0, vx1, vy1, n_vis, n_miss) = vis[fi];
        truths.push(FruitTruth {
            centre_mm: b.c,
            diameters_mm: b.diameters(),
            box_px,
            surface_mm: surface,
            distance_mm: dot(surface, surface).sqrt(),
            visible_fraction: n_vis as f64 / count.max(1) as f64,
            depth_missing_fraction: n_miss as f64 / n_vis.max(1) as f64,
        });
        extra.push(OrchardTruth {
            visible_box_px: (n_vis > 0)
                .then(|| PixelBox::from_edges(vx0 as f32, vy0 as f32, vx1 as f32 + 1.0, vy1 as f32 + 1.0)),
            visible_px: n_vis,
            cluster: b.cluster,
            tilt_deg: b.tilt_deg,
            axes: b.rot,
        });
    }
    (truths, extra)
}

/// Detections matched one to one against a scene's fruit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct BoxCounts {
    /// Detections matched to a fruit.
    pub tp: usize,
    /// Detections matched to none (a detection on an ignored fruit is neither).
    pub fp: usize,
    /// Fruit that must be found and were not.
    pub fn_: usize,
    /// Fruit too hidden to count (under `min_visible` of the silhouette visible), unmatched.
    pub ignored: usize,
}

impl BoxCounts {
    /// TP / (TP + FP); 1 when there is no detection.
    pub fn precision(&self) -> f64 {
        if self.tp + self.fp == 0 { 1.0 } else { self.tp as f64 / (self.tp + self.fp) as f64 }
    }
    /// TP / (TP + FN); 1 when there is nothing to find.
    pub fn recall(&self) -> f64 {
        if self.tp + self.fn_ == 0 { 1.0 } else { self.tp as f64 / (self.tp + self.fn_) as f64 }
    }
}

impl std::ops::Add for BoxCounts {
    type Output = BoxCounts;
    /// The sum of two counts.
    fn add(self, o: BoxCounts) -> BoxCounts {
        BoxCounts { tp: self.tp + o.tp, fp: self.fp + o.fp, fn_: self.fn_ + o.fn_, ignored: self.ignored + o.ignored }
    }
}

impl OrchardScene {
    /// Matches `dets` one to one to the fruit, greedily by descending IoU ≥ `min_iou`; a fruit's IoU is
    /// the larger of its full and its visible box's (a labeller may draw either). A fruit with less than
    /// `min_visible` (0..1) of its silhouette visible need not be found: a match to it counts neither
    /// way.
    pub fn score_boxes(&self, dets: &[Detection], min_iou: f64, min_visible: f64) -> BoxCounts {
        let mut pairs = Vec::new();
        for (ti, (t, e)) in self.scene.fruits.iter().zip(&self.extra).enumerate() {
            for (di, d) in dets.iter().enumerate() {
                let full = crate::rect::iou(t.box_px.edges(), d.bbox.edges());
                let vis = e.visible_box_px.map_or(0.0, |v| crate::rect::iou(v.edges(), d.bbox.edges()));
                let v = full.max(vis);
                if v >= min_iou {
                    pairs.push((v, ti, di));
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut used_t, mut used_d) = (vec![false; self.scene.fruits.len()], vec![false; dets.len()]);
        let mut c = BoxCounts::default();
        for (_, ti, di) in pairs {
            if used_t[ti] || used_d[di] {
                continue;
            }
            used_t[ti] = true;
            used_d[di] = true;
            if self.scene.fruits[ti].visible_fraction >= min_visible {
                c.tp += 1;
            }
        }
        for (ti, t) in self.scene.fruits.iter().enumerate() {
            match (used_t[ti], t.visible_fraction >= min_visible) {
                (false, true) => c.fn_ += 1,
                (false, false) => c.ignored += 1,
                _ => {}
            }
        }
        c.fp = used_d.iter().filter(|&&u| !u).count();
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(seed: u64, conditions: Conditions) -> OrchardConfig {
        let camera =
            CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
        OrchardConfig {
            seed,
            n_fruit: 6,
            n_leaves: 12,
            distance_mm: (450.0, 900.0),
            conditions,
            camera,
            ..Default::default()
        }
    }

    #[test]
    fn same_seed_same_scene_other_seed_other_scene() {
        let a = generate_orchard(&small(4, Conditions::all())).unwrap();
        let b = generate_orchard(&small(4, Conditions::all())).unwrap();
        assert_eq!(a.scene.rgb, b.scene.rgb);
        assert!(a.scene.depth_mm.iter().zip(&b.scene.depth_mm).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!(a.scene.fruits, b.scene.fruits);
        let c = generate_orchard(&small(5, Conditions::all())).unwrap();
        assert_ne!(a.scene.rgb, c.scene.rgb);
    }

    #[test]
    fn truth_is_consistent_with_the_render() {
        for cond in [Conditions::all(), Conditions::none()] {
            let cfg = small(7, cond);
            let s = generate_orchard(&cfg).unwrap();
            assert_eq!(s.scene.fruits.len(), 6);
            for (i, (f, e)) in s.scene.fruits.iter().zip(&s.extra).enumerate() {
                // The silhouette is about f·D/Z px wide (tilt and lobes change it by a few per cent).
                let expect = cfg.camera.fx_px * f.diameters_mm[0] / f.centre_mm[2];
                let wpx = f.box_px.w as f64;
                assert!((wpx - expect).abs() < 0.2 * expect + 3.0, "fruit {i}: {wpx} vs {expect}");
                let dz = f.centre_mm[2] - f.surface_mm[2];
                assert!(dz > 0.0 && dz <= f.diameters_mm.iter().fold(0.0f64, |a, &b| a.max(b)), "fruit {i}: {dz}");
                // The visible box lies inside the full one, and its pixels carry the fruit's label.
                if let Some(v) = e.visible_box_px {
                    let [a, b] = [v.edges(), f.box_px.edges()];
                    assert!(a[0] >= b[0] && a[1] >= b[1] && a[2] <= b[2] && a[3] <= b[3], "fruit {i}");
                }
                let n = s.scene.label.iter().filter(|&&l| l == i as i16).count();
                assert_eq!(n, e.visible_px);
                assert!(e.tilt_deg <= 25.0 && (cond.tilt || e.tilt_deg == 0.0));
            }
            let clusters = s.extra.iter().map(|e| e.cluster).max().unwrap() + 1;
            assert_eq!(clusters < 6, cond.clusters, "{clusters} clusters of 6 fruit");
        }
    }

    #[test]
    fn an_untilted_plain_fruit_is_the_easy_ellipsoid() {
        let s = generate_orchard(&small(2, Conditions::none())).unwrap();
        for f in &s.scene.fruits {
            // Caliper widths of an axis-aligned ellipsoid are its diameters: d_y / d_x in 0.9..1.04.
            let r = f.diameters_mm[1] / f.diameters_mm[0];
            assert!((0.9..1.04).contains(&r), "{r}");
        }
        // The depth there is the easy model's: no flying pixels, so fruit pixels lie within the fruit.
        for (i, &l) in s.scene.label.iter().enumerate() {
            let z = s.scene.depth_mm[i];
            if l >= 0 && z.is_finite() {
                let f = &s.scene.fruits[l as usize];
                assert!((z as f64 - f.centre_mm[2]).abs() < f.diameters_mm[2] / 2.0 + 5.0);
            }
        }
    }

    #[test]
    fn zed_depth_has_flying_pixels_between_fruit_and_background() {
        let s = generate_orchard(&small(3, Conditions::parse("zed_depth").unwrap())).unwrap();
        let flying = s
            .scene
            .label
            .iter()
            .enumerate()
            .filter(|&(i, &l)| {
                let z = s.scene.depth_mm[i] as f64;
                l >= 0 && z.is_finite() && z > s.scene.fruits[l as usize].centre_mm[2] + 100.0
            })
            .count();
        assert!(flying > 20, "{flying} flying pixels");
    }

    #[test]
    fn scoring_counts_one_to_one() {
        let s = generate_orchard(&small(9, Conditions::all())).unwrap();
        let truth = s.scene.truth_detections();
        let all = s.score_boxes(&truth, 0.5, 0.0);
        assert_eq!((all.tp, all.fp, all.fn_), (6, 0, 0));
        let mut twice = truth.clone();
        twice.extend(truth.iter().cloned());
        assert_eq!(s.score_boxes(&twice, 0.5, 0.0).fp, 6);
        assert_eq!(s.score_boxes(&[], 0.5, 0.0).fn_, 6);
    }

    #[test]
    fn bad_configurations_are_errors() {
        let c = OrchardConfig { n_fruit: 500, ..small(1, Conditions::all()) };
        assert!(generate_orchard(&c).unwrap_err().to_string().contains("cannot place"));
        let c = OrchardConfig { cluster_size: (3, 2), ..small(1, Conditions::all()) };
        assert!(generate_orchard(&c).unwrap_err().to_string().contains("cluster_size"));
    }
}
