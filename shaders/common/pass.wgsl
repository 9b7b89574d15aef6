// Prelude `pass`: the per-dispatch uniform of the segmentation shaders at @binding(0).
// Rust mirror: `Pass` in src/segment/gpu.rs (checked against this by its layout test).

struct Pass { n_pixels: u32, n_tiles: u32, step: u32, mode: u32, n_steps: u32, value: u32, n_boxes: u32, keep_all: u32 }

@group(0) @binding(0) var<uniform> P: Pass;
