//! The device chain of a pipeline batch, above the segmentation and the restoration: it lays out
//! each chunk of the batch once ([`super::batch::Layout`], through the segmentation's
//! [`SegChunk`]), has each stage record its dispatches into a [`Recorder`], and runs the
//! submissions and the read-backs. Three submissions a chunk:
//!
//! 1. the Cr-Cb map and the histograms (`segment::gpu`); the Otsu thresholds on the host;
//! 2. the mask chain (`segment::gpu`), then the restoration's prep and neighbour search
//!    (`restore::prep_gpu`, `restore::knn_gpu`) on the masks where the segmentation left them; the
//!    host unpacks the masks and fits each box's variogram (`restore::chain_gpu`);
//! 3. the kriging of every target (`restore::chain_gpu`); the host builds each box's result.
//!
//! The stages never import one another: this module hands the segmentation's device buffers to
//! the restoration ([`DeviceBoxes`]).

use super::GpuContext;
use super::batch::Recorder;
use crate::backend::BackendUsed;
use crate::error::Result;
use crate::image_ref::RgbRef;
use crate::restore::chain_gpu::{self, DeviceBoxes};
use crate::restore::depth_io::crop_plane;
use crate::restore::{BoxDepth, RestoreOptions, RestoredBox, runs_on_gpu};
use crate::segment::gpu::{SegChunk, chunk_pixels};
use crate::segment::{BoxItem, BoxSegmentation, PlannedBox, SegmentOutput, SegmentParams, Segmenter, plan_batch};
use std::sync::Arc;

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

/// Every pipeline the chain runs with `segment` and `restore` (the restoration's only where it runs
/// on the GPU), each with the uniform of an empty batch (see [`GpuContext::prime`]).
pub(crate) fn kernels(
    ctx: &GpuContext,
    segment: &SegmentParams,
    restore: &RestoreOptions,
) -> Result<Vec<(Arc<super::Kernel>, Vec<u8>)>> {
    let mut kernels = crate::segment::gpu::kernels(ctx, segment)?;
    if runs_on_gpu(restore) {
        kernels.extend(chain_gpu::kernels(ctx, restore)?);
    }
    Ok(kernels)
}

/// The batch's segmentation with the restoration of its boxes chained on the device, when
/// `segmenter` runs on the GPU (else `None`). The segmentation's output has no boxes: they are the
/// first of [`Chained`].
pub(crate) fn segment_restore(
    segmenter: &Segmenter,
    frames: &[RgbRef],
    boxes: &[BoxItem],
    params: &SegmentParams,
    restore: &ChainedRestore,
) -> Result<Option<(SegmentOutput, Chained)>> {
    let Some(g) = segmenter.gpu_context() else { return Ok(None) };
    // A context whose device was lost gives way to the shared one, opened again.
    let ctx = g.current()?;
    let plan = plan_batch(frames, boxes, params)?;
    let _guard = ctx.exclusive();
    let max_px = chunk_pixels(params, chain_gpu::max_pixels(ctx, restore.opts.k));
    let mut out: Chained = (Vec::with_capacity(plan.len()), Vec::new(), Vec::new(), 0.0);
    let size = |i: usize| (plan[i].crop.w as u64 * plan[i].crop.h as u64, plan[i].crop.h as u64);
    for r in super::chunks_by_pixels(plan.len(), size, max_px)? {
        if r.is_empty() {
            continue;
        }
        let (segs, restored, crops, ms) = chunk(ctx, frames, &plan[r], params, restore)?;
        out.0.extend(segs);
        out.1.extend(restored);
        out.2.extend(crops);
        out.3 += ms;
    }
    Ok(Some((SegmentOutput { boxes: Vec::new(), backend: BackendUsed::gpu(ctx.adapter_name()) }, out)))
}

/// One chunk (it fits the device's limits): the three submissions of the module docs.
fn chunk(
    ctx: &GpuContext,
    frames: &[RgbRef],
    plan: &[PlannedBox],
    params: &SegmentParams,
    r: &ChainedRestore,
) -> Result<Chained> {
    let mut seg = SegChunk::upload(ctx, frames, plan, params)?;
    let mut rec = Recorder::new("seg.uniform1");
    seg.record_colour(&mut rec)?;
    let hist = rec.submit(ctx, &seg.colour_reads())?;
    seg.set_thresholds(&hist[0])?;

    let crops: Vec<Vec<f32>> = plan.iter().map(|p| crop_plane(r.depths[p.frame], r.widths[p.frame], &p.crop)).collect();
    let mut rec = Recorder::new("seg.uniform2");
    seg.record_masks(&mut rec)?;
    let (l, t) = (seg.layout(), seg.tables());
    let dev = DeviceBoxes {
        boxes: &t.boxes,
        tile_box: &t.tiles,
        m: seg.m(),
        infos: &l.infos,
        n_pixels: l.n_pixels,
        n_tiles: l.n_tiles(),
        max_list_bytes: ctx.max_binding_bytes(),
    };
    let pending = chain_gpu::record(ctx, &mut rec, &dev, &crops.concat(), r.opts)?;
    let mut reads = seg.mask_reads().to_vec();
    reads.extend(pending.reads(plan.len()));
    let read = rec.submit(ctx, &reads)?;
    let segs = seg.unpack(&read[..3])?;

    let t0 = std::time::Instant::now();
    let host: Vec<BoxDepth> = segs.iter().zip(&crops).map(|(b, d)| BoxDepth::from_segmentation(b, d)).collect();
    let mut fitted = pending.fit(&dev, &read[3], &read[4], r.opts)?;
    let mut rec = Recorder::new("chain.uniform2");
    pending.record_krige(ctx, &mut rec, &dev, &mut fitted)?;
    let reads = fitted.reads();
    let read = if reads.is_empty() { Vec::new() } else { rec.submit(ctx, &reads)? };
    let (restored, _) = pending.finish(fitted, &read, &host, r.opts)?;
    Ok((segs, restored, crops, t0.elapsed().as_secs_f64() * 1e3))
}
