//! The GPU path of the segmentation chain: every stage is one dispatch (or a fixed few) over every
//! box of the batch. Two submissions per batch: Cr-Cb map and histograms, then (after the Otsu
//! selection on the host, see [`super::otsu`]) threshold, morphology, hole fill, main region and hull.

use super::{BoxSegmentation, PlannedBox, SegmentParams, finish, otsu};
use crate::error::{Error, Result};
use crate::gpu::{BindKind, GpuContext, Kernel};
use image::{GrayImage, RgbImage};
use std::sync::Arc;

const PIXEL_TILE: u32 = 256;
const ROW_TILE: u32 = 64;
const UNIFORM_STRIDE: u64 = 256;

/// Per-box record shared with the shaders (`BoxInfo`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct BoxInfo {
    offset: u32,
    width: u32,
    height: u32,
    tile_start: u32,
    row_start: u32,
    row_tile_start: u32,
    hull_offset: u32,
    t: u32,
    hx0: u32,
    hy0: u32,
    hx1: u32,
    hy1: u32,
    pad: [u32; 4],
}

/// Per-dispatch uniform (`Pass`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Pass {
    n_pixels: u32,
    n_tiles: u32,
    step: u32,
    mode: u32,
    n_steps: u32,
    value: u32,
    n_boxes: u32,
    keep_all: u32,
}

/// The layout of the batch in the packed buffers.
struct Layout {
    infos: Vec<BoxInfo>,
    tile_box: Vec<u32>,
    row_tile_box: Vec<u32>,
    n_pixels: u32,
    n_rows: u32,
    hull_slots: u32,
    elems: Vec<[i32; 2]>,
    elem_index: Vec<[u32; 4]>,
}

fn layout(plan: &[PlannedBox], params: &SegmentParams) -> Result<Layout> {
    let mut l = Layout {
        infos: Vec::with_capacity(plan.len()),
        tile_box: Vec::new(),
        row_tile_box: Vec::new(),
        n_pixels: 0,
        n_rows: 0,
        hull_slots: 0,
        elems: Vec::new(),
        elem_index: Vec::new(),
    };
    let n_steps = params.morphology.len().max(1);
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
            pad: [0; 4],
        });
        l.tile_box.extend(std::iter::repeat_n(bi as u32, tiles as usize));
        l.row_tile_box.extend(std::iter::repeat_n(bi as u32, row_tiles as usize));
        l.n_pixels =
            l.n_pixels.checked_add(w * h).ok_or_else(|| Error::invalid("batch too large for 32-bit pixel indices"))?;
        l.n_rows += h;
        l.hull_slots += 4 * h + 4;
        for s in 0..n_steps {
            match p.elements.get(s) {
                Some(el) => {
                    l.elem_index.push([l.elems.len() as u32, el.height, el.width, 0]);
                    l.elems.extend(el.rows.iter().map(|&(a, b)| [a, b]));
                }
                None => l.elem_index.push([0, 0, 0, 0]),
            }
        }
    }
    if l.elems.is_empty() {
        l.elems.push([0, 0]);
    }
    Ok(l)
}

/// Runs the chain on the GPU, splitting the batch where it would exceed the device's buffer limits.
pub fn segment_gpu(
    ctx: &GpuContext,
    frames: &[&RgbImage],
    plan: &[PlannedBox],
    params: &SegmentParams,
) -> Result<Vec<BoxSegmentation>> {
    let _guard = ctx.exclusive();
    let device_px = (ctx.max_binding_bytes() / 4).min(u32::MAX as u64 / 2);
    let max_px = params.gpu_max_pixels.map_or(device_px, |p| p.clamp(1, device_px));
    let mut out = Vec::with_capacity(plan.len());
    let mut start = 0;
    while start < plan.len() {
        let mut end = start;
        let mut px = 0u64;
        while end < plan.len() {
            let n = plan[end].crop.w as u64 * plan[end].crop.h as u64;
            if end > start && px + n > max_px {
                break;
            }
            px += n;
            end += 1;
        }
        if px > max_px {
            return Err(Error::invalid(format!(
                "box {start}: crop of {px} px exceeds the device's storage buffer limit ({max_px} px)"
            )));
        }
        out.extend(segment_chunk(ctx, frames, &plan[start..end], params)?);
        start = end;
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
    ctx.queue.write_buffer(&ubuf, 0, &uniforms);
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

fn kernel(ctx: &GpuContext, shader: &str, entry: &str, n_storage: usize) -> Result<Arc<Kernel>> {
    let mut layout = vec![BindKind::Uniform];
    layout.extend(std::iter::repeat_n(BindKind::Storage, n_storage));
    ctx.kernel(shader, entry, &layout, &[])
}

fn segment_chunk(
    ctx: &GpuContext,
    frames: &[&RgbImage],
    plan: &[PlannedBox],
    params: &SegmentParams,
) -> Result<Vec<BoxSegmentation>> {
    if plan.is_empty() {
        return Ok(Vec::new());
    }
    let mut l = layout(plan, params)?;
    let n_px = l.n_pixels as u64;
    let nb = plan.len() as u32;
    let n_steps = params.morphology.len().max(1) as u32;
    let n_tiles = l.tile_box.len() as u32;
    let n_row_tiles = l.row_tile_box.len() as u32;

    // Pack the crops' pixels.
    let mut rgb = Vec::with_capacity(n_px as usize);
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

    let px_bytes = n_px * 4;
    let b_rgb = ctx.storage_with("seg.rgb", &rgb)?;
    let b_boxes = ctx.storage_with("seg.boxes", &l.infos)?;
    let b_tiles = ctx.storage_with("seg.tile_box", &l.tile_box)?;
    let b_rtiles = ctx.storage_with("seg.row_tile_box", &l.row_tile_box)?;
    let b_m = ctx.storage("seg.m", px_bytes)?;
    let b_hist = ctx.storage("seg.hist", nb as u64 * 256 * 4)?;
    let base = Pass {
        n_pixels: l.n_pixels,
        n_tiles,
        n_steps,
        n_boxes: nb,
        keep_all: params.keep_all as u32,
        ..Default::default()
    };
    let pixel_groups = n_tiles;

    // Submission 1: Cr-Cb map and histograms.
    let k_crcb = kernel(ctx, "crcb", "crcb", 2)?;
    let k_hist = kernel(ctx, "histogram", "histogram", 4)?;
    let list = vec![
        Dispatch {
            kernel: k_crcb,
            buffers: vec![b_rgb.clone(), b_m.clone()],
            pass: base,
            groups: l.n_pixels.div_ceil(256),
            clear_before: vec![],
        },
        Dispatch {
            kernel: k_hist,
            buffers: vec![b_boxes.clone(), b_tiles.clone(), b_m.clone(), b_hist.clone()],
            pass: base,
            groups: pixel_groups,
            clear_before: vec![(b_hist.clone(), nb as u64 * 256 * 4)],
        },
    ];
    let enc = encode(ctx, "seg.uniform1", &list)?;
    let hist_bytes = ctx.submit_and_read(enc, &[(&b_hist, nb as u64 * 256 * 4)])?.remove(0);
    let hists: &[u32] = bytemuck::cast_slice(&hist_bytes);
    let mut ts = Vec::with_capacity(plan.len());
    for (bi, info) in l.infos.iter_mut().enumerate() {
        let mut h = [0u32; 256];
        h.copy_from_slice(&hists[bi * 256..bi * 256 + 256]);
        let t = otsu::otsu_threshold(&h);
        info.t = t as u32;
        ts.push(t);
    }
    let b_boxes = ctx.storage_with("seg.boxes", &l.infos)?;

    // Submission 2: threshold, morphology, hole fill, main region, hull.
    let b_a = ctx.storage("seg.mask_a", px_bytes)?;
    let b_b = ctx.storage("seg.mask_b", px_bytes)?;
    let b_runs = ctx.storage("seg.runs", px_bytes)?;
    let b_parent = ctx.storage("seg.parent", px_bytes)?;
    let b_flag = ctx.storage("seg.flag", px_bytes)?;
    let b_best = ctx.storage("seg.best", nb as u64 * 8)?;
    let b_elems = ctx.storage_with("seg.elems", &l.elems)?;
    let b_eidx = ctx.storage_with("seg.elem_index", &l.elem_index)?;
    let b_ext = ctx.storage("seg.extremes", l.n_rows as u64 * 8)?;
    let b_hull = ctx.storage("seg.hull", l.hull_slots as u64 * 8)?;
    let b_hcount = ctx.storage("seg.hull_count", nb as u64 * 4)?;
    let best_init: Vec<u32> = (0..nb).flat_map(|_| [0u32, u32::MAX]).collect();
    ctx.queue.write_buffer(&b_best, 0, bytemuck::cast_slice(&best_init));

    let k_thr = kernel(ctx, "threshold", "threshold", 4)?;
    let k_runs = kernel(ctx, "morphology", "runs_pass", 7)?;
    let k_apply = kernel(ctx, "morphology", "apply", 7)?;
    let k_init = kernel(ctx, "components", "uf_init", 4)?;
    let k_merge = kernel(ctx, "components", "uf_merge", 4)?;
    let k_comp = kernel(ctx, "components", "uf_compress", 4)?;
    let k_mark = kernel(ctx, "hole_fill", "mark_border", 6)?;
    let k_fill = kernel(ctx, "hole_fill", "fill", 6)?;
    let k_area = kernel(ctx, "region", "count_area", 7)?;
    let k_max = kernel(ctx, "region", "box_max", 7)?;
    let k_best = kernel(ctx, "region", "box_best", 7)?;
    let k_sel = kernel(ctx, "region", "select_region", 7)?;
    let k_ext = kernel(ctx, "convex_hull", "row_extremes", 7)?;
    let k_chain = kernel(ctx, "convex_hull", "hull_chain", 7)?;
    let k_hrows = kernel(ctx, "convex_hull", "hull_rows", 7)?;
    let k_hmask = kernel(ctx, "convex_hull", "hull_mask", 7)?;

    let mut list = Vec::new();
    let (mut cur, mut other) = (b_a.clone(), b_b.clone());
    list.push(Dispatch {
        kernel: k_thr,
        buffers: vec![b_boxes.clone(), b_tiles.clone(), b_m.clone(), cur.clone()],
        pass: base,
        groups: pixel_groups,
        clear_before: vec![],
    });
    for (s, step) in params.morphology.iter().enumerate() {
        for dilate in super::morphology::morph_passes(step.op, step.iterations) {
            let pass = Pass { step: s as u32, mode: dilate as u32, ..base };
            let bufs = |tiles: &wgpu::Buffer| {
                vec![
                    b_boxes.clone(),
                    tiles.clone(),
                    cur.clone(),
                    other.clone(),
                    b_runs.clone(),
                    b_elems.clone(),
                    b_eidx.clone(),
                ]
            };
            list.push(Dispatch {
                kernel: k_runs.clone(),
                buffers: bufs(&b_rtiles),
                pass: Pass { n_tiles: n_row_tiles, ..pass },
                groups: n_row_tiles,
                clear_before: vec![],
            });
            list.push(Dispatch {
                kernel: k_apply.clone(),
                buffers: bufs(&b_tiles),
                pass,
                groups: pixel_groups,
                clear_before: vec![],
            });
            std::mem::swap(&mut cur, &mut other);
        }
    }
    let uf = |list: &mut Vec<Dispatch>, src: &wgpu::Buffer, value: u32, conn: u32| {
        let pass = Pass { value, mode: conn, ..base };
        for k in [&k_init, &k_merge, &k_comp] {
            list.push(Dispatch {
                kernel: k.clone(),
                buffers: vec![b_boxes.clone(), b_tiles.clone(), src.clone(), b_parent.clone()],
                pass,
                groups: pixel_groups,
                clear_before: vec![],
            });
        }
    };
    if params.fill_holes {
        uf(&mut list, &cur, 0, 4);
        for k in [&k_mark, &k_fill] {
            let first = Arc::ptr_eq(k, &k_mark);
            list.push(Dispatch {
                kernel: k.clone(),
                buffers: vec![
                    b_boxes.clone(),
                    b_tiles.clone(),
                    cur.clone(),
                    other.clone(),
                    b_parent.clone(),
                    b_flag.clone(),
                ],
                pass: base,
                groups: pixel_groups,
                clear_before: if first { vec![(b_flag.clone(), px_bytes)] } else { vec![] },
            });
        }
        std::mem::swap(&mut cur, &mut other);
    }
    // The area counters reuse `runs` (free after morphology), zeroed first.
    if !params.keep_all {
        uf(&mut list, &cur, 255, 8);
        for k in [&k_area, &k_max, &k_best, &k_sel] {
            let first = Arc::ptr_eq(k, &k_area);
            list.push(Dispatch {
                kernel: k.clone(),
                buffers: vec![
                    b_boxes.clone(),
                    b_tiles.clone(),
                    cur.clone(),
                    other.clone(),
                    b_parent.clone(),
                    b_runs.clone(),
                    b_best.clone(),
                ],
                pass: base,
                groups: pixel_groups,
                clear_before: if first { vec![(b_runs.clone(), px_bytes)] } else { vec![] },
            });
        }
        std::mem::swap(&mut cur, &mut other);
    }
    let region_buf = cur.clone();
    let hull_bufs = |tiles: &wgpu::Buffer| {
        vec![
            b_boxes.clone(),
            tiles.clone(),
            region_buf.clone(),
            b_ext.clone(),
            b_hull.clone(),
            b_hcount.clone(),
            b_m.clone(),
        ]
    };
    list.push(Dispatch {
        kernel: k_ext,
        buffers: hull_bufs(&b_rtiles),
        pass: Pass { n_tiles: n_row_tiles, ..base },
        groups: n_row_tiles,
        clear_before: vec![],
    });
    list.push(Dispatch {
        kernel: k_chain,
        buffers: hull_bufs(&b_tiles),
        pass: base,
        groups: nb.div_ceil(64),
        clear_before: vec![],
    });
    list.push(Dispatch {
        kernel: k_hrows,
        buffers: hull_bufs(&b_rtiles),
        pass: Pass { n_tiles: n_row_tiles, ..base },
        groups: n_row_tiles,
        clear_before: vec![],
    });
    list.push(Dispatch {
        kernel: k_hmask,
        buffers: hull_bufs(&b_tiles),
        pass: base,
        groups: pixel_groups,
        clear_before: vec![],
    });

    let enc = encode(ctx, "seg.uniform2", &list)?;
    let reads =
        ctx.submit_and_read(enc, &[(&b_m, px_bytes), (&b_hull, l.hull_slots as u64 * 8), (&b_hcount, nb as u64 * 4)])?;
    let packed: &[u32] = bytemuck::cast_slice(&reads[0]);
    let hull: &[[i32; 2]] = bytemuck::cast_slice(&reads[1]);
    let counts: &[u32] = bytemuck::cast_slice(&reads[2]);

    let mut out = Vec::with_capacity(plan.len());
    for (bi, p) in plan.iter().enumerate() {
        let info = &l.infos[bi];
        let px = &packed[info.offset as usize..(info.offset + info.width * info.height) as usize];
        let m = GrayImage::from_raw(info.width, info.height, px.iter().map(|&v| (v & 255) as u8).collect());
        let region = GrayImage::from_raw(
            info.width,
            info.height,
            px.iter().map(|&v| if v & 256 != 0 { 255 } else { 0 }).collect(),
        );
        let hm = GrayImage::from_raw(
            info.width,
            info.height,
            px.iter().map(|&v| if v & 512 != 0 { 255 } else { 0 }).collect(),
        );
        let (Some(m), Some(region), Some(hm)) = (m, region, hm) else {
            return Err(Error::Gpu("read-back size mismatch".into()));
        };
        let n = counts[bi] as usize;
        let cap = (4 * info.height + 4) as usize;
        if n > cap {
            return Err(Error::Gpu(format!("box {bi}: hull count {n} over its capacity {cap}")));
        }
        let o = info.hull_offset as usize;
        let verts: Vec<(i32, i32)> = hull[o..o + n].iter().map(|v| (v[0], v[1])).collect();
        out.push(finish(p, ts[bi], m, region, hm, verts));
    }
    Ok(out)
}
