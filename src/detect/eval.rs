//! YOLO text labels and the detection counts of the paper's Table 2: TP, FP, FN, precision, recall,
//! F1 at IoU 0.5, matched greedily by descending score, one detection per label.

use super::Detection;
use super::nms::{ScoredBox, iou};
use crate::error::{Error, Result};
use std::path::Path;

/// One labelled box in pixels of its image.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LabelBox {
    /// Label class index.
    pub class_id: usize,
    /// The box, px.
    pub bbox: crate::rect::PixelBox,
}

impl LabelBox {
    fn scored_box(&self) -> ScoredBox {
        let [x1, y1, x2, y2] = self.bbox.corners();
        ScoredBox { x1, y1, x2, y2, score: 1.0, class_id: self.class_id }
    }
}

/// Reads a YOLO label file (`class cx cy w h` per line, normalised to 0..1) for an image of
/// `img_w` x `img_h` pixels; blank lines are skipped, anything else malformed is an error naming
/// the line.
pub fn read_yolo_labels(path: &Path, img_w: u32, img_h: u32) -> Result<Vec<LabelBox>> {
    let text = crate::files::read_capped_string(path, crate::files::MAX_TEXT_BYTES, "label file")?;
    let (iw, ih) = (img_w as f32, img_h as f32);
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        let bad = |m: &str| Error::file(path, format!("line {}: {m}: {line:?}", n + 1));
        if f.len() != 5 {
            return Err(bad("expected `class cx cy w h`"));
        }
        let class_id: usize = f[0].parse().map_err(|_| bad("class is not a non-negative integer"))?;
        let v: Vec<f32> = f[1..]
            .iter()
            .map(|s| s.parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| bad("not a number"))?;
        if v.iter().any(|x| !x.is_finite() || *x < 0.0 || *x > 1.0 + 1e-6) || v[2] <= 0.0 || v[3] <= 0.0 {
            return Err(bad("values must be normalised to 0..1 with w, h > 0"));
        }
        let (w, h) = (v[2] * iw, v[3] * ih);
        out.push(LabelBox {
            class_id,
            bbox: crate::rect::PixelBox { x: v[0] * iw - w / 2.0, y: v[1] * ih - h / 2.0, w, h },
        });
    }
    Ok(out)
}

/// True positives, false positives and false negatives, and the rates made from them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    /// Detections matched to a label.
    pub tp: usize,
    /// Detections matched to none.
    pub fp: usize,
    /// Labels matched by none.
    #[serde(rename = "fn")]
    pub fn_: usize,
}

impl Counts {
    /// TP / (TP + FP); 0 when there is no detection.
    pub fn precision(&self) -> f64 {
        ratio(self.tp, self.tp + self.fp)
    }
    /// TP / (TP + FN); 0 when there is no label.
    pub fn recall(&self) -> f64 {
        ratio(self.tp, self.tp + self.fn_)
    }
    /// Harmonic mean of precision and recall; 0 when both are 0.
    pub fn f1(&self) -> f64 {
        ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn_)
    }
}

impl std::ops::AddAssign for Counts {
    fn add_assign(&mut self, o: Counts) {
        self.tp += o.tp;
        self.fp += o.fp;
        self.fn_ += o.fn_;
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// Matches `dets` to `labels`: by descending score, each detection takes the unmatched label of
/// highest IoU if that IoU is at least `iou_threshold` (TP), else it is a FP; unmatched labels are FN.
/// Classes are not compared (filter both sides first).
pub fn evaluate_image(dets: &[Detection], labels: &[LabelBox], iou_threshold: f32) -> Counts {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score));
    let lb: Vec<ScoredBox> = labels.iter().map(LabelBox::scored_box).collect();
    let mut taken = vec![false; labels.len()];
    let mut c = Counts::default();
    for i in order {
        let d = dets[i].scored_box();
        let best =
            (0..lb.len()).filter(|&j| !taken[j]).map(|j| (j, iou(&d, &lb[j]))).max_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((j, v)) if v >= iou_threshold => {
                taken[j] = true;
                c.tp += 1;
            }
            _ => c.fp += 1,
        }
    }
    c.fn_ = taken.iter().filter(|t| !**t).count();
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, y: f32, w: f32, h: f32, score: f32) -> Detection {
        Detection { bbox: crate::rect::PixelBox { x, y, w, h }, score, class_id: 0, class_name: None }
    }
    fn lab(x: f32, y: f32, w: f32, h: f32) -> LabelBox {
        LabelBox { class_id: 0, bbox: crate::rect::PixelBox { x, y, w, h } }
    }

    #[test]
    fn known_counts() {
        let labels = [lab(0.0, 0.0, 10.0, 10.0), lab(100.0, 100.0, 10.0, 10.0), lab(50.0, 50.0, 10.0, 10.0)];
        let dets = [
            det(1.0, 0.0, 10.0, 10.0, 0.9),     // TP (IoU 0.82)
            det(0.0, 1.0, 10.0, 10.0, 0.8),     // same label taken: FP
            det(100.0, 100.0, 10.0, 10.0, 0.7), // TP
            det(200.0, 0.0, 10.0, 10.0, 0.6),   // FP
        ];
        let c = evaluate_image(&dets, &labels, 0.5);
        assert_eq!(c, Counts { tp: 2, fp: 2, fn_: 1 });
        assert!((c.precision() - 0.5).abs() < 1e-12 && (c.recall() - 2.0 / 3.0).abs() < 1e-12);
        assert!((c.f1() - 4.0 / 7.0).abs() < 1e-12);
    }

    #[test]
    fn higher_score_matches_first_and_iou_half_counts() {
        // IoU exactly 0.5: a 10x10 box inside a 20x10 label.
        let labels = [lab(0.0, 0.0, 20.0, 10.0)];
        let dets = [det(0.0, 0.0, 10.0, 10.0, 0.3), det(0.0, 0.0, 20.0, 10.0, 0.9)];
        assert_eq!(evaluate_image(&dets, &labels, 0.5), Counts { tp: 1, fp: 1, fn_: 0 });
        assert_eq!(evaluate_image(&dets[..1], &labels, 0.5), Counts { tp: 1, fp: 0, fn_: 0 });
        assert_eq!(evaluate_image(&dets[..1], &labels, 0.51), Counts { tp: 0, fp: 1, fn_: 1 });
    }

    #[test]
    fn empty_sides() {
        assert_eq!(evaluate_image(&[], &[], 0.5), Counts::default());
        assert_eq!(evaluate_image(&[], &[lab(0.0, 0.0, 1.0, 1.0)], 0.5).fn_, 1);
        let c = evaluate_image(&[det(0.0, 0.0, 1.0, 1.0, 0.5)], &[], 0.5);
        assert_eq!((c.fp, c.precision(), c.recall(), c.f1()), (1, 0.0, 0.0, 0.0));
    }

    #[test]
    fn labels_parse_and_reject() {
        let dir = std::env::temp_dir().join(format!("citrus-detect-labels-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.txt");
        std::fs::write(&p, "2 0.5 0.5 0.25 0.5\n\n0 0.1 0.2 0.1 0.1\n").unwrap();
        let l = read_yolo_labels(&p, 200, 100).unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!(l[0], LabelBox { class_id: 2, bbox: crate::rect::PixelBox { x: 75.0, y: 25.0, w: 50.0, h: 50.0 } });
        for bad in ["2 0.5 0.5 0.25\n", "x 0.5 0.5 0.1 0.1\n", "0 0.5 0.5 1.5 0.1\n", "0 0.5 nan 0.1 0.1\n"] {
            std::fs::write(&p, bad).unwrap();
            let e = read_yolo_labels(&p, 200, 100).unwrap_err().to_string();
            assert!(e.contains("a.txt") && e.contains("line 1"), "{e}");
        }
        assert!(read_yolo_labels(&dir.join("missing.txt"), 1, 1).unwrap_err().to_string().contains("missing.txt"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
