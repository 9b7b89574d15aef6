// One elementary erosion (P.mode = 0) or dilation (P.mode = 1) of every box's 0/255 mask with that
// box's element of step P.step. CPU mirror: src/segment/morphology.rs (morph_runs, morph_free).
// `runs`: one thread per row; `apply`: one thread per pixel. Pixels outside the crop never block.

// #prelude pass tiles
@group(0) @binding(3) var<storage, read> src: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;
@group(0) @binding(5) var<storage, read_write> runs: array<u32>;
// Per element row: [j1, j2), two rows a vec4 (a uniform: a workgroup reads one row at a time; the
// batch's distinct elements, at most 8192 rows).
@group(0) @binding(6) var<uniform> elems: array<vec4<i32>, 4096>;
@group(0) @binding(7) var<storage, read> elem_index: array<vec4<u32>>; // per (box, step): first row, height, width

@compute @workgroup_size(64)
fn runs_pass(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let rw = row(wid, nwg, li);
    if (!rw.valid) {
        return;
    }
    let b = boxes[rw.bi];
    let y = rw.y;
    let blocker = select(0u, 255u, P.mode == 1u);
    let row = b.offset + y * b.width;
    var run = 0u;
    for (var x = i32(b.width) - 1; x >= 0; x = x - 1) {
        if (src[row + u32(x)] == blocker) {
            run = 0u;
        } else {
            run = run + 1u;
        }
        runs[row + u32(x)] = run;
    }
}

@compute @workgroup_size(256)
fn apply(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let bi = p.bi;
    let b = boxes[bi];
    let local = p.local;
    let x = i32(local % b.width);
    let y = i32(local / b.width);
    let w = i32(b.width);
    let h = i32(b.height);
    let e = elem_index[bi * P.n_steps + P.step];
    let r = i32(e.y / 2u);
    let c = i32(e.z / 2u);
    var free = true;
    for (var i = 0; i < i32(e.y); i = i + 1) {
        let yy = y + i - r;
        let er = e.x + u32(i);
        let pair = elems[er >> 1u];
        let span = select(pair.xy, pair.zw, (er & 1u) == 1u);
        if (yy < 0 || yy >= h || span.x >= span.y) {
            continue;
        }
        let a = max(x + span.x - c, 0);
        let bb = min(x + span.y - c, w);
        if (a >= bb) {
            continue;
        }
        if (i32(runs[b.offset + u32(yy * w + a)]) < bb - a) {
            free = false;
            break;
        }
    }
    // Erosion keeps foreground where no span holds background; dilation is the dual.
    dst[b.offset + local] = select(0u, 255u, free != (P.mode == 1u));
}
