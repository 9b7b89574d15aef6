//! `citrus-loc node`: the chain as a live ROS 2 node (see `citrus_loc::ros2::live`), with every chain
//! and detector option of `run`, options from a ROS 2 parameters file, and a clean stop with exit 0
//! on SIGINT or SIGTERM, as ROS nodes do (batch commands exit 130 or 143).

use crate::cli::depth_check::{DepthFlags, DepthSource};
use crate::cli::detect::ModelArgs;
use crate::cli::pipeline::ChainArgs;
use crate::cli::track::TrackArgs;
use citrus_loc::detect::AnyDetector;
use citrus_loc::error::{Error, Result};
use citrus_loc::pipeline::{FrameInput, Pipeline};
use citrus_loc::restore::depth_io::DepthUnits;
use citrus_loc::ros2::live::msgs::Detection2D;
use citrus_loc::ros2::live::{Chain, ChainOutput, ColourType, LiveFrame, LiveOptions, LiveTopics, RosEnv};
use citrus_loc::ros2::write::FrameResult;
use citrus_loc::track::Tracker;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What the colour topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RgbType {
    /// CompressedImage when the topic name ends in `/compressed` (image_transport), else Image.
    Auto,
    /// sensor_msgs/msg/Image.
    Raw,
    /// sensor_msgs/msg/CompressedImage.
    Compressed,
}

/// QoS of the input subscriptions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputQos {
    /// Sensor data: best effort, keep last 5; takes reliable and best-effort publishers.
    SensorData,
    /// Reliable, keep last 5 (for drivers that offer only reliable and need acknowledgements).
    Reliable,
}

/// `citrus-loc node` arguments.
#[derive(Debug, clap::Args)]
pub struct NodeArgs {
    /// Colour topic: sensor_msgs/msg/Image (rgb8, bgr8, rgba8, bgra8) or CompressedImage (JPEG, PNG).
    #[arg(long)]
    pub rgb_topic: String,
    /// Depth topic registered to the colour image: sensor_msgs/msg/Image, 16UC1 mm or 32FC1 m.
    #[arg(long)]
    pub depth_topic: String,
    /// sensor_msgs/msg/CameraInfo of the colour image; a frame takes the latest at or before its stamp.
    #[arg(long)]
    pub info_topic: String,
    /// What the colour topic carries.
    #[arg(long, value_enum, default_value_t = RgbType::Auto)]
    pub rgb_type: RgbType,
    /// Colour and depth pair by header stamp, nearest within this many milliseconds.
    #[arg(long, default_value_t = 20.0)]
    pub sync_tol_ms: f64,
    /// Namespace of the node and of relative topic names (e.g. /robot1).
    #[arg(long, default_value = "")]
    pub namespace: String,
    /// vision_msgs/msg/Detection3DArray output (m, the colour image's stamp and frame_id).
    #[arg(long, default_value = "citrus_loc/detections")]
    pub detections_topic: String,
    /// visualization_msgs/msg/MarkerArray output (3D boxes and labels, for RViz and Foxglove).
    #[arg(long, default_value = "citrus_loc/markers")]
    pub markers_topic: String,
    /// diagnostic_msgs/msg/DiagnosticArray output: frames in, processed, dropped, latency.
    #[arg(long, default_value = "citrus_loc/status")]
    pub status_topic: String,
    /// Also publish the detector's boxes (px) as vision_msgs/msg/Detection2DArray on this topic.
    #[arg(long)]
    pub detections_2d_topic: Option<String>,
    /// Publish the 3D overlay as sensor_msgs/msg/CompressedImage (JPEG) on --debug-image-topic.
    #[arg(long)]
    pub debug_image: bool,
    /// Topic of --debug-image.
    #[arg(long, default_value = "citrus_loc/debug_image/compressed")]
    pub debug_image_topic: String,
    /// QoS of the inputs.
    #[arg(long, value_enum, default_value_t = InputQos::SensorData)]
    pub input_qos: InputQos,
    /// Seconds between status lines (stderr) and status messages.
    #[arg(long, default_value_t = 5.0)]
    pub status_period_s: f64,
    /// Units of the depth topic, overriding its encoding's convention (16UC1 mm, 32FC1 m).
    #[arg(long, value_enum)]
    pub depth_units: Option<DepthUnits>,
    /// Factor on the raw depth values: mm = value x F (times 1000 with `--depth-units m`).
    #[arg(long, default_value_t = 1.0)]
    pub depth_scale: f64,
    /// Warn (once) instead of skipping a frame whose depth does not look like a scene (median
    /// outside 0.2..20 m, or fruit outside about 30..150 mm at that depth).
    #[arg(long)]
    pub allow_odd_depth: bool,
    /// ROS 2 parameters file (`citrus_loc: ros__parameters: {rgb_topic: ..., k: 16}`, keys are the
    /// flags with _ for -); flags given on the command line win.
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// Options of the chain.
    #[command(flatten)]
    pub chain: ChainArgs,
    /// Detector options (without `--model`, the colour proposals are used).
    #[command(flatten)]
    pub model: ModelArgs,
    /// Tracking: with `--track`, each Detection3D's `id` (and each marker's) is the fruit's track
    /// id, and fruit whose track is not counted yet are left out.
    #[command(flatten)]
    pub track: TrackArgs,
}

/// The chain of `run`: the detector, then the pipeline.
struct CliChain {
    pipe: Pipeline,
    det: AnyDetector,
    depth: DepthFlags,
    /// Whether odd depth was reported already (`--allow-odd-depth` warns once).
    warned: bool,
    /// The tracker, with `--track`: frames in the order they are processed.
    tracker: Option<Tracker>,
}

impl CliChain {
    /// The depth's units checked against the scene, as `run` checks a bag's: an error skips the
    /// frame; with `--allow-odd-depth` the first odd frame is reported and the node goes on.
    fn check_depth(
        &mut self,
        f: &LiveFrame,
        dets: &[citrus_loc::detect::Detection],
    ) -> std::result::Result<(), String> {
        let strict = DepthFlags { allow_odd: false, ..self.depth };
        let source = DepthSource::Bag(f.depth_convention_mm);
        let Err(e) = strict.check("", &f.depth_mm, f.rgb.width(), dets, f.camera.fx_px, source) else { return Ok(()) };
        if !self.depth.allow_odd {
            return Err(e.to_string());
        }
        if !std::mem::replace(&mut self.warned, true) {
            eprintln!("citrus-loc node: warning: {e}; further odd frames go on unreported");
        }
        Ok(())
    }
}

impl Chain for CliChain {
    fn run(&mut self, f: &LiveFrame, overlay: bool) -> std::result::Result<ChainOutput, String> {
        let dets = self.det.detect((&f.rgb).into(), Some(&f.depth_mm), Some(&f.camera)).map_err(|e| e.to_string())?;
        self.check_depth(f, &dets)?;
        let input = FrameInput { rgb: (&f.rgb).into(), depth_mm: &f.depth_mm, camera: &f.camera, detections: &dets };
        let o = self.pipe.run_frame(&input).map_err(|e| e.to_string())?;
        let boxes_2d = dets
            .iter()
            .enumerate()
            .map(|(i, d)| Detection2D {
                id: i.to_string(),
                class_id: d.class_name.clone().unwrap_or_else(|| "citrus".into()),
                score: d.score as f64,
                centre_px: [(d.bbox.x + d.bbox.w / 2.0) as f64, (d.bbox.y + d.bbox.h / 2.0) as f64],
                size_px: [d.bbox.w as f64, d.bbox.h as f64],
            })
            .collect();
        let mut result = FrameResult::from_record(&o.record, f.stamp_ns, &f.frame_id);
        if let Some(t) = &mut self.tracker {
            // Detection index -> track id; the fruit of tracks not counted yet are left out.
            let ids: std::collections::HashMap<usize, u64> = t
                .update(&o.record)
                .iter()
                .filter_map(|x| Some((o.record.fruits.get(x.index)?.index, x.track_id?)))
                .collect();
            result.fruits.retain_mut(|x| ids.get(&x.index).map(|&id| x.index = id as usize).is_some());
        }
        Ok(ChainOutput { result, boxes_2d, overlay: overlay.then(|| citrus_loc::output::overlay_3d(&f.rgb, &o)) })
    }
}

impl NodeArgs {
    fn depth_flags(&self) -> DepthFlags {
        DepthFlags { units: self.depth_units, scale: self.depth_scale, allow_odd: self.allow_odd_depth }
    }

    fn options(&self) -> Result<LiveOptions> {
        if !(self.sync_tol_ms.is_finite() && self.sync_tol_ms >= 0.0) {
            return Err(Error::invalid(format!("--sync-tol-ms must be a number >= 0, got {}", self.sync_tol_ms)));
        }
        if !(self.status_period_s.is_finite() && self.status_period_s >= 0.1) {
            return Err(Error::invalid(format!("--status-period-s must be >= 0.1, got {}", self.status_period_s)));
        }
        self.depth_flags().check_scale()?;
        let colour = match self.rgb_type {
            RgbType::Raw => ColourType::Raw,
            RgbType::Compressed => ColourType::Compressed,
            RgbType::Auto if self.rgb_topic.ends_with("/compressed") => ColourType::Compressed,
            RgbType::Auto => ColourType::Raw,
        };
        Ok(LiveOptions {
            env: RosEnv::from_env().map_err(Error::invalid)?,
            namespace: self.namespace.clone(),
            topics: LiveTopics {
                rgb: self.rgb_topic.clone(),
                depth: self.depth_topic.clone(),
                info: self.info_topic.clone(),
                detections: self.detections_topic.clone(),
                markers: self.markers_topic.clone(),
                status: self.status_topic.clone(),
                boxes_2d: self.detections_2d_topic.clone(),
                debug_image: self.debug_image.then(|| self.debug_image_topic.clone()),
            },
            colour,
            sync_tol_ns: (self.sync_tol_ms * 1e6).round() as u64,
            input_reliable: self.input_qos == InputQos::Reliable,
            status_period: Duration::from_secs_f64(self.status_period_s),
            depth_unit_mm: self.depth_units.map(|u| u.mm_per_unit()),
            depth_scale: self.depth_scale,
        })
    }
}

/// Runs `citrus-loc node` until SIGINT or SIGTERM; prints the final counts (JSON with `--json`).
pub fn node(a: &NodeArgs, json: bool) -> Result<()> {
    a.model.check()?;
    crate::cli::checks::check_k(a.chain.k)?;
    let opts = a.options()?;
    opts.check().map_err(Error::invalid)?;
    let tracker = a.track.track.then(|| a.track.options().and_then(Tracker::new)).transpose()?;
    // The first SIGINT or SIGTERM stops the node (a second one kills it at once).
    crate::cli::signals::install();
    keep_freed_memory();
    // Warm start: the device, shader pipelines and model session exist before the first message.
    let t0 = Instant::now();
    let pipe = Pipeline::new(a.chain.options()?)?;
    let det = a.model.detector()?;
    eprintln!(
        "citrus-loc node: chain ready in {:.0} ms ({} on {}); domain {}{}; {} -> {}",
        t0.elapsed().as_secs_f64() * 1e3,
        det.name(),
        pipe.backend(),
        opts.env.domain_id,
        if opts.env.localhost_only { ", localhost only" } else { "" },
        a.rgb_topic,
        a.detections_topic
    );
    let mut chain = CliChain { pipe, det, depth: a.depth_flags(), warned: false, tracker };
    let stats = citrus_loc::ros2::live::run(&opts, &mut chain, &|| crate::cli::signals::received().is_some())
        .map_err(Error::invalid)?;
    eprintln!("citrus-loc node: stopped; {}", stats.line());
    if json {
        crate::cli::print_json(&stats)?;
    }
    Ok(())
}

/// Keeps the memory of a frame's buffers in the process when they are freed. By default glibc
/// gives large blocks back to the kernel at once, and each frame's 1080p buffers were then paged in
/// again: about 10 ms a pair, of the node's 13 ms (measured with `node_overhead_on_1080p_frames`).
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt(3) only changes the allocator's thresholds (it takes its own locks).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

/// The ROS 2 parameters of `citrus_loc` in `path` as flags, checked against `cmd` (the `node`
/// subcommand): `/**` first, then `citrus_loc`, `/citrus_loc` or `<namespace>/citrus_loc`.
pub fn params_flags(path: &Path, cmd: &clap::Command) -> Result<Vec<OsString>> {
    use yaml_rust2::{Yaml, YamlLoader};
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let docs = YamlLoader::load_from_str(&text).map_err(|e| Error::file(path, format!("not YAML: {e}")))?;
    let root = docs.first().and_then(|d| d.as_hash()).ok_or_else(|| Error::file(path, "expected a mapping"))?;
    let mut out = Vec::new();
    let mut found = false;
    let wild = root.iter().filter(|(k, _)| k.as_str() == Some("/**"));
    let mine = root.iter().filter(|(k, _)| {
        k.as_str().is_some_and(|k| k.trim_start_matches('/').rsplit('/').next() == Some("citrus_loc"))
    });
    for (node, v) in wild.chain(mine) {
        let name = node.as_str().unwrap_or_default();
        let params = v["ros__parameters"]
            .as_hash()
            .ok_or_else(|| Error::file(path, format!("{name}: expected a ros__parameters mapping")))?;
        found = true;
        for (k, v) in params {
            let key =
                k.as_str().ok_or_else(|| Error::file(path, format!("{name}: a parameter name is not a string")))?;
            let long = key.replace('_', "-");
            let arg = cmd.get_arguments().find(|a| a.get_long() == Some(long.as_str()) && long != "params-file");
            let Some(arg) = arg else {
                return Err(Error::file(path, format!("{name}: parameter {key} is not an option of citrus-loc node")));
            };
            let flag = matches!(arg.get_action(), clap::ArgAction::SetTrue);
            let value = match v {
                Yaml::String(s) => s.clone(),
                Yaml::Integer(i) => i.to_string(),
                Yaml::Real(r) => r.clone(),
                Yaml::Boolean(b) if flag => {
                    if *b {
                        out.push(format!("--{long}").into());
                    }
                    continue;
                }
                Yaml::Boolean(b) => b.to_string(),
                Yaml::Array(a) => {
                    a.iter().map(yaml_scalar).collect::<Option<Vec<_>>>().map(|v| v.join(",")).ok_or_else(|| {
                        Error::file(path, format!("{name}: parameter {key}: a list of scalars expected"))
                    })?
                }
                _ => {
                    return Err(Error::file(
                        path,
                        format!("{name}: parameter {key}: expected a string, number, bool or list"),
                    ));
                }
            };
            if flag {
                return Err(Error::file(path, format!("{name}: parameter {key} is a switch: expected true or false")));
            }
            out.push(format!("--{long}").into());
            out.push(value.into());
        }
    }
    if !found {
        return Err(Error::file(path, "no citrus_loc: ros__parameters: (nor /**:) in the file"));
    }
    Ok(out)
}

fn yaml_scalar(y: &yaml_rust2::Yaml) -> Option<String> {
    use yaml_rust2::Yaml;
    match y {
        Yaml::String(s) => Some(s.clone()),
        Yaml::Integer(i) => Some(i.to_string()),
        Yaml::Real(r) => Some(r.clone()),
        Yaml::Boolean(b) => Some(b.to_string()),
        _ => None,
    }
}

/// The command line with the parameters of `node --params-file FILE` put right after `node`, so
/// that the flags given on the command line, which come later, win.
pub fn expand_params(args: Vec<OsString>, cmd: &clap::Command) -> Result<Vec<OsString>> {
    let Some(at) = args.iter().position(|a| a == "node") else { return Ok(args) };
    let mut file = None;
    for (i, a) in args.iter().enumerate().skip(at + 1) {
        let s = a.to_string_lossy();
        if s == "--params-file" {
            file = args.get(i + 1).map(PathBuf::from);
        } else if let Some(v) = s.strip_prefix("--params-file=") {
            file = Some(PathBuf::from(v));
        }
    }
    let Some(file) = file else { return Ok(args) };
    let Some(sub) = cmd.find_subcommand("node") else { return Ok(args) };
    let flags = params_flags(&file, sub)?;
    let mut out: Vec<OsString> = args[..=at].to_vec();
    out.extend(flags);
    out.extend_from_slice(&args[at + 1..]);
    Ok(out)
}
