//! The shape fit ([`SizeMode::Fit`]) through the whole chain on synthetic scenes with exact truth (leaves over
//! half the fruit, one-sided light, 40% of the depth missing), against the goals of issue 12; and the
//! flagged fallback to Algorithm 1 on inputs the fit cannot use, never a NaN.

mod common;

use citrus_loc::Backend;
use citrus_loc::locate::{CropRect, LocateFlag, LocateInput, LocateOptions, Location, PixelBox, SizeMode, locate_with};
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::size_fit::{FitExtras, FitRefusal};
use citrus_loc::synth::{SceneConfig, generate};
use image::{GrayImage, Luma};

/// Mean |error| of [d_x, d_y, d_z, d] over the fruit of seeds 1..=5 and the number located, per mode.
fn errors(size_mode: SizeMode) -> ([f64; 4], usize, usize) {
    let locate = LocateOptions { size_mode, ..Default::default() };
    let pipe = Pipeline::new(PipelineOptions { backend: Backend::Cpu, locate, ..Default::default() }).unwrap();
    let (mut sum, mut found, mut n) = ([0.0; 4], 0, 0);
    for seed in 1..=5 {
        let s = generate(&SceneConfig { seed, ..Default::default() }).unwrap();
        let dets = s.truth_detections();
        let out = pipe
            .run_frame(&FrameInput {
                rgb: (&s.rgb).into(),
                depth_mm: &s.depth_mm,
                camera: &s.camera,
                detections: &dets,
            })
            .unwrap();
        for f in &out.record.fruits {
            let (t, l) = (&s.fruits[f.index], &f.location);
            n += 1;
            assert_eq!(l.size_mode, size_mode);
            let (Some(dx), Some(dy), Some(dz), Some(d)) = (l.dx_mm, l.dy_mm, l.dz_mm, l.distance_mm) else {
                continue;
            };
            if !l.is_complete() {
                continue;
            }
            found += 1;
            let e = [dx - t.diameters_mm[0], dy - t.diameters_mm[1], dz - t.diameters_mm[2], d - t.distance_mm];
            for k in 0..4 {
                sum[k] += e[k].abs();
            }
            if size_mode == SizeMode::Fit {
                assert!(!l.flags.contains(&LocateFlag::SizeFitRefused), "seed {seed} fruit {}: {:?}", f.index, l);
                let (rms, occ) = (l.fit_rms_px.unwrap(), l.occluded_share.unwrap());
                assert!(rms.is_finite() && l.fit_rms_mm.unwrap().is_finite() && (0.0..=1.0).contains(&occ));
                assert!(l.ellipse_px.is_some());
            }
        }
    }
    (sum.map(|v| v / found.max(1) as f64), found, n)
}

#[test]
fn fit_meets_the_goals_on_the_test_seeds() {
    let (fit, found, n) = errors(SizeMode::Fit);
    let (paper, paper_found, _) = errors(SizeMode::Algorithm1);
    println!(
        "fit:        MAE d_x {:.2} d_y {:.2} d_z {:.2} d {:.2} mm, {found}/{n} found",
        fit[0], fit[1], fit[2], fit[3]
    );
    println!(
        "algorithm1: MAE d_x {:.2} d_y {:.2} d_z {:.2} d {:.2} mm, {paper_found}/{n} found",
        paper[0], paper[1], paper[2], paper[3]
    );
    assert_eq!(found, n, "every fruit must still be found");
    assert!(found >= paper_found);
    assert!(fit[0] <= 2.0 && fit[1] <= 2.0, "d_x {:.2}, d_y {:.2} mm: goal 2.0", fit[0], fit[1]);
    assert!(fit[2] <= 2.5, "d_z {:.2} mm: goal 2.5", fit[2]);
    assert!(fit[3] <= paper[3] + 1e-9, "d {:.3} mm, Algorithm 1 {:.3} mm", fit[3], paper[3]);
    // The fit must beat the paper's method where it matters, not just meet the goal.
    assert!(fit[0] < paper[0] && fit[1] < paper[1] && fit[2] < paper[2]);
}

fn cam() -> citrus_loc::camera::CameraIntrinsics {
    citrus_loc::camera::CameraIntrinsics {
        fx_px: 1000.0,
        fy_px: 1000.0,
        cx_px: 100.0,
        cy_px: 100.0,
        width: 200,
        height: 200,
    }
}

fn finite(l: &Location) -> bool {
    let opt = [l.dx_mm, l.dy_mm, l.dz_mm, l.distance_mm, l.fit_rms_px, l.fit_rms_mm, l.occluded_share];
    opt.iter().flatten().all(|v| v.is_finite())
        && l.centre_mm.iter().flatten().all(|v| v.is_finite())
        && l.corners_px.iter().flatten().flatten().all(|v| v.is_finite())
}

/// Runs both modes on a crop; the fit must be refused for `why`, flagged, and keep Algorithm 1's sizes.
fn refused(mask: &GrayImage, depth: &[f32], extras: Option<&FitExtras>, why: &[FitRefusal]) {
    let crop = CropRect { x: 50, y: 50, w: mask.width(), h: mask.height() };
    let input = LocateInput { hull: mask, crop, depth_mm: depth, box_px: PixelBox::from_edges(60.0, 60.0, 80.0, 80.0) };
    let alg1 = LocateOptions { size_mode: SizeMode::Algorithm1, ..Default::default() };
    let a = locate_with(&input, extras, &cam(), &alg1).unwrap();
    let f =
        locate_with(&input, extras, &cam(), &LocateOptions { size_mode: SizeMode::Fit, ..Default::default() }).unwrap();
    assert!(f.flags.contains(&LocateFlag::SizeFitRefused), "{f:?}");
    assert!(why.contains(&f.fit_refused.unwrap()), "{:?}", f.fit_refused);
    assert_eq!((f.dx_mm, f.dy_mm, f.dz_mm, f.distance_mm), (a.dx_mm, a.dy_mm, a.dz_mm, a.distance_mm));
    assert_eq!(f.corners_px, a.corners_px);
    assert!(finite(&f) && f.ellipse_px.is_none() && f.size_mode == SizeMode::Fit);
    let json = serde_json::to_string(&f).unwrap();
    assert!(json.contains("\"size_fit_refused\"") && !json.contains("NaN"), "{json}");
}

#[test]
fn degenerate_inputs_fall_back_flagged_never_nan() {
    let depth = vec![600.0f32; 60 * 60];
    // A few pixels.
    let few =
        GrayImage::from_fn(60, 60, |x, y| Luma([if (20..22).contains(&x) && (20..22).contains(&y) { 255 } else { 0 }]));
    refused(&few, &depth, None, &[FitRefusal::TooFewSilhouettePoints]);
    // Collinear: a line one pixel high.
    let line = GrayImage::from_fn(60, 60, |x, y| Luma([if y == 30 && (5..55).contains(&x) { 255 } else { 0 }]));
    refused(&line, &depth, None, &[FitRefusal::NoEllipse, FitRefusal::ImplausibleEllipse]);
    // A disc whose whole contour is occluded: a nearer surface all around it.
    let disc = GrayImage::from_fn(60, 60, |x, y| {
        Luma([if (x as f64 - 30.0).powi(2) + (y as f64 - 30.0).powi(2) < 300.0 { 255 } else { 0 }])
    });
    let near: Vec<f32> = disc.as_raw().iter().map(|&m| if m != 0 { 600.0 } else { 450.0 }).collect();
    let ex = FitExtras { region: &disc, crcb: &disc, otsu_t: 128, raw_depth_mm: &near, others: None, raw_crcb: None };
    refused(&disc, &near, Some(&ex), &[FitRefusal::TooFewSilhouettePoints]);
    // No valid depth at all.
    let none = vec![f32::NAN; 60 * 60];
    refused(&disc, &none, None, &[FitRefusal::NoDepth]);
    // An empty hull.
    refused(&GrayImage::new(60, 60), &depth, None, &[FitRefusal::TooFewSilhouettePoints]);
}

#[test]
fn run_both_modes_and_eval_them_side_by_side() {
    let dir = std::env::temp_dir().join(format!("citrus_size_modes_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scenes = dir.join("scenes");
    for seed in [21u64, 22] {
        let s = generate(&SceneConfig { seed, n_fruit: 4, ..Default::default() }).unwrap();
        s.write_to_dir(&scenes, &format!("f{seed}")).unwrap();
    }
    let bin = env!("CARGO_BIN_EXE_citrus-loc");
    for mode in ["algorithm1", "fit"] {
        let o = std::process::Command::new(bin)
            .args(["run", "--backend", "cpu", "--size-mode", mode, "--rgb"])
            .arg(scenes.join("rgb"))
            .arg("--depth")
            .arg(scenes.join("depth"))
            .arg("--camera")
            .arg(scenes.join("camera.json"))
            .arg("--out")
            .arg(dir.join(mode))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let csv = std::fs::read_to_string(dir.join(mode).join("f21.csv")).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = header.iter().position(|&h| h == "size_mode").expect("size_mode column");
        assert!(csv.lines().skip(1).all(|l| l.split(',').nth(col) == Some(mode)), "{csv}");
    }
    let eval = |json: bool| {
        let mut c = std::process::Command::new(bin);
        if json {
            c.arg("--json");
        }
        c.args(["eval", "locate", "--results"]).arg(dir.join("algorithm1")).arg(dir.join("fit")).arg("--truth");
        c.arg(scenes.join("truth")).output().unwrap()
    };
    let o = eval(true);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let errs = v.as_array().expect("one entry per results folder");
    assert_eq!(errs.len(), 2);
    let mae = |i: usize, k: usize| errs[i]["errors"]["mae_mm"][k].as_f64().unwrap();
    for (i, e) in errs.iter().enumerate() {
        assert!(e["errors"]["n_matched"].as_u64().unwrap() >= 7);
        assert!(e["errors"]["p95_mm"][1].as_f64().unwrap() >= mae(i, 1));
    }
    // d_x and d_y of the fit beat Algorithm 1's; the distance is the same measurement.
    assert!(mae(1, 1) < mae(0, 1) && mae(1, 2) < mae(0, 2), "{v}");
    assert!((mae(1, 0) - mae(0, 0)).abs() < 1e-9, "{v}");
    // The text form names both folders.
    let o = eval(false);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("algorithm1") && text.contains("fit") && text.contains("d_z"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn gpu_path_fits_like_the_cpu_path() {
    if !common::gpu_available("gpu_path_fits_like_the_cpu_path") {
        return;
    }
    let s = generate(&SceneConfig { seed: 3, n_fruit: 4, ..Default::default() }).unwrap();
    let dets = s.truth_detections();
    let input = FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &dets };
    let run = |backend| {
        let opts = PipelineOptions { backend, ..Default::default() };
        Pipeline::new(opts).unwrap().run_frame(&input).unwrap()
    };
    let (cpu, gpu) = (run(Backend::Cpu), run(Backend::Gpu));
    for (c, g) in cpu.record.fruits.iter().zip(&gpu.record.fruits) {
        let (c, g) = (&c.location, &g.location);
        assert_eq!((c.size_mode, g.size_mode), (SizeMode::Fit, SizeMode::Fit));
        assert!(c.fit_refused.is_none() && g.fit_refused.is_none(), "{c:?} {g:?}");
        // Same segmentation; the restored depth may differ in the last bits of the kriging.
        for (a, b) in [(c.dx_mm, g.dx_mm), (c.dy_mm, g.dy_mm), (c.dz_mm, g.dz_mm)] {
            assert!((a.unwrap() - b.unwrap()).abs() < 0.05, "{a:?} {b:?}");
        }
    }
}

#[test]
fn real_citrus_silhouettes_take_an_ellipse() {
    // The authors' frame has no depth: a flat 800 mm stands in, so the fit measures the outline only. The
    // first fruit is half hidden by a leaf whose curved edge, with no depth to mark it nearer, looks like
    // silhouette; the third is overexposed and cut by leaves. Each must be fitted closely or refused
    // (flagged, Algorithm 1 kept) rather than sized wrong; the second, whole, must be fitted.
    let Some(path) = common::shared_data("real_citrus_silhouettes_take_an_ellipse", "citrus/paper_fig_2dbbox.png")
    else {
        return;
    };
    use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};
    let frame = citrus_loc::image_io::load_rgb(&path).unwrap();
    let boxes: Vec<BoxItem> = [(988.0, 382.0, 64.0, 66.0), (868.0, 392.0, 74.0, 68.0), (782.0, 428.0, 68.0, 74.0)]
        .iter()
        .map(|&(x, y, w, h)| BoxItem { frame: 0, bbox: PixelBox { x, y, w, h } })
        .collect();
    let seg = Segmenter::new(Backend::Cpu).unwrap().run(&[&frame], &boxes, &SegmentParams::default()).unwrap();
    let cam = citrus_loc::camera::CameraIntrinsics {
        fx_px: 1060.0 * 2.0 / 3.0,
        fy_px: 1060.0 * 2.0 / 3.0,
        cx_px: 640.0,
        cy_px: 360.0,
        width: 1280,
        height: 720,
    };
    for b in &seg.boxes {
        let depth = vec![800.0f32; (b.crop.w * b.crop.h) as usize];
        let extras = FitExtras {
            region: &b.region,
            crcb: &b.crcb,
            otsu_t: b.t,
            raw_depth_mm: &depth,
            others: b.others.as_ref(),
            raw_crcb: None,
        };
        let bx = b.bbox;
        let input = LocateInput { hull: &b.hull_mask, crop: b.crop, depth_mm: &depth, box_px: bx };
        let l = locate_with(&input, Some(&extras), &cam, &LocateOptions::default()).unwrap();
        assert!(finite(&l), "{l:?}");
        let Some(e) = l.ellipse_px else {
            println!("real box {:?}: refused ({:?})", b.bbox, l.fit_refused);
            assert!(l.flags.contains(&LocateFlag::SizeFitRefused) && b.bbox.x != 868.0, "{l:?}");
            continue;
        };
        let rms = l.fit_rms_px.unwrap();
        // Share of I_O inside the ellipse grown by 2 px: the fit encloses the visible fruit.
        let grown = citrus_loc::size_fit::EllipsePx { semi_axes_px: e.semi_axes_px.map(|a| a + 2.0), ..e };
        let k = grown.conic();
        let (mut inside, mut n) = (0, 0);
        for (x, y, p) in b.region.enumerate_pixels() {
            if p[0] != 0 {
                let (u, v) = ((b.crop.x + x) as f64, (b.crop.y + y) as f64);
                n += 1;
                inside += (k[0] * u * u + k[1] * u * v + k[2] * v * v + k[3] * u + k[4] * v + k[5] <= 0.0) as usize;
            }
        }
        let share = inside as f64 / n as f64;
        println!("real box {:?}: ellipse {e:?}, rms {rms:.2} px, I_O inside {:.1}%", b.bbox, 100.0 * share);
        // 1.63 px (Sampson) from the direct fit; its aspect of 1.26 goes through the shape prior, whose
        // RMS is the radial distance to its ellipse: 1.72 px, for axes that moved by 0.1 px.
        assert!(rms < 1.8, "box {:?}: rms {rms}", b.bbox);
        assert!(share > 0.97, "box {:?}: {share}", b.bbox);
        assert!(e.semi_axes_px[0].max(e.semi_axes_px[1]) < 0.75 * b.bbox.w.max(b.bbox.h) as f64, "{e:?}");
    }
}

/// On hard orchard scenes, one condition at a time (clusters, tilt, shape, shadows, ZED-like depth), sized
/// from the true visible boxes, the tenth of the fruit with the largest `size_uncertainty_mm` holds most of
/// those whose d_x or d_y is off by over 5 mm. d_z is left out: its errors over 5 mm here are fruit with
/// flattened ends, whose back the camera does not see and no figure of the visible data ranks
/// (docs/localization.md). (With every condition at once, more than a tenth of the fruit are off by
/// that much: no tenth can hold most of them; docs/benchmarks.md has the figures.)
#[test]
fn the_uncertainty_figure_ranks_the_bad_sizes_first() {
    use citrus_loc::synth::orchard::{Conditions, hard_scene};
    let pipe = Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).unwrap();
    let mut fruit: Vec<(bool, f64)> = Vec::new();
    let conditions = ["clusters", "tilt", "shape", "shadows", "zed_depth"];
    for (seed, name) in (1..=3).flat_map(|seed| conditions.map(|c| (seed, c))) {
        let s = hard_scene(seed, Conditions::only(name).unwrap()).unwrap();
        let sc = &s.scene;
        let idx: Vec<usize> = (0..sc.fruits.len())
            .filter(|&i| sc.fruits[i].visible_fraction >= 0.25 && s.extra[i].visible_box_px.is_some())
            .collect();
        let dets: Vec<_> = idx
            .iter()
            .map(|&i| citrus_loc::detect::Detection {
                bbox: s.extra[i].visible_box_px.unwrap(),
                score: 1.0,
                class_id: 0,
                class_name: None,
            })
            .collect();
        let input = FrameInput { rgb: (&sc.rgb).into(), depth_mm: &sc.depth_mm, camera: &sc.camera, detections: &dets };
        for f in &pipe.run_frame(&input).unwrap().record.fruits {
            let (t, l) = (&sc.fruits[idx[f.index]], &f.location);
            if let (Some(dx), Some(dy), Some(dz), Some(u)) = (l.dx_mm, l.dy_mm, l.dz_mm, l.size_uncertainty_mm) {
                let e = [dx - t.diameters_mm[0], dy - t.diameters_mm[1]];
                assert!(u.is_finite() && u > 0.0 && (dz - t.diameters_mm[2]).is_finite(), "{l:?}");
                fruit.push((e.iter().any(|v| v.abs() > 5.0), u));
            }
        }
    }
    fruit.sort_by(|a, b| b.1.total_cmp(&a.1));
    let tenth = fruit.len().div_ceil(10);
    let held = fruit[..tenth].iter().filter(|f| f.0).count();
    let bad = fruit.iter().filter(|f| f.0).count();
    println!("{} fruit sized, {bad} off by over 5 mm, {held} of them in the worst-scored {tenth}", fruit.len());
    assert!(fruit.len() >= 40 && bad > 0, "{} fruit, {bad} bad", fruit.len());
    assert!(
        2 * held > bad,
        "the worst-scored tenth ({tenth} fruit) holds {held} of the {bad} d_x, d_y errors over 5 mm"
    );
}
