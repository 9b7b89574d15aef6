// Connected components by union-find over every box at once. Pixels whose mask value equals P.label
// take part; P.connectivity = 8 links diagonals too. Roots are linked larger-under-smaller with atomicMin, so
// a component's root is its first pixel in raster order (as on the CPU).
// `uf_rows` links each horizontal run to its first pixel (one invocation a row, no atomics); then
// `uf_merge` unites only what a run does not already give, by the decision tree of Wu et al.'s scan
// (the up neighbour unless the left and up-left pixels already join the two; for 8: up, else
// up-right with up-left), so that most pixels unite nothing; `uf_compress` points every pixel at its root.
// CPU mirror: src/segment/components.rs (label_components).

// #prelude pass box_info tiles

// The uniform: the mask value labelled (255 for the fruit, 0 for the background of the hole fill)
// and the connectivity (4 or 8). Rust mirror: `UnionFindPass` in src/segment/gpu.rs.
struct UnionFindPass { span: Span, label: u32, connectivity: u32, pad0: u32, pad1: u32 }
@group(0) @binding(0) var<uniform> P: UnionFindPass;
@group(0) @binding(3) var<storage, read> src: array<u32>;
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

@compute @workgroup_size(64)
fn uf_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) li: u32) {
    let rw = row(wid, nwg, li);
    if (!rw.valid) {
        return;
    }
    let b = boxes[rw.bi];
    let row0 = b.offset + rw.y * b.width;
    var start = NO_LABEL;
    for (var x = 0u; x < b.width; x = x + 1u) {
        let i = row0 + x;
        if (src[i] == P.label) {
            start = select(start, i, start == NO_LABEL);
        } else {
            start = NO_LABEL;
        }
        atomicStore(&parent[i], start);
    }
}

@compute @workgroup_size(256)
fn uf_merge(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let b = boxes[p.bi];
    let i = p.i;
    let x = p.local % b.width;
    let y = p.local / b.width;
    if (y == 0u || src[i] != P.label) {
        return;
    }
    // Neighbours above (a up-left, u up, c up-right) and d left; d is already in this run.
    let up = i - b.width;
    let v = P.label;
    let has_u = src[up] == v;
    let has_a = x > 0u && src[up - 1u] == v;
    let has_d = x > 0u && src[i - 1u] == v;
    var first = NO_LABEL;
    var second = NO_LABEL;
    if (P.connectivity == 8u) {
        let has_c = x + 1u < b.width && src[up + 1u] == v;
        if (has_u) {
            first = up;
        } else if (has_c) {
            first = up + 1u;
            second = select(NO_LABEL, up - 1u, has_a);
        } else if (has_a) {
            first = up - 1u;
        }
    } else if (has_u && !(has_d && has_a)) {
        first = up;
    }
    if (first != NO_LABEL) {
        unite(i, first);
    }
    if (second != NO_LABEL) {
        unite(i, second);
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
