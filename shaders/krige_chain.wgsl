// Local ordinary kriging inside the device chain: the targets, points and neighbour lists that
// `restore_prep` and `knn` left on the device, in the batch's packed layout (box b's slots at
// boxes[b].offset ..). One invocation per target: the dispatch runs over target tiles (256 targets
// of one box each, box b's from vgs[b].tile_start; `tile_box` here maps target tiles to boxes), so
// that no workgroup runs the solve for pixels that are not targets. Output per target, compact over
// the batch at the box's `out_base` + s: (estimate centred on the box's mean mm, variance mm²), and
// its flags byte (4 per word). One dispatch per window of boxes whose lists are bound together
// and model (target tiles P.span.tile_base..P.span.n_tiles, ordered by window, then model; the
// binding starts at list element P.slot_base).
// P.k = SOLVE_K: the solve below is generated for that k (shaders/common/krige_gen.rs).
// Rust side: src/restore/chain_gpu.rs.

// #prelude pass box_info tiles krige_solve

// The uniform: k neighbours a target, and the first list element bound. Rust mirror: `KrigePass`
// in src/restore/chain_gpu.rs.
struct KrigePass { span: Span, k: u32, slot_base: u32, pad0: u32, pad1: u32 }
@group(0) @binding(0) var<uniform> P: KrigePass;
@group(0) @binding(3) var<storage, read> targets: array<u32>;              // local pixel index per slot
@group(0) @binding(4) var<storage, read> points: array<vec4<f32>>;         // per slot: x, y, z − centre
@group(0) @binding(5) var<storage, read> neighbours: array<u32>;           // (slot * k + j − P.slot_base): local rank
@group(0) @binding(6) var<storage, read> n_found: array<u32>;              // per slot
@group(0) @binding(7) var<storage, read> vgs: array<BoxVariogram>;         // per box
@group(0) @binding(8) var<storage, read_write> out: array<vec2<f32>>;
@group(0) @binding(9) var<storage, read_write> out_flags: array<atomic<u32>>;

// The variogram model of every box this dispatch kriges (BoxVariogram.model): one pipeline per
// model, so that γ is straight arithmetic (a run-time switch would run every model's branch on a
// SIMD device that masks both sides of a branch, as lavapipe does).
override MODEL: u32 = 0u;

var<private> vp: vec4<f32>;     // the current box's BoxVariogram.p
var<private> inv_s: f32;        // 1 / its normaliser

// γ/s at pixel offset d.
fn gam(d: vec2<i32>) -> f32 {
    return gamma_of(MODEL, vp, sqrt(f32(dot(d, d)))) * inv_s;
}

// The solve's result and flags: F64_CHECK where the host must re-solve (see the prelude).
fn finish_solve(v: BoxVariogram, est: f32, vr: f32, ok: bool, dmin: f32, dmax: f32, n: u32) -> Estimate {
    let finite = abs(est) <= 3.4e38 && abs(vr) <= 3.4e38;
    let check = !ok || dmin < F64_CHECK_RATIO * dmax || !finite;
    return Estimate(est, max(vr * v.p.w, 0.0), select(ESTIMATED, ESTIMATED | F64_CHECK, check), n);
}

// #generate solve_k

@compute @workgroup_size(256)
fn krige_chain(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    let tile = P.span.tile_base + wid.x + wid.y * nwg.x;
    if (tile >= P.span.n_tiles) {
        return;
    }
    let bi = tile_box_at(tile);
    let v = vgs[bi];
    let s = (tile - v.tile_start) * 256u + li;
    if (s >= v.n_targets) {
        return;
    }
    let b = boxes[bi];
    let slot = b.offset + s;
    let o = v.out_base + s;
    let n = min(n_found[slot], SOLVE_K);
    var e = Estimate(0.0, 0.0, NO_NEIGHBOURS, 0u);
    if (n > 0u) {
        let t = targets[slot];
        let q = vec2<i32>(i32(t % b.width), i32(t / b.width));
        e = solve_k(v, q, b.offset, slot * P.k - P.slot_base, n);
    }
    out[o] = vec2<f32>(e.value, e.variance);
    atomicOr(&out_flags[o / 4u], (e.flags & 255u) << (8u * (o % 4u)));
}
