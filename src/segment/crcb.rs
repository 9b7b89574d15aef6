//! Cr-Cb chromatic map, the CPU mirror of `shaders/crcb.wgsl`.
//!
//! RGB to YCrCb exactly as OpenCV's `COLOR_RGB2YCrCb` for 8-bit input (BT.601, 14-bit fixed point,
//! offset 128, rounding by adding `1 << 13` before the shift), then `M = clamp(Cr - Cb, 0, 255)`; and
//! its shade-normalised form (the segmentation's default), `min(255, M * 255 / max(R, G, B, 32))`.

use image::GrayImage;

/// Fixed-point weight of R in Y (OpenCV `R2Y`).
pub const R2Y: i32 = 4899;
/// Fixed-point weight of G in Y (OpenCV `G2Y`).
pub const G2Y: i32 = 9617;
/// Fixed-point weight of B in Y (OpenCV `B2Y`).
pub const B2Y: i32 = 1868;
/// Fixed-point weight of (R - Y) in Cr (OpenCV `YCRI`).
pub const CR_W: i32 = 11682;
/// Fixed-point weight of (B - Y) in Cb (OpenCV `YCBI`).
pub const CB_W: i32 = 9241;
/// Fixed-point shift.
pub const SHIFT: i32 = 14;
/// Least brightness the shade-normalised map divides by (dark pixels are not lifted past this).
pub const SHADE_FLOOR: i32 = 32;

#[inline]
fn descale(x: i32) -> i32 {
    (x + (1 << (SHIFT - 1))) >> SHIFT
}

/// (Y, Cr, Cb) of one 8-bit RGB pixel, bit-identical to `cv2.cvtColor(.., COLOR_RGB2YCrCb)`.
#[inline]
pub fn ycrcb_from_rgb(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let y = descale(r * R2Y + g * G2Y + b * B2Y);
    let delta = 128 << SHIFT;
    let cr = descale((r - y) * CR_W + delta);
    let cb = descale((b - y) * CB_W + delta);
    (y.clamp(0, 255) as u8, cr.clamp(0, 255) as u8, cb.clamp(0, 255) as u8)
}

/// `M = clamp(Cr - Cb, 0, 255)` of one pixel.
#[inline]
pub fn crcb_pixel(r: u8, g: u8, b: u8) -> u8 {
    let (_, cr, cb) = ycrcb_from_rgb(r, g, b);
    (cr as i32 - cb as i32).clamp(0, 255) as u8
}

/// M (`crcb_pixel`, without the shade normalisation) of the pixels of `crop` in `rgb`, crop-sized.
/// Linear in the colour, so a blurred edge's middle is where it crosses half way between its sides.
///
/// ```
/// use citrus_loc::rect::CropRect;
/// use citrus_loc::segment::crcb::{crcb_of_crop, crcb_pixel};
/// let frame = image::RgbImage::from_fn(8, 6, |x, _| {
///     if x < 4 { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 120, 40]) }
/// });
/// let m = crcb_of_crop(&frame, CropRect { x: 2, y: 1, w: 4, h: 3 });
/// assert_eq!(m.dimensions(), (4, 3));
/// assert_eq!(m.get_pixel(1, 0)[0], crcb_pixel(240, 130, 20));
/// assert_eq!(m.get_pixel(2, 2)[0], crcb_pixel(40, 120, 40));
/// ```
pub fn crcb_of_crop<'f>(rgb: impl Into<crate::RgbRef<'f>>, crop: crate::rect::CropRect) -> GrayImage {
    let rgb = rgb.into();
    let (w, h) = rgb.dimensions();
    GrayImage::from_fn(crop.w, crop.h, |x, y| {
        let (fx, fy) = (crop.x + x, crop.y + y);
        // A crop lies in its frame; 0 (no fruit colour) past the edge all the same.
        let [r, g, b] = if fx < w && fy < h { rgb.pixel(fx, fy) } else { [0, 0, 0] };
        image::Luma([crcb_pixel(r, g, b)])
    })
}

/// Green's share of the way from the lower of green and blue to red, in fifteenths, that the colour
/// proposals take as a ripe citrus's hue at most (about 44 degrees: orange-yellow).
pub const MAX_HUE_SHARE: i32 = 11;

/// Whether a pixel's hue is the colour proposals' fruit colour: red leads green, and green lies at
/// most [`MAX_HUE_SHARE`] fifteenths of the way from the lower of green and blue to red. Yellow-green
/// leaves, foliage and sky fail.
///
/// ```
/// use citrus_loc::segment::crcb::fruit_hue;
/// assert!(fruit_hue(240, 130, 20)); // orange
/// assert!(!fruit_hue(150, 160, 40)); // a yellow-green leaf
/// assert!(!fruit_hue(205, 185, 40)); // a yellow leaf: red leads, but the hue is about 50 degrees
/// ```
#[inline]
pub fn fruit_hue(r: u8, g: u8, b: u8) -> bool {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let lo = g.min(b);
    r > g && 15 * (g - lo) <= MAX_HUE_SHARE * (r - lo)
}

/// The shade-normalised map of one pixel: `min(255, M * 255 / max(R, G, B, SHADE_FLOOR))` where red
/// leads green, else 0. Cr - Cb scales with the light; divided by the brightness, peel in a leaf's or
/// a neighbour's shadow keeps the value of lit peel, so that Otsu's threshold parts fruit from leaves,
/// not light from shade. A yellow-green leaf over a fruit has a Cr - Cb near the fruit's, but green
/// leads in it; the gate is looser than [`fruit_hue`], so that no yellow-orange peel is cut.
///
/// ```
/// use citrus_loc::segment::crcb::{crcb_pixel, shaded_pixel};
/// // The same orange at full light and at 40%: M drops with the light, the shaded map does not.
/// assert_eq!(crcb_pixel(240, 130, 20), 137);
/// assert!(crcb_pixel(96, 52, 8) < 80);
/// assert!(shaded_pixel(96, 52, 8).abs_diff(shaded_pixel(240, 130, 20)) <= 8);
/// // A yellow-green leaf: a Cr - Cb of 63, no fruit.
/// assert_eq!((crcb_pixel(150, 160, 40), shaded_pixel(150, 160, 40)), (63, 0));
/// ```
#[inline]
pub fn shaded_pixel(r: u8, g: u8, b: u8) -> u8 {
    if r <= g {
        return 0;
    }
    let v = (r.max(g).max(b) as i32).max(SHADE_FLOOR);
    (crcb_pixel(r, g, b) as i32 * 255 / v).min(255) as u8
}

/// The map of a whole RGB image, plain (`shaded` false, [`crcb_pixel`]) or shade-normalised
/// ([`shaded_pixel`]).
pub fn chroma_from_rgb<'f>(rgb: impl Into<crate::RgbRef<'f>>, shaded: bool) -> GrayImage {
    let rgb = rgb.into();
    if !shaded {
        return crcb_from_rgb(rgb);
    }
    let mut out = GrayImage::new(rgb.width(), rgb.height());
    for (o, p) in out.iter_mut().zip(rgb.as_raw().chunks_exact(3)) {
        *o = shaded_pixel(p[0], p[1], p[2]);
    }
    out
}

/// The Cr-Cb map of a whole RGB image.
pub fn crcb_from_rgb<'f>(rgb: impl Into<crate::RgbRef<'f>>) -> GrayImage {
    let rgb = rgb.into();
    let mut out = GrayImage::new(rgb.width(), rgb.height());
    crcb_from_rgb_mut(rgb, &mut out);
    out
}

/// In-place form of [`crcb_from_rgb`]: `out` must have the size of `rgb`.
pub fn crcb_from_rgb_mut<'f>(rgb: impl Into<crate::RgbRef<'f>>, out: &mut GrayImage) {
    let rgb = rgb.into();
    assert_eq!(rgb.dimensions(), out.dimensions(), "crcb_from_rgb_mut: size mismatch");
    for (o, p) in out.as_mut().iter_mut().zip(rgb.as_raw().chunks_exact(3)) {
        *o = crcb_pixel(p[0], p[1], p[2]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_pixels() {
        // Values checked against cv2.cvtColor(np.uint8([[[r,g,b]]]), cv2.COLOR_RGB2YCrCb).
        assert_eq!(ycrcb_from_rgb(0, 0, 0), (0, 128, 128));
        assert_eq!(ycrcb_from_rgb(255, 255, 255), (255, 128, 128));
        assert_eq!(ycrcb_from_rgb(255, 0, 0), (76, 255, 85));
        assert_eq!(ycrcb_from_rgb(0, 0, 255), (29, 107, 255));
        assert_eq!(crcb_pixel(255, 128, 0), 159);
        assert_eq!(crcb_pixel(0, 255, 0), 0);
    }

    #[test]
    fn shaded_pixels() {
        // min(255, M * 255 / max(R, G, B, 32)), worked by hand from the M above.
        assert_eq!((crcb_pixel(240, 130, 20), shaded_pixel(240, 130, 20)), (137, 145));
        assert_eq!((crcb_pixel(96, 52, 8), shaded_pixel(96, 52, 8)), (55, 146));
        // Below the floor the divisor is 32: M = 12 gives 12 * 255 / 32.
        assert_eq!((crcb_pixel(20, 10, 2), shaded_pixel(20, 10, 2)), (12, 95));
        assert_eq!(shaded_pixel(255, 0, 0), 170);
        assert_eq!(shaded_pixel(0, 255, 0), 0);
        let img =
            image::RgbImage::from_fn(3, 1, |x, _| image::Rgb([[240, 130, 20], [96, 52, 8], [0, 0, 0]][x as usize]));
        assert_eq!(chroma_from_rgb(&img, true).into_raw(), vec![145, 146, 0]);
        assert_eq!(chroma_from_rgb(&img, false).into_raw(), vec![137, 55, 0]);
    }
}
