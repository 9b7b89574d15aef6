//! Greedy non-maximum suppression, class-aware or not.
// Only the ONNX detector decodes and suppresses boxes.
#![cfg_attr(not(feature = "onnx"), allow(dead_code))]

/// NMS's working form of a box: corners in pixels (`x1 <= x2`, `y1 <= y2`) as the decoders give
/// them, a score and a class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ScoredBox {
    /// Left edge, pixels.
    pub x1: f32,
    /// Top edge, pixels.
    pub y1: f32,
    /// Right edge, pixels.
    pub x2: f32,
    /// Bottom edge, pixels.
    pub y2: f32,
    /// Confidence, 0..1.
    pub score: f32,
    /// Class index of the model.
    pub class_id: usize,
}

/// Intersection over union of two boxes ([`crate::rect::iou`] of their corners).
pub(crate) fn iou(a: &ScoredBox, b: &ScoredBox) -> f32 {
    crate::rect::iou([a.x1, a.y1, a.x2, a.y2], [b.x1, b.y1, b.x2, b.y2])
}

/// Keeps the highest-scoring boxes, dropping any box whose IoU with a kept box of the same class
/// (any class when `class_aware` is false) is above `iou_threshold`; at most `max_keep` boxes.
/// Returns indices into `boxes` by descending score; equal scores keep the input order.
pub(crate) fn nms(boxes: &[ScoredBox], iou_threshold: f32, max_keep: usize, class_aware: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    // Stable sort: ties keep the earlier box, so the result never depends on the sort algorithm.
    order.sort_by(|&a, &b| boxes[b].score.total_cmp(&boxes[a].score));
    let mut keep: Vec<usize> = Vec::new();
    for &i in &order {
        if keep.len() >= max_keep {
            break;
        }
        let b = &boxes[i];
        let suppressed = keep.iter().any(|&k| {
            let kb = &boxes[k];
            (!class_aware || kb.class_id == b.class_id) && iou(kb, b) > iou_threshold
        });
        if !suppressed {
            keep.push(i);
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x1: f32, y1: f32, x2: f32, y2: f32, score: f32, class_id: usize) -> ScoredBox {
        ScoredBox { x1, y1, x2, y2, score, class_id }
    }

    #[test]
    fn iou_of_known_boxes() {
        let a = b(0.0, 0.0, 10.0, 10.0, 1.0, 0);
        assert_eq!(iou(&a, &a), 1.0);
        assert!((iou(&a, &b(5.0, 0.0, 15.0, 10.0, 1.0, 0)) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(iou(&a, &b(10.0, 0.0, 20.0, 10.0, 1.0, 0)), 0.0); // touching
        assert_eq!(iou(&b(1.0, 1.0, 1.0, 1.0, 1.0, 0), &b(1.0, 1.0, 1.0, 1.0, 1.0, 0)), 0.0); // empty
    }

    #[test]
    fn identical_boxes_keep_the_best() {
        let v = vec![b(0.0, 0.0, 10.0, 10.0, 0.5, 0), b(0.0, 0.0, 10.0, 10.0, 0.9, 0)];
        assert_eq!(nms(&v, 0.45, 300, true), vec![1]);
    }

    #[test]
    fn ties_keep_input_order() {
        let v = vec![b(0.0, 0.0, 10.0, 10.0, 0.7, 0), b(1.0, 0.0, 11.0, 10.0, 0.7, 0), b(0.0, 0.0, 10.0, 10.0, 0.7, 0)];
        assert_eq!(nms(&v, 0.45, 300, true), vec![0]);
    }

    #[test]
    fn class_aware_keeps_other_classes() {
        let v = vec![b(0.0, 0.0, 10.0, 10.0, 0.9, 0), b(0.0, 0.0, 10.0, 10.0, 0.8, 1)];
        assert_eq!(nms(&v, 0.45, 300, true), vec![0, 1]);
        assert_eq!(nms(&v, 0.45, 300, false), vec![0]);
    }

    #[test]
    fn threshold_is_strict_and_max_applies() {
        // IoU exactly 1/3: kept at threshold 1/3, dropped below it.
        let v = vec![b(0.0, 0.0, 10.0, 10.0, 0.9, 0), b(5.0, 0.0, 15.0, 10.0, 0.8, 0)];
        let t = iou(&v[0], &v[1]);
        assert_eq!(nms(&v, t, 300, true), vec![0, 1]);
        assert_eq!(nms(&v, t - 1e-6, 300, true), vec![0]);
        assert_eq!(nms(&v, 0.9, 1, true), vec![0]);
        assert!(nms(&[], 0.45, 300, true).is_empty());
    }

    #[test]
    fn suppression_is_not_transitive() {
        // C overlaps B (suppressed by A) but not A: C survives.
        let v = vec![b(0.0, 0.0, 10.0, 10.0, 0.9, 0), b(4.0, 0.0, 14.0, 10.0, 0.8, 0), b(8.0, 0.0, 18.0, 10.0, 0.7, 0)];
        assert_eq!(nms(&v, 0.4, 300, true), vec![0, 2]);
    }
}
