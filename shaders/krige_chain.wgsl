// Local ordinary kriging inside the device chain: the targets, points and neighbour lists that
// `restore_prep` and `knn` left on the device, in the batch's packed layout (box b's slots at
// boxes[b].offset ..). One invocation per slot; slot s of box b kriges target s when s is below the
// box's target count. Output per target, compact over the batch at the box's `out_base` + s:
// (estimate centred on the box's mean mm, variance mm²), and its flags byte (4 per word).
// One dispatch per window of boxes whose lists are bound together (P.tile_base..P.n_tiles; the
// binding starts at list element P.slot_base). P.value = k. The solve is the prelude `krige_solve`. Rust side: src/restore/chain_gpu.rs.

// #prelude pass tiles krige_solve
@group(0) @binding(3) var<storage, read> summary: array<array<u32, 16>>;   // field 1: target count
@group(0) @binding(4) var<storage, read> targets: array<u32>;              // local pixel index per slot
@group(0) @binding(5) var<storage, read> points: array<vec4<f32>>;         // per slot: x, y, z − centre
@group(0) @binding(6) var<storage, read> neighbours: array<u32>;           // (slot * k + j − P.slot_base): local rank
@group(0) @binding(7) var<storage, read> n_found: array<u32>;              // per slot
@group(0) @binding(8) var<storage, read> vgs: array<BoxVariogram>;         // per box
@group(0) @binding(9) var<storage, read_write> out: array<vec2<f32>>;
@group(0) @binding(10) var<storage, read_write> out_flags: array<atomic<u32>>;

@compute @workgroup_size(256)
fn krige_chain(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid || p.local >= summary[p.bi][1]) {
        return;
    }
    let b = boxes[p.bi];
    let v = vgs[p.bi];
    let o = v.out_base + p.local;
    let k = P.value;
    let n = min(n_found[p.i], min(k, MAXN - 1u));
    var e = Estimate(0.0, 0.0, NO_NEIGHBOURS, 0u);
    if (n > 0u) {
        for (var j = 0u; j < n; j++) {
            nb[j] = b.offset + neighbours[p.i * k + j - P.slot_base];
        }
        let t = targets[p.i];
        e = solve(v, vec2<f32>(f32(t % b.width), f32(t / b.width)), n);
    }
    out[o] = vec2<f32>(e.value, e.variance);
    atomicOr(&out_flags[o / 4u], (e.flags & 255u) << (8u * (o % 4u)));
}
