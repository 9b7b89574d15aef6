//! `citrus-loc run` on a pair or folders through the pipelined [`citrus_loc::runner`]: the folder source
//! (pairs matched by stem, loaded on the decoding workers), the file sink (frame JSON, CSV and the
//! overlays asked for) and the run's throughput options.

use crate::cli::detect::{AnyDetector, ModelArgs};
use crate::cli::pipeline::{Pairs, RunArgs, RunSummary, detector_name, finish_run, pairs};
use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::detect::Detection;
use citrus_loc::detect::FruitDetector;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::write_json;
use citrus_loc::image_io::{PngCompression, load_rgb};
use citrus_loc::output::{FrameWriter, Overlays, frame_paths};
use citrus_loc::pipeline::{FrameOutput, Pipeline};
use citrus_loc::restore::depth_io::{DepthReadOptions, DepthUnits, read_depth};
use citrus_loc::runner::{Frame, FrameJob, FrameReport, FrameSink, FrameStatus, RunnerOptions};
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
}

impl FrameJob for PairJob<'_> {
    fn stem(&self) -> String {
        self.rgb.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }

    fn load(self) -> Result<Frame> {
        let rgb = load_rgb(&self.rgb)?;
        let depth = read_depth(&self.depth, &DepthReadOptions { units: self.units, ..Default::default() })?;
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
}

impl FruitDetector for CliDetector<'_> {
    fn detect_boxes(&mut self, rgb: citrus_loc::RgbRef) -> Result<Vec<Detection>> {
        self.det.detect(rgb, self.args).map(|(d, _)| d)
    }
}

/// Frame files into a folder.
struct FolderSink<'a> {
    dir: &'a Path,
    writer: FrameWriter,
    /// Per stem: the input files; with `settings`, the provenance of each frame JSON.
    inputs: std::collections::HashMap<String, serde_json::Value>,
    settings: serde_json::Value,
}

impl FrameSink for FolderSink<'_> {
    fn write(&mut self, stem: &str, frame: &Frame, detections: &[Detection], out: &FrameOutput) -> Result<()> {
        self.writer.provenance = Some(serde_json::json!({
            "inputs": self.inputs.get(stem).cloned().unwrap_or_default(),
            "settings": self.settings,
        }));
        self.writer.write(self.dir, stem, &frame.input(detections), out)
    }
}

/// Runs `citrus-loc run`.
pub fn run(a: &RunArgs, json: bool) -> Result<()> {
    let t = &a.throughput;
    let need = "--rgb, --depth and --camera (or --bag with --rgb-topic, --depth-topic and --info-topic)";
    let (Some(rgb), Some(depth), Some(camera)) = (&a.rgb, &a.depth, &a.camera) else {
        return Err(Error::invalid(format!("run needs {need}")));
    };
    let Pairs { pairs, unpaired } = pairs(rgb, depth)?;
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
    let detector = detector_name(&det);
    let settings = run_settings(a, &detector)?;
    let n = pairs.len();
    let stem_of = |p: &Path| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let inputs = pairs
        .iter()
        .map(|(r, d)| (stem_of(r), serde_json::json!({ "rgb": r, "depth": d, "camera": camera })))
        .collect();
    let stems: Vec<String> = pairs.iter().map(|(r, _)| stem_of(r)).collect();
    let jobs = pairs.into_iter().map(|(rgb, depth)| PairJob { rgb, depth, camera, units: a.depth_units });
    let writer = FrameWriter::new(t.overlays, t.png_compression);
    let mut sink = FolderSink { dir: &a.out, writer, inputs, settings: settings.clone() };
    let opts = RunnerOptions {
        pipelined: t.pipeline == OnOff::On,
        decoders: t.decoders.max(1),
        queue_depth: t.queue_depth.max(1),
        batch: t.batch.max(1),
    };
    // A frame is done when its JSON exists and was made with this run's settings; one made with
    // other settings (another detector or model, other chain options) is done again.
    let done = |stem: &str| !a.force && recorded_settings(&frame_paths(&a.out, stem)[0]).as_ref() == Some(&settings);
    let bar = Progress::new(n);
    let mut progress = |r: &FrameReport| {
        let status = match &r.status {
            FrameStatus::Skipped => "skipped (output exists)".to_string(),
            FrameStatus::Done { fruit, .. } => format!("{fruit} fruit"),
            FrameStatus::Failed(e) => format!("FAILED: {e}"),
        };
        bar.frame(r.index, &r.stem, &status, matches!(r.status, FrameStatus::Failed(_)));
    };
    let mut cli_det = CliDetector { det: &mut det, args: &a.model };
    let outcome = citrus_loc::runner::run(&pipe, jobs, &mut cli_det, &mut sink, &opts, &done, &mut progress);
    bar.finish();
    let mut s = RunSummary {
        frames: n,
        processed: 0,
        skipped: 0,
        failed: Vec::new(),
        fruit: 0,
        backend: pipe.backend().to_string(),
        detector,
        mean_ms_after_detection: 0.0,
        unpaired,
        stopped: outcome.stopped.clone(),
        counted_fruit: None,
    };
    let mut ms = 0.0;
    for r in &outcome.reports {
        match &r.status {
            FrameStatus::Skipped => s.skipped += 1,
            FrameStatus::Done { fruit, chain_ms } => {
                s.processed += 1;
                s.fruit += fruit;
                ms += chain_ms;
            }
            FrameStatus::Failed(e) => s.failed.push((r.stem.clone(), e.clone())),
        }
    }
    s.mean_ms_after_detection = if s.processed > 0 { ms / s.processed as f64 } else { 0.0 };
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
    s.counted_fruit = crate::cli::track::after_run(&a.track, &a.out, &stems, s.stopped.is_none())?;
    finish_run(a, &s, &s, json)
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
        "depth_units": a.depth_units,
    }))
}

/// The settings a frame JSON records, if it exists and records them.
pub(crate) fn recorded_settings(json: &Path) -> Option<serde_json::Value> {
    let bytes = citrus_loc::files::read_capped(json, citrus_loc::files::MAX_TEXT_BYTES, "frame JSON").ok()?;
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    Some(v.get_mut("provenance")?.get_mut("settings")?.take())
}
