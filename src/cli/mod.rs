//! The command-line tool's subcommands; `src/main.rs` only parses and dispatches.

#[cfg(feature = "ros2")]
pub mod bag;
pub mod batch;
pub mod checks;
pub mod depth_check;
pub mod detect;
pub mod eval_compare;
pub mod folder;
#[cfg(feature = "live")]
pub mod node;
pub mod pipeline;
pub mod restore;
pub mod run;
pub mod run_common;
pub mod segment;
pub mod signals;
pub mod track;
pub mod track_demo;
pub mod walk;

use citrus_loc::error::{Error, Result};

/// Prints `value` as pretty JSON on stdout.
pub fn print_json<T: serde::Serialize>(value: &T) -> Result<()> {
    let s = serde_json::to_string_pretty(value).map_err(|e| Error::invalid(format!("JSON: {e}")))?;
    println!("{s}");
    Ok(())
}

/// Creates the output folder `--out` (and its parents); a path that exists and is not a folder is
/// an error saying so, not the system's "File exists".
pub fn create_out_dir(out: &std::path::Path) -> Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(Error::invalid(format!(
            "--out {}: is a file, expected a folder (it is created when missing)",
            out.display()
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))
}
