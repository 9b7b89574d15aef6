//! The letterbox against the upstream YOLOv5 `letterbox` and YOLOX `preproc` (OpenCV), run by
//! scripts/detect_letterbox_cv2.py. OpenCV resizes in 8-bit fixed point, so values agree within 1.

mod common;

use citrus_loc::detect::{ChannelOrder, Letterbox, LetterboxAlign, PixelScale};
use std::path::{Path, PathBuf};
use std::process::Command;

fn have_cv2(test: &str) -> bool {
    let ok = Command::new("python3").args(["-c", "import cv2, numpy"]).output().is_ok_and(|o| o.status.success());
    if !ok {
        if std::env::var_os("CITRUS_REQUIRE_DATA").is_some() || std::env::var_os("CI").is_some() {
            panic!("{test}: python3 with cv2 and numpy is required here");
        }
        println!("SKIP {test}: python3 with cv2 and numpy is absent");
    }
    ok
}

/// Max and mean absolute difference between our fill and OpenCV's, over the whole tensor.
fn compare(img_path: &Path, w: u32, h: u32, align: LetterboxAlign) -> (f32, f32) {
    let img = citrus_loc::image_io::load_rgb(img_path).unwrap();
    let out = std::env::temp_dir().join(format!("citrus-lb-{}-{w}x{h}-{align:?}.f32", std::process::id()));
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/detect_letterbox_cv2.py");
    let a = if align == LetterboxAlign::Centre { "centre" } else { "bottom-right" };
    let st = Command::new("python3")
        .arg(&script)
        .arg(img_path)
        .args([&w.to_string(), &h.to_string(), a])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let bytes = std::fs::read(&out).unwrap();
    std::fs::remove_file(&out).ok();
    let cv: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let lb = Letterbox::new(img.width(), img.height(), w, h, align);
    let mut ours = vec![0.0; (3 * w * h) as usize];
    lb.fill(&img, ChannelOrder::Rgb, PixelScale::Byte, &mut ours);
    let plane = (w * h) as usize;
    let (mut max, mut sum) = (0.0f32, 0.0f64);
    for (i, &v) in cv.iter().enumerate() {
        let (px, c) = (i / 3, i % 3);
        let d = (ours[c * plane + px] - v).abs();
        max = max.max(d);
        sum += d as f64;
    }
    (max, (sum / cv.len() as f64) as f32)
}

#[test]
fn letterbox_matches_upstream_yolo_preprocessing() {
    if !have_cv2("letterbox_matches_upstream_yolo_preprocessing") {
        return;
    }
    let dir = std::env::temp_dir().join(format!("citrus-lb-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let odd = dir.join("odd.png");
    image::RgbImage::from_fn(37, 23, |x, y| image::Rgb([(x * 7) as u8, (y * 11) as u8, ((x * y) % 251) as u8]))
        .save(&odd)
        .unwrap();
    let mut cases: Vec<(PathBuf, u32, u32)> = vec![(odd.clone(), 64, 64), (odd.clone(), 416, 320), (odd, 30, 30)];
    if let Some(real) =
        common::shared_data("letterbox_matches_upstream_yolo_preprocessing", "citrus/paper_fig_2dbbox.png")
    {
        cases.push((real, 416, 416));
    }
    for (p, w, h) in &cases {
        for align in [LetterboxAlign::Centre, LetterboxAlign::BottomRight] {
            let (max, mean) = compare(p, *w, *h, align);
            println!("{} -> {w}x{h} {align:?}: max {max:.3}, mean {mean:.4}", p.display());
            // A geometry error (a row or column off) would show as a difference of tens of levels.
            assert!(max <= 1.0 && mean < 0.3, "{} {w}x{h} {align:?}: max {max}, mean {mean}", p.display());
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
