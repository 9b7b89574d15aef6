//! Pinhole camera intrinsics of the depth-aligned colour image: focal lengths and principal point in
//! pixels, and the image size they belong to.
//!
//! Three file formats are read:
//! - JSON: `{"fx_px", "fy_px", "cx_px", "cy_px", "width", "height"}` (the format this crate writes), or
//!   the short keys `fx, fy, cx, cy` (as in RealSense dumps such as `trunk_camera.json`);
//! - ROS `CameraInfo` YAML: `K`/`k` (row-major 3x3, `[fx 0 cx 0 fy cy 0 0 1]`) with `width`/`height`, or
//!   the calibration-file form `camera_matrix: {data: [...]}` with `image_width`/`image_height`;
//! - ZED calibration `SN*.conf` (INI): the `[LEFT_CAM_<RES>]` section chosen by the image resolution.
//!
//! Every loaded camera is checked: finite values, `0 < fx, fy <= 100000` px, the principal point inside
//! the image, and (where the caller knows it) the image size equal to the frame's.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Largest focal length accepted, in pixels; anything above is taken for a unit mistake.
pub const MAX_FOCAL_PX: f64 = 100_000.0;
/// Smallest focal length accepted, in pixels: below one pixel a lens sees more than a half-sphere
/// across one pixel, and distances come out infinite (e.g. fx = 1e-30 from a unit mistake).
pub const MIN_FOCAL_PX: f64 = 1.0;

/// Pinhole intrinsics in pixels, for images of `width` x `height` pixels.
///
/// Projection: `u = fx_px * X / Z + cx_px`, `v = fy_px * Y / Z + cy_px` (X right, Y down, Z forward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Focal length along u, in pixels.
    #[serde(alias = "fx")]
    pub fx_px: f64,
    /// Focal length along v, in pixels.
    #[serde(alias = "fy")]
    pub fy_px: f64,
    /// Principal point u0, in pixels (pixel centres at integer coordinates).
    #[serde(alias = "cx", alias = "u0")]
    pub cx_px: f64,
    /// Principal point v0, in pixels.
    #[serde(alias = "cy", alias = "v0")]
    pub cy_px: f64,
    /// Image width in pixels.
    #[serde(alias = "image_width")]
    pub width: u32,
    /// Image height in pixels.
    #[serde(alias = "image_height")]
    pub height: u32,
}

/// Nominal ZED 2 left-camera intrinsics at 1080p (1920x1080, `LEFT_CAM_FHD`), used for the synthetic
/// scenes: typical factory values of the model, not the calibration of a particular unit.
pub const ZED2_FHD: CameraIntrinsics =
    CameraIntrinsics { fx_px: 1060.0, fy_px: 1060.0, cx_px: 960.0, cy_px: 540.0, width: 1920, height: 1080 };

/// The camera file formats [`CameraIntrinsics::load`] understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraFormat {
    /// JSON object with the intrinsics.
    Json,
    /// ROS `CameraInfo` YAML.
    RosYaml,
    /// ZED calibration INI (`SN*.conf`).
    ZedConf,
}

/// ZED resolutions and the section suffix of each: `[LEFT_CAM_<suffix>]`.
pub const ZED_RESOLUTIONS: &[(u32, u32, &str)] = &[
    (2208, 1242, "2K"),
    (1920, 1080, "FHD"),
    (1920, 1200, "FHD1200"),
    (1280, 720, "HD"),
    (960, 600, "SVGA"),
    (672, 376, "VGA"),
];

impl CameraIntrinsics {
    /// Projects a camera-frame point (mm, Z > 0) to pixel coordinates `(u, v)`.
    pub fn project(&self, p_mm: [f64; 3]) -> [f64; 2] {
        [self.fx_px * p_mm[0] / p_mm[2] + self.cx_px, self.fy_px * p_mm[1] / p_mm[2] + self.cy_px]
    }

    /// Back-projects pixel `(u, v)` at depth `z_mm` to a camera-frame point in mm.
    pub fn back_project(&self, u_px: f64, v_px: f64, z_mm: f64) -> [f64; 3] {
        [(u_px - self.cx_px) * z_mm / self.fx_px, (v_px - self.cy_px) * z_mm / self.fy_px, z_mm]
    }

    /// Checks that the values are plausible: finite, `0 < fx, fy <= MAX_FOCAL_PX`, a non-empty image and
    /// the principal point inside it. The message says which value is wrong.
    pub fn check(&self) -> std::result::Result<(), String> {
        let vals = [("fx", self.fx_px), ("fy", self.fy_px), ("cx", self.cx_px), ("cy", self.cy_px)];
        for (name, v) in vals {
            if !v.is_finite() {
                return Err(format!("{name} = {v} is not a finite number"));
            }
        }
        for (name, v) in [("fx", self.fx_px), ("fy", self.fy_px)] {
            if !(MIN_FOCAL_PX..=MAX_FOCAL_PX).contains(&v) {
                return Err(format!("{name} = {v} px is outside [{MIN_FOCAL_PX}, {MAX_FOCAL_PX}]"));
            }
        }
        if self.width == 0 || self.height == 0 {
            return Err(format!("image size {}x{} is empty", self.width, self.height));
        }
        if self.cx_px < 0.0 || self.cx_px > self.width as f64 {
            return Err(format!("cx = {} px is outside the image width {}", self.cx_px, self.width));
        }
        if self.cy_px < 0.0 || self.cy_px > self.height as f64 {
            return Err(format!("cy = {} px is outside the image height {}", self.cy_px, self.height));
        }
        Ok(())
    }

    /// [`check`](Self::check) as an [`Error::InvalidInput`].
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(|m| Error::invalid(format!("camera: {m}")))
    }

    /// An error unless the camera is for `width` x `height` images.
    pub fn check_size(&self, width: u32, height: u32) -> std::result::Result<(), String> {
        if self.width != width || self.height != height {
            return Err(format!(
                "camera is for {}x{} images but the frame is {width}x{height}",
                self.width, self.height
            ));
        }
        Ok(())
    }

    /// Loads and validates a camera file, the format chosen by [`CameraFormat::guess`]. `frame_size`
    /// (`(width, height)` px) is required for ZED files (it picks the section) and, when given, must equal
    /// the camera's image size. Errors name the file.
    ///
    /// ```
    /// use citrus_loc::camera::CameraIntrinsics;
    /// let dir = std::env::temp_dir().join(format!("citrus-camera-doc-{}", std::process::id()));
    /// std::fs::create_dir_all(&dir)?;
    /// // A ROS CameraInfo YAML (camera_calibration's format).
    /// let path = dir.join("left.yaml");
    /// std::fs::write(&path, "image_width: 1280\nimage_height: 720\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [910.0, 0.0, 640.5, 0.0, 910.0, 360.5, 0.0, 0.0, 1.0]\n")?;
    /// let cam = CameraIntrinsics::load(&path, Some((1280, 720)))?;
    /// assert_eq!((cam.fx_px, cam.cx_px, cam.width), (910.0, 640.5, 1280));
    /// // The frame size must match the camera's.
    /// assert!(CameraIntrinsics::load(&path, Some((640, 480))).is_err());
    /// # std::fs::remove_dir_all(&dir)?;
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn load(path: &Path, frame_size: Option<(u32, u32)>) -> Result<Self> {
        let text = crate::files::read_capped_string(path, crate::files::MAX_TEXT_BYTES, "camera file")?;
        // A byte order mark (as some Windows editors write) is not part of the text.
        let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
        let format = CameraFormat::guess(path, text);
        let cam = match format {
            CameraFormat::Json => Self::parse_json(text),
            CameraFormat::RosYaml => Self::parse_ros_yaml(text),
            CameraFormat::ZedConf => match frame_size {
                Some((w, h)) => Self::parse_zed_conf(text, w, h),
                None => Err("a ZED calibration file needs the image size to choose its section".into()),
            },
        }
        .map_err(|m| Error::file(path, m))?;
        cam.check().map_err(|m| Error::file(path, m))?;
        if let Some((w, h)) = frame_size {
            cam.check_size(w, h).map_err(|m| Error::file(path, m))?;
        }
        Ok(cam)
    }

    /// Writes the camera as JSON in this crate's format, atomically.
    pub fn save_json(&self, path: &Path) -> Result<()> {
        crate::files::write_json(path, self)
    }

    /// Parses the JSON form (long or short keys; a UTF-8 byte order mark is skipped); no validation.
    /// An error names the field and the type it expects.
    ///
    /// ```
    /// use citrus_loc::camera::CameraIntrinsics;
    /// let e = CameraIntrinsics::parse_json(r#"{"fx": "1060", "fy": 1060, "cx": 960, "cy": 540, "width": 1920, "height": 1080}"#);
    /// assert!(e.unwrap_err().contains("fx_px (or fx): expected a number"));
    /// ```
    pub fn parse_json(text: &str) -> std::result::Result<Self, String> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not valid JSON ({e})"))?;
        let obj = v.as_object().ok_or_else(|| {
            format!("expected a JSON object with fx_px, fy_px, cx_px, cy_px, width, height; got {}", json_kind(&v))
        })?;
        let field = |names: &[&str]| -> std::result::Result<&serde_json::Value, String> {
            names.iter().find_map(|n| obj.get(*n)).ok_or_else(|| format!("no field {}", field_names(names)))
        };
        let num = |names: &[&str]| -> std::result::Result<f64, String> {
            let v = field(names)?;
            v.as_f64().ok_or_else(|| {
                format!("field {}: expected a number (pixels), got {}", field_names(names), json_kind(v))
            })
        };
        let whole = |names: &[&str]| -> std::result::Result<u32, String> {
            let v = field(names)?;
            v.as_u64().and_then(|n| u32::try_from(n).ok()).ok_or_else(|| {
                format!("field {}: expected a whole number of pixels, got {}", field_names(names), json_kind(v))
            })
        };
        Ok(CameraIntrinsics {
            fx_px: num(&["fx_px", "fx"])?,
            fy_px: num(&["fy_px", "fy"])?,
            cx_px: num(&["cx_px", "cx", "u0"])?,
            cy_px: num(&["cy_px", "cy", "v0"])?,
            width: whole(&["width", "image_width"])?,
            height: whole(&["height", "image_height"])?,
        })
    }

    /// Parses a ROS `CameraInfo` YAML file (`camera_calibration`'s `camera_matrix.data`,
    /// `image_width`, `image_height`, or a `CameraInfo` message's `k`/`K`, `width`, `height`); no
    /// validation.
    pub fn parse_ros_yaml(text: &str) -> std::result::Result<Self, String> {
        let docs = yaml_rust2::YamlLoader::load_from_str(text).map_err(|e| {
            // The commonest hand-edit slip, said plainly.
            let open = text.matches('[').count() > text.matches(']').count();
            let hint = if open { "; a '[' list has no closing ']'" } else { "" };
            format!("not valid YAML ({e}){hint}")
        })?;
        let doc = docs.first().ok_or("an empty YAML document")?;
        let mut flat = Vec::new();
        flatten_yaml(doc, "", &mut flat);
        let get = |keys: &[&str]| keys.iter().find_map(|k| flat.iter().find(|(p, _)| p == k).map(|(_, v)| *v));
        let k = get(&["K", "k", "camera_matrix.data", "camera_matrix"])
            .ok_or("no camera matrix (K, k or camera_matrix.data)")?;
        let k = yaml_numbers(k).map_err(|e| format!("camera matrix: {e}"))?;
        if k.len() != 9 {
            return Err(format!("camera matrix has {} values, expected 9", k.len()));
        }
        if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(format!("camera matrix {k:?} is not of the form [fx 0 cx 0 fy cy 0 0 1]"));
        }
        let dim = |keys: &[&str], what: &str| -> std::result::Result<u32, String> {
            let v = get(keys).ok_or(format!("no {what} ({})", keys.join(" or ")))?;
            v.as_i64()
                .and_then(|n| u32::try_from(n).ok())
                .ok_or(format!("{what} '{}' is not a whole number", yaml_text(v)))
        };
        Ok(CameraIntrinsics {
            fx_px: k[0],
            fy_px: k[4],
            cx_px: k[2],
            cy_px: k[5],
            width: dim(&["width", "image_width"], "width")?,
            height: dim(&["height", "image_height"], "height")?,
        })
    }

    /// Parses a ZED calibration file, section `[LEFT_CAM_<RES>]` for a `width` x `height` image; no
    /// validation beyond the presence of the four keys.
    pub fn parse_zed_conf(text: &str, width: u32, height: u32) -> std::result::Result<Self, String> {
        let (_, _, res) = ZED_RESOLUTIONS.iter().find(|(w, h, _)| *w == width && *h == height).ok_or_else(|| {
            let known: Vec<String> = ZED_RESOLUTIONS.iter().map(|(w, h, n)| format!("{n} {w}x{h}")).collect();
            format!("{width}x{height} is not a ZED resolution ({})", known.join(", "))
        })?;
        let section = format!("LEFT_CAM_{res}");
        let ini = ini::Ini::load_from_str(text).map_err(|e| format!("not an INI file: {e}"))?;
        // Section and key names are matched without regard to case, as the ZED SDK does.
        let props = ini
            .iter()
            .find(|(name, _)| name.is_some_and(|n| n.trim().eq_ignore_ascii_case(&section)))
            .map(|(_, p)| p)
            .ok_or(format!("no section [{section}] for {width}x{height}"))?;
        let get = |k: &str| -> std::result::Result<f64, String> {
            let v = props
                .iter()
                .find(|(key, _)| key.trim().eq_ignore_ascii_case(k))
                .map(|(_, v)| v.trim())
                .ok_or(format!("section [{section}] has no {k}"))?;
            v.parse().map_err(|_| format!("section [{section}]: {k} = '{v}' is not a number"))
        };
        Ok(CameraIntrinsics {
            fx_px: get("fx")?,
            fy_px: get("fy")?,
            cx_px: get("cx")?,
            cy_px: get("cy")?,
            width,
            height,
        })
    }
}

/// `fx_px (or fx)`: a field's name and its aliases.
fn field_names(names: &[&str]) -> String {
    match names {
        [first, rest @ ..] if !rest.is_empty() => format!("{first} (or {})", rest.join(", ")),
        _ => names.join(""),
    }
}

/// What a JSON value is, in words, with the value when short (`the string "1060"`, `1920.5`).
fn json_kind(v: &serde_json::Value) -> String {
    use serde_json::Value;
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("the boolean {b}"),
        Value::Number(n) => format!("{n}"),
        Value::String(t) if t.len() <= 40 => format!("the string \"{t}\""),
        Value::String(_) => "a string".into(),
        Value::Array(_) => "an array".into(),
        Value::Object(_) => "an object".into(),
    }
}

impl CameraFormat {
    /// The format of a camera file: by extension (`.json`, `.yaml`/`.yml`, `.conf`/`.ini`), else by
    /// content (`{` = JSON, a `[LEFT_CAM_` section = ZED, otherwise YAML).
    pub fn guess(path: &Path, text: &str) -> Self {
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        match ext.as_str() {
            "json" => CameraFormat::Json,
            "yaml" | "yml" => CameraFormat::RosYaml,
            "conf" | "ini" => CameraFormat::ZedConf,
            _ if text.trim_start().starts_with('{') => CameraFormat::Json,
            _ if text.to_ascii_uppercase().contains("[LEFT_CAM_") => CameraFormat::ZedConf,
            _ => CameraFormat::RosYaml,
        }
    }
}

/// Every key of a YAML mapping with its dotted path (`camera_matrix.data`).
fn flatten_yaml<'a>(node: &'a yaml_rust2::Yaml, prefix: &str, out: &mut Vec<(String, &'a yaml_rust2::Yaml)>) {
    if let yaml_rust2::Yaml::Hash(h) = node {
        for (k, v) in h {
            let key = yaml_text(k);
            let path = if prefix.is_empty() { key } else { format!("{prefix}.{key}") };
            flatten_yaml(v, &path, out);
            out.push((path, v));
        }
    }
}

/// A scalar as text, for keys and messages.
fn yaml_text(v: &yaml_rust2::Yaml) -> String {
    use yaml_rust2::Yaml;
    match v {
        Yaml::Real(s) | Yaml::String(s) => s.clone(),
        Yaml::Integer(i) => i.to_string(),
        Yaml::Boolean(b) => b.to_string(),
        other => format!("{other:?}"),
    }
}

/// A YAML list of numbers (integers or reals).
fn yaml_numbers(v: &yaml_rust2::Yaml) -> std::result::Result<Vec<f64>, String> {
    let items = v.as_vec().ok_or_else(|| format!("'{}' is not a list", yaml_text(v)))?;
    items
        .iter()
        .map(|t| {
            t.as_f64().or_else(|| t.as_i64().map(|i| i as f64)).ok_or(format!("'{}' is not a number", yaml_text(t)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_back_project() {
        let c = ZED2_FHD;
        let p = c.back_project(1234.5, 87.25, 731.0);
        let uv = c.project(p);
        assert!((uv[0] - 1234.5).abs() < 1e-9 && (uv[1] - 87.25).abs() < 1e-9);
        // X = (u - u0) Z / fx by hand.
        assert!((p[0] - (1234.5 - 960.0) * 731.0 / 1060.0).abs() < 1e-12);
    }

    #[test]
    fn zed2_default_is_valid() {
        ZED2_FHD.check().unwrap();
    }

    #[test]
    fn check_rejects_absurd_values() {
        let mut c = ZED2_FHD;
        c.fx_px = f64::NAN;
        assert!(c.check().unwrap_err().contains("fx"));
        c = ZED2_FHD;
        c.fy_px = 0.0;
        assert!(c.check().unwrap_err().contains("fy"));
        c = ZED2_FHD;
        c.fx_px = 2.0e5;
        assert!(c.check().is_err());
        c = ZED2_FHD;
        c.cx_px = 1921.0;
        assert!(c.check().unwrap_err().contains("cx"));
        c = ZED2_FHD;
        c.cy_px = -1.0;
        assert!(c.check().unwrap_err().contains("cy"));
        c = ZED2_FHD;
        c.width = 0;
        assert!(c.check().is_err());
    }

    #[test]
    fn ros_yaml_block_and_flow_lists() {
        let y = "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  data: [600, 0, 320.5,\n    0, 601, 240, 0, 0, 1] # note\n";
        let c = CameraIntrinsics::parse_ros_yaml(y).unwrap();
        assert_eq!((c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width, c.height), (600.0, 601.0, 320.5, 240.0, 640, 480));
        let block = "width: 4\nheight: 2\nk:\n- 1\n- 0\n- 2\n- 0\n- 1\n- 1\n- 0\n- 0\n- 1\n";
        assert_eq!(CameraIntrinsics::parse_ros_yaml(block).unwrap().cx_px, 2.0);
        assert!(CameraIntrinsics::parse_ros_yaml("k: [1, 2").unwrap_err().contains("YAML"));
    }
}
