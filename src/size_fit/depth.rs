//! The ellipsoid's depth: centre depth and Z half-extent from the restored depth (step 5 of the module).

use super::ellipsoid::{ellipsoid_from_silhouette, ray_depth};
use super::{DzSource, EllipsePx, median, valid};
use crate::camera::CameraIntrinsics;
use crate::dz_model::DzModel;
use crate::rect::CropRect;
use image::GrayImage;
use nalgebra::{Matrix2, Matrix3, Vector2};

/// Depth points used by the ellipsoid fit, at most.
const MAX_DEPTH_POINTS: usize = 200;

/// Restored depth points of I_C, other fruit's pixels (`others`) left out, well inside the ellipse
/// (scaled by 0.85: the limb's depth is least reliable), evenly thinned to at most
/// [`MAX_DEPTH_POINTS`]: `(x, y, z)` with `(x, y)` normalized camera coordinates and z in mm.
pub(super) fn depth_points(
    hull: &GrayImage,
    others: Option<&[u8]>,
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
            && others.is_none_or(|o| o[y * w + x] == 0)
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

/// The nearest depth the box's fruit can have, mm, from the depth by its visible limb; None with too
/// few depths there. Each silhouette point (frame px, on the outline that no nearer surface hides, so
/// the fruit's own) is moved to [`LIMB_RING`] of the way from the ellipse's centre, a pixel just inside
/// the limb; the lower quartile of the restored depths there (flying pixels at the edge read too far)
/// stands for the ring's depth z_r. On a sphere of radius r the ring lies `sqrt(1 - 0.85²)` = 0.53 r in
/// front of the centre and the front pole r, so no point of the fruit is nearer than z_r - 0.47 r;
/// [`FRONT_MARGIN`] of the radius (at least [`FRONT_MARGIN_MIN_MM`]) more for tilted, lobed fruit and
/// stereo noise. A nearer depth in the region is a leaf or a fruit in front that the region took in.
/// (The other way, depths behind the ring, is no test: a tilted fruit's ring is not at one depth.)
pub(super) fn front_limit(
    sil: &[[f64; 2]],
    e: &EllipsePx,
    crop: CropRect,
    depth: &[f32],
    cam: &CameraIntrinsics,
) -> Option<f64> {
    let [cu, cv] = e.centre_px;
    let w = crop.w as usize;
    let mut zs: Vec<f64> = sil
        .iter()
        .filter_map(|p| {
            let (u, v) = (cu + LIMB_RING * (p[0] - cu), cv + LIMB_RING * (p[1] - cv));
            let (x, y) = (u.round() - crop.x as f64, v.round() - crop.y as f64);
            if x < 0.0 || y < 0.0 || x >= crop.w as f64 || y >= crop.h as f64 {
                return None;
            }
            let z = depth[y as usize * w + x as usize];
            valid(z).then_some(z as f64)
        })
        .collect();
    if zs.len() < MIN_LIMB_DEPTHS {
        return None;
    }
    zs.sort_unstable_by(f64::total_cmp);
    let z_ring = zs[zs.len() / 4];
    let r = 0.5 * (e.semi_axes_px[0] + e.semi_axes_px[1]) * z_ring / cam.fx_px.min(cam.fy_px);
    let margin = (FRONT_MARGIN * r).max(FRONT_MARGIN_MIN_MM);
    Some(z_ring - (1.0 - (1.0 - LIMB_RING * LIMB_RING).sqrt()) * r - margin)
}

/// Where [`front_limit`] reads the limb's depth: this share of the way from the centre to the outline.
const LIMB_RING: f64 = 0.85;
/// [`front_limit`]'s margin, a share of the fruit's radius.
const FRONT_MARGIN: f64 = 0.25;
/// [`front_limit`]'s least margin, mm.
const FRONT_MARGIN_MIN_MM: f64 = 10.0;
/// Fewest depths by the limb for [`front_limit`].
const MIN_LIMB_DEPTHS: usize = 8;

/// The depth points `pts` (z in mm) not nearer than `limit`, if at least a quarter of them and 10 are;
/// else all of them (the limit is then more likely misread than the region so foreign). A fruit 45%
/// visible behind another can hold a region that is mostly the other's.
pub(super) fn behind(mut pts: Vec<[f64; 3]>, limit: Option<f64>) -> Vec<[f64; 3]> {
    if let Some(near) = limit {
        let kept = pts.iter().filter(|p| p[2] >= near).count();
        if kept >= 10 && 4 * kept >= pts.len() {
            pts.retain(|p| p[2] >= near);
        }
    }
    pts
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
pub(super) fn fit_depth(
    cstar: &Matrix3<f64>,
    pts: &[[f64; 3]],
    e: &EllipsePx,
    cam: &CameraIntrinsics,
    dz_model: &DzModel,
) -> Option<(f64, f64, f64, DzSource)> {
    let model = Ties { cstar, e, cam, dz_model };
    let mut zs: Vec<f64> = pts.iter().map(|p| p[2]).collect();
    let z_front = {
        zs.sort_unstable_by(f64::total_cmp);
        zs[zs.len() / 10]
    };
    let mut rz = model.reg_rz(z_front + 35.0)?;
    let mut cz = z_front + rz;
    let mut gn = GaussNewton::new(cstar, pts);
    let (mut cz2, mut rz2) = (cz, rz);
    if pts.len() >= 40 {
        if let Some(rms) = gn.solve(None, &mut cz2, &mut rz2).filter(|&rms| model.plausible(cz2, rz2, rms)) {
            // Where the variance or the regression cannot be had, the fit's r_z stands alone.
            let rz = gn.rz_variance(rms).and_then(|v| model.combine(cz2, rz2, rms, v)).unwrap_or(rz2);
            return Some((cz2, rz, rms, DzSource::Ellipsoid));
        }
    } else if let Some(rms) =
        gn.solve(Some(&|cz| model.sphere_rz(cz)), &mut cz2, &mut rz2).filter(|&rms| model.plausible(cz2, rz2, rms))
    {
        return Some((cz2, rz2, rms, DzSource::Sphere));
    }
    let rms = gn.solve(Some(&|cz| model.reg_rz(cz)), &mut cz, &mut rz)?;
    Some((cz, rz, rms, DzSource::Regression))
}

/// What ties r_z to the centre depth when the depth alone cannot: the silhouette (`cstar`, `e`) and the
/// d_z regression.
struct Ties<'a> {
    cstar: &'a Matrix3<f64>,
    e: &'a EllipsePx,
    cam: &'a CameraIntrinsics,
    dz_model: &'a DzModel,
}

impl Ties<'_> {
    /// Regression r_z for a given centre depth (a fixed point: d_x, d_y depend weakly on r_z).
    fn reg_rz(&self, cz: f64) -> Option<f64> {
        let (e, cam) = (self.e, self.cam);
        let mut rz = 0.5
            * self.dz_model.dz_mm(2.0 * e.semi_axes_px[0] * cz / cam.fx_px, 2.0 * e.semi_axes_px[1] * cz / cam.fy_px);
        for _ in 0..3 {
            let s = ellipsoid_from_silhouette(self.cstar, cz, rz.clamp(1.0, 0.9 * cz))?;
            rz = 0.5 * self.dz_model.dz_mm(2.0 * s.d11.sqrt(), 2.0 * s.d22.sqrt());
        }
        (rz > 0.0 && rz < cz).then_some(rz)
    }

    /// Sphere-like r_z: the mean of the X and Y half-extents the silhouette gives at this centre depth.
    fn sphere_rz(&self, cz: f64) -> Option<f64> {
        let mut rz = self.reg_rz(cz)?;
        for _ in 0..4 {
            let s = ellipsoid_from_silhouette(self.cstar, cz, rz.clamp(1.0, 0.9 * cz))?;
            rz = 0.5 * (s.d11.sqrt() + s.d22.sqrt());
        }
        (rz > 0.0 && rz < cz).then_some(rz)
    }

    /// The depth fit's r_z combined with the regression's at `cz` by inverse variance. The regression's
    /// variance is its RMSE's (halved for a radius); the fit's is its standard error (`se2`, mm²) plus
    /// [`CAP_MISFIT`] times its RMS residual, squared: r_z is read from the curvature of the front cap
    /// alone, so a fruit that is not an ellipsoid, or correlated stereo noise, moves it by more than the
    /// points' scatter says. An exact ellipsoid with clean depth keeps its fitted r_z.
    fn combine(&self, cz: f64, rz: f64, rms: f64, se2: f64) -> Option<f64> {
        let reg = self.reg_rz(cz)?;
        let v_reg = (0.5 * self.dz_model.rmse_or_default_mm()).powi(2);
        let v_fit = se2 + (CAP_MISFIT * rms).powi(2);
        let w = v_reg / (v_reg + v_fit);
        Some(w * rz + (1.0 - w) * reg)
    }

    /// A depth fit checked against the silhouette (r_z within 0.5..1.5 of the mean X-Y radius) and the
    /// regression.
    fn plausible(&self, cz: f64, rz: f64, rms: f64) -> bool {
        let Some(s) = ellipsoid_from_silhouette(self.cstar, cz, rz) else {
            return false;
        };
        let r_xy = 0.5 * (s.d11.sqrt() + s.d22.sqrt());
        let reg = self.reg_rz(cz).unwrap_or(rz);
        rms < 3.0 && rz > 0.5 * r_xy && rz < 1.5 * r_xy && (rz - reg).abs() < 5.0
    }
}

/// Gauss-Newton over (cz, rz) against the depth points, with its buffers.
struct GaussNewton<'a> {
    cstar: &'a Matrix3<f64>,
    pts: &'a [[f64; 3]],
    wt: Vec<f64>,
    res: Vec<f64>,
    r1: Vec<f64>,
    r2: Vec<f64>,
    abs: Vec<f64>,
    /// The weighted normal matrix of the last step over both unknowns.
    jtj: Matrix2<f64>,
}

/// How much the depth fit's r_z errs per mm of its RMS depth residual, beyond the points' scatter (the
/// front cap's curvature carries the fruit's departure from an ellipsoid). Measured on the hard scenes
/// (`size_fit_bench --hard`): with shape bumps and ZED-like depth, the r_z error is about twice the
/// residual.
const CAP_MISFIT: f64 = 2.0;

/// The finite-difference step of the Jacobian, mm.
const GN_STEP_MM: f64 = 0.05;

impl<'a> GaussNewton<'a> {
    fn new(cstar: &'a Matrix3<f64>, pts: &'a [[f64; 3]]) -> Self {
        let n = pts.len();
        GaussNewton {
            cstar,
            pts,
            wt: vec![1.0; n],
            res: vec![0.0; n],
            r1: vec![0.0; n],
            r2: vec![0.0; n],
            abs: vec![0.0; n],
            jtj: Matrix2::zeros(),
        }
    }

    /// Over (cz, rz) without `tie`, else over cz with rz = tie(cz); the weighted RMS residual, mm.
    fn solve(&mut self, tie: Option<&dyn Fn(f64) -> Option<f64>>, cz: &mut f64, rz: &mut f64) -> Option<f64> {
        let (cstar, pts) = (self.cstar, self.pts);
        let both = tie.is_none();
        self.wt.iter_mut().for_each(|w| *w = 1.0);
        for it in 0..10 {
            if let Some(t) = tie {
                *rz = t(*cz)?;
            }
            depth_cost(cstar, pts, &self.wt, *cz, *rz, &mut self.res)?;
            if it >= 2 {
                self.huber_weights()?;
            }
            let st = self.step(both, *cz, *rz)?;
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
        depth_cost(cstar, pts, &self.wt, *cz, *rz, &mut self.res)?;
        let wsum: f64 = self.wt.iter().sum();
        let cost: f64 = self.res.iter().zip(&self.wt).map(|(r, w)| w * r * r).sum();
        Some((cost / wsum.max(1e-12)).sqrt())
    }

    /// The variance of r_z, mm², once [`GaussNewton::solve`] over both unknowns has returned `rms`: the
    /// inverse of its last step's weighted normal matrix times the residual variance (the points taken
    /// as independent).
    fn rz_variance(&self, rms: f64) -> Option<f64> {
        let wsum: f64 = self.wt.iter().sum();
        let dof = (wsum - 2.0).max(1.0);
        Some(rms * rms * wsum / dof * self.jtj.try_inverse()?[(1, 1)])
    }

    /// Huber weights from the current residuals, scale from their MAD (at least 0.3 mm).
    fn huber_weights(&mut self) -> Option<()> {
        self.abs.iter_mut().zip(&self.res).for_each(|(a, r)| *a = r.abs());
        let sig = (1.4826 * median(&mut self.abs)?).max(0.3);
        for (w, r) in self.wt.iter_mut().zip(&self.res) {
            let u = r.abs() / (2.0 * sig);
            *w = if u <= 1.0 { 1.0 } else { 1.0 / u };
        }
        Some(())
    }

    /// One Gauss-Newton step (forward differences), centre-depth steps capped: the cost is flat far from
    /// the surface.
    fn step(&mut self, both: bool, cz: f64, rz: f64) -> Option<Vector2<f64>> {
        let (cstar, pts, h, n) = (self.cstar, self.pts, GN_STEP_MM, self.pts.len());
        let (res, wt) = (&self.res, &self.wt);
        depth_cost(cstar, pts, wt, cz + h, rz, &mut self.r1)?;
        let step = if both {
            depth_cost(cstar, pts, wt, cz, rz + h, &mut self.r2)?;
            let (mut jtj, mut jtr) = (Matrix2::<f64>::zeros(), Vector2::<f64>::zeros());
            for i in 0..n {
                let j = Vector2::new((res[i] - self.r1[i]) / h, (res[i] - self.r2[i]) / h);
                jtj += wt[i] * j * j.transpose();
                jtr += wt[i] * j * res[i];
            }
            self.jtj = jtj;
            jtj.try_inverse()? * jtr
        } else {
            let (mut jj, mut jr) = (0.0, 0.0);
            for i in 0..n {
                let j = (res[i] - self.r1[i]) / h;
                jj += wt[i] * j * j;
                jr += wt[i] * j * res[i];
            }
            Vector2::new(if jj > 0.0 { jr / jj } else { 0.0 }, 0.0)
        };
        Some(step.map(|v| v.clamp(-20.0, 20.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::size_fit::ellipsoid::dual_conic_normalized;

    #[test]
    fn the_depth_fit_gives_way_to_the_regression_as_its_residual_grows() {
        let cam = crate::size_fit::tests::cam();
        let e = EllipsePx { centre_px: [1010.0, 500.0], semi_axes_px: [62.0, 60.0], angle_rad: 0.2 };
        let cstar = dual_conic_normalized(&e, &cam).unwrap();
        let dz_model = DzModel::default();
        let ties = Ties { cstar: &cstar, e: &e, cam: &cam, dz_model: &dz_model };
        let (cz, rz) = (600.0, 30.0);
        let reg = ties.reg_rz(cz).unwrap();
        assert!((reg - rz).abs() > 3.0, "regression {reg} mm");
        // A clean cap keeps its own r_z; a rough one takes the regression's.
        assert_eq!(ties.combine(cz, rz, 0.0, 0.0).unwrap(), rz);
        assert!((ties.combine(cz, rz, 20.0, 0.0).unwrap() - reg).abs() < 0.05 * (reg - rz).abs());
        // Equal variances meet half way: the fit's 2 x 1.1275 mm against the regression's 4.51 / 2.
        let half = ties.combine(cz, rz, 1.1275, 0.0).unwrap();
        assert!((half - 0.5 * (rz + reg)).abs() < 1e-9, "{half} {rz} {reg}");
        // The standard error adds to the misfit.
        assert_eq!(ties.combine(cz, rz, 1.1275, 1.0).unwrap() > half, reg > rz);
    }
}
