//! JPEG decoding with libjpeg-turbo's own code, so that pixels equal OpenCV's `cv2.imread` and
//! Pillow's (both link libjpeg-turbo) bit for bit.
//!
//! The decoder is MozJPEG's libjpeg-turbo-derived C library (crate `mozjpeg-sys`, compiled from source
//! by `cc`, SIMD off: no `nasm`, no system library). Its decompressor is libjpeg-turbo's: accurate
//! integer IDCT (`JDCT_ISLOW`) and "fancy" (triangular) chroma upsampling, the defaults that OpenCV and
//! Pillow keep. libjpeg-turbo's SIMD paths give the same bytes as its C paths for these settings.
//!
//! **EXIF orientation is applied**, as `cv2.imread` does by default (without
//! `IMREAD_IGNORE_ORIENTATION`) and as Pillow's `ImageOps.exif_transpose` does: the returned image
//! is upright, e.g. 6 ("rotate 90 CW") turns a W x H file into an H x W image.
//!
//! **Any libjpeg warning is an error.** A truncated file makes libjpeg insert a fake end of image and
//! fill the rest with grey ("Premature end of JPEG file"); corrupt entropy data is "Corrupt JPEG data";
//! both would give a silently wrong frame, so both are refused with the file's name.

use crate::error::{Error, Result};
use image::RgbImage;
use mozjpeg::{Decompress, Marker};
use mozjpeg_sys as ffi;
use std::os::raw::c_int;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

/// Whether `bytes` start like a JPEG file (SOI marker followed by another marker).
pub fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.len() >= 3 && bytes[0] == 0xFF && bytes[1] == 0xD8 && bytes[2] == 0xFF
}

/// Decodes a JPEG file held in `bytes` (read from `path`, named in errors) to upright 8-bit RGB,
/// exactly as libjpeg-turbo and OpenCV's `imread` do, EXIF orientation applied.
///
/// Images over [`crate::files::MAX_PIXELS`] pixels are refused before any pixel is allocated.
///
/// ```
/// use image::{ImageEncoder, codecs::jpeg::JpegEncoder};
/// let mut bytes = Vec::new();
/// let rgb: Vec<u8> = (0..16 * 8 * 3).map(|i| (i * 7 % 256) as u8).collect();
/// JpegEncoder::new_with_quality(&mut bytes, 90).write_image(&rgb, 16, 8, image::ExtendedColorType::Rgb8).unwrap();
/// let img = citrus_loc::jpeg::decode_rgb(std::path::Path::new("mem.jpg"), &bytes).unwrap();
/// assert_eq!(img.dimensions(), (16, 8));
/// // Cut in half: an error naming the file, not a grey half.
/// let e = citrus_loc::jpeg::decode_rgb(std::path::Path::new("half.jpg"), &bytes[..bytes.len() / 2]).unwrap_err();
/// assert!(e.to_string().contains("half.jpg"), "{e}");
/// ```
pub fn decode_rgb(path: &Path, bytes: &[u8]) -> Result<RgbImage> {
    let out = catch_unwind(AssertUnwindSafe(|| decode_inner(bytes)));
    let (w, h, px, orientation) = match out {
        Ok(Ok(v)) => v,
        Ok(Err(m)) => return Err(Error::file(path, format!("not a readable JPEG: {m}"))),
        Err(payload) => {
            let m = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "libjpeg failed".into());
            return Err(Error::file(path, format!("not a readable JPEG: {m}")));
        }
    };
    let img = RgbImage::from_raw(w, h, px)
        .ok_or_else(|| Error::file(path, format!("JPEG decoder returned a short buffer for {w}x{h}")))?;
    let mut dynimg = image::DynamicImage::ImageRgb8(img);
    if let Some(o) = orientation {
        dynimg.apply_orientation(o);
    }
    Ok(dynimg.into_rgb8())
}

type Decoded = (u32, u32, Vec<u8>, Option<image::metadata::Orientation>);

fn decode_inner(bytes: &[u8]) -> std::result::Result<Decoded, String> {
    let d = Decompress::builder()
        .with_err(strict_error_mgr())
        .with_markers(&[Marker::APP(1)])
        .from_mem(bytes)
        .map_err(|e| e.to_string())?;
    let orientation = d
        .markers()
        .filter(|m| m.marker == Marker::APP(1))
        .find_map(|m| m.data.strip_prefix(b"Exif\0\0"))
        .and_then(image::metadata::Orientation::from_exif_chunk);
    let (w, h) = d.size();
    if w == 0 || h == 0 {
        return Err("image has zero size".into());
    }
    if (w as u64) * (h as u64) > crate::files::MAX_PIXELS {
        return Err(format!("{w}x{h} is more than the limit of {} pixels", crate::files::MAX_PIXELS));
    }
    let mut s = d.rgb().map_err(|e| e.to_string())?;
    let px: Vec<u8> = s.read_scanlines::<u8>().map_err(|e| e.to_string())?;
    if px.len() != w * h * 3 {
        return Err(format!("decoded {} bytes for {w}x{h} RGB", px.len()));
    }
    s.finish().map_err(|e| e.to_string())?;
    Ok((w as u32, h as u32, px, orientation))
}

/// libjpeg's standard error manager with both exits unwinding to [`decode_rgb`]'s `catch_unwind`:
/// errors (`error_exit`) and warnings (`emit_message` at level -1; trace levels >= 0 are ignored).
fn strict_error_mgr() -> ffi::jpeg_error_mgr {
    // SAFETY: jpeg_std_error fills every field of a zeroed jpeg_error_mgr.
    unsafe {
        let mut err: ffi::jpeg_error_mgr = std::mem::zeroed();
        ffi::jpeg_std_error(&mut err);
        err.error_exit = Some(unwind_error);
        err.emit_message = Some(unwind_warning);
        err
    }
}

fn libjpeg_message(cinfo: &mut ffi::jpeg_common_struct) -> String {
    // JMSG_LENGTH_MAX of jerror.h.
    let mut buf = [0u8; 200];
    // SAFETY: format_message writes at most JMSG_LENGTH_MAX bytes, NUL-terminated.
    unsafe {
        if let Some(fmt) = cinfo.err.as_ref().and_then(|e| e.format_message) {
            // The binding types the buffer as `&[u8; 80]`; libjpeg writes up to JMSG_LENGTH_MAX
            // (200) bytes through that pointer, so pass a pointer to 200 bytes.
            type Bound = unsafe extern "C-unwind" fn(&mut ffi::jpeg_common_struct, &[u8; 80]);
            type Fmt = unsafe extern "C-unwind" fn(&mut ffi::jpeg_common_struct, *mut u8);
            let fmt = std::mem::transmute::<Bound, Fmt>(fmt);
            fmt(cinfo, buf.as_mut_ptr());
        }
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

extern "C-unwind" fn unwind_error(cinfo: &mut ffi::jpeg_common_struct) {
    let m = libjpeg_message(cinfo);
    // resume_unwind skips the panic hook: nothing is printed.
    std::panic::resume_unwind(Box::new(m));
}

extern "C-unwind" fn unwind_warning(cinfo: &mut ffi::jpeg_common_struct, level: c_int) {
    if level < 0 {
        let m = libjpeg_message(cinfo);
        std::panic::resume_unwind(Box::new(m));
    }
}
