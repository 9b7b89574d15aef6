// Prelude `krige_solve`: local ordinary kriging of one target, shared by the kriging kernels (the
// including shader declares `points: array<vec4<f32>>`: x px, y px, z mm centred on the box's mean).
//
// `solve` builds and solves the (n+1)x(n+1) bordered system in f32, γ divided by the box's
// normaliser s. The CPU path (`krige_one` in src/restore/kriging.rs, f64) first solves the reduced
// (n-1)x(n-1) system by LDLᵀ and falls back to LU on the bordered system only when that one is not
// clearly positive definite; this always runs LU with partial pivoting on the bordered system, with
// the CPU's ill-conditioning rule (smallest pivot under PIVOT_RATIO of the largest), regularisation
// ladder and mean fallback. Both forms give the same weights and variance up to rounding.
//
// f32 cannot decide ill-conditioning exactly as the f64 reference does: a target whose
// unregularised pivot ratio is under F64_CHECK_RATIO (1e-4, a condition number over ~1e4) is
// flagged F64_CHECK, and the host re-solves it in f64, so that both paths regularise the same
// targets and agree to 0.05 mm; well-conditioned systems (nearly all) stay on the device.
// Rust mirror of BoxVariogram: src/restore/chain_gpu.rs.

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

struct BoxVariogram {
    model: u32,     // 0 spherical, 1 exponential, 2 gaussian, 3 linear, 4 power
    out_base: u32,  // krige_chain: index of the box's first target in the compact output
    _pad1: u32,
    _pad2: u32,
    p: vec4<f32>,   // p0, p1, p2 (PyKrige order), s (normaliser, mm²)
}

struct Estimate {
    value: f32,     // centred, mm
    variance: f32,  // mm²
    flags: u32,
    n: u32,
}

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


// The estimate at q from the n neighbours in nb[] (indices into `points`, which the including
// shader declares: vec4 (x px, y px, z − centre mm, _)), in the box's variogram v.
fn solve(v: BoxVariogram, q: vec2<f32>, n: u32) -> Estimate {
    let s = v.p.w;
    let inv_s = 1.0 / s;
    for (var i = 0u; i < n; i++) {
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
        return Estimate(mean / f32(n), vm / f32(n) * s, flags | FALLBACK_MEAN, n);
    }
    var est = 0.0;
    var var_ = x[n];
    for (var i = 0u; i < n; i++) {
        est += x[i] * points[nb[i]].z;
        var_ += x[i] * b0[i];
    }
    return Estimate(est, max(var_ * s, 0.0), flags, n);
}
