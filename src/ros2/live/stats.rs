//! The node's counts and latencies, and a log that says each cause of a skipped message once, then
//! at most every [`RateLog::PERIOD`] with how many more there were.

use serde::Serialize;
use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Latencies kept for the percentiles (the latest ones).
const WINDOW: usize = 1000;

/// The latest `WINDOW` values of one time, ms.
#[derive(Debug, Default, Clone)]
pub struct Times(VecDeque<f64>);

impl Times {
    /// Adds a value, ms.
    pub fn push(&mut self, ms: f64) {
        if self.0.len() == WINDOW {
            self.0.pop_front();
        }
        self.0.push_back(ms);
    }

    /// The `q` quantile (0..1, nearest rank) of the values kept, ms; None when there are none.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let mut v: Vec<f64> = self.0.iter().copied().collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
        Some(v[i])
    }
}

/// p50 and p99 of a time, ms.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Percentiles {
    /// Median, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
}

impl Times {
    /// p50 and p99, or None without values.
    pub fn percentiles(&self) -> Option<Percentiles> {
        Some(Percentiles { p50_ms: self.quantile(0.5)?, p99_ms: self.quantile(0.99)? })
    }
}

/// What the node did so far (the status line, the status topic and the summary printed at exit).
#[derive(Debug, Default, Clone, Serialize)]
pub struct NodeStats {
    /// Colour messages taken.
    pub frames_in: u64,
    /// Depth messages taken.
    pub depth_in: u64,
    /// CameraInfo messages taken.
    pub info_in: u64,
    /// Colour/depth pairs made.
    pub paired: u64,
    /// Frames whose results were published.
    pub processed: u64,
    /// Pairs replaced by a newer one while the chain ran (the latest frame wins).
    pub dropped: u64,
    /// Colour or depth messages that found no partner within the tolerance.
    pub unpaired: u64,
    /// Messages or frames skipped as malformed (bad length, step, encoding, JPEG, camera, ...).
    pub bad: u64,
    /// Frames the chain failed on.
    pub failed: u64,
    /// From the later message of a pair arriving to its results published, ms.
    pub latency: Option<Percentiles>,
    /// The node's own part of that: latency minus the chain (decoding, waiting, encoding, publishing), ms.
    pub overhead: Option<Percentiles>,
    /// Decoding the colour message (raw or compressed) and its checks, ms.
    pub decode_colour: Option<Percentiles>,
    /// Decoding the depth message and its checks, ms.
    pub decode_depth: Option<Percentiles>,
    /// Detection and the chain, ms.
    pub chain: Option<Percentiles>,
    /// Encoding and publishing the output messages, ms.
    pub publish: Option<Percentiles>,
}

/// The raw times behind [`NodeStats`]' percentiles.
#[derive(Debug, Default, Clone)]
pub struct NodeTimes {
    /// See [`NodeStats::latency`].
    pub latency: Times,
    /// See [`NodeStats::overhead`].
    pub overhead: Times,
    /// See [`NodeStats::decode_colour`].
    pub decode_colour: Times,
    /// See [`NodeStats::decode_depth`].
    pub decode_depth: Times,
    /// See [`NodeStats::chain`].
    pub chain: Times,
    /// See [`NodeStats::publish`].
    pub publish: Times,
}

impl NodeTimes {
    /// Writes the percentiles into `s`.
    pub fn fill(&self, s: &mut NodeStats) {
        s.latency = self.latency.percentiles();
        s.overhead = self.overhead.percentiles();
        s.decode_colour = self.decode_colour.percentiles();
        s.decode_depth = self.decode_depth.percentiles();
        s.chain = self.chain.percentiles();
        s.publish = self.publish.percentiles();
    }
}

impl NodeStats {
    /// The status line.
    pub fn line(&self) -> String {
        let p = |p: Option<Percentiles>| p.map_or("-".to_string(), |p| format!("{:.1}/{:.1} ms", p.p50_ms, p.p99_ms));
        format!(
            "in {} frames, {} processed, {} dropped, {} unpaired, {} bad, {} failed; latency p50/p99 {}, node's own {}",
            self.frames_in,
            self.processed,
            self.dropped,
            self.unpaired,
            self.bad,
            self.failed,
            p(self.latency),
            p(self.overhead)
        )
    }
}

/// A log of skipped messages, once per cause then rate limited.
#[derive(Debug, Default)]
pub struct RateLog {
    causes: HashMap<String, (u64, Instant)>,
}

impl RateLog {
    /// How often one cause is logged again at most.
    pub const PERIOD: Duration = Duration::from_secs(10);

    /// Logs `message` (on stderr) unless its cause was logged less than [`Self::PERIOD`] ago; the
    /// cause is `topic` with the message's digits left out, so that sizes and offsets do not make a
    /// cause new. Returns whether it was logged.
    pub fn log(&mut self, topic: &str, message: &str) -> bool {
        let cause: String = format!("{topic}: {message}").chars().filter(|c| !c.is_ascii_digit()).collect();
        let now = Instant::now();
        match self.causes.get_mut(&cause) {
            None => {
                self.causes.insert(cause, (0, now));
                eprintln!("citrus-loc node: skipped {topic}: {message}");
                true
            }
            Some((more, last)) => {
                *more += 1;
                if now.duration_since(*last) < Self::PERIOD {
                    return false;
                }
                eprintln!("citrus-loc node: skipped {topic}: {message} ({} like it since the last report)", *more);
                *more = 0;
                *last = now;
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_once_per_cause() {
        let mut t = Times::default();
        assert!(t.percentiles().is_none());
        (1..=100).for_each(|v| t.push(v as f64));
        assert_eq!(t.percentiles(), Some(Percentiles { p50_ms: 50.0, p99_ms: 99.0 }));
        let mut log = RateLog::default();
        assert!(log.log("/c", "data has 10 bytes, fewer than 20"));
        assert!(!log.log("/c", "data has 11 bytes, fewer than 22"), "same cause");
        assert!(log.log("/d", "data has 10 bytes, fewer than 20"), "another topic");
        assert!(log.log("/c", "unknown colour encoding 'yuv'"), "another cause");
    }
}
