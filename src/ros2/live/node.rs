//! The live node's loop: a receiving thread takes the three input topics from DDS and pairs colour
//! with depth; the calling thread runs the chain on the latest pair and publishes its results.
//! At most one pair waits while the chain runs: a newer pair replaces it (counted as dropped), so
//! the node never falls behind the camera, and when frames come slower than the chain every frame
//! is answered.

use super::dds::{RawAdapter, RawMsg, RawReader, RawWriter, RosEnv, input_qos, output_qos, resolve, topic};
use super::msgs::{
    DIAG_OK, DIAG_WARN, Detection2D, DiagnosticStatus, encode_compressed_image, encode_detection2d_array,
    encode_diagnostic_array,
};
use super::pair::{Held, Pair, Pairer};
use super::stats::{NodeStats, NodeTimes, RateLog};
use crate::camera::CameraIntrinsics;
use crate::ros2::msgs::{CompressedImage, Header, Image, encode_detection3d_array, encode_marker_array, read_header};
use crate::ros2::write::FrameResult;
use futures::StreamExt;
use image::RgbImage;
use ros2_client::dds::rustdds::{DomainParticipant, no_key::DeserializedCacheChange};
use ros2_client::{Context, NodeName, NodeOptions};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

/// The node's name.
pub const NODE_NAME: &str = "citrus_loc";

/// The topics of the node, as given (relative names are resolved under the namespace).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveTopics {
    /// Colour input (`sensor_msgs/msg/Image` or `CompressedImage`).
    pub rgb: String,
    /// Depth input (`sensor_msgs/msg/Image`, 16UC1 mm or 32FC1 m), registered to the colour.
    pub depth: String,
    /// `sensor_msgs/msg/CameraInfo` of the colour image.
    pub info: String,
    /// `vision_msgs/msg/Detection3DArray` output.
    pub detections: String,
    /// `visualization_msgs/msg/MarkerArray` output.
    pub markers: String,
    /// `diagnostic_msgs/msg/DiagnosticArray` output.
    pub status: String,
    /// `vision_msgs/msg/Detection2DArray` output, if wanted.
    pub boxes_2d: Option<String>,
    /// Overlay as `sensor_msgs/msg/CompressedImage` (JPEG), if wanted.
    pub debug_image: Option<String>,
}

/// What the colour topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColourType {
    /// `sensor_msgs/msg/Image` (rgb8, bgr8, rgba8, bgra8).
    Raw,
    /// `sensor_msgs/msg/CompressedImage` (JPEG or PNG).
    Compressed,
}

/// The node's settings.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Domain and discovery range.
    pub env: RosEnv,
    /// Namespace of the node and of relative topic names (`""` or `/name`).
    pub namespace: String,
    /// Topics.
    pub topics: LiveTopics,
    /// What the colour topic carries.
    pub colour: ColourType,
    /// Colour and depth pair within this many ns.
    pub sync_tol_ns: u64,
    /// Inputs reliable instead of the sensor-data profile (best effort).
    pub input_reliable: bool,
    /// How often the status line and message go out.
    pub status_period: Duration,
    /// mm per raw depth value in place of the encoding's convention (16UC1: 1, 32FC1: 1000), as
    /// `--depth-units` gives it; `None` keeps the convention.
    pub depth_unit_mm: Option<f64>,
    /// Factor on the raw depth values after the unit (`--depth-scale`; 1 for none).
    pub depth_scale: f64,
}

impl LiveOptions {
    /// Checks the topic names and the namespace (before anything is built).
    pub fn check(&self) -> Result<(), String> {
        Resolved::new(self).map(|_| ())
    }
}

/// A decoded frame handed to the chain.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    /// Colour stamp, ns.
    pub stamp_ns: u64,
    /// Colour `frame_id`.
    pub frame_id: String,
    /// The colour image.
    pub rgb: RgbImage,
    /// Depth, mm, row-major, `NaN` where missing.
    pub depth_mm: Vec<f32>,
    /// mm per raw depth value by the depth encoding's convention (16UC1: 1, 32FC1: 1000), before
    /// [`LiveOptions::depth_unit_mm`] and [`LiveOptions::depth_scale`].
    pub depth_convention_mm: f64,
    /// The camera.
    pub camera: CameraIntrinsics,
}

/// What the chain gives for a frame.
#[derive(Debug, Clone)]
pub struct ChainOutput {
    /// The located fruit (the content of `detections.mcap`).
    pub result: FrameResult,
    /// The detector's boxes.
    pub boxes_2d: Vec<Detection2D>,
    /// The overlay, when [`Chain::run`] was asked for one.
    pub overlay: Option<RgbImage>,
}

/// The chain the node runs on each frame.
pub trait Chain {
    /// Detects and locates the fruit of `frame`; an error skips the frame (logged, counted).
    fn run(&mut self, frame: &LiveFrame, overlay: bool) -> Result<ChainOutput, String>;
}

/// The topics with their full names.
#[derive(Debug, Clone)]
struct Resolved {
    t: LiveTopics,
}

impl Resolved {
    fn new(o: &LiveOptions) -> Result<Self, String> {
        let r = |n: &str, f: &str| resolve(&o.namespace, n, f);
        let t = &o.topics;
        let opt = |n: &Option<String>, f: &str| n.as_deref().map(|n| r(n, f)).transpose();
        Ok(Resolved {
            t: LiveTopics {
                rgb: r(&t.rgb, "--rgb-topic")?,
                depth: r(&t.depth, "--depth-topic")?,
                info: r(&t.info, "--info-topic")?,
                detections: r(&t.detections, "--detections-topic")?,
                markers: r(&t.markers, "--markers-topic")?,
                status: r(&t.status, "--status-topic")?,
                boxes_2d: opt(&t.boxes_2d, "--detections-2d-topic")?,
                debug_image: opt(&t.debug_image, "--debug-image-topic")?,
            },
        })
    }
}

/// State shared by the receiving thread and the chain.
struct State {
    pair: Option<Pair>,
    stats: NodeStats,
    log: RateLog,
    stop: bool,
}

struct Shared {
    state: Mutex<State>,
    cv: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic elsewhere must not stop the node from reporting: the state stays usable.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn bad(&self, topic: &str, why: &str) {
        let mut s = self.lock();
        s.stats.bad += 1;
        s.log.log(topic, why);
    }
}

/// The node's writers.
struct Outputs {
    detections: RawWriter,
    markers: RawWriter,
    status: RawWriter,
    boxes_2d: Option<RawWriter>,
    debug_image: Option<RawWriter>,
    names: LiveTopics,
    /// `CITRUS_NODE_TRACE` set: one line of times per frame on stderr.
    trace: bool,
}

impl Outputs {
    fn new(dp: &DomainParticipant, t: &LiveTopics) -> Result<Self, String> {
        let qos = output_qos();
        let publisher = dp.create_publisher(&qos).map_err(|e| format!("DDS publisher: {e}"))?;
        let w = |name: &str, pkg: &str, ty: &str| -> Result<RawWriter, String> {
            let tp = topic(dp, name, pkg, ty, &qos)?;
            publisher
                .create_datawriter_no_key::<RawMsg, super::dds::RawOutAdapter>(&tp, Some(qos.clone()))
                .map_err(|e| format!("DDS writer on {name}: {e}"))
        };
        Ok(Outputs {
            detections: w(&t.detections, "vision_msgs", "Detection3DArray")?,
            markers: w(&t.markers, "visualization_msgs", "MarkerArray")?,
            status: w(&t.status, "diagnostic_msgs", "DiagnosticArray")?,
            boxes_2d: t.boxes_2d.as_deref().map(|n| w(n, "vision_msgs", "Detection2DArray")).transpose()?,
            debug_image: t.debug_image.as_deref().map(|n| w(n, "sensor_msgs", "CompressedImage")).transpose()?,
            names: t.clone(),
            trace: std::env::var_os("CITRUS_NODE_TRACE").is_some(),
        })
    }

    fn send(w: &RawWriter, name: &str, msg: Vec<u8>, shared: &Shared) {
        if let Err(e) = w.write(RawMsg(msg), None) {
            shared.lock().log.log(name, &format!("publishing failed: {e}"));
        }
    }

    /// Publishes a frame's results; returns the time taken, ms.
    fn publish(&self, h: &Header, out: &ChainOutput, shared: &Shared) -> f64 {
        let t0 = Instant::now();
        Self::send(
            &self.detections,
            &self.names.detections,
            encode_detection3d_array(h, &out.result.detections()),
            shared,
        );
        Self::send(&self.markers, &self.names.markers, encode_marker_array(h, &out.result.markers()), shared);
        if let (Some(w), Some(n)) = (&self.boxes_2d, &self.names.boxes_2d) {
            Self::send(w, n, encode_detection2d_array(h, &out.boxes_2d), shared);
        }
        if let (Some(w), Some(n), Some(img)) = (&self.debug_image, &self.names.debug_image, &out.overlay) {
            let mut jpeg = Vec::new();
            match image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85).encode_image(img) {
                Ok(()) => Self::send(w, n, encode_compressed_image(h, "jpeg", &jpeg), shared),
                Err(e) => {
                    shared.lock().log.log(n, &format!("overlay JPEG: {e}"));
                }
            }
        }
        t0.elapsed().as_secs_f64() * 1e3
    }
}

/// Runs the node until `stop()` says so (after SIGINT or SIGTERM in the CLI): DDS participant, node
/// `citrus_loc` with its spinner (RustDDS matches only while it runs), readers and writers, then the
/// chain on the latest frame. Returns the final counts and times. Errors are set-up errors only;
/// anything that arrives on the wire is logged and skipped.
pub fn run(opts: &LiveOptions, chain: &mut dyn Chain, stop: &dyn Fn() -> bool) -> Result<NodeStats, String> {
    let names = Resolved::new(opts)?.t;
    let dp = opts.env.participant()?;
    let ctx = Context::from_domain_participant(dp.clone()).map_err(|e| format!("ROS 2 context: {e}"))?;
    let ns = if opts.namespace.trim_end_matches('/').is_empty() { "/" } else { opts.namespace.trim_end_matches('/') };
    let node_name = NodeName::new(ns, NODE_NAME).map_err(|e| format!("node name {ns}/{NODE_NAME}: {e:?}"))?;
    let mut node =
        ctx.new_node(node_name, NodeOptions::new().enable_rosout(false)).map_err(|e| format!("ROS 2 node: {e}"))?;
    let spinner = node.spinner().map_err(|e| format!("ROS 2 spinner: {e}"))?;
    let spin = std::thread::spawn(move || futures::executor::block_on(spinner.spin()));
    let out = Outputs::new(&dp, &names)?;
    let shared = Arc::new(Shared {
        state: Mutex::new(State { pair: None, stats: NodeStats::default(), log: RateLog::default(), stop: false }),
        cv: Condvar::new(),
    });
    // The readers are made on the receiving thread, which says whether that worked.
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel::<Result<(), String>>(1);
    let rx = {
        let (shared, names, o, dp) = (shared.clone(), names.clone(), opts.clone(), dp.clone());
        std::thread::spawn(move || match Readers::new(&dp, &names, &o) {
            Ok(r) => {
                let _ = ready_tx.send(Ok(()));
                r.receive(&names, o.sync_tol_ns, &shared);
            }
            Err(e) => {
                let _ = ready_tx.send(Err(e));
            }
        })
    };
    ready_rx.recv().map_err(|_| "the receiving thread stopped".to_string())??;
    let stats = work(opts, &names, chain, &out, &shared, stop);
    shared.lock().stop = true;
    let _ = rx.join();
    node.stop_spinner();
    let _ = spin.join();
    Ok(stats)
}

/// The three readers.
struct Readers {
    rgb: RawReader,
    depth: RawReader,
    info: RawReader,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Rgb,
    Depth,
    Info,
}

type Taken = ros2_client::dds::rustdds::dds::ReadResult<DeserializedCacheChange<RawMsg>>;

impl Readers {
    fn new(dp: &DomainParticipant, t: &LiveTopics, o: &LiveOptions) -> Result<Self, String> {
        let qos = input_qos(o.input_reliable);
        let sub = dp.create_subscriber(&qos).map_err(|e| format!("DDS subscriber: {e}"))?;
        let r = |name: &str, ty: &str| -> Result<RawReader, String> {
            let tp = topic(dp, name, "sensor_msgs", ty, &qos)?;
            sub.create_simple_datareader_no_key::<RawMsg, RawAdapter>(&tp, Some(qos.clone()))
                .map_err(|e| format!("DDS reader on {name}: {e}"))
        };
        let colour = if o.colour == ColourType::Compressed { "CompressedImage" } else { "Image" };
        Ok(Readers { rgb: r(&t.rgb, colour)?, depth: r(&t.depth, "Image")?, info: r(&t.info, "CameraInfo")? })
    }

    /// Takes messages until the node stops; a ticker wakes the loop to look at the stop flag.
    fn receive(self, t: &LiveTopics, tol_ns: u64, shared: &Shared) {
        let (tick_tx, tick_rx) = futures::channel::mpsc::unbounded::<()>();
        let ticker = std::thread::spawn(move || {
            while tick_tx.unbounded_send(()).is_ok() {
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        let mut pairer = Pairer::new(tol_ns, &t.info);
        let tag = |role: Role| move |m: Taken| Some((role, m));
        let streams = vec![
            self.rgb.as_async_stream().map(tag(Role::Rgb)).boxed_local(),
            self.depth.as_async_stream().map(tag(Role::Depth)).boxed_local(),
            self.info.as_async_stream().map(tag(Role::Info)).boxed_local(),
            tick_rx.map(|_| None).boxed_local(),
        ];
        let mut all = futures::stream::select_all(streams);
        futures::executor::block_on(async {
            while let Some(item) = all.next().await {
                match item {
                    Some((role, m)) => on_message(role, m, t, &mut pairer, shared),
                    None if shared.lock().stop => break,
                    None => {}
                }
            }
        });
        drop(all); // ends the ticker
        let _ = ticker.join();
    }
}

/// One message from DDS: counted, its header read, paired; a bad one is logged and skipped.
fn on_message(role: Role, m: Taken, t: &LiveTopics, pairer: &mut Pairer, shared: &Shared) {
    let topic = match role {
        Role::Rgb => &t.rgb,
        Role::Depth => &t.depth,
        Role::Info => &t.info,
    };
    {
        let mut s = shared.lock();
        match role {
            Role::Rgb => s.stats.frames_in += 1,
            Role::Depth => s.stats.depth_in += 1,
            Role::Info => s.stats.info_in += 1,
        }
    }
    let msg = match m {
        Ok(d) => d.into_value().0,
        Err(e) => return shared.bad(topic, &e.to_string()),
    };
    if role == Role::Info {
        if let Err(e) = pairer.push_info(&msg) {
            shared.bad(topic, &e);
        }
        return;
    }
    let h = match read_header(&msg) {
        Ok(h) => h,
        Err(e) => return shared.bad(topic, &e.to_string()),
    };
    let held = Held { stamp_ns: h.stamp_ns, frame_id: h.frame_id, msg, arrived: Instant::now() };
    let pair = if role == Role::Rgb { pairer.push_colour(held) } else { pairer.push_depth(held) };
    let mut s = shared.lock();
    s.stats.unpaired = pairer.unpaired_colour + pairer.unpaired_depth;
    if let Some(p) = pair {
        s.stats.paired += 1;
        if s.pair.replace(p).is_some() {
            s.stats.dropped += 1;
        }
        shared.cv.notify_one();
    }
}

/// The chain's loop: the latest pair, then the status when due, until `stop`.
fn work(
    o: &LiveOptions,
    t: &LiveTopics,
    chain: &mut dyn Chain,
    out: &Outputs,
    shared: &Shared,
    stop: &dyn Fn() -> bool,
) -> NodeStats {
    let mut times = NodeTimes::default();
    let period = o.status_period.max(Duration::from_millis(100));
    let mut next_status = Instant::now() + period;
    loop {
        let pair = {
            let mut s = shared.lock();
            loop {
                if stop() {
                    let mut stats = s.stats.clone();
                    times.fill(&mut stats);
                    return stats;
                }
                let now = Instant::now();
                if s.pair.is_some() || now >= next_status {
                    break s.pair.take();
                }
                let wait = (next_status - now).min(Duration::from_millis(100));
                s = shared.cv.wait_timeout(s, wait).map(|r| r.0).unwrap_or_else(|e| e.into_inner().0);
            }
        };
        if let Some(p) = pair {
            process(o, t, p, chain, out, shared, &mut times);
        }
        if Instant::now() >= next_status {
            publish_status(out, shared, &times);
            next_status = Instant::now() + period;
        }
    }
}

/// The colour image of a message, with the bag reader's decoding and checks (a truncated or corrupt
/// JPEG is an error, not a grey frame).
pub fn decode_colour(msg: &[u8], kind: ColourType) -> Result<RgbImage, String> {
    match kind {
        ColourType::Raw => Image::decode(msg).map_err(|e| e.to_string())?.to_rgb(),
        ColourType::Compressed => CompressedImage::decode(msg).map_err(|e| e.to_string())?.to_rgb(),
    }
}

/// The depth of a message in mm (missing: NaN), checked against the colour image's size, and the
/// encoding's mm per raw value. The raw values become mm by `unit_mm` (mm per raw value; `None`:
/// the encoding's convention, 16UC1 mm and 32FC1 m) times `scale`.
pub fn decode_depth(msg: &[u8], size: (u32, u32), unit_mm: Option<f64>, scale: f64) -> Result<(Vec<f32>, f64), String> {
    let d = Image::decode(msg).map_err(|e| e.to_string())?;
    let conv = d.depth_mm_per_raw().unwrap_or(1.0);
    let mm = d.to_depth_mm_with(unit_mm.unwrap_or(conv) * scale)?;
    if (d.width, d.height) != size {
        return Err(format!(
            "depth is {}x{} but the colour image is {}x{}: depth must be registered to the colour image",
            d.width, d.height, size.0, size.1
        ));
    }
    Ok((mm, conv))
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Decodes a pair, runs the chain and publishes; anything wrong is logged and the frame skipped.
fn process(
    o: &LiveOptions,
    t: &LiveTopics,
    p: Pair,
    chain: &mut dyn Chain,
    out: &Outputs,
    shared: &Shared,
    times: &mut NodeTimes,
) {
    let t0 = Instant::now();
    let rgb = match decode_colour(&p.colour.msg, o.colour) {
        Ok(r) => r,
        Err(e) => return shared.bad(&t.rgb, &e),
    };
    let dc = ms(t0);
    let t1 = Instant::now();
    let (depth_mm, depth_convention_mm) =
        match decode_depth(&p.depth.msg, rgb.dimensions(), o.depth_unit_mm, o.depth_scale) {
            Ok(d) => d,
            Err(e) => return shared.bad(&t.depth, &e),
        };
    let dd = ms(t1);
    let camera = match p.camera.clone().and_then(|c| c.check_size(rgb.width(), rgb.height()).map(|_| c)) {
        Ok(c) => c,
        Err(e) => return shared.bad(&t.info, &e),
    };
    let frame = LiveFrame {
        stamp_ns: p.colour.stamp_ns,
        frame_id: p.colour.frame_id.clone(),
        rgb,
        depth_mm,
        depth_convention_mm,
        camera,
    };
    let tc = Instant::now();
    let result = chain.run(&frame, out.debug_image.is_some());
    let chain_ms = ms(tc);
    let res = match result {
        Ok(r) => r,
        Err(e) => {
            let mut s = shared.lock();
            s.stats.failed += 1;
            s.log.log("chain", &e);
            return;
        }
    };
    let h = Header { stamp_ns: frame.stamp_ns, frame_id: frame.frame_id.clone() };
    let pub_ms = out.publish(&h, &res, shared);
    let latency = p.complete().elapsed().as_secs_f64() * 1e3;
    times.decode_colour.push(dc);
    times.decode_depth.push(dd);
    times.chain.push(chain_ms);
    times.publish.push(pub_ms);
    times.latency.push(latency);
    times.overhead.push(latency - chain_ms);
    shared.lock().stats.processed += 1;
    if out.trace {
        let encoding = match o.colour {
            ColourType::Raw => Image::decode(&p.colour.msg).map_or_else(|_| String::new(), |i| i.encoding),
            ColourType::Compressed => "compressed".to_string(),
        };
        let t = serde_json::json!({"stamp_ns": frame.stamp_ns, "encoding": encoding, "colour_ms": dc, "depth_ms": dd,
            "chain_ms": chain_ms, "publish_ms": pub_ms, "latency_ms": latency, "node_ms": latency - chain_ms});
        eprintln!("citrus-loc node: frame {t}");
    }
}

/// The status line on stderr and the same figures as a `DiagnosticArray`.
fn publish_status(out: &Outputs, shared: &Shared, times: &NodeTimes) {
    let mut stats = shared.lock().stats.clone();
    times.fill(&mut stats);
    eprintln!("citrus-loc node: {}", stats.line());
    let f = |p: Option<super::stats::Percentiles>, q: fn(&super::stats::Percentiles) -> f64| {
        p.map_or(String::new(), |p| format!("{:.3}", q(&p)))
    };
    let values = vec![
        ("frames_in".to_string(), stats.frames_in.to_string()),
        ("processed".into(), stats.processed.to_string()),
        ("dropped".into(), stats.dropped.to_string()),
        ("unpaired".into(), stats.unpaired.to_string()),
        ("bad".into(), stats.bad.to_string()),
        ("failed".into(), stats.failed.to_string()),
        ("latency_p50_ms".into(), f(stats.latency, |p| p.p50_ms)),
        ("latency_p99_ms".into(), f(stats.latency, |p| p.p99_ms)),
        ("node_p50_ms".into(), f(stats.overhead, |p| p.p50_ms)),
        ("chain_p50_ms".into(), f(stats.chain, |p| p.p50_ms)),
    ];
    let level = if stats.frames_in > 0 && stats.processed == 0 { DIAG_WARN } else { DIAG_OK };
    let status = DiagnosticStatus {
        level,
        name: format!("{NODE_NAME}: node"),
        message: stats.line(),
        hardware_id: String::new(),
        values,
    };
    let now = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let msg = encode_diagnostic_array(&Header { stamp_ns: now, frame_id: String::new() }, &[status]);
    Outputs::send(&out.status, &out.names.status, msg, shared);
}
