//! Local ordinary kriging, the CPU reference (f64) of the GPU path's solve (`shaders/krige_chain.wgsl`,
//! whose solve `shaders/common/krige_gen.rs` generates from the reduced form in `lanes.rs`): the same systems
//! (the same neighbours, γ normalised and centred values), solved in f64.
//!
//! For a target s and its n ≤ k nearest data points p_1..p_n, the ordinary-kriging system in the
//! semivariogram form is
//!
//! ```text
//! | γ(p_i − p_j)  1 | |λ|   |γ(s − p_i)|
//! |      1ᵀ       0 | |μ| = |    1     |        (γ(0) = 0 on the diagonal)
//! ```
//!
//! the estimate is Σ λ_i z_i and the kriging variance Σ λ_i γ(s − p_i) + μ (mm²). It is first
//! solved in a reduced form: λ_0 = 1 − Σ λ_i eliminates the constraint and μ and leaves an
//! (n−1)x(n−1) positive-definite system, solved by one LDLᵀ (about a third of the work of LU on
//! the bordered system; the same λ and variance to rounding). When that system is not clearly
//! positive definite (a pivot under [`PIVOT_RATIO`] times the largest), the bordered system above
//! is solved by LU with partial pivoting, which decides regularisation as described below. Both
//! run in a fixed-size workspace:
//! no allocation per target. γ is divided by [`Variogram::normaliser`] first (and tabulated by squared
//! distance for pixel grids) (the weights do not change;
//! the variance is scaled back). Values are centred on the box's mean before they are combined.
//!
//! An ill-conditioned LU system (smallest pivot under [`PIVOT_RATIO`] times the largest) is regularised:
//! `δ·I` (δ = [`REG_START`], then ×10 up to [`REG_MAX`], in normalised units) is subtracted from the
//! γ block, which is a nugget of δ added to the covariance, and the target is flagged
//! [`REGULARISED`]. If even that fails, the estimate is the mean of the neighbours (flag
//! [`FALLBACK_MEAN`]). The output is never NaN for a target that has a neighbour.

// lanes: the reduced LDLᵀ solve; lu: the bordered LU solve; gamma: γ tables; batch: runs of targets.
mod batch;
mod gamma;
mod lanes;
mod lu;
#[cfg(test)]
mod tests;

pub use super::knn::MAX_K;
use super::knn::{Neighbours, PointGrid};
use super::variogram::Variogram;
pub(crate) use batch::{BatchWorkspace, krige_many};
pub(crate) use gamma::GammaTable;
use lanes::{LaneWorkspace, reduced_lanes};
use lu::krige_lu;

/// Pixel flag: the pixel's depth was observed and used as data (I_V).
pub const OBSERVED: u8 = 1;
/// Pixel flag: the pixel was a target (I_in) and got an estimate.
pub const ESTIMATED: u8 = 2;
/// Pixel flag: the pixel was a target but had no neighbour (within the radius): it stays missing.
pub const NO_NEIGHBOURS: u8 = 4;
/// Pixel flag: its system was ill-conditioned and was regularised.
pub const REGULARISED: u8 = 8;
/// Pixel flag: its depth was valid but rejected as an outlier (far from the region's median).
pub const OUTLIER: u8 = 16;
/// Pixel flag: the system could not be solved even regularised; the neighbours' mean was used.
pub const FALLBACK_MEAN: u8 = 32;

/// A system is ill-conditioned when its smallest |pivot| is under this ratio of its largest.
pub const PIVOT_RATIO: f64 = 1e-7;
/// First regularisation (normalised γ units).
pub const REG_START: f64 = 1e-4;
/// Last regularisation tried (normalised γ units).
pub const REG_MAX: f64 = 1e-1;

const N1: usize = MAX_K + 1;

/// One kriged value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Estimate (mm), `NaN` only when there was no neighbour.
    pub value: f64,
    /// Kriging variance (mm², ≥ 0), `NaN` only when there was no neighbour.
    pub variance: f64,
    /// Neighbours used.
    pub neighbours: u32,
    /// [`ESTIMATED`], [`NO_NEIGHBOURS`], possibly with [`REGULARISED`] or [`FALLBACK_MEAN`].
    pub flags: u8,
}

/// Reusable workspace of one kriging solve (about 70 KB, allocated once per call, not per target).
pub(crate) struct Workspace {
    a: Vec<f64>,
    rhs: Vec<f64>,
    x: Vec<f64>,
    b0: Vec<f64>,
    one: LaneWorkspace<1>,
}

impl Default for Workspace {
    fn default() -> Self {
        let v = || vec![0.0; N1];
        Workspace { a: vec![0.0; N1 * N1], rhs: v(), x: v(), b0: v(), one: LaneWorkspace::default() }
    }
}

/// Kriges one target from its neighbours `nb` in `grid`, with values `z` (centred, mm) indexed
/// like the grid's points, and the model's table `g`.
pub(crate) fn krige_one(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable, ws: &mut Workspace) -> Estimate {
    let n = nb.len;
    if n == 0 {
        return Estimate { value: f64::NAN, variance: f64::NAN, neighbours: 0, flags: NO_NEIGHBOURS };
    }
    if let [Some(e)] = reduced_lanes(grid, z, [nb], g, &mut ws.one) {
        return e;
    }
    // Right-hand side: γ(s − p_i) / s (0 at coincident points: exact interpolation), then 1.
    for i in 0..n {
        ws.b0[i] = g.at_d2(nb.d2[i]);
    }
    ws.b0[n] = 1.0;
    krige_lu(grid, z, nb, g, ws)
}

/// Options of local kriging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalOptions {
    /// Neighbours per target (1..=[`MAX_K`]).
    pub k: usize,
    /// Search radius (px), inclusive; `None` = unbounded.
    pub radius_px: Option<f64>,
}

impl Default for LocalOptions {
    fn default() -> Self {
        LocalOptions { k: 16, radius_px: None }
    }
}

/// Ordinary kriging of arbitrary points: data (x, y in px; z in mm), targets (x, y in px). Each
/// target uses its `k` nearest data points (ties by data index). Values are centred on the data mean.
/// Errors when the data or target arrays differ in length, a value is not finite, `k` is outside
/// `1..=MAX_K` or the variogram is invalid.
///
/// ```
/// use citrus_loc::restore::kriging::{LocalOptions, krige_points};
/// use citrus_loc::restore::variogram::Variogram;
/// let (x, y, z) = ([0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0], [10.0, 12.0, 14.0, 16.0]);
/// let v = Variogram::Linear { slope: 1.0, nugget: 0.0 };
/// let e = krige_points(&x, &y, &z, &[0.5], &[0.5], &v, &LocalOptions { k: 4, radius_px: None })?;
/// assert!((e[0].value - 13.0).abs() < 1e-9); // the centre of a plane
/// # Ok::<(), citrus_loc::Error>(())
/// ```
pub fn krige_points(
    data_x: &[f64],
    data_y: &[f64],
    data_z: &[f64],
    query_x: &[f64],
    query_y: &[f64],
    v: &Variogram,
    opts: &LocalOptions,
) -> crate::Result<Vec<Estimate>> {
    use crate::Error;
    if data_x.len() != data_y.len() || data_x.len() != data_z.len() {
        return Err(Error::size_mismatch(
            "krige_points: data_y and data_z",
            format!("{} values (data_x)", data_x.len()),
            format!("{} and {}", data_y.len(), data_z.len()),
        ));
    }
    if query_x.len() != query_y.len() {
        return Err(Error::size_mismatch("krige_points: query_y", query_x.len(), query_y.len()));
    }
    if opts.k == 0 || opts.k > MAX_K {
        return Err(Error::invalid(format!("krige_points: k = {} must lie in 1..={MAX_K}", opts.k)));
    }
    if let Some(r) = opts.radius_px
        && !(r.is_finite() && r > 0.0)
    {
        return Err(Error::invalid(format!("krige_points: radius_px = {r} must be positive and finite")));
    }
    for (name, a) in
        [("data_x", data_x), ("data_y", data_y), ("data_z", data_z), ("query_x", query_x), ("query_y", query_y)]
    {
        if let Some(i) = a.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("krige_points: {name}[{i}] = {} is not finite", a[i])));
        }
    }
    Variogram::from_params(v.kind(), &v.params())
        .map_err(|e| Error::invalid(format!("krige_points: variogram {v:?}: {e}")))?;
    let n = data_x.len();
    let grid = PointGrid::new(data_x[..n].to_vec(), data_y[..n].to_vec());
    let centre = if n > 0 { data_z[..n].iter().sum::<f64>() / n as f64 } else { 0.0 };
    let zc: Vec<f64> = data_z[..n].iter().map(|z| z - centre).collect();
    let mut ws = Workspace::default();
    let mut nb = Neighbours::default();
    let g = GammaTable::new(v, 4096);
    Ok(query_x
        .iter()
        .zip(query_y)
        .map(|(&qx, &qy)| {
            grid.knn(qx, qy, opts.k, opts.radius_px, &mut nb);
            let mut e = krige_one(&grid, &zc, &nb, &g, &mut ws);
            e.value += centre;
            e
        })
        .collect())
}
