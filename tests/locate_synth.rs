//! Algorithm 1 on synthetic ZED 2 1080p scenes, fed with the true silhouette and the exact depth: what is
//! left is the method's own error (pixel quantization, the limb lying slightly in front of the centre,
//! the d_z regression against the fruit's spread), which must be far inside the paper's figures.

use citrus_loc::camera::ZED2_FHD;
use citrus_loc::locate::{CropRect, DiameterMode, LocateFlag, LocateInput, LocateOptions, SizeMode, locate};
use citrus_loc::synth::{Scene, SceneConfig, generate};
use image::GrayImage;

/// The crop of the fruit's box grown by 10% per side, its mask (pixels labelled `fi`) and depth.
fn crop_of(s: &Scene, fi: usize, depth: &[f32]) -> (CropRect, GrayImage, Vec<f32>) {
    let [bx0, by0, bx1, by1] = s.fruits[fi].box_px.edges();
    let (mx, my) = (0.1 * (bx1 - bx0), 0.1 * (by1 - by0));
    let (w, h) = (s.camera.width as f64, s.camera.height as f64);
    let x0 = (bx0 - mx).floor().clamp(0.0, w) as u32;
    let y0 = (by0 - my).floor().clamp(0.0, h) as u32;
    let x1 = (bx1 + mx).ceil().clamp(0.0, w) as u32;
    let y1 = (by1 + my).ceil().clamp(0.0, h) as u32;
    let crop = CropRect { x: x0, y: y0, w: x1 - x0, h: y1 - y0 };
    let mut m = GrayImage::new(crop.w, crop.h);
    let mut d = Vec::with_capacity((crop.w * crop.h) as usize);
    for y in 0..crop.h {
        for x in 0..crop.w {
            let i = ((y0 + y) * s.camera.width + x0 + x) as usize;
            if s.label[i] == fi as i16 {
                m.put_pixel(x, y, image::Luma([255]));
            }
            d.push(depth[i]);
        }
    }
    (crop, m, d)
}

/// Algorithm 1's options (the default size mode is the shape fit; these tests check the paper's method).
fn alg1() -> LocateOptions {
    LocateOptions { size_mode: SizeMode::Algorithm1, ..Default::default() }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn norm(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn exact_inputs_reproduce_the_ground_truth() {
    // [d, dx, dy, dz] errors of the chord diameters, all over the frame.
    let mut chord = vec![Vec::new(); 4];
    let mut n = 0;
    for seed in 1..=3 {
        let cfg = SceneConfig { seed, occluded_share: 0.0, ..Default::default() };
        let s = generate(&cfg).unwrap();
        assert_eq!(s.camera, ZED2_FHD);
        for (fi, t) in s.fruits.iter().enumerate() {
            assert_eq!(t.visible_fraction, 1.0, "seed {seed} fruit {fi}: no leaf should cover it");
            let (crop, m, d) = crop_of(&s, fi, &s.depth_true_mm);
            let input = LocateInput { hull: &m, crop, depth_mm: &d, box_px: t.box_px };
            let paper = locate(&input, &s.camera, &alg1()).unwrap();
            let opt = LocateOptions { diameter_mode: DiameterMode::Chord, ..alg1() };
            let ch = locate(&input, &s.camera, &opt).unwrap();
            for loc in [&paper, &ch] {
                assert!(loc.flags.is_empty() && loc.is_complete(), "seed {seed} fruit {fi}: {:?}", loc.flags);
                // In the image the front face is wider than the back face, as in the paper's Fig. 12.
                let p = loc.corners_px.unwrap();
                assert!(p[5][0] - p[4][0] > p[1][0] - p[0][0] && p[1][0] > p[0][0], "{p:?}");
            }
            let [xc, _, zc] = t.centre_mm;
            let tx = (xc / zc).atan();
            // The paper's d_x shrinks off axis by about d_x (1 - cos θ): check the model, then the values.
            let shrink = t.diameters_mm[0] * (1.0 - tx.cos());
            let ex = paper.dx_mm.unwrap() - t.diameters_mm[0];
            assert!((ex + shrink).abs() < 2.5, "seed {seed} fruit {fi}: dx error {ex}, model -{shrink}");
            n += 1;
            let errs = |l: &citrus_loc::locate::Location| {
                [
                    l.distance_mm.unwrap() - t.distance_mm,
                    l.dx_mm.unwrap() - t.diameters_mm[0],
                    l.dy_mm.unwrap() - t.diameters_mm[1],
                    l.dz_mm.unwrap() - t.diameters_mm[2],
                ]
            };
            for (k, e) in errs(&ch).iter().enumerate() {
                chord[k].push(e.abs());
            }
            // The centre along the viewing ray lands within a few mm of the ellipsoid's, in all three axes.
            let e_ray = norm(ch.centre_on_ray_mm.unwrap(), t.centre_mm);
            assert!(e_ray < 4.0, "seed {seed} fruit {fi}: centre on the ray off by {e_ray} mm");
        }
    }
    let c: Vec<f64> = chord.iter().map(|v| mean(v)).collect();
    println!(
        "exact inputs, chord diameters, {n} fruit: MAE d {:.3} dx {:.2} dy {:.2} dz {:.2} mm",
        c[0], c[1], c[2], c[3]
    );
    assert!(c[0] < 0.05, "d: {}", c[0]); // same pixel, same surface: f32 rounding only
    assert!(c[1] < 1.2 && c[2] < 1.2, "chord dx {} dy {}", c[1], c[2]);
    assert!(c[3] < 2.0, "chord dz {}", c[3]); // the true d_z scatters ±2 mm around the regression
}

#[test]
fn paper_diameters_near_the_axis() {
    let mut e = vec![Vec::new(); 4];
    for seed in 1..=4 {
        let cfg = SceneConfig {
            seed,
            n_fruit: 4,
            diameter_px: (80.0, 110.0),
            occluded_share: 0.0,
            max_off_axis_deg: Some(10.0),
            ..Default::default()
        };
        let s = generate(&cfg).unwrap();
        for (fi, t) in s.fruits.iter().enumerate() {
            let [xc, yc, zc] = t.centre_mm;
            assert!((xc / zc).atan().abs() <= 10.5f64.to_radians() && (yc / zc).atan().abs() <= 10.5f64.to_radians());
            let (crop, m, d) = crop_of(&s, fi, &s.depth_true_mm);
            let input = LocateInput { hull: &m, crop, depth_mm: &d, box_px: t.box_px };
            let loc = locate(&input, &s.camera, &alg1()).unwrap();
            let vals = [loc.distance_mm, loc.dx_mm, loc.dy_mm, loc.dz_mm].map(Option::unwrap);
            let truth = [t.distance_mm, t.diameters_mm[0], t.diameters_mm[1], t.diameters_mm[2]];
            for k in 0..4 {
                e[k].push((vals[k] - truth[k]).abs());
            }
            let c = loc.centre_mm.unwrap();
            assert!((c[2] - zc).abs() < 2.5, "seed {seed} fruit {fi}: centre depth off by {} mm", c[2] - zc);
        }
    }
    let m: Vec<f64> = e.iter().map(|v| mean(v)).collect();
    println!(
        "exact inputs, paper diameters, 16 fruit within 10 deg: MAE d {:.3} dx {:.2} dy {:.2} dz {:.2} mm",
        m[0], m[1], m[2], m[3]
    );
    assert!(m[0] < 0.05, "d {}", m[0]);
    assert!(m[1] < 1.5 && m[2] < 1.5, "dx {} dy {}", m[1], m[2]);
    assert!(m[3] < 2.0, "dz {}", m[3]);
}

#[test]
fn holes_in_unrestored_depth_are_flagged() {
    let cfg = SceneConfig { seed: 9, missing_fraction: 0.6, ..Default::default() };
    let s = generate(&cfg).unwrap();
    let mut flagged = 0;
    for (fi, t) in s.fruits.iter().enumerate() {
        let (crop, m, d) = crop_of(&s, fi, &s.depth_mm);
        let loc = locate(&LocateInput { hull: &m, crop, depth_mm: &d, box_px: t.box_px }, &s.camera, &alg1()).unwrap();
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

#[test]
fn scene_files_round_trip() {
    let s = generate(&SceneConfig { seed: 11, n_fruit: 3, ..Default::default() }).unwrap();
    let dir = std::env::temp_dir().join(format!("citrus-loc-scene-{}", std::process::id()));
    let p = s.write_to_dir(&dir, "f7").unwrap();
    let rgb = citrus_loc::image_io::load_rgb(&p.rgb).unwrap();
    assert_eq!(rgb, s.rgb);
    let depth = image::open(&p.depth).unwrap().into_luma16();
    assert_eq!(depth.dimensions(), (1920, 1080));
    for (i, (&d, &z)) in depth.as_raw().iter().zip(&s.depth_mm).enumerate() {
        if z.is_finite() {
            assert!((d as f32 - z).abs() <= 0.5, "pixel {i}: {d} vs {z}");
        } else {
            assert_eq!(d, 0, "pixel {i}: a hole must be 0");
        }
    }
    let cam = citrus_loc::camera::CameraIntrinsics::load(&p.camera, Some((1920, 1080))).unwrap();
    assert_eq!(cam, s.camera);
    // The truth CSV, read by its header names as `eval locate` reads it.
    let text = std::fs::read_to_string(&p.truth).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3);
    let num = |r: &Vec<&str>, name: &str| r[col(name)].parse::<f64>().unwrap();
    for (r, t) in rows.iter().zip(&s.fruits) {
        assert_eq!(r[col("frame")], "f7");
        assert!((num(r, "distance_mm") - t.distance_mm).abs() < 1e-3);
        assert!((num(r, "dz_mm") - t.diameters_mm[2]).abs() < 1e-3);
        assert!((num(r, "box_x0") - t.box_px.x as f64).abs() < 1e-3);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
