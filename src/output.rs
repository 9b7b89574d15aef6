//! Files of a processed frame: `<stem>.json` (schema [`crate::pipeline::SCHEMA`]), CSV rows, and the
//! overlays `<stem>_2d.png`, `<stem>_3d.png`, `<stem>_masks.png`, `<stem>_depth.png`. Every file is
//! written atomically (a temporary file, then a rename), the JSON last, so that its presence means the
//! frame is complete.

use crate::cli::{write_atomic, write_json};
use crate::error::Result;
use crate::image_io::save_rgb_png;
use crate::locate::BoxPx;
use crate::overlay;
use crate::pipeline::{FrameInput, FrameOutput, FruitRecord};
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

/// Header of the per-fruit CSV.
pub const CSV_HEADER: &str = "frame,fruit,score,box_x0,box_y0,box_x1,box_y1,otsu_t,region_px,hull_px,valid_share,\
dx_mm,dy_mm,dz_mm,q0_x_mm,q0_y_mm,q0_z_mm,distance_mm,centre_x_mm,centre_y_mm,centre_z_mm,flags,\
size_mode,fit_rms_px,fit_rms_mm,occluded_share";

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.3}")).unwrap_or_default()
}

/// One CSV row (no newline) for a fruit of frame `frame`.
pub fn csv_row(frame: &str, f: &FruitRecord) -> String {
    let l = &f.location;
    let q = l.q0_mm.map(|p| p.map(Some)).unwrap_or([None; 3]);
    let c = l.centre_mm.map(|p| p.map(Some)).unwrap_or([None; 3]);
    let flags: Vec<String> = l.flags.iter().map(|fl| format!("{fl:?}")).collect();
    let mut flags = flags.join(";");
    if f.restore.no_depth {
        flags = if flags.is_empty() { "NoDepth".into() } else { format!("NoDepth;{flags}") };
    }
    format!(
        "{frame},{},{:.4},{:.1},{:.1},{:.1},{:.1},{},{},{},{:.4},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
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
    )
}

/// The paths [`write_frame`] writes for `stem` in `dir`.
pub fn frame_paths(dir: &Path, stem: &str) -> [PathBuf; 6] {
    [
        dir.join(format!("{stem}.json")),
        dir.join(format!("{stem}.csv")),
        dir.join(format!("{stem}_2d.png")),
        dir.join(format!("{stem}_3d.png")),
        dir.join(format!("{stem}_masks.png")),
        dir.join(format!("{stem}_depth.png")),
    ]
}

/// Writes every file of a frame; the JSON goes last.
pub fn write_frame(dir: &Path, stem: &str, input: &FrameInput, out: &FrameOutput) -> Result<()> {
    let [json, csv, p2d, p3d, pmask, pdepth] = frame_paths(dir, stem);
    let mut rows = String::from(CSV_HEADER);
    rows.push('\n');
    for f in &out.record.fruits {
        rows.push_str(&csv_row(stem, f));
        rows.push('\n');
    }
    write_atomic(&csv, rows.as_bytes())?;
    save_rgb_png(&p2d, &overlay_2d(input.rgb, out))?;
    save_rgb_png(&p3d, &overlay_3d(input.rgb, out))?;
    save_rgb_png(&pmask, &overlay_masks(input.rgb, out)?)?;
    save_rgb_png(&pdepth, &overlay_depth(input, out)?)?;
    write_json(&json, &out.record)
}

fn box_px(f: &FruitRecord) -> BoxPx {
    BoxPx {
        x0: f.bbox.x as f64,
        y0: f.bbox.y as f64,
        x1: (f.bbox.x + f.bbox.w) as f64,
        y1: (f.bbox.y + f.bbox.h) as f64,
    }
}

/// The frame with every 2D box and its score, and the fitted silhouette ellipse (fit mode).
pub fn overlay_2d(rgb: &RgbImage, out: &FrameOutput) -> RgbImage {
    let mut img = rgb.clone();
    for f in &out.record.fruits {
        overlay::draw_detection(&mut img, &box_px(f), f.score, overlay::BOX_2D);
        if let Some(e) = &f.location.ellipse_px {
            let thick = (img.width() / 960).clamp(1, 3);
            overlay::draw_ellipse(&mut img, e, thick, overlay::ELLIPSE);
        }
    }
    img
}

/// The frame with every located fruit's 3D box (the paper's Fig. 12 colours).
pub fn overlay_3d(rgb: &RgbImage, out: &FrameOutput) -> RgbImage {
    let mut img = rgb.clone();
    for f in &out.record.fruits {
        match &f.location.corners_px {
            Some(p) => overlay::draw_box_3d(&mut img, p, 2),
            None => overlay::draw_box_2d(&mut img, &box_px(f), 1, Rgb([128, 128, 128])),
        }
    }
    img
}

/// The frame with I_C tinted yellow and I_O tinted magenta.
pub fn overlay_masks(rgb: &RgbImage, out: &FrameOutput) -> Result<RgbImage> {
    let mut img = rgb.clone();
    for s in &out.segments {
        overlay::tint_mask(&mut img, &s.crop, &s.hull_mask, Rgb([255, 230, 0]), 0.35)?;
        overlay::tint_mask(&mut img, &s.crop, &s.region, Rgb([255, 0, 255]), 0.45)?;
    }
    Ok(img)
}

/// The depth map with every fruit's restored depth pasted in, as a colour map (missing: black).
pub fn overlay_depth(input: &FrameInput, out: &FrameOutput) -> Result<RgbImage> {
    let (w, h) = input.rgb.dimensions();
    let mut depth = input.depth_mm.to_vec();
    for (s, r) in out.segments.iter().zip(&out.restored) {
        for y in 0..s.crop.h as usize {
            for x in 0..s.crop.w as usize {
                let v = r.depth_mm[y * s.crop.w as usize + x];
                if v.is_finite() && s.hull_mask.as_raw()[y * s.crop.w as usize + x] != 0 {
                    depth[(s.crop.y as usize + y) * w as usize + s.crop.x as usize + x] = v;
                }
            }
        }
    }
    overlay::depth_colour_map(&depth, w, h, None)
}
