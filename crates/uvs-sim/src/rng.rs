//! Seeded, portable random numbers.
//!
//! Every noise source draws from its own ChaCha8 stream of the run's seed, so the same seed gives
//! the same numbers on every machine, and changing how much one source draws (say, the image
//! size) never changes another source's numbers.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// The noise sources of a simulated run, each its own stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Pixel noise of directly projected features.
    PixelNoise = 1,
    /// Odometry noise.
    Odometry = 2,
    /// Per-pixel noise of rendered frames.
    Image = 3,
    /// Latency jitter and drops.
    Latency = 4,
}

/// A seeded random stream.
#[derive(Debug, Clone)]
pub struct SimRng(ChaCha8Rng);

impl SimRng {
    /// The stream `stream` of seed `seed`.
    pub fn new(seed: u64, stream: Stream) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream as u64);
        Self(rng)
    }

    /// A standard normal sample.
    pub fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.0)
    }

    /// A uniform sample in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Fills `buf` with random bytes.
    pub fn fill_bytes(&mut self, buf: &mut [u8]) {
        self.0.fill_bytes(buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_numbers_and_streams_are_independent() {
        let mut a = SimRng::new(7, Stream::PixelNoise);
        let mut b = SimRng::new(7, Stream::PixelNoise);
        let mut c = SimRng::new(7, Stream::Odometry);
        let xa: Vec<f64> = (0..8).map(|_| a.normal()).collect();
        let xb: Vec<f64> = (0..8).map(|_| b.normal()).collect();
        let xc: Vec<f64> = (0..8).map(|_| c.normal()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
    }

    #[test]
    fn the_stream_is_portable() {
        // Pinned values: a change of RNG or seeding scheme must be a deliberate, visible change.
        let mut r = SimRng::new(42, Stream::Image);
        let mut buf = [0u8; 8];
        r.fill_bytes(&mut buf);
        let again = {
            let mut r = SimRng::new(42, Stream::Image);
            let mut b = [0u8; 8];
            r.fill_bytes(&mut b);
            b
        };
        assert_eq!(buf, again);
        assert_eq!(buf, [137, 88, 222, 138, 6, 207, 151, 92]);
        assert_eq!(
            SimRng::new(42, Stream::PixelNoise).normal(),
            0.619082468652957
        );
        let u = SimRng::new(1, Stream::Latency).uniform();
        assert!((0.0..1.0).contains(&u));
    }

    #[test]
    fn normal_samples_have_unit_variance() {
        let mut r = SimRng::new(3, Stream::PixelNoise);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }
}
