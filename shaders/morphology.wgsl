// Erosion (P.dilate = 0) and dilation (P.dilate = 1) of every box's 0/255 mask with that box's element
// of step P.step, on bit rows: the mask packed 32 pixels a word (⌈w/32⌉ words a row, from
// boxes[b].bits_offset), one invocation a word. CPU mirror: src/segment/morphology.rs (which works on
// bit rows too). Pixels outside the crop never block.
// `pack_bits`: mask -> bits_out; `apply_bits`: bits_in -> bits_out, one elementary pass;
// `unpack_bits`: bits_in -> dst (one invocation a pixel).

// #prelude pass box_info tiles

// The uniform: the step of the sequence (its element per box: elem_index[box * n_steps + step])
// and whether the pass dilates. Rust mirror: `MorphPass` in src/segment/gpu.rs.
struct MorphPass { span: Span, step: u32, dilate: u32, n_steps: u32, pad0: u32 }
@group(0) @binding(0) var<uniform> P: MorphPass;
@group(0) @binding(3) var<storage, read> src: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;
@group(0) @binding(5) var<storage, read> bits_in: array<u32>;
@group(0) @binding(6) var<storage, read_write> bits_out: array<u32>;
// Per element row: [j1, j2), two rows a vec4 (a uniform: a workgroup reads one row at a time; the
// batch's distinct elements, at most 8192 rows).
@group(0) @binding(7) var<uniform> elems: array<vec4<i32>, 4096>;
@group(0) @binding(8) var<storage, read> elem_index: array<vec4<u32>>; // per (box, step): first row, height, width

// The bit-row word of this invocation: its box, row y, word j of the row; `valid` is false past
// the last tile or the box's last word.
struct Word { valid: bool, bi: u32, y: u32, j: u32, wpr: u32 }

fn word(wid: vec3<u32>, nwg: vec3<u32>, li: u32) -> Word {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= P.span.n_tiles) {
        return Word(false, 0u, 0u, 0u, 1u);
    }
    let bi = tile_box_at(tile);
    let b = boxes[bi];
    let wpr = (b.width + 31u) / 32u;
    let local = (tile - b.word_tile_start) * 256u + li;
    return Word(local < wpr * b.height, bi, local / wpr, local % wpr, wpr);
}

// The valid bits of word j of a row w px wide.
fn valid_bits(j: u32, w: u32) -> u32 {
    let n = min(w - min(w, 32u * j), 32u);
    return select((1u << n) - 1u, 0xffffffffu, n == 32u);
}

@compute @workgroup_size(256)
fn pack_bits(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    let q = word(wid, nwg, li);
    if (!q.valid) {
        return;
    }
    let b = boxes[q.bi];
    let row = b.offset + q.y * b.width;
    let x0 = 32u * q.j;
    let n = min(b.width - x0, 32u);
    var v = 0u;
    for (var t = 0u; t < n; t = t + 1u) {
        v |= select(0u, 1u << t, src[row + x0 + t] != 0u);
    }
    bits_out[b.bits_offset + q.y * q.wpr + q.j] = v;
}

// Word j of row y of the blocker plane: background for an erosion, foreground for a dilation; 0
// outside the crop (outside never blocks).
fn blocker(b: BoxInfo, wpr: u32, y: u32, j: i32, dilate: bool) -> u32 {
    if (j < 0 || u32(j) >= wpr) {
        return 0u;
    }
    let v = bits_in[b.bits_offset + y * wpr + u32(j)];
    return select(~v, v, dilate) & valid_bits(u32(j), b.width);
}

// The 32 bits from bit r of a, continued by b (a, b consecutive words; r in 0..32).
fn funnel(a: u32, b: u32, r: u32) -> u32 {
    return select((a >> r) | (b << (32u - r)), a, r == 0u);
}

// (lo, hi) shifted right by p (1..=32) as one 64-bit value.
fn shr64(v: vec2<u32>, p: u32) -> vec2<u32> {
    if (p >= 32u) {
        return vec2<u32>(v.y, 0u);
    }
    return vec2<u32>((v.x >> p) | (v.y << (32u - p)), v.y >> p);
}

// Bit x (0..32) of the result: whether any bit x..x+n-1 (n in 1..=32) of the 64-bit x is set
// (the doubling of src/segment/morphology.rs's run lengths; bits up to 62 are read).
fn run_or(x: vec2<u32>, n: u32) -> u32 {
    var y = x;
    var p = 1u;
    loop {
        if (p * 2u > n) {
            break;
        }
        y = y | shr64(y, p);
        p = p * 2u;
    }
    if (n > p) {
        y = y | shr64(y, n - p);
    }
    return y.x;
}

// Bit x of the result: whether row y of the blocker plane has a blocker at any column
// 32·j + x + a0 + t, 0 ≤ t < len (a span of the element, shifted to the anchor).
fn span_blocked(b: BoxInfo, wpr: u32, y: u32, j: u32, a0: i32, len: u32, dilate: bool) -> u32 {
    var acc = 0u;
    for (var t0 = 0u; t0 < len; t0 = t0 + 32u) {
        let s = a0 + i32(t0);
        let q = i32(j) + (s >> 5u);
        let r = u32(s & 31);
        let w0 = blocker(b, wpr, y, q, dilate);
        let w1 = blocker(b, wpr, y, q + 1, dilate);
        let w2 = blocker(b, wpr, y, q + 2, dilate);
        acc |= run_or(vec2<u32>(funnel(w0, w1, r), funnel(w1, w2, r)), min(len - t0, 32u));
    }
    return acc;
}

@compute @workgroup_size(256)
fn apply_bits(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) li: u32) {
    let q = word(wid, nwg, li);
    if (!q.valid) {
        return;
    }
    let b = boxes[q.bi];
    let dilate = P.dilate == 1u;
    let e = elem_index[q.bi * P.n_steps + P.step];
    let r = i32(e.y / 2u);
    let c = i32(e.z / 2u);
    var blocked = 0u;
    for (var i = 0; i < i32(e.y); i = i + 1) {
        let yy = i32(q.y) + i - r;
        let er = e.x + u32(i);
        let pair = elems[er >> 1u];
        let span = select(pair.xy, pair.zw, (er & 1u) == 1u);
        if (yy < 0 || yy >= i32(b.height) || span.x >= span.y) {
            continue;
        }
        blocked |= span_blocked(b, q.wpr, u32(yy), q.j, span.x - c, u32(span.y - span.x), dilate);
    }
    // Erosion keeps foreground where no span holds background; dilation is the dual.
    bits_out[b.bits_offset + q.y * q.wpr + q.j] = select(~blocked, blocked, dilate) & valid_bits(q.j, b.width);
}

@compute @workgroup_size(256)
fn unpack_bits(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let b = boxes[p.bi];
    let wpr = (b.width + 31u) / 32u;
    let x = p.local % b.width;
    let y = p.local / b.width;
    let v = bits_in[b.bits_offset + y * wpr + x / 32u];
    dst[p.i] = select(0u, 255u, ((v >> (x % 32u)) & 1u) != 0u);
}
