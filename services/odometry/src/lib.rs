//! The odometry stage: hosts the robot plant, applies commands, and reports odometry (to the
//! estimator) and the true pose (to the camera and the recorder only).
//!
//! Odometry integrates the plant's true displacement (or, for a plant with encoders, what they
//! counted) plus noise with σ = `noise_mm` + `noise_frac` × ‖displacement‖ per axis and tick, so
//! it drifts like a real robot's.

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

    /// Takes `plant` up again at tick `tick` with the odometry reading `measured`: a restarted
    /// odometry service continues from its last published sample. Its noise stream is a new
    /// one, drawn from (`seed`, `tick`).
    pub fn resume(plant: P, noise: OdometryNoise, seed: u64, tick: u64, measured: Vec2) -> Self {
        Self {
            plant,
            measured,
            noise,
            rng: SimRng::new(seed ^ tick.rotate_left(32), Stream::Odometry),
            tick,
        }
    }

    /// Advances to tick `tick` (if later) without moving: the robot stood still over ticks that
    /// were never taken (a stalled or restarted clock).
    pub fn idle_until(&mut self, tick: u64) {
        self.tick = self.tick.max(tick);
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
        // What the plant's own encoders counted, where it has them, else the true motion.
        let moved = self.plant.measured_step().unwrap_or(after - before);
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
    fn a_resumed_stage_continues_from_its_pose_and_idles_over_lost_ticks() {
        let plant = HolonomicPlant::new(Vec2::new(5.0, 6.0));
        let mut s =
            OdometryStage::resume(plant, OdometryNoise::default(), 0, 150, Vec2::new(5.5, 6.5));
        assert_eq!(s.tick(), 150);
        assert_eq!(s.reading().position, Vec2::new(5.5, 6.5));
        s.idle_until(160);
        s.idle_until(155);
        assert_eq!(s.tick(), 160);
        assert_eq!(s.truth().position, Vec2::new(5.0, 6.0));
        s.apply(&Vec2::new(1.0, 0.0));
        assert_eq!(s.reading().seq, 161);
        assert_eq!(s.reading().position, Vec2::new(6.5, 6.5));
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
