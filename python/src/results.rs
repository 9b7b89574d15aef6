//! The result classes: `Location`, `Fruit`, `FrameResult` and `Segment`. Each pickles (for Ray,
//! multiprocessing) as its fields, rebuilt by the private class method `_from_state`.

use crate::arrays::{bool_mask_2d, f32_2d};
use crate::{PyCamera, json_to_py, kind_name, to_json};
use citrus_loc::locate::Location;
use citrus_loc::pipeline::FrameOutput;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyType};

fn missing(name: &str) -> PyErr {
    PyValueError::new_err(format!("pickled state: no field {name:?}"))
}

/// `__reduce__` and `_from_state` of a `get_all` class: its fields by name, read back by name.
macro_rules! pickled {
    ($t:ident { $($f:ident),+ $(,)? }) => {
        #[pymethods]
        impl $t {
            fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
                let state = PyDict::new(slf.py());
                $(state.set_item(stringify!($f), slf.getattr(stringify!($f))?)?;)+
                Ok((slf.get_type().getattr("_from_state")?, (state,)))
            }

            /// Rebuilds a pickled value from its fields.
            #[classmethod]
            fn _from_state(_cls: &Bound<'_, PyType>, state: &Bound<'_, PyDict>) -> PyResult<Self> {
                Ok($t { $($f: state.get_item(stringify!($f))?.ok_or_else(|| missing(stringify!($f)))?.extract()?),+ })
            }
        }
    };
}

/// Algorithm 1's result for one fruit, and the shape fit's (mm, px): the frame JSON's `location`.
/// `None` where the fruit had no depth, or where the fit did not run.
#[pyclass(name = "Location", module = "citrus_loc", frozen)]
pub struct PyLocation {
    inner: Location,
}

fn json_or_none<'py, T: serde::Serialize>(py: Python<'py>, v: &Option<T>) -> PyResult<Option<Bound<'py, PyAny>>> {
    v.as_ref().map(|v| json_to_py(py, &to_json(v)?)).transpose()
}

/// A unit enum's JSON name (`"no_depth"`).
fn json_name<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

#[pymethods]
impl PyLocation {
    #[getter]
    fn dx_mm(&self) -> Option<f64> {
        self.inner.dx_mm
    }
    #[getter]
    fn dy_mm(&self) -> Option<f64> {
        self.inner.dy_mm
    }
    #[getter]
    fn dz_mm(&self) -> Option<f64> {
        self.inner.dz_mm
    }
    #[getter]
    fn q0_px(&self) -> Option<[u32; 2]> {
        self.inner.q0_px
    }
    #[getter]
    fn q0_mm(&self) -> Option<[f64; 3]> {
        self.inner.q0_mm
    }
    #[getter]
    fn distance_mm(&self) -> Option<f64> {
        self.inner.distance_mm
    }
    #[getter]
    fn centre_mm(&self) -> Option<[f64; 3]> {
        self.inner.centre_mm
    }
    #[getter]
    fn centre_on_ray_mm(&self) -> Option<[f64; 3]> {
        self.inner.centre_on_ray_mm
    }
    #[getter]
    fn corners_mm(&self) -> Option<[[f64; 3]; 8]> {
        self.inner.corners_mm
    }
    #[getter]
    fn corners_px(&self) -> Option<[[f64; 2]; 8]> {
        self.inner.corners_px
    }
    /// What is missing or approximate (the flags' names, as in the frame JSON).
    #[getter]
    fn flags(&self) -> Vec<String> {
        self.inner.flags.iter().map(json_name).collect()
    }
    /// The extreme pixels A (left), B (top), C (right), D (bottom) of I_C: dicts of `u_px`, `v_px`,
    /// `depth_mm`, `point_mm`.
    #[getter]
    fn a<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        json_or_none(py, &self.inner.a)
    }
    #[getter]
    fn b<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        json_or_none(py, &self.inner.b)
    }
    #[getter]
    fn c<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        json_or_none(py, &self.inner.c)
    }
    #[getter]
    fn d<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        json_or_none(py, &self.inner.d)
    }
    /// `"algorithm1"` or `"fit"`: the size mode asked for.
    #[getter]
    fn size_mode(&self) -> String {
        json_name(&self.inner.size_mode)
    }
    /// Fit: RMS distance of the silhouette points to the ellipse, px.
    #[getter]
    fn fit_rms_px(&self) -> Option<f64> {
        self.inner.fit_rms_px
    }
    /// Fit: the same at the fruit's depth, mm.
    #[getter]
    fn fit_rms_mm(&self) -> Option<f64> {
        self.inner.fit_rms_mm
    }
    /// Fit: share of the contour judged occluded, 0..1.
    #[getter]
    fn occluded_share(&self) -> Option<f64> {
        self.inner.occluded_share
    }
    /// Fit: the silhouette ellipse, `{"centre_px", "semi_axes_px", "angle_rad"}` (frame px, radians).
    #[getter]
    fn ellipse_px<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        json_or_none(py, &self.inner.ellipse_px)
    }
    /// Fit: why it was refused (`"poor_fit"`, ...).
    #[getter]
    fn fit_refused(&self) -> Option<String> {
        self.inner.fit_refused.as_ref().map(json_name)
    }
    /// Fit: where d_z came from (`"ellipsoid"`, `"sphere"`, `"regression"`).
    #[getter]
    fn dz_source(&self) -> Option<String> {
        self.inner.dz_source.as_ref().map(json_name)
    }
    /// Which method sized the fruit: `"fit"` or `"algorithm1"` (None with no size).
    #[getter]
    fn size_source(&self) -> Option<String> {
        self.inner.size_source.as_ref().map(json_name)
    }
    /// A rough size uncertainty, mm (ranks the likely-wrong sizes first).
    #[getter]
    fn size_uncertainty_mm(&self) -> Option<f64> {
        self.inner.size_uncertainty_mm
    }
    /// The frame JSON's `location` as a dict.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &to_json(&self.inner)?)
    }
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        Ok((slf.get_type().getattr("_from_state")?, (to_json(&slf.get().inner)?,)))
    }
    /// Rebuilds a pickled location from its JSON.
    #[classmethod]
    fn _from_state(_cls: &Bound<'_, PyType>, state: &str) -> PyResult<Self> {
        let inner = serde_json::from_str(state).map_err(|e| PyValueError::new_err(format!("pickled location: {e}")))?;
        Ok(PyLocation { inner })
    }
    fn __repr__(&self) -> String {
        format!(
            "Location(distance_mm={:?}, dx_mm={:?}, dy_mm={:?})",
            self.inner.distance_mm, self.inner.dx_mm, self.inner.dy_mm
        )
    }
}

/// One fruit of a frame: the record fields of the frame JSON plus its masks and restored depth.
#[pyclass(name = "Fruit", module = "citrus_loc", frozen, get_all)]
pub struct PyFruit {
    index: usize,
    bbox: (f32, f32, f32, f32),
    score: f32,
    class_name: Option<String>,
    crop: (u32, u32, u32, u32),
    otsu_t: u8,
    region_area_px: u32,
    hull_area_px: u32,
    hull_px: Vec<[i32; 2]>,
    restore: Py<PyAny>,
    location: Py<PyLocation>,
    region: Py<PyAny>,
    hull: Py<PyAny>,
    depth_mm: Py<PyAny>,
    variance_mm2: Option<Py<PyAny>>,
}

pickled!(PyFruit {
    index,
    bbox,
    score,
    class_name,
    crop,
    otsu_t,
    region_area_px,
    hull_area_px,
    hull_px,
    restore,
    location,
    region,
    hull,
    depth_mm,
    variance_mm2
});

/// One box's segmentation: the crop (frame px) its masks cover, the Otsu threshold, the Cr-Cb map
/// and the masks I_O (`region`) and I_C (`hull`) as bool arrays of the crop's size.
#[pyclass(name = "Segment", module = "citrus_loc", frozen, get_all)]
pub struct PySegment {
    pub index: usize,
    pub bbox: (f32, f32, f32, f32),
    pub crop: (u32, u32, u32, u32),
    pub t: u8,
    pub crcb: Py<PyAny>,
    pub region: Py<PyAny>,
    pub hull: Py<PyAny>,
    pub region_area: u32,
    pub hull_area: u32,
    pub hull_px: Vec<[i32; 2]>,
    pub backend: String,
}

pickled!(PySegment { index, bbox, crop, t, crcb, region, hull, region_area, hull_area, hull_px, backend });

/// The result of one frame.
#[pyclass(name = "FrameResult", module = "citrus_loc", frozen)]
pub struct PyFrameResult {
    pub(crate) json: String,
    fruits: Py<PyList>,
    backend: String,
    restore_backend: String,
    adapter: String,
    times: String,
    width: u32,
    height: u32,
    camera: Py<PyCamera>,
    skipped: Vec<(usize, String)>,
    repr: String,
}

#[pymethods]
impl PyFrameResult {
    /// The fruits, in the detector's order.
    #[getter]
    fn fruits(&self, py: Python<'_>) -> Py<PyList> {
        self.fruits.clone_ref(py)
    }
    /// The segmentation backend that ran: `"gpu"` or `"cpu"`.
    #[getter]
    fn backend(&self) -> String {
        self.backend.clone()
    }
    /// The restoration backend that ran.
    #[getter]
    fn restore_backend(&self) -> String {
        self.restore_backend.clone()
    }
    /// The GPU adapter (or `"cpu"`).
    #[getter]
    fn adapter(&self) -> String {
        self.adapter.clone()
    }
    /// Stage times, ms: `segment_ms`, `restore_ms`, `locate_ms`, `total_ms` (after detection).
    #[getter]
    fn times<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &self.times)
    }
    #[getter]
    fn width(&self) -> u32 {
        self.width
    }
    #[getter]
    fn height(&self) -> u32 {
        self.height
    }
    #[getter]
    fn camera(&self, py: Python<'_>) -> Py<PyCamera> {
        self.camera.clone_ref(py)
    }
    /// Detections left out, as `(index, reason)`.
    #[getter]
    fn skipped(&self) -> Vec<(usize, String)> {
        self.skipped.clone()
    }
    /// The frame JSON (schema `citrus-loc.frame/1`) as a dict: what `citrus-loc run` writes.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &self.json)
    }
    /// The frame JSON as text, formatted as `citrus-loc run` writes it.
    fn to_json(&self) -> String {
        self.json.clone()
    }
    fn __repr__(&self) -> String {
        self.repr.clone()
    }
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let (py, r) = (slf.py(), slf.get());
        let state = PyDict::new(py);
        state.set_item("json", &r.json)?;
        state.set_item("fruits", r.fruits.bind(py))?;
        state.set_item("backend", &r.backend)?;
        state.set_item("restore_backend", &r.restore_backend)?;
        state.set_item("adapter", &r.adapter)?;
        state.set_item("times", &r.times)?;
        state.set_item("width", r.width)?;
        state.set_item("height", r.height)?;
        state.set_item("camera", r.camera.bind(py))?;
        state.set_item("skipped", r.skipped.clone())?;
        state.set_item("repr", &r.repr)?;
        Ok((slf.get_type().getattr("_from_state")?, (state,)))
    }
    /// Rebuilds a pickled result from its fields.
    #[classmethod]
    fn _from_state(_cls: &Bound<'_, PyType>, state: &Bound<'_, PyDict>) -> PyResult<Self> {
        let get = |name: &str| state.get_item(name)?.ok_or_else(|| missing(name));
        Ok(PyFrameResult {
            json: get("json")?.extract()?,
            fruits: get("fruits")?.cast_into::<PyList>()?.unbind(),
            backend: get("backend")?.extract()?,
            restore_backend: get("restore_backend")?.extract()?,
            adapter: get("adapter")?.extract()?,
            times: get("times")?.extract()?,
            width: get("width")?.extract()?,
            height: get("height")?.extract()?,
            camera: get("camera")?.extract()?,
            skipped: get("skipped")?.extract()?,
            repr: get("repr")?.extract()?,
        })
    }
}

/// One fruit's Python object: its record, masks and restored depth.
fn fruit(
    py: Python<'_>,
    f: &citrus_loc::pipeline::FruitRecord,
    s: &citrus_loc::segment::BoxSegmentation,
    r: &citrus_loc::restore::RestoredBox,
) -> PyResult<PyFruit> {
    let (w, h) = (s.crop.w, s.crop.h);
    Ok(PyFruit {
        index: f.index,
        bbox: (f.bbox.x, f.bbox.y, f.bbox.w, f.bbox.h),
        score: f.score,
        class_name: f.class_name.clone(),
        crop: (f.crop.x, f.crop.y, f.crop.w, f.crop.h),
        otsu_t: f.otsu_t,
        region_area_px: f.region_area_px,
        hull_area_px: f.hull_area_px,
        hull_px: f.hull_px.clone(),
        restore: json_to_py(py, &to_json(&f.restore)?)?.unbind(),
        location: Py::new(py, PyLocation { inner: f.location.clone() })?,
        region: bool_mask_2d(py, s.region.as_raw(), w, h)?.into_any().unbind(),
        hull: bool_mask_2d(py, s.hull_mask.as_raw(), w, h)?.into_any().unbind(),
        depth_mm: f32_2d(py, r.depth_mm.clone(), w, h)?.into_any().unbind(),
        variance_mm2: match &r.variance_mm2 {
            Some(v) => Some(f32_2d(py, v.clone(), w, h)?.into_any().unbind()),
            None => None,
        },
    })
}

/// The Python result of one frame.
pub fn frame_result(py: Python<'_>, out: FrameOutput) -> PyResult<PyFrameResult> {
    let rec = &out.record;
    let fruits = PyList::empty(py);
    for ((f, s), r) in rec.fruits.iter().zip(&out.segments).zip(&out.restored) {
        fruits.append(Py::new(py, fruit(py, f, s, r)?)?)?;
    }
    Ok(PyFrameResult {
        json: to_json(rec)?,
        fruits: fruits.unbind(),
        backend: kind_name(rec.segment_backend.backend),
        restore_backend: kind_name(rec.restore_backend.backend),
        adapter: rec.segment_backend.adapter.clone(),
        times: to_json(&rec.times)?,
        width: rec.width,
        height: rec.height,
        camera: Py::new(py, PyCamera { inner: rec.camera })?,
        skipped: rec.skipped.iter().map(|s| (s.index, s.reason.clone())).collect(),
        repr: format!(
            "FrameResult({}x{}, {} fruit, backend={}, {:.1} ms)",
            rec.width,
            rec.height,
            rec.fruits.len(),
            rec.segment_backend,
            rec.times.total_ms
        ),
    })
}
