//! `citrus-loc run --boxes FILE|DIR` with real files of each form: a boxes JSON, the per-image JSON that
//! `detect --out` writes, and YOLO text labels; the boxes reach the frame JSON as given, paired by stem,
//! and bad input fails naming the file.

use citrus_loc::synth::{SceneConfig, generate};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_citrus-loc");

fn run(scenes: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(["--json", "run", "--backend", "cpu", "--rgb"])
        .arg(scenes.join("rgb"))
        .arg("--depth")
        .arg(scenes.join("depth"))
        .arg("--camera")
        .arg(scenes.join("camera.json"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn frame(out: &Path, stem: &str) -> Value {
    serde_json::from_slice(&std::fs::read(out.join(format!("{stem}.json"))).unwrap()).unwrap()
}

/// The boxes of a frame JSON, `[x, y, w, h]` rounded to 0.01 px, and their scores.
fn boxes(v: &Value) -> Vec<([i64; 4], f64)> {
    v["fruits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let b = &f["bbox"];
            let r = |k: &str| (b[k].as_f64().unwrap() * 100.0).round() as i64;
            ([r("x"), r("y"), r("w"), r("h")], f["score"].as_f64().unwrap())
        })
        .collect()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_run_boxes_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn run_takes_boxes_json_detect_json_and_yolo_labels() {
    let dir = tmp("forms");
    let scenes = dir.join("scenes");
    let mut truth = Vec::new();
    for seed in [31u64, 32] {
        let s = generate(&SceneConfig { seed, n_fruit: 3, ..Default::default() }).unwrap();
        s.write_to_dir(&scenes, &format!("f{seed}")).unwrap();
        truth.push((format!("f{seed}"), s));
    }
    // A boxes JSON and YOLO labels per stem, from the true boxes (YOLO: centre and size over the image).
    let (json_dir, yolo_dir) = (dir.join("json"), dir.join("yolo"));
    std::fs::create_dir_all(&json_dir).unwrap();
    std::fs::create_dir_all(&yolo_dir).unwrap();
    for (stem, s) in &truth {
        let list: Vec<Value> = s
            .fruits
            .iter()
            .map(|f| serde_json::json!({ "x": f.box_px.x, "y": f.box_px.y, "w": f.box_px.w, "h": f.box_px.h }))
            .collect();
        std::fs::write(json_dir.join(format!("{stem}.json")), serde_json::to_vec(&list).unwrap()).unwrap();
        let (w, h) = (s.camera.width as f32, s.camera.height as f32);
        let lines: String = s
            .fruits
            .iter()
            .map(|f| {
                let b = f.box_px;
                format!("0 {} {} {} {}\n", (b.x + b.w / 2.0) / w, (b.y + b.h / 2.0) / h, b.w / w, b.h / h)
            })
            .collect();
        std::fs::write(yolo_dir.join(format!("{stem}.txt")), lines).unwrap();
    }
    let o = run(&scenes, &dir.join("out_json"), &["--boxes", json_dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&scenes, &dir.join("out_yolo"), &["--boxes", yolo_dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (stem, s) in &truth {
        let (j, y) = (frame(&dir.join("out_json"), stem), frame(&dir.join("out_yolo"), stem));
        let (bj, by) = (boxes(&j), boxes(&y));
        assert_eq!(bj.len(), s.fruits.len(), "{stem}: {j}");
        for (((a, sa), (b, sb)), f) in bj.iter().zip(&by).zip(&s.fruits) {
            let t = f.box_px;
            let want = [t.x, t.y, t.w, t.h].map(|v| (v as f64 * 100.0).round() as i64);
            assert_eq!(*a, want, "{stem}");
            // YOLO's normalised f32 values come back within a hundredth of a pixel or two.
            assert!(a.iter().zip(b).all(|(p, q)| (p - q).abs() <= 2), "{stem}: {a:?} {b:?}");
            assert_eq!((*sa, *sb), (1.0, 1.0));
        }
        // The chain ran on them: every fruit sized.
        assert!(j["fruits"].as_array().unwrap().iter().all(|f| f["location"]["dx_mm"].is_f64()), "{j}");
    }
    let summary: Value = serde_json::from_slice(&std::fs::read(dir.join("out_yolo/summary.json")).unwrap()).unwrap();
    assert!(summary["detector"].as_str().unwrap().starts_with("boxes from"), "{summary}");
    // The per-image JSON of `detect --out`, from the colour proposals: run then uses exactly its boxes.
    let det_dir = dir.join("detect");
    let o = Command::new(BIN).args(["detect", "--images"]).arg(scenes.join("rgb")).arg("--out").arg(&det_dir).output();
    let o = o.unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&scenes, &dir.join("out_detect"), &["--boxes", det_dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&scenes, &dir.join("out_colour"), &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (stem, _) in &truth {
        let (d, c) = (frame(&dir.join("out_detect"), stem), frame(&dir.join("out_colour"), stem));
        assert!(!boxes(&d).is_empty());
        assert_eq!(boxes(&d), boxes(&c), "{stem}");
        assert_eq!(d["fruits"][0]["location"]["dx_mm"], c["fruits"][0]["location"]["dx_mm"]);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_boxes_fail_naming_the_file() {
    let dir = tmp("bad");
    let scenes = dir.join("scenes");
    for seed in [41u64, 42] {
        let s = generate(&SceneConfig { seed, n_fruit: 2, ..Default::default() }).unwrap();
        s.write_to_dir(&scenes, &format!("g{seed}")).unwrap();
    }
    let stderr = |o: std::process::Output| {
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    // A single file for a run of two frames.
    let one = dir.join("one.json");
    std::fs::write(&one, r#"[{"x":1,"y":2,"w":30,"h":40}]"#).unwrap();
    let e = stderr(run(&scenes, &dir.join("o1"), &["--boxes", one.to_str().unwrap()]));
    assert!(e.contains("one.json") && e.contains("2 frames"), "{e}");
    // A malformed box: the frame fails, naming the file and the field.
    let bad = dir.join("badboxes");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("g41.json"), r#"[{"x":1,"y":2,"w":-30,"h":40}]"#).unwrap();
    let e = stderr(run(&scenes, &dir.join("o2"), &["--boxes", bad.to_str().unwrap()]));
    assert!(e.contains("g41.json") && e.contains("w = -30"), "{e}");
    // Not a boxes file, and --model with --boxes.
    let png = scenes.join("rgb/g41.png");
    let e = stderr(run(&scenes, &dir.join("o3"), &["--boxes", png.to_str().unwrap()]));
    assert!(e.contains("g41.png") && e.contains(".json"), "{e}");
    let e = stderr(run(&scenes, &dir.join("o4"), &["--boxes", bad.to_str().unwrap(), "--model", "m.onnx"]));
    assert!(e.contains("--boxes") && e.contains("--model"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
