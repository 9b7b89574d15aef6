//! The segmentation's dispatches on the device: every stage is one dispatch (or a fixed few) over
//! every box of the batch, recorded into a [`Recorder`] over the packed layout of
//! [`crate::gpu::batch`]. Two submissions per chunk: Cr-Cb map and histograms, then (after the Otsu
//! selection on the host, see [`super::otsu`]) threshold, morphology, hole fill, main region and hull.
//! [`segment_gpu`] runs them alone; [`crate::gpu::chain`] runs them with the restoration after them.

use super::{BoxSegmentation, PlannedBox, SegmentParams, finish, otsu};
use crate::error::{Error, Result};
use crate::gpu::batch::{BatchPass, Bound, KernelPass, Layout, Recorder, Span, Tables};
use crate::gpu::shaders::{KernelId, kernels as K};
use crate::gpu::{BindKind, GpuContext, Kernel};
use crate::image_ref::RgbRef;
use image::GrayImage;
use std::sync::Arc;

/// Which tiles a dispatch runs over: 256 pixels, 64 rows or 256 bit-row words of one box each.
#[derive(Clone, Copy)]
enum Tiles {
    Pixels,
    Rows,
    Words,
}

/// The uniform of `morphology.wgsl` (`MorphPass`): the step of the sequence and whether the pass
/// dilates (1) or erodes (0); `n_steps` is the steps of the sequence (each box has an element per step).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct MorphPass {
    pub span: Span,
    pub step: u32,
    pub dilate: u32,
    pub n_steps: u32,
    pub pad0: u32,
}

/// The uniform of `components.wgsl` (`UnionFindPass`): the mask value labelled and the
/// connectivity (4 or 8).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct UnionFindPass {
    pub span: Span,
    pub label: u32,
    pub connectivity: u32,
    pub pad: [u32; 2],
}

/// The uniform of `region.wgsl` (`RegionPass`): whether every component is kept (1).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct RegionPass {
    pub span: Span,
    pub keep_all: u32,
    pub pad: [u32; 3],
}

impl KernelPass for MorphPass {
    fn span_mut(&mut self) -> &mut Span {
        &mut self.span
    }
}

impl KernelPass for UnionFindPass {
    fn span_mut(&mut self) -> &mut Span {
        &mut self.span
    }
}

impl KernelPass for RegionPass {
    fn span_mut(&mut self) -> &mut Span {
        &mut self.span
    }
}

/// Rows of structuring elements a batch may hold: `morphology.wgsl`'s uniform `elems` (8 bytes a row).
const ELEM_ROWS: u64 = crate::gpu::TABLE_BYTES / 8;

/// The structuring elements of a batch: their distinct rows, and per box and step (first row,
/// height, width, 0).
type Elements = (Vec<[i32; 2]>, Vec<[u32; 4]>);

fn elements(plan: &[PlannedBox], params: &SegmentParams) -> Result<Elements> {
    let (mut elems, mut elem_index) = (Vec::new(), Vec::new());
    let n_steps = params.morphology.len().max(1);
    let mut seen: std::collections::HashMap<(u32, u32, Vec<[i32; 2]>), u32> = std::collections::HashMap::new();
    for p in plan {
        for s in 0..n_steps {
            let Some(el) = p.elements.get(s) else {
                elem_index.push([0, 0, 0, 0]);
                continue;
            };
            // Boxes share elements (the default size has ten values): each one's rows once.
            let rows: Vec<[i32; 2]> = el.rows.iter().map(|&(a, b)| [a, b]).collect();
            let first = *seen.entry((el.height, el.width, rows.clone())).or_insert_with(|| {
                let f = elems.len() as u32;
                elems.extend_from_slice(&rows);
                f
            });
            elem_index.push([first, el.height, el.width, 0]);
        }
    }
    if elems.len() as u64 > ELEM_ROWS {
        return Err(Error::invalid(format!(
            "the batch's structuring elements have {} distinct rows; the GPU path holds {ELEM_ROWS}",
            elems.len()
        )));
    }
    Ok((elems, elem_index))
}

/// The most packed pixels one chunk of the segmentation may hold, under `device_px` (the device's
/// limit for the chain that runs): `params.gpu_max_pixels` where it is lower.
pub(crate) fn chunk_pixels(params: &SegmentParams, device_px: u64) -> u64 {
    params.gpu_max_pixels.map_or(device_px, |p| p.clamp(1, device_px))
}

/// Runs the segmentation on the GPU, splitting the batch where it would exceed the device's
/// buffer limits: two submissions per chunk.
pub fn segment_gpu(
    ctx: &GpuContext,
    frames: &[RgbRef],
    plan: &[PlannedBox],
    params: &SegmentParams,
) -> Result<Vec<BoxSegmentation>> {
    let _guard = ctx.exclusive();
    let max_px = chunk_pixels(params, (ctx.max_binding_bytes() / 4).min(u32::MAX as u64 / 2));
    let size = |i: usize| (plan[i].crop.w as u64 * plan[i].crop.h as u64, plan[i].crop.h as u64);
    let mut out = Vec::with_capacity(plan.len());
    for r in crate::gpu::chunks_by_pixels(plan.len(), size, max_px)? {
        if r.is_empty() {
            continue;
        }
        let mut chunk = SegChunk::upload(ctx, frames, &plan[r], params)?;
        let mut rec = Recorder::new("seg.uniform1");
        chunk.record_colour(&mut rec)?;
        let hist = rec.submit(ctx, &chunk.colour_reads())?;
        chunk.set_thresholds(&hist[0])?;
        let mut rec = Recorder::new("seg.uniform2");
        chunk.record_masks(&mut rec)?;
        let reads = rec.submit(ctx, &chunk.mask_reads())?;
        out.extend(chunk.unpack(&reads)?);
    }
    Ok(out)
}

/// The `@group(0)` layout of each segmentation shader (every entry point of a shader shares it),
/// generated from the shader's declarations by build.rs; checked against naga by the layout test.
pub(crate) const LAYOUTS: &[(&str, &[BindKind])] = &[
    ("crcb", K::crcb::LAYOUT),
    ("histogram", K::histogram::LAYOUT),
    ("threshold", K::threshold::LAYOUT),
    ("morphology", K::morphology::LAYOUT),
    ("components", K::components::LAYOUT),
    ("hole_fill", K::hole_fill::LAYOUT),
    ("region", K::region::LAYOUT),
    ("convex_hull", K::convex_hull::LAYOUT),
    ("pack", K::pack::LAYOUT),
];

/// Every kernel of the segmentation chain: what [`kernels`] builds for the warm-up (the
/// layout test holds it to the shaders' entry points).
pub(crate) const KERNELS: &[KernelId] = &[
    K::crcb::CRCB,
    K::crcb::CRCB_SHADED,
    K::histogram::HISTOGRAM,
    K::threshold::THRESHOLD,
    K::morphology::PACK_BITS,
    K::morphology::APPLY_BITS,
    K::morphology::UNPACK_BITS,
    K::components::UF_ROWS,
    K::components::UF_MERGE,
    K::components::UF_COMPRESS,
    K::hole_fill::MARK_BORDER,
    K::hole_fill::FILL,
    K::region::COUNT_AREA,
    K::region::BOX_MAX,
    K::region::BOX_BEST,
    K::region::SELECT_REGION,
    K::convex_hull::ROW_EXTREMES,
    K::convex_hull::HULL_CHAIN,
    K::convex_hull::HULL_ROWS,
    K::convex_hull::HULL_MASK,
    K::pack::PACK,
];

/// Builds every pipeline of the segmentation chain, each with the uniform of an empty batch with
/// `params` (see [`GpuContext::prime`]).
pub(crate) fn kernels(ctx: &GpuContext, params: &SegmentParams) -> Result<Vec<(Arc<Kernel>, Vec<u8>)>> {
    let span = Span::default();
    let n_steps = params.morphology.len().max(1) as u32;
    let uniform = |id: &KernelId| match id.shader {
        "morphology" => bytemuck::bytes_of(&MorphPass { span, n_steps, ..Default::default() }).to_vec(),
        "components" => bytemuck::bytes_of(&UnionFindPass { span, ..Default::default() }).to_vec(),
        "region" => {
            bytemuck::bytes_of(&RegionPass { span, keep_all: params.keep_all as u32, ..Default::default() }).to_vec()
        }
        _ => bytemuck::bytes_of(&BatchPass { span }).to_vec(),
    };
    // Of the two maps, only the one the parameters ask for.
    let map = map_kernel(params);
    KERNELS
        .iter()
        .filter(|id| id.shader != "crcb" || **id == map)
        .map(|id| Ok((kernel(ctx, *id)?, uniform(id))))
        .collect()
}

/// The map's entry point for `params.chroma`.
fn map_kernel(params: &SegmentParams) -> KernelId {
    match params.chroma {
        super::ChromaMap::Shaded => K::crcb::CRCB_SHADED,
        super::ChromaMap::CrCb => K::crcb::CRCB,
    }
}

fn kernel(ctx: &GpuContext, id: KernelId) -> Result<Arc<Kernel>> {
    let layout = LAYOUTS
        .iter()
        .find(|(s, _)| *s == id.shader)
        .map(|(_, l)| *l)
        .ok_or_else(|| Error::Gpu(format!("no bind-group layout for shader {}", id.shader)))?;
    ctx.kernel(id, layout, &[])
}

/// The crops' pixels, box after box, row after row, as `r | g << 8 | b << 16`.
fn pack_crops(frames: &[RgbRef], plan: &[PlannedBox], n_px: usize) -> Vec<u32> {
    let mut rgb = Vec::with_capacity(n_px);
    for p in plan {
        let f = frames[p.frame];
        let raw = f.as_raw();
        let fw = f.width() as usize;
        for y in p.crop.y..p.crop.y + p.crop.h {
            let row =
                &raw[(y as usize * fw + p.crop.x as usize) * 3..(y as usize * fw + (p.crop.x + p.crop.w) as usize) * 3];
            rgb.extend(row.chunks_exact(3).map(|c| c[0] as u32 | (c[1] as u32) << 8 | (c[2] as u32) << 16));
        }
    }
    rgb
}

/// One chunk of the batch on the device (it fits the device's limits), between its stages: its
/// layout and inputs uploaded, then submission 1 ([`SegChunk::record_colour`]), the thresholds
/// ([`SegChunk::set_thresholds`]), submission 2 ([`SegChunk::record_masks`]) and the unpacking.
pub(crate) struct SegChunk<'a> {
    ctx: &'a GpuContext,
    plan: &'a [PlannedBox],
    params: &'a SegmentParams,
    layout: Layout,
    tables: Tables,
    elements: Elements,
    /// The span every dispatch starts from: the whole chunk, over its pixel tiles.
    span: Span,
    px_bytes: u64,
    rgb: wgpu::Buffer,
    /// M, then (after the hull) M | I_O << 8 | I_C << 9.
    m: wgpu::Buffer,
    hist: wgpu::Buffer,
    /// Each box's threshold, once set.
    ts: Vec<u8>,
    /// The compact read-back, the hull vertices and their counts.
    out: wgpu::Buffer,
    hull: wgpu::Buffer,
    hull_count: wgpu::Buffer,
}

impl<'a> SegChunk<'a> {
    /// Lays out the boxes of `plan` (one chunk) and uploads their tables and pixels.
    pub fn upload(
        ctx: &'a GpuContext,
        frames: &[RgbRef],
        plan: &'a [PlannedBox],
        params: &'a SegmentParams,
    ) -> Result<Self> {
        let layout = Layout::new(plan.iter().map(|p| (p.crop.w, p.crop.h)))?;
        let elements = elements(plan, params)?;
        let nb = layout.infos.len() as u64;
        let span = Span { n_pixels: layout.n_pixels, n_tiles: layout.n_tiles(), n_boxes: nb as u32, tile_base: 0 };
        let px_bytes = layout.n_pixels as u64 * 4;
        Ok(SegChunk {
            ctx,
            plan,
            params,
            tables: Tables::upload(ctx, "seg", &layout)?,
            rgb: ctx.storage_with("seg.rgb", &pack_crops(frames, plan, layout.n_pixels as usize))?,
            m: ctx.storage("seg.m", px_bytes)?,
            hist: ctx.storage("seg.hist", nb * 256 * 4)?,
            out: ctx.storage("seg.out", (layout.out_words as u64 * 4).max(4))?,
            hull: ctx.storage("seg.hull", layout.hull_slots as u64 * 8)?,
            hull_count: ctx.storage("seg.hull_count", nb * 4)?,
            ts: Vec::new(),
            layout,
            elements,
            span,
            px_bytes,
        })
    }

    /// The chunk's layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The chunk's tables on the device (the boxes with their thresholds once set).
    pub fn tables(&self) -> &Tables {
        &self.tables
    }

    /// Per packed pixel: M, and after [`record_masks`](Self::record_masks)'s dispatches bit 8 = I_O
    /// and bit 9 = I_C.
    pub fn m(&self) -> &wgpu::Buffer {
        &self.m
    }

    /// Records submission 1: the Cr-Cb map M and each box's histogram of it.
    pub fn record_colour(&self, rec: &mut Recorder) -> Result<()> {
        let w = |b: &wgpu::Buffer| Bound::Whole(b.clone());
        let n_px = self.layout.n_pixels;
        let pass = BatchPass { span: self.span };
        let groups = n_px.div_ceil(crate::gpu::batch::PIXEL_TILE);
        rec.dispatch(kernel(self.ctx, map_kernel(self.params))?, &pass, vec![w(&self.rgb), w(&self.m)], groups);
        rec.clear(&self.hist, self.colour_reads()[0].1);
        let bufs = vec![w(&self.tables.boxes), w(&self.tables.tiles), w(&self.m), w(&self.hist)];
        rec.dispatch(kernel(self.ctx, K::histogram::HISTOGRAM)?, &pass, bufs, self.span.n_tiles);
        Ok(())
    }

    /// What submission 1 reads back: the histograms (256 u32 a box).
    pub fn colour_reads(&self) -> [(&wgpu::Buffer, u64); 1] {
        [(&self.hist, self.layout.infos.len() as u64 * 256 * 4)]
    }

    /// Each box's Otsu threshold from submission 1's histograms, into the boxes table the mask chain
    /// reads (uploaded again).
    pub fn set_thresholds(&mut self, hist: &[u8]) -> Result<()> {
        let nb = self.layout.infos.len();
        if hist.len() < nb * 256 * 4 {
            return Err(Error::Gpu("histogram read-back size mismatch".into()));
        }
        let hists: Vec<u32> = bytemuck::pod_collect_to_vec(&hist[..nb * 256 * 4]);
        self.ts.clear();
        for (bi, info) in self.layout.infos.iter_mut().enumerate() {
            let mut h = [0u32; 256];
            h.copy_from_slice(&hists[bi * 256..bi * 256 + 256]);
            let t = otsu::otsu_threshold(&h);
            info.t = t as u32;
            self.ts.push(t);
        }
        self.tables.boxes = Tables::boxes(self.ctx, "seg", &self.layout.infos)?;
        Ok(())
    }

    /// Records submission 2: threshold, morphology, hole fill, main region and hull, and the
    /// compact output.
    pub fn record_masks(&mut self, rec: &mut Recorder) -> Result<()> {
        let px = self.px_bytes;
        let ctx = self.ctx;
        let mut chain = Chain {
            ctx,
            l: &self.layout,
            t: &self.tables,
            span: self.span,
            n_steps: self.params.morphology.len().max(1) as u32,
            keep_all: self.params.keep_all as u32,
            px_bytes: px,
            m: self.m.clone(),
            cur: ctx.storage("seg.mask_a", px)?,
            other: ctx.storage("seg.mask_b", px)?,
            runs: ctx.storage("seg.runs", px)?,
            parent: ctx.storage("seg.parent", px)?,
            hull: self.hull.clone(),
            hull_count: self.hull_count.clone(),
            out: self.out.clone(),
            rec,
        };
        chain.threshold()?;
        chain.morphology(self.params, &self.elements)?;
        if self.params.fill_holes {
            chain.fill_holes()?;
        }
        if !self.params.keep_all {
            chain.main_region()?;
        }
        chain.hull()
    }

    /// What submission 2 reads back: the compact masks, the hull vertices and their counts.
    pub fn mask_reads(&self) -> [(&wgpu::Buffer, u64); 3] {
        let l = &self.layout;
        [
            (&self.out, l.out_words as u64 * 4),
            (&self.hull, l.hull_slots as u64 * 8),
            (&self.hull_count, l.infos.len() as u64 * 4),
        ]
    }

    /// Each box's segmentation from submission 2's reads (in [`mask_reads`](Self::mask_reads)'s order).
    pub fn unpack(&self, reads: &[Vec<u8>]) -> Result<Vec<BoxSegmentation>> {
        unpack(self.plan, &self.layout, &self.ts, reads)
    }
}

/// Submission 2 being recorded: each phase appends its dispatches. The mask moves between `cur`
/// and `other`: each phase reads `cur` and leaves its result there.
struct Chain<'c> {
    ctx: &'c GpuContext,
    l: &'c Layout,
    t: &'c Tables,
    /// The chunk's span (its tiles set per dispatch).
    span: Span,
    /// Steps of the morphology sequence (at least 1), and `keep_all` of the parameters.
    n_steps: u32,
    keep_all: u32,
    px_bytes: u64,
    m: wgpu::Buffer,
    cur: wgpu::Buffer,
    other: wgpu::Buffer,
    /// The main region's area counters.
    runs: wgpu::Buffer,
    /// Union-find labels.
    parent: wgpu::Buffer,
    hull: wgpu::Buffer,
    hull_count: wgpu::Buffer,
    /// The compact read-back.
    out: wgpu::Buffer,
    rec: &'c mut Recorder,
}

impl Chain<'_> {
    /// Appends a dispatch of kernel `id` over the pixel tiles (`rows`: the row tiles) with
    /// `buffers` after the boxes and the tile map.
    fn push(&mut self, id: KernelId, rows: bool, pass: impl KernelPass, buffers: &[&wgpu::Buffer]) -> Result<()> {
        let tiles = if rows { Tiles::Rows } else { Tiles::Pixels };
        self.push_over(id, tiles, pass, buffers, None)
    }

    /// [`push`](Self::push) over `over`'s tiles, with `clear` (a buffer and its bytes) zeroed first.
    fn push_over(
        &mut self,
        id: KernelId,
        over: Tiles,
        mut pass: impl KernelPass,
        buffers: &[&wgpu::Buffer],
        clear: Option<(&wgpu::Buffer, u64)>,
    ) -> Result<()> {
        let (tiles, n_tiles) = match over {
            Tiles::Pixels => (&self.t.tiles, self.l.tile_box.len() as u32),
            Tiles::Rows => (&self.t.row_tiles, self.l.row_tile_box.len() as u32),
            Tiles::Words => (&self.t.word_tiles, self.l.word_tile_box.len() as u32),
        };
        let mut all = vec![Bound::Whole(self.t.boxes.clone()), Bound::Whole(tiles.clone())];
        all.extend(buffers.iter().map(|b| Bound::Whole((*b).clone())));
        if let Some((b, n)) = clear {
            self.rec.clear(b, n);
        }
        pass.span_mut().n_tiles = n_tiles;
        self.rec.dispatch(kernel(self.ctx, id)?, &pass, all, n_tiles);
        Ok(())
    }

    /// The uniform of a kernel that reads only the chunk's span.
    fn batch(&self) -> BatchPass {
        BatchPass { span: self.span }
    }

    fn swap(&mut self) {
        std::mem::swap(&mut self.cur, &mut self.other);
    }

    /// M > t per box into `cur`.
    fn threshold(&mut self) -> Result<()> {
        let (m, cur) = (self.m.clone(), self.cur.clone());
        self.push(K::threshold::THRESHOLD, false, self.batch(), &[&m, &cur])
    }

    /// Every elementary erosion or dilation of every step, on bit rows: `cur` packed 32 pixels a
    /// word, each pass from one bit plane into the other, then unpacked into `cur`.
    fn morphology(&mut self, params: &SegmentParams, (rows, index): &Elements) -> Result<()> {
        let elems = self.ctx.uniform_table("seg.elems", bytemuck::cast_slice(rows))?;
        let eidx = self.ctx.storage_with("seg.elem_index", index)?;
        let wb = (self.l.n_words.max(1) as u64) * 4;
        let (mut bits_in, mut bits_out) = (self.ctx.storage("seg.bits_a", wb)?, self.ctx.storage("seg.bits_b", wb)?);
        let (cur, other) = (self.cur.clone(), self.other.clone());
        let base = MorphPass { span: self.span, n_steps: self.n_steps, ..Default::default() };
        self.push_over(
            K::morphology::PACK_BITS,
            Tiles::Words,
            base,
            &[&cur, &other, &bits_in, &bits_out, &elems, &eidx],
            None,
        )?;
        std::mem::swap(&mut bits_in, &mut bits_out);
        for (s, step) in params.morphology.iter().enumerate() {
            for dilate in super::morphology::morph_passes(step.op, step.iterations) {
                let pass = MorphPass { step: s as u32, dilate: dilate as u32, ..base };
                let bufs = [&cur, &other, &bits_in, &bits_out, &elems, &eidx];
                self.push_over(K::morphology::APPLY_BITS, Tiles::Words, pass, &bufs, None)?;
                std::mem::swap(&mut bits_in, &mut bits_out);
            }
        }
        let bufs = [&cur, &other, &bits_in, &bits_out, &elems, &eidx];
        self.push(K::morphology::UNPACK_BITS, false, base, &bufs)?;
        self.swap();
        Ok(())
    }

    /// Labels the pixels of `cur` equal to `label` (`connectivity`-connected) into `parent`.
    fn union_find(&mut self, label: u32, connectivity: u32) -> Result<()> {
        let pass = UnionFindPass { span: self.span, label, connectivity, ..Default::default() };
        let (cur, parent) = (self.cur.clone(), self.parent.clone());
        for (id, rows) in
            [(K::components::UF_ROWS, true), (K::components::UF_MERGE, false), (K::components::UF_COMPRESS, false)]
        {
            self.push(id, rows, pass, &[&cur, &parent])?;
        }
        Ok(())
    }

    /// Background components that do not touch the crop border become foreground.
    fn fill_holes(&mut self) -> Result<()> {
        self.union_find(0, 4)?;
        let flag = self.ctx.storage("seg.flag", self.px_bytes)?;
        let (cur, other, parent) = (self.cur.clone(), self.other.clone(), self.parent.clone());
        let bufs = [&cur, &other, &parent, &flag];
        let base = self.batch();
        self.push_over(K::hole_fill::MARK_BORDER, Tiles::Pixels, base, &bufs, Some((&flag, self.px_bytes)))?;
        self.push(K::hole_fill::FILL, false, base, &bufs)?;
        self.swap();
        Ok(())
    }

    /// The largest 8-connected component I_O. The area counters are `runs`, zeroed first.
    fn main_region(&mut self) -> Result<()> {
        self.union_find(255, 8)?;
        let nb = self.l.infos.len() as u32;
        let best = self.ctx.storage("seg.best", nb as u64 * 8)?;
        let best_init: Vec<u32> = (0..nb).flat_map(|_| [0u32, u32::MAX]).collect();
        self.ctx.write(&best, 0, bytemuck::cast_slice(&best_init));
        let (cur, other, parent, runs) = (self.cur.clone(), self.other.clone(), self.parent.clone(), self.runs.clone());
        let bufs = [&cur, &other, &parent, &runs, &best];
        let base = RegionPass { span: self.span, keep_all: self.keep_all, ..Default::default() };
        self.push_over(K::region::COUNT_AREA, Tiles::Pixels, base, &bufs, Some((&runs, self.px_bytes)))?;
        for id in [K::region::BOX_MAX, K::region::BOX_BEST, K::region::SELECT_REGION] {
            self.push(id, false, base, &bufs)?;
        }
        self.swap();
        Ok(())
    }

    /// The hull of `cur` (row extremes, monotone chain per box, rows inside the hull) and the
    /// packed output M | I_O << 8 | I_C << 9 in `m`, then the compact read-back.
    fn hull(&mut self) -> Result<()> {
        let ext = self.ctx.storage("seg.extremes", self.l.n_rows as u64 * 8)?;
        let (region, hull, count, m) = (self.cur.clone(), self.hull.clone(), self.hull_count.clone(), self.m.clone());
        let bufs = [&region, &ext, &hull, &count, &m];
        let base = self.batch();
        self.push(K::convex_hull::ROW_EXTREMES, true, base, &bufs)?;
        self.push(K::convex_hull::HULL_CHAIN, false, base, &bufs)?;
        // One thread per box, not per tile.
        self.rec.set_last_groups(self.l.infos.len().div_ceil(64) as u32);
        self.push(K::convex_hull::HULL_ROWS, true, base, &bufs)?;
        self.push(K::convex_hull::HULL_MASK, false, base, &bufs)?;
        let out = self.out.clone();
        self.push(K::pack::PACK, false, base, &[&m, &out])
    }
}

/// Each box's M, I_O, I_C and hull from the read-back.
fn unpack(plan: &[PlannedBox], l: &Layout, ts: &[u8], reads: &[Vec<u8>]) -> Result<Vec<BoxSegmentation>> {
    let words: &[u32] = bytemuck::cast_slice(&reads[0]);
    let hull: &[[i32; 2]] = bytemuck::cast_slice(&reads[1]);
    let counts: &[u32] = bytemuck::cast_slice(&reads[2]);
    let mut out = Vec::with_capacity(plan.len());
    for (bi, p) in plan.iter().enumerate() {
        let info = &l.infos[bi];
        let n = (info.width * info.height) as usize;
        let (o, mw, bw) = (info.out_word as usize, n.div_ceil(4), n.div_ceil(32));
        let w = words.get(o..o + mw + 2 * bw).ok_or_else(|| Error::Gpu("read-back size mismatch".into()))?;
        let mut m: Vec<u8> = Vec::with_capacity(mw * 4);
        w[..mw].iter().for_each(|v| m.extend_from_slice(&v.to_le_bytes()));
        m.truncate(n);
        // 32 pixels a word (a loop the compiler vectorises).
        let bits = |ws: &[u32]| -> Vec<u8> {
            let mut v = Vec::with_capacity(ws.len() * 32);
            for &word in ws {
                v.extend((0..32).map(|b| ((word >> b) & 1) as u8 * 255));
            }
            v.truncate(n);
            v
        };
        let (region, hm) = (bits(&w[mw..mw + bw]), bits(&w[mw + bw..]));
        let gray = |v: Vec<u8>| GrayImage::from_raw(info.width, info.height, v);
        let (Some(m), Some(region), Some(hm)) = (gray(m), gray(region), gray(hm)) else {
            return Err(Error::Gpu("read-back size mismatch".into()));
        };
        let nv = counts[bi] as usize;
        let cap = (4 * info.height + 4) as usize;
        if nv > cap {
            return Err(Error::Gpu(format!("box {bi}: hull count {nv} over its capacity {cap}")));
        }
        let o = info.hull_offset as usize;
        let verts: Vec<(i32, i32)> = hull[o..o + nv].iter().map(|v| (v[0], v[1])).collect();
        out.push(finish(p, ts[bi], m, region, hm, verts));
    }
    Ok(out)
}

#[cfg(test)]
mod layout_tests {
    use super::{LAYOUTS, MorphPass, RegionPass, UnionFindPass};
    use crate::gpu::batch::{BatchPass, BoxInfo, Span};
    use crate::gpu::reflect::{assert_layout, assert_struct, assert_uniform, assert_written, offsets};
    use std::mem::{offset_of, size_of};

    /// Each segmentation shader's uniform at `@binding(0)`: its WGSL struct, size and members as
    /// Rust lays them out.
    fn uniform_of(shader: &str) -> (&'static str, usize, Vec<(&'static str, usize)>) {
        match shader {
            "morphology" => {
                let pad = ("pad0", offset_of!(MorphPass, pad0));
                let f = offsets!(MorphPass; span, step, dilate, n_steps);
                ("MorphPass", size_of::<MorphPass>(), [&f[..], &[pad][..]].concat())
            }
            "components" => {
                let pad = offset_of!(UnionFindPass, pad);
                let f = offsets!(UnionFindPass; span, label, connectivity);
                (
                    "UnionFindPass",
                    size_of::<UnionFindPass>(),
                    [&f[..], &[("pad0", pad), ("pad1", pad + 4)][..]].concat(),
                )
            }
            "region" => {
                let pad = offset_of!(RegionPass, pad);
                let pads = [("pad0", pad), ("pad1", pad + 4), ("pad2", pad + 8)];
                ("RegionPass", size_of::<RegionPass>(), [&offsets!(RegionPass; span, keep_all)[..], &pads[..]].concat())
            }
            _ => ("BatchPass", size_of::<BatchPass>(), offsets!(BatchPass; span).to_vec()),
        }
    }

    /// `Span`, each kernel's uniform and `BoxInfo` as Rust lays them out match the shaders' structs,
    /// each shader binds its own uniform, and each shader's bindings match its layout table.
    #[test]
    fn shared_structs_and_layouts_match_the_shaders() {
        let span = offsets!(Span; n_pixels, n_tiles, n_boxes, tile_base);
        let pad = offset_of!(BoxInfo, pad);
        let pads = [("pad3", pad)];
        let head = offsets!(BoxInfo;
            offset, width, height, tile_start, row_start, row_tile_start, hull_offset, t, hx0, hy0, hx1, hy1, out_word,
            bits_offset, word_tile_start
        );
        let info = [&head[..], &pads[..]].concat();
        for (shader, layout) in LAYOUTS {
            assert_layout(shader, layout);
            assert_written(shader);
            assert_struct(shader, "Span", size_of::<Span>(), &span);
            let (name, size, fields) = uniform_of(shader);
            assert_struct(shader, name, size, &fields);
            assert_uniform(shader, 0, name);
            if *shader != "crcb" {
                assert_struct(shader, "BoxInfo", size_of::<BoxInfo>(), &info);
            }
        }
        let all: Vec<&str> = crate::gpu::shaders::SHADERS
            .iter()
            .map(|(n, _)| *n)
            .filter(|n| !["knn", "restore_prep", "krige_chain"].contains(n))
            .collect();
        let covered: Vec<&str> = {
            let mut v: Vec<&str> = LAYOUTS.iter().map(|(n, _)| *n).collect();
            v.sort();
            v
        };
        assert_eq!(covered, all, "every segmentation shader has a layout");
    }

    /// The warm-up builds every entry point of every segmentation shader.
    #[test]
    fn warm_up_covers_every_entry_point() {
        for (shader, _) in LAYOUTS {
            let mut want = crate::gpu::reflect::entry_points(shader);
            want.sort();
            let mut have: Vec<String> =
                super::KERNELS.iter().filter(|k| k.shader == *shader).map(|k| k.entry.to_string()).collect();
            have.sort();
            assert_eq!(have, want, "{shader}: the warm-up's kernels (left), the shader's entry points (right)");
        }
    }

    /// The layout test fails on a mismatch (a shader with a field the Rust struct lacks).
    #[test]
    #[should_panic(expected = "members and offsets of MorphPass")]
    fn a_missing_field_fails_the_check() {
        assert_struct("morphology", "MorphPass", size_of::<MorphPass>(), &offsets!(MorphPass; span, step, dilate));
    }

    /// The binding check fails on a shader that binds another struct as its uniform.
    #[test]
    #[should_panic(expected = "binds BatchPass")]
    fn another_uniform_fails_the_check() {
        assert_uniform("threshold", 0, "MorphPass");
    }
}
