//! `citrus-loc` subcommands of this area (placeholder until implemented).

use crate::error::{Error, Result};

/// `citrus-loc detect` arguments.
#[derive(Debug, clap::Args)]
pub struct DetectArgs {}
/// `citrus-loc eval detect` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalDetectArgs {}
/// Runs `detect`.
pub fn detect(_a: &DetectArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("detect: not implemented yet"))
}
/// Runs `eval detect`.
pub fn eval_detect(_a: &EvalDetectArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("eval detect: not implemented yet"))
}
