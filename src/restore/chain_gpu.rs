//! The restoration on the device: the boxes' masks (I_O, I_C) and depth are in the packed layout
//! of the segmentation (`BoxInfo`, 256-pixel tiles), and stay there. One submission runs the prep
//! (`shaders/restore_prep.wgsl`: median, I_V and the outlier band, points and targets, the
//! variogram's lag bins) and the neighbour search (`shaders/knn.wgsl`); the host reads back only
//! each box's summary and bins and fits the variogram; a second submission kriges every target
//! (`shaders/krige_chain.wgsl`) and reads back one estimate, variance and flags byte per target.
//!
//! This module only records the restoration's dispatches (into a [`Recorder`]) and does the host's
//! work between them: [`crate::gpu::chain`] records [`record`] after the segmentation's stages,
//! so that a pipeline batch takes three submissions in all; [`restore_batch_gpu`] uploads host
//! masks and runs the same stages alone.

use super::knn_gpu::{self, KnnBuffers, KnnDispatch, ListWindow, list_windows};
use super::kriging::{self, ESTIMATED, NO_NEIGHBOURS};
use super::prep_gpu::{self, LagBin, MAX_LAGS, PrepBuffers, PrepOutputs, PrepParams, PrepSummary};
use super::variogram::{ModelKind, Variogram};
use super::{BoxDepth, Method, RestoreOptions, RestoredBox, VariogramChoice, finish_classified, prepare_with_median};
use crate::error::{Error, Result};
use crate::gpu::batch::{Bound, BoxInfo, Layout, Recorder, Span, Tables};
use crate::gpu::shaders::kernels;
use crate::gpu::{BindKind, GpuContext};

use bytemuck::{Pod, Zeroable};

/// Largest k the GPU path supports (the kernels' per-target lists).
pub const GPU_MAX_K: usize = super::knn_gpu::KNN_GPU_MAX_K;

/// Flag set by the kriging kernel on a target the device leaves to the host, which re-solves it in
/// f64 as the CPU path does: its reduced system has a pivot that is not positive or under 1e-4 of
/// the largest (see `shaders/common/krige_solve.wgsl`).
pub const F64_CHECK: u8 = 64;

/// The straight-line solve for `k`, generated (the embedded source carries it for the default k).
mod solve_gen {
    #![allow(dead_code)]
    include!("../../shaders/common/krige_gen.rs");
}

/// `krige_chain`'s source with the solve generated for `k`.
fn krige_source(k: usize) -> Result<String> {
    let src = crate::gpu::shaders::source("krige_chain").ok_or_else(|| Error::Gpu("no krige_chain shader".into()))?;
    let (Some(a), Some(b)) = (src.find(solve_gen::KRIGE_GEN_BEGIN), src.find(solve_gen::KRIGE_GEN_END)) else {
        return Err(Error::Gpu("krige_chain: no generated solve block".into()));
    };
    let end = b + solve_gen::KRIGE_GEN_END.len();
    Ok(format!("{}{}{}", &src[..a], solve_gen::krige_solve_wgsl(k), &src[end..]))
}

/// The kriging kernel for `k` neighbours and variogram model `model` (its `gpu_id`).
fn krige_kernel(ctx: &GpuContext, k: usize, model: u32) -> Result<std::sync::Arc<crate::gpu::Kernel>> {
    let name = format!("krige_chain_k{k}");
    ctx.kernel_from(
        &name,
        || krige_source(k),
        kernels::krige_chain::KRIGE_CHAIN.entry,
        LAYOUT,
        &[("MODEL", model as f64)],
    )
}

/// The variogram models a box restored with `opts` can get: the choice's, and the linear fallback
/// of a fit that finds too little to fit.
fn models_of(opts: &RestoreOptions) -> Vec<ModelKind> {
    let mut v = match &opts.variogram {
        VariogramChoice::Fixed(v) => return vec![v.kind()],
        VariogramChoice::Fit(k) => vec![*k],
        VariogramChoice::Best(kinds) => kinds.clone(),
    };
    v.push(Variogram::fallback().kind());
    v.sort_by_key(|m| m.gpu_id());
    v.dedup();
    v
}

/// Builds every pipeline the restoration chain runs with `opts` (the prep, the neighbour search,
/// and the kriging for `opts.k` and each variogram model it can meet), each with the uniform its
/// dispatches will have, on a batch with nothing to do (see [`GpuContext::prime`]). None for options the chain
/// does not run (they fail where they are used).
pub(crate) fn kernels(
    ctx: &GpuContext,
    opts: &RestoreOptions,
) -> Result<Vec<(std::sync::Arc<crate::gpu::Kernel>, Vec<u8>)>> {
    if check(opts).is_err() {
        return Ok(Vec::new());
    }
    // One box of no pixels: lavapipe builds the prep for an empty batch as a variant of its own.
    let prep = PrepParams::new(1, opts)?;
    let knn = knn_gpu::KnnPass {
        k: opts.k as u32,
        r2_floor: knn_gpu::radius_step(opts.radius_px),
        n_offsets: knn_gpu::offset_table().1,
        ..Default::default()
    };
    let krige = KrigePass { k: opts.k as u32, ..Default::default() };
    let mut v = vec![
        (prep_gpu::kernel(ctx)?, bytemuck::bytes_of(&prep).to_vec()),
        (knn_gpu::kernel(ctx)?, bytemuck::bytes_of(&knn).to_vec()),
    ];
    for m in models_of(opts) {
        v.push((krige_kernel(ctx, opts.k, m.gpu_id())?, bytemuck::bytes_of(&krige).to_vec()));
    }
    Ok(v)
}

/// A box's variogram as the kriging kernel reads it (`BoxVariogram` of the `krige_solve` prelude).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct BoxVariogram {
    model: u32,
    /// The box's first target in the batch's compact output.
    pub out_base: u32,
    /// The box's first target tile (256 targets a tile) of the kriging dispatch.
    pub tile_start: u32,
    /// The box's targets.
    pub n_targets: u32,
    p: [f32; 4],
}

impl BoxVariogram {
    /// Model id, PyKrige-ordered parameters and the normaliser s (mm²) of `v`.
    /// (`tile_start` is set by the layout of the kriging's tiles.)
    pub(crate) fn new(v: &super::variogram::Variogram, out_base: u32, n_targets: u32) -> Self {
        let mut p = [0.0f32; 4];
        for (d, s) in p.iter_mut().zip(&v.params()) {
            *d = *s as f32;
        }
        p[3] = v.normaliser() as f32;
        BoxVariogram { model: v.kind().gpu_id(), out_base, tile_start: 0, n_targets, p }
    }
}

/// The uniform of `shaders/krige_chain.wgsl` (`KrigePass`): one window of lists and one model.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub(crate) struct KrigePass {
    /// The batch, and the dispatch's target tiles.
    pub span: Span,
    /// Neighbours a target (the solve is generated for it).
    pub k: u32,
    /// The window's first list element: where its binding of the lists starts.
    pub slot_base: u32,
    pub pad: [u32; 2],
}

/// The `@group(0)` layout of `shaders/krige_chain.wgsl`: the `KrigePass` uniform, boxes and the box of
/// each target tile (uniform tables), targets, points, neighbours, n_found and the variograms (read only), the
/// estimates and their flags.
pub(crate) const LAYOUT: &[BindKind] = kernels::krige_chain::LAYOUT;

/// One kriging dispatch: the target tiles `tiles` of one window of lists, whose boxes all have
/// variogram model `model`.
struct KrigeDispatch {
    window: usize,
    model: u32,
    tiles: std::ops::Range<u32>,
}

/// Lays out the kriging's target tiles (256 targets of one box each), ordered by window, then model,
/// then box: sets each box's `tile_start` and returns the box of each tile and the dispatches.
fn target_tiles(windows: &[ListWindow], infos: &[BoxInfo], vgs: &mut [BoxVariogram]) -> (Vec<u32>, Vec<KrigeDispatch>) {
    let (mut tiles, mut out) = (Vec::new(), Vec::new());
    for (wi, w) in windows.iter().enumerate() {
        let in_window: Vec<usize> =
            (0..vgs.len()).filter(|&b| (w.first_tile..w.end_tile).contains(&infos[b].tile_start)).collect();
        let mut models: Vec<u32> = in_window.iter().map(|&b| vgs[b].model).collect();
        models.sort_unstable();
        models.dedup();
        for model in models {
            let first = tiles.len() as u32;
            for &b in &in_window {
                if vgs[b].model != model {
                    continue;
                }
                vgs[b].tile_start = tiles.len() as u32;
                tiles.resize(tiles.len() + vgs[b].n_targets.div_ceil(256) as usize, b as u32);
            }
            if tiles.len() as u32 > first {
                out.push(KrigeDispatch { window: wi, model, tiles: first..tiles.len() as u32 });
            }
        }
    }
    (tiles, out)
}

/// The most packed pixels one chunk of the chain may hold on `ctx` with neighbour lists of `k`:
/// the points (16 bytes a pixel) must fit one binding and the lists (4k bytes a pixel) one buffer.
/// The lists are bound a window at a time (see [`knn_gpu::list_windows`]).
pub(crate) fn max_pixels(ctx: &GpuContext, k: usize) -> u64 {
    let binding = ctx.limits().max_storage_buffer_binding_size;
    let buffer = ctx.limits().max_buffer_size;
    (binding.min(buffer) / 16).min(buffer / (4 * k as u64).max(1)).min(u32::MAX as u64 / 2)
}

/// A batch's boxes on the device, in the packed layout.
pub(crate) struct DeviceBoxes<'a> {
    /// `BoxInfo` per box.
    pub boxes: &'a wgpu::Buffer,
    /// Box of each 256-pixel tile.
    pub tile_box: &'a wgpu::Buffer,
    /// Per packed pixel, bit 8 = I_O and bit 9 = I_C.
    pub m: &'a wgpu::Buffer,
    /// The boxes, as uploaded.
    pub infos: &'a [BoxInfo],
    /// Packed pixels and tiles.
    pub n_pixels: u32,
    pub n_tiles: u32,
    /// The largest binding of neighbour lists (bytes): the device's limit, lower in tests.
    pub max_list_bytes: u64,
}

/// What the first submission leaves on the device for the second.
pub(crate) struct Pending {
    prep: PrepOutputs,
    neighbours: wgpu::Buffer,
    n_found: wgpu::Buffer,
    k: usize,
    windows: Vec<ListWindow>,
}

/// Checks that the chain runs these options (kriging, k ≤ [`GPU_MAX_K`], at most [`MAX_LAGS`] bins).
pub(crate) fn check(opts: &RestoreOptions) -> Result<()> {
    if opts.method != Method::Kriging {
        return Err(Error::invalid("the GPU path runs kriging only"));
    }
    if opts.k == 0 || opts.k > GPU_MAX_K {
        return Err(Error::invalid(format!("the GPU path supports k in 1..={GPU_MAX_K}, got {}", opts.k)));
    }
    PrepParams::new(1, opts).map(|_| ())
}

/// Uploads the packed depth (mm) and records the prep and the neighbour search into `rec`. The
/// caller holds [`GpuContext::exclusive`] from here to [`Pending::finish`], submits `rec` and reads
/// [`Pending::reads`] with it.
pub(crate) fn record(
    ctx: &GpuContext,
    rec: &mut Recorder,
    dev: &DeviceBoxes,
    depth: &[f32],
    opts: &RestoreOptions,
) -> Result<Pending> {
    check(opts)?;
    let nb = dev.infos.len() as u32;
    let px = dev.n_pixels as u64;
    if depth.len() as u64 != px {
        return Err(Error::size_mismatch("packed depth values", px, depth.len()));
    }
    let params = PrepParams::new(nb, opts)?;
    let b_depth = ctx.storage_with("chain.depth", if depth.is_empty() { &[0.0f32][..] } else { depth })?;
    let prep = PrepOutputs::new(ctx, px.max(1), nb.max(1) as u64)?;
    let bufs = PrepBuffers {
        n_pixels: px,
        boxes: dev.boxes,
        m: dev.m,
        depth: &b_depth,
        map: &prep.map,
        points: &prep.points,
        targets: &prep.targets,
        summary: &prep.summary,
        bins: &prep.bins,
    };
    prep_gpu::record(ctx, rec, &params, &bufs)?;
    let k = opts.k;
    let neighbours = ctx.storage("chain.neighbours", (px * k as u64 * 4).max(4))?;
    let n_found = ctx.storage("chain.n_found", (px * 4).max(4))?;
    let kb = KnnBuffers {
        boxes: dev.boxes,
        tile_box: dev.tile_box,
        summary: &prep.summary,
        map: &prep.map,
        targets: &prep.targets,
        neighbours: &neighbours,
        n_found: &n_found,
    };
    let windows = list_windows(dev.infos, dev.n_tiles, k, dev.max_list_bytes, ctx.storage_offset_alignment())?;
    let d = KnnDispatch { n_pixels: dev.n_pixels, n_boxes: nb, k, radius_px: opts.radius_px, windows: &windows };
    knn_gpu::record_knn(ctx, rec, &kb, &d)?;
    Ok(Pending { prep, neighbours, n_found, k, windows })
}

impl Pending {
    /// The buffers the first submission reads back: the summaries (64 bytes a box) and the lag
    /// bins (1 KiB a box).
    pub fn reads(&self, n_boxes: usize) -> [(&wgpu::Buffer, u64); 2] {
        let nb = n_boxes.max(1) as u64;
        [(&self.prep.summary, nb * 64), (&self.prep.bins, nb * (MAX_LAGS * 16) as u64)]
    }

    /// From the read-back summaries and bins: each box's variogram, fitted on the host, and its
    /// place in the kriging's compact output.
    pub fn fit(&self, dev: &DeviceBoxes, summary: &[u8], bins: &[u8], opts: &RestoreOptions) -> Result<Fitted> {
        let nb = dev.infos.len();
        let summary: Vec<PrepSummary> = bytemuck::pod_collect_to_vec(summary);
        let bins: Vec<LagBin> = bytemuck::pod_collect_to_vec(bins);
        if summary.len() < nb || bins.len() < nb * MAX_LAGS {
            return Err(Error::Gpu("restoration read-back size mismatch".into()));
        }
        let fits: Vec<_> = (0..nb)
            .map(|b| prep_gpu::box_variogram(&summary[b], &bins[b * MAX_LAGS..(b + 1) * MAX_LAGS], opts))
            .collect();
        let mut vgs = Vec::with_capacity(nb);
        let mut total = 0u32;
        for (s, fit) in summary.iter().zip(&fits) {
            vgs.push(BoxVariogram::new(&fit.variogram, total, s.n_targets));
            total = total
                .checked_add(s.n_targets)
                .ok_or_else(|| Error::Gpu("more than 2^32 targets in one batch".into()))?;
        }
        Ok(Fitted { summary, fits, vgs, total, out: None })
    }

    /// Records the kriging of every target (one dispatch per window and variogram model) into `rec`;
    /// nothing when the batch has no target. Read [`Fitted::reads`] with its submission.
    pub fn record_krige(&self, ctx: &GpuContext, rec: &mut Recorder, dev: &DeviceBoxes, f: &mut Fitted) -> Result<()> {
        if f.total == 0 {
            return Ok(());
        }
        let (nb, px) = (f.vgs.len() as u64, dev.n_pixels as u64);
        let mut vgs = f.vgs.clone();
        let (ttiles, dispatches) = target_tiles(&self.windows, dev.infos, &mut vgs);
        let b_vgs = ctx.storage_with("chain.variograms", &vgs)?;
        let b_ttiles = ctx.uniform_table("chain.target_tiles", bytemuck::cast_slice(&ttiles))?;
        let (out_bytes, flag_bytes) = (f.total as u64 * 8, (f.total as u64).div_ceil(4) * 4);
        let b_out = ctx.storage("chain.out", out_bytes)?;
        let b_flags = ctx.storage("chain.out_flags", flag_bytes)?;
        rec.clear(&b_flags, flag_bytes);
        for d in &dispatches {
            let w = &self.windows[d.window];
            let span =
                Span { n_pixels: dev.n_pixels, n_tiles: d.tiles.end, n_boxes: nb as u32, tile_base: d.tiles.start };
            let pass = KrigePass { span, k: self.k as u32, slot_base: w.elem_base as u32, pad: [0; 2] };
            let bindings = vec![
                Bound::first(dev.boxes, crate::gpu::TABLE_BYTES),
                Bound::first(&b_ttiles, crate::gpu::TABLE_BYTES),
                Bound::first(&self.prep.targets, px * 4),
                Bound::first(&self.prep.points, px * 16),
                Bound::Range(self.neighbours.clone(), w.elem_base * 4, w.elems * 4),
                Bound::first(&self.n_found, px * 4),
                Bound::first(&b_vgs, nb * std::mem::size_of::<BoxVariogram>() as u64),
                Bound::first(&b_out, out_bytes),
                Bound::first(&b_flags, flag_bytes),
            ];
            rec.dispatch(krige_kernel(ctx, self.k, d.model)?, &pass, bindings, d.tiles.end - d.tiles.start);
        }
        f.out = Some(KrigeOut { est: b_out, est_bytes: out_bytes, flags: b_flags, flag_bytes });
        Ok(())
    }

    /// Builds each box's result from the kriging's read-back (`reads`, as [`Fitted::reads`] lists
    /// them; empty for a batch without target) and the host's copy of its masks and depth (`host`,
    /// the same boxes in the same order). Also returns how many targets were re-solved in f64.
    pub fn finish(
        self,
        f: Fitted,
        reads: &[Vec<u8>],
        host: &[BoxDepth],
        opts: &RestoreOptions,
    ) -> Result<(Vec<RestoredBox>, usize)> {
        if host.len() != f.vgs.len() || (f.total > 0 && reads.len() < 2) {
            return Err(Error::Gpu("restoration read-back size mismatch".into()));
        }
        let (est, flags): (Vec<[f32; 2]>, Vec<u8>) = match reads {
            [e, fl, ..] => (bytemuck::pod_collect_to_vec(e), fl[..(f.total as usize).min(fl.len())].to_vec()),
            _ => (Vec::new(), Vec::new()),
        };
        if est.len() < f.total as usize || flags.len() < f.total as usize {
            return Err(Error::Gpu("kriging read-back size mismatch".into()));
        }
        let mut out = Vec::with_capacity(host.len());
        let mut redone = 0usize;
        for (b, ((hb, fit), s)) in host.iter().zip(f.fits).zip(&f.summary).enumerate() {
            let base = f.vgs[b].out_base as usize;
            let nt = s.n_targets as usize;
            let mut e = classify(s, &est[base..base + nt], &flags[base..base + nt]);
            // Targets too ill-conditioned for f32 are re-solved in f64, as the CPU path solves them
            // (only then does the host prepare the box as the CPU path does).
            let redo: Vec<usize> = (0..nt).filter(|&i| flags[base + i] & F64_CHECK != 0).collect();
            if !redo.is_empty() {
                redone += redo.len();
                self.resolve_f64(b, hb, s, &fit.variogram, &redo, &mut e, opts)?;
            }
            let counts = (s.n_points as usize, nt);
            let r = finish_classified(hb, opts, s.median, Some(fit), counts, &e)
                .map_err(|err| Error::Gpu(format!("box {b}: {err}")))?;
            out.push(r);
        }
        if redone > 0 {
            log::debug!("chain_gpu: {redone} of {} targets re-solved in f64", f.total);
        }
        Ok((out, redone))
    }

    /// Re-solves targets `redo` of box `b` in f64 on the host, as the CPU path solves them.
    #[allow(clippy::too_many_arguments)]
    fn resolve_f64(
        &self,
        b: usize,
        hb: &BoxDepth,
        s: &PrepSummary,
        v: &Variogram,
        redo: &[usize],
        e: &mut [(f64, f64, u8)],
        opts: &RestoreOptions,
    ) -> Result<()> {
        let p = prepare_with_median(hb, opts, Some(s.median));
        if p.targets.len() != e.len() {
            return Err(Error::Gpu(format!(
                "box {b}: the device found {} target pixels, the host {}",
                e.len(),
                p.targets.len()
            )));
        }
        let c = p.centre();
        let zc: Vec<f64> = p.data_z.iter().map(|z| z - c).collect();
        let (w2, h2) = (p.width as usize, p.height as usize);
        let g = kriging::GammaTable::new(v, (w2 * w2 + h2 * h2).min(4096));
        let mut ws = kriging::Workspace::default();
        let mut nbr = super::knn::Neighbours::default();
        for &i in redo {
            p.knn_target(p.targets[i], self.k, opts.radius_px, &mut nbr);
            let r = kriging::krige_one(&p.grid, &zc, &nbr, &g, &mut ws);
            e[i] = (r.value + c, r.variance, r.flags);
        }
        Ok(())
    }
}

/// Each target's (estimate mm, variance mm², flags) from the device's centred estimates and flags.
fn classify(s: &PrepSummary, est: &[[f32; 2]], flags: &[u8]) -> Vec<(f64, f64, u8)> {
    let centre = s.centre as f64;
    est.iter()
        .zip(flags)
        .map(|(&[v, var], &f)| {
            if f & NO_NEIGHBOURS != 0 {
                (f64::NAN, f64::NAN, NO_NEIGHBOURS)
            } else {
                (v as f64 + centre, var as f64, (f & 0x3f) | ESTIMATED)
            }
        })
        .collect()
}

/// The kriging's output buffers: per target (centred estimate mm, variance mm²) and flags.
struct KrigeOut {
    est: wgpu::Buffer,
    est_bytes: u64,
    flags: wgpu::Buffer,
    flag_bytes: u64,
}

/// Each box's variogram fitted on the host, between the first submission and the kriging's.
pub(crate) struct Fitted {
    summary: Vec<PrepSummary>,
    fits: Vec<super::variogram::VariogramFit>,
    vgs: Vec<BoxVariogram>,
    /// Targets of the batch.
    total: u32,
    out: Option<KrigeOut>,
}

impl Fitted {
    /// What the kriging's submission reads back: the estimates and the flags (none when the batch
    /// has no target: then there is nothing to submit).
    pub fn reads(&self) -> Vec<(&wgpu::Buffer, u64)> {
        self.out.as_ref().map_or(Vec::new(), |o| vec![(&o.est, o.est_bytes), (&o.flags, o.flag_bytes)])
    }
}

/// The packed layout of host boxes: their `BoxInfo`s and the box of each tile, the masks (bit 8 =
/// I_O, bit 9 = I_C) and the depth.
struct HostPacked {
    layout: Layout,
    m: Vec<u32>,
    depth: Vec<f32>,
}

fn pack_host(boxes: &[BoxDepth]) -> Result<HostPacked> {
    let layout = Layout::new(boxes.iter().map(|b| (b.width, b.height)))?;
    let mut p = HostPacked { m: Vec::with_capacity(layout.n_pixels as usize), depth: Vec::new(), layout };
    for b in boxes {
        let (obs, reg) = (b.observed.as_raw(), b.region.as_raw());
        p.m.extend(obs.iter().zip(reg).map(|(&o, &r)| ((o != 0) as u32) << 8 | ((r != 0) as u32) << 9));
        p.depth.extend_from_slice(b.depth_mm);
    }
    Ok(p)
}

/// Kriges a batch of host boxes on the device: two submissions (prep and neighbours, then the
/// solves), chunked where the device's binding limit requires it.
pub(crate) fn restore_batch_gpu(
    ctx: &GpuContext,
    boxes: &[BoxDepth],
    opts: &RestoreOptions,
) -> Result<Vec<RestoredBox>> {
    let limits = Limits { max_px: max_pixels(ctx, opts.k), max_list_bytes: ctx.max_binding_bytes() };
    restore_batch_gpu_in(ctx, boxes, opts, limits).map(|(out, _)| out)
}

/// How a batch is cut to the device: packed pixels per chunk (one chunk per pair of submissions),
/// bytes of neighbour lists per binding (any number of windows in one submission).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Limits {
    pub max_px: u64,
    pub max_list_bytes: u64,
}

/// [`restore_batch_gpu`] within `limits`; also returns how many targets were re-solved in f64.
pub(crate) fn restore_batch_gpu_in(
    ctx: &GpuContext,
    boxes: &[BoxDepth],
    opts: &RestoreOptions,
    limits: Limits,
) -> Result<(Vec<RestoredBox>, usize)> {
    check(opts)?;
    let (mut out, mut redone) = (Vec::with_capacity(boxes.len()), 0);
    let size = |i: usize| (boxes[i].width as u64 * boxes[i].height as u64, boxes[i].height as u64);
    for r in crate::gpu::chunks_by_pixels(boxes.len(), size, limits.max_px)? {
        let (o, n) = restore_chunk(ctx, &boxes[r], opts, limits.max_list_bytes)?;
        out.extend(o);
        redone += n;
    }
    Ok((out, redone))
}

fn restore_chunk(
    ctx: &GpuContext,
    boxes: &[BoxDepth],
    opts: &RestoreOptions,
    max_list_bytes: u64,
) -> Result<(Vec<RestoredBox>, usize)> {
    let hp = pack_host(boxes)?;
    let l = &hp.layout;
    let _guard = ctx.exclusive();
    let b_boxes = Tables::boxes(ctx, "chain", &l.infos)?;
    let b_tiles = ctx.uniform_table("chain.tile_box", bytemuck::cast_slice(&l.tile_box))?;
    let b_m = ctx.storage_with("chain.m", if hp.m.is_empty() { &[0u32][..] } else { &hp.m })?;
    let dev = DeviceBoxes {
        boxes: &b_boxes,
        tile_box: &b_tiles,
        m: &b_m,
        infos: &l.infos,
        n_pixels: l.n_pixels,
        n_tiles: l.n_tiles(),
        max_list_bytes,
    };
    let mut rec = Recorder::new("chain.uniform1");
    let pending = record(ctx, &mut rec, &dev, &hp.depth, opts)?;
    let read = rec.submit(ctx, &pending.reads(boxes.len()))?;
    let mut fitted = pending.fit(&dev, &read[0], &read[1], opts)?;
    let mut rec = Recorder::new("chain.uniform2");
    pending.record_krige(ctx, &mut rec, &dev, &mut fitted)?;
    let reads = fitted.reads();
    let read = if reads.is_empty() { Vec::new() } else { rec.submit(ctx, &reads)? };
    pending.finish(fitted, &read, boxes, opts)
}

#[cfg(test)]
#[path = "chain_gpu_tests.rs"]
mod tests;

#[cfg(test)]
mod layout_tests {
    use super::{BoxVariogram, KrigePass, LAYOUT, krige_source};
    use crate::gpu::batch::Span;
    use crate::gpu::reflect::{assert_layout, assert_struct, assert_uniform, assert_written, offsets};
    use std::mem::{offset_of, size_of};

    /// The kernel's bindings match the layout table, and `BoxVariogram` and the uniform the shader's
    /// structs (`BoxInfo` is the segmentation's, checked by its layout test).
    #[test]
    fn layout_and_structs_match_the_shader() {
        assert_layout("krige_chain", LAYOUT);
        assert_written("krige_chain");
        let span = offsets!(Span; n_pixels, n_tiles, n_boxes, tile_base);
        assert_struct("krige_chain", "Span", size_of::<Span>(), &span);
        let pad = offset_of!(KrigePass, pad);
        let pass = [&offsets!(KrigePass; span, k, slot_base)[..], &[("pad0", pad), ("pad1", pad + 4)][..]].concat();
        assert_struct("krige_chain", "KrigePass", size_of::<KrigePass>(), &pass);
        assert_uniform("krige_chain", 0, "KrigePass");
        assert_struct(
            "krige_chain",
            "BoxVariogram",
            size_of::<BoxVariogram>(),
            &[
                ("model", offset_of!(BoxVariogram, model)),
                ("out_base", offset_of!(BoxVariogram, out_base)),
                ("tile_start", offset_of!(BoxVariogram, tile_start)),
                ("n_targets", offset_of!(BoxVariogram, n_targets)),
                ("p", offset_of!(BoxVariogram, p)),
            ],
        );
    }

    /// The solve generated for every k the GPU path takes parses and validates, and the embedded
    /// source is the one generated for the default k.
    #[test]
    fn the_generated_solve_validates_for_every_k() {
        for k in 1..=super::GPU_MAX_K {
            let src = krige_source(k).expect("source");
            let m =
                naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("k = {k}: {}", e.emit_to_string(&src)));
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
                .validate(&m)
                .unwrap_or_else(|e| panic!("k = {k}: {}", e.emit_to_string(&src)));
            assert!(src.contains(&format!("const SOLVE_K: u32 = {k}u;")));
        }
        let k = super::solve_gen::KRIGE_GEN_DEFAULT_K;
        assert_eq!(krige_source(k).expect("source"), crate::gpu::shaders::source("krige_chain").expect("embedded"));
    }
}
