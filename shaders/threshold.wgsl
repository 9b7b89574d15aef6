// Binary mask of M > t per box (t from the Otsu selection). CPU mirror: src/segment/otsu.rs (threshold).

struct Pass { n_pixels: u32, n_tiles: u32, step: u32, mode: u32, n_steps: u32, value: u32, n_boxes: u32, keep_all: u32 }
struct BoxInfo {
    offset: u32, width: u32, height: u32, tile_start: u32,
    row_start: u32, row_tile_start: u32, hull_offset: u32, t: u32,
    hx0: u32, hy0: u32, hx1: u32, hy1: u32,
    pad0: u32, pad1: u32, pad2: u32, pad3: u32,
}

@group(0) @binding(0) var<uniform> P: Pass;
@group(0) @binding(1) var<storage, read_write> boxes: array<BoxInfo>;
@group(0) @binding(2) var<storage, read_write> tile_box: array<u32>;
@group(0) @binding(3) var<storage, read_write> m: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(256)
fn threshold(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= P.n_tiles) {
        return;
    }
    let b = boxes[tile_box[tile]];
    let local = (tile - b.tile_start) * 256u + li;
    if (local >= b.width * b.height) {
        return;
    }
    let i = b.offset + local;
    dst[i] = select(0u, 255u, m[i] > b.t);
}
