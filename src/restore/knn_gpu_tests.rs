//! Unit tests of the GPU kNN (`shaders/knn.wgsl`): every target's list equals the CPU's
//! `Prepared::knn_target` (same ranks, same order), on random masks with speckle (many ties) and
//! holes wider than the offset table (the far fallback), and on the restoration experiment's four
//! schemes; several boxes per batch, one of them without data.

use super::{NO_RADIUS, knn_prepared_gpu, radius_step};
use crate::gpu::GpuContext;
use crate::restore::experiment::{HideScheme, SyntheticOptions, hide_mask, synthetic_fruits};
use crate::restore::knn::Neighbours;
use crate::restore::{BoxDepth, Prepared, RestoreOptions, prepare};
use crate::rng::SplitMix64;
use image::{GrayImage, Luma};

/// A box's depth and masks (owned).
struct Scene {
    w: u32,
    h: u32,
    depth: Vec<f32>,
    observed: GrayImage,
    region: GrayImage,
}

impl Scene {
    fn prepared(&self) -> Prepared {
        let b = BoxDepth {
            width: self.w,
            height: self.h,
            depth_mm: &self.depth,
            observed: &self.observed,
            region: &self.region,
        };
        prepare(&b, &RestoreOptions::default())
    }
}

/// A `w x h` box: region = the inscribed ellipse (`ellipse`) or the whole crop, observed = region;
/// depth missing with probability `speckle` and inside the disc `hole` (cx, cy, radius px).
fn scene(rng: &mut SplitMix64, w: u32, h: u32, ellipse: bool, speckle: f64, hole: Option<(f64, f64, f64)>) -> Scene {
    let mut region = GrayImage::new(w, h);
    let mut depth = vec![f32::NAN; (w * h) as usize];
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f64, y as f64);
            let inside = !ellipse || ((fx - cx) / cx).powi(2) + ((fy - cy) / cy).powi(2) <= 1.0;
            if inside {
                region.put_pixel(x, y, Luma([255]));
            }
            let in_hole = hole.is_some_and(|(hx, hy, r)| (fx - hx).hypot(fy - hy) < r);
            if !in_hole && rng.next_f64() >= speckle {
                depth[(y * w + x) as usize] = 700.0 + (fx * 0.1).sin() as f32 * 5.0 + fy as f32 * 0.05;
            }
        }
    }
    Scene { w, h, depth, observed: region.clone(), region }
}

/// Holds the GPU lists of `boxes` (one batch) equal to the CPU's for each (k, radius); returns
/// (targets compared, of which the CPU's offset scan was not conclusive, i.e. the far fallback).
fn compare(ctx: &GpuContext, boxes: &[&Prepared], runs: &[(usize, Option<f64>)], what: &str) -> (usize, usize) {
    let (mut n, mut far) = (0, 0);
    let (mut nb, mut scan) = (Neighbours::default(), Neighbours::default());
    for &(k, r) in runs {
        let gpu = knn_prepared_gpu(ctx, boxes, k, r).expect("GPU kNN");
        assert_eq!(gpu.len(), boxes.len());
        for (bi, (p, lists)) in boxes.iter().zip(&gpu).enumerate() {
            assert_eq!(lists.len(), p.targets.len(), "{what}: box {bi}");
            let w = p.width as usize;
            for (s, (&t, got)) in p.targets.iter().zip(lists).enumerate() {
                p.knn_target(t, k, r, &mut nb);
                assert_eq!(
                    got.as_slice(),
                    &nb.idx[..nb.len],
                    "{what}: box {bi} target {s} (pixel {t}) k {k} radius {r:?}"
                );
                n += 1;
                far += !p.pixels().knn_from(t as usize % w, t as usize / w, k, r, 0, &mut scan) as usize;
            }
        }
    }
    (n, far)
}

const KS: [usize; 4] = [1, 8, 16, 32];

#[test]
fn gpu_lists_equal_the_cpu_lists_on_random_masks() {
    let Some(ctx) = crate::gpu::test_context("gpu_lists_equal_the_cpu_lists_on_random_masks") else {
        return;
    };
    let mut rng = SplitMix64(14);
    // Odd sizes; speckle (ties); a hole 60 px wide (targets beyond the 24 px table); a box without
    // data; an elliptic region with a vertical band missing.
    let mut band = scene(&mut rng, 61, 45, true, 0.2, None);
    for y in 0..band.h {
        for x in 20..26 {
            band.depth[(y * band.w + x) as usize] = f32::NAN;
        }
    }
    let scenes = [
        scene(&mut rng, 37, 23, false, 0.4, None),
        scene(&mut rng, 90, 70, false, 0.3, Some((55.0, 35.0, 30.0))),
        scene(&mut rng, 9, 7, false, 1.0, None),
        band,
    ];
    let prepared: Vec<Prepared> = scenes.iter().map(Scene::prepared).collect();
    assert_eq!((prepared[2].data_px.len(), prepared[2].targets.len()), (0, 63), "the box without data");
    let boxes: Vec<&Prepared> = prepared.iter().collect();
    for r in [None, Some(4.5), Some(40.0)] {
        let runs: Vec<(usize, Option<f64>)> = KS.iter().map(|&k| (k, r)).collect();
        let (n, far) = compare(ctx, &boxes, &runs, "random masks");
        println!("radius {r:?}: {n} targets, {far} past the offset table");
        assert!(n > 4 * 3000, "only {n} targets compared");
        if r.is_some_and(|r| r < 24.0) {
            assert_eq!(far, 0, "a radius inside the table is conclusive");
        } else {
            assert!(far > 200, "radius {r:?}: only {far} targets needed the far search");
        }
    }
}

#[test]
fn a_box_without_data_finds_nothing() {
    let Some(ctx) = crate::gpu::test_context("a_box_without_data_finds_nothing") else {
        return;
    };
    let mut rng = SplitMix64(5);
    let scenes = [scene(&mut rng, 20, 30, false, 0.5, None), scene(&mut rng, 17, 19, true, 1.0, None)];
    let prepared: Vec<Prepared> = scenes.iter().map(Scene::prepared).collect();
    let gpu = knn_prepared_gpu(ctx, &[&prepared[0], &prepared[1]], 16, None).expect("GPU kNN");
    assert!(!prepared[1].targets.is_empty() && gpu[1].len() == prepared[1].targets.len());
    assert!(gpu[1].iter().all(|l| l.is_empty()), "box without data: n_found 0 everywhere");
    assert!(gpu[0].iter().all(|l| l.len() == 16), "the box with data beside it");
}

#[test]
fn gpu_lists_equal_the_cpu_lists_on_the_four_schemes() {
    let Some(ctx) = crate::gpu::test_context("gpu_lists_equal_the_cpu_lists_on_the_four_schemes") else {
        return;
    };
    let cases = synthetic_fruits(&SyntheticOptions { count: 3, crop_px: 72, ..Default::default() });
    for scheme in HideScheme::ALL {
        // As `run_experiment` builds its boxes: the hidden pixels lose their depth.
        let scenes: Vec<Scene> = cases
            .iter()
            .map(|c| {
                let hidden = hide_mask(&c.region, scheme);
                let depth = c.depth_mm.iter().zip(hidden.as_raw()).map(|(&d, &h)| if h != 0 { f32::NAN } else { d });
                Scene {
                    w: c.width,
                    h: c.height,
                    depth: depth.collect(),
                    observed: c.region.clone(),
                    region: c.region.clone(),
                }
            })
            .collect();
        let prepared: Vec<Prepared> = scenes.iter().map(Scene::prepared).collect();
        let boxes: Vec<&Prepared> = prepared.iter().collect();
        let runs = [(1, None), (8, Some(4.5)), (16, None), (32, None), (32, Some(40.0))];
        let (n, far) = compare(ctx, &boxes, &runs, scheme.name());
        println!("{}: {n} targets, {far} past the offset table", scheme.name());
        assert!(n > 5 * 3000, "{}: only {n} targets compared", scheme.name());
    }
}

#[test]
fn the_integer_radius_test_is_the_cpus() {
    // For integer d², d2 <= r*r in f64 exactly when d2 <= floor(r*r), also where an f32 r² would
    // round up to the next integer (r = √3: r*r = 2.9999999999999996).
    assert!((3.0f64.sqrt().powi(2) as f32) == 3.0 && 3.0f64.sqrt() * 3.0f64.sqrt() < 3.0);
    let mut radii = vec![4.5, 40.0, 24.0, 0.5, 1.0, 23.99, 24.01];
    for n in 1..3000u32 {
        let s = (n as f64).sqrt();
        radii.extend([s, s.next_up(), s.next_down()]);
    }
    for r in radii {
        let step = radius_step(Some(r));
        let hi = (r * r) as u32 + 3;
        for d2 in hi.saturating_sub(6)..=hi {
            assert_eq!(d2 as f64 <= r * r, d2 <= step, "radius {r}, d² {d2}");
        }
    }
    assert_eq!(radius_step(None), NO_RADIUS);
    assert_eq!(radius_step(Some(1e6)), NO_RADIUS);
}
