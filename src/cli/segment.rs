//! `citrus-loc segment`: the fruit region of every box of one frame.

use crate::cli::print_json;
use citrus_loc::backend::Backend;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::write_json;
use citrus_loc::image_io::{load_rgb, save_gray_png};
use citrus_loc::segment::{BoxItem, ChromaMap, CropRect, PixelBox, SegmentParams, Segmenter};
use image::RgbImage;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// `citrus-loc segment` arguments.
#[derive(Debug, clap::Args)]
pub struct SegmentArgs {
    /// RGB image (PNG, JPEG, TIFF). Without it, a built-in generated frame with three fruit is used.
    #[arg(long)]
    pub rgb: Option<PathBuf>,
    /// Boxes as JSON: `[{"x":..,"y":..,"w":..,"h":..}, ...]` in pixels (required with --rgb).
    #[arg(long)]
    pub boxes: Option<PathBuf>,
    /// Output folder: segment.json and per box the map M, I_O and I_C as PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Backend: auto (GPU if an adapter exists), gpu, cpu.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// Margin around each box, as a fraction of its size per side.
    #[arg(long, default_value_t = 0.10)]
    pub margin: f32,
    /// Keep every component instead of the largest.
    #[arg(long)]
    pub keep_all: bool,
    /// Do not fill holes.
    #[arg(long)]
    pub no_fill_holes: bool,
    /// The map thresholded: `shaded` (Cr - Cb over the brightness, the default) or `crcb` (the paper's,
    /// equal to OpenCV).
    #[arg(long, value_enum, default_value_t = ChromaArg::Shaded)]
    pub chroma: ChromaArg,
    /// Keep the whole main region where it holds parts of several fruit (default: the box's own).
    #[arg(long)]
    pub no_isolate: bool,
}

/// `--chroma`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ChromaArg {
    /// Cr - Cb divided by the brightness (peel in shade keeps its value).
    Shaded,
    /// The paper's Cr - Cb, equal to OpenCV.
    Crcb,
}

/// One box of `segment.json`.
#[derive(Debug, Serialize)]
pub struct BoxReport {
    /// Index in the input list.
    pub index: usize,
    /// The box as given, px.
    pub bbox: PixelBox,
    /// The crop every PNG covers, frame px.
    pub crop: CropRect,
    /// Otsu threshold on M (foreground is M > t).
    pub t: u8,
    /// Pixels in I_O.
    pub region_area: u32,
    /// Pixels in I_C.
    pub hull_area: u32,
    /// Hull vertices in frame px.
    pub hull: Vec<[i32; 2]>,
    /// File names of M, I_O and I_C in the output folder.
    pub crcb_png: String,
    /// I_O.
    pub region_png: String,
    /// I_C.
    pub hull_png: String,
}

/// `segment.json`.
#[derive(Debug, Serialize)]
pub struct SegmentReport {
    /// Input image, or "built-in".
    pub rgb: String,
    /// The GPU or the CPU (`"gpu"` / `"cpu"`).
    pub backend: citrus_loc::backend::BackendKind,
    /// Adapter name.
    pub adapter: String,
    /// Wall time of the batch, ms.
    pub time_ms: f64,
    /// Per box.
    pub boxes: Vec<BoxReport>,
}

/// A box as the file gives it, before the values are checked to fit `f32`.
#[derive(serde::Deserialize)]
struct RawBox {
    x: f64,
    y: f64,
    w: f64,
    h: f64,
    /// A detector's confidence, when the file has one: 0..1.
    #[serde(default)]
    score: Option<f64>,
}

/// Reads a boxes file: a JSON list of `{"x","y","w","h"}` in pixels. A value too large for a 32-bit
/// float (which would become infinite) is an error naming the box and the field.
pub fn load_boxes(path: &Path) -> Result<Vec<PixelBox>> {
    let s = citrus_loc::files::read_capped_string(path, citrus_loc::files::MAX_TEXT_BYTES, "boxes JSON")?;
    let raw: Vec<RawBox> = serde_json::from_str(&s)
        .map_err(|e| Error::file(path, format!("expected [{{\"x\":..,\"y\":..,\"w\":..,\"h\":..}}, ...]: {e}")))?;
    raw.iter()
        .enumerate()
        .map(|(i, b)| {
            let f = |name: &str, v: f64| {
                let v32 = v as f32;
                if v32.is_finite() {
                    Ok(v32)
                } else {
                    Err(Error::file(
                        path,
                        format!("box {i}: {name} = {v:e} px; expected a finite number of pixels below {:e}", f32::MAX),
                    ))
                }
            };
            if let Some(s) = b.score
                && !(0.0..=1.0).contains(&s)
            {
                return Err(Error::file(path, format!("box {i}: score = {s}; expected a confidence in 0..1")));
            }
            Ok(PixelBox { x: f("x", b.x)?, y: f("y", b.y)?, w: f("w", b.w)?, h: f("h", b.h)? })
        })
        .collect()
}

/// The built-in frame: 640x480, leaves and three orange fruit, with boxes around the fruit.
pub fn builtin_frame() -> (RgbImage, Vec<PixelBox>) {
    let fruit = [(160.0f32, 200.0f32, 60.0f32), (400.0, 150.0, 45.0), (470.0, 340.0, 70.0)];
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as u32
    };
    let img = RgbImage::from_fn(640, 480, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        for &(cx, cy, r) in &fruit {
            let d2 = (xf - cx).powi(2) + (yf - cy).powi(2);
            if d2 <= r * r {
                let shade = 1.0 - 0.35 * (d2 / (r * r));
                let n = (rnd() % 20) as f32;
                return image::Rgb([(235.0 * shade + n).min(255.0) as u8, (140.0 * shade + n) as u8, (20.0 + n) as u8]);
            }
        }
        let leaf = ((xf * 0.05).sin() * (yf * 0.07).cos() * 40.0) as i32;
        let n = (rnd() % 30) as i32;
        image::Rgb([
            (40 + n + leaf / 2).clamp(0, 255) as u8,
            (110 + leaf + n).clamp(0, 255) as u8,
            (35 + n).clamp(0, 255) as u8,
        ])
    });
    let boxes = fruit.iter().map(|&(cx, cy, r)| PixelBox { x: cx - r, y: cy - r, w: 2.0 * r, h: 2.0 * r }).collect();
    (img, boxes)
}

/// Runs `segment`.
pub fn segment(a: &SegmentArgs, json: bool) -> Result<()> {
    if !(a.margin.is_finite() && (0.0..=10.0).contains(&a.margin)) {
        return Err(Error::invalid(format!("--margin {}: expected a fraction of the box in 0..=10", a.margin)));
    }
    let (frame, boxes, name) = match (&a.rgb, &a.boxes) {
        (Some(rgb), Some(b)) => (load_rgb(rgb)?, load_boxes(b)?, rgb.display().to_string()),
        (Some(_), None) => return Err(Error::invalid("--rgb needs --boxes")),
        (None, _) => {
            let (f, b) = builtin_frame();
            (f, b, "built-in".to_string())
        }
    };
    let params = SegmentParams {
        margin: a.margin,
        keep_all: a.keep_all,
        fill_holes: !a.no_fill_holes,
        chroma: match a.chroma {
            ChromaArg::Shaded => ChromaMap::Shaded,
            ChromaArg::Crcb => ChromaMap::CrCb,
        },
        isolate: !a.no_isolate,
        ..Default::default()
    };
    let seg = Segmenter::new(a.backend)?;
    let items: Vec<BoxItem> = boxes.iter().map(|&bbox| BoxItem { frame: 0, bbox }).collect();
    let t0 = std::time::Instant::now();
    let out = seg.run(&[&frame], &items, &params)?;
    let time_ms = t0.elapsed().as_secs_f64() * 1e3;
    crate::cli::create_out_dir(&a.out)?;
    let mut reports = Vec::new();
    for (i, b) in out.boxes.iter().enumerate() {
        let names = [format!("box{i:03}_crcb.png"), format!("box{i:03}_region.png"), format!("box{i:03}_hull.png")];
        save_gray_png(&a.out.join(&names[0]), &b.crcb)?;
        save_gray_png(&a.out.join(&names[1]), &b.region)?;
        save_gray_png(&a.out.join(&names[2]), &b.hull_mask)?;
        let [crcb_png, region_png, hull_png] = names;
        reports.push(BoxReport {
            index: i,
            bbox: b.bbox,
            crop: b.crop,
            t: b.t,
            region_area: b.region_area,
            hull_area: b.hull_area,
            hull: b.hull.iter().map(|&(x, y)| [x + b.crop.x as i32, y + b.crop.y as i32]).collect(),
            crcb_png,
            region_png,
            hull_png,
        });
    }
    let report = SegmentReport {
        rgb: name,
        backend: out.backend.backend,
        adapter: out.backend.adapter.clone(),
        time_ms,
        boxes: reports,
    };
    write_json(&a.out.join("segment.json"), &report)?;
    if json {
        print_json(&report)?;
    } else {
        println!("segment: {} boxes of {} on {} in {:.1} ms", report.boxes.len(), report.rgb, out.backend, time_ms);
        for b in &report.boxes {
            println!(
                "  box {}: t {:3}  I_O {:6} px  I_C {:6} px  {} hull vertices",
                b.index,
                b.t,
                b.region_area,
                b.hull_area,
                b.hull.len()
            );
        }
        println!("wrote {}", a.out.join("segment.json").display());
    }
    Ok(())
}
