//! What `citrus-loc node` adds to the chain for a 1920x1080 pair, on its own (no DDS traffic on the
//! same cores): decoding the colour message (rgb8, bgra8, and JPEG as a CompressedImage), decoding a
//! 32FC1 depth message to mm, pairing by stamp, and encoding the Detection3DArray and MarkerArray of
//! a frame with 12 fruit.
//!
//! `cargo bench --bench node -- --warm-up-time 1 --measurement-time 5`

use citrus_loc::Backend;
use citrus_loc::camera::ZED2_FHD;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::ros2::cdr::CdrWriter;
use citrus_loc::ros2::live::pair::{Held, Pairer};
use citrus_loc::ros2::live::{ColourType, decode_colour, decode_depth};
use citrus_loc::ros2::msgs::{Header, encode_detection3d_array, encode_marker_array};
use citrus_loc::ros2::write::FrameResult;
use citrus_loc::synth::{SceneConfig, generate};
use criterion::{BatchSize, Criterion};
use std::hint::black_box;
use std::time::Instant;

const STAMP: u64 = 1_700_000_000_000_000_000;

fn header(w: &mut CdrWriter) {
    Header { stamp_ns: STAMP, frame_id: "camera_color_optical_frame".into() }.write(w);
}

/// A `sensor_msgs/msg/Image` message (little-endian CDR).
fn image_msg(enc: &str, w: u32, h: u32, step: u32, data: &[u8]) -> Vec<u8> {
    let mut c = CdrWriter::new(true);
    header(&mut c);
    c.u32(h);
    c.u32(w);
    c.string(enc);
    c.u8(0);
    c.u32(step);
    c.bytes(data);
    c.finish()
}

fn main() {
    let cam = ZED2_FHD;
    let cfg = SceneConfig { seed: 5, n_fruit: 12, diameter_px: (60.0, 120.0), camera: cam, ..Default::default() };
    let s = generate(&cfg).expect("scene");
    let (w, h) = (cam.width, cam.height);
    let rgb8 = image_msg("rgb8", w, h, w * 3, s.rgb.as_raw());
    let bgra: Vec<u8> = s.rgb.as_raw().chunks_exact(3).flat_map(|p| [p[2], p[1], p[0], 255]).collect();
    let bgra8 = image_msg("bgra8", w, h, w * 4, &bgra);
    let metres: Vec<u8> = s.depth_u16().iter().flat_map(|&v| (v as f32 / 1000.0).to_le_bytes()).collect();
    let depth = image_msg("32FC1", w, h, w * 4, &metres);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90).encode_image(&s.rgb).expect("jpeg");
    let mut c = CdrWriter::new(true);
    header(&mut c);
    c.string("jpeg");
    c.bytes(&jpeg);
    let compressed = c.finish();

    let pipe = Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).expect("pipeline");
    let dets = s.truth_detections();
    let input = FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &dets };
    let out = pipe.run_frame(&input).expect("chain");
    let result = FrameResult::from_record(&out.record, STAMP, "camera_color_optical_frame");
    let hdr = Header { stamp_ns: STAMP, frame_id: "camera_color_optical_frame".into() };

    let mut c = Criterion::default().configure_from_args();
    let mut g = c.benchmark_group("node_1080p");
    g.bench_function("colour_rgb8", |b| b.iter(|| decode_colour(black_box(&rgb8), ColourType::Raw).unwrap()));
    g.bench_function("colour_bgra8", |b| b.iter(|| decode_colour(black_box(&bgra8), ColourType::Raw).unwrap()));
    g.bench_function("colour_jpeg_q90", |b| {
        b.iter(|| decode_colour(black_box(&compressed), ColourType::Compressed).unwrap())
    });
    g.bench_function("depth_32fc1", |b| b.iter(|| decode_depth(black_box(&depth), (w, h), None, 1.0).unwrap()));
    // Pairing moves the messages DDS handed over; their copies are made outside the timing.
    g.bench_function("pair", |b| {
        let held = |msg: Vec<u8>| Held { stamp_ns: STAMP, frame_id: String::new(), msg, arrived: Instant::now() };
        b.iter_batched(
            || (held(rgb8.clone()), held(depth.clone())),
            |(c, d)| {
                let mut p = Pairer::new(20_000_000, "info");
                assert!(p.push_depth(d).is_none());
                black_box(p.push_colour(c).is_some())
            },
            BatchSize::LargeInput,
        )
    });
    g.bench_function("encode_outputs_12_fruit", |b| {
        b.iter(|| {
            let d = encode_detection3d_array(&hdr, &result.detections());
            let m = encode_marker_array(&hdr, &result.markers());
            black_box(d.len() + m.len())
        })
    });
    g.finish();
    c.final_summary();
}
