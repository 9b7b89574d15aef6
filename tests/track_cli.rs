//! `run --track` on a folder of a synthetic drive-by: `track_id` in every frame JSON, `tracks.csv`
//! and `tracks.json`, `counted_fruit` in the summary; `eval track` against the sequence's MOT truth;
//! `eval locate` still reads the tracked folder; a rerun (resume) gives the same ids; bad tracking
//! flags are refused by name. `run --bag --track` on the same frames packed into a bag gives the same
//! ids, and its `detections.mcap` carries them as the Detection3D ids.

mod common;

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::synth::sequence::{Sequence, SequenceConfig};
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_track_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn citrus(args: &[&str], paths: &[&Path]) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    c.args(args);
    for p in paths {
        c.arg(p);
    }
    let o = c.output().expect("citrus-loc");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).expect("JSON")
}

/// 10 frames of 6 fruit at 800x480, written as `dir/rgb`, `dir/depth`, `dir/truth/`, `dir/camera.json`
/// and the MOT truth `dir/truth_mot.txt`.
fn write_sequence(dir: &Path) {
    let camera = CameraIntrinsics { fx_px: 400.0, fy_px: 400.0, cx_px: 400.0, cy_px: 240.0, width: 800, height: 480 };
    let cfg = SequenceConfig { seed: 11, frames: 10, n_fruit: 6, leaves_per_view: 10, camera, ..Default::default() };
    let seq = Sequence::new(&cfg).expect("sequence");
    let mut mot = String::new();
    for k in 0..cfg.frames {
        let f = seq.render(k).expect("frame");
        f.scene.write_to_dir(dir, &format!("f{:02}", k + 1)).expect("write");
        mot.push_str(&f.mot_lines(k + 1));
    }
    std::fs::write(dir.join("truth_mot.txt"), mot).expect("truth");
}

#[test]
fn tracked_folder_run_writes_ids_tracks_and_resumes_with_the_same_ids() {
    let dir = tmp("folder");
    write_sequence(&dir);
    let (rgb, depth, cam, out) = (dir.join("rgb"), dir.join("depth"), dir.join("camera.json"), dir.join("out"));
    let extra = ["--track", "--track-min-hits", "2", "--overlays", "none"];
    let (ok, _, err) = common::run_command(&rgb, &depth, &cam, &out, &extra)
        .output()
        .map(|o| (o.status.success(), String::new(), String::from_utf8_lossy(&o.stderr).into_owned()))
        .expect("run");
    assert!(ok, "{err}");
    let summary = json(&out.join("summary.json"));
    let tracks = json(&out.join("tracks.json"));
    assert_eq!(tracks["schema"], "citrus-loc.tracks/1");
    let counted = tracks["counted_fruit"].as_u64().expect("counted_fruit");
    assert_eq!(summary["counted_fruit"].as_u64(), Some(counted));
    assert!(counted >= 3, "{tracks}");
    assert_eq!(tracks["frames"].as_array().map(|a| a.len()), Some(10));
    // Every fruit of every frame has the field; the ids used are those of tracks.json.
    let mut ids = std::collections::BTreeSet::new();
    for k in 1..=10 {
        for f in json(&out.join(format!("f{k:02}.json")))["fruits"].as_array().expect("fruits") {
            let id = f.get("track_id").expect("track_id on every fruit");
            if let Some(id) = id.as_u64() {
                ids.insert(id);
            }
        }
    }
    let listed: std::collections::BTreeSet<u64> =
        tracks["tracks"].as_array().expect("tracks").iter().map(|t| t["track_id"].as_u64().expect("id")).collect();
    assert_eq!(ids, listed);
    let row = &tracks["tracks"][0];
    assert!(row["dx_mm"]["median_mm"].as_f64().is_some() && row["best_stem"].as_str().is_some(), "{row}");
    let csv = std::fs::read_to_string(out.join("tracks.csv")).expect("tracks.csv");
    assert!(csv.starts_with("track_id,first_stem,last_stem,frames,dx_mm,dx_mad_mm"), "{csv}");
    assert_eq!(csv.lines().count() as u64, counted + 1);

    // eval track against the truth; eval locate still reads the folder (tracks.csv is not a frame).
    let (ok, stdout, err) = citrus(&["--json", "eval", "track", "--results"], &[&out]);
    assert!(!ok && err.contains("--truth"), "eval track without --truth must fail: {stdout} {err}");
    let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    let o = c
        .args(["--json", "eval", "track", "--results"])
        .arg(&out)
        .arg("--truth")
        .arg(dir.join("truth_mot.txt"))
        .output()
        .expect("eval");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m: serde_json::Value = serde_json::from_slice(&o.stdout).expect("metrics");
    println!("eval track: {m}");
    assert!(
        m["idf1"].as_f64().expect("idf1") > 0.5 && m["mota"].as_f64().is_some() && m["hota"].as_f64().is_some(),
        "{m}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["eval", "locate", "--results"])
        .arg(&out)
        .arg("--truth")
        .arg(dir.join("truth"))
        .output()
        .expect("eval locate");
    assert!(o.status.success(), "eval locate on a tracked folder: {}", String::from_utf8_lossy(&o.stderr));

    // Resume: every frame skipped, the tracker replayed over their JSON: the same tracks.
    let before = std::fs::read(out.join("tracks.json")).expect("tracks");
    let o = common::run_command(&rgb, &depth, &cam, &out, &extra).output().expect("rerun");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && err.contains("skipped"), "{err}");
    assert_eq!(std::fs::read(out.join("tracks.json")).expect("tracks"), before);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_tracking_flags_are_refused_by_name() {
    let dir = tmp("flags");
    let (a, b, c, out) = (dir.join("rgb"), dir.join("depth"), dir.join("c.json"), dir.join("out"));
    let o = common::run_command(&a, &b, &c, &out, &["--track", "--track-min-hits", "0"]).output().expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--track-min-hits"), "{err}");
    let o = common::run_command(&a, &b, &c, &out, &["--track-max-age", "3"]).output().expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--track"), "--track-max-age without --track: {err}");
    // A truth file with a bad line: the file and line are named.
    std::fs::write(dir.join("bad.txt"), "1,1,0,0,10,10\n1,one,0,0,10,10\n").expect("write");
    let (ok, _, err) =
        citrus(&["eval", "track", "--results"], &[&dir.join("bad.txt"), Path::new("--truth"), &dir.join("bad.txt")]);
    assert!(!ok && err.contains("bad.txt") && err.contains("line 2"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Detection3D ids of each message of `OUT/detections.mcap`, by stamp (ns), read with
/// `mcap_ros2.reader` (the Python packages that write the test bags).
fn bag_ids(out: &Path) -> serde_json::Value {
    let script = "import json, sys\nfrom mcap_ros2.reader import read_ros2_messages\nids = {}\n\
        for m in read_ros2_messages(sys.argv[1], topics=['/citrus_loc/detections']):\n\
        \x20   h = m.ros_msg.header\n\
        \x20   ids[str(h.stamp.sec * 10**9 + h.stamp.nanosec)] = [d.id for d in m.ros_msg.detections]\n\
        print(json.dumps(ids))\n";
    let o = Command::new("python3").arg("-c").arg(script).arg(out.join("detections.mcap")).output().expect("python3");
    assert!(o.status.success(), "reading detections.mcap: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("ids JSON")
}

/// `run --bag --track`: the bag's frames tracked by stamp give the ids of the same frames run as a
/// folder, and each Detection3D id in `detections.mcap` is its fruit's track id (uncounted fruit
/// left out).
#[test]
fn a_tracked_bag_gives_the_folder_ids_and_track_ids_in_its_detections() {
    let dir = tmp("bag");
    write_sequence(&dir);
    let bag = dir.join("drive.mcap");
    let o = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/make_test_bag.py"))
        .arg("--frames")
        .arg(&dir)
        .arg("--out")
        .arg(&bag)
        .output()
        .expect("python3");
    if !o.status.success() && std::env::var_os("CITRUS_REQUIRE_DATA").is_none() {
        eprintln!("SKIP: make_test_bag.py failed (pip install mcap mcap-ros2-support)");
        return;
    }
    assert!(o.status.success(), "make_test_bag.py: {}", String::from_utf8_lossy(&o.stderr));
    let (folder, tracked) = (dir.join("folder"), dir.join("tracked"));
    let flags = ["--track", "--track-min-hits", "2", "--overlays", "none"];
    let o = common::run_command(&dir.join("rgb"), &dir.join("depth"), &dir.join("camera.json"), &folder, &flags)
        .output()
        .expect("folder run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let topics = ["--rgb-topic", "/zed2/zed_node/rgb/image_rect_color", "--depth-topic"];
    let topics2 = ["/zed2/zed_node/depth/depth_registered", "--info-topic", "/zed2/zed_node/rgb/camera_info"];
    let (ok, _, err) = citrus(
        &[&["run", "--backend", "cpu"][..], &topics, &topics2, &flags, &["--bag"]].concat(),
        &[&bag, Path::new("--out"), &tracked],
    );
    assert!(ok, "{err}");
    let (a, b) = (json(&folder.join("tracks.json")), json(&tracked.join("tracks.json")));
    assert_eq!(a["counted_fruit"], b["counted_fruit"], "{a}\n{b}");
    assert!(b["counted_fruit"].as_u64().unwrap_or(0) >= 3, "{b}");
    let ids = bag_ids(&tracked);
    let stems = b["frames"].as_array().expect("frames");
    assert_eq!(stems.len(), 10);
    let mut n = 0;
    for (k, stem) in stems.iter().enumerate() {
        let stem = stem.as_str().or_else(|| stem["stem"].as_str()).expect("stem");
        let bag_frame = json(&tracked.join(format!("{stem}.json")));
        let folder_frame = json(&folder.join(format!("f{:02}.json", k + 1)));
        let of = |f: &serde_json::Value| -> Vec<Option<u64>> {
            f["fruits"].as_array().expect("fruits").iter().map(|x| x["track_id"].as_u64()).collect()
        };
        assert_eq!(of(&bag_frame), of(&folder_frame), "frame {} (bag {stem})", k + 1);
        let want: Vec<String> = bag_frame["fruits"]
            .as_array()
            .expect("fruits")
            .iter()
            .filter(|f| f["location"]["centre_mm"].is_array())
            .filter_map(|f| f["track_id"].as_u64().map(|i| i.to_string()))
            .collect();
        let got: Vec<String> = serde_json::from_value(ids[bag_frame["stamp_ns"].to_string()].clone()).expect("ids");
        assert_eq!(got, want, "{stem}: Detection3D ids against the fruits' track ids");
        n += got.len();
    }
    assert!(n > 0);
    let _ = std::fs::remove_dir_all(&dir);
}
