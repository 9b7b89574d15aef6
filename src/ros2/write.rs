//! `OUT/detections.mcap`: per frame one `vision_msgs/msg/Detection3DArray` on
//! [`DETECTIONS_TOPIC`] and one `visualization_msgs/msg/MarkerArray` on [`MARKERS_TOPIC`], stamped
//! with the colour image's stamp and `frame_id`, lengths in metres in the camera optical frame
//! (REP 103: X right, Y down, Z forward). The schemas are embedded as ros2msg text; the file is
//! written to a temporary name and renamed when finished.

use super::msgs::{
    ADD, DELETEALL, DETECTION3D_ARRAY, Detection3D, Header, LINE_LIST, MARKER_ARRAY, Marker, TEXT_VIEW_FACING,
    detection3d_array_schema, encode_detection3d_array, encode_marker_array, marker_array_schema,
};
use crate::error::{Error, Result};
use crate::overlay::{BACK, CONNECT, FRONT};
use crate::pipeline::FrameRecord;
use image::Rgb;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Topic of the detections.
pub const DETECTIONS_TOPIC: &str = "/citrus_loc/detections";
/// Topic of the markers.
pub const MARKERS_TOPIC: &str = "/citrus_loc/markers";
/// Line width of the box markers, m.
pub const LINE_WIDTH_M: f64 = 0.003;
/// Height of the label text, m.
pub const TEXT_HEIGHT_M: f64 = 0.02;

/// One located fruit, as the output messages need it (mm, as in the frame JSON).
#[derive(Debug, Clone, PartialEq)]
pub struct FruitResult {
    /// Index in the frame's detections.
    pub index: usize,
    /// Detector score.
    pub score: f64,
    /// Class name (`citrus` when the detector has none).
    pub class_name: String,
    /// Fruit centre, mm.
    pub centre_mm: [f64; 3],
    /// (d_x, d_y, d_z), mm.
    pub size_mm: [f64; 3],
    /// P1..P8 (back face, then front face), mm.
    pub corners_mm: Option<[[f64; 3]; 8]>,
}

/// The results of one frame for the output bag.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// Colour stamp, ns.
    pub stamp_ns: u64,
    /// `frame_id` of the colour image.
    pub frame_id: String,
    /// The fruit with a centre and all three diameters.
    pub fruits: Vec<FruitResult>,
}

fn fruit_from_json(v: &serde_json::Value) -> Option<FruitResult> {
    let l = &v["location"];
    let f = |x: &serde_json::Value| x.as_f64();
    let p3 = |x: &serde_json::Value| Some([f(&x[0])?, f(&x[1])?, f(&x[2])?]);
    let corners = l["corners_mm"].as_array().and_then(|a| {
        let v: Vec<[f64; 3]> = a.iter().filter_map(p3).collect();
        <[[f64; 3]; 8]>::try_from(v).ok()
    });
    Some(FruitResult {
        index: v["index"].as_u64()? as usize,
        score: f(&v["score"])?,
        class_name: v["class_name"].as_str().unwrap_or("citrus").to_string(),
        centre_mm: p3(&l["centre_mm"])?,
        size_mm: [f(&l["dx_mm"])?, f(&l["dy_mm"])?, f(&l["dz_mm"])?],
        corners_mm: corners,
    })
}

impl FrameResult {
    /// From a frame's record (fruit without a centre or a diameter are left out).
    pub fn from_record(r: &FrameRecord, stamp_ns: u64, frame_id: &str) -> Self {
        // Through JSON, so that a frame read back from its file gives the same messages.
        let fruits = serde_json::to_value(&r.fruits)
            .ok()
            .and_then(|v| v.as_array().map(|a| a.iter().filter_map(fruit_from_json).collect()))
            .unwrap_or_default();
        FrameResult { stamp_ns, frame_id: frame_id.to_string(), fruits }
    }

    /// From a frame JSON written earlier (a resumed run); it must have `stamp_ns` and `frame_id`.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::file(path, format!("not a frame JSON: {e}")))?;
        let stamp_ns = v["stamp_ns"].as_u64().ok_or_else(|| Error::file(path, "no stamp_ns: not a bag frame"))?;
        let frame_id = v["frame_id"].as_str().unwrap_or_default().to_string();
        let fruits = v["fruits"].as_array().map(|a| a.iter().filter_map(fruit_from_json).collect()).unwrap_or_default();
        Ok(FrameResult { stamp_ns, frame_id, fruits })
    }

    fn header(&self) -> Header {
        Header { stamp_ns: self.stamp_ns, frame_id: self.frame_id.clone() }
    }

    /// The detections, m.
    pub fn detections(&self) -> Vec<Detection3D> {
        self.fruits
            .iter()
            .map(|f| Detection3D {
                id: f.index.to_string(),
                class_id: f.class_name.clone(),
                score: f.score,
                centre_m: f.centre_mm.map(|v| v / 1000.0),
                size_m: f.size_mm.map(|v| v / 1000.0),
            })
            .collect()
    }

    /// The markers: a DELETEALL (clearing the previous frame's), then per fruit its 3D box as a
    /// LINE_LIST in the Fig. 12 colours and a label with the three diameters in mm above it.
    pub fn markers(&self) -> Vec<Marker> {
        let rgba = |c: Rgb<u8>| [c.0[0] as f32 / 255.0, c.0[1] as f32 / 255.0, c.0[2] as f32 / 255.0, 1.0];
        let base = Marker {
            ns: "citrus_loc".into(),
            id: 0,
            kind: LINE_LIST,
            action: DELETEALL,
            position_m: [0.0; 3],
            scale_m: [1.0; 3],
            color: [1.0; 4],
            points_m: Vec::new(),
            colors: Vec::new(),
            text: String::new(),
        };
        let mut out = vec![base.clone()];
        for f in &self.fruits {
            if let Some(c) = f.corners_mm {
                let p = c.map(|q| q.map(|v| v / 1000.0));
                let mut m = Marker {
                    ns: "citrus_loc/boxes".into(),
                    id: f.index as i32,
                    action: ADD,
                    scale_m: [LINE_WIDTH_M, 0.0, 0.0],
                    ..base.clone()
                };
                let edges = (0..4)
                    .map(|i| (i, (i + 1) % 4, BACK))
                    .chain((0..4).map(|i| (i, i + 4, CONNECT)))
                    .chain((0..4).map(|i| (4 + i, 4 + (i + 1) % 4, FRONT)));
                for (a, b, col) in edges {
                    m.points_m.extend([p[a], p[b]]);
                    m.colors.extend([rgba(col), rgba(col)]);
                }
                out.push(m);
            }
            let [x, y, z] = f.centre_mm.map(|v| v / 1000.0);
            out.push(Marker {
                ns: "citrus_loc/labels".into(),
                id: f.index as i32,
                kind: TEXT_VIEW_FACING,
                action: ADD,
                // Above the box: Y points down in the optical frame.
                position_m: [x, y - f.size_mm[1] / 2000.0 - TEXT_HEIGHT_M, z],
                scale_m: [0.0, 0.0, TEXT_HEIGHT_M],
                text: format!("{:.0} x {:.0} x {:.0} mm", f.size_mm[0], f.size_mm[1], f.size_mm[2]),
                ..base.clone()
            });
        }
        out
    }
}

/// Writes `detections.mcap` frame by frame; [`DetectionsWriter::finish`] renames it into place
/// (dropped unfinished, the temporary file is removed and an earlier file is left as it was).
///
/// ```
/// use citrus_loc::ros2::write::{DetectionsWriter, FrameResult, FruitResult};
///
/// let dir = std::env::temp_dir().join(format!("citrus_doc_detections_{}", std::process::id()));
/// std::fs::create_dir_all(&dir).unwrap();
/// let mut w = DetectionsWriter::create(&dir.join("detections.mcap")).unwrap();
/// w.write(&FrameResult {
///     stamp_ns: 1_700_000_000_000_000_000,
///     frame_id: "zed_left_camera_optical_frame".into(),
///     fruits: vec![FruitResult {
///         index: 0,
///         score: 0.9,
///         class_name: "citrus".into(),
///         centre_mm: [12.0, -40.0, 650.0],
///         size_mm: [72.0, 70.0, 68.0],
///         corners_mm: None,
///     }],
/// })
/// .unwrap();
/// let path = w.finish().unwrap();
/// let bytes = std::fs::read(&path).unwrap();
/// assert_eq!(mcap::MessageStream::new(&bytes).unwrap().count(), 2);
/// # std::fs::remove_dir_all(&dir).unwrap();
/// ```
pub struct DetectionsWriter {
    /// None once finished.
    writer: Option<mcap::Writer<BufWriter<std::fs::File>>>,
    tmp: PathBuf,
    path: PathBuf,
    detections: u16,
    markers: u16,
    sequence: u32,
}

/// An I/O error stays one (so that a full disk is recognised, see [`Error::is_disk_full`]).
fn mcap_err(path: &Path, e: mcap::McapError) -> Error {
    match e {
        mcap::McapError::Io(e) => Error::io(path, e),
        e => Error::file(path, format!("MCAP writing: {e}")),
    }
}

impl DetectionsWriter {
    /// Starts `path` (zstd chunks, profile `ros2`) under a temporary name in the same folder.
    pub fn create(path: &Path) -> Result<Self> {
        let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
        let file = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(&tmp, e))?;
        let meta = BTreeMap::new();
        let s = writer
            .add_schema(DETECTION3D_ARRAY, "ros2msg", detection3d_array_schema().as_bytes())
            .map_err(|e| mcap_err(&tmp, e))?;
        let detections = writer.add_channel(s, DETECTIONS_TOPIC, "cdr", &meta).map_err(|e| mcap_err(&tmp, e))?;
        let s = writer
            .add_schema(MARKER_ARRAY, "ros2msg", marker_array_schema().as_bytes())
            .map_err(|e| mcap_err(&tmp, e))?;
        let markers = writer.add_channel(s, MARKERS_TOPIC, "cdr", &meta).map_err(|e| mcap_err(&tmp, e))?;
        Ok(DetectionsWriter { writer: Some(writer), tmp, path: path.to_path_buf(), detections, markers, sequence: 0 })
    }

    /// Writes a frame's two messages, logged at the colour stamp.
    pub fn write(&mut self, f: &FrameResult) -> Result<()> {
        let h = f.header();
        for (channel_id, data) in [
            (self.detections, encode_detection3d_array(&h, &f.detections())),
            (self.markers, encode_marker_array(&h, &f.markers())),
        ] {
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: f.stamp_ns,
                publish_time: f.stamp_ns,
            };
            let w = self.writer.as_mut().ok_or_else(|| Error::file(&self.tmp, "written after finish"))?;
            w.write_to_known_channel(&header, &data).map_err(|e| mcap_err(&self.tmp, e))?;
        }
        self.sequence += 1;
        Ok(())
    }

    /// Finishes the file (summary, footer) and renames it to its path.
    pub fn finish(mut self) -> Result<PathBuf> {
        let mut w = self.writer.take().ok_or_else(|| Error::file(&self.tmp, "finished twice"))?;
        let done = w.finish().map_err(|e| mcap_err(&self.tmp, e)).and_then(|_| {
            let file = w.into_inner().into_inner().map_err(|e| Error::io(&self.tmp, e.into_error()))?;
            file.sync_all().map_err(|e| Error::io(&self.tmp, e))?;
            drop(file);
            std::fs::rename(&self.tmp, &self.path).map_err(|e| Error::io(&self.path, e))
        });
        if done.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        done.map(|_| self.path.clone())
    }
}

impl Drop for DetectionsWriter {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::cdr::CdrReader;

    fn frame(stamp_ns: u64) -> FrameResult {
        let corners = crate::locate::box_corners([10.0, -20.0, 800.0], 70.0, 68.0, 66.0);
        FrameResult {
            stamp_ns,
            frame_id: "cam_optical".into(),
            fruits: vec![FruitResult {
                index: 3,
                score: 0.75,
                class_name: "citrus".into(),
                centre_mm: [10.0, -20.0, 833.0],
                size_mm: [70.0, 68.0, 66.0],
                corners_mm: Some(corners),
            }],
        }
    }

    #[test]
    fn detections_mcap_reads_back() {
        let dir = std::env::temp_dir().join(format!("citrus_ros2_write_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("detections.mcap");
        let mut w = DetectionsWriter::create(&path).unwrap();
        w.write(&frame(1_500_000_000_250_000_000)).unwrap();
        w.write(&FrameResult { fruits: Vec::new(), ..frame(1_500_000_000_350_000_000) }).unwrap();
        assert!(!path.exists(), "the file appears only when finished");
        w.finish().unwrap();
        let abandoned = DetectionsWriter::create(&path).unwrap();
        drop(abandoned);
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("detections.mcap")], "no temporary file left");
        let bytes = std::fs::read(&path).unwrap();
        let msgs: Vec<mcap::Message> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).collect();
        assert_eq!(msgs.len(), 4);
        let det = &msgs[0];
        assert_eq!(det.channel.topic, DETECTIONS_TOPIC);
        let schema = det.channel.schema.as_ref().unwrap();
        assert_eq!((schema.name.as_str(), schema.encoding.as_str()), (DETECTION3D_ARRAY, "ros2msg"));
        assert!(String::from_utf8_lossy(&schema.data).contains("MSG: geometry_msgs/PoseWithCovariance"));
        assert_eq!(det.log_time, 1_500_000_000_250_000_000);
        let mut r = CdrReader::new(&det.data).unwrap();
        let h = Header::read(&mut r).unwrap();
        assert_eq!((h.stamp_ns, h.frame_id.as_str()), (1_500_000_000_250_000_000, "cam_optical"));
        assert_eq!(r.u32("detections").unwrap(), 1);
        Header::read(&mut r).unwrap();
        assert_eq!(r.u32("results").unwrap(), 1);
        assert_eq!(r.string("class_id").unwrap(), "citrus");
        assert_eq!(r.f64("score").unwrap(), 0.75);
        r.f64_array(7 + 36, "pose").unwrap();
        let bbox = r.f64_array(10, "bbox").unwrap();
        assert_eq!(&bbox[..3], &[0.01, -0.02, 0.833]);
        assert_eq!(&bbox[3..7], &[0.0, 0.0, 0.0, 1.0]);
        assert_eq!(&bbox[7..], &[0.07, 0.068, 0.066]);
        assert_eq!(r.string("id").unwrap(), "3");
        assert_eq!(r.remaining(), 0);
        assert_eq!(msgs[1].channel.topic, MARKERS_TOPIC);
        let mut r = CdrReader::new(&msgs[1].data).unwrap();
        assert_eq!(r.u32("markers").unwrap(), 3, "DELETEALL, box, label");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
