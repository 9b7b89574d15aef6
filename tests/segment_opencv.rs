//! The CPU path against OpenCV: expected results made by scripts/opencv_goldens.py (cvtColor, Otsu,
//! getStructuringElement, morphologyEx, floodFill hole fill, connectedComponents, convexHull and
//! fillConvexPoly) on inputs stored beside them.

use citrus_loc::segment::morphology::{Element, ElementShape, MorphOp, morphology_ex};
use citrus_loc::segment::{components, convex_hull, crcb, hole_fill, otsu};
use image::GrayImage;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/opencv")
}

fn gray(name: &Value) -> GrayImage {
    let p = dir().join(name.as_str().expect("file name"));
    image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).to_luma8()
}

fn cases(kind: &str) -> Vec<Value> {
    let p = dir().join("cases.json");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&p).expect("cases.json")).expect("json");
    let out: Vec<Value> = v["cases"].as_array().expect("cases").iter().filter(|c| c["kind"] == kind).cloned().collect();
    assert!(!out.is_empty(), "no {kind} cases");
    println!("{} {kind} cases from OpenCV {}", out.len(), v["opencv"]);
    out
}

fn shape(s: &Value) -> ElementShape {
    match s.as_str() {
        Some("rect") => ElementShape::Rect,
        Some("cross") => ElementShape::Cross,
        Some("ellipse") => ElementShape::Ellipse,
        other => panic!("shape {other:?}"),
    }
}

#[test]
fn crcb_and_otsu_equal_opencv() {
    for c in cases("crcb") {
        let p = dir().join(c["rgb"].as_str().expect("rgb"));
        let rgb = image::open(&p).expect("rgb png").to_rgb8();
        let m = crcb::crcb_from_rgb(&rgb);
        assert!(m == gray(&c["m"]), "{}: M differs from cv2.cvtColor", p.display());
        assert_eq!(
            otsu::otsu_threshold(&otsu::histogram(&m, None)) as i64,
            c["t"].as_i64().expect("t"),
            "{}",
            p.display()
        );
    }
    for c in cases("otsu") {
        let m = gray(&c["m"]);
        assert_eq!(otsu::otsu_threshold(&otsu::histogram(&m, None)) as i64, c["t"].as_i64().expect("t"), "{}", c["m"]);
    }
}

#[test]
fn elements_equal_get_structuring_element() {
    for c in cases("element") {
        let (w, h) = (c["width"].as_u64().expect("w") as u32, c["height"].as_u64().expect("h") as u32);
        let e = Element::new(shape(&c["shape"]), w, h).expect("element");
        let want: Vec<u8> =
            c["matrix"].as_array().expect("matrix").iter().map(|v| v.as_u64().expect("0/1") as u8).collect();
        assert_eq!(e.to_matrix(), want, "{} {w}x{h}", c["shape"]);
    }
}

#[test]
fn morphology_equals_morphology_ex() {
    for c in cases("morph") {
        let op = match c["op"].as_str() {
            Some("erode") => MorphOp::Erode,
            Some("dilate") => MorphOp::Dilate,
            Some("open") => MorphOp::Open,
            Some("close") => MorphOp::Close,
            other => panic!("op {other:?}"),
        };
        let k = c["size"].as_u64().expect("size") as u32;
        let el = Element::new(shape(&c["shape"]), k, k).expect("element");
        let out = morphology_ex(&gray(&c["in"]), op, &el, c["iterations"].as_u64().expect("it") as u32);
        assert!(out == gray(&c["out"]), "{}", c["out"]);
    }
}

#[test]
fn hole_fill_equals_flood_fill() {
    for c in cases("fill") {
        assert!(hole_fill::hole_fill(&gray(&c["in"])) == gray(&c["out"]), "{}", c["out"]);
    }
}

#[test]
fn region_and_hull_equal_opencv() {
    for c in cases("hull") {
        let blob = gray(&c["in"]);
        let want_region = gray(&c["region"]);
        let region = components::main_region(&blob, false);
        if c["region_unique"].as_bool() == Some(true) {
            assert!(region == want_region, "{}: largest component", c["region"]);
        }
        let hull = convex_hull::hull_chain(&convex_hull::row_extremes(&want_region));
        let mut ours: Vec<(i32, i32)> = hull.clone();
        let mut theirs: Vec<(i32, i32)> = c["hull"]
            .as_array()
            .expect("hull")
            .iter()
            .map(|p| (p[0].as_i64().expect("x") as i32, p[1].as_i64().expect("y") as i32))
            .collect();
        ours.sort();
        theirs.sort();
        assert_eq!(ours, theirs, "{}: hull vertices vs cv2.convexHull", c["hull"]);
        // I_C may differ from fillConvexPoly only on pixels whose centre is within 1 px of the hull's edges.
        let mask = convex_hull::hull_mask(&hull, want_region.width(), want_region.height());
        let poly = gray(&c["fill"]);
        let mut differ = 0;
        for (x, y, p) in mask.enumerate_pixels() {
            if p[0] != poly.get_pixel(x, y)[0] {
                differ += 1;
                let d = (0..hull.len())
                    .map(|i| seg_dist((x as f64, y as f64), hull[i], hull[(i + 1) % hull.len()]))
                    .fold(f64::INFINITY, f64::min);
                assert!(d <= 1.0, "{}: ({x},{y}) differs {d:.2} px from the hull boundary", c["fill"]);
            }
        }
        println!("{}: {differ} boundary pixels differ from fillConvexPoly", c["fill"]);
    }
}

fn seg_dist(p: (f64, f64), a: (i32, i32), b: (i32, i32)) -> f64 {
    let (ax, ay, bx, by) = (a.0 as f64, a.1 as f64, b.0 as f64, b.1 as f64);
    let (dx, dy) = (bx - ax, by - ay);
    let l2 = dx * dx + dy * dy;
    let t = if l2 == 0.0 { 0.0 } else { (((p.0 - ax) * dx + (p.1 - ay) * dy) / l2).clamp(0.0, 1.0) };
    ((p.0 - ax - t * dx).powi(2) + (p.1 - ay - t * dy).powi(2)).sqrt()
}
