//! A frame JSON (`citrus-loc.frame/1`, as `run` writes it) read back as the tracker's input, so that
//! a finished run can be tracked again from its files.

use super::Observation;
use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use crate::rect::PixelBox;
use serde::Deserialize;

/// What the tracker needs of one frame JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameObservations {
    /// The frame's camera.
    pub camera: CameraIntrinsics,
    /// Its fruit, in the JSON's order.
    pub fruits: Vec<Observation>,
    /// Header stamp of the colour image, ns (frames from a bag).
    pub stamp_ns: Option<u64>,
}

#[derive(Deserialize)]
struct FrameJson {
    camera: CameraIntrinsics,
    fruits: Vec<FruitJson>,
    #[serde(default)]
    stamp_ns: Option<u64>,
}

#[derive(Deserialize)]
struct FruitJson {
    bbox: PixelBox,
    score: f32,
    #[serde(default)]
    restore: Option<RestoreJson>,
    #[serde(default)]
    location: Option<LocationJson>,
}

#[derive(Deserialize)]
struct RestoreJson {
    median_mm: Option<f64>,
}

#[derive(Deserialize)]
struct LocationJson {
    dx_mm: Option<f64>,
    dy_mm: Option<f64>,
    dz_mm: Option<f64>,
    centre_mm: Option<[f64; 3]>,
}

impl FruitJson {
    fn observation(&self) -> Observation {
        let l = self.location.as_ref();
        let centre = l.and_then(|l| l.centre_mm);
        Observation {
            bbox: self.bbox,
            score: self.score,
            centre_mm: centre,
            depth_mm: centre.map(|c| c[2]).or(self.restore.as_ref().and_then(|r| r.median_mm)),
            size_mm: [l.and_then(|l| l.dx_mm), l.and_then(|l| l.dy_mm), l.and_then(|l| l.dz_mm)],
        }
    }
}

impl FrameObservations {
    /// From a parsed frame JSON; the error says which field is missing or malformed.
    pub fn from_json(v: &serde_json::Value) -> Result<Self> {
        let f: FrameJson = FrameJson::deserialize(v)
            .map_err(|e| Error::invalid(format!("frame JSON: {e} (expected the fields of citrus-loc.frame/1)")))?;
        f.camera.validate()?;
        Ok(FrameObservations {
            camera: f.camera,
            fruits: f.fruits.iter().map(FruitJson::observation).collect(),
            stamp_ns: f.stamp_ns,
        })
    }
}
