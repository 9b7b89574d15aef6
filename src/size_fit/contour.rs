//! Recovery of the shaded limb and the silhouette's contour points (steps 1 and 2 of the module).

use super::{OCCLUSION_MARGIN_MM, valid};

/// Grows `mask` (0/1) by hysteresis on M: 8-neighbours of the region with `t_low < M <= t` join it,
/// layer by layer, at most `max(2, min(w, h) / 12)` layers, and not where the raw depth is valid and
/// more than a fruit's size from `z_ref` (a depth discontinuity), nor into `others` (other fruit).
/// Returns the pixels added.
pub(super) fn grow_hysteresis(
    mask: &mut [u8],
    (w, h): (usize, usize),
    m: &[u8],
    t: u8,
    (raw, z_ref): (&[f32], f64),
    others: Option<&[u8]>,
) -> usize {
    // Background level: mean and 99th percentile of M at or below t on the crop's outer frame (2 px
    // wide: the box margin, background, where the shaded limb is not). The low threshold lies half way
    // between the mean and t, and above the background's upper tail: when t already sits at that tail
    // (a clean split), nothing is grown.
    let mut hist = [0u64; 256];
    for y in 0..h {
        let row = &m[y * w..(y + 1) * w];
        let mut add = |v: u8| {
            if v <= t {
                hist[v as usize] += 1;
            }
        };
        if y < 2 || y + 2 >= h {
            row.iter().for_each(|&v| add(v));
        } else {
            row.iter().take(2).chain(row.iter().skip(w.saturating_sub(2))).for_each(|&v| add(v));
        }
    }
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return 0;
    }
    let bg = hist.iter().enumerate().map(|(v, &c)| v as f64 * c as f64).sum::<f64>() / n as f64;
    let (mut acc, mut q99) = (0u64, 0usize);
    for (v, &c) in hist.iter().enumerate() {
        acc += c;
        if acc * 100 >= n * 99 {
            q99 = v;
            break;
        }
    }
    let t_low = (0.5 * (t as f64 + bg)).max(q99 as f64);
    if t_low >= t as f64 || std::env::var_os("XNOGROW").is_some() {
        return 0;
    }
    // A fruit is at most ~150 mm across: depth beyond that from the median is something else.
    let far = 150.0;
    let layers = (w.min(h) / 12).max(2);
    let mut frontier = boundary(mask, w, h);
    let mut added = 0;
    let mut next = Vec::new();
    for _ in 0..layers {
        next.clear();
        for &i in &frontier {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, -1), (-1, 1), (1, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                // Only the band below t: above it, outside I_O, is what the segmentation left out.
                if mask[j] != 0 || (m[j] as f64) <= t_low || m[j] > t || others.is_some_and(|o| o[j] != 0) {
                    continue;
                }
                let z = raw[j];
                if valid(z) && (z as f64 - z_ref).abs() > far {
                    continue;
                }
                mask[j] = 1;
                next.push(j);
            }
        }
        if next.is_empty() {
            break;
        }
        added += next.len();
        std::mem::swap(&mut frontier, &mut next);
    }
    added
}

/// The pixels of `mask` (0/1) with a 4-neighbour outside it or on the crop border, in row order.
pub(super) fn boundary(mask: &[u8], w: usize, h: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(4 * (w + h));
    for y in 0..h {
        let edge_row = y == 0 || y + 1 == h;
        for x in 0..w {
            let i = y * w + x;
            if mask[i] != 0
                && (edge_row || x == 0 || x + 1 == w || mask[i - 1] & mask[i + 1] & mask[i - w] & mask[i + w] == 0)
            {
                out.push(i);
            }
        }
    }
    out
}

/// Contour points of `mask` (0/1) in crop coordinates, the silhouette ones only, and the share of the
/// contour judged occluded (beside the crop's edge, nearer depth, or `others`: another fruit).
pub(super) fn silhouette_points(
    mask: &[u8],
    edge: &[usize],
    (w, h): (usize, usize),
    (raw, z_ref): (&[f32], f64),
    others: Option<&[u8]>,
) -> (Vec<[f64; 2]>, f64) {
    let inside =
        |x: i64, y: i64| x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && mask[y as usize * w + x as usize] != 0;
    let look = (w.min(h) / 8).clamp(6, 24) as i64;
    let mut pts = Vec::with_capacity(4 * (w + h));
    let mut occ_px = vec![0u8; w * h];
    let mut occ_rows = vec![false; h];
    let mut n_occ = 0usize;
    for &i in edge {
        {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if inside(nx, ny) {
                    continue;
                }
                let mut occluded = nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64;
                let other = !occluded && others.is_some_and(|o| o[ny as usize * w + nx as usize] != 0);
                if other {
                    occluded = !in_front_of_other(&inside, (x, y), (dx, dy), (w, h), raw);
                } else if !occluded {
                    for k in 1..=look {
                        let (qx, qy) = (x + k * dx, y + k * dy);
                        if qx < 0 || qy < 0 || qx >= w as i64 || qy >= h as i64 || inside(qx, qy) {
                            break;
                        }
                        let z = raw[qy as usize * w + qx as usize];
                        if valid(z) {
                            occluded = (z as f64) < z_ref - OCCLUSION_MARGIN_MM;
                            break;
                        }
                    }
                }
                if occluded {
                    n_occ += 1;
                    occ_px[i] = 1;
                    occ_rows[i / w] = true;
                } else {
                    pts.push([x as f64 + 0.5 * dx as f64, y as f64 + 0.5 * dy as f64]);
                }
            }
        }
    }
    let total = pts.len() + n_occ;
    let share = if total > 0 { n_occ as f64 / total as f64 } else { 0.0 };
    if n_occ > 0 {
        drop_near_occluded(&mut pts, &occ_px, &occ_rows, w, h);
    }
    (pts, share)
}

/// Whether the fruit is in front of the other fruit beyond its contour pixel `(x, y)` in direction `d`:
/// the median valid raw depth of the 8 px outwards (until the region) lies more than
/// [`OCCLUSION_MARGIN_MM`] behind that of the 8 px inwards. The medians see past the flying pixels of a
/// depth edge; without depth on both sides, or with the two near, the other fruit is taken to occlude.
fn in_front_of_other(
    inside: &impl Fn(i64, i64) -> bool,
    (x, y): (i64, i64),
    (dx, dy): (i64, i64),
    (w, h): (usize, usize),
    raw: &[f32],
) -> bool {
    let side = |sign: i64, want_inside: bool| {
        let (mut zs, mut n) = ([0.0f64; 8], 0);
        // Outwards from the first pixel beyond the contour, inwards from the contour pixel itself.
        let first = (sign > 0) as i64;
        for k in first..first + 8 {
            let (qx, qy) = (x + sign * k * dx, y + sign * k * dy);
            if qx < 0 || qy < 0 || qx >= w as i64 || qy >= h as i64 || inside(qx, qy) != want_inside {
                break;
            }
            let z = raw[qy as usize * w + qx as usize];
            if valid(z) {
                zs[n] = z as f64;
                n += 1;
            }
        }
        crate::stats::median(&mut zs[..n])
    };
    match (side(1, false), side(-1, true)) {
        (Some(out), Some(inn)) => out > inn + OCCLUSION_MARGIN_MM,
        _ => false,
    }
}

/// Moves each silhouette point (a pixel edge's midpoint, crop px) along the edge's normal to the
/// middle of the edge in the map `m`, between the fruit's level (3-4 px inside) and the background's
/// (4-5 px outside), by at most [`EDGE_SHIFT_MAX_PX`]: a blurred or compressed edge spreads over a few
/// pixels, and the threshold that drew the region sits off its middle. A sharp edge stays where it is;
/// a contrast under [`EDGE_MIN_CONTRAST`] moves nothing.
pub(super) fn refine_to_edges(pts: &mut [[f64; 2]], mask: &[u8], m: &[u8], (w, h): (usize, usize)) {
    let at = |x: i64, y: i64| m[y.clamp(0, h as i64 - 1) as usize * w + x.clamp(0, w as i64 - 1) as usize] as f64;
    let inside =
        |x: i64, y: i64| x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && mask[y as usize * w + x as usize] != 0;
    for p in pts.iter_mut() {
        // The pixel inside and the step outwards: the coordinate with the half is across the edge.
        let horizontal = (p[0] - p[0].floor() - 0.5).abs() < 1e-9;
        let (a, b) = if horizontal {
            ((p[0] - 0.5) as i64, (p[0] + 0.5) as i64)
        } else {
            ((p[1] - 0.5) as i64, (p[1] + 0.5) as i64)
        };
        let (o, fixed) = if horizontal { (p[1].floor() as i64, 0) } else { (p[0].floor() as i64, 1) };
        let px = |t: i64| if fixed == 0 { (t, o) } else { (o, t) };
        let (i0, step) = if inside(px(a).0, px(a).1) { (a, b - a) } else { (b, a - b) };
        // v[j] is the map at k = j - 4 steps from the inside pixel (k = 0) outwards.
        let v: [f64; 10] = std::array::from_fn(|j| {
            let (x, y) = px(i0 + (j as i64 - 4) * step);
            at(x, y)
        });
        let (lvl_in, lvl_out) = (0.5 * (v[0] + v[1]), 0.5 * (v[8] + v[9]));
        if lvl_in - lvl_out < EDGE_MIN_CONTRAST {
            continue;
        }
        let level = 0.5 * (lvl_in + lvl_out);
        // The crossing of the middle level nearest the pixel edge (k = 0.5), linear between samples;
        // a sharp edge crosses between k = 0 and 1 and keeps its point where it is.
        let mut best: Option<f64> = None;
        for j in 1..8 {
            let (u, n) = (v[j], v[j + 1]);
            if u >= level && n < level {
                let pos = (j as f64 - 4.0) + (u - level) / (u - n);
                if best.is_none_or(|b| (pos - 0.5).abs() < (b - 0.5).abs()) {
                    best = Some(pos);
                }
            }
        }
        let Some(pos) = best else { continue };
        let s = (pos - 0.5).clamp(-EDGE_SHIFT_MAX_PX, EDGE_SHIFT_MAX_PX) * step as f64;
        if horizontal {
            p[0] += s;
        } else {
            p[1] += s;
        }
    }
}

/// Largest move of a silhouette point onto its edge's middle, px.
const EDGE_SHIFT_MAX_PX: f64 = 1.5;
/// Smallest step of the map across an edge for [`refine_to_edges`] to move its point (of 255).
const EDGE_MIN_CONTRAST: f64 = 16.0;

/// Leaves out silhouette points within `min(w, h) / 20` px (Chebyshev, at least 2) of an occluded contour
/// pixel (`occ_px`, with the rows that hold one in `occ_rows`): morphology rounded the corners there.
fn drop_near_occluded(pts: &mut Vec<[f64; 2]>, occ_px: &[u8], occ_rows: &[bool], w: usize, h: usize) {
    // Leave out silhouette points within r px (Chebyshev) of an occluded one: the occluded pixels
    // dilated along rows, then looked up along the column.
    let r = (w.min(h) / 20).max(2);
    let mut hd = vec![0u8; w * h];
    for y in 0..h {
        let row = &occ_px[y * w..(y + 1) * w];
        if !occ_rows[y] {
            continue;
        }
        let mut last: Option<usize> = None;
        // Forward: distance to the last occluded pixel on the left; backward: on the right.
        for x in 0..w {
            if row[x] != 0 {
                last = Some(x);
            }
            if last.is_some_and(|l| x - l <= r) {
                hd[y * w + x] = 1;
            }
        }
        last = None;
        for x in (0..w).rev() {
            if row[x] != 0 {
                last = Some(x);
            }
            if last.is_some_and(|l| l - x <= r) {
                hd[y * w + x] = 1;
            }
        }
    }
    pts.retain(|p| {
        let (x, y) =
            (p[0].round().clamp(0.0, (w - 1) as f64) as usize, p[1].round().clamp(0.0, (h - 1) as f64) as usize);
        (y.saturating_sub(r)..(y + r + 1).min(h)).all(|yy| hd[yy * w + x] == 0)
    });
}
