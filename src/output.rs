//! Files of a processed frame: `<stem>.json` (schema [`crate::pipeline::SCHEMA`]), CSV rows, and the
//! overlays `<stem>_2d.png`, `<stem>_3d.png`, `<stem>_masks.png`, `<stem>_depth.png`. Every file is
//! written atomically (a temporary file, then a rename), the JSON last, so that its presence means the
//! frame is complete.

use crate::error::Error;
use crate::error::Result;
use crate::files::{write_atomic, write_json};
use crate::image_io::{PngCompression, save_rgb_png_with};
use crate::overlay::{self, DepthColourMap};
use crate::pipeline::{FrameInput, FrameOutput, FrameRecord, FruitRecord};
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Header of the per-fruit CSV.
pub const CSV_HEADER: &str = "frame,fruit,score,box_x0,box_y0,box_x1,box_y1,otsu_t,region_px,hull_px,valid_share,\
dx_mm,dy_mm,dz_mm,q0_x_mm,q0_y_mm,q0_z_mm,distance_mm,centre_x_mm,centre_y_mm,centre_z_mm,flags,\
size_mode,fit_rms_px,fit_rms_mm,occluded_share";

fn opt(v: Option<f64>) -> String {
    // Empty for missing and for non-finite values, as the JSON writes null for both.
    v.filter(|x| x.is_finite()).map(|x| format!("{x:.3}")).unwrap_or_default()
}

/// One CSV row (no newline) for a fruit of frame `frame`.
pub fn csv_row(frame: &str, f: &FruitRecord) -> String {
    let l = &f.location;
    let q = l.q0_mm.map(|p| p.map(Some)).unwrap_or([None; 3]);
    let c = l.centre_mm.map(|p| p.map(Some)).unwrap_or([None; 3]);
    // The names the frame JSON uses (`missing_depth_a`), so that both files say the same.
    let mut names: Vec<String> = Vec::new();
    if f.restore.no_depth {
        names.push("no_depth".into());
    }
    names.extend(l.flags.iter().map(|fl| match serde_json::to_value(fl) {
        Ok(serde_json::Value::String(n)) => n,
        _ => format!("{fl:?}"),
    }));
    let flags = names.join(";");
    let cells = format!(
        "{},{:.4},{:.1},{:.1},{:.1},{:.1},{},{},{},{:.4},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        f.index,
        f.score,
        f.bbox.x,
        f.bbox.y,
        f.bbox.x + f.bbox.w,
        f.bbox.y + f.bbox.h,
        f.otsu_t,
        f.region_area_px,
        f.hull_area_px,
        f.restore.valid_share_before,
        opt(l.dx_mm),
        opt(l.dy_mm),
        opt(l.dz_mm),
        opt(q[0]),
        opt(q[1]),
        opt(q[2]),
        opt(l.distance_mm),
        opt(c[0]),
        opt(c[1]),
        opt(c[2]),
        flags,
        match l.size_mode {
            crate::locate::SizeMode::Algorithm1 => "algorithm1",
            crate::locate::SizeMode::Fit => "fit",
        },
        opt(l.fit_rms_px),
        opt(l.fit_rms_mm),
        opt(l.occluded_share)
    );
    // Only the frame's name can hold a comma, a quote or a line break: quoted as RFC 4180 asks.
    format!("{},{cells}", csv_cell(frame))
}

/// One CSV cell as RFC 4180 writes it (by the `csv` crate): quoted when it holds a comma, a quote
/// or a line break, its quotes doubled.
pub fn csv_cell(cell: &str) -> String {
    let mut w = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(Vec::new());
    let bytes = match w.write_record([cell]).and_then(|_| w.flush().map_err(csv::Error::from)) {
        Ok(()) => w.into_inner().unwrap_or_default(),
        Err(_) => return format!("\"{}\"", cell.replace('"', "\"\"")),
    };
    let s = String::from_utf8_lossy(&bytes).into_owned();
    s.strip_suffix('\n').unwrap_or(&s).to_string()
}

/// The paths [`write_frame`] writes for `stem` in `dir`.
pub fn frame_paths(dir: &Path, stem: &str) -> [PathBuf; 6] {
    let stem = output_stem(stem);
    [
        dir.join(format!("{stem}.json")),
        dir.join(format!("{stem}.csv")),
        dir.join(format!("{stem}_2d.png")),
        dir.join(format!("{stem}_3d.png")),
        dir.join(format!("{stem}_masks.png")),
        dir.join(format!("{stem}_depth.png")),
    ]
}

/// The stem of a frame's output files: the frame's own, except that a frame named `summary` (whose
/// JSON would be the run's `summary.json`) gets `summary~`, and a stem already ending in `~` gets one
/// more, so that no two frames and no frame and the run's own files share a name.
///
/// ```
/// use citrus_loc::output::output_stem;
/// assert_eq!(output_stem("f001"), "f001");
/// assert_eq!(output_stem("summary"), "summary~");
/// assert_eq!(output_stem("summary~"), "summary~~");
/// ```
pub fn output_stem(stem: &str) -> std::borrow::Cow<'_, str> {
    if stem == "summary" || stem.ends_with('~') { format!("{stem}~").into() } else { stem.into() }
}

/// Which overlays a frame gets: `all` (the default), `none`, or a comma list of `2d`, `3d`, `masks`,
/// `depth`. The frame JSON and CSV are always written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Overlays {
    /// `<stem>_2d.png`: the boxes and scores.
    pub boxes_2d: bool,
    /// `<stem>_3d.png`: the 3D boxes.
    pub boxes_3d: bool,
    /// `<stem>_masks.png`: I_C and I_O tinted.
    pub masks: bool,
    /// `<stem>_depth.png`: the restored depth as a colour map.
    pub depth: bool,
}

impl Overlays {
    /// Every overlay.
    pub const ALL: Overlays = Overlays { boxes_2d: true, boxes_3d: true, masks: true, depth: true };
    /// No overlay.
    pub const NONE: Overlays = Overlays { boxes_2d: false, boxes_3d: false, masks: false, depth: false };
}

impl Default for Overlays {
    fn default() -> Self {
        Overlays::ALL
    }
}

impl FromStr for Overlays {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s.trim() {
            "all" => return Ok(Overlays::ALL),
            "none" => return Ok(Overlays::NONE),
            _ => {}
        }
        let mut o = Overlays::NONE;
        for part in s.split(',').map(str::trim) {
            match part {
                "2d" => o.boxes_2d = true,
                "3d" => o.boxes_3d = true,
                "masks" => o.masks = true,
                "depth" => o.depth = true,
                _ => {
                    return Err(Error::invalid(format!(
                        "--overlays: unknown overlay {part:?} in {s:?}; expected all, none, or a comma list of 2d, 3d, masks, depth"
                    )));
                }
            }
        }
        Ok(o)
    }
}

/// Writes frame after frame, keeping its image, depth and PNG buffers (and the colour table of the
/// depth overlay) from one frame to the next. The overlays are drawn and encoded on one thread each.
#[derive(Debug, Clone, Default)]
pub struct FrameWriter {
    /// Overlays written.
    pub overlays: Overlays,
    /// PNG compression of the overlays.
    pub png: PngCompression,
    /// Written into the next frame JSON as its `provenance` (the caller sets it per frame).
    pub provenance: Option<serde_json::Value>,
    /// Per overlay (2d, 3d, masks, depth): its image and PNG buffers.
    slots: [(RgbImage, Vec<u8>); 4],
    depth: Vec<f32>,
    colour: DepthColourMap,
}

impl FrameWriter {
    /// A writer of `overlays` with `png` compression.
    pub fn new(overlays: Overlays, png: PngCompression) -> Self {
        FrameWriter { overlays, png, ..Default::default() }
    }

    /// Writes the files of a frame (see [`frame_paths`]); the JSON goes last. Overlays left out are
    /// not touched.
    pub fn write(&mut self, dir: &Path, stem: &str, input: &FrameInput, out: &FrameOutput) -> Result<()> {
        let [json, csv, p2d, p3d, pmask, pdepth] = frame_paths(dir, stem);
        let mut rows = String::from(CSV_HEADER);
        rows.push('\n');
        for f in &out.record.fruits {
            rows.push_str(&csv_row(stem, f));
            rows.push('\n');
        }
        write_atomic(&csv, rows.as_bytes())?;
        let o = self.overlays;
        let png = self.png;
        let [s2d, s3d, smask, sdepth] = &mut self.slots;
        let (depth, colour) = (&mut self.depth, &mut self.colour);
        let results: Vec<Result<()>> = std::thread::scope(|s| {
            let mut handles = Vec::new();
            for (k, (img, buf), path, on) in
                [(0, s2d, &p2d, o.boxes_2d), (1, s3d, &p3d, o.boxes_3d), (2, smask, &pmask, o.masks)]
            {
                if on {
                    handles.push(s.spawn(move || {
                        let img = copy_into(img, input.rgb);
                        match k {
                            0 => draw_2d(img, out),
                            1 => draw_3d(img, out),
                            _ => draw_masks(img, out)?,
                        }
                        save_rgb_png_with(path, img, png, buf)
                    }));
                }
            }
            if o.depth {
                let (img, buf) = sdepth;
                let pdepth = &pdepth;
                handles.push(s.spawn(move || {
                    paste_restored(depth, input, out);
                    let (w, h) = input.rgb.dimensions();
                    colour.render(depth, w, h, None, img)?;
                    save_rgb_png_with(pdepth, img, png, buf)
                }));
            }
            handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
        });
        results.into_iter().collect::<Result<()>>()?;
        match &self.provenance {
            Some(p) => write_json(&json, &FrameRecord { provenance: Some(p.clone()), ..out.record.clone() }),
            None => write_json(&json, &out.record),
        }
    }
}

fn copy_into<'a>(dst: &'a mut RgbImage, src: crate::RgbRef) -> &'a mut RgbImage {
    if dst.dimensions() == src.dimensions() {
        dst.copy_from_slice(src.as_raw());
    } else {
        *dst = src.to_image();
    }
    dst
}

/// Writes every file of a frame, every overlay, with the default compression; the JSON goes last.
pub fn write_frame(dir: &Path, stem: &str, input: &FrameInput, out: &FrameOutput) -> Result<()> {
    FrameWriter::default().write(dir, stem, input, out)
}

/// The frame with every 2D box and its score, and the fitted silhouette ellipse (fit mode).
pub fn overlay_2d(rgb: &RgbImage, out: &FrameOutput) -> RgbImage {
    let mut img = rgb.clone();
    draw_2d(&mut img, out);
    img
}

fn draw_2d(img: &mut RgbImage, out: &FrameOutput) {
    let thick = (img.width() / 960).clamp(1, 3);
    for f in &out.record.fruits {
        overlay::draw_detection(img, &f.bbox, f.score, overlay::BOX_2D);
        // The fitted silhouette ellipse (fit mode).
        if let Some(e) = &f.location.ellipse_px {
            overlay::draw_ellipse(img, e, thick, overlay::ELLIPSE);
        }
    }
}

/// The frame with every located fruit's 3D box (the paper's Fig. 12 colours).
pub fn overlay_3d(rgb: &RgbImage, out: &FrameOutput) -> RgbImage {
    let mut img = rgb.clone();
    draw_3d(&mut img, out);
    img
}

fn draw_3d(img: &mut RgbImage, out: &FrameOutput) {
    for f in &out.record.fruits {
        match &f.location.corners_px {
            Some(p) => overlay::draw_box_3d(img, p, 2),
            None => overlay::draw_box_2d(img, &f.bbox, 1, Rgb([128, 128, 128])),
        }
    }
}

/// The frame with I_C tinted yellow and I_O tinted magenta.
pub fn overlay_masks(rgb: &RgbImage, out: &FrameOutput) -> Result<RgbImage> {
    let mut img = rgb.clone();
    draw_masks(&mut img, out)?;
    Ok(img)
}

fn draw_masks(img: &mut RgbImage, out: &FrameOutput) -> Result<()> {
    for s in &out.segments {
        overlay::tint_mask(img, &s.crop, &s.hull_mask, Rgb([255, 230, 0]), 0.35)?;
        overlay::tint_mask(img, &s.crop, &s.region, Rgb([255, 0, 255]), 0.45)?;
    }
    Ok(())
}

/// The frame's depth into `depth` (reused) with every fruit's restored depth pasted in over I_C.
fn paste_restored(depth: &mut Vec<f32>, input: &FrameInput, out: &FrameOutput) {
    let w = input.rgb.width() as usize;
    depth.clear();
    depth.extend_from_slice(input.depth_mm);
    for (s, r) in out.segments.iter().zip(&out.restored) {
        let cw = s.crop.w as usize;
        for y in 0..s.crop.h as usize {
            let row = (s.crop.y as usize + y) * w + s.crop.x as usize;
            for x in 0..cw {
                let v = r.depth_mm[y * cw + x];
                if v.is_finite() && s.hull_mask.as_raw()[y * cw + x] != 0 {
                    depth[row + x] = v;
                }
            }
        }
    }
}

/// The depth map with every fruit's restored depth pasted in, as a colour map (missing: black).
pub fn overlay_depth(input: &FrameInput, out: &FrameOutput) -> Result<RgbImage> {
    let (w, h) = input.rgb.dimensions();
    let mut depth = Vec::new();
    paste_restored(&mut depth, input, out);
    overlay::depth_colour_map(&depth, w, h, None)
}
