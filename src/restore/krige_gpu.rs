//! The GPU path of kriging: `shaders/krige.wgsl` solves every system of every box of a batch in one
//! dispatch (f32, depth centred on each box's mean, γ normalised). The CPU prepares each box (I_V,
//! I_in, outliers, variogram fit) and finds the k nearest neighbours of every target with the same
//! search as the CPU path (so both paths solve the same systems); the GPU builds and solves them.

use super::kriging::{self, ESTIMATED, NO_NEIGHBOURS};
use super::{BoxDepth, Method, RestoreOptions, RestoredBox, box_variogram, finish, prepare};
use crate::error::{Error, Result};
use crate::gpu::{BindKind, GpuContext};
use bytemuck::{Pod, Zeroable};

/// The `@group(0)` layout of `shaders/krige.wgsl`: params, then boxes, points, targets and
/// neighbours (read only), then the estimates.
pub(crate) const LAYOUT: &[BindKind] = &[
    BindKind::Uniform,
    BindKind::ReadOnly,
    BindKind::ReadOnly,
    BindKind::ReadOnly,
    BindKind::ReadOnly,
    BindKind::Storage,
];

/// Largest k the GPU kernel supports.
pub const GPU_MAX_K: usize = 32;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n_targets: u32,
    k: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BoxVariogram {
    model: u32,
    out_base: u32,
    _pad: [u32; 2],
    p: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Target {
    x: f32,
    y: f32,
    box_id: u32,
    n: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Estimate {
    value: f32,
    variance: f32,
    flags: u32,
    n: u32,
}

/// Kriges a batch of boxes on the GPU (one dispatch for all their targets). `opts.method` must be
/// kriging and `opts.k` at most [`GPU_MAX_K`].
pub fn restore_batch_gpu(ctx: &GpuContext, boxes: &[BoxDepth], opts: &RestoreOptions) -> Result<Vec<RestoredBox>> {
    let GpuBatch { k, prepared, centres, vgs, points, targets, nbrs } = gpu_inputs(boxes, opts)?;
    let est = solve_on_gpu(ctx, k, &vgs, &points, &targets, &nbrs)?;
    finish_batch(boxes, opts, k, prepared, centres, &est)
}

/// Everything a batch uploads, and the prepared boxes.
struct GpuBatch {
    k: usize,
    prepared: Vec<(super::Prepared, super::variogram::VariogramFit)>,
    centres: Vec<f64>,
    vgs: Vec<BoxVariogram>,
    points: Vec<[f32; 4]>,
    targets: Vec<Target>,
    nbrs: Vec<u32>,
}

fn gpu_inputs(boxes: &[BoxDepth], opts: &RestoreOptions) -> Result<GpuBatch> {
    if opts.method != Method::Kriging {
        return Err(Error::invalid("the GPU path runs kriging only"));
    }
    if opts.k == 0 || opts.k > GPU_MAX_K {
        return Err(Error::invalid(format!("the GPU kernel supports k in 1..={GPU_MAX_K}, got {}", opts.k)));
    }
    let k = opts.k;
    let mut prepared = Vec::with_capacity(boxes.len());
    let mut vgs = Vec::with_capacity(boxes.len());
    let mut points: Vec<[f32; 4]> = Vec::new();
    let mut targets: Vec<Target> = Vec::new();
    let mut nbrs: Vec<u32> = Vec::new();
    let mut centres = Vec::with_capacity(boxes.len());
    for (bi, b) in boxes.iter().enumerate() {
        let p = prepare(b, opts);
        let fit = box_variogram(&p, opts);
        let v = fit.variogram;
        let params = v.params();
        let mut pp = [0.0f32; 4];
        for (d, s) in pp.iter_mut().zip(&params) {
            *d = *s as f32;
        }
        pp[3] = v.normaliser() as f32;
        vgs.push(BoxVariogram { model: v.kind().gpu_id(), out_base: 0, _pad: [0; 2], p: pp });
        let c = p.centre();
        centres.push(c);
        let base = points.len() as u32;
        for (i, z) in p.data_z.iter().enumerate() {
            points.push([p.grid.x(i as u32) as f32, p.grid.y(i as u32) as f32, (z - c) as f32, 0.0]);
        }
        let t0 = targets.len();
        targets.resize(t0 + p.targets.len(), Target { x: 0.0, y: 0.0, box_id: bi as u32, n: 0 });
        nbrs.resize((t0 + p.targets.len()) * k, 0);
        neighbour_lists(&p, k, opts.radius_px, base, opts.threads, &mut targets[t0..], &mut nbrs[t0 * k..]);
        prepared.push((p, fit));
    }
    Ok(GpuBatch { k, prepared, centres, vgs, points, targets, nbrs })
}

fn finish_batch(
    boxes: &[BoxDepth],
    opts: &RestoreOptions,
    k: usize,
    prepared: Vec<(super::Prepared, super::variogram::VariogramFit)>,
    centres: Vec<f64>,
    est: &[Estimate],
) -> Result<Vec<RestoredBox>> {
    let mut out = Vec::with_capacity(boxes.len());
    let mut off = 0usize;
    let mut rechecked = 0usize;
    for (((p, fit), b), c) in prepared.into_iter().zip(boxes).zip(centres) {
        let n = p.targets.len();
        let mut e: Vec<(f64, f64, u8)> = est[off..off + n]
            .iter()
            .map(|e| {
                if e.flags & NO_NEIGHBOURS as u32 != 0 {
                    (f64::NAN, f64::NAN, NO_NEIGHBOURS)
                } else {
                    (e.value as f64 + c, e.variance as f64, (e.flags & 0x3f) as u8 | ESTIMATED)
                }
            })
            .collect();
        // Targets too ill-conditioned for f32 are re-solved in f64, as the CPU path solves them.
        let redo: Vec<usize> = (0..n).filter(|&i| est[off + i].flags & F64_CHECK != 0).collect();
        if !redo.is_empty() {
            rechecked += redo.len();
            let zc: Vec<f64> = p.data_z.iter().map(|z| z - c).collect();
            let (w2, h2) = (p.width as usize, p.height as usize);
            let g = kriging::GammaTable::new(&fit.variogram, (w2 * w2 + h2 * h2).min(4096));
            let mut ws = kriging::Workspace::default();
            let mut nb = super::knn::Neighbours::default();
            for i in redo {
                p.knn_target(p.targets[i], k, opts.radius_px, &mut nb);
                let r = kriging::krige_one(&p.grid, &zc, &nb, &g, &mut ws);
                e[i] = (r.value + c, r.variance, r.flags);
            }
        }
        off += n;
        out.push(finish(p, b, Method::Kriging, Some(fit), &e));
    }
    if rechecked > 0 {
        log::debug!("krige_gpu: {rechecked} of {} targets re-solved in f64", est.len());
    }
    Ok(out)
}

/// Flag set by the kernel on a target whose unregularised pivot ratio is under 1e-4: the host
/// re-solves it in f64 (see `shaders/krige.wgsl`).
pub const F64_CHECK: u32 = 64;

/// How many targets of a GPU batch the kernel handed back for an f64 solve (diagnostics and tests):
/// runs [`restore_batch_gpu`]'s kernel alone and counts [`F64_CHECK`] flags.
#[cfg(test)]
pub(crate) fn count_f64_checks(ctx: &GpuContext, boxes: &[BoxDepth], opts: &RestoreOptions) -> Result<usize> {
    let GpuBatch { k, vgs, points, targets, nbrs, .. } = gpu_inputs(boxes, opts)?;
    Ok(solve_on_gpu(ctx, k, &vgs, &points, &targets, &nbrs)?.iter().filter(|e| e.flags & F64_CHECK != 0).count())
}

/// Fills each target's position, neighbour count and neighbour list (global point indices, `base`
/// + index in the box), on `threads` threads (0 = all cores).
fn neighbour_lists(
    p: &super::Prepared,
    k: usize,
    radius_px: Option<f64>,
    base: u32,
    threads: usize,
    targets: &mut [Target],
    nbrs: &mut [u32],
) {
    let w = p.width as usize;
    let run = |ts: &[u32], tg: &mut [Target], nl: &mut [u32]| {
        let mut nb = super::knn::Neighbours::default();
        let mut hint = super::ScanHint::default();
        for ((&t, tgt), list) in ts.iter().zip(tg.iter_mut()).zip(nl.chunks_exact_mut(k)) {
            let (qx, qy) = ((t as usize % w) as f64, (t as usize / w) as f64);
            p.knn_target_after(t, k, radius_px, &mut nb, &mut hint);
            tgt.x = qx as f32;
            tgt.y = qy as f32;
            tgt.n = nb.len as u32;
            for (j, slot) in list.iter_mut().enumerate() {
                *slot = if j < nb.len { base + nb.idx[j] } else { 0 };
            }
        }
    };
    let threads = super::resolve_threads(threads).min(p.targets.len() / 512).max(1);
    if threads == 1 {
        run(&p.targets, targets, nbrs);
        return;
    }
    let chunk = p.targets.len().div_ceil(threads);
    std::thread::scope(|s| {
        for ((ts, tg), nl) in p.targets.chunks(chunk).zip(targets.chunks_mut(chunk)).zip(nbrs.chunks_mut(chunk * k)) {
            s.spawn(move || run(ts, tg, nl));
        }
    });
}

fn solve_on_gpu(
    ctx: &GpuContext,
    k: usize,
    vgs: &[BoxVariogram],
    points: &[[f32; 4]],
    targets: &[Target],
    nbrs: &[u32],
) -> Result<Vec<Estimate>> {
    solve_split(ctx, k, vgs, points, targets, nbrs, ctx.max_binding_bytes())
}

/// [`solve_on_gpu`] with every binding at most `max_bytes`: the targets go in chunks that fit
/// (one dispatch and one read-back each); the boxes and points must fit whole.
/// The first `bytes` of `buf` (a pooled buffer can be larger than the binding limit).
fn sized(buf: &wgpu::Buffer, bytes: usize) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
        buffer: buf,
        offset: 0,
        size: wgpu::BufferSize::new(bytes as u64),
    })
}

fn solve_split(
    ctx: &GpuContext,
    k: usize,
    vgs: &[BoxVariogram],
    points: &[[f32; 4]],
    targets: &[Target],
    nbrs: &[u32],
    max_bytes: u64,
) -> Result<Vec<Estimate>> {
    let n = targets.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let point_bytes = std::mem::size_of_val(points) as u64;
    if point_bytes > max_bytes || std::mem::size_of_val(vgs) as u64 > max_bytes {
        return Err(Error::Gpu(format!(
            "kriging batch too large for the device: {} points ({point_bytes} bytes) over the {max_bytes}-byte \
             storage binding limit; restore fewer boxes at once",
            points.len()
        )));
    }
    // Per target: k neighbour indices, its Target and its Estimate (16 bytes each).
    let per_target = (k * 4).max(std::mem::size_of::<Target>()).max(std::mem::size_of::<Estimate>()) as u64;
    let chunk = ((max_bytes / per_target) as usize).clamp(1, n);
    let _guard = ctx.exclusive();
    let kernel = ctx.kernel("krige", "krige", LAYOUT, &[])?;
    let bbox = ctx.storage_with("krige.boxes", vgs)?;
    // A batch whose boxes have no data at all still needs a non-empty points buffer.
    let pts_fallback = [[0.0f32; 4]];
    let bpts = ctx.storage_with("krige.points", if points.is_empty() { &pts_fallback[..] } else { points })?;
    let mut out = Vec::with_capacity(n);
    for (ci, tg) in targets.chunks(chunk).enumerate() {
        let t0 = ci * chunk;
        let params = Params { n_targets: tg.len() as u32, k: k as u32, _pad: [0; 2] };
        let ubuf = ctx.buffer("krige.params", 16, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST)?;
        ctx.write(&ubuf, 0, bytemuck::bytes_of(&params));
        let btg = ctx.storage_with("krige.targets", tg)?;
        let bnb = ctx.storage_with("krige.neighbours", &nbrs[t0 * k..(t0 + tg.len()) * k])?;
        let out_bytes = std::mem::size_of_val(tg) as u64;
        let bout = ctx.storage("krige.out", out_bytes)?;
        let bind = ctx.scoped(|| {
            ctx.bind(
                &kernel,
                &[
                    ubuf.as_entire_binding(),
                    sized(&bbox, std::mem::size_of_val(vgs)),
                    sized(&bpts, point_bytes.max(16) as usize),
                    sized(&btg, std::mem::size_of_val(tg)),
                    sized(&bnb, tg.len() * k * 4),
                    sized(&bout, out_bytes as usize),
                ],
            )
        })?;
        let mut enc = ctx.encoder();
        ctx.dispatch(&mut enc, &kernel, &bind, (tg.len() as u32).div_ceil(64));
        let read = ctx.submit_and_read(enc, &[(&bout, out_bytes)])?;
        let raw = read.into_iter().next().ok_or_else(|| Error::Gpu("no read-back".into()))?;
        out.extend(bytemuck::pod_collect_to_vec::<u8, Estimate>(&raw));
    }
    Ok(out)
}

#[cfg(test)]
#[path = "krige_gpu_tests.rs"]
mod tests;

#[cfg(test)]
mod layout_tests {
    use super::{BoxVariogram, Estimate, LAYOUT, Params, Target};
    use crate::gpu::reflect::{assert_layout, assert_struct, assert_written, offsets};
    use std::mem::{offset_of, size_of};

    /// The structs shared with `shaders/krige.wgsl` and its bind-group layout match the shader.
    #[test]
    fn shared_structs_and_layout_match_the_shader() {
        assert_layout("krige", LAYOUT);
        assert_written("krige");
        let pad = offset_of!(Params, _pad);
        assert_struct(
            "krige",
            "Params",
            size_of::<Params>(),
            &[
                ("n_targets", offset_of!(Params, n_targets)),
                ("k", offset_of!(Params, k)),
                ("_pad0", pad),
                ("_pad1", pad + 4),
            ],
        );
        let pad = offset_of!(BoxVariogram, _pad);
        assert_struct(
            "krige",
            "BoxVariogram",
            size_of::<BoxVariogram>(),
            &[
                ("model", offset_of!(BoxVariogram, model)),
                ("out_base", offset_of!(BoxVariogram, out_base)),
                ("_pad1", pad),
                ("_pad2", pad + 4),
                ("p", offset_of!(BoxVariogram, p)),
            ],
        );
        assert_struct("krige", "Target", size_of::<Target>(), &offsets!(Target; x, y, box_id, n));
        assert_struct("krige", "Estimate", size_of::<Estimate>(), &offsets!(Estimate; value, variance, flags, n));
    }
}
