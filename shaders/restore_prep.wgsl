// #prelude box_info prep_summary
// Restoration prep, one workgroup (256 invocations) per box of the packed layout: the median of the
// valid depth of I_O (radix select on the f32 bit patterns), I_V (valid depth of I_O within
// outlier_mm of the median) and I_in (I_C less I_V), their compaction in row-major order, and the
// empirical semivariogram's bins (the pairs drawn by the CPU's counter-based hash, binned by the
// CPU's exact integer rule on d²). Every reduction has a fixed order: the output is deterministic.
// Rust mirror: src/restore/prep_gpu.rs (structs and bindings checked by its layout test).

// The batch's restoration options (`PrepParams::new`).
struct PrepParams {
    n_boxes: u32,
    valid_min: u32,    // order key (`key`) of ValidRange::min_mm; valid depth has a key above it
    valid_max: u32,    // order key of ValidRange::max_mm; valid depth has a key below it
    outlier_mm: f32,
    use_outlier: u32,  // 0: no outlier band
    n_lags: u32,       // 1..=64
    max_pairs: u32,    // < 2^31
    seed: u32,         // variogram::seed32
    lag_mode: u32,     // 0: half the diagonal; 1: the thresholds below
    max_d2: u32,       // lag_mode 1: the largest d² inside (px²)
    pad0: u32,
    pad1: u32,
    lag_t: array<vec4<u32>, 16>,  // lag_mode 1: t_b, the smallest d² of bin b (px²)
}

struct LagBin { count: u32, sum_h: f32, sum_g: f32, pad: u32 }

@group(0) @binding(0) var<uniform> R: PrepParams;
@group(0) @binding(1) var<uniform> boxes: array<BoxInfo, 1024>;   // as the `tiles` prelude binds it
@group(0) @binding(2) var<storage, read> m: array<u32>;        // M | I_O << 8 | I_C << 9
@group(0) @binding(3) var<storage, read> depth: array<f32>;    // mm
@group(0) @binding(4) var<storage, read_write> rank_map: array<u32>;
@group(0) @binding(5) var<storage, read_write> points: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> targets: array<u32>;
@group(0) @binding(7) var<storage, read_write> summary: array<PrepSummary>;
@group(0) @binding(8) var<storage, read_write> bins: array<LagBin>;

const WG: u32 = 256u;
const MAX_LAGS: u32 = 64u;
const NONE: u32 = 0xffffffffu;
const IS_POINT: u32 = 1u;
const IS_TARGET: u32 = 2u;
const IS_OUTLIER: u32 = 4u;
const IS_OBSERVED: u32 = 8u;
const IS_REGION: u32 = 16u;
const IS_VALID: u32 = 32u;

var<workgroup> wg_u: u32;
var<workgroup> hist: array<atomic<u32>, 512>;      // two radix histograms (upper, lower middle)
var<workgroup> scan2: array<vec2<u32>, 256>;
var<workgroup> sel: array<u32, 4>;                 // prefix, rank left (upper); same (lower)
var<workgroup> counts: array<atomic<u32>, 8>;
var<workgroup> bbox: array<atomic<u32>, 4>;
var<workgroup> red_a: array<f32, 256>;
var<workgroup> red4_a: array<vec4<f32>, 256>;      // the lag bins' sums, four bins a round
var<workgroup> red4_b: array<vec4<f32>, 256>;
var<workgroup> lag_n: array<atomic<u32>, 64>;

const C_OBSERVED: u32 = 0u;
const C_REGION: u32 = 1u;
const C_VALID: u32 = 2u;
const C_POINTS: u32 = 3u;
const C_TARGETS: u32 = 4u;
const C_OUTLIER: u32 = 5u;

// `v` of invocation 0, uniform across the workgroup.
fn share(li: u32, v: u32) -> u32 {
    workgroupBarrier();
    if (li == 0u) {
        wg_u = v;
    }
    return workgroupUniformLoad(&wg_u);
}

// A u32 whose order is the order of the f32 values (negative values flipped).
fn key(d: f32) -> u32 {
    let b = bitcast<u32>(d);
    return select(b ^ 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}

fn from_key(k: u32) -> f32 {
    return bitcast<f32>(select(~k, k ^ 0x80000000u, (k & 0x80000000u) != 0u));
}

// ValidRange::is_valid, on bit patterns (no reliance on NaN or infinity semantics).
fn is_valid(d: f32) -> bool {
    let b = bitcast<u32>(d);
    if ((b & 0x7f800000u) == 0x7f800000u || (b & 0x7fffffffu) == 0u) {
        return false;
    }
    let k = key(d);
    return k > R.valid_min && k < R.valid_max;
}

// The classes of pixel p of the box at `off` (IS_* bits) given the median.
fn classify(off: u32, p: u32, med: f32) -> u32 {
    let mm = m[off + p];
    var c = 0u;
    if ((mm & 0x200u) != 0u) {
        c |= IS_REGION;
    }
    if ((mm & 0x100u) != 0u) {
        c |= IS_OBSERVED;
        let d = depth[off + p];
        if (is_valid(d)) {
            c |= IS_VALID;
            if (R.use_outlier != 0u && abs(d - med) > R.outlier_mm) {
                c |= IS_OUTLIER;
            } else {
                c |= IS_POINT;
            }
        }
    }
    if ((c & IS_POINT) == 0u && (c & IS_REGION) != 0u) {
        c |= IS_TARGET;
    }
    return c;
}

// One radix-select step: finds, in each of the two histograms, the digit holding the remaining
// rank, and appends it to that prefix. One invocation walks the 256 digits (a prefix sum over the
// workgroup would take 16 barrier rounds, which a SIMD device such as lavapipe pays dearly).
fn select_digit(li: u32) {
    workgroupBarrier();
    if (li == 0u) {
        let k = vec2<u32>(sel[1], sel[3]);
        var below = vec2<u32>(0u);
        var found = vec2<bool>(false);
        for (var d = 0u; d < 256u; d++) {
            let h = vec2<u32>(atomicLoad(&hist[d]), atomicLoad(&hist[256u + d]));
            if (!found.x && k.x < below.x + h.x) {
                sel[0] = (sel[0] << 8u) | d;
                sel[1] = k.x - below.x;
                found.x = true;
            }
            if (!found.y && k.y < below.y + h.y) {
                sel[2] = (sel[2] << 8u) | d;
                sel[3] = k.y - below.y;
                found.y = true;
            }
            below += h;
        }
    }
    workgroupBarrier();
}

fn clear_hist(li: u32) {
    atomicStore(&hist[li], 0u);
    atomicStore(&hist[256u + li], 0u);
}

// The median of the valid depth of I_O (f32, NaN when none; even counts: the two middles averaged),
// and the counts of I_O, I_C and of the valid pixels.
fn median(li: u32, off: u32, npx: u32) -> f32 {
    clear_hist(li);
    if (li < 8u) {
        atomicStore(&counts[li], 0u);
    }
    if (li < 4u) {
        atomicStore(&bbox[li], select(0u, NONE, li < 2u));
    }
    workgroupBarrier();
    var n_obs = 0u;
    var n_reg = 0u;
    var n_val = 0u;
    for (var p = li; p < npx; p += WG) {
        let mm = m[off + p];
        n_reg += (mm >> 9u) & 1u;
        if ((mm & 0x100u) != 0u) {
            n_obs += 1u;
            let d = depth[off + p];
            if (is_valid(d)) {
                n_val += 1u;
                let digit = key(d) >> 24u;
                atomicAdd(&hist[digit], 1u);
                atomicAdd(&hist[256u + digit], 1u);
            }
        }
    }
    atomicAdd(&counts[C_OBSERVED], n_obs);
    atomicAdd(&counts[C_REGION], n_reg);
    atomicAdd(&counts[C_VALID], n_val);
    workgroupBarrier();
    let nv = share(li, atomicLoad(&counts[C_VALID]));
    if (nv == 0u) {
        return bitcast<f32>(0x7fc00000u);
    }
    if (li == 0u) {
        // Ranks (0-based) of the upper and the lower middle.
        sel = array<u32, 4>(0u, nv / 2u, 0u, select(nv / 2u, nv / 2u - 1u, nv % 2u == 0u));
    }
    workgroupBarrier();
    select_digit(li);
    for (var pass_ = 1u; pass_ < 4u; pass_++) {
        let shift = 24u - 8u * pass_;
        clear_hist(li);
        workgroupBarrier();
        let pa = sel[0];
        let pb = sel[2];
        for (var p = li; p < npx; p += WG) {
            if ((m[off + p] & 0x100u) == 0u) {
                continue;
            }
            let d = depth[off + p];
            if (!is_valid(d)) {
                continue;
            }
            let k = key(d);
            let digit = (k >> shift) & 255u;
            if ((k >> (shift + 8u)) == pa) {
                atomicAdd(&hist[digit], 1u);
            }
            if ((k >> (shift + 8u)) == pb) {
                atomicAdd(&hist[256u + digit], 1u);
            }
        }
        workgroupBarrier();
        select_digit(li);
    }
    let hi = from_key(sel[0]);
    if (nv % 2u == 1u) {
        return hi;
    }
    return 0.5 * (from_key(sel[2]) + hi);
}

// Counts the classes, the bounding box of I_V and the centre (mean of I_V depth, f32: the median
// plus the mean of the deviations, summed in a fixed order); writes the summary. Returns the centre.
fn stats(li: u32, bi: u32, off: u32, w: u32, npx: u32, med: f32) -> f32 {
    var np = 0u;
    var nt = 0u;
    var no = 0u;
    var sum = 0.0;
    var lo = vec2<u32>(NONE);
    var hi = vec2<u32>(0u);
    for (var p = li; p < npx; p += WG) {
        let c = classify(off, p, med);
        nt += select(0u, 1u, (c & IS_TARGET) != 0u);
        no += select(0u, 1u, (c & IS_OUTLIER) != 0u);
        if ((c & IS_POINT) != 0u) {
            np += 1u;
            sum += depth[off + p] - med;
            let xy = vec2<u32>(p % w, p / w);
            lo = min(lo, xy);
            hi = max(hi, xy);
        }
    }
    atomicAdd(&counts[C_POINTS], np);
    atomicAdd(&counts[C_TARGETS], nt);
    atomicAdd(&counts[C_OUTLIER], no);
    atomicMin(&bbox[0], lo.x);
    atomicMin(&bbox[1], lo.y);
    atomicMax(&bbox[2], hi.x);
    atomicMax(&bbox[3], hi.y);
    red_a[li] = sum;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (li < s) {
            red_a[li] += red_a[li + s];
        }
        workgroupBarrier();
    }
    let n_points = atomicLoad(&counts[C_POINTS]);
    var centre = 0.0;
    if (n_points > 0u) {
        centre = med + red_a[0] / f32(n_points);
    }
    if (li == 0u) {
        summary[bi] = PrepSummary(
            n_points, atomicLoad(&counts[C_TARGETS]), atomicLoad(&counts[C_OBSERVED]),
            atomicLoad(&counts[C_REGION]), atomicLoad(&counts[C_VALID]), atomicLoad(&counts[C_OUTLIER]),
            med, centre,
            atomicLoad(&bbox[0]), atomicLoad(&bbox[1]), atomicLoad(&bbox[2]), atomicLoad(&bbox[3]),
            0u, 0u, 0u, 0u,
        );
    }
    workgroupBarrier();
    return centre;
}

// Writes rank_map, points and targets in row-major order: each invocation takes a contiguous run of
// the box's pixels, counts its points and targets, and one workgroup prefix sum over the runs gives
// each run its first ranks (a prefix sum per 256 pixels would cost a barrier round per 256, which a
// SIMD device such as lavapipe pays dearly).
fn compact(li: u32, off: u32, w: u32, npx: u32, med: f32, centre: f32) {
    let per = (npx + WG - 1u) / WG;
    let p0 = min(li * per, npx);
    let p1 = min(p0 + per, npx);
    var own = vec2<u32>(0u);
    for (var p = p0; p < p1; p++) {
        let c = classify(off, p, med);
        own += vec2<u32>(select(0u, 1u, (c & IS_POINT) != 0u), select(0u, 1u, (c & IS_TARGET) != 0u));
    }
    scan2[li] = own;
    workgroupBarrier();
    for (var o = 1u; o < WG; o <<= 1u) {
        var t = vec2<u32>(0u);
        if (li >= o) {
            t = scan2[li - o];
        }
        workgroupBarrier();
        scan2[li] += t;
        workgroupBarrier();
    }
    var rp = scan2[li].x - own.x;
    var rt = scan2[li].y - own.y;
    for (var p = p0; p < p1; p++) {
        let c = classify(off, p, med);
        if ((c & IS_POINT) != 0u) {
            rank_map[off + p] = rp;
            points[off + rp] = vec4<f32>(f32(p % w), f32(p / w), depth[off + p] - centre, 0.0);
            rp += 1u;
        } else {
            rank_map[off + p] = NONE;
        }
        if ((c & IS_TARGET) != 0u) {
            targets[off + rt] = p;
            rt += 1u;
        }
    }
    workgroupBarrier();
}

fn lowbias32(x0: u32) -> u32 {
    var x = x0;
    x ^= x >> 16u;
    x *= 0x7feb352du;
    x ^= x >> 15u;
    x *= 0x846ca68bu;
    return x ^ (x >> 16u);
}

// variogram::sample_pair.
fn sample_pair(j: u32, n: u32) -> vec2<u32> {
    let c = j * 2u;
    let i = lowbias32(R.seed ^ c) % n;
    let step = 1u + lowbias32(R.seed ^ (c + 1u)) % (n - 1u);
    return vec2<u32>(i, (i + step) % n);
}

// The 64-bit product a·b as (low, high) words.
fn mul64(a: u32, b: u32) -> vec2<u32> {
    let a0 = a & 0xffffu;
    let a1 = a >> 16u;
    let b0 = b & 0xffffu;
    let b1 = b >> 16u;
    let p00 = a0 * b0;
    let p01 = a0 * b1;
    let p10 = a1 * b0;
    let mid = (p00 >> 16u) + (p01 & 0xffffu) + (p10 & 0xffffu);
    return vec2<u32>((p00 & 0xffffu) | (mid << 16u), a1 * b1 + (p01 >> 16u) + (p10 >> 16u) + (mid >> 16u));
}

fn le64(a: vec2<u32>, b: vec2<u32>) -> bool {
    return a.y < b.y || (a.y == b.y && a.x <= b.x);
}

fn lag_t(b: u32) -> u32 {
    return R.lag_t[b / 4u][b % 4u];
}

// Whether bin b is at or below the pair's lag (variogram::LagRule::bin's test); true at b = 0.
fn at_or_below(b: u32, d2: u32, diag2: u32, rhs: vec2<u32>) -> bool {
    if (R.lag_mode == 0u) {
        return le64(mul64(b * b, diag2), rhs);
    }
    return lag_t(b) <= d2;
}

// variogram::LagRule::bin: the bin of a pair at squared distance d2, NONE outside (0, max lag].
fn lag_bin(d2: u32, diag2: u32) -> u32 {
    if (d2 == 0u) {
        return NONE;
    }
    if (R.lag_mode == 0u && 4u * d2 > diag2) {
        return NONE;
    }
    if (R.lag_mode != 0u && d2 > R.max_d2) {
        return NONE;
    }
    let rhs = mul64(4u * R.n_lags * R.n_lags, d2);
    var lo = 0u;
    var hi = R.n_lags - 1u;
    while (lo < hi) {
        let mid = (lo + hi + 1u) / 2u;
        if (at_or_below(mid, d2, diag2, rhs)) {
            lo = mid;
        } else {
            hi = mid - 1u;
        }
    }
    return lo;
}

var<private> acc_h: array<f32, 64>;
var<private> acc_g: array<f32, 64>;

fn add_pair(off: u32, w: u32, diag2: u32, i: u32, j: u32) {
    let a = points[off + i];
    let b = points[off + j];
    let xa = u32(a.x);
    let ya = u32(a.y);
    let xb = u32(b.x);
    let yb = u32(b.y);
    let dx = i32(xa) - i32(xb);
    let dy = i32(ya) - i32(yb);
    let d2 = u32(dx * dx + dy * dy);
    let bin = lag_bin(d2, diag2);
    if (bin == NONE) {
        return;
    }
    atomicAdd(&lag_n[bin], 1u);
    // The depth itself: the difference of two close f32 values is exact.
    let dz = depth[off + ya * w + xa] - depth[off + yb * w + xb];
    acc_h[bin] += sqrt(f32(d2));
    acc_g[bin] += 0.5 * dz * dz;
}

// The empirical semivariogram of I_V: pair counts (exact), sums of h (px) and of ½Δz² (mm²) per bin,
// each invocation summing its own pairs, then a tree over the invocations.
fn variogram(li: u32, bi: u32, off: u32, w: u32) {
    if (li < MAX_LAGS) {
        atomicStore(&lag_n[li], 0u);
    }
    storageBarrier();
    workgroupBarrier();
    let n = atomicLoad(&counts[C_POINTS]);
    let dx = atomicLoad(&bbox[2]) - atomicLoad(&bbox[0]);
    let dy = atomicLoad(&bbox[3]) - atomicLoad(&bbox[1]);
    let diag2 = dx * dx + dy * dy;
    if (n >= 2u) {
        let sampled = n > 65536u || (n * (n - 1u)) / 2u > R.max_pairs;
        if (sampled) {
            for (var j = li; j < R.max_pairs; j += WG) {
                let ij = sample_pair(j, n);
                add_pair(off, w, diag2, ij.x, ij.y);
            }
        } else {
            for (var i = li; i < n; i += WG) {
                for (var j = i + 1u; j < n; j++) {
                    add_pair(off, w, diag2, i, j);
                }
            }
        }
    }
    workgroupBarrier();
    // Four bins a round of the tree (each bin's sum in the same order as one at a time).
    for (var b0 = 0u; b0 < R.n_lags; b0 += 4u) {
        red4_a[li] = vec4<f32>(acc_h[b0], acc_h[b0 + 1u], acc_h[b0 + 2u], acc_h[b0 + 3u]);
        red4_b[li] = vec4<f32>(acc_g[b0], acc_g[b0 + 1u], acc_g[b0 + 2u], acc_g[b0 + 3u]);
        workgroupBarrier();
        for (var s = WG / 2u; s > 0u; s >>= 1u) {
            if (li < s) {
                red4_a[li] += red4_a[li + s];
                red4_b[li] += red4_b[li + s];
            }
            workgroupBarrier();
        }
        if (li < 4u && b0 + li < R.n_lags) {
            let b = b0 + li;
            bins[bi * MAX_LAGS + b] = LagBin(atomicLoad(&lag_n[b]), red4_a[0][li], red4_b[0][li], 0u);
        }
        workgroupBarrier();
    }
    if (li >= R.n_lags && li < MAX_LAGS) {
        bins[bi * MAX_LAGS + li] = LagBin(0u, 0.0, 0.0, 0u);
    }
}

@compute @workgroup_size(256)
fn prep(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let bi = wid.x + wid.y * nwg.x;
    if (bi >= R.n_boxes) {
        return;
    }
    let b = boxes[bi];
    let npx = share(li, b.width * b.height);
    let med = median(li, b.offset, npx);
    let centre = stats(li, bi, b.offset, b.width, npx, med);
    compact(li, b.offset, b.width, npx, med, centre);
    variogram(li, bi, b.offset, b.width);
}
