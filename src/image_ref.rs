//! [`RgbRef`], a borrowed 8-bit RGB frame: the chain reads the caller's pixels where they are (a
//! numpy array, a ROS message buffer, a camera SDK's frame) instead of copying them into an
//! [`image::RgbImage`].
//!
//! ```
//! use citrus_loc::RgbRef;
//! let pixels = vec![0u8; 4 * 3 * 3]; // 4x3, RGB, row-major
//! let frame = RgbRef::new(4, 3, &pixels)?;
//! assert_eq!(frame.dimensions(), (4, 3));
//! let owned = image::RgbImage::new(4, 3);
//! assert_eq!(RgbRef::from(&owned).as_raw(), frame.as_raw());
//! # Ok::<(), citrus_loc::Error>(())
//! ```

use crate::error::{Error, Result};
use image::RgbImage;

/// A borrowed RGB frame: `width x height` pixels of 3 bytes (R, G, B), row-major, no row padding.
/// The default is the empty 0x0 frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RgbRef<'a> {
    width: u32,
    height: u32,
    data: &'a [u8],
}

impl<'a> RgbRef<'a> {
    /// The frame of `data` (`width * height * 3` bytes, RGB order, row-major); an error names the
    /// expected and the actual length.
    pub fn new(width: u32, height: u32, data: &'a [u8]) -> Result<Self> {
        let want = width as u64 * height as u64 * 3;
        if data.len() as u64 != want {
            return Err(Error::size_mismatch(
                format!("RGB bytes of a {width}x{height} frame"),
                format!("{want} (width x height x 3)"),
                data.len(),
            ));
        }
        Ok(RgbRef { width, height, data })
    }

    /// Width (px).
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height (px).
    pub fn height(&self) -> u32 {
        self.height
    }

    /// (width, height) in px.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The pixels, row-major, 3 bytes each.
    pub fn as_raw(&self) -> &'a [u8] {
        self.data
    }

    /// The pixel at (x, y) as [R, G, B]; `x < width`, `y < height` (panics otherwise, as
    /// [`image::ImageBuffer::get_pixel`]).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        assert!(x < self.width && y < self.height, "pixel ({x}, {y}) outside {}x{}", self.width, self.height);
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// The same pixels as an `image` crate buffer (no copy), for its `GenericImageView` functions.
    pub fn as_image(&self) -> image::ImageBuffer<image::Rgb<u8>, &'a [u8]> {
        image::ImageBuffer::from_raw(self.width, self.height, self.data).expect("length checked on construction")
    }

    /// An owned copy.
    pub fn to_image(&self) -> RgbImage {
        RgbImage::from_raw(self.width, self.height, self.data.to_vec()).unwrap_or_default()
    }
}

impl<'a> From<&'a RgbImage> for RgbRef<'a> {
    fn from(img: &'a RgbImage) -> Self {
        RgbRef { width: img.width(), height: img.height(), data: img.as_raw() }
    }
}

impl<'a> From<&&'a RgbImage> for RgbRef<'a> {
    fn from(img: &&'a RgbImage) -> Self {
        RgbRef::from(*img)
    }
}

impl<'a> From<&RgbRef<'a>> for RgbRef<'a> {
    fn from(r: &RgbRef<'a>) -> Self {
        *r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_are_checked_and_pixels_read_in_place() {
        let data: Vec<u8> = (0..5 * 3 * 3).map(|i| i as u8).collect();
        let f = RgbRef::new(5, 3, &data).unwrap();
        assert_eq!(f.pixel(4, 2), [42, 43, 44]);
        assert!(std::ptr::eq(f.as_raw(), &data[..]));
        let e = RgbRef::new(5, 4, &data).unwrap_err().to_string();
        assert!(e.contains("5x4") && e.contains("60") && e.contains("45"), "{e}");
        assert_eq!(f.to_image().as_raw(), &data);
    }
}
