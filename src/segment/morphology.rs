//! Binary morphology (erode, dilate, open, close), the CPU mirror of `shaders/morphology.wgsl`.
//!
//! Structuring elements are shaped exactly as `cv2.getStructuringElement` and stored as one span
//! `[j1, j2)` of columns per row, which describes RECT, CROSS and ELLIPSE alike. The border never
//! changes the result (OpenCV's default): pixels outside the crop count as foreground for erosion and
//! as background for dilation. Both paths work on bit rows: here 64 columns a word, a run-length
//! table per element span length and one shifted AND per element row; the shader (32 columns a
//! word) ORs each element row's span of blocking pixels by doubling within a 64-bit window. A pass
//! costs O(width x height x element height / word).

use crate::error::{Error, Result};
use image::GrayImage;
use serde::{Deserialize, Serialize};

/// Shape of a structuring element (OpenCV `MORPH_RECT`, `MORPH_CROSS`, `MORPH_ELLIPSE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ElementShape {
    /// All ones.
    Rect,
    /// The anchor row and column.
    Cross,
    /// The ellipse inscribed in the rectangle.
    Ellipse,
}

/// A morphological operation (OpenCV `MORPH_ERODE`, `MORPH_DILATE`, `MORPH_OPEN`, `MORPH_CLOSE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum MorphOp {
    /// Minimum over the element.
    Erode,
    /// Maximum over the element.
    Dilate,
    /// Erode then dilate (each `iterations` times).
    Open,
    /// Dilate then erode (each `iterations` times).
    Close,
}

/// A structuring element of odd width and height, anchored at its centre.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Element {
    /// Width in pixels (odd).
    pub width: u32,
    /// Height in pixels (odd).
    pub height: u32,
    /// Per row, the columns `[j1, j2)` that are set, relative to the element's left edge.
    pub rows: Vec<(i32, i32)>,
}

impl Element {
    /// The element of `cv2.getStructuringElement(shape, (width, height))`; sizes must be odd.
    pub fn new(shape: ElementShape, width: u32, height: u32) -> Result<Self> {
        if width == 0
            || height == 0
            || width.is_multiple_of(2)
            || height.is_multiple_of(2)
            || width > 4095
            || height > 4095
        {
            return Err(Error::invalid(format!(
                "structuring element {width}x{height}: sizes must be odd and in 1..=4095"
            )));
        }
        let (w, h) = (width as i32, height as i32);
        let (r, c) = (h / 2, w / 2);
        let inv_r2 = if r > 0 { 1.0 / (r as f64 * r as f64) } else { 0.0 };
        let rows = (0..h)
            .map(|i| match shape {
                ElementShape::Rect => (0, w),
                ElementShape::Cross => {
                    if i == r {
                        (0, w)
                    } else {
                        (c, c + 1)
                    }
                }
                ElementShape::Ellipse => {
                    let dy = i - r;
                    if dy.abs() <= r {
                        // OpenCV: dx = saturate_cast<int>(c * sqrt((r*r - dy*dy) * inv_r2)), round half even.
                        let dx = (c as f64 * (((r * r - dy * dy) as f64) * inv_r2).sqrt()).round_ties_even() as i32;
                        ((c - dx).max(0), (c + dx + 1).min(w))
                    } else {
                        (0, 0)
                    }
                }
            })
            .collect();
        Ok(Element { width, height, rows })
    }

    /// The element as a 0/1 matrix (row-major), for display and tests.
    pub fn to_matrix(&self) -> Vec<u8> {
        let mut m = vec![0u8; (self.width * self.height) as usize];
        for (i, &(a, b)) in self.rows.iter().enumerate() {
            for j in a..b {
                m[i * self.width as usize + j as usize] = 1;
            }
        }
        m
    }
}

/// One elementary pass: erosion (`dilate = false`) or dilation of a 0/255 mask.
pub fn morph_pass(src: &GrayImage, el: &Element, dilate: bool) -> GrayImage {
    morph_sequence(src, &[(el, dilate)])
}

/// Bit rows padded on both sides with non-blocking bits: bit `x` of a row is stored at `x + 64 * pad`.
struct BitRows {
    words: usize,
    bits: Vec<u64>,
}

impl BitRows {
    fn row(&self, y: usize) -> &[u64] {
        &self.bits[y * self.words..(y + 1) * self.words]
    }
}

/// 64 bits of `src` starting at bit `p` (bits outside `src` read as 1: they never block).
#[inline]
fn bits_at(src: &[u64], p: i64) -> u64 {
    let (q, r) = (p.div_euclid(64), p.rem_euclid(64) as u32);
    let word = |i: i64| {
        if i >= 0 && (i as usize) < src.len() { src[i as usize] } else { u64::MAX }
    };
    if r == 0 { word(q) } else { (word(q) >> r) | (word(q + 1) << (64 - r)) }
}

/// `acc[k] &= src` shifted so that bit x of the result is bit `x + s` of `src`.
#[inline]
fn and_shifted(acc: &mut [u64], src: &[u64], s: i64) {
    if s == 0 {
        for (a, b) in acc.iter_mut().zip(src) {
            *a &= b;
        }
        return;
    }
    for (k, a) in acc.iter_mut().enumerate() {
        *a &= bits_at(src, k as i64 * 64 + s);
    }
}

/// Elementary passes in sequence (`true` = dilation) on a 0/255 mask.
///
/// Bit-parallel (64 columns a word): `runs` gives, per element span length L, the positions where L
/// non-blocking pixels start (run length >= L); `apply` ANDs one shifted run row per element row.
/// Between passes the mask stays in bits (as in the shader): the next pass's non-blocking pixels
/// are the result or its complement.
pub fn morph_sequence(src: &GrayImage, passes: &[(&Element, bool)]) -> GrayImage {
    let (w, h) = (src.width() as usize, src.height() as usize);
    if w == 0 || h == 0 || passes.is_empty() {
        return src.clone();
    }
    let cmax = passes.iter().map(|(e, _)| (e.width / 2) as usize).max().unwrap_or(0);
    let pad = cmax.div_ceil(64) + 1;
    let words = w.div_ceil(64) + 2 * pad;
    let pad_mask = |row: &mut [u64]| {
        // Columns outside the crop never block.
        for v in &mut row[..pad] {
            *v = u64::MAX;
        }
        let (first, last) = (pad * 64 + w, words * 64);
        for b in first..last.min((pad + w.div_ceil(64)) * 64) {
            row[b / 64] |= 1u64 << (b % 64);
        }
        for v in &mut row[pad + w.div_ceil(64)..] {
            *v = u64::MAX;
        }
    };
    // The first pass's non-blocking pixels: foreground for erosion, background for dilation.
    let s = src.as_raw();
    let mut free = BitRows { words, bits: vec![0u64; words * h] };
    let first_dilate = passes[0].1;
    for y in 0..h {
        let row = &mut free.bits[y * words..(y + 1) * words];
        for (k, chunk) in s[y * w..(y + 1) * w].chunks(64).enumerate() {
            let mut word = 0u64;
            for (i, &v) in chunk.iter().enumerate() {
                word |= (((v != 0) != first_dilate) as u64) << i;
            }
            row[pad + k] = word;
        }
        pad_mask(row);
    }
    let mut acc = BitRows { words, bits: vec![0u64; words * h] };
    for (pi, &(el, dilate)) in passes.iter().enumerate() {
        morph_apply(&free, &mut acc, h, el);
        // Next pass: same kind keeps `acc` as its non-blocking set, the other kind its complement.
        let flip = passes.get(pi + 1).map(|&(_, d)| d != dilate);
        if let Some(flip) = flip {
            std::mem::swap(&mut free, &mut acc);
            for y in 0..h {
                let row = &mut free.bits[y * words..(y + 1) * words];
                if flip {
                    for v in row.iter_mut() {
                        *v = !*v;
                    }
                }
                pad_mask(row);
            }
        }
    }
    // After an erosion the free set is the foreground; after a dilation, the background.
    let last_dilate = passes[passes.len() - 1].1;
    let mut out = GrayImage::new(w as u32, h as u32);
    let d = out.as_mut();
    for y in 0..h {
        let row = acc.row(y);
        for (k, chunk) in d[y * w..(y + 1) * w].chunks_mut(64).enumerate() {
            let word = row[pad + k];
            for (i, o) in chunk.iter_mut().enumerate() {
                *o = if ((word >> i) & 1 == 1) != last_dilate { 255 } else { 0 };
            }
        }
    }
    out
}

/// One pass: `acc` gets, per pixel, whether every element span placed there holds only
/// non-blocking pixels.
fn morph_apply(free: &BitRows, acc: &mut BitRows, h: usize, el: &Element) {
    let (r, c) = ((el.height / 2) as i64, (el.width / 2) as i64);
    let mut lengths: Vec<usize> = el.rows.iter().filter(|(a, b)| b > a).map(|(a, b)| (b - a) as usize).collect();
    lengths.sort_unstable();
    lengths.dedup();
    let runs: Vec<BitRows> = lengths.iter().map(|&l| morph_runs(free, h, l)).collect();
    let words = free.words;
    for y in 0..h as i64 {
        let out = &mut acc.bits[y as usize * words..(y as usize + 1) * words];
        out.fill(u64::MAX);
        for (i, &(j1, j2)) in el.rows.iter().enumerate() {
            let yy = y + i as i64 - r;
            if yy < 0 || yy >= h as i64 || j1 >= j2 {
                continue;
            }
            let li = lengths.binary_search(&((j2 - j1) as usize)).unwrap_or(0);
            and_shifted(out, runs[li].row(yy as usize), j1 as i64 - c);
        }
    }
}

/// Kernel `runs`: bit x set where the `len` pixels from x on are all non-blocking (run length >= len).
fn morph_runs(free: &BitRows, h: usize, len: usize) -> BitRows {
    let words = free.words;
    let mut out = BitRows { words, bits: free.bits.clone() };
    let mut tmp = vec![0u64; words];
    // Doubling: R_2p = R_p & (R_p >> p), then R_len = R_p & (R_p >> (len - p)) for the largest p <= len.
    let mut p = 1usize;
    let mut shifts = Vec::new();
    while p * 2 <= len {
        shifts.push(p);
        p *= 2;
    }
    if len > p {
        shifts.push(len - p);
    }
    for y in 0..h {
        let row = &mut out.bits[y * words..(y + 1) * words];
        for &sh in &shifts {
            tmp.copy_from_slice(row);
            and_shifted(row, &tmp, sh as i64);
        }
    }
    out
}

/// `cv2.morphologyEx(mask, op, element, iterations=iterations)` on a 0/255 mask.
pub fn morphology_ex(src: &GrayImage, op: MorphOp, el: &Element, iterations: u32) -> GrayImage {
    let passes: Vec<(&Element, bool)> = morph_passes(op, iterations).into_iter().map(|d| (el, d)).collect();
    morph_sequence(src, &passes)
}

/// The elementary passes of `op` (true = dilation), shared by the CPU and GPU paths.
pub fn morph_passes(op: MorphOp, iterations: u32) -> Vec<bool> {
    let n = iterations as usize;
    match op {
        MorphOp::Erode => vec![false; n],
        MorphOp::Dilate => vec![true; n],
        MorphOp::Open => [vec![false; n], vec![true; n]].concat(),
        MorphOp::Close => [vec![true; n], vec![false; n]].concat(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Slow, obviously correct erosion/dilation with the element as a matrix.
    fn reference(src: &GrayImage, el: &Element, dilate: bool) -> GrayImage {
        let m = el.to_matrix();
        let (r, c) = ((el.height / 2) as i32, (el.width / 2) as i32);
        let mut out = GrayImage::new(src.width(), src.height());
        for y in 0..src.height() as i32 {
            for x in 0..src.width() as i32 {
                let mut v = if dilate { 0u8 } else { 255u8 };
                for i in 0..el.height as i32 {
                    for j in 0..el.width as i32 {
                        if m[(i * el.width as i32 + j) as usize] == 0 {
                            continue;
                        }
                        let (xx, yy) = (x + j - c, y + i - r);
                        if xx < 0 || yy < 0 || xx >= src.width() as i32 || yy >= src.height() as i32 {
                            continue;
                        }
                        let p = src.get_pixel(xx as u32, yy as u32)[0];
                        v = if dilate { v.max(p) } else { v.min(p) };
                    }
                }
                out.put_pixel(x as u32, y as u32, image::Luma([v]));
            }
        }
        out
    }

    #[test]
    fn passes_match_reference() {
        let mut seed = 12345u64;
        for &(w, h) in &[(1u32, 1u32), (2, 3), (37, 23), (64, 5)] {
            let mut img = GrayImage::new(w, h);
            for p in img.iter_mut() {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                *p = if (seed >> 33).is_multiple_of(3) { 0 } else { 255 };
            }
            for shape in [ElementShape::Rect, ElementShape::Cross, ElementShape::Ellipse] {
                for &(kw, kh) in &[(1u32, 1u32), (3, 3), (5, 3), (7, 9), (11, 11)] {
                    let el = Element::new(shape, kw, kh).unwrap();
                    for dilate in [false, true] {
                        assert_eq!(
                            morph_pass(&img, &el, dilate),
                            reference(&img, &el, dilate),
                            "{w}x{h} {shape:?} {kw}x{kh} {dilate}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn ellipse_5_matches_opencv() {
        // cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        let e = Element::new(ElementShape::Ellipse, 5, 5).unwrap();
        assert_eq!(e.to_matrix(), vec![0, 0, 1, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 1, 0, 0]);
        assert!(Element::new(ElementShape::Rect, 4, 3).is_err());
    }
}
