// Hole filling: background components (4-connected, labelled by components.wgsl with label 0)
// that touch the crop border stay background; the others become foreground.
// CPU mirror: src/segment/hole_fill.rs.

// #prelude pass box_info tiles
@group(0) @binding(0) var<uniform> P: BatchPass;
@group(0) @binding(3) var<storage, read> src: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;
@group(0) @binding(5) var<storage, read> labels: array<u32>;
@group(0) @binding(6) var<storage, read_write> border: array<atomic<u32>>;   // per label, zeroed

@compute @workgroup_size(256)
fn mark_border(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let b = boxes[p.bi];
    let local = p.local;
    let x = local % b.width;
    let y = local / b.width;
    let l = labels[p.i];
    if (l != NO_LABEL && (x == 0u || y == 0u || x + 1u == b.width || y + 1u == b.height)) {
        atomicStore(&border[l], 1u);
    }
}

@compute @workgroup_size(256)
fn fill(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let i = p.i;
    let l = labels[i];
    var v = src[i];
    if (l != NO_LABEL && atomicLoad(&border[l]) == 0u) {
        v = 255u;
    }
    dst[i] = v;
}
