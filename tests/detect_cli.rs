//! The `citrus-loc detect` and `citrus-loc eval detect` commands, run as a user would.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/detect").join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-detect-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn save(path: &Path, img: &image::RgbImage) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    img.save(path).unwrap();
}

fn frame() -> image::RgbImage {
    image::RgbImage::from_pixel(128, 96, image::Rgb([90, 140, 60]))
}

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "exit {:?}: {}", out.status, String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn expected_yolov5() -> Vec<serde_json::Value> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("expected.json")).unwrap()).unwrap();
    v["expected"]["yolov5"].as_array().unwrap().clone()
}

#[test]
fn detect_writes_one_json_per_image() {
    let d = tmp("detect");
    save(&d.join("in/sub/a.png"), &frame());
    save(&d.join("in/b.jpg"), &frame());
    let out = bin()
        .args(["--json", "detect", "--images"])
        .arg(d.join("in"))
        .arg("--model")
        .arg(fixture("tiny_yolov5.onnx"))
        .arg("--out")
        .arg(d.join("out"))
        .output()
        .unwrap();
    let v = json(&out);
    assert_eq!(v["images"].as_array().unwrap().len(), 2);
    let want = expected_yolov5().len();
    for f in ["out/sub/a.json", "out/b.json"] {
        let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join(f)).unwrap()).unwrap();
        assert_eq!(r["detections"].as_array().unwrap().len(), want, "{f}");
        assert_eq!(r["runtime"], "tract");
        assert_eq!(r["detector"]["model"]["format"], "yolov5");
        assert!(r["timings"]["infer_ms"].as_f64().unwrap() > 0.0);
        assert_eq!((r["width"].as_u64(), r["height"].as_u64()), (Some(128), Some(96)));
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn eval_detect_counts_hand_made_labels() {
    let d = tmp("eval");
    save(&d.join("img/g1/a.png"), &frame());
    save(&d.join("img/g2/b.png"), &frame());
    save(&d.join("img/g2/c.png"), &frame());
    // g1/a: labels on expected boxes 0 and 2 (TP 2, FP 2), one label where nothing is found (FN 1),
    // one of class 5 left out by --label-class. g2/b: no label file (FP 4). g2/c: every box labelled.
    let e = expected_yolov5();
    assert_eq!(e.len(), 4);
    let line = |b: &serde_json::Value, class: u32| {
        let (x, y, w, h) =
            (b["x"].as_f64().unwrap(), b["y"].as_f64().unwrap(), b["w"].as_f64().unwrap(), b["h"].as_f64().unwrap());
        format!("{class} {} {} {} {}\n", (x + w / 2.0) / 128.0, (y + h / 2.0) / 96.0, w / 128.0, h / 96.0)
    };
    std::fs::create_dir_all(d.join("lab/g1")).unwrap();
    std::fs::create_dir_all(d.join("lab/g2")).unwrap();
    let a = format!("{}{}0 0.9 0.1 0.05 0.05\n{}", line(&e[0], 0), line(&e[2], 0), line(&e[1], 5));
    std::fs::write(d.join("lab/g1/a.txt"), a).unwrap();
    std::fs::write(d.join("lab/g2/c.txt"), e.iter().map(|b| line(b, 0)).collect::<String>()).unwrap();
    let out = bin()
        .args(["--json", "eval", "detect", "--label-class", "0", "--images"])
        .arg(d.join("img"))
        .arg("--labels")
        .arg(d.join("lab"))
        .arg("--model")
        .arg(fixture("tiny_yolov5.onnx"))
        .output()
        .unwrap();
    let v = json(&out);
    let g = v["groups"].as_array().unwrap();
    let counts = |r: &serde_json::Value| {
        (
            r["group"].as_str().unwrap().to_string(),
            r["images"].as_u64().unwrap(),
            r["tp"].as_u64().unwrap(),
            r["fp"].as_u64().unwrap(),
            r["fn"].as_u64().unwrap(),
        )
    };
    assert_eq!(counts(&g[0]), ("g1".into(), 1, 2, 2, 1));
    assert_eq!(counts(&g[1]), ("g2".into(), 2, 4, 4, 0));
    assert_eq!(counts(&v["total"]), ("total".into(), 3, 6, 6, 1));
    let t = &v["total"];
    assert!((t["precision"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    assert!((t["recall"].as_f64().unwrap() - 6.0 / 7.0).abs() < 1e-12);
    assert!((t["f1"].as_f64().unwrap() - 12.0 / 19.0).abs() < 1e-12);
    assert!(t["mean_ms"].as_f64().unwrap() > 0.0);
    // The text table names the groups too.
    let out = bin()
        .args(["eval", "detect", "--images"])
        .arg(d.join("img"))
        .arg("--labels")
        .arg(d.join("lab"))
        .arg("--model")
        .arg(fixture("tiny_yolov5.onnx"))
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("g1") && text.contains("g2") && text.contains("total"), "{text}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn colour_proposals_run_without_a_model() {
    let d = tmp("colour");
    let mut img = image::RgbImage::from_pixel(200, 150, image::Rgb([40, 120, 40]));
    for y in 0..150u32 {
        for x in 0..200u32 {
            if (x as f32 - 70.0).powi(2) + (y as f32 - 60.0).powi(2) <= 625.0 {
                img.put_pixel(x, y, image::Rgb([235, 145, 25]));
            }
        }
    }
    save(&d.join("f.png"), &img);
    let v = json(&bin().args(["--json", "detect", "--images"]).arg(d.join("f.png")).output().unwrap());
    let dets = v["images"][0]["detections"].as_array().unwrap();
    assert_eq!(dets.len(), 1, "{dets:?}");
    assert!(
        (dets[0]["x"].as_f64().unwrap() - 45.0).abs() <= 1.0 && (dets[0]["w"].as_f64().unwrap() - 51.0).abs() <= 2.0
    );
    assert_eq!(v["images"][0]["detector"]["kind"], "colour-proposals");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_input_fails_with_the_file_and_the_problem() {
    let d = tmp("bad");
    std::fs::write(d.join("broken.png"), b"not an image").unwrap();
    let fail = |args: &[&std::ffi::OsStr]| {
        let out = bin().args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    let img = d.join("broken.png");
    let model = fixture("tiny_yolov5.onnx");
    let e = fail(&[&os("detect"), &os("--images"), img.as_os_str(), &os("--model"), model.as_os_str()]);
    assert!(e.contains("broken.png") && e.contains("not a readable image"), "{e}");
    save(&d.join("ok.png"), &frame());
    let ok = d.join("ok.png");
    let e = fail(&[&os("detect"), &os("--images"), ok.as_os_str(), &os("--model"), d.join("missing.onnx").as_os_str()]);
    assert!(e.contains("missing.onnx"), "{e}");
    let e = fail(&[
        &os("detect"),
        &os("--images"),
        ok.as_os_str(),
        &os("--model"),
        fixture("tiny_badshape.onnx").as_os_str(),
    ]);
    assert!(e.contains("[1, 10, 3]") && e.contains("expected"), "{e}");
    let e = fail(&[
        &os("detect"),
        &os("--images"),
        ok.as_os_str(),
        &os("--model"),
        model.as_os_str(),
        &os("--runtime"),
        &os("onnxruntime"),
        &os("--ort-lib"),
        &os("/nonexistent/libonnxruntime.so.1"),
    ]);
    assert!(e.contains("/nonexistent/libonnxruntime.so.1") && e.contains("not found"), "{e}");
    let names = d.join("two.names");
    std::fs::write(&names, "orange\nlemon\n").unwrap();
    let e = fail(&[
        &os("detect"),
        &os("--images"),
        ok.as_os_str(),
        &os("--model"),
        model.as_os_str(),
        &os("--names"),
        names.as_os_str(),
        &os("--class"),
        &os("apple"),
    ]);
    assert!(e.contains("two.names") && e.contains("\"apple\""), "{e}");
    let e = fail(&[&os("detect"), &os("--images"), d.join("nowhere").as_os_str()]);
    assert!(e.contains("nowhere"), "{e}");
    // A frame with nothing in it is an empty result, not an error.
    let grey = d.join("grey.png");
    save(&grey, &image::RgbImage::from_pixel(64, 64, image::Rgb([128, 128, 128])));
    let v = json(&bin().args(["--json", "detect", "--images"]).arg(&grey).output().unwrap());
    assert_eq!(v["images"][0]["detections"].as_array().unwrap().len(), 0);
    std::fs::remove_dir_all(&d).ok();
}
