//! Fruit-region extraction inside each detector box: the Cr-Cb map, Otsu, morphology, hole fill, main
//! region (I_O) and convex hull (I_C). Each stage has a WGSL shader and a CPU mirror of the same name;
//! [`Segmenter`] runs a whole batch (any number of boxes over any number of frames) on either path.

pub(crate) mod arcs;
pub mod components;
pub mod convex_hull;
pub mod crcb;
#[cfg(feature = "gpu")]
pub(crate) mod gpu;
pub mod hole_fill;
pub mod isolate;
pub mod morphology;
pub mod otsu;
pub(crate) mod split;

use crate::backend::{Backend, BackendUsed};
use crate::error::{Error, Result};
#[cfg(feature = "gpu")]
use crate::gpu::GpuContext;
use crate::image_ref::RgbRef;
use image::{GrayImage, RgbImage};
use morphology::{Element, ElementShape, MorphOp};
use serde::{Deserialize, Serialize};

pub use crate::rect::{CropRect, PixelBox};

/// One morphological step of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MorphStep {
    /// The operation.
    pub op: MorphOp,
    /// The element's shape.
    pub shape: ElementShape,
    /// The element's size in px (odd); `None` scales it with the box (see [`default_element_size`]).
    pub size: Option<u32>,
    /// Iterations (OpenCV's `iterations`).
    pub iterations: u32,
}

/// The map that Otsu's threshold splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChromaMap {
    /// The paper's `M = clamp(Cr - Cb, 0, 255)`, bit-identical to OpenCV ([`crcb::crcb_pixel`]).
    CrCb,
    /// M divided by the brightness ([`crcb::shaded_pixel`], the default): peel in shade keeps the
    /// value of lit peel, so that a leaf's shadow or a neighbour's neither cuts the region nor moves
    /// the threshold.
    #[default]
    Shaded,
}

/// Parameters of the segmentation chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentParams {
    /// Margin added on each side of the box, as a fraction of its width/height (default 0.10).
    pub margin: f32,
    /// The map thresholded (default [`ChromaMap::Shaded`]; `--chroma crcb` is the paper's).
    #[serde(default)]
    pub chroma: ChromaMap,
    /// Morphology applied to `M > t`, in order (default: open then close, ellipse, size scaled).
    pub morphology: Vec<MorphStep>,
    /// Fill holes (default true).
    pub fill_holes: bool,
    /// Keep every component instead of the largest (default false).
    pub keep_all: bool,
    /// Where I_O holds parts of several fruit, keep the box's own (default true; see [`isolate`]).
    /// Off with `keep_all`.
    #[serde(default = "yes")]
    pub isolate: bool,
    /// GPU only: the most crop pixels one submission may hold (default: what the device's buffer
    /// limits allow). Larger batches are split into several submissions.
    pub gpu_max_pixels: Option<u64>,
}

impl Default for SegmentParams {
    fn default() -> Self {
        let step = |op| MorphStep { op, shape: ElementShape::Ellipse, size: None, iterations: 1 };
        SegmentParams {
            margin: 0.10,
            chroma: ChromaMap::Shaded,
            morphology: vec![step(MorphOp::Open), step(MorphOp::Close)],
            fill_holes: true,
            keep_all: false,
            isolate: true,
            gpu_max_pixels: None,
        }
    }
}

fn yes() -> bool {
    true
}

impl SegmentParams {
    /// Whether I_O is isolated ([`isolate`]): asked for, and not every component kept.
    pub fn isolates(&self) -> bool {
        self.isolate && !self.keep_all
    }
}

/// Pixels set in a 0/255 mask.
pub(crate) fn area(g: &GrayImage) -> u32 {
    g.as_raw().iter().filter(|&&v| v != 0).count() as u32
}

/// The default element size for a box of `w` x `h` px: `min(w, h) / 20` rounded to the nearest odd
/// number, clamped to 3..=21 (a 160 px fruit gets 9 px: it removes speckle and leaf stalks thinner
/// than about 5% of the fruit without eating into its outline).
pub fn default_element_size(w: u32, h: u32) -> u32 {
    let s = (w.min(h) as f32 / 20.0).round() as u32;
    let odd = if s.is_multiple_of(2) { s + 1 } else { s };
    odd.clamp(3, 21)
}

/// One box of a batch: which frame it is in, and the detector box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxItem {
    /// Index into the batch's frames.
    pub frame: usize,
    /// The detector box.
    pub bbox: PixelBox,
}

/// The segmentation of one box.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxSegmentation {
    /// Index of the frame.
    pub frame: usize,
    /// The detector box, as given.
    pub bbox: PixelBox,
    /// The crop (box plus margin, clipped to the frame) that every map and mask below covers.
    pub crop: CropRect,
    /// The Otsu threshold; foreground is `M > t`.
    pub t: u8,
    /// The Cr-Cb map M of the crop.
    pub crcb: GrayImage,
    /// The main region I_O (0/255) of the crop.
    pub region: GrayImage,
    /// The hull mask I_C (0/255) of the crop.
    pub hull_mask: GrayImage,
    /// Hull vertices in crop pixels (add `crop.x`, `crop.y` for frame pixels).
    pub hull: Vec<(i32, i32)>,
    /// Pixels in I_O.
    pub region_area: u32,
    /// Pixels in I_C.
    pub hull_area: u32,
    /// Pixels of I_O that [`isolate`] gave to other fruit (0/255), when it split the region.
    pub others: Option<GrayImage>,
}

impl BoxSegmentation {
    /// Takes the isolated fruit as I_O and I_C, keeping the rest as `others`.
    pub fn apply(&mut self, iso: isolate::Isolated) {
        self.region_area = area(&iso.region);
        self.hull_area = area(&iso.hull_mask);
        self.region = iso.region;
        self.hull_mask = iso.hull_mask;
        self.hull = iso.hull;
        self.others = Some(iso.others);
    }

    /// [`isolate::isolate`] applied in place when `params` ask for it; true if the region was split.
    pub fn isolate_with(&mut self, params: &SegmentParams) -> bool {
        self.isolate_in_depth(params, None)
    }

    /// [`isolate::isolate_in_depth`] applied in place when `params` ask for it (`depth_mm`: the
    /// crop's depth plane, mm); true if the region was split.
    pub fn isolate_in_depth(&mut self, params: &SegmentParams, depth_mm: Option<&[f32]>) -> bool {
        params.isolates() && isolate::isolate_in_depth(self, depth_mm).map(|iso| self.apply(iso)).is_some()
    }
}

/// The result of a batch.
#[derive(Debug, Clone)]
pub struct SegmentOutput {
    /// One entry per input box, in input order.
    pub boxes: Vec<BoxSegmentation>,
    /// Which backend ran.
    pub backend: BackendUsed,
}

/// The crop of box `b` in a `fw` x `fh` frame (see [`CropRect::around`]).
pub fn crop_rect(b: &PixelBox, margin: f32, fw: u32, fh: u32, index: usize) -> Result<CropRect> {
    CropRect::around(b, margin, fw, fh, index)
}

/// Copies the crop out of a frame.
pub fn crop_rgb<'f>(frame: impl Into<RgbRef<'f>>, c: &CropRect) -> RgbImage {
    let frame = frame.into();
    let (fw, raw) = (frame.width() as usize, frame.as_raw());
    let mut out = Vec::with_capacity(c.w as usize * c.h as usize * 3);
    for y in c.y as usize..(c.y + c.h) as usize {
        out.extend_from_slice(&raw[(y * fw + c.x as usize) * 3..(y * fw + (c.x + c.w) as usize) * 3]);
    }
    RgbImage::from_raw(c.w, c.h, out).unwrap_or_default()
}

/// The structuring elements of every step for one box (crop size `w` x `h`, box size `bw` x `bh`).
pub fn elements_for(params: &SegmentParams, bw: u32, bh: u32) -> Result<Vec<Element>> {
    params
        .morphology
        .iter()
        .map(|s| {
            let k = s.size.unwrap_or_else(|| default_element_size(bw, bh));
            Element::new(s.shape, k, k)
        })
        .collect()
}

/// Runs the chain on every box, on the CPU or the GPU. Holds the GPU context so that a robot loop
/// reuses pipelines and buffers from frame to frame.
///
/// ```
/// use citrus_loc::Backend;
/// use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};
///
/// // An orange disc of radius 12 px on green leaves.
/// let frame = image::RgbImage::from_fn(64, 48, |x, y| {
///     let (dx, dy) = (x as i32 - 30, y as i32 - 22);
///     if dx * dx + dy * dy <= 144 { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 120, 40]) }
/// });
/// let boxes = [BoxItem { frame: 0, bbox: PixelBox { x: 16.0, y: 8.0, w: 28.0, h: 28.0 } }];
/// let seg = Segmenter::new(Backend::Cpu)?.run(&[&frame], &boxes, &SegmentParams::default())?;
/// let fruit = &seg.boxes[0];
/// assert!(fruit.region_area > 400 && fruit.hull_area >= fruit.region_area);
/// println!("Otsu t = {}, I_C {} px, crop {:?}", fruit.t, fruit.hull_area, fruit.crop);
/// # Ok::<(), citrus_loc::Error>(())
/// ```
pub struct Segmenter {
    #[cfg(feature = "gpu")]
    gpu: Option<&'static GpuContext>,
}

impl Segmenter {
    /// Opens the backend: `Auto` takes the GPU when a hardware adapter exists, `Gpu` takes any adapter
    /// (software Vulkan included) and errors without one.
    pub fn new(backend: Backend) -> Result<Self> {
        #[cfg(feature = "gpu")]
        return Ok(Segmenter { gpu: crate::backend::gpu_context(backend)? });
        #[cfg(not(feature = "gpu"))]
        {
            crate::backend::check_available(backend)?;
            Ok(Segmenter {})
        }
    }

    /// The GPU context this segmenter runs on, if any.
    #[cfg(feature = "gpu")]
    pub(crate) fn gpu_context(&self) -> Option<&'static GpuContext> {
        self.gpu
    }

    /// The backend this segmenter runs.
    pub fn backend(&self) -> BackendUsed {
        #[cfg(feature = "gpu")]
        if let Some(g) = self.gpu {
            return BackendUsed::gpu(g.adapter_name());
        }
        BackendUsed::cpu()
    }

    /// Segments every box of the batch. An empty batch gives an empty result. Frames are
    /// `&RgbImage` or [`RgbRef`] (borrowed pixels, read in place).
    pub fn run<'f, F: Into<RgbRef<'f>> + Copy>(
        &self,
        frames: &[F],
        boxes: &[BoxItem],
        params: &SegmentParams,
    ) -> Result<SegmentOutput> {
        let frames: Vec<RgbRef> = frames.iter().map(|&f| f.into()).collect();
        let frames = &frames[..];
        let plan = plan_batch(frames, boxes, params)?;
        #[cfg(feature = "gpu")]
        if let Some(g) = self.gpu {
            // A context whose device was lost gives way to the shared one, opened again.
            let g = g.current()?;
            let mut boxes = gpu::segment_gpu(g, frames, &plan, params)?;
            isolate_all(&mut boxes, params, 0, None);
            return Ok(SegmentOutput { boxes, backend: BackendUsed::gpu(g.adapter_name()) });
        }
        // Boxes are independent: all cores, largest first.
        let mut out = crate::par::map_by_cost(
            plan.len(),
            0,
            |i| plan[i].crop.w as usize * plan[i].crop.h as usize,
            |i| segment_box_cpu(frames[plan[i].frame], &plan[i], params),
        );
        isolate_all(&mut out, params, 0, None);
        Ok(SegmentOutput { boxes: out, backend: self.backend() })
    }
}

/// [`isolate::isolate`] on every box when `params` ask for it, on up to `threads` cores (0 = all).
/// `depths`: each box's crop depth plane (mm), or none.
pub(crate) fn isolate_all(
    boxes: &mut [BoxSegmentation],
    params: &SegmentParams,
    threads: usize,
    depths: Option<&[Vec<f32>]>,
) {
    if !params.isolates() {
        return;
    }
    let view = &*boxes;
    let cut = crate::par::map_by_cost(
        view.len(),
        threads,
        |i| view[i].region_area as usize,
        |i| isolate::isolate_in_depth(&view[i], depths.and_then(|d| d.get(i)).map(|d| d.as_slice())),
    );
    for (b, c) in boxes.iter_mut().zip(cut) {
        if let Some(iso) = c {
            b.apply(iso);
        }
    }
}

/// One box with its crop and elements, validated.
#[derive(Debug, Clone)]
pub(crate) struct PlannedBox {
    /// Frame index.
    pub frame: usize,
    /// The detector box.
    pub bbox: PixelBox,
    /// The crop.
    pub crop: CropRect,
    /// One element per morphology step.
    pub elements: Vec<Element>,
}

/// Validates the batch and computes crops and elements.
pub(crate) fn plan_batch(frames: &[RgbRef], boxes: &[BoxItem], params: &SegmentParams) -> Result<Vec<PlannedBox>> {
    if !params.margin.is_finite() || params.margin < 0.0 || params.margin > 10.0 {
        return Err(Error::invalid(format!("margin {} must be in 0..=10", params.margin)));
    }
    for s in &params.morphology {
        if s.iterations > 64 {
            return Err(Error::invalid(format!("morphology iterations {} must be at most 64", s.iterations)));
        }
    }
    boxes
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let f = frames.get(b.frame).ok_or_else(|| {
                Error::invalid(format!("box {i}: frame {} not in the batch of {}", b.frame, frames.len()))
            })?;
            let crop = crop_rect(&b.bbox, params.margin, f.width(), f.height(), i)?;
            let (bw, bh) = (b.bbox.w.round().max(1.0) as u32, b.bbox.h.round().max(1.0) as u32);
            Ok(PlannedBox { frame: b.frame, bbox: b.bbox, crop, elements: elements_for(params, bw, bh)? })
        })
        .collect()
}

/// The whole chain on one box, on the CPU.
pub(crate) fn segment_box_cpu(frame: RgbRef, p: &PlannedBox, params: &SegmentParams) -> BoxSegmentation {
    let rgb = crop_rgb(frame, &p.crop);
    let m = crcb::chroma_from_rgb(&rgb, params.chroma == ChromaMap::Shaded);
    let t = otsu::otsu_threshold(&otsu::histogram(&m, None));
    let mask = otsu::threshold(&m, t);
    let passes: Vec<(&Element, bool)> = params
        .morphology
        .iter()
        .zip(&p.elements)
        .flat_map(|(s, el)| morphology::morph_passes(s.op, s.iterations).into_iter().map(move |d| (el, d)))
        .collect();
    let mut mask = morphology::morph_sequence(&mask, &passes);
    if params.fill_holes {
        mask = hole_fill::hole_fill(&mask);
    }
    let region = components::main_region(&mask, params.keep_all);
    let hull = convex_hull::hull_chain(&convex_hull::row_extremes(&region));
    let hull_mask = convex_hull::hull_mask(&hull, p.crop.w, p.crop.h);
    finish(p, t, m, region, hull_mask, hull)
}

/// Assembles a [`BoxSegmentation`], counting the areas.
pub(crate) fn finish(
    p: &PlannedBox,
    t: u8,
    m: GrayImage,
    region: GrayImage,
    hull_mask: GrayImage,
    hull: Vec<(i32, i32)>,
) -> BoxSegmentation {
    BoxSegmentation {
        frame: p.frame,
        bbox: p.bbox,
        crop: p.crop,
        t,
        region_area: area(&region),
        hull_area: area(&hull_mask),
        crcb: m,
        region,
        hull_mask,
        hull,
        others: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_clip_and_reject() {
        let b = PixelBox { x: -5.0, y: 10.0, w: 20.0, h: 10.0 };
        assert_eq!(crop_rect(&b, 0.1, 100, 50, 0).unwrap(), CropRect { x: 0, y: 9, w: 17, h: 12 });
        let out = PixelBox { x: 200.0, y: 10.0, w: 20.0, h: 10.0 };
        assert!(crop_rect(&out, 0.1, 100, 50, 3).unwrap_err().to_string().contains("box 3"));
        let zero = PixelBox { x: 2.0, y: 2.0, w: 0.0, h: 10.0 };
        assert!(crop_rect(&zero, 0.1, 100, 50, 1).is_err());
        assert!(crop_rect(&b, 0.1, 0, 0, 0).is_err());
    }

    #[test]
    fn default_sizes() {
        assert_eq!(default_element_size(160, 160), 9);
        assert_eq!(default_element_size(10, 400), 3);
        assert_eq!(default_element_size(2000, 2000), 21);
    }
}
