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
/// pixel of its component; other pixels get [`NO_LABEL`]. Kernels `uf_init`, `uf_merge`, `uf_compress`.
pub fn label_components(mask: &GrayImage, value: u8, conn: Connectivity) -> Vec<u32> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let m = mask.as_raw();
    // uf_init
    let mut parent: Vec<u32> = (0..w * h)
        .map(|i| if m[i] == value { i as u32 } else { NO_LABEL })
        .collect();
    // uf_merge: every pixel unites with its already-visited neighbours.
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if m[i] != value {
                continue;
            }
            if x > 0 && m[i - 1] == value {
                union(&mut parent, i as u32, (i - 1) as u32);
            }
            if y > 0 {
                let up = i - w;
                if m[up] == value {
                    union(&mut parent, i as u32, up as u32);
                }
                if conn == Connectivity::Eight {
                    if x > 0 && m[up - 1] == value {
                        union(&mut parent, i as u32, (up - 1) as u32);
                    }
                    if x + 1 < w && m[up + 1] == value {
                        union(&mut parent, i as u32, (up + 1) as u32);
                    }
                }
            }
        }
    }
    // uf_compress
    for i in 0..w * h {
        if parent[i] != NO_LABEL {
            parent[i] = find(&mut parent, i as u32);
        }
    }
    parent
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
