//! `citrus-loc detect` and `citrus-loc eval detect`.

use super::checks::check_model_args;
use super::walk::list_images;
use citrus_loc::detect::{
    ChannelOrder, ColourProposals, Counts, Detection, ExecutionProvider, Format, LetterboxAlign, PixelScale, Runtime,
    Timings, evaluate_image, read_yolo_labels,
};
#[cfg(feature = "onnx")]
use citrus_loc::detect::{ClassFilter, Detector, DetectorOptions, TileOptions, detect_tiled};
use citrus_loc::error::{Error, Result};
use citrus_loc::image_io::load_rgb;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The model and detection options shared by `detect` and `eval detect`.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct ModelArgs {
    /// ONNX model; without one, the model-free colour proposals run.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Output layout (default: detected from the output shape where it leaves no doubt).
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Class names file, one a line (e.g. coco.names).
    #[arg(long)]
    pub names: Option<PathBuf>,
    /// Classes kept, by name (needs --names) or index; repeat or separate by commas. Default: all.
    #[arg(long = "class", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Inference engine.
    #[arg(long, value_enum, default_value = "tract")]
    pub runtime: Runtime,
    /// ONNX Runtime shared library (default: $ORT_DYLIB_PATH, else libonnxruntime from the system).
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
    /// Execution provider (cuda and tensorrt need --runtime onnxruntime); no silent CPU fall back.
    #[arg(long, value_enum, default_value = "cpu")]
    pub ep: ExecutionProvider,
    /// Input size for models with a dynamic input: N or WxH pixels (default 640).
    #[arg(long, value_parser = parse_imgsz)]
    pub imgsz: Option<(u32, u32)>,
    /// Channel order override (default: the format's).
    #[arg(long, value_enum)]
    pub channel_order: Option<ChannelOrder>,
    /// Input scale override (default: the format's).
    #[arg(long, value_enum)]
    pub pixel_scale: Option<PixelScale>,
    /// Letterbox placement override (default: the format's).
    #[arg(long, value_enum)]
    pub letterbox: Option<LetterboxAlign>,
    /// Minimum score, 0..1.
    #[arg(long, default_value_t = 0.25)]
    pub conf: f32,
    /// NMS IoU threshold, 0..1.
    #[arg(long, default_value_t = 0.45)]
    pub iou: f32,
    /// Maximum boxes per image.
    #[arg(long, default_value_t = 300)]
    pub max_det: usize,
    /// NMS across classes.
    #[arg(long)]
    pub agnostic_nms: bool,
    /// Cut each image into N x N overlapping tiles (plus the whole frame), NMS across tiles.
    #[arg(long, default_value_t = 1)]
    pub tile: u32,
    /// Tile overlap, fraction of the tile size.
    #[arg(long, default_value_t = 0.2)]
    pub tile_overlap: f32,
    /// ONNX Runtime intra-op threads (default: ONNX Runtime's; tract ignores it).
    #[arg(long)]
    // Speed only: not a setting that changes results.
    #[serde(skip)]
    pub threads: Option<usize>,
}

fn parse_imgsz(s: &str) -> std::result::Result<(u32, u32), String> {
    let p = |v: &str| v.trim().parse::<u32>().ok().filter(|&n| n > 0).ok_or_else(|| format!("bad image size {s:?}"));
    match s.split_once(['x', 'X']) {
        Some((w, h)) => Ok((p(w)?, p(h)?)),
        None => p(s).map(|n| (n, n)),
    }
}

/// `citrus-loc detect` arguments.
#[derive(Debug, clap::Args)]
pub struct DetectArgs {
    /// An image, or a folder searched recursively for .jpg/.jpeg/.png/.tif/.tiff/.bmp.
    #[arg(long)]
    pub images: PathBuf,
    /// Model and detection options.
    #[command(flatten)]
    pub model: ModelArgs,
    /// Folder for one JSON per image (same relative path, extension .json).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `citrus-loc eval detect` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalDetectArgs {
    /// Folder of images (searched recursively; each subfolder is a group) or one image.
    #[arg(long)]
    pub images: PathBuf,
    /// Folder of YOLO label files mirroring --images (default: beside the images). A missing label
    /// file means an image without fruit.
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Label classes evaluated; repeat or separate by commas. Default: all.
    #[arg(long = "label-class", value_delimiter = ',')]
    pub label_classes: Vec<usize>,
    /// IoU for a match.
    #[arg(long, default_value_t = 0.5)]
    pub match_iou: f32,
    /// Model and detection options.
    #[command(flatten)]
    pub model: ModelArgs,
}

/// A detector of either kind: the model given by `--model`, or the colour proposals without one.
pub enum AnyDetector {
    /// An ONNX model, with its tiling.
    #[cfg(feature = "onnx")]
    Model(Box<Detector>, TileOptions),
    /// The model-free colour proposals.
    Colour(ColourProposals),
}

impl AnyDetector {
    /// Builds the detector the arguments ask for.
    pub fn new(a: &ModelArgs) -> Result<Self> {
        let Some(model) = &a.model else {
            if a.format.is_some() || !a.classes.is_empty() || a.tile > 1 || a.runtime != Runtime::Tract {
                return Err(Error::invalid("--format, --class, --tile and --runtime need --model"));
            }
            return Ok(AnyDetector::Colour(ColourProposals::default()));
        };
        #[cfg(not(feature = "onnx"))]
        return Err(Error::FeatureDisabled { feature: "onnx", what: format!("--model {}", model.display()) });
        #[cfg(feature = "onnx")]
        {
            let opts = DetectorOptions {
                runtime: a.runtime,
                ort_lib: a.ort_lib.clone(),
                ep: a.ep,
                format: a.format,
                imgsz: a.imgsz,
                channel_order: a.channel_order,
                pixel_scale: a.pixel_scale,
                letterbox: a.letterbox,
                names: a.names.clone(),
                classes: ClassFilter::parse(&a.classes),
                conf: a.conf,
                iou: a.iou,
                max_det: a.max_det,
                class_agnostic: a.agnostic_nms,
                threads: a.threads,
                ..Default::default()
            };
            let tiles = TileOptions { tiles: a.tile.max(1), overlap: a.tile_overlap, include_full: true };
            Ok(AnyDetector::Model(Box::new(Detector::new(model, opts)?), tiles))
        }
    }

    /// Boxes of one image, with the detector's timings.
    pub fn detect<'f>(
        &mut self,
        img: impl Into<citrus_loc::RgbRef<'f>>,
        a: &ModelArgs,
    ) -> Result<(Vec<Detection>, Timings)> {
        let img = img.into();
        match self {
            #[cfg(feature = "onnx")]
            AnyDetector::Model(d, t) if t.tiles > 1 => detect_tiled(d, img, t, a.iou, a.max_det),
            #[cfg(feature = "onnx")]
            AnyDetector::Model(d, _) => {
                let r = d.detect(img)?;
                Ok((r, d.last_timings()))
            }
            AnyDetector::Colour(c) => {
                let t0 = Instant::now();
                let r = c.detect(img)?;
                Ok((r, Timings { post_ms: t0.elapsed().as_secs_f64() * 1e3, ..Default::default() }))
            }
        }
    }

    /// What the detector is, as JSON.
    pub fn describe(&self) -> serde_json::Value {
        match self {
            #[cfg(feature = "onnx")]
            AnyDetector::Model(d, t) => serde_json::json!({
                "kind": "model", "model": d.info(), "tiles": t.tiles,
            }),
            AnyDetector::Colour(_) => serde_json::json!({ "kind": "colour-proposals" }),
        }
    }

    /// The runtime's name (`none` for the colour proposals).
    pub fn runtime(&self) -> &'static str {
        match self {
            #[cfg(feature = "onnx")]
            AnyDetector::Model(d, _) => d.info().runtime.name(),
            AnyDetector::Colour(_) => "none",
        }
    }
}

#[derive(serde::Serialize)]
struct ImageResult<'a> {
    image: &'a Path,
    width: u32,
    height: u32,
    runtime: &'a str,
    detector: &'a serde_json::Value,
    load_ms: f64,
    timings: Timings,
    total_ms: f64,
    detections: Vec<Detection>,
}

/// Runs `detect`: one JSON per image under `--out`, a summary on stdout (JSON with `--json`). An image
/// that cannot be read or detected is reported on stderr and skipped; the command then fails at the
/// end, after every other image is done.
pub fn detect(a: &DetectArgs, json: bool) -> Result<()> {
    check_model_args(&a.model)?;
    let list = list_images(&a.images)?;
    // Two images of one stem would write one JSON: both are reported and skipped.
    let list = if a.out.is_some() { list.unique_stems() } else { list };
    let mut det = AnyDetector::new(&a.model)?;
    let describe = det.describe();
    let mut summary = Vec::new();
    let mut failed = Failures::new(list.problems);
    for (path, rel) in &list.images {
        let t0 = Instant::now();
        let one = load_rgb(path).and_then(|img| {
            let load_ms = t0.elapsed().as_secs_f64() * 1e3;
            det.detect(&img, &a.model).map(|d| (img, load_ms, d))
        });
        let (img, load_ms, (dets, timings)) = match one {
            Ok(v) => v,
            Err(e) => {
                failed.push(path, e);
                continue;
            }
        };
        let r = ImageResult {
            image: path,
            width: img.width(),
            height: img.height(),
            runtime: det.runtime(),
            detector: &describe,
            load_ms,
            timings,
            total_ms: timings.total_ms(),
            detections: dets,
        };
        if let Some(out) = &a.out {
            citrus_loc::files::write_json(&out.join(rel).with_extension("json"), &r)?;
        }
        if !json {
            println!("{}: {} boxes, {:.1} ms ({})", path.display(), r.detections.len(), r.total_ms, r.runtime);
        }
        summary.push(serde_json::to_value(&r).map_err(|e| Error::invalid(format!("JSON: {e}")))?);
    }
    if json {
        crate::cli::print_json(&serde_json::json!({ "images": summary, "failed": failed.to_json() }))?;
    }
    failed.finish(list.images.len())
}

/// Images reported and skipped during a folder command.
struct Failures(Vec<(PathBuf, String)>);

impl Failures {
    fn new(problems: Vec<(PathBuf, String)>) -> Self {
        for (p, m) in &problems {
            eprintln!("skipped {}: {m}", p.display());
        }
        Failures(problems)
    }

    fn push(&mut self, path: &Path, e: Error) {
        let m = e.to_string();
        eprintln!("skipped {}: {m}", path.display());
        self.0.push((path.to_path_buf(), m));
    }

    fn to_json(&self) -> serde_json::Value {
        self.0.iter().map(|(p, m)| serde_json::json!({ "image": p, "error": m })).collect()
    }

    /// An error (so a non-zero exit) when anything failed.
    fn finish(&self, total: usize) -> Result<()> {
        if self.0.is_empty() {
            return Ok(());
        }
        Err(Error::invalid(format!(
            "{} of {} inputs failed and were skipped (each named above): first {}",
            self.0.len(),
            total.max(self.0.len()),
            self.0[0].0.display()
        )))
    }
}

#[derive(Debug, Default, Clone, serde::Serialize)]
struct GroupReport {
    group: String,
    images: usize,
    #[serde(flatten)]
    counts: Counts,
    precision: f64,
    recall: f64,
    f1: f64,
    mean_ms: f64,
}

impl GroupReport {
    fn finish(mut self, total_ms: f64) -> Self {
        self.precision = self.counts.precision();
        self.recall = self.counts.recall();
        self.f1 = self.counts.f1();
        self.mean_ms = if self.images > 0 { total_ms / self.images as f64 } else { 0.0 };
        self
    }
}

/// Runs `eval detect`: TP, FP, FN, P, R, F1 per subfolder group and in total, mean time per image.
pub fn eval_detect(a: &EvalDetectArgs, json: bool) -> Result<()> {
    if !(0.0..=1.0).contains(&a.match_iou) {
        return Err(Error::invalid(format!("--match-iou {} must lie in 0..1", a.match_iou)));
    }
    check_model_args(&a.model)?;
    if let Some(l) = &a.labels {
        let m = std::fs::metadata(l).map_err(|e| Error::io(l, e))?;
        if !m.is_dir() {
            return Err(Error::file(l, "--labels: is not a folder; expected a folder of YOLO .txt label files"));
        }
    }
    // Two images of one stem would read one label file: both are reported and skipped.
    let list = list_images(&a.images)?.unique_stems();
    let img_root =
        if a.images.is_file() { a.images.parent().unwrap_or(Path::new(".")).to_path_buf() } else { a.images.clone() };
    let label_root = a.labels.clone().unwrap_or(img_root);
    let mut det = AnyDetector::new(&a.model)?;
    let mut groups: std::collections::BTreeMap<String, (GroupReport, f64)> = Default::default();
    let mut total = (GroupReport { group: "total".into(), ..Default::default() }, 0.0);
    let mut failed = Failures::new(list.problems);
    for (path, rel) in &list.images {
        let label_path = label_root.join(rel).with_extension("txt");
        let one = load_rgb(path).and_then(|img| {
            let labels = if label_path.exists() {
                read_yolo_labels(&label_path, img.width(), img.height())?
            } else {
                Vec::new()
            };
            det.detect(&img, &a.model).map(|d| (labels, d))
        });
        let (mut labels, (dets, t)) = match one {
            Ok(v) => v,
            Err(e) => {
                failed.push(path, e);
                continue;
            }
        };
        if !a.label_classes.is_empty() {
            labels.retain(|l| a.label_classes.contains(&l.class_id));
        }
        let c = evaluate_image(&dets, &labels, a.match_iou);
        let group = rel
            .parent()
            .map(|p| p.to_string_lossy().into_owned())
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| ".".into());
        let g = groups.entry(group.clone()).or_insert_with(|| (GroupReport { group, ..Default::default() }, 0.0));
        for (r, ms) in [&mut *g, &mut total] {
            r.images += 1;
            r.counts += c;
            *ms += t.total_ms();
        }
    }
    let groups: Vec<GroupReport> = groups.into_values().map(|(r, ms)| r.finish(ms)).collect();
    let total = total.0.finish(total.1);
    if json {
        crate::cli::print_json(&serde_json::json!({
            "detector": det.describe(), "match_iou": a.match_iou, "groups": groups, "total": total,
            "failed": failed.to_json(),
        }))?;
    } else {
        println!(
            "{:<24} {:>6} {:>5} {:>5} {:>5} {:>7} {:>7} {:>7} {:>9}",
            "group", "images", "TP", "FP", "FN", "P", "R", "F1", "ms/image"
        );
        for r in groups.iter().chain(std::iter::once(&total)) {
            println!(
                "{:<24} {:>6} {:>5} {:>5} {:>5} {:>7.4} {:>7.4} {:>7.4} {:>9.1}",
                r.group, r.images, r.counts.tp, r.counts.fp, r.counts.fn_, r.precision, r.recall, r.f1, r.mean_ms
            );
        }
    }
    failed.finish(list.images.len())
}
