//! `cl.Tracker`: the library's tracker ([`citrus_loc::track`]) over `FrameResult`s or frame JSON
//! dicts, frame after frame.

use crate::errors::to_py;
use crate::{PyFrameResult, json_to_py, to_json};
use citrus_loc::track::{FrameObservations, TrackOptions, Tracker};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::sync::Mutex;

/// Tracks fruit across frames and counts them (docs/tracking.md). `update` takes each frame's
/// result in turn and returns each fruit's `track_id` (None until its track is counted).
#[pyclass(name = "Tracker", module = "citrus_loc")]
pub struct PyTracker {
    inner: Mutex<Tracker>,
}

fn lock(t: &Mutex<Tracker>) -> std::sync::MutexGuard<'_, Tracker> {
    t.lock().unwrap_or_else(|p| p.into_inner())
}

#[pymethods]
impl PyTracker {
    #[new]
    #[pyo3(signature = (max_age=10, min_hits=3, high_score=0.5, low_score=0.1, min_iou=0.2))]
    fn new(max_age: u32, min_hits: u32, high_score: f32, low_score: f32, min_iou: f64) -> PyResult<Self> {
        let o = TrackOptions { max_age, min_hits, high_score, low_score, min_iou, ..Default::default() };
        let t = Tracker::new(o).map_err(to_py)?;
        Ok(PyTracker { inner: Mutex::new(t) })
    }

    /// Tracks the next frame: a `FrameResult` from `Pipeline.run`, or a frame JSON dict (as `run`
    /// writes it). Returns one `track_id` (int, or None while not counted) per fruit, in order.
    fn update(&self, py: Python<'_>, result: &Bound<'_, PyAny>) -> PyResult<Vec<Option<u64>>> {
        let mut t = lock(&self.inner);
        // A FrameResult carries its frame JSON: both forms go through the same reading.
        let text: String = if let Ok(r) = result.cast::<PyFrameResult>() {
            r.get().json.clone()
        } else {
            py.import("json")?
                .call_method1("dumps", (result,))?
                .extract()
                .map_err(|_| PyValueError::new_err("result: expected a FrameResult or a frame JSON dict"))?
        };
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| PyValueError::new_err(format!("result: {e}")))?;
        let f = FrameObservations::from_json(&v)
            .map_err(|e| PyValueError::new_err(format!("result: {}", crate::errors::message(&e))))?;
        Ok(t.update_observations(&f.camera, &f.fruits).iter().map(|f| f.track_id).collect())
    }

    /// The counted fruit so far, as dicts (as `tracks.json` lists them, frames 0-based): `track_id`,
    /// `first_frame`, `last_frame`, `frames`, `dx_mm`/`dy_mm`/`dz_mm` (`median_mm`, `mad_mm`, `n`),
    /// `best`, `best_bbox`, `best_centre_mm`, `views`.
    fn counted<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let c = lock(&self.inner).counted();
        json_to_py(py, &to_json(&c)?)
    }

    /// Frames given so far.
    #[getter]
    fn frames(&self) -> usize {
        lock(&self.inner).frames()
    }

    fn __repr__(&self) -> String {
        let t = lock(&self.inner);
        format!("Tracker({} frames, {} counted)", t.frames(), t.counted().len())
    }
}
