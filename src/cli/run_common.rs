//! What `run` on folders ([`super::folder`]) and on bags ([`super::bag`]) share: the arguments, the
//! pairing of files, the output folder's start (lock, write test), the summary and its end, and the
//! settings a frame JSON records. Neither of them imports the other, nor [`super::pipeline`] them.

use crate::cli::detect::ModelArgs;
use crate::cli::pipeline::ChainArgs;
use crate::cli::print_json;
use citrus_loc::detect::AnyDetector;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::write_atomic;
use citrus_loc::image_io::PngCompression;
use citrus_loc::output::Overlays;
use citrus_loc::pipeline::Pipeline;
use citrus_loc::restore::depth_io::DepthUnits;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `citrus-loc run` arguments.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// RGB image, or a folder of them (PNG, JPEG, TIFF).
    #[arg(long)]
    pub rgb: Option<PathBuf>,
    /// Depth map aligned to the RGB (u16 PNG, f32 TIFF, .npy), or a folder: pairs match by file stem.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Camera intrinsics: JSON, ROS CameraInfo YAML or ZED SN*.conf.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// A ROS 2 bag instead of --rgb/--depth/--camera.
    #[cfg(feature = "ros2")]
    #[command(flatten)]
    pub bag: BagArgs,
    /// Units of the depth files (TIFF, NPY; default mm; a 16-bit PNG is mm by its format) and, when
    /// given, of a bag's depth topic, overriding its encoding's convention (16UC1 mm, 32FC1 m).
    #[arg(long, value_enum)]
    pub depth_units: Option<DepthUnits>,
    /// Factor on the raw depth values of files and bags: mm = value x F (times 1000 with
    /// `--depth-units m`), e.g. 10 for a centimetre PNG.
    #[arg(long, default_value_t = 1.0)]
    pub depth_scale: f64,
    /// Warn instead of failing a frame whose depth does not look like a scene (median outside
    /// 0.2..20 m, or fruit outside about 30..150 mm at that depth).
    #[arg(long)]
    pub allow_odd_depth: bool,
    /// Exit 0 although frames were left unpaired (an RGB file without one depth file, a colour
    /// message without depth within `--sync-tol-ms`); they are still reported and skipped.
    #[arg(long)]
    pub allow_unpaired: bool,
    /// Output folder: per frame `<stem>.json`, `<stem>.csv` and overlays, and `summary.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Options of the chain.
    #[command(flatten)]
    pub chain: ChainArgs,
    /// Process frames whose output already exists (default: skip them, so a rerun resumes).
    #[arg(long)]
    pub force: bool,
    /// Detector options (without `--model`, the colour proposals are used).
    #[command(flatten)]
    pub model: ModelArgs,
    /// Boxes from another detector instead of detecting: a boxes JSON (as `segment --boxes` takes), the
    /// per-image JSON of `detect --out`, or YOLO labels (.txt); a folder holds `<stem>.json` or
    /// `<stem>.txt` per frame (a frame without one has no fruit).
    #[arg(long)]
    pub boxes: Option<PathBuf>,
    /// Throughput options.
    #[command(flatten)]
    pub throughput: ThroughputArgs,
    /// Tracking options.
    #[command(flatten)]
    pub track: crate::cli::track::TrackArgs,
}

impl RunArgs {
    /// The depth flags of this run.
    pub fn depth_flags(&self) -> crate::cli::depth_check::DepthFlags {
        crate::cli::depth_check::DepthFlags {
            units: self.depth_units,
            scale: self.depth_scale,
            allow_odd: self.allow_odd_depth,
        }
    }
}

const IMAGE_EXT: [&str; 5] = ["png", "jpg", "jpeg", "tif", "tiff"];
const DEPTH_EXT: [&str; 4] = ["png", "tif", "tiff", "npy"];

fn stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

fn list(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .filter(|p| p.extension().is_some_and(|e| exts.contains(&e.to_string_lossy().to_lowercase().as_str())))
        .collect();
    v.sort();
    Ok(v)
}

/// The (rgb, depth) pairs of a run and the files left unpaired.
#[derive(Debug, Default)]
pub struct Pairs {
    /// RGB and depth files of one frame each.
    pub pairs: Vec<(PathBuf, PathBuf)>,
    /// Files that pair with nothing, or with more than one file, with the reason (skipped).
    pub unpaired: Vec<String>,
}

/// The (rgb, depth) pairs: one pair, or two folders whose files pair by exactly the same stem
/// (`rgb/f1.png` with `depth/f1.png`, never with `depth/f10.png`).
pub fn pairs(rgb: &Path, depth: &Path) -> Result<Pairs> {
    for (flag, p) in [("--rgb", rgb), ("--depth", depth)] {
        if !p.exists() {
            return Err(Error::invalid(format!("{flag} {}: no such file or folder", p.display())));
        }
    }
    if !rgb.is_dir() {
        if depth.is_dir() {
            return Err(Error::invalid(format!(
                "--rgb {} is a file but --depth {} is a folder: give two files or two folders",
                rgb.display(),
                depth.display()
            )));
        }
        return Ok(Pairs { pairs: vec![(rgb.to_path_buf(), depth.to_path_buf())], unpaired: Vec::new() });
    }
    if !depth.is_dir() {
        return Err(Error::invalid(format!(
            "--rgb {} is a folder but --depth {} is not: give two files or two folders",
            rgb.display(),
            depth.display()
        )));
    }
    let rgbs = list(rgb, &IMAGE_EXT)?;
    // The depth folder may hold the RGB too (same stem): a depth file is never the RGB itself.
    let depths: Vec<PathBuf> = list(depth, &DEPTH_EXT)?.into_iter().filter(|d| !rgbs.contains(d)).collect();
    let mut by_stem: std::collections::BTreeMap<String, (Vec<&PathBuf>, Vec<&PathBuf>)> = Default::default();
    for r in &rgbs {
        by_stem.entry(stem(r)).or_default().0.push(r);
    }
    for d in &depths {
        by_stem.entry(stem(d)).or_default().1.push(d);
    }
    let mut out = Pairs::default();
    let names = |v: &[&PathBuf]| v.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ");
    for (s, (r, d)) in &by_stem {
        match (r.as_slice(), d.as_slice()) {
            ([r], [d]) => out.pairs.push(((*r).clone(), (*d).clone())),
            ([], _) => {} // depth without colour: nothing to run
            (r, []) => out.unpaired.push(format!("{}: no depth file with stem {s} in {}", names(r), depth.display())),
            (r, d) => out.unpaired.push(format!(
                "stem {s}: {} RGB ({}) and {} depth ({}) files; expected one of each",
                r.len(),
                names(r),
                d.len(),
                names(d)
            )),
        }
    }
    for u in &out.unpaired {
        eprintln!("citrus-loc: {u}: skipped");
    }
    if out.pairs.is_empty() {
        return Err(Error::invalid(format!("no RGB/depth pairs in {} and {}", rgb.display(), depth.display())));
    }
    Ok(out)
}

/// `summary.json` of a run.
#[derive(Debug, Serialize)]
pub struct RunSummary {
    /// Frames found.
    pub frames: usize,
    /// Frames processed now.
    pub processed: usize,
    /// Frames skipped because their output existed.
    pub skipped: usize,
    /// Frames that failed, with the reason.
    pub failed: Vec<(String, String)>,
    /// Fruit found in the processed frames.
    pub fruit: usize,
    /// Backend of the GPU stages.
    pub backend: String,
    /// Detector.
    pub detector: String,
    /// Mean time per processed frame after detection, ms.
    pub mean_ms_after_detection: f64,
    /// Fruit of the processed frames whose shape fit was refused: Algorithm 1's sizes kept
    /// (`location.size_source`).
    pub size_fit_refused: usize,
    /// Input files that paired with no other (or with several), with the reason; they were skipped.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub unpaired: Vec<String>,
    /// Set when the run stopped early because a write found the disk full: that write's error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
    /// With `--track`: the fruit counted over the frames (`tracks.json` lists them).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub counted_fruit: Option<usize>,
    /// The one-time setup of the chain (device, shader pipelines), ms: no frame's time includes it.
    pub setup_ms: f64,
}

/// Creates the output folder (checking that it is writable) and takes its lock, opens the chain and
/// the detector, and makes an empty summary of `frames` frames.
pub(crate) fn start_run(
    a: &RunArgs,
    frames: usize,
) -> Result<(Pipeline, AnyDetector, RunSummary, citrus_loc::files::DirLock)> {
    crate::cli::create_out_dir(&a.out)?;
    let lock = citrus_loc::files::DirLock::acquire(&a.out)?;
    let probe = a.out.join(".write-test");
    std::fs::write(&probe, b"").map_err(|e| Error::io(&a.out, e))?;
    let _ = std::fs::remove_file(&probe);
    // A killed run's temporary files (the lock makes this run the only writer).
    citrus_loc::files::remove_stale_temporaries(&a.out);
    let pipe = Pipeline::new(a.chain.options()?)?;
    let det = a.model.detector()?;
    let s = RunSummary {
        frames,
        processed: 0,
        skipped: 0,
        failed: Vec::new(),
        fruit: 0,
        backend: pipe.backend().to_string(),
        detector: det.name(),
        mean_ms_after_detection: 0.0,
        size_fit_refused: 0,
        unpaired: Vec::new(),
        stopped: None,
        counted_fruit: None,
        setup_ms: pipe.setup_ms(),
    };
    Ok((pipe, det, s, lock))
}

/// The progress line of frame `i` (from 0) of `n`, with the time left estimated from `t0`.
pub(crate) fn progress(i: usize, n: usize, t0: Instant, name: &str, status: &str) {
    let el = t0.elapsed().as_secs_f64();
    let eta = el / (i + 1) as f64 * (n - i - 1) as f64;
    let bar = "#".repeat((i + 1) * 20 / n) + &".".repeat(20 - (i + 1) * 20 / n);
    eprintln!("[{bar}] {}/{} {name}: {status}  (ETA {eta:.0} s)", i + 1, n);
}

/// Writes `summary.json` (`full`: the summary with anything a run adds to it), prints the summary,
/// and fails when a frame failed; a run stopped by a full disk fails with [`disk_full_error`]
/// (its summary written if there is room).
pub(crate) fn finish_run<T: Serialize>(a: &RunArgs, s: &RunSummary, full: &T, json: bool) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(full).map_err(|e| Error::invalid(e.to_string()))?;
    let written = write_atomic(&a.out.join("summary.json"), &bytes);
    if let Some(why) = &s.stopped {
        if why == crate::cli::signals::INTERRUPTED {
            return Err(interrupted_error(s, written.is_ok()));
        }
        return Err(disk_full_error(&a.out, s, why, written.is_ok()));
    }
    written?;
    if json {
        print_json(full)?;
    } else {
        println!(
            "run: {} frames, {} processed, {} skipped, {} failed, {} fruit; {} on {}; {:.1} ms/frame after detection",
            s.frames,
            s.processed,
            s.skipped,
            s.failed.len(),
            s.fruit,
            s.detector,
            s.backend,
            s.mean_ms_after_detection
        );
    }
    if !s.failed.is_empty() {
        let list: Vec<String> = s.failed.iter().map(|(n, e)| format!("{n}: {e}")).collect();
        return Err(Error::invalid(format!("{} frame(s) failed:\n  {}", s.failed.len(), list.join("\n  "))));
    }
    if !s.unpaired.is_empty() && !a.allow_unpaired {
        return Err(Error::invalid(format!(
            "{} input(s) left unpaired and skipped:\n  {}\n(--allow-unpaired accepts them)",
            s.unpaired.len(),
            s.unpaired.join("\n  ")
        )));
    }
    Ok(())
}

/// The error of a run stopped by SIGINT or SIGTERM: what is intact and that a rerun resumes.
pub(crate) fn interrupted_error(s: &RunSummary, summary_written: bool) -> Error {
    let sig = crate::cli::signals::received().map_or("a signal", crate::cli::signals::name);
    let left = s.frames.saturating_sub(s.processed + s.skipped + s.failed.len());
    let summary = if summary_written { "summary.json written" } else { "summary.json could not be written" };
    Error::invalid(format!(
        "interrupted by {sig}: the {} finished frames are intact ({} written now, {} done before), \
         {left} frames were not processed ({summary}); rerun the same command to resume",
        s.processed + s.skipped,
        s.processed,
        s.skipped
    ))
}

/// The error of a run stopped by a full disk: it names the output folder, says what is intact and
/// how to go on.
pub(crate) fn disk_full_error(out: &Path, s: &RunSummary, why: &str, summary_written: bool) -> Error {
    let left = s.frames.saturating_sub(s.processed + s.skipped + s.failed.len());
    let summary = if summary_written { "summary.json written" } else { "no room for summary.json either" };
    let message = format!(
        "no space left on device: the run stopped at the first write that failed ({why}); \
         the {} finished frames are intact, {left} frames were not processed ({summary}); \
         free some space and rerun the same command to resume",
        s.processed + s.skipped
    );
    Error::io(out, std::io::Error::new(std::io::ErrorKind::StorageFull, message))
}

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
    /// Most waiting frames the chain takes in one batch (GPU: one submission for all; each frame's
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

/// The bag options of `citrus-loc run`.
#[cfg(feature = "ros2")]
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

#[cfg(feature = "ros2")]
impl BagArgs {
    /// The three topics, or an error naming the flags missing.
    pub fn topics(&self) -> Result<citrus_loc::ros2::BagTopics> {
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
                Ok(citrus_loc::ros2::BagTopics { rgb: rgb.clone(), depth: depth.clone(), info: info.clone() })
            }
            _ => Err(Error::invalid(format!("--bag needs {}", missing.join(", ")))),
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

/// The settings a frame JSON records, if it exists and records them.
pub(crate) fn recorded_settings(json: &Path) -> Option<serde_json::Value> {
    let bytes = citrus_loc::files::read_capped(json, citrus_loc::files::MAX_TEXT_BYTES, "frame JSON").ok()?;
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    Some(v.get_mut("provenance")?.get_mut("settings")?.take())
}
