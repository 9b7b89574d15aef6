//! `citrus-loc segment`.

use crate::error::{Error, Result};

/// `citrus-loc segment` arguments.
#[derive(Debug, clap::Args)]
pub struct SegmentArgs {}

/// Runs `segment`.
pub fn segment(_a: &SegmentArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("segment: not implemented yet"))
}
