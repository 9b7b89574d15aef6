//! γ/s tabulated by squared distance and by offset-code difference (pixel grids).

use super::Variogram;

/// γ(h) / s as a function of the squared distance h² (px²), tabulated for the integer squared
/// distances of pixel grids (the same expression, so the same bits, as computing it directly).
#[derive(Debug, Clone)]
pub(crate) struct GammaTable {
    v: Variogram,
    pub(super) s: f64,
    inv_s: f64,
    pub(super) lut: Vec<f64>,
    /// γ/s by the difference of two offset codes (centred at PAIR_CENTRE): pixel-scan
    /// neighbours look their pairs up with one subtraction.
    pub(super) pair: Vec<f64>,
}

/// Largest coordinate difference of two pixel-scan neighbours (px).
const PAIR_R: i32 = 2 * crate::restore::knn::PIXEL_SCAN_RADIUS;
/// Index of the zero difference in [`GammaTable`]'s pair table.
pub(super) const PAIR_CENTRE: i32 = PAIR_R * crate::restore::knn::OFFSET_STRIDE + PAIR_R;

impl GammaTable {
    /// Tabulates γ/s for h² in 0..=max_d2 (px², at least 2·(2·PIXEL_SCAN_RADIUS)², capped at 2^16).
    pub fn new(v: &Variogram, max_d2: usize) -> Self {
        let s = v.normaliser();
        let inv_s = 1.0 / s;
        let max_d2 = max_d2.max(2 * (PAIR_R * PAIR_R) as usize);
        let lut: Vec<f64> = (0..=max_d2.min(1 << 16)).map(|d2| v.gamma((d2 as f64).sqrt()) * inv_s).collect();
        let stride = crate::restore::knn::OFFSET_STRIDE;
        let mut pair = vec![f64::NAN; (2 * PAIR_CENTRE + 1) as usize];
        for dy in -PAIR_R..=PAIR_R {
            for dx in -PAIR_R..=PAIR_R {
                pair[(PAIR_CENTRE + dy * stride + dx) as usize] = lut[(dx * dx + dy * dy) as usize];
            }
        }
        GammaTable { v: *v, s, inv_s, lut, pair }
    }

    /// γ(√d2) / s.
    #[inline]
    pub fn at_d2(&self, d2: f64) -> f64 {
        let i = d2 as usize;
        if i < self.lut.len() && i as f64 == d2 { self.lut[i] } else { self.v.gamma(d2.sqrt()) * self.inv_s }
    }
}
