//! The restoration's preparation of each box on the GPU (`shaders/restore_prep.wgsl`, one workgroup
//! per box of the packed layout): the median of I_O's valid depth, I_V and I_in, their compaction
//! (`map`, `points`, `targets`, a [`PrepSummary`] per box) and the empirical semivariogram's bins,
//! all as the CPU's [`super::prepare`] and [`variogram::empirical`] compute them: the same median
//! (bit for bit), the same points and targets in the same order, the same pairs (drawn by
//! [`variogram::sample_pair`]) binned by the same exact rule ([`variogram::LagRule`]). Only the bins
//! (1 KiB per box) and the summaries need to come back for the variogram fit on the host.
//!
//! Buffers, all in the segmentation's packed layout (box b's pixels at `offset .. offset + w·h`):
//! `@binding(0)` [`PrepParams`] (uniform), 1 the boxes (`BoxInfo`, the segmentation's record: only
//! offset, width and height are read), 2 `m` (per pixel `M | I_O << 8 | I_C << 9`), 3 `depth` (f32
//! mm), then written: 4 `map` (u32 per pixel: the point rank in I_V, `u32::MAX` when not in I_V),
//! 5 `points` (`[x px, y px, z − centre mm, 0]` at `offset + rank`), 6 `targets` (the local pixel
//! index of target s at `offset + s`), 7 `summary` ([`PrepSummary`] per box), 8 `bins`
//! ([`LagBin`] × [`MAX_LAGS`] per box).

use super::variogram::{self, Empirical, EmpiricalOptions, LagRule};
use super::{RestoreOptions, VariogramChoice};
use crate::error::{Error, Result};
use crate::gpu::batch::{Bound, Recorder};
use crate::gpu::{BindKind, GpuContext};
use bytemuck::{Pod, Zeroable};

/// The `@group(0)` layout of `shaders/restore_prep.wgsl` (see the module docs for the order),
/// generated from the shader's declarations by build.rs.
pub(crate) const LAYOUT: &[BindKind] = crate::gpu::shaders::kernels::restore_prep::LAYOUT;

/// Lag bins per box in the `bins` buffer: the kernel's largest `n_lags`.
pub(crate) const MAX_LAGS: usize = 64;

/// The batch's options as the kernel reads them (`PrepParams` of the shader).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct PrepParams {
    pub n_boxes: u32,
    /// [`order_key`] of `ValidRange::min_mm` / `max_mm`.
    pub valid_min: u32,
    pub valid_max: u32,
    /// Outlier distance (mm), read when `use_outlier` is 1.
    pub outlier_mm: f32,
    pub use_outlier: u32,
    pub n_lags: u32,
    pub max_pairs: u32,
    /// [`variogram::seed32`] of the empirical options' seed.
    pub seed: u32,
    /// 0: half the diagonal of I_V's bounding box; 1: `max_d2` and `lag_t` (a given maximum lag).
    pub lag_mode: u32,
    pub max_d2: u32,
    pub pad: [u32; 2],
    /// `lag_t[b]`: the smallest d² (px²) of bin b (lag mode 1).
    pub lag_t: [u32; MAX_LAGS],
}

impl PrepParams {
    /// The kernel's parameters for `n_boxes` boxes restored with `opts`; errors when `n_lags` is
    /// over [`MAX_LAGS`] or `max_pairs` not below 2³¹.
    pub fn new(n_boxes: u32, opts: &RestoreOptions) -> Result<Self> {
        let e = &opts.empirical;
        let n_lags = e.n_lags.max(1);
        if n_lags > MAX_LAGS {
            return Err(Error::invalid(format!("the GPU prep supports at most {MAX_LAGS} lag bins, got {n_lags}")));
        }
        if e.max_pairs >= 1 << 31 {
            return Err(Error::invalid(format!("the GPU prep samples fewer than 2^31 pairs, got {}", e.max_pairs)));
        }
        let mut p = PrepParams {
            n_boxes,
            valid_min: order_key(opts.valid_range.min_mm),
            valid_max: order_key(opts.valid_range.max_mm),
            outlier_mm: opts.outlier_mm.unwrap_or(0.0),
            use_outlier: opts.outlier_mm.is_some() as u32,
            n_lags: n_lags as u32,
            max_pairs: e.max_pairs as u32,
            seed: variogram::seed32(e.seed),
            lag_mode: 0,
            max_d2: 0,
            pad: [0; 2],
            lag_t: [0; MAX_LAGS],
        };
        // The diagonal does not matter for a given maximum lag.
        if let LagRule::Thresholds { max_d2, t } = LagRule::new(n_lags, e.max_lag_px, 0) {
            p.lag_mode = 1;
            p.max_d2 = max_d2.min(u32::MAX as u64) as u32;
            for (d, s) in p.lag_t.iter_mut().zip(&t) {
                *d = (*s).min(u32::MAX as u64) as u32;
            }
        }
        Ok(p)
    }
}

/// A u32 whose order is that of the f32 values (the kernel's `key`): the sign bit set for positive
/// values, every bit flipped for negative ones.
pub(crate) fn order_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 { !b } else { b ^ 0x8000_0000 }
}

/// One box's summary as the kernel writes it (16 u32).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub(crate) struct PrepSummary {
    /// Points of I_V.
    pub n_points: u32,
    /// Targets (I_C less I_V).
    pub n_targets: u32,
    /// Pixels of I_O.
    pub n_observed: u32,
    /// Pixels of I_C.
    pub n_region: u32,
    /// Pixels of I_O with valid depth (points and outliers).
    pub n_valid: u32,
    /// Valid pixels of I_O outside the outlier band.
    pub n_outlier: u32,
    /// Median of the valid depth of I_O (mm), NaN when none: the CPU's `median`, bit for bit.
    pub median: f32,
    /// Mean of I_V's depth (mm; f32: the median plus the mean deviation from it); 0 when none.
    pub centre: f32,
    /// Bounding box of I_V (px, inclusive); `u32::MAX, u32::MAX, 0, 0` when I_V is empty.
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
    pub pad: [u32; 4],
}

/// One lag bin as the kernel writes it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub(crate) struct LagBin {
    /// Pairs in the bin.
    pub count: u32,
    /// Σ h over them (px, f32).
    pub sum_h: f32,
    /// Σ ½(z_i − z_j)² over them (mm², f32).
    pub sum_g: f32,
    pub pad: u32,
}

/// The buffers of one prep dispatch (module docs: bindings 1 to 8) and the batch's packed pixel
/// count. Each is at least: `boxes` 64 bytes and `summary` 64 bytes per box, `bins` 1 KiB per box,
/// `m`, `depth`, `map`, `targets` 4 bytes and `points` 16 bytes per packed pixel; only that much
/// of each is bound (pooled buffers can be larger than the binding limit).
pub(crate) struct PrepBuffers<'a> {
    pub n_pixels: u64,
    pub boxes: &'a wgpu::Buffer,
    pub m: &'a wgpu::Buffer,
    pub depth: &'a wgpu::Buffer,
    pub map: &'a wgpu::Buffer,
    pub points: &'a wgpu::Buffer,
    pub targets: &'a wgpu::Buffer,
    pub summary: &'a wgpu::Buffer,
    pub bins: &'a wgpu::Buffer,
}

/// The output buffers for `n_pixels` packed pixels and `n_boxes` boxes, from the pool (keys
/// `prep.map`, `prep.points`, `prep.targets`, `prep.summary`, `prep.bins`).
pub(crate) struct PrepOutputs {
    pub map: wgpu::Buffer,
    pub points: wgpu::Buffer,
    pub targets: wgpu::Buffer,
    pub summary: wgpu::Buffer,
    pub bins: wgpu::Buffer,
}

impl PrepOutputs {
    pub fn new(ctx: &GpuContext, n_pixels: u64, n_boxes: u64) -> Result<Self> {
        Ok(PrepOutputs {
            map: ctx.storage("prep.map", n_pixels * 4)?,
            points: ctx.storage("prep.points", n_pixels * 16)?,
            targets: ctx.storage("prep.targets", n_pixels * 4)?,
            summary: ctx.storage("prep.summary", n_boxes * 64)?,
            bins: ctx.storage("prep.bins", n_boxes * (MAX_LAGS * 16) as u64)?,
        })
    }
}

/// The prep kernel.
pub(crate) fn kernel(ctx: &GpuContext) -> Result<std::sync::Arc<crate::gpu::Kernel>> {
    ctx.kernel(crate::gpu::shaders::kernels::restore_prep::PREP, LAYOUT, &[])
}

/// Records the prep of `params.n_boxes` boxes into `rec` (one dispatch, one workgroup per box), with
/// `params` as its uniform, binding the whole of each buffer. The caller submits; nothing is read
/// back here.
pub(crate) fn record(ctx: &GpuContext, rec: &mut Recorder, params: &PrepParams, bufs: &PrepBuffers) -> Result<()> {
    let (nb, npx) = (params.n_boxes as u64, bufs.n_pixels.max(1));
    if nb == 0 {
        return Ok(());
    }
    if npx * 16 > ctx.max_binding_bytes() {
        return Err(Error::Gpu(format!(
            "restoration prep: {npx} packed pixels ({} bytes of points) over the {}-byte storage binding limit",
            npx * 16,
            ctx.max_binding_bytes()
        )));
    }
    let bindings = vec![
        Bound::first(bufs.boxes, crate::gpu::TABLE_BYTES),
        Bound::first(bufs.m, npx * 4),
        Bound::first(bufs.depth, npx * 4),
        Bound::first(bufs.map, npx * 4),
        Bound::first(bufs.points, npx * 16),
        Bound::first(bufs.targets, npx * 4),
        Bound::first(bufs.summary, nb * 64),
        Bound::first(bufs.bins, nb * (MAX_LAGS * 16) as u64),
    ];
    rec.dispatch(kernel(ctx)?, params, bindings, params.n_boxes);
    Ok(())
}

/// The empirical semivariogram of a box from its summary and its [`MAX_LAGS`] read-back bins, as
/// [`variogram::empirical`] gives it for the box's points: empty bins dropped, means Σ/count in
/// f64, the maximum lag and `sampled` as the CPU sets them.
pub(crate) fn empirical_from_bins(s: &PrepSummary, bins: &[LagBin], opts: &EmpiricalOptions) -> Empirical {
    let n = s.n_points as u128;
    if n < 2 {
        return Empirical::default();
    }
    let diag2 = ((s.x1 - s.x0) as f64).powi(2) + ((s.y1 - s.y0) as f64).powi(2);
    let max_lag = opts.max_lag_px.filter(|m| m.is_finite() && *m > 0.0).unwrap_or(diag2.sqrt() / 2.0);
    if max_lag <= 0.0 {
        return Empirical::default();
    }
    let mut e =
        Empirical { max_lag_px: max_lag, sampled: n * (n - 1) / 2 > opts.max_pairs as u128, ..Default::default() };
    for b in bins.iter().take(opts.n_lags.max(1)).filter(|b| b.count > 0) {
        e.lag_px.push(b.sum_h as f64 / b.count as f64);
        e.gamma_mm2.push(b.sum_g as f64 / b.count as f64);
        e.pairs.push(b.count as u64);
    }
    e
}

/// The variogram of a box from its read-back summary and bins, as [`super::box_variogram`] chooses
/// it on the CPU.
pub(crate) fn box_variogram(s: &PrepSummary, bins: &[LagBin], opts: &RestoreOptions) -> variogram::VariogramFit {
    if let VariogramChoice::Fixed(v) = &opts.variogram {
        return variogram::VariogramFit { variogram: *v, r2: None, fallback: None, empirical: Default::default() };
    }
    let e = empirical_from_bins(s, bins, &opts.empirical);
    match &opts.variogram {
        VariogramChoice::Best(kinds) => variogram::fit_best(&e, kinds),
        VariogramChoice::Fit(k) => variogram::fit_best(&e, &[*k]),
        VariogramChoice::Fixed(_) => unreachable!("handled above"),
    }
}

/// Everything the prep wrote, read back (tests).
#[cfg(test)]
pub(crate) struct PrepRead {
    /// Each box's offset in the packed layout.
    pub offsets: Vec<u32>,
    pub map: Vec<u32>,
    pub points: Vec<[f32; 4]>,
    pub targets: Vec<u32>,
    pub summary: Vec<PrepSummary>,
    pub bins: Vec<LagBin>,
}

/// Packs host boxes in the packed layout (`m` from the masks, `depth` as given), runs the prep and
/// reads every output back (tests; the pipeline chains [`record`] after the segmentation instead).
#[cfg(test)]
pub(crate) fn prepare_on_gpu(ctx: &GpuContext, boxes: &[super::BoxDepth], opts: &RestoreOptions) -> Result<PrepRead> {
    let params = PrepParams::new(boxes.len() as u32, opts)?;
    let infos = crate::gpu::batch::Layout::new(boxes.iter().map(|b| (b.width, b.height)))?.infos;
    let (mut m, mut depth) = (Vec::new(), Vec::new());
    for b in boxes {
        let (obs, reg) = (b.observed.as_raw(), b.region.as_raw());
        m.extend(obs.iter().zip(reg).map(|(&o, &r)| ((o != 0) as u32) << 8 | ((r != 0) as u32) << 9));
        depth.extend_from_slice(b.depth_mm);
    }
    let n_px = m.len() as u64;
    let _guard = ctx.exclusive();
    if infos.len() as u64 > crate::gpu::BOX_SLOTS {
        return Err(Error::invalid(format!("the GPU prep takes at most {} boxes a call", crate::gpu::BOX_SLOTS)));
    }
    let b_boxes = ctx.uniform_table("prep.boxes", bytemuck::cast_slice(&infos))?;
    let b_m = ctx.storage_with("prep.m", &m)?;
    let b_depth = ctx.storage_with("prep.depth", &depth)?;
    let out = PrepOutputs::new(ctx, n_px, boxes.len() as u64)?;
    let bufs = PrepBuffers {
        n_pixels: n_px,
        boxes: &b_boxes,
        m: &b_m,
        depth: &b_depth,
        map: &out.map,
        points: &out.points,
        targets: &out.targets,
        summary: &out.summary,
        bins: &out.bins,
    };
    let mut rec = Recorder::new("prep.uniform");
    record(ctx, &mut rec, &params, &bufs)?;
    let nb = boxes.len() as u64;
    let reads = rec.submit(
        ctx,
        &[
            (&out.map, n_px * 4),
            (&out.points, n_px * 16),
            (&out.targets, n_px * 4),
            (&out.summary, nb * 64),
            (&out.bins, nb * (MAX_LAGS * 16) as u64),
        ],
    )?;
    Ok(PrepRead {
        offsets: infos.iter().map(|i| i.offset).collect(),
        map: bytemuck::pod_collect_to_vec(&reads[0]),
        points: bytemuck::pod_collect_to_vec(&reads[1]),
        targets: bytemuck::pod_collect_to_vec(&reads[2]),
        summary: bytemuck::pod_collect_to_vec(&reads[3]),
        bins: bytemuck::pod_collect_to_vec(&reads[4]),
    })
}

#[cfg(test)]
#[path = "prep_gpu_tests.rs"]
mod tests;

#[cfg(test)]
mod layout_tests {
    use super::{LAYOUT, LagBin, PrepParams, PrepSummary};
    use crate::gpu::batch::BoxInfo;
    use crate::gpu::reflect::{assert_layout, assert_struct, assert_written, offsets};
    use std::mem::{offset_of, size_of};

    /// The structs shared with `shaders/restore_prep.wgsl` and its bind-group layout match the
    /// shader; its `BoxInfo` is the segmentation's (`tiles` prelude, as the histogram shader has it).
    #[test]
    fn shared_structs_and_layout_match_the_shader() {
        assert_layout("restore_prep", LAYOUT);
        assert_written("restore_prep");
        // The shader's copy of the `tiles` prelude's struct (it keeps to 8 storage bindings without
        // the prelude's); the prelude's own is checked in `histogram`.
        let pad = offset_of!(BoxInfo, pad);
        let info = [
            &offsets!(BoxInfo;
                offset, width, height, tile_start, row_start, row_tile_start, hull_offset, t, hx0, hy0, hx1, hy1, out_word,
                bits_offset, word_tile_start
            )[..],
            &[("pad3", pad)][..],
        ]
        .concat();
        for shader in ["restore_prep", "histogram"] {
            assert_struct(shader, "BoxInfo", size_of::<BoxInfo>(), &info);
        }
        let pad = offset_of!(PrepParams, pad);
        let mut params = offsets!(PrepParams;
            n_boxes, valid_min, valid_max, outlier_mm, use_outlier, n_lags, max_pairs, seed, lag_mode, max_d2
        )
        .to_vec();
        params.extend([("pad0", pad), ("pad1", pad + 4), ("lag_t", offset_of!(PrepParams, lag_t))]);
        assert_struct("restore_prep", "PrepParams", size_of::<PrepParams>(), &params);
        let pad = offset_of!(PrepSummary, pad);
        let mut summary = offsets!(PrepSummary;
            n_points, n_targets, n_observed, n_region, n_valid, n_outlier, median, centre, x0, y0, x1, y1
        )
        .to_vec();
        summary.extend([("pad0", pad), ("pad1", pad + 4), ("pad2", pad + 8), ("pad3", pad + 12)]);
        assert_eq!(size_of::<PrepSummary>(), 64, "the shared interface's 16 u32");
        assert_struct("restore_prep", "PrepSummary", size_of::<PrepSummary>(), &summary);
        assert_struct("restore_prep", "LagBin", size_of::<LagBin>(), &offsets!(LagBin; count, sum_h, sum_g, pad));
    }

    /// The host's order key is the kernel's: it orders f32 values as their numbers.
    #[test]
    fn order_keys_sort_as_the_values() {
        let v = [f32::NEG_INFINITY, -1e30, -2.5, -1e-40, -0.0, 0.0, 1e-40, 1.0, 812.25, 3e38, f32::INFINITY];
        let k: Vec<u32> = v.iter().map(|&x| super::order_key(x)).collect();
        assert!(k.windows(2).all(|w| w[0] < w[1]), "{k:x?}");
    }
}
