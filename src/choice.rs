//! The names of the options' choices (`--format yolox`, `backend="cpu"`), one table per enum, with
//! a [`FromStr`](std::str::FromStr) built on it. The Python bindings parse through these, without
//! clap; the CLI's clap names are held to the same tables by a test.
//!
//! ```
//! use citrus_loc::detect::Format;
//! let f: Format = "yolox".parse()?;
//! assert_eq!(f, Format::Yolox);
//! let e = "yolo".parse::<Format>().unwrap_err().to_string();
//! assert!(e.contains("yolov5, yolov8, yolox"), "{e}");
//! # Ok::<(), citrus_loc::Error>(())
//! ```

use crate::error::{Error, Result};

/// An enum whose values have fixed names.
pub trait Choice: Sized + Copy + PartialEq + 'static {
    /// Every value with its name, as the CLI and the bindings spell it.
    const NAMES: &'static [(&'static str, Self)];

    /// The value's name.
    fn choice_name(self) -> &'static str {
        Self::NAMES.iter().find(|(_, v)| *v == self).map_or("?", |(n, _)| n)
    }
}

/// The value named `s`, or an error listing the names.
pub fn parse<T: Choice>(s: &str) -> Result<T> {
    T::NAMES.iter().find(|(n, _)| *n == s).map(|&(_, v)| v).ok_or_else(|| {
        let names: Vec<&str> = T::NAMES.iter().map(|(n, _)| *n).collect();
        Error::invalid(format!("{s:?} is not one of {}", names.join(", ")))
    })
}

macro_rules! choices {
    ($($t:ty { $($v:expr => $n:literal),+ $(,)? })+) => {$(
        impl Choice for $t {
            const NAMES: &'static [(&'static str, Self)] = &[$(($n, $v)),+];
        }
        impl std::str::FromStr for $t {
            type Err = Error;
            fn from_str(s: &str) -> Result<Self> {
                parse(s)
            }
        }
    )+};
}

use crate::backend::Backend;
use crate::detect::{ChannelOrder, ExecutionProvider, Format, LetterboxAlign, PixelScale, Runtime};
use crate::locate::{DiameterMode, Q0Depth, SizeMode, WidthMode};
use crate::restore::Method;
use crate::restore::depth_io::DepthUnits;

choices! {
    Format { Format::Yolov5 => "yolov5", Format::Yolov8 => "yolov8", Format::Yolox => "yolox" }
    Runtime { Runtime::Tract => "tract", Runtime::OnnxRuntime => "onnxruntime" }
    ExecutionProvider {
        ExecutionProvider::Cpu => "cpu", ExecutionProvider::Cuda => "cuda", ExecutionProvider::TensorRt => "tensorrt"
    }
    ChannelOrder { ChannelOrder::Rgb => "rgb", ChannelOrder::Bgr => "bgr" }
    PixelScale { PixelScale::Unit => "unit", PixelScale::Byte => "byte" }
    LetterboxAlign { LetterboxAlign::Centre => "centre", LetterboxAlign::BottomRight => "bottom-right" }
    Backend { Backend::Auto => "auto", Backend::Gpu => "gpu", Backend::Cpu => "cpu" }
    Method {
        Method::Kriging => "kriging",
        Method::Idw => "idw",
        Method::Nearest => "nearest",
        Method::FillFromLeft => "fill-from-left",
        Method::FarestFromAround => "farest-from-around",
        Method::NearestFromAround => "nearest-from-around",
    }
    WidthMode { WidthMode::OuterEdges => "outer-edges", WidthMode::PixelCentres => "pixel-centres" }
    DiameterMode { DiameterMode::AxisDifference => "axis-difference", DiameterMode::Chord => "chord" }
    SizeMode { SizeMode::Algorithm1 => "algorithm1", SizeMode::Fit => "fit" }
    Q0Depth { Q0Depth::Surface => "surface", Q0Depth::Pixel => "pixel" }
    DepthUnits { DepthUnits::Mm => "mm", DepthUnits::M => "m" }
}

#[cfg(all(test, feature = "cli"))]
mod tests {
    use super::*;

    /// clap's names (what the CLI parses) are exactly the table's, value for value.
    fn agree<T: Choice + clap::ValueEnum + std::fmt::Debug>() {
        let clap_names: Vec<(String, T)> = T::value_variants()
            .iter()
            .map(|v| (v.to_possible_value().expect("a named value").get_name().to_string(), *v))
            .collect();
        let table: Vec<(String, T)> = T::NAMES.iter().map(|&(n, v)| (n.to_string(), v)).collect();
        assert_eq!(clap_names, table);
        for (n, v) in &table {
            assert_eq!(parse::<T>(n).unwrap(), *v);
            assert_eq!(v.choice_name(), n);
        }
    }

    #[test]
    fn clap_and_the_tables_agree() {
        agree::<Format>();
        agree::<Runtime>();
        agree::<ExecutionProvider>();
        agree::<ChannelOrder>();
        agree::<PixelScale>();
        agree::<LetterboxAlign>();
        agree::<Backend>();
        agree::<Method>();
        agree::<WidthMode>();
        agree::<DiameterMode>();
        agree::<SizeMode>();
        agree::<Q0Depth>();
        agree::<DepthUnits>();
    }

    #[test]
    fn an_unknown_name_lists_the_names() {
        let e = parse::<Backend>("gpux").unwrap_err().to_string();
        assert!(e.contains("\"gpux\" is not one of auto, gpu, cpu"), "{e}");
    }
}
