// Connected components by union-find over every box at once. Pixels whose mask value equals P.value
// take part; P.mode = 8 links diagonals too. Roots are linked larger-under-smaller with atomicMin, so
// a component's root is its first pixel in raster order (as on the CPU).
// CPU mirror: src/segment/components.rs (label_components).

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
@group(0) @binding(4) var<storage, read_write> parent: array<atomic<u32>>;

fn find(x0: u32) -> u32 {
    var x = x0;
    loop {
        let p = atomicLoad(&parent[x]);
        if (p == x) {
            break;
        }
        x = p;
    }
    return x;
}

fn unite(a0: u32, b0: u32) {
    var a = a0;
    var b = b0;
    loop {
        a = find(a);
        b = find(b);
        if (a == b) {
            break;
        }
        if (a < b) {
            let t = a;
            a = b;
            b = t;
        }
        let old = atomicMin(&parent[a], b);
        if (old == a) {
            break;
        }
        // Someone linked `a` first: unite what it points to with `b`.
        a = old;
    }
}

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
fn uf_init(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let i = p.i;
    atomicStore(&parent[i], select(NO_LABEL, i, src[i] == P.value));
}

@compute @workgroup_size(256)
fn uf_merge(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let b = boxes[p.bi];
    let local = p.local;
    let i = p.i;
    if (src[i] != P.value) {
        return;
    }
    let x = local % b.width;
    let y = local / b.width;
    if (x > 0u && src[i - 1u] == P.value) {
        unite(i, i - 1u);
    }
    if (y > 0u) {
        let up = i - b.width;
        if (src[up] == P.value) {
            unite(i, up);
        }
        if (P.mode == 8u) {
            if (x > 0u && src[up - 1u] == P.value) {
                unite(i, up - 1u);
            }
            if (x + 1u < b.width && src[up + 1u] == P.value) {
                unite(i, up + 1u);
            }
        }
    }
}

@compute @workgroup_size(256)
fn uf_compress(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let i = p.i;
    if (atomicLoad(&parent[i]) != NO_LABEL) {
        atomicStore(&parent[i], find(i));
    }
}
