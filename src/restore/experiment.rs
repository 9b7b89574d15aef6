//! The paper's restoration experiment: on regions whose depth is complete, hide about half of the
//! pixels by one of four schemes, restore them, and compare with what was there.
//!
//! Schemes (each hides ≈ 50% of the region): a central vertical band, the right part, interleaved
//! pixels (a checkerboard), a central horizontal band. Regions come from synthetic fruit-like
//! surfaces ([`synthetic_fruits`]: ellipsoid caps seen by a pinhole camera, with sensor noise) or
//! from fully valid windows of a real depth map ([`find_valid_windows`]).

use super::depth_io::DepthMap;
use super::{BoxDepth, Method, RestoreOptions, restore_batch};
use crate::error::Result;
use crate::rng::SplitMix64;
use image::{GrayImage, Luma};
use serde::{Deserialize, Serialize};

/// How pixels are hidden.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum HideScheme {
    /// (1) A central vertical band.
    VerticalBand,
    /// (2) The right part.
    RightPart,
    /// (3) Interleaved pixels (checkerboard).
    Interleaved,
    /// (4) A central horizontal band.
    HorizontalBand,
}

impl HideScheme {
    /// The four schemes in the paper's order.
    pub const ALL: [HideScheme; 4] =
        [HideScheme::VerticalBand, HideScheme::RightPart, HideScheme::Interleaved, HideScheme::HorizontalBand];

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            HideScheme::VerticalBand => "vertical_band",
            HideScheme::RightPart => "right_part",
            HideScheme::Interleaved => "interleaved",
            HideScheme::HorizontalBand => "horizontal_band",
        }
    }
}

/// The pixels of `region` (non-zero) hidden by `scheme` (255 = hidden). Bands are centred on the
/// region's centroid and sized to the median distance from it, the right part starts at the median
/// column: each hides about half of the region.
pub fn hide_mask(region: &GrayImage, scheme: HideScheme) -> GrayImage {
    let (w, h) = region.dimensions();
    let px: Vec<(u32, u32)> =
        (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| region.get_pixel(x, y)[0] != 0).collect();
    let mut out = GrayImage::new(w, h);
    if px.is_empty() {
        return out;
    }
    let n = px.len() as f64;
    let (mx, my) = (px.iter().map(|p| p.0 as f64).sum::<f64>() / n, px.iter().map(|p| p.1 as f64).sum::<f64>() / n);
    let median_of = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let hide: Box<dyn Fn(u32, u32) -> bool> = match scheme {
        HideScheme::VerticalBand => {
            let t = median_of(px.iter().map(|p| (p.0 as f64 - mx).abs()).collect());
            Box::new(move |x, _| (x as f64 - mx).abs() < t)
        }
        HideScheme::HorizontalBand => {
            let t = median_of(px.iter().map(|p| (p.1 as f64 - my).abs()).collect());
            Box::new(move |_, y| (y as f64 - my).abs() < t)
        }
        HideScheme::RightPart => {
            let t = median_of(px.iter().map(|p| p.0 as f64).collect());
            Box::new(move |x, _| x as f64 >= t)
        }
        HideScheme::Interleaved => Box::new(|x, y| (x + y) % 2 == 0),
    };
    for &(x, y) in &px {
        if hide(x, y) {
            out.put_pixel(x, y, Luma([255]));
        }
    }
    out
}

/// A region with complete depth.
#[derive(Debug, Clone)]
pub struct Case {
    /// Where it comes from.
    pub name: String,
    /// Crop width (px).
    pub width: u32,
    /// Crop height (px).
    pub height: u32,
    /// True depth (mm), valid on the whole region.
    pub depth_mm: Vec<f32>,
    /// The region (non-zero = in).
    pub region: GrayImage,
}

/// Parameters of the synthetic fruit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SyntheticOptions {
    /// Number of fruit.
    pub count: usize,
    /// Crop size (px, square).
    pub crop_px: u32,
    /// Focal length (px).
    pub focal_px: f64,
    /// White sensor noise, standard deviation (mm).
    pub noise_mm: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for SyntheticOptions {
    fn default() -> Self {
        SyntheticOptions { count: 8, crop_px: 96, focal_px: 910.0, noise_mm: 1.5, seed: 2022 }
    }
}

/// Synthetic fruit: ellipsoid caps (radii 30..45 mm, 0.85..1.0 aspect, 500..1200 mm away, slightly
/// tilted), seen by a pinhole camera of focal `focal_px`, cropped, with white noise of `noise_mm`.
/// The region is the fruit's silhouette; depth is the front surface of the ellipsoid.
pub fn synthetic_fruits(o: &SyntheticOptions) -> Vec<Case> {
    let mut rng = SplitMix64(o.seed);
    let s = o.crop_px.max(8);
    (0..o.count)
        .map(|i| {
            let z0 = 500.0 + 700.0 * rng.next_f64();
            let r_mm = 30.0 + 15.0 * rng.next_f64();
            let aspect = 0.85 + 0.15 * rng.next_f64();
            // Silhouette semi-axes in px, limited so that the fruit fits the crop with a margin.
            let scale = (o.focal_px * r_mm / z0).min(0.42 * s as f64);
            let (a, b) = (scale, scale * aspect);
            let (cx, cy) = (s as f64 / 2.0 + rng.next_f64() - 0.5, s as f64 / 2.0 + rng.next_f64() - 0.5);
            let (tx, ty) = (0.1 * (rng.next_f64() - 0.5), 0.1 * (rng.next_f64() - 0.5));
            let relief = r_mm;
            let mut region = GrayImage::new(s, s);
            let mut depth = vec![f32::NAN; (s * s) as usize];
            for y in 0..s {
                for x in 0..s {
                    let u = ((x as f64 - cx) / a).powi(2) + ((y as f64 - cy) / b).powi(2);
                    if u <= 1.0 {
                        region.put_pixel(x, y, Luma([255]));
                        let z = z0 - relief * (1.0 - u).sqrt()
                            + tx * (x as f64 - cx)
                            + ty * (y as f64 - cy)
                            + o.noise_mm * rng.normal();
                        depth[(y * s + x) as usize] = z as f32;
                    }
                }
            }
            Case { name: format!("synthetic_{i}"), width: s, height: s, depth_mm: depth, region }
        })
        .collect()
}

/// Up to `max_count` non-overlapping `window x window` windows of `map` whose depth is all valid and
/// spans at most `max_spread_mm` (max − min), scanned in raster order with a step of window/4. Each
/// case's region is the disc inscribed in its window (fruit-like).
pub fn find_valid_windows(map: &DepthMap, name: &str, window: u32, max_count: usize, max_spread_mm: f32) -> Vec<Case> {
    let (w, h) = (map.width as usize, map.height as usize);
    let n = window as usize;
    if n < 4 || n > w || n > h {
        return Vec::new();
    }
    // Integral image of missing pixels.
    let mut ii = vec![0u32; (w + 1) * (h + 1)];
    for y in 0..h {
        for x in 0..w {
            let miss = !map.depth_mm[y * w + x].is_finite() as u32;
            ii[(y + 1) * (w + 1) + x + 1] =
                miss + ii[y * (w + 1) + x + 1] + ii[(y + 1) * (w + 1) + x] - ii[y * (w + 1) + x];
        }
    }
    let missing = |x: usize, y: usize| {
        ii[(y + n) * (w + 1) + x + n] + ii[y * (w + 1) + x] - ii[y * (w + 1) + x + n] - ii[(y + n) * (w + 1) + x]
    };
    let step = (n / 4).max(1);
    let mut taken: Vec<(usize, usize)> = Vec::new();
    let mut out = Vec::new();
    let mut y = 0;
    while y + n <= h && out.len() < max_count {
        let mut x = 0;
        while x + n <= w && out.len() < max_count {
            let free = taken.iter().all(|&(tx, ty)| x + n <= tx || tx + n <= x || y + n <= ty || ty + n <= y);
            if free && missing(x, y) == 0 {
                let (mut lo, mut hi) = (f32::MAX, f32::MIN);
                for yy in y..y + n {
                    for &d in &map.depth_mm[yy * w + x..yy * w + x + n] {
                        lo = lo.min(d);
                        hi = hi.max(d);
                    }
                }
                if hi - lo <= max_spread_mm {
                    taken.push((x, y));
                    let mut region = GrayImage::new(window, window);
                    let c = (n as f64 - 1.0) / 2.0;
                    let r2 = (n as f64 / 2.0).powi(2);
                    let mut depth = Vec::with_capacity(n * n);
                    for yy in 0..n {
                        for xx in 0..n {
                            if (xx as f64 - c).powi(2) + (yy as f64 - c).powi(2) <= r2 {
                                region.put_pixel(xx as u32, yy as u32, Luma([255]));
                            }
                            depth.push(map.depth_mm[(y + yy) * w + x + xx]);
                        }
                    }
                    out.push(Case {
                        name: format!("{name}@{x},{y}"),
                        width: window,
                        height: window,
                        depth_mm: depth,
                        region,
                    });
                }
            }
            x += step;
        }
        y += step;
    }
    out
}

/// Errors of one method on one scheme (or on all, `scheme: None`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentRow {
    /// The method.
    pub method: Method,
    /// The scheme; `None` for the mean over the four.
    pub scheme: Option<HideScheme>,
    /// Mean absolute error over the hidden pixels that got a value (mm; `NaN` when none did); for
    /// `scheme: None`, the mean of the four schemes' values (as the paper reports it).
    pub mae_mm: f64,
    /// Mean relative error |estimate − truth| / truth (fraction; same averaging).
    pub mre: f64,
    /// Hidden pixels.
    pub hidden_px: usize,
    /// Hidden pixels that got a value.
    pub covered_px: usize,
}

/// The experiment's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentTable {
    /// Regions used.
    pub cases: usize,
    /// One row per method and scheme, then per method the mean.
    pub rows: Vec<ExperimentRow>,
    /// The backend that ran kriging.
    pub backend: String,
}

impl ExperimentTable {
    /// The row of `method` on `scheme` (`None` = the mean).
    pub fn row(&self, method: Method, scheme: Option<HideScheme>) -> Option<&ExperimentRow> {
        self.rows.iter().find(|r| r.method == method && r.scheme == scheme)
    }

    /// A Markdown table: MAE mm (relative %) per method and scheme, coverage where under 100%.
    pub fn to_markdown(&self) -> String {
        let mut s = String::from(
            "| method | (1) vertical band | (2) right part | (3) interleaved | (4) horizontal band | mean |\n",
        );
        s.push_str("|---|---|---|---|---|---|\n");
        let mut methods: Vec<Method> = Vec::new();
        for r in &self.rows {
            if !methods.contains(&r.method) {
                methods.push(r.method);
            }
        }
        for m in methods {
            s.push_str(&format!("| {} |", m.name()));
            for sc in HideScheme::ALL.map(Some).into_iter().chain([None]) {
                match self.row(m, sc) {
                    Some(r) if r.covered_px == 0 => s.push_str(" nothing filled |"),
                    Some(r) if r.mae_mm.is_nan() => s.push_str(" - |"),
                    Some(r) => {
                        let cov = if r.covered_px < r.hidden_px {
                            format!(" [{:.0}% filled]", 100.0 * r.covered_px as f64 / r.hidden_px.max(1) as f64)
                        } else {
                            String::new()
                        };
                        s.push_str(&format!(" {:.2} ({:.2}%){cov} |", r.mae_mm, 100.0 * r.mre));
                    }
                    None => s.push_str(" - |"),
                }
            }
            s.push('\n');
        }
        s
    }
}

/// Runs the experiment on `cases` for `methods` (kriging on `opts.backend`): for each scheme, every
/// case is restored in one batch. Errors are measured on the hidden pixels only.
pub fn run_experiment(cases: &[Case], methods: &[Method], opts: &RestoreOptions) -> Result<ExperimentTable> {
    let mut rows = Vec::new();
    let mut backend = String::from("cpu");
    for &m in methods {
        let mut per_scheme = Vec::new();
        for scheme in HideScheme::ALL {
            let hidden: Vec<GrayImage> = cases.iter().map(|c| hide_mask(&c.region, scheme)).collect();
            let inputs: Vec<Vec<f32>> = cases
                .iter()
                .zip(&hidden)
                .map(|(c, hm)| {
                    c.depth_mm.iter().zip(hm.as_raw()).map(|(&d, &hv)| if hv != 0 { f32::NAN } else { d }).collect()
                })
                .collect();
            let boxes: Vec<BoxDepth> = cases
                .iter()
                .zip(&inputs)
                .map(|(c, d)| BoxDepth {
                    width: c.width,
                    height: c.height,
                    depth_mm: d,
                    observed: &c.region,
                    region: &c.region,
                })
                .collect();
            let o = RestoreOptions { method: m, ..opts.clone() };
            let (out, used) = restore_batch(&boxes, &o)?;
            if m == Method::Kriging {
                backend = used.to_string();
            }
            let (mut sa, mut sr, mut nh, mut nc) = (0.0f64, 0.0f64, 0usize, 0usize);
            for ((c, hm), r) in cases.iter().zip(&hidden).zip(&out) {
                for (i, &hv) in hm.as_raw().iter().enumerate() {
                    if hv == 0 {
                        continue;
                    }
                    nh += 1;
                    let (e, t) = (r.depth_mm[i] as f64, c.depth_mm[i] as f64);
                    if e.is_finite() {
                        nc += 1;
                        sa += (e - t).abs();
                        sr += (e - t).abs() / t;
                    }
                }
            }
            let row = ExperimentRow {
                method: m,
                scheme: Some(scheme),
                mae_mm: if nc > 0 { sa / nc as f64 } else { f64::NAN },
                mre: if nc > 0 { sr / nc as f64 } else { f64::NAN },
                hidden_px: nh,
                covered_px: nc,
            };
            per_scheme.push(row);
        }
        let k = per_scheme.len() as f64;
        let mean = ExperimentRow {
            method: m,
            scheme: None,
            mae_mm: per_scheme.iter().map(|r| r.mae_mm).sum::<f64>() / k,
            mre: per_scheme.iter().map(|r| r.mre).sum::<f64>() / k,
            hidden_px: per_scheme.iter().map(|r| r.hidden_px).sum(),
            covered_px: per_scheme.iter().map(|r| r.covered_px).sum(),
        };
        rows.extend(per_scheme);
        rows.push(mean);
    }
    Ok(ExperimentTable { cases: cases.len(), rows, backend })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemes_hide_about_half() {
        let cases = synthetic_fruits(&SyntheticOptions { count: 3, ..Default::default() });
        for c in &cases {
            let n = c.region.as_raw().iter().filter(|&&v| v != 0).count();
            assert!(n > 1000, "{n}");
            for s in HideScheme::ALL {
                let m = hide_mask(&c.region, s);
                let k = m.as_raw().iter().filter(|&&v| v != 0).count();
                let f = k as f64 / n as f64;
                assert!((0.4..0.6).contains(&f), "{} {}: {f}", c.name, s.name());
                // Only region pixels are hidden.
                assert!(m.as_raw().iter().zip(c.region.as_raw()).all(|(&h, &r)| h == 0 || r != 0));
            }
        }
    }

    #[test]
    fn windows_are_valid_and_disjoint() {
        let (w, h) = (100u32, 60u32);
        let mut d: Vec<f32> = (0..w * h).map(|i| 800.0 + (i % w) as f32 * 0.1).collect();
        for y in 0..h {
            d[(y * w + 50) as usize] = f32::NAN; // an invalid column splits the map
        }
        let map = DepthMap {
            width: w,
            height: h,
            depth_mm: d,
            format: super::super::depth_io::DepthFormat::PngU16,
            missing: 60,
        };
        let win = find_valid_windows(&map, "t", 24, 100, 100.0);
        assert!(!win.is_empty());
        for c in &win {
            assert!(c.depth_mm.iter().all(|v| v.is_finite()));
        }
        assert!(win.len() <= 8);
    }
}
