//! Bounds of the command-line options, checked once at the start of a command, before any file is
//! read or any model loaded.

use super::detect::ModelArgs;
use citrus_loc::error::{Error, Result};

/// Most tiles per side for `--tile` (N x N tiles plus the whole frame): 8 gives 65 inferences per
/// image; beyond that a tile is smaller than the model's input and only the run time grows.
pub const MAX_TILES: u32 = 8;

/// Checks `--tile`, `--tile-overlap`, `--conf`, `--iou`, `--max-det` and `--threads`.
pub fn check_model_args(a: &ModelArgs) -> Result<()> {
    if !(1..=MAX_TILES).contains(&a.tile) {
        return Err(Error::invalid(format!("--tile {}: expected 1..={MAX_TILES} tiles per side", a.tile)));
    }
    if !(0.0..0.5).contains(&a.tile_overlap) {
        return Err(Error::invalid(format!("--tile-overlap {}: expected a fraction in 0..0.5", a.tile_overlap)));
    }
    for (flag, v) in [("--conf", a.conf), ("--iou", a.iou)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(Error::invalid(format!("{flag} {v}: expected a number in 0..1")));
        }
    }
    if a.max_det == 0 {
        return Err(Error::invalid("--max-det 0: expected at least 1 box per image"));
    }
    if a.threads == Some(0) {
        return Err(Error::invalid("--threads 0: expected at least 1 (or leave it out)"));
    }
    Ok(())
}

/// Checks `--k` (kriging neighbours per restored pixel) against the restoration's bounds.
// `run` and `demo` call it at start; `restore` checks k through RestoreOptions.
pub fn check_k(k: usize) -> Result<()> {
    let max = citrus_loc::restore::MAX_K;
    if !(1..=max).contains(&k) {
        return Err(Error::invalid(format!("--k {k}: expected 1..={max} kriging neighbours")));
    }
    Ok(())
}
