//! Drawing results on RGB images: 2D boxes with scores, the 3D boxes of the paper's Fig. 12 (front face
//! blue, back face red, connecting edges yellow), tinted masks, and depth maps as a turbo colour map with
//! missing pixels black. Everything clips to the image: no coordinate can panic.

use crate::error::{Error, Result};
use crate::rect::{CropRect, PixelBox};
use image::{GrayImage, Rgb, RgbImage};

/// Colour of the front face (Z = Zq, P5..P8).
pub const FRONT: Rgb<u8> = Rgb([0, 80, 255]);
/// Colour of the back face (Z = Zq + d_z, P1..P4).
pub const BACK: Rgb<u8> = Rgb([255, 0, 0]);
/// Colour of the edges joining the faces.
pub const CONNECT: Rgb<u8> = Rgb([255, 230, 0]);
/// Colour of 2D boxes.
pub const BOX_2D: Rgb<u8> = Rgb([0, 255, 0]);
/// Colour of the fitted silhouette ellipse.
pub const ELLIPSE: Rgb<u8> = Rgb([255, 0, 255]);

/// 3x5 bitmaps of `0-9 . -`, one row per 3 bits (MSB left).
const FONT: [(char, [u8; 5]); 12] = [
    ('0', [7, 5, 5, 5, 7]),
    ('1', [2, 6, 2, 2, 7]),
    ('2', [7, 1, 7, 4, 7]),
    ('3', [7, 1, 7, 1, 7]),
    ('4', [5, 5, 7, 1, 1]),
    ('5', [7, 4, 7, 1, 7]),
    ('6', [7, 4, 7, 5, 7]),
    ('7', [7, 1, 1, 1, 1]),
    ('8', [7, 5, 7, 5, 7]),
    ('9', [7, 5, 7, 1, 7]),
    ('.', [0, 0, 0, 0, 2]),
    ('-', [0, 0, 7, 0, 0]),
];

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u64) < img.width() as u64 && (y as u64) < img.height() as u64 {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Fills the rectangle `[x0, x1) x [y0, y1)` (clipped).
pub fn fill_rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    for y in y0.max(0)..y1.min(h) {
        for x in x0.max(0)..x1.min(w) {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}

/// Clips the segment to `[lo, hi]²`-style bounds (Liang-Barsky); None when nothing is inside.
fn clip_segment(p: [f64; 2], q: [f64; 2], w: f64, h: f64) -> Option<([f64; 2], [f64; 2])> {
    if !(p.iter().chain(q.iter()).all(|v| v.is_finite())) {
        return None;
    }
    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (pk, qk) in [(-dx, p[0] + 1.0), (dx, w - p[0]), (-dy, p[1] + 1.0), (dy, h - p[1])] {
        if pk == 0.0 {
            if qk < 0.0 {
                return None;
            }
        } else {
            let r = qk / pk;
            if pk < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then(|| ([p[0] + t0 * dx, p[1] + t0 * dy], [p[0] + t1 * dx, p[1] + t1 * dy]))
}

/// Draws a line between two points (pixel coordinates, pixel centres at integers), `thickness` px wide.
pub fn draw_line(img: &mut RgbImage, p: [f64; 2], q: [f64; 2], thickness: u32, c: Rgb<u8>) {
    let Some((p, q)) = clip_segment(p, q, img.width() as f64, img.height() as f64) else {
        return;
    };
    let steps = (q[0] - p[0]).abs().max((q[1] - p[1]).abs()).ceil().max(1.0) as i64;
    let r = thickness.max(1) as i64;
    let (lo, hi) = (-(r - 1) / 2, r / 2);
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = ((p[0] + t * (q[0] - p[0])).round() as i64, (p[1] + t * (q[1] - p[1])).round() as i64);
        for oy in lo..=hi {
            for ox in lo..=hi {
                put(img, x + ox, y + oy, c);
            }
        }
    }
}

/// Draws the outline of a 2D box (pixel-edge coordinates), `thickness` px inside the box.
pub fn draw_box_2d(img: &mut RgbImage, b: &PixelBox, thickness: u32, c: Rgb<u8>) {
    let [bx0, by0, bx1, by1] = b.edges();
    if ![bx0, by0, bx1, by1].iter().all(|v| v.is_finite()) {
        return;
    }
    let clamp = |v: f64| v.clamp(-1e6, 1e6).round() as i64;
    let (x0, y0, x1, y1) = (clamp(bx0), clamp(by0), clamp(bx1), clamp(by1));
    let t = thickness.max(1) as i64;
    fill_rect(img, x0, y0, x1, y0 + t, c);
    fill_rect(img, x0, y1 - t, x1, y1, c);
    fill_rect(img, x0, y0, x0 + t, y1, c);
    fill_rect(img, x1 - t, y0, x1, y1, c);
}

/// Writes `text` (digits, `.` and `-`; other characters leave a gap) with its top-left corner at
/// (x, y), each font pixel `scale` px, on a black backing for legibility.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: u32, c: Rgb<u8>) {
    let s = scale.max(1) as i64;
    let n = text.chars().count() as i64;
    fill_rect(img, x - s, y - s, x + n * 4 * s, y + 6 * s, Rgb([0, 0, 0]));
    for (k, ch) in text.chars().enumerate() {
        let Some((_, rows)) = FONT.iter().find(|(f, _)| *f == ch) else {
            continue;
        };
        let ox = x + k as i64 * 4 * s;
        for (ry, bits) in rows.iter().enumerate() {
            for bx in 0..3 {
                if bits & (4 >> bx) != 0 {
                    let px = ox + bx as i64 * s;
                    let py = y + ry as i64 * s;
                    fill_rect(img, px, py, px + s, py + s, c);
                }
            }
        }
    }
}

/// Draws a detection: its box and the score with two decimals above it (inside the image).
pub fn draw_detection(img: &mut RgbImage, b: &PixelBox, score: f32, c: Rgb<u8>) {
    let thick = (img.width() / 640).clamp(1, 4);
    draw_box_2d(img, b, thick, c);
    let scale = (img.width() / 480).clamp(1, 5);
    let text = format!("{:.2}", score.clamp(-9.99, 9.99));
    let text_h = 6 * scale as i64;
    let top = (b.y as f64).clamp(-1e6, 1e6) as i64;
    let y = if top - text_h > 0 { top - text_h } else { top + 2 * scale as i64 };
    draw_text(img, (b.x as f64).clamp(0.0, 1e6) as i64 + scale as i64, y.max(scale as i64), &text, scale, c);
}

/// Draws an ellipse (frame px) as a closed polyline, `thickness` px wide; clips like [`draw_line`].
pub fn draw_ellipse(img: &mut RgbImage, e: &crate::size_fit::EllipsePx, thickness: u32, c: Rgb<u8>) {
    let r = e.semi_axes_px[0].max(e.semi_axes_px[1]);
    if !(r.is_finite() && r > 0.0) {
        return;
    }
    // About one segment per 4 px of perimeter, 16..256 segments.
    let n = ((std::f64::consts::TAU * r / 4.0).ceil() as usize).clamp(16, 256);
    let step = std::f64::consts::TAU / n as f64;
    for i in 0..n {
        draw_line(img, e.point_at(i as f64 * step), e.point_at((i + 1) as f64 * step), thickness, c);
    }
}

/// Draws a 3D box from its projected corners p1..p8 (order as in [`crate::locate`]): back face
/// (p1..p4) red, connecting edges yellow, front face (p5..p8) blue on top.
pub fn draw_box_3d(img: &mut RgbImage, p: &[[f64; 2]; 8], thickness: u32) {
    for i in 0..4 {
        draw_line(img, p[i], p[(i + 1) % 4], thickness, BACK);
    }
    for i in 0..4 {
        draw_line(img, p[i], p[i + 4], thickness, CONNECT);
    }
    for i in 0..4 {
        draw_line(img, p[4 + i], p[4 + (i + 1) % 4], thickness, FRONT);
    }
}

/// Blends `colour` into the pixels of `img` where `mask` (the crop's size, non-zero = in) is set;
/// `alpha` in 0..1 is the colour's weight. Errors when the mask does not match the crop.
pub fn tint_mask(img: &mut RgbImage, crop: &CropRect, mask: &GrayImage, colour: Rgb<u8>, alpha: f32) -> Result<()> {
    if mask.dimensions() != (crop.w, crop.h) {
        return Err(Error::invalid(format!(
            "overlay: mask {}x{} does not match crop {}x{}",
            mask.width(),
            mask.height(),
            crop.w,
            crop.h
        )));
    }
    let a = alpha.clamp(0.0, 1.0);
    // The blend of every channel value, computed once: the same arithmetic as per pixel.
    let lut: [[u8; 256]; 3] =
        std::array::from_fn(|k| std::array::from_fn(|p| (p as f32 * (1.0 - a) + colour[k] as f32 * a).round() as u8));
    let (iw, ih) = (img.width() as u64, img.height() as u64);
    let (x0, y0) = (crop.x as u64, crop.y as u64);
    if x0 >= iw || y0 >= ih {
        return Ok(());
    }
    let cols = (crop.w as u64).min(iw - x0) as usize;
    let rows = (crop.h as u64).min(ih - y0) as usize;
    let stride = iw as usize * 3;
    let raw: &mut [u8] = img;
    for (y, mrow) in mask.as_raw().chunks_exact(crop.w as usize).take(rows).enumerate() {
        let start = (y0 as usize + y) * stride + x0 as usize * 3;
        let row = &mut raw[start..start + cols * 3];
        for (p, &m) in row.chunks_exact_mut(3).zip(&mrow[..cols]) {
            if m != 0 {
                for k in 0..3 {
                    p[k] = lut[k][p[k] as usize];
                }
            }
        }
    }
    Ok(())
}

/// The turbo colour map (Google's polynomial fit) at `t` in 0..1.
pub fn turbo(t: f64) -> Rgb<u8> {
    let x = t.clamp(0.0, 1.0);
    let r =
        0.13572138 + x * (4.61539260 + x * (-42.66032258 + x * (132.13108234 + x * (-152.94239396 + x * 59.28637943))));
    let g = 0.09140261 + x * (2.19418839 + x * (4.84296658 + x * (-14.18503333 + x * (4.27729857 + x * 2.82956604))));
    let b =
        0.10667330 + x * (12.64194608 + x * (-60.58204836 + x * (110.36276771 + x * (-89.90310912 + x * 27.34824973))));
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    Rgb([q(r), q(g), q(b)])
}

/// Renders depth (row-major, mm; NaN, ±inf, 0 and negatives are missing) in turbo colours, near = red,
/// far = blue, over `range_mm` = (near, far) (default: the 1st and 99th percentiles of the valid depth);
/// missing pixels are black. Colours follow inverse depth, as disparity does, so that near fruit get
/// most of the scale, and stay within turbo's bright middle (0.1..0.95) so that no depth looks missing.
/// A frame after frame job should keep a [`DepthColourMap`] instead (its buffers and table are reused).
pub fn depth_colour_map(depth_mm: &[f32], width: u32, height: u32, range_mm: Option<(f32, f32)>) -> Result<RgbImage> {
    let mut img = RgbImage::new(width, height);
    DepthColourMap::default().render(depth_mm, width, height, range_mm, &mut img)?;
    Ok(img)
}

/// Entries of the turbo table over the colour scale: one step is 1.3e-5 of turbo's range, so a table
/// colour differs from the exact polynomial by at most one level in a channel (in about 1% of pixels).
const TURBO_STEPS: usize = 1 << 16;

/// [`depth_colour_map`] with its buffers kept from frame to frame: the turbo colours come from a table
/// and the percentiles from a histogram and a selection (linear), not a full sort.
#[derive(Debug, Clone, Default)]
pub struct DepthColourMap {
    lut: Vec<[u8; 3]>,
    hist: Vec<u32>,
    valid: Vec<f32>,
}

impl DepthColourMap {
    /// The colour range `render` uses without `range_mm`: the 1st and 99th percentiles of the valid
    /// depth (the value at the rounded rank, exactly as after a sort), mm; (1, 2) when nothing is valid.
    /// Found without a sort: a histogram of the top 16 bits of the values (positive floats order as
    /// their bits), then a selection among the few values of the two bins that hold the ranks.
    pub fn percentile_range(&mut self, depth_mm: &[f32]) -> (f64, f64) {
        let hist = &mut self.hist;
        hist.clear();
        hist.resize(1 << 16, 0);
        let mut n = 0usize;
        for &z in depth_mm {
            if valid_depth(z) {
                hist[(z.to_bits() >> 16) as usize] += 1;
                n += 1;
            }
        }
        if n == 0 {
            return (1.0, 2.0);
        }
        let rank = |q: f64| ((n - 1) as f64 * q).round() as usize;
        let (lo, hi) = (rank(0.01), rank(0.99));
        // The bin of each rank, and the rank within that bin.
        let find = |r: usize| {
            let mut below = 0usize;
            for (b, &c) in hist.iter().enumerate() {
                if below + c as usize > r {
                    return (b as u32, r - below);
                }
                below += c as usize;
            }
            unreachable!("rank {r} < {n} values")
        };
        let ((b_lo, r_lo), (b_hi, r_hi)) = (find(lo), find(hi));
        let mut pick = |bin: u32, r: usize| {
            self.valid.clear();
            self.valid.extend(depth_mm.iter().copied().filter(|&z| valid_depth(z) && z.to_bits() >> 16 == bin));
            *self.valid.select_nth_unstable_by(r, f32::total_cmp).1 as f64
        };
        (pick(b_lo, r_lo), pick(b_hi, r_hi))
    }

    /// Renders `depth_mm` into `img` (resized to `width` x `height` if needed); see [`depth_colour_map`].
    pub fn render(
        &mut self,
        depth_mm: &[f32],
        width: u32,
        height: u32,
        range_mm: Option<(f32, f32)>,
        img: &mut RgbImage,
    ) -> Result<()> {
        if depth_mm.len() != width as usize * height as usize {
            return Err(Error::invalid(format!(
                "overlay: {} depth values for a {width}x{height} image",
                depth_mm.len()
            )));
        }
        let (near, far) = match range_mm {
            Some((a, b)) if valid_depth(a) && valid_depth(b) => (a.min(b) as f64, a.max(b) as f64),
            Some(r) => {
                return Err(Error::invalid(format!("overlay: depth range {r:?} is not two positive numbers")));
            }
            None => self.percentile_range(depth_mm),
        };
        if self.lut.is_empty() {
            let last = (TURBO_STEPS - 1) as f64;
            self.lut = (0..TURBO_STEPS).map(|i| turbo(0.1 + 0.85 * (i as f64 / last)).0).collect();
        }
        if img.dimensions() != (width, height) {
            *img = RgbImage::new(width, height);
        }
        let (inv_near, inv_far) = (1.0 / near, 1.0 / far);
        let span = (inv_near - inv_far).max(1e-12);
        // t = (1/z - 1/far) / span, as table index: z * a - b folded into one division per pixel.
        let (scale, offset) =
            (((TURBO_STEPS - 1) as f64 / span) as f32, (inv_far / span * (TURBO_STEPS - 1) as f64) as f32);
        let top = (TURBO_STEPS - 1) as f32;
        let raw: &mut [u8] = img;
        for (p, &z) in raw.chunks_exact_mut(3).zip(depth_mm) {
            let c = if valid_depth(z) {
                let i = (scale / z - offset).clamp(0.0, top) + 0.5;
                self.lut[i as usize]
            } else {
                [0, 0, 0]
            };
            p.copy_from_slice(&c);
        }
        Ok(())
    }
}

fn valid_depth(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_3d_uses_the_three_colours_and_clips() {
        let mut img = RgbImage::new(100, 80);
        // Back face small (farther), front face larger, one corner far outside the image.
        let p = [
            [40.0, 50.0],
            [60.0, 50.0],
            [60.0, 30.0],
            [40.0, 30.0],
            [30.0, 60.0],
            [70.0, 60.0],
            [70.0, 20.0],
            [30.0, 20.0],
        ];
        draw_box_3d(&mut img, &p, 1);
        assert_eq!(*img.get_pixel(50, 60), FRONT); // front bottom edge
        assert_eq!(*img.get_pixel(50, 30), BACK); // back top edge
        assert_eq!(*img.get_pixel(35, 55), CONNECT); // p1-p5 diagonal midpoint
        assert_eq!(*img.get_pixel(50, 40), Rgb([0, 0, 0])); // inside stays untouched
        let mut q = p;
        q[5] = [1e9, -1e9];
        q[6] = [f64::NAN, 3.0];
        draw_box_3d(&mut img, &q, 3); // must not panic or hang
    }

    #[test]
    fn ellipse_is_drawn_on_its_outline() {
        let mut img = RgbImage::new(100, 80);
        let e = crate::size_fit::EllipsePx { centre_px: [50.0, 40.0], semi_axes_px: [30.0, 20.0], angle_rad: 0.0 };
        draw_ellipse(&mut img, &e, 1, ELLIPSE);
        assert_eq!(*img.get_pixel(80, 40), ELLIPSE);
        assert_eq!(*img.get_pixel(50, 20), ELLIPSE);
        assert_eq!(*img.get_pixel(50, 40), Rgb([0, 0, 0]));
        let wild = crate::size_fit::EllipsePx { semi_axes_px: [f64::NAN, 1e12], ..e };
        draw_ellipse(&mut img, &wild, 2, ELLIPSE); // must not panic or hang
    }

    #[test]
    fn text_and_boxes() {
        let mut img = RgbImage::new(64, 32);
        draw_text(&mut img, 2, 2, "10", 1, Rgb([255, 255, 255]));
        // '1' column 1 rows 0..5 set; '0' at x 6..8, hollow centre at (7, 3).
        assert_eq!(*img.get_pixel(3, 2), Rgb([255, 255, 255]));
        assert_eq!(*img.get_pixel(7, 4), Rgb([0, 0, 0]));
        assert_eq!(*img.get_pixel(6, 4), Rgb([255, 255, 255]));
        draw_box_2d(&mut img, &PixelBox::from_edges(20.0, 10.0, 30.0, 20.0), 1, BOX_2D);
        assert_eq!(*img.get_pixel(20, 15), BOX_2D);
        assert_eq!(*img.get_pixel(29, 15), BOX_2D);
        assert_eq!(*img.get_pixel(25, 15), Rgb([0, 0, 0]));
        draw_detection(&mut img, &PixelBox::from_edges(-5.0, -5.0, 1e7, 1e7), 0.87, BOX_2D);
    }

    #[test]
    fn turbo_ends_and_depth_map() {
        assert_eq!(turbo(0.0), Rgb([35, 23, 27]));
        let far = turbo(1.0);
        assert!(far[0] > 100 && far[2] < 30, "{far:?}");
        let d = [f32::NAN, 0.0, 500.0, 1000.0, 2000.0, 4000.0];
        let m = depth_colour_map(&d, 3, 2, Some((500.0, 2000.0))).unwrap();
        assert_eq!(*m.get_pixel(0, 0), Rgb([0, 0, 0]));
        assert_eq!(*m.get_pixel(1, 0), Rgb([0, 0, 0]));
        assert_eq!(*m.get_pixel(2, 0), turbo(0.95)); // near
        // 1000 mm: inverse depth 1/3 of the way from 1/2000 to 1/500.
        assert_eq!(*m.get_pixel(0, 1), turbo(0.1 + 0.85 / 3.0));
        assert_eq!(*m.get_pixel(1, 1), turbo(0.1)); // far
        assert_eq!(*m.get_pixel(2, 1), turbo(0.1)); // beyond far: clamped
        assert!(depth_colour_map(&d, 4, 2, None).is_err());
        assert!(depth_colour_map(&d, 3, 2, Some((0.0, 1.0))).is_err());
        // Default range: percentiles of the valid values; nothing valid is still an image.
        let m = depth_colour_map(&d, 3, 2, None).unwrap();
        assert_eq!(*m.get_pixel(2, 0), turbo(0.95));
        assert!(depth_colour_map(&[f32::NAN; 4], 2, 2, None).is_ok());
    }

    /// The former renderer: a full sort for the percentiles, the polynomial per pixel.
    fn depth_colour_map_exact(depth_mm: &[f32], width: u32, height: u32) -> RgbImage {
        let valid = |z: f32| z.is_finite() && z > 0.0;
        let mut v: Vec<f32> = depth_mm.iter().copied().filter(|&z| valid(z)).collect();
        v.sort_unstable_by(f32::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64;
        let (inv_near, inv_far) = (1.0 / at(0.01), 1.0 / at(0.99));
        let span = (inv_near - inv_far).max(1e-12);
        let mut img = RgbImage::new(width, height);
        for (p, &z) in img.pixels_mut().zip(depth_mm) {
            if valid(z) {
                *p = turbo(0.1 + 0.85 * ((1.0 / z as f64 - inv_far) / span).clamp(0.0, 1.0));
            }
        }
        img
    }

    #[test]
    fn the_table_and_selection_match_the_polynomial_and_sort() {
        // A real-looking depth frame: a slanted plane with noise, holes and outliers (fixed seed).
        let scene = crate::synth::generate(&crate::synth::SceneConfig { seed: 7, ..Default::default() }).unwrap();
        let (w, h) = scene.rgb.dimensions();
        let mut depth = scene.depth_mm.clone();
        let mut rng = crate::rng::SplitMix64::new(11);
        for z in depth.iter_mut() {
            match rng.below(1000) {
                0 => *z = 0.0,
                1 => *z = -5.0,
                2 => *z = f32::INFINITY,
                3 => *z = rng.range(1.0, 60000.0) as f32,
                _ => {}
            }
        }
        let exact = depth_colour_map_exact(&depth, w, h);
        let mut map = DepthColourMap::default();
        let mut img = RgbImage::new(1, 1);
        map.render(&depth, w, h, None, &mut img).unwrap();
        let mut sorted: Vec<f32> = depth.iter().copied().filter(|z| z.is_finite() && *z > 0.0).collect();
        sorted.sort_unstable_by(f32::total_cmp);
        let n = sorted.len() - 1;
        let want =
            (sorted[(n as f64 * 0.01).round() as usize] as f64, sorted[(n as f64 * 0.99).round() as usize] as f64);
        assert_eq!(map.percentile_range(&depth), want, "selection gives the sorted ranks");
        let (mut differ, mut worst) = (0usize, 0u8);
        for (a, b) in exact.pixels().zip(img.pixels()) {
            let d = (0..3).map(|k| a[k].abs_diff(b[k])).max().unwrap();
            differ += (d > 0) as usize;
            worst = worst.max(d);
        }
        let share = differ as f64 / (w * h) as f64;
        println!("depth colour map: {differ} of {} pixels differ ({:.3}%), by at most {worst}", w * h, 100.0 * share);
        assert!(worst <= 1 && share < 0.02, "{differ} pixels differ, by up to {worst}");
        // Reused buffers give the same image.
        let mut again = RgbImage::new(w, h);
        map.render(&depth, w, h, None, &mut again).unwrap();
        assert!(again == img);
    }

    #[test]
    fn tint_blends_inside_the_mask() {
        let mut img = RgbImage::from_pixel(10, 10, Rgb([100, 100, 100]));
        let mut m = GrayImage::new(4, 4);
        m.put_pixel(1, 1, image::Luma([255]));
        let crop = CropRect { x: 8, y: 8, w: 4, h: 4 }; // partly outside: clipped
        tint_mask(&mut img, &crop, &m, Rgb([200, 0, 0]), 0.5).unwrap();
        assert_eq!(*img.get_pixel(9, 9), Rgb([150, 50, 50]));
        assert_eq!(*img.get_pixel(8, 8), Rgb([100, 100, 100]));
        assert!(tint_mask(&mut img, &CropRect { x: 0, y: 0, w: 3, h: 4 }, &m, BACK, 0.5).is_err());
    }
}
