//! `citrus-loc run --bag` end to end: synthetic scenes are packed into ROS 2 bags by
//! `scripts/make_test_bag.py` (the `mcap` and `mcap-ros2-support` Python packages), the binary runs
//! on them, and the per-frame results must equal a PNG-folder run of the same frames; the output
//! `detections.mcap` must decode with `mcap_ros2.reader` (`scripts/check_bag_output.py`) to the same
//! centres and sizes in metres. Bad bags must give clear errors naming the topic or the message, and
//! the frames after a bad message must still be processed.
//!
//! Without the Python packages the tests print SKIP, and fail when `CITRUS_REQUIRE_DATA=1` (CI).
#![cfg(feature = "ros2")]

mod common;

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::synth::{SceneConfig, generate};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const RGB: &str = "/zed2/zed_node/rgb/image_rect_color";
const DEPTH: &str = "/zed2/zed_node/depth/depth_registered";
const INFO: &str = "/zed2/zed_node/rgb/camera_info";

fn have_python() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import mcap, mcap_ros2, cv2, numpy"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        if std::env::var("CITRUS_REQUIRE_DATA").as_deref() == Ok("1") {
            panic!("python3 lacks mcap / mcap-ros2-support (pip install mcap mcap-ros2-support)");
        }
        eprintln!("SKIP: python3 lacks mcap / mcap-ros2-support");
    }
    ok
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_bag_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// `n` synthetic 640x480 frames f0..f{n-1} in `dir` (rgb/, depth/, camera.json); fixed seeds.
fn frames(dir: &Path, n: u64) {
    let camera = CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
    for i in 0..n {
        let cfg = SceneConfig {
            seed: 70 + i,
            n_fruit: 3,
            diameter_px: (60.0, 90.0),
            n_leaves: 12,
            camera,
            ..Default::default()
        };
        generate(&cfg).expect("scene").write_to_dir(dir, &format!("f{i}")).expect("write scene");
    }
}

/// Runs `make_test_bag.py`; returns the manifest.
fn make_bag(frames: &Path, bag: &Path, args: &[&str]) -> Value {
    let o = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/make_test_bag.py"))
        .arg("--frames")
        .arg(frames)
        .arg("--out")
        .arg(bag)
        .args(args)
        .output()
        .expect("python3");
    assert!(o.status.success(), "make_test_bag.py {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("manifest JSON")
}

struct Out {
    ok: bool,
    stderr: String,
}

fn citrus(args: &[&str], paths: &[(&str, &Path)]) -> Out {
    citrus_on("cpu", args, paths)
}

fn citrus_on(backend: &str, args: &[&str], paths: &[(&str, &Path)]) -> Out {
    let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    c.args(["run", "--backend", backend]).args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    let o = c.output().expect("citrus-loc");
    Out { ok: o.status.success(), stderr: String::from_utf8_lossy(&o.stderr).into_owned() }
}

fn run_bag(bag: &Path, out: &Path, extra: &[&str]) -> Out {
    run_bag_on("cpu", bag, out, extra)
}

fn run_bag_on(backend: &str, bag: &Path, out: &Path, extra: &[&str]) -> Out {
    let mut args = vec!["--rgb-topic", RGB, "--depth-topic", DEPTH, "--info-topic", INFO];
    args.extend_from_slice(extra);
    citrus_on(backend, &args, &[("--bag", bag), ("--out", out)])
}

fn png_run(backend: &str, src: &Path, out: &Path) {
    let paths = [
        ("--rgb", &src.join("rgb")),
        ("--depth", &src.join("depth")),
        ("--camera", &src.join("camera.json")),
        ("--out", &out.to_path_buf()),
    ];
    let paths: Vec<(&str, &Path)> = paths.iter().map(|(f, p)| (*f, p.as_path())).collect();
    let o = citrus_on(backend, &[], &paths);
    assert!(o.ok, "{}", o.stderr);
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).expect("JSON")
}

/// The frame JSON without what may differ between runs (times), exists only in bag runs, or names
/// the input files (provenance).
fn comparable(mut v: Value) -> Value {
    let o = v.as_object_mut().expect("object");
    for k in ["times", "gpu", "stamp_ns", "frame_id", "provenance"] {
        o.remove(k);
    }
    v
}

fn check_output(out: &Path, frames: usize) -> Value {
    let o = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/check_bag_output.py"))
        .arg(out)
        .args(["--frames", &frames.to_string()])
        .output()
        .expect("python3");
    assert!(o.status.success(), "check_bag_output.py: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("report JSON")
}

/// Where `a` and `b` differ: every string, integer and structure equal, floats within `rel` (relative).
fn diff(a: &Value, b: &Value, rel: f64, at: &str) -> Option<String> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            if x.keys().ne(y.keys()) {
                return Some(format!("{at}: keys {:?} vs {:?}", x.keys(), y.keys()));
            }
            x.iter().find_map(|(k, v)| diff(v, &y[k], rel, &format!("{at}.{k}")))
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            x.iter().zip(y).enumerate().find_map(|(i, (u, v))| diff(u, v, rel, &format!("{at}[{i}]")))
        }
        (Value::Number(x), Value::Number(y)) if x.is_f64() && y.is_f64() => {
            let (u, v) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            ((u - v).abs() > rel * u.abs().max(v.abs()).max(1.0)).then(|| format!("{at}: {u} vs {v}"))
        }
        _ => (a != b).then(|| format!("{at}: {a} vs {b}")),
    }
}

/// Every bag frame of `manifest` that is not dropped or bad equals the PNG run's frame of its stem:
/// exactly, or within `rel` for floats (depth in f32 metres is not whole millimetres).
fn assert_same_as_png(manifest: &Value, bag_out: &Path, png_out: &Path, skip: &[usize], rel: f64) -> usize {
    let mut n = 0;
    for f in manifest["frames"].as_array().expect("frames") {
        let i = f["index"].as_u64().unwrap() as usize;
        if skip.contains(&i) {
            continue;
        }
        let stamp = f["stamp_ns"].as_u64().unwrap();
        let b = read_json(&bag_out.join(format!("{stamp}.json")));
        assert_eq!(b["stamp_ns"].as_u64(), Some(stamp));
        assert_eq!(b["frame_id"], "zed_left_camera_optical_frame");
        let p = read_json(&png_out.join(format!("{}.json", f["stem"].as_str().unwrap())));
        assert!(p.get("stamp_ns").is_none() && p.get("frame_id").is_none(), "folder JSON must not change");
        assert!(!p["fruits"].as_array().unwrap().is_empty(), "the scene must have fruit");
        if let Some(d) = diff(&comparable(b), &comparable(p), rel, "") {
            panic!("frame {i} differs from the PNG run at {d}");
        }
        assert!(bag_out.join(format!("{stamp}_3d.png")).exists() && bag_out.join(format!("{stamp}.csv")).exists());
        n += 1;
    }
    n
}

#[test]
fn bags_give_the_png_runs_results_and_a_valid_detections_mcap() {
    if !have_python() {
        return;
    }
    let dir = tmp("same");
    let src = dir.join("frames");
    frames(&src, 4);
    let png_out = dir.join("png");
    png_run("cpu", &src, &png_out);

    // Colour orders, depth encodings, compressions, padded rows, a late depth stamp, a dropped depth.
    // 16UC1 gives the PNG's millimetres exactly; 32FC1 metres are within an f32 step (3e-5 mm at 500 mm).
    let cases: [(&str, &[&str], &[usize], f64); 5] = [
        (
            "bgr8_16uc1_zstd",
            &["--colour", "bgr8", "--pad", "8", "--depth-offset-ms", "1=4", "--drop-depth", "2"],
            &[2],
            0.0,
        ),
        (
            "rgba8_32fc1_lz4",
            &["--colour", "rgba8", "--depth", "32FC1", "--compression", "lz4", "--depth-offset-ms", "0=-7,3=12"],
            &[],
            1e-4,
        ),
        (
            "bgra8_32fc1_none",
            &["--colour", "bgra8", "--depth", "32FC1", "--compression", "none", "--pad", "4"],
            &[],
            1e-4,
        ),
        ("rgb8_16uc1_none", &["--colour", "rgb8", "--compression", "none"], &[], 0.0),
        ("png_16uc1_zstd", &["--colour", "png"], &[], 0.0),
    ];
    for (name, args, dropped, rel) in cases {
        let bag = dir.join(format!("{name}.mcap"));
        let out = dir.join(name);
        let manifest = make_bag(&src, &bag, args);
        let o = run_bag(&bag, &out, &["--batch", "3", "--allow-unpaired"]);
        assert!(o.ok, "{name}: {}", o.stderr);
        let n = assert_same_as_png(&manifest, &out, &png_out, dropped, rel);
        assert_eq!(n, 4 - dropped.len(), "{name}");
        let s = read_json(&out.join("summary.json"));
        assert_eq!(s["processed"].as_u64(), Some(n as u64), "{name}: {s}");
        assert_eq!(s["bag"]["unpaired_colour"].as_u64(), Some(dropped.len() as u64), "{name}: {s}");
        assert_eq!(s["bag"]["unpaired_depth"].as_u64(), Some(0), "{name}: {s}");
        let r = check_output(&out, n);
        assert!(r["detections"].as_u64().unwrap() >= n as u64, "{name}: {r}");
        eprintln!("{name}: {r}");
    }

    // JPEG colour is lossy: the frames run, the output decodes.
    let bag = dir.join("jpeg.mcap");
    make_bag(&src, &bag, &["--colour", "jpeg"]);
    let out = dir.join("jpeg");
    let o = run_bag(&bag, &out, &[]);
    assert!(o.ok, "{}", o.stderr);
    assert_eq!(read_json(&out.join("summary.json"))["processed"], 4);
    check_output(&out, 4);

    // A depth stamp beyond the tolerance leaves its colour unpaired.
    let bag = dir.join("late.mcap");
    make_bag(&src, &bag, &["--depth-offset-ms", "1=30"]);
    let out = dir.join("late");
    // Unpaired frames make the exit status non-zero, naming the stamp; --allow-unpaired accepts them.
    let o = run_bag(&bag, &out, &[]);
    let late = 1_700_000_000_100_000_000u64;
    assert!(!o.ok && o.stderr.contains(&format!("(stamps {late} ns)")), "{}", o.stderr);
    assert!(o.stderr.contains("--allow-unpaired"), "{}", o.stderr);
    assert_eq!(read_json(&out.join("summary.json"))["bag"]["unpaired_colour"], 1);
    assert!(run_bag(&bag, &out, &["--allow-unpaired"]).ok);
    let out = dir.join("late_tol");
    assert!(run_bag(&bag, &out, &["--sync-tol-ms", "35"]).ok);
    assert_eq!(read_json(&out.join("summary.json"))["processed"], 4);

    // Resume: a rerun skips every frame and still writes all of them to detections.mcap.
    let out = dir.join("bgr8_16uc1_zstd");
    let stamp = 1_700_000_000_000_000_000u64;
    std::fs::remove_file(out.join(format!("{}.json", stamp + 300_000_000))).expect("rm");
    let o = run_bag(&dir.join("bgr8_16uc1_zstd.mcap"), &out, &[]);
    assert!(o.ok, "{}", o.stderr);
    assert!(o.stderr.contains(&format!("{stamp}: skipped")) && o.stderr.contains("3/3"), "{}", o.stderr);
    let s = read_json(&out.join("summary.json"));
    assert_eq!((s["skipped"].as_u64(), s["processed"].as_u64()), (Some(2), Some(1)), "{s}");
    check_output(&out, 3);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_bags_give_clear_errors_and_later_frames_go_on() {
    if !have_python() {
        return;
    }
    let dir = tmp("bad");
    let src = dir.join("frames");
    frames(&src, 5);
    let bag = dir.join("good.mcap");
    make_bag(&src, &bag, &[]);

    // A missing topic: the error lists the topics there are.
    let out = dir.join("missing");
    let o = citrus(
        &["--rgb-topic", "/camera/color/image_raw", "--depth-topic", DEPTH, "--info-topic", INFO],
        &[("--bag", &bag), ("--out", &out)],
    );
    assert!(!o.ok);
    assert!(o.stderr.contains("/camera/color/image_raw not in the bag") && o.stderr.contains(RGB), "{}", o.stderr);
    assert!(o.stderr.contains("sensor_msgs/msg/CameraInfo, 5 messages"), "{}", o.stderr);
    // Neither input set complete.
    let o = citrus(&["--rgb-topic", RGB], &[("--bag", &bag), ("--out", &out)]);
    assert!(!o.ok && o.stderr.contains("--bag needs --depth-topic, --info-topic"), "{}", o.stderr);
    let o = citrus(&[], &[("--rgb", &src.join("rgb")), ("--out", &out)]);
    assert!(!o.ok && o.stderr.contains("run needs --rgb, --depth and --camera (or --bag"), "{}", o.stderr);

    // Unknown encoding, step too small, CDR cut short: those frames fail, the others are written.
    let bad = dir.join("bad.mcap");
    let manifest = make_bag(&src, &bad, &["--bad-encoding", "1", "--bad-step", "2", "--cut-cdr", "3"]);
    let out = dir.join("bad");
    let o = run_bag(&bad, &out, &["--batch", "2"]);
    assert!(!o.ok, "failed frames must make the exit status non-zero");
    let e = &o.stderr;
    assert!(e.contains(&format!("{RGB} message #1: unknown colour encoding 'yuv422'")), "{e}");
    assert!(e.contains(&format!("{RGB} message #2: step 1919 is smaller than width 640 x 3 bytes = 1920")), "{e}");
    assert!(e.contains(&format!("{RGB} message #3: CDR field data at byte")), "{e}");
    assert!(e.contains("3 frame(s) failed"), "{e}");
    let stamps: Vec<u64> =
        manifest["frames"].as_array().unwrap().iter().map(|f| f["stamp_ns"].as_u64().unwrap()).collect();
    for (i, s) in stamps.iter().enumerate() {
        assert_eq!(out.join(format!("{s}.json")).exists(), i == 0 || i == 4, "frame {i}");
    }
    check_output(&out, 2);

    // A truncated file: a clear error, and the frames before the cut are processed.
    let cut = dir.join("cut.mcap");
    make_bag(&src, &cut, &["--truncate", "0.7"]);
    let out = dir.join("cut");
    let o = run_bag(&cut, &out, &[]);
    assert!(!o.ok);
    assert!(o.stderr.contains("MCAP reading stopped"), "{}", o.stderr);
    let s = read_json(&out.join("summary.json"));
    assert!(s["processed"].as_u64().unwrap() >= 1, "{s}");
    assert!(s["bag"]["read_error"].as_str().is_some(), "{s}");
    check_output(&out, s["processed"].as_u64().unwrap() as usize);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bags_decode_as_strictly_as_files_and_name_repeated_or_clamped_stamps() {
    if !have_python() {
        return;
    }
    let dir = tmp("strict");
    let src = dir.join("frames");
    frames(&src, 5);
    // A JPEG cut in half, one with corrupt entropy data, a negative stamp, a repeated stamp.
    let bag = dir.join("strict.mcap");
    let manifest = make_bag(
        &src,
        &bag,
        &["--colour", "jpeg", "--cut-jpeg", "1", "--corrupt-jpeg", "2", "--neg-stamp", "3", "--dup-stamp", "4"],
    );
    let out = dir.join("out");
    let o = run_bag(&bag, &out, &["--allow-unpaired"]);
    let e = &o.stderr;
    assert!(!o.ok, "bad frames must make the exit status non-zero: {e}");
    assert!(e.contains(&format!("{RGB} message #1: ")) && e.contains("not a readable JPEG"), "{e}");
    assert!(e.contains(&format!("{RGB} message #2: ")), "{e}");
    assert!(e.contains(&format!("{RGB} message #3: header.stamp.sec is -5")), "{e}");
    assert!(e.contains(&format!("{RGB} message #5: repeats the stamp")), "{e}");
    let stamps: Vec<u64> =
        manifest["frames"].as_array().unwrap().iter().map(|f| f["stamp_ns"].as_u64().unwrap()).collect();
    for (i, s) in stamps.iter().enumerate() {
        assert_eq!(out.join(format!("{s}.json")).exists(), i == 0 || i == 4, "frame {i}: {e}");
    }
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["bag"]["duplicate_colour_stamps"], 1, "{s}");
    assert_eq!(s["failed"].as_array().unwrap().len(), 4, "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// On the GPU a bag run puts `--batch` frames in one segmentation and one restoration batch; the
/// results must equal the folder run's, which sends the frames one by one.
#[test]
fn gpu_batches_of_bag_frames_give_the_frame_by_frame_results() {
    if !have_python() || !common::gpu_available("gpu_batches_of_bag_frames") {
        return;
    }
    let dir = tmp("gpu");
    let src = dir.join("frames");
    frames(&src, 4);
    let png_out = dir.join("png");
    png_run("gpu", &src, &png_out);
    let bag = dir.join("rec.mcap");
    let manifest = make_bag(&src, &bag, &["--colour", "bgr8"]);
    let out = dir.join("bag");
    let o = run_bag_on("gpu", &bag, &out, &["--batch", "4"]);
    assert!(o.ok, "{}", o.stderr);
    assert_eq!(assert_same_as_png(&manifest, &out, &png_out, &[], 0.0), 4);
    assert_eq!(read_json(&out.join("summary.json"))["processed"], 4);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every frame JSON of a bag run records where it came from (the bag's path, size and time, the
/// topics, its two messages) and the run's settings; a rerun skips exactly the frames recorded with
/// this run's settings, as folder runs do.
#[test]
fn bag_frames_record_their_provenance_and_a_rerun_redoes_frames_of_other_settings() {
    if !have_python() {
        return;
    }
    let dir = tmp("provenance");
    let src = dir.join("frames");
    frames(&src, 3);
    let bag = dir.join("rec.mcap");
    let manifest = make_bag(&src, &bag, &[]);
    let stamps: Vec<u64> =
        manifest["frames"].as_array().unwrap().iter().map(|f| f["stamp_ns"].as_u64().unwrap()).collect();
    let out = dir.join("out");
    let o = run_bag(&bag, &out, &[]);
    assert!(o.ok, "{}", o.stderr);
    let bytes = std::fs::metadata(&bag).expect("bag").len();
    for (i, s) in stamps.iter().enumerate() {
        let p = &read_json(&out.join(format!("{s}.json")))["provenance"];
        let inputs = &p["inputs"];
        assert_eq!(inputs["bag"].as_str(), Some(bag.to_str().unwrap()), "{p}");
        assert_eq!(inputs["bag_bytes"].as_u64(), Some(bytes), "{p}");
        assert!(inputs["bag_modified_ns"].as_u64().is_some_and(|t| t > 0), "{p}");
        assert_eq!(inputs["topics"], serde_json::json!({ "rgb": RGB, "depth": DEPTH, "info": INFO }), "{p}");
        assert_eq!(
            (inputs["rgb_message"].as_u64(), inputs["depth_message"].as_u64()),
            (Some(i as u64), Some(i as u64))
        );
        let settings = &p["settings"];
        assert_eq!(settings["detector"], "colour proposals", "{p}");
        assert!(settings["model_sha256"].is_null() && settings.get("depth_units").is_none(), "{p}");
        assert_eq!(settings["chain"]["k"], 16, "{p}");
        assert_eq!(settings["bag"]["sync_tol_ms"], 20.0, "{p}");
        assert_eq!(settings["bag"]["topics"]["rgb"], RGB, "{p}");
    }
    let summary = |o: &Out| {
        assert!(o.ok, "{}", o.stderr);
        let s = read_json(&out.join("summary.json"));
        (s["processed"].as_u64().unwrap(), s["skipped"].as_u64().unwrap())
    };
    // The same settings: every frame skipped (throughput options are not settings).
    assert_eq!(summary(&run_bag(&bag, &out, &["--batch", "2"])), (0, 3));
    // Other chain options, another pairing tolerance: every frame done again, then skipped.
    assert_eq!(summary(&run_bag(&bag, &out, &["--k", "8"])), (3, 0));
    assert_eq!(read_json(&out.join(format!("{}.json", stamps[1])))["provenance"]["settings"]["chain"]["k"], 8);
    assert_eq!(summary(&run_bag(&bag, &out, &["--k", "8"])), (0, 3));
    assert_eq!(summary(&run_bag(&bag, &out, &["--k", "8", "--sync-tol-ms", "25"])), (3, 0));
    // A frame JSON without provenance (an older run) is done again; --force redoes all.
    let p = out.join(format!("{}.json", stamps[2]));
    let mut v = read_json(&p);
    v.as_object_mut().unwrap().remove("provenance");
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    assert_eq!(summary(&run_bag(&bag, &out, &["--k", "8", "--sync-tol-ms", "25"])), (1, 2));
    assert_eq!(summary(&run_bag(&bag, &out, &["--k", "8", "--sync-tol-ms", "25", "--force"])), (3, 0));
    check_output(&out, 3);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A full disk (a small tmpfs) stops a bag run at the first failed write with one message naming the
/// output folder; no temporary file and no half `detections.mcap` stay, the finished frames equal a
/// clean run's; once the filesystem grows the same command resumes and ends with the clean outputs.
#[test]
fn a_full_disk_stops_a_bag_run_and_a_rerun_resumes() {
    let test = "a_full_disk_stops_a_bag_run_and_a_rerun_resumes";
    if !have_python() {
        return;
    }
    let dir = tmp("full");
    let src = dir.join("frames");
    frames(&src, 5);
    let bag = dir.join("rec.mcap");
    make_bag(&src, &bag, &[]);
    let reference = dir.join("reference");
    assert!(run_bag(&bag, &reference, &[]).ok);
    let files = |d: &Path| -> std::collections::BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(d)
            .expect("out")
            .map(|e| e.expect("entry").path())
            .filter(|p| !p.ends_with("summary.json") && !p.ends_with("detections.mcap"))
            .map(|p| {
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                let bytes = std::fs::read(&p).expect("read");
                let bytes = if name.ends_with(".json") {
                    let mut v: Value = serde_json::from_slice(&bytes).expect("frame JSON");
                    v.as_object_mut().unwrap().remove("times");
                    v.as_object_mut().unwrap().remove("gpu");
                    serde_json::to_vec(&v).unwrap()
                } else {
                    bytes
                };
                (name, bytes)
            })
            .collect()
    };
    let clean = files(&reference);
    let page = 4096u64;
    let stem = clean.keys().find(|k| k.ends_with(".csv")).unwrap().trim_end_matches(".csv").to_string();
    let per_frame: u64 = clean
        .iter()
        .filter(|(k, _)| k.starts_with(&format!("{stem}.")) || k.starts_with(&format!("{stem}_")))
        .map(|(_, b)| (b.len() as u64).div_ceil(page) * page)
        .sum();
    let Some(fs) = common::Tmpfs::mount(test, &dir.join("small"), 2 * page + per_frame * 5 / 2) else { return };
    let out = fs.dir.join("out");
    let o = run_bag(&bag, &out, &[]);
    assert!(!o.ok, "{}", o.stderr);
    let last = o.stderr.lines().last().unwrap_or("");
    assert!(
        last.contains(&out.display().to_string()) && last.contains("no space left on device") && last.contains("rerun"),
        "{}",
        o.stderr
    );
    let failed = o.stderr.lines().filter(|l| l.starts_with('[') && l.contains("FAILED")).count();
    assert_eq!(failed, 1, "the run stops at the first failed write: {}", o.stderr);
    let names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(!names.iter().any(|n| n.starts_with('.') || n == "detections.mcap"), "{names:?}");
    let partial = files(&out);
    let finished = partial.keys().filter(|k| k.ends_with(".json")).count();
    assert!((1..5).contains(&finished), "{names:?}");
    for (k, v) in &partial {
        assert!(clean.get(k) == Some(v), "{k} differs from the clean run's");
    }
    fs.resize(64 << 20);
    let o = run_bag(&bag, &out, &[]);
    assert!(o.ok, "{}", o.stderr);
    assert_eq!(o.stderr.matches("skipped (output exists)").count(), finished, "{}", o.stderr);
    assert_eq!(files(&out), clean);
    check_output(&out, 5);
    drop(fs);
    let _ = std::fs::remove_dir_all(&dir);
}
