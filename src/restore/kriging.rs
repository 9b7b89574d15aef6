//! Local ordinary kriging, the CPU reference (f64): the mirror of `shaders/krige.wgsl`.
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
//! distance for pixel grids, [`GammaTable`]) (the weights do not change;
//! the variance is scaled back). Values are centred on the box's mean before they are combined.
//!
//! An ill-conditioned LU system (smallest pivot under [`PIVOT_RATIO`] times the largest) is regularised:
//! `δ·I` (δ = [`REG_START`], then ×10 up to [`REG_MAX`], in normalised units) is subtracted from the
//! γ block, which is a nugget of δ added to the covariance, and the target is flagged
//! [`REGULARISED`]. If even that fails, the estimate is the mean of the neighbours (flag
//! [`FALLBACK_MEAN`]). The output is never NaN for a target that has a neighbour.

pub use super::knn::MAX_K;
use super::knn::{Neighbours, PointGrid};
use super::variogram::Variogram;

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

/// Reusable workspace of one kriging solve (about 35 KB, allocated once per call, not per target).
pub struct Workspace {
    a: Vec<f64>,
    rhs: Vec<f64>,
    x: Vec<f64>,
    b0: Vec<f64>,
    d: Vec<f64>,
    u: Vec<f64>,
    w: Vec<f64>,
}

impl Default for Workspace {
    fn default() -> Self {
        let v = || vec![0.0; N1];
        Workspace { a: vec![0.0; N1 * N1], rhs: v(), x: v(), b0: v(), d: v(), u: v(), w: v() }
    }
}

/// LDLᵀ of the symmetric `n x n` matrix whose lower triangle is in `a` (row-major, stride `n`),
/// in place (L's strict lower part replaces it), then solves M·x = `x` in place. Returns false
/// unless every pivot is positive and at least PIVOT_RATIO times the largest.
#[inline(always)]
fn ldl_solve(a: &mut [f64], n: usize, d: &mut [f64], x: &mut [f64]) -> bool {
    // Common sizes (k = 8, 12, 16, 24, 32) get a copy with n known at compile time (unrolled).
    match n {
        7 => ldl_any(a, 7, d, x),
        11 => ldl_any(a, 11, d, x),
        15 => ldl_any(a, 15, d, x),
        23 => ldl_any(a, 23, d, x),
        31 => ldl_any(a, 31, d, x),
        _ => ldl_any(a, n, d, x),
    }
}

#[inline(always)]
fn ldl_any(a: &mut [f64], n: usize, d: &mut [f64], x: &mut [f64]) -> bool {
    let a = &mut a[..n * n];
    let mut wcol = [0.0f64; N1];
    let mut dmax = 0.0f64;
    // Right-looking: each step's rank-1 update of the trailing triangle has no dependency chain.
    for k in 0..n {
        let dk = a[k * n + k];
        if !(dk > 0.0 && dk.is_finite()) {
            return false;
        }
        dmax = dmax.max(dk);
        d[k] = dk;
        let inv = 1.0 / dk;
        for i in k + 1..n {
            let w = a[i * n + k];
            wcol[i] = w;
            a[i * n + k] = w * inv;
        }
        for i in k + 1..n {
            let l = a[i * n + k];
            let row = &mut a[i * n + k + 1..i * n + i + 1];
            for (r, w) in row.iter_mut().zip(&wcol[k + 1..i + 1]) {
                *r -= l * w;
            }
        }
    }
    if d[..n].iter().any(|&di| di < PIVOT_RATIO * dmax) {
        return false;
    }
    // L y = x, then D z = y, then Lᵀ x = z by rows of L (contiguous).
    for i in 0..n {
        let l = &a[i * n..i * n + i];
        x[i] -= l.iter().zip(&x[..i]).map(|(l, x)| l * x).sum::<f64>();
    }
    for (xi, di) in x[..n].iter_mut().zip(&d[..n]) {
        *xi /= di;
    }
    for i in (0..n).rev() {
        let xi = x[i];
        for (xj, l) in x[..i].iter_mut().zip(&a[i * n..i * n + i]) {
            *xj -= l * xi;
        }
    }
    true
}

/// The fast path: λ_0 = 1 − Σ_{i≥1} λ_i removes the constraint and μ, which leaves the
/// (n−1)x(n−1) system M λ' = r with M_ij = γ_i0 + γ_j0 − γ_ij and r_i = γ_i0 + γ(s−p_0) − γ(s−p_i)
/// (i, j ≥ 1; point 0 is the nearest neighbour). M is positive definite for every valid model,
/// bounded or not, so one LDLᵀ and one solve replace LU on the (n+1)x(n+1) bordered system; then
/// μ = γ(s−p_0) − Σ_j γ_0j λ_j. `None` when M is not clearly positive definite: the LU path decides.
fn krige_reduced(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable, ws: &mut Workspace) -> Option<Estimate> {
    let n = nb.len;
    // γ_ij / s into the lower triangle of `a` (stride n); pixel grids index the table directly.
    let a = &mut ws.a[..n * n];
    let mut ix = [0i64; MAX_K];
    let mut iy = [0i64; MAX_K];
    let mut integral = true;
    for i in 0..n {
        let (x, y) = (grid.x(nb.idx[i]), grid.y(nb.idx[i]));
        (ix[i], iy[i]) = (x as i64, y as i64);
        integral &= ix[i] as f64 == x && iy[i] as f64 == y && x.abs() < 1e9 && y.abs() < 1e9;
    }
    for i in 0..n {
        for j in 0..i {
            a[i * n + j] = if integral {
                let (dx, dy) = (ix[i] - ix[j], iy[i] - iy[j]);
                let d2 = (dx * dx + dy * dy) as usize;
                if d2 < g.lut.len() { g.lut[d2] } else { g.at_d2(d2 as f64) }
            } else {
                let dx = grid.x(nb.idx[i]) - grid.x(nb.idx[j]);
                let dy = grid.y(nb.idx[i]) - grid.y(nb.idx[j]);
                g.at_d2(dx * dx + dy * dy)
            };
        }
    }
    // M (stride m = n − 1) overwrites the front of `a` row by row: row i of M only reads rows
    // ≥ i + 1 of Γ, which are still intact.
    let m = n - 1;
    let g0 = ws.b0[0];
    for i in 0..m {
        ws.w[i] = a[(i + 1) * n];
    }
    for i in 0..m {
        let gi0 = ws.w[i];
        for j in 0..i {
            a[i * m + j] = gi0 + ws.w[j] - a[(i + 1) * n + j + 1];
        }
        a[i * m + i] = 2.0 * gi0;
        ws.u[i] = gi0 + g0 - ws.b0[i + 1];
    }
    if !ldl_solve(&mut ws.a, m, &mut ws.d, &mut ws.u) {
        return None;
    }
    let (mut l0, mut est, mut var, mut mu) = (1.0, 0.0, 0.0, g0);
    for i in 0..m {
        let l = ws.u[i];
        l0 -= l;
        est += l * z[nb.idx[i + 1] as usize];
        var += l * ws.b0[i + 1];
        mu -= l * ws.w[i];
    }
    est += l0 * z[nb.idx[0] as usize];
    var += l0 * g0 + mu;
    if !(est.is_finite() && var.is_finite()) {
        return None;
    }
    Some(Estimate { value: est, variance: (var * g.s).max(0.0), neighbours: n as u32, flags: ESTIMATED })
}

/// LU with partial pivoting of the `m x m` matrix `a` (row-major, row stride `m`), in place, with
/// physical row swaps (the same pivot sequence as the kernel's permutation vector); solves for
/// `rhs` (permuted in place) into `x`. Returns false when a pivot is zero or the pivot ratio is
/// under PIVOT_RATIO.
fn lu_solve(a: &mut [f64], m: usize, rhs: &mut [f64], x: &mut [f64]) -> bool {
    // The common sizes (k = 8, 12, 16, 24, 32) get a copy of this function with the size known at
    // compile time: the same operations in the same order (so the same bits), unrolled.
    match m {
        9 => lu_solve_n::<9>(a, rhs, x),
        13 => lu_solve_n::<13>(a, rhs, x),
        17 => lu_solve_n::<17>(a, rhs, x),
        25 => lu_solve_n::<25>(a, rhs, x),
        33 => lu_solve_n::<33>(a, rhs, x),
        _ => lu_solve_any(a, m, rhs, x),
    }
}

#[inline(always)]
fn lu_solve_n<const M: usize>(a: &mut [f64], rhs: &mut [f64], x: &mut [f64]) -> bool {
    lu_solve_any(a, M, rhs, x)
}

#[inline(always)]
fn lu_solve_any(a: &mut [f64], m: usize, rhs: &mut [f64], x: &mut [f64]) -> bool {
    let a = &mut a[..m * m];
    let (mut pmax, mut pmin) = (0.0f64, f64::INFINITY);
    for c in 0..m {
        let mut best = c;
        let mut bv = a[c * m + c].abs();
        for r in c + 1..m {
            let v = a[r * m + c].abs();
            if v > bv {
                bv = v;
                best = r;
            }
        }
        if bv == 0.0 || !bv.is_finite() {
            return false;
        }
        if best != c {
            for j in 0..m {
                a.swap(c * m + j, best * m + j);
            }
            rhs.swap(c, best);
        }
        pmax = pmax.max(bv);
        pmin = pmin.min(bv);
        let (upper, lower) = a.split_at_mut((c + 1) * m);
        let prow = &upper[c * m..c * m + m];
        let piv = prow[c];
        for row in lower.chunks_exact_mut(m) {
            let f = row[c] / piv;
            row[c] = f;
            if f != 0.0 {
                for (rj, pj) in row[c + 1..].iter_mut().zip(&prow[c + 1..]) {
                    *rj -= f * pj;
                }
            }
        }
    }
    if pmin < PIVOT_RATIO * pmax {
        return false;
    }
    // Forward (unit lower), then backward.
    for i in 0..m {
        let row = &a[i * m..i * m + i];
        let s: f64 = row.iter().zip(&x[..i]).fold(rhs[i], |s, (l, xj)| s - l * xj);
        x[i] = s;
    }
    for i in (0..m).rev() {
        let row = &a[i * m..(i + 1) * m];
        let mut s = x[i];
        for j in i + 1..m {
            s -= row[j] * x[j];
        }
        x[i] = s / row[i];
    }
    x[..m].iter().all(|v| v.is_finite())
}

/// γ(h) / s as a function of the squared distance h² (px²), tabulated for the integer squared
/// distances of pixel grids (the same expression, so the same bits, as computing it directly).
#[derive(Debug, Clone)]
pub struct GammaTable {
    v: Variogram,
    s: f64,
    inv_s: f64,
    lut: Vec<f64>,
}

impl GammaTable {
    /// Tabulates γ/s for h² in 0..=max_d2 (px², capped at 2^16).
    pub fn new(v: &Variogram, max_d2: usize) -> Self {
        let s = v.normaliser();
        let inv_s = 1.0 / s;
        let lut = (0..=max_d2.min(1 << 16)).map(|d2| v.gamma((d2 as f64).sqrt()) * inv_s).collect();
        GammaTable { v: *v, s, inv_s, lut }
    }

    /// γ(√d2) / s.
    #[inline]
    pub fn at_d2(&self, d2: f64) -> f64 {
        let i = d2 as usize;
        if i < self.lut.len() && i as f64 == d2 { self.lut[i] } else { self.v.gamma(d2.sqrt()) * self.inv_s }
    }

    /// The normaliser s (mm²).
    pub fn normaliser(&self) -> f64 {
        self.s
    }
}

/// Kriges one target from its neighbours `nb` in `grid`, with values `z` (centred, mm) indexed
/// like the grid's points, and the model's table `g`.
pub fn krige_one(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable, ws: &mut Workspace) -> Estimate {
    let n = nb.len;
    if n == 0 {
        return Estimate { value: f64::NAN, variance: f64::NAN, neighbours: 0, flags: NO_NEIGHBOURS };
    }
    // Right-hand side: γ(s − p_i) / s (0 at coincident points: exact interpolation), then 1.
    for i in 0..n {
        ws.b0[i] = g.at_d2(nb.d2[i]);
    }
    ws.b0[n] = 1.0;
    if let Some(e) = krige_reduced(grid, z, nb, g, ws) {
        return e;
    }
    krige_lu(grid, z, nb, g, ws)
}

/// The semivariogram form by LU, with regularisation (`ws.b0` holds the right-hand side).
fn krige_lu(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable, ws: &mut Workspace) -> Estimate {
    let n = nb.len;
    let s = g.s;
    let m = n + 1;
    let mut flags = ESTIMATED;
    let mut delta = 0.0;
    loop {
        build(grid, nb, g, delta, &mut ws.a);
        ws.rhs[..m].copy_from_slice(&ws.b0[..m]);
        if lu_solve(&mut ws.a, m, &mut ws.rhs, &mut ws.x) {
            break;
        }
        flags |= REGULARISED;
        delta = if delta == 0.0 { REG_START } else { delta * 10.0 };
        if delta > REG_MAX * 1.0001 {
            let mean = (0..n).map(|i| z[nb.idx[i] as usize]).sum::<f64>() / n as f64;
            let var = (0..n).map(|i| ws.b0[i]).sum::<f64>() / n as f64 * s;
            return Estimate { value: mean, variance: var, neighbours: n as u32, flags: flags | FALLBACK_MEAN };
        }
    }
    let mut est = 0.0;
    let mut var = ws.x[n];
    for i in 0..n {
        est += ws.x[i] * z[nb.idx[i] as usize];
        var += ws.x[i] * ws.b0[i];
    }
    Estimate { value: est, variance: (var * s).max(0.0), neighbours: n as u32, flags }
}

fn build(grid: &PointGrid, nb: &Neighbours, gt: &GammaTable, delta: f64, a: &mut [f64]) {
    let n = nb.len;
    // Row stride m = n + 1.
    let m = n + 1;
    for i in 0..n {
        let (xi, yi) = (grid.x(nb.idx[i]), grid.y(nb.idx[i]));
        a[i * m + i] = -delta;
        for j in i + 1..n {
            let dx = xi - grid.x(nb.idx[j]);
            let dy = yi - grid.y(nb.idx[j]);
            let g = gt.at_d2(dx * dx + dy * dy);
            a[i * m + j] = g;
            a[j * m + i] = g;
        }
        a[i * m + n] = 1.0;
        a[n * m + i] = 1.0;
    }
    a[n * m + n] = 0.0;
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
pub fn krige_points(
    data_x: &[f64],
    data_y: &[f64],
    data_z: &[f64],
    query_x: &[f64],
    query_y: &[f64],
    v: &Variogram,
    opts: &LocalOptions,
) -> Vec<Estimate> {
    let n = data_x.len().min(data_y.len()).min(data_z.len());
    let grid = PointGrid::new(data_x[..n].to_vec(), data_y[..n].to_vec());
    let centre = if n > 0 { data_z[..n].iter().sum::<f64>() / n as f64 } else { 0.0 };
    let zc: Vec<f64> = data_z[..n].iter().map(|z| z - centre).collect();
    let mut ws = Workspace::default();
    let mut nb = Neighbours::default();
    let g = GammaTable::new(v, 4096);
    query_x
        .iter()
        .zip(query_y)
        .map(|(&qx, &qy)| {
            grid.knn(qx, qy, opts.k, opts.radius_px, &mut nb);
            let mut e = krige_one(&grid, &zc, &nb, &g, &mut ws);
            e.value += centre;
            e
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_planes_and_constants() {
        // Ordinary kriging with Σλ = 1 reproduces a constant; with symmetric data a plane at the centre.
        let mut xs = vec![];
        let mut ys = vec![];
        for y in 0..10 {
            for x in 0..10 {
                if !(3..7).contains(&x) {
                    xs.push(x as f64);
                    ys.push(y as f64);
                }
            }
        }
        let zs = vec![812.5; xs.len()];
        let v = Variogram::Exponential { psill: 20.0, range: 10.0, nugget: 0.5 };
        let out = krige_points(&xs, &ys, &zs, &[4.0, 5.0], &[4.0, 7.0], &v, &LocalOptions::default());
        for e in &out {
            assert!((e.value - 812.5).abs() < 1e-9, "{e:?}");
            assert!(e.variance > 0.0);
            assert_eq!(e.flags, ESTIMATED);
        }
    }

    #[test]
    fn reduced_form_agrees_with_the_lu_form() {
        // Pixel data with holes; every model: the fast path and LU give the same estimate and variance.
        let mut rng = crate::restore::variogram::SplitMix64(11);
        let (mut xs, mut ys) = (vec![], vec![]);
        for y in 0..40 {
            for x in 0..40 {
                let hole = (x as f64 - 20.0).hypot(y as f64 - 18.0) < 7.0;
                if !hole && rng.next_f64() > 0.35 {
                    xs.push(x as f64);
                    ys.push(y as f64);
                }
            }
        }
        let zs: Vec<f64> =
            xs.iter().zip(&ys).map(|(x, y)| 5.0 * (x * 0.11).sin() + 0.02 * y * y + rng.normal()).collect();
        let grid = PointGrid::new(xs.clone(), ys.clone());
        let models = [
            Variogram::Spherical { psill: 30.0, range: 300.0, nugget: 0.0 },
            Variogram::Spherical { psill: 20.0, range: 12.0, nugget: 0.4 },
            Variogram::Exponential { psill: 10.0, range: 25.0, nugget: 0.1 },
            Variogram::Gaussian { psill: 10.0, range: 30.0, nugget: 0.5 },
            Variogram::Linear { slope: 1.5, nugget: 0.2 },
            Variogram::Power { scale: 1.0, exponent: 1.4, nugget: 0.0 },
        ];
        let (mut ws, mut nb) = (Workspace::default(), Neighbours::default());
        let mut fast = 0;
        for v in &models {
            let g = GammaTable::new(v, 4096);
            for q in 0..300 {
                let (qx, qy) = ((q % 40) as f64, (7 + q / 40 * 4) as f64);
                for k in [8, 16, 32] {
                    grid.knn(qx, qy, k, None, &mut nb);
                    for i in 0..nb.len {
                        ws.b0[i] = g.at_d2(nb.d2[i]);
                    }
                    ws.b0[nb.len] = 1.0;
                    let Some(c) = krige_reduced(&grid, &zs, &nb, &g, &mut ws) else { continue };
                    fast += 1;
                    let l = krige_lu(&grid, &zs, &nb, &g, &mut ws);
                    assert_eq!(l.flags, ESTIMATED, "{v:?} q {q} k {k}");
                    let scale = zs.iter().map(|z| z.abs()).fold(1.0, f64::max);
                    assert!((c.value - l.value).abs() <= 1e-9 * scale, "{v:?} q {q} k {k}: {c:?} vs {l:?}");
                    assert!((c.variance - l.variance).abs() <= 1e-9 * l.variance.max(1.0), "{v:?}: {c:?} vs {l:?}");
                }
            }
        }
        assert!(fast > 4000, "the fast path ran {fast} times");
    }

    #[test]
    fn coincident_points_are_regularised_not_nan() {
        let xs = [0.0, 0.0, 1.0, 2.0];
        let ys = [0.0, 0.0, 0.0, 0.0];
        let zs = [1.0, 3.0, 2.0, 2.0];
        let v = Variogram::Linear { slope: 1.0, nugget: 0.0 };
        let e = krige_points(&xs, &ys, &zs, &[0.5], &[1.0], &v, &LocalOptions::default())[0];
        assert!(e.value.is_finite() && e.variance.is_finite());
        assert!(e.flags & REGULARISED != 0, "{e:?}");
    }

    #[test]
    fn no_neighbours_in_radius() {
        let e = krige_points(
            &[0.0],
            &[0.0],
            &[5.0],
            &[10.0],
            &[0.0],
            &Variogram::fallback(),
            &LocalOptions { k: 4, radius_px: Some(3.0) },
        )[0];
        assert_eq!(e.flags, NO_NEIGHBOURS);
        assert!(e.value.is_nan());
        let one =
            krige_points(&[0.0], &[0.0], &[5.0], &[10.0], &[0.0], &Variogram::fallback(), &LocalOptions::default());
        assert_eq!(one[0].value, 5.0);
    }
}
