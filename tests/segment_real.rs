//! Real fruit: the authors' citrus frame (../shared/data/citrus), boxes inside the drawn rectangles.
//! GPU equals CPU; t equals OpenCV's on the same crop (where python3 with OpenCV is present); I_C
//! covers the fruit.

mod common;

use citrus_loc::Backend;
use citrus_loc::segment::{BoxItem, ChromaMap, PixelBox, SegmentParams, Segmenter, crop_rgb};
use std::process::Command;

/// (box inside a drawn rectangle, a pixel at the middle of the visible fruit), frame pixels.
type BoxAndPoint = ((f32, f32, f32, f32), (u32, u32));
const FRUIT: [BoxAndPoint; 4] = [
    ((988.0, 382.0, 64.0, 66.0), (1036, 411)),
    ((868.0, 392.0, 74.0, 68.0), (905, 425)),
    ((782.0, 428.0, 68.0, 74.0), (810, 465)),
    ((680.0, 283.0, 54.0, 52.0), (705, 307)),
];

fn boxes() -> Vec<BoxItem> {
    FRUIT.iter().map(|&((x, y, w, h), _)| BoxItem { frame: 0, bbox: PixelBox { x, y, w, h } }).collect()
}

#[test]
fn real_citrus_gpu_equals_cpu_and_covers_fruit() {
    let Some(path) = common::shared_data("real_citrus_gpu_equals_cpu_and_covers_fruit", "citrus/paper_fig_2dbbox.png")
    else {
        return;
    };
    let frame = citrus_loc::image_io::load_rgb(&path).expect("citrus frame");
    // The shade-normalised map (the default) and the paper's, which OpenCV's t is checked on below.
    let mut cpu = None;
    for chroma in [ChromaMap::Shaded, ChromaMap::CrCb] {
        cpu = Some(covers_and_gpu_equals_cpu(&frame, &SegmentParams { chroma, ..Default::default() }));
    }
    let cpu = cpu.expect("ran");
    // OpenCV's Otsu t on the very same crops.
    let dir = std::env::temp_dir().join(format!("citrus_real_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut files = Vec::new();
    for (i, b) in cpu.boxes.iter().enumerate() {
        let f = dir.join(format!("crop{i}.png"));
        crop_rgb(&frame, &b.crop).save(&f).expect("save crop");
        files.push(f.display().to_string());
    }
    let script = "import sys, cv2, numpy as np\nfor f in sys.argv[1:]:\n    rgb = cv2.cvtColor(cv2.imread(f), cv2.COLOR_BGR2RGB)\n    y = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb).astype(np.int32)\n    m = np.clip(y[..., 1] - y[..., 2], 0, 255).astype(np.uint8)\n    print(int(cv2.threshold(m, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)[0]))\n";
    match Command::new("python3").arg("-c").arg(script).args(&files).output() {
        Ok(o) if o.status.success() => {
            let ts: Vec<u8> =
                String::from_utf8_lossy(&o.stdout).lines().map(|l| l.trim().parse().expect("t")).collect();
            let ours: Vec<u8> = cpu.boxes.iter().map(|b| b.t).collect();
            assert_eq!(ours, ts, "Otsu t against OpenCV on the same crops");
            println!("t equals OpenCV's: {ts:?}");
        }
        other => {
            if std::env::var_os(common::REQUIRE_DATA_ENV).is_some() {
                panic!("python3 with OpenCV is required here: {other:?}");
            }
            println!("SKIP OpenCV comparison: python3 with cv2 not available ({other:?})");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Segments the frame's boxes with `params`: each fruit centre inside I_C, I_C about the box's
/// size, and the GPU equal to the CPU. Returns the CPU's result.
fn covers_and_gpu_equals_cpu(frame: &image::RgbImage, params: &SegmentParams) -> citrus_loc::segment::SegmentOutput {
    let cpu = Segmenter::new(Backend::Cpu).expect("cpu").run(&[frame], &boxes(), params).expect("cpu run");
    for (b, &(_, (fx, fy))) in cpu.boxes.iter().zip(FRUIT.iter()) {
        let (lx, ly) = (fx - b.crop.x, fy - b.crop.y);
        assert_eq!(b.hull_mask.get_pixel(lx, ly)[0], 255, "fruit centre ({fx},{fy}) outside I_C of box {:?}", b.bbox);
        let ratio = b.hull_area as f32 / (b.bbox.w * b.bbox.h);
        // The first fruit is half hidden by a leaf, so the floor is low; the ceiling stops a hull that leaks.
        assert!((0.2..1.3).contains(&ratio), "I_C covers {ratio:.2} of box {:?}", b.bbox);
        assert!(b.region_area <= b.hull_area && b.region_area > 0);
        println!(
            "{:?} box {:?}: t {} I_O {} px, I_C {} px ({:.0}% of the box), {} hull vertices",
            params.chroma,
            b.bbox,
            b.t,
            b.region_area,
            b.hull_area,
            ratio * 100.0,
            b.hull.len()
        );
    }
    if common::gpu_available("real_citrus_gpu_equals_cpu") {
        let gpu = Segmenter::new(Backend::Gpu).expect("gpu").run(&[frame], &boxes(), params).expect("gpu run");
        for (g, c) in gpu.boxes.iter().zip(&cpu.boxes) {
            assert_eq!(g, c, "GPU differs from CPU on box {:?}", c.bbox);
        }
    }
    cpu
}
