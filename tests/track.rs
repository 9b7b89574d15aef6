//! The tracker on synthetic drive-bys (true boxes, then degraded ones), and `track::metrics` held to
//! py-motmetrics (MOTA, IDF1, ID switches) and TrackEval (HOTA) on the same MOT files, and to the
//! HOTA paper's definition on hand-worked cases.

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::rng::SplitMix64;
use citrus_loc::synth::sequence::{Sequence, SequenceConfig, SequenceFrame};
use citrus_loc::track::metrics::{MotBox, evaluate, parse_mot, write_mot};
use citrus_loc::track::{Observation, TrackOptions, Tracker};
use std::process::Command;

fn small_sequence(seed: u64, frames: usize) -> (SequenceConfig, Vec<SequenceFrame>) {
    let camera = CameraIntrinsics { fx_px: 400.0, fy_px: 400.0, cx_px: 400.0, cy_px: 240.0, width: 800, height: 480 };
    let cfg = SequenceConfig { seed, frames, n_fruit: 10, leaves_per_view: 10, camera, ..Default::default() };
    let seq = Sequence::new(&cfg).expect("sequence");
    let f = (0..frames).map(|k| seq.render(k).expect("frame")).collect();
    (cfg, f)
}

fn truth_of(frames: &[SequenceFrame]) -> Vec<MotBox> {
    let text: String = frames.iter().enumerate().map(|(k, f)| f.mot_lines(k + 1)).collect();
    parse_mot(&text).expect("truth")
}

/// Tracks the frames' true boxes, degraded: jitter of `jitter` px, a share `drop` of boxes lost and
/// as many scored low (second association stage; a fixed seed). Returns the MOT boxes of the counted tracks (every
/// view of a counted track, as `run --track` writes them).
fn track(cfg: &SequenceConfig, frames: &[SequenceFrame], jitter: f64, drop: f64) -> Vec<MotBox> {
    let mut rng = SplitMix64::new(99);
    let mut tracker = Tracker::new(TrackOptions::default()).expect("options");
    let mut seen: Vec<Vec<citrus_loc::rect::PixelBox>> = Vec::new();
    for f in frames {
        let mut obs = Vec::new();
        for t in &f.scene.fruits {
            if rng.next_f64() < drop {
                continue;
            }
            let mut b = t.box_px;
            b.x += rng.range(-jitter, jitter) as f32;
            b.y += rng.range(-jitter, jitter) as f32;
            let score = if rng.next_f64() < drop { 0.3 } else { 0.9 };
            let c = t.centre_mm;
            obs.push(Observation {
                bbox: b,
                score,
                centre_mm: Some(c),
                depth_mm: Some(c[2]),
                size_mm: [Some(t.diameters_mm[0]), Some(t.diameters_mm[1]), None],
            });
        }
        tracker.update_observations(&cfg.camera, &obs);
        seen.push(obs.iter().map(|o| o.bbox).collect());
    }
    let mut out = Vec::new();
    for t in tracker.counted() {
        for v in &t.views {
            let b = seen[v.frame][v.fruit];
            let (x, y, w, h) = (b.x as f64, b.y as f64, b.w as f64, b.h as f64);
            out.push(MotBox { frame: v.frame as u64 + 1, id: t.track_id, x, y, w, h });
        }
    }
    out
}

#[test]
fn true_boxes_of_a_drive_by_keep_one_identity_each() {
    let (cfg, frames) = small_sequence(3, 24);
    let truth = truth_of(&frames);
    let m = evaluate(&truth, &track(&cfg, &frames, 0.0, 0.0));
    println!("true boxes: {m:?}");
    assert_eq!(m.id_switches, 0, "{m:?}");
    assert!(m.idf1 > 0.97 && m.mota > 0.95, "{m:?}");
    assert_eq!(m.count_error, 0, "{m:?}");
}

#[test]
fn degraded_boxes_survive_gaps() {
    let (cfg, frames) = small_sequence(4, 24);
    let truth = truth_of(&frames);
    let m = evaluate(&truth, &track(&cfg, &frames, 3.0, 0.2));
    println!("jitter 3 px, 20% dropped: {m:?}");
    assert!(m.idf1 > 0.85, "{m:?}");
    assert!(m.count_error.abs() <= 1, "{m:?}");
}

#[test]
fn tracking_is_deterministic() {
    let (cfg, frames) = small_sequence(5, 12);
    assert_eq!(track(&cfg, &frames, 2.0, 0.1), track(&cfg, &frames, 2.0, 0.1));
}

fn have_peers() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import motmetrics, trackeval, numpy"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        if std::env::var("CITRUS_REQUIRE_DATA").as_deref() == Ok("1") {
            panic!("python3 lacks motmetrics / trackeval (pip install motmetrics trackeval)");
        }
        eprintln!("SKIP: python3 lacks motmetrics / trackeval");
    }
    ok
}

/// A result with every kind of error: the tracker's output on degraded boxes, then ids swapped
/// between two tracks halfway, a fragment renamed, and false positives.
fn messy_result(truth: &[MotBox], tracked: &[MotBox]) -> Vec<MotBox> {
    let mut r = tracked.to_vec();
    let last = truth.iter().map(|b| b.frame).max().unwrap_or(1);
    for b in &mut r {
        if b.frame > last / 2 && (b.id == 1 || b.id == 2) {
            b.id = 3 - b.id;
        }
        if b.frame % 7 == 0 && b.id == 4 {
            b.id = 99;
        }
    }
    for f in (1..=last).step_by(3) {
        r.push(MotBox { frame: f, id: 500 + f % 2, x: 5.0 * f as f64, y: 10.0, w: 40.0, h: 40.0 });
    }
    r
}

#[test]
fn metrics_match_motmetrics_and_trackeval() {
    if !have_peers() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("citrus_track_peers_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    for (seed, jitter, drop) in [(6, 0.0, 0.0), (7, 4.0, 0.15), (8, 8.0, 0.3)] {
        let (cfg, frames) = small_sequence(seed, 20);
        let truth = truth_of(&frames);
        let tracked = track(&cfg, &frames, jitter, drop);
        for (name, result) in [("tracked", tracked.clone()), ("messy", messy_result(&truth, &tracked))] {
            let (tp, rp) = (dir.join("truth.txt"), dir.join("result.txt"));
            std::fs::write(&tp, write_mot(&truth)).expect("write");
            std::fs::write(&rp, write_mot(&result)).expect("write");
            // Ours on the files as written (2 decimals), as the peers read them.
            let ours = evaluate(
                &parse_mot(&write_mot(&truth)).expect("parse"),
                &parse_mot(&write_mot(&result)).expect("parse"),
            );
            let o = Command::new("python3")
                .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/track_peers.py"))
                .arg(&tp)
                .arg(&rp)
                .output()
                .expect("python3");
            assert!(o.status.success(), "track_peers.py: {}", String::from_utf8_lossy(&o.stderr));
            let p: serde_json::Value = serde_json::from_slice(&o.stdout).expect("peer JSON");
            let g = |k: &str| p[k].as_f64().expect(k);
            println!("seed {seed} {name}: ours {ours:?}\n  peers {p}");
            assert!((ours.mota - g("mota")).abs() < 1e-9, "MOTA {} vs motmetrics {}", ours.mota, g("mota"));
            assert!((ours.idf1 - g("idf1")).abs() < 1e-9, "IDF1 {} vs motmetrics {}", ours.idf1, g("idf1"));
            assert_eq!(ours.id_switches as f64, g("id_switches"), "ID switches");
            assert!((ours.hota - g("hota")).abs() < 1e-6, "HOTA {} vs TrackEval {}", ours.hota, g("hota"));
            assert!((ours.det_a - g("det_a")).abs() < 1e-6 && (ours.ass_a - g("ass_a")).abs() < 1e-6);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn b(frame: u64, id: u64, x: f64, h: f64) -> MotBox {
    MotBox { frame, id, x, y: 0.0, w: 10.0, h }
}

#[test]
fn hota_by_hand() {
    // Perfect boxes, one truth object split over two identities: DetA 1; each true positive's
    // association score is 1 / (2 + 1 - 1) = 1/2, so AssA 1/2 and HOTA sqrt(1/2) at every threshold.
    let m = evaluate(&[b(1, 1, 0.0, 10.0), b(2, 1, 0.0, 10.0)], &[b(1, 5, 0.0, 10.0), b(2, 6, 0.0, 10.0)]);
    assert!((m.det_a - 1.0).abs() < 1e-12 && (m.ass_a - 0.5).abs() < 1e-12, "{m:?}");
    assert!((m.hota - 0.5f64.sqrt()).abs() < 1e-12, "{m:?}");
    // One identity, boxes of IoU exactly 1/2: matched at the ten thresholds 0.05..0.50 (HOTA 1 each)
    // and at none of the nine above (HOTA 0): HOTA 10/19.
    let m = evaluate(&[b(1, 1, 0.0, 10.0), b(2, 1, 0.0, 10.0)], &[b(1, 3, 0.0, 5.0), b(2, 3, 0.0, 5.0)]);
    assert!((m.hota - 10.0 / 19.0).abs() < 1e-12, "{m:?}");
    // A false positive beside a perfect track: DetA 2/3 at every threshold, AssA 1.
    let m = evaluate(
        &[b(1, 1, 0.0, 10.0), b(2, 1, 0.0, 10.0)],
        &[b(1, 3, 0.0, 10.0), b(2, 3, 0.0, 10.0), b(2, 4, 50.0, 10.0)],
    );
    assert!((m.hota - (2.0f64 / 3.0).sqrt()).abs() < 1e-12 && m.false_positives == 1, "{m:?}");
}

#[test]
fn bad_mot_lines_name_the_line() {
    let e = parse_mot("1,1,0,0,10,10\n2,x,0,0,10,10\n").unwrap_err();
    assert!(e.contains("line 2") && e.contains("id"), "{e}");
    assert!(parse_mot("0,1,0,0,10,10\n").unwrap_err().contains("frame"));
    assert!(parse_mot("1,1,0,0\n").unwrap_err().contains("expected frame,id,x,y,w,h"));
}
