//! Isolation of the box's own fruit: when the main region I_O holds parts of several touching or
//! overlapping fruit, it is split at the necks of its outline (the distance transform's maxima with
//! the h-maxima criterion, then a marker-controlled watershed, as the colour proposals split a
//! cluster, in the crate-private `split` module), and the box keeps the part whose extent matches
//! it best. Parts that reach well out of the box (a neighbour entering it) go to `others`; parts
//! inside the box (a fruit halved by a shadow) stay. Thin pieces a neighbour pushes into the box,
//! too thin to hold a marker of their own, are found by an opening and go to `others` as well.
//!
//! It runs on the host in both paths, after the restoration, on I_O as either path left it (bit
//! identical): a watershed floods in priority order, which has no parallel form that gives the same
//! labels, and it touches only boxes whose region holds several maxima.

use super::BoxSegmentation;
use super::arcs;
use super::convex_hull::{hull_chain, hull_mask, row_extremes};
use super::split::{Local, Marker, chamfer, components, depth_jump, distance_transform, markers, watershed};
use image::GrayImage;

/// Share of a part's pixels outside the detector box from which it is another fruit entering the box.
const OUTSIDE_SHARE: f32 = 0.15;

/// The box's fruit cut out of a region that held several (crop-sized masks, 0/255).
#[derive(Debug, Clone, PartialEq)]
pub struct Isolated {
    /// The new I_O: the box's fruit.
    pub region: GrayImage,
    /// The pixels of the old I_O given to other fruit.
    pub others: GrayImage,
    /// The convex hull I_C of the new I_O.
    pub hull_mask: GrayImage,
    /// Its vertices, crop px.
    pub hull: Vec<(i32, i32)>,
}

/// The box's own fruit when `b`'s I_O holds parts of other fruit too, else `None` (I_O stays as
/// it is). The outline alone splits it: cutting at depth jumps as well made the hard scenes' sizes
/// worse (docs/segmentation.md).
///
/// ```
/// use citrus_loc::Backend;
/// use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter, isolate::isolate};
/// // Two touching orange discs of radius 20 px; the box is the left one's.
/// let frame = image::RgbImage::from_fn(120, 60, |x, y| {
///     let d = |cx: i32| (x as i32 - cx).pow(2) + (y as i32 - 30).pow(2) <= 400;
///     if d(35) || d(74) { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 120, 40]) }
/// });
/// let boxes = [BoxItem { frame: 0, bbox: PixelBox { x: 14.0, y: 9.0, w: 42.0, h: 42.0 } }];
/// let params = SegmentParams { isolate: false, ..Default::default() };
/// let seg = Segmenter::new(Backend::Cpu)?.run(&[&frame], &boxes, &params)?;
/// let iso = isolate(&seg.boxes[0]).expect("the region held a piece of the right disc");
/// let area = iso.region.as_raw().iter().filter(|&&v| v != 0).count();
/// assert!((1100..1400).contains(&area), "{area}");
/// # Ok::<(), citrus_loc::Error>(())
/// ```
pub fn isolate(b: &BoxSegmentation) -> Option<Isolated> {
    isolate_in_depth(b, None)
}

/// [`isolate`] with the crop's depth (`depth_mm`: the crop's plane, row-major, mm; 0 or NaN =
/// missing): the distance transform is cut at depth edges as well (between firm depths, see the
/// crate's `split` module), so that a fruit parts from the one behind it where their outlines
/// meet without a neck.
pub fn isolate_in_depth(b: &BoxSegmentation, depth_mm: Option<&[f32]>) -> Option<Isolated> {
    let (cw, ch) = (b.crop.w as usize, b.crop.h as usize);
    if b.region_area < 16 || b.region.dimensions() != (b.crop.w, b.crop.h) {
        return None;
    }
    // One pixel of background round the crop: the crop's edge is the end of what is seen.
    let (w, h) = (cw + 2, ch + 2);
    let mut mask = vec![false; w * h];
    for (i, &v) in b.region.as_raw().iter().enumerate() {
        mask[(i / cw + 1) * w + i % cw + 1] = v != 0;
    }
    let loc = Local { x0: 0, y0: 0, w, h, mask };
    // The depth padded as the mask, missing as NaN.
    let padded: Option<Vec<f32>> = depth_mm.filter(|d| d.len() == cw * ch).map(|d| {
        (0..w * h)
            .map(|j| {
                let (x, y) = (j % w, j / w);
                let z = if x == 0 || y == 0 || x > cw || y > ch { f32::NAN } else { d[(y - 1) * cw + x - 1] };
                if z > 0.0 { z } else { f32::NAN }
            })
            .collect()
    });
    let dt = distance_transform(&loc, padded.as_deref(), w);
    let mk = markers(&dt, w, h, None);
    // The detector box in padded crop px.
    let bx = [
        b.bbox.x - b.crop.x as f32 + 1.0,
        b.bbox.y - b.crop.y as f32 + 1.0,
        b.bbox.x + b.bbox.w - b.crop.x as f32 + 1.0,
        b.bbox.y + b.bbox.h - b.crop.y as f32 + 1.0,
    ];
    // One maximum: no neck to cut, but heavily overlapping fruit may still show in the outline's arcs.
    let arcs = if mk.len() == 1 { by_arcs(&loc, mk[0].r, bx) } else { None };
    // The labels, their number, the box's own and its inscribed radius.
    let (lab, n, own, r_own) = match arcs {
        Some((lab, n, own)) => (lab, n, vec![own], mk[0].r),
        None => {
            let lab = watershed(&dt, &loc, &mk);
            let own = best_layer(&lab, (w, h), &part_extents(&lab, w, mk.len()), bx, padded.as_deref())?;
            let r = own.iter().map(|&k| mk[k].r).fold(0.0, f32::max);
            (lab, mk.len(), own, r)
        }
    };
    let keep = kept_parts(&lab, w, h, n, &own, bx);
    let mut mine: Vec<bool> = lab.iter().map(|&l| l > 0 && keep[l as usize - 1]).collect();
    let cut = appendages(&mine, w, h, 0.5 * r_own, bx);
    if keep.iter().all(|&k| k) && cut.is_empty() {
        return None;
    }
    cut.iter().for_each(|&i| mine[i] = false);
    let (mut region, mut others) = (GrayImage::new(b.crop.w, b.crop.h), GrayImage::new(b.crop.w, b.crop.h));
    for (i, (r, o)) in region.as_mut().iter_mut().zip(others.as_mut().iter_mut()).enumerate() {
        let j = (i / cw + 1) * w + i % cw + 1;
        if loc.mask[j] {
            *(if mine[j] { r } else { o }) = 255;
        }
    }
    let hull = hull_chain(&row_extremes(&region));
    let hull_mask = hull_mask(&hull, b.crop.w, b.crop.h);
    Some(Isolated { region, others, hull_mask, hull })
}

/// The mask parted among the circles of its outline's arcs (two or more; `r_top`: the largest
/// inscribed radius, px): the labels, their number and the index of the circle whose square best
/// overlaps the box (IoU), or None.
fn by_arcs(loc: &Local, r_top: f32, bx: [f32; 4]) -> Option<(Vec<u32>, usize, usize)> {
    let (w, h) = (loc.w as i64, loc.h as i64);
    let circles = arcs::fruit_circles(loc, r_top, (0.6 * r_top, 0.5 * w.max(h) as f32), [1, 1, w - 2, h - 2]);
    let as_marker = |a: &arcs::ArcCircle| Marker { x: a.cx, y: a.cy, r: a.r };
    let own = best_marker(&circles.iter().map(as_marker).collect::<Vec<_>>(), bx)?;
    Some((arcs::partition(loc, &circles), circles.len(), own))
}

/// The marker whose inscribed disc's square best overlaps the box (IoU), ties to the larger disc.
fn best_marker(mk: &[Marker], bx: [f32; 4]) -> Option<usize> {
    let iou = |m: &Marker| box_iou([m.x + 0.5 - m.r, m.y + 0.5 - m.r, m.x + 0.5 + m.r, m.y + 0.5 + m.r], bx);
    (0..mk.len()).max_by(|&a, &b| iou(&mk[a]).total_cmp(&iou(&mk[b])).then(mk[a].r.total_cmp(&mk[b].r)).then(b.cmp(&a)))
}

/// The bounding box (x0, y0, x1, y1) of each of the `n` labels of `lab` (`w` wide); empty (x1 < x0) for
/// a label with no pixel.
fn part_extents(lab: &[u32], w: usize, n: usize) -> Vec<[f32; 4]> {
    let mut ext = vec![[f32::MAX, f32::MAX, f32::MIN, f32::MIN]; n];
    for (i, &l) in lab.iter().enumerate() {
        if l > 0 {
            let (x, y, e) = ((i % w) as f32, (i / w) as f32, &mut ext[l as usize - 1]);
            *e = [e[0].min(x), e[1].min(y), e[2].max(x + 1.0), e[3].max(y + 1.0)];
        }
    }
    ext
}

/// The watershed part whose bounding box (`ext`, [`part_extents`]) best overlaps the box (IoU), ties
/// to the lower label. A fruit mostly hidden behind a neighbour has a small inscribed disc, but its
/// visible crescent spans its box, while the neighbour's part runs out of it.
fn best_part(ext: &[[f32; 4]], bx: [f32; 4]) -> Option<usize> {
    let score: Vec<f32> = ext.iter().map(|&e| if e[2] > e[0] { box_iou(e, bx) } else { -1.0 }).collect();
    (0..ext.len()).filter(|&k| score[k] >= 0.0).max_by(|&a, &b| score[a].total_cmp(&score[b]).then(b.cmp(&a)))
}

/// The box's own parts: the one part, or the touching parts at one depth (one fruit the watershed
/// cut in two), whose joint bounding box best overlaps the box (IoU). A fruit mostly hidden behind
/// a neighbour that the watershed also cut shows as the neighbour's pieces in front of its own: its
/// pieces together span its box.
fn best_layer(
    lab: &[u32],
    (w, h): (usize, usize),
    ext: &[[f32; 4]],
    bx: [f32; 4],
    depth: Option<&[f32]>,
) -> Option<Vec<usize>> {
    let n = ext.len();
    let single = best_part(ext, bx)?;
    let Some(z) = depth else { return Some(vec![single]) };
    // Each part's median depth, and which parts touch.
    let mut zs: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut touch = vec![vec![false; n]; n];
    for (i, &l) in lab.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let k = l as usize - 1;
        let (x, y) = (i % w, i / w);
        if z[i].is_finite() {
            zs[k].push(z[i] as f64);
        }
        for j in [(x + 1 < w).then(|| i + 1), (y + 1 < h).then(|| i + w)].into_iter().flatten() {
            if lab[j] > 0 && lab[j] != l {
                touch[k][lab[j] as usize - 1] = true;
                touch[lab[j] as usize - 1][k] = true;
            }
        }
    }
    let med: Vec<Option<f64>> = zs.iter_mut().map(|v| crate::stats::median(v)).collect();
    let same = |a: usize, b: usize| match (med[a], med[b]) {
        (Some(p), Some(q)) => !depth_jump(p as f32, q as f32),
        _ => false,
    };
    // Layers: parts joined by touching at one depth.
    let mut layer: Vec<usize> = (0..n).collect();
    for a in 0..n {
        for b in 0..n {
            if touch[a][b] && same(a, b) {
                let (la, lb) = (layer[a], layer[b]);
                layer.iter_mut().filter(|l| **l == lb).for_each(|l| *l = la);
            }
        }
    }
    let mut best = (box_iou(ext[single], bx), vec![single]);
    for l in 0..n {
        let members: Vec<usize> = (0..n).filter(|&k| layer[k] == l && ext[k][2] > ext[k][0]).collect();
        if members.len() < 2 {
            continue;
        }
        let u = members.iter().fold([f32::MAX, f32::MAX, f32::MIN, f32::MIN], |e, &k| {
            [e[0].min(ext[k][0]), e[1].min(ext[k][1]), e[2].max(ext[k][2]), e[3].max(ext[k][3])]
        });
        let iou = box_iou(u, bx);
        if iou > best.0 {
            best = (iou, members);
        }
    }
    Some(best.1)
}

/// IoU of two boxes given by their edges (x0, y0, x1, y1).
fn box_iou(s: [f32; 4], bx: [f32; 4]) -> f32 {
    let iw = (s[2].min(bx[2]) - s[0].max(bx[0])).max(0.0);
    let ih = (s[3].min(bx[3]) - s[1].max(bx[1])).max(0.0);
    let inter = iw * ih;
    inter / ((s[2] - s[0]) * (s[3] - s[1]) + (bx[2] - bx[0]) * (bx[3] - bx[1]) - inter).max(1e-6)
}

/// Pixels of thin pieces that a neighbour pushes into the box: what an opening by a disc of radius
/// `rho` (half the fruit's inscribed radius) removes from `mine`, in pieces of at least 2% of it that
/// touch the crop's edge or lie mostly out of the box. A fruit's own outline curves more gently than
/// that disc, so the opening leaves it as it is.
fn appendages(mine: &[bool], w: usize, h: usize, rho: f32, bx: [f32; 4]) -> Vec<usize> {
    let big = u32::MAX / 4;
    let mut d: Vec<u32> = mine.iter().map(|&m| if m { big } else { 0 }).collect();
    chamfer(&mut d, w, h);
    // Distance to the core (pixels at least rho inside), chamfer units (3 per px).
    let mut to_core: Vec<u32> = d.iter().map(|&v| if v as f32 >= 3.0 * rho { 0 } else { big }).collect();
    if to_core.iter().all(|&v| v != 0) {
        return Vec::new();
    }
    chamfer(&mut to_core, w, h);
    let rest: Vec<bool> = (0..w * h).map(|i| mine[i] && to_core[i] as f32 > 3.0 * (rho + 1.0)).collect();
    let area = mine.iter().filter(|&&m| m).count();
    let mut out = Vec::new();
    for c in components(w, h, &rest) {
        if c.px.len() * 50 < area {
            continue;
        }
        let edge = c.x0 <= 1 || c.y0 <= 1 || c.x1 + 2 >= w || c.y1 + 2 >= h;
        let outside = c.px.iter().filter(|&&i| !inside(i % w, i / w, bx)).count();
        if edge || outside as f32 > 0.5 * c.px.len() as f32 {
            out.extend_from_slice(&c.px);
        }
    }
    out
}

/// Whether the centre of pixel (x, y) lies in the box.
fn inside(x: usize, y: usize, bx: [f32; 4]) -> bool {
    let (cx, cy) = (x as f32 + 0.5, y as f32 + 0.5);
    cx >= bx[0] && cy >= bx[1] && cx <= bx[2] && cy <= bx[3]
}

/// Which watershed parts stay with the box: its own, and every other one that lies inside the box
/// (less than [`OUTSIDE_SHARE`] of its pixels outside it, and off the crop's edge).
fn kept_parts(lab: &[u32], w: usize, h: usize, n: usize, own: &[usize], bx: [f32; 4]) -> Vec<bool> {
    let (mut total, mut outside, mut edge) = (vec![0u32; n], vec![0u32; n], vec![false; n]);
    for y in 0..h {
        for x in 0..w {
            let l = lab[y * w + x] as usize;
            if l == 0 {
                continue;
            }
            total[l - 1] += 1;
            if !inside(x, y, bx) {
                outside[l - 1] += 1;
            }
            edge[l - 1] |= x == 1 || y == 1 || x + 2 == w || y + 2 == h;
        }
    }
    (0..n).map(|k| own.contains(&k) || (!edge[k] && (outside[k] as f32) < OUTSIDE_SHARE * total[k] as f32)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::Backend;
    use crate::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};

    /// Orange discs `(cx, cy, r)` on leaves, the box around the first one (from the unisolated chain).
    fn segmented(w: u32, h: u32, discs: &[(i32, i32, i32)], bbox: PixelBox) -> BoxSegmentation {
        let frame = image::RgbImage::from_fn(w, h, |x, y| {
            let on = discs.iter().any(|&(cx, cy, r)| (x as i32 - cx).pow(2) + (y as i32 - cy).pow(2) <= r * r);
            if on { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 120, 40]) }
        });
        let params = SegmentParams { isolate: false, ..Default::default() };
        let seg = Segmenter::new(Backend::Cpu).unwrap().run(&[&frame], &[BoxItem { frame: 0, bbox }], &params).unwrap();
        seg.boxes.into_iter().next().unwrap()
    }

    fn area(g: &GrayImage) -> usize {
        crate::segment::area(g) as usize
    }

    #[test]
    fn a_touching_neighbour_goes_to_others() {
        let bbox = PixelBox { x: 20.0, y: 10.0, w: 61.0, h: 61.0 };
        let b = segmented(200, 90, &[(50, 40, 30), (108, 40, 30)], bbox);
        let iso = isolate(&b).expect("split");
        let disc = std::f64::consts::PI * 30.5f64.powi(2);
        let got = area(&iso.region) as f64;
        assert!((got - disc).abs() < 0.06 * disc, "{got} px against a disc of {disc:.0}");
        assert!(area(&iso.others) > 0 && area(&iso.others) + area(&iso.region) == area(&b.region));
        // Nothing of the right disc is left in I_C.
        assert!((0..iso.hull_mask.height()).all(|y| iso.hull_mask.get_pixel(b.crop.w - 1, y)[0] == 0));
    }

    #[test]
    fn the_part_that_spans_the_box_is_its_fruit() {
        // Part 1: the front fruit, large, reaching far out of the box; part 2: the crescent of
        // the fruit behind it, spanning the box (x 60..100, y 10..50) though thin.
        let (w, h) = (110, 60);
        let lab: Vec<u32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let front = (x - 40.0).powi(2) + (y - 30.0).powi(2) <= 900.0;
                let behind = (x - 80.0).powi(2) + (y - 30.0).powi(2) <= 400.0;
                if front {
                    1
                } else if behind {
                    2
                } else {
                    0
                }
            })
            .collect();
        let ext = part_extents(&lab, w, 2);
        assert_eq!(best_part(&ext, [60.0, 10.0, 100.0, 50.0]), Some(1));
        // A box on the front fruit keeps it.
        assert_eq!(best_part(&ext, [10.0, 0.0, 70.0, 60.0]), Some(0));
    }

    #[test]
    fn the_pieces_at_one_depth_that_span_the_box_are_its_fruit() {
        // The front fruit (x < 60, 500 mm) cut by the watershed at y = 30 into parts 1 and 2; the
        // fruit behind (x >= 60, 560 mm) cut at y = 20 into parts 3 and 4. The box is the one behind's.
        let (w, h) = (110, 60);
        let lab: Vec<u32> = (0..w * h)
            .map(|i| [[1, 2], [3, 4]][(i % w >= 60) as usize][((i / w) >= [30, 20][(i % w >= 60) as usize]) as usize])
            .collect();
        let z: Vec<f32> = (0..w * h).map(|i| if i % w >= 60 { 560.0 } else { 500.0 }).collect();
        let (bx, ext) = ([60.0, 0.0, 110.0, 60.0], part_extents(&lab, w, 4));
        assert_eq!(best_layer(&lab, (w, h), &ext, bx, Some(&z)), Some(vec![2, 3]));
        // Without depth, one part; at one depth all round, the four pieces are one layer.
        assert_eq!(best_layer(&lab, (w, h), &ext, bx, None).map(|v| v.len()), Some(1));
        let flat = vec![500.0f32; w * h];
        assert_eq!(best_layer(&lab, (w, h), &ext, [0.0, 0.0, 110.0, 60.0], Some(&flat)), Some(vec![0, 1, 2, 3]));
    }

    #[test]
    fn a_lone_fruit_is_left_alone() {
        let bbox = PixelBox { x: 20.0, y: 10.0, w: 61.0, h: 61.0 };
        assert!(isolate(&segmented(120, 90, &[(50, 40, 30)], bbox)).is_none());
        // An ellipse is one fruit too.
        let bbox = PixelBox { x: 10.0, y: 10.0, w: 80.0, h: 50.0 };
        let mut b = segmented(120, 90, &[(35, 35, 24), (65, 35, 24), (50, 35, 25)], bbox);
        assert!(isolate(&b).is_none_or(|i| area(&i.others) * 10 < area(&b.region)));
        // With keep_all nothing is cut.
        assert!(!b.isolate_with(&SegmentParams { keep_all: true, ..Default::default() }));
    }

    #[test]
    fn a_fruit_behind_parts_by_depth() {
        // Three discs in a row make one smooth outline (no neck, no cusp): one fruit by the outline
        // alone. With the right half 25 mm behind at 700 mm, the box's left fruit parts from it.
        let bbox = PixelBox { x: 10.0, y: 10.0, w: 50.0, h: 50.0 };
        let b = segmented(120, 90, &[(35, 35, 24), (65, 35, 24), (50, 35, 25)], bbox);
        assert!(isolate(&b).is_none_or(|i| area(&i.others) * 10 < area(&b.region)));
        let (cw, ch) = (b.crop.w as usize, b.crop.h as usize);
        let depth: Vec<f32> =
            (0..cw * ch).map(|i| if b.crop.x as usize + i % cw < 50 { 700.0 } else { 725.0 }).collect();
        let iso = isolate_in_depth(&b, Some(&depth)).expect("split at the depth step");
        assert!(area(&iso.others) * 4 > area(&b.region), "{} of {}", area(&iso.others), area(&b.region));
        // A flying pixel here and there cuts nothing.
        let mut flying = vec![700.0f32; cw * ch];
        for k in (0..cw * ch).step_by(97) {
            flying[k] = 1500.0;
        }
        assert!(isolate_in_depth(&b, Some(&flying)).is_none_or(|i| area(&i.others) * 10 < area(&b.region)));
    }

    #[test]
    fn a_fruit_halved_inside_its_box_stays_whole() {
        // Two lobes that both lie inside the box: one fruit with a notch, not a neighbour.
        let bbox = PixelBox { x: 8.0, y: 8.0, w: 110.0, h: 64.0 };
        let b = segmented(130, 80, &[(40, 40, 30), (86, 40, 30)], bbox);
        assert!(isolate(&b).is_none());
    }
}
