//! Reading and writing images; every error names the file.

use crate::error::{Error, Result};
use image::{GrayImage, RgbImage};
use std::path::Path;

/// Reads an 8-bit RGB image (PNG, JPEG, TIFF); other colour types are converted.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = image::load_from_memory(&bytes).map_err(|e| Error::file(path, format!("not a readable image: {e}")))?;
    if img.width() == 0 || img.height() == 0 {
        return Err(Error::file(path, "image has zero size"));
    }
    Ok(img.to_rgb8())
}

/// Reads an 8-bit single-channel mask (non-zero = in).
pub fn load_mask(path: &Path) -> Result<GrayImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = image::load_from_memory(&bytes).map_err(|e| Error::file(path, format!("not a readable image: {e}")))?;
    Ok(img.to_luma8())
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
