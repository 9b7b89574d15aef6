//! The `citrus-loc` command-line tool.

mod cli;

use clap::{Parser, Subcommand};
use cli::{batch, detect, pipeline, restore, run, run_common, segment};

/// Finds ripe citrus in orchard RGB-D frames: detection, segmentation, depth restoration, 3D localization.
#[derive(Parser)]
#[command(name = "citrus-loc", version, about)]
struct Cli {
    /// Print the result as JSON on stdout.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Generate a synthetic orchard scene with ground truth, run the whole chain, report the errors.
    Demo(pipeline::DemoArgs),
    /// Run the whole chain on RGB-D frames (one pair or folders).
    Run(Box<run_common::RunArgs>),
    /// Detect fruit boxes with an ONNX model or the colour proposals.
    Detect(detect::DetectArgs),
    /// Extract the fruit region (I_O, I_C) inside given boxes.
    Segment(segment::SegmentArgs),
    /// Restore missing depth inside a region by kriging or a baseline.
    Restore(restore::RestoreArgs),
    /// Fit the d_z regression from measured diameters.
    FitDz(run::FitDzArgs),
    /// Run the chain as a live ROS 2 node: camera topics in, Detection3DArray and markers out.
    #[cfg(feature = "live")]
    Node(Box<cli::node::NodeArgs>),
    /// Evaluation experiments.
    #[command(subcommand)]
    Eval(Eval),
}

#[derive(Subcommand)]
enum Eval {
    /// The paper's depth-restoration experiment on one depth map.
    Restore(restore::EvalRestoreArgs),
    /// Detection P/R/F1 against YOLO labels.
    Detect(detect::EvalDetectArgs),
    /// Localization errors against measured values.
    Locate(run::EvalLocateArgs),
    /// Tracking metrics (MOTA, IDF1, HOTA, ID switches, count error) against MOTChallenge truth.
    Track(cli::track::EvalTrackArgs),
}

/// `cmd` and its subcommands with negative numbers taken as values (`--k -1` reaches the flag's
/// own check, which names it, instead of clap's "unexpected argument '-1'").
fn negative_numbers(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| a.allow_negative_numbers(true)).mut_subcommands(negative_numbers)
}

/// `node` takes a flag twice when a `--params-file` gave it too: the later one, from the command
/// line, wins.
fn params_override(cmd: clap::Command) -> clap::Command {
    cmd.mut_subcommands(|c| if c.get_name() == "node" { c.args_override_self(true) } else { c })
}

/// Without `XDG_RUNTIME_DIR` the Vulkan loader prints "error:" lines while it looks for its
/// settings there; a private folder (mode 0700, this user's) is set before any instance is made.
fn private_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::{DirBuilderExt, MetadataExt};
        // SAFETY: getuid(2) cannot fail.
        let uid = unsafe { libc::getuid() };
        let dir = std::env::temp_dir().join(format!("citrus-loc-runtime-{uid}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        let ours = std::fs::symlink_metadata(&dir).is_ok_and(|m| m.is_dir() && m.uid() == uid && m.mode() & 0o077 == 0);
        if ours {
            // SAFETY: at the start of main, before any other thread exists.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    }
}

fn main() {
    use clap::{CommandFactory, FromArgMatches};
    private_runtime_dir();
    #[cfg(feature = "live")]
    let args = match cli::node::expand_params(std::env::args_os().collect(), &Cli::command()) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("citrus-loc: --params-file: {e}");
            std::process::exit(2);
        }
    };
    #[cfg(not(feature = "live"))]
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let matches = params_override(negative_numbers(Cli::command())).get_matches_from(args);
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let json = cli.json;
    let r = match &cli.cmd {
        Cmd::Demo(a) => match a.sequence {
            Some(n) => cli::track_demo::demo_sequence(a, n, json),
            None => pipeline::demo(a, json),
        },
        Cmd::Run(a) => batch::run(a, json),
        Cmd::Detect(a) => detect::detect(a, json),
        Cmd::Segment(a) => segment::segment(a, json),
        Cmd::Restore(a) => restore::restore(a, json),
        Cmd::FitDz(a) => run::fit_dz(a, json),
        #[cfg(feature = "live")]
        Cmd::Node(a) => cli::node::node(a, json),
        Cmd::Eval(Eval::Restore(a)) => restore::eval_restore(a, json),
        Cmd::Eval(Eval::Detect(a)) => detect::eval_detect(a, json),
        Cmd::Eval(Eval::Locate(a)) => run::eval_locate(a, json),
        Cmd::Eval(Eval::Track(a)) => cli::track::eval_track(a, json),
    };
    let code = match r {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("citrus-loc: {e}");
            1
        }
    };
    // A run stopped by SIGINT or SIGTERM exits as the shell reports a signal: 128 + its number.
    // The live node exits 0, as ROS nodes do.
    #[cfg(feature = "live")]
    let node = matches!(cli.cmd, Cmd::Node(_));
    #[cfg(not(feature = "live"))]
    let node = false;
    match cli::signals::received() {
        Some(sig) if !node => std::process::exit(128 + sig),
        _ => std::process::exit(code),
    }
}
