// 256-bin histogram of M per box, counting pixels inside the box's histogram rectangle.
// CPU mirror: src/segment/otsu.rs (histogram). One workgroup per tile of 256 pixels of one box;
// a workgroup-local histogram is added to the box's global one.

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
@group(0) @binding(4) var<storage, read_write> hist: array<atomic<u32>>;

var<workgroup> local_hist: array<atomic<u32>, 256>;

@compute @workgroup_size(256)
fn histogram(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let tile = wid.x + wid.y * nwg.x;
    atomicStore(&local_hist[li], 0u);
    workgroupBarrier();
    var bi = 0u;
    if (tile < P.n_tiles) {
        bi = tile_box[tile];
        let b = boxes[bi];
        let local = (tile - b.tile_start) * 256u + li;
        if (local < b.width * b.height) {
            let x = local % b.width;
            let y = local / b.width;
            if (x >= b.hx0 && x < b.hx1 && y >= b.hy0 && y < b.hy1) {
                atomicAdd(&local_hist[m[b.offset + local]], 1u);
            }
        }
    }
    workgroupBarrier();
    if (tile < P.n_tiles) {
        let c = atomicLoad(&local_hist[li]);
        if (c > 0u) {
            atomicAdd(&hist[bi * 256u + li], c);
        }
    }
}
