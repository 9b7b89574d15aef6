//! Issue 22: depth units checked against the scene through the real binary. Each way a depth map's
//! unit goes wrong (metres in an NPY or TIFF read as mm, `--depth-units m` on a mm PNG, a
//! centimetre PNG, a 32FC1 bag topic holding mm) is an error naming the likely cause and the flag;
//! the right flag makes the same frame pass, and `--allow-odd-depth` turns the error into a warning.

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::restore::depth_io::{write_npy_f32, write_png_u16, write_tiff_f32};
use citrus_loc::synth::{SceneConfig, generate};
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_units_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

const CAM: CameraIntrinsics =
    CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };

/// A generated 640x480 frame in `dir` as `rgb.png`, `camera.json`, and its depth in mm.
fn scene(dir: &Path) -> (PathBuf, PathBuf, Vec<f32>) {
    let s =
        generate(&SceneConfig { seed: 5, n_fruit: 3, diameter_px: (60.0, 90.0), camera: CAM, ..Default::default() })
            .expect("scene");
    let (rgb, cam) = (dir.join("rgb.png"), dir.join("camera.json"));
    s.rgb.save(&rgb).expect("rgb");
    CAM.save_json(&cam).expect("camera");
    (rgb, cam, s.depth_mm.clone())
}

fn run(rgb: &Path, depth: &Path, cam: &Path, out: &Path, extra: &[&str]) -> (bool, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    c.args(["run", "--backend", "cpu", "--overlays", "none", "--rgb"]).arg(rgb).arg("--depth").arg(depth);
    c.arg("--camera").arg(cam).arg("--out").arg(out).args(extra);
    let o = c.output().expect("citrus-loc");
    (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn fruit_of(out: &Path) -> usize {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("rgb.json")).unwrap()).unwrap();
    v["fruits"].as_array().unwrap().len()
}

#[test]
fn metres_read_as_mm_name_depth_units_m() {
    let dir = tmp("metres");
    let (rgb, cam, mm) = scene(&dir);
    let m: Vec<f32> = mm.iter().map(|d| d / 1000.0).collect();
    for name in ["d.npy", "d.tif"] {
        let depth = dir.join(name);
        if name.ends_with("npy") {
            write_npy_f32(&depth, 640, 480, &m).unwrap();
        } else {
            write_tiff_f32(&depth, 640, 480, &m).unwrap();
        }
        let out = dir.join(format!("out-{name}"));
        let (ok, err) = run(&rgb, &depth, &cam, &out, &[]);
        assert!(!ok, "{name}: {err}");
        assert!(err.contains("depth looks like metres; pass `--depth-units m`"), "{name}: {err}");
        let (ok, err) = run(&rgb, &depth, &cam, &out, &["--depth-units", "m"]);
        assert!(ok, "{name} with --depth-units m: {err}");
        assert!(fruit_of(&out) > 0);
    }
}

#[test]
fn mm_read_as_metres_and_depth_units_on_a_png() {
    let dir = tmp("mm-as-m");
    let (rgb, cam, mm) = scene(&dir);
    let tif = dir.join("d.tif");
    write_tiff_f32(&tif, 640, 480, &mm).unwrap();
    let (ok, err) = run(&rgb, &tif, &cam, &dir.join("out"), &["--depth-units", "m"]);
    assert!(!ok && err.contains("depth looks like millimetres; pass `--depth-units mm`"), "{err}");
    // A PNG is mm by its format: --depth-units m is refused before any work.
    let png = dir.join("d.png");
    let raw: Vec<u16> = mm.iter().map(|d| if d.is_finite() { d.round() as u16 } else { 0 }).collect();
    write_png_u16(&png, 640, 480, raw).unwrap();
    let out = dir.join("out-png");
    let (ok, err) = run(&rgb, &png, &cam, &out, &["--depth-units", "m"]);
    assert!(!ok && err.contains("--depth-units m") && err.contains("16-bit PNG"), "{err}");
    assert!(!out.join("rgb.json").exists() && !out.join("summary.json").exists(), "no work may start");
}

#[test]
fn a_centimetre_png_names_depth_scale_and_allow_odd_depth_warns() {
    let dir = tmp("cm");
    let (rgb, cam, mm) = scene(&dir);
    let png = dir.join("d.png");
    let raw: Vec<u16> = mm.iter().map(|d| if d.is_finite() { (d / 10.0).round() as u16 } else { 0 }).collect();
    write_png_u16(&png, 640, 480, raw).unwrap();
    let out = dir.join("out");
    let (ok, err) = run(&rgb, &png, &cam, &out, &[]);
    assert!(!ok && err.contains("centimetres") && err.contains("--depth-scale 10"), "{err}");
    assert!(!out.join("rgb.json").exists());
    let (ok, err) = run(&rgb, &png, &cam, &out, &["--allow-odd-depth"]);
    assert!(ok && err.contains("warning") && err.contains("--depth-scale 10"), "{err}");
    let (ok, err) = run(&rgb, &png, &cam, &out, &["--depth-scale", "10", "--force"]);
    assert!(ok && !err.contains("warning"), "{err}");
    assert!(fruit_of(&out) > 0);
    let (ok, err) = run(&rgb, &png, &cam, &out, &["--depth-scale", "0"]);
    assert!(!ok && err.contains("--depth-scale 0"), "{err}");
}

#[cfg(feature = "ros2")]
#[test]
fn a_32fc1_bag_holding_mm_names_depth_units_mm() {
    let ok = Command::new("python3").args(["-c", "import mcap, mcap_ros2, cv2, numpy"]).status();
    if !ok.is_ok_and(|s| s.success()) {
        assert_ne!(std::env::var("CITRUS_REQUIRE_DATA").as_deref(), Ok("1"), "python3 lacks mcap-ros2-support");
        eprintln!("SKIP: python3 lacks mcap / mcap-ros2-support");
        return;
    }
    let dir = tmp("bag");
    let s =
        generate(&SceneConfig { seed: 5, n_fruit: 3, diameter_px: (60.0, 90.0), camera: CAM, ..Default::default() })
            .expect("scene");
    s.write_to_dir(&dir, "f0").expect("scene");
    let bag = dir.join("rec.mcap");
    let o = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/make_test_bag.py"))
        .args(["--depth", "32FC1", "--depth-32f-mm", "--frames"])
        .arg(&dir)
        .arg("--out")
        .arg(&bag)
        .output()
        .expect("python3");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run_bag = |out: &Path, extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
        c.args(["run", "--backend", "cpu", "--overlays", "none", "--bag"]).arg(&bag).arg("--out").arg(out);
        c.args(["--rgb-topic", "/zed2/zed_node/rgb/image_rect_color"]);
        c.args(["--depth-topic", "/zed2/zed_node/depth/depth_registered"]);
        c.args(["--info-topic", "/zed2/zed_node/rgb/camera_info"]).args(extra);
        let o = c.output().expect("citrus-loc");
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let (ok, err) = run_bag(&dir.join("out"), &[]);
    assert!(!ok && err.contains("depth looks like millimetres; pass `--depth-units mm`"), "{err}");
    let (ok, err) = run_bag(&dir.join("out2"), &["--depth-units", "mm"]);
    assert!(ok, "{err}");
}
