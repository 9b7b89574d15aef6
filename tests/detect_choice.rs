//! The detector choice (`AnyDetector`) through the real binary and the library: options refused by
//! name, the layout decided on the first frame, scores and d_z models that cannot be right, and the
//! hint where an image gives no fruit.

mod common;

use citrus_loc::detect::{AnyDetector, AnyOptions, Detection, Detector, DetectorOptions, Format, no_fruit_hint};
use citrus_loc::image_io::load_rgb;
use common::shared_data;
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-choice-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_citrus-loc")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A synthetic frame with fruit, as a PNG in `dir`.
fn scene_png(dir: &Path) -> PathBuf {
    let s = citrus_loc::synth::generate(&citrus_loc::synth::SceneConfig { seed: 3, n_fruit: 6, ..Default::default() })
        .unwrap();
    let p = dir.join("scene.png");
    s.rgb.save(&p).unwrap();
    p
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/detect").join(name)
}

#[test]
fn options_out_of_bounds_are_refused_by_flag() {
    let d = tmp("bounds");
    let img = scene_png(&d);
    let img = img.to_str().unwrap();
    for (args, want) in [
        (&["--conf", "2"][..], "--conf 2: expected a number in 0..1"),
        (&["--conf", "nan"], "--conf NaN: expected a number in 0..1"),
        (&["--iou=-1"], "--iou -1: expected a number in 0..1"),
        (&["--max-det", "0"], "--max-det 0: expected at least 1 box per image"),
        (&["--tile", "9"], "--tile 9: expected 1..=8"),
    ] {
        let o = cli(&[&["detect", "--images", img][..], args].concat());
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
        // The library says the same, naming the option as the bindings spell it.
        let mut opts = AnyOptions::default();
        match args[0].trim_start_matches('-').split('=').next().unwrap() {
            "conf" => opts.conf = args[1].parse().unwrap(),
            "iou" => opts.iou = -1.0,
            "max-det" => opts.max_det = 0,
            _ => opts.tile = 9,
        }
        let e = opts.check().unwrap_err();
        assert!(e.for_cli().to_string().contains(want), "{e}");
        assert!(e.for_python().starts_with(want.trim_start_matches('-').replace('-', "_").split(' ').next().unwrap()));
        assert!(AnyDetector::new(&opts).is_err());
    }
}

#[test]
fn options_that_do_nothing_are_refused_by_flag() {
    let d = tmp("unused");
    let img = scene_png(&d);
    let img = img.to_str().unwrap();
    let model = fixture("tiny_yolov5.onnx");
    let model = model.to_str().unwrap();
    for (args, flag) in [
        (&["--iou", "0.5"][..], "--iou 0.5: needs a model"),
        (&["--names", "x.names"], "--names x.names: needs a model"),
        (&["--format", "yolox"], "--format yolox: needs a model"),
        (&["--class", "orange"], "--class orange: needs a model"),
        (&["--tile", "2"], "--tile 2: needs a model"),
        (&["--imgsz", "320"], "--imgsz 320x320: needs a model"),
        (&["--channel-order", "bgr"], "--channel-order bgr: needs a model"),
        (&["--agnostic-nms"], "--agnostic-nms true: needs a model"),
        (&["--threads", "2"], "--threads 2: needs a model"),
        (&["--model", model, "--threads", "2"], "--threads 2: needs runtime onnxruntime"),
        (&["--model", model, "--tile-overlap", "0.3"], "--tile-overlap 0.3: needs tile 2 or more"),
        (&["--model", model, "--ort-lib", "/x.so"], "--ort-lib /x.so: needs runtime onnxruntime"),
    ] {
        let o = cli(&[&["detect", "--images", img][..], args].concat());
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(flag), "{args:?}: {}", stderr(&o));
    }
}

fn boxes_json(o: &Output) -> Vec<Detection> {
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    serde_json::from_value(v["images"][0]["detections"].clone()).unwrap()
}

#[test]
fn conf_and_max_det_apply_to_the_colour_proposals() {
    let d = tmp("colour");
    let img = scene_png(&d);
    let img = img.to_str().unwrap();
    let all = cli(&["--json", "detect", "--images", img]);
    assert!(all.status.success(), "{}", stderr(&all));
    let all = boxes_json(&all);
    assert!(all.len() >= 3, "{all:?}");
    let one = boxes_json(&cli(&["--json", "detect", "--images", img, "--max-det", "1"]));
    assert_eq!(one, all[..1].to_vec());
    // A threshold between the scores keeps exactly those above it.
    let mut scores: Vec<f32> = all.iter().map(|b| b.score).collect();
    scores.dedup();
    assert!(scores.len() >= 2, "the proposals' scores differ: {scores:?}");
    let t = (scores[0] + scores[1]) / 2.0;
    let kept = boxes_json(&cli(&["--json", "detect", "--images", img, "--conf", &t.to_string()]));
    let want: Vec<Detection> = all.iter().filter(|b| b.score >= t).cloned().collect();
    assert_eq!(kept, want);
    assert!(!kept.is_empty() && kept.len() < all.len());
}

/// The real YOLOX-Nano, raw and as a YOLOv5-style export, on the real frames of `../shared/data`.
fn real(test: &str) -> Option<(PathBuf, PathBuf, Vec<RgbImage>)> {
    let x = shared_data(test, "models/yolox_nano.onnx")?;
    let v5 = shared_data(test, "models/yolox_nano_v5fmt.onnx")?;
    let a = shared_data(test, "citrus/paper_fig_2dbbox.png")?;
    let b = shared_data(test, "orange/orchard_113749.jpg")?;
    Some((x, v5, vec![load_rgb(&a).unwrap(), load_rgb(&b).unwrap()]))
}

#[test]
fn the_first_frame_decides_a_layout_the_shape_leaves_open() {
    let Some((x, v5, imgs)) = real("the_first_frame_decides_a_layout_the_shape_leaves_open") else { return };
    for (model, truth) in [(&x, Format::Yolox), (&v5, Format::Yolov5)] {
        for img in &imgs {
            let given = DetectorOptions { format: Some(truth), conf: 0.1, ..Default::default() };
            let want = Detector::new(model, given).unwrap().detect(img).unwrap();
            let mut auto = Detector::new(model, DetectorOptions { conf: 0.1, ..Default::default() }).unwrap();
            let got = auto.detect(img).unwrap();
            assert!(!want.is_empty(), "{}", model.display());
            assert_eq!(got, want, "{} without a format", model.display());
            assert_eq!(auto.info().format, truth);
            let trial = auto.info().format_trial.clone().unwrap();
            assert_eq!(trial.iter().filter(|(_, p)| p.holds()).count(), 1, "{trial:?}");
            // No box is the whole frame.
            let (w, h) = (img.width() as f32, img.height() as f32);
            assert!(got.iter().all(|b| b.bbox.w * b.bbox.h < 0.9 * w * h), "{got:?}");
        }
    }
}

#[test]
fn a_first_frame_that_decides_nothing_asks_for_the_format() {
    let Some((x, _, _)) = real("a_first_frame_that_decides_nothing_asks_for_the_format") else { return };
    // A flat grey frame: neither decoding has a box to judge.
    let grey = RgbImage::from_pixel(416, 416, image::Rgb([114, 114, 114]));
    let mut d = Detector::new(&x, DetectorOptions::default()).unwrap();
    let e = d.detect(&grey).unwrap_err().to_string();
    assert!(e.contains("--format yolox or --format yolov5") && e.contains("neither"), "{e}");
    // Given, the format is used as it is.
    let mut d = Detector::new(&x, DetectorOptions { format: Some(Format::Yolox), ..Default::default() }).unwrap();
    assert!(d.detect(&grey).is_ok());
}

#[test]
fn a_given_format_the_first_frame_finds_implausible_is_refused() {
    let Some((x, v5, imgs)) = real("a_given_format_the_first_frame_finds_implausible_is_refused") else { return };
    for (model, wrong, right) in [(&x, Format::Yolov5, "yolox"), (&v5, Format::Yolox, "yolov5")] {
        let mut d =
            Detector::new(model, DetectorOptions { format: Some(wrong), conf: 0.1, ..Default::default() }).unwrap();
        let e = d.detect(&imgs[0]).unwrap_err().to_string();
        assert!(
            e.contains(&format!("--format {}", wrong.name())) && e.contains(&format!("give --format {right}")),
            "{e}"
        );
        assert!(e.contains(&model.display().to_string()), "{e}");
    }
    // The right one, given, is checked once and kept.
    let mut d =
        Detector::new(&x, DetectorOptions { format: Some(Format::Yolox), conf: 0.1, ..Default::default() }).unwrap();
    assert!(!d.detect(&imgs[0]).unwrap().is_empty());
    assert_eq!(d.info().format_trial.as_ref().map(|t| t[0].0), Some(Format::Yolox));
}

#[test]
fn the_documented_detect_commands_decode_both_exports() {
    let t = "the_documented_detect_commands_decode_both_exports";
    let (Some(x), Some(v5), Some(img)) = (
        shared_data(t, "models/yolox_nano.onnx"),
        shared_data(t, "models/yolox_nano_v5fmt.onnx"),
        shared_data(t, "citrus/paper_fig_2dbbox.png"),
    ) else {
        return;
    };
    let run = |model: &Path, extra: &[&str]| {
        let args =
            [&["--json", "detect", "--images", img.to_str().unwrap(), "--model", model.to_str().unwrap()][..], extra]
                .concat();
        let o = cli(&args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        boxes_json(&o)
    };
    assert_eq!(run(&x, &[]), run(&x, &["--format", "yolox"]));
    let auto = run(&v5, &[]);
    assert_eq!(auto, run(&v5, &["--format", "yolov5"]));
    assert!(!auto.is_empty());
}

#[test]
fn scores_outside_0_1_are_refused() {
    let d = tmp("scores");
    let img = scene_png(&d);
    for (score, ok) in [("5.0", false), ("-0.1", false), ("0.7", true)] {
        let b = d.join("boxes.json");
        std::fs::write(&b, format!(r#"[{{"x": 100, "y": 100, "w": 80, "h": 80, "score": {score}}}]"#)).unwrap();
        let o = cli(&["segment", "--rgb", img.to_str().unwrap(), "--boxes", b.to_str().unwrap(), "--out"]
            .iter()
            .copied()
            .chain([d.join("seg").to_str().unwrap()])
            .collect::<Vec<_>>());
        assert_eq!(o.status.success(), ok, "score {score}: {}", stderr(&o));
        if !ok {
            assert!(stderr(&o).contains("boxes.json") && stderr(&o).contains("score"), "{}", stderr(&o));
        }
    }
    let bad = Detection {
        bbox: citrus_loc::detect::PixelBox { x: 0.0, y: 0.0, w: 4.0, h: 4.0 },
        score: f32::NAN,
        class_id: 0,
        class_name: None,
    };
    let e = citrus_loc::detect::check_scores(&[bad], "boxes").unwrap_err().to_string();
    assert!(e.contains("box 0 has score NaN"), "{e}");
}

#[test]
fn a_dz_model_that_cannot_be_right_is_refused() {
    let d = tmp("dz");
    let o = cli(&["demo", "--out", d.join("demo").to_str().unwrap(), "--backend", "cpu", "--fruit", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for (beta, ok) in [
        ("[1e30, 0, 0, 0, 0]", false),
        ("[16.0728, 0.0028, 0.0018, 0.0264, 0.4133]", true),
        ("[0, 0, 0, 0, 0.001]", false),
        ("[16, 0, 0, 0, 4]", false),
    ] {
        let m = d.join("dz.json");
        std::fs::write(&m, format!(r#"{{"beta": {beta}, "rmse_mm": null, "r2": null, "n": null}}"#)).unwrap();
        let demo = d.join("demo");
        let o = cli(&[
            "run",
            "--rgb",
            demo.join("rgb/scene.png").to_str().unwrap(),
            "--depth",
            demo.join("depth/scene.png").to_str().unwrap(),
            "--camera",
            demo.join("camera.json").to_str().unwrap(),
            "--out",
            d.join("out").to_str().unwrap(),
            "--backend",
            "cpu",
            "--force",
            "--dz-model",
            m.to_str().unwrap(),
        ]);
        assert_eq!(o.status.success(), ok, "{beta}: {}", stderr(&o));
        if !ok {
            assert!(stderr(&o).contains("dz.json") && stderr(&o).contains("10..300 mm"), "{}", stderr(&o));
        }
    }
}

fn swap_rb(img: &RgbImage) -> RgbImage {
    let mut o = img.clone();
    o.pixels_mut().for_each(|p| p.0.swap(0, 2));
    o
}

#[test]
fn grey_and_bgr_images_without_fruit_get_a_hint() {
    let d = tmp("hint");
    let scene = citrus_loc::synth::generate(&Default::default()).unwrap();
    assert_eq!(no_fruit_hint((&scene.rgb).into()), None, "an RGB frame with fruit");
    let grey = image::DynamicImage::ImageRgb8(scene.rgb.clone()).grayscale().to_rgb8();
    let h = no_fruit_hint((&grey).into()).unwrap();
    assert!(h.contains("grey"), "{h}");
    let bgr = swap_rb(&scene.rgb);
    let h = no_fruit_hint((&bgr).into()).unwrap();
    assert!(h.contains("BGR") && h.contains("cv2.COLOR_BGR2RGB"), "{h}");
    // On the CLI: where the colour proposals find nothing, the warning names the cause.
    let p = d.join("grey.png");
    grey.save(&p).unwrap();
    let o = cli(&["--json", "detect", "--images", p.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(boxes_json(&o).is_empty());
    assert!(stderr(&o).contains("warning") && stderr(&o).contains("grey"), "{}", stderr(&o));
    // The real citrus frame: fruit in RGB, a BGR hint when its channels are swapped.
    let Some(real) = shared_data("grey_and_bgr_images_without_fruit_get_a_hint", "citrus/paper_fig_2dbbox.png") else {
        return;
    };
    let rgb = load_rgb(&real).unwrap();
    assert_eq!(no_fruit_hint((&rgb).into()), None);
    let h = no_fruit_hint((&swap_rb(&rgb)).into()).unwrap();
    assert!(h.contains("BGR"), "{h}");
}
