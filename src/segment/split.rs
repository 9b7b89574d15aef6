//! Splitting of a mask that holds several round objects, shared by the colour proposals (touching
//! fruit in the frame) and the segmentation's isolation (the fruit of a box): the chamfer distance
//! transform (cut at depth edges), its maxima as markers by the h-maxima criterion, and a
//! marker-controlled watershed.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// A mask with a margin of background round it, placed at (x0, y0) in a larger plane (the frame
/// for the detector, the crop for the segmentation).
pub(crate) struct Local {
    /// Left column in the plane, px.
    pub x0: usize,
    /// Top row in the plane, px.
    pub y0: usize,
    /// Width, px.
    pub w: usize,
    /// Height, px.
    pub h: usize,
    /// Row-major, true = in.
    pub mask: Vec<bool>,
}

impl Local {
    /// Whether local pixel (x, y) is in the mask (false outside the window).
    pub fn on(&self, x: i64, y: i64) -> bool {
        x >= 0
            && y >= 0
            && (x as usize) < self.w
            && (y as usize) < self.h
            && self.mask[y as usize * self.w + x as usize]
    }
}

/// A component: its pixel indices into the frame and its bounds.
pub(crate) struct Comp {
    /// Row-major pixel indices.
    pub px: Vec<usize>,
    /// Inclusive bounds.
    pub x0: usize,
    /// Top row.
    pub y0: usize,
    /// Right column (inclusive).
    pub x1: usize,
    /// Bottom row (inclusive).
    pub y1: usize,
}

/// 8-connected components of `on` pixels.
pub(crate) fn components(w: usize, h: usize, on: &[bool]) -> Vec<Comp> {
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !on[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut c = Comp { px: Vec::new(), x0: usize::MAX, y0: usize::MAX, x1: 0, y1: 0 };
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            c.px.push(i);
            (c.x0, c.y0, c.x1, c.y1) = (c.x0.min(x), c.y0.min(y), c.x1.max(x), c.y1.max(y));
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let j = ny * w + nx;
                    if on[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        out.push(c);
    }
    out
}

/// Whether two depths (mm) lie on two sides of a depth edge: apart by over 1.5% of the nearer, at least
/// 10 mm.
pub(crate) fn depth_jump(a: f32, b: f32) -> bool {
    (a - b).abs() > (0.015 * a.min(b)).max(10.0)
}

/// Chamfer (3-4) distance to the nearest pixel outside the local mask, px; with depth, pixels on a
/// depth edge (a jump to a neighbour of over 1.5% of the depth, at least 10 mm) count as outside, so
/// that fruit at different depths part. Only firm depths count: two of their 4-neighbours within
/// that of them (a flying pixel or a speck of noise cuts nothing).
pub(crate) fn distance_transform(loc: &Local, depth: Option<&[f32]>, fw: usize) -> Vec<f32> {
    let (w, h) = (loc.w, loc.h);
    let big = u32::MAX / 4;
    let mut d: Vec<u32> = loc.mask.iter().map(|&m| if m { big } else { 0 }).collect();
    if let Some(z) = depth {
        let fh = z.len() / fw;
        // The window's depths with a border of NaN, so that neighbours need no bounds checks.
        let pw = w + 2;
        let mut zl = vec![f32::NAN; pw * (h + 2)];
        for y in 0..h {
            let gy = loc.y0 + y;
            for x in 0..w {
                let gx = loc.x0 + x;
                if gx < fw && gy < fh {
                    zl[(y + 1) * pw + x + 1] = z[gy * fw + gx];
                }
            }
        }
        let jump = depth_jump;
        let n4 = [1, pw, pw.wrapping_neg(), 1usize.wrapping_neg()];
        let at = |j: usize, o: usize| zl[j.wrapping_add(o)];
        // A depth that two of its neighbours agree with: a flying pixel or a speck of noise is none.
        let firm: Vec<bool> = (0..w * h)
            .map(|i| {
                let j = (i / w + 1) * pw + i % w + 1;
                let a = zl[j];
                loc.mask[i]
                    && a.is_finite()
                    && n4.iter().filter(|&&o| at(j, o).is_finite() && !jump(a, at(j, o))).count() >= 2
            })
            .collect();
        // The same neighbours in the window's own indexing (the border is never firm).
        let firm_at = |i: usize, k: usize| {
            let (x, y) = (i % w, i / w);
            match k {
                0 => x + 1 < w && firm[i + 1],
                1 => y + 1 < h && firm[i + w],
                2 => y > 0 && firm[i - w],
                _ => x > 0 && firm[i - 1],
            }
        };
        for i in 0..w * h {
            let j = (i / w + 1) * pw + i % w + 1;
            if firm[i] && (0..4).any(|k| firm_at(i, k) && jump(zl[j], at(j, n4[k]))) {
                d[i] = 0;
            }
        }
    }
    chamfer(&mut d, w, h);
    d.iter().map(|&v| v as f32 / 3.0).collect()
}

/// Two-pass 3-4 chamfer distance in place (0 = outside).
pub(crate) fn chamfer(d: &mut [u32], w: usize, h: usize) {
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if d[i] == 0 {
                continue;
            }
            let mut v = d[i];
            if x > 0 {
                v = v.min(d[i - 1] + 3);
            }
            if y > 0 {
                v = v.min(d[i - w] + 3);
                if x > 0 {
                    v = v.min(d[i - w - 1] + 4);
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1] + 4);
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            if d[i] == 0 {
                continue;
            }
            let mut v = d[i];
            if x + 1 < w {
                v = v.min(d[i + 1] + 3);
            }
            if y + 1 < h {
                v = v.min(d[i + w] + 3);
                if x + 1 < w {
                    v = v.min(d[i + w + 1] + 4);
                }
                if x > 0 {
                    v = v.min(d[i + w - 1] + 4);
                }
            }
            d[i] = v;
        }
    }
}

/// A marker: the centre (local px) and radius of a maximal inscribed disc.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Marker {
    /// Centre column, local px.
    pub x: f32,
    /// Centre row, local px.
    pub y: f32,
    /// Radius, px.
    pub r: f32,
}

/// The markers: maxima of the distance transform, largest first, each kept if every larger kept one
/// lies at least 0.75 of its radius away with a neck between them (the transform dips below the
/// smaller radius by h = max(1, 0.2 r) on the segment joining them: the h-maxima criterion on the
/// straight path). A part far larger than a fruit at its depth (`expected` radii) is split without
/// the neck.
pub(crate) fn markers(dt: &[f32], w: usize, h: usize, expected: Option<(f32, f32)>) -> Vec<Marker> {
    let mut peaks: Vec<Marker> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let v = dt[y * w + x];
            if v < 1.0 {
                continue;
            }
            let is_max = (y.saturating_sub(1)..=(y + 1).min(h - 1))
                .all(|ny| (x.saturating_sub(1)..=(x + 1).min(w - 1)).all(|nx| dt[ny * w + nx] <= v));
            if is_max {
                peaks.push(Marker { x: x as f32, y: y as f32, r: v });
            }
        }
    }
    peaks.sort_by(|a, b| b.r.total_cmp(&a.r));
    let mut kept: Vec<Marker> = Vec::new();
    for p in peaks {
        let Some(top) = kept.first() else {
            kept.push(p);
            continue;
        };
        if p.r < (0.3 * top.r).max(1.5) {
            break;
        }
        let too_big = expected.is_some_and(|(_, hi)| top.r > 1.4 * hi && p.r > 0.5 * hi);
        let separate = kept.iter().all(|q| {
            let dist = ((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt();
            dist >= 0.75 * q.r.max(p.r) && (too_big && dist >= q.r || neck(dt, w, &p, q) < p.r - (0.2 * p.r).max(1.0))
        });
        if separate {
            kept.push(p);
        }
    }
    kept
}

/// The least distance-transform value on the segment from `a` to `b`.
fn neck(dt: &[f32], w: usize, a: &Marker, b: &Marker) -> f32 {
    let n = ((a.x - b.x).abs().max((a.y - b.y).abs()).ceil() as usize).max(1);
    (0..=n)
        .map(|k| {
            let t = k as f32 / n as f32;
            let (x, y) = (a.x + t * (b.x - a.x), a.y + t * (b.y - a.y));
            dt[y.round() as usize * w + x.round() as usize]
        })
        .fold(f32::MAX, f32::min)
}

/// Marker-controlled watershed of the negated distance transform over the local mask: labels 1..=n
/// (0 = outside). Pixels are flooded from the markers in order of decreasing distance.
pub(crate) fn watershed(dt: &[f32], loc: &Local, markers: &[Marker]) -> Vec<u32> {
    let (w, h) = (loc.w, loc.h);
    let mut lab = vec![0u32; w * h];
    if markers.len() == 1 {
        loc.mask.iter().zip(lab.iter_mut()).for_each(|(&m, l)| *l = m as u32);
        return lab;
    }
    let key = |i: usize| (dt[i] * 16.0) as u32;
    let mut heap = BinaryHeap::new();
    for (k, mk) in markers.iter().enumerate() {
        let i = mk.y as usize * w + mk.x as usize;
        lab[i] = k as u32 + 1;
        heap.push((key(i), Reverse(i)));
    }
    while let Some((_, Reverse(i))) = heap.pop() {
        let (x, y) = (i % w, i / w);
        for j in
            [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)]
                .into_iter()
                .flatten()
        {
            if loc.mask[j] && lab[j] == 0 {
                lab[j] = lab[i];
                heap.push((key(j), Reverse(j)));
            }
        }
    }
    lab
}
