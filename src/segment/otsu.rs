//! 256-bin histogram and Otsu threshold: the CPU mirror of `shaders/histogram.wgsl`, and the
//! threshold selection that both paths share.
//!
//! The selection is OpenCV's `getThreshVal_Otsu_8u` step for step in f64 (bins where a class weight
//! is under `FLT_EPSILON` are skipped, ties keep the lowest t), so t equals
//! `cv2.threshold(.., THRESH_OTSU)`. WGSL has no portable f64, so the GPU path computes the histograms
//! in one dispatch and this function selects t from them; the threshold itself runs on the GPU again.

use image::GrayImage;

/// A 256-bin histogram of 8-bit values.
pub type Histogram = [u32; 256];

/// Histogram of `m`, counting only pixels where `mask` (same size, non-zero = in) is set, if given.
pub fn histogram(m: &GrayImage, mask: Option<&GrayImage>) -> Histogram {
    let mut h = [0u32; 256];
    match mask {
        None => {
            for &v in m.as_raw() {
                h[v as usize] += 1;
            }
        }
        Some(mask) => {
            for (&v, &k) in m.as_raw().iter().zip(mask.as_raw()) {
                if k != 0 {
                    h[v as usize] += 1;
                }
            }
        }
    }
    h
}

/// The Otsu threshold of a histogram; foreground is `value > t`. An empty histogram gives 0.
pub fn otsu_threshold(h: &Histogram) -> u8 {
    let total: u64 = h.iter().map(|&c| c as u64).sum();
    if total == 0 {
        return 0;
    }
    let scale = 1.0 / total as f64;
    let mut mu = 0.0f64;
    for (i, &c) in h.iter().enumerate() {
        mu += i as f64 * c as f64;
    }
    mu *= scale;
    let (mut mu1, mut q1) = (0.0f64, 0.0f64);
    let (mut max_sigma, mut max_val) = (0.0f64, 0usize);
    let eps = f32::EPSILON as f64;
    for (i, &c) in h.iter().enumerate() {
        let p_i = c as f64 * scale;
        mu1 *= q1;
        q1 += p_i;
        let q2 = 1.0 - q1;
        if q1.min(q2) < eps || q1.max(q2) > 1.0 - eps {
            continue;
        }
        mu1 = (mu1 + i as f64 * p_i) / q1;
        let mu2 = (mu - q1 * mu1) / q2;
        let sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2);
        if sigma > max_sigma {
            max_sigma = sigma;
            max_val = i;
        }
    }
    max_val as u8
}

/// Binary mask (0/255) of `m > t`, the CPU mirror of `shaders/threshold.wgsl`.
pub fn threshold(m: &GrayImage, t: u8) -> GrayImage {
    let mut out = m.clone();
    threshold_mut(&mut out, t);
    out
}

/// In-place form of [`threshold`].
pub fn threshold_mut(m: &mut GrayImage, t: u8) {
    for v in m.iter_mut() {
        *v = if *v > t { 255 } else { 0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_levels() {
        let mut h = [0u32; 256];
        h[10] = 100;
        h[200] = 50;
        let t = otsu_threshold(&h);
        assert!((10..200).contains(&t), "t = {t}");
    }

    #[test]
    fn empty_and_uniform() {
        assert_eq!(otsu_threshold(&[0; 256]), 0);
        let mut h = [0u32; 256];
        h[77] = 1000;
        assert_eq!(otsu_threshold(&h), 0);
    }
}
