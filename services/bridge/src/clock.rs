//! The offset between two hosts' clocks, measured continuously over the link as NTP does
//! (RFC 5905 §8): a probe leaves this host at `t0` (its clock), reaches the peer at `t1` and
//! leaves it at `t2` (the peer's clock), and is back at `t3` (this host's clock). Then
//!
//! ```text
//! offset  θ = ((t1 − t0) + (t2 − t3)) / 2        (peer clock − this clock)
//! round trip δ = (t3 − t0) − (t2 − t1)
//! ```
//!
//! and, whatever the two one-way delays are, the true offset lies within θ ± δ/2. Of the
//! exchanges in a sliding window, the one with the shortest round trip is the tightest bound
//! (NTP's clock filter), so [`OffsetEstimator`] reports that one: a queue that fills for a
//! while (a frame burst on a narrow link) widens single exchanges, not the estimate.

use std::collections::VecDeque;

/// One exchange's stamps, ns; what a probe carries there and back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, bincode::Encode, bincode::Decode)]
pub struct ClockProbe {
    /// The probe's number (its reply carries it back).
    pub id: u64,
    /// Sent, on the asking host's clock.
    pub t0: u64,
    /// Received by the peer, on its clock (0 until it answers).
    pub t1: u64,
    /// Answered by the peer, on its clock (0 until it answers).
    pub t2: u64,
}

impl ClockProbe {
    /// The peer's answer to `self`, received at `t1` and sent at `t2` on the peer's clock.
    pub fn answer(self, t1: u64, t2: u64) -> Self {
        Self { t1, t2, ..self }
    }
}

/// One exchange, evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// θ: the peer's clock minus this host's, ns.
    pub offset_ns: i64,
    /// δ: the round trip without the peer's own time, ns (≥ 0).
    pub round_trip_ns: u64,
}

impl Exchange {
    /// The exchange of an answered probe that came back at `t3`; `None` if its stamps are not
    /// in order (a reply to another probe, a clock that stepped back).
    pub fn of(p: &ClockProbe, t3: u64) -> Option<Self> {
        let (t0, t1, t2, t3) = (p.t0 as i128, p.t1 as i128, p.t2 as i128, t3 as i128);
        if t3 < t0 || t2 < t1 {
            return None;
        }
        let round_trip = (t3 - t0) - (t2 - t1);
        if round_trip < 0 {
            return None;
        }
        let offset = ((t1 - t0) + (t2 - t3)) / 2;
        Some(Self {
            offset_ns: i64::try_from(offset).ok()?,
            round_trip_ns: u64::try_from(round_trip).ok()?,
        })
    }

    /// The bound on this exchange's error: half its round trip, ns.
    pub fn bound_ns(&self) -> u64 {
        self.round_trip_ns.div_ceil(2)
    }
}

/// The estimate of the offset between the clocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OffsetEstimate {
    /// The peer's clock minus this host's, ns.
    pub offset_ns: i64,
    /// The true offset is within `offset_ns ± bound_ns` (half the round trip of the exchange
    /// it comes from), ns.
    pub bound_ns: u64,
    /// The exchanges in the window.
    pub exchanges: usize,
}

/// The tightest exchange of the last `window` ones.
#[derive(Debug, Clone)]
pub struct OffsetEstimator {
    window: usize,
    recent: VecDeque<Exchange>,
}

impl OffsetEstimator {
    /// An estimator over the last `window` (≥ 1) exchanges.
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            recent: VecDeque::with_capacity(window),
        }
    }

    /// Adds an exchange (the oldest one leaves a full window).
    pub fn add(&mut self, e: Exchange) {
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back(e);
    }

    /// The estimate: the exchange with the shortest round trip in the window (the newest of
    /// equals); `None` before the first exchange.
    pub fn estimate(&self) -> Option<OffsetEstimate> {
        let best = self.recent.iter().rev().min_by_key(|e| e.round_trip_ns)?;
        Some(OffsetEstimate {
            offset_ns: best.offset_ns,
            bound_ns: best.bound_ns(),
            exchanges: self.recent.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// An exchange between this host and a peer whose clock is `offset` ahead, with one-way
    /// delays `out` and `back` and the peer answering after `turn`.
    fn exchange(t0: u64, offset: i64, out: u64, turn: u64, back: u64) -> Option<Exchange> {
        let t1 = (t0 as i64 + out as i64 + offset) as u64;
        let t2 = t1 + turn;
        let t3 = t0 + out + turn + back;
        let p = ClockProbe {
            id: 1,
            t0,
            t1: 0,
            t2: 0,
        }
        .answer(t1, t2);
        Exchange::of(&p, t3)
    }

    #[test]
    fn symmetric_delays_give_the_offset_exactly() {
        let e = exchange(1_000_000_000, 37_000_000, 200_000, 50_000, 200_000).expect("in order");
        assert_eq!(e.offset_ns, 37_000_000);
        assert_eq!(e.round_trip_ns, 400_000);
    }

    #[test]
    fn the_shortest_round_trip_of_the_window_wins() {
        let mut est = OffsetEstimator::new(4);
        // A queue in one direction: 30 ms out, 0.1 ms back (θ off by ~15 ms, δ 30 ms).
        est.add(exchange(10_000_000_000, 37_000_000, 30_000_000, 10_000, 100_000).expect("ok"));
        est.add(exchange(10_100_000_000, 37_000_000, 150_000, 10_000, 250_000).expect("ok"));
        let e = est.estimate().expect("two exchanges");
        assert_eq!(e.exchanges, 2);
        assert_eq!(e.bound_ns, 200_000);
        assert!((e.offset_ns - 37_000_000).abs() <= e.bound_ns as i64);
        // Four more long ones push the short one out of the window.
        for i in 0..4 {
            est.add(
                exchange(
                    11_000_000_000 + i * 100_000_000,
                    37_000_000,
                    5_000_000,
                    10_000,
                    5_000_000,
                )
                .expect("ok"),
            );
        }
        assert_eq!(est.estimate().expect("some").bound_ns, 5_000_000);
    }

    #[test]
    fn stamps_out_of_order_are_no_exchange() {
        let p = ClockProbe {
            id: 1,
            t0: 100,
            t1: 50,
            t2: 40,
        };
        assert_eq!(Exchange::of(&p, 200), None);
        let p = ClockProbe {
            id: 1,
            t0: 100,
            t1: 150,
            t2: 160,
        };
        assert_eq!(Exchange::of(&p, 90), None);
    }

    proptest! {
        /// Whatever the two one-way delays, the true offset is within the bound.
        #[test]
        fn the_true_offset_is_always_within_the_bound(
            t0 in 1_000_000_000u64..2_000_000_000_000,
            offset in -500_000_000_000i64..500_000_000_000,
            out in 0u64..1_000_000_000,
            turn in 0u64..10_000_000,
            back in 0u64..1_000_000_000,
        ) {
            prop_assume!(t0 as i64 + offset > 0);
            let e = exchange(t0, offset, out, turn, back).expect("in order");
            prop_assert_eq!(e.round_trip_ns, out + back);
            prop_assert!((e.offset_ns - offset).unsigned_abs() <= e.bound_ns());
        }
    }
}
