//! Letterbox pre-processing: resize keeping the aspect ratio, pad with grey 114, write the model's
//! NCHW f32 input; and the inverse mapping of boxes back to the original image.

/// Where the resized image sits inside the model input (the rest is padding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum LetterboxAlign {
    /// Centred, padding split between both sides (YOLOv5 / YOLOv8 `letterbox`); resized size rounded.
    Centre,
    /// At the top-left corner, padding at the bottom and right (YOLOX `preproc`); resized size truncated.
    BottomRight,
}

/// Channel order of the model input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum ChannelOrder {
    /// Red, green, blue (YOLOv5 / YOLOv8 exports).
    Rgb,
    /// Blue, green, red (YOLOX, OpenCV-trained models).
    Bgr,
}

/// Scale of the model input values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum PixelScale {
    /// 0..1 (pixel / 255).
    Unit,
    /// 0..255 (the raw 8-bit value).
    Byte,
}

/// The grey value of the padding, in 8-bit units.
pub const PAD_VALUE: u8 = 114;

/// The geometry of one letterboxed image: `model = image * scale + pad`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Letterbox {
    /// Original image width and height, pixels.
    pub src_w: u32,
    /// Original image height, pixels.
    pub src_h: u32,
    /// Model input width, pixels.
    pub dst_w: u32,
    /// Model input height, pixels.
    pub dst_h: u32,
    /// Resized image width inside the model input, pixels.
    pub new_w: u32,
    /// Resized image height inside the model input, pixels.
    pub new_h: u32,
    /// Left padding, model pixels.
    pub pad_x: u32,
    /// Top padding, model pixels.
    pub pad_y: u32,
    /// Model pixels per image pixel.
    pub scale: f32,
}

impl Letterbox {
    /// The geometry that fits a `src_w` x `src_h` image into `dst_w` x `dst_h` (all non-zero).
    pub fn new(src_w: u32, src_h: u32, dst_w: u32, dst_h: u32, align: LetterboxAlign) -> Self {
        let r = (dst_w as f64 / src_w as f64).min(dst_h as f64 / src_h as f64);
        let (new_w, new_h) = match align {
            LetterboxAlign::Centre => ((src_w as f64 * r).round() as u32, (src_h as f64 * r).round() as u32),
            LetterboxAlign::BottomRight => ((src_w as f64 * r) as u32, (src_h as f64 * r) as u32),
        };
        let (new_w, new_h) = (new_w.clamp(1, dst_w), new_h.clamp(1, dst_h));
        // YOLOv5's round(d/2 - 0.1) is floor(d/2) for whole-pixel padding d.
        let (pad_x, pad_y) = match align {
            LetterboxAlign::Centre => ((dst_w - new_w) / 2, (dst_h - new_h) / 2),
            LetterboxAlign::BottomRight => (0, 0),
        };
        Letterbox { src_w, src_h, dst_w, dst_h, new_w, new_h, pad_x, pad_y, scale: r as f32 }
    }

    /// Maps a point of the original image (pixels) to the model input (pixels).
    pub fn to_model(&self, x: f32, y: f32) -> (f32, f32) {
        (x * self.scale + self.pad_x as f32, y * self.scale + self.pad_y as f32)
    }

    /// Maps a point of the model input (pixels) back to the original image (pixels), unclipped.
    pub fn to_image(&self, x: f32, y: f32) -> (f32, f32) {
        ((x - self.pad_x as f32) / self.scale, (y - self.pad_y as f32) / self.scale)
    }

    /// Writes the letterboxed `img` into `out` (3 planes of `dst_h * dst_w`, NCHW for one image),
    /// bilinear with half-pixel centres like `cv2.INTER_LINEAR` (without its 8-bit rounding).
    pub fn fill<'f>(&self, img: impl Into<crate::RgbRef<'f>>, order: ChannelOrder, scale: PixelScale, out: &mut [f32]) {
        let img = img.into();
        let (dw, dh) = (self.dst_w as usize, self.dst_h as usize);
        let plane = dw * dh;
        assert_eq!(out.len(), 3 * plane, "letterbox output must hold 3 planes");
        assert!(img.width() == self.src_w && img.height() == self.src_h, "image size differs from the letterbox");
        let k = match scale {
            PixelScale::Unit => 1.0 / 255.0,
            PixelScale::Byte => 1.0,
        };
        let chan: [usize; 3] = match order {
            ChannelOrder::Rgb => [0, 1, 2],
            ChannelOrder::Bgr => [2, 1, 0],
        };
        let (sw, sh) = (self.src_w as usize, self.src_h as usize);
        let taps = |src: usize, dst: usize| -> Vec<(usize, usize, f32)> {
            let r = src as f32 / dst as f32;
            (0..dst)
                .map(|d| {
                    let s = ((d as f32 + 0.5) * r - 0.5).max(0.0);
                    let i0 = (s.floor() as usize).min(src - 1);
                    let i1 = (i0 + 1).min(src - 1);
                    (i0, i1, s - i0 as f32)
                })
                .collect()
        };
        let xs = taps(sw, self.new_w as usize);
        let ys = taps(sh, self.new_h as usize);
        let raw = img.as_raw();
        let (px, py, nw, nh) = (self.pad_x as usize, self.pad_y as usize, self.new_w as usize, self.new_h as usize);
        let pad = PAD_VALUE as f32 * k;
        // Padding only where the image is not: the tensor is 3-4x the resized image.
        for p in out.chunks_exact_mut(plane) {
            p[..py * dw].fill(pad);
            p[(py + nh) * dw..].fill(pad);
            for r in py..py + nh {
                p[r * dw..r * dw + px].fill(pad);
                p[r * dw + px + nw..(r + 1) * dw].fill(pad);
            }
        }
        // Separable: each source row is interpolated along x once into planar row buffers, then
        // two such rows are blended along y into the planes (a contiguous, vectorisable loop).
        let hpass = |y: usize, dst: &mut [f32]| {
            let row = &raw[y * sw * 3..(y + 1) * sw * 3];
            let (d0, rest) = dst.split_at_mut(nw);
            let (d1, d2) = rest.split_at_mut(nw);
            for (i, &(x0, x1, fx)) in xs.iter().enumerate() {
                let (a, b) = (&row[x0 * 3..x0 * 3 + 3], &row[x1 * 3..x1 * 3 + 3]);
                let lerp = |c: usize| a[c] as f32 + (b[c] as f32 - a[c] as f32) * fx;
                d0[i] = lerp(0);
                d1[i] = lerp(1);
                d2[i] = lerp(2);
            }
        };
        let mut rows = [vec![0.0f32; nw * 3], vec![0.0f32; nw * 3]];
        let mut held = [usize::MAX; 2];
        for (oy, &(y0, y1, fy)) in ys.iter().enumerate() {
            if held[0] != y0 {
                if held[1] == y0 {
                    rows.swap(0, 1);
                    held.swap(0, 1);
                } else {
                    hpass(y0, &mut rows[0]);
                    held[0] = y0;
                }
            }
            if held[1] != y1 {
                hpass(y1, &mut rows[1]);
                held[1] = y1;
            }
            let start = (oy + py) * dw + px;
            for (p, &c) in out.chunks_exact_mut(plane).zip(&chan) {
                let dst = &mut p[start..start + nw];
                let (a, b) = (&rows[0][c * nw..(c + 1) * nw], &rows[1][c * nw..(c + 1) * nw]);
                for ((o, &a), &b) in dst.iter_mut().zip(a).zip(b) {
                    *o = (a + (b - a) * fy) * k;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::RgbImage;

    #[test]
    fn centred_geometry_matches_yolov5() {
        // 4032x3024 into 416: r = 416/4032, new 416x312, top pad (416-312)/2 = 52.
        let lb = Letterbox::new(4032, 3024, 416, 416, LetterboxAlign::Centre);
        assert_eq!((lb.new_w, lb.new_h, lb.pad_x, lb.pad_y), (416, 312, 0, 52));
        // Odd padding: 100x37 into 64: r = 0.64, new 64x24 (23.68 rounds to 24), pad 20.
        let lb = Letterbox::new(100, 37, 64, 64, LetterboxAlign::Centre);
        assert_eq!((lb.new_w, lb.new_h, lb.pad_x, lb.pad_y), (64, 24, 0, 20));
        let lb = Letterbox::new(37, 100, 64, 64, LetterboxAlign::Centre);
        assert_eq!((lb.new_w, lb.new_h, lb.pad_x, lb.pad_y), (24, 64, 20, 0));
        let lb = Letterbox::new(11, 10, 64, 64, LetterboxAlign::Centre);
        assert_eq!((lb.new_w, lb.new_h, lb.pad_x, lb.pad_y), (64, 58, 0, 3));
    }

    #[test]
    fn bottom_right_geometry_matches_yolox() {
        let lb = Letterbox::new(1280, 720, 416, 416, LetterboxAlign::BottomRight);
        // int(720 * 0.325) = 234.
        assert_eq!((lb.new_w, lb.new_h, lb.pad_x, lb.pad_y), (416, 234, 0, 0));
        let lb = Letterbox::new(100, 37, 64, 64, LetterboxAlign::BottomRight);
        assert_eq!((lb.new_w, lb.new_h), (64, 23));
    }

    #[test]
    fn mapping_round_trips_both_ways() {
        for align in [LetterboxAlign::Centre, LetterboxAlign::BottomRight] {
            for &(w, h) in &[(4032u32, 3024u32), (37, 23), (1, 1), (720, 1280)] {
                let lb = Letterbox::new(w, h, 416, 320, align);
                for &(x, y) in &[(0.0f32, 0.0f32), (w as f32, h as f32), (w as f32 * 0.3, h as f32 * 0.7)] {
                    let (mx, my) = lb.to_model(x, y);
                    assert!((0.0..=416.0 + 1e-3).contains(&mx) && (0.0..=320.0 + 1e-3).contains(&my));
                    let (bx, by) = lb.to_image(mx, my);
                    assert!((bx - x).abs() < 1e-3 * w as f32 && (by - y).abs() < 1e-3 * h as f32, "{align:?} {w}x{h}");
                }
                // The image corners land on the edges of the resized area (within its rounding).
                let tol = if align == LetterboxAlign::Centre { 0.5 } else { 1.0 } + 1e-3;
                let (x1, y1) = lb.to_model(w as f32, h as f32);
                assert!((x1 - (lb.pad_x + lb.new_w) as f32).abs() <= tol);
                assert!((y1 - (lb.pad_y + lb.new_h) as f32).abs() <= tol);
            }
        }
    }

    #[test]
    fn fill_pads_and_orders_channels() {
        // A 4x2 image into 8x8: scale 2, new 8x4, centred pad 2 rows on top.
        let mut img = RgbImage::new(4, 2);
        for p in img.pixels_mut() {
            *p = image::Rgb([10, 20, 30]);
        }
        let lb = Letterbox::new(4, 2, 8, 8, LetterboxAlign::Centre);
        let mut out = vec![0.0; 3 * 64];
        lb.fill(&img, ChannelOrder::Bgr, PixelScale::Byte, &mut out);
        assert_eq!(out[0], 114.0); // row 0 is padding
        let at = |out: &[f32], c: usize, x: usize, y: usize| out[c * 64 + y * 8 + x];
        assert_eq!((at(&out, 0, 3, 3), at(&out, 1, 3, 3), at(&out, 2, 3, 3)), (30.0, 20.0, 10.0));
        assert_eq!(at(&out, 0, 0, 6), 114.0);
        lb.fill(&img, ChannelOrder::Rgb, PixelScale::Unit, &mut out);
        assert!((at(&out, 0, 3, 3) - 10.0 / 255.0).abs() < 1e-7 && (at(&out, 0, 0, 0) - 114.0 / 255.0).abs() < 1e-7);
    }

    #[test]
    fn fill_is_bilinear_with_half_pixel_centres() {
        // A horizontal ramp 0, 100 upscaled x2: outputs 0, 25, 75, 100 (cv2.resize gives the same).
        let mut img = RgbImage::new(2, 1);
        img.put_pixel(1, 0, image::Rgb([100, 100, 100]));
        let lb = Letterbox::new(2, 1, 4, 2, LetterboxAlign::Centre);
        let mut out = vec![0.0; 3 * 8];
        lb.fill(&img, ChannelOrder::Rgb, PixelScale::Byte, &mut out);
        assert_eq!(&out[0..4], &[0.0, 25.0, 75.0, 100.0]);
    }

    /// The slow, obvious letterbox: every output pixel on its own.
    fn reference(img: &RgbImage, lb: &Letterbox, order: ChannelOrder, k: f32) -> Vec<f32> {
        let (dw, dh) = (lb.dst_w as usize, lb.dst_h as usize);
        let mut out = vec![PAD_VALUE as f32 * k; 3 * dw * dh];
        let tap = |d: usize, src: u32, dst: u32| {
            let s = ((d as f32 + 0.5) * (src as f32 / dst as f32) - 0.5).max(0.0);
            let i0 = (s.floor() as u32).min(src - 1);
            (i0, (i0 + 1).min(src - 1), s - i0 as f32)
        };
        for oy in 0..lb.new_h as usize {
            let (y0, y1, fy) = tap(oy, lb.src_h, lb.new_h);
            for ox in 0..lb.new_w as usize {
                let (x0, x1, fx) = tap(ox, lb.src_w, lb.new_w);
                for p in 0..3 {
                    let c = if order == ChannelOrder::Bgr { 2 - p } else { p };
                    let v = |x: u32, y: u32| img.get_pixel(x, y)[c] as f32;
                    let top = v(x0, y0) + (v(x1, y0) - v(x0, y0)) * fx;
                    let bot = v(x0, y1) + (v(x1, y1) - v(x0, y1)) * fx;
                    let (x, y) = (ox + lb.pad_x as usize, oy + lb.pad_y as usize);
                    out[p * dw * dh + y * dw + x] = (top + (bot - top) * fy) * k;
                }
            }
        }
        out
    }

    #[test]
    fn fill_equals_the_per_pixel_reference_on_odd_sizes() {
        let img = RgbImage::from_fn(37, 23, |x, y| image::Rgb([(x * 7) as u8, (y * 11) as u8, ((x * y) % 251) as u8]));
        for &(dw, dh) in &[(64u32, 48u32), (20, 20), (37, 23), (9, 30), (1, 1)] {
            for align in [LetterboxAlign::Centre, LetterboxAlign::BottomRight] {
                for order in [ChannelOrder::Rgb, ChannelOrder::Bgr] {
                    let lb = Letterbox::new(37, 23, dw, dh, align);
                    let mut out = vec![-1.0; 3 * (dw * dh) as usize];
                    lb.fill(&img, order, PixelScale::Unit, &mut out);
                    assert_eq!(out, reference(&img, &lb, order, 1.0 / 255.0), "{dw}x{dh} {align:?} {order:?}");
                }
            }
        }
    }
}
