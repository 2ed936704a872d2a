//! Counting a topic's samples by the numbers its publisher gives them ([`Header::seq`]): what
//! an observer (the probe, the recorder) that may miss samples learns of what it missed.
//!
//! [`Header::seq`]: crate::Header::seq

/// Counts a topic's samples, its rate and the samples lost on the way, from the publisher's
/// numbers ([`Header::seq`](crate::Header::seq)).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SequenceTracker {
    last: Option<u64>,
    count: u64,
    gaps: u64,
    restarts: u64,
    first_ns: Option<u64>,
    last_ns: u64,
    from_start: bool,
}

impl SequenceTracker {
    /// A tracker of an observer attached before the publisher's first sample: publishers number
    /// from 0, so a first number n > 0 counts the n before it as missed.
    pub fn from_start() -> Self {
        Self {
            from_start: true,
            ..Self::default()
        }
    }

    /// Takes sample number `seq` of the topic's publisher, received at `recv_ns`. A number more
    /// than one past the previous counts the numbers in between as gaps (samples sent but never
    /// seen: lost to a full queue); a number not past the previous is a new publisher (a
    /// restarted service), from which counting goes on. Returns the samples missed just
    /// before this one.
    pub fn record(&mut self, seq: u64, recv_ns: u64) -> u64 {
        let missed = match self.last {
            Some(last) if seq > last => seq - last - 1,
            Some(_) => {
                self.restarts += 1;
                0
            }
            None if self.from_start => seq,
            None => 0,
        };
        self.gaps += missed;
        self.last = Some(seq);
        self.count += 1;
        self.first_ns.get_or_insert(recv_ns);
        self.last_ns = recv_ns;
        missed
    }

    /// Samples seen.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Samples lost: publisher numbers skipped.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }

    /// Times the publisher's numbering started again (a new publisher on the topic).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// Samples per second between the first and the last.
    pub fn rate_hz(&self) -> f64 {
        match self.first_ns {
            Some(first) if self.last_ns > first && self.count > 1 => {
                (self.count - 1) as f64 / ((self.last_ns - first) as f64 / 1e9)
            }
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_from_the_first_number_seen_or_from_zero() {
        let mut seen = SequenceTracker::default();
        let mut start = SequenceTracker::from_start();
        for (seq, missed_seen, missed_start) in [(3, 0, 3), (4, 0, 0), (7, 2, 2), (1, 0, 0)] {
            assert_eq!(seen.record(seq, seq), missed_seen, "seq {seq}");
            assert_eq!(start.record(seq, seq), missed_start, "seq {seq}");
        }
        assert_eq!((seen.count(), seen.gaps(), seen.restarts()), (4, 2, 1));
        assert_eq!((start.count(), start.gaps(), start.restarts()), (4, 5, 1));
        // Seen from 0: nothing missed at the start.
        let mut whole = SequenceTracker::from_start();
        assert_eq!(whole.record(0, 0), 0);
    }
}
