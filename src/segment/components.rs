//! Connected components by union-find, the CPU mirror of `shaders/components.wgsl`, and the main
//! region I_O (the largest 8-connected component; ties go to the component met first in raster order).
//!
//! Both paths link the larger root under the smaller one, so a component's root is its first pixel
//! in raster order: labels, and hence the tie rule, are the same on both paths.

use image::GrayImage;

/// Marker of a pixel that takes no part in the labelling.
pub const NO_LABEL: u32 = u32::MAX;

/// Neighbourhood of the labelling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Connectivity {
    /// Left, right, up, down.
    Four,
    /// The four plus the diagonals.
    Eight,
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize]; // path halving
        x = p;
    }
    x
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Labels the pixels whose value equals `value` (0 or 255): each gets the raster index of the first
/// pixel of its component; other pixels get [`NO_LABEL`]. Kernels `uf_rows`, `uf_merge`, `uf_compress`.
///
/// The shader unites pixels; this mirror unites runs of equal pixels (one union-find node per run,
/// in raster order), which gives the same roots and labels at a fraction of the cost.
pub fn label_components(mask: &GrayImage, value: u8, conn: Connectivity) -> Vec<u32> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let m = mask.as_raw();
    // uf_rows: runs [x0, x1) of row y, in raster order.
    let mut runs: Vec<(u32, u32, u32)> = Vec::new();
    let mut row_start = Vec::with_capacity(h + 1);
    for y in 0..h {
        row_start.push(runs.len());
        let row = &m[y * w..(y + 1) * w];
        let mut x = 0;
        while x < w {
            if row[x] != value {
                x += 1;
                continue;
            }
            let x0 = x;
            while x < w && row[x] == value {
                x += 1;
            }
            runs.push((y as u32, x0 as u32, x as u32));
        }
    }
    row_start.push(runs.len());
    let mut parent: Vec<u32> = (0..runs.len() as u32).collect();
    // uf_merge: runs that touch a run of the row above (diagonally too for 8-connectivity).
    let reach = if conn == Connectivity::Eight { 1 } else { 0 };
    for y in 1..h {
        let (above, here) = (row_start[y - 1]..row_start[y], row_start[y]..row_start[y + 1]);
        let mut j = above.start;
        for i in here {
            let (_, a0, a1) = runs[i];
            while j < above.end && runs[j].2 + reach <= a0 {
                j += 1;
            }
            let mut k = j;
            while k < above.end && runs[k].1 < a1 + reach {
                union(&mut parent, i as u32, k as u32);
                k += 1;
            }
        }
    }
    // uf_compress: every pixel gets its root run's first pixel.
    let mut labels = vec![NO_LABEL; w * h];
    for i in 0..runs.len() {
        let root = find(&mut parent, i as u32) as usize;
        let (ry, rx0, _) = runs[root];
        let label = ry * w as u32 + rx0;
        let (y, x0, x1) = runs[i];
        labels[y as usize * w + x0 as usize..y as usize * w + x1 as usize].fill(label);
    }
    labels
}

/// The main region I_O: the largest 8-connected foreground component (ties: first in raster order),
/// or all the foreground when `keep_all`. Kernels `count_area`, `box_max`, `box_best`, `select`.
pub fn main_region(mask: &GrayImage, keep_all: bool) -> GrayImage {
    if keep_all {
        return mask.clone();
    }
    let labels = label_components(mask, 255, Connectivity::Eight);
    let mut area = vec![0u32; labels.len()];
    for &l in &labels {
        if l != NO_LABEL {
            area[l as usize] += 1;
        }
    }
    let max = area.iter().copied().max().unwrap_or(0);
    let mut out = GrayImage::new(mask.width(), mask.height());
    if max == 0 {
        return out;
    }
    let best = area.iter().position(|&a| a == max).unwrap_or(0) as u32;
    for (o, &l) in out.as_mut().iter_mut().zip(&labels) {
        *o = if l == best { 255 } else { 0 };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diagonal_joins_in_eight_only() {
        let mut m = GrayImage::new(3, 3);
        m.put_pixel(0, 0, image::Luma([255]));
        m.put_pixel(1, 1, image::Luma([255]));
        let l8 = label_components(&m, 255, Connectivity::Eight);
        assert_eq!(l8[4], 0);
        let l4 = label_components(&m, 255, Connectivity::Four);
        assert_eq!(l4[4], 4);
    }

    /// Pixel-level union-find, as the shader does it: the slow, obviously correct reference.
    fn reference(mask: &GrayImage, value: u8, conn: Connectivity) -> Vec<u32> {
        let (w, h) = (mask.width() as usize, mask.height() as usize);
        let m = mask.as_raw();
        let mut parent: Vec<u32> = (0..(w * h) as u32).collect();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if m[i] != value {
                    continue;
                }
                let mut nb = vec![];
                if x > 0 {
                    nb.push(i - 1);
                }
                if y > 0 {
                    nb.push(i - w);
                    if conn == Connectivity::Eight && x > 0 {
                        nb.push(i - w - 1);
                    }
                    if conn == Connectivity::Eight && x + 1 < w {
                        nb.push(i - w + 1);
                    }
                }
                for q in nb {
                    if m[q] == value {
                        union(&mut parent, i as u32, q as u32);
                    }
                }
            }
        }
        (0..w * h).map(|i| if m[i] == value { find(&mut parent, i as u32) } else { NO_LABEL }).collect()
    }

    #[test]
    fn runs_equal_pixel_union_find() {
        let mut seed = 99u64;
        for &(w, h) in &[(1u32, 1u32), (2, 3), (37, 23), (64, 64)] {
            for density in [10u64, 50, 70, 95] {
                let mut m = GrayImage::new(w, h);
                for p in m.iter_mut() {
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    *p = if (seed >> 33) % 100 < density { 255 } else { 0 };
                }
                for value in [0u8, 255] {
                    for conn in [Connectivity::Four, Connectivity::Eight] {
                        assert_eq!(
                            label_components(&m, value, conn),
                            reference(&m, value, conn),
                            "{w}x{h} {density} {value} {conn:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn tie_goes_to_first() {
        let mut m = GrayImage::new(5, 1);
        for x in [0, 1, 3, 4] {
            m.put_pixel(x, 0, image::Luma([255]));
        }
        let r = main_region(&m, false);
        assert_eq!(r.as_raw(), &vec![255, 255, 0, 0, 0]);
    }
}
