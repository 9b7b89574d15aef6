//! Bounds of the command-line options, checked once at the start of a command, before any file is
//! read or any model loaded (the detector's flags are checked by `ModelArgs::check`, in `detect.rs`).

use citrus_loc::error::{Error, Result};

/// Checks `--k` (kriging neighbours per restored pixel) against the restoration's bounds.
// `run` and `demo` call it at start; `restore` checks k through RestoreOptions.
pub fn check_k(k: usize) -> Result<()> {
    let max = citrus_loc::restore::MAX_K;
    if !(1..=max).contains(&k) {
        return Err(Error::invalid(format!("--k {k}: expected 1..={max} kriging neighbours")));
    }
    Ok(())
}
