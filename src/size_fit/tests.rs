use super::*;
use crate::rng::SplitMix64;
use ellipse::{conic_to_ellipse, sampson};
use image::Luma;
use nalgebra::{Matrix3, Vector3};

pub(super) fn cam() -> CameraIntrinsics {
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
    let kinv = Matrix3::new(cam.fx_px, 0.0, cam.cx_px, 0.0, cam.fy_px, cam.cy_px, 0.0, 0.0, 1.0).try_inverse().unwrap();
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
    assert_eq!(fit_fruit(&m, crop, &none, None, &cam, &DzModel::default()).unwrap_err().reason, FitRefusal::NoDepth);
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
    let extras = FitExtras { region: &half, crcb: &m, otsu_t: 100, raw_depth_mm: &raw, others: None, raw_crcb: None };
    let f = fit_fruit(&half, crop, &depth, Some(&extras), &cam, &DzModel::default()).unwrap();
    assert!(f.occluded_share > 0.25 && f.occluded_share < 0.6, "{}", f.occluded_share);
    // Half an arc leaves the eccentricity less determined: within 0.8 mm (Algorithm 1 would give half).
    assert!(close(f.dx_mm, 2.0 * r[0], 0.8) && close(f.dy_mm, 2.0 * r[1], 0.8), "{f:?}");
    assert!(f.dz_source == DzSource::Ellipsoid && close(f.centre_mm[0], c[0], 0.5), "{f:?}");
}

#[test]
fn the_outline_along_another_fruit_is_occluded_only_where_that_fruit_is_nearer() {
    let cam = cam();
    let (c, r) = ([40.0, -30.0, 600.0], [34.0, 34.0, 32.0]);
    let (crop, full, depth) = render(&cam, c, r);
    let cut = (cam.project(c)[0] - crop.x as f64 + 0.5 * r[0] * cam.fx_px / c[2]) as u32;
    let m = GrayImage::from_fn(crop.w, crop.h, |x, y| Luma([if full.get_pixel(x, y)[0] != 0 { 200 } else { 0 }]));
    let fit = |behind: bool| {
        // Another fruit fills the crop right of `cut`: 80 mm behind (around the fruit), or in front of
        // its right part, 30 mm nearer than its front.
        let (mut region, mut others, mut raw) = (full.clone(), GrayImage::new(crop.w, crop.h), depth.clone());
        for y in 0..crop.h {
            for x in cut..crop.w {
                let i = (y * crop.w + x) as usize;
                if behind && full.get_pixel(x, y)[0] == 0 {
                    others.put_pixel(x, y, Luma([255]));
                    raw[i] = (c[2] + 80.0) as f32;
                } else if !behind {
                    region.put_pixel(x, y, Luma([0]));
                    others.put_pixel(x, y, Luma([255]));
                    raw[i] = (c[2] - r[2] - 30.0) as f32;
                }
            }
        }
        let extras = FitExtras {
            region: &region,
            crcb: &m,
            otsu_t: 100,
            raw_depth_mm: &raw,
            others: Some(&others),
            raw_crcb: None,
        };
        fit_fruit(&region, crop, &raw, Some(&extras), &cam, &DzModel::default()).unwrap()
    };
    // The fruit in front: its whole outline is silhouette, as with no neighbour at all.
    let f = fit(true);
    assert!(f.occluded_share == 0.0 && close(f.dx_mm, 2.0 * r[0], 0.15) && close(f.dy_mm, 2.0 * r[1], 0.15), "{f:?}");
    // The neighbour in front: the cut is occluded, and the rest of the outline still gives the size.
    let f = fit(false);
    assert!(f.occluded_share > 0.1 && close(f.dx_mm, 2.0 * r[0], 0.8), "{f:?}");
}

#[test]
fn a_blurred_outline_is_sized_from_the_middle_of_its_edge() {
    let cam = cam();
    let (c, r) = ([40.0, -30.0, 600.0], [34.0, 34.0, 32.0]);
    let (crop, full, depth) = render(&cam, c, r);
    // The optics blur the edge over a few pixels; a low threshold takes the region out into the blur.
    let sharp = GrayImage::from_fn(crop.w, crop.h, |x, y| Luma([if full.get_pixel(x, y)[0] != 0 { 200 } else { 0 }]));
    let m = image::imageops::blur(&sharp, 1.0);
    let region = GrayImage::from_fn(crop.w, crop.h, |x, y| Luma([if m.get_pixel(x, y)[0] > 40 { 255 } else { 0 }]));
    let fit = |raw_crcb: Option<&GrayImage>| {
        let extras = FitExtras { region: &region, crcb: &m, otsu_t: 40, raw_depth_mm: &depth, others: None, raw_crcb };
        fit_fruit(&region, crop, &depth, Some(&extras), &cam, &DzModel::default()).unwrap()
    };
    let (at_edge, at_threshold) = (fit(Some(&m)), fit(None));
    assert!(close(at_edge.dx_mm, 2.0 * r[0], 0.2) && close(at_edge.dy_mm, 2.0 * r[1], 0.2), "{at_edge:?}");
    // The region's own outline lies about 0.8 px out: over half a millimetre on each diameter.
    assert!(at_threshold.dx_mm > 2.0 * r[0] + 0.5 && at_threshold.dy_mm > 2.0 * r[1] + 0.5, "{at_threshold:?}");
}

#[test]
fn the_recovery_does_not_cross_a_blurred_gap_into_a_neighbour() {
    let cam = cam();
    let (c, r) = ([40.0, -30.0, 600.0], [34.0, 34.0, 32.0]);
    let (crop, full, depth) = render(&cam, c, r);
    // A lit neighbour at the fruit's depth fills the crop right of the fruit, two pixels of blurred
    // gap (M 60, between t_low and t) from it: only those may join.
    let [pu, pv] = cam.project(c);
    let rad = r[0] * cam.fx_px / c[2];
    let mut m = GrayImage::from_pixel(crop.w, crop.h, Luma([5]));
    let mut gap = 0;
    for y in 0..crop.h {
        for x in 0..crop.w {
            let (u, v) = ((crop.x + x) as f64, (crop.y + y) as f64);
            let d = ((u - pu).powi(2) + (v - pv).powi(2)).sqrt();
            let v = if full.get_pixel(x, y)[0] != 0 {
                200
            } else if u > pu && d < rad + 2.5 {
                gap += 1;
                60
            } else if u > pu + 0.3 * rad {
                200
            } else {
                5
            };
            m.put_pixel(x, y, Luma([v]));
        }
    }
    let raw = vec![c[2] as f32; depth.len()];
    let extras = FitExtras { region: &full, crcb: &m, otsu_t: 100, raw_depth_mm: &raw, others: None, raw_crcb: None };
    let f = fit_fruit(&full, crop, &depth, Some(&extras), &cam, &DzModel::default()).unwrap();
    assert!(gap > 20 && f.recovered_px <= gap, "{} of {gap}", f.recovered_px);
    // The gap joins, on the right half only: the outline there lies up to 2.5 px out.
    assert!(f.dx_mm < 2.0 * r[0] + 2.0 && f.dy_mm < 2.0 * r[1] + 2.0, "{f:?}");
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
    let extras =
        FitExtras { region: &region, crcb: &m, otsu_t: 100, raw_depth_mm: &depth, others: None, raw_crcb: None };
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
    assert_eq!(fit_fruit(&few, crop, &depth, None, &cam, &dz).unwrap_err().reason, FitRefusal::TooFewSilhouettePoints);
    // A line one pixel wide: collinear contour points.
    let line = GrayImage::from_fn(40, 40, |x, y| Luma([if y == 20 && (2..38).contains(&x) { 255 } else { 0 }]));
    let r = fit_fruit(&line, crop, &depth, None, &cam, &dz).unwrap_err().reason;
    assert!(matches!(r, FitRefusal::NoEllipse | FitRefusal::ImplausibleEllipse), "{r:?}");
    // A disc whose whole contour is occluded (a nearer surface all around).
    let disc = GrayImage::from_fn(40, 40, |x, y| {
        Luma([if (x as f64 - 20.0).powi(2) + (y as f64 - 20.0).powi(2) < 150.0 { 255 } else { 0 }])
    });
    let near: Vec<f32> = (0..1600).map(|i| if disc.as_raw()[i] != 0 { 600.0 } else { 400.0 }).collect();
    let ex = FitExtras { region: &disc, crcb: &disc, otsu_t: 128, raw_depth_mm: &near, others: None, raw_crcb: None };
    let e = fit_fruit(&disc, crop, &near, Some(&ex), &cam, &dz).unwrap_err();
    assert_eq!(e.reason, FitRefusal::TooFewSilhouettePoints);
    assert_eq!(e.occluded_share, Some(1.0));
    // No valid depth.
    let none = vec![f32::NAN; 1600];
    assert_eq!(fit_fruit(&disc, crop, &none, None, &cam, &dz).unwrap_err().reason, FitRefusal::NoDepth);
}

#[test]
fn depths_in_front_of_the_fruit_are_left_out_of_its_depth_fit() {
    let cam = cam();
    let (c, r) = ([40.0, -20.0, 700.0], [35.0, 35.0, 34.0]);
    let (crop, m, mut depth) = render(&cam, c, r);
    // A leaf 50 mm in front of the fruit, over a disc of half its radius left of its centre, that the
    // region took in (hole filling does): its depths are in I_C.
    let p = cam.project(c);
    let rho = r[0] * cam.fx_px / c[2];
    let (lu, lv) = (p[0] - crop.x as f64 - 0.3 * rho, p[1] - crop.y as f64);
    for y in 0..crop.h {
        for x in 0..crop.w {
            if (x as f64 - lu).hypot(y as f64 - lv) <= 0.5 * rho {
                depth[(y * crop.w + x) as usize] = (c[2] - r[2] - 50.0) as f32;
            }
        }
    }
    let f = fit_fruit(&m, crop, &depth, None, &cam, &DzModel::default()).unwrap();
    assert!(close(f.centre_mm[2], c[2], 1.0) && close(f.dz_mm, 2.0 * r[2], 1.0), "{f:?}");
    assert!(f.dz_source == DzSource::Ellipsoid && f.depth_rms_mm < 0.5, "{f:?}");
}
