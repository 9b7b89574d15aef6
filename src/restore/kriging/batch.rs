//! Batches of targets: runs with equal neighbour counts go through the lane solver together.

use super::gamma::GammaTable;
use super::lanes::{LaneWorkspace, reduced_lanes};
use super::{Estimate, Workspace, krige_one};
use crate::restore::knn::{Neighbours, PointGrid};

/// Targets solved together by [`krige_lanes`], one per vector lane.
pub(crate) const LANES: usize = 4;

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
