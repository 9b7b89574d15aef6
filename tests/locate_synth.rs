//! Algorithm 1 on synthetic ZED 2 1080p scenes, fed with the true silhouette and the exact depth: what is
//! left is the method's own error (pixel quantization, the limb lying slightly in front of the centre,
//! the d_z regression against the fruit's spread), which must be far inside the paper's figures.

use citrus_loc::camera::ZED2_FHD;
use citrus_loc::locate::{locate, CropRect, LocateFlag, LocateInput, LocateOptions};
use citrus_loc::synth::{generate, Scene, SceneConfig};
use image::GrayImage;

/// The crop of the fruit's box grown by 10% per side, its mask (pixels labelled `fi`) and depth.
fn crop_of(s: &Scene, fi: usize, depth: &[f32]) -> (CropRect, GrayImage, Vec<f32>) {
    let b = s.fruits[fi].box_px;
    let (mx, my) = (0.1 * (b.x1 - b.x0), 0.1 * (b.y1 - b.y0));
    let (w, h) = (s.camera.width as f64, s.camera.height as f64);
    let x0 = (b.x0 - mx).floor().clamp(0.0, w) as u32;
    let y0 = (b.y0 - my).floor().clamp(0.0, h) as u32;
    let x1 = (b.x1 + mx).ceil().clamp(0.0, w) as u32;
    let y1 = (b.y1 + my).ceil().clamp(0.0, h) as u32;
    let crop = CropRect { x: x0, y: y0, width: x1 - x0, height: y1 - y0 };
    let mut m = GrayImage::new(crop.width, crop.height);
    let mut d = Vec::with_capacity((crop.width * crop.height) as usize);
    for y in 0..crop.height {
        for x in 0..crop.width {
            let i = ((y0 + y) * s.camera.width + x0 + x) as usize;
            if s.label[i] == fi as i16 {
                m.put_pixel(x, y, image::Luma([255]));
            }
            d.push(depth[i]);
        }
    }
    (crop, m, d)
}

#[test]
fn exact_inputs_reproduce_the_ground_truth() {
    let mut errs = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for seed in 1..=3 {
        let cfg = SceneConfig { seed, occluded_share: 0.0, ..Default::default() };
        let s = generate(&cfg).unwrap();
        assert_eq!(s.camera, ZED2_FHD);
        for (fi, t) in s.fruits.iter().enumerate() {
            assert_eq!(t.visible_fraction, 1.0, "seed {seed} fruit {fi}: no leaf should cover it");
            let (crop, m, d) = crop_of(&s, fi, &s.depth_true_mm);
            let input = LocateInput { hull: &m, crop, depth_mm: &d, box_px: t.box_px };
            let loc = locate(&input, &s.camera, &LocateOptions::default()).unwrap();
            assert!(loc.flags.is_empty() && loc.is_complete(), "seed {seed} fruit {fi}: {:?}", loc.flags);
            errs[0].push((loc.distance_mm.unwrap() - t.distance_mm).abs());
            errs[1].push((loc.dx_mm.unwrap() - t.diameters_mm[0]).abs());
            errs[2].push((loc.dy_mm.unwrap() - t.diameters_mm[1]).abs());
            errs[3].push((loc.dz_mm.unwrap() - t.diameters_mm[2]).abs());
            // The fruit centre (Zq + d_z/2) lands within a few mm of the ellipsoid's centre.
            let c = loc.centre_mm.unwrap();
            let dc = ((c[0] - t.centre_mm[0]).powi(2) + (c[1] - t.centre_mm[1]).powi(2) + (c[2] - t.centre_mm[2]).powi(2)).sqrt();
            assert!(dc < 6.0, "seed {seed} fruit {fi}: centre off by {dc} mm");
            // In the image the front face (nearer than the centre) is wider than the 2D box and the back
            // face (farther) narrower, as in the paper's Fig. 12.
            let p = loc.corners_px.unwrap();
            let (front, back, bw) = (p[5][0] - p[4][0], p[1][0] - p[0][0], t.box_px.x1 - t.box_px.x0);
            assert!(front > bw && back < bw, "front {front} back {back} box {bw}");
        }
    }
    let mean = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
    let m: Vec<f64> = errs.iter().map(mean).collect();
    println!("exact inputs, 24 fruit: MAE d {:.3}, dx {:.3}, dy {:.3}, dz {:.3} mm", m[0], m[1], m[2], m[3]);
    assert!(m[0] < 0.05, "d: {}", m[0]); // same pixel, same surface: only f32 rounding
    assert!(m[1] < 1.0 && m[2] < 1.0, "dx {} dy {}", m[1], m[2]);
    assert!(m[3] < 2.0, "dz {}", m[3]); // the true d_z scatters ±2 mm around the regression
}

#[test]
fn holes_in_unrestored_depth_are_flagged() {
    let cfg = SceneConfig { seed: 9, missing_fraction: 0.6, ..Default::default() };
    let s = generate(&cfg).unwrap();
    let mut flagged = 0;
    for (fi, t) in s.fruits.iter().enumerate() {
        let (crop, m, d) = crop_of(&s, fi, &s.depth_mm);
        let loc = locate(&LocateInput { hull: &m, crop, depth_mm: &d, box_px: t.box_px }, &s.camera, &Default::default()).unwrap();
        let q = loc.q0_px.unwrap();
        let z = s.depth_mm[(q[1] * s.camera.width + q[0]) as usize];
        // Exactly when Q0's pixel is a hole, there is no distance.
        assert_eq!(loc.distance_mm.is_none(), !z.is_finite(), "fruit {fi}: {:?}", loc.flags);
        assert_eq!(loc.flags.contains(&LocateFlag::MissingDepthQ0), !z.is_finite());
        if !loc.flags.is_empty() {
            flagged += 1;
        }
    }
    // Edges lose their depth in bands: most fruit miss at least one extreme.
    assert!(flagged >= s.fruits.len() / 2, "{flagged} of {} flagged", s.fruits.len());
}
