//! `citrus-loc node` against an independent DDS implementation: Eclipse Cyclone DDS's Python binding
//! (`scripts/live_peer.py`, `pip install cyclonedds`) plays the camera and the listener, on loopback
//! only (Cyclone on `lo` with 127.0.0.1 as its only peer, the node with `ROS_LOCALHOST_ONLY=1`), on a
//! domain of its own per test.
//!
//! - The live boxes equal a `run` of the same frames (PNG files) within 0.05 mm, and each frame is
//!   answered with its own stamp and frame_id; rgb8, bgra8 with row padding, 16UC1 and 32FC1 arrive.
//! - Malformed messages (step, encoding, truncated data, zero K) are skipped, each cause logged once,
//!   and the frames after them are answered; SIGINT and SIGTERM stop the node with exit 0.
//! - The node's own time for a 1920x1080 frame (decoding, pairing, CDR, publishing) is printed.
//!
//! Without cyclonedds the tests print SKIP, and fail when `CITRUS_REQUIRE_DATA=1` (CI). Each test is
//! bounded: the peer gives up after its timeouts, the node is killed if it does not stop.
#![cfg(feature = "live")]

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::synth::{Scene, SceneConfig, generate};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const RGB: &str = "/camera/camera/color/image_raw";
const DEPTH: &str = "/camera/camera/aligned_depth_to_color/image_raw";
const INFO: &str = "/camera/camera/color/camera_info";
const FRAME: &str = "camera_color_optical_frame";

/// Cyclone on loopback only, unicast to 127.0.0.1, with a receive buffer that holds a burst of
/// RustDDS's fragments of a large image.
const CYCLONE: &str = "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>\
</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address=\"127.0.0.1\"/>\
</Peers><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>20</MaxAutoParticipantIndex>\
</Discovery><Internal><SocketReceiveBufferSize min=\"4MB\"/></Internal></Domain></CycloneDDS>";

fn have_cyclone() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        if std::env::var("CITRUS_REQUIRE_DATA").as_deref() == Ok("1") {
            panic!("python3 lacks cyclonedds (pip install cyclonedds)");
        }
        eprintln!("SKIP: python3 lacks cyclonedds");
    }
    ok
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_live_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The camera of the small test frames.
const VGA: CameraIntrinsics =
    CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };

/// A domain id of this test alone (tests of one run differ by `k`, runs by the process id).
fn domain(k: u32) -> u32 {
    10 + (std::process::id() % 40) * 5 + k
}

/// The node process; killed when dropped (a failing test must not leave it running).
struct Node {
    child: Child,
    stderr: PathBuf,
}

impl Node {
    fn start(dir: &Path, domain: u32, extra: &[&str]) -> Node {
        let stderr = dir.join("node.stderr");
        let child = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
            .args(["--json", "node", "--rgb-topic", RGB, "--depth-topic", DEPTH, "--info-topic", INFO])
            .args(["--backend", "cpu", "--status-period-s", "1"])
            .args(extra)
            .env("ROS_DOMAIN_ID", domain.to_string())
            .env("ROS_LOCALHOST_ONLY", "1")
            .env_remove("ROS_AUTOMATIC_DISCOVERY_RANGE")
            .env("CITRUS_NODE_TRACE", "1")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).expect("stderr file"))
            .spawn()
            .expect("citrus-loc node");
        Node { child, stderr }
    }

    /// Sends `signal`, waits (at most 20 s) and returns the exit status, stdout and stderr.
    fn stop(mut self, signal: i32) -> (Option<i32>, String, String) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, signal) };
        let end = Instant::now() + Duration::from_secs(20);
        let code = loop {
            match self.child.try_wait().expect("wait") {
                Some(s) => break s.code(),
                None if Instant::now() > end => break None,
                None => std::thread::sleep(Duration::from_millis(50)),
            }
        };
        let mut out = String::new();
        if code.is_some() {
            use std::io::Read;
            self.child.stdout.take().map(|mut s| s.read_to_string(&mut out));
        }
        let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
        (code, out, err)
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn scene(seed: u64, camera: CameraIntrinsics, n_fruit: usize) -> Scene {
    let cfg = SceneConfig { seed, n_fruit, diameter_px: (60.0, 90.0), n_leaves: 12, camera, ..Default::default() };
    generate(&cfg).expect("scene")
}

fn write(path: &Path, bytes: &[u8]) -> String {
    std::fs::write(path, bytes).expect("write");
    path.display().to_string()
}

/// Colour bytes in `encoding` with `pad` bytes at the end of each row; returns (file, step).
fn colour_file(dir: &Path, name: &str, s: &Scene, encoding: &str, pad: usize) -> (String, u32) {
    let bpp = if encoding.ends_with('a') || encoding.ends_with("a8") { 4 } else { 3 };
    let w = s.camera.width as usize;
    let mut data = Vec::new();
    for row in s.rgb.as_raw().chunks_exact(w * 3) {
        for p in row.chunks_exact(3) {
            let mut px = if encoding.starts_with("bgr") { vec![p[2], p[1], p[0]] } else { p.to_vec() };
            if bpp == 4 {
                px.push(255);
            }
            data.extend(px);
        }
        data.extend(std::iter::repeat_n(0xab, pad));
    }
    (write(&dir.join(name), &data), (w * bpp + pad) as u32)
}

/// Depth as 16UC1 mm or 32FC1 m, from the millimetres the PNG of the scene holds; "32FC1 mm" is
/// 32FC1 holding millimetres (a driver that breaks the convention).
fn depth_file(dir: &Path, name: &str, s: &Scene, encoding: &str) -> (String, u32) {
    let mm = s.depth_u16();
    let data: Vec<u8> = match encoding {
        "16UC1" => mm.iter().flat_map(|v| v.to_le_bytes()).collect(),
        "32FC1 mm" => mm.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect(),
        _ => mm.iter().flat_map(|&v| (v as f32 / 1000.0).to_le_bytes()).collect(),
    };
    let bpp = if encoding == "16UC1" { 2 } else { 4 };
    (write(&dir.join(name), &data), s.camera.width * bpp)
}

fn k_of(c: &CameraIntrinsics) -> Vec<f64> {
    vec![c.fx_px, 0.0, c.cx_px, 0.0, c.fy_px, c.cy_px, 0.0, 0.0, 1.0]
}

fn image(role: &str, stamp: u64, file: &str, enc: &str, c: &CameraIntrinsics, step: u32) -> Value {
    json!({"role": role, "kind": "image", "stamp_ns": stamp, "frame_id": FRAME, "data": file,
           "encoding": enc, "width": c.width, "height": c.height, "step": step})
}

fn info(stamp: u64, c: &CameraIntrinsics, k: Vec<f64>) -> Value {
    json!({"role": "info", "kind": "info", "stamp_ns": stamp, "frame_id": FRAME, "k": k,
           "width": c.width, "height": c.height})
}

/// Runs the peer on `plan`; returns its report.
fn peer(dir: &Path, plan: &Value) -> Value {
    let path = dir.join("plan.json");
    std::fs::write(&path, serde_json::to_vec(plan).unwrap()).unwrap();
    let o = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/live_peer.py"))
        .arg(&path)
        .env("CYCLONEDDS_URI", CYCLONE)
        .output()
        .expect("python3");
    assert!(o.status.success(), "live_peer.py: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("peer JSON")
}

fn outputs() -> Value {
    json!({
        "detections": ["/citrus_loc/detections", "Detection3DArray"],
        "markers": ["/citrus_loc/markers", "MarkerArray"],
        "status": ["/citrus_loc/status", "DiagnosticArray"],
    })
}

fn inputs(colour: &str) -> Value {
    json!({"rgb": [RGB, colour], "depth": [DEPTH, "Image"], "info": [INFO, "CameraInfo"]})
}

/// `run` on the scenes' PNG files: per stem, the fruit with a full location (index, centre, size, mm).
fn run_reference(dir: &Path, scenes: &[&Scene]) -> Vec<Vec<(u64, [f64; 6])>> {
    let src = dir.join("png");
    for (i, s) in scenes.iter().enumerate() {
        s.write_to_dir(&src, &format!("f{i}")).expect("write scene");
    }
    let out = dir.join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["run", "--backend", "cpu", "--overlays", "none"])
        .arg("--rgb")
        .arg(src.join("rgb"))
        .arg("--depth")
        .arg(src.join("depth"))
        .arg("--camera")
        .arg(src.join("camera.json"))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("citrus-loc run");
    assert!(o.status.success(), "run: {}", String::from_utf8_lossy(&o.stderr));
    (0..scenes.len())
        .map(|i| {
            let v: Value =
                serde_json::from_str(&std::fs::read_to_string(out.join(format!("f{i}.json"))).unwrap()).unwrap();
            let fruits = v["fruits"].as_array().unwrap();
            fruits
                .iter()
                .filter_map(|f| {
                    let l = &f["location"];
                    let c = l["centre_mm"].as_array()?;
                    Some((
                        f["index"].as_u64()?,
                        [
                            c[0].as_f64()?,
                            c[1].as_f64()?,
                            c[2].as_f64()?,
                            l["dx_mm"].as_f64()?,
                            l["dy_mm"].as_f64()?,
                            l["dz_mm"].as_f64()?,
                        ],
                    ))
                })
                .collect()
        })
        .collect()
}

/// The detections of an answer as (id, centre and size in mm).
fn live_boxes(answer: &Value) -> Vec<(u64, [f64; 6])> {
    let dets = answer["detections"].as_array().expect("detections");
    dets.iter()
        .map(|d| {
            let c: Vec<f64> = d["centre_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() * 1e3).collect();
            let s: Vec<f64> = d["size_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() * 1e3).collect();
            (d["id"].as_str().unwrap().parse().unwrap(), [c[0], c[1], c[2], s[0], s[1], s[2]])
        })
        .collect()
}

#[test]
fn live_boxes_equal_run_and_bad_messages_are_skipped() {
    if !have_cyclone() {
        return;
    }
    let dir = tmp("equal");
    let cam = VGA;
    let scenes: Vec<Scene> = (0..3).map(|i| scene(70 + i, cam, 3)).collect();
    let reference = run_reference(&dir, &scenes.iter().collect::<Vec<_>>());
    let d = domain(0);
    let node = Node::start(&dir, d, &["--input-qos", "reliable", "--detections-2d-topic", "citrus_loc/boxes"]);

    let t0 = 1_700_000_000_000_000_000u64;
    let frame_stamp = |i: u64| t0 + i * 100_000_000;
    let (rgb0, st0) = colour_file(&dir, "c0", &scenes[0], "rgb8", 0);
    let (rgb1, st1) = colour_file(&dir, "c1", &scenes[1], "bgra8", 8);
    let (rgb2, st2) = colour_file(&dir, "c2", &scenes[2], "bgr8", 0);
    let (dep0, sd0) = depth_file(&dir, "d0", &scenes[0], "16UC1");
    let (dep1, sd1) = depth_file(&dir, "d1", &scenes[1], "32FC1");
    let (dep2, sd2) = depth_file(&dir, "d2", &scenes[2], "16UC1");
    let k = k_of(&cam);
    let mut msgs = vec![
        info(frame_stamp(0), &cam, k.clone()),
        image("depth", frame_stamp(0) + 3_000_000, &dep0, "16UC1", &cam, sd0),
    ];
    let await_rgb = |v: Value| {
        let mut v = v;
        v["await"] = json!(true);
        v
    };
    msgs.push(await_rgb(image("rgb", frame_stamp(0), &rgb0, "rgb8", &cam, st0)));
    msgs.push(image("depth", frame_stamp(1), &dep1, "32FC1", &cam, sd1));
    msgs.push(await_rgb(image("rgb", frame_stamp(1), &rgb1, "bgra8", &cam, st1)));
    // Bad messages, each followed by a pause so that the chain sees each pair on its own.
    let bad = |v: Value| {
        let mut v = v;
        v["pause_s"] = json!(0.3);
        v
    };
    let s = |i: u64| frame_stamp(2) + i * 10_000_000;
    msgs.push(image("depth", s(1), &dep0, "16UC1", &cam, sd0));
    msgs.push(bad(image("rgb", s(1), &rgb0, "rgb8", &cam, cam.width * 3 - 1))); // step too small
    msgs.push(image("depth", s(2), &dep0, "16UC1", &cam, sd0));
    msgs.push(bad(image("rgb", s(2), &rgb0, "yuv422", &cam, st0))); // unknown encoding
    msgs.push(image("depth", s(3), &dep0, "16UC1", &cam, sd0));
    let mut cut = image("rgb", s(3), &rgb0, "rgb8", &cam, st0);
    cut["cut"] = json!(1000);
    msgs.push(bad(cut)); // data shorter than step x height
    msgs.push(info(s(4), &cam, vec![0.0; 9])); // zero K
    msgs.push(image("depth", s(4), &dep0, "16UC1", &cam, sd0));
    msgs.push(bad(image("rgb", s(4), &rgb0, "rgb8", &cam, st0)));
    msgs.push(info(frame_stamp(3), &cam, k));
    msgs.push(image("depth", frame_stamp(3), &dep2, "16UC1", &cam, sd2));
    msgs.push(await_rgb(image("rgb", frame_stamp(3), &rgb2, "bgr8", &cam, st2)));

    let mut outs = outputs();
    outs["boxes2d"] = json!(["/citrus_loc/boxes", "Detection2DArray"]);
    let plan = json!({"domain": d, "inputs": inputs("Image"), "outputs": outs, "messages": msgs,
                      "camera_reliable": true, "resend_s": 3.0, "tries": 5, "status_timeout_s": 3.0});
    let report = peer(&dir, &plan);
    let (code, stdout, stderr) = node.stop(libc::SIGINT);
    assert_eq!(code, Some(0), "SIGINT must stop the node with exit 0; stderr:\n{stderr}");
    assert!(report["matched"].as_bool().unwrap(), "Cyclone and RustDDS did not match; node:\n{stderr}");
    assert_eq!(report["timeouts"], json!([]), "frames not answered; node:\n{stderr}");

    for (i, stamp) in [frame_stamp(0), frame_stamp(1), frame_stamp(3)].iter().enumerate() {
        let a = &report["answers"][stamp.to_string()];
        assert_eq!(a["frame_id"], FRAME, "frame {i}: the colour's frame_id");
        let live = live_boxes(a);
        let want = &reference[i];
        assert!(!want.is_empty(), "frame {i}: run found no fruit");
        assert_eq!(live.len(), want.len(), "frame {i}: live {live:?} run {want:?}");
        for ((li, l), (ri, r)) in live.iter().zip(want) {
            assert_eq!(li, ri);
            for (a, b) in l.iter().zip(r) {
                assert!((a - b).abs() <= 0.05, "frame {i} fruit {li}: live {l:?} run {r:?}");
            }
        }
        for d in a["detections"].as_array().unwrap() {
            assert_eq!(d["stamp_ns"].as_u64(), Some(*stamp));
            assert_eq!(d["class_id"], "citrus");
        }
        let m = &report["markers"][stamp.to_string()];
        assert_eq!(m["frame_ids"], json!([FRAME]), "frame {i}: markers");
        assert_eq!(m["count"].as_u64(), Some(1 + m["boxes"].as_u64().unwrap() + live.len() as u64));
        assert!(report["boxes2d"][stamp.to_string()].as_u64().unwrap() >= live.len() as u64);
    }
    assert_eq!(report["answers"].as_object().unwrap().len(), 3, "no answer to a bad frame");
    let stats: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert!(stats["processed"].as_u64() >= Some(3), "{stats}");
    // Three bad images, the zero-K CameraInfo and the frame it covers.
    assert_eq!(stats["bad"], 5, "{stats}\n{stderr}");
    for cause in ["step 1919 is smaller", "unknown colour encoding 'yuv422'", "fewer than the"] {
        assert_eq!(stderr.matches(cause).count(), 1, "'{cause}' logged once:\n{stderr}");
    }
    assert!(stderr.contains(&format!("skipped {INFO}: fx = 0 px is outside")), "{stderr}");
    let status = &report["status"];
    assert_eq!(status["name"], "citrus_loc: node", "{report}");
    assert!(status["values"]["processed"].as_str().is_some(), "{status}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Depth in the wrong units (32FC1 holding mm) is a skipped frame whose message names
/// `--depth-units mm`; with that flag the same frame is answered as `run` answers the PNG files.
#[test]
fn depth_in_the_wrong_units_is_named_and_the_flag_fixes_it() {
    if !have_cyclone() {
        return;
    }
    let dir = tmp("units");
    let cam = VGA;
    let scenes = [scene(80, cam, 3), scene(81, cam, 3)];
    let reference = run_reference(&dir, &scenes.iter().collect::<Vec<_>>());
    let t0 = 1_700_000_200_000_000_000u64;
    let (rgb0, st0) = colour_file(&dir, "c0", &scenes[0], "rgb8", 0);
    let (rgb1, st1) = colour_file(&dir, "c1", &scenes[1], "rgb8", 0);
    let (mm0, sm0) = depth_file(&dir, "d0", &scenes[0], "32FC1 mm");
    let (mm1, sm1) = depth_file(&dir, "d1", &scenes[1], "32FC1 mm");
    let (good0, sg0) = depth_file(&dir, "g0", &scenes[0], "32FC1");
    let (good1, sg1) = depth_file(&dir, "g1", &scenes[1], "32FC1");
    let pair = |i: u64, dep: &str, sd: u32, rgb: &str, st: u32, last: &str| {
        let stamp = t0 + i * 100_000_000;
        let mut c = image("rgb", stamp, rgb, "rgb8", &cam, st);
        c[last] = if last == "await" { json!(true) } else { json!(0.5) };
        vec![image("depth", stamp, dep, "32FC1", &cam, sd), c]
    };
    let plan_of = |d: u32, msgs: Vec<Value>| {
        json!({"domain": d, "inputs": inputs("Image"), "outputs": outputs(), "messages": msgs,
               "camera_reliable": true, "resend_s": 3.0, "tries": 5})
    };

    // Without the flag: the mm frame is skipped and named, the frame in metres after it answered.
    let d = domain(2);
    let node = Node::start(&dir, d, &["--input-qos", "reliable"]);
    // The first frame is answered before the odd one goes out, so that discovery has settled.
    let mut msgs = vec![info(t0, &cam, k_of(&cam))];
    msgs.extend(pair(0, &good0, sg0, &rgb0, st0, "await"));
    msgs.extend(pair(1, &mm1, sm1, &rgb1, st1, "pause_s"));
    msgs.extend(pair(2, &good1, sg1, &rgb1, st1, "await"));
    let report = peer(&dir, &plan_of(d, msgs));
    let (code, stdout, stderr) = node.stop(libc::SIGINT);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(report["timeouts"], json!([]), "frames not answered; node:\n{stderr}");
    let odd = (t0 + 100_000_000).to_string();
    assert!(report["answers"].get(&odd).is_none(), "the mm frame was answered: {report}");
    assert!(stderr.contains("depth looks like millimetres; pass `--depth-units mm`"), "{stderr}");
    let stats: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert!(stats["failed"].as_u64() >= Some(1), "{stats}");

    // With --depth-units mm both frames in mm are answered, equal to `run` on the PNG files.
    let d = domain(3);
    let node = Node::start(&dir, d, &["--input-qos", "reliable", "--depth-units", "mm"]);
    let mut msgs = vec![info(t0, &cam, k_of(&cam))];
    msgs.extend(pair(0, &mm0, sm0, &rgb0, st0, "await"));
    msgs.extend(pair(1, &mm1, sm1, &rgb1, st1, "await"));
    let report = peer(&dir, &plan_of(d, msgs));
    let (code, _, stderr) = node.stop(libc::SIGINT);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(report["timeouts"], json!([]), "frames not answered; node:\n{stderr}");
    for (i, want) in reference.iter().enumerate() {
        let live = live_boxes(&report["answers"][(t0 + i as u64 * 100_000_000).to_string()]);
        assert!(!want.is_empty(), "frame {i}: run found no fruit");
        assert_eq!(live.len(), want.len(), "frame {i}: live {live:?} run {want:?}");
        for ((_, l), (_, r)) in live.iter().zip(want) {
            assert!(l.iter().zip(r).all(|(a, b)| (a - b).abs() <= 0.05), "frame {i}: live {l:?} run {r:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--track`: the same frame four times; a fruit is published from its third view on (the default
/// `--track-min-hits` 3), its Detection3D `id` its track id, the same in every later frame.
#[test]
fn tracked_node_publishes_track_ids_of_counted_fruit() {
    if !have_cyclone() {
        return;
    }
    let dir = tmp("track");
    let cam = VGA;
    let s = scene(90, cam, 3);
    let reference = run_reference(&dir, &[&s]);
    assert!(!reference[0].is_empty(), "run found no fruit");
    let t0 = 1_700_000_300_000_000_000u64;
    let (rgb, st) = colour_file(&dir, "c0", &s, "rgb8", 0);
    let (dep, sd) = depth_file(&dir, "d0", &s, "16UC1");
    let mut msgs = vec![info(t0, &cam, k_of(&cam))];
    for i in 0..4u64 {
        let stamp = t0 + i * 100_000_000;
        let mut c = image("rgb", stamp, &rgb, "rgb8", &cam, st);
        c["await"] = json!(true);
        msgs.extend([image("depth", stamp, &dep, "16UC1", &cam, sd), c]);
    }
    let plan = json!({"domain": domain(4), "inputs": inputs("Image"), "outputs": outputs(), "messages": msgs,
                      "camera_reliable": true, "resend_s": 3.0, "tries": 5});
    let node = Node::start(&dir, domain(4), &["--input-qos", "reliable", "--track"]);
    let report = peer(&dir, &plan);
    let (code, _, stderr) = node.stop(libc::SIGINT);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(report["timeouts"], json!([]), "frames not answered; node:\n{stderr}");
    let live = |i: u64| live_boxes(&report["answers"][(t0 + i * 100_000_000).to_string()]);
    assert!(live(0).is_empty() && live(1).is_empty(), "uncounted fruit published: {:?} {:?}", live(0), live(1));
    let want: Vec<[f64; 6]> = reference[0].iter().map(|r| r.1).collect();
    for i in 2..4 {
        let mut got = live(i);
        got.sort_by_key(|g| g.0);
        let ids: Vec<u64> = got.iter().map(|g| g.0).collect();
        assert_eq!(ids, (1..=want.len() as u64).collect::<Vec<_>>(), "frame {i}: ids {ids:?}");
        for (_, l) in &got {
            assert!(want.iter().any(|r| l.iter().zip(r).all(|(a, b)| (a - b).abs() <= 0.05)), "frame {i}: {l:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The per-frame times the node prints with `CITRUS_NODE_TRACE=1`, by colour encoding.
fn traces(stderr: &str) -> Vec<Value> {
    stderr
        .lines()
        .filter_map(|l| l.strip_prefix("citrus-loc node: frame "))
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn node_overhead_on_1080p_frames() {
    if !have_cyclone() {
        return;
    }
    let dir = tmp("fhd");
    let cam = citrus_loc::camera::ZED2_FHD;
    let s = scene(5, cam, 2);
    let d = domain(1);
    // Reliable, so that a fragment of an 8 MB depth message lost while discovery settles is sent
    // again (best effort lost the first frame's depth on every resend once).
    let node = Node::start(&dir, d, &["--input-qos", "reliable"]);
    let t0 = 1_700_000_100_000_000_000u64;
    let (rgb, st) = colour_file(&dir, "c", &s, "rgb8", 0);
    let (bgra, sb) = colour_file(&dir, "b", &s, "bgra8", 0);
    let (dep, sd) = depth_file(&dir, "d", &s, "32FC1");
    let mut msgs = vec![info(t0, &cam, k_of(&cam))];
    for i in 0..6u64 {
        let stamp = t0 + i * 200_000_000;
        msgs.push(image("depth", stamp, &dep, "32FC1", &cam, sd));
        let mut c = if i < 3 {
            image("rgb", stamp, &rgb, "rgb8", &cam, st)
        } else {
            image("rgb", stamp, &bgra, "bgra8", &cam, sb)
        };
        c["await"] = json!(true);
        msgs.push(c);
    }
    let plan = json!({"domain": d, "inputs": inputs("Image"), "outputs": outputs(), "messages": msgs,
                      "camera_reliable": true, "resend_s": 5.0, "tries": 4});
    let report = peer(&dir, &plan);
    let (code, _, stderr) = node.stop(libc::SIGTERM);
    assert_eq!(code, Some(0), "SIGTERM must stop the node with exit 0; stderr:\n{stderr}");
    assert_eq!(report["timeouts"], json!([]), "frames not answered; node:\n{stderr}");
    let t = traces(&stderr);
    assert!(t.len() >= 6, "{stderr}");
    for enc in ["rgb8", "bgra8"] {
        let of: Vec<&Value> = t.iter().filter(|v| v["encoding"] == enc).collect();
        let med = |k: &str| {
            let mut v: Vec<f64> = of.iter().map(|x| x[k].as_f64().unwrap()).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        eprintln!(
            "1920x1080 {enc} + 32FC1: node's own {:.2} ms (colour {:.2}, depth {:.2}, publish {:.2}); chain {:.1} ms",
            med("node_ms"),
            med("colour_ms"),
            med("depth_ms"),
            med("publish_ms"),
            med("chain_ms")
        );
        assert!(med("node_ms") < 100.0, "{enc}: the node's own time is far off the 5 ms goal: {of:?}");
    }
    // JPEG decoding on its own, in process: the same frame as a CompressedImage.
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90).encode_image(&s.rgb).unwrap();
    let mut w = citrus_loc::ros2::cdr::CdrWriter::new(true);
    citrus_loc::ros2::msgs::Header { stamp_ns: t0, frame_id: FRAME.into() }.write(&mut w);
    w.string("jpeg");
    w.bytes(&jpeg);
    let msg = w.finish();
    let kind = citrus_loc::ros2::live::ColourType::Compressed;
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            let img = citrus_loc::ros2::live::decode_colour(&msg, kind).unwrap();
            assert_eq!(img.dimensions(), (1920, 1080));
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    eprintln!("1920x1080 JPEG (quality 90, {} kB) decoding: {:.1} ms", jpeg.len() / 1000, times[2]);
    let mut cut = msg.clone();
    cut.truncate(msg.len() - jpeg.len() / 2);
    // A CompressedImage cut short is a CDR error; a JPEG cut short inside a whole message is refused too.
    assert!(citrus_loc::ros2::live::decode_colour(&cut, kind).is_err());
    let mut w = citrus_loc::ros2::cdr::CdrWriter::new(true);
    citrus_loc::ros2::msgs::Header { stamp_ns: t0, frame_id: FRAME.into() }.write(&mut w);
    w.string("jpeg");
    w.bytes(&jpeg[..jpeg.len() / 2]);
    let e = citrus_loc::ros2::live::decode_colour(&w.finish(), kind).unwrap_err();
    assert!(e.to_lowercase().contains("jpeg"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn node_cmd(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    c.arg("node").args(args).env_remove("ROS_DOMAIN_ID").env_remove("ROS_AUTOMATIC_DISCOVERY_RANGE");
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().expect("citrus-loc node");
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// A parameters file gives the options (topics included), the command line wins, and bad files,
/// keys and environment values are errors that name them; none of these starts DDS.
#[test]
fn params_file_and_environment() {
    let dir = tmp("params");
    let p = dir.join("citrus_loc.yaml");
    std::fs::write(
        &p,
        format!(
            "/**:\n  ros__parameters:\n    sync_tol_ms: 15.0\ncitrus_loc:\n  ros__parameters:\n    rgb_topic: {RGB}\n    \
             depth_topic: {DEPTH}\n    info_topic: {INFO}\n    k: 16\n    debug_image: true\n"
        ),
    )
    .unwrap();
    let file = p.to_str().unwrap();
    // The file's topics satisfy the required flags; the bad domain stops the node before DDS.
    let (code, err) = node_cmd(&["--params-file", file], &[("ROS_DOMAIN_ID", "999")]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("ROS_DOMAIN_ID=999"), "{err}");
    // The command line wins over the file.
    let (code, err) = node_cmd(&["--params-file", file, "--k", "0"], &[]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--k 0"), "{err}");
    let (code, err) = node_cmd(&["--params-file", file], &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "MARS")]);
    assert!(code == Some(1) && err.contains("ROS_AUTOMATIC_DISCOVERY_RANGE=MARS"), "{err}");
    std::fs::write(&p, "citrus_loc:\n  ros__parameters:\n    rgb_topik: /a\n").unwrap();
    let (code, err) = node_cmd(&["--params-file", file], &[]);
    assert!(code == Some(2) && err.contains("parameter rgb_topik is not an option"), "{err}");
    std::fs::write(&p, "other_node:\n  ros__parameters:\n    k: 3\n").unwrap();
    let (code, err) = node_cmd(&["--params-file", file], &[]);
    assert!(code == Some(2) && err.contains("no citrus_loc: ros__parameters:"), "{err}");
    let (code, err) = node_cmd(&["--rgb-topic", "a b", "--depth-topic", DEPTH, "--info-topic", INFO], &[]);
    assert!(code == Some(1) && err.contains("--rgb-topic a b: not a ROS topic name"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
