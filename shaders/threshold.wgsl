// Binary mask of M > t per box (t from the Otsu selection). CPU mirror: src/segment/otsu.rs (threshold).

// #prelude pass box_info tiles
@group(0) @binding(0) var<uniform> P: BatchPass;
@group(0) @binding(3) var<storage, read> m: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(256)
fn threshold(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    dst[p.i] = select(0u, 255u, m[p.i] > boxes[p.bi].t);
}
