//! Reading and writing images; every error names the file.

use crate::error::{Error, Result};
use image::{GrayImage, RgbImage};
use std::path::Path;

/// Reads an 8-bit RGB image (PNG, JPEG, TIFF); other colour types are converted.
///
/// The format is sniffed from the content, not the extension. JPEG goes through [`crate::jpeg`]
/// (libjpeg-turbo's decoder: the pixels of OpenCV's `imread`, EXIF orientation applied); the others
/// (PNG, TIFF, BMP) through the `image` crate under its default memory limits, their EXIF
/// orientation applied too. The file must be a regular file under
/// [`crate::files::MAX_IMAGE_BYTES`]; a truncated or corrupt file is an error naming it.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let bytes = crate::files::read_capped(path, crate::files::MAX_IMAGE_BYTES, "image")?;
    if crate::jpeg::is_jpeg(&bytes) {
        return crate::jpeg::decode_rgb(path, &bytes);
    }
    // `into_rgb8` keeps the decoded buffer when it is RGB already (no copy).
    Ok(decode_other(path, &bytes)?.into_rgb8())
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
    // EXIF orientation (a PNG's eXIf chunk, a TIFF's tag) applied as for JPEG and as OpenCV does.
    use image::ImageDecoder;
    let mut dec = r.into_decoder().map_err(err)?;
    let orientation = dec.orientation().map_err(err)?;
    let mut img = image::DynamicImage::from_decoder(dec).map_err(err)?;
    img.apply_orientation(orientation);
    Ok(img)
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
