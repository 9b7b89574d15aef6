//! The camera model: the ellipsoid whose image is the fitted ellipse (step 4 of the module).

use super::EllipsePx;
use crate::camera::CameraIntrinsics;
use nalgebra::Matrix3;

/// The dual of the ellipse's conic in normalized camera coordinates `(x, y) = ((u - cx)/fx, (v - cy)/fy)`,
/// scaled to unit norm.
pub(super) fn dual_conic_normalized(e: &EllipsePx, cam: &CameraIntrinsics) -> Option<Matrix3<f64>> {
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
pub(super) struct Silhouette {
    pub(super) cx: f64,
    pub(super) cy: f64,
    pub(super) d11: f64,
    pub(super) d22: f64,
    pub(super) d12: f64,
}

/// The ellipsoid with centre depth `cz` and Z half-extent `rz` (mm) whose image is the conic with dual
/// `cstar`: `λ C* = D - C Cᵀ` solved for λ (from the Z-Z entry), C_x, C_y (X-Z, Y-Z) and D's X-Y block.
pub(super) fn ellipsoid_from_silhouette(cstar: &Matrix3<f64>, cz: f64, rz: f64) -> Option<Silhouette> {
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

/// Depth where the ray `(x, y, 1)` enters the ellipsoid (the tangent point's depth when it misses).
pub(super) fn ray_depth(s: &Silhouette, cz: f64, rz: f64, x: f64, y: f64) -> f64 {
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
