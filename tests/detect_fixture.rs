//! Exact decoding of the tiny fixture models of scripts/detect_fixture.py (one per output layout),
//! run for real through ort on tract, against the expected boxes the script computed with NumPy.

use citrus_loc::detect::{ClassFilter, Detection, Detector, DetectorOptions, Format, LetterboxAlign, PixelBox};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/detect").join(name)
}

fn expected(key: &str) -> Vec<Detection> {
    let text = std::fs::read_to_string(fixture("expected.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["expected"][key]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| Detection {
            bbox: PixelBox {
                x: d["x"].as_f64().unwrap() as f32,
                y: d["y"].as_f64().unwrap() as f32,
                w: d["w"].as_f64().unwrap() as f32,
                h: d["h"].as_f64().unwrap() as f32,
            },
            score: d["score"].as_f64().unwrap() as f32,
            class_id: d["class_id"].as_u64().unwrap() as usize,
            class_name: None,
        })
        .collect()
}

fn image() -> image::RgbImage {
    // 128x96: letterbox scale 0.5 into 64x64 (centred: pad 8 rows on top).
    image::RgbImage::from_fn(128, 96, |x, y| image::Rgb([(x * 2) as u8, (y * 2) as u8, 77]))
}

fn check(got: &[Detection], want: &[Detection], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?}\nwant {want:?}");
    for (g, w) in got.iter().zip(want) {
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-3;
        assert!(
            close(g.bbox.x, w.bbox.x)
                && close(g.bbox.y, w.bbox.y)
                && close(g.bbox.w, w.bbox.w)
                && close(g.bbox.h, w.bbox.h)
                && (g.score - w.score).abs() <= 1e-5
                && g.class_id == w.class_id,
            "{what}: {g:?} vs {w:?}"
        );
    }
}

#[test]
fn each_format_decodes_exactly_and_is_detected_from_its_shape() {
    for (file, key, format) in [
        ("tiny_yolov5.onnx", "yolov5", Format::Yolov5),
        ("tiny_yolov8.onnx", "yolov8", Format::Yolov8),
        ("tiny_yolox.onnx", "yolox", Format::Yolox),
    ] {
        let mut d = Detector::new(&fixture(file), DetectorOptions::default()).unwrap();
        assert_eq!((d.info().format, d.info().format_detected, d.info().num_classes), (format, true, 2), "{file}");
        let want = expected(key);
        assert!(!want.is_empty());
        check(&d.detect(&image()).unwrap(), &want, key);
        // Forcing the same format gives the same result.
        let mut d =
            Detector::new(&fixture(file), DetectorOptions { format: Some(format), ..Default::default() }).unwrap();
        assert!(!d.info().format_detected);
        check(&d.detect(&image()).unwrap(), &want, key);
    }
}

#[test]
fn class_filter_and_thresholds_apply() {
    let f = fixture("tiny_yolov5.onnx");
    let mut d =
        Detector::new(&f, DetectorOptions { classes: ClassFilter::Ids(vec![1]), ..Default::default() }).unwrap();
    check(&d.detect(&image()).unwrap(), &expected("yolov5_class1"), "class 1");
    // A higher confidence keeps the prefix of the expected list above it.
    let want: Vec<_> = expected("yolov5").into_iter().filter(|e| e.score >= 0.5).collect();
    assert!(want.len() >= 2);
    let mut d = Detector::new(&f, DetectorOptions { conf: 0.5, ..Default::default() }).unwrap();
    check(&d.detect(&image()).unwrap(), &want, "conf 0.5");
    let mut d = Detector::new(&f, DetectorOptions { max_det: 1, ..Default::default() }).unwrap();
    check(&d.detect(&image()).unwrap(), &expected("yolov5")[..1], "max 1");
    // Class-agnostic NMS drops the class-1 box lying on the class-0 box.
    let mut d = Detector::new(&f, DetectorOptions { class_agnostic: true, ..Default::default() }).unwrap();
    assert_eq!(d.detect(&image()).unwrap().len(), expected("yolov5").len() - 1);
}

#[test]
fn letterbox_override_moves_the_boxes() {
    // Without the 8 top rows of padding, the box the centred letterbox puts in the padding lands
    // in the image, and every other box moves down.
    let o = DetectorOptions { letterbox: Some(LetterboxAlign::BottomRight), ..Default::default() };
    let mut d = Detector::new(&fixture("tiny_yolov5.onnx"), o).unwrap();
    let want = expected("yolov5_bottom_right");
    assert_eq!(want.len(), expected("yolov5").len() + 1);
    check(&d.detect(&image()).unwrap(), &want, "bottom-right");
}

#[test]
fn dynamic_batch_and_input_size() {
    let f = fixture("tiny_yolov8_dynamic.onnx");
    // At the default 640 the 84-point output fits no format: a clear error asking for the format.
    let e = Detector::new(&f, DetectorOptions::default()).err().expect("must fail").to_string();
    assert!(e.contains("fits no format") && e.contains("640x640"), "{e}");
    let mut d = Detector::new(&f, DetectorOptions { imgsz: Some((64, 64)), ..Default::default() }).unwrap();
    assert_eq!((d.info().batch, d.info().input_w, d.info().format), (None, 64, Format::Yolov8));
    let img = image();
    let other = image::RgbImage::from_pixel(128, 96, image::Rgb([0, 0, 0]));
    // Three images in one run of batch 3: each gets the full expected list.
    let got = d.detect_batch(&[&img, &other, &img]).unwrap();
    assert_eq!(got.len(), 3);
    for g in &got {
        check(g, &expected("yolov8"), "dynamic");
    }
    // max_batch 2 splits the same call into two runs with the same result.
    let o = DetectorOptions { imgsz: Some((64, 64)), max_batch: 2, ..Default::default() };
    let mut d = Detector::new(&f, o).unwrap();
    assert_eq!(d.detect_batch(&[&img, &other, &img]).unwrap(), got);
}

#[test]
fn model_and_colour_detectors_share_one_interface() {
    use citrus_loc::detect::{ColourProposals, FruitDetector};
    let mut model = Detector::new(&fixture("tiny_yolov5.onnx"), DetectorOptions::default()).unwrap();
    let mut colour = ColourProposals::default();
    let img = image();
    let dets: Vec<&mut dyn FruitDetector> = vec![&mut model, &mut colour];
    let got: Vec<Vec<citrus_loc::detect::Detection>> =
        dets.into_iter().map(|d| d.detect_boxes((&img).into(), None, None).unwrap()).collect();
    // The model's constant head gives its boxes; the colour proposals' boxes on the gradient frame
    // are scored like a model's (the cluster-splitting proposals may find an orange-ish patch there).
    assert_eq!(got[0].len(), expected("yolov5").len());
    assert!(got[1].len() <= 1, "{:?}", got[1]);
    assert!(got.iter().flatten().all(|d| (0.0..=1.0).contains(&d.score)), "{got:?}");
}
