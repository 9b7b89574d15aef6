//! Tracker benchmark: one [`Tracker::update_observations`] with 50 fruit in a 1920x1080 frame
//! (tracks warmed over 10 frames of a camera sliding 40 px a frame, with box noise), and the tracker
//! over a synthetic drive-by's true boxes (`synth::sequence`, 12 frames of 16 fruit).
//!
//! `cargo bench --bench track -- --warm-up-time 1 --measurement-time 5`

use citrus_loc::camera::{CameraIntrinsics, ZED2_FHD};
use citrus_loc::rect::PixelBox;
use citrus_loc::rng::SplitMix64;
use citrus_loc::synth::sequence::{Sequence, SequenceConfig};
use citrus_loc::track::{Observation, TrackOptions, Tracker};
use criterion::{BatchSize, Criterion};
use std::hint::black_box;

/// 50 fruit on a 10 x 5 grid (spacing 190 x 200 px) at depths 500..900 mm, shifted by the camera's
/// travel (20 mm a frame), box noise of 2 px.
fn frame(k: usize, rng: &mut SplitMix64) -> Vec<Observation> {
    let cam = ZED2_FHD;
    (0..50)
        .map(|i| {
            let z = 500.0 + 8.0 * i as f64;
            let shift = cam.fx_px * 20.0 * k as f64 / z;
            let (gx, gy) = ((i % 10) as f64, (i / 10) as f64);
            let size = cam.fx_px * 70.0 / z;
            let x = 60.0 + 190.0 * gx + 400.0 - shift + rng.range(-2.0, 2.0);
            let y = 80.0 + 200.0 * gy + rng.range(-2.0, 2.0);
            let bbox = PixelBox { x: x as f32, y: y as f32, w: size as f32, h: size as f32 };
            let u = x + size / 2.0 - cam.cx_px;
            let centre = [u * z / cam.fx_px, (y + size / 2.0 - cam.cy_px) * z / cam.fy_px, z];
            Observation {
                bbox,
                score: if i % 7 == 0 { 0.3 } else { 0.9 },
                centre_mm: Some(centre),
                depth_mm: Some(z),
                size_mm: [Some(70.0), Some(70.0), Some(62.0)],
            }
        })
        .collect()
}

fn bench_update(c: &mut Criterion) {
    let cam: CameraIntrinsics = ZED2_FHD;
    let mut rng = SplitMix64::new(7);
    let mut tracker = Tracker::new(TrackOptions::default()).expect("default options");
    for k in 0..10 {
        tracker.update_observations(&cam, &frame(k, &mut rng));
    }
    let next = frame(10, &mut rng);
    let out = tracker.clone().update_observations(&cam, &next);
    let kept = out.iter().filter(|t| t.track_id.is_some()).count();
    eprintln!("track bench: 50 fruit, {kept} keep a counted track in the timed frame");
    c.bench_function("track/update_50_fruit", |b| {
        b.iter_batched(|| tracker.clone(), |mut t| black_box(t.update_observations(&cam, &next)), BatchSize::SmallInput)
    });
}

fn bench_sequence(c: &mut Criterion) {
    let cfg = SequenceConfig { frames: 12, ..Default::default() };
    let seq = Sequence::new(&cfg).expect("sequence");
    let frames: Vec<Vec<Observation>> = (0..cfg.frames)
        .map(|k| {
            let f = seq.render(k).expect("frame");
            f.scene
                .fruits
                .iter()
                .map(|t| Observation {
                    bbox: t.box_px,
                    score: 0.9,
                    centre_mm: Some(t.centre_mm),
                    depth_mm: Some(t.centre_mm[2]),
                    size_mm: t.diameters_mm.map(Some),
                })
                .collect()
        })
        .collect();
    c.bench_function("track/sequence_12_frames_true_boxes", |b| {
        b.iter(|| {
            let mut t = Tracker::new(TrackOptions::default()).expect("default options");
            for f in &frames {
                black_box(t.update_observations(&cfg.camera, f));
            }
            black_box(t.counted().len())
        })
    });
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench_update(&mut c);
    bench_sequence(&mut c);
    c.final_summary();
}
