//! The device restoration chain (prep, neighbour search and kriging on the device) against the CPU
//! reference: max abs difference ≤ 0.05 mm for depth in 300..1500 mm, the same flags and counts.

use super::{Limits, restore_batch_gpu_in};
use crate::restore::variogram::{ModelKind, Variogram};
use crate::restore::{BoxDepth, RestoreOptions, VariogramChoice, restore_box_cpu};
use crate::rng::SplitMix64;
use image::{GrayImage, Luma};

struct Fruit {
    w: u32,
    h: u32,
    depth: Vec<f32>,
    observed: GrayImage,
    region: GrayImage,
}

/// A random fruit-like box: an elliptic cap whose surface lies 300..1500 mm away, noise, a random band of missing
/// depth, random holes, a leaf (outlier) patch, and I_O a bit smaller than I_C.
fn fruit(rng: &mut SplitMix64) -> Fruit {
    let w = 24 + rng.below(60) as u32;
    let h = 24 + rng.below(60) as u32;
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let (a, b) = (w as f64 * (0.35 + 0.1 * rng.next_f64()), h as f64 * (0.35 + 0.1 * rng.next_f64()));
    let z0 = 350.0 + 1150.0 * rng.next_f64(); // surface within 300..1500 mm
    let relief = 20.0 + 25.0 * rng.next_f64();
    let band = (rng.below(w as usize) as u32, 2 + rng.below(10) as u32);
    let mut depth = vec![f32::NAN; (w * h) as usize];
    let mut region = GrayImage::new(w, h);
    let mut observed = GrayImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let u = ((x as f64 - cx) / a).powi(2) + ((y as f64 - cy) / b).powi(2);
            if u <= 1.0 {
                region.put_pixel(x, y, Luma([255]));
                if u <= 0.85 {
                    observed.put_pixel(x, y, Luma([255]));
                }
            }
            let i = (y * w + x) as usize;
            let missing = (x >= band.0 && x < band.0 + band.1) || rng.next_f64() < 0.15;
            if !missing {
                let z = z0 - relief * (1.0 - u.min(1.0)).sqrt() + 1.5 * rng.normal();
                depth[i] = if rng.next_f64() < 0.02 { (z - 150.0) as f32 } else { z as f32 };
            }
        }
    }
    Fruit { w, h, depth, observed, region }
}

/// Compares the paths; returns (targets, targets the kernel handed back for an f64 solve).
fn compare(test: &str, opts: &RestoreOptions, n_boxes: usize, seed: u64) -> (usize, usize) {
    let Some(ctx) = crate::gpu::test_context(test) else {
        return (0, 0);
    };
    let mut rng = SplitMix64(seed);
    let fruits: Vec<Fruit> = (0..n_boxes).map(|_| fruit(&mut rng)).collect();
    // One box with no valid depth at all rides along.
    let empty_region = GrayImage::from_pixel(9, 7, Luma([255]));
    let empty_depth = vec![f32::NAN; 63];
    let mut boxes: Vec<BoxDepth> = fruits
        .iter()
        .map(|f| BoxDepth { width: f.w, height: f.h, depth_mm: &f.depth, observed: &f.observed, region: &f.region })
        .collect();
    boxes.push(BoxDepth {
        width: 9,
        height: 7,
        depth_mm: &empty_depth,
        observed: &empty_region,
        region: &empty_region,
    });
    let whole = Limits { max_px: u64::MAX, max_list_bytes: ctx.max_binding_bytes() };
    let (gpu, checks) = restore_batch_gpu_in(ctx, &boxes, opts, whole).expect("GPU batch");
    let mut worst = 0.0f32;
    let mut worst_var = 0.0f32;
    let mut targets = 0;
    for (bi, (b, g)) in boxes.iter().zip(&gpu).enumerate() {
        let c = restore_box_cpu(b, opts).expect("CPU");
        assert_eq!(c.flags, g.flags, "{test}: box {bi}: flags differ");
        assert_eq!(c.counts, g.counts, "{test}: box {bi}");
        assert_eq!(c.no_depth, g.no_depth);
        targets += c.counts.target_px;
        let (cv, gv) = (c.variance_mm2.as_ref().unwrap(), g.variance_mm2.as_ref().unwrap());
        for i in 0..c.depth_mm.len() {
            let (a, b2) = (c.depth_mm[i], g.depth_mm[i]);
            assert_eq!(a.is_nan(), b2.is_nan(), "{test}: box {bi} pixel {i}");
            if a.is_finite() {
                worst = worst.max((a - b2).abs());
                worst_var = worst_var.max((cv[i] - gv[i]).abs() / cv[i].max(1.0));
            }
        }
    }
    println!(
        "{test}: {} boxes, {targets} targets ({checks} re-solved in f64), max |GPU - CPU| = {worst:.5} mm, variance rel {worst_var:.2e}",
        boxes.len()
    );
    assert!(worst <= 0.05, "{test}: max abs difference {worst} mm");
    assert!(worst_var <= 1e-2, "{test}: variance relative difference {worst_var}");
    (targets, checks)
}

#[test]
fn gpu_matches_cpu_fitted_spherical() {
    let (targets, checks) = compare("gpu_matches_cpu_fitted_spherical", &RestoreOptions::default(), 12, 1);
    // The default configuration is solved on the GPU, not handed back.
    assert!(checks * 100 <= targets, "{checks} of {targets} targets re-solved in f64");
}

#[test]
fn gpu_matches_cpu_every_model_and_k() {
    let models = [
        Variogram::Exponential { psill: 40.0, range: 30.0, nugget: 1.0 },
        Variogram::Gaussian { psill: 80.0, range: 25.0, nugget: 2.0 },
        Variogram::Linear { slope: 2.0, nugget: 0.5 },
        Variogram::Power { scale: 1.2, exponent: 1.5, nugget: 0.3 },
    ];
    for (i, v) in models.into_iter().enumerate() {
        let opts = RestoreOptions { variogram: VariogramChoice::Fixed(v), k: [8, 16, 32, 12][i], ..Default::default() };
        compare(&format!("gpu_matches_cpu_{:?}", v.kind()).to_lowercase(), &opts, 4, 10 + i as u64);
    }
    // The smallest systems the generated solve has: none (k = 1), one and two unknowns.
    for k in 1..=3 {
        compare(&format!("gpu_matches_cpu_k{k}"), &RestoreOptions { k, ..Default::default() }, 4, 20 + k as u64);
    }
    let opts = RestoreOptions {
        variogram: VariogramChoice::Best(ModelKind::ALL.to_vec()),
        radius_px: Some(4.0),
        ..Default::default()
    };
    compare("gpu_matches_cpu_best_with_radius", &opts, 4, 99);
}

#[test]
fn gpu_matches_cpu_when_systems_are_regularised() {
    // A gaussian model without nugget and a long range: the systems are ill-conditioned, both
    // paths must regularise the same targets.
    let v = Variogram::Gaussian { psill: 200.0, range: 80.0, nugget: 0.0 };
    let opts = RestoreOptions { variogram: VariogramChoice::Fixed(v), ..Default::default() };
    let (targets, checks) = compare("gpu_matches_cpu_when_systems_are_regularised", &opts, 4, 5);
    assert!(checks > 0 || targets == 0, "an ill-conditioned model must be handed back");
}

/// A batch whose neighbour lists exceed a binding is restored in one pair of submissions, its lists
/// bound a window of boxes at a time; one over the pixel limit in chunks of boxes; both with the
/// results of one whole batch. A single box over either limit is an error naming the box.
#[test]
fn gpu_splits_batches_over_the_binding_limit() {
    if crate::gpu::test_context("gpu_splits_batches_over_the_binding_limit").is_none() {
        return;
    }
    // A context of its own: the submissions counted are this test's only.
    let own = crate::gpu::GpuContext::new().expect("a second context on the adapter");
    let ctx = &own;
    let mut rng = SplitMix64(7);
    let fruits: Vec<Fruit> = (0..5).map(|_| fruit(&mut rng)).collect();
    let boxes: Vec<BoxDepth> = fruits
        .iter()
        .map(|f| BoxDepth { width: f.w, height: f.h, depth_mm: &f.depth, observed: &f.observed, region: &f.region })
        .collect();
    let opts = RestoreOptions { k: 32, ..Default::default() };
    let largest = fruits.iter().map(|f| (f.w * f.h) as u64).max().unwrap();
    let device = ctx.max_binding_bytes();
    let key = |r: &crate::restore::RestoredBox| {
        (r.depth_mm.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), r.flags.clone(), r.counts)
    };
    let run = |limits: Limits| {
        let before = ctx.counters();
        let out = restore_batch_gpu_in(ctx, &boxes, &opts, limits).map(|(o, _)| o);
        (out, ctx.counters().since(&before).submissions)
    };
    let (whole, subs) = run(Limits { max_px: u64::MAX, max_list_bytes: device });
    let whole = whole.expect("one batch");
    assert_eq!(subs, 2);
    // Lists bound one or two boxes at a time: still two submissions.
    let list_bytes =
        (largest * 32 * 4).next_multiple_of(ctx.storage_offset_alignment()) + ctx.storage_offset_alignment();
    let (windowed, subs) = run(Limits { max_px: u64::MAX, max_list_bytes: list_bytes });
    assert!(windowed.expect("windows").iter().map(key).eq(whole.iter().map(key)), "windowed results differ");
    assert_eq!(subs, 2, "windows share the submissions");
    let windows = super::list_windows(
        &super::pack_host(&boxes).unwrap().layout.infos,
        0,
        32,
        list_bytes,
        ctx.storage_offset_alignment(),
    )
    .unwrap();
    assert!(windows.len() >= 3, "{} windows", windows.len());
    let (split, subs) = run(Limits { max_px: largest, max_list_bytes: device });
    assert!(split.expect("chunks").iter().map(key).eq(whole.iter().map(key)), "chunked results differ");
    assert!(subs > 2 && subs % 2 == 0 && subs <= 2 * boxes.len() as u64, "two submissions a chunk: {subs}");
    let err = run(Limits { max_px: largest - 1, max_list_bytes: device }).0.expect_err("a box over the limit");
    assert!(err.to_string().contains("box") && err.to_string().contains("limit"), "{err}");
    let err = run(Limits { max_px: u64::MAX, max_list_bytes: 1024 }).0.expect_err("lists over the limit");
    assert!(err.to_string().contains("box 0") && err.to_string().contains("binding limit"), "{err}");
}
