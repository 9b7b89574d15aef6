// Convex hull of I_O's pixel centres and the hull mask I_C, in exact integer arithmetic.
// CPU mirror: src/segment/convex_hull.rs. `row_extremes`: one thread per row; `hull_chain`: one
// thread per box (Andrew's monotone chain over the row extremes in (y, x) order, collinear points
// dropped); `hull_rows`: one thread per row, the exact interval of the row inside the hull;
// `hull_mask`: one thread per pixel, which also packs the outputs M | I_O << 8 | I_C << 9.

// #prelude pass box_info tiles
@group(0) @binding(0) var<uniform> P: BatchPass;
@group(0) @binding(3) var<storage, read> region: array<u32>;
@group(0) @binding(4) var<storage, read_write> extremes: array<vec2<i32>>;  // per row: (left, right), -1 if empty
@group(0) @binding(5) var<storage, read_write> hull: array<vec2<i32>>;      // per box: 4 * height + 4 slots
@group(0) @binding(6) var<storage, read_write> hull_count: array<u32>;
@group(0) @binding(7) var<storage, read_write> packed: array<u32>;          // M in, M | I_O << 8 | I_C << 9 out

@compute @workgroup_size(64)
fn row_extremes(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) li: u32) {
    let rw = row(wid, nwg, li);
    if (!rw.valid) {
        return;
    }
    let b = boxes[rw.bi];
    let y = rw.y;
    let row = b.offset + y * b.width;
    var l = -1;
    var r = -1;
    for (var x = 0u; x < b.width; x = x + 1u) {
        if (region[row + x] != 0u) {
            if (l < 0) {
                l = i32(x);
            }
            r = i32(x);
        }
    }
    extremes[b.row_start + y] = vec2<i32>(l, r);
}

fn cross(o: vec2<i32>, a: vec2<i32>, b: vec2<i32>) -> i32 {
    // |coordinates| < 2^15 keeps every product inside i32.
    return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
}

@compute @workgroup_size(64)
fn hull_chain(@builtin(global_invocation_id) gid: vec3<u32>) {
    let bi = gid.x;
    if (bi >= P.span.n_boxes) {
        return;
    }
    let b = boxes[bi];
    let base = b.hull_offset;
    let h = b.height;
    var npts = 0u;
    var first = vec2<i32>(0, 0);
    for (var y = 0u; y < h; y = y + 1u) {
        let e = extremes[b.row_start + y];
        if (e.x >= 0) {
            if (npts == 0u) {
                first = vec2<i32>(e.x, i32(y));
            }
            npts = npts + select(1u, 2u, e.y != e.x);
        }
    }
    if (npts <= 1u) {
        if (npts == 1u) {
            hull[base] = first;
        }
        hull_count[bi] = npts;
        return;
    }
    var n = 0u;
    // Lower chain: points in (y, x) order.
    for (var y = 0u; y < h; y = y + 1u) {
        let e = extremes[b.row_start + y];
        if (e.x < 0) {
            continue;
        }
        for (var k = 0u; k < 2u; k = k + 1u) {
            if (k == 1u && e.y == e.x) {
                break;
            }
            let p = vec2<i32>(select(e.x, e.y, k == 1u), i32(y));
            while (n >= 2u && cross(hull[base + n - 2u], hull[base + n - 1u], p) <= 0) {
                n = n - 1u;
            }
            hull[base + n] = p;
            n = n + 1u;
        }
    }
    // Upper chain: the same points in reverse order, skipping the last one.
    let lower = n + 1u;
    var skip = true;
    for (var yy = i32(h) - 1; yy >= 0; yy = yy - 1) {
        let e = extremes[b.row_start + u32(yy)];
        if (e.x < 0) {
            continue;
        }
        for (var k = 0u; k < 2u; k = k + 1u) {
            if (k == 1u && e.y == e.x) {
                break;
            }
            if (skip) {
                skip = false;
                continue;
            }
            let p = vec2<i32>(select(e.y, e.x, k == 1u), yy);
            while (n >= lower && cross(hull[base + n - 2u], hull[base + n - 1u], p) <= 0) {
                n = n - 1u;
            }
            hull[base + n] = p;
            n = n + 1u;
        }
    }
    hull_count[bi] = n - 1u;
}

fn floor_div(a: i32, b: i32) -> i32 {
    let q = a / b;
    if ((a % b != 0) && ((a < 0) != (b < 0))) {
        return q - 1;
    }
    return q;
}

// Per row, the exact interval [lo, hi] of pixel centres inside or on the hull (lo > hi: none).
// Overwrites `extremes`, which `hull_chain` no longer needs.
@compute @workgroup_size(64)
fn hull_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let rw = row(wid, nwg, li);
    if (!rw.valid) {
        return;
    }
    let bi = rw.bi;
    let b = boxes[bi];
    let yu = rw.y;
    let y = i32(yu);
    let n = hull_count[bi];
    let base = b.hull_offset;
    var lo = 0;
    var hi = i32(b.width) - 1;
    if (n == 0u) {
        hi = -1;
    } else if (n == 1u) {
        let v = hull[base];
        if (v.y == y) {
            lo = v.x;
            hi = v.x;
        } else {
            hi = -1;
        }
    } else if (n == 2u) {
        let a = hull[base];
        let c = hull[base + 1u];
        if (a.y == c.y) {
            if (y == a.y) {
                lo = min(a.x, c.x);
                hi = max(a.x, c.x);
            } else {
                hi = -1;
            }
        } else if (y < min(a.y, c.y) || y > max(a.y, c.y)) {
            hi = -1;
        } else {
            // The lattice point of the segment on row y, if any.
            let num = (c.x - a.x) * (y - a.y);
            let den = c.y - a.y;
            if (num % den == 0) {
                lo = a.x + num / den;
                hi = lo;
            } else {
                hi = -1;
            }
        }
    } else {
        for (var i = 0u; i < n; i = i + 1u) {
            let a = hull[base + i];
            let c = hull[base + select(i + 1u, 0u, i + 1u == n)];
            // cross(a, c, (x, y)) = ca * x + cc >= 0
            let ca = -(c.y - a.y);
            let cc = (c.x - a.x) * (y - a.y) + (c.y - a.y) * a.x;
            if (ca == 0) {
                if (cc < 0) {
                    hi = -1;
                }
            } else if (ca > 0) {
                lo = max(lo, -floor_div(cc, ca));
            } else {
                hi = min(hi, floor_div(cc, -ca));
            }
        }
    }
    extremes[b.row_start + yu] = vec2<i32>(lo, hi);
}

@compute @workgroup_size(256)
fn hull_mask(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let bi = p.bi;
    let b = boxes[bi];
    let local = p.local;
    let i = p.i;
    let x = i32(local % b.width);
    let span = extremes[b.row_start + local / b.width];
    let in_hull = x >= span.x && x <= span.y;
    packed[i] = (packed[i] & 255u) | select(0u, 256u, region[i] != 0u) | select(0u, 512u, in_hull);
}
