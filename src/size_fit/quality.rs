//! An uncertainty figure per fruit ([`crate::locate::Location::size_uncertainty_mm`]) that ranks the sizes
//! most likely wrong first. It is a rough scale in mm, made of what the fit itself reports, not a
//! calibrated standard deviation:
//!
//! - the outline: the silhouette's RMS distance to the ellipse at the fruit's depth (a non-elliptic or
//!   bumpy outline, an occluding edge taken for silhouette), doubled for a diameter, and grown with the
//!   occluded share of the contour (a short arc leaves the axes less determined), plus the radius times
//!   the square of that share (the hidden part of the ellipse is extrapolated), plus twice how far the
//!   shape prior moved the outline (the silhouette alone did not settle it);
//! - d_z: the depth fit's RMS residual where the ellipsoid was fitted to the depth, a tenth of the
//!   radius where a sphere stood in, the regression's RMSE where the regression gave it;
//! - Algorithm 1's sizes (asked for, or kept where the fit was refused): the regression's RMSE, grown with
//!   the occluded share when the refusal measured it, and at least [`ALGORITHM1_FLOOR_MM`] above any
//!   accepted fit's outline term, since its extremes shrink under any occlusion.

use super::{DzSource, FruitFit};
use crate::dz_model::DzModel;

/// Algorithm 1's figure is at least this, mm: its d_x, d_y shrink with any occlusion or shaded limb.
pub const ALGORITHM1_FLOOR_MM: f64 = 6.0;

/// The figure of an accepted fit, mm.
pub fn fit_uncertainty_mm(f: &FruitFit, dz_model: &DzModel) -> f64 {
    let mm_per_px = if f.rms_px > 0.0 { f.rms_mm / f.rms_px } else { f.centre_mm[2] / 1000.0 };
    let r_mm = 0.25 * (f.dx_mm + f.dy_mm);
    // The outline: RMS residual (with a floor of a third of a pixel for rasterization), doubled for a
    // diameter, more uncertain as the arc shortens.
    let outline = 2.0 * f.rms_mm.hypot(mm_per_px / 3.0) * (1.0 + 3.0 * f.occluded_share)
        // An ellipse drawn from a short arc: the hidden part is a guess that grows fast with its share.
        + r_mm * f.occluded_share.powi(2)
        // Where the shape prior had to move the ellipse, the outline alone did not settle it.
        + 2.0 * f.prior_shift_px * mm_per_px;
    let dz = match f.dz_source {
        DzSource::Ellipsoid => 2.0 * f.depth_rms_mm.max(0.25),
        DzSource::Sphere => 0.1 * r_mm,
        DzSource::Regression => dz_model.rmse_or_default_mm(),
    };
    outline.hypot(dz)
}

/// The figure of Algorithm 1's sizes, mm, with the occluded share of the contour where it was measured.
pub fn algorithm1_uncertainty_mm(occluded_share: Option<f64>, dz_model: &DzModel) -> f64 {
    let rmse = dz_model.rmse_or_default_mm();
    rmse.max(ALGORITHM1_FLOOR_MM) * (1.0 + occluded_share.unwrap_or(0.0))
}
