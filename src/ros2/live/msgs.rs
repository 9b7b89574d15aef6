//! The messages the live node writes besides those of `detections.mcap`:
//! `diagnostic_msgs/msg/DiagnosticArray` (its status) and `vision_msgs/msg/Detection2DArray` (the
//! detector's boxes), CDR-encoded with [`CdrWriter`] as the recorded messages are.

use crate::ros2::cdr::CdrWriter;
use crate::ros2::msgs::Header;

/// `diagnostic_msgs/msg/DiagnosticStatus` level OK.
pub const DIAG_OK: u8 = 0;
/// `diagnostic_msgs/msg/DiagnosticStatus` level WARN.
pub const DIAG_WARN: u8 = 1;

/// One `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnosticStatus {
    /// [`DIAG_OK`], [`DIAG_WARN`], ...
    pub level: u8,
    /// Name of what is reported (`citrus_loc: node`).
    pub name: String,
    /// One-line summary.
    pub message: String,
    /// Hardware id (empty).
    pub hardware_id: String,
    /// Key/value pairs.
    pub values: Vec<(String, String)>,
}

/// Encodes a `diagnostic_msgs/msg/DiagnosticArray` (little-endian CDR).
pub fn encode_diagnostic_array(header: &Header, status: &[DiagnosticStatus]) -> Vec<u8> {
    let mut w = CdrWriter::new(true);
    header.write(&mut w);
    w.len(status.len());
    for s in status {
        w.u8(s.level);
        w.string(&s.name);
        w.string(&s.message);
        w.string(&s.hardware_id);
        w.len(s.values.len());
        for (k, v) in &s.values {
            w.string(k);
            w.string(v);
        }
    }
    w.finish()
}

/// One 2D detection: the detector's box in the colour image, px.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection2D {
    /// Index in the frame's detections (the `id`).
    pub id: String,
    /// Class name.
    pub class_id: String,
    /// Score, 0..1.
    pub score: f64,
    /// Box centre (x right, y down), px.
    pub centre_px: [f64; 2],
    /// Box width and height, px.
    pub size_px: [f64; 2],
}

/// Encodes a `vision_msgs/msg/Detection2DArray` (vision_msgs 4: `Pose2D` with a `Point2D`), little-endian.
pub fn encode_detection2d_array(header: &Header, dets: &[Detection2D]) -> Vec<u8> {
    let mut w = CdrWriter::new(true);
    header.write(&mut w);
    w.len(dets.len());
    for d in dets {
        header.write(&mut w);
        w.len(1);
        w.string(&d.class_id);
        w.f64(d.score);
        // The hypothesis pose has no meaning in 2D: identity, zero covariance.
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0].iter().for_each(|&v| w.f64(v));
        (0..36).for_each(|_| w.f64(0.0));
        w.f64(d.centre_px[0]);
        w.f64(d.centre_px[1]);
        w.f64(0.0); // theta
        w.f64(d.size_px[0]);
        w.f64(d.size_px[1]);
        w.string(&d.id);
    }
    w.finish()
}

/// Encodes a `sensor_msgs/msg/CompressedImage` (little-endian).
pub fn encode_compressed_image(header: &Header, format: &str, data: &[u8]) -> Vec<u8> {
    let mut w = CdrWriter::new(true);
    header.write(&mut w);
    w.string(format);
    w.bytes(data);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::cdr::CdrReader;

    #[test]
    fn diagnostics_and_boxes_read_back() {
        let h = Header { stamp_ns: 2_000_000_001, frame_id: "cam".into() };
        let s = DiagnosticStatus {
            level: DIAG_WARN,
            name: "citrus_loc: node".into(),
            message: "2 dropped".into(),
            hardware_id: String::new(),
            values: vec![("dropped".into(), "2".into())],
        };
        let b = encode_diagnostic_array(&h, &[s]);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(Header::read(&mut r).unwrap(), h);
        assert_eq!(r.u32("status").unwrap(), 1);
        assert_eq!(r.u8("level").unwrap(), DIAG_WARN);
        assert_eq!(r.string("name").unwrap(), "citrus_loc: node");
        assert_eq!(r.string("message").unwrap(), "2 dropped");
        assert_eq!(r.string("hardware_id").unwrap(), "");
        assert_eq!(r.u32("values").unwrap(), 1);
        assert_eq!((r.string("k").unwrap(), r.string("v").unwrap()), ("dropped".into(), "2".into()));
        assert_eq!(r.remaining(), 0);

        let d = Detection2D {
            id: "0".into(),
            class_id: "citrus".into(),
            score: 0.5,
            centre_px: [10.5, 20.0],
            size_px: [4.0, 6.0],
        };
        let b = encode_detection2d_array(&h, &[d]);
        let mut r = CdrReader::new(&b).unwrap();
        Header::read(&mut r).unwrap();
        assert_eq!(r.u32("detections").unwrap(), 1);
        Header::read(&mut r).unwrap();
        assert_eq!(r.u32("results").unwrap(), 1);
        assert_eq!(r.string("class_id").unwrap(), "citrus");
        r.f64_array(1 + 7 + 36, "hypothesis").unwrap();
        assert_eq!(r.f64_array(5, "bbox").unwrap(), vec![10.5, 20.0, 0.0, 4.0, 6.0]);
        assert_eq!(r.string("id").unwrap(), "0");
        assert_eq!(r.remaining(), 0);
    }
}
