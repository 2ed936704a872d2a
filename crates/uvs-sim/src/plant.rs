//! Robot plants: what a motion command does to the robot.
//!
//! The estimator and controller work in the robot's position p (mm on the plane); a command is a
//! desired displacement Δp for the next tick. A holonomic robot makes it exactly; a unicycle
//! turns toward it within its turn-rate limit and drives forward or backward within its speed
//! limit, as the paper's Pioneer 2DX would under a point-tracking law. A [`DifferentialPlant`]
//! is that base with dynamics: its driver's commands wait out an actuation delay and are
//! ramped within acceleration limits, its wheels follow them with a first-order lag and slip on
//! the floor, and its odometry is what its encoders count, so it drifts.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use uvs_core::Vec2;
use uvs_core::drive::{
    DifferentialDrive, DriveDynamics, UnicycleLimits, ramp, unicycle_step, wrap_angle,
};

pub use uvs_core::drive::Pose2;

/// A robot that executes displacement commands. A real driver implements the same trait.
pub trait Plant {
    /// The current true pose.
    fn pose(&self) -> Pose2;
    /// Executes the command Δp (mm) over one tick and returns the new pose.
    fn apply(&mut self, dp: &Vec2) -> Pose2;
    /// The displacement its own odometry measured over the last [`Plant::apply`] (its
    /// encoders'), when that is not the true one; `None`: the true one.
    fn measured_step(&self) -> Option<Vec2> {
        None
    }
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
    /// A differential-drive base with dynamics ([`DifferentialPlant`]); limits and dynamics per
    /// tick, each with its physical twin (`max_speed_mm_s`, `max_turn_deg_s`, `accel_mm_s2`,
    /// `turn_accel_deg_s2`, `time_constant_s`, `delay_ms`).
    Differential {
        /// Largest forward speed, mm per tick.
        max_speed_mm: f64,
        /// Largest turn per tick, degrees.
        max_turn_deg: f64,
        /// Largest change of the forward speed, mm per tick per tick.
        accel_mm: f64,
        /// Largest change of the turn rate, degrees per tick per tick.
        turn_accel_deg: f64,
        /// The part of the gap to the driver's setpoint the wheels close each tick (a
        /// first-order lag: 1 − e^(−T/τ)).
        lag: f64,
        /// Ticks a command waits before the driver takes it (actuation delay).
        #[serde(default)]
        delay_ticks: u64,
        /// The part of the wheels' travel lost to slip on the floor (0: none).
        #[serde(default)]
        slip: f64,
        /// The encoders' scale error: odometry counts this much more than the wheels turn.
        #[serde(default)]
        encoder_scale: f64,
        /// The part of the heading error its driver's law turns each tick
        /// ([`DriveDynamics::steer_gain`]; twin `steer_time_constant_s`; 1: all of it).
        #[serde(default = "one")]
        steer_gain: f64,
        /// Initial heading, degrees.
        heading_deg: f64,
    },
    /// A real robot over ROS 2 (`cmd_vel` out, `odom` in): not simulated; the ROS 2 robot
    /// bridge drives it.
    Ros2(uvs_ros::RobotLink),
}

fn one() -> f64 {
    1.0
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
            PlantSpec::Differential {
                max_speed_mm,
                max_turn_deg,
                accel_mm,
                turn_accel_deg,
                lag,
                delay_ticks,
                slip,
                encoder_scale,
                steer_gain,
                ..
            } => Some(AnyPlant::Differential(Box::new(DifferentialPlant::new(
                pose,
                UnicycleLimits {
                    max_speed_mm,
                    max_turn_rad: max_turn_deg.to_radians(),
                },
                BaseDynamics {
                    accel_mm,
                    turn_accel_rad: turn_accel_deg.to_radians(),
                    lag,
                    delay_ticks: delay_ticks as usize,
                    slip,
                    encoder_scale,
                    steer_gain,
                },
            )))),
            PlantSpec::Ros2(_) => None,
        }
    }

    /// Builds the plant at `start`; `None` for a real robot.
    pub fn build(&self, start: Vec2) -> Option<AnyPlant> {
        let heading = match *self {
            PlantSpec::Unicycle { heading_deg, .. }
            | PlantSpec::Differential { heading_deg, .. } => heading_deg.to_radians(),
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
            PlantSpec::Differential { .. } => "differential",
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

/// The dynamics of a [`DifferentialPlant`], per tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseDynamics {
    /// Largest change of the forward speed, mm per tick per tick.
    pub accel_mm: f64,
    /// Largest change of the turn rate, rad per tick per tick.
    pub turn_accel_rad: f64,
    /// The part of the gap to the setpoint the wheels close each tick, (0, 1].
    pub lag: f64,
    /// Ticks a command waits before the driver takes it.
    pub delay_ticks: usize,
    /// The part of the wheels' travel lost to slip, [0, 1).
    pub slip: f64,
    /// The encoders count (1 + this) × what the wheels turn.
    pub encoder_scale: f64,
    /// The part of the heading error its driver's law turns each tick (see
    /// [`DriveDynamics::steer_gain`]).
    pub steer_gain: f64,
}

impl BaseDynamics {
    /// What its driver's law knows of it: its accelerations and the steering.
    pub fn drive(&self) -> DriveDynamics {
        DriveDynamics {
            accel_mm: self.accel_mm,
            turn_accel_rad: self.turn_accel_rad,
            steer_gain: self.steer_gain,
        }
    }
}

/// A differential-drive base with dynamics, as a real one behind its driver: each command
/// becomes the step toward it of the point-tracking law for a base with inertia
/// ([`DifferentialDrive`], from the heading its own odometry knows, as a real bridge's), waits out [`BaseDynamics::delay_ticks`], and is the driver's
/// setpoint for forward speed and turn rate, which moves toward it within the acceleration
/// limits; the wheels close [`BaseDynamics::lag`] of the gap to the setpoint each tick; the
/// floor takes (1 − slip) of their travel, the encoders count (1 + encoder_scale) of it.
#[derive(Debug, Clone, PartialEq)]
pub struct DifferentialPlant {
    pose: Pose2,
    /// The pose its encoders integrated (its odometry).
    encoder: Pose2,
    dynamics: BaseDynamics,
    /// The driver's law.
    drive: DifferentialDrive,
    /// Commands (forward, turn per tick) waiting out the actuation delay, oldest first.
    waiting: VecDeque<(f64, f64)>,
    /// The driver's setpoint and the wheels' (forward mm, turn rad per tick).
    setpoint: (f64, f64),
    wheels: (f64, f64),
    measured: Vec2,
}

impl DifferentialPlant {
    /// A base at rest at `pose`.
    pub fn new(pose: Pose2, limits: UnicycleLimits, dynamics: BaseDynamics) -> Self {
        Self {
            pose,
            encoder: pose,
            dynamics,
            drive: DifferentialDrive::new(limits, dynamics.drive()),
            waiting: VecDeque::with_capacity(dynamics.delay_ticks + 1),
            setpoint: (0.0, 0.0),
            wheels: (0.0, 0.0),
            measured: Vec2::zeros(),
        }
    }

    /// The wheels' forward speed (mm) and turn rate (rad), per tick.
    pub fn wheels(&self) -> (f64, f64) {
        self.wheels
    }
}

/// `pose` after travelling `forward` mm while turning `turn` rad (along the mid-turn heading);
/// returns the displacement.
fn advance(pose: &mut Pose2, forward: f64, turn: f64) -> Vec2 {
    let moved = uvs_core::drive::UnicycleStep {
        forward_mm: forward,
        turn_rad: turn,
    }
    .displacement(pose.heading);
    pose.position += moved;
    pose.heading = wrap_angle(pose.heading + turn);
    moved
}

impl Plant for DifferentialPlant {
    fn pose(&self) -> Pose2 {
        self.pose
    }

    fn apply(&mut self, dp: &Vec2) -> Pose2 {
        let step = self.drive.step(self.encoder.heading, dp);
        let wanted = (step.forward_mm, step.turn_rad);
        let d = self.dynamics;
        self.waiting.push_back(wanted);
        let taken = if self.waiting.len() > d.delay_ticks {
            self.waiting.pop_front().unwrap_or_default()
        } else {
            (0.0, 0.0)
        };
        self.setpoint = (
            ramp(self.setpoint.0, taken.0, d.accel_mm),
            ramp(self.setpoint.1, taken.1, d.turn_accel_rad),
        );
        self.wheels.0 += (self.setpoint.0 - self.wheels.0) * d.lag;
        self.wheels.1 += (self.setpoint.1 - self.wheels.1) * d.lag;
        let (forward, turn) = self.wheels;
        let ground = 1.0 - d.slip;
        advance(&mut self.pose, forward * ground, turn * ground);
        let counted = 1.0 + d.encoder_scale;
        self.measured = advance(&mut self.encoder, forward * counted, turn * counted);
        self.pose
    }

    fn measured_step(&self) -> Option<Vec2> {
        Some(self.measured)
    }
}

/// Any simulated plant, dispatched statically.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyPlant {
    /// See [`HolonomicPlant`].
    Holonomic(HolonomicPlant),
    /// See [`UnicyclePlant`].
    Unicycle(UnicyclePlant),
    /// See [`DifferentialPlant`].
    Differential(Box<DifferentialPlant>),
}

impl Plant for AnyPlant {
    fn pose(&self) -> Pose2 {
        match self {
            AnyPlant::Holonomic(p) => p.pose(),
            AnyPlant::Unicycle(p) => p.pose(),
            AnyPlant::Differential(p) => p.pose(),
        }
    }

    fn apply(&mut self, dp: &Vec2) -> Pose2 {
        match self {
            AnyPlant::Holonomic(p) => p.apply(dp),
            AnyPlant::Unicycle(p) => p.apply(dp),
            AnyPlant::Differential(p) => p.apply(dp),
        }
    }

    fn measured_step(&self) -> Option<Vec2> {
        match self {
            AnyPlant::Differential(p) => p.measured_step(),
            _ => None,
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

    /// A command of 20 mm a tick straight ahead on a base with a 2-tick actuation delay,
    /// 5 mm a tick² of acceleration and a lag closing half the gap a tick: nothing for two
    /// ticks, then the setpoint ramps 5, 10, 15, 20 and the wheels follow half-way each tick
    /// (2.5, 6.25, 10.625, 15.3125); the floor takes 90 % (slip 0.1), the encoders count 101 %.
    #[test]
    fn a_differential_base_lags_ramps_slips_and_its_encoders_drift() {
        let dynamics = BaseDynamics {
            accel_mm: 5.0,
            turn_accel_rad: 0.1,
            lag: 0.5,
            delay_ticks: 2,
            slip: 0.1,
            encoder_scale: 0.01,
            steer_gain: 1.0,
        };
        let limits = UnicycleLimits {
            max_speed_mm: 32.0,
            max_turn_rad: 0.1,
        };
        let mut b = DifferentialPlant::new(Pose2::default(), limits, dynamics);
        let mut wheels = Vec::new();
        for _ in 0..6 {
            b.apply(&Vec2::new(20.0, 0.0));
            wheels.push(b.wheels().0);
        }
        let want = [0.0, 0.0, 2.5, 6.25, 10.625, 15.3125];
        for (got, want) in wheels.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{wheels:?}");
        }
        let travelled: f64 = want.iter().sum();
        assert!(
            (b.pose().position.x - 0.9 * travelled).abs() < 1e-9,
            "{:?}",
            b.pose()
        );
        let step = b.measured_step().expect("encoders");
        assert!((step.x - 1.01 * want[5]).abs() < 1e-9, "{step}");
        // Told to stop: the wheels come down within the same limits, never past zero.
        for _ in 0..40 {
            b.apply(&Vec2::zeros());
            assert!(b.wheels().0 >= 0.0);
        }
        assert!(b.wheels().0.abs() < 1e-6, "{:?}", b.wheels());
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
