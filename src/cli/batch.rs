//! `citrus-loc run`: the bounds checked, then a bag ([`super::bag`]) or files ([`super::folder`]).

use crate::cli::run_common::RunArgs;
use citrus_loc::error::{Error, Result};

/// Runs `run`: a bag, or folders through the pipelined runner ([`crate::cli::folder::run`]).
pub fn run(a: &RunArgs, json: bool) -> Result<()> {
    // Bounds first, before any file is read or any frame detected.
    a.model.check()?;
    a.track.options()?;
    crate::cli::checks::check_k(a.chain.k)?;
    a.depth_flags().check_scale()?;
    crate::cli::signals::install();
    #[cfg(feature = "ros2")]
    if a.bag.bag.is_some() {
        if a.boxes.is_some() {
            return Err(Error::invalid("--boxes pairs files with frames by stem: it takes --rgb/--depth, not --bag"));
        }
        return crate::cli::bag::run(a, json);
    }
    crate::cli::folder::run(a, json)
}
