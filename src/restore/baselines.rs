//! Baselines behind the same API as kriging, to compare with and to fall back on: nearest valid
//! pixel, inverse-distance weighting, and the three hole-filling modes of the RealSense SDK
//! (`rs2::hole_filling_filter`).
//!
//! The RealSense modes work on the crop as an image in which every pixel that is not in I_V is a
//! hole (0), in raster order and in place, as librealsense does:
//! - `fill_from_left`: every row from its second pixel, a hole takes its left neighbour's value
//!   (so values propagate rightwards).
//! - `farest_from_around`: rows 1..h−1 (not the first or last), columns 1..w: a hole takes the
//!   largest of its upper, upper-left, left, lower-left and lower neighbours (holes count as 0).
//! - `nearest_from_around`: the same neighbours, starting from the upper one and replaced by any
//!   smaller non-hole one; so, as in librealsense, a hole whose upper neighbour is a hole stays one.
//!
//! Targets still holes after the filter are left missing (flag `NO_NEIGHBOURS`).

use super::knn::Neighbours;
use super::kriging::{ESTIMATED, LocalOptions, NO_NEIGHBOURS};
use super::{Method, Prepared};

/// Estimates (value mm, variance = NaN, flags) of every target of `p` by `method` (not kriging).
pub(crate) fn run(p: &Prepared, method: Method, local: &LocalOptions, idw_power: f64) -> Vec<(f64, f64, u8)> {
    match method {
        Method::Nearest => knn_based(p, &LocalOptions { k: 1, ..*local }, |nb, z| z[nb.idx[0] as usize]),
        Method::Idw => knn_based(p, local, |nb, z| idw(nb, z, idw_power)),
        Method::FillFromLeft | Method::FarestFromAround | Method::NearestFromAround => {
            let (w, h) = (p.width as usize, p.height as usize);
            let mut img = vec![0.0f64; w * h];
            for (&i, &z) in p.data_px.iter().zip(&p.data_z) {
                img[i as usize] = z;
            }
            match method {
                Method::FillFromLeft => fill_from_left(&mut img, w, h),
                Method::FarestFromAround => farest_from_around(&mut img, w, h),
                _ => nearest_from_around(&mut img, w, h),
            }
            p.targets
                .iter()
                .map(|&t| {
                    let v = img[t as usize];
                    if v != 0.0 { (v, f64::NAN, ESTIMATED) } else { (f64::NAN, f64::NAN, NO_NEIGHBOURS) }
                })
                .collect()
        }
        Method::Kriging => unreachable!("kriging is not a baseline"),
    }
}

fn knn_based(p: &Prepared, local: &LocalOptions, f: impl Fn(&Neighbours, &[f64]) -> f64) -> Vec<(f64, f64, u8)> {
    let (mut nb, mut hint) = (Neighbours::default(), super::ScanHint::default());
    p.targets
        .iter()
        .map(|&t| {
            p.knn_target_after(t, local.k, local.radius_px, &mut nb, &mut hint);
            if nb.len == 0 { (f64::NAN, f64::NAN, NO_NEIGHBOURS) } else { (f(&nb, &p.data_z), f64::NAN, ESTIMATED) }
        })
        .collect()
}

/// Inverse-distance weighting with weights d^−power (a coincident point takes all the weight).
fn idw(nb: &Neighbours, z: &[f64], power: f64) -> f64 {
    let (mut sw, mut sz) = (0.0, 0.0);
    for j in 0..nb.len {
        let d2 = nb.d2[j];
        if d2 == 0.0 {
            return z[nb.idx[j] as usize];
        }
        let w = d2.powf(-0.5 * power);
        sw += w;
        sz += w * z[nb.idx[j] as usize];
    }
    sz / sw
}

/// RealSense `fill_from_left`, in place (0 = hole).
pub fn fill_from_left(img: &mut [f64], w: usize, h: usize) {
    for y in 0..h {
        let row = &mut img[y * w..(y + 1) * w];
        for x in 1..w {
            if row[x] == 0.0 {
                row[x] = row[x - 1];
            }
        }
    }
}

/// RealSense `farest_from_around`, in place (0 = hole).
pub fn farest_from_around(img: &mut [f64], w: usize, h: usize) {
    for y in 1..h.saturating_sub(1) {
        for x in 1..w {
            let p = y * w + x;
            if img[p] == 0.0 {
                let mut t = img[p - w];
                for q in [p - w - 1, p - 1, p + w - 1, p + w] {
                    if img[q] > t {
                        t = img[q];
                    }
                }
                img[p] = t;
            }
        }
    }
}

/// RealSense `nearest_from_around`, in place (0 = hole).
pub fn nearest_from_around(img: &mut [f64], w: usize, h: usize) {
    for y in 1..h.saturating_sub(1) {
        for x in 1..w {
            let p = y * w + x;
            if img[p] == 0.0 {
                let mut t = img[p - w];
                for q in [p - w - 1, p - 1, p + w - 1, p + w] {
                    if img[q] != 0.0 && img[q] < t {
                        t = img[q];
                    }
                }
                img[p] = t;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realsense_modes_on_a_small_image() {
        // 4x3, holes (0) in the middle row.
        let base = [5.0, 6.0, 7.0, 8.0, 0.0, 0.0, 0.0, 0.0, 1.0, 9.0, 2.0, 3.0];
        let mut a = base;
        fill_from_left(&mut a, 4, 3);
        assert_eq!(&a[4..8], &[0.0, 0.0, 0.0, 0.0]); // first pixel of the row is a hole: nothing to its left
        let mut b = base;
        farest_from_around(&mut b, 4, 3);
        // x=1: max(up 6, up-left 5, left 0, down-left 1, down 9) = 9; x=2: max(7, 6, 9, 9, 2) = 9; x=3: max(8,7,9,2,3)=9
        assert_eq!(&b[4..8], &[0.0, 9.0, 9.0, 9.0]);
        let mut c = base;
        nearest_from_around(&mut c, 4, 3);
        // x=1: start 6, smaller non-holes: 5, 1 -> 1; x=2: start 7, candidates 6, 1(left), 9, 2 -> 1; x=3: 8,7,1,2,3 -> 1
        assert_eq!(&c[4..8], &[0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn nearest_from_around_needs_the_upper_neighbour() {
        let mut c = [0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 4.0, 4.0, 4.0];
        nearest_from_around(&mut c, 3, 3);
        assert_eq!(c[4], 0.0);
        let mut f = [0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 4.0, 4.0, 4.0];
        farest_from_around(&mut f, 3, 3);
        assert_eq!(f[4], 4.0);
    }
}
