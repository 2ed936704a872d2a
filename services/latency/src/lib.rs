//! The latency stage: models the network camera by holding samples back.
//!
//! * [`DelayLine`], lock-step: delays by exactly h ticks: the sample pushed at tick k comes out at
//!   tick k + h, and for the first h ticks it emits "no frame yet" (`None`), so nothing downstream
//!   waits.
//! * [`TimedDelayLine`], real time: releases each sample a duration after its capture, with a
//!   seeded uniform jitter and drop probability, in capture order (a network stream does not
//!   reorder frames). It is given the times; it never reads a clock.

pub mod host;

use std::collections::VecDeque;
use uvs_sim::rng::{SimRng, Stream};

/// A delay of h ticks, which may change at given ticks. Holds at most the longest delay's
/// samples; allocates once.
///
/// The sample pushed at tick k comes out at tick k + h; for the first h ticks it emits "no
/// frame yet" (`None`). After a change to h' at tick t, tick t emits the sample of t − h': a
/// longer delay emits nothing until that sample is newer than the last emitted (a network
/// camera that falls behind), a shorter one skips the samples it overtakes (lost).
#[derive(Debug, Clone)]
pub struct DelayLine<T> {
    delay: usize,
    changes: Vec<(u64, usize)>,
    queue: VecDeque<(u64, T)>,
    tick: u64,
}

impl<T> DelayLine<T> {
    /// A delay line of `delay` ticks.
    pub fn new(delay: usize) -> Self {
        Self::with_changes(delay, Vec::new())
    }

    /// A delay line of `delay` ticks that changes to each (tick, delay) of `changes`.
    pub fn with_changes(delay: usize, mut changes: Vec<(u64, usize)>) -> Self {
        changes.sort_by_key(|c| c.0);
        let longest = changes.iter().map(|c| c.1).fold(delay, usize::max);
        Self {
            delay,
            changes,
            queue: VecDeque::with_capacity(longest + 1),
            tick: 0,
        }
    }

    /// The delay h in ticks at the start.
    pub fn delay(&self) -> usize {
        self.delay
    }

    /// The delay at tick `tick`.
    pub fn delay_at(&self, tick: u64) -> usize {
        self.changes
            .iter()
            .take_while(|c| c.0 <= tick)
            .last()
            .map_or(self.delay, |c| c.1)
    }

    /// Pushes this tick's sample and returns the one due now (`None` if there is none).
    pub fn push(&mut self, sample: T) -> Option<T> {
        let k = self.tick;
        self.tick += 1;
        self.queue.push_back((k, sample));
        let due = k.checked_sub(self.delay_at(k) as u64)?;
        while self.queue.front().is_some_and(|(t, _)| *t < due) {
            self.queue.pop_front();
        }
        match self.queue.front() {
            Some((t, _)) if *t == due => self.queue.pop_front().map(|(_, s)| s),
            _ => None,
        }
    }

    /// Samples currently held.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

/// The network camera's delay in real time: `delay_ns` after capture, ± a uniform jitter of
/// `jitter_ns`, lost with probability `drop`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedDelay {
    /// Delay from capture to release, ns.
    pub delay_ns: u64,
    /// Half-width of the uniform jitter, ns (≤ `delay_ns`).
    pub jitter_ns: u64,
    /// Probability that a sample is lost, in [0, 1).
    pub drop: f64,
}

/// A duration in ms as ns (negative: zero).
pub fn ms_to_ns(ms: f64) -> u64 {
    std::time::Duration::from_secs_f64(ms.max(0.0) / 1000.0).as_nanos() as u64
}

impl From<&uvs_config::LatencySection> for TimedDelay {
    fn from(l: &uvs_config::LatencySection) -> Self {
        Self {
            delay_ns: ms_to_ns(l.delay_ms),
            jitter_ns: ms_to_ns(l.jitter_ms),
            drop: l.drop,
        }
    }
}

impl TimedDelay {
    /// No delay, no jitter, no drops (the oracle's undelayed camera).
    pub const NONE: Self = Self {
        delay_ns: 0,
        jitter_ns: 0,
        drop: 0.0,
    };
}

/// What [`TimedDelayLine::push`] did with a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// Held; released at this time (CLOCK_MONOTONIC ns).
    Due(u64),
    /// Lost (drawn with probability `drop`).
    Dropped,
}

/// A real-time delay line over samples stamped with their tick and capture time.
///
/// Every sample draws two numbers from the run's `Latency` stream (drop, then jitter), held or
/// not, so the same seed loses the same frames whatever the timing. A sample is due at
/// max(capture + delay + jitter, the previous sample's due time): never before the one ahead.
/// The delay may change at given ticks: a sample of a tick from the change on takes the new
/// one (a shorter delay releases the samples it would overtake with its first; a longer one
/// leaves a gap).
#[derive(Debug, Clone)]
pub struct TimedDelayLine<T> {
    delay: TimedDelay,
    changes: Vec<(u64, u64)>,
    rng: SimRng,
    queue: VecDeque<(u64, T)>,
    last_due: u64,
    dropped: u64,
}

impl<T> TimedDelayLine<T> {
    /// A line with `delay`, its draws seeded by `seed`, room for `capacity` samples in flight.
    pub fn new(delay: TimedDelay, seed: u64, capacity: usize) -> Self {
        Self::with_changes(delay, Vec::new(), seed, capacity)
    }

    /// A line with `delay` that changes to each (first tick, delay ns) of `changes`.
    pub fn with_changes(
        delay: TimedDelay,
        mut changes: Vec<(u64, u64)>,
        seed: u64,
        capacity: usize,
    ) -> Self {
        changes.sort_by_key(|c| c.0);
        Self {
            delay,
            changes,
            rng: SimRng::new(seed, Stream::Latency),
            queue: VecDeque::with_capacity(capacity.max(1)),
            last_due: 0,
            dropped: 0,
        }
    }

    /// The delay of the samples of tick `tick`, ns.
    pub fn delay_at(&self, tick: u64) -> u64 {
        self.changes
            .iter()
            .take_while(|c| c.0 <= tick)
            .last()
            .map_or(self.delay.delay_ns, |c| c.1)
    }

    /// Takes the sample of tick `tick`, captured (or produced) at `capture_ns`.
    pub fn push(&mut self, sample: T, tick: u64, capture_ns: u64) -> Admission {
        let lost = self.rng.uniform() < self.delay.drop;
        let u = self.rng.uniform();
        if lost {
            self.dropped += 1;
            return Admission::Dropped;
        }
        let j = self.delay.jitter_ns as f64;
        let jitter = ((2.0 * u - 1.0) * j).round() as i64;
        let due = (capture_ns + self.delay_at(tick)).saturating_add_signed(jitter);
        let due = due.max(self.last_due);
        self.last_due = due;
        self.queue.push_back((due, sample));
        Admission::Due(due)
    }

    /// The oldest sample if it is due at `now_ns`.
    pub fn pop_due(&mut self, now_ns: u64) -> Option<T> {
        match self.queue.front() {
            Some((due, _)) if *due <= now_ns => self.queue.pop_front().map(|(_, s)| s),
            _ => None,
        }
    }

    /// When the next held sample is due.
    pub fn next_due(&self) -> Option<u64> {
        self.queue.front().map(|(due, _)| *due)
    }

    /// How long after `now_ns` the next held sample is due (zero if it is late), if any.
    pub fn due_in(&self, now_ns: u64) -> Option<std::time::Duration> {
        self.next_due()
            .map(|due| std::time::Duration::from_nanos(due.saturating_sub(now_ns)))
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// Samples lost so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn releases_each_sample_its_delay_after_capture() {
        let delay = TimedDelay {
            delay_ns: 40 * MS,
            ..TimedDelay::NONE
        };
        let mut line = TimedDelayLine::new(delay, 1, 4);
        for i in 0..3u64 {
            assert_eq!(
                line.push(i, i, i * 20 * MS),
                Admission::Due(i * 20 * MS + 40 * MS)
            );
        }
        assert_eq!(line.pop_due(40 * MS - 1), None);
        assert_eq!(line.pop_due(40 * MS), Some(0));
        assert_eq!(line.pop_due(59 * MS), None);
        assert_eq!(line.next_due(), Some(60 * MS));
        assert_eq!(line.pop_due(200 * MS), Some(1));
        assert_eq!(line.pop_due(200 * MS), Some(2));
        assert!(line.is_empty());
    }

    #[test]
    fn a_changed_delay_leaves_a_gap_or_releases_with_the_first_of_its_own() {
        // 40 ms, 80 ms from tick 10, 20 ms from tick 20; a sample every 20 ms.
        let delay = TimedDelay {
            delay_ns: 40 * MS,
            ..TimedDelay::NONE
        };
        let mut line =
            TimedDelayLine::with_changes(delay, vec![(20, 20 * MS), (10, 80 * MS)], 1, 8);
        let dues: Vec<u64> = (0..25u64)
            .map(|k| match line.push(k, k, k * 20 * MS) {
                Admission::Due(d) => d / MS,
                Admission::Dropped => panic!("no drops configured"),
            })
            .collect();
        assert_eq!(dues[9], 220, "the old delay up to the change");
        assert_eq!(dues[10], 280, "a longer delay leaves a 60 ms gap");
        assert_eq!(dues[19], 460);
        // Ticks 20 … 22 would be due at 420 … 460, before tick 19: they wait for it.
        assert_eq!(&dues[20..24], &[460, 460, 460, 480]);
        assert_eq!(
            (line.delay_at(9), line.delay_at(10), line.delay_at(99)),
            (40 * MS, 80 * MS, 20 * MS)
        );
    }

    #[test]
    fn drops_about_the_configured_fraction_and_repeats_with_the_seed() {
        let delay = TimedDelay {
            delay_ns: 10 * MS,
            jitter_ns: 5 * MS,
            drop: 0.1,
        };
        let run = |seed| {
            let mut line = TimedDelayLine::new(delay, seed, 4);
            let dues: Vec<Admission> = (0..10_000u64)
                .map(|i| {
                    let a = line.push(i, i, i * MS);
                    while line.pop_due(u64::MAX).is_some() {}
                    a
                })
                .collect();
            (dues, line.dropped())
        };
        let (a, dropped) = run(7);
        assert!(
            (900..1100).contains(&dropped),
            "{dropped} of 10000 dropped at p = 0.1"
        );
        assert_eq!(a, run(7).0, "same seed, same losses and jitter");
        assert_ne!(a, run(8).0);
    }

    proptest! {
        /// Jittered releases stay within delay ± jitter of capture (or wait for the sample
        /// ahead) and come out in capture order.
        #[test]
        fn jitter_is_bounded_and_order_is_kept(
            delay_ms in 0u64..100,
            jitter_frac in 0.0f64..=1.0,
            gaps in proptest::collection::vec(0u64..30, 1..200),
            seed in 0u64..1000,
        ) {
            let jitter_ns = (delay_ms as f64 * jitter_frac) as u64 * MS;
            let delay = TimedDelay { delay_ns: delay_ms * MS, jitter_ns, drop: 0.0 };
            let mut line = TimedDelayLine::new(delay, seed, 8);
            let mut capture = 0u64;
            let mut last = 0u64;
            for (i, g) in gaps.iter().enumerate() {
                capture += g * MS;
                let Admission::Due(due) = line.push(i, i as u64, capture) else {
                    panic!("no drops configured");
                };
                prop_assert!(due >= last);
                prop_assert!(due <= capture + delay_ms * MS + jitter_ns);
                prop_assert!(due + jitter_ns >= capture + delay_ms * MS);
                last = due;
            }
            let mut out = Vec::new();
            while let Some(s) = line.pop_due(u64::MAX) {
                out.push(s);
            }
            prop_assert_eq!(out, (0..gaps.len()).collect::<Vec<_>>());
        }
    }

    #[test]
    fn a_changed_delay_holds_back_or_skips_and_never_repeats() {
        // 2 → 4 at tick 10: ticks 10 and 11 would repeat 6 and 7, so nothing comes; 8 at 12.
        // 4 → 1 at tick 20: 19 at tick 20 (16 … 18 overtaken), then one per tick.
        let mut line = DelayLine::with_changes(2, vec![(20, 1), (10, 4)]);
        let out: Vec<Option<u64>> = (0..25u64).map(|k| line.push(k)).collect();
        let want: Vec<Option<u64>> = [None, None]
            .into_iter()
            .chain((0..8).map(Some))
            .chain([None, None])
            .chain((8..16).map(Some))
            .chain([Some(19)])
            .chain((20..24).map(Some))
            .collect();
        assert_eq!(out, want);
        assert_eq!(line.delay_at(9), 2);
        assert_eq!(line.delay_at(15), 4);
        assert_eq!(line.delay_at(99), 1);
    }

    #[test]
    fn delays_by_exactly_h_ticks() {
        for h in 0..6 {
            let mut line = DelayLine::new(h);
            for k in 0..20usize {
                let out = line.push(k);
                assert_eq!(out, k.checked_sub(h), "h = {h}, k = {k}");
                assert!(line.len() <= h);
            }
        }
    }
}
