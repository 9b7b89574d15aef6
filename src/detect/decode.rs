//! Decoding of the three YOLO output layouts into scored boxes in model-input pixels.
// Only the ONNX detector decodes and suppresses boxes.
#![cfg_attr(not(feature = "onnx"), allow(dead_code))]

use super::nms::ScoredBox;

/// The layout of a model's first output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    /// `[B, N, 5 + nc]`: cx, cy, w, h in input pixels, objectness, class scores; score = obj x cls.
    Yolov5,
    /// `[B, 4 + nc, N]`: cx, cy, w, h in input pixels, then class scores (no objectness).
    Yolov8,
    /// Raw YOLOX head `[B, N, 5 + nc]`: grid offsets and log sizes per anchor point of strides
    /// 8, 16, 32 (row-major per level), sigmoided objectness and class scores; score = obj x cls.
    Yolox,
}

impl Format {
    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Format::Yolov5 => "yolov5",
            Format::Yolov8 => "yolov8",
            Format::Yolox => "yolox",
        }
    }
}

/// YOLOX's strides, pixels of the input per grid cell.
pub const YOLOX_STRIDES: [u32; 3] = [8, 16, 32];

/// The number of anchor points of strides 8, 16, 32 for a `w` x `h` input (0 unless both are
/// multiples of 32).
pub fn grid_points(w: u32, h: u32) -> usize {
    if !w.is_multiple_of(32) || !h.is_multiple_of(32) {
        return 0;
    }
    YOLOX_STRIDES.iter().map(|s| ((w / s) * (h / s)) as usize).sum()
}

/// The expected-shape text for error messages.
pub fn expected_shapes(w: u32, h: u32) -> String {
    let g = grid_points(w, h);
    if g == 0 {
        return format!(
            "yolov5 [B, N, 5+nc], yolov8 [B, 4+nc, N], yolox [B, N, 5+nc] (input {w}x{h} is not a multiple of 32)"
        );
    }
    format!("yolov5 [B, {}, 5+nc], yolov8 [B, 4+nc, {g}] or yolox [B, {g}, 5+nc] at input {w}x{h}", 3 * g)
}

/// Picks the format where the output shape `[B, d1, d2]` leaves no doubt: `d1 = 3G` anchors is
/// YOLOv5, `d2 = G` points with `d1 < d2` is YOLOv8, `d1 = G` points is a raw YOLOX head, where G is
/// the number of stride 8/16/32 grid points of the input. Anything else needs an explicit format.
pub fn detect_format(d1: usize, d2: usize, w: u32, h: u32) -> Option<Format> {
    let g = grid_points(w, h);
    if g == 0 {
        return None;
    }
    if d1 == 3 * g && d2 >= 6 {
        Some(Format::Yolov5)
    } else if d2 == g && d1 >= 5 && d1 < d2 {
        Some(Format::Yolov8)
    } else if d1 == g && d2 >= 6 {
        Some(Format::Yolox)
    } else {
        None
    }
}

/// The two layouts an output `[B, d1, d2]` fits alike, where the shape cannot tell them apart: G rows
/// of 5 + nc values is a raw YOLOX head, or a YOLOv5-style export with one box per grid point
/// (`yolox_nano_v5fmt.onnx`). [`Detector`](super::Detector) decides on the first frame.
pub fn ambiguous_formats(d1: usize, d2: usize, w: u32, h: u32) -> Option<[Format; 2]> {
    let g = grid_points(w, h);
    (g > 0 && d1 == g && d2 >= 6).then_some([Format::Yolox, Format::Yolov5])
}

/// How plausible the boxes of one decoding are (see [`plausibility`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Plausibility {
    /// Rows whose score (objectness x best class) reaches the threshold.
    pub rows: usize,
    /// Of those, the boxes that are finite, inside the input (centre in it, edges at most 10% beyond),
    /// at least 2 px wide and high, smaller than 90% of the input, with a score in 0..1.
    pub plausible: usize,
}

impl Plausibility {
    /// At least one box, and 80% of them plausible.
    pub fn holds(&self) -> bool {
        self.rows > 0 && self.plausible * 5 >= self.rows * 4
    }
}

/// The score threshold of [`plausibility`]: low, so that a frame without the model's favourite
/// classes still gives rows to judge.
pub const PLAUSIBILITY_CONF: f32 = 0.05;

/// Judges the decoding of `data` (one image, `[d1, d2]` rows of 5 + nc values) as `format` on an
/// input of `w` x `h` px, by the rows scoring at least [`PLAUSIBILITY_CONF`].
pub fn plausibility(format: Format, data: &[f32], d1: usize, d2: usize, w: u32, h: u32) -> Plausibility {
    let p = DecodeParams { conf: PLAUSIBILITY_CONF, classes: None };
    let nc = d2.saturating_sub(5);
    let rows =
        data.chunks_exact(d2).filter(|r| r[4] >= p.conf && best_class(|c| r[5 + c], nc, r[4], &p).is_some()).count();
    let (fw, fh) = (w as f32, h as f32);
    let plausible = decode(format, data, d1, d2, w, h, &p)
        .iter()
        .filter(|b| {
            let (bw, bh) = (b.x2 - b.x1, b.y2 - b.y1);
            let (cx, cy) = ((b.x1 + b.x2) / 2.0, (b.y1 + b.y2) / 2.0);
            (0.0..=1.0).contains(&b.score)
                && bw >= 2.0
                && bh >= 2.0
                && (0.0..=fw).contains(&cx)
                && (0.0..=fh).contains(&cy)
                && b.x1 >= -0.1 * fw
                && b.y1 >= -0.1 * fh
                && b.x2 <= 1.1 * fw
                && b.y2 <= 1.1 * fh
                && bw * bh <= 0.9 * fw * fh
        })
        .count();
    Plausibility { rows, plausible }
}

/// The number of classes of an output `[B, d1, d2]` in `format`, or why the shape does not fit.
pub fn class_count(format: Format, d1: usize, d2: usize, w: u32, h: u32) -> Result<usize, String> {
    match format {
        Format::Yolov5 if d2 >= 6 => Ok(d2 - 5),
        Format::Yolov8 if d1 >= 5 && d1 < d2 => Ok(d1 - 4),
        Format::Yolox if d2 >= 6 && d1 == grid_points(w, h) => Ok(d2 - 5),
        Format::Yolov5 => Err("yolov5 needs [B, N, 5+nc] with nc >= 1".into()),
        Format::Yolov8 => Err("yolov8 needs [B, 4+nc, N] with nc >= 1 and 4+nc < N".into()),
        Format::Yolox => Err(format!(
            "yolox needs [B, {}, 5+nc] at input {w}x{h} (one row per stride 8/16/32 grid point)",
            grid_points(w, h)
        )),
    }
}

/// Decoding thresholds and the class filter.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DecodeParams<'a> {
    /// Minimum score (objectness x class, or class for YOLOv8), 0..1.
    pub conf: f32,
    /// Classes considered; `None` = all.
    pub classes: Option<&'a [usize]>,
}

/// The best allowed class of one row and its score, if any passes the threshold.
#[inline]
fn best_class(cls: impl Fn(usize) -> f32, nc: usize, obj: f32, p: &DecodeParams) -> Option<(usize, f32)> {
    let mut best: Option<(usize, f32)> = None;
    let mut consider = |c: usize| {
        let s = obj * cls(c);
        if s >= p.conf && best.is_none_or(|(_, bs)| s > bs) {
            best = Some((c, s));
        }
    };
    match p.classes {
        Some(list) => list.iter().copied().filter(|&c| c < nc).for_each(&mut consider),
        None => (0..nc).for_each(&mut consider),
    }
    best
}

fn from_centre(cx: f32, cy: f32, w: f32, h: f32, score: f32, class_id: usize) -> ScoredBox {
    ScoredBox { x1: cx - w / 2.0, y1: cy - h / 2.0, x2: cx + w / 2.0, y2: cy + h / 2.0, score, class_id }
}

/// Decodes the output of one image, `data` = `d1 * d2` values of layout `format` for an input of
/// `in_w` x `in_h` pixels, into boxes in input pixels (one per row: its best allowed class). Rows
/// with a non-finite coordinate or score (an infinite width would become a full-frame box once
/// clipped) are dropped.
pub(crate) fn decode(
    format: Format,
    data: &[f32],
    d1: usize,
    d2: usize,
    in_w: u32,
    in_h: u32,
    p: &DecodeParams,
) -> Vec<ScoredBox> {
    debug_assert_eq!(data.len(), d1 * d2);
    let mut out = Vec::new();
    match format {
        Format::Yolov5 => {
            let nc = d2 - 5;
            for row in data.chunks_exact(d2) {
                let obj = row[4];
                if obj < p.conf {
                    continue;
                }
                if let Some((c, s)) = best_class(|c| row[5 + c], nc, obj, p) {
                    out.push(from_centre(row[0], row[1], row[2], row[3], s, c));
                }
            }
        }
        Format::Yolov8 => {
            let (nc, n) = (d1 - 4, d2);
            for i in 0..n {
                if let Some((c, s)) = best_class(|c| data[(4 + c) * n + i], nc, 1.0, p) {
                    out.push(from_centre(data[i], data[n + i], data[2 * n + i], data[3 * n + i], s, c));
                }
            }
        }
        Format::Yolox => {
            let nc = d2 - 5;
            let mut rows = data.chunks_exact(d2);
            'strides: for s in YOLOX_STRIDES {
                let (gw, gh) = (in_w / s, in_h / s);
                let sf = s as f32;
                for gy in 0..gh {
                    for gx in 0..gw {
                        let Some(row) = rows.next() else { break 'strides };
                        let obj = row[4];
                        if obj < p.conf {
                            continue;
                        }
                        if let Some((c, sc)) = best_class(|c| row[5 + c], nc, obj, p) {
                            let cx = (row[0] + gx as f32) * sf;
                            let cy = (row[1] + gy as f32) * sf;
                            out.push(from_centre(cx, cy, row[2].exp() * sf, row[3].exp() * sf, sc, c));
                        }
                    }
                }
            }
        }
    }
    out.retain(|b| [b.x1, b.y1, b.x2, b.y2, b.score].iter().all(|v| v.is_finite()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: DecodeParams = DecodeParams { conf: 0.25, classes: None };

    #[test]
    fn grid_and_format_detection() {
        assert_eq!(grid_points(416, 416), 3549);
        assert_eq!(grid_points(640, 640), 8400);
        assert_eq!(grid_points(100, 64), 0);
        assert_eq!(detect_format(25200, 85, 640, 640), Some(Format::Yolov5));
        assert_eq!(detect_format(84, 8400, 640, 640), Some(Format::Yolov8));
        assert_eq!(detect_format(3549, 85, 416, 416), Some(Format::Yolox));
        assert_eq!(detect_format(1000, 85, 416, 416), None);
        assert_eq!(detect_format(85, 1000, 416, 416), None);
        assert_eq!(class_count(Format::Yolov5, 3549, 85, 416, 416), Ok(80));
        assert_eq!(class_count(Format::Yolov8, 5, 8400, 640, 640), Ok(1));
        assert!(class_count(Format::Yolox, 3548, 85, 416, 416).is_err());
        assert!(class_count(Format::Yolov8, 8400, 84, 640, 640).is_err());
        assert_eq!(ambiguous_formats(3549, 85, 416, 416), Some([Format::Yolox, Format::Yolov5]));
        assert_eq!(ambiguous_formats(3 * 3549, 85, 416, 416), None);
        assert_eq!(ambiguous_formats(84, 3549, 416, 416), None);
    }

    #[test]
    fn plausibility_tells_the_layouts_apart() {
        // 32x32 input: 21 rows, nc = 1. Row 5 holds a YOLOX box (offsets, log sizes); row 6 a
        // YOLOv5-style box (centre and size in input px).
        let (n, c) = (21, 6);
        let mut x = vec![0.0f32; n * c];
        x[5 * c..6 * c].copy_from_slice(&[0.5, 0.25, 0.0, (2.0f32).ln(), 0.9, 0.9]);
        let yolox = plausibility(Format::Yolox, &x, n, c, 32, 32);
        assert_eq!(yolox, Plausibility { rows: 1, plausible: 1 });
        // Read as YOLOv5 the same row is a box 0 px wide at the corner.
        assert!(!plausibility(Format::Yolov5, &x, n, c, 32, 32).holds());
        let mut v = vec![0.0f32; n * c];
        v[6 * c..7 * c].copy_from_slice(&[20.0, 12.0, 8.0, 10.0, 0.9, 0.9]);
        assert!(plausibility(Format::Yolov5, &v, n, c, 32, 32).holds());
        // Read as YOLOX, exp(8) * 8 px: wider than the input.
        assert!(!plausibility(Format::Yolox, &v, n, c, 32, 32).holds());
        // Scores above 1 are never plausible.
        v[6 * c + 4] = 5.0;
        assert!(!plausibility(Format::Yolov5, &v, n, c, 32, 32).holds());
        // No row above the threshold: no evidence either way.
        assert!(!plausibility(Format::Yolov5, &vec![0.0; n * c], n, c, 32, 32).holds());
    }

    #[test]
    fn yolov5_rows_score_obj_times_class() {
        // nc = 2; row 0 passes with class 1 (0.8*0.9), row 1 fails on objectness, row 2 on the product.
        let d = [
            100.0, 50.0, 20.0, 10.0, 0.8, 0.1, 0.9, //
            10.0, 10.0, 5.0, 5.0, 0.2, 1.0, 1.0, //
            10.0, 10.0, 5.0, 5.0, 0.5, 0.4, 0.3,
        ];
        let b = decode(Format::Yolov5, &d, 3, 7, 32, 32, &ALL);
        assert_eq!(b.len(), 1);
        assert_eq!((b[0].x1, b[0].y1, b[0].x2, b[0].y2, b[0].class_id), (90.0, 45.0, 110.0, 55.0, 1));
        assert!((b[0].score - 0.72).abs() < 1e-6);
        let only0 = DecodeParams { conf: 0.05, classes: Some(&[0]) };
        let b = decode(Format::Yolov5, &d, 3, 7, 32, 32, &only0);
        assert_eq!(b.iter().map(|b| b.class_id).collect::<Vec<_>>(), vec![0, 0, 0]);
    }

    #[test]
    fn rows_of_infinite_or_nan_size_are_dropped() {
        // Three YOLOv5 rows: one good, one of infinite width, one with a NaN centre.
        let rows = [
            [50.0, 40.0, 10.0, 12.0, 0.9, 1.0],
            [50.0, 40.0, f32::INFINITY, 12.0, 0.9, 1.0],
            [f32::NAN, 40.0, 10.0, 12.0, 0.9, 1.0],
        ];
        let data: Vec<f32> = rows.iter().flatten().copied().collect();
        let b = decode(Format::Yolov5, &data, 3, 6, 640, 640, &ALL);
        assert_eq!(b.len(), 1, "{b:?}");
        assert_eq!((b[0].x1, b[0].x2), (45.0, 55.0));
    }

    #[test]
    fn yolov8_is_channels_first() {
        // nc = 1, N = 2: column 1 passes.
        let d = [10.0, 20.0, 11.0, 21.0, 4.0, 6.0, 2.0, 8.0, 0.1, 0.6];
        let b = decode(Format::Yolov8, &d, 5, 2, 32, 32, &ALL);
        assert_eq!(b.len(), 1);
        assert_eq!((b[0].x1, b[0].y1, b[0].x2, b[0].y2), (17.0, 17.0, 23.0, 25.0));
        assert!((b[0].score - 0.6).abs() < 1e-6);
    }

    #[test]
    fn yolox_uses_grid_offsets_and_strides() {
        // 32x32 input: 16 + 4 + 1 = 21 points, nc = 1. Light up point 5 (stride 8, gx 1, gy 1)
        // and the last (stride 32, gx 0, gy 0).
        let (n, c) = (21, 6);
        let mut d = vec![0.0f32; n * c];
        d[5 * c..6 * c].copy_from_slice(&[0.5, 0.25, 0.0, (2.0f32).ln(), 0.9, 0.9]);
        d[20 * c..21 * c].copy_from_slice(&[0.5, 0.5, 0.0, 0.0, 0.6, 0.5]);
        let b = decode(Format::Yolox, &d, n, c, 32, 32, &ALL);
        assert_eq!(b.len(), 2);
        // cx = 1.5*8 = 12, cy = 1.25*8 = 10, w = 8, h = 16.
        let close = |a: f32, e: f32| (a - e).abs() < 1e-4;
        assert!(close(b[0].x1, 8.0) && close(b[0].y1, 2.0) && close(b[0].x2, 16.0) && close(b[0].y2, 18.0));
        assert!(close(b[1].x1, 0.0) && close(b[1].x2, 32.0) && close(b[1].score, 0.3));
    }
}
