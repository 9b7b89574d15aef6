//! The colour proposals' shrink against the former `image::imageops::resize` Triangle path (kept as
//! `Shrink::TriangleImage`): the separable Triangle (the default) gives the same pixels and so the
//! same boxes; the integer box filter gives the same boxes within one shrunk-frame pixel on the
//! synthetic frames (but for at most one hidden fruit's box a frame) and is reported (not asserted) on the real photos, where small blobs change. On
//! the real citrus and orange photos and synthetic 1080p frames, with the median time of each.

mod common;

use citrus_loc::detect::{ColourOptions, ColourProposals, Detection, Shrink};
use citrus_loc::image_io::load_rgb;
use citrus_loc::synth::{SceneConfig, generate};
use common::shared_data;
use image::RgbImage;
use std::time::Instant;

fn iou(a: &Detection, b: &Detection) -> f32 {
    a.bbox.iou(&b.bbox)
}

fn median_ms(f: impl Fn() -> Vec<Detection>) -> (f64, Vec<Detection>) {
    let mut t = Vec::new();
    let mut out = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        out = f();
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    (t[2], out)
}

/// Matches the boxes of `new` to those of `old` (IoU >= 0.5); returns (unmatched old, unmatched
/// new, worst edge difference of the matched ones in frame px, the matched ones whose edges moved
/// by more than `tol` px, the worst edge difference over the box's longer side).
fn matching(old: &[Detection], new: &[Detection], tol: f32) -> (usize, usize, f32, usize, f32) {
    let (mut worst, mut moved, mut rel) = (0.0f32, 0, 0.0f32);
    let mut used = vec![false; new.len()];
    let mut unmatched = 0;
    for a in old {
        let best =
            new.iter().enumerate().filter(|(j, _)| !used[*j]).max_by(|(_, p), (_, q)| iou(a, p).total_cmp(&iou(a, q)));
        match best {
            Some((j, b)) if iou(a, b) >= 0.5 => {
                used[j] = true;
                let d = [
                    (a.bbox.x - b.bbox.x).abs(),
                    (a.bbox.y - b.bbox.y).abs(),
                    (a.bbox.x + a.bbox.w - b.bbox.x - b.bbox.w).abs(),
                    (a.bbox.y + a.bbox.h - b.bbox.y - b.bbox.h).abs(),
                ];
                let e = d.into_iter().fold(0.0, f32::max);
                worst = worst.max(e);
                moved += (e > tol) as usize;
                rel = rel.max(e / a.bbox.w.max(a.bbox.h));
            }
            _ => unmatched += 1,
        }
    }
    (unmatched, used.iter().filter(|u| !**u).count(), worst, moved, rel)
}

/// Compares the shrinks on `img`; returns the box filter's (unmatched, boxes whose edges moved by
/// over one shrunk px, worst edge over the box's longer side).
fn compare(name: &str, img: &RgbImage) -> (usize, usize, f32) {
    let opts = ColourOptions::default();
    let det = |shrink| ColourProposals::new(ColourOptions { shrink, ..opts });
    let (ref_ms, reference) = median_ms(|| det(Shrink::TriangleImage).detect(img).expect("image resize"));
    let (tri_ms, tri) = median_ms(|| det(Shrink::Triangle).detect(img).expect("triangle"));
    let (box_ms, boxed) = median_ms(|| det(Shrink::BoxInteger).detect(img).expect("box"));
    assert_eq!(reference, tri, "{name}: the separable Triangle must give the same boxes");
    // And the same pixels.
    let longer = img.width().max(img.height());
    if longer > opts.max_side_px {
        let k = opts.max_side_px as f32 / longer as f32;
        let (w, h) =
            (((img.width() as f32 * k).round() as u32).max(1), ((img.height() as f32 * k).round() as u32).max(1));
        let a = image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle);
        assert!(a == citrus_loc::detect::resize_triangle(img, w, h), "{name}: resized pixels differ");
    }
    let f = citrus_loc::detect::shrink_factor(longer, opts.max_side_px) as f32;
    let (lost, extra, worst, moved, rel) = matching(&reference, &boxed, f);
    println!(
        "{name} {}x{}: {} boxes; image resize {ref_ms:.1} ms, separable Triangle {tri_ms:.1} ms (same boxes), \
         box f={f} {box_ms:.1} ms: {} boxes, {lost} lost, {extra} new, worst edge {:.1} frame px",
        img.width(),
        img.height(),
        reference.len(),
        boxed.len(),
        worst
    );
    (lost + extra, moved, rel)
}

#[test]
fn the_shrinks_give_the_former_proposals() {
    let t = "the_shrinks_give_the_former_proposals";
    for seed in 1..4 {
        let s = generate(&SceneConfig { seed, ..Default::default() }).expect("scene");
        let (changed, moved, rel) = compare(&format!("synthetic seed {seed}"), &s.rgb);
        // Within a shrunk pixel, but for a piece of a fruit under a leaf that one shrink reads as
        // a hidden fruit's (its box grows to the circle of its arcs) and the other does not.
        assert!(
            changed == 0 && moved <= 1 && rel <= 0.15,
            "box filter on seed {seed}: {changed} boxes changed, {moved} moved, worst {rel:.3} of a box"
        );
    }
    for p in ["citrus/paper_fig_2dbbox.png", "citrus/paper_fig_3dbbox.png", "orange/orchard_113749.jpg"] {
        let Some(path) = shared_data(t, p) else {
            continue;
        };
        compare(p, &load_rgb(&path).expect("photo"));
    }
}

#[test]
fn box_shrink_means_blocks_and_partial_edge_blocks() {
    let img = RgbImage::from_fn(5, 3, |x, y| image::Rgb([(x * 10 + y) as u8, 100, (x * 50) as u8]));
    let s = citrus_loc::detect::shrink_box(&img, 2);
    assert_eq!(s.dimensions(), (3, 2));
    // Block (0,0): x 0..2, y 0..2: R = 0,10,1,11 -> 5.5 -> 6 (rounded half up); B = 0,50,0,50 -> 25.
    assert_eq!(*s.get_pixel(0, 0), image::Rgb([6, 100, 25]));
    // Right edge: x = 4 only, y 0..2: R = 40, 41 -> 40.5 -> 41.
    assert_eq!(*s.get_pixel(2, 0), image::Rgb([41, 100, 200]));
    // Bottom-right corner: the single pixel (4, 2).
    assert_eq!(*s.get_pixel(2, 1), *img.get_pixel(4, 2));
    assert_eq!(citrus_loc::detect::shrink_box(&img, 1), img);
}
