//! The pipelined runner against the sequential one: the same outputs byte for byte (frame JSON
//! without its wall-clock `times`, CSV, overlays, summary) on a folder with a corrupt frame in the
//! middle; a run killed mid-folder (SIGKILL) resumes and ends with the same outputs; a run killed
//! again and again at random moments (seeded) leaves only whole files and ends with a clean run's
//! outputs; in the library, batches with a frame the chain rejects, and the bound on frames in flight.

mod common;

use citrus_loc::Backend;
use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::detect::{ColourProposals, Detection};
use citrus_loc::pipeline::{FrameOutput, Pipeline, PipelineOptions};
use citrus_loc::restore::depth_io::write_png_u16;
use citrus_loc::runner::{Frame, FrameJob, FrameSink, FrameStatus, RunnerOptions, run};
use citrus_loc::synth::{SceneConfig, generate};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const CAM: CameraIntrinsics =
    CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 480.0, cy_px: 270.0, width: 960, height: 540 };

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_runner_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// `n` generated 960x540 frames f0..f{n-1} (seeds from 60), a corrupt `f1b` after f1 when `bad`.
fn folder(dir: &Path, n: u64, bad: bool) -> (PathBuf, PathBuf, PathBuf) {
    folder_with(dir, n, bad, CAM)
}

/// [`folder`] with frames of `cam`'s size.
fn folder_with(dir: &Path, n: u64, bad: bool, cam: CameraIntrinsics) -> (PathBuf, PathBuf, PathBuf) {
    let (rgb, depth) = (dir.join("rgb"), dir.join("depth"));
    std::fs::create_dir_all(&rgb).expect("mkdir");
    std::fs::create_dir_all(&depth).expect("mkdir");
    for i in 0..n {
        let s = generate(&SceneConfig {
            seed: 60 + i,
            n_fruit: 3,
            diameter_px: (50.0, 80.0),
            camera: cam,
            ..Default::default()
        })
        .expect("scene");
        s.rgb.save(rgb.join(format!("f{i}.png"))).expect("rgb");
        write_png_u16(&depth.join(format!("f{i}.png")), s.rgb.width(), s.rgb.height(), s.depth_u16()).expect("depth");
    }
    if bad {
        std::fs::write(rgb.join("f1b.png"), b"\x89PNG\r\n\x1a\ntruncated").expect("corrupt");
        std::fs::copy(depth.join("f1.png"), depth.join("f1b.png")).expect("depth copy");
    }
    let path = dir.join("camera.json");
    cam.save_json(&path).expect("camera");
    (rgb, depth, path)
}

fn command(rgb: &Path, depth: &Path, cam: &Path, out: &Path, extra: &[&str]) -> Command {
    common::run_command(rgb, depth, cam, out, extra)
}

use common::without_times;

/// Every visible file of an output folder, JSON without its times, summary without its mean time.
fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).expect("out dir") {
        let p = e.expect("entry").path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let bytes = std::fs::read(&p).expect("read");
        let bytes = if name == "summary.json" {
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).expect("summary");
            v["mean_ms_after_detection"] = serde_json::Value::Null;
            v["setup_ms"] = serde_json::Value::Null;
            serde_json::to_vec(&v).unwrap()
        } else if name.ends_with(".json") {
            without_times(&String::from_utf8(bytes).expect("utf-8")).into_bytes()
        } else {
            bytes
        };
        m.insert(name, bytes);
    }
    m
}

fn assert_same(a: &BTreeMap<String, Vec<u8>>, b: &BTreeMap<String, Vec<u8>>, what: &str) {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "{what}: file lists");
    for (k, v) in a {
        assert!(v == &b[k], "{what}: {k} differs");
    }
}

#[test]
fn pipelined_outputs_equal_sequential_ones_with_a_bad_frame_in_the_middle() {
    let dir = tmp("equal");
    let (rgb, depth, cam) = folder(&dir, 5, true);
    let mut runs = Vec::new();
    for (name, extra) in [
        ("seq", &["--pipeline", "off"][..]),
        ("pipe", &["--decoders", "2", "--queue-depth", "2"][..]),
        ("pipe_batch", &["--decoders", "3", "--queue-depth", "5", "--batch", "3"][..]),
    ] {
        let out = dir.join(name);
        let o = command(&rgb, &depth, &cam, &out, extra).output().expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: the corrupt frame must fail the run");
        assert!(err.contains("f1b") && err.contains("1 frame(s) failed"), "{name}: {err}");
        // Progress lines come in source order.
        let order: Vec<&str> =
            err.lines().filter_map(|l| l.split_once("] ").map(|(_, r)| r.split(':').next().unwrap_or(""))).collect();
        let want: Vec<String> =
            ["f0", "f1", "f1b", "f2", "f3", "f4"].iter().enumerate().map(|(i, s)| format!("{}/6 {s}", i + 1)).collect();
        assert_eq!(order, want, "{name}: {err}");
        let files = outputs(&out);
        assert!(files.contains_key("f4_depth.png") && !files.contains_key("f1b.json"), "{name}: {:?}", files.keys());
        runs.push((name, files));
    }
    for (name, files) in &runs[1..] {
        assert_same(&runs[0].1, files, name);
    }
    // `--overlays` leaves the JSON and CSV as they are and writes only what it names.
    let out = dir.join("some");
    let o = command(&rgb, &depth, &cam, &out, &["--overlays", "3d,depth", "--png-compression", "small"])
        .output()
        .expect("run");
    assert!(!o.status.success());
    let some = outputs(&out);
    for (k, v) in &runs[0].1 {
        if k.ends_with(".json") || k.ends_with(".csv") {
            assert!(v == &some[k], "--overlays changed {k}");
        }
    }
    assert!(some.contains_key("f0_3d.png") && some.contains_key("f0_depth.png") && !some.contains_key("f0_2d.png"));
    let o = command(&rgb, &depth, &cam, &dir.join("bad"), &["--overlays", "2d,heat"]).output().expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--overlays") && err.contains("heat"), "{err}");
}

#[test]
fn a_run_killed_mid_folder_resumes_with_the_same_outputs() {
    let dir = tmp("kill");
    let (rgb, depth, cam) = folder(&dir, 8, false);
    let reference = dir.join("reference");
    assert!(command(&rgb, &depth, &cam, &reference, &[]).output().expect("run").status.success());
    let out = dir.join("out");
    let mut child = command(&rgb, &depth, &cam, &out, &[]).stderr(Stdio::null()).spawn().expect("spawn");
    // Kill it (SIGKILL) once two frames are complete, while it is writing others.
    let t0 = Instant::now();
    let complete = || {
        std::fs::read_dir(&out)
            .map(|d| d.filter(|e| e.as_ref().is_ok_and(|e| e.file_name().to_string_lossy().ends_with(".json"))).count())
            .unwrap_or(0)
    };
    while complete() < 2 && t0.elapsed() < Duration::from_secs(300) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("wait");
    let done = complete();
    assert!(done >= 2, "the run wrote {done} frames in 300 s");
    assert!(!out.join("summary.json").exists(), "killed before the end: {done} frames complete");
    // A temporary file as a kill during a write leaves it: the rerun removes it.
    std::fs::write(out.join(".f7.csv.tmp999999"), b"partial").expect("stale temporary");
    let o = command(&rgb, &depth, &cam, &out, &[]).output().expect("rerun");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert_eq!(err.matches("skipped (output exists)").count(), done, "{err}");
    let hidden: Vec<String> = std::fs::read_dir(&out)
        .expect("out")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "temporary files left: {hidden:?}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary")).expect("json");
    assert_eq!(
        (summary["processed"].as_u64(), summary["skipped"].as_u64()),
        (Some(8 - done as u64), Some(done as u64))
    );
    // The summary counts this run's frames; every other file equals the uninterrupted run's.
    let (mut a, mut b) = (outputs(&reference), outputs(&out));
    a.remove("summary.json");
    b.remove("summary.json");
    assert_same(&a, &b, "resumed");
}

/// Every visible file of `dir` is whole: frame JSONs and the summary parse, CSVs have the header and
/// whole lines, PNGs decode.
fn assert_whole(dir: &Path, what: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries {
        let p = e.expect("entry").path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let bytes = std::fs::read(&p).expect("read");
        let whole = match p.extension().and_then(|e| e.to_str()) {
            Some("json") => serde_json::from_slice::<serde_json::Value>(&bytes).is_ok(),
            Some("csv") => bytes.starts_with(citrus_loc::output::CSV_HEADER.as_bytes()) && bytes.ends_with(b"\n"),
            Some("png") => image::load_from_memory(&bytes).is_ok(),
            _ => false,
        };
        assert!(whole, "{what}: {name} is not a whole output file");
    }
}

#[test]
fn a_run_killed_at_random_moments_resumes_to_the_clean_runs_outputs() {
    use rand::{Rng, SeedableRng};
    let seed = common::seed("a_run_killed_at_random_moments_resumes_to_the_clean_runs_outputs", 12);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let dir = tmp("kills");
    let cam = CameraIntrinsics { fx_px: 400.0, fy_px: 400.0, cx_px: 240.0, cy_px: 135.0, width: 480, height: 270 };
    let (rgb, depth, cam) = folder_with(&dir, 6, false, cam);
    let reference = dir.join("reference");
    let t0 = Instant::now();
    let o = command(&rgb, &depth, &cam, &reference, &[]).output().expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let clean_ms = t0.elapsed().as_millis() as u64;
    let out = dir.join("out");
    let mut moments = Vec::new();
    let complete = |d: &Path| (0..6).filter(|i| d.join(format!("f{i}.json")).exists()).count() as u64;
    for k in 0..8 {
        // Anywhere from the start (before the lock, before any frame) to a little past the time a
        // clean run would need for the frames left (a resumed run skips the others).
        let left = 6 - complete(&out);
        if left == 0 {
            break;
        }
        let at = Duration::from_millis(rng.gen_range(0..=clean_ms * (left + 2) / 7));
        let mut child = command(&rgb, &depth, &cam, &out, &[]).stderr(Stdio::null()).spawn().expect("spawn");
        std::thread::sleep(at);
        let _ = child.kill();
        let status = child.wait().expect("wait");
        let files = std::fs::read_dir(&out).map(|d| d.count()).unwrap_or(0);
        moments.push(format!(
            "{} ms ({}, {files} files)",
            at.as_millis(),
            if status.success() { "finished" } else { "killed" }
        ));
        assert_whole(&out, &format!("seed {seed}, kill {k} at {} ms", at.as_millis()));
    }
    println!("clean run {clean_ms} ms; kills at {moments:?}");
    let o = command(&rgb, &depth, &cam, &out, &[]).output().expect("resume");
    assert!(o.status.success(), "seed {seed}: {}", String::from_utf8_lossy(&o.stderr));
    assert_whole(&out, "resumed");
    let hidden: Vec<String> = std::fs::read_dir(&out)
        .expect("out")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "seed {seed}: left behind: {hidden:?}");
    // Every frame file equals the clean run's; the summary counts this run's frames, the rest agrees.
    let (mut a, mut b) = (outputs(&reference), outputs(&out));
    let (sa, sb) = (a.remove("summary.json").expect("summary"), b.remove("summary.json").expect("summary"));
    assert_same(&a, &b, &format!("seed {seed}: resumed after kills at {moments:?}"));
    let (sa, sb): (serde_json::Value, serde_json::Value) =
        (serde_json::from_slice(&sa).unwrap(), serde_json::from_slice(&sb).unwrap());
    for k in ["frames", "failed", "backend", "detector"] {
        assert_eq!(sa[k], sb[k], "seed {seed}: summary {k}");
    }
    assert_eq!(sb["processed"].as_u64().unwrap() + sb["skipped"].as_u64().unwrap(), 6, "{sb}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A synthetic frame; `bad_camera` gives it a camera of another size, which only the chain rejects.
struct Job {
    seed: u64,
    bad_camera: bool,
    in_flight: &'static AtomicUsize,
    max_in_flight: &'static AtomicUsize,
}

impl FrameJob for Job {
    fn stem(&self) -> String {
        format!("s{}", self.seed)
    }

    fn load(self) -> citrus_loc::Result<Frame> {
        let cam = CameraIntrinsics { width: 320, height: 240, cx_px: 160.0, cy_px: 120.0, ..CAM };
        let s = generate(&SceneConfig {
            seed: self.seed,
            n_fruit: 2,
            diameter_px: (40.0, 60.0),
            camera: cam,
            ..Default::default()
        })?;
        let n = self.in_flight.fetch_add(1, Ordering::SeqCst) + 1;
        self.max_in_flight.fetch_max(n, Ordering::SeqCst);
        let camera = if self.bad_camera { CameraIntrinsics { width: 640, ..cam } } else { cam };
        Ok(Frame { rgb: s.rgb, depth_mm: s.depth_mm, camera })
    }
}

struct Records {
    out: Vec<(String, serde_json::Value)>,
    in_flight: &'static AtomicUsize,
}

impl FrameSink for Records {
    fn write(&mut self, stem: &str, _: &Frame, _: &[Detection], o: &FrameOutput) -> citrus_loc::Result<()> {
        let mut v = serde_json::to_value(&o.record).expect("record");
        v["times"] = serde_json::Value::Null;
        v["gpu"] = serde_json::Value::Null;
        self.out.push((stem.to_string(), v));
        self.in_flight.fetch_sub(1, Ordering::SeqCst);
        Ok(())
    }
}

#[test]
fn batches_isolate_a_frame_the_chain_rejects_and_frames_in_flight_stay_bounded() {
    let pipe = Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).expect("pipeline");
    let mut results = Vec::new();
    for opts in [
        RunnerOptions { pipelined: false, ..Default::default() },
        RunnerOptions { pipelined: true, decoders: 3, queue_depth: 3, batch: 4 },
        RunnerOptions { pipelined: true, decoders: 1, queue_depth: 1, batch: 2 },
    ] {
        let in_flight: &'static AtomicUsize = Box::leak(Box::new(AtomicUsize::new(0)));
        let max_in_flight: &'static AtomicUsize = Box::leak(Box::new(AtomicUsize::new(0)));
        let jobs = (0..9u64).map(|i| Job { seed: 100 + i, bad_camera: i == 4, in_flight, max_in_flight });
        let mut sink = Records { out: Vec::new(), in_flight };
        let skip = |s: &str| s == "s107";
        let o = run(&pipe, jobs, &mut ColourProposals::default(), &mut sink, &opts, &skip, &mut |_| {});
        let status: Vec<&FrameStatus> = o.reports.iter().map(|r| &r.status).collect();
        assert_eq!(o.reports.iter().map(|r| r.index).collect::<Vec<_>>(), (0..9).collect::<Vec<_>>());
        assert!(matches!(status[4], FrameStatus::Failed(e) if e.contains("camera")), "{opts:?}: {:?}", status[4]);
        assert_eq!(status[7], &FrameStatus::Skipped);
        assert_eq!(status.iter().filter(|s| matches!(s, FrameStatus::Done { .. })).count(), 7, "{opts:?}");
        // The failed frame was loaded but never written.
        let peak = max_in_flight.load(Ordering::SeqCst);
        assert!(peak <= opts.queue_depth.max(1) + 1, "{opts:?}: {peak} frames in flight");
        assert_eq!(o.stats.stages.len(), 4);
        results.push(sink.out);
    }
    assert_eq!(results[0].len(), 7);
    assert_eq!(results[0], results[1]);
    assert_eq!(results[0], results[2]);
}
