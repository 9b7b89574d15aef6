// #prelude pass box_info tiles prep_summary
// k nearest neighbours of every target of every box of a batch (packed layout), the same lists
// in the same order as the CPU (`Prepared::knn_target` in src/restore/mod.rs): nearest first, ties
// by local point rank, within the radius (inclusive). Slot s of box b handles its targets
// RUN·s .. RUN·s + RUN − 1 in turn: as on the CPU, a target just right of the previous one starts
// its scan at the distance that the previous one's nearest neighbour leaves possible.
//
// One dispatch per window of boxes whose lists are bound together (its span's tiles; the binding
// starts at list element P.slot_base). The uniform `KnnPass`: `k` (1..=32); `r2_floor` = floor(r²)
// px² as an integer (the CPU's `d2 <= r*r` in f64 on integer d² is `d2 <= floor(r*r)`), 0x7f800000
// for no radius (above every d² of a crop under 16384 px a side); `n_offsets` = the offset table's
// length.
//
// First the offset scan: the CPU's table (dx, dy, d²) in (d², dy, dx) order up to 24 px (a uniform:
// lavapipe gathers uniform arrays with vector loads, storage ones lane by lane), which on
// a row-major crop is (d², rank) order, so hits come sorted. It is conclusive when k were found or
// the radius ends inside the table; otherwise the pixels beyond the table are searched ring by
// ring, with sorted insertion by (d², rank) after the hits (they all lie within the table, so
// nearer), until no pixel left could enter the list: the CPU's bucket fallback, on the pixel map.
// Rust mirror: src/restore/knn_gpu.rs (its layout test checks the structs and bindings).

struct KnnPass { span: Span, k: u32, r2_floor: u32, n_offsets: u32, slot_base: u32 }
@group(0) @binding(0) var<uniform> P: KnnPass;

@group(0) @binding(3) var<storage, read> summary: array<PrepSummary>;
@group(0) @binding(4) var<storage, read> map: array<u32>;          // per packed pixel: rank in I_V or NO_LABEL
@group(0) @binding(5) var<storage, read> targets: array<u32>;      // offset + s: local pixel of target s
// The offset table, P.n_offsets entries: (dx + 128) | (dy + 128) << 8 | d² << 16, four a vec4.
@group(0) @binding(6) var<uniform> offsets: array<vec4<u32>, 512>;
@group(0) @binding(7) var<storage, read_write> neighbours: array<u32>; // (offset + s) * k + j − P.slot_base: rank
@group(0) @binding(8) var<storage, read_write> n_found: array<u32>;    // offset + s

const MAX_K: u32 = 32u;

// Entry i of the offset table: (dx, dy, d²).
fn off_at(i: u32) -> vec3<i32> {
    let e = offsets[i >> 2u][i & 3u];
    return vec3<i32>(i32(e & 255u) - 128, i32((e >> 8u) & 255u) - 128, i32(e >> 16u));
}
fn off_d2(i: u32) -> u32 {
    return offsets[i >> 2u][i & 3u] >> 16u;
}
// Consecutive targets per invocation (see `knn`). 8 is what the equality tests hold: on lavapipe,
// runs of 12 or more gave wrong lists for some targets (not understood yet, docs/gpu.md).
const RUN: u32 = 8u;

// The sorted list of one target (d² px², rank), for the search past the table only (the scan's
// hits come sorted and go straight to the output).
var<private> best_d2: array<u32, 32>;
var<private> best_rank: array<u32, 32>;
// d² of the current target's nearest neighbour.
var<private> first_d2: u32;

// Inserts (d2, r) into the sorted list of `len` entries kept to at most k; returns the new length.
fn insert_sorted(len: u32, k: u32, d2: u32, r: u32) -> u32 {
    var n = len;
    if (n == k) {
        let ld = best_d2[k - 1u];
        if (d2 > ld || (d2 == ld && r > best_rank[k - 1u])) {
            return n;
        }
    } else {
        n = n + 1u;
    }
    var p = n - 1u;
    loop {
        if (p == 0u) { break; }
        let qd = best_d2[p - 1u];
        if (!(qd > d2 || (qd == d2 && best_rank[p - 1u] > r))) { break; }
        best_d2[p] = qd;
        best_rank[p] = best_rank[p - 1u];
        p = p - 1u;
    }
    best_d2[p] = d2;
    best_rank[p] = r;
    return n;
}

// Tries pixel (x, y) of box b for target (tx, ty): a point beyond the table and within the radius
// goes into the sorted list; returns the list's length.
fn ring_pixel(b: BoxInfo, x: i32, y: i32, tx: i32, ty: i32, len: u32, k: u32, r2: u32, table_d2: u32) -> u32 {
    if (x < 0 || y < 0 || x >= i32(b.width) || y >= i32(b.height)) { return len; }
    let r = map[b.offset + u32(y) * b.width + u32(x)];
    if (r == NO_LABEL) { return len; }
    let dx = u32(abs(x - tx));
    let dy = u32(abs(y - ty));
    let d2 = dx * dx + dy * dy;
    if (d2 <= table_d2 || d2 > r2) { return len; }
    return insert_sorted(len, k, d2, r);
}

@compute @workgroup_size(256)
fn knn(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_index) li: u32) {
    let px = pixel(wid, nwg, li);
    if (!px.valid) { return; }
    let s = summary[px.bi];
    if (px.local * RUN >= s.n_targets) { return; }
    let b = boxes[px.bi];
    let k = clamp(P.k, 1u, MAX_K);
    // A run of RUN consecutive targets per invocation, each scan starting where the previous
    // target's nearest neighbour says this one's can be (the CPU's hint, same lists).
    var prev = NO_LABEL;
    var prev_d2 = 0u;
    for (var i = 0u; i < RUN; i = i + 1u) {
        let si = px.local * RUN + i;
        if (si >= s.n_targets) { break; }
        let t = targets[b.offset + si];
        var min_d2 = 0u;
        if (t % b.width > 0u && prev == t - 1u && prev_d2 > 1u) {
            // The triangle inequality: d ≥ d_prev − 1; a margin for f32's sqrt.
            let r = sqrt(f32(prev_d2)) - 1.0;
            min_d2 = u32(max(floor(r * r - 0.5), 0.0));
        }
        let slot = b.offset + si;
        let ob = slot * k - P.slot_base;
        let len = knn_one(b, s.n_points, k, P.r2_floor, t, min_d2, ob);
        n_found[slot] = len;
        for (var j = len; j < k; j = j + 1u) {
            neighbours[ob + j] = NO_LABEL;
        }
        prev = select(NO_LABEL, t, len > 0u);
        prev_d2 = first_d2;
    }
}

// The first offset of the table at least `d2` away (the table is sorted by d²).
fn first_offset(d2: u32, n_off: u32) -> u32 {
    var lo = 0u;
    var hi = n_off;
    while (lo < hi) {
        let mid = (lo + hi) / 2u;
        if (off_d2(mid) < d2) { lo = mid + 1u; } else { hi = mid; }
    }
    return lo;
}

// The offset scan of target (tx, ty) of box b from table entry `i0`, within r2: hits in (d², rank)
// order, at most k, into neighbours[ob..] (or, with `keep`, into best_d2/best_rank); returns how
// many. Sets first_d2.
fn scan(b: BoxInfo, k: u32, r2: u32, tx: i32, ty: i32, i0: u32, ob: u32, keep: bool) -> u32 {
    let n_off = P.n_offsets;
    var len = 0u;
    for (var i = i0; i < n_off && len < k; i = i + 1u) {
        let o = off_at(i);
        if (u32(o.z) > r2) { break; }
        let x = tx + o.x;
        let y = ty + o.y;
        if (x < 0 || y < 0 || x >= i32(b.width) || y >= i32(b.height)) { continue; }
        let r = map[b.offset + u32(y) * b.width + u32(x)];
        if (r != NO_LABEL) {
            if (len == 0u) { first_d2 = u32(o.z); }
            if (keep) {
                best_d2[len] = u32(o.z);
                best_rank[len] = r;
            } else {
                neighbours[ob + len] = r;
            }
            len = len + 1u;
        }
    }
    return len;
}

// The neighbours of target pixel t of box b into neighbours[ob..ob + k]; returns how many. `min_d2`:
// no point lies nearer (px²), so the scan starts there.
fn knn_one(b: BoxInfo, n_points: u32, k: u32, r2: u32, t: u32, min_d2: u32, ob: u32) -> u32 {
    let tx = i32(t % b.width);
    let ty = i32(t / b.width);
    first_d2 = 0u;
    if (n_points == 0u) {
        return 0u;
    }
    let n_off = P.n_offsets;
    let i0 = first_offset(min_d2, n_off);
    var len = scan(b, k, r2, tx, ty, i0, ob, false);
    // Not conclusive: the table held fewer than k and the radius reaches past it. Then the scan
    // again into the sorted list, and the pixels beyond the table, ring by ring (Chebyshev distance q
    // from 17 on: nearer rings lie within the table, or within min_d2): after ring q every pixel
    // not visited lies at d² ≥ (q + 1)², so the search stops once the list is full with its k-th
    // d² below that, or the radius ends.
    let table_d2 = off_d2(n_off - 1u);
    if (len < k && r2 >= table_d2) {
        len = scan(b, k, r2, tx, ty, i0, ob, true);
        let max_q = max(b.width, b.height);
        // Ring q holds no pixel nearer than q² and none farther than 2q²: rings wholly inside
        // min_d2 are empty (floored: f32's sqrt may only make the start earlier).
        let q0 = max(17u, u32(floor(sqrt(f32(min_d2) / 2.0))));
        for (var q = q0; q <= max_q; q = q + 1u) {
            let qi = i32(q);
            for (var e = -qi; e <= qi; e = e + 1) {
                len = ring_pixel(b, tx + e, ty - qi, tx, ty, len, k, r2, table_d2);
                len = ring_pixel(b, tx + e, ty + qi, tx, ty, len, k, r2, table_d2);
                if (e > -qi && e < qi) {
                    len = ring_pixel(b, tx - qi, ty + e, tx, ty, len, k, r2, table_d2);
                    len = ring_pixel(b, tx + qi, ty + e, tx, ty, len, k, r2, table_d2);
                }
            }
            let next = (q + 1u) * (q + 1u);
            if (next > r2 || (len == k && best_d2[k - 1u] < next)) { break; }
        }
        first_d2 = select(0u, best_d2[0], len > 0u);
        for (var j = 0u; j < len; j = j + 1u) {
            neighbours[ob + j] = best_rank[j];
        }
    }
    return len;
}
