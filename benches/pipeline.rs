//! The chain on synthetic 1920x1080 frames with 8 fruit of 80 to 160 px, 40% of their depth
//! missing: after detection (the target: at most 20 ms on the CPU path), with the colour proposals
//! included, and batches of 1, 4 and 16 frames; the CPU path and the GPU path side by side.
//!
//! Before timing, each GPU case prints what one run moves and costs, from the frame JSON's `gpu`
//! block: queue submissions, bytes uploaded (`Queue::write_buffer`) and read back per frame, and
//! the host's CPU time against the CPU path's `total_ms` on the same frames. `CITRUS_BENCH_QUICK=1` shortens every
//! case to 10 samples over about a second (scripts/gpu_bench.sh sets it unless told otherwise).

use citrus_loc::Backend;
use citrus_loc::detect::ColourProposals;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::synth::{SceneConfig, generate};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::time::Duration;

const BATCHES: [usize; 3] = [1, 4, 16];

fn bench(c: &mut Criterion) {
    let scenes: Vec<_> =
        (0..16).map(|i| generate(&SceneConfig { seed: 1 + i, ..Default::default() }).expect("scene")).collect();
    let det = ColourProposals::default();
    let dets: Vec<_> = scenes.iter().map(|s| det.detect(&s.rgb).expect("detect")).collect();
    let inputs: Vec<FrameInput> = scenes
        .iter()
        .zip(&dets)
        .map(|(s, d)| FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: d })
        .collect();
    println!("boxes per frame: {:?}", dets.iter().map(|d| d.len()).collect::<Vec<_>>());
    let mut backends =
        vec![("cpu", Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).expect("cpu"))];
    match Pipeline::new(PipelineOptions { backend: Backend::Gpu, ..Default::default() }) {
        Ok(p) => {
            println!("GPU adapter: {}", p.backend().adapter);
            backends.push(("gpu", p));
        }
        Err(e) => println!("GPU adapter: none ({e}); only the CPU path runs"),
    }
    if let Some((_, p)) = backends.iter().find(|(n, _)| *n == "gpu") {
        report_traffic(p, &backends[0].1, &inputs);
    }
    let quick = std::env::var_os("CITRUS_BENCH_QUICK").is_some_and(|v| v != "0");
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(10);
    if quick {
        g.warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(1));
    }
    for (name, p) in &backends {
        g.throughput(Throughput::Elements(1));
        g.bench_function(format!("after_detection/{name}"), |b| b.iter(|| p.run_frame(&inputs[0]).expect("run")));
        g.bench_function(format!("with_colour_proposals/{name}"), |b| {
            b.iter(|| {
                let d = det.detect(&scenes[0].rgb).expect("detect");
                p.run_frame(&FrameInput { detections: &d, ..inputs[0] }).expect("run")
            })
        });
        for n in BATCHES {
            g.throughput(Throughput::Elements(n as u64));
            g.bench_function(format!("batch_of_{n}_frames/{name}"), |b| {
                b.iter(|| p.run_batch(&inputs[..n]).expect("batch"))
            });
        }
    }
    g.finish();
}

/// One untimed run of each GPU case: its `gpu` block per frame, and the host's CPU time as a share
/// of the CPU path's time on the same frames (median of 5 runs each).
fn report_traffic(gpu: &Pipeline, cpu: &Pipeline, inputs: &[FrameInput]) {
    gpu.run_frame(&inputs[0]).expect("warm-up run");
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    for n in BATCHES {
        let runs: Vec<_> = (0..5).map(|_| gpu.run_batch(&inputs[..n]).expect("batch")).collect();
        let Some(g) = runs[0][0].record.gpu else {
            println!("gpu batch of {n}: no gpu block (the GPU path did not run)");
            return;
        };
        let host = median(runs.iter().filter_map(|r| r[0].record.gpu.and_then(|g| g.host_cpu_ms)).collect());
        let cpu_ms =
            median((0..5).map(|_| cpu.run_batch(&inputs[..n]).expect("cpu")[0].record.times.total_ms).collect());
        let (nf, mib) = (n as f64, 1048576.0);
        println!(
            "gpu batch of {n:>2}: {} submissions, upload {:.2} MiB/frame, download {:.3} MiB/frame, host CPU {host:.2} ms \
             ({:.2} ms/frame) vs CPU path {cpu_ms:.2} ms: {:.2}, device {}",
            g.submissions,
            g.upload_bytes as f64 / nf / mib,
            g.download_bytes as f64 / nf / mib,
            host / nf,
            host / cpu_ms,
            g.device_ms.map_or("n/a (no timestamp queries)".into(), |d| format!("{d:.2} ms")),
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
