// Connected components by union-find over every box at once. Pixels whose mask value equals P.value
// take part; P.mode = 8 links diagonals too. Roots are linked larger-under-smaller with atomicMin, so
// a component's root is its first pixel in raster order (as on the CPU).
// CPU mirror: src/segment/components.rs (label_components).

// #prelude pass tiles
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
