// 256-bin histogram of M per box, counting pixels inside the box's histogram rectangle.
// CPU mirror: src/segment/otsu.rs (histogram). One workgroup per tile of 256 pixels of one box;
// a workgroup-local histogram is added to the box's global one.

// #prelude pass box_info tiles
@group(0) @binding(0) var<uniform> P: BatchPass;
@group(0) @binding(3) var<storage, read> m: array<u32>;
@group(0) @binding(4) var<storage, read_write> hist: array<atomic<u32>>;

var<workgroup> local_hist: array<atomic<u32>, 256>;

@compute @workgroup_size(256)
fn histogram(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    atomicStore(&local_hist[li], 0u);
    workgroupBarrier();
    if (p.valid) {
        let b = boxes[p.bi];
        let x = p.local % b.width;
        let y = p.local / b.width;
        if (x >= b.hx0 && x < b.hx1 && y >= b.hy0 && y < b.hy1) {
            atomicAdd(&local_hist[m[p.i]], 1u);
        }
    }
    workgroupBarrier();
    // Every invocation of the workgroup shares the tile, so p.bi is the tile's box even where
    // p.valid is false; a tile past the last one counted nothing.
    let c = atomicLoad(&local_hist[li]);
    if (c > 0u) {
        atomicAdd(&hist[p.bi * 256u + li], c);
    }
}
