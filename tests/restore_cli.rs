//! `citrus-loc restore` and `citrus-loc eval restore` end to end, and the depth readers on files
//! (16-bit PNG, f32 TIFF, .npy f32/f64 in mm or m), including the real RealSense depth (SKIP where
//! absent).

mod common;

use citrus_loc::restore::depth_io::{
    DepthFormat, DepthReadOptions, DepthUnits, ValidRange, decode_npy, encode_npy_f64, read_depth, write_depth_png_u16,
    write_npy_f32, write_tiff_f32,
};
use image::{GrayImage, Luma};
use std::path::PathBuf;
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_restore_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
}

/// A 50x40 depth map: a cap at 900 mm inside a disc, a hole band, a leaf; and its region mask.
fn scene() -> (u32, u32, Vec<f32>, GrayImage) {
    let (w, h) = (50u32, 40u32);
    let region = GrayImage::from_fn(w, h, |x, y| {
        let (dx, dy) = (x as f32 - 25.0, y as f32 - 20.0);
        Luma([if dx * dx + dy * dy <= 15.0 * 15.0 { 255 } else { 0 }])
    });
    let depth = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32 - 25.0, (i / w) as f32 - 20.0);
            if (-3.0..3.0).contains(&x) {
                0.0
            } else {
                900.0 - 30.0 * (1.0 - ((x * x + y * y) / 225.0).min(1.0)).sqrt()
            }
        })
        .collect();
    (w, h, depth, region)
}

#[test]
fn depth_readers_agree_across_formats_and_units() {
    let d = tmp("formats");
    let (w, h, depth, _) = scene();
    let png = d.join("d.png");
    write_depth_png_u16(&png, w, h, &depth).unwrap();
    let a = read_depth(&png, &DepthReadOptions::default()).unwrap();
    assert_eq!((a.width, a.height, a.format), (w, h, DepthFormat::PngU16));
    let rounded: Vec<f32> = depth.iter().map(|v| if *v > 0.0 { v.round() } else { f32::NAN }).collect();
    let same = |x: &[f32], y: &[f32], tol: f32| {
        x.iter().zip(y).all(|(p, q)| (p.is_nan() && q.is_nan()) || (p - q).abs() <= tol)
    };
    assert!(same(&a.depth_mm, &rounded, 0.0));
    assert_eq!(a.missing, depth.iter().filter(|v| **v == 0.0).count());
    // TIFF f32 in metres.
    let tif = d.join("d.tif");
    let metres: Vec<f32> = depth.iter().map(|v| v / 1000.0).collect();
    write_tiff_f32(&tif, w, h, &metres).unwrap();
    let o = DepthReadOptions { units: DepthUnits::M, ..Default::default() };
    let b = read_depth(&tif, &o).unwrap();
    assert_eq!(b.format, DepthFormat::TiffF32);
    let mm: Vec<f32> = depth.iter().map(|v| if *v > 0.0 { *v } else { f32::NAN }).collect();
    assert!(same(&b.depth_mm, &mm, 1e-3));
    // npy f32 (mm) and f64 (m), with a scale.
    let npy = d.join("d.npy");
    write_npy_f32(&npy, w, h, &depth).unwrap();
    assert!(same(&read_depth(&npy, &DepthReadOptions::default()).unwrap().depth_mm, &mm, 0.0));
    let npy64 = d.join("d64.npy");
    let cm: Vec<f64> = depth.iter().map(|v| *v as f64 / 10.0).collect();
    std::fs::write(&npy64, encode_npy_f64(&[h as usize, w as usize], &cm)).unwrap();
    let c = read_depth(&npy64, &DepthReadOptions { scale: 10.0, ..Default::default() }).unwrap();
    assert_eq!(c.format, DepthFormat::NpyF64);
    assert!(same(&c.depth_mm, &mm, 1e-3));
    // Valid range: everything under 880 mm becomes missing.
    let r = read_depth(
        &npy,
        &DepthReadOptions { valid_range: ValidRange { min_mm: 880.0, max_mm: 1e4 }, ..Default::default() },
    )
    .unwrap();
    assert!(r.depth_mm.iter().all(|v| v.is_nan() || *v > 880.0));
    assert!(r.missing > a.missing);
    // Bad files are errors naming the file.
    std::fs::write(d.join("bad.npy"), b"not numpy").unwrap();
    let e = read_depth(&d.join("bad.npy"), &DepthReadOptions::default()).unwrap_err().to_string();
    assert!(e.contains("bad.npy"), "{e}");
    let rgb = d.join("rgb.png");
    image::RgbImage::new(4, 4).save(&rgb).unwrap();
    assert!(read_depth(&rgb, &DepthReadOptions::default()).is_err(), "8-bit RGB is not depth");
    assert!(read_depth(&d.join("d.jpg"), &DepthReadOptions::default()).is_err());
}

#[test]
fn real_realsense_depth_reads_with_its_holes() {
    let Some(p) = common::shared_data("real_realsense_depth_reads_with_its_holes", "depth/trunk_depth_mm.png") else {
        return;
    };
    let m = read_depth(&p, &DepthReadOptions::default()).unwrap();
    assert_eq!((m.width, m.height), (640, 480));
    let frac = m.missing as f64 / (640.0 * 480.0);
    println!("trunk depth: {:.1}% missing (0 and 65535)", 100.0 * frac);
    assert!((0.5..0.7).contains(&frac), "README: 60% invalid + 1% no data, got {frac}");
    assert!(m.depth_mm.iter().all(|v| v.is_nan() || (*v > 0.0 && *v < 65535.0)));
}

#[test]
fn cli_restore_writes_depth_variance_and_summary() {
    let d = tmp("cli");
    let (w, h, depth, region) = scene();
    write_npy_f32(&d.join("depth.npy"), w, h, &depth).unwrap();
    region.save(d.join("region.png")).unwrap();
    let out = d.join("out");
    let st = bin()
        .args(["restore", "--depth"])
        .arg(d.join("depth.npy"))
        .arg("--region")
        .arg(d.join("region.png"))
        .args(["--backend", "cpu", "--k", "12", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let restored = decode_npy(&std::fs::read(out.join("restored_depth_mm.npy")).unwrap()).unwrap();
    assert_eq!(restored.shape, vec![h as usize, w as usize]);
    let citrus_loc::restore::depth_io::NpyData::F32(v) = restored.data else { panic!("dtype") };
    for (i, (d, m)) in v.iter().zip(region.as_raw()).enumerate() {
        assert_eq!(d.is_finite(), *m != 0, "pixel {i}");
    }
    assert!(out.join("variance_mm2.npy").exists() && out.join("restored_depth_mm.png").exists());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["backend"], "cpu");
    assert_eq!(s["counts"]["restored_px"], s["counts"]["target_px"]);
    assert!(s["counts"]["target_px"].as_u64().unwrap() > 100);
    assert_eq!(s["variogram"]["variogram"]["model"], "spherical");
    // A baseline, and fixed variogram parameters.
    let st = bin()
        .args(["restore", "--depth"])
        .arg(d.join("depth.npy"))
        .arg("--region")
        .arg(d.join("region.png"))
        .args(["--method", "idw", "--out"])
        .arg(d.join("idw"))
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    assert!(!d.join("idw").join("variance_mm2.npy").exists());
    let st = bin()
        .args(["--json", "restore", "--depth"])
        .arg(d.join("depth.npy"))
        .arg("--region")
        .arg(d.join("region.png"))
        .args(["--variogram", "exponential", "--variogram-params", "30,20,1", "--backend", "cpu", "--out"])
        .arg(d.join("fixed"))
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let s: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    assert_eq!(s["variogram"]["variogram"]["range"], 20.0);
    // Errors: a mask of the wrong size, bad parameters.
    GrayImage::new(10, 10).save(d.join("small.png")).unwrap();
    for extra in [
        vec!["--region", d.join("small.png").to_str().unwrap()],
        vec!["--region", d.join("region.png").to_str().unwrap(), "--k", "0"],
        vec![
            "--region",
            d.join("region.png").to_str().unwrap(),
            "--variogram",
            "linear",
            "--variogram-params",
            "1,2,3",
        ],
    ] {
        let st = bin()
            .args(["restore", "--depth"])
            .arg(d.join("depth.npy"))
            .args(&extra)
            .arg("--out")
            .arg(d.join("x"))
            .output()
            .unwrap();
        assert!(!st.status.success(), "{extra:?} should fail");
        assert!(!String::from_utf8_lossy(&st.stderr).contains("panicked"));
    }
}

#[test]
fn cli_eval_restore_synthetic_table() {
    let d = tmp("eval");
    let st = bin()
        .args([
            "eval",
            "restore",
            "--synthetic-count",
            "3",
            "--methods",
            "kriging,nearest",
            "--backend",
            "cpu",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let text = String::from_utf8_lossy(&st.stdout);
    assert!(text.contains("| kriging |") && text.contains("| nearest |"), "{text}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("experiment.json")).unwrap()).unwrap();
    assert_eq!(j["table"]["rows"].as_array().unwrap().len(), 10);
    assert!(d.join("experiment.md").exists());
}
