//! The detector on the real YOLOX-Nano weights of ../shared/data, on tract (this process).

mod common;

use citrus_loc::detect::{
    ClassFilter, Detection, Detector, DetectorOptions, ExecutionProvider, Format, LetterboxAlign, TileOptions,
    detect_tiled, evaluate_image, read_yolo_labels,
};
use citrus_loc::image_io::load_rgb;
use common::shared_data;
use std::path::Path;

fn opts() -> DetectorOptions {
    DetectorOptions::default()
}

/// Pairs every box of `a` with the closest box of `b` of the same class and checks both lists agree.
fn assert_same(a: &[Detection], b: &[Detection], px: f32, score: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: {} vs {} boxes", a.len(), b.len());
    let mut worst = (0.0f32, 0.0f32);
    for d in a {
        let e = b
            .iter()
            .filter(|e| e.class_id == d.class_id)
            .min_by(|p, q| {
                let dp = (p.bbox.x - d.bbox.x).abs()
                    + (p.bbox.y - d.bbox.y).abs()
                    + (p.bbox.w - d.bbox.w).abs()
                    + (p.bbox.h - d.bbox.h).abs();
                let dq = (q.bbox.x - d.bbox.x).abs()
                    + (q.bbox.y - d.bbox.y).abs()
                    + (q.bbox.w - d.bbox.w).abs()
                    + (q.bbox.h - d.bbox.h).abs();
                dp.total_cmp(&dq)
            })
            .unwrap_or_else(|| panic!("{what}: no box of class {} in the other list", d.class_id));
        let dpx = [
            (e.bbox.x - d.bbox.x).abs(),
            (e.bbox.y - d.bbox.y).abs(),
            (e.bbox.w - d.bbox.w).abs(),
            (e.bbox.h - d.bbox.h).abs(),
        ]
        .into_iter()
        .fold(0.0, f32::max);
        worst = (worst.0.max(dpx), worst.1.max((e.score - d.score).abs()));
    }
    println!("{what}: {} boxes, worst {:.4} px, score {:.2e}", a.len(), worst.0, worst.1);
    assert!(worst.0 <= px && worst.1 <= score, "{what}: worst {:?} over {px} px / {score}", worst);
}

#[test]
fn yolox_raw_and_v5_format_give_the_same_boxes() {
    let Some(x) = shared_data("yolox_raw_and_v5_format_give_the_same_boxes", "models/yolox_nano.onnx") else {
        return;
    };
    let Some(v5) = shared_data("yolox_raw_and_v5_format_give_the_same_boxes", "models/yolox_nano_v5fmt.onnx") else {
        return;
    };
    let Some(citrus) = shared_data("yolox_raw_and_v5_format_give_the_same_boxes", "citrus/paper_fig_2dbbox.png") else {
        return;
    };
    let Some(orange) = shared_data("yolox_raw_and_v5_format_give_the_same_boxes", "orange/orchard_113749.jpg") else {
        return;
    };
    let imgs = [load_rgb(&citrus).unwrap(), load_rgb(&orange).unwrap()];
    for align in [LetterboxAlign::BottomRight, LetterboxAlign::Centre] {
        let mut dx = Detector::new(&x, DetectorOptions { conf: 0.1, letterbox: Some(align), ..opts() }).unwrap();
        assert_eq!(dx.info().format, Format::Yolox);
        assert!(dx.info().format_detected);
        let o5 = DetectorOptions { conf: 0.1, format: Some(Format::Yolov5), letterbox: Some(align), ..opts() };
        let mut d5 = Detector::new(&v5, o5).unwrap();
        for (i, img) in imgs.iter().enumerate() {
            let a = dx.detect(img).unwrap();
            let b = d5.detect(img).unwrap();
            assert!(!a.is_empty(), "image {i}: the model finds something at conf 0.1");
            assert_same(&a, &b, 0.5, 1e-4, &format!("image {i} {align:?}"));
        }
    }
}

#[test]
fn oranges_are_found_on_the_orchard_photo() {
    let t = "oranges_are_found_on_the_orchard_photo";
    let (Some(model), Some(names), Some(img), Some(lab)) = (
        shared_data(t, "models/yolox_nano.onnx"),
        shared_data(t, "models/coco.names"),
        shared_data(t, "orange/orchard_113749.jpg"),
        shared_data(t, "orange/orchard_113749.txt"),
    ) else {
        return;
    };
    let img = load_rgb(&img).unwrap();
    let labels: Vec<_> =
        read_yolo_labels(&lab, img.width(), img.height()).unwrap().into_iter().filter(|l| l.class_id == 2).collect();
    assert_eq!(labels.len(), 18);
    let o = DetectorOptions { names: Some(names), classes: ClassFilter::Names(vec!["orange".into()]), ..opts() };
    let mut det = Detector::new(&model, o.clone()).unwrap();
    // Fruit are ~16 px at 416: tiles 3 x 3 bring them to ~45 px.
    let (d, _) =
        detect_tiled(&mut det, &img, &TileOptions { tiles: 3, overlap: 0.2, include_full: true }, 0.45, 300).unwrap();
    assert!(d.iter().all(|d| d.class_name.as_deref() == Some("orange") && d.class_id == 49));
    let c = evaluate_image(&d, &labels, 0.5);
    println!("tiles 3: {c:?} P {:.3} R {:.3} F1 {:.3}", c.precision(), c.recall(), c.f1());
    assert!(c.tp >= 5 && c.precision() >= 0.7, "{c:?}");
    // Whole frame at conf 0.1: fewer, but still some.
    let mut det = Detector::new(&model, DetectorOptions { conf: 0.1, ..o }).unwrap();
    let c = evaluate_image(&det.detect(&img).unwrap(), &labels, 0.5);
    println!("whole frame conf 0.1: {c:?}");
    assert!(c.tp >= 2, "{c:?}");
}

#[test]
fn batch_equals_single_and_grey_gives_nothing() {
    let Some(model) = shared_data("batch_equals_single_and_grey_gives_nothing", "models/yolox_nano.onnx") else {
        return;
    };
    let Some(citrus) = shared_data("batch_equals_single_and_grey_gives_nothing", "citrus/paper_fig_3dbbox.png") else {
        return;
    };
    let mut det = Detector::new(&model, opts()).unwrap();
    let img = load_rgb(&citrus).unwrap();
    let grey = image::RgbImage::from_pixel(640, 480, image::Rgb([114, 114, 114]));
    let single = det.detect(&img).unwrap();
    assert!(!single.is_empty());
    let batch = det.detect_batch(&[&img, &grey, &img]).unwrap();
    assert_eq!(batch.len(), 3);
    assert_eq!(batch[0], single);
    assert_eq!(batch[2], single);
    assert!(batch[1].is_empty(), "a uniform grey frame has no object: {:?}", batch[1]);
    for d in &single {
        assert!(
            d.bbox.x >= 0.0
                && d.bbox.y >= 0.0
                && d.bbox.x + d.bbox.w <= 1280.0
                && d.bbox.y + d.bbox.h <= 720.0
                && d.bbox.w > 0.0,
            "{d:?}"
        );
        assert!(d.score >= 0.25 && d.score <= 1.0);
    }
    let t = det.last_timings();
    assert!(t.infer_ms > 0.0 && t.pre_ms > 0.0);
}

#[test]
fn bad_models_and_names_are_clear_errors() {
    let t = "bad_models_and_names_are_clear_errors";
    let (Some(model), Some(names)) = (shared_data(t, "models/yolox_nano.onnx"), shared_data(t, "models/coco.names"))
    else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("citrus-detect-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let err = |p: &Path, o: DetectorOptions| Detector::new(p, o).err().expect("must fail").to_string();

    let missing = dir.join("nope.onnx");
    let e = err(&missing, opts());
    assert!(e.contains("nope.onnx") && e.to_lowercase().contains("no such file"), "{e}");

    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"this is not a protobuf model at all \x00\x01\x02").unwrap();
    let e = err(&corrupt, opts());
    assert!(e.contains("corrupt.onnx") && e.contains("not a loadable ONNX model"), "{e}");

    let bad_shape = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/detect/tiny_badshape.onnx");
    let e = err(&bad_shape, opts());
    assert!(e.contains("[1, 10, 3]") && e.contains("expected") && e.contains("yolov8 [B, 4+nc, 84]"), "{e}");

    let e = err(
        &model,
        DetectorOptions { names: Some(names.clone()), classes: ClassFilter::Names(vec!["lemon".into()]), ..opts() },
    );
    assert!(e.contains("coco.names") && e.contains("\"lemon\""), "{e}");
    let e = err(&model, DetectorOptions { classes: ClassFilter::Names(vec!["orange".into()]), ..opts() });
    assert!(e.contains("--names"), "{e}");
    let e = err(&model, DetectorOptions { classes: ClassFilter::Ids(vec![80]), ..opts() });
    assert!(e.contains("80 classes"), "{e}");
    let short = dir.join("short.names");
    std::fs::write(&short, "orange\napple\n").unwrap();
    let e = err(&model, DetectorOptions { names: Some(short), ..opts() });
    assert!(e.contains("short.names") && e.contains("2 names") && e.contains("80 classes"), "{e}");
    let e = err(&model, DetectorOptions { imgsz: Some((640, 640)), ..opts() });
    assert!(e.contains("fixed at 416x416"), "{e}");
    let e = err(&model, DetectorOptions { ep: ExecutionProvider::Cuda, ..opts() });
    assert!(e.contains("onnxruntime"), "{e}");
    let e = err(&model, DetectorOptions { format: Some(Format::Yolov8), ..opts() });
    assert!(e.contains("[1, 3549, 85]") && e.contains("yolov8"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn colour_proposals_find_some_oranges_without_a_model() {
    let t = "colour_proposals_find_some_oranges_without_a_model";
    let (Some(img), Some(lab)) =
        (shared_data(t, "orange/orchard_113749.jpg"), shared_data(t, "orange/orchard_113749.txt"))
    else {
        return;
    };
    let img = load_rgb(&img).unwrap();
    let labels = read_yolo_labels(&lab, img.width(), img.height()).unwrap();
    let d = citrus_loc::detect::ColourProposals::default().detect(&img).unwrap();
    let c = evaluate_image(&d, &labels, 0.5);
    println!("colour proposals: {c:?} P {:.3} R {:.3}", c.precision(), c.recall());
    assert!(c.tp >= 3 && c.precision() > 0.15, "{c:?}");
}
