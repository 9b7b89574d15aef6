//! The `citrus-loc segment` command end to end: the built-in frame, a real file with boxes, `--json`,
//! and bad input that must be named in the error.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_cli_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

#[test]
fn builtin_frame_writes_json_and_masks() {
    let out = tmp("builtin");
    let o = bin().args(["segment", "--backend", "cpu", "--json", "--out"]).arg(&out).output().expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("--json prints JSON");
    assert_eq!(v["backend"], "cpu");
    let boxes = v["boxes"].as_array().expect("boxes");
    assert_eq!(boxes.len(), 3);
    for b in boxes {
        // The built-in fruit are discs of radius 45..70 px: the hull must be most of the disc.
        let (w, h) = (b["bbox"]["w"].as_f64().expect("w"), b["bbox"]["h"].as_f64().expect("h"));
        let disc = std::f64::consts::PI * w * h / 4.0;
        let area = b["hull_area"].as_f64().expect("hull_area");
        assert!((0.9 * disc..1.1 * disc).contains(&area), "hull {area} px vs disc {disc:.0} px");
        for k in ["crcb_png", "region_png", "hull_png"] {
            let f = out.join(b[k].as_str().expect("file"));
            let img = image::open(&f).expect("PNG written").to_luma8();
            assert_eq!(img.width() as u64, b["crop"]["w"].as_u64().expect("crop w"));
        }
    }
    assert!(out.join("segment.json").exists());
}

#[test]
fn boxes_file_and_bad_input_are_named() {
    let dir = tmp("bad");
    let rgb = dir.join("frame.png");
    image::RgbImage::from_pixel(50, 40, image::Rgb([230, 120, 20])).save(&rgb).expect("png");
    let boxes = dir.join("boxes.json");
    std::fs::write(&boxes, r#"[{"x": 5, "y": 5, "w": 20, "h": 20}, {"x": 100, "y": 100, "w": 5, "h": 5}]"#)
        .expect("boxes");
    // Each bad input fails, and the message names what is wrong.
    let fails_naming = |rgb: &Path, boxes: &Path, needles: &[&str]| {
        let o = bin()
            .args(["segment", "--backend", "cpu", "--rgb"])
            .arg(rgb)
            .arg("--boxes")
            .arg(boxes)
            .arg("--out")
            .arg(dir.join("o"))
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && needles.iter().all(|n| err.contains(n)), "{err}");
    };
    fails_naming(&rgb, &boxes, &["box 1", "outside"]);
    let corrupt = dir.join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nnot really").expect("write");
    fails_naming(&corrupt, &boxes, &["corrupt.png"]);
    fails_naming(&dir.join("missing.png"), &boxes, &["missing.png"]);
    std::fs::write(&boxes, "{\"x\": 1}").expect("write");
    fails_naming(&rgb, &boxes, &["boxes.json"]);
}
