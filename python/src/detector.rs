//! The detector a `Pipeline` holds: an ONNX model (kept loaded between calls, with its tiling) or,
//! without a model, the model-free colour proposals; the same choice `citrus-loc run` makes.

use citrus_loc::RgbRef;
use citrus_loc::detect::{
    ClassFilter, ColourProposals, Detection, Detector, DetectorOptions, ExecutionProvider, Format, Runtime,
    TileOptions, detect_tiled,
};
use citrus_loc::{Error, Result};
use std::path::PathBuf;

/// The detector options of `Pipeline(...)`, named as the CLI's flags.
pub struct DetectorArgs {
    pub model: Option<PathBuf>,
    pub format: Option<Format>,
    pub names: Option<PathBuf>,
    pub classes: Vec<String>,
    pub runtime: Runtime,
    pub ort_lib: Option<PathBuf>,
    pub ep: ExecutionProvider,
    pub imgsz: Option<(u32, u32)>,
    pub conf: f32,
    pub iou: f32,
    pub max_det: usize,
    pub agnostic_nms: bool,
    pub tile: u32,
    pub tile_overlap: f32,
    pub threads: Option<usize>,
}

/// A model with its tiling, or the colour proposals.
pub enum AnyDetector {
    Model { detector: Box<Detector>, tiles: TileOptions, iou: f32, max_det: usize },
    Colour(ColourProposals),
}

impl AnyDetector {
    pub fn new(a: &DetectorArgs) -> Result<Self> {
        let Some(model) = &a.model else {
            if a.format.is_some() || !a.classes.is_empty() || a.tile > 1 || a.runtime != Runtime::Tract {
                return Err(Error::invalid("format, class_name, tile and runtime need model"));
            }
            return Ok(AnyDetector::Colour(ColourProposals::default()));
        };
        let opts = DetectorOptions {
            runtime: a.runtime,
            ort_lib: a.ort_lib.clone(),
            ep: a.ep,
            format: a.format,
            imgsz: a.imgsz,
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
        Ok(AnyDetector::Model {
            detector: Box::new(Detector::new(model, opts)?),
            tiles,
            iou: a.iou,
            max_det: a.max_det,
        })
    }

    pub fn detect(&mut self, img: RgbRef) -> Result<Vec<Detection>> {
        match self {
            AnyDetector::Model { detector, tiles, iou, max_det } if tiles.tiles > 1 => {
                detect_tiled(detector, img, tiles, *iou, *max_det).map(|(d, _)| d)
            }
            AnyDetector::Model { detector, .. } => detector.detect(img),
            AnyDetector::Colour(c) => c.detect(img),
        }
    }

    /// What `citrus-loc run` calls the detector in its summary.
    pub fn describe(&self) -> String {
        match self {
            AnyDetector::Model { detector, .. } => format!("model ({})", detector.info().runtime.name()),
            AnyDetector::Colour(_) => "colour proposals".into(),
        }
    }
}
