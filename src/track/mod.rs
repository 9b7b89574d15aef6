//! Tracking and counting: one fruit, one identity, across the frames of a drive-by.
//!
//! [`Tracker::update`] takes each frame's result in turn and gives every fruit of it a track.
//! The method (docs/tracking.md):
//! - a constant-velocity Kalman filter on each track's box predicts it one frame ahead;
//! - the frame-to-frame motion of the whole scene is estimated from the predicted tracks and the new
//!   boxes (a vote over offsets turned into mm at each track's depth: no odometry needed) and applied
//!   to every track, lost ones included; a lost track coasts with the scene's motion (its own
//!   velocity came from the views a leaf was cutting);
//! - association in two stages, as ByteTrack's: confident boxes against every track, then the
//!   low-score boxes against the tracks still unmatched (ByteTrack: only those seen in the previous
//!   frame; here lost ones too, as a fruit coming out from behind a leaf scores low at first); both
//!   by optimal assignment (`pathfinding`'s Kuhn-Munkres) on the boxes' IoU, gated by IoU, by the
//!   fruit's depth and by its 3D position; then the confident boxes left against the tracks left by
//!   the distance of their centres (a fruit coming out from behind a leaf changes its box's shape);
//! - a confident box left over starts a track unless it is a piece of a fruit seen in the frame
//!   (mostly inside its box, or spanning with it no more than that fruit: a leaf cut it in two);
//! - a track unseen for more than [`TrackOptions::max_age`] frames ends (a fruit hidden by a leaf for
//!   fewer keeps its identity); one seen in [`TrackOptions::min_hits`] frames is counted and gets
//!   its `track_id` (1, 2, ... in the order they are counted);
//! - a counted fruit's size is the median of its views' d_x, d_y, d_z (views whose box touches the
//!   frame's border, cut by it, left out when there are others), with the median absolute deviation
//!   as its spread; its position is the one of its best view, the one nearest the image centre.
//!
//! Everything is deterministic: the same frames give the same ids.
//!
//! ```
//! use citrus_loc::camera::CameraIntrinsics;
//! use citrus_loc::rect::PixelBox;
//! use citrus_loc::track::{Observation, TrackOptions, Tracker};
//! let cam = CameraIntrinsics { fx_px: 500.0, fy_px: 500.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
//! let mut tracker = Tracker::new(TrackOptions::default()).unwrap();
//! for k in 0..5 {
//!     // One fruit 600 mm away, moving 20 px a frame to the left.
//!     let bbox = PixelBox { x: 400.0 - 20.0 * k as f32, y: 200.0, w: 60.0, h: 60.0 };
//!     let fruit = Observation { bbox, score: 0.9, centre_mm: None, depth_mm: Some(600.0), size_mm: [Some(72.0); 3] };
//!     let ids = tracker.update_observations(&cam, &[fruit]);
//!     // Counted from its third view (min_hits = 3).
//!     assert_eq!(ids[0].track_id, if k >= 2 { Some(1) } else { None });
//! }
//! let counted = tracker.counted();
//! assert_eq!(counted.len(), 1);
//! assert_eq!(counted[0].frames, 5);
//! assert_eq!(counted[0].dx_mm.unwrap().median_mm, 72.0);
//! ```

mod assign;
mod json;
mod kalman;
pub mod metrics;
mod motion;
#[cfg(test)]
mod tests;

use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use crate::pipeline::FrameRecord;
use crate::rect::PixelBox;
use crate::stats::median;
pub use json::FrameObservations;
use kalman::BoxFilter;
use motion::{MotionProbe, estimate_shift};
use serde::Serialize;

/// Options of the tracker. Lengths in px are frame pixels; in mm, camera-frame millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackOptions {
    /// Frames a track survives unseen (a fruit hidden by a leaf for at most this many frames keeps
    /// its identity). Default 10.
    pub max_age: u32,
    /// Views a track needs to be counted (and get a `track_id`). Default 3.
    pub min_hits: u32,
    /// Detector score from which a box is confident: first stage, and may start a track. Default 0.5.
    pub high_score: f32,
    /// Least score of a box used at all (second stage below `high_score`). Default 0.1.
    pub low_score: f32,
    /// Least IoU of a predicted track box and a confident box to pair them. Default 0.2.
    pub min_iou: f64,
    /// Least IoU in the second stage (low-score boxes). Default 0.4.
    pub min_iou_low: f64,
    /// Third stage: largest distance between the centres of a track left unmatched and a confident
    /// box, as a share of the fruit's extent (the larger side of its largest view so far). A fruit
    /// coming out from behind a leaf shows first on the side opposite to the one it was last seen
    /// on, about one extent away. Default 1.25.
    pub reid_radius: f64,
    /// Largest depth difference of a track and a box, mm, plus `depth_gate_share` of the depth.
    /// Default 60 mm.
    pub depth_gate_mm: f64,
    /// Share of the track's depth added to `depth_gate_mm` (0..1). Default 0.1.
    pub depth_gate_share: f64,
    /// Largest distance between a track's predicted 3D centre and a box's, mm. Default 80 mm.
    pub gate_3d_mm: f64,
    /// Largest image motion searched for between frames, as a share of the frame width. Default 0.15.
    pub motion_search: f64,
    /// How close two tracks' offsets must be, mm at their depth, to agree on the motion. Default 8 mm.
    pub motion_tolerance_mm: f64,
    /// Boxes closer than this to the frame's border are cut by it: their sizes are left out of a
    /// track's medians when it has other views, px. Default 3 px.
    pub border_px: f64,
    /// A confident box left unmatched starts no track when at least this share of its area lies
    /// inside the box of a fruit seen in the same frame at its depth (within the depth gate): it is
    /// a piece of that fruit, split off by a leaf. Larger boxes are taken first (0..1; 1 spares all
    /// but the boxes wholly inside another). Default 0.5.
    pub fragment_share: f64,
    /// A confident box left unmatched starts no track when, together with the box matched to a
    /// track at its depth, it spans at most this multiple of that fruit's whole extent (the larger
    /// side of its largest view so far): a leaf across the fruit cut it in two, and
    /// the track takes the larger piece. Default 1.3.
    pub piece_extent: f64,
}

impl Default for TrackOptions {
    fn default() -> Self {
        TrackOptions {
            max_age: 10,
            min_hits: 3,
            high_score: 0.5,
            low_score: 0.1,
            min_iou: 0.2,
            min_iou_low: 0.4,
            reid_radius: 1.25,
            depth_gate_mm: 60.0,
            depth_gate_share: 0.1,
            gate_3d_mm: 80.0,
            motion_search: 0.15,
            motion_tolerance_mm: 8.0,
            border_px: 3.0,
            fragment_share: 0.5,
            piece_extent: 1.3,
        }
    }
}

impl TrackOptions {
    /// Checks every option; the error names the option and what was expected.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::invalid(format!("tracker: {m}")));
        if self.min_hits == 0 {
            return bad("min_hits must be at least 1".into());
        }
        let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        if !(unit(self.high_score as f64) && unit(self.low_score as f64) && self.low_score <= self.high_score) {
            return bad(format!(
                "low_score {} and high_score {} must lie in 0..1 with low_score <= high_score",
                self.low_score, self.high_score
            ));
        }
        for (name, v) in [
            ("min_iou", self.min_iou),
            ("min_iou_low", self.min_iou_low),
            ("depth_gate_share", self.depth_gate_share),
            ("fragment_share", self.fragment_share),
        ] {
            if !unit(v) {
                return bad(format!("{name} {v} must lie in 0..1"));
            }
        }
        for (name, v) in [
            ("depth_gate_mm", self.depth_gate_mm),
            ("gate_3d_mm", self.gate_3d_mm),
            ("motion_search", self.motion_search),
            ("motion_tolerance_mm", self.motion_tolerance_mm),
            ("reid_radius", self.reid_radius),
            ("border_px", self.border_px),
            ("piece_extent", self.piece_extent),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} {v} must be a finite number >= 0"));
            }
        }
        Ok(())
    }
}

/// One fruit of a frame as the tracker sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The detector's box, px.
    pub bbox: PixelBox,
    /// Detector score (0..1).
    pub score: f32,
    /// The fruit's centre in the camera frame, mm (None when not located).
    pub centre_mm: Option<[f64; 3]>,
    /// The fruit's depth Z, mm (the centre's Z, or the median of its depth; None without depth).
    pub depth_mm: Option<f64>,
    /// d_x, d_y, d_z, mm.
    pub size_mm: [Option<f64>; 3],
}

impl Observation {
    /// The observation of a fruit of the chain's frame JSON.
    pub fn from_record(f: &crate::pipeline::FruitRecord) -> Self {
        let l = &f.location;
        Observation {
            bbox: f.bbox,
            score: f.score,
            centre_mm: l.centre_mm,
            depth_mm: l.centre_mm.map(|c| c[2]).or(f.restore.median_mm),
            size_mm: [l.dx_mm, l.dy_mm, l.dz_mm],
        }
    }
}

/// A fruit of the last frame given to [`Tracker::update`], with its track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TrackedFruit {
    /// Index of the fruit in the frame's list.
    pub index: usize,
    /// The counted fruit's id (1, 2, ...); None while its track is not counted yet, or for a box
    /// below [`TrackOptions::low_score`] or left unmatched.
    pub track_id: Option<u64>,
    /// The track's serial number (every track has one, counted or not; 0, 1, ... in order of birth).
    pub track: Option<u64>,
}

/// A robust size: the median over a track's views and the median absolute deviation, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median, mm.
    pub median_mm: f64,
    /// Median absolute deviation from the median, mm.
    pub mad_mm: f64,
    /// Views that gave a value.
    pub n: usize,
}

/// One view of a track: the frame (0-based, in the order given to the tracker) and the fruit's index in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct View {
    /// Frame number, 0-based in update order.
    pub frame: usize,
    /// Index of the fruit in that frame.
    pub fruit: usize,
}

/// A counted fruit, over all its views.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackSummary {
    /// Its id (1, 2, ... in the order of counting).
    pub track_id: u64,
    /// First and last frame it was seen in (0-based).
    pub first_frame: usize,
    /// Last frame it was seen in.
    pub last_frame: usize,
    /// Frames it was seen in.
    pub frames: usize,
    /// d_x over its views, mm.
    pub dx_mm: Option<Spread>,
    /// d_y over its views, mm.
    pub dy_mm: Option<Spread>,
    /// d_z over its views, mm.
    pub dz_mm: Option<Spread>,
    /// The view nearest the image centre.
    pub best: View,
    /// That view's box, px.
    pub best_bbox: PixelBox,
    /// That view's fruit centre, mm, in that view's camera frame (no common frame without odometry).
    pub best_centre_mm: Option<[f64; 3]>,
    /// Every view, in frame order.
    pub views: Vec<View>,
}

/// What a track keeps of one view.
#[derive(Debug, Clone, Copy)]
struct ViewRecord {
    view: View,
    obs: Observation,
    /// Distance of the box centre to the image centre, as a share of the half-diagonal.
    off_centre: f64,
    /// The box touches the frame's border.
    cut: bool,
}

#[derive(Debug, Clone)]
struct Track {
    serial: u64,
    id: Option<u64>,
    filter: BoxFilter,
    hits: u32,
    /// Frames since the last match (0: matched in the current frame).
    missed: u32,
    /// Depth, mm (running mean of its views).
    depth_mm: Option<f64>,
    /// The larger side of its largest view, px: the fruit's extent when a leaf hides part of it (a
    /// leaf or the border only shrink a box).
    full_px: f64,
    views: Vec<ViewRecord>,
}

impl Track {
    fn bbox(&self) -> [f64; 4] {
        let [cx, cy, w, h] = self.filter.state();
        [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]
    }
}

/// The tracker: feed it frame after frame ([`Tracker::update`]); [`Tracker::counted`] lists the
/// counted fruit.
#[derive(Debug, Clone)]
pub struct Tracker {
    options: TrackOptions,
    tracks: Vec<Track>,
    /// Counted tracks that ended.
    ended: Vec<Track>,
    frame: usize,
    next_serial: u64,
    next_id: u64,
    /// The scene's image motion of the last frame, mm at unit px_per_mm (see `motion`).
    camera_velocity_mm: [f64; 2],
}

fn centre_of(b: &PixelBox) -> [f64; 4] {
    let [x0, y0, x1, y1] = b.edges();
    [(x0 + x1) / 2.0, (y0 + y1) / 2.0, x1 - x0, y1 - y0]
}

fn spread(mut v: Vec<f64>) -> Option<Spread> {
    let n = v.len();
    let m = median(&mut v)?;
    let mut dev: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
    Some(Spread { median_mm: m, mad_mm: median(&mut dev).unwrap_or(0.0), n })
}

impl Tracker {
    /// A tracker with `options` (checked: an invalid option is an error naming it).
    pub fn new(options: TrackOptions) -> Result<Self> {
        options.validate()?;
        Ok(Tracker {
            options,
            tracks: Vec::new(),
            ended: Vec::new(),
            frame: 0,
            next_serial: 0,
            next_id: 1,
            camera_velocity_mm: [0.0; 2],
        })
    }

    /// The options.
    pub fn options(&self) -> &TrackOptions {
        &self.options
    }

    /// Frames given so far.
    pub fn frames(&self) -> usize {
        self.frame
    }

    /// Tracks the fruit of the chain's result for the next frame; one entry per fruit, in order.
    pub fn update(&mut self, record: &FrameRecord) -> Vec<TrackedFruit> {
        let obs: Vec<Observation> = record.fruits.iter().map(Observation::from_record).collect();
        self.update_observations(&record.camera, &obs)
    }

    /// Tracks `fruits`, the fruit of the next frame taken by `camera`; one entry per fruit, in order.
    pub fn update_observations(&mut self, camera: &CameraIntrinsics, fruits: &[Observation]) -> Vec<TrackedFruit> {
        let frame = self.frame;
        self.frame += 1;
        let usable: Vec<usize> = (0..fruits.len())
            .filter(|&i| fruits[i].bbox.is_valid() && fruits[i].score >= self.options.low_score)
            .collect();
        let v = self.camera_velocity_mm;
        // Only needed for lost tracks without a depth; computed once, when there are lost tracks.
        let scale = if self.tracks.iter().any(|t| t.missed > 0) { self.default_px_per_mm(camera) } else { 1.0 };
        for t in &mut self.tracks {
            if t.missed > 0 {
                // Unseen, it moves with the scene: its own velocity came from views a leaf cut.
                let s = px_per_mm(camera, t.depth_mm).unwrap_or(scale);
                t.filter.coast([v[0] * s, v[1] * s]);
            }
            t.filter.predict();
        }
        self.compensate_motion(camera, fruits, &usable);
        let (high, low): (Vec<usize>, Vec<usize>) =
            usable.iter().copied().partition(|&i| fruits[i].score >= self.options.high_score);
        let all: Vec<usize> = (0..self.tracks.len()).collect();
        let mut matches = self.assign(camera, fruits, &all, &high, self.options.min_iou);
        let matched_t: Vec<bool> = mark(self.tracks.len(), matches.iter().map(|m| m.0));
        // Second stage: low-score boxes, for the tracks left unmatched (lost ones too: a fruit
        // coming out from behind a leaf scores low at first).
        let rest: Vec<usize> = all.iter().copied().filter(|&t| !matched_t[t]).collect();
        matches.extend(self.assign(camera, fruits, &rest, &low, self.options.min_iou_low));
        // Third stage: a fruit coming out from behind a leaf has a box of another shape than the
        // one predicted: the remaining confident boxes by centre distance to the remaining tracks.
        let (mt, md) =
            (mark(self.tracks.len(), matches.iter().map(|m| m.0)), mark(fruits.len(), matches.iter().map(|m| m.1)));
        let rest_t: Vec<usize> = all.iter().copied().filter(|&t| !mt[t]).collect();
        let rest_d: Vec<usize> = high.iter().copied().filter(|&d| !md[d]).collect();
        matches.extend(self.assign_by_distance(camera, fruits, &rest_t, &rest_d));
        let mut out: Vec<TrackedFruit> =
            (0..fruits.len()).map(|index| TrackedFruit { index, track_id: None, track: None }).collect();
        let matched_t = mark(self.tracks.len(), matches.iter().map(|m| m.0));
        let born = self.births(fruits, &high, &mut matches);
        for &(ti, di) in &matches {
            self.record_view(ti, frame, di, camera, &fruits[di]);
            out[di].track = Some(self.tracks[ti].serial);
            out[di].track_id = self.tracks[ti].id;
        }
        for (ti, t) in self.tracks.iter_mut().enumerate() {
            if !matched_t[ti] {
                t.missed += 1;
            }
        }
        self.update_camera_velocity(camera);
        for di in born {
            let serial = self.start_track(frame, di, camera, &fruits[di]);
            out[di].track = Some(serial);
            out[di].track_id = self.tracks.last().and_then(|t| t.id);
        }
        self.retire(camera);
        out
    }

    /// The confident boxes left unmatched that start tracks, largest first. A box is a piece of a
    /// fruit already seen in the frame, and starts none, when most of it lies inside that fruit's
    /// box or its track's predicted box ([`TrackOptions::fragment_share`]), or when together with
    /// a matched track's box it spans no more than that fruit's whole extent
    /// ([`TrackOptions::piece_extent`]): a leaf across the fruit cut it in two. The track then takes
    /// the larger of the two pieces.
    fn births(&self, fruits: &[Observation], high: &[usize], matches: &mut [(usize, usize)]) -> Vec<usize> {
        let matched_d = mark(fruits.len(), matches.iter().map(|m| m.1));
        // The predicted boxes of the tracks matched now, before their views move them.
        let predicted: Vec<([f64; 4], Option<f64>)> =
            matches.iter().map(|&(ti, _)| (self.tracks[ti].bbox(), self.tracks[ti].depth_mm)).collect();
        let mut seen: Vec<usize> = matches.iter().map(|m| m.1).collect();
        let mut cands: Vec<usize> = high.iter().copied().filter(|&d| !matched_d[d]).collect();
        cands.sort_by(|&a, &b| fruits[b].bbox.area().total_cmp(&fruits[a].bbox.area()).then(a.cmp(&b)));
        let mut born = Vec::new();
        for di in cands {
            if let Some(k) =
                matches.iter().position(|&(ti, dj)| self.is_piece(&self.tracks[ti], &fruits[di], &fruits[dj]))
            {
                if fruits[di].bbox.area() > fruits[matches[k].1].bbox.area() {
                    matches[k].1 = di;
                }
                continue;
            }
            let inside_seen =
                seen.iter().any(|&dj| self.is_fragment(&fruits[di], fruits[dj].bbox.edges(), fruits[dj].depth_mm));
            if inside_seen || predicted.iter().any(|&(b, z)| self.is_fragment(&fruits[di], b, z)) {
                continue;
            }
            seen.push(di);
            born.push(di);
        }
        born
    }

    /// Whether `o` and `m`, the box matched to `t`, are two pieces of `t`'s fruit: at its depth, and
    /// together no larger than [`TrackOptions::piece_extent`] times its whole extent.
    fn is_piece(&self, t: &Track, o: &Observation, m: &Observation) -> bool {
        let ([ax0, ay0, ax1, ay1], [bx0, by0, bx1, by1]) = (o.bbox.edges(), m.bbox.edges());
        let span = (ax1.max(bx1) - ax0.min(bx0)).max(ay1.max(by1) - ay0.min(by0));
        span <= self.options.piece_extent * t.full_px && self.depth_agrees(o.depth_mm, t.depth_mm.or(m.depth_mm))
    }

    /// Whether two depths lie within the depth gate of each other (true when either is unknown).
    fn depth_agrees(&self, a: Option<f64>, b: Option<f64>) -> bool {
        match (a, b) {
            (Some(a), Some(b)) if a.is_finite() && b.is_finite() => {
                (a - b).abs() <= self.options.depth_gate_mm + self.options.depth_gate_share * b
            }
            _ => true,
        }
    }

    /// Whether `o` is a piece of a fruit whose box has edges `of` and whose depth is `of_depth` (see
    /// [`TrackOptions::fragment_share`]): most of its box inside, at a depth within the depth gate
    /// (or either without depth).
    fn is_fragment(&self, o: &Observation, of: [f64; 4], of_depth: Option<f64>) -> bool {
        let ([ax0, ay0, ax1, ay1], [bx0, by0, bx1, by1]) = (o.bbox.edges(), of);
        let inter = (ax1.min(bx1) - ax0.max(bx0)).max(0.0) * (ay1.min(by1) - ay0.max(by0)).max(0.0);
        let area = o.bbox.area() as f64;
        area > 0.0
            && inter > 0.0
            && inter >= self.options.fragment_share * area
            && self.depth_agrees(o.depth_mm, of_depth)
    }

    /// Every counted fruit so far (ended and live tracks), in id order.
    pub fn counted(&self) -> Vec<TrackSummary> {
        let mut v: Vec<TrackSummary> =
            self.ended.iter().chain(&self.tracks).filter(|t| t.id.is_some()).map(|t| self.summary(t)).collect();
        v.sort_by_key(|s| s.track_id);
        v
    }

    /// The motion of the scene since the last frame, applied to every track.
    fn compensate_motion(&mut self, camera: &CameraIntrinsics, fruits: &[Observation], usable: &[usize]) {
        if self.tracks.is_empty() || usable.is_empty() {
            return;
        }
        let default_scale = self.default_px_per_mm(camera);
        let probes: Vec<MotionProbe> = self
            .tracks
            .iter()
            .map(|t| {
                let [cx, cy, _, _] = t.filter.state();
                MotionProbe { centre: [cx, cy], px_per_mm: px_per_mm(camera, t.depth_mm).unwrap_or(default_scale) }
            })
            .collect();
        let dets: Vec<[f64; 2]> = usable
            .iter()
            .map(|&i| {
                let c = centre_of(&fruits[i].bbox);
                [c[0], c[1]]
            })
            .collect();
        let search = self.options.motion_search * camera.width as f64;
        let Some(shift) = estimate_shift(&probes, &dets, search, self.options.motion_tolerance_mm) else {
            return;
        };
        for (t, p) in self.tracks.iter_mut().zip(&probes) {
            t.filter.shift([shift[0] * p.px_per_mm, shift[1] * p.px_per_mm]);
        }
    }

    /// px per mm for tracks of unknown depth: the median of the others', else 1.
    fn default_px_per_mm(&self, camera: &CameraIntrinsics) -> f64 {
        let mut v: Vec<f64> = self.tracks.iter().filter_map(|t| px_per_mm(camera, t.depth_mm)).collect();
        median(&mut v).unwrap_or(1.0)
    }

    /// The scene's motion, mm a frame at each track's depth: the median over tracks matched now.
    fn update_camera_velocity(&mut self, camera: &CameraIntrinsics) {
        let scale = self.default_px_per_mm(camera);
        let (mut vx, mut vy): (Vec<f64>, Vec<f64>) = self
            .tracks
            .iter()
            .filter(|t| t.missed == 0 && t.hits >= 2)
            .map(|t| {
                let v = t.filter.velocity();
                let s = px_per_mm(camera, t.depth_mm).unwrap_or(scale);
                (v[0] / s, v[1] / s)
            })
            .unzip();
        if let (Some(x), Some(y)) = (median(&mut vx), median(&mut vy)) {
            self.camera_velocity_mm = [x, y];
        }
    }

    /// Pairs `tracks` with `dets` by optimal assignment on IoU, within the gates.
    fn assign(
        &self,
        camera: &CameraIntrinsics,
        fruits: &[Observation],
        tracks: &[usize],
        dets: &[usize],
        min_iou: f64,
    ) -> Vec<(usize, usize)> {
        if tracks.is_empty() || dets.is_empty() {
            return Vec::new();
        }
        // Weights in millionths of IoU, for the pairs within every gate.
        let mut edges = Vec::new();
        for (a, &ti) in tracks.iter().enumerate() {
            let tb = self.tracks[ti].bbox();
            for (b, &di) in dets.iter().enumerate() {
                let iou = crate::rect::iou(tb, fruits[di].bbox.edges());
                if iou >= min_iou && iou > 0.0 && self.gates_pass(camera, &self.tracks[ti], &fruits[di]) {
                    edges.push((a, b, (iou * 1e6).round().max(1.0) as i64));
                }
            }
        }
        assign::assign(tracks.len(), dets.len(), &edges).into_iter().map(|(a, b)| (tracks[a], dets[b])).collect()
    }

    /// Pairs `tracks` with `dets` whose centres lie within `reid_radius` of the track's size, by
    /// optimal assignment on closeness, within the depth and 3D gates.
    fn assign_by_distance(
        &self,
        camera: &CameraIntrinsics,
        fruits: &[Observation],
        tracks: &[usize],
        dets: &[usize],
    ) -> Vec<(usize, usize)> {
        let mut edges = Vec::new();
        for (a, &ti) in tracks.iter().enumerate() {
            let t = &self.tracks[ti];
            let [cx, cy, w, h] = t.filter.state();
            let r = self.options.reid_radius * w.max(h).max(t.full_px);
            for (b, &di) in dets.iter().enumerate() {
                let c = centre_of(&fruits[di].bbox);
                let d = ((c[0] - cx).powi(2) + (c[1] - cy).powi(2)).sqrt();
                if d <= r && self.gates_pass(camera, &self.tracks[ti], &fruits[di]) {
                    edges.push((a, b, ((1.0 - d / r) * 1e6).round().max(1.0) as i64));
                }
            }
        }
        assign::assign(tracks.len(), dets.len(), &edges).into_iter().map(|(a, b)| (tracks[a], dets[b])).collect()
    }

    /// The depth and 3D gates of a track and a box (a gate without the values it needs passes).
    fn gates_pass(&self, camera: &CameraIntrinsics, t: &Track, o: &Observation) -> bool {
        let Some(tz) = t.depth_mm else { return true };
        if o.depth_mm.is_some_and(|z| (z - tz).abs() > self.options.depth_gate_mm + self.options.depth_gate_share * tz)
        {
            return false;
        }
        if let Some(c) = o.centre_mm {
            let [cx, cy, _, _] = t.filter.state();
            let p = camera.back_project(cx, cy, tz);
            let d = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
            if d > self.options.gate_3d_mm + self.options.depth_gate_share * tz {
                return false;
            }
        }
        true
    }

    fn view_record(&self, frame: usize, fruit: usize, camera: &CameraIntrinsics, o: &Observation) -> ViewRecord {
        let [cx, cy, _, _] = centre_of(&o.bbox);
        let (hw, hh) = (camera.width as f64 / 2.0, camera.height as f64 / 2.0);
        let off_centre = ((cx - hw).powi(2) + (cy - hh).powi(2)).sqrt() / (hw * hw + hh * hh).sqrt();
        let [x0, y0, x1, y1] = o.bbox.edges();
        let m = self.options.border_px;
        let cut = x0 < m || y0 < m || x1 > camera.width as f64 - m || y1 > camera.height as f64 - m;
        ViewRecord { view: View { frame, fruit }, obs: *o, off_centre, cut }
    }

    fn record_view(&mut self, ti: usize, frame: usize, fruit: usize, camera: &CameraIntrinsics, o: &Observation) {
        let rec = self.view_record(frame, fruit, camera, o);
        let min_hits = self.options.min_hits;
        let t = &mut self.tracks[ti];
        t.filter.update(centre_of(&o.bbox));
        t.hits += 1;
        t.missed = 0;
        if let Some(z) = o.depth_mm.filter(|z| z.is_finite() && *z > 0.0) {
            t.depth_mm = Some(t.depth_mm.map_or(z, |d| 0.5 * (d + z)));
        }
        t.full_px = t.full_px.max(o.bbox.w.max(o.bbox.h) as f64);
        t.views.push(rec);
        if t.id.is_none() && t.hits >= min_hits {
            t.id = Some(self.next_id);
            self.next_id += 1;
        }
    }

    fn start_track(&mut self, frame: usize, fruit: usize, camera: &CameraIntrinsics, o: &Observation) -> u64 {
        let depth = o.depth_mm.filter(|z| z.is_finite() && *z > 0.0);
        let scale = px_per_mm(camera, depth).unwrap_or_else(|| self.default_px_per_mm(camera));
        let v = self.camera_velocity_mm;
        let filter = BoxFilter::new(centre_of(&o.bbox), [v[0] * scale, v[1] * scale]);
        let serial = self.next_serial;
        self.next_serial += 1;
        self.tracks.push(Track {
            serial,
            id: None,
            filter,
            hits: 0,
            missed: 0,
            depth_mm: None,
            full_px: 0.0,
            views: Vec::new(),
        });
        let ti = self.tracks.len() - 1;
        self.record_view(ti, frame, fruit, camera, o);
        serial
    }

    /// Ends tracks unseen for more than `max_age` frames or predicted wholly outside the frame;
    /// counted ones are kept for [`Tracker::counted`].
    fn retire(&mut self, camera: &CameraIntrinsics) {
        let (w, h) = (camera.width as f64, camera.height as f64);
        let max_age = self.options.max_age;
        let mut keep = Vec::with_capacity(self.tracks.len());
        for t in std::mem::take(&mut self.tracks) {
            let [x0, y0, x1, y1] = t.bbox();
            let outside = x1 <= 0.0 || y1 <= 0.0 || x0 >= w || y0 >= h;
            if t.missed > max_age || (t.missed > 0 && outside) {
                if t.id.is_some() {
                    self.ended.push(t);
                }
            } else {
                keep.push(t);
            }
        }
        self.tracks = keep;
    }

    fn summary(&self, t: &Track) -> TrackSummary {
        let whole: Vec<&ViewRecord> = t.views.iter().filter(|v| !v.cut).collect();
        let sized: Vec<&ViewRecord> = if whole.is_empty() { t.views.iter().collect() } else { whole };
        let size = |k: usize| spread(sized.iter().filter_map(|v| v.obs.size_mm[k]).filter(|x| x.is_finite()).collect());
        let best = sized.iter().min_by(|a, b| a.off_centre.total_cmp(&b.off_centre)).copied().unwrap_or(&t.views[0]);
        TrackSummary {
            track_id: t.id.unwrap_or(0),
            first_frame: t.views.first().map_or(0, |v| v.view.frame),
            last_frame: t.views.last().map_or(0, |v| v.view.frame),
            frames: t.views.len(),
            dx_mm: size(0),
            dy_mm: size(1),
            dz_mm: size(2),
            best: best.view,
            best_bbox: best.obs.bbox,
            best_centre_mm: best.obs.centre_mm,
            views: t.views.iter().map(|v| v.view).collect(),
        }
    }
}

fn px_per_mm(camera: &CameraIntrinsics, depth_mm: Option<f64>) -> Option<f64> {
    depth_mm.filter(|z| z.is_finite() && *z > 0.0).map(|z| camera.fx_px / z)
}

fn mark(n: usize, idx: impl Iterator<Item = usize>) -> Vec<bool> {
    let mut v = vec![false; n];
    for i in idx {
        v[i] = true;
    }
    v
}
