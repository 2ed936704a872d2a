//! The odometry stage: hosts the robot plant, applies commands, and reports odometry (to the
//! estimator) and the true pose (to the camera and the recorder only).
//!
//! Odometry integrates the plant's true displacement plus noise with σ = `noise_mm` +
//! `noise_frac` × ‖displacement‖ per axis and tick, so it drifts like a real robot's.

pub mod host;

use uvs_core::Vec2;
use uvs_core::delay::OdometryReading;
use uvs_sim::plant::{Plant, Pose2};
use uvs_sim::rng::{SimRng, Stream};

pub use uvs_sim::plant::OdometryNoise;

/// The odometry stage over any [`Plant`].
#[derive(Debug, Clone)]
pub struct OdometryStage<P: Plant> {
    plant: P,
    measured: Vec2,
    noise: OdometryNoise,
    rng: SimRng,
    tick: u64,
}

impl<P: Plant> OdometryStage<P> {
    /// Hosts `plant`; odometry starts at the plant's true position.
    pub fn new(plant: P, noise: OdometryNoise, seed: u64) -> Self {
        Self {
            measured: plant.pose().position,
            plant,
            noise,
            rng: SimRng::new(seed, Stream::Odometry),
            tick: 0,
        }
    }

    /// The current tick.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// The odometry reading of the current tick.
    pub fn reading(&self) -> OdometryReading<2> {
        OdometryReading {
            seq: self.tick,
            position: self.measured,
        }
    }

    /// The true pose (ground truth: camera and recorder only).
    pub fn truth(&self) -> Pose2 {
        self.plant.pose()
    }

    /// Applies the command Δp (mm) and advances to the next tick.
    pub fn apply(&mut self, dp: &Vec2) {
        let before = self.plant.pose().position;
        let after = self.plant.apply(dp).position;
        let moved = after - before;
        let sigma = self.noise.noise_mm + self.noise.noise_frac * moved.norm();
        let noise = Vec2::new(self.rng.normal(), self.rng.normal()) * sigma;
        self.measured += moved + noise;
        self.tick += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uvs_sim::plant::HolonomicPlant;

    #[test]
    fn noiseless_odometry_follows_the_plant() {
        let mut s = OdometryStage::new(
            HolonomicPlant::new(Vec2::new(1.0, 1.0)),
            OdometryNoise::default(),
            0,
        );
        s.apply(&Vec2::new(10.0, 0.0));
        s.apply(&Vec2::new(0.0, 5.0));
        assert_eq!(s.reading().seq, 2);
        assert_eq!(s.reading().position, Vec2::new(11.0, 6.0));
        assert_eq!(s.truth().position, Vec2::new(11.0, 6.0));
    }

    #[test]
    fn noisy_odometry_drifts_but_stays_close() {
        let noise = OdometryNoise {
            noise_mm: 0.0,
            noise_frac: 0.01,
        };
        let mut s = OdometryStage::new(HolonomicPlant::new(Vec2::zeros()), noise, 3);
        for _ in 0..100 {
            s.apply(&Vec2::new(10.0, 0.0));
        }
        let err = (s.reading().position - s.truth().position).norm();
        assert!(err > 0.0 && err < 5.0, "drift {err} mm after 1 m at 1 %");
    }
}
