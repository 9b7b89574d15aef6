//! `citrus-loc run` end to end on a generated folder: a corrupt frame in the middle is reported and
//! skipped (exit status non-zero, a summary of the failures), the good frames are written; a rerun
//! resumes (skips finished frames, redoes an interrupted one); `--force` redoes everything.

mod common;

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::restore::depth_io::write_png_u16;
use citrus_loc::synth::{SceneConfig, generate};
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_run_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn run(rgb: &Path, depth: &Path, cam: &Path, out: &Path, extra: &[&str]) -> (bool, String, String) {
    let o = common::run_command(rgb, depth, cam, out, extra).output().expect("run");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The camera of the test folders (960x540).
const CAM: CameraIntrinsics =
    CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 480.0, cy_px: 270.0, width: 960, height: 540 };

/// `dir/rgb`, `dir/depth`, `dir/out` and `dir/camera.json` (written), the two folders created.
fn layout(dir: &Path) -> (PathBuf, PathBuf, PathBuf, PathBuf) {
    let (rgb_dir, depth_dir, out, cam_file) =
        (dir.join("rgb"), dir.join("depth"), dir.join("out"), dir.join("camera.json"));
    std::fs::create_dir_all(&rgb_dir).expect("mkdir");
    std::fs::create_dir_all(&depth_dir).expect("mkdir");
    CAM.save_json(&cam_file).expect("camera");
    (rgb_dir, depth_dir, out, cam_file)
}

/// A generated scene (`n_fruit` fruit, seed `seed`) written as `rgb/<name>.png` and, when `depth`,
/// `depth/<name>.png`.
fn write_scene(rgb_dir: &Path, depth_dir: &Path, name: &str, seed: u64, n_fruit: usize, depth: bool) {
    let s = generate(&SceneConfig { seed, n_fruit, diameter_px: (50.0, 80.0), camera: CAM, ..Default::default() })
        .expect("scene");
    s.rgb.save(rgb_dir.join(format!("{name}.png"))).expect("rgb");
    if depth {
        write_png_u16(&depth_dir.join(format!("{name}.png")), s.rgb.width(), s.rgb.height(), s.depth_u16())
            .expect("depth");
    }
}

#[test]
fn folder_run_skips_a_bad_frame_and_resumes() {
    let dir = tmp("folder");
    let (rgb_dir, depth_dir, out, cam_file) = layout(&dir);
    for i in 0..3u64 {
        write_scene(&rgb_dir, &depth_dir, &format!("f{i}"), 40 + i, 3, true);
    }
    // A corrupt frame in the middle of the order.
    std::fs::write(rgb_dir.join("f1b.png"), b"\x89PNG\r\n\x1a\ntruncated").expect("corrupt");
    std::fs::copy(depth_dir.join("f1.png"), depth_dir.join("f1b.png")).expect("depth copy");

    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &[]);
    assert!(!ok, "a failed frame must make the exit status non-zero");
    assert!(err.contains("f1b") && err.contains("1 frame(s) failed"), "{err}");
    for i in 0..3 {
        let j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(format!("f{i}.json"))).expect("json"))
                .expect("parse");
        assert_eq!(j["schema"], citrus_loc::pipeline::SCHEMA);
        assert!(out.join(format!("f{i}.csv")).exists() && out.join(format!("f{i}_3d.png")).exists());
    }
    assert!(!out.join("f1b.json").exists());

    // Interrupted run: f2's JSON (written last) is missing, so only f2 is redone.
    std::fs::remove_file(out.join("f2.json")).expect("rm");
    let (_, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &["--json"]);
    assert!(err.contains("f0: skipped") && err.contains("f2: ") && !err.contains("f2: skipped"), "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary")).expect("json");
    assert_eq!((summary["processed"].as_u64(), summary["skipped"].as_u64()), (Some(1), Some(2)));

    let (_, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &["--force"]);
    assert!(!err.contains("skipped"), "{err}");

    // An output folder that cannot be written.
    let blocker = dir.join("file");
    std::fs::write(&blocker, b"").expect("file");
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &blocker.join("sub"), &[]);
    assert!(!ok && err.contains("file"), "{err}");
}

/// Folder pairing is by exactly the same stem: `rgb/frame1.png` never pairs with `depth/frame10.png`;
/// the unpaired RGB is named in summary.json and skipped, and a missing `--rgb` is named as missing.
#[test]
fn folder_pairing_is_exact_by_stem_and_reports_the_unpaired() {
    let dir = tmp("pairing");
    let (rgb_dir, depth_dir, out, cam_file) = layout(&dir);
    // The same scene three times: frame1 without depth, frame10, and a frame named like the run's
    // own summary.
    write_scene(&rgb_dir, &depth_dir, "frame1", 43, 2, false);
    write_scene(&rgb_dir, &depth_dir, "frame10", 43, 2, true);
    write_scene(&rgb_dir, &depth_dir, "summary", 43, 2, true);
    // An unpaired frame makes the exit status non-zero (issue 22); the paired frames are written.
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &["--overlays", "none"]);
    assert!(!ok && err.contains("left unpaired") && err.contains("--allow-unpaired"), "{err}");
    assert!(out.join("frame10.json").exists() && !out.join("frame1.json").exists());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary")).expect("json");
    assert_eq!(summary["frames"].as_u64(), Some(2));
    let frame: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary~.json")).expect("frame summary"))
            .expect("json");
    assert_eq!(frame["schema"], citrus_loc::pipeline::SCHEMA);
    // A rerun skips both finished frames, the one named summary too; --allow-unpaired accepts frame1.
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &["--overlays", "none", "--allow-unpaired"]);
    assert!(ok && err.matches("skipped (output exists)").count() == 2, "{err}");
    let unpaired = summary["unpaired"].as_array().expect("unpaired list");
    assert_eq!(unpaired.len(), 1);
    assert!(unpaired[0].as_str().unwrap_or("").contains("frame1.png"), "{unpaired:?}");
    // The CSV's flags are the frame JSON's, by the same names.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("frame10.json")).expect("json")).expect("parse");
    let csv = std::fs::read_to_string(out.join("frame10.csv")).expect("csv");
    let header: Vec<&str> = csv.lines().next().expect("header").split(',').collect();
    let col = header.iter().position(|h| *h == "flags").expect("flags column");
    for (row, fruit) in csv.lines().skip(1).zip(json["fruits"].as_array().expect("fruits")) {
        let mut want: Vec<String> = Vec::new();
        if fruit["restore"]["no_depth"] == true {
            want.push("no_depth".into());
        }
        want.extend(
            fruit["location"]["flags"].as_array().expect("flags").iter().map(|f| f.as_str().unwrap().to_string()),
        );
        let got: Vec<&str> = row.split(',').nth(col).unwrap_or("").split(';').filter(|f| !f.is_empty()).collect();
        assert_eq!(got, want, "{row}");
    }
    // Two runs on one folder: the second refuses while the first lives (its lock names it), and a
    // lock left by a process that is gone is taken over.
    let locked = dir.join("locked");
    std::fs::create_dir_all(&locked).expect("mkdir");
    std::fs::write(locked.join(".citrus-loc.lock"), std::process::id().to_string()).expect("lock");
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &locked, &["--overlays", "none"]);
    assert!(!ok && err.contains("in use") && err.contains(&std::process::id().to_string()), "{err}");
    let mut gone = Command::new("true").spawn().expect("spawn");
    let dead = gone.id();
    gone.wait().expect("wait");
    std::fs::write(locked.join(".citrus-loc.lock"), dead.to_string()).expect("stale lock");
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &locked, &["--overlays", "none", "--allow-unpaired"]);
    assert!(ok, "{err}");
    assert!(!locked.join(".citrus-loc.lock").exists(), "the lock goes with the run");
    // --out on a regular file says so.
    let file = dir.join("a_file");
    std::fs::write(&file, b"").expect("file");
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &file, &[]);
    assert!(!ok && err.contains("--out") && err.contains("is a file"), "{err}");
    // A missing --rgb path is named as missing.
    let (ok, _, err) = run(&dir.join("nope"), &depth_dir, &cam_file, &out, &[]);
    assert!(!ok && err.contains("--rgb") && err.contains("no such file"), "{err}");
}

/// Every frame JSON records its input files and the settings that change results; a rerun with other
/// settings redoes the frames made with the old ones, a rerun with the same settings skips them.
#[test]
fn resume_redoes_frames_made_with_other_settings() {
    let dir = tmp("provenance");
    let (rgb_dir, depth_dir, out, cam_file) = layout(&dir);
    write_scene(&rgb_dir, &depth_dir, "f0", 44, 2, true);
    let none = ["--overlays", "none"];
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &none);
    assert!(ok, "{err}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("f0.json")).expect("json")).expect("parse");
    let p = &j["provenance"];
    assert!(p["inputs"]["rgb"].as_str().unwrap_or("").ends_with("f0.png"), "{p}");
    assert!(p["inputs"]["camera"].as_str().unwrap_or("").ends_with("camera.json"), "{p}");
    assert_eq!(p["settings"]["detector"], "colour proposals");
    assert_eq!(p["settings"]["chain"]["k"], 16);
    // The same settings: skipped. Other settings (k): done again, and recorded.
    let (_, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &none);
    assert!(err.contains("f0: skipped"), "{err}");
    let (ok, _, err) = run(&rgb_dir, &depth_dir, &cam_file, &out, &["--overlays", "none", "--k", "8"]);
    assert!(ok && !err.contains("f0: skipped"), "{err}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("f0.json")).expect("json")).expect("parse");
    assert_eq!(j["provenance"]["settings"]["chain"]["k"], 8);
}
