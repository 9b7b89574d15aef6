//! A shape prior on the image ellipse (step 3b of the module): a citrus is near round, so the silhouette of
//! one is near the image of a sphere at its place. An arc that covers half the fruit or less leaves the
//! ellipse's aspect almost free, and a direct fit then often returns an ellipse 1.3-1.6 times longer than
//! wide. The aspect is measured after the sphere's off-axis stretch (1/cos θ along the radial direction)
//! is taken out; an ellipse within 1.1 of round is kept. A longer one is refined by maximum a
//! posteriori: the silhouette points' geometric distances (Tukey-weighted) plus a Gaussian prior on the
//! log aspect ratio. A whole outline outweighs the prior; a short arc is held near the sphere's shape.

use super::ellipse::{EllipsePx, conic_to_ellipse, tukey_weights};
use crate::camera::CameraIntrinsics;
use nalgebra::{Matrix2, SVector, Vector2};

/// Standard deviation of the log aspect ratio of a citrus silhouette once the sphere's stretch is out
/// (d_y / d_x of oranges lies within about 0.9..1.1).
pub const ASPECT_PRIOR_SIGMA: f64 = 0.05;
/// An ellipse whose log aspect ratio, once the sphere's stretch is out, lies within this of 0 (an aspect
/// within 1.1) is already a citrus's shape and is kept as fitted: the prior runs only beyond it.
pub const PLAUSIBLE_LOG_ASPECT: f64 = 0.095;
/// The silhouette points' distance noise the prior is weighed against, px (rasterization and the peel's
/// bumps; neighbouring points err alike, so this is more than a pixel's).
pub const POINT_SIGMA_PX: f64 = 1.0;

/// The affine map that takes the image of a sphere centred near `c` (px) to a circle: a compression by
/// cos θ along the radial direction from the principal point, in normalized coordinates.
fn unstretch(c: [f64; 2], camera: &CameraIntrinsics) -> Matrix2<f64> {
    let (x, y) = ((c[0] - camera.cx_px) / camera.fx_px, (c[1] - camera.cy_px) / camera.fy_px);
    let t2 = x * x + y * y;
    if t2 < 1e-12 {
        return Matrix2::identity();
    }
    let k = Matrix2::new(camera.fx_px, 0.0, 0.0, camera.fy_px);
    let ki = Matrix2::new(1.0 / camera.fx_px, 0.0, 0.0, 1.0 / camera.fy_px);
    let d = Vector2::new(x, y) / t2.sqrt();
    let cos = 1.0 / (1.0 + t2).sqrt();
    let s = Matrix2::identity() + (cos - 1.0) * d * d.transpose();
    k * s * ki
}

/// The ellipse's parameters `[u, v, ln a, ln b, θ]` in the unstretched frame.
type Params = SVector<f64, 5>;

fn params_of(e: &EllipsePx) -> Params {
    Params::new(e.centre_px[0], e.centre_px[1], e.semi_axes_px[0].ln(), e.semi_axes_px[1].ln(), e.angle_rad)
}

/// The ellipse `q` with its trigonometry and inverse squared semi-axes worked out once for many points.
struct Ellipse {
    q: Params,
    sin: f64,
    cos: f64,
    ia: f64,
    ib: f64,
}

impl Ellipse {
    fn new(q: &Params) -> Self {
        let (sin, cos) = q[4].sin_cos();
        Self { q: *q, sin, cos, ia: (-2.0 * q[2]).exp(), ib: (-2.0 * q[3]).exp() }
    }

    /// `p` about the centre `(dx, dy)`, in the ellipse's axes `(x, y)`, its ellipse radius ρ and its
    /// length L; None at the centre (or a degenerate ellipse).
    fn local(&self, p: [f64; 2]) -> Option<[f64; 6]> {
        let Self { q, sin: s, cos: c, ia, ib } = *self;
        let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
        let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
        let rho = (x * x * ia + y * y * ib).sqrt();
        let len = x.hypot(y);
        (rho >= 1e-9 && len >= 1e-9).then_some([dx, dy, x, y, rho, len])
    }

    /// Radial distance of `p` to the ellipse along the ray from its centre, px, and its gradient in `q`.
    fn distance(&self, p: [f64; 2]) -> (f64, Params) {
        let Self { q, sin: s, cos: c, ia, ib } = *self;
        let Some([dx, dy, x, y, rho, len]) = self.local(p) else {
            return (-(q[2].min(q[3])).exp(), Params::new(0.0, 0.0, -q[2].exp(), 0.0, 0.0));
        };
        // d = L (1 - 1/ρ): through L = |p - c| and through ρ.
        let (dl, dr) = (1.0 - 1.0 / rho, len / (rho * rho));
        let g = Params::new(
            -dx / len * dl + dr * (-x * c * ia + y * s * ib) / rho,
            -dy / len * dl + dr * (-x * s * ia - y * c * ib) / rho,
            dr * (-x * x * ia) / rho,
            dr * (-y * y * ib) / rho,
            dr * x * y * (ia - ib) / rho,
        );
        (len * dl, g)
    }

    /// The distance alone (the same as [`Self::distance`]'s first part, without the gradient).
    fn residual(&self, p: [f64; 2]) -> f64 {
        match self.local(p) {
            Some([.., rho, len]) => len * (1.0 - 1.0 / rho),
            None => -(self.q[2].min(self.q[3])).exp(),
        }
    }
}

/// Weighted Levenberg-Marquardt steps on the points' distances and the prior, from `q`.
fn solve(pts: &[[f64; 2]], wt: &[f64], mut q: Params, prior_w: f64) -> Params {
    let cost = |q: &Params| {
        let e = Ellipse::new(q);
        let d: f64 = pts.iter().zip(wt).filter(|(_, w)| **w > 0.0).map(|(p, w)| w * e.residual(*p).powi(2)).sum();
        d + prior_w * (q[2] - q[3]).powi(2)
    };
    let gp = Params::new(0.0, 0.0, 1.0, -1.0, 0.0);
    let mut lambda = 1e-3;
    let mut now = cost(&q);
    for _ in 0..12 {
        let mut jtj = prior_w * gp * gp.transpose();
        let mut jtr = prior_w * (q[2] - q[3]) * gp;
        let e = Ellipse::new(&q);
        for (p, &w) in pts.iter().zip(wt).filter(|(_, w)| **w > 0.0) {
            let (r, g) = e.distance(*p);
            jtj += w * g * g.transpose();
            jtr += w * r * g;
        }
        let mut stepped = false;
        for _ in 0..6 {
            let mut a = jtj;
            for k in 0..5 {
                a[(k, k)] += lambda * (jtj[(k, k)] + 1e-9);
            }
            let Some(step) = a.lu().solve(&(-jtr)) else { break };
            let next = q + step;
            let c = cost(&next);
            if c.is_finite() && c <= now {
                let small = now - c <= 1e-9 * now.max(1e-12);
                (q, now, stepped) = (next, c, !small);
                lambda = (lambda * 0.3).max(1e-9);
                break;
            }
            lambda *= 10.0;
        }
        if !stepped {
            break;
        }
    }
    q
}

/// The ellipse `e` (px) refined under the shape prior, and the RMS distance (radial, in the unstretched
/// frame) of the points it kept (weight over 0), px; None where the ellipse is already of a citrus's
/// shape ([`PLAUSIBLE_LOG_ASPECT`]) or the refinement fails.
pub(super) fn refine_with_prior(
    pts: &[[f64; 2]],
    e: &EllipsePx,
    camera: &CameraIntrinsics,
) -> Option<(EllipsePx, f64)> {
    let s = unstretch(e.centre_px, camera);
    let c0 = Vector2::new(e.centre_px[0], e.centre_px[1]);
    let map = |p: &[f64; 2]| {
        let v = c0 + s * (Vector2::new(p[0], p[1]) - c0);
        [v[0], v[1]]
    };
    // At most 256 points, evenly spread: the fit is not sharper with more, only slower.
    let every = pts.len().div_ceil(256).max(1);
    let qs: Vec<[f64; 2]> = pts.iter().step_by(every).map(map).collect();
    let mut q = params_of(&transform(e, &s, c0)?);
    if (q[2] - q[3]).abs() <= PLAUSIBLE_LOG_ASPECT {
        return None;
    }
    // Each point kept stands for `every`.
    let prior_w = (POINT_SIGMA_PX / ASPECT_PRIOR_SIGMA).powi(2) / every as f64;
    let mut wt = vec![0.0; qs.len()];
    for _ in 0..2 {
        let e = Ellipse::new(&q);
        let r: Vec<f64> = qs.iter().map(|&p| e.residual(p)).collect();
        tukey_weights(&r, &mut wt);
        q = solve(&qs, &wt, q, prior_w);
    }
    let out = EllipsePx { centre_px: [q[0], q[1]], semi_axes_px: [q[2].exp(), q[3].exp()], angle_rad: q[4] };
    let back = transform(&out, &s.try_inverse()?, c0).filter(EllipsePx::is_finite)?;
    let (fitted, mut ss, mut n) = (Ellipse::new(&q), 0.0, 0usize);
    for (p, w) in qs.iter().zip(&wt) {
        if *w > 0.0 {
            ss += fitted.residual(*p).powi(2);
            n += 1;
        }
    }
    let rms = (ss / n.max(1) as f64).sqrt();
    (n >= 6 && rms.is_finite()).then_some((back, rms))
}

/// How far the outline `b` lies from the ellipse `a` at most, px: the radial distances to `a` of 32
/// points spread around `b` (centre, axes and angle all count).
pub(super) fn outline_shift_px(a: &EllipsePx, b: &EllipsePx) -> f64 {
    let ea = Ellipse::new(&params_of(a));
    let (s, c) = b.angle_rad.sin_cos();
    (0..32)
        .map(|k| {
            let t = k as f64 * std::f64::consts::TAU / 32.0;
            let (x, y) = (b.semi_axes_px[0] * t.cos(), b.semi_axes_px[1] * t.sin());
            ea.residual([b.centre_px[0] + c * x - s * y, b.centre_px[1] + s * x + c * y]).abs()
        })
        .fold(0.0, f64::max)
}

/// The ellipse `e` under the affine map `p -> c0 + s (p - c0)`.
fn transform(e: &EllipsePx, s: &Matrix2<f64>, c0: Vector2<f64>) -> Option<EllipsePx> {
    let (sn, cs) = e.angle_rad.sin_cos();
    let r = Matrix2::new(cs, -sn, sn, cs);
    let d = Matrix2::new(e.semi_axes_px[0].powi(-2), 0.0, 0.0, e.semi_axes_px[1].powi(-2));
    // (p - c)ᵀ M (p - c) = 1 becomes (p' - c')ᵀ S⁻ᵀ M S⁻¹ (p' - c') = 1.
    let si = s.try_inverse()?;
    let m = si.transpose() * (r * d * r.transpose()) * si;
    let c = c0 + s * (Vector2::new(e.centre_px[0], e.centre_px[1]) - c0);
    let mc = m * c;
    let k = [m[(0, 0)], 2.0 * m[(0, 1)], m[(1, 1)], -2.0 * mc[0], -2.0 * mc[1], c.dot(&mc) - 1.0];
    conic_to_ellipse(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::size_fit::fit_ellipse;

    fn cam() -> CameraIntrinsics {
        CameraIntrinsics { fx_px: 1060.0, fy_px: 1060.0, cx_px: 960.0, cy_px: 540.0, width: 1920, height: 1080 }
    }

    /// Points on the ellipse `e` for parameter angles `from..to` (rad), with a deterministic ±`jitter` px.
    fn arc(e: &EllipsePx, from: f64, to: f64, n: usize, jitter: f64) -> Vec<[f64; 2]> {
        let (s, c) = e.angle_rad.sin_cos();
        (0..n)
            .map(|i| {
                let t = from + (to - from) * i as f64 / (n - 1) as f64;
                let k = 1.0 + jitter * ((i * 7919 % 13) as f64 / 6.0 - 1.0) / e.semi_axes_px[0];
                let (x, y) = (e.semi_axes_px[0] * t.cos() * k, e.semi_axes_px[1] * t.sin() * k);
                [e.centre_px[0] + c * x - s * y, e.centre_px[1] + s * x + c * y]
            })
            .collect()
    }

    fn aspect(e: &EllipsePx) -> f64 {
        e.semi_axes_px[0].max(e.semi_axes_px[1]) / e.semi_axes_px[0].min(e.semi_axes_px[1])
    }

    #[test]
    fn unstretch_is_the_identity_at_the_principal_point_and_rounds_a_sphere_off_axis() {
        let c = cam();
        assert_eq!(unstretch([960.0, 540.0], &c), Matrix2::identity());
        // Off axis along x by tan θ = 0.75: cos θ = 0.8 along x, 1 along y.
        let s = unstretch([960.0 + 0.75 * 1060.0, 540.0], &c);
        assert!((s[(0, 0)] - 0.8).abs() < 1e-12 && (s[(1, 1)] - 1.0).abs() < 1e-12);
        assert!(s[(0, 1)].abs() < 1e-12 && s[(1, 0)].abs() < 1e-12);
    }

    #[test]
    fn transform_there_and_back_is_the_identity() {
        let e = EllipsePx { centre_px: [1300.0, 700.0], semi_axes_px: [60.0, 45.0], angle_rad: 0.4 };
        let s = unstretch(e.centre_px, &cam());
        let c0 = Vector2::new(1300.0, 700.0);
        let back = transform(&transform(&e, &s, c0).unwrap(), &s.try_inverse().unwrap(), c0).unwrap();
        for k in 0..2 {
            assert!((back.centre_px[k] - e.centre_px[k]).abs() < 1e-6);
            assert!((back.semi_axes_px[k] - e.semi_axes_px[k]).abs() < 1e-6);
        }
        let da = (back.angle_rad - e.angle_rad).rem_euclid(std::f64::consts::PI);
        assert!(da.min(std::f64::consts::PI - da) < 1e-6, "angle {}", back.angle_rad);
    }

    #[test]
    fn distance_gradient_matches_finite_differences() {
        let q = Params::new(10.0, -4.0, 50f64.ln(), 40f64.ln(), 0.3);
        for p in [[70.0, 5.0], [-20.0, 30.0], [12.0, -50.0]] {
            let (d, g) = Ellipse::new(&q).distance(p);
            assert_eq!(d, Ellipse::new(&q).residual(p));
            for k in 0..5 {
                let mut h = q;
                h[k] += 1e-6;
                let num = (Ellipse::new(&h).residual(p) - d) / 1e-6;
                assert!((num - g[k]).abs() < 1e-4, "d/dq{k}: {num} vs {}", g[k]);
            }
        }
    }

    #[test]
    fn a_short_arc_of_a_circle_comes_back_near_round() {
        // A circle (r 50 px) near the principal point, only 120° of it seen, the points jittered by 1.5 px:
        // the unconstrained conic stretches (aspect 1.43 here), the prior holds it near round.
        let truth = EllipsePx { centre_px: [980.0, 560.0], semi_axes_px: [50.0, 50.0], angle_rad: 0.0 };
        let pts = arc(&truth, -0.3, -0.3 + 120f64.to_radians(), 300, 1.5);
        let plain = fit_ellipse(&pts).unwrap().ellipse;
        let (e, rms) = refine_with_prior(&pts, &plain, &cam()).unwrap();
        assert!(aspect(&plain) > 1.2, "plain aspect {}", aspect(&plain));
        assert!(aspect(&e) < 1.05, "prior aspect {}", aspect(&e));
        for k in 0..2 {
            assert!((e.semi_axes_px[k] - 50.0).abs() < 4.0, "{:?}", e.semi_axes_px);
        }
        assert!(rms < 1.5, "rms {rms}");
    }

    #[test]
    fn a_whole_oblate_outline_keeps_its_aspect() {
        // Aspect 0.8, all of it seen: the points outweigh the prior.
        let truth = EllipsePx { centre_px: [700.0, 400.0], semi_axes_px: [60.0, 48.0], angle_rad: 0.5 };
        let pts = arc(&truth, 0.0, std::f64::consts::TAU, 400, 0.5);
        let plain = fit_ellipse(&pts).unwrap().ellipse;
        let (e, _) = refine_with_prior(&pts, &plain, &cam()).unwrap();
        let (a, b) = (e.semi_axes_px[0].max(e.semi_axes_px[1]), e.semi_axes_px[0].min(e.semi_axes_px[1]));
        assert!((a - 60.0).abs() < 0.6 && (b - 48.0).abs() < 0.6, "{:?}", e.semi_axes_px);
    }

    #[test]
    fn off_axis_sphere_images_are_left_as_fitted() {
        // A sphere's image far off axis is stretched radially by 1/cos θ (1.25 here). The prior is on the
        // unstretched shape, round here, so the ellipse is kept as fitted; the same ellipse on the axis
        // is too long for a citrus and is refined.
        let c = cam();
        let truth = EllipsePx { centre_px: [960.0 + 0.75 * 1060.0, 540.0], semi_axes_px: [62.5, 50.0], angle_rad: 0.0 };
        let pts = arc(&truth, -1.2, 1.2, 200, 0.0);
        let plain = fit_ellipse(&pts).unwrap().ellipse;
        assert!((aspect(&plain) - 1.25).abs() < 0.01, "aspect {}", aspect(&plain));
        assert!(refine_with_prior(&pts, &plain, &c).is_none());
        let on_axis = EllipsePx { centre_px: [960.0, 540.0], ..truth };
        let pts = arc(&on_axis, -1.2, 1.2, 200, 0.0);
        let (e, _) = refine_with_prior(&pts, &fit_ellipse(&pts).unwrap().ellipse, &c).unwrap();
        assert!(aspect(&e) < 1.25, "aspect {}", aspect(&e));
    }

    #[test]
    fn a_near_round_outline_is_kept_as_fitted() {
        let e = EllipsePx { centre_px: [700.0, 400.0], semi_axes_px: [38.0, 36.0], angle_rad: 0.3 };
        let pts = arc(&e, -1.0, 1.0, 100, 0.0);
        assert!(refine_with_prior(&pts, &e, &cam()).is_none());
    }
}
