//! citrus-loc: finds ripe citrus in orchard RGB-D frames and tells a harvesting robot where each fruit
//! is in 3D and how big it is (Hou et al. 2022, Front. Plant Sci. 13:972445).
//!
//! The chain: [`detect`] gives 2D boxes; [`segment`] extracts the fruit region of each box (Cr-Cb map,
//! Otsu, morphology, hole fill, main region, convex hull); [`restore`] fills the depth the stereo
//! camera lost inside it by kriging; [`locate`] turns it into diameters, centre, distance and a 3D box.
//! Every stage between the boxes and the restored depth runs as a WGSL compute shader ([`gpu`]) and
//! has a CPU mirror in Rust of the same name.
#![warn(missing_docs)]

pub mod backend;
pub mod camera;
pub mod choice;
pub mod detect;
pub mod dz_model;
pub mod error;
pub mod files;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod image_io;
pub mod image_ref;
pub mod jpeg;
pub mod locate;
pub mod output;
pub mod overlay;
mod par;
pub mod pipeline;
pub mod rect;
pub mod restore;
pub mod rng;
#[cfg(feature = "ros2")]
pub mod ros2;
pub mod runner;
pub mod segment;
pub mod size_fit;
mod stats;
pub mod synth;
pub mod track;

pub use backend::{Backend, BackendUsed};

// The Rust code of the README and of every page in docs/ is compiled as doctests, so that an
// example that stops compiling fails CI (tests/docs_compiled.rs checks that every page is listed).
macro_rules! doc_pages {
    ($($name:ident = $path:literal),* $(,)?) => {
        $(#[cfg(doctest)]
        #[doc = include_str!($path)]
        struct $name;)*
    };
}
doc_pages! {
    ReadmeDoc = "../README.md",
    ArchitectureDoc = "../docs/architecture.md",
    BenchmarksDoc = "../docs/benchmarks.md",
    CliDoc = "../docs/cli.md",
    DetectionDoc = "../docs/detection.md",
    FormatsDoc = "../docs/formats.md",
    LocalizationDoc = "../docs/localization.md",
    PythonDoc = "../docs/python.md",
    RestorationDoc = "../docs/restoration.md",
    Ros2Doc = "../docs/ros2.md",
    SegmentationDoc = "../docs/segmentation.md",
    TestingDoc = "../docs/testing.md",
    ThroughputDoc = "../docs/throughput.md",
    TrackingDoc = "../docs/tracking.md",
}
#[cfg(all(doctest, feature = "gpu"))]
#[doc = include_str!("../docs/gpu.md")]
struct GpuDoc;
pub use error::{Error, Result};
pub use image_ref::RgbRef;
