//! The crate's two rectangles and every conversion between them: [`PixelBox`], a box in frame pixels
//! with sub-pixel edges (detector output, labels, the box Algorithm 1 reads Q0 from), and
//! [`CropRect`], a rectangle of whole pixels inside a frame (the crop every mask and map covers).
//!
//! Coordinates are pixel edges: column `i` spans `[i, i + 1)`, so a box `x = 2, w = 3` covers
//! columns 2, 3 and 4.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// A box in frame pixels: top-left corner and size (it may reach outside the frame).
///
/// ```
/// use citrus_loc::rect::PixelBox;
/// let a = PixelBox { x: 0.0, y: 0.0, w: 10.0, h: 10.0 };
/// let b = PixelBox::from_edges(5.0, 0.0, 15.0, 10.0);
/// assert_eq!(b.w, 10.0);
/// assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-6);
/// assert_eq!(a.centre_pixel(), (5, 5));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PixelBox {
    /// Left edge, px.
    pub x: f32,
    /// Top edge, px.
    pub y: f32,
    /// Width, px.
    pub w: f32,
    /// Height, px.
    pub h: f32,
}

impl PixelBox {
    /// The box between the edges `x0..x1` and `y0..y1`, px.
    pub fn from_edges(x0: f32, y0: f32, x1: f32, y1: f32) -> Self {
        PixelBox { x: x0, y: y0, w: x1 - x0, h: y1 - y0 }
    }

    /// `[left, top, right, bottom]` edges, px (right = `x + w` in f32, then widened).
    pub fn edges(&self) -> [f64; 4] {
        [self.x as f64, self.y as f64, (self.x + self.w) as f64, (self.y + self.h) as f64]
    }

    /// `[left, top, right, bottom]` edges in f32, px.
    pub fn corners(&self) -> [f32; 4] {
        [self.x, self.y, self.x + self.w, self.y + self.h]
    }

    /// Area in px² (0 for a box of negative size).
    pub fn area(&self) -> f32 {
        self.w.max(0.0) * self.h.max(0.0)
    }

    /// Whether every value is finite and the size positive.
    pub fn is_valid(&self) -> bool {
        [self.x, self.y, self.w, self.h].iter().all(|v| v.is_finite()) && self.w > 0.0 && self.h > 0.0
    }

    /// The pixel (column, row) that contains the box centre, unclamped.
    pub fn centre_pixel(&self) -> (i64, i64) {
        let [x0, y0, x1, y1] = self.edges();
        (((x0 + x1) * 0.5).floor() as i64, ((y0 + y1) * 0.5).floor() as i64)
    }

    /// Intersection over union with `other` (see [`iou`]).
    pub fn iou(&self, other: &PixelBox) -> f32 {
        iou(self.corners(), other.corners())
    }
}

/// Intersection over union of two boxes given as `[left, top, right, bottom]`; 0 when the union is
/// empty. The one IoU of the crate: NMS, detection and localization evaluation all call it.
///
/// ```
/// assert_eq!(citrus_loc::rect::iou([0.0f64, 0.0, 2.0, 2.0], [1.0, 0.0, 3.0, 2.0]), 1.0 / 3.0);
/// assert_eq!(citrus_loc::rect::iou([0.0f32, 0.0, 1.0, 1.0], [5.0, 5.0, 6.0, 6.0]), 0.0);
/// ```
pub fn iou<T: num_traits::Float>(a: [T; 4], b: [T; 4]) -> T {
    let zero = T::zero();
    let area = |r: [T; 4]| (r[2] - r[0]).max(zero) * (r[3] - r[1]).max(zero);
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(zero);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(zero);
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    if union > zero { inter / union } else { zero }
}

/// A rectangle of whole pixels inside a frame: columns `x..x + w`, rows `y..y + h`.
///
/// ```
/// use citrus_loc::rect::{CropRect, PixelBox};
/// // A 10% margin around the box, clipped to a 100x50 frame.
/// let c = CropRect::around(&PixelBox { x: -5.0, y: 10.0, w: 20.0, h: 10.0 }, 0.1, 100, 50, 0).unwrap();
/// assert_eq!(c, CropRect { x: 0, y: 9, w: 17, h: 12 });
/// assert!(c.contains(16, 20) && !c.contains(17, 20));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CropRect {
    /// First column, px.
    pub x: u32,
    /// First row, px.
    pub y: u32,
    /// Width, px.
    pub w: u32,
    /// Height, px.
    pub h: u32,
}

impl CropRect {
    /// The crop around box `b` grown by `margin` (a fraction of its size) on each side, clipped to a
    /// `fw` x `fh` frame. Errors ([`Error::BadBox`], naming `index`) for a box of zero or
    /// non-finite size, a negative margin, or a box wholly outside the frame.
    pub fn around(b: &PixelBox, margin: f32, fw: u32, fh: u32, index: usize) -> Result<CropRect> {
        if fw == 0 || fh == 0 {
            return Err(Error::BadBox { index, reason: "lies in a frame of zero size".into() });
        }
        if !b.is_valid() || !margin.is_finite() || margin < 0.0 {
            return Err(Error::BadBox {
                index,
                reason: format!(
                    "(x {}, y {}, w {}, h {}): size must be positive and finite, margin {margin} non-negative",
                    b.x, b.y, b.w, b.h
                ),
            });
        }
        let (mx, my) = (b.w * margin, b.h * margin);
        let x0 = (b.x - mx).floor().max(0.0);
        let y0 = (b.y - my).floor().max(0.0);
        let x1 = (b.x + b.w + mx).ceil().min(fw as f32);
        let y1 = (b.y + b.h + my).ceil().min(fh as f32);
        if x1 <= x0 || y1 <= y0 || b.x >= fw as f32 || b.y >= fh as f32 || b.x + b.w <= 0.0 || b.y + b.h <= 0.0 {
            return Err(Error::BadBox {
                index,
                reason: format!("(x {}, y {}, w {}, h {}) lies wholly outside the {fw}x{fh} frame", b.x, b.y, b.w, b.h),
            });
        }
        Ok(CropRect { x: x0 as u32, y: y0 as u32, w: (x1 - x0) as u32, h: (y1 - y0) as u32 })
    }

    /// Whether frame pixel (column `u`, row `v`) lies in the crop.
    pub fn contains(&self, u: u32, v: u32) -> bool {
        u >= self.x && v >= self.y && u - self.x < self.w && v - self.y < self.h
    }

    /// Pixels in the crop.
    pub fn area(&self) -> usize {
        self.w as usize * self.h as usize
    }

    /// The crop as a box with the same edges.
    pub fn to_box(&self) -> PixelBox {
        PixelBox { x: self.x as f32, y: self.y as f32, w: self.w as f32, h: self.h as f32 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_are_clipped_and_checked() {
        let b = PixelBox { x: -5.0, y: 10.0, w: 20.0, h: 10.0 };
        assert_eq!(CropRect::around(&b, 0.1, 100, 50, 0).unwrap(), CropRect { x: 0, y: 9, w: 17, h: 12 });
        let out = PixelBox { x: 200.0, y: 10.0, w: 20.0, h: 10.0 };
        assert!(matches!(CropRect::around(&out, 0.1, 100, 50, 3), Err(Error::BadBox { index: 3, .. })));
        let zero = PixelBox { x: 2.0, y: 2.0, w: 0.0, h: 10.0 };
        assert!(CropRect::around(&zero, 0.1, 100, 50, 0).is_err());
        let nan = PixelBox { x: f32::NAN, ..zero };
        assert!(CropRect::around(&nan, 0.1, 100, 50, 0).is_err());
        assert!(CropRect::around(&b, -0.1, 100, 50, 0).is_err());
    }

    #[test]
    fn iou_is_symmetric_and_bounded() {
        let a = [0.0f32, 0.0, 4.0, 4.0];
        for b in [[1.0f32, 1.0, 3.0, 3.0], [2.0, 2.0, 6.0, 6.0], [4.0, 0.0, 8.0, 4.0], [0.0, 0.0, 4.0, 4.0]] {
            let v = iou(a, b);
            assert_eq!(v, iou(b, a));
            assert!((0.0..=1.0).contains(&v));
        }
        assert_eq!(iou(a, a), 1.0);
        assert_eq!(iou([0.0f32; 4], [0.0; 4]), 0.0);
    }
}
