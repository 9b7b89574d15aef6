//! ONNX Runtime (loaded from the PyPI wheel's shared library) in this process; tract in a child
//! process (the `citrus-loc` binary), since ort's API is process-global.

mod common;

use citrus_loc::detect::{Detection, Detector, DetectorOptions, ExecutionProvider, Format, Runtime};
use common::shared_data;
use std::path::PathBuf;
use std::process::Command;

/// `ORT_DYLIB_PATH`, else the library of python3's `onnxruntime` package; `None` (SKIP) outside CI.
fn ort_lib(test: &str) -> Option<PathBuf> {
    let found = std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from).filter(|p| p.exists()).or_else(|| {
        let out = Command::new("python3")
            .args(["-c", "import onnxruntime, os; print(os.path.join(os.path.dirname(onnxruntime.__file__), 'capi'))"])
            .output()
            .ok()?;
        let dir = PathBuf::from(String::from_utf8(out.stdout).ok()?.trim());
        let mut libs: Vec<PathBuf> = std::fs::read_dir(&dir)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("libonnxruntime.so.")))
            .collect();
        libs.sort();
        libs.pop()
    });
    if found.is_none() {
        if std::env::var_os("CITRUS_REQUIRE_DATA").is_some() || std::env::var_os("CI").is_some() {
            panic!("{test}: no ONNX Runtime library (set ORT_DYLIB_PATH or pip install onnxruntime)");
        }
        println!("SKIP {test}: no ONNX Runtime library (set ORT_DYLIB_PATH or pip install onnxruntime)");
    }
    found
}

fn ort_opts(lib: &std::path::Path) -> DetectorOptions {
    DetectorOptions { runtime: Runtime::OnnxRuntime, ort_lib: Some(lib.to_path_buf()), ..Default::default() }
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/detect").join(name)
}

#[test]
fn tract_and_onnxruntime_give_the_same_boxes() {
    let t = "tract_and_onnxruntime_give_the_same_boxes";
    let Some(lib) = ort_lib(t) else { return };
    let (Some(model), Some(img_path)) =
        (shared_data(t, "models/yolox_nano.onnx"), shared_data(t, "citrus/paper_fig_2dbbox.png"))
    else {
        return;
    };
    let img = citrus_loc::image_io::load_rgb(&img_path).unwrap();
    let mut det = Detector::new(&model, DetectorOptions { conf: 0.1, ..ort_opts(&lib) }).unwrap();
    assert_eq!(det.info().runtime, Runtime::OnnxRuntime);
    let ours = det.detect(&img).unwrap();
    assert!(!ours.is_empty());

    let out = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["--json", "detect", "--runtime", "tract", "--conf", "0.1", "--images"])
        .arg(&img_path)
        .arg("--model")
        .arg(&model)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["images"][0]["runtime"], "tract");
    let tract: Vec<Detection> = serde_json::from_value(v["images"][0]["detections"].clone()).unwrap();
    assert_eq!(ours.len(), tract.len(), "ORT {ours:?}\ntract {tract:?}");
    let mut worst = (0.0f32, 0.0f32);
    for (a, b) in ours.iter().zip(&tract) {
        assert_eq!(a.class_id, b.class_id);
        let dpx = [
            (a.bbox.x - b.bbox.x).abs(),
            (a.bbox.y - b.bbox.y).abs(),
            (a.bbox.w - b.bbox.w).abs(),
            (a.bbox.h - b.bbox.h).abs(),
        ]
        .into_iter()
        .fold(0.0, f32::max);
        worst = (worst.0.max(dpx), worst.1.max((a.score - b.score).abs()));
    }
    println!("{} boxes; worst {:.4} px, score {:.2e}", ours.len(), worst.0, worst.1);
    assert!(worst.0 <= 0.5 && worst.1 <= 1e-4, "{worst:?}");
}

#[test]
fn fixtures_decode_the_same_on_onnxruntime() {
    let Some(lib) = ort_lib("fixtures_decode_the_same_on_onnxruntime") else {
        return;
    };
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("expected.json")).unwrap()).unwrap();
    let img = image::RgbImage::from_pixel(128, 96, image::Rgb([1, 2, 3]));
    for (file, key, format) in [
        ("tiny_yolov5.onnx", "yolov5", Format::Yolov5),
        ("tiny_yolov8.onnx", "yolov8", Format::Yolov8),
        ("tiny_yolox.onnx", "yolox", Format::Yolox),
    ] {
        let mut d = Detector::new(&fixture(file), ort_opts(&lib)).unwrap();
        assert_eq!(d.info().format, format);
        let got = d.detect(&img).unwrap();
        if format == Format::Yolov8 {
            // The dynamic-batch twin, three images in one run.
            let o = DetectorOptions { imgsz: Some((64, 64)), ..ort_opts(&lib) };
            let mut dy = Detector::new(&fixture("tiny_yolov8_dynamic.onnx"), o).unwrap();
            assert_eq!(dy.info().batch, None);
            assert_eq!(dy.detect_batch(&[&img, &img, &img]).unwrap(), vec![got.clone(), got.clone(), got.clone()]);
        }
        let want = v["expected"][key].as_array().unwrap();
        assert_eq!(got.len(), want.len(), "{key}");
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g.bbox.x - w["x"].as_f64().unwrap() as f32).abs() < 1e-3
                    && (g.score - w["score"].as_f64().unwrap() as f32).abs() < 1e-5,
                "{key}: {g:?} {w}"
            );
        }
    }
}

#[test]
fn unavailable_providers_and_mixed_runtimes_are_errors() {
    let Some(lib) = ort_lib("unavailable_providers_and_mixed_runtimes_are_errors") else {
        return;
    };
    let model = fixture("tiny_yolox.onnx");
    // Make ONNX Runtime this process's runtime first.
    Detector::new(&model, ort_opts(&lib)).unwrap();
    for ep in [ExecutionProvider::Cuda, ExecutionProvider::TensorRt] {
        match Detector::new(&model, DetectorOptions { ep, ..ort_opts(&lib) }) {
            Ok(d) => println!("{ep:?} registered: this ONNX Runtime has it ({:?})", d.info().ep),
            Err(e) => {
                let e = e.to_string();
                println!("{ep:?}: {e}");
                assert!(e.contains("could not be registered") && e.contains("tiny_yolox.onnx"), "{e}");
            }
        }
    }
    let e = Detector::new(&model, DetectorOptions::default()).err().unwrap().to_string();
    assert!(e.contains("already runs models on onnxruntime"), "{e}");
    let e = Detector::new(
        &model,
        DetectorOptions { ort_lib: Some("/nonexistent/libonnxruntime.so".into()), ..ort_opts(&lib) },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("/nonexistent/libonnxruntime.so"), "{e}");
}

#[test]
fn the_cli_finds_onnxruntime_through_the_environment() {
    let Some(lib) = ort_lib("the_cli_finds_onnxruntime_through_the_environment") else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("citrus-detect-ortenv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let img = dir.join("f.png");
    image::RgbImage::from_pixel(128, 96, image::Rgb([5, 5, 5])).save(&img).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["--json", "detect", "--runtime", "onnxruntime", "--images"])
        .arg(&img)
        .arg("--model")
        .arg(fixture("tiny_yolox.onnx"))
        .env("ORT_DYLIB_PATH", &lib)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["images"][0]["runtime"], "onnxruntime");
    assert_eq!(v["images"][0]["detector"]["model"]["format"], "yolox");
    assert!(!v["images"][0]["detections"].as_array().unwrap().is_empty());
    // A wrong ORT_DYLIB_PATH is an error that names it.
    let out = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["detect", "--runtime", "onnxruntime", "--images"])
        .arg(&img)
        .arg("--model")
        .arg(fixture("tiny_yolox.onnx"))
        .env("ORT_DYLIB_PATH", dir.join("libnothing.so"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("libnothing.so"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
