// Prelude `krige_solve` of `krige_chain.wgsl` (whose generated `solve_k` solves each target): the
// flags, the per-box variogram and the models' γ. Rust mirror of BoxVariogram: src/restore/chain_gpu.rs.
//
// The device solves in f32 and leaves to the host (the f64 CPU solve, flag F64_CHECK) every target
// whose reduced system is not clearly well conditioned: a pivot not positive, or the smallest pivot
// under F64_CHECK_RATIO of the largest (a condition number over about 1e4, where f32 could not
// decide regularisation as the f64 reference does, or stay within 0.05 mm of it). The host's solve
// regularises and falls back to the mean as the CPU path does; nearly all targets stay on the device.

const ESTIMATED: u32 = 2u;
const NO_NEIGHBOURS: u32 = 4u;
const F64_CHECK: u32 = 64u;     // the host re-solves this target in f64
const F64_CHECK_RATIO: f32 = 1e-4;

struct BoxVariogram {
    model: u32,     // 0 spherical, 1 exponential, 2 gaussian, 3 linear, 4 power
    out_base: u32,  // krige_chain: index of the box's first target in the compact output
    tile_start: u32, // krige_chain: the box's first target tile
    n_targets: u32,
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

// γ(h) of model `model` with parameters p (BoxVariogram.p; nugget included for h > 0; 0 at h = 0),
// in mm². `krige_chain` passes a pipeline constant for `model`, so only that model's code remains.
fn gamma_of(model: u32, p: vec4<f32>, h: f32) -> f32 {
    if (h <= 0.0) {
        return 0.0;
    }
    let p0 = p.x;
    let p1 = p.y;
    let p2 = p.z;
    switch model {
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
