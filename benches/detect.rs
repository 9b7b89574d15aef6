//! Detection timings on YOLOX-Nano (416): whole frame (pre-processing, inference, decoding + NMS) at
//! batch 1 and 4 for tract and ONNX Runtime, and pre-processing + decoding alone. First, the colour
//! proposals (no model) on 1080p frames: an easy scene, a hard orchard scene with and without its
//! depth, and the shared 12 MP photo.
//!
//! ort's API is process-global, so without `CITRUS_BENCH_RUNTIME` this binary runs itself once per
//! runtime. ONNX Runtime comes from `ORT_DYLIB_PATH` or python3's `onnxruntime` package.

#[path = "../tests/common/mod.rs"]
mod common;

use citrus_loc::detect::{Detector, DetectorOptions, Runtime};
use citrus_loc::image_io::load_rgb;
use common::data_root;
use criterion::{Criterion, Throughput};
use std::path::PathBuf;
use std::process::Command;

fn ort_lib() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Some(PathBuf::from(p));
    }
    let py = "import glob, os, onnxruntime; print(sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), 'capi', 'libonnxruntime.so.*')))[-1])";
    let out = Command::new("python3").args(["-c", py]).output().ok()?;
    let p = PathBuf::from(String::from_utf8(out.stdout).ok()?.trim());
    p.exists().then_some(p)
}

fn bench(runtime: Runtime) {
    let root = data_root();
    let model = root.join("models/yolox_nano.onnx");
    let frames = ["citrus/paper_fig_2dbbox.png", "citrus/paper_fig_3dbbox.png"];
    if !model.exists() || frames.iter().any(|f| !root.join(f).exists()) {
        println!("SKIP detect bench: {} is absent", root.display());
        return;
    }
    let mut opts = DetectorOptions { runtime, ..Default::default() };
    if runtime == Runtime::OnnxRuntime {
        let Some(lib) = ort_lib() else {
            println!("SKIP detect bench on onnxruntime: no library (ORT_DYLIB_PATH or pip install onnxruntime)");
            return;
        };
        opts.ort_lib = Some(lib);
    }
    let imgs: Vec<_> = frames.iter().map(|f| load_rgb(&root.join(f)).expect("frame")).collect();
    let mut c = Criterion::default().configure_from_args();
    let one = [&imgs[0]];
    let four = [&imgs[0], &imgs[1], &imgs[0], &imgs[1]];
    // ONNX Runtime also with one intra-op thread: on a loaded machine its spinning threads compete.
    let variants: &[(Option<usize>, &str)] =
        if runtime == Runtime::OnnxRuntime { &[(None, ""), (Some(1), "_1thread")] } else { &[(None, "")] };
    let mut det = None;
    for &(threads, suffix) in variants {
        let mut d = Detector::new(&model, DetectorOptions { threads, ..opts.clone() }).expect("model");
        let name = format!("detect_{}{suffix}", runtime.name());
        for (n, batch) in [(1usize, &one[..]), (4, &four[..])] {
            let mut g = c.benchmark_group(&name);
            g.throughput(Throughput::Elements(n as u64));
            g.bench_function(format!("frame_batch{n}"), |b| b.iter(|| d.detect_batch(batch).expect("detect")));
            g.finish();
        }
        // The model run alone, to set pre-processing and decoding against it.
        let mut input = Vec::new();
        d.preprocess(&one, 1, &mut input);
        c.benchmark_group(&name).bench_function("infer_only_batch1", |b| b.iter(|| d.run(&input, 1).expect("run")));
        det.get_or_insert(d);
    }
    let mut det = det.expect("one detector");
    // Pre-processing and decoding alone, on a real output of the model (runtime-independent work).
    if runtime == Runtime::Tract {
        let mut input = Vec::new();
        let lbs = det.preprocess(&one, 1, &mut input);
        let (shape, raw) = det.run(&input, 1).expect("run");
        let mut g = c.benchmark_group("detect_cpu");
        g.bench_function("preprocess_1280x720", |b| b.iter(|| det.preprocess(&one, 1, &mut input)));
        g.bench_function("decode_nms", |b| b.iter(|| det.postprocess(&shape, &raw, &lbs).expect("post")));
        g.finish();
    }
    c.final_summary();
}

/// The colour proposals at 1080p (the budget: at most 30 ms a frame on the project machine).
fn colour_bench() {
    use citrus_loc::detect::ColourProposals;
    use citrus_loc::synth::orchard::{Conditions, hard_scene};
    use citrus_loc::synth::{SceneConfig, generate};
    let mut c = Criterion::default().configure_from_args();
    let det = ColourProposals::default();
    let easy = generate(&SceneConfig { seed: 1, ..Default::default() }).expect("easy scene");
    let hard = hard_scene(1001, Conditions::all()).expect("hard scene").scene;
    let mut g = c.benchmark_group("colour_proposals");
    g.bench_function("easy_1080p", |b| b.iter(|| det.detect(&easy.rgb).expect("detect")));
    g.bench_function("hard_1080p_rgb", |b| b.iter(|| det.detect(&hard.rgb).expect("detect")));
    g.bench_function("hard_1080p_depth", |b| {
        b.iter(|| det.detect_with(&hard.rgb, Some(&hard.depth_mm), Some(&hard.camera)).expect("detect"))
    });
    let photo = data_root().join("orange/orchard_113749.jpg");
    if photo.exists() {
        let img = load_rgb(&photo).expect("photo");
        g.bench_function("photo_4032x3024", |b| b.iter(|| det.detect(&img).expect("detect")));
    }
    g.finish();
}

fn main() {
    if std::env::var_os("CITRUS_BENCH_RUNTIME").is_none() {
        colour_bench();
    }
    match std::env::var("CITRUS_BENCH_RUNTIME").as_deref() {
        Ok("tract") => bench(Runtime::Tract),
        Ok("onnxruntime") => bench(Runtime::OnnxRuntime),
        Ok(other) => panic!("CITRUS_BENCH_RUNTIME={other}: expected tract or onnxruntime"),
        Err(_) => {
            let exe = std::env::current_exe().expect("own path");
            for rt in ["tract", "onnxruntime"] {
                let st = Command::new(&exe)
                    .args(std::env::args_os().skip(1))
                    .env("CITRUS_BENCH_RUNTIME", rt)
                    .status()
                    .expect("run the bench for one runtime");
                assert!(st.success(), "bench on {rt} failed");
            }
        }
    }
}
