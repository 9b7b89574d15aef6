//! ROS 2 recordings in and out: RGB-D frames read from MCAP bags (`sensor_msgs` Image,
//! CompressedImage and CameraInfo, CDR-encoded), and results written as an MCAP of
//! `vision_msgs/msg/Detection3DArray` and `visualization_msgs/msg/MarkerArray` that RViz and Foxglove
//! show over the recording. Behind the cargo feature `ros2` (default on).
//!
//! ```
//! use citrus_loc::ros2::msgs::{Detection3D, Header, encode_detection3d_array};
//! use citrus_loc::ros2::cdr::CdrReader;
//!
//! let h = Header { stamp_ns: 1_700_000_000_000_000_123, frame_id: "zed_left_camera_optical_frame".into() };
//! let d = Detection3D {
//!     id: "0".into(),
//!     class_id: "citrus".into(),
//!     score: 0.9,
//!     centre_m: [0.1, -0.05, 0.8],
//!     size_m: [0.07, 0.068, 0.066],
//! };
//! let msg = encode_detection3d_array(&h, &[d]);
//! let mut r = CdrReader::new(&msg).unwrap();
//! assert_eq!(r.i32("sec").unwrap(), 1_700_000_000);
//! assert_eq!(r.u32("nanosec").unwrap(), 123);
//! assert_eq!(r.string("frame_id").unwrap(), "zed_left_camera_optical_frame");
//! assert_eq!(r.u32("detections").unwrap(), 1);
//! ```

pub mod bag;
pub mod cdr;
#[cfg(feature = "live")]
pub mod live;
pub mod msgs;
pub mod write;

pub use bag::{BagFrame, BagPlan, BagStats, BagTopics, FramePair, scan};
pub use write::{DETECTIONS_TOPIC, DetectionsWriter, FrameResult, MARKERS_TOPIC};
