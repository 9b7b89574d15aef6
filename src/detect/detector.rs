//! The model-backed detector: reads the model's I/O, letterboxes, runs the session, decodes, NMS.

use super::decode::{self, DecodeParams, Format};
use super::letterbox::{ChannelOrder, Letterbox, LetterboxAlign, PixelScale};
use super::names::{ClassFilter, read_names};
use super::nms::{ScoredBox, nms};
use super::runtime::{self, ExecutionProvider, Runtime};
use super::{Detection, Timings};
use crate::RgbRef;
use crate::error::{Error, Result};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Everything that configures a [`Detector`]; `Default` gives tract on the CPU, the format read
/// from the output shape, confidence 0.25, IoU 0.45, at most 300 boxes.
#[derive(Debug, Clone)]
pub struct DetectorOptions {
    /// Inference engine.
    pub runtime: Runtime,
    /// ONNX Runtime shared library; `None` = `ORT_DYLIB_PATH`, else the system's `libonnxruntime`.
    pub ort_lib: Option<PathBuf>,
    /// Execution provider (CUDA and TensorRT need ONNX Runtime).
    pub ep: ExecutionProvider,
    /// Output layout; `None` = detected from the output shape where it leaves no doubt.
    pub format: Option<Format>,
    /// Input width and height, pixels, for models whose input size is dynamic (default 640 x 640).
    pub imgsz: Option<(u32, u32)>,
    /// Channel order; `None` = the format's (YOLOv5/v8: RGB, YOLOX: BGR).
    pub channel_order: Option<ChannelOrder>,
    /// Input scale; `None` = the format's (YOLOv5/v8: 0..1, YOLOX: 0..255).
    pub pixel_scale: Option<PixelScale>,
    /// Letterbox placement; `None` = the format's (YOLOv5/v8: centred, YOLOX: bottom-right padding).
    pub letterbox: Option<LetterboxAlign>,
    /// Class names file, one a line (e.g. `coco.names`).
    pub names: Option<PathBuf>,
    /// Classes kept.
    pub classes: ClassFilter,
    /// Minimum score, 0..1.
    pub conf: f32,
    /// NMS IoU threshold, 0..1: a box overlapping a better one of its class by more is dropped.
    pub iou: f32,
    /// Maximum number of boxes per image.
    pub max_det: usize,
    /// NMS across classes instead of within each class.
    pub class_agnostic: bool,
    /// Largest batch sent in one run to a model with a dynamic batch.
    pub max_batch: usize,
    /// Intra-op threads of ONNX Runtime (`None` = its default); tract ignores it.
    pub threads: Option<usize>,
}

impl Default for DetectorOptions {
    fn default() -> Self {
        DetectorOptions {
            runtime: Runtime::Tract,
            ort_lib: None,
            ep: ExecutionProvider::Cpu,
            format: None,
            imgsz: None,
            channel_order: None,
            pixel_scale: None,
            letterbox: None,
            names: None,
            classes: ClassFilter::All,
            conf: 0.25,
            iou: 0.45,
            max_det: 300,
            class_agnostic: false,
            max_batch: 16,
            threads: None,
        }
    }
}

/// What was read from the model and chosen from it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelInfo {
    /// The model file.
    pub path: PathBuf,
    /// Input tensor name.
    pub input_name: String,
    /// Input shape as declared (-1 = dynamic).
    pub input_shape: Vec<i64>,
    /// Output tensor name (the first output).
    pub output_name: String,
    /// Output shape as declared (-1 = dynamic).
    pub output_shape: Vec<i64>,
    /// Batch size of the input; `None` = dynamic.
    pub batch: Option<usize>,
    /// Input width used, pixels.
    pub input_w: u32,
    /// Input height used, pixels.
    pub input_h: u32,
    /// Output layout used.
    pub format: Format,
    /// Whether the layout was detected from the shape (`false` = given).
    pub format_detected: bool,
    /// Where the shape fits two layouts (YOLOX and a YOLOv5-style export, both `[1, G, 5+nc]`):
    /// how plausible each decoding was on the first frame with boxes, which decided (or, with a
    /// given format, checked it: the given one first). `None` until that frame, and where the shape
    /// decided.
    pub format_trial: Option<Vec<(Format, decode::Plausibility)>>,
    /// Number of classes of the model.
    pub num_classes: usize,
    /// Channel order used.
    pub channel_order: ChannelOrder,
    /// Input scale used.
    pub pixel_scale: PixelScale,
    /// Letterbox placement used.
    pub letterbox: LetterboxAlign,
    /// Runtime.
    pub runtime: Runtime,
    /// Execution provider.
    pub ep: ExecutionProvider,
}

/// A YOLO-family ONNX detector on tract or ONNX Runtime.
pub struct Detector {
    session: Session,
    info: ModelInfo,
    names: Option<Vec<String>>,
    classes: Option<Vec<usize>>,
    opts: DetectorOptions,
    input: Vec<f32>,
    timings: Timings,
    /// The layouts still in question (the first frame decides).
    undecided: Option<[Format; 2]>,
    /// A layout given by the options where the shape fits two: the given one first. The first frame
    /// with boxes checks that it is not the implausible one of the two.
    unchecked: Option<[Format; 2]>,
}

fn trial_text(trial: &[(Format, decode::Plausibility)]) -> String {
    let seen: Vec<String> =
        trial.iter().map(|(f, p)| format!("{}: {} of {} boxes plausible", f.name(), p.plausible, p.rows)).collect();
    seen.join("; ")
}

fn dims(v: &ort::value::ValueType) -> Vec<i64> {
    v.tensor_shape().map(|s| s.iter().copied().collect()).unwrap_or_default()
}

/// The input and output a model declares, checked.
struct ModelIo {
    input_name: String,
    input_shape: Vec<i64>,
    output_name: String,
    output_shape: Vec<i64>,
    batch: Option<usize>,
    input_w: u32,
    input_h: u32,
}

type ModelErr<'a> = dyn Fn(&str, &dyn std::fmt::Display) -> Error + 'a;

/// Phase 1 of [`Detector::new`]: options and the model file, before any runtime is touched.
fn check_options(model: &Path, opts: &DetectorOptions) -> Result<()> {
    if !(0.0..=1.0).contains(&opts.conf) || !(0.0..=1.0).contains(&opts.iou) {
        return Err(Error::invalid(format!("conf {} and iou {} must lie in 0..1", opts.conf, opts.iou)));
    }
    if opts.max_batch == 0 {
        return Err(Error::invalid("max_batch must be at least 1"));
    }
    let meta = std::fs::metadata(model).map_err(|e| Error::io(model, e))?;
    if !meta.is_file() {
        return Err(Error::file(model, "not a file"));
    }
    if opts.runtime == Runtime::Tract && opts.ep != ExecutionProvider::Cpu {
        return Err(Error::invalid(format!(
            "execution provider {:?} needs --runtime onnxruntime (tract runs on the CPU only)",
            opts.ep
        )));
    }
    Ok(())
}

/// Phase 2: the runtime's session on the model, with its execution provider.
fn open_session(model: &Path, opts: &DetectorOptions, merr: &ModelErr) -> Result<Session> {
    let env = runtime::environment(opts.runtime, opts.ort_lib.as_deref())?;
    let mut b = Session::builder(&env).map_err(|e| merr("session options", &e))?;
    b = b.with_optimization_level(GraphOptimizationLevel::Level3).map_err(|e| merr("optimization level", &e))?;
    if let (Runtime::OnnxRuntime, Some(n)) = (opts.runtime, opts.threads) {
        b = b.with_intra_threads(n).map_err(|e| merr("threads", &e))?;
    }
    if let Some(ep) = runtime::ep_dispatch(opts.ep)? {
        b = b.with_execution_providers([ep]).map_err(|e| {
            merr(&format!("execution provider {:?} could not be registered (no fall back to the CPU)", opts.ep), &e)
        })?;
    }
    b.commit_from_file(model).map_err(|e| merr("not a loadable ONNX model", &e))
}

/// Phase 3: one f32 image input [B, 3, H, W] and a rank-3 output, the input size resolved.
fn read_io(session: &Session, opts: &DetectorOptions, merr: &ModelErr) -> Result<ModelIo> {
    if session.inputs().len() != 1 {
        let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
        return Err(merr("model", &format!("has inputs {names:?}; expected one image input")));
    }
    let (Some(inp), Some(out)) = (session.inputs().first(), session.outputs().first()) else {
        return Err(merr("model", &"has no input or no output"));
    };
    let input_name = inp.name().to_string();
    let output_name = out.name().to_string();
    let input_shape = dims(inp.dtype());
    let output_shape = dims(out.dtype());
    if inp.dtype().tensor_type() != Some(ort::value::TensorElementType::Float32) {
        let got = match inp.dtype().tensor_type() {
            Some(t) => format!("a {} tensor", format!("{t:?}").to_lowercase()),
            None => "not a tensor".to_string(),
        };
        return Err(merr(
            "input",
            &format!("{input_name} is {got}, expected a float32 tensor (export the model with a float input)"),
        ));
    }
    if input_shape.len() != 4 || !(input_shape[1] == 3 || input_shape[1] < 0) {
        return Err(merr("input", &format!("{input_name} has shape {input_shape:?}, expected [B, 3, H, W]")));
    }
    let batch = (input_shape[0] > 0).then_some(input_shape[0] as usize);
    let (input_w, input_h) = match (input_shape[3], input_shape[2]) {
        (w, h) if w > 0 && h > 0 => {
            if let Some((iw, ih)) = opts.imgsz
                && (iw, ih) != (w as u32, h as u32)
            {
                return Err(merr("input", &format!("size is fixed at {w}x{h}; imgsz {iw}x{ih} does not apply")));
            }
            (w as u32, h as u32)
        }
        _ => opts.imgsz.unwrap_or((640, 640)),
    };
    if input_w == 0 || input_h == 0 {
        return Err(Error::invalid("imgsz must be positive"));
    }
    if output_shape.len() != 3 {
        return Err(merr(
            "output",
            &format!(
                "{output_name} has shape {output_shape:?}; expected rank 3: {}",
                decode::expected_shapes(input_w, input_h)
            ),
        ));
    }
    Ok(ModelIo { input_name, input_shape, output_name, output_shape, batch, input_w, input_h })
}

/// Phase 4: the output format (given or detected from the shape) and the number of classes.
fn output_layout(io: &ModelIo, opts: &DetectorOptions, merr: &ModelErr) -> Result<(Format, bool, usize)> {
    let ModelIo { output_name, output_shape, input_w, input_h, .. } = io;
    let (input_w, input_h) = (*input_w, *input_h);
    let (d1, d2) = (output_shape[1], output_shape[2]);
    let (format, format_detected) = match opts.format {
        Some(f) => (f, false),
        None => {
            let found =
                (d1 > 0 && d2 > 0).then(|| decode::detect_format(d1 as usize, d2 as usize, input_w, input_h)).flatten();
            match found {
                Some(f) => (f, true),
                None => {
                    return Err(merr(
                        "output",
                        &format!(
                            "{output_name} has shape {output_shape:?}, which fits no format unambiguously; expected {} (or give the format)",
                            decode::expected_shapes(input_w, input_h)
                        ),
                    ));
                }
            }
        }
    };
    let channel_dim = if format == Format::Yolov8 { d1 } else { d2 };
    if channel_dim <= 0 {
        return Err(merr(
            "output",
            &format!("{output_name} has shape {output_shape:?}: the class dimension must be fixed"),
        ));
    }
    // Check the other dimension too where it is known; a dynamic one is checked on each run.
    let (c1, c2) = if format == Format::Yolov8 {
        (d1 as usize, if d2 > 0 { d2 as usize } else { usize::MAX })
    } else {
        (if d1 > 0 { d1 as usize } else { decode::grid_points(input_w, input_h) }, d2 as usize)
    };
    let num_classes = decode::class_count(format, c1, c2, input_w, input_h).map_err(|m| {
        merr("output", &format!("{output_name} has shape {output_shape:?}, expected for {}: {m}", format.name()))
    })?;
    Ok((format, format_detected, num_classes))
}

/// The input layout of `format` (YOLOv5/v8: RGB, 0..1, centred; YOLOX: BGR, 0..255, bottom-right
/// padding), each part overridden by the options where given.
fn input_layout(format: Format, opts: &DetectorOptions) -> (ChannelOrder, PixelScale, LetterboxAlign) {
    let yolox = format == Format::Yolox;
    (
        opts.channel_order.unwrap_or(if yolox { ChannelOrder::Bgr } else { ChannelOrder::Rgb }),
        opts.pixel_scale.unwrap_or(if yolox { PixelScale::Byte } else { PixelScale::Unit }),
        opts.letterbox.unwrap_or(if yolox { LetterboxAlign::BottomRight } else { LetterboxAlign::Centre }),
    )
}

impl Detector {
    /// Loads `model` with `opts`; errors name the file and what is wrong (missing, corrupt, an input
    /// that is not `[B,3,H,W]` f32, an output shape that fits no format, a class not in the names).
    pub fn new(model: &Path, opts: DetectorOptions) -> Result<Self> {
        check_options(model, &opts)?;
        let merr = |what: &str, e: &dyn std::fmt::Display| Error::Model {
            path: model.to_path_buf(),
            message: format!("{what}: {e}"),
        };
        let session = open_session(model, &opts, &merr)?;
        let io = read_io(&session, &opts, &merr)?;
        let (format, format_detected, num_classes) = output_layout(&io, &opts, &merr)?;
        let (d1, d2) = (io.output_shape[1], io.output_shape[2]);
        let ambiguous =
            (d1 > 0).then(|| decode::ambiguous_formats(d1 as usize, d2 as usize, io.input_w, io.input_h)).flatten();
        let undecided = ambiguous.filter(|_| opts.format.is_none());
        let unchecked = match (ambiguous, opts.format) {
            (Some([a, b]), Some(given)) if given == a || given == b => Some(if given == a { [a, b] } else { [b, a] }),
            _ => None,
        };
        let ModelIo { input_name, input_shape, output_name, output_shape, batch, input_w, input_h } = io;
        let names = match &opts.names {
            Some(p) => {
                let n = read_names(p)?;
                if n.len() != num_classes {
                    return Err(Error::file(
                        p,
                        format!("has {} names but the model has {num_classes} classes", n.len()),
                    ));
                }
                Some(n)
            }
            None => None,
        };
        let classes = opts.classes.resolve(num_classes, opts.names.as_deref().zip(names.as_deref()))?;
        let (channel_order, pixel_scale, letterbox) = input_layout(format, &opts);
        let info = ModelInfo {
            path: model.to_path_buf(),
            input_name,
            input_shape,
            output_name,
            output_shape,
            batch,
            input_w,
            input_h,
            format,
            format_detected,
            format_trial: None,
            num_classes,
            channel_order,
            pixel_scale,
            letterbox,
            runtime: opts.runtime,
            ep: opts.ep,
        };
        Ok(Detector {
            session,
            info,
            names,
            classes,
            opts,
            input: Vec::new(),
            timings: Timings::default(),
            undecided,
            unchecked,
        })
    }

    /// Runs `img` as each of `candidates` (with its input layout) and judges its boxes; leaves the
    /// detector on `candidates[0]`.
    fn trial_formats(&mut self, img: RgbRef, candidates: [Format; 2]) -> Result<Vec<(Format, decode::Plausibility)>> {
        let mut trial = Vec::with_capacity(2);
        for f in candidates {
            self.set_format(f);
            let batch = self.info.batch.unwrap_or(1);
            let mut input = std::mem::take(&mut self.input);
            self.preprocess(&[img], batch, &mut input);
            let out = self.run(&input, batch);
            self.input = input;
            let (shape, data) = out?;
            let (d1, d2) = (shape.get(1).copied().unwrap_or(0), shape.get(2).copied().unwrap_or(0));
            if shape.len() != 3 || d2 < 6 || data.len() < d1 * d2 {
                return Err(Error::Model {
                    path: self.info.path.clone(),
                    message: format!("output has shape {shape:?}; expected [B, N, 5+nc]"),
                });
            }
            let p = decode::plausibility(f, &data[..d1 * d2], d1, d2, self.info.input_w, self.info.input_h);
            trial.push((f, p));
        }
        self.set_format(candidates[0]);
        Ok(trial)
    }

    /// Where the output shape fits two layouts: keeps the one whose boxes are plausible on `img`;
    /// neither or both is an error asking for the format.
    fn decide_format(&mut self, img: RgbRef, candidates: [Format; 2]) -> Result<()> {
        let trial = self.trial_formats(img, candidates)?;
        let fits: Vec<Format> = trial.iter().filter(|(_, p)| p.holds()).map(|&(f, _)| f).collect();
        let [chosen] = fits[..] else {
            // Still undecided: the next frame tries again, from the first layout.
            return Err(Error::Model {
                path: self.info.path.clone(),
                message: format!(
                    "output {:?} fits {} alike, and on the first frame {} gives plausible boxes ({}); give the format (--format {} or --format {})",
                    self.info.output_shape,
                    candidates.map(Format::name).join(" and "),
                    if fits.is_empty() { "neither" } else { "each" },
                    trial_text(&trial),
                    candidates[0].name(),
                    candidates[1].name(),
                ),
            });
        };
        self.set_format(chosen);
        self.info.format_trial = Some(trial);
        self.undecided = None;
        Ok(())
    }

    /// Where the options give one of two layouts the shape fits: on the first frame with boxes, the
    /// given layout must not be the implausible one while the other is plausible.
    fn check_given_format(&mut self, img: RgbRef, given: [Format; 2]) -> Result<()> {
        let trial = self.trial_formats(img, given)?;
        let (ours, other) = (trial[0].1, trial[1].1);
        if ours.rows == 0 && other.rows == 0 {
            return Ok(()); // nothing to judge by: the next frame checks
        }
        // A refused layout stays unchecked, so that no later frame runs on it.
        if !ours.holds() && other.holds() {
            return Err(Error::Model {
                path: self.info.path.clone(),
                message: format!(
                    "--format {} gives implausible boxes on the first frame, and {} plausible ones ({}); the model looks like {}: give --format {}, or leave --format out",
                    given[0].name(),
                    given[1].name(),
                    trial_text(&trial),
                    given[1].name(),
                    given[1].name(),
                ),
            });
        }
        self.unchecked = None;
        self.info.format_trial = Some(trial);
        Ok(())
    }

    /// Makes `format` the output layout, with its input layout where the options leave it open.
    fn set_format(&mut self, format: Format) {
        let (c, p, l) = input_layout(format, &self.opts);
        (self.info.format, self.info.channel_order, self.info.pixel_scale, self.info.letterbox) = (format, c, p, l);
    }

    /// What was read from the model. Where the output shape fits two layouts, `format` is
    /// provisional until the first frame decides it ([`ModelInfo::format_trial`]).
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The class names, if a names file was given.
    pub fn names(&self) -> Option<&[String]> {
        self.names.as_deref()
    }

    /// Timings of the last [`Detector::detect`] or [`Detector::detect_batch`] call (all its images).
    pub fn last_timings(&self) -> Timings {
        self.timings
    }

    /// Detects in one image; boxes in pixels of `img`, by descending score. No fruit = empty.
    pub fn detect<'f>(&mut self, img: impl Into<RgbRef<'f>>) -> Result<Vec<Detection>> {
        Ok(self.detect_batch(&[img.into()])?.pop().unwrap_or_default())
    }

    /// Detects in several images, in runs of the model's batch size (dynamic batch: up to
    /// `max_batch` images a run); one result per image.
    pub fn detect_batch<'f, F: Into<RgbRef<'f>> + Copy>(&mut self, imgs: &[F]) -> Result<Vec<Vec<Detection>>> {
        let imgs: Vec<RgbRef> = imgs.iter().map(|&i| i.into()).collect();
        if let Some(i) = imgs.iter().position(|im| im.width() == 0 || im.height() == 0) {
            return Err(Error::invalid(format!("image {i} of the batch has zero size")));
        }
        if let (Some(c), Some(&first)) = (self.undecided, imgs.first()) {
            self.decide_format(first, c)?;
        }
        if let (Some(c), Some(&first)) = (self.unchecked, imgs.first()) {
            self.check_given_format(first, c)?;
        }
        let chunk = self.info.batch.unwrap_or(self.opts.max_batch).max(1);
        let mut all = Vec::with_capacity(imgs.len());
        let mut t = Timings::default();
        for part in imgs.chunks(chunk) {
            let t0 = Instant::now();
            let run_batch = self.info.batch.unwrap_or(part.len());
            let mut input = std::mem::take(&mut self.input);
            let lbs = self.preprocess(part, run_batch, &mut input);
            let t1 = Instant::now();
            let out = self.run(&input, run_batch);
            self.input = input;
            let (shape, data) = out?;
            let t2 = Instant::now();
            all.extend(self.postprocess(&shape, &data, &lbs)?);
            let t3 = Instant::now();
            t.pre_ms += (t1 - t0).as_secs_f64() * 1e3;
            t.infer_ms += (t2 - t1).as_secs_f64() * 1e3;
            t.post_ms += (t3 - t2).as_secs_f64() * 1e3;
        }
        self.timings = t;
        Ok(all)
    }

    /// Letterboxes `imgs` into `input` as one NCHW batch of `batch` slots (unused slots are padding);
    /// returns the geometry of each image.
    pub fn preprocess<'f, F: Into<RgbRef<'f>> + Copy>(
        &self,
        imgs: &[F],
        batch: usize,
        input: &mut Vec<f32>,
    ) -> Vec<Letterbox> {
        let imgs: Vec<RgbRef> = imgs.iter().map(|&i| i.into()).collect();
        let (w, h) = (self.info.input_w, self.info.input_h);
        let per = 3 * (w * h) as usize;
        input.resize(batch.max(imgs.len()) * per, 0.0);
        let mut lbs = Vec::with_capacity(imgs.len());
        for (i, slot) in input.chunks_exact_mut(per).enumerate() {
            match imgs.get(i) {
                Some(img) => {
                    let lb = Letterbox::new(img.width(), img.height(), w, h, self.info.letterbox);
                    lb.fill(img, self.info.channel_order, self.info.pixel_scale, slot);
                    lbs.push(lb);
                }
                None => slot.fill(0.0),
            }
        }
        lbs
    }

    /// Runs the model on a prepared batch; returns the first output's shape and values.
    pub fn run(&mut self, input: &[f32], batch: usize) -> Result<(Vec<usize>, Vec<f32>)> {
        let (w, h) = (self.info.input_w as usize, self.info.input_h as usize);
        let path = self.info.path.clone();
        let merr = |e: ort::Error| Error::Model { path: path.clone(), message: format!("inference failed: {e}") };
        let need = batch * 3 * h * w;
        if batch == 0 || input.len() < need {
            return Err(Error::invalid(format!("input holds {} values; batch {batch} needs {need}", input.len())));
        }
        let tensor = TensorRef::from_array_view(([batch, 3, h, w], &input[..need])).map_err(merr)?;
        let outputs = self.session.run(ort::inputs![self.info.input_name.as_str() => tensor]).map_err(merr)?;
        let (shape, data) = outputs[0].try_extract_tensor::<f32>().map_err(merr)?;
        Ok((shape.iter().map(|&d| d as usize).collect(), data.to_vec()))
    }

    /// Decodes a raw output of shape `[B, d1, d2]` for the images of `lbs` (the first `lbs.len()`
    /// batch slots): threshold, class filter, NMS, boxes mapped back to each image and clipped.
    pub fn postprocess(&self, shape: &[usize], data: &[f32], lbs: &[Letterbox]) -> Result<Vec<Vec<Detection>>> {
        let bad = |m: String| Error::Model { path: self.info.path.clone(), message: m };
        if shape.len() != 3 || shape[0] < lbs.len() || data.len() != shape.iter().product::<usize>() {
            return Err(bad(format!("output has shape {shape:?}; expected [{}, N, C]", lbs.len())));
        }
        let (d1, d2) = (shape[1], shape[2]);
        let (w, h) = (self.info.input_w, self.info.input_h);
        let nc = decode::class_count(self.info.format, d1, d2, w, h)
            .map_err(|m| bad(format!("output has shape {shape:?}, expected for {}: {m}", self.info.format.name())))?;
        if nc != self.info.num_classes {
            return Err(bad(format!("output has {nc} classes, the model declared {}", self.info.num_classes)));
        }
        let p = DecodeParams { conf: self.opts.conf, classes: self.classes.as_deref() };
        let per = d1 * d2;
        Ok(lbs
            .iter()
            .enumerate()
            .map(|(i, lb)| {
                let cands = decode::decode(self.info.format, &data[i * per..(i + 1) * per], d1, d2, w, h, &p);
                let keep = nms(&cands, self.opts.iou, self.opts.max_det, !self.opts.class_agnostic);
                keep.iter().filter_map(|&k| self.to_detection(&cands[k], lb)).collect()
            })
            .collect())
    }

    fn to_detection(&self, b: &ScoredBox, lb: &Letterbox) -> Option<Detection> {
        let (x1, y1) = lb.to_image(b.x1, b.y1);
        let (x2, y2) = lb.to_image(b.x2, b.y2);
        let (sw, sh) = (lb.src_w as f32, lb.src_h as f32);
        let (x1, y1, x2, y2) = (x1.clamp(0.0, sw), y1.clamp(0.0, sh), x2.clamp(0.0, sw), y2.clamp(0.0, sh));
        // A box wholly in the padding clips to nothing; a non-finite one is a broken output row.
        let ok = x2 > x1 && y2 > y1 && b.score.is_finite(); // false for NaN too
        if !ok {
            return None;
        }
        Some(Detection {
            bbox: crate::rect::PixelBox::from_edges(x1, y1, x2, y2),
            score: b.score,
            class_id: b.class_id,
            class_name: self.names.as_ref().and_then(|n| n.get(b.class_id).cloned()),
        })
    }
}
