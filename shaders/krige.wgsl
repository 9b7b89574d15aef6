// Local ordinary kriging: one invocation solves the (n+1)x(n+1) bordered system of one target,
// for every target of every box of a batch in one dispatch, in f32 (γ divided by the box's
// normaliser s, depth centred on the box's mean). The CPU path (`krige_one` in
// src/restore/kriging.rs, f64) first solves the reduced (n-1)x(n-1) system by LDLᵀ and falls back
// to LU on the bordered system only when that one is not clearly positive definite; this kernel
// always runs the LU with partial pivoting on the bordered system, with the CPU's ill-conditioning
// rule (smallest pivot under PIVOT_RATIO of the largest), regularisation ladder and mean fallback.
// Both forms give the same weights and variance up to rounding.
//
// Inputs: per box its variogram (model id and PyKrige-ordered parameters, s); per data point
// (x, y in px, z in mm centred on its box's mean); per target (x, y, box, n) and its n ≤ k
// neighbours' global point indices (found on the host by the CPU path's grid-bucket search,
// nearest first, so that both paths solve the same systems). Output per target: centred estimate
// (mm), kriging variance (mm²), flags, n. Rust mirror of the structs: src/restore/krige_gpu.rs.
//
// f32 cannot decide ill-conditioning exactly as the f64 reference does: a target whose
// unregularised pivot ratio is under F64_CHECK_RATIO (1e-4, i.e. a condition number over ~1e4) is
// flagged F64_CHECK, and the host re-solves it with `krige_one` in f64, so that both paths
// regularise the same targets and agree to 0.05 mm; well-conditioned systems (nearly all) stay on
// the GPU.

const MAXN: u32 = 33u;          // k ≤ 32, plus the Lagrange row
const ESTIMATED: u32 = 2u;
const NO_NEIGHBOURS: u32 = 4u;
const REGULARISED: u32 = 8u;
const FALLBACK_MEAN: u32 = 32u;
const PIVOT_RATIO: f32 = 1e-7;
const REG_START: f32 = 1e-4;
const REG_STEPS: u32 = 4u;      // 1e-4, 1e-3, 1e-2, 1e-1
const F64_CHECK: u32 = 64u;     // pivot ratio under F64_CHECK_RATIO: the host re-solves in f64
const F64_CHECK_RATIO: f32 = 1e-4;

struct Params {
    n_targets: u32,
    k: u32,
    _pad0: u32,
    _pad1: u32,
}

struct BoxVariogram {
    model: u32,     // 0 spherical, 1 exponential, 2 gaussian, 3 linear, 4 power
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    p: vec4<f32>,   // p0, p1, p2 (PyKrige order), s (normaliser, mm²)
}

struct Target {
    x: f32,
    y: f32,
    box_id: u32,
    n: u32,
}

struct Estimate {
    value: f32,     // centred, mm
    variance: f32,  // mm²
    flags: u32,
    n: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> boxes: array<BoxVariogram>;
@group(0) @binding(2) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> targets: array<Target>;
@group(0) @binding(4) var<storage, read> neighbours: array<u32>;
@group(0) @binding(5) var<storage, read_write> out: array<Estimate>;

// 1 − exp(−x) without cancellation for small x.
fn one_minus_exp_neg(x: f32) -> f32 {
    if (x < 1e-2) {
        return x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0)));
    }
    return 1.0 - exp(-x);
}

// γ(h) of the model (nugget included for h > 0; 0 at h = 0), in mm².
fn gamma(v: BoxVariogram, h: f32) -> f32 {
    if (h <= 0.0) {
        return 0.0;
    }
    let p0 = v.p.x;
    let p1 = v.p.y;
    let p2 = v.p.z;
    switch v.model {
        case 0u: {
            if (h <= p1) {
                let t = h / p1;
                return p0 * (1.5 * t - 0.5 * t * t * t) + p2;
            }
            return p0 + p2;
        }
        case 1u: {
            return p0 * one_minus_exp_neg(h / (p1 / 3.0)) + p2;
        }
        case 2u: {
            let a = p1 * 4.0 / 7.0;
            return p0 * one_minus_exp_neg((h * h) / (a * a)) + p2;
        }
        case 3u: {
            return p0 * h + p1;
        }
        default: {
            return p0 * pow(h, p1) + p2;
        }
    }
}

var<private> a: array<f32, 1089>;   // MAXN * MAXN, row stride MAXN
var<private> b0: array<f32, 33>;
var<private> x: array<f32, 33>;
var<private> perm: array<u32, 33>;
var<private> pivot_ratio: f32;   // smallest / largest |pivot| of the last factorisation
var<private> nb: array<u32, 32>;

fn build(v: BoxVariogram, n: u32, inv_s: f32, delta: f32) {
    for (var i = 0u; i < n; i++) {
        let pi = points[nb[i]];
        a[i * MAXN + i] = -delta;
        for (var j = i + 1u; j < n; j++) {
            let pj = points[nb[j]];
            let d = pi.xy - pj.xy;
            let g = gamma(v, sqrt(dot(d, d))) * inv_s;
            a[i * MAXN + j] = g;
            a[j * MAXN + i] = g;
        }
        a[i * MAXN + n] = 1.0;
        a[n * MAXN + i] = 1.0;
    }
    a[n * MAXN + n] = 0.0;
}

// LU with partial pivoting of the leading m x m block, then the solve of a x = b0. False when a
// pivot is zero or the pivot ratio is under PIVOT_RATIO.
fn lu_solve(m: u32) -> bool {
    for (var i = 0u; i < m; i++) {
        perm[i] = i;
    }
    var pmax = 0.0;
    var pmin = 3.4e38;
    pivot_ratio = 0.0;
    for (var c = 0u; c < m; c++) {
        var best = c;
        var bv = abs(a[perm[c] * MAXN + c]);
        for (var r = c + 1u; r < m; r++) {
            let v = abs(a[perm[r] * MAXN + c]);
            if (v > bv) {
                bv = v;
                best = r;
            }
        }
        if (!(bv > 0.0) || bv > 3.4e38) {
            return false;
        }
        let t = perm[c];
        perm[c] = perm[best];
        perm[best] = t;
        pmax = max(pmax, bv);
        pmin = min(pmin, bv);
        let pr = perm[c] * MAXN;
        let piv = a[pr + c];
        for (var r = c + 1u; r < m; r++) {
            let rr = perm[r] * MAXN;
            let f = a[rr + c] / piv;
            a[rr + c] = f;
            if (f != 0.0) {
                for (var j = c + 1u; j < m; j++) {
                    a[rr + j] -= f * a[pr + j];
                }
            }
        }
    }
    pivot_ratio = pmin / pmax;
    if (pmin < PIVOT_RATIO * pmax) {
        return false;
    }
    for (var i = 0u; i < m; i++) {
        let ri = perm[i] * MAXN;
        var s = b0[perm[i]];
        for (var j = 0u; j < i; j++) {
            s -= a[ri + j] * x[j];
        }
        x[i] = s;
    }
    for (var ii = 0u; ii < m; ii++) {
        let i = m - 1u - ii;
        let ri = perm[i] * MAXN;
        var s = x[i];
        for (var j = i + 1u; j < m; j++) {
            s -= a[ri + j] * x[j];
        }
        x[i] = s / a[ri + i];
    }
    for (var i = 0u; i < m; i++) {
        if (!(abs(x[i]) <= 3.4e38)) {
            return false;
        }
    }
    return true;
}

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
    let v = boxes[tg.box_id];
    let s = v.p.w;
    let inv_s = 1.0 / s;
    let q = vec2<f32>(tg.x, tg.y);
    for (var i = 0u; i < n; i++) {
        nb[i] = neighbours[t * params.k + i];
        let d = points[nb[i]].xy - q;
        b0[i] = gamma(v, sqrt(dot(d, d))) * inv_s;
    }
    b0[n] = 1.0;
    let m = n + 1u;
    var flags = ESTIMATED;
    var delta = 0.0;
    var solved = false;
    for (var attempt = 0u; attempt <= REG_STEPS; attempt++) {
        build(v, n, inv_s, delta);
        let ok = lu_solve(m);
        if (attempt == 0u && pivot_ratio < F64_CHECK_RATIO) {
            // Too ill-conditioned for f32 to decide like the f64 reference (or to be within
            // 0.05 mm of it): the host re-solves this target in f64.
            flags |= F64_CHECK;
        }
        if (ok) {
            solved = true;
            break;
        }
        flags |= REGULARISED;
        delta = select(delta * 10.0, REG_START, attempt == 0u);
    }
    if (!solved) {
        var mean = 0.0;
        var vm = 0.0;
        for (var i = 0u; i < n; i++) {
            mean += points[nb[i]].z;
            vm += b0[i];
        }
        out[t] = Estimate(mean / f32(n), vm / f32(n) * s, flags | FALLBACK_MEAN, n);
        return;
    }
    var est = 0.0;
    var var_ = x[n];
    for (var i = 0u; i < n; i++) {
        est += x[i] * points[nb[i]].z;
        var_ += x[i] * b0[i];
    }
    out[t] = Estimate(est, max(var_ * s, 0.0), flags, n);
}
