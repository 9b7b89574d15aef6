//! `citrus-loc run --bag`: the chain on the frames of a ROS 2 bag (MCAP), in batches, with the folder
//! run's per-frame outputs, provenance, resume rule, disk-full stop and `summary.json`, plus
//! `OUT/detections.mcap`.

use crate::cli::depth_check::DepthSource;
use crate::cli::detect::AnyDetector;
use crate::cli::folder::{recorded_settings, run_settings};
use crate::cli::pipeline::{RunArgs, RunSummary, detector_name, finish_run, progress, start_run};
use crate::cli::signals::INTERRUPTED;
use citrus_loc::error::{Error, Result};
use citrus_loc::output::{FrameWriter, frame_paths};
use citrus_loc::pipeline::{FrameInput, FrameOutput, Pipeline};
use citrus_loc::ros2::{BagFrame, BagPlan, BagStats, BagTopics, DetectionsWriter, FrameResult, scan};
use serde::Serialize;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The bag options of `citrus-loc run`.
#[derive(Debug, Clone, clap::Args)]
pub struct BagArgs {
    /// ROS 2 bag: an MCAP file, or a rosbag2 folder holding one (replaces --rgb, --depth, --camera).
    #[arg(long)]
    pub bag: Option<PathBuf>,
    /// Colour topic of the bag (sensor_msgs/msg/Image rgb8, bgr8, rgba8, bgra8, or CompressedImage).
    #[arg(long, requires = "bag")]
    pub rgb_topic: Option<String>,
    /// Depth topic, registered to the colour image (sensor_msgs/msg/Image, 16UC1 mm or 32FC1 m).
    #[arg(long, requires = "bag")]
    pub depth_topic: Option<String>,
    /// sensor_msgs/msg/CameraInfo topic of the colour image; each frame uses the latest one.
    #[arg(long, requires = "bag")]
    pub info_topic: Option<String>,
    /// Colour and depth pair by header stamp, nearest within this many milliseconds.
    #[arg(long, default_value_t = 20.0)]
    pub sync_tol_ms: f64,
}

impl BagArgs {
    fn topics(&self) -> Result<BagTopics> {
        let missing: Vec<&str> = [
            ("--rgb-topic", &self.rgb_topic),
            ("--depth-topic", &self.depth_topic),
            ("--info-topic", &self.info_topic),
        ]
        .iter()
        .filter(|(_, v)| v.is_none())
        .map(|(n, _)| *n)
        .collect();
        match (&self.rgb_topic, &self.depth_topic, &self.info_topic) {
            (Some(rgb), Some(depth), Some(info)) => {
                Ok(BagTopics { rgb: rgb.clone(), depth: depth.clone(), info: info.clone() })
            }
            _ => Err(Error::invalid(format!("--bag needs {}", missing.join(", ")))),
        }
    }
}

/// `summary.json` of a bag run: the run's summary and the bag's counts.
#[derive(Debug, Serialize)]
struct BagSummary<'a> {
    #[serde(flatten)]
    run: &'a RunSummary,
    bag: &'a BagStats,
    /// None when the run stopped on a full disk (the file is then not written).
    detections_mcap: Option<String>,
}

/// The settings of a bag run that change its frames: the folder run's block (detector, model hash,
/// chain options; not the depth units, which a bag's depth encoding gives) and the topics and pairing
/// tolerance. A rerun redoes every frame recorded with other settings.
fn bag_settings(a: &RunArgs, detector: &str, topics: &BagTopics) -> Result<Value> {
    let mut v = run_settings(a, detector)?;
    if let Some(o) = v.as_object_mut() {
        // The units only when given (they override the encoding's), so older runs' frames stay done.
        if a.depth_units.is_none() {
            o.remove("depth_units");
        }
        o.insert("bag".into(), json!({ "topics": topics, "sync_tol_ms": a.bag.sync_tol_ms }));
    }
    Ok(v)
}

/// The bag file's identity: its path, size and modification time (a hash would read a bag of many
/// GB once more).
fn bag_identity(path: &Path) -> Result<Value> {
    let m = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let modified_ns =
        m.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok()).map(|d| d.as_nanos() as u64);
    Ok(json!({ "bag": path, "bag_bytes": m.len(), "bag_modified_ns": modified_ns }))
}

/// A bag run in progress.
struct BagRun<'a> {
    a: &'a RunArgs,
    plan: &'a BagPlan,
    pipe: Pipeline,
    det: AnyDetector,
    s: RunSummary,
    writer: DetectionsWriter,
    frames: FrameWriter,
    /// The bag's identity (see [`bag_identity`]) and this run's settings, for each frame's provenance.
    identity: Value,
    settings: Value,
    batch: Vec<BagFrame>,
    t0: Instant,
    seen: usize,
    ms: f64,
}

impl BagRun<'_> {
    fn report(&mut self, stem: &str, status: &str) {
        progress(self.seen, self.plan.pairs.len(), self.t0, stem, status);
        self.seen += 1;
    }

    fn fail(&mut self, pair: usize, why: String) {
        let stem = self.plan.pairs[pair].stem();
        self.report(&stem, &format!("FAILED: {why}"));
        self.s.failed.push((stem, why));
    }

    /// The `provenance` of pair `pair`'s frame JSON: the bag, the topics and the two messages, and
    /// the run's settings.
    fn provenance(&self, pair: usize) -> Value {
        let p = &self.plan.pairs[pair];
        let mut inputs = self.identity.clone();
        if let Some(o) = inputs.as_object_mut() {
            o.insert("topics".into(), json!(self.plan.topics));
            o.insert("rgb_message".into(), json!(p.rgb_index));
            o.insert("depth_message".into(), json!(p.depth_index));
            o.insert("depth_offset_ns".into(), json!(p.depth_offset_ns));
        }
        json!({ "inputs": inputs, "settings": self.settings })
    }

    fn on_frame(&mut self, pair: usize, frame: std::result::Result<BagFrame, String>) -> Result<()> {
        // After SIGINT or SIGTERM the stream stops: this frame and the batch are dropped unwritten.
        interrupted()?;
        match frame {
            Ok(f) => {
                self.batch.push(f);
                if self.batch.len() >= self.a.throughput.batch.max(1) {
                    self.flush()?;
                }
            }
            Err(e) => self.fail(pair, e),
        }
        Ok(())
    }

    /// Detects and runs the chain on the batch, then writes each frame; a failing batch is rerun
    /// frame by frame so that one bad frame fails alone. A write that finds the disk full is returned
    /// as the error (the run stops; the rest of the batch is not written).
    fn flush(&mut self) -> Result<()> {
        let frames = std::mem::take(&mut self.batch);
        let mut kept = Vec::with_capacity(frames.len());
        let mut dets = Vec::with_capacity(frames.len());
        let flags = self.a.depth_flags();
        for f in frames {
            let stem = self.plan.pairs[f.pair].stem();
            let source = DepthSource::Bag(f.depth_mm_per_raw);
            let checked = self.det.detect(&f.rgb, &self.a.model).and_then(|(d, _)| {
                flags.check(&stem, &f.depth_mm, f.rgb.width(), &d, f.camera.fx_px, source)?;
                Ok((d, ()))
            });
            match checked {
                Ok((d, _)) => {
                    dets.push(d);
                    kept.push(f);
                }
                Err(e) => self.fail(f.pair, e.to_string()),
            }
        }
        if kept.is_empty() {
            return Ok(());
        }
        let inputs: Vec<FrameInput> = kept
            .iter()
            .zip(&dets)
            .map(|(f, d)| FrameInput { rgb: (&f.rgb).into(), depth_mm: &f.depth_mm, camera: &f.camera, detections: d })
            .collect();
        let outs: Vec<Result<FrameOutput>> = match self.pipe.run_batch(&inputs) {
            Ok(o) => {
                // A batch's times are shared by its frames: count them once.
                self.ms += o.first().map_or(0.0, |o| o.record.times.total_ms);
                o.into_iter().map(Ok).collect()
            }
            Err(_) if inputs.len() > 1 => inputs
                .iter()
                .map(|i| {
                    let o = self.pipe.run_frame(i)?;
                    self.ms += o.record.times.total_ms;
                    Ok(o)
                })
                .collect(),
            Err(e) => vec![Err(e)],
        };
        for ((f, input), o) in kept.iter().zip(&inputs).zip(outs) {
            let stem = self.plan.pairs[f.pair].stem();
            self.frames.provenance = Some(self.provenance(f.pair));
            let written = o.and_then(|mut o| {
                o.record.stamp_ns = Some(f.stamp_ns);
                o.record.frame_id = Some(f.frame_id.clone());
                self.frames.write(&self.a.out, &stem, input, &o)?;
                Ok(o)
            });
            match written {
                Ok(o) => {
                    self.s.processed += 1;
                    self.s.fruit += o.record.fruits.len();
                    self.s.size_fit_refused +=
                        o.record.fruits.iter().filter(|f| f.location.fit_refused.is_some()).count();
                    self.report(&stem, &format!("{} fruit", o.record.fruits.len()));
                    self.writer.write(&FrameResult::from_record(&o.record, f.stamp_ns, &f.frame_id))?;
                }
                Err(e) if e.is_disk_full() => {
                    self.fail(f.pair, e.to_string());
                    return Err(e);
                }
                Err(e) => self.fail(f.pair, e.to_string()),
            }
        }
        Ok(())
    }
}

/// The bag's messages left unpaired, in words (`summary.json`'s `unpaired`).
fn unpaired(plan: &BagPlan, tol_ms: f64) -> Vec<String> {
    let (st, t) = (&plan.stats, &plan.topics);
    let mut v = Vec::new();
    if !st.unpaired_colour_stamps.is_empty() {
        let shown: Vec<String> = st.unpaired_colour_stamps.iter().take(8).map(|s| s.to_string()).collect();
        let more = if st.unpaired_colour_stamps.len() > 8 { ", ..." } else { "" };
        v.push(format!(
            "{} colour message(s) on {} without a depth message within --sync-tol-ms {tol_ms} (stamps {}{more} ns)",
            st.unpaired_colour_stamps.len(),
            t.rgb,
            shown.join(", ")
        ));
    }
    // Depth without colour is nothing to run (as in folders): counted in `bag`, not unpaired.
    v
}

/// An error when SIGINT or SIGTERM asked the run to stop.
fn interrupted() -> Result<()> {
    match crate::cli::signals::received() {
        Some(_) => Err(Error::invalid(INTERRUPTED)),
        None => Ok(()),
    }
}

/// Checks the bag options and scans the bag: its plan, with the depth flags applied.
fn plan(a: &RunArgs) -> Result<BagPlan> {
    let b = &a.bag;
    let Some(bag) = &b.bag else {
        return Err(Error::invalid("run --bag: no bag given"));
    };
    if a.rgb.is_some() || a.depth.is_some() || a.camera.is_some() {
        return Err(Error::invalid("--bag replaces --rgb, --depth and --camera: give either, not both"));
    }
    let topics = b.topics()?;
    if !(b.sync_tol_ms.is_finite() && b.sync_tol_ms >= 0.0) {
        return Err(Error::invalid(format!("--sync-tol-ms must be a number >= 0, got {}", b.sync_tol_ms)));
    }
    if a.throughput.batch == 0 {
        return Err(Error::invalid("--batch must be at least 1"));
    }
    let mut plan = scan(bag, &topics, (b.sync_tol_ms * 1e6).round() as u64)?;
    plan.depth_units = a.depth_units;
    plan.depth_scale = a.depth_scale;
    let st = &plan.stats;
    if plan.pairs.is_empty() {
        let why = st.read_error.as_deref().map(|e| format!("; {e}")).unwrap_or_default();
        return Err(Error::file(
            &plan.path,
            format!(
                "no colour/depth pair within --sync-tol-ms {} ({} messages on {}, {} on {}){why}",
                b.sync_tol_ms, st.colour_messages, topics.rgb, st.depth_messages, topics.depth
            ),
        ));
    }
    eprintln!(
        "citrus-loc: {}: {} frames; unpaired: {} colour, {} depth; {} bad messages",
        plan.path.display(),
        st.paired,
        st.unpaired_colour,
        st.unpaired_depth,
        st.bad_messages.len()
    );
    Ok(plan)
}

/// Runs `run --bag`: the plan, the output folder and its lock, the frames, then the summary.
pub fn run(a: &RunArgs, json: bool) -> Result<()> {
    let plan = plan(a)?;
    let (pipe, det, mut s, _lock) = start_run(a, plan.pairs.len())?;
    s.unpaired = unpaired(&plan, a.bag.sync_tol_ms);
    for u in &s.unpaired {
        eprintln!("citrus-loc: {u}: skipped");
    }
    let settings = bag_settings(a, &detector_name(&det), &plan.topics)?;
    let identity = bag_identity(&plan.path)?;
    let writer = DetectionsWriter::create(&a.out.join("detections.mcap"))?;
    let frames = FrameWriter::new(a.throughput.overlays, a.throughput.png_compression);
    let mut r = BagRun {
        a,
        plan: &plan,
        pipe,
        det,
        s,
        writer,
        frames,
        identity,
        settings,
        batch: Vec::new(),
        t0: Instant::now(),
        seen: 0,
        ms: 0.0,
    };
    let body = r.all_frames();
    // A full disk stops the run: what is written stays, the unfinished detections.mcap goes.
    let BagRun { writer, mut s, ms, .. } = r;
    match body {
        Err(e) if e.is_disk_full() => s.stopped = Some(e.to_string()),
        _ if crate::cli::signals::received().is_some() => s.stopped = Some(INTERRUPTED.into()),
        other => other?,
    }
    for m in &plan.stats.bad_messages {
        s.failed.push(("bag".into(), m.clone()));
    }
    if let Some(e) = &plan.stats.read_error {
        s.failed.push(("bag".into(), e.clone()));
    }
    s.mean_ms_after_detection = if s.processed > 0 { ms / s.processed as f64 } else { 0.0 };
    let path = finish_detections(writer, &mut s)?;
    let summary = BagSummary { run: &s, bag: &plan.stats, detections_mcap: path };
    finish_run(a, &s, &summary, json)
}

/// Finishes `detections.mcap`: after a signal the messages so far make a whole file; after a full
/// disk it goes (and a full disk now stops the run).
fn finish_detections(writer: DetectionsWriter, s: &mut RunSummary) -> Result<Option<String>> {
    match &s.stopped {
        Some(why) if why != INTERRUPTED => Ok(None),
        _ => match writer.finish() {
            Ok(p) => Ok(Some(p.display().to_string())),
            Err(e) if e.is_disk_full() => {
                s.stopped = Some(e.to_string());
                Ok(None)
            }
            Err(e) => Err(e),
        },
    }
}

impl BagRun<'_> {
    /// Every frame: those written before with this run's settings are skipped, their messages
    /// rebuilt from their JSON; frames made with other settings are done again (as in folder runs).
    fn all_frames(&mut self) -> Result<()> {
        let (a, plan) = (self.a, self.plan);
        let done = |stem: &str, settings: &Value| {
            !a.force && recorded_settings(&frame_paths(&a.out, stem)[0]).as_ref() == Some(settings)
        };
        let wanted: Vec<bool> = plan.pairs.iter().map(|p| !done(&p.stem(), &self.settings)).collect();
        for (i, p) in plan.pairs.iter().enumerate().filter(|(i, _)| !wanted[*i]) {
            interrupted()?;
            self.s.skipped += 1;
            let stem = p.stem();
            match FrameResult::from_json_file(&frame_paths(&a.out, &stem)[0]) {
                Ok(f) => {
                    self.writer.write(&f)?;
                    self.report(&stem, "skipped (output exists)");
                }
                Err(e) => self.fail(i, format!("skipped, but its JSON does not give detections: {e}")),
            }
        }
        plan.read_frames(&wanted, |pair, f| self.on_frame(pair, f))?;
        self.flush()
    }
}
