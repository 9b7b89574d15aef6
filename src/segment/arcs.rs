//! The outline's evidence of several fruit in one mask: the ordered outer contour, its concave cusps
//! (convexity defects, as OpenCV's `convexityDefects`), its convex arcs and a circle fitted to each.
//! Arcs of one circle (a fruit with a notch or a lobe) merge back into one; arcs of distinct circles
//! that meet at a cusp are distinct fruit, the one hidden behind another included. Two heavily
//! overlapping discs have a solidity near 1 and no neck in their distance transform: the cusps are
//! what tells them from one fruit. A piece of one fruit that a leaf cut shows its fruit's circle in
//! its own arcs ([`piece_circle`]), the leaf's straight edge left out.

use crate::segment::convex_hull::hull_chain;
use crate::segment::split::Local;

/// Moore neighbours, clockwise in image coordinates (y down), from east.
const DIRS: [(i32, i32); 8] = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)];

/// The outer contour of `loc`'s first component in raster order, clockwise, by Moore-neighbour
/// tracing: local pixel coordinates, a pixel repeated where the outline passes it twice.
pub(crate) fn outer_contour(loc: &Local) -> Vec<(i32, i32)> {
    let on = |x: i32, y: i32| loc.on(x as i64, y as i64);
    let Some(first) = loc.mask.iter().position(|&m| m) else {
        return Vec::new();
    };
    let start = ((first % loc.w) as i32, (first / loc.w) as i32);
    // The backtrack direction: the background neighbour the scan resumes from (west of the start).
    let (mut p, mut back) = (start, 4usize);
    let mut out = vec![start];
    for _ in 0..4 * loc.w * loc.h {
        let next = (1..=8).map(|k| (back + k) % 8).find(|&d| on(p.0 + DIRS[d].0, p.1 + DIRS[d].1));
        let Some(d) = next else {
            return out; // a single pixel
        };
        let q = (p.0 + DIRS[d].0, p.1 + DIRS[d].1);
        // The neighbour scanned before q, seen from q.
        let prev = (p.0 + DIRS[(d + 7) % 8].0, p.1 + DIRS[(d + 7) % 8].1);
        back = DIRS.iter().position(|&(dx, dy)| (q.0 + dx, q.1 + dy) == prev).unwrap_or((d + 4) % 8);
        if q == start && out.len() > 1 && out[1] == next_of(&on, q, back) {
            break;
        }
        out.push(q);
        p = q;
    }
    if out.len() > 1 && out.last() == Some(&start) {
        out.pop();
    }
    out
}

/// The pixel the trace would step to from `p` with backtrack direction `back`.
fn next_of(on: &impl Fn(i32, i32) -> bool, p: (i32, i32), back: usize) -> (i32, i32) {
    (1..=8)
        .map(|k| (back + k) % 8)
        .find(|&d| on(p.0 + DIRS[d].0, p.1 + DIRS[d].1))
        .map_or(p, |d| (p.0 + DIRS[d].0, p.1 + DIRS[d].1))
}

/// Indices into `c` of its convex hull's vertices (each vertex's first), ascending: the
/// segmentation's monotone chain ([`hull_chain`]) over the contour's row extremes.
fn hull_indices(c: &[(i32, i32)]) -> Vec<usize> {
    let rows = c.iter().map(|p| p.1 + 1).max().unwrap_or(0).max(0) as usize;
    let mut ext: Vec<Option<(i32, i32)>> = vec![None; rows];
    for &(x, y) in c {
        let e = &mut ext[y as usize];
        *e = Some(e.map_or((x, x), |(l, r)| (l.min(x), r.max(x))));
    }
    let mut first = std::collections::HashMap::with_capacity(c.len());
    for (i, &p) in c.iter().enumerate() {
        first.entry(p).or_insert(i);
    }
    let mut idx: Vec<usize> = hull_chain(&ext).iter().filter_map(|v| first.get(v).copied()).collect();
    idx.sort_unstable();
    idx.dedup();
    idx
}

/// The contour's concave cusps: between each two hull vertices, the point farthest from their
/// chord, where it lies at least `min_depth` px inside. Indices into `c`, ascending.
pub(crate) fn cusps(c: &[(i32, i32)], min_depth: f32) -> Vec<usize> {
    let hull = hull_indices(c);
    let mut out = Vec::new();
    if hull.len() < 2 {
        return out;
    }
    for k in 0..hull.len() {
        let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
        let (pa, pb) = (c[a], c[b]);
        let (ex, ey) = ((pb.0 - pa.0) as f32, (pb.1 - pa.1) as f32);
        let len = (ex * ex + ey * ey).sqrt().max(1e-6);
        let span = if b > a { b - a } else { b + c.len() - a };
        let best = (1..span)
            .map(|s| (a + s) % c.len())
            .map(|i| (i, ((c[i].0 - pa.0) as f32 * ey - (c[i].1 - pa.1) as f32 * ex).abs() / len))
            .max_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((i, depth)) = best
            && depth >= min_depth
        {
            out.push(i);
        }
    }
    out.sort_unstable();
    out
}

/// A circle seen on the outline, local px.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ArcCircle {
    /// Centre, local px.
    pub cx: f32,
    /// Centre row, local px.
    pub cy: f32,
    /// Radius, px.
    pub r: f32,
}

/// What makes an arc a fruit's besides its shape (round, convex, at least 60° long).
struct ArcRules {
    /// Smallest and largest radius, px.
    pub radius: (f32, f32),
    /// Contour points not to fit (on the frame's edge): true = skip.
    pub skip: Vec<bool>,
    /// Fewest points of an arc.
    pub min_len: usize,
    /// The frame in local px, inclusive: x0, y0, x1, y1 (a disc's pixels past it are not counted).
    pub frame: [i64; 4],
    /// Whether a fruit arc's centre must lie in the mask (false for a crescent, whose centre lies on
    /// what hides the rest of the fruit).
    pub centre_in_mask: bool,
}

/// The contour's convex runs: maximal runs of points where the outline turns clockwise (convex)
/// over `k` points each way. Cusps and notches turn the other way and end a run. Indices into `c`.
fn convex_runs(c: &[(i32, i32)], k: usize, r_max: f32) -> Vec<Vec<usize>> {
    let n = c.len();
    if n < 3 * k || k == 0 {
        return vec![(0..n).collect()];
    }
    // Half the turn of the largest circle allowed: a straight edge (a leaf's, the frame's) is no arc.
    let tol = 0.5 * (k * k * k) as f32 / r_max.max(1.0);
    // The contour smoothed over k/2 points each way: a digital circle is straight in places.
    let m = (k / 2).max(1);
    let sm: Vec<(f32, f32)> = (0..n)
        .map(|i| {
            let (sx, sy) = (0..=2 * m).map(|j| c[(i + n + j - m) % n]).fold((0, 0), |a, p| (a.0 + p.0, a.1 + p.1));
            (sx as f32 / (2 * m + 1) as f32, sy as f32 / (2 * m + 1) as f32)
        })
        .collect();
    let convex: Vec<bool> = (0..n)
        .map(|i| {
            let (p, a, b) = (sm[i], sm[(i + n - k) % n], sm[(i + k) % n]);
            let (d1, d2) = ((p.0 - a.0, p.1 - a.1), (b.0 - p.0, b.1 - p.1));
            d1.0 * d2.1 - d1.1 * d2.0 > tol
        })
        .collect();
    let Some(start) = convex.iter().position(|&v| !v) else {
        return vec![(0..n).collect()];
    };
    let mut runs = Vec::new();
    let mut run = Vec::new();
    for s in 1..=n {
        let i = (start + s) % n;
        if convex[i] {
            run.push(i);
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    runs
}

/// The circles of the fruit that the outline of `loc`'s mask shows, two or more, else none: cusps
/// at least a tenth of `r_top` (the largest inscribed radius, px) deep, arcs turning over 0.4 of it
/// and 0.8 of it long at least, of a radius within `radius` (px). `frame`: the part of the plane
/// that was seen, local px, inclusive (x0, y0, x1, y1); its edge cuts a fruit's outline straight,
/// so that no arc is fitted there.
pub(crate) fn fruit_circles(loc: &Local, r_top: f32, radius: (f32, f32), frame: [i64; 4]) -> Vec<ArcCircle> {
    let contour = outer_contour(loc);
    let cusps = cusps(&contour, (0.1 * r_top).max(2.0));
    if cusps.is_empty() {
        return Vec::new();
    }
    let rules = rules_for(&contour, r_top, radius, frame, true);
    let circles = arc_circles(loc, &contour, &cusps, ((0.4 * r_top) as usize).max(3), &rules);
    if circles.len() < 2 { Vec::new() } else { circles }
}

/// The circle (cx, cy, r, rms) of the longest group of fruit arcs on the outline of a piece of one
/// fruit that a leaf or a neighbour cut (`r_top`: its largest inscribed radius, px), or None: the
/// arcs of [`fruit_circles`], with no cusp needed and the centre allowed off the piece. The cut is
/// straight or concave, so no arc is fitted to it.
pub(crate) fn piece_circle(
    loc: &Local,
    r_top: f32,
    radius: (f32, f32),
    frame: [i64; 4],
) -> Option<(f32, f32, f32, f32)> {
    let contour = outer_contour(loc);
    let rules = rules_for(&contour, r_top, radius, frame, false);
    let k = ((0.4 * r_top) as usize).max(3);
    // A run's ends turn into the cut's corners (smoothed over k points): they would bend the circle.
    let runs: Vec<Run> = fit_runs(&contour, k, &rules)
        .into_iter()
        .filter(|r| r.2.len() >= rules.min_len + 2 * k)
        .map(|(a, b, pts)| (a, b, pts[k..pts.len() - k].to_vec()))
        .collect();
    let (cx, cy, r, rms) = group_runs(loc, &runs, &rules).into_iter().max_by_key(|g| g.1.len())?.2;
    // Refitted to every outline point near that circle: the arc alone gives a short lever.
    let near: Vec<(f32, f32)> = contour
        .iter()
        .zip(&rules.skip)
        .filter(|&(&(x, y), &skip)| !skip && ((x as f32 - cx).hypot(y as f32 - cy) - r).abs() <= 0.1 * r + 1.0)
        .map(|(&(x, y), _)| (x as f32, y as f32))
        .collect();
    Some(fit_circle(&near).filter(|&f| round(f) && f.2 >= radius.0 && f.2 <= radius.1).unwrap_or((cx, cy, r, rms)))
}

/// The arcs' rules for `contour`: points on the frame's edge skipped, runs 0.8 `r_top` long at least.
fn rules_for(
    contour: &[(i32, i32)],
    r_top: f32,
    radius: (f32, f32),
    frame: [i64; 4],
    centre_in_mask: bool,
) -> ArcRules {
    let skip = contour
        .iter()
        .map(|&(x, y)| {
            let (x, y) = (x as i64, y as i64);
            x <= frame[0] || y <= frame[1] || x >= frame[2] || y >= frame[3]
        })
        .collect();
    ArcRules { radius, skip, min_len: ((0.8 * r_top) as usize).max(8), frame, centre_in_mask }
}

/// The convex runs of `c` (turning window `k` points) long enough to fit, frame-edge points left out.
fn fit_runs(c: &[(i32, i32)], k: usize, rules: &ArcRules) -> Vec<Run> {
    convex_runs(c, k, rules.radius.1)
        .into_iter()
        .map(|run| {
            let pts = run.iter().filter(|&&i| !rules.skip[i]).map(|&i| (c[i].0 as f32, c[i].1 as f32)).collect();
            (run[0], run[run.len() - 1], pts)
        })
        .filter(|r: &Run| r.2.len() >= rules.min_len)
        .collect()
}

/// Labels 1..=n of the mask's pixels, each to the circle it lies deepest in (distance over
/// radius), 0 outside the mask.
pub(crate) fn partition(loc: &Local, circles: &[ArcCircle]) -> Vec<u32> {
    (0..loc.w * loc.h)
        .map(|i| {
            let (x, y) = ((i % loc.w) as f32, (i / loc.w) as f32);
            let depth_in = |a: &ArcCircle| ((x - a.cx).powi(2) + (y - a.cy).powi(2)).sqrt() / a.r;
            let best = (0..circles.len()).min_by(|&a, &b| depth_in(&circles[a]).total_cmp(&depth_in(&circles[b])));
            if loc.mask[i] { best.map_or(0, |k| k as u32 + 1) } else { 0 }
        })
        .collect()
}

/// A convex run long enough to fit: its first and last contour index, its points.
type Run = (usize, usize, Vec<(f32, f32)>);

/// The runs of one circle, their points and the circle (cx, cy, r, rms).
type Group = (Vec<usize>, Vec<(f32, f32)>, (f32, f32, f32, f32));

/// The distinct circles of the outline's convex arcs (turning window `k` points). The arcs are
/// grouped longest first: an arc that one circle fits together with a longer one's joins it (a
/// notch, a lobe or a highlight broke the fruit's outline). A group is another fruit where the mask
/// fills its circle, where the circle holds pixels of its own (a single fruit's broken arcs give
/// circles over the same pixels) and where one of its arcs meets another group's at a cusp.
fn arc_circles(loc: &Local, c: &[(i32, i32)], cusps: &[usize], k: usize, rules: &ArcRules) -> Vec<ArcCircle> {
    let n = c.len();
    let runs = fit_runs(c, k, rules);
    let m = runs.len();
    // Two fruit's outlines meet in a cusp, a short turn between their arcs; a leaf's edge across a
    // fruit is a long one, an ellipse's flatter side has no cusp. sharp[i]: run i meets run i + 1.
    let sharp: Vec<bool> = (0..m)
        .map(|i| {
            let (end, next) = (runs[i].1, runs[(i + 1) % m].0);
            let gap = (next + n - end) % n;
            m > 1 && gap <= 2 * k + 3 && cusps.iter().any(|&q| (q + n - end) % n < gap)
        })
        .collect();
    let groups = group_runs(loc, &runs, rules);
    let group_of = |run: usize| groups.iter().position(|g| g.0.contains(&run));
    let mut out: Vec<ArcCircle> = Vec::new();
    for (gi, g) in groups.iter().enumerate() {
        let meets_another = g.0.iter().any(|&i| {
            let (next, prev) = ((i + 1) % m, (i + m - 1) % m);
            (sharp[i] && group_of(next).is_some_and(|j| j != gi))
                || (sharp[prev] && group_of(prev).is_some_and(|j| j != gi))
        });
        let a = ArcCircle { cx: g.2.0, cy: g.2.1, r: g.2.2 };
        let (total, inside, own) = support(loc, &a, &out, rules.frame);
        let filled = total > 0 && inside as f32 >= 0.65 * total as f32 && own as f32 >= 0.3 * total as f32;
        if filled && (out.is_empty() || meets_another) {
            out.push(a);
        }
    }
    out
}

/// The runs grouped by circle, longest first (see [`arc_circles`]); a run that joins no group
/// starts one if it is a fruit's arc.
fn group_runs(loc: &Local, runs: &[Run], rules: &ArcRules) -> Vec<Group> {
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(runs[i].2.len()));
    let mut groups: Vec<Group> = Vec::new();
    for i in order {
        let pts = &runs[i].2;
        let joined = groups.iter_mut().any(|g| {
            let mut all = g.1.clone();
            all.extend_from_slice(pts);
            match fit_circle(&all) {
                Some(fit) if round(fit) && near(fit, g.2) => {
                    g.0.push(i);
                    (g.1, g.2) = (all, fit);
                    true
                }
                _ => false,
            }
        });
        if !joined && let Some(fit) = fruit_arc(loc, pts, rules) {
            groups.push((vec![i], pts.clone(), fit));
        }
    }
    groups
}

/// Pixels of disc `a` in the frame, those in the mask, and those in the mask outside every disc of
/// `taken` grown by 15% (an arc's circle is that far off).
fn support(loc: &Local, a: &ArcCircle, taken: &[ArcCircle], frame: [i64; 4]) -> (usize, usize, usize) {
    let (mut total, mut inside, mut own) = (0, 0, 0);
    let (x0, x1) = (((a.cx - a.r).floor() as i64).max(frame[0]), ((a.cx + a.r).ceil() as i64).min(frame[2]));
    let (y0, y1) = (((a.cy - a.r).floor() as i64).max(frame[1]), ((a.cy + a.r).ceil() as i64).min(frame[3]));
    let within = |c: &ArcCircle, x: f32, y: f32| (x - c.cx).powi(2) + (y - c.cy).powi(2) <= c.r * c.r;
    let grown: Vec<ArcCircle> = taken.iter().map(|t| ArcCircle { r: 1.15 * t.r + 1.0, ..*t }).collect();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (xf, yf) = (x as f32, y as f32);
            if !within(a, xf, yf) {
                continue;
            }
            total += 1;
            if loc.on(x, y) {
                inside += 1;
                own += grown.iter().all(|t| !within(t, xf, yf)) as usize;
            }
        }
    }
    (total, inside, own)
}

/// Whether a joint fit stays the circle of the longer arc: its centre within a fifth of the
/// radius, its radius within 15% (two fruit's arcs fit one circle loosely, a larger one).
fn near(joint: (f32, f32, f32, f32), g: (f32, f32, f32, f32)) -> bool {
    ((joint.0 - g.0).powi(2) + (joint.1 - g.1).powi(2)).sqrt() <= 0.2 * g.2 && (joint.2 - g.2).abs() <= 0.15 * g.2
}

/// A circle fit whose RMS residual suits a fruit's outline (8% of the radius, plus the pixels').
fn round((_, _, r, rms): (f32, f32, f32, f32)) -> bool {
    rms <= 0.08 * r + 0.7
}

/// The circle of an arc if the arc is a fruit's: round, convex (centre inside the mask), at least
/// 60° long and of a fruit's radius.
fn fruit_arc(loc: &Local, pts: &[(f32, f32)], rules: &ArcRules) -> Option<(f32, f32, f32, f32)> {
    let fit = fit_circle(pts)?;
    let (cx, cy, r, _) = fit;
    let inside = !rules.centre_in_mask || loc.on(cx.round() as i64, cy.round() as i64);
    let long = coverage(pts, cx, cy) >= 2.0 / 12.0 + 1e-3;
    (inside && long && round(fit) && r >= rules.radius.0 && r <= rules.radius.1).then_some(fit)
}

/// A circle (centre, radius) fitted to points by least squares (Kåsa), with the RMS of the radial
/// residuals; None if the points are collinear or too few.
pub(crate) fn fit_circle(pts: &[(f32, f32)]) -> Option<(f32, f32, f32, f32)> {
    if pts.len() < 8 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 as f64 / n, a.1 + p.1 as f64 / n));
    let (mut suu, mut svv, mut suv, mut suuu, mut svvv, mut suvv, mut svuu) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for p in pts {
        let (u, v) = (p.0 as f64 - mx, p.1 as f64 - my);
        suu += u * u;
        svv += v * v;
        suv += u * v;
        suuu += u * u * u;
        svvv += v * v * v;
        suvv += u * v * v;
        svuu += v * u * u;
    }
    let det = suu * svv - suv * suv;
    if det.abs() < 1e-9 {
        return None;
    }
    let (b1, b2) = (0.5 * (suuu + suvv), 0.5 * (svvv + svuu));
    let uc = (b1 * svv - b2 * suv) / det;
    let vc = (b2 * suu - b1 * suv) / det;
    let r = (uc * uc + vc * vc + (suu + svv) / n).sqrt();
    let (cx, cy) = (uc + mx, vc + my);
    let rms =
        (pts.iter().map(|p| (((p.0 as f64 - cx).powi(2) + (p.1 as f64 - cy).powi(2)).sqrt() - r).powi(2)).sum::<f64>()
            / n)
            .sqrt();
    Some((cx as f32, cy as f32, r as f32, rms as f32))
}

/// Share of 12 angular sectors about (cx, cy) that hold a point.
pub(crate) fn coverage(pts: &[(f32, f32)], cx: f32, cy: f32) -> f32 {
    let mut bins = [false; 12];
    for p in pts {
        let a = (p.1 - cy).atan2(p.0 - cx) + std::f32::consts::PI;
        bins[((a / std::f32::consts::TAU * 12.0) as usize).min(11)] = true;
    }
    bins.iter().filter(|&&b| b).count() as f32 / 12.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn local(w: usize, h: usize, f: impl Fn(f32, f32) -> bool) -> Local {
        let mask = (0..w * h).map(|i| f((i % w) as f32, (i / w) as f32)).collect();
        Local { x0: 0, y0: 0, w, h, mask }
    }

    fn disc(cx: f32, cy: f32, r: f32) -> impl Fn(f32, f32) -> bool {
        move |x, y| (x - cx).powi(2) + (y - cy).powi(2) <= r * r
    }

    #[test]
    fn the_contour_of_a_square_is_its_rim() {
        let loc = local(9, 8, |x, y| (2.0..=5.0).contains(&x) && (1.0..=4.0).contains(&y));
        let c = outer_contour(&loc);
        assert_eq!(c.len(), 12, "{c:?}");
        assert_eq!(c[0], (2, 1));
        assert_eq!(c[1], (3, 1), "clockwise from the top-left");
        assert!(c.iter().all(|&(x, y)| x == 2 || x == 5 || y == 1 || y == 4));
    }

    #[test]
    fn a_disc_has_no_cusp_and_two_overlapping_discs_have_two() {
        let one = local(80, 80, disc(40.0, 40.0, 25.0));
        assert!(cusps(&outer_contour(&one), 2.5).is_empty());
        // Centres one radius apart: solidity about 0.97.
        let (a, b) = (disc(40.0, 40.0, 25.0), disc(65.0, 40.0, 25.0));
        let two = local(110, 80, |x, y| a(x, y) || b(x, y));
        let c = outer_contour(&two);
        let k = cusps(&c, 2.5);
        assert_eq!(k.len(), 2, "{:?}", k.iter().map(|&i| c[i]).collect::<Vec<_>>());
        for &i in &k {
            assert!((c[i].0 - 52).abs() <= 1, "{:?}", c[i]);
        }
    }

    /// Fruit radii of 10 to 40 px, arcs of 12 points, no frame edge in sight.
    fn test_rules(n: usize) -> ArcRules {
        ArcRules {
            radius: (10.0, 40.0),
            skip: vec![false; n],
            min_len: 12,
            centre_in_mask: true,
            frame: [-1000, -1000, 1000, 1000],
        }
    }

    #[test]
    fn the_arcs_of_two_overlapping_discs_are_their_circles() {
        let (a, b) = (disc(40.0, 40.0, 25.0), disc(68.0, 44.0, 22.0));
        let loc = local(110, 80, |x, y| a(x, y) || b(x, y));
        let c = outer_contour(&loc);
        let rules = test_rules(c.len());
        assert_eq!(cusps(&c, 2.5).len(), 2);
        let mut got = arc_circles(&loc, &c, &cusps(&c, 2.5), 8, &rules);
        got.sort_by(|p, q| p.cx.total_cmp(&q.cx));
        assert_eq!(got.len(), 2, "{got:?}");
        for (g, (cx, cy, r)) in got.iter().zip([(40.0, 40.0, 25.0), (68.0, 44.0, 22.0)]) {
            assert!((g.cx - cx).abs() < 1.5 && (g.cy - cy).abs() < 1.5 && (g.r - r).abs() < 1.5, "{g:?}");
        }
    }

    #[test]
    fn a_piece_of_a_fruit_shows_its_circle() {
        // The upper part of a disc of radius 25 that a leaf's edge cuts across below the centre:
        // the circle of its arc is the disc's, its centre off the piece.
        let f = disc(40.0, 40.0, 25.0);
        let loc = local(80, 80, |x, y| f(x, y) && y < 36.0 - 0.2 * (x - 40.0));
        let (cx, cy, r, _) = piece_circle(&loc, 10.0, (8.0, 40.0), [-1000, -1000, 1000, 1000]).expect("a circle");
        assert!((cx - 40.0).abs() < 1.5 && (cy - 40.0).abs() < 1.5 && (r - 25.0).abs() < 1.5, "{cx} {cy} {r}");
        // A straight-sided piece (a leaf's edge on three sides) shows none.
        let square = local(80, 80, |x, y| (20.0..60.0).contains(&x) && (20.0..45.0).contains(&y));
        assert!(piece_circle(&square, 10.0, (8.0, 40.0), [-1000, -1000, 1000, 1000]).is_none());
    }

    #[test]
    fn a_notched_disc_is_one_circle() {
        // A leaf's edge (a disc of the background) cuts into the fruit: a cusp, one fruit arc.
        let (f, leaf) = (disc(40.0, 40.0, 25.0), disc(70.0, 40.0, 12.0));
        let loc = local(80, 80, |x, y| f(x, y) && !leaf(x, y));
        let c = outer_contour(&loc);
        assert_eq!(cusps(&c, 2.5).len(), 1);
        let rules = test_rules(c.len());
        assert_eq!(arc_circles(&loc, &c, &cusps(&c, 2.5), 8, &rules).len(), 1);
    }

    #[test]
    fn the_circle_fit_is_exact_on_an_arc() {
        let pts: Vec<(f32, f32)> =
            (0..40).map(|k| (k as f32 * 0.1).sin_cos()).map(|(s, c)| (10.0 + 25.0 * c, 20.0 + 25.0 * s)).collect();
        let (cx, cy, r, rms) = fit_circle(&pts).unwrap();
        assert!((cx - 10.0).abs() < 1e-3 && (cy - 20.0).abs() < 1e-3 && (r - 25.0).abs() < 1e-3 && rms < 1e-3);
    }
}
