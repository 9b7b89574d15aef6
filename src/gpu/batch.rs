//! What every stage of the device chain shares: the packed layout of a batch (its [`BoxInfo`]s
//! and tile tables, built once here) and the [`Recorder`] through which a stage records its
//! dispatches. A stage module (`segment::gpu`, `restore::*_gpu`) records into a recorder and never
//! submits by itself; whoever runs the chain ([`super::chain`], or a stage's own driver when it runs
//! alone) submits the recorder and reads back.

use super::{GpuContext, Kernel};
use crate::error::{Error, Result};
use std::sync::Arc;

/// Pixels of one pixel tile (one workgroup of a pixel kernel): `tiles.wgsl`'s `pixel()`.
pub(crate) const PIXEL_TILE: u32 = 256;
/// Rows of one row tile (one workgroup of a row kernel): `tiles.wgsl`'s `row()`.
pub(crate) const ROW_TILE: u32 = 64;
/// Largest crop side (px) of the GPU path: the packed layout's 14-bit coordinates.
pub(crate) const MAX_SIDE: u32 = 16383;

/// Per-box record shared with the shaders (`BoxInfo` of `shaders/common/box_info.wgsl`): the box's
/// place in the packed layout and its tiles, and the per-stage fields of the segmentation.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct BoxInfo {
    /// First packed pixel of the box.
    pub offset: u32,
    pub width: u32,
    pub height: u32,
    /// First pixel tile of the box.
    pub tile_start: u32,
    /// First packed row of the box.
    pub row_start: u32,
    /// First row tile of the box.
    pub row_tile_start: u32,
    /// First of the box's 4h + 4 hull slots.
    pub hull_offset: u32,
    /// The box's Otsu threshold (set after the histograms).
    pub t: u32,
    /// The hull's bounding box (px, half-open).
    pub hx0: u32,
    pub hy0: u32,
    pub hx1: u32,
    pub hy1: u32,
    /// The box's first word in the compact read-back (`shaders/pack.wgsl`).
    pub out_word: u32,
    /// The box's first word of the morphology's bit rows (`shaders/morphology.wgsl`; ⌈w/32⌉ words
    /// a row).
    pub bits_offset: u32,
    /// Its first tile of 256 bit-row words.
    pub word_tile_start: u32,
    pub pad: [u32; 1],
}

/// What every kernel's uniform starts with (`Span` of `shaders/common/pass.wgsl`): the dispatch's
/// part of the batch.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Span {
    /// Packed pixels of the batch.
    pub n_pixels: u32,
    /// The end of the dispatch's tiles (pixel, row or word tiles, as the kernel runs over).
    pub n_tiles: u32,
    /// Boxes of the batch.
    pub n_boxes: u32,
    /// First tile of a dispatch over part of the batch (`pixel()` adds it; `n_tiles` is the end).
    pub tile_base: u32,
}

/// The uniform of a kernel that reads only its span (`BatchPass` of `shaders/common/pass.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct BatchPass {
    pub span: Span,
}

/// A kernel's uniform struct: a [`Span`] first, then the kernel's own fields (whose size is a multiple
/// of 16 bytes, as WGSL lays out a uniform struct). The prep's `PrepParams` is not one: it has no tiles.
pub(crate) trait KernelPass: bytemuck::Pod {
    /// The span, for whoever records the dispatch to set its tiles.
    fn span_mut(&mut self) -> &mut Span;
}

impl KernelPass for BatchPass {
    fn span_mut(&mut self) -> &mut Span {
        &mut self.span
    }
}

/// The packed layout of a batch: its boxes one after another, and the box of each tile.
pub(crate) struct Layout {
    pub infos: Vec<BoxInfo>,
    /// The box of each 256-pixel tile.
    pub tile_box: Vec<u32>,
    /// The box of each 64-row tile.
    pub row_tile_box: Vec<u32>,
    /// The box of each tile of 256 bit-row words (the morphology's).
    pub word_tile_box: Vec<u32>,
    pub n_pixels: u32,
    pub n_rows: u32,
    /// Words of the morphology's bit rows.
    pub n_words: u32,
    pub hull_slots: u32,
    /// Words of the compact read-back (`shaders/pack.wgsl`).
    pub out_words: u32,
}

/// Words of one box's compact read-back: M as bytes, then I_O and I_C as bits (`shaders/pack.wgsl`).
pub(crate) fn packed_words(n: u32) -> u32 {
    n.div_ceil(4) + 2 * n.div_ceil(32)
}

impl Layout {
    /// The layout of boxes of crops `sizes` ((w, h) px each), in order; a crop over
    /// [`MAX_SIDE`] a side is an error naming the box.
    pub fn new(sizes: impl IntoIterator<Item = (u32, u32)>) -> Result<Layout> {
        let mut l = Layout {
            infos: Vec::new(),
            tile_box: Vec::new(),
            row_tile_box: Vec::new(),
            word_tile_box: Vec::new(),
            n_pixels: 0,
            n_rows: 0,
            n_words: 0,
            hull_slots: 0,
            out_words: 0,
        };
        for (bi, (w, h)) in sizes.into_iter().enumerate() {
            if w > MAX_SIDE || h > MAX_SIDE {
                return Err(Error::invalid(format!(
                    "box {bi}: crop {w}x{h} exceeds the GPU path's {MAX_SIDE} px per side"
                )));
            }
            l.push(bi as u32, w, h)?;
        }
        Ok(l)
    }

    fn push(&mut self, bi: u32, w: u32, h: u32) -> Result<()> {
        self.infos.push(BoxInfo {
            offset: self.n_pixels,
            width: w,
            height: h,
            tile_start: self.tile_box.len() as u32,
            row_start: self.n_rows,
            row_tile_start: self.row_tile_box.len() as u32,
            hull_offset: self.hull_slots,
            hx1: w,
            hy1: h,
            out_word: self.out_words,
            bits_offset: self.n_words,
            word_tile_start: self.word_tile_box.len() as u32,
            ..Default::default()
        });
        let words = w.div_ceil(32) * h;
        self.word_tile_box.extend(std::iter::repeat_n(bi, words.div_ceil(PIXEL_TILE) as usize));
        self.n_words += words;
        self.out_words += packed_words(w * h);
        self.tile_box.extend(std::iter::repeat_n(bi, (w * h).div_ceil(PIXEL_TILE) as usize));
        self.row_tile_box.extend(std::iter::repeat_n(bi, h.div_ceil(ROW_TILE) as usize));
        self.n_pixels = self
            .n_pixels
            .checked_add(w * h)
            .ok_or_else(|| Error::invalid("batch too large for 32-bit pixel indices"))?;
        self.n_rows += h;
        self.hull_slots += 4 * h + 4;
        Ok(())
    }

    /// Pixel tiles of the batch.
    pub fn n_tiles(&self) -> u32 {
        self.tile_box.len() as u32
    }
}

/// The layout's tables on the device (the `tiles` prelude's uniform tables, see
/// [`GpuContext::uniform_table`]), from the context's pool under `key.boxes`, `key.tile_box`, ...
pub(crate) struct Tables {
    pub boxes: wgpu::Buffer,
    pub tiles: wgpu::Buffer,
    pub row_tiles: wgpu::Buffer,
    pub word_tiles: wgpu::Buffer,
}

impl Tables {
    /// Uploads the tables of `l`.
    pub fn upload(ctx: &GpuContext, key: &str, l: &Layout) -> Result<Tables> {
        Ok(Tables {
            boxes: Self::boxes(ctx, key, &l.infos)?,
            tiles: ctx.uniform_table(&format!("{key}.tile_box"), bytemuck::cast_slice(&l.tile_box))?,
            row_tiles: ctx.uniform_table(&format!("{key}.row_tile_box"), bytemuck::cast_slice(&l.row_tile_box))?,
            word_tiles: ctx.uniform_table(&format!("{key}.word_tile_box"), bytemuck::cast_slice(&l.word_tile_box))?,
        })
    }

    /// Uploads `infos` (again: after the thresholds are set) as the boxes table.
    pub fn boxes(ctx: &GpuContext, key: &str, infos: &[BoxInfo]) -> Result<wgpu::Buffer> {
        ctx.uniform_table(&format!("{key}.boxes"), bytemuck::cast_slice(infos))
    }
}

/// A binding of a recorded dispatch: a whole buffer, or `size` bytes from `offset`.
#[derive(Clone)]
pub(crate) enum Bound {
    Whole(wgpu::Buffer),
    Range(wgpu::Buffer, u64, u64),
}

impl Bound {
    /// The first `bytes` of `buf`.
    pub fn first(buf: &wgpu::Buffer, bytes: u64) -> Bound {
        Bound::Range(buf.clone(), 0, bytes)
    }

    fn resource(&self) -> wgpu::BindingResource<'_> {
        match self {
            Bound::Whole(b) => b.as_entire_binding(),
            Bound::Range(b, o, n) => super::binding(b, *o, *n),
        }
    }
}

/// One recorded dispatch: its kernel, the bytes of its uniform at `@binding(0)`, the rest of its
/// bindings from `@binding(1)` on, its workgroups and the buffers zeroed before it.
struct Recorded {
    kernel: Arc<Kernel>,
    uniform: Vec<u8>,
    bindings: Vec<Bound>,
    groups: u32,
    clear_before: Vec<(wgpu::Buffer, u64)>,
}

/// The dispatches of one submission, recorded by the stages in order. Every dispatch's uniform goes
/// into one pooled buffer (`key`), each at a 256-byte aligned offset.
pub(crate) struct Recorder {
    key: String,
    list: Vec<Recorded>,
    clears: Vec<(wgpu::Buffer, u64)>,
}

/// The alignment of a uniform binding's offset (wgpu's default and largest limit).
const UNIFORM_ALIGN: usize = 256;

impl Recorder {
    /// An empty recorder whose uniforms go to the pooled buffer `key`.
    pub fn new(key: &str) -> Recorder {
        Recorder { key: key.to_string(), list: Vec::new(), clears: Vec::new() }
    }

    /// Records a dispatch of `groups` workgroups of `kernel` with `uniform` at `@binding(0)` and
    /// `bindings` after it.
    pub fn dispatch<U: bytemuck::Pod>(&mut self, kernel: Arc<Kernel>, uniform: &U, bindings: Vec<Bound>, groups: u32) {
        let clear_before = std::mem::take(&mut self.clears);
        let uniform = bytemuck::bytes_of(uniform).to_vec();
        self.list.push(Recorded { kernel, uniform, bindings, groups, clear_before });
    }

    /// Zeroes the first `bytes` of `buf` before the next dispatch recorded.
    pub fn clear(&mut self, buf: &wgpu::Buffer, bytes: u64) {
        self.clears.push((buf.clone(), bytes));
    }

    /// Sets the workgroups of the last dispatch recorded.
    pub fn set_last_groups(&mut self, groups: u32) {
        if let Some(d) = self.list.last_mut() {
            d.groups = groups;
        }
    }

    /// Writes the uniforms and encodes the dispatches.
    fn encode(self, ctx: &GpuContext) -> Result<wgpu::CommandEncoder> {
        let mut offsets = Vec::with_capacity(self.list.len());
        let mut bytes = Vec::new();
        for d in &self.list {
            offsets.push(bytes.len() as u64);
            bytes.extend_from_slice(&d.uniform);
            bytes.resize(bytes.len().next_multiple_of(UNIFORM_ALIGN), 0);
        }
        if bytes.is_empty() {
            bytes.resize(UNIFORM_ALIGN, 0);
        }
        let usage = wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST;
        let ubuf = ctx.buffer(&self.key, bytes.len() as u64, usage)?;
        ctx.write(&ubuf, 0, &bytes);
        let mut enc = ctx.encoder();
        ctx.scoped(|| {
            for (d, &o) in self.list.iter().zip(&offsets) {
                for (b, n) in &d.clear_before {
                    enc.clear_buffer(b, 0, Some(*n));
                }
                let mut res = vec![super::binding(&ubuf, o, d.uniform.len() as u64)];
                res.extend(d.bindings.iter().map(Bound::resource));
                let bind = ctx.bind(&d.kernel, &res);
                ctx.dispatch(&mut enc, &d.kernel, &bind, d.groups);
            }
            for (b, n) in &self.clears {
                enc.clear_buffer(b, 0, Some(*n));
            }
        })?;
        Ok(enc)
    }

    /// Submits the recorded dispatches as one submission and reads back the first `bytes` of each
    /// buffer of `reads`, in order. Waits for the device.
    pub fn submit(self, ctx: &GpuContext, reads: &[(&wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>> {
        let enc = self.encode(ctx)?;
        ctx.submit_and_read(enc, reads)
    }
}

#[cfg(test)]
mod tests {
    use super::{Layout, ROW_TILE, packed_words};

    /// Boxes follow one another; each tile table names each box's tiles in order.
    #[test]
    fn boxes_are_packed_in_order() {
        let l = Layout::new([(20, 30), (300, 2), (1, 1)]).expect("layout");
        assert_eq!(l.infos.iter().map(|b| b.offset).collect::<Vec<_>>(), [0, 600, 1200]);
        assert_eq!(l.n_pixels, 1201);
        assert_eq!(l.tile_box, [0, 0, 0, 1, 1, 1, 2]);
        assert_eq!(l.infos.iter().map(|b| b.tile_start).collect::<Vec<_>>(), [0, 3, 6]);
        assert_eq!(l.row_tile_box.len(), 3, "one row tile of {ROW_TILE} rows a box here");
        assert_eq!(l.out_words, packed_words(600) + packed_words(600) + packed_words(1));
        assert_eq!(l.infos[1].hull_offset, 4 * 30 + 4);
        let e = Layout::new([(8, 8), (16384, 2)]).err().expect("too wide").to_string();
        assert!(e.contains("box 1") && e.contains("16383"), "{e}");
    }
}
