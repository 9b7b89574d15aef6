//! A robot's loop: frames one after the other through one `Pipeline`, which keeps the GPU device,
//! pipelines and buffers, so nothing is reallocated from frame to frame. Prints per-frame latency.
//!
//! cargo run --release --example robot_loop [-- FRAMES]

use citrus_loc::detect::ColourProposals;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::synth::{SceneConfig, generate};
use std::time::Instant;

fn main() -> citrus_loc::Result<()> {
    let n: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let pipeline = Pipeline::new(PipelineOptions::default())?;
    let detector = ColourProposals::default();
    println!("backend: {}", pipeline.backend());
    let mut lat = Vec::new();
    for i in 0..n {
        // Stands in for the camera: a new scene each frame.
        let s = generate(&SceneConfig { seed: 100 + i, ..Default::default() })?;
        let t0 = Instant::now();
        let dets = detector.detect(&s.rgb)?;
        let t_det = t0.elapsed();
        let out = pipeline.run_frame(&FrameInput {
            rgb: (&s.rgb).into(),
            depth_mm: &s.depth_mm,
            camera: &s.camera,
            detections: &dets,
        })?;
        let t = t0.elapsed();
        lat.push(t.as_secs_f64() * 1e3);
        let nearest = out.record.fruits.iter().filter_map(|f| f.location.distance_mm).fold(f64::INFINITY, f64::min);
        println!(
            "frame {i}: {} fruit, nearest {:.0} mm; detection {:.1} ms, after detection {:.1} ms, total {:.1} ms",
            out.record.fruits.len(),
            nearest,
            t_det.as_secs_f64() * 1e3,
            out.record.times.total_ms,
            t.as_secs_f64() * 1e3
        );
    }
    lat.sort_by(|a, b| a.total_cmp(b));
    println!("median latency {:.1} ms over {n} frames", lat[lat.len() / 2]);
    Ok(())
}
