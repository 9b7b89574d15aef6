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
    // `into_rgb8` keeps the decoded buffer when it is RGB already (no copy).
    Ok(img.into_rgb8())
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

/// PNG compression of the overlays: speed against file size; the pixels are the same for all.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum PngCompression {
    /// The `Up` filter and fdeflate's fastest mode (the default): the quickest to encode short of
    /// `none`, files somewhat larger than `adaptive`.
    #[default]
    Fast,
    /// A filter chosen per row and fdeflate's fast mode (what `image` writes by default).
    Adaptive,
    /// A filter chosen per row and zlib level 6: smallest files, slowest.
    Small,
    /// Stored, no compression: largest files.
    None,
}

impl PngCompression {
    fn settings(self) -> (png::DeflateCompression, png::Filter) {
        match self {
            PngCompression::Fast => (png::DeflateCompression::FdeflateUltraFast, png::Filter::Up),
            PngCompression::Adaptive => (png::DeflateCompression::FdeflateUltraFast, png::Filter::Adaptive),
            PngCompression::Small => (png::DeflateCompression::Level(6), png::Filter::Adaptive),
            PngCompression::None => (png::DeflateCompression::NoCompression, png::Filter::NoFilter),
        }
    }
}

/// Encodes an 8-bit RGB image as PNG into `buf` (cleared first; its capacity is reused).
pub fn encode_rgb_png(img: &RgbImage, compression: PngCompression, buf: &mut Vec<u8>) -> Result<()> {
    buf.clear();
    let err = |e: png::EncodingError| Error::invalid(format!("PNG encoding: {e}"));
    let mut enc = png::Encoder::new(&mut *buf, img.width(), img.height());
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let (deflate, filter) = compression.settings();
    enc.set_deflate_compression(deflate);
    enc.set_filter(filter);
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(img.as_raw()).map_err(err)?;
    w.finish().map_err(err)
}

/// Writes an RGB image as PNG with `compression`, atomically, encoding into `buf` (reused).
pub fn save_rgb_png_with(path: &Path, img: &RgbImage, compression: PngCompression, buf: &mut Vec<u8>) -> Result<()> {
    encode_rgb_png(img, compression, buf).map_err(|e| Error::file(path, e.to_string()))?;
    crate::files::write_atomic(path, buf)
}
