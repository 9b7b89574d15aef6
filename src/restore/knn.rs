//! k-nearest-neighbour search over a uniform grid of buckets: O(n) memory, and a query visits rings
//! of cells outward from its own until no unvisited cell can hold a closer point.
//!
//! Ties are broken deterministically: neighbours are ordered by (squared distance, point index), so
//! on a pixel grid (many equal distances) the result never depends on the visiting order.

/// The largest supported number of neighbours.
pub const MAX_K: usize = 64;

/// Points (px), bucketed into square cells on the first query (pixel crops mostly never need it).
#[derive(Debug, Clone)]
pub struct PointGrid {
    xs: Vec<f64>,
    ys: Vec<f64>,
    buckets: std::sync::OnceLock<Buckets>,
}

/// The cells of a [`PointGrid`].
#[derive(Debug, Clone)]
struct Buckets {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: i64,
    ny: i64,
    /// Start of each cell's run in `items` (len nx*ny + 1).
    start: Vec<u32>,
    /// Point indices, grouped by cell, increasing within a cell.
    items: Vec<u32>,
    /// Their coordinates in the same order (contiguous scans).
    cell_xy: Vec<[f64; 2]>,
}

/// The neighbours of one query, nearest first (ties by increasing point index).
#[derive(Debug, Clone)]
pub struct Neighbours {
    /// Point indices.
    pub idx: [u32; MAX_K],
    /// Squared distances (px²).
    pub d2: [f64; MAX_K],
    /// How many were found (≤ k).
    pub len: usize,
    /// When filled by [`PixelGrid::knn`]: each neighbour's offset from the query pixel as
    /// dy·[`OFFSET_STRIDE`] + dx ([`offset_code`]); `false` after [`PointGrid::knn`]. Kriging
    /// takes pair distances from these codes when set, so they must describe `idx`.
    pub has_offsets: bool,
    /// The offset codes (valid when `has_offsets`).
    pub offsets: [i32; MAX_K],
}

/// Row stride of offset codes: differences of two codes within [`PIXEL_SCAN_RADIUS`] stay unique.
pub const OFFSET_STRIDE: i32 = 4 * PIXEL_SCAN_RADIUS + 1;

/// The code of the pixel offset (dx, dy): dy·[`OFFSET_STRIDE`] + dx.
#[inline]
pub fn offset_code(dx: i32, dy: i32) -> i32 {
    dy * OFFSET_STRIDE + dx
}

impl Default for Neighbours {
    fn default() -> Self {
        Neighbours { idx: [0; MAX_K], d2: [0.0; MAX_K], len: 0, has_offsets: false, offsets: [0; MAX_K] }
    }
}

impl Neighbours {
    #[inline(always)]
    fn push(&mut self, k: usize, d2: f64, i: u32) {
        // Keep the k smallest by (d2, i), sorted.
        if self.len == k {
            let (ld, li) = (self.d2[k - 1], self.idx[k - 1]);
            if d2 > ld || (d2 == ld && i > li) {
                return;
            }
        } else {
            self.len += 1;
        }
        let mut p = self.len - 1;
        while p > 0 && (self.d2[p - 1] > d2 || (self.d2[p - 1] == d2 && self.idx[p - 1] > i)) {
            self.d2[p] = self.d2[p - 1];
            self.idx[p] = self.idx[p - 1];
            p -= 1;
        }
        self.d2[p] = d2;
        self.idx[p] = i;
    }
}

impl PointGrid {
    /// The points (x, y in px); see [`PointGrid::knn`].
    pub fn new(mut xs: Vec<f64>, mut ys: Vec<f64>) -> Self {
        let n = xs.len().min(ys.len());
        xs.truncate(n);
        ys.truncate(n);
        PointGrid { xs, ys, buckets: std::sync::OnceLock::new() }
    }

    fn buckets(&self) -> &Buckets {
        self.buckets.get_or_init(|| Buckets::new(&self.xs, &self.ys))
    }
}

impl Buckets {
    /// Cells hold about 4 points on average.
    fn new(xs: &[f64], ys: &[f64]) -> Self {
        let n = xs.len().min(ys.len());
        let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 1.0f64, 0.0f64, 1.0f64);
        if n > 0 {
            (x0, x1, y0, y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for i in 0..n {
                x0 = x0.min(xs[i]);
                x1 = x1.max(xs[i]);
                y0 = y0.min(ys[i]);
                y1 = y1.max(ys[i]);
            }
        }
        let area = ((x1 - x0).max(1.0)) * ((y1 - y0).max(1.0));
        let cell = (area * 4.0 / n.max(1) as f64).sqrt().max(1.0);
        let nx = (((x1 - x0) / cell).floor() as i64 + 1).max(1);
        let ny = (((y1 - y0) / cell).floor() as i64 + 1).max(1);
        let ncell = (nx * ny) as usize;
        let cell_of = |x: f64, y: f64| -> usize {
            let cx = (((x - x0) / cell).floor() as i64).clamp(0, nx - 1);
            let cy = (((y - y0) / cell).floor() as i64).clamp(0, ny - 1);
            (cy * nx + cx) as usize
        };
        let mut start = vec![0u32; ncell + 1];
        for i in 0..n {
            start[cell_of(xs[i], ys[i]) + 1] += 1;
        }
        for c in 0..ncell {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; n];
        for i in 0..n {
            let c = cell_of(xs[i], ys[i]);
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        let cell_xy = items.iter().map(|&i| [xs[i as usize], ys[i as usize]]).collect();
        Buckets { x0, y0, cell, nx, ny, start, cell_xy, items }
    }
}

impl PointGrid {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.xs.len()
    }

    /// x of point `i` (px).
    #[inline]
    pub fn x(&self, i: u32) -> f64 {
        self.xs[i as usize]
    }

    /// y of point `i` (px).
    #[inline]
    pub fn y(&self, i: u32) -> f64 {
        self.ys[i as usize]
    }

    /// The `k` (1..=[`MAX_K`]) nearest points of (qx, qy), within `radius_px` if given (inclusive).
    pub fn knn(&self, qx: f64, qy: f64, k: usize, radius_px: Option<f64>, out: &mut Neighbours) {
        // Common k get a copy with k known at compile time (same result, faster insertion).
        out.len = 0;
        out.has_offsets = false;
        if self.xs.is_empty() {
            return;
        }
        let b = self.buckets();
        match k {
            1 => b.knn_impl(qx, qy, 1, radius_px, out),
            8 => b.knn_impl(qx, qy, 8, radius_px, out),
            16 => b.knn_impl(qx, qy, 16, radius_px, out),
            32 => b.knn_impl(qx, qy, 32, radius_px, out),
            _ => b.knn_impl(qx, qy, k, radius_px, out),
        }
    }
}

impl Buckets {
    #[inline(always)]
    fn knn_impl(&self, qx: f64, qy: f64, k: usize, radius_px: Option<f64>, out: &mut Neighbours) {
        out.len = 0;
        out.has_offsets = false;
        let k = k.clamp(1, MAX_K);
        if self.items.is_empty() {
            return;
        }
        let r2max = radius_px.map(|r| r * r).unwrap_or(f64::INFINITY);
        let fx = (qx - self.x0) / self.cell;
        let fy = (qy - self.y0) / self.cell;
        let cx = fx.floor() as i64;
        let cy = fy.floor() as i64;
        // Rings needed to cover the whole grid from (cx, cy).
        let rmax = [cx, self.nx - 1 - cx, cy, self.ny - 1 - cy].iter().map(|v| v.abs()).max().unwrap_or(0);
        for r in 0..=rmax {
            let ylo = (cy - r).max(0);
            let yhi = (cy + r).min(self.ny - 1);
            for y in ylo..=yhi {
                let edge_row = y == cy - r || y == cy + r;
                if edge_row {
                    let xlo = (cx - r).max(0);
                    let xhi = (cx + r).min(self.nx - 1);
                    for x in xlo..=xhi {
                        self.scan_cell(x, y, qx, qy, k, r2max, out);
                    }
                } else {
                    for x in [cx - r, cx + r] {
                        if x >= 0 && x < self.nx {
                            self.scan_cell(x, y, qx, qy, k, r2max, out);
                        }
                    }
                }
            }
            // Every point outside rings 0..=r is at least this far from the query.
            let lb = (fx - (cx - r) as f64)
                .min((cx + r + 1) as f64 - fx)
                .min(fy - (cy - r) as f64)
                .min((cy + r + 1) as f64 - fy)
                .max(0.0)
                * self.cell;
            let lb2 = lb * lb;
            if lb2 > r2max || (out.len == k && lb2 > out.d2[k - 1]) {
                break;
            }
        }
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn scan_cell(&self, x: i64, y: i64, qx: f64, qy: f64, k: usize, r2max: f64, out: &mut Neighbours) {
        let c = (y * self.nx + x) as usize;
        let (a, b) = (self.start[c] as usize, self.start[c + 1] as usize);
        for (&i, p) in self.items[a..b].iter().zip(&self.cell_xy[a..b]) {
            let dx = p[0] - qx;
            let dy = p[1] - qy;
            let d2 = dx * dx + dy * dy;
            if d2 <= r2max {
                out.push(k, d2, i);
            }
        }
    }
}

/// Radius (px) of the pixel-offset scan of [`PixelGrid`]; queries that need farther neighbours use
/// the bucket search.
pub const PIXEL_SCAN_RADIUS: i32 = 24;

/// Offsets (dx, dy, d²) within [`PIXEL_SCAN_RADIUS`], ordered by (d², dy, dx): on a row-major pixel
/// grid that is the (squared distance, point index) order of [`PointGrid::knn`].
pub(crate) fn scan_offsets() -> &'static [(i32, i32, u32)] {
    static OFFSETS: std::sync::OnceLock<Vec<(i32, i32, u32)>> = std::sync::OnceLock::new();
    OFFSETS.get_or_init(|| {
        let r = PIXEL_SCAN_RADIUS;
        let mut v = Vec::new();
        for dy in -r..=r {
            for dx in -r..=r {
                let d2 = (dx * dx + dy * dy) as u32;
                if d2 <= (r * r) as u32 {
                    v.push((dx, dy, d2));
                }
            }
        }
        v.sort_by_key(|&(dx, dy, d2)| (d2, dy, dx));
        v
    })
}

/// The data points of a crop as a padded pixel map, for k-nearest-neighbour queries at pixels by a
/// scan of offsets in order of distance: the same neighbours, in the same order, as
/// [`PointGrid::knn`] on the same points, at a fraction of the cost when the neighbours are near.
#[derive(Debug, Clone)]
pub struct PixelGrid {
    w: usize,
    h: usize,
    stride: usize,
    /// Point index per padded pixel, `u32::MAX` where there is none.
    map: Vec<u32>,
    /// Per scan offset: its step in the padded map (scanned; i32 for the AVX2 gather), and on a
    /// hit its d² (px²) and [`offset_code`].
    steps: Vec<i32>,
    steps_d2: Vec<u32>,
    steps_code: Vec<i32>,
    /// Whether the CPU has AVX2.
    avx2: bool,
    /// Per d² (px²) up to the table's radius: the first step at least that far.
    first_step: Vec<usize>,
}

impl PixelGrid {
    /// The points `px` (row-major pixel indices of a `w x h` crop, increasing: point i is `px[i]`).
    pub fn new(w: u32, h: u32, px: &[u32]) -> Self {
        let (w, h) = (w as usize, h as usize);
        let pad = PIXEL_SCAN_RADIUS as usize;
        let stride = w + 2 * pad;
        let mut map = vec![u32::MAX; stride * (h + 2 * pad)];
        for (i, &p) in px.iter().enumerate() {
            let (x, y) = (p as usize % w.max(1), p as usize / w.max(1));
            map[(y + pad) * stride + x + pad] = i as u32;
        }
        let offs = scan_offsets();
        let steps = offs.iter().map(|&(dx, dy, _)| dy * stride as i32 + dx).collect();
        let steps_d2 = offs.iter().map(|o| o.2).collect();
        let steps_code = offs.iter().map(|&(dx, dy, _)| offset_code(dx, dy)).collect();
        let r2 = (PIXEL_SCAN_RADIUS * PIXEL_SCAN_RADIUS) as u32;
        let first_step = (0..=r2).map(|d2| offs.partition_point(|o| o.2 < d2)).collect();
        // The gather indexes the map with i32.
        #[cfg(target_arch = "x86_64")]
        let avx2 = std::arch::is_x86_feature_detected!("avx2") && map.len() < i32::MAX as usize;
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        PixelGrid { w, h, stride, map, steps, steps_d2, steps_code, avx2, first_step }
    }

    /// The `k` (1..=[`MAX_K`]) nearest points of pixel (x, y) within `radius_px` (inclusive) if
    /// given. Returns false, with `out` unspecified, when the answer may lie beyond
    /// [`PIXEL_SCAN_RADIUS`] (then ask [`PointGrid::knn`]).
    #[cfg(test)]
    pub fn knn(&self, x: usize, y: usize, k: usize, radius_px: Option<f64>, out: &mut Neighbours) -> bool {
        self.knn_from(x, y, k, radius_px, 0, out)
    }

    /// [`PixelGrid::knn`] given `min_d2` (px²), a lower bound on the squared distance of the
    /// nearest point: nearer offsets are not scanned.
    #[inline]
    pub fn knn_from(
        &self,
        x: usize,
        y: usize,
        k: usize,
        radius_px: Option<f64>,
        min_d2: u32,
        out: &mut Neighbours,
    ) -> bool {
        out.len = 0;
        out.has_offsets = true;
        let k = k.clamp(1, MAX_K);
        if x >= self.w || y >= self.h {
            return false;
        }
        let Some(&first) = self.first_step.get(min_d2 as usize) else { return false };
        let r2max = radius_px.map(|r| r * r).unwrap_or(f64::INFINITY);
        // Offsets within the radius; when the radius ends inside the table, the scan is conclusive.
        let d2s = &self.steps_d2;
        let last = d2s.last().map_or(0.0, |&d| d as f64);
        let lim = if r2max >= last { d2s.len() } else { d2s.partition_point(|&d| d as f64 <= r2max) };
        let pad = PIXEL_SCAN_RADIUS as usize;
        let base = ((y + pad) * self.stride + x + pad) as isize;
        let mut len = 0usize;
        let mut complete = lim < d2s.len();
        let mut first = first.min(lim);
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: AVX2 is present; base + step is inside the padded map for every step.
            let (l, s, done) = unsafe { self.scan_avx2(base, first, lim, k, out) };
            if done {
                out.len = l;
                return true;
            }
            (len, first) = (l, s);
        }
        let (steps, codes) = (&self.steps[first..lim], &self.steps_code[first..lim]);
        for ((&step, &d2), &code) in steps.iter().zip(&d2s[first..lim]).zip(codes) {
            // In bounds: |step| reaches at most PIXEL_SCAN_RADIUS rows and columns into the padding.
            let i = self.map[(base + step as isize) as usize];
            if i != u32::MAX {
                out.idx[len] = i;
                out.d2[len] = d2 as f64;
                out.offsets[len] = code;
                len += 1;
                if len == k {
                    complete = true;
                    break;
                }
            }
        }
        out.len = len;
        complete
    }

    /// The same grid scanning without AVX2 (tests hold both scans to the bucket search).
    #[cfg(test)]
    fn without_simd(mut self) -> Self {
        self.avx2 = false;
        self
    }

    /// The scan of steps `first..lim` eight at a time (one gather of the map, hits taken in step
    /// order from the mask). Returns (hits, where the scalar scan goes on, whether k were found).
    ///
    /// # Safety
    /// The CPU has AVX2, and `base` is the padded-map index of a pixel of the crop.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn scan_avx2(
        &self,
        base: isize,
        first: usize,
        lim: usize,
        k: usize,
        out: &mut Neighbours,
    ) -> (usize, usize, bool) {
        use std::arch::x86_64::_mm256_castsi256_ps;
        use std::arch::x86_64::{__m256i, _mm256_add_epi32, _mm256_cmpeq_epi32, _mm256_i32gather_epi32};
        use std::arch::x86_64::{_mm256_loadu_si256, _mm256_movemask_ps, _mm256_set1_epi32, _mm256_storeu_si256};
        let (b, none) = (_mm256_set1_epi32(base as i32), _mm256_set1_epi32(-1));
        let map = self.map.as_ptr() as *const i32;
        let mut s = first;
        let mut len = 0;
        let mut got = [0u32; 8];
        while s + 8 <= lim {
            // SAFETY: reads steps[s..s + 8] (s + 8 ≤ lim ≤ len); every base + step indexes the
            // padded map (the padding is the table's radius); the store fills `got`.
            let m = unsafe {
                let idx = _mm256_add_epi32(b, _mm256_loadu_si256(self.steps.as_ptr().add(s) as *const __m256i));
                let v = _mm256_i32gather_epi32::<4>(map, idx);
                _mm256_storeu_si256(got.as_mut_ptr() as *mut __m256i, v);
                !_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(v, none))) & 0xff
            };
            let mut m = m as u32;
            while m != 0 {
                let j = m.trailing_zeros() as usize;
                m &= m - 1;
                out.idx[len] = got[j];
                out.d2[len] = self.steps_d2[s + j] as f64;
                out.offsets[len] = self.steps_code[s + j];
                len += 1;
                if len == k {
                    return (len, s + j + 1, true);
                }
            }
            s += 8;
        }
        (len, s, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn brute(xs: &[f64], ys: &[f64], qx: f64, qy: f64, k: usize, r: Option<f64>) -> Vec<(f64, u32)> {
        let mut v: Vec<(f64, u32)> = (0..xs.len())
            .map(|i| ((xs[i] - qx).powi(2) + (ys[i] - qy).powi(2), i as u32))
            .filter(|(d, _)| r.is_none_or(|r| *d <= r * r))
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v.truncate(k);
        v
    }

    #[test]
    fn matches_brute_force_on_pixels_and_random_points() {
        let mut rng = SplitMix64(7);
        // Pixels with holes (many ties), and continuous points.
        let mut px = (Vec::new(), Vec::new());
        for y in 0..37 {
            for x in 0..23 {
                if rng.next_f64() < 0.4 || (x > 5 && x < 15) {
                    continue;
                }
                px.0.push(x as f64);
                px.1.push(y as f64);
            }
        }
        let rnd: (Vec<f64>, Vec<f64>) =
            ((0..300).map(|_| rng.next_f64() * 100.0).collect(), (0..300).map(|_| rng.next_f64() * 30.0).collect());
        for (xs, ys) in [px, rnd] {
            let g = PointGrid::new(xs.clone(), ys.clone());
            let mut nb = Neighbours::default();
            for q in 0..200 {
                let qx = rng.next_f64() * 140.0 - 20.0;
                let qy = rng.next_f64() * 60.0 - 10.0;
                let (qx, qy) = if q % 2 == 0 { (qx.round(), qy.round()) } else { (qx, qy) };
                for (k, r) in [(1, None), (16, None), (64, None), (16, Some(6.0))] {
                    g.knn(qx, qy, k, r, &mut nb);
                    let want = brute(&xs, &ys, qx, qy, k, r);
                    let got: Vec<(f64, u32)> = (0..nb.len).map(|j| (nb.d2[j], nb.idx[j])).collect();
                    assert_eq!(got, want, "query ({qx}, {qy}) k {k} r {r:?}");
                }
            }
        }
    }

    #[test]
    fn pixel_scan_equals_the_bucket_search() {
        // Sparse speckle, dense data and a hole wider than the scan radius (the fallback), at every pixel.
        let mut rng = SplitMix64(3);
        let (w, h) = (90u32, 70u32);
        let mut px = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let big_hole = (x as f64 - 55.0).hypot(y as f64 - 35.0) < 30.0;
                if !big_hole && rng.next_f64() > 0.3 {
                    px.push(y * w + x);
                }
            }
        }
        let xs = px.iter().map(|p| (p % w) as f64).collect();
        let ys = px.iter().map(|p| (p / w) as f64).collect();
        let g = PointGrid::new(xs, ys);
        let (mut a, mut b) = (Neighbours::default(), Neighbours::default());
        for pg in [PixelGrid::new(w, h, &px), PixelGrid::new(w, h, &px).without_simd()] {
            let (mut scanned, mut fell_back) = (0, 0);
            for y in 0..h as usize {
                for x in 0..w as usize {
                    for (k, r) in [(1, None), (16, None), (64, None), (16, Some(4.5)), (16, Some(40.0))] {
                        g.knn(x as f64, y as f64, k, r, &mut b);
                        if pg.knn(x, y, k, r, &mut a) {
                            scanned += 1;
                            let (ga, gb) = ((&a.idx[..a.len], &a.d2[..a.len]), (&b.idx[..b.len], &b.d2[..b.len]));
                            assert_eq!(ga, gb, "({x}, {y}) k {k} avx2 {}", pg.avx2);
                        } else {
                            fell_back += 1;
                        }
                    }
                }
            }
            assert!(scanned > 20_000 && fell_back > 100, "scanned {scanned}, fell back {fell_back}");
            assert!(!pg.knn(w as usize, 0, 16, None, &mut a), "outside the crop");
        }
    }

    #[test]
    fn empty_and_single() {
        let mut nb = Neighbours::default();
        PointGrid::new(vec![], vec![]).knn(1.0, 1.0, 16, None, &mut nb);
        assert_eq!(nb.len, 0);
        PointGrid::new(vec![3.0], vec![4.0]).knn(0.0, 0.0, 16, None, &mut nb);
        assert_eq!((nb.len, nb.d2[0]), (1, 25.0));
        PointGrid::new(vec![3.0], vec![4.0]).knn(0.0, 0.0, 16, Some(4.9), &mut nb);
        assert_eq!(nb.len, 0);
    }
}
