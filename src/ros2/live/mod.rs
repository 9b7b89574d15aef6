//! A live ROS 2 node: colour, depth and CameraInfo topics in, `vision_msgs/msg/Detection3DArray` and
//! `visualization_msgs/msg/MarkerArray` out (the content of `detections.mcap`), on RustDDS through
//! `ros2-client`, with no ROS installation. Behind the cargo feature `live` (default on).
//!
//! Messages are taken from DDS whole and decoded by [`crate::ros2::msgs`], with the bag reader's
//! checks; the outputs are encoded by the same functions that write `detections.mcap`.
//!
//! ```no_run
//! use citrus_loc::ros2::live::{Chain, ChainOutput, LiveFrame, LiveOptions, LiveTopics, ColourType, RosEnv, run};
//! use citrus_loc::ros2::write::FrameResult;
//! use std::sync::atomic::{AtomicBool, Ordering};
//!
//! struct Nothing;
//! impl Chain for Nothing {
//!     fn run(&mut self, f: &LiveFrame, _overlay: bool) -> Result<ChainOutput, String> {
//!         let result = FrameResult { stamp_ns: f.stamp_ns, frame_id: f.frame_id.clone(), fruits: Vec::new() };
//!         Ok(ChainOutput { result, boxes_2d: Vec::new(), overlay: None })
//!     }
//! }
//! let opts = LiveOptions {
//!     env: RosEnv::from_env().unwrap(),
//!     namespace: String::new(),
//!     topics: LiveTopics {
//!         rgb: "/camera/camera/color/image_raw".into(),
//!         depth: "/camera/camera/aligned_depth_to_color/image_raw".into(),
//!         info: "/camera/camera/color/camera_info".into(),
//!         detections: "citrus_loc/detections".into(),
//!         markers: "citrus_loc/markers".into(),
//!         status: "citrus_loc/status".into(),
//!         boxes_2d: None,
//!         debug_image: None,
//!     },
//!     colour: ColourType::Raw,
//!     sync_tol_ns: 20_000_000,
//!     input_reliable: false,
//!     status_period: std::time::Duration::from_secs(5),
//!     depth_unit_mm: None, // the encoding's convention: 16UC1 mm, 32FC1 m
//!     depth_scale: 1.0,
//! };
//! let stop = AtomicBool::new(false);
//! let stats = run(&opts, &mut Nothing, &|| stop.load(Ordering::SeqCst)).unwrap();
//! println!("{}", stats.line());
//! ```

pub mod dds;
pub mod msgs;
pub mod node;
pub mod pair;
pub mod stats;

pub use dds::RosEnv;
pub use node::{Chain, ChainOutput, ColourType, LiveFrame, LiveOptions, LiveTopics, decode_colour, decode_depth, run};
pub use stats::NodeStats;
