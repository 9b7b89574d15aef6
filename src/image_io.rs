//! Reading and writing images; every error names the file.

use crate::error::{Error, Result};
use image::{GrayImage, RgbImage};
use std::path::Path;

/// Reads an 8-bit RGB image (PNG, JPEG, TIFF); other colour types are converted.
///
/// The format is sniffed from the content, not the extension. JPEG goes through [`crate::jpeg`]
/// (libjpeg-turbo's decoder: the pixels of OpenCV's `imread`, EXIF orientation applied); the others
/// through the `image` crate under its default memory limits. The file must be a regular file under
/// [`crate::files::MAX_IMAGE_BYTES`]; a truncated or corrupt file is an error naming it.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let bytes = crate::files::read_capped(path, crate::files::MAX_IMAGE_BYTES, "image")?;
    if crate::jpeg::is_jpeg(&bytes) {
        return crate::jpeg::decode_rgb(path, &bytes);
    }
    Ok(decode_other(path, &bytes)?.to_rgb8())
}

/// Reads an 8-bit single-channel mask (non-zero = in).
pub fn load_mask(path: &Path) -> Result<GrayImage> {
    let bytes = crate::files::read_capped(path, crate::files::MAX_IMAGE_BYTES, "mask")?;
    if crate::jpeg::is_jpeg(&bytes) {
        return Ok(image::DynamicImage::ImageRgb8(crate::jpeg::decode_rgb(path, &bytes)?).to_luma8());
    }
    Ok(decode_other(path, &bytes)?.to_luma8())
}

/// Decodes a non-JPEG image with the `image` crate under [`image::Limits::default`] and at most
/// [`crate::files::MAX_PIXELS`] pixels.
pub(crate) fn decode_other(path: &Path, bytes: &[u8]) -> Result<image::DynamicImage> {
    let err = |e: image::ImageError| Error::file(path, format!("not a readable image: {e}"));
    let mut r =
        image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().map_err(|e| Error::io(path, e))?;
    r.limits(image::Limits::default());
    let (w, h) = r.into_dimensions().map_err(err)?;
    if w == 0 || h == 0 {
        return Err(Error::file(path, "image has zero size"));
    }
    if (w as u64) * (h as u64) > crate::files::MAX_PIXELS {
        return Err(Error::file(
            path,
            format!("{w}x{h} is more than the limit of {} pixels", crate::files::MAX_PIXELS),
        ));
    }
    let mut r =
        image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().map_err(|e| Error::io(path, e))?;
    r.limits(image::Limits::default());
    r.decode().map_err(err)
}

/// Writes a gray image as PNG, atomically.
pub fn save_gray_png(path: &Path, img: &GrayImage) -> Result<()> {
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .map_err(|e| Error::file(path, format!("PNG encoding: {e}")))?;
    crate::files::write_atomic(path, &buf)
}

/// Writes an RGB image as PNG, atomically.
pub fn save_rgb_png(path: &Path, img: &RgbImage) -> Result<()> {
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .map_err(|e| Error::file(path, format!("PNG encoding: {e}")))?;
    crate::files::write_atomic(path, &buf)
}
