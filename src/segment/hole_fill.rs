//! Hole filling, the CPU mirror of `shaders/hole_fill.wgsl`: background pixels that are not
//! 4-connected to the crop border become foreground (MATLAB `imfill(bw, 'holes')`).

use super::components::{Connectivity, label_components};
use image::GrayImage;

/// Fills the holes of a 0/255 mask.
pub fn hole_fill(mask: &GrayImage) -> GrayImage {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let labels = label_components(mask, 0, Connectivity::Four);
    // mark_border: the background components that touch the border.
    let mut border = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                let l = labels[y * w + x];
                if l != super::components::NO_LABEL {
                    border[l as usize] = true;
                }
            }
        }
    }
    // fill
    let mut out = mask.clone();
    for (o, &l) in out.as_mut().iter_mut().zip(&labels) {
        if l != super::components::NO_LABEL && !border[l as usize] {
            *o = 255;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_is_filled_diagonal_gap_is_a_hole() {
        // A ring whose wall has a diagonal gap: 4-connectivity does not leak through it.
        let rows = ["00000", "01110", "01010", "00110", "00000"];
        let mut m = GrayImage::new(5, 5);
        for (y, r) in rows.iter().enumerate() {
            for (x, c) in r.chars().enumerate() {
                m.put_pixel(x as u32, y as u32, image::Luma([if c == '1' { 255 } else { 0 }]));
            }
        }
        let f = hole_fill(&m);
        assert_eq!(f.get_pixel(2, 2)[0], 255);
        assert_eq!(f.get_pixel(1, 3)[0], 0);
    }
}
