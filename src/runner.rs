//! The offline runner: frames from a source go through decoding, detection, the chain and writing,
//! the stages overlapping on their own threads with bounded queues between them, so that a folder
//! (or a bag) runs at the speed of its slowest stage rather than the sum of all of them.
//!
//! - A source is an iterator of [`FrameJob`]s: each has a stem (its output name) and loads its
//!   decoded inputs ([`Frame`]) when asked. Jobs are taken from the iterator on one thread and loaded
//!   on [`RunnerOptions::decoders`] worker threads, so the iterator may read a file sequentially (a
//!   bag) and leave the decoding to the workers.
//! - Detection runs on the calling thread (a detector is `&mut` and may hold an ONNX session),
//!   frames in source order.
//! - The chain ([`Pipeline::run_batch`]) runs on its own thread, up to [`RunnerOptions::batch`]
//!   frames at a time when several are waiting; on the CPU its fruits spread over the CPU pool.
//! - A [`FrameSink`] writes each frame on its own thread, in source order.
//!
//! At most [`RunnerOptions::queue_depth`] frames are between the source and the sink at any time,
//! so memory is bounded by the queue depth, not by the number of frames. The reports come back in
//! source order and do not depend on the threading; a frame that fails (load, detection, chain or
//! write) is reported and the run goes on, except on a full disk: the first write that fails with
//! "no space left on device" or "quota exceeded" ([`crate::Error::is_disk_full`]) stops the run
//! (no new frame is read, the frames in flight are dropped unwritten, [`RunOutcome::stopped`] says
//! why). With [`RunnerOptions::pipelined`] off every stage runs in turn on the calling thread (the
//! reference the tests compare against).

use crate::camera::CameraIntrinsics;
use crate::detect::{Detection, FruitDetector};
use crate::error::Result;
use crate::pipeline::{FrameInput, FrameOutput, Pipeline};
use image::RgbImage;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Instant;

/// One frame's decoded inputs.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The colour frame.
    pub rgb: RgbImage,
    /// Depth aligned to `rgb`, row-major, mm (missing: NaN).
    pub depth_mm: Vec<f32>,
    /// The camera of `rgb`.
    pub camera: CameraIntrinsics,
}

impl Frame {
    /// The chain's input for this frame with `detections`.
    pub fn input<'a>(&'a self, detections: &'a [Detection]) -> FrameInput<'a> {
        FrameInput { rgb: (&self.rgb).into(), depth_mm: &self.depth_mm, camera: &self.camera, detections }
    }
}

/// A frame to load: its stem (the name of its outputs) is known before it is loaded.
pub trait FrameJob: Send {
    /// The frame's name, e.g. the file stem; outputs are named after it.
    fn stem(&self) -> String;
    /// Reads and decodes the frame (runs on a decoding worker).
    fn load(self) -> Result<Frame>;
}

/// Where the results go; called on the writing thread, in source order.
pub trait FrameSink: Send {
    /// Writes the outputs of frame `stem`.
    fn write(&mut self, stem: &str, frame: &Frame, detections: &[Detection], out: &FrameOutput) -> Result<()>;
}

/// How the runner runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunnerOptions {
    /// Overlap the stages on their own threads (default); off: every stage in turn on the calling thread.
    pub pipelined: bool,
    /// Decoding worker threads (at least 1).
    pub decoders: usize,
    /// Most frames between the source and the sink at once (at least 1): bounds the memory.
    pub queue_depth: usize,
    /// Most frames given to [`Pipeline::run_batch`] at once; a batch only forms from frames already
    /// waiting, so it never delays a frame. 1 keeps each frame's `times` its own.
    pub batch: usize,
}

impl Default for RunnerOptions {
    fn default() -> Self {
        RunnerOptions { pipelined: true, decoders: 2, queue_depth: 4, batch: 1 }
    }
}

/// What became of a frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameStatus {
    /// Not loaded: the `done` test said its output exists.
    Skipped,
    /// Processed and written.
    Done {
        /// Fruit found.
        fruit: usize,
        /// The chain's time (`times.total_ms` of its record), ms.
        chain_ms: f64,
        /// Fruit whose shape fit was asked for and refused (Algorithm 1's sizes kept).
        size_fit_refused: usize,
    },
    /// Failed at some stage, with the reason (the error names the file or field).
    Failed(String),
}

/// One frame's outcome, in source order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameReport {
    /// Position in the source (0-based).
    pub index: usize,
    /// The frame's stem.
    pub stem: String,
    /// What happened.
    pub status: FrameStatus,
}

/// Busy time of one stage.
#[derive(Debug, Clone, Serialize)]
pub struct StageStats {
    /// `decode`, `detect`, `chain` or `write`.
    pub name: String,
    /// Threads the stage ran on.
    pub threads: usize,
    /// Time the stage spent working (summed over its threads), s.
    pub busy_s: f64,
}

/// Times of a run.
#[derive(Debug, Clone, Serialize)]
pub struct RunStats {
    /// Whether the stages overlapped.
    pub pipelined: bool,
    /// Frames from the source.
    pub frames: usize,
    /// Wall time of the whole run, s.
    pub wall_s: f64,
    /// Per stage, in pipeline order.
    pub stages: Vec<StageStats>,
}

/// The outcome of [`run`]: one report per frame in source order, and the times.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Per frame, in source order; after a stop (see `stopped`) only the frames up to the one whose
    /// write found the disk full, which is the last report (failed).
    pub reports: Vec<FrameReport>,
    /// Times.
    pub stats: RunStats,
    /// Set when a write found the disk full and the run stopped: the error of that write.
    pub stopped: Option<String>,
}

enum Stage<J> {
    Job(J),
    Skip,
    /// Dropped unprocessed: the run is stopping.
    Dropped,
    Failed(String),
    Loaded(Frame),
    Detected(Frame, Vec<Detection>),
    Chained(Frame, Vec<Detection>, Box<FrameOutput>),
}

struct Item<J> {
    index: usize,
    stem: String,
    stage: Stage<J>,
}

const STAGES: [&str; 4] = ["decode", "detect", "chain", "write"];

#[derive(Default)]
struct Busy([AtomicU64; 4]);

impl Busy {
    fn time<T>(&self, stage: usize, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let r = f();
        self.0[stage].fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        r
    }
}

fn decode<J: FrameJob>(item: Item<J>) -> Item<J> {
    let stage = match item.stage {
        Stage::Job(j) => match j.load() {
            Ok(f) => Stage::Loaded(f),
            Err(e) => Stage::Failed(e.to_string()),
        },
        s => s,
    };
    Item { stage, ..item }
}

fn detect<J, D: FruitDetector + ?Sized>(det: &mut D, item: Item<J>) -> Item<J> {
    let stage = match item.stage {
        Stage::Loaded(f) => match det.detect_frame(&item.stem, (&f.rgb).into()) {
            Ok(d) => Stage::Detected(f, d),
            Err(e) => Stage::Failed(e.to_string()),
        },
        s => s,
    };
    Item { stage, ..item }
}

/// Runs the chain on the detected frames of `items` (one batch when there are several; a failed
/// batch is redone frame by frame so that only the bad frame fails), keeping the order.
fn chain<J>(pipe: &Pipeline, items: Vec<Item<J>>) -> Vec<Item<J>> {
    let results: Vec<Option<Result<FrameOutput>>> = {
        let inputs: Vec<Option<FrameInput>> = items
            .iter()
            .map(|i| match &i.stage {
                Stage::Detected(f, d) => Some(f.input(d)),
                _ => None,
            })
            .collect();
        let batch: Vec<FrameInput> = inputs.iter().flatten().copied().collect();
        let mut batched = if batch.len() > 1 { pipe.run_batch(&batch).ok() } else { None }.map(|v| v.into_iter());
        inputs
            .iter()
            .map(|i| {
                i.as_ref().map(|input| match batched.as_mut() {
                    Some(outs) => Ok(outs.next().expect("one output per frame")),
                    None => pipe.run_frame(input),
                })
            })
            .collect()
    };
    items
        .into_iter()
        .zip(results)
        .map(|(item, r)| {
            let stage = match (item.stage, r) {
                (Stage::Detected(f, d), Some(Ok(o))) => Stage::Chained(f, d, Box::new(o)),
                (Stage::Detected(..), Some(Err(e))) => Stage::Failed(e.to_string()),
                (s, _) => s,
            };
            Item { stage, index: item.index, stem: item.stem }
        })
        .collect()
}

/// Writes a frame; with its report, whether the write found the disk full (the run must stop).
fn write<J, S: FrameSink + ?Sized>(sink: &mut S, item: Item<J>) -> (FrameReport, bool) {
    let mut full = false;
    let status = match item.stage {
        Stage::Skip => FrameStatus::Skipped,
        Stage::Failed(e) => FrameStatus::Failed(e),
        Stage::Chained(f, d, o) => match sink.write(&item.stem, &f, &d, &o) {
            Ok(()) => FrameStatus::Done {
                fruit: o.record.fruits.len(),
                chain_ms: o.record.times.total_ms,
                size_fit_refused: o.record.fruits.iter().filter(|f| f.location.fit_refused.is_some()).count(),
            },
            Err(e) => {
                full = e.is_disk_full();
                FrameStatus::Failed(e.to_string())
            }
        },
        // Every stage before the writer turns its input into its output or a failure.
        Stage::Job(_) | Stage::Dropped | Stage::Loaded(_) | Stage::Detected(..) => {
            FrameStatus::Failed("internal: the frame skipped a stage".into())
        }
    };
    (FrameReport { index: item.index, stem: item.stem, status }, full)
}

/// `item` dropped unprocessed when the run is stopping, else `f(item)`.
fn unless_stopped<J>(stop: &AtomicBool, item: Item<J>, f: impl FnOnce(Item<J>) -> Item<J>) -> Item<J> {
    if stop.load(Ordering::Relaxed) { Item { stage: Stage::Dropped, ..item } } else { f(item) }
}

/// The reason of a report that stopped the run.
fn reason(r: &FrameReport) -> String {
    match &r.status {
        FrameStatus::Failed(e) => e.clone(),
        _ => String::new(),
    }
}

fn first_stage<J: FrameJob>(index: usize, job: J, done: &(dyn Fn(&str) -> bool + Sync)) -> Item<J> {
    let stem = job.stem();
    let stage = if done(&stem) { Stage::Skip } else { Stage::Job(job) };
    Item { index, stem, stage }
}

/// Runs every frame of `jobs` through `det`, `pipe` and `sink`. A frame whose stem `done` accepts
/// is skipped without being loaded (resume); `progress` sees each frame's report as it is written,
/// in source order (on the writing thread).
///
/// ```
/// use citrus_loc::detect::{ColourProposals, Detection};
/// use citrus_loc::pipeline::{FrameOutput, Pipeline, PipelineOptions};
/// use citrus_loc::runner::{Frame, FrameJob, FrameSink, FrameStatus, RunnerOptions, run};
/// use citrus_loc::synth::{SceneConfig, generate};
///
/// struct Synthetic(u64);
/// impl FrameJob for Synthetic {
///     fn stem(&self) -> String { format!("frame{}", self.0) }
///     fn load(self) -> citrus_loc::Result<Frame> {
///         let s = generate(&SceneConfig { seed: self.0, n_fruit: 3, ..Default::default() })?;
///         Ok(Frame { rgb: s.rgb, depth_mm: s.depth_mm, camera: s.camera })
///     }
/// }
/// struct Count(usize);
/// impl FrameSink for Count {
///     fn write(&mut self, _: &str, _: &Frame, _: &[Detection], o: &FrameOutput) -> citrus_loc::Result<()> {
///         self.0 += o.record.fruits.len();
///         Ok(())
///     }
/// }
///
/// let pipe = Pipeline::new(PipelineOptions { backend: citrus_loc::Backend::Cpu, ..Default::default() })?;
/// let mut sink = Count(0);
/// let jobs = (1..4).map(Synthetic);
/// let out = run(&pipe, jobs, &mut ColourProposals::default(), &mut sink, &RunnerOptions::default(), &|_| false, &mut |_| {});
/// assert_eq!(out.reports.len(), 3);
/// assert!(out.reports.iter().all(|r| matches!(r.status, FrameStatus::Done { .. })));
/// assert!(sink.0 > 0);
/// # Ok::<(), citrus_loc::Error>(())
/// ```
pub fn run<I, D, S>(
    pipe: &Pipeline,
    jobs: I,
    det: &mut D,
    sink: &mut S,
    opts: &RunnerOptions,
    done: &(dyn Fn(&str) -> bool + Sync),
    progress: &mut (dyn FnMut(&FrameReport) + Send),
) -> RunOutcome
where
    I: IntoIterator,
    I::IntoIter: Send,
    I::Item: FrameJob,
    D: FruitDetector + ?Sized,
    S: FrameSink + ?Sized,
{
    let t0 = Instant::now();
    let busy = Busy::default();
    let (reports, stopped) = if opts.pipelined {
        pipelined(pipe, jobs, det, sink, opts, done, progress, &busy)
    } else {
        let mut reports = Vec::new();
        let mut stopped = None;
        for (index, job) in jobs.into_iter().enumerate() {
            let item = first_stage(index, job, done);
            let item = busy.time(0, || decode(item));
            let item = busy.time(1, || detect(det, item));
            let item = busy.time(2, || chain(pipe, vec![item]).remove(0));
            let (r, full) = busy.time(3, || write(sink, item));
            progress(&r);
            if full {
                stopped = Some(reason(&r));
            }
            reports.push(r);
            if full {
                break;
            }
        }
        (reports, stopped)
    };
    let threads = if opts.pipelined { [opts.decoders.max(1), 1, 1, 1] } else { [1; 4] };
    let stages = STAGES
        .iter()
        .zip(&busy.0)
        .zip(threads)
        .map(|((name, b), threads)| StageStats {
            name: name.to_string(),
            threads,
            busy_s: b.load(Ordering::Relaxed) as f64 * 1e-9,
        })
        .collect();
    RunOutcome {
        stats: RunStats {
            pipelined: opts.pipelined,
            frames: reports.len(),
            wall_s: t0.elapsed().as_secs_f64(),
            stages,
        },
        reports,
        stopped,
    }
}

#[allow(clippy::too_many_arguments)]
fn pipelined<I, D, S>(
    pipe: &Pipeline,
    jobs: I,
    det: &mut D,
    sink: &mut S,
    opts: &RunnerOptions,
    done: &(dyn Fn(&str) -> bool + Sync),
    progress: &mut (dyn FnMut(&FrameReport) + Send),
    busy: &Busy,
) -> (Vec<FrameReport>, Option<String>)
where
    I: IntoIterator,
    I::IntoIter: Send,
    I::Item: FrameJob,
    D: FruitDetector + ?Sized,
    S: FrameSink + ?Sized,
{
    type It<I> = Item<<I as IntoIterator>::Item>;
    let depth = opts.queue_depth.max(1);
    // One token per frame in flight: the source takes one before it starts a frame, the writer gives
    // it back when the frame is written, so no more than `depth` frames are held anywhere.
    let (slot_tx, slot_rx) = sync_channel::<()>(depth);
    let (job_tx, job_rx) = sync_channel::<It<I>>(depth);
    let job_rx = Mutex::new(job_rx);
    let (dec_tx, dec_rx) = sync_channel::<It<I>>(depth);
    let (det_tx, det_rx) = sync_channel::<It<I>>(depth);
    let (chain_tx, chain_rx) = sync_channel::<It<I>>(depth);
    let jobs = jobs.into_iter();
    // Set by the writer when a write finds the disk full: no new frame starts, those in flight are dropped.
    let stop = &AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(move || source_stage(jobs, &slot_tx, &job_tx, done, stop));
        for _ in 0..opts.decoders.max(1) {
            let (dec_tx, job_rx) = (dec_tx.clone(), &job_rx);
            s.spawn(move || decode_stage(job_rx, &dec_tx, stop, busy));
        }
        drop(dec_tx);
        s.spawn(move || chain_stage(pipe, &det_rx, &chain_tx, opts.batch.max(1), stop, busy));
        let writer = s.spawn(move || write_stage(sink, chain_rx, &slot_rx, progress, stop, busy));
        detect_stage(det, dec_rx, &det_tx, stop, busy);
        drop(det_tx);
        writer.join().unwrap_or_else(|e| std::panic::resume_unwind(e))
    })
}

/// Takes the jobs in order, one slot token each, until the source ends or a stop.
fn source_stage<J: FrameJob>(
    jobs: impl Iterator<Item = J>,
    slot_tx: &SyncSender<()>,
    job_tx: &SyncSender<Item<J>>,
    done: &(dyn Fn(&str) -> bool + Sync),
    stop: &AtomicBool,
) {
    for (index, job) in jobs.enumerate() {
        if stop.load(Ordering::Relaxed) || slot_tx.send(()).is_err() || stop.load(Ordering::Relaxed) {
            break;
        }
        if job_tx.send(first_stage(index, job, done)).is_err() {
            break;
        }
    }
}

/// One decoding worker: the lock is only held while waiting for the next job.
fn decode_stage<J: FrameJob>(
    job_rx: &Mutex<Receiver<Item<J>>>,
    dec_tx: &SyncSender<Item<J>>,
    stop: &AtomicBool,
    busy: &Busy,
) {
    loop {
        let next = job_rx.lock().map_err(|_| ()).and_then(|rx| rx.recv().map_err(|_| ()));
        let Ok(item) = next else { break };
        if dec_tx.send(unless_stopped(stop, item, |i| busy.time(0, || decode(i)))).is_err() {
            break;
        }
    }
}

/// The chain, on batches of the frames already waiting (at most `batch`).
fn chain_stage<J: Send>(
    pipe: &Pipeline,
    det_rx: &Receiver<Item<J>>,
    chain_tx: &SyncSender<Item<J>>,
    batch: usize,
    stop: &AtomicBool,
    busy: &Busy,
) {
    while let Ok(first) = det_rx.recv() {
        let mut items = vec![first];
        while items.len() < batch {
            match det_rx.try_recv() {
                Ok(i) => items.push(i),
                Err(_) => break,
            }
        }
        if stop.load(Ordering::Relaxed) {
            items = items.into_iter().map(|i| Item { stage: Stage::Dropped, ..i }).collect();
        }
        for item in busy.time(2, || chain(pipe, items)) {
            if chain_tx.send(item).is_err() {
                return;
            }
        }
    }
}

/// Writes the frames in order and gives their slots back; after a stop the frames still in flight
/// are drained unwritten and unreported.
fn write_stage<J, S: FrameSink + ?Sized>(
    sink: &mut S,
    chain_rx: Receiver<Item<J>>,
    slot_rx: &Receiver<()>,
    progress: &mut (dyn FnMut(&FrameReport) + Send),
    stop: &AtomicBool,
    busy: &Busy,
) -> (Vec<FrameReport>, Option<String>) {
    let mut reports = Vec::new();
    let mut stopped = None;
    for item in chain_rx {
        if stopped.is_none() {
            let (r, full) = busy.time(3, || write(sink, item));
            progress(&r);
            if full {
                stopped = Some(reason(&r));
                stop.store(true, Ordering::Relaxed);
            }
            reports.push(r);
        }
        let _ = slot_rx.recv();
    }
    (reports, stopped)
}

/// Detection on the calling thread, in source order (decoders may finish out of order).
fn detect_stage<J, D: FruitDetector + ?Sized>(
    det: &mut D,
    dec_rx: Receiver<Item<J>>,
    det_tx: &SyncSender<Item<J>>,
    stop: &AtomicBool,
    busy: &Busy,
) {
    let mut pending = BTreeMap::new();
    let mut next = 0;
    for item in dec_rx {
        pending.insert(item.index, item);
        while let Some(item) = pending.remove(&next) {
            next += 1;
            if det_tx.send(unless_stopped(stop, item, |i| busy.time(1, || detect(det, i)))).is_err() {
                return;
            }
        }
    }
}
