//! The reduced solve of several targets at once, one per vector lane (f64; AVX2 where the CPU
//! has it, with the same bits as the plain path).

use super::gamma::{GammaTable, PAIR_CENTRE};
use super::{ESTIMATED, Estimate, MAX_K, PIVOT_RATIO};
use crate::restore::knn::{Neighbours, PointGrid};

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
/// [`PixelGrid::knn`](crate::restore::knn::PixelGrid::knn)) fall back to the coordinates.
#[inline(always)]
fn offsets_usable(nb: &Neighbours) -> bool {
    nb.has_offsets && nb.offsets[..nb.len].iter().all(|o| o.abs() <= PAIR_CENTRE / 2)
}

/// Workspace of the reduced solve of `L` targets at once (lane-interleaved, allocated once).
pub(crate) struct LaneWorkspace<const L: usize> {
    /// Offset codes of the lanes' neighbours, lane-interleaved (the AVX2 gather path).
    offs: Vec<[i32; L]>,
    /// Whether 256-bit operations may be used (set by [`krige_many`](super::krige_many) after detecting AVX2).
    pub(super) avx2: bool,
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
pub(super) fn reduced_lanes<const L: usize>(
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
