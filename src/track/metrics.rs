//! Tracking metrics on MOTChallenge-style boxes (`frame,id,x,y,w,h`): CLEAR MOT's MOTA and ID
//! switches (as py-motmetrics counts them), IDF1 (Ristani et al. 2016) and HOTA (Luiten et al.
//! 2021, as TrackEval computes it), with the count error. Boxes pair when their IoU is at least 0.5
//! (MOTA, IDF1); HOTA averages over IoU thresholds 0.05, 0.10, ... 0.95.
//!
//! ```
//! use citrus_loc::track::metrics::{MotBox, evaluate};
//! let b = |frame, id, x| MotBox { frame, id, x, y: 0.0, w: 10.0, h: 10.0 };
//! let truth = vec![b(1, 1, 0.0), b(2, 1, 2.0), b(3, 1, 4.0)];
//! let hyp = vec![b(1, 7, 0.0), b(2, 7, 2.0), b(3, 8, 4.0)];
//! let m = evaluate(&truth, &hyp);
//! assert_eq!(m.id_switches, 1);
//! assert!((m.mota - 2.0 / 3.0).abs() < 1e-12);
//! assert!((m.idf1 - 2.0 / 3.0).abs() < 1e-12);
//! assert_eq!(m.count_error, 1);
//! ```

use crate::error::{Error, Result};
use pathfinding::prelude::{Matrix, kuhn_munkres};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

/// One box of a MOT file: 1-based frame, identity, top-left and size, px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotBox {
    /// Frame, 1-based.
    pub frame: u64,
    /// Identity.
    pub id: u64,
    /// Left edge, px.
    pub x: f64,
    /// Top edge, px.
    pub y: f64,
    /// Width, px.
    pub w: f64,
    /// Height, px.
    pub h: f64,
}

impl MotBox {
    fn edges(&self) -> [f64; 4] {
        [self.x, self.y, self.x + self.w, self.y + self.h]
    }
}

/// The metrics of a tracking result against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackMetrics {
    /// 1 - (misses + false positives + ID switches) / truth boxes.
    pub mota: f64,
    /// ID F1: 2 IDTP / (truth boxes + result boxes).
    pub idf1: f64,
    /// HOTA, the mean over IoU thresholds 0.05..0.95 of sqrt(DetA AssA).
    pub hota: f64,
    /// HOTA's detection accuracy (mean over thresholds).
    pub det_a: f64,
    /// HOTA's association accuracy (mean over thresholds).
    pub ass_a: f64,
    /// Truth objects whose matched result identity changed (CLEAR MOT).
    pub id_switches: usize,
    /// Truth boxes matched by no result box (IoU >= 0.5).
    pub misses: usize,
    /// Result boxes matched to no truth box.
    pub false_positives: usize,
    /// Truth boxes.
    pub truth_boxes: usize,
    /// Result boxes.
    pub result_boxes: usize,
    /// Distinct truth identities.
    pub truth_ids: usize,
    /// Distinct result identities (the count).
    pub result_ids: usize,
    /// result_ids - truth_ids.
    pub count_error: i64,
}

/// Reads a MOTChallenge file: `frame,id,x,y,w,h[,...]` per line (more columns ignored; `#` lines and
/// blank lines skipped; frames from 1).
pub fn read_mot(path: &Path) -> Result<Vec<MotBox>> {
    let text = crate::files::read_capped_string(path, crate::files::MAX_TEXT_BYTES, "MOT file")?;
    parse_mot(&text).map_err(|m| Error::file(path, m))
}

/// Parses MOT text (see [`read_mot`]); the error names the line.
pub fn parse_mot(text: &str) -> std::result::Result<Vec<MotBox>, String> {
    let mut out = Vec::new();
    for (no, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let cells: Vec<&str> = l.split(',').map(str::trim).collect();
        if cells.len() < 6 {
            return Err(format!("line {}: {} fields, expected frame,id,x,y,w,h", no + 1, cells.len()));
        }
        let num = |k: usize, name: &str| -> std::result::Result<f64, String> {
            cells[k]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("line {}: {name} {:?} is not a finite number", no + 1, cells[k]))
        };
        let (frame, id) = (num(0, "frame")?, num(1, "id")?);
        if frame < 1.0 || frame.fract() != 0.0 || id < 0.0 || id.fract() != 0.0 {
            return Err(format!("line {}: frame must be an integer >= 1 and id an integer >= 0", no + 1));
        }
        let (w, h) = (num(4, "w")?, num(5, "h")?);
        if w < 0.0 || h < 0.0 {
            return Err(format!("line {}: negative box size {w}x{h}", no + 1));
        }
        out.push(MotBox { frame: frame as u64, id: id as u64, x: num(2, "x")?, y: num(3, "y")?, w, h });
    }
    Ok(out)
}

/// MOT text of `boxes` (`frame,id,x,y,w,h,1,-1,-1,-1` per line, as MOTChallenge writes results).
pub fn write_mot(boxes: &[MotBox]) -> String {
    boxes
        .iter()
        .map(|b| format!("{},{},{:.2},{:.2},{:.2},{:.2},1,-1,-1,-1\n", b.frame, b.id, b.x, b.y, b.w, b.h))
        .collect()
}

/// Per frame: the truth and result boxes, and the IoU of every pair.
struct FrameData {
    gt: Vec<u64>,
    hyp: Vec<u64>,
    /// `iou[i][j]`: truth i, result j.
    iou: Vec<Vec<f64>>,
}

fn frames(truth: &[MotBox], result: &[MotBox]) -> Vec<FrameData> {
    let mut by: BTreeMap<u64, (Vec<&MotBox>, Vec<&MotBox>)> = BTreeMap::new();
    for b in truth {
        by.entry(b.frame).or_default().0.push(b);
    }
    for b in result {
        by.entry(b.frame).or_default().1.push(b);
    }
    by.into_values()
        .map(|(g, h)| FrameData {
            gt: g.iter().map(|b| b.id).collect(),
            hyp: h.iter().map(|b| b.id).collect(),
            iou: g.iter().map(|a| h.iter().map(|b| crate::rect::iou(a.edges(), b.edges())).collect()).collect(),
        })
        .collect()
}

/// Maximum-weight assignment of a rows x cols weight table (any shape); pairs of positive weight.
fn assign_max(rows: usize, cols: usize, weight: impl Fn(usize, usize) -> i64) -> Vec<(usize, usize)> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let t = rows > cols;
    let (r, c) = if t { (cols, rows) } else { (rows, cols) };
    let mut m = Matrix::new(r, c, 0i64);
    for i in 0..r {
        for j in 0..c {
            m[(i, j)] = if t { weight(j, i) } else { weight(i, j) };
        }
    }
    let (_, a) = kuhn_munkres(&m);
    a.iter().enumerate().filter(|&(i, &j)| m[(i, j)] > 0).map(|(i, &j)| if t { (j, i) } else { (i, j) }).collect()
}

const MATCH_IOU: f64 = 0.5;
/// Weight scale: a feasible pair weighs BIG minus its distance, so the most pairs win first.
const BIG: i64 = 1 << 40;

/// MOTA's counts: (misses, false positives, switches), py-motmetrics' rules: last frame's pairs
/// kept while still within reach, the rest by minimum-distance assignment.
fn clear_mot(fr: &[FrameData]) -> (usize, usize, usize) {
    let (mut fn_, mut fp, mut sw) = (0, 0, 0);
    let mut last: HashMap<u64, u64> = HashMap::new();
    for f in fr {
        let mut gt_used = vec![false; f.gt.len()];
        let mut hyp_used = vec![false; f.hyp.len()];
        for (i, g) in f.gt.iter().enumerate() {
            let Some(&h) = last.get(g) else { continue };
            if let Some(j) = (0..f.hyp.len()).find(|&j| f.hyp[j] == h && !hyp_used[j] && f.iou[i][j] >= MATCH_IOU) {
                gt_used[i] = true;
                hyp_used[j] = true;
            }
        }
        let gi: Vec<usize> = (0..f.gt.len()).filter(|&i| !gt_used[i]).collect();
        let hj: Vec<usize> = (0..f.hyp.len()).filter(|&j| !hyp_used[j]).collect();
        let pairs = assign_max(gi.len(), hj.len(), |a, b| {
            let v = f.iou[gi[a]][hj[b]];
            if v >= MATCH_IOU { BIG - ((1.0 - v) * 1e9).round() as i64 } else { 0 }
        });
        for (a, b) in pairs {
            let (i, j) = (gi[a], hj[b]);
            gt_used[i] = true;
            hyp_used[j] = true;
            if last.get(&f.gt[i]).is_some_and(|&h| h != f.hyp[j]) {
                sw += 1;
            }
            last.insert(f.gt[i], f.hyp[j]);
        }
        fn_ += gt_used.iter().filter(|u| !**u).count();
        fp += hyp_used.iter().filter(|u| !**u).count();
    }
    (fn_, fp, sw)
}

fn index_ids(ids: impl Iterator<Item = u64>) -> BTreeMap<u64, usize> {
    let set: BTreeSet<u64> = ids.collect();
    set.into_iter().enumerate().map(|(k, id)| (id, k)).collect()
}

/// IDTP: the best one-to-one pairing of truth and result identities by frames in which they overlap.
fn idtp(fr: &[FrameData], gt_ix: &BTreeMap<u64, usize>, hyp_ix: &BTreeMap<u64, usize>) -> usize {
    let mut overlap = vec![vec![0i64; hyp_ix.len()]; gt_ix.len()];
    for f in fr {
        for (i, g) in f.gt.iter().enumerate() {
            for (j, h) in f.hyp.iter().enumerate() {
                if f.iou[i][j] >= MATCH_IOU {
                    overlap[gt_ix[g]][hyp_ix[h]] += 1;
                }
            }
        }
    }
    let pairs = assign_max(gt_ix.len(), hyp_ix.len(), |i, j| overlap[i][j]);
    pairs.iter().map(|&(i, j)| overlap[i][j] as usize).sum()
}

/// HOTA, DetA, AssA (means over the 19 thresholds), as TrackEval's HOTA computes them.
fn hota(fr: &[FrameData], gt_ix: &BTreeMap<u64, usize>, hyp_ix: &BTreeMap<u64, usize>) -> (f64, f64, f64) {
    let (ng, nh) = (gt_ix.len(), hyp_ix.len());
    let mut potential = vec![vec![0f64; nh]; ng];
    let (mut gt_count, mut hyp_count) = (vec![0f64; ng], vec![0f64; nh]);
    for f in fr {
        let row: Vec<f64> = f.iou.iter().map(|r| r.iter().sum()).collect();
        let col: Vec<f64> = (0..f.hyp.len()).map(|j| f.iou.iter().map(|r| r[j]).sum()).collect();
        for (i, g) in f.gt.iter().enumerate() {
            for (j, h) in f.hyp.iter().enumerate() {
                let s = f.iou[i][j];
                let denom = row[i] + col[j] - s;
                if denom > f64::EPSILON {
                    potential[gt_ix[g]][hyp_ix[h]] += s / denom;
                }
            }
        }
        f.gt.iter().for_each(|g| gt_count[gt_ix[g]] += 1.0);
        f.hyp.iter().for_each(|h| hyp_count[hyp_ix[h]] += 1.0);
    }
    let align = |i: usize, j: usize| potential[i][j] / (gt_count[i] + hyp_count[j] - potential[i][j]);
    let alphas: Vec<f64> = (1..=19).map(|k| 0.05 * k as f64).collect();
    let mut tp = [0f64; 19];
    let (mut fn_, mut fp) = ([0f64; 19], [0f64; 19]);
    let mut matches = vec![vec![vec![0f64; nh]; ng]; 19];
    for f in fr {
        let pairs = assign_max(f.gt.len(), f.hyp.len(), |i, j| {
            ((align(gt_ix[&f.gt[i]], hyp_ix[&f.hyp[j]]) * f.iou[i][j]) * 1e12).round() as i64
        });
        for (a, &alpha) in alphas.iter().enumerate() {
            let ok: Vec<&(usize, usize)> =
                pairs.iter().filter(|&&(i, j)| f.iou[i][j] >= alpha - f64::EPSILON).collect();
            tp[a] += ok.len() as f64;
            fn_[a] += (f.gt.len() - ok.len()) as f64;
            fp[a] += (f.hyp.len() - ok.len()) as f64;
            for &&(i, j) in &ok {
                matches[a][gt_ix[&f.gt[i]]][hyp_ix[&f.hyp[j]]] += 1.0;
            }
        }
    }
    let (mut h_sum, mut d_sum, mut a_sum) = (0.0, 0.0, 0.0);
    for a in 0..19 {
        let mut ass = 0.0;
        for i in 0..ng {
            for j in 0..nh {
                let m = matches[a][i][j];
                ass += m * m / (gt_count[i] + hyp_count[j] - m).max(1.0);
            }
        }
        let ass_a = ass / tp[a].max(1.0);
        let det_a = tp[a] / (tp[a] + fn_[a] + fp[a]).max(1.0);
        h_sum += (det_a * ass_a).sqrt();
        d_sum += det_a;
        a_sum += ass_a;
    }
    (h_sum / 19.0, d_sum / 19.0, a_sum / 19.0)
}

/// Every metric of `result` against `truth`.
pub fn evaluate(truth: &[MotBox], result: &[MotBox]) -> TrackMetrics {
    let fr = frames(truth, result);
    let gt_ix = index_ids(truth.iter().map(|b| b.id));
    let hyp_ix = index_ids(result.iter().map(|b| b.id));
    let (misses, false_positives, id_switches) = clear_mot(&fr);
    let n_gt = truth.len();
    let mota = if n_gt == 0 { 0.0 } else { 1.0 - (misses + false_positives + id_switches) as f64 / n_gt as f64 };
    let tp = idtp(&fr, &gt_ix, &hyp_ix);
    let denom = (n_gt + result.len()) as f64;
    let idf1 = if denom > 0.0 { 2.0 * tp as f64 / denom } else { 0.0 };
    let (hota, det_a, ass_a) = hota(&fr, &gt_ix, &hyp_ix);
    TrackMetrics {
        mota,
        idf1,
        hota,
        det_a,
        ass_a,
        id_switches,
        misses,
        false_positives,
        truth_boxes: n_gt,
        result_boxes: result.len(),
        truth_ids: gt_ix.len(),
        result_ids: hyp_ix.len(),
        count_error: hyp_ix.len() as i64 - gt_ix.len() as i64,
    }
}
