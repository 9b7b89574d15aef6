//! Reading RGB-D frames from a ROS 2 bag in MCAP (chunks compressed with zstd, lz4 or not at all).
//!
//! Two streaming passes, so that memory holds one batch of decoded frames, not the bag:
//! [`scan`] reads every message header of the colour and depth topics and every `CameraInfo`, and
//! pairs colour with depth by header stamp (nearest within the tolerance, one to one); then
//! [`BagPlan::read_frames`] streams the bag again and decodes the frames asked for, handing each to a callback
//! as soon as both of its messages have been read.
//!
//! A frame's stem is its colour stamp in nanoseconds. Errors name the topic and the message's index
//! on it (from 0); a bad message fails its frame only.

use super::msgs::{CameraInfo, CompressedImage, Image, read_header};
use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use image::RgbImage;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The three topics of a bag run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BagTopics {
    /// `sensor_msgs/msg/Image` or `sensor_msgs/msg/CompressedImage` colour topic.
    pub rgb: String,
    /// `sensor_msgs/msg/Image` depth topic (`16UC1` mm or `32FC1` m), aligned to the colour.
    pub depth: String,
    /// `sensor_msgs/msg/CameraInfo` of the colour image.
    pub info: String,
}

/// Which of the three topics a message is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Rgb,
    Depth,
    Info,
}

/// Whether the colour topic carries raw or compressed images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ColourKind {
    Raw,
    Compressed,
}

const IMAGE: &str = "sensor_msgs/msg/Image";
const COMPRESSED: &str = "sensor_msgs/msg/CompressedImage";
const INFO: &str = "sensor_msgs/msg/CameraInfo";

/// Counts of a bag run, written into `summary.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BagStats {
    /// The MCAP file.
    pub bag: String,
    /// Messages on the colour topic.
    pub colour_messages: usize,
    /// Messages on the depth topic.
    pub depth_messages: usize,
    /// Messages on the info topic.
    pub info_messages: usize,
    /// Colour/depth pairs (frames).
    pub paired: usize,
    /// Colour messages without depth within the tolerance.
    pub unpaired_colour: usize,
    /// Depth messages left without colour.
    pub unpaired_depth: usize,
    /// The stamps (ns) of the colour messages without depth.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub unpaired_colour_stamps: Vec<u64>,
    /// Colour messages with the stamp of an earlier one (left out: the stem would repeat).
    pub duplicate_colour_stamps: usize,
    /// Messages whose header or CameraInfo could not be decoded, with the reason.
    pub bad_messages: Vec<String>,
    /// The pairing tolerance, ms.
    pub sync_tol_ms: f64,
    /// Why reading stopped early (a truncated or corrupt file), if it did.
    pub read_error: Option<String>,
}

/// One colour/depth pair found by [`scan`].
#[derive(Debug, Clone, PartialEq)]
pub struct FramePair {
    /// Colour stamp, ns since the epoch.
    pub stamp_ns: u64,
    /// `frame_id` of the colour image.
    pub frame_id: String,
    /// Index of the colour message on its topic.
    pub rgb_index: usize,
    /// Index of the depth message on its topic.
    pub depth_index: usize,
    /// Depth stamp minus colour stamp, ns.
    pub depth_offset_ns: i64,
    /// The latest camera at the colour stamp, or why there is none.
    pub camera: std::result::Result<CameraIntrinsics, String>,
}

impl FramePair {
    /// The frame's stem: the colour stamp in ns.
    pub fn stem(&self) -> String {
        self.stamp_ns.to_string()
    }
}

/// What [`scan`] found.
#[derive(Debug, Clone)]
pub struct BagPlan {
    /// The MCAP file read.
    pub path: PathBuf,
    /// The topics.
    pub topics: BagTopics,
    /// Frames in colour stamp order.
    pub pairs: Vec<FramePair>,
    /// Counts.
    pub stats: BagStats,
    /// Units of the depth topic instead of its encoding's convention (16UC1 mm, 32FC1 m); None:
    /// the convention (`--depth-units`).
    pub depth_units: Option<crate::restore::depth_io::DepthUnits>,
    /// Factor on the raw depth after the units: mm = value x unit x scale (`--depth-scale`; default 1).
    pub depth_scale: f64,
    colour: ColourKind,
}

/// A decoded frame.
#[derive(Debug, Clone)]
pub struct BagFrame {
    /// Index in [`BagPlan::pairs`].
    pub pair: usize,
    /// Colour stamp, ns.
    pub stamp_ns: u64,
    /// `frame_id` of the colour image.
    pub frame_id: String,
    /// The colour image.
    pub rgb: RgbImage,
    /// Depth, mm, row-major, `NaN` where missing.
    pub depth_mm: Vec<f32>,
    /// mm per raw value of the depth encoding's convention (1 for 16UC1, 1000 for 32FC1), before
    /// [`BagPlan::depth_units`] and [`BagPlan::depth_scale`].
    pub depth_mm_per_raw: f64,
    /// The camera.
    pub camera: CameraIntrinsics,
}

/// The MCAP file of `path`: the file itself, or the only `.mcap` in a rosbag2 folder.
pub fn resolve_bag(path: &Path) -> Result<PathBuf> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| Error::io(path, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    match v.len() {
        1 => Ok(v.remove(0)),
        0 => Err(Error::file(path, "folder holds no .mcap file")),
        n => Err(Error::file(path, format!("folder holds {n} .mcap files; give one with --bag"))),
    }
}

struct ChannelInfo {
    topic: String,
    schema: String,
    messages: usize,
}

/// Streams the messages of `path`; `on_message(role, index on its topic, log time, data)` gets those of
/// the three topics, after their channels were checked. Returns the channels seen (by id) and the
/// error that stopped reading early, if any.
fn stream(
    path: &Path,
    topics: &BagTopics,
    mut on_message: impl FnMut(Role, usize, &[u8]) -> Result<()>,
) -> Result<(BTreeMap<u16, ChannelInfo>, Option<String>)> {
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = LinearReader::new();
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut roles: HashMap<u16, Role> = HashMap::new();
    let mut counts: HashMap<Role, usize> = HashMap::new();
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => return Ok((channels, Some(format!("MCAP reading stopped: {e}")))),
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need)).map_err(|e| Error::io(path, e))?;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => return Ok((channels, Some(format!("MCAP record {opcode:#04x} is corrupt: {e}")))),
                };
                match record {
                    mcap::records::Record::Schema { header, .. } => {
                        schemas.insert(header.id, header.name);
                    }
                    mcap::records::Record::Channel(c) => {
                        let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                        let role = if c.topic == topics.rgb {
                            Some(Role::Rgb)
                        } else if c.topic == topics.depth {
                            Some(Role::Depth)
                        } else if c.topic == topics.info {
                            Some(Role::Info)
                        } else {
                            None
                        };
                        if let Some(role) = role {
                            check_channel(path, role, &c.topic, &schema, &c.message_encoding)?;
                            roles.insert(c.id, role);
                        }
                        channels.entry(c.id).or_insert(ChannelInfo { topic: c.topic, schema, messages: 0 });
                    }
                    mcap::records::Record::Message { header, data } => {
                        if let Some(c) = channels.get_mut(&header.channel_id) {
                            c.messages += 1;
                        }
                        if let Some(&role) = roles.get(&header.channel_id) {
                            let n = counts.entry(role).or_insert(0);
                            let index = *n;
                            *n += 1;
                            on_message(role, index, &data)?;
                        }
                    }
                    _ => {}
                }
            }
        }
    }
    Ok((channels, None))
}

fn check_channel(path: &Path, role: Role, topic: &str, schema: &str, encoding: &str) -> Result<()> {
    let ok = match role {
        Role::Rgb => schema == IMAGE || schema == COMPRESSED,
        Role::Depth => schema == IMAGE,
        Role::Info => schema == INFO,
    };
    let want = match role {
        Role::Rgb => "sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage",
        Role::Depth => IMAGE,
        Role::Info => INFO,
    };
    if !ok {
        return Err(Error::file(path, format!("topic {topic} has type '{schema}', expected {want}")));
    }
    if encoding != "cdr" {
        return Err(Error::file(path, format!("topic {topic} is encoded as '{encoding}', expected cdr")));
    }
    Ok(())
}

/// `<topic> message #<index>`, the name of a message in errors.
fn msg_name(topic: &str, index: usize) -> String {
    format!("{topic} message #{index}")
}

/// Reads the headers of the colour and depth messages and every `CameraInfo` of `path` (a file or a
/// rosbag2 folder) and pairs colour with depth: each colour message takes the depth message nearest
/// in stamp within `sync_tol_ns`, closest pairs first, each depth message used once. A topic missing
/// from the bag is an error that lists the topics there are.
///
/// ```no_run
/// use citrus_loc::ros2::{BagTopics, scan};
///
/// let topics = BagTopics {
///     rgb: "/zed2/zed_node/rgb/image_rect_color".into(),
///     depth: "/zed2/zed_node/depth/depth_registered".into(),
///     info: "/zed2/zed_node/rgb/camera_info".into(),
/// };
/// let plan = scan("rec.mcap".as_ref(), &topics, 20_000_000).unwrap();
/// println!("{} frames, {} colour unpaired", plan.pairs.len(), plan.stats.unpaired_colour);
/// plan.read_frames(&vec![true; plan.pairs.len()], |_, frame| {
///     match frame {
///         Ok(f) => println!("{}: {}x{}, fx {} px", f.stamp_ns, f.rgb.width(), f.rgb.height(), f.camera.fx_px),
///         Err(e) => eprintln!("{e}"),
///     }
///     Ok(())
/// })
/// .unwrap();
/// ```
pub fn scan(path: &Path, topics: &BagTopics, sync_tol_ns: u64) -> Result<BagPlan> {
    let path = resolve_bag(path)?;
    let mut rgb: Vec<(u64, usize, String)> = Vec::new();
    let mut depth: Vec<(u64, usize)> = Vec::new();
    let mut infos: Vec<(u64, std::result::Result<CameraIntrinsics, String>)> = Vec::new();
    let mut stats =
        BagStats { bag: path.display().to_string(), sync_tol_ms: sync_tol_ns as f64 / 1e6, ..Default::default() };
    let mut bad = Vec::new();
    let (channels, read_error) = stream(&path, topics, |role, index, data| {
        match role {
            Role::Rgb => match checked_header(data) {
                Ok(h) => rgb.push((h.stamp_ns, index, h.frame_id)),
                Err(e) => bad.push(format!("{}: {e}", msg_name(&topics.rgb, index))),
            },
            Role::Depth => match checked_header(data) {
                Ok(h) => depth.push((h.stamp_ns, index)),
                Err(e) => bad.push(format!("{}: {e}", msg_name(&topics.depth, index))),
            },
            Role::Info => match CameraInfo::decode(data) {
                Ok(info) => infos.push((info.header.stamp_ns, info.intrinsics())),
                Err(e) => bad.push(format!("{}: {e}", msg_name(&topics.info, index))),
            },
        }
        Ok(())
    })?;
    let topic_count = |t: &str| channels.values().filter(|c| c.topic == t).map(|c| c.messages).sum::<usize>();
    check_topics(&path, topics, &channels, read_error.as_deref())?;
    stats.colour_messages = topic_count(&topics.rgb);
    stats.depth_messages = topic_count(&topics.depth);
    stats.info_messages = topic_count(&topics.info);
    stats.read_error = read_error;
    let colour = if channels.values().any(|c| c.topic == topics.rgb && c.schema == COMPRESSED) {
        ColourKind::Compressed
    } else {
        ColourKind::Raw
    };

    let before = rgb.len();
    let rgb = without_repeated_stamps(rgb, &topics.rgb, &mut bad);
    stats.duplicate_colour_stamps = before - rgb.len();
    bad.sort();
    stats.bad_messages = bad;
    depth.sort();
    infos.sort_by_key(|i| i.0);
    let matches = match_stamps(
        &rgb.iter().map(|r| r.0).collect::<Vec<_>>(),
        &depth.iter().map(|d| d.0).collect::<Vec<_>>(),
        sync_tol_ns,
    );
    let mut pairs = Vec::new();
    for (ci, m) in matches.iter().enumerate() {
        let Some(di) = *m else {
            stats.unpaired_colour_stamps.push(rgb[ci].0);
            continue;
        };
        let (stamp_ns, rgb_index, frame_id) = rgb[ci].clone();
        pairs.push(FramePair {
            stamp_ns,
            frame_id,
            rgb_index,
            depth_index: depth[di].1,
            depth_offset_ns: depth[di].0 as i64 - stamp_ns as i64,
            camera: camera_at(&infos, stamp_ns, &topics.info),
        });
    }
    stats.paired = pairs.len();
    stats.unpaired_colour = rgb.len() - pairs.len();
    stats.unpaired_depth = depth.len() - pairs.len();
    Ok(BagPlan { path, topics: topics.clone(), pairs, stats, depth_units: None, depth_scale: 1.0, colour })
}

/// An error listing the topics there are when one of `topics` is not in the bag.
fn check_topics(
    path: &Path,
    topics: &BagTopics,
    channels: &BTreeMap<u16, ChannelInfo>,
    read_error: Option<&str>,
) -> Result<()> {
    let missing: Vec<&str> = [&topics.rgb, &topics.depth, &topics.info]
        .into_iter()
        .filter(|t| !channels.values().any(|c| &c.topic == *t))
        .map(|t| t.as_str())
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    let list: Vec<String> =
        channels.values().map(|c| format!("{} ({}, {} messages)", c.topic, c.schema, c.messages)).collect();
    let list = if list.is_empty() { "none".to_string() } else { list.join(", ") };
    let why = read_error.map(|e| format!(" (reading stopped early: {e})")).unwrap_or_default();
    Err(Error::file(path, format!("topic(s) {} not in the bag; topics there: {list}{why}", missing.join(", "))))
}

/// The colour messages sorted by stamp, each stamp once: a repeated stamp would repeat the frame's
/// name, so the later message is left out and named in `bad`.
fn without_repeated_stamps(
    mut rgb: Vec<(u64, usize, String)>,
    topic: &str,
    bad: &mut Vec<String>,
) -> Vec<(u64, usize, String)> {
    rgb.sort_by_key(|r| (r.0, r.1));
    let mut kept: Vec<(u64, usize, String)> = Vec::with_capacity(rgb.len());
    for r in rgb {
        match kept.last() {
            Some(k) if k.0 == r.0 => bad.push(format!(
                "{}: repeats the stamp {} ns of {}; left out (a frame's name is its stamp)",
                msg_name(topic, r.1),
                r.0,
                msg_name(topic, k.1)
            )),
            _ => kept.push(r),
        }
    }
    kept
}

/// The header of a colour or depth message; a negative `stamp.sec` (which would clamp to 0, so that
/// every such message had one stamp) is an error.
fn checked_header(data: &[u8]) -> std::result::Result<super::msgs::Header, String> {
    let h = read_header(data).map_err(|e| e.to_string())?;
    let sec = super::msgs::read_stamp_sec(data).map_err(|e| e.to_string())?;
    if sec < 0 {
        return Err(format!("header.stamp.sec is {sec}, before 1970: the stamp cannot pair; left out"));
    }
    Ok(h)
}

/// For each colour stamp (sorted), the index of its depth stamp (sorted): the nearest within `tol`,
/// assigned closest pairs first so that each depth stamp serves one colour stamp.
fn match_stamps(colour: &[u64], depth: &[u64], tol: u64) -> Vec<Option<usize>> {
    let mut cand: Vec<(u64, usize, usize)> = Vec::new();
    for (ci, &c) in colour.iter().enumerate() {
        let lo = depth.partition_point(|&d| d < c.saturating_sub(tol));
        for (di, &d) in depth.iter().enumerate().skip(lo) {
            if d > c.saturating_add(tol) {
                break;
            }
            cand.push((c.abs_diff(d), ci, di));
        }
    }
    cand.sort();
    let mut out = vec![None; colour.len()];
    let mut used = vec![false; depth.len()];
    for (_, ci, di) in cand {
        if out[ci].is_none() && !used[di] {
            out[ci] = Some(di);
            used[di] = true;
        }
    }
    out
}

/// The camera of the latest `CameraInfo` stamped at or before `stamp_ns` (the first one when all come
/// later: a driver may publish the info just after the first image).
fn camera_at(
    infos: &[(u64, std::result::Result<CameraIntrinsics, String>)],
    stamp_ns: u64,
    topic: &str,
) -> std::result::Result<CameraIntrinsics, String> {
    let i = infos.partition_point(|i| i.0 <= stamp_ns);
    let (s, cam) = match i {
        0 => infos.first().ok_or_else(|| format!("no CameraInfo on {topic}"))?,
        i => &infos[i - 1],
    };
    cam.clone().map_err(|e| format!("CameraInfo on {topic} stamped {s} ns: {e}"))
}

impl BagPlan {
    /// Streams the bag again and calls `on_frame` with each frame whose `wanted[pair]` is true, or with
    /// the error that names its bad message; frames come as soon as both messages have been read.
    /// Only messages of wanted frames are kept, until their partner arrives.
    pub fn read_frames(
        &self,
        wanted: &[bool],
        mut on_frame: impl FnMut(usize, std::result::Result<BagFrame, String>) -> Result<()>,
    ) -> Result<()> {
        let mut by_rgb: HashMap<usize, usize> = HashMap::new();
        let mut by_depth: HashMap<usize, usize> = HashMap::new();
        for (i, p) in self.pairs.iter().enumerate() {
            if wanted.get(i).copied().unwrap_or(false) {
                by_rgb.insert(p.rgb_index, i);
                by_depth.insert(p.depth_index, i);
            }
        }
        let mut pending_rgb: HashMap<usize, Vec<u8>> = HashMap::new();
        let mut pending_depth: HashMap<usize, Vec<u8>> = HashMap::new();
        let (_, _) = stream(&self.path, &self.topics, |role, index, data| {
            let (pair, mine, other) = match role {
                Role::Rgb => match by_rgb.get(&index) {
                    Some(&p) => (p, &mut pending_rgb, &mut pending_depth),
                    None => return Ok(()),
                },
                Role::Depth => match by_depth.get(&index) {
                    Some(&p) => (p, &mut pending_depth, &mut pending_rgb),
                    None => return Ok(()),
                },
                Role::Info => return Ok(()),
            };
            match other.remove(&pair) {
                None => {
                    mine.insert(pair, data.to_vec());
                    Ok(())
                }
                Some(o) => {
                    let (c, d) = if role == Role::Rgb { (data, o.as_slice()) } else { (o.as_slice(), data) };
                    on_frame(pair, self.decode(pair, c, d))
                }
            }
        })?;
        // A read error (reported by scan) can leave frames half read.
        let mut left: Vec<usize> = pending_rgb.keys().chain(pending_depth.keys()).copied().collect();
        left.sort();
        for pair in left {
            let why = self.stats.read_error.clone().unwrap_or_else(|| "the bag changed between passes".into());
            on_frame(pair, Err(format!("colour or depth message not read: {why}")))?;
        }
        Ok(())
    }

    fn decode(&self, pair: usize, colour: &[u8], depth: &[u8]) -> std::result::Result<BagFrame, String> {
        let p = &self.pairs[pair];
        let (rn, dn) = (msg_name(&self.topics.rgb, p.rgb_index), msg_name(&self.topics.depth, p.depth_index));
        let rgb = match self.colour {
            ColourKind::Raw => Image::decode(colour).map_err(|e| e.to_string()).and_then(|m| m.to_rgb()),
            ColourKind::Compressed => {
                CompressedImage::decode(colour).map_err(|e| e.to_string()).and_then(|m| m.to_rgb())
            }
        }
        .map_err(|e| format!("{rn}: {e}"))?;
        let dimg = Image::decode(depth).map_err(|e| format!("{dn}: {e}"))?;
        let conv = dimg.depth_mm_per_raw().unwrap_or(1.0);
        let depth_mm_per_raw = self.depth_units.map_or(conv, |u| u.mm_per_unit()) * self.depth_scale;
        let depth_mm = dimg.to_depth_mm_with(depth_mm_per_raw).map_err(|e| format!("{dn}: {e}"))?;
        if (dimg.width, dimg.height) != rgb.dimensions() {
            return Err(format!(
                "{dn} is {}x{} but the colour {rn} is {}x{}: depth must be registered to the colour image",
                dimg.width,
                dimg.height,
                rgb.width(),
                rgb.height()
            ));
        }
        let camera = p.camera.clone()?;
        camera.check_size(rgb.width(), rgb.height()).map_err(|e| format!("{}: {e}", self.topics.info))?;
        Ok(BagFrame {
            pair,
            stamp_ns: p.stamp_ns,
            frame_id: p.frame_id.clone(),
            rgb,
            depth_mm,
            depth_mm_per_raw: conv,
            camera,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_match_one_to_one_nearest_first() {
        let ms = 1_000_000;
        // Colour every 33 ms; depth 3 ms late, the third one dropped, one spare far away.
        let colour = [0, 33 * ms, 66 * ms, 99 * ms];
        let depth = [3 * ms, 36 * ms, 102 * ms, 500 * ms];
        let m = match_stamps(&colour, &depth, 20 * ms);
        assert_eq!(m, vec![Some(0), Some(1), None, Some(2)]);
        // Two colour stamps competing for one depth: the nearer wins.
        assert_eq!(match_stamps(&[10 * ms, 12 * ms], &[13 * ms], 20 * ms), vec![None, Some(0)]);
        assert_eq!(match_stamps(&[0], &[21 * ms], 20 * ms), vec![None]);
    }

    use crate::ros2::cdr::CdrWriter;
    use crate::ros2::msgs::Header;
    use std::collections::BTreeMap;

    fn image(stamp_ns: u64, enc: &str, w: u32, h: u32, bpp: u32, fill: impl Fn(u32, u32) -> Vec<u8>) -> Vec<u8> {
        let mut c = CdrWriter::new(true);
        Header { stamp_ns, frame_id: "cam_optical".into() }.write(&mut c);
        c.u32(h);
        c.u32(w);
        c.string(enc);
        c.u8(0);
        c.u32(w * bpp);
        let data: Vec<u8> = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).flat_map(|(x, y)| fill(x, y)).collect();
        c.bytes(&data);
        c.finish()
    }

    fn info(stamp_ns: u64, fx: f64, w: u32, h: u32) -> Vec<u8> {
        let mut c = CdrWriter::new(true);
        Header { stamp_ns, frame_id: "cam_optical".into() }.write(&mut c);
        c.u32(h);
        c.u32(w);
        c.string("plumb_bob");
        c.len(0);
        [fx, 0.0, w as f64 / 2.0, 0.0, fx, h as f64 / 2.0, 0.0, 0.0, 1.0].iter().for_each(|&v| c.f64(v));
        (0..9).for_each(|_| c.f64(0.0));
        (0..12).for_each(|_| c.f64(0.0));
        (0..6).for_each(|_| c.u32(0));
        c.u8(0);
        c.finish()
    }

    /// A bag written with the `mcap` crate: 3 frames, the second camera different, the last depth
    /// 5 ms late, one colour without depth.
    fn write_bag(path: &Path, compression: Option<mcap::Compression>) {
        let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut w = mcap::WriteOptions::new().compression(compression).chunk_size(Some(4096)).create(f).unwrap();
        let meta = BTreeMap::new();
        let si = w.add_schema(IMAGE, "ros2msg", b"").unwrap();
        let sc = w.add_schema(INFO, "ros2msg", b"").unwrap();
        let so = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data").unwrap();
        let rgb = w.add_channel(si, "/c", "cdr", &meta).unwrap();
        let depth = w.add_channel(si, "/d", "cdr", &meta).unwrap();
        let inf = w.add_channel(sc, "/i", "cdr", &meta).unwrap();
        let other = w.add_channel(so, "/chatter", "cdr", &meta).unwrap();
        let ms = 1_000_000u64;
        let mut seq = 0;
        let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, data: Vec<u8>| {
            let h = mcap::records::MessageHeader { channel_id: ch, sequence: seq, log_time: t, publish_time: t };
            seq += 1;
            w.write_to_known_channel(&h, &data).unwrap();
        };
        for i in 0..4u64 {
            let t = 1_000 * ms + i * 100 * ms;
            put(&mut w, inf, t, info(t, if i == 0 { 40.0 } else { 50.0 }, 8, 6));
            put(&mut w, rgb, t, image(t, "bgr8", 8, 6, 3, |x, y| vec![i as u8, y as u8, x as u8]));
            if i != 2 {
                let td = if i == 3 { t + 5 * ms } else { t };
                put(
                    &mut w,
                    depth,
                    td,
                    image(td, "16UC1", 8, 6, 2, |x, _| {
                        (if x == 0 { 0u16 } else { 1000 + x as u16 }).to_le_bytes().to_vec()
                    }),
                );
            }
            put(&mut w, other, t, vec![0, 1, 0, 0, 1, 0, 0, 0, 0]);
        }
        w.finish().unwrap();
    }

    #[test]
    fn own_bag_reads_back_in_every_compression() {
        let dir = std::env::temp_dir().join(format!("citrus_ros2_unit_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let topics = BagTopics { rgb: "/c".into(), depth: "/d".into(), info: "/i".into() };
        for (name, c) in
            [("zstd", Some(mcap::Compression::Zstd)), ("lz4", Some(mcap::Compression::Lz4)), ("none", None)]
        {
            let path = dir.join(format!("{name}.mcap"));
            write_bag(&path, c);
            let plan = scan(&path, &topics, 20_000_000).unwrap();
            assert_eq!(plan.pairs.len(), 3, "{name}");
            assert_eq!((plan.stats.unpaired_colour, plan.stats.unpaired_depth), (1, 0));
            assert_eq!(plan.pairs[2].depth_offset_ns, 5_000_000);
            assert_eq!(plan.pairs[0].stem(), "1000000000");
            let mut got = Vec::new();
            plan.read_frames(&[true, false, true], |i, f| {
                got.push((i, f.unwrap()));
                Ok(())
            })
            .unwrap();
            assert_eq!(got.len(), 2);
            let (i, f) = &got[1];
            assert_eq!((*i, f.stamp_ns, f.frame_id.as_str()), (2, 1_300_000_000, "cam_optical"));
            assert_eq!(f.rgb.get_pixel(5, 4).0, [5, 4, 3], "bgr8 order");
            assert!(f.depth_mm[0].is_nan() && f.depth_mm[1] == 1001.0);
            assert_eq!((got[0].1.camera.fx_px, f.camera.fx_px), (40.0, 50.0), "latest CameraInfo");
            let e = scan(&path, &BagTopics { rgb: "/nope".into(), ..topics.clone() }, 1).unwrap_err().to_string();
            assert!(
                e.contains("/nope not in the bag") && e.contains("/chatter (std_msgs/msg/String, 4 messages)"),
                "{e}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_rosbag2_folder_gives_its_only_mcap() {
        let dir = std::env::temp_dir().join(format!("citrus_ros2_folder_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(resolve_bag(&dir).unwrap_err().to_string().contains("no .mcap file"));
        std::fs::write(dir.join("metadata.yaml"), "rosbag2_bagfile_information: {}\n").unwrap();
        std::fs::write(dir.join("rec_0.mcap"), b"").unwrap();
        assert_eq!(resolve_bag(&dir).unwrap(), dir.join("rec_0.mcap"));
        std::fs::write(dir.join("rec_1.mcap"), b"").unwrap();
        assert!(resolve_bag(&dir).unwrap_err().to_string().contains("2 .mcap files"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn latest_camera_info_wins() {
        let cam = |fx| CameraIntrinsics { fx_px: fx, ..crate::camera::ZED2_FHD };
        let infos = vec![(10, Ok(cam(100.0))), (20, Ok(cam(200.0))), (30, Err("bad".into()))];
        assert_eq!(camera_at(&infos, 5, "/i").unwrap().fx_px, 100.0);
        assert_eq!(camera_at(&infos, 25, "/i").unwrap().fx_px, 200.0);
        assert!(camera_at(&infos, 30, "/i").unwrap_err().contains("stamped 30 ns: bad"));
        assert!(camera_at(&[], 30, "/i").unwrap_err().contains("no CameraInfo on /i"));
    }
}
