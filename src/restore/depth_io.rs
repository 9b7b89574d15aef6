//! Depth maps in and out: 16-bit PNG in millimetres, 32-bit float TIFF and NumPy `.npy` (f32, f64 or
//! u16), with explicit units and scale, and the validity rule of `docs/architecture.md` ("Depth validity").
//!
//! Internally depth is `f32` millimetres, row-major, with `NaN` for every missing pixel. A raw value
//! `r` becomes `r * scale * unit` mm (`unit` = 1 for mm, 1000 for m). Missing: raw 0, NaN, ±inf, raw
//! 65535 for u16 input, and any value outside the [`ValidRange`].

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Units of the raw values of a depth file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum DepthUnits {
    /// Millimetres (the default, and what 16-bit PNGs of RealSense and ZED hold).
    #[default]
    Mm,
    /// Metres.
    M,
}

impl DepthUnits {
    /// Millimetres per raw unit.
    pub fn mm_per_unit(self) -> f64 {
        match self {
            DepthUnits::Mm => 1.0,
            DepthUnits::M => 1000.0,
        }
    }
}

/// The depth that counts as valid, in millimetres: `min_mm < d < max_mm` (both exclusive, so 0 is
/// always missing).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidRange {
    /// Smallest valid depth, exclusive (mm). Default 0.
    pub min_mm: f32,
    /// Largest valid depth, exclusive (mm). Default +inf.
    pub max_mm: f32,
}

impl Default for ValidRange {
    fn default() -> Self {
        ValidRange { min_mm: 0.0, max_mm: f32::INFINITY }
    }
}

impl ValidRange {
    /// Checks that the range is a non-empty interval of non-NaN numbers.
    pub fn check(&self) -> Result<()> {
        if self.min_mm.is_nan() || self.max_mm.is_nan() || self.min_mm >= self.max_mm {
            return Err(Error::invalid(format!(
                "valid depth range must satisfy min < max, got {}..{} mm",
                self.min_mm, self.max_mm
            )));
        }
        Ok(())
    }

    /// Whether `d_mm` is valid depth: finite, non-zero and inside the range.
    #[inline]
    pub fn is_valid(&self, d_mm: f32) -> bool {
        d_mm.is_finite() && d_mm != 0.0 && d_mm > self.min_mm && d_mm < self.max_mm
    }
}

/// Sets every invalid value of `depth_mm` to `NaN` (in place); returns how many pixels are missing.
pub fn sanitize_depth_mm(depth_mm: &mut [f32], range: &ValidRange) -> usize {
    let mut missing = 0;
    for d in depth_mm.iter_mut() {
        if !range.is_valid(*d) {
            *d = f32::NAN;
            missing += 1;
        }
    }
    missing
}

/// The format a depth map was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthFormat {
    /// 16-bit grayscale PNG.
    PngU16,
    /// 32-bit float TIFF.
    TiffF32,
    /// NumPy array of f32.
    NpyF32,
    /// NumPy array of f64.
    NpyF64,
    /// NumPy array of u16.
    NpyU16,
}

/// How to interpret a depth file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthReadOptions {
    /// Units of the raw values (default mm).
    pub units: DepthUnits,
    /// Factor applied to raw values before the unit conversion (default 1; e.g. 0.1 for a sensor
    /// writing tenths of millimetres as u16).
    pub scale: f64,
    /// Valid range, applied after conversion to mm.
    pub valid_range: ValidRange,
}

impl Default for DepthReadOptions {
    fn default() -> Self {
        DepthReadOptions { units: DepthUnits::Mm, scale: 1.0, valid_range: ValidRange::default() }
    }
}

/// A depth map in f32 millimetres, row-major, `NaN` where missing.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` depths in mm, `NaN` = missing.
    pub depth_mm: Vec<f32>,
    /// The format it was read from.
    pub format: DepthFormat,
    /// Number of missing pixels.
    pub missing: usize,
}

impl DepthMap {
    /// Depth at pixel (x, y) in mm (`NaN` when missing). Panics out of bounds.
    pub fn at(&self, x: u32, y: u32) -> f32 {
        self.depth_mm[(y * self.width + x) as usize]
    }

    /// The `width x height` crop whose top-left pixel is (x, y), row-major (mm, `NaN` = missing):
    /// the `depth_mm` of a [`crate::restore::BoxDepth`]. An error when it leaves the map.
    pub fn crop(&self, x: u32, y: u32, width: u32, height: u32) -> Result<Vec<f32>> {
        if width == 0
            || height == 0
            || x.checked_add(width).is_none_or(|e| e > self.width)
            || y.checked_add(height).is_none_or(|e| e > self.height)
        {
            return Err(Error::invalid(format!(
                "crop {width}x{height} at ({x}, {y}) leaves the {}x{} depth map",
                self.width, self.height
            )));
        }
        Ok(crop_plane(&self.depth_mm, self.width, &crate::segment::CropRect { x, y, w: width, h: height }))
    }

    /// [`DepthMap::crop`] of a segmentation crop rectangle.
    pub fn crop_rect(&self, c: &crate::segment::CropRect) -> Result<Vec<f32>> {
        self.crop(c.x, c.y, c.w, c.h)
    }
}

/// The rectangle `c` of a row-major plane `width` values wide (the caller keeps `c` inside it).
pub fn crop_plane(plane: &[f32], width: u32, c: &crate::segment::CropRect) -> Vec<f32> {
    let mut out = Vec::with_capacity(c.w as usize * c.h as usize);
    for row in c.y..c.y + c.h {
        let s = row as usize * width as usize + c.x as usize;
        out.extend_from_slice(&plane[s..s + c.w as usize]);
    }
    out
}

/// Reads a depth map; the format is chosen by the extension (`.png`, `.tif`/`.tiff`, `.npy`).
pub fn read_depth(path: &Path, opts: &DepthReadOptions) -> Result<DepthMap> {
    opts.valid_range.check()?;
    if !(opts.scale.is_finite() && opts.scale > 0.0) {
        return Err(Error::invalid(format!("depth scale must be a positive number, got {}", opts.scale)));
    }
    let ext = path.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
    let bytes = crate::files::read_capped(path, crate::files::MAX_IMAGE_BYTES, "depth map")?;
    let k = opts.scale * opts.units.mm_per_unit();
    let (width, height, format, mut depth_mm) = match ext.as_str() {
        "png" => {
            if opts.units != DepthUnits::Mm {
                return Err(Error::file(
                    path,
                    "a 16-bit depth PNG holds millimetres by its format: units m do not apply \
                     (--depth-units is for TIFF, NPY and bags; for a PNG in other units give --depth-scale F, mm = value x F)",
                ));
            }
            let (w, h, raw) = decode_png_u16(path, &bytes)?;
            (w, h, DepthFormat::PngU16, u16_to_mm(&raw, k))
        }
        "tif" | "tiff" => {
            let (w, h, raw) = decode_tiff_f32(path, &bytes)?;
            (w, h, DepthFormat::TiffF32, raw.iter().map(|&r| (r as f64 * k) as f32).collect())
        }
        "npy" => {
            let arr = decode_npy(&bytes).map_err(|m| Error::file(path, m))?;
            let (h, w) = arr.shape_hw().map_err(|m| Error::file(path, m))?;
            match arr.data {
                NpyData::F32(v) => (w, h, DepthFormat::NpyF32, v.iter().map(|&r| (r as f64 * k) as f32).collect()),
                NpyData::F64(v) => (w, h, DepthFormat::NpyF64, v.iter().map(|&r| (r * k) as f32).collect()),
                NpyData::U16(v) => (w, h, DepthFormat::NpyU16, u16_to_mm(&v, k)),
            }
        }
        _ => {
            return Err(Error::file(
                path,
                format!("unknown depth format '.{ext}' (expected .png (u16 mm), .tif/.tiff (f32) or .npy)"),
            ));
        }
    };
    if width == 0 || height == 0 {
        return Err(Error::file(path, "depth map has zero size"));
    }
    let missing = sanitize_depth_mm(&mut depth_mm, &opts.valid_range);
    Ok(DepthMap { width, height, depth_mm, format, missing })
}

fn u16_to_mm(raw: &[u16], k: f64) -> Vec<f32> {
    raw.iter().map(|&r| if r == 0 || r == u16::MAX { f32::NAN } else { (r as f64 * k) as f32 }).collect()
}

fn decode_png_u16(path: &Path, bytes: &[u8]) -> Result<(u32, u32, Vec<u16>)> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| Error::file(path, format!("not a readable PNG: {e}")))?;
    match img {
        image::DynamicImage::ImageLuma16(g) => {
            let (w, h) = g.dimensions();
            Ok((w, h, g.into_raw()))
        }
        other => Err(Error::file(
            path,
            format!("depth PNG must be 16-bit single-channel (millimetres), got {:?}", other.color()),
        )),
    }
}

fn decode_tiff_f32(path: &Path, bytes: &[u8]) -> Result<(u32, u32, Vec<f32>)> {
    use tiff::decoder::{Decoder, DecodingResult};
    let err = |e: tiff::TiffError| Error::file(path, format!("not a readable TIFF: {e}"));
    let mut dec = Decoder::new(std::io::Cursor::new(bytes)).map_err(err)?;
    let (w, h) = dec.dimensions().map_err(err)?;
    if (w as u64) * (h as u64) > crate::files::MAX_PIXELS {
        return Err(Error::file(
            path,
            format!("TIFF of {w}x{h} is more than the limit of {} pixels", crate::files::MAX_PIXELS),
        ));
    }
    let ct = dec.colortype().map_err(err)?;
    if !matches!(ct, tiff::ColorType::Gray(32) | tiff::ColorType::Gray(64) | tiff::ColorType::Gray(16)) {
        return Err(Error::file(path, format!("depth TIFF must be single-channel float, got {ct:?}")));
    }
    let data: Vec<f32> = match dec.read_image().map_err(err)? {
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::U16(v) => v.into_iter().map(|x| if x == u16::MAX { f32::NAN } else { x as f32 }).collect(),
        _ => {
            return Err(Error::file(path, "depth TIFF must hold f32, f64 or u16 samples"));
        }
    };
    if data.len() != (w as usize) * (h as usize) {
        return Err(Error::file(path, format!("TIFF holds {} samples for {w}x{h}", data.len())));
    }
    Ok((w, h, data))
}

/// Writes a single-channel f32 TIFF (e.g. depth in mm, `NaN` for missing).
pub fn write_tiff_f32(path: &Path, width: u32, height: u32, data: &[f32]) -> Result<()> {
    check_len(data.len(), width, height)?;
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut buf).map_err(|e| Error::file(path, format!("TIFF: {e}")))?;
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(width, height, data)
        .map_err(|e| Error::file(path, format!("TIFF: {e}")))?;
    crate::files::write_atomic(path, buf.get_ref())
}

/// Writes depth in mm as a 16-bit PNG in millimetres: rounded, clamped to 1..65534, missing
/// (`NaN`, non-positive) written as 0.
pub fn write_depth_png_u16(path: &Path, width: u32, height: u32, depth_mm: &[f32]) -> Result<()> {
    check_len(depth_mm.len(), width, height)?;
    let raw: Vec<u16> = depth_mm
        .iter()
        .map(|&d| if d.is_finite() && d > 0.0 { d.round().clamp(1.0, 65534.0) as u16 } else { 0 })
        .collect();
    write_png_u16(path, width, height, raw)
}

/// Writes raw u16 values (depth in mm, 0 = no data) as a 16-bit gray PNG, atomically.
///
/// ```
/// use citrus_loc::restore::depth_io::{DepthReadOptions, read_depth, write_png_u16};
/// let path = std::env::temp_dir().join(format!("citrus-depth-doc-{}.png", std::process::id()));
/// write_png_u16(&path, 3, 1, vec![0, 800, 1200]).unwrap();
/// let d = read_depth(&path, &DepthReadOptions::default()).unwrap();
/// assert_eq!((d.width, d.height), (3, 1));
/// assert!(d.depth_mm[0].is_nan() && d.depth_mm[2] == 1200.0);
/// # std::fs::remove_file(&path).unwrap();
/// ```
pub fn write_png_u16(path: &Path, width: u32, height: u32, raw: Vec<u16>) -> Result<()> {
    check_len(raw.len(), width, height)?;
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, raw)
        .ok_or_else(|| Error::invalid("depth PNG buffer size"))?;
    let mut out = Vec::new();
    image::DynamicImage::ImageLuma16(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(|e| Error::file(path, format!("PNG encoding: {e}")))?;
    crate::files::write_atomic(path, &out)
}

fn check_len(len: usize, width: u32, height: u32) -> Result<()> {
    if len != width as usize * height as usize {
        return Err(Error::invalid(format!("{len} values for a {width}x{height} image")));
    }
    Ok(())
}

/// Checks that a depth map and an RGB frame have the same size (`docs/architecture.md`: depth is aligned to colour).
pub fn check_same_size(depth_wh: (u32, u32), rgb_wh: (u32, u32)) -> Result<()> {
    if depth_wh != rgb_wh {
        return Err(Error::invalid(format!(
            "depth map is {}x{} but the RGB frame is {}x{}: depth must be aligned to colour pixel for pixel",
            depth_wh.0, depth_wh.1, rgb_wh.0, rgb_wh.1
        )));
    }
    Ok(())
}

/// Depth a stereo or RGB-D camera sees in an orchard, mm: about 0.2 to 20 m. The frame's median
/// valid depth outside it means the units are wrong (see [`check_depth_scale`]).
pub const SCENE_DEPTH_MM: std::ops::RangeInclusive<f64> = 200.0..=20_000.0;
/// The width of a citrus, mm: about 30 to 150 mm.
pub const FRUIT_SIZE_MM: std::ops::RangeInclusive<f64> = 30.0..=150.0;
/// How far a box's width at its depth may stray from [`FRUIT_SIZE_MM`] before it counts against
/// the units (a box holds leaves, or half a fruit): a factor of 3 either way, which still tells a
/// 10x error apart.
pub const FRUIT_SIZE_SLACK: f64 = 3.0;

/// What [`check_depth_scale`] found in one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DepthScaleCheck {
    /// Median of the valid depth over the frame, mm (None without valid depth).
    pub median_mm: Option<f64>,
    /// Median over the boxes of a box's larger side at the median depth inside it, mm (None
    /// without a box holding valid depth).
    pub fruit_mm: Option<f64>,
    /// None when the depth is plausible as it is; else the factor that makes both the median and
    /// the fruit plausible (1000: the values look like metres read as mm; 10: centimetres;
    /// 0.001: mm read as metres), or `Some(NaN)` when no factor of ten does.
    pub factor: Option<f64>,
}

impl DepthScaleCheck {
    /// Whether the depth looks right as it is (or could not be judged).
    pub fn plausible(&self) -> bool {
        self.factor.is_none()
    }

    /// What is wrong, in words, e.g. "median depth 0.81 mm and fruit about 0.06 mm wide, where a
    /// camera sees 0.2 to 20 m and citrus are 30 to 150 mm: the values look like metres
    /// (x1000)". Empty when plausible.
    pub fn describe(&self) -> String {
        let Some(f) = self.factor else { return String::new() };
        let fruit = self.fruit_mm.map(|v| format!(" and fruit about {v:.3} mm wide")).unwrap_or_default();
        let median = self.median_mm.unwrap_or(f64::NAN);
        let seen = format!(
            "median depth {median:.3} mm{fruit}, where a camera sees {}..{} m and citrus are {}..{} mm",
            SCENE_DEPTH_MM.start() / 1000.0,
            SCENE_DEPTH_MM.end() / 1000.0,
            FRUIT_SIZE_MM.start(),
            FRUIT_SIZE_MM.end()
        );
        let cause = match f {
            f if f.is_nan() => "no factor of ten makes both plausible".to_string(),
            1000.0 => "the values look like metres read as millimetres (x1000)".to_string(),
            0.001 => "the values look like millimetres read as metres (x0.001)".to_string(),
            10.0 => "the values look like centimetres (x10)".to_string(),
            f => format!("the values look {f}x too small"),
        };
        format!("{seen}: {cause}")
    }
}

/// The median of the valid (finite, positive) values, or None.
fn median_valid(values: impl Iterator<Item = f32>) -> Option<f64> {
    let mut v: Vec<f32> = values.filter(|d| d.is_finite() && *d > 0.0).collect();
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m as f64)
}

/// Checks depth in mm (row-major, `width` wide, NaN = missing) against the scene a camera sees: the
/// frame's median valid depth against [`SCENE_DEPTH_MM`] and, for each box, its larger side at
/// the box's median depth (`side_px * z / fx_px`) against [`FRUIT_SIZE_MM`] (within
/// [`FRUIT_SIZE_SLACK`]). A pure function: the CLI, the Python bindings and a live node call it on
/// each frame after detection.
///
/// ```
/// use citrus_loc::rect::PixelBox;
/// use citrus_loc::restore::depth_io::check_depth_scale;
/// // A 60 px fruit at 0.9 m with fx 900 px is 60 mm wide; the same values in metres are not.
/// let mm = vec![900.0f32; 100 * 100];
/// let boxes = [PixelBox::from_edges(20.0, 20.0, 80.0, 80.0)];
/// assert!(check_depth_scale(&mm, 100, &boxes, 900.0).plausible());
/// let m: Vec<f32> = mm.iter().map(|d| d / 1000.0).collect();
/// assert_eq!(check_depth_scale(&m, 100, &boxes, 900.0).factor, Some(1000.0));
/// ```
pub fn check_depth_scale(depth_mm: &[f32], width: u32, boxes: &[crate::rect::PixelBox], fx_px: f64) -> DepthScaleCheck {
    let median_mm = median_valid(depth_mm.iter().copied());
    let w = width.max(1) as usize;
    let h = depth_mm.len() / w;
    let sizes: Vec<f32> = boxes
        .iter()
        .filter_map(|b| {
            let (x0, y0) = (b.x.max(0.0) as usize, b.y.max(0.0) as usize);
            let (x1, y1) = (((b.x + b.w).max(0.0) as usize).min(w), ((b.y + b.h).max(0.0) as usize).min(h));
            let inside = (y0..y1).flat_map(|y| depth_mm[y * w + x0.min(x1)..y * w + x1].iter().copied());
            let z = median_valid(inside)?;
            Some((b.w.max(b.h) as f64 * z / fx_px) as f32)
        })
        .collect();
    let fruit_mm = median_valid(sizes.into_iter());
    let fits = |f: f64| {
        median_mm.is_none_or(|m| SCENE_DEPTH_MM.contains(&(m * f)))
            && fruit_mm.is_none_or(|s| {
                (FRUIT_SIZE_MM.start() / FRUIT_SIZE_SLACK..=FRUIT_SIZE_MM.end() * FRUIT_SIZE_SLACK).contains(&(s * f))
            })
    };
    let factor = if median_mm.is_none() || !fx_px.is_finite() || fits(1.0) {
        None
    } else {
        // The common causes first: metres, centimetres, mm read as metres, tenths of mm.
        Some([1000.0, 10.0, 0.001, 0.1, 100.0, 0.01].into_iter().find(|&f| fits(f)).unwrap_or(f64::NAN))
    };
    DepthScaleCheck { median_mm, fruit_mm, factor }
}

/// Element data of a NumPy array.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `<f4`.
    F32(Vec<f32>),
    /// `<f8`.
    F64(Vec<f64>),
    /// `<u2`.
    U16(Vec<u16>),
}

/// A NumPy array (C order after decoding).
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its elements, row-major.
    pub data: NpyData,
}

impl NpyArray {
    /// (height, width) of a 2-D array, or of a 3-D array with one channel.
    pub fn shape_hw(&self) -> std::result::Result<(u32, u32), String> {
        let (h, w) = match self.shape.as_slice() {
            [h, w] => (*h, *w),
            [h, w, 1] => (*h, *w),
            s => {
                return Err(format!("depth array must be 2-D (height, width), got shape {s:?}"));
            }
        };
        let h = u32::try_from(h).map_err(|_| "array too large".to_string())?;
        let w = u32::try_from(w).map_err(|_| "array too large".to_string())?;
        Ok((h, w))
    }
}

/// Decodes a `.npy` file (any format version; `<f4`, `<f8`, `<u2` and their big-endian forms;
/// Fortran order is transposed to C order). The data must be all there: a shape larger than the
/// file is an error, checked before anything is allocated.
pub fn decode_npy(bytes: &[u8]) -> std::result::Result<NpyArray, String> {
    let mut body: &[u8] = bytes;
    let header = npyz::NpyHeader::from_reader(&mut body).map_err(|e| format!("not a readable .npy file ({e})"))?;
    let npy = npyz::NpyFile::with_header(header, body);
    let shape: Vec<usize> = npy
        .shape()
        .iter()
        .map(|&d| usize::try_from(d))
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| "shape overflows".to_string())?;
    let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or("shape overflows")?;
    if count as u64 > crate::files::MAX_PIXELS {
        return Err(format!("shape {shape:?} is more than the limit of {} values", crate::files::MAX_PIXELS));
    }
    let descr = npy.dtype().descr();
    // npyz gives the descr as Python writes it, quotes included (`'<f4'`).
    let kind = descr.trim_matches(['\'', '"']).trim_start_matches(['<', '>', '|', '=']);
    let size = match kind {
        "f4" => 4,
        "f8" => 8,
        "u2" => 2,
        k => return Err(format!("unsupported .npy dtype '{k}' (expected f4, f8 or u2)")),
    };
    let need = count.checked_mul(size).ok_or("shape overflows")?;
    if body.len() < need {
        return Err(format!("truncated .npy data: {} bytes for {count} elements of {size} bytes", body.len()));
    }
    let fortran = npy.order() == npyz::Order::Fortran;
    let read = |e: std::io::Error| format!("unreadable .npy data ({e})");
    let mut data = match kind {
        "f4" => NpyData::F32(npy.into_vec::<f32>().map_err(read)?),
        "f8" => NpyData::F64(npy.into_vec::<f64>().map_err(read)?),
        _ => NpyData::U16(npy.into_vec::<u16>().map_err(read)?),
    };
    if fortran && shape.len() >= 2 {
        // Reverse-order strides: element (i0, i1, ...) sits at i0 + d0 * (i1 + d1 * ...).
        let idx = fortran_to_c_index(&shape);
        data = match data {
            NpyData::F32(v) => NpyData::F32(idx.iter().map(|&i| v[i]).collect()),
            NpyData::F64(v) => NpyData::F64(idx.iter().map(|&i| v[i]).collect()),
            NpyData::U16(v) => NpyData::U16(idx.iter().map(|&i| v[i]).collect()),
        };
    }
    Ok(NpyArray { shape, data })
}

fn fortran_to_c_index(shape: &[usize]) -> Vec<usize> {
    let n: usize = shape.iter().product();
    let mut out = Vec::with_capacity(n);
    let mut coord = vec![0usize; shape.len()];
    for _ in 0..n {
        let mut off = 0;
        let mut stride = 1;
        for (c, d) in coord.iter().zip(shape) {
            off += c * stride;
            stride *= d;
        }
        out.push(off);
        for ax in (0..shape.len()).rev() {
            coord[ax] += 1;
            if coord[ax] < shape[ax] {
                break;
            }
            coord[ax] = 0;
        }
    }
    out
}

/// Encodes a C-order array as `.npy` (little-endian, the data aligned as NumPy aligns it).
fn encode_npy<T: npyz::AutoSerialize + Copy>(shape: &[usize], data: &[T], order: npyz::Order) -> Vec<u8> {
    use npyz::WriterBuilder;
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut out = Vec::new();
    // Writing to a Vec cannot fail.
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&shape)
        .order(order)
        .writer(&mut out)
        .begin_nd()
        .expect("npy header into a Vec");
    w.extend(data.iter().copied()).expect("npy data into a Vec");
    w.finish().expect("npy into a Vec");
    out
}

/// Encodes a C-order f32 array as `.npy` (little-endian `<f4`).
pub fn encode_npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    encode_npy(shape, data, npyz::Order::C)
}

/// Encodes a C-order f64 array as `.npy` (little-endian `<f8`).
pub fn encode_npy_f64(shape: &[usize], data: &[f64]) -> Vec<u8> {
    encode_npy(shape, data, npyz::Order::C)
}

/// Writes a `height x width` f32 image as `.npy`, atomically.
pub fn write_npy_f32(path: &Path, width: u32, height: u32, data: &[f32]) -> Result<()> {
    check_len(data.len(), width, height)?;
    crate::files::write_atomic(path, &encode_npy_f32(&[height as usize, width as usize], data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_roundtrip_f32_f64() {
        let d = [1.0f32, f32::NAN, 3.5, -2.0, 0.0, 1e6];
        let a = decode_npy(&encode_npy_f32(&[2, 3], &d)).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        let NpyData::F32(v) = a.data else { panic!("dtype") };
        assert_eq!(v.len(), 6);
        assert!(v[1].is_nan());
        assert_eq!(v[5], 1e6);
        let e = [0.5f64, 2.25];
        let b = decode_npy(&encode_npy_f64(&[1, 2], &e)).unwrap();
        assert_eq!(b.data, NpyData::F64(e.to_vec()));
        // The data starts on a 64-byte boundary.
        assert_eq!((encode_npy_f32(&[2, 3], &d).len() - 24) % 64, 0);
    }

    #[test]
    fn npy_fortran_order_is_transposed() {
        // A 2x3 array [[1,2,3],[4,5,6]] stored column-major: 1 4 2 5 3 6.
        let bytes = encode_npy(&[2, 3], &[1.0f64, 4.0, 2.0, 5.0, 3.0, 6.0], npyz::Order::Fortran);
        let a = decode_npy(&bytes).unwrap();
        assert_eq!(a.data, NpyData::F64(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
    }

    #[test]
    fn npy_rejects_garbage() {
        assert!(decode_npy(b"hello").is_err());
        assert!(decode_npy(&encode_npy(&[1], &[0i64], npyz::Order::C)).is_err());
        // A header that claims more data than the file holds.
        let mut big = encode_npy_f32(&[1, 4], &[1.0; 4]);
        // Every digit of the shape (npyz's spacing varies by version) becomes a 9.
        let at = big.windows(8).position(|w| w == b"'shape':").unwrap();
        let end = at + big[at..].iter().position(|&c| c == b')').unwrap();
        big[at..end].iter_mut().filter(|c| c.is_ascii_digit()).for_each(|c| *c = b'9');
        let e = decode_npy(&big).unwrap_err();
        assert!(e.contains("truncated"), "{e}");
        let mut t = encode_npy_f32(&[4, 4], &[1.0; 16]);
        t.truncate(t.len() - 3);
        assert!(decode_npy(&t).is_err());
    }

    #[test]
    fn validity_rules() {
        let r = ValidRange { min_mm: 100.0, max_mm: 2000.0 };
        for (d, ok) in [
            (0.0, false),
            (f32::NAN, false),
            (f32::INFINITY, false),
            (-5.0, false),
            (100.0, false),
            (150.0, true),
            (2500.0, false),
        ] {
            assert_eq!(r.is_valid(d), ok, "{d}");
        }
        assert!(ValidRange { min_mm: 5.0, max_mm: 1.0 }.check().is_err());
        assert_eq!(u16_to_mm(&[0, 65535, 1000], 1.0)[2], 1000.0);
        assert!(u16_to_mm(&[0, 65535, 1000], 1.0)[1].is_nan());
    }

    #[test]
    fn crops() {
        let m = DepthMap {
            width: 4,
            height: 3,
            depth_mm: (0..12).map(|v| v as f32).collect(),
            format: DepthFormat::NpyF32,
            missing: 0,
        };
        assert_eq!(m.crop(1, 1, 2, 2).unwrap(), vec![5.0, 6.0, 9.0, 10.0]);
        assert_eq!(m.crop(0, 0, 4, 3).unwrap(), m.depth_mm);
        assert!(m.crop(3, 0, 2, 1).is_err());
        assert!(m.crop(0, 0, 0, 1).is_err());
        assert!(m.crop(u32::MAX, 0, 2, 1).is_err());
    }

    #[test]
    fn size_check() {
        assert!(check_same_size((640, 480), (640, 480)).is_ok());
        assert!(check_same_size((640, 480), (1280, 720)).is_err());
    }
}
