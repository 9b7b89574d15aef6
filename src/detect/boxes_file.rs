//! Boxes from another detector (`citrus-loc run --boxes FILE|DIR`), so that the chain can be judged
//! apart from detection and a model that is not exported to ONNX can still drive it.
//!
//! Three forms are read, told apart by the file's extension and content:
//! - a boxes JSON, as `segment --boxes` takes: `[{"x": .., "y": .., "w": .., "h": ..}, ...]` in pixels
//!   (optional `score`, default 1, `class_id`, default 0, and `class_name`);
//! - the per-image JSON that `detect --out` writes: an object whose `detections` is such a list (its
//!   `width` and `height`, when present, must be the frame's);
//! - YOLO text labels (`.txt`, one `class cx cy w h` line per box, normalised to 0..1 of the image),
//!   score 1.
//!
//! A FILE gives the boxes of a single frame. A DIR holds one file per frame, `<stem>.json` or
//! `<stem>.txt`, paired with the frames by the stem of their RGB file (as `run` pairs RGB and depth); a
//! frame with no file has no fruit, as a missing YOLO label file means in `eval detect`.

use super::Detection;
use crate::error::{Error, Result};
use crate::rect::PixelBox;
use std::path::{Path, PathBuf};

/// Where the boxes of each frame come from.
#[derive(Debug, Clone)]
pub enum BoxesSource {
    /// One frame's boxes.
    File(PathBuf),
    /// One file per frame stem.
    Dir(PathBuf),
}

impl BoxesSource {
    /// Checks `path`: an existing file with a `.json` or `.txt` extension, or a folder holding at least
    /// one such file. The files themselves are read per frame ([`boxes_for`](Self::boxes_for)).
    pub fn open(path: &Path) -> Result<BoxesSource> {
        if path.is_file() {
            kind(path)?;
            return Ok(BoxesSource::File(path.to_path_buf()));
        }
        if !path.is_dir() {
            return Err(Error::file(path, "--boxes: no such file or folder"));
        }
        let any = std::fs::read_dir(path)
            .map_err(|e| Error::io(path, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .any(|p| p.is_file() && kind(&p).is_ok());
        if !any {
            return Err(Error::file(path, "--boxes: the folder holds no <stem>.json or <stem>.txt boxes file"));
        }
        Ok(BoxesSource::Dir(path.to_path_buf()))
    }

    /// The boxes of frame `stem`, an image of `width` x `height` px, by descending score.
    pub fn boxes_for(&self, stem: &str, width: u32, height: u32) -> Result<Vec<Detection>> {
        let path = match self {
            BoxesSource::File(p) => p.clone(),
            BoxesSource::Dir(d) => {
                let (json, txt) = (d.join(format!("{stem}.json")), d.join(format!("{stem}.txt")));
                match (json.is_file(), txt.is_file()) {
                    (true, true) => {
                        return Err(Error::file(
                            d,
                            format!("--boxes: both {stem}.json and {stem}.txt: keep one boxes file per frame"),
                        ));
                    }
                    (true, false) => json,
                    (false, true) => txt,
                    (false, false) => return Ok(Vec::new()),
                }
            }
        };
        read_boxes(&path, width, height)
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Json,
    Yolo,
}

fn kind(path: &Path) -> Result<Kind> {
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("json") => Ok(Kind::Json),
        Some("txt") => Ok(Kind::Yolo),
        _ => Err(Error::file(path, "--boxes: expected a .json boxes file or a .txt YOLO label file")),
    }
}

/// Reads one boxes file of any of the three forms for an image of `width` x `height` px; boxes by
/// descending score.
pub fn read_boxes(path: &Path, width: u32, height: u32) -> Result<Vec<Detection>> {
    let mut dets = match kind(path)? {
        Kind::Yolo => super::eval::read_yolo_labels(path, width, height)?
            .into_iter()
            .map(|l| Detection { bbox: l.bbox, score: 1.0, class_id: l.class_id, class_name: None })
            .collect(),
        Kind::Json => read_json(path, width, height)?,
    };
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(dets)
}

fn read_json(path: &Path, width: u32, height: u32) -> Result<Vec<Detection>> {
    let text = crate::files::read_capped_string(path, crate::files::MAX_TEXT_BYTES, "boxes JSON")?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::file(path, format!("not JSON ({e})")))?;
    let list = match &v {
        serde_json::Value::Array(a) => a,
        serde_json::Value::Object(o) => {
            for (name, want) in [("width", width), ("height", height)] {
                if let Some(got) = o.get(name).filter(|g| g.as_u64() != Some(want as u64)) {
                    return Err(Error::file(path, format!("{name} {got} px, but the frame's is {want} px")));
                }
            }
            o.get("detections")
                .and_then(|d| d.as_array())
                .ok_or_else(|| Error::file(path, "expected a list of boxes or an object with a \"detections\" list"))?
        }
        _ => return Err(Error::file(path, "expected a list of boxes or an object with a \"detections\" list")),
    };
    list.iter().enumerate().map(|(i, b)| json_box(path, i, b)).collect()
}

/// One `{"x","y","w","h"[,"score","class_id","class_name"]}`.
fn json_box(path: &Path, i: usize, b: &serde_json::Value) -> Result<Detection> {
    let num = |name: &str, default: Option<f64>| -> Result<f64> {
        match b.get(name) {
            None if default.is_some() => Ok(default.unwrap_or_default()),
            None => {
                Err(Error::file(path, format!("box {i}: no \"{name}\"; expected {{\"x\",\"y\",\"w\",\"h\"}} in px")))
            }
            Some(v) => v
                .as_f64()
                .filter(|v| v.is_finite() && (v.abs() as f32).is_finite())
                .ok_or_else(|| Error::file(path, format!("box {i}: {name} = {v}; expected a finite number"))),
        }
    };
    let (x, y, w, h) = (num("x", None)?, num("y", None)?, num("w", None)?, num("h", None)?);
    if w < 0.0 || h < 0.0 {
        return Err(Error::file(path, format!("box {i}: w = {w}, h = {h} px; expected sizes of at least 0")));
    }
    let score = num("score", Some(1.0))?;
    if !(0.0..=1.0).contains(&score) {
        return Err(Error::file(path, format!("box {i}: score = {score}; expected 0..1")));
    }
    let class_id = match b.get("class_id") {
        None => 0,
        Some(c) => c
            .as_u64()
            .and_then(|c| usize::try_from(c).ok())
            .ok_or_else(|| Error::file(path, format!("box {i}: class_id = {c}; expected a non-negative integer")))?,
    };
    let class_name = b.get("class_name").and_then(|n| n.as_str()).map(str::to_owned);
    let bbox = PixelBox { x: x as f32, y: y as f32, w: w as f32, h: h as f32 };
    Ok(Detection { bbox, score: score as f32, class_id, class_name })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("citrus_boxes_file_{}_{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn all_three_forms_read_and_sort() {
        let d = tmp("forms");
        std::fs::write(d.join("a.json"), r#"[{"x":10,"y":20,"w":30,"h":40},{"x":1,"y":2,"w":3,"h":4,"score":0.5}]"#)
            .unwrap();
        std::fs::write(
            d.join("b.json"),
            r#"{"image":"b.png","width":200,"height":100,"detections":[
               {"x":5,"y":6,"w":7,"h":8,"score":0.25,"class_id":3,"class_name":"orange"},
               {"x":50,"y":60,"w":70,"h":8,"score":0.75,"class_id":3,"class_name":null}]}"#,
        )
        .unwrap();
        std::fs::write(d.join("c.txt"), "0 0.5 0.5 0.2 0.4\n\n2 0.1 0.2 0.1 0.1\n").unwrap();
        let src = BoxesSource::open(&d).unwrap();
        let a = src.boxes_for("a", 200, 100).unwrap();
        assert_eq!(a.len(), 2);
        assert_eq!((a[0].bbox, a[0].score, a[0].class_id), (PixelBox { x: 10.0, y: 20.0, w: 30.0, h: 40.0 }, 1.0, 0));
        assert_eq!(a[1].score, 0.5);
        let b = src.boxes_for("b", 200, 100).unwrap();
        assert_eq!((b[0].score, b[1].score, b[1].class_name.as_deref()), (0.75, 0.25, Some("orange")));
        let c = src.boxes_for("c", 200, 100).unwrap();
        assert_eq!(c[0].bbox, PixelBox { x: 80.0, y: 30.0, w: 40.0, h: 40.0 });
        assert_eq!((c[0].score, c[1].class_id), (1.0, 2));
        // No file for the stem: no fruit.
        assert!(src.boxes_for("none", 200, 100).unwrap().is_empty());
        // The detect JSON's size must be the frame's.
        let e = src.boxes_for("b", 640, 480).unwrap_err().to_string();
        assert!(e.contains("b.json") && e.contains("width"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn bad_boxes_name_the_file_and_field() {
        let d = tmp("bad");
        let cases = [
            ("nan.json", r#"[{"x":1,"y":2,"w":"a","h":4}]"#, "w"),
            ("neg.json", r#"[{"x":1,"y":2,"w":-3,"h":4}]"#, "w = -3"),
            ("miss.json", r#"[{"x":1,"y":2,"w":3}]"#, "\"h\""),
            ("score.json", r#"[{"x":1,"y":2,"w":3,"h":4,"score":2}]"#, "score"),
            ("obj.json", r#"{"boxes":[]}"#, "detections"),
            ("big.json", r#"[{"x":1e300,"y":2,"w":3,"h":4}]"#, "x"),
            ("yolo.txt", "0 0.5 0.5 0.2\n", "line 1"),
        ];
        for (name, text, needle) in cases {
            std::fs::write(d.join(name), text).unwrap();
            let e = BoxesSource::open(&d.join(name)).unwrap().boxes_for("x", 100, 100).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(needle), "{name}: {e}");
        }
        std::fs::write(d.join("x.png"), b"").unwrap();
        assert!(BoxesSource::open(&d.join("x.png")).unwrap_err().to_string().contains(".json"));
        assert!(BoxesSource::open(&d.join("absent")).is_err());
        let empty = tmp("empty");
        assert!(BoxesSource::open(&empty).unwrap_err().to_string().contains("no <stem>.json"));
        std::fs::write(d.join("nan.txt"), "").unwrap();
        let e = BoxesSource::open(&d).unwrap().boxes_for("nan", 100, 100).unwrap_err().to_string();
        assert!(e.contains("both"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
        let _ = std::fs::remove_dir_all(&empty);
    }
}
