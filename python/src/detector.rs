//! The arguments of `Pipeline(...)`: parsed and checked by the library's own parsers and checks
//! (the CLI's), kept so that a pickled `Pipeline` can be rebuilt from them on load.

use crate::errors;
use citrus_loc::backend::Backend;
use citrus_loc::choice::Choice;
use citrus_loc::detect::AnyOptions;
use citrus_loc::locate::{DzModel, LocateOptions};
use citrus_loc::pipeline::PipelineOptions;
use citrus_loc::restore::RestoreOptions;
use citrus_loc::segment::SegmentParams;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// A choice's value by its library name, or a `ValueError` naming the argument and the names.
pub fn parse_choice<T: Choice>(arg: &str, value: &str) -> PyResult<T> {
    citrus_loc::choice::parse(value).map_err(|e| PyValueError::new_err(format!("{arg}: {}", errors::message(&e))))
}

fn parse_opt<T: Choice>(arg: &str, value: Option<&str>) -> PyResult<Option<T>> {
    value.map(|v| parse_choice(arg, v)).transpose()
}

/// `class_name`: a name or index, a comma-separated list, or a list.
pub fn class_names(c: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<String>> {
    let Some(c) = c else { return Ok(Vec::new()) };
    match c.extract::<String>() {
        Ok(s) => Ok(s.split(',').map(|s| s.trim().to_string()).collect()),
        Err(_) => c
            .extract::<Vec<String>>()
            .map_err(|_| PyValueError::new_err("class_name: expected a name or index, or a list of them")),
    }
}

/// `imgsz`: N or (width, height), px.
pub fn input_size(v: Option<&Bound<'_, PyAny>>) -> PyResult<Option<(u32, u32)>> {
    let Some(v) = v else { return Ok(None) };
    match v.extract::<u32>() {
        Ok(n) => Ok(Some((n, n))),
        Err(_) => v
            .extract::<(u32, u32)>()
            .map(Some)
            .map_err(|_| PyValueError::new_err("imgsz: expected N or (width, height) in pixels")),
    }
}

/// Everything `Pipeline(...)` was given, in the library's types where they have one.
#[derive(Clone)]
pub struct PipelineArgs {
    pub backend: String,
    pub detector: AnyOptions,
    pub k: usize,
    pub width_mode: Option<String>,
    pub diameter_mode: Option<String>,
    pub size_mode: Option<String>,
    pub q0_depth: Option<String>,
    pub dz_model: Option<PathBuf>,
    pub margin: f32,
    /// Warn instead of refusing depth whose units look wrong (`--allow-odd-depth`).
    pub allow_odd_depth: bool,
}

impl PipelineArgs {
    /// The detector's options, checked as the CLI checks its flags (the error names the parameter).
    pub fn check_detector(&self) -> PyResult<()> {
        self.detector.check().map_err(|e| PyValueError::new_err(e.for_python()))
    }

    /// The chain's options, everything but the d_z model (a file, read without the GIL).
    pub fn chain_options(&self) -> PyResult<PipelineOptions> {
        let backend: Backend = parse_choice("backend", &self.backend)?;
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(PyValueError::new_err(format!("margin: {} must be a non-negative fraction", self.margin)));
        }
        let locate = LocateOptions {
            width_mode: parse_opt("width_mode", self.width_mode.as_deref())?.unwrap_or_default(),
            diameter_mode: parse_opt("diameter_mode", self.diameter_mode.as_deref())?.unwrap_or_default(),
            size_mode: parse_opt("size_mode", self.size_mode.as_deref())?.unwrap_or_default(),
            q0_depth: parse_opt("q0_depth", self.q0_depth.as_deref())?.unwrap_or_default(),
            dz_model: DzModel::default(),
        };
        let restore = RestoreOptions { k: self.k, ..Default::default() };
        restore.check().map_err(|e| PyValueError::new_err(format!("k: {}", errors::message(&e))))?;
        Ok(PipelineOptions {
            backend,
            segment: SegmentParams { margin: self.margin, ..Default::default() },
            restore,
            locate,
        })
    }

    /// The keyword arguments that rebuild this pipeline: `Pipeline(**kwargs)`.
    pub fn kwargs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = &self.detector;
        let kw = PyDict::new(py);
        kw.set_item("backend", &self.backend)?;
        kw.set_item("model", &d.model)?;
        kw.set_item("format", d.format.map(|f| f.choice_name()))?;
        kw.set_item("names", &d.names)?;
        kw.set_item("class_name", (!d.class_name.is_empty()).then_some(&d.class_name))?;
        kw.set_item("runtime", d.runtime.choice_name())?;
        kw.set_item("ort_lib", &d.ort_lib)?;
        kw.set_item("ep", d.ep.choice_name())?;
        kw.set_item("imgsz", d.imgsz)?;
        kw.set_item("conf", d.conf)?;
        kw.set_item("iou", d.iou)?;
        kw.set_item("max_det", d.max_det)?;
        kw.set_item("agnostic_nms", d.agnostic_nms)?;
        kw.set_item("tile", d.tile)?;
        kw.set_item("tile_overlap", d.tile_overlap)?;
        kw.set_item("threads", d.threads)?;
        kw.set_item("k", self.k)?;
        kw.set_item("width_mode", &self.width_mode)?;
        kw.set_item("diameter_mode", &self.diameter_mode)?;
        kw.set_item("size_mode", &self.size_mode)?;
        kw.set_item("q0_depth", &self.q0_depth)?;
        kw.set_item("dz_model", &self.dz_model)?;
        kw.set_item("margin", self.margin)?;
        kw.set_item("allow_odd_depth", self.allow_odd_depth)?;
        Ok(kw)
    }
}
