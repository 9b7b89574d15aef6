//! The GPU prep (`shaders/restore_prep.wgsl`) against the CPU's `prepare` and `empirical`: the same
//! median bit for bit, the same points, targets and counts in the same order, the same pair counts
//! per lag bin, the bins' means within 1e-5 and the fitted variogram within 1e-4 (relative).

use super::{LagBin, MAX_LAGS, PrepRead, PrepSummary, box_variogram, empirical_from_bins, prepare_on_gpu};
use crate::restore::variogram::{self, EmpiricalOptions, ModelKind};
use crate::restore::{BoxDepth, RestoreOptions, VariogramChoice, prepare};
use crate::rng::SplitMix64;
use image::{GrayImage, Luma};

struct TestBox {
    w: u32,
    h: u32,
    depth: Vec<f32>,
    observed: GrayImage,
    region: GrayImage,
}

impl TestBox {
    fn as_box(&self) -> BoxDepth<'_> {
        BoxDepth {
            width: self.w,
            height: self.h,
            depth_mm: &self.depth,
            observed: &self.observed,
            region: &self.region,
        }
    }
}

/// A fruit-like box: an elliptic I_C, I_O a bit smaller, a curved surface about `z0` mm away with
/// noise, speckle holes (`holes` of the pixels, NaN or 0), and a leaf patch 100 mm nearer (outliers
/// beyond 60 mm) when `leaf`.
fn fruit(rng: &mut SplitMix64, w: u32, h: u32, z0: f64, holes: f64, leaf: bool) -> TestBox {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let (a, b) = (w as f64 * 0.45, h as f64 * 0.45);
    let mut depth = vec![f32::NAN; (w * h) as usize];
    let mut region = GrayImage::new(w, h);
    let mut observed = GrayImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let u = ((x as f64 - cx) / a).powi(2) + ((y as f64 - cy) / b).powi(2);
            if u <= 1.0 {
                region.put_pixel(x, y, Luma([255]));
                if u <= 0.8 {
                    observed.put_pixel(x, y, Luma([255]));
                }
            }
            let i = (y * w + x) as usize;
            let r = rng.next_f64();
            depth[i] = if r < holes * 0.5 {
                f32::NAN
            } else if r < holes {
                0.0
            } else if leaf && x < w / 3 && y < h / 2 {
                (z0 - 100.0 + rng.normal()) as f32
            } else {
                (z0 - 25.0 * (1.0 - u.min(1.0)).sqrt() + 2.0 * rng.normal() + 0.1 * x as f64) as f32
            };
        }
    }
    TestBox { w, h, depth, observed, region }
}

/// The batch: odd sizes, speckle, a leaf patch, a box with no valid depth, a small box (every pair),
/// large ones (sampled pairs), whose valid counts are both even and odd (checked).
fn batch() -> Vec<TestBox> {
    let mut rng = SplitMix64(0x9e1);
    let mut boxes = vec![
        fruit(&mut rng, 37, 29, 812.0, 0.2, true),
        fruit(&mut rng, 13, 11, 640.0, 0.1, false),
        fruit(&mut rng, 101, 77, 1240.0, 0.3, true),
        fruit(&mut rng, 24, 20, 455.0, 0.05, false),
        fruit(&mut rng, 9, 7, 700.0, 1.0, false), // no valid depth
        fruit(&mut rng, 290, 230, 900.0, 0.25, true),
        fruit(&mut rng, 2, 3, 500.0, 0.0, false),
    ];
    // A large box with an even count of valid pixels in I_O (whatever the valid range of the
    // tests, 300..1200 mm included): the median averages two radix selects.
    let mut even = fruit(&mut rng, 61, 47, 700.0, 0.15, true);
    let valid: Vec<usize> = (0..even.depth.len())
        .filter(|&i| even.observed.as_raw()[i] != 0 && even.depth[i].is_finite() && even.depth[i] > 0.0)
        .collect();
    if valid.len() % 2 == 1 {
        even.depth[valid[valid.len() / 2]] = f32::NAN;
    }
    boxes.push(even);
    // A box whose single valid pixel sits in a region without any other depth.
    let mut one = fruit(&mut rng, 5, 5, 500.0, 1.0, false);
    one.depth[12] = 501.5;
    boxes.push(one);
    boxes
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-12)
}

/// Runs the batch on the GPU and compares every box with the CPU; returns the read-back.
fn compare(test: &str, opts: &RestoreOptions) -> Option<PrepRead> {
    let ctx = crate::gpu::test_context(test)?;
    let tb = batch();
    let boxes: Vec<BoxDepth> = tb.iter().map(|b| b.as_box()).collect();
    let g = prepare_on_gpu(ctx, &boxes, opts).expect("GPU prep");
    let (mut even, mut odd, mut sampled, mut all_pairs) = (0, 0, 0, 0);
    for (bi, b) in boxes.iter().enumerate() {
        let p = prepare(b, opts);
        let s = &g.summary[bi];
        let off = g.offsets[bi] as usize;
        let n_px = (b.width * b.height) as usize;
        // Median, bit for bit.
        if p.median_mm.is_nan() {
            assert!(s.median.is_nan(), "{test}: box {bi}: median {} on the GPU, none on the CPU", s.median);
        } else {
            assert_eq!(s.median.to_bits(), p.median_mm.to_bits(), "{test}: box {bi}: median");
        }
        let c = &p.counts;
        assert_eq!(
            (s.n_points, s.n_targets, s.n_observed, s.n_region, s.n_valid, s.n_outlier),
            (
                c.valid_px as u32,
                c.target_px as u32,
                c.observed_px as u32,
                c.region_px as u32,
                (c.valid_px + c.outlier_px) as u32,
                c.outlier_px as u32
            ),
            "{test}: box {bi}: counts"
        );
        let nv = c.valid_px + c.outlier_px;
        if nv > 100 {
            if nv.is_multiple_of(2) { even += 1 } else { odd += 1 }
        }
        // Map, points (centred on the summary's centre) and targets, in the CPU's order.
        let mut want_map = vec![u32::MAX; n_px];
        for (r, &px) in p.data_px.iter().enumerate() {
            want_map[px as usize] = r as u32;
        }
        assert_eq!(&g.map[off..off + n_px], &want_map[..], "{test}: box {bi}: map");
        assert_eq!(&g.targets[off..off + p.targets.len()], &p.targets[..], "{test}: box {bi}: targets");
        if p.data_px.is_empty() {
            assert_eq!(s.centre, 0.0);
        } else {
            assert!(rel(s.centre as f64, p.centre()) < 1e-6, "{test}: box {bi}: centre {} vs {}", s.centre, p.centre());
        }
        for (r, &px) in p.data_px.iter().enumerate() {
            let (x, y) = (px % b.width, px / b.width);
            let want = [x as f32, y as f32, b.depth_mm[px as usize] - s.centre, 0.0];
            assert_eq!(g.points[off + r], want, "{test}: box {bi}: point {r}");
        }
        if !p.data_px.is_empty() {
            let xs: Vec<u32> = p.data_px.iter().map(|&q| q % b.width).collect();
            let ys: Vec<u32> = p.data_px.iter().map(|&q| q / b.width).collect();
            let bb = (xs.iter().min(), ys.iter().min(), xs.iter().max(), ys.iter().max());
            assert_eq!((Some(&s.x0), Some(&s.y0), Some(&s.x1), Some(&s.y1)), bb, "{test}: box {bi}: bbox");
        }
        // The bins.
        let bins = &g.bins[bi * MAX_LAGS..(bi + 1) * MAX_LAGS];
        compare_bins(test, bi, &p, s, bins, opts);
        let n = p.data_px.len() as u128;
        if n >= 2 {
            if n * (n - 1) / 2 > opts.empirical.max_pairs as u128 { sampled += 1 } else { all_pairs += 1 }
        }
    }
    assert!(even > 0 && odd > 0, "{test}: even {even}, odd {odd} valid counts over 100");
    assert!(sampled > 0 && all_pairs > 0, "{test}: sampled {sampled}, all pairs {all_pairs}");
    Some(g)
}

fn compare_bins(
    test: &str,
    bi: usize,
    p: &crate::restore::Prepared,
    s: &PrepSummary,
    bins: &[LagBin],
    opts: &RestoreOptions,
) {
    let xs: Vec<f64> = (0..p.grid.len() as u32).map(|i| p.grid.x(i)).collect();
    let ys: Vec<f64> = (0..p.grid.len() as u32).map(|i| p.grid.y(i)).collect();
    let cpu = variogram::empirical(&xs, &ys, &p.data_z, &opts.empirical);
    let gpu = empirical_from_bins(s, bins, &opts.empirical);
    assert_eq!(gpu.pairs, cpu.pairs, "{test}: box {bi}: pairs per bin");
    assert_eq!((gpu.sampled, gpu.max_lag_px), (cpu.sampled, cpu.max_lag_px), "{test}: box {bi}");
    for (k, ((gl, cl), (gg, cg))) in
        gpu.lag_px.iter().zip(&cpu.lag_px).zip(gpu.gamma_mm2.iter().zip(&cpu.gamma_mm2)).enumerate()
    {
        assert!(rel(*gl, *cl) < 1e-5, "{test}: box {bi}: bin {k}: lag {gl} vs {cl}");
        assert!(rel(*gg, *cg) < 1e-5, "{test}: box {bi}: bin {k}: gamma {gg} vs {cg}");
    }
    assert!(
        bins[opts.empirical.n_lags..].iter().all(|b| *b == LagBin::default()),
        "{test}: box {bi}: bins past n_lags"
    );
    let (fc, fg) = (crate::restore::box_variogram(p, opts), box_variogram(s, bins, opts));
    assert_eq!(fc.variogram.kind(), fg.variogram.kind(), "{test}: box {bi}");
    assert_eq!(fc.fallback.is_some(), fg.fallback.is_some(), "{test}: box {bi}");
    for (a, b) in fc.variogram.params().iter().zip(fg.variogram.params()) {
        assert!(
            rel(*a, b) < 1e-4 || (a - b).abs() < 1e-9,
            "{test}: box {bi}: {:?} vs {:?}",
            fc.variogram,
            fg.variogram
        );
    }
}

#[test]
fn prep_matches_the_cpu_with_default_options() {
    let opts = RestoreOptions::default();
    let Some(a) = compare("prep_matches_the_cpu_with_default_options", &opts) else { return };
    // Deterministic: a second run gives the same bits (the points slots past each box's n_points
    // are not written and may hold anything).
    let b = compare("prep_matches_the_cpu_with_default_options", &opts).expect("second run");
    let bytes = |r: &PrepRead| -> (Vec<u8>, Vec<u8>) {
        (bytemuck::cast_slice(&r.summary).to_vec(), bytemuck::cast_slice(&r.bins).to_vec())
    };
    assert!(bytes(&a) == bytes(&b), "two runs differ in their summaries or bins");
    for (bi, s) in a.summary.iter().enumerate() {
        let r = a.offsets[bi] as usize..a.offsets[bi] as usize + s.n_points as usize;
        let (pa, pb): (&[u8], &[u8]) = (bytemuck::cast_slice(&a.points[r.clone()]), bytemuck::cast_slice(&b.points[r]));
        assert!(pa == pb, "box {bi}: two runs differ in their points");
    }
}

#[test]
fn prep_matches_the_cpu_without_outlier_band() {
    let opts = RestoreOptions {
        outlier_mm: None,
        variogram: VariogramChoice::Best(ModelKind::ALL.to_vec()),
        ..Default::default()
    };
    compare("prep_matches_the_cpu_without_outlier_band", &opts);
}

#[test]
fn prep_matches_the_cpu_with_a_given_max_lag_and_more_bins() {
    let opts = RestoreOptions {
        outlier_mm: Some(35.0),
        empirical: EmpiricalOptions { n_lags: 64, max_lag_px: Some(17.3), max_pairs: 5000, seed: 77 },
        valid_range: crate::restore::depth_io::ValidRange { min_mm: 300.0, max_mm: 1200.0 },
        ..Default::default()
    };
    compare("prep_matches_the_cpu_with_a_given_max_lag_and_more_bins", &opts);
}

#[test]
fn too_many_lags_is_an_error() {
    let opts =
        RestoreOptions { empirical: EmpiricalOptions { n_lags: 65, ..Default::default() }, ..Default::default() };
    assert!(super::PrepParams::new(1, &opts).is_err());
}
