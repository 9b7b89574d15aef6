// The segmentation's read-back, packed: per box, from word boxes[b].out_word, the Cr-Cb map M as
// bytes (4 pixels per word, ceil(n / 4) words), then I_O as bits (32 pixels per word, bit i = pixel
// 32w + i, ceil(n / 32) words), then I_C as bits; n = width * height, pixels row-major. A quarter of
// what the packed u32 masks would move. Host side: `unpack` in src/segment/gpu.rs.

// #prelude pass box_info tiles
@group(0) @binding(0) var<uniform> P: BatchPass;
@group(0) @binding(3) var<storage, read> packed: array<u32>;   // M | I_O << 8 | I_C << 9
@group(0) @binding(4) var<storage, read_write> out: array<u32>;

@compute @workgroup_size(256)
fn pack(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let p = pixel(wid, nwg, li);
    if (!p.valid) {
        return;
    }
    let b = boxes[p.bi];
    let n = b.width * b.height;
    let m_words = (n + 3u) / 4u;
    let bit_words = (n + 31u) / 32u;
    if (p.local % 4u == 0u) {
        var w = 0u;
        for (var j = 0u; j < 4u && p.local + j < n; j++) {
            w |= (packed[p.i + j] & 255u) << (8u * j);
        }
        out[b.out_word + p.local / 4u] = w;
    }
    if (p.local % 32u == 0u) {
        var r = 0u;
        var h = 0u;
        for (var j = 0u; j < 32u && p.local + j < n; j++) {
            let v = packed[p.i + j];
            r |= ((v >> 8u) & 1u) << j;
            h |= ((v >> 9u) & 1u) << j;
        }
        out[b.out_word + m_words + p.local / 32u] = r;
        out[b.out_word + m_words + bit_words + p.local / 32u] = h;
    }
}
