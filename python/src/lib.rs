//! Python bindings of citrus-loc: the module `citrus_loc._native`, re-exported by the package
//! `citrus_loc`. Arrays come in and go out as numpy arrays; compute runs with the GIL released.
//!
//! Errors: bad input raises `ValueError` naming the argument, a missing file `OSError`, model and GPU
//! failures `RuntimeError`; a panic in the library becomes a `RuntimeError` too.

mod arrays;
mod detector;
mod errors;
mod results;
mod track;

use arrays::{DepthArg, RgbArg, bool_mask_2d, f32_2d, gray_arg, u8_2d};
use citrus_loc::backend::Backend;
use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::detect::Detection;
use citrus_loc::detect::{AnyDetector, AnyOptions, no_fruit_hint};
use citrus_loc::locate::{DzModel, LocateOptions};
use citrus_loc::pipeline::{FrameInput, FrameOutput, Pipeline, PipelineOptions};
use citrus_loc::restore::depth_io::{DepthScaleCheck, check_depth_scale};
use citrus_loc::restore::variogram::{ModelKind, Variogram};
use citrus_loc::restore::{BoxDepth, Method, RestoreOptions, VariogramChoice, restore_batch};
use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};
use detector::{PipelineArgs, parse_choice};
use errors::{guarded, to_py};
use numpy::PyArray2;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyTuple, PyType};
use results::{PyFrameResult, PyFruit, PyLocation, PySegment, frame_result};
use std::path::PathBuf;
use std::sync::Mutex;

/// `"gpu"` or `"cpu"`, as the frame JSON writes it.
pub(crate) fn kind_name(k: citrus_loc::backend::BackendKind) -> String {
    match k {
        citrus_loc::backend::BackendKind::Gpu => "gpu".into(),
        citrus_loc::backend::BackendKind::Cpu => "cpu".into(),
    }
}

/// JSON text to a Python object (via the `json` module, so that the dict is exactly the file's).
pub(crate) fn json_to_py<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

pub(crate) fn to_json<T: serde::Serialize>(v: &T) -> PyResult<String> {
    serde_json::to_string_pretty(v).map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(format!("JSON: {e}")))
}

/// Pinhole intrinsics of the depth-aligned colour image (px), for `width` x `height` frames.
#[pyclass(name = "Camera", module = "citrus_loc", frozen)]
#[derive(Clone)]
pub(crate) struct PyCamera {
    pub(crate) inner: CameraIntrinsics,
}

#[pymethods]
impl PyCamera {
    #[new]
    #[pyo3(signature = (fx, fy, cx, cy, width, height))]
    fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> PyResult<Self> {
        let inner = CameraIntrinsics { fx_px: fx, fy_px: fy, cx_px: cx, cy_px: cy, width, height };
        inner.check().map_err(|m| PyValueError::new_err(format!("camera: {m}")))?;
        Ok(PyCamera { inner })
    }

    /// Loads a camera file (JSON, ROS CameraInfo YAML, ZED SN*.conf); `width`/`height` pick the ZED
    /// section and, when given, must match the file's image size.
    #[staticmethod]
    #[pyo3(signature = (path, width=None, height=None))]
    fn load(py: Python<'_>, path: PathBuf, width: Option<u32>, height: Option<u32>) -> PyResult<Self> {
        let size = match (width, height) {
            (Some(w), Some(h)) => Some((w, h)),
            (None, None) => None,
            _ => return Err(PyValueError::new_err("width, height: give both or neither")),
        };
        let inner = guarded(py, || CameraIntrinsics::load(&path, size))?;
        Ok(PyCamera { inner })
    }

    #[getter]
    fn fx(&self) -> f64 {
        self.inner.fx_px
    }
    #[getter]
    fn fy(&self) -> f64 {
        self.inner.fy_px
    }
    #[getter]
    fn cx(&self) -> f64 {
        self.inner.cx_px
    }
    #[getter]
    fn cy(&self) -> f64 {
        self.inner.cy_px
    }
    #[getter]
    fn width(&self) -> u32 {
        self.inner.width
    }
    #[getter]
    fn height(&self) -> u32 {
        self.inner.height
    }

    /// The camera as the frame JSON writes it (`fx_px`, ..., `width`, `height`).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &to_json(&self.inner)?)
    }

    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "Camera(fx={}, fy={}, cx={}, cy={}, width={}, height={})",
            c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width, c.height
        )
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other.extract::<PyRef<PyCamera>>().is_ok_and(|o| o.inner == self.inner)
    }

    /// Pickles as its constructor's arguments.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> (Bound<'py, PyType>, CameraArgs) {
        let c = &slf.get().inner;
        (slf.get_type(), (c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width, c.height))
    }
}

/// Boxes given by the caller: an N x 4 (x, y, w, h), N x 5 (+ score) or N x 6 (+ class) array, px.
fn boxes_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Detection>> {
    let a = arrays::float_2d(obj, name)?;
    let cols = a.first().map_or(4, |r| r.len());
    if !(4..=6).contains(&cols) {
        return Err(PyValueError::new_err(format!(
            "{name}: expected N x 4 (x, y, w, h), N x 5 (+ score) or N x 6 (+ class) values, got N x {cols}"
        )));
    }
    a.iter()
        .enumerate()
        .map(|(i, r)| {
            if r[..4].iter().any(|v| !v.is_finite()) || r[2] <= 0.0 || r[3] <= 0.0 {
                return Err(PyValueError::new_err(format!(
                    "{name}: box {i} (x {}, y {}, w {}, h {}) must have a finite position and a positive size",
                    r[0], r[1], r[2], r[3]
                )));
            }
            let score = r.get(4).copied().unwrap_or(1.0);
            if !(0.0..=1.0).contains(&score) {
                return Err(PyValueError::new_err(format!(
                    "{name}: box {i} has score {score}; expected a confidence in 0..1"
                )));
            }
            let class_id = r.get(5).copied().unwrap_or(0.0);
            if !(class_id >= 0.0 && class_id.fract() == 0.0) {
                return Err(PyValueError::new_err(format!("{name}: box {i} has class {class_id}, not an index")));
            }
            Ok(Detection {
                bbox: PixelBox { x: r[0] as f32, y: r[1] as f32, w: r[2] as f32, h: r[3] as f32 },
                score: score as f32,
                class_id: class_id as usize,
                class_name: None,
            })
        })
        .collect()
}

/// Checks that every box covers part of a `w` x `h` frame (the `boxes` argument's error).
fn check_inside(name: &str, boxes: &[Detection], w: u32, h: u32, margin: f32) -> PyResult<()> {
    for (i, d) in boxes.iter().enumerate() {
        let b = d.bbox;
        citrus_loc::segment::crop_rect(&b, margin, w, h, i)
            .map_err(|e| PyValueError::new_err(format!("{name}: {}", errors::message(&e))))?;
    }
    Ok(())
}

/// The whole chain with its backends (GPU pipelines, ONNX session), kept between calls.
#[pyclass(name = "Pipeline", module = "citrus_loc")]
struct PyPipeline {
    pipe: Pipeline,
    detector: Mutex<AnyDetector>,
    description: String,
    args: PipelineArgs,
}

/// One frame's owned inputs, checked.
struct Frame<'py> {
    /// The argument's prefix in messages (`""` or `"frames[3]."`).
    prefix: String,
    rgb: RgbArg<'py>,
    depth: DepthArg<'py>,
    camera: CameraIntrinsics,
    boxes: Option<Vec<Detection>>,
}

fn frame_args<'py>(
    rgb: &Bound<'py, PyAny>,
    depth: &Bound<'py, PyAny>,
    camera: &Bound<'py, PyAny>,
    boxes: Option<&Bound<'py, PyAny>>,
    prefix: &str,
) -> PyResult<Frame<'py>> {
    let rgb = RgbArg::new(rgb, &format!("{prefix}rgb"))?;
    let (w, h) = rgb.dimensions();
    let depth = DepthArg::new(depth, &format!("{prefix}depth"), (w, h))?;
    let cam: PyRef<PyCamera> = camera.extract().map_err(|_| {
        PyValueError::new_err(format!("{prefix}camera: expected a citrus_loc.Camera, got {}", type_name(camera)))
    })?;
    cam.inner.check_size(w, h).map_err(|m| PyValueError::new_err(format!("{prefix}camera: {m}")))?;
    let boxes = boxes.map(|b| boxes_arg(b, &format!("{prefix}boxes"))).transpose()?;
    Ok(Frame { prefix: prefix.to_string(), rgb, depth, camera: cam.inner, boxes })
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
}

/// A frame's colour image, depth (mm), camera and given boxes, borrowed.
type FrameRefs<'a> = (citrus_loc::RgbRef<'a>, &'a [f32], &'a CameraIntrinsics, Option<&'a Vec<Detection>>);

/// Restored depth (mm) and kriging variance (mm², none for the baselines).
type Restored<'py> = (Bound<'py, PyArray2<f32>>, Option<Bound<'py, PyArray2<f32>>>);

impl PyPipeline {
    /// Checks `args` as the CLI checks its flags, then opens the chain and the detector.
    fn build(py: Python<'_>, args: PipelineArgs) -> PyResult<Self> {
        args.check_detector()?;
        let options = args.chain_options()?;
        let (pipe, detector) = guarded(py, || {
            let dz_model = match &args.dz_model {
                Some(p) => DzModel::load(p)?,
                None => DzModel::default(),
            };
            let options = PipelineOptions { locate: LocateOptions { dz_model, ..options.locate }, ..options };
            Ok((Pipeline::new(options)?, AnyDetector::new(&args.detector)?))
        })?;
        let description = detector.name();
        Ok(PyPipeline { pipe, detector: Mutex::new(detector), description, args })
    }

    /// Detects where no boxes were given, checks the depth's units, then runs the chain on every
    /// frame in one batch.
    fn run_frames(&self, py: Python<'_>, frames: &[Frame<'_>]) -> PyResult<Vec<FrameOutput>> {
        // Plain references only: the numpy borrows stay on this side of the released GIL.
        let parts: Vec<FrameRefs> =
            frames.iter().map(|f| (f.rgb.view(), f.depth.as_slice(), &f.camera, f.boxes.as_ref())).collect();
        let dets = guarded(py, || {
            let mut dets = Vec::with_capacity(parts.len());
            for &(rgb, depth_mm, camera, boxes) in &parts {
                dets.push(match boxes {
                    Some(b) => b.clone(),
                    None => self.detector.lock().map_err(|_| poisoned())?.detect(rgb, Some(depth_mm), Some(camera))?,
                });
            }
            Ok(dets)
        })?;
        self.check_depth(py, frames, &parts, &dets)?;
        let (outs, hints) = guarded(py, || {
            let inputs: Vec<FrameInput> = parts
                .iter()
                .zip(&dets)
                .map(|(&(rgb, depth_mm, camera, _), dets)| FrameInput { rgb, depth_mm, camera, detections: dets })
                .collect();
            let outs = self.pipe.run_batch(&inputs)?;
            // Where no fruit came out, what the channels say.
            let hints: Vec<String> = outs
                .iter()
                .zip(&parts)
                .filter(|(o, _)| o.record.fruits.is_empty())
                .filter_map(|(_, &(rgb, ..))| no_fruit_hint(rgb))
                .collect();
            Ok((outs, hints))
        })?;
        for h in hints {
            warn_no_fruit(py, &h)?;
        }
        Ok(outs)
    }

    /// The CLI's depth-units check on each frame with its boxes: a `ValueError` naming the likely
    /// cause, or with `allow_odd_depth` a `UserWarning` (as `--allow-odd-depth`).
    fn check_depth(
        &self,
        py: Python<'_>,
        frames: &[Frame<'_>],
        parts: &[FrameRefs],
        dets: &[Vec<Detection>],
    ) -> PyResult<()> {
        let checks: Vec<DepthScaleCheck> = py.detach(|| {
            parts
                .iter()
                .zip(dets)
                .map(|(&(rgb, depth_mm, camera, _), d)| {
                    let boxes: Vec<PixelBox> = d.iter().map(|d| d.bbox).collect();
                    depth_scale_check(depth_mm, rgb.width(), &boxes, camera.fx_px)
                })
                .collect()
        });
        for (f, c) in frames.iter().zip(&checks) {
            let Some(factor) = c.factor else { continue };
            let fix = match factor {
                f if f.is_nan() => "pass depth in millimetres".to_string(),
                f => format!("pass millimetres (depth * {f})"),
            };
            let msg = format!(
                "{}depth: depth is implausible: {}; {fix} (or allow_odd_depth=True to go on)",
                f.prefix,
                c.describe()
            );
            if !self.args.allow_odd_depth {
                return Err(PyValueError::new_err(msg));
            }
            let category = py.get_type::<pyo3::exceptions::PyUserWarning>();
            PyErr::warn(py, category.as_any(), &std::ffi::CString::new(msg).unwrap_or_default(), 1)?;
        }
        Ok(())
    }
}

/// Frames over this many pixels have their units checked on a regular subsample: the check copies
/// the valid depth it reads (4 bytes a pixel), and a large frame is otherwise read in place.
const DEPTH_CHECK_MAX_PX: usize = 2_000_000;

/// [`check_depth_scale`] on the frame, or on every `s`-th pixel of each `s`-th row of a frame over
/// [`DEPTH_CHECK_MAX_PX`], with the boxes and `fx_px` scaled alike (a box's size in mm is the same).
fn depth_scale_check(depth_mm: &[f32], width: u32, boxes: &[PixelBox], fx_px: f64) -> DepthScaleCheck {
    let w = (width as usize).max(1);
    let s = ((depth_mm.len() as f64 / DEPTH_CHECK_MAX_PX as f64).sqrt().ceil() as usize).max(1);
    if s == 1 {
        return check_depth_scale(depth_mm, width, boxes, fx_px);
    }
    let (sw, sh) = (w.div_ceil(s), (depth_mm.len() / w).div_ceil(s));
    let sub: Vec<f32> = (0..sh).flat_map(|y| (0..sw).map(move |x| depth_mm[y * s * w + x * s])).collect();
    let k = s as f32;
    let scaled: Vec<PixelBox> =
        boxes.iter().map(|b| PixelBox { x: b.x / k, y: b.y / k, w: b.w / k, h: b.h / k }).collect();
    check_depth_scale(&sub, sw as u32, &scaled, fx_px / s as f64)
}

/// A `UserWarning` that no fruit was found, with the likely cause.
fn warn_no_fruit(py: Python<'_>, hint: &str) -> PyResult<()> {
    let msg = std::ffi::CString::new(format!("no fruit found; {hint}")).unwrap_or_default();
    let category = py.get_type::<pyo3::exceptions::PyUserWarning>();
    PyErr::warn(py, category.as_any(), &msg, 1)
}

fn poisoned() -> citrus_loc::Error {
    citrus_loc::Error::Gpu("the detector failed in another thread".into())
}

/// `Camera(fx, fy, cx, cy, width, height)`'s arguments, for pickling.
type CameraArgs = (f64, f64, f64, f64, u32, u32);

#[pymethods]
impl PyPipeline {
    #[new]
    #[pyo3(signature = (
        backend="auto", model=None, *, format=None, names=None, class_name=None, runtime="tract", ort_lib=None,
        ep="cpu", imgsz=None, conf=0.25, iou=0.45, max_det=300, agnostic_nms=false, tile=1, tile_overlap=0.2,
        threads=None, k=16, width_mode=None, diameter_mode=None, size_mode=None, q0_depth=None, dz_model=None,
        margin=0.10, allow_odd_depth=false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        backend: &str,
        model: Option<PathBuf>,
        format: Option<&str>,
        names: Option<PathBuf>,
        class_name: Option<&Bound<'_, PyAny>>,
        runtime: &str,
        ort_lib: Option<PathBuf>,
        ep: &str,
        imgsz: Option<&Bound<'_, PyAny>>,
        conf: f32,
        iou: f32,
        max_det: usize,
        agnostic_nms: bool,
        tile: u32,
        tile_overlap: f32,
        threads: Option<usize>,
        k: usize,
        width_mode: Option<&str>,
        diameter_mode: Option<&str>,
        size_mode: Option<&str>,
        q0_depth: Option<&str>,
        dz_model: Option<PathBuf>,
        margin: f32,
        allow_odd_depth: bool,
    ) -> PyResult<Self> {
        let detector = AnyOptions {
            model,
            format: format.map(|f| parse_choice("format", f)).transpose()?,
            names,
            class_name: detector::class_names(class_name)?,
            runtime: parse_choice("runtime", runtime)?,
            ort_lib,
            ep: parse_choice("ep", ep)?,
            imgsz: detector::input_size(imgsz)?,
            conf,
            iou,
            max_det,
            agnostic_nms,
            tile,
            tile_overlap,
            threads,
            ..Default::default()
        };
        let args = PipelineArgs {
            backend: backend.to_string(),
            detector,
            k,
            width_mode: width_mode.map(str::to_string),
            diameter_mode: diameter_mode.map(str::to_string),
            size_mode: size_mode.map(str::to_string),
            q0_depth: q0_depth.map(str::to_string),
            dz_model,
            margin,
            allow_odd_depth,
        };
        PyPipeline::build(py, args)
    }

    /// The segmentation backend: `"gpu"` or `"cpu"`.
    #[getter]
    fn backend(&self) -> String {
        kind_name(self.pipe.backend().backend)
    }

    /// The GPU adapter's name (or `"cpu"`).
    #[getter]
    fn adapter(&self) -> String {
        self.pipe.backend().adapter
    }

    /// The detector: `"colour proposals"` or `"model (<runtime>)"`.
    #[getter]
    fn detector(&self) -> String {
        self.description.clone()
    }

    /// One frame: `rgb` H x W x 3 uint8 (RGB order), `depth` H x W uint16 or float32 mm (NaN or 0 =
    /// missing), `camera` for W x H frames; `boxes` (N x 4..6, px) replaces the detector.
    #[pyo3(signature = (rgb, depth, camera, boxes=None))]
    fn run(
        &self,
        py: Python<'_>,
        rgb: &Bound<'_, PyAny>,
        depth: &Bound<'_, PyAny>,
        camera: &Bound<'_, PyAny>,
        boxes: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyFrameResult> {
        let f = frame_args(rgb, depth, camera, boxes, "")?;
        let out = self.run_frames(py, std::slice::from_ref(&f))?.remove(0);
        frame_result(py, out)
    }

    /// Several frames, `[(rgb, depth, camera), ...]` or `[(rgb, depth, camera, boxes), ...]`, in one
    /// batch through the GPU or the CPU pool; the results equal those of `run` frame by frame.
    fn run_batch(&self, py: Python<'_>, frames: &Bound<'_, PyAny>) -> PyResult<Vec<PyFrameResult>> {
        let mut args = Vec::new();
        for (i, item) in frames.try_iter()?.enumerate() {
            let item = item?;
            let t = item.cast::<PyTuple>().map_err(|_| {
                PyValueError::new_err(format!("frames[{i}]: expected a tuple (rgb, depth, camera[, boxes])"))
            })?;
            if !(3..=4).contains(&t.len()) {
                return Err(PyValueError::new_err(format!(
                    "frames[{i}]: expected (rgb, depth, camera[, boxes]), got {} items",
                    t.len()
                )));
            }
            let boxes = if t.len() == 4 { Some(t.get_item(3)?).filter(|b| !b.is_none()) } else { None };
            args.push(frame_args(
                &t.get_item(0)?,
                &t.get_item(1)?,
                &t.get_item(2)?,
                boxes.as_ref(),
                &format!("frames[{i}]."),
            )?);
        }
        self.run_frames(py, &args)?.into_iter().map(|o| frame_result(py, o)).collect()
    }

    /// The detector's boxes: N x 6 float32 (x, y, w, h, score, class), px.
    fn detect<'py>(&self, py: Python<'py>, rgb: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let img = RgbArg::new(rgb, "rgb")?;
        let view = img.view();
        let dets = guarded(py, || self.detector.lock().map_err(|_| poisoned())?.detect(view, None, None))?;
        if let Some(h) = dets.is_empty().then(|| no_fruit_hint(view)).flatten() {
            warn_no_fruit(py, &h)?;
        }
        let flat: Vec<f32> =
            dets.iter().flat_map(|d| [d.bbox.x, d.bbox.y, d.bbox.w, d.bbox.h, d.score, d.class_id as f32]).collect();
        arrays::f32_nx(py, flat, 6)
    }

    fn __repr__(&self) -> String {
        format!("Pipeline(backend={}, detector={})", self.pipe.backend(), self.description)
    }

    /// Pickles as its construction arguments: loading one (in a Ray task, another process) opens
    /// its own device and ONNX session, with the same files.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, ())> {
        let ctor = py.import("citrus_loc")?.getattr("Pipeline")?;
        let partial = py.import("functools")?.getattr("partial")?;
        Ok((partial.call((ctor,), Some(&self.args.kwargs(py)?))?, ()))
    }
}

/// Segments every box of one frame (what `citrus-loc segment` writes).
#[pyfunction]
#[pyo3(signature = (rgb, boxes, backend="auto", margin=0.10, keep_all=false, fill_holes=true))]
fn segment(
    py: Python<'_>,
    rgb: &Bound<'_, PyAny>,
    boxes: &Bound<'_, PyAny>,
    backend: &str,
    margin: f32,
    keep_all: bool,
    fill_holes: bool,
) -> PyResult<Vec<PySegment>> {
    let backend: Backend = parse_choice("backend", backend)?;
    let img = RgbArg::new(rgb, "rgb")?;
    let img = img.view();
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(PyValueError::new_err(format!("margin: {margin} must be a non-negative fraction")));
    }
    let dets = boxes_arg(boxes, "boxes")?;
    check_inside("boxes", &dets, img.width(), img.height(), margin)?;
    let params = SegmentParams { margin, keep_all, fill_holes, ..Default::default() };
    let items: Vec<BoxItem> = dets.iter().map(|d| BoxItem { frame: 0, bbox: d.bbox }).collect();
    let out = guarded(py, || Segmenter::new(backend)?.run(&[img], &items, &params))?;
    let used = kind_name(out.backend.backend);
    out.boxes
        .into_iter()
        .enumerate()
        .map(|(i, b)| {
            let (w, h) = (b.crop.w, b.crop.h);
            Ok(PySegment {
                index: i,
                bbox: (b.bbox.x, b.bbox.y, b.bbox.w, b.bbox.h),
                crop: (b.crop.x, b.crop.y, w, h),
                t: b.t,
                crcb: u8_2d(py, b.crcb.into_raw(), w, h)?.into_any().unbind(),
                region: bool_mask_2d(py, b.region.as_raw(), w, h)?.into_any().unbind(),
                hull: bool_mask_2d(py, b.hull_mask.as_raw(), w, h)?.into_any().unbind(),
                region_area: b.region_area,
                hull_area: b.hull_area,
                hull_px: b.hull.iter().map(|&(x, y)| [x + b.crop.x as i32, y + b.crop.y as i32]).collect(),
                backend: used.clone(),
            })
        })
        .collect()
}

fn model_kind(name: &str) -> PyResult<Option<ModelKind>> {
    Ok(match name {
        "best" => None,
        "spherical" => Some(ModelKind::Spherical),
        "exponential" => Some(ModelKind::Exponential),
        "gaussian" => Some(ModelKind::Gaussian),
        "linear" => Some(ModelKind::Linear),
        "power" => Some(ModelKind::Power),
        _ => {
            return Err(PyValueError::new_err(format!(
                "variogram: {name:?} is not one of best, spherical, exponential, gaussian, linear, power"
            )));
        }
    })
}

/// Restores the depth inside `region` (I_C) from the valid depth of `observed` (I_O; default the
/// region), as `citrus-loc restore`. Returns full-size float32 depth (mm) and kriging variance (mm²;
/// `None` for the baselines), NaN where nothing was restored.
#[pyfunction]
#[pyo3(signature = (
    depth, region, observed=None, method="kriging", k=16, *, radius_px=None, outlier_mm=Some(60.0),
    variogram="spherical", variogram_params=None, backend="auto"
))]
#[allow(clippy::too_many_arguments)]
fn restore<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    region: &Bound<'py, PyAny>,
    observed: Option<&Bound<'py, PyAny>>,
    method: &str,
    k: usize,
    radius_px: Option<f64>,
    outlier_mm: Option<f32>,
    variogram: &str,
    variogram_params: Option<Vec<f64>>,
    backend: &str,
) -> PyResult<Restored<'py>> {
    let method: Method = parse_choice("method", method)?;
    let backend: Backend = parse_choice("backend", backend)?;
    let family = model_kind(variogram)?;
    let variogram = match (variogram_params, family) {
        (Some(_), None) => return Err(PyValueError::new_err("variogram_params: needs a model family, not best")),
        (Some(p), Some(f)) => VariogramChoice::Fixed(
            Variogram::from_params(f, &p)
                .map_err(|e| PyValueError::new_err(format!("variogram_params: {}", errors::message(&e))))?,
        ),
        (None, None) => VariogramChoice::Best(ModelKind::ALL.to_vec()),
        (None, Some(f)) => VariogramChoice::Fit(f),
    };
    let opts = RestoreOptions { method, k, radius_px, outlier_mm, variogram, backend, ..Default::default() };
    opts.check().map_err(to_py)?;
    let (h, w) = arrays::shape_2d(depth, "depth")?;
    let depth = DepthArg::new(depth, "depth", (w, h))?;
    let region = gray_arg(region, "region", (w, h))?;
    let observed = match observed {
        Some(o) => gray_arg(o, "observed", (w, h))?,
        None => region.clone(),
    };
    let d = depth.as_slice();
    let mut out = guarded(py, || {
        let b = BoxDepth { width: w, height: h, depth_mm: d, observed: &observed, region: &region };
        restore_batch(&[b], &opts).map(|(v, _)| v)
    })?;
    let r = out.remove(0);
    let var = r.variance_mm2.map(|v| f32_2d(py, v, w, h)).transpose()?;
    Ok((f32_2d(py, r.depth_mm, w, h)?, var))
}

/// Reads an RGB image (PNG, JPEG, TIFF) as H x W x 3 uint8, as the CLI does.
#[pyfunction]
fn load_rgb<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
    let img = guarded(py, || citrus_loc::image_io::load_rgb(&path))?;
    arrays::rgb_out(py, img)
}

/// Reads a depth map (u16 PNG, f32 TIFF, .npy) as H x W float32 mm, NaN where missing, as the CLI
/// does; `units` is one of the CLI's `--depth-units`.
#[pyfunction]
#[pyo3(signature = (path, units="mm", scale=1.0))]
fn read_depth<'py>(py: Python<'py>, path: PathBuf, units: &str, scale: f64) -> PyResult<Bound<'py, PyArray2<f32>>> {
    use citrus_loc::restore::depth_io::{DepthReadOptions, DepthUnits};
    let units: DepthUnits = parse_choice("units", units)?;
    let map = guarded(py, || {
        citrus_loc::restore::depth_io::read_depth(&path, &DepthReadOptions { units, scale, ..Default::default() })
    })?;
    f32_2d(py, map.depth_mm, map.width, map.height)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyCamera>()?;
    m.add_class::<PyPipeline>()?;
    m.add_class::<PyFrameResult>()?;
    m.add_class::<PyFruit>()?;
    m.add_class::<PyLocation>()?;
    m.add_class::<PySegment>()?;
    m.add_class::<track::PyTracker>()?;
    m.add_function(wrap_pyfunction!(segment, m)?)?;
    m.add_function(wrap_pyfunction!(restore, m)?)?;
    m.add_function(wrap_pyfunction!(load_rgb, m)?)?;
    m.add_function(wrap_pyfunction!(read_depth, m)?)?;
    m.add("SCHEMA", citrus_loc::pipeline::SCHEMA)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
