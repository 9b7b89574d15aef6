// Prelude `pass`: what every kernel's uniform at @binding(0) starts with, and the uniform of the
// kernels that need nothing more. Each kernel with fields of its own declares its uniform struct
// (a `Span` first, then its named fields) and binds it as `P` itself.
// Rust mirrors: `Span` and `BatchPass` in src/gpu/batch.rs (checked against this by the layout tests).

// The dispatch's part of the batch: its pixels and boxes, and its tiles tile_base..n_tiles
// (`pixel()` adds tile_base; a dispatch over the whole batch has tile_base 0).
struct Span { n_pixels: u32, n_tiles: u32, n_boxes: u32, tile_base: u32 }

// The uniform of a kernel that reads only its span (Cr-Cb, histogram, threshold, hole fill, hull,
// pack).
struct BatchPass { span: Span }
