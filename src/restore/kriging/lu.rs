//! The bordered semivariogram system by LU with partial pivoting, with regularisation.

use super::gamma::GammaTable;
use super::{ESTIMATED, Estimate, FALLBACK_MEAN, PIVOT_RATIO, REG_MAX, REG_START, REGULARISED, Workspace};
use crate::restore::knn::{Neighbours, PointGrid};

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

/// The semivariogram form by LU, with regularisation (`ws.b0` holds the right-hand side).
pub(super) fn krige_lu(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable, ws: &mut Workspace) -> Estimate {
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
