//! The ROS 2 messages a bag run reads (`sensor_msgs/msg/Image`, `CompressedImage`, `CameraInfo`) and
//! writes (`vision_msgs/msg/Detection3DArray`, `visualization_msgs/msg/MarkerArray`), with the ros2msg
//! schema text of the written ones: the definition, then every dependency after a line of `=` and
//! `MSG: pkg/Name`, as rosbag2 embeds them, so that any reader decodes them without the packages.
//!
//! Layouts are those of ROS 2 Humble and later (vision_msgs 4, visualization_msgs with textures
//! and mesh files).

use super::cdr::{CdrReader, CdrResult, CdrWriter};
use crate::camera::CameraIntrinsics;
use image::RgbImage;

/// `std_msgs/msg/Header`: the stamp (ns since the epoch) and the frame.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// `stamp` as nanoseconds (sec * 1e9 + nanosec; negative seconds clamp to 0).
    pub stamp_ns: u64,
    /// `frame_id`.
    pub frame_id: String,
}

impl Header {
    /// Reads a header.
    pub fn read(r: &mut CdrReader) -> CdrResult<Self> {
        let sec = r.i32("header.stamp.sec")?;
        let nanosec = r.u32("header.stamp.nanosec")?;
        let frame_id = r.string("header.frame_id")?;
        Ok(Header { stamp_ns: sec.max(0) as u64 * 1_000_000_000 + nanosec as u64, frame_id })
    }

    /// Writes a header.
    pub fn write(&self, w: &mut CdrWriter) {
        w.i32((self.stamp_ns / 1_000_000_000).min(i32::MAX as u64) as i32);
        w.u32((self.stamp_ns % 1_000_000_000) as u32);
        w.string(&self.frame_id);
    }
}

/// Reads only the header of a message that starts with one (every message this module reads).
pub fn read_header(msg: &[u8]) -> CdrResult<Header> {
    Header::read(&mut CdrReader::new(msg)?)
}

/// The `stamp.sec` of a message's header as written (negative before 1970, where
/// [`Header::stamp_ns`] clamps to 0).
pub fn read_stamp_sec(msg: &[u8]) -> CdrResult<i32> {
    CdrReader::new(msg)?.i32("header.stamp.sec")
}

/// `sensor_msgs/msg/Image`, borrowing its pixel data from the message.
#[derive(Debug, Clone)]
pub struct Image<'a> {
    /// Header.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `16UC1`, ...).
    pub encoding: String,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// `step * height` bytes.
    pub data: &'a [u8],
}

impl<'a> Image<'a> {
    /// Decodes the message.
    pub fn decode(msg: &'a [u8]) -> CdrResult<Self> {
        let mut r = CdrReader::new(msg)?;
        Ok(Image {
            header: Header::read(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")? != 0,
            step: r.u32("step")?,
            data: r.bytes("data")?,
        })
    }

    /// The rows as slices of `width * bytes_per_pixel` bytes, after checking `step` and the data size.
    fn rows(&self, bpp: usize) -> Result<Vec<&'a [u8]>, String> {
        let (w, h) = (self.width as usize, self.height as usize);
        if w == 0 || h == 0 {
            return Err(format!("image is {w}x{h}"));
        }
        let row = w * bpp;
        let step = self.step as usize;
        if step < row {
            return Err(format!(
                "step {step} is smaller than width {w} x {bpp} bytes = {row} for encoding {}",
                self.encoding
            ));
        }
        let need = step * (h - 1) + row;
        if self.data.len() < need {
            return Err(format!(
                "data has {} bytes, fewer than the {need} that {h} rows of step {step} need",
                self.data.len()
            ));
        }
        Ok((0..h).map(|y| &self.data[y * step..y * step + row]).collect())
    }

    /// The colour image as RGB (encodings `rgb8`, `bgr8`, `rgba8`, `bgra8`; alpha is dropped).
    pub fn to_rgb(&self) -> Result<RgbImage, String> {
        let (bpp, order): (usize, [usize; 3]) = match self.encoding.as_str() {
            "rgb8" => (3, [0, 1, 2]),
            "bgr8" => (3, [2, 1, 0]),
            "rgba8" => (4, [0, 1, 2]),
            "bgra8" => (4, [2, 1, 0]),
            e => return Err(format!("unknown colour encoding '{e}' (expected rgb8, bgr8, rgba8 or bgra8)")),
        };
        let rows = self.rows(bpp)?;
        let w = self.width as usize;
        let mut out = vec![0u8; w * rows.len() * 3];
        // Whole rows at a time, into a buffer of the final size: a 1080p frame in about a
        // millisecond (a push per pixel took several).
        for (row, dst) in rows.iter().zip(out.chunks_exact_mut(w * 3)) {
            if bpp == 3 && order == [0, 1, 2] {
                dst.copy_from_slice(row);
                continue;
            }
            if bpp == 4 {
                // The order as constants, so that the copy becomes a fixed shuffle.
                match order {
                    [2, 1, 0] => four_to_three::<2, 1, 0>(row, dst),
                    _ => four_to_three::<0, 1, 2>(row, dst),
                }
                continue;
            }
            for (px, o) in row.chunks_exact(bpp).zip(dst.chunks_exact_mut(3)) {
                o.copy_from_slice(&[px[order[0]], px[order[1]], px[order[2]]]);
            }
        }
        RgbImage::from_raw(self.width, self.height, out).ok_or_else(|| "image size overflow".to_string())
    }

    /// mm per raw value by the encoding's convention: 1 for `16UC1`/`mono16`, 1000 for `32FC1`
    /// (None for another encoding).
    pub fn depth_mm_per_raw(&self) -> Option<f64> {
        match self.encoding.as_str() {
            "16UC1" | "mono16" => Some(1.0),
            "32FC1" => Some(1000.0),
            _ => None,
        }
    }

    /// [`Image::to_depth_mm`] with `mm_per_raw` mm per raw value instead of the encoding's
    /// convention (`--depth-units` and `--depth-scale` on a bag).
    pub fn to_depth_mm_with(&self, mm_per_raw: f64) -> Result<Vec<f32>, String> {
        let mut d = self.to_depth_mm()?;
        let conv = self.depth_mm_per_raw().unwrap_or(1.0);
        if mm_per_raw != conv {
            let k = mm_per_raw / conv;
            d.iter_mut().for_each(|v| *v = (*v as f64 * k) as f32);
        }
        Ok(d)
    }

    /// The depth as millimetres, row-major, `NaN` where missing: `16UC1` (or `mono16`) in mm, with 0
    /// and 65535 missing; `32FC1` in metres, with 0, NaN and ±inf missing.
    pub fn to_depth_mm(&self) -> Result<Vec<f32>, String> {
        let big = self.is_bigendian;
        let w = self.width as usize;
        // Written in place into a buffer of the final size, a row at a time (vectorises; a push a
        // pixel did not).
        let mut out = Vec::new();
        match self.encoding.as_str() {
            "16UC1" | "mono16" => {
                let rows = self.rows(2)?;
                out.resize(w * rows.len(), 0.0);
                for (row, dst) in rows.iter().zip(out.chunks_exact_mut(w)) {
                    for (b, o) in row.chunks_exact(2).zip(dst.iter_mut()) {
                        let v = if big { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) };
                        *o = if v == 0 || v == u16::MAX { f32::NAN } else { v as f32 };
                    }
                }
            }
            "32FC1" => {
                let rows = self.rows(4)?;
                out.resize(w * rows.len(), 0.0);
                for (row, dst) in rows.iter().zip(out.chunks_exact_mut(w)) {
                    for (b, o) in row.chunks_exact(4).zip(dst.iter_mut()) {
                        let a = [b[0], b[1], b[2], b[3]];
                        let m = if big { f32::from_be_bytes(a) } else { f32::from_le_bytes(a) };
                        // Through f64, so that whole millimetres come back exact.
                        *o = if m.is_finite() && m != 0.0 { (m as f64 * 1000.0) as f32 } else { f32::NAN };
                    }
                }
            }
            e => return Err(format!("unknown depth encoding '{e}' (expected 16UC1 in mm or 32FC1 in m)")),
        }
        Ok(out)
    }
}

/// One row of 4-byte pixels to RGB (bytes `R`, `G`, `B` of each), four pixels a step (16 bytes in,
/// 12 out), which the compiler turns into wide loads and shuffles.
fn four_to_three<const R: usize, const G: usize, const B: usize>(row: &[u8], dst: &mut [u8]) {
    let order = [R, G, B];
    let split = dst.len() / 12 * 12;
    let (whole, tail) = dst.split_at_mut(split);
    let src4 = row.chunks_exact(16);
    let rest_in = src4.remainder();
    for (p, o) in src4.zip(whole.chunks_exact_mut(12)) {
        let p: &[u8; 16] = p.try_into().unwrap_or(&[0; 16]);
        for k in 0..4 {
            o[3 * k] = p[4 * k + order[0]];
            o[3 * k + 1] = p[4 * k + order[1]];
            o[3 * k + 2] = p[4 * k + order[2]];
        }
    }
    for (px, o) in rest_in.chunks_exact(4).zip(tail.chunks_exact_mut(3)) {
        o.copy_from_slice(&[px[order[0]], px[order[1]], px[order[2]]]);
    }
}

/// `sensor_msgs/msg/CompressedImage`, borrowing its data.
#[derive(Debug, Clone)]
pub struct CompressedImage<'a> {
    /// Header.
    pub header: Header,
    /// `jpeg`, `png`, or image_transport's `bgr8; jpeg compressed bgr8`.
    pub format: String,
    /// The compressed file.
    pub data: &'a [u8],
}

impl<'a> CompressedImage<'a> {
    /// Decodes the message.
    pub fn decode(msg: &'a [u8]) -> CdrResult<Self> {
        let mut r = CdrReader::new(msg)?;
        Ok(CompressedImage { header: Header::read(&mut r)?, format: r.string("format")?, data: r.bytes("data")? })
    }

    /// The colour image (JPEG or PNG, told by the format string or the data's signature).
    pub fn to_rgb(&self) -> Result<RgbImage, String> {
        let f = self.format.to_lowercase();
        if f.contains("compresseddepth") {
            return Err(format!("format '{}' is compressed depth, not a colour image", self.format));
        }
        let kind = if f.contains("png") {
            image::ImageFormat::Png
        } else if f.contains("jpeg") || f.contains("jpg") {
            image::ImageFormat::Jpeg
        } else {
            image::guess_format(self.data)
                .map_err(|_| format!("unknown compressed format '{}' (expected jpeg or png)", self.format))?
        };
        // As strict as the files: libjpeg-turbo refuses a cut or corrupt JPEG, the PNG decoder a
        // cut PNG; the error names the format (the caller adds the topic and message).
        let name = std::path::Path::new("CompressedImage data");
        if kind == image::ImageFormat::Jpeg {
            if !crate::jpeg::is_jpeg(self.data) {
                return Err(format!("format '{}' but the data is not a JPEG", self.format));
            }
            return crate::jpeg::decode_rgb(name, self.data).map_err(|e| e.to_string());
        }
        let img = crate::image_io::decode_other(name, self.data).map_err(|e| e.to_string())?;
        if img.width() == 0 || img.height() == 0 {
            return Err("compressed image has zero size".into());
        }
        Ok(img.into_rgb8())
    }
}

/// `sensor_msgs/msg/CameraInfo`, the fields the chain uses.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// Header.
    pub header: Header,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, ...
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major 3x3, px.
    pub k: [f64; 9],
    /// Projection matrix of the rectified image, row-major 3x4, px.
    pub p: [f64; 12],
    /// Binning along x and y (0 or 1 = none).
    pub binning: [u32; 2],
    /// Region of interest (x_offset, y_offset, height, width); all 0 = the full image.
    pub roi: [u32; 4],
}

impl CameraInfo {
    /// Decodes the message.
    pub fn decode(msg: &[u8]) -> CdrResult<Self> {
        let mut r = CdrReader::new(msg)?;
        let header = Header::read(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let distortion_model = r.string("distortion_model")?;
        let d = r.f64_seq("d")?;
        let mut k = [0.0; 9];
        k.copy_from_slice(&r.f64_array(9, "k")?);
        r.f64_array(9, "r")?;
        let mut p = [0.0; 12];
        p.copy_from_slice(&r.f64_array(12, "p")?);
        let binning = [r.u32("binning_x")?, r.u32("binning_y")?];
        let roi = [r.u32("roi.x_offset")?, r.u32("roi.y_offset")?, r.u32("roi.height")?, r.u32("roi.width")?];
        Ok(CameraInfo { header, height, width, distortion_model, d, k, p, binning, roi })
    }

    /// The pinhole camera of the image: from `p` (the rectified image's projection, which is what
    /// `image_rect` topics and undistorted images use; equal to `k` when there is no distortion), or
    /// from `k` when `p` is all zero and `d` is zero. Binning, a partial ROI, or distortion without a
    /// `p` are errors: the chain needs undistorted full-frame pixels.
    pub fn intrinsics(&self) -> Result<CameraIntrinsics, String> {
        if self.binning.iter().any(|&b| b > 1) {
            return Err(format!("binning {}x{} is not supported", self.binning[0], self.binning[1]));
        }
        let [x, y, h, w] = self.roi;
        if (x, y) != (0, 0) || (w != 0 && w != self.width) || (h != 0 && h != self.height) {
            return Err(format!("a region of interest ({w}x{h} at {x},{y}) is not supported"));
        }
        let p_set = self.p.iter().any(|&v| v != 0.0);
        let (fx, fy, cx, cy) = if p_set {
            (self.p[0], self.p[5], self.p[2], self.p[6])
        } else if self.d.iter().all(|&v| v == 0.0) {
            (self.k[0], self.k[4], self.k[2], self.k[5])
        } else {
            return Err(format!(
                "distortion d = {:?} ({}) without a projection matrix p: the image is not rectified",
                self.d, self.distortion_model
            ));
        };
        let cam =
            CameraIntrinsics { fx_px: fx, fy_px: fy, cx_px: cx, cy_px: cy, width: self.width, height: self.height };
        cam.check()?;
        Ok(cam)
    }
}

/// `visualization_msgs/msg/Marker` type LINE_LIST.
pub const LINE_LIST: i32 = 5;
/// `visualization_msgs/msg/Marker` type TEXT_VIEW_FACING.
pub const TEXT_VIEW_FACING: i32 = 9;
/// `visualization_msgs/msg/Marker` action ADD.
pub const ADD: i32 = 0;
/// `visualization_msgs/msg/Marker` action DELETEALL.
pub const DELETEALL: i32 = 3;

/// One 3D detection of a frame, in metres in the camera optical frame (X right, Y down, Z forward).
#[derive(Debug, Clone, PartialEq)]
pub struct Detection3D {
    /// Fruit index in the frame (the `id`).
    pub id: String,
    /// Class name (`results[0].hypothesis.class_id`).
    pub class_id: String,
    /// Detector score (`results[0].hypothesis.score`).
    pub score: f64,
    /// The fruit centre, m (`bbox.center.position`, also the hypothesis pose).
    pub centre_m: [f64; 3],
    /// (d_x, d_y, d_z), m (`bbox.size`).
    pub size_m: [f64; 3],
}

fn point(w: &mut CdrWriter, p: [f64; 3]) {
    p.iter().for_each(|&v| w.f64(v));
}

/// A pose at `p` without rotation.
fn pose(w: &mut CdrWriter, p: [f64; 3]) {
    point(w, p);
    point(w, [0.0; 3]);
    w.f64(1.0);
}

/// Encodes a `vision_msgs/msg/Detection3DArray` (little-endian CDR).
pub fn encode_detection3d_array(header: &Header, dets: &[Detection3D]) -> Vec<u8> {
    let mut w = CdrWriter::new(true);
    header.write(&mut w);
    w.len(dets.len());
    for d in dets {
        header.write(&mut w);
        w.len(1);
        w.string(&d.class_id);
        w.f64(d.score);
        pose(&mut w, d.centre_m);
        (0..36).for_each(|_| w.f64(0.0));
        pose(&mut w, d.centre_m);
        point(&mut w, d.size_m);
        w.string(&d.id);
    }
    w.finish()
}

/// One marker of a `MarkerArray`: lines (pairs of points, per-vertex colours) or a text.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Namespace.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// [`LINE_LIST`], [`TEXT_VIEW_FACING`], ...
    pub kind: i32,
    /// [`ADD`] or [`DELETEALL`].
    pub action: i32,
    /// Position of the marker (text: its place), m.
    pub position_m: [f64; 3],
    /// Line width (x) or text height (z), m.
    pub scale_m: [f64; 3],
    /// Colour RGBA, 0..1.
    pub color: [f32; 4],
    /// Line list points, m.
    pub points_m: Vec<[f64; 3]>,
    /// One colour per point (or empty).
    pub colors: Vec<[f32; 4]>,
    /// Text of a text marker.
    pub text: String,
}

/// Encodes a `visualization_msgs/msg/MarkerArray` (little-endian CDR); every marker gets `header`.
pub fn encode_marker_array(header: &Header, markers: &[Marker]) -> Vec<u8> {
    let mut w = CdrWriter::new(true);
    w.len(markers.len());
    let rgba = |w: &mut CdrWriter, c: [f32; 4]| c.iter().for_each(|&v| w.f32(v));
    for m in markers {
        header.write(&mut w);
        w.string(&m.ns);
        w.i32(m.id);
        w.i32(m.kind);
        w.i32(m.action);
        pose(&mut w, m.position_m);
        point(&mut w, m.scale_m);
        rgba(&mut w, m.color);
        w.i32(0); // lifetime: forever (the next frame's DELETEALL clears it)
        w.u32(0);
        w.u8(0); // frame_locked
        w.len(m.points_m.len());
        m.points_m.iter().for_each(|&p| point(&mut w, p));
        w.len(m.colors.len());
        m.colors.iter().for_each(|&c| rgba(&mut w, c));
        w.string(""); // texture_resource
        Header::default().write(&mut w); // texture: empty CompressedImage
        w.string("");
        w.bytes(&[]);
        w.len(0); // uv_coordinates
        w.string(&m.text);
        w.string(""); // mesh_resource
        w.string(""); // mesh_file.filename
        w.bytes(&[]); // mesh_file.data
        w.u8(0); // mesh_use_embedded_materials
    }
    w.finish()
}

/// Schema name of the detections.
pub const DETECTION3D_ARRAY: &str = "vision_msgs/msg/Detection3DArray";
/// Schema name of the markers.
pub const MARKER_ARRAY: &str = "visualization_msgs/msg/MarkerArray";

const SEP: &str = "================================================================================\n";

fn concat(main: &str, deps: &[(&str, &str)]) -> String {
    let mut s = main.to_string();
    for (name, text) in deps {
        s.push_str(SEP);
        s.push_str(&format!("MSG: {name}\n"));
        s.push_str(text);
    }
    s
}

const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";
const DURATION_MSG: &str = "int32 sec\nuint32 nanosec\n";
const POSE_MSG: &str = "Point position\nQuaternion orientation\n";
const POINT_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_MSG: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const VECTOR3_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";

/// The ros2msg schema text of `vision_msgs/msg/Detection3DArray` with every dependency.
pub fn detection3d_array_schema() -> String {
    concat(
        "std_msgs/Header header\nDetection3D[] detections\n",
        &[
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
            (
                "vision_msgs/Detection3D",
                "std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox3D bbox\nstring id\n",
            ),
            (
                "vision_msgs/ObjectHypothesisWithPose",
                "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
            ),
            ("vision_msgs/ObjectHypothesis", "string class_id\nfloat64 score\n"),
            ("geometry_msgs/PoseWithCovariance", "Pose pose\nfloat64[36] covariance\n"),
            ("geometry_msgs/Pose", POSE_MSG),
            ("geometry_msgs/Point", POINT_MSG),
            ("geometry_msgs/Quaternion", QUATERNION_MSG),
            ("vision_msgs/BoundingBox3D", "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n"),
            ("geometry_msgs/Vector3", VECTOR3_MSG),
        ],
    )
}

/// The ros2msg schema text of `visualization_msgs/msg/MarkerArray` with every dependency.
pub fn marker_array_schema() -> String {
    let marker = "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\n\
int32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\ngeometry_msgs/Pose pose\n\
geometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\nbool frame_locked\n\
geometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\nstring texture_resource\n\
sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n\
MeshFile mesh_file\nbool mesh_use_embedded_materials\n";
    concat(
        "Marker[] markers\n",
        &[
            ("visualization_msgs/Marker", marker),
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
            ("geometry_msgs/Pose", POSE_MSG),
            ("geometry_msgs/Point", POINT_MSG),
            ("geometry_msgs/Quaternion", QUATERNION_MSG),
            ("geometry_msgs/Vector3", VECTOR3_MSG),
            ("std_msgs/ColorRGBA", "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"),
            ("builtin_interfaces/Duration", DURATION_MSG),
            ("sensor_msgs/CompressedImage", "std_msgs/Header header\nstring format\nuint8[] data\n"),
            ("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
            ("visualization_msgs/MeshFile", "string filename\nuint8[] data\n"),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image_msg(enc: &str, w: u32, h: u32, step: u32, data: &[u8], big: bool) -> Vec<u8> {
        let mut c = CdrWriter::new(!big);
        Header { stamp_ns: 1_700_000_000_123_456_789, frame_id: "cam".into() }.write(&mut c);
        c.u32(h);
        c.u32(w);
        c.string(enc);
        c.u8(big as u8);
        c.u32(step);
        c.bytes(data);
        c.finish()
    }

    #[test]
    fn wide_rows_of_each_order_match_a_pixel_at_a_time() {
        // 7 px a row: one step of four and a remainder of three, with 5 bytes of padding.
        let (w, h) = (7usize, 3usize);
        for (enc, bpp, order) in
            [("rgb8", 3, [0, 1, 2]), ("bgr8", 3, [2, 1, 0]), ("rgba8", 4, [0, 1, 2]), ("bgra8", 4, [2, 1, 0])]
        {
            let step = w * bpp + 5;
            let data: Vec<u8> = (0..step * h).map(|i| (i * 37 % 251) as u8).collect();
            let msg = image_msg(enc, w as u32, h as u32, step as u32, &data, false);
            let rgb = Image::decode(&msg).unwrap().to_rgb().unwrap();
            for y in 0..h {
                for x in 0..w {
                    let p = &data[y * step + x * bpp..];
                    let want = [p[order[0]], p[order[1]], p[order[2]]];
                    assert_eq!(rgb.get_pixel(x as u32, y as u32).0, want, "{enc} ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn colour_orders_and_step_padding() {
        // 2x2, step 8 (2 bytes of padding per row).
        let px = [[10u8, 20, 30], [40, 50, 60], [70, 80, 90], [100, 110, 120]];
        for (enc, bpp) in [("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("bgra8", 4)] {
            let mut data = Vec::new();
            for row in 0..2 {
                for col in 0..2 {
                    let [r, g, b] = px[row * 2 + col];
                    let mut p = if enc.starts_with("bgr") { vec![b, g, r] } else { vec![r, g, b] };
                    if bpp == 4 {
                        p.push(255);
                    }
                    data.extend(p);
                }
                data.extend(std::iter::repeat_n(0xee, 8 - 2 * bpp));
            }
            let msg = image_msg(enc, 2, 2, 8, &data, false);
            let img = Image::decode(&msg).unwrap();
            assert_eq!(img.header.stamp_ns, 1_700_000_000_123_456_789);
            let rgb = img.to_rgb().unwrap();
            assert_eq!(rgb.get_pixel(1, 1).0, [100, 110, 120], "{enc}");
            assert_eq!(rgb.get_pixel(0, 1).0, [70, 80, 90], "{enc}");
        }
        let msg = image_msg("rgb8", 4, 2, 11, &[0; 24], false);
        let e = Image::decode(&msg).unwrap().to_rgb().unwrap_err();
        assert!(e.contains("step 11 is smaller than width 4 x 3 bytes = 12"), "{e}");
        let msg = image_msg("yuv422", 4, 2, 8, &[0; 16], false);
        assert!(Image::decode(&msg).unwrap().to_rgb().unwrap_err().contains("unknown colour encoding 'yuv422'"));
        let msg = image_msg("rgb8", 4, 2, 12, &[0; 20], false);
        assert!(Image::decode(&msg).unwrap().to_rgb().unwrap_err().contains("fewer than the 24"));
    }

    #[test]
    fn depth_encodings_and_missing_values() {
        let vals: [u16; 4] = [0, 1234, 65535, 700];
        for big in [false, true] {
            let data: Vec<u8> = vals.iter().flat_map(|v| if big { v.to_be_bytes() } else { v.to_le_bytes() }).collect();
            let d = Image::decode(&image_msg("16UC1", 2, 2, 4, &data, big)).unwrap().to_depth_mm().unwrap();
            assert!(d[0].is_nan() && d[2].is_nan());
            assert_eq!((d[1], d[3]), (1234.0, 700.0));
        }
        let m = [f32::NAN, 1.5, f32::INFINITY, 0.0, 0.25, f32::NEG_INFINITY];
        let data: Vec<u8> = m.iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = Image::decode(&image_msg("32FC1", 3, 2, 12, &data, false)).unwrap().to_depth_mm().unwrap();
        assert_eq!(d[1], 1500.0);
        assert_eq!(d[4], 250.0);
        assert!([0, 2, 3, 5].iter().all(|&i| d[i].is_nan()));
        let e = Image::decode(&image_msg("8UC3", 1, 1, 3, &[0; 3], false)).unwrap().to_depth_mm().unwrap_err();
        assert!(e.contains("unknown depth encoding '8UC3'"));
    }

    #[test]
    fn camera_info_uses_p_then_k() {
        let mut c = CdrWriter::new(true);
        Header { stamp_ns: 5, frame_id: "left".into() }.write(&mut c);
        c.u32(480);
        c.u32(640);
        c.string("plumb_bob");
        c.len(5);
        [0.1, 0.0, 0.0, 0.0, 0.0].iter().for_each(|&v| c.f64(v));
        [500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0].iter().for_each(|&v| c.f64(v));
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0].iter().for_each(|&v| c.f64(v));
        [490.0, 0.0, 321.0, 0.0, 0.0, 491.0, 239.0, 0.0, 0.0, 0.0, 1.0, 0.0].iter().for_each(|&v| c.f64(v));
        (0..6).for_each(|_| c.u32(0));
        c.u8(0);
        let msg = c.finish();
        let info = CameraInfo::decode(&msg).unwrap();
        let cam = info.intrinsics().unwrap();
        assert_eq!((cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.width), (490.0, 491.0, 321.0, 239.0, 640));
        let no_p = CameraInfo { p: [0.0; 12], ..info.clone() };
        assert!(no_p.intrinsics().unwrap_err().contains("not rectified"));
        let k = CameraInfo { d: vec![0.0; 5], ..no_p };
        assert_eq!(k.intrinsics().unwrap().fx_px, 500.0);
        for cut in [3, 20, 60, msg.len() - 2] {
            assert!(CameraInfo::decode(&msg[..cut]).is_err());
        }
    }
}
