// Prelude `tiles` (after `pass` and `box_info`): the boxes of a batch packed one after another,
// and the tile of pixels (256 per workgroup, PIXEL_TILE) or rows (64, ROW_TILE) that an invocation
// works on.

// Uniform tables, read at one index by a whole workgroup (a scalar load on a SIMD device such as
// lavapipe, which reads storage buffers lane by lane). A chunk holds at most 1024 boxes and 16384
// tiles (src/gpu/mod.rs, BOX_SLOTS and TILE_SLOTS).
@group(0) @binding(1) var<uniform> boxes: array<BoxInfo, 1024>;
@group(0) @binding(2) var<uniform> tile_box: array<vec4<u32>, 4096>;   // per tile (pixel or row tiles): its box, four a vec4

fn tile_box_at(tile: u32) -> u32 {
    return tile_box[tile >> 2u][tile & 3u];
}

const NO_LABEL: u32 = 0xffffffffu;
// Pixels of a pixel tile and rows of a row tile (src/gpu/batch.rs: PIXEL_TILE, ROW_TILE).
const PIXEL_TILE: u32 = 256u;
const ROW_TILE: u32 = 64u;

// The pixel of this invocation in a 256-pixel tile: its box, its index in the box's crop and in
// the batch; `valid` is false past the last tile or the box's last pixel.
struct Px { valid: bool, bi: u32, local: u32, i: u32 }

fn pixel(wid: vec3<u32>, nwg: vec3<u32>, li: u32) -> Px {
    let tile = P.span.tile_base + wid.x + wid.y * nwg.x;
    if (tile >= P.span.n_tiles) {
        return Px(false, 0u, 0u, 0u);
    }
    let bi = tile_box_at(tile);
    let b = boxes[bi];
    let local = (tile - b.tile_start) * PIXEL_TILE + li;
    return Px(local < b.width * b.height, bi, local, b.offset + local);
}

// The row of this invocation in a 64-row tile: its box and its row y in the box's crop; `valid`
// is false past the last tile or the box's last row.
struct Row { valid: bool, bi: u32, y: u32 }

fn row(wid: vec3<u32>, nwg: vec3<u32>, li: u32) -> Row {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= P.span.n_tiles) {
        return Row(false, 0u, 0u);
    }
    let bi = tile_box_at(tile);
    let y = (tile - boxes[bi].row_tile_start) * ROW_TILE + li;
    return Row(y < boxes[bi].height, bi, y);
}
