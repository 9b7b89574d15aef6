//! `run --track` (tracking a finished run's frames: ids into the frame JSON, `tracks.csv`,
//! `tracks.json`) and `eval track` (MOTA, IDF1, HOTA against MOTChallenge truth).
//!
//! The tracker is replayed over every frame JSON of the output folder in the run's order once the
//! frames are written, so a resumed run (whose finished frames are skipped) gives the same ids.

use crate::cli::print_json;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::{read_capped, write_atomic, write_json};
use citrus_loc::output::frame_paths;
use citrus_loc::track::metrics::{MotBox, TrackMetrics, evaluate, read_mot};
use citrus_loc::track::{FrameObservations, TrackOptions, TrackSummary, Tracker};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Schema of `tracks.json`.
pub const TRACKS_SCHEMA: &str = "citrus-loc.tracks/1";

/// `run` options of the tracker (docs/tracking.md).
#[derive(Debug, Clone, clap::Args)]
pub struct TrackArgs {
    /// Track fruit across the frames (folders in stem order, bags by stamp): `track_id` in every
    /// frame JSON, `tracks.csv` and `tracks.json`, `counted_fruit` in `summary.json`.
    #[arg(long)]
    pub track: bool,
    /// Frames a track survives unseen (a fruit hidden by a leaf for fewer keeps its id).
    #[arg(long, default_value_t = TrackOptions::default().max_age, requires = "track")]
    pub track_max_age: u32,
    /// Frames a track must be seen in to be counted and get an id.
    #[arg(long, default_value_t = TrackOptions::default().min_hits, requires = "track")]
    pub track_min_hits: u32,
    /// Detector score from which a box is confident (first association stage; starts tracks).
    #[arg(long, default_value_t = TrackOptions::default().high_score, requires = "track")]
    pub track_high_score: f32,
}

impl TrackArgs {
    /// The tracker options asked for, checked (the error names the flag).
    pub fn options(&self) -> Result<TrackOptions> {
        if self.track_min_hits == 0 {
            return Err(Error::invalid("--track-min-hits 0: expected at least 1"));
        }
        if !(0.0..=1.0).contains(&self.track_high_score) {
            return Err(Error::invalid(format!("--track-high-score {}: expected 0..1", self.track_high_score)));
        }
        let o = TrackOptions {
            max_age: self.track_max_age,
            min_hits: self.track_min_hits,
            high_score: self.track_high_score,
            low_score: TrackOptions::default().low_score.min(self.track_high_score),
            ..Default::default()
        };
        o.validate()?;
        Ok(o)
    }
}

fn read_frame(path: &Path) -> Result<Option<(serde_json::Value, FrameObservations)>> {
    if !path.exists() {
        return Ok(None);
    }
    let bytes = read_capped(path, citrus_loc::files::MAX_TEXT_BYTES, "frame JSON")?;
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| Error::file(path, format!("frame JSON: {e}")))?;
    let frame = FrameObservations::from_json(&value).map_err(|e| Error::file(path, e.to_string()))?;
    Ok(Some((value, frame)))
}

/// One counted fruit as `tracks.json` lists it.
#[derive(Debug, Serialize)]
pub struct TrackRow {
    /// Its id.
    pub track_id: u64,
    /// Stem of the first frame it was seen in.
    pub first_stem: String,
    /// Stem of the last frame it was seen in.
    pub last_stem: String,
    /// The track's summary (sizes over views with their spread, best view, frames 0-based).
    #[serde(flatten)]
    pub summary: TrackSummary,
    /// The best view's stem.
    pub best_stem: String,
}

/// `tracks.json`.
#[derive(Debug, Serialize)]
pub struct TracksFile {
    /// Schema name and version.
    pub schema: &'static str,
    /// The tracker's options.
    pub options: TrackOptions,
    /// Stems of the frames in tracking order (the MOT frame number is the index + 1).
    pub frames: Vec<String>,
    /// Counted fruit.
    pub counted_fruit: usize,
    /// One row per counted fruit, by id.
    pub tracks: Vec<TrackRow>,
}

/// Tracks the frames of `out` (frame stems in `stems`, in the run's order; bags are put in stamp
/// order here), writes `track_id` into each frame JSON, `tracks.csv` and `tracks.json`, and returns
/// the counted fruit.
pub fn track_run(out: &Path, stems: &[String], options: TrackOptions) -> Result<Vec<TrackRow>> {
    let mut frames: Vec<(String, PathBuf, serde_json::Value, FrameObservations)> = Vec::new();
    for s in stems {
        let path = frame_paths(out, s)[0].clone();
        if let Some((v, f)) = read_frame(&path)? {
            frames.push((s.clone(), path, v, f));
        }
    }
    // Bags: by stamp (a stable sort keeps the given order among equal or missing stamps).
    if frames.iter().all(|f| f.3.stamp_ns.is_some()) {
        frames.sort_by_key(|f| f.3.stamp_ns);
    }
    let mut tracker = Tracker::new(options)?;
    for (_, _, _, f) in &frames {
        tracker.update_observations(&f.camera, &f.fruits);
    }
    let counted = tracker.counted();
    // Every view of a counted fruit carries its id; fruit of tracks never counted carry null.
    let ids: HashMap<(usize, usize), u64> =
        counted.iter().flat_map(|t| t.views.iter().map(move |v| ((v.frame, v.fruit), t.track_id))).collect();
    for (k, (_, path, value, _)) in frames.iter_mut().enumerate() {
        if let Some(fruits) = value.get_mut("fruits").and_then(|f| f.as_array_mut()) {
            for (i, f) in fruits.iter_mut().enumerate() {
                if let Some(o) = f.as_object_mut() {
                    o.insert("track_id".into(), ids.get(&(k, i)).copied().into());
                }
            }
        }
        write_json(path, value)?;
    }
    let names: Vec<String> = frames.iter().map(|f| f.0.clone()).collect();
    let rows: Vec<TrackRow> = counted
        .into_iter()
        .map(|t| TrackRow {
            track_id: t.track_id,
            first_stem: names[t.first_frame].clone(),
            last_stem: names[t.last_frame].clone(),
            best_stem: names[t.best.frame].clone(),
            summary: t,
        })
        .collect();
    write_atomic(&out.join("tracks.csv"), tracks_csv(&rows).as_bytes())?;
    let mut file =
        TracksFile { schema: TRACKS_SCHEMA, options, frames: names, counted_fruit: rows.len(), tracks: rows };
    write_json(&out.join("tracks.json"), &file)?;
    Ok(std::mem::take(&mut file.tracks))
}

/// Header of `tracks.csv`.
pub const TRACKS_CSV_HEADER: &str = "track_id,first_stem,last_stem,frames,dx_mm,dx_mad_mm,dy_mm,dy_mad_mm,\
dz_mm,dz_mad_mm,best_stem,best_x_mm,best_y_mm,best_z_mm,best_box_x0,best_box_y0,best_box_x1,best_box_y1";

fn tracks_csv(rows: &[TrackRow]) -> String {
    let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_default();
    let mut s = format!("{TRACKS_CSV_HEADER}\n");
    for r in rows {
        let t = &r.summary;
        let sz =
            |x: Option<citrus_loc::track::Spread>| format!("{},{}", f(x.map(|v| v.median_mm)), f(x.map(|v| v.mad_mm)));
        let c = t.best_centre_mm.map(|c| c.map(Some)).unwrap_or([None; 3]);
        let [x0, y0, x1, y1] = t.best_bbox.edges();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{:.1},{:.1},{:.1},{:.1}\n",
            r.track_id,
            r.first_stem,
            r.last_stem,
            t.frames,
            sz(t.dx_mm),
            sz(t.dy_mm),
            sz(t.dz_mm),
            r.best_stem,
            f(c[0]),
            f(c[1]),
            f(c[2]),
            x0,
            y0,
            x1,
            y1
        ));
    }
    s
}

/// The tracked boxes of a run's output folder as MOT boxes (frames 1-based in `tracks.json`'s order).
pub fn results_mot(dir: &Path) -> Result<Vec<MotBox>> {
    if dir.is_file() {
        return read_mot(dir);
    }
    let tracks = dir.join("tracks.json");
    if !tracks.exists() {
        return Err(Error::file(&tracks, "no tracks.json: was the run made with --track?"));
    }
    let bytes = read_capped(&tracks, citrus_loc::files::MAX_TEXT_BYTES, "tracks.json")?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| Error::file(&tracks, e.to_string()))?;
    let stems = v.get("frames").and_then(|f| f.as_array()).ok_or_else(|| Error::file(&tracks, "no \"frames\" list"))?;
    let mut out = Vec::new();
    for (k, s) in stems.iter().enumerate() {
        let stem = s.as_str().ok_or_else(|| Error::file(&tracks, "\"frames\" must hold stems (strings)"))?;
        let path = frame_paths(dir, stem)[0].clone();
        let Some((value, frame)) = read_frame(&path)? else {
            return Err(Error::file(&path, "listed in tracks.json but missing"));
        };
        let fruits = value.get("fruits").and_then(|f| f.as_array()).cloned().unwrap_or_default();
        for (f, j) in frame.fruits.iter().zip(&fruits) {
            if let Some(id) = j.get("track_id").and_then(|i| i.as_u64()) {
                let b = f.bbox;
                let (x, y, w, h) = (b.x as f64, b.y as f64, b.w as f64, b.h as f64);
                out.push(MotBox { frame: k as u64 + 1, id, x, y, w, h });
            }
        }
    }
    Ok(out)
}

/// `citrus-loc eval track` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalTrackArgs {
    /// A `run --track` output folder (or a MOT results file `frame,id,x,y,w,h`).
    #[arg(long)]
    pub results: PathBuf,
    /// MOTChallenge truth: `frame,id,x,y,w,h[,...]`, frames from 1 in the run's order.
    #[arg(long)]
    pub truth: PathBuf,
}

/// Runs `eval track`.
pub fn eval_track(a: &EvalTrackArgs, json: bool) -> Result<()> {
    let truth = read_mot(&a.truth)?;
    let result = results_mot(&a.results)?;
    let m: TrackMetrics = evaluate(&truth, &result);
    if json {
        return print_json(&m);
    }
    println!(
        "MOTA {:.3}  IDF1 {:.3}  HOTA {:.3} (DetA {:.3}, AssA {:.3})  ID switches {}",
        m.mota, m.idf1, m.hota, m.det_a, m.ass_a, m.id_switches
    );
    println!(
        "count {} vs {} true (error {:+}); {} misses, {} false positives of {} truth boxes",
        m.result_ids, m.truth_ids, m.count_error, m.misses, m.false_positives, m.truth_boxes
    );
    Ok(())
}

/// After a folder run: with `--track` (and a run not stopped), [`track_run`]; the counted fruit.
pub fn after_run(t: &TrackArgs, out: &Path, stems: &[String], complete: bool) -> Result<Option<usize>> {
    if !(t.track && complete) {
        return Ok(None);
    }
    Ok(Some(track_run(out, stems, t.options()?)?.len()))
}

/// After a bag run: with `--track` (and `detections.mcap` finished), [`track_bag`]; the counted fruit.
#[cfg(feature = "ros2")]
pub fn after_bag(t: &TrackArgs, out: &Path, stems: &[String], complete: bool) -> Result<Option<usize>> {
    if !(t.track && complete) {
        return Ok(None);
    }
    Ok(Some(track_bag(out, stems, t.options()?)?))
}

/// `run --bag --track`: tracks the frames (by stamp), then writes `detections.mcap` again in stamp
/// order with each Detection3D's `id` the fruit's track id (fruit of tracks never counted are left
/// out: `tracks.json` is the list of counted fruit). Returns the counted fruit.
#[cfg(feature = "ros2")]
pub fn track_bag(out: &Path, stems: &[String], options: TrackOptions) -> Result<usize> {
    use citrus_loc::ros2::write::{DetectionsWriter, FrameResult};
    let rows = track_run(out, stems, options)?;
    let bytes = read_capped(&out.join("tracks.json"), citrus_loc::files::MAX_TEXT_BYTES, "tracks.json")?;
    let file: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| Error::file(out, e.to_string()))?;
    let order: Vec<String> = file["frames"]
        .as_array()
        .map(|a| a.iter().filter_map(|s| s.as_str().map(String::from)).collect())
        .unwrap_or_default();
    let mut writer = DetectionsWriter::create(&out.join("detections.mcap"))?;
    for stem in &order {
        let path = frame_paths(out, stem)[0].clone();
        let Some((value, _)) = read_frame(&path)? else { continue };
        // Fruit index -> track id, from the JSON just written.
        let ids: HashMap<u64, u64> = value["fruits"]
            .as_array()
            .map(|a| a.iter().filter_map(|f| Some((f["index"].as_u64()?, f["track_id"].as_u64()?))).collect())
            .unwrap_or_default();
        let mut f = FrameResult::from_json_file(&path)?;
        f.fruits.retain_mut(|x| match ids.get(&(x.index as u64)) {
            Some(&id) => {
                x.index = id as usize;
                true
            }
            None => false,
        });
        writer.write(&f)?;
    }
    writer.finish()?;
    Ok(rows.len())
}
