//! The latency probe's arithmetic, kept apart from the bus so it is tested on synthetic stamps.
//!
//! Every sample's [`Header`] carries its path: for each stage it passed through, when the stage
//! received its input and when it published. From the samples of every topic the probe derives
//!
//! * per topic: samples, rate and **sequence gaps** (publisher numbers skipped: samples lost);
//! * per stage: **compute** time, receive → publish of the stage that published the sample;
//! * per hop: **transport** time, a stage's publish → the next stage's receive, taken from the
//!   two newest hops of a sample (so each hop is counted once, on the topic its receiver
//!   publishes);
//! * **end to end**: capture → the publish of a command, for commands that derive from a frame.
//!
//! Latencies go into [HdrHistogram]s (1 ns to 1 h, 3 significant digits) and are reported as
//! count, p50, p90, p99, p99.9 and max.
//!
//! [HdrHistogram]: hdrhistogram::Histogram

pub mod host;

use hdrhistogram::Histogram;
use serde::Serialize;
use std::collections::BTreeMap;
pub use uvs_msg::SequenceTracker;
use uvs_msg::{Header, Hop, StageId};

/// A latency distribution, ns.
#[derive(Debug, Clone)]
pub struct Latency {
    hist: Histogram<u64>,
}

impl Default for Latency {
    fn default() -> Self {
        Self::new()
    }
}

/// The figures of a [`Latency`], µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// Samples.
    pub count: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

impl Latency {
    /// An empty distribution.
    pub fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, 3_600_000_000_000, 3)
                .expect("1 ns .. 1 h at 3 significant digits are valid bounds"),
        }
    }

    /// Records one latency, ns (clamped into the histogram's range).
    pub fn record(&mut self, ns: u64) {
        self.hist.saturating_record(ns.max(1));
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// Forgets everything.
    pub fn reset(&mut self) {
        self.hist.reset();
    }

    /// The figures.
    pub fn quantiles(&self) -> Quantiles {
        let us = |q: f64| self.hist.value_at_quantile(q) as f64 / 1e3;
        Quantiles {
            count: self.hist.len(),
            p50_us: us(0.5),
            p90_us: us(0.9),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: self.hist.max() as f64 / 1e3,
            mean_us: self.hist.mean() / 1e3,
        }
    }
}

/// What one sample contributes: the compute time of the stage that published it, and the
/// transport into that stage from the one before it on the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HopSplit {
    /// The publishing stage (a `StageId` as u32).
    pub stage: u32,
    /// Its receive → publish, ns.
    pub compute_ns: u64,
    /// The stage before it and that stage's publish → this stage's receive, ns.
    pub transport: Option<(u32, u64)>,
}

/// Splits the newest hop of `header` into compute and transport (`None` without hops).
pub fn split(header: &Header) -> Option<HopSplit> {
    let hops: &[Hop] = header.hops();
    let last = hops.last()?;
    let transport = hops.len().checked_sub(2).map(|i| {
        (
            hops[i].stage,
            last.recv_ns.saturating_sub(hops[i].publish_ns),
        )
    });
    Some(HopSplit {
        stage: last.stage,
        compute_ns: last.publish_ns.saturating_sub(last.recv_ns),
        transport,
    })
}

/// Capture → the newest hop's publish, ns, if the sample derives from a frame.
pub fn end_to_end(header: &Header) -> Option<u64> {
    let last = header.hops().last()?;
    (header.frame().is_some() && header.capture_ns != 0)
        .then(|| last.publish_ns.saturating_sub(header.capture_ns))
}

/// Everything the probe has measured.
#[derive(Debug, Clone, Default)]
pub struct ProbeStats {
    /// Per topic.
    pub topics: BTreeMap<String, SequenceTracker>,
    /// Per publishing stage: compute time.
    pub compute: BTreeMap<u32, Latency>,
    /// Per (from stage, to stage): transport time.
    pub transport: BTreeMap<(u32, u32), Latency>,
    /// Capture → command.
    pub end_to_end: Latency,
}

/// How the probe treats a topic's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicRole {
    /// Count it, and split its newest hop.
    Hops,
    /// Count it only (its header repeats another topic's, e.g. truth and odometry).
    CountOnly,
    /// Count it, split its newest hop, and take its end-to-end time (commands).
    EndToEnd,
}

impl ProbeStats {
    /// Takes a sample received on `topic` at `recv_ns`.
    pub fn observe(&mut self, topic: &str, role: TopicRole, header: &Header, recv_ns: u64) {
        if let Some(t) = self.topics.get_mut(topic) {
            t.record(header.seq, recv_ns);
        } else {
            let mut t = SequenceTracker::default();
            t.record(header.seq, recv_ns);
            self.topics.insert(topic.to_owned(), t);
        }
        if role == TopicRole::CountOnly {
            return;
        }
        if let Some(s) = split(header) {
            self.compute
                .entry(s.stage)
                .or_default()
                .record(s.compute_ns);
            // A hop that no sample on this bus published is taken here, once, with the one
            // after it: a frame that crossed hosts as JPEG was encoded on the other host (its
            // encoding hop is the one before its decoding); a ROS 2 robot's odometry came
            // across DDS (the robot's hop, stamp → arrival, is the one before the bridge's).
            let hops = header.hops();
            if let [.., before, _] = hops
                && ((s.stage == StageId::JpegDecode as u32
                    && before.stage == StageId::JpegEncode as u32)
                    || (s.stage == StageId::Odometry as u32
                        && before.stage == StageId::Robot as u32))
            {
                self.compute
                    .entry(before.stage)
                    .or_default()
                    .record(before.publish_ns.saturating_sub(before.recv_ns));
            }
            if let Some((from, ns)) = s.transport {
                self.transport
                    .entry((from, s.stage))
                    .or_default()
                    .record(ns);
            }
        }
        if role == TopicRole::EndToEnd
            && let Some(ns) = end_to_end(header)
        {
            self.end_to_end.record(ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use uvs_msg::StageId;

    #[test]
    fn a_ros2_robots_odometry_gives_its_dds_leg_a_row_of_its_own() {
        let mut stats = ProbeStats::default();
        let mut h = Header::new(3);
        // Stamped by the robot at 1000, taken from DDS at 1600; the tick at 5000, sent at 5100.
        h.push_hop(StageId::Robot, 1_000, 1_600);
        h.push_hop(StageId::Odometry, 5_000, 5_100);
        stats.observe("uvs/odometry", TopicRole::Hops, &h, 5_200);
        let p50 = |stage: StageId| stats.compute[&(stage as u32)].quantiles().p50_us;
        assert!((p50(StageId::Robot) - 0.6).abs() < 0.01);
        assert!((p50(StageId::Odometry) - 0.1).abs() < 0.01);
        let age = (StageId::Robot as u32, StageId::Odometry as u32);
        assert!((stats.transport[&age].quantiles().p50_us - 3.4).abs() < 0.01);
    }

    #[test]
    fn a_frame_that_crossed_as_jpeg_gives_its_encoding_and_decoding_their_own_rows() {
        let mut h = Header::new(3);
        h.frame_seq = 3;
        h.capture_ns = 1_000;
        h.push_hop(StageId::Camera, 1_000, 2_000);
        h.push_hop(StageId::JpegEncode, 2_100, 6_100);
        h.push_hop(StageId::JpegDecode, 9_000, 12_000);
        let mut stats = ProbeStats::default();
        stats.observe("uvs/frame", TopicRole::Hops, &h, 12_500);
        let p50 = |stage: StageId| stats.compute[&(stage as u32)].quantiles().p50_us;
        assert!((p50(StageId::JpegEncode) - 4.0).abs() < 0.01);
        assert!((p50(StageId::JpegDecode) - 3.0).abs() < 0.01);
        let link = (StageId::JpegEncode as u32, StageId::JpegDecode as u32);
        assert!((stats.transport[&link].quantiles().p50_us - 2.9).abs() < 0.01);
        // A sample derived from it downstream carries the hops on, and is not counted again.
        h.push_hop(StageId::Latency, 12_600, 40_000);
        stats.observe("uvs/frame_delayed", TopicRole::Hops, &h, 40_100);
        assert_eq!(stats.compute[&(StageId::JpegEncode as u32)].count(), 1);
    }

    #[test]
    fn quantiles_of_a_known_distribution() {
        let mut l = Latency::new();
        for us in 1..=1000u64 {
            l.record(us * 1000);
        }
        let q = l.quantiles();
        assert_eq!(q.count, 1000);
        // 3 significant digits: within 0.1 %.
        let near = |a: f64, b: f64| (a - b).abs() <= b * 1e-3 + 1e-9;
        assert!(near(q.p50_us, 500.0), "{q:?}");
        assert!(near(q.p90_us, 900.0), "{q:?}");
        assert!(near(q.p99_us, 990.0), "{q:?}");
        assert!(near(q.p999_us, 999.0), "{q:?}");
        assert!(near(q.max_us, 1000.0), "{q:?}");
        assert!(near(q.mean_us, 500.5), "{q:?}");
        l.reset();
        assert_eq!(l.count(), 0);
    }

    #[test]
    fn gaps_count_the_publisher_numbers_skipped() {
        let mut t = SequenceTracker::default();
        for (i, seq) in [0u64, 1, 2, 5, 6, 9].into_iter().enumerate() {
            t.record(seq, i as u64 * 10_000_000);
        }
        assert_eq!(t.gaps(), 2 + 2);
        // A restarted publisher numbers from 0 again: no gap, no wrap.
        t.record(0, 60_000_000);
        t.record(1, 70_000_000);
        assert_eq!((t.gaps(), t.restarts()), (4, 1));
        // A repeat is a restart too (it cannot come from the same publisher), never a gap.
        t.record(1, 80_000_000);
        assert_eq!((t.count(), t.gaps(), t.restarts()), (9, 4, 2));
        // 9 samples over 80 ms: 100 Hz.
        assert!((t.rate_hz() - 100.0).abs() < 1e-9, "{}", t.rate_hz());
    }

    proptest! {
        /// Whatever subset of a publisher's samples arrives (in order), the gaps are exactly
        /// the samples that did not, between the first and the last seen.
        #[test]
        fn gaps_are_the_samples_missing_between_first_and_last(
            kept in proptest::collection::vec(any::<bool>(), 1..500),
        ) {
            let seen: Vec<u64> = (0..kept.len() as u64).filter(|&i| kept[i as usize]).collect();
            prop_assume!(!seen.is_empty());
            let mut t = SequenceTracker::default();
            for (i, &seq) in seen.iter().enumerate() {
                t.record(seq, i as u64);
            }
            let span = seen[seen.len() - 1] - seen[0] + 1;
            prop_assert_eq!(t.gaps(), span - seen.len() as u64);
            prop_assert_eq!(t.restarts(), 0);
        }
    }

    /// A command's path: camera, latency, features, estimator, controller.
    fn command_header(capture: u64) -> Header {
        let mut h = Header::new(7);
        h.frame_seq = 5;
        h.capture_ns = capture;
        for (stage, recv, publish) in [
            (StageId::Camera, capture, capture + 800),
            (StageId::Latency, capture + 850, capture + 40_000_000),
            (
                StageId::Features,
                capture + 40_000_070,
                capture + 40_000_120,
            ),
            (
                StageId::Estimator,
                capture + 40_000_200,
                capture + 40_000_201,
            ),
            (
                StageId::Controller,
                capture + 40_000_260,
                capture + 40_000_270,
            ),
        ] {
            h.push_hop(stage, recv, publish);
        }
        h
    }

    #[test]
    fn the_newest_hop_splits_into_compute_and_transport() {
        let h = command_header(1_000);
        let s = split(&h).expect("hops");
        assert_eq!(s.stage, StageId::Controller as u32);
        assert_eq!(s.compute_ns, 10);
        assert_eq!(s.transport, Some((StageId::Estimator as u32, 59)));
        assert_eq!(end_to_end(&h), Some(40_000_270));
        // A sample that derives from no frame has no end-to-end time.
        let mut o = Header::new(3);
        o.push_hop(StageId::Odometry, 100, 130);
        assert_eq!(end_to_end(&o), None);
        assert_eq!(
            split(&o),
            Some(HopSplit {
                stage: StageId::Odometry as u32,
                compute_ns: 30,
                transport: None
            })
        );
        assert_eq!(split(&Header::new(0)), None);
    }

    #[test]
    fn stats_count_each_hop_once_and_end_to_end_on_commands() {
        let mut p = ProbeStats::default();
        let h = command_header(5_000);
        p.observe("uvs/command", TopicRole::EndToEnd, &h, 5_000 + 40_000_300);
        p.observe("uvs/truth", TopicRole::CountOnly, &h, 5_000 + 40_000_300);
        assert_eq!(p.topics["uvs/command"].count(), 1);
        assert_eq!(p.topics["uvs/truth"].count(), 1);
        assert_eq!(p.compute.len(), 1, "truth only counted");
        assert_eq!(p.end_to_end.count(), 1);
        let key = (StageId::Estimator as u32, StageId::Controller as u32);
        assert_eq!(p.transport[&key].count(), 1);
    }

    proptest! {
        /// End to end = the sum of every stage's compute and every hop's transport on the path
        /// (from the capture, which is the camera's receive), exactly, for any stamps.
        #[test]
        fn end_to_end_is_the_sum_of_the_hops_it_spans(
            capture in 0u64..1_000_000_000,
            steps in proptest::collection::vec((0u64..5_000_000, 0u64..5_000_000), 1..8),
        ) {
            let mut h = Header::new(1);
            h.frame_seq = 0;
            h.capture_ns = capture;
            let mut t = capture;
            let mut sum = 0u64;
            for (i, (transport, compute)) in steps.iter().enumerate() {
                let recv = if i == 0 { t } else { t + transport };
                let publish = recv + compute;
                h.push_hop(StageId::Features, recv, publish);
                // Each sample's split, as the probe sees it hop by hop.
                let s = split(&h).expect("a hop");
                prop_assert_eq!(s.compute_ns, *compute);
                sum += s.compute_ns + s.transport.map_or(0, |(_, ns)| ns);
                t = publish;
            }
            prop_assert_eq!(end_to_end(&h), Some(sum));
        }
    }
}
