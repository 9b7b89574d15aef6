// The main region I_O: the largest 8-connected foreground component of each box (labels from
// components.wgsl with P.value = 255, P.mode = 8); ties go to the smallest root, i.e. the component
// met first in raster order. P.keep_all = 1 keeps every component.
// CPU mirror: src/segment/components.rs (main_region).

struct Pass { n_pixels: u32, n_tiles: u32, step: u32, mode: u32, n_steps: u32, value: u32, n_boxes: u32, keep_all: u32 }
struct BoxInfo {
    offset: u32, width: u32, height: u32, tile_start: u32,
    row_start: u32, row_tile_start: u32, hull_offset: u32, t: u32,
    hx0: u32, hy0: u32, hx1: u32, hy1: u32,
    pad0: u32, pad1: u32, pad2: u32, pad3: u32,
}

const NO_LABEL: u32 = 0xffffffffu;

@group(0) @binding(0) var<uniform> P: Pass;
@group(0) @binding(1) var<storage, read_write> boxes: array<BoxInfo>;
@group(0) @binding(2) var<storage, read_write> tile_box: array<u32>;
@group(0) @binding(3) var<storage, read_write> src: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;
@group(0) @binding(5) var<storage, read_write> labels: array<u32>;
@group(0) @binding(6) var<storage, read_write> area: array<atomic<u32>>;    // per label, zeroed
@group(0) @binding(7) var<storage, read_write> best: array<atomic<u32>>;    // per box: max area (0), best root (MAX)

// The pixel of this invocation: its box, its index in the box's crop and in the batch.
struct Px { valid: bool, bi: u32, local: u32, i: u32 }

fn pixel(wid: vec3<u32>, nwg: vec3<u32>, li: u32) -> Px {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= P.n_tiles) {
        return Px(false, 0u, 0u, 0u);
    }
    let bi = tile_box[tile];
    let b = boxes[bi];
    let local = (tile - b.tile_start) * 256u + li;
    return Px(local < b.width * b.height, bi, local, b.offset + local);
}

@compute @workgroup_size(256)
fn count_area(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (p.valid && labels[p.i] != NO_LABEL) {
        atomicAdd(&area[labels[p.i]], 1u);
    }
}

@compute @workgroup_size(256)
fn box_max(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (p.valid && labels[p.i] == p.i) {
        atomicMax(&best[p.bi * 2u], atomicLoad(&area[p.i]));
    }
}

@compute @workgroup_size(256)
fn box_best(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (p.valid && labels[p.i] == p.i && atomicLoad(&area[p.i]) == atomicLoad(&best[p.bi * 2u])) {
        atomicMin(&best[p.bi * 2u + 1u], p.i);
    }
}

@compute @workgroup_size(256)
fn select_region(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    if (P.keep_all == 1u) {
        dst[p.i] = src[p.i];
    } else {
        dst[p.i] = select(0u, 255u, labels[p.i] != NO_LABEL && labels[p.i] == atomicLoad(&best[p.bi * 2u + 1u]));
    }
}
