//! Detection: fruit boxes from a YOLO-family ONNX model ([`Detector`], on tract or ONNX Runtime)
//! or from colour alone ([`ColourProposals`]); tiling for large photos; YOLO labels and the P/R/F1
//! evaluation of the paper's Table 2.

pub mod any;
pub mod boxes_file;
pub mod colour;
mod colour_split;
pub mod decode;
#[cfg(feature = "onnx")]
pub mod detector;
pub mod eval;
pub mod hint;
pub mod letterbox;
pub mod names;
pub(crate) mod nms;
pub mod runtime;
#[cfg(feature = "onnx")]
pub mod tile;

pub use crate::rect::PixelBox;
pub use any::{AnyDetector, AnyOptions, MAX_TILES, OptionError, check_scores};
pub use colour::{ColourOptions, ColourProposals, Shrink, resize_triangle, shrink_box, shrink_factor};
pub use decode::Format;
#[cfg(feature = "onnx")]
pub use detector::{Detector, DetectorOptions, ModelInfo};
pub use eval::{Counts, LabelBox, evaluate_image, read_yolo_labels};
pub use hint::no_fruit_hint;
pub use letterbox::{ChannelOrder, Letterbox, LetterboxAlign, PixelScale};
pub use names::{ClassFilter, read_names};
pub use runtime::{ExecutionProvider, Runtime};
#[cfg(feature = "onnx")]
pub use tile::{TileOptions, detect_tiled};

/// What the model-backed [`Detector`], the model-free [`ColourProposals`] and the choice of either,
/// [`AnyDetector`], have in common, so that the pipeline can take any of them.
pub trait FruitDetector {
    /// Boxes in pixels of `img`, by descending score; no fruit = empty. `depth_mm` (row-major, the
    /// image's size, mm) and `camera` give the scene's scale to a detector that uses it.
    fn detect_boxes(
        &mut self,
        img: crate::RgbRef,
        depth_mm: Option<&[f32]>,
        camera: Option<&crate::camera::CameraIntrinsics>,
    ) -> crate::error::Result<Vec<Detection>>;

    /// The boxes of the frame named `stem` (the runner's frames): detectors that look only at the frame
    /// ignore the name; boxes read from files ([`boxes_file`]) are found by it.
    fn detect_frame(
        &mut self,
        stem: &str,
        img: crate::RgbRef,
        depth_mm: Option<&[f32]>,
        camera: Option<&crate::camera::CameraIntrinsics>,
    ) -> crate::error::Result<Vec<Detection>> {
        let _ = stem;
        self.detect_boxes(img, depth_mm, camera)
    }
}

#[cfg(feature = "onnx")]
impl FruitDetector for Detector {
    fn detect_boxes(
        &mut self,
        img: crate::RgbRef,
        _depth_mm: Option<&[f32]>,
        _camera: Option<&crate::camera::CameraIntrinsics>,
    ) -> crate::error::Result<Vec<Detection>> {
        self.detect(img)
    }
}

impl FruitDetector for ColourProposals {
    fn detect_boxes(
        &mut self,
        img: crate::RgbRef,
        depth_mm: Option<&[f32]>,
        camera: Option<&crate::camera::CameraIntrinsics>,
    ) -> crate::error::Result<Vec<Detection>> {
        self.detect_with(img, depth_mm, camera)
    }
}

/// One detected box in pixels of the original image.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detection {
    /// The box, px (serialised flat: `x`, `y`, `w`, `h`).
    #[serde(flatten)]
    pub bbox: PixelBox,
    /// Confidence, 0..1.
    pub score: f32,
    /// Class index of the model (0 for the colour proposals).
    pub class_id: usize,
    /// Class name, when a names file was given.
    pub class_name: Option<String>,
}

impl Detection {
    /// The box as corners for NMS and IoU.
    pub(crate) fn scored_box(&self) -> nms::ScoredBox {
        let [x1, y1, x2, y2] = self.bbox.corners();
        nms::ScoredBox { x1, y1, x2, y2, score: self.score, class_id: self.class_id }
    }
}

/// Wall-clock time of one detection call, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Letterbox and tensor filling.
    pub pre_ms: f64,
    /// The model run.
    pub infer_ms: f64,
    /// Decoding, NMS and mapping back.
    pub post_ms: f64,
}

impl Timings {
    /// The sum of the three parts.
    pub fn total_ms(&self) -> f64 {
        self.pre_ms + self.infer_ms + self.post_ms
    }
}
