//! GPU and CPU paths of the segmentation chain give bit-identical outputs for every stage: M, t,
//! the mask after each stage (isolated by switching the later stages off), I_O, I_C and the hull.
//! Random inputs from a fixed seed, printed; `CITRUS_TEST_SEED` runs another one.

mod common;

use citrus_loc::Backend;
use citrus_loc::segment::morphology::{ElementShape, MorphOp};
use citrus_loc::segment::{BoxItem, ChromaMap, MorphStep, PixelBox, SegmentParams, Segmenter};
use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// An orchard-like frame: noisy green background, orange discs, speckle.
fn random_frame(rng: &mut ChaCha8Rng, w: u32, h: u32) -> RgbImage {
    let mut img = RgbImage::from_fn(w, h, |_, _| {
        image::Rgb([rng.gen_range(20..90), rng.gen_range(60..160), rng.gen_range(10..80)])
    });
    let n = rng.gen_range(1..8);
    for _ in 0..n {
        let (cx, cy) = (rng.gen_range(0..w) as i64, rng.gen_range(0..h) as i64);
        let r = rng.gen_range(1..=(w.min(h) as i64 / 3).max(1));
        for y in (cy - r).max(0)..(cy + r).min(h as i64) {
            for x in (cx - r).max(0)..(cx + r).min(w as i64) {
                if (x - cx).pow(2) + (y - cy).pow(2) <= r * r {
                    img.put_pixel(
                        x as u32,
                        y as u32,
                        image::Rgb([rng.gen_range(200..=255), rng.gen_range(90..170), rng.gen_range(0..60)]),
                    );
                }
            }
        }
    }
    for p in img.pixels_mut() {
        if rng.gen_ratio(1, 30) {
            *p = image::Rgb([rng.r#gen(), rng.r#gen(), rng.r#gen()]);
        }
    }
    img
}

fn stage_params() -> Vec<(&'static str, SegmentParams)> {
    let full = SegmentParams::default();
    let none = SegmentParams { morphology: vec![], fill_holes: false, keep_all: true, ..full.clone() };
    let step = |op, shape, size, iterations| MorphStep { op, shape, size: Some(size), iterations };
    vec![
        ("threshold", none.clone()),
        ("threshold of the plain Cr-Cb map", SegmentParams { chroma: ChromaMap::CrCb, ..none.clone() }),
        (
            "erode rect 3",
            SegmentParams { morphology: vec![step(MorphOp::Erode, ElementShape::Rect, 3, 1)], ..none.clone() },
        ),
        (
            "dilate cross 5 x2",
            SegmentParams { morphology: vec![step(MorphOp::Dilate, ElementShape::Cross, 5, 2)], ..none.clone() },
        ),
        (
            "open ellipse 7",
            SegmentParams { morphology: vec![step(MorphOp::Open, ElementShape::Ellipse, 7, 1)], ..none.clone() },
        ),
        (
            "close ellipse 9 x3",
            SegmentParams { morphology: vec![step(MorphOp::Close, ElementShape::Ellipse, 9, 3)], ..none.clone() },
        ),
        // Spans wider than one 32-pixel word and anchors more than a word away (the GPU's bit rows).
        (
            "dilate ellipse 45",
            SegmentParams { morphology: vec![step(MorphOp::Dilate, ElementShape::Ellipse, 45, 1)], ..none.clone() },
        ),
        (
            "dilate rect 71",
            SegmentParams { morphology: vec![step(MorphOp::Dilate, ElementShape::Rect, 71, 1)], ..none.clone() },
        ),
        ("hole fill", SegmentParams { fill_holes: true, ..none.clone() }),
        ("main region", SegmentParams { keep_all: false, ..none.clone() }),
        ("full chain (defaults)", full.clone()),
        ("full chain, plain Cr-Cb map", SegmentParams { chroma: ChromaMap::CrCb, ..full }),
    ]
}

fn compare(gpu: &Segmenter, cpu: &Segmenter, frames: &[&RgbImage], boxes: &[BoxItem], what: &str) {
    for (name, params) in stage_params() {
        let g = gpu.run(frames, boxes, &params).expect("gpu run");
        let c = cpu.run(frames, boxes, &params).expect("cpu run");
        assert_eq!(g.boxes.len(), c.boxes.len());
        for (i, (a, b)) in g.boxes.iter().zip(&c.boxes).enumerate() {
            let ctx = format!("{what} / {name} / box {i} crop {:?}", a.crop);
            assert_eq!(a.crop, b.crop, "{ctx}: crop");
            assert!(a.crcb == b.crcb, "{ctx}: M differs");
            assert_eq!(a.t, b.t, "{ctx}: t");
            assert!(a.region == b.region, "{ctx}: region differs");
            assert_eq!(a.hull, b.hull, "{ctx}: hull vertices");
            assert!(a.hull_mask == b.hull_mask, "{ctx}: hull mask differs");
            assert_eq!((a.region_area, a.hull_area), (b.region_area, b.hull_area), "{ctx}: areas");
        }
    }
}

#[test]
fn gpu_equals_cpu_on_odd_sizes_and_mixed_batches() {
    if !common::gpu_available("gpu_equals_cpu_on_odd_sizes_and_mixed_batches") {
        return;
    }
    let gpu = Segmenter::new(Backend::Gpu).expect("gpu");
    let cpu = Segmenter::new(Backend::Cpu).expect("cpu");
    let mut rng = ChaCha8Rng::seed_from_u64(common::seed("gpu_equals_cpu_on_odd_sizes_and_mixed_batches", 20221));

    // Exact crop sizes (no margin): 1x1, 2x3, 37x23, 640x480, each alone.
    for &(w, h) in &[(1u32, 1u32), (2, 3), (37, 23), (640, 480)] {
        let f = random_frame(&mut rng, w + 20, h + 20);
        let bx = BoxItem { frame: 0, bbox: PixelBox { x: 10.0, y: 10.0, w: w as f32, h: h as f32 } };
        let none_margin = |p: SegmentParams| SegmentParams { margin: 0.0, ..p };
        for (name, params) in stage_params() {
            let params = none_margin(params);
            let g = gpu.run(&[&f], &[bx], &params).expect("gpu");
            let c = cpu.run(&[&f], &[bx], &params).expect("cpu");
            assert_eq!((g.boxes[0].crop.w, g.boxes[0].crop.h), (w, h));
            assert_eq!(g.boxes[0].t, c.boxes[0].t, "{w}x{h} {name}: t");
            assert!(g.boxes[0].crcb == c.boxes[0].crcb, "{w}x{h} {name}: M");
            assert!(g.boxes[0].region == c.boxes[0].region, "{w}x{h} {name}: region");
            assert_eq!(g.boxes[0].hull, c.boxes[0].hull, "{w}x{h} {name}: hull");
            assert!(g.boxes[0].hull_mask == c.boxes[0].hull_mask, "{w}x{h} {name}: hull mask");
        }
    }

    // Batches of 1 to 64 boxes of mixed sizes over three frames, boxes partly outside included.
    let frames: Vec<RgbImage> = (0..3).map(|_| random_frame(&mut rng, 320, 240)).collect();
    let refs: Vec<&RgbImage> = frames.iter().collect();
    for &n in &[1usize, 7, 64] {
        let boxes: Vec<BoxItem> = (0..n)
            .map(|_| {
                let (w, h) = (rng.gen_range(1.0..120.0f32), rng.gen_range(1.0..120.0f32));
                // Some boxes reach outside the frame; each keeps at least part of it.
                let (x, y) = (rng.gen_range(-w / 2.0..319.0), rng.gen_range(-h / 2.0..239.0));
                BoxItem { frame: rng.gen_range(0..3), bbox: PixelBox { x, y, w, h } }
            })
            .collect();
        compare(&gpu, &cpu, &refs, &boxes, &format!("batch of {n}"));
    }
}

#[test]
fn gpu_equals_cpu_on_uniform_crops() {
    if !common::gpu_available("gpu_equals_cpu_on_uniform_crops") {
        return;
    }
    let gpu = Segmenter::new(Backend::Gpu).expect("gpu");
    let cpu = Segmenter::new(Backend::Cpu).expect("cpu");
    // Uniform colour, all background (green), all foreground (orange), and a half/half crop.
    let frames = [
        RgbImage::from_pixel(64, 48, image::Rgb([120, 120, 120])),
        RgbImage::from_pixel(64, 48, image::Rgb([30, 140, 40])),
        RgbImage::from_pixel(64, 48, image::Rgb([250, 130, 20])),
        RgbImage::from_fn(64, 48, |x, _| if x < 32 { image::Rgb([250, 130, 20]) } else { image::Rgb([30, 140, 40]) }),
    ];
    let refs: Vec<&RgbImage> = frames.iter().collect();
    let boxes: Vec<BoxItem> =
        (0..4).map(|f| BoxItem { frame: f, bbox: PixelBox { x: 8.0, y: 6.0, w: 48.0, h: 36.0 } }).collect();
    compare(&gpu, &cpu, &refs, &boxes, "uniform crops");
    let out = cpu.run(&refs, &boxes, &SegmentParams::default()).expect("cpu");
    // A uniform crop has no threshold to find: t = 0 and M = const; nothing or everything is fruit.
    assert_eq!(out.boxes[0].t, 0);
    // The orange half (columns < 32) is the region, whole.
    let b3 = &out.boxes[3];
    assert_eq!(b3.region_area, b3.crop.h * (32 - b3.crop.x));
    assert_eq!(b3.hull_area, b3.region_area);
}

#[test]
fn empty_batch_and_bad_boxes() {
    let cpu = Segmenter::new(Backend::Cpu).expect("cpu");
    let f = RgbImage::new(10, 10);
    let out = cpu.run(&[&f], &[], &SegmentParams::default()).expect("empty batch");
    assert!(out.boxes.is_empty());
    let outside = BoxItem { frame: 0, bbox: PixelBox { x: 50.0, y: 50.0, w: 5.0, h: 5.0 } };
    let e = cpu.run(&[&f], &[outside], &SegmentParams::default()).unwrap_err().to_string();
    assert!(e.contains("box 0") && e.contains("outside"), "{e}");
    let nan = BoxItem { frame: 0, bbox: PixelBox { x: f32::NAN, y: 0.0, w: 5.0, h: 5.0 } };
    assert!(cpu.run(&[&f], &[nan], &SegmentParams::default()).is_err());
    let wrong_frame = BoxItem { frame: 3, bbox: PixelBox { x: 0.0, y: 0.0, w: 5.0, h: 5.0 } };
    assert!(cpu.run(&[&f], &[wrong_frame], &SegmentParams::default()).unwrap_err().to_string().contains("frame 3"));
    let zero = RgbImage::new(0, 0);
    let bx = BoxItem { frame: 0, bbox: PixelBox { x: 0.0, y: 0.0, w: 5.0, h: 5.0 } };
    assert!(cpu.run(&[&zero], &[bx], &SegmentParams::default()).unwrap_err().to_string().contains("zero size"));
}

#[test]
fn batches_over_the_buffer_limit_are_split_not_refused() {
    if !common::gpu_available("batches_over_the_buffer_limit_are_split_not_refused") {
        return;
    }
    let gpu = Segmenter::new(Backend::Gpu).expect("gpu");
    let mut rng =
        ChaCha8Rng::seed_from_u64(common::seed("batches_over_the_buffer_limit_are_split_not_refused", 972445));
    let f = random_frame(&mut rng, 200, 150);
    let boxes: Vec<BoxItem> = (0..12)
        .map(|i| BoxItem { frame: 0, bbox: PixelBox { x: (i * 15) as f32, y: (i * 10) as f32, w: 40.0, h: 30.0 } })
        .collect();
    let whole = gpu.run(&[&f], &boxes, &SegmentParams::default()).expect("one submission");
    // At most ~3 crops per submission: the batch goes in several pieces with the same result.
    let split =
        gpu.run(&[&f], &boxes, &SegmentParams { gpu_max_pixels: Some(5000), ..Default::default() }).expect("split");
    assert_eq!(whole.boxes, split.boxes);
}
