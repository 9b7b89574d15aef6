//! Convex hull of I_O's pixel centres and the hull mask I_C, the CPU mirror of
//! `shaders/convex_hull.wgsl`. Integer arithmetic throughout, so both paths are exact and equal.
//!
//! Kernels: `row_extremes` (per row, the leftmost and rightmost region pixel), `hull_chain` (per box,
//! Andrew's monotone chain over those points in (y, x) order; collinear points are dropped) and
//! `hull_rows` (per row, the exact interval inside or on the hull) and `hull_mask` (per pixel).

use image::GrayImage;

/// Per row, the leftmost and rightmost foreground column, or `None` for an empty row.
pub fn row_extremes(mask: &GrayImage) -> Vec<Option<(i32, i32)>> {
    let w = mask.width() as usize;
    mask.as_raw()
        .chunks_exact(w.max(1))
        .map(|row| {
            let l = row.iter().position(|&v| v != 0)?;
            let r = row.iter().rposition(|&v| v != 0)?;
            Some((l as i32, r as i32))
        })
        .collect()
}

#[inline]
fn cross(o: (i32, i32), a: (i32, i32), b: (i32, i32)) -> i64 {
    (a.0 - o.0) as i64 * (b.1 - o.1) as i64 - (a.1 - o.1) as i64 * (b.0 - o.0) as i64
}

/// Hull vertices `(x, y)` of the region's pixel centres (crop coordinates), in the order the
/// monotone chain gives them (first the chain from the top row down, then back up); no collinear
/// vertices. One pixel gives one vertex, a straight run two, an empty mask none.
pub fn hull_chain(extremes: &[Option<(i32, i32)>]) -> Vec<(i32, i32)> {
    let mut pts = Vec::with_capacity(extremes.len() * 2);
    for (y, e) in extremes.iter().enumerate() {
        if let Some((l, r)) = *e {
            pts.push((l, y as i32));
            if r != l {
                pts.push((r, y as i32));
            }
        }
    }
    if pts.len() <= 1 {
        return pts;
    }
    let mut hull: Vec<(i32, i32)> = Vec::with_capacity(pts.len() + 1);
    for &p in &pts {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
    hull
}

/// Whether the pixel centre `p` is inside or on the hull `v` (as [`hull_chain`] returns it).
#[inline]
pub fn inside_hull(v: &[(i32, i32)], p: (i32, i32)) -> bool {
    match v.len() {
        0 => false,
        1 => p == v[0],
        2 => {
            let (a, b) = (v[0], v[1]);
            cross(a, b, p) == 0
                && (p.0 - a.0) as i64 * (b.0 - a.0) as i64 + (p.1 - a.1) as i64 * (b.1 - a.1) as i64 >= 0
                && (p.0 - b.0) as i64 * (a.0 - b.0) as i64 + (p.1 - b.1) as i64 * (a.1 - b.1) as i64 >= 0
        }
        n => (0..n).all(|i| cross(v[i], v[(i + 1) % n], p) >= 0),
    }
}

fn div_floor(a: i64, b: i64) -> i64 {
    let q = a / b;
    if (a % b != 0) && ((a < 0) != (b < 0)) { q - 1 } else { q }
}

fn div_ceil(a: i64, b: i64) -> i64 {
    -div_floor(-a, b)
}

/// Kernel `hull_rows`: the exact interval `[lo, hi]` of pixel centres of row `y` inside or on the
/// hull, for a crop `width` px wide (`lo > hi`: none). Equals [`inside_hull`] on every pixel.
pub fn hull_row(v: &[(i32, i32)], y: i32, width: u32) -> (i32, i32) {
    let (mut lo, mut hi) = (0i64, width as i64 - 1);
    let y = y as i64;
    match v.len() {
        0 => return (0, -1),
        1 => {
            return if v[0].1 as i64 == y { (v[0].0, v[0].0) } else { (0, -1) };
        }
        2 => {
            let (a, c) = (v[0], v[1]);
            if a.1 == c.1 {
                return if y == a.1 as i64 { (a.0.min(c.0), a.0.max(c.0)) } else { (0, -1) };
            }
            if y < a.1.min(c.1) as i64 || y > a.1.max(c.1) as i64 {
                return (0, -1);
            }
            // The lattice point of the segment on row y, if any.
            let num = (c.0 - a.0) as i64 * (y - a.1 as i64);
            let den = (c.1 - a.1) as i64;
            return if num % den == 0 {
                let x = (a.0 as i64 + num / den) as i32;
                (x, x)
            } else {
                (0, -1)
            };
        }
        _ => {}
    }
    let n = v.len();
    for i in 0..n {
        let (a, b) = (v[i], v[(i + 1) % n]);
        // cross(a, b, (x, y)) = ca * x + cc >= 0
        let ca = -((b.1 - a.1) as i64);
        let cc = (b.0 - a.0) as i64 * (y - a.1 as i64) + (b.1 - a.1) as i64 * a.0 as i64;
        if ca == 0 {
            if cc < 0 {
                hi = -1;
            }
        } else if ca > 0 {
            lo = lo.max(div_ceil(-cc, ca));
        } else {
            hi = hi.min(div_floor(cc, -ca));
        }
    }
    (lo as i32, hi as i32)
}

/// The hull mask I_C (0/255) of a `width` x `height` crop: a pixel is set when its centre is inside
/// or on the hull. Kernels `hull_rows` then `hull_mask`: O(height x vertices + pixels).
pub fn hull_mask(v: &[(i32, i32)], width: u32, height: u32) -> GrayImage {
    let mut out = GrayImage::new(width, height);
    let w = width as usize;
    let buf = out.as_mut();
    for y in 0..height as usize {
        let (lo, hi) = hull_row(v, y as i32, width);
        let (lo, hi) = (lo.max(0), hi.min(width as i32 - 1));
        if lo <= hi {
            buf[y * w + lo as usize..=y * w + hi as usize].fill(255);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> u32 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 33) as u32
    }

    #[test]
    fn mask_equals_pointwise_test_and_contains_region() {
        let mut seed = 7u64;
        for &(w, h) in &[(1u32, 1u32), (2, 3), (37, 23), (50, 50)] {
            for density in [0u32, 1, 5, 50] {
                let mut m = GrayImage::new(w, h);
                for p in m.iter_mut() {
                    *p = if lcg(&mut seed) % 100 < density { 255 } else { 0 };
                }
                let v = hull_chain(&row_extremes(&m));
                let hm = hull_mask(&v, w, h);
                for y in 0..h {
                    for x in 0..w {
                        let inside = inside_hull(&v, (x as i32, y as i32));
                        assert_eq!(hm.get_pixel(x, y)[0] != 0, inside, "{w}x{h} d{density} ({x},{y}) hull {v:?}");
                        if m.get_pixel(x, y)[0] != 0 {
                            assert!(inside, "region pixel outside its hull");
                        }
                    }
                }
                for i in 0..v.len() {
                    assert_ne!(v[i], v[(i + 1) % v.len()], "repeated vertex");
                }
            }
        }
    }

    #[test]
    fn square() {
        let mut m = GrayImage::new(6, 6);
        for y in 1..4 {
            for x in 2..5 {
                m.put_pixel(x, y, image::Luma([255]));
            }
        }
        let v = hull_chain(&row_extremes(&m));
        assert_eq!(v.len(), 4);
        assert_eq!(hull_mask(&v, 6, 6), m);
    }
}
