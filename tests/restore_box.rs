//! Box-level restoration on the CPU: the semantics of I_V / I_in, and bad input (no depth, a single
//! valid pixel, constant depth, NaN inside the valid range, a region of 10^6 pixels).

mod common;

use citrus_loc::restore::kriging::{ESTIMATED, NO_NEIGHBOURS, OBSERVED, OUTLIER};
use citrus_loc::restore::variogram::{ModelKind, Variogram};
use citrus_loc::restore::{BoxDepth, Method, RestoreOptions, VariogramChoice, restore_box_cpu};
use image::{GrayImage, Luma};

fn disc(w: u32, h: u32, r: f64) -> GrayImage {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    GrayImage::from_fn(w, h, |x, y| {
        Luma([if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r { 255 } else { 0 }])
    })
}

fn cap(w: u32, h: u32, z0: f32, relief: f32, r: f32) -> Vec<f32> {
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32 - cx, (i / w) as f32 - cy);
            let u = (x * x + y * y) / (r * r);
            z0 - relief * (1.0 - u.min(1.0)).sqrt()
        })
        .collect()
}

#[test]
fn semantics_of_observed_targets_and_outliers() {
    let (w, h) = (40, 36);
    let region = disc(w, h, 15.0);
    let mut depth = cap(w, h, 700.0, 30.0, 15.0);
    // Hide a band, put a leaf (an outlier) and a NaN inside I_O.
    for y in 0..h {
        for x in 16..22 {
            depth[(y * w + x) as usize] = f32::NAN;
        }
    }
    depth[(18 * w + 10) as usize] = 500.0; // 200 mm in front: a leaf
    depth[(18 * w + 26) as usize] = f32::NAN;
    let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
    let r = restore_box_cpu(&b, &RestoreOptions::default()).unwrap();
    let i_leaf = (18 * w + 10) as usize;
    assert_eq!(r.flags[i_leaf] & OUTLIER, OUTLIER);
    assert_eq!(r.flags[i_leaf] & ESTIMATED, ESTIMATED, "an outlier inside I_C is restored");
    let truth = cap(w, h, 700.0, 30.0, 15.0);
    assert!((r.depth_mm[i_leaf] - truth[i_leaf]).abs() < 2.0, "{} vs {}", r.depth_mm[i_leaf], truth[i_leaf]);
    assert_eq!(r.counts.outlier_px, 1);
    #[allow(clippy::needless_range_loop)] // several parallel arrays
    for i in 0..(w * h) as usize {
        let inside = region.as_raw()[i] != 0;
        if !inside {
            assert!(r.depth_mm[i].is_nan());
            assert_eq!(r.flags[i], 0);
        } else {
            assert!(r.depth_mm[i].is_finite(), "pixel {i} of the region still missing");
            let v = r.variance_mm2.as_ref().unwrap()[i];
            if r.flags[i] & OBSERVED != 0 {
                assert_eq!(r.depth_mm[i], depth[i]);
                assert_eq!(v, 0.0);
            } else {
                assert!(v > 0.0 && v.is_finite());
            }
        }
    }
    assert_eq!(r.counts.restored_px + r.counts.valid_px, r.counts.region_px);
    // Estimates follow the smooth surface (away from the rim, where the cap's slope is unbounded).
    let est: Vec<usize> = (0..(w * h) as usize).filter(|&i| r.flags[i] & ESTIMATED != 0).collect();
    let rim = |i: usize| {
        let (x, y) = ((i as u32 % w) as f32 - 20.0, (i as u32 / w) as f32 - 18.0);
        (x * x + y * y) / 225.0 > 0.7
    };
    let worst = est.iter().filter(|&&i| !rim(i)).map(|&i| (r.depth_mm[i] - truth[i]).abs()).fold(0.0f32, f32::max);
    let mean = est.iter().map(|&i| (r.depth_mm[i] - truth[i]).abs()).sum::<f32>() / est.len() as f32;
    assert!(worst < 3.0 && mean < 1.5, "worst interior error {worst} mm, mean {mean} mm");
}

#[test]
fn no_valid_depth_is_flagged_not_a_panic() {
    let (w, h) = (20, 20);
    let region = disc(w, h, 8.0);
    for fill in [f32::NAN, 0.0, f32::INFINITY, -3.0] {
        let depth = vec![fill; (w * h) as usize];
        let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
        for m in Method::ALL {
            let r = restore_box_cpu(&b, &RestoreOptions { method: m, ..Default::default() }).unwrap();
            assert!(r.no_depth);
            assert_eq!(r.counts.valid_px, 0);
            assert_eq!(r.counts.no_neighbour_px, r.counts.region_px);
            assert!(r.depth_mm.iter().all(|d| d.is_nan()));
            assert!((0..(w * h) as usize).all(|i| region.as_raw()[i] == 0 || r.flags[i] == NO_NEIGHBOURS));
        }
    }
}

#[test]
fn single_valid_pixel_and_constant_depth() {
    let (w, h) = (24, 24);
    let region = disc(w, h, 10.0);
    let mut depth = vec![f32::NAN; (w * h) as usize];
    depth[(12 * w + 12) as usize] = 812.0;
    let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
    let r = restore_box_cpu(&b, &RestoreOptions::default()).unwrap();
    assert!(!r.no_depth);
    assert_eq!(r.variogram.as_ref().unwrap().variogram, Variogram::fallback());
    for i in 0..(w * h) as usize {
        if region.as_raw()[i] != 0 {
            assert_eq!(r.depth_mm[i], 812.0);
        }
    }
    // Constant depth: the degenerate variogram falls back, and the constant is reproduced.
    let mut depth = vec![650.0f32; (w * h) as usize];
    for y in 0..h {
        for x in 9..15 {
            depth[(y * w + x) as usize] = 0.0;
        }
    }
    let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
    for choice in [VariogramChoice::Fit(ModelKind::Gaussian), VariogramChoice::Best(ModelKind::ALL.to_vec())] {
        let r = restore_box_cpu(&b, &RestoreOptions { variogram: choice, ..Default::default() }).unwrap();
        let fit = r.variogram.as_ref().unwrap();
        assert!(fit.fallback.is_some(), "{fit:?}");
        for i in 0..(w * h) as usize {
            if region.as_raw()[i] != 0 {
                assert!((r.depth_mm[i] - 650.0).abs() < 1e-3, "{}", r.depth_mm[i]);
            }
        }
    }
}

#[test]
fn radius_leaves_far_targets_missing() {
    let (w, h) = (60, 10);
    let region = GrayImage::from_pixel(w, h, Luma([255]));
    let depth: Vec<f32> = (0..w * h).map(|i| if i % w < 10 { 900.0 + (i % w) as f32 } else { f32::NAN }).collect();
    let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
    let r = restore_box_cpu(&b, &RestoreOptions { radius_px: Some(5.0), ..Default::default() }).unwrap();
    for y in 0..h {
        for x in 10..w {
            let i = (y * w + x) as usize;
            if x <= 14 {
                assert!(r.depth_mm[i].is_finite(), "({x},{y})");
            } else {
                assert!(r.depth_mm[i].is_nan(), "({x},{y})");
                assert_eq!(r.flags[i], NO_NEIGHBOURS);
            }
        }
    }
    assert_eq!(r.counts.no_neighbour_px, (h * (w - 15)) as usize);
}

#[test]
fn a_million_pixel_region_in_linear_memory() {
    // 1000 x 1000 region, a sparse 1-in-50 grid of valid depth: 980,000 targets. An O(n^2)
    // structure would need terabytes; the grid search and sampled variogram do not.
    let (w, h) = (1000u32, 1000u32);
    let region = GrayImage::from_pixel(w, h, Luma([255]));
    let depth: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x % 10 == 0 && y % 5 == 0 { 1000.0 + 0.01 * x as f32 + 0.02 * y as f32 } else { f32::NAN }
        })
        .collect();
    let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
    let opts = RestoreOptions { k: 8, ..Default::default() };
    let t = std::time::Instant::now();
    let r = restore_box_cpu(&b, &opts).unwrap();
    println!("1e6-pixel region: {} targets in {:.2?}", r.counts.target_px, t.elapsed());
    assert_eq!(r.counts.region_px, 1_000_000);
    assert_eq!(r.counts.restored_px, r.counts.target_px);
    assert!(r.variogram.as_ref().unwrap().empirical.sampled);
    let worst = (0..(w * h) as usize)
        .map(|i| (r.depth_mm[i] - (1000.0 + 0.01 * (i as u32 % w) as f32 + 0.02 * (i as u32 / w) as f32)).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.5, "a gentle plane is followed: worst {worst} mm");
}

#[test]
fn real_realsense_holes_are_filled_or_flagged() {
    use citrus_loc::restore::depth_io::{DepthReadOptions, read_depth};
    use citrus_loc::restore::kriging::REGULARISED;
    let test = "real_realsense_holes_are_filled_or_flagged";
    let Some(p) = common::shared_data(test, "depth/kiwi_canopy_depth_mm.png") else {
        return;
    };
    let map = read_depth(&p, &DepthReadOptions::default()).unwrap();
    // A 240x200 elliptic region in the middle of the frame, over real sensor holes.
    let (x0, y0, w, h) = (520u32, 260u32, 240u32, 200u32);
    let depth = map.crop(x0, y0, w, h).unwrap();
    let region = GrayImage::from_fn(w, h, |x, y| {
        let (u, v) = ((x as f64 - 120.0) / 118.0, (y as f64 - 100.0) / 98.0);
        Luma([if u * u + v * v <= 1.0 { 255 } else { 0 }])
    });
    let missing = (0..(w * h) as usize).filter(|&i| region.as_raw()[i] != 0 && !depth[i].is_finite()).count();
    let b = BoxDepth { width: w, height: h, depth_mm: &depth, observed: &region, region: &region };
    let r = restore_box_cpu(&b, &RestoreOptions::default()).unwrap();
    let c = r.counts;
    println!(
        "{test}: {} region px, {missing} with no depth, {} outliers, {} restored, {} regularised, median {} mm, {:?}",
        c.region_px,
        c.outlier_px,
        c.restored_px,
        c.regularised_px,
        r.median_mm,
        r.variogram.as_ref().map(|f| (f.variogram, f.r2))
    );
    assert!(missing > 1000, "the region should cover real holes");
    assert_eq!(c.target_px, missing + c.outlier_px);
    assert_eq!(c.restored_px, c.target_px);
    let med = r.median_mm;
    for i in 0..(w * h) as usize {
        if region.as_raw()[i] != 0 {
            let d = r.depth_mm[i];
            assert!(d.is_finite(), "pixel {i}");
            if r.flags[i] & ESTIMATED != 0 {
                // Estimates are convex combinations of I_V up to kriging's small negative weights.
                assert!((d - med).abs() < 60.0 + 30.0, "pixel {i}: {d} vs median {med}");
            }
        } else {
            assert!(r.depth_mm[i].is_nan());
        }
    }
    assert!(r.flags.iter().filter(|&&f| f & REGULARISED != 0).count() == c.regularised_px);
}
