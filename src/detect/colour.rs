//! The model-free detector: the Cr-Cb map and Otsu over the whole frame, 8-connected components, size and shape filters, one box per component. A baseline, and a way to
//! run the chain without a model.

use super::Detection;
use crate::RgbRef;
use crate::error::Result;
use crate::segment::crcb::crcb_from_rgb;
use crate::segment::otsu::{histogram, otsu_threshold, threshold};
use image::{GrayImage, RgbImage};

/// How the frame is shrunk before the colour map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Shrink {
    /// To exactly `max_side_px` with a Triangle filter: the same pixels as `image`'s Triangle resize
    /// (the same weights and f32 sums in the same order), in tight separable passes (the default).
    #[default]
    Triangle,
    /// The same through `image::imageops::resize` (the former path, several times slower; kept as
    /// the reference).
    TriangleImage,
    /// By the integer factor nearest to the longer side / `max_side_px`: each pixel is the rounded
    /// mean of an f x f block. The fastest; the same boxes within a pixel of the shrunk frame on clean
    /// frames, but a different set of small blobs on cluttered photos.
    BoxInteger,
}

/// Filters of the colour proposals; areas are fractions of the frame so that they hold at any size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourOptions {
    /// The frame is first shrunk so that its longer side is at most this many pixels (speed).
    pub max_side_px: u32,
    /// How it is shrunk.
    pub shrink: Shrink,
    /// Smallest component, fraction of the frame area.
    pub min_area_frac: f32,
    /// Largest component, fraction of the frame area.
    pub max_area_frac: f32,
    /// Largest ratio of the longer to the shorter box side.
    pub max_aspect: f32,
    /// Smallest share of the box covered by the component (a disc covers pi/4 = 0.785).
    pub min_fill: f32,
}

impl Default for ColourOptions {
    fn default() -> Self {
        ColourOptions {
            max_side_px: 1024,
            shrink: Shrink::Triangle,
            min_area_frac: 2e-4,
            max_area_frac: 0.25,
            max_aspect: 2.5,
            min_fill: 0.45,
        }
    }
}

/// The colour-proposal detector.
#[derive(Debug, Clone, Default)]
pub struct ColourProposals {
    /// Its filters.
    pub opts: ColourOptions,
}

impl ColourProposals {
    /// A detector with `opts`.
    pub fn new(opts: ColourOptions) -> Self {
        ColourProposals { opts }
    }

    /// Boxes of fruit-coloured blobs in pixels of `img`, by descending score (the fill ratio);
    /// class 0, named `citrus`.
    pub fn detect<'f>(&self, img: impl Into<RgbRef<'f>>) -> Result<Vec<Detection>> {
        let img = img.into();
        let o = &self.opts;
        let (w0, h0) = img.dimensions();
        let longer = w0.max(h0);
        let max_side = o.max_side_px.max(1);
        let small;
        let (work, sx, sy) = match o.shrink {
            _ if longer <= max_side => (img, 1.0, 1.0),
            Shrink::BoxInteger => {
                let f = shrink_factor(longer, max_side);
                small = shrink_box(img, f);
                (RgbRef::from(&small), f as f32, f as f32)
            }
            Shrink::Triangle | Shrink::TriangleImage => {
                let k = max_side as f32 / longer as f32;
                let (w, h) = (((w0 as f32 * k).round() as u32).max(1), ((h0 as f32 * k).round() as u32).max(1));
                small = if o.shrink == Shrink::Triangle {
                    resize_triangle(img, w, h)
                } else {
                    image::imageops::resize(&img.as_image(), w, h, image::imageops::FilterType::Triangle)
                };
                (RgbRef::from(&small), w0 as f32 / w as f32, h0 as f32 / h as f32)
            }
        };
        let (w, h) = work.dimensions();
        let m = crcb_from_rgb(work);
        let t = otsu_threshold(&histogram(&m, None));
        let mask = threshold(&m, t);
        let stats = component_boxes(&mask);
        let frame = (w * h) as f32;
        let mut out: Vec<Detection> = stats
            .into_iter()
            .filter_map(|[x1, y1, x2, y2, area]| {
                let (bw, bh) = ((x2 - x1 + 1) as f32, (y2 - y1 + 1) as f32);
                let a = area as f32;
                let fill = a / (bw * bh);
                let aspect = bw.max(bh) / bw.min(bh);
                let ok = a >= o.min_area_frac * frame
                    && a <= o.max_area_frac * frame
                    && aspect <= o.max_aspect
                    && fill >= o.min_fill;
                // Back to frame pixels; a partial block at the right or bottom edge ends at the frame.
                let (x, y) = (x1 as f32 * sx, y1 as f32 * sy);
                ok.then(|| Detection {
                    bbox: crate::rect::PixelBox {
                        x,
                        y,
                        w: (bw * sx).min(w0 as f32 - x),
                        h: (bh * sy).min(h0 as f32 - y),
                    },
                    score: fill.min(1.0),
                    class_id: 0,
                    class_name: Some("citrus".into()),
                })
            })
            .collect();
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(out)
    }
}

/// The taps of a Triangle filter from `n` samples to `new_n` (`image`'s rule: the kernel widened by
/// the downscale ratio, weights normalised to sum 1): per output sample, its first input and weights.
fn triangle_taps(n: u32, new_n: u32) -> Vec<(usize, Vec<f32>)> {
    let ratio = n as f32 / new_n as f32;
    let sratio = if ratio < 1.0 { 1.0 } else { ratio };
    let support = sratio;
    (0..new_n)
        .map(|o| {
            let centre = (o as f32 + 0.5) * ratio;
            let left = ((centre - support).floor() as i64).clamp(0, n as i64 - 1);
            let right = ((centre + support).ceil() as i64).clamp(left + 1, n as i64);
            let centre = centre - 0.5;
            let mut ws: Vec<f32> = (left..right)
                .map(|i| {
                    let x = ((i as f32 - centre) / sratio).abs();
                    if x < 1.0 { 1.0 - x } else { 0.0 }
                })
                .collect();
            let sum: f32 = ws.iter().sum();
            ws.iter_mut().for_each(|w| *w /= sum);
            (left as usize, ws)
        })
        .collect()
}

/// `img` resized to `nw` x `nh` with a Triangle filter, pixel for pixel what
/// `image::imageops::resize(img, nw, nh, FilterType::Triangle)` gives: a vertical pass into f32 rows,
/// then a horizontal pass rounded to u8, with `image`'s weights and summation order.
pub fn resize_triangle<'f>(img: impl Into<RgbRef<'f>>, nw: u32, nh: u32) -> RgbImage {
    let img = img.into();
    let (w, h) = img.dimensions();
    if (w, h) == (nw, nh) || w == 0 || h == 0 || nw == 0 || nh == 0 {
        return image::imageops::resize(&img.as_image(), nw, nh, image::imageops::FilterType::Triangle);
    }
    let src = img.as_raw();
    let row = w as usize * 3;
    let taps = triangle_taps(w, nw);
    let mut out = vec![0u8; nw as usize * 3 * nh as usize];
    // One output row at a time: the vertical pass into a row of f32 (it stays in cache), then the
    // horizontal pass of that row.
    let mut t = vec![0f32; row];
    for ((top, ws), o) in triangle_taps(h, nh).iter().zip(out.chunks_exact_mut(nw as usize * 3)) {
        t.fill(0.0);
        for (i, &wt) in ws.iter().enumerate() {
            let s = &src[(top + i) * row..(top + i + 1) * row];
            for (acc, &v) in t.iter_mut().zip(s) {
                *acc += v as f32 * wt;
            }
        }
        for ((left, ws), p) in taps.iter().zip(o.chunks_exact_mut(3)) {
            let mut acc = [0f32; 3];
            for (i, &wt) in ws.iter().enumerate() {
                let q = &t[(left + i) * 3..(left + i) * 3 + 3];
                for k in 0..3 {
                    acc[k] += q[k] * wt;
                }
            }
            for k in 0..3 {
                p[k] = round_u8(acc[k]);
            }
        }
    }
    RgbImage::from_raw(nw, nh, out).expect("nw * nh * 3 bytes")
}

/// `x.clamp(0, 255).round() as u8` (half away from zero) without the libm call: for 0 <= x < 2^23
/// the fraction `x - trunc(x)` is exact.
#[inline]
fn round_u8(x: f32) -> u8 {
    let x = x.clamp(0.0, 255.0);
    let i = x as u32;
    (i + (x - i as f32 >= 0.5) as u32) as u8
}

/// The box filter's factor for a frame whose longer side is `longer` px: the integer nearest to
/// `longer / max_side`, at least 1.
pub fn shrink_factor(longer: u32, max_side: u32) -> u32 {
    ((longer as f64 / max_side.max(1) as f64).round() as u32).max(1)
}

/// `img` shrunk by the integer factor `f`: each output pixel is the rounded mean of its f x f block
/// (blocks at the right and bottom edge may be partial: the mean of the pixels they have).
pub fn shrink_box<'f>(img: impl Into<RgbRef<'f>>, f: u32) -> RgbImage {
    let img = img.into();
    let f = f.max(1);
    let (w0, h0) = img.dimensions();
    let (w, h) = (w0.div_ceil(f), h0.div_ceil(f));
    let (f, w0u, wu) = (f as usize, w0 as usize, w as usize);
    let src = img.as_raw();
    let mut out = vec![0u8; wu * h as usize * 3];
    let mut sums = vec![0u32; wu * 3];
    for (oy, orow) in out.chunks_exact_mut(wu * 3).enumerate() {
        sums.fill(0);
        let rows = (oy * f..(oy * f + f).min(h0 as usize)).len();
        for y in oy * f..oy * f + rows {
            let srow = &src[y * w0u * 3..(y + 1) * w0u * 3];
            for (ox, block) in srow.chunks(f * 3).enumerate() {
                let s = &mut sums[ox * 3..ox * 3 + 3];
                for p in block.chunks_exact(3) {
                    s[0] += p[0] as u32;
                    s[1] += p[1] as u32;
                    s[2] += p[2] as u32;
                }
            }
        }
        for (ox, (o, s)) in orow.chunks_exact_mut(3).zip(sums.chunks_exact(3)).enumerate() {
            let n = (rows * (w0u - ox * f).min(f)) as u32;
            for k in 0..3 {
                o[k] = ((s[k] + n / 2) / n) as u8;
            }
        }
    }
    RgbImage::from_raw(w, h, out).expect("w * h * 3 bytes")
}

/// Bounding box `[x1, y1, x2, y2]` (inclusive) and pixel count of each 8-connected component of the
/// non-zero pixels, in raster order of their first pixel.
fn component_boxes(mask: &GrayImage) -> Vec<[u32; 5]> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let m = mask.as_raw();
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if m[start] == 0 || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (sx, sy) = ((start % w) as u32, (start / w) as u32);
        let mut s = [sx, sy, sx, sy, 0];
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            s[0] = s[0].min(x as u32);
            s[1] = s[1].min(y as u32);
            s[2] = s[2].max(x as u32);
            s[3] = s[3].max(y as u32);
            s[4] += 1;
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let j = ny * w + nx;
                    if m[j] != 0 && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        out.push(s);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> RgbImage {
        // Green leaves, an orange disc of radius 20 at (60, 50), an orange 1-px line (too thin).
        let mut img = RgbImage::from_pixel(160, 120, image::Rgb([40, 120, 40]));
        for y in 0..120 {
            for x in 0..160 {
                let (dx, dy) = (x as f32 - 60.0, y as f32 - 50.0);
                if dx * dx + dy * dy <= 400.0 {
                    img.put_pixel(x, y, image::Rgb([240, 140, 20]));
                }
            }
        }
        for x in 100..150 {
            img.put_pixel(x, 100, image::Rgb([240, 140, 20]));
        }
        img
    }

    #[test]
    fn finds_the_disc_and_drops_the_line() {
        let d = ColourProposals::default().detect(&scene()).unwrap();
        assert_eq!(d.len(), 1, "{d:?}");
        let b = &d[0];
        assert!((b.bbox.x - 40.0).abs() <= 1.0 && (b.bbox.y - 30.0).abs() <= 1.0, "{b:?}");
        assert!((b.bbox.w - 41.0).abs() <= 2.0 && (b.bbox.h - 41.0).abs() <= 2.0, "{b:?}");
        assert!(b.score > 0.7 && b.score < 0.85);
    }

    #[test]
    fn scales_boxes_back_from_the_shrunk_frame() {
        let img = image::imageops::resize(&scene(), 640, 480, image::imageops::FilterType::Nearest);
        let opts = ColourOptions { max_side_px: 160, ..Default::default() };
        let d = ColourProposals::new(opts).detect(&img).unwrap();
        assert_eq!(d.len(), 1);
        assert!((d[0].bbox.x - 160.0).abs() <= 8.0 && (d[0].bbox.w - 164.0).abs() <= 10.0, "{:?}", d[0]);
    }

    #[test]
    fn components_are_eight_connected() {
        let mut m = GrayImage::new(6, 4);
        for &(x, y) in &[(0, 0), (1, 1), (2, 2), (5, 0), (4, 3), (5, 3)] {
            m.put_pixel(x, y, image::Luma([255]));
        }
        assert_eq!(component_boxes(&m), vec![[0, 0, 2, 2, 3], [5, 0, 5, 0, 1], [4, 3, 5, 3, 2]]);
    }

    #[test]
    fn a_leaf_only_frame_gives_no_fruit_sized_box() {
        let img = RgbImage::from_pixel(64, 48, image::Rgb([40, 120, 40]));
        assert!(ColourProposals::default().detect(&img).unwrap().is_empty());
    }
}
