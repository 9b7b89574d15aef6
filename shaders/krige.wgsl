// Local ordinary kriging of targets listed by the host: per target (x, y, box, n) and its n ≤ k
// neighbours' global point indices. The solve itself is the prelude `krige_solve`.
// Rust mirror of the structs: src/restore/krige_gpu.rs.

// #prelude krige_solve
struct Params {
    n_targets: u32,
    k: u32,
    _pad0: u32,
    _pad1: u32,
}

struct Target {
    x: f32,
    y: f32,
    box_id: u32,
    n: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> boxes: array<BoxVariogram>;
@group(0) @binding(2) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> targets: array<Target>;
@group(0) @binding(4) var<storage, read> neighbours: array<u32>;
@group(0) @binding(5) var<storage, read_write> out: array<Estimate>;

@compute @workgroup_size(64)
fn krige(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let t = (wid.x + wid.y * nwg.x) * 64u + lid;
    if (t >= params.n_targets) {
        return;
    }
    let tg = targets[t];
    let n = min(tg.n, min(params.k, MAXN - 1u));
    if (n == 0u) {
        out[t] = Estimate(0.0, 0.0, NO_NEIGHBOURS, 0u);
        return;
    }
    for (var i = 0u; i < n; i++) {
        nb[i] = neighbours[t * params.k + i];
    }
    out[t] = solve(boxes[tg.box_id], vec2<f32>(tg.x, tg.y), n);
}
