//! numpy arrays in and out, with the checks that name the argument at fault.
//!
//! Contiguous float32 depth is read in place; uint16 depth is converted once (0 and 65535 = missing,
//! as the CLI reads a u16 PNG); a non-contiguous array is copied once. A contiguous colour image is
//! read in place too (the library takes a borrowed `RgbRef`); a non-contiguous one is copied once.

use citrus_loc::RgbRef;
use image::{GrayImage, RgbImage};
use numpy::ndarray::{Array2, Array3};
use numpy::{
    IntoPyArray, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// The array's memory in row-major order, where it is C-contiguous (`as_slice` also accepts
/// Fortran order, whose memory is the transpose).
fn c_slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
) -> Option<&'a [T]> {
    if a.is_c_contiguous() { a.as_slice().ok() } else { None }
}

fn err(msg: String) -> PyErr {
    PyValueError::new_err(msg)
}

fn untyped<'a, 'py>(obj: &'a Bound<'py, PyAny>, name: &str) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().map_err(|_| {
        let t = obj.get_type().name().map(|n| n.to_string()).unwrap_or_default();
        err(format!("{name}: expected a numpy array, got {t}"))
    })
}

fn dtype_name(a: &Bound<'_, PyUntypedArray>) -> String {
    a.dtype().str().map(|s| s.to_string()).unwrap_or_else(|_| "?".into())
}

fn is<T: numpy::Element>(a: &Bound<'_, PyUntypedArray>) -> bool {
    a.dtype().is_equiv_to(&numpy::dtype::<T>(a.py()))
}

/// The shape `(height, width)` of a 2-D array argument.
pub fn shape_2d(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(u32, u32)> {
    let a = untyped(obj, name)?;
    if a.ndim() != 2 {
        return Err(err(format!("{name}: expected a 2-D (H, W) array, got shape {:?}", a.shape())));
    }
    let (h, w) = (a.shape()[0], a.shape()[1]);
    if h == 0 || w == 0 || h > u32::MAX as usize || w > u32::MAX as usize {
        return Err(err(format!("{name}: shape {:?} is empty or too large", a.shape())));
    }
    Ok((h as u32, w as u32))
}

/// An H x W x 3 uint8 RGB image: read in place where C-contiguous, else an owned copy.
pub enum RgbArg<'py> {
    Borrowed(numpy::PyReadonlyArray3<'py, u8>, u32, u32),
    Owned(RgbImage),
}

impl<'py> RgbArg<'py> {
    /// Checks dtype (uint8) and shape (H, W, 3).
    pub fn new(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Self> {
        let a = untyped(obj, name)?;
        let s = a.shape();
        if a.ndim() != 3 || s[2] != 3 {
            let got = if a.ndim() == 3 { format!("{} channels", s[2]) } else { format!("shape {s:?}") };
            return Err(err(format!("{name}: expected an (H, W, 3) RGB array, got {got}")));
        }
        if !is::<u8>(a) {
            return Err(err(format!("{name}: expected dtype uint8, got {}", dtype_name(a))));
        }
        let (h, w) = (s[0], s[1]);
        if h == 0 || w == 0 || h > u32::MAX as usize || w > u32::MAX as usize {
            return Err(err(format!("{name}: shape {s:?} is empty or too large")));
        }
        let arr = a.cast::<PyArray3<u8>>()?.readonly();
        if c_slice(&arr).is_some() {
            return Ok(RgbArg::Borrowed(arr, w as u32, h as u32));
        }
        let px: Vec<u8> = arr.as_array().iter().copied().collect();
        RgbImage::from_raw(w as u32, h as u32, px)
            .map(RgbArg::Owned)
            .ok_or_else(|| err(format!("{name}: inconsistent size")))
    }

    /// The pixels as the library's borrowed frame.
    pub fn view(&self) -> RgbRef<'_> {
        match self {
            // The length was checked in `new`, and numpy arrays keep their shape while borrowed.
            RgbArg::Borrowed(a, w, h) => RgbRef::new(*w, *h, c_slice(a).unwrap_or(&[])).unwrap_or_default(),
            RgbArg::Owned(img) => RgbRef::from(img),
        }
    }

    /// (width, height) in px.
    pub fn dimensions(&self) -> (u32, u32) {
        self.view().dimensions()
    }
}

/// A depth argument: float32 read in place where contiguous, else an owned copy in mm.
pub enum DepthArg<'py> {
    Borrowed(PyReadonlyArray2<'py, f32>),
    Owned(Vec<f32>),
}

impl<'py> DepthArg<'py> {
    /// Checks dtype (uint16 or float32 mm) and shape (`(h, w)` of `size` = (w, h)).
    pub fn new(obj: &Bound<'py, PyAny>, name: &str, size: (u32, u32)) -> PyResult<Self> {
        let a = untyped(obj, name)?;
        let (w, h) = size;
        if a.ndim() != 2 {
            return Err(err(format!("{name}: expected a 2-D (H, W) depth array, got shape {:?}", a.shape())));
        }
        if a.shape() != [h as usize, w as usize] {
            return Err(err(format!(
                "{name}: shape {:?} differs from the colour image's ({h}, {w}): depth must be aligned to it",
                a.shape()
            )));
        }
        if is::<f32>(a) {
            let arr = a.cast::<PyArray2<f32>>()?.readonly();
            if c_slice(&arr).is_some() {
                return Ok(DepthArg::Borrowed(arr));
            }
            return Ok(DepthArg::Owned(arr.as_array().iter().copied().collect()));
        }
        if is::<u16>(a) {
            let arr = a.cast::<PyArray2<u16>>()?.readonly();
            let mm = |&r: &u16| if r == 0 || r == u16::MAX { f32::NAN } else { r as f32 };
            return Ok(DepthArg::Owned(match c_slice(&arr) {
                Some(v) => v.iter().map(mm).collect(),
                None => arr.as_array().iter().map(mm).collect(),
            }));
        }
        Err(err(format!("{name}: expected dtype uint16 or float32 (mm), got {}", dtype_name(a))))
    }

    /// The depth, row-major, mm.
    pub fn as_slice(&self) -> &[f32] {
        match self {
            DepthArg::Borrowed(a) => c_slice(a).unwrap_or(&[]),
            DepthArg::Owned(v) => v,
        }
    }
}

/// A mask (bool or uint8, non-zero = in) of `size` = (w, h), as 0/255.
pub fn gray_arg(obj: &Bound<'_, PyAny>, name: &str, size: (u32, u32)) -> PyResult<GrayImage> {
    let a = untyped(obj, name)?;
    let (w, h) = size;
    if a.shape() != [h as usize, w as usize] {
        return Err(err(format!("{name}: shape {:?} differs from the depth map's ({h}, {w})", a.shape())));
    }
    let px: Vec<u8> = if is::<bool>(a) {
        let arr = a.cast::<PyArray2<bool>>()?.readonly();
        arr.as_array().iter().map(|&v| if v { 255 } else { 0 }).collect()
    } else if is::<u8>(a) {
        let arr = a.cast::<PyArray2<u8>>()?.readonly();
        arr.as_array().iter().map(|&v| if v != 0 { 255 } else { 0 }).collect()
    } else {
        return Err(err(format!("{name}: expected a bool or uint8 mask, got dtype {}", dtype_name(a))));
    };
    GrayImage::from_raw(w, h, px).ok_or_else(|| err(format!("{name}: inconsistent size")))
}

/// Any array-like of numbers as rows of float64 (an empty list or an N x 0 array gives no rows).
pub fn float_2d(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vec<f64>>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let kw = pyo3::types::PyDict::new(py);
    kw.set_item("dtype", "float64")?;
    let a = np
        .call_method("asarray", (obj,), Some(&kw))
        .map_err(|e| err(format!("{name}: expected an N x 4..6 array of numbers ({e})")))?;
    let u = untyped(&a, name)?;
    if u.ndim() == 1 && u.shape()[0] == 0 {
        return Ok(Vec::new());
    }
    if u.ndim() != 2 {
        return Err(err(format!("{name}: expected an N x 4..6 array, got shape {:?}", u.shape())));
    }
    let arr = a.cast::<PyArray2<f64>>()?.readonly();
    Ok(arr.as_array().rows().into_iter().map(|r| r.to_vec()).collect())
}

fn shaped<T>(v: Vec<T>, w: u32, h: u32) -> PyResult<Array2<T>> {
    Array2::from_shape_vec((h as usize, w as usize), v).map_err(|e| err(format!("internal shape error: {e}")))
}

/// A 0/non-zero plane as an H x W bool array.
pub fn bool_mask_2d<'py>(py: Python<'py>, raw: &[u8], w: u32, h: u32) -> PyResult<Bound<'py, PyArray2<bool>>> {
    Ok(shaped(raw.iter().map(|&v| v != 0).collect(), w, h)?.into_pyarray(py))
}

/// An H x W uint8 array.
pub fn u8_2d<'py>(py: Python<'py>, raw: Vec<u8>, w: u32, h: u32) -> PyResult<Bound<'py, PyArray2<u8>>> {
    Ok(shaped(raw, w, h)?.into_pyarray(py))
}

/// An H x W float32 array.
pub fn f32_2d<'py>(py: Python<'py>, raw: Vec<f32>, w: u32, h: u32) -> PyResult<Bound<'py, PyArray2<f32>>> {
    Ok(shaped(raw, w, h)?.into_pyarray(py))
}

/// An N x `cols` float32 array from row-major values.
pub fn f32_nx<'py>(py: Python<'py>, flat: Vec<f32>, cols: usize) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let n = flat.len() / cols;
    let a = Array2::from_shape_vec((n, cols), flat).map_err(|e| err(format!("internal shape error: {e}")))?;
    Ok(a.into_pyarray(py))
}

/// An image as H x W x 3 uint8.
pub fn rgb_out<'py>(py: Python<'py>, img: RgbImage) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let (w, h) = img.dimensions();
    let a = Array3::from_shape_vec((h as usize, w as usize, 3), img.into_raw())
        .map_err(|e| err(format!("internal shape error: {e}")))?;
    Ok(a.into_pyarray(py))
}
