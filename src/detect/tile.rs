//! Tiling for large photos where fruit are small: the frame is cut into overlapping tiles, each
//! tile is letterboxed on its own, and boxes of all tiles are merged by NMS across tiles.

use super::nms::nms;
use super::{Detection, Detector, Timings};
use crate::error::{Error, Result};
use image::RgbImage;

/// How a frame is cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TileOptions {
    /// Tiles per side (N x N tiles); 1 = the whole frame.
    pub tiles: u32,
    /// Overlap between neighbouring tiles, as a fraction of the tile size (0..0.5).
    pub overlap: f32,
    /// Also run the whole frame, so that fruit larger than a tile are found whole.
    pub include_full: bool,
}

impl Default for TileOptions {
    fn default() -> Self {
        TileOptions { tiles: 2, overlap: 0.2, include_full: true }
    }
}

/// The tile rectangles `(x, y, w, h)` in pixels covering a `w` x `h` frame.
pub fn tile_rects(w: u32, h: u32, opts: &TileOptions) -> Vec<(u32, u32, u32, u32)> {
    let n = opts.tiles.max(1);
    let span = |len: u32| -> Vec<(u32, u32)> {
        if n == 1 {
            return vec![(0, len)];
        }
        // Tile size t with n tiles overlapping by `overlap * t`: len = t * (n - (n-1) * overlap).
        let t = (len as f32 / (n as f32 - (n - 1) as f32 * opts.overlap)).ceil().min(len as f32) as u32;
        let t = t.max(1);
        (0..n).map(|i| (((len - t) as u64 * i as u64 / (n - 1) as u64) as u32, t)).collect()
    };
    let (xs, ys) = (span(w), span(h));
    let mut v = Vec::with_capacity(xs.len() * ys.len());
    for &(y, th) in &ys {
        for &(x, tw) in &xs {
            v.push((x, y, tw, th));
        }
    }
    v
}

/// Detects over tiles of `img` (and the whole frame when asked), then NMS across tiles with the
/// detector's IoU threshold; boxes in pixels of `img`. Returns the summed timings too.
pub fn detect_tiled<'f>(
    det: &mut Detector,
    img: impl Into<crate::RgbRef<'f>>,
    opts: &TileOptions,
    iou: f32,
    max_det: usize,
) -> Result<(Vec<Detection>, Timings)> {
    let img = img.into();
    if !(0.0..0.5).contains(&opts.overlap) {
        return Err(Error::invalid(format!("tile overlap {} must lie in 0..0.5", opts.overlap)));
    }
    let mut rects = tile_rects(img.width(), img.height(), opts);
    if opts.include_full && rects.len() > 1 {
        rects.push((0, 0, img.width(), img.height()));
    }
    let crops: Vec<RgbImage> = rects
        .iter()
        .map(|&(x, y, w, h)| crate::segment::crop_rgb(img, &crate::rect::CropRect { x, y, w, h }))
        .collect();
    let refs: Vec<&RgbImage> = crops.iter().collect();
    let per_tile = det.detect_batch(&refs)?;
    let mut all: Vec<Detection> = Vec::new();
    for (dets, &(x, y, _, _)) in per_tile.into_iter().zip(&rects) {
        all.extend(dets.into_iter().map(|mut d| {
            d.bbox.x += x as f32;
            d.bbox.y += y as f32;
            d
        }));
    }
    let boxes: Vec<_> = all.iter().map(Detection::scored_box).collect();
    let keep = nms(&boxes, iou, max_det, true);
    Ok((keep.into_iter().map(|k| all[k].clone()).collect(), det.last_timings()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_cover_the_frame_with_overlap() {
        for &(w, h, n) in &[(4032u32, 3024u32, 3u32), (37, 23, 2), (1, 1, 4), (1000, 500, 1)] {
            let o = TileOptions { tiles: n, overlap: 0.2, include_full: false };
            let r = tile_rects(w, h, &o);
            assert_eq!(r.len(), (n * n) as usize);
            let mut cover = vec![false; (w * h) as usize];
            for &(x, y, tw, th) in &r {
                assert!(x + tw <= w && y + th <= h);
                for yy in y..y + th {
                    for xx in x..x + tw {
                        cover[(yy * w + xx) as usize] = true;
                    }
                }
            }
            assert!(cover.iter().all(|&c| c), "{w}x{h} n={n}");
            if n > 1 && w > 100 {
                let (x0, _, t, _) = r[0];
                let (x1, _, _, _) = r[1];
                assert!(x0 + t > x1 + t / 10, "neighbours overlap");
            }
        }
    }
}
