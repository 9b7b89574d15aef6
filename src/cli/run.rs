//! `citrus-loc` subcommands of this area (placeholder until implemented).

use crate::error::{Error, Result};

/// `citrus-loc run` arguments.
#[derive(Debug, clap::Args)]
pub struct RunArgs {}
/// `citrus-loc demo` arguments.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {}
/// `citrus-loc fit-dz` arguments.
#[derive(Debug, clap::Args)]
pub struct FitDzArgs {}
/// `citrus-loc eval locate` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalLocateArgs {}
/// Runs `run`.
pub fn run(_a: &RunArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("run: not implemented yet"))
}
/// Runs `demo`.
pub fn demo(_a: &DemoArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("demo: not implemented yet"))
}
/// Runs `fit-dz`.
pub fn fit_dz(_a: &FitDzArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("fit-dz: not implemented yet"))
}
/// Runs `eval locate`.
pub fn eval_locate(_a: &EvalLocateArgs, _json: bool) -> Result<()> {
    Err(Error::invalid("eval locate: not implemented yet"))
}
