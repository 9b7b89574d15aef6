//! The d_z regression of Hou et al. (2022): the fruit's depth extent from its width and height, with a
//! least-squares fit to measured fruit. Algorithm 1 ([`crate::locate`]) and the shape fit
//! ([`crate::size_fit`]) both use it; it lives apart so that neither imports the other for it.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The d_z regression `d_z = β0 + β1 d_x² + β2 d_y² + β3 d_x + β4 d_y` (all in mm), with its fit quality.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DzModel {
    /// `[β0 (mm), β1 (1/mm), β2 (1/mm), β3, β4]`.
    pub beta: [f64; 5],
    /// Root-mean-square residual of the fit, mm (None when unknown).
    pub rmse_mm: Option<f64>,
    /// Coefficient of determination of the fit (None when unknown).
    pub r2: Option<f64>,
    /// Number of fruit the fit used (None when unknown).
    pub n: Option<usize>,
}

/// The paper's coefficients (fit on 137 fruit: RMSE 4.51 mm, R² 0.940).
pub const PAPER_BETA: [f64; 5] = [16.0728, 0.0028, 0.0018, 0.0264, 0.4133];

impl Default for DzModel {
    fn default() -> Self {
        DzModel { beta: PAPER_BETA, rmse_mm: Some(4.51), r2: Some(0.940), n: Some(137) }
    }
}

/// The regression's RMSE assumed when a model carries none (or a non-finite one), mm: the paper's.
pub const DEFAULT_RMSE_MM: f64 = 4.51;

impl DzModel {
    /// The fit's RMSE in mm, or [`DEFAULT_RMSE_MM`] when the model carries no finite, positive one.
    ///
    /// ```
    /// use citrus_loc::dz_model::{DEFAULT_RMSE_MM, DzModel};
    /// let m = DzModel { rmse_mm: None, ..DzModel::default() };
    /// assert_eq!(m.rmse_or_default_mm(), DEFAULT_RMSE_MM);
    /// ```
    pub fn rmse_or_default_mm(&self) -> f64 {
        self.rmse_mm.filter(|r| r.is_finite() && *r > 0.0).unwrap_or(DEFAULT_RMSE_MM)
    }

    /// d_z in mm from d_x and d_y in mm.
    pub fn dz_mm(&self, dx_mm: f64, dy_mm: f64) -> f64 {
        let b = &self.beta;
        b[0] + b[1] * dx_mm * dx_mm + b[2] * dy_mm * dy_mm + b[3] * dx_mm + b[4] * dy_mm
    }

    /// Reads a model written by [`save`](Self::save) (or `citrus-loc fit-dz`).
    pub fn load(path: &Path) -> Result<Self> {
        let text = crate::files::read_capped_string(path, crate::files::MAX_TEXT_BYTES, "d_z model")?;
        let m: DzModel =
            serde_json::from_str(&text).map_err(|e| Error::file(path, format!("not a d_z model JSON ({e})")))?;
        m.check().map_err(|why| Error::file(path, why))?;
        Ok(m)
    }

    /// Refuses a model that cannot be right: a non-finite β, or a d_z outside 10..=300 mm for some
    /// fruit of d_x, d_y in 30..=150 mm (a citrus seen from 0.2 to 20 m: the regression has no Z, so
    /// the diameters are the whole range). The bounds are exact: d_z is a sum of one quadratic in d_x
    /// and one in d_y, so its extremes lie at the ends or at a vertex of each.
    pub fn check(&self) -> std::result::Result<(), String> {
        let b = &self.beta;
        if b.iter().any(|v| !v.is_finite()) {
            return Err(format!("beta {b:?} has a non-finite value"));
        }
        let (lo, hi) = (30.0, 150.0);
        let range = |a: f64, l: f64| {
            let f = |x: f64| a * x * x + l * x;
            let mut v = vec![f(lo), f(hi)];
            if a != 0.0 && (lo..=hi).contains(&(-l / (2.0 * a))) {
                v.push(f(-l / (2.0 * a)));
            }
            (v.iter().copied().fold(f64::INFINITY, f64::min), v.iter().copied().fold(f64::NEG_INFINITY, f64::max))
        };
        let ((x0, x1), (y0, y1)) = (range(b[1], b[3]), range(b[2], b[4]));
        let (min, max) = (b[0] + x0 + y0, b[0] + x1 + y1);
        if !(min >= 10.0 && max <= 300.0) {
            return Err(format!(
                "beta {b:?} gives d_z from {min:.4e} to {max:.4e} mm for d_x, d_y of {lo}..{hi} mm; a citrus needs 10..300 mm (a unit or typing error?)"
            ));
        }
        Ok(())
    }

    /// Writes the model as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::files::write_json(path, self)
    }
}

/// The diameters (mm) [`fit_dz`] accepts: a citrus fruit is between 1 mm and 1 m across; anything
/// else is a unit or typing error.
pub const DZ_FIT_RANGE_MM: std::ops::RangeInclusive<f64> = 1.0..=1000.0;

/// Fits the d_z regression by least squares to measured `(d_x, d_y, d_z)` triples in mm, and reports
/// the RMSE and R² of the fit on the same samples. Errors on fewer than 5 samples, non-finite values,
/// diameters outside [`DZ_FIT_RANGE_MM`], a degenerate design (e.g. every fruit the same size), a solve
/// that does not converge (bounded iterations) or non-finite coefficients.
pub fn fit_dz(samples: &[(f64, f64, f64)]) -> Result<DzModel> {
    let n = samples.len();
    if n < 5 {
        return Err(Error::invalid(format!("fit d_z: {n} samples, at least 5 are needed for 5 coefficients")));
    }
    if let Some((i, s)) =
        samples.iter().enumerate().find(|(_, s)| !(s.0.is_finite() && s.1.is_finite() && s.2.is_finite()))
    {
        return Err(Error::invalid(format!("fit d_z: sample {} {s:?} has a non-finite value", i + 1)));
    }
    if let Some((i, s)) =
        samples.iter().enumerate().find(|(_, s)| [s.0, s.1, s.2].iter().any(|v| !DZ_FIT_RANGE_MM.contains(v)))
    {
        return Err(Error::invalid(format!(
            "fit d_z: sample {} (dx, dy, dz) = {s:?} mm: every diameter must lie in {}..={} mm",
            i + 1,
            DZ_FIT_RANGE_MM.start(),
            DZ_FIT_RANGE_MM.end()
        )));
    }
    // Columns are scaled to unit maximum so that d_x² (~10^4) and 1 do not differ by orders of magnitude.
    let row = |s: &(f64, f64, f64)| [1.0, s.0 * s.0, s.1 * s.1, s.0, s.1];
    let mut scale = [0.0f64; 5];
    for s in samples {
        for (k, v) in row(s).iter().enumerate() {
            scale[k] = scale[k].max(v.abs());
        }
    }
    if let Some(k) = scale.iter().position(|&v| v == 0.0) {
        return Err(Error::invalid(format!("fit d_z: column {k} of the design is all zero (degenerate data)")));
    }
    let a = nalgebra::DMatrix::from_fn(n, 5, |i, k| row(&samples[i])[k] / scale[k]);
    let b = nalgebra::DVector::from_fn(n, |i, _| samples[i].2);
    // A bounded SVD: nalgebra's plain `svd` iterates until convergence, which NaN never reaches.
    let svd = a.try_svd(true, true, f64::EPSILON, 10_000).ok_or_else(|| {
        Error::invalid(format!("fit d_z: the least-squares solve of the {n} samples did not converge"))
    })?;
    let smax = svd.singular_values.max();
    let tol = smax * 1e-10;
    if svd.rank(tol) < 5 {
        return Err(Error::invalid(format!(
            "fit d_z: the {n} samples do not determine 5 coefficients (degenerate: too few distinct sizes)"
        )));
    }
    let x = svd.solve(&b, tol).map_err(|e| Error::invalid(format!("fit d_z: {e}")))?;
    let beta: [f64; 5] = std::array::from_fn(|k| x[k] / scale[k]);
    if beta.iter().any(|b| !b.is_finite()) {
        return Err(Error::invalid(format!(
            "fit d_z: the fit gave non-finite coefficients {beta:?}; no model written"
        )));
    }
    let mut model = DzModel { beta, rmse_mm: None, r2: None, n: Some(n) };
    let mean = samples.iter().map(|s| s.2).sum::<f64>() / n as f64;
    let (mut ss_res, mut ss_tot) = (0.0, 0.0);
    for s in samples {
        let r = s.2 - model.dz_mm(s.0, s.1);
        ss_res += r * r;
        ss_tot += (s.2 - mean) * (s.2 - mean);
    }
    model.rmse_mm = Some((ss_res / n as f64).sqrt());
    model.r2 = if ss_tot > 0.0 { Some(1.0 - ss_res / ss_tot) } else { None };
    Ok(model)
}
