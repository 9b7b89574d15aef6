//! One frame through the whole chain: a generated scene (or your own files), colour proposals, then
//! segmentation, restoration and Algorithm 1; prints each fruit's distance and diameters.
//!
//! cargo run --release --example locate_frame [-- RGB DEPTH_U16_PNG CAMERA_JSON]

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::detect::ColourProposals;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::restore::depth_io::{DepthReadOptions, read_depth};
use citrus_loc::synth::{SceneConfig, generate};
use std::path::Path;

fn main() -> citrus_loc::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (rgb, depth, camera) = if args.len() == 3 {
        let rgb = citrus_loc::image_io::load_rgb(Path::new(&args[0]))?;
        let depth = read_depth(Path::new(&args[1]), &DepthReadOptions::default())?.depth_mm;
        let cam = CameraIntrinsics::load(Path::new(&args[2]), Some(rgb.dimensions()))?;
        (rgb, depth, cam)
    } else {
        let s = generate(&SceneConfig::default())?;
        (s.rgb, s.depth_mm, s.camera)
    };
    let detections = ColourProposals::default().detect(&rgb)?;
    let pipeline = Pipeline::new(PipelineOptions::default())?;
    let out = pipeline.run_frame(&FrameInput {
        rgb: (&rgb).into(),
        depth_mm: &depth,
        camera: &camera,
        detections: &detections,
    })?;
    println!("{} fruit on {}", out.record.fruits.len(), out.record.segment_backend);
    for f in &out.record.fruits {
        let l = &f.location;
        println!(
            "fruit {}: d = {:?} mm, d_x = {:?} mm, d_y = {:?} mm, d_z = {:?} mm, flags {:?}",
            f.index, l.distance_mm, l.dx_mm, l.dy_mm, l.dz_mm, l.flags
        );
    }
    Ok(())
}
