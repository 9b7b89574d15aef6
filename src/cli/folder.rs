//! `citrus-loc run` on a pair or folders through the pipelined [`citrus_loc::runner`]: the folder source
//! (pairs matched by stem, loaded on the decoding workers), the file sink (frame JSON, CSV and the
//! overlays asked for) and the run's throughput options.

use crate::cli::depth_check::{DepthFlags, DepthSource};
use crate::cli::detect::{AnyDetector, ModelArgs};
use crate::cli::pipeline::{Pairs, RunArgs, RunSummary, detector_name, finish_run, pairs};
use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::detect::Detection;
use citrus_loc::detect::FruitDetector;
use citrus_loc::detect::boxes_file::BoxesSource;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::write_json;
use citrus_loc::image_io::{PngCompression, load_rgb};
use citrus_loc::output::{FrameWriter, Overlays, frame_paths};
use citrus_loc::pipeline::{FrameOutput, Pipeline};
use citrus_loc::restore::depth_io::{DepthReadOptions, DepthUnits, read_depth};
use citrus_loc::runner::{Frame, FrameJob, FrameReport, FrameSink, FrameStatus, RunOutcome, RunnerOptions};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Throughput options of `run` (none changes the frame JSON or CSV).
#[derive(Debug, Clone, clap::Args)]
pub struct ThroughputArgs {
    /// Overlays per frame: all, none, or a comma list of 2d, 3d, masks, depth.
    #[arg(long, default_value = "all", value_parser = parse_overlays)]
    pub overlays: Overlays,
    /// PNG compression of the overlays.
    #[arg(long, value_enum, default_value_t = PngCompression::Fast)]
    pub png_compression: PngCompression,
    /// Overlap decoding, detection, the chain and writing (on), or run them in turn on one thread (off).
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    pub pipeline: OnOff,
    /// Threads decoding the input files (pipeline on).
    #[arg(long, default_value_t = 2)]
    pub decoders: usize,
    /// CPU threads of the chain's fruit pool (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub chain_threads: usize,
    /// Most frames in flight between reading and writing (bounds the memory).
    #[arg(long, default_value_t = 4)]
    pub queue_depth: usize,
    /// Most waiting frames the chain takes in one batch (GPU: one dispatch for all; each frame's
    /// `times` are then the batch's).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Write the run's stage times (wall time, busy time per stage) as JSON to this file.
    #[arg(long)]
    pub stats: Option<PathBuf>,
}

/// On or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    /// On.
    On,
    /// Off.
    Off,
}

fn parse_overlays(s: &str) -> std::result::Result<Overlays, String> {
    s.parse().map_err(|e: Error| e.to_string())
}

/// One (RGB, depth) pair of files, loaded on a decoding worker.
struct PairJob<'a> {
    rgb: PathBuf,
    depth: PathBuf,
    camera: &'a Path,
    units: DepthUnits,
    scale: f64,
}

impl FrameJob for PairJob<'_> {
    fn stem(&self) -> String {
        self.rgb.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }

    fn load(self) -> Result<Frame> {
        let rgb = load_rgb(&self.rgb)?;
        let depth =
            read_depth(&self.depth, &DepthReadOptions { units: self.units, scale: self.scale, ..Default::default() })?;
        if (depth.width, depth.height) != rgb.dimensions() {
            return Err(Error::file(
                &self.depth,
                format!(
                    "depth is {}x{} but the RGB {} is {}x{}",
                    depth.width,
                    depth.height,
                    self.rgb.display(),
                    rgb.width(),
                    rgb.height()
                ),
            ));
        }
        let camera = CameraIntrinsics::load(self.camera, Some(rgb.dimensions()))?;
        Ok(Frame { rgb, depth_mm: depth.depth_mm, camera })
    }
}

/// The CLI's detector with its options.
struct CliDetector<'a> {
    det: &'a mut AnyDetector,
    args: &'a ModelArgs,
    /// `--boxes`: the boxes are read, not detected.
    boxes: Option<&'a BoxesSource>,
}

impl FruitDetector for CliDetector<'_> {
    fn detect_boxes(&mut self, rgb: citrus_loc::RgbRef) -> Result<Vec<Detection>> {
        self.det.detect(rgb, self.args).map(|(d, _)| d)
    }

    fn detect_frame(&mut self, stem: &str, rgb: citrus_loc::RgbRef) -> Result<Vec<Detection>> {
        match self.boxes {
            Some(b) => b.boxes_for(stem, rgb.width(), rgb.height()),
            None => self.detect_boxes(rgb),
        }
    }
}

/// `--boxes`: the source of each frame's boxes, checked against the other flags and the frame count.
fn boxes_source(a: &RunArgs, frames: usize) -> Result<Option<BoxesSource>> {
    let Some(path) = &a.boxes else {
        return Ok(None);
    };
    if a.model.model.is_some() {
        return Err(Error::invalid("--boxes replaces the detector: give --boxes or --model, not both"));
    }
    let src = BoxesSource::open(path)?;
    if matches!(src, BoxesSource::File(_)) && frames > 1 {
        return Err(Error::file(
            path,
            format!(
                "--boxes: a file gives one frame's boxes, but the run has {frames} frames; give a folder of <stem>.json or <stem>.txt"
            ),
        ));
    }
    Ok(Some(src))
}

/// Frame files into a folder.
struct FolderSink<'a> {
    dir: &'a Path,
    depth: DepthFlags,
    /// Per stem: where its depth came from (a PNG's unit is fixed).
    sources: std::collections::HashMap<String, DepthSource>,
    writer: FrameWriter,
    /// Per stem: the input files; with `settings`, the provenance of each frame JSON.
    inputs: std::collections::HashMap<String, serde_json::Value>,
    settings: serde_json::Value,
}

impl FrameSink for FolderSink<'_> {
    fn write(&mut self, stem: &str, frame: &Frame, detections: &[Detection], out: &FrameOutput) -> Result<()> {
        let source = self.sources.get(stem).copied().unwrap_or(DepthSource::File);
        let w = frame.rgb.width();
        self.depth.check(stem, &frame.depth_mm, w, detections, frame.camera.fx_px, source)?;
        self.writer.provenance = Some(serde_json::json!({
            "inputs": self.inputs.get(stem).cloned().unwrap_or_default(),
            "settings": self.settings,
        }));
        self.writer.write(self.dir, stem, &frame.input(detections), out)
    }
}

/// Runs `citrus-loc run`: checks, the output folder and its lock, the chain and the detector, the
/// frames through the runner, then the summary.
pub fn run(a: &RunArgs, json: bool) -> Result<()> {
    let t = &a.throughput;
    let need = "--rgb, --depth and --camera (or --bag with --rgb-topic, --depth-topic and --info-topic)";
    let (Some(rgb), Some(depth), Some(camera)) = (&a.rgb, &a.depth, &a.camera) else {
        return Err(Error::invalid(format!("run needs {need}")));
    };
    let Pairs { pairs, unpaired } = pairs(rgb, depth)?;
    let boxes = boxes_source(a, pairs.len())?;
    check_fixed_units(a, &pairs)?;
    check_stats_path(t.stats.as_deref())?;
    check_camera(camera, &pairs[0].0, pairs.len())?;
    crate::cli::create_out_dir(&a.out)?;
    // Held to the end of the run: a second run on this folder refuses to start.
    let _lock = citrus_loc::files::DirLock::acquire(&a.out)?;
    let probe = a.out.join(".write-test");
    std::fs::write(&probe, b"").map_err(|e| Error::io(&a.out, e))?;
    let _ = std::fs::remove_file(&probe);
    citrus_loc::files::remove_stale_temporaries(&a.out);
    let mut options = a.chain.options()?;
    options.restore.threads = t.chain_threads;
    let pipe = Pipeline::new(options)?;
    let mut det = AnyDetector::new(&a.model)?;
    let detector = a.boxes.as_ref().map_or_else(|| detector_name(&det), |p| format!("boxes from {}", p.display()));
    let settings = run_settings(a, &detector)?;
    let n = pairs.len();
    let outcome = run_frames(a, camera, pairs, &pipe, &mut det, boxes.as_ref(), &settings);
    let mut s = RunSummary {
        frames: n,
        processed: 0,
        skipped: 0,
        failed: Vec::new(),
        fruit: 0,
        size_fit_refused: 0,
        backend: pipe.backend().to_string(),
        detector,
        mean_ms_after_detection: 0.0,
        unpaired,
        stopped: outcome.stopped.clone(),
    };
    count_reports(&outcome, &mut s);
    report_stats(t, &outcome, n)?;
    finish_run(a, &s, &s, json)
}

/// The frames of `pairs` through the runner, into `a.out`, with the progress on stderr.
fn run_frames(
    a: &RunArgs,
    camera: &Path,
    pairs: Vec<(PathBuf, PathBuf)>,
    pipe: &Pipeline,
    det: &mut AnyDetector,
    boxes: Option<&BoxesSource>,
    settings: &serde_json::Value,
) -> RunOutcome {
    let t = &a.throughput;
    let n = pairs.len();
    let stem_of = |p: &Path| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let inputs = pairs
        .iter()
        .map(|(r, d)| (stem_of(r), serde_json::json!({ "rgb": r, "depth": d, "camera": camera })))
        .collect();
    let sources = pairs.iter().map(|(r, d)| (stem_of(r), depth_source(d))).collect();
    let units = a.depth_units.unwrap_or_default();
    // After SIGINT or SIGTERM no new frame is read; the frames in flight finish.
    let jobs = pairs
        .into_iter()
        .take_while(|_| crate::cli::signals::received().is_none())
        .map(|(rgb, depth)| PairJob { rgb, depth, camera, units, scale: a.depth_scale });
    let writer = FrameWriter::new(t.overlays, t.png_compression);
    let depth = a.depth_flags();
    let mut sink = FolderSink { dir: &a.out, depth, sources, writer, inputs, settings: settings.clone() };
    let opts = RunnerOptions {
        pipelined: t.pipeline == OnOff::On,
        decoders: t.decoders.max(1),
        queue_depth: t.queue_depth.max(1),
        batch: t.batch.max(1),
    };
    // A frame is done when its JSON exists and was made with this run's settings; one made with
    // other settings (another detector or model, other chain options) is done again.
    let done = |stem: &str| !a.force && recorded_settings(&frame_paths(&a.out, stem)[0]).as_ref() == Some(settings);
    let bar = Progress::new(n);
    let mut progress = |r: &FrameReport| {
        let status = match &r.status {
            FrameStatus::Skipped => "skipped (output exists)".to_string(),
            FrameStatus::Done { fruit, .. } => format!("{fruit} fruit"),
            FrameStatus::Failed(e) => format!("FAILED: {e}"),
        };
        bar.frame(r.index, &r.stem, &status, matches!(r.status, FrameStatus::Failed(_)));
    };
    let mut cli_det = CliDetector { det, args: &a.model, boxes };
    let outcome = citrus_loc::runner::run(pipe, jobs, &mut cli_det, &mut sink, &opts, &done, &mut progress);
    bar.finish();
    outcome
}

/// The runner's reports counted into the summary; a stop by a signal noted.
fn count_reports(outcome: &RunOutcome, s: &mut RunSummary) {
    if s.stopped.is_none() && crate::cli::signals::received().is_some() {
        s.stopped = Some(crate::cli::signals::INTERRUPTED.into());
    }
    let mut ms = 0.0;
    for r in &outcome.reports {
        match &r.status {
            FrameStatus::Skipped => s.skipped += 1,
            FrameStatus::Done { fruit, chain_ms, size_fit_refused } => {
                s.processed += 1;
                s.fruit += fruit;
                s.size_fit_refused += size_fit_refused;
                ms += chain_ms;
            }
            FrameStatus::Failed(e) => s.failed.push((r.stem.clone(), e.clone())),
        }
    }
    s.mean_ms_after_detection = if s.processed > 0 { ms / s.processed as f64 } else { 0.0 };
}

/// Writes `--stats` and prints the wall time and each stage's share.
fn report_stats(t: &ThroughputArgs, outcome: &RunOutcome, n: usize) -> Result<()> {
    if let Some(p) = &t.stats {
        match write_json(p, &outcome.stats) {
            // After a stop on a full disk the stats may not fit: the stop is what to report.
            Err(e) if outcome.stopped.is_none() => return Err(e),
            _ => {}
        }
    }
    let st = &outcome.stats;
    let shares: Vec<String> =
        st.stages.iter().map(|g| format!("{} {:.0}%", g.name, 100.0 * g.busy_s / st.wall_s.max(1e-9))).collect();
    eprintln!("citrus-loc: {:.2} s wall, {:.2} frames/s; busy: {}", st.wall_s, n as f64 / st.wall_s, shares.join(", "));
    Ok(())
}

/// The progress of a run: a live indicatif bar on a terminal; on a pipe or a log file, one line per
/// frame (`[####....] i/n stem: status (ETA s)`), which scripts and tests read.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    n: usize,
    t0: Instant,
}

impl Progress {
    fn new(n: usize) -> Self {
        use std::io::IsTerminal;
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(n as u64);
            let style =
                indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} frames, {per_sec}, ETA {eta} {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
            b.set_style(style);
            b
        });
        Progress { bar, n, t0: Instant::now() }
    }

    fn frame(&self, i: usize, stem: &str, status: &str, failed: bool) {
        match &self.bar {
            Some(b) => {
                if failed {
                    b.println(format!("{stem}: {status}"));
                }
                b.set_message(format!("{stem}: {status}"));
                b.inc(1);
            }
            None => {
                let n = self.n;
                let el = self.t0.elapsed().as_secs_f64();
                let eta = el / (i + 1) as f64 * (n - i - 1) as f64;
                let bar = "#".repeat((i + 1) * 20 / n) + &".".repeat(20 - (i + 1) * 20 / n);
                eprintln!("[{bar}] {}/{n} {stem}: {status}  (ETA {eta:.0} s)", i + 1);
            }
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}

/// The settings of a run that change its results, as its frame JSONs record them: the detector (with
/// the model file's SHA-256), the chain options and the depth units.
pub(crate) fn run_settings(a: &RunArgs, detector: &str) -> Result<serde_json::Value> {
    let model_sha256 = match &a.model.model {
        Some(m) => {
            use sha2::Digest;
            let bytes = std::fs::read(m).map_err(|e| Error::io(m, e))?;
            Some(format!("{:x}", sha2::Sha256::digest(&bytes)))
        }
        None => None,
    };
    Ok(serde_json::json!({
        "detector": detector,
        "model": a.model,
        "model_sha256": model_sha256,
        "chain": a.chain,
        "depth_units": a.depth_units.unwrap_or_default(),
    }))
    .map(|mut v| {
        // Recorded only when given, so that older runs' frames still count as done.
        if a.depth_scale != 1.0 {
            v["depth_scale"] = serde_json::json!(a.depth_scale);
        }
        v
    })
}

/// `--stats` must name a file that can be written: checked before any work.
fn check_stats_path(stats: Option<&Path>) -> Result<()> {
    let Some(p) = stats else { return Ok(()) };
    if p.is_dir() {
        return Err(Error::invalid(format!("--stats {}: is a folder, expected a JSON file to write", p.display())));
    }
    let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::invalid(format!("--stats {}: {e}", p.display())))?;
    let probe = tempfile::Builder::new().prefix(".stats-probe").tempfile_in(dir);
    probe.map(drop).map_err(|e| Error::invalid(format!("--stats {}: cannot write there ({e})", p.display())))
}

/// The camera file against the first frame's size: a camera for another resolution is one error
/// before any work, not one per frame.
fn check_camera(camera: &Path, first_rgb: &Path, frames: usize) -> Result<()> {
    // An unreadable first frame fails on its own, as any frame does.
    let Ok(rgb) = load_rgb(first_rgb) else { return Ok(()) };
    CameraIntrinsics::load(camera, Some(rgb.dimensions())).map(drop).map_err(|e| {
        Error::invalid(format!(
            "--camera: {e} (checked against {}, the first of {frames} frames, before any work)",
            first_rgb.display()
        ))
    })
}

/// Where a depth file's unit comes from: a 16-bit PNG holds mm, the others what `--depth-units` says.
fn depth_source(depth: &Path) -> DepthSource {
    let png = depth.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if png { DepthSource::FixedMm } else { DepthSource::File }
}

/// `--depth-units m` with a PNG depth file (mm by its format) is refused before any work.
fn check_fixed_units(a: &RunArgs, pairs: &[(PathBuf, PathBuf)]) -> Result<()> {
    if a.depth_units != Some(DepthUnits::M) {
        return Ok(());
    }
    match pairs.iter().find(|(_, d)| depth_source(d) == DepthSource::FixedMm) {
        Some((_, d)) => Err(Error::invalid(format!(
            "--depth-units m: {} is a 16-bit PNG, which holds millimetres by its format; \
             for a PNG in other units give --depth-scale F (mm = value x F)",
            d.display()
        ))),
        None => Ok(()),
    }
}

/// The settings a frame JSON records, if it exists and records them.
pub(crate) fn recorded_settings(json: &Path) -> Option<serde_json::Value> {
    let bytes = citrus_loc::files::read_capped(json, citrus_loc::files::MAX_TEXT_BYTES, "frame JSON").ok()?;
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    Some(v.get_mut("provenance")?.get_mut("settings")?.take())
}
