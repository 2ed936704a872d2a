//! The latency stage: models the network camera by holding samples back.
//!
//! In lock-step mode it delays by exactly h ticks: the sample pushed at tick k comes out at tick
//! k + h, and for the first h ticks it emits "no frame yet" (`None`), so nothing downstream waits.

pub mod host;

use std::collections::VecDeque;

/// A fixed delay of h ticks. Holds at most h samples; allocates once.
#[derive(Debug, Clone)]
pub struct DelayLine<T> {
    delay: usize,
    queue: VecDeque<T>,
}

impl<T> DelayLine<T> {
    /// A delay line of `delay` ticks.
    pub fn new(delay: usize) -> Self {
        Self {
            delay,
            queue: VecDeque::with_capacity(delay + 1),
        }
    }

    /// The delay h in ticks.
    pub fn delay(&self) -> usize {
        self.delay
    }

    /// Pushes this tick's sample and returns the one from h ticks ago (`None` for the first h).
    pub fn push(&mut self, sample: T) -> Option<T> {
        self.queue.push_back(sample);
        if self.queue.len() > self.delay {
            self.queue.pop_front()
        } else {
            None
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

#[cfg(test)]
mod tests {
    use super::*;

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
