//! The model-free detector: a fruit-colour map and Otsu over the whole frame, components split into
//! fruit (`colour_split.rs`), size and shape filters, a score per box. A way to run the chain
//! without a model.

use super::{Detection, colour_split};
use crate::RgbRef;
use crate::error::Result;
use crate::segment::crcb::{fruit_hue, shaded_pixel};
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
    /// Smallest part, fraction of the frame area (the default, 6e-5, keeps fruit of about 15 px
    /// across in a 1080p frame).
    pub min_area_frac: f32,
    /// Largest part, fraction of the frame area (1 = none: a fruit may fill the frame).
    pub max_area_frac: f32,
    /// Largest ratio of the longer to the shorter box side (of a part that is not a hidden fruit).
    pub max_aspect: f32,
    /// Smallest share of its box a part covers (a disc covers pi/4 = 0.785).
    pub min_fill: f32,
    /// Boxes scoring less are dropped (0..1; the default 0.45 keeps the fruit-shaped parts; `--conf`).
    pub min_score: f32,
    /// At most this many boxes, the best scored (`--max-det`).
    pub max_det: usize,
}

impl Default for ColourOptions {
    fn default() -> Self {
        ColourOptions {
            max_side_px: 1024,
            shrink: Shrink::Triangle,
            min_area_frac: 6e-5,
            max_area_frac: 1.0,
            max_aspect: 2.5,
            min_fill: 0.4,
            min_score: 0.45,
            max_det: usize::MAX,
        }
    }
}

/// The colour-proposal detector: a fruit-colour map (Cr - Cb where the hue is red to orange-yellow),
/// Otsu's threshold, and each component analysed: a finer threshold inside components that are not
/// fruit-shaped, touching and overlapping fruit split (distance transform, h-maxima markers,
/// watershed; depth edges), a hidden fruit's box from the circle of its outline, the size prior at
/// its depth, shape and colour filters. docs/detection.md describes the method.
#[derive(Debug, Clone, Default)]
pub struct ColourProposals {
    /// Its filters.
    pub opts: ColourOptions,
}

/// The fruit-colour map of `img`: the segmentation's shade-normalised Cr - Cb ([`shaded_pixel`])
/// where red leads and the hue is at most orange-yellow, [`colour_split::GLARE`] on saturated warm
/// pixels (highlights and their rims), 0 elsewhere.
fn fruit_chroma(img: RgbRef) -> GrayImage {
    let mut raw = vec![0u8; (img.width() * img.height()) as usize];
    for (o, p) in raw.iter_mut().zip(img.as_raw().chunks_exact(3)) {
        let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
        if r >= 235 && g >= 180 && r >= b {
            *o = colour_split::GLARE;
        } else if fruit_hue(p[0], p[1], p[2]) {
            // The segmentation's shade-normalised map: a fruit in shade keeps the chroma of a lit one.
            *o = match shaded_pixel(p[0], p[1], p[2]) {
                0 => 0,
                v => v.max(colour_split::GLARE + 1),
            };
        }
    }
    GrayImage::from_raw(img.width(), img.height(), raw).expect("same size")
}

impl ColourProposals {
    /// A detector with `opts`.
    pub fn new(opts: ColourOptions) -> Self {
        ColourProposals { opts }
    }

    /// Boxes of fruit in pixels of `img`, by descending score (0..1); class 0, named `citrus`. The
    /// same as [`ColourProposals::detect_with`] without depth.
    pub fn detect<'f>(&self, img: impl Into<RgbRef<'f>>) -> Result<Vec<Detection>> {
        self.detect_with(img, None, None)
    }

    /// Boxes of fruit in pixels of `img`, by descending score; with `depth_mm` (row-major at the
    /// frame's size, NaN or 0 = missing) fruit at different depths are parted at depth edges, and with
    /// the camera too a part must suit a 40..120 mm fruit at its depth (f·D/Z px).
    ///
    /// ```
    /// use citrus_loc::detect::ColourProposals;
    /// use citrus_loc::synth::{SceneConfig, generate};
    /// let s = generate(&SceneConfig { n_fruit: 3, ..Default::default() }).unwrap();
    /// let d = ColourProposals::default().detect_with(&s.rgb, Some(&s.depth_mm), Some(&s.camera)).unwrap();
    /// assert_eq!(d.len(), 3);
    /// ```
    pub fn detect_with<'f>(
        &self,
        img: impl Into<RgbRef<'f>>,
        depth_mm: Option<&[f32]>,
        camera: Option<&crate::camera::CameraIntrinsics>,
    ) -> Result<Vec<Detection>> {
        let img = img.into();
        let (w0, h0) = img.dimensions();
        if let Some(d) = depth_mm
            && d.len() != (w0 * h0) as usize
        {
            return Err(crate::error::Error::invalid(format!(
                "colour proposals: depth has {} values, expected {w0}x{h0} = {}",
                d.len(),
                w0 * h0
            )));
        }
        // Depth in the wrong unit would make the size prior drop every fruit; without it the boxes
        // still come, and the run's unit check names the unit.
        let depth_mm = depth_mm.filter(|d| scene_like_depth(d));
        let found = self.detect_scaled(img, depth_mm, camera)?;
        if found.is_empty() && depth_mm.is_some() && camera.is_some() {
            // Every fruit-coloured blob the wrong size at its depth: the depth is more likely in
            // another unit than the frame free of fruit, so the boxes come without the size prior
            // and the run's unit check names the unit.
            return self.detect_scaled(img, None, None);
        }
        Ok(found)
    }

    fn detect_scaled(
        &self,
        img: RgbRef,
        depth_mm: Option<&[f32]>,
        camera: Option<&crate::camera::CameraIntrinsics>,
    ) -> Result<Vec<Detection>> {
        let o = &self.opts;
        let (w0, h0) = img.dimensions();
        let mut small = RgbImage::new(0, 0);
        let (work, sx, sy) = self.shrunk(img, &mut small);
        let (w, h) = work.dimensions();
        let m = fruit_chroma(work);
        let depth = depth_mm.map(|d| resample_depth(d, w0, (w, h), (sx, sy)));
        let frame = (w * h) as f32;
        let f = colour_split::Frame {
            m: &m,
            depth: depth.as_deref(),
            focal_px: camera.map(|c| (c.fx_px as f32 / sx + c.fy_px as f32 / sy) / 2.0),
            min_area: ((o.min_area_frac * frame).ceil() as usize).max(4),
            max_area: (o.max_area_frac * frame).ceil() as usize,
            max_aspect: o.max_aspect,
            min_fill: o.min_fill,
            min_score: o.min_score,
            base: 0,
        };
        // `propose` keeps only the parts that pass `min_score`.
        let mut out: Vec<Detection> = colour_split::propose(&f)
            .into_iter()
            .map(|p| {
                // Back to frame pixels; a part at the right or bottom edge ends at the frame.
                let [x0, y0, x1, y1] = p.bounds;
                let (x, y) = ((x0 * sx).max(0.0), (y0 * sy).max(0.0));
                Detection {
                    bbox: crate::rect::PixelBox {
                        x,
                        y,
                        w: ((x1 + 1.0) * sx).min(w0 as f32) - x,
                        h: ((y1 + 1.0) * sy).min(h0 as f32) - y,
                    },
                    score: p.score,
                    class_id: 0,
                    class_name: Some("citrus".into()),
                }
            })
            .collect();
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        out.truncate(o.max_det);
        Ok(out)
    }

    /// The frame shrunk as the options ask (into `small` if it is), with the scale back to the frame.
    fn shrunk<'f, 's>(&self, img: RgbRef<'f>, small: &'s mut RgbImage) -> (RgbRef<'s>, f32, f32)
    where
        'f: 's,
    {
        let o = &self.opts;
        let (w0, h0) = img.dimensions();
        let longer = w0.max(h0);
        let max_side = o.max_side_px.max(1);
        match o.shrink {
            _ if longer <= max_side => (img, 1.0, 1.0),
            Shrink::BoxInteger => {
                let f = shrink_factor(longer, max_side);
                *small = shrink_box(img, f);
                (RgbRef::from(&*small), f as f32, f as f32)
            }
            Shrink::Triangle | Shrink::TriangleImage => {
                let k = max_side as f32 / longer as f32;
                let (w, h) = (((w0 as f32 * k).round() as u32).max(1), ((h0 as f32 * k).round() as u32).max(1));
                *small = if o.shrink == Shrink::Triangle {
                    resize_triangle(img, w, h)
                } else {
                    image::imageops::resize(&img.as_image(), w, h, image::imageops::FilterType::Triangle)
                };
                (RgbRef::from(&*small), w0 as f32 / w as f32, h0 as f32 / h as f32)
            }
        }
    }
}

/// The depth at the work frame's pixel centres (nearest frame pixel; 0 reads as missing).
fn resample_depth(d: &[f32], w0: u32, (w, h): (u32, u32), (sx, sy): (f32, f32)) -> Vec<f32> {
    let h0 = d.len() / w0.max(1) as usize;
    let mut out = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        let fy = (((y as f32 + 0.5) * sy) as usize).min(h0.saturating_sub(1));
        for x in 0..w {
            let fx = (((x as f32 + 0.5) * sx) as usize).min(w0 as usize - 1);
            let z = d[fy * w0 as usize + fx];
            out.push(if z > 0.0 { z } else { f32::NAN });
        }
    }
    out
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

/// Whether the median of the valid depth (finite, > 0; about 4,000 pixels sampled) lies in what a
/// stereo camera sees, 0.2 to 20 m: otherwise the depth is likely in another unit than mm.
fn scene_like_depth(depth_mm: &[f32]) -> bool {
    let step = (depth_mm.len() / 4096).max(1);
    let mut v: Vec<f32> = depth_mm.iter().step_by(step).copied().filter(|z| z.is_finite() && *z > 0.0).collect();
    if v.is_empty() {
        return true;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    (200.0..=20_000.0).contains(m)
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
        assert!(b.score > 0.5 && b.score <= 1.0, "{b:?}");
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
    fn a_leaf_only_frame_gives_no_fruit_sized_box() {
        let img = RgbImage::from_pixel(64, 48, image::Rgb([40, 120, 40]));
        assert!(ColourProposals::default().detect(&img).unwrap().is_empty());
    }
}
