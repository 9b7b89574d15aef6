//! Variogram models, the empirical semivariogram, and its weighted least-squares fit.
//!
//! Distances `h` are in pixels, semivariances in mm². The models are PyKrige's, with its parameter
//! order and its definitions of range (so parameters carry over unchanged):
//!
//! | model | parameters | γ(h), h > 0 |
//! |---|---|---|
//! | spherical | psill, range, nugget | psill (3h/2r − h³/2r³) + nugget for h ≤ r, psill + nugget beyond |
//! | exponential | psill, range, nugget | psill (1 − exp(−h / (r/3))) + nugget |
//! | gaussian | psill, range, nugget | psill (1 − exp(−h² / (4r/7)²)) + nugget |
//! | linear | slope, nugget | slope h + nugget |
//! | power | scale, exponent, nugget | scale h^exponent + nugget (0 < exponent < 2) |
//!
//! γ(0) = 0 by definition (the nugget is the jump just after 0); the kriging matrix uses that.

use serde::{Deserialize, Serialize};

/// Spherical model: `psill` (mm²), `range` (px), `nugget` (mm²).
#[inline]
pub fn spherical(h: f64, psill: f64, range: f64, nugget: f64) -> f64 {
    if h <= range {
        let t = h / range;
        psill * (1.5 * t - 0.5 * t * t * t) + nugget
    } else {
        psill + nugget
    }
}

/// Exponential model (practical range): `psill` (mm²), `range` (px), `nugget` (mm²).
#[inline]
pub fn exponential(h: f64, psill: f64, range: f64, nugget: f64) -> f64 {
    psill * (1.0 - (-h / (range / 3.0)).exp()) + nugget
}

/// Gaussian model (practical range): `psill` (mm²), `range` (px), `nugget` (mm²).
#[inline]
pub fn gaussian(h: f64, psill: f64, range: f64, nugget: f64) -> f64 {
    let a = range * 4.0 / 7.0;
    psill * (1.0 - (-(h * h) / (a * a)).exp()) + nugget
}

/// Linear model: `slope` (mm²/px), `nugget` (mm²).
#[inline]
pub fn linear(h: f64, slope: f64, nugget: f64) -> f64 {
    slope * h + nugget
}

/// Power model: `scale` (mm²/px^exponent), `exponent` (0..2), `nugget` (mm²).
#[inline]
pub fn power(h: f64, scale: f64, exponent: f64, nugget: f64) -> f64 {
    scale * h.powf(exponent) + nugget
}

/// The family of a variogram model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// Spherical.
    Spherical,
    /// Exponential.
    Exponential,
    /// Gaussian.
    Gaussian,
    /// Linear.
    Linear,
    /// Power.
    Power,
}

impl ModelKind {
    /// All five families.
    pub const ALL: [ModelKind; 5] =
        [ModelKind::Spherical, ModelKind::Exponential, ModelKind::Gaussian, ModelKind::Linear, ModelKind::Power];

    /// PyKrige's name of the model.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Spherical => "spherical",
            ModelKind::Exponential => "exponential",
            ModelKind::Gaussian => "gaussian",
            ModelKind::Linear => "linear",
            ModelKind::Power => "power",
        }
    }

    /// Number of parameters (PyKrige's list length).
    pub fn n_params(self) -> usize {
        match self {
            ModelKind::Linear => 2,
            _ => 3,
        }
    }

    /// Small integer id used by the GPU kernel.
    pub fn gpu_id(self) -> u32 {
        match self {
            ModelKind::Spherical => 0,
            ModelKind::Exponential => 1,
            ModelKind::Gaussian => 2,
            ModelKind::Linear => 3,
            ModelKind::Power => 4,
        }
    }
}

/// A variogram model with its parameters (distances in px, semivariances in mm²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "lowercase")]
pub enum Variogram {
    /// See [`spherical`].
    Spherical {
        /// Partial sill (mm²).
        psill: f64,
        /// Range (px).
        range: f64,
        /// Nugget (mm²).
        nugget: f64,
    },
    /// See [`exponential`].
    Exponential {
        /// Partial sill (mm²).
        psill: f64,
        /// Practical range (px).
        range: f64,
        /// Nugget (mm²).
        nugget: f64,
    },
    /// See [`gaussian`].
    Gaussian {
        /// Partial sill (mm²).
        psill: f64,
        /// Practical range (px).
        range: f64,
        /// Nugget (mm²).
        nugget: f64,
    },
    /// See [`linear`].
    Linear {
        /// Slope (mm²/px).
        slope: f64,
        /// Nugget (mm²).
        nugget: f64,
    },
    /// See [`power`].
    Power {
        /// Scale (mm²/px^exponent).
        scale: f64,
        /// Exponent, 0 < e < 2.
        exponent: f64,
        /// Nugget (mm²).
        nugget: f64,
    },
}

impl Variogram {
    /// γ(h) in mm² for a distance `h` > 0 in px (the nugget included); 0 at h = 0.
    #[inline]
    pub fn gamma(&self, h: f64) -> f64 {
        if h <= 0.0 {
            return 0.0;
        }
        self.gamma_model(h)
    }

    /// The model formula itself (its value at 0 is the nugget), as PyKrige evaluates it.
    #[inline]
    pub fn gamma_model(&self, h: f64) -> f64 {
        match *self {
            Variogram::Spherical { psill, range, nugget } => spherical(h, psill, range, nugget),
            Variogram::Exponential { psill, range, nugget } => exponential(h, psill, range, nugget),
            Variogram::Gaussian { psill, range, nugget } => gaussian(h, psill, range, nugget),
            Variogram::Linear { slope, nugget } => linear(h, slope, nugget),
            Variogram::Power { scale, exponent, nugget } => power(h, scale, exponent, nugget),
        }
    }

    /// The model family.
    pub fn kind(&self) -> ModelKind {
        match self {
            Variogram::Spherical { .. } => ModelKind::Spherical,
            Variogram::Exponential { .. } => ModelKind::Exponential,
            Variogram::Gaussian { .. } => ModelKind::Gaussian,
            Variogram::Linear { .. } => ModelKind::Linear,
            Variogram::Power { .. } => ModelKind::Power,
        }
    }

    /// Parameters in PyKrige's order (`[psill, range, nugget]`, `[slope, nugget]`,
    /// `[scale, exponent, nugget]`).
    pub fn params(&self) -> Vec<f64> {
        match *self {
            Variogram::Spherical { psill, range, nugget }
            | Variogram::Exponential { psill, range, nugget }
            | Variogram::Gaussian { psill, range, nugget } => vec![psill, range, nugget],
            Variogram::Linear { slope, nugget } => vec![slope, nugget],
            Variogram::Power { scale, exponent, nugget } => vec![scale, exponent, nugget],
        }
    }

    /// Builds a model from PyKrige-ordered parameters; checks their number and domain (all finite,
    /// non-negative; range > 0; 0 < exponent < 2; not identically zero).
    pub fn from_params(kind: ModelKind, p: &[f64]) -> crate::Result<Self> {
        if p.len() != kind.n_params() {
            return Err(crate::Error::invalid(format!(
                "{} variogram takes {} parameters, got {}",
                kind.name(),
                kind.n_params(),
                p.len()
            )));
        }
        if p.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err(crate::Error::invalid(format!("variogram parameters must be finite and >= 0, got {p:?}")));
        }
        let v = match kind {
            ModelKind::Spherical => Variogram::Spherical { psill: p[0], range: p[1], nugget: p[2] },
            ModelKind::Exponential => Variogram::Exponential { psill: p[0], range: p[1], nugget: p[2] },
            ModelKind::Gaussian => Variogram::Gaussian { psill: p[0], range: p[1], nugget: p[2] },
            ModelKind::Linear => Variogram::Linear { slope: p[0], nugget: p[1] },
            ModelKind::Power => Variogram::Power { scale: p[0], exponent: p[1], nugget: p[2] },
        };
        match v {
            Variogram::Spherical { range, .. }
            | Variogram::Exponential { range, .. }
            | Variogram::Gaussian { range, .. }
                if range <= 0.0 =>
            {
                return Err(crate::Error::invalid("variogram range must be > 0"));
            }
            Variogram::Power { exponent, .. } if !(exponent > 0.0 && exponent < 2.0) => {
                return Err(crate::Error::invalid("power variogram exponent must be in (0, 2)"));
            }
            _ => {}
        }
        if v.gamma(1.0) <= 0.0 && v.gamma(1e6) <= 0.0 {
            return Err(crate::Error::invalid("variogram is identically zero"));
        }
        Ok(v)
    }

    /// The scale (mm²) by which kernels divide γ before solving, so that the kriging matrix has
    /// entries of order 1: γ(10 px), or 1 when that is not positive. The weights do not depend on it.
    pub fn normaliser(&self) -> f64 {
        let s = self.gamma(10.0);
        if s.is_finite() && s > 0.0 { s } else { 1.0 }
    }

    /// The documented fallback for degenerate data (fewer than two valid pixels, constant depth, or
    /// fewer than three usable lag bins): linear, slope 1 mm²/px, no nugget. With it, kriging weights
    /// are those of an unbiased distance-based interpolator and constant depth is reproduced exactly.
    pub fn fallback() -> Self {
        Variogram::Linear { slope: 1.0, nugget: 0.0 }
    }
}

/// Options of the empirical semivariogram.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmpiricalOptions {
    /// Number of equal-width lag bins from 0 to the maximum lag (default 12).
    pub n_lags: usize,
    /// Maximum lag in px; `None` = half the diagonal of the points' bounding box (default).
    pub max_lag_px: Option<f64>,
    /// Above this many pairs, a deterministic sample of this many pairs is used (default 20,000).
    pub max_pairs: usize,
    /// Seed of that sample.
    pub seed: u64,
}

impl Default for EmpiricalOptions {
    fn default() -> Self {
        EmpiricalOptions { n_lags: 12, max_lag_px: None, max_pairs: 20_000, seed: 0x5eed_c17c }
    }
}

/// An empirical semivariogram: per lag bin, the mean lag (px), the semivariance (mm²) and the
/// number of pairs. Only non-empty bins are kept.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Empirical {
    /// Mean pair distance of each bin (px).
    pub lag_px: Vec<f64>,
    /// Semivariance ½·mean((z_i − z_j)²) of each bin (mm²).
    pub gamma_mm2: Vec<f64>,
    /// Pairs in each bin.
    pub pairs: Vec<u64>,
    /// The maximum lag used (px).
    pub max_lag_px: f64,
    /// Whether the pairs were sampled.
    pub sampled: bool,
}

/// The empirical semivariogram of points (x, y in px; z in mm). Uses every pair when there are at
/// most `max_pairs`, else `max_pairs` pairs drawn by [`sample_pair`] (a counter-based hash of the pair
/// index, so the GPU draws the same ones); memory is O(n_lags).
///
/// Points on integer coordinates (pixels; |x|, |y| ≤ 2²⁴) are binned by the exact integer rule of
/// [`LagRule`] on the squared distance d² (so the GPU bins them the same way); other points by
/// `floor(h / width)`. The two rules differ only for distances on a bin edge. Means are f64:
/// Σh / count and Σ½(z_i − z_j)² / count.
pub fn empirical(xs: &[f64], ys: &[f64], zs: &[f64], opts: &EmpiricalOptions) -> Empirical {
    let n = xs.len().min(ys.len()).min(zs.len());
    let n_lags = opts.n_lags.max(1);
    if n < 2 {
        return Empirical::default();
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for i in 0..n {
        x0 = x0.min(xs[i]);
        x1 = x1.max(xs[i]);
        y0 = y0.min(ys[i]);
        y1 = y1.max(ys[i]);
    }
    let diag = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
    let max_lag = opts.max_lag_px.filter(|m| m.is_finite() && *m > 0.0).unwrap_or(diag / 2.0);
    if max_lag <= 0.0 {
        return Empirical::default();
    }
    let integer = [xs, ys].iter().all(|v| v[..n].iter().all(|c| c.fract() == 0.0 && c.abs() <= (1 << 24) as f64));
    let rule = integer.then(|| {
        let d2 = ((x1 - x0).powi(2) + (y1 - y0).powi(2)) as u64;
        LagRule::new(n_lags, opts.max_lag_px, d2)
    });
    let width = max_lag / n_lags as f64;
    // One more bin collects the pairs outside (0, max_lag] and is dropped: no branch to mispredict.
    let mut sum_h = vec![0.0f64; n_lags + 1];
    let mut sum_g = vec![0.0f64; n_lags + 1];
    let mut cnt = vec![0u64; n_lags + 1];
    // One cache line per point: sampled pairs touch points at random.
    let pts: Vec<[f64; 3]> = (0..n).map(|i| [xs[i], ys[i], zs[i]]).collect();
    let mut add = |i: usize, j: usize| {
        let (p, q) = (&pts[i], &pts[j]);
        let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
        let h = d2.sqrt();
        let b = match &rule {
            Some(r) => r.bin(d2 as u64).unwrap_or(n_lags),
            None if h > 0.0 && h <= max_lag => ((h / width) as usize).min(n_lags - 1),
            None => n_lags,
        };
        sum_h[b] += h;
        sum_g[b] += 0.5 * (p[2] - q[2]).powi(2);
        cnt[b] += 1;
    };
    let all_pairs = (n as u128) * (n as u128 - 1) / 2;
    let sampled = all_pairs > opts.max_pairs as u128;
    if !sampled {
        for i in 0..n {
            for j in i + 1..n {
                add(i, j);
            }
        }
    } else {
        let seed = seed32(opts.seed);
        for j in 0..opts.max_pairs {
            let (a, b) = sample_pair(seed, j as u32, n as u32);
            add(a as usize, b as usize);
        }
    }
    let mut e = Empirical { max_lag_px: max_lag, sampled, ..Default::default() };
    for b in 0..n_lags {
        if cnt[b] > 0 {
            e.lag_px.push(sum_h[b] / cnt[b] as f64);
            e.gamma_mm2.push(sum_g[b] / cnt[b] as f64);
            e.pairs.push(cnt[b]);
        }
    }
    e
}

/// The exact lag binning of points on integer coordinates, by the squared distance d² (px²) of a
/// pair: shared by [`empirical`] and the GPU kernel (`shaders/restore_prep.wgsl`).
///
/// - Default maximum lag (half the diagonal of the points' bounding box, whose squared diagonal is
///   D = Δx² + Δy²): a pair counts iff 0 < d² and 4·d² ≤ D; its bin is the largest b < n_lags with
///   b²·D ≤ 4·n_lags²·d² (that is, b ≤ h / width with h = √d², width = √D / 2 / n_lags).
/// - A given maximum lag L: a pair counts iff 0 < d² ≤ ⌊L²⌋; its bin is the largest b < n_lags with
///   d² ≥ t_b = ⌈(b·L / n_lags)²⌉ (thresholds computed in f64, once).
#[derive(Debug, Clone, PartialEq)]
pub enum LagRule {
    /// Half the bounding box's diagonal; `diag2` = D (px²).
    HalfDiagonal {
        /// Number of bins.
        n_lags: usize,
        /// Squared diagonal D of the points' bounding box (px²).
        diag2: u64,
    },
    /// A given maximum lag.
    Thresholds {
        /// Largest d² inside, ⌊L²⌋ (px²).
        max_d2: u64,
        /// `t[b]` = smallest d² of bin b (px²), b in 0..n_lags (`t[0]` = 0).
        t: Vec<u64>,
    },
}

impl LagRule {
    /// The rule for `n_lags` bins and the maximum lag `max_lag_px` (`None`, non-finite or ≤ 0:
    /// half the diagonal, with `diag2` = D the bounding box's squared diagonal, px²).
    pub fn new(n_lags: usize, max_lag_px: Option<f64>, diag2: u64) -> Self {
        let n_lags = n_lags.max(1);
        match max_lag_px.filter(|m| m.is_finite() && *m > 0.0) {
            None => LagRule::HalfDiagonal { n_lags, diag2 },
            Some(l) => {
                let sq = |v: f64| v * v;
                let t = (0..n_lags).map(|b| sq(b as f64 * l / n_lags as f64).ceil() as u64).collect();
                LagRule::Thresholds { max_d2: sq(l).floor() as u64, t }
            }
        }
    }

    /// The bin of a pair at squared distance `d2` (px²), `None` when outside (0, max lag].
    pub fn bin(&self, d2: u64) -> Option<usize> {
        if d2 == 0 {
            return None;
        }
        match self {
            LagRule::HalfDiagonal { n_lags, diag2 } => {
                if 4 * d2 as u128 > *diag2 as u128 {
                    return None;
                }
                let rhs = 4 * (*n_lags as u128).pow(2) * d2 as u128;
                Some(largest(*n_lags, |b| (b as u128).pow(2) * *diag2 as u128 <= rhs))
            }
            LagRule::Thresholds { max_d2, t } => (d2 <= *max_d2).then(|| largest(t.len(), |b| t[b] <= d2)),
        }
    }
}

/// The largest b in 0..n with `ok(b)`, for `ok` true at 0 and monotone (a binary search, as the GPU
/// kernel does it).
fn largest(n: usize, ok: impl Fn(usize) -> bool) -> usize {
    let (mut lo, mut hi) = (0, n.max(1) - 1);
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    lo
}

/// The 32-bit seed of the pair sample, from [`EmpiricalOptions::seed`]: both halves folded by
/// [`lowbias32`].
pub fn seed32(seed: u64) -> u32 {
    lowbias32(seed as u32 ^ lowbias32((seed >> 32) as u32))
}

/// Chris Wellons' `lowbias32` integer hash: a bijective, well-mixed u32 → u32 map with only
/// wrapping 32-bit arithmetic (WGSL reproduces it bit for bit).
#[inline]
pub fn lowbias32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^ (x >> 16)
}

/// Pair `j` of the sample of `n` ≥ 2 points with seed `seed` ([`seed32`]): two distinct point
/// indices, i = h(2j) mod n and i + 1 + h(2j + 1) mod (n − 1), wrapped mod n, where
/// h(c) = lowbias32(seed ^ c) (u32 counters, wrapping). No sequential state: any pair is drawn alone.
#[inline]
pub fn sample_pair(seed: u32, j: u32, n: u32) -> (u32, u32) {
    let c = j.wrapping_mul(2);
    let i = lowbias32(seed ^ c) % n;
    let step = 1 + lowbias32(seed ^ c.wrapping_add(1)) % (n - 1);
    (i, ((i as u64 + step as u64) % n as u64) as u32)
}

/// The result of fitting (or choosing) a variogram.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariogramFit {
    /// The model used.
    pub variogram: Variogram,
    /// Weighted R² of the fit to the empirical semivariogram (`None` when given by the user or
    /// when the fallback was used).
    pub r2: Option<f64>,
    /// Why the fallback model was used, if it was.
    pub fallback: Option<String>,
    /// The empirical semivariogram it was fitted to (empty when given by the user).
    pub empirical: Empirical,
}

/// Weights of the least-squares fit: pairs in the bin divided by its mean lag (short lags, which
/// local kriging depends on, weigh most).
fn weights(e: &Empirical) -> Vec<f64> {
    e.lag_px.iter().zip(&e.pairs).map(|(h, n)| *n as f64 / h.max(1e-9)).collect()
}

/// Weighted LS of γ ≈ a·f + c with a ≥ 0, c ≥ 0; returns (a, c, sse).
fn ls_two(f: &[f64], g: &[f64], w: &[f64]) -> (f64, f64, f64) {
    let (mut sw, mut sf, mut sg, mut sff, mut sfg) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..f.len() {
        sw += w[i];
        sf += w[i] * f[i];
        sg += w[i] * g[i];
        sff += w[i] * f[i] * f[i];
        sfg += w[i] * f[i] * g[i];
    }
    let det = sw * sff - sf * sf;
    let mut cands: Vec<(f64, f64)> = Vec::with_capacity(3);
    if det.abs() > 1e-300 {
        let a = (sw * sfg - sf * sg) / det;
        let c = (sff * sg - sf * sfg) / det;
        if a >= 0.0 && c >= 0.0 {
            cands.push((a, c));
        }
    }
    if sff > 0.0 {
        cands.push(((sfg / sff).max(0.0), 0.0));
    }
    if sw > 0.0 {
        cands.push((0.0, (sg / sw).max(0.0)));
    }
    let sse = |a: f64, c: f64| (0..f.len()).map(|i| w[i] * (g[i] - a * f[i] - c).powi(2)).sum::<f64>();
    cands.into_iter().map(|(a, c)| (a, c, sse(a, c))).min_by(|p, q| p.2.total_cmp(&q.2)).unwrap_or((
        0.0,
        0.0,
        f64::INFINITY,
    ))
}

/// Fits one model family to an empirical semivariogram by weighted least squares (weights: pairs /
/// lag). Sill models and the power model are linear in their sill (scale) and nugget for a fixed
/// range (exponent): those are solved exactly under non-negativity, the range (exponent) by a
/// log-spaced grid refined by golden-section search. Returns the model and its weighted R², or
/// `None` when the empirical semivariogram is degenerate (fewer than 3 bins, or all zero).
pub fn fit(e: &Empirical, kind: ModelKind) -> Option<(Variogram, f64)> {
    let nb = e.lag_px.len();
    if nb < 3 || e.gamma_mm2.iter().all(|g| *g <= 0.0) {
        return None;
    }
    let w = weights(e);
    let g = &e.gamma_mm2;
    let hmin = e.lag_px.iter().cloned().fold(f64::MAX, f64::min).max(1e-6);
    let hmax = e.lag_px.iter().cloned().fold(0.0, f64::max).max(hmin);
    let shape = |kind: ModelKind, t: f64, h: f64| -> f64 {
        match kind {
            ModelKind::Spherical => spherical(h, 1.0, t, 0.0),
            ModelKind::Exponential => exponential(h, 1.0, t, 0.0),
            ModelKind::Gaussian => gaussian(h, 1.0, t, 0.0),
            ModelKind::Power => power(h, 1.0, t, 0.0),
            ModelKind::Linear => h,
        }
    };
    let eval = |t: f64| -> (f64, f64, f64) {
        let f: Vec<f64> = e.lag_px.iter().map(|&h| shape(kind, t, h)).collect();
        ls_two(&f, g, &w)
    };
    let (t, a, c) = if kind == ModelKind::Linear {
        let (a, c, _) = eval(0.0);
        (0.0, a, c)
    } else {
        // Search in u = ln t (range) or u = t (exponent).
        let (lo, hi, log) = match kind {
            ModelKind::Power => (0.01, 1.99, false),
            _ => ((hmin * 0.5).ln(), (hmax * 4.0).ln(), true),
        };
        let to_t = |u: f64| if log { u.exp() } else { u };
        let steps = 48;
        let mut best = (f64::INFINITY, lo);
        for s in 0..=steps {
            let u = lo + (hi - lo) * s as f64 / steps as f64;
            let sse = eval(to_t(u)).2;
            if sse < best.0 {
                best = (sse, u);
            }
        }
        let du = (hi - lo) / steps as f64;
        let (mut a_, mut b_) = ((best.1 - du).max(lo), (best.1 + du).min(hi));
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..40 {
            let m1 = b_ - phi * (b_ - a_);
            let m2 = a_ + phi * (b_ - a_);
            if eval(to_t(m1)).2 <= eval(to_t(m2)).2 {
                b_ = m2;
            } else {
                a_ = m1;
            }
        }
        let u = 0.5 * (a_ + b_);
        let u = if eval(to_t(u)).2 <= best.0 { u } else { best.1 };
        let t = to_t(u);
        let (a, c, _) = eval(t);
        (t, a, c)
    };
    let v = match kind {
        ModelKind::Spherical => Variogram::Spherical { psill: a, range: t, nugget: c },
        ModelKind::Exponential => Variogram::Exponential { psill: a, range: t, nugget: c },
        ModelKind::Gaussian => Variogram::Gaussian { psill: a, range: t, nugget: c },
        ModelKind::Linear => Variogram::Linear { slope: a, nugget: c },
        ModelKind::Power => Variogram::Power { scale: a, exponent: t, nugget: c },
    };
    if v.gamma(hmax) <= 0.0 {
        return None;
    }
    Some((v, r_squared(e, &v)))
}

/// Weighted R² of `v` against an empirical semivariogram (same weights as the fit).
pub fn r_squared(e: &Empirical, v: &Variogram) -> f64 {
    let w = weights(e);
    let sw: f64 = w.iter().sum();
    if sw <= 0.0 {
        return 0.0;
    }
    let mean = w.iter().zip(&e.gamma_mm2).map(|(w, g)| w * g).sum::<f64>() / sw;
    let (mut ss_res, mut ss_tot) = (0.0, 0.0);
    for ((wi, g), h) in w.iter().zip(&e.gamma_mm2).zip(&e.lag_px) {
        ss_res += wi * (g - v.gamma_model(*h)).powi(2);
        ss_tot += wi * (g - mean).powi(2);
    }
    if ss_tot <= 0.0 {
        return if ss_res <= 1e-12 * sw * mean.max(1.0).powi(2) { 1.0 } else { 0.0 };
    }
    1.0 - ss_res / ss_tot
}

/// Fits each family of `kinds` and keeps the one with the highest R² (ties: the first listed); the
/// documented [`Variogram::fallback`] when none can be fitted.
pub fn fit_best(e: &Empirical, kinds: &[ModelKind]) -> VariogramFit {
    let mut best: Option<(Variogram, f64)> = None;
    for &k in kinds {
        if let Some((v, r2)) = fit(e, k)
            && r2.is_finite()
            && best.as_ref().is_none_or(|b| r2 > b.1)
        {
            best = Some((v, r2));
        }
    }
    match best {
        Some((v, r2)) => VariogramFit { variogram: v, r2: Some(r2), fallback: None, empirical: e.clone() },
        None => VariogramFit {
            variogram: Variogram::fallback(),
            r2: None,
            fallback: Some(if e.lag_px.len() < 3 {
                format!("only {} non-empty lag bins (need 3): linear fallback", e.lag_px.len())
            } else {
                "constant depth (zero semivariance): linear fallback".into()
            }),
            empirical: e.clone(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_match_their_formulas() {
        assert!((spherical(5.0, 2.0, 10.0, 0.5) - (2.0 * (0.75 - 0.0625) + 0.5)).abs() < 1e-12);
        assert_eq!(spherical(20.0, 2.0, 10.0, 0.5), 2.5);
        assert!((exponential(3.0, 1.0, 9.0, 0.0) - (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        assert!((gaussian(4.0, 1.0, 7.0, 0.0) - (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        assert_eq!(linear(3.0, 2.0, 1.0), 7.0);
        assert_eq!(power(4.0, 2.0, 0.5, 1.0), 5.0);
        let v = Variogram::Spherical { psill: 2.0, range: 10.0, nugget: 0.5 };
        assert_eq!(v.gamma(0.0), 0.0);
        assert_eq!(v.gamma_model(0.0), 0.5);
        assert_eq!(Variogram::from_params(ModelKind::Spherical, &v.params()).unwrap(), v);
        assert!(Variogram::from_params(ModelKind::Linear, &[1.0]).is_err());
        assert!(Variogram::from_params(ModelKind::Power, &[1.0, 2.5, 0.0]).is_err());
        assert!(Variogram::from_params(ModelKind::Gaussian, &[1.0, 0.0, 0.0]).is_err());
        assert!(Variogram::from_params(ModelKind::Linear, &[0.0, 0.0]).is_err());
        assert!(Variogram::from_params(ModelKind::Linear, &[f64::NAN, 0.0]).is_err());
    }

    fn emp_of(v: &Variogram) -> Empirical {
        let lag_px: Vec<f64> = (1..=12).map(|i| i as f64 * 2.0).collect();
        Empirical {
            gamma_mm2: lag_px.iter().map(|&h| v.gamma(h)).collect(),
            pairs: vec![100; 12],
            lag_px,
            max_lag_px: 24.0,
            sampled: false,
        }
    }

    #[test]
    fn fit_recovers_exact_models() {
        for v in [
            Variogram::Spherical { psill: 30.0, range: 15.0, nugget: 2.0 },
            Variogram::Exponential { psill: 10.0, range: 12.0, nugget: 1.0 },
            Variogram::Gaussian { psill: 50.0, range: 20.0, nugget: 0.5 },
            Variogram::Linear { slope: 3.0, nugget: 1.0 },
            Variogram::Power { scale: 0.7, exponent: 1.5, nugget: 0.2 },
        ] {
            let (f, r2) = fit(&emp_of(&v), v.kind()).unwrap();
            assert!(r2 > 0.999_999, "{v:?} -> {f:?} r2 {r2}");
            for (a, b) in v.params().iter().zip(f.params()) {
                assert!((a - b).abs() < 1e-3 * a.abs().max(1.0), "{v:?} -> {f:?}");
            }
        }
    }

    #[test]
    fn degenerate_gives_fallback() {
        let e = empirical(&[1.0, 2.0, 3.0, 4.0], &[0.0; 4], &[5.0; 4], &EmpiricalOptions::default());
        let f = fit_best(&e, &ModelKind::ALL);
        assert_eq!(f.variogram, Variogram::fallback());
        assert!(f.fallback.is_some());
        let one = empirical(&[1.0], &[1.0], &[5.0], &EmpiricalOptions::default());
        assert!(one.lag_px.is_empty());
    }

    #[test]
    fn empirical_counts_pairs_and_samples_deterministically() {
        let xs: Vec<f64> = (0..40).map(|i| (i % 8) as f64).collect();
        let ys: Vec<f64> = (0..40).map(|i| (i / 8) as f64).collect();
        let zs: Vec<f64> = xs.iter().map(|x| 2.0 * x).collect();
        let opts = EmpiricalOptions { max_lag_px: Some(100.0), ..Default::default() };
        let e = empirical(&xs, &ys, &zs, &opts);
        assert_eq!(e.pairs.iter().sum::<u64>(), 40 * 39 / 2);
        assert!(!e.sampled);
        let s = EmpiricalOptions { max_pairs: 300, ..opts };
        let a = empirical(&xs, &ys, &zs, &s);
        let b = empirical(&xs, &ys, &zs, &s);
        assert!(a.sampled);
        assert_eq!(a, b);
        assert_eq!(a.pairs.iter().sum::<u64>(), 300);
    }

    #[test]
    fn sampled_pairs_are_distinct_in_range_and_uniform() {
        let seed = seed32(EmpiricalOptions::default().seed);
        for n in [2u32, 3, 17, 1000, 70_001] {
            for j in 0..5000 {
                let (a, b) = sample_pair(seed, j, n);
                assert!(a < n && b < n && a != b, "n {n} pair {j}: ({a}, {b})");
            }
        }
        let mut seen = [0usize; 10];
        for j in 0..20_000 {
            let (a, b) = sample_pair(seed, j, 10);
            seen[a as usize] += 1;
            seen[b as usize] += 1;
        }
        assert!(seen.iter().all(|&c| (3700..4300).contains(&c)), "{seen:?}");
        assert_ne!(seed32(1), seed32(1 << 32), "both halves of the seed count");
    }

    #[test]
    fn the_exact_lag_rule_is_the_float_rule_off_bin_edges() {
        for (n_lags, diag2) in [(12usize, 845u64), (12, 2 * 230 * 230), (7, 1), (64, 99_999)] {
            let rule = LagRule::new(n_lags, None, diag2);
            let (max_lag, mut edges) = ((diag2 as f64).sqrt() / 2.0, 0);
            let width = max_lag / n_lags as f64;
            for d2 in 0..=diag2 / 4 + 3 {
                let h = (d2 as f64).sqrt();
                let t = h / width;
                let float = (h > 0.0 && h <= max_lag).then(|| (t as usize).min(n_lags - 1));
                if (t - t.round()).abs() < 1e-9 {
                    edges += 1;
                    continue;
                }
                assert_eq!(rule.bin(d2), float, "n_lags {n_lags} D {diag2} d2 {d2}");
            }
            assert!(edges < 40, "{edges}");
        }
        let rule = LagRule::new(10, Some(7.5), 0);
        let width = 0.75;
        for d2 in 0..100u64 {
            let h = (d2 as f64).sqrt();
            let float = (h > 0.0 && h <= 7.5).then(|| ((h / width) as usize).min(9));
            assert_eq!(rule.bin(d2), float, "d2 {d2}");
        }
    }

    #[test]
    fn integer_points_use_the_exact_rule() {
        // Pairs of integer points fall in the bins LagRule gives them; the repeated point (d² = 0)
        // and pairs beyond half the diagonal (5 px) are left out.
        let xs = [0.0, 3.0, 6.0, 0.0];
        let ys = [0.0, 4.0, 8.0, 0.0];
        let zs = [1.0, 2.0, 4.0, 1.0];
        let opts = EmpiricalOptions { n_lags: 3, ..Default::default() };
        let e = empirical(&xs, &ys, &zs, &opts);
        let rule = LagRule::new(3, None, 100);
        let mut want = [0u64; 3];
        for i in 0..4 {
            for j in i + 1..4 {
                let d2 = (xs[i] - xs[j]).powi(2) + (ys[i] - ys[j]).powi(2);
                if let Some(b) = rule.bin(d2 as u64) {
                    want[b] += 1;
                }
            }
        }
        let want: Vec<u64> = want.into_iter().filter(|&c| c > 0).collect();
        assert_eq!(e.pairs, want);
        assert_eq!(e.max_lag_px, 5.0);
    }
}
