//! One choice of detector for the CLI and the bindings: the ONNX model when one is given (with its
//! tiling), else the model-free colour proposals. The options are checked here once, by name, so
//! that `--conf 2` and `conf=2` are refused with the same words.

use super::{ChannelOrder, ColourProposals, Detection, ExecutionProvider, Format, LetterboxAlign, PixelScale};
#[cfg(feature = "onnx")]
use super::{ClassFilter, Detector, DetectorOptions, ModelInfo, TileOptions, detect_tiled};
use super::{FruitDetector, Runtime, Timings};
use crate::RgbRef;
use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use std::path::PathBuf;
use std::time::Instant;

/// Most tiles per side (N x N tiles plus the whole frame): 8 gives 65 inferences per image; beyond
/// that a tile is smaller than the model's input and only the run time grows.
pub const MAX_TILES: u32 = 8;

/// What [`AnyDetector::new`] builds; `Default` gives the CLI's defaults (colour proposals, conf 0.25,
/// IoU 0.45, at most 300 boxes, no tiling). Field names are the bindings' parameter names.
#[derive(Debug, Clone, PartialEq)]
pub struct AnyOptions {
    /// ONNX model; `None` = the colour proposals.
    pub model: Option<PathBuf>,
    /// Output layout; `None` = from the output shape, or the first frame where the shape allows two.
    pub format: Option<Format>,
    /// Class names file, one a line.
    pub names: Option<PathBuf>,
    /// Classes kept, by name or index; empty = all.
    pub class_name: Vec<String>,
    /// Inference engine.
    pub runtime: Runtime,
    /// ONNX Runtime shared library (`None` = `ORT_DYLIB_PATH`, else the system's).
    pub ort_lib: Option<PathBuf>,
    /// Execution provider.
    pub ep: ExecutionProvider,
    /// Input width and height for a model with a dynamic input, px.
    pub imgsz: Option<(u32, u32)>,
    /// Channel order override.
    pub channel_order: Option<ChannelOrder>,
    /// Input scale override.
    pub pixel_scale: Option<PixelScale>,
    /// Letterbox placement override.
    pub letterbox: Option<LetterboxAlign>,
    /// Minimum score, 0..1 (the model's boxes and any scored proposals).
    pub conf: f32,
    /// NMS IoU threshold, 0..1 (model only).
    pub iou: f32,
    /// Most boxes per image (either detector).
    pub max_det: usize,
    /// NMS across classes (model only).
    pub agnostic_nms: bool,
    /// Tiles per side, 1..=[`MAX_TILES`] (model only).
    pub tile: u32,
    /// Tile overlap, fraction of the tile size in 0..0.5 (with `tile` > 1).
    pub tile_overlap: f32,
    /// ONNX Runtime intra-op threads (ONNX Runtime only).
    pub threads: Option<usize>,
}

/// The defaults of the options that only a model uses.
const DEFAULT_IOU: f32 = 0.45;
const DEFAULT_OVERLAP: f32 = 0.2;

impl Default for AnyOptions {
    fn default() -> Self {
        AnyOptions {
            model: None,
            format: None,
            names: None,
            class_name: Vec::new(),
            runtime: Runtime::Tract,
            ort_lib: None,
            ep: ExecutionProvider::Cpu,
            imgsz: None,
            channel_order: None,
            pixel_scale: None,
            letterbox: None,
            conf: 0.25,
            iou: DEFAULT_IOU,
            max_det: 300,
            agnostic_nms: false,
            tile: 1,
            tile_overlap: DEFAULT_OVERLAP,
            threads: None,
        }
    }
}

/// An option out of bounds, or one that does nothing for the chosen detector.
#[derive(Debug, Clone, PartialEq)]
pub struct OptionError {
    /// The option's name as the bindings spell it (`max_det`).
    pub option: &'static str,
    /// Its value and what was expected (`0: expected at least 1 box per image`).
    pub message: String,
}

impl OptionError {
    /// The command-line flag of the option (`--max-det`; `class_name` is `--class`).
    pub fn flag(&self) -> String {
        match self.option {
            "class_name" => "--class".into(),
            o => format!("--{}", o.replace('_', "-")),
        }
    }

    /// The error as the CLI says it, naming the flag.
    pub fn for_cli(&self) -> Error {
        Error::invalid(format!("{} {}", self.flag(), self.message))
    }

    /// The error as the bindings say it, naming the parameter.
    pub fn for_python(&self) -> String {
        format!("{} {}", self.option, self.message)
    }
}

impl std::fmt::Display for OptionError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.option, self.message)
    }
}

fn refuse(option: &'static str, message: String) -> std::result::Result<(), OptionError> {
    Err(OptionError { option, message })
}

impl AnyOptions {
    /// Checks the bounds, then that every option given does something for the detector chosen:
    /// without a model only `conf` and `max_det` apply (to the proposals' scores).
    pub fn check(&self) -> std::result::Result<(), OptionError> {
        self.check_bounds()?;
        if self.model.is_none() { self.check_colour() } else { self.check_model() }
    }

    fn check_bounds(&self) -> std::result::Result<(), OptionError> {
        if !(1..=MAX_TILES).contains(&self.tile) {
            return refuse("tile", format!("{}: expected 1..={MAX_TILES} tiles per side", self.tile));
        }
        if !(0.0..0.5).contains(&self.tile_overlap) {
            return refuse("tile_overlap", format!("{}: expected a fraction in 0..0.5", self.tile_overlap));
        }
        for (name, v) in [("conf", self.conf), ("iou", self.iou)] {
            if !(0.0..=1.0).contains(&v) {
                return refuse(name, format!("{v}: expected a number in 0..1"));
            }
        }
        if self.max_det == 0 {
            return refuse("max_det", "0: expected at least 1 box per image".into());
        }
        if self.threads == Some(0) {
            return refuse("threads", "0: expected at least 1 (or leave it out)".into());
        }
        if let Some((w, h)) = self.imgsz
            && (w == 0 || h == 0)
        {
            return refuse("imgsz", format!("{w}x{h}: expected a positive input size"));
        }
        Ok(())
    }

    /// The options the colour proposals do not use, each refused by name.
    fn check_colour(&self) -> std::result::Result<(), OptionError> {
        let given: [(&'static str, Option<String>); 14] = [
            ("format", self.format.map(|f| f.name().to_string())),
            ("names", self.names.as_ref().map(|p| p.display().to_string())),
            ("class_name", (!self.class_name.is_empty()).then(|| self.class_name.join(","))),
            ("runtime", (self.runtime != Runtime::Tract).then(|| self.runtime.name().into())),
            ("ort_lib", self.ort_lib.as_ref().map(|p| p.display().to_string())),
            ("ep", (self.ep != ExecutionProvider::Cpu).then(|| format!("{:?}", self.ep).to_lowercase())),
            ("imgsz", self.imgsz.map(|(w, h)| format!("{w}x{h}"))),
            ("channel_order", self.channel_order.map(|c| format!("{c:?}").to_lowercase())),
            ("pixel_scale", self.pixel_scale.map(|c| format!("{c:?}").to_lowercase())),
            ("letterbox", self.letterbox.map(|c| format!("{c:?}").to_lowercase())),
            ("iou", (self.iou != DEFAULT_IOU).then(|| self.iou.to_string())),
            ("agnostic_nms", self.agnostic_nms.then(|| "true".into())),
            ("tile", (self.tile > 1).then(|| self.tile.to_string())),
            ("tile_overlap", (self.tile_overlap != DEFAULT_OVERLAP).then(|| self.tile_overlap.to_string())),
        ];
        for (option, v) in given {
            if let Some(v) = v {
                return refuse(option, format!("{v}: needs a model (the colour proposals do not use it)"));
            }
        }
        if let Some(n) = self.threads {
            return refuse(
                "threads",
                format!("{n}: needs a model on onnxruntime (the colour proposals do not use it)"),
            );
        }
        Ok(())
    }

    /// The model's options that its runtime or tiling leaves unused.
    fn check_model(&self) -> std::result::Result<(), OptionError> {
        if self.tile == 1 && self.tile_overlap != DEFAULT_OVERLAP {
            return refuse("tile_overlap", format!("{}: needs tile 2 or more (no tiling runs)", self.tile_overlap));
        }
        if self.runtime == Runtime::Tract {
            if let Some(p) = &self.ort_lib {
                return refuse("ort_lib", format!("{}: needs runtime onnxruntime (tract runs)", p.display()));
            }
            if let Some(n) = self.threads {
                return refuse("threads", format!("{n}: needs runtime onnxruntime (tract ignores it)"));
            }
        }
        Ok(())
    }
}

enum Kind {
    #[cfg(feature = "onnx")]
    Model(Box<Detector>, TileOptions),
    Colour(ColourProposals),
}

/// The ONNX model or the colour proposals, with the options that apply to both (`conf`, `max_det`).
pub struct AnyDetector {
    kind: Kind,
    conf: f32,
    max_det: usize,
    #[cfg_attr(not(feature = "onnx"), allow(dead_code))]
    iou: f32,
    timings: Timings,
}

impl AnyDetector {
    /// Checks `o` ([`AnyOptions::check`], the error naming the option as the bindings spell it; the
    /// CLI checks first with [`OptionError::for_cli`]) and builds the detector it asks for.
    ///
    /// ```
    /// use citrus_loc::detect::{AnyDetector, AnyOptions};
    /// let mut det = AnyDetector::new(&AnyOptions::default())?; // the colour proposals
    /// let scene = citrus_loc::synth::generate(&Default::default())?;
    /// let boxes = det.detect((&scene.rgb).into(), Some(scene.depth_mm.as_slice()), Some(&scene.camera))?;
    /// assert!(!boxes.is_empty());
    /// assert!(AnyDetector::new(&AnyOptions { max_det: 0, ..Default::default() }).is_err());
    /// # Ok::<(), citrus_loc::Error>(())
    /// ```
    pub fn new(o: &AnyOptions) -> Result<Self> {
        o.check().map_err(|e| Error::invalid(e.for_python()))?;
        let kind = match &o.model {
            None => Kind::Colour(ColourProposals::default()),
            #[cfg(not(feature = "onnx"))]
            Some(model) => {
                return Err(Error::FeatureDisabled { feature: "onnx", what: format!("model {}", model.display()) });
            }
            #[cfg(feature = "onnx")]
            Some(model) => {
                let opts = DetectorOptions {
                    runtime: o.runtime,
                    ort_lib: o.ort_lib.clone(),
                    ep: o.ep,
                    format: o.format,
                    imgsz: o.imgsz,
                    channel_order: o.channel_order,
                    pixel_scale: o.pixel_scale,
                    letterbox: o.letterbox,
                    names: o.names.clone(),
                    classes: ClassFilter::parse(&o.class_name),
                    conf: o.conf,
                    iou: o.iou,
                    max_det: o.max_det,
                    class_agnostic: o.agnostic_nms,
                    threads: o.threads,
                    ..Default::default()
                };
                let tiles = TileOptions { tiles: o.tile, overlap: o.tile_overlap, include_full: true };
                Kind::Model(Box::new(Detector::new(model, opts)?), tiles)
            }
        };
        Ok(AnyDetector { kind, conf: o.conf, max_det: o.max_det, iou: o.iou, timings: Timings::default() })
    }

    /// Boxes of one image in its pixels, by descending score, at most `max_det`, none under `conf`.
    /// `depth_mm` (row-major, the image's size) and `camera` are for detectors that use the scene's
    /// scale; the model ignores them.
    pub fn detect(
        &mut self,
        img: RgbRef,
        depth_mm: Option<&[f32]>,
        camera: Option<&CameraIntrinsics>,
    ) -> Result<Vec<Detection>> {
        let mut boxes = match &mut self.kind {
            #[cfg(feature = "onnx")]
            Kind::Model(d, t) if t.tiles > 1 => {
                let (b, t) = detect_tiled(d, img, t, self.iou, self.max_det)?;
                self.timings = t;
                b
            }
            #[cfg(feature = "onnx")]
            Kind::Model(d, _) => {
                let b = d.detect(img)?;
                self.timings = d.last_timings();
                b
            }
            Kind::Colour(c) => {
                let t0 = Instant::now();
                let b = c.detect_boxes(img, depth_mm, camera)?;
                self.timings = Timings { post_ms: t0.elapsed().as_secs_f64() * 1e3, ..Default::default() };
                b
            }
        };
        check_scores(&boxes, "the detector's")?;
        boxes.retain(|d| d.score >= self.conf);
        boxes.sort_by(|a, b| b.score.total_cmp(&a.score));
        boxes.truncate(self.max_det);
        Ok(boxes)
    }

    /// The times of the last [`detect`](Self::detect).
    pub fn last_timings(&self) -> Timings {
        self.timings
    }

    /// What the summaries call the detector: `model (<runtime>)` or `colour proposals`.
    pub fn name(&self) -> String {
        match &self.kind {
            #[cfg(feature = "onnx")]
            Kind::Model(d, _) => format!("model ({})", d.info().runtime.name()),
            Kind::Colour(_) => "colour proposals".into(),
        }
    }

    /// The runtime's name (`none` for the colour proposals).
    pub fn runtime(&self) -> &'static str {
        match &self.kind {
            #[cfg(feature = "onnx")]
            Kind::Model(d, _) => d.info().runtime.name(),
            Kind::Colour(_) => "none",
        }
    }

    /// What was read from the model (`None` for the colour proposals).
    #[cfg(feature = "onnx")]
    pub fn model_info(&self) -> Option<&ModelInfo> {
        match &self.kind {
            Kind::Model(d, _) => Some(d.info()),
            Kind::Colour(_) => None,
        }
    }

    /// The detector as JSON: `{"kind": "model", "model": {...}, "tiles": N}` or
    /// `{"kind": "colour-proposals"}`.
    pub fn describe(&self) -> serde_json::Value {
        match &self.kind {
            #[cfg(feature = "onnx")]
            Kind::Model(d, t) => serde_json::json!({ "kind": "model", "model": d.info(), "tiles": t.tiles }),
            Kind::Colour(_) => serde_json::json!({ "kind": "colour-proposals" }),
        }
    }
}

impl FruitDetector for AnyDetector {
    fn detect_boxes(
        &mut self,
        img: RgbRef,
        depth_mm: Option<&[f32]>,
        camera: Option<&CameraIntrinsics>,
    ) -> Result<Vec<Detection>> {
        self.detect(img, depth_mm, camera)
    }
}

/// Every score in 0..1 (NaN refused); `what` names the boxes in the error (`boxes`, `the detector's`).
pub fn check_scores(boxes: &[Detection], what: &str) -> Result<()> {
    match boxes.iter().position(|d| !(0.0..=1.0).contains(&d.score)) {
        None => Ok(()),
        Some(i) => {
            Err(Error::invalid(format!("{what} box {i} has score {}: expected a confidence in 0..1", boxes[i].score)))
        }
    }
}
