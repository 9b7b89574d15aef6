//! The `citrus-loc` command-line tool.

mod cli;

use clap::{Parser, Subcommand};
use cli::{detect, pipeline, restore, run, segment};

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
    Run(Box<pipeline::RunArgs>),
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
}

fn main() {
    #[cfg(feature = "live")]
    let args = match cli::node::expand_params(std::env::args_os().collect(), &<Cli as clap::CommandFactory>::command())
    {
        Ok(a) => a,
        Err(e) => {
            eprintln!("citrus-loc: --params-file: {e}");
            std::process::exit(2);
        }
    };
    #[cfg(not(feature = "live"))]
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let cli = Cli::parse_from(args);
    let json = cli.json;
    let r = match &cli.cmd {
        Cmd::Demo(a) => pipeline::demo(a, json),
        Cmd::Run(a) => pipeline::run(a, json),
        Cmd::Detect(a) => detect::detect(a, json),
        Cmd::Segment(a) => segment::segment(a, json),
        Cmd::Restore(a) => restore::restore(a, json),
        Cmd::FitDz(a) => run::fit_dz(a, json),
        #[cfg(feature = "live")]
        Cmd::Node(a) => cli::node::node(a, json),
        Cmd::Eval(Eval::Restore(a)) => restore::eval_restore(a, json),
        Cmd::Eval(Eval::Detect(a)) => detect::eval_detect(a, json),
        Cmd::Eval(Eval::Locate(a)) => run::eval_locate(a, json),
    };
    if let Err(e) = r {
        eprintln!("citrus-loc: {e}");
        std::process::exit(1);
    }
}
