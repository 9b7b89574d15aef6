//! Segmentation feeds restoration: synthetic orchard frames (`citrus_loc::synth`, exact depth
//! known), every fruit box segmented (I_O, I_C), its depth crop restored by kriging and by the
//! baselines; the restored depth is compared with the exact depth on the fruit's own pixels that the
//! stereo degradation had lost.

use citrus_loc::Backend;
use citrus_loc::restore::depth_io::{DepthFormat, DepthMap};
use citrus_loc::restore::kriging::ESTIMATED;
use citrus_loc::restore::{BoxDepth, Method, RestoreOptions, restore_batch};
use citrus_loc::segment::{BoxItem, SegmentParams, Segmenter};
use citrus_loc::synth::{SceneConfig, generate};

#[test]
fn segmented_fruit_depth_is_restored_close_to_the_truth() {
    let scene = generate(&SceneConfig { seed: 7, n_fruit: 6, ..Default::default() }).unwrap();
    let (w, h) = (scene.rgb.width(), scene.rgb.height());
    let map =
        DepthMap { width: w, height: h, depth_mm: scene.depth_mm.clone(), format: DepthFormat::NpyF32, missing: 0 };
    let boxes: Vec<BoxItem> = scene.fruits.iter().map(|f| BoxItem { frame: 0, bbox: f.box_px }).collect();
    let seg = Segmenter::new(Backend::Cpu).unwrap().run(&[&scene.rgb], &boxes, &SegmentParams::default()).unwrap();
    let crops: Vec<Vec<f32>> = seg.boxes.iter().map(|s| map.crop_rect(&s.crop).unwrap()).collect();
    let inputs: Vec<BoxDepth> = seg.boxes.iter().zip(&crops).map(|(s, d)| BoxDepth::from_segmentation(s, d)).collect();
    let mut report = Vec::new();
    for m in [Method::Kriging, Method::Idw, Method::Nearest] {
        let opts = RestoreOptions { method: m, backend: Backend::Cpu, ..Default::default() };
        let (out, _) = restore_batch(&inputs, &opts).unwrap();
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (fi, (s, r)) in seg.boxes.iter().zip(&out).enumerate() {
            let c = s.crop;
            for y in 0..c.h {
                for x in 0..c.w {
                    let i = (y * c.w + x) as usize;
                    let g = ((c.y + y) * w + c.x + x) as usize;
                    // The fruit's own pixels whose depth was lost (not leaves in front of it).
                    if r.flags[i] & ESTIMATED != 0 && scene.label[g] == fi as i16 && !scene.depth_mm[g].is_finite() {
                        sum += (r.depth_mm[i] - scene.depth_true_mm[g]).abs() as f64;
                        n += 1;
                    }
                }
            }
        }
        let mae = sum / n.max(1) as f64;
        println!("{}: {n} lost fruit pixels restored, MAE {mae:.2} mm against the exact depth", m.name());
        assert!(n > 5000, "{n}");
        report.push((m, mae));
    }
    let kr = report[0].1;
    assert!(kr < 6.0, "kriging MAE {kr} mm");
    for (m, mae) in &report[1..] {
        assert!(kr < *mae, "kriging {kr} vs {} {mae}", m.name());
    }
}
