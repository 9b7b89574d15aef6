//! The chain on a synthetic 1920x1080 frame with 8 fruit of 80 to 160 px, 40% of their depth
//! missing: after detection (the target: at most 20 ms on the CPU path), with the colour proposals
//! included, and frames per second in batch mode (4 frames a batch); CPU and GPU.

use citrus_loc::Backend;
use citrus_loc::detect::ColourProposals;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::synth::{SceneConfig, generate};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let scenes: Vec<_> =
        (0..4).map(|i| generate(&SceneConfig { seed: 1 + i, ..Default::default() }).expect("scene")).collect();
    let det = ColourProposals::default();
    let dets: Vec<_> = scenes.iter().map(|s| det.detect(&s.rgb).expect("detect")).collect();
    let inputs: Vec<FrameInput> = scenes
        .iter()
        .zip(&dets)
        .map(|(s, d)| FrameInput { rgb: &s.rgb, depth_mm: &s.depth_mm, camera: &s.camera, detections: d })
        .collect();
    println!("boxes per frame: {:?}", dets.iter().map(|d| d.len()).collect::<Vec<_>>());
    let mut backends =
        vec![("cpu", Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).expect("cpu"))];
    if let Ok(p) = Pipeline::new(PipelineOptions { backend: Backend::Gpu, ..Default::default() }) {
        println!("GPU: {}", p.backend());
        backends.push(("gpu", p));
    }
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(10);
    for (name, p) in &backends {
        g.throughput(Throughput::Elements(1));
        g.bench_function(format!("after_detection/{name}"), |b| b.iter(|| p.run_frame(&inputs[0]).expect("run")));
        g.bench_function(format!("with_colour_proposals/{name}"), |b| {
            b.iter(|| {
                let d = det.detect(&scenes[0].rgb).expect("detect");
                p.run_frame(&FrameInput { detections: &d, ..inputs[0] }).expect("run")
            })
        });
        g.throughput(Throughput::Elements(inputs.len() as u64));
        g.bench_function(format!("batch_of_4_frames/{name}"), |b| b.iter(|| p.run_batch(&inputs).expect("batch")));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
