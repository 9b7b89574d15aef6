// Prelude `pass`: the per-dispatch uniform of the segmentation shaders at @binding(0).
// Rust mirror: `Pass` in src/segment/gpu.rs (checked against this by its layout test).

// `tile_base`: the first tile of a dispatch over part of the batch (`pixel()` adds it; n_tiles is then
// the end tile); `slot_base`: the first packed pixel of that part (the restoration's per-target
// lists are bound from there).
struct Pass {
    n_pixels: u32, n_tiles: u32, step: u32, mode: u32, n_steps: u32, value: u32, n_boxes: u32, keep_all: u32,
    tile_base: u32, slot_base: u32, pad0: u32, pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Pass;
