//! The colour proposals' analysis of the fruit-colour mask: components, a finer threshold inside a
//! component that is not fruit-shaped (fruit on a fruit-coloured ground), hole filling (highlights),
//! splitting of touching and overlapping fruit (the distance transform's maxima with a neck between
//! them, the h-maxima criterion, then a marker-controlled watershed; depth edges cut the distance
//! transform), a circle fitted to each part's outer arc (a fruit hidden by another, or cut by a leaf,
//! gets its whole box),
//! the size prior at the part's depth, and a score in 0..1.
//!
//! Everything runs on the shrunk frame; boxes are inclusive work-pixel bounds.

use crate::segment::arcs::{self, coverage, fit_circle};
use crate::segment::convex_hull::{hull_chain, hull_row, row_extremes};
use crate::segment::otsu::otsu_threshold;
use crate::segment::split::{Comp, Local, Marker, components, distance_transform, markers, watershed};
use image::GrayImage;

/// What the analysis needs besides the chroma map: the shrunk frame's depth and focal length.
pub(crate) struct Frame<'a> {
    /// Chroma map (Cr - Cb, non-fruit hues zeroed), work size.
    pub m: &'a GrayImage,
    /// Depth, mm, work size, NaN = missing.
    pub depth: Option<&'a [f32]>,
    /// Focal length in work pixels (with depth: the size prior).
    pub focal_px: Option<f32>,
    /// Smallest part, px.
    pub min_area: usize,
    /// Largest part, px.
    pub max_area: usize,
    /// Largest box aspect.
    pub max_aspect: f32,
    /// Smallest share of its box a part covers.
    pub min_fill: f32,
    /// Parts scoring less are dropped (by the caller; here it weighs two readings of a component).
    pub min_score: f32,
    /// The frame's threshold of the map (set by [`propose`]; the caller passes 0).
    pub base: u8,
}

/// A proposed fruit in work pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Part {
    /// Inclusive bounds x0, y0, x1, y1, work px (a fitted circle may reach past the frame: clip later).
    pub bounds: [f32; 4],
    /// Score, 0..1.
    pub score: f32,
}

impl Part {
    /// Area of the box, work px².
    fn area(&self) -> f32 {
        (self.bounds[2] - self.bounds[0] + 1.0) * (self.bounds[3] - self.bounds[1] + 1.0)
    }
}

/// The proposals of the frame that pass `min_score`: Otsu's threshold of the chroma map, each
/// component analysed, and the parts of all components pooled ([`pool`]).
pub(crate) fn propose(f: &Frame) -> Vec<Part> {
    let (w, h) = (f.m.width() as usize, f.m.height() as usize);
    let m = f.m.as_raw();
    let mut hist = [0u32; 256];
    for &v in m {
        hist[v as usize] += 1;
    }
    // Otsu over the whole frame; at least 8 so that a frame without fruit colour gives nothing.
    let t = otsu_threshold(&hist).max(8);
    let f = &Frame { base: t, ..*f };
    let on = hysteresis(w, h, m, t);
    let mut out = Vec::new();
    for c in components(w, h, &on) {
        analyse(f, &c, t, 0, &mut out);
    }
    // Across components too: a piece of a fruit that a leaf cut off is no fruit of its own.
    out.retain(|p| p.score >= f.min_score);
    pool(out, Vec::new())
}

/// Least mean score of a component's parts, split at its own level, for that reading to win over
/// a finer threshold ([`analyse`]).
const WHOLE_SCORE: f32 = 0.6;

/// The chroma map's value of near-white, warm pixels (a highlight on the peel), see [`GLARE_STEPS`].
pub(crate) const GLARE: u8 = 1;
/// How far (px) the mask grows into glare from fruit colour.
const GLARE_STEPS: u8 = 12;

/// Pixels above `t`, grown into their neighbours above `t / 2` (shadowed peel, the darker limb) and
/// up to [`GLARE_STEPS`] into glare.
fn hysteresis(w: usize, h: usize, m: &[u8], t: u8) -> Vec<bool> {
    let low = (t / 2).max(GLARE + 1);
    let mut on: Vec<bool> = m.iter().map(|&v| v > t).collect();
    // Per pixel reached: glare steps taken (0 outside glare).
    let mut steps = vec![0u8; w * h];
    let mut stack: Vec<usize> = (0..w * h).filter(|&i| on[i]).collect();
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
            for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                let j = ny * w + nx;
                if on[j] {
                    continue;
                }
                if m[j] > low {
                    on[j] = true;
                    stack.push(j);
                } else if m[j] == GLARE && steps[i] < GLARE_STEPS {
                    on[j] = true;
                    steps[j] = steps[i] + 1;
                    stack.push(j);
                }
            }
        }
    }
    on
}

/// A component's local mask (its bounds, one pixel of margin), holes filled.
fn local_mask(fw: usize, c: &Comp) -> Local {
    let (x0, y0) = (c.x0.saturating_sub(1), c.y0.saturating_sub(1));
    let (w, h) = (c.x1 + 2 - x0, c.y1 + 2 - y0);
    let mut mask = vec![false; w * h];
    for &i in &c.px {
        mask[(i / fw - y0) * w + (i % fw - x0)] = true;
    }
    // Holes: background not reached from the margin (a highlight, a stem).
    let mut outside = vec![false; w * h];
    let mut stack: Vec<usize> =
        (0..w * h).filter(|&i| i % w == 0 || i / w == 0 || i % w == w - 1 || i / w == h - 1).collect();
    stack.retain(|&i| !mask[i]);
    for &i in &stack {
        outside[i] = true;
    }
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        for j in
            [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)]
                .into_iter()
                .flatten()
        {
            if !mask[j] && !outside[j] {
                outside[j] = true;
                stack.push(j);
            }
        }
    }
    mask.iter_mut().zip(&outside).for_each(|(m, o)| *m = !o);
    Local { x0, y0, w, h, mask }
}

/// Area of the convex hull of `mask` (w wide), px, by the row extremes.
fn hull_area(mask: &[bool], w: usize, h: usize) -> usize {
    let img =
        GrayImage::from_fn(w as u32, h as u32, |x, y| image::Luma([mask[y as usize * w + x as usize] as u8 * 255]));
    let v = hull_chain(&row_extremes(&img));
    if v.is_empty() {
        return 0;
    }
    (0..h as i32)
        .map(|y| {
            let (a, b) = hull_row(&v, y, w as u32);
            (b - a + 1).max(0) as usize
        })
        .sum()
}

/// Analyses component `c` found at threshold `level`: a finer threshold if it is not fruit-shaped,
/// else its parts (split where it holds several fruit) into `out`.
fn analyse(f: &Frame, c: &Comp, level: u8, depth: u32, out: &mut Vec<Part>) {
    if c.px.len() < f.min_area {
        return;
    }
    let fw = f.m.width() as usize;
    let loc = local_mask(fw, c);
    let area = loc.mask.iter().filter(|&&v| v).count();
    let solidity = area as f32 / hull_area(&loc.mask, loc.w, loc.h).max(1) as f32;
    let mut here = Vec::new();
    let dt = distance_transform(&loc, f.depth, fw);
    let markers = markers(&dt, loc.w, loc.h, expected_radius(f, c));
    let labels = watershed(&dt, &loc, &markers);
    for (k, mk) in markers.iter().enumerate() {
        if let Some(p) = part(f, &loc, &labels, k as u32 + 1, level, mk) {
            here.push(p);
        }
    }
    // A leaf's wedge gives a fruit two maxima; its outline's arcs still show one circle.
    if markers.len() > 1
        && let Some(whole) = one_circle(f, &loc, level, &markers[0])
        && let Some(p) = part(f, &loc, &whole, 1, level, &markers[0])
    {
        here = pool(here, vec![p]);
    }
    // The outline may see more fruit than the distance transform (heavy overlap leaves no neck).
    if let Some(top) = markers.first() {
        let arcs = arc_parts(f, c, &loc, top.r, level);
        if mean_score(&arcs, f.min_score) >= ARC_SCORE {
            here = pool(here, arcs);
        }
    }
    // A component that is not fruit-shaped is a cluster (split it here) or fruit in a halo of
    // fruit-coloured ground (threshold it finer). The finer reading wins unless this one's parts
    // look like whole fruit and explain more of it.
    if solidity < 0.8 && depth < 2 {
        let mut finer = Vec::new();
        if refine(f, c, level, depth, &mut finer)
            && (worth(&finer, f.min_score) > worth(&here, f.min_score) || mean_score(&here, f.min_score) < WHOLE_SCORE)
        {
            out.extend(finer);
            return;
        }
    }
    out.extend(here);
}

/// Least mean score of the parts of a component parted by its outline's arcs, for that reading to
/// win over the distance transform's.
const ARC_SCORE: f32 = 0.5;

/// The arcs' reading of component `c`: its pixels parted among the circles of its outline's arcs
/// ([`arcs::fruit_circles`]); empty under two circles. `r_top`: the largest inscribed radius, px.
fn arc_parts(f: &Frame, c: &Comp, loc: &Local, r_top: f32, level: u8) -> Vec<Part> {
    // A fruit's radius: at its depth, or from the inscribed circle (which a notch narrows) to half
    // the component.
    let radius = match expected_radius(f, c) {
        Some((lo, hi)) => (0.8 * lo, 1.3 * hi),
        None => (0.6 * r_top, 0.5 * (loc.w.max(loc.h) as f32)),
    };
    let circles = arcs::fruit_circles(loc, r_top, radius, frame_in(f, loc));
    let lab = arcs::partition(loc, &circles);
    // Each part's score from its pixels, its box the circle's: a fruit's whole extent, the part
    // hidden behind another included.
    let off = (loc.x0 as f32, loc.y0 as f32);
    circles
        .iter()
        .enumerate()
        .filter_map(|(k, a)| {
            let p = part(f, loc, &lab, k as u32 + 1, level, &Marker { x: a.cx, y: a.cy, r: a.r })?;
            let (cx, cy) = (a.cx + off.0, a.cy + off.1);
            Some(Part { bounds: [cx - a.r, cy - a.r, cx + a.r, cy + a.r], ..p })
        })
        .collect()
}

/// Two readings of one component pooled: best scored first, a part kept unless it is another's
/// box again (IoU 0.5) or mostly inside one (a piece of it).
fn pool(a: Vec<Part>, b: Vec<Part>) -> Vec<Part> {
    let mut all: Vec<Part> = a.into_iter().chain(b).collect();
    all.sort_by(|p, q| q.score.total_cmp(&p.score));
    let ex = |p: &Part| [p.bounds[0], p.bounds[1], p.bounds[2] + 1.0, p.bounds[3] + 1.0];
    let mut out: Vec<Part> = Vec::new();
    for p in all {
        let (bp, area) = (ex(&p), p.area());
        let clash = out.iter().any(|q| {
            let bq = ex(q);
            let inter = (bp[2].min(bq[2]) - bp[0].max(bq[0])).max(0.0) * (bp[3].min(bq[3]) - bp[1].max(bq[1])).max(0.0);
            crate::rect::iou(bp, bq) >= 0.5 || inter >= 0.8 * area
        });
        if !clash {
            out.push(p);
        }
    }
    out
}

/// The mean score of the parts that pass `min_score` (0 without any).
fn mean_score(parts: &[Part], min_score: f32) -> f32 {
    let pass: Vec<f32> = parts.iter().map(|p| p.score).filter(|&s| s >= min_score).collect();
    pass.iter().sum::<f32>() / pass.len().max(1) as f32
}

/// How well `parts` explain a component as fruit: their scores weighted by their boxes' areas,
/// over the parts that pass `min_score` (many small pieces do not outweigh a few whole fruit).
fn worth(parts: &[Part], min_score: f32) -> f32 {
    parts.iter().filter(|p| p.score >= min_score).map(|p| p.score * p.area()).sum()
}

/// Re-thresholds a component that is not fruit-shaped at Otsu's level of its own pixels (fruit on a
/// ground of similar colour, or in a halo); false if that level is no higher.
fn refine(f: &Frame, c: &Comp, level: u8, depth: u32, out: &mut Vec<Part>) -> bool {
    let m = f.m.as_raw();
    let mut hist = [0u32; 256];
    for &i in &c.px {
        hist[m[i] as usize] += 1;
    }
    let t = otsu_threshold(&hist);
    if t <= level.saturating_add(3) {
        return false;
    }
    // Components only within this one's bounds: cheaper than the whole frame.
    let fw = f.m.width() as usize;
    let (lw, lh) = (c.x1 + 1 - c.x0, c.y1 + 1 - c.y0);
    let mut on = vec![false; lw * lh];
    for &i in &c.px {
        on[(i / fw - c.y0) * lw + i % fw - c.x0] = m[i] > t;
    }
    for mut s in components(lw, lh, &on) {
        s.px.iter_mut().for_each(|i| *i = (*i / lw + c.y0) * fw + *i % lw + c.x0);
        (s.x0, s.x1, s.y0, s.y1) = (s.x0 + c.x0, s.x1 + c.x0, s.y0 + c.y0, s.y1 + c.y0);
        analyse(f, &s, t, depth + 1, out);
    }
    true
}

/// The radius a fruit of 40..120 mm has at the component's median depth, work px (with depth).
fn expected_radius(f: &Frame, c: &Comp) -> Option<(f32, f32)> {
    let (d, fpx) = (f.depth?, f.focal_px?);
    let z = median_depth(d, c.px.iter().copied())?;
    Some((fpx * 20.0 / z, fpx * 60.0 / z))
}

fn median_depth(d: &[f32], px: impl Iterator<Item = usize>) -> Option<f32> {
    let mut z: Vec<f32> = px.map(|i| d[i]).filter(|z| z.is_finite() && *z > 0.0).collect();
    if z.len() < 4 {
        return None;
    }
    let mid = z.len() / 2;
    Some(*z.select_nth_unstable_by(mid, f32::total_cmp).1)
}

/// The part labelled `k`: its box (widened to the circle of its outer arc where the part is a
/// hidden fruit's visible piece), the filters and its score.
fn part(f: &Frame, loc: &Local, lab: &[u32], k: u32, level: u8, mk: &Marker) -> Option<Part> {
    let (w, h) = (loc.w, loc.h);
    let fw = f.m.width() as usize;
    let (mut x0, mut y0, mut x1, mut y1, mut area) = (usize::MAX, usize::MAX, 0, 0, 0usize);
    // Chroma statistics over the part, glare left out: (count, sum, sum of squares).
    let mut ms = (0u64, 0u64, 0u64);
    let mut arc = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if lab[i] != k {
                continue;
            }
            (x0, y0, x1, y1, area) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y), area + 1);
            let v = f.m.as_raw()[(loc.y0 + y) * fw + loc.x0 + x] as u64;
            if v > GLARE as u64 {
                ms = (ms.0 + 1, ms.1 + v, ms.2 + v * v);
            }
            let outer = [
                (x > 0).then(|| i - 1),
                (x + 1 < w).then(|| i + 1),
                (y > 0).then(|| i - w),
                (y + 1 < h).then(|| i + w),
            ]
            .into_iter()
            .any(|j| j.is_none_or(|j| !loc.mask[j]));
            if outer {
                arc.push((x as f32, y as f32));
            }
        }
    }
    if area < f.min_area || area > f.max_area {
        return None;
    }
    let (bw, bh) = ((x1 - x0 + 1) as f32, (y1 - y0 + 1) as f32);
    let fill = area as f32 / (bw * bh);
    let aspect = bw.max(bh) / bw.min(bh);
    let mut b = [x0 as f32, y0 as f32, x1 as f32, y1 as f32];
    let (circle, outline_fit) = outline_circles(f, loc, lab, (k, level, mk), &arc, [x0, y0, x1, y1], area);
    let mut hidden = false;
    if let Some((cx, cy, r, _)) = circle {
        hidden = true;
        let reach = 0.6 * r;
        b = [
            (cx - r).max(b[0] - reach).min(b[0]),
            (cy - r).max(b[1] - reach).min(b[1]),
            (cx + r).min(b[2] + reach).max(b[2]),
            (cy + r).min(b[3] + reach).max(b[3]),
        ];
    }
    if !hidden && (aspect > f.max_aspect || fill < f.min_fill) {
        return None;
    }
    let size = size_factor(f, loc, lab, k, (b[2] - b[0] + 1.0).max(b[3] - b[1] + 1.0))?;
    // Score: roundness (the part's share of its box against a disc's), colour contrast and
    // smoothness, size.
    let round = (fill / std::f32::consts::FRAC_PI_4).min(1.0);
    let n = ms.0.max(1) as f32;
    let mean_m = ms.1 as f32 / n;
    let cv = (ms.2 as f32 / n - mean_m * mean_m).max(0.0).sqrt() / mean_m.max(1.0);
    let contrast = ((mean_m - level as f32) / (level as f32).max(16.0)).clamp(0.0, 1.0).sqrt();
    // Peel is smooth in chroma (shading divided out); soil, bark and mottled foliage are not.
    let smooth = ((0.45 - cv) / 0.25).clamp(0.3, 1.0);
    let small = ((2.0 * mk.r) / 10.0).clamp(0.2, 1.0).sqrt();
    let shape = 0.45 * round + 0.35 * contrast + 0.2 * (mk.r / (0.5 * bw.min(bh))).min(1.0);
    // A fruit's outline is round where it shows; soil, bark and leaf clumps that pass the colour
    // test are ragged (RMS of the circle fit over 5% of its radius costs 2x as much).
    let outline =
        outline_fit.map_or(1.0, |(_, _, r, rms)| (1.0 - 2.0 * (rms / r.max(1.0) - 0.05).max(0.0)).clamp(0.3, 1.0));
    let score = shape * smooth * small * size * outline;
    let off = [loc.x0 as f32, loc.y0 as f32];
    Some(Part { bounds: [b[0] + off[0], b[1] + off[1], b[2] + off[0], b[3] + off[1]], score: score.clamp(0.0, 1.0) })
}

/// A circle (cx, cy, r, rms in local px) fitted to a part's outline.
type Circle = (f32, f32, f32, f32);

/// For part `k` (its outer boundary `arc`, its bounds and area): the circle of a hidden fruit whose
/// visible piece it is, if any, and the fit that scores its outline.
fn outline_circles(
    f: &Frame,
    loc: &Local,
    lab: &[u32],
    (k, level, mk): (u32, u8, &Marker),
    arc: &[(f32, f32)],
    [x0, y0, x1, y1]: [usize; 4],
    area: usize,
) -> (Option<Circle>, Option<Circle>) {
    let (bw, bh) = ((x1 - x0 + 1) as f32, (y1 - y0 + 1) as f32);
    // A hidden fruit: the circle of its outer arc, if the arc is one, reaches past its visible box.
    let arc_fit = fit_circle(arc);
    let circle = arc_fit.filter(|&(cx, cy, r, rms)| {
        rms < 0.12 * r + 0.5 && r >= 0.8 * mk.r && r <= 3.0 * mk.r && coverage(arc, cx, cy) >= 0.4
    });
    let circle = circle.filter(|&(_, _, r, _)| bw.max(bh) < 0.85 * 2.0 * r);
    // Else the circle of its outline's fruit arcs: a leaf's straight edge across the fruit spoils
    // the fit of the whole outline, not that of the arcs. At the frame's level only: a finer
    // threshold cuts fruit into pieces that are no fruit's.
    let piece = (circle.is_none() && area >= PIECE_MIN_AREA && level <= f.base)
        .then(|| piece_circle(f, loc, lab, k, mk))
        .flatten();
    let circle = circle.or(piece.filter(|&(cx, cy, r, _)| {
        // The circle passes the piece's box by a fifth of its radius somewhere: the hidden side.
        let past = [x0 as f32 - (cx - r), y0 as f32 - (cy - r), cx + r - x1 as f32, cy + r - y1 as f32];
        past.iter().any(|&p| p >= 0.2 * r)
    }));
    // A fruit that a leaf notched is round where it shows: its arcs' circle holds all of it.
    let notched = piece.filter(|c| within(loc, lab, k, *c) >= 0.95);
    (circle, circle.or(notched).or(arc_fit))
}

/// Fewest pixels of a part for its outline's arcs to be read ([`piece_circle`]).
const PIECE_MIN_AREA: usize = 60;

/// The circle of the fruit arcs on part `k`'s own outline ([`arcs::piece_circle`]), of a radius
/// 0.8 to [`PIECE_MAX_R`] times its inscribed one (`mk.r`), or None. What hides the rest of a
/// fruit is no fruit of the same component: a circle over more than [`PIECE_OTHER`] of the
/// component's other parts is two touching fruit's arcs joined into one.
fn piece_circle(f: &Frame, loc: &Local, lab: &[u32], k: u32, mk: &Marker) -> Option<Circle> {
    let own = Local { x0: loc.x0, y0: loc.y0, w: loc.w, h: loc.h, mask: lab.iter().map(|&l| l == k).collect() };
    let (cx, cy, r, rms) = arcs::piece_circle(&own, mk.r, (0.8 * mk.r, PIECE_MAX_R * mk.r), frame_in(f, loc))?;
    let (x0, x1) = ((cx - r).floor().max(0.0) as usize, ((cx + r).ceil().max(0.0) as usize).min(loc.w - 1));
    let (y0, y1) = ((cy - r).floor().max(0.0) as usize, ((cy + r).ceil().max(0.0) as usize).min(loc.h - 1));
    let (mut total, mut other) = (0usize, 0usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            if (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= r * r {
                let l = lab[y * loc.w + x];
                total += 1;
                other += (l != 0 && l != k) as usize;
            }
        }
    }
    (other as f32 <= PIECE_OTHER * total as f32).then_some((cx, cy, r, rms))
}

/// The frame in `loc`'s pixels, inclusive (x0, y0, x1, y1): where the outline meets the frame's edge.
fn frame_in(f: &Frame, loc: &Local) -> [i64; 4] {
    let (fw, fh) = (f.m.width() as i64, f.m.height() as i64);
    [-(loc.x0 as i64), -(loc.y0 as i64), fw - 1 - loc.x0 as i64, fh - 1 - loc.y0 as i64]
}

/// The share of part `k`'s pixels within 1.15 times circle `c` (local px).
fn within(loc: &Local, lab: &[u32], k: u32, (cx, cy, r, _): Circle) -> f32 {
    let r2 = (1.15 * r).powi(2);
    let (mut n, mut inside) = (0usize, 0usize);
    for (i, _) in lab.iter().enumerate().filter(|&(_, &l)| l == k) {
        n += 1;
        inside += (((i % loc.w) as f32 - cx).powi(2) + ((i / loc.w) as f32 - cy).powi(2) <= r2) as usize;
    }
    inside as f32 / n.max(1) as f32
}

/// A component that the distance transform parts in several but whose outline's arcs show one
/// circle holding all of it: a fruit with a wedge of leaf across it (labels of one part), or None.
fn one_circle(f: &Frame, loc: &Local, level: u8, top: &Marker) -> Option<Vec<u32>> {
    if level > f.base || loc.mask.iter().filter(|&&m| m).count() < PIECE_MIN_AREA {
        return None;
    }
    let whole: Vec<u32> = loc.mask.iter().map(|&m| m as u32).collect();
    let c = piece_circle(f, loc, &whole, 1, top)?;
    (within(loc, &whole, 1, c) >= 0.95).then_some(whole)
}

/// Largest radius of a piece's circle over its inscribed radius.
const PIECE_MAX_R: f32 = 4.0;
/// Largest share of a piece's circle that the component's other parts may fill.
const PIECE_OTHER: f32 = 0.15;

/// With depth and camera: 1 if the part's size suits a 40..120 mm fruit at its depth, less near the
/// limits, None (rejected) well outside them; 1 without depth.
fn size_factor(f: &Frame, loc: &Local, lab: &[u32], k: u32, diameter_px: f32) -> Option<f32> {
    let (Some(d), Some(fpx)) = (f.depth, f.focal_px) else {
        return Some(1.0);
    };
    let fw = f.m.width() as usize;
    let px = (0..loc.w * loc.h).filter(|&i| lab[i] == k).map(|i| (loc.y0 + i / loc.w) * fw + loc.x0 + i % loc.w);
    let Some(z) = median_depth(d, px) else {
        return Some(0.8);
    };
    let (lo, hi) = (fpx * 40.0 / z, fpx * 120.0 / z);
    if diameter_px < 0.5 * lo || diameter_px > 1.6 * hi {
        return None;
    }
    Some(if diameter_px < 0.8 * lo || diameter_px > 1.2 * hi { 0.6 } else { 1.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(m: &GrayImage) -> Frame<'_> {
        Frame {
            m,
            depth: None,
            focal_px: None,
            min_area: 20,
            max_area: usize::MAX,
            max_aspect: 2.5,
            min_fill: 0.4,
            min_score: 0.45,
            base: 0,
        }
    }

    fn discs(w: u32, h: u32, d: &[(f32, f32, f32)]) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            let inside = d.iter().any(|&(cx, cy, r)| (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= r * r);
            image::Luma([if inside { 150 } else { 0 }])
        })
    }

    #[test]
    fn a_leaf_across_a_fruit_gives_one_whole_box() {
        // A disc of radius 30 with a leaf (no fruit colour) across it: a band below the centre, and
        // a wedge that leaves a pac-man.
        let band = GrayImage::from_fn(140, 120, |x, y| {
            let (x, y) = (x as f32, y as f32);
            let on =
                (x - 70.0).powi(2) + (y - 60.0).powi(2) <= 900.0 && !(62.0..74.0).contains(&(y + 0.3 * (x - 70.0)));
            image::Luma([if on { 150 } else { 0 }])
        });
        let wedge = GrayImage::from_fn(140, 120, |x, y| {
            let (dx, dy) = (x as f32 - 70.0, y as f32 - 60.0);
            let on = dx * dx + dy * dy <= 900.0 && !(dx > 0.0 && dy.abs() < 0.45 * dx);
            image::Luma([if on { 150 } else { 0 }])
        });
        for (name, m) in [("band", band), ("wedge", wedge)] {
            let p = propose(&frame(&m));
            assert_eq!(p.len(), 1, "{name}: {p:?}");
            let b = p[0].bounds;
            let iou = crate::rect::iou([b[0], b[1], b[2] + 1.0, b[3] + 1.0], [40.0, 30.0, 101.0, 91.0]);
            assert!(iou > 0.7, "{name}: {p:?} (IoU {iou:.2} with the disc's box)");
        }
    }

    #[test]
    fn a_touching_pair_is_two_parts() {
        let m = discs(200, 120, &[(60.0, 60.0, 30.0), (118.0, 60.0, 30.0)]);
        let mut p = propose(&frame(&m));
        assert_eq!(p.len(), 2, "{p:?}");
        p.sort_by(|a, b| a.bounds[0].total_cmp(&b.bounds[0]));
        for (q, cx) in p.iter().zip([60.0, 118.0]) {
            assert!((q.bounds[0] - (cx - 30.0)).abs() <= 2.0 && (q.bounds[2] - (cx + 30.0)).abs() <= 2.0, "{q:?}");
            assert!(q.score > 0.6, "{q:?}");
        }
    }

    #[test]
    fn an_overlapping_pair_gives_the_hidden_fruit_its_whole_box() {
        // The right disc overlaps the left by 30% of its diameter.
        let m = discs(200, 120, &[(60.0, 60.0, 30.0), (102.0, 60.0, 30.0)]);
        let mut p = propose(&frame(&m));
        assert_eq!(p.len(), 2, "{p:?}");
        p.sort_by(|a, b| a.bounds[0].total_cmp(&b.bounds[0]));
        assert!((p[0].bounds[0] - 30.0).abs() <= 2.0 && (p[1].bounds[2] - 132.0).abs() <= 2.0, "{p:?}");
        // Each box is about a fruit wide, not half of the pair.
        for q in &p {
            assert!(q.bounds[2] - q.bounds[0] > 45.0, "{q:?}");
        }
    }

    #[test]
    fn a_cluster_with_shaded_members_is_split_not_shredded() {
        // Four touching discs in a zigzag (solidity 0.77), the lower half of each in a leaf's
        // shadow (a lower chroma): a finer threshold would keep only the lit halves.
        let c = [(40.0, 40.0), (98.0, 40.0), (98.0, 98.0), (156.0, 98.0)];
        let m = GrayImage::from_fn(220, 160, |x, y| {
            let (x, y) = (x as f32, y as f32);
            let v = c
                .iter()
                .find(|&&(cx, cy)| (x - cx).powi(2) + (y - cy).powi(2) <= 900.0)
                .map_or(0, |&(_, cy)| if y > cy + 4.0 { 90 } else { 170 });
            image::Luma([v])
        });
        let mut p = propose(&frame(&m));
        p.retain(|q| q.score >= 0.45);
        assert_eq!(p.len(), 4, "{p:?}");
        for &(cx, cy) in &c {
            let hit = p.iter().any(|q| {
                (q.bounds[0] - (cx - 30.0)).abs() <= 4.0
                    && (q.bounds[2] - (cx + 30.0)).abs() <= 4.0
                    && (q.bounds[3] - (cy + 30.0)).abs() <= 4.0
            });
            assert!(hit, "no whole box for the disc at ({cx}, {cy}): {p:?}");
        }
    }

    #[test]
    fn a_ragged_blob_scores_below_a_disc() {
        // The same area: a disc, and a disc with a saw-toothed rim (soil, a leaf clump).
        let disc = discs(120, 120, &[(60.0, 60.0, 30.0)]);
        let ragged = GrayImage::from_fn(120, 120, |x, y| {
            let (u, v) = (x as f32 - 60.0, y as f32 - 60.0);
            let r = 30.0 + 6.0 * ((v.atan2(u) * 9.0).sin()).signum();
            image::Luma([if u * u + v * v <= r * r { 150 } else { 0 }])
        });
        let (a, b) = (propose(&frame(&disc)), propose(&frame(&ragged)));
        assert_eq!((a.len(), b.len()), (1, 1), "{a:?} {b:?}");
        assert!(b[0].score < 0.8 * a[0].score, "disc {:?}, ragged {:?}", a[0], b[0]);
    }

    #[test]
    fn heavily_overlapping_discs_are_two_fruit() {
        // Centres one radius apart: no neck in the distance transform, a cusp above and below.
        let m = discs(200, 120, &[(70.0, 60.0, 30.0), (100.0, 60.0, 30.0)]);
        let mut p = propose(&frame(&m));
        p.retain(|q| q.score >= 0.45);
        assert_eq!(p.len(), 2, "{p:?}");
        p.sort_by(|a, b| a.bounds[0].total_cmp(&b.bounds[0]));
        assert!((p[0].bounds[0] - 40.0).abs() <= 3.0 && (p[1].bounds[2] - 130.0).abs() <= 3.0, "{p:?}");
        for q in &p {
            assert!(q.bounds[2] - q.bounds[0] > 50.0 && q.bounds[3] - q.bounds[1] > 50.0, "{q:?}");
        }
    }

    #[test]
    fn a_depth_step_parts_fruit_and_flying_pixels_do_not() {
        // An ellipse (no cusp) whose halves lie 15 mm apart at 800 mm: two fruit by depth alone.
        let m = GrayImage::from_fn(200, 120, |x, y| {
            let (u, v) = ((x as f32 - 100.0) / 56.0, (y as f32 - 60.0) / 30.0);
            image::Luma([if u * u + v * v <= 1.0 { 150 } else { 0 }])
        });
        let step: Vec<f32> = (0..200 * 120).map(|i| if i % 200 < 100 { 800.0 } else { 815.0 }).collect();
        let mut f = frame(&m);
        f.depth = Some(&step);
        assert_eq!(propose(&frame(&m)).len(), 1);
        assert_eq!(propose(&f).len(), 2, "{:?}", propose(&f));
        // One depth with flying pixels (lone depths between fruit and background) stays one.
        let mut flying = vec![800.0f32; 200 * 120];
        for k in 0..40 {
            flying[(30 + k % 60) * 200 + 60 + (k * 37) % 80] = 1400.0;
        }
        f.depth = Some(&flying);
        assert_eq!(propose(&f).len(), 1, "{:?}", propose(&f));
    }

    #[test]
    fn pooling_drops_repeats_and_pieces_not_neighbours() {
        let part = |b: [f32; 4], score: f32| Part { bounds: b, score };
        let whole = part([0.0, 0.0, 59.0, 59.0], 0.9);
        let piece = part([10.0, 10.0, 29.0, 39.0], 0.6);
        let again = part([2.0, 1.0, 60.0, 58.0], 0.7);
        let neighbour = part([40.0, 0.0, 99.0, 59.0], 0.8);
        let kept = pool(vec![piece, whole], vec![again, neighbour]);
        assert_eq!(kept, vec![whole, neighbour]);
    }

    #[test]
    fn an_ellipse_is_one_part() {
        let m = GrayImage::from_fn(200, 120, |x, y| {
            let (u, v) = ((x as f32 - 100.0) / 40.0, (y as f32 - 60.0) / 30.0);
            image::Luma([if u * u + v * v <= 1.0 { 150 } else { 0 }])
        });
        assert_eq!(propose(&frame(&m)).len(), 1);
    }
}
