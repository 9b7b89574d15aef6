//! `citrus-loc` subcommands of this area (placeholder until implemented).

use crate::error::{Error, Result};

/// `citrus-loc restore` arguments.
#[derive(Debug, clap::Args)]
pub struct RestoreArgs {}
/// `citrus-loc eval restore` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalRestoreArgs {}
/// Runs `restore`.
pub fn restore(_a: &RestoreArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("restore: not implemented yet"))
}
/// Runs `eval restore`.
pub fn eval_restore(_a: &EvalRestoreArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("eval restore: not implemented yet"))
}
