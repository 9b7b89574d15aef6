//! Local ordinary kriging, the CPU reference (f64) of the GPU path's solve (`shaders/krige_chain.wgsl`,
//! whose solve `shaders/common/krige_gen.rs` generates from the reduced form below): the same systems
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

/// Targets solved together by [`krige_lanes`], one per vector lane.
pub(crate) const LANES: usize = 4;

/// `rows[j] −= li · w[j]` lane by lane (a multiply, then a subtraction: the same bits on every
/// path). With `avx2` (only set where the CPU has it) and four lanes, one 256-bit operation each.
#[inline(always)]
fn rank1<const L: usize>(rows: &mut [[f64; L]], w: &[[f64; L]], li: &[f64; L], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if L == 4 && avx2 {
        // SAFETY: AVX2 is present (`avx2` is only set after detecting it), and with L == 4 each
        // [f64; L] holds the four f64 that an unaligned 256-bit load or store touches.
        unsafe {
            use std::arch::x86_64::{_mm256_loadu_pd, _mm256_mul_pd, _mm256_storeu_pd, _mm256_sub_pd};
            let l = _mm256_loadu_pd(li.as_ptr());
            for (r, w) in rows.iter_mut().zip(w) {
                let p = r.as_mut_ptr();
                let v = _mm256_sub_pd(_mm256_loadu_pd(p), _mm256_mul_pd(l, _mm256_loadu_pd(w.as_ptr())));
                _mm256_storeu_pd(p, v);
            }
        }
        return;
    }
    for (r, w) in rows.iter_mut().zip(w) {
        for l in 0..L {
            r[l] -= li[l] * w[l];
        }
    }
}

/// Γ (lower triangle, stride n) and γ₀ of four pixel-scan lanes: one gather per entry from the
/// pair table, indexed by PAIR_CENTRE + o_i − o_j (the same values as the lane-by-lane loop).
///
/// # Safety
/// The CPU has AVX2, and every PAIR_CENTRE + o_i and PAIR_CENTRE + o_i − o_j is an index of `pair`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gather_pairs(a: &mut [[f64; 4]], b0: &mut [[f64; 4]], n: usize, offs: &[[i32; 4]], pair: &[f64]) {
    use std::arch::x86_64::{__m128i, _mm_add_epi32, _mm_loadu_si128, _mm_set1_epi32, _mm_sub_epi32};
    use std::arch::x86_64::{_mm256_i32gather_pd, _mm256_storeu_pd};
    let c = _mm_set1_epi32(PAIR_CENTRE);
    let p = pair.as_ptr();
    for i in 0..n {
        // SAFETY: the loads read four i32 of an [i32; 4]; the gathers stay inside `pair` (caller).
        unsafe {
            let oi = _mm_add_epi32(c, _mm_loadu_si128(offs[i].as_ptr() as *const __m128i));
            _mm256_storeu_pd(b0[i].as_mut_ptr(), _mm256_i32gather_pd::<8>(p, oi));
            for (dst, oj) in a[i * n..i * n + i].iter_mut().zip(&offs[..i]) {
                let idx = _mm_sub_epi32(oi, _mm_loadu_si128(oj.as_ptr() as *const __m128i));
                _mm256_storeu_pd(dst.as_mut_ptr(), _mm256_i32gather_pd::<8>(p, idx));
            }
        }
    }
}

/// Σ_j a[j] · x[j] lane by lane, in order from 0 (the same bits on every path; 256-bit with
/// `avx2` and four lanes, like [`rank1`]).
#[inline(always)]
fn dot<const L: usize>(a: &[[f64; L]], x: &[[f64; L]], avx2: bool) -> [f64; L] {
    let mut s = [0.0f64; L];
    #[cfg(target_arch = "x86_64")]
    if L == 4 && avx2 {
        // SAFETY: as in `rank1`: AVX2 is present and each [f64; L] holds four f64.
        unsafe {
            use std::arch::x86_64::{
                _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_setzero_pd, _mm256_storeu_pd,
            };
            let mut acc = _mm256_setzero_pd();
            for (a, x) in a.iter().zip(x) {
                acc = _mm256_add_pd(acc, _mm256_mul_pd(_mm256_loadu_pd(a.as_ptr()), _mm256_loadu_pd(x.as_ptr())));
            }
            _mm256_storeu_pd(s.as_mut_ptr(), acc);
        }
        return s;
    }
    for (a, x) in a.iter().zip(x) {
        for l in 0..L {
            s[l] += a[l] * x[l];
        }
    }
    s
}

/// Whether `nb` carries offset codes that index the pair table: |o| ≤ PAIR_CENTRE / 2 keeps every
/// PAIR_CENTRE + o_i − o_j in 0..=2·PAIR_CENTRE. Codes out of that range (not from
/// [`PixelGrid::knn`](super::knn::PixelGrid::knn)) fall back to the coordinates.
#[inline(always)]
fn offsets_usable(nb: &Neighbours) -> bool {
    nb.has_offsets && nb.offsets[..nb.len].iter().all(|o| o.abs() <= PAIR_CENTRE / 2)
}

/// Workspace of the reduced solve of `L` targets at once (lane-interleaved, allocated once).
pub(crate) struct LaneWorkspace<const L: usize> {
    /// Offset codes of the lanes' neighbours, lane-interleaved (the AVX2 gather path).
    offs: Vec<[i32; L]>,
    /// Whether 256-bit operations may be used (set by [`krige_many`] after detecting AVX2).
    avx2: bool,
    a: Vec<[f64; L]>,
    x: Vec<[f64; L]>,
    b0: Vec<[f64; L]>,
    g0: Vec<[f64; L]>,
    d: Vec<[f64; L]>,
    wcol: Vec<[f64; L]>,
    /// The neighbours' centred values, lane-interleaved.
    zv: Vec<[f64; L]>,
}

impl<const L: usize> Default for LaneWorkspace<L> {
    fn default() -> Self {
        let v = || vec![[0.0; L]; MAX_K];
        LaneWorkspace {
            avx2: false,
            offs: vec![[0; L]; MAX_K],
            a: vec![[0.0; L]; MAX_K * MAX_K],
            x: v(),
            b0: v(),
            g0: v(),
            d: v(),
            wcol: v(),
            zv: v(),
        }
    }
}

/// The reduced form of `L` targets with the same neighbour count n ≥ 1: λ_0 = 1 − Σ_{i≥1} λ_i
/// removes the constraint and μ, which leaves the (n−1)x(n−1) system M λ' = r with
/// M_ij = γ_i0 + γ_j0 − γ_ij and r_i = γ_i0 + γ(s−p_0) − γ(s−p_i) (i, j ≥ 1; point 0 is the nearest
/// neighbour). M is positive definite for every valid model, bounded or not: one LDLᵀ and one
/// solve replace LU on the (n+1)x(n+1) bordered system; then μ = γ(s−p_0) − Σ_j γ_0j λ_j. Each
/// lane runs the same operations in the same order, so its bits do not depend on `L` or on the
/// other lanes. A lane is `None` when its M is not clearly positive definite (a pivot not positive
/// or under PIVOT_RATIO times the largest): the LU path then decides.
#[inline(always)]
fn reduced_lanes<const L: usize>(
    grid: &PointGrid,
    z: &[f64],
    nbs: [&Neighbours; L],
    g: &GammaTable,
    ws: &mut LaneWorkspace<L>,
) -> [Option<Estimate>; L] {
    let n = nbs[0].len;
    debug_assert!(n >= 1 && nbs.iter().all(|nb| nb.len == n));
    fill_gamma(grid, nbs, g, ws, n);
    reduce(ws, n);
    let ok = factor_ldlt(ws, n - 1);
    substitute(ws, n - 1);
    combine(z, nbs, g, ws, n, ok)
}

/// Phase 1 of [`reduced_lanes`]: γ_ij / s into the lower triangle of `ws.a` (stride n) and the
/// right-hand side γ(s − p_i) / s into `ws.b0`.
#[inline(always)]
fn fill_gamma<const L: usize>(
    grid: &PointGrid,
    nbs: [&Neighbours; L],
    g: &GammaTable,
    ws: &mut LaneWorkspace<L>,
    n: usize,
) {
    let a = &mut ws.a[..n * n];
    // γ_ij / s into the lower triangle (stride n) and the right-hand side γ(s − p_i) / s: four
    // pixel-scan lanes by AVX2 gathers from the pair table, else lane by lane.
    #[cfg(target_arch = "x86_64")]
    let gathered = L == 4 && ws.avx2 && nbs.iter().all(|nb| offsets_usable(nb)) && {
        for (i, o) in ws.offs[..n].iter_mut().enumerate() {
            *o = std::array::from_fn(|l| nbs[l].offsets[i]);
        }
        // SAFETY: AVX2 is present (`avx2` is only set after detecting it). With L == 4 the
        // lane arrays are [f64; 4] and [i32; 4] (n ≤ MAX_K rows of `offs`). Every
        // |offset| ≤ PAIR_CENTRE / 2 (`offsets_usable`), so each gathered index
        // PAIR_CENTRE + o_i − o_j lies in 0..=2·PAIR_CENTRE, inside the table.
        unsafe {
            let a4 = std::slice::from_raw_parts_mut(a.as_mut_ptr() as *mut [f64; 4], a.len());
            let b4 = std::slice::from_raw_parts_mut(ws.b0.as_mut_ptr() as *mut [f64; 4], ws.b0.len());
            let o4 = std::slice::from_raw_parts(ws.offs.as_ptr() as *const [i32; 4], n);
            gather_pairs(a4, b4, n, o4, &g.pair);
        }
        true
    };
    #[cfg(not(target_arch = "x86_64"))]
    let gathered = false;
    for (l, nb) in nbs.iter().enumerate() {
        if gathered {
            break;
        }
        if offsets_usable(nb) {
            // The same table values by offset-code differences: one subtraction per pair.
            let (off, pair) = (&nb.offsets[..n], &g.pair[..]);
            for (i, (&oi, b0)) in off.iter().zip(&mut ws.b0[..n]).enumerate() {
                let ci = PAIR_CENTRE + oi;
                b0[l] = pair[ci as usize];
                for (dst, &oj) in a[i * n..i * n + i].iter_mut().zip(&off[..i]) {
                    dst[l] = pair[(ci - oj) as usize];
                }
            }
            continue;
        }
        let mut ix = [0i64; MAX_K];
        let mut iy = [0i64; MAX_K];
        let mut integral = true;
        for i in 0..n {
            let (x, y) = (grid.x(nb.idx[i]), grid.y(nb.idx[i]));
            (ix[i], iy[i]) = (x as i64, y as i64);
            integral &= ix[i] as f64 == x && iy[i] as f64 == y && x.abs() < 1e9 && y.abs() < 1e9;
            ws.b0[i][l] = g.at_d2(nb.d2[i]);
        }
        for i in 0..n {
            for j in 0..i {
                a[i * n + j][l] = if integral {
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
    }
}

/// Phase 2: the reduced (n − 1)-square system M λ' = r, with λ_0 eliminated.
#[inline(always)]
fn reduce<const L: usize>(ws: &mut LaneWorkspace<L>, n: usize) {
    let m = n - 1;
    let a = &mut ws.a[..n * n];
    // M (stride m) overwrites the front of `a` row by row; row i of M only reads rows ≥ i + 1 of
    // Γ, which are still intact (γ_i0 is saved first: row i of M ends on Γ's entry (i, 0)).
    let b0 = ws.b0[0];
    for i in 0..m {
        ws.g0[i] = a[(i + 1) * n];
    }
    for i in 0..m {
        let gi0 = ws.g0[i];
        for j in 0..i {
            let (gj0, gij) = (ws.g0[j], a[(i + 1) * n + j + 1]);
            a[i * m + j] = std::array::from_fn(|l| gi0[l] + gj0[l] - gij[l]);
        }
        a[i * m + i] = std::array::from_fn(|l| 2.0 * gi0[l]);
        let bi = ws.b0[i + 1];
        ws.x[i] = std::array::from_fn(|l| gi0[l] + b0[l] - bi[l]);
    }
}

/// Phase 3: LDLᵀ of M in place; per lane, whether every pivot was positive, finite and not too
/// small against the largest.
#[inline(always)]
fn factor_ldlt<const L: usize>(ws: &mut LaneWorkspace<L>, m: usize) -> [bool; L] {
    // LDLᵀ, right-looking: each step's rank-1 update of the trailing triangle has no dependency chain.
    let a = &mut ws.a[..m * m];
    let mut ok = [true; L];
    let mut dmax = [0.0f64; L];
    for k in 0..m {
        let mut dk = a[k * m + k];
        for l in 0..L {
            // A failed lane goes on with a pivot of 1 (its result is dropped): no branch.
            let good = dk[l] > 0.0 && dk[l].is_finite();
            ok[l] &= good;
            dk[l] = if good { dk[l] } else { 1.0 };
            dmax[l] = dmax[l].max(dk[l]);
        }
        ws.d[k] = dk;
        let inv: [f64; L] = std::array::from_fn(|l| 1.0 / dk[l]);
        for i in k + 1..m {
            let w = a[i * m + k];
            ws.wcol[i] = w;
            a[i * m + k] = std::array::from_fn(|l| w[l] * inv[l]);
        }
        for i in k + 1..m {
            let li = a[i * m + k];
            rank1(&mut a[i * m + k + 1..i * m + i + 1], &ws.wcol[k + 1..i + 1], &li, ws.avx2);
        }
    }
    for k in 0..m {
        for l in 0..L {
            ok[l] &= ws.d[k][l] >= PIVOT_RATIO * dmax[l];
        }
    }
    ok
}

/// Phase 4: L y = r, D z = y, Lᵀ λ' = z in `ws.x` (by rows of L: contiguous).
#[inline(always)]
fn substitute<const L: usize>(ws: &mut LaneWorkspace<L>, m: usize) {
    let a = &ws.a[..m * m];
    let x = &mut ws.x[..m];
    for i in 0..m {
        let (done, rest) = x.split_at_mut(i);
        let s = dot(&a[i * m..i * m + i], done, ws.avx2);
        for l in 0..L {
            rest[0][l] -= s[l];
        }
    }
    for (xi, di) in x.iter_mut().zip(&ws.d[..m]) {
        for l in 0..L {
            xi[l] /= di[l];
        }
    }
    for i in (0..m).rev() {
        let (head, tail) = x.split_at_mut(i);
        rank1(head, &a[i * m..i * m + i], &tail[0], ws.avx2);
    }
}

/// Phase 5: estimate and variance of every lane from λ' (λ_0 = 1 − Σλ_i).
#[inline(always)]
fn combine<const L: usize>(
    z: &[f64],
    nbs: [&Neighbours; L],
    g: &GammaTable,
    ws: &mut LaneWorkspace<L>,
    n: usize,
    ok: [bool; L],
) -> [Option<Estimate>; L] {
    let x = &ws.x[..n - 1];
    let b0 = ws.b0[0];
    // Estimate and variance, all lanes together (each lane's sums in the same order as alone).
    for (i, zi) in ws.zv[..n].iter_mut().enumerate() {
        *zi = std::array::from_fn(|l| z[nbs[l].idx[i] as usize]);
    }
    let (mut l0, mut est, mut var, mut mu) = ([1.0f64; L], [0.0f64; L], [0.0f64; L], b0);
    for (i, &li) in x.iter().enumerate() {
        let (zi, bi, gi) = (ws.zv[i + 1], ws.b0[i + 1], ws.g0[i]);
        for l in 0..L {
            l0[l] -= li[l];
            est[l] += li[l] * zi[l];
            var[l] += li[l] * bi[l];
            mu[l] -= li[l] * gi[l];
        }
    }
    let z0 = ws.zv[0];
    std::array::from_fn(|l| {
        if !ok[l] {
            return None;
        }
        let est = est[l] + l0[l] * z0[l];
        let var = var[l] + (l0[l] * b0[l] + mu[l]);
        (est.is_finite() && var.is_finite()).then(|| Estimate {
            value: est,
            variance: (var * g.s).max(0.0),
            neighbours: n as u32,
            flags: ESTIMATED,
        })
    })
}

/// Workspace of [`krige_many`].
#[derive(Default)]
pub(crate) struct BatchWorkspace {
    one: Workspace,
    lanes: LaneWorkspace<LANES>,
}

/// Kriges many targets, `nbs[i]` the neighbours of target i, into `out[i]`: runs of [`LANES`]
/// targets with equal neighbour counts are solved together. On x86-64 with AVX2 the same code is
/// compiled for 256-bit vectors too; Rust never fuses a multiply and an add on its own, so every
/// estimate has the bits of [`krige_one`] on that target alone, on any CPU.
pub(crate) fn krige_many(
    grid: &PointGrid,
    z: &[f64],
    nbs: &[Neighbours],
    g: &GammaTable,
    ws: &mut BatchWorkspace,
    out: &mut [Estimate],
) {
    let args = Many { grid, z, nbs, g };
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        ws.lanes.avx2 = true;
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { krige_many_avx2(&args, ws, out) };
        return;
    }
    ws.lanes.avx2 = false;
    krige_many_plain(&args, ws, out)
}

/// The fixed inputs of [`krige_many`].
struct Many<'a> {
    grid: &'a PointGrid,
    z: &'a [f64],
    nbs: &'a [Neighbours],
    g: &'a GammaTable,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn krige_many_avx2(args: &Many, ws: &mut BatchWorkspace, out: &mut [Estimate]) {
    krige_many_plain(args, ws, out)
}

#[inline(always)]
fn krige_many_plain(args: &Many, ws: &mut BatchWorkspace, out: &mut [Estimate]) {
    let Many { grid, z, nbs, g } = *args;
    let mut i = 0;
    while i < nbs.len().min(out.len()) {
        let n = nbs[i].len;
        if i + LANES <= nbs.len().min(out.len()) && n > 0 && nbs[i..i + LANES].iter().all(|nb| nb.len == n) {
            let est = krige_lanes(grid, z, std::array::from_fn(|l| &nbs[i + l]), g, &mut ws.lanes, &mut ws.one);
            out[i..i + LANES].copy_from_slice(&est);
            i += LANES;
        } else {
            out[i] = krige_one(grid, z, &nbs[i], g, &mut ws.one);
            i += 1;
        }
    }
}

/// Kriges [`LANES`] targets at once; each lane's neighbours must have the same count. Every
/// estimate has the same bits as [`krige_one`] on that target alone.
#[inline(always)]
pub(crate) fn krige_lanes(
    grid: &PointGrid,
    z: &[f64],
    nbs: [&Neighbours; LANES],
    g: &GammaTable,
    lanes: &mut LaneWorkspace<LANES>,
    ws: &mut Workspace,
) -> [Estimate; LANES] {
    let n = nbs[0].len;
    if n == 0 || nbs.iter().any(|nb| nb.len != n) {
        return nbs.map(|nb| krige_one(grid, z, nb, g, ws));
    }
    let out = reduced_lanes(grid, z, nbs, g, lanes);
    std::array::from_fn(|l| out[l].unwrap_or_else(|| krige_one(grid, z, nbs[l], g, ws)))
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
pub(crate) struct GammaTable {
    v: Variogram,
    s: f64,
    inv_s: f64,
    lut: Vec<f64>,
    /// γ/s by the difference of two offset codes (centred at PAIR_CENTRE): pixel-scan
    /// neighbours look their pairs up with one subtraction.
    pair: Vec<f64>,
}

/// Largest coordinate difference of two pixel-scan neighbours (px).
const PAIR_R: i32 = 2 * crate::restore::knn::PIXEL_SCAN_RADIUS;
/// Index of the zero difference in [`GammaTable`]'s pair table.
const PAIR_CENTRE: i32 = PAIR_R * crate::restore::knn::OFFSET_STRIDE + PAIR_R;

impl GammaTable {
    /// Tabulates γ/s for h² in 0..=max_d2 (px², at least 2·(2·PIXEL_SCAN_RADIUS)², capped at 2^16).
    pub fn new(v: &Variogram, max_d2: usize) -> Self {
        let s = v.normaliser();
        let inv_s = 1.0 / s;
        let max_d2 = max_d2.max(2 * (PAIR_R * PAIR_R) as usize);
        let lut: Vec<f64> = (0..=max_d2.min(1 << 16)).map(|d2| v.gamma((d2 as f64).sqrt()) * inv_s).collect();
        let stride = crate::restore::knn::OFFSET_STRIDE;
        let mut pair = vec![f64::NAN; (2 * PAIR_CENTRE + 1) as usize];
        for dy in -PAIR_R..=PAIR_R {
            for dx in -PAIR_R..=PAIR_R {
                pair[(PAIR_CENTRE + dy * stride + dx) as usize] = lut[(dx * dx + dy * dy) as usize];
            }
        }
        GammaTable { v: *v, s, inv_s, lut, pair }
    }

    /// γ(√d2) / s.
    #[inline]
    pub fn at_d2(&self, d2: f64) -> f64 {
        let i = d2 as usize;
        if i < self.lut.len() && i as f64 == d2 { self.lut[i] } else { self.v.gamma(d2.sqrt()) * self.inv_s }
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
        let out = krige_points(&xs, &ys, &zs, &[4.0, 5.0], &[4.0, 7.0], &v, &LocalOptions::default()).unwrap();
        for e in &out {
            assert!((e.value - 812.5).abs() < 1e-9, "{e:?}");
            assert!(e.variance > 0.0);
            assert_eq!(e.flags, ESTIMATED);
        }
    }

    #[test]
    fn reduced_form_agrees_with_the_lu_form() {
        // Pixel data with holes; every model: the fast path and LU give the same estimate and variance.
        let mut rng = crate::rng::SplitMix64(11);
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
                    let [Some(c)] = reduced_lanes(&grid, &zs, [&nb], &g, &mut ws.one) else { continue };
                    fast += 1;
                    for i in 0..nb.len {
                        ws.b0[i] = g.at_d2(nb.d2[i]);
                    }
                    ws.b0[nb.len] = 1.0;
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
    fn pixel_offsets_give_the_bits_of_coordinates() {
        // The same targets through the pixel scan (pair table by offset codes) and through the
        // bucket search (coordinates): identical neighbours, so identical bits, in batches.
        use crate::restore::knn::PixelGrid;
        let mut rng = crate::rng::SplitMix64(9);
        let (w, h) = (64u32, 48u32);
        let px: Vec<u32> =
            (0..w * h).filter(|&p| rng.next_f64() > 0.45 && (p % w) as f64 > 10.0 + (p / w) as f64 * 0.3).collect();
        let xs = px.iter().map(|p| (p % w) as f64).collect();
        let ys = px.iter().map(|p| (p / w) as f64).collect();
        let zs: Vec<f64> = px.iter().map(|&p| ((p % w) as f64 * 0.3).sin() * 4.0 + rng.normal()).collect();
        let grid = PointGrid::new(xs, ys);
        let pg = PixelGrid::new(w, h, &px);
        let targets: Vec<u32> = (0..w * h).filter(|p| px.binary_search(p).is_err()).collect();
        let g = GammaTable::new(&Variogram::Spherical { psill: 50.0, range: 200.0, nugget: 0.0 }, 4096);
        let (mut by_scan, mut by_coords) =
            (vec![Neighbours::default(); targets.len()], vec![Neighbours::default(); targets.len()]);
        let mut scanned = 0;
        for ((&t, a), b) in targets.iter().zip(&mut by_scan).zip(&mut by_coords) {
            let (x, y) = ((t % w) as usize, (t / w) as usize);
            grid.knn(x as f64, y as f64, 16, None, b);
            if pg.knn(x, y, 16, None, a) {
                scanned += 1;
            } else {
                *a = b.clone();
            }
        }
        assert!(scanned > targets.len() / 2 && by_scan.iter().any(|nb| nb.has_offsets));
        let est = |nbs: &[Neighbours]| {
            let mut out = vec![Estimate { value: 0.0, variance: 0.0, neighbours: 0, flags: 0 }; nbs.len()];
            krige_many(&grid, &zs, nbs, &g, &mut BatchWorkspace::default(), &mut out);
            out
        };
        let mut ws = Workspace::default();
        for (i, (a, b)) in est(&by_scan).iter().zip(est(&by_coords)).enumerate() {
            // And one target at a time, without the vector path.
            let c = krige_one(&grid, &zs, &by_coords[i], &g, &mut ws);
            assert_eq!(
                (a.value.to_bits(), a.variance.to_bits()),
                (c.value.to_bits(), c.variance.to_bits()),
                "target {i}"
            );
            assert_eq!(
                (a.value.to_bits(), a.variance.to_bits(), a.flags),
                (b.value.to_bits(), b.variance.to_bits(), b.flags),
                "target {i}"
            );
        }
    }

    #[test]
    fn offset_codes_out_of_range_fall_back_to_coordinates() {
        let (xs, ys): (Vec<f64>, Vec<f64>) = (0..40).map(|i| ((i % 8) as f64, (i / 8) as f64)).unzip();
        let zs: Vec<f64> = xs.iter().map(|x| x * 0.5).collect();
        let grid = PointGrid::new(xs, ys);
        let g = GammaTable::new(&Variogram::Spherical { psill: 5.0, range: 20.0, nugget: 0.0 }, 4096);
        let mut nb = Neighbours::default();
        grid.knn(3.5, 2.5, 16, None, &mut nb);
        let want = krige_one(&grid, &zs, &nb, &g, &mut Workspace::default());
        nb.has_offsets = true;
        nb.offsets[3] = i32::MAX;
        let got = krige_many_one(&grid, &zs, &nb, &g);
        assert_eq!((got.value.to_bits(), got.variance.to_bits()), (want.value.to_bits(), want.variance.to_bits()));
    }

    fn krige_many_one(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable) -> Estimate {
        let nbs = vec![nb.clone(); LANES];
        let mut out = vec![Estimate { value: 0.0, variance: 0.0, neighbours: 0, flags: 0 }; LANES];
        krige_many(grid, z, &nbs, g, &mut BatchWorkspace::default(), &mut out);
        out[0]
    }

    #[test]
    fn lanes_give_the_bits_of_single_targets() {
        // Random points (some coincident, which take the LU path), targets in groups of LANES.
        let mut rng = crate::rng::SplitMix64(5);
        let mut xs: Vec<f64> = (0..400).map(|_| (rng.next_f64() * 60.0).round()).collect();
        let mut ys: Vec<f64> = (0..400).map(|_| (rng.next_f64() * 60.0).round()).collect();
        xs.push(xs[0]);
        ys.push(ys[0]);
        let zs: Vec<f64> = (0..xs.len()).map(|i| (xs[i] * 0.2).cos() * 9.0 + rng.normal()).collect();
        let grid = PointGrid::new(xs.clone(), ys.clone());
        let (mut ws, mut lanes) = (Workspace::default(), LaneWorkspace::<LANES>::default());
        for v in [
            Variogram::Spherical { psill: 9.0, range: 40.0, nugget: 0.2 },
            Variogram::Power { scale: 1.0, exponent: 1.2, nugget: 0.0 },
        ] {
            let g = GammaTable::new(&v, 4096);
            for q in 0..200 {
                let mut nbs: [Neighbours; LANES] = Default::default();
                for (l, nb) in nbs.iter_mut().enumerate() {
                    let t = (q * LANES + l) % xs.len();
                    let (qx, qy) = if q % 3 == 0 { (xs[t], ys[t]) } else { (xs[t] + 0.5, ys[t] - 0.25) };
                    grid.knn(qx, qy, 16, None, nb);
                }
                let got = krige_lanes(&grid, &zs, std::array::from_fn(|l| &nbs[l]), &g, &mut lanes, &mut ws);
                for l in 0..LANES {
                    let want = krige_one(&grid, &zs, &nbs[l], &g, &mut ws);
                    assert_eq!(got[l].value.to_bits(), want.value.to_bits(), "{v:?} q {q} lane {l}");
                    assert_eq!(got[l].variance.to_bits(), want.variance.to_bits());
                    assert_eq!(got[l].flags, want.flags);
                }
            }
        }
    }

    #[test]
    fn coincident_points_are_regularised_not_nan() {
        let xs = [0.0, 0.0, 1.0, 2.0];
        let ys = [0.0, 0.0, 0.0, 0.0];
        let zs = [1.0, 3.0, 2.0, 2.0];
        let v = Variogram::Linear { slope: 1.0, nugget: 0.0 };
        let e = krige_points(&xs, &ys, &zs, &[0.5], &[1.0], &v, &LocalOptions::default()).unwrap()[0];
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
        )
        .unwrap()[0];
        assert_eq!(e.flags, NO_NEIGHBOURS);
        assert!(e.value.is_nan());
        let one =
            krige_points(&[0.0], &[0.0], &[5.0], &[10.0], &[0.0], &Variogram::fallback(), &LocalOptions::default())
                .unwrap();
        assert_eq!(one[0].value, 5.0);
        // Bad arguments are errors, not panics.
        let fb = Variogram::fallback();
        assert!(krige_points(&[0.0], &[0.0, 1.0], &[5.0], &[1.0], &[1.0], &fb, &LocalOptions::default()).is_err());
        assert!(krige_points(&[0.0], &[0.0], &[f64::NAN], &[1.0], &[1.0], &fb, &LocalOptions::default()).is_err());
        let k0 = LocalOptions { k: 0, radius_px: None };
        assert!(krige_points(&[0.0], &[0.0], &[5.0], &[1.0], &[1.0], &fb, &k0).is_err());
    }
}
