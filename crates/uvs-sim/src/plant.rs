//! Robot plants: what a motion command does to the robot.
//!
//! The estimator and controller work in the robot's position p (mm on the plane); a command is a
//! desired displacement Δp for the next tick. A holonomic robot makes it exactly; a unicycle
//! turns toward it within its turn-rate limit and drives forward or backward within its speed
//! limit, as the paper's Pioneer 2DX would under a point-tracking law.

use serde::{Deserialize, Serialize};
use uvs_core::Vec2;
use uvs_core::drive::{UnicycleLimits, unicycle_step, wrap_angle};

pub use uvs_core::drive::Pose2;

/// A robot that executes displacement commands. A real driver implements the same trait.
pub trait Plant {
    /// The current true pose.
    fn pose(&self) -> Pose2;
    /// Executes the command Δp (mm) over one tick and returns the new pose.
    fn apply(&mut self, dp: &Vec2) -> Pose2;
}

/// Which plant to simulate (the `[robot]` config section's `plant` key).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PlantSpec {
    /// A point that moves exactly as commanded.
    Holonomic,
    /// A differential-drive robot.
    Unicycle {
        /// Largest forward speed, mm per tick.
        max_speed_mm: f64,
        /// Largest turn per tick, degrees.
        max_turn_deg: f64,
        /// Initial heading, degrees.
        heading_deg: f64,
    },
    /// A real robot over ROS 2 (`cmd_vel` out, `odom` in): not simulated; the ROS 2 robot
    /// bridge drives it.
    Ros2(uvs_ros::RobotLink),
}

impl PlantSpec {
    /// Builds the plant at `pose` (a holonomic plant has no heading); `None` for a real robot.
    pub fn build_at(&self, pose: Pose2) -> Option<AnyPlant> {
        match *self {
            PlantSpec::Holonomic => Some(AnyPlant::Holonomic(HolonomicPlant::new(pose.position))),
            PlantSpec::Unicycle {
                max_speed_mm,
                max_turn_deg,
                ..
            } => Some(AnyPlant::Unicycle(UnicyclePlant::new(
                pose,
                max_speed_mm,
                max_turn_deg.to_radians(),
            ))),
            PlantSpec::Ros2(_) => None,
        }
    }

    /// Builds the plant at `start`; `None` for a real robot.
    pub fn build(&self, start: Vec2) -> Option<AnyPlant> {
        let heading = match *self {
            PlantSpec::Unicycle { heading_deg, .. } => heading_deg.to_radians(),
            _ => 0.0,
        };
        self.build_at(Pose2 {
            position: start,
            heading,
        })
    }

    /// Its `kind` key.
    pub fn kind(&self) -> &'static str {
        match self {
            PlantSpec::Holonomic => "holonomic",
            PlantSpec::Unicycle { .. } => "unicycle",
            PlantSpec::Ros2(_) => "ros2",
        }
    }

    /// Whether it is simulated (not a real robot).
    pub fn is_simulated(&self) -> bool {
        !matches!(self, PlantSpec::Ros2(_))
    }
}

/// Odometry noise (the `[robot]` config section's noise keys).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OdometryNoise {
    /// Constant part of σ per axis and tick, mm.
    pub noise_mm: f64,
    /// Part of σ proportional to the distance moved.
    pub noise_frac: f64,
}

/// A point robot: p ← p + Δp.
#[derive(Debug, Clone, PartialEq)]
pub struct HolonomicPlant {
    pose: Pose2,
}

impl HolonomicPlant {
    /// A point robot at `start`.
    pub fn new(start: Vec2) -> Self {
        Self {
            pose: Pose2 {
                position: start,
                heading: 0.0,
            },
        }
    }
}

impl Plant for HolonomicPlant {
    fn pose(&self) -> Pose2 {
        self.pose
    }

    fn apply(&mut self, dp: &Vec2) -> Pose2 {
        if dp.iter().all(|v| v.is_finite()) {
            self.pose.position += dp;
        }
        self.pose
    }
}

/// A unicycle (differential drive) with speed and turn-rate limits, driven by
/// [`uvs_core::drive::unicycle_step`] (the law a real base's driver sends too).
#[derive(Debug, Clone, PartialEq)]
pub struct UnicyclePlant {
    pose: Pose2,
    limits: UnicycleLimits,
    /// It drove backward last.
    backward: bool,
}

impl UnicyclePlant {
    /// A unicycle at `pose` with the largest speed (mm/tick) and turn (rad/tick).
    pub fn new(pose: Pose2, max_speed: f64, max_turn: f64) -> Self {
        Self {
            pose,
            limits: UnicycleLimits {
                max_speed_mm: max_speed,
                max_turn_rad: max_turn,
            },
            backward: false,
        }
    }
}

impl Plant for UnicyclePlant {
    fn pose(&self) -> Pose2 {
        self.pose
    }

    fn apply(&mut self, dp: &Vec2) -> Pose2 {
        let Some(step) = unicycle_step(self.pose.heading, dp, &self.limits, self.backward) else {
            return self.pose;
        };
        self.backward = step.forward_mm < 0.0;
        self.pose.position += step.displacement(self.pose.heading);
        self.pose.heading = wrap_angle(self.pose.heading + step.turn_rad);
        self.pose
    }
}

/// Any simulated plant, dispatched statically.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyPlant {
    /// See [`HolonomicPlant`].
    Holonomic(HolonomicPlant),
    /// See [`UnicyclePlant`].
    Unicycle(UnicyclePlant),
}

impl Plant for AnyPlant {
    fn pose(&self) -> Pose2 {
        match self {
            AnyPlant::Holonomic(p) => p.pose(),
            AnyPlant::Unicycle(p) => p.pose(),
        }
    }

    fn apply(&mut self, dp: &Vec2) -> Pose2 {
        match self {
            AnyPlant::Holonomic(p) => p.apply(dp),
            AnyPlant::Unicycle(p) => p.apply(dp),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holonomic_moves_exactly() {
        let mut p = HolonomicPlant::new(Vec2::new(1.0, 2.0));
        p.apply(&Vec2::new(3.0, -4.0));
        assert_eq!(p.pose().position, Vec2::new(4.0, -2.0));
        p.apply(&Vec2::new(f64::NAN, 0.0));
        assert_eq!(p.pose().position, Vec2::new(4.0, -2.0));
    }

    #[test]
    fn unicycle_respects_its_limits() {
        let mut u = UnicyclePlant::new(Pose2::default(), 20.0, 30f64.to_radians());
        // Straight ahead, beyond the speed limit.
        u.apply(&Vec2::new(50.0, 0.0));
        assert!((u.pose().position - Vec2::new(20.0, 0.0)).norm() < 1e-12);
        // Sideways: it can only turn this tick, and barely moves.
        let before = u.pose();
        u.apply(&Vec2::new(0.0, 10.0));
        assert!((u.pose().heading - 30f64.to_radians()).abs() < 1e-12);
        assert!((u.pose().position - before.position).norm() < 10.0);
        // Behind: it reverses instead of turning around.
        let mut u = UnicyclePlant::new(Pose2::default(), 20.0, 0.1);
        u.apply(&Vec2::new(-10.0, 0.0));
        assert!((u.pose().position - Vec2::new(-10.0, 0.0)).norm() < 1e-12);
        assert_eq!(u.pose().heading, 0.0);
    }

    #[test]
    fn unicycle_reaches_a_point_beside_it() {
        let mut u = UnicyclePlant::new(Pose2::default(), 30.0, 20f64.to_radians());
        let goal = Vec2::new(0.0, 100.0);
        for _ in 0..40 {
            let dp = (goal - u.pose().position) * 0.5;
            u.apply(&dp);
        }
        assert!((u.pose().position - goal).norm() < 1.0, "{:?}", u.pose());
    }
}
