// Prelude `box_info`: the per-box record of a packed batch, declared here once for every shader
// that binds the boxes (the `tiles` prelude, and restore_prep, which reads offset, width and height).
// Rust mirror: `BoxInfo` in src/gpu/batch.rs (checked against this by its layout test).

struct BoxInfo {
    offset: u32, width: u32, height: u32, tile_start: u32,
    row_start: u32, row_tile_start: u32, hull_offset: u32, t: u32,
    hx0: u32, hy0: u32, hx1: u32, hy1: u32,
    out_word: u32, bits_offset: u32, word_tile_start: u32, pad3: u32,
    // out_word: the box's first word in `pack`'s output; bits_offset, word_tile_start: its first
    // word and word tile of the morphology's bit rows
}
