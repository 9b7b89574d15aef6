//! The cold start: [`Pipeline::new`] builds every pipeline the chain runs, so that no frame does.

use super::*;
use crate::camera::CameraIntrinsics;
use crate::restore::VariogramChoice;
use crate::restore::variogram::ModelKind;

fn frames() -> Vec<crate::synth::Scene> {
    let camera = CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
    (0..2u64)
        .map(|seed| {
            let c = crate::synth::SceneConfig {
                n_fruit: 2 + seed as usize,
                diameter_px: (60.0, 80.0),
                n_leaves: 4,
                camera,
                seed,
                ..Default::default()
            };
            crate::synth::generate(&c).expect("scene")
        })
        .collect()
}

/// With the default options and with others (k, every model, a radius, no hole fill, every
/// region kept), the frames after `Pipeline::new` build no pipeline on the GPU path.
#[test]
fn frames_build_no_pipeline_after_new() {
    if crate::gpu::test_context("frames_build_no_pipeline_after_new").is_none() {
        return;
    }
    let mut other = PipelineOptions { backend: Backend::Gpu, ..Default::default() };
    other.restore.k = 9;
    other.restore.radius_px = Some(30.0);
    other.restore.variogram = VariogramChoice::Best(ModelKind::ALL.to_vec());
    other.segment.fill_holes = false;
    other.segment.keep_all = true;
    let scenes = frames();
    for options in [PipelineOptions { backend: Backend::Gpu, ..Default::default() }, other] {
        let p = Pipeline::new(options).expect("pipeline");
        assert!(p.setup_ms() > 0.0);
        let before = crate::gpu::thread_pipelines_built();
        for s in &scenes {
            let boxes = crate::detect::ColourProposals::default().detect(&s.rgb).expect("boxes");
            assert!(!boxes.is_empty());
            let f = FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &boxes };
            let out = p.run_frame(&f).expect("frame");
            assert!(!out.record.restore_backend.is_cpu(), "the restoration ran on the GPU");
        }
        assert_eq!(crate::gpu::thread_pipelines_built(), before, "pipelines built inside frames ({:?})", p.options());
    }
}

/// One place decides the chain's backend: a restoration backend that disagrees is refused by name,
/// and one that agrees (or is left at Auto) is taken.
#[test]
fn a_restore_backend_that_disagrees_is_refused() {
    let mut o = PipelineOptions { backend: Backend::Cpu, ..Default::default() };
    o.restore.backend = Backend::Gpu;
    let e = Pipeline::new(o.clone()).err().expect("refused").to_string();
    assert!(e.contains("restore.backend Gpu differs from backend Cpu"), "{e}");
    o.restore.backend = Backend::Cpu;
    assert!(Pipeline::new(o.clone()).is_ok());
    o.restore.backend = Backend::Auto;
    assert!(Pipeline::new(o).is_ok());
}
