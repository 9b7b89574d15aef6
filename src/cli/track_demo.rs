//! `citrus-loc demo --sequence N`: a synthetic drive-by ([`citrus_loc::synth::sequence`]) through the
//! whole chain and the tracker, scored against its ground-truth identities.

use crate::cli::pipeline::DemoArgs;
use crate::cli::print_json;
use crate::cli::track::{TrackRow, results_mot, track_run};
use citrus_loc::error::{Error, Result};
use citrus_loc::files::{write_atomic, write_json};
use citrus_loc::output::{FrameWriter, Overlays};
use citrus_loc::pipeline::{FrameInput, Pipeline};
use citrus_loc::synth::sequence::{Sequence, SequenceConfig};
use citrus_loc::track::TrackOptions;
use citrus_loc::track::metrics::{MotBox, TrackMetrics, evaluate, parse_mot};
use serde::Serialize;
use std::collections::HashMap;

/// The sequence demo's report (`OUT/sequence.json`).
#[derive(Debug, Serialize)]
pub struct SequenceReport {
    /// The sequence generated.
    pub sequence: SequenceConfig,
    /// Detector.
    pub detector: String,
    /// Tracking metrics against the truth.
    pub metrics: TrackMetrics,
    /// Counted fruit matched to a true fruit (by most of their views, IoU >= 0.5).
    pub matched_tracks: usize,
    /// Mean |median d_x - true d_x| and the same for d_y, d_z over matched tracks, mm.
    pub size_mae_mm: [Option<f64>; 3],
    /// Mean chain time a frame after detection, ms.
    pub ms_after_detection: f64,
}

/// Runs `demo --sequence frames`: frames in `OUT/rgb`, `OUT/depth`, `OUT/truth` (per frame) and
/// `OUT/truth_mot.txt`; the chain's and the tracker's outputs in `OUT/run`.
pub fn demo_sequence(a: &DemoArgs, frames: usize, json: bool) -> Result<()> {
    let cfg = SequenceConfig { seed: a.seed, frames, ..Default::default() };
    let seq = Sequence::new(&cfg)?;
    crate::cli::create_out_dir(&a.out)?;
    let run_dir = a.out.join("run");
    crate::cli::create_out_dir(&run_dir)?;
    let pipe = Pipeline::new(a.chain.options()?)?;
    let mut det = a.model.detector()?;
    let mut writer = FrameWriter::new(Overlays { boxes_2d: true, ..Overlays::NONE }, Default::default());
    let (mut mot, mut stems, mut ms) = (String::new(), Vec::new(), 0.0);
    for k in 0..frames {
        let f = seq.render(k)?;
        let stem = format!("f{:03}", k + 1);
        f.scene.write_to_dir(&a.out, &stem)?;
        mot.push_str(&f.mot_lines(k + 1));
        let s = &f.scene;
        let dets = det.detect((&s.rgb).into(), Some(s.depth_mm.as_slice()), Some(&s.camera))?;
        let input = FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &dets };
        let o = pipe.run_frame(&input)?;
        ms += o.record.times.total_ms;
        writer.write(&run_dir, &stem, &input, &o)?;
        eprintln!("citrus-loc demo: frame {}/{frames}: {} fruit, {} boxes", k + 1, s.fruits.len(), dets.len());
        stems.push(stem);
    }
    let truth_path = a.out.join("truth_mot.txt");
    write_atomic(&truth_path, mot.as_bytes())?;
    let rows = track_run(&run_dir, &stems, TrackOptions::default())?;
    let truth = parse_mot(&mot).map_err(|m| Error::file(&truth_path, m))?;
    let result = results_mot(&run_dir)?;
    let metrics = evaluate(&truth, &result);
    let (matched_tracks, size_mae_mm) = size_errors(&seq, &rows, &truth, &result);
    let report = SequenceReport {
        sequence: cfg,
        detector: det.name(),
        metrics,
        matched_tracks,
        size_mae_mm,
        ms_after_detection: ms / frames as f64,
    };
    write_json(&a.out.join("sequence.json"), &report)?;
    if json {
        return print_json(&report);
    }
    print_report(&report, a);
    Ok(())
}

fn print_report(r: &SequenceReport, a: &DemoArgs) {
    let m = &r.metrics;
    let f = |v: Option<f64>| v.map(|x| format!("{x:.2}")).unwrap_or("-".into());
    println!(
        "citrus-loc demo: drive-by of {} frames (seed {}), {} fruit, {} mm a frame; detector: {}",
        r.sequence.frames, r.sequence.seed, r.sequence.n_fruit, r.sequence.step_mm, r.detector
    );
    println!(
        "MOTA {:.3}  IDF1 {:.3}  HOTA {:.3}  ID switches {}  count {} (truth {}, error {:+})",
        m.mota, m.idf1, m.hota, m.id_switches, m.result_ids, m.truth_ids, m.count_error
    );
    println!(
        "tracks' median size vs truth, mean |error| (mm): d_x {}  d_y {}  d_z {} over {} tracks",
        f(r.size_mae_mm[0]),
        f(r.size_mae_mm[1]),
        f(r.size_mae_mm[2]),
        r.matched_tracks
    );
    println!("{:.1} ms a frame after detection; outputs in {}", r.ms_after_detection, a.out.display());
}

/// Each counted track's true fruit (the truth id most of its boxes overlap, IoU >= 0.5) and the
/// mean |error| of its median d_x, d_y, d_z.
fn size_errors(seq: &Sequence, rows: &[TrackRow], truth: &[MotBox], result: &[MotBox]) -> (usize, [Option<f64>; 3]) {
    let mut by_frame: HashMap<u64, Vec<&MotBox>> = HashMap::new();
    for t in truth {
        by_frame.entry(t.frame).or_default().push(t);
    }
    let edges = |b: &MotBox| [b.x, b.y, b.x + b.w, b.y + b.h];
    let mut votes: HashMap<u64, HashMap<u64, usize>> = HashMap::new();
    for r in result {
        let best = by_frame.get(&r.frame).and_then(|v| {
            v.iter()
                .map(|t| (citrus_loc::rect::iou(edges(r), edges(t)), t.id))
                .filter(|p| p.0 >= 0.5)
                .max_by(|a, b| a.0.total_cmp(&b.0))
        });
        if let Some((_, id)) = best {
            *votes.entry(r.id).or_default().entry(id).or_default() += 1;
        }
    }
    let (mut sum, mut n) = ([0.0; 3], [0usize; 3]);
    let mut matched = 0;
    for row in rows {
        let Some(v) = votes.get(&row.track_id) else { continue };
        let Some((&id, _)) = v.iter().max_by_key(|(id, c)| (**c, std::cmp::Reverse(**id))) else { continue };
        let Some(d) = seq.diameters_mm(id) else { continue };
        matched += 1;
        let s = &row.summary;
        for (k, m) in [s.dx_mm, s.dy_mm, s.dz_mm].iter().enumerate() {
            if let Some(m) = m {
                sum[k] += (m.median_mm - d[k]).abs();
                n[k] += 1;
            }
        }
    }
    (matched, std::array::from_fn(|k| (n[k] > 0).then(|| sum[k] / n[k] as f64)))
}
