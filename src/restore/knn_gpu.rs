//! The GPU k-nearest-neighbour search: `shaders/knn.wgsl` finds the neighbours of every target of
//! every box of a batch in one submission (a dispatch per window of lists), the same lists in the same order as the CPU's
//! [`Prepared::knn_target`] (nearest first, ties by point rank), from the restoration prep
//! kernel's outputs in the packed layout (see [`super::chain_gpu`]): the offset scan
//! of [`super::knn::PixelGrid`] with the CPU's own table, and an exact ring search of the pixel map
//! where the scan is not conclusive (the CPU's bucket fallback).
//!
//! [`record_knn`] records the dispatch into a [`Recorder`] (so that it can follow the prep kernel
//! in one submission); [`knn_prepared_gpu`] builds the inputs from CPU-prepared boxes and reads the
//! lists back (tests, and a reference for the device chain).

#[cfg(test)]
use super::Prepared;
use super::knn::scan_offsets;
use crate::error::{Error, Result};
use crate::gpu::batch::{Bound, BoxInfo, Recorder, Span};
use crate::gpu::{BindKind, GpuContext};

/// The `@group(0)` layout of `shaders/knn.wgsl`: 0 the `KnnPass` uniform, 1 boxes (`BoxInfo`) and
/// 2 tile_box (uniform tables, see [`crate::gpu::uniform_table`]), 3 summary (`PrepSummary`), 4 map, 5 targets (read only), 6 the offset table (a
/// uniform: lavapipe gathers uniform arrays with vector loads, storage ones lane by lane), then
/// 7 neighbours and 8 n_found (written).
pub(crate) const LAYOUT: &[BindKind] = crate::gpu::shaders::kernels::knn::LAYOUT;

/// Entries of the kernel's uniform offset table (`OFF_SLOTS` in `shaders/knn.wgsl`).
pub(crate) const OFF_SLOTS: usize = 2048;

/// Largest k the kernel supports (its per-invocation lists).
pub(crate) const KNN_GPU_MAX_K: usize = 32;

/// [`KnnPass::r2_floor`] for no radius: above every d² (px²) of a crop under 16384 px a side.
pub(crate) const NO_RADIUS: u32 = 0x7f80_0000;
// The largest d² of a crop of the GPU path (16383 px a side at most) stays below it.
const _: () = assert!(2 * 16383 * 16383 < NO_RADIUS);

/// The kernel's [`KnnPass::r2_floor`] for a search radius (px, inclusive): floor(r²) as an integer. For an
/// integer d², the CPU's `d2 <= r * r` (f64) holds exactly when `d2 <= floor(r * r)`, so the
/// kernel compares integers only (an f32 r² could round up to the next integer: r = √3).
pub(crate) fn radius_step(radius_px: Option<f64>) -> u32 {
    let Some(r) = radius_px else { return NO_RADIUS };
    let r2 = (r * r).floor();
    if r2.is_nan() {
        0
    } else if r2 >= NO_RADIUS as f64 {
        NO_RADIUS
    } else {
        r2 as u32
    }
}

#[cfg(test)]
pub(crate) use super::prep_gpu::PrepSummary;

/// The uniform of `shaders/knn.wgsl` (`KnnPass`): one window of lists.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct KnnPass {
    /// The batch, and the window's tiles.
    pub span: Span,
    /// Neighbours a target, 1..=[`KNN_GPU_MAX_K`].
    pub k: u32,
    /// floor(r²) px² of the search radius ([`radius_step`]), [`NO_RADIUS`] for none.
    pub r2_floor: u32,
    /// Entries of the offset table ([`offset_table`]).
    pub n_offsets: u32,
    /// The window's first list element: where its binding of the lists starts.
    pub slot_base: u32,
}

/// The device buffers of one kNN dispatch (packed layout), each at least the
/// size given, bound in this order after the uniform (bindings 1..=6, 8, 9).
pub(crate) struct KnnBuffers<'a> {
    /// `BoxInfo` per box (64 bytes each).
    pub boxes: &'a wgpu::Buffer,
    /// The box of each 256-pixel tile (u32 per tile).
    pub tile_box: &'a wgpu::Buffer,
    /// `PrepSummary` per box (64 bytes each).
    pub summary: &'a wgpu::Buffer,
    /// Per packed pixel: its rank in I_V, or `u32::MAX` (4 bytes per pixel).
    pub map: &'a wgpu::Buffer,
    /// At `offset + s`: the local pixel of target s (4 bytes per pixel).
    pub targets: &'a wgpu::Buffer,
    /// Written: at `(offset + s) * k + j`, the rank of neighbour j of target s, `u32::MAX` for
    /// j ≥ n_found (4·k bytes per pixel).
    pub neighbours: &'a wgpu::Buffer,
    /// Written: at `offset + s`, how many neighbours target s has (4 bytes per pixel).
    pub n_found: &'a wgpu::Buffer,
}

/// The shape of one kNN dispatch.
#[derive(Debug, Clone, Copy)]
pub(crate) struct KnnDispatch<'a> {
    /// Pixels of the batch (sum of w·h).
    pub n_pixels: u32,
    /// The runs of boxes whose lists are bound together, one dispatch each (see
    /// [`list_windows`]).
    pub windows: &'a [ListWindow],
    /// Boxes of the batch.
    pub n_boxes: u32,
    /// Neighbours per target, 1..=[`KNN_GPU_MAX_K`].
    pub k: usize,
    /// Search radius (px, inclusive), `None` for none.
    pub radius_px: Option<f64>,
}

/// A run of consecutive boxes whose neighbour lists are bound together: its tiles, and the first
/// list element of the binding (aligned for the device).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ListWindow {
    pub first_tile: u32,
    pub end_tile: u32,
    /// The first u32 of the binding in the lists buffer.
    pub elem_base: u64,
    /// u32s bound.
    pub elems: u64,
}

/// Splits the batch's boxes into windows whose lists (`k` u32 a packed pixel) fit `max_bytes`, so that
/// each kNN and kriging dispatch binds only its window: any batch stays in one submission.
pub(crate) fn list_windows(
    infos: &[BoxInfo],
    n_tiles: u32,
    k: usize,
    max_bytes: u64,
    align: u64,
) -> Result<Vec<ListWindow>> {
    let k = k as u64;
    let align_elems = (align / 4).max(1);
    let mut out: Vec<ListWindow> = Vec::new();
    for (bi, b) in infos.iter().enumerate() {
        let end_tile = infos.get(bi + 1).map_or(n_tiles, |n| n.tile_start);
        let (first, end) = (b.offset as u64 * k, (b.offset as u64 + b.width as u64 * b.height as u64) * k);
        if let Some(w) = out.last_mut()
            && (end - w.elem_base) * 4 <= max_bytes
        {
            w.end_tile = end_tile;
            w.elems = end - w.elem_base;
            continue;
        }
        let elem_base = first / align_elems * align_elems;
        if (end - elem_base) * 4 > max_bytes {
            return Err(Error::Gpu(format!(
                "box {bi}: its neighbour lists ({} bytes at k = {k}) exceed the device's {max_bytes}-byte storage binding limit",
                (end - first) * 4
            )));
        }
        out.push(ListWindow { first_tile: b.tile_start, end_tile, elem_base, elems: end - elem_base });
    }
    Ok(out)
}

/// The CPU's scan table in its (d², dy, dx) order, one u32 an entry: (dx + 128) | (dy + 128) << 8 |
/// d² << 16, padded to [`OFF_SLOTS`]; and its length.
pub(crate) fn offset_table() -> (Vec<u32>, u32) {
    let t = scan_offsets();
    debug_assert!(t.len() <= OFF_SLOTS && t.iter().all(|&(dx, dy, d2)| dx.abs() < 128 && dy.abs() < 128 && d2 < 65536));
    let mut v: Vec<u32> =
        t.iter().map(|&(dx, dy, d2)| (dx + 128) as u32 | ((dy + 128) as u32) << 8 | d2 << 16).collect();
    v.resize(OFF_SLOTS, u32::MAX);
    (v, t.len() as u32)
}

/// The kNN kernel.
pub(crate) fn kernel(ctx: &GpuContext) -> Result<std::sync::Arc<crate::gpu::Kernel>> {
    ctx.kernel(crate::gpu::shaders::kernels::knn::KNN, LAYOUT, &[])
}

/// Records the kNN dispatch into `rec`: after the caller submits it, `bufs.neighbours` and
/// `bufs.n_found` hold every target's list: one dispatch per window of lists. Writes the offset
/// table (`knn.offsets`) through the queue, so one kNN per submission. The caller holds
/// [`GpuContext::exclusive`] until the submission.
pub(crate) fn record_knn(ctx: &GpuContext, rec: &mut Recorder, bufs: &KnnBuffers, d: &KnnDispatch) -> Result<()> {
    if d.k == 0 || d.k > KNN_GPU_MAX_K {
        return Err(Error::invalid(format!("the GPU kNN supports k in 1..={KNN_GPU_MAX_K}, got {}", d.k)));
    }
    let px = d.n_pixels as u64;
    if px * 16 > ctx.max_binding_bytes() {
        return Err(Error::Gpu(format!(
            "kNN batch of {px} px over the device's {}-byte storage binding limit",
            ctx.max_binding_bytes()
        )));
    }
    let kernel = kernel(ctx)?;
    let (table, n_off) = offset_table();
    let table_bytes = std::mem::size_of_val(&table[..]) as u64;
    let btable = ctx.buffer("knn.offsets", table_bytes, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST)?;
    ctx.write(&btable, 0, bytemuck::cast_slice(&table));
    let nbox = d.n_boxes.max(1) as u64;
    let px = px.max(1);
    for w in d.windows {
        let span = Span { n_pixels: d.n_pixels, n_tiles: w.end_tile, n_boxes: d.n_boxes, tile_base: w.first_tile };
        let pass = KnnPass {
            span,
            k: d.k as u32,
            r2_floor: radius_step(d.radius_px),
            n_offsets: n_off,
            slot_base: w.elem_base as u32,
        };
        let bindings = vec![
            Bound::first(bufs.boxes, crate::gpu::TABLE_BYTES),
            Bound::first(bufs.tile_box, crate::gpu::TABLE_BYTES),
            Bound::first(bufs.summary, nbox * 64),
            Bound::first(bufs.map, px * 4),
            Bound::first(bufs.targets, px * 4),
            Bound::first(&btable, table_bytes),
            Bound::Range(bufs.neighbours.clone(), w.elem_base * 4, w.elems * 4),
            Bound::first(bufs.n_found, px * 4),
        ];
        rec.dispatch(kernel.clone(), &pass, bindings, w.end_tile - w.first_tile);
    }
    Ok(())
}

#[cfg(test)]
/// The packed inputs of a batch of prepared boxes, as the prep kernel lays them out.
pub(crate) struct PackedBatch {
    pub infos: Vec<BoxInfo>,
    pub tile_box: Vec<u32>,
    pub summary: Vec<PrepSummary>,
    pub map: Vec<u32>,
    pub targets: Vec<u32>,
}

#[cfg(test)]
impl PackedBatch {
    /// Packs `boxes` one after another (the packed layout of [`crate::gpu::batch::Layout`]).
    pub fn new(boxes: &[&Prepared]) -> Result<Self> {
        let mut b = PackedBatch {
            infos: Vec::with_capacity(boxes.len()),
            tile_box: Vec::new(),
            summary: Vec::with_capacity(boxes.len()),
            map: Vec::new(),
            targets: Vec::new(),
        };
        let l = crate::gpu::batch::Layout::new(boxes.iter().map(|p| (p.width, p.height)))?;
        (b.infos, b.tile_box) = (l.infos, l.tile_box);
        for p in boxes {
            let n = (p.width * p.height) as usize;
            b.summary.push(summary_of(p));
            let mut map = vec![u32::MAX; n];
            for (r, &px) in p.data_px.iter().enumerate() {
                map[px as usize] = r as u32;
            }
            b.map.extend(map);
            let mut targets = p.targets.clone();
            targets.resize(n, 0);
            b.targets.extend(targets);
        }
        u32::try_from(b.map.len()).map_err(|_| Error::invalid("batch too large for 32-bit pixel indices"))?;
        Ok(b)
    }
}

#[cfg(test)]
/// The summary the prep kernel writes for box `p`.
fn summary_of(p: &Prepared) -> PrepSummary {
    let w = p.width.max(1);
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for &px in &p.data_px {
        let (x, y) = (px % w, px / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if p.data_px.is_empty() {
        (x0, y0) = (0, 0);
    }
    PrepSummary {
        n_points: p.data_px.len() as u32,
        n_targets: p.targets.len() as u32,
        n_observed: p.counts.observed_px as u32,
        n_region: p.counts.region_px as u32,
        n_valid: p.counts.valid_px as u32,
        n_outlier: p.counts.outlier_px as u32,
        median: p.median_mm,
        centre: p.centre() as f32,
        x0,
        y0,
        x1,
        y1,
        pad: [0; 4],
    }
}

#[cfg(test)]
/// The neighbour lists of every target of `boxes` on the GPU, one submission: per box, per target
/// (in [`Prepared::targets`] order), the ranks of its neighbours in [`Prepared::data_px`].
pub(crate) fn knn_prepared_gpu(
    ctx: &GpuContext,
    boxes: &[&Prepared],
    k: usize,
    radius_px: Option<f64>,
) -> Result<Vec<Vec<Vec<u32>>>> {
    if boxes.is_empty() {
        return Ok(Vec::new());
    }
    let b = PackedBatch::new(boxes)?;
    let windows =
        list_windows(&b.infos, b.tile_box.len() as u32, k, ctx.max_binding_bytes(), ctx.storage_offset_alignment())?;
    let d =
        KnnDispatch { n_pixels: b.map.len() as u32, n_boxes: b.infos.len() as u32, k, radius_px, windows: &windows };
    let _guard = ctx.exclusive();
    let px = b.map.len() as u64;
    let (neighbours, n_found) =
        (ctx.storage("knn.neighbours", px * k as u64 * 4)?, ctx.storage("knn.n_found", px * 4)?);
    let bufs = KnnBuffers {
        boxes: &ctx.uniform_table("knn.boxes", bytemuck::cast_slice(&b.infos))?,
        tile_box: &ctx.uniform_table("knn.tile_box", bytemuck::cast_slice(&b.tile_box))?,
        summary: &ctx.storage_with("knn.summary", &b.summary)?,
        map: &ctx.storage_with("knn.map", &b.map)?,
        targets: &ctx.storage_with("knn.targets", &b.targets)?,
        neighbours: &neighbours,
        n_found: &n_found,
    };
    let mut rec = Recorder::new("knn.uniform");
    record_knn(ctx, &mut rec, &bufs, &d)?;
    let read = rec.submit(ctx, &[(&neighbours, px * k as u64 * 4), (&n_found, px * 4)])?;
    let (nb, nf): (&[u32], &[u32]) = (bytemuck::cast_slice(&read[0]), bytemuck::cast_slice(&read[1]));
    Ok(b.infos
        .iter()
        .zip(boxes)
        .map(|(info, p)| {
            (0..p.targets.len())
                .map(|s| {
                    let slot = info.offset as usize + s;
                    let n = (nf[slot] as usize).min(k);
                    nb[slot * k..slot * k + n].to_vec()
                })
                .collect()
        })
        .collect())
}

#[cfg(test)]
#[path = "knn_gpu_tests.rs"]
mod tests;

#[cfg(test)]
mod layout_tests {
    use super::{BoxInfo, KnnPass, LAYOUT, PrepSummary};
    use crate::gpu::batch::Span;
    use crate::gpu::reflect::{assert_layout, assert_struct, assert_uniform, assert_written, offsets};
    use std::mem::{offset_of, size_of};

    /// The structs shared with `shaders/knn.wgsl` and its bind-group layout match the shader.
    #[test]
    fn knn_structs_and_layout_match_the_shader() {
        assert_layout("knn", LAYOUT);
        assert_written("knn");
        assert_struct("knn", "Span", size_of::<Span>(), &offsets!(Span; n_pixels, n_tiles, n_boxes, tile_base));
        let pass = offsets!(KnnPass; span, k, r2_floor, n_offsets, slot_base);
        assert_struct("knn", "KnnPass", size_of::<KnnPass>(), &pass);
        assert_uniform("knn", 0, "KnnPass");
        let pad = offset_of!(BoxInfo, pad);
        let pads = [("pad3", pad)];
        let head = offsets!(BoxInfo;
            offset, width, height, tile_start, row_start, row_tile_start, hull_offset, t, hx0, hy0, hx1, hy1, out_word,
            bits_offset, word_tile_start
        );
        assert_struct("knn", "BoxInfo", size_of::<BoxInfo>(), &[&head[..], &pads[..]].concat());
        let pad = offset_of!(PrepSummary, pad);
        let pads = [("pad0", pad), ("pad1", pad + 4), ("pad2", pad + 8), ("pad3", pad + 12)];
        let head = offsets!(PrepSummary;
            n_points, n_targets, n_observed, n_region, n_valid, n_outlier, median, centre, x0, y0, x1, y1
        );
        assert_struct("knn", "PrepSummary", size_of::<PrepSummary>(), &[&head[..], &pads[..]].concat());
    }
}
