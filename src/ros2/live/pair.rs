//! Pairing live colour and depth messages by header stamp, and the CameraInfo of a frame.
//!
//! Messages wait in small queues until their partner comes: a colour message takes the depth message
//! nearest in stamp within the tolerance (and the reverse), both leave, and anything older than
//! them is dropped as unpaired, since a live stream does not go back in time. The queues hold at most
//! [`QUEUE`] messages each, so that a topic without partner holds only a few images.

use crate::camera::CameraIntrinsics;
use crate::ros2::msgs::CameraInfo;
use std::collections::VecDeque;
use std::time::Instant;

/// Most messages waiting for a partner on each of the colour and depth topics.
pub const QUEUE: usize = 4;
/// CameraInfo messages kept (a driver sends one per frame; a frame takes the latest at or before it).
pub const INFOS: usize = 64;

/// A received message waiting for its partner.
#[derive(Debug, Clone)]
pub struct Held {
    /// Header stamp, ns.
    pub stamp_ns: u64,
    /// Header frame_id.
    pub frame_id: String,
    /// The whole CDR message.
    pub msg: Vec<u8>,
    /// When it was taken from DDS.
    pub arrived: Instant,
}

/// A colour and a depth message within the tolerance, and the camera at the colour stamp.
#[derive(Debug, Clone)]
pub struct Pair {
    /// The colour message.
    pub colour: Held,
    /// The depth message.
    pub depth: Held,
    /// The camera of the latest CameraInfo at or before the colour stamp, or why there is none.
    pub camera: Result<CameraIntrinsics, String>,
}

impl Pair {
    /// When the later of the two messages arrived: the frame is complete from then on.
    pub fn complete(&self) -> Instant {
        self.colour.arrived.max(self.depth.arrived)
    }
}

/// The pairing state of a node.
#[derive(Debug)]
pub struct Pairer {
    tol_ns: u64,
    colour: VecDeque<Held>,
    depth: VecDeque<Held>,
    infos: VecDeque<(u64, Result<CameraIntrinsics, String>)>,
    info_topic: String,
    /// Colour messages dropped without a depth partner.
    pub unpaired_colour: u64,
    /// Depth messages dropped without a colour partner.
    pub unpaired_depth: u64,
}

/// The index of the message in `q` nearest to `stamp` within `tol`.
fn nearest(q: &VecDeque<Held>, stamp: u64, tol: u64) -> Option<usize> {
    q.iter()
        .enumerate()
        .filter(|(_, h)| h.stamp_ns.abs_diff(stamp) <= tol)
        .min_by_key(|(_, h)| h.stamp_ns.abs_diff(stamp))
        .map(|(i, _)| i)
}

impl Pairer {
    /// Pairs within `tol_ns`; `info_topic` names the CameraInfo topic in errors.
    pub fn new(tol_ns: u64, info_topic: &str) -> Self {
        Pairer {
            tol_ns,
            colour: VecDeque::new(),
            depth: VecDeque::new(),
            infos: VecDeque::new(),
            info_topic: info_topic.to_string(),
            unpaired_colour: 0,
            unpaired_depth: 0,
        }
    }

    /// Takes a CameraInfo message: its camera, or why it cannot be used (kept as such, so that the
    /// frames it covers are skipped rather than given an older camera). Returns the error, if any.
    pub fn push_info(&mut self, msg: &[u8]) -> Result<(), String> {
        let info = CameraInfo::decode(msg).map_err(|e| e.to_string())?;
        let stamp = info.header.stamp_ns;
        let cam = info.intrinsics();
        let err = cam.as_ref().err().cloned();
        let at = self.infos.partition_point(|i| i.0 <= stamp);
        if at > 0 && self.infos[at - 1].0 == stamp {
            self.infos[at - 1].1 = cam;
        } else {
            self.infos.insert(at, (stamp, cam));
        }
        while self.infos.len() > INFOS {
            self.infos.pop_front();
        }
        err.map_or(Ok(()), Err)
    }

    /// The camera of the latest CameraInfo at or before `stamp_ns` (the first one when all are later:
    /// a driver may send it just after the first image), as the bag reader takes it.
    pub fn camera_at(&self, stamp_ns: u64) -> Result<CameraIntrinsics, String> {
        let i = self.infos.partition_point(|i| i.0 <= stamp_ns);
        let (s, cam) = match i {
            0 => self.infos.front().ok_or_else(|| format!("no CameraInfo on {} yet", self.info_topic))?,
            i => &self.infos[i - 1],
        };
        cam.clone().map_err(|e| format!("CameraInfo on {} stamped {s} ns: {e}", self.info_topic))
    }

    /// Takes a colour message; returns its pair when a depth message is within the tolerance.
    pub fn push_colour(&mut self, h: Held) -> Option<Pair> {
        match nearest(&self.depth, h.stamp_ns, self.tol_ns) {
            Some(i) => {
                let depth = self.take(false, i);
                self.unpaired_colour += drop_older(&mut self.colour, h.stamp_ns);
                let camera = self.camera_at(h.stamp_ns);
                Some(Pair { colour: h, depth, camera })
            }
            None => {
                self.unpaired_colour += hold(&mut self.colour, h);
                None
            }
        }
    }

    /// Takes a depth message; returns its pair when a colour message is within the tolerance.
    pub fn push_depth(&mut self, h: Held) -> Option<Pair> {
        match nearest(&self.colour, h.stamp_ns, self.tol_ns) {
            Some(i) => {
                let colour = self.take(true, i);
                self.unpaired_depth += drop_older(&mut self.depth, h.stamp_ns);
                let camera = self.camera_at(colour.stamp_ns);
                Some(Pair { colour, depth: h, camera })
            }
            None => {
                self.unpaired_depth += hold(&mut self.depth, h);
                None
            }
        }
    }

    /// Removes message `i` of a queue and drops the older ones (counted unpaired).
    fn take(&mut self, colour: bool, i: usize) -> Held {
        let q = if colour { &mut self.colour } else { &mut self.depth };
        let dropped = i as u64;
        let h = q.drain(..=i).next_back().expect("index within the queue");
        if colour {
            self.unpaired_colour += dropped;
        } else {
            self.unpaired_depth += dropped;
        }
        h
    }
}

/// Drops the messages older than `stamp`; returns how many.
fn drop_older(q: &mut VecDeque<Held>, stamp: u64) -> u64 {
    let n = q.iter().take_while(|h| h.stamp_ns < stamp).count();
    q.drain(..n);
    n as u64
}

/// Queues `h` in stamp order, dropping the oldest beyond [`QUEUE`]; returns how many were dropped.
fn hold(q: &mut VecDeque<Held>, h: Held) -> u64 {
    let at = q.partition_point(|x| x.stamp_ns <= h.stamp_ns);
    q.insert(at, h);
    let mut n = 0;
    while q.len() > QUEUE {
        q.pop_front();
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held(stamp_ns: u64) -> Held {
        Held { stamp_ns, frame_id: "cam".into(), msg: Vec::new(), arrived: Instant::now() }
    }

    #[test]
    fn pairs_nearest_within_tolerance_and_drops_the_older() {
        let ms = 1_000_000;
        let mut p = Pairer::new(20 * ms, "/info");
        assert!(p.push_depth(held(100 * ms)).is_none());
        assert!(p.push_depth(held(133 * ms)).is_none());
        // Colour at 135 ms: the depth at 133 ms, and the one at 100 ms is dropped.
        let pair = p.push_colour(held(135 * ms)).unwrap();
        assert_eq!((pair.colour.stamp_ns, pair.depth.stamp_ns), (135 * ms, 133 * ms));
        assert_eq!(p.unpaired_depth, 1);
        assert!(pair.camera.unwrap_err().contains("no CameraInfo on /info"));
        // A colour without depth waits; the depth 25 ms away is outside the tolerance.
        assert!(p.push_colour(held(200 * ms)).is_none());
        assert!(p.push_depth(held(225 * ms)).is_none());
        let pair = p.push_depth(held(205 * ms)).unwrap();
        assert_eq!(pair.colour.stamp_ns, 200 * ms);
        // The queue is bounded.
        for i in 0..10 {
            p.push_colour(held((1000 + i) * ms * 100));
        }
        assert_eq!(p.colour.len(), QUEUE);
        assert_eq!(p.unpaired_colour, 10 - QUEUE as u64);
    }
}
