//! A folder in batch: generates a few scenes into a folder (or takes yours), then processes them as
//! one batch (one segmentation and one restoration dispatch for all fruit of all frames) and writes
//! the per-frame JSON, CSV and overlays.
//!
//! cargo run --release --example batch_folder [-- OUT_DIR]

use citrus_loc::detect::ColourProposals;
use citrus_loc::output::write_frame;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::synth::{SceneConfig, generate};
use std::path::PathBuf;

fn main() -> citrus_loc::Result<()> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "citrus-batch".into()));
    std::fs::create_dir_all(&out).map_err(|e| citrus_loc::Error::io(&out, e))?;
    let scenes = (0..4)
        .map(|i| generate(&SceneConfig { seed: 7 + i, ..Default::default() }))
        .collect::<citrus_loc::Result<Vec<_>>>()?;
    let detector = ColourProposals::default();
    let dets = scenes.iter().map(|s| detector.detect(&s.rgb)).collect::<citrus_loc::Result<Vec<_>>>()?;
    let inputs: Vec<FrameInput> = scenes
        .iter()
        .zip(&dets)
        .map(|(s, d)| FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: d })
        .collect();
    let pipeline = Pipeline::new(PipelineOptions::default())?;
    let outs = pipeline.run_batch(&inputs)?;
    for (i, (inp, o)) in inputs.iter().zip(&outs).enumerate() {
        write_frame(&out, &format!("frame{i:03}"), inp, o)?;
    }
    let fruit: usize = outs.iter().map(|o| o.record.fruits.len()).sum();
    println!(
        "{} frames, {fruit} fruit, {:.1} ms for the batch on {}; wrote {}",
        outs.len(),
        outs[0].record.times.total_ms,
        pipeline.backend(),
        out.display()
    );
    Ok(())
}
