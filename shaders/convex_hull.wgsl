// Convex hull of I_O's pixel centres and the hull mask I_C, in exact integer arithmetic.
// CPU mirror: src/segment/convex_hull.rs. `row_extremes`: one thread per row; `hull_chain`: one
// thread per box (Andrew's monotone chain over the row extremes in (y, x) order, collinear points
// dropped); `hull_mask`: one thread per pixel, which also packs the outputs M | I_O << 8 | I_C << 9.

struct Pass { n_pixels: u32, n_tiles: u32, step: u32, mode: u32, n_steps: u32, value: u32, n_boxes: u32, keep_all: u32 }
struct BoxInfo {
    offset: u32, width: u32, height: u32, tile_start: u32,
    row_start: u32, row_tile_start: u32, hull_offset: u32, t: u32,
    hx0: u32, hy0: u32, hx1: u32, hy1: u32,
    pad0: u32, pad1: u32, pad2: u32, pad3: u32,
}

@group(0) @binding(0) var<uniform> P: Pass;
@group(0) @binding(1) var<storage, read_write> boxes: array<BoxInfo>;
@group(0) @binding(2) var<storage, read_write> tile_box: array<u32>;      // row tiles or pixel tiles
@group(0) @binding(3) var<storage, read_write> region: array<u32>;
@group(0) @binding(4) var<storage, read_write> extremes: array<vec2<i32>>;  // per row: (left, right), -1 if empty
@group(0) @binding(5) var<storage, read_write> hull: array<vec2<i32>>;      // per box: 4 * height + 4 slots
@group(0) @binding(6) var<storage, read_write> hull_count: array<u32>;
@group(0) @binding(7) var<storage, read_write> packed: array<u32>;          // M in, M | I_O << 8 | I_C << 9 out

@compute @workgroup_size(64)
fn row_extremes(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) li: u32) {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= P.n_tiles) {
        return;
    }
    let b = boxes[tile_box[tile]];
    let y = (tile - b.row_tile_start) * 64u + li;
    if (y >= b.height) {
        return;
    }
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
    if (bi >= P.n_boxes) {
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

fn inside(base: u32, n: u32, p: vec2<i32>) -> bool {
    if (n == 0u) {
        return false;
    }
    if (n == 1u) {
        return all(p == hull[base]);
    }
    if (n == 2u) {
        let a = hull[base];
        let b = hull[base + 1u];
        return cross(a, b, p) == 0 && dot(p - a, b - a) >= 0 && dot(p - b, a - b) >= 0;
    }
    for (var i = 0u; i < n; i = i + 1u) {
        let j = select(i + 1u, 0u, i + 1u == n);
        if (cross(hull[base + i], hull[base + j], p) < 0) {
            return false;
        }
    }
    return true;
}

@compute @workgroup_size(256)
fn hull_mask(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= P.n_tiles) {
        return;
    }
    let bi = tile_box[tile];
    let b = boxes[bi];
    let local = (tile - b.tile_start) * 256u + li;
    if (local >= b.width * b.height) {
        return;
    }
    let i = b.offset + local;
    let p = vec2<i32>(i32(local % b.width), i32(local / b.width));
    let in_hull = inside(b.hull_offset, hull_count[bi], p);
    packed[i] = (packed[i] & 255u) | select(0u, 256u, region[i] != 0u) | select(0u, 512u, in_hull);
}
