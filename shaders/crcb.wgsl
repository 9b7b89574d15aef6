// Cr-Cb chromatic map M = clamp(Cr - Cb, 0, 255), OpenCV's 8-bit RGB2YCrCb fixed point (`crcb`), and
// its shade-normalised form min(255, M * 255 / max(R, G, B, SHADE_FLOOR)) where red leads green,
// else 0 (`crcb_shaded`).
// CPU mirror: src/segment/crcb.rs. One thread per pixel of every crop of the batch.

// #prelude pass
@group(0) @binding(0) var<uniform> P: BatchPass;

@group(0) @binding(1) var<storage, read> rgb: array<u32>;   // r | g << 8 | b << 16
@group(0) @binding(2) var<storage, read_write> m: array<u32>;

const R2Y: i32 = 4899;
const G2Y: i32 = 9617;
const B2Y: i32 = 1868;
const CR_W: i32 = 11682;
const CB_W: i32 = 9241;
const SHIFT: u32 = 14u;
const HALF: i32 = 8192;
const SHADE_FLOOR: i32 = 32;

fn crcb_of(p: u32) -> i32 {
    let r = i32(p & 255u);
    let g = i32((p >> 8u) & 255u);
    let b = i32((p >> 16u) & 255u);
    let y = (r * R2Y + g * G2Y + b * B2Y + HALF) >> SHIFT;
    let delta = 128 << SHIFT;
    let cr = clamp(((r - y) * CR_W + delta + HALF) >> SHIFT, 0, 255);
    let cb = clamp(((b - y) * CB_W + delta + HALF) >> SHIFT, 0, 255);
    return clamp(cr - cb, 0, 255);
}

@compute @workgroup_size(256)
fn crcb(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= P.span.n_pixels) {
        return;
    }
    m[i] = u32(crcb_of(rgb[i]));
}

@compute @workgroup_size(256)
fn crcb_shaded(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= P.span.n_pixels) {
        return;
    }
    let p = rgb[i];
    let r = i32(p & 255u);
    let g = i32((p >> 8u) & 255u);
    let b = i32((p >> 16u) & 255u);
    // Red must lead green: a yellow-green leaf is no fruit.
    if (r <= g) {
        m[i] = 0u;
        return;
    }
    let v = max(max(r, g), max(b, SHADE_FLOOR));
    m[i] = u32(min(crcb_of(p) * 255 / v, 255));
}
