//! Kriging benchmark: a 160x160 fruit crop with about half of its fruit pixels missing (a central
//! band, ~9,000 solves, k = 16) on the CPU and the GPU; then the cost against missing pixels (1k,
//! 10k, 100k) and against k (8, 16, 32). At the end the PyKrige peer (scripts/bench_pykrige.py)
//! runs on exactly the same points and variogram, and compares its estimates with ours.
//!
//! `cargo bench --bench krige -- --warm-up-time 1 --measurement-time 5 --sample-size 10`
//! (`KRIGE_BENCH_NO_PEER=1` skips the peer).

use citrus_loc::Backend;
use citrus_loc::restore::experiment::{HideScheme, hide_mask};
use citrus_loc::restore::variogram::Variogram;
use citrus_loc::restore::{BoxDepth, RestoreOptions, VariogramChoice, restore_batch, restore_box_cpu};
use criterion::{BenchmarkId, Criterion};
use image::{GrayImage, Luma};
use std::hint::black_box;

const VARIOGRAM: Variogram = Variogram::Spherical { psill: 180.0, range: 60.0, nugget: 2.0 };

struct Crop {
    size: u32,
    depth: Vec<f32>,
    region: GrayImage,
}

/// A fruit of radius r px (cap of relief 40 mm at 800 mm, noise 1.5 mm) in a square crop, the
/// central vertical band (half of the fruit) hidden, or, with `random_holes`, half of its pixels at
/// random (the same hole structure at every size, for the scaling runs).
fn crop(r: f64, random_holes: bool) -> Crop {
    let size = (2.0 * r + 8.0).ceil() as u32;
    let c = size as f64 / 2.0;
    let mut rng = citrus_loc::rng::SplitMix64(160);
    let region = GrayImage::from_fn(size, size, |x, y| {
        Luma([if (x as f64 - c).powi(2) + (y as f64 - c).powi(2) <= r * r { 255 } else { 0 }])
    });
    let hidden = hide_mask(&region, HideScheme::VerticalBand);
    let depth = (0..size * size)
        .map(|i| {
            let (x, y) = ((i % size) as f64 - c, (i / size) as f64 - c);
            let u = (x * x + y * y) / (r * r);
            let hide = if random_holes { rng.next_f64() < 0.5 } else { hidden.as_raw()[i as usize] != 0 };
            if u > 1.0 || hide { f32::NAN } else { (800.0 - 40.0 * (1.0 - u).sqrt() + 1.5 * rng.normal()) as f32 }
        })
        .collect();
    Crop { size, depth, region }
}

fn opts(k: usize, threads: usize) -> RestoreOptions {
    RestoreOptions { k, threads, variogram: VariogramChoice::Fixed(VARIOGRAM), outlier_mm: None, ..Default::default() }
}

fn boxed(c: &Crop) -> BoxDepth<'_> {
    BoxDepth { width: c.size, height: c.size, depth_mm: &c.depth, observed: &c.region, region: &c.region }
}

/// Writes the 160-px case and our CPU estimates for the peer script.
fn write_peer_case(c: &Crop, path: &std::path::Path) {
    let r = restore_box_cpu(&boxed(c), &opts(16, 1)).expect("restore");
    let w = c.size as usize;
    let (mut dx, mut dy, mut dz, mut qx, mut qy, mut qz) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    for i in 0..w * w {
        if c.region.as_raw()[i] == 0 {
            continue;
        }
        if c.depth[i].is_finite() {
            dx.push((i % w) as f64);
            dy.push((i / w) as f64);
            dz.push(c.depth[i] as f64);
        } else {
            qx.push((i % w) as f64);
            qy.push((i / w) as f64);
            qz.push(r.depth_mm[i] as f64);
        }
    }
    let doc = serde_json::json!({
        "variogram_model": "spherical", "variogram_parameters": {"psill": 180.0, "range": 60.0, "nugget": 2.0},
        "k": 16, "x": dx, "y": dy, "z": dz, "qx": qx, "qy": qy, "citrus_loc_z": qz,
    });
    std::fs::create_dir_all(path.parent().unwrap()).expect("mkdir");
    std::fs::write(path, doc.to_string()).expect("write case");
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let base = crop(76.0, false);
    let targets = restore_box_cpu(&boxed(&base), &opts(16, 1)).unwrap().counts.target_px;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!("160x160 crop: {targets} targets; {cores} cores");
    let mut g = c.benchmark_group("krige_160x160");
    for (name, threads) in [("cpu_1_thread", 1), ("cpu_all_cores", 0)] {
        let o = opts(16, threads);
        g.bench_function(BenchmarkId::new(name, format!("{targets}_targets_k16")), |b| {
            b.iter(|| black_box(restore_box_cpu(&boxed(&base), &o).unwrap()))
        });
    }
    let o = RestoreOptions { backend: Backend::Gpu, ..opts(16, 0) };
    match restore_batch(&[boxed(&base)], &o) {
        Ok((_, used)) => {
            println!("GPU adapter: {}", used.adapter);
            g.bench_function(BenchmarkId::new("gpu", format!("{targets}_targets_k16")), |b| {
                b.iter(|| black_box(restore_batch(&[boxed(&base)], &o).unwrap()))
            });
            // Eight such boxes in one batch (one dispatch).
            let batch: Vec<BoxDepth> = (0..8).map(|_| boxed(&base)).collect();
            g.bench_function(BenchmarkId::new("gpu_batch8", format!("{}_targets_k16", 8 * targets)), |b| {
                b.iter(|| black_box(restore_batch(&batch, &o).unwrap()))
            });
        }
        Err(e) => println!("SKIP GPU bench: {e}"),
    }
    g.finish();
    let mut g = c.benchmark_group("krige_cpu_1_thread_vs_missing");
    for r in [25.0, 80.0, 252.0] {
        let cr = crop(r, true);
        let n = restore_box_cpu(&boxed(&cr), &opts(16, 1)).unwrap().counts.target_px;
        g.bench_function(BenchmarkId::from_parameter(format!("{n}_targets")), |b| {
            b.iter(|| black_box(restore_box_cpu(&boxed(&cr), &opts(16, 1)).unwrap()))
        });
    }
    g.finish();
    let mut g = c.benchmark_group("krige_cpu_1_thread_vs_k");
    for k in [8, 16, 32] {
        g.bench_function(BenchmarkId::from_parameter(format!("k{k}")), |b| {
            b.iter(|| black_box(restore_box_cpu(&boxed(&base), &opts(k, 1)).unwrap()))
        });
    }
    g.finish();
    c.final_summary();

    if std::env::var_os("KRIGE_BENCH_NO_PEER").is_some() {
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let case = root.join("target").join("krige_bench").join("case160.json");
    write_peer_case(&base, &case);
    let status =
        std::process::Command::new("python3").arg(root.join("scripts").join("bench_pykrige.py")).arg(&case).status();
    match status {
        Ok(s) if s.success() => {}
        Ok(s) => println!("SKIP PyKrige peer: exited with {s}"),
        Err(e) => println!("SKIP PyKrige peer: {e}"),
    }
}
