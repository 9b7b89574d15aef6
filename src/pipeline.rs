//! The whole chain on RGB-D frames: detector boxes, then segmentation (I_O, I_C), depth restoration by
//! kriging, and Algorithm 1, batched over every fruit of every frame given together.
//!
//! [`Pipeline`] keeps the GPU context, pipelines and buffers from call to call: a robot feeds frame
//! after frame to [`Pipeline::run_frame`]; an offline job hands several frames to
//! [`Pipeline::run_batch`], which makes one segmentation batch and one restoration batch of them
//! on the GPU. On the CPU every fruit of the batch goes through all stages on one core, the fruits
//! spread over all cores, largest first.

use crate::backend::{Backend, BackendUsed};
use crate::camera::CameraIntrinsics;
use crate::detect::Detection;
use crate::error::{Error, Result};
use crate::image_ref::RgbRef;
use crate::locate::{LocateInput, LocateOptions, Location, locate_with};
use crate::restore::depth_io::crop_plane;
use crate::restore::variogram::VariogramFit;
use crate::restore::{BoxDepth, RestoreOptions, RestoredBox, restore_batch};
use crate::segment::{BoxItem, BoxSegmentation, CropRect, PixelBox, SegmentParams, Segmenter};
#[cfg(doc)]
use image::RgbImage;
use serde::Serialize;
use std::time::Instant;

/// Version of the per-frame JSON schema ([`FrameRecord`]).
pub const SCHEMA: &str = "citrus-loc.frame/1";

/// Options of the whole chain.
#[derive(Debug, Clone, Default)]
pub struct PipelineOptions {
    /// Backend of the GPU stages (segmentation and kriging).
    pub backend: Backend,
    /// Segmentation parameters.
    pub segment: SegmentParams,
    /// Restoration options. The chain's backend is [`PipelineOptions::backend`] alone: a
    /// `restore.backend` other than `Auto` (the default) that differs from it is an error.
    pub restore: RestoreOptions,
    /// Algorithm 1 options (width mode, d_z regression).
    pub locate: LocateOptions,
}

/// One frame's inputs.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    /// The colour frame, borrowed: `(&image).into()` for an [`RgbImage`], [`RgbRef::new`] for
    /// pixels held elsewhere (read in place, never copied).
    pub rgb: RgbRef<'a>,
    /// Depth aligned to `rgb`, row-major, mm (missing: NaN, 0, ±inf or outside the valid range).
    pub depth_mm: &'a [f32],
    /// The camera of `rgb`.
    pub camera: &'a CameraIntrinsics,
    /// The detector's boxes.
    pub detections: &'a [Detection],
}

/// Summary of the restoration of one fruit.
#[derive(Debug, Clone, Serialize)]
pub struct RestoreSummary {
    /// Share of I_C with valid depth before restoration (0..1).
    pub valid_share_before: f64,
    /// Pixels of I_C.
    pub region_px: usize,
    /// Pixels restored.
    pub restored_px: usize,
    /// Pixels left missing (no neighbour).
    pub missing_px: usize,
    /// No valid depth at all in the fruit: nothing restored, no distance.
    pub no_depth: bool,
    /// Median of the fruit's valid depth, mm (None without depth).
    pub median_mm: Option<f64>,
    /// Mean kriging variance over the restored pixels, mm² (None for baselines or nothing restored).
    pub variance_mean_mm2: Option<f64>,
    /// Largest kriging variance over the restored pixels, mm².
    pub variance_max_mm2: Option<f64>,
    /// The variogram used (kriging).
    pub variogram: Option<VariogramSummary>,
}

/// The variogram of one fruit.
#[derive(Debug, Clone, Serialize)]
pub struct VariogramSummary {
    /// Model and parameters.
    pub model: crate::restore::variogram::Variogram,
    /// R² of the automatic fit (None when given or a fallback).
    pub r2: Option<f64>,
    /// Why a fallback was used.
    pub fallback: Option<String>,
}

impl VariogramSummary {
    fn from_fit(f: &VariogramFit) -> Self {
        VariogramSummary { model: f.variogram, r2: f.r2, fallback: f.fallback.clone() }
    }
}

/// One fruit of a frame.
#[derive(Debug, Clone, Serialize)]
pub struct FruitRecord {
    /// Index in the frame's detections.
    pub index: usize,
    /// The detector's box, px (top-left, size).
    pub bbox: PixelBox,
    /// Detector score (0..1).
    pub score: f32,
    /// Class name, when known.
    pub class_name: Option<String>,
    /// The crop every mask of this fruit covers, frame px.
    pub crop: CropRect,
    /// Otsu threshold on the Cr-Cb map.
    pub otsu_t: u8,
    /// Pixels of I_O.
    pub region_area_px: u32,
    /// Pixels of I_C.
    pub hull_area_px: u32,
    /// Hull vertices, frame px.
    pub hull_px: Vec<[i32; 2]>,
    /// The depth restoration.
    pub restore: RestoreSummary,
    /// Algorithm 1: A, B, C, D, d_x, d_y, d_z, Q0, d, centre, P1..P8, p1..p8, flags (mm, px).
    pub location: Location,
}

/// Wall-clock times of one frame (a batch's times are shared by its frames), ms. On the CPU the
/// stages of different fruits overlap (each fruit runs them in turn on one core): there the three
/// stage times split the wall time in proportion to the time the fruits spent in each stage.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageTimes {
    /// Segmentation.
    pub segment_ms: f64,
    /// Restoration.
    pub restore_ms: f64,
    /// Algorithm 1.
    pub locate_ms: f64,
    /// Everything after detection.
    pub total_ms: f64,
}

/// What the GPU path moved and cost for the batch of a frame (a batch's figures are shared by its
/// frames, as its times are).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct GpuStats {
    /// Queue submissions.
    pub submissions: u64,
    /// Bytes written to the device (uniforms included).
    pub upload_bytes: u64,
    /// Bytes read back from the device.
    pub download_bytes: u64,
    /// CPU time of the library's own threads during the device chain, segmentation and restoration
    /// (the calling thread and the workers it used, `CLOCK_THREAD_CPUTIME_ID`; not the driver's
    /// threads), ms. Algorithm 1, which both paths run on the host, is timed in
    /// [`StageTimes::locate_ms`] instead.
    pub host_cpu_ms: Option<f64>,
    /// Device time of the chain's submissions from timestamp queries, ms; `None` where the adapter
    /// has none.
    pub device_ms: Option<f64>,
}

/// The result of one frame, as written to `<stem>.json` (schema [`SCHEMA`]).
#[derive(Debug, Clone, Serialize)]
pub struct FrameRecord {
    /// Schema name and version.
    pub schema: String,
    /// Frame width, px.
    pub width: u32,
    /// Frame height, px.
    pub height: u32,
    /// The camera used.
    pub camera: CameraIntrinsics,
    /// Backend of the segmentation.
    pub segment_backend: BackendUsed,
    /// Backend of the restoration.
    pub restore_backend: BackendUsed,
    /// Times.
    pub times: StageTimes,
    /// What the GPU path moved and cost, when a GPU stage ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gpu: Option<GpuStats>,
    /// One record per detection that covers part of the frame.
    pub fruits: Vec<FruitRecord>,
    /// Detections left out (zero or non-finite size, wholly outside the frame), with the reason.
    pub skipped: Vec<SkippedDetection>,
    /// Header stamp of the colour image, ns since the epoch (frames from a ROS 2 bag).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stamp_ns: Option<u64>,
    /// `frame_id` of the colour image (frames from a ROS 2 bag).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_id: Option<String>,
    /// Where the frame came from and the settings that gave it (input files, detector and model
    /// hash, chain options), as the tool records them; `None` from the library.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub provenance: Option<serde_json::Value>,
}

/// A detection the chain could not use.
#[derive(Debug, Clone, Serialize)]
pub struct SkippedDetection {
    /// Index in the frame's detections.
    pub index: usize,
    /// Why.
    pub reason: String,
}

/// A frame's result with its per-fruit maps (masks, restored depth) for overlays and files.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// The serialisable record.
    pub record: FrameRecord,
    /// Per fruit: the segmentation (M, I_O, I_C of the crop).
    pub segments: Vec<BoxSegmentation>,
    /// Per fruit: the restored depth and variance of the crop.
    pub restored: Vec<RestoredBox>,
}

/// The chain, holding its backends.
///
/// ```
/// use citrus_loc::camera::CameraIntrinsics;
/// use citrus_loc::detect::ColourProposals;
/// use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
/// use citrus_loc::synth::{SceneConfig, generate};
///
/// // A generated 640x480 orchard frame with exact truth; use your own RGB, depth (mm) and camera.
/// let camera = CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
/// let scene = generate(&SceneConfig { n_fruit: 2, diameter_px: (70.0, 90.0), n_leaves: 4, camera, ..Default::default() })?;
/// let boxes = ColourProposals::default().detect(&scene.rgb)?;
/// let pipeline = Pipeline::new(PipelineOptions::default())?; // keep it: device, pipelines, buffers
/// let out = pipeline.run_frame(&FrameInput {
///     rgb: (&scene.rgb).into(),
///     depth_mm: &scene.depth_mm,
///     camera: &scene.camera,
///     detections: &boxes,
/// })?;
/// assert!(!out.record.fruits.is_empty());
/// for f in &out.record.fruits {
///     println!("fruit {}: d {:?} mm, d_x {:?} mm", f.index, f.location.distance_mm, f.location.dx_mm);
/// }
/// # Ok::<(), citrus_loc::Error>(())
/// ```
pub struct Pipeline {
    segmenter: Segmenter,
    options: PipelineOptions,
    setup_ms: f64,
}

impl Pipeline {
    /// Opens the backends (see [`Backend`]) and, on the GPU, builds every shader pipeline the chain
    /// runs with these options (the kriging's for `restore.k` and each variogram model it can
    /// meet), from the pipeline cache on disk where the device keeps one (see
    /// [`crate::gpu::pipeline_cache_dir`]). No frame pays for this setup: [`Pipeline::setup_ms`]
    /// reports it.
    pub fn new(options: PipelineOptions) -> Result<Self> {
        let (chain, restore) = (options.backend, options.restore.backend);
        if restore != Backend::Auto && restore != chain {
            return Err(Error::invalid(format!(
                "PipelineOptions: restore.backend {restore:?} differs from backend {chain:?}; the chain's backend is \
                 PipelineOptions.backend alone (leave restore.backend at Auto)"
            )));
        }
        let t0 = Instant::now();
        let mut p = Pipeline { segmenter: Segmenter::new(options.backend)?, options, setup_ms: 0.0 };
        p.warm_up()?;
        p.setup_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok(p)
    }

    /// Wall time of [`Pipeline::new`], ms: opening the backends (the GPU context, when this process
    /// opens it first) and building the shader pipelines. Kept out of every frame's times.
    pub fn setup_ms(&self) -> f64 {
        self.setup_ms
    }

    /// Builds the GPU pipelines of the chain, saves the pipeline cache, and runs each pipeline once
    /// on nothing (see [`crate::gpu::GpuContext::prime`]).
    fn warm_up(&self) -> Result<()> {
        #[cfg(feature = "gpu")]
        if let Some(ctx) = self.segmenter.gpu_context() {
            let kernels = crate::gpu::chain::kernels(ctx, &self.options.segment, &self.restore_options())?;
            ctx.save_pipeline_cache();
            ctx.prime(&kernels)?;
        }
        Ok(())
    }

    /// The restoration's options, on the chain's backend.
    fn restore_options(&self) -> RestoreOptions {
        RestoreOptions { backend: self.options.backend, ..self.options.restore.clone() }
    }

    /// The options.
    pub fn options(&self) -> &PipelineOptions {
        &self.options
    }

    /// The segmentation backend that runs.
    pub fn backend(&self) -> BackendUsed {
        self.segmenter.backend()
    }

    /// One frame.
    pub fn run_frame(&self, frame: &FrameInput) -> Result<FrameOutput> {
        self.run_batch(std::slice::from_ref(frame)).map(|mut v| v.remove(0))
    }

    /// Several frames in one segmentation batch and one restoration batch (GPU), or with their
    /// fruits spread over all cores (CPU). The result does not depend on the batching.
    pub fn run_batch(&self, frames: &[FrameInput]) -> Result<Vec<FrameOutput>> {
        let t0 = Instant::now();
        for (fi, f) in frames.iter().enumerate() {
            check_frame(f, fi)?;
        }
        let rgbs: Vec<RgbRef> = frames.iter().map(|f| f.rgb).collect();
        let (items, det_index, skipped) = self.batch_items(frames);
        let ropts = self.restore_options();
        let batch = Batch { frames, rgbs: &rgbs, items: &items, det_index: &det_index, ropts: &ropts, t0 };
        let (fruits, segment_backend, restore_backend, [t_seg, t_restore], gpu) =
            if self.segmenter.backend().is_cpu() && !crate::restore::runs_on_gpu(&ropts) {
                let (f, s, r, t) = self.run_fused(&batch)?;
                (f, s, r, t, None)
            } else {
                self.run_staged_measured(&batch)?
            };

        let mut outs: Vec<FrameOutput> = frames
            .iter()
            .map(|f| FrameOutput {
                record: FrameRecord {
                    schema: SCHEMA.into(),
                    width: f.rgb.width(),
                    height: f.rgb.height(),
                    camera: *f.camera,
                    segment_backend: segment_backend.clone(),
                    restore_backend: restore_backend.clone(),
                    times: StageTimes::default(),
                    gpu,
                    fruits: Vec::new(),
                    skipped: Vec::new(),
                    stamp_ns: None,
                    frame_id: None,
                    provenance: None,
                },
                segments: Vec::new(),
                restored: Vec::new(),
            })
            .collect();
        for ((b, r, loc, summary), &idx) in fruits.into_iter().zip(&det_index) {
            let det = &frames[b.frame].detections[idx];
            let out = &mut outs[b.frame];
            out.record.fruits.push(FruitRecord {
                index: idx,
                bbox: b.bbox,
                score: det.score,
                class_name: det.class_name.clone(),
                crop: b.crop,
                otsu_t: b.t,
                region_area_px: b.region_area,
                hull_area_px: b.hull_area,
                hull_px: b.hull.iter().map(|&(x, y)| [x + b.crop.x as i32, y + b.crop.y as i32]).collect(),
                restore: summary,
                location: loc,
            });
            out.segments.push(b);
            out.restored.push(r);
        }
        let total = t0.elapsed().as_secs_f64() * 1e3;
        for (o, sk) in outs.iter_mut().zip(skipped) {
            o.record.skipped = sk;
            o.record.times = StageTimes {
                segment_ms: t_seg,
                restore_ms: t_restore,
                locate_ms: total - t_seg - t_restore,
                total_ms: total,
            };
        }
        Ok(outs)
    }

    /// The batch's boxes with their detector indices, and per frame the detections left out with the
    /// reason: those that cover no pixel of the frame (zero or non-finite size, wholly outside) do not
    /// fail the frame; `FruitRecord::index` keeps the detector's numbering.
    fn batch_items(&self, frames: &[FrameInput]) -> (Vec<BoxItem>, Vec<usize>, Vec<Vec<SkippedDetection>>) {
        let mut items = Vec::new();
        let mut det_index = Vec::new();
        let mut skipped: Vec<Vec<SkippedDetection>> = vec![Vec::new(); frames.len()];
        for (fi, f) in frames.iter().enumerate() {
            for (di, d) in f.detections.iter().enumerate() {
                let bbox = d.bbox;
                let (fw, fh) = f.rgb.dimensions();
                match crate::segment::crop_rect(&bbox, self.options.segment.margin, fw, fh, di) {
                    Ok(_) => {
                        items.push(BoxItem { frame: fi, bbox });
                        det_index.push(di);
                    }
                    Err(e) => skipped[fi].push(SkippedDetection { index: di, reason: e.to_string() }),
                }
            }
        }
        (items, det_index, skipped)
    }

    /// The CPU path: each fruit goes through segmentation, restoration and Algorithm 1 on one
    /// thread, fruits spread over the cores (largest first) with no wait between stages. The
    /// stage times split the wall time in proportion to the time the fruits spent in each stage.
    fn run_fused(&self, batch: &Batch) -> Result<Staged> {
        let Batch { frames, rgbs, items, det_index, ropts, t0 } = *batch;
        let plan = crate::segment::plan_batch(rgbs, items, &self.options.segment)?;
        let inner = RestoreOptions { threads: 1, ..ropts.clone() };
        let per_fruit = crate::par::map_by_cost(
            plan.len(),
            ropts.threads,
            |i| plan[i].crop.w as usize * plan[i].crop.h as usize,
            |i| -> Result<(Fruit, [f64; 3])> {
                let p = &plan[i];
                let f = &frames[p.frame];
                let t = Instant::now();
                let mut b = crate::segment::segment_box_cpu(f.rgb, p, &self.options.segment);
                let crop = crop_plane(f.depth_mm, f.rgb.width(), &b.crop);
                let t_seg = t.elapsed().as_secs_f64();
                let r = crate::restore::restore_box_cpu_as(&BoxDepth::from_segmentation(&b, &crop), i, &inner)?;
                let t_restore = t.elapsed().as_secs_f64() - t_seg;
                // After the restoration, as on the GPU path (see segment::isolate).
                b.isolate_in_depth(&self.options.segment, Some(&crop));
                let (loc, summary) = self.locate_fruit(f, &f.detections[det_index[i]], &b, &r, &crop, ropts)?;
                let t_all = t.elapsed().as_secs_f64();
                Ok(((b, r, loc, summary), [t_seg, t_restore, t_all - t_seg - t_restore]))
            },
        );
        let mut fruits = Vec::with_capacity(per_fruit.len());
        let mut busy = [0.0f64; 3];
        for r in per_fruit {
            let (fruit, t) = r?;
            fruits.push(fruit);
            (0..3).for_each(|s| busy[s] += t[s]);
        }
        let wall = t0.elapsed().as_secs_f64() * 1e3;
        let sum: f64 = busy.iter().sum();
        let share = |s: usize| if sum > 0.0 { wall * busy[s] / sum } else { 0.0 };
        Ok((fruits, BackendUsed::cpu(), BackendUsed::cpu(), [share(0), share(1)]))
    }

    /// [`Pipeline::run_staged`] with what the GPU moved and the host's CPU time.
    fn run_staged_measured(&self, batch: &Batch) -> Result<Measured> {
        // This thread's own counts: another thread's calls on the same context stay out.
        #[cfg(feature = "gpu")]
        let before = crate::gpu::thread_counters();
        let (fruits, seg, restore, times, host_cpu_ms) = self.run_staged(batch)?;
        #[cfg(feature = "gpu")]
        let gpu = {
            let d = crate::gpu::thread_counters().since(&before);
            (d.submissions > 0).then_some(GpuStats {
                submissions: d.submissions,
                upload_bytes: d.upload_bytes,
                download_bytes: d.download_bytes,
                host_cpu_ms,
                device_ms: d.device_ns.map(|n| n as f64 / 1e6),
            })
        };
        #[cfg(not(feature = "gpu"))]
        let gpu = {
            let _ = host_cpu_ms;
            None
        };
        Ok((fruits, seg, restore, times, gpu))
    }

    /// The batched path (GPU stages): one segmentation batch and one restoration batch (chained on
    /// the device when both run there), then Algorithm 1 per fruit on all cores.
    fn run_staged(&self, batch: &Batch) -> Result<StagedMetered> {
        let Batch { frames, rgbs, items, det_index, ropts, t0 } = *batch;
        // The host's CPU time of the device chain (segmentation and restoration), without Algorithm 1.
        let (chain, chain_cpu_ms) = crate::par::cpu_metered(|| -> Result<_> {
            Ok(match self.run_chained(batch)? {
                Some(c) => c,
                None => {
                    // Isolation comes after the restoration, as on the chained path.
                    let params = SegmentParams { isolate: false, ..self.options.segment.clone() };
                    let seg = self.segmenter.run(rgbs, items, &params)?;
                    let t_seg = t0.elapsed().as_secs_f64() * 1e3;
                    let crops: Vec<Vec<f32>> = seg
                        .boxes
                        .iter()
                        .map(|b| crop_plane(frames[b.frame].depth_mm, frames[b.frame].rgb.width(), &b.crop))
                        .collect();
                    let inputs: Vec<BoxDepth> =
                        seg.boxes.iter().zip(&crops).map(|(b, d)| BoxDepth::from_segmentation(b, d)).collect();
                    let (restored, restore_backend) = restore_batch(&inputs, ropts)?;
                    let t_restore = t0.elapsed().as_secs_f64() * 1e3 - t_seg;
                    (seg, restored, crops, restore_backend, t_seg, t_restore)
                }
            })
        });
        let (mut seg, restored, crops, restore_backend, t_seg, t_restore) = chain?;
        crate::segment::isolate_all(&mut seg.boxes, &self.options.segment, ropts.threads, Some(&crops));
        let located = crate::par::map_by_cost(
            seg.boxes.len(),
            ropts.threads,
            |i| seg.boxes[i].hull_area as usize,
            |i| {
                let (b, r) = (&seg.boxes[i], &restored[i]);
                let f = &frames[b.frame];
                self.locate_fruit(f, &f.detections[det_index[i]], b, r, &crops[i], ropts)
            },
        );
        let mut fruits = Vec::with_capacity(located.len());
        for ((b, r), l) in seg.boxes.into_iter().zip(restored).zip(located) {
            let (loc, summary) = l?;
            fruits.push((b, r, loc, summary));
        }
        Ok((fruits, seg.backend, restore_backend, [t_seg, t_restore], chain_cpu_ms))
    }

    /// Segmentation and restoration chained on the device (three submissions), when both run on the
    /// GPU: the segmentation, the restored boxes, their depth crops, the restoration's backend and
    /// the two times (ms; the restoration's prep and neighbour search share the segmentation's
    /// submission and count there).
    #[allow(clippy::type_complexity)]
    fn run_chained(
        &self,
        batch: &Batch,
    ) -> Result<Option<(crate::segment::SegmentOutput, Vec<RestoredBox>, Vec<Vec<f32>>, BackendUsed, f64, f64)>> {
        #[cfg(feature = "gpu")]
        if crate::restore::runs_on_gpu(batch.ropts) {
            let depths: Vec<&[f32]> = batch.frames.iter().map(|f| f.depth_mm).collect();
            let widths: Vec<u32> = batch.frames.iter().map(|f| f.rgb.width()).collect();
            let r = crate::gpu::chain::ChainedRestore { depths: &depths, widths: &widths, opts: batch.ropts };
            let segment = &self.options.segment;
            if let Some((mut seg, (boxes, restored, crops, ms))) =
                crate::gpu::chain::segment_restore(&self.segmenter, batch.rgbs, batch.items, segment, &r)?
            {
                seg.boxes = boxes;
                let total = batch.t0.elapsed().as_secs_f64() * 1e3;
                let backend = seg.backend.clone();
                return Ok(Some((seg, restored, crops, backend, total - ms, ms)));
            }
        }
        let _ = batch;
        Ok(None)
    }

    /// Algorithm 1 and the restoration summary of one fruit.
    fn locate_fruit(
        &self,
        f: &FrameInput,
        det: &Detection,
        b: &BoxSegmentation,
        r: &RestoredBox,
        crop: &[f32],
        ropts: &RestoreOptions,
    ) -> Result<(Location, RestoreSummary)> {
        let raw_crcb = crate::segment::crcb::crcb_of_crop(f.rgb, b.crop);
        let extras = crate::size_fit::FitExtras {
            region: &b.region,
            crcb: &b.crcb,
            otsu_t: b.t,
            raw_depth_mm: crop,
            others: b.others.as_ref(),
            raw_crcb: Some(&raw_crcb),
        };
        let loc = locate_with(
            &LocateInput { hull: &b.hull_mask, crop: b.crop, depth_mm: &r.depth_mm, box_px: det.bbox },
            Some(&extras),
            f.camera,
            &self.options.locate,
        )?;
        Ok((loc, summarise(b, r, crop, ropts)))
    }
}

/// A batch on its way through the chain: the frames, their usable detections (as segmentation
/// items, with each one's index in its frame's detections), the restoration options, and the start.
struct Batch<'a> {
    frames: &'a [FrameInput<'a>],
    rgbs: &'a [RgbRef<'a>],
    items: &'a [BoxItem],
    det_index: &'a [usize],
    ropts: &'a RestoreOptions,
    t0: Instant,
}

/// A fruit's segmentation, restoration, location and summary.
type Fruit = (BoxSegmentation, RestoredBox, Location, RestoreSummary);
/// The fruits of a batch with the two backends and the segmentation and restoration times (ms).
type Staged = (Vec<Fruit>, BackendUsed, BackendUsed, [f64; 2]);
/// [`Staged`] with the host's CPU time of those two stages (ms).
type StagedMetered = (Vec<Fruit>, BackendUsed, BackendUsed, [f64; 2], Option<f64>);
/// [`Staged`] with the GPU's figures.
type Measured = (Vec<Fruit>, BackendUsed, BackendUsed, [f64; 2], Option<GpuStats>);

/// Checks frame `fi` of a batch: a non-empty image, depth of the same size, a plausible camera
/// for that size.
fn check_frame(f: &FrameInput, fi: usize) -> Result<()> {
    let (w, h) = f.rgb.dimensions();
    if w == 0 || h == 0 {
        return Err(Error::invalid(format!("frame {fi}: the RGB frame has zero size")));
    }
    if f.depth_mm.len() != w as usize * h as usize {
        return Err(Error::size_mismatch(
            format!("frame {fi}: depth values (depth and RGB must have the same size)"),
            format!("{} (the {w}x{h} RGB frame)", w as u64 * h as u64),
            f.depth_mm.len(),
        ));
    }
    f.camera.check().map_err(|e| Error::invalid(format!("frame {fi}: camera: {e}")))?;
    if (f.camera.width, f.camera.height) != (w, h) {
        return Err(Error::size_mismatch(
            format!("frame {fi}: the camera's image size"),
            format!("{w}x{h} (the RGB frame)"),
            format!("{}x{}", f.camera.width, f.camera.height),
        ));
    }
    Ok(())
}

fn summarise(b: &BoxSegmentation, r: &RestoredBox, depth: &[f32], opts: &RestoreOptions) -> RestoreSummary {
    let hull = b.hull_mask.as_raw();
    let region_px = hull.iter().filter(|&&v| v != 0).count();
    let valid = hull.iter().zip(depth).filter(|&(&m, &d)| m != 0 && opts.valid_range.is_valid(d)).count();
    let (mut sum, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
    if let Some(var) = &r.variance_mm2 {
        for (&v, &fl) in var.iter().zip(&r.flags) {
            if fl & crate::restore::kriging::ESTIMATED != 0 && v.is_finite() {
                sum += v as f64;
                max = max.max(v as f64);
                n += 1;
            }
        }
    }
    RestoreSummary {
        valid_share_before: if region_px == 0 { 0.0 } else { valid as f64 / region_px as f64 },
        region_px,
        restored_px: r.counts.restored_px,
        missing_px: r.counts.no_neighbour_px,
        no_depth: r.no_depth,
        median_mm: r.median_mm.is_finite().then_some(r.median_mm as f64),
        variance_mean_mm2: (n > 0).then(|| sum / n as f64),
        variance_max_mm2: (n > 0).then_some(max),
        variogram: r.variogram.as_ref().map(VariogramSummary::from_fit),
    }
}

#[cfg(all(test, feature = "gpu"))]
#[path = "pipeline_tests.rs"]
mod tests;
