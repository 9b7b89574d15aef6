//! `citrus-loc run` (the whole chain on RGB-D frames, one pair or folders) and `citrus-loc demo`.

use crate::cli::detect::{AnyDetector, ModelArgs};
use crate::cli::print_json;
use citrus_loc::backend::Backend;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::write_atomic;
use citrus_loc::locate::{DiameterMode, DzModel, LocateOptions, SizeMode, WidthMode};
use citrus_loc::output::write_frame;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::restore::RestoreOptions;
use citrus_loc::restore::depth_io::DepthUnits;
use citrus_loc::synth::{SceneConfig, generate};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Options of the chain shared by `run` and `demo`.
#[derive(Debug, clap::Args, serde::Serialize)]
pub struct ChainArgs {
    /// Backend of the GPU stages.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// d_z regression written by `citrus-loc fit-dz` (default: the paper's coefficients).
    #[arg(long)]
    pub dz_model: Option<PathBuf>,
    /// How d_x, d_y are measured: between the extreme pixels' outer edges (default) or centres.
    #[arg(long, value_enum, default_value_t = WidthMode::default())]
    pub width_mode: WidthMode,
    /// The paper's axis difference X_C - X_A (default), or the 3D chord |C - A|, exact off axis.
    #[arg(long, value_enum, default_value_t = DiameterMode::default())]
    pub diameter_mode: DiameterMode,
    /// How the size is measured: `fit` (default: an ellipse fitted to the silhouette, an ellipsoid to the
    /// depth; docs/localization.md) or `algorithm1` (the paper's extreme pixels and d_z regression).
    #[arg(long, value_enum, default_value_t = SizeMode::default())]
    pub size_mode: SizeMode,
    /// Kriging neighbours per restored pixel.
    #[arg(long, default_value_t = 16)]
    pub k: usize,
}

impl ChainArgs {
    /// The pipeline options these arguments ask for.
    pub fn options(&self) -> Result<PipelineOptions> {
        let dz_model = match &self.dz_model {
            Some(p) => DzModel::load(p)?,
            None => DzModel::default(),
        };
        Ok(PipelineOptions {
            backend: self.backend,
            restore: RestoreOptions { k: self.k, ..Default::default() },
            locate: LocateOptions {
                width_mode: self.width_mode,
                diameter_mode: self.diameter_mode,
                dz_model,
                size_mode: self.size_mode,
            },
            ..Default::default()
        })
    }
}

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
    pub bag: crate::cli::bag::BagArgs,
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
    pub throughput: crate::cli::folder::ThroughputArgs,
}

/// `citrus-loc demo` arguments.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "citrus-demo")]
    pub out: PathBuf,
    /// Seed of the generated scene.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of fruit.
    #[arg(long, default_value_t = 8)]
    pub fruit: usize,
    /// Options of the chain.
    #[command(flatten)]
    pub chain: ChainArgs,
    /// Detector options (without `--model`, the colour proposals are used).
    #[command(flatten)]
    pub model: ModelArgs,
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

pub(crate) fn detector_name(d: &AnyDetector) -> String {
    match d {
        #[cfg(feature = "onnx")]
        AnyDetector::Model(..) => format!("model ({})", d.runtime()),
        AnyDetector::Colour(_) => "colour proposals".into(),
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
    /// Fruit of the processed frames whose shape fit was refused: Algorithm 1's sizes kept
    /// (`location.size_source`).
    pub size_fit_refused: usize,
    /// Backend of the GPU stages.
    pub backend: String,
    /// Detector.
    pub detector: String,
    /// Mean time per processed frame after detection, ms.
    pub mean_ms_after_detection: f64,
    /// Input files that paired with no other (or with several), with the reason; they were skipped.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub unpaired: Vec<String>,
    /// Set when the run stopped early because a write found the disk full: that write's error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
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
    let det = AnyDetector::new(&a.model)?;
    let s = RunSummary {
        frames,
        processed: 0,
        skipped: 0,
        failed: Vec::new(),
        fruit: 0,
        size_fit_refused: 0,
        backend: pipe.backend().to_string(),
        detector: detector_name(&det),
        mean_ms_after_detection: 0.0,
        unpaired: Vec::new(),
        stopped: None,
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

/// Runs `run`: a bag, or folders through the pipelined runner ([`crate::cli::folder::run`]).
pub fn run(a: &RunArgs, json: bool) -> Result<()> {
    // Bounds first, before any file is read or any frame detected.
    crate::cli::checks::check_model_args(&a.model)?;
    crate::cli::checks::check_k(a.chain.k)?;
    if !(a.depth_scale.is_finite() && a.depth_scale > 0.0) {
        return Err(Error::invalid(format!("--depth-scale {}: expected a number > 0 (mm = value x F)", a.depth_scale)));
    }
    crate::cli::signals::install();
    #[cfg(feature = "ros2")]
    if a.bag.bag.is_some() {
        if a.boxes.is_some() {
            return Err(Error::invalid("--boxes pairs files with frames by stem: it takes --rgb/--depth, not --bag"));
        }
        return crate::cli::bag::run(a, json);
    }
    crate::cli::folder::run(a, json)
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

/// One fruit of the demo, matched to its ground truth.
#[derive(Debug, Serialize)]
pub struct DemoFruit {
    /// Truth index.
    pub truth: usize,
    /// Detection index.
    pub detection: usize,
    /// IoU of the boxes.
    pub iou: f64,
    /// |d - d_true|, mm (None where the distance was not found).
    pub distance_err_mm: Option<f64>,
    /// |d_x - d_x true|, mm.
    pub dx_err_mm: Option<f64>,
    /// |d_y - d_y true|, mm.
    pub dy_err_mm: Option<f64>,
    /// |d_z - d_z true|, mm.
    pub dz_err_mm: Option<f64>,
}

/// The demo's report.
#[derive(Debug, Serialize)]
pub struct DemoReport {
    /// Backend of the GPU stages.
    pub backend: String,
    /// Detector.
    pub detector: String,
    /// Fruit in the scene.
    pub truth_fruit: usize,
    /// Boxes detected.
    pub detections: usize,
    /// Matched pairs.
    pub matched: Vec<DemoFruit>,
    /// Mean absolute errors (d, d_x, d_y, d_z), mm.
    pub mae_mm: [Option<f64>; 4],
    /// How the sizes were measured.
    pub size_mode: SizeMode,
    /// Time after detection, ms.
    pub ms_after_detection: f64,
    /// Output folder.
    pub out: String,
}

fn mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Runs `demo`.
pub fn demo(a: &DemoArgs, json: bool) -> Result<()> {
    crate::cli::checks::check_model_args(&a.model)?;
    crate::cli::checks::check_k(a.chain.k)?;
    let scene = generate(&SceneConfig { seed: a.seed, n_fruit: a.fruit, ..Default::default() })?;
    crate::cli::create_out_dir(&a.out)?;
    scene.write_to_dir(&a.out, "scene")?;
    let pipe = Pipeline::new(a.chain.options()?)?;
    let mut det = AnyDetector::new(&a.model)?;
    let (dets, _) = det.detect(&scene.rgb, &a.model)?;
    let input =
        FrameInput { rgb: (&scene.rgb).into(), depth_mm: &scene.depth_mm, camera: &scene.camera, detections: &dets };
    let o = pipe.run_frame(&input)?;
    write_frame(&a.out, "scene", &input, &o)?;
    // Greedy matching of detections to the truth by IoU.
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (ti, t) in scene.fruits.iter().enumerate() {
        for (di, f) in o.record.fruits.iter().enumerate() {
            let b = f.bbox;
            let v = citrus_loc::rect::iou(t.box_px.edges(), b.edges());
            if v >= 0.3 {
                pairs.push((v, ti, di));
            }
        }
    }
    pairs.sort_by(|x, y| y.0.total_cmp(&x.0));
    let (mut used_t, mut used_d) = (vec![false; scene.fruits.len()], vec![false; o.record.fruits.len()]);
    let mut matched = Vec::new();
    for (v, ti, di) in pairs {
        if used_t[ti] || used_d[di] {
            continue;
        }
        used_t[ti] = true;
        used_d[di] = true;
        let (t, l) = (&scene.fruits[ti], &o.record.fruits[di].location);
        matched.push(DemoFruit {
            truth: ti,
            detection: di,
            iou: v,
            distance_err_mm: l.distance_mm.map(|d| (d - t.distance_mm).abs()),
            dx_err_mm: l.dx_mm.map(|d| (d - t.diameters_mm[0]).abs()),
            dy_err_mm: l.dy_mm.map(|d| (d - t.diameters_mm[1]).abs()),
            dz_err_mm: l.dz_mm.map(|d| (d - t.diameters_mm[2]).abs()),
        });
    }
    matched.sort_by_key(|m| m.truth);
    let report = DemoReport {
        backend: o.record.segment_backend.to_string(),
        detector: detector_name(&det),
        truth_fruit: scene.fruits.len(),
        detections: dets.len(),
        mae_mm: [
            mean(matched.iter().map(|m| m.distance_err_mm)),
            mean(matched.iter().map(|m| m.dx_err_mm)),
            mean(matched.iter().map(|m| m.dy_err_mm)),
            mean(matched.iter().map(|m| m.dz_err_mm)),
        ],
        matched,
        size_mode: a.chain.size_mode,
        ms_after_detection: o.record.times.total_ms,
        out: a.out.display().to_string(),
    };
    let bytes = serde_json::to_vec_pretty(&report).map_err(|e| Error::invalid(e.to_string()))?;
    write_atomic(&a.out.join("demo.json"), &bytes)?;
    if json {
        return print_json(&report);
    }
    let f = |v: Option<f64>| v.map(|x| format!("{x:6.2}")).unwrap_or("     -".into());
    println!("citrus-loc demo: synthetic 1920x1080 orchard frame (seed {}), {} fruit", a.seed, report.truth_fruit);
    println!("backend: {} (restoration: {}); detector: {}", report.backend, o.record.restore_backend, report.detector);
    println!(
        "{} boxes, {} matched to the truth; size mode {}",
        report.detections,
        report.matched.len(),
        match report.size_mode {
            SizeMode::Algorithm1 => "algorithm1 (the paper's; --size-mode fit fits the shape)",
            SizeMode::Fit => "fit (--size-mode algorithm1 for the paper's)",
        }
    );
    println!("fruit  IoU   |d err| |dx err| |dy err| |dz err|  (mm)");
    for m in &report.matched {
        println!(
            "{:5}  {:.2}  {}  {}  {}  {}",
            m.truth,
            m.iou,
            f(m.distance_err_mm),
            f(m.dx_err_mm),
            f(m.dy_err_mm),
            f(m.dz_err_mm)
        );
    }
    println!(
        "mean   ----  {}  {}  {}  {}   (the paper: 3.98, 2.75, 2.52, 2.11 mm)",
        f(report.mae_mm[0]),
        f(report.mae_mm[1]),
        f(report.mae_mm[2]),
        f(report.mae_mm[3])
    );
    println!("{:.1} ms after detection; outputs in {}", report.ms_after_detection, report.out);
    Ok(())
}
