//! The whole chain after detection on synthetic scenes with ground truth: mean absolute distance
//! error at most 4 mm and diameter errors at most 3 mm, on the CPU and the GPU paths alike; and the
//! inputs a robot can get wrong come back as errors or flags.

mod common;

use citrus_loc::Backend;
use citrus_loc::detect::{Detection, PixelBox};
use citrus_loc::locate::{DiameterMode, LocateOptions, SizeMode};
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::synth::{SceneConfig, generate};

/// Mean absolute errors of d (every fruit) and of d_x, d_y (fruit no leaf hides: Algorithm 1 measures
/// the visible outline, so a hidden part is missing from it by construction). The paper's d_x = X_C - X_A
/// measures the outline facing the camera, which shrinks off axis by about d (1 - cos θ)
/// (docs/locate.md): with the paper's rule the fruit stay within 15° of the axis; the chord rule holds
/// anywhere in the field of view.
fn errors(backend: Backend, diameter_mode: DiameterMode) -> ([f64; 3], usize, usize) {
    let locate = LocateOptions { diameter_mode, size_mode: SizeMode::Algorithm1, ..Default::default() };
    let pipe = Pipeline::new(PipelineOptions { backend, locate, ..Default::default() }).expect("pipeline");
    let off_axis = match diameter_mode {
        DiameterMode::Chord => None,
        _ => Some(15.0),
    };
    let (mut sum, mut nd, mut n) = ([0.0f64; 3], 0usize, 0usize);
    for seed in 1..=5 {
        let cfg = SceneConfig { seed, max_off_axis_deg: off_axis, ..Default::default() };
        let cfg = if off_axis.is_some() { SceneConfig { n_fruit: 4, diameter_px: (80.0, 110.0), ..cfg } } else { cfg };
        let s = generate(&cfg).expect("scene");
        let dets = s.truth_detections();
        let out = pipe
            .run_frame(&FrameInput {
                rgb: (&s.rgb).into(),
                depth_mm: &s.depth_mm,
                camera: &s.camera,
                detections: &dets,
            })
            .expect("run");
        for (f, t) in out.record.fruits.iter().zip(&s.fruits) {
            let l = &f.location;
            let Some(d) = l.distance_mm else {
                panic!("seed {seed} fruit {}: no distance {:?} (visible {:.2})", f.index, l.flags, t.visible_fraction);
            };
            sum[0] += (d - t.distance_mm).abs();
            nd += 1;
            if t.visible_fraction < 0.97 {
                continue;
            }
            let (Some(dx), Some(dy)) = (l.dx_mm, l.dy_mm) else {
                panic!("seed {seed} fruit {}: no diameters {:?}", f.index, l.flags)
            };
            sum[1] += (dx - t.diameters_mm[0]).abs();
            sum[2] += (dy - t.diameters_mm[1]).abs();
            n += 1;
        }
    }
    ([sum[0] / nd as f64, sum[1] / n as f64, sum[2] / n as f64], nd, n)
}

fn check(backend: Backend, name: &str) {
    for mode in [DiameterMode::default(), DiameterMode::Chord] {
        let (mae, nd, n) = errors(backend, mode);
        println!(
            "{name} {mode:?}: MAE d {:.2} mm over {nd} fruit; d_x {:.2} mm, d_y {:.2} mm over {n} unoccluded fruit",
            mae[0], mae[1], mae[2]
        );
        assert!(n >= 6, "{name}: only {n} unoccluded fruit");
        assert!(mae[0] <= 4.0, "{name} {mode:?}: distance MAE {:.2} mm > 4 mm", mae[0]);
        assert!(
            mae[1] <= 3.0 && mae[2] <= 3.0,
            "{name} {mode:?}: diameter MAE {:.2} / {:.2} mm > 3 mm",
            mae[1],
            mae[2]
        );
    }
}

#[test]
fn synthetic_scenes_cpu_within_the_papers_errors() {
    check(Backend::Cpu, "cpu");
}

#[test]
fn synthetic_scenes_gpu_within_the_papers_errors() {
    if !common::gpu_available("synthetic_scenes_gpu_within_the_papers_errors") {
        return;
    }
    check(Backend::Gpu, "gpu");
}

#[test]
fn bad_frames_are_errors_and_missing_depth_is_flagged() {
    let s = generate(&SceneConfig { seed: 9, n_fruit: 2, ..Default::default() }).expect("scene");
    let dets = s.truth_detections();
    let pipe = Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).expect("pipeline");
    // Depth of another size.
    let short = &s.depth_mm[..s.depth_mm.len() - 1];
    let e = pipe
        .run_frame(&FrameInput { rgb: (&s.rgb).into(), depth_mm: short, camera: &s.camera, detections: &dets })
        .unwrap_err();
    assert!(e.to_string().contains("same size"), "{e}");
    // A camera for another resolution.
    let mut cam = s.camera;
    cam.width = 1280;
    cam.height = 720;
    assert!(
        pipe.run_frame(&FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &cam, detections: &dets })
            .is_err()
    );
    // A degenerate detection (zero width, or wholly outside the frame) is left out, not fatal.
    let mut odd = dets.clone();
    let far = PixelBox { x: 5000.0, y: 10.0, w: 20.0, h: 20.0 };
    odd.insert(0, Detection { bbox: far, score: 0.5, class_id: 0, class_name: None });
    odd.push(Detection { bbox: PixelBox { w: 0.0, ..dets[0].bbox }, ..dets[0].clone() });
    let out = pipe
        .run_frame(&FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &odd })
        .expect("odd boxes");
    assert_eq!(out.record.fruits.iter().map(|f| f.index).collect::<Vec<_>>(), (1..=dets.len()).collect::<Vec<_>>());
    // No fruit: an empty, valid result.
    let out = pipe
        .run_frame(&FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &[] })
        .expect("empty");
    assert!(out.record.fruits.is_empty());
    // Every depth missing: the fruit are reported, flagged, with no made-up distance.
    let none = vec![f32::NAN; s.depth_mm.len()];
    let out = pipe
        .run_frame(&FrameInput { rgb: (&s.rgb).into(), depth_mm: &none, camera: &s.camera, detections: &dets })
        .expect("no depth");
    assert_eq!(out.record.fruits.len(), dets.len());
    for f in &out.record.fruits {
        assert!(f.restore.no_depth);
        assert!(f.location.distance_mm.is_none() && !f.location.flags.is_empty());
    }
}

/// The GPU path (segmentation and restoration chained on the device) gives the CPU path's answers
/// on every fruit of synthetic scenes: the same segmentation (bit for bit), the same restoration
/// counts, sizes and distance within 0.05 mm; one batch of several frames takes three submissions
/// and reads back under 1 MiB a frame.
#[test]
fn gpu_path_equals_the_cpu_path_on_every_fruit() {
    let test = "gpu_path_equals_the_cpu_path_on_every_fruit";
    if !common::gpu_available(test) {
        return;
    }
    let scenes: Vec<_> =
        (11..=13).map(|seed| generate(&SceneConfig { seed, ..Default::default() }).expect("scene")).collect();
    let dets: Vec<Vec<Detection>> = scenes.iter().map(|s| s.truth_detections()).collect();
    let inputs: Vec<FrameInput> = scenes
        .iter()
        .zip(&dets)
        .map(|(s, d)| FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: d })
        .collect();
    let run = |backend| {
        Pipeline::new(PipelineOptions { backend, ..Default::default() })
            .expect("pipeline")
            .run_batch(&inputs)
            .expect("run")
    };
    let (cpu, gpu) = (run(Backend::Cpu), run(Backend::Gpu));
    let mut worst = 0.0f64;
    for (fi, (c, g)) in cpu.iter().zip(&gpu).enumerate() {
        assert!(c.record.gpu.is_none(), "the CPU path has no gpu block");
        let stats = g.record.gpu.expect("the GPU path records its gpu block");
        assert_eq!(stats.submissions, 3, "{test}: one batch of {} frames: {stats:?}", inputs.len());
        assert!(stats.download_bytes < inputs.len() as u64 * (1 << 20), "{test}: {stats:?}");
        assert!(stats.host_cpu_ms.is_some_and(|ms| ms > 0.0), "{test}: {stats:?}");
        assert_eq!(c.record.fruits.len(), g.record.fruits.len());
        assert!(!c.record.fruits.is_empty());
        for (a, b) in c.record.fruits.iter().zip(&g.record.fruits) {
            let at = format!("{test}: frame {fi} fruit {}", a.index);
            assert_eq!(
                (a.otsu_t, a.region_area_px, a.hull_area_px, &a.hull_px),
                (b.otsu_t, b.region_area_px, b.hull_area_px, &b.hull_px),
                "{at}"
            );
            assert_eq!(
                (a.restore.restored_px, a.restore.missing_px, a.restore.no_depth),
                (b.restore.restored_px, b.restore.missing_px, b.restore.no_depth),
                "{at}"
            );
            let (la, lb) = (&a.location, &b.location);
            for (name, x, y) in [
                ("d_x", la.dx_mm, lb.dx_mm),
                ("d_y", la.dy_mm, lb.dy_mm),
                ("d_z", la.dz_mm, lb.dz_mm),
                ("distance", la.distance_mm, lb.distance_mm),
            ] {
                let (Some(x), Some(y)) = (x, y) else { panic!("{at}: {name} {x:?} vs {y:?}") };
                worst = worst.max((x - y).abs());
                assert!((x - y).abs() <= 0.05, "{at}: {name} {x} mm on the CPU, {y} mm on the GPU");
            }
        }
    }
    println!("{test}: {} frames, largest size or distance difference {worst:.4} mm", inputs.len());
}
