//! The GPU path of the segmentation chain: every stage is one dispatch (or a fixed few) over every
//! box of the batch. Two submissions per batch: Cr-Cb map and histograms, then (after the Otsu
//! selection on the host, see [`super::otsu`]) threshold, morphology, hole fill, main region and hull.

use super::{BoxSegmentation, PlannedBox, SegmentParams, finish, otsu};
use crate::error::{Error, Result};
use crate::gpu::{BindKind, GpuContext, Kernel};
use crate::image_ref::RgbRef;
use crate::restore::depth_io::crop_plane;
use crate::restore::{BoxDepth, RestoreOptions, RestoredBox, chain_gpu};
use image::GrayImage;
use std::sync::Arc;

const PIXEL_TILE: u32 = 256;
const ROW_TILE: u32 = 64;
const UNIFORM_STRIDE: u64 = 256;

/// Per-box record shared with the shaders (`BoxInfo` of `shaders/common/tiles.wgsl`): the box's
/// place in the packed layout and its tiles, and the per-stage fields of the segmentation.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct BoxInfo {
    pub offset: u32,
    pub width: u32,
    pub height: u32,
    pub tile_start: u32,
    pub row_start: u32,
    pub row_tile_start: u32,
    pub hull_offset: u32,
    pub t: u32,
    pub hx0: u32,
    pub hy0: u32,
    pub hx1: u32,
    pub hy1: u32,
    /// The box's first word in the compact read-back (`shaders/pack.wgsl`).
    pub out_word: u32,
    /// The box's first word of the morphology's bit rows (`shaders/morphology.wgsl`; ⌈w/32⌉ words
    /// a row).
    pub bits_offset: u32,
    /// Its first tile of 256 bit-row words.
    pub word_tile_start: u32,
    pub pad: [u32; 1],
}

/// Per-dispatch uniform (`Pass` of `shaders/common/pass.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Pass {
    pub n_pixels: u32,
    pub n_tiles: u32,
    pub step: u32,
    pub mode: u32,
    pub n_steps: u32,
    pub value: u32,
    pub n_boxes: u32,
    pub keep_all: u32,
    /// First tile of a dispatch over part of the batch (`pixel()` adds it; `n_tiles` is the end).
    pub tile_base: u32,
    /// First packed pixel of that part (where per-target lists are bound from).
    pub slot_base: u32,
    pub pad: [u32; 2],
}

/// Which tiles a dispatch runs over: 256 pixels, 64 rows or 256 bit-row words of one box each.
#[derive(Clone, Copy)]
enum Tiles {
    Pixels,
    Rows,
    Words,
}

/// The layout of the batch in the packed buffers.
struct Layout {
    infos: Vec<BoxInfo>,
    tile_box: Vec<u32>,
    row_tile_box: Vec<u32>,
    /// The box of each tile of 256 bit-row words (the morphology's).
    word_tile_box: Vec<u32>,
    n_pixels: u32,
    n_rows: u32,
    /// Words of the morphology's bit rows.
    n_words: u32,
    hull_slots: u32,
    /// Words of the compact read-back (`shaders/pack.wgsl`).
    out_words: u32,
    elems: Vec<[i32; 2]>,
    elem_index: Vec<[u32; 4]>,
}

/// Rows of structuring elements a batch may hold: `morphology.wgsl`'s uniform `elems` (8 bytes a row).
const ELEM_ROWS: u64 = crate::gpu::TABLE_BYTES / 8;

fn layout(plan: &[PlannedBox], params: &SegmentParams) -> Result<Layout> {
    let mut l = Layout {
        infos: Vec::with_capacity(plan.len()),
        tile_box: Vec::new(),
        row_tile_box: Vec::new(),
        word_tile_box: Vec::new(),
        n_pixels: 0,
        n_rows: 0,
        n_words: 0,
        hull_slots: 0,
        out_words: 0,
        elems: Vec::new(),
        elem_index: Vec::new(),
    };
    let n_steps = params.morphology.len().max(1);
    let mut seen: std::collections::HashMap<(u32, u32, Vec<[i32; 2]>), u32> = std::collections::HashMap::new();
    for (bi, p) in plan.iter().enumerate() {
        let (w, h) = (p.crop.w, p.crop.h);
        if w >= 16384 || h >= 16384 {
            return Err(Error::invalid(format!("box {bi}: crop {w}x{h} exceeds the GPU path's 16383 px per side")));
        }
        let tiles = (w * h).div_ceil(PIXEL_TILE);
        let row_tiles = h.div_ceil(ROW_TILE);
        // Otsu counts the crop (the box with its margin).
        l.infos.push(BoxInfo {
            offset: l.n_pixels,
            width: w,
            height: h,
            tile_start: l.tile_box.len() as u32,
            row_start: l.n_rows,
            row_tile_start: l.row_tile_box.len() as u32,
            hull_offset: l.hull_slots,
            t: 0,
            hx0: 0,
            hy0: 0,
            hx1: w,
            hy1: h,
            out_word: l.out_words,
            bits_offset: l.n_words,
            word_tile_start: l.word_tile_box.len() as u32,
            pad: [0; 1],
        });
        let words = w.div_ceil(32) * h;
        l.word_tile_box.extend(std::iter::repeat_n(bi as u32, words.div_ceil(PIXEL_TILE) as usize));
        l.n_words += words;
        l.out_words += packed_words(w * h);
        l.tile_box.extend(std::iter::repeat_n(bi as u32, tiles as usize));
        l.row_tile_box.extend(std::iter::repeat_n(bi as u32, row_tiles as usize));
        l.n_pixels =
            l.n_pixels.checked_add(w * h).ok_or_else(|| Error::invalid("batch too large for 32-bit pixel indices"))?;
        l.n_rows += h;
        l.hull_slots += 4 * h + 4;
        for s in 0..n_steps {
            match p.elements.get(s) {
                Some(el) => {
                    // Boxes share elements (the default size has ten values): each one's rows once.
                    let rows: Vec<[i32; 2]> = el.rows.iter().map(|&(a, b)| [a, b]).collect();
                    let first = match seen.get(&(el.height, el.width, rows.clone())) {
                        Some(&f) => f,
                        None => {
                            let f = l.elems.len() as u32;
                            l.elems.extend_from_slice(&rows);
                            seen.insert((el.height, el.width, rows), f);
                            f
                        }
                    };
                    l.elem_index.push([first, el.height, el.width, 0]);
                }
                None => l.elem_index.push([0, 0, 0, 0]),
            }
        }
    }
    if l.elems.len() as u64 > ELEM_ROWS {
        return Err(Error::invalid(format!(
            "the batch's structuring elements have {} distinct rows; the GPU path holds {ELEM_ROWS}",
            l.elems.len()
        )));
    }
    Ok(l)
}

/// Words of one box's compact read-back: M as bytes, then I_O and I_C as bits (`shaders/pack.wgsl`).
fn packed_words(n: u32) -> u32 {
    n.div_ceil(4) + 2 * n.div_ceil(32)
}

/// The depth planes of a batch's frames (mm, row-major, frame width) and the restoration options,
/// for the restoration chained after the segmentation.
pub(crate) struct ChainedRestore<'a> {
    pub depths: &'a [&'a [f32]],
    pub widths: &'a [u32],
    pub opts: &'a RestoreOptions,
}

/// The segmentation and the chained restoration of a batch: per box its segmentation, its restored
/// depth and its depth crop (mm); and the wall time (ms) of the restoration's own submission and
/// host work (its prep and neighbour search share the segmentation's submission).
pub(crate) type Chained = (Vec<BoxSegmentation>, Vec<RestoredBox>, Vec<Vec<f32>>, f64);

/// Runs the chain on the GPU, splitting the batch where it would exceed the device's buffer limits.
pub fn segment_gpu(
    ctx: &GpuContext,
    frames: &[RgbRef],
    plan: &[PlannedBox],
    params: &SegmentParams,
) -> Result<Vec<BoxSegmentation>> {
    Ok(run_chunks(ctx, frames, plan, params, None)?.0)
}

/// [`segment_gpu`] with the restoration of every box chained on the device: three submissions per
/// chunk in all (see [`crate::restore::chain_gpu`]).
pub(crate) fn segment_restore_gpu(
    ctx: &GpuContext,
    frames: &[RgbRef],
    plan: &[PlannedBox],
    params: &SegmentParams,
    restore: &ChainedRestore,
) -> Result<Chained> {
    run_chunks(ctx, frames, plan, params, Some(restore))
}

fn run_chunks(
    ctx: &GpuContext,
    frames: &[RgbRef],
    plan: &[PlannedBox],
    params: &SegmentParams,
    restore: Option<&ChainedRestore>,
) -> Result<Chained> {
    let _guard = ctx.exclusive();
    let device_px = match restore {
        Some(r) => chain_gpu::max_pixels(ctx, r.opts.k),
        None => (ctx.max_binding_bytes() / 4).min(u32::MAX as u64 / 2),
    };
    let max_px = params.gpu_max_pixels.map_or(device_px, |p| p.clamp(1, device_px));
    let mut out: Chained = (Vec::with_capacity(plan.len()), Vec::new(), Vec::new(), 0.0);
    let size = |i: usize| (plan[i].crop.w as u64 * plan[i].crop.h as u64, plan[i].crop.h as u64);
    for r in crate::gpu::chunks_by_pixels(plan.len(), size, max_px)? {
        let (segs, restored, crops, ms) = segment_chunk(ctx, frames, &plan[r], params, restore)?;
        out.0.extend(segs);
        out.1.extend(restored);
        out.2.extend(crops);
        out.3 += ms;
    }
    Ok(out)
}

struct Dispatch {
    kernel: Arc<Kernel>,
    buffers: Vec<wgpu::Buffer>,
    pass: Pass,
    groups: u32,
    /// Buffers zeroed (whole bytes given) before this dispatch.
    clear_before: Vec<(wgpu::Buffer, u64)>,
}

fn encode(ctx: &GpuContext, key: &str, list: &[Dispatch]) -> Result<wgpu::CommandEncoder> {
    let mut uniforms = vec![0u8; list.len().max(1) * UNIFORM_STRIDE as usize];
    for (k, d) in list.iter().enumerate() {
        let o = k * UNIFORM_STRIDE as usize;
        uniforms[o..o + std::mem::size_of::<Pass>()].copy_from_slice(bytemuck::bytes_of(&d.pass));
    }
    let ubuf = ctx.buffer(key, uniforms.len() as u64, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST)?;
    ctx.write(&ubuf, 0, &uniforms);
    let mut enc = ctx.encoder();
    ctx.scoped(|| {
        for (k, d) in list.iter().enumerate() {
            for (b, n) in &d.clear_before {
                enc.clear_buffer(b, 0, Some(*n));
            }
            let mut res = vec![wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &ubuf,
                offset: k as u64 * UNIFORM_STRIDE,
                size: wgpu::BufferSize::new(std::mem::size_of::<Pass>() as u64),
            })];
            res.extend(d.buffers.iter().map(|b| b.as_entire_binding()));
            let bind = ctx.bind(&d.kernel, &res);
            ctx.dispatch(&mut enc, &d.kernel, &bind, d.groups);
        }
    })?;
    Ok(enc)
}

use BindKind::{ReadOnly as R, Storage as W, Uniform as U};

/// The `@group(0)` layout of each segmentation shader, as the shader declares its bindings (every
/// entry point of a shader shares it); checked against the shaders by the layout test.
pub(crate) const LAYOUTS: &[(&str, &[BindKind])] = &[
    ("crcb", &[U, R, W]),
    ("histogram", &[U, U, U, R, W]),
    ("threshold", &[U, U, U, R, W]),
    ("morphology", &[U, U, U, R, W, R, W, U, R]),
    ("components", &[U, U, U, R, W]),
    ("hole_fill", &[U, U, U, R, W, R, W]),
    ("region", &[U, U, U, R, W, R, W, W]),
    ("convex_hull", &[U, U, U, R, W, W, W, W]),
    ("pack", &[U, U, U, R, W]),
];

/// Every kernel of the segmentation chain as (shader, entry point): what [`warm_up`] builds (the
/// layout test holds it to the shaders' entry points).
pub(crate) const KERNELS: &[(&str, &str)] = &[
    ("crcb", "crcb"),
    ("histogram", "histogram"),
    ("threshold", "threshold"),
    ("morphology", "pack_bits"),
    ("morphology", "apply_bits"),
    ("morphology", "unpack_bits"),
    ("components", "uf_rows"),
    ("components", "uf_merge"),
    ("components", "uf_compress"),
    ("hole_fill", "mark_border"),
    ("hole_fill", "fill"),
    ("region", "count_area"),
    ("region", "box_max"),
    ("region", "box_best"),
    ("region", "select_region"),
    ("convex_hull", "row_extremes"),
    ("convex_hull", "hull_chain"),
    ("convex_hull", "hull_rows"),
    ("convex_hull", "hull_mask"),
    ("pack", "pack"),
];

/// Builds every pipeline of the segmentation chain, each with the uniform of an empty batch with
/// `params` (see [`GpuContext::prime`]).
pub(crate) fn kernels(ctx: &GpuContext, params: &SegmentParams) -> Result<Vec<(Arc<Kernel>, Vec<u8>)>> {
    let pass =
        Pass { n_steps: params.morphology.len().max(1) as u32, keep_all: params.keep_all as u32, ..Default::default() };
    KERNELS
        .iter()
        .map(|(shader, entry)| Ok((kernel(ctx, shader, entry)?, bytemuck::bytes_of(&pass).to_vec())))
        .collect()
}

fn kernel(ctx: &GpuContext, shader: &str, entry: &str) -> Result<Arc<Kernel>> {
    let layout = LAYOUTS
        .iter()
        .find(|(s, _)| *s == shader)
        .map(|(_, l)| *l)
        .ok_or_else(|| Error::Gpu(format!("no bind-group layout for shader {shader}")))?;
    ctx.kernel(shader, entry, layout, &[])
}

/// One chunk of the batch (it fits the device's limits): pack and upload, submission 1 (Cr-Cb map
/// and histograms), Otsu on the host, submission 2 (the mask chain, then the restoration's prep and
/// neighbour search when chained), read back and unpack, then the restoration's submission 3.
fn segment_chunk(
    ctx: &GpuContext,
    frames: &[RgbRef],
    plan: &[PlannedBox],
    params: &SegmentParams,
    restore: Option<&ChainedRestore>,
) -> Result<Chained> {
    if plan.is_empty() {
        return Ok(Default::default());
    }
    let mut l = layout(plan, params)?;
    let input = Input::upload(ctx, &l, &pack_crops(frames, plan, l.n_pixels as usize), params)?;
    let ts = thresholds(ctx, &input, &mut l)?;
    let mut chain = Chain::new(ctx, &l, input)?;
    chain.threshold()?;
    chain.morphology(params)?;
    if params.fill_holes {
        chain.fill_holes()?;
    }
    if !params.keep_all {
        chain.main_region()?;
    }
    chain.hull()?;
    let Some(r) = restore else {
        let reads = chain.run()?;
        return Ok((unpack(plan, &l, &ts, &reads)?, Vec::new(), Vec::new(), 0.0));
    };
    let crops: Vec<Vec<f32>> = plan.iter().map(|p| crop_plane(r.depths[p.frame], r.widths[p.frame], &p.crop)).collect();
    let depth: Vec<f32> = crops.concat();
    let mut enc = encode(ctx, "seg.uniform2", &chain.list)?;
    let dev = chain_gpu::DeviceBoxes {
        boxes: &chain.boxes,
        tile_box: &chain.input.tiles,
        m: &chain.input.m,
        infos: &l.infos,
        n_pixels: l.n_pixels,
        n_tiles: l.tile_box.len() as u32,
        max_list_bytes: ctx.max_binding_bytes(),
    };
    let pending = chain_gpu::record(ctx, &mut enc, &dev, &depth, r.opts)?;
    let mut reads = chain.reads();
    reads.extend(pending.reads(plan.len()));
    let read = ctx.submit_and_read(enc, &reads)?;
    let segs = unpack(plan, &l, &ts, &read[..3])?;
    let t = std::time::Instant::now();
    let host: Vec<BoxDepth> = segs.iter().zip(&crops).map(|(b, d)| BoxDepth::from_segmentation(b, d)).collect();
    let (restored, _) = pending.finish(ctx, &dev, &read[3], &read[4], &host, r.opts)?;
    Ok((segs, restored, crops, t.elapsed().as_secs_f64() * 1e3))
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

/// What submission 1 needs on the device, and the uniform every dispatch starts from.
struct Input {
    base: Pass,
    px_bytes: u64,
    rgb: wgpu::Buffer,
    tiles: wgpu::Buffer,
    row_tiles: wgpu::Buffer,
    word_tiles: wgpu::Buffer,
    /// M, then (after the hull) M | I_O << 8 | I_C << 9.
    m: wgpu::Buffer,
}

impl Input {
    fn upload(ctx: &GpuContext, l: &Layout, rgb: &[u32], params: &SegmentParams) -> Result<Self> {
        Ok(Input {
            base: Pass {
                n_pixels: l.n_pixels,
                n_tiles: l.tile_box.len() as u32,
                n_steps: params.morphology.len().max(1) as u32,
                n_boxes: l.infos.len() as u32,
                keep_all: params.keep_all as u32,
                ..Default::default()
            },
            px_bytes: l.n_pixels as u64 * 4,
            rgb: ctx.storage_with("seg.rgb", rgb)?,
            tiles: ctx.uniform_table("seg.tile_box", bytemuck::cast_slice(&l.tile_box))?,
            row_tiles: ctx.uniform_table("seg.row_tile_box", bytemuck::cast_slice(&l.row_tile_box))?,
            word_tiles: ctx.uniform_table("seg.word_tile_box", bytemuck::cast_slice(&l.word_tile_box))?,
            m: ctx.storage("seg.m", l.n_pixels as u64 * 4)?,
        })
    }
}

/// Submission 1: the Cr-Cb map M and each box's histogram of it; then each box's Otsu threshold
/// on the host, stored in `l.infos[..].t` (the mask chain reads it there).
fn thresholds(ctx: &GpuContext, input: &Input, l: &mut Layout) -> Result<Vec<u8>> {
    let nb = l.infos.len();
    let hist_bytes = nb as u64 * 256 * 4;
    let b_boxes = ctx.uniform_table("seg.boxes", bytemuck::cast_slice(&l.infos))?;
    let b_hist = ctx.storage("seg.hist", hist_bytes)?;
    let list = vec![
        Dispatch {
            kernel: kernel(ctx, "crcb", "crcb")?,
            buffers: vec![input.rgb.clone(), input.m.clone()],
            pass: input.base,
            groups: l.n_pixels.div_ceil(256),
            clear_before: vec![],
        },
        Dispatch {
            kernel: kernel(ctx, "histogram", "histogram")?,
            buffers: vec![b_boxes, input.tiles.clone(), input.m.clone(), b_hist.clone()],
            pass: input.base,
            groups: input.base.n_tiles,
            clear_before: vec![(b_hist.clone(), hist_bytes)],
        },
    ];
    let enc = encode(ctx, "seg.uniform1", &list)?;
    let read = ctx.submit_and_read(enc, &[(&b_hist, hist_bytes)])?.remove(0);
    let hists: &[u32] = bytemuck::cast_slice(&read);
    let mut ts = Vec::with_capacity(nb);
    for (bi, info) in l.infos.iter_mut().enumerate() {
        let mut h = [0u32; 256];
        h.copy_from_slice(&hists[bi * 256..bi * 256 + 256]);
        let t = otsu::otsu_threshold(&h);
        info.t = t as u32;
        ts.push(t);
    }
    Ok(ts)
}

/// Submission 2 being recorded: threshold, morphology, hole fill, main region and hull, each a
/// phase that appends its dispatches. The mask moves between `cur` and `other`: each phase reads
/// `cur` and leaves its result there.
struct Chain<'a> {
    ctx: &'a GpuContext,
    l: &'a Layout,
    input: Input,
    boxes: wgpu::Buffer,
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
    list: Vec<Dispatch>,
}

impl<'a> Chain<'a> {
    fn new(ctx: &'a GpuContext, l: &'a Layout, input: Input) -> Result<Self> {
        let px = input.px_bytes;
        Ok(Chain {
            ctx,
            l,
            boxes: ctx.uniform_table("seg.boxes", bytemuck::cast_slice(&l.infos))?,
            cur: ctx.storage("seg.mask_a", px)?,
            other: ctx.storage("seg.mask_b", px)?,
            runs: ctx.storage("seg.runs", px)?,
            parent: ctx.storage("seg.parent", px)?,
            hull: ctx.storage("seg.hull", l.hull_slots as u64 * 8)?,
            hull_count: ctx.storage("seg.hull_count", l.infos.len() as u64 * 4)?,
            out: ctx.storage("seg.out", (l.out_words as u64 * 4).max(4))?,
            input,
            list: Vec::new(),
        })
    }

    /// Appends a dispatch of `shader`'s `entry` over the pixel tiles (`rows`: the row tiles) with
    /// `buffers` after the boxes and the tile map.
    fn push(&mut self, shader: &str, entry: &str, rows: bool, pass: Pass, buffers: &[&wgpu::Buffer]) -> Result<()> {
        let tiles = if rows { Tiles::Rows } else { Tiles::Pixels };
        self.push_over(shader, entry, tiles, pass, buffers, None)
    }

    /// [`push`](Self::push) over `over`'s tiles, with `clear` (a buffer and its bytes) zeroed first.
    fn push_over(
        &mut self,
        shader: &str,
        entry: &str,
        over: Tiles,
        pass: Pass,
        buffers: &[&wgpu::Buffer],
        clear: Option<(&wgpu::Buffer, u64)>,
    ) -> Result<()> {
        let (tiles, n_tiles) = match over {
            Tiles::Pixels => (&self.input.tiles, self.l.tile_box.len() as u32),
            Tiles::Rows => (&self.input.row_tiles, self.l.row_tile_box.len() as u32),
            Tiles::Words => (&self.input.word_tiles, self.l.word_tile_box.len() as u32),
        };
        let mut all = vec![self.boxes.clone(), tiles.clone()];
        all.extend(buffers.iter().map(|b| (*b).clone()));
        self.list.push(Dispatch {
            kernel: kernel(self.ctx, shader, entry)?,
            buffers: all,
            pass: Pass { n_tiles, ..pass },
            groups: n_tiles,
            clear_before: clear.map(|(b, n)| vec![(b.clone(), n)]).unwrap_or_default(),
        });
        Ok(())
    }

    fn swap(&mut self) {
        std::mem::swap(&mut self.cur, &mut self.other);
    }

    /// M > t per box into `cur`.
    fn threshold(&mut self) -> Result<()> {
        let (m, cur) = (self.input.m.clone(), self.cur.clone());
        self.push("threshold", "threshold", false, self.input.base, &[&m, &cur])
    }

    /// Every elementary erosion or dilation of every step, on bit rows: `cur` packed 32 pixels a
    /// word, each pass from one bit plane into the other, then unpacked into `cur`.
    fn morphology(&mut self, params: &SegmentParams) -> Result<()> {
        let elems = self.ctx.uniform_table("seg.elems", bytemuck::cast_slice(&self.l.elems))?;
        let eidx = self.ctx.storage_with("seg.elem_index", &self.l.elem_index)?;
        let wb = (self.l.n_words.max(1) as u64) * 4;
        let (mut bits_in, mut bits_out) = (self.ctx.storage("seg.bits_a", wb)?, self.ctx.storage("seg.bits_b", wb)?);
        let (cur, other) = (self.cur.clone(), self.other.clone());
        let base = self.input.base;
        self.push_over(
            "morphology",
            "pack_bits",
            Tiles::Words,
            base,
            &[&cur, &other, &bits_in, &bits_out, &elems, &eidx],
            None,
        )?;
        std::mem::swap(&mut bits_in, &mut bits_out);
        for (s, step) in params.morphology.iter().enumerate() {
            for dilate in super::morphology::morph_passes(step.op, step.iterations) {
                let pass = Pass { step: s as u32, mode: dilate as u32, ..base };
                let bufs = [&cur, &other, &bits_in, &bits_out, &elems, &eidx];
                self.push_over("morphology", "apply_bits", Tiles::Words, pass, &bufs, None)?;
                std::mem::swap(&mut bits_in, &mut bits_out);
            }
        }
        let bufs = [&cur, &other, &bits_in, &bits_out, &elems, &eidx];
        self.push("morphology", "unpack_bits", false, base, &bufs)?;
        self.swap();
        Ok(())
    }

    /// Labels the pixels of `cur` equal to `value` (`conn`-connected) into `parent`.
    fn union_find(&mut self, value: u32, conn: u32) -> Result<()> {
        let pass = Pass { value, mode: conn, ..self.input.base };
        let (cur, parent) = (self.cur.clone(), self.parent.clone());
        for (entry, rows) in [("uf_rows", true), ("uf_merge", false), ("uf_compress", false)] {
            self.push("components", entry, rows, pass, &[&cur, &parent])?;
        }
        Ok(())
    }

    /// Background components that do not touch the crop border become foreground.
    fn fill_holes(&mut self) -> Result<()> {
        self.union_find(0, 4)?;
        let flag = self.ctx.storage("seg.flag", self.input.px_bytes)?;
        let (cur, other, parent) = (self.cur.clone(), self.other.clone(), self.parent.clone());
        let bufs = [&cur, &other, &parent, &flag];
        let base = self.input.base;
        self.push_over("hole_fill", "mark_border", Tiles::Pixels, base, &bufs, Some((&flag, self.input.px_bytes)))?;
        self.push("hole_fill", "fill", false, base, &bufs)?;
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
        let base = self.input.base;
        self.push_over("region", "count_area", Tiles::Pixels, base, &bufs, Some((&runs, self.input.px_bytes)))?;
        for entry in ["box_max", "box_best", "select_region"] {
            self.push("region", entry, false, base, &bufs)?;
        }
        self.swap();
        Ok(())
    }

    /// The hull of `cur` (row extremes, monotone chain per box, rows inside the hull) and the
    /// packed output M | I_O << 8 | I_C << 9 in `m`.
    fn hull(&mut self) -> Result<()> {
        let ext = self.ctx.storage("seg.extremes", self.l.n_rows as u64 * 8)?;
        let (region, hull, count, m) =
            (self.cur.clone(), self.hull.clone(), self.hull_count.clone(), self.input.m.clone());
        let bufs = [&region, &ext, &hull, &count, &m];
        let base = self.input.base;
        self.push("convex_hull", "row_extremes", true, base, &bufs)?;
        self.push("convex_hull", "hull_chain", false, base, &bufs)?;
        // One thread per box, not per tile.
        if let Some(d) = self.list.last_mut() {
            d.groups = self.l.infos.len().div_ceil(64) as u32;
        }
        self.push("convex_hull", "hull_rows", true, base, &bufs)?;
        self.push("convex_hull", "hull_mask", false, base, &bufs)?;
        let (m, out) = (self.input.m.clone(), self.out.clone());
        self.push("pack", "pack", false, base, &[&m, &out])
    }

    /// Submits the recorded chain and reads back the compact masks, the hull vertices and counts.
    fn run(self) -> Result<Vec<Vec<u8>>> {
        let enc = encode(self.ctx, "seg.uniform2", &self.list)?;
        self.ctx.submit_and_read(enc, &self.reads())
    }

    /// What [`Chain::run`] reads back: the compact masks, the hull vertices and their counts.
    fn reads(&self) -> Vec<(&wgpu::Buffer, u64)> {
        let nb = self.l.infos.len() as u64;
        vec![
            (&self.out, self.l.out_words as u64 * 4),
            (&self.hull, self.l.hull_slots as u64 * 8),
            (&self.hull_count, nb * 4),
        ]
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
    use super::{BoxInfo, LAYOUTS, Pass};
    use crate::gpu::reflect::{assert_layout, assert_struct, assert_written, offsets};
    use std::mem::{offset_of, size_of};

    /// `Pass` and `BoxInfo` as Rust lays them out match the prelude's structs in every shader that
    /// includes it, and each shader's bindings match its layout table.
    #[test]
    fn shared_structs_and_layouts_match_the_shaders() {
        let pad = offset_of!(Pass, pad);
        let pass = [
            &offsets!(Pass; n_pixels, n_tiles, step, mode, n_steps, value, n_boxes, keep_all, tile_base, slot_base)[..],
            &[("pad0", pad), ("pad1", pad + 4)][..],
        ]
        .concat();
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
            assert_struct(shader, "Pass", size_of::<Pass>(), &pass);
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
                super::KERNELS.iter().filter(|(s, _)| s == shader).map(|(_, e)| e.to_string()).collect();
            have.sort();
            assert_eq!(have, want, "{shader}: the warm-up's kernels (left), the shader's entry points (right)");
        }
    }

    /// The layout test fails on a mismatch (a shader with a field the Rust struct lacks).
    #[test]
    #[should_panic(expected = "members and offsets of Pass")]
    fn a_missing_field_fails_the_check() {
        assert_struct("threshold", "Pass", size_of::<Pass>(), &[("n_pixels", 0)]);
    }
}
