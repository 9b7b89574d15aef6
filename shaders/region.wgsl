// The main region I_O: the largest 8-connected foreground component of each box (labels from
// components.wgsl with label 255, connectivity 8); ties go to the smallest root, i.e. the component
// met first in raster order. P.keep_all = 1 keeps every component.
// CPU mirror: src/segment/components.rs (main_region).

// #prelude pass box_info tiles

// The uniform: keep_all = 1 keeps every component. Rust mirror: `RegionPass` in src/segment/gpu.rs.
struct RegionPass { span: Span, keep_all: u32, pad0: u32, pad1: u32, pad2: u32 }
@group(0) @binding(0) var<uniform> P: RegionPass;
@group(0) @binding(3) var<storage, read> src: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;
@group(0) @binding(5) var<storage, read> labels: array<u32>;
@group(0) @binding(6) var<storage, read_write> area: array<atomic<u32>>;    // per label, zeroed
@group(0) @binding(7) var<storage, read_write> best: array<atomic<u32>>;    // per box: max area (0), best root (MAX)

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
