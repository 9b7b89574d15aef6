//! A full disk stops a run: on a small tmpfs (a real `ENOSPC` from the kernel) `citrus-loc run` stops
//! at the first write that fails, with one message naming the output folder, leaves no temporary file
//! and every finished frame as a clean run writes it, and exits non-zero; after the filesystem grows,
//! the same command resumes and ends with the clean run's outputs. In the library, a sink that reports
//! a full disk stops the runner (sequential and pipelined) without reading the rest of the source.
//!
//! Mounting needs root: the tmpfs test prints SKIP otherwise (CI runs as root).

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
use std::sync::atomic::{AtomicUsize, Ordering};

const CAM: CameraIntrinsics =
    CameraIntrinsics { fx_px: 300.0, fy_px: 300.0, cx_px: 160.0, cy_px: 120.0, width: 320, height: 240 };
const FRAMES: u64 = 6;
const PAGE: u64 = 4096;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_disk_full_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn scene(seed: u64) -> citrus_loc::synth::Scene {
    let cfg = SceneConfig { seed, n_fruit: 3, diameter_px: (30.0, 50.0), camera: CAM, ..Default::default() };
    generate(&cfg).expect("scene")
}

/// `FRAMES` generated 320x240 frames f0.. in `dir` (rgb/, depth/, camera.json).
fn folder(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let (rgb, depth) = (dir.join("rgb"), dir.join("depth"));
    std::fs::create_dir_all(&rgb).expect("mkdir");
    std::fs::create_dir_all(&depth).expect("mkdir");
    for i in 0..FRAMES {
        let s = scene(200 + i);
        s.rgb.save(rgb.join(format!("f{i}.png"))).expect("rgb");
        write_png_u16(&depth.join(format!("f{i}.png")), 320, 240, s.depth_u16()).expect("depth");
    }
    let cam = dir.join("camera.json");
    CAM.save_json(&cam).expect("camera");
    (rgb, depth, cam)
}

struct Out {
    ok: bool,
    stderr: String,
}

fn citrus_run(rgb: &Path, depth: &Path, cam: &Path, out: &Path) -> Out {
    let o = common::run_command(rgb, depth, cam, out, &[]).output().expect("citrus-loc");
    Out { ok: o.status.success(), stderr: String::from_utf8_lossy(&o.stderr).into_owned() }
}

use common::without_times;

/// Every file of an output folder but the summary (hidden ones too), JSON without its times.
fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).expect("out dir") {
        let p = e.expect("entry").path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name == "summary.json" {
            continue;
        }
        let bytes = std::fs::read(&p).expect("read");
        let bytes = if name.ends_with(".json") {
            without_times(&String::from_utf8(bytes).expect("utf-8")).into_bytes()
        } else {
            bytes
        };
        m.insert(name, bytes);
    }
    m
}

/// Bytes a tmpfs gives the outputs of frame `stem` (whole pages per file).
fn frame_bytes(files: &BTreeMap<String, Vec<u8>>, stem: &str) -> u64 {
    files
        .iter()
        .filter(|(n, _)| n.starts_with(&format!("{stem}.")) || n.starts_with(&format!("{stem}_")))
        .map(|(_, b)| (b.len() as u64).div_ceil(PAGE) * PAGE)
        .sum()
}

#[test]
fn a_full_disk_stops_the_run_keeps_the_finished_frames_and_a_rerun_resumes() {
    let test = "a_full_disk_stops_the_run_keeps_the_finished_frames_and_a_rerun_resumes";
    let dir = tmp("folder");
    let (rgb, depth, cam) = folder(&dir);
    let reference = dir.join("reference");
    let o = citrus_run(&rgb, &depth, &cam, &reference);
    assert!(o.ok, "{}", o.stderr);
    let clean = outputs(&reference);
    // Room for the lock file and two and a half frames: the third frame's writes find the disk full.
    let per_frame = frame_bytes(&clean, "f0");
    assert!(per_frame > 4 * PAGE, "{per_frame} bytes per frame");
    let Some(fs) = common::Tmpfs::mount(test, &dir.join("small"), PAGE + per_frame * 5 / 2) else { return };
    let out = fs.dir.join("out");

    let o = citrus_run(&rgb, &depth, &cam, &out);
    let err = &o.stderr;
    assert!(!o.ok, "a full disk must fail the run: {err}");
    let last = err.lines().last().unwrap_or("");
    assert!(
        last.contains(&out.display().to_string()) && last.contains("no space left on device") && last.contains("rerun"),
        "one clear last message naming the folder: {err}"
    );
    // The run stopped at the first failed write: one frame failed, and it was the last one reported.
    let progress: Vec<&str> = err.lines().filter(|l| l.starts_with('[')).collect();
    assert_eq!(progress.iter().filter(|l| l.contains("FAILED")).count(), 1, "{err}");
    assert!(progress.last().is_some_and(|l| l.contains("FAILED") && l.contains("No space left")), "{err}");
    // No temporary or lock file is left; every finished frame equals the clean run's.
    let partial = outputs(&out);
    let hidden: Vec<&String> = partial.keys().filter(|n| n.starts_with('.')).collect();
    assert!(hidden.is_empty(), "left behind: {hidden:?}");
    let finished: Vec<String> =
        (0..FRAMES).map(|i| format!("f{i}")).filter(|s| partial.contains_key(&format!("{s}.json"))).collect();
    assert!(!finished.is_empty() && finished.len() < FRAMES as usize, "finished: {finished:?}");
    for (name, bytes) in &partial {
        assert!(clean.get(name) == Some(bytes), "{name} differs from the clean run's");
    }
    assert_eq!(progress.len(), finished.len() + 1, "no frame after the failed one was processed: {err}");

    // Space freed: the same command resumes from the finished frames.
    fs.resize(64 << 20);
    let o = citrus_run(&rgb, &depth, &cam, &out);
    assert!(o.ok, "{}", o.stderr);
    assert_eq!(o.stderr.matches("skipped (output exists)").count(), finished.len(), "{}", o.stderr);
    assert_eq!(outputs(&out), clean, "the resumed folder equals the clean run's");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary")).expect("JSON");
    assert!(summary.get("stopped").is_none(), "{summary}");
    drop(fs);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A frame made on the fly; `taken` counts the frames the runner took from the source.
struct Job(u64);

impl FrameJob for Job {
    fn stem(&self) -> String {
        format!("s{}", self.0)
    }

    fn load(self) -> citrus_loc::Result<Frame> {
        let cam = CameraIntrinsics { width: 160, height: 120, cx_px: 80.0, cy_px: 60.0, ..CAM };
        let cfg =
            SceneConfig { seed: self.0, n_fruit: 2, diameter_px: (20.0, 30.0), camera: cam, ..Default::default() };
        let s = generate(&cfg)?;
        Ok(Frame { rgb: s.rgb, depth_mm: s.depth_mm, camera: s.camera })
    }
}

/// Fails the write of frame `full_at` (0-based) with "no space left on device" (`ENOSPC`).
struct FullAt {
    full_at: usize,
    writes: usize,
}

impl FrameSink for FullAt {
    fn write(&mut self, stem: &str, _: &Frame, _: &[Detection], _: &FrameOutput) -> citrus_loc::Result<()> {
        self.writes += 1;
        if self.writes - 1 == self.full_at {
            return Err(citrus_loc::Error::io(format!("out/{stem}.json"), std::io::Error::from_raw_os_error(28)));
        }
        Ok(())
    }
}

#[test]
fn the_runner_stops_at_the_first_write_that_finds_the_disk_full() {
    let pipe = Pipeline::new(PipelineOptions { backend: Backend::Cpu, ..Default::default() }).expect("pipeline");
    for opts in [
        RunnerOptions { pipelined: false, ..Default::default() },
        RunnerOptions { pipelined: true, decoders: 2, queue_depth: 3, batch: 1 },
        RunnerOptions { pipelined: true, decoders: 3, queue_depth: 4, batch: 3 },
    ] {
        let taken = AtomicUsize::new(0);
        let jobs = (0..40u64).map(|i| {
            taken.fetch_add(1, Ordering::SeqCst);
            Job(300 + i)
        });
        let mut sink = FullAt { full_at: 2, writes: 0 };
        let o = run(&pipe, jobs, &mut ColourProposals::default(), &mut sink, &opts, &|_| false, &mut |_| {});
        let status: Vec<&FrameStatus> = o.reports.iter().map(|r| &r.status).collect();
        assert_eq!(status.len(), 3, "{opts:?}: reports up to the failed write: {status:?}");
        assert!(matches!(status[2], FrameStatus::Failed(e) if e.contains("os error 28")), "{opts:?}: {status:?}");
        assert!(o.stopped.as_deref().is_some_and(|e| e.contains("s302")), "{opts:?}: {:?}", o.stopped);
        assert_eq!(sink.writes, 3, "{opts:?}: nothing written after the failed write");
        // The source is read no further than the frames in flight when the write failed.
        let n = taken.load(Ordering::SeqCst);
        assert!(n <= 3 + opts.queue_depth + 1, "{opts:?}: {n} frames taken from the source");
    }
    // Another write error is the frame's alone: the run goes on.
    struct Denied(usize);
    impl FrameSink for Denied {
        fn write(&mut self, _: &str, _: &Frame, _: &[Detection], _: &FrameOutput) -> citrus_loc::Result<()> {
            self.0 += 1;
            let e = std::io::Error::from(std::io::ErrorKind::PermissionDenied);
            if self.0 == 1 { Err(citrus_loc::Error::io("out/s0.json", e)) } else { Ok(()) }
        }
    }
    let mut sink = Denied(0);
    let jobs = (0..4u64).map(|i| Job(300 + i));
    let o = run(
        &pipe,
        jobs,
        &mut ColourProposals::default(),
        &mut sink,
        &RunnerOptions::default(),
        &|_| false,
        &mut |_| {},
    );
    assert_eq!((o.reports.len(), sink.0, o.stopped), (4, 4, None));
}
